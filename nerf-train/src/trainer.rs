//! The trainer: batches, the gradient step and Adam, occupancy updates, the loss watch,
//! held-out PSNR, restarts and checkpoints, driven step by step or by [`Trainer::run`] with
//! an [`Observer`].

use std::path::{Path, PathBuf};
use std::time::Instant;

use nerf_colmap::{Dataset, TrainTestSplit};
use nerf_encoding::HashGridConfig;
use nerf_mlp::{Adam, AdamConfig, ExponentialDecay};
use nerf_model::{
    ContractionConfig, DirectionEncoding, MarchConfig, Model, ModelConfig, NetworkShape,
    Optimizers, PerspectiveConfig, PoseRefinementConfig, PositionEncoding, Saved, SceneKind,
    scaled_pose, scene_scale_for,
};
use nerf_render::{
    Aabb, CONTRACTED_CUBE, Ray, RenderConfig, StepStats, Targets, TrainWorkspace, pixel_ray,
    ray_rng, train_step,
};
use rand::Rng;

use crate::config::{DirectionKind, ForwardMap, PositionKind};
use crate::{LogRow, LossWatch, ObserverError, TrainConfig, TrainError, TrainState, detect_scene};

/// Steps whose rays per second the progress reports average.
const RATE_WINDOW: usize = 20;

/// What one step did.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StepReport {
    /// The loss statistics.
    pub stats: StepStats,
    /// The learning rate it used.
    pub learning_rate: f64,
    /// Its wall-clock seconds (the gradient, Adam and any occupancy update).
    pub seconds: f64,
}

/// Where a run stands, after each step.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Progress {
    /// Steps since the (re)start.
    pub step: u64,
    /// Restarts so far.
    pub restart: u32,
    /// Training seconds so far.
    pub seconds: f64,
    /// The step's loss.
    pub loss: f64,
    /// The step's batch PSNR.
    pub train_psnr: f64,
    /// The latest held-out PSNR of this (re)start.
    pub heldout_psnr: Option<f64>,
    /// Rays per second over the last steps.
    pub rays_per_second: f64,
    /// Network queries per ray in the step.
    pub samples_per_ray: f64,
    /// The occupied fraction of the occupancy grid, when marching.
    pub occupancy: Option<f32>,
}

impl std::fmt::Display for Progress {
    /// One status line: `step 40 loss 0.01234 psnr 19.10 dB held-out - 5000 rays/s ...`.
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let held = self
            .heldout_psnr
            .map_or("-".into(), |p| format!("{p:.2} dB"));
        write!(
            f,
            "step {} loss {:.5} psnr {:.2} dB held-out {held} {:.0} rays/s {:.0} samples/ray",
            self.step, self.loss, self.train_psnr, self.rays_per_second, self.samples_per_ray
        )?;
        match self.occupancy {
            Some(o) => write!(f, " occupancy {:.1}%", 100.0 * o),
            None => Ok(()),
        }
    }
}

/// A restart from fresh networks and the next seed.
#[derive(Debug, Clone, PartialEq)]
pub struct Restart {
    /// The step (of the restart that ends) where it was decided.
    pub step: u64,
    /// Why.
    pub cause: RestartCause,
    /// The seed the fresh initialisation uses.
    pub next_seed: u64,
}

/// Why a run started again.
#[derive(Debug, Clone, PartialEq)]
pub enum RestartCause {
    /// Held-out PSNR below the configured floor at the check step.
    LowPsnr {
        /// The held-out PSNR seen.
        psnr: f64,
        /// The floor it missed.
        min_psnr: f64,
    },
    /// The run diverged before its first checkpoint (a later divergence stops it with
    /// [`TrainError::Diverged`]).
    Diverged {
        /// What was seen: the loss watch's finding, a non-finite value.
        cause: String,
    },
}

/// A checkpoint written, or deferred while the loss is rising.
#[derive(Debug, Clone, PartialEq)]
pub enum CheckpointEvent {
    /// Written to this file at this step.
    Saved {
        /// The file.
        path: PathBuf,
        /// The step.
        step: u64,
    },
    /// Not written at this step: the loss is rising (the last one is kept).
    Deferred {
        /// The step.
        step: u64,
    },
}

/// Receives what a run does. Every method has a default that does nothing.
pub trait Observer {
    /// After every step.
    fn on_step(&mut self, _progress: &Progress) -> Result<(), ObserverError> {
        Ok(())
    }
    /// A row of the training log (every `log_every` steps, the first step, evaluations).
    fn on_log(&mut self, _row: &LogRow) -> Result<(), ObserverError> {
        Ok(())
    }
    /// A held-out evaluation during training (after its log row).
    fn on_evaluation(&mut self, _progress: &Progress) -> Result<(), ObserverError> {
        Ok(())
    }
    /// A checkpoint written or deferred.
    fn on_checkpoint(&mut self, _event: &CheckpointEvent) -> Result<(), ObserverError> {
        Ok(())
    }
    /// A restart from a fresh initialisation.
    fn on_restart(&mut self, _restart: &Restart) -> Result<(), ObserverError> {
        Ok(())
    }
    /// Asked before every step: stop now (Ctrl-C), saving a checkpoint.
    fn should_stop(&mut self) -> bool {
        false
    }
}

/// The observer that observes nothing.
impl Observer for () {}

/// How long [`Trainer::run`] trains: steps since the (re)start and training seconds (each 0
/// for no limit; at least one must be set).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Budget {
    /// Steps.
    pub steps: u64,
    /// Training seconds (steps only; evaluations and checkpoints come on top).
    pub seconds: f64,
}

impl Budget {
    /// The configuration's `steps` and `minutes`.
    pub fn of(config: &TrainConfig) -> Self {
        Self {
            steps: config.schedule.steps,
            seconds: config.schedule.minutes * 60.0,
        }
    }

    /// How much of the budget `step` steps and `seconds` training seconds have spent, in
    /// [0, 1]: the larger of the two fractions (whichever limit ends the run first); 0 for a
    /// budget with neither limit.
    pub fn progress(&self, step: u64, seconds: f64) -> f64 {
        let by_steps = match self.steps {
            0 => 0.0,
            n => step as f64 / n as f64,
        };
        let by_seconds = match self.seconds {
            s if s > 0.0 && seconds.is_finite() => seconds / s,
            _ => 0.0,
        };
        by_steps.max(by_seconds).clamp(0.0, 1.0)
    }
}

/// The cooldown's factor on the learning rate at `progress` through the budget: 1 before
/// the last `cooldown` of it, then falling exponentially to 0.1 at its end.
fn cooldown_factor(cooldown: f64, progress: f64) -> f64 {
    if cooldown <= 0.0 {
        return 1.0;
    }
    let into = ((progress - (1.0 - cooldown)) / cooldown).clamp(0.0, 1.0);
    0.1_f64.powf(into)
}

/// How a run ended.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RunSummary {
    /// Steps since the last (re)start.
    pub steps: u64,
    /// Training seconds, across restarts and resumes.
    pub seconds: f64,
    /// Restarts.
    pub restarts: u32,
    /// Rays per step.
    pub rays_per_step: usize,
    /// Stopped by the observer (a checkpoint was saved; resume to continue).
    pub interrupted: bool,
    /// The final held-out PSNR over `eval_views` views (none when interrupted).
    pub heldout_psnr: Option<f64>,
    /// Views that PSNR is over.
    pub heldout_views: usize,
}

/// The width of one training pixel at the scene box's centre, in model units: the median
/// over the training cameras of distance / focal length. Marching at this step samples the
/// scene as finely as the images resolve it, and no finer.
fn pixel_footprint(data: &Dataset, train_views: &[usize], scale: f64, aabb: &Aabb) -> f32 {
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

/// The model settings for a configuration on a dataset: bounds and scene scale, the scene
/// box from the training cameras, encodings, marching.
///
/// # Errors
/// [`TrainError::Render`] when no scene box can be found.
pub fn model_config_for(
    c: &TrainConfig,
    data: &Dataset,
    train_views: &[usize],
) -> Result<ModelConfig, TrainError> {
    let s = &c.sampling;
    let detection = detect_scene(data, train_views, s.scene);
    let near = if s.near > 0.0 { s.near } else { data.near };
    let far = if s.far > 0.0 {
        s.far
    } else if detection.kind == SceneKind::Object {
        object_far(data, train_views)
    } else {
        data.far
    };
    // Everything below is in model units.
    let scale = scene_scale_for(far);
    let (near, far) = (near * scale, far * scale);
    let hash = c.encoding.position == PositionKind::Hash;
    let o = &c.occupancy;
    let cameras: Vec<_> = train_views
        .iter()
        .map(|&i| {
            let v = &data.views[i];
            (scaled_pose(&v.c2w, scale), v.intrinsics)
        })
        .collect();
    // Unbounded space needs the marcher and the hash grid; other presets keep their box.
    let contracted = detection.kind != SceneKind::Object && hash && o.enabled;
    let (aabb, far) = if contracted {
        let foreground = foreground_box(&cameras, near, far, s.bounds_fraction, detection.kind)?;
        // Out to where the contraction leaves a hair of the cube: 256 foreground diagonals.
        (
            Some(foreground),
            far.max(256.0 * f64::from(foreground.diagonal())),
        )
    } else if hash || o.enabled {
        let b = nerf_render::scene_bounds(&cameras, near, far, s.bounds_fraction)?;
        (Some(b), far)
    } else {
        (None, far)
    };
    let perspective =
        if contracted && detection.kind == SceneKind::Forward && s.forward_map == ForwardMap::Ndc {
            Some(ndc_reference(&cameras, near)?)
        } else {
            None
        };
    let e = &c.encoding;
    let grid_box = |b: &Aabb| if contracted { CONTRACTED_CUBE } else { *b };
    let position_encoding = match (&aabb, hash) {
        (Some(b), true) => PositionEncoding::HashGrid(HashGridConfig {
            levels: e.hash_levels,
            features: e.hash_features,
            log2_table_size: e.hash_log2_table_size,
            base_resolution: e.hash_base_resolution,
            finest_resolution: match &perspective {
                Some(_) => e
                    .hash_finest_resolution
                    .max(ndc_finest_resolution(&cameras)),
                None => e.hash_finest_resolution,
            },
            aabb_min: grid_box(b).min.map(f64::from),
            aabb_max: grid_box(b).max.map(f64::from),
        }),
        _ => PositionEncoding::Frequency {
            frequencies: e.position_frequencies,
            include_input: e.include_input,
        },
    };
    let march = match &aabb {
        Some(b) if o.enabled => Some(MarchConfig {
            aabb_min: grid_box(b).min,
            aabb_max: grid_box(b).max,
            resolution: o.resolution,
            step: if o.march_steps > 0 {
                b.diagonal() / o.march_steps as f32
            } else {
                pixel_footprint(data, train_views, scale, b)
            },
            max_samples: o.max_samples,
            contraction: contracted.then_some(ContractionConfig {
                foreground_min: b.min,
                foreground_max: b.max,
                cone: o.cone,
                perspective,
            }),
        }),
        _ => None,
    };
    Ok(ModelConfig {
        position_encoding,
        direction_encoding: match e.direction {
            DirectionKind::Sh => DirectionEncoding::SphericalHarmonics { degree: 4 },
            DirectionKind::Frequency => DirectionEncoding::Frequency {
                frequencies: e.direction_frequencies,
                include_input: e.include_input,
            },
        },
        density: c.network.density,
        near: near as f32,
        far: far as f32,
        coarse_samples: s.coarse_samples,
        fine_samples: if o.enabled { 0 } else { s.fine_samples },
        background: data.background,
        pixel_offset: nerf_render::PIXEL_CENTRE,
        march,
        scene_scale: scale,
        scene: detection.kind,
        // Codes where photos differ: objects (rendered, one exposure) and forward-facing
        // captures (one short sweep under one light; fern at 3,626 steps: 25.17 dB without,
        // 24.95 and 24.93 with, over two seeds, and 3-4% faster per step) train without them.
        appearance: (c.network.appearance > 0
            && matches!(detection.kind, SceneKind::Unbounded | SceneKind::Walk))
        .then_some(nerf_model::AppearanceConfig {
            dim: c.network.appearance,
            images: train_views.len(),
        }),
        pose_refinement: (c.optimizer.pose_learning_rate > 0.0).then_some(PoseRefinementConfig {
            images: train_views.len(),
        }),
    })
}

/// The reference camera of LLFF's normalised device coordinates (model units): the average
/// of the training cameras, the first one's focal lengths over its half width and height,
/// and 0.9 of the near bound (cameras in front of the average see a little nearer).
fn ndc_reference(
    cameras: &[(nerf_pose::CameraToWorld, nerf_pose::Intrinsics)],
    near: f64,
) -> Result<PerspectiveConfig, TrainError> {
    let poses: Vec<_> = cameras.iter().map(|(c, _)| *c).collect();
    let average = nerf_pose::average_pose(&poses)
        .map_err(|e| TrainError::Data(format!("the average camera for NDC: {e}")))?;
    let Some((_, k)) = cameras.first() else {
        return Err(TrainError::Data("no training camera for NDC".into()));
    };
    let r = average.rotation_matrix();
    let p = average.position();
    Ok(PerspectiveConfig {
        rotation: std::array::from_fn(|i| std::array::from_fn(|j| r[(i, j)] as f32)),
        origin: [p.x as f32, p.y as f32, p.z as f32],
        focal: [
            (k.fx / (0.5 * f64::from(k.width))) as f32,
            (k.fy / (0.5 * f64::from(k.height))) as f32,
        ],
        near: (0.9 * near) as f32,
    })
}

/// The finest hash grid level NDC needs: twice the training images' larger side, to a power
/// of two (at most [`MAX_NDC_FINEST`]). NDC spreads the reference frustum over `2 / m` of the
/// cube's half side (m = 1.25): this gives it about 1.6 cells per pixel. Fern at 504x378
/// gets 1024, where the presets' 512 gave 0.8 cells per pixel.
fn ndc_finest_resolution(cameras: &[(nerf_pose::CameraToWorld, nerf_pose::Intrinsics)]) -> u32 {
    let side = cameras
        .iter()
        .map(|(_, k)| k.width.max(k.height))
        .max()
        .unwrap_or(0);
    side.saturating_mul(2)
        .checked_next_power_of_two()
        .unwrap_or(MAX_NDC_FINEST)
        .min(MAX_NDC_FINEST)
}

/// The largest finest level [`ndc_finest_resolution`] gives.
const MAX_NDC_FINEST: u32 = 8192;

/// The far bound of an object scene: the 90th percentile of the training views' own far
/// bounds where the format gives them (COLMAP's, from the points each image sees), else the
/// dataset's. The scene-wide maximum follows a few stray points: on `lego_colmap` one view's
/// far is 11.8 where 90% are under 6.2, and the larger far cost 1.5x the samples per ray
/// (15 against 10) and a third of the steps in a fixed budget. An object's far only has to
/// reach past the object, which nearly every view's own bounds already do.
fn object_far(data: &Dataset, train_views: &[usize]) -> f64 {
    views_far(data, train_views).unwrap_or(data.far)
}

/// The 90th percentile of the training views' own far bounds (at most the dataset's), where
/// every view has one: COLMAP's and LLFF's, not Blender's.
fn views_far(data: &Dataset, train_views: &[usize]) -> Option<f64> {
    let mut fars: Vec<f64> = train_views
        .iter()
        .filter_map(|&i| data.views[i].far)
        .filter(|f| f.is_finite() && *f > data.near)
        .collect();
    if fars.is_empty() || fars.len() < train_views.len() {
        return None;
    }
    fars.sort_by(f64::total_cmp);
    let at = ((fars.len() - 1) as f64 * 0.9).round() as usize;
    Some(fars[at].min(data.far))
}

/// The depths a depth map's colours span for `model`'s renders of `data`, world units:
/// [`Model::depth_range`], its far end brought in to the 90th percentile of the training
/// views' own far bounds where the format gives them (COLMAP's, from the points each image
/// sees). Without that, a walk-through's colours reach twice its foreground box's diagonal
/// (about 67 units on the clubroom, whose photos see 2.7-10.5), and its depth maps are
/// nearly one colour.
pub fn depth_colour_range(model: &Model, data: &Dataset, train_views: &[usize]) -> (f32, f32) {
    let (near, far) = model.depth_range();
    match views_far(data, train_views).map(|f| f as f32) {
        Some(seen) if seen > near => (near, far.min(seen)),
        _ => (near, far),
    }
}

/// The foreground of a contracted scene (model units): for a forward-facing capture, what
/// half the cameras see between near and 2.5 x near (farther depths are contracted, so that
/// samples thin out in disparity, as NDC spaces them); otherwise the cameras' own box grown by
/// half its largest extent on every side: the object of a 360-degree capture stands inside the ring
/// of cameras, and a walk-through's cameras move inside the scene (mip-NeRF 360 likewise puts
/// the cameras inside the uncontracted region).
fn foreground_box(
    cameras: &[(nerf_pose::CameraToWorld, nerf_pose::Intrinsics)],
    near: f64,
    far: f64,
    fraction: f64,
    kind: SceneKind,
) -> Result<Aabb, TrainError> {
    if kind == SceneKind::Forward
        && let Ok(b) = nerf_render::scene_bounds(cameras, near, far.min(2.5 * near), fraction)
    {
        return Ok(b);
    }
    let mut lo = [f64::INFINITY; 3];
    let mut hi = [f64::NEG_INFINITY; 3];
    for (c2w, _) in cameras {
        let p = c2w.position();
        for i in 0..3 {
            lo[i] = lo[i].min(p[i]);
            hi[i] = hi[i].max(p[i]);
        }
    }
    // Grown by half the largest extent on every axis (cameras on a ring or in a plane look
    // above and below it), at least a tenth of the far bound.
    let pad = 0.5 * (0..3).map(|i| hi[i] - lo[i]).fold(0.1 * far, f64::max);
    Ok(Aabb::new(
        std::array::from_fn(|i| (lo[i] - pad) as f32),
        std::array::from_fn(|i| (hi[i] + pad) as f32),
    )?)
}

/// The colour branch's layers for `scene`: the configuration's, or with `colour_depth = 0`
/// two for an object and one for photos. Measured at equal steps, both at once, one thread
/// each (session 23): lego 200x200 +0.34 and +0.39 dB on 25 views over two seeds; lab360
/// (1,000 steps, `--downscale 2`) 26.82 dB against 27.16 on 6 views, and its second seed
/// diverged at step 35 with two layers; the clubroom 20.66 against 20.63.
pub fn colour_layers(c: &TrainConfig, scene: SceneKind) -> usize {
    match (c.network.colour_depth, scene) {
        (0, SceneKind::Object) => 2,
        (0, _) => 1,
        (d, _) => d,
    }
}

/// The networks' shape of a configuration for a scene of the kind given.
pub fn network_shape(c: &TrainConfig, scene: SceneKind) -> NetworkShape {
    NetworkShape {
        width: c.network.width,
        depth: c.network.depth,
        skips: c.network.skips.clone(),
        colour_width: c.network.colour_width,
        colour_depth: colour_layers(c, scene),
        view_directions: c.network.view_directions,
        fine: c.sampling.fine_samples > 0 && !c.occupancy.enabled,
    }
}

fn fresh_optimizers(c: &TrainConfig, model: &Model) -> Result<Optimizers, TrainError> {
    let adam = AdamConfig {
        learning_rate: c.optimizer.learning_rate,
        beta2: c.optimizer.adam_beta2,
        epsilon: c.optimizer.adam_epsilon,
        ..AdamConfig::default()
    };
    let encoding = model.position_encoding().num_params();
    Ok(Optimizers {
        coarse: Some(Adam::new(adam, model.coarse().num_params())?),
        fine: match model.fine() {
            Some(f) => Some(Adam::new(adam, f.num_params())?),
            None => None,
        },
        position_encoding: if encoding > 0 {
            Some(Adam::new(adam, encoding)?)
        } else {
            None
        },
        appearance: match model.appearance_codes().len() {
            0 => None,
            n => Some(Adam::new(adam, n)?),
        },
        poses: match model.pose_corrections().len() {
            0 => None,
            n => Some(Adam::new(adam, n)?),
        },
    })
}

fn checked_split(data: &Dataset, source: &Path) -> Result<TrainTestSplit, TrainError> {
    let split = data.train_test_split();
    if split.train.is_empty() {
        return Err(TrainError::Data(format!(
            "{}: no training views",
            source.display()
        )));
    }
    if split.test.is_empty() {
        return Err(TrainError::Data(format!(
            "{}: no held-out views (the test split is empty)",
            source.display()
        )));
    }
    Ok(split)
}

/// A workspace of `lanes` lanes that computes the rays' gradients when `model` refines its
/// training cameras.
fn workspace_for(model: &Model, lanes: usize) -> TrainWorkspace {
    let mut w = TrainWorkspace::new(lanes);
    w.set_ray_gradients(!model.pose_corrections().is_empty());
    w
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
    /// With `sampling.depth_loss`: each training image's pixels that see a sparse point (in
    /// the split's order; empty without depth supervision or points).
    depth_pixels: Vec<Vec<DepthPixel>>,
}

/// A pixel of a training image where it sees a sparse point of the capture, and the point's
/// depth `t` along the pixel's ray (model units).
#[derive(Debug, Clone, Copy, PartialEq)]
struct DepthPixel {
    x: u32,
    y: u32,
    t: f32,
}

/// The [`DepthPixel`]s of each training image of `data` (`train`, in order): its observed
/// sparse points ([`nerf_colmap::observed_points`] of `source`) projected into it, each kept
/// where it lands in the image in front of the camera and its pixel's ray passes within a
/// pixel and a half of it (distortion or rounding aside). Empty when `depth_loss` is 0 or
/// the data has no points.
fn depth_pixels_for(
    config: &TrainConfig,
    model: &Model,
    data: &Dataset,
    train: &[usize],
    source: &Path,
) -> Result<Vec<Vec<DepthPixel>>, TrainError> {
    if config.sampling.depth_loss <= 0.0 {
        return Ok(Vec::new());
    }
    let observed = nerf_colmap::observed_points(source)?;
    if observed.is_empty() {
        return Ok(Vec::new());
    }
    let scale = model.config().scene_scale;
    let offset = model.config().pixel_offset;
    let table = train
        .iter()
        .map(|&i| {
            let v = &data.views[i];
            let Some((_, points)) = observed.iter().find(|(name, _)| v.path.ends_with(name)) else {
                return Vec::new();
            };
            let c2w = model.to_model(&v.c2w);
            let w2c = c2w.inverse();
            let k = &v.intrinsics;
            points
                .iter()
                .filter_map(|p| {
                    let p = nerf_pose::nalgebra::Point3::new(p[0], p[1], p[2]) * scale;
                    let c = w2c.world_to_camera(&p);
                    if c.z.is_nan() || c.z >= 0.0 {
                        return None;
                    }
                    // OpenGL camera axes to OpenCV's normalised coordinates.
                    let (xd, yd) = k.distort(c.x / -c.z, -c.y / -c.z);
                    let (u, w) = (k.fx * xd + k.cx - offset, k.fy * yd + k.cy - offset);
                    let (x, y) = (u.round(), w.round());
                    if !(x >= 0.0 && y >= 0.0 && x < f64::from(k.width) && y < f64::from(k.height))
                    {
                        return None;
                    }
                    let ray = pixel_ray(&c2w, k, x as u32, y as u32, offset)?;
                    let o = nerf_pose::nalgebra::Point3::from(ray.origin.map(f64::from));
                    let d = nerf_pose::nalgebra::Vector3::from(ray.direction.map(f64::from));
                    let t = (p - o).dot(&d) / d.norm_squared();
                    let miss = (p - (o + t * d)).norm();
                    // Within a pixel's footprint at that depth (distortion or rounding aside).
                    let footprint = t * d.norm() / k.fx.min(k.fy);
                    (t > 0.0 && miss <= 1.5 * footprint).then_some(DepthPixel {
                        x: x as u32,
                        y: y as u32,
                        t: t as f32,
                    })
                })
                .collect()
        })
        .collect();
    Ok(table)
}

/// One step's pixels: a ray, a target colour, its alpha (images with alpha only; else empty),
/// its depth target (with depth supervision only, NaN for a ray without one; else empty) and
/// the training image (its place in the training split) of each.
#[derive(Default)]
struct Batch {
    rays: Vec<Ray>,
    targets: Vec<[f32; 3]>,
    alphas: Vec<f32>,
    depths: Vec<f32>,
    images: Vec<u32>,
}

/// An occupancy update that emptied much of the grid.
#[derive(Debug, Clone, Copy, PartialEq)]
struct OccupancyCut {
    /// The step it came after.
    step: u64,
    /// The occupied fractions before and after.
    before: f32,
    after: f32,
}

impl OccupancyCut {
    /// What to try after a blow-up at `step`: the grid's settings if this cut came within
    /// two updates (`every` steps apart) before it, else a lower learning rate.
    fn advice(cut: Option<Self>, step: u64, every: u64, learning_rate: f64) -> String {
        let lower = format!("a lower learning_rate (now {learning_rate})");
        match cut {
            Some(c) if step <= c.step + 2 * every.max(1) => format!(
                "the occupancy grid's update at step {} had just cut the occupied cells from {:.1}% to {:.1}% while the loss was falling, so it may have emptied space the scene needs: try a later first update (--set occupancy.every={}) or none (--set occupancy.enabled=false) before {lower}",
                c.step,
                100.0 * c.before,
                100.0 * c.after,
                4 * every.max(1)
            ),
            _ => format!("try {lower}"),
        }
    }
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
    /// networks initialised from the seed, the scene box from the training cameras.
    ///
    /// # Errors
    /// [`TrainError::Config`] for a configuration [`TrainConfig::validate`] refuses,
    /// [`TrainError::Data`] for a dataset without training or held-out views, and the
    /// model's errors.
    pub fn new(
        config: TrainConfig,
        data: Dataset,
        source: impl Into<PathBuf>,
    ) -> Result<Self, TrainError> {
        config.validate()?;
        let source = source.into();
        let split = checked_split(&data, &source)?;
        let model_config = model_config_for(&config, &data, &split.train)?;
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
            },
            data,
            split,
            workspace,
            checkpoint: None,
            saved: None,
            last_cut: None,
            depth_pixels,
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
            depth_pixels,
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

    fn render_config(&self) -> RenderConfig {
        let c = &self.state.config;
        // The distortion loss was measured on a real capture only: objects train without it.
        let contracted = self
            .model
            .marcher()
            .is_some_and(|m| m.contraction().is_some());
        RenderConfig {
            perturb: c.sampling.perturb,
            raw_noise_std: c.sampling.raw_noise_std,
            chunk_rays: c.compute.chunk_rays,
            distortion: if contracted {
                c.sampling.distortion
            } else {
                0.0
            },
            random_background: c
                .sampling
                .random_background
                .applies_to(&self.data, self.model.marcher().is_some()),
            train_stop_transmittance: c.occupancy.stop_transmittance,
            train_min_alpha: c.occupancy.min_alpha,
            depth_weight: c.sampling.depth_loss,
            ..self.model.render_config()
        }
    }

    /// The training cameras with their learned corrections, as a `transforms.json` in the
    /// dataset's frame and units (each frame with its image path and its intrinsics at the
    /// training resolution); `None` without pose refinement.
    pub fn refined_cameras(&self) -> Option<nerf_colmap::TransformsJson> {
        if self.model.pose_corrections().is_empty() {
            return None;
        }
        let frames = self
            .split
            .train
            .iter()
            .enumerate()
            .map(|(image, &v)| {
                let view = &self.data.views[v];
                let m = self.model.refined_pose(image, &view.c2w).to_matrix();
                nerf_colmap::TransformsFrame {
                    file_path: view.path.to_string_lossy().into_owned(),
                    transform_matrix: std::array::from_fn(|r| std::array::from_fn(|c| m[(r, c)])),
                    camera: nerf_colmap::CameraFields::from_intrinsics(&view.intrinsics),
                    near: view.near,
                    far: view.far,
                }
            })
            .collect();
        Some(nerf_colmap::TransformsJson {
            camera: nerf_colmap::CameraFields::default(),
            aabb_scale: None,
            frames,
            nerf_rs: Some(serde_json::json!({
                "source": "pose refinement",
                "steps": self.state.step,
            })),
        })
    }

    /// The learning rate of the current step: `learning_rate * lr_decay_rate^(step /
    /// lr_decay_steps)`, or with `lr_decay_steps = 0` the rate reached at the end of the
    /// budget (`learning_rate * lr_decay_rate^progress`, [`Budget::progress`]).
    ///
    /// Over the last `cooldown` of the budget it falls a further tenfold by the end:
    /// times `0.1^((progress - (1 - cooldown)) / cooldown)`.
    pub fn learning_rate(&self) -> f64 {
        let o = &self.state.config.optimizer;
        let progress = || self.budget.progress(self.state.step, self.state.seconds);
        let rate = if o.lr_decay_steps == 0.0 {
            o.learning_rate * o.lr_decay_rate.powf(progress())
        } else {
            ExponentialDecay {
                initial: o.learning_rate,
                rate: o.lr_decay_rate,
                decay_steps: o.lr_decay_steps,
            }
            .learning_rate(self.state.step)
        };
        rate * cooldown_factor(o.cooldown, progress())
    }

    /// The step's rays, target colours and the training image (its place in the training
    /// split) of each: pixels drawn uniformly over the training images (inside the centre
    /// crop during the first steps), from the stream (seed, step).
    fn batch(&self) -> Batch {
        let c = &self.state.config;
        let n = c.optimizer.rays_per_step;
        let mut rng = ray_rng(self.state.seed() ^ 0x00ba_7c4e_5eed, self.state.step);
        let crop = self.state.step < c.schedule.centre_crop_steps;
        let fraction = c.schedule.centre_crop_fraction;
        let mut batch = Batch {
            rays: Vec::with_capacity(n),
            targets: Vec::with_capacity(n),
            alphas: Vec::with_capacity(if self.data.alphas.is_empty() { 0 } else { n }),
            images: Vec::with_capacity(n),
            ..Batch::default()
        };
        let train = &self.split.train;
        // Depth rays first: through pixels that see a sparse point, from images that have any.
        let seeing: Vec<usize> = (0..self.depth_pixels.len())
            .filter(|&i| !self.depth_pixels[i].is_empty())
            .collect();
        if !seeing.is_empty() {
            let wanted = ((n as f64 * f64::from(c.sampling.depth_rays)).round() as usize).min(n);
            for _ in 0..wanted {
                let image = seeing[rng.random_range(0..seeing.len())];
                let pixels = &self.depth_pixels[image];
                let p = pixels[rng.random_range(0..pixels.len())];
                if self.push_pixel(&mut batch, image, p.x, p.y) {
                    batch.depths.push(p.t);
                }
            }
        }
        let depth_rays = batch.rays.len();
        let mut misses = 0usize;
        while batch.rays.len() < n {
            let image = rng.random_range(0..train.len());
            let v = &self.data.views[train[image]];
            let (w, h) = (v.intrinsics.width, v.intrinsics.height);
            let range = |n: u32| {
                if crop {
                    let side = ((f64::from(n) * fraction).round() as u32).max(1);
                    let start = (n - side) / 2;
                    start..start + side
                } else {
                    0..n
                }
            };
            let x = rng.random_range(range(w));
            let y = rng.random_range(range(h));
            // A pixel whose distortion cannot be inverted; give up on pathological cameras
            // rather than loop forever.
            if !self.push_pixel(&mut batch, image, x, y) {
                misses += 1;
                if misses > 100 * n {
                    break;
                }
            }
        }
        if depth_rays > 0 {
            batch.depths.resize(batch.rays.len(), f32::NAN);
        }
        batch
    }

    /// Adds the ray through pixel (`x`, `y`) of training image `image` (its place in the
    /// split) to `batch`, with its target colour and alpha; false where the pixel has no ray.
    fn push_pixel(&self, batch: &mut Batch, image: usize, x: u32, y: u32) -> bool {
        let view = self.split.train[image];
        let v = &self.data.views[view];
        let offset = self.model.config().pixel_offset;
        let Some(ray) = pixel_ray(&self.model.to_model(&v.c2w), &v.intrinsics, x, y, offset) else {
            return false;
        };
        let ray = match self.model.pose_correction(image) {
            Some(c) => {
                let (origin, direction) = c.apply(ray.origin, ray.direction);
                Ray { origin, direction }
            }
            None => ray,
        };
        let img = &self.data.images[view];
        let (x, y) = (x as usize, y as usize);
        batch.rays.push(ray);
        batch
            .targets
            .push([img[[y, x, 0]], img[[y, x, 1]], img[[y, x, 2]]]);
        if let Some(a) = self.data.alphas.get(view) {
            batch.alphas.push(f32::from(a[[y, x]]) / 255.0);
        }
        batch.images.push(image as u32);
        true
    }

    /// Mean PSNR of the first `eval_views` held-out views (with codes: each with the code
    /// [`crate::ViewCodes`] gives it, [`crate::ViewAppearance::Auto`]).
    ///
    /// # Errors
    /// Rendering and metric errors.
    pub fn heldout_psnr(&self) -> Result<f64, TrainError> {
        let views: Vec<usize> = self
            .split
            .test
            .iter()
            .take(self.state.config.schedule.eval_views.max(1))
            .copied()
            .collect();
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
            let r = self
                .model
                .render_view_with_code(&v.c2w, &v.intrinsics, 1, code.as_deref())?;
            sum += nerf_metrics::psnr(&r.rgb.view(), &self.data.images[i].view())?;
        }
        Ok(sum / views.len() as f64)
    }

    /// A divergence found during the step under way.
    fn diverged(&self, cause: &str) -> TrainError {
        self.diverged_at(self.state.step + 1, cause)
    }

    fn diverged_at(&self, step: u64, cause: &str) -> TrainError {
        let kept = match (&self.checkpoint, self.saved) {
            (Some(p), Some((restart, step))) if p.is_file() => format!(
                "the last good checkpoint {} (step {step}, restart {restart}) is kept",
                p.display()
            ),
            (Some(p), _) if p.is_file() => format!("the checkpoint {} is kept", p.display()),
            _ => "no checkpoint had been written yet".into(),
        };
        let advice = OccupancyCut::advice(
            self.last_cut,
            step,
            self.state.config.occupancy.every,
            self.state.config.optimizer.learning_rate,
        );
        TrainError::Diverged {
            step,
            restart: self.state.restarts,
            cause: cause.to_owned(),
            kept,
            advice,
        }
    }

    /// One optimisation step: a batch, the gradient through the renderer, Adam on every
    /// trainable part (the encoding is shared by the coarse and fine networks, so their
    /// gradients are summed first), and the occupancy grid's update when it is due.
    ///
    /// # Errors
    /// [`TrainError::Diverged`] for a non-finite loss or gradient or a loss blow-up (the
    /// parameters are left as they were), [`TrainError::Data`] when no pixel gives a ray.
    pub fn step(&mut self) -> Result<StepReport, TrainError> {
        let start = Instant::now();
        let Batch {
            rays,
            targets,
            alphas,
            depths,
            images,
        } = self.batch();
        if rays.is_empty() {
            return Err(TrainError::Data(
                "no pixel of the training images gives a valid ray (check the camera distortion)"
                    .into(),
            ));
        }
        let config = self.render_config();
        let seed = self
            .state
            .seed()
            .wrapping_mul(0x9e37_79b9_7f4a_7c15)
            .wrapping_add(self.state.step);
        let stats = {
            let coarse = self.model.training_field(self.model.coarse(), &images);
            let fine = self
                .model
                .fine()
                .map(|f| self.model.training_field(f, &images));
            train_step(
                &coarse,
                fine.as_ref(),
                &rays,
                Targets {
                    rgb: &targets,
                    alpha: (!alphas.is_empty()).then_some(&alphas[..]),
                    depth: (!depths.is_empty()).then_some(&depths[..]),
                },
                &config,
                seed,
                &mut self.workspace,
            )
        };
        let stats = stats.map_err(|e| self.diverged(&e.to_string()))?;
        if !stats.loss.is_finite() {
            return Err(self.diverged(&format!("the loss is {}", stats.loss)));
        }
        if let Some(blow_up) = self.state.watch.observe(stats.loss) {
            return Err(self.diverged(&blow_up));
        }
        let lr = self.learning_rate();
        let poses = self.pose_gradient(&rays, &images);
        if let Err(e) = poses.and_then(|g| {
            self.apply_gradients(lr)?;
            self.refine_poses(lr, &g)
        }) {
            return Err(self.diverged(&e.to_string()));
        }
        self.state.step += 1;
        let oc = &self.state.config.occupancy;
        let every = oc.every.max(1);
        let step = self.state.step;
        let warming = oc.warmup && step < every && step.is_power_of_two();
        if self.model.marcher().is_some() && (step.is_multiple_of(every) || warming) {
            self.update_occupancy()?;
        }
        let seconds = start.elapsed().as_secs_f64();
        self.state.seconds += seconds;
        Ok(StepReport {
            stats,
            learning_rate: lr,
            seconds,
        })
    }

    fn apply_gradients(&mut self, lr: f64) -> Result<(), TrainError> {
        let ws = &mut self.workspace;
        // The encoding is shared by the coarse and fine fields.
        if !ws.fine.position_encoding.is_empty() {
            let fine = std::mem::take(&mut ws.fine.position_encoding);
            for (a, b) in ws.coarse.position_encoding.iter_mut().zip(&fine) {
                *a += b;
            }
        }
        let o = &mut self.optimizers;
        let Some(coarse) = o.coarse.as_mut() else {
            return Err(TrainError::Config("no optimizer state".into()));
        };
        coarse.step(self.model.coarse_mut().params_mut(), &ws.coarse.mlp, lr)?;
        if let (Some(f), Some(a)) = (self.model.fine_mut(), o.fine.as_mut()) {
            a.step(f.params_mut(), &ws.fine.mlp, lr)?;
        }
        if let Some(a) = o.position_encoding.as_mut() {
            a.step_sparse(
                self.model.position_encoding_params_mut(),
                &ws.coarse.position_encoding,
                lr,
            )?;
        }
        if let Some(a) = o.appearance.as_mut() {
            // A code the fine network also read gets both gradients.
            for (g, f) in ws.coarse.appearance.iter_mut().zip(&ws.fine.appearance) {
                *g += f;
            }
            // The table's last row is the rendering code, never trained.
            let codes = self.model.appearance_codes_mut();
            let n = codes.len();
            a.step_sparse(codes, &ws.coarse.appearance[..n], lr)?;
            self.model.set_render_appearance(None)?;
        }
        Ok(())
    }

    /// The gradient of the step's loss with respect to each training image's pose
    /// correction: the sum over its rays in the batch (`rays` as corrected, from `images`);
    /// empty without pose refinement.
    ///
    /// # Errors
    /// [`TrainError::Config`] for a gradient that is not finite.
    fn pose_gradient(&self, rays: &[Ray], images: &[u32]) -> Result<Vec<f32>, TrainError> {
        let n = self.model.pose_corrections().len() / 6;
        if n == 0 {
            return Ok(Vec::new());
        }
        let mut by_image: Vec<Vec<usize>> = vec![Vec::new(); n];
        for (i, &image) in images.iter().enumerate() {
            if let Some(b) = by_image.get_mut(image as usize) {
                b.push(i);
            }
        }
        let grads = &self.workspace.rays;
        let mut gradient = vec![0.0_f32; n * 6];
        for (image, rows) in by_image.iter().enumerate() {
            let Some(c) = self.model.pose_correction(image) else {
                continue;
            };
            if rows.is_empty() {
                continue;
            }
            let g = c.gradient(rows.iter().filter_map(|&i| {
                let g = grads.get(i)?;
                Some((rays[i].direction, g.origin, g.direction))
            }));
            for k in 0..3 {
                gradient[image * 6 + k] = g.rotation[k] as f32;
                gradient[image * 6 + 3 + k] = g.translation[k] as f32;
            }
        }
        if !gradient.iter().all(|g| g.is_finite()) {
            return Err(TrainError::Config(
                "a pose correction's gradient is not finite".into(),
            ));
        }
        Ok(gradient)
    }

    /// Pose refinement's step: Adam on the corrections with `gradient` (from
    /// [`Trainer::pose_gradient`]) at `pose_learning_rate`, decayed as `lr`, then the motion
    /// all cameras share is removed ([`nerf_pose::remove_common_motion`]). Nothing without
    /// pose refinement.
    fn refine_poses(&mut self, lr: f64, gradient: &[f32]) -> Result<(), TrainError> {
        let Some(adam) = self.optimizers.poses.as_mut() else {
            return Ok(());
        };
        let n = self.model.pose_corrections().len() / 6;
        let o = &self.state.config.optimizer;
        let pose_lr = o.pose_learning_rate * lr / o.learning_rate;
        adam.step_sparse(self.model.pose_corrections_mut(), gradient, pose_lr)?;
        let centres: Vec<_> = self
            .split
            .train
            .iter()
            .map(|&v| {
                self.model
                    .to_model(&self.data.views[v].c2w)
                    .position()
                    .coords
            })
            .collect();
        let mut corrections: Vec<_> = (0..n)
            .filter_map(|i| self.model.pose_correction(i))
            .collect();
        nerf_pose::remove_common_motion(&mut corrections, &centres);
        for (slot, c) in self
            .model
            .pose_corrections_mut()
            .chunks_exact_mut(6)
            .zip(&corrections)
        {
            for k in 0..3 {
                slot[k] = c.rotation[k] as f32;
                slot[3 + k] = c.translation[k] as f32;
            }
        }
        Ok(())
    }

    /// Re-estimates the occupancy grid from the network's density at one random point per
    /// cell (seeded by the step), folded in by [`nerf_render::Marcher::update_grid`] in the march's
    /// measure (in NDC the density times the map's stretch; with the box the plain density).
    fn update_occupancy(&mut self) -> Result<(), TrainError> {
        let Some(marcher) = self.model.marcher() else {
            return Ok(());
        };
        let mut rng = ray_rng(self.state.seed() ^ 0x0cc0_9a4c, self.state.step);
        let before = marcher.grid().occupancy();
        let points = marcher.grid().sample_points(&mut rng);
        let sigma = self.model.field_densities(&points)?;
        let decay = self.state.config.occupancy.decay;
        let updated = match self.model.marcher_mut() {
            Some(m) => m.update_grid(&points, sigma, decay),
            None => return Ok(()),
        };
        let occupancy = updated.map_err(|e| self.diverged(&e.to_string()))?;
        if occupancy < 0.5 * before && self.state.watch.healthy() {
            self.last_cut = Some(OccupancyCut {
                step: self.state.step,
                before,
                after: occupancy,
            });
        }
        // An empty grid leaves no sample to train: final, unless the images are all
        // background and the loss says so.
        let loss = self.state.watch.smoothed.unwrap_or(1.0);
        if occupancy == 0.0 && loss >= LossWatch::FLOOR {
            return Err(self.diverged_at(
                self.state.step,
                &format!(
                    "the density collapsed: every cell of the occupancy grid fell below the threshold, so no sample is left to train, while the loss is {loss:.5}"
                ),
            ));
        }
        Ok(())
    }

    /// Writes the checkpoint (model, optimizers, state) to `path`, atomically.
    ///
    /// # Errors
    /// The model file's errors.
    pub fn save(&mut self, path: &Path) -> Result<(), TrainError> {
        let train = serde_json::to_value(&self.state)
            .map_err(|e| TrainError::Config(format!("cannot write the training state: {e}")))?;
        self.model.save_checkpoint(path, &self.optimizers, train)?;
        if self.checkpoint.as_deref() == Some(path) {
            self.saved = Some((self.state.restarts, self.state.step));
        }
        Ok(())
    }

    fn save_own(&mut self, observer: &mut impl Observer) -> Result<(), TrainError> {
        if let Some(path) = self.checkpoint.clone() {
            self.save(&path)?;
            observer
                .on_checkpoint(&CheckpointEvent::Saved {
                    path,
                    step: self.state.step,
                })
                .map_err(TrainError::Observer)?;
        }
        Ok(())
    }

    /// Whether a divergence now starts the run again from the next seed rather than
    /// stopping it: while restarts are left (`max_restarts`) and before this restart has a
    /// checkpoint (one written, or the one a resumed run came from), so that nothing trained
    /// is thrown away. An early blow-up depends on the initialisation (lab360 with two
    /// colour layers diverged at step 35 with seed 1 and trained with seeds 0 and 2).
    fn may_restart_after_divergence(&self) -> bool {
        let checkpointed = matches!(self.saved, Some((r, _)) if r == self.state.restarts);
        !checkpointed && self.state.restarts < self.state.config.schedule.max_restarts
    }

    /// Fresh networks from the next seed.
    fn restart(&mut self) -> Result<(), TrainError> {
        self.state.restarts += 1;
        self.state.step = 0;
        self.state.watch = LossWatch::default();
        self.last_cut = None;
        let seed = self.state.seed();
        self.model = Model::init(
            self.model.config().clone(),
            &network_shape(&self.state.config, self.model.config().scene),
            seed,
        )?;
        self.optimizers = fresh_optimizers(&self.state.config, &self.model)?;
        Ok(())
    }

    /// Trains until `budget` is spent or the observer asks to stop: log rows, held-out
    /// evaluations every `eval_every` steps, the restart check, a restart from the next seed
    /// when a step diverges before this start's first checkpoint (up to `max_restarts`;
    /// [`Trainer::step`] alone never restarts), checkpoints every `checkpoint_every` steps
    /// (deferred while the loss is rising) and at the end; then the final held-out PSNR. A
    /// seconds budget counts across restarts, a steps budget starts again with each.
    ///
    /// # Errors
    /// [`TrainError::Config`] for a budget with neither steps nor seconds, the step's
    /// errors (a divergence once no restart is left or after a checkpoint: the last good
    /// checkpoint is kept), and the observer's.
    pub fn run(
        &mut self,
        budget: Budget,
        observer: &mut impl Observer,
    ) -> Result<RunSummary, TrainError> {
        if budget.steps == 0 && (budget.seconds.is_nan() || budget.seconds <= 0.0) {
            return Err(TrainError::Config(
                "nothing to do: give --steps or --minutes".into(),
            ));
        }
        self.budget = budget;
        let c = self.state.config.clone();
        let rays_per_step = c.optimizer.rays_per_step;
        let obs = |r: Result<(), ObserverError>| r.map_err(TrainError::Observer);
        let mut window: Vec<f64> = Vec::new();
        let mut last_heldout: Option<f64> = None;
        // The step of the last evaluation and its PSNR.
        let mut evaluated: Option<(u64, f64)> = None;
        let mut interrupted = false;
        let spent = |step: u64, seconds: f64| {
            (budget.steps > 0 && step >= budget.steps)
                || (budget.seconds > 0.0 && seconds >= budget.seconds)
        };
        loop {
            if spent(self.state.step, self.state.seconds) {
                break;
            }
            if observer.should_stop() {
                interrupted = true;
                break;
            }
            let report = match self.step() {
                Ok(report) => report,
                Err(TrainError::Diverged { step, cause, .. })
                    if self.may_restart_after_divergence() =>
                {
                    obs(observer.on_restart(&Restart {
                        step,
                        cause: RestartCause::Diverged { cause },
                        next_seed: self.state.seed() + 1,
                    }))?;
                    self.restart()?;
                    window.clear();
                    last_heldout = None;
                    evaluated = None;
                    continue;
                }
                Err(e) => return Err(e),
            };
            window.push(report.seconds);
            if window.len() > RATE_WINDOW {
                window.remove(0);
            }
            let stats = report.stats;
            let step = self.state.step;
            let s = &c.schedule;
            // The last step is evaluated too, so that the held-out curve ends at the end.
            let eval_now = (s.eval_every > 0 && step.is_multiple_of(s.eval_every))
                || (s.restart_check_step > 0 && step == s.restart_check_step)
                || spent(step, self.state.seconds);
            let heldout = if eval_now {
                let p = self.heldout_psnr()?;
                last_heldout = Some(p);
                evaluated = Some((step, p));
                Some(p)
            } else {
                None
            };
            let samples_per_ray = stats.samples as f64 / rays_per_step as f64;
            if step.is_multiple_of(s.log_every.max(1)) || heldout.is_some() || step == 1 {
                obs(observer.on_log(&LogRow {
                    step,
                    seconds: self.state.seconds,
                    loss: stats.loss,
                    train_psnr: stats.psnr(),
                    heldout_psnr: heldout,
                    learning_rate: report.learning_rate,
                    restart: self.state.restarts,
                    samples_per_ray,
                }))?;
            }
            let progress = Progress {
                step,
                restart: self.state.restarts,
                seconds: self.state.seconds,
                loss: stats.loss,
                train_psnr: stats.psnr(),
                heldout_psnr: last_heldout,
                rays_per_second: (window.len() * rays_per_step) as f64 / window.iter().sum::<f64>(),
                samples_per_ray,
                occupancy: self.model.marcher().map(|m| m.grid().occupancy()),
            };
            obs(observer.on_step(&progress))?;
            if let Some(p) = heldout {
                obs(observer.on_evaluation(&progress))?;
                if step == s.restart_check_step
                    && p < s.restart_min_psnr
                    && self.state.restarts < s.max_restarts
                {
                    obs(observer.on_restart(&Restart {
                        step,
                        cause: RestartCause::LowPsnr {
                            psnr: p,
                            min_psnr: s.restart_min_psnr,
                        },
                        next_seed: self.state.seed() + 1,
                    }))?;
                    self.restart()?;
                    last_heldout = None;
                    evaluated = None;
                    continue;
                }
            }
            if s.checkpoint_every > 0 && step.is_multiple_of(s.checkpoint_every) {
                if self.state.watch.healthy() {
                    self.save_own(observer)?;
                } else if self.checkpoint.is_some() {
                    obs(observer.on_checkpoint(&CheckpointEvent::Deferred { step }))?;
                }
            }
        }
        self.save_own(observer)?;
        let heldout_psnr = match evaluated {
            _ if interrupted => None,
            Some((step, p)) if step == self.state.step => Some(p),
            _ => Some(self.heldout_psnr()?),
        };
        Ok(RunSummary {
            steps: self.state.step,
            seconds: self.state.seconds,
            restarts: self.state.restarts,
            rays_per_step,
            interrupted,
            heldout_psnr,
            heldout_views: c.schedule.eval_views.min(self.split.test.len()),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nerf_pose::{Intrinsics, pose_spherical};

    /// `fast`'s colour branch follows the scene (two layers for an object, one for photos);
    /// a depth that is set is kept whatever the scene.
    #[test]
    fn the_colour_layers_follow_the_scene_unless_set() {
        let fast = TrainConfig::fast();
        assert_eq!(fast.network.colour_depth, 0);
        let kinds = [
            (SceneKind::Object, 2),
            (SceneKind::Unbounded, 1),
            (SceneKind::Forward, 1),
            (SceneKind::Walk, 1),
        ];
        for (kind, layers) in kinds {
            assert_eq!(colour_layers(&fast, kind), layers, "{kind:?}");
            assert_eq!(network_shape(&fast, kind).colour_depth, layers, "{kind:?}");
            let set = fast.clone().set("colour_depth=3").unwrap();
            assert_eq!(colour_layers(&set, kind), 3, "{kind:?}");
        }
        assert_eq!(colour_layers(&TrainConfig::tiny(), SceneKind::Object), 1);
    }

    /// Depth supervision on the statue: nearly every sparse point a training image sees
    /// becomes a depth pixel, each within a pixel and a half of the COLMAP feature that
    /// observed it (at the loaded resolution), at a depth in front of the camera; and the
    /// run says so at start.
    #[test]
    fn the_statues_points_land_on_their_features() {
        let Some(source) = nerf_tests::data_dir("colmap_statue") else {
            return;
        };
        let downscale = 4;
        let options = nerf_colmap::LoadOptions {
            downscale,
            ..nerf_colmap::LoadOptions::default()
        };
        let data = nerf_colmap::load(&source, &options).unwrap();
        let config = TrainConfig::fast().set("depth_loss=0.1").unwrap();
        let trainer = Trainer::new(config, data, &source).unwrap();
        let model = nerf_colmap::Reconstruction::read(&source.join("sparse/0")).unwrap();
        assert!(trainer.describe().contains("depth supervision at"));
        assert_eq!(trainer.depth_pixels.len(), trainer.split.train.len());
        for (pixels, &view) in trainer.depth_pixels.iter().zip(&trainer.split.train) {
            let path = &trainer.data.views[view].path;
            let image = model
                .images
                .values()
                .find(|i| path.ends_with(&i.name))
                .unwrap();
            let features: Vec<(f64, f64)> = image
                .points2d
                .iter()
                .filter(|p| p.point3d_id.is_some())
                .map(|p| (p.x / f64::from(downscale), p.y / f64::from(downscale)))
                .collect();
            assert!(
                features.len() > 50 && pixels.len() * 10 >= features.len() * 9,
                "{}: {} depth pixels of {} points",
                image.name,
                pixels.len(),
                features.len()
            );
            for p in pixels {
                let (x, y) = (f64::from(p.x) + 0.5, f64::from(p.y) + 0.5);
                let nearest = features
                    .iter()
                    .map(|(u, v)| (u - x).hypot(v - y))
                    .fold(f64::INFINITY, f64::min);
                assert!(nearest <= 1.5, "{}: {p:?} is {nearest} px off", image.name);
                assert!(p.t > 0.0 && p.t.is_finite(), "{p:?}");
            }
        }
    }

    /// The cooldown leaves the rate alone until its last fraction of the budget, then
    /// falls without a jump, monotonically, to a tenth at the end.
    #[test]
    fn the_cooldown_falls_tenfold_over_the_last_fraction() {
        for p in [0.0, 0.5, 1.0] {
            assert_eq!(cooldown_factor(0.0, p), 1.0);
        }
        assert_eq!(cooldown_factor(0.1, 0.9), 1.0);
        assert_eq!(cooldown_factor(0.1, 0.2), 1.0);
        assert!((cooldown_factor(0.1, 1.0) - 0.1).abs() < 1e-12);
        assert!((cooldown_factor(0.1, 0.95) - 0.1_f64.sqrt()).abs() < 1e-12);
        let mut last = 1.0;
        for i in 0..=1000 {
            let f = cooldown_factor(0.25, f64::from(i) / 1000.0);
            assert!(f <= last && last - f < 0.01, "step {i}: {last} -> {f}");
            last = f;
        }
    }

    fn ring(fars: &[Option<f64>]) -> Dataset {
        let k = Intrinsics::pinhole(50.0, 50.0, 25.0, 25.0, 50, 50);
        let views = fars
            .iter()
            .enumerate()
            .map(|(i, &far)| nerf_colmap::View {
                path: "x.jpg".into(),
                c2w: pose_spherical(10.0 * i as f64, -30.0, 4.0),
                intrinsics: k,
                near: far.map(|_| 2.5),
                far,
            })
            .collect();
        Dataset {
            views,
            images: Vec::new(),
            splits: Default::default(),
            near: 2.5,
            far: fars.iter().flatten().fold(6.0, |a, &b| f64::max(a, b)),
            background: [1.0; 3],
            transparent: false,
            alphas: Vec::new(),
        }
    }

    /// Forward-facing cameras on a small grid, all looking down world -z.
    fn forward_rig() -> Dataset {
        let k = Intrinsics::pinhole(60.0, 60.0, 40.0, 30.0, 80, 60);
        let views = (0..9)
            .map(|i| nerf_colmap::View {
                path: "x.jpg".into(),
                c2w: nerf_pose::CameraToWorld::from_parts(
                    Default::default(),
                    nerf_pose::nalgebra::Vector3::new(
                        0.2 * (i % 3) as f64,
                        0.1 * (i / 3) as f64,
                        0.0,
                    ),
                ),
                intrinsics: k,
                near: Some(2.0),
                far: Some(20.0),
            })
            .collect();
        Dataset {
            views,
            images: Vec::new(),
            splits: Default::default(),
            near: 2.0,
            far: 20.0,
            background: [1.0; 3],
            transparent: false,
            alphas: Vec::new(),
        }
    }

    #[test]
    fn a_blow_up_soon_after_the_grid_emptied_points_at_the_grid() {
        let cut = OccupancyCut {
            step: 16,
            before: 1.0,
            after: 0.2,
        };
        let soon = OccupancyCut::advice(Some(cut), 29, 16, 0.01);
        assert!(
            soon.contains("update at step 16")
                && soon.contains("from 100.0% to 20.0%")
                && soon.contains("occupancy.every=64")
                && soon.contains("learning_rate (now 0.01)"),
            "{soon}"
        );
        for (cut, step) in [(Some(cut), 49), (None, 17)] {
            let advice = OccupancyCut::advice(cut, step, 16, 0.01);
            assert_eq!(
                advice, "try a lower learning_rate (now 0.01)",
                "step {step}"
            );
        }
    }

    #[test]
    fn progress_is_the_larger_spent_fraction_of_the_budget() {
        let both = Budget {
            steps: 100,
            seconds: 60.0,
        };
        assert_eq!(both.progress(25, 30.0), 0.5);
        assert_eq!(both.progress(75, 30.0), 0.75);
        assert_eq!(both.progress(500, 0.0), 1.0);
        let steps = Budget {
            steps: 100,
            seconds: 0.0,
        };
        assert_eq!(steps.progress(10, 1e9), 0.1);
        let seconds = Budget {
            steps: 0,
            seconds: 60.0,
        };
        assert_eq!(seconds.progress(1000, 15.0), 0.25);
        assert_eq!(seconds.progress(1000, f64::NAN), 0.0);
        let none = Budget {
            steps: 0,
            seconds: 0.0,
        };
        assert_eq!(none.progress(1000, 1000.0), 0.0);
    }

    /// The presets' `forward_map = "ndc"` gives a forward scene the perspective map of the
    /// average camera (its focal lengths over the half sizes, 0.9 of the near bound);
    /// `"box"` the box, and other kinds of scene the box whatever the setting.
    #[test]
    fn ndc_maps_a_forward_scene_from_the_average_camera() {
        let data = forward_rig();
        let all: Vec<usize> = (0..9).collect();
        let ndc = TrainConfig::fast();
        let c = model_config_for(&ndc, &data, &all).unwrap();
        assert_eq!(c.scene, SceneKind::Forward);
        // The preset has codes, but a forward-facing sweep trains without them.
        assert!(ndc.network.appearance > 0 && c.appearance.is_none());
        let p = c
            .march
            .as_ref()
            .unwrap()
            .contraction
            .as_ref()
            .unwrap()
            .perspective
            .unwrap();
        let scale = c.scene_scale as f32;
        assert!((p.near - 0.9 * 2.0 * scale).abs() < 1e-5, "{p:?}");
        assert_eq!(p.focal, [1.5, 2.0]);
        assert!(
            (p.origin[0] - 0.2 * scale).abs() < 1e-5 && (p.origin[1] - 0.1 * scale).abs() < 1e-5
        );
        // The model builds its marcher from it: the average camera's axis maps to the centre
        // line of the cube, its near plane to the front.
        let model = Model::init(c.clone(), &network_shape(&ndc, c.scene), 0).unwrap();
        let m = model.marcher().unwrap().contraction().unwrap();
        assert!(m.is_perspective());
        let q = m.contract([p.origin[0], p.origin[1], -p.near]);
        assert!(
            q[0].abs() < 1e-5 && q[1].abs() < 1e-5 && (q[2] + 2.0).abs() < 1e-5,
            "{q:?}"
        );
        // NDC's finest grid level: twice the larger side (80), to a power of two.
        let finest = |c: &ModelConfig| c.position_encoding.finest_resolution().unwrap_or(0);
        assert_eq!(finest(&c), 512);
        let mut coarse = ndc.clone();
        coarse.encoding.hash_finest_resolution = 64;
        assert_eq!(
            finest(&model_config_for(&coarse, &data, &all).unwrap()),
            256
        );
        let boxed =
            model_config_for(&ndc.clone().set("forward_map=box").unwrap(), &data, &all).unwrap();
        assert_eq!(finest(&boxed), 512);
        let mut boxed_coarse = coarse.clone().set("forward_map=box").unwrap();
        boxed_coarse.encoding.hash_finest_resolution = 64;
        assert_eq!(
            finest(&model_config_for(&boxed_coarse, &data, &all).unwrap()),
            64
        );
        assert!(
            boxed
                .march
                .unwrap()
                .contraction
                .unwrap()
                .perspective
                .is_none()
        );
        let ring = ring(&[None; 12]);
        let ring_views: Vec<usize> = (0..12).collect();
        let c = model_config_for(&ndc, &ring, &ring_views).unwrap();
        assert_eq!(c.scene, SceneKind::Unbounded);
        // A 360-degree capture of photos keeps its codes.
        assert_eq!(c.appearance.map(|a| a.dim), Some(ndc.network.appearance));
        assert!(
            c.march
                .and_then(|m| m.contraction)
                .is_none_or(|c| c.perspective.is_none())
        );
    }

    #[test]
    fn depth_colours_span_what_the_training_views_see() {
        // 19 views see out to 5.0-5.9; two see stray points at 40 and 50.
        let mut fars: Vec<Option<f64>> = (0..19).map(|i| Some(5.0 + 0.05 * i as f64)).collect();
        fars.extend([Some(40.0), Some(50.0)]);
        let model_of = |data: &Dataset, views: &[usize]| {
            let c = TrainConfig::fast();
            let mc = model_config_for(&c, data, views).unwrap();
            Model::init(mc, &network_shape(&c, SceneKind::Unbounded), 0).unwrap()
        };
        let all: Vec<usize> = (0..fars.len()).collect();
        let seen = ring(&fars);
        let model = model_of(&seen, &all);
        let (near, far) = model.depth_range();
        let (n, f) = depth_colour_range(&model, &seen, &all);
        assert_eq!(n, near);
        assert!(f < far && (5.8..=6.0).contains(&f), "{f} of {near}..{far}");
        // Without per-view bounds the model's range stays.
        let blind = ring(&[None; 12]);
        let twelve: Vec<usize> = (0..12).collect();
        let model = model_of(&blind, &twelve);
        assert_eq!(
            depth_colour_range(&model, &blind, &twelve),
            model.depth_range()
        );
    }

    #[test]
    fn an_objects_far_ignores_a_few_stray_views() {
        // 19 views see the object out to 5.0-5.9; two see stray points at 11 and 12.
        let mut fars: Vec<Option<f64>> = (0..19).map(|i| Some(5.0 + 0.05 * i as f64)).collect();
        fars.extend([Some(11.0), Some(12.0)]);
        let data = ring(&fars);
        let all: Vec<usize> = (0..fars.len()).collect();
        let far = object_far(&data, &all);
        assert!((5.8..=6.0).contains(&far), "far {far}");
        // Leaving the two stray views out of training changes nothing.
        assert!((5.8..=6.0).contains(&object_far(&data, &all[..19])));
        // Without per-view bounds (Blender), or with only some, the dataset's far stays.
        let mut partial = fars.clone();
        partial[3] = None;
        assert_eq!(object_far(&ring(&partial), &all), 12.0);
        assert_eq!(object_far(&ring(&[None; 5]), &[0, 1, 2, 3, 4]), 6.0);
    }
}
