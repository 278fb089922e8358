//! Camera axis conventions and the conversion between them.

use nalgebra::{Isometry3, UnitQuaternion, Vector3};

use crate::{CameraToWorld, WorldToCamera};

/// How a camera frame's axes are laid out. Both are right-handed with `+x` to the right.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum CameraAxes {
    /// OpenCV and COLMAP: `+z` forward (into the scene), `+y` down.
    OpenCv,
    /// OpenGL, NeRF and Blender: `-z` forward, `+y` up. The convention inside nerf-rs.
    OpenGl,
}

impl CameraAxes {
    /// The view direction in the camera frame.
    pub fn forward(self) -> Vector3<f64> {
        match self {
            CameraAxes::OpenCv => Vector3::z(),
            CameraAxes::OpenGl => -Vector3::z(),
        }
    }

    /// The up direction in the camera frame.
    pub fn up(self) -> Vector3<f64> {
        match self {
            CameraAxes::OpenCv => -Vector3::y(),
            CameraAxes::OpenGl => Vector3::y(),
        }
    }
}

/// The change of camera frame between OpenCV and OpenGL axes: a half turn about `x`
/// (`diag(1, -1, -1)`), its own inverse.
fn flip() -> UnitQuaternion<f64> {
    UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI)
}

impl CameraToWorld {
    /// The same camera with its frame re-expressed from `from` axes to `to` axes:
    /// `c2w * diag(1, -1, -1)` when they differ. The camera centre is unchanged.
    ///
    /// ```
    /// use approx::assert_relative_eq;
    /// use nerf_pose::{CameraAxes, CameraToWorld};
    /// // An OpenCV camera at the origin looking along +z (world) ...
    /// let cv = CameraToWorld::from_parts(nalgebra::UnitQuaternion::identity(), nalgebra::Vector3::zeros());
    /// let gl = cv.convert_axes(CameraAxes::OpenCv, CameraAxes::OpenGl);
    /// // ... looks along +z in OpenGL terms too: forward() is its -z axis.
    /// assert_relative_eq!(gl.forward().into_inner(), nalgebra::Vector3::z(), epsilon = 1e-15);
    /// ```
    pub fn convert_axes(&self, from: CameraAxes, to: CameraAxes) -> CameraToWorld {
        if from == to {
            return *self;
        }
        let iso = self.isometry();
        CameraToWorld::from_isometry(Isometry3::from_parts(
            iso.translation,
            iso.rotation * flip(),
        ))
    }
}

impl WorldToCamera {
    /// The same camera with its frame re-expressed from `from` axes to `to` axes:
    /// `diag(1, -1, -1) * w2c` when they differ.
    pub fn convert_axes(&self, from: CameraAxes, to: CameraAxes) -> WorldToCamera {
        self.inverse().convert_axes(from, to).inverse()
    }
}
