//! Where the cameras are: view directions around the scene's centre, the largest direction no
//! training camera sees from, held-out views far from every training view, baselines between
//! neighbours.

use nerf_pose::nalgebra::{Point3, Unit, Vector3};
use nerf_pose::{CameraToWorld, centre_of_attention, mean_camera_centre, mean_up};

/// A direction from the scene's centre: azimuth around the up axis and elevation above the
/// horizontal plane, degrees.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct Direction {
    /// Azimuth in `[-180, 180)`.
    pub azimuth: f64,
    /// Elevation in `[-90, 90]`.
    pub elevation: f64,
}

/// The cameras' layout around the centre.
#[derive(Debug, Clone, PartialEq)]
pub struct Layout {
    /// The scene's centre (where the cameras look), loader frame.
    pub centre: Point3<f64>,
    /// Each camera's direction from the centre (views' order).
    pub directions: Vec<Direction>,
    /// The largest cone of directions (within the training cameras' elevation band) with no
    /// training camera: its half-angle, degrees, and its axis.
    pub largest_gap: (f64, Direction),
    /// Median angle from a training camera to its nearest training neighbour, degrees.
    pub spacing: f64,
    /// Per view: the angle to the nearest *training* camera other than itself, degrees.
    pub nearest_train_angle: Vec<f64>,
}

fn unit_direction(d: &Direction) -> Vector3<f64> {
    let (a, e) = (d.azimuth.to_radians(), d.elevation.to_radians());
    Vector3::new(e.cos() * a.cos(), e.cos() * a.sin(), e.sin())
}

fn angle(a: &Vector3<f64>, b: &Vector3<f64>) -> f64 {
    (a.dot(b) / (a.norm() * b.norm()).max(f64::MIN_POSITIVE))
        .clamp(-1.0, 1.0)
        .acos()
        .to_degrees()
}

fn median(mut v: Vec<f64>) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

/// The layout of `poses` around their centre of attention (the mean centre if their axes are
/// parallel), `train[i]` saying which are training views.
pub fn layout(poses: &[CameraToWorld], train: &[bool]) -> Option<Layout> {
    let train_poses: Vec<CameraToWorld> = poses
        .iter()
        .zip(train)
        .filter(|(_, t)| **t)
        .map(|(p, _)| *p)
        .collect();
    if train_poses.len() < 3 {
        return None;
    }
    let centre = centre_of_attention(&train_poses)
        .or_else(|_| mean_camera_centre(&train_poses))
        .ok()?;
    let up = ring_axis(&train_poses, mean_up(&train_poses).ok()?);
    // A frame with `up` as z.
    let helper = if up.x.abs() < 0.9 {
        Vector3::x()
    } else {
        Vector3::y()
    };
    let e1 = Unit::new_normalize(helper - up.into_inner() * up.dot(&helper));
    let e2 = up.cross(&e1);
    let directions: Vec<Direction> = poses
        .iter()
        .map(|p| {
            let d = (p.position() - centre).normalize();
            Direction {
                azimuth: d.dot(&e2).atan2(d.dot(&e1)).to_degrees(),
                elevation: d.dot(&up).clamp(-1.0, 1.0).asin().to_degrees(),
            }
        })
        .collect();
    let vectors: Vec<Vector3<f64>> = directions.iter().map(unit_direction).collect();
    let train_vectors: Vec<&Vector3<f64>> = vectors
        .iter()
        .zip(train)
        .filter(|(_, t)| **t)
        .map(|(v, _)| v)
        .collect();
    let nearest_train_angle: Vec<f64> = vectors
        .iter()
        .map(|v| {
            train_vectors
                .iter()
                .map(|t| angle(v, t))
                .filter(|a| *a > 1e-9)
                .fold(180.0, f64::min)
        })
        .collect();
    let spacing = median(
        nearest_train_angle
            .iter()
            .zip(train)
            .filter(|(_, t)| **t)
            .map(|(a, _)| *a)
            .collect(),
    );
    // The band of elevations the training cameras span; the gap is sought inside it, every
    // 2 degrees (the underside of an object on a table is never a gap).
    let train_dirs: Vec<&Direction> = directions
        .iter()
        .zip(train)
        .filter(|(_, t)| **t)
        .map(|(d, _)| d)
        .collect();
    let lo = train_dirs.iter().map(|d| d.elevation).fold(90.0, f64::min);
    let hi = train_dirs.iter().map(|d| d.elevation).fold(-90.0, f64::max);
    let mut largest_gap = (
        0.0,
        Direction {
            azimuth: 0.0,
            elevation: lo,
        },
    );
    let steps = ((hi - lo) / 2.0).ceil().max(0.0) as usize;
    for i in 0..=steps {
        let elevation = lo + (hi - lo) * i as f64 / steps.max(1) as f64;
        for a in 0..180 {
            let d = Direction {
                azimuth: -180.0 + 2.0 * f64::from(a),
                elevation,
            };
            let v = unit_direction(&d);
            let nearest = train_vectors
                .iter()
                .map(|t| angle(&v, t))
                .fold(180.0, f64::min);
            if nearest > largest_gap.0 {
                largest_gap = (nearest, d);
            }
        }
    }
    Some(Layout {
        centre,
        directions,
        largest_gap,
        spacing,
        nearest_train_angle,
    })
}

/// The axis the camera centres are spread around: the normal of their best-fit plane (a
/// ring, an arc, a cap of a sphere), on the side of the cameras' mean up; the mean up itself
/// when the centres are not flat enough to have one. The mean up alone tilts when cameras are
/// missing from one side (each camera's up leans toward the centre).
fn ring_axis(poses: &[CameraToWorld], mean_up: Unit<Vector3<f64>>) -> Unit<Vector3<f64>> {
    let n = poses.len() as f64;
    let mean = poses
        .iter()
        .fold(Vector3::zeros(), |a, p| a + p.position().coords)
        / n;
    let cov = poses
        .iter()
        .fold(nerf_pose::nalgebra::Matrix3::zeros(), |a, p| {
            let d = p.position().coords - mean;
            a + d * d.transpose()
        })
        / n;
    let eigen = cov.symmetric_eigen();
    let mut order = [0, 1, 2];
    order.sort_by(|&a, &b| eigen.eigenvalues[a].total_cmp(&eigen.eigenvalues[b]));
    let (smallest, middle) = (eigen.eigenvalues[order[0]], eigen.eigenvalues[order[1]]);
    if smallest.is_nan() || smallest >= 0.5 * middle {
        return mean_up;
    }
    let normal = eigen.eigenvectors.column(order[0]).into_owned();
    let normal = if normal.dot(&mean_up) < 0.0 {
        -normal
    } else {
        normal
    };
    // A plane far from level with the cameras' up (a walk along a wall) is not a ring.
    if normal.dot(&mean_up) < 0.7 {
        return mean_up;
    }
    Unit::new_normalize(normal)
}

/// Per camera: the distance to the nearest other camera centre, and the angle between their
/// view directions, degrees.
pub fn nearest_neighbours(poses: &[CameraToWorld]) -> Vec<(f64, f64)> {
    poses
        .iter()
        .enumerate()
        .map(|(i, p)| {
            poses
                .iter()
                .enumerate()
                .filter(|(j, _)| *j != i)
                .map(|(_, q)| {
                    (
                        (p.position() - q.position()).norm(),
                        angle(&p.forward().into_inner(), &q.forward().into_inner()),
                    )
                })
                .min_by(|a, b| a.0.total_cmp(&b.0))
                .unwrap_or((f64::INFINITY, 0.0))
        })
        .collect()
}

/// The median of `v` (NaN when empty).
pub fn median_of(v: &[f64]) -> f64 {
    median(v.to_vec())
}

#[cfg(test)]
mod tests {
    use super::*;
    use nerf_pose::pose_spherical;

    #[test]
    fn a_ring_with_a_missing_third_has_a_gap_there() {
        let ring: Vec<CameraToWorld> = (0..36)
            .map(|i| pose_spherical(10.0 * f64::from(i), -20.0, 4.0))
            .collect();
        let all = layout(&ring, &[true; 36]).unwrap();
        assert!(all.largest_gap.0 < 8.0, "{:?}", all.largest_gap);
        // 10 degrees of azimuth at 20 degrees of elevation: 9.4 degrees on the sphere.
        assert!((all.spacing - 9.4).abs() < 0.2, "{}", all.spacing);
        let kept: Vec<CameraToWorld> = ring[..24].to_vec();
        let cut = layout(&kept, &[true; 24]).unwrap();
        // 12 missing cameras, 130 degrees of azimuth from the last kept to the first: its
        // middle is 65 degrees of azimuth, 60.6 on the sphere, from both.
        assert!(
            (cut.largest_gap.0 - 60.6).abs() < 1.5,
            "{:?}",
            cut.largest_gap
        );
        // Its axis is opposite the middle of the kept arc (azimuths 0..230 -> 295).
        let gap = unit_direction(&cut.largest_gap.1);
        let middle = unit_direction(&cut.directions[11]);
        assert!(angle(&gap, &middle) > 100.0);
    }
}
