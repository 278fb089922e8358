//! `nerf process`: photos or videos -> a capture (images/, sparse/0/) through the real COLMAP
//! program, then the capture's check and the command to train it.

use std::io::IsTerminal;
use std::path::PathBuf;

use anyhow::Result;
use indicatif::ProgressBar;
use nerf_process::{Matcher, ProcessOptions, Stage, StageRecord};

/// Below this share of the images registered, the summary is red; below the next, yellow.
const RED_BELOW: f64 = 0.4;
const YELLOW_BELOW: f64 = 0.8;

/// Which pairs of images COLMAP matches.
#[derive(Debug, Clone, Copy, clap::ValueEnum)]
pub enum MatcherArg {
    /// Exhaustive for up to 100 photos; sequential for videos and more photos.
    Auto,
    /// Every pair: the most robust, and the slowest (pairs grow with the square).
    Exhaustive,
    /// Each image with its neighbours in name order, plus keyframes matched all with all.
    Sequential,
}

/// The stages, each skipped on a re-run when its outputs exist and its options are
/// unchanged (--force redoes them):
///
///   1. images: frames from videos (about --frames, the sharpest of each stretch, repeats of
///      a camera standing still left out; ffprobe's rotation applied), photos made upright
///      (EXIF orientation) and resized to --max-size, under their own names;
///   2. features: COLMAP's feature_extractor, one camera per video and per group of photos
///      of one size and EXIF camera (OPENCV for cameras 30 or more images share,
///      SIMPLE_RADIAL for fewer, unless --camera-model);
///   3. matching: exhaustive for up to 100 photos, sequential for videos and more;
///   4. mapping: COLMAP's mapper; the largest model is kept as sparse/0;
///   5. undistortion, only with --undistort.
///
/// Then the capture is checked (check.json, check.png, as `nerf check`) and the command to
/// train it is printed. COLMAP runs headless and on the CPU; its whole output goes to
/// CAPTURE/colmap.log, what ran (options, versions, seconds per stage, what registered) to
/// CAPTURE/process.json. Needs Debian's `colmap` package, and `ffmpeg` for videos.
#[derive(Debug, clap::Args)]
#[command(verbatim_doc_comment)]
pub struct ProcessArgs {
    /// Folders of photos, photo files, or videos (mp4, mov, anything ffmpeg reads); several
    /// videos of one scene make one capture.
    #[arg(required = true, value_name = "INPUT")]
    inputs: Vec<PathBuf>,
    /// The capture folder to write (new, or one nerf process made: it resumes).
    #[arg(long)]
    out: PathBuf,
    /// About how many frames to take from the videos, all together.
    #[arg(long, default_value_t = 150)]
    frames: usize,
    /// The longest side of the capture's images, pixels (larger photos are resized).
    #[arg(long, default_value_t = 1600)]
    max_size: u32,
    /// COLMAP's camera model for every camera (OPENCV, SIMPLE_RADIAL, PINHOLE, ...).
    #[arg(long)]
    camera_model: Option<String>,
    /// Which pairs of images to match.
    #[arg(long, value_enum, default_value_t = MatcherArg::Auto)]
    matcher: MatcherArg,
    /// SIFT features per image (more: slower matching, sometimes more images registered).
    #[arg(long, default_value_t = 4096)]
    max_features: u32,
    /// Sequential matching: how many following images each one is matched with.
    #[arg(long, default_value_t = 10)]
    overlap: usize,
    /// Undistort the images (PINHOLE cameras) instead of keeping the lens distortion in the
    /// model (nerf train handles OPENCV distortion).
    #[arg(long)]
    undistort: bool,
    /// Redo every stage.
    #[arg(long)]
    force: bool,
    /// The COLMAP program.
    #[arg(long, default_value = "colmap")]
    colmap: PathBuf,
    /// The ffmpeg program (ffprobe is looked for beside it).
    #[arg(long, default_value = "ffmpeg")]
    ffmpeg: PathBuf,
}

/// Progress bars per stage.
struct Bars {
    bar: Option<ProgressBar>,
}

impl nerf_process::Observer for Bars {
    fn started(&mut self, stage: Stage, total: u64) {
        if let Some(b) = self.bar.take() {
            b.finish_and_clear();
        }
        let bar = crate::progress::bar(total, "");
        bar.set_message(stage.to_string());
        self.bar = Some(bar);
    }

    fn progress(&mut self, _stage: Stage, done: u64, total: u64) {
        if let Some(b) = &self.bar {
            b.set_length(total);
            b.set_position(done);
        }
    }

    fn finished(&mut self, record: &StageRecord) {
        if let Some(b) = self.bar.take() {
            b.finish_and_clear();
        }
        if record.skipped {
            eprintln!("{}: done before, skipped", record.stage);
        } else {
            eprintln!("{}: {:.1} s", record.stage, record.seconds);
        }
    }

    fn warning(&mut self, message: &str) {
        match &self.bar {
            Some(b) => b.suspend(|| eprintln!("warning: {message}")),
            None => eprintln!("warning: {message}"),
        }
    }
}

fn ffprobe_beside(ffmpeg: &std::path::Path) -> PathBuf {
    match ffmpeg.parent().filter(|p| !p.as_os_str().is_empty()) {
        Some(dir) => dir.join("ffprobe"),
        None => "ffprobe".into(),
    }
}

pub fn run(args: &ProcessArgs) -> Result<()> {
    let mut options = ProcessOptions::new(args.inputs.clone(), args.out.clone());
    options.frames = args.frames.max(1);
    options.max_size = args.max_size;
    options.camera_model = args.camera_model.clone();
    options.matcher = match args.matcher {
        MatcherArg::Auto => Matcher::Auto,
        MatcherArg::Exhaustive => Matcher::Exhaustive,
        MatcherArg::Sequential => Matcher::Sequential,
    };
    options.max_features = args.max_features;
    options.overlap = args.overlap.max(1);
    options.undistort = args.undistort;
    options.force = args.force;
    options.colmap = args.colmap.clone();
    options.ffmpeg = args.ffmpeg.clone();
    options.ffprobe = ffprobe_beside(&args.ffmpeg);
    if let Some(model) = &args.camera_model
        && nerf_colmap::CameraModel::from_name(model).is_none()
    {
        anyhow::bail!(
            "--camera-model {model}: not a COLMAP camera model (one of {})",
            nerf_colmap::CameraModel::all()
                .iter()
                .map(|m| m.name())
                .collect::<Vec<_>>()
                .join(", ")
        );
    }
    let mut bars = Bars { bar: None };
    let record = nerf_process::process(&options, &mut bars)?;
    if let Some(b) = bars.bar.take() {
        b.finish_and_clear();
    }
    let fraction = record.registered_fraction();
    let colour = std::io::stdout().is_terminal();
    let (start, end) = match (colour, fraction) {
        (false, _) => ("", ""),
        (true, f) if f < RED_BELOW => ("\x1b[31m", "\x1b[0m"),
        (true, f) if f < YELLOW_BELOW => ("\x1b[33m", "\x1b[0m"),
        (true, _) => ("\x1b[32m", "\x1b[0m"),
    };
    let verdict = match fraction {
        f if f < RED_BELOW => "too few to train well",
        f if f < YELLOW_BELOW => "some views missing",
        _ => "good",
    };
    println!(
        "{start}registered {} of {} images ({:.0} %): {verdict}{end}{}",
        record.registered,
        record.given,
        100.0 * fraction,
        record
            .reprojection_error_px
            .map(|e| format!("; mean reprojection error {e:.2} px"))
            .unwrap_or_default()
    );
    if record.models.len() > 1 {
        println!(
            "COLMAP made {} separate models ({}); the largest is kept",
            record.models.len(),
            record
                .models
                .iter()
                .map(|m| m.images.to_string())
                .collect::<Vec<_>>()
                .join(", ")
        );
    }
    if record.repeated_frames > 0 {
        println!(
            "{} video frames left out: the camera stood still",
            record.repeated_frames
        );
    }
    for u in record.unregistered.iter().take(20) {
        println!("  not registered: {}: {}", u.name, u.reason);
    }
    if record.unregistered.len() > 20 {
        println!(
            "  ... and {} more (CAPTURE/process.json lists them all)",
            record.unregistered.len() - 20
        );
    }
    let seconds: Vec<String> = record
        .stages
        .iter()
        .map(|s| format!("{} {:.0} s", s.stage, s.seconds))
        .collect();
    println!(
        "stages: {}; total {:.0} s",
        seconds.join(", "),
        record.total_seconds
    );
    println!("wrote {}", args.out.display());
    crate::check::check_into(&args.out, &args.out, None)?;
    println!(
        "next: nerf train --data {} --out {}",
        args.out.display(),
        suggested_run(&args.out).display()
    );
    Ok(())
}

/// `runs/NAME` for a capture folder named NAME.
fn suggested_run(capture: &std::path::Path) -> PathBuf {
    let name = capture
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_else(|| "capture".into());
    PathBuf::from("runs").join(name)
}
