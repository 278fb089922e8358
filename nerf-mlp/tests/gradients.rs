//! Finite-difference checks of every backward pass, in f64: each activation on each head,
//! the skip concatenation (in the middle and at the end of the trunk), both head layouts, and
//! the gradients of the inputs.
//!
//! Loss: `L = sum(rgb * A) + sum(density * b)` for fixed random `A`, `b`, so that
//! `dL/d rgb = A` and `dL/d density = b`. Each parameter and input is checked by central
//! differences, `|numeric - analytic| <= 1e-7 + 1e-5 * max(|numeric|, |analytic|)`.
#![allow(clippy::unwrap_used)]

use ndarray::{Array1, Array2};
use nerf_gradcheck::Tolerance;
use nerf_mlp::{Activation, Init, Mlp, MlpConfig};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

fn random2(rows: usize, cols: usize, rng: &mut ChaCha8Rng) -> Array2<f64> {
    Array2::from_shape_simple_fn((rows, cols), || rng.random_range(-1.0..1.0))
}

fn loss(
    mlp: &Mlp<f64>,
    pos: &Array2<f64>,
    dir: Option<&Array2<f64>>,
    a: &Array2<f64>,
    b: &Array1<f64>,
) -> f64 {
    let out = mlp
        .forward(&pos.view(), dir.map(|d| d.view()).as_ref())
        .unwrap();
    (&out.rgb * a).sum() + (&out.density * b).sum()
}

fn check(config: MlpConfig, seed: u64) {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut mlp = Mlp::<f64>::new(config.clone(), seed).unwrap();
    // Non-zero biases so that every bias gradient path is exercised off the symmetric point.
    for p in mlp.params_mut().iter_mut() {
        *p += rng.random_range(-0.05..0.05);
    }
    let n = 7;
    let pos = random2(n, config.position_dim, &mut rng);
    let dir = config
        .uses_directions()
        .then(|| random2(n, config.direction_dim, &mut rng));
    let a = random2(n, 3, &mut rng);
    let b = Array1::from_shape_simple_fn(n, || rng.random_range(-1.0..1.0));

    let (_, mut cache) = mlp
        .forward_train(&pos.view(), dir.as_ref().map(|d| d.view()).as_ref())
        .unwrap();
    let mut grads = vec![0.0; mlp.num_params()];
    let input_grads = mlp
        .backward(&mut cache, &a.view(), &b.view(), &mut grads)
        .unwrap();

    let h = 1e-6;
    let tolerance = Tolerance::new(1e-7, 1e-5);
    let moved = |i: usize, delta: f64| {
        let mut m = mlp.clone();
        m.params_mut()[i] += delta;
        loss(&m, &pos, dir.as_ref(), &a, &b)
    };
    if let Err(e) = nerf_gradcheck::check(&grads, h, tolerance, moved) {
        let layer = mlp.layers().iter().rfind(|l| l.offset <= e.index).unwrap();
        panic!("{config:?}: parameter in {}: {e}", layer.name);
    }
    let cols = config.position_dim;
    let moved = |i: usize, delta: f64| {
        let mut p = pos.clone();
        p[[i / cols, i % cols]] += delta;
        loss(&mlp, &p, dir.as_ref(), &a, &b)
    };
    let analytic: Vec<f64> = input_grads.position.iter().copied().collect();
    nerf_gradcheck::check(&analytic, h, tolerance, moved)
        .unwrap_or_else(|e| panic!("position: {e}"));
    match (&dir, &input_grads.direction) {
        (Some(dir), Some(d_dir)) => {
            let cols = config.direction_dim;
            let moved = |i: usize, delta: f64| {
                let mut p = dir.clone();
                p[[i / cols, i % cols]] += delta;
                loss(&mlp, &pos, Some(&p), &a, &b)
            };
            let analytic: Vec<f64> = d_dir.iter().copied().collect();
            nerf_gradcheck::check(&analytic, h, tolerance, moved)
                .unwrap_or_else(|e| panic!("direction: {e}"));
        }
        (None, None) => {}
        _ => panic!("direction gradient present without directions or missing with them"),
    }
}

fn base(direction_dim: usize) -> MlpConfig {
    MlpConfig {
        position_dim: 5,
        direction_dim,
        width: 6,
        depth: 3,
        skips: vec![1],
        colour_width: 4,
        colour_depth: 1,
        rgb_activation: Activation::Sigmoid,
        density_activation: Activation::Identity,
        init: Init::GlorotUniform,
    }
}

#[test]
fn split_heads_with_a_skip_in_the_middle() {
    check(base(4), 1);
}

#[test]
fn skip_after_the_last_trunk_layer_and_after_the_first() {
    check(
        MlpConfig {
            skips: vec![0, 2],
            ..base(4)
        },
        2,
    );
    check(
        MlpConfig {
            skips: vec![0, 2],
            ..base(0)
        },
        3,
    );
}

#[test]
fn joint_head_without_view_directions() {
    check(
        MlpConfig {
            skips: vec![],
            ..base(0)
        },
        4,
    );
}

#[test]
fn every_output_activation() {
    let all = [
        Activation::Identity,
        Activation::Relu,
        Activation::Sigmoid,
        Activation::Softplus,
        Activation::Exp,
    ];
    for (k, &act) in all.iter().enumerate() {
        let other = all[(k + 2) % all.len()];
        check(
            MlpConfig {
                rgb_activation: act,
                density_activation: other,
                ..base(4)
            },
            10 + k as u64,
        );
        check(
            MlpConfig {
                rgb_activation: other,
                density_activation: act,
                init: Init::HeUniform,
                ..base(0)
            },
            20 + k as u64,
        );
    }
}

#[test]
fn deeper_and_wider_single_layer_trunk() {
    check(
        MlpConfig {
            depth: 1,
            skips: vec![0],
            width: 9,
            ..base(3)
        },
        30,
    );
    check(
        MlpConfig {
            depth: 5,
            skips: vec![1, 3],
            ..base(2)
        },
        31,
    );
}

#[test]
fn deeper_colour_branches() {
    for (colour_depth, seed) in [(2, 40), (3, 41)] {
        let config = MlpConfig {
            colour_depth,
            colour_width: 5,
            ..base(4)
        };
        let mlp = Mlp::<f64>::zeros(config.clone()).unwrap();
        let names: Vec<&str> = mlp.layers().iter().map(|l| l.name.as_str()).collect();
        let mut expected = vec![
            "dense0",
            "dense1",
            "dense2",
            "alpha",
            "bottleneck",
            "viewdirs",
        ];
        let extra: Vec<String> = (1..colour_depth).map(|k| format!("colour{k}")).collect();
        expected.extend(extra.iter().map(String::as_str));
        expected.push("rgb");
        assert_eq!(names, expected);
        check(config, seed);
    }
    // Without view directions there is no colour branch to deepen.
    check(
        MlpConfig {
            colour_depth: 3,
            ..base(0)
        },
        42,
    );
    assert!(
        MlpConfig {
            colour_depth: 0,
            ..base(4)
        }
        .validate()
        .is_err()
    );
}

#[test]
fn gradients_accumulate_across_calls() {
    let config = base(4);
    let mlp = Mlp::<f64>::new(config.clone(), 5).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(6);
    let pos = random2(3, 5, &mut rng);
    let dir = random2(3, 4, &mut rng);
    let a = random2(3, 3, &mut rng);
    let b = Array1::from_elem(3, 0.5);
    let (_, mut cache) = mlp.forward_train(&pos.view(), Some(&dir.view())).unwrap();
    let mut once = vec![0.0; mlp.num_params()];
    mlp.backward(&mut cache, &a.view(), &b.view(), &mut once)
        .unwrap();
    let mut twice = vec![0.0; mlp.num_params()];
    mlp.backward(&mut cache, &a.view(), &b.view(), &mut twice)
        .unwrap();
    mlp.backward(&mut cache, &a.view(), &b.view(), &mut twice)
        .unwrap();
    for (o, t) in once.iter().zip(&twice) {
        assert!((2.0 * o - t).abs() <= 1e-12 * (1.0 + o.abs()));
    }
    // A cache from inference cannot be used for backward, and shapes are checked.
    let mut grads = vec![0.0; mlp.num_params()];
    assert!(
        mlp.backward(&mut cache, &a.view(), &Array1::zeros(2).view(), &mut grads)
            .is_err()
    );
    assert!(
        mlp.backward(&mut cache, &a.view(), &b.view(), &mut grads[1..])
            .is_err()
    );
    assert!(mlp.forward(&pos.view(), None).is_err());
    assert!(
        mlp.forward(&random2(3, 4, &mut rng).view(), Some(&dir.view()))
            .is_err()
    );
}

#[test]
fn a_reused_cache_gives_the_same_results() {
    let config = base(4);
    let mlp = Mlp::<f64>::new(config.clone(), 8).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(9);
    let mut cache = nerf_mlp::ForwardCache::default();
    for rows in [5, 9, 5] {
        let pos = random2(rows, 5, &mut rng);
        let dir = random2(rows, 4, &mut rng);
        let a = random2(rows, 3, &mut rng);
        let b = Array1::from_elem(rows, -0.25);
        mlp.forward_train_into(&pos.view(), Some(&dir.view()), &mut cache)
            .unwrap();
        let (fresh_out, mut fresh) = mlp.forward_train(&pos.view(), Some(&dir.view())).unwrap();
        assert_eq!(cache.rgb(), fresh_out.rgb.view());
        assert_eq!(cache.density(), fresh_out.density.view());
        let mut g1 = vec![0.0; mlp.num_params()];
        let mut g2 = vec![0.0; mlp.num_params()];
        let i1 = mlp
            .backward(&mut cache, &a.view(), &b.view(), &mut g1)
            .unwrap();
        let i2 = mlp
            .backward(&mut fresh, &a.view(), &b.view(), &mut g2)
            .unwrap();
        assert_eq!(g1, g2);
        assert_eq!(i1, i2);
    }
    // A cache from a network of another depth, or another colour depth, is refused.
    let a = random2(5, 3, &mut rng);
    for other in [
        MlpConfig {
            depth: 2,
            skips: vec![],
            ..config.clone()
        },
        MlpConfig {
            colour_depth: 2,
            ..config
        },
    ] {
        let other = Mlp::<f64>::new(other, 8).unwrap();
        let mut grads = vec![0.0; other.num_params()];
        assert!(
            other
                .backward(&mut cache, &a.view(), &Array1::zeros(5).view(), &mut grads)
                .is_err()
        );
    }
}

/// The presets' layer shapes, counted by hand from the original's `init_nerf_model`:
/// 63x256, 3 x 256x256, 256x256, (63+256)x256 after the skip, 2 x 256x256, alpha 256x1,
/// bottleneck 256x256, viewdirs (256+27)x128, rgb 128x3.
#[test]
fn preset_layer_shapes() {
    let original = Mlp::<f32>::zeros(MlpConfig::original(63, 27)).unwrap();
    let shapes: Vec<(usize, usize)> = original
        .layers()
        .iter()
        .map(|l| (l.fan_in, l.fan_out))
        .collect();
    let mut expected = vec![
        (63, 256),
        (256, 256),
        (256, 256),
        (256, 256),
        (256, 256),
        (319, 256),
        (256, 256),
        (256, 256),
    ];
    expected.extend([(256, 1), (256, 256), (283, 128), (128, 3)]);
    assert_eq!(shapes, expected);
    assert_eq!(original.macs_per_sample(), 593_408);
    let small = Mlp::<f32>::zeros(MlpConfig::small(63, 27)).unwrap();
    assert_eq!(
        small.macs_per_sample(),
        63 * 128 + 128 * 128 + 128 + 128 * 128 + 155 * 64 + 64 * 3
    );
    let tiny = Mlp::<f32>::zeros(MlpConfig::tiny(63)).unwrap();
    let names: Vec<&str> = tiny.layers().iter().map(|l| l.name.as_str()).collect();
    assert_eq!(names, ["dense0", "dense1", "output"]);
    assert!(
        MlpConfig {
            skips: vec![8],
            ..MlpConfig::original(63, 27)
        }
        .validate()
        .is_err()
    );
    assert!(
        Mlp::<f32>::zeros(MlpConfig {
            position_dim: 0,
            ..MlpConfig::tiny(63)
        })
        .is_err()
    );
}

/// Density first, then colour for a subset of the rows (inference's colour-where-seen path):
/// the same numbers as the whole forward pass, row for row (up to the matrix kernel's
/// rounding).
#[test]
fn density_then_colour_of_some_rows_equals_the_whole_pass() {
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    for (config, with_dirs) in [
        (base(4), true),
        (
            MlpConfig {
                skips: vec![2],
                ..base(4)
            },
            true,
        ),
    ] {
        let mlp = Mlp::<f64>::new(config, 12).unwrap();
        let pos = random2(7, 5, &mut rng);
        let dir = random2(7, 4, &mut rng);
        let dir_view = with_dirs.then(|| dir.view());
        let whole = mlp.forward(&pos.view(), dir_view.as_ref()).unwrap();
        let (density, features) = mlp.forward_density(&pos.view()).unwrap().unwrap();
        assert_eq!(density, whole.density);
        let rows = [1, 4, 6];
        let pick = |a: &Array2<f64>| a.select(ndarray::Axis(0), &rows);
        let some_dirs = pick(&dir);
        let rgb = mlp
            .forward_colour(&pick(&features).view(), Some(&some_dirs.view()))
            .unwrap();
        let gap = (&rgb - &pick(&whole.rgb))
            .mapv(f64::abs)
            .fold(0.0, |a: f64, &b| a.max(b));
        assert!(gap <= 1e-12, "colour differs by {gap}");
        // Wrong widths are refused.
        assert!(mlp.forward_colour(&pos.view(), Some(&dir.view())).is_err());
        assert!(mlp.forward_colour(&features.view(), None).is_err());
    }
    // One joint output layer has no separate colour branch.
    let joint = Mlp::<f64>::new(
        MlpConfig {
            skips: vec![],
            ..base(0)
        },
        13,
    )
    .unwrap();
    assert!(
        joint
            .forward_density(&random2(3, 5, &mut rng).view())
            .unwrap()
            .is_none()
    );
}
