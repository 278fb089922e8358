//! Rotations, rigid camera poses, axis conventions, camera paths and pose statistics: the
//! geometry every other nerf-rs crate stands on. Everything is `f64` on [nalgebra].
//!
//! - [`unit_quaternion_from_colmap`] reads COLMAP's `(qw, qx, qy, qz)`; [`colmap_quaternion`]
//!   writes it back. [`rotation_from_matrix`] and [`nearest_rotation`] read 3x3 matrices.
//! - [`WorldToCamera`] (COLMAP's direction) and [`CameraToWorld`] (NeRF's) are distinct types,
//!   converted only through `inverse()`; both read and write checked 4x4 matrices.
//! - [`CameraAxes`] names the OpenCV (COLMAP) and OpenGL (NeRF, Blender) camera frames;
//!   `convert_axes` switches between them. Inside nerf-rs poses are OpenGL.
//! - Paths: [`look_at`], the original NeRF's [`pose_spherical`], [`orbit`] and [`spiral`].
//! - Statistics for dataset import: [`mean_camera_centre`], [`centre_of_attention`],
//!   [`mean_up`], [`average_pose`], [`rotation_aligning`], [`scale_to_mean_radius`], and
//!   [`umeyama`] alignment returning a [`Similarity`].
//! - Pose refinement: a camera's [`PoseCorrection`], its gradient, and
//!   [`remove_common_motion`], the motion all cameras share.
//! - The fly-through controller: [`fly`], [`turn`], and [`Flight`] driven by [`Action`]s.
//!
//! Every fallible function returns a [`PoseError`]; none panics on bad numbers.
//! With the `proptest` feature, `strategies` exports proptest strategies for these types.
//!
//! ```
//! use approx::assert_relative_eq;
//! use nerf_pose::{CameraAxes, WorldToCamera};
//!
//! // A COLMAP image: world-to-camera, OpenCV axes. Identity rotation, camera 5 units back.
//! let w2c = WorldToCamera::from_colmap([1.0, 0.0, 0.0, 0.0], [0.0, 0.0, 5.0]).unwrap();
//! assert_relative_eq!(w2c.camera_centre(), nalgebra::Point3::new(0.0, 0.0, -5.0));
//!
//! // NeRF wants camera-to-world with OpenGL axes.
//! let c2w = w2c.inverse().convert_axes(CameraAxes::OpenCv, CameraAxes::OpenGl);
//! assert_relative_eq!(c2w.position(), w2c.camera_centre());
//! // The COLMAP camera looked along world +z; so does the converted one.
//! assert_relative_eq!(c2w.forward().into_inner(), nalgebra::Vector3::z(), epsilon = 1e-15);
//! ```
#![deny(missing_docs)]

mod axes;
mod controller;
mod correction;
mod error;
mod intrinsics;
mod orbit;
mod paths;
mod pose;
mod quaternion;
mod similarity;
mod stats;
#[cfg(feature = "proptest")]
pub mod strategies;
mod trajectory;
mod vector;

pub use axes::CameraAxes;
pub use controller::{Action, Flight, Move, Turn, fly, turn};
pub use correction::{CorrectionGradient, PoseCorrection, remove_common_motion};
pub use error::PoseError;
pub use intrinsics::Intrinsics;
pub use orbit::{Orbit, POLE_MARGIN, ZOOM_RANGE};
pub use paths::{
    FrameRange, OrbitConfig, SpiralConfig, frustum_corners, look_at, orbit, pose_spherical, spiral,
};
pub use pose::{CameraToWorld, DEFAULT_RIGID_TOLERANCE, WorldToCamera};
pub use quaternion::{
    colmap_quaternion, nearest_rotation, orthonormality_error, rotation_from_matrix,
    unit_quaternion_from_colmap,
};
pub use similarity::{RobustFit, Similarity, umeyama, umeyama_robust};
pub use stats::{
    average_pose, centre_of_attention, mean_camera_centre, mean_distance_to, mean_up,
    rotation_aligning, scale_to_mean_radius,
};
pub use trajectory::{resample_path, smooth_poses, trajectory};

/// Re-exported so that users name the same nalgebra version as this crate.
pub use nalgebra;
