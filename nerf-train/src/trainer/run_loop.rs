//! The loop of [`Trainer::run`]: log rows, held-out evaluations, the restart check,
//! restarts after an early divergence, and checkpoints.

use std::path::Path;

use nerf_model::Model;

use super::setup::{fresh_optimizers, network_shape};
use super::{
    Budget, CheckpointEvent, Observer, Progress, Restart, RestartCause, RunSummary, Trainer,
};
use crate::{LogRow, LossWatch, ObserverError, TrainError};

/// Steps whose rays per second the progress reports average.
const RATE_WINDOW: usize = 20;

impl Trainer {
    /// Writes the checkpoint (model, optimizers, state) to `path`, atomically.
    ///
    /// # Errors
    /// The model file's errors.
    pub fn save(&mut self, path: &Path) -> Result<(), TrainError> {
        let train = serde_json::to_value(&self.state)
            .map_err(|e| TrainError::Config(format!("cannot write the training state: {e}")))?;
        self.model.save_checkpoint(path, &self.optimizers, train)?;
        if self.checkpoint.as_deref() == Some(path) {
            self.saved = Some((self.state.restarts, self.state.step));
        }
        Ok(())
    }

    fn save_own(&mut self, observer: &mut impl Observer) -> Result<(), TrainError> {
        if let Some(path) = self.checkpoint.clone() {
            self.save(&path)?;
            observer
                .on_checkpoint(&CheckpointEvent::Saved {
                    path,
                    step: self.state.step,
                })
                .map_err(TrainError::Observer)?;
        }
        Ok(())
    }

    /// Whether a divergence now starts the run again from the next seed rather than
    /// stopping it: while restarts are left (`max_restarts`) and before this restart has a
    /// checkpoint (one written, or the one a resumed run came from), so that nothing trained
    /// is thrown away. An early blow-up depends on the initialisation (lab360 with two
    /// colour layers diverged at step 35 with seed 1 and trained with seeds 0 and 2).
    fn may_restart_after_divergence(&self) -> bool {
        let checkpointed = matches!(self.saved, Some((r, _)) if r == self.state.restarts);
        !checkpointed && self.state.restarts < self.state.config.schedule.max_restarts
    }

    /// Fresh networks from the next seed.
    fn restart(&mut self) -> Result<(), TrainError> {
        self.state.restarts += 1;
        self.state.step = 0;
        self.state.watch = LossWatch::default();
        self.state.cooldown = None;
        self.timing = Default::default();
        self.last_cut = None;
        let seed = self.state.seed();
        self.model = Model::init(
            self.model.config().clone(),
            &network_shape(&self.state.config, self.model.config().scene),
            seed,
        )?;
        self.optimizers = fresh_optimizers(&self.state.config, &self.model)?;
        Ok(())
    }

    /// Trains until `budget` is spent or the observer asks to stop: log rows, held-out
    /// evaluations every `eval_every` steps, the restart check, a restart from the next seed
    /// when a step diverges before this start's first checkpoint (up to `max_restarts`;
    /// [`Trainer::step`] alone never restarts), checkpoints every `checkpoint_every` steps
    /// (deferred while the loss is rising) and at the end; then the final held-out PSNR. A
    /// seconds budget counts across restarts, a steps budget starts again with each.
    ///
    /// # Errors
    /// [`TrainError::Config`] for a budget with neither steps nor seconds, the step's
    /// errors (a divergence once no restart is left or after a checkpoint: the last good
    /// checkpoint is kept), and the observer's.
    pub fn run(
        &mut self,
        budget: Budget,
        observer: &mut impl Observer,
    ) -> Result<RunSummary, TrainError> {
        if budget.steps == 0 && (budget.seconds.is_nan() || budget.seconds <= 0.0) {
            return Err(TrainError::Config(
                "nothing to do: give --steps or --minutes".into(),
            ));
        }
        self.budget = budget;
        let c = self.state.config.clone();
        let rays_per_step = c.optimizer.rays_per_step;
        let obs = |r: Result<(), ObserverError>| r.map_err(TrainError::Observer);
        let mut window: Vec<f64> = Vec::new();
        let mut last_heldout: Option<f64> = None;
        // The step of the last evaluation and its PSNR.
        let mut evaluated: Option<(u64, f64)> = None;
        let mut interrupted = false;
        let plan = self.eval_plan();
        let spent = |step: u64, seconds: f64| {
            (budget.steps > 0 && step >= budget.steps)
                || (budget.seconds > 0.0 && seconds >= budget.seconds)
        };
        loop {
            if spent(self.state.step, self.state.seconds) {
                break;
            }
            if observer.should_stop() {
                interrupted = true;
                break;
            }
            let report = match self.step() {
                Ok(report) => report,
                Err(TrainError::Diverged { step, cause, .. })
                    if self.may_restart_after_divergence() =>
                {
                    obs(observer.on_restart(&Restart {
                        step,
                        cause: RestartCause::Diverged { cause },
                        next_seed: self.state.seed() + 1,
                    }))?;
                    self.restart()?;
                    window.clear();
                    last_heldout = None;
                    evaluated = None;
                    continue;
                }
                Err(e) => return Err(e),
            };
            window.push(report.seconds);
            if window.len() > RATE_WINDOW {
                window.remove(0);
            }
            let stats = report.stats;
            let step = self.state.step;
            let s = &c.schedule;
            // The last step is evaluated too, so that the held-out curve ends at the end.
            let eval_now = (plan.every > 0 && step.is_multiple_of(plan.every))
                || (s.restart_check_step > 0 && step == s.restart_check_step)
                || spent(step, self.state.seconds);
            let heldout = if eval_now {
                let p = self.heldout_psnr_on(plan.stride)?;
                last_heldout = Some(p);
                evaluated = Some((step, p));
                Some(p)
            } else {
                None
            };
            let samples_per_ray = stats.samples as f64 / rays_per_step as f64;
            if step.is_multiple_of(s.log_every.max(1)) || heldout.is_some() || step == 1 {
                obs(observer.on_log(&LogRow {
                    step,
                    seconds: self.state.seconds,
                    loss: stats.loss,
                    train_psnr: stats.psnr(),
                    heldout_psnr: heldout,
                    learning_rate: report.learning_rate,
                    restart: self.state.restarts,
                    samples_per_ray,
                }))?;
            }
            let progress = Progress {
                step,
                restart: self.state.restarts,
                seconds: self.state.seconds,
                loss: stats.loss,
                train_psnr: stats.psnr(),
                heldout_psnr: last_heldout,
                rays_per_second: (window.len() * rays_per_step) as f64 / window.iter().sum::<f64>(),
                samples_per_ray,
                occupancy: self.model.marcher().map(|m| m.grid().occupancy()),
            };
            obs(observer.on_step(&progress))?;
            if observer.wants_snapshot() {
                obs(observer.on_snapshot(&self.model, &progress))?;
            }
            if let Some(p) = heldout {
                obs(observer.on_evaluation(&progress))?;
                if step == s.restart_check_step
                    && p < s.restart_min_psnr
                    && self.state.restarts < s.max_restarts
                {
                    obs(observer.on_restart(&Restart {
                        step,
                        cause: RestartCause::LowPsnr {
                            psnr: p,
                            min_psnr: s.restart_min_psnr,
                        },
                        next_seed: self.state.seed() + 1,
                    }))?;
                    self.restart()?;
                    last_heldout = None;
                    evaluated = None;
                    continue;
                }
            }
            if s.checkpoint_every > 0 && step.is_multiple_of(s.checkpoint_every) {
                if self.state.watch.healthy() {
                    self.save_own(observer)?;
                } else if self.checkpoint.is_some() {
                    obs(observer.on_checkpoint(&CheckpointEvent::Deferred { step }))?;
                }
            }
        }
        // The last step's checkpoint is written once (it may be a regular one already).
        if self.saved != Some((self.state.restarts, self.state.step)) {
            self.save_own(observer)?;
        }
        let heldout_psnr = match evaluated {
            _ if interrupted => None,
            Some((step, p)) if step == self.state.step && plan.stride == 1 => Some(p),
            _ => Some(self.heldout_psnr()?),
        };
        Ok(RunSummary {
            steps: self.state.step,
            seconds: self.state.seconds,
            restarts: self.state.restarts,
            rays_per_step,
            interrupted,
            heldout_psnr,
            heldout_views: c.schedule.eval_views.min(self.split.test.len()),
        })
    }
}
