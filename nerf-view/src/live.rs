//! A run in training in the page: [`Live`] is a trainer [`Observer`] that, while a page is
//! open, hands the page a copy of the model every few seconds with the run's numbers and its
//! curve. With no page open it does nothing at all.

use std::sync::Arc;
use std::time::{Duration, Instant};

use nerf_model::Model;
use nerf_train::{LogRow, Observer, ObserverError, Progress};
use serde_json::json;

use crate::scene::Scene;

/// Points of the curve kept for the page (older ones are thinned, every other one dropped).
const CURVE_POINTS: usize = 400;

/// The trainer's observer behind `nerf train --view`.
#[derive(Debug)]
pub struct Live {
    scene: Arc<Scene>,
    every: Duration,
    last: Option<Instant>,
    /// `[step, train PSNR, held-out PSNR or null]` from the log rows.
    curve: Vec<serde_json::Value>,
    /// Rows seen since the curve was last thinned, per point kept.
    stride: usize,
    skipped: usize,
    snapshots: u64,
}

impl Live {
    /// Publishes to `scene` at most once per `every` while a page is open.
    pub fn new(scene: Arc<Scene>, every: Duration) -> Self {
        Self {
            scene,
            every,
            last: None,
            curve: Vec::new(),
            stride: 1,
            skipped: 0,
            snapshots: 0,
        }
    }

    /// Snapshots published so far.
    pub fn snapshots(&self) -> u64 {
        self.snapshots
    }

    /// The scene it publishes to.
    pub fn scene(&self) -> &Arc<Scene> {
        &self.scene
    }

    fn info(&self, p: &Progress) -> serde_json::Value {
        json!({
            "training": true, "steps": p.step, "psnr": p.heldout_psnr, "train_psnr": p.train_psnr,
            "seconds": p.seconds, "samples_per_ray": p.samples_per_ray,
            "rays_per_second": p.rays_per_second, "curve": self.curve,
        })
    }
}

impl Observer for Live {
    fn on_log(&mut self, row: &LogRow) -> Result<(), ObserverError> {
        // Evaluations are always kept; other rows at the current stride.
        self.skipped += 1;
        if row.heldout_psnr.is_none() && self.skipped < self.stride {
            return Ok(());
        }
        self.skipped = 0;
        self.curve
            .push(json!([row.step, row.train_psnr, row.heldout_psnr]));
        if self.curve.len() > CURVE_POINTS {
            let mut i = 0;
            self.curve.retain(|p| {
                i += 1;
                i % 2 == 1 || !p[2].is_null()
            });
            self.stride *= 2;
        }
        Ok(())
    }

    fn wants_snapshot(&mut self) -> bool {
        self.scene.pages() > 0 && self.last.is_none_or(|t| t.elapsed() >= self.every)
    }

    fn on_snapshot(&mut self, model: &Model, p: &Progress) -> Result<(), ObserverError> {
        self.last = Some(Instant::now());
        match model.snapshot() {
            Ok(copy) => {
                self.scene.publish(copy, self.info(p));
                self.snapshots += 1;
            }
            Err(e) => log::warn!("no snapshot for the page: {e}"),
        }
        Ok(())
    }
}
