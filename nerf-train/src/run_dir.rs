//! The run folder: every file a run leaves, named and written in one place, so that a program
//! using this crate makes, resumes and evaluates folders that `nerf eval`, `nerf render` and
//! `nerf view` read.
//!
//! ```text
//! RUN/run.json             the folder's format version
//! RUN/checkpoint.npz       the model, optimizer states and training state
//! RUN/config.toml          the configuration, every field documented
//! RUN/log.csv              one row per logged step (kept across resumes)
//! RUN/train.json           what a finished run did (TrainRecord)
//! RUN/refined_cameras.json the training cameras' refined poses (pose refinement only)
//! RUN/eval/metrics.json    held-out scores (RunEvaluation)
//! RUN/curve.png, poses.png plots (drawn by the command line)
//! ```
//!
//! Folders written before `run.json` existed are format 0 and open as before.

use std::io::Write;
use std::path::{Path, PathBuf};

use ndarray::Array3;
use nerf_data::Dataset;
use nerf_model::{Rendered, Saved, checkpoint_path};
use serde::{Deserialize, Serialize};

use crate::{
    EvalReport, LogRow, Observer, ObserverError, RunSummary, TrainConfig, TrainError, TrainRecord,
    TrainState, TrainedRun, Trainer, ViewAppearance, ViewCodes, ViewScore,
};

/// The run folder format this version writes (and the newest it reads).
pub const RUN_FORMAT: u32 = 1;

/// The format file's name inside a run folder.
pub const RUN_FILE: &str = "run.json";

/// `RUN/run.json`.
#[derive(Debug, Serialize, Deserialize)]
struct RunFile {
    format: u32,
}

/// A run folder: `run.json` (its format version), `checkpoint.npz`, `config.toml`,
/// `log.csv`, `train.json`, `refined_cameras.json`, `eval/metrics.json`, and the plots
/// `curve.png` and `poses.png`, each named by a method here.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RunDir {
    root: PathBuf,
    format: u32,
}

fn io_error(path: &Path, what: &str, e: impl std::fmt::Display) -> TrainError {
    TrainError::Data(format!("{}: cannot {what}: {e}", path.display()))
}

impl RunDir {
    /// Creates the folder `root` (and its parents) for a new run, or opens it when it is
    /// already a run folder, and records the format.
    ///
    /// # Errors
    /// [`TrainError::Data`] when the folder cannot be made or written, or holds a run of a
    /// newer format.
    pub fn create(root: impl Into<PathBuf>) -> Result<Self, TrainError> {
        let root = root.into();
        std::fs::create_dir_all(&root).map_err(|e| io_error(&root, "create", e))?;
        let dir = Self::open(&root)?;
        if dir.format == RUN_FORMAT && dir.format_file().is_file() {
            return Ok(dir);
        }
        let text = serde_json::to_string_pretty(&RunFile { format: RUN_FORMAT })
            .map_err(|e| io_error(&root, "write run.json", e))?;
        nerf_fs::write_bytes(&dir.format_file(), text.as_bytes())
            .map_err(|e| io_error(&dir.format_file(), "write", e))?;
        Ok(Self {
            root,
            format: RUN_FORMAT,
        })
    }

    /// The run folder `root` as a new run will make it, without touching the disk
    /// ([`RunDir::create`] makes it).
    pub fn planned(root: impl Into<PathBuf>) -> Self {
        Self {
            root: root.into(),
            format: RUN_FORMAT,
        }
    }

    /// Opens the existing run folder `root`: its format is that of `run.json`, or 0 for a
    /// folder written before it.
    ///
    /// # Errors
    /// [`TrainError::Data`] when `root` is not a folder, or its `run.json` does not read or
    /// names a newer format than this version reads.
    pub fn open(root: impl Into<PathBuf>) -> Result<Self, TrainError> {
        let root = root.into();
        if !root.is_dir() {
            return Err(TrainError::Data(format!(
                "{}: no such run folder",
                root.display()
            )));
        }
        let file = root.join(RUN_FILE);
        let format = match std::fs::read_to_string(&file) {
            Ok(text) => {
                serde_json::from_str::<RunFile>(&text)
                    .map_err(|e| {
                        TrainError::Data(format!("{}: not a run format file: {e}", file.display()))
                    })?
                    .format
            }
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => 0,
            Err(e) => return Err(io_error(&file, "read", e)),
        };
        if format > RUN_FORMAT {
            return Err(TrainError::Data(format!(
                "{}: a run folder of format {format}, written by a newer nerf-rs (this one reads up to {RUN_FORMAT})",
                root.display()
            )));
        }
        Ok(Self { root, format })
    }

    /// The folder.
    pub fn root(&self) -> &Path {
        &self.root
    }

    /// Its format: [`RUN_FORMAT`], or 0 for a folder without `run.json`.
    pub fn format(&self) -> u32 {
        self.format
    }

    /// `RUN/run.json`.
    pub fn format_file(&self) -> PathBuf {
        self.root.join(RUN_FILE)
    }

    /// `RUN/checkpoint.npz`.
    pub fn checkpoint(&self) -> PathBuf {
        checkpoint_path(&self.root)
    }

    /// `RUN/config.toml`.
    pub fn config_file(&self) -> PathBuf {
        self.root.join("config.toml")
    }

    /// `RUN/log.csv`.
    pub fn log_file(&self) -> PathBuf {
        self.root.join("log.csv")
    }

    /// `RUN/train.json`.
    pub fn record_file(&self) -> PathBuf {
        self.root.join("train.json")
    }

    /// `RUN/refined_cameras.json`.
    pub fn refined_cameras_file(&self) -> PathBuf {
        self.root.join("refined_cameras.json")
    }

    /// `RUN/curve.png`.
    pub fn curve_file(&self) -> PathBuf {
        self.root.join("curve.png")
    }

    /// `RUN/poses.png`.
    pub fn poses_file(&self) -> PathBuf {
        self.root.join("poses.png")
    }

    /// `RUN/eval`, where evaluations go unless told otherwise.
    pub fn eval_dir(&self) -> PathBuf {
        self.root.join("eval")
    }

    /// The trained model and its state.
    ///
    /// # Errors
    /// [`TrainError::Model`] for a missing or invalid checkpoint.
    pub fn trained(&self) -> Result<TrainedRun, TrainError> {
        TrainedRun::open(&self.root)
    }

    /// The checkpoint and its training state, for [`Trainer::resume_with`].
    ///
    /// # Errors
    /// As [`crate::open_to_resume`].
    pub fn to_resume(&self) -> Result<(Saved, TrainState), TrainError> {
        crate::open_to_resume(&self.root)
    }

    /// Writes `config` as `config.toml` (every field with its documentation); the text.
    ///
    /// # Errors
    /// [`TrainError::Data`] when it cannot be written.
    pub fn write_config(&self, config: &TrainConfig) -> Result<String, TrainError> {
        self.write_config_noted(config, &[])
    }

    /// [`RunDir::write_config`] with `notes` (what was chosen from the cameras, from
    /// [`crate::Trainer::sizing`]) as comments at the top.
    ///
    /// # Errors
    /// As [`RunDir::write_config`].
    pub fn write_config_noted(
        &self,
        config: &TrainConfig,
        notes: &[String],
    ) -> Result<String, TrainError> {
        let mut text = config.to_documented_toml()?;
        if !notes.is_empty() {
            let noted: String = notes
                .iter()
                .map(|n| format!("# Chosen automatically: {n}.\n"))
                .collect();
            text = format!("{noted}{text}");
        }
        let path = self.config_file();
        nerf_fs::write_bytes(&path, text.as_bytes()).map_err(|e| io_error(&path, "write", e))?;
        Ok(text)
    }

    /// The observer that keeps `log.csv` for the run of `state`: a new log for a run at its
    /// first step, else the rows up to the checkpoint (a resumed run continues its log).
    ///
    /// # Errors
    /// [`TrainError::Data`] when the log cannot be written.
    pub fn log(&self, state: &TrainState) -> Result<RunLog, TrainError> {
        let path = self.log_file();
        let fresh = state.step == 0 && state.restarts == 0;
        if fresh {
            nerf_fs::write_bytes(&path, b"").map_err(|e| io_error(&path, "write", e))?;
        }
        let rows = crate::log_up_to(&path, state.restarts, state.step)?;
        let file = std::fs::OpenOptions::new()
            .append(true)
            .open(&path)
            .map_err(|e| io_error(&path, "open", e))?;
        Ok(RunLog { path, file, rows })
    }

    /// Writes `train.json` for a finished run; the record.
    ///
    /// # Errors
    /// [`TrainError::Data`] when it cannot be written.
    pub fn write_record(&self, summary: &RunSummary) -> Result<TrainRecord, TrainError> {
        let record = TrainRecord::from(summary);
        let path = self.record_file();
        let text =
            serde_json::to_string_pretty(&record).map_err(|e| io_error(&path, "write", e))?;
        nerf_fs::write_bytes(&path, text.as_bytes()).map_err(|e| io_error(&path, "write", e))?;
        Ok(record)
    }

    /// Writes `refined_cameras.json` when `trainer` refines its poses; the file written.
    ///
    /// # Errors
    /// [`TrainError::Dataset`] when it cannot be written.
    pub fn write_refined_cameras(&self, trainer: &Trainer) -> Result<Option<PathBuf>, TrainError> {
        let Some(cameras) = trainer.refined_cameras() else {
            return Ok(None);
        };
        let path = self.refined_cameras_file();
        cameras.write(&path)?;
        Ok(Some(path))
    }

    /// Writes an evaluation's `metrics.json` into `dir` (made if missing); the file.
    ///
    /// # Errors
    /// [`TrainError::Data`] when it cannot be written.
    pub fn write_metrics(
        &self,
        dir: &Path,
        metrics: &serde_json::Value,
    ) -> Result<PathBuf, TrainError> {
        std::fs::create_dir_all(dir).map_err(|e| io_error(dir, "create", e))?;
        let path = dir.join("metrics.json");
        let text =
            serde_json::to_string_pretty(metrics).map_err(|e| io_error(&path, "write", e))?;
        nerf_fs::write_bytes(&path, text.as_bytes()).map_err(|e| io_error(&path, "write", e))?;
        Ok(path)
    }
}

/// The observer that appends every log row to `log.csv` (and keeps them, for plots).
#[derive(Debug)]
pub struct RunLog {
    path: PathBuf,
    file: std::fs::File,
    rows: Vec<LogRow>,
}

impl RunLog {
    /// The rows so far, those of earlier resumes included.
    pub fn rows(&self) -> &[LogRow] {
        &self.rows
    }

    /// `RUN/log.csv`.
    pub fn path(&self) -> &Path {
        &self.path
    }
}

impl Observer for RunLog {
    fn on_log(&mut self, row: &LogRow) -> Result<(), ObserverError> {
        writeln!(self.file, "{}", row.to_csv())
            .map_err(|e| format!("{}: cannot write: {e}", self.path.display()))?;
        self.rows.push(row.clone());
        Ok(())
    }
}

/// What to score of a trained run: a split of its dataset.
#[derive(Debug, Clone, PartialEq)]
pub struct EvalRequest {
    /// `test` (the held-out views, as training chose them), `train`, or a split name.
    pub split: String,
    /// Only the first views of the split.
    pub limit: Option<usize>,
    /// The downscale the dataset was loaded at.
    pub downscale: u32,
    /// The appearance code each view renders with (runs with codes).
    pub appearance: ViewAppearance,
}

impl EvalRequest {
    /// The views of `data` (loaded from `data_path`) it scores, in order.
    ///
    /// # Errors
    /// [`TrainError::Dataset`] for an unknown split.
    pub fn views(&self, data: &Dataset, data_path: &Path) -> Result<Vec<usize>, TrainError> {
        let mut views = data.split(&self.split, data_path)?;
        if let Some(k) = self.limit {
            views.truncate(k.max(1));
        }
        Ok(views)
    }
}

impl Default for EvalRequest {
    fn default() -> Self {
        Self {
            split: "test".into(),
            limit: None,
            downscale: 1,
            appearance: ViewAppearance::Auto,
        }
    }
}

/// What `metrics.json` says of the evaluation besides its scores.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct MetricsHeader {
    /// The run folder.
    pub run: PathBuf,
    /// The dataset.
    pub data: PathBuf,
    /// The split scored.
    pub split: String,
    /// The preset trained (`imported` for imported weights).
    pub preset: String,
    /// Steps trained.
    pub steps: u64,
    /// The downscale.
    pub downscale: u32,
    /// Whether the marcher skipped empty space (none: the run does not march).
    pub occupancy_grid: Option<bool>,
    /// The appearance choice (runs with codes).
    pub appearance: Option<String>,
    /// How far each view's code moves from the mean toward its neighbours' blend (runs with codes).
    pub appearance_weight: Option<f64>,
    /// The first view's width.
    pub width: u32,
    /// The first view's height.
    pub height: u32,
}

/// A trained run scored on a split ([`evaluate_run`]).
#[derive(Debug, Clone, PartialEq)]
pub struct RunEvaluation {
    /// The per-view scores.
    pub report: EvalReport,
    /// What was scored.
    pub header: MetricsHeader,
}

impl RunEvaluation {
    /// The evaluation as `metrics.json` holds it.
    pub fn to_json(&self) -> serde_json::Value {
        let header = serde_json::to_value(&self.header).unwrap_or(serde_json::Value::Null);
        self.report.to_json(header)
    }
}

/// Scores `run` (the run folder `dir`) on `request.split` of `data` (loaded from `data_path`
/// at `request.downscale`, less the run's excluded images: [`TrainedRun::dataset`]); `each`
/// sees every view's score, render and ground truth as it is done.
///
/// # Errors
/// [`TrainError::Data`] for an unknown split, or an empty one; as [`crate::evaluate`].
pub fn evaluate_run(
    dir: &RunDir,
    run: &TrainedRun,
    data_path: &Path,
    data: &Dataset,
    request: &EvalRequest,
    each: impl FnMut(&ViewScore, &Rendered, &Array3<f32>) -> Result<(), ObserverError>,
) -> Result<RunEvaluation, TrainError> {
    let views = request.views(data, data_path)?;
    let first = *views
        .first()
        .ok_or_else(|| TrainError::Data(format!("the split {:?} has no views", request.split)))?;
    let codes = ViewCodes::of_training_views(&run.model, data, request.appearance)?;
    let weight = codes.as_ref().map(ViewCodes::weight);
    let report = crate::evaluate_appearance(
        &run.model,
        data,
        &views,
        request.downscale,
        codes.as_ref(),
        each,
    )?;
    let k = &data.views[first].intrinsics;
    let appearance = run.model.config().appearance;
    let header = MetricsHeader {
        run: dir.root().to_path_buf(),
        data: data_path.to_path_buf(),
        split: request.split.clone(),
        preset: run.preset_name(),
        steps: run.steps(),
        downscale: request.downscale,
        occupancy_grid: run.model.marcher().map(|m| !m.dense()),
        appearance: appearance.map(|_| request.appearance.name().to_string()),
        appearance_weight: appearance.map(|_| weight.unwrap_or(0.0)),
        width: k.width,
        height: k.height,
    };
    Ok(RunEvaluation { report, header })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_new_folder_records_its_format_and_an_old_one_opens_as_format_0() {
        let tmp = tempfile::tempdir().unwrap();
        let new = RunDir::create(tmp.path().join("a/b")).unwrap();
        assert_eq!(new.format(), RUN_FORMAT);
        assert!(new.format_file().is_file());
        assert_eq!(RunDir::open(new.root()).unwrap().format(), RUN_FORMAT);
        let old = tmp.path().join("old");
        std::fs::create_dir(&old).unwrap();
        assert_eq!(RunDir::open(&old).unwrap().format(), 0);
        // Creating over an old folder upgrades its format file.
        assert_eq!(RunDir::create(&old).unwrap().format(), RUN_FORMAT);
    }

    #[test]
    fn a_newer_or_unreadable_format_and_a_missing_folder_are_named() {
        let tmp = tempfile::tempdir().unwrap();
        std::fs::write(tmp.path().join(RUN_FILE), r#"{"format": 99}"#).unwrap();
        let e = RunDir::open(tmp.path()).unwrap_err().to_string();
        assert!(e.contains("format 99") && e.contains("newer"), "{e}");
        std::fs::write(tmp.path().join(RUN_FILE), "{").unwrap();
        let e = RunDir::open(tmp.path()).unwrap_err().to_string();
        assert!(e.contains("run.json"), "{e}");
        let e = RunDir::open(tmp.path().join("none"))
            .unwrap_err()
            .to_string();
        assert!(e.contains("no such run folder"), "{e}");
    }
}
