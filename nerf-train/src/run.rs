//! A run folder as `nerf train` leaves it: the model with its training state, the schedule
//! flags a command line may lay over a configuration, the log kept across resumes, and the
//! summaries written beside it.

use std::path::{Path, PathBuf};

use nerf_model::{Model, Saved, checkpoint_path};
use serde::Serialize;

use crate::{EvalReport, LOG_HEADER, LogRow, RunSummary, TrainConfig, TrainError, TrainState};

/// A trained model and, when [`crate::Trainer`] made it, what it was trained on.
pub struct TrainedRun {
    /// The model.
    pub model: Model,
    /// The training state (none for imported weights).
    pub state: Option<TrainState>,
}

impl std::fmt::Debug for TrainedRun {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("TrainedRun")
            .field("config", self.model.config())
            .field("state", &self.state)
            .finish_non_exhaustive()
    }
}

impl TrainedRun {
    /// Loads the checkpoint of the run folder `dir`.
    ///
    /// # Errors
    /// [`TrainError::Model`] for a missing or invalid checkpoint.
    pub fn open(dir: &Path) -> Result<Self, TrainError> {
        let saved = Model::load_checkpoint(&checkpoint_path(dir))?;
        let state = TrainState::from_json(&saved.train).ok();
        Ok(Self {
            model: saved.model,
            state,
        })
    }

    /// `given`, else the dataset the run was trained on.
    ///
    /// # Errors
    /// [`TrainError::Data`] when neither is known.
    pub fn data_path(&self, given: Option<&Path>) -> Result<PathBuf, TrainError> {
        match (given, &self.state) {
            (Some(d), _) => Ok(d.to_path_buf()),
            (None, Some(s)) => Ok(s.data.clone()),
            (None, None) => Err(TrainError::Data(
                "this run does not record its dataset: name one".into(),
            )),
        }
    }

    /// `given`, else the training downscale (1 for imported weights).
    pub fn downscale(&self, given: Option<u32>) -> u32 {
        given
            .or(self.state.as_ref().map(|s| s.config.schedule.downscale))
            .unwrap_or(1)
            .max(1)
    }

    /// The preset trained, or `imported`.
    pub fn preset_name(&self) -> String {
        self.state
            .as_ref()
            .map_or_else(|| "imported".into(), |s| s.config.preset.to_string())
    }

    /// The images the run left out of its dataset (`--exclude`).
    pub fn excluded(&self) -> &[String] {
        self.state.as_ref().map_or(&[], |s| &s.excluded)
    }

    /// The dataset at `path` (loaded with `options`) less the images the run left out, so
    /// that its splits are the ones the run was trained and held out with.
    ///
    /// # Errors
    /// [`TrainError::Dataset`] when it does not load or no longer holds an excluded image.
    pub fn dataset(
        &self,
        path: &Path,
        options: &nerf_data::LoadOptions<'_>,
    ) -> Result<nerf_data::Dataset, TrainError> {
        let data = nerf_data::load(path, options)?;
        if self.excluded().is_empty() {
            return Ok(data);
        }
        Ok(data.exclude(self.excluded(), path)?)
    }

    /// Steps trained (0 for imported weights).
    pub fn steps(&self) -> u64 {
        self.state.as_ref().map_or(0, |s| s.step)
    }
}

/// The checkpoint of the run folder `dir` with its training state, ready for
/// [`crate::Trainer::resume_with`]; temporaries a killed writer left are removed first.
///
/// # Errors
/// [`TrainError::Data`] when `dir` has no checkpoint, [`TrainError::Model`] for an invalid
/// one, [`TrainError::Config`] for a checkpoint without a training state.
pub fn open_to_resume(dir: &Path) -> Result<(Saved, TrainState), TrainError> {
    let ckpt = checkpoint_path(dir);
    if !ckpt.is_file() {
        return Err(TrainError::Data(format!(
            "{} does not exist: {} has no checkpoint yet (start a new run there instead)",
            ckpt.display(),
            dir.display()
        )));
    }
    nerf_model::remove_stale_temporaries(dir);
    let saved = Model::load_checkpoint(&ckpt)?;
    let state = TrainState::from_json(&saved.train).map_err(|e| {
        TrainError::Config(format!(
            "{}: not a checkpoint of a trainer (no training state): {e}",
            ckpt.display()
        ))
    })?;
    Ok((saved, state))
}

/// The schedule settings a command line gives over a configuration.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct ScheduleFlags {
    /// Image downscale.
    pub downscale: Option<u32>,
    /// Total steps (alone, it drops a time budget).
    pub steps: Option<u64>,
    /// Minutes (alone, it drops a step budget).
    pub minutes: Option<f64>,
    /// Seed.
    pub seed: Option<u64>,
    /// The kind of scene.
    pub scene: Option<crate::SceneChoice>,
}

impl ScheduleFlags {
    /// Lays the flags over `config` and checks it: the configuration a run starts with. A
    /// `resumed` run keeps its downscale, seed and scene kind: a different one is an error,
    /// not a silent change.
    ///
    /// # Errors
    /// [`TrainError::Config`]: a resumed run's downscale or seed changed, an invalid
    /// configuration, or no budget at all.
    pub fn apply(
        &self,
        config: &mut TrainConfig,
        resumed: bool,
    ) -> Result<crate::CheckedConfig, TrainError> {
        let s = &mut config.schedule;
        let keep = |flag: &str, was: u64, now: Option<u64>| match now {
            Some(now) if resumed && now != was => Err(TrainError::Config(format!(
                "the run was trained with {flag} {was}, not {now} (a resumed run keeps it)"
            ))),
            _ => Ok(()),
        };
        keep(
            "downscale",
            u64::from(s.downscale),
            self.downscale.map(u64::from),
        )?;
        keep("seed", s.seed, self.seed)?;
        if let Some(scene) = self.scene {
            if resumed && scene != config.sampling.scene {
                return Err(TrainError::Config(format!(
                    "the run was trained with scene {}, not {scene} (a resumed run keeps it)",
                    config.sampling.scene
                )));
            }
            config.sampling.scene = scene;
        }
        let s = &mut config.schedule;
        s.downscale = self.downscale.unwrap_or(s.downscale);
        s.seed = self.seed.unwrap_or(s.seed);
        match (self.steps, self.minutes) {
            (Some(n), m) => (s.steps, s.minutes) = (n, m.unwrap_or(0.0)),
            (None, Some(m)) => (s.steps, s.minutes) = (0, m),
            (None, None) => {}
        }
        if config.schedule.steps == 0 && config.schedule.minutes == 0.0 {
            return Err(TrainError::Config(
                "nothing to do: neither a step nor a time budget".into(),
            ));
        }
        Ok(config.clone().check()?)
    }
}

/// The log of a run resumed at (`restarts`, `step`): the rows of `path` up to the
/// checkpoint, the file rewritten to hold only them (a torn last line is dropped), ready for
/// appending.
///
/// # Errors
/// [`TrainError::Data`] when the file cannot be written.
pub fn log_up_to(path: &Path, restarts: u32, step: u64) -> Result<Vec<LogRow>, TrainError> {
    let mut rows = crate::read_log(path);
    rows.retain(|r| r.restart < restarts || (r.restart == restarts && r.step <= step));
    let mut text = String::from(LOG_HEADER);
    text.push('\n');
    for r in &rows {
        text.push_str(&r.to_csv());
        text.push('\n');
    }
    nerf_fs::write_bytes(path, text.as_bytes())
        .map_err(|e| TrainError::Data(format!("{}: cannot write: {e}", path.display())))?;
    Ok(rows)
}

/// `RUN/train.json`: what a finished run did, for `nerf bench` and scripts.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct TrainRecord {
    /// Steps since the last (re)start.
    pub steps: u64,
    /// Training seconds.
    pub seconds: f64,
    /// Restarts.
    pub restarts: u32,
    /// Training rays per second.
    pub rays_per_second: f64,
    /// The final held-out PSNR.
    pub heldout_psnr: Option<f64>,
    /// Views it is over.
    pub heldout_views: usize,
}

impl From<&RunSummary> for TrainRecord {
    fn from(s: &RunSummary) -> Self {
        Self {
            steps: s.steps,
            seconds: s.seconds,
            restarts: s.restarts,
            rays_per_second: s.steps as f64 * s.rays_per_step as f64 / s.seconds.max(1e-9),
            heldout_psnr: s.heldout_psnr,
            heldout_views: s.heldout_views,
        }
    }
}

/// JSON cannot hold infinity: an exact render's PSNR is written `"inf"`.
pub fn finite_or_string(v: f64) -> serde_json::Value {
    if v.is_finite() {
        serde_json::json!(v)
    } else {
        serde_json::json!(v.to_string())
    }
}

impl EvalReport {
    /// The report as `metrics.json` holds it: `views`, the means, seconds and rays per
    /// second, and per view `images` (`view`, `image`, `psnr`, `ssim`, `seconds`), with
    /// the fields of `header` (an object: run, data, split, ...) first.
    pub fn to_json(&self, header: serde_json::Value) -> serde_json::Value {
        let images: Vec<serde_json::Value> = self
            .views
            .iter()
            .map(|v| {
                serde_json::json!({
                    "view": v.view, "image": v.image, "psnr": finite_or_string(v.psnr),
                    "ssim": v.ssim, "seconds": v.seconds,
                })
            })
            .collect();
        let mut json = match header {
            serde_json::Value::Object(m) => m,
            _ => serde_json::Map::new(),
        };
        for (k, v) in [
            ("views", serde_json::json!(images.len())),
            ("mean_psnr", serde_json::json!(self.mean_psnr())),
            ("mean_ssim", serde_json::json!(self.mean_ssim())),
            (
                "seconds_per_image",
                serde_json::json!(self.seconds_per_image()),
            ),
            ("rays_per_second", serde_json::json!(self.rays_per_second())),
            ("images", serde_json::Value::Array(images)),
        ] {
            json.insert(k.into(), v);
        }
        serde_json::Value::Object(json)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::Preset;

    #[test]
    fn flags_set_the_budget_and_guard_a_resumed_run() {
        let mut c = Preset::Tiny.config();
        let steps = ScheduleFlags {
            steps: Some(7),
            ..Default::default()
        };
        steps.apply(&mut c, false).unwrap();
        assert_eq!((c.schedule.steps, c.schedule.minutes), (7, 0.0));
        let minutes = ScheduleFlags {
            minutes: Some(1.5),
            ..Default::default()
        };
        minutes.apply(&mut c, false).unwrap();
        assert_eq!((c.schedule.steps, c.schedule.minutes), (0, 1.5));
        let seed = ScheduleFlags {
            seed: Some(c.schedule.seed + 1),
            ..Default::default()
        };
        let e = seed.apply(&mut c.clone(), true).unwrap_err().to_string();
        assert!(e.contains("with seed 0, not 1"), "{e}");
        seed.apply(&mut c, false).unwrap();
        let down = ScheduleFlags {
            downscale: Some(c.schedule.downscale + 1),
            ..Default::default()
        };
        let e = down.apply(&mut c.clone(), true).unwrap_err().to_string();
        assert!(e.contains("with downscale"), "{e}");
        let none = ScheduleFlags {
            steps: Some(0),
            ..Default::default()
        };
        let e = none.apply(&mut c, false).unwrap_err().to_string();
        assert!(e.contains("nothing to do"), "{e}");
    }

    #[test]
    fn the_resumed_log_keeps_rows_up_to_the_checkpoint() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("log.csv");
        let row = |restart, step| LogRow {
            step,
            seconds: 1.0,
            loss: 0.1,
            train_psnr: 10.0,
            heldout_psnr: None,
            learning_rate: 1e-3,
            restart,
            samples_per_ray: 8.0,
        };
        let mut text = format!("{LOG_HEADER}\n");
        for r in [row(0, 5), row(0, 50), row(1, 5), row(1, 10), row(1, 20)] {
            text.push_str(&format!("{}\n", r.to_csv()));
        }
        text.push_str("30,1.0,0.1"); // a torn last line
        std::fs::write(&path, text).unwrap();
        let kept = log_up_to(&path, 1, 10).unwrap();
        let steps: Vec<(u32, u64)> = kept.iter().map(|r| (r.restart, r.step)).collect();
        assert_eq!(steps, [(0, 5), (0, 50), (1, 5), (1, 10)]);
        assert_eq!(crate::read_log(&path), kept);
    }

    #[test]
    fn an_exact_view_is_written_as_inf() {
        let report = EvalReport {
            views: vec![crate::ViewScore {
                view: 3,
                image: "a.png".into(),
                psnr: f64::INFINITY,
                ssim: Some(1.0),
                seconds: 0.5,
                rays: 100,
            }],
        };
        let json = report.to_json(serde_json::json!({"split": "test"}));
        assert_eq!(json["split"], "test");
        assert_eq!(json["images"][0]["psnr"], "inf");
        assert_eq!(json["views"], 1);
        assert_eq!(json["rays_per_second"], 200.0);
        assert!(json["mean_psnr"].is_null());
    }
}
