//! `nerf check`: what is wrong with a capture, before training (a table, `check.json`,
//! `check.png`); and the same check's warnings at the start of `nerf train`.

use std::path::{Path, PathBuf};

use anyhow::Result;
use nerf_check::{CheckOptions, Report, Severity};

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
    nerf_plot::check_plot(&png, &report)?;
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
pub fn warn_at_start(path: &Path, data: &nerf_data::Dataset) {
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
