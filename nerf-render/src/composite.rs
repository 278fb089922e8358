//! Volume compositing along one ray, forward and backward, stable at the extremes.
//!
//! With `tau_i = sigma_i * delta_i` (`delta_i = (t_{i+1} - t_i) |d|`, the last one 1e10 as the
//! original), `alpha_i = 1 - exp(-tau_i)`, transmittance `T_i = exp(-sum_{j<i} tau_j)`
//! (exclusive), weights `w_i = T_i alpha_i = T_i - T_{i+1}`:
//! rgb `C = sum w_i c_i + T_N b`, opacity `A = sum w_i = 1 - T_N`, depth `D = sum w_i t_i`.
//! Everything is computed in f64 from the optical depth (log-space transmittance): `tau = inf`
//! gives `alpha = 1`, `T = 0`; `delta = 0` gives `tau = 0` even for infinite density.
//!
//! Backward, for a loss with gradients `gC`, `gD`, `gA`: with per-sample
//! `g_i = gC . c_i + gD t_i + gA` and suffix sums `S_k = sum_{i>k} w_i g_i`,
//! `dL/dtau_k = T_{k+1} g_k - S_k - T_N (gC . b)` (derived from `w_i = T_i - T_{i+1}` and
//! `dT_i/dtau_k = -T_i` for `i > k`), `dL/dsigma_k = dL/dtau_k delta_k`, `dL/dc_k = w_k gC`.

use crate::RenderError;

/// The last sample's interval, as the original ("infinitely" far).
pub const LAST_DELTA: f64 = 1e10;

/// How raw network density becomes `sigma >= 0`. Written as `"relu"`, `"softplus"` or `"exp"`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum DensityActivation {
    /// `max(raw, 0)`, as the original.
    Relu,
    /// `ln(1 + e^raw)`, smooth.
    Softplus,
    /// `e^raw`, instant-ngp's: a density of thousands (an opaque surface in one short step)
    /// is a raw output near 8, where softplus needs the raw output itself in the thousands.
    /// Capped at `e^EXP_CAP` (the derivative is zero above), so it never overflows.
    Exp,
}

/// The raw density above which [`DensityActivation::Exp`] stays at `e^EXP_CAP` (3.3e6: opaque
/// within a thousandth of a model unit).
pub const EXP_CAP: f64 = 15.0;

impl DensityActivation {
    /// `sigma` of one raw density in `f32` (a query of the field, outside compositing).
    pub fn sigma(self, raw: f32) -> f32 {
        match self {
            DensityActivation::Relu => raw.max(0.0),
            DensityActivation::Softplus => raw.max(0.0) + (-raw.abs()).exp().ln_1p(),
            DensityActivation::Exp => (if raw > EXP_CAP as f32 {
                EXP_CAP as f32
            } else {
                raw
            })
            .exp(),
        }
    }

    pub(crate) fn apply(self, raw: f64) -> f64 {
        match self {
            DensityActivation::Relu => raw.max(0.0),
            DensityActivation::Softplus => raw.max(0.0) + (-raw.abs()).exp().ln_1p(),
            DensityActivation::Exp => (if raw > EXP_CAP { EXP_CAP } else { raw }).exp(),
        }
    }

    fn derivative(self, raw: f64) -> f64 {
        match self {
            DensityActivation::Relu => f64::from(u8::from(raw > 0.0)),
            DensityActivation::Softplus => 1.0 / (1.0 + (-raw).exp()),
            DensityActivation::Exp if raw < EXP_CAP => raw.exp(),
            DensityActivation::Exp => 0.0,
        }
    }
}

/// One ray's samples: depths, raw densities and colours (already in `[0, 1]`).
#[derive(Debug, Clone, Copy)]
pub struct RaySamples<'a> {
    /// Sample depths, increasing.
    pub t: &'a [f32],
    /// Raw densities from the network (before the activation).
    pub raw_density: &'a [f32],
    /// Colours.
    pub rgb: &'a [[f32; 3]],
    /// `|direction|` of the ray (distances are `dt * |d|`).
    pub direction_norm: f32,
    /// Ray marching: the interval of `t` each sample stands for, one per sample (samples may
    /// skip empty space, so neighbours' differences are not their intervals; nothing is
    /// infinitely far). `None`: intervals are the differences of `t`, the last one
    /// [`LAST_DELTA`].
    pub steps: Option<&'a [f32]>,
}

/// The composited result of one ray.
#[derive(Debug, Clone, PartialEq)]
pub struct Composite {
    /// Pixel colour, background included.
    pub rgb: [f32; 3],
    /// `sum w_i t_i` (the original's depth map; divide by `opacity` for the expected depth of
    /// the visible surface).
    pub depth: f32,
    /// `sum w_i`, in `[0, 1]`.
    pub opacity: f32,
    /// Per-sample weights `w_i` (the hierarchical sampler's density).
    pub weights: Vec<f32>,
}

impl Composite {
    /// The expected depth of what the ray hits, `depth / opacity`, or `None` where nothing is.
    pub fn surface_depth(&self) -> Option<f32> {
        (self.opacity > 0.0).then(|| self.depth / self.opacity)
    }
}

/// Gradients of a loss with respect to one ray's samples.
#[derive(Debug, Clone, PartialEq)]
pub struct CompositeGradients {
    /// `dL / d raw_density_i`.
    pub raw_density: Vec<f32>,
    /// `dL / d rgb_i`.
    pub rgb: Vec<[f32; 3]>,
}

struct Optics {
    delta: Vec<f64>,
    /// `T_0 .. T_N` (N + 1 values).
    transmittance: Vec<f64>,
    weights: Vec<f64>,
}

fn optics(
    s: &RaySamples<'_>,
    activation: DensityActivation,
    ray: usize,
) -> Result<Optics, RenderError> {
    let n = s.t.len();
    if s.raw_density.len() != n || s.rgb.len() != n {
        return Err(RenderError::Invalid(format!(
            "ray {ray}: {n} depths, {} densities, {} colours",
            s.raw_density.len(),
            s.rgb.len()
        )));
    }
    for (i, (&d, c)) in s.raw_density.iter().zip(s.rgb).enumerate() {
        if d.is_nan() {
            return Err(RenderError::NonFinite {
                what: "density",
                ray,
                sample: i,
                value: d,
            });
        }
        if let Some(&v) = c.iter().find(|v| !v.is_finite()) {
            return Err(RenderError::NonFinite {
                what: "colour",
                ray,
                sample: i,
                value: v,
            });
        }
    }
    let norm = f64::from(s.direction_norm);
    let delta: Vec<f64> = (0..n)
        .map(|i| {
            if let Some(dt) = s.steps {
                f64::from(dt.get(i).copied().unwrap_or(0.0)).max(0.0) * norm
            } else if i + 1 < n {
                (f64::from(s.t[i + 1]) - f64::from(s.t[i])).max(0.0) * norm
            } else {
                LAST_DELTA
            }
        })
        .collect();
    let tau: Vec<f64> = s
        .raw_density
        .iter()
        .zip(&delta)
        .map(|(&raw, &dl)| {
            if dl == 0.0 {
                0.0
            } else {
                activation.apply(f64::from(raw)) * dl
            }
        })
        .collect();
    let mut transmittance = Vec::with_capacity(n + 1);
    let mut optical_depth = 0.0_f64;
    transmittance.push(1.0);
    for &t in &tau {
        optical_depth += t;
        transmittance.push((-optical_depth).exp());
    }
    // w_i = T_i (1 - e^-tau_i), with expm1 for accuracy at tiny tau.
    let weights = (0..n)
        .map(|i| transmittance[i] * -(-tau[i]).exp_m1())
        .collect();
    Ok(Optics {
        delta,
        transmittance,
        weights,
    })
}

/// How many of a marched ray's samples come before its transmittance falls below `stop`:
/// the samples `0..n` with `T_i >= stop`, `T_i` the light left before sample `i` from raw
/// densities `raw` over intervals `steps` (as [`composite`] has it). A NaN density keeps
/// every sample (the step's own pass then reports it). [`OpacityScan`] over all the samples
/// at once, for the tests.
#[cfg(test)]
pub(crate) fn samples_before_opaque(
    raw: &[f32],
    steps: &[f32],
    direction_norm: f32,
    activation: DensityActivation,
    stop: f32,
) -> usize {
    let mut scan = OpacityScan::new(direction_norm, activation, stop);
    scan.extend(raw, steps);
    scan.kept(raw.len())
}

/// A ray's optical depth summed a round of samples at a time (training decides from it
/// whether to march a ray on, and where to cut it): opaque before the first sample in front
/// of which the optical depth exceeds `-ln(stop)`, and never after a NaN density.
#[derive(Debug, Clone, Copy)]
pub(crate) struct OpacityScan {
    depth: f64,
    limit: f64,
    norm: f64,
    activation: DensityActivation,
    /// The samples before the opaque point, once there is one.
    opaque: Option<usize>,
    /// The samples added.
    seen: usize,
    nan: bool,
}

impl OpacityScan {
    /// No samples yet, along a ray of `direction_norm`, opaque below transmittance `stop`.
    pub(crate) fn new(direction_norm: f32, activation: DensityActivation, stop: f32) -> Self {
        Self {
            depth: 0.0,
            limit: -f64::from(stop).ln(),
            norm: f64::from(direction_norm),
            activation,
            opaque: None,
            seen: 0,
            nan: false,
        }
    }

    /// Adds the ray's next samples: raw densities and their steps.
    pub(crate) fn extend(&mut self, raw: &[f32], steps: &[f32]) {
        for (&d, &dt) in raw.iter().zip(steps) {
            self.nan |= d.is_nan();
            self.seen += 1;
            if self.opaque.is_some() || self.nan {
                continue;
            }
            // T_i >= stop  <=>  optical depth before i <= -ln(stop).
            if self.depth > self.limit {
                self.opaque = Some(self.seen - 1);
                continue;
            }
            let dl = f64::from(dt).max(0.0) * self.norm;
            if dl > 0.0 {
                self.depth += self.activation.apply(f64::from(d)) * dl;
            }
        }
    }

    /// Whether the samples added leave light behind the last of them below the threshold.
    pub(crate) fn opaque(&self) -> bool {
        self.opaque.is_some() && !self.nan
    }

    /// How many of the `len` samples added come before the ray is opaque: all of them
    /// without an opaque point, or with a NaN density anywhere (kept, for the caller to
    /// report).
    pub(crate) fn kept(&self, len: usize) -> usize {
        match self.opaque {
            Some(i) if !self.nan => i,
            _ => len,
        }
    }
}

/// Composites one ray on `background`. `ray` only labels errors.
///
/// # Errors
/// [`RenderError::NonFinite`] for a NaN density or a non-finite colour (never composited
/// silently), [`RenderError::Invalid`] for mismatched lengths.
pub fn composite(
    s: &RaySamples<'_>,
    background: [f32; 3],
    activation: DensityActivation,
    ray: usize,
) -> Result<Composite, RenderError> {
    let o = optics(s, activation, ray)?;
    let n = s.t.len();
    let t_last = o.transmittance[n];
    let mut rgb = [0.0_f64; 3];
    let mut depth = 0.0;
    for ((w, colour), t) in o.weights.iter().zip(s.rgb).zip(s.t) {
        for (acc, &v) in rgb.iter_mut().zip(colour) {
            *acc += w * f64::from(v);
        }
        depth += w * f64::from(*t);
    }
    let opacity: f64 = o.weights.iter().sum();
    Ok(Composite {
        rgb: std::array::from_fn(|c| (rgb[c] + t_last * f64::from(background[c])) as f32),
        depth: depth as f32,
        opacity: opacity.min(1.0) as f32,
        weights: o.weights.iter().map(|&w| w as f32).collect(),
    })
}

/// The gradients of a loss with respect to a ray's raw densities and colours, given the
/// loss's gradients with respect to the composited rgb, depth and opacity.
///
/// # Errors
/// As [`composite`].
pub fn composite_backward(
    s: &RaySamples<'_>,
    background: [f32; 3],
    activation: DensityActivation,
    ray: usize,
    d_rgb: [f32; 3],
    d_depth: f32,
    d_opacity: f32,
) -> Result<CompositeGradients, RenderError> {
    composite_backward_weights(
        s, background, activation, ray, d_rgb, d_depth, d_opacity, None,
    )
}

/// [`composite_backward`] for a loss that also depends on the weights directly (as
/// [`distortion_loss`] does): `d_weights[i]` is its gradient with respect to weight `i`.
///
/// # Errors
/// As [`composite`], and [`RenderError::Invalid`] when `d_weights` is not one per sample.
#[allow(clippy::too_many_arguments)]
pub fn composite_backward_weights(
    s: &RaySamples<'_>,
    background: [f32; 3],
    activation: DensityActivation,
    ray: usize,
    d_rgb: [f32; 3],
    d_depth: f32,
    d_opacity: f32,
    d_weights: Option<&[f64]>,
) -> Result<CompositeGradients, RenderError> {
    let o = optics(s, activation, ray)?;
    let n = s.t.len();
    if d_weights.is_some_and(|d| d.len() != n) {
        return Err(RenderError::Invalid(format!(
            "ray {ray}: {} weight gradients for {n} samples",
            d_weights.map_or(0, <[f64]>::len)
        )));
    }
    let g_c = d_rgb.map(f64::from);
    let dot = |c: &[f32; 3]| (0..3).map(|k| g_c[k] * f64::from(c[k])).sum::<f64>();
    let g: Vec<f64> = (0..n)
        .map(|i| {
            dot(&s.rgb[i])
                + f64::from(d_depth) * f64::from(s.t[i])
                + f64::from(d_opacity)
                + d_weights.map_or(0.0, |d| d[i])
        })
        .collect();
    let bg_term = o.transmittance[n] * dot(&background);
    let mut raw_density = vec![0.0_f32; n];
    let mut suffix = 0.0_f64;
    for k in (0..n).rev() {
        let d_tau = o.transmittance[k + 1] * g[k] - suffix - bg_term;
        suffix += o.weights[k] * g[k];
        let d_sigma = if o.delta[k] == 0.0 {
            0.0
        } else {
            d_tau * o.delta[k]
        };
        raw_density[k] = (d_sigma * activation.derivative(f64::from(s.raw_density[k]))) as f32;
    }
    let rgb = o
        .weights
        .iter()
        .map(|&w| g_c.map(|gc| (w * gc) as f32))
        .collect();
    Ok(CompositeGradients { raw_density, rgb })
}

/// mip-NeRF 360's distortion loss of one ray and its gradient with respect to the weights:
/// `sum_ij w_i w_j |m_i - m_j| + 1/3 sum_i w_i^2 d_i` for samples with midpoints `m`
/// (increasing) and widths `d` in a normalised distance. It is small when the weight is
/// concentrated in a short stretch of the ray (one surface) and large when it is spread out
/// (floaters, haze). O(n) by prefix sums.
pub fn distortion_loss(m: &[f64], d: &[f64], w: &[f64]) -> (f64, Vec<f64>) {
    let n = m.len().min(d.len()).min(w.len());
    let total_w: f64 = w[..n].iter().sum();
    let total_wm: f64 = (0..n).map(|i| w[i] * m[i]).sum();
    let (mut below_w, mut below_wm) = (0.0, 0.0);
    let mut loss = 0.0;
    let mut grad = vec![0.0; n];
    for i in 0..n {
        let (above_w, above_wm) = (total_w - below_w - w[i], total_wm - below_wm - w[i] * m[i]);
        // sum_j w_j |m_i - m_j|
        let spread = m[i] * below_w - below_wm + above_wm - m[i] * above_w;
        loss += w[i] * spread + w[i] * w[i] * d[i] / 3.0;
        grad[i] = 2.0 * spread + 2.0 * w[i] * d[i] / 3.0;
        below_w += w[i];
        below_wm += w[i] * m[i];
    }
    (loss, grad)
}

/// The width of [`depth_loss`]'s window about the target, relative to the depth.
pub const DEPTH_WINDOW: f64 = 0.03;

/// Sparse depth supervision of one ray (DS-NeRF's idea): `1 - sum_i w_i exp(-((t_i - depth)
/// / (DEPTH_WINDOW depth))^2 / 2)`, one less the part of the light that ends near `depth`
/// (within a few [`DEPTH_WINDOW`]s of it, relative so that near and far points count alike),
/// over the ray's samples at depths `t` with weights `w`; and its gradient with respect to
/// the weights. Light that ends in front, behind or nowhere (left over) counts the same, as
/// a miss, so a ray cannot lower the loss by turning clear or by an opaque layer in front.
pub fn depth_loss(t: &[f32], depth: f32, w: &[f64]) -> (f64, Vec<f64>) {
    let d = f64::from(depth);
    let grad: Vec<f64> = t
        .iter()
        .take(w.len())
        .map(|&ti| {
            let z = (f64::from(ti) - d) / (DEPTH_WINDOW * d);
            -(-0.5 * z * z).exp()
        })
        .collect();
    let loss = 1.0 + grad.iter().zip(w).map(|(g, w)| g * w).sum::<f64>();
    (loss, grad)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The count is the number of samples whose transmittance before them, from the
    /// composite's own optics, is at least the threshold.
    #[test]
    fn samples_before_opaque_are_those_with_light_left() {
        let raw: Vec<f32> = (0..40)
            .map(|i| (i as f32 * 0.37).sin() * 3.0 + 1.0)
            .collect();
        let steps: Vec<f32> = (0..40).map(|i| 0.05 + 0.01 * (i % 3) as f32).collect();
        let t: Vec<f32> = steps
            .iter()
            .scan(0.0, |acc, dt| {
                *acc += dt;
                Some(*acc)
            })
            .collect();
        let rgb = vec![[0.5_f32; 3]; 40];
        let samples = RaySamples {
            t: &t,
            raw_density: &raw,
            rgb: &rgb,
            direction_norm: 1.7,
            steps: Some(&steps),
        };
        for act in [
            DensityActivation::Relu,
            DensityActivation::Softplus,
            DensityActivation::Exp,
        ] {
            let o = optics(&samples, act, 0).unwrap();
            for stop in [0.5_f32, 1e-2, 1e-4, 1e-9] {
                let expected = o.transmittance[..40]
                    .iter()
                    .filter(|&&tr| tr >= f64::from(stop))
                    .count();
                let got = samples_before_opaque(&raw, &steps, 1.7, act, stop);
                assert_eq!(got, expected, "{act:?} at {stop}");
            }
            assert!(samples_before_opaque(&raw, &steps, 1.7, act, 0.5) < 40);
        }
        let mut nan = raw.clone();
        nan[3] = f32::NAN;
        let all = samples_before_opaque(&nan, &steps, 1.7, DensityActivation::Relu, 0.5);
        assert_eq!(all, 40);
    }
}
