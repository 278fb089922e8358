//! Held-out evaluation: each view rendered and scored (PSNR, SSIM), timed.

use std::path::PathBuf;

use ndarray::Array3;
use nerf_colmap::Dataset;
use nerf_model::{Model, Rendered};
use serde::{Deserialize, Serialize};

use crate::{ObserverError, TrainError};

/// One evaluated view.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ViewScore {
    /// The view's index in the dataset.
    pub view: usize,
    /// Its image file.
    pub image: PathBuf,
    /// PSNR in dB (infinite for an exact render).
    pub psnr: f64,
    /// SSIM (none for images too small for its window).
    pub ssim: Option<f64>,
    /// Seconds to render.
    pub seconds: f64,
    /// Rays traced.
    pub rays: usize,
}

/// The scores of the views evaluated.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct EvalReport {
    /// Per view, in the order given.
    pub views: Vec<ViewScore>,
}

impl EvalReport {
    /// Mean PSNR over the views with a finite one.
    pub fn mean_psnr(&self) -> Option<f64> {
        mean(self.views.iter().map(|v| v.psnr).filter(|p| p.is_finite()))
    }

    /// Mean SSIM over the views that have one.
    pub fn mean_ssim(&self) -> Option<f64> {
        mean(self.views.iter().filter_map(|v| v.ssim))
    }

    /// Mean seconds per view.
    pub fn seconds_per_image(&self) -> f64 {
        self.views.iter().map(|v| v.seconds).sum::<f64>() / self.views.len().max(1) as f64
    }

    /// Rays traced per second of rendering.
    pub fn rays_per_second(&self) -> f64 {
        let seconds: f64 = self.views.iter().map(|v| v.seconds).sum();
        self.views.iter().map(|v| v.rays).sum::<usize>() as f64 / seconds.max(1e-9)
    }
}

fn mean(values: impl Iterator<Item = f64>) -> Option<f64> {
    let (sum, n) = values.fold((0.0, 0usize), |(s, n), v| (s + v, n + 1));
    (n > 0).then(|| sum / n as f64)
}

/// The ground truth of view `i` at `downscale`: the dataset's image, or for a dataset loaded
/// with cameras only, the file decoded now on `background`.
///
/// # Errors
/// [`TrainError::Dataset`] when the file cannot be read.
pub fn ground_truth(
    data: &Dataset,
    i: usize,
    downscale: u32,
    background: [f32; 3],
) -> Result<Array3<f32>, TrainError> {
    Ok(match data.images.get(i) {
        Some(img) => img.clone(),
        None => nerf_colmap::downscale_image(
            &nerf_colmap::read_image(&data.views[i].path, background)?.view(),
            downscale as usize,
        ),
    })
}

/// Renders and scores `views` of `data` at `downscale`.
///
/// # Errors
/// Rendering, reading and metric errors.
pub fn evaluate(
    model: &Model,
    data: &Dataset,
    views: &[usize],
    downscale: u32,
) -> Result<EvalReport, TrainError> {
    evaluate_with(model, data, views, downscale, |_, _, _| Ok(()))
}

/// [`evaluate`], calling `each` with every view's score, render and ground truth as it is
/// done (to write images, move a progress bar).
///
/// # Errors
/// As [`evaluate`], and what `each` returns.
pub fn evaluate_with(
    model: &Model,
    data: &Dataset,
    views: &[usize],
    downscale: u32,
    mut each: impl FnMut(&ViewScore, &Rendered, &Array3<f32>) -> Result<(), ObserverError>,
) -> Result<EvalReport, TrainError> {
    let mut report = EvalReport::default();
    for &i in views {
        let v = data.views.get(i).ok_or_else(|| {
            TrainError::Data(format!(
                "view {i} is not in the dataset ({} views)",
                data.views.len()
            ))
        })?;
        let r = model.render_view(&v.c2w, &v.intrinsics, downscale)?;
        let gt = ground_truth(data, i, downscale, model.config().background)?;
        let score = ViewScore {
            view: i,
            image: v.path.clone(),
            psnr: nerf_metrics::psnr(&r.rgb.view(), &gt.view())?,
            ssim: nerf_metrics::ssim(&r.rgb.view(), &gt.view()).ok(),
            seconds: r.seconds,
            rays: r.rays,
        };
        each(&score, &r, &gt).map_err(TrainError::Observer)?;
        report.views.push(score);
    }
    Ok(report)
}
