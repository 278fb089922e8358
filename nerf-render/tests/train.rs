//! The training step's gradient against central differences of the renderer's loss, its
//! independence from the lane count, and that Adam on it actually fits a target.
#![allow(clippy::unwrap_used)]

use nerf_encoding::{Encoding, PositionalEncoding};
use nerf_mlp::{Adam, AdamConfig, Mlp, MlpConfig};
use nerf_pose::nalgebra::{Point3, Vector3};
use nerf_pose::{Intrinsics, look_at};
use nerf_render::{
    Appearance, AppearanceRows, DensityActivation, Field, PIXEL_CENTRE, Ray, RenderConfig, Targets,
    TrainWorkspace, camera_rays, loss, render_rays, train_step,
};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

struct Setup {
    coarse: Mlp<f32>,
    fine: Mlp<f32>,
    pos: PositionalEncoding,
    dir: PositionalEncoding,
    rays: Vec<Ray>,
    targets: Vec<[f32; 3]>,
}

fn setup() -> Setup {
    let pos = PositionalEncoding::new(3, 3, true, 1.0).unwrap();
    let dir = PositionalEncoding::new(3, 2, true, 1.0).unwrap();
    let small = MlpConfig {
        width: 32,
        colour_width: 16,
        colour_depth: 1,
        ..MlpConfig::small(pos.output_dim(), dir.output_dim())
    };
    let mut coarse = Mlp::<f32>::new(small.clone(), 3).unwrap();
    let mut fine = Mlp::<f32>::new(small, 4).unwrap();
    for mlp in [&mut coarse, &mut fine] {
        let alpha = mlp.layers().iter().position(|l| l.name == "alpha").unwrap();
        mlp.layer_params_mut(alpha).1.fill(0.5);
    }
    let c2w = look_at(
        &Point3::new(0.5, -4.0, 1.0),
        &Point3::origin(),
        &Vector3::z(),
    )
    .unwrap();
    let k = Intrinsics::pinhole(6.0, 6.0, 3.0, 2.5, 6, 5);
    let rays: Vec<Ray> = camera_rays(&c2w, &k, PIXEL_CENTRE)
        .into_iter()
        .map(Option::unwrap)
        .collect();
    let mut rng = ChaCha8Rng::seed_from_u64(9);
    let targets = rays
        .iter()
        .map(|_| std::array::from_fn(|_| rng.random::<f32>()))
        .collect();
    Setup {
        coarse,
        fine,
        pos,
        dir,
        rays,
        targets,
    }
}

fn config(activation: DensityActivation) -> RenderConfig {
    RenderConfig {
        coarse_samples: 16,
        fine_samples: 8,
        perturb: true,
        raw_noise_std: 0.3,
        density_activation: activation,
        chunk_rays: 4,
        background: [1.0; 3],
        ..RenderConfig::default()
    }
}

fn field<'a>(mlp: &'a Mlp<f32>, s: &'a Setup) -> Field<'a> {
    Field {
        mlp,
        position_encoding: &s.pos,
        direction_encoding: Some(&s.dir as &dyn Encoding<f32>),
        appearance: None,
    }
}

/// `(L(p + h v) - L(p - h v)) / 2h` along a unit direction `v` of one network's
/// parameters against `grad . v`, for the coarse loss and the fine loss separately (the fine
/// samples depend on the coarse weights, which the original does not differentiate).
#[test]
fn gradient_matches_central_differences() {
    for activation in [
        DensityActivation::Softplus,
        DensityActivation::Relu,
        DensityActivation::Exp,
    ] {
        let mut s = setup();
        let cfg = config(activation);
        let mut ws = TrainWorkspace::new(2);
        let seed = 17;
        {
            let (c, f) = (field(&s.coarse, &s), field(&s.fine, &s));
            train_step(&c, Some(&f), &s.rays, &s.targets, &cfg, seed, &mut ws).unwrap();
        }
        for fine in [false, true] {
            let grad = if fine {
                ws.fine.mlp.clone()
            } else {
                ws.coarse.mlp.clone()
            };
            let mut rng = ChaCha8Rng::seed_from_u64(u64::from(fine));
            // Half along the gradient (so that the derivative is large enough to check in
            // f32), half random (so that a wrong direction shows).
            let unit = |v: Vec<f32>| {
                let n = v.iter().map(|x| x * x).sum::<f32>().sqrt();
                v.into_iter().map(|x| x / n).collect::<Vec<f32>>()
            };
            let r = unit(grad.iter().map(|_| rng.random::<f32>() - 0.5).collect());
            let v = unit(
                unit(grad.clone())
                    .iter()
                    .zip(&r)
                    .map(|(g, r)| g + r)
                    .collect(),
            );
            let analytic: f64 = grad
                .iter()
                .zip(&v)
                .map(|(g, x)| f64::from(*g) * f64::from(*x))
                .sum();
            // ReLU density has kinks where the noisy raw density crosses 0: a smaller step.
            let h = if activation == DensityActivation::Relu {
                3e-4_f32
            } else {
                2e-3
            };
            let eval = |delta: f64| {
                let base = if fine { &mut s.fine } else { &mut s.coarse };
                let p0 = base.params().to_vec();
                for (p, x) in base.params_mut().iter_mut().zip(&v) {
                    *p += delta as f32 * x;
                }
                let st = {
                    let (c, f) = (field(&s.coarse, &s), field(&s.fine, &s));
                    loss(&c, Some(&f), &s.rays, &s.targets, &cfg, seed).unwrap()
                };
                let base = if fine { &mut s.fine } else { &mut s.coarse };
                base.params_mut().copy_from_slice(&p0);
                if fine {
                    st.fine_mse.unwrap()
                } else {
                    st.coarse_mse
                }
            };
            let numeric = nerf_gradcheck::central(f64::from(h), eval);
            assert!(
                analytic.abs() > 1e-4,
                "{activation:?} fine={fine}: the gradient is too small to check ({analytic})"
            );
            let rel = (numeric - analytic).abs() / analytic.abs();
            assert!(
                rel < 0.02,
                "{activation:?} fine={fine}: analytic {analytic}, numeric {numeric} (rel {rel})"
            );
        }
    }
}

/// The step's loss is the renderer's loss for the same seed, and gradients do not depend on
/// how the batch is split beyond float summation order.
#[test]
fn loss_and_gradients_agree_across_lanes() {
    let s = setup();
    let cfg = config(DensityActivation::Relu);
    let (c, f) = (field(&s.coarse, &s), field(&s.fine, &s));
    let reference = loss(&c, Some(&f), &s.rays, &s.targets, &cfg, 5).unwrap();
    let mut results = Vec::new();
    for lanes in [1, 2, 3, 7] {
        let mut ws = TrainWorkspace::new(lanes);
        let st = train_step(&c, Some(&f), &s.rays, &s.targets, &cfg, 5, &mut ws).unwrap();
        assert!(
            (st.loss - reference.loss).abs() < 1e-6 * reference.loss,
            "{lanes} lanes: {} vs {}",
            st.loss,
            reference.loss
        );
        assert_eq!(st.samples, reference.samples);
        // Twice with the same lanes: bit-identical.
        let first = ws.coarse.clone();
        train_step(&c, Some(&f), &s.rays, &s.targets, &cfg, 5, &mut ws).unwrap();
        assert_eq!(first, ws.coarse, "{lanes} lanes: not deterministic");
        results.push((ws.coarse.mlp.clone(), ws.fine.mlp.clone()));
    }
    for (coarse, fine) in &results[1..] {
        for (a, b) in [(coarse, &results[0].0), (fine, &results[0].1)] {
            let scale = b.iter().map(|x| x.abs()).fold(0.0_f32, f32::max);
            let worst = a
                .iter()
                .zip(b)
                .map(|(x, y)| (x - y).abs())
                .fold(0.0, f32::max);
            assert!(
                worst <= 1e-5 * scale,
                "lane split changed a gradient by {worst}"
            );
        }
    }
}

/// With a random background, a target with alpha is composited again on each ray's colour:
/// a half-transparent field rendered on white, with its leftover light as the targets'
/// transparency, matches its own render on any background (loss 0), and the same targets
/// without alpha do not (the leftover light shows a colour the white target lacks).
#[test]
fn targets_with_alpha_follow_the_random_background() {
    let s = setup();
    // Thin density: some of each marched ray's light goes through the box.
    let m = marched_hash_field(6, -4.0, true);
    let fixed = RenderConfig {
        perturb: false,
        ..m.config.clone()
    };
    let random = RenderConfig {
        random_background: true,
        ..fixed.clone()
    };
    let c = m.field();
    let rendered = render_rays(&c, None, &s.rays, &fixed, 3).unwrap();
    let rgb: Vec<[f32; 3]> = rendered.iter().map(|r| r.coarse.rgb).collect();
    let acc: Vec<f32> = rendered
        .iter()
        .map(|r| r.coarse.weights.iter().sum())
        .collect();
    let leftover = acc.iter().map(|a| 1.0 - a).fold(f32::INFINITY, f32::min);
    assert!(leftover > 0.05, "the field is too opaque ({leftover} left)");
    let mut ws = TrainWorkspace::new(2);
    let mut step = |cfg: &RenderConfig, alpha: Option<&[f32]>| {
        train_step(
            &c,
            None,
            &s.rays,
            Targets {
                rgb: &rgb,
                alpha,
                depth: None,
            },
            cfg,
            3,
            &mut ws,
        )
    };
    let on_white = step(&fixed, Some(&acc)).unwrap().loss;
    let matched = step(&random, Some(&acc)).unwrap().loss;
    let unmatched = step(&random, None).unwrap().loss;
    assert!(on_white < 1e-10, "on white: {on_white}");
    assert!(matched < 1e-10, "with alpha: {matched}");
    assert!(unmatched > 1e-3, "without alpha: {unmatched}");
    let err = step(&random, Some(&acc[1..])).unwrap_err().to_string();
    assert!(err.contains("target alphas"), "{err}");
}

/// Adam on the step's gradient drives a constant-colour target down by 100x.
#[test]
fn adam_fits_a_constant_colour() {
    let mut s = setup();
    let cfg = RenderConfig {
        raw_noise_std: 0.0,
        ..config(DensityActivation::Relu)
    };
    let targets = vec![[0.9_f32, 0.3, 0.1]; s.rays.len()];
    let adam_cfg = AdamConfig {
        learning_rate: 5e-3,
        ..AdamConfig::default()
    };
    let mut adam_c = Adam::new(adam_cfg, s.coarse.num_params()).unwrap();
    let mut adam_f = Adam::new(adam_cfg, s.fine.num_params()).unwrap();
    let mut ws = TrainWorkspace::new(2);
    let mut losses = Vec::new();
    for step in 0..150 {
        let st = {
            let (c, f) = (field(&s.coarse, &s), field(&s.fine, &s));
            train_step(&c, Some(&f), &s.rays, &targets, &cfg, step, &mut ws).unwrap()
        };
        losses.push(st.loss);
        adam_c
            .step(s.coarse.params_mut(), &ws.coarse.mlp, 5e-3)
            .unwrap();
        adam_f
            .step(s.fine.params_mut(), &ws.fine.mlp, 5e-3)
            .unwrap();
    }
    let (first, last) = (losses[0], *losses.last().unwrap());
    assert!(last < first / 100.0, "loss {first} -> {last}");
}

/// A 4-level hash grid (2 features, 2^10 entries) from `resolutions` (coarsest, finest) over
/// the cube of half side `half`, its parameters uniform in `[-amplitude, amplitude)` from
/// `seed`; and the generator, to draw on.
fn random_hash_grid(
    resolutions: (u32, u32),
    half: f64,
    seed: u64,
    amplitude: f32,
) -> (nerf_encoding::HashGrid<f32>, ChaCha8Rng) {
    let mut grid = nerf_encoding::HashGrid::<f32>::new(
        nerf_encoding::HashGridConfig {
            levels: 4,
            features: 2,
            log2_table_size: 10,
            base_resolution: resolutions.0,
            finest_resolution: resolutions.1,
            aabb_min: [-half; 3],
            aabb_max: [half; 3],
        },
        1,
    )
    .unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    for p in grid.params_mut() {
        *p = rng.random_range(-amplitude..amplitude);
    }
    (grid, rng)
}

/// The small network a [`random_hash_grid`] (8 features) and spherical harmonics feed.
fn hash_grid_mlp() -> Mlp<f32> {
    let config = MlpConfig {
        width: 16,
        depth: 1,
        colour_width: 16,
        colour_depth: 1,
        ..MlpConfig::small(8, 16)
    };
    Mlp::<f32>::new(config, 2).unwrap()
}

/// A hash grid and spherical harmonics field over the box of half side 1.5, marched
/// through an 8^3 occupancy grid (every other cell empty when `half_empty`, so marching
/// skips some), with the density layer's bias at `alpha_bias`; and the grid's generator.
struct Marched {
    grid: nerf_encoding::HashGrid<f32>,
    rng: ChaCha8Rng,
    sh: nerf_encoding::SphericalHarmonics,
    mlp: Mlp<f32>,
    config: RenderConfig,
}

fn marched_hash_field(seed: u64, alpha_bias: f32, half_empty: bool) -> Marched {
    use nerf_render::{Aabb, Marcher, OccupancyGrid};
    use std::sync::Arc;
    let (grid, rng) = random_hash_grid((4, 16), 1.5, seed, 0.5);
    let sh = nerf_encoding::SphericalHarmonics::new(4).unwrap();
    let mut mlp = hash_grid_mlp();
    let alpha = mlp.layers().iter().position(|l| l.name == "alpha").unwrap();
    mlp.layer_params_mut(alpha).1.fill(alpha_bias);
    let aabb = Aabb {
        min: [-1.5; 3],
        max: [1.5; 3],
    };
    let mut occupancy = OccupancyGrid::new(aabb, 8, 0.01).unwrap();
    if half_empty {
        let dens: Vec<f32> = (0..512)
            .map(|i| if i % 2 == 0 { 1.0 } else { 0.0 })
            .collect();
        occupancy.update(&dens, 0.9).unwrap();
    }
    let config = RenderConfig {
        fine_samples: 0,
        perturb: true,
        raw_noise_std: 0.0,
        density_activation: DensityActivation::Softplus,
        chunk_rays: 4,
        march: Some(Arc::new(Marcher::new(occupancy, 0.05, 512).unwrap())),
        distortion: 0.0,
        random_background: false,
        ..RenderConfig::default()
    };
    Marched {
        grid,
        rng,
        sh,
        mlp,
        config,
    }
}

impl Marched {
    fn field(&self) -> Field<'_> {
        Field {
            mlp: &self.mlp,
            position_encoding: &self.grid,
            direction_encoding: Some(&self.sh as &dyn Encoding<f32>),
            appearance: None,
        }
    }
}

/// A marched hash grid field: the hash table's gradient (a scatter-add per lane) against
/// central differences, and against a single lane.
#[test]
fn marched_hash_grid_gradients() {
    let s = setup();
    let mut m = marched_hash_field(5, 1.0, true);
    let cfg = m.config.clone();
    let mut ws1 = TrainWorkspace::new(1);
    let mut ws3 = TrainWorkspace::new(3);
    let (st1, st3) = {
        let f = m.field();
        (
            train_step(&f, None, &s.rays, &s.targets, &cfg, 3, &mut ws1).unwrap(),
            train_step(&f, None, &s.rays, &s.targets, &cfg, 3, &mut ws3).unwrap(),
        )
    };
    assert_eq!(st1.loss, st3.loss);
    assert!(
        st1.samples > 0 && st1.samples < s.rays.len() * 100,
        "{}",
        st1.samples
    );
    let g1 = &ws1.coarse.position_encoding;
    let g3 = &ws3.coarse.position_encoding;
    let scale = g1.iter().map(|x| x.abs()).fold(0.0_f32, f32::max);
    assert!(scale > 0.0);
    let worst = g1
        .iter()
        .zip(g3)
        .map(|(a, b)| (a - b).abs())
        .fold(0.0, f32::max);
    assert!(
        worst <= 1e-5 * scale,
        "lanes changed the hash gradient by {worst}"
    );
    // Directional derivative along (gradient + random) against central differences.
    let grad = g1.clone();
    let unit = |v: Vec<f32>| {
        let n = v.iter().map(|x| x * x).sum::<f32>().sqrt();
        v.into_iter().map(|x| x / n).collect::<Vec<f32>>()
    };
    let r = unit(grad.iter().map(|_| m.rng.random::<f32>() - 0.5).collect());
    let v = unit(
        unit(grad.clone())
            .iter()
            .zip(&r)
            .map(|(g, r)| g + r)
            .collect(),
    );
    let analytic: f64 = grad
        .iter()
        .zip(&v)
        .map(|(g, x)| f64::from(*g) * f64::from(*x))
        .sum();
    let h = 2e-3_f32;
    let eval = |delta: f64| {
        let p0 = m.grid.params().to_vec();
        for (p, x) in m.grid.params_mut().iter_mut().zip(&v) {
            *p += delta as f32 * x;
        }
        let l = loss(&m.field(), None, &s.rays, &s.targets, &cfg, 3)
            .unwrap()
            .coarse_mse;
        m.grid.params_mut().copy_from_slice(&p0);
        l
    };
    let numeric = nerf_gradcheck::central(f64::from(h), eval);
    let rel = (numeric - analytic).abs() / analytic.abs();
    assert!(rel < 0.02, "analytic {analytic}, numeric {numeric}");
}

/// Appearance codes: the gradient of each code component against central differences of the
/// loss, and per-ray rows give each image's code the gradient of its own rays.
#[test]
fn appearance_codes_get_their_rays_gradient() {
    let s = setup();
    let dim = 3;
    let small = MlpConfig {
        width: 32,
        colour_width: 16,
        colour_depth: 1,
        ..MlpConfig::small(s.pos.output_dim(), s.dir.output_dim() + dim)
    };
    let mlp = Mlp::<f32>::new(small, 5).unwrap();
    let codes: Vec<f32> = (0..2 * dim).map(|i| 0.3 * (i as f32 - 2.5)).collect();
    let field = |codes: &[f32], rows: AppearanceRows<'_>| -> f64 {
        let f = Field {
            mlp: &mlp,
            position_encoding: &s.pos,
            direction_encoding: Some(&s.dir as &dyn Encoding<f32>),
            appearance: Some(Appearance { codes, dim, rows }),
        };
        loss(&f, None, &s.rays, &s.targets, &cfg_plain(), 3)
            .unwrap()
            .loss
    };
    let grads = |codes: &[f32], rows: AppearanceRows<'_>, rays: &[Ray], targets: &[[f32; 3]]| {
        let f = Field {
            mlp: &mlp,
            position_encoding: &s.pos,
            direction_encoding: Some(&s.dir as &dyn Encoding<f32>),
            appearance: Some(Appearance { codes, dim, rows }),
        };
        let mut ws = TrainWorkspace::new(2);
        train_step(&f, None, rays, targets, &cfg_plain(), 3, &mut ws).unwrap();
        ws.coarse.appearance
    };
    let g = grads(&codes, AppearanceRows::All(1), &s.rays, &s.targets);
    assert!(g[..dim].iter().all(|&v| v == 0.0), "row 0 is not used");
    let h = 3e-3_f32;
    for i in dim..2 * dim {
        let numeric = nerf_gradcheck::central(f64::from(h), |delta| {
            let mut moved = codes.clone();
            moved[i] += delta as f32;
            field(&moved, AppearanceRows::All(1))
        });
        let analytic = f64::from(g[i]);
        assert!(
            (numeric - analytic).abs() <= 5e-3 * numeric.abs().max(analytic.abs()) + 1e-6,
            "code {i}: analytic {analytic}, numeric {numeric}"
        );
        assert!(analytic.abs() > 1e-5, "code {i}: no gradient");
    }
    // Rays of two images: each code's gradient is its own rays' (the loss is a mean, so a
    // subset's gradient scales by its share of the batch).
    let rows: Vec<u32> = (0..s.rays.len()).map(|i| (i % 2) as u32).collect();
    let mixed = grads(&codes, AppearanceRows::PerRay(&rows), &s.rays, &s.targets);
    for image in 0..2u32 {
        let pick = |v: &[[f32; 3]]| -> Vec<[f32; 3]> {
            v.iter()
                .zip(&rows)
                .filter(|(_, r)| **r == image)
                .map(|(x, _)| *x)
                .collect()
        };
        let rays: Vec<Ray> = s
            .rays
            .iter()
            .zip(&rows)
            .filter(|(_, r)| **r == image)
            .map(|(x, _)| *x)
            .collect();
        let alone = grads(
            &codes,
            AppearanceRows::All(image as usize),
            &rays,
            &pick(&s.targets),
        );
        let share = rays.len() as f32 / s.rays.len() as f32;
        let at = image as usize * dim;
        for k in at..at + dim {
            assert!(
                (mixed[k] - alone[k] * share).abs() <= 1e-4 * alone[k].abs().max(1e-3),
                "image {image}, component {k}: {} vs {}",
                mixed[k],
                alone[k] * share
            );
        }
    }
}

/// Deterministic sampling (no jitter, no noise): a ray's samples do not depend on its index.
fn cfg_plain() -> RenderConfig {
    RenderConfig {
        coarse_samples: 16,
        fine_samples: 0,
        perturb: false,
        raw_noise_std: 0.0,
        density_activation: DensityActivation::Softplus,
        chunk_rays: 4,
        ..RenderConfig::default()
    }
}

/// Each ray's origin and direction gradient against central differences of the loss, with
/// the positional encodings (the default input pass) and with a hash grid and spherical
/// harmonics (their own input passes): all rays moved at once along random directions
/// (perpendicular to each ray for the direction), so a gradient on the wrong ray shows.
#[test]
fn ray_gradients_match_central_differences() {
    use nerf_encoding::SphericalHarmonics;
    let s = setup();
    let (grid, _) = random_hash_grid((2, 8), 2.5, 21, 1.0);
    let sh = SphericalHarmonics::new(4).unwrap();
    let hashed = hash_grid_mlp();
    let cfg = RenderConfig {
        near: 2.0,
        far: 6.0,
        ..cfg_plain()
    };
    for with_grid in [false, true] {
        let f = if with_grid {
            Field {
                mlp: &hashed,
                position_encoding: &grid,
                direction_encoding: Some(&sh as &dyn Encoding<f32>),
                appearance: None,
            }
        } else {
            field(&s.coarse, &s)
        };
        let mut ws = TrainWorkspace::new(2);
        ws.set_ray_gradients(true);
        train_step(&f, None, &s.rays, &s.targets, &cfg, 3, &mut ws).unwrap();
        assert_eq!(ws.rays.len(), s.rays.len());
        let mut rng = ChaCha8Rng::seed_from_u64(4);
        let moves: Vec<([f32; 3], [f32; 3])> = s
            .rays
            .iter()
            .map(|r| {
                let a: [f32; 3] = std::array::from_fn(|_| rng.random::<f32>() - 0.5);
                let u = r.unit_direction();
                let dot: f32 = (0..3).map(|k| a[k] * u[k]).sum();
                let b: [f32; 3] = std::array::from_fn(|_| rng.random::<f32>() - 0.5);
                (b, std::array::from_fn(|k| a[k] - dot * u[k]))
            })
            .collect();
        for (g, r) in ws.rays.iter().zip(&s.rays) {
            let along: f32 = (0..3).map(|k| g.direction[k] * r.direction[k]).sum();
            assert!(
                along.abs() < 1e-5,
                "direction gradient along the ray: {along}"
            );
        }
        let analytic: f64 = ws
            .rays
            .iter()
            .zip(&moves)
            .map(|(g, (o, d))| {
                (0..3)
                    .map(|k| f64::from(g.origin[k] * o[k] + g.direction[k] * d[k]))
                    .sum::<f64>()
            })
            .sum();
        // Small: the grid is trilinear per cell, and a larger step crosses its kinks.
        let h = 1e-4_f32;
        let eval = |delta: f64| {
            let moved: Vec<Ray> = s
                .rays
                .iter()
                .zip(&moves)
                .map(|(r, (o, d))| Ray {
                    origin: std::array::from_fn(|k| r.origin[k] + delta as f32 * o[k]),
                    direction: std::array::from_fn(|k| r.direction[k] + delta as f32 * d[k]),
                })
                .collect();
            loss(&f, None, &moved, &s.targets, &cfg, 3).unwrap().loss
        };
        let numeric = nerf_gradcheck::central(f64::from(h), eval);
        assert!(
            analytic.abs() > 1e-3,
            "grid={with_grid}: too small ({analytic})"
        );
        let rel = (numeric - analytic).abs() / analytic.abs();
        assert!(
            rel < 0.01,
            "grid={with_grid}: analytic {analytic}, numeric {numeric} (rel {rel})"
        );
    }
}

/// Leaving out the samples behind where a marched ray turns opaque (below a transmittance
/// of 1e-4) drops samples, and changes the loss and the hash table's gradient by about that
/// little light; the lanes still agree.
#[test]
fn cutting_samples_behind_opaque_keeps_loss_and_gradient() {
    let s = setup();
    // Dense enough that rays turn opaque inside the box.
    let m = marched_hash_field(6, 6.0, false);
    let full = RenderConfig {
        random_background: true,
        ..m.config.clone()
    };
    let cut = RenderConfig {
        train_stop_transmittance: 1e-4,
        ..full.clone()
    };
    let f = m.field();
    let run = |cfg: &RenderConfig, lanes: usize| {
        let mut ws = TrainWorkspace::new(lanes);
        let st = train_step(&f, None, &s.rays, &s.targets, cfg, 3, &mut ws).unwrap();
        (
            st,
            ws.coarse.position_encoding.clone(),
            ws.coarse.mlp.clone(),
        )
    };
    assert_cut_keeps_step(&run(&full, 1), &run(&cut, 1), &run(&cut, 3));
}

/// A training step's stats, hash gradient and network gradient.
type CutRun = (nerf_render::StepStats, Vec<f32>, Vec<f32>);

/// A step that left samples out (`cut`, and `cut3` with 3 lanes) against the same step with
/// every sample (`full`): at least a quarter fewer samples, the loss within 1e-3, the hash
/// and network gradients within 2e-3 of their largest entry, and the lanes' step the same.
fn assert_cut_keeps_step(full: &CutRun, cut: &CutRun, cut3: &CutRun) {
    let ((st_full, g_full, m_full), (st_cut, g_cut, m_cut)) = (full, cut);
    assert!(
        st_cut.samples * 4 < st_full.samples * 3,
        "{} samples cut to {}",
        st_full.samples,
        st_cut.samples
    );
    assert_eq!(st_cut.loss, cut3.0.loss);
    let rel = (st_cut.loss - st_full.loss).abs() / st_full.loss;
    assert!(rel < 1e-3, "loss {} against {}", st_cut.loss, st_full.loss);
    for (name, a, b) in [
        ("hash", g_cut, g_full),
        ("mlp", m_cut, m_full),
        ("lanes", &cut3.1, g_cut),
    ] {
        let scale = b.iter().map(|x| x.abs()).fold(0.0_f32, f32::max);
        let worst = a
            .iter()
            .zip(b)
            .map(|(x, y)| (x - y).abs())
            .fold(0.0_f32, f32::max);
        assert!(
            scale > 0.0 && worst <= 2e-3 * scale,
            "{name}: {worst} of {scale}"
        );
    }
}

/// Leaving out the all but empty samples (opacity below 1e-4) of a field that is dense in
/// places and empty elsewhere keeps the loss and the gradients: what those samples add is
/// below their opacity. With the cut behind opaque as well, the two cuts add up.
#[test]
fn leaving_out_empty_samples_keeps_loss_and_gradient() {
    let s = setup();
    let mut m = marched_hash_field(6, -12.0, false);
    let alpha = m
        .mlp
        .layers()
        .iter()
        .position(|l| l.name == "alpha")
        .unwrap();
    // Raw densities spread over tens of units: empty samples next to opaque ones.
    m.mlp.layer_params_mut(alpha).0.mapv_inplace(|w| w * 60.0);
    let full = RenderConfig {
        random_background: true,
        ..m.config.clone()
    };
    let empty = RenderConfig {
        train_min_alpha: 1e-4,
        ..full.clone()
    };
    let both = RenderConfig {
        train_stop_transmittance: 1e-4,
        ..empty.clone()
    };
    let f = m.field();
    let run = |cfg: &RenderConfig, lanes: usize| {
        let mut ws = TrainWorkspace::new(lanes);
        let st = train_step(&f, None, &s.rays, &s.targets, cfg, 3, &mut ws).unwrap();
        (
            st,
            ws.coarse.position_encoding.clone(),
            ws.coarse.mlp.clone(),
        )
    };
    let full = run(&full, 1);
    let mut samples = Vec::new();
    for cfg in [&empty, &both] {
        let cut = run(cfg, 1);
        samples.push(cut.0.samples);
        assert_cut_keeps_step(&full, &cut, &run(cfg, 3));
    }
    assert!(samples[1] < samples[0], "both cuts: {samples:?}");
}

/// Sparse depth targets: the step reports the depth term for the rays that have one (NaN
/// for the others), whatever the lane count; its own hash-grid gradient (the step's less the
/// colour loss's) matches central differences of that term; a wrong count is an error.
#[test]
fn depth_targets_add_their_term_and_its_gradient() {
    let s = setup();
    let mut m = marched_hash_field(5, 1.0, true);
    let cfg = RenderConfig {
        depth_weight: 0.5,
        ..m.config.clone()
    };
    // Every other ray has a depth target, in the box's middle.
    let depths: Vec<f32> = (0..s.rays.len())
        .map(|i| if i % 2 == 0 { 4.0 } else { f32::NAN })
        .collect();
    let targets = || Targets {
        rgb: &s.targets,
        alpha: None,
        depth: Some(&depths),
    };
    let step = |m: &Marched, lanes: usize, cfg: &RenderConfig| {
        let mut ws = TrainWorkspace::new(lanes);
        let st = train_step(&m.field(), None, &s.rays, targets(), cfg, 3, &mut ws).unwrap();
        (st, ws.coarse.position_encoding.clone())
    };
    let (st1, g1) = step(&m, 1, &cfg);
    let (st3, g3) = step(&m, 3, &cfg);
    assert!(st1.depth_loss > 0.0, "{}", st1.depth_loss);
    assert_eq!(st1.loss, st3.loss);
    // Summed lane by lane: the same to rounding.
    assert!((st1.depth_loss - st3.depth_loss).abs() <= 1e-12 * st1.depth_loss);
    let off = RenderConfig {
        depth_weight: 0.0,
        ..cfg.clone()
    };
    let (st0, g0) = step(&m, 1, &off);
    assert_eq!((st0.loss, st0.depth_loss), (st1.loss, 0.0));
    let worst = g1
        .iter()
        .zip(&g3)
        .map(|(a, b)| (a - b).abs())
        .fold(0.0, f32::max);
    let scale = g1.iter().map(|x| x.abs()).fold(0.0_f32, f32::max);
    assert!(worst <= 1e-5 * scale, "lanes: {worst} of {scale}");
    let moved = g1
        .iter()
        .zip(&g0)
        .map(|(a, b)| (a - b).abs())
        .fold(0.0, f32::max);
    assert!(
        moved > 1e-3 * scale,
        "the depth term moved the gradient by {moved}"
    );
    // The depth term's own gradient (the step's less that of the colour loss alone), along
    // (it + random), against central differences of the depth term the step reports.
    let unit = |v: Vec<f32>| {
        let n = v.iter().map(|x| x * x).sum::<f32>().sqrt();
        v.into_iter().map(|x| x / n).collect::<Vec<f32>>()
    };
    let g_depth: Vec<f32> = g1.iter().zip(&g0).map(|(a, b)| a - b).collect();
    let r = unit(g1.iter().map(|_| m.rng.random::<f32>() - 0.5).collect());
    let v = unit(
        unit(g_depth.clone())
            .iter()
            .zip(&r)
            .map(|(g, r)| g + r)
            .collect(),
    );
    let analytic: f64 = g_depth
        .iter()
        .zip(&v)
        .map(|(g, x)| f64::from(*g) * f64::from(*x))
        .sum();
    let h = 2e-3_f32;
    let eval = |delta: f64| {
        let p0 = m.grid.params().to_vec();
        for (p, x) in m.grid.params_mut().iter_mut().zip(&v) {
            *p += delta as f32 * x;
        }
        let (st, _) = step(&m, 1, &cfg);
        m.grid.params_mut().copy_from_slice(&p0);
        st.depth_loss
    };
    let numeric = nerf_gradcheck::central(f64::from(h), eval);
    let rel = (numeric - analytic).abs() / analytic.abs();
    assert!(rel < 0.02, "analytic {analytic}, numeric {numeric}");
    let short = Targets {
        depth: Some(&depths[1..]),
        ..targets()
    };
    let mut ws = TrainWorkspace::new(1);
    let e = train_step(&m.field(), None, &s.rays, short, &cfg, 3, &mut ws).unwrap_err();
    assert!(e.to_string().contains("target depths"), "{e}");
}
