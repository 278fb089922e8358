//! One optimisation step: the batch through the renderer's training step, Adam on every
//! trainable part, the occupancy grid's update when it is due, and the divergence checks
//! that stop a step before it changes the parameters.

use std::time::Instant;

use nerf_render::{RenderConfig, Targets, ray_rng, train_step};

use super::batch::Batch;
use super::{StepReport, Trainer};
use crate::{LossWatch, TrainError};

/// An occupancy update that emptied much of the grid.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) struct OccupancyCut {
    /// The step it came after.
    step: u64,
    /// The occupied fractions before and after.
    before: f32,
    after: f32,
}

impl OccupancyCut {
    /// What to try after a blow-up at `step`: the grid's settings if this cut came within
    /// two updates (`every` steps apart) before it, else a lower learning rate.
    fn advice(cut: Option<Self>, step: u64, every: u64, learning_rate: f64) -> String {
        let lower = format!("a lower learning_rate (now {learning_rate})");
        match cut {
            Some(c) if step <= c.step + 2 * every.max(1) => format!(
                "the occupancy grid's update at step {} had just cut the occupied cells from {:.1}% to {:.1}% while the loss was falling, so it may have emptied space the scene needs: try a later first update (--set occupancy.every={}) or none (--set occupancy.enabled=false) before {lower}",
                c.step,
                100.0 * c.before,
                100.0 * c.after,
                4 * every.max(1)
            ),
            _ => format!("try {lower}"),
        }
    }
}

impl Trainer {
    fn render_config(&self) -> RenderConfig {
        let c = &self.state.config;
        // The distortion loss was measured on a real capture only: objects train without it.
        let contracted = self
            .model
            .marcher()
            .is_some_and(|m| m.contraction().is_some());
        RenderConfig {
            perturb: c.sampling.perturb,
            raw_noise_std: c.sampling.raw_noise_std,
            chunk_rays: c.compute.chunk_rays,
            distortion: if contracted {
                c.sampling.distortion
            } else {
                0.0
            },
            random_background: c
                .sampling
                .random_background
                .applies_to(&self.data, self.model.marcher().is_some()),
            train_stop_transmittance: c.occupancy.stop_transmittance,
            train_min_alpha: c.occupancy.min_alpha,
            depth_weight: c.sampling.depth_loss,
            ..self.model.render_config()
        }
    }

    /// A divergence found during the step under way.
    pub(super) fn diverged(&self, cause: &str) -> TrainError {
        self.diverged_at(self.state.step + 1, cause)
    }

    pub(super) fn diverged_at(&self, step: u64, cause: &str) -> TrainError {
        let kept = match (&self.checkpoint, self.saved) {
            (Some(p), Some((restart, step))) if p.is_file() => format!(
                "the last good checkpoint {} (step {step}, restart {restart}) is kept",
                p.display()
            ),
            (Some(p), _) if p.is_file() => format!("the checkpoint {} is kept", p.display()),
            _ => "no checkpoint had been written yet".into(),
        };
        let advice = OccupancyCut::advice(
            self.last_cut,
            step,
            self.state.config.occupancy.every,
            self.state.config.optimizer.learning_rate,
        );
        TrainError::Diverged {
            step,
            restart: self.state.restarts,
            cause: cause.to_owned(),
            kept,
            advice,
        }
    }

    /// One optimisation step: a batch, the gradient through the renderer, Adam on every
    /// trainable part (the encoding is shared by the coarse and fine networks, so their
    /// gradients are summed first), and the occupancy grid's update when it is due.
    ///
    /// # Errors
    /// [`TrainError::Diverged`] for a non-finite loss or gradient or a loss blow-up (the
    /// parameters are left as they were), [`TrainError::Data`] when no pixel gives a ray.
    pub fn step(&mut self) -> Result<StepReport, TrainError> {
        let start = Instant::now();
        let Batch {
            rays,
            targets,
            alphas,
            depths,
            images,
        } = self.batch();
        if rays.is_empty() {
            return Err(TrainError::Data(
                "no pixel of the training images gives a valid ray (check the camera distortion)"
                    .into(),
            ));
        }
        let config = self.render_config();
        let seed = self
            .state
            .seed()
            .wrapping_mul(0x9e37_79b9_7f4a_7c15)
            .wrapping_add(self.state.step);
        let stats = {
            let coarse = self.model.training_field(self.model.coarse(), &images);
            let fine = self
                .model
                .fine()
                .map(|f| self.model.training_field(f, &images));
            train_step(
                &coarse,
                fine.as_ref(),
                &rays,
                Targets {
                    rgb: &targets,
                    alpha: (!alphas.is_empty()).then_some(&alphas[..]),
                    depth: (!depths.is_empty()).then_some(&depths[..]),
                },
                &config,
                seed,
                &mut self.workspace,
            )
        };
        let stats = stats.map_err(|e| self.diverged(&e.to_string()))?;
        if !stats.loss.is_finite() {
            return Err(self.diverged(&format!("the loss is {}", stats.loss)));
        }
        if let Some(blow_up) = self.state.watch.observe(stats.loss) {
            return Err(self.diverged(&blow_up));
        }
        self.plan_cooldown();
        let lr = self.learning_rate();
        let poses = self.pose_gradient(&rays, &images);
        if let Err(e) = poses.and_then(|g| {
            self.apply_gradients(lr)?;
            self.refine_poses(lr, &g)
        }) {
            return Err(self.diverged(&e.to_string()));
        }
        self.state.step += 1;
        let oc = &self.state.config.occupancy;
        let every = oc.every.max(1);
        let step = self.state.step;
        let warming = oc.warmup && step < every && step.is_power_of_two();
        if self.model.marcher().is_some() && (step.is_multiple_of(every) || warming) {
            self.update_occupancy()?;
        }
        let seconds = start.elapsed().as_secs_f64();
        self.state.seconds += seconds;
        self.timing.steps += 1;
        self.timing.seconds += seconds;
        Ok(StepReport {
            stats,
            learning_rate: lr,
            seconds,
        })
    }

    fn apply_gradients(&mut self, lr: f64) -> Result<(), TrainError> {
        let ws = &mut self.workspace;
        // The encoding is shared by the coarse and fine fields.
        if !ws.fine.position_encoding.is_empty() {
            let fine = std::mem::take(&mut ws.fine.position_encoding);
            for (a, b) in ws.coarse.position_encoding.iter_mut().zip(&fine) {
                *a += b;
            }
        }
        let o = &mut self.optimizers;
        let Some(coarse) = o.coarse.as_mut() else {
            return Err(TrainError::Config("no optimizer state".into()));
        };
        coarse.step(self.model.coarse_mut().params_mut(), &ws.coarse.mlp, lr)?;
        if let (Some(f), Some(a)) = (self.model.fine_mut(), o.fine.as_mut()) {
            a.step(f.params_mut(), &ws.fine.mlp, lr)?;
        }
        if let Some(a) = o.position_encoding.as_mut() {
            a.step_sparse(
                self.model.position_encoding_params_mut(),
                &ws.coarse.position_encoding,
                lr,
            )?;
        }
        if let Some(a) = o.appearance.as_mut() {
            // A code the fine network also read gets both gradients.
            for (g, f) in ws.coarse.appearance.iter_mut().zip(&ws.fine.appearance) {
                *g += f;
            }
            // The table's last row is the rendering code, never trained.
            let codes = self.model.appearance_codes_mut();
            let n = codes.len();
            a.step_sparse(codes, &ws.coarse.appearance[..n], lr)?;
            self.model.set_render_appearance(None)?;
        }
        Ok(())
    }

    /// Re-estimates the occupancy grid from the network's density at one random point per
    /// cell (seeded by the step): of every cell for the first [`WHOLE_GRID_STEPS`] steps,
    /// then of this update's slice of the grid (all of it up to 64^3 cells; update `n`
    /// visits slice `n`), folded in by [`nerf_render::Marcher::update_grid`] in the march's
    /// measure (in NDC the density times the map's stretch; with the box the plain density).
    fn update_occupancy(&mut self) -> Result<(), TrainError> {
        let Some(marcher) = self.model.marcher() else {
            return Ok(());
        };
        let mut rng = ray_rng(self.state.seed() ^ 0x0cc0_9a4c, self.state.step);
        let before = marcher.grid().occupancy();
        let every = self.state.config.occupancy.every.max(1);
        let slice = (self.state.step >= WHOLE_GRID_STEPS)
            .then(|| usize::try_from(self.state.step / every).unwrap_or(0));
        let points = match slice {
            Some(slice) => marcher.grid().sample_slice(slice, &mut rng),
            None => marcher.grid().sample_points(&mut rng),
        };
        let sigma = self.model.field_densities(&points)?;
        let decay = self.state.config.occupancy.decay;
        let updated = match self.model.marcher_mut() {
            Some(m) => m.update_grid(slice, &points, sigma, decay),
            None => return Ok(()),
        };
        let occupancy = updated.map_err(|e| self.diverged(&e.to_string()))?;
        if occupancy < 0.5 * before && self.state.watch.healthy() {
            self.last_cut = Some(OccupancyCut {
                step: self.state.step,
                before,
                after: occupancy,
            });
        }
        // An empty grid leaves no sample to train: final, unless the images are all
        // background and the loss says so.
        let loss = self.state.watch.smoothed.unwrap_or(1.0);
        if occupancy == 0.0 && loss >= LossWatch::FLOOR {
            return Err(self.diverged_at(
                self.state.step,
                &format!(
                    "the density collapsed: every cell of the occupancy grid fell below the threshold, so no sample is left to train, while the loss is {loss:.5}"
                ),
            ));
        }
        Ok(())
    }
}

/// The steps over which every update of the occupancy grid re-estimates all of its cells,
/// as instant-ngp's warm-up does: the field changes fastest then. Updated a slice at a time
/// from the start, lego 800x800's 128^3 grid marched 58 and 61 samples a ray at step 200
/// (two seeds), against 51 with whole updates.
pub const WHOLE_GRID_STEPS: u64 = 256;

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_blow_up_soon_after_the_grid_emptied_points_at_the_grid() {
        let cut = OccupancyCut {
            step: 16,
            before: 1.0,
            after: 0.2,
        };
        let soon = OccupancyCut::advice(Some(cut), 29, 16, 0.01);
        assert!(
            soon.contains("update at step 16")
                && soon.contains("from 100.0% to 20.0%")
                && soon.contains("occupancy.every=64")
                && soon.contains("learning_rate (now 0.01)"),
            "{soon}"
        );
        for (cut, step) in [(Some(cut), 49), (None, 17)] {
            let advice = OccupancyCut::advice(cut, step, 16, 0.01);
            assert_eq!(
                advice, "try a lower learning_rate (now 0.01)",
                "step {step}"
            );
        }
    }
}
