//! Pinhole camera intrinsics with OpenCV's radial-tangential distortion.

use serde::{Deserialize, Serialize};

/// Pinhole intrinsics with the radial and tangential distortion nerf-rs supports
/// (OpenCV's `k1, k2, p1, p2`, as instant-ngp's `transforms.json` stores them).
///
/// Distortion is kept, not undistorted at import: the ray generator applies it
/// (see the nerf-rs README, "Distortion").
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Intrinsics {
    /// Focal length in pixels along x.
    pub fx: f64,
    /// Focal length in pixels along y.
    pub fy: f64,
    /// Principal point x in pixels (COLMAP convention: pixel centres at +0.5).
    pub cx: f64,
    /// Principal point y in pixels.
    pub cy: f64,
    /// Image width in pixels.
    pub width: u32,
    /// Image height in pixels.
    pub height: u32,
    /// Radial distortion.
    pub k1: f64,
    /// Radial distortion.
    pub k2: f64,
    /// Tangential distortion.
    pub p1: f64,
    /// Tangential distortion.
    pub p2: f64,
}

impl Intrinsics {
    /// Undistorted pinhole intrinsics.
    pub fn pinhole(fx: f64, fy: f64, cx: f64, cy: f64, width: u32, height: u32) -> Self {
        Self {
            fx,
            fy,
            cx,
            cy,
            width,
            height,
            k1: 0.0,
            k2: 0.0,
            p1: 0.0,
            p2: 0.0,
        }
    }

    /// Whether any distortion coefficient is non-zero.
    pub fn is_distorted(&self) -> bool {
        [self.k1, self.k2, self.p1, self.p2]
            .iter()
            .any(|&k| k != 0.0)
    }

    /// OpenCV's radial-tangential distortion of normalised image coordinates
    /// (`x = (u - cx) / fx` before distortion).
    pub fn distort(&self, x: f64, y: f64) -> (f64, f64) {
        let r2 = x * x + y * y;
        let radial = 1.0 + self.k1 * r2 + self.k2 * r2 * r2;
        (
            x * radial + 2.0 * self.p1 * x * y + self.p2 * (r2 + 2.0 * x * x),
            y * radial + self.p1 * (r2 + 2.0 * y * y) + 2.0 * self.p2 * x * y,
        )
    }

    /// The inverse of [`Intrinsics::distort`], by Newton's method (exact for zero
    /// coefficients). Returns `None` when it does not converge (far outside the image, where
    /// the polynomial folds over).
    pub fn undistort(&self, xd: f64, yd: f64) -> Option<(f64, f64)> {
        if !self.is_distorted() {
            return Some((xd, yd));
        }
        let (mut x, mut y) = (xd, yd);
        for _ in 0..50 {
            let (fx, fy) = self.distort(x, y);
            let (ex, ey) = (fx - xd, fy - yd);
            if ex.abs().max(ey.abs()) < 1e-14 {
                return Some((x, y));
            }
            // Jacobian of distort at (x, y).
            let r2 = x * x + y * y;
            let radial = 1.0 + self.k1 * r2 + self.k2 * r2 * r2;
            let d_radial = 2.0 * self.k1 + 4.0 * self.k2 * r2; // d radial / d(r2) times 2
            let j00 = radial + x * x * d_radial + 2.0 * self.p1 * y + 6.0 * self.p2 * x;
            let j01 = x * y * d_radial + 2.0 * self.p1 * x + 2.0 * self.p2 * y;
            let j10 = x * y * d_radial + 2.0 * self.p1 * x + 2.0 * self.p2 * y;
            let j11 = radial + y * y * d_radial + 6.0 * self.p1 * y + 2.0 * self.p2 * x;
            let det = j00 * j11 - j01 * j10;
            if det.abs() < 1e-12 || !det.is_finite() {
                return None;
            }
            x -= (j11 * ex - j01 * ey) / det;
            y -= (-j10 * ex + j00 * ey) / det;
        }
        let (fx, fy) = self.distort(x, y);
        ((fx - xd).abs().max((fy - yd).abs()) < 1e-10).then_some((x, y))
    }

    /// The undistorted normalised camera coordinates (OpenCV axes, `z = 1`) of pixel
    /// position `(u, v)`; `None` where the distortion cannot be inverted.
    pub fn pixel_to_normalized(&self, u: f64, v: f64) -> Option<(f64, f64)> {
        self.undistort((u - self.cx) / self.fx, (v - self.cy) / self.fy)
    }

    /// The horizontal field of view in radians (`camera_angle_x`).
    pub fn angle_x(&self) -> f64 {
        2.0 * (0.5 * f64::from(self.width) / self.fx).atan()
    }
}

impl Intrinsics {
    /// The intrinsics of the image downscaled by `factor` (pixel coordinates scale by
    /// `1 / factor`; the size is rounded down).
    pub fn downscaled(&self, factor: u32) -> Intrinsics {
        let f = f64::from(factor.max(1));
        Intrinsics {
            fx: self.fx / f,
            fy: self.fy / f,
            cx: self.cx / f,
            cy: self.cy / f,
            width: self.width / factor.max(1),
            height: self.height / factor.max(1),
            ..*self
        }
    }
}

impl Intrinsics {
    /// The intrinsics of every `stride`-th pixel along each axis: pixel `(i, j)` of the result
    /// is pixel `(stride * i + stride / 2, stride * j + stride / 2)` of `self`, the same ray
    /// (a sample of the image's own pixels, not a blurred smaller image).
    pub fn pixel_subgrid(&self, stride: u32) -> Intrinsics {
        let s = stride.max(1);
        let (sf, o) = (f64::from(s), f64::from(s / 2));
        let count = |n: u32| n.saturating_sub(s / 2).div_ceil(s).max(1);
        Intrinsics {
            fx: self.fx / sf,
            fy: self.fy / sf,
            cx: (self.cx - o - 0.5) / sf + 0.5,
            cy: (self.cy - o - 0.5) / sf + 0.5,
            width: count(self.width),
            height: count(self.height),
            ..*self
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_pixel_subgrid_keeps_each_pixels_ray() {
        let k = Intrinsics {
            k1: -0.2,
            k2: 0.05,
            p1: 1e-3,
            p2: -2e-3,
            ..Intrinsics::pinhole(410.0, 395.0, 201.3, 148.9, 401, 299)
        };
        for s in [1u32, 2, 3, 4, 7] {
            let g = k.pixel_subgrid(s);
            let o = s / 2;
            // Every pixel of the subgrid is inside the image, and the next one along is not.
            assert!(
                s * (g.width - 1) + o < k.width && s * g.width + o >= k.width,
                "{s}"
            );
            assert!(
                s * (g.height - 1) + o < k.height && s * g.height + o >= k.height,
                "{s}"
            );
            for (i, j) in [(0u32, 0u32), (g.width - 1, g.height - 1), (g.width / 2, 3)] {
                let a = g.pixel_to_normalized(f64::from(i) + 0.5, f64::from(j) + 0.5);
                let b =
                    k.pixel_to_normalized(f64::from(s * i + o) + 0.5, f64::from(s * j + o) + 0.5);
                let (a, b) = (a.unwrap(), b.unwrap());
                assert!(
                    (a.0 - b.0).abs() < 1e-12 && (a.1 - b.1).abs() < 1e-12,
                    "{s} {i} {j}"
                );
            }
        }
        assert_eq!(k.pixel_subgrid(1), k);
    }

    fn opencv() -> Intrinsics {
        Intrinsics {
            k1: -0.22,
            k2: 0.05,
            p1: 0.001,
            p2: -0.0005,
            ..Intrinsics::pinhole(1000.0, 990.0, 512.0, 380.0, 1024, 768)
        }
    }

    #[test]
    fn undistort_inverts_distort_over_the_image() {
        let k = opencv();
        for i in 0..=20 {
            for j in 0..=20 {
                let (u, v) = (
                    f64::from(k.width) * i as f64 / 20.0,
                    f64::from(k.height) * j as f64 / 20.0,
                );
                let (x, y) = k.pixel_to_normalized(u, v).unwrap();
                let (xd, yd) = k.distort(x, y);
                assert!(
                    (xd * k.fx + k.cx - u).abs() < 1e-8 && (yd * k.fy + k.cy - v).abs() < 1e-8,
                    "({u}, {v})"
                );
            }
        }
    }

    #[test]
    fn pinhole_needs_no_iteration() {
        let k = Intrinsics::pinhole(100.0, 100.0, 50.0, 40.0, 100, 80);
        assert_eq!(k.pixel_to_normalized(150.0, 40.0), Some((1.0, 0.0)));
        assert!((k.angle_x() - 2.0 * 0.5_f64.atan()).abs() < 1e-15);
    }
}
