//! Training configurations: the three presets, a documented TOML file (`RUN/config.toml`)
//! in sections, and overrides by `section.key=value` or by the key alone.
//!
//! Precedence, lowest first: the preset, a file ([`TrainConfig::merge_file`]), then each
//! [`TrainConfig::set`]. Keys of the flat files nerf-rs wrote before sections (`width`,
//! `occupancy_grid`, ...) are accepted everywhere a key is, so old `--set` lines, config
//! files and checkpoints keep working.

use std::path::Path;

use nerf_render::DensityActivation;
use serde::{Deserialize, Serialize};

use crate::{SceneChoice, TrainError};

/// A complete starting configuration.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[cfg_attr(feature = "clap", derive(clap::ValueEnum))]
#[serde(rename_all = "lowercase")]
pub enum Preset {
    /// Hash grid + occupancy grid, rays marched at one pixel's footprint: the best held-out
    /// PSNR at every measured budget on a CPU.
    #[default]
    Fast,
    /// The seed blog's 2x128 networks with positional encoding, 64 + 64 samples per ray.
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
    /// Spherical harmonics of degree 4.
    Sh,
}

/// The networks.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct NetworkSettings {
    /// Width of the trunk layers.
    pub width: usize,
    /// Number of trunk layers.
    pub depth: usize,
    /// Trunk layers after which the encoded position is concatenated again.
    pub skips: Vec<usize>,
    /// Width of the colour branch's hidden layers.
    pub colour_width: usize,
    /// Number of the colour branch's hidden layers; 0: by the scene's kind
    /// ([`crate::colour_layers`]: two for an object, one for photos). Settings from before
    /// it: one.
    #[serde(default = "one_colour_layer")]
    pub colour_depth: usize,
    /// Whether colour depends on the view direction.
    pub view_directions: bool,
    /// Raw density to sigma.
    pub density: DensityActivation,
    /// Length of the per-image appearance codes for photos (0: none; objects never).
    #[serde(default)]
    pub appearance: usize,
}

/// The encodings.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EncodingSettings {
    /// The position encoding.
    pub position: PositionKind,
    /// Octaves of the frequency encoding of positions.
    pub position_frequencies: usize,
    /// The direction encoding.
    pub direction: DirectionKind,
    /// Octaves of the frequency encoding of directions.
    pub direction_frequencies: usize,
    /// Whether frequency encodings keep the raw input.
    pub include_input: bool,
    /// Hash grid levels L.
    pub hash_levels: usize,
    /// Features per hash grid entry F.
    pub hash_features: usize,
    /// Hash table size per level, log2 (T).
    pub hash_log2_table_size: u32,
    /// Coarsest hash grid resolution.
    pub hash_base_resolution: u32,
    /// Finest hash grid resolution (in NDC at least twice the images' larger side).
    pub hash_finest_resolution: u32,
}

/// Samples along rays.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SamplingSettings {
    /// Stratified samples per ray.
    pub coarse_samples: usize,
    /// Hierarchical samples per ray; 0: no fine network.
    pub fine_samples: usize,
    /// Jitter samples during training.
    pub perturb: bool,
    /// Std of the noise added to raw density in training.
    pub raw_noise_std: f32,
    /// Near bound; 0 = from the dataset.
    pub near: f64,
    /// Far bound; 0 = from the dataset.
    pub far: f64,
    /// The scene box holds what at least this fraction of the training cameras see.
    pub bounds_fraction: f64,
    /// The kind of scene (auto: from the cameras).
    #[serde(default)]
    pub scene: SceneChoice,
    /// Weight of the distortion loss in contracted scenes (0: off).
    #[serde(default)]
    pub distortion: f32,
    /// Weight of sparse depth supervision from a COLMAP capture's points (0: off).
    #[serde(default)]
    pub depth_loss: f32,
    /// With `depth_loss`: the fraction of each step's rays drawn through the pixels where
    /// the training images see a sparse point.
    #[serde(default = "default_depth_rays")]
    pub depth_rays: f32,
    /// Which training rays composite their leftover light on a random colour (images with
    /// alpha: the target is composited on the same colour).
    #[serde(default)]
    pub random_background: RandomBackground,
    /// How a forward-facing scene's space is mapped into the grids' cube (the presets: NDC;
    /// settings from before it: the box).
    #[serde(default)]
    pub forward_map: ForwardMap,
}

fn one_colour_layer() -> usize {
    1
}

fn default_depth_rays() -> f32 {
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
    /// space must then be empty, not white. On lego 100x100 in 2 minutes: 30.32 dB against
    /// 30.09, with 30% more steps (fewer samples per ray). Photos keep the fixed background
    /// (on the statue a random one scored 18.42 dB against 19.20), and so do the original
    /// network's samples: their last interval reaches infinity, so a background shows only
    /// where every density is exactly 0.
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
    /// the presets' choice: on fern, 24.73 dB against the box's 24.31 dB in 10 minutes).
    Ndc,
}

/// The occupancy grid and ray marching.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct OccupancySettings {
    /// March through an occupancy grid (no fine network).
    pub enabled: bool,
    /// Cells per side.
    pub resolution: usize,
    /// Update the grid every this many steps.
    pub every: u64,
    /// Decay of a cell's estimate per update.
    pub decay: f32,
    /// Steps across the box's diagonal; 0 = one pixel's footprint.
    pub march_steps: usize,
    /// Unbounded scenes: steps grow as this times the distance.
    #[serde(default = "default_cone")]
    pub cone: f32,
    /// Also update the grid at steps 1, 2, 4, ... before the first regular update.
    #[serde(default)]
    pub warmup: bool,
    /// Training leaves out a marched ray's samples behind where its transmittance falls
    /// below this (found by a density-only pass); 0 keeps them all (and configuration files
    /// from before the setting).
    #[serde(default)]
    pub stop_transmittance: f32,
    /// Training leaves out the marched samples (before that point) whose opacity
    /// `1 - exp(-sigma dt)` is below this, found by the same density-only pass; 0 keeps
    /// them (and configuration files from before the setting).
    #[serde(default)]
    pub min_alpha: f32,
    /// Samples per ray at most.
    pub max_samples: usize,
}

/// The optimizer and the batch.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct OptimizerSettings {
    /// Rays per step.
    pub rays_per_step: usize,
    /// Adam's learning rate at step 0.
    pub learning_rate: f64,
    /// Learning rate factor per `lr_decay_steps`.
    pub lr_decay_rate: f64,
    /// Steps over which `lr_decay_rate` applies once; 0: over the run's budget (`steps` or
    /// `minutes`), so that the rate is reached at its end.
    pub lr_decay_steps: f64,
    /// The last this fraction of the run's budget (`steps` or `minutes`), the rate falls a
    /// further tenfold, smoothly (exponentially) to its end; 0: no cooldown.
    #[serde(default)]
    pub cooldown: f64,
    /// Adam's second-moment decay.
    pub adam_beta2: f64,
    /// Adam's epsilon.
    pub adam_epsilon: f64,
    /// Pose refinement: the learning rate of each training camera's rigid correction at
    /// step 0 (decaying as `learning_rate` does); 0: the poses are kept as given.
    #[serde(default)]
    pub pose_learning_rate: f64,
}

/// The budget, the seed, logging, evaluation, checkpoints, warm-up and restarts.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ScheduleSettings {
    /// Seed of every random draw.
    pub seed: u64,
    /// Steps in total; 0 = until `minutes`.
    pub steps: u64,
    /// Training minutes (steps only); 0 = until `steps`.
    pub minutes: f64,
    /// Image downscale at load.
    pub downscale: u32,
    /// A log row every this many steps.
    pub log_every: u64,
    /// A held-out evaluation every this many steps (0 = never).
    pub eval_every: u64,
    /// Held-out views per evaluation.
    pub eval_views: usize,
    /// A checkpoint every this many steps.
    pub checkpoint_every: u64,
    /// Rays from the image centre only, for this many first steps.
    pub centre_crop_steps: u64,
    /// The centre crop's side as a fraction of the image.
    pub centre_crop_fraction: f64,
    /// At this step, restart if held-out PSNR is below `restart_min_psnr` (0 = never).
    pub restart_check_step: u64,
    /// The held-out PSNR (dB) a run must reach by `restart_check_step`.
    pub restart_min_psnr: f64,
    /// Restarts at most.
    pub max_restarts: u32,
}

/// How the work is split.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ComputeSettings {
    /// Parallel slices of each batch (fixes the gradient summation order); 0 = one per
    /// hardware thread at the first start.
    pub lanes: usize,
    /// Rays per network call inside a lane.
    pub chunk_rays: usize,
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

/// One documented setting: its `section.key`, the flat key of files before sections, and
/// one line of documentation.
#[derive(Debug, Clone, Copy)]
pub struct Field {
    /// `section.key` (or `preset`).
    pub path: &'static str,
    /// The key in flat files (nerf-rs before sections).
    pub flat: &'static str,
    /// One line for `config.toml`.
    pub doc: &'static str,
}

const fn f(path: &'static str, flat: &'static str, doc: &'static str) -> Field {
    Field { path, flat, doc }
}

/// Every setting, in file order, with its documentation.
pub const FIELDS: &[Field] = &[
    f(
        "preset",
        "preset",
        "The preset this configuration started from.",
    ),
    f(
        "network.width",
        "width",
        "Width of the network's trunk layers.",
    ),
    f("network.depth", "depth", "Number of trunk layers."),
    f(
        "network.skips",
        "skips",
        "Trunk layers after which the encoded position is concatenated again (the original: [4]).",
    ),
    f(
        "network.colour_width",
        "colour_width",
        "Width of the colour branch's hidden layers (view-direction networks).",
    ),
    f(
        "network.colour_depth",
        "colour_depth",
        "Number of the colour branch's hidden layers (view-direction networks; the original: 1, instant-ngp: 2). 0: by the scene's kind, two for an object (lego 200x200 at equal steps: +0.35 dB; 800x800 in 30 minutes: 31.15 dB against 30.25) and one for photos (lab360 at 1,000 steps: -0.34 dB with two, and a second seed diverged).",
    ),
    f(
        "network.view_directions",
        "view_directions",
        "Whether colour depends on the view direction (a separate direction input and branch).",
    ),
    f(
        "network.appearance",
        "appearance",
        "Length of a learned appearance code per training image (NeRF-W), appended to the colour branch's input, for exposure and white-balance changes between photos; held-out and novel views take a code from their nearest training cameras' (`nerf eval --appearance auto`, or the mean code with `mean`). Photos of unbounded and walk scenes only: objects (alpha or a flat background) and forward-facing captures (one short sweep under one light) train without them. 0: none. Needs view_directions.",
    ),
    f(
        "network.density",
        "density",
        "Raw density to sigma: \"relu\" (the original) or \"softplus\".",
    ),
    f(
        "encoding.position",
        "position_encoding",
        "\"frequency\" (the original's sines and cosines) or \"hash\" (instant-ngp's multiresolution hash grid over the scene box).",
    ),
    f(
        "encoding.position_frequencies",
        "position_frequencies",
        "Octaves L of the positional encoding of positions (0 with include_input: unencoded).",
    ),
    f(
        "encoding.direction",
        "direction_encoding",
        "\"frequency\" (direction_frequencies octaves) or \"sh\" (spherical harmonics, degree 4).",
    ),
    f(
        "encoding.direction_frequencies",
        "direction_frequencies",
        "Octaves of the encoding of view directions.",
    ),
    f(
        "encoding.include_input",
        "include_input",
        "Whether encodings keep the raw input in front of the sines and cosines.",
    ),
    f("encoding.hash_levels", "hash_levels", "Hash grid levels L."),
    f(
        "encoding.hash_features",
        "hash_features",
        "Features per hash grid entry F.",
    ),
    f(
        "encoding.hash_log2_table_size",
        "hash_log2_table_size",
        "Hash grid table size per level, log2 (T).",
    ),
    f(
        "encoding.hash_base_resolution",
        "hash_base_resolution",
        "Coarsest hash grid resolution.",
    ),
    f(
        "encoding.hash_finest_resolution",
        "hash_finest_resolution",
        "Finest hash grid resolution. Forward scenes in NDC (forward_map = \"ndc\") get at least twice the images' larger side, to a power of two (1024 for fern at 504x378): NDC spreads the frustum over the cube, and 512 left it under a cell per pixel.",
    ),
    f(
        "sampling.coarse_samples",
        "coarse_samples",
        "Stratified samples per ray (coarse network).",
    ),
    f(
        "sampling.fine_samples",
        "fine_samples",
        "Hierarchical samples per ray drawn from the coarse weights; 0: no fine network.",
    ),
    f(
        "sampling.perturb",
        "perturb",
        "Jitter stratified samples during training (the original's perturb = 1).",
    ),
    f(
        "sampling.raw_noise_std",
        "raw_noise_std",
        "Std of the noise added to raw density in training (the original's regulariser; 0 = off).",
    ),
    f(
        "sampling.near",
        "near",
        "Near bound along rays; 0 = from the dataset.",
    ),
    f(
        "sampling.far",
        "far",
        "Far bound along rays; 0 = from the dataset.",
    ),
    f(
        "sampling.bounds_fraction",
        "bounds_fraction",
        "The scene box holds what at least this fraction of the training cameras see.",
    ),
    f(
        "sampling.scene",
        "scene",
        "The kind of scene: auto (detected from the cameras and printed at start), object (a box, nothing outside), unbounded (360-degree capture), forward (forward-facing) or walk (walk-through); the last three contract everything outside a foreground box (with the occupancy grid and hash grid).",
    ),
    f(
        "sampling.depth_loss",
        "depth_loss",
        "Weight of sparse depth supervision (DS-NeRF's idea): rays through the pixels where a COLMAP capture's training images see its sparse points are pulled to end at the point's depth (the weights' spread about it, relative to the depth); 0 leaves it out, and data without points ignores it.",
    ),
    f(
        "sampling.depth_rays",
        "depth_rays",
        "With depth_loss: the fraction of each step's rays drawn through those pixels (the rest are drawn uniformly as always).",
    ),
    f(
        "sampling.distortion",
        "distortion",
        "Weight of mip-NeRF 360's distortion loss (weights along a ray concentrated in one stretch of disparity: fewer floaters), added to the colour loss in unbounded, forward and walk scenes (objects train without it); 0 leaves it out.",
    ),
    f(
        "sampling.random_background",
        "random_background",
        "Which training rays composite their leftover light on a random colour instead of the fixed background: auto (the presets) for images with alpha trained by a marched model (fast) only, on for photos and the original network too, off for none. Images with alpha (rendered objects): the target pixel is composited on the same colour by its alpha, so empty space must be empty rather than the background's colour (lego 100x100 in 2 minutes: 30.32 dB against 30.09, with 30% more steps). Photos: a pixel can only be matched by opaque content (no see-through sky or walls; on the statue 18.42 dB against 19.20, so auto leaves photos out).",
    ),
    f(
        "sampling.forward_map",
        "forward_map",
        "How a forward-facing scene's space fills the grids' cube: \"box\" (the contraction around a shallow foreground, near to 2.5 x near) or \"ndc\" (LLFF's normalised device coordinates from the average camera, even in disparity from 0.9 x near to infinity, as the original NeRF samples LLFF scenes; the default: on fern 24.73 dB against the box's 24.31 in 10 minutes).",
    ),
    f(
        "occupancy.enabled",
        "occupancy_grid",
        "March rays through an occupancy grid over the scene box (skips empty space; no fine network) instead of stratified + hierarchical sampling.",
    ),
    f(
        "occupancy.resolution",
        "occupancy_resolution",
        "Occupancy grid cells per side.",
    ),
    f(
        "occupancy.every",
        "occupancy_every",
        "Update the occupancy grid from the network's density every this many steps.",
    ),
    f(
        "occupancy.decay",
        "occupancy_decay",
        "Decay of a cell's density estimate per update.",
    ),
    f(
        "occupancy.march_steps",
        "march_steps",
        "Marching steps across the scene box's diagonal (sets the step length); 0 = one pixel's footprint at the box centre, from the training cameras.",
    ),
    f(
        "occupancy.max_samples",
        "max_samples",
        "At most this many samples per ray when marching.",
    ),
    f(
        "occupancy.cone",
        "cone",
        "Unbounded, forward and walk scenes: marching steps grow as this times the distance (instant-ngp's cone marching: 1/256), at least the march step and at most a grid cell. 1/64 by measurement: 4x fewer samples than 1/256 and no loss (more steps in the same minutes).",
    ),
    f(
        "occupancy.warmup",
        "warmup",
        "Also update the occupancy grid at steps 1, 2, 4, 8, ... before the first regular update (fewer samples per ray from the start).",
    ),
    f(
        "occupancy.stop_transmittance",
        "stop_transmittance",
        "Training: a density-only pass over each marched ray finds where its transmittance falls below this, and the step leaves the samples from there on out (they weigh less than this in the pixel; instant-ngp's compaction); 0 keeps every sample.",
    ),
    f(
        "occupancy.min_alpha",
        "min_alpha",
        "Training: the same density-only pass also leaves out the samples whose opacity (1 - exp(-sigma dt)) is below this: nearly empty space inside occupied cells, whose weights and density gradients are below it; 0 keeps them.",
    ),
    f(
        "optimizer.rays_per_step",
        "rays_per_step",
        "Rays per optimisation step, drawn across all training images.",
    ),
    f(
        "optimizer.learning_rate",
        "learning_rate",
        "Adam's learning rate at step 0.",
    ),
    f(
        "optimizer.lr_decay_rate",
        "lr_decay_rate",
        "Learning rate factor per lr_decay_steps (exponential decay, as the original).",
    ),
    f(
        "optimizer.lr_decay_steps",
        "lr_decay_steps",
        "Steps over which lr_decay_rate applies once; 0: over the run's budget (--steps or --minutes, whichever ends it first), so that lr_decay_rate is reached at its end.",
    ),
    f(
        "optimizer.cooldown",
        "cooldown",
        "The last this fraction of the budget (--steps or --minutes), the learning rate falls a further tenfold by the run's end, so that the final model settles instead of being a snapshot of a noisy walk; 0: none (fast: 0.25, +0.36 dB on lego 200x200 at 6,000 steps). A run resumed with a longer budget cools down again at its new end.",
    ),
    f(
        "optimizer.adam_beta2",
        "adam_beta2",
        "Adam's second-moment decay (instant-ngp uses 0.99 for its hash tables).",
    ),
    f(
        "optimizer.adam_epsilon",
        "adam_epsilon",
        "Adam's epsilon, added to sqrt(v) (instant-ngp: 1e-15).",
    ),
    f(
        "optimizer.pose_learning_rate",
        "pose_learning_rate",
        "Pose refinement: Adam's learning rate at step 0 for a small rigid correction of each training camera (rotation in radians, translation in model units), learned with the scene and decaying as learning_rate does; held-out views keep their given poses, and the motion all cameras share is removed after each step so that they still line up. 0: poses as given.",
    ),
    f(
        "schedule.seed",
        "seed",
        "Seed of the initialisation and of every random draw (restarts use seed + 1, + 2, ...).",
    ),
    f(
        "schedule.steps",
        "steps",
        "Steps to train in total; 0 = until `minutes`.",
    ),
    f(
        "schedule.minutes",
        "minutes",
        "Training time budget in minutes (steps only; evaluation and checkpoints are not counted); 0 = until `steps`.",
    ),
    f(
        "schedule.downscale",
        "downscale",
        "Integer image downscale at load (area average; 8 turns 800x800 into 100x100).",
    ),
    f(
        "schedule.log_every",
        "log_every",
        "Write a row to log.csv every this many steps.",
    ),
    f(
        "schedule.eval_every",
        "eval_every",
        "Render eval_views held-out views and log their PSNR every this many steps (0 = never).",
    ),
    f(
        "schedule.eval_views",
        "eval_views",
        "Held-out views rendered for the periodic PSNR.",
    ),
    f(
        "schedule.checkpoint_every",
        "checkpoint_every",
        "Write RUN/checkpoint.npz every this many steps (also at the end and on Ctrl-C).",
    ),
    f(
        "schedule.centre_crop_steps",
        "centre_crop_steps",
        "For this many first steps draw rays only from the image centre (the original's precrop).",
    ),
    f(
        "schedule.centre_crop_fraction",
        "centre_crop_fraction",
        "Side of the centre crop as a fraction of the image (the original: 0.5).",
    ),
    f(
        "schedule.restart_check_step",
        "restart_check_step",
        "At this step, restart from a fresh initialisation if held-out PSNR is below restart_min_psnr (0 = never).",
    ),
    f(
        "schedule.restart_min_psnr",
        "restart_min_psnr",
        "Held-out PSNR (dB) a run must reach by restart_check_step.",
    ),
    f(
        "schedule.max_restarts",
        "max_restarts",
        "How many times a run may restart.",
    ),
    f(
        "compute.lanes",
        "lanes",
        "Parallel slices of each batch; fixes the gradient summation order (0 = one per hardware thread at the first start).",
    ),
    f(
        "compute.chunk_rays",
        "chunk_rays",
        "Rays per network call inside a lane (bounds memory).",
    ),
];

/// The cone of configuration files from before the setting (instant-ngp's 1/256).
fn default_cone() -> f32 {
    1.0 / 256.0
}

/// The field a key names: `section.key`, or a flat key (`width`, `occupancy_grid`).
/// The settings a resumed run may change ([`TrainConfig::set_on_resume`]): the learning
/// rate and its decay, the batch size, and how often it logs, evaluates and saves.
pub const RESUMABLE: [&str; 9] = [
    "optimizer.learning_rate",
    "optimizer.lr_decay_rate",
    "optimizer.lr_decay_steps",
    "optimizer.cooldown",
    "optimizer.rays_per_step",
    "schedule.log_every",
    "schedule.eval_every",
    "schedule.eval_views",
    "schedule.checkpoint_every",
];

fn field_of(key: &str) -> Option<&'static Field> {
    FIELDS.iter().find(|f| f.path == key || f.flat == key)
}

/// The setting and TOML value of one `key=value` (`width=64`, `skips=[2]`,
/// `density="softplus"`; a bare word is taken as a string).
fn parse_assignment(assignment: &str) -> Result<(&'static Field, toml::Value), TrainError> {
    let quoted = |m: String| config_error(format!("--set {assignment:?}: {m}"));
    let Some((key, value)) = assignment.split_once('=') else {
        return Err(quoted("expected key=value".into()));
    };
    let (key, value) = (key.trim(), value.trim());
    let field = field_of(key).ok_or_else(|| quoted(unknown(key).to_string()))?;
    let parse = |v: String| {
        format!("v = {v}")
            .parse::<toml::Table>()
            .ok()
            .and_then(|mut t| t.remove("v"))
    };
    let value = parse(value.to_owned())
        .or_else(|| parse(format!("{value:?}")))
        .ok_or_else(|| quoted("not a TOML value".into()))?;
    Ok((field, value))
}

fn config_error(m: String) -> TrainError {
    TrainError::Config(m)
}

fn unknown(key: &str) -> TrainError {
    let known: Vec<&str> = FIELDS.iter().map(|f| f.flat).collect();
    config_error(format!(
        "unknown setting {key:?} (the settings are: {}; each also as section.key, see config.toml)",
        known.join(", ")
    ))
}

/// Sets `path` (`section.key` or `preset`) in a nested table.
fn insert(table: &mut toml::Table, path: &str, value: toml::Value) -> Result<(), TrainError> {
    match path.split_once('.') {
        None => {
            table.insert(path.to_owned(), value);
        }
        Some((section, key)) => {
            let entry = table
                .entry(section.to_owned())
                .or_insert_with(|| toml::Value::Table(toml::Table::new()));
            let toml::Value::Table(t) = entry else {
                return Err(config_error(format!("{section} is not a section")));
            };
            t.insert(key.to_owned(), value);
        }
    }
    Ok(())
}

/// A table of settings (sectioned, flat, or mixed) as `(field, value)` pairs.
fn flatten(table: toml::Table) -> Result<Vec<(&'static Field, toml::Value)>, TrainError> {
    let mut out = Vec::new();
    for (k, v) in table {
        match v {
            toml::Value::Table(inner) if field_of(&k).is_none() => {
                for (k2, v2) in inner {
                    let path = format!("{k}.{k2}");
                    let field = FIELDS
                        .iter()
                        .find(|f| f.path == path)
                        .ok_or_else(|| unknown(&path))?;
                    out.push((field, v2));
                }
            }
            v => out.push((field_of(&k).ok_or_else(|| unknown(&k))?, v)),
        }
    }
    Ok(out)
}

impl TrainConfig {
    /// The seed blog's defaults ("NeRF from Nothing"): 2 x 128 networks with view
    /// directions, L = 10 / 4, 64 + 64 samples, centre crop for the first steps and a
    /// restart when held-out PSNR is still below 10 dB after 100 steps. Two departures,
    /// chosen by measurement on 2 cores (README): 1024 rays per step instead of 16384 (more
    /// steps per minute), and a learning rate of 5e-3 decaying 10x per 5000 steps instead of
    /// 5e-4 (lego at 100x100 after 3 minutes: 21.2 dB against 17.9 dB).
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
                // Measured on fern, 10 minutes: 24.73 dB / 0.776 against the box's 24.31 dB /
                // 0.750, and 34 samples per ray against 46.
                forward_map: ForwardMap::Ndc,
            },
            occupancy: OccupancySettings {
                enabled: false,
                resolution: 64,
                every: 16,
                decay: 0.95,
                march_steps: 0,
                max_samples: 512,
                // Measured on the statue (5 minutes): 1/256 19.67 dB, 2.9 s per view; 1/128
                // 19.79 dB, 1.2 s; 1/64 19.95 dB, 0.7 s.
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
    /// 2^17 entries, resolutions 16 to 512) over a box from the cameras, a one-layer 64-wide
    /// density network and a colour branch of 64-wide layers (two for an object, one for
    /// photos) on degree-4 spherical harmonics, rays marched through a 64^3 occupancy grid at
    /// a step of one pixel's footprint (measured: at lego 200x200, 1/128 of the box
    /// diagonal, 3.5 pixels, held out 27.0 dB in 10 minutes; the footprint, 29.9 dB), no fine
    /// network, 2048 rays per step at a learning rate of 1e-2 (instant-ngp's).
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
        // instant-ngp's. Measured at each scene's 10-minute step count against 0.999 (`nerf
        // eval --limit 25`, 6 on the captures): lego 200x200 31.47 dB against 30.83, the
        // clubroom 21.03 against 20.62, fern 24.98 against 24.93, lab360 29.44 against 29.55
        // (SSIM 0.879 against 0.876), the statue at 1,000 steps 20.16 against 20.29 (within
        // its noise); the README's issue-16 section has the commands.
        c.optimizer.adam_beta2 = 0.99;
        // The last quarter of the budget cools down tenfold (session 26, at equal steps, the
        // runs side by side, one thread each): lego 200x200 at 6,000 steps 31.93 dB on 25
        // views against 31.57 without (a half: 31.69), the clubroom at 2,000 steps 21.13
        // against 20.98 on 6 (every view higher), lab360 at 3,000 steps 29.26 against 29.09,
        // fern at 3,000 25.20 against 25.05; the statue (data-bound) at 2,000 20.20 against
        // 20.27 on its 3 views.
        c.optimizer.cooldown = 0.25;
        // instant-ngp's compaction: at equal steps the same model (the clubroom, 600 steps:
        // 20.46 dB against 20.37), 11% faster per step by then (57 samples per ray trained
        // against 78), slower by the density pass (5%) while nothing is opaque yet.
        c.occupancy.stop_transmittance = 1e-4;
        // The all but empty samples in front of the surface leave the training pass too:
        // lego 200x200 at 2,000 steps took 128 s against 167 s (29.25 dB against 28.98 on 25
        // views), and 800x800 made 15,398 steps in 30 minutes against 10,086 (session 22).
        c.occupancy.min_alpha = 1e-4;
        // By the scene: instant-ngp's two colour layers for an object (lego 200x200 at 2,000
        // steps, two seeds, both depths at once, one thread each: 29.34 and 29.31 dB on 25
        // views against 28.95 and 28.97, for 8-11% more time per step; 800x800 in 30 minutes
        // 31.15 dB / 0.962 against session 22's 30.25 / 0.960, the glossy views r_9-r_12 up
        // by 2.4-2.8 dB), one for photos (`colour_layers`; session 23).
        c.network.colour_depth = 0;
        c.schedule.eval_every = 100;
        c.schedule.centre_crop_steps = 0;
        c.schedule.restart_check_step = 0;
        c.encoding.position = PositionKind::Hash;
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

    /// [`TrainConfig::set`] for a run that continues from its checkpoint: only the
    /// [`RESUMABLE`] settings may change; the model's shape, its sampling and the data are
    /// the checkpoint's.
    ///
    /// # Errors
    /// [`TrainError::Config`] naming the setting when it is not resumable, and as
    /// [`TrainConfig::set`].
    pub fn set_on_resume(self, assignment: &str) -> Result<Self, TrainError> {
        let key = assignment
            .split_once('=')
            .map_or(assignment, |(k, _)| k)
            .trim();
        let field = field_of(key)
            .ok_or_else(|| config_error(format!("--set {assignment:?}: {}", unknown(key))))?;
        if !RESUMABLE.contains(&field.path) {
            return Err(config_error(format!(
                "--set {assignment:?}: a resumed run keeps its checkpoint's {}; it can change only {}",
                field.path,
                RESUMABLE.join(", ")
            )));
        }
        self.set(assignment)
    }

    /// `preset`, then the TOML file `file`, then each `key=value` of `sets`, in that order.
    ///
    /// # Errors
    /// As [`TrainConfig::merge_file`] and [`TrainConfig::set`].
    pub fn layered(
        preset: Preset,
        file: Option<&Path>,
        sets: &[String],
    ) -> Result<Self, TrainError> {
        let mut config = preset.config();
        if let Some(file) = file {
            config = config.merge_file(file)?;
        }
        config.set_all(sets)
    }

    /// Applies every `key=value` of `sets` (as [`TrainConfig::set`], the later of two for
    /// the same key winning), then checks the result once: settings that only fit together
    /// (`view_directions=false` with `appearance=0`) are taken in either order.
    ///
    /// # Errors
    /// [`TrainError::Config`] quoting the assignment that is not `key=value`, names no
    /// setting or holds no TOML value; or, quoting all of them, a combination
    /// [`TrainConfig::validate`] refuses.
    pub fn set_all(self, sets: &[String]) -> Result<Self, TrainError> {
        if sets.is_empty() {
            return Ok(self);
        }
        let overrides = sets
            .iter()
            .map(|a| parse_assignment(a))
            .collect::<Result<Vec<_>, _>>()?;
        self.apply(overrides).map_err(|e| {
            let all: Vec<String> = sets.iter().map(|a| format!("--set {a:?}")).collect();
            config_error(format!("{}: {e}", all.join(" ")))
        })
    }

    /// Applies a TOML file's settings (sectioned as `config.toml`, or flat) over this one.
    ///
    /// # Errors
    /// [`TrainError::Config`] naming the file: unreadable, not TOML, an unknown key, a
    /// wrong type or a value [`TrainConfig::validate`] refuses.
    pub fn merge_file(self, path: &Path) -> Result<Self, TrainError> {
        let named = |m: String| config_error(format!("{}: {m}", path.display()));
        let text = std::fs::read_to_string(path).map_err(|e| named(format!("cannot read: {e}")))?;
        let table: toml::Table = text
            .parse()
            .map_err(|e| named(format!("not a TOML file: {e}")))?;
        self.merge(table).map_err(|e| named(e.to_string()))
    }

    /// Applies `key=value`: a TOML value (`width=64`, `skips=[2]`, `density="softplus"`; a
    /// bare word is taken as a string) to `section.key` or a key alone.
    ///
    /// # Errors
    /// [`TrainError::Config`] quoting the assignment.
    pub fn set(self, assignment: &str) -> Result<Self, TrainError> {
        self.set_all(&[assignment.to_owned()])
    }

    fn merge(self, overrides: toml::Table) -> Result<Self, TrainError> {
        self.apply(flatten(overrides)?)
    }

    fn apply(self, overrides: Vec<(&'static Field, toml::Value)>) -> Result<Self, TrainError> {
        let mut table = toml::Table::try_from(&self)
            .map_err(|e| config_error(format!("cannot serialise the settings: {e}")))?;
        for (field, value) in overrides {
            insert(&mut table, field.path, value)?;
        }
        let merged: Self = table
            .try_into()
            .map_err(|e| config_error(format!("wrong type for a setting: {e}")))?;
        merged.validate()?;
        Ok(merged)
    }

    /// A configuration written flat (nerf-rs before sections, in checkpoints' training
    /// state): the keys applied over their preset.
    ///
    /// # Errors
    /// [`TrainError::Config`] for a key or value that does not fit.
    pub fn from_flat_json(value: &serde_json::Value) -> Result<Self, TrainError> {
        let table: toml::Table = toml::Table::try_from(value)
            .map_err(|e| config_error(format!("the flat settings are not a table: {e}")))?;
        let preset = match table.get("preset").and_then(|p| p.as_str()) {
            Some(name) => Preset::from_name(name)?,
            None => Preset::Tiny,
        };
        preset.config().merge(table)
    }

    /// Checks every setting.
    ///
    /// # Errors
    /// [`TrainError::Config`] naming the setting.
    pub fn validate(&self) -> Result<(), TrainError> {
        let bad = |m: String| Err(config_error(m));
        let positive = [
            ("width", self.network.width),
            ("depth", self.network.depth),
            ("coarse_samples", self.sampling.coarse_samples),
            ("rays_per_step", self.optimizer.rays_per_step),
            ("chunk_rays", self.compute.chunk_rays),
            ("downscale", self.schedule.downscale as usize),
        ];
        if let Some((name, _)) = positive.iter().find(|(_, v)| *v == 0) {
            return bad(format!("{name} must be at least 1"));
        }
        let app = self.network.appearance;
        if app > nerf_model::MAX_APPEARANCE_DIM || (app > 0 && !self.network.view_directions) {
            return bad(format!(
                "appearance {app}: need at most {} and view_directions = true (the colour branch takes the codes)",
                nerf_model::MAX_APPEARANCE_DIM
            ));
        }
        let o = &self.optimizer;
        if !(o.learning_rate.is_finite() && o.learning_rate > 0.0) {
            return bad(format!(
                "learning_rate {} must be positive",
                o.learning_rate
            ));
        }
        if !(o.lr_decay_rate.is_finite() && o.lr_decay_rate > 0.0) {
            return bad(format!(
                "lr_decay_rate {} must be positive",
                o.lr_decay_rate
            ));
        }
        if !(o.cooldown.is_finite() && (0.0..=1.0).contains(&o.cooldown)) {
            return bad(format!(
                "cooldown {}: need a fraction of the budget in [0, 1] (0: none)",
                o.cooldown
            ));
        }
        if !(o.lr_decay_steps.is_finite() && o.lr_decay_steps >= 0.0) {
            return bad(format!(
                "lr_decay_steps {} must be >= 0 (0: decay over the budget)",
                o.lr_decay_steps
            ));
        }
        if !(o.pose_learning_rate.is_finite() && o.pose_learning_rate >= 0.0) {
            return bad(format!(
                "pose_learning_rate {} must be >= 0 (0: no pose refinement)",
                o.pose_learning_rate
            ));
        }
        let s = &self.schedule;
        if !(s.minutes >= 0.0 && s.minutes.is_finite()) {
            return bad(format!("minutes {} must be >= 0", s.minutes));
        }
        if !(0.0 < s.centre_crop_fraction && s.centre_crop_fraction <= 1.0) {
            return bad("centre_crop_fraction must lie in (0, 1]".into());
        }
        let p = &self.sampling;
        if !(p.near >= 0.0 && p.far >= 0.0) || (p.far > 0.0 && p.far <= p.near) {
            return bad(format!(
                "near {} and far {}: need 0 <= near < far (0 = from the data)",
                p.near, p.far
            ));
        }
        let oc = &self.occupancy;
        if oc.enabled && (oc.resolution == 0 || oc.max_samples == 0) {
            return bad("occupancy_resolution and max_samples must be at least 1".into());
        }
        if !(p.depth_loss.is_finite() && p.depth_loss >= 0.0) {
            return bad(format!(
                "depth_loss {}: need a finite number >= 0 (0: off)",
                p.depth_loss
            ));
        }
        if !(p.depth_rays.is_finite() && p.depth_rays > 0.0 && p.depth_rays <= 1.0) {
            return bad(format!(
                "depth_rays {}: need a fraction in (0, 1]",
                p.depth_rays
            ));
        }
        if !(p.distortion.is_finite() && p.distortion >= 0.0) {
            return bad(format!(
                "distortion {}: need a finite number >= 0",
                p.distortion
            ));
        }
        if !(oc.stop_transmittance.is_finite() && (0.0..1.0).contains(&oc.stop_transmittance)) {
            return bad(format!(
                "stop_transmittance {}: need 0 <= value < 1 (0 keeps every sample)",
                oc.stop_transmittance
            ));
        }
        if !(oc.min_alpha.is_finite() && (0.0..1.0).contains(&oc.min_alpha)) {
            return bad(format!(
                "min_alpha {}: need 0 <= value < 1 (0 keeps every sample)",
                oc.min_alpha
            ));
        }
        if !(oc.decay.is_finite() && oc.decay > 0.0 && oc.decay <= 1.0) {
            return bad(format!("decay {}: need 0 < decay <= 1", oc.decay));
        }
        if !(oc.cone.is_finite() && oc.cone > 0.0 && oc.cone <= 1.0) {
            return bad(format!("cone {}: need 0 < cone <= 1", oc.cone));
        }
        let e = &self.encoding;
        if e.position_frequencies == 0 && !e.include_input {
            return bad(
                "position_frequencies = 0 needs include_input = true (the unencoded model)".into(),
            );
        }
        Ok(())
    }

    /// The configuration as TOML in sections, each setting's documentation above it.
    ///
    /// # Errors
    /// [`TrainError::Config`] if a setting cannot be written (never for a valid config).
    pub fn to_documented_toml(&self) -> Result<String, TrainError> {
        let table = toml::Table::try_from(self)
            .map_err(|e| config_error(format!("cannot serialise the settings: {e}")))?;
        let mut out = String::from(
            "# nerf-rs training configuration. Edit and pass with --config, or override one\n\
             # setting with --set section.key=value (or --set key=value).\n",
        );
        let mut section = "";
        for field in FIELDS {
            let (sec, key) = field.path.split_once('.').unwrap_or(("", field.path));
            let value = match sec {
                "" => table.get(key),
                s => table.get(s).and_then(|t| t.get(key)),
            }
            .ok_or_else(|| {
                config_error(format!(
                    "setting {} missing from the serialised config",
                    field.path
                ))
            })?;
            if sec != section {
                out.push_str(&format!("\n[{sec}]\n"));
                section = sec;
            }
            out.push_str(&format!("\n# {}\n{key} = {value}\n", field.doc));
        }
        Ok(out)
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;

    fn leaves(table: &toml::Table) -> usize {
        table
            .values()
            .map(|v| match v {
                toml::Value::Table(t) => leaves(t),
                _ => 1,
            })
            .sum()
    }

    #[test]
    fn every_field_is_documented_and_the_file_reads_back() {
        for config in Preset::ALL.map(Preset::config) {
            let table = toml::Table::try_from(&config).unwrap();
            assert_eq!(leaves(&table), FIELDS.len());
            let text = config.to_documented_toml().unwrap();
            let back: TrainConfig = toml::from_str(&text).unwrap();
            assert_eq!(back, config);
            // A file of the flat layout merges to the same settings.
            let flat: String = FIELDS
                .iter()
                .map(|f| {
                    let (s, k) = f.path.split_once('.').unwrap_or(("", f.path));
                    let v = if s.is_empty() {
                        &table[k]
                    } else {
                        &table[s][k]
                    };
                    format!("{} = {v}\n", f.flat)
                })
                .collect();
            let merged = TrainConfig::tiny().merge(flat.parse().unwrap()).unwrap();
            assert_eq!(merged, config);
        }
    }

    #[test]
    fn an_occupancy_decay_outside_0_to_1_is_refused() {
        assert!(Preset::Fast.config().set("occupancy.decay=0.8").is_ok());
        for bad in ["0", "-0.1", "1.5", "nan"] {
            let e = Preset::Fast
                .config()
                .set(&format!("occupancy.decay={bad}"))
                .unwrap_err();
            assert!(e.to_string().contains("decay"), "{bad}: {e}");
        }
    }

    #[test]
    fn a_min_alpha_or_cooldown_outside_its_range_is_refused() {
        let fast = || Preset::Fast.config();
        assert!(fast().set("min_alpha=1e-3").is_ok());
        assert!(fast().set("cooldown=0.1").is_ok());
        for (key, bad) in [
            ("min_alpha", "-1e-4"),
            ("min_alpha", "1"),
            ("min_alpha", "nan"),
            ("cooldown", "-0.1"),
            ("cooldown", "1.5"),
            ("cooldown", "inf"),
        ] {
            let e = fast().set(&format!("{key}={bad}")).unwrap_err();
            assert!(e.to_string().contains(key), "{key}={bad}: {e}");
        }
    }

    #[test]
    fn overrides_apply_by_path_or_flat_key_and_typos_are_refused() {
        let c = TrainConfig::tiny()
            .set("width=64")
            .unwrap()
            .set("network.density=softplus")
            .unwrap()
            .set("skips = [1]")
            .unwrap()
            .set("occupancy_grid=true")
            .unwrap();
        assert_eq!(
            (c.network.width, c.network.density, c.network.skips.clone()),
            (64, DensityActivation::Softplus, vec![1])
        );
        assert!(c.occupancy.enabled);
        let err = TrainConfig::tiny().set("widht=64").unwrap_err().to_string();
        assert!(err.contains("unknown setting \"widht\""), "{err}");
        let err = TrainConfig::tiny()
            .set("width=\"wide\"")
            .unwrap_err()
            .to_string();
        assert!(err.contains("wrong type"), "{err}");
        assert!(TrainConfig::tiny().set("density=sigmoid").is_err());
        assert!(TrainConfig::tiny().set("width=0").is_err());
        assert!(Preset::from_name("huge").is_err());
    }

    #[test]
    fn settings_that_only_fit_together_are_taken_in_either_order() {
        let sets = |v: &[&str]| v.iter().map(|s| s.to_string()).collect::<Vec<_>>();
        let both = ["network.view_directions=false", "network.appearance=0"];
        // One at a time, the first of these is refused (the codes need the colour branch).
        assert!(TrainConfig::fast().set(both[0]).is_err());
        for order in [both, [both[1], both[0]]] {
            let c = TrainConfig::fast().set_all(&sets(&order)).unwrap();
            assert_eq!(
                (c.network.view_directions, c.network.appearance),
                (false, 0)
            );
        }
        // The later of two values for one key wins, as one --set after another.
        let c = TrainConfig::fast()
            .set_all(&sets(&["width=32", "network.width=48"]))
            .unwrap();
        assert_eq!(c.network.width, 48);
        // A combination still refused quotes every assignment.
        let err = TrainConfig::fast()
            .set_all(&sets(&["view_directions=false", "width=32"]))
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("--set \"view_directions=false\" --set \"width=32\"")
                && err.contains("view_directions"),
            "{err}"
        );
        // A malformed one is named alone, and none of the settings applies.
        let err = TrainConfig::fast()
            .set_all(&sets(&["width=32", "widht=64"]))
            .unwrap_err()
            .to_string();
        assert!(err.starts_with("--set \"widht=64\""), "{err}");
        assert!(TrainConfig::fast().set_all(&[]).is_ok());
    }

    #[test]
    fn random_background_reads_its_names_and_the_old_switch() {
        let get = |v: &str| {
            TrainConfig::tiny()
                .set(&format!("random_background={v}"))
                .map(|c| c.sampling.random_background)
        };
        assert_eq!(get("auto").unwrap(), RandomBackground::Auto);
        assert_eq!(get("on").unwrap(), RandomBackground::On);
        assert_eq!(get("true").unwrap(), RandomBackground::On);
        assert_eq!(get("false").unwrap(), RandomBackground::Off);
        let err = get("maybe").unwrap_err().to_string();
        assert!(err.contains("\"auto\", \"on\" or \"off\""), "{err}");
        // A settings file from before the setting: off.
        let mut table = toml::Table::try_from(Preset::Fast.config()).unwrap();
        table["sampling"]
            .as_table_mut()
            .unwrap()
            .remove("random_background");
        let old: TrainConfig = table.try_into().unwrap();
        assert_eq!(old.sampling.random_background, RandomBackground::Off);
        assert_eq!(
            Preset::Fast.config().sampling.random_background,
            RandomBackground::Auto
        );
    }

    #[test]
    fn random_background_applies_by_the_images_alpha() {
        let mut data = nerf_scene::dataset(&nerf_scene::SceneConfig {
            width: 4,
            height: 4,
            train_views: 1,
            test_views: 0,
            supersample: 1,
            ..Default::default()
        });
        let applies = |d: &nerf_data::Dataset| {
            [
                RandomBackground::Off,
                RandomBackground::Auto,
                RandomBackground::On,
            ]
            .map(|r| r.applies_to(d, true))
        };
        assert_eq!(applies(&data), [false, true, true]);
        // Not for the original network's rays, unless asked.
        assert!(!RandomBackground::Auto.applies_to(&data, false));
        assert!(RandomBackground::On.applies_to(&data, false));
        // Images with alpha whose alpha is not held: their targets could not follow.
        data.alphas.clear();
        assert_eq!(applies(&data), [false, false, false]);
        data.transparent = false;
        assert_eq!(applies(&data), [false, false, true]);
    }

    #[test]
    fn a_resumed_run_changes_only_its_schedule() {
        let c = Preset::Fast
            .config()
            .set_on_resume("learning_rate=2e-3")
            .unwrap()
            .set_on_resume("schedule.eval_every=50")
            .unwrap();
        assert_eq!(c.optimizer.learning_rate, 2e-3);
        assert_eq!(c.schedule.eval_every, 50);
        assert!(RESUMABLE.iter().all(|p| field_of(p).is_some()));
        let err = Preset::Fast
            .config()
            .set_on_resume("width=32")
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("keeps its checkpoint's network.width")
                && err.contains("optimizer.learning_rate"),
            "{err}"
        );
        let err = Preset::Fast
            .config()
            .set_on_resume("widht=32")
            .unwrap_err()
            .to_string();
        assert!(err.contains("unknown setting"), "{err}");
    }

    #[test]
    fn flat_json_of_old_checkpoints_reads() {
        let flat = serde_json::json!({
            "preset": "fast", "width": 32, "occupancy_grid": true, "position_encoding": "hash",
            "direction_encoding": "sh", "density": "softplus", "lanes": 2
        });
        let c = TrainConfig::from_flat_json(&flat).unwrap();
        assert_eq!(c.preset, Preset::Fast);
        assert_eq!((c.network.width, c.compute.lanes), (32, 2));
        assert!(TrainConfig::from_flat_json(&serde_json::json!({"bogus": 1})).is_err());
    }
}
