//! Robust vector helpers shared by the path and statistics modules.

use nalgebra::{Unit, Vector3};

use crate::PoseError;

/// Normalises `v` after scaling by its largest component, so that vectors of magnitude
/// `1e-300` or `1e300` keep their direction instead of under- or overflowing.
pub(crate) fn unit(v: &Vector3<f64>, what: &'static str) -> Result<Unit<Vector3<f64>>, PoseError> {
    if !v.iter().all(|c| c.is_finite()) {
        return Err(PoseError::NonFinite { what });
    }
    let largest = v.amax();
    if largest == 0.0 {
        return Err(PoseError::ZeroVector { what });
    }
    Ok(Unit::new_normalize(v / largest))
}

/// Any unit vector perpendicular to `v`.
pub(crate) fn perpendicular(v: &Unit<Vector3<f64>>) -> Unit<Vector3<f64>> {
    // Cross with the basis axis least aligned with v: never near zero.
    let a = v.into_inner().abs();
    let axis = if a.x <= a.y && a.x <= a.z {
        Vector3::x()
    } else if a.y <= a.z {
        Vector3::y()
    } else {
        Vector3::z()
    };
    Unit::new_normalize(v.cross(&axis))
}

pub(crate) fn check_finite_scalar(value: f64, name: &'static str) -> Result<f64, PoseError> {
    if value.is_finite() {
        Ok(value)
    } else {
        Err(PoseError::InvalidParameter {
            name,
            value,
            reason: "must be finite",
        })
    }
}

pub(crate) fn check_positive(value: f64, name: &'static str) -> Result<f64, PoseError> {
    if value.is_finite() && value > 0.0 {
        Ok(value)
    } else {
        Err(PoseError::InvalidParameter {
            name,
            value,
            reason: "must be finite and positive",
        })
    }
}
