//! The presets: `tiny` (the "NeRF from Nothing" tutorial's), `fast` (what a scene requires, on a
//! CPU) and `paper` (the original NeRF); `nerf bench` measures their trade of speed for accuracy.

use nerf_render::DensityActivation;

use super::default_depth_rays;
use crate::{
    ComputeSettings, DirectionKind, EncodingSettings, ForwardMap, NetworkSettings,
    OccupancySettings, OptimizerSettings, PositionKind, Preset, RandomBackground, SamplingSettings,
    SceneChoice, ScheduleSettings, TrainConfig,
};

impl TrainConfig {
    /// The "NeRF from Nothing" tutorial's defaults: 2 x 128 networks with view
    /// directions, L = 10 / 4, 64 + 64 samples, centre crop for the first steps and a
    /// restart when held-out PSNR is still below 10 dB after 100 steps; with 1024 rays per
    /// step (more steps per minute on a CPU) and a learning rate of 5e-3 decaying tenfold
    /// per 5000 steps (faster progress in minutes than the original's 5e-4).
    pub fn tiny() -> Self {
        Self {
            preset: Preset::Tiny,
            network: NetworkSettings {
                width: 128,
                depth: 2,
                skips: vec![],
                colour_width: 64,
                colour_depth: 1,
                view_directions: true,
                density: DensityActivation::Relu,
                appearance: 0,
            },
            encoding: EncodingSettings {
                position: PositionKind::Frequency,
                position_frequencies: 10,
                direction: DirectionKind::Frequency,
                direction_frequencies: 4,
                include_input: true,
                hash_levels: 16,
                hash_features: 2,
                hash_log2_table_size: 17,
                hash_base_resolution: 16,
                hash_finest_resolution: 512,
                sh_degree: 4,
            },
            sampling: SamplingSettings {
                coarse_samples: 64,
                fine_samples: 64,
                perturb: true,
                raw_noise_std: 0.0,
                near: 0.0,
                far: 0.0,
                bounds_fraction: 0.5,
                scene: SceneChoice::Auto,
                distortion: 0.01,
                depth_loss: 0.0,
                depth_rays: default_depth_rays(),
                random_background: RandomBackground::Auto,
                // NDC suits forward-facing captures better than the box.
                forward_map: ForwardMap::Ndc,
                pixel_jitter: false,
            },
            occupancy: OccupancySettings {
                enabled: false,
                resolution: 64,
                every: 16,
                decay: 0.95,
                march_steps: 0,
                max_samples: 512,
                // Coarser steps far away: faster, and no worse on unbounded captures.
                cone: 1.0 / 64.0,
                warmup: false,
                stop_transmittance: 0.0,
                min_alpha: 0.0,
            },
            optimizer: OptimizerSettings {
                rays_per_step: 1024,
                learning_rate: 5e-3,
                lr_decay_rate: 0.1,
                lr_decay_steps: 5000.0,
                cooldown: 0.0,
                adam_beta2: 0.999,
                adam_epsilon: 1e-7,
                pose_learning_rate: 0.0,
            },
            schedule: ScheduleSettings {
                seed: 0,
                steps: 0,
                minutes: 10.0,
                downscale: 1,
                log_every: 10,
                eval_every: 250,
                eval_views: 2,
                checkpoint_every: 500,
                centre_crop_steps: 50,
                centre_crop_fraction: 0.5,
                restart_check_step: 100,
                restart_min_psnr: 10.0,
                max_restarts: 5,
            },
            compute: ComputeSettings {
                lanes: 0,
                chunk_rays: 256,
            },
        }
    }

    /// What the scene requires, on a CPU: instant-ngp's hash grid (16 levels x 2 features,
    /// from resolution 16 to one sized by the cameras for an object: two cells per training
    /// pixel across the box, 512 to 4096, with 2^17 to 2^20 entries per level; 512 and 2^17
    /// for contracted scenes) over a box from the cameras, a one-layer 64-wide
    /// density network and a colour branch of 64-wide layers (two for an object, one for
    /// photos) on degree-4 spherical harmonics, rays marched through a 64^3 occupancy grid at
    /// a step of one pixel's footprint, no fine network, 2048 rays per step at a learning
    /// rate of 1e-2 (instant-ngp's).
    pub fn fast() -> Self {
        let mut c = Self::tiny();
        c.preset = Preset::Fast;
        c.network.width = 64;
        c.network.depth = 1;
        c.network.density = DensityActivation::Softplus;
        c.sampling.fine_samples = 0;
        c.optimizer.rays_per_step = 2048;
        c.optimizer.learning_rate = 1e-2;
        c.optimizer.lr_decay_steps = 10_000.0;
        // instant-ngp's second-moment decay.
        c.optimizer.adam_beta2 = 0.99;
        // The last quarter of the budget cools the learning rate down tenfold.
        c.optimizer.cooldown = 0.25;
        // instant-ngp's compaction: a marched ray stops where it turns opaque, and samples
        // all but empty in front of the surface leave the training pass.
        c.occupancy.stop_transmittance = 1e-4;
        c.occupancy.min_alpha = 1e-4;
        // By the scene's kind: two colour layers for an object, one for photos
        // (`colour_layers`).
        c.network.colour_depth = 0;
        c.schedule.eval_every = 100;
        c.schedule.centre_crop_steps = 0;
        c.schedule.restart_check_step = 0;
        c.encoding.position = PositionKind::Hash;
        // From the cameras: as fine as the images resolve the scene (see
        // `grid_from_cameras`).
        c.encoding.hash_finest_resolution = 0;
        c.encoding.hash_log2_table_size = 0;
        c.encoding.direction = DirectionKind::Sh;
        c.occupancy.enabled = true;
        c.network.appearance = 16;
        c
    }

    /// The original NeRF: 8 x 256 with a skip after layer 4, view directions, 64 + 128
    /// samples, 1024 rays per step, raw density noise 1, centre crop for 500 steps.
    pub fn paper() -> Self {
        let mut c = Self::tiny();
        c.preset = Preset::Paper;
        c.network.width = 256;
        c.network.depth = 8;
        c.network.skips = vec![4];
        c.network.colour_width = 128;
        c.sampling.coarse_samples = 64;
        c.sampling.fine_samples = 128;
        c.sampling.raw_noise_std = 1.0;
        c.schedule.centre_crop_steps = 500;
        c.schedule.eval_every = 100;
        c.schedule.checkpoint_every = 100;
        c.schedule.restart_check_step = 0;
        c.optimizer.learning_rate = 5e-4;
        c.optimizer.lr_decay_steps = 250_000.0;
        c
    }
}
