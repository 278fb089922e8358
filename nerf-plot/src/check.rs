//! `check.png`: what `nerf check` found, in pictures.

use std::path::Path;

use nerf_check::Report;
use plotters::coord::Shift;
use plotters::prelude::*;

use crate::{PlotError, err};

/// `check.png`: the view directions around the centre (azimuth against elevation; training
/// cameras blue, held-out orange, flagged red, the largest uncovered cone's axis a cross) and
/// each image's sharpness and exposure, written atomically.
///
/// # Errors
/// [`PlotError`]: no font, drawing, or writing.
pub fn check_plot(path: &Path, report: &Report) -> Result<(), PlotError> {
    crate::png(path, (1400, 560), |root| draw(&root, report))
}

fn draw(root: &DrawingArea<BitMapBackend<'_>, Shift>, report: &Report) -> Result<(), PlotError> {
    let (left, right) = root.split_horizontally(700);
    {
        let mut chart = ChartBuilder::on(&left)
            .caption(
                "view directions from the scene's centre",
                ("sans-serif", 18),
            )
            .margin(12)
            .x_label_area_size(36)
            .y_label_area_size(44)
            .build_cartesian_2d(-180.0..180.0, -90.0..90.0)
            .map_err(err)?;
        chart
            .configure_mesh()
            .x_desc("azimuth (degrees)")
            .y_desc("elevation (degrees)")
            .draw()
            .map_err(err)?;
        let points = report.per_image.iter().filter_map(|r| {
            let d = r.direction?;
            let colour = if !r.flags.is_empty() {
                RED
            } else if r.split == "test" {
                RGBColor(230, 140, 20)
            } else {
                RGBColor(40, 80, 200)
            };
            Some(Circle::new((d.azimuth, d.elevation), 4, colour.filled()))
        });
        chart.draw_series(points).map_err(err)?;
        if let Some(c) = &report.coverage {
            let d = c.gap_direction;
            chart
                .draw_series([Cross::new(
                    (d.azimuth, d.elevation),
                    10,
                    BLACK.stroke_width(3),
                )])
                .map_err(err)?
                .label(format!(
                    "largest uncovered cone: {:.0} degrees",
                    c.largest_gap_deg
                ))
                .legend(|(x, y)| Cross::new((x, y), 6, BLACK.stroke_width(2)));
            chart
                .configure_series_labels()
                .background_style(WHITE.mix(0.8))
                .border_style(BLACK)
                .draw()
                .map_err(err)?;
        } else {
            chart
                .draw_series([Text::new(
                    "(not around a centre: forward-facing or walk-through)",
                    (-170.0, 80.0),
                    ("sans-serif", 14),
                )])
                .map_err(err)?;
        }
    }
    let n = report.per_image.len().max(1);
    let top = report
        .per_image
        .iter()
        .filter_map(|r| r.sharpness_ratio)
        .fold(2.0, f64::max)
        .min(10.0);
    let mut chart = ChartBuilder::on(&right)
        .caption(
            "per image: sharpness over the median (bars), exposure in stops (dots)",
            ("sans-serif", 16),
        )
        .margin(12)
        .x_label_area_size(36)
        .y_label_area_size(44)
        .build_cartesian_2d(0..n, -3.0..top)
        .map_err(err)?;
    chart
        .configure_mesh()
        .x_desc("image (dataset order)")
        .disable_x_mesh()
        .draw()
        .map_err(err)?;
    chart
        .draw_series(report.per_image.iter().enumerate().filter_map(|(i, r)| {
            let s = r.sharpness_ratio?.min(top);
            let colour = if r.flags.contains(&"blurred") {
                RED
            } else {
                RGBColor(120, 150, 200)
            };
            Some(Rectangle::new([(i, 0.0), (i + 1, s)], colour.filled()))
        }))
        .map_err(err)?;
    chart
        .draw_series(report.per_image.iter().enumerate().filter_map(|(i, r)| {
            let s = r.exposure_stops?.clamp(-3.0, top);
            let colour = if r.flags.contains(&"exposure") {
                RED
            } else {
                BLACK
            };
            Some(Circle::new((i, s), 3, colour.filled()))
        }))
        .map_err(err)?;
    Ok(())
}
