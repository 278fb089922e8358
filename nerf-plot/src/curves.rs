//! `curve.png`: a run's loss and PSNR.

use std::path::Path;

use nerf_train::LogRow;
use plotters::prelude::*;

use crate::{PlotError, err, png};

/// Loss and PSNR (train and held-out) against step and against seconds, one column each.
pub fn training_curves(path: &Path, rows: &[LogRow]) -> Result<(), PlotError> {
    if rows.is_empty() {
        return Ok(());
    }
    // After restarts, only the final attempt is plotted.
    let last = rows.iter().map(|r| r.restart).max().unwrap_or(0);
    let rows: Vec<&LogRow> = rows.iter().filter(|r| r.restart == last).collect();
    png(path, (1200, 800), |root| {
        let panels = root.split_evenly((2, 2));
        let max_step = rows.iter().map(|r| r.step).max().unwrap_or(1).max(1) as f64;
        let max_sec = rows.iter().map(|r| r.seconds).fold(1e-3, f64::max);
        let losses: Vec<f64> = rows.iter().map(|r| r.loss).filter(|l| *l > 0.0).collect();
        let (lo, hi) = losses
            .iter()
            .fold((f64::INFINITY, 0.0_f64), |(a, b), &l| (a.min(l), b.max(l)));
        // Log10 of the loss on a linear axis, labelled with the loss: ticks between the
        // powers of ten too (plotters' log axis labels only the powers, one or two here).
        let (lo, hi) = if lo.is_finite() && hi > lo {
            ((lo * 0.9).log10(), (hi * 1.1).log10())
        } else {
            (-4.0, 0.0)
        };
        let psnrs = rows
            .iter()
            .flat_map(|r| std::iter::once(r.train_psnr).chain(r.heldout_psnr))
            .filter(|p| p.is_finite());
        let (plo, phi) = psnrs.fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), p| {
            (a.min(p), b.max(p))
        });
        let (plo, phi) = if plo.is_finite() && phi > plo {
            (plo.floor() - 1.0, phi.ceil() + 1.0)
        } else {
            (0.0, 40.0)
        };
        for (i, panel) in panels.iter().enumerate() {
            let by_time = i % 2 == 1;
            let x = |r: &LogRow| if by_time { r.seconds } else { r.step as f64 };
            let x_max = if by_time { max_sec } else { max_step };
            let x_label = if by_time { "seconds" } else { "step" };
            if i < 2 {
                let mut chart = ChartBuilder::on(panel)
                    .caption(format!("loss against {x_label}"), ("sans-serif", 20))
                    .margin(10)
                    .x_label_area_size(35)
                    .y_label_area_size(60)
                    .build_cartesian_2d(0.0..x_max, lo..hi)
                    .map_err(err)?;
                chart
                    .configure_mesh()
                    .x_desc(x_label)
                    .x_label_formatter(&|v| format!("{v:.0}"))
                    .y_desc("loss (MSE)")
                    .y_labels(14)
                    .y_label_formatter(&|v| format!("{:.1e}", 10f64.powf(*v)))
                    .draw()
                    .map_err(err)?;
                chart
                    .draw_series(LineSeries::new(
                        rows.iter()
                            .filter(|r| r.loss > 0.0)
                            .map(|r| (x(r), r.loss.log10())),
                        &BLUE,
                    ))
                    .map_err(err)?;
            } else {
                let mut chart = ChartBuilder::on(panel)
                    .caption(format!("PSNR against {x_label}"), ("sans-serif", 20))
                    .margin(10)
                    .x_label_area_size(35)
                    .y_label_area_size(60)
                    .build_cartesian_2d(0.0..x_max, plo..phi)
                    .map_err(err)?;
                chart
                    .configure_mesh()
                    .x_desc(x_label)
                    .x_label_formatter(&|v| format!("{v:.0}"))
                    .y_desc("PSNR (dB)")
                    .y_label_formatter(&|v| format!("{v:.0}"))
                    .draw()
                    .map_err(err)?;
                chart
                    .draw_series(LineSeries::new(
                        rows.iter()
                            .filter(|r| r.train_psnr.is_finite())
                            .map(|r| (x(r), r.train_psnr)),
                        &BLUE.mix(0.6),
                    ))
                    .map_err(err)?
                    .label("train (batch)")
                    .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], BLUE));
                let held: Vec<(f64, f64)> = rows
                    .iter()
                    .filter_map(|r| r.heldout_psnr.map(|p| (x(r), p)))
                    .collect();
                chart
                    .draw_series(LineSeries::new(held.iter().copied(), &RED))
                    .map_err(err)?
                    .label("held-out")
                    .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], RED));
                chart
                    .draw_series(held.iter().map(|&p| Circle::new(p, 3, RED.filled())))
                    .map_err(err)?;
                chart
                    .configure_series_labels()
                    .position(SeriesLabelPosition::LowerRight)
                    .background_style(WHITE.mix(0.8))
                    .border_style(BLACK)
                    .draw()
                    .map_err(err)?;
            }
        }
        Ok(())
    })
}
