//! Rendering batches of rays through a coarse and an optional fine network, in parallel over
//! chunks of rays (rayon), each chunk one batched network call per pass.

use ndarray::{Array2, ArrayView2, ArrayViewMut2, s};
use nerf_encoding::Encoding;
use nerf_mlp::{ForwardCache, Mlp, reshape_buffer};
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;

use crate::composite::{Composite, DensityActivation, RaySamples, composite};
use crate::occupancy::{MarchState, Marcher};
use crate::sampling::{Spacing, add_raw_noise, hierarchical, plan_samples, ray_rng};
use crate::{Ray, RenderError};
use std::sync::Arc;

/// A radiance field: a network with its position and (optional) direction encodings.
#[derive(Clone, Copy)]
pub struct Field<'a> {
    /// The network.
    pub mlp: &'a Mlp<f32>,
    /// Encoding of sample positions.
    pub position_encoding: &'a dyn Encoding<f32>,
    /// Encoding of unit view directions, for networks that take them.
    pub direction_encoding: Option<&'a dyn Encoding<f32>>,
    /// Per-image appearance codes appended to the encoded direction (NeRF-W), for networks
    /// whose colour branch takes them.
    pub appearance: Option<Appearance<'a>>,
}

/// Appearance codes (NeRF-W's per-image embeddings): a table of one `dim`-vector per training
/// image, and which one each ray gets.
#[derive(Debug, Clone, Copy)]
pub struct Appearance<'a> {
    /// `images x dim`, row-major.
    pub codes: &'a [f32],
    /// Length of one code.
    pub dim: usize,
    /// Which code the rays use.
    pub rows: AppearanceRows<'a>,
}

/// Which appearance code a ray uses.
#[derive(Debug, Clone, Copy)]
pub enum AppearanceRows<'a> {
    /// The same row for every ray (rendering).
    All(usize),
    /// Row `rows[i]` for the batch's ray `i` (training).
    PerRay(&'a [u32]),
}

impl Appearance<'_> {
    /// The row ray `ray` of the batch uses.
    pub fn row(&self, ray: usize) -> usize {
        match self.rows {
            AppearanceRows::All(r) => r,
            AppearanceRows::PerRay(rows) => rows[ray] as usize,
        }
    }

    /// The code of batch ray `ray`.
    pub fn code(&self, ray: usize) -> &[f32] {
        let r = self.row(ray);
        &self.codes[r * self.dim..(r + 1) * self.dim]
    }

    pub(crate) fn check(&self, rays: usize) -> Result<(), RenderError> {
        let images = self.codes.len() / self.dim.max(1);
        let bad = match self.rows {
            _ if self.dim == 0 || !self.codes.len().is_multiple_of(self.dim) => true,
            AppearanceRows::All(r) => r >= images,
            AppearanceRows::PerRay(rows) => {
                rows.len() < rays || rows.iter().any(|&r| r as usize >= images)
            }
        };
        if bad {
            return Err(RenderError::Invalid(format!(
                "appearance codes: {} values of dimension {} do not cover the rays' rows",
                self.codes.len(),
                self.dim
            )));
        }
        Ok(())
    }
}

impl Field<'_> {
    /// Columns of the network's direction input: the encoded direction and any appearance code.
    pub fn direction_dim(&self) -> usize {
        self.direction_encoding.map_or(0, |e| e.output_dim()) + self.appearance.map_or(0, |a| a.dim)
    }
}

/// Encodes the sample directions `dirs` (one row per sample of `t`) into `out`, followed by
/// the appearance code of each sample's ray (`first_ray` is the chunk's first ray in the batch).
pub(crate) fn encode_directions(
    field: &Field<'_>,
    enc: &dyn Encoding<f32>,
    dirs: &Array2<f32>,
    t: &[Vec<f32>],
    first_ray: usize,
    out: &mut Array2<f32>,
) -> Result<(), RenderError> {
    let d = enc.output_dim();
    enc.encode_into(&dirs.view(), &mut out.slice_mut(ndarray::s![.., ..d]))?;
    if let Some(app) = field.appearance {
        let mut row = 0;
        for (r, ts) in t.iter().enumerate() {
            let code = app.code(first_ray + r);
            for _ in ts {
                for (o, c) in out.row_mut(row).iter_mut().skip(d).zip(code) {
                    *o = *c;
                }
                row += 1;
            }
        }
    }
    Ok(())
}

impl std::fmt::Debug for Field<'_> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Field")
            .field("config", self.mlp.config())
            .finish_non_exhaustive()
    }
}

/// How rays are sampled and composited.
#[derive(Debug, Clone, PartialEq)]
pub struct RenderConfig {
    /// Near bound along the view axis.
    pub near: f32,
    /// Far bound.
    pub far: f32,
    /// Stratified samples per ray (the coarse network's).
    pub coarse_samples: usize,
    /// Hierarchical samples per ray for the fine network (0: no fine pass).
    pub fine_samples: usize,
    /// Spacing of the stratified samples.
    pub spacing: Spacing,
    /// Jitter the stratified samples and draw the hierarchical ones at random (training);
    /// off, both are deterministic (evaluation).
    pub perturb: bool,
    /// Standard deviation of the noise added to raw density (the original's regulariser;
    /// 0 turns it off).
    pub raw_noise_std: f32,
    /// Raw density to sigma.
    pub density_activation: DensityActivation,
    /// Colour behind everything (white for Blender scenes).
    pub background: [f32; 3],
    /// Rays per network call; bounds memory (about 0.6 KiB per sample and thread for the
    /// original network at inference).
    pub chunk_rays: usize,
    /// Ray marching through an occupancy grid instead of stratified + hierarchical sampling
    /// (no fine pass; inference stops a ray once its transmittance is below
    /// [`EARLY_STOP_TRANSMITTANCE`]).
    pub march: Option<Arc<Marcher>>,
    /// Training: the weight of mip-NeRF 360's distortion loss (in disparity between near and
    /// far) added to the colour loss; 0 leaves it out.
    pub distortion: f32,
    /// Training: each ray composites on a random colour drawn from its own stream instead of
    /// `background` (for photos: leftover light cannot match a pixel, so content is opaque).
    pub random_background: bool,
    /// Training, marching: a density-only pass over each ray's marched samples finds where
    /// its transmittance falls below this, and the step leaves the samples from there on out
    /// (their weights, and so their gradients, are below it; instant-ngp's compaction). 0
    /// keeps every sample; ignored with raw density noise, which the pass cannot foresee.
    pub train_stop_transmittance: f32,
    /// Training (marched rays, with `train_stop_transmittance`'s density-only pass) also
    /// leaves out the samples whose opacity `1 - exp(-sigma dt)` is below this: their
    /// weights are below it, and with a softplus or exp density so is their density
    /// gradient (`d sigma / d raw` is `sigmoid(raw)`, about `sigma` where it is small, or
    /// `sigma` itself). 0 keeps them.
    pub train_min_alpha: f32,
    /// Training: the weight of sparse depth supervision ([`crate::depth_loss`], a mean over
    /// the step's rays) for rays whose targets carry a depth ([`crate::Targets::depth`]).
    pub depth_weight: f32,
}

/// Inference stops marching a ray once this little light is left.
pub const EARLY_STOP_TRANSMITTANCE: f32 = 1e-4;
/// Samples per ray evaluated per round of early-terminated marching.
pub(crate) const MARCH_ROUND: usize = 16;

/// At inference a sample whose weight in its pixel (its round's weight times the ray's
/// transmittance before the round) is below this gets no colour: the colour branch, most of
/// the network's work, runs only where it will be seen. A pixel's colour changes by at most
/// the sum of its skipped weights.
pub const COLOUR_MIN_WEIGHT: f32 = 1e-4;

impl RenderConfig {
    /// Whether a fine network gets hierarchical samples: not when marching, and only with
    /// fine samples and at least 3 coarse ones (the bins need interior midpoints).
    pub fn uses_fine_pass(&self) -> bool {
        self.march.is_none() && self.fine_samples > 0 && self.coarse_samples >= 3
    }
}

impl Default for RenderConfig {
    /// The original NeRF at test time on Blender scenes: near 2, far 6, 64 + 128 samples,
    /// white background, no perturbation or noise.
    fn default() -> Self {
        Self {
            near: 2.0,
            far: 6.0,
            coarse_samples: 64,
            fine_samples: 128,
            spacing: Spacing::Depth,
            perturb: false,
            raw_noise_std: 0.0,
            density_activation: DensityActivation::Relu,
            background: [1.0; 3],
            chunk_rays: 256,
            march: None,
            train_stop_transmittance: 0.0,
            train_min_alpha: 0.0,
            depth_weight: 0.0,
            distortion: 0.0,
            random_background: false,
        }
    }
}

/// One rendered ray: the coarse pass, and the fine pass when there is one.
#[derive(Debug, Clone, PartialEq)]
pub struct RenderedRay {
    /// The coarse network's composite.
    pub coarse: Composite,
    /// The fine network's composite on coarse + hierarchical samples.
    pub fine: Option<Composite>,
}

impl RenderedRay {
    /// The best estimate: the fine pass if any, else the coarse one.
    pub fn best(&self) -> &Composite {
        self.fine.as_ref().unwrap_or(&self.coarse)
    }
}

/// A chunk's samples as the position network sees them, one row per sample in ray order:
/// the points (contracted where the march contracts space), the rays' unit directions, and
/// the encoded points. Kept from chunk to chunk, so a pass allocates nothing once the
/// largest chunk has been seen.
#[derive(Debug, Default)]
pub(crate) struct SampleRows {
    pub(crate) points: Array2<f32>,
    pub(crate) dirs: Array2<f32>,
    pub(crate) encoded: Array2<f32>,
}

impl SampleRows {
    /// The rows of the samples at depths `t[r]` along `rays[r]`, encoded by `field`.
    pub(crate) fn fill(
        &mut self,
        field: &Field<'_>,
        rays: &[Ray],
        t: &[Vec<f32>],
        config: &RenderConfig,
    ) -> Result<(), RenderError> {
        self.clear(field);
        self.append(field, rays, t, config).map(|_| ())
    }

    /// No rows, as wide as `field` encodes.
    pub(crate) fn clear(&mut self, field: &Field<'_>) {
        reshape_buffer(&mut self.points, (0, 3));
        reshape_buffer(&mut self.dirs, (0, 3));
        reshape_buffer(&mut self.encoded, (0, field.position_encoding.output_dim()));
    }

    /// Appends the rows of the samples at depths `t[r]` along `rays[r]`, encoded by `field`
    /// (the rows before stay as they are), and returns the first new row.
    pub(crate) fn append(
        &mut self,
        field: &Field<'_>,
        rays: &[Ray],
        t: &[Vec<f32>],
        config: &RenderConfig,
    ) -> Result<usize, RenderError> {
        let width = field.position_encoding.output_dim();
        if self.encoded.ncols() != width {
            self.clear(field);
        }
        let first = self.len();
        let total = first + t.iter().map(Vec::len).sum::<usize>();
        reshape_buffer(&mut self.points, (total, 3));
        reshape_buffer(&mut self.dirs, (total, 3));
        reshape_buffer(&mut self.encoded, (total, width));
        fill_samples(
            rays,
            t,
            &mut self.points.slice_mut(s![first.., ..]),
            &mut self.dirs.slice_mut(s![first.., ..]),
            config,
        );
        if total > first {
            field.position_encoding.encode_into(
                &self.points.slice(s![first.., ..]),
                &mut self.encoded.slice_mut(s![first.., ..]),
            )?;
        }
        Ok(first)
    }

    /// These rows become `from`'s rows `rows`, in that order.
    pub(crate) fn gather(&mut self, from: &SampleRows, rows: &[usize]) {
        for (out, from) in [
            (&mut self.points, &from.points),
            (&mut self.dirs, &from.dirs),
            (&mut self.encoded, &from.encoded),
        ] {
            let out = reshape_buffer(out, (rows.len(), from.ncols()));
            for (mut to, &r) in out.rows_mut().into_iter().zip(rows) {
                to.assign(&from.row(r));
            }
        }
    }

    /// The number of rows.
    pub(crate) fn len(&self) -> usize {
        self.points.nrows()
    }
}

/// Writes the sample points `rays[r].at(t[r][i])` and the rays' unit directions, one row per
/// sample, into `points` and `dirs` (both `sum |t[r]| x 3`).
fn fill_samples(
    rays: &[Ray],
    t: &[Vec<f32>],
    points: &mut ArrayViewMut2<'_, f32>,
    dirs: &mut ArrayViewMut2<'_, f32>,
    config: &RenderConfig,
) {
    let contraction = config.march.as_ref().and_then(|m| m.contraction().copied());
    let mut row = 0;
    for (ray, ts) in rays.iter().zip(t) {
        let unit = ray.unit_direction();
        for &ti in ts {
            let p = ray.at(ti);
            let p = contraction.map_or(p, |c| c.contract(p));
            for c in 0..3 {
                points[[row, c]] = p[c];
                dirs[[row, c]] = unit[c];
            }
            row += 1;
        }
    }
}

/// Checks the parts of a config every pass needs.
pub(crate) fn validate(config: &RenderConfig) -> Result<(), RenderError> {
    if !(config.near > 0.0 && config.far > config.near && config.far.is_finite()) {
        return Err(RenderError::Invalid(format!(
            "near {} and far {} must satisfy 0 < near < far",
            config.near, config.far
        )));
    }
    if config.coarse_samples == 0 || config.chunk_rays == 0 {
        return Err(RenderError::Invalid(
            "coarse_samples and chunk_rays must be at least 1".into(),
        ));
    }
    Ok(())
}

/// Queries `field` at depths `t[r]` along `rays[r]`: raw density and rgb per sample.
fn query(
    field: &Field<'_>,
    rays: &[Ray],
    t: &[Vec<f32>],
    config: &RenderConfig,
) -> Result<(Vec<f32>, Vec<[f32; 3]>), RenderError> {
    let mut samples = SampleRows::default();
    samples.fill(field, rays, t, config)?;
    let encoded = samples.encoded.view();
    let out = match field.direction_encoding {
        Some(enc) => {
            let mut d = Array2::zeros((samples.len(), field.direction_dim()));
            encode_directions(field, enc, &samples.dirs, t, 0, &mut d)?;
            field.mlp.forward(&encoded, Some(&d.view()))?
        }
        None => field.mlp.forward(&encoded, None)?,
    };
    let rgb = out
        .rgb
        .rows()
        .into_iter()
        .map(|r| [r[0], r[1], r[2]])
        .collect();
    Ok((out.density.to_vec(), rgb))
}

/// One round of marched samples for the rays still alive.
struct Round<'a> {
    rays: &'a [Ray],
    t: &'a [Vec<f32>],
    steps: &'a [Vec<f32>],
    /// Each ray's transmittance before the round.
    before: &'a [f64],
}

/// A round composited on black as [`composite_all`] does, with colour only for samples whose
/// weight in the pixel is at least [`COLOUR_MIN_WEIGHT`] (the others count as black): the
/// density of every sample first, then the colour branch on the seen ones. `None` for a
/// network without a separate colour branch.
fn composite_seen(
    field: &Field<'_>,
    round: &Round<'_>,
    rngs: &mut [ChaCha8Rng],
    config: &RenderConfig,
    first_ray: usize,
) -> Result<Option<Vec<Composite>>, RenderError> {
    MARCH_BUFFERS.with(|b| match b.try_borrow_mut() {
        Ok(mut b) => composite_seen_in(field, round, rngs, config, first_ray, &mut b),
        // Re-entered on this thread (a parallel call nested inside): buffers of its own.
        Err(_) => composite_seen_in(
            field,
            round,
            rngs,
            config,
            first_ray,
            &mut MarchBuffers::default(),
        ),
    })
}

/// A thread's buffers for [`composite_seen`], kept from round to round (a round has at most
/// `chunk_rays x MARCH_ROUND` samples), so that inference allocates and zeroes nothing once
/// the largest round has been seen.
#[derive(Default)]
struct MarchBuffers {
    samples: SampleRows,
    seen_dirs: Array2<f32>,
    seen_features: Array2<f32>,
    seen_encoded_dirs: Array2<f32>,
    density: ForwardCache<f32>,
    colour: ForwardCache<f32>,
    /// The round's raw densities (noise is added in place) and its black colours.
    raw: Vec<f32>,
    black: Vec<[f32; 3]>,
    /// The seen samples: (ray, sample), and their rows among the round's samples.
    seen: Vec<(usize, usize)>,
    rows: Vec<usize>,
}

thread_local! {
    static MARCH_BUFFERS: std::cell::RefCell<MarchBuffers> = std::cell::RefCell::default();
}

fn composite_seen_in(
    field: &Field<'_>,
    round: &Round<'_>,
    rngs: &mut [ChaCha8Rng],
    config: &RenderConfig,
    first_ray: usize,
    b: &mut MarchBuffers,
) -> Result<Option<Vec<Composite>>, RenderError> {
    b.samples.fill(field, round.rays, round.t, config)?;
    let total = b.samples.len();
    let Some((density, features)) = field
        .mlp
        .forward_density_into(&b.samples.encoded.view(), &mut b.density)?
    else {
        return Ok(None);
    };
    b.raw.clear();
    b.raw.extend(density.iter());
    b.black.resize(total, [0.0; 3]);
    let mut parts = composite_all(
        round.rays,
        round.t,
        &mut b.raw,
        &b.black[..total],
        rngs,
        config,
        first_ray,
        Some(round.steps),
        [0.0; 3],
    )?;
    // The seen samples: (ray, sample) and their row among the round's samples.
    let (seen, rows) = (&mut b.seen, &mut b.rows);
    seen.clear();
    rows.clear();
    let mut seen_t: Vec<Vec<f32>> = vec![Vec::new(); parts.len()];
    let mut offset = 0;
    for (r, part) in parts.iter().enumerate() {
        for (i, &w) in part.weights.iter().enumerate() {
            if f64::from(w) * round.before[r] >= f64::from(COLOUR_MIN_WEIGHT) {
                seen.push((r, i));
                rows.push(offset + i);
                seen_t[r].push(round.t[r][i]);
            }
        }
        offset += part.weights.len();
    }
    if rows.is_empty() {
        return Ok(Some(parts));
    }
    let gather = |from: &ArrayView2<'_, f32>, to: &mut Array2<f32>| {
        let to = reshape_buffer(to, (rows.len(), from.ncols()));
        for (mut dst, &row) in to.rows_mut().into_iter().zip(rows.iter()) {
            dst.assign(&from.row(row));
        }
    };
    gather(&features, &mut b.seen_features);
    match field.direction_encoding {
        Some(enc) => {
            gather(&b.samples.dirs.view(), &mut b.seen_dirs);
            let d = reshape_buffer(
                &mut b.seen_encoded_dirs,
                (rows.len(), field.direction_dim()),
            );
            encode_directions(field, enc, &b.seen_dirs, &seen_t, 0, d)?;
            field.mlp.forward_colour_into(
                &b.seen_features.view(),
                Some(&b.seen_encoded_dirs.view()),
                &mut b.colour,
            )?;
        }
        None => field
            .mlp
            .forward_colour_into(&b.seen_features.view(), None, &mut b.colour)?,
    }
    let mut sums = vec![[0.0_f64; 3]; parts.len()];
    for (&(r, i), c) in seen.iter().zip(b.colour.rgb().rows()) {
        let w = f64::from(parts[r].weights[i]);
        for (acc, &v) in sums[r].iter_mut().zip(c) {
            *acc += w * f64::from(v);
        }
    }
    for (part, sum) in parts.iter_mut().zip(sums) {
        part.rgb = sum.map(|v| v as f32);
    }
    Ok(Some(parts))
}

/// Composites every ray of a chunk from the flat per-sample outputs.
#[allow(clippy::too_many_arguments)]
fn composite_all(
    rays: &[Ray],
    t: &[Vec<f32>],
    density: &mut [f32],
    rgb: &[[f32; 3]],
    rngs: &mut [ChaCha8Rng],
    config: &RenderConfig,
    first_ray: usize,
    steps: Option<&[Vec<f32>]>,
    background: [f32; 3],
) -> Result<Vec<Composite>, RenderError> {
    let mut offset = 0;
    let mut out = Vec::with_capacity(rays.len());
    for (r, (ray, ts)) in rays.iter().zip(t).enumerate() {
        let n = ts.len();
        let raw = &mut density[offset..offset + n];
        add_raw_noise(raw, config.raw_noise_std, &mut rngs[r]);
        let samples = RaySamples {
            t: ts,
            raw_density: raw,
            rgb: &rgb[offset..offset + n],
            direction_norm: ray.direction_norm(),
            steps: steps.map(|s| s[r].as_slice()),
        };
        out.push(composite(
            &samples,
            background,
            config.density_activation,
            first_ray + r,
        )?);
        offset += n;
    }
    Ok(out)
}

/// Marching through occupied cells in rounds of [`MARCH_ROUND`] samples per ray, each round
/// composited on black and folded into the running colour, depth and transmittance; a ray
/// stops once its transmittance is below [`EARLY_STOP_TRANSMITTANCE`] (at inference).
fn render_chunk_marched(
    field: &Field<'_>,
    rays: &[Ray],
    config: &RenderConfig,
    marcher: &Marcher,
    seed: u64,
    first_ray: usize,
) -> Result<Vec<RenderedRay>, RenderError> {
    let mut rngs: Vec<ChaCha8Rng> = (0..rays.len())
        .map(|i| ray_rng(seed, (first_ray + i) as u64))
        .collect();
    let n = rays.len();
    let mut rgb = vec![[0.0_f64; 3]; n];
    let mut depth = vec![0.0_f64; n];
    let mut transmittance = vec![1.0_f64; n];
    let mut weights: Vec<Vec<f32>> = vec![Vec::new(); n];
    let stop = if config.perturb || marcher.dense() {
        0.0
    } else {
        f64::from(EARLY_STOP_TRANSMITTANCE)
    };
    // Inference marches each ray a round at a time (it stops once the ray is opaque);
    // training plans every sample up front (the same samples either way).
    let lazy = stop > 0.0;
    let plan = (!lazy).then(|| plan_samples(config, rays, &mut rngs));
    let mut states: Vec<MarchState> = if lazy {
        rays.iter()
            .map(|ray| marcher.start(ray, config.near, config.far, None))
            .collect()
    } else {
        Vec::new()
    };
    let mut next = vec![0usize; n];
    loop {
        let (mut alive, mut seg_t, mut steps) = (Vec::new(), Vec::new(), Vec::new());
        for r in 0..n {
            if transmittance[r] < stop.max(f64::MIN_POSITIVE) {
                continue;
            }
            let (ts, dts) = match &plan {
                Some(plan) => {
                    let ts = &plan.t[r];
                    let end = (next[r] + MARCH_ROUND).min(ts.len());
                    let planned = plan.steps.as_ref().map_or(&[][..], |s| &s[r][..]);
                    (ts[next[r]..end].to_vec(), planned[next[r]..end].to_vec())
                }
                None => {
                    let (mut ts, mut dts) = (Vec::new(), Vec::new());
                    marcher.advance(&rays[r], &mut states[r], MARCH_ROUND, &mut ts, &mut dts);
                    (ts, dts)
                }
            };
            if ts.is_empty() {
                continue;
            }
            alive.push(r);
            seg_t.push(ts);
            steps.push(dts);
        }
        if alive.is_empty() {
            break;
        }
        let seg_rays: Vec<Ray> = alive.iter().map(|&r| rays[r]).collect();
        let mut seg_rngs: Vec<ChaCha8Rng> = alive.iter().map(|&r| rngs[r].clone()).collect();
        let seen = if stop > 0.0 {
            let before: Vec<f64> = alive.iter().map(|&r| transmittance[r]).collect();
            let round = Round {
                rays: &seg_rays,
                t: &seg_t,
                steps: &steps,
                before: &before,
            };
            composite_seen(field, &round, &mut seg_rngs, config, first_ray)?
        } else {
            None
        };
        let parts = match seen {
            Some(parts) => parts,
            None => {
                let (mut density, seg_rgb) = query(field, &seg_rays, &seg_t, config)?;
                composite_all(
                    &seg_rays,
                    &seg_t,
                    &mut density,
                    &seg_rgb,
                    &mut seg_rngs,
                    config,
                    first_ray,
                    Some(&steps),
                    [0.0; 3],
                )?
            }
        };
        for ((&r, part), (ts, rng)) in alive.iter().zip(parts).zip(seg_t.iter().zip(seg_rngs)) {
            let t_prev = transmittance[r];
            for (acc, v) in rgb[r].iter_mut().zip(part.rgb) {
                *acc += t_prev * f64::from(v);
            }
            depth[r] += t_prev * f64::from(part.depth);
            weights[r].extend(part.weights.iter().map(|w| (f64::from(*w) * t_prev) as f32));
            transmittance[r] = t_prev * (1.0 - f64::from(part.opacity)).max(0.0);
            if plan.is_some() {
                next[r] += ts.len();
            }
            rngs[r] = rng;
        }
    }
    Ok((0..n)
        .map(|r| RenderedRay {
            coarse: Composite {
                rgb: std::array::from_fn(|c| {
                    (rgb[r][c] + transmittance[r] * f64::from(config.background[c])) as f32
                }),
                depth: depth[r] as f32,
                opacity: (1.0 - transmittance[r]) as f32,
                weights: std::mem::take(&mut weights[r]),
            },
            fine: None,
        })
        .collect())
}

fn render_chunk(
    coarse: &Field<'_>,
    fine: Option<&Field<'_>>,
    rays: &[Ray],
    config: &RenderConfig,
    seed: u64,
    first_ray: usize,
) -> Result<Vec<RenderedRay>, RenderError> {
    let mut rngs: Vec<ChaCha8Rng> = (0..rays.len())
        .map(|i| ray_rng(seed, (first_ray + i) as u64))
        .collect();
    let t_coarse = plan_samples(config, rays, &mut rngs).t;
    let (mut density, rgb) = query(coarse, rays, &t_coarse, config)?;
    let coarse_out = composite_all(
        rays,
        &t_coarse,
        &mut density,
        &rgb,
        &mut rngs,
        config,
        first_ray,
        None,
        config.background,
    )?;
    let fine_out = match fine {
        Some(field) if config.uses_fine_pass() => {
            let t_fine: Vec<Vec<f32>> = t_coarse
                .iter()
                .zip(&coarse_out)
                .zip(rngs.iter_mut())
                .map(|((t, c), rng)| {
                    hierarchical(
                        t,
                        &c.weights,
                        config.fine_samples,
                        config.perturb.then_some(rng),
                    )
                })
                .collect();
            let (mut density, rgb) = query(field, rays, &t_fine, config)?;
            Some(composite_all(
                rays,
                &t_fine,
                &mut density,
                &rgb,
                &mut rngs,
                config,
                first_ray,
                None,
                config.background,
            )?)
        }
        _ => None,
    };
    Ok(match fine_out {
        Some(f) => coarse_out
            .into_iter()
            .zip(f)
            .map(|(c, f)| RenderedRay {
                coarse: c,
                fine: Some(f),
            })
            .collect(),
        None => coarse_out
            .into_iter()
            .map(|c| RenderedRay {
                coarse: c,
                fine: None,
            })
            .collect(),
    })
}

/// Renders `rays` in parallel chunks of `config.chunk_rays`. Ray `i` draws its random numbers
/// from `ray_rng(seed, i)`, so the result does not depend on the number of threads.
///
/// # Errors
/// [`RenderError::Invalid`] for a bad config, the network's and encodings' errors, and
/// [`RenderError::NonFinite`] naming the ray and sample when the network returns NaN.
pub fn render_rays(
    coarse: &Field<'_>,
    fine: Option<&Field<'_>>,
    rays: &[Ray],
    config: &RenderConfig,
    seed: u64,
) -> Result<Vec<RenderedRay>, RenderError> {
    validate(config)?;
    for app in coarse
        .appearance
        .iter()
        .chain(fine.and_then(|f| f.appearance.as_ref()))
    {
        app.check(rays.len())?;
        if matches!(app.rows, AppearanceRows::PerRay(_)) {
            return Err(RenderError::Invalid(
                "rendering takes one appearance code for every ray".into(),
            ));
        }
    }
    let chunks: Vec<Vec<RenderedRay>> = rays
        .par_chunks(config.chunk_rays)
        .enumerate()
        .map(|(c, chunk)| match &config.march {
            Some(m) => render_chunk_marched(coarse, chunk, config, m, seed, c * config.chunk_rays),
            None => render_chunk(coarse, fine, chunk, config, seed, c * config.chunk_rays),
        })
        .collect::<Result<_, _>>()?;
    Ok(chunks.into_iter().flatten().collect())
}

#[cfg(test)]
mod tests {
    use super::*;
    use nerf_encoding::PositionalEncoding;
    use nerf_mlp::MlpConfig;
    use nerf_pose::nalgebra::{Point3, Vector3};
    use nerf_pose::{Intrinsics, look_at};

    /// Colour only where seen: the same weights, depth and opacity as compositing every
    /// sample, and a colour off by no more than the skipped samples' weights.
    #[test]
    #[allow(clippy::unwrap_used)]
    fn colour_where_seen_differs_by_at_most_the_skipped_weights() {
        let pos = PositionalEncoding::new(3, 4, true, 1.0).unwrap();
        let dir = PositionalEncoding::new(3, 2, true, 1.0).unwrap();
        let mut mlp =
            Mlp::<f32>::new(MlpConfig::small(pos.output_dim(), dir.output_dim()), 3).unwrap();
        let alpha = mlp.layers().iter().position(|l| l.name == "alpha").unwrap();
        mlp.layer_params_mut(alpha).1.fill(0.3);
        let field = Field {
            mlp: &mlp,
            position_encoding: &pos,
            direction_encoding: Some(&dir),
            appearance: None,
        };
        let c2w = look_at(
            &Point3::new(0.5, -4.0, 1.0),
            &Point3::origin(),
            &Vector3::z(),
        )
        .unwrap();
        let k = Intrinsics::pinhole(6.0, 6.0, 3.0, 2.5, 6, 5);
        let rays: Vec<Ray> = crate::camera_rays(&c2w, &k, crate::PIXEL_CENTRE)
            .into_iter()
            .map(Option::unwrap)
            .collect();
        let t: Vec<Vec<f32>> = rays
            .iter()
            .map(|_| (0..16).map(|i| 2.0 + 0.25 * i as f32).collect())
            .collect();
        let steps: Vec<Vec<f32>> = t.iter().map(|ts| vec![0.25; ts.len()]).collect();
        // Some rays fresh, some nearly spent, so that both kinds of sample occur.
        let before: Vec<f64> = (0..rays.len()).map(|r| [1.0, 0.05, 1e-3][r % 3]).collect();
        let config = RenderConfig::default();
        let rngs =
            || -> Vec<ChaCha8Rng> { (0..rays.len()).map(|r| ray_rng(0, r as u64)).collect() };
        let round = Round {
            rays: &rays,
            t: &t,
            steps: &steps,
            before: &before,
        };
        let seen = composite_seen(&field, &round, &mut rngs(), &config, 0)
            .unwrap()
            .unwrap();
        let (mut density, rgb) = query(&field, &rays, &t, &config).unwrap();
        let all = composite_all(
            &rays,
            &t,
            &mut density,
            &rgb,
            &mut rngs(),
            &config,
            0,
            Some(&steps),
            [0.0; 3],
        )
        .unwrap();
        let (mut skipped, mut kept) = (0, 0);
        for (r, (a, b)) in seen.iter().zip(&all).enumerate() {
            assert_eq!(a.weights, b.weights);
            assert_eq!((a.depth, a.opacity), (b.depth, b.opacity));
            let bound: f64 = a
                .weights
                .iter()
                .map(|&w| f64::from(w))
                .filter(|w| w * before[r] < f64::from(COLOUR_MIN_WEIGHT))
                .inspect(|_| skipped += 1)
                .sum();
            kept += a.weights.len();
            for c in 0..3 {
                let gap = f64::from((a.rgb[c] - b.rgb[c]).abs());
                assert!(
                    gap <= bound + 1e-6,
                    "ray {r}: colour off by {gap}, bound {bound}"
                );
            }
        }
        assert!(
            skipped > 0 && skipped < kept,
            "{skipped} of {kept} samples skipped"
        );
    }

    /// Gathering rows: the rows are those asked for, in order, whether the source is
    /// row-major or not.
    #[test]
    #[allow(clippy::unwrap_used)]
    fn gathering_rows_takes_those_rows_in_that_order() {
        // Seven rows; take rows out of order, one twice, the last one. Row r's values are
        // r, r + 0.5, ...
        let expected: Vec<usize> = vec![4, 0, 1, 6, 1];
        let filled = |width: usize, fortran: bool| {
            let shape = (7, width);
            let f = |(r, c): (usize, usize)| r as f32 + 0.5 * c as f32;
            if fortran {
                Array2::from_shape_fn(ndarray::ShapeBuilder::f(shape), f)
            } else {
                Array2::from_shape_fn(shape, f)
            }
        };
        for fortran in [false, true] {
            let from = SampleRows {
                points: filled(3, fortran),
                dirs: filled(3, fortran),
                encoded: filled(5, fortran),
            };
            // Into buffers of another shape, which the gather reshapes.
            let mut rows = SampleRows {
                points: filled(3, false),
                dirs: Array2::zeros((2, 3)),
                encoded: Array2::zeros((0, 0)),
            };
            rows.gather(&from, &expected);
            assert_eq!(rows.len(), expected.len());
            for a in [&rows.points, &rows.dirs, &rows.encoded] {
                for (i, &r) in expected.iter().enumerate() {
                    for c in 0..a.ncols() {
                        assert_eq!(a[[i, c]], r as f32 + 0.5 * c as f32, "fortran {fortran}");
                    }
                }
            }
        }
    }
}
