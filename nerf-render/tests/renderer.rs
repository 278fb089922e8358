//! The parallel renderer against a plain one-ray-at-a-time reference (one network call per
//! sample, transmittance as a product of `1 - alpha`), and its independence from the number
//! of threads and the chunk size.
#![allow(clippy::unwrap_used)]

use ndarray::Array2;
use nerf_encoding::{Encoding, PositionalEncoding};
use nerf_mlp::{Mlp, MlpConfig};
use nerf_pose::nalgebra::{Point3, Vector3};
use nerf_pose::{Intrinsics, look_at};
use nerf_render::{
    Field, PIXEL_CENTRE, Ray, RenderConfig, Spacing, camera_rays, merge_sorted, ray_rng,
    render_rays, sample_pdf, stratified,
};

struct Setup {
    coarse: Mlp<f32>,
    fine: Mlp<f32>,
    pos: PositionalEncoding,
    dir: PositionalEncoding,
    rays: Vec<Ray>,
}

fn setup() -> Setup {
    let pos = PositionalEncoding::new(3, 4, true, 1.0).unwrap();
    let dir = PositionalEncoding::new(3, 2, true, 1.0).unwrap();
    let mut coarse =
        Mlp::<f32>::new(MlpConfig::small(pos.output_dim(), dir.output_dim()), 3).unwrap();
    // Bias the density up so that rays see some matter.
    let alpha = coarse
        .layers()
        .iter()
        .position(|l| l.name == "alpha")
        .unwrap();
    coarse.layer_params_mut(alpha).1.fill(0.5);
    let fine = Mlp::<f32>::new(MlpConfig::small(pos.output_dim(), dir.output_dim()), 4).unwrap();
    let c2w = look_at(
        &Point3::new(0.5, -4.0, 1.0),
        &Point3::origin(),
        &Vector3::z(),
    )
    .unwrap();
    let k = Intrinsics::pinhole(12.0, 12.0, 6.0, 5.0, 12, 10);
    let rays = camera_rays(&c2w, &k, PIXEL_CENTRE)
        .into_iter()
        .map(Option::unwrap)
        .collect();
    Setup {
        coarse,
        fine,
        pos,
        dir,
        rays,
    }
}

fn config() -> RenderConfig {
    RenderConfig {
        coarse_samples: 24,
        fine_samples: 16,
        perturb: true,
        chunk_rays: 7,
        background: [0.2, 0.4, 0.6],
        ..RenderConfig::default()
    }
}

/// One sample through the network on its own.
fn query_one(mlp: &Mlp<f32>, s: &Setup, ray: &Ray, t: f32) -> (f32, [f32; 3]) {
    let p = Array2::from_shape_vec((1, 3), ray.at(t).to_vec()).unwrap();
    let d = Array2::from_shape_vec((1, 3), ray.unit_direction().to_vec()).unwrap();
    let out = mlp
        .forward(
            &s.pos.encode(&p.view()).unwrap().view(),
            Some(&s.dir.encode(&d.view()).unwrap().view()),
        )
        .unwrap();
    (
        out.density[0],
        [out.rgb[[0, 0]], out.rgb[[0, 1]], out.rgb[[0, 2]]],
    )
}

/// Naive compositing: `T_i = prod_{j<i} (1 - alpha_j)`.
fn naive(ray: &Ray, t: &[f32], samples: &[(f32, [f32; 3])], bg: [f32; 3]) -> ([f32; 3], Vec<f32>) {
    let norm = ray.direction_norm();
    let mut transmittance = 1.0_f32;
    let mut rgb = [0.0_f32; 3];
    let mut weights = Vec::new();
    for (i, (raw, c)) in samples.iter().enumerate() {
        let delta = if i + 1 < t.len() {
            (t[i + 1] - t[i]) * norm
        } else {
            1e10
        };
        let alpha = 1.0 - (-raw.max(0.0) * delta).exp();
        let w = transmittance * alpha;
        for k in 0..3 {
            rgb[k] += w * c[k];
        }
        weights.push(w);
        transmittance *= 1.0 - alpha;
    }
    let acc: f32 = weights.iter().sum();
    (
        std::array::from_fn(|k| rgb[k] + (1.0 - acc) * bg[k]),
        weights,
    )
}

fn reference(s: &Setup, cfg: &RenderConfig, seed: u64) -> Vec<([f32; 3], [f32; 3])> {
    s.rays
        .iter()
        .enumerate()
        .map(|(i, ray)| {
            let mut rng = ray_rng(seed, i as u64);
            let t = stratified(
                cfg.near,
                cfg.far,
                cfg.coarse_samples,
                Spacing::Depth,
                Some(&mut rng),
            );
            let samples: Vec<_> = t
                .iter()
                .map(|&ti| query_one(&s.coarse, s, ray, ti))
                .collect();
            let (coarse_rgb, w) = naive(ray, &t, &samples, cfg.background);
            let mids: Vec<f32> = t.windows(2).map(|p| 0.5 * (p[0] + p[1])).collect();
            let extra = sample_pdf(&mids, &w[1..w.len() - 1], cfg.fine_samples, Some(&mut rng));
            let all = merge_sorted(&t, &extra);
            let samples: Vec<_> = all
                .iter()
                .map(|&ti| query_one(&s.fine, s, ray, ti))
                .collect();
            (coarse_rgb, naive(ray, &all, &samples, cfg.background).0)
        })
        .collect()
}

#[test]
fn parallel_renderer_equals_the_per_ray_reference() {
    let s = setup();
    let cfg = config();
    let coarse = Field {
        mlp: &s.coarse,
        position_encoding: &s.pos,
        direction_encoding: Some(&s.dir),
        appearance: None,
    };
    let fine = Field {
        mlp: &s.fine,
        position_encoding: &s.pos,
        direction_encoding: Some(&s.dir),
        appearance: None,
    };
    let out = render_rays(&coarse, Some(&fine), &s.rays, &cfg, 42).unwrap();
    let expected = reference(&s, &cfg, 42);
    let mut max_diff = 0.0_f32;
    for (o, (c, f)) in out.iter().zip(&expected) {
        for k in 0..3 {
            max_diff = max_diff
                .max((o.coarse.rgb[k] - c[k]).abs())
                .max((o.fine.as_ref().unwrap().rgb[k] - f[k]).abs());
        }
    }
    assert!(
        max_diff <= 1e-6,
        "parallel renderer differs from the reference by {max_diff}"
    );
    let opaque = out.iter().filter(|r| r.best().opacity > 0.5).count();
    assert!(
        opaque > 0 && opaque < out.len(),
        "{opaque} of {} rays opaque: the test scene should mix",
        out.len()
    );
}

#[test]
fn results_do_not_depend_on_threads_or_chunks() {
    let s = setup();
    let coarse = Field {
        mlp: &s.coarse,
        position_encoding: &s.pos,
        direction_encoding: Some(&s.dir),
        appearance: None,
    };
    let fine = Field {
        mlp: &s.fine,
        position_encoding: &s.pos,
        direction_encoding: Some(&s.dir),
        appearance: None,
    };
    let run = |threads: usize, chunk: usize| {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap();
        pool.install(|| {
            render_rays(
                &coarse,
                Some(&fine),
                &s.rays,
                &RenderConfig {
                    chunk_rays: chunk,
                    ..config()
                },
                9,
            )
            .unwrap()
        })
    };
    let one = run(1, 7);
    assert_eq!(one, run(2, 7));
    let other_chunks = run(2, 50);
    for (a, b) in one.iter().zip(&other_chunks) {
        for k in 0..3 {
            assert!((a.best().rgb[k] - b.best().rgb[k]).abs() <= 1e-6);
        }
    }
    assert!(
        render_rays(
            &coarse,
            None,
            &s.rays,
            &RenderConfig {
                near: 0.0,
                ..config()
            },
            1
        )
        .is_err()
    );
}

/// Rays of a distorted camera: projecting each ray back through the distortion lands on its
/// pixel, so the distortion is removed here, in the ray generator.
#[test]
fn distorted_camera_rays_project_back_to_their_pixels() {
    let k = Intrinsics {
        k1: -0.2,
        k2: 0.04,
        p1: 0.001,
        p2: -0.002,
        ..Intrinsics::pinhole(80.0, 82.0, 40.0, 30.0, 80, 60)
    };
    let c2w = look_at(
        &Point3::new(1.0, 2.0, 3.0),
        &Point3::origin(),
        &Vector3::z(),
    )
    .unwrap();
    let w2c = c2w.inverse();
    for (i, ray) in camera_rays(&c2w, &k, PIXEL_CENTRE).iter().enumerate() {
        let ray = ray.unwrap();
        let d = ray.direction;
        let cam = w2c.rotation() * Vector3::new(f64::from(d[0]), f64::from(d[1]), f64::from(d[2]));
        // OpenGL camera frame -> OpenCV normalised coordinates.
        let (x, y) = (cam.x / -cam.z, -cam.y / -cam.z);
        let (xd, yd) = k.distort(x, y);
        let (u, v) = (xd * k.fx + k.cx, yd * k.fy + k.cy);
        let (px, py) = ((i % 80) as f64 + 0.5, (i / 80) as f64 + 0.5);
        assert!(
            (u - px).abs() < 1e-3 && (v - py).abs() < 1e-3,
            "pixel ({px}, {py}) -> ({u}, {v})"
        );
    }
}

/// The raw-noise regulariser changes the result, reproducibly for a seed.
#[test]
fn raw_noise_is_seeded() {
    let s = setup();
    let coarse = Field {
        mlp: &s.coarse,
        position_encoding: &s.pos,
        direction_encoding: Some(&s.dir),
        appearance: None,
    };
    let noisy = RenderConfig {
        raw_noise_std: 1.0,
        fine_samples: 0,
        ..config()
    };
    let a = render_rays(&coarse, None, &s.rays, &noisy, 5).unwrap();
    let b = render_rays(&coarse, None, &s.rays, &noisy, 5).unwrap();
    let clean = render_rays(
        &coarse,
        None,
        &s.rays,
        &RenderConfig {
            raw_noise_std: 0.0,
            ..noisy.clone()
        },
        5,
    )
    .unwrap();
    assert_eq!(a, b);
    assert_ne!(a, clean);
    assert!(
        a.iter()
            .all(|r| r.fine.is_none() && r.coarse.rgb.iter().all(|v| v.is_finite()))
    );
}
