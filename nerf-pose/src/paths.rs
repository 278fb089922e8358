//! Camera paths: `look_at`, the original NeRF's `pose_spherical`, orbits for 360-degree
//! scenes and spirals for forward-facing ones. All poses use OpenGL axes.

use nalgebra::{Matrix3, Point3, Rotation3, Unit, UnitQuaternion, Vector3};

use crate::vector::{check_finite_scalar, check_positive, perpendicular, unit};
use crate::{CameraToWorld, PoseError};

/// Below this `|up x back|` (for unit vectors) the up vector counts as parallel to the view.
const PARALLEL_EPS: f64 = 1e-9;

/// A camera at `eye` looking at `target`, rolled so that its up axis lies in the plane of the
/// view direction and `up` (OpenGL axes: the camera's `-z` points at `target`).
///
/// # Errors
/// [`PoseError::NonFinite`] for non-finite input (or an `eye - target` that overflows),
/// [`PoseError::ZeroVector`] when `eye == target` or `up` is zero, and
/// [`PoseError::UpParallelToView`] when `up` is (anti)parallel to the view direction.
///
/// ```
/// use approx::assert_relative_eq;
/// use nalgebra::{Point3, Vector3};
/// let c2w = nerf_pose::look_at(&Point3::new(0.0, -4.0, 0.0), &Point3::origin(), &Vector3::z()).unwrap();
/// assert_relative_eq!(c2w.forward().into_inner(), Vector3::y(), epsilon = 1e-15);
/// assert_relative_eq!(c2w.up().into_inner(), Vector3::z(), epsilon = 1e-15);
/// ```
pub fn look_at(
    eye: &Point3<f64>,
    target: &Point3<f64>,
    up: &Vector3<f64>,
) -> Result<CameraToWorld, PoseError> {
    if !eye.iter().chain(target.iter()).all(|c| c.is_finite()) {
        return Err(PoseError::NonFinite {
            what: "look-at eye or target",
        });
    }
    let back = unit(&(eye - target), "look-at eye - target")?;
    let up = unit(up, "look-at up vector")?;
    let side = up.cross(&back);
    if side.norm() < PARALLEL_EPS {
        return Err(PoseError::UpParallelToView);
    }
    let right = Unit::new_normalize(side);
    let cam_up = back.cross(&right);
    let r = Matrix3::from_columns(&[right.into_inner(), cam_up, back.into_inner()]);
    let rotation = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(r));
    Ok(CameraToWorld::from_parts(rotation, eye.coords))
}

/// The original NeRF's `pose_spherical(theta, phi, radius)`: a camera at distance `radius`
/// from the origin, azimuth `theta_deg` and elevation `-phi_deg` (the original renders its
/// videos with `phi = -30`), looking at the origin, world `+z` up. Reproduces the original's
/// matrices exactly: `diag-swap * rot_theta * rot_phi * trans_t`.
pub fn pose_spherical(theta_deg: f64, phi_deg: f64, radius: f64) -> CameraToWorld {
    let (st, ct) = theta_deg.to_radians().sin_cos();
    let (sp, cp) = phi_deg.to_radians().sin_cos();
    #[rustfmt::skip]
    let rot_theta = Matrix3::new(
        ct, 0.0, -st,
        0.0, 1.0, 0.0,
        st, 0.0, ct,
    );
    #[rustfmt::skip]
    let rot_phi = Matrix3::new(
        1.0, 0.0, 0.0,
        0.0, cp, -sp,
        0.0, sp, cp,
    );
    #[rustfmt::skip]
    let swap = Matrix3::new(
        -1.0, 0.0, 0.0,
        0.0, 0.0, 1.0,
        0.0, 1.0, 0.0,
    );
    let r = swap * rot_theta * rot_phi;
    // trans_t moves the camera to z = radius before the rotations apply.
    let t = r * Vector3::new(0.0, 0.0, radius);
    let rotation = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(r));
    CameraToWorld::from_parts(rotation, t)
}

/// An orbit of cameras around a target, all at one radius and elevation.
#[derive(Debug, Clone, PartialEq)]
pub struct OrbitConfig {
    /// Number of poses, evenly spaced in azimuth over a full turn.
    pub frames: usize,
    /// Elevation above the plane perpendicular to `up`, in degrees, strictly inside (-90, 90).
    pub elevation_deg: f64,
    /// Distance from the target.
    pub radius: f64,
    /// The point every camera looks at.
    pub target: Point3<f64>,
    /// The world's up direction (Blender scenes: `+z`).
    pub up: Vector3<f64>,
    /// Azimuth of the first frame, in degrees.
    pub start_azimuth_deg: f64,
}

impl Default for OrbitConfig {
    /// 40 frames at 30 degrees elevation, radius 4, around the origin with `+z` up: the
    /// original NeRF's lego video.
    fn default() -> Self {
        Self {
            frames: 40,
            elevation_deg: 30.0,
            radius: 4.0,
            target: Point3::origin(),
            up: Vector3::z(),
            start_azimuth_deg: 0.0,
        }
    }
}

/// The poses of an orbit (see [`OrbitConfig`]).
///
/// # Errors
/// [`PoseError::InvalidParameter`] for zero frames, a non-positive radius or an elevation not
/// strictly inside (-90, 90) degrees; [`PoseError::ZeroVector`] for a zero up vector.
pub fn orbit(config: &OrbitConfig) -> Result<Vec<CameraToWorld>, PoseError> {
    if config.frames == 0 {
        return Err(PoseError::InvalidParameter {
            name: "orbit frames",
            value: 0.0,
            reason: "must be at least 1",
        });
    }
    let radius = check_positive(config.radius, "orbit radius")?;
    let elevation = check_finite_scalar(config.elevation_deg, "orbit elevation")?;
    if elevation.abs() >= 90.0 {
        return Err(PoseError::InvalidParameter {
            name: "orbit elevation (degrees)",
            value: elevation,
            reason: "must be strictly between -90 and 90: at the poles the view is parallel to up",
        });
    }
    let start = check_finite_scalar(config.start_azimuth_deg, "orbit start azimuth")?;
    let up = unit(&config.up, "orbit up vector")?;
    let e1 = perpendicular(&up);
    let e2 = up.cross(&e1);
    let (se, ce) = elevation.to_radians().sin_cos();
    (0..config.frames)
        .map(|i| {
            let azimuth =
                start.to_radians() + std::f64::consts::TAU * i as f64 / config.frames as f64;
            let (sa, ca) = azimuth.sin_cos();
            let dir = ce * (ca * e1.into_inner() + sa * e2) + se * up.into_inner();
            look_at(&(config.target + radius * dir), &config.target, &up)
        })
        .collect()
}

/// A spiral path for forward-facing (LLFF) scenes, as the original NeRF renders them: cameras
/// circle in the plane of a central pose while looking at a point in front of it.
#[derive(Debug, Clone, PartialEq)]
pub struct SpiralConfig {
    /// The central pose, usually the average training pose ([`crate::average_pose`]).
    pub centre: CameraToWorld,
    /// Amplitudes of the motion along the central camera's x, y and z axes.
    pub radii: Vector3<f64>,
    /// Distance in front of the central camera of the point every frame looks at.
    pub focus_distance: f64,
    /// Number of turns over the whole path.
    pub rotations: f64,
    /// Oscillations along z per turn (the original uses 0.5).
    pub z_rate: f64,
    /// Number of poses.
    pub frames: usize,
}

/// The poses of a spiral (see [`SpiralConfig`]).
///
/// # Errors
/// [`PoseError::InvalidParameter`] for zero frames, a non-positive focus distance or a
/// non-finite amplitude; look-at errors when a frame's view is parallel to the centre's up.
pub fn spiral(config: &SpiralConfig) -> Result<Vec<CameraToWorld>, PoseError> {
    if config.frames == 0 {
        return Err(PoseError::InvalidParameter {
            name: "spiral frames",
            value: 0.0,
            reason: "must be at least 1",
        });
    }
    let focus = check_positive(config.focus_distance, "spiral focus distance")?;
    let rotations = check_finite_scalar(config.rotations, "spiral rotations")?;
    let z_rate = check_finite_scalar(config.z_rate, "spiral z rate")?;
    if !config.radii.iter().all(|r| r.is_finite()) {
        return Err(PoseError::NonFinite {
            what: "spiral radii",
        });
    }
    let c = &config.centre;
    let target = c.camera_to_world(&Point3::new(0.0, 0.0, -focus));
    let up = c.up().into_inner();
    (0..config.frames)
        .map(|i| {
            let theta = std::f64::consts::TAU * rotations * i as f64 / config.frames as f64;
            let offset = Vector3::new(theta.cos(), -theta.sin(), -(theta * z_rate).sin())
                .component_mul(&config.radii);
            look_at(&c.camera_to_world(&Point3::from(offset)), &target, &up)
        })
        .collect()
}

/// Which frames of a camera path to render: all `N` frames of an `N`-frame path, or the
/// slice `A..B` of a longer path (so that one video can be split across machines).
///
/// ```
/// use nerf_pose::FrameRange;
/// let all: FrameRange = "40".parse().unwrap();
/// assert_eq!((all.start, all.end, all.total(100)), (0, 40, 40));
/// let slice: FrameRange = "10..20".parse().unwrap();
/// assert_eq!(slice.check(100).unwrap(), 100);
/// assert!(slice.check(15).is_err());
/// assert!("5..5".parse::<FrameRange>().is_err());
/// ```
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct FrameRange {
    /// The first frame rendered.
    pub start: usize,
    /// One past the last frame rendered.
    pub end: usize,
    /// The path's length when the selection names it (`N`); `None` for a slice.
    pub path_frames: Option<usize>,
}

impl FrameRange {
    /// The path's length: `N` for a selection `N`, else `default`.
    pub fn total(&self, default: usize) -> usize {
        self.path_frames.unwrap_or(default)
    }

    /// The path's length (see [`FrameRange::total`]) once the selection is known to lie in it.
    ///
    /// # Errors
    /// [`PoseError::BadFrames`] when the slice reaches past the path's end.
    pub fn check(&self, default: usize) -> Result<usize, PoseError> {
        let total = self.total(default);
        if self.end > total {
            return Err(PoseError::BadFrames {
                spec: format!("{}..{}", self.start, self.end),
                reason: format!("lies outside the {total} frames of the path"),
            });
        }
        Ok(total)
    }

    /// How many frames are selected.
    pub fn len(&self) -> usize {
        self.end - self.start
    }

    /// Whether no frame is selected (never, for a parsed range).
    pub fn is_empty(&self) -> bool {
        self.end <= self.start
    }
}

impl std::str::FromStr for FrameRange {
    type Err = PoseError;

    fn from_str(s: &str) -> Result<Self, PoseError> {
        let bad = |reason: &str| PoseError::BadFrames {
            spec: s.to_owned(),
            reason: reason.to_owned(),
        };
        let number = |t: &str, what: &str| t.trim().parse::<usize>().map_err(|_| bad(what));
        if let Some((a, b)) = s.split_once("..") {
            let (start, end) = (number(a, "expected A..B")?, number(b, "expected A..B")?);
            if end <= start {
                return Err(bad("the slice is empty"));
            }
            return Ok(Self {
                start,
                end,
                path_frames: None,
            });
        }
        let n = number(s, "expected N or A..B")?;
        if n == 0 {
            return Err(bad("nothing to render"));
        }
        Ok(Self {
            start: 0,
            end: n,
            path_frames: Some(n),
        })
    }
}

/// A camera's viewing pyramid for drawing: its centre and the image corners (top-left,
/// top-right, bottom-right, bottom-left, pinhole model) at `depth` along the view.
pub fn frustum_corners(
    c2w: &CameraToWorld,
    k: &crate::Intrinsics,
    depth: f64,
) -> (Point3<f64>, [Point3<f64>; 4]) {
    let o = c2w.position();
    let corner = |x: f64, y: f64| {
        let d = Vector3::new((x - k.cx) / k.fx, -(y - k.cy) / k.fy, -1.0);
        o + c2w.direction_to_world(&d) * depth
    };
    let (w, h) = (f64::from(k.width), f64::from(k.height));
    let corners = [
        corner(0.0, 0.0),
        corner(w, 0.0),
        corner(w, h),
        corner(0.0, h),
    ];
    (o, corners)
}
