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
    /// [`TrainError::Diverged`]).
    Diverged {
        /// What was seen: the loss watch's finding, a non-finite value.
        cause: String,
    },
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
