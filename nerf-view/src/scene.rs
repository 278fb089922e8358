//! What the viewer shows: the model (replaceable while a run trains), the training cameras
//! and their photos, where to start, and the run's numbers.

use std::path::PathBuf;
use std::sync::{Arc, Mutex, RwLock};

use ndarray::Array3;
use nerf_model::{Model, Rendered};
use nerf_pose::nalgebra::{Point3, Unit, Vector3};
use nerf_pose::{CameraToWorld, Intrinsics};

/// A training camera.
#[derive(Debug, Clone)]
pub struct SceneCamera {
    /// Its image's name.
    pub name: String,
    /// Camera-to-world, OpenGL axes.
    pub c2w: CameraToWorld,
    /// Its intrinsics at the resolution the model renders.
    pub intrinsics: Intrinsics,
}

impl SceneCamera {
    /// The camera of a dataset's view, named by its image file.
    pub fn from_view(view: &nerf_data::View) -> Self {
        Self {
            name: view
                .path
                .file_name()
                .map(|n| n.to_string_lossy().into_owned())
                .unwrap_or_default(),
            c2w: view.c2w,
            intrinsics: view.intrinsics,
        }
    }
}

/// While a run trains: at most this many frames per second for each page.
const TRAINING_FPS: f64 = 10.0;

/// The scene a viewer serves.
#[derive(Debug)]
pub struct Scene {
    model: RwLock<Arc<Model>>,
    /// The training cameras.
    pub cameras: Vec<SceneCamera>,
    /// Their photos, when loaded (for the side-by-side comparison).
    pub photos: Vec<Option<Array3<f32>>>,
    /// Where the view starts and `reset` returns.
    pub start: CameraToWorld,
    /// What the orbit turns about.
    pub target: Point3<f64>,
    /// The world's up.
    pub up: Unit<Vector3<f64>>,
    /// The folder a saved camera path goes to.
    pub run_dir: PathBuf,
    /// The run's numbers shown in the page (steps, PSNR, ...), JSON.
    info: Mutex<serde_json::Value>,
    version: std::sync::atomic::AtomicU64,
    pages: std::sync::atomic::AtomicUsize,
    /// A small pool of its own for rendering (while a run trains), else rayon's global one.
    pool: Option<rayon::ThreadPool>,
    /// Only previews (no full-size stills): the trainer keeps the cores.
    previews_only: bool,
}

impl Scene {
    /// A scene of `model` seen by `cameras` (at least one).
    pub fn new(
        model: Model,
        cameras: Vec<SceneCamera>,
        photos: Vec<Option<Array3<f32>>>,
        run_dir: PathBuf,
        info: serde_json::Value,
    ) -> Self {
        let poses: Vec<CameraToWorld> = cameras.iter().map(|c| c.c2w).collect();
        let target = nerf_pose::centre_of_attention(&poses)
            .or_else(|_| nerf_pose::mean_camera_centre(&poses))
            .unwrap_or_else(|_| Point3::origin());
        let up = nerf_pose::mean_up(&poses).unwrap_or_else(|_| Vector3::z_axis());
        let start = poses
            .first()
            .copied()
            .unwrap_or_else(|| nerf_pose::pose_spherical(0.0, -30.0, 4.0));
        Self {
            model: RwLock::new(Arc::new(model)),
            cameras,
            photos,
            start,
            target,
            up,
            run_dir,
            info: Mutex::new(info),
            version: std::sync::atomic::AtomicU64::new(0),
            pages: std::sync::atomic::AtomicUsize::new(0),
            pool: None,
            previews_only: false,
        }
    }

    /// For a run in training: rendering on `threads` threads of its own, previews only, so
    /// that the page never starves the trainer.
    pub fn while_training(mut self, threads: usize) -> Self {
        self.pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads.max(1))
            .thread_name(|i| format!("nerf-view render {i}"))
            .build()
            .ok();
        self.previews_only = true;
        self
    }

    /// Whether full-size stills are rendered.
    pub fn stills(&self) -> bool {
        !self.previews_only
    }

    /// The shortest time between two frames of a page (none unless training).
    pub fn frame_interval(&self) -> std::time::Duration {
        if self.previews_only {
            std::time::Duration::from_secs_f64(1.0 / TRAINING_FPS)
        } else {
            std::time::Duration::ZERO
        }
    }

    /// Pages connected now.
    pub fn pages(&self) -> usize {
        self.pages.load(std::sync::atomic::Ordering::Relaxed)
    }

    pub(crate) fn page_opened(&self) {
        self.pages
            .fetch_add(1, std::sync::atomic::Ordering::Relaxed);
    }

    pub(crate) fn page_closed(&self) {
        self.pages
            .fetch_sub(1, std::sync::atomic::Ordering::Relaxed);
    }

    /// The model now.
    pub fn model(&self) -> Arc<Model> {
        match self.model.read() {
            Ok(m) => Arc::clone(&m),
            Err(poisoned) => Arc::clone(&poisoned.into_inner()),
        }
    }

    /// Replaces the model (a snapshot of a run in training) and its numbers; pages re-render.
    pub fn publish(&self, model: Model, info: serde_json::Value) {
        match self.model.write() {
            Ok(mut m) => *m = Arc::new(model),
            Err(poisoned) => *poisoned.into_inner() = Arc::new(model),
        }
        self.set_info(info);
    }

    /// Replaces the run's numbers.
    pub fn set_info(&self, info: serde_json::Value) {
        if let Ok(mut i) = self.info.lock() {
            *i = info;
        }
        self.version
            .fetch_add(1, std::sync::atomic::Ordering::Relaxed);
    }

    /// The run's numbers.
    pub fn info(&self) -> serde_json::Value {
        self.info.lock().map(|i| i.clone()).unwrap_or_default()
    }

    /// Counts publications: a page re-renders when it changes.
    pub fn version(&self) -> u64 {
        self.version.load(std::sync::atomic::Ordering::Relaxed)
    }

    /// The default intrinsics: the first camera's.
    pub fn intrinsics(&self) -> Intrinsics {
        self.cameras
            .first()
            .map(|c| c.intrinsics)
            .unwrap_or_else(|| Intrinsics::pinhole(400.0, 400.0, 200.0, 200.0, 400, 400))
    }

    /// Renders a view.
    ///
    /// # Errors
    /// The model's message.
    pub fn render(&self, c2w: &CameraToWorld, k: &Intrinsics) -> Result<Rendered, String> {
        let model = self.model();
        let render = || model.render_view(c2w, k, 1).map_err(|e| e.to_string());
        match &self.pool {
            Some(pool) => pool.install(render),
            None => render(),
        }
    }
}
