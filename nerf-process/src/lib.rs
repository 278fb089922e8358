//! From photos or videos to a capture `nerf train --data CAPTURE` takes: `images/`,
//! `sparse/0/`, `process.json` (what ran, with which options and versions, how long each
//! stage took, what was registered) and `colmap.log`.
//!
//! The stages, each skipped when its outputs exist and its options are unchanged:
//! 1. [`Stage::Images`]: frames picked from videos ([`video`]), photos made upright and
//!    resized ([`photos`]);
//! 2. [`Stage::Features`]: COLMAP's `feature_extractor`, one camera per video or per group of
//!    photos of one size and EXIF camera;
//! 3. [`Stage::Matching`]: exhaustive for few photos, sequential (with loop keyframes) for
//!    video and many photos ([`colmap::Matcher`]);
//! 4. [`Stage::Mapping`]: COLMAP's `mapper`, the largest model kept as `sparse/0`;
//! 5. [`Stage::Undistortion`] (only when asked): `image_undistorter`.
//!
//! COLMAP runs headless (`QT_QPA_PLATFORM=offscreen`) with its GPU options off, under the
//! option names the installed version accepts. While a run is under way the capture holds
//! [`IN_PROGRESS`], which the dataset loaders refuse; an interrupted run resumes.
#![deny(missing_docs)]

pub mod colmap;
mod error;
pub mod inputs;
pub mod photos;
mod record;
pub mod tools;
pub mod video;

use std::path::{Path, PathBuf};
use std::time::Instant;

pub use colmap::{CameraGroup, Matcher};
pub use error::ProcessError;
pub use inputs::{Inputs, classify};
pub use photos::PreparedImage;
pub use record::{ProcessRecord, StageRecord, Unregistered};
pub use tools::{Colmap, Ffmpeg, Log};

/// The marker file a capture holds while `nerf process` works on it.
pub const IN_PROGRESS: &str = nerf_data::PROCESS_IN_PROGRESS;
/// The record of a processed capture.
pub const RECORD: &str = "process.json";
/// COLMAP's whole output.
pub const LOG: &str = "colmap.log";

/// The stages of processing, in order.
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, serde::Serialize, serde::Deserialize,
)]
#[serde(rename_all = "lowercase")]
pub enum Stage {
    /// Frames from videos, photos upright and resized.
    Images,
    /// COLMAP feature extraction.
    Features,
    /// COLMAP matching.
    Matching,
    /// COLMAP mapping.
    Mapping,
    /// COLMAP undistortion.
    Undistortion,
}

impl std::fmt::Display for Stage {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Self::Images => "images",
            Self::Features => "feature extraction",
            Self::Matching => "matching",
            Self::Mapping => "mapping",
            Self::Undistortion => "undistortion",
        })
    }
}

/// What to make and how.
#[derive(Debug, Clone, PartialEq)]
pub struct ProcessOptions {
    /// Folders of photos, photo files, videos.
    pub inputs: Vec<PathBuf>,
    /// The capture folder to write.
    pub out: PathBuf,
    /// About how many frames to take from all videos together.
    pub frames: usize,
    /// The long side of the capture's images is at most this many pixels.
    pub max_size: u32,
    /// COLMAP's camera model for every camera; `None`: OPENCV for cameras many images share
    /// (a video), SIMPLE_RADIAL for fewer.
    pub camera_model: Option<String>,
    /// Which pairs to match.
    pub matcher: Matcher,
    /// SIFT features per image.
    pub max_features: u32,
    /// Sequential matching's window.
    pub overlap: usize,
    /// Undistort the images (PINHOLE cameras) instead of keeping the distortion.
    pub undistort: bool,
    /// Redo every stage.
    pub force: bool,
    /// COLMAP's random seed.
    pub seed: u64,
    /// The COLMAP binary.
    pub colmap: PathBuf,
    /// The ffmpeg binary.
    pub ffmpeg: PathBuf,
    /// The ffprobe binary.
    pub ffprobe: PathBuf,
}

impl ProcessOptions {
    /// The defaults for `inputs` into `out`.
    pub fn new(inputs: Vec<PathBuf>, out: PathBuf) -> Self {
        Self {
            inputs,
            out,
            frames: 150,
            max_size: 1600,
            camera_model: None,
            matcher: Matcher::Auto,
            max_features: 4096,
            overlap: 10,
            undistort: false,
            force: false,
            seed: 0,
            colmap: "colmap".into(),
            ffmpeg: "ffmpeg".into(),
            ffprobe: "ffprobe".into(),
        }
    }
}

/// What a run reports while it works.
pub trait Observer {
    /// A stage begins (`total` units of work, 0 when unknown).
    fn started(&mut self, _stage: Stage, _total: u64) {}
    /// Work done in the current stage.
    fn progress(&mut self, _stage: Stage, _done: u64, _total: u64) {}
    /// A stage ended (or was skipped: `record.skipped`).
    fn finished(&mut self, _record: &StageRecord) {}
    /// Something the user should know that does not stop the run.
    fn warning(&mut self, _message: &str) {}
}

impl Observer for () {}

/// The capture's layout.
#[derive(Debug, Clone)]
pub struct CapturePaths {
    /// The capture folder.
    pub root: PathBuf,
}

impl CapturePaths {
    /// The images the model describes.
    pub fn images(&self) -> PathBuf {
        self.root.join("images")
    }
    /// The model.
    pub fn model(&self) -> PathBuf {
        self.root.join("sparse").join("0")
    }
    /// COLMAP's working folder (database, every model, distorted images).
    pub fn work(&self) -> PathBuf {
        self.root.join("colmap")
    }
    /// The images COLMAP reads: `images/`, or the distorted ones when undistorting.
    pub fn colmap_images(&self, undistort: bool) -> PathBuf {
        if undistort {
            self.work().join("distorted")
        } else {
            self.images()
        }
    }
    /// The database.
    pub fn database(&self) -> PathBuf {
        self.work().join("database.db")
    }
    /// The record.
    pub fn record(&self) -> PathBuf {
        self.root.join(RECORD)
    }
    /// The marker of a run under way.
    pub fn marker(&self) -> PathBuf {
        self.root.join(IN_PROGRESS)
    }
}

/// Refuses an `out` that is neither empty, a capture, nor an interrupted one, and inputs
/// inside the folders a run replaces.
///
/// # Errors
/// [`ProcessError::Output`].
pub fn check_out(options: &ProcessOptions) -> Result<(), ProcessError> {
    let paths = CapturePaths {
        root: options.out.clone(),
    };
    let out = &options.out;
    if out.exists() && !out.is_dir() {
        return Err(ProcessError::Output {
            path: out.clone(),
            message: "exists and is not a folder".into(),
        });
    }
    let non_empty = std::fs::read_dir(out).is_ok_and(|mut d| d.next().is_some());
    if non_empty && !paths.record().is_file() && !paths.marker().is_file() {
        return Err(ProcessError::Output {
            path: out.clone(),
            message:
                "not empty, and not a capture made by nerf process: name a new folder for --out"
                    .into(),
        });
    }
    let replaced = [paths.images(), paths.work(), paths.root.join("sparse")];
    for input in &options.inputs {
        let input = std::path::absolute(input).map_err(|e| ProcessError::io(input, e))?;
        for r in &replaced {
            let r = std::path::absolute(r).map_err(|e| ProcessError::io(r, e))?;
            if input.starts_with(&r) {
                return Err(ProcessError::Output {
                    path: out.clone(),
                    message: format!(
                        "the input {} lies inside {}, which processing replaces: copy the photos elsewhere or name another --out",
                        input.display(),
                        r.display()
                    ),
                });
            }
        }
    }
    Ok(())
}

/// Makes the capture: every stage in order, skipping those already done with the same
/// options; writes `process.json` after each.
///
/// # Errors
/// Any stage's [`ProcessError`]; the capture keeps [`IN_PROGRESS`] so that a re-run resumes.
pub fn process(
    options: &ProcessOptions,
    observer: &mut dyn Observer,
) -> Result<ProcessRecord, ProcessError> {
    let start = Instant::now();
    check_out(options)?;
    let inputs = classify(&options.inputs)?;
    for (path, why) in &inputs.skipped {
        observer.warning(&format!("{}: skipped, {why}", path.display()));
    }
    // Every program needed, before any work.
    let mut colmap = Colmap::find(&options.colmap)?;
    let ffmpeg = if inputs.videos.is_empty() {
        None
    } else {
        Some(Ffmpeg::find(&options.ffmpeg, &options.ffprobe)?)
    };
    let paths = CapturePaths {
        root: options.out.clone(),
    };
    std::fs::create_dir_all(paths.work()).map_err(|e| ProcessError::io(paths.work(), e))?;
    let previous = if options.force {
        None
    } else {
        ProcessRecord::read(&paths.record())
    };
    nerf_fs::write_bytes(
        &paths.marker(),
        b"nerf process is working on this capture\n",
    )
    .map_err(|e| ProcessError::io(paths.marker(), e))?;
    let log = tools::Log::open(&paths.root.join(LOG))?;
    let mut record = record::run(
        options,
        &inputs,
        &mut colmap,
        ffmpeg.as_ref(),
        &paths,
        previous.as_ref(),
        &log,
        observer,
    )?;
    record.total_seconds = start.elapsed().as_secs_f64();
    record.complete = true;
    record.write(&paths.record())?;
    std::fs::remove_file(paths.marker()).map_err(|e| ProcessError::io(paths.marker(), e))?;
    Ok(record)
}

/// Whether `dir` holds a capture that `nerf process` has not finished.
pub fn in_progress(dir: &Path) -> bool {
    dir.join(IN_PROGRESS).is_file()
}
