//! Where along a ray the network is queried: stratified samples between near and far, and
//! hierarchical samples drawn from the coarse weights by inverse CDF.

use rand::Rng;
use rand_chacha::ChaCha8Rng;
use rand_chacha::rand_core::SeedableRng;

use crate::{Ray, RenderConfig};

/// How stratified samples are spaced.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Spacing {
    /// Evenly in depth (360-degree scenes).
    Depth,
    /// Evenly in inverse depth (forward-facing scenes with a far background).
    Disparity,
}

/// The random stream of ray `ray_index` for `seed`: the same numbers whatever thread or
/// chunk renders the ray.
pub fn ray_rng(seed: u64, ray_index: u64) -> ChaCha8Rng {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    rng.set_stream(ray_index);
    rng
}

/// `n` depths between `near` and `far`: bin edges spaced per `spacing`, and with `jitter` one
/// uniform sample in each bin (the original's "perturb"), else the bin edges themselves
/// (`linspace(near, far, n)` as the original at test time).
pub fn stratified(
    near: f32,
    far: f32,
    n: usize,
    spacing: Spacing,
    jitter: Option<&mut ChaCha8Rng>,
) -> Vec<f32> {
    let edge = |i: usize| {
        let s = if n > 1 {
            i as f32 / (n - 1) as f32
        } else {
            0.0
        };
        match spacing {
            Spacing::Depth => near * (1.0 - s) + far * s,
            Spacing::Disparity => 1.0 / ((1.0 / near) * (1.0 - s) + (1.0 / far) * s),
        }
    };
    let mut t: Vec<f32> = (0..n).map(edge).collect();
    if let Some(rng) = jitter {
        // Stratified in the intervals between midpoints, as the original.
        let mids: Vec<f32> = t.windows(2).map(|w| 0.5 * (w[0] + w[1])).collect();
        for i in 0..n {
            let lower = if i == 0 { t[0] } else { mids[i - 1] };
            let upper = if i + 1 == n { t[n - 1] } else { mids[i] };
            t[i] = lower + (upper - lower) * rng.random::<f32>();
        }
    }
    t
}

/// The original's `sample_pdf`: `n` samples from the piecewise-constant density on `bins`
/// (`m + 1` edges) with `weights` (`m`, padded by 1e-5 as the original), by inverse CDF; with
/// `rng`, uniform draws, else `linspace(0, 1, n)`.
pub fn sample_pdf(
    bins: &[f32],
    weights: &[f32],
    n: usize,
    rng: Option<&mut ChaCha8Rng>,
) -> Vec<f32> {
    let m = weights.len();
    if m == 0 || bins.len() != m + 1 || n == 0 {
        return Vec::new();
    }
    let padded: Vec<f32> = weights.iter().map(|w| w.max(0.0) + 1e-5).collect();
    let total: f32 = padded.iter().sum();
    let mut cdf = Vec::with_capacity(m + 1);
    cdf.push(0.0_f32);
    let mut acc = 0.0;
    for w in &padded {
        acc += w / total;
        cdf.push(acc.min(1.0));
    }
    let us: Vec<f32> = match rng {
        Some(rng) => (0..n).map(|_| rng.random::<f32>()).collect(),
        None => (0..n)
            .map(|i| {
                if n > 1 {
                    i as f32 / (n - 1) as f32
                } else {
                    0.5
                }
            })
            .collect(),
    };
    us.into_iter()
        .map(|u| {
            // searchsorted(cdf, u, side='right').
            let inds = cdf.partition_point(|&c| c <= u);
            let below = inds.saturating_sub(1).min(m);
            let above = inds.min(m);
            let denom = cdf[above] - cdf[below];
            let denom = if denom < 1e-5 { 1.0 } else { denom };
            let frac = (u - cdf[below]) / denom;
            bins[below] + frac * (bins[above] - bins[below])
        })
        .collect()
}

/// The coarse and fine depths merged and sorted, as the fine network sees them.
pub fn merge_sorted(coarse: &[f32], fine: &[f32]) -> Vec<f32> {
    let mut all: Vec<f32> = coarse.iter().chain(fine).copied().collect();
    all.sort_by(f32::total_cmp);
    all
}

/// The fine pass's depths: `n` samples drawn from the coarse pass's `weights` over bins
/// between the midpoints of `t_coarse` (the first and last weight dropped, as the original),
/// merged with the coarse depths and sorted. The one implementation the renderer and the
/// training step share.
pub fn hierarchical(
    t_coarse: &[f32],
    weights: &[f32],
    n: usize,
    rng: Option<&mut ChaCha8Rng>,
) -> Vec<f32> {
    let mids: Vec<f32> = t_coarse.windows(2).map(|w| 0.5 * (w[0] + w[1])).collect();
    let inner = weights
        .get(1..weights.len().saturating_sub(1))
        .unwrap_or(&[]);
    merge_sorted(t_coarse, &sample_pdf(&mids, inner, n, rng))
}

/// A standard normal number by Box-Muller from `rng`.
pub(crate) fn gaussian(rng: &mut ChaCha8Rng) -> f32 {
    let u1: f32 = rng.random::<f32>().max(f32::MIN_POSITIVE);
    let u2: f32 = rng.random();
    (-2.0 * u1.ln()).sqrt() * (std::f32::consts::TAU * u2).cos()
}

/// Adds the original's regularising noise to one ray's raw densities: a standard normal
/// times `std` per sample, from the ray's own stream (nothing drawn when `std` is 0).
pub fn add_raw_noise(raw: &mut [f32], std: f32, rng: &mut ChaCha8Rng) {
    if std > 0.0 {
        for v in raw {
            *v += std * gaussian(rng);
        }
    }
}

/// Where a pass queries the network along each ray: marched through the occupancy grid
/// (with each sample's interval) when `config` marches, else stratified between near and
/// far. Jittered from each ray's stream when `config.perturb`.
#[derive(Debug, Clone, PartialEq)]
pub struct PlannedSamples {
    /// Per ray, the depths.
    pub t: Vec<Vec<f32>>,
    /// Per ray and sample, the interval each marched sample stands for (`None` when not
    /// marching).
    pub steps: Option<Vec<Vec<f32>>>,
}

/// The coarse (or only) pass's samples for `rays`, drawing from `rngs` (one per ray). The
/// one implementation the renderer and the training step share.
pub fn plan_samples(
    config: &RenderConfig,
    rays: &[Ray],
    rngs: &mut [ChaCha8Rng],
) -> PlannedSamples {
    match &config.march {
        Some(m) => {
            let (t, steps) = rays
                .iter()
                .zip(rngs.iter_mut())
                .map(|(ray, rng)| {
                    m.samples(ray, config.near, config.far, config.perturb.then_some(rng))
                })
                .unzip();
            PlannedSamples {
                t,
                steps: Some(steps),
            }
        }
        None => PlannedSamples {
            t: rngs
                .iter_mut()
                .take(rays.len())
                .map(|rng| {
                    stratified(
                        config.near,
                        config.far,
                        config.coarse_samples,
                        config.spacing,
                        config.perturb.then_some(rng),
                    )
                })
                .collect(),
            steps: None,
        },
    }
}
