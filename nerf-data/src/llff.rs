//! LLFF scenes: `poses_bounds.npy` and the images beside it.

use std::path::{Path, PathBuf};

use nerf_colmap::ColmapError;
use nerf_pose::nalgebra::{Matrix3, UnitQuaternion, Vector3};
use nerf_pose::{CameraToWorld, DEFAULT_RIGID_TOLERANCE, Intrinsics};

use crate::images::decode_with_holdout;
use crate::npz::npy_error;
use crate::{Dataset, LoadOptions, View};

/// An LLFF scene: `poses_bounds.npy` (`N x 17`: a 3x5 `[R | t | hwf]` per view with columns
/// `[down, right, back]`, then near and far) and the images in `images_8`, `images_4` or
/// `images` (the smallest present; sorted by name). Rotations are converted to OpenGL
/// `[right, up, back]`; the focal is rescaled to the images' width.
///
/// # Errors
/// A wrong array shape, a count that differs from the images, bad poses or images.
pub fn load_llff(dir: &Path, options: &LoadOptions<'_>) -> Result<Dataset, ColmapError> {
    let path = dir.join("poses_bounds.npy");
    let bytes = std::fs::read(&path).map_err(|e| ColmapError::io(&path, e))?;
    let poses = parse_poses_bounds(&bytes, &path)?;
    let n = poses.len();
    let folder = ["images_8", "images_4", "images"]
        .iter()
        .map(|f| dir.join(f))
        .find(|p| p.is_dir())
        .ok_or_else(|| ColmapError::Model {
            path: dir.into(),
            message: "no images_8, images_4 or images folder".into(),
        })?;
    let mut files: Vec<PathBuf> = std::fs::read_dir(&folder)
        .map_err(|e| ColmapError::io(&folder, e))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| {
            matches!(
                p.extension()
                    .and_then(|e| e.to_str())
                    .map(str::to_ascii_lowercase)
                    .as_deref(),
                Some("png" | "jpg" | "jpeg")
            )
        })
        .collect();
    files.sort();
    if files.len() != n {
        return Err(ColmapError::Model {
            path: folder,
            message: format!("{} images but poses_bounds.npy has {n} poses", files.len()),
        });
    }
    let mut views = Vec::with_capacity(n);
    for (pose, file) in poses.into_iter().zip(files) {
        let (w, h) =
            image::image_dimensions(&file).map_err(|e| npy_error(&file, "image size", e))?;
        let s = f64::from(w) / pose.width;
        if ((f64::from(h) / pose.height) - s).abs() > 0.01 {
            return Err(npy_error(
                &file,
                "image size",
                format!(
                    "{w}x{h} is not a scaled copy of {}x{}",
                    pose.width, pose.height
                ),
            ));
        }
        let k = Intrinsics::pinhole(
            pose.focal * s,
            pose.focal * s,
            0.5 * f64::from(w),
            0.5 * f64::from(h),
            w,
            h,
        );
        views.push(View {
            path: file,
            c2w: pose.c2w,
            intrinsics: k,
            near: Some(pose.near),
            far: Some(pose.far),
        });
    }
    decode_with_holdout(views, (0.0, 1.0), options)
}

/// One row of an LLFF `poses_bounds.npy`.
#[derive(Debug, Clone, PartialEq)]
pub struct LlffPose {
    /// Camera-to-world, OpenGL axes.
    pub c2w: CameraToWorld,
    /// Height of the images the poses were computed at, pixels.
    pub height: f64,
    /// Width, pixels.
    pub width: f64,
    /// Focal length at that size, pixels.
    pub focal: f64,
    /// Near bound.
    pub near: f64,
    /// Far bound.
    pub far: f64,
}

/// Parses the bytes of an LLFF `poses_bounds.npy` (`N x 17`, f32 or f64): per row a 3x5
/// `[R | t | hwf]` with columns `[down, right, back]`, converted to OpenGL
/// `[right, up, back]`, then near and far. `path` only names the source in errors.
///
/// # Errors
/// [`ColmapError::Model`] naming `path`: not an npy file, a shape other than `N x 17`, no
/// rows, a non-finite value, a rotation that is not one, a size or focal that is not
/// positive, bounds that are not `0 <= near < far`.
pub fn parse_poses_bounds(bytes: &[u8], path: &Path) -> Result<Vec<LlffPose>, ColmapError> {
    let (shape, data) =
        nerf_npy::read_f64(bytes).map_err(|e| npy_error(path, "poses_bounds", e))?;
    let [n, 17] = shape[..] else {
        return Err(npy_error(
            path,
            "poses_bounds",
            format!("shape {shape:?}, expected N x 17"),
        ));
    };
    if n == 0 || usize::try_from(n).ok().and_then(|n| n.checked_mul(17)) != Some(data.len()) {
        return Err(npy_error(
            path,
            "poses_bounds",
            format!("shape {shape:?} holds no poses"),
        ));
    }
    data.chunks_exact(17)
        .enumerate()
        .map(|(i, row)| {
            let bad = |message: String| npy_error(path, &format!("pose {i}"), message);
            if let Some(j) = row.iter().position(|v| !v.is_finite()) {
                return Err(bad(format!("value {j} is {}", row[j])));
            }
            let m = |r: usize, c: usize| row[r * 5 + c];
            // [down, right, back] -> [right, up, back].
            let r = Matrix3::from_fn(|rr, c| match c {
                0 => m(rr, 1),
                1 => -m(rr, 0),
                _ => m(rr, 2),
            });
            let rotation = nerf_pose::rotation_from_matrix(&r, DEFAULT_RIGID_TOLERANCE)
                .or_else(|_| nerf_pose::nearest_rotation(&r))
                .map_err(|e| bad(e.to_string()))?;
            let c2w = CameraToWorld::from_parts(
                UnitQuaternion::from(rotation),
                Vector3::new(m(0, 3), m(1, 3), m(2, 3)),
            );
            let (height, width, focal) = (m(0, 4), m(1, 4), m(2, 4));
            if !(height >= 1.0 && width >= 1.0 && focal > 0.0) {
                return Err(bad(format!(
                    "height {height}, width {width} and focal {focal} must be positive"
                )));
            }
            let (near, far) = (row[15], row[16]);
            if !(near >= 0.0 && far > near) {
                return Err(bad(format!(
                    "bounds near {near}, far {far}: need 0 <= near < far"
                )));
            }
            Ok(LlffPose {
                c2w,
                height,
                width,
                focal,
                near,
                far,
            })
        })
        .collect()
}
