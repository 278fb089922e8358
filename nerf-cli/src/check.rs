//! `nerf check`: what is wrong with a capture, before training (a table, `check.json`,
//! `check.png`); and the same check's warnings at the start of `nerf train`.

use std::path::{Path, PathBuf};

use anyhow::Result;
use nerf_check::{CheckOptions, Severity};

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

pub fn run(args: &CheckArgs) -> Result<()> {
    check_into(&args.data, &args.out, args.downscale).map(|_| ())
}

/// Checks the dataset at `data`, prints the table and writes `check.json` and `check.png`
/// into `out`.
pub fn check_into(
    data_path: &Path,
    out: &Path,
    downscale: Option<u32>,
) -> Result<nerf_check::Report> {
    let cameras = crate::progress::load(data_path, 1, [1.0; 3], true, None)?;
    let width = cameras
        .views
        .iter()
        .map(|v| v.intrinsics.width)
        .max()
        .unwrap_or(1);
    let downscale = downscale.unwrap_or(width.div_ceil(CHECK_WIDTH)).max(1);
    let data = crate::progress::load(data_path, downscale, [1.0; 3], false, None)?;
    let (report, kind) = nerf_train::check_capture(data_path, &data, &CheckOptions::default())?;
    println!(
        "{}: {} images ({} training, {} held out), scene {kind}, checked at 1/{downscale}",
        data_path.display(),
        report.images,
        report.train,
        report.test
    );
    print!("{}", report.table(TABLE_ALL));
    crate::files::create_dir(out)?;
    let json = out.join("check.json");
    crate::files::write_atomically(&json, serde_json::to_string_pretty(&report)?.as_bytes())?;
    let png = out.join("check.png");
    nerf_plot::check_plot(&png, &report)?;
    println!("wrote {} and {}", json.display(), png.display());
    Ok(report)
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
