//! `nerf check`: what is wrong with a capture, before training (a table, `check.json`,
//! `check.png`); and the same check's warnings at the start of `nerf train`.

use std::path::{Path, PathBuf};

use anyhow::Result;
use nerf_check::{CheckOptions, Report, Severity};
use plotters::prelude::*;

/// Images are checked at most this many pixels wide (blur and exposure are relative to the
/// capture's own images, so one size for all is what matters).
const CHECK_WIDTH: u32 = 1000;
/// The table lists every image up to this many; beyond, only flagged ones.
const TABLE_ALL: usize = 60;

#[derive(Debug, clap::Args)]
pub struct CheckArgs {
    /// The dataset, any supported format.
    #[arg(long)]
    data: PathBuf,
    /// The report folder (check.json, check.png).
    #[arg(long, default_value = "nerf-check")]
    out: PathBuf,
    /// Downscale the images by this factor for the pixel measures (default: to at most 1000
    /// pixels wide).
    #[arg(long)]
    downscale: Option<u32>,
}

fn fmt(v: Option<f64>, digits: usize) -> String {
    v.map_or_else(|| "-".into(), |v| format!("{v:.digits$}"))
}

pub fn run(args: &CheckArgs) -> Result<()> {
    let cameras = crate::progress::load(&args.data, 1, [1.0; 3], true)?;
    let width = cameras
        .views
        .iter()
        .map(|v| v.intrinsics.width)
        .max()
        .unwrap_or(1);
    let downscale = args.downscale.unwrap_or(width.div_ceil(CHECK_WIDTH)).max(1);
    let data = crate::progress::load(&args.data, downscale, [1.0; 3], false)?;
    let (report, kind) = nerf_train::check_capture(&args.data, &data, &CheckOptions::default())?;
    let flagged_only = report.per_image.len() > TABLE_ALL;
    println!(
        "{}: {} images ({} training, {} held out), scene {kind}, checked at 1/{downscale}",
        args.data.display(),
        report.images,
        report.train,
        report.test
    );
    println!(
        "{:<28} {:>5} {:>9} {:>6} {:>7} {:>7} {:>7} {:>6} {:>6}  flags",
        "image", "split", "size", "sharp", "stops", "reproj", "max px", "points", "deg"
    );
    for r in report
        .per_image
        .iter()
        .filter(|r| !flagged_only || !r.flags.is_empty())
    {
        println!(
            "{:<28} {:>5} {:>9} {:>6} {:>7} {:>7} {:>7} {:>6} {:>6}  {}",
            r.name,
            r.split,
            format!("{}x{}", r.width, r.height),
            fmt(r.sharpness_ratio, 2),
            fmt(r.exposure_stops, 2),
            fmt(r.reprojection_mean, 2),
            fmt(r.reprojection_max, 1),
            r.points.map_or("-".into(), |p| p.to_string()),
            fmt(r.nearest_train_deg, 1),
            r.flags.join(",")
        );
    }
    if flagged_only {
        println!(
            "({} images; only flagged ones listed, all in check.json)",
            report.images
        );
    }
    println!(
        "(sharp: over the median; stops: exposure from the median; reproj: mean error, px; deg: to the nearest training camera)"
    );
    if let Some(c) = &report.coverage {
        println!(
            "coverage: cameras {:.0} degrees apart; the largest uncovered cone is {:.0} degrees (around azimuth {:.0}, elevation {:.0})",
            c.spacing_deg, c.largest_gap_deg, c.gap_direction.azimuth, c.gap_direction.elevation
        );
    }
    let g = &report.geometry;
    println!(
        "geometry: median baseline {:.3}, near {:.3}, far {:.3}, {} landscape / {} portrait, focal spread {:.1}%",
        g.median_baseline,
        g.near,
        g.far,
        g.landscape,
        g.portrait,
        100.0 * g.focal_spread
    );
    print_problems(&report, "");
    crate::files::create_dir(&args.out)?;
    let json = args.out.join("check.json");
    crate::files::write_atomically(&json, serde_json::to_string_pretty(&report)?.as_bytes())?;
    let png = args.out.join("check.png");
    draw(&png, &report)?;
    println!("wrote {} and {}", json.display(), png.display());
    Ok(())
}

fn print_problems(report: &Report, prefix: &str) {
    if report.problems.is_empty() {
        println!("{prefix}verdict: no problem found");
    }
    for p in &report.problems {
        let level = match p.severity {
            Severity::Warning => "warning",
            Severity::Info => "note",
        };
        println!("{prefix}{level} [{}]: {}", p.code, p.message);
        println!("{prefix}  -> {}", p.advice);
    }
}

/// The check's warnings at the start of `nerf train` (notes stay quiet); a check that cannot
/// run is itself only a note.
pub fn warn_at_start(path: &Path, data: &nerf_colmap::Dataset) {
    match nerf_train::check_capture(path, data, &CheckOptions::default()) {
        Ok((report, _)) => {
            for p in report
                .problems
                .iter()
                .filter(|p| p.severity == Severity::Warning)
            {
                eprintln!("check: {} [{}]", p.message, p.code);
                eprintln!("check:   -> {}", p.advice);
            }
        }
        Err(e) => eprintln!("check: skipped ({e})"),
    }
}

/// `check.png`: the view directions around the centre (azimuth against elevation; training
/// cameras blue, held-out orange, flagged red, the largest uncovered cone's axis a cross) and
/// each image's sharpness and exposure.
fn draw(path: &Path, report: &Report) -> Result<()> {
    crate::plot::ensure_font()?;
    let err = |e: &dyn std::fmt::Display| anyhow::anyhow!("{}: {e}", path.display());
    let root = BitMapBackend::new(path, (1400, 560)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| err(&e))?;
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
            .map_err(|e| err(&e))?;
        chart
            .configure_mesh()
            .x_desc("azimuth (degrees)")
            .y_desc("elevation (degrees)")
            .draw()
            .map_err(|e| err(&e))?;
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
        chart.draw_series(points).map_err(|e| err(&e))?;
        if let Some(c) = &report.coverage {
            let d = c.gap_direction;
            chart
                .draw_series([Cross::new(
                    (d.azimuth, d.elevation),
                    10,
                    BLACK.stroke_width(3),
                )])
                .map_err(|e| err(&e))?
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
                .map_err(|e| err(&e))?;
        } else {
            chart
                .draw_series([Text::new(
                    "(not around a centre: forward-facing or walk-through)",
                    (-170.0, 80.0),
                    ("sans-serif", 14),
                )])
                .map_err(|e| err(&e))?;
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
        .map_err(|e| err(&e))?;
    chart
        .configure_mesh()
        .x_desc("image (dataset order)")
        .disable_x_mesh()
        .draw()
        .map_err(|e| err(&e))?;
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
        .map_err(|e| err(&e))?;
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
        .map_err(|e| err(&e))?;
    root.present().map_err(|e| err(&e))?;
    Ok(())
}
