//! Rendered views into the bytes a page shows: RGB, depth or opacity, the training cameras
//! drawn as frustums, JPEG for previews and PNG (lossless) for still frames.

use ndarray::{Array2, Array3};
use nerf_model::Rendered;
use nerf_pose::{CameraToWorld, Intrinsics};

use crate::scene::SceneCamera;

/// What a frame shows.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Mode {
    /// Colour.
    Rgb,
    /// Depth, near bright.
    Depth,
    /// Opacity.
    Opacity,
}

impl Mode {
    /// From the page's name.
    pub fn from_name(name: &str) -> Self {
        match name {
            "depth" => Self::Depth,
            "opacity" => Self::Opacity,
            _ => Self::Rgb,
        }
    }
}

fn grey(values: &Array2<f32>, lo: f32, hi: f32, invert: bool) -> image::RgbImage {
    let (h, w) = values.dim();
    let span = (hi - lo).max(1e-12);
    image::RgbImage::from_fn(w as u32, h as u32, |x, y| {
        let v = values[[y as usize, x as usize]];
        let t = ((v - lo) / span).clamp(0.0, 1.0);
        let t = if invert { 1.0 - t } else { t };
        let g = (t * 255.0).round() as u8;
        image::Rgb([g, g, g])
    })
}

/// The image of `mode` (depth spread between its 2nd and 98th percentile of hit pixels).
pub fn picture(r: &Rendered, mode: Mode) -> image::RgbImage {
    match mode {
        Mode::Rgb => rgb_image(&r.rgb),
        Mode::Opacity => grey(&r.opacity, 0.0, 1.0, false),
        Mode::Depth => {
            let mut hit: Vec<f32> = r
                .depth
                .iter()
                .zip(r.opacity.iter())
                .filter(|(d, o)| **o > 0.5 && d.is_finite())
                .map(|(d, _)| *d)
                .collect();
            hit.sort_by(f32::total_cmp);
            let at = |q: f64| hit.get(((hit.len() as f64 - 1.0) * q) as usize).copied();
            let (lo, hi) = (at(0.02).unwrap_or(0.0), at(0.98).unwrap_or(1.0));
            let mut img = grey(&r.depth, lo, hi, true);
            for (p, o) in img.pixels_mut().zip(r.opacity.iter()) {
                if *o <= 0.5 {
                    *p = image::Rgb([0, 0, 0]);
                }
            }
            img
        }
    }
}

/// An `H x W x 3` image in `[0, 1]` as 8-bit RGB.
pub fn rgb_image(rgb: &Array3<f32>) -> image::RgbImage {
    let (h, w, _) = rgb.dim();
    image::RgbImage::from_fn(w as u32, h as u32, |x, y| {
        image::Rgb(std::array::from_fn(|c| {
            (rgb[[y as usize, x as usize, c]].clamp(0.0, 1.0) * 255.0).round() as u8
        }))
    })
}

/// Where a world point lands in the view (pixels), if in front of the camera.
fn project(
    c2w: &CameraToWorld,
    k: &Intrinsics,
    p: &nerf_pose::nalgebra::Point3<f64>,
) -> Option<(f64, f64)> {
    let local = c2w.rotation().inverse() * (p - c2w.position());
    // OpenGL axes: the camera looks down -z.
    (local.z < -1e-6).then(|| {
        (
            k.cx + k.fx * local.x / -local.z,
            k.cy - k.fy * local.y / -local.z,
        )
    })
}

fn line(img: &mut image::RgbImage, a: (f64, f64), b: (f64, f64), colour: [u8; 3]) {
    let steps = ((b.0 - a.0).abs().max((b.1 - a.1).abs()).ceil() as usize).clamp(1, 4096);
    for i in 0..=steps {
        let t = i as f64 / steps as f64;
        let (x, y) = (a.0 + (b.0 - a.0) * t, a.1 + (b.1 - a.1) * t);
        if x >= 0.0 && y >= 0.0 && (x as u32) < img.width() && (y as u32) < img.height() {
            img.put_pixel(x as u32, y as u32, image::Rgb(colour));
        }
    }
}

/// Draws each training camera as a small frustum (`size`: its depth in scene units).
pub fn draw_frustums(
    img: &mut image::RgbImage,
    view: &CameraToWorld,
    k: &Intrinsics,
    cameras: &[SceneCamera],
    size: f64,
) {
    for cam in cameras {
        let ck = &cam.intrinsics;
        let corner = |u: f64, v: f64| {
            let d =
                nerf_pose::nalgebra::Vector3::new((u - ck.cx) / ck.fx, -(v - ck.cy) / ck.fy, -1.0);
            cam.c2w.position() + cam.c2w.direction_to_world(&d) * size
        };
        let (w, h) = (f64::from(ck.width), f64::from(ck.height));
        let corners = [
            corner(0.0, 0.0),
            corner(w, 0.0),
            corner(w, h),
            corner(0.0, h),
        ];
        let Some(apex) = project(view, k, &cam.c2w.position()) else {
            continue;
        };
        let projected: Vec<Option<(f64, f64)>> =
            corners.iter().map(|c| project(view, k, c)).collect();
        for i in 0..4 {
            if let Some(p) = projected[i] {
                line(img, apex, p, [255, 200, 0]);
                if let Some(q) = projected[(i + 1) % 4] {
                    line(img, p, q, [255, 200, 0]);
                }
            }
        }
    }
}

/// JPEG bytes at quality `q`.
pub fn jpeg(img: &image::RgbImage, q: u8) -> Vec<u8> {
    let mut out = Vec::new();
    let _ = image::codecs::jpeg::JpegEncoder::new_with_quality(&mut out, q).encode_image(img);
    out
}

/// PNG bytes.
pub fn png(img: &image::RgbImage) -> Vec<u8> {
    let mut out = std::io::Cursor::new(Vec::new());
    let _ = img.write_to(&mut out, image::ImageFormat::Png);
    out.into_inner()
}

/// A binary message: the header's length (u32, little-endian), the header (JSON), the image.
pub fn message(header: &serde_json::Value, bytes: &[u8]) -> Vec<u8> {
    let head = header.to_string().into_bytes();
    let mut out = Vec::with_capacity(4 + head.len() + bytes.len());
    out.extend_from_slice(&(head.len() as u32).to_le_bytes());
    out.extend_from_slice(&head);
    out.extend_from_slice(bytes);
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_point_ahead_projects_to_the_centre() {
        let c2w = nerf_pose::pose_spherical(0.0, 0.0, 4.0);
        let k = Intrinsics::pinhole(100.0, 100.0, 50.0, 50.0, 100, 100);
        let (x, y) = project(&c2w, &k, &nerf_pose::nalgebra::Point3::origin()).unwrap();
        assert!((x - 50.0).abs() < 1e-9 && (y - 50.0).abs() < 1e-9);
        let behind = c2w.position() + c2w.direction_to_world(&nerf_pose::nalgebra::Vector3::z());
        assert!(project(&c2w, &k, &behind).is_none());
    }

    #[test]
    fn messages_carry_their_header_length() {
        let m = message(&serde_json::json!({"kind": "still"}), b"PNG");
        let n = u32::from_le_bytes([m[0], m[1], m[2], m[3]]) as usize;
        assert_eq!(&m[4..4 + n], br#"{"kind":"still"}"#);
        assert_eq!(&m[4 + n..], b"PNG");
    }
}
