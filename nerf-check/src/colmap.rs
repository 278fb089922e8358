//! What a COLMAP model says about its images: which files it did not register, cameras no
//! image uses, reprojection error and tracks per image, and whether the residuals of
//! undistorted (pinhole) cameras grow with the radius the way leftover lens distortion does.

use std::collections::{BTreeMap, BTreeSet};
use std::path::Path;

use nerf_colmap::{Reconstruction, intrinsics_from_colmap};
use nerf_pose::nalgebra::Point3;

/// One image's agreement with the sparse points.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Reprojection {
    /// Mean distance between observed and projected points, pixels.
    pub mean: f64,
    /// Largest.
    pub max: f64,
    /// Observations with a 3-D point.
    pub points: usize,
    /// Mean track length of those points (how many images see each).
    pub mean_track: f64,
}

/// Image files in `images_dir` (its tree, `.jpg`/`.jpeg`/`.png`) that the model does not
/// register, as paths relative to it, sorted.
pub fn unregistered(rec: &Reconstruction, images_dir: &Path) -> Vec<String> {
    let known: BTreeSet<&str> = rec.images.values().map(|i| i.name.as_str()).collect();
    let mut out = Vec::new();
    let mut stack = vec![images_dir.to_path_buf()];
    while let Some(dir) = stack.pop() {
        let Ok(entries) = std::fs::read_dir(&dir) else {
            continue;
        };
        for e in entries.flatten() {
            let p = e.path();
            if p.is_dir() {
                stack.push(p);
                continue;
            }
            let image = p
                .extension()
                .and_then(|x| x.to_str())
                .is_some_and(|x| matches!(x.to_ascii_lowercase().as_str(), "jpg" | "jpeg" | "png"));
            let Ok(rel) = p.strip_prefix(images_dir) else {
                continue;
            };
            let rel = rel.to_string_lossy().replace('\\', "/");
            if image && !known.contains(rel.as_str()) {
                out.push(rel);
            }
        }
    }
    out.sort();
    out
}

/// Cameras no image uses.
pub fn unused_cameras(rec: &Reconstruction) -> Vec<u32> {
    let used: BTreeSet<u32> = rec.images.values().map(|i| i.camera_id).collect();
    rec.cameras
        .keys()
        .copied()
        .filter(|c| !used.contains(c))
        .collect()
}

/// Per image name: its reprojection error over the observations with a 3-D point; and the
/// leftover-distortion fit over the images whose camera has no distortion (`None` when there
/// are none or too few observations).
pub fn reprojection(
    rec: &Reconstruction,
    source: &Path,
) -> (BTreeMap<String, Reprojection>, Option<RadialFit>) {
    let mut out = BTreeMap::new();
    let mut radial = RadialAccumulator::default();
    for image in rec.images.values() {
        let (Some(camera), Ok(w2c)) = (rec.cameras.get(&image.camera_id), image.world_to_camera())
        else {
            continue;
        };
        let Ok(k) = intrinsics_from_colmap(camera, source) else {
            continue;
        };
        let half_diagonal = 0.5 * f64::from(k.width).hypot(f64::from(k.height));
        let (mut sum, mut max, mut n, mut tracks) = (0.0, 0.0f64, 0usize, 0usize);
        for p in &image.points2d {
            let Some(point) = p.point3d_id.and_then(|id| rec.points3d.get(&id)) else {
                continue;
            };
            let q = w2c.world_to_camera(&Point3::from(point.xyz));
            if q.z <= 0.0 {
                continue;
            }
            let (xd, yd) = k.distort(q.x / q.z, q.y / q.z);
            let (u, v) = (k.fx * xd + k.cx, k.fy * yd + k.cy);
            let e = (p.x - u).hypot(p.y - v);
            if !e.is_finite() {
                continue;
            }
            sum += e;
            max = max.max(e);
            n += 1;
            tracks += point.track.len();
            if !k.is_distorted() {
                // The residual along the radius from the principal point, against the radius.
                let (dx, dy) = (u - k.cx, v - k.cy);
                let r = dx.hypot(dy);
                if r > 1e-9 {
                    radial.add(r / half_diagonal, ((p.x - u) * dx + (p.y - v) * dy) / r);
                }
            }
        }
        if n > 0 {
            out.insert(
                image.name.clone(),
                Reprojection {
                    mean: sum / n as f64,
                    max,
                    points: n,
                    mean_track: tracks as f64 / n as f64,
                },
            );
        }
    }
    (out, radial.fit())
}

/// The radial residuals of undistorted cameras fitted as `e = a r^3` (`r` from the principal
/// point over the half diagonal), the shape of a first radial distortion term.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RadialFit {
    /// `a`: the radial residual at the image corners, pixels.
    pub corner_px: f64,
    /// The share of the radial residuals' variance the fit explains.
    pub explained: f64,
    /// Observations fitted.
    pub points: usize,
}

#[derive(Debug, Default)]
struct RadialAccumulator {
    r6: f64,
    r3e: f64,
    ee: f64,
    n: usize,
}

impl RadialAccumulator {
    fn add(&mut self, r: f64, e: f64) {
        let r3 = r * r * r;
        self.r6 += r3 * r3;
        self.r3e += r3 * e;
        self.ee += e * e;
        self.n += 1;
    }

    fn fit(&self) -> Option<RadialFit> {
        if self.n < 100 || self.r6 <= 0.0 || self.ee <= 0.0 {
            return None;
        }
        let a = self.r3e / self.r6;
        Some(RadialFit {
            corner_px: a,
            explained: (a * self.r3e / self.ee).clamp(0.0, 1.0),
            points: self.n,
        })
    }
}

/// Per image name: its exposure in stops against the other images, measured on the same
/// scene points (content does not count): every observation of a 3-D point against the
/// median linear luminance of the point's observations in the *other* images, and per image
/// the median over its observations of `log2(observed / others)`. `image_of(name)` gives the
/// image as loaded and the factor from COLMAP's pixels to it; points seen by fewer than two
/// other images, or darker than 1% there, are left out.
pub fn point_exposure<'a>(
    rec: &Reconstruction,
    image_of: impl Fn(&str) -> Option<(&'a ndarray::Array3<f32>, f64)>,
) -> BTreeMap<String, f64> {
    let lum = |img: &ndarray::Array3<f32>, x: f64, y: f64| -> Option<f64> {
        let (h, w, _) = img.dim();
        let (xi, yi) = (x.floor(), y.floor());
        if !(xi >= 0.0 && yi >= 0.0 && (xi as usize) < w && (yi as usize) < h) {
            return None;
        }
        let (xi, yi) = (xi as usize, yi as usize);
        let c = |k: usize| crate::images::srgb_to_linear(img[[yi, xi, k]]);
        Some(0.2126 * c(0) + 0.7152 * c(1) + 0.0722 * c(2))
    };
    // Observed luminance per point: (image id, luminance).
    let mut by_point: BTreeMap<u64, Vec<(u32, f64)>> = BTreeMap::new();
    for image in rec.images.values() {
        let Some((img, scale)) = image_of(&image.name) else {
            continue;
        };
        for p in &image.points2d {
            if let (Some(id), Some(l)) = (p.point3d_id, lum(img, p.x * scale, p.y * scale)) {
                by_point.entry(id).or_default().push((image.id, l));
            }
        }
    }
    let mut by_image: BTreeMap<u32, Vec<f64>> = BTreeMap::new();
    for observations in by_point.values() {
        for &(image, l) in observations {
            let others: Vec<f64> = observations
                .iter()
                .filter(|o| o.0 != image)
                .map(|o| o.1)
                .collect();
            let reference = crate::layout::median_of(&others);
            if others.len() >= 2 && reference > 0.01 {
                by_image
                    .entry(image)
                    .or_default()
                    .push((l.max(1e-4) / reference).log2());
            }
        }
    }
    by_image
        .into_iter()
        .filter(|(_, v)| v.len() >= 20)
        .filter_map(|(id, v)| {
            Some((
                rec.images.get(&id)?.name.clone(),
                crate::layout::median_of(&v),
            ))
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use nerf_colmap::{Camera, CameraModel, Image, Point2D, Point3D, TrackElement};

    /// Three pinhole cameras looking at a cloud of points, whose observations were made with
    /// a lens of radial distortion `k1` the model does not know of.
    fn model(k1: f64) -> Reconstruction {
        let (w, h, f) = (800.0, 600.0, 700.0);
        let mut rec = Reconstruction::default();
        let mut state = 12345u64;
        let mut random = || {
            state = state
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (state >> 11) as f64 / (1u64 << 53) as f64
        };
        let points: Vec<[f64; 3]> = (0..400)
            .map(|_| {
                [
                    4.0 * random() - 2.0,
                    3.0 * random() - 1.5,
                    2.0 * random() - 1.0,
                ]
            })
            .collect();
        for c in 0..3u32 {
            rec.cameras.insert(
                c + 1,
                Camera {
                    id: c + 1,
                    model: CameraModel::Pinhole,
                    width: w as u64,
                    height: h as u64,
                    params: vec![f, f, w / 2.0, h / 2.0],
                },
            );
            // Cameras 6 units back along z, shifted sideways; identity rotation.
            let t = [0.3 * f64::from(c) - 0.3, 0.0, 6.0];
            let mut points2d = Vec::new();
            for (i, p) in points.iter().enumerate() {
                let (x, y) = ((p[0] + t[0]) / (p[2] + t[2]), (p[1] + t[1]) / (p[2] + t[2]));
                let r2 = x * x + y * y;
                let (xd, yd) = (x * (1.0 + k1 * r2), y * (1.0 + k1 * r2));
                points2d.push(Point2D {
                    x: f * xd + w / 2.0,
                    y: f * yd + h / 2.0,
                    point3d_id: Some(i as u64),
                });
            }
            rec.images.insert(
                c + 1,
                Image {
                    id: c + 1,
                    qvec: [1.0, 0.0, 0.0, 0.0],
                    tvec: t,
                    camera_id: c + 1,
                    name: format!("{c}.jpg"),
                    points2d,
                },
            );
        }
        for (i, p) in points.iter().enumerate() {
            let track = (1..=3)
                .map(|image_id| TrackElement {
                    image_id,
                    point2d_idx: i as u32,
                })
                .collect();
            rec.points3d.insert(
                i as u64,
                Point3D {
                    id: i as u64,
                    xyz: *p,
                    rgb: [0; 3],
                    error: 0.0,
                    track,
                },
            );
        }
        rec
    }

    #[test]
    fn leftover_distortion_shows_in_the_radial_residuals() {
        let source = Path::new("synthetic");
        let (clean, fit) = reprojection(&model(0.0), source);
        assert!(clean.values().all(|r| r.mean < 1e-6), "{clean:?}");
        // Nothing to fit: no residual at all (or a negligible one).
        assert!(fit.is_none_or(|f| f.corner_px.abs() < 1e-6), "{fit:?}");
        let (bent, fit) = reprojection(&model(-0.15), source);
        let fit = fit.unwrap();
        // Barrel distortion pulls observations inward: a negative radial residual, large
        // at the corners, and nearly all of the radial residual.
        assert!(fit.corner_px < -5.0 && fit.explained > 0.9, "{fit:?}");
        assert!(bent.values().all(|r| r.mean > 1.0), "{bent:?}");
    }
}
