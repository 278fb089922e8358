//! Video paths that suit the scene: an orbit around an object or a 360-degree capture's
//! centre, LLFF's spiral for forward-facing captures, the smoothed capture trajectory for
//! walk-throughs.

use nerf_model::SceneKind;
use nerf_pose::nalgebra::{Point3, Vector3};
use nerf_pose::{CameraToWorld, OrbitConfig, SpiralConfig};

use crate::TrainError;

/// How the camera moves in a rendered video.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
#[cfg_attr(feature = "clap", derive(clap::ValueEnum))]
pub enum Motion {
    /// From the scene's kind: orbit (object, unbounded), spiral (forward), trajectory (walk).
    #[default]
    Auto,
    /// A circle around a target at one elevation.
    Orbit,
    /// The original NeRF's forward-facing spiral around the average camera.
    Spiral,
    /// The training cameras' own path, smoothed and evenly resampled.
    Trajectory,
}

impl Motion {
    /// The motion for a scene of `kind` when this one is `Auto`.
    pub fn for_kind(self, kind: SceneKind) -> Self {
        match (self, kind) {
            (Self::Auto, SceneKind::Object | SceneKind::Unbounded) => Self::Orbit,
            (Self::Auto, SceneKind::Forward) => Self::Spiral,
            (Self::Auto, SceneKind::Walk) => Self::Trajectory,
            (m, _) => m,
        }
    }
}

/// What a video path is asked for; what is left `None` comes from the scene.
#[derive(Debug, Clone, PartialEq)]
pub struct PathRequest {
    /// The motion.
    pub motion: Motion,
    /// Frames of the whole path.
    pub frames: usize,
    /// Orbit elevation above the target, degrees (object default 30; unbounded: the cameras'
    /// median elevation).
    pub elevation_deg: Option<f64>,
    /// Orbit radius (default: the cameras' mean distance from the target).
    pub radius: Option<f64>,
    /// Orbit target (object default: the origin; unbounded: the cameras' centre of attention).
    pub target: Option<Point3<f64>>,
    /// World up (object default `+z`, as Blender scenes; otherwise the cameras' mean up).
    pub up: Option<Vector3<f64>>,
}

/// A camera path and what it is, for people.
#[derive(Debug, Clone)]
pub struct VideoPath {
    /// One pose per frame, world units.
    pub poses: Vec<CameraToWorld>,
    /// The path's kind and parameters.
    pub description: String,
}

/// The video path of `request` for a scene of `kind` trained from the cameras `train` (in
/// capture order) whose content lies between `near` and `far` (world units).
///
/// # Errors
/// [`TrainError::Pose`] when the cameras do not define the path (no cameras, all looking in
/// parallel for an orbit's centre) or a parameter is out of range.
pub fn video_path(
    kind: SceneKind,
    request: &PathRequest,
    train: &[CameraToWorld],
    near: f64,
    far: f64,
) -> Result<VideoPath, TrainError> {
    let frames = request.frames;
    match request.motion.for_kind(kind) {
        Motion::Orbit | Motion::Auto => {
            let object = kind == SceneKind::Object;
            let target = match request.target {
                Some(t) => t,
                None if object => Point3::origin(),
                None => nerf_pose::centre_of_attention(train)?,
            };
            let up = match request.up {
                Some(u) => u,
                None if object => Vector3::z(),
                None => scene_up(train)?,
            };
            let radius = match request.radius {
                Some(r) => r,
                None => nerf_pose::mean_distance_to(train, &target)?,
            };
            let elevation_deg = match request.elevation_deg {
                Some(e) => e,
                None if object => 30.0,
                None => median_elevation(train, &target, &up),
            };
            let arc = (!object)
                .then(|| covered_arc(train, &target, &up))
                .flatten();
            let poses = match arc {
                None => nerf_pose::orbit(&OrbitConfig {
                    frames,
                    elevation_deg,
                    radius,
                    target,
                    up,
                    start_azimuth_deg: 0.0,
                })?,
                Some(arc) => sweep(&arc, frames, elevation_deg, radius, &target)?,
            };
            let extent = arc.map_or("a full turn".to_owned(), |a| {
                format!(
                    "sweeping the {:.0} degrees the cameras cover",
                    a.span.to_degrees()
                )
            });
            let description = format!(
                "orbit: radius {radius:.3}, elevation {elevation_deg:.1} degrees, around ({:.2}, {:.2}, {:.2}), {extent}",
                target.x, target.y, target.z
            );
            Ok(VideoPath { poses, description })
        }
        Motion::Spiral => {
            let centre = nerf_pose::average_pose(train)?;
            // LLFF's amplitudes: the 90th percentile of the cameras' offsets from the centre.
            let offsets: Vec<Vector3<f64>> = train
                .iter()
                .map(|p| centre.inverse().world_to_camera(&p.position()).coords)
                .collect();
            let radii = Vector3::from_fn(|axis, _| {
                let mut a: Vec<f64> = offsets.iter().map(|o| o[axis].abs()).collect();
                a.sort_by(f64::total_cmp);
                a[((a.len() - 1) as f64 * 0.9).round() as usize]
            });
            // LLFF's focus: a disparity-weighted mean of the near and (far) depths.
            let focus_distance = 1.0 / (0.25 / (0.9 * near) + 0.75 / (5.0 * far));
            let poses = nerf_pose::spiral(&SpiralConfig {
                centre,
                radii,
                focus_distance,
                rotations: 2.0,
                z_rate: 0.5,
                frames,
            })?;
            let description = format!(
                "spiral: amplitudes ({:.3}, {:.3}, {:.3}), focus {focus_distance:.3}",
                radii.x, radii.y, radii.z
            );
            Ok(VideoPath { poses, description })
        }
        Motion::Trajectory => {
            // About 30 smoothing windows over the capture: steadies a hand-held walk, keeps its turns.
            let sigma = (train.len() as f64 / 30.0).max(1.0);
            let poses = nerf_pose::trajectory(train, frames, sigma)?;
            let description = format!(
                "trajectory: the {} training cameras, smoothed over {sigma:.1}",
                train.len()
            );
            Ok(VideoPath { poses, description })
        }
    }
}

/// The arc of azimuths around `up` through `target` that cameras cover, when they leave a gap
/// wider than [`UNSEEN_GAP_DEG`] (an orbit there would show what no photo saw).
#[derive(Debug, Clone, Copy)]
struct Arc {
    /// Unit vectors spanning the plane perpendicular to `up` (azimuth 0 and 90 degrees).
    e1: Vector3<f64>,
    e2: Vector3<f64>,
    up: Vector3<f64>,
    /// First covered azimuth and the span, radians.
    start: f64,
    span: f64,
}

/// A gap in the cameras' azimuths wider than this makes a video sweep the covered arc.
const UNSEEN_GAP_DEG: f64 = 60.0;

fn covered_arc(poses: &[CameraToWorld], target: &Point3<f64>, up: &Vector3<f64>) -> Option<Arc> {
    let up = up.try_normalize(f64::MIN_POSITIVE)?;
    let flat = |p: &CameraToWorld| {
        let d = p.position() - target;
        d - up * d.dot(&up)
    };
    let e1 = poses
        .iter()
        .map(flat)
        .find_map(|d| d.try_normalize(1e-12))?;
    let e2 = up.cross(&e1);
    let mut azimuths: Vec<f64> = poses
        .iter()
        .map(flat)
        .filter(|d| d.norm() > 1e-12)
        .map(|d| {
            d.dot(&e2)
                .atan2(d.dot(&e1))
                .rem_euclid(std::f64::consts::TAU)
        })
        .collect();
    azimuths.sort_by(f64::total_cmp);
    let n = azimuths.len();
    // The widest gap between neighbours around the circle; the arc is everything else.
    let (gap, after) = (0..n)
        .map(|i| {
            let next = if i + 1 < n {
                azimuths[i + 1]
            } else {
                azimuths[0] + std::f64::consts::TAU
            };
            (next - azimuths[i], (i + 1) % n)
        })
        .max_by(|a, b| a.0.total_cmp(&b.0))?;
    (gap > UNSEEN_GAP_DEG.to_radians()).then(|| Arc {
        e1,
        e2,
        up,
        start: azimuths[after],
        span: std::f64::consts::TAU - gap,
    })
}

/// Cameras sweeping `arc` and back (eased at the ends, so the loop has no jump).
fn sweep(
    arc: &Arc,
    frames: usize,
    elevation_deg: f64,
    radius: f64,
    target: &Point3<f64>,
) -> Result<Vec<CameraToWorld>, TrainError> {
    let (se, ce) = elevation_deg.to_radians().sin_cos();
    (0..frames)
        .map(|i| {
            let s = i as f64 / frames as f64;
            let a = arc.start + arc.span * 0.5 * (1.0 - (std::f64::consts::TAU * s).cos());
            let dir = ce * (a.cos() * arc.e1 + a.sin() * arc.e2) + se * arc.up;
            Ok(nerf_pose::look_at(
                &(target + radius * dir),
                target,
                &arc.up,
            )?)
        })
        .collect()
}

/// World up from cameras held upright: the direction every camera's right axis is most
/// nearly perpendicular to (the least eigenvector of the right axes' scatter), signed like
/// their mean up. Unlike the mean up, tilting the cameras towards a centre does not bias it.
/// Cameras whose right axes are all alike (forward-facing) leave it undetermined: the mean up.
fn scene_up(poses: &[CameraToWorld]) -> Result<Vector3<f64>, TrainError> {
    let mean = nerf_pose::mean_up(poses)?.into_inner();
    let scatter = poses
        .iter()
        .fold(nerf_pose::nalgebra::Matrix3::zeros(), |a, p| {
            let r = p.right().into_inner();
            a + r * r.transpose()
        });
    let eigen = scatter.symmetric_eigen();
    let mut order = [0, 1, 2];
    order.sort_by(|&a, &b| eigen.eigenvalues[a].total_cmp(&eigen.eigenvalues[b]));
    let (least, middle) = (eigen.eigenvalues[order[0]], eigen.eigenvalues[order[1]]);
    if middle < 0.05 * poses.len() as f64 || least > 0.5 * middle {
        return Ok(mean);
    }
    let up = eigen.eigenvectors.column(order[0]).into_owned();
    Ok(if up.dot(&mean) < 0.0 { -up } else { up })
}

/// The cameras' median elevation above the plane through `target` perpendicular to `up`.
fn median_elevation(poses: &[CameraToWorld], target: &Point3<f64>, up: &Vector3<f64>) -> f64 {
    let up = up.normalize();
    let mut e: Vec<f64> = poses
        .iter()
        .map(|p| {
            let d = p.position() - target;
            (d.dot(&up) / d.norm().max(f64::MIN_POSITIVE))
                .clamp(-1.0, 1.0)
                .asin()
                .to_degrees()
        })
        .collect();
    e.sort_by(f64::total_cmp);
    e.get(e.len() / 2)
        .copied()
        .unwrap_or(0.0)
        .clamp(-80.0, 80.0)
}

#[cfg(test)]
mod tests {
    use super::*;
    use nerf_pose::look_at;

    fn request(motion: Motion) -> PathRequest {
        PathRequest {
            motion,
            frames: 24,
            elevation_deg: None,
            radius: None,
            target: None,
            up: None,
        }
    }

    #[test]
    fn each_kind_gets_its_motion_and_the_cameras_shape_it() {
        // A 360-degree capture around (1, 2, 0), y up, cameras 20 degrees above it.
        let centre = Point3::new(1.0, 2.0, 0.0);
        let ring: Vec<CameraToWorld> = (0..16)
            .map(|i| {
                let a = f64::from(i) * std::f64::consts::TAU / 16.0;
                let eye = centre
                    + Vector3::new(3.0 * a.cos(), 3.0 * 20f64.to_radians().tan(), 3.0 * a.sin());
                look_at(&eye, &centre, &Vector3::y()).unwrap()
            })
            .collect();
        let path = video_path(
            SceneKind::Unbounded,
            &request(Motion::Auto),
            &ring,
            0.1,
            10.0,
        )
        .unwrap();
        assert!(
            path.description.starts_with("orbit"),
            "{}",
            path.description
        );
        for p in &path.poses {
            let d = p.position() - centre;
            assert!((d.norm() - 3.0 / 20f64.to_radians().cos()).abs() < 1e-6);
            assert!((d.normalize().y - 20f64.to_radians().sin()).abs() < 1e-6);
            // Every frame looks at the centre.
            assert!(p.forward().dot(&(-d.normalize())) > 1.0 - 1e-9);
        }
        assert!(
            path.description.contains("full turn"),
            "{}",
            path.description
        );
        // Cameras on a third of the circle: the video sweeps that third, not the unseen rest.
        let third: Vec<CameraToWorld> = ring[..6].to_vec();
        let path = video_path(
            SceneKind::Unbounded,
            &request(Motion::Auto),
            &third,
            0.1,
            10.0,
        )
        .unwrap();
        assert!(
            path.description.contains("sweeping the 113 degrees"),
            "{}",
            path.description
        );
        let first = ring[0].position() - centre;
        let last = ring[5].position() - centre;
        for p in &path.poses {
            let d = p.position() - centre;
            // Between the first and the last camera's azimuth (their dot products bound it).
            let limit = first.xz().normalize().dot(&last.xz().normalize()) - 1e-9;
            assert!(d.xz().normalize().dot(&first.xz().normalize()) >= limit);
            assert!(d.xz().normalize().dot(&last.xz().normalize()) >= limit);
        }
        // Forward-facing: the spiral stays near the average camera and looks ahead.
        let forward: Vec<CameraToWorld> = (0..9)
            .map(|i| {
                let eye = Point3::new(0.1 * f64::from(i % 3), 0.1 * f64::from(i / 3), 0.0);
                look_at(&eye, &(eye - Vector3::z()), &Vector3::y()).unwrap()
            })
            .collect();
        let path = video_path(
            SceneKind::Forward,
            &request(Motion::Auto),
            &forward,
            1.0,
            10.0,
        )
        .unwrap();
        assert!(
            path.description.starts_with("spiral"),
            "{}",
            path.description
        );
        for p in &path.poses {
            assert!((p.position() - Point3::new(0.1, 0.1, 0.0)).norm() < 0.3);
            assert!(p.forward().dot(&-Vector3::z()) > 0.95);
        }
        // A walk: the path follows the cameras from the first to the last.
        let walk: Vec<CameraToWorld> = (0..40)
            .map(|i| {
                let eye = Point3::new(0.2 * f64::from(i), 0.0, 0.0);
                look_at(&eye, &(eye + Vector3::new(1.0, 0.0, -1.0)), &Vector3::y()).unwrap()
            })
            .collect();
        let path = video_path(SceneKind::Walk, &request(Motion::Auto), &walk, 0.1, 10.0).unwrap();
        assert!(
            path.description.starts_with("trajectory"),
            "{}",
            path.description
        );
        assert_eq!(path.poses.len(), 24);
        assert!((path.poses[0].position() - walk[0].position()).norm() < 0.05);
        assert!((path.poses[23].position() - walk[39].position()).norm() < 0.05);
        // Asked for, any motion goes with any kind.
        let path = video_path(SceneKind::Walk, &request(Motion::Orbit), &ring, 0.1, 10.0).unwrap();
        assert!(path.description.starts_with("orbit"));
        // The object default is the original's: around the origin, +z up, 30 degrees.
        let path = video_path(SceneKind::Object, &request(Motion::Auto), &ring, 2.0, 6.0).unwrap();
        assert!(
            path.description.contains("elevation 30.0"),
            "{}",
            path.description
        );
    }
}
