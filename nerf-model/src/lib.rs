//! A trained NeRF scene as a type, and its file.
//!
//! - [`ModelConfig`]: typed settings (serde on every part): [`PositionEncoding`] (frequency
//!   or hash grid), [`DirectionEncoding`] (frequency or spherical harmonics), the density
//!   activation, bounds, samples, the occupancy grid ([`MarchConfig`]) and the scene scale.
//! - [`Model`]: the networks, encodings and occupancy grid; [`Model::render_view`] renders a
//!   camera in world units, [`Model::densities`] queries the density field.
//! - The file: [`Model::save_checkpoint`] / [`Model::load_checkpoint`] (atomic writes; every
//!   value read is checked before use, and files of earlier versions still load);
//!   [`Model::snapshot`] copies a model in memory the same way.
//!
//! ```
//! use nerf_model::{Model, ModelConfig, NetworkShape};
//! use nerf_pose::{Intrinsics, pose_spherical};
//!
//! let shape = NetworkShape { width: 16, depth: 2, skips: vec![], colour_width: 8, colour_depth: 1, view_directions: true, fine: false };
//! let model = Model::init(ModelConfig::original(), &shape, 0)?;
//! let k = Intrinsics::pinhole(8.0, 8.0, 4.0, 4.0, 8, 8);
//! let view = model.render_view(&pose_spherical(0.0, -30.0, 4.0), &k, 1)?;
//! assert_eq!(view.rgb.dim(), (8, 8, 3));
//!
//! let dir = tempfile::tempdir()?;
//! let path = nerf_model::checkpoint_path(dir.path());
//! model.save(&path)?;
//! let back = Model::load(&path)?;
//! assert_eq!(back.config(), model.config());
//!
//! // A copy in memory renders the same view.
//! let copy = model.snapshot()?;
//! assert_eq!(copy.render_view(&pose_spherical(0.0, -30.0, 4.0), &k, 1)?.rgb, view.rgb);
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```
#![deny(missing_docs)]

mod config;
mod error;
mod file;
mod model;

pub use config::{
    AppearanceConfig, ContractionConfig, DirectionEncoding, MAX_APPEARANCE_DIM,
    MAX_APPEARANCE_IMAGES, MAX_SAMPLES_PER_RAY, MarchConfig, ModelConfig, PerspectiveConfig,
    PoseRefinementConfig, PositionEncoding, SceneKind, scene_scale_for,
};
pub use error::ModelError;
pub use file::{CHECKPOINT_FILE, Optimizers, Saved, checkpoint_path, remove_stale_temporaries};
pub use model::{Model, NetworkShape, Rendered, scaled_pose};
pub use nerf_render::DensityActivation;
