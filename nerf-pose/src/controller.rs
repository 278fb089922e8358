//! The fly-through controller as pure functions on a [`CameraToWorld`] (OpenGL axes): move
//! along the camera's own axes, turn about them. A key handler maps keys to these.

use nalgebra::{UnitQuaternion, Vector3};

use crate::CameraToWorld;

/// A translation of the camera along its own axes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Move {
    /// Along the view direction (the camera's `-z`).
    Forward,
    /// Against the view direction.
    Backward,
    /// Along `-(view x up)`, the camera's `-x`.
    Left,
    /// Along `view x up`, the camera's `+x`.
    Right,
    /// Along the camera's up (`+y`).
    Up,
    /// Against the camera's up.
    Down,
}

/// A rotation of the camera about its own centre.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Turn {
    /// Yaw to the left, about the camera's up axis.
    Left,
    /// Yaw to the right.
    Right,
    /// Pitch up, about the camera's right axis.
    Up,
    /// Pitch down.
    Down,
}

/// The camera moved by `step` scene units in the direction `mv`; its orientation is kept.
///
/// ```
/// use approx::assert_relative_eq;
/// use nerf_pose::{Move, fly, pose_spherical};
/// let c2w = pose_spherical(0.0, -30.0, 4.0);
/// let closer = fly(&c2w, Move::Forward, 1.0);
/// assert_relative_eq!(closer.position().coords.norm(), 3.0, epsilon = 1e-12);
/// ```
pub fn fly(c2w: &CameraToWorld, mv: Move, step: f64) -> CameraToWorld {
    let local = match mv {
        Move::Forward => -Vector3::z(),
        Move::Backward => Vector3::z(),
        Move::Left => -Vector3::x(),
        Move::Right => Vector3::x(),
        Move::Up => Vector3::y(),
        Move::Down => -Vector3::y(),
    };
    let delta = c2w.direction_to_world(&local) * step;
    CameraToWorld::from_parts(c2w.rotation(), c2w.translation() + delta)
}

/// The camera turned by `angle_rad` radians in the direction `turn`; its position is kept.
pub fn turn(c2w: &CameraToWorld, turn: Turn, angle_rad: f64) -> CameraToWorld {
    // Right-handed: a positive turn about +y swings -z towards -x (left); about +x, -z towards +y (up).
    let (axis, sign) = match turn {
        Turn::Left => (Vector3::y_axis(), 1.0),
        Turn::Right => (Vector3::y_axis(), -1.0),
        Turn::Up => (Vector3::x_axis(), 1.0),
        Turn::Down => (Vector3::x_axis(), -1.0),
    };
    let local = UnitQuaternion::from_axis_angle(&axis, sign * angle_rad);
    CameraToWorld::from_parts(c2w.rotation() * local, c2w.translation())
}
