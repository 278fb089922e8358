//! The training step's unit tests.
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
