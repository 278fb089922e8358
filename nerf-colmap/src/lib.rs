//! COLMAP models and the NeRF dataset formats.
//!
//! Today: COLMAP 3.8's sparse models, text and binary, read and written exactly
//! ([`Reconstruction`], with [`read_cameras_text`], [`read_images_binary`] and friends).
//! Bad input is a typed [`ColmapError`] naming the file and the line (text) or byte offset
//! (binary): truncation, counts larger than the file can hold (checked before allocating),
//! unknown models, wrong parameter counts, non-finite numbers, zero quaternions, images that
//! reference missing cameras, duplicate ids.
//!
//! [`colmap_to_nerf`] turns a model into NeRF cameras (camera-to-world, OpenGL axes,
//! recentred, up along `+z`, rescaled, per-image near/far from the points it sees) and
//! [`TransformsJson`] reads and writes `transforms.json` as instant-ngp and nerfstudio use it.
//! Distortion (SIMPLE_RADIAL, RADIAL, OPENCV) is kept as `k1, k2, p1, p2`, not undistorted
//! at import.
//!
//! The dataset formats nerf-rs trains on (and the `Dataset` type) are `nerf-data`'s, which
//! reads COLMAP captures through this crate. Pose math comes from `nerf-pose`.
//!
//! ```
//! use nerf_colmap::{Camera, CameraModel, Reconstruction};
//! let dir = tempfile::tempdir().unwrap();
//! let mut model = Reconstruction::default();
//! model.cameras.insert(1, Camera {
//!     id: 1,
//!     model: CameraModel::Pinhole,
//!     width: 800,
//!     height: 800,
//!     params: vec![1111.1, 1111.1, 400.0, 400.0],
//! });
//! model.write_binary(dir.path()).unwrap();
//! assert_eq!(Reconstruction::read(dir.path()).unwrap(), model);
//! ```
#![deny(missing_docs)]

mod alignment;
mod camera_path;
mod convert;
mod error;
mod io;
mod model;
mod transforms;

pub use alignment::{AlignmentReport, ImageError, compare_to_ground_truth};
pub use camera_path::{CameraPathEntry, CameraPathFile, FlightRecorder};
pub use convert::{
    ConvertOptions, NerfFrame, NerfScene, Recentre, colmap_to_nerf, intrinsics_from_colmap,
};
pub use nerf_pose::Intrinsics;
pub use transforms::{CameraFields, PoseFile, TransformsFrame, TransformsJson};

pub use error::ColmapError;
pub use model::{
    Camera, CameraModel, Image, Point2D, Point3D, Reconstruction, TrackElement,
    parse_cameras_binary, parse_cameras_text, parse_images_binary, parse_images_text,
    parse_points3d_binary, parse_points3d_text, read_cameras_binary, read_cameras_text,
    read_images_binary, read_images_text, read_points3d_binary, read_points3d_text,
    write_cameras_binary, write_cameras_text, write_images_binary, write_images_text,
    write_points3d_binary, write_points3d_text,
};
