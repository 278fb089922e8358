//! Adam, as TensorFlow/Keras implement it, and the original NeRF's learning-rate decay.

use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::{MlpError, Scalar};

/// Adam's hyper-parameters. The defaults are the original NeRF's (learning rate `5e-4`,
/// `beta1 = 0.9`, `beta2 = 0.999`, `epsilon = 1e-7`, TensorFlow's default).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct AdamConfig {
    /// Base learning rate (a schedule may override it per step).
    pub learning_rate: f64,
    /// Decay of the first moment.
    pub beta1: f64,
    /// Decay of the second moment.
    pub beta2: f64,
    /// Added to `sqrt(v)` in the denominator.
    pub epsilon: f64,
}

impl Default for AdamConfig {
    fn default() -> Self {
        Self {
            learning_rate: 5e-4,
            beta1: 0.9,
            beta2: 0.999,
            epsilon: 1e-7,
        }
    }
}

impl AdamConfig {
    /// Checks the hyper-parameters.
    ///
    /// # Errors
    /// [`MlpError::Config`] unless `0 <= beta < 1`, `epsilon > 0` and the learning rate is
    /// finite and positive.
    pub fn validate(&self) -> Result<(), MlpError> {
        let ok_beta = |b: f64| (0.0..1.0).contains(&b);
        if !(self.learning_rate.is_finite() && self.learning_rate > 0.0) {
            return Err(MlpError::Config(format!(
                "learning rate {} must be finite and positive",
                self.learning_rate
            )));
        }
        if !ok_beta(self.beta1) || !ok_beta(self.beta2) {
            return Err(MlpError::Config(format!(
                "Adam betas ({}, {}) must lie in [0, 1)",
                self.beta1, self.beta2
            )));
        }
        if !(self.epsilon.is_finite() && self.epsilon > 0.0) {
            return Err(MlpError::Config(format!(
                "Adam epsilon {} must be finite and positive",
                self.epsilon
            )));
        }
        Ok(())
    }
}

/// Adam's state for one flat parameter buffer.
///
/// Each step, with `t` counted from 1 (TensorFlow's form, epsilon outside the bias correction):
/// `m = b1 m + (1 - b1) g`, `v = b2 v + (1 - b2) g^2`,
/// `p -= lr sqrt(1 - b2^t) / (1 - b1^t) * m / (sqrt(v) + eps)`.
#[derive(Debug, Clone, PartialEq)]
pub struct Adam<T> {
    config: AdamConfig,
    m: Vec<T>,
    v: Vec<T>,
    step: u64,
}

impl<T: Scalar> Adam<T> {
    /// Fresh state for `num_params` parameters.
    ///
    /// # Errors
    /// [`MlpError::Config`] for invalid hyper-parameters.
    pub fn new(config: AdamConfig, num_params: usize) -> Result<Self, MlpError> {
        config.validate()?;
        Ok(Self {
            config,
            m: vec![T::zero(); num_params],
            v: vec![T::zero(); num_params],
            step: 0,
        })
    }

    /// Restores saved state.
    ///
    /// # Errors
    /// [`MlpError::Config`] for invalid hyper-parameters or moments of different lengths.
    pub fn from_state(
        config: AdamConfig,
        m: Vec<T>,
        v: Vec<T>,
        step: u64,
    ) -> Result<Self, MlpError> {
        config.validate()?;
        if m.len() != v.len() {
            return Err(MlpError::Config(format!(
                "Adam moments differ in length: {} and {}",
                m.len(),
                v.len()
            )));
        }
        Ok(Self { config, m, v, step })
    }

    /// The hyper-parameters.
    pub fn config(&self) -> &AdamConfig {
        &self.config
    }

    /// Steps taken so far.
    pub fn step_count(&self) -> u64 {
        self.step
    }

    /// The first and second moments.
    pub fn moments(&self) -> (&[T], &[T]) {
        (&self.m, &self.v)
    }

    /// One update of `params` with gradients `grads` at learning rate `learning_rate`.
    /// Nothing changes when a gradient is not finite.
    ///
    /// # Errors
    /// [`MlpError::Shape`] when the lengths differ, [`MlpError::NonFinite`] for a NaN or
    /// infinite gradient.
    pub fn step(
        &mut self,
        params: &mut [T],
        grads: &[T],
        learning_rate: f64,
    ) -> Result<(), MlpError> {
        self.update(params, grads, learning_rate, false)
    }

    /// A lazy ("sparse") update for large tables of which a step touches few entries (a hash
    /// grid): only entries with a non-zero gradient change, and only their moments decay.
    /// The bias correction uses the global step count.
    ///
    /// # Errors
    /// As [`Adam::step`].
    pub fn step_sparse(
        &mut self,
        params: &mut [T],
        grads: &[T],
        learning_rate: f64,
    ) -> Result<(), MlpError> {
        self.update(params, grads, learning_rate, true)
    }

    /// One update; with `lazy`, entries whose gradient is exactly zero are left alone.
    fn update(
        &mut self,
        params: &mut [T],
        grads: &[T],
        learning_rate: f64,
        lazy: bool,
    ) -> Result<(), MlpError> {
        let n = self.m.len();
        if params.len() != n || grads.len() != n {
            return Err(MlpError::Shape {
                what: "Adam parameters / gradients",
                expected: (n, n),
                got: (params.len(), grads.len()),
            });
        }
        if let Some(index) = first_non_finite(grads) {
            return Err(MlpError::NonFinite {
                what: "gradient",
                index,
            });
        }
        self.step += 1;
        let t = self.step as f64;
        let c = &self.config;
        let lr_t = learning_rate * (1.0 - c.beta2.powf(t)).sqrt() / (1.0 - c.beta1.powf(t));
        let cast = |x: f64| T::from(x).unwrap_or_else(T::zero);
        let k = Coefficients {
            b1: cast(c.beta1),
            b2: cast(c.beta2),
            one_b1: T::one() - cast(c.beta1),
            one_b2: T::one() - cast(c.beta2),
            eps: cast(c.epsilon),
            lr_t: cast(lr_t),
        };
        // Every entry's update is its own, so the chunks give the bits of one pass.
        if n >= 2 * PARALLEL_CHUNK {
            params
                .par_chunks_mut(PARALLEL_CHUNK)
                .zip(grads.par_chunks(PARALLEL_CHUNK))
                .zip(self.m.par_chunks_mut(PARALLEL_CHUNK))
                .zip(self.v.par_chunks_mut(PARALLEL_CHUNK))
                .for_each(|(((p, g), m), v)| k.update_all(p, g, m, v, lazy));
        } else {
            k.update_all(params, grads, &mut self.m, &mut self.v, lazy);
        }
        Ok(())
    }
}

/// Entries per parallel task of an update of a large table (a multiple of [`LAZY_BLOCK`]).
const PARALLEL_CHUNK: usize = 1 << 16;

/// Entries per block of a lazy update.
const LAZY_BLOCK: usize = 16;

/// One step's Adam coefficients, in the parameters' type.
struct Coefficients<T> {
    b1: T,
    b2: T,
    one_b1: T,
    one_b2: T,
    eps: T,
    /// The bias-corrected learning rate.
    lr_t: T,
}

impl<T: Scalar> Coefficients<T> {
    /// Updates every entry of `p`, `m` and `v` by `g`; with `lazy`, entries whose gradient
    /// is exactly zero are left alone.
    fn update_all(&self, p: &mut [T], g: &[T], m: &mut [T], v: &mut [T], lazy: bool) {
        if !lazy {
            for (((p, &g), m), v) in p.iter_mut().zip(g).zip(m).zip(v) {
                (*p, *m, *v) = self.update(*p, g, *m, *v);
            }
            return;
        }
        // Blocks: one whose gradients are all zero is skipped whole; in the others every
        // entry is computed and those with a zero gradient keep their values, without a
        // branch per entry (a hash grid's step touches scattered entries, and that branch
        // mispredicted). The same arithmetic per entry, so the same bits, as a plain loop.
        let n = p.len();
        let mut blocks = p
            .chunks_exact_mut(LAZY_BLOCK)
            .zip(g.chunks_exact(LAZY_BLOCK))
            .zip(m.chunks_exact_mut(LAZY_BLOCK))
            .zip(v.chunks_exact_mut(LAZY_BLOCK));
        for (((p, g), m), v) in &mut blocks {
            if g.iter().fold(true, |all, &g| all & (g == T::zero())) {
                continue;
            }
            for i in 0..LAZY_BLOCK {
                let (np, nm, nv) = self.update(p[i], g[i], m[i], v[i]);
                let keep = g[i] == T::zero();
                p[i] = T::keep_or(keep, p[i], np);
                m[i] = T::keep_or(keep, m[i], nm);
                v[i] = T::keep_or(keep, v[i], nv);
            }
        }
        let done = n - n % LAZY_BLOCK;
        for (((p, &g), m), v) in p[done..]
            .iter_mut()
            .zip(&g[done..])
            .zip(&mut m[done..])
            .zip(&mut v[done..])
        {
            if g != T::zero() {
                (*p, *m, *v) = self.update(*p, g, *m, *v);
            }
        }
    }

    /// The parameter and moments `(p, m, v)` after gradient `g`.
    #[inline(always)]
    fn update(&self, p: T, g: T, m: T, v: T) -> (T, T, T) {
        let m = self.b1 * m + self.one_b1 * g;
        let v = self.b2 * v + self.one_b2 * g * g;
        (p - self.lr_t * m / (v.sqrt() + self.eps), m, v)
    }
}

/// The index of the first value of `x` that is not finite: a branch-free scan per block of
/// 256 (it vectorises), then the block that has one searched.
fn first_non_finite<T: Scalar>(x: &[T]) -> Option<usize> {
    if x.len() >= 2 * PARALLEL_CHUNK {
        let chunk = x
            .par_chunks(PARALLEL_CHUNK)
            .position_first(|c| first_non_finite_serial(c).is_some())?;
        let start = chunk * PARALLEL_CHUNK;
        return first_non_finite_serial(&x[start..]).map(|i| start + i);
    }
    first_non_finite_serial(x)
}

/// [`first_non_finite`] on one thread.
fn first_non_finite_serial<T: Scalar>(x: &[T]) -> Option<usize> {
    const BLOCK: usize = 256;
    let block = x
        .chunks(BLOCK)
        .position(|b| !b.iter().fold(true, |ok, v| ok & v.is_finite()))?;
    let start = block * BLOCK;
    x[start..]
        .iter()
        .position(|v| !v.is_finite())
        .map(|i| start + i)
}

/// The original NeRF's schedule: `lr(step) = initial * rate^(step / decay_steps)`
/// (rate 0.1, decay over 250k steps by default).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ExponentialDecay {
    /// Learning rate at step 0.
    pub initial: f64,
    /// Factor per `decay_steps`.
    pub rate: f64,
    /// Steps over which the rate is applied once.
    pub decay_steps: f64,
}

impl Default for ExponentialDecay {
    fn default() -> Self {
        Self {
            initial: 5e-4,
            rate: 0.1,
            decay_steps: 250_000.0,
        }
    }
}

impl ExponentialDecay {
    /// The learning rate at `step`.
    pub fn learning_rate(&self, step: u64) -> f64 {
        self.initial * self.rate.powf(step as f64 / self.decay_steps)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Two steps worked by hand for one parameter, p0 = 1, g1 = 0.5, g2 = -1, lr = 0.1:
    /// t=1: m = 0.05, v = 0.00025, lr_t = 0.1 * sqrt(0.001) / 0.1 = sqrt(0.001) = 0.0316228,
    ///      p = 1 - 0.0316228 * 0.05 / (0.0158114 + 1e-7) = 1 - 0.0999994 = 0.9000006
    /// t=2: m = 0.045 - 0.1 = -0.055, v = 0.00024975 + 0.001 = 0.00124975,
    ///      lr_t = 0.1 * sqrt(1 - 0.998001) / (1 - 0.81) = 0.1 * 0.0447102 / 0.19 = 0.0235317,
    ///      p = 0.9000006 + 0.0235317 * 0.055 / (0.0353518 + 1e-7) = 0.9000006 + 0.0366104
    #[test]
    fn sparse_step_leaves_untouched_entries_alone() {
        let mut dense = Adam::<f64>::new(AdamConfig::default(), 3).unwrap();
        let mut sparse = dense.clone();
        let (mut p, mut q) = ([1.0, 2.0, 3.0], [1.0, 2.0, 3.0]);
        dense.step(&mut p, &[0.5, 0.0, -1.0], 0.1).unwrap();
        sparse.step_sparse(&mut q, &[0.5, 0.0, -1.0], 0.1).unwrap();
        // Touched entries as the dense step; the untouched one (and its moments) unchanged.
        assert_eq!((p[0], p[2]), (q[0], q[2]));
        assert_eq!(q[1], 2.0);
        sparse.step_sparse(&mut q, &[0.0, 0.0, 0.0], 0.1).unwrap();
        assert_eq!(q[1], 2.0);
        assert_eq!(sparse.step_count(), 2);
        assert!(
            sparse
                .step_sparse(&mut q, &[f64::NAN, 0.0, 0.0], 0.1)
                .is_err()
        );
    }

    /// The entry-by-entry lazy update the blocked one must reproduce bit for bit.
    fn reference_sparse(
        p: &mut [f32],
        g: &[f32],
        m: &mut [f32],
        v: &mut [f32],
        config: &AdamConfig,
        lr: f64,
        t: u64,
    ) {
        let t = t as f64;
        let lr_t = (lr * (1.0 - config.beta2.powf(t)).sqrt() / (1.0 - config.beta1.powf(t))) as f32;
        let (b1, b2, eps) = (
            config.beta1 as f32,
            config.beta2 as f32,
            config.epsilon as f32,
        );
        for i in 0..p.len() {
            if g[i] == 0.0 {
                continue;
            }
            m[i] = b1 * m[i] + (1.0 - b1) * g[i];
            v[i] = b2 * v[i] + (1.0 - b2) * g[i] * g[i];
            p[i] -= lr_t * m[i] / (v[i].sqrt() + eps);
        }
    }

    proptest::proptest! {
        /// Any length (whole blocks and a tail), gradients mostly zero (some -0.0), three
        /// steps: the same bits as updating entry by entry.
        #[test]
        fn blocked_sparse_step_matches_entry_by_entry(
            n in 0_usize..150,
            seed in 0_u64..1000,
        ) {
            use rand::{Rng, SeedableRng};
            let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
            let config = AdamConfig { beta2: 0.99, ..AdamConfig::default() };
            let mut adam = Adam::<f32>::new(config, n).unwrap();
            let mut p: Vec<f32> = (0..n).map(|_| rng.random_range(-1.0..1.0)).collect();
            let (mut q, mut m, mut v) = (p.clone(), vec![0.0; n], vec![0.0; n]);
            for t in 1..=3 {
                let g: Vec<f32> = (0..n)
                    .map(|_| match rng.random_range(0..10) {
                        0..=5 => 0.0,
                        6 => -0.0,
                        _ => rng.random_range(-1.0..1.0),
                    })
                    .collect();
                adam.step_sparse(&mut p, &g, 1e-2).unwrap();
                reference_sparse(&mut q, &g, &mut m, &mut v, &config, 1e-2, t);
                let bits = |x: &[f32]| x.iter().map(|v| v.to_bits()).collect::<Vec<_>>();
                proptest::prop_assert_eq!(bits(&p), bits(&q));
                let (am, av) = adam.moments();
                proptest::prop_assert_eq!(bits(am), bits(&m));
                proptest::prop_assert_eq!(bits(av), bits(&v));
            }
        }
    }

    /// A table large enough to be updated in parallel chunks (several, and a tail that is
    /// not a whole block): the lazy step has the bits of updating entry by entry, and the
    /// dense step those of the same arithmetic on every entry.
    #[test]
    fn parallel_chunks_give_the_bits_of_one_pass() {
        use rand::{Rng, SeedableRng};
        let n = 3 * PARALLEL_CHUNK + 5;
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        let config = AdamConfig {
            beta2: 0.99,
            ..AdamConfig::default()
        };
        let bits = |x: &[f32]| x.iter().map(|v| v.to_bits()).collect::<Vec<_>>();
        let start: Vec<f32> = (0..n).map(|_| rng.random_range(-1.0..1.0)).collect();
        let (mut sparse, mut dense) = (
            Adam::<f32>::new(config, n).unwrap(),
            Adam::new(config, n).unwrap(),
        );
        let (mut p, mut pd) = (start.clone(), start.clone());
        let (mut q, mut m, mut v) = (start.clone(), vec![0.0; n], vec![0.0; n]);
        let (mut qd, mut md, mut vd) = (start, vec![0.0; n], vec![0.0; n]);
        for t in 1..=2 {
            let g: Vec<f32> = (0..n)
                .map(|i| {
                    if (i + t as usize).is_multiple_of(7) || i == n - 1 {
                        rng.random_range(-1.0..1.0)
                    } else {
                        0.0
                    }
                })
                .collect();
            sparse.step_sparse(&mut p, &g, 1e-2).unwrap();
            reference_sparse(&mut q, &g, &mut m, &mut v, &config, 1e-2, t);
            assert_eq!(bits(&p), bits(&q), "lazy step {t}");
            assert_eq!(bits(sparse.moments().1), bits(&v));
            // Dense: every entry moves, a zero gradient too (its moments decay).
            dense.step(&mut pd, &g, 1e-2).unwrap();
            let tf = t as f64;
            let lr_t = (1e-2 * (1.0 - config.beta2.powf(tf)).sqrt() / (1.0 - config.beta1.powf(tf)))
                as f32;
            let (b1, b2, eps) = (
                config.beta1 as f32,
                config.beta2 as f32,
                config.epsilon as f32,
            );
            for i in 0..n {
                md[i] = b1 * md[i] + (1.0 - b1) * g[i];
                vd[i] = b2 * vd[i] + (1.0 - b2) * g[i] * g[i];
                qd[i] -= lr_t * md[i] / (vd[i].sqrt() + eps);
            }
            assert_eq!(bits(&pd), bits(&qd), "dense step {t}");
            assert_eq!(bits(dense.moments().0), bits(&md));
        }
    }

    #[test]
    fn the_first_non_finite_gradient_is_named_in_any_block() {
        for at in [0, 255, 256, 300, 999] {
            let mut g = vec![0.5_f32; 1000];
            g[at] = f32::INFINITY;
            g[999] = f32::NAN;
            assert_eq!(first_non_finite(&g), Some(at));
        }
        // Tables searched in parallel chunks: the first one still, in any chunk.
        let n = 3 * PARALLEL_CHUNK + 5;
        for at in [1, PARALLEL_CHUNK + 3, n - 1] {
            let mut g = vec![0.5_f32; n];
            g[at] = f32::NAN;
            g[n - 1] = f32::INFINITY;
            assert_eq!(first_non_finite(&g), Some(at));
        }
        assert_eq!(first_non_finite(&[0.5_f64; 700]), None);
    }

    #[test]
    fn two_steps_match_hand_computation() {
        let mut adam = Adam::<f64>::new(AdamConfig::default(), 1).unwrap();
        let mut p = [1.0];
        adam.step(&mut p, &[0.5], 0.1).unwrap();
        let expected1 = 1.0 - 0.001_f64.sqrt() * 0.05 / (0.000_25_f64.sqrt() + 1e-7);
        assert!((p[0] - expected1).abs() < 1e-15);
        assert!((p[0] - 0.900_000_6).abs() < 1e-7);
        adam.step(&mut p, &[-1.0], 0.1).unwrap();
        let lr2 = 0.1 * (1.0 - 0.999_f64 * 0.999).sqrt() / (1.0 - 0.81);
        let expected2 = expected1 + lr2 * 0.055 / (0.001_249_75_f64.sqrt() + 1e-7);
        assert!((p[0] - expected2).abs() < 1e-15);
        assert!((p[0] - 0.936_611).abs() < 1e-6);
        assert_eq!(adam.step_count(), 2);
    }

    #[test]
    fn non_finite_gradients_change_nothing() {
        let mut adam = Adam::<f32>::new(AdamConfig::default(), 2).unwrap();
        let mut p = [1.0, 2.0];
        let err = adam.step(&mut p, &[0.1, f32::NAN], 0.1).unwrap_err();
        assert!(matches!(
            err,
            MlpError::NonFinite {
                what: "gradient",
                index: 1
            }
        ));
        assert_eq!(p, [1.0, 2.0]);
        assert_eq!(adam.step_count(), 0);
        assert!(adam.step(&mut p, &[0.1], 0.1).is_err());
    }

    #[test]
    fn decay_follows_the_original_schedule() {
        let d = ExponentialDecay::default();
        assert!((d.learning_rate(0) - 5e-4).abs() < 1e-18);
        assert!((d.learning_rate(250_000) - 5e-5).abs() < 1e-15);
        assert!((d.learning_rate(125_000) - 5e-4 * 0.1_f64.sqrt()).abs() < 1e-15);
        assert!(
            AdamConfig {
                beta1: 1.0,
                ..AdamConfig::default()
            }
            .validate()
            .is_err()
        );
        assert!(
            AdamConfig {
                learning_rate: f64::NAN,
                ..AdamConfig::default()
            }
            .validate()
            .is_err()
        );
    }
}
