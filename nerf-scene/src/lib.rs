//! A procedural NeRF scene, ray-traced exactly: a striped sphere, a checkered box turned about
//! the vertical and a ringed cylinder, Lambert-shaded under one fixed light (so colours do not
//! depend on the view), on a transparent (white) background, seen by cameras on a hemisphere
//! of radius 4 around the origin (world `+z` up), as the Blender scenes are.
//!
//! It is the built-in scene of `nerf demo` and the fixture of the end-to-end tests: no
//! download, any resolution, and exact ground truth for any pose ([`render`]).
//!
//! ```
//! let scene = nerf_scene::SceneConfig { width: 16, height: 16, train_views: 4, test_views: 2, ..Default::default() };
//! let data = nerf_scene::dataset(&scene);
//! assert_eq!(data.views.len(), 6);
//! assert_eq!(data.splits["test"], vec![4, 5]);
//! assert_eq!(data.images[0].dim(), (16, 16, 3));
//! ```
#![deny(missing_docs)]

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use ndarray::{Array3, Axis};
use nerf_colmap::{CameraFields, TransformsFrame, TransformsJson};
use nerf_data::{Dataset, View};
use nerf_pose::nalgebra::{Point3, Vector3};
use nerf_pose::{CameraToWorld, Intrinsics, pose_spherical};
use rayon::prelude::*;

/// The scene's horizontal field of view (the lego scene's), radians.
pub const CAMERA_ANGLE_X: f64 = 0.691_111_207;
/// The cameras' distance from the origin.
pub const CAMERA_RADIUS: f64 = 4.0;
/// Every object lies inside this radius around the origin.
pub const SCENE_RADIUS: f64 = 1.0;

/// What could not be written.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum SceneError {
    /// A file could not be written.
    #[error("{}: {source}", path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// The cause.
        source: std::io::Error,
    },
    /// An image could not be encoded.
    #[error("{}: {source}", path.display())]
    Image {
        /// The file.
        path: PathBuf,
        /// The cause.
        source: image::ImageError,
    },
    /// The transforms file could not be written.
    #[error(transparent)]
    Transforms(#[from] nerf_colmap::ColmapError),
}

/// The views to make.
#[derive(Debug, Clone, PartialEq)]
pub struct SceneConfig {
    /// Image width in pixels.
    pub width: u32,
    /// Image height.
    pub height: u32,
    /// Training views (a Fibonacci spiral over elevations 10 to 70 degrees).
    pub train_views: usize,
    /// Held-out views (between the training azimuths, elevations 25 and 45 degrees).
    pub test_views: usize,
    /// Rays per pixel side for anti-aliasing (the pixel's colour is their mean).
    pub supersample: u32,
    /// The unit of the written poses and bounds: camera positions and near/far are
    /// multiplied by it, the images stay the same (the same scene measured in other units:
    /// 1e-3 for kilometres, 1e3 for millimetres).
    pub scale: f64,
    /// Opt-in: a fine solid texture on every surface and a textured ground disc under the
    /// shapes, so that feature detectors (COLMAP's SIFT) find points to match; the default
    /// scene, its numbers and its tests do not change.
    pub textured: bool,
    /// Opt-in: the training views follow one smooth orbit (azimuth in order, elevation
    /// rising and falling between 15 and 45 degrees), as frames of a video do.
    pub orbit: bool,
}

impl Default for SceneConfig {
    /// 64 x 64 pixels, 60 training and 10 held-out views, 3 x 3 rays per pixel.
    fn default() -> Self {
        Self {
            width: 64,
            height: 64,
            train_views: 60,
            test_views: 10,
            supersample: 3,
            scale: 1.0,
            textured: false,
            orbit: false,
        }
    }
}

impl SceneConfig {
    /// A rendering pose as written: its position in the scene's units.
    pub fn world_pose(&self, c2w: &CameraToWorld) -> CameraToWorld {
        CameraToWorld::from_parts(c2w.rotation(), c2w.translation() * self.scale)
    }

    /// Near and far in the scene's units.
    pub fn bounds(&self) -> (f64, f64) {
        (2.0 * self.scale, 6.0 * self.scale)
    }

    /// The shared pinhole camera.
    pub fn intrinsics(&self) -> Intrinsics {
        let f = 0.5 * f64::from(self.width) / (0.5 * CAMERA_ANGLE_X).tan();
        Intrinsics::pinhole(
            f,
            f,
            0.5 * f64::from(self.width),
            0.5 * f64::from(self.height),
            self.width,
            self.height,
        )
    }

    /// The surface the training cameras see, in the scene's units: the first hit of the ray
    /// through every `stride`-th pixel (rows and columns) of every training view. The true
    /// surface a reconstruction is measured against (the shapes' undersides, never seen, are
    /// left out).
    pub fn visible_surface(&self, stride: u32) -> Vec<Point3<f64>> {
        let k = self.intrinsics();
        let stride = stride.max(1);
        self.poses()[..self.train_views]
            .par_iter()
            .flat_map_iter(|c2w| {
                let o = c2w.position();
                let pixels = (0..k.height)
                    .step_by(stride as usize)
                    .flat_map(move |y| (0..k.width).step_by(stride as usize).map(move |x| (x, y)));
                pixels.filter_map(move |(x, y)| {
                    let (px, py) = (f64::from(x) + 0.5, f64::from(y) + 0.5);
                    let cam = Vector3::new((px - k.cx) / k.fx, -(py - k.cy) / k.fy, -1.0);
                    let d = c2w.direction_to_world(&cam).normalize();
                    first_hit(&o, &d).map(|t| (o + d * t) * self.scale)
                })
            })
            .collect()
    }

    /// [`surface_distance`] of a point in the scene's units (positions times `scale`).
    pub fn surface_distance(&self, p: &Point3<f64>) -> f64 {
        surface_distance(&(p / self.scale)) * self.scale
    }

    /// The training cameras, then the held-out ones.
    pub fn poses(&self) -> Vec<CameraToWorld> {
        let golden = 180.0 * (3.0 - 5.0_f64.sqrt());
        let n = self.train_views.max(1) as f64;
        let orbit = self.orbit;
        let train = (0..self.train_views).map(move |i| {
            let u = i as f64 / n;
            if orbit {
                let elevation = 30.0 + 15.0 * (std::f64::consts::TAU * 2.0 * u).sin();
                pose_spherical(360.0 * u, -elevation, CAMERA_RADIUS)
            } else {
                let elevation = 10.0 + 60.0 * (i as f64 + 0.5) / n;
                pose_spherical(i as f64 * golden, -elevation, CAMERA_RADIUS)
            }
        });
        let m = self.test_views.max(1) as f64;
        let test = (0..self.test_views).map(|i| {
            let elevation = if i % 2 == 0 { 25.0 } else { 45.0 };
            pose_spherical(17.0 + 360.0 * i as f64 / m, -elevation, CAMERA_RADIUS)
        });
        train.chain(test).collect()
    }
}

/// Where a ray hits a surface: distance, normal, albedo.
struct Hit {
    t: f64,
    normal: Vector3<f64>,
    albedo: [f64; 3],
}

const SPHERE_CENTRE: [f64; 3] = [-0.35, 0.0, 0.05];
const SPHERE_RADIUS: f64 = 0.5;
const BOX_CENTRE: [f64; 3] = [0.45, 0.35, -0.15];
const BOX_HALF: f64 = 0.3;
const BOX_TURN_DEG: f64 = 30.0;
const CYLINDER_AXIS: [f64; 2] = [0.25, -0.55];
const CYLINDER_RADIUS: f64 = 0.22;
const CYLINDER_Z: [f64; 2] = [-0.5, 0.35];

fn sphere(o: &Point3<f64>, d: &Vector3<f64>) -> Option<Hit> {
    let c = Point3::from(SPHERE_CENTRE);
    let oc = o - c;
    let b = oc.dot(d);
    let disc = b * b - (oc.norm_squared() - SPHERE_RADIUS * SPHERE_RADIUS);
    if disc < 0.0 {
        return None;
    }
    let t = -b - disc.sqrt();
    (t > 0.0).then(|| {
        let n = (o + d * t - c) / SPHERE_RADIUS;
        // Eight stripes in longitude, a dark band at the equator.
        let lon = n.y.atan2(n.x);
        let stripe = ((lon / std::f64::consts::TAU * 8.0).floor() as i64).rem_euclid(2) == 0;
        let albedo = if n.z.abs() < 0.12 {
            [0.25, 0.1, 0.3]
        } else if stripe {
            [0.9, 0.25, 0.2]
        } else {
            [0.95, 0.8, 0.2]
        };
        Hit {
            t,
            normal: n,
            albedo,
        }
    })
}

fn rotate_z(v: &Vector3<f64>, deg: f64) -> Vector3<f64> {
    let (s, c) = deg.to_radians().sin_cos();
    Vector3::new(c * v.x - s * v.y, s * v.x + c * v.y, v.z)
}

fn cube(o: &Point3<f64>, d: &Vector3<f64>) -> Option<Hit> {
    // In the box's frame: an axis-aligned cube of half-size BOX_HALF at the origin.
    let lo = rotate_z(&(o - Point3::from(BOX_CENTRE)), -BOX_TURN_DEG);
    let ld = rotate_z(d, -BOX_TURN_DEG);
    let (mut t0, mut t1, mut axis) = (f64::NEG_INFINITY, f64::INFINITY, 0);
    for a in 0..3 {
        if ld[a].abs() < 1e-12 {
            if lo[a].abs() > BOX_HALF {
                return None;
            }
            continue;
        }
        let (mut ta, mut tb) = ((-BOX_HALF - lo[a]) / ld[a], (BOX_HALF - lo[a]) / ld[a]);
        if ta > tb {
            std::mem::swap(&mut ta, &mut tb);
        }
        if ta > t0 {
            t0 = ta;
            axis = a;
        }
        t1 = t1.min(tb);
    }
    if t0 > t1 || t0 <= 0.0 {
        return None;
    }
    let p = lo + ld * t0;
    let mut n = Vector3::zeros();
    n[axis] = p[axis].signum();
    // A 3 x 3 checker on each face.
    let (u, v) = match axis {
        0 => (p.y, p.z),
        1 => (p.x, p.z),
        _ => (p.x, p.y),
    };
    let cell = |x: f64| ((x + BOX_HALF) / (2.0 * BOX_HALF) * 3.0).floor() as i64;
    let albedo = if (cell(u) + cell(v)).rem_euclid(2) == 0 {
        [0.2, 0.35, 0.85]
    } else {
        [0.9, 0.9, 0.95]
    };
    Some(Hit {
        t: t0,
        normal: rotate_z(&n, BOX_TURN_DEG),
        albedo,
    })
}

fn cylinder(o: &Point3<f64>, d: &Vector3<f64>) -> Option<Hit> {
    let (ax, ay) = (CYLINDER_AXIS[0], CYLINDER_AXIS[1]);
    let ring = |z: f64| {
        if ((z - CYLINDER_Z[0]) / 0.12).floor() as i64 % 2 == 0 {
            [0.2, 0.7, 0.3]
        } else {
            [0.1, 0.35, 0.15]
        }
    };
    let mut best: Option<Hit> = None;
    let mut keep = |h: Hit| {
        if h.t > 0.0 && best.as_ref().is_none_or(|b| h.t < b.t) {
            best = Some(h);
        }
    };
    // The side.
    let (ox, oy) = (o.x - ax, o.y - ay);
    let a = d.x * d.x + d.y * d.y;
    if a > 1e-12 {
        let b = ox * d.x + oy * d.y;
        let c = ox * ox + oy * oy - CYLINDER_RADIUS * CYLINDER_RADIUS;
        let disc = b * b - a * c;
        if disc >= 0.0 {
            let t = (-b - disc.sqrt()) / a;
            let z = o.z + t * d.z;
            if (CYLINDER_Z[0]..=CYLINDER_Z[1]).contains(&z) {
                keep(Hit {
                    t,
                    normal: Vector3::new(ox + t * d.x, oy + t * d.y, 0.0) / CYLINDER_RADIUS,
                    albedo: ring(z),
                });
            }
        }
    }
    // The caps.
    if d.z.abs() > 1e-12 {
        for (z, nz) in [(CYLINDER_Z[0], -1.0), (CYLINDER_Z[1], 1.0)] {
            let t = (z - o.z) / d.z;
            let (x, y) = (ox + t * d.x, oy + t * d.y);
            if x * x + y * y <= CYLINDER_RADIUS * CYLINDER_RADIUS {
                keep(Hit {
                    t,
                    normal: Vector3::new(0.0, 0.0, nz),
                    albedo: [0.85, 0.85, 0.3],
                });
            }
        }
    }
    best
}

/// The colour where the ray `o + t d` (`d` unit) first hits the scene, or `None`.
pub fn trace(o: &Point3<f64>, d: &Vector3<f64>) -> Option<[f64; 3]> {
    trace_with(o, d, false)
}

/// The textured scene's ground: a disc under the shapes.
const GROUND_Z: f64 = -0.5;
const GROUND_RADIUS: f64 = 1.8;

fn ground(o: &Point3<f64>, d: &Vector3<f64>) -> Option<Hit> {
    if d.z.abs() < 1e-12 {
        return None;
    }
    let t = (GROUND_Z - o.z) / d.z;
    let p = o + d * t;
    (t > 0.0 && p.x.hypot(p.y) <= GROUND_RADIUS).then_some(Hit {
        t,
        normal: Vector3::new(0.0, 0.0, o.z.signum()),
        albedo: [0.75, 0.65, 0.5],
    })
}

/// A hash of a lattice point to `[0, 1)`.
fn lattice(x: i64, y: i64, z: i64) -> f64 {
    let mut h = (x as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15)
        ^ (y as u64).wrapping_mul(0xC2B2_AE3D_27D4_EB4F)
        ^ (z as u64).wrapping_mul(0x1656_67B1_9E37_79F9);
    h ^= h >> 31;
    h = h.wrapping_mul(0xBF58_476D_1CE4_E5B9);
    h ^= h >> 29;
    (h >> 11) as f64 / (1u64 << 53) as f64
}

/// Trilinear value noise in `[0, 1)` at `p * frequency`.
fn value_noise(p: &Point3<f64>, frequency: f64) -> f64 {
    let q = p.coords * frequency;
    let f = q.map(f64::floor);
    let (x, y, z) = (f.x as i64, f.y as i64, f.z as i64);
    let w = (q - f).map(|t| t * t * (3.0 - 2.0 * t));
    let mut sum = 0.0;
    for (dx, dy, dz) in (0..8).map(|c| (c & 1, (c >> 1) & 1, (c >> 2) & 1)) {
        let weight = |d: i64, t: f64| if d == 1 { t } else { 1.0 - t };
        sum +=
            weight(dx, w.x) * weight(dy, w.y) * weight(dz, w.z) * lattice(x + dx, y + dy, z + dz);
    }
    sum
}

/// [`trace`], of the textured variant when `textured` ([`SceneConfig::textured`]).
pub fn trace_with(o: &Point3<f64>, d: &Vector3<f64>, textured: bool) -> Option<[f64; 3]> {
    let hit = [
        sphere(o, d),
        cube(o, d),
        cylinder(o, d),
        textured.then(|| ground(o, d)).flatten(),
    ]
    .into_iter()
    .flatten()
    .min_by(|a, b| a.t.total_cmp(&b.t))?;
    let light = Vector3::new(0.4, -0.3, 0.85).normalize();
    let shade = 0.35 + 0.65 * hit.normal.dot(&light).max(0.0);
    let texture = if textured {
        let p = o + d * hit.t;
        0.45 + 0.35 * value_noise(&p, 9.0) + 0.3 * value_noise(&p, 23.0)
    } else {
        1.0
    };
    Some(hit.albedo.map(|a| (a * shade * texture).min(1.0)))
}

/// The depth `t` at which the ray `o + t d` (`d` unit) first hits the scene, or `None`.
pub fn first_hit(o: &Point3<f64>, d: &Vector3<f64>) -> Option<f64> {
    [sphere(o, d), cube(o, d), cylinder(o, d)]
        .into_iter()
        .flatten()
        .map(|h| h.t)
        .min_by(f64::total_cmp)
}

/// Signed distance to each shape's surface (negative inside), scene units.
fn shape_distances(p: &Point3<f64>) -> [f64; 3] {
    let sphere = (p - Point3::from(SPHERE_CENTRE)).norm() - SPHERE_RADIUS;
    let l = rotate_z(&(p - Point3::from(BOX_CENTRE)), -BOX_TURN_DEG);
    let q = l.map(|v| v.abs() - BOX_HALF);
    let cube = q.map(|v| v.max(0.0)).norm() + q.max().min(0.0);
    let radial = (p.x - CYLINDER_AXIS[0]).hypot(p.y - CYLINDER_AXIS[1]) - CYLINDER_RADIUS;
    let mid = 0.5 * (CYLINDER_Z[0] + CYLINDER_Z[1]);
    let axial = (p.z - mid).abs() - 0.5 * (CYLINDER_Z[1] - CYLINDER_Z[0]);
    let cylinder = radial.max(0.0).hypot(axial.max(0.0)) + radial.max(axial).min(0.0);
    [sphere, cube, cylinder]
}

/// The distance from `p` to the scene's surface (the boundary of the union of its shapes),
/// scene units: exact outside the shapes; inside, the distance to the boundary of the
/// containing shape (exact except near where shapes meet, where it is a lower bound).
pub fn surface_distance(p: &Point3<f64>) -> f64 {
    let d = shape_distances(p);
    let outside = d.iter().copied().fold(f64::INFINITY, f64::min);
    if outside >= 0.0 {
        outside
    } else {
        d.iter()
            .filter(|&&v| v < 0.0)
            .map(|v| -v)
            .fold(0.0, f64::max)
    }
}

/// Renders one view as RGBA in `[0, 1]` (`H x W x 4`): colour averaged over the rays that
/// hit, alpha the fraction that hit.
pub fn render(c2w: &CameraToWorld, k: &Intrinsics, supersample: u32) -> Array3<f32> {
    render_with(c2w, k, supersample, false)
}

/// [`render`], of the textured variant when `textured`.
pub fn render_with(
    c2w: &CameraToWorld,
    k: &Intrinsics,
    supersample: u32,
    textured: bool,
) -> Array3<f32> {
    let (w, h) = (k.width as usize, k.height as usize);
    let s = supersample.max(1);
    let o = c2w.position();
    let pixels: Vec<[f32; 4]> = (0..w * h)
        .into_par_iter()
        .map(|i| {
            let (x, y) = ((i % w) as f64, (i / w) as f64);
            let (mut sum, mut hits) = ([0.0_f64; 3], 0u32);
            for sy in 0..s {
                for sx in 0..s {
                    let px = x + (f64::from(sx) + 0.5) / f64::from(s);
                    let py = y + (f64::from(sy) + 0.5) / f64::from(s);
                    let cam = Vector3::new((px - k.cx) / k.fx, -(py - k.cy) / k.fy, -1.0);
                    let d = c2w.direction_to_world(&cam).normalize();
                    if let Some(c) = trace_with(&o, &d, textured) {
                        hits += 1;
                        for (acc, v) in sum.iter_mut().zip(c) {
                            *acc += v;
                        }
                    }
                }
            }
            if hits == 0 {
                return [0.0; 4];
            }
            let n = f64::from(hits);
            [
                (sum[0] / n) as f32,
                (sum[1] / n) as f32,
                (sum[2] / n) as f32,
                (n / f64::from(s * s)) as f32,
            ]
        })
        .collect();
    Array3::from_shape_fn((h, w, 4), |(y, x, c)| pixels[y * w + x][c])
}

/// RGBA composited on `background`.
pub fn composite(rgba: &Array3<f32>, background: [f32; 3]) -> Array3<f32> {
    let (h, w, _) = rgba.dim();
    Array3::from_shape_fn((h, w, 3), |(y, x, c)| {
        let a = rgba[[y, x, 3]];
        rgba[[y, x, c]] * a + background[c] * (1.0 - a)
    })
}

/// The scene as an in-memory dataset on a white background: splits `train` and `test`,
/// near 2 and far 6 (as the Blender scenes). View paths are `train/r_000.png` ... (what
/// [`write_blender`] writes).
pub fn dataset(config: &SceneConfig) -> Dataset {
    let k = config.intrinsics();
    let poses = config.poses();
    let (images, alphas) = poses
        .iter()
        .map(|c2w| {
            let rgba = render_with(c2w, &k, config.supersample, config.textured);
            let alpha = nerf_data::alpha_bytes(&rgba.index_axis(Axis(2), 3));
            (composite(&rgba, [1.0; 3]), alpha)
        })
        .unzip();
    let views = poses
        .iter()
        .enumerate()
        .map(|(i, c2w)| View {
            path: PathBuf::from(file_name(config, i)).with_extension("png"),
            c2w: config.world_pose(c2w),
            intrinsics: k,
            near: Some(config.bounds().0),
            far: Some(config.bounds().1),
        })
        .collect();
    let n = config.train_views;
    Dataset {
        views,
        images,
        splits: BTreeMap::from([
            ("train".to_owned(), (0..n).collect()),
            ("test".to_owned(), (n..n + config.test_views).collect()),
        ]),
        near: config.bounds().0,
        far: config.bounds().1,
        background: [1.0; 3],
        transparent: true,
        alphas,
    }
}

fn file_name(config: &SceneConfig, i: usize) -> String {
    if i < config.train_views {
        format!("train/r_{i:03}")
    } else {
        format!("test/r_{:03}", i - config.train_views)
    }
}

/// Writes the scene as a Blender scene folder (`transforms_train.json`,
/// `transforms_test.json`, RGBA PNGs), readable by `nerf_data::load` and other NeRF tools.
///
/// # Errors
/// [`SceneError`] naming the file that could not be written.
pub fn write_blender(config: &SceneConfig, dir: &Path) -> Result<(), SceneError> {
    let k = config.intrinsics();
    let poses = config.poses();
    for sub in ["train", "test"] {
        let path = dir.join(sub);
        std::fs::create_dir_all(&path).map_err(|source| SceneError::Io { path, source })?;
    }
    poses.par_iter().enumerate().try_for_each(|(i, c2w)| {
        let rgba = render_with(c2w, &k, config.supersample, config.textured);
        let (h, w, _) = rgba.dim();
        let img = image::RgbaImage::from_fn(w as u32, h as u32, |x, y| {
            image::Rgba(std::array::from_fn(|c| {
                (rgba[[y as usize, x as usize, c]].clamp(0.0, 1.0) * 255.0).round() as u8
            }))
        });
        let path = dir.join(file_name(config, i)).with_extension("png");
        let mut png = std::io::Cursor::new(Vec::new());
        img.write_to(&mut png, image::ImageFormat::Png)
            .map_err(|source| SceneError::Image {
                path: path.clone(),
                source,
            })?;
        nerf_fs::write_bytes(&path, png.get_ref()).map_err(|source| SceneError::Io { path, source })
    })?;
    for (split, range) in [
        ("train", 0..config.train_views),
        ("test", config.train_views..poses.len()),
    ] {
        let frames = range
            .map(|i| {
                let m = config.world_pose(&poses[i]).to_matrix();
                // Blender scenes imply near 2 and far 6; other units write theirs.
                let (near, far) = config.bounds();
                let unusual = config.scale != 1.0;
                TransformsFrame {
                    file_path: format!("./{}", file_name(config, i)),
                    transform_matrix: std::array::from_fn(|r| std::array::from_fn(|c| m[(r, c)])),
                    camera: CameraFields::default(),
                    near: unusual.then_some(near),
                    far: unusual.then_some(far),
                }
            })
            .collect();
        let json = TransformsJson {
            camera: CameraFields {
                camera_angle_x: Some(CAMERA_ANGLE_X),
                ..CameraFields::default()
            },
            aabb_scale: None,
            frames,
            nerf_rs: None,
        };
        json.write(&dir.join(format!("transforms_{split}.json")))?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rays_hit_what_is_in_front_of_them() {
        // Straight down onto the sphere's top from above: its pole, lit.
        let top = trace(&Point3::new(-0.35, 0.0, 3.0), &Vector3::new(0.0, 0.0, -1.0)).unwrap();
        assert!(top.iter().all(|c| (0.0..=1.0).contains(c)));
        // Far off to the side: nothing.
        assert!(trace(&Point3::new(5.0, 5.0, 5.0), &Vector3::new(0.0, 0.0, 1.0)).is_none());
        // Every object inside SCENE_RADIUS: rays from a camera that miss the unit ball miss all.
        let o = Point3::new(0.0, -4.0, 0.0);
        for i in 0..200 {
            let a = f64::from(i) * 0.05;
            let d = Vector3::new(a.cos() * 0.5, 1.0, a.sin() * 0.5).normalize();
            let oc = o.coords;
            let b = oc.dot(&d);
            let misses_ball = b * b - (oc.norm_squared() - SCENE_RADIUS * SCENE_RADIUS) < 0.0;
            if misses_ball {
                assert!(trace(&o, &d).is_none(), "ray {i} hits outside SCENE_RADIUS");
            }
        }
    }

    #[test]
    fn views_see_the_objects_on_white() {
        let config = SceneConfig {
            width: 32,
            height: 32,
            train_views: 3,
            test_views: 1,
            ..SceneConfig::default()
        };
        let data = dataset(&config);
        for img in &data.images {
            let white = img.iter().filter(|&&v| v == 1.0).count() as f64 / img.len() as f64;
            // Objects fill part of the frame, the corners are background.
            assert!((0.3..0.95).contains(&white), "{white}");
            assert_eq!(img[[0, 0, 0]], 1.0);
        }
    }

    #[test]
    fn written_scene_loads_back_as_a_blender_scene() {
        let dir = tempfile::tempdir().unwrap();
        let config = SceneConfig {
            width: 20,
            height: 16,
            train_views: 4,
            test_views: 2,
            ..SceneConfig::default()
        };
        write_blender(&config, dir.path()).unwrap();
        let loaded = nerf_data::load(dir.path(), &nerf_data::LoadOptions::default()).unwrap();
        let direct = dataset(&config);
        assert_eq!(loaded.splits, direct.splits);
        for (a, b) in loaded.views.iter().zip(&direct.views) {
            assert!((a.c2w.to_matrix() - b.c2w.to_matrix()).abs().max() < 1e-9);
            assert!((a.intrinsics.fx - b.intrinsics.fx).abs() < 1e-9);
        }
        for (a, b) in loaded.images.iter().zip(&direct.images) {
            // 8-bit quantisation only.
            let worst = (a - b).abs().fold(0.0_f32, |m, &v| m.max(v));
            assert!(worst < 1.5 / 255.0, "{worst}");
        }
    }

    #[test]
    fn traced_hits_lie_on_the_distance_functions_zero_set() {
        // Two independent descriptions of the shapes (ray intersection and distance
        // function) must agree: every hit is at distance ~0, and stepping back along the
        // ray leaves the surface by the step (to first order, at least a little).
        let config = SceneConfig {
            width: 24,
            height: 24,
            train_views: 6,
            scale: 2.5,
            ..SceneConfig::default()
        };
        let hits = config.visible_surface(1);
        assert!(hits.len() > 6 * 24 * 24 / 8, "{}", hits.len());
        for p in &hits {
            let d = config.surface_distance(p);
            assert!(d.abs() < 1e-9, "{p:?}: {d}");
        }
        let o = Point3::new(0.0, 0.0, CAMERA_RADIUS);
        let d = Vector3::new(-0.35, 0.0, 0.05 - CAMERA_RADIUS).normalize();
        let t = first_hit(&o, &d).unwrap();
        // Straight at the sphere's centre: the hit is its top, the distance along the ray
        // exact.
        let back = o + d * (t - 0.1);
        assert!((surface_distance(&back) - 0.1).abs() < 1e-9);
        // Inside: the distance to the containing shape's boundary.
        let centre = Point3::from(SPHERE_CENTRE);
        assert!((surface_distance(&centre) - SPHERE_RADIUS).abs() < 1e-12);
        assert!((surface_distance(&Point3::from(BOX_CENTRE)) - BOX_HALF).abs() < 1e-12);
    }
}
