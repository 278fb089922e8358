//! `nerf train`: the training loop around `nerf_render::train_step`, with held-out
//! evaluation, log.csv and curve.png, atomic checkpoints, resume, restarts and Ctrl-C.

use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Instant;

use anyhow::{Context, Result, bail};
use nerf_colmap::{Dataset, LoadOptions};
use nerf_encoding::HashGridConfig;
use nerf_mlp::{Adam, AdamConfig, ExponentialDecay, Mlp, MlpConfig};
use nerf_render::{Ray, RenderConfig, TrainWorkspace, pixel_ray, ray_rng, train_step};
use rand::Rng;
use serde::{Deserialize, Serialize};

use crate::config::TrainConfig;
use crate::run::{MarchConfig, Run, RunConfig, checkpoint_path};

#[derive(Debug, clap::Args)]
pub struct TrainArgs {
    /// The dataset: a Blender scene folder, a transforms.json, a tiny NeRF npz, an LLFF folder
    /// or a COLMAP model folder (with images/ beside it).
    #[arg(long)]
    pub data: PathBuf,
    /// The run folder (checkpoint.npz, config.toml, log.csv, curve.png).
    #[arg(long)]
    pub out: PathBuf,
    /// Starting configuration: tiny or paper.
    #[arg(long, default_value = "tiny")]
    pub preset: String,
    /// A TOML file of settings over the preset (see RUN/config.toml for every field).
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// One setting, `key=value` (repeatable), over the preset and --config.
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub set: Vec<String>,
    /// Image downscale factor.
    #[arg(long)]
    pub downscale: Option<u32>,
    /// Total steps to train.
    #[arg(long)]
    pub steps: Option<u64>,
    /// Training time budget in minutes (training steps only).
    #[arg(long)]
    pub minutes: Option<f64>,
    /// Seed.
    #[arg(long)]
    pub seed: Option<u64>,
    /// Continue the run in --out from its checkpoint (its config; --steps and --minutes may
    /// extend the budget).
    #[arg(long)]
    pub resume: bool,
}

/// What the checkpoint remembers of the training.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct TrainState {
    pub config: TrainConfig,
    /// Steps done since the last (re)start.
    pub step: u64,
    /// Restarts so far; the current seed is `config.seed + restarts`.
    pub restarts: u32,
    /// Training seconds so far (steps only), across restarts and resumes.
    pub seconds: f64,
    pub lanes: usize,
    pub data: PathBuf,
    /// The loss watch of the current (re)start.
    #[serde(default)]
    pub watch: LossWatch,
}

/// Watches the loss for a blow-up: a learning rate far too high saturates the network (the
/// loss jumps up and stays) or sends it to NaN. The smoothed loss is compared with the first
/// step's and with the best seen; below 1e-3 (30 dB) nothing counts as a blow-up.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct LossWatch {
    /// The first step's loss.
    pub first: Option<f64>,
    /// Exponential moving average of the loss (weight 0.2 on the newest step).
    pub smoothed: Option<f64>,
    /// The lowest smoothed loss so far.
    pub best: Option<f64>,
    /// Steps watched.
    pub steps: u64,
}

impl LossWatch {
    /// Steps before a blow-up can be called.
    const WARM_UP: u64 = 10;
    /// Losses below this never count as a blow-up.
    pub const FLOOR: f64 = 1e-3;

    /// Takes one step's loss; a description of the blow-up if there is one.
    pub fn observe(&mut self, loss: f64) -> Option<String> {
        let first = *self.first.get_or_insert(loss);
        let smoothed = self.smoothed.map_or(loss, |s| 0.8 * s + 0.2 * loss);
        self.smoothed = Some(smoothed);
        let best = self.best.map_or(smoothed, |b| b.min(smoothed));
        self.best = Some(best);
        self.steps += 1;
        if self.steps < Self::WARM_UP || smoothed < Self::FLOOR {
            return None;
        }
        if smoothed > 1.5 * first {
            Some(format!(
                "the loss rose from {first:.5} at the first step to {smoothed:.5} (smoothed)"
            ))
        } else if smoothed > 5.0 * best {
            Some(format!(
                "the loss rose from its best {best:.5} to {smoothed:.5} (smoothed)"
            ))
        } else {
            None
        }
    }

    /// Whether the loss looks healthy enough to checkpoint (no blow-up under way).
    pub fn healthy(&self) -> bool {
        match (self.first, self.smoothed, self.best) {
            (Some(first), Some(s), Some(best)) => {
                s < Self::FLOOR || (s <= 1.2 * first && s <= 2.0 * best)
            }
            _ => true,
        }
    }
}

/// One row of log.csv.
#[derive(Debug, Clone, PartialEq)]
pub struct LogRow {
    pub step: u64,
    pub seconds: f64,
    pub loss: f64,
    pub train_psnr: f64,
    pub heldout_psnr: Option<f64>,
    pub learning_rate: f64,
    pub restart: u32,
    /// Network queries per ray in the step (coarse plus fine, or marched samples).
    pub samples_per_ray: f64,
}

pub const LOG_HEADER: &str =
    "step,seconds,loss,train_psnr,heldout_psnr,learning_rate,restart,samples_per_ray";

impl LogRow {
    fn to_csv(&self) -> String {
        format!(
            "{},{:.3},{:.8},{:.4},{},{:.6e},{},{:.2}",
            self.step,
            self.seconds,
            self.loss,
            self.train_psnr,
            self.heldout_psnr
                .map_or(String::new(), |p| format!("{p:.4}")),
            self.learning_rate,
            self.restart,
            self.samples_per_ray
        )
    }

    pub fn parse(line: &str) -> Option<Self> {
        let f: Vec<&str> = line.split(',').collect();
        if f.len() != 8 {
            return None;
        }
        Some(Self {
            step: f[0].parse().ok()?,
            seconds: f[1].parse().ok()?,
            loss: f[2].parse().ok()?,
            train_psnr: f[3].parse().ok()?,
            heldout_psnr: if f[4].is_empty() {
                None
            } else {
                Some(f[4].parse().ok()?)
            },
            learning_rate: f[5].parse().ok()?,
            restart: f[6].parse().ok()?,
            samples_per_ray: f[7].parse().ok()?,
        })
    }
}

/// The rows of a log.csv (unparsable lines skipped).
pub fn read_log(path: &Path) -> Vec<LogRow> {
    std::fs::read_to_string(path)
        .map(|t| t.lines().skip(1).filter_map(LogRow::parse).collect())
        .unwrap_or_default()
}

/// Networks (and a hash grid) for a configuration, initialised from `seed`.
fn fresh_run(config: &TrainConfig, run_config: RunConfig, seed: u64) -> Result<Run> {
    let pe = |l: usize| 3 * (usize::from(config.include_input) + 2 * l);
    let position_dim = match &run_config.hash_grid {
        Some(h) => h.levels * h.features,
        None => pe(config.position_frequencies),
    };
    let direction_dim = match (config.view_directions, run_config.spherical_harmonics) {
        (false, _) => 0,
        (true, Some(degree)) => degree * degree,
        (true, None) => pe(config.direction_frequencies),
    };
    let mlp_config = MlpConfig {
        position_dim,
        direction_dim,
        width: config.width,
        depth: config.depth,
        skips: config.skips.clone(),
        colour_width: config.colour_width,
        ..MlpConfig::original(0, 0)
    };
    let coarse = Mlp::new(mlp_config.clone(), seed.wrapping_mul(2))?;
    let fine = if config.fine_samples > 0 && !config.occupancy_grid {
        Some(Mlp::new(mlp_config, seed.wrapping_mul(2).wrapping_add(1))?)
    } else {
        None
    };
    Run::with_seed(
        run_config,
        coarse,
        fine,
        seed.wrapping_mul(2).wrapping_add(7),
    )
}

fn fresh_adam(config: &TrainConfig, run: &Run) -> Result<[Option<Adam<f32>>; 3]> {
    let adam = AdamConfig {
        learning_rate: config.learning_rate,
        beta2: config.adam_beta2,
        epsilon: config.adam_epsilon,
        ..AdamConfig::default()
    };
    let encoding = run.position_encoding.num_params();
    Ok([
        Some(Adam::new(adam, run.coarse.num_params())?),
        match &run.fine {
            Some(f) => Some(Adam::new(adam, f.num_params())?),
            None => None,
        },
        if encoding > 0 {
            Some(Adam::new(adam, encoding)?)
        } else {
            None
        },
    ])
}

/// The width of one training pixel at the scene box's centre, in model units: the median
/// over the training cameras of distance / focal length. Marching at this step samples the
/// scene as finely as the images resolve it, and no finer.
fn pixel_footprint(
    data: &Dataset,
    train_views: &[usize],
    scale: f64,
    aabb: &nerf_render::Aabb,
) -> f32 {
    let centre: [f64; 3] = std::array::from_fn(|i| 0.5 * f64::from(aabb.min[i] + aabb.max[i]));
    let mut widths: Vec<f64> = train_views
        .iter()
        .map(|&i| {
            let v = &data.views[i];
            let p = v.c2w.position().coords * scale;
            let d =
                ((p.x - centre[0]).powi(2) + (p.y - centre[1]).powi(2) + (p.z - centre[2]).powi(2))
                    .sqrt();
            d / v.intrinsics.fx.min(v.intrinsics.fy)
        })
        .filter(|w| w.is_finite() && *w > 0.0)
        .collect();
    widths.sort_by(f64::total_cmp);
    match widths.get(widths.len() / 2) {
        Some(&w) => w as f32,
        None => aabb.diagonal() / 128.0,
    }
}

/// The run settings for a configuration on a dataset: bounds, encodings, marching.
fn run_config_for(c: &TrainConfig, data: &Dataset, train_views: &[usize]) -> Result<RunConfig> {
    let near = if c.near > 0.0 { c.near } else { data.near };
    let far = if c.far > 0.0 { c.far } else { data.far };
    // Everything below is in model units.
    let scale = crate::run::scene_scale_for(far);
    let (near, far) = (near * scale, far * scale);
    let needs_box = c.position_encoding == "hash" || c.occupancy_grid;
    let aabb = if needs_box {
        let cameras: Vec<_> = train_views
            .iter()
            .map(|&i| {
                let v = &data.views[i];
                (crate::run::scaled_pose(&v.c2w, scale), v.intrinsics)
            })
            .collect();
        Some(nerf_render::scene_bounds(
            &cameras,
            near,
            far,
            c.bounds_fraction,
        )?)
    } else {
        None
    };
    let hash_grid = match (&aabb, c.position_encoding.as_str()) {
        (Some(b), "hash") => Some(HashGridConfig {
            levels: c.hash_levels,
            features: c.hash_features,
            log2_table_size: c.hash_log2_table_size,
            base_resolution: c.hash_base_resolution,
            finest_resolution: c.hash_finest_resolution,
            aabb_min: b.min.map(f64::from),
            aabb_max: b.max.map(f64::from),
        }),
        _ => None,
    };
    let march = match &aabb {
        Some(b) if c.occupancy_grid => Some(MarchConfig {
            aabb_min: b.min,
            aabb_max: b.max,
            resolution: c.occupancy_resolution,
            step: if c.march_steps > 0 {
                b.diagonal() / c.march_steps as f32
            } else {
                pixel_footprint(data, train_views, scale, b)
            },
            max_samples: c.max_samples,
        }),
        _ => None,
    };
    Ok(RunConfig {
        position_frequencies: c.position_frequencies,
        direction_frequencies: c.direction_frequencies,
        include_input: c.include_input,
        near: near as f32,
        far: far as f32,
        coarse_samples: c.coarse_samples,
        fine_samples: if c.occupancy_grid { 0 } else { c.fine_samples },
        background: data.background,
        pixel_offset: nerf_render::PIXEL_CENTRE,
        density: c.density.clone(),
        hash_grid,
        spherical_harmonics: (c.direction_encoding == "sh").then_some(4),
        march,
        scene_scale: scale,
    })
}

/// The training and held-out views of a dataset: its `train` and `test` splits, else every
/// 8th view held out.
pub fn split_views(data: &Dataset) -> (Vec<usize>, Vec<usize>) {
    let test: Vec<usize> = data.splits.get("test").cloned().unwrap_or_default();
    let train: Vec<usize> = match data.splits.get("train") {
        Some(t) if !t.is_empty() => t.clone(),
        _ => (0..data.views.len())
            .filter(|i| !test.contains(i))
            .collect(),
    };
    if test.is_empty() {
        let held: Vec<usize> = train.iter().copied().step_by(8).collect();
        let rest = train.into_iter().filter(|i| !held.contains(i)).collect();
        return (rest, held);
    }
    (train, test)
}

/// Everything the loop works on.
pub struct Trainer {
    pub run: Run,
    pub adam: [Option<Adam<f32>>; 3],
    pub state: TrainState,
    pub data: Dataset,
    pub train_views: Vec<usize>,
    pub heldout_views: Vec<usize>,
    pub log: Vec<LogRow>,
    pub dir: PathBuf,
    workspace: TrainWorkspace,
    /// The step of the last checkpoint written (or resumed from) by this process.
    saved_step: Option<(u32, u64)>,
}

impl Trainer {
    fn render_config(&self) -> RenderConfig {
        RenderConfig {
            perturb: self.state.config.perturb,
            raw_noise_std: self.state.config.raw_noise_std,
            chunk_rays: self.state.config.chunk_rays,
            ..self.run.render_config()
        }
    }

    fn seed(&self) -> u64 {
        self.state
            .config
            .seed
            .wrapping_add(u64::from(self.state.restarts))
    }

    /// The step's rays and target colours: pixels drawn uniformly over the training images
    /// (inside the centre crop during the first steps).
    fn batch(&self) -> (Vec<Ray>, Vec<[f32; 3]>) {
        let c = &self.state.config;
        let mut rng = ray_rng(self.seed() ^ 0x00ba_7c4e_5eed, self.state.step);
        let crop = self.state.step < c.centre_crop_steps;
        let mut rays = Vec::with_capacity(c.rays_per_step);
        let mut targets = Vec::with_capacity(c.rays_per_step);
        let offset = self.run.config.pixel_offset;
        let mut misses = 0usize;
        while rays.len() < c.rays_per_step {
            let view = self.train_views[rng.random_range(0..self.train_views.len())];
            let v = &self.data.views[view];
            let (w, h) = (v.intrinsics.width, v.intrinsics.height);
            let range = |n: u32| {
                if crop {
                    let side = ((f64::from(n) * c.centre_crop_fraction).round() as u32).max(1);
                    let start = (n - side) / 2;
                    start..start + side
                } else {
                    0..n
                }
            };
            let x = rng.random_range(range(w));
            let y = rng.random_range(range(h));
            match pixel_ray(&self.run.to_model(&v.c2w), &v.intrinsics, x, y, offset) {
                Some(ray) => {
                    let img = &self.data.images[view];
                    let (x, y) = (x as usize, y as usize);
                    rays.push(ray);
                    targets.push([img[[y, x, 0]], img[[y, x, 1]], img[[y, x, 2]]]);
                }
                // A pixel whose distortion cannot be inverted; give up on pathological
                // cameras rather than loop forever.
                None => {
                    misses += 1;
                    if misses > 100 * c.rays_per_step {
                        break;
                    }
                }
            }
        }
        (rays, targets)
    }

    /// Mean PSNR of the first `eval_views` held-out views.
    pub fn heldout_psnr(&self) -> Result<f64> {
        let views: Vec<usize> = self
            .heldout_views
            .iter()
            .take(self.state.config.eval_views.max(1))
            .copied()
            .collect();
        let mut sum = 0.0;
        for &i in &views {
            let v = &self.data.views[i];
            let r = self.run.render(&v.c2w, &v.intrinsics, 1)?;
            sum += nerf_metrics::psnr(&r.rgb.view(), &self.data.images[i].view())?;
        }
        Ok(sum / views.len() as f64)
    }

    /// One optimisation step; the loss statistics.
    fn step(&mut self) -> Result<nerf_render::StepStats> {
        let (rays, targets) = self.batch();
        if rays.is_empty() {
            bail!(
                "no pixel of the training images gives a valid ray (check the camera distortion)"
            );
        }
        let config = self.render_config();
        let seed = self
            .seed()
            .wrapping_mul(0x9e37_79b9_7f4a_7c15)
            .wrapping_add(self.state.step);
        let stats = {
            let coarse = self.run.field(&self.run.coarse);
            let fine = self.run.fine.as_ref().map(|f| self.run.field(f));
            train_step(
                &coarse,
                fine.as_ref(),
                &rays,
                &targets,
                &config,
                seed,
                &mut self.workspace,
            )
        };
        let stats = stats.map_err(|e| diverged(self, &e.to_string()))?;
        if !stats.loss.is_finite() {
            return Err(diverged(self, &format!("the loss is {}", stats.loss)));
        }
        if let Some(blow_up) = self.state.watch.observe(stats.loss) {
            return Err(diverged(self, &blow_up));
        }
        let lr = self.learning_rate();
        let [adam_c, adam_f, adam_e] = &mut self.adam;
        let (Some(adam_c), ws) = (adam_c.as_mut(), &mut self.workspace) else {
            bail!("internal: no optimizer state");
        };
        // The encoding is shared by the coarse and fine fields.
        if !ws.fine.position_encoding.is_empty() {
            let fine = std::mem::take(&mut ws.fine.position_encoding);
            for (a, b) in ws.coarse.position_encoding.iter_mut().zip(&fine) {
                *a += b;
            }
        }
        let result = adam_c
            .step(self.run.coarse.params_mut(), &ws.coarse.mlp, lr)
            .and_then(|()| match (&mut self.run.fine, adam_f.as_mut()) {
                (Some(f), Some(a)) => a.step(f.params_mut(), &ws.fine.mlp, lr),
                _ => Ok(()),
            })
            .and_then(|()| match adam_e.as_mut() {
                Some(a) => a.step_sparse(
                    self.run.position_encoding.params_mut(),
                    &ws.coarse.position_encoding,
                    lr,
                ),
                None => Ok(()),
            });
        if let Err(e) = result {
            return Err(diverged(self, &e.to_string()));
        }
        self.state.step += 1;
        let every = self.state.config.occupancy_every.max(1);
        if self.run.marcher.is_some() && self.state.step.is_multiple_of(every) {
            self.update_occupancy()?;
        }
        Ok(stats)
    }

    /// Re-estimates the occupancy grid from the network's density at one random point per
    /// cell (seeded by the step).
    fn update_occupancy(&mut self) -> Result<()> {
        let Some(marcher) = self.run.marcher.clone() else {
            return Ok(());
        };
        let mut rng = ray_rng(self.seed() ^ 0x0cc0_9a4c, self.state.step);
        let points = marcher.grid.sample_points(&mut rng);
        let sigma = crate::run::densities(&self.run, &points)?;
        let decay = self.state.config.occupancy_decay;
        if let Some(m) = self.run.marcher.as_mut() {
            Arc::make_mut(m)
                .grid
                .update(&sigma, decay)
                .map_err(|e| diverged(self, &e.to_string()))?;
        }
        // An empty grid leaves no sample to train: final, unless the images are all
        // background and the loss says so.
        let empty = self
            .run
            .marcher
            .as_ref()
            .is_some_and(|m| m.grid.occupancy() == 0.0);
        let loss = self.state.watch.smoothed.unwrap_or(1.0);
        if empty && loss >= LossWatch::FLOOR {
            return Err(diverged_at(
                self,
                self.state.step,
                &format!(
                    "the density collapsed: every cell of the occupancy grid fell below the threshold, so no sample is left to train, while the loss is {loss:.5}"
                ),
            ));
        }
        Ok(())
    }

    fn learning_rate(&self) -> f64 {
        ExponentialDecay {
            initial: self.state.config.learning_rate,
            rate: self.state.config.lr_decay_rate,
            decay_steps: self.state.config.lr_decay_steps,
        }
        .learning_rate(self.state.step)
    }

    pub fn save(&mut self) -> Result<()> {
        self.run.save_state(
            &self.dir,
            self.adam.clone(),
            serde_json::to_value(&self.state)?,
        )?;
        self.saved_step = Some((self.state.restarts, self.state.step));
        Ok(())
    }

    /// Fresh networks from the next seed.
    fn restart(&mut self) -> Result<()> {
        self.state.restarts += 1;
        self.state.step = 0;
        self.state.watch = LossWatch::default();
        let seed = self.seed();
        self.run = fresh_run(&self.state.config, self.run.config.clone(), seed)?;
        self.adam = fresh_adam(&self.state.config, &self.run)?;
        Ok(())
    }
}

/// A divergence during the step under way.
fn diverged(t: &Trainer, cause: &str) -> anyhow::Error {
    diverged_at(t, t.state.step + 1, cause)
}

fn diverged_at(t: &Trainer, step: u64, cause: &str) -> anyhow::Error {
    let ckpt = checkpoint_path(&t.dir);
    let kept = match t.saved_step {
        Some((restart, step)) if ckpt.is_file() => format!(
            "the last good checkpoint {} (step {step}, restart {restart}) is kept",
            ckpt.display()
        ),
        _ if ckpt.is_file() => format!("the checkpoint {} is kept", ckpt.display()),
        _ => "no checkpoint had been written yet".into(),
    };
    anyhow::anyhow!(
        "training diverged at step {step} (restart {}): {cause}; {kept}; try a lower learning_rate (now {})",
        t.state.restarts,
        t.state.config.learning_rate
    )
}

fn load_data(path: &Path, downscale: u32) -> Result<Dataset> {
    let bar = crate::progress::bar(0, "loading images");
    let report = |done: usize, total: usize| {
        bar.set_length(total as u64);
        bar.set_position(done as u64);
    };
    let options = LoadOptions {
        downscale,
        background: [1.0; 3],
        progress: Some(&report),
        cameras_only: false,
    };
    let data = nerf_colmap::load(path, &options)?;
    bar.finish_and_clear();
    Ok(data)
}

/// Removes what a killed run left half-written in `dir`: temporary checkpoint files, which
/// are never read (the checkpoint itself is only ever replaced whole, by a rename).
fn remove_stale_temporaries(dir: &Path) {
    let Ok(entries) = std::fs::read_dir(dir) else {
        return;
    };
    for e in entries.flatten() {
        let name = e.file_name();
        if name.to_string_lossy().starts_with(".checkpoint.npz.tmp-") {
            let _ = std::fs::remove_file(e.path());
        }
    }
}

/// Builds the trainer for `args`: a fresh run, or the checkpoint's with `--resume`.
pub fn prepare(args: &TrainArgs) -> Result<Trainer> {
    let dir = args.out.clone();
    let (run, adam, mut state) = if args.resume {
        if !checkpoint_path(&dir).is_file() {
            anyhow::bail!(
                "--resume: {} does not exist: {} has no checkpoint yet (start without --resume)",
                checkpoint_path(&dir).display(),
                dir.display()
            );
        }
        remove_stale_temporaries(&dir);
        let (run, adam, train) = Run::load_state(&dir)
            .with_context(|| format!("--resume: cannot read the run in {}", dir.display()))?;
        let state: TrainState = serde_json::from_value(train).with_context(|| {
            format!(
                "{}: not a checkpoint of `nerf train` (no training state)",
                checkpoint_path(&dir).display()
            )
        })?;
        (Some(run), adam, state)
    } else {
        let mut config = TrainConfig::preset(&args.preset)?;
        if let Some(file) = &args.config {
            config = config.merge_file(file)?;
        }
        for s in &args.set {
            config = config.set(s)?;
        }
        let state = TrainState {
            config,
            step: 0,
            restarts: 0,
            seconds: 0.0,
            lanes: 0,
            data: args.data.clone(),
            watch: LossWatch::default(),
        };
        (None, [None, None, None], state)
    };
    let c = &mut state.config;
    if let Some(d) = args.downscale {
        if args.resume && d != c.downscale {
            bail!(
                "--resume: the run was trained at --downscale {}, not {d}",
                c.downscale
            );
        }
        c.downscale = d;
    }
    if let Some(s) = args.steps {
        c.steps = s;
        if args.minutes.is_none() {
            c.minutes = 0.0;
        }
    }
    if let Some(m) = args.minutes {
        c.minutes = m;
        if args.steps.is_none() {
            c.steps = 0;
        }
    }
    if let Some(seed) = args.seed {
        if args.resume && seed != c.seed {
            bail!(
                "--resume: the run was trained with --seed {}, not {seed}",
                c.seed
            );
        }
        c.seed = seed;
    }
    c.validate()?;
    if c.steps == 0 && c.minutes == 0.0 {
        bail!("nothing to do: give --steps or --minutes");
    }
    let data = load_data(&args.data, state.config.downscale)?;
    let (train_views, heldout_views) = split_views(&data);
    if train_views.is_empty() {
        bail!("{}: no training views", args.data.display());
    }
    if heldout_views.is_empty() {
        bail!(
            "{}: no held-out views (the test split is empty)",
            args.data.display()
        );
    }
    let c = &state.config;
    let run_config = run_config_for(c, &data, &train_views)?;
    if state.lanes == 0 {
        state.lanes = if c.lanes > 0 {
            c.lanes
        } else {
            rayon::current_num_threads()
        };
    }
    let (run, adam) = match run {
        Some(run) => {
            let adam = match adam {
                [Some(a), f, e] => [Some(a), f, e],
                _ => bail!(
                    "{}: the checkpoint has no optimizer state to resume from",
                    checkpoint_path(&dir).display()
                ),
            };
            (run, adam)
        }
        None => {
            let run = fresh_run(c, run_config, c.seed)?;
            let adam = fresh_adam(c, &run)?;
            (run, adam)
        }
    };
    let mut log = read_log(&dir.join("log.csv"));
    log.retain(|r| {
        r.restart < state.restarts || (r.restart == state.restarts && r.step <= state.step)
    });
    if !args.resume {
        log.clear();
    }
    let workspace = TrainWorkspace::new(state.lanes);
    let saved_step = args.resume.then_some((state.restarts, state.step));
    Ok(Trainer {
        run,
        adam,
        state,
        data,
        train_views,
        heldout_views,
        log,
        dir,
        workspace,
        saved_step,
    })
}

fn write_log(path: &Path, rows: &[LogRow]) -> Result<()> {
    let mut text = String::from(LOG_HEADER);
    text.push('\n');
    for r in rows {
        text.push_str(&r.to_csv());
        text.push('\n');
    }
    crate::run::write_atomically(path, text.as_bytes())
}

pub fn run(args: &TrainArgs) -> Result<()> {
    let mut t = prepare(args)?;
    std::fs::create_dir_all(&t.dir)
        .with_context(|| format!("{}: cannot create", t.dir.display()))?;
    let config_text = t.state.config.to_documented_toml()?;
    crate::run::write_atomically(&t.dir.join("config.toml"), config_text.as_bytes())?;
    let summary: Vec<&str> = config_text
        .lines()
        .filter(|l| !l.starts_with('#') && !l.is_empty())
        .collect();
    eprintln!(
        "{} {}: {} training and {} held-out views of {}x{}, near {} far {}{}, {} lanes",
        if args.resume {
            format!(
                "resuming from step {} (restart {}) in",
                t.state.step, t.state.restarts
            )
        } else {
            "training".into()
        },
        t.dir.display(),
        t.train_views.len(),
        t.heldout_views.len(),
        t.data.views[t.train_views[0]].intrinsics.width,
        t.data.views[t.train_views[0]].intrinsics.height,
        t.run.world_bounds().0,
        t.run.world_bounds().1,
        if t.run.config.scene_scale == 1.0 {
            String::new()
        } else {
            format!(" (world units x {} in the model)", t.run.config.scene_scale)
        },
        t.state.lanes,
    );
    eprintln!(
        "config ({}): {}",
        t.dir.join("config.toml").display(),
        summary.join(", ")
    );
    if !args.resume {
        let poses = t.dir.join("poses.png");
        if let Err(e) =
            crate::poses::scene_of(&args.data).and_then(|s| crate::poses::write(&poses, &s))
        {
            eprintln!("warning: {}: {e:#}", poses.display());
        }
    }

    let stop = Arc::new(AtomicBool::new(false));
    {
        let stop = stop.clone();
        // A second Ctrl-C quits at once (every file is written atomically).
        let _ = ctrlc::set_handler(move || {
            if stop.swap(true, Ordering::SeqCst) {
                std::process::exit(130);
            }
        });
    }
    let c = t.state.config.clone();
    let budget_s = c.minutes * 60.0;
    let bar = if c.steps > 0 {
        let b = crate::progress::bar(c.steps, "training");
        b.set_position(t.state.step);
        b
    } else {
        crate::progress::seconds_bar(budget_s as u64, "training")
    };
    let log_path = t.dir.join("log.csv");
    write_log(&log_path, &t.log)?;
    let mut log_file = std::fs::OpenOptions::new()
        .append(true)
        .open(&log_path)
        .with_context(|| format!("{}: cannot open", log_path.display()))?;
    let mut window: Vec<(f64, usize, f64)> = Vec::new();
    let mut last_heldout: Option<f64> = t.log.iter().rev().find_map(|r| r.heldout_psnr);
    let mut interrupted = false;
    loop {
        let done_steps = c.steps > 0 && t.state.step >= c.steps;
        let done_time = budget_s > 0.0 && t.state.seconds >= budget_s;
        if done_steps || done_time {
            break;
        }
        if stop.load(Ordering::SeqCst) {
            interrupted = true;
            break;
        }
        let lr = t.learning_rate();
        let start = Instant::now();
        let stats = t.step()?;
        let dt = start.elapsed().as_secs_f64();
        t.state.seconds += dt;
        window.push((dt, c.rays_per_step, stats.loss));
        if window.len() > 20 {
            window.remove(0);
        }
        let step = t.state.step;
        let eval_now = (c.eval_every > 0 && step % c.eval_every == 0)
            || (c.restart_check_step > 0 && step == c.restart_check_step);
        let heldout = if eval_now {
            let p = t.heldout_psnr()?;
            last_heldout = Some(p);
            Some(p)
        } else {
            None
        };
        if step % c.log_every.max(1) == 0 || heldout.is_some() || step == 1 {
            let row = LogRow {
                step,
                seconds: t.state.seconds,
                loss: stats.loss,
                train_psnr: stats.psnr(),
                heldout_psnr: heldout,
                learning_rate: lr,
                restart: t.state.restarts,
                samples_per_ray: stats.samples as f64 / c.rays_per_step as f64,
            };
            writeln!(log_file, "{}", row.to_csv())
                .with_context(|| format!("{}: cannot write", log_path.display()))?;
            t.log.push(row);
        }
        let rays_s = window.iter().map(|w| w.1 as f64).sum::<f64>()
            / window.iter().map(|w| w.0).sum::<f64>();
        bar.set_message(format!(
            "step {step} loss {:.5} psnr {:.2} dB held-out {} {:.0} rays/s {:.0} samples/ray{}",
            stats.loss,
            stats.psnr(),
            last_heldout.map_or("-".into(), |p| format!("{p:.2} dB")),
            rays_s,
            stats.samples as f64 / c.rays_per_step as f64,
            t.run.marcher.as_ref().map_or(String::new(), |m| format!(
                " occupancy {:.1}%",
                100.0 * m.grid.occupancy()
            ))
        ));
        if c.steps > 0 {
            bar.set_position(step);
        } else {
            bar.set_position(t.state.seconds as u64);
        }
        if let Some(p) = heldout {
            crate::plot::training_curves(&t.dir.join("curve.png"), &t.log)?;
            bar.suspend(|| {
                eprintln!(
                    "step {step} ({:.0} s): loss {:.5}, train PSNR {:.2} dB, held-out PSNR {p:.2} dB, {rays_s:.0} rays/s, {:.1} samples/ray",
                    t.state.seconds,
                    stats.loss,
                    stats.psnr(),
                    stats.samples as f64 / c.rays_per_step as f64
                );
            });
            if step == c.restart_check_step
                && p < c.restart_min_psnr
                && t.state.restarts < c.max_restarts
            {
                bar.suspend(|| {
                    eprintln!(
                        "held-out PSNR {p:.2} dB < {} dB after {step} steps: restarting from seed {}",
                        c.restart_min_psnr,
                        t.seed() + 1
                    );
                });
                t.restart()?;
                last_heldout = None;
                continue;
            }
        }
        if c.checkpoint_every > 0 && step % c.checkpoint_every == 0 {
            if t.state.watch.healthy() {
                t.save()?;
            } else {
                bar.suspend(|| {
                    eprintln!(
                        "step {step}: the loss is rising; checkpoint deferred (the last one is kept)"
                    );
                });
            }
        }
    }
    bar.finish_and_clear();
    t.save()?;
    crate::plot::training_curves(&t.dir.join("curve.png"), &t.log)?;
    if interrupted {
        eprintln!(
            "interrupted at step {}: saved {}; continue with --resume",
            t.state.step,
            checkpoint_path(&t.dir).display()
        );
        return Ok(());
    }
    let heldout = t.heldout_psnr()?;
    let rays = t.state.step as f64 * c.rays_per_step as f64;
    println!(
        "trained {} steps in {:.1} s ({:.0} rays/s{}); held-out PSNR {heldout:.2} dB on {} view(s); wrote {}, {}, {}",
        t.state.step,
        t.state.seconds,
        rays / t.state.seconds.max(1e-9),
        if t.state.restarts > 0 {
            format!(", {} restart(s)", t.state.restarts)
        } else {
            String::new()
        },
        c.eval_views.min(t.heldout_views.len()),
        checkpoint_path(&t.dir).display(),
        log_path.display(),
        t.dir.join("curve.png").display()
    );
    Ok(())
}
