//! From a COLMAP model to NeRF cameras: world-to-camera -> camera-to-world, OpenCV -> OpenGL
//! axes, then (each switchable and recorded) recentring, up alignment and rescaling, and
//! per-image near/far bounds from the depths of the points each image sees.

use nerf_pose::nalgebra::{Point3, Vector3};
use nerf_pose::{
    CameraAxes, CameraToWorld, Similarity, centre_of_attention, mean_camera_centre, mean_up,
    rotation_aligning, scale_to_mean_radius,
};
use serde::{Deserialize, Serialize};

use nerf_pose::Intrinsics;

use crate::{Camera, CameraModel, ColmapError, Reconstruction};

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

impl NerfScene {
    /// Checks that every frame's image is a file in `images`.
    ///
    /// # Errors
    /// [`ColmapError::Model`] naming the first missing image and its COLMAP image id.
    pub fn check_images(&self, images: &std::path::Path) -> Result<(), ColmapError> {
        match self.frames.iter().find(|f| !images.join(&f.name).is_file()) {
            Some(f) => Err(ColmapError::Model {
                path: images.join(&f.name),
                message: format!("image of COLMAP image {} is missing", f.image_id),
            }),
            None => Ok(()),
        }
    }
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
        let intrinsics = intrinsics_from_colmap(camera, source)?;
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
        .collect::<Vec<NerfFrame>>();
    // Finite inputs can still overflow (translations near f64::MAX) or degenerate.
    let finite = |f: &NerfFrame| {
        f.c2w.to_matrix().iter().all(|v| v.is_finite())
            && f.near.is_none_or(f64::is_finite)
            && f.far.is_none_or(f64::is_finite)
    };
    if let Some(f) = frames.iter().find(|f| !finite(f)) {
        return Err(fail(format!(
            "image {} ({}): its pose becomes non-finite in the conversion (the scene transform has scale {:e}): the translations are too large or degenerate",
            f.image_id, f.name, transform.scale
        )));
    }
    Ok(NerfScene {
        frames,
        transform,
        options: options.clone(),
    })
}

/// Intrinsics from a COLMAP camera. Models beyond OpenCV's radial-tangential ones (fisheyes,
/// FULL_OPENCV, FOV, thin prism) are refused: undistort those images with COLMAP's
/// `image_undistorter` first.
///
/// # Errors
/// [`ColmapError::Model`] for an unsupported model or an image size beyond `u32`.
pub fn intrinsics_from_colmap(
    camera: &Camera,
    source: &std::path::Path,
) -> Result<Intrinsics, ColmapError> {
    let p = &camera.params;
    let size = |v: u64| {
        u32::try_from(v).map_err(|_| ColmapError::Model {
            path: source.to_path_buf(),
            message: format!("camera {}: image size {v} is too large", camera.id),
        })
    };
    let (w, h) = (size(camera.width)?, size(camera.height)?);
    let mut k = Intrinsics::pinhole(0.0, 0.0, 0.0, 0.0, w, h);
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

#[cfg(test)]
mod tests {
    use super::*;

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
        let k = intrinsics_from_colmap(&camera, std::path::Path::new("cameras.bin")).unwrap();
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
        let err = intrinsics_from_colmap(&fisheye, std::path::Path::new("cameras.bin"))
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("OPENCV_FISHEYE") && err.contains("image_undistorter"),
            "{err}"
        );
    }
}
