//! Camera rays: one per pixel, from a camera-to-world pose (OpenGL axes) and intrinsics.

use nerf_pose::nalgebra::Vector3;
use nerf_pose::{CameraToWorld, Intrinsics};

/// A ray `origin + t * direction`. The direction keeps the original NeRF's scale (its
/// camera-space z is -1), so `t` is the depth along the view axis; the network gets the unit
/// direction ([`Ray::unit_direction`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Ray {
    /// The camera centre.
    pub origin: [f32; 3],
    /// The direction, camera-space z = -1.
    pub direction: [f32; 3],
}

impl Ray {
    /// `|direction|`, which scales distances between samples.
    pub fn direction_norm(&self) -> f32 {
        self.direction.iter().map(|d| d * d).sum::<f32>().sqrt()
    }

    /// The unit view direction.
    pub fn unit_direction(&self) -> [f32; 3] {
        let n = self.direction_norm();
        self.direction.map(|d| d / n)
    }

    /// The point at depth `t`.
    pub fn at(&self, t: f32) -> [f32; 3] {
        std::array::from_fn(|i| self.origin[i] + t * self.direction[i])
    }
}

/// Where in a pixel the ray passes: `0.5` through the centre (the default), `0.0` through the
/// top-left corner, as the original NeRF does (needed to reproduce its outputs).
pub const PIXEL_CENTRE: f64 = 0.5;
/// See [`PIXEL_CENTRE`].
pub const PIXEL_CORNER: f64 = 0.0;

/// The ray through pixel column `x`, row `y` (plus `offset`), with the camera's distortion
/// removed (`Intrinsics::pixel_to_normalized`); `None` where the distortion cannot be inverted.
pub fn pixel_ray(c2w: &CameraToWorld, k: &Intrinsics, x: u32, y: u32, offset: f64) -> Option<Ray> {
    pixel_ray_at(c2w, k, f64::from(x) + offset, f64::from(y) + offset)
}

/// The ray through the point (`u`, `v`) of the image in pixels (pixel `x` spans `x..x + 1`),
/// with the camera's distortion removed; `None` where the distortion cannot be inverted.
pub fn pixel_ray_at(c2w: &CameraToWorld, k: &Intrinsics, u: f64, v: f64) -> Option<Ray> {
    let (nx, ny) = k.pixel_to_normalized(u, v)?;
    // Normalised coordinates are OpenCV's (x right, y down, z forward); the camera frame is
    // OpenGL's (y up, -z forward).
    let d = c2w.direction_to_world(&Vector3::new(nx, -ny, -1.0));
    let o = c2w.position();
    Some(Ray {
        origin: [o.x as f32, o.y as f32, o.z as f32],
        direction: [d.x as f32, d.y as f32, d.z as f32],
    })
}

/// All rays of an image, row-major (`y * width + x`); pixels whose distortion cannot be
/// inverted get `None`.
pub fn camera_rays(c2w: &CameraToWorld, k: &Intrinsics, offset: f64) -> Vec<Option<Ray>> {
    (0..k.height)
        .flat_map(|y| (0..k.width).map(move |x| (x, y)))
        .map(|(x, y)| pixel_ray(c2w, k, x, y, offset))
        .collect()
}
