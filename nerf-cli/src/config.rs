//! Training configurations: presets, a documented TOML file (`RUN/config.toml`) and overrides.
//!
//! Precedence, lowest first: the preset, `--config FILE`, each `--set key=value`, then the
//! dedicated flags (`--steps`, `--minutes`, `--seed`, `--downscale`).

use std::path::Path;

use anyhow::{Context, Result, bail};
use serde::{Deserialize, Serialize};

/// Everything a training run is made of.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrainConfig {
    pub preset: String,
    pub width: usize,
    pub depth: usize,
    pub skips: Vec<usize>,
    pub colour_width: usize,
    pub view_directions: bool,
    pub position_frequencies: usize,
    pub direction_frequencies: usize,
    pub include_input: bool,
    pub coarse_samples: usize,
    pub fine_samples: usize,
    pub perturb: bool,
    pub raw_noise_std: f32,
    pub density: String,
    pub near: f64,
    pub far: f64,
    pub rays_per_step: usize,
    pub learning_rate: f64,
    pub lr_decay_rate: f64,
    pub lr_decay_steps: f64,
    #[serde(default = "default_beta2")]
    pub adam_beta2: f64,
    #[serde(default = "default_epsilon")]
    pub adam_epsilon: f64,
    pub seed: u64,
    pub steps: u64,
    pub minutes: f64,
    pub downscale: u32,
    pub log_every: u64,
    pub eval_every: u64,
    pub eval_views: usize,
    pub checkpoint_every: u64,
    pub centre_crop_steps: u64,
    pub centre_crop_fraction: f64,
    pub restart_check_step: u64,
    pub restart_min_psnr: f64,
    pub max_restarts: u32,
    pub lanes: usize,
    pub chunk_rays: usize,
    pub position_encoding: String,
    pub hash_levels: usize,
    pub hash_features: usize,
    pub hash_log2_table_size: u32,
    pub hash_base_resolution: u32,
    pub hash_finest_resolution: u32,
    pub direction_encoding: String,
    pub occupancy_grid: bool,
    pub occupancy_resolution: usize,
    pub occupancy_every: u64,
    pub occupancy_decay: f32,
    pub march_steps: usize,
    pub max_samples: usize,
    pub bounds_fraction: f64,
}

fn default_beta2() -> f64 {
    0.999
}

fn default_epsilon() -> f64 {
    1e-7
}

/// One line of documentation per field, in file order.
pub const FIELD_DOCS: &[(&str, &str)] = &[
    ("preset", "The preset this configuration started from."),
    ("width", "Width of the network's trunk layers."),
    ("depth", "Number of trunk layers."),
    (
        "skips",
        "Trunk layers after which the encoded position is concatenated again (the original: [4]).",
    ),
    (
        "colour_width",
        "Width of the colour branch's hidden layer (view-direction networks).",
    ),
    (
        "view_directions",
        "Whether colour depends on the view direction (a separate direction input and branch).",
    ),
    (
        "position_frequencies",
        "Octaves L of the positional encoding of positions (0 with include_input: unencoded).",
    ),
    (
        "direction_frequencies",
        "Octaves of the encoding of view directions.",
    ),
    (
        "include_input",
        "Whether encodings keep the raw input in front of the sines and cosines.",
    ),
    (
        "coarse_samples",
        "Stratified samples per ray (coarse network).",
    ),
    (
        "fine_samples",
        "Hierarchical samples per ray drawn from the coarse weights; 0: no fine network.",
    ),
    (
        "perturb",
        "Jitter stratified samples during training (the original's perturb = 1).",
    ),
    (
        "raw_noise_std",
        "Std of the noise added to raw density in training (the original's regulariser; 0 = off).",
    ),
    (
        "density",
        "Raw density to sigma: \"relu\" (the original) or \"softplus\".",
    ),
    ("near", "Near bound along rays; 0 = from the dataset."),
    ("far", "Far bound along rays; 0 = from the dataset."),
    (
        "rays_per_step",
        "Rays per optimisation step, drawn across all training images.",
    ),
    ("learning_rate", "Adam's learning rate at step 0."),
    (
        "lr_decay_rate",
        "Learning rate factor per lr_decay_steps (exponential decay, as the original).",
    ),
    (
        "lr_decay_steps",
        "Steps over which lr_decay_rate applies once.",
    ),
    (
        "adam_beta2",
        "Adam's second-moment decay (instant-ngp uses 0.99 for its hash tables).",
    ),
    (
        "adam_epsilon",
        "Adam's epsilon, added to sqrt(v) (instant-ngp: 1e-15).",
    ),
    (
        "seed",
        "Seed of the initialisation and of every random draw (restarts use seed + 1, + 2, ...).",
    ),
    ("steps", "Steps to train in total; 0 = until `minutes`."),
    (
        "minutes",
        "Training time budget in minutes (steps only; evaluation and checkpoints are not counted); 0 = until `steps`.",
    ),
    (
        "downscale",
        "Integer image downscale at load (area average; 8 turns 800x800 into 100x100).",
    ),
    ("log_every", "Write a row to log.csv every this many steps."),
    (
        "eval_every",
        "Render eval_views held-out views and log their PSNR every this many steps (0 = never).",
    ),
    (
        "eval_views",
        "Held-out views rendered for the periodic PSNR.",
    ),
    (
        "checkpoint_every",
        "Write RUN/checkpoint.npz every this many steps (also at the end and on Ctrl-C).",
    ),
    (
        "centre_crop_steps",
        "For this many first steps draw rays only from the image centre (the original's precrop).",
    ),
    (
        "centre_crop_fraction",
        "Side of the centre crop as a fraction of the image (the original: 0.5).",
    ),
    (
        "restart_check_step",
        "At this step, restart from a fresh initialisation if held-out PSNR is below restart_min_psnr (0 = never).",
    ),
    (
        "restart_min_psnr",
        "Held-out PSNR (dB) a run must reach by restart_check_step.",
    ),
    ("max_restarts", "How many times a run may restart."),
    (
        "lanes",
        "Parallel slices of each batch; fixes the gradient summation order (0 = one per hardware thread at the first start).",
    ),
    (
        "chunk_rays",
        "Rays per network call inside a lane (bounds memory).",
    ),
    (
        "position_encoding",
        "\"frequency\" (the original's sines and cosines) or \"hash\" (instant-ngp's multiresolution hash grid over the scene box).",
    ),
    ("hash_levels", "Hash grid levels L."),
    ("hash_features", "Features per hash grid entry F."),
    (
        "hash_log2_table_size",
        "Hash grid table size per level, log2 (T).",
    ),
    ("hash_base_resolution", "Coarsest hash grid resolution."),
    ("hash_finest_resolution", "Finest hash grid resolution."),
    (
        "direction_encoding",
        "\"frequency\" (direction_frequencies octaves) or \"sh\" (spherical harmonics, degree 4).",
    ),
    (
        "occupancy_grid",
        "March rays through an occupancy grid over the scene box (skips empty space; no fine network) instead of stratified + hierarchical sampling.",
    ),
    ("occupancy_resolution", "Occupancy grid cells per side."),
    (
        "occupancy_every",
        "Update the occupancy grid from the network's density every this many steps.",
    ),
    (
        "occupancy_decay",
        "Decay of a cell's density estimate per update.",
    ),
    (
        "march_steps",
        "Marching steps across the scene box's diagonal (sets the step length); 0 = one pixel's footprint at the box centre, from the training cameras.",
    ),
    (
        "max_samples",
        "At most this many samples per ray when marching.",
    ),
    (
        "bounds_fraction",
        "The scene box holds what at least this fraction of the training cameras see.",
    ),
];

impl TrainConfig {
    /// The seed blog's defaults ("NeRF from Nothing"): 2 x 128 networks with view
    /// directions, L = 10 / 4, 64 + 64 samples, centre crop for the first steps and a
    /// restart when held-out PSNR is still below 10 dB after 100 steps. Two departures,
    /// chosen by measurement on 2 cores (README): 1024 rays per step instead of 16384 (more
    /// steps per minute), and a learning rate of 5e-3 decaying 10x per 5000 steps instead of
    /// 5e-4 (lego at 100x100 after 3 minutes: 21.2 dB against 17.9 dB).
    pub fn tiny() -> Self {
        Self {
            preset: "tiny".into(),
            width: 128,
            depth: 2,
            skips: vec![],
            colour_width: 64,
            view_directions: true,
            position_frequencies: 10,
            direction_frequencies: 4,
            include_input: true,
            coarse_samples: 64,
            fine_samples: 64,
            perturb: true,
            raw_noise_std: 0.0,
            density: "relu".into(),
            near: 0.0,
            far: 0.0,
            rays_per_step: 1024,
            learning_rate: 5e-3,
            lr_decay_rate: 0.1,
            lr_decay_steps: 5000.0,
            adam_beta2: default_beta2(),
            adam_epsilon: default_epsilon(),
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
            lanes: 0,
            chunk_rays: 256,
            position_encoding: "frequency".into(),
            hash_levels: 16,
            hash_features: 2,
            hash_log2_table_size: 17,
            hash_base_resolution: 16,
            hash_finest_resolution: 512,
            direction_encoding: "frequency".into(),
            occupancy_grid: false,
            occupancy_resolution: 64,
            occupancy_every: 16,
            occupancy_decay: 0.95,
            march_steps: 0,
            max_samples: 512,
            bounds_fraction: 0.5,
        }
    }

    /// What the scene requires, on a CPU: instant-ngp's hash grid (16 levels x 2 features,
    /// 2^17 entries, resolutions 16 to 512) over a box from the cameras, a one-layer 64-wide
    /// density network and a colour branch of 64 on degree-4 spherical harmonics, rays
    /// marched through a 64^3 occupancy grid at a step of one pixel's footprint (measured: at
    /// lego 200x200, 1/128 of the box diagonal, 3.5 pixels, held out 27.0 dB in 10 minutes;
    /// the footprint, 29.9 dB), no fine network,
    /// 2048 rays per step at a learning rate of 1e-2 (instant-ngp's).
    pub fn fast() -> Self {
        Self {
            preset: "fast".into(),
            width: 64,
            depth: 1,
            skips: vec![],
            colour_width: 64,
            view_directions: true,
            fine_samples: 0,
            density: "softplus".into(),
            rays_per_step: 2048,
            learning_rate: 1e-2,
            lr_decay_steps: 10_000.0,
            eval_every: 100,
            centre_crop_steps: 0,
            restart_check_step: 0,
            position_encoding: "hash".into(),
            direction_encoding: "sh".into(),
            occupancy_grid: true,
            ..Self::tiny()
        }
    }

    /// The original NeRF: 8 x 256 with a skip after layer 4, view directions, 64 + 128
    /// samples, 1024 rays per step, raw density noise 1, centre crop for 500 steps.
    pub fn paper() -> Self {
        Self {
            preset: "paper".into(),
            width: 256,
            depth: 8,
            skips: vec![4],
            colour_width: 128,
            coarse_samples: 64,
            fine_samples: 128,
            raw_noise_std: 1.0,
            centre_crop_steps: 500,
            eval_every: 100,
            checkpoint_every: 100,
            restart_check_step: 0,
            learning_rate: 5e-4,
            lr_decay_steps: 250_000.0,
            ..Self::tiny()
        }
    }

    pub fn preset(name: &str) -> Result<Self> {
        match name {
            "tiny" => Ok(Self::tiny()),
            "paper" => Ok(Self::paper()),
            "fast" => Ok(Self::fast()),
            other => bail!("unknown preset {other:?}: the presets are tiny, fast, paper"),
        }
    }

    /// Applies a TOML file's fields over this configuration.
    pub fn merge_file(self, path: &Path) -> Result<Self> {
        let text = std::fs::read_to_string(path)
            .with_context(|| format!("{}: cannot read", path.display()))?;
        let table: toml::Table = text
            .parse()
            .with_context(|| format!("{}: not a TOML file", path.display()))?;
        self.merge(table)
            .with_context(|| format!("{}", path.display()))
    }

    /// Applies `key=value` (a TOML value: `width=64`, `skips=[2]`, `density="softplus"`;
    /// a bare word is taken as a string).
    pub fn set(self, assignment: &str) -> Result<Self> {
        let Some((key, value)) = assignment.split_once('=') else {
            bail!("--set {assignment:?}: expected key=value");
        };
        let (key, value) = (key.trim(), value.trim());
        let parsed: toml::Table = format!("{key} = {value}")
            .parse()
            .or_else(|_| format!("{key} = {value:?}").parse())
            .with_context(|| format!("--set {assignment:?}: not a TOML value"))?;
        self.merge(parsed)
            .with_context(|| format!("--set {assignment:?}"))
    }

    fn merge(self, overrides: toml::Table) -> Result<Self> {
        let mut table = toml::Table::try_from(&self)?;
        for (k, v) in overrides {
            if !table.contains_key(&k) {
                let known: Vec<&str> = FIELD_DOCS.iter().map(|(n, _)| *n).collect();
                bail!(
                    "unknown setting {k:?} (the settings are: {})",
                    known.join(", ")
                );
            }
            table.insert(k, v);
        }
        let merged: Self = table.try_into().context("wrong type for a setting")?;
        merged.validate()?;
        Ok(merged)
    }

    pub fn validate(&self) -> Result<()> {
        let positive = [
            ("width", self.width),
            ("depth", self.depth),
            ("coarse_samples", self.coarse_samples),
            ("rays_per_step", self.rays_per_step),
            ("chunk_rays", self.chunk_rays),
            ("downscale", self.downscale as usize),
        ];
        if let Some((name, _)) = positive.iter().find(|(_, v)| *v == 0) {
            bail!("{name} must be at least 1");
        }
        if !(self.learning_rate.is_finite() && self.learning_rate > 0.0) {
            bail!("learning_rate {} must be positive", self.learning_rate);
        }
        if !["relu", "softplus"].contains(&self.density.as_str()) {
            bail!("density {:?}: use \"relu\" or \"softplus\"", self.density);
        }
        if !(self.minutes >= 0.0 && self.minutes.is_finite()) {
            bail!("minutes {} must be >= 0", self.minutes);
        }
        if !(0.0 < self.centre_crop_fraction && self.centre_crop_fraction <= 1.0) {
            bail!("centre_crop_fraction must lie in (0, 1]");
        }
        if self.near < 0.0 || self.far < 0.0 || (self.far > 0.0 && self.far <= self.near) {
            bail!(
                "near {} and far {}: need 0 <= near < far (0 = from the data)",
                self.near,
                self.far
            );
        }
        if !["frequency", "hash"].contains(&self.position_encoding.as_str()) {
            bail!(
                "position_encoding {:?}: use \"frequency\" or \"hash\"",
                self.position_encoding
            );
        }
        if !["frequency", "sh"].contains(&self.direction_encoding.as_str()) {
            bail!(
                "direction_encoding {:?}: use \"frequency\" or \"sh\"",
                self.direction_encoding
            );
        }
        if self.occupancy_grid && (self.occupancy_resolution == 0 || self.max_samples == 0) {
            bail!("occupancy_resolution and max_samples must be at least 1");
        }
        if self.position_frequencies == 0 && !self.include_input {
            bail!("position_frequencies = 0 needs include_input = true (the unencoded model)");
        }
        Ok(())
    }

    /// The configuration as TOML with each field's documentation above it.
    pub fn to_documented_toml(&self) -> Result<String> {
        let table = toml::Table::try_from(self)?;
        let mut out = String::from(
            "# nerf-rs training configuration. Edit and pass with --config, or override one\n\
             # field with --set key=value.\n",
        );
        for (key, doc) in FIELD_DOCS {
            let value = table
                .get(*key)
                .with_context(|| format!("field {key} missing from the serialised config"))?;
            out.push_str(&format!("\n# {doc}\n{key} = {value}\n"));
        }
        Ok(out)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_field_is_documented_and_the_file_reads_back() {
        for config in [
            TrainConfig::tiny(),
            TrainConfig::paper(),
            TrainConfig::fast(),
        ] {
            let table = toml::Table::try_from(&config).unwrap();
            assert_eq!(table.len(), FIELD_DOCS.len());
            let text = config.to_documented_toml().unwrap();
            let back: TrainConfig = toml::from_str(&text).unwrap();
            assert_eq!(back, config);
        }
    }

    #[test]
    fn overrides_apply_and_typos_are_refused() {
        let c = TrainConfig::tiny()
            .set("width=64")
            .unwrap()
            .set("density=softplus")
            .unwrap()
            .set("skips = [1]")
            .unwrap();
        assert_eq!(
            (c.width, c.density.as_str(), c.skips.clone()),
            (64, "softplus", vec![1])
        );
        let err = TrainConfig::tiny().set("widht=64").unwrap_err();
        assert!(
            format!("{err:#}").contains("unknown setting \"widht\""),
            "{err:#}"
        );
        let err = TrainConfig::tiny().set("width=\"wide\"").unwrap_err();
        assert!(format!("{err:#}").contains("wrong type"), "{err:#}");
        assert!(TrainConfig::tiny().set("density=sigmoid").is_err());
        assert!(TrainConfig::preset("huge").is_err());
    }
}
