//! What a run reports to its [`Observer`]: each step's [`Progress`], log rows, evaluations,
//! checkpoints and restarts, and how it ended ([`RunSummary`]).

use std::path::PathBuf;

use nerf_render::StepStats;

use crate::{LogRow, ObserverError};

/// What one step did.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StepReport {
    /// The loss statistics.
    pub stats: StepStats,
    /// The learning rate it used.
    pub learning_rate: f64,
    /// Its wall-clock seconds (the gradient, Adam and any occupancy update).
    pub seconds: f64,
}

/// Where a run stands, after each step.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Progress {
    /// Steps since the (re)start.
    pub step: u64,
    /// Restarts so far.
    pub restart: u32,
    /// Training seconds so far.
    pub seconds: f64,
    /// The step's loss.
    pub loss: f64,
    /// The step's batch PSNR.
    pub train_psnr: f64,
    /// The latest held-out PSNR of this (re)start.
    pub heldout_psnr: Option<f64>,
    /// Rays per second over the last steps.
    pub rays_per_second: f64,
    /// Network queries per ray in the step.
    pub samples_per_ray: f64,
    /// The occupied fraction of the occupancy grid, when marching.
    pub occupancy: Option<f32>,
}

impl std::fmt::Display for Progress {
    /// One status line: `step 40 loss 0.01234 psnr 19.10 dB held-out - 5000 rays/s ...`.
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let held = self
            .heldout_psnr
            .map_or("-".into(), |p| format!("{p:.2} dB"));
        write!(
            f,
            "step {} loss {:.5} psnr {:.2} dB held-out {held} {:.0} rays/s {:.0} samples/ray",
            self.step, self.loss, self.train_psnr, self.rays_per_second, self.samples_per_ray
        )?;
        match self.occupancy {
            Some(o) => write!(f, " occupancy {:.1}%", 100.0 * o),
            None => Ok(()),
        }
    }
}

impl Progress {
    /// The line of a held-out evaluation: `step 500 (61 s): loss 0.00412, train PSNR 23.85
    /// dB, held-out PSNR 22.10 dB, 9000 rays/s, 14.2 samples/ray`.
    pub fn evaluation_line(&self) -> String {
        format!(
            "step {} ({:.0} s): loss {:.5}, train PSNR {:.2} dB, held-out PSNR {:.2} dB, {:.0} rays/s, {:.1} samples/ray",
            self.step,
            self.seconds,
            self.loss,
            self.train_psnr,
            self.heldout_psnr.unwrap_or(f64::NAN),
            self.rays_per_second,
            self.samples_per_ray
        )
    }
}

/// A restart from fresh networks and the next seed.
#[derive(Debug, Clone, PartialEq)]
pub struct Restart {
    /// The step (of the restart that ends) where it was decided.
    pub step: u64,
    /// Why.
    pub cause: RestartCause,
    /// The seed the fresh initialisation uses.
    pub next_seed: u64,
}

/// Why a run started again.
#[derive(Debug, Clone, PartialEq)]
pub enum RestartCause {
    /// Held-out PSNR below the configured floor at the check step.
    LowPsnr {
        /// The held-out PSNR seen.
        psnr: f64,
        /// The floor it missed.
        min_psnr: f64,
    },
    /// The run diverged before its first checkpoint (a later divergence stops it with
    /// [`crate::TrainError::Diverged`]).
    Diverged {
        /// What was seen: the loss watch's finding, a non-finite value.
        cause: String,
    },
}

impl std::fmt::Display for Restart {
    /// Why the run starts again, and from which seed.
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match &self.cause {
            RestartCause::LowPsnr { psnr, min_psnr } => write!(
                f,
                "held-out PSNR {psnr:.2} dB < {min_psnr} dB after {} steps: restarting from seed {}",
                self.step, self.next_seed
            ),
            RestartCause::Diverged { cause } => write!(
                f,
                "diverged at step {} before this start's first checkpoint ({cause}): restarting from seed {}",
                self.step, self.next_seed
            ),
        }
    }
}

/// A checkpoint written, or deferred while the loss is rising.
#[derive(Debug, Clone, PartialEq)]
pub enum CheckpointEvent {
    /// Written to this file at this step.
    Saved {
        /// The file.
        path: PathBuf,
        /// The step.
        step: u64,
    },
    /// Not written at this step: the loss is rising (the last one is kept).
    Deferred {
        /// The step.
        step: u64,
    },
}

/// Receives what a run does. Every method has a default that does nothing.
pub trait Observer {
    /// After every step.
    fn on_step(&mut self, _progress: &Progress) -> Result<(), ObserverError> {
        Ok(())
    }
    /// A row of the training log (every `log_every` steps, the first step, evaluations).
    fn on_log(&mut self, _row: &LogRow) -> Result<(), ObserverError> {
        Ok(())
    }
    /// A held-out evaluation during training (after its log row).
    fn on_evaluation(&mut self, _progress: &Progress) -> Result<(), ObserverError> {
        Ok(())
    }
    /// A checkpoint written or deferred.
    fn on_checkpoint(&mut self, _event: &CheckpointEvent) -> Result<(), ObserverError> {
        Ok(())
    }
    /// A restart from a fresh initialisation.
    fn on_restart(&mut self, _restart: &Restart) -> Result<(), ObserverError> {
        Ok(())
    }
    /// Asked before every step: stop now (Ctrl-C), saving a checkpoint.
    fn should_stop(&mut self) -> bool {
        false
    }
    /// Asked after every step: whether [`Observer::on_snapshot`] should see the model now (a
    /// viewer's live picture of a run); keep it cheap, it is asked every step.
    fn wants_snapshot(&mut self) -> bool {
        false
    }
    /// The model as it is after the step `progress` describes, when
    /// [`Observer::wants_snapshot`] asked for it.
    fn on_snapshot(
        &mut self,
        _model: &nerf_model::Model,
        _progress: &Progress,
    ) -> Result<(), ObserverError> {
        Ok(())
    }
}

/// The observer that observes nothing.
impl Observer for () {}

/// Two observers, each told everything in turn (a stop asked by either stops the run).
impl<A: Observer, B: Observer> Observer for (A, B) {
    fn on_step(&mut self, progress: &Progress) -> Result<(), ObserverError> {
        self.0.on_step(progress)?;
        self.1.on_step(progress)
    }
    fn on_log(&mut self, row: &LogRow) -> Result<(), ObserverError> {
        self.0.on_log(row)?;
        self.1.on_log(row)
    }
    fn on_evaluation(&mut self, progress: &Progress) -> Result<(), ObserverError> {
        self.0.on_evaluation(progress)?;
        self.1.on_evaluation(progress)
    }
    fn on_checkpoint(&mut self, event: &CheckpointEvent) -> Result<(), ObserverError> {
        self.0.on_checkpoint(event)?;
        self.1.on_checkpoint(event)
    }
    fn on_restart(&mut self, restart: &Restart) -> Result<(), ObserverError> {
        self.0.on_restart(restart)?;
        self.1.on_restart(restart)
    }
    fn should_stop(&mut self) -> bool {
        // Both are asked, so that neither misses the question.
        let a = self.0.should_stop();
        self.1.should_stop() || a
    }
    fn wants_snapshot(&mut self) -> bool {
        let a = self.0.wants_snapshot();
        self.1.wants_snapshot() || a
    }
    fn on_snapshot(
        &mut self,
        model: &nerf_model::Model,
        progress: &Progress,
    ) -> Result<(), ObserverError> {
        self.0.on_snapshot(model, progress)?;
        self.1.on_snapshot(model, progress)
    }
}

/// An observer lent for a run.
impl<O: Observer + ?Sized> Observer for &mut O {
    fn on_step(&mut self, progress: &Progress) -> Result<(), ObserverError> {
        (**self).on_step(progress)
    }
    fn on_log(&mut self, row: &LogRow) -> Result<(), ObserverError> {
        (**self).on_log(row)
    }
    fn on_evaluation(&mut self, progress: &Progress) -> Result<(), ObserverError> {
        (**self).on_evaluation(progress)
    }
    fn on_checkpoint(&mut self, event: &CheckpointEvent) -> Result<(), ObserverError> {
        (**self).on_checkpoint(event)
    }
    fn on_restart(&mut self, restart: &Restart) -> Result<(), ObserverError> {
        (**self).on_restart(restart)
    }
    fn should_stop(&mut self) -> bool {
        (**self).should_stop()
    }
    fn wants_snapshot(&mut self) -> bool {
        (**self).wants_snapshot()
    }
    fn on_snapshot(
        &mut self,
        model: &nerf_model::Model,
        progress: &Progress,
    ) -> Result<(), ObserverError> {
        (**self).on_snapshot(model, progress)
    }
}

/// How a run ended.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RunSummary {
    /// Steps since the last (re)start.
    pub steps: u64,
    /// Training seconds, across restarts and resumes.
    pub seconds: f64,
    /// Restarts.
    pub restarts: u32,
    /// Rays per step.
    pub rays_per_step: usize,
    /// Stopped by the observer (a checkpoint was saved; resume to continue).
    pub interrupted: bool,
    /// The final held-out PSNR over `eval_views` views (none when interrupted).
    pub heldout_psnr: Option<f64>,
    /// Views that PSNR is over.
    pub heldout_views: usize,
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Counts what it is told, and asks to stop after `stop_after` questions.
    #[derive(Default)]
    struct Count {
        steps: usize,
        logs: usize,
        asked: usize,
        stop_after: usize,
    }

    impl Observer for Count {
        fn on_step(&mut self, _: &Progress) -> Result<(), ObserverError> {
            self.steps += 1;
            Ok(())
        }
        fn on_log(&mut self, _: &LogRow) -> Result<(), ObserverError> {
            self.logs += 1;
            Err("full".into())
        }
        fn should_stop(&mut self) -> bool {
            self.asked += 1;
            self.stop_after > 0 && self.asked >= self.stop_after
        }
    }

    fn progress() -> Progress {
        Progress {
            step: 500,
            restart: 0,
            seconds: 61.2,
            loss: 0.00412,
            train_psnr: 23.851,
            heldout_psnr: None,
            rays_per_second: 9000.4,
            samples_per_ray: 14.22,
            occupancy: None,
        }
    }

    #[test]
    fn a_pair_tells_both_and_either_may_stop_the_run() {
        let mut pair = (
            Count::default(),
            Count {
                stop_after: 2,
                ..Default::default()
            },
        );
        pair.on_step(&progress()).unwrap();
        assert_eq!((pair.0.steps, pair.1.steps), (1, 1));
        assert!(!pair.should_stop());
        assert!(
            pair.should_stop(),
            "the second asks to stop on its second question"
        );
        assert_eq!(pair.0.asked, 2, "the first is asked too");
        // An error of the first is the pair's, and the second is not told.
        let row = LogRow {
            step: 1,
            seconds: 0.0,
            loss: 0.1,
            train_psnr: 10.0,
            heldout_psnr: None,
            learning_rate: 1e-2,
            restart: 0,
            samples_per_ray: 1.0,
        };
        assert!(pair.on_log(&row).is_err());
        assert_eq!((pair.0.logs, pair.1.logs), (1, 0));
        fn tell(mut observer: impl Observer) {
            observer.on_step(&progress()).unwrap();
        }
        tell(&mut pair.0);
        assert_eq!(pair.0.steps, 2);
    }

    #[test]
    fn restarts_and_evaluations_read_as_sentences() {
        let low = Restart {
            step: 100,
            cause: RestartCause::LowPsnr {
                psnr: 9.5,
                min_psnr: 10.0,
            },
            next_seed: 3,
        };
        assert_eq!(
            low.to_string(),
            "held-out PSNR 9.50 dB < 10 dB after 100 steps: restarting from seed 3"
        );
        let diverged = Restart {
            step: 7,
            cause: RestartCause::Diverged {
                cause: "loss is NaN".into(),
            },
            next_seed: 1,
        };
        assert!(
            diverged.to_string().contains("at step 7")
                && diverged.to_string().contains("(loss is NaN)")
        );
        let line = Progress {
            heldout_psnr: Some(22.1),
            ..progress()
        }
        .evaluation_line();
        assert_eq!(
            line,
            "step 500 (61 s): loss 0.00412, train PSNR 23.85 dB, held-out PSNR 22.10 dB, 9000 rays/s, 14.2 samples/ray"
        );
    }
}
