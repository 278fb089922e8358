//! Training configurations: the three presets, a documented TOML file (`RUN/config.toml`)
//! in sections, and overrides by `section.key=value` or by the key alone.
//!
//! Precedence, lowest first: the preset, a file ([`TrainConfig::merge_file`]), then each
//! [`TrainConfig::set`]. Keys of the flat files nerf-rs wrote before sections (`width`,
//! `occupancy_grid`, ...) are accepted everywhere a key is, so old `--set` lines, config
//! files and checkpoints keep working. Each section is declared once ([`settings!`]): its
//! struct, and the documentation `config.toml` and the parser use ([`FIELDS`]).

use nerf_render::DensityActivation;
use serde::{Deserialize, Serialize};

use crate::{SceneChoice, TrainError};

mod fields;
mod layers;
mod presets;
mod validate;

use fields::settings;
pub use fields::{FIELDS, Field, RESUMABLE};
pub use validate::{CheckedConfig, ConfigError};

/// A complete starting configuration.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[cfg_attr(feature = "clap", derive(clap::ValueEnum))]
#[serde(rename_all = "lowercase")]
pub enum Preset {
    /// Hash grid + occupancy grid, rays marched at one pixel's footprint: the best held-out
    /// PSNR at every measured budget on a CPU.
    #[default]
    Fast,
    /// The "NeRF from Nothing" tutorial's 2x128 networks with positional encoding, 64 + 64 samples
    /// per ray.
    Tiny,
    /// The original NeRF: two 8x256 networks with a skip, 64 + 128 samples (slow on a CPU).
    Paper,
}

impl Preset {
    /// Every preset.
    pub const ALL: [Preset; 3] = [Preset::Fast, Preset::Tiny, Preset::Paper];

    /// The preset's name, as written in files and on the command line.
    pub fn name(self) -> &'static str {
        match self {
            Preset::Fast => "fast",
            Preset::Tiny => "tiny",
            Preset::Paper => "paper",
        }
    }

    /// The preset by name.
    ///
    /// # Errors
    /// [`TrainError::Config`] for an unknown name.
    pub fn from_name(name: &str) -> Result<Self, TrainError> {
        Self::ALL
            .into_iter()
            .find(|p| p.name() == name)
            .ok_or_else(|| {
                TrainError::Config(format!(
                    "unknown preset {name:?}: the presets are tiny, fast, paper"
                ))
            })
    }

    /// The preset's configuration.
    pub fn config(self) -> TrainConfig {
        match self {
            Preset::Fast => TrainConfig::fast(),
            Preset::Tiny => TrainConfig::tiny(),
            Preset::Paper => TrainConfig::paper(),
        }
    }
}

impl std::fmt::Display for Preset {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// How sample positions are encoded.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum PositionKind {
    /// The original's sines and cosines.
    Frequency,
    /// instant-ngp's multiresolution hash grid over the scene box.
    Hash,
}

/// How view directions are encoded.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum DirectionKind {
    /// Sines and cosines of `direction_frequencies` octaves.
    Frequency,
    /// Real spherical harmonics of `sh_degree` bands.
    Sh,
}

settings! {
    /// The networks.
    "network" => pub struct NetworkSettings {
        /// Width of the trunk layers.
        width: usize = "width",
        /// Number of trunk layers.
        depth: usize = "depth",
        /// Trunk layers after which the encoded position is concatenated again.
        skips: Vec<usize> = "skips",
        /// Width of the colour branch's hidden layers.
        colour_width: usize = "colour_width",
        /// Number of the colour branch's hidden layers; 0: by the scene's kind
        /// ([`crate::colour_layers`]: two for an object, one for photos). Settings from before
        /// it: one.
        [serde(default = "one_colour_layer")]
        colour_depth: usize = "colour_depth",
        /// Whether colour depends on the view direction.
        view_directions: bool = "view_directions",
        /// Raw density to sigma: "relu", "softplus" or "exp" (capped at e^15).
        density: DensityActivation = "density",
        /// Length of the per-image appearance codes for photos (0: none; objects never).
        [serde(default)]
        appearance: usize = "appearance",
    }
}

settings! {
    /// The encodings.
    "encoding" => pub struct EncodingSettings {
        /// The position encoding.
        position: PositionKind = "position_encoding",
        /// Octaves of the frequency encoding of positions.
        position_frequencies: usize = "position_frequencies",
        /// The direction encoding.
        direction: DirectionKind = "direction_encoding",
        /// Octaves of the frequency encoding of directions.
        direction_frequencies: usize = "direction_frequencies",
        /// Whether frequency encodings keep the raw input.
        include_input: bool = "include_input",
        /// Hash grid levels L.
        hash_levels: usize = "hash_levels",
        /// Features per hash grid entry F.
        hash_features: usize = "hash_features",
        /// Hash table size per level, log2 (T); 0: from the finest resolution (2^17 at 512,
        /// twice as many per doubling).
        hash_log2_table_size: u32 = "hash_log2_table_size",
        /// Coarsest hash grid resolution.
        hash_base_resolution: u32 = "hash_base_resolution",
        /// Finest hash grid resolution; 0: from the cameras for an object (two cells per
        /// training pixel across the scene box, a power of two from 512 to 4096; 512 for
        /// contracted scenes). In NDC at least twice the
        /// images' larger side.
        hash_finest_resolution: u32 = "hash_finest_resolution",
        /// Bands of the spherical harmonics of view directions (1 to 4: 1, 4, 9 or 16
        /// values). Settings from before it: 4.
        [serde(default = "four_sh_bands")]
        sh_degree: usize = "sh_degree",
    }
}

settings! {
    /// Samples along rays.
    "sampling" => pub struct SamplingSettings {
        /// Stratified samples per ray.
        coarse_samples: usize = "coarse_samples",
        /// Hierarchical samples per ray; 0: no fine network.
        fine_samples: usize = "fine_samples",
        /// Jitter samples during training.
        perturb: bool = "perturb",
        /// Std of the noise added to raw density in training.
        raw_noise_std: f32 = "raw_noise_std",
        /// Near bound; 0 = from the dataset.
        near: f64 = "near",
        /// Far bound; 0 = from the dataset.
        far: f64 = "far",
        /// The scene box holds what at least this fraction of the training cameras see.
        bounds_fraction: f64 = "bounds_fraction",
        /// The kind of scene (auto: from the cameras).
        [serde(default)]
        scene: SceneChoice = "scene",
        /// Weight of the distortion loss in contracted scenes (0: off).
        [serde(default)]
        distortion: f32 = "distortion",
        /// Weight of sparse depth supervision from a COLMAP capture's points (0: off).
        [serde(default)]
        depth_loss: f32 = "depth_loss",
        /// With `depth_loss`: the fraction of each step's rays drawn through the pixels where
        /// the training images see a sparse point.
        [serde(default = "default_depth_rays")]
        depth_rays: f32 = "depth_rays",
        /// Which training rays composite their leftover light on a random colour (images with
        /// alpha: the target is composited on the same colour).
        [serde(default)]
        random_background: RandomBackground = "random_background",
        /// How a forward-facing scene's space is mapped into the grids' cube (the presets: NDC;
        /// settings from before it: the box).
        [serde(default)]
        forward_map: ForwardMap = "forward_map",
        /// Training rays pass through a uniformly random point of their pixel instead of its
        /// centre (instant-ngp's): a pixel's colour is the average over its area. Off in every
        /// preset: it cost lego 1.8 dB at 200x200 in 10 minutes
        /// (docs/capacity-benchmarks/lego200-10min-pixel_jitter.md).
        [serde(default)]
        pixel_jitter: bool = "pixel_jitter",
    }
}

pub(super) fn one_colour_layer() -> usize {
    1
}

pub(super) fn four_sh_bands() -> usize {
    4
}

pub(super) fn default_depth_rays() -> f32 {
    0.125
}

/// Which training rays composite their leftover light on a random colour instead of the
/// fixed background. Written `auto`, `on` or `off`; `true` and `false` (settings from when it
/// was a switch for photos) read as `on` and `off`.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum RandomBackground {
    /// Every ray on the fixed background (settings from before the setting get it).
    #[default]
    Off,
    /// Images with alpha, for a marched model (`fast`), only (the presets' choice): empty
    /// space must then be empty, not white, which also leaves fewer samples per ray. Photos
    /// keep the fixed background, and so do the original network's samples: their last
    /// interval reaches infinity, so a background shows only where every density is exactly 0.
    Auto,
    /// Photos too: a pixel can only be matched by opaque content.
    On,
}

impl RandomBackground {
    /// Whether training on `data` draws random backgrounds (`marching`: the model marches an
    /// occupancy grid); never for images with alpha that the dataset does not hold (their
    /// targets could not follow).
    pub fn applies_to(self, data: &nerf_data::Dataset, marching: bool) -> bool {
        let alpha = data.transparent && !data.alphas.is_empty();
        match self {
            Self::Off => false,
            Self::Auto => alpha && marching,
            Self::On => alpha || !data.transparent,
        }
    }
}

impl<'de> Deserialize<'de> for RandomBackground {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        struct Visitor;
        impl serde::de::Visitor<'_> for Visitor {
            type Value = RandomBackground;
            fn expecting(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
                f.write_str("\"auto\", \"on\" or \"off\" (or true / false)")
            }
            fn visit_bool<E: serde::de::Error>(self, v: bool) -> Result<Self::Value, E> {
                Ok(if v {
                    RandomBackground::On
                } else {
                    RandomBackground::Off
                })
            }
            fn visit_str<E: serde::de::Error>(self, v: &str) -> Result<Self::Value, E> {
                match v {
                    "auto" => Ok(RandomBackground::Auto),
                    "on" => Ok(RandomBackground::On),
                    "off" => Ok(RandomBackground::Off),
                    other => Err(E::invalid_value(serde::de::Unexpected::Str(other), &self)),
                }
            }
        }
        d.deserialize_any(Visitor)
    }
}

/// How a forward-facing capture's space is mapped into the cube of the hash and occupancy
/// grids.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ForwardMap {
    /// The box contraction around a shallow foreground (as unbounded scenes; the only map
    /// before NDC, so settings without the key get it).
    #[default]
    Box,
    /// LLFF's normalised device coordinates from the average camera (the original NeRF's;
    /// the presets' choice).
    Ndc,
}

settings! {
    /// The occupancy grid and ray marching.
    "occupancy" => pub struct OccupancySettings {
        /// March through an occupancy grid (no fine network).
        enabled: bool = "occupancy_grid",
        /// Cells per side (at most 256). A grid over 64^3 cells is re-estimated a slice of
        /// 64^3 cells at a time after the first 256 steps, so its updates cost what a 64^3
        /// grid's do.
        resolution: usize = "occupancy_resolution",
        /// Update the grid every this many steps.
        every: u64 = "occupancy_every",
        /// Decay of a cell's estimate per update.
        decay: f32 = "occupancy_decay",
        /// Steps across the box's diagonal; 0 = one pixel's footprint.
        march_steps: usize = "march_steps",
        /// Unbounded scenes: steps grow as this times the distance.
        [serde(default = "default_cone")]
        cone: f32 = "cone",
        /// Also update the grid at steps 1, 2, 4, ... before the first regular update.
        [serde(default)]
        warmup: bool = "warmup",
        /// Training leaves out a marched ray's samples behind where its transmittance falls
        /// below this (found by a density-only pass); 0 keeps them all (and configuration files
        /// from before the setting).
        [serde(default)]
        stop_transmittance: f32 = "stop_transmittance",
        /// Training leaves out the marched samples (before that point) whose opacity
        /// `1 - exp(-sigma dt)` is below this, found by the same density-only pass; 0 keeps
        /// them (and configuration files from before the setting).
        [serde(default)]
        min_alpha: f32 = "min_alpha",
        /// Samples per ray at most.
        max_samples: usize = "max_samples",
    }
}

settings! {
    /// The optimizer and the batch.
    "optimizer" => pub struct OptimizerSettings {
        /// Rays per step.
        rays_per_step: usize = "rays_per_step" resumable,
        /// Adam's learning rate at step 0.
        learning_rate: f64 = "learning_rate" resumable,
        /// Learning rate factor per `lr_decay_steps`.
        lr_decay_rate: f64 = "lr_decay_rate" resumable,
        /// Steps over which `lr_decay_rate` applies once; 0: over the run's budget (`steps` or
        /// `minutes`), so that the rate is reached at its end.
        lr_decay_steps: f64 = "lr_decay_steps" resumable,
        /// The last this fraction of the run's budget (`steps` or `minutes`), the rate falls a
        /// further tenfold, smoothly (exponentially) to its end; 0: no cooldown.
        [serde(default)]
        cooldown: f64 = "cooldown" resumable,
        /// Adam's second-moment decay.
        adam_beta2: f64 = "adam_beta2",
        /// Adam's epsilon.
        adam_epsilon: f64 = "adam_epsilon",
        /// Pose refinement: the learning rate of each training camera's rigid correction at
        /// step 0 (decaying as `learning_rate` does); 0: the poses are kept as given.
        [serde(default)]
        pose_learning_rate: f64 = "pose_learning_rate",
    }
}

settings! {
    /// The budget, the seed, logging, evaluation, checkpoints, warm-up and restarts.
    "schedule" => pub struct ScheduleSettings {
        /// Seed of every random draw.
        seed: u64 = "seed",
        /// Steps in total; 0 = until `minutes`.
        steps: u64 = "steps",
        /// Training minutes (steps only); 0 = until `steps`.
        minutes: f64 = "minutes",
        /// Image downscale at load.
        downscale: u32 = "downscale",
        /// A log row every this many steps.
        log_every: u64 = "log_every" resumable,
        /// A held-out evaluation every this many steps at least (0 = never); large images
        /// are scored on a grid of at most 256x256 of their pixels, and evaluated less
        /// often (a multiple of this) where they would take more than about a tenth of the
        /// training time. The run's last held-out PSNR is at full resolution.
        eval_every: u64 = "eval_every" resumable,
        /// Held-out views per evaluation.
        eval_views: usize = "eval_views" resumable,
        /// A checkpoint every this many steps.
        checkpoint_every: u64 = "checkpoint_every" resumable,
        /// Rays from the image centre only, for this many first steps.
        centre_crop_steps: u64 = "centre_crop_steps",
        /// The centre crop's side as a fraction of the image.
        centre_crop_fraction: f64 = "centre_crop_fraction",
        /// At this step, restart if held-out PSNR is below `restart_min_psnr` (0 = never).
        restart_check_step: u64 = "restart_check_step",
        /// The held-out PSNR (dB) a run must reach by `restart_check_step`.
        restart_min_psnr: f64 = "restart_min_psnr",
        /// Restarts at most.
        max_restarts: u32 = "max_restarts",
    }
}

settings! {
    /// How the work is split.
    "compute" => pub struct ComputeSettings {
        /// Parallel slices of each batch (fixes the gradient summation order); 0 = one per
        /// hardware thread at the first start.
        lanes: usize = "lanes",
        /// Rays per network call inside a lane.
        chunk_rays: usize = "chunk_rays",
    }
}

/// Everything a training run is made of, in sections.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrainConfig {
    /// The preset this configuration started from.
    pub preset: Preset,
    /// The networks.
    pub network: NetworkSettings,
    /// The encodings.
    pub encoding: EncodingSettings,
    /// Samples along rays.
    pub sampling: SamplingSettings,
    /// The occupancy grid.
    pub occupancy: OccupancySettings,
    /// The optimizer.
    pub optimizer: OptimizerSettings,
    /// Budget, logging, evaluation, checkpoints, warm-up, restarts.
    pub schedule: ScheduleSettings,
    /// How the work is split.
    pub compute: ComputeSettings,
}

/// The cone of configuration files from before the setting (instant-ngp's 1/256).
fn default_cone() -> f32 {
    1.0 / 256.0
}

#[cfg(test)]
mod tests;
