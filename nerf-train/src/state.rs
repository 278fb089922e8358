//! What a checkpoint remembers of the training, the loss watch, and the rows of `log.csv`.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::{CooldownPlan, TrainConfig, TrainError};

/// The trainer's state, stored in the checkpoint beside the model.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct TrainState {
    /// The configuration.
    pub config: TrainConfig,
    /// Steps done since the last (re)start.
    pub step: u64,
    /// Restarts so far; the current seed is `config.schedule.seed + restarts`.
    pub restarts: u32,
    /// Training seconds so far (steps only), across restarts and resumes.
    pub seconds: f64,
    /// Lanes every step's batch is split into (fixed for the run: it fixes the order in
    /// which gradients are summed).
    pub lanes: usize,
    /// The dataset trained on.
    pub data: PathBuf,
    /// Its images left out (`nerf train --exclude`), as named there; every command that
    /// reloads the dataset for this run leaves them out too.
    pub excluded: Vec<String>,
    /// The loss watch of the current (re)start.
    pub watch: LossWatch,
    /// Where a time budget's cooldown lies in steps, once the run has reached it (none
    /// before, and with a step budget, whose cooldown starts at a fixed step).
    pub cooldown: Option<CooldownPlan>,
}

/// The stored form, whose configuration may be flat (checkpoints before sections).
#[derive(Deserialize)]
struct StoredState {
    config: serde_json::Value,
    step: u64,
    restarts: u32,
    seconds: f64,
    lanes: usize,
    data: PathBuf,
    #[serde(default)]
    excluded: Vec<String>,
    #[serde(default)]
    watch: LossWatch,
    #[serde(default)]
    cooldown: Option<CooldownPlan>,
}

impl TrainState {
    /// The state of a checkpoint's metadata (`train`), of this version or an earlier one.
    ///
    /// # Errors
    /// [`TrainError::Config`] when it is not a training state (a model imported, not
    /// trained here) or its configuration does not read.
    pub fn from_json(value: &serde_json::Value) -> Result<Self, TrainError> {
        let stored: StoredState = serde_json::from_value(value.clone())
            .map_err(|e| TrainError::Config(format!("no training state: {e}")))?;
        let config = match serde_json::from_value::<TrainConfig>(stored.config.clone()) {
            Ok(c) => c,
            Err(_) => TrainConfig::from_flat_json(&stored.config)?,
        };
        Ok(Self {
            config,
            step: stored.step,
            restarts: stored.restarts,
            seconds: stored.seconds,
            lanes: stored.lanes,
            data: stored.data,
            excluded: stored.excluded,
            watch: stored.watch,
            cooldown: stored.cooldown,
        })
    }

    /// The seed of the current (re)start.
    pub fn seed(&self) -> u64 {
        self.config
            .schedule
            .seed
            .wrapping_add(u64::from(self.restarts))
    }
}

/// Watches the loss for a blow-up: a learning rate far too high saturates the network (the
/// loss jumps up and stays) or sends it to NaN. The smoothed loss is compared with the first
/// step's and with the best seen; below 1e-3 (30 dB) nothing counts as a blow-up.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct LossWatch {
    /// The first step's loss.
    pub first: Option<f64>,
    /// Exponential moving average of the loss (weight 0.2 on the newest step).
    pub smoothed: Option<f64>,
    /// The lowest smoothed loss so far.
    pub best: Option<f64>,
    /// Steps watched.
    pub steps: u64,
}

impl LossWatch {
    /// Steps before a blow-up can be called.
    const WARM_UP: u64 = 10;
    /// Losses below this never count as a blow-up.
    pub const FLOOR: f64 = 1e-3;

    /// Takes one step's loss; a description of the blow-up if there is one.
    pub fn observe(&mut self, loss: f64) -> Option<String> {
        let first = *self.first.get_or_insert(loss);
        let smoothed = self.smoothed.map_or(loss, |s| 0.8 * s + 0.2 * loss);
        self.smoothed = Some(smoothed);
        let best = self.best.map_or(smoothed, |b| b.min(smoothed));
        self.best = Some(best);
        self.steps += 1;
        if self.steps < Self::WARM_UP || smoothed < Self::FLOOR {
            return None;
        }
        if smoothed > 1.5 * first {
            Some(format!(
                "the loss rose from {first:.5} at the first step to {smoothed:.5} (smoothed)"
            ))
        } else if smoothed > 5.0 * best {
            Some(format!(
                "the loss rose from its best {best:.5} to {smoothed:.5} (smoothed)"
            ))
        } else {
            None
        }
    }

    /// Whether the loss looks healthy enough to checkpoint (no blow-up under way).
    pub fn healthy(&self) -> bool {
        match (self.first, self.smoothed, self.best) {
            (Some(first), Some(s), Some(best)) => {
                s < Self::FLOOR || (s <= 1.2 * first && s <= 2.0 * best)
            }
            _ => true,
        }
    }
}

/// One row of `log.csv`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LogRow {
    /// Steps since the (re)start.
    pub step: u64,
    /// Training seconds so far.
    pub seconds: f64,
    /// The step's loss.
    pub loss: f64,
    /// PSNR of the step's batch.
    pub train_psnr: f64,
    /// Held-out PSNR, on steps that evaluate.
    pub heldout_psnr: Option<f64>,
    /// The step's learning rate.
    pub learning_rate: f64,
    /// Restarts so far.
    pub restart: u32,
    /// Network queries per ray in the step (coarse plus fine, or marched samples).
    pub samples_per_ray: f64,
}

/// The header line of `log.csv`.
pub const LOG_HEADER: &str =
    "step,seconds,loss,train_psnr,heldout_psnr,learning_rate,restart,samples_per_ray";

impl LogRow {
    /// The row as a `log.csv` line (no newline).
    pub fn to_csv(&self) -> String {
        format!(
            "{},{:.3},{:.8},{:.4},{},{:.6e},{},{:.2}",
            self.step,
            self.seconds,
            self.loss,
            self.train_psnr,
            self.heldout_psnr
                .map_or(String::new(), |p| format!("{p:.4}")),
            self.learning_rate,
            self.restart,
            self.samples_per_ray
        )
    }

    /// A `log.csv` line, if it is one.
    pub fn parse(line: &str) -> Option<Self> {
        let f: Vec<&str> = line.split(',').collect();
        if f.len() != 8 {
            return None;
        }
        Some(Self {
            step: f[0].parse().ok()?,
            seconds: f[1].parse().ok()?,
            loss: f[2].parse().ok()?,
            train_psnr: f[3].parse().ok()?,
            heldout_psnr: if f[4].is_empty() {
                None
            } else {
                Some(f[4].parse().ok()?)
            },
            learning_rate: f[5].parse().ok()?,
            restart: f[6].parse().ok()?,
            samples_per_ray: f[7].parse().ok()?,
        })
    }
}

/// The rows of a `log.csv` (unparsable lines skipped; none for a missing file).
pub fn read_log(path: &Path) -> Vec<LogRow> {
    std::fs::read_to_string(path)
        .map(|t| t.lines().skip(1).filter_map(LogRow::parse).collect())
        .unwrap_or_default()
}
