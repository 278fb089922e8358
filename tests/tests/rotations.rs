//! Property tests of quaternions and rotation matrices (nerf-pose).
#![allow(clippy::unwrap_used)]

use approx::assert_relative_eq;
use nalgebra::{Matrix3, Rotation3, Unit, UnitQuaternion, Vector3};
use nerf_pose::strategies::{quaternion_components, unit_quaternion};
use nerf_pose::{
    PoseError, colmap_quaternion, nearest_rotation, orthonormality_error, rotation_from_matrix,
    unit_quaternion_from_colmap,
};
use proptest::prelude::*;

fn matrix_of(q: &UnitQuaternion<f64>) -> Matrix3<f64> {
    q.to_rotation_matrix().into_inner()
}

proptest! {
    /// R^T R = I and det R = +1 for any non-zero finite quaternion, whatever its magnitude.
    #[test]
    fn any_quaternion_gives_a_rotation(c in quaternion_components()) {
        let q = unit_quaternion_from_colmap(c[0], c[1], c[2], c[3]).unwrap();
        let r = matrix_of(&q);
        prop_assert!((r.transpose() * r - Matrix3::identity()).amax() < 1e-12);
        prop_assert!((r.determinant() - 1.0).abs() < 1e-12);
    }

    /// q and -q are the same rotation.
    #[test]
    fn q_and_minus_q_agree(c in quaternion_components()) {
        let q = unit_quaternion_from_colmap(c[0], c[1], c[2], c[3]).unwrap();
        let m = unit_quaternion_from_colmap(-c[0], -c[1], -c[2], -c[3]).unwrap();
        prop_assert!((matrix_of(&q) - matrix_of(&m)).amax() < 1e-12);
    }

    /// The scale of the components does not matter.
    #[test]
    fn scaling_the_components_keeps_the_rotation(c in quaternion_components(), e in -200..200_i32) {
        let q = unit_quaternion_from_colmap(c[0], c[1], c[2], c[3]).unwrap();
        let s = 10f64.powi(e);
        let scaled = c.map(|v| v * s);
        prop_assume!(scaled.iter().all(|v| v.is_finite()) && scaled.iter().any(|v| v.abs() > 1e-290));
        let r = unit_quaternion_from_colmap(scaled[0], scaled[1], scaled[2], scaled[3]).unwrap();
        prop_assert!((matrix_of(&q) - matrix_of(&r)).amax() < 1e-12);
    }

    /// R -> q -> R, through the checked matrix reader and COLMAP's component order.
    #[test]
    fn matrix_quaternion_round_trip(q in unit_quaternion()) {
        let r = matrix_of(&q);
        let back = rotation_from_matrix(&r, 1e-9).unwrap();
        prop_assert!((matrix_of(&back) - r).amax() < 1e-12);
        let c = colmap_quaternion(&back);
        prop_assert!(c[0] >= 0.0);
        let again = unit_quaternion_from_colmap(c[0], c[1], c[2], c[3]).unwrap();
        prop_assert!((matrix_of(&again) - r).amax() < 1e-12);
    }

    /// A rotation perturbed by small noise is repaired by the SVD projection.
    #[test]
    fn nearest_rotation_repairs_noise(q in unit_quaternion(), noise in prop::array::uniform9(-1e-4..1e-4_f64)) {
        let r = matrix_of(&q);
        let noisy = r + Matrix3::from_row_slice(&noise);
        let fixed = matrix_of(&nearest_rotation(&noisy).unwrap());
        prop_assert!(orthonormality_error(&fixed) < 1e-12);
        prop_assert!((fixed - r).amax() < 1e-3);
    }

    /// Half turns about any axis: finite, orthonormal, and they square to the identity.
    #[test]
    fn half_turns_about_any_axis(axis in prop::array::uniform3(-1.0..1.0_f64)) {
        let v = Vector3::from(axis);
        prop_assume!(v.norm() > 1e-6);
        let q = UnitQuaternion::from_axis_angle(&Unit::new_normalize(v), std::f64::consts::PI);
        let c = colmap_quaternion(&q);
        let back = unit_quaternion_from_colmap(c[0], c[1], c[2], c[3]).unwrap();
        let r = matrix_of(&back);
        prop_assert!(r.iter().all(|x| x.is_finite()));
        prop_assert!((r * r - Matrix3::identity()).amax() < 1e-12);
        // And the matrix reader handles them (trace -1, where naive conversions divide by zero).
        let read = rotation_from_matrix(&r, 1e-9).unwrap();
        prop_assert!((matrix_of(&read) - r).amax() < 1e-12);
    }
}

#[test]
fn extreme_magnitudes_normalise() {
    for s in [1e-300, 1e300, f64::MAX / 2.0, 1e-307] {
        let q = unit_quaternion_from_colmap(s, s, 0.0, -s).unwrap();
        let r = matrix_of(&q);
        assert!(r.iter().all(|x| x.is_finite()), "scale {s}");
        let expected = matrix_of(&unit_quaternion_from_colmap(1.0, 1.0, 0.0, -1.0).unwrap());
        assert_relative_eq!(r, expected, epsilon = 1e-12);
    }
}

#[test]
fn degenerate_quaternions_are_typed_errors() {
    assert_eq!(
        unit_quaternion_from_colmap(0.0, 0.0, 0.0, 0.0),
        Err(PoseError::ZeroQuaternion)
    );
    assert!(matches!(
        unit_quaternion_from_colmap(f64::NAN, 0.0, 0.0, 1.0),
        Err(PoseError::NonFiniteQuaternion { .. })
    ));
    assert!(matches!(
        unit_quaternion_from_colmap(1.0, f64::INFINITY, 0.0, 1.0),
        Err(PoseError::NonFiniteQuaternion { .. })
    ));
    let tiny = f64::MIN_POSITIVE / 8.0; // subnormal
    assert!(matches!(
        unit_quaternion_from_colmap(tiny, 0.0, 0.0, 0.0),
        Err(PoseError::DenormalQuaternion { .. })
    ));
}

#[test]
fn matrix_reader_rejects_non_rotations() {
    let reflection = Matrix3::from_diagonal(&Vector3::new(1.0, 1.0, -1.0));
    assert!(matches!(
        rotation_from_matrix(&reflection, 1e-6),
        Err(PoseError::Reflection { .. })
    ));
    let scaled = Matrix3::identity() * 1.01;
    assert!(matches!(
        rotation_from_matrix(&scaled, 1e-6),
        Err(PoseError::NotOrthonormal { .. })
    ));
    let mut nan = Matrix3::identity();
    nan[(1, 2)] = f64::NAN;
    assert_eq!(
        rotation_from_matrix(&nan, 1e-6),
        Err(PoseError::NonFiniteMatrix {
            what: "rotation matrix",
            row: 1,
            col: 2
        })
    );
    assert!(nearest_rotation(&Matrix3::zeros()).is_err());
    // A known rotation: 90 degrees about z maps x to y.
    let rz = Rotation3::from_axis_angle(&Vector3::z_axis(), std::f64::consts::FRAC_PI_2);
    let q = rotation_from_matrix(rz.matrix(), 1e-12).unwrap();
    assert_relative_eq!(q * Vector3::x(), Vector3::y(), epsilon = 1e-15);
}
