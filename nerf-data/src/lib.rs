//! The dataset layer: one [`Dataset`] type for every format nerf-rs trains on, images as
//! linear f32 RGB (`H x W x 3`, RGBA composited on a background), per-view intrinsics and
//! camera-to-world poses (OpenGL axes), named splits and near/far bounds.
//!
//! One module per format: Blender scenes and any `transforms.json` ([`load_blender`],
//! [`load_transforms`]), the tiny NeRF's npz ([`load_npz`]), LLFF ([`load_llff`]) and a
//! COLMAP model with its images ([`load_colmap`], through `nerf-colmap`'s model reader and
//! conversion). [`detect`] picks the loader from what a path holds, and [`load`] calls it.
//! Images are decoded in parallel (rayon); errors are `nerf-colmap`'s [`ColmapError`],
//! naming the file.
//!
//! These types lived in `nerf-colmap` before this crate; `nerf_colmap::Dataset` and its
//! loaders are now `nerf_data::Dataset` and the same names here.
#![deny(missing_docs)]

use std::collections::BTreeMap;
use std::path::PathBuf;

use ndarray::{Array2, Array3};
use nerf_pose::CameraToWorld;

mod colmap;
mod detect;
mod images;
mod llff;
mod npz;
mod splits;
mod transforms;

pub use colmap::load_colmap;
pub use detect::{
    Format, ObservedPoints, PROCESS_IN_PROGRESS, detect, load, observed_points, points,
    to_source_frame,
};
pub use images::{alpha_bytes, downscale_image, has_alpha, read_image};
pub use llff::{LlffPose, load_llff, parse_poses_bounds};
pub use nerf_colmap::ColmapError;
pub use nerf_pose::Intrinsics;
pub use npz::{load_npz, load_npz_bytes};
pub use splits::TrainTestSplit;
pub use transforms::{load_blender, load_transforms};

/// One camera view of a dataset.
#[derive(Debug, Clone, PartialEq)]
pub struct View {
    /// The image file.
    pub path: PathBuf,
    /// Camera-to-world, OpenGL axes.
    pub c2w: CameraToWorld,
    /// Intrinsics at the loaded resolution.
    pub intrinsics: Intrinsics,
    /// Near bound along the view axis, if the format gives one.
    pub near: Option<f64>,
    /// Far bound.
    pub far: Option<f64>,
}

/// Images with their cameras.
#[derive(Debug, Clone, PartialEq)]
pub struct Dataset {
    /// The views, in file order.
    pub views: Vec<View>,
    /// One image per view, `H x W x 3`, linear in the file's values, in `[0, 1]` (empty when
    /// loaded with `cameras_only`).
    pub images: Vec<Array3<f32>>,
    /// Named splits (`train`, `val`, `test`) as indices into `views`.
    pub splits: BTreeMap<String, Vec<usize>>,
    /// Scene-wide near bound (smallest per-view near, or the format's customary one).
    pub near: f64,
    /// Scene-wide far bound.
    pub far: f64,
    /// The colour transparent pixels were composited on.
    pub background: [f32; 3],
    /// Whether the images have an alpha channel (a rendered object on a background, as the
    /// Blender scenes), judged from the first image's header.
    pub transparent: bool,
    /// When `transparent`: each image's alpha at the loaded resolution (`H x W`, 0 clear to
    /// 255 opaque; 255 throughout for an image without alpha), so that a target can be
    /// composited again on another colour. Empty for opaque photos and with `cameras_only`.
    pub alphas: Vec<Array2<u8>>,
}

/// How to load.
#[derive(Clone)]
pub struct LoadOptions<'a> {
    /// Integer downscale factor applied at load by area averaging (1 = full size).
    pub downscale: u32,
    /// Background for RGBA images (white for Blender scenes).
    pub background: [f32; 3],
    /// Called with (images done, total) as images are decoded.
    pub progress: Option<&'a (dyn Fn(usize, usize) + Sync)>,
    /// Read only the cameras: image headers are checked for their size, no pixel is decoded,
    /// and `Dataset::images` stays empty (the npz format, which holds its pixels, ignores it).
    pub cameras_only: bool,
}

impl std::fmt::Debug for LoadOptions<'_> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("LoadOptions")
            .field("downscale", &self.downscale)
            .field("background", &self.background)
            .field("cameras_only", &self.cameras_only)
            .finish_non_exhaustive()
    }
}

impl Default for LoadOptions<'_> {
    fn default() -> Self {
        Self {
            downscale: 1,
            background: [1.0; 3],
            progress: None,
            cameras_only: false,
        }
    }
}
