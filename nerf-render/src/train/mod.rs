//! One training step: render a batch of rays through the coarse (and fine) field, compare with
//! the target colours, and back-propagate the loss through compositing, the networks and any
//! trainable encoding.
//!
//! The loss is the original's: `mse(coarse) + mse(fine)`, each the mean over rays and
//! channels. The fine pass samples from the coarse weights without differentiating through
//! them (as the original), so the fine loss trains only the fine network.
//!
//! The batch is split into `lanes` contiguous slices processed in parallel (rayon), each in
//! sub-chunks of `chunk_rays` that reuse one set of buffers; each lane accumulates its own
//! gradient and the lanes are summed in order. Ray `i` draws its samples from
//! `ray_rng(seed, i)`, so a step is a deterministic function of its inputs and the lane count.

use ndarray::{Array1, Array2, ArrayView2, s};
use nerf_mlp::ForwardCache;
use rand::Rng;
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;

use crate::composite::{
    OpacityScan, RaySamples, composite, composite_backward_weights, depth_loss, distortion_loss,
};
use crate::occupancy::{MarchState, Marcher};
use crate::renderer::{Field, MARCH_ROUND, RenderConfig, SampleRows, encode_directions, validate};
use crate::sampling::{PlannedSamples, add_raw_noise, hierarchical, plan_samples, ray_rng};
use crate::{Ray, RenderError};

/// A batch's target colours, with each pixel's alpha where the images have one.
#[derive(Debug, Clone, Copy)]
pub struct Targets<'a> {
    /// Each ray's colour (composited on [`RenderConfig::background`] where it has alpha).
    pub rgb: &'a [[f32; 3]],
    /// Each ray's alpha in `[0, 1]`, for images with alpha (rendered objects): with
    /// [`RenderConfig::random_background`] the target is composited again on the ray's
    /// random colour, `rgb + (1 - alpha) (random - background)`. `None`: opaque photos, whose
    /// targets stay as they are.
    pub alpha: Option<&'a [f32]>,
    /// Each ray's depth target along it (its `t`, model units) for sparse depth supervision
    /// with [`RenderConfig::depth_weight`]; NaN for a ray without one. `None`: no ray has one.
    pub depth: Option<&'a [f32]>,
}

impl<'a> Targets<'a> {
    /// The targets of rays `range`.
    fn range(self, range: std::ops::Range<usize>) -> Targets<'a> {
        Targets {
            rgb: &self.rgb[range.clone()],
            alpha: self.alpha.map(|a| &a[range.clone()]),
            depth: self.depth.map(|d| &d[range]),
        }
    }

    /// Ray `i`'s target when its leftover light goes on `background` instead of `base`.
    fn on(&self, i: usize, background: [f32; 3], base: [f32; 3]) -> [f32; 3] {
        let t = self.rgb[i];
        match self.alpha {
            Some(a) if background != base => {
                std::array::from_fn(|k| t[k] + (1.0 - a[i]) * (background[k] - base[k]))
            }
            _ => t,
        }
    }
}

impl<'a> From<&'a [[f32; 3]]> for Targets<'a> {
    fn from(rgb: &'a [[f32; 3]]) -> Self {
        Targets {
            rgb,
            alpha: None,
            depth: None,
        }
    }
}

impl<'a> From<&'a Vec<[f32; 3]>> for Targets<'a> {
    fn from(rgb: &'a Vec<[f32; 3]>) -> Self {
        Targets {
            rgb,
            alpha: None,
            depth: None,
        }
    }
}

/// Gradients for one field: its network's parameters and its encodings' parameters.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct FieldGradients {
    /// Same layout as `Mlp::params`.
    pub mlp: Vec<f32>,
    /// The position encoding's parameters (empty for a fixed encoding).
    pub position_encoding: Vec<f32>,
    /// The direction encoding's parameters (empty for a fixed or absent one).
    pub direction_encoding: Vec<f32>,
    /// The appearance codes' (empty without them), laid out as `Appearance::codes`.
    pub appearance: Vec<f32>,
}

impl FieldGradients {
    /// Zeros of `field`'s shapes, reusing the allocations; the position encoding's empty
    /// unless `position` (lanes defer it, see [`Deferred`]).
    fn fit(&mut self, field: &Field<'_>, position: bool) {
        let fit = |v: &mut Vec<f32>, n: usize| {
            v.clear();
            v.resize(n, 0.0);
        };
        fit(&mut self.mlp, field.mlp.num_params());
        fit(
            &mut self.position_encoding,
            if position {
                field.position_encoding.num_params()
            } else {
                0
            },
        );
        fit(
            &mut self.direction_encoding,
            field.direction_encoding.map_or(0, |e| e.num_params()),
        );
        fit(
            &mut self.appearance,
            field.appearance.map_or(0, |a| a.codes.len()),
        );
    }

    fn add(&mut self, other: &Self) {
        for (a, b) in [
            (&mut self.mlp, &other.mlp),
            (&mut self.position_encoding, &other.position_encoding),
            (&mut self.direction_encoding, &other.direction_encoding),
            (&mut self.appearance, &other.appearance),
        ] {
            for (x, y) in a.iter_mut().zip(b) {
                *x += y;
            }
        }
    }

    /// Whether every gradient is finite.
    pub fn is_finite(&self) -> bool {
        self.mlp
            .iter()
            .chain(&self.position_encoding)
            .chain(&self.direction_encoding)
            .chain(&self.appearance)
            .all(|g| g.is_finite())
    }
}

/// The gradient of a step's loss with respect to one ray's origin and direction, for pose
/// refinement. The samples' depths are held fixed (sampling is not differentiated) and so is
/// the direction's length (it scales the sample spacing): `direction` is the component
/// perpendicular to the ray, all a rotation of the ray changes to first order.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct RayGradient {
    /// `dL/d origin`.
    pub origin: [f32; 3],
    /// `dL/d direction`, perpendicular to the direction.
    pub direction: [f32; 3],
}

/// What one step measured.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StepStats {
    /// `mse(coarse) + mse(fine)`, the optimised loss.
    pub loss: f64,
    /// The coarse pass's mean squared error.
    pub coarse_mse: f64,
    /// The fine pass's, when there is one.
    pub fine_mse: Option<f64>,
    /// Network queries made (coarse plus fine samples).
    pub samples: usize,
    /// The depth supervision term, [`RenderConfig::depth_weight`] times the mean over the
    /// step's rays of [`crate::depth_loss`] (rays without a target add 0); not in `loss`.
    pub depth_loss: f64,
}

impl StepStats {
    /// PSNR of the best pass (fine if any), for data range 1.
    pub fn psnr(&self) -> f64 {
        -10.0 * self.fine_mse.unwrap_or(self.coarse_mse).log10()
    }
}

mod deferred;
mod pass;
mod stop;

use deferred::*;
use pass::*;
use stop::*;

/// One lane's buffers and gradient accumulators.
#[derive(Debug, Default)]
struct Lane {
    coarse: PassBuffers,
    fine: PassBuffers,
    /// Without the position encoding's parameters (see [`Deferred`]).
    grad_coarse: FieldGradients,
    grad_fine: FieldGradients,
    /// The coarse and the fine pass's.
    deferred: [Deferred; 2],
    squared_error: [f64; 2],
    samples: usize,
    /// The lane's rays' gradients, when the workspace asks for them.
    rays: Vec<RayGradient>,
    /// The density-only pass of [`RenderConfig::train_stop_transmittance`].
    stop: StopBuffers,
}

/// Buffers reused across training steps, and the step's summed gradients.
#[derive(Debug)]
pub struct TrainWorkspace {
    lanes: Vec<Lane>,
    /// The coarse field's gradient of the last step.
    pub coarse: FieldGradients,
    /// The fine field's gradient of the last step (empty without a fine pass).
    pub fine: FieldGradients,
    /// Each ray's gradient of the last step, in ray order, when
    /// [`TrainWorkspace::set_ray_gradients`] is on (else empty).
    pub rays: Vec<RayGradient>,
    ray_gradients: bool,
}

impl TrainWorkspace {
    /// A workspace whose batches are split into `lanes` parallel slices (at least 1). The
    /// lane count fixes the order in which gradients are summed: keep it constant across a
    /// run (and a resumed run) for bit-identical results.
    pub fn new(lanes: usize) -> Self {
        Self {
            lanes: (0..lanes.max(1)).map(|_| Lane::default()).collect(),
            coarse: FieldGradients::default(),
            fine: FieldGradients::default(),
            rays: Vec::new(),
            ray_gradients: false,
        }
    }

    /// Whether steps also compute each ray's [`RayGradient`] into [`TrainWorkspace::rays`]
    /// (off by default: it costs a pass through the encodings' input gradients).
    pub fn set_ray_gradients(&mut self, on: bool) {
        self.ray_gradients = on;
        if !on {
            self.rays.clear();
        }
    }

    /// The number of lanes.
    pub fn lanes(&self) -> usize {
        self.lanes.len()
    }
}

#[allow(clippy::too_many_arguments)]
fn lane_step(
    lane: &mut Lane,
    coarse: &Field<'_>,
    fine: Option<&Field<'_>>,
    rays: &[Ray],
    targets: Targets<'_>,
    config: &RenderConfig,
    seed: u64,
    first_ray: usize,
    scale: f32,
    ray_gradients: bool,
) -> Result<(), RenderError> {
    lane.grad_coarse.fit(coarse, false);
    lane.rays.clear();
    if ray_gradients {
        lane.rays.resize(rays.len(), RayGradient::default());
    }
    match fine {
        Some(f) => lane.grad_fine.fit(f, false),
        None => lane.grad_fine = FieldGradients::default(),
    }
    lane.deferred.iter_mut().for_each(Deferred::clear);
    lane.squared_error = [0.0; 2];
    lane.coarse.depth_sum = 0.0;
    lane.fine.depth_sum = 0.0;
    lane.samples = 0;
    for (c, rays) in rays.chunks(config.chunk_rays).enumerate() {
        let first = first_ray + c * config.chunk_rays;
        let local = c * config.chunk_rays..c * config.chunk_rays + rays.len();
        let targets = targets.range(local.clone());
        let mut rngs: Vec<ChaCha8Rng> = (0..rays.len())
            .map(|i| ray_rng(seed, (first + i) as u64))
            .collect();
        let cut = config.march.as_deref().filter(|_| {
            (config.train_stop_transmittance > 0.0 || config.train_min_alpha > 0.0)
                && config.raw_noise_std == 0.0
                && coarse.mlp.has_separate_density()
        });
        let plan = match cut {
            Some(marcher) => lane.stop.march_and_cut(
                coarse,
                marcher,
                rays,
                &mut rngs,
                config,
                &mut lane.coarse.samples,
            )?,
            None => {
                let plan = plan_samples(config, rays, &mut rngs);
                lane.coarse.samples.fill(coarse, rays, &plan.t, config)?;
                plan
            }
        };
        let (t_coarse, steps) = (plan.t, plan.steps);
        lane.samples += t_coarse.iter().map(Vec::len).sum::<usize>();
        let (se, weights) = lane.coarse.run(
            coarse,
            rays,
            targets,
            &t_coarse,
            &mut rngs,
            config,
            scale,
            first,
            &mut lane.grad_coarse,
            &mut lane.deferred[0],
            steps.as_deref(),
            lane.rays.get_mut(local.clone()),
        )?;
        lane.squared_error[0] += se;
        if let Some(field) = fine.filter(|_| config.uses_fine_pass()) {
            let t_fine: Vec<Vec<f32>> = t_coarse
                .iter()
                .zip(&weights)
                .zip(rngs.iter_mut())
                .map(|((t, w), rng)| {
                    hierarchical(t, w, config.fine_samples, config.perturb.then_some(rng))
                })
                .collect();
            lane.samples += t_fine.iter().map(Vec::len).sum::<usize>();
            lane.fine.samples.fill(field, rays, &t_fine, config)?;
            let (se, _) = lane.fine.run(
                field,
                rays,
                targets,
                &t_fine,
                &mut rngs,
                config,
                scale,
                first,
                &mut lane.grad_fine,
                &mut lane.deferred[1],
                None,
                lane.rays.get_mut(local.clone()),
            )?;
            lane.squared_error[1] += se;
        }
    }
    Ok(())
}

/// One training step on `rays` with target colours `targets`: fills `workspace.coarse` and
/// `workspace.fine` with the gradient of [`StepStats::loss`] and returns the step's
/// statistics. The caller applies the gradients (an optimizer lives with the parameters).
///
/// # Errors
/// As [`crate::render_rays`] (bad config, network errors, NaN from the network naming the
/// ray), and [`RenderError::Invalid`] when `rays`, the targets and their alphas differ in
/// length.
pub fn train_step<'t>(
    coarse: &Field<'_>,
    fine: Option<&Field<'_>>,
    rays: &[Ray],
    targets: impl Into<Targets<'t>>,
    config: &RenderConfig,
    seed: u64,
    workspace: &mut TrainWorkspace,
) -> Result<StepStats, RenderError> {
    validate(config)?;
    let targets = targets.into();
    if rays.len() != targets.rgb.len() || rays.is_empty() {
        return Err(RenderError::Invalid(format!(
            "{} rays and {} targets: need the same, non-zero, number",
            rays.len(),
            targets.rgb.len()
        )));
    }
    if let Some(a) = targets.alpha.filter(|a| a.len() != rays.len()) {
        return Err(RenderError::Invalid(format!(
            "{} rays and {} target alphas: need one alpha per ray",
            rays.len(),
            a.len()
        )));
    }
    if let Some(d) = targets.depth.filter(|d| d.len() != rays.len()) {
        return Err(RenderError::Invalid(format!(
            "{} rays and {} target depths: need one depth (or NaN) per ray",
            rays.len(),
            d.len()
        )));
    }
    for app in coarse
        .appearance
        .iter()
        .chain(fine.and_then(|f| f.appearance.as_ref()))
    {
        app.check(rays.len())?;
    }
    let lanes = workspace.lanes.len();
    let per_lane = rays.len().div_ceil(lanes);
    // The mean over rays and channels.
    let scale = 1.0 / (3.0 * rays.len() as f32);
    let fine = fine.filter(|_| config.uses_fine_pass());
    let ray_gradients = workspace.ray_gradients;
    workspace
        .lanes
        .par_iter_mut()
        .enumerate()
        .filter(|(i, _)| i * per_lane < rays.len())
        .try_for_each(|(i, lane)| {
            let range = i * per_lane..((i + 1) * per_lane).min(rays.len());
            lane_step(
                lane,
                coarse,
                fine,
                &rays[range.clone()],
                targets.range(range.clone()),
                config,
                seed,
                range.start,
                scale,
                ray_gradients,
            )
        })?;
    workspace.coarse.fit(coarse, true);
    match fine {
        Some(f) => workspace.fine.fit(f, true),
        None => workspace.fine = FieldGradients::default(),
    }
    let mut squared_error = [0.0_f64; 2];
    let mut depth = 0.0_f64;
    let mut samples = 0;
    workspace.rays.clear();
    for lane in workspace
        .lanes
        .iter()
        .enumerate()
        .filter(|(i, _)| i * per_lane < rays.len())
        .map(|(_, l)| l)
    {
        workspace.coarse.add(&lane.grad_coarse);
        if fine.is_some() {
            workspace.fine.add(&lane.grad_fine);
        }
        squared_error[0] += lane.squared_error[0];
        squared_error[1] += lane.squared_error[1];
        depth += lane.coarse.depth_sum + lane.fine.depth_sum;
        samples += lane.samples;
        workspace.rays.extend_from_slice(&lane.rays);
    }
    let used = &workspace.lanes[..rays.len().div_ceil(per_lane)];
    scatter_deferred(
        coarse.position_encoding,
        used.iter().map(|l| &l.deferred[0]),
        &mut workspace.coarse.position_encoding,
    )?;
    if let Some(f) = fine {
        scatter_deferred(
            f.position_encoding,
            used.iter().map(|l| &l.deferred[1]),
            &mut workspace.fine.position_encoding,
        )?;
    }
    let denom = 3.0 * rays.len() as f64;
    let coarse_mse = squared_error[0] / denom;
    let fine_mse = fine.map(|_| squared_error[1] / denom);
    Ok(StepStats {
        loss: coarse_mse + fine_mse.unwrap_or(0.0),
        coarse_mse,
        fine_mse,
        samples,
        depth_loss: depth / rays.len() as f64,
    })
}

/// The losses [`train_step`] optimises, computed by the renderer without gradients (for
/// checks): the same samples and noise for the same `seed`, on the fixed background (it
/// does not draw [`RenderConfig::random_background`]'s colours).
///
/// # Errors
/// As [`train_step`].
pub fn loss(
    coarse: &Field<'_>,
    fine: Option<&Field<'_>>,
    rays: &[Ray],
    targets: &[[f32; 3]],
    config: &RenderConfig,
    seed: u64,
) -> Result<StepStats, RenderError> {
    let out = crate::render_rays(coarse, fine, rays, config, seed)?;
    let denom = 3.0 * rays.len() as f64;
    let se =
        |c: &[f32; 3], t: &[f32; 3]| (0..3).map(|k| f64::from(c[k] - t[k]).powi(2)).sum::<f64>();
    let coarse_mse = out
        .iter()
        .zip(targets)
        .map(|(r, t)| se(&r.coarse.rgb, t))
        .sum::<f64>()
        / denom;
    let fine_mse = out
        .iter()
        .zip(targets)
        .map(|(r, t)| r.fine.as_ref().map(|f| se(&f.rgb, t)))
        .sum::<Option<f64>>()
        .map(|s| s / denom);
    let samples = out
        .iter()
        .map(|r| r.coarse.weights.len() + r.fine.as_ref().map_or(0, |f| f.weights.len()))
        .sum();
    Ok(StepStats {
        loss: coarse_mse + fine_mse.unwrap_or(0.0),
        coarse_mse,
        fine_mse,
        samples,
        depth_loss: 0.0,
    })
}

#[cfg(test)]
mod tests;
