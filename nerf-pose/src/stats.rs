//! Statistics of a set of camera poses, as a dataset import needs them: where the cameras
//! are, what they look at, which way is up and how large the scene is.

use nalgebra::{Matrix3, Point3, Rotation3, SymmetricEigen, Unit, UnitQuaternion, Vector3};

use crate::quaternion::project_to_rotation;
use crate::vector::{check_positive, perpendicular, unit};
use crate::{CameraToWorld, PoseError};

fn require(poses: &[CameraToWorld], needed: usize, what: &'static str) -> Result<(), PoseError> {
    if poses.len() < needed {
        return Err(PoseError::TooFew {
            what,
            needed,
            got: poses.len(),
        });
    }
    if !poses.iter().all(CameraToWorld::is_finite) {
        return Err(PoseError::NonFinite {
            what: "camera pose",
        });
    }
    Ok(())
}

/// The mean distance of the camera centres from `target` (an orbit's natural radius).
///
/// # Errors
/// [`PoseError::TooFew`] for no poses, [`PoseError::NonFinite`] for a non-finite pose or target.
pub fn mean_distance_to(poses: &[CameraToWorld], target: &Point3<f64>) -> Result<f64, PoseError> {
    require(poses, 1, "camera poses")?;
    if !target.iter().all(|c| c.is_finite()) {
        return Err(PoseError::NonFinite {
            what: "orbit target",
        });
    }
    let sum: f64 = poses.iter().map(|p| (p.position() - target).norm()).sum();
    Ok(sum / poses.len() as f64)
}

/// The mean of the camera centres.
///
/// # Errors
/// [`PoseError::TooFew`] for no poses, [`PoseError::NonFinite`] for a non-finite pose.
pub fn mean_camera_centre(poses: &[CameraToWorld]) -> Result<Point3<f64>, PoseError> {
    require(poses, 1, "camera poses")?;
    let sum = poses
        .iter()
        .fold(Vector3::zeros(), |a, p| a + p.position().coords);
    Ok(Point3::from(sum / poses.len() as f64))
}

/// The "centre of attention": the point with the least summed squared distance to all
/// optical axes (the lines through each camera centre along its view direction). For cameras
/// that look at an object, this is where they look.
///
/// Solves `sum (I - d d^T) p = sum (I - d d^T) c` for the view directions `d` and centres `c`.
///
/// # Errors
/// [`PoseError::TooFew`] for fewer than 2 poses, [`PoseError::ParallelAxes`] when the axes are
/// (nearly) parallel, as in a forward-facing capture: use [`mean_camera_centre`] there.
pub fn centre_of_attention(poses: &[CameraToWorld]) -> Result<Point3<f64>, PoseError> {
    require(poses, 2, "camera poses for a centre of attention")?;
    let mut a = Matrix3::zeros();
    let mut b = Vector3::zeros();
    for pose in poses {
        let d = pose.forward().into_inner();
        let projector = Matrix3::identity() - d * d.transpose();
        a += projector;
        b += projector * pose.position().coords;
    }
    // `a / n` has eigenvalues in [0, 1]; the smallest measures how far from parallel the axes are.
    let eigen = SymmetricEigen::new(a / poses.len() as f64);
    let smallest = eigen.eigenvalues.min();
    if smallest.is_nan() || smallest <= 1e-6 {
        return Err(PoseError::ParallelAxes);
    }
    let p = a.lu().solve(&b).ok_or(PoseError::ParallelAxes)?;
    if !p.iter().all(|c| c.is_finite()) {
        return Err(PoseError::ParallelAxes);
    }
    Ok(Point3::from(p))
}

/// The least part of the scene's up that must lie in a camera's image plane (the sine of the
/// angle between the up and the view axis) for [`mean_up`] to read the camera's roll: a
/// camera looking within 30 degrees of straight up or down keeps its own up vector.
const ROLL_MIN_IN_PLANE: f64 = 0.5;

/// How near a quarter or half turn a camera's roll must be for [`mean_up`] to take it as a
/// photo stored turned, round by round (degrees): first 40, since the plain sum leans toward
/// the turned cameras' up vectors; then 25, a quarter turn give or take a hand's tilt, from
/// a sum that no longer leans. A camera rolled 60 degrees (one of the clubroom's) is not a
/// turned photo: the second round gives it back its own up.
const TURNED_WITHIN: [f64; 4] = [40.0, 25.0, 25.0, 25.0];

/// The scene's up direction for a capture taken upright: the normalised sum of the cameras'
/// up vectors, where a camera that lies on its side or stands on its head counts with its
/// axis that points up.
///
/// A photo stored turned (COLMAP models images as their pixels lie and ignores EXIF
/// rotation) gives a camera whose right, left or down axis is the scene's up, and its own up
/// vector would tilt the sum. A camera is taken as turned when its roll about its view axis,
/// measured from the sum's direction, is near a quarter or half turn (within 40 degrees in the
/// first round, 25 after; its view axis at least 30 degrees from straight up or down); the
/// sum is taken again with those cameras' axes until no camera changes (at most four
/// rounds). A capture without such cameras gets the plain sum, exactly.
///
/// # Errors
/// [`PoseError::TooFew`] for no poses, [`PoseError::ZeroVector`] when the up vectors cancel.
pub fn mean_up(poses: &[CameraToWorld]) -> Result<Unit<Vector3<f64>>, PoseError> {
    require(poses, 1, "camera poses")?;
    let axes = |p: &CameraToWorld| {
        let (up, right) = (p.up().into_inner(), p.right().into_inner());
        [up, right, -right, -up]
    };
    // The axis of `axes` that counts as each camera's up.
    let pointing_up = |p: &CameraToWorld, up: &Vector3<f64>, within: f64| {
        let (along_up, along_right) = (p.up().dot(up), p.right().dot(up));
        if along_up.hypot(along_right) < ROLL_MIN_IN_PLANE {
            return 0;
        }
        // 0 upright, a quarter turn where its right axis points up.
        let roll = along_right.atan2(along_up);
        let quarters = (roll / std::f64::consts::FRAC_PI_2).round();
        if (roll - quarters * std::f64::consts::FRAC_PI_2).abs() > within.to_radians() {
            return 0;
        }
        match quarters as i32 {
            1 => 1,
            -1 => 2,
            2 | -2 => 3,
            _ => 0,
        }
    };
    let sum_of = |chosen: &[usize]| {
        let sum = poses
            .iter()
            .zip(chosen)
            .fold(Vector3::zeros(), |a, (p, &k)| a + axes(p)[k]);
        unit(&sum, "sum of the camera up vectors")
    };
    // Every camera's own up first: the plain sum.
    let mut chosen = vec![0_usize; poses.len()];
    let mut up = sum_of(&chosen)?;
    for within in TURNED_WITHIN {
        let again: Vec<usize> = poses.iter().map(|p| pointing_up(p, &up, within)).collect();
        if again == chosen {
            break;
        }
        chosen = again;
        up = sum_of(&chosen)?;
    }
    Ok(up)
}

/// The average pose: the mean camera centre with the chordal L2 mean of the rotations (the
/// rotation nearest, via SVD, to the sum of the rotation matrices). The centre pose of
/// forward-facing spiral paths.
///
/// # Errors
/// [`PoseError::TooFew`] for no poses, [`PoseError::DegeneratePoints`] when the rotations cancel
/// out (their sum has rank below 2).
pub fn average_pose(poses: &[CameraToWorld]) -> Result<CameraToWorld, PoseError> {
    let centre = mean_camera_centre(poses)?;
    let sum = poses
        .iter()
        .fold(Matrix3::zeros(), |a, p| a + p.rotation_matrix());
    let rotation = project_to_rotation(&sum).ok_or(PoseError::DegeneratePoints {
        what: "camera orientations",
    })?;
    Ok(CameraToWorld::from_parts(
        UnitQuaternion::from_rotation_matrix(&rotation),
        centre.coords,
    ))
}

/// The rotation of least angle that maps the direction `from` onto `to`; a half turn about an
/// axis perpendicular to `from` when they are opposite.
///
/// ```
/// use approx::assert_relative_eq;
/// use nalgebra::Vector3;
/// let r = nerf_pose::rotation_aligning(&Vector3::y_axis(), &Vector3::z_axis());
/// assert_relative_eq!(r * Vector3::y(), Vector3::z(), epsilon = 1e-15);
/// ```
pub fn rotation_aligning(
    from: &Unit<Vector3<f64>>,
    to: &Unit<Vector3<f64>>,
) -> UnitQuaternion<f64> {
    match Rotation3::rotation_between(from, to) {
        Some(r) if r.matrix().iter().all(|v| v.is_finite()) => {
            UnitQuaternion::from_rotation_matrix(&r)
        }
        _ if from.dot(to) > 0.0 => UnitQuaternion::identity(),
        _ => UnitQuaternion::from_axis_angle(&perpendicular(from), std::f64::consts::PI),
    }
}

/// The uniform scale that brings the mean distance of the camera centres from `centre` to
/// `radius` (instant-ngp scales scenes so that it is 4).
///
/// # Errors
/// [`PoseError::TooFew`] for no poses, [`PoseError::InvalidParameter`] for a non-positive
/// radius, [`PoseError::DegeneratePoints`] when every camera sits at `centre`.
pub fn scale_to_mean_radius(
    poses: &[CameraToWorld],
    centre: &Point3<f64>,
    radius: f64,
) -> Result<f64, PoseError> {
    require(poses, 1, "camera poses")?;
    let radius = check_positive(radius, "target mean radius")?;
    let mean = poses
        .iter()
        .map(|p| (p.position() - centre).norm())
        .sum::<f64>()
        / poses.len() as f64;
    let scale = radius / mean;
    if mean.is_nan() || mean <= 0.0 || !scale.is_finite() {
        return Err(PoseError::DegeneratePoints {
            what: "camera centres (all at the scene centre)",
        });
    }
    Ok(scale)
}
