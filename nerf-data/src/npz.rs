//! The tiny NeRF's npz (`images`, `poses`, `focal`), read and written.

use std::path::Path;

use ndarray::Array3;
use nerf_colmap::ColmapError;
use nerf_pose::nalgebra::Matrix4;
use nerf_pose::{CameraToWorld, DEFAULT_RIGID_TOLERANCE, Intrinsics};

use crate::images::{downscale_image, finish};
use crate::splits::holdout_splits;
use crate::{Dataset, LoadOptions, View};

pub(crate) fn npy_error(path: &Path, what: &str, e: impl std::fmt::Display) -> ColmapError {
    ColmapError::Model {
        path: path.into(),
        message: format!("{what}: {e}"),
    }
}

/// The tiny NeRF npz: `images` (`N x H x W x 3`, f32 in `[0, 1]`), `poses` (`N x 4 x 4`
/// camera-to-world) and `focal` (a scalar); every 8th view held out as `test`.
///
/// # Errors
/// A missing array, wrong shapes, or poses that are not rigid.
pub fn load_npz(path: &Path, options: &LoadOptions<'_>) -> Result<Dataset, ColmapError> {
    let bytes = std::fs::read(path).map_err(|e| ColmapError::io(path, e))?;
    load_npz_bytes(&bytes, path, options)
}

/// [`load_npz`] from the file's bytes; `path` only names the source in errors.
///
/// # Errors
/// As [`load_npz`].
pub fn load_npz_bytes(
    bytes: &[u8],
    path: &Path,
    options: &LoadOptions<'_>,
) -> Result<Dataset, ColmapError> {
    let mut npz = nerf_npy::Npz::new(bytes).map_err(|e| npy_error(path, "archive", e))?;
    let mut get = |name: &str| -> Result<(Vec<u64>, Vec<f64>), ColmapError> {
        let entry = npz
            .entry(name)
            .map_err(|e| npy_error(path, name, e))?
            .ok_or_else(|| npy_error(path, name, "array missing (need images, poses, focal)"))?;
        nerf_npy::read_f64(&entry).map_err(|e| npy_error(path, name, e))
    };
    let (ishape, pixels) = get("images")?;
    let (pshape, poses) = get("poses")?;
    let (_, focal) = get("focal")?;
    let [n, h, w, 3] = ishape[..] else {
        return Err(npy_error(
            path,
            "images",
            format!("shape {ishape:?}, expected N x H x W x 3"),
        ));
    };
    if pshape[..] != [n, 4, 4] && pshape[..] != [n, 3, 4] {
        return Err(npy_error(
            path,
            "poses",
            format!("shape {pshape:?}, expected {n} x 4 x 4"),
        ));
    }
    let focal = *focal
        .first()
        .ok_or_else(|| npy_error(path, "focal", "empty"))?;
    if !focal.is_finite() || focal <= 0.0 {
        return Err(npy_error(
            path,
            "focal",
            format!("{focal} is not a positive number"),
        ));
    }
    let count = |shape: &[u64]| {
        shape
            .iter()
            .try_fold(1usize, |acc, &d| acc.checked_mul(usize::try_from(d).ok()?))
    };
    if count(&ishape) != Some(pixels.len()) || count(&pshape) != Some(poses.len()) {
        return Err(npy_error(path, "images", "array sizes overflow"));
    }
    if n == 0 || h == 0 || w == 0 {
        return Err(npy_error(
            path,
            "images",
            format!("shape {ishape:?} holds no pixels"),
        ));
    }
    let (n, h, w) = (n as usize, h as usize, w as usize);
    let (Ok(w32), Ok(h32)) = (u32::try_from(w), u32::try_from(h)) else {
        return Err(npy_error(path, "images", format!("{w}x{h} is too large")));
    };
    if let Some(bad) = pixels.iter().position(|p| !p.is_finite()) {
        return Err(npy_error(
            path,
            "images",
            format!("value {} at index {bad} is not finite", pixels[bad]),
        ));
    }
    let rows = pshape[1] as usize;
    let mut views = Vec::with_capacity(n);
    let mut images = Vec::with_capacity(n);
    let factor = options.downscale.max(1);
    for i in 0..n {
        let m = Matrix4::from_fn(|r, c| {
            if r < rows {
                poses[i * rows * 4 + r * 4 + c]
            } else if c == 3 {
                1.0
            } else {
                0.0
            }
        });
        let c2w = CameraToWorld::from_matrix_reorthonormalized(&m, DEFAULT_RIGID_TOLERANCE)
            .map_err(|e| npy_error(path, &format!("poses[{i}]"), e))?;
        let img = Array3::from_shape_fn((h, w, 3), |(y, x, c)| {
            pixels[((i * h + y) * w + x) * 3 + c] as f32
        });
        images.push((downscale_image(&img.view(), factor as usize), None));
        let k = Intrinsics::pinhole(focal, focal, 0.5 * w as f64, 0.5 * h as f64, w32, h32);
        views.push(View {
            path: path.into(),
            c2w,
            intrinsics: k.downscaled(factor),
            near: None,
            far: None,
        });
        if let Some(progress) = options.progress {
            progress(i + 1, n);
        }
    }
    Ok(finish(
        views,
        images,
        holdout_splits(n),
        (2.0, 6.0),
        options.background,
    ))
}

impl Dataset {
    /// Writes the tiny NeRF npz (the original authors' `tiny_nerf_data.npz` layout): `images`
    /// (`N x H x W x 3` float32), `poses` (`N x 4 x 4` float32 camera-to-world) and `focal` (a
    /// float32 scalar), which `numpy.load` reads as such. Written atomically.
    ///
    /// The focal written is the mean of every view's `fx` and `fy`; returned with the largest
    /// relative deviation from it.
    ///
    /// # Errors
    /// [`ColmapError::Model`] when a view has lens distortion, the images differ in size or a
    /// focal length deviates from the mean by more than 1% (the format has one of each),
    /// [`ColmapError::Io`] when writing fails.
    pub fn write_npz(&self, path: &Path) -> Result<(f64, f64), ColmapError> {
        use npyz::WriterBuilder;
        let fail = |message: String| ColmapError::Model {
            path: path.into(),
            message,
        };
        let Some(first_image) = self.images.first() else {
            return Err(fail("no views to write".into()));
        };
        if self.views.iter().any(|v| v.intrinsics.is_distorted()) {
            return Err(fail(
                "the npz format has no distortion coefficients; undistort the images with `colmap image_undistorter` or use --format json".into(),
            ));
        }
        let (h, w, _) = first_image.dim();
        if self.images.iter().any(|i| i.dim() != (h, w, 3)) {
            return Err(fail(
                "images differ in size; the npz format holds one size".into(),
            ));
        }
        // One focal for all: the mean of fx and fy over the views, which must agree within 1%
        // (COLMAP's PINHOLE fx and fy differ slightly even for square pixels).
        let focals: Vec<f64> = self
            .views
            .iter()
            .flat_map(|v| [v.intrinsics.fx, v.intrinsics.fy])
            .collect();
        let focal = focals.iter().sum::<f64>() / focals.len() as f64;
        let spread = focals
            .iter()
            .map(|f| (f / focal - 1.0).abs())
            .fold(0.0, f64::max);
        if spread > 0.01 {
            return Err(fail(format!(
                "focal lengths differ by up to {:.2}% from their mean {focal:.3}; the npz format holds one focal",
                100.0 * spread
            )));
        }
        let n = self.views.len() as u64;
        let io = |e: std::io::Error| ColmapError::io(path, e);
        let mut w_npz = npyz::npz::NpzWriter::new(std::io::Cursor::new(Vec::new()));
        let opts = npyz::zip::write::FileOptions::default();
        let mut a = w_npz
            .array::<f32>("images", opts)
            .map_err(io)?
            .default_dtype()
            .shape(&[n, h as u64, w as u64, 3])
            .begin_nd()
            .map_err(io)?;
        for img in &self.images {
            a.extend(img.iter().copied()).map_err(io)?;
        }
        a.finish().map_err(io)?;
        let mut a = w_npz
            .array::<f32>("poses", opts)
            .map_err(io)?
            .default_dtype()
            .shape(&[n, 4, 4])
            .begin_nd()
            .map_err(io)?;
        for v in &self.views {
            let m = v.c2w.to_matrix();
            a.extend((0..16).map(|i| m[(i / 4, i % 4)] as f32))
                .map_err(io)?;
        }
        a.finish().map_err(io)?;
        let mut a = w_npz
            .array::<f32>("focal", opts)
            .map_err(io)?
            .default_dtype()
            .shape(&[])
            .begin_nd()
            .map_err(io)?;
        a.push(&(focal as f32)).map_err(io)?;
        a.finish().map_err(io)?;
        let bytes = w_npz
            .zip_writer()
            .finish()
            .map_err(|e| io(std::io::Error::other(e)))?
            .into_inner();
        nerf_fs::write_bytes(path, &bytes).map_err(|e| ColmapError::io(path, e))?;
        Ok((focal, spread))
    }
}
