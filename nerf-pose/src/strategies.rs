//! Proptest strategies for this crate's types, for property tests here and in other crates
//! (feature `proptest`).

use nalgebra::{Point3, UnitQuaternion, Vector3};
use proptest::prelude::*;

use crate::{CameraToWorld, look_at, unit_quaternion_from_colmap};

/// Quaternion components `(qw, qx, qy, qz)`: finite, not all zero, over a wide range of
/// magnitudes (a common scale between `1e-300` and `1e300`), unnormalised.
pub fn quaternion_components() -> impl Strategy<Value = [f64; 4]> {
    (prop::array::uniform4(-1.0..1.0_f64), -300..=300_i32)
        .prop_filter("not all (nearly) zero", |(c, _)| {
            c.iter().map(|v| v.abs()).fold(0.0, f64::max) > 1e-3
        })
        .prop_map(|(c, e)| c.map(|v| v * 10f64.powi(e)))
}

/// Unit quaternions covering all rotations (normalised Gaussian-like samples of the sphere).
pub fn unit_quaternion() -> impl Strategy<Value = UnitQuaternion<f64>> {
    prop::array::uniform4(-1.0..1.0_f64)
        .prop_filter("norm away from zero", |c| {
            c.iter().map(|v| v * v).sum::<f64>() > 1e-4
        })
        .prop_map(|c| {
            unit_quaternion_from_colmap(c[0], c[1], c[2], c[3])
                .unwrap_or_else(|_| UnitQuaternion::identity())
        })
}

/// Points with coordinates in `[-extent, extent]`.
pub fn point3(extent: f64) -> impl Strategy<Value = Point3<f64>> {
    prop::array::uniform3(-extent..extent).prop_map(Point3::from)
}

/// Rigid camera-to-world poses with any rotation and a translation within `extent`.
pub fn rigid_pose(extent: f64) -> impl Strategy<Value = CameraToWorld> {
    (unit_quaternion(), point3(extent)).prop_map(|(r, t)| CameraToWorld::from_parts(r, t.coords))
}

/// Cameras on a sphere of radius in `radius` around the origin, looking at it with `+z` up
/// (as Blender scenes are captured), elevation within +-80 degrees.
pub fn camera_on_sphere(radius: std::ops::Range<f64>) -> impl Strategy<Value = CameraToWorld> {
    (
        radius,
        0.0..std::f64::consts::TAU,
        (-80.0_f64..80.0).prop_map(f64::to_radians),
    )
        .prop_map(|(r, azimuth, elevation)| {
            let dir = Vector3::new(
                elevation.cos() * azimuth.cos(),
                elevation.cos() * azimuth.sin(),
                elevation.sin(),
            );
            look_at(&Point3::from(r * dir), &Point3::origin(), &Vector3::z())
                .unwrap_or_else(|_| CameraToWorld::from_parts(UnitQuaternion::identity(), r * dir))
        })
}
