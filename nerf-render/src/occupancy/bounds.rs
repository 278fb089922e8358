//! An axis-aligned box, its intersection with a ray, and the scene box from the cameras.

use nerf_pose::nalgebra::{Point3, Vector3};
use nerf_pose::{CameraToWorld, Intrinsics};

use crate::{Ray, RenderError};

/// An axis-aligned box.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Aabb {
    /// Lower corner.
    pub min: [f32; 3],
    /// Upper corner.
    pub max: [f32; 3],
}

impl Aabb {
    /// Whether `p` lies in the box (its faces included; NaN never does).
    pub fn contains(&self, p: [f32; 3]) -> bool {
        (0..3).all(|i| self.min[i] <= p[i] && p[i] <= self.max[i])
    }

    /// The length of the diagonal.
    pub fn diagonal(&self) -> f32 {
        (0..3)
            .map(|i| (self.max[i] - self.min[i]).powi(2))
            .sum::<f32>()
            .sqrt()
    }

    /// The `t` interval where `ray` is inside the box (slab method), if any.
    pub fn ray_interval(&self, ray: &Ray) -> Option<(f32, f32)> {
        let (mut t0, mut t1) = (f32::NEG_INFINITY, f32::INFINITY);
        for i in 0..3 {
            let (o, d) = (ray.origin[i], ray.direction[i]);
            if d.abs() < 1e-12 {
                if o < self.min[i] || o > self.max[i] {
                    return None;
                }
                continue;
            }
            let (a, b) = ((self.min[i] - o) / d, (self.max[i] - o) / d);
            t0 = t0.max(a.min(b));
            t1 = t1.min(a.max(b));
        }
        (t0 <= t1).then_some((t0, t1))
    }
}

/// The region the cameras look at: voxels of a 64^3 grid over everything the frusta reach
/// (between `near` and `far`) that at least `min_fraction` of the cameras see, as a box grown
/// by one voxel. Objects outside it are never sampled, so `min_fraction` should be small
/// enough that every part of the scene is seen by that many cameras (0.5 for the Blender
/// scenes' hemispheres of inward-looking cameras).
///
/// # Errors
/// [`RenderError::Invalid`] for no cameras, bad bounds, or when no voxel is seen often
/// enough.
pub fn scene_bounds(
    cameras: &[(CameraToWorld, Intrinsics)],
    near: f64,
    far: f64,
    min_fraction: f64,
) -> Result<Aabb, RenderError> {
    if cameras.is_empty() || !(0.0 < near && near < far && far.is_finite()) {
        return Err(RenderError::Invalid(format!(
            "scene bounds need cameras and 0 < near < far (got {} cameras, {near}..{far})",
            cameras.len()
        )));
    }
    // Everything any frustum reaches: the corners at near and far.
    let mut lo = [f64::INFINITY; 3];
    let mut hi = [f64::NEG_INFINITY; 3];
    for (c2w, k) in cameras {
        for (x, y) in [
            (0.0, 0.0),
            (f64::from(k.width), 0.0),
            (0.0, f64::from(k.height)),
            (f64::from(k.width), f64::from(k.height)),
        ] {
            let d =
                c2w.direction_to_world(&Vector3::new((x - k.cx) / k.fx, -(y - k.cy) / k.fy, -1.0));
            for t in [near, far] {
                let p = c2w.position() + d * t;
                for i in 0..3 {
                    lo[i] = lo[i].min(p[i]);
                    hi[i] = hi[i].max(p[i]);
                }
            }
        }
    }
    const RES: usize = 64;
    let need = (min_fraction.clamp(0.0, 1.0) * cameras.len() as f64)
        .ceil()
        .max(1.0) as usize;
    let cell = |i: usize, v: usize| lo[i] + (hi[i] - lo[i]) * (v as f64 + 0.5) / RES as f64;
    let w2c: Vec<_> = cameras.iter().map(|(c, k)| (c.inverse(), k)).collect();
    let mut found_lo = [f64::INFINITY; 3];
    let mut found_hi = [f64::NEG_INFINITY; 3];
    for z in 0..RES {
        for y in 0..RES {
            for x in 0..RES {
                let p = Point3::new(cell(0, x), cell(1, y), cell(2, z));
                let seen = w2c
                    .iter()
                    .filter(|(w, k)| {
                        // OpenGL camera frame: -z forward.
                        let q = w.world_to_camera(&p);
                        let depth = -q.z;
                        if !(near..=far).contains(&depth) {
                            return false;
                        }
                        let u = k.fx * q.x / depth + k.cx;
                        let v = -k.fy * q.y / depth + k.cy;
                        (0.0..=f64::from(k.width)).contains(&u)
                            && (0.0..=f64::from(k.height)).contains(&v)
                    })
                    .count();
                if seen >= need {
                    for (i, c) in [p.x, p.y, p.z].into_iter().enumerate() {
                        found_lo[i] = found_lo[i].min(c);
                        found_hi[i] = found_hi[i].max(c);
                    }
                }
            }
        }
    }
    if !found_lo[0].is_finite() {
        return Err(RenderError::Invalid(format!(
            "no region is seen by {need} of the {} cameras",
            cameras.len()
        )));
    }
    let pad: [f64; 3] = std::array::from_fn(|i| (hi[i] - lo[i]) / RES as f64);
    Ok(Aabb {
        min: std::array::from_fn(|i| (found_lo[i] - pad[i]) as f32),
        max: std::array::from_fn(|i| (found_hi[i] + pad[i]) as f32),
    })
}

impl Aabb {
    /// A checked box: finite corners with `min < max` on every axis.
    ///
    /// # Errors
    /// [`RenderError::Invalid`] otherwise.
    pub fn new(min: [f32; 3], max: [f32; 3]) -> Result<Self, RenderError> {
        if (0..3).all(|i| min[i].is_finite() && max[i].is_finite() && min[i] < max[i]) {
            Ok(Self { min, max })
        } else {
            Err(RenderError::Invalid(format!(
                "the scene box {min:?}..{max:?} must have finite corners with min < max"
            )))
        }
    }
}
