//! Paths through a sequence of poses: smoothing a captured trajectory and resampling a path
//! at even spacing (Catmull-Rom positions, spherical interpolation of rotations).

use nalgebra::{UnitQuaternion, Vector3};

use crate::{CameraToWorld, PoseError};

/// `poses` smoothed along the sequence with a Gaussian of `sigma` poses (standard deviation,
/// in poses; 0 returns them unchanged): each position is the weighted mean of its neighbours',
/// each rotation their weighted quaternion mean (signs aligned to the pose's own). The window
/// shrinks at the ends, so the first and last poses stay near where the capture began and ended.
///
/// # Errors
/// [`PoseError::TooFew`] for no poses; [`PoseError::InvalidParameter`] for a negative or
/// non-finite `sigma`; [`PoseError::NonFinite`] for a non-finite pose.
pub fn smooth_poses(poses: &[CameraToWorld], sigma: f64) -> Result<Vec<CameraToWorld>, PoseError> {
    check(poses, 1)?;
    if !(sigma.is_finite() && sigma >= 0.0) {
        return Err(PoseError::InvalidParameter {
            name: "smoothing (poses)",
            value: sigma,
            reason: "must be finite and at least 0",
        });
    }
    if sigma == 0.0 {
        return Ok(poses.to_vec());
    }
    let reach = (3.0 * sigma).ceil() as usize;
    let n = poses.len();
    Ok((0..n)
        .map(|i| {
            // Symmetric window, clipped so that it stays centred on i near the ends.
            let half = reach.min(i).min(n - 1 - i);
            let own = poses[i].rotation().into_inner();
            let (mut position, mut quaternion, mut total) =
                (Vector3::zeros(), own.coords * 0.0, 0.0);
            for (j, pose) in poses.iter().enumerate().take(i + half + 1).skip(i - half) {
                let d = j as f64 - i as f64;
                let w = (-0.5 * d * d / (sigma * sigma)).exp();
                position += pose.translation() * w;
                let q = pose.rotation().into_inner();
                let sign = if q.coords.dot(&own.coords) < 0.0 {
                    -1.0
                } else {
                    1.0
                };
                quaternion += q.coords * (w * sign);
                total += w;
            }
            let rotation = UnitQuaternion::from_quaternion(nalgebra::Quaternion::from(quaternion));
            CameraToWorld::from_parts(rotation, position / total)
        })
        .collect())
}

/// `frames` poses along the path through `keys`, evenly spaced by distance travelled (by key
/// when the keys do not move): positions on a centripetal Catmull-Rom spline through the key
/// positions, rotations interpolated spherically between consecutive keys. The first and last
/// frames are the first and last keys.
///
/// # Errors
/// [`PoseError::TooFew`] for no keys; [`PoseError::InvalidParameter`] for zero frames;
/// [`PoseError::NonFinite`] for a non-finite key.
pub fn resample_path(
    keys: &[CameraToWorld],
    frames: usize,
) -> Result<Vec<CameraToWorld>, PoseError> {
    check(keys, 1)?;
    if frames == 0 {
        return Err(PoseError::InvalidParameter {
            name: "path frames",
            value: 0.0,
            reason: "must be at least 1",
        });
    }
    if keys.len() == 1 || frames == 1 {
        return Ok(vec![keys[0]; frames]);
    }
    let positions: Vec<Vector3<f64>> = keys.iter().map(CameraToWorld::translation).collect();
    let lengths: Vec<f64> = positions.windows(2).map(|w| (w[1] - w[0]).norm()).collect();
    let total: f64 = lengths.iter().sum();
    let scale = positions.iter().map(|p| p.norm()).fold(1.0, f64::max);
    // Parameter of each key: distance travelled, or the key's index if nothing moves.
    let moving = total > 1e-9 * scale;
    let mut at = vec![0.0];
    for (i, l) in lengths.iter().enumerate() {
        at.push(at[i] + if moving { *l } else { 1.0 });
    }
    let end = at[at.len() - 1];
    let last = keys.len() - 1;
    let mut segment = 0;
    Ok((0..frames)
        .map(|f| {
            let s = end * f as f64 / (frames - 1) as f64;
            while segment + 1 < last && at[segment + 1] < s {
                segment += 1;
            }
            // Zero-length segments (a camera that stood still) are stepped over.
            let span = at[segment + 1] - at[segment];
            let u = if span > 0.0 {
                ((s - at[segment]) / span).clamp(0.0, 1.0)
            } else {
                1.0
            };
            let (p1, p2) = (positions[segment], positions[segment + 1]);
            // Phantom neighbours mirrored past the ends keep the speed up to the last key.
            let p0 = if segment > 0 {
                positions[segment - 1]
            } else {
                2.0 * p1 - p2
            };
            let p3 = if segment + 2 <= last {
                positions[segment + 2]
            } else {
                2.0 * p2 - p1
            };
            let position = catmull_rom(p0, p1, p2, p3, u);
            let (q1, q2) = (keys[segment].rotation(), keys[segment + 1].rotation());
            let rotation = q1
                .try_slerp(&q2, u, 1e-9)
                .unwrap_or(if u < 0.5 { q1 } else { q2 });
            CameraToWorld::from_parts(rotation, position)
        })
        .collect())
}

/// A captured trajectory as a video path: `poses` in capture order, smoothed over `sigma`
/// poses ([`smooth_poses`]) and resampled to `frames` evenly spaced ones ([`resample_path`]).
///
/// # Errors
/// As [`smooth_poses`] and [`resample_path`].
pub fn trajectory(
    poses: &[CameraToWorld],
    frames: usize,
    sigma: f64,
) -> Result<Vec<CameraToWorld>, PoseError> {
    resample_path(&smooth_poses(poses, sigma)?, frames)
}

fn check(poses: &[CameraToWorld], min: usize) -> Result<(), PoseError> {
    if poses.len() < min {
        return Err(PoseError::TooFew {
            what: "poses",
            needed: min,
            got: poses.len(),
        });
    }
    if !poses.iter().all(CameraToWorld::is_finite) {
        return Err(PoseError::NonFinite { what: "path pose" });
    }
    Ok(())
}

/// The centripetal Catmull-Rom segment from `p1` (u = 0) to `p2` (u = 1), `p0` and `p3` its
/// neighbours, which neither overshoots nor loops on uneven spacing.
fn catmull_rom(
    p0: Vector3<f64>,
    p1: Vector3<f64>,
    p2: Vector3<f64>,
    p3: Vector3<f64>,
    u: f64,
) -> Vector3<f64> {
    let knot = |a: &Vector3<f64>, b: &Vector3<f64>| (b - a).norm().sqrt().max(1e-12);
    let t1 = knot(&p0, &p1);
    let t2 = t1 + knot(&p1, &p2);
    let t3 = t2 + knot(&p2, &p3);
    let t = t1 + u * (t2 - t1);
    let lerp = |a: &Vector3<f64>, b: &Vector3<f64>, ta: f64, tb: f64| {
        a * ((tb - t) / (tb - ta)) + b * ((t - ta) / (tb - ta))
    };
    let a1 = lerp(&p0, &p1, 0.0, t1);
    let a2 = lerp(&p1, &p2, t1, t2);
    let a3 = lerp(&p2, &p3, t2, t3);
    let b1 = lerp(&a1, &a2, 0.0, t2);
    let b2 = lerp(&a2, &a3, t1, t3);
    lerp(&b1, &b2, t1, t2)
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_relative_eq;
    use nalgebra::Point3;

    fn walk(n: usize) -> Vec<CameraToWorld> {
        (0..n)
            .map(|i| {
                let x = i as f64 * 0.5;
                let yaw = 0.1 * i as f64;
                CameraToWorld::from_parts(
                    UnitQuaternion::from_euler_angles(0.0, yaw, 0.0),
                    Vector3::new(x, 0.3 * (x * 0.7).sin(), 0.0),
                )
            })
            .collect()
    }

    #[test]
    fn resampling_passes_through_the_ends_and_spaces_frames_evenly() {
        let keys = walk(9);
        let path = resample_path(&keys, 50).unwrap();
        assert_eq!(path.len(), 50);
        assert_relative_eq!(
            path[0].translation(),
            keys[0].translation(),
            epsilon = 1e-12
        );
        assert_relative_eq!(
            path[49].translation(),
            keys[8].translation(),
            epsilon = 1e-12
        );
        assert!(path[0].rotation().angle_to(&keys[0].rotation()) < 1e-9);
        assert!(path[49].rotation().angle_to(&keys[8].rotation()) < 1e-9);
        let steps: Vec<f64> = path
            .windows(2)
            .map(|w| (w[1].translation() - w[0].translation()).norm())
            .collect();
        let mean = steps.iter().sum::<f64>() / steps.len() as f64;
        // Even by chord length between keys; the spline bends a little between them.
        assert!(
            steps.iter().all(|s| (s - mean).abs() < 0.25 * mean),
            "{steps:?}"
        );
        // Rotations turn monotonically from the first key's to the last's.
        let angles: Vec<f64> = path
            .iter()
            .map(|p| p.rotation().angle_to(&keys[0].rotation()))
            .collect();
        assert!(angles.windows(2).all(|w| w[1] >= w[0] - 1e-9));
    }

    #[test]
    fn a_spline_through_keys_on_a_line_stays_on_it() {
        let keys: Vec<CameraToWorld> = [0.0, 1.0, 3.0, 3.5, 6.0]
            .iter()
            .map(|&x| {
                CameraToWorld::from_parts(UnitQuaternion::identity(), Vector3::new(x, 0.0, 0.0))
            })
            .collect();
        let path = resample_path(&keys, 13).unwrap();
        let xs: Vec<f64> = path.iter().map(|p| p.translation().x).collect();
        for p in &path {
            assert_relative_eq!(
                p.translation().yz(),
                nalgebra::Vector2::zeros(),
                epsilon = 1e-12
            );
        }
        assert!(xs.windows(2).all(|w| w[1] > w[0]), "{xs:?}");
        assert_relative_eq!(xs[12], 6.0, epsilon = 1e-12);
    }

    #[test]
    fn smoothing_removes_jitter_and_keeps_a_straight_walk() {
        let straight: Vec<CameraToWorld> = (0..30)
            .map(|i| {
                CameraToWorld::from_parts(
                    UnitQuaternion::identity(),
                    Vector3::new(i as f64, 0.0, 0.0),
                )
            })
            .collect();
        let smooth = smooth_poses(&straight, 2.0).unwrap();
        for (a, b) in straight.iter().zip(&smooth) {
            assert_relative_eq!(a.translation(), b.translation(), epsilon = 1e-9);
        }
        let jittered: Vec<CameraToWorld> = straight
            .iter()
            .enumerate()
            .map(|(i, p)| {
                let y = if i % 2 == 0 { 0.2 } else { -0.2 };
                let roll = UnitQuaternion::from_euler_angles(y, 0.0, 0.0);
                CameraToWorld::from_parts(roll, p.translation() + Vector3::new(0.0, y, 0.0))
            })
            .collect();
        let smooth = smooth_poses(&jittered, 2.0).unwrap();
        for p in &smooth[3..27] {
            assert!(p.translation().y.abs() < 0.02, "{}", p.translation());
            assert!(p.rotation().angle() < 0.02);
        }
        assert!(smooth_poses(&jittered, -1.0).is_err());
        assert!(smooth_poses(&[], 1.0).is_err());
    }

    #[test]
    fn a_camera_standing_still_gives_a_still_path() {
        let still = vec![
            crate::look_at(
                &Point3::new(1.0, 2.0, 3.0),
                &Point3::origin(),
                &Vector3::z()
            )
            .unwrap();
            4
        ];
        let path = trajectory(&still, 7, 1.0).unwrap();
        assert_eq!(path.len(), 7);
        for p in &path {
            assert_relative_eq!(p.translation(), still[0].translation(), epsilon = 1e-12);
        }
        assert!(resample_path(&still, 0).is_err());
    }
}
