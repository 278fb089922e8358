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

/// The buffers of one network pass, reused from step to step.
#[derive(Debug, Default)]
struct PassBuffers {
    /// The pass's samples; filled (and maybe cut) by the caller before [`PassBuffers::run`].
    samples: SampleRows,
    direction: Array2<f32>,
    cache: ForwardCache<f32>,
    raw: Vec<f32>,
    d_rgb: Array2<f32>,
    d_density: Array1<f32>,
    /// The depth term (times its weight) summed over the rays of the lane's step so far.
    depth_sum: f64,
}

/// The colour a training ray's leftover light goes on: a random one drawn from its stream
/// with [`RenderConfig::random_background`], else the configured background.
fn ray_background(config: &RenderConfig, rng: &mut ChaCha8Rng) -> [f32; 3] {
    if config.random_background {
        std::array::from_fn(|_| rng.random::<f32>())
    } else {
        config.background
    }
}

fn ensure(a: &mut Array2<f32>, shape: (usize, usize)) {
    nerf_mlp::reshape_buffer(a, shape);
}

impl PassBuffers {
    /// Queries `field` at `t` along `rays` (whose samples `self.samples` holds), composites,
    /// adds this pass's loss gradient into `grads` and returns the squared error summed over
    /// rays and channels, and the weights.
    #[allow(clippy::too_many_arguments)]
    fn run(
        &mut self,
        field: &Field<'_>,
        rays: &[Ray],
        targets: Targets<'_>,
        t: &[Vec<f32>],
        rngs: &mut [ChaCha8Rng],
        config: &RenderConfig,
        scale: f32,
        first_ray: usize,
        grads: &mut FieldGradients,
        deferred: &mut Deferred,
        steps: Option<&[Vec<f32>]>,
        ray_grads: Option<&mut [RayGradient]>,
    ) -> Result<(f64, Vec<Vec<f32>>), RenderError> {
        let n: usize = t.iter().map(Vec::len).sum();
        if self.samples.len() != n {
            return Err(RenderError::Invalid(format!(
                "a training pass got {} sample rows for {n} samples",
                self.samples.len()
            )));
        }
        if n == 0 {
            // No ray has a sample (all in empty space): each shows the background.
            let se = (0..rays.len())
                .map(|r| {
                    let background = ray_background(config, &mut rngs[r]);
                    let tg = targets.on(r, background, config.background);
                    (0..3)
                        .map(|k| f64::from(background[k] - tg[k]).powi(2))
                        .sum::<f64>()
                })
                .sum();
            return Ok((se, vec![Vec::new(); rays.len()]));
        }
        if let Some(enc) = field.direction_encoding {
            ensure(&mut self.direction, (n, field.direction_dim()));
            encode_directions(
                field,
                enc,
                &self.samples.dirs,
                t,
                first_ray,
                &mut self.direction,
            )?;
        }
        let direction = field
            .direction_encoding
            .is_some()
            .then(|| self.direction.view());
        field.mlp.forward_train_into(
            &self.samples.encoded.view(),
            direction.as_ref(),
            &mut self.cache,
        )?;
        self.raw.clear();
        self.raw.extend(self.cache.density().iter());
        let mut offset = 0;
        for (ts, rng) in t.iter().zip(rngs.iter_mut()) {
            add_raw_noise(
                &mut self.raw[offset..offset + ts.len()],
                config.raw_noise_std,
                rng,
            );
            offset += ts.len();
        }
        ensure(&mut self.d_rgb, (n, 3));
        if self.d_density.len() != n {
            let mut v = std::mem::take(&mut self.d_density)
                .into_raw_vec_and_offset()
                .0;
            v.resize(n, 0.0);
            self.d_density = Array1::from_vec(v);
        }
        let rgb_out = self.cache.rgb();
        let rgb: Vec<[f32; 3]> = rgb_out
            .rows()
            .into_iter()
            .map(|r| [r[0], r[1], r[2]])
            .collect();
        let mut squared_error = 0.0_f64;
        let mut weights = Vec::with_capacity(rays.len());
        let mut offset = 0;
        for (r, (ray, ts)) in rays.iter().zip(t).enumerate() {
            let len = ts.len();
            // Drawn after the ray's samples, so they stay what they were.
            let background = ray_background(config, &mut rngs[r]);
            let target = targets.on(r, background, config.background);
            let samples = RaySamples {
                t: ts,
                raw_density: &self.raw[offset..offset + len],
                rgb: &rgb[offset..offset + len],
                direction_norm: ray.direction_norm(),
                steps: steps.map(|s| s[r].as_slice()),
            };
            let ray_index = first_ray + r;
            let c = composite(&samples, background, config.density_activation, ray_index)?;
            let err: [f32; 3] = std::array::from_fn(|k| c.rgb[k] - target[k]);
            squared_error += err
                .iter()
                .map(|e| f64::from(*e) * f64::from(*e))
                .sum::<f64>();
            let mut d_weights = (config.distortion > 0.0 && len > 1).then(|| {
                let (m, d) = disparity_intervals(ts, samples.steps, config.near, config.far);
                let w: Vec<f64> = c.weights.iter().map(|&w| f64::from(w)).collect();
                let (_, grad) = distortion_loss(&m, &d, &w);
                // The colour loss is a mean over 3 x rays values; this one over rays.
                let k = f64::from(config.distortion) * 3.0 * f64::from(scale);
                grad.into_iter().map(|g| g * k).collect::<Vec<f64>>()
            });
            if let Some(depth) = targets
                .depth
                .map(|d| d[r])
                .filter(|d| config.depth_weight > 0.0 && d.is_finite() && *d > 0.0 && len > 0)
            {
                let w: Vec<f64> = c.weights.iter().map(|&w| f64::from(w)).collect();
                let (loss, grad) = depth_loss(ts, depth, &w);
                let weight = f64::from(config.depth_weight);
                self.depth_sum += weight * loss;
                // A mean over rays, as the distortion loss.
                let k = weight * 3.0 * f64::from(scale);
                let into = d_weights.get_or_insert_with(|| vec![0.0; len]);
                for (a, g) in into.iter_mut().zip(grad) {
                    *a += g * k;
                }
            }
            let g = composite_backward_weights(
                &samples,
                background,
                config.density_activation,
                ray_index,
                err.map(|e| 2.0 * e * scale),
                0.0,
                0.0,
                d_weights.as_deref(),
            )?;
            for i in 0..len {
                for k in 0..3 {
                    self.d_rgb[[offset + i, k]] = g.rgb[i][k];
                }
                self.d_density[offset + i] = g.raw_density[i];
            }
            weights.push(c.weights);
            offset += len;
        }
        let inputs = field.mlp.backward(
            &mut self.cache,
            &self.d_rgb.view(),
            &self.d_density.view(),
            &mut grads.mlp,
        )?;
        if let Some(out) = ray_grads {
            self.ray_gradients(field, rays, t, config, &inputs, out)?;
        }
        if field.position_encoding.num_params() > 0 {
            for (to, from) in [
                (&mut deferred.points, self.samples.points.view()),
                (&mut deferred.grads, inputs.position.view()),
            ] {
                match from.as_slice() {
                    Some(v) => to.extend_from_slice(v),
                    None => to.extend(from.iter()),
                }
            }
        }
        if let (Some(app), Some(d)) = (field.appearance, inputs.direction.as_ref()) {
            let first = d.ncols() - app.dim;
            let mut row = 0;
            for (r, ts) in t.iter().enumerate() {
                let at = app.row(first_ray + r) * app.dim;
                let g = &mut grads.appearance[at..at + app.dim];
                for _ in ts {
                    for (a, v) in g.iter_mut().zip(d.row(row).iter().skip(first)) {
                        *a += v;
                    }
                    row += 1;
                }
            }
        }
        if let (Some(enc), Some(d)) = (field.direction_encoding, inputs.direction.as_ref())
            && enc.num_params() > 0
        {
            let d = d.slice(ndarray::s![.., ..enc.output_dim()]);
            enc.backward(&self.samples.dirs.view(), &d, &mut grads.direction_encoding)?;
        }
        Ok((squared_error, weights))
    }
}

impl PassBuffers {
    /// Adds this pass's [`RayGradient`]s into `out` (one per ray), from the network's input
    /// gradients: through the encodings, the contraction, and `x = o + t d`.
    fn ray_gradients(
        &self,
        field: &Field<'_>,
        rays: &[Ray],
        t: &[Vec<f32>],
        config: &RenderConfig,
        inputs: &nerf_mlp::InputGradients<f32>,
        out: &mut [RayGradient],
    ) -> Result<(), RenderError> {
        let dx = field
            .position_encoding
            .backward_input(&self.samples.points.view(), &inputs.position.view())?;
        let du = match (field.direction_encoding, inputs.direction.as_ref()) {
            (Some(enc), Some(d)) => Some(enc.backward_input(
                &self.samples.dirs.view(),
                &d.slice(ndarray::s![.., ..enc.output_dim()]),
            )?),
            _ => None,
        };
        let contraction = config.march.as_ref().and_then(|m| m.contraction().copied());
        let mut row = 0;
        for ((ray, ts), g) in rays.iter().zip(t).zip(out.iter_mut()) {
            let unit = ray.unit_direction();
            let norm = ray.direction_norm();
            let mut d = [0.0_f32; 3];
            for &ti in ts {
                let gx = [dx[[row, 0]], dx[[row, 1]], dx[[row, 2]]];
                let gp = contraction.map_or(gx, |c| c.backward(ray.at(ti), gx));
                for k in 0..3 {
                    g.origin[k] += gp[k];
                    d[k] += ti * gp[k];
                }
                if let Some(du) = &du {
                    for k in 0..3 {
                        d[k] += du[[row, k]] / norm;
                    }
                }
                row += 1;
            }
            let along: f32 = (0..3).map(|k| d[k] * unit[k]).sum();
            for k in 0..3 {
                g.direction[k] += d[k] - along * unit[k];
            }
        }
        Ok(())
    }
}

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

/// Buffers of the density-only pass that finds where marched rays turn opaque (and which
/// samples are all but empty), kept from chunk to chunk.
#[derive(Debug, Default)]
struct StopBuffers {
    density: ForwardCache<f32>,
    /// The densities of the rows of a round.
    raw: Vec<f32>,
    /// Where the kept rows are gathered.
    kept: SampleRows,
    /// The kept rows, in ray order.
    rows: Vec<usize>,
}

impl StopBuffers {
    /// Marches `rays` (each drawing its jitter from its `rngs`) and keeps each ray's
    /// samples up to where its transmittance falls below `config.train_stop_transmittance`,
    /// less those before with an opacity below `config.train_min_alpha`, by the density of
    /// every sample (no colour, no gradient). Returns the kept depths and steps of each ray,
    /// with `samples` holding their rows, encoded (the training pass encodes nothing again).
    ///
    /// The rays are marched in rounds ([`MARCH_ROUND`] samples, then as many again, then
    /// twice the last, up to 32 times), and a ray that has turned opaque is not marched on,
    /// so the samples behind a surface are neither marched nor encoded. The samples and their densities are those of marching every ray to its end,
    /// so the samples kept are the same too (except that a NaN density behind the point where
    /// a ray turned opaque is not looked at; one before it keeps the whole ray, for the
    /// training pass to report).
    fn march_and_cut(
        &mut self,
        field: &Field<'_>,
        marcher: &Marcher,
        rays: &[Ray],
        rngs: &mut [ChaCha8Rng],
        config: &RenderConfig,
        samples: &mut SampleRows,
    ) -> Result<PlannedSamples, RenderError> {
        let n = rays.len();
        let mut states: Vec<MarchState> = rays
            .iter()
            .zip(rngs.iter_mut())
            .map(|(ray, rng)| {
                marcher.start(ray, config.near, config.far, config.perturb.then_some(rng))
            })
            .collect();
        let mut t = vec![Vec::new(); n];
        let mut dts = vec![Vec::new(); n];
        // Each ray's densities, and its rows in `samples` as (first, count) per round.
        let mut raw = vec![Vec::new(); n];
        let mut segments: Vec<Vec<(usize, usize)>> = vec![Vec::new(); n];
        let stop = config.train_stop_transmittance;
        let mut scans: Vec<OpacityScan> = rays
            .iter()
            .map(|ray| OpacityScan::new(ray.direction_norm(), config.density_activation, stop))
            .collect();
        samples.clear(field);
        let mut alive: Vec<usize> = (0..n).collect();
        // Rounds of 16, 16, 32, 64... samples: few rounds for the long rays that stay clear.
        let mut round = 0_u32;
        while !alive.is_empty() {
            let limit = MARCH_ROUND << round.saturating_sub(1).min(5);
            round += 1;
            let mut round_t = vec![Vec::new(); alive.len()];
            let mut round_dts = vec![Vec::new(); alive.len()];
            for ((&r, ts), ds) in alive.iter().zip(&mut round_t).zip(&mut round_dts) {
                marcher.advance(&rays[r], &mut states[r], limit, ts, ds);
            }
            let round_rays: Vec<Ray> = alive.iter().map(|&r| rays[r]).collect();
            let mut row = samples.append(field, &round_rays, &round_t, config)?;
            densities(field, samples, row, &mut self.density, &mut self.raw)?;
            let mut at = 0;
            let mut next = Vec::with_capacity(alive.len());
            for ((&r, ts), ds) in alive.iter().zip(&round_t).zip(&round_dts) {
                let len = ts.len();
                if len == 0 {
                    continue;
                }
                segments[r].push((row, len));
                raw[r].extend_from_slice(&self.raw[at..at + len]);
                t[r].extend_from_slice(ts);
                dts[r].extend_from_slice(ds);
                row += len;
                at += len;
                scans[r].extend(&self.raw[at - len..at], ds);
                if !scans[r].opaque() && !states[r].done() {
                    next.push(r);
                }
            }
            alive = next;
        }

        // alpha < a  <=>  sigma dl < -ln(1 - a).
        let min_depth = -(1.0 - f64::from(config.train_min_alpha)).ln();
        self.rows.clear();
        for (r, ray) in rays.iter().enumerate() {
            let (ts, ds, raw) = (&mut t[r], &mut dts[r], &raw[r]);
            let keep = scans[r].kept(raw.len());
            let norm = f64::from(ray.direction_norm());
            let rows = segments[r]
                .iter()
                .flat_map(|&(first, len)| first..first + len);
            let mut kept = 0;
            for (i, row) in rows.take(keep).enumerate() {
                if min_depth > 0.0 {
                    let depth = config.density_activation.apply(f64::from(raw[i]))
                        * f64::from(ds[i]).max(0.0)
                        * norm;
                    // NaN is kept, for the training pass to report.
                    if !(depth.is_nan() || depth >= min_depth) {
                        continue;
                    }
                }
                self.rows.push(row);
                ts[kept] = ts[i];
                ds[kept] = ds[i];
                kept += 1;
            }
            ts.truncate(kept);
            ds.truncate(kept);
        }
        self.kept.gather(samples, &self.rows);
        std::mem::swap(samples, &mut self.kept);
        Ok(PlannedSamples {
            t,
            steps: Some(dts),
        })
    }
}

/// The density of each of `samples`' rows from `first` on into `out`.
fn densities(
    field: &Field<'_>,
    samples: &SampleRows,
    first: usize,
    cache: &mut ForwardCache<f32>,
    out: &mut Vec<f32>,
) -> Result<(), RenderError> {
    out.clear();
    if samples.len() <= first {
        return Ok(());
    }
    let Some((density, _)) = field
        .mlp
        .forward_density_into(&samples.encoded.slice(s![first.., ..]), cache)?
    else {
        return Err(RenderError::Invalid(
            "a density-only pass needs a network whose density has its own head".into(),
        ));
    };
    out.extend(density.iter());
    Ok(())
}

/// A lane's sample positions and the gradients of the position encoding's outputs, rows in
/// ray order, kept for the encoding's parameter backward until every lane has run. That
/// pass then runs once over all lanes' samples, in parallel over the encoding's parameter
/// parts (a hash grid's levels), into the step's gradient: no lane keeps (zeroes, sums) a
/// copy of a table of millions of entries, and each entry sums its contributions in ray
/// order whatever the lane count.
#[derive(Debug, Default)]
struct Deferred {
    points: Vec<f32>,
    grads: Vec<f32>,
}

impl Deferred {
    fn clear(&mut self) {
        self.points.clear();
        self.grads.clear();
    }
}

/// The deferred parameter backward of `encoding` over `deferred` (in order) into `d`, in
/// parallel over contiguous groups of its parameter parts, one group per thread.
fn scatter_deferred<'a>(
    encoding: &dyn nerf_encoding::Encoding<f32>,
    deferred: impl Iterator<Item = &'a Deferred>,
    d: &mut [f32],
) -> Result<(), RenderError> {
    if encoding.num_params() == 0 {
        return Ok(());
    }
    let width = encoding.output_dim();
    let views = deferred
        .filter(|b| !b.points.is_empty())
        .map(|b| {
            let n = b.points.len() / 3;
            Ok((
                ArrayView2::from_shape((n, 3), &b.points[..])?,
                ArrayView2::from_shape((n, width), &b.grads[..])?,
            ))
        })
        .collect::<Result<Vec<_>, ndarray::ShapeError>>()
        .map_err(|e| RenderError::Invalid(format!("deferred encoding gradients: {e}")))?;
    let parts = encoding.param_parts();
    let per_group = parts.len().div_ceil(rayon::current_num_threads().max(1));
    let mut groups = Vec::new();
    let mut rest = d;
    let mut at = 0;
    for first in (0..parts.len()).step_by(per_group.max(1)) {
        let range = first..(first + per_group).min(parts.len());
        let end = parts[range.end - 1].end;
        let (head, tail) = rest.split_at_mut(end - at);
        groups.push((range, head));
        rest = tail;
        at = end;
    }
    groups.into_par_iter().try_for_each(|(range, slice)| {
        views
            .iter()
            .try_for_each(|(x, g)| encoding.backward_params_parts(x, g, range.clone(), slice))
    })?;
    Ok(())
}

/// The samples of one ray in normalised disparity, `(1/near - 1/t) / (1/near - 1/far)`:
/// midpoints and widths (from the marched intervals, else the differences of `t`).
fn disparity_intervals(
    t: &[f32],
    steps: Option<&[f32]>,
    near: f32,
    far: f32,
) -> (Vec<f64>, Vec<f64>) {
    let (near, far) = (f64::from(near), f64::from(far));
    let span = (1.0 / near - 1.0 / far).max(f64::MIN_POSITIVE);
    let m = t
        .iter()
        .map(|&t| (1.0 / near - 1.0 / f64::from(t).max(near)) / span)
        .collect();
    let d = (0..t.len())
        .map(|i| {
            let dt = match steps {
                Some(s) => f64::from(s[i]),
                None if i + 1 < t.len() => f64::from(t[i + 1] - t[i]),
                None => f64::from(t[i] - t[i.saturating_sub(1)]),
            };
            let ti = f64::from(t[i]).max(near);
            dt.max(0.0) / (ti * ti * span)
        })
        .collect();
    (m, d)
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
mod tests {
    use super::*;
    use crate::composite::samples_before_opaque;
    use crate::occupancy::{Aabb, OccupancyGrid};
    use nerf_encoding::{Encoding, HashGrid, HashGridConfig, SphericalHarmonics};
    use nerf_mlp::{Mlp, MlpConfig};
    use rand::SeedableRng;

    /// Marching in rounds and stopping each ray once it is opaque keeps exactly the samples,
    /// steps and encoded rows of marching every ray to its end and cutting it afterwards
    /// (the densities computed in one batch), and leaves every ray's generator where
    /// marching it whole does. The rays turn opaque in the first round, in later ones, or
    /// never.
    #[test]
    #[allow(clippy::unwrap_used)]
    fn marching_in_rounds_keeps_the_samples_of_marching_whole_rays() {
        let mut grid = HashGrid::<f32>::new(
            HashGridConfig {
                levels: 4,
                features: 2,
                log2_table_size: 10,
                base_resolution: 4,
                finest_resolution: 16,
                aabb_min: [-1.5; 3],
                aabb_max: [1.5; 3],
            },
            1,
        )
        .unwrap();
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        for p in grid.params_mut() {
            *p = rng.random_range(-0.5..0.5);
        }
        let sh = SphericalHarmonics::new(4).unwrap();
        let config = MlpConfig {
            width: 16,
            depth: 1,
            colour_width: 16,
            colour_depth: 1,
            ..MlpConfig::small(8, 16)
        };
        let mut mlp = Mlp::<f32>::new(config, 2).unwrap();
        let alpha = mlp.layers().iter().position(|l| l.name == "alpha").unwrap();
        // Raw densities spread over tens of units: empty and opaque samples.
        mlp.layer_params_mut(alpha).0.mapv_inplace(|w| w * 40.0);
        let aabb = Aabb {
            min: [-1.5; 3],
            max: [1.5; 3],
        };
        let mut occupancy = OccupancyGrid::new(aabb, 8, 0.01).unwrap();
        let dens: Vec<f32> = (0..512).map(|i| f32::from(i % 3 != 0)).collect();
        occupancy.update(&dens, 0.9).unwrap();
        let marcher = Marcher::new(occupancy, 0.03, 512).unwrap();
        let rays: Vec<Ray> = (0..48)
            .map(|_| {
                let to: [f32; 3] = std::array::from_fn(|_| rng.random_range(-1.2..1.2));
                let origin = [0.3, -4.0, 0.2];
                Ray {
                    origin,
                    direction: std::array::from_fn(|k| (to[k] - origin[k]) * 0.25),
                }
            })
            .collect();
        let mut rounds_past_first = 0;
        let mut cut_in_first = 0;
        let mut dropped_empty = 0;
        // Around -1 rays turn opaque after the first round, around 30 in it.
        for (bias, stop, min_alpha) in [
            (-1.0, 1e-4, 0.0),
            (-1.0, 0.0, 1e-4),
            (-1.0, 1e-3, 1e-3),
            (30.0, 1e-4, 1e-4),
        ] {
            mlp.layer_params_mut(alpha).1.fill(bias);
            let field = Field {
                mlp: &mlp,
                position_encoding: &grid,
                direction_encoding: Some(&sh as &dyn Encoding<f32>),
                appearance: None,
            };
            let config = RenderConfig {
                near: 0.5,
                far: 12.0,
                perturb: true,
                density_activation: crate::DensityActivation::Softplus,
                train_stop_transmittance: stop,
                train_min_alpha: min_alpha,
                march: Some(std::sync::Arc::new(marcher.clone())),
                ..RenderConfig::default()
            };
            let fresh =
                || -> Vec<ChaCha8Rng> { (0..rays.len()).map(|i| ray_rng(7, i as u64)).collect() };

            // Whole rays, then the cut.
            let mut whole_rngs = fresh();
            let plan = plan_samples(&config, &rays, &mut whole_rngs);
            let steps = plan.steps.unwrap();
            let mut whole = SampleRows::default();
            whole.fill(&field, &rays, &plan.t, &config).unwrap();
            let (density, _) = mlp.forward_density(&whole.encoded.view()).unwrap().unwrap();
            let mut expected_rows = Vec::new();
            let mut expected = Vec::new();
            let mut first = 0;
            for (r, ray) in rays.iter().enumerate() {
                let n = plan.t[r].len();
                let raw: Vec<f32> = density.iter().skip(first).take(n).copied().collect();
                let keep = samples_before_opaque(
                    &raw,
                    &steps[r],
                    ray.direction_norm(),
                    config.density_activation,
                    stop,
                );
                if keep > MARCH_ROUND && keep < n {
                    rounds_past_first += 1;
                }
                if keep <= MARCH_ROUND && keep < n {
                    cut_in_first += 1;
                }
                let mut kept = (Vec::new(), Vec::new());
                for i in 0..keep {
                    let opacity = 1.0
                        - (-config.density_activation.apply(f64::from(raw[i]))
                            * f64::from(steps[r][i])
                            * f64::from(ray.direction_norm()))
                        .exp();
                    if opacity < f64::from(min_alpha) {
                        dropped_empty += 1;
                        continue;
                    }
                    kept.0.push(plan.t[r][i]);
                    kept.1.push(steps[r][i]);
                    expected_rows.push(first + i);
                }
                expected.push(kept);
                first += n;
            }

            let mut rngs = fresh();
            let mut samples = SampleRows::default();
            let cut = StopBuffers::default()
                .march_and_cut(&field, &marcher, &rays, &mut rngs, &config, &mut samples)
                .unwrap();
            let (t, dts) = (cut.t, cut.steps.unwrap());
            for (r, (want_t, want_dts)) in expected.iter().enumerate() {
                assert_eq!(&t[r], want_t, "stop {stop}, min alpha {min_alpha}: ray {r}");
                assert_eq!(&dts[r], want_dts, "ray {r}'s steps");
            }
            assert_eq!(samples.len(), expected_rows.len());
            for (row, &want) in expected_rows.iter().enumerate() {
                for (a, b) in [
                    (&samples.points, &whole.points),
                    (&samples.dirs, &whole.dirs),
                    (&samples.encoded, &whole.encoded),
                ] {
                    assert_eq!(a.row(row), b.row(want), "row {row}");
                }
            }
            for (a, b) in rngs.iter_mut().zip(&mut whole_rngs) {
                assert_eq!(a.random::<u64>(), b.random::<u64>());
            }
        }
        assert!(
            rounds_past_first > 0 && cut_in_first > 0 && dropped_empty > 0,
            "rays cut past the first round {rounds_past_first}, in it {cut_in_first}; \
             empty samples dropped {dropped_empty}"
        );
    }
}
