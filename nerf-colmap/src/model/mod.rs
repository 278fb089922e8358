//! COLMAP's sparse model: cameras, images with their 2-D points, and 3-D points with their
//! tracks, read from and written to the text and binary formats of COLMAP 3.8.

mod binary;
mod camera_model;
mod text;

use std::collections::BTreeMap;
use std::path::Path;

pub use camera_model::CameraModel;
use nerf_pose::{PoseError, WorldToCamera, unit_quaternion_from_colmap};

pub use binary::{
    parse_cameras_binary, parse_images_binary, parse_points3d_binary, read_cameras_binary,
    read_images_binary, read_points3d_binary, write_cameras_binary, write_images_binary,
    write_points3d_binary,
};
pub use text::{
    parse_cameras_text, parse_images_text, parse_points3d_text, read_cameras_text,
    read_images_text, read_points3d_text, write_cameras_text, write_images_text,
    write_points3d_text,
};

use crate::ColmapError;

/// A camera: its model, image size in pixels and parameters in COLMAP's order.
#[derive(Debug, Clone, PartialEq)]
pub struct Camera {
    /// COLMAP's camera id.
    pub id: u32,
    /// The camera model.
    pub model: CameraModel,
    /// Image width in pixels.
    pub width: u64,
    /// Image height in pixels.
    pub height: u64,
    /// The model's parameters (`model.num_params()` of them).
    pub params: Vec<f64>,
}

/// A 2-D feature of an image, and the 3-D point it observes if any.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Point2D {
    /// Pixel x (COLMAP: the centre of the top-left pixel is at 0.5).
    pub x: f64,
    /// Pixel y.
    pub y: f64,
    /// The observed 3-D point (`-1` in text, `u64::MAX` in binary, when none).
    pub point3d_id: Option<u64>,
}

/// A registered image: its world-to-camera pose (OpenCV axes), camera and features.
#[derive(Debug, Clone, PartialEq)]
pub struct Image {
    /// COLMAP's image id.
    pub id: u32,
    /// The rotation `(qw, qx, qy, qz)` as stored (not renormalised, so that files round-trip).
    pub qvec: [f64; 4],
    /// The translation `(tx, ty, tz)`.
    pub tvec: [f64; 3],
    /// The camera that took it.
    pub camera_id: u32,
    /// The image file name, relative to the image folder.
    pub name: String,
    /// Its 2-D features.
    pub points2d: Vec<Point2D>,
}

impl Image {
    /// The pose as a checked world-to-camera transform (quaternion normalised).
    ///
    /// # Errors
    /// The quaternion errors of [`nerf_pose::unit_quaternion_from_colmap`].
    pub fn world_to_camera(&self) -> Result<WorldToCamera, PoseError> {
        WorldToCamera::from_colmap(self.qvec, self.tvec)
    }
}

/// One observation of a 3-D point: an image and the index of its 2-D point.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct TrackElement {
    /// The observing image.
    pub image_id: u32,
    /// Index into that image's `points2d`.
    pub point2d_idx: u32,
}

/// A triangulated 3-D point.
#[derive(Debug, Clone, PartialEq)]
pub struct Point3D {
    /// COLMAP's point id.
    pub id: u64,
    /// Position in world coordinates.
    pub xyz: [f64; 3],
    /// Colour.
    pub rgb: [u8; 3],
    /// Mean reprojection error in pixels.
    pub error: f64,
    /// The images that observe it.
    pub track: Vec<TrackElement>,
}

/// A whole sparse model, keyed by id.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Reconstruction {
    /// Cameras by id.
    pub cameras: BTreeMap<u32, Camera>,
    /// Images by id.
    pub images: BTreeMap<u32, Image>,
    /// 3-D points by id.
    pub points3d: BTreeMap<u64, Point3D>,
}

impl Reconstruction {
    /// Reads `cameras.txt`, `images.txt` and `points3D.txt` from `dir`.
    ///
    /// # Errors
    /// The first error of any file (naming it and the line), or an image that references a
    /// missing camera.
    pub fn read_text(dir: &Path) -> Result<Self, ColmapError> {
        Self::checked(
            read_cameras_text(&dir.join("cameras.txt"))?,
            read_images_text(&dir.join("images.txt"))?,
            read_points3d_text(&dir.join("points3D.txt"))?,
            &dir.join("images.txt"),
        )
    }

    /// Reads `cameras.bin`, `images.bin` and `points3D.bin` from `dir`.
    ///
    /// # Errors
    /// The first error of any file (naming it and the byte offset), or an image that
    /// references a missing camera.
    pub fn read_binary(dir: &Path) -> Result<Self, ColmapError> {
        Self::checked(
            read_cameras_binary(&dir.join("cameras.bin"))?,
            read_images_binary(&dir.join("images.bin"))?,
            read_points3d_binary(&dir.join("points3D.bin"))?,
            &dir.join("images.bin"),
        )
    }

    /// Reads the binary model in `dir` if `cameras.bin` is there, else the text model.
    ///
    /// # Errors
    /// As [`Reconstruction::read_binary`] or [`Reconstruction::read_text`];
    /// [`ColmapError::Model`] when `dir` holds neither.
    pub fn read(dir: &Path) -> Result<Self, ColmapError> {
        if dir.join("cameras.bin").is_file() {
            Self::read_binary(dir)
        } else if dir.join("cameras.txt").is_file() {
            Self::read_text(dir)
        } else {
            Err(ColmapError::Model {
                path: dir.to_path_buf(),
                message: "no COLMAP model here: neither cameras.bin nor cameras.txt".into(),
            })
        }
    }

    /// Writes the model as text files into `dir` (which must exist).
    ///
    /// # Errors
    /// [`ColmapError::Io`] naming the file.
    pub fn write_text(&self, dir: &Path) -> Result<(), ColmapError> {
        write_cameras_text(&dir.join("cameras.txt"), &self.cameras)?;
        write_images_text(&dir.join("images.txt"), &self.images)?;
        write_points3d_text(&dir.join("points3D.txt"), &self.points3d)
    }

    /// Writes the model as binary files into `dir` (which must exist).
    ///
    /// # Errors
    /// [`ColmapError::Io`] naming the file.
    pub fn write_binary(&self, dir: &Path) -> Result<(), ColmapError> {
        write_cameras_binary(&dir.join("cameras.bin"), &self.cameras)?;
        write_images_binary(&dir.join("images.bin"), &self.images)?;
        write_points3d_binary(&dir.join("points3D.bin"), &self.points3d)
    }

    fn checked(
        cameras: BTreeMap<u32, Camera>,
        images: BTreeMap<u32, Image>,
        points3d: BTreeMap<u64, Point3D>,
        images_path: &Path,
    ) -> Result<Self, ColmapError> {
        if let Some(image) = images
            .values()
            .find(|i| !cameras.contains_key(&i.camera_id))
        {
            return Err(ColmapError::Model {
                path: images_path.to_path_buf(),
                message: format!(
                    "image {} ({}) references camera {}, which is not in the cameras file",
                    image.id, image.name, image.camera_id
                ),
            });
        }
        Ok(Self {
            cameras,
            images,
            points3d,
        })
    }
}

/// Checks a camera's parameters; the message says what is wrong.
pub(crate) fn check_camera(camera: &Camera) -> Result<(), String> {
    let expected = camera.model.num_params();
    if camera.params.len() != expected {
        return Err(format!(
            "camera {}: model {} takes {expected} parameters, found {}",
            camera.id,
            camera.model,
            camera.params.len()
        ));
    }
    if let Some(i) = camera.params.iter().position(|p| !p.is_finite()) {
        return Err(format!(
            "camera {}: parameter {i} is {}",
            camera.id, camera.params[i]
        ));
    }
    if camera.width == 0 || camera.height == 0 {
        return Err(format!(
            "camera {}: image size {}x{} is empty",
            camera.id, camera.width, camera.height
        ));
    }
    Ok(())
}

/// Checks an image's pose.
pub(crate) fn check_image_pose(id: u32, qvec: &[f64; 4], tvec: &[f64; 3]) -> Result<(), String> {
    unit_quaternion_from_colmap(qvec[0], qvec[1], qvec[2], qvec[3])
        .map_err(|e| format!("image {id}: {e}"))?;
    if tvec.iter().any(|t| !t.is_finite()) {
        return Err(format!("image {id}: translation {tvec:?} is not finite"));
    }
    Ok(())
}

/// Checks a 3-D point's numbers.
pub(crate) fn check_point3d(p: &Point3D) -> Result<(), String> {
    if p.xyz.iter().any(|v| !v.is_finite()) || !p.error.is_finite() {
        return Err(format!(
            "point {}: position {:?} or error {} is not finite",
            p.id, p.xyz, p.error
        ));
    }
    Ok(())
}
