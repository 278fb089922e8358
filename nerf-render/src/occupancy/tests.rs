use super::contraction::*;
use super::grid::*;
use super::march::*;
use super::*;
use crate::Ray;
use nerf_gradcheck::{Tolerance, central};
use nerf_pose::Intrinsics;
use nerf_pose::pose_spherical;
use rand::Rng;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

#[test]
fn box_intervals() {
    let b = Aabb {
        min: [-1.0; 3],
        max: [1.0; 3],
    };
    let ray = Ray {
        origin: [0.0, 0.0, -5.0],
        direction: [0.0, 0.0, 2.0],
    };
    assert_eq!(b.ray_interval(&ray), Some((2.0, 3.0)));
    let miss = Ray {
        origin: [3.0, 0.0, -5.0],
        direction: [0.0, 0.0, 1.0],
    };
    assert_eq!(b.ray_interval(&miss), None);
}

#[test]
fn bounds_of_inward_cameras_hold_the_centre_and_not_the_cameras() {
    let k = Intrinsics::pinhole(50.0, 50.0, 25.0, 25.0, 50, 50);
    let cameras: Vec<_> = (0..24)
        .map(|i| (pose_spherical(15.0 * f64::from(i), -30.0, 4.0), k))
        .collect();
    let b = scene_bounds(&cameras, 2.0, 6.0, 0.5).unwrap();
    for i in 0..3 {
        assert!(b.min[i] < -0.5 && b.max[i] > 0.5, "{b:?}");
        assert!(b.max[i] - b.min[i] < 6.0, "{b:?}");
    }
    assert!(scene_bounds(&[], 2.0, 6.0, 0.5).is_err());
}

#[test]
fn marching_skips_empty_cells_and_updates_decay() {
    let aabb = Aabb {
        min: [-1.0; 3],
        max: [1.0; 3],
    };
    let mut grid = OccupancyGrid::new(aabb, 4, 1.0).unwrap();
    // Only cells with x >= 0.5 dense.
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let pts = grid.sample_points(&mut rng);
    let dens: Vec<f32> = pts
        .iter()
        .map(|p| if p[0] >= 0.5 { 10.0 } else { 0.0 })
        .collect();
    let frac = grid.update(&dens, 0.95).unwrap();
    assert!((frac - 0.25).abs() < 1e-6, "{frac}");
    let mut marcher = Marcher::new(grid.clone(), 0.01, 10_000).unwrap();
    let ray = Ray {
        origin: [-3.0, 0.1, 0.1],
        direction: [2.0, 0.0, 0.0],
    };
    let (t, dt) = marcher.samples(&ray, 0.1, 10.0, None);
    assert!(dt.iter().all(|dt| (dt - 0.005).abs() < 1e-7));
    assert_eq!(dt.len(), t.len());
    assert!(
        t.iter().all(|&t| ray.at(t)[0] >= 0.5 - 1e-5),
        "{:?}",
        &t[..3]
    );
    assert_eq!(t.len(), 50);
    marcher.set_dense(true);
    assert_eq!(marcher.samples(&ray, 0.1, 10.0, None).0.len(), 200);
    // Decay: with zero density the estimate falls and the cells empty out.
    let zeros = vec![0.0; 64];
    for _ in 0..100 {
        grid.update(&zeros, 0.9).unwrap();
    }
    assert!(grid.density.iter().all(|&d| d < 1.0));
    assert!(grid.update(&[0.0; 3], 0.9).is_err());
}

#[test]
fn a_grid_over_64_cubed_is_updated_in_slices_that_cover_it_once() {
    let aabb = Aabb::new([-1.0; 3], [1.0; 3]).unwrap();
    // Up to 64^3 one slice: the whole-grid update, to the bit.
    let whole = OccupancyGrid::new(aabb, 64, 0.01).unwrap();
    assert_eq!(whole.update_slices(), 1);
    let points = whole.sample_points(&mut ChaCha8Rng::seed_from_u64(4));
    assert_eq!(
        points,
        whole.sample_slice(7, &mut ChaCha8Rng::seed_from_u64(4))
    );
    let dens: Vec<f32> = points.iter().map(|p| p[0].max(0.0) * 0.1).collect();
    let (mut a, mut b) = (whole.clone(), whole);
    a.update(&dens, 0.9).unwrap();
    b.update_slice(0, &dens, 0.9).unwrap();
    assert_eq!(a, b);
    // 96^3 needs four slices; together they hold every cell once.
    let mut grid = OccupancyGrid::new(aabb, 96, 0.01).unwrap();
    assert_eq!(grid.update_slices(), 4);
    assert_eq!(
        OccupancyGrid::new(aabb, 128, 0.01).unwrap().update_slices(),
        8
    );
    let mut seen = vec![0u8; 96usize.pow(3)];
    for slice in 0..4 {
        assert!(grid.slice_cells(slice).len() <= MAX_UPDATE_CELLS);
        grid.slice_cells(slice).for_each(|c| seen[c] += 1);
    }
    assert!(seen.iter().all(|&n| n == 1));
    assert!(grid.slice_cells(5).eq(grid.slice_cells(1)));
    // Each point lies in its cell; an update changes its slice's cells only, and the
    // cells no update has reached stay occupied.
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let points = grid.sample_slice(1, &mut rng);
    let side = 2.0 / 96.0;
    for (c, p) in grid.slice_cells(1).zip(&points) {
        let k = [c % 96, (c / 96) % 96, c / (96 * 96)];
        for i in 0..3 {
            let lo = -1.0 + k[i] as f32 * side;
            assert!(
                p[i] >= lo - 1e-6 && p[i] <= lo + side + 1e-6,
                "cell {c}: {p:?}"
            );
        }
    }
    let before = grid.clone();
    let zeros = vec![0.0; points.len()];
    let frac = grid.update_slice(1, &zeros, 0.9).unwrap();
    assert!((frac - 0.75).abs() < 1e-3, "{frac}");
    for c in 0..seen.len() {
        let in_slice = c % 4 == 1;
        assert_eq!(grid.density()[c] == 0.0, in_slice, "cell {c}");
        assert_eq!(grid.occupied()[c], !in_slice, "cell {c}");
        if !in_slice {
            assert_eq!(grid.density()[c], before.density()[c]);
        }
    }
    assert!(grid.update_slice(2, &zeros[1..], 0.9).is_err());
    let mut nan = zeros;
    nan[3] = f32::NAN;
    assert!(grid.update_slice(1, &nan, 0.9).is_err());
}

#[test]
fn ndc_grids_hold_density_per_foreground_length_and_boxes_the_density() {
    let fg = Aabb::new([-1.0; 3], [1.0; 3]).unwrap();
    let grid = OccupancyGrid::new(CONTRACTED_CUBE, 4, 0.01).unwrap();
    let points = grid.sample_points(&mut ChaCha8Rng::seed_from_u64(3));
    // 0.002 everywhere but 0.03 in the 16 cells of the nearest layer.
    let raw: Vec<f32> = points
        .iter()
        .map(|q| if q[2] < -1.0 { 0.03 } else { 0.002 })
        .collect();
    let mut ndc = Marcher::contracted(grid.clone(), perspective(), 0.01, 0.02, 64).unwrap();
    assert!(
        ndc.update_grid(None, &points[1..], raw.clone(), 0.5)
            .is_err()
    );
    ndc.update_grid(Some(0), &points, raw.clone(), 0.5).unwrap();
    // Depth z / near = 4 / (2 - q_z): a step there covers (z / near)^2 times its length
    // at the near plane. The mean is far above the threshold, so the cut is 0.01.
    for (i, q) in points.iter().enumerate() {
        let per_length = raw[i] * (4.0 / (2.0 - q[2])).powi(2);
        assert_eq!(ndc.grid().occupied()[i], per_length > 0.01, "{q:?}");
    }
    // At the lower density the second layer (stretch under 4) is empty, the last layer
    // (over 7) occupied.
    for (q, &o) in points.iter().zip(ndc.grid().occupied()) {
        assert!(!(-1.0..0.0).contains(&q[2]) || !o, "{q:?}");
        assert!(q[2] < 1.0 || o, "{q:?}");
    }
    // The box contraction compares the density itself: only the nearest layer.
    let mut boxed = Marcher::contracted(grid, Contraction::new(fg), 0.01, 0.02, 64).unwrap();
    boxed.update_grid(None, &points, raw, 0.5).unwrap();
    for (q, &o) in points.iter().zip(boxed.grid().occupied()) {
        assert_eq!(o, q[2] < -1.0, "{q:?}");
    }
}

#[test]
fn constructors_refuse_what_would_loop_or_allocate_without_bound() {
    let aabb = Aabb::new([-1.0; 3], [1.0; 3]).unwrap();
    assert!(OccupancyGrid::new(aabb, 0, 1.0).is_err());
    assert!(OccupancyGrid::new(aabb, MAX_OCCUPANCY_RESOLUTION + 1, 1.0).is_err());
    assert!(OccupancyGrid::new(aabb, 2, f32::NAN).is_err());
    assert!(Aabb::new([0.0; 3], [0.0, 1.0, 1.0]).is_err());
    assert!(Aabb::new([f32::NEG_INFINITY; 3], [1.0; 3]).is_err());
    let grid = OccupancyGrid::new(aabb, 2, 1.0).unwrap();
    for step in [0.0, -1.0, f32::NAN, f32::INFINITY, 1e-9] {
        assert!(Marcher::new(grid.clone(), step, 16).is_err(), "{step}");
    }
    assert!(Marcher::new(grid.clone(), 0.1, 0).is_err());
    assert!(
        grid.clone()
            .with_state(vec![0.0; 7], vec![true; 8])
            .is_err()
    );
    // A camera so far away that `t += dt` cannot move `t` in f32: still terminates.
    let m = Marcher::new(grid, 1e-4 * 3f32.sqrt(), 16).unwrap();
    let far = Ray {
        origin: [-1e7, 0.0, 0.0],
        direction: [1.0, 0.0, 0.0],
    };
    let (t, _) = m.samples(&far, 0.0, 2e7, None);
    assert!(t.len() <= 16);
}

#[test]
fn contraction_keeps_the_foreground_and_squeezes_infinity_into_the_cube() {
    let fg = Aabb::new([-1.0, -2.0, 0.0], [1.0, 2.0, 4.0]).unwrap();
    let c = Contraction::new(fg);
    assert_eq!(c.foreground(), fg);
    // Inside: the box's own coordinates in [-1, 1].
    assert_eq!(c.contract([0.5, 1.0, 2.0]), [0.5, 0.5, 0.0]);
    assert_eq!(c.contract([1.0, 2.0, 4.0]), [1.0, 1.0, 1.0]);
    // Outside: continuous at the surface, monotone, below 2 even very far away.
    let along = |s: f32| c.contract([s, 0.0, 2.0])[0];
    assert!((along(1.0 + 1e-4) - 1.0).abs() < 1e-3);
    let mut last = 1.0;
    for s in [1.5, 3.0, 10.0, 1e3, 1e6, 1e30] {
        let v = along(s);
        assert!(v > last && v < 2.0 + 1e-6, "{s}: {v}");
        last = v;
    }
    assert!((along(3.0) - (2.0 - 1.0 / 3.0)).abs() < 1e-6);
    assert!((c.stretch([10.0, 0.0, 2.0]) - 100.0).abs() < 1e-3);
    assert_eq!(c.stretch([0.0, 0.0, 2.0]), 1.0);
    stretch_of_contracted_is_the_stretch(
        &c,
        &[[0.5, 1.0, 2.0], [10.0, 0.0, 2.0], [-3.0, 7.0, 40.0]],
    );
}

/// `stretch_of_contracted(contract(p))` is `stretch(p)` at each of `points`.
fn stretch_of_contracted_is_the_stretch(c: &Contraction, points: &[[f32; 3]]) {
    for &p in points {
        let (q, stretch) = c.contract_and_stretch(p);
        let back = c.stretch_of_contracted(q);
        assert!(
            (back - stretch).abs() <= 1e-3 * stretch,
            "{p:?}: {back} against {stretch}"
        );
    }
}

/// The contraction's backward against central differences, inside the box and out
/// along each axis.
#[test]
fn contraction_backward_matches_finite_differences() {
    let c = Contraction::new(Aabb::new([-1.0, 0.0, 1.0], [1.0, 2.0, 5.0]).unwrap());
    let g = [0.3_f32, -0.7, 0.5];
    let loss = |p: [f32; 3]| -> f64 {
        let q = c.contract(p);
        (0..3).map(|i| f64::from(q[i]) * f64::from(g[i])).sum()
    };
    for p in [
        [0.2, 1.1, 3.0],
        [4.0, 1.5, 2.0],
        [-0.3, -6.0, 3.5],
        [0.5, 1.0, 40.0],
        [-9.0, 7.0, -11.0],
    ] {
        let analytic = c.backward(p, g);
        for k in 0..3 {
            let h = f64::from(1e-2_f32 * p[k].abs().max(1.0));
            let numeric = central(h, |delta| {
                let mut a = p;
                a[k] += delta as f32;
                loss(a)
            });
            assert!(
                Tolerance::new(2e-3, 2e-3).accepts(numeric, f64::from(analytic[k])),
                "{p:?} axis {k}: {numeric} vs {}",
                analytic[k]
            );
        }
    }
}

/// A reference camera at (1, 2, 3) looking along world +x (OpenGL: -z is forward), with
/// focal lengths over half sizes 1.5 and 2.
fn perspective() -> Contraction {
    // Columns: camera x = world -y, camera y = world z, camera z = world -x.
    let c2w = [[0.0, 0.0, -1.0], [-1.0, 0.0, 0.0], [0.0, 1.0, 0.0]];
    Contraction::perspective(c2w, [1.0, 2.0, 3.0], [1.5, 2.0], 0.5).unwrap()
}

/// The perspective map: the near plane's centre at the cube's front, depth to infinity
/// towards its back, evenly in disparity, the frustum's edge at `2 / m`, points behind
/// the near plane outside, and its stretch and foreground.
#[test]
fn perspective_contraction_is_ndc() {
    let c = perspective();
    let at = |depth: f32, right: f32, up: f32| [1.0 + depth, 2.0 - right, 3.0 + up];
    let q = c.contract(at(0.5, 0.0, 0.0));
    assert!(
        q.iter()
            .zip([0.0, 0.0, -2.0])
            .all(|(a, b)| (a - b).abs() < 1e-6),
        "{q:?}"
    );
    assert!((c.contract(at(1e6, 0.0, 0.0))[2] - 2.0).abs() < 1e-5);
    // Disparity halfway (depth 2 near) is the cube's middle.
    assert!(c.contract(at(1.0, 0.0, 0.0))[2].abs() < 1e-6);
    // The frustum's right edge (x / z = 1 / 1.5) and top edge (y / z = 1 / 2).
    let q = c.contract(at(3.0, 2.0, 1.5));
    assert!((q[0] - 2.0 / PERSPECTIVE_MARGIN).abs() < 1e-5, "{q:?}");
    assert!((q[1] - 2.0 / PERSPECTIVE_MARGIN).abs() < 1e-5, "{q:?}");
    for behind in [at(0.2, 0.0, 0.0), at(-3.0, 0.0, 0.0), [f32::NAN; 3]] {
        assert!(!CONTRACTED_CUBE.contains(c.contract(behind)), "{behind:?}");
    }
    assert_eq!(c.stretch(at(0.5, 0.0, 0.0)), 1.0);
    assert!((c.stretch(at(2.0, 0.3, 0.0)) - 16.0).abs() < 1e-4);
    stretch_of_contracted_is_the_stretch(
        &c,
        &[at(0.5, 0.0, 0.0), at(2.0, 0.3, 0.0), at(40.0, -9.0, 5.0)],
    );
    let f = c.foreground();
    assert!(f.contains(at(1.0, 0.0, 0.0)) && !f.contains(at(3.0, 0.0, 0.0)));
    assert!(Contraction::perspective([[1.0, 0.0, 0.0]; 3], [0.0; 3], [1.0, 0.0], 1.0).is_err());
}

/// The perspective map's backward against central differences.
#[test]
fn perspective_backward_matches_finite_differences() {
    let c = perspective();
    let g = [0.3_f32, -0.7, 0.5];
    let loss = |p: [f32; 3]| -> f64 {
        let q = c.contract(p);
        (0..3).map(|i| f64::from(q[i]) * f64::from(g[i])).sum()
    };
    for p in [[1.7, 2.1, 3.2], [4.0, 0.5, 2.0], [11.0, 5.0, -1.0]] {
        let analytic = c.backward(p, g);
        let analytic: Vec<f64> = analytic.iter().map(|&a| f64::from(a)).collect();
        let moved = |k: usize, delta: f64| {
            let mut a = p;
            a[k] += delta as f32;
            loss(a)
        };
        let h = f64::from(1e-3_f32);
        nerf_gradcheck::check(&analytic, h, Tolerance::new(2e-3, 2e-3), moved)
            .unwrap_or_else(|e| panic!("{p:?}: {e}"));
    }
    assert_eq!(c.backward([0.0, 2.0, 3.0], g), [0.0; 3]);
}

#[test]
fn contracted_marching_reaches_far_with_growing_bounded_steps() {
    let fg = Aabb::new([-1.0; 3], [1.0; 3]).unwrap();
    let grid = OccupancyGrid::new(CONTRACTED_CUBE, 16, 1.0).unwrap();
    assert!(Marcher::contracted(grid.clone(), Contraction::new(fg), 0.01, 0.0, 64).is_err());
    assert!(Marcher::contracted(grid.clone(), Contraction::new(fg), 0.0, 0.01, 64).is_err());
    let boxed = OccupancyGrid::new(fg, 16, 1.0).unwrap();
    assert!(Marcher::contracted(boxed, Contraction::new(fg), 0.01, 0.01, 64).is_err());
    let m = Marcher::contracted(grid, Contraction::new(fg), 0.01, 0.02, MAX_MARCH_SAMPLES).unwrap();
    let ray = Ray {
        origin: [0.0, 0.0, 3.0],
        direction: [0.0, 0.0, -2.0],
    };
    let (t, dt) = m.samples(&ray, 0.05, 1e4, None);
    assert_eq!(t.len(), dt.len());
    assert!(t.len() > 50 && t.len() < 1_000, "{}", t.len());
    assert!(t.windows(2).all(|w| w[1] > w[0]));
    // Every interval at least the step and at least cone x distance (t units: / |d|).
    for (&t, &dt) in t.iter().zip(&dt) {
        assert!(dt * 2.0 >= 0.01 * 0.999, "{dt}");
        assert!(
            dt * 2.0 >= 0.02 * t * 2.0 * 0.999 || dt * 2.0 >= 0.01,
            "{t} {dt}"
        );
    }
    // The last samples lie near the cube's surface: far away in the world.
    let last = ray.at(*t.last().unwrap());
    let q = Contraction::new(fg).contract(last);
    assert!(q[2].abs() > 1.9, "reaches far: {last:?} -> {q:?}");
    // Consecutive samples are spaced by their intervals: no gap, no overlap.
    for i in 1..t.len() {
        assert!((t[i] - t[i - 1] - dt[i - 1]).abs() <= 1e-3 * t[i], "{i}");
    }
    // Outside the foreground every step is its foreground length (cone x distance, at
    // least the step 0.01, at most a cell: 4 / 16 of the half side 1) times the stretch at
    // its sample: so a density times `stretch_of_contracted` is what a step sees, the
    // occupancy grid's measure in contracted space.
    let c = Contraction::new(fg);
    let mut far = 0;
    for (&t, &dt) in t.iter().zip(&dt) {
        let q = c.contract(ray.at(t));
        if q.iter().fold(0.0_f32, |m, v| m.max(v.abs())) > 1.2 {
            let foreground_length = dt * 2.0 / c.stretch_of_contracted(q);
            let expected = (0.02 * t * 2.0).clamp(0.01, 0.25);
            assert!(
                (foreground_length - expected).abs() < 1e-3 * expected,
                "{t}: {foreground_length} against {expected}"
            );
            far += 1;
        }
    }
    assert!(far > 10, "{far}");
}

/// Marching a few samples at a time (inference) gives exactly the samples of one whole
/// march, in a box and in contracted space, with a partly occupied grid.
#[test]
fn marching_in_rounds_equals_one_march() {
    let fg = Aabb::new([-1.0; 3], [1.0; 3]).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(4);
    let mut half = |aabb: Aabb| {
        let mut grid = OccupancyGrid::new(aabb, 8, 1.0).unwrap();
        let pts = grid.sample_points(&mut rng);
        let dens: Vec<f32> = pts
            .iter()
            .map(|p| if p[0] + p[1] > 0.0 { 5.0 } else { 0.0 })
            .collect();
        grid.update(&dens, 0.95).unwrap();
        grid
    };
    let boxed = Marcher::new(half(fg), 0.01, 300).unwrap();
    let contracted =
        Marcher::contracted(half(CONTRACTED_CUBE), Contraction::new(fg), 0.01, 0.02, 300).unwrap();
    for m in [&boxed, &contracted] {
        let mut sampled = 0;
        for i in 0..20 {
            let a = f32::from(i as u8) * 0.3;
            let ray = Ray {
                origin: [3.0 * a.cos(), 3.0 * a.sin(), 0.3],
                direction: [-a.cos() + 0.1, -a.sin(), -0.05],
            };
            let whole = m.samples(&ray, 0.1, 50.0, None);
            let mut state = m.start(&ray, 0.1, 50.0, None);
            let (mut t, mut dt) = (Vec::new(), Vec::new());
            while !state.done() {
                m.advance(&ray, &mut state, 7, &mut t, &mut dt);
            }
            assert_eq!((t, dt), whole, "ray {i}");
            sampled += usize::from(whole.0.len() > 7);
        }
        assert!(
            sampled >= 10,
            "only {sampled} of 20 rays take more than one round"
        );
    }
}

/// The march as it was before empty cells were skipped: every step's cell tested.
fn march_testing_every_step(m: &Marcher, ray: &Ray, mut state: MarchState) -> (Vec<f32>, Vec<f32>) {
    assert!(m.contraction.is_none());
    let (mut t, mut dts) = (Vec::new(), Vec::new());
    while state.steps_left > 0 {
        state.steps_left -= 1;
        if state.t >= state.end || state.t.is_nan() || state.given >= m.max_samples {
            break;
        }
        let occupied = m
            .grid
            .cell_of(ray.at(state.t))
            .is_some_and(|c| m.grid.occupied[c]);
        if m.dense || occupied {
            t.push(state.t);
            dts.push(state.dt);
            state.given += 1;
        }
        state.t += state.dt;
    }
    (t, dts)
}

/// A grid over `[lo, hi]^3` of `r` cells a side with the cells `occupied` picks.
fn grid_with(lo: f32, hi: f32, r: usize, occupied: impl Fn(usize) -> bool) -> OccupancyGrid {
    let aabb = Aabb::new([lo, lo * 0.5, lo * 2.0], [hi, hi * 1.5, hi * 0.25]).unwrap();
    let density: Vec<f32> = (0..r.pow(3))
        .map(|c| if occupied(c) { 10.0 } else { 0.0 })
        .collect();
    let mut grid = OccupancyGrid::new(aabb, r, 1.0).unwrap();
    grid.update(&density, 0.5).unwrap();
    grid
}

proptest::proptest! {
    #![proptest_config(proptest::prelude::ProptestConfig::with_cases(200))]

    /// Skipping empty cells and blocks gives exactly the samples of testing every step, for grids
    /// of random occupancy in a random part, cameras near and far, axis-aligned rays included, in
    /// rounds or at once.
    #[test]
    fn skipping_empty_cells_changes_no_sample(
        seed in 0u64..1_000_000,
        r in 1usize..40,
        fill in 0.0f64..0.6,
        distance in proptest::sample::select(vec![1.5f32, 4.0, 60.0, 3.0e4]),
        step in proptest::sample::select(vec![1e-3f32, 7e-3, 0.05, 0.4]),
        axis in 0usize..4,
        round in 1usize..40,
    ) {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let (lo, hi) = (-1.0 - rng.random::<f32>(), 0.5 + rng.random::<f32>());
        // Occupied cells only inside a random sub-box, so that whole blocks are empty.
        let corner: [usize; 3] = std::array::from_fn(|_| rng.random_range(0..r));
        let size: [usize; 3] = std::array::from_fn(|_| rng.random_range(1..=r));
        let keep: Vec<bool> = (0..r.pow(3))
            .map(|c| {
                let k = [c % r, (c / r) % r, c / (r * r)];
                let inside = (0..3).all(|i| (corner[i]..corner[i] + size[i]).contains(&k[i]));
                inside && rng.random::<f64>() < fill
            })
            .collect();
        let grid = grid_with(lo, hi, r, |c| keep[c]);
        let m = Marcher::new(grid, step, MAX_MARCH_SAMPLES).unwrap();
        let mut dir: [f32; 3] = std::array::from_fn(|_| rng.random::<f32>() - 0.5);
        if axis < 3 {
            // Along one axis exactly, or with the other components tiny.
            for (i, d) in dir.iter_mut().enumerate() {
                if i != axis {
                    *d = if seed % 2 == 0 { 0.0 } else { *d * 1e-7 };
                }
            }
        }
        let aim: [f32; 3] = std::array::from_fn(|_| 0.6 * (rng.random::<f32>() - 0.5));
        let ray = Ray {
            origin: std::array::from_fn(|i| aim[i] - distance * dir[i]),
            direction: dir,
        };
        let jitter = ChaCha8Rng::seed_from_u64(seed + 1);
        let start = m.start(&ray, 0.0, 2.0 * distance + 10.0, Some(&mut jitter.clone()));
        let reference = march_testing_every_step(&m, &ray, start);
        let mut state = start;
        let (mut t, mut dt) = (Vec::new(), Vec::new());
        while !state.done() {
            m.advance(&ray, &mut state, round, &mut t, &mut dt);
        }
        proptest::prop_assert_eq!(&(t, dt), &reference);
        let whole = m.samples(&ray, 0.0, 2.0 * distance + 10.0, Some(&mut jitter.clone()));
        proptest::prop_assert_eq!(whole, reference);
    }

    /// Every depth of a cell's certain interval lies in that cell, by `cell_of`.
    #[test]
    fn certain_intervals_hold_only_their_cell(
        seed in 0u64..1_000_000,
        r in 1usize..70,
        distance in proptest::sample::select(vec![1.0f32, 5.0, 300.0, 1.0e5]),
    ) {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let grid = grid_with(-1.0, 1.0, r, |_| false);
        let dir: [f32; 3] = std::array::from_fn(|_| rng.random::<f32>() - 0.5);
        let ray = Ray {
            origin: std::array::from_fn(|i| -distance * dir[i]),
            direction: dir,
        };
        let Some((t0, t1)) = grid.aabb.ray_interval(&ray) else { return Ok(()) };
        let mut certain = 0.0;
        for k in 0..200 {
            let t = t0 + (t1 - t0) * (k as f32 + 0.5) / 200.0;
            let Some(cell) = grid.cell_of(ray.at(t)) else { continue };
            let (lo, hi) = grid.certain_interval(&ray, cell);
            proptest::prop_assert!(lo <= hi || hi < lo, "NaN bounds");
            if lo < hi {
                certain += f64::from(hi - lo);
                // The ends and points between: all in `cell`.
                for u in [0.0f32, 1e-3, 0.25, 0.5, 0.75, 0.999, 1.0] {
                    let s = (lo + u * (hi - lo)).min(hi.next_down().max(lo));
                    proptest::prop_assert_eq!(grid.cell_of(ray.at(s)), Some(cell), "t {} in [{}, {})", s, lo, hi);
                }
            }
        }
        // Near cameras: the certain intervals are most of the box's span.
        if distance <= 5.0 {
            proptest::prop_assert!(certain > 0.0);
        }
    }
}
