//! COLMAP's binary model format (little-endian, the layout of COLMAP 3.8's
//! `src/base/reconstruction.cc`):
//!
//! - `cameras.bin`: `u64` count; per camera `u32` id, `i32` model id, `u64` width, `u64`
//!   height, `f64` params.
//! - `images.bin`: `u64` count; per image `u32` id, `f64` qw qx qy qz, `f64` tx ty tz, `u32`
//!   camera id, NUL-terminated name, `u64` point count, per point `f64` x, `f64` y, `u64`
//!   point3D id (`u64::MAX` for none).
//! - `points3D.bin`: `u64` count; per point `u64` id, `f64` x y z, `u8` r g b, `f64` error,
//!   `u64` track length, per element `u32` image id, `u32` point2D index.
//!
//! Every count is checked against the bytes left in the file before anything is allocated.

use std::collections::BTreeMap;
use std::path::Path;

use super::{
    Camera, CameraModel, Image, Point2D, Point3D, TrackElement, check_camera, check_image_pose,
    check_point3d,
};
use crate::ColmapError;
use crate::io::write_atomically;

/// A cursor over a file's bytes that names the file and offset in its errors.
struct Reader<'a> {
    path: &'a Path,
    data: &'a [u8],
    pos: usize,
}

impl<'a> Reader<'a> {
    fn error(&self, offset: usize, message: impl Into<String>) -> ColmapError {
        ColmapError::Binary {
            path: self.path.to_path_buf(),
            offset: offset as u64,
            message: message.into(),
        }
    }

    fn take<const N: usize>(&mut self, what: &str) -> Result<[u8; N], ColmapError> {
        let end = self.pos + N;
        let bytes = self.data.get(self.pos..end).ok_or_else(|| {
            self.error(
                self.pos,
                format!(
                    "file ends inside {what} ({} of {N} bytes left): truncated",
                    self.data.len() - self.pos
                ),
            )
        })?;
        self.pos = end;
        let mut out = [0; N];
        out.copy_from_slice(bytes);
        Ok(out)
    }

    fn u8(&mut self, what: &str) -> Result<u8, ColmapError> {
        Ok(self.take::<1>(what)?[0])
    }
    fn u32(&mut self, what: &str) -> Result<u32, ColmapError> {
        Ok(u32::from_le_bytes(self.take(what)?))
    }
    fn i32(&mut self, what: &str) -> Result<i32, ColmapError> {
        Ok(i32::from_le_bytes(self.take(what)?))
    }
    fn u64(&mut self, what: &str) -> Result<u64, ColmapError> {
        Ok(u64::from_le_bytes(self.take(what)?))
    }
    fn f64(&mut self, what: &str) -> Result<f64, ColmapError> {
        Ok(f64::from_le_bytes(self.take(what)?))
    }
    fn f64s<const N: usize>(&mut self, what: &str) -> Result<[f64; N], ColmapError> {
        let mut out = [0.0; N];
        for v in &mut out {
            *v = self.f64(what)?;
        }
        Ok(out)
    }

    /// A count of items of at least `min_item_bytes` each, checked against what is left.
    fn count(&mut self, what: &str, min_item_bytes: usize) -> Result<usize, ColmapError> {
        let at = self.pos;
        let n = self.u64(what)?;
        let left = self.data.len() - self.pos;
        let fits = usize::try_from(n)
            .ok()
            .and_then(|n| n.checked_mul(min_item_bytes))
            .is_some_and(|need| need <= left);
        if !fits {
            return Err(self.error(
                at,
                format!("{what} is {n}, but {left} bytes left can hold at most {} (of at least {min_item_bytes} bytes each)", left / min_item_bytes.max(1)),
            ));
        }
        Ok(n as usize)
    }

    fn name(&mut self) -> Result<String, ColmapError> {
        let at = self.pos;
        let rest = &self.data[self.pos..];
        let len = rest
            .iter()
            .position(|&b| b == 0)
            .ok_or_else(|| self.error(at, "image name has no terminating NUL byte: truncated"))?;
        let name = std::str::from_utf8(&rest[..len])
            .map_err(|e| self.error(at, format!("image name is not UTF-8: {e}")))?
            .to_owned();
        self.pos += len + 1;
        Ok(name)
    }

    fn finish(&self) -> Result<(), ColmapError> {
        if self.pos != self.data.len() {
            return Err(self.error(
                self.pos,
                format!(
                    "{} unexpected bytes after the last record",
                    self.data.len() - self.pos
                ),
            ));
        }
        Ok(())
    }
}

fn read_file(path: &Path) -> Result<Vec<u8>, ColmapError> {
    std::fs::read(path).map_err(|e| ColmapError::io(path, e))
}

/// Reads `cameras.bin`.
///
/// # Errors
/// [`ColmapError::Binary`] naming the offset: truncation, a count the file cannot hold, an
/// unknown model id, a non-finite parameter, a duplicate id, trailing bytes.
pub fn read_cameras_binary(path: &Path) -> Result<BTreeMap<u32, Camera>, ColmapError> {
    parse_cameras_binary(&read_file(path)?, path)
}

/// Parses the bytes of a `cameras.bin` file with the checks of [`read_cameras_binary`]; `path` only
/// names the source in errors.
///
/// # Errors
/// As [`read_cameras_binary`].
pub fn parse_cameras_binary(
    data: &[u8],
    path: &Path,
) -> Result<BTreeMap<u32, Camera>, ColmapError> {
    let mut r = Reader { path, data, pos: 0 };
    // The smallest camera (SIMPLE_PINHOLE): 4 + 4 + 8 + 8 + 3 * 8 bytes.
    let n = r.count("number of cameras", 48)?;
    let mut cameras = BTreeMap::new();
    for _ in 0..n {
        let at = r.pos;
        let id = r.u32("camera id")?;
        let model_at = r.pos;
        let model_id = r.i32("camera model id")?;
        let model = CameraModel::from_id(model_id).ok_or_else(|| {
            r.error(
                model_at,
                format!("camera {id}: unknown camera model id {model_id}"),
            )
        })?;
        let width = r.u64("camera width")?;
        let height = r.u64("camera height")?;
        let params = (0..model.num_params())
            .map(|_| r.f64("camera parameters"))
            .collect::<Result<Vec<_>, _>>()?;
        let camera = Camera {
            id,
            model,
            width,
            height,
            params,
        };
        check_camera(&camera).map_err(|m| r.error(at, m))?;
        if cameras.insert(id, camera).is_some() {
            return Err(r.error(at, format!("duplicate camera id {id}")));
        }
    }
    r.finish()?;
    Ok(cameras)
}

/// Reads `images.bin`.
///
/// # Errors
/// [`ColmapError::Binary`] naming the offset: truncation, a count the file cannot hold, a
/// zero or non-finite quaternion, a non-finite translation, a name without NUL, a duplicate
/// id, trailing bytes.
pub fn read_images_binary(path: &Path) -> Result<BTreeMap<u32, Image>, ColmapError> {
    parse_images_binary(&read_file(path)?, path)
}

/// Parses the bytes of a `images.bin` file with the checks of [`read_images_binary`]; `path` only
/// names the source in errors.
///
/// # Errors
/// As [`read_images_binary`].
pub fn parse_images_binary(data: &[u8], path: &Path) -> Result<BTreeMap<u32, Image>, ColmapError> {
    let mut r = Reader { path, data, pos: 0 };
    // The smallest image: 4 + 7 * 8 + 4 + 1 (empty name) + 8 bytes.
    let n = r.count("number of images", 73)?;
    let mut images = BTreeMap::new();
    for _ in 0..n {
        let at = r.pos;
        let id = r.u32("image id")?;
        let qvec = r.f64s::<4>("image quaternion")?;
        let tvec = r.f64s::<3>("image translation")?;
        check_image_pose(id, &qvec, &tvec).map_err(|m| r.error(at, m))?;
        let camera_id = r.u32("image camera id")?;
        let name = r.name()?;
        let count = r.count("number of 2-D points", 24)?;
        let mut points2d = Vec::with_capacity(count);
        for _ in 0..count {
            let x = r.f64("2-D point x")?;
            let y = r.f64("2-D point y")?;
            let p3 = r.u64("2-D point's 3-D point id")?;
            points2d.push(Point2D {
                x,
                y,
                point3d_id: (p3 != u64::MAX).then_some(p3),
            });
        }
        let image = Image {
            id,
            qvec,
            tvec,
            camera_id,
            name,
            points2d,
        };
        if images.insert(id, image).is_some() {
            return Err(r.error(at, format!("duplicate image id {id}")));
        }
    }
    r.finish()?;
    Ok(images)
}

/// Reads `points3D.bin`.
///
/// # Errors
/// [`ColmapError::Binary`] naming the offset: truncation, a count the file cannot hold, a
/// non-finite number, a duplicate id, trailing bytes.
pub fn read_points3d_binary(path: &Path) -> Result<BTreeMap<u64, Point3D>, ColmapError> {
    parse_points3d_binary(&read_file(path)?, path)
}

/// Parses the bytes of a `points3D.bin` file with the checks of [`read_points3d_binary`]; `path`
/// only names the source in errors.
///
/// # Errors
/// As [`read_points3d_binary`].
pub fn parse_points3d_binary(
    data: &[u8],
    path: &Path,
) -> Result<BTreeMap<u64, Point3D>, ColmapError> {
    let mut r = Reader { path, data, pos: 0 };
    // The smallest point: 8 + 3 * 8 + 3 + 8 + 8 bytes.
    let n = r.count("number of 3-D points", 51)?;
    let mut points = BTreeMap::new();
    for _ in 0..n {
        let at = r.pos;
        let id = r.u64("3-D point id")?;
        let xyz = r.f64s::<3>("3-D point position")?;
        let rgb = [r.u8("colour")?, r.u8("colour")?, r.u8("colour")?];
        let error = r.f64("reprojection error")?;
        let len = r.count("track length", 8)?;
        let mut track = Vec::with_capacity(len);
        for _ in 0..len {
            track.push(TrackElement {
                image_id: r.u32("track image id")?,
                point2d_idx: r.u32("track 2-D point index")?,
            });
        }
        let point = Point3D {
            id,
            xyz,
            rgb,
            error,
            track,
        };
        check_point3d(&point).map_err(|m| r.error(at, m))?;
        if points.insert(id, point).is_some() {
            return Err(r.error(at, format!("duplicate 3-D point id {id}")));
        }
    }
    r.finish()?;
    Ok(points)
}

fn put_u64(out: &mut Vec<u8>, v: u64) {
    out.extend_from_slice(&v.to_le_bytes());
}
fn put_f64s(out: &mut Vec<u8>, vs: &[f64]) {
    for v in vs {
        out.extend_from_slice(&v.to_le_bytes());
    }
}

/// Writes `cameras.bin`.
///
/// # Errors
/// [`ColmapError::Io`] naming the file.
pub fn write_cameras_binary(
    path: &Path,
    cameras: &BTreeMap<u32, Camera>,
) -> Result<(), ColmapError> {
    let mut out = Vec::new();
    put_u64(&mut out, cameras.len() as u64);
    for c in cameras.values() {
        out.extend_from_slice(&c.id.to_le_bytes());
        out.extend_from_slice(&c.model.id().to_le_bytes());
        put_u64(&mut out, c.width);
        put_u64(&mut out, c.height);
        put_f64s(&mut out, &c.params);
    }
    write_atomically(path, &out)
}

/// Writes `images.bin`.
///
/// # Errors
/// [`ColmapError::Io`] naming the file.
pub fn write_images_binary(path: &Path, images: &BTreeMap<u32, Image>) -> Result<(), ColmapError> {
    let mut out = Vec::new();
    put_u64(&mut out, images.len() as u64);
    for i in images.values() {
        out.extend_from_slice(&i.id.to_le_bytes());
        put_f64s(&mut out, &i.qvec);
        put_f64s(&mut out, &i.tvec);
        out.extend_from_slice(&i.camera_id.to_le_bytes());
        out.extend_from_slice(i.name.as_bytes());
        out.push(0);
        put_u64(&mut out, i.points2d.len() as u64);
        for p in &i.points2d {
            put_f64s(&mut out, &[p.x, p.y]);
            put_u64(&mut out, p.point3d_id.unwrap_or(u64::MAX));
        }
    }
    write_atomically(path, &out)
}

/// Writes `points3D.bin`.
///
/// # Errors
/// [`ColmapError::Io`] naming the file.
pub fn write_points3d_binary(
    path: &Path,
    points: &BTreeMap<u64, Point3D>,
) -> Result<(), ColmapError> {
    let mut out = Vec::new();
    put_u64(&mut out, points.len() as u64);
    for p in points.values() {
        put_u64(&mut out, p.id);
        put_f64s(&mut out, &p.xyz);
        out.extend_from_slice(&p.rgb);
        put_f64s(&mut out, &[p.error]);
        put_u64(&mut out, p.track.len() as u64);
        for t in &p.track {
            out.extend_from_slice(&t.image_id.to_le_bytes());
            out.extend_from_slice(&t.point2d_idx.to_le_bytes());
        }
    }
    write_atomically(path, &out)
}
