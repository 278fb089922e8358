//! Compositing: finite differences of the backward pass, the extremes, and properties of the
//! weights; sampling: determinism and where hierarchical samples go.
#![allow(clippy::unwrap_used)]

use nerf_gradcheck::Tolerance;
use nerf_render::{
    DensityActivation, RaySamples, RenderError, Spacing, composite, composite_backward, ray_rng,
    sample_pdf, stratified,
};
use proptest::prelude::*;
use rand::Rng;

#[derive(Clone)]
struct Ray {
    t: Vec<f32>,
    raw: Vec<f32>,
    rgb: Vec<[f32; 3]>,
    /// Per-sample intervals (marching with growing steps), or `None`.
    steps: Option<Vec<f32>>,
}

/// How far a central difference of step 1e-2 may be from an `f32` gradient.
const TOLERANCE: Tolerance = Tolerance {
    abs: 2e-4,
    rel: 1e-3,
};

fn random_ray(seed: u64, n: usize, low: f32, high: f32) -> Ray {
    let mut rng = ray_rng(seed, 0);
    let mut t: Vec<f32> = (0..n).map(|_| rng.random_range(2.0..6.0)).collect();
    t.sort_by(f32::total_cmp);
    Ray {
        raw: (0..n).map(|_| rng.random_range(low..high)).collect(),
        rgb: (0..n)
            .map(|_| [rng.random(), rng.random(), rng.random()])
            .collect(),
        t,
        steps: None,
    }
}

/// `L = gC . C + gD D + gA A`.
fn loss(r: &Ray, act: DensityActivation, g: ([f32; 3], f32, f32)) -> f64 {
    let s = RaySamples {
        t: &r.t,
        raw_density: &r.raw,
        rgb: &r.rgb,
        direction_norm: 1.3,
        steps: r.steps.as_deref(),
    };
    let c = composite(&s, [0.2, 0.5, 0.9], act, 0).unwrap();
    (0..3)
        .map(|k| f64::from(g.0[k]) * f64::from(c.rgb[k]))
        .sum::<f64>()
        + f64::from(g.1) * f64::from(c.depth)
        + f64::from(g.2) * f64::from(c.opacity)
}

/// Central differences with h = 1e-2 on f32 inputs: truncation O(h^2) ~ 1e-4 relative,
/// rounding of the f32 outputs ~ 1e-7 / h = 1e-5; hence abs 2e-4 + rel 1e-3.
#[test]
fn backward_matches_finite_differences() {
    let g = ([0.7, -0.4, 0.25], 0.3, -0.8);
    for (seed, act, low, high, marched) in [
        (1, DensityActivation::Softplus, -2.0, 2.0, false),
        (2, DensityActivation::Relu, 0.05, 0.4, false),
        (3, DensityActivation::Softplus, -1.0, 0.5, false),
        (4, DensityActivation::Softplus, -1.0, 1.0, true),
        (5, DensityActivation::Relu, 0.05, 0.6, true),
        (6, DensityActivation::Exp, -3.0, 1.0, false),
        (7, DensityActivation::Exp, -2.0, 0.5, true),
    ] {
        let mut r = random_ray(seed, 9, low, high);
        if marched {
            // Intervals growing with depth, as cone marching gives them.
            r.steps = Some(r.t.iter().map(|t| 0.05 * t).collect());
        }
        if seed == 2 {
            // Empty space at the end, so that the background (T_N > 0) enters the gradient.
            r.raw[8] = -1.0;
            r.raw[7] = -0.5;
        }
        let s = RaySamples {
            t: &r.t,
            raw_density: &r.raw,
            rgb: &r.rgb,
            direction_norm: 1.3,
            steps: r.steps.as_deref(),
        };
        let grads = composite_backward(&s, [0.2, 0.5, 0.9], act, 0, g.0, g.1, g.2).unwrap();
        let h = f64::from(1e-2_f32);
        let analytic: Vec<f64> = grads.raw_density.iter().map(|&v| f64::from(v)).collect();
        let moved = |i: usize, delta: f64| {
            let mut p = r.clone();
            p.raw[i] += delta as f32;
            loss(&p, act, g)
        };
        nerf_gradcheck::check(&analytic, h, TOLERANCE, moved)
            .unwrap_or_else(|e| panic!("{act:?} density: {e}"));
        let analytic: Vec<f64> = grads.rgb.iter().flatten().map(|&v| f64::from(v)).collect();
        let moved = |k: usize, delta: f64| {
            let mut p = r.clone();
            p.rgb[k / 3][k % 3] += delta as f32;
            loss(&p, act, g)
        };
        nerf_gradcheck::check(&analytic, h, TOLERANCE, moved)
            .unwrap_or_else(|e| panic!("{act:?} rgb (sample * 3 + channel): {e}"));
    }
}

fn all_finite(c: &nerf_render::Composite, g: &nerf_render::CompositeGradients) -> bool {
    c.rgb
        .iter()
        .chain([&c.depth, &c.opacity])
        .chain(&c.weights)
        .all(|v| v.is_finite())
        && g.raw_density.iter().all(|v| v.is_finite())
        && g.rgb.iter().flatten().all(|v| v.is_finite())
}

#[test]
fn extremes_stay_finite() {
    let bg = [1.0, 1.0, 1.0];
    let colours = [
        [0.1, 0.2, 0.3],
        [0.9, 0.8, 0.7],
        [0.5, 0.5, 0.5],
        [0.0, 1.0, 0.0],
    ];
    // Densities at the extremes, with a zero-length interval (repeated depth) and the 1e10 last one.
    for sigma in [0.0, 1e-30, 1e30, f32::INFINITY] {
        for t in [
            [2.0, 3.0, 4.0, 5.0],
            [2.0, 2.0, 4.0, 4.0],
            [3.0, 3.0, 3.0, 3.0],
        ] {
            let raw = [sigma; 4];
            let s = RaySamples {
                t: &t,
                raw_density: &raw,
                rgb: &colours,
                direction_norm: 1.0,
                steps: None,
            };
            let c = composite(&s, bg, DensityActivation::Relu, 0).unwrap();
            let g =
                composite_backward(&s, bg, DensityActivation::Relu, 0, [1.0; 3], 1.0, 1.0).unwrap();
            assert!(all_finite(&c, &g), "sigma {sigma} t {t:?}: {c:?} {g:?}");
            assert!(c.opacity >= 0.0 && c.opacity <= 1.0);
        }
    }
    // All-zero density: the background shows, nothing is hit.
    let s = RaySamples {
        t: &[2.0, 3.0, 4.0, 5.0],
        raw_density: &[0.0; 4],
        rgb: &colours,
        direction_norm: 1.0,
        steps: None,
    };
    let c = composite(&s, [0.25, 0.5, 0.75], DensityActivation::Relu, 0).unwrap();
    assert_eq!(
        (c.rgb, c.opacity, c.surface_depth()),
        ([0.25, 0.5, 0.75], 0.0, None)
    );
    // Saturation at the first sample: its colour, weight 1, nothing behind contributes.
    let s = RaySamples {
        t: &[2.0, 3.0, 4.0, 5.0],
        raw_density: &[f32::INFINITY, 5.0, 5.0, 5.0],
        rgb: &colours,
        direction_norm: 1.0,
        steps: None,
    };
    let c = composite(&s, bg, DensityActivation::Relu, 0).unwrap();
    assert_eq!(c.weights, vec![1.0, 0.0, 0.0, 0.0]);
    assert_eq!((c.rgb, c.depth), ([0.1, 0.2, 0.3], 2.0));
    let g = composite_backward(&s, bg, DensityActivation::Relu, 0, [1.0; 3], 1.0, 1.0).unwrap();
    assert!(all_finite(&c, &g));
    assert_eq!(g.rgb[1], [0.0; 3]);
    // A density of 1e-30 is not lost to rounding: its alpha is about sigma * delta.
    let s = RaySamples {
        t: &[2.0, 3.0],
        raw_density: &[1e-30, 0.0],
        rgb: &colours[..2],
        direction_norm: 1.0,
        steps: None,
    };
    let c = composite(&s, bg, DensityActivation::Relu, 0).unwrap();
    assert!((c.weights[0] - 1e-30).abs() < 1e-36, "{}", c.weights[0]);
}

#[test]
fn nan_from_the_network_is_reported() {
    let s = RaySamples {
        t: &[2.0, 3.0, 4.0],
        raw_density: &[0.1, f32::NAN, 0.1],
        rgb: &[[0.5; 3]; 3],
        direction_norm: 1.0,
        steps: None,
    };
    let err = composite(&s, [1.0; 3], DensityActivation::Relu, 17).unwrap_err();
    assert!(
        matches!(
            err,
            RenderError::NonFinite {
                what: "density",
                ray: 17,
                sample: 1,
                ..
            }
        ),
        "{err}"
    );
    let s = RaySamples {
        t: &[2.0, 3.0],
        raw_density: &[0.1, 0.1],
        rgb: &[[0.5; 3], [0.5, f32::NAN, 0.5]],
        direction_norm: 1.0,
        steps: None,
    };
    let err = composite(&s, [1.0; 3], DensityActivation::Relu, 3).unwrap_err();
    assert!(
        matches!(
            err,
            RenderError::NonFinite {
                what: "colour",
                ray: 3,
                sample: 1,
                ..
            }
        ),
        "{err}"
    );
    let s = RaySamples {
        t: &[2.0, 3.0],
        raw_density: &[0.1],
        rgb: &[[0.5; 3]; 2],
        direction_norm: 1.0,
        steps: None,
    };
    assert!(matches!(
        composite(&s, [1.0; 3], DensityActivation::Relu, 0),
        Err(RenderError::Invalid(_))
    ));
}

proptest! {
    /// Weights >= 0, their sum <= 1, opacity in [0, 1], surface depth within the samples.
    #[test]
    fn weights_are_a_sub_probability(
        raw in prop::collection::vec(prop_oneof![Just(0.0_f32), 0.0..50.0_f32, Just(1e30), Just(f32::INFINITY), -5.0..0.0_f32], 1..40),
        seed in any::<u64>(),
        norm in 0.1..3.0_f32,
    ) {
        let mut rng = ray_rng(seed, 1);
        let mut t: Vec<f32> = (0..raw.len()).map(|_| rng.random_range(2.0..6.0)).collect();
        t.sort_by(f32::total_cmp);
        let rgb: Vec<[f32; 3]> = (0..raw.len()).map(|_| [rng.random(), rng.random(), rng.random()]).collect();
        let s = RaySamples { t: &t, raw_density: &raw, rgb: &rgb, direction_norm: norm, steps: None };
        for act in [DensityActivation::Relu, DensityActivation::Softplus, DensityActivation::Exp] {
            let c = composite(&s, [1.0; 3], act, 0).unwrap();
            prop_assert!(c.weights.iter().all(|&w| w >= 0.0));
            let sum: f32 = c.weights.iter().sum();
            prop_assert!(sum <= 1.0 + 1e-5, "{}", sum);
            prop_assert!((0.0..=1.0).contains(&c.opacity));
            if let Some(d) = c.surface_depth().filter(|_| c.opacity > 1e-6) {
                prop_assert!(d >= t[0] - 1e-3 && d <= t[t.len() - 1] + 1e-3, "{} not in [{}, {}]", d, t[0], t[t.len() - 1]);
            }
            prop_assert!(c.rgb.iter().all(|v| (-1e-6..=1.0 + 1e-5).contains(v)));
        }
    }
}

#[test]
fn stratified_samples_are_deterministic_per_ray() {
    let even = stratified(2.0, 6.0, 5, Spacing::Depth, None);
    assert_eq!(even, vec![2.0, 3.0, 4.0, 5.0, 6.0]);
    let disp = stratified(1.0, 4.0, 3, Spacing::Disparity, None);
    assert!((disp[1] - 1.0 / (0.5 * (1.0 + 0.25))).abs() < 1e-6);
    let a = stratified(2.0, 6.0, 64, Spacing::Depth, Some(&mut ray_rng(7, 123)));
    let b = stratified(2.0, 6.0, 64, Spacing::Depth, Some(&mut ray_rng(7, 123)));
    let c = stratified(2.0, 6.0, 64, Spacing::Depth, Some(&mut ray_rng(7, 124)));
    assert_eq!(a, b);
    assert_ne!(a, c);
    assert!(a.windows(2).all(|w| w[0] <= w[1]) && a[0] >= 2.0 && a[63] <= 6.0);
}

#[test]
fn hierarchical_samples_follow_the_weights() {
    let bins: Vec<f32> = (0..=10).map(|i| i as f32).collect();
    let mut weights = vec![0.0_f32; 10];
    weights[6] = 1.0;
    let det = sample_pdf(&bins, &weights, 100, None);
    assert_eq!(det.len(), 100);
    assert!(det.windows(2).all(|w| w[0] <= w[1]));
    let inside = det.iter().filter(|&&t| (6.0..=7.0).contains(&t)).count();
    assert!(inside >= 95, "{inside} of 100 in the heavy bin");
    let random = sample_pdf(&bins, &weights, 1000, Some(&mut ray_rng(1, 2)));
    let inside = random.iter().filter(|&&t| (6.0..=7.0).contains(&t)).count();
    assert!(inside >= 950, "{inside}");
    assert!(random.iter().all(|&t| (0.0..=10.0).contains(&t)));
    // Zero weights everywhere: the 1e-5 padding makes the samples uniform.
    let uniform = sample_pdf(&bins, &[0.0; 10], 11, None);
    for (i, t) in uniform.iter().enumerate() {
        assert!((t - i as f32).abs() < 1e-4, "{uniform:?}");
    }
}

/// The distortion loss's gradient with respect to the weights, and through
/// `composite_backward_weights` with respect to raw densities, match central differences.
#[test]
fn distortion_loss_backward_matches_finite_differences() {
    use nerf_render::{composite_backward_weights, distortion_loss};
    let m = [0.1, 0.25, 0.3, 0.6, 0.62, 0.9];
    let d = [0.05, 0.1, 0.02, 0.2, 0.01, 0.08];
    let w = [0.05, 0.3, 0.1, 0.2, 0.25, 0.02];
    // Brute force against the prefix-sum form.
    let brute: f64 = (0..6)
        .flat_map(|i| (0..6).map(move |j| (i, j)))
        .map(|(i, j)| w[i] * w[j] * f64::abs(m[i] - m[j]))
        .sum::<f64>()
        + (0..6).map(|i| w[i] * w[i] * d[i] / 3.0).sum::<f64>();
    let (loss, grad) = distortion_loss(&m, &d, &w);
    assert!((loss - brute).abs() < 1e-12, "{loss} vs {brute}");
    let moved = |k: usize, delta: f64| {
        let mut p = w;
        p[k] += delta;
        distortion_loss(&m, &d, &p).0
    };
    nerf_gradcheck::check(&grad, 1e-6, Tolerance::new(1e-7, 0.0), moved).unwrap();
    // Through the weights to raw densities: L = distortion(weights(raw)).
    let r = random_ray(7, 8, -1.0, 1.5);
    let steps: Vec<f32> = r.t.iter().map(|t| 0.05 * t).collect();
    let mids: Vec<f64> = r.t.iter().map(|&t| f64::from(t) / 6.0).collect();
    let widths: Vec<f64> = steps.iter().map(|&s| f64::from(s) / 6.0).collect();
    let dist = |raw: &[f32]| {
        let s = RaySamples {
            t: &r.t,
            raw_density: raw,
            rgb: &r.rgb,
            direction_norm: 1.3,
            steps: Some(&steps),
        };
        let c = composite(&s, [0.2; 3], DensityActivation::Softplus, 0).unwrap();
        let w: Vec<f64> = c.weights.iter().map(|&w| f64::from(w)).collect();
        distortion_loss(&mids, &widths, &w)
    };
    let (_, d_w) = dist(&r.raw);
    let s = RaySamples {
        t: &r.t,
        raw_density: &r.raw,
        rgb: &r.rgb,
        direction_norm: 1.3,
        steps: Some(&steps),
    };
    let g = composite_backward_weights(
        &s,
        [0.2; 3],
        DensityActivation::Softplus,
        0,
        [0.0; 3],
        0.0,
        0.0,
        Some(&d_w),
    )
    .unwrap();
    assert!(
        composite_backward_weights(
            &s,
            [0.2; 3],
            DensityActivation::Softplus,
            0,
            [0.0; 3],
            0.0,
            0.0,
            Some(&d_w[1..])
        )
        .is_err()
    );
    let analytic: Vec<f64> = g.raw_density.iter().map(|&v| f64::from(v)).collect();
    let moved = |i: usize, delta: f64| {
        let mut p = r.raw.clone();
        p[i] += delta as f32;
        dist(&p).0
    };
    nerf_gradcheck::check(&analytic, f64::from(1e-2_f32), TOLERANCE, moved).unwrap();
}

/// The depth loss is zero with all the weight at the target and grows with weight away from
/// it; its gradient with respect to raw densities, through `composite_backward_weights`,
/// matches central differences.
#[test]
fn depth_loss_backward_matches_finite_differences() {
    use nerf_render::{DEPTH_WINDOW, composite_backward_weights, depth_loss};
    let t = [1.0_f32, 2.0, 2.9, 3.0, 4.0];
    let at = |w: [f64; 5]| depth_loss(&t, 3.0, &w).0;
    assert_eq!(at([0.0, 0.0, 0.0, 1.0, 0.0]), 0.0);
    // Light that ends far from the target, or nowhere, is a miss.
    assert_eq!(at([0.0; 5]), 1.0);
    assert!((at([0.0, 1.0, 0.0, 0.0, 0.0]) - 1.0).abs() < 1e-12);
    assert!((at([0.0, 0.0, 0.0, 0.0, 1.0]) - 1.0).abs() < 1e-12);
    // A window's width off (0.1 of 3 is 1.1 windows): partly a miss.
    let z = 0.1 / (DEPTH_WINDOW * 3.0);
    let near = at([0.0, 0.0, 1.0, 0.0, 0.0]);
    assert!((near - (1.0 - (-0.5 * z * z).exp())).abs() < 1e-6, "{near}");
    assert!(near > 0.0 && near < 1.0);
    // Linear in the weights: the gradient is each sample's share of the miss.
    let (_, g) = depth_loss(&t, 3.0, &[0.1; 5]);
    assert_eq!(g[3], -1.0);
    assert!(g[0].abs() < 1e-12 && g[2] < 0.0 && g[2] > -1.0);
    let r = random_ray(11, 9, -1.0, 1.5);
    let steps: Vec<f32> = r.t.iter().map(|t| 0.05 * t).collect();
    // A target among the samples, so that the window sees several of them.
    let target = r.t[r.t.len() / 2];
    fn samples<'a>(r: &'a Ray, raw: &'a [f32], steps: &'a [f32]) -> RaySamples<'a> {
        RaySamples {
            t: &r.t,
            raw_density: raw,
            rgb: &r.rgb,
            direction_norm: 1.3,
            steps: Some(steps),
        }
    }
    let loss = |raw: &[f32]| {
        let c = composite(
            &samples(&r, raw, &steps),
            [0.2; 3],
            DensityActivation::Softplus,
            0,
        )
        .unwrap();
        let w: Vec<f64> = c.weights.iter().map(|&w| f64::from(w)).collect();
        depth_loss(&r.t, target, &w)
    };
    let (l0, d_w) = loss(&r.raw);
    assert!(l0 > 0.0);
    let g = composite_backward_weights(
        &samples(&r, &r.raw, &steps),
        [0.2; 3],
        DensityActivation::Softplus,
        0,
        [0.0; 3],
        0.0,
        0.0,
        Some(&d_w),
    )
    .unwrap();
    let analytic: Vec<f64> = g.raw_density.iter().map(|&v| f64::from(v)).collect();
    let moved = |i: usize, delta: f64| {
        let mut p = r.raw.clone();
        p[i] += delta as f32;
        loss(&p).0
    };
    nerf_gradcheck::check(&analytic, f64::from(1e-2_f32), TOLERANCE, moved).unwrap();
    let largest = analytic.iter().fold(0.0_f64, |m, a| m.max(a.abs()));
    assert!(largest > 1e-3, "the check saw no gradient: {largest}");
}
