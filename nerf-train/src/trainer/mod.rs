//! The trainer: a [`Trainer`] on a dataset, driven step by step ([`Trainer::step`]) or by
//! [`Trainer::run`] with a [`Budget`] and an [`Observer`].
//!
//! One concern a file:
//! - `observer`: what a run reports ([`Progress`], [`Restart`], [`CheckpointEvent`],
//!   [`RunSummary`]) and the [`Observer`] that receives it;
//! - `schedule`: the [`Budget`] and the learning rate over it, with the cooldown;
//! - `setup`: the model, networks and optimizers a configuration gives on a dataset's cameras;
//! - `batch`: the pixels of a step, with the depth targets of depth supervision;
//! - `poses`: pose refinement's gradient and step, and the refined cameras;
//! - `step`: one optimisation step, the occupancy grid's update and the divergence checks;
//! - `run_loop`: checkpoints, restarts and the loop of [`Trainer::run`].

use std::path::{Path, PathBuf};

use nerf_data::{Dataset, TrainTestSplit};
use nerf_model::{Model, Optimizers, Saved};
use nerf_render::TrainWorkspace;

use crate::{CheckedConfig, LossWatch, TrainConfig, TrainError, TrainState, detect_scene};

mod batch;
mod observer;
mod poses;
mod run_loop;
mod schedule;
mod setup;
mod step;

pub use observer::{
    CheckpointEvent, Observer, Progress, Restart, RestartCause, RunSummary, StepReport,
};
pub use schedule::{Budget, CooldownPlan};
pub use setup::{colour_layers, depth_colour_range, model_config_for, network_shape};

use batch::{DepthPixel, depth_pixels_for};
use schedule::Timing;
use setup::{checked_split, fresh_optimizers, sized_model_config, workspace_for};
use step::OccupancyCut;

/// During training, each held-out view is scored on a grid of at most this many pixels.
pub const EVAL_PIXELS: u64 = 256 * 256;
/// Training a ray (forward, backward, Adam) costs about this many rendered rays.
const TRAIN_RAY_COST: f64 = 3.0;
/// The share of the training time held-out evaluations may take.
const EVAL_SHARE: f64 = 0.1;

/// How held-out views are scored during training ([`Trainer::eval_plan`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct EvalPlan {
    /// Steps between evaluations (0: none).
    pub every: u64,
    /// Every this many pixels of a view along each axis are scored.
    pub stride: u32,
    /// Pixels rendered per evaluation.
    pub pixels: u64,
}

/// A training run: the model, its optimizers, the state, the dataset and its split.
pub struct Trainer {
    model: Model,
    optimizers: Optimizers,
    state: TrainState,
    data: Dataset,
    split: TrainTestSplit,
    workspace: TrainWorkspace,
    checkpoint: Option<PathBuf>,
    /// The (restart, step) of the last checkpoint written or resumed from.
    saved: Option<(u32, u64)>,
    /// The budget the learning rate decays over when `lr_decay_steps` is 0: the
    /// configuration's, then that of [`Trainer::run`].
    budget: Budget,
    /// The last occupancy update that at least halved the occupied cells while the loss was
    /// healthy: what a blow-up soon after it is more likely due to than the learning rate.
    last_cut: Option<OccupancyCut>,
    /// Steps and seconds this process has trained since the (re)start: the rate a time
    /// budget's cooldown is planned with.
    timing: Timing,
    /// With `sampling.depth_loss`: each training image's pixels that see a sparse point (in
    /// the split's order; empty without depth supervision or points).
    depth_pixels: Vec<Vec<DepthPixel>>,
    /// What was chosen from the cameras, and why (a sentence each).
    sizing: Vec<String>,
}

impl std::fmt::Debug for Trainer {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Trainer")
            .field("state", &self.state)
            .field("model", &self.model)
            .finish_non_exhaustive()
    }
}

impl Trainer {
    /// A fresh run of `config` on `data` (loaded from `source`, recorded for evaluation):
    /// networks initialised from the seed, the scene box from the training cameras. A
    /// [`CheckedConfig`] is taken as it is; a [`TrainConfig`] is checked first.
    ///
    /// # Errors
    /// [`TrainError::Setting`] for a configuration [`TrainConfig::validate`] refuses,
    /// [`TrainError::Data`] for a dataset without training or held-out views, and the
    /// model's errors.
    pub fn new<C>(config: C, data: Dataset, source: impl Into<PathBuf>) -> Result<Self, TrainError>
    where
        C: TryInto<CheckedConfig>,
        TrainError: From<C::Error>,
    {
        let mut config = config.try_into()?.into_inner();
        let source = source.into();
        let split = checked_split(&data, &source)?;
        let (model_config, sizing) = sized_model_config(&config, &data, &split.train)?;
        // What was chosen from the cameras is recorded as if given, so that the run's
        // config.toml, reused, trains the same model.
        if let nerf_model::PositionEncoding::HashGrid(g) = &model_config.position_encoding {
            let e = &mut config.encoding;
            if e.hash_finest_resolution == 0 {
                e.hash_finest_resolution = g.finest_resolution;
            }
            if e.hash_log2_table_size == 0 {
                e.hash_log2_table_size = g.log2_table_size;
            }
        }
        let lanes = if config.compute.lanes > 0 {
            config.compute.lanes
        } else {
            rayon::current_num_threads()
        };
        let shape = network_shape(&config, model_config.scene);
        let model = Model::init(model_config, &shape, config.schedule.seed)?;
        let depth_pixels = depth_pixels_for(&config, &model, &data, &split.train, &source)?;
        let optimizers = fresh_optimizers(&config, &model)?;
        let workspace = workspace_for(&model, lanes);
        let budget = Budget::of(&config);
        Ok(Self {
            model,
            optimizers,
            budget,
            state: TrainState {
                config,
                step: 0,
                restarts: 0,
                seconds: 0.0,
                lanes,
                data: source,
                excluded: Vec::new(),
                watch: LossWatch::default(),
                cooldown: None,
            },
            data,
            split,
            workspace,
            checkpoint: None,
            saved: None,
            last_cut: None,
            timing: Timing::default(),
            depth_pixels,
            sizing,
        })
    }

    /// Continues a checkpoint of a run (its model, optimizers and state, from
    /// `Model::load_checkpoint`) on `data`, which must be the same dataset at the state's
    /// downscale. The run then repeats an uninterrupted run's losses exactly.
    ///
    /// # Errors
    /// [`TrainError::Config`] for a checkpoint without a training state or optimizers, and
    /// as [`Trainer::new`] for the dataset.
    pub fn resume(saved: Saved, data: Dataset) -> Result<Self, TrainError> {
        let state = TrainState::from_json(&saved.train)?;
        Self::resume_with(saved, state, data)
    }

    /// [`Trainer::resume`] with the state already read (and perhaps its budget extended).
    ///
    /// # Errors
    /// As [`Trainer::resume`].
    pub fn resume_with(saved: Saved, state: TrainState, data: Dataset) -> Result<Self, TrainError> {
        state.config.validate()?;
        if saved.optimizers.coarse.is_none() {
            return Err(TrainError::Config(
                "the checkpoint has no optimizer state to resume from".into(),
            ));
        }
        let split = checked_split(&data, &state.data)?;
        let lanes = state.lanes.max(1);
        let resumed = (state.restarts, state.step);
        if saved.model.pose_corrections().len() != 6 * split.train.len()
            && saved.model.config().pose_refinement.is_some()
        {
            return Err(TrainError::Config(format!(
                "the checkpoint refines {} training cameras, the dataset has {}",
                saved.model.pose_corrections().len() / 6,
                split.train.len()
            )));
        }
        let workspace = workspace_for(&saved.model, lanes);
        let depth_pixels = depth_pixels_for(
            &state.config,
            &saved.model,
            &data,
            &split.train,
            &state.data,
        )?;
        Ok(Self {
            model: saved.model,
            optimizers: saved.optimizers,
            budget: Budget::of(&state.config),
            state,
            data,
            split,
            workspace,
            checkpoint: None,
            saved: Some(resumed),
            last_cut: None,
            timing: Timing::default(),
            depth_pixels,
            sizing: Vec::new(),
        })
    }

    /// What is trained, for people: the views, their size, the bounds (world units, and the
    /// scale into model units when it is not 1), the lanes, and appearance codes if any.
    pub fn describe(&self) -> String {
        let k = self
            .split
            .train
            .first()
            .map(|&i| self.data.views[i].intrinsics);
        let (w, h) = k.map_or((0, 0), |k| (k.width, k.height));
        let (near, far) = self.model.world_bounds();
        let scale = self.model.config().scene_scale;
        let scale = if scale == 1.0 {
            String::new()
        } else {
            format!(" (world units x {scale} in the model)")
        };
        // A setting the scene's kind overrides is said, not dropped silently.
        let codes = match self.model.config().appearance {
            Some(a) => format!(", an appearance code of {} per training image", a.dim),
            None if self.state.config.network.appearance > 0 => format!(
                ", no appearance codes ({} scenes train without them)",
                self.model.config().scene.name()
            ),
            None => String::new(),
        };
        let colour = match (
            self.state.config.network.colour_depth,
            self.model.coarse().config().colour_depth,
        ) {
            (0, 1) => format!(
                ", one colour layer ({} scenes)",
                self.model.config().scene.name()
            ),
            (0, d) => format!(
                ", {d} colour layers ({} scenes)",
                self.model.config().scene.name()
            ),
            _ => String::new(),
        };
        let poses = if self.model.pose_corrections().is_empty() {
            ""
        } else {
            ", each training camera's pose refined"
        };
        let pixels: usize = self.depth_pixels.iter().map(Vec::len).sum();
        let depth = match (self.state.config.sampling.depth_loss > 0.0, pixels) {
            (false, _) => String::new(),
            (true, 0) => ", no depth supervision (the data has no sparse points)".into(),
            (true, n) => format!(
                ", depth supervision at {n} pixels of {} training images",
                self.depth_pixels.iter().filter(|p| !p.is_empty()).count()
            ),
        };
        format!(
            "{} training and {} held-out views of {w}x{h}, near {near} far {far}{scale}, {} lanes{codes}{colour}{poses}{depth}",
            self.split.train.len(),
            self.split.test.len(),
            self.state.lanes,
        )
    }

    /// What a fresh run chose from the cameras (the hash grid's size where the configuration
    /// left it at 0), a sentence each; empty for a resumed run.
    pub fn sizing(&self) -> &[String] {
        &self.sizing
    }

    /// The model's scene kind and why: the detection's evidence for a fresh run, and for a
    /// contracted model that space beyond the foreground is contracted.
    pub fn scene_summary(&self) -> String {
        let kind = self.model.config().scene;
        let found = detect_scene(
            &self.data,
            &self.split.train,
            self.state.config.sampling.scene,
        );
        let why = if found.kind == kind {
            found.reason
        } else {
            "recorded in the checkpoint".into()
        };
        let levels = match self.model.config().position_encoding.finest_resolution() {
            Some(f) => format!(", hash grid levels up to {f}"),
            None => String::new(),
        };
        let space = match self.model.marcher().and_then(|m| m.contraction()) {
            Some(c) if c.is_perspective() => format!(
                "; space in normalised device coordinates (NDC) of the average camera, even in disparity out to infinity{levels}"
            ),
            Some(_) => "; space beyond the foreground box contracted".into(),
            None => String::new(),
        };
        format!("{kind} ({why}){space}")
    }

    /// Writes checkpoints to `path` during [`Trainer::run`] (every `checkpoint_every` steps
    /// while the loss is healthy, at the end, and when stopped).
    pub fn with_checkpoint(mut self, path: impl Into<PathBuf>) -> Self {
        self.checkpoint = Some(path.into());
        self
    }

    /// Records the images left out of the dataset (`--exclude`), so that the run's later
    /// commands leave them out too.
    pub fn with_excluded(mut self, names: Vec<String>) -> Self {
        self.state.excluded = names;
        self
    }

    /// The model.
    pub fn model(&self) -> &Model {
        &self.model
    }

    /// The model, to change it (e.g. `marcher_mut().set_dense`).
    pub fn model_mut(&mut self) -> &mut Model {
        &mut self.model
    }

    /// The state (configuration, step, restarts, seconds).
    pub fn state(&self) -> &TrainState {
        &self.state
    }

    /// The configuration.
    pub fn config(&self) -> &TrainConfig {
        &self.state.config
    }

    /// The dataset.
    pub fn data(&self) -> &Dataset {
        &self.data
    }

    /// The training and held-out views.
    pub fn split(&self) -> &TrainTestSplit {
        &self.split
    }

    /// The checkpoint file, if any.
    pub fn checkpoint(&self) -> Option<&Path> {
        self.checkpoint.as_deref()
    }

    /// The first `eval_views` held-out views, scored during training.
    fn eval_view_indices(&self) -> Vec<usize> {
        self.split
            .test
            .iter()
            .take(self.state.config.schedule.eval_views.max(1))
            .copied()
            .collect()
    }

    /// How the held-out views are scored during training: on a grid of at most
    /// [`EVAL_PIXELS`] of each view's pixels, and at least `eval_every` steps apart, further
    /// when an evaluation would otherwise take more than about a tenth of the training time
    /// (large images, small batches). The run's last held-out PSNR is at full resolution.
    pub fn eval_plan(&self) -> EvalPlan {
        let c = &self.state.config;
        let views = self.eval_view_indices();
        let pixels = views
            .iter()
            .map(|&i| {
                let k = &self.data.views[i].intrinsics;
                u64::from(k.width) * u64::from(k.height)
            })
            .max()
            .unwrap_or(0);
        let stride = ((pixels as f64 / EVAL_PIXELS as f64).sqrt().ceil() as u32).max(1);
        let rays: u64 = views
            .iter()
            .map(|&i| {
                let k = self.data.views[i].intrinsics.pixel_subgrid(stride);
                u64::from(k.width) * u64::from(k.height)
            })
            .sum();
        let every = c.schedule.eval_every;
        let steps_per_eval =
            rays as f64 / (TRAIN_RAY_COST * c.optimizer.rays_per_step.max(1) as f64);
        let wanted = (steps_per_eval / EVAL_SHARE).ceil() as u64;
        let every = if every == 0 || wanted <= every {
            every
        } else {
            wanted.div_ceil(every) * every
        };
        EvalPlan {
            every,
            stride,
            pixels: rays,
        }
    }

    /// Mean PSNR of the first `eval_views` held-out views at full resolution (with codes:
    /// each with the code [`crate::ViewCodes`] gives it, [`crate::ViewAppearance::Auto`]).
    ///
    /// # Errors
    /// Rendering and metric errors.
    pub fn heldout_psnr(&self) -> Result<f64, TrainError> {
        self.heldout_psnr_on(1)
    }

    /// [`Trainer::heldout_psnr`] on every `stride`-th pixel of each view along each axis
    /// ([`nerf_pose::Intrinsics::pixel_subgrid`]).
    ///
    /// # Errors
    /// Rendering and metric errors.
    pub fn heldout_psnr_on(&self, stride: u32) -> Result<f64, TrainError> {
        let views = self.eval_view_indices();
        let stride = stride.max(1);
        let o = (stride / 2) as usize;
        // Each view with a code from its nearest training cameras', as `nerf eval` scores it.
        let chooser = crate::ViewCodes::of_training_views(
            &self.model,
            &self.data,
            crate::ViewAppearance::Auto,
        )?;
        let mut sum = 0.0;
        for &i in &views {
            let v = &self.data.views[i];
            let code = chooser.as_ref().map(|c| c.code(&v.c2w));
            let k = v.intrinsics.pixel_subgrid(stride);
            let r = self
                .model
                .render_view_with_code(&v.c2w, &k, 1, code.as_deref())?;
            let truth = self.data.images[i].slice(ndarray::s![
                o..;stride as usize,
                o..;stride as usize,
                ..
            ]);
            sum += nerf_metrics::psnr(&r.rgb.view(), &truth)?;
        }
        Ok(sum / views.len() as f64)
    }
}
