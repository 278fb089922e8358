//! The orbit controller of a viewer: the camera looks at a target from a distance, at an
//! azimuth and an elevation about the world's up; dragging orbits, panning moves the target
//! in the view plane, zooming changes the distance. Beside [`crate::Flight`]'s fly-through.

use nalgebra::{Point3, Unit, Vector3};

use crate::{CameraToWorld, PoseError, look_at};

/// The elevation stays this far (radians) from straight up or down, where the azimuth
/// would be undefined.
pub const POLE_MARGIN: f64 = 1e-3;
/// The distance stays within these multiples of the distance the orbit started with.
pub const ZOOM_RANGE: (f64, f64) = (1e-3, 1e3);

/// An orbit around `target`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Orbit {
    /// What the camera looks at.
    pub target: Point3<f64>,
    /// From how far.
    pub distance: f64,
    /// Azimuth about `up`, radians.
    pub yaw: f64,
    /// Elevation above the plane normal to `up`, radians, within the poles' margin.
    pub pitch: f64,
    /// The world's up.
    pub up: Unit<Vector3<f64>>,
    /// The distance it started with (bounds zooming).
    pub start_distance: f64,
}

/// Two unit vectors that make a right-handed frame with `up`.
fn basis(up: &Unit<Vector3<f64>>) -> (Vector3<f64>, Vector3<f64>) {
    let helper = if up.x.abs() < 0.9 {
        Vector3::x()
    } else {
        Vector3::y()
    };
    let e1 = (helper - up.as_ref() * up.dot(&helper)).normalize();
    let e2 = up.cross(&e1);
    (e1, e2)
}

impl Orbit {
    /// The orbit whose camera is `c2w`, looking at the point `distance` ahead of it (its roll
    /// about the view direction is dropped: the orbit keeps `up` up).
    ///
    /// # Errors
    /// [`PoseError::NonFinite`] for a non-finite or non-positive distance or up vector.
    pub fn from_pose(
        c2w: &CameraToWorld,
        distance: f64,
        up: &Vector3<f64>,
    ) -> Result<Self, PoseError> {
        if !(distance.is_finite() && distance > 0.0 && up.iter().all(|v| v.is_finite())) {
            return Err(PoseError::NonFinite {
                what: "orbit distance or up vector",
            });
        }
        let up = Unit::try_new(*up, 1e-12).ok_or(PoseError::NonFinite {
            what: "orbit up vector",
        })?;
        let target = c2w.position() + c2w.forward().into_inner() * distance;
        let offset = -c2w.forward().into_inner();
        let (e1, e2) = basis(&up);
        let limit = std::f64::consts::FRAC_PI_2 - POLE_MARGIN;
        Ok(Self {
            target,
            distance,
            yaw: offset.dot(&e2).atan2(offset.dot(&e1)),
            pitch: offset.dot(&up).clamp(-1.0, 1.0).asin().clamp(-limit, limit),
            up,
            start_distance: distance,
        })
    }

    /// Where the camera is.
    pub fn eye(&self) -> Point3<f64> {
        let (e1, e2) = basis(&self.up);
        let (sy, cy) = self.yaw.sin_cos();
        let (sp, cp) = self.pitch.sin_cos();
        self.target + (cp * (cy * e1 + sy * e2) + sp * self.up.as_ref()) * self.distance
    }

    /// The camera (OpenGL axes), looking at the target with `up` up.
    pub fn pose(&self) -> CameraToWorld {
        // The elevation stays off the poles, so the view is never parallel to `up`.
        look_at(&self.eye(), &self.target, &self.up).unwrap_or_else(|_| {
            CameraToWorld::from_parts(nalgebra::UnitQuaternion::identity(), self.eye().coords)
        })
    }

    /// Orbits by `d_yaw` and `d_pitch` radians (a drag); non-finite amounts are ignored.
    pub fn rotate(&mut self, d_yaw: f64, d_pitch: f64) {
        if !(d_yaw.is_finite() && d_pitch.is_finite()) {
            return;
        }
        let limit = std::f64::consts::FRAC_PI_2 - POLE_MARGIN;
        self.yaw = (self.yaw + d_yaw).rem_euclid(std::f64::consts::TAU);
        self.pitch = (self.pitch + d_pitch).clamp(-limit, limit);
    }

    /// Moves the target (and the camera with it) by `dx` to the camera's right and `dy` to
    /// its up, in units of the distance (a right-drag).
    pub fn pan(&mut self, dx: f64, dy: f64) {
        if !(dx.is_finite() && dy.is_finite()) {
            return;
        }
        let pose = self.pose();
        let shift = (pose.right().into_inner() * dx + pose.up().into_inner() * dy) * self.distance;
        self.target += shift;
    }

    /// Multiplies the distance by `factor` (a wheel step), within [`ZOOM_RANGE`] of the start.
    pub fn zoom(&mut self, factor: f64) {
        if !(factor.is_finite() && factor > 0.0) {
            return;
        }
        let (lo, hi) = ZOOM_RANGE;
        self.distance =
            (self.distance * factor).clamp(self.start_distance * lo, self.start_distance * hi);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_relative_eq;
    use proptest::prelude::*;

    fn orbit(yaw: f64, pitch: f64, distance: f64) -> Orbit {
        let c2w = crate::pose_spherical(0.0, -30.0, 4.0);
        let mut o = Orbit::from_pose(&c2w, 4.0, &Vector3::z()).unwrap();
        o.rotate(yaw, pitch);
        o.zoom(distance / 4.0);
        o
    }

    #[test]
    fn a_pose_without_roll_round_trips() {
        let c2w = crate::pose_spherical(40.0, -30.0, 4.0);
        let o = Orbit::from_pose(&c2w, 4.0, &Vector3::z()).unwrap();
        assert_relative_eq!(o.target, Point3::origin(), epsilon = 1e-12);
        assert_relative_eq!(o.pitch.to_degrees(), 30.0, epsilon = 1e-9);
        let back = o.pose();
        assert_relative_eq!(back.position(), c2w.position(), epsilon = 1e-12);
        assert!(back.rotation().angle_to(&c2w.rotation()) < 1e-9);
    }

    #[test]
    fn bad_numbers_are_refused_or_ignored() {
        let c2w = crate::pose_spherical(0.0, -30.0, 4.0);
        assert!(Orbit::from_pose(&c2w, f64::NAN, &Vector3::z()).is_err());
        assert!(Orbit::from_pose(&c2w, 0.0, &Vector3::z()).is_err());
        assert!(Orbit::from_pose(&c2w, 1.0, &Vector3::zeros()).is_err());
        let mut o = Orbit::from_pose(&c2w, 4.0, &Vector3::z()).unwrap();
        let before = o;
        o.rotate(f64::NAN, 1.0);
        o.pan(f64::INFINITY, 0.0);
        o.zoom(-2.0);
        o.zoom(f64::NAN);
        assert_eq!(o, before);
    }

    proptest! {
        #[test]
        fn the_camera_always_looks_at_the_target_from_its_distance(
            yaw in -20.0..20.0f64, pitch in -20.0..20.0f64, distance in 0.01..100.0f64,
        ) {
            let o = orbit(yaw, pitch, distance);
            let c2w = o.pose();
            prop_assert!(o.pitch.abs() <= std::f64::consts::FRAC_PI_2 - POLE_MARGIN + 1e-12);
            prop_assert!(((c2w.position() - o.target).norm() - o.distance).abs() < 1e-9 * o.distance.max(1.0));
            let to_target = (o.target - c2w.position()).normalize();
            prop_assert!((c2w.forward().dot(&to_target) - 1.0).abs() < 1e-9);
            // Up stays up: the camera's right is level.
            prop_assert!(c2w.right().dot(&Vector3::z()).abs() < 1e-9);
        }

        #[test]
        fn panning_keeps_the_view_and_zooming_keeps_the_target(
            yaw in -3.0..3.0f64, pitch in -1.5..1.5f64, dx in -2.0..2.0f64, dy in -2.0..2.0f64,
            factor in 0.1..10.0f64,
        ) {
            let mut o = orbit(yaw, pitch, 4.0);
            let before = o.pose();
            o.pan(dx, dy);
            let after = o.pose();
            prop_assert!(after.rotation().angle_to(&before.rotation()) < 1e-9);
            let moved = after.position() - before.position();
            prop_assert!(moved.dot(&before.forward()).abs() < 1e-9, "pans in the view plane");
            prop_assert!((moved.norm() - 4.0 * dx.hypot(dy)).abs() < 1e-9);
            let target = o.target;
            o.zoom(factor);
            prop_assert_eq!(o.target, target);
            prop_assert!((o.distance - 4.0 * factor).abs() < 1e-9);
            prop_assert!(o.pose().rotation().angle_to(&after.rotation()) < 1e-9);
        }
    }
}
