//! `bench.png`: the speed/accuracy trade.

use std::path::Path;

use nerf_train::BenchRow;
use plotters::prelude::*;

use crate::{PlotError, err};

/// `bench.png`: held-out PSNR against training minutes (log), a line per variant, written
/// atomically.
///
/// # Errors
/// [`PlotError`]: no font, drawing, or writing.
pub fn bench_plot(path: &Path, rows: &[BenchRow]) -> Result<(), PlotError> {
    let mut labels: Vec<&str> = Vec::new();
    for r in rows {
        if !labels.contains(&r.label.as_str()) {
            labels.push(&r.label);
        }
    }
    let finite: Vec<f64> = rows
        .iter()
        .map(|r| r.psnr)
        .filter(|p| p.is_finite())
        .collect();
    let lo = finite
        .iter()
        .copied()
        .fold(f64::INFINITY, f64::min)
        .min(40.0)
        .floor()
        - 1.0;
    let hi = finite
        .iter()
        .copied()
        .fold(f64::NEG_INFINITY, f64::max)
        .max(lo + 2.0)
        .ceil()
        + 1.0;
    let xmin = rows
        .iter()
        .map(|r| r.minutes)
        .fold(f64::INFINITY, f64::min)
        .min(1.0)
        * 0.8;
    let xmax = rows.iter().map(|r| r.minutes).fold(0.0, f64::max).max(1.0) * 1.25;
    // Ticks at the benched budgets: a log axis's own key points can round to the same label
    // ("10.0" twice near 10 minutes).
    let mut ticks: Vec<f64> = rows.iter().map(|r| r.minutes).collect();
    ticks.sort_by(f64::total_cmp);
    ticks.dedup();
    crate::png(path, (900, 600), |root| {
        let mut chart = ChartBuilder::on(&root)
            .caption("held-out PSNR against training time", ("sans-serif", 22))
            .margin(15)
            .x_label_area_size(40)
            .y_label_area_size(55)
            .build_cartesian_2d((xmin..xmax).log_scale().with_key_points(ticks), lo..hi)
            .map_err(err)?;
        chart
            .configure_mesh()
            .x_desc("training minutes (log)")
            .x_label_formatter(&|m| format!("{m}"))
            .y_desc("PSNR (dB)")
            .draw()
            .map_err(err)?;
        for (i, label) in labels.iter().enumerate() {
            let colour = Palette99::pick(i).to_rgba();
            let pts: Vec<(f64, f64)> = rows
                .iter()
                .filter(|r| r.label == *label && r.psnr.is_finite())
                .map(|r| (r.minutes, r.psnr))
                .collect();
            chart
                .draw_series(LineSeries::new(pts.clone(), colour.stroke_width(2)))
                .map_err(err)?
                .label(label.to_string())
                .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], colour));
            chart
                .draw_series(pts.iter().map(|&p| Circle::new(p, 4, colour.filled())))
                .map_err(err)?;
        }
        chart
            .configure_series_labels()
            .position(SeriesLabelPosition::LowerRight)
            .background_style(WHITE.mix(0.8))
            .border_style(BLACK)
            .draw()
            .map_err(err)?;
        Ok(())
    })
}
