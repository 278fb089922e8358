//! Unit quaternions in COLMAP's component order and rotation matrices.

use nalgebra::{Matrix3, Quaternion, Rotation3, UnitQuaternion, Vector3};

use crate::PoseError;

/// Builds a unit quaternion from COLMAP's component order `(qw, qx, qy, qz)`.
///
/// The components need not be normalised: they are scaled by their largest magnitude before the
/// norm is taken, so inputs of magnitude `1e-300` or `1e300` normalise without underflow or
/// overflow. `q` and `-q` give the same rotation.
///
/// # Errors
/// [`PoseError::NonFiniteQuaternion`] for a NaN or infinite component,
/// [`PoseError::ZeroQuaternion`] when all are zero and [`PoseError::DenormalQuaternion`] when the
/// norm is below `f64::MIN_POSITIVE` (the direction is no longer reliable).
///
/// ```
/// use approx::assert_relative_eq;
/// // 90 degrees about z, not normalised.
/// let q = nerf_pose::unit_quaternion_from_colmap(2.0, 0.0, 0.0, 2.0).unwrap();
/// let x = q * nalgebra::Vector3::x();
/// assert_relative_eq!(x, nalgebra::Vector3::y(), epsilon = 1e-15);
/// ```
pub fn unit_quaternion_from_colmap(
    qw: f64,
    qx: f64,
    qy: f64,
    qz: f64,
) -> Result<UnitQuaternion<f64>, PoseError> {
    let components = [qw, qx, qy, qz];
    if components.iter().any(|c| !c.is_finite()) {
        return Err(PoseError::NonFiniteQuaternion { components });
    }
    let largest = components.iter().fold(0.0_f64, |m, c| m.max(c.abs()));
    if largest == 0.0 {
        return Err(PoseError::ZeroQuaternion);
    }
    let scaled = components.map(|c| c / largest);
    let scaled_norm = scaled.iter().map(|c| c * c).sum::<f64>().sqrt();
    let norm = largest * scaled_norm;
    if norm < f64::MIN_POSITIVE {
        return Err(PoseError::DenormalQuaternion { components, norm });
    }
    let [w, i, j, k] = scaled.map(|c| c / scaled_norm);
    Ok(UnitQuaternion::new_unchecked(Quaternion::new(w, i, j, k)))
}

/// The components `(qw, qx, qy, qz)` of a rotation in COLMAP's order, with `qw >= 0`
/// (of the two quaternions `q`, `-q` of a rotation, the one COLMAP writes for most cameras).
pub fn colmap_quaternion(rotation: &UnitQuaternion<f64>) -> [f64; 4] {
    let q = rotation.quaternion();
    let sign = if q.w < 0.0 { -1.0 } else { 1.0 };
    [sign * q.w, sign * q.i, sign * q.j, sign * q.k]
}

/// The largest entry of `|R^T R - I|`: how far a 3x3 matrix is from orthonormal.
pub fn orthonormality_error(m: &Matrix3<f64>) -> f64 {
    (m.transpose() * m - Matrix3::identity()).amax()
}

/// Checks that a 3x3 matrix is a rotation within `tolerance` (finite, `|R^T R - I| <= tolerance`,
/// determinant positive) and returns it as a unit quaternion.
///
/// # Errors
/// [`PoseError::NonFiniteMatrix`], [`PoseError::NotOrthonormal`] or [`PoseError::Reflection`].
pub fn rotation_from_matrix(
    m: &Matrix3<f64>,
    tolerance: f64,
) -> Result<UnitQuaternion<f64>, PoseError> {
    check_finite_matrix(m, "rotation matrix")?;
    let det = m.determinant();
    if det <= 0.0 {
        return Err(PoseError::Reflection { det });
    }
    let error = orthonormality_error(m);
    if error.is_nan() || error > tolerance {
        return Err(PoseError::NotOrthonormal { error, tolerance });
    }
    Ok(UnitQuaternion::from_rotation_matrix(
        &Rotation3::from_matrix_unchecked(*m),
    ))
}

/// The rotation nearest to `m` in the Frobenius norm, `U diag(1, 1, det(U V^T)) V^T` from the SVD
/// `m = U S V^T`. Use it to re-orthonormalise rotations that drifted through rounding.
///
/// # Errors
/// [`PoseError::NonFiniteMatrix`] for a NaN or infinite entry, [`PoseError::Reflection`] when `m`
/// has a negative determinant (its nearest rotation would be far from it), and
/// [`PoseError::DegeneratePoints`] when `m` is rank-deficient.
pub fn nearest_rotation(m: &Matrix3<f64>) -> Result<UnitQuaternion<f64>, PoseError> {
    check_finite_matrix(m, "rotation matrix")?;
    let det = m.determinant();
    if det < 0.0 {
        return Err(PoseError::Reflection { det });
    }
    let rotation = project_to_rotation(m).ok_or(PoseError::DegeneratePoints {
        what: "rows of the rotation matrix",
    })?;
    Ok(UnitQuaternion::from_rotation_matrix(&rotation))
}

/// `U diag(1, 1, sign det(U V^T)) V^T`; `None` when the SVD fails or `m` has rank below 2.
pub(crate) fn project_to_rotation(m: &Matrix3<f64>) -> Option<Rotation3<f64>> {
    let svd = m.svd(true, true);
    let (u, v_t) = (svd.u?, svd.v_t?);
    let s = svd.singular_values;
    let largest = s.amax();
    if largest.is_nan() || largest <= 0.0 || s.iter().filter(|&&x| x > largest * 1e-12).count() < 2
    {
        return None;
    }
    let d = if (u * v_t).determinant() < 0.0 {
        -1.0
    } else {
        1.0
    };
    let r = u * Matrix3::from_diagonal(&Vector3::new(1.0, 1.0, d)) * v_t;
    Some(Rotation3::from_matrix_unchecked(r))
}

pub(crate) fn check_finite_matrix<const R: usize, const C: usize>(
    m: &nalgebra::SMatrix<f64, R, C>,
    what: &'static str,
) -> Result<(), PoseError> {
    for row in 0..R {
        for col in 0..C {
            if !m[(row, col)].is_finite() {
                return Err(PoseError::NonFiniteMatrix { what, row, col });
            }
        }
    }
    Ok(())
}
