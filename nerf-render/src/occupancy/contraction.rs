//! Unbounded space in the cube `[-2, 2]^3`: the box contraction and the perspective (NDC)
//! map, each with its stretch and the backward pass of its Jacobian.

use super::Aabb;
use crate::RenderError;

/// Unbounded space in a bounded cube. Two maps:
///
/// - the box contraction (mip-NeRF 360's, with the max norm, as instant-ngp and MERF use for
///   large scenes): a point's coordinates relative to the foreground box, `x = (p - centre) /
///   half`, are kept inside the box (`|x|_inf <= 1`) and mapped to `(2 - 1/|x|_inf) x /
///   |x|_inf` outside it;
/// - the perspective map of forward-facing captures (LLFF's normalised device coordinates,
///   NDC, as the original NeRF samples them): a point seen from a reference camera at depth
///   `z` maps to `(2 sx x / (m z), 2 sy y / (m z), 2 - 4 near / z)`, where `sx` and `sy` are
///   the focal lengths over the half width and height (the reference frustum spans `[-1, 1]`),
///   `m` a margin for the cameras beside the reference, and depths from `near` to infinity
///   fill `[-2, 2]` evenly in disparity.
///
/// Either way everything out to infinity lands in `[-2, 2]^3` (points behind the reference
/// camera's near plane map outside it): the hash grid and the occupancy grid of a contracted
/// model live in that cube.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Contraction {
    map: Map,
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum Map {
    Box(BoxMap),
    Perspective(Frustum),
}

/// The box contraction's foreground box.
#[derive(Debug, Clone, Copy, PartialEq)]
struct BoxMap {
    centre: [f32; 3],
    half: [f32; 3],
}

/// The perspective map's reference camera.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Frustum {
    /// World-to-camera rotation rows (OpenGL camera axes: looking down -z).
    rotation: [[f32; 3]; 3],
    origin: [f32; 3],
    /// `2 sx / m`, `2 sy / m`.
    scale: [f32; 2],
    near: f32,
}

impl BoxMap {
    pub(super) fn foreground(&self) -> Aabb {
        Aabb {
            min: std::array::from_fn(|i| self.centre[i] - self.half[i]),
            max: std::array::from_fn(|i| self.centre[i] + self.half[i]),
        }
    }

    /// `p` relative to the foreground box and its max norm (1 on the box's surface).
    pub(super) fn relative(&self, p: [f32; 3]) -> ([f32; 3], f32) {
        let x: [f32; 3] = std::array::from_fn(|i| (p[i] - self.centre[i]) / self.half[i]);
        let n = x.iter().fold(0.0_f32, |m, v| m.max(v.abs()));
        (x, n)
    }

    pub(super) fn contract_and_stretch(&self, p: [f32; 3]) -> ([f32; 3], f32) {
        let (x, n) = self.relative(p);
        if n <= 1.0 {
            return (x, 1.0);
        }
        let s = (2.0 - 1.0 / n) / n;
        (x.map(|v| v * s), n * n)
    }

    pub(super) fn backward(&self, p: [f32; 3], g: [f32; 3]) -> [f32; 3] {
        let (x, n) = self.relative(p);
        let mut gx = g;
        if n > 1.0 {
            let s = (2.0 - 1.0 / n) / n;
            let ds = 2.0 * (1.0 - n) / (n * n * n);
            let m = (0..3).fold(0, |m, i| if x[i].abs() > x[m].abs() { i } else { m });
            let dot: f32 = (0..3).map(|i| x[i] * g[i]).sum();
            gx = g.map(|v| v * s);
            gx[m] += x[m].signum() * ds * dot;
        }
        std::array::from_fn(|i| gx[i] / self.half[i])
    }

    pub(super) fn min_half(&self) -> f32 {
        self.half.iter().copied().fold(f32::INFINITY, f32::min)
    }

    /// The stretch at the point that contracts to `q`: `|x|_inf = 1 / (2 - |q|_inf)` outside.
    pub(super) fn stretch_of_contracted(q: [f32; 3]) -> f32 {
        let m = q.iter().fold(0.0_f32, |m, v| m.max(v.abs()));
        if m <= 1.0 {
            return 1.0;
        }
        let n = 1.0 / (2.0 - m).max(MIN_DEPTH_LEFT);
        n * n
    }
}

impl Frustum {
    /// The box around the frustum from `near` to `4 near` (the cube's front three quarters).
    pub(super) fn foreground(&self) -> Aabb {
        let mut lo = [f32::INFINITY; 3];
        let mut hi = [f32::NEG_INFINITY; 3];
        for z in [self.near, 4.0 * self.near] {
            for (sx, sy) in [(-1.0, -1.0), (-1.0, 1.0), (1.0, -1.0), (1.0, 1.0)] {
                // Camera coordinates of the corner of q = (2 sx, 2 sy) at depth z.
                let c = [
                    2.0 * sx * z / self.scale[0],
                    2.0 * sy * z / self.scale[1],
                    -z,
                ];
                for i in 0..3 {
                    // World = R^T c + origin (rotation holds world-to-camera rows).
                    let w =
                        (0..3).map(|k| self.rotation[k][i] * c[k]).sum::<f32>() + self.origin[i];
                    lo[i] = lo[i].min(w);
                    hi[i] = hi[i].max(w);
                }
            }
        }
        Aabb { min: lo, max: hi }
    }

    /// `p` in the reference camera's coordinates and its depth in front of the camera, or
    /// `None` behind the near plane (or NaN).
    pub(super) fn camera(&self, p: [f32; 3]) -> Option<([f32; 3], f32)> {
        let d: [f32; 3] = std::array::from_fn(|i| p[i] - self.origin[i]);
        let c: [f32; 3] = std::array::from_fn(|r| (0..3).map(|k| self.rotation[r][k] * d[k]).sum());
        let z = -c[2];
        (z >= self.near).then_some((c, z))
    }

    pub(super) fn contract_and_stretch(&self, p: [f32; 3]) -> ([f32; 3], f32) {
        let Some((c, z)) = self.camera(p) else {
            // Behind the near plane (or NaN): outside the cube, no stretch.
            return ([0.0, 0.0, -4.0], 1.0);
        };
        let q = [
            self.scale[0] * c[0] / z,
            self.scale[1] * c[1] / z,
            2.0 - 4.0 * self.near / z,
        ];
        let r = z / self.near;
        (q, r * r)
    }

    /// The stretch at the point that contracts to `q`: depth `z / near = 4 / (2 - q_z)`.
    pub(super) fn stretch_of_contracted(q: [f32; 3]) -> f32 {
        if q[2] <= -2.0 {
            return 1.0;
        }
        let r = 4.0 / (2.0 - q[2]).max(MIN_DEPTH_LEFT);
        r * r
    }

    pub(super) fn backward(&self, p: [f32; 3], g: [f32; 3]) -> [f32; 3] {
        let Some((c, z)) = self.camera(p) else {
            return [0.0; 3];
        };
        let (a, b) = (self.scale[0] * g[0], self.scale[1] * g[1]);
        // With respect to the camera coordinates (depth z = -c[2]).
        let gc = [
            a / z,
            b / z,
            (a * c[0] + b * c[1] - 4.0 * self.near * g[2]) / (z * z),
        ];
        // World = R^T: the gradient goes back through R's transpose.
        std::array::from_fn(|i| (0..3).map(|k| self.rotation[k][i] * gc[k]).sum())
    }
}

/// How close to the cube's surface (infinity) [`Contraction::stretch_of_contracted`] goes
/// before it stops growing.
const MIN_DEPTH_LEFT: f32 = 1e-6;

/// The cube contracted points lie in.
pub const CONTRACTED_CUBE: Aabb = Aabb {
    min: [-2.0; 3],
    max: [2.0; 3],
};

/// The perspective map's margin: the reference frustum's `[-1, 1]` fills `[-1/m, 1/m]` of the
/// half cube, so cameras beside the reference that see a little more are still covered.
pub const PERSPECTIVE_MARGIN: f32 = 1.25;

impl Contraction {
    /// The box contraction around the foreground box `foreground`.
    pub fn new(foreground: Aabb) -> Self {
        Self {
            map: Map::Box(BoxMap {
                centre: std::array::from_fn(|i| 0.5 * (foreground.min[i] + foreground.max[i])),
                half: std::array::from_fn(|i| 0.5 * (foreground.max[i] - foreground.min[i])),
            }),
        }
    }

    /// The perspective (NDC) map of a reference camera: its camera-to-world rotation
    /// `c2w_rotation` (rows; OpenGL axes) and centre `origin`, its focal lengths over its half
    /// width and height `focal` (`fx / (W / 2)`, `fy / (H / 2)`), and the depth `near` that
    /// maps to the cube's front.
    ///
    /// # Errors
    /// [`RenderError::Invalid`] for values that are not finite, focal lengths or `near` that
    /// are not positive.
    pub fn perspective(
        c2w_rotation: [[f32; 3]; 3],
        origin: [f32; 3],
        focal: [f32; 2],
        near: f32,
    ) -> Result<Self, RenderError> {
        let finite = c2w_rotation
            .iter()
            .flatten()
            .chain(&origin)
            .all(|v| v.is_finite());
        if !(finite
            && focal.iter().all(|f| f.is_finite() && *f > 0.0)
            && near.is_finite()
            && near > 0.0)
        {
            return Err(RenderError::Invalid(format!(
                "perspective contraction: rotation {c2w_rotation:?}, origin {origin:?}, focal {focal:?} and near {near} must be finite, focal and near > 0"
            )));
        }
        // World to camera: the transpose.
        let rotation = std::array::from_fn(|r| std::array::from_fn(|c| c2w_rotation[c][r]));
        Ok(Self {
            map: Map::Perspective(Frustum {
                rotation,
                origin,
                scale: focal.map(|f| 2.0 * f / PERSPECTIVE_MARGIN),
                near,
            }),
        })
    }

    /// Whether this is the perspective (NDC) map.
    pub fn is_perspective(&self) -> bool {
        matches!(self.map, Map::Perspective(_))
    }

    /// The foreground: the box kept as is; for the perspective map, the box around the
    /// reference frustum from `near` to `4 near` (the cube's front three quarters).
    pub fn foreground(&self) -> Aabb {
        match &self.map {
            Map::Box(m) => m.foreground(),
            Map::Perspective(m) => m.foreground(),
        }
    }

    /// The contracted point, in [`CONTRACTED_CUBE`] (non-finite input gives the cube's
    /// surface or NaN, which no cell holds; for the perspective map, a point behind the near
    /// plane lies outside the cube).
    pub fn contract(&self, p: [f32; 3]) -> [f32; 3] {
        self.contract_and_stretch(p).0
    }

    /// [`Contraction::contract`] and [`Contraction::stretch`] of `p` in one pass.
    pub fn contract_and_stretch(&self, p: [f32; 3]) -> ([f32; 3], f32) {
        match &self.map {
            Map::Box(m) => m.contract_and_stretch(p),
            Map::Perspective(m) => m.contract_and_stretch(p),
        }
    }

    /// The gradient with respect to `p` of a loss whose gradient with respect to the
    /// contracted point `contract(p)` is `g` (the map's Jacobian, transposed, times `g`;
    /// where two coordinates tie for the box's max norm, the first one's side; zero behind the
    /// perspective map's near plane).
    pub fn backward(&self, p: [f32; 3], g: [f32; 3]) -> [f32; 3] {
        match &self.map {
            Map::Box(m) => m.backward(p, g),
            Map::Perspective(m) => m.backward(p, g),
        }
    }

    /// How much longer a step may be at `p` than in the foreground for the same contracted
    /// length: `|x|_inf^2` outside the box (the contraction's radial derivative is
    /// `1 / |x|^2`), 1 inside; `(z / near)^2` for the perspective map (its depth derivative is
    /// `4 near / z^2`).
    pub fn stretch(&self, p: [f32; 3]) -> f32 {
        self.contract_and_stretch(p).1
    }

    /// [`Contraction::stretch`] at the point that contracts to `q` (a point of
    /// [`CONTRACTED_CUBE`]; 1 outside the map's range), bounded near the cube's surface.
    /// A density times it is the density per foreground length: what a march step of the
    /// same contracted length sees, wherever it is.
    pub fn stretch_of_contracted(&self, q: [f32; 3]) -> f32 {
        match &self.map {
            Map::Box(_) => BoxMap::stretch_of_contracted(q),
            Map::Perspective(_) => Frustum::stretch_of_contracted(q),
        }
    }

    /// The smallest half side of the foreground box; for the perspective map, the world
    /// length of a contracted unit in depth at `near` (`near / 4`).
    pub(super) fn min_half(&self) -> f32 {
        match &self.map {
            Map::Box(m) => m.min_half(),
            Map::Perspective(m) => 0.25 * m.near,
        }
    }
}
