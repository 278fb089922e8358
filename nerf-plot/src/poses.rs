//! `poses.png`: the cameras of a dataset in 3-D.

use std::path::Path;

use nerf_data::View;
use nerf_pose::nalgebra::{Point3, Vector3};
use plotters::coord::Shift;
use plotters::prelude::*;

use crate::{PlotError, err};

/// What to draw: cameras (with their split) and points.
#[derive(Debug, Clone)]
pub struct Cameras {
    /// The dataset's views.
    pub views: Vec<View>,
    /// Those held out (drawn orange).
    pub held_out: Vec<usize>,
    /// Sparse points in the same frame.
    pub points: Vec<[f64; 3]>,
    /// The picture's title.
    pub title: String,
}

/// Draws `scene` into `root`: three panels (perspective, top, side).
fn draw<DB: DrawingBackend>(root: &DrawingArea<DB, Shift>, scene: &Cameras) -> Result<(), PlotError>
where
    DB::ErrorType: 'static,
{
    root.fill(&WHITE).map_err(err)?;
    let root = root.titled(&scene.title, ("sans-serif", 22)).map_err(err)?;
    let centres: Vec<Point3<f64>> = scene.views.iter().map(|v| v.c2w.position()).collect();
    // Bounds: cameras, the origin, and the points' central 98% (outliers would shrink the rest).
    let mut all: Vec<[f64; 3]> = centres.iter().map(|p| [p.x, p.y, p.z]).collect();
    all.push([0.0; 3]);
    let mut pts = scene.points.clone();
    if pts.len() > 50 {
        let c =
            nerf_pose::mean_camera_centre(&scene.views.iter().map(|v| v.c2w).collect::<Vec<_>>())
                .map_or([0.0; 3], |p| [p.x, p.y, p.z]);
        let d = |p: &[f64; 3]| (0..3).map(|i| (p[i] - c[i]).powi(2)).sum::<f64>();
        pts.sort_by(|a, b| d(a).total_cmp(&d(b)));
        pts.truncate(pts.len() * 98 / 100);
    }
    all.extend(pts.iter().copied());
    let lo: [f64; 3] =
        std::array::from_fn(|i| all.iter().map(|p| p[i]).fold(f64::INFINITY, f64::min));
    let hi: [f64; 3] =
        std::array::from_fn(|i| all.iter().map(|p| p[i]).fold(f64::NEG_INFINITY, f64::max));
    let span = (0..3).map(|i| hi[i] - lo[i]).fold(1e-9, f64::max);
    let mid: [f64; 3] = std::array::from_fn(|i| 0.5 * (lo[i] + hi[i]));
    let half = 0.55 * span;
    let range = |i: usize| (mid[i] - half)..(mid[i] + half);
    // Frustum depth: a tenth of the scene, so cameras do not hide each other.
    let depth = 0.08 * span;
    let panels = root.split_evenly((1, 3));
    let views = [
        ("perspective", 0.6, 0.35),
        (
            "top (looking down z)",
            0.0,
            std::f64::consts::FRAC_PI_2 - 0.01,
        ),
        ("side (looking along y)", 0.0, 0.0),
    ];
    for (panel, (name, yaw, pitch)) in panels.iter().zip(views) {
        let mut chart = ChartBuilder::on(panel)
            .caption(name, ("sans-serif", 16))
            .margin(8)
            .build_cartesian_3d(range(0), range(2), range(1))
            .map_err(err)?;
        chart.with_projection(|mut p| {
            p.yaw = yaw;
            p.pitch = pitch;
            p.scale = 0.85;
            p.into_matrix()
        });
        // Few, short labels; none on the axis that points at the viewer (its labels would
        // pile up on one spot in the top and side views).
        let short = |v: &f64| format!("{v:.1}");
        let labels = |seen: bool| if seen { 4 } else { 0 };
        chart
            .configure_axes()
            .light_grid_style(BLACK.mix(0.08))
            .max_light_lines(3)
            .x_labels(4)
            .y_labels(labels(pitch < 1.0))
            .z_labels(labels(yaw != 0.0 || pitch > 1.0))
            .x_formatter(&short)
            .y_formatter(&short)
            .z_formatter(&short)
            .label_style(("sans-serif", 11))
            .draw()
            .map_err(err)?;
        // plotters' 3-D axes are (x, y up, z); our worlds are z-up: plot (x, z, y).
        let p3 = |p: &Point3<f64>| (p.x, p.z, p.y);
        if !scene.points.is_empty() {
            chart
                .draw_series(
                    scene.points.iter().map(|p| {
                        Circle::new((p[0], p[2], p[1]), 1, RGBColor(120, 120, 120).filled())
                    }),
                )
                .map_err(err)?;
        }
        // World axes at the origin, one unit (or a fifth of the scene) long.
        let axis = (0.2 * span).min(1.0).max(0.2 * span.min(1.0));
        for (dir, colour) in [
            (Vector3::x(), RED),
            (Vector3::y(), GREEN),
            (Vector3::z(), BLUE),
        ] {
            let end = Point3::origin() + dir * axis;
            chart
                .draw_series(LineSeries::new(
                    [p3(&Point3::origin()), p3(&end)],
                    colour.stroke_width(3),
                ))
                .map_err(err)?;
        }
        for (i, v) in scene.views.iter().enumerate() {
            let colour = if scene.held_out.contains(&i) {
                RGBColor(220, 120, 0)
            } else {
                RGBColor(30, 60, 200)
            };
            let (o, c) = nerf_pose::frustum_corners(&v.c2w, &v.intrinsics, depth);
            let mut lines = vec![];
            for j in 0..4 {
                lines.push(vec![p3(&o), p3(&c[j])]);
                lines.push(vec![p3(&c[j]), p3(&c[(j + 1) % 4])]);
            }
            for l in lines {
                chart
                    .draw_series(LineSeries::new(l, colour.stroke_width(1)))
                    .map_err(err)?;
            }
        }
    }
    Ok(())
}

/// Writes the picture of `scene` (`.svg` as SVG, anything else as PNG), atomically:
/// three panels (perspective, top, side) of a frustum per camera, the world axes and the points.
///
/// # Errors
/// [`PlotError`]: no font, drawing, or writing.
pub fn poses_plot(path: &Path, scene: &Cameras) -> Result<(), PlotError> {
    let size = (1500, 560);
    crate::ensure_font()?;
    if path
        .extension()
        .is_some_and(|e| e.eq_ignore_ascii_case("svg"))
    {
        let mut text = String::new();
        {
            let root = SVGBackend::with_string(&mut text, size).into_drawing_area();
            draw(&root, scene)?;
            root.present().map_err(err)?;
        }
        return crate::write(path, text.as_bytes());
    }
    crate::png(path, size, |root| draw(&root, scene))
}
