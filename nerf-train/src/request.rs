//! What a training command asks for, as one typed value ([`TrainRequest`]), and the trainer
//! it makes in a run folder: a fresh run, or the folder's run continued.

use std::path::PathBuf;

use crate::{Preset, RunDir, ScheduleFlags, TrainConfig, TrainError, Trainer};

/// Reports (images decoded, total) while a dataset loads.
pub type LoadProgress<'a> = Option<&'a (dyn Fn(usize, usize) + Sync)>;

/// Everything a training run is asked: the dataset, the configuration's layers (a preset, a
/// TOML file, `key=value` overrides), the schedule's flags and the images to leave out.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct TrainRequest {
    /// The dataset (any format `nerf_data::load` reads).
    pub data: PathBuf,
    /// The starting configuration.
    pub preset: Preset,
    /// A TOML file of settings over the preset (a fresh run only).
    pub config_file: Option<PathBuf>,
    /// `key=value` overrides, applied together; a resumed run takes only the
    /// [`crate::RESUMABLE`] ones.
    pub sets: Vec<String>,
    /// Budget, downscale, seed and scene kind over the configuration.
    pub flags: ScheduleFlags,
    /// Images to leave out (names as `nerf check` lists them; a fresh run only).
    pub exclude: Vec<String>,
}

impl TrainRequest {
    /// A fresh run in `dir`: the configuration layered and checked, the dataset loaded at
    /// its downscale less the images left out, checkpoints going to `dir`.
    ///
    /// # Errors
    /// [`TrainError::Config`] for settings that do not read or fit, and the dataset's errors.
    pub fn start(&self, dir: &RunDir, progress: LoadProgress<'_>) -> Result<Trainer, TrainError> {
        let mut config =
            TrainConfig::layered(self.preset, self.config_file.as_deref(), &self.sets)?;
        let config = self.flags.apply(&mut config, false)?;
        let mut data = self.load(config.schedule.downscale, progress)?;
        if !self.exclude.is_empty() {
            data = data.exclude(&self.exclude, &self.data)?;
        }
        Ok(Trainer::new(config, data, self.data.clone())?
            .with_excluded(self.exclude.clone())
            .with_checkpoint(dir.checkpoint()))
    }

    /// The run in `dir` continued from its checkpoint: its configuration with the resumable
    /// overrides and a longer budget, its dataset (at `data`, which may have moved) less the
    /// images it left out.
    ///
    /// # Errors
    /// [`TrainError::Unreadable`] for a run folder without a readable checkpoint;
    /// [`TrainError::Config`] for a configuration file, an override that is not resumable, a
    /// changed seed, downscale or scene kind, or images to leave out (fixed when the run
    /// started); the dataset's errors.
    pub fn resume(&self, dir: &RunDir, progress: LoadProgress<'_>) -> Result<Trainer, TrainError> {
        let unreadable = |e| TrainError::Unreadable {
            run: dir.root().to_path_buf(),
            source: Box::new(e),
        };
        // A folder of a newer format is refused before anything is read from it (a missing
        // folder is named by its missing checkpoint).
        if dir.root().is_dir() {
            RunDir::open(dir.root()).map_err(unreadable)?;
        }
        let (saved, mut state) = dir.to_resume().map_err(unreadable)?;
        if let Some(file) = &self.config_file {
            return Err(TrainError::Config(format!(
                "the configuration file {} applies when a run starts; a resumed run keeps its \
                 checkpoint's settings (overrides may change the learning rate, batch size and \
                 logging)",
                file.display()
            )));
        }
        for assignment in &self.sets {
            state.config = state.config.clone().set_on_resume(assignment)?;
        }
        self.flags.apply(&mut state.config, true)?;
        if !self.exclude.is_empty() {
            return Err(TrainError::Config(format!(
                "the images left out are fixed when a run starts (this one leaves out: {:?})",
                state.excluded
            )));
        }
        let mut data = self.load(state.config.schedule.downscale, progress)?;
        if !state.excluded.is_empty() {
            data = data.exclude(&state.excluded, &self.data)?;
        }
        state.data = self.data.clone();
        let checkpoint = dir.checkpoint();
        let trainer = Trainer::resume_with(saved, state, data).map_err(|e| match e {
            TrainError::Config(m) => TrainError::Config(format!("{}: {m}", checkpoint.display())),
            other => other,
        })?;
        Ok(trainer.with_checkpoint(checkpoint))
    }

    fn load(
        &self,
        downscale: u32,
        progress: LoadProgress<'_>,
    ) -> Result<nerf_data::Dataset, TrainError> {
        let options = nerf_data::LoadOptions {
            downscale,
            progress,
            ..Default::default()
        };
        Ok(nerf_data::load(&self.data, &options)?)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn scene(dir: &std::path::Path) -> PathBuf {
        let path = dir.join("scene");
        let config = nerf_scene::SceneConfig {
            width: 8,
            height: 8,
            train_views: 6,
            test_views: 2,
            ..Default::default()
        };
        nerf_scene::write_blender(&config, &path).unwrap();
        path
    }

    #[test]
    fn a_request_starts_a_run_and_resumes_it_with_only_what_a_resume_may_change() {
        let tmp = tempfile::tempdir().unwrap();
        let dir = RunDir::create(tmp.path().join("run")).unwrap();
        let data = scene(tmp.path());
        let e = TrainRequest {
            data: data.clone(),
            ..Default::default()
        }
        .resume(&dir, None)
        .unwrap_err();
        assert!(matches!(e, TrainError::Unreadable { .. }), "{e}");
        assert!(e.to_string().starts_with("cannot read the run in"), "{e}");
        let request = TrainRequest {
            data: data.clone(),
            preset: Preset::Fast,
            sets: vec!["rays_per_step=64".into(), "lanes=1".into()],
            flags: ScheduleFlags {
                steps: Some(2),
                ..Default::default()
            },
            exclude: vec!["train/r_001.png".into()],
            ..Default::default()
        };
        let mut t = request.start(&dir, None).unwrap();
        assert_eq!(t.data().views.len(), 7, "r_001 is left out");
        t.run(crate::Budget::of(t.config()), &mut ()).unwrap();
        assert!(dir.checkpoint().is_file());
        let more = TrainRequest {
            data: data.clone(),
            flags: ScheduleFlags {
                steps: Some(3),
                ..Default::default()
            },
            ..Default::default()
        };
        let resumed = more.resume(&dir, None).unwrap();
        assert_eq!(
            (resumed.state().step, resumed.config().schedule.steps),
            (2, 3)
        );
        assert_eq!(resumed.data().views.len(), 7, "the exclusion is the run's");
        for (bad, why) in [
            (
                TrainRequest {
                    config_file: Some("c.toml".into()),
                    ..more.clone()
                },
                "applies when a run starts",
            ),
            (
                TrainRequest {
                    sets: vec!["width=32".into()],
                    ..more.clone()
                },
                "keeps its checkpoint's network.width",
            ),
            (
                TrainRequest {
                    exclude: vec!["r_002".into()],
                    ..more.clone()
                },
                "fixed when a run starts",
            ),
        ] {
            let e = bad.resume(&dir, None).unwrap_err().to_string();
            assert!(e.contains(why), "{e}");
        }
    }
}
