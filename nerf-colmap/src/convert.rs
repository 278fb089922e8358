//! From a COLMAP model to NeRF cameras: world-to-camera -> camera-to-world, OpenCV -> OpenGL
//! axes, then (each switchable and recorded) recentring, up alignment and rescaling, and
//! per-image near/far bounds from the depths of the points each image sees.

use nerf_pose::nalgebra::{Point3, Vector3};
use nerf_pose::{
    CameraAxes, CameraToWorld, Similarity, centre_of_attention, mean_camera_centre, mean_up,
    rotation_aligning, scale_to_mean_radius,
};
use serde::{Deserialize, Serialize};

use crate::{Camera, CameraModel, ColmapError, Reconstruction};

/// Pinhole intrinsics with the radial and tangential distortion nerf-rs supports
/// (OpenCV's `k1, k2, p1, p2`, as instant-ngp's `transforms.json` stores them).
///
/// Distortion is kept, not undistorted at import: the ray generator applies it
/// (see README "Distortion").
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Intrinsics {
    /// Focal length in pixels along x.
    pub fx: f64,
    /// Focal length in pixels along y.
    pub fy: f64,
    /// Principal point x in pixels (COLMAP convention: pixel centres at +0.5).
    pub cx: f64,
    /// Principal point y in pixels.
    pub cy: f64,
    /// Image width in pixels.
    pub width: u32,
    /// Image height in pixels.
    pub height: u32,
    /// Radial distortion.
    pub k1: f64,
    /// Radial distortion.
    pub k2: f64,
    /// Tangential distortion.
    pub p1: f64,
    /// Tangential distortion.
    pub p2: f64,
}

impl Intrinsics {
    /// Undistorted pinhole intrinsics.
    pub fn pinhole(fx: f64, fy: f64, cx: f64, cy: f64, width: u32, height: u32) -> Self {
        Self {
            fx,
            fy,
            cx,
            cy,
            width,
            height,
            k1: 0.0,
            k2: 0.0,
            p1: 0.0,
            p2: 0.0,
        }
    }

    /// Whether any distortion coefficient is non-zero.
    pub fn is_distorted(&self) -> bool {
        [self.k1, self.k2, self.p1, self.p2]
            .iter()
            .any(|&k| k != 0.0)
    }

    /// OpenCV's radial-tangential distortion of normalised image coordinates
    /// (`x = (u - cx) / fx` before distortion).
    pub fn distort(&self, x: f64, y: f64) -> (f64, f64) {
        let r2 = x * x + y * y;
        let radial = 1.0 + self.k1 * r2 + self.k2 * r2 * r2;
        (
            x * radial + 2.0 * self.p1 * x * y + self.p2 * (r2 + 2.0 * x * x),
            y * radial + self.p1 * (r2 + 2.0 * y * y) + 2.0 * self.p2 * x * y,
        )
    }

    /// The inverse of [`Intrinsics::distort`], by Newton's method (exact for zero
    /// coefficients). Returns `None` when it does not converge (far outside the image, where
    /// the polynomial folds over).
    pub fn undistort(&self, xd: f64, yd: f64) -> Option<(f64, f64)> {
        if !self.is_distorted() {
            return Some((xd, yd));
        }
        let (mut x, mut y) = (xd, yd);
        for _ in 0..50 {
            let (fx, fy) = self.distort(x, y);
            let (ex, ey) = (fx - xd, fy - yd);
            if ex.abs().max(ey.abs()) < 1e-14 {
                return Some((x, y));
            }
            // Jacobian of distort at (x, y).
            let r2 = x * x + y * y;
            let radial = 1.0 + self.k1 * r2 + self.k2 * r2 * r2;
            let d_radial = 2.0 * self.k1 + 4.0 * self.k2 * r2; // d radial / d(r2) times 2
            let j00 = radial + x * x * d_radial + 2.0 * self.p1 * y + 6.0 * self.p2 * x;
            let j01 = x * y * d_radial + 2.0 * self.p1 * x + 2.0 * self.p2 * y;
            let j10 = x * y * d_radial + 2.0 * self.p1 * x + 2.0 * self.p2 * y;
            let j11 = radial + y * y * d_radial + 6.0 * self.p1 * y + 2.0 * self.p2 * x;
            let det = j00 * j11 - j01 * j10;
            if det.abs() < 1e-12 || !det.is_finite() {
                return None;
            }
            x -= (j11 * ex - j01 * ey) / det;
            y -= (-j10 * ex + j00 * ey) / det;
        }
        let (fx, fy) = self.distort(x, y);
        ((fx - xd).abs().max((fy - yd).abs()) < 1e-10).then_some((x, y))
    }

    /// The undistorted normalised camera coordinates (OpenCV axes, `z = 1`) of pixel
    /// position `(u, v)`; `None` where the distortion cannot be inverted.
    pub fn pixel_to_normalized(&self, u: f64, v: f64) -> Option<(f64, f64)> {
        self.undistort((u - self.cx) / self.fx, (v - self.cy) / self.fy)
    }

    /// The horizontal field of view in radians (`camera_angle_x`).
    pub fn angle_x(&self) -> f64 {
        2.0 * (0.5 * f64::from(self.width) / self.fx).atan()
    }

    /// From a COLMAP camera. Models beyond OpenCV's radial-tangential ones (fisheyes,
    /// FULL_OPENCV, FOV, thin prism) are refused: undistort those images with COLMAP's
    /// `image_undistorter` first.
    ///
    /// # Errors
    /// [`ColmapError::Model`] for an unsupported model or an image size beyond `u32`.
    pub fn from_colmap(camera: &Camera, source: &std::path::Path) -> Result<Self, ColmapError> {
        let p = &camera.params;
        let size = |v: u64| {
            u32::try_from(v).map_err(|_| ColmapError::Model {
                path: source.to_path_buf(),
                message: format!("camera {}: image size {v} is too large", camera.id),
            })
        };
        let (w, h) = (size(camera.width)?, size(camera.height)?);
        let mut k = Self::pinhole(0.0, 0.0, 0.0, 0.0, w, h);
        match camera.model {
            CameraModel::SimplePinhole => (k.fx, k.fy, k.cx, k.cy) = (p[0], p[0], p[1], p[2]),
            CameraModel::Pinhole => (k.fx, k.fy, k.cx, k.cy) = (p[0], p[1], p[2], p[3]),
            CameraModel::SimpleRadial => {
                (k.fx, k.fy, k.cx, k.cy, k.k1) = (p[0], p[0], p[1], p[2], p[3])
            }
            CameraModel::Radial => {
                (k.fx, k.fy, k.cx, k.cy, k.k1, k.k2) = (p[0], p[0], p[1], p[2], p[3], p[4])
            }
            CameraModel::OpenCv => {
                (k.fx, k.fy, k.cx, k.cy) = (p[0], p[1], p[2], p[3]);
                (k.k1, k.k2, k.p1, k.p2) = (p[4], p[5], p[6], p[7]);
            }
            other => {
                return Err(ColmapError::Model {
                    path: source.to_path_buf(),
                    message: format!(
                        "camera {}: model {other} is not supported for NeRF training; undistort the images with `colmap image_undistorter` first",
                        camera.id
                    ),
                });
            }
        }
        Ok(k)
    }
}

/// Where the scene is centred.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Recentre {
    /// The point closest to all optical axes (object captures; falls back to the mean camera
    /// centre when the axes are nearly parallel, as in forward-facing captures).
    CentreOfAttention,
    /// The mean camera centre.
    MeanCameraCentre,
    /// Leave the world origin where COLMAP put it.
    None,
}

/// How a COLMAP model becomes a NeRF scene. The defaults follow instant-ngp.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ConvertOptions {
    /// Where to put the origin.
    pub recentre: Recentre,
    /// Rotate the mean camera up vector onto world `+z`.
    pub align_up: bool,
    /// Scale so the mean camera distance from the origin is this (`None`: keep COLMAP's scale).
    pub radius: Option<f64>,
    /// Lower and upper percentile of the point depths an image sees, for its near and far.
    pub depth_percentiles: (f64, f64),
    /// Relative margin: near = p_low * (1 - margin), far = p_high * (1 + margin).
    pub depth_margin: f64,
}

impl Default for ConvertOptions {
    fn default() -> Self {
        Self {
            recentre: Recentre::CentreOfAttention,
            align_up: true,
            radius: Some(4.0),
            depth_percentiles: (0.01, 0.99),
            depth_margin: 0.1,
        }
    }
}

/// One image as NeRF sees it.
#[derive(Debug, Clone, PartialEq)]
pub struct NerfFrame {
    /// The image file name, as in COLMAP.
    pub name: String,
    /// COLMAP's image id.
    pub image_id: u32,
    /// Camera-to-world, OpenGL axes, in the normalised scene.
    pub c2w: CameraToWorld,
    /// Its intrinsics.
    pub intrinsics: Intrinsics,
    /// Near bound along the view axis, scene units, from the points it sees (`None` when the
    /// model has no 3-D points).
    pub near: Option<f64>,
    /// Far bound.
    pub far: Option<f64>,
}

/// A COLMAP model converted for NeRF training.
#[derive(Debug, Clone, PartialEq)]
pub struct NerfScene {
    /// Frames sorted by image name.
    pub frames: Vec<NerfFrame>,
    /// The world transform applied (COLMAP world -> scene).
    pub transform: Similarity,
    /// The options used.
    pub options: ConvertOptions,
}

fn percentile(sorted: &[f64], q: f64) -> f64 {
    let pos = q.clamp(0.0, 1.0) * (sorted.len() - 1) as f64;
    let (lo, hi) = (pos.floor() as usize, pos.ceil() as usize);
    sorted[lo] + (sorted[hi] - sorted[lo]) * (pos - lo as f64)
}

/// Converts a COLMAP model (read from `source`, named in errors) into NeRF frames.
///
/// # Errors
/// [`ColmapError::Model`] naming `source` for an empty model, an unsupported camera model, a
/// bad pose, or poses whose statistics are degenerate (all cameras at one point).
pub fn colmap_to_nerf(
    model: &Reconstruction,
    options: &ConvertOptions,
    source: &std::path::Path,
) -> Result<NerfScene, ColmapError> {
    let fail = |message: String| ColmapError::Model {
        path: source.to_path_buf(),
        message,
    };
    let mut images: Vec<_> = model.images.values().collect();
    images.sort_by(|a, b| a.name.cmp(&b.name));
    if images.is_empty() {
        return Err(fail("the model has no registered images".into()));
    }
    // Poses in COLMAP's world, OpenGL camera axes; depths of the points each image sees.
    let mut raw = Vec::with_capacity(images.len());
    let mut all_depths = Vec::new();
    for image in &images {
        let w2c = image
            .world_to_camera()
            .map_err(|e| fail(format!("image {} ({}): {e}", image.id, image.name)))?;
        let camera = model.cameras.get(&image.camera_id).ok_or_else(|| {
            fail(format!(
                "image {} references missing camera {}",
                image.id, image.camera_id
            ))
        })?;
        let intrinsics = Intrinsics::from_colmap(camera, source)?;
        let mut depths: Vec<f64> = image
            .points2d
            .iter()
            .filter_map(|p| p.point3d_id.and_then(|id| model.points3d.get(&id)))
            .map(|p| w2c.world_to_camera(&Point3::from(p.xyz)).z)
            .filter(|z| *z > 0.0 && z.is_finite())
            .collect();
        depths.sort_by(f64::total_cmp);
        all_depths.extend_from_slice(&depths);
        let c2w = w2c
            .inverse()
            .convert_axes(CameraAxes::OpenCv, CameraAxes::OpenGl);
        raw.push((c2w, intrinsics, depths));
    }
    all_depths.sort_by(f64::total_cmp);
    let poses: Vec<CameraToWorld> = raw.iter().map(|r| r.0).collect();
    let stat = |e: nerf_pose::PoseError| fail(format!("camera poses: {e}"));
    let centre = match options.recentre {
        Recentre::CentreOfAttention => centre_of_attention(&poses)
            .or_else(|_| mean_camera_centre(&poses))
            .map_err(stat)?,
        Recentre::MeanCameraCentre => mean_camera_centre(&poses).map_err(stat)?,
        Recentre::None => Point3::origin(),
    };
    let mut transform = Similarity::translation(-centre.coords);
    if options.align_up {
        let up = mean_up(&poses).map_err(stat)?;
        transform =
            Similarity::rotation(rotation_aligning(&up, &Vector3::z_axis())).after(&transform);
    }
    if let Some(radius) = options.radius {
        let moved: Vec<_> = poses.iter().map(|p| transform.apply_pose(p)).collect();
        let s = scale_to_mean_radius(&moved, &Point3::origin(), radius).map_err(stat)?;
        transform = Similarity::scaling(s).map_err(stat)?.after(&transform);
    }
    let (lo, hi) = options.depth_percentiles;
    let frames = images
        .iter()
        .zip(raw)
        .map(|(image, (c2w, intrinsics, depths))| {
            // Images that see too few points borrow the bounds of the whole model.
            let d = if depths.len() >= 8 {
                &depths
            } else {
                &all_depths
            };
            let bounds = (!d.is_empty()).then(|| {
                (
                    percentile(d, lo) * (1.0 - options.depth_margin),
                    percentile(d, hi) * (1.0 + options.depth_margin),
                )
            });
            NerfFrame {
                name: image.name.clone(),
                image_id: image.id,
                c2w: transform.apply_pose(&c2w),
                intrinsics,
                near: bounds.map(|b| b.0 * transform.scale),
                far: bounds.map(|b| b.1 * transform.scale),
            }
        })
        .collect();
    Ok(NerfScene {
        frames,
        transform,
        options: options.clone(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn opencv() -> Intrinsics {
        Intrinsics {
            k1: -0.22,
            k2: 0.05,
            p1: 0.001,
            p2: -0.0005,
            ..Intrinsics::pinhole(1000.0, 990.0, 512.0, 380.0, 1024, 768)
        }
    }

    #[test]
    fn undistort_inverts_distort_over_the_image() {
        let k = opencv();
        for i in 0..=20 {
            for j in 0..=20 {
                let (u, v) = (
                    f64::from(k.width) * i as f64 / 20.0,
                    f64::from(k.height) * j as f64 / 20.0,
                );
                let (x, y) = k.pixel_to_normalized(u, v).unwrap();
                let (xd, yd) = k.distort(x, y);
                assert!(
                    (xd * k.fx + k.cx - u).abs() < 1e-8 && (yd * k.fy + k.cy - v).abs() < 1e-8,
                    "({u}, {v})"
                );
            }
        }
    }

    #[test]
    fn simple_radial_follows_colmaps_formula() {
        // COLMAP SIMPLE_RADIAL: u = f x (1 + k r^2) + cx.
        let camera = Camera {
            id: 1,
            model: CameraModel::SimpleRadial,
            width: 3031,
            height: 2006,
            params: vec![6104.0, 1515.5, 1003.0, -0.224],
        };
        let k = Intrinsics::from_colmap(&camera, std::path::Path::new("cameras.bin")).unwrap();
        let (x, y) = (0.1, -0.05);
        let (xd, yd) = k.distort(x, y);
        let r2: f64 = x * x + y * y;
        assert!(
            (xd - x * (1.0 - 0.224 * r2)).abs() < 1e-15
                && (yd - y * (1.0 - 0.224 * r2)).abs() < 1e-15
        );
        assert_eq!(
            (k.fx, k.fy, k.cx, k.cy, k.k1, k.k2),
            (6104.0, 6104.0, 1515.5, 1003.0, -0.224, 0.0)
        );
        let fisheye = Camera {
            model: CameraModel::OpenCvFisheye,
            params: vec![1.0; 8],
            ..camera
        };
        let err = Intrinsics::from_colmap(&fisheye, std::path::Path::new("cameras.bin"))
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("OPENCV_FISHEYE") && err.contains("image_undistorter"),
            "{err}"
        );
    }

    #[test]
    fn pinhole_needs_no_iteration() {
        let k = Intrinsics::pinhole(100.0, 100.0, 50.0, 40.0, 100, 80);
        assert_eq!(k.pixel_to_normalized(150.0, 40.0), Some((1.0, 0.0)));
        assert!((k.angle_x() - 2.0 * 0.5_f64.atan()).abs() < 1e-15);
    }
}
