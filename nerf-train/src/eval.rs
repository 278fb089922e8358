//! Held-out evaluation: each view rendered and scored (PSNR, SSIM), timed.

use std::path::PathBuf;

use ndarray::Array3;
use nerf_data::Dataset;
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
        None => nerf_data::downscale_image(
            &nerf_data::read_image(&data.views[i].path, background)?.view(),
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
    each: impl FnMut(&ViewScore, &Rendered, &Array3<f32>) -> Result<(), ObserverError>,
) -> Result<EvalReport, TrainError> {
    evaluate_appearance(model, data, views, downscale, None, each)
}

/// The code a held-out or novel view renders with, in a run with appearance codes
/// ([`ViewCodes`]).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ViewAppearance {
    /// Between the mean and the nearest cameras' blend, as far toward the blend as the
    /// training cameras' own codes show it predicts them ([`ViewCodes::weight`]): the
    /// blend where exposure follows the camera (a walk through rooms), the mean where the
    /// codes only hold each photo's noise (one light all round).
    #[default]
    Auto,
    /// A blend of the codes of the training cameras nearest the view (in position and
    /// direction): a camera's exposure follows where it stands and looks, so a view between
    /// two photos gets their look.
    Nearest,
    /// The mean of the training images' codes (the model's rendering code): one look for
    /// every view.
    Mean,
}

impl ViewAppearance {
    /// Its name on the command line and in `metrics.json`.
    pub fn name(self) -> &'static str {
        match self {
            Self::Auto => "auto",
            Self::Nearest => "nearest",
            Self::Mean => "mean",
        }
    }
}

/// Training cameras whose codes a view's blend takes ([`ViewCodes`]).
pub const NEAREST_CODES: usize = 3;
/// The turn between two views that counts as much as one camera spacing, radians (about
/// 29 degrees).
const NEAREST_TURN: f64 = 0.5;

/// Appearance codes for views that are not training images, from the training cameras' own:
/// `mean + weight * (blend - mean)`, where `blend` mixes the codes of the [`NEAREST_CODES`]
/// training cameras nearest the view, each weighted by the inverse of its distance less that
/// of the next nearest (so a camera's weight falls to zero as it leaves the few and the code
/// moves continuously along a path). A distance is the gap between the centres in units of
/// the training cameras' median spacing (each one's gap to its nearest neighbour) plus the
/// turn between the view directions in units of 0.5 radians (about 29 degrees). No pixel of
/// the view is used.
#[derive(Debug, Clone)]
pub struct ViewCodes {
    cameras: Vec<nerf_pose::CameraToWorld>,
    codes: Vec<f32>,
    mean: Vec<f64>,
    dim: usize,
    spacing: f64,
    weight: f64,
}

impl ViewCodes {
    /// The codes of `model`'s training cameras `cameras` (in the order of its codes), for
    /// `appearance`; `None` for a model without codes or for [`ViewAppearance::Mean`] (render
    /// with the model's rendering code).
    ///
    /// # Errors
    /// [`TrainError::Data`] when `cameras` does not hold one pose per code.
    pub fn new(
        model: &Model,
        cameras: Vec<nerf_pose::CameraToWorld>,
        appearance: ViewAppearance,
    ) -> Result<Option<Self>, TrainError> {
        let Some(a) = model.config().appearance else {
            return Ok(None);
        };
        if appearance == ViewAppearance::Mean {
            return Ok(None);
        }
        if cameras.len() != a.images {
            return Err(TrainError::Data(format!(
                "{} training cameras for {} appearance codes: not the views the run was trained on (render with the mean code instead)",
                cameras.len(),
                a.images
            )));
        }
        let codes = model.appearance_codes().to_vec();
        let mean = model.mean_appearance().into_iter().map(f64::from).collect();
        let mut gaps: Vec<f64> = cameras
            .iter()
            .enumerate()
            .map(|(i, p)| {
                cameras
                    .iter()
                    .enumerate()
                    .filter(|&(j, _)| j != i)
                    .map(|(_, q)| (p.position() - q.position()).norm())
                    .fold(f64::INFINITY, f64::min)
            })
            .filter(|g| g.is_finite() && *g > 0.0)
            .collect();
        gaps.sort_by(f64::total_cmp);
        let mut chooser = Self {
            spacing: gaps.get(gaps.len() / 2).copied().unwrap_or(1.0),
            cameras,
            codes,
            mean,
            dim: a.dim,
            weight: 1.0,
        };
        if appearance == ViewAppearance::Auto {
            chooser.weight = chooser.left_out_weight();
        }
        Ok(Some(chooser))
    }

    /// [`ViewCodes::new`] with the cameras of `data`'s training split (the views the model
    /// was trained on, in the order of its codes).
    ///
    /// # Errors
    /// As [`ViewCodes::new`].
    pub fn of_training_views(
        model: &Model,
        data: &Dataset,
        appearance: ViewAppearance,
    ) -> Result<Option<Self>, TrainError> {
        if appearance == ViewAppearance::Mean || model.config().appearance.is_none() {
            return Ok(None);
        }
        let cameras = data
            .train_test_split()
            .train
            .iter()
            .map(|&i| data.views[i].c2w)
            .collect();
        Self::new(model, cameras, appearance)
    }

    /// How far a view's code moves from the mean toward its neighbours' blend: 1 for
    /// [`ViewAppearance::Nearest`]; for [`ViewAppearance::Auto`], the least-squares fit,
    /// clamped to `[0, 1]`, of each training camera's code from the blend of the others
    /// nearest it (leave-one-out, each measured from the mean of the others).
    pub fn weight(&self) -> f64 {
        self.weight
    }

    /// The code for a view at `c2w`.
    pub fn code(&self, c2w: &nerf_pose::CameraToWorld) -> Vec<f32> {
        let blend = self.blend(c2w, None);
        (0..self.dim)
            .map(|k| (self.mean[k] + self.weight * (blend[k] - self.mean[k])) as f32)
            .collect()
    }

    fn left_out_weight(&self) -> f64 {
        let n = self.cameras.len();
        if n < 2 {
            return 0.0;
        }
        let (mut along, mut norm) = (0.0, 0.0);
        for (i, c2w) in self.cameras.iter().enumerate() {
            let blend = self.blend(c2w, Some(i));
            for (k, &blended) in blend.iter().enumerate() {
                let own = f64::from(self.codes[i * self.dim + k]);
                // The mean of the other codes.
                let mean = (self.mean[k] * n as f64 - own) / (n - 1) as f64;
                along += (own - mean) * (blended - mean);
                norm += (blended - mean).powi(2);
            }
        }
        match norm > 0.0 && along.is_finite() {
            true => (along / norm).clamp(0.0, 1.0),
            false => 0.0,
        }
    }

    /// The blend of the nearest training cameras' codes at `c2w`, leaving out camera `skip`.
    fn blend(&self, c2w: &nerf_pose::CameraToWorld, skip: Option<usize>) -> Vec<f64> {
        let mut near: Vec<(f64, usize)> = self
            .cameras
            .iter()
            .enumerate()
            .filter(|&(i, _)| Some(i) != skip)
            .map(|(i, p)| {
                let turn = c2w.forward().dot(&p.forward()).clamp(-1.0, 1.0).acos();
                let gap = (c2w.position() - p.position()).norm();
                (gap / self.spacing + turn / NEAREST_TURN, i)
            })
            .collect();
        near.sort_by(|x, y| x.0.total_cmp(&y.0));
        // Shepard's weights cut off at the next camera's distance.
        let cut = near
            .get(NEAREST_CODES)
            .map_or(0.0, |&(d, _)| 1.0 / d.max(1e-9));
        near.truncate(NEAREST_CODES);
        let mut weights: Vec<f64> = near
            .iter()
            .map(|&(d, _)| (1.0 / d.max(1e-9) - cut).max(0.0))
            .collect();
        let mut total: f64 = weights.iter().sum();
        if !(total > 0.0 && total.is_finite()) {
            weights = vec![1.0; near.len()];
            total = near.len().max(1) as f64;
        }
        (0..self.dim)
            .map(|k| {
                near.iter()
                    .zip(&weights)
                    .map(|(&(_, i), w)| w * f64::from(self.codes[i * self.dim + k]))
                    .sum::<f64>()
                    / total
            })
            .collect()
    }
}

/// [`evaluate_with`] with each view's appearance code from `codes` ([`ViewCodes`], built
/// for this model), or the model's rendering code (the mean unless set) without them.
///
/// # Errors
/// As [`evaluate`].
pub fn evaluate_appearance(
    model: &Model,
    data: &Dataset,
    views: &[usize],
    downscale: u32,
    codes: Option<&ViewCodes>,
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
        let code = codes.map(|c| c.code(&v.c2w));
        let r = model.render_view_with_code(&v.c2w, &v.intrinsics, downscale, code.as_deref())?;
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

/// Held-out views scored on their right halves, NeRF-W's protocol for models with appearance
/// codes: once rendered with the mean code, once with a code fitted to the view's left half
/// (the rest of the model fixed). Both reports score the same pixels.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct HalfReport {
    /// Right halves rendered with the mean code.
    pub mean_code: EvalReport,
    /// Right halves rendered with the code fitted on the left half.
    pub fitted_code: EvalReport,
}

impl HalfReport {
    /// The mean PSNR and SSIM of both, for `metrics.json`.
    pub fn to_json(&self) -> serde_json::Value {
        serde_json::json!({
            "mean_code_psnr": self.mean_code.mean_psnr(),
            "mean_code_ssim": self.mean_code.mean_ssim(),
            "fitted_code_psnr": self.fitted_code.mean_psnr(),
            "fitted_code_ssim": self.fitted_code.mean_ssim(),
        })
    }
}

impl std::fmt::Display for HalfReport {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let db = |r: &EvalReport| r.mean_psnr().unwrap_or(f64::NAN);
        write!(
            f,
            "right halves of {} views: {:.2} dB with the mean code, {:.2} dB with a code fitted on the left half",
            self.mean_code.views.len(),
            db(&self.mean_code),
            db(&self.fitted_code)
        )
    }
}

/// Rays per step of [`fit_appearance`].
const FIT_RAYS: usize = 1024;
/// Its learning rate.
const FIT_LEARNING_RATE: f64 = 0.02;

/// An appearance code for one image: the model's rendering code, refined by `steps` Adam steps
/// on random pixels of `image` (at the size of camera `k`) in the columns `columns` with
/// everything else fixed. Empty for a model without codes.
///
/// # Errors
/// Rendering and optimizer errors; [`TrainError::Data`] when the columns hold no valid ray.
pub fn fit_appearance(
    model: &Model,
    image: &Array3<f32>,
    c2w: &nerf_pose::CameraToWorld,
    k: &nerf_pose::Intrinsics,
    downscale: u32,
    columns: std::ops::Range<u32>,
    steps: usize,
) -> Result<Vec<f32>, TrainError> {
    use rand::Rng;
    let Some(a) = model.config().appearance else {
        return Ok(Vec::new());
    };
    let offset = model.ray_offset(downscale);
    let pose = model.to_model(c2w);
    let (w, h) = (
        k.width.min(image.dim().1 as u32),
        k.height.min(image.dim().0 as u32),
    );
    let columns = columns.start.min(w)..columns.end.min(w);
    let pixels: Vec<(nerf_render::Ray, [f32; 3])> = (0..h)
        .flat_map(|y| columns.clone().map(move |x| (x, y)))
        .filter_map(|(x, y)| {
            let ray = nerf_render::pixel_ray(&pose, k, x, y, offset)?;
            let (x, y) = (x as usize, y as usize);
            Some((ray, std::array::from_fn(|c| image[[y, x, c]])))
        })
        .collect();
    if pixels.is_empty() {
        return Err(TrainError::Data(
            "no valid ray in the pixels to fit an appearance code to".into(),
        ));
    }
    let mut code = model.render_appearance().to_vec();
    let mut adam = nerf_mlp::Adam::new(
        nerf_mlp::AdamConfig {
            learning_rate: FIT_LEARNING_RATE,
            ..Default::default()
        },
        a.dim,
    )?;
    let config = model.render_config();
    let mut workspace = nerf_render::TrainWorkspace::new(rayon::current_num_threads());
    for step in 0..steps as u64 {
        let mut rng = nerf_render::ray_rng(0xf17_a99e, step);
        let (rays, targets): (Vec<_>, Vec<_>) = (0..FIT_RAYS.min(pixels.len()))
            .map(|_| pixels[rng.random_range(0..pixels.len())])
            .unzip();
        let mut field = model.field(model.coarse());
        field.appearance = Some(nerf_render::Appearance {
            codes: &code,
            dim: a.dim,
            rows: nerf_render::AppearanceRows::All(0),
        });
        nerf_render::train_step(&field, None, &rays, &targets, &config, step, &mut workspace)?;
        let grad = workspace.coarse.appearance.clone();
        adam.step(&mut code, &grad, FIT_LEARNING_RATE)?;
    }
    Ok(code)
}

/// [`HalfReport`] for `views`: each view's code fitted on its left half in `steps` steps
/// ([`fit_appearance`]), both renders scored on the right half. The model's rendering code is
/// the mean again afterwards.
///
/// # Errors
/// As [`evaluate`] and [`fit_appearance`].
pub fn evaluate_halves(
    model: &mut Model,
    data: &Dataset,
    views: &[usize],
    downscale: u32,
    steps: usize,
) -> Result<HalfReport, TrainError> {
    let mut report = HalfReport::default();
    let result = (|| {
        for &i in views {
            let v = data
                .views
                .get(i)
                .ok_or_else(|| TrainError::Data(format!("view {i} is not in the dataset")))?;
            let gt = ground_truth(data, i, downscale, model.config().background)?;
            let half = v.intrinsics.width / 2;
            let right = gt.slice(ndarray::s![.., half as usize.., ..]);
            model.set_render_appearance(None)?;
            let code =
                fit_appearance(model, &gt, &v.c2w, &v.intrinsics, downscale, 0..half, steps)?;
            for (fitted, out) in [
                (false, &mut report.mean_code),
                (true, &mut report.fitted_code),
            ] {
                model.set_render_appearance(fitted.then_some(code.as_slice()))?;
                let r = model.render_view(&v.c2w, &v.intrinsics, downscale)?;
                let rgb = r.rgb.slice(ndarray::s![.., half as usize.., ..]);
                out.views.push(ViewScore {
                    view: i,
                    image: v.path.clone(),
                    psnr: nerf_metrics::psnr(&rgb, &right)?,
                    ssim: nerf_metrics::ssim(&rgb, &right).ok(),
                    seconds: r.seconds,
                    rays: r.rays,
                });
            }
        }
        Ok(())
    })();
    model.set_render_appearance(None)?;
    result.map(|()| report)
}
