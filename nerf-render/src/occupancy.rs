//! Skipping empty space: a scene box from the cameras, an occupancy grid over it updated from
//! the network's density (instant-ngp's scheme: decayed maximum, threshold), and ray marching
//! that samples only occupied cells.

use nerf_pose::nalgebra::{Point3, Vector3};
use nerf_pose::{CameraToWorld, Intrinsics};
use rand::Rng;
use rand_chacha::ChaCha8Rng;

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

/// The most cells per side of an occupancy grid (`256^3` cells: 16.8 M, 84 MB).
pub const MAX_OCCUPANCY_RESOLUTION: usize = 256;
/// The most samples per ray a [`Marcher`] may be asked for.
pub const MAX_MARCH_SAMPLES: usize = 1 << 16;
/// The most marching steps across the scene box's diagonal (bounds the work per ray, even
/// in empty space).
pub const MAX_STEPS_PER_DIAGONAL: f32 = 65_536.0;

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
    fn foreground(&self) -> Aabb {
        Aabb {
            min: std::array::from_fn(|i| self.centre[i] - self.half[i]),
            max: std::array::from_fn(|i| self.centre[i] + self.half[i]),
        }
    }

    /// `p` relative to the foreground box and its max norm (1 on the box's surface).
    fn relative(&self, p: [f32; 3]) -> ([f32; 3], f32) {
        let x: [f32; 3] = std::array::from_fn(|i| (p[i] - self.centre[i]) / self.half[i]);
        let n = x.iter().fold(0.0_f32, |m, v| m.max(v.abs()));
        (x, n)
    }

    fn contract_and_stretch(&self, p: [f32; 3]) -> ([f32; 3], f32) {
        let (x, n) = self.relative(p);
        if n <= 1.0 {
            return (x, 1.0);
        }
        let s = (2.0 - 1.0 / n) / n;
        (x.map(|v| v * s), n * n)
    }

    fn backward(&self, p: [f32; 3], g: [f32; 3]) -> [f32; 3] {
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

    fn min_half(&self) -> f32 {
        self.half.iter().copied().fold(f32::INFINITY, f32::min)
    }

    /// The stretch at the point that contracts to `q`: `|x|_inf = 1 / (2 - |q|_inf)` outside.
    fn stretch_of_contracted(q: [f32; 3]) -> f32 {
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
    fn foreground(&self) -> Aabb {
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
    fn camera(&self, p: [f32; 3]) -> Option<([f32; 3], f32)> {
        let d: [f32; 3] = std::array::from_fn(|i| p[i] - self.origin[i]);
        let c: [f32; 3] = std::array::from_fn(|r| (0..3).map(|k| self.rotation[r][k] * d[k]).sum());
        let z = -c[2];
        (z >= self.near).then_some((c, z))
    }

    fn contract_and_stretch(&self, p: [f32; 3]) -> ([f32; 3], f32) {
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
    fn stretch_of_contracted(q: [f32; 3]) -> f32 {
        if q[2] <= -2.0 {
            return 1.0;
        }
        let r = 4.0 / (2.0 - q[2]).max(MIN_DEPTH_LEFT);
        r * r
    }

    fn backward(&self, p: [f32; 3], g: [f32; 3]) -> [f32; 3] {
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
    fn min_half(&self) -> f32 {
        match &self.map {
            Map::Box(m) => m.min_half(),
            Map::Perspective(m) => 0.25 * m.near,
        }
    }
}

/// A grid of `res^3` cells over a box: each cell's decayed maximum density, and whether it is
/// occupied (worth sampling). Its fields are private: a grid is always consistent (as many
/// cells as `resolution^3`, a bounded resolution, a finite box).
#[derive(Debug, Clone, PartialEq)]
pub struct OccupancyGrid {
    aabb: Aabb,
    resolution: usize,
    density: Vec<f32>,
    occupied: Vec<bool>,
    threshold: f32,
    /// Per block of [`BLOCK`]^3 cells (x fastest, `blocks_per_side()` a side, the last
    /// blocks cut at the grid's edge): whether any of its cells is occupied. Marching
    /// crosses an empty block in one go.
    blocks: Vec<bool>,
}

/// Cells per side of the blocks an empty stretch of a march is skipped by.
const BLOCK: usize = 4;

impl OccupancyGrid {
    /// A grid with every cell occupied (nothing is known yet). `threshold` is the density
    /// whose opacity over one marching step is 0.01 in instant-ngp's rule: `0.01 / step`.
    ///
    /// # Errors
    /// [`RenderError::Invalid`] for a resolution outside `1..=`[`MAX_OCCUPANCY_RESOLUTION`],
    /// a box that is not finite with `min < max`, or a threshold that is negative or NaN.
    pub fn new(aabb: Aabb, resolution: usize, threshold: f32) -> Result<Self, RenderError> {
        Aabb::new(aabb.min, aabb.max)?;
        if !(1..=MAX_OCCUPANCY_RESOLUTION).contains(&resolution) {
            return Err(RenderError::Invalid(format!(
                "occupancy resolution {resolution}: must lie in 1..={MAX_OCCUPANCY_RESOLUTION}"
            )));
        }
        if threshold.is_nan() || threshold < 0.0 {
            return Err(RenderError::Invalid(format!(
                "occupancy threshold {threshold}: must be >= 0"
            )));
        }
        let n = resolution.pow(3);
        let mut grid = Self {
            aabb,
            resolution,
            density: vec![f32::INFINITY; n],
            occupied: vec![true; n],
            threshold,
            blocks: Vec::new(),
        };
        grid.refresh_blocks();
        Ok(grid)
    }

    fn blocks_per_side(&self) -> usize {
        self.resolution.div_ceil(BLOCK)
    }

    /// Recomputes `blocks` from `occupied`.
    fn refresh_blocks(&mut self) {
        let (r, b) = (self.resolution, self.blocks_per_side());
        self.blocks = vec![false; b.pow(3)];
        for (c, _) in self.occupied.iter().enumerate().filter(|(_, o)| **o) {
            let [x, y, z] = [c % r, (c / r) % r, c / (r * r)].map(|i| i / BLOCK);
            self.blocks[x + b * (y + b * z)] = true;
        }
    }

    /// The grid with a saved state: the density estimates and occupied flags, one per cell.
    ///
    /// # Errors
    /// [`RenderError::Invalid`] when the counts differ from the cells or a density is NaN.
    pub fn with_state(
        mut self,
        density: Vec<f32>,
        occupied: Vec<bool>,
    ) -> Result<Self, RenderError> {
        let n = self.density.len();
        if density.len() != n || occupied.len() != n {
            return Err(RenderError::Invalid(format!(
                "the occupancy grid has {n} cells, the state {} densities and {} flags",
                density.len(),
                occupied.len()
            )));
        }
        if density.iter().any(|d| d.is_nan()) {
            return Err(RenderError::Invalid(
                "the occupancy grid's state holds NaN densities".into(),
            ));
        }
        self.density = density;
        self.occupied = occupied;
        self.refresh_blocks();
        Ok(self)
    }

    /// The box.
    pub fn aabb(&self) -> Aabb {
        self.aabb
    }

    /// Cells per side.
    pub fn resolution(&self) -> usize {
        self.resolution
    }

    /// Per cell (x fastest): the running density estimate.
    pub fn density(&self) -> &[f32] {
        &self.density
    }

    /// Per cell: occupied.
    pub fn occupied(&self) -> &[bool] {
        &self.occupied
    }

    /// Density above which a cell is occupied.
    pub fn threshold(&self) -> f32 {
        self.threshold
    }

    /// The cell holding `p`, if inside.
    pub fn cell_of(&self, p: [f32; 3]) -> Option<usize> {
        let r = self.resolution;
        self.cell_indices(p).map(|[x, y, z]| x + r * (y + r * z))
    }

    /// The depths `[lo, hi)` along `ray` over which [`Self::cell_of`] of `ray.at(t)` is
    /// certainly `cell`, rounding included: the ray's span in the cell, shrunk on every
    /// axis by a margin that bounds the rounding of `ray.at` and of `cell_of` (in f32, for
    /// the ray's origin and the box's extent). Empty (`lo >= hi`) where rounding could reach
    /// across the cell, e.g. for a camera very far from the box.
    pub fn certain_interval(&self, ray: &Ray, cell: usize) -> (f32, f32) {
        let r = self.resolution;
        let k = [cell % r, (cell / r) % r, cell / (r * r)];
        self.ray_cells(ray).certain_interval(k, k.map(|i| i + 1))
    }

    /// The cell holding `p` as indices along x, y and z, if inside ([`Self::cell_of`]).
    fn cell_indices(&self, p: [f32; 3]) -> Option<[usize; 3]> {
        let r = self.resolution;
        let mut idx = [0usize; 3];
        for i in 0..3 {
            let u = (p[i] - self.aabb.min[i]) / (self.aabb.max[i] - self.aabb.min[i]);
            if !(0.0..1.0).contains(&u) {
                return None;
            }
            idx[i] = ((u * r as f32) as usize).min(r - 1);
        }
        Some(idx)
    }

    /// What [`RayCells::certain_interval`] needs of `ray`, once per ray.
    fn ray_cells(&self, ray: &Ray) -> RayCells {
        let mut usable = true;
        let axes = std::array::from_fn(|i| {
            let (min, max) = (f64::from(self.aabb.min[i]), f64::from(self.aabb.max[i]));
            let (o, d) = (f64::from(ray.origin[i]), f64::from(ray.direction[i]));
            // `cell_of` works with g = (p - min) / (max - min) * r. A computed p is off by a
            // few units in the last place of |origin| + |p|, so g by that in cells, plus
            // the rounding of g's own three operations: 1e-6 is 8 units of f32's last place.
            let cells_per_unit = self.resolution as f64 / (max - min);
            let scale = o.abs() + min.abs().max(max.abs());
            let margin = 1e-4 + 1e-6 * scale * cells_per_unit;
            usable &= margin < 0.25 && d.is_finite();
            AxisCells {
                offset: (o - min) * cells_per_unit,
                // `origin + t * 0` is `origin` exactly: that axis's index never changes.
                inverse_slope: if d == 0.0 {
                    0.0
                } else {
                    1.0 / (d * cells_per_unit)
                },
                margin,
            }
        });
        RayCells { axes, usable }
    }

    /// The cells of `k`'s block if the whole block is empty, else `k` alone: as the
    /// first and one past the last cell along each axis.
    fn empty_span(&self, k: [usize; 3]) -> ([usize; 3], [usize; 3]) {
        let b = self.blocks_per_side();
        let [x, y, z] = k.map(|i| i / BLOCK);
        if self.blocks[x + b * (y + b * z)] {
            (k, k.map(|i| i + 1))
        } else {
            let from = [x, y, z].map(|i| i * BLOCK);
            (from, from.map(|i| (i + BLOCK).min(self.resolution)))
        }
    }

    /// One random point per cell (from `rng`), row-major like the cells.
    pub fn sample_points(&self, rng: &mut ChaCha8Rng) -> Vec<[f32; 3]> {
        let r = self.resolution;
        let size: [f32; 3] =
            std::array::from_fn(|i| (self.aabb.max[i] - self.aabb.min[i]) / r as f32);
        (0..r.pow(3))
            .map(|c| {
                let v = [c % r, (c / r) % r, c / (r * r)];
                std::array::from_fn(|i| {
                    self.aabb.min[i] + (v[i] as f32 + rng.random::<f32>()) * size[i]
                })
            })
            .collect()
    }

    /// Folds in new densities (one per cell, from [`Self::sample_points`]): the estimate
    /// becomes `max(decay * old, new)` and a cell is occupied when it exceeds
    /// `min(threshold, mean estimate)`. Returns the occupied fraction.
    ///
    /// # Errors
    /// [`RenderError::Invalid`] when the count differs from the cells; a NaN density is
    /// [`RenderError::NonFinite`].
    pub fn update(&mut self, densities: &[f32], decay: f32) -> Result<f32, RenderError> {
        if densities.len() != self.density.len() {
            return Err(RenderError::Invalid(format!(
                "{} densities for {} cells",
                densities.len(),
                self.density.len()
            )));
        }
        if let Some(i) = densities.iter().position(|d| d.is_nan()) {
            return Err(RenderError::NonFinite {
                what: "occupancy density",
                ray: i,
                sample: 0,
                value: f32::NAN,
            });
        }
        for (old, &new) in self.density.iter_mut().zip(densities) {
            let decayed = if old.is_finite() { *old * decay } else { 0.0 };
            *old = decayed.max(new);
        }
        let mean =
            self.density.iter().map(|&d| f64::from(d)).sum::<f64>() / self.density.len() as f64;
        let cut = self.threshold.min(mean as f32);
        let mut count = 0;
        for (o, &d) in self.occupied.iter_mut().zip(&self.density) {
            *o = d > cut;
            count += usize::from(*o);
        }
        self.refresh_blocks();
        Ok(count as f32 / self.occupied.len() as f32)
    }

    /// The occupied fraction.
    pub fn occupancy(&self) -> f32 {
        self.occupied.iter().filter(|&&o| o).count() as f32 / self.occupied.len() as f32
    }
}

/// How rays are marched through an occupancy grid. Built by [`Marcher::new`], which bounds
/// the work per ray: at most [`MAX_STEPS_PER_DIAGONAL`] steps across the box and
/// [`MAX_MARCH_SAMPLES`] samples.
#[derive(Debug, Clone, PartialEq)]
pub struct Marcher {
    grid: OccupancyGrid,
    step: f32,
    max_samples: usize,
    dense: bool,
    contraction: Option<Contraction>,
    cone: f32,
}

impl Marcher {
    /// Marching through `grid` at `step` (model units), at most `max_samples` per ray.
    ///
    /// # Errors
    /// [`RenderError::Invalid`] for a step that is not finite and positive, one so small
    /// that the box's diagonal takes more than [`MAX_STEPS_PER_DIAGONAL`] steps, or
    /// `max_samples` outside `1..=`[`MAX_MARCH_SAMPLES`].
    pub fn new(grid: OccupancyGrid, step: f32, max_samples: usize) -> Result<Self, RenderError> {
        let diagonal = grid.aabb.diagonal();
        if !(step.is_finite() && step > 0.0) {
            return Err(RenderError::Invalid(format!(
                "march step {step}: must be finite and > 0"
            )));
        }
        if diagonal / step > MAX_STEPS_PER_DIAGONAL {
            return Err(RenderError::Invalid(format!(
                "march step {step}: the box's diagonal {diagonal} would take more than {MAX_STEPS_PER_DIAGONAL} steps"
            )));
        }
        if !(1..=MAX_MARCH_SAMPLES).contains(&max_samples) {
            return Err(RenderError::Invalid(format!(
                "max_samples {max_samples}: must lie in 1..={MAX_MARCH_SAMPLES}"
            )));
        }
        Ok(Self {
            grid,
            step,
            max_samples,
            dense: false,
            contraction: None,
            cone: 0.0,
        })
    }

    /// Marching through unbounded space: `grid` over [`CONTRACTED_CUBE`] holds contracted
    /// points, samples run from `near` to `far` with steps of `max(step, cone x distance)`
    /// (instant-ngp's cone marching: a pixel's footprint grows with distance) but at most
    /// one grid cell, both measured in the contracted cube (so steps outside the foreground
    /// grow with the square of the distance, as samples even in disparity).
    ///
    /// # Errors
    /// As [`Marcher::new`], and [`RenderError::Invalid`] for a grid not over the cube or a
    /// cone that is not finite and in `(0, 1]`.
    pub fn contracted(
        grid: OccupancyGrid,
        contraction: Contraction,
        step: f32,
        cone: f32,
        max_samples: usize,
    ) -> Result<Self, RenderError> {
        if grid.aabb != CONTRACTED_CUBE {
            return Err(RenderError::Invalid(format!(
                "a contracted occupancy grid must cover {CONTRACTED_CUBE:?}, not {:?}",
                grid.aabb
            )));
        }
        if !(cone.is_finite() && cone > 0.0 && cone <= 1.0) {
            return Err(RenderError::Invalid(format!(
                "cone {cone}: must be finite and in (0, 1]"
            )));
        }
        let f = contraction.foreground();
        let f = Aabb::new(f.min, f.max)?;
        if f.diagonal() / step > MAX_STEPS_PER_DIAGONAL || !(step.is_finite() && step > 0.0) {
            return Err(RenderError::Invalid(format!(
                "march step {step}: must be finite, > 0 and at least 1/{MAX_STEPS_PER_DIAGONAL} of the foreground's diagonal {}",
                f.diagonal()
            )));
        }
        let mut m = Self::new(grid, 1.0, max_samples)?;
        m.step = step;
        m.contraction = Some(contraction);
        m.cone = cone;
        Ok(m)
    }

    /// The contraction, for a marcher through unbounded space.
    pub fn contraction(&self) -> Option<&Contraction> {
        self.contraction.as_ref()
    }

    /// The cone factor of unbounded marching (0 for a bounded box).
    pub fn cone(&self) -> f32 {
        self.cone
    }

    /// Where the field and the grid see the world point `p`: contracted for unbounded
    /// marching, else `p` itself.
    pub fn field_point(&self, p: [f32; 3]) -> [f32; 3] {
        self.contraction.map_or(p, |c| c.contract(p))
    }

    /// The grid.
    pub fn grid(&self) -> &OccupancyGrid {
        &self.grid
    }

    /// Folds the field's densities at `points` (the grid's [`OccupancyGrid::sample_points`])
    /// into the grid in the march's measure, and returns the occupied fraction. In NDC a
    /// density is scaled by [`Contraction::stretch_of_contracted`]: a march step of the same
    /// contracted length covers that much more of the world far away, so a far wall is
    /// opaque at a density a near one is not. Without it fern's first update emptied its
    /// background (the loss jumped from 0.020 to 0.109 at step 17 without appearance codes);
    /// with it fern scored 24.98 dB in 10 minutes against 24.73.
    ///
    /// The box contraction keeps the plain density, as measured: scaled, its shell (whose
    /// stretch reaches 10^12 at the cube's surface) dominated the mean the cut falls back
    /// to and the cut emptied the foreground (lab360: 13 dB held-out at step 500); scaled
    /// with the fallback over the foreground's cells only, lab360's early loss jump went
    /// but the held-out scores at equal steps moved +0.14 dB (lab360), -0.80 dB (statue)
    /// and -0.33 dB (clubroom), with 15-20% more samples per ray.
    ///
    /// # Errors
    /// As [`OccupancyGrid::update`]; [`RenderError::Invalid`] when `points` and `densities`
    /// differ in length.
    pub fn update_grid(
        &mut self,
        points: &[[f32; 3]],
        mut densities: Vec<f32>,
        decay: f32,
    ) -> Result<f32, RenderError> {
        if points.len() != densities.len() {
            return Err(RenderError::Invalid(format!(
                "{} densities for {} points",
                densities.len(),
                points.len()
            )));
        }
        if let Some(c) = self.contraction.filter(Contraction::is_perspective) {
            for (d, &q) in densities.iter_mut().zip(points) {
                *d *= c.stretch_of_contracted(q);
            }
        }
        self.grid.update(&densities, decay)
    }

    /// The grid, to update it.
    pub fn grid_mut(&mut self) -> &mut OccupancyGrid {
        &mut self.grid
    }

    /// Step between samples, in model units.
    pub fn step(&self) -> f32 {
        self.step
    }

    /// At most this many samples per ray.
    pub fn max_samples(&self) -> usize {
        self.max_samples
    }

    /// Whether the grid is ignored (every step inside the box sampled: the dense reference).
    pub fn dense(&self) -> bool {
        self.dense
    }

    /// Ignore the grid, or not.
    pub fn set_dense(&mut self, dense: bool) {
        self.dense = dense;
    }

    /// The depths `t` along `ray` of the samples in occupied cells, and the interval in `t`
    /// each stands for. Inside a box: at centres of steps of `step` world units inside the
    /// box and `[near, far]`; unbounded: from `near` to `far` with growing steps. The first
    /// step is jittered by `rng` when given.
    pub fn samples(
        &self,
        ray: &Ray,
        near: f32,
        far: f32,
        rng: Option<&mut ChaCha8Rng>,
    ) -> (Vec<f32>, Vec<f32>) {
        let mut state = self.start(ray, near, far, rng);
        let (mut t, mut dts) = (Vec::new(), Vec::new());
        self.advance(ray, &mut state, usize::MAX, &mut t, &mut dts);
        (t, dts)
    }

    /// The start of a march along `ray` that [`Marcher::advance`] continues a few samples
    /// at a time (inference stops a ray once it is opaque, so planning all of it would be
    /// wasted); together they give exactly [`Marcher::samples`].
    pub fn start(
        &self,
        ray: &Ray,
        near: f32,
        far: f32,
        rng: Option<&mut ChaCha8Rng>,
    ) -> MarchState {
        let jitter = rng.map_or(0.5, |r| r.random::<f32>());
        let done = MarchState {
            t: 0.0,
            end: 0.0,
            dt: 0.0,
            steps_left: 0,
            given: 0,
        };
        let norm = ray.direction_norm();
        match self.contraction {
            Some(c) => {
                if !(near < far && norm > 0.0 && norm.is_finite()) {
                    return done;
                }
                let t =
                    near + jitter * self.contracted_step(&c, ray, near, c.stretch(ray.at(near)));
                MarchState {
                    t,
                    end: far,
                    dt: 0.0,
                    steps_left: 4 * MAX_STEPS_PER_DIAGONAL as usize,
                    given: 0,
                }
            }
            None => {
                let dt = self.step / norm;
                let Some((t0, t1)) = self.grid.aabb.ray_interval(ray) else {
                    return done;
                };
                let (start, end) = (t0.max(near), t1.min(far));
                if !(start < end && dt > 0.0 && dt.is_finite()) {
                    return done;
                }
                // Bounded even where `t += dt` no longer moves `t` (a far camera in f32); the
                // margin covers the rounding of the running sum, so that ordinary rays stop
                // at `end`.
                let steps = (1.125 * ((end - start) / dt).ceil() + 4.0)
                    .min(4.0 * MAX_STEPS_PER_DIAGONAL) as usize;
                MarchState {
                    t: start + jitter * dt,
                    end,
                    dt,
                    steps_left: steps,
                    given: 0,
                }
            }
        }
    }

    /// Appends up to `limit` more samples of the march `state` to `t` and `dts` (as
    /// [`Marcher::samples`] gives them). Nothing is appended once the march is over.
    pub fn advance(
        &self,
        ray: &Ray,
        state: &mut MarchState,
        limit: usize,
        t: &mut Vec<f32>,
        dts: &mut Vec<f32>,
    ) {
        let mut added = 0;
        let mut skip = None;
        while state.steps_left > 0 && added < limit {
            state.steps_left -= 1;
            if state.t >= state.end || state.t.is_nan() || state.given >= self.max_samples {
                state.steps_left = 0;
                break;
            }
            let (occupied, dt) = match &self.contraction {
                Some(c) => {
                    let (q, stretch) = c.contract_and_stretch(ray.at(state.t));
                    let dt = self.contracted_step(c, ray, state.t, stretch);
                    (
                        self.grid.cell_of(q).is_some_and(|i| self.grid.occupied[i]),
                        dt,
                    )
                }
                None => {
                    let r = self.grid.resolution;
                    let cell = self.grid.cell_indices(ray.at(state.t));
                    let occupied =
                        cell.is_some_and(|[x, y, z]| self.grid.occupied[x + r * (y + r * z)]);
                    if let (Some(k), false) = (cell, occupied || self.dense) {
                        let cells = skip.get_or_insert_with(|| self.grid.ray_cells(ray));
                        let (from, to) = self.grid.empty_span(k);
                        Self::skip_empty(cells, state, from, to);
                        continue;
                    }
                    (occupied, state.dt)
                }
            };
            if self.dense || occupied {
                t.push(state.t);
                dts.push(dt);
                state.given += 1;
                added += 1;
            }
            let next = state.t + dt;
            if self.contraction.is_some() && next <= state.t {
                state.steps_left = 0;
                break;
            }
            state.t = next;
        }
    }

    /// A box march's steps from `state.t`, which lies in an empty cell of the empty cells
    /// `from..to` (per axis), on through them: the same running sum `t += dt` and step
    /// count as testing each step's cell, without the tests, while `t` lies where those
    /// cells are certain ([`OccupancyGrid::certain_interval`]). Leaves `state` at the first
    /// step to test.
    fn skip_empty(cells: &RayCells, state: &mut MarchState, from: [usize; 3], to: [usize; 3]) {
        state.t += state.dt;
        let (lo, hi) = cells.certain_interval(from, to);
        if state.t < lo {
            return;
        }
        let end = state.end.min(hi);
        while state.steps_left > 0 && state.t < end {
            state.steps_left -= 1;
            state.t += state.dt;
        }
    }

    /// An unbounded march's step at depth `t` where the contraction stretches by `stretch`:
    /// one cell of the contracted cube, as a world length at the foreground's scale. A step
    /// is `max(step, cone x distance)` but at most a cell, in the foreground's measure;
    /// outside the foreground it stretches as the contraction squeezes, so that every cell
    /// of the shell gets as many samples as one of the foreground.
    fn contracted_step(&self, c: &Contraction, ray: &Ray, t: f32, stretch: f32) -> f32 {
        let norm = ray.direction_norm();
        let cell = (4.0 / self.grid.resolution as f32 * c.min_half()).max(self.step);
        (self.cone * t * norm).clamp(self.step, cell) * stretch / norm
    }
}

/// Where a ray's march stands ([`Marcher::start`], [`Marcher::advance`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MarchState {
    /// The next depth to test.
    t: f32,
    /// Where the march ends.
    end: f32,
    /// The step inside a box (unbounded steps grow with depth).
    dt: f32,
    /// Steps it may still take.
    steps_left: usize,
    /// Samples it has given.
    given: usize,
}

impl MarchState {
    /// Whether the march is over (no more samples will come).
    pub fn done(&self) -> bool {
        self.steps_left == 0
    }
}

/// A ray in a grid's cell coordinates along one axis ([`OccupancyGrid::ray_cells`]):
/// `g(t) = offset + t / inverse_slope` cells, and the margin in cells that covers f32
/// rounding.
#[derive(Debug, Clone, Copy)]
struct AxisCells {
    offset: f64,
    /// `0` for an axis the ray does not move along.
    inverse_slope: f64,
    margin: f64,
}

/// A ray in a grid's cell coordinates ([`OccupancyGrid::ray_cells`]).
struct RayCells {
    axes: [AxisCells; 3],
    /// False where rounding could reach across a cell: nothing is certain.
    usable: bool,
}

impl RayCells {
    /// The depths over which the ray is certainly in the cells `from[i]..to[i]` along
    /// each axis `i` ([`OccupancyGrid::certain_interval`] for one cell).
    fn certain_interval(&self, from: [usize; 3], to: [usize; 3]) -> (f32, f32) {
        if !self.usable {
            return (0.0, 0.0);
        }
        let (mut lo, mut hi) = (f64::NEG_INFINITY, f64::INFINITY);
        for ((axis, &from), &to) in self.axes.iter().zip(&from).zip(&to) {
            if axis.inverse_slope == 0.0 {
                continue;
            }
            let g0 = from as f64 + axis.margin - axis.offset;
            let g1 = to as f64 - axis.margin - axis.offset;
            let (t0, t1) = (g0 * axis.inverse_slope, g1 * axis.inverse_slope);
            lo = lo.max(t0.min(t1));
            hi = hi.min(t0.max(t1));
        }
        // The bounds' own rounding to f32 goes inward.
        let (lo32, hi32) = (lo as f32, hi as f32);
        (
            if f64::from(lo32) < lo {
                lo32.next_up()
            } else {
                lo32
            },
            if f64::from(hi32) > hi {
                hi32.next_down()
            } else {
                hi32
            },
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nerf_pose::pose_spherical;
    use rand::SeedableRng;

    #[test]
    fn box_intervals() {
        let b = Aabb {
            min: [-1.0; 3],
            max: [1.0; 3],
        };
        let ray = Ray {
            origin: [0.0, 0.0, -5.0],
            direction: [0.0, 0.0, 2.0],
        };
        assert_eq!(b.ray_interval(&ray), Some((2.0, 3.0)));
        let miss = Ray {
            origin: [3.0, 0.0, -5.0],
            direction: [0.0, 0.0, 1.0],
        };
        assert_eq!(b.ray_interval(&miss), None);
    }

    #[test]
    fn bounds_of_inward_cameras_hold_the_centre_and_not_the_cameras() {
        let k = Intrinsics::pinhole(50.0, 50.0, 25.0, 25.0, 50, 50);
        let cameras: Vec<_> = (0..24)
            .map(|i| (pose_spherical(15.0 * f64::from(i), -30.0, 4.0), k))
            .collect();
        let b = scene_bounds(&cameras, 2.0, 6.0, 0.5).unwrap();
        for i in 0..3 {
            assert!(b.min[i] < -0.5 && b.max[i] > 0.5, "{b:?}");
            assert!(b.max[i] - b.min[i] < 6.0, "{b:?}");
        }
        assert!(scene_bounds(&[], 2.0, 6.0, 0.5).is_err());
    }

    #[test]
    fn marching_skips_empty_cells_and_updates_decay() {
        let aabb = Aabb {
            min: [-1.0; 3],
            max: [1.0; 3],
        };
        let mut grid = OccupancyGrid::new(aabb, 4, 1.0).unwrap();
        // Only cells with x >= 0.5 dense.
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let pts = grid.sample_points(&mut rng);
        let dens: Vec<f32> = pts
            .iter()
            .map(|p| if p[0] >= 0.5 { 10.0 } else { 0.0 })
            .collect();
        let frac = grid.update(&dens, 0.95).unwrap();
        assert!((frac - 0.25).abs() < 1e-6, "{frac}");
        let mut marcher = Marcher::new(grid.clone(), 0.01, 10_000).unwrap();
        let ray = Ray {
            origin: [-3.0, 0.1, 0.1],
            direction: [2.0, 0.0, 0.0],
        };
        let (t, dt) = marcher.samples(&ray, 0.1, 10.0, None);
        assert!(dt.iter().all(|dt| (dt - 0.005).abs() < 1e-7));
        assert_eq!(dt.len(), t.len());
        assert!(
            t.iter().all(|&t| ray.at(t)[0] >= 0.5 - 1e-5),
            "{:?}",
            &t[..3]
        );
        assert_eq!(t.len(), 50);
        marcher.set_dense(true);
        assert_eq!(marcher.samples(&ray, 0.1, 10.0, None).0.len(), 200);
        // Decay: with zero density the estimate falls and the cells empty out.
        let zeros = vec![0.0; 64];
        for _ in 0..100 {
            grid.update(&zeros, 0.9).unwrap();
        }
        assert!(grid.density.iter().all(|&d| d < 1.0));
        assert!(grid.update(&[0.0; 3], 0.9).is_err());
    }

    #[test]
    fn ndc_grids_hold_density_per_foreground_length_and_boxes_the_density() {
        let fg = Aabb::new([-1.0; 3], [1.0; 3]).unwrap();
        let grid = OccupancyGrid::new(CONTRACTED_CUBE, 4, 0.01).unwrap();
        let points = grid.sample_points(&mut ChaCha8Rng::seed_from_u64(3));
        // 0.002 everywhere but 0.03 in the 16 cells of the nearest layer.
        let raw: Vec<f32> = points
            .iter()
            .map(|q| if q[2] < -1.0 { 0.03 } else { 0.002 })
            .collect();
        let mut ndc = Marcher::contracted(grid.clone(), perspective(), 0.01, 0.02, 64).unwrap();
        assert!(ndc.update_grid(&points[1..], raw.clone(), 0.5).is_err());
        ndc.update_grid(&points, raw.clone(), 0.5).unwrap();
        // Depth z / near = 4 / (2 - q_z): a step there covers (z / near)^2 times its length
        // at the near plane. The mean is far above the threshold, so the cut is 0.01.
        for (i, q) in points.iter().enumerate() {
            let per_length = raw[i] * (4.0 / (2.0 - q[2])).powi(2);
            assert_eq!(ndc.grid().occupied()[i], per_length > 0.01, "{q:?}");
        }
        // At the lower density the second layer (stretch under 4) is empty, the last layer
        // (over 7) occupied.
        for (q, &o) in points.iter().zip(ndc.grid().occupied()) {
            assert!(!(-1.0..0.0).contains(&q[2]) || !o, "{q:?}");
            assert!(q[2] < 1.0 || o, "{q:?}");
        }
        // The box contraction compares the density itself: only the nearest layer.
        let mut boxed = Marcher::contracted(grid, Contraction::new(fg), 0.01, 0.02, 64).unwrap();
        boxed.update_grid(&points, raw, 0.5).unwrap();
        for (q, &o) in points.iter().zip(boxed.grid().occupied()) {
            assert_eq!(o, q[2] < -1.0, "{q:?}");
        }
    }

    #[test]
    fn constructors_refuse_what_would_loop_or_allocate_without_bound() {
        let aabb = Aabb::new([-1.0; 3], [1.0; 3]).unwrap();
        assert!(OccupancyGrid::new(aabb, 0, 1.0).is_err());
        assert!(OccupancyGrid::new(aabb, MAX_OCCUPANCY_RESOLUTION + 1, 1.0).is_err());
        assert!(OccupancyGrid::new(aabb, 2, f32::NAN).is_err());
        assert!(Aabb::new([0.0; 3], [0.0, 1.0, 1.0]).is_err());
        assert!(Aabb::new([f32::NEG_INFINITY; 3], [1.0; 3]).is_err());
        let grid = OccupancyGrid::new(aabb, 2, 1.0).unwrap();
        for step in [0.0, -1.0, f32::NAN, f32::INFINITY, 1e-9] {
            assert!(Marcher::new(grid.clone(), step, 16).is_err(), "{step}");
        }
        assert!(Marcher::new(grid.clone(), 0.1, 0).is_err());
        assert!(
            grid.clone()
                .with_state(vec![0.0; 7], vec![true; 8])
                .is_err()
        );
        // A camera so far away that `t += dt` cannot move `t` in f32: still terminates.
        let m = Marcher::new(grid, 1e-4 * 3f32.sqrt(), 16).unwrap();
        let far = Ray {
            origin: [-1e7, 0.0, 0.0],
            direction: [1.0, 0.0, 0.0],
        };
        let (t, _) = m.samples(&far, 0.0, 2e7, None);
        assert!(t.len() <= 16);
    }

    #[test]
    fn contraction_keeps_the_foreground_and_squeezes_infinity_into_the_cube() {
        let fg = Aabb::new([-1.0, -2.0, 0.0], [1.0, 2.0, 4.0]).unwrap();
        let c = Contraction::new(fg);
        assert_eq!(c.foreground(), fg);
        // Inside: the box's own coordinates in [-1, 1].
        assert_eq!(c.contract([0.5, 1.0, 2.0]), [0.5, 0.5, 0.0]);
        assert_eq!(c.contract([1.0, 2.0, 4.0]), [1.0, 1.0, 1.0]);
        // Outside: continuous at the surface, monotone, below 2 even very far away.
        let along = |s: f32| c.contract([s, 0.0, 2.0])[0];
        assert!((along(1.0 + 1e-4) - 1.0).abs() < 1e-3);
        let mut last = 1.0;
        for s in [1.5, 3.0, 10.0, 1e3, 1e6, 1e30] {
            let v = along(s);
            assert!(v > last && v < 2.0 + 1e-6, "{s}: {v}");
            last = v;
        }
        assert!((along(3.0) - (2.0 - 1.0 / 3.0)).abs() < 1e-6);
        assert!((c.stretch([10.0, 0.0, 2.0]) - 100.0).abs() < 1e-3);
        assert_eq!(c.stretch([0.0, 0.0, 2.0]), 1.0);
        stretch_of_contracted_is_the_stretch(
            &c,
            &[[0.5, 1.0, 2.0], [10.0, 0.0, 2.0], [-3.0, 7.0, 40.0]],
        );
    }

    /// `stretch_of_contracted(contract(p))` is `stretch(p)` at each of `points`.
    fn stretch_of_contracted_is_the_stretch(c: &Contraction, points: &[[f32; 3]]) {
        for &p in points {
            let (q, stretch) = c.contract_and_stretch(p);
            let back = c.stretch_of_contracted(q);
            assert!(
                (back - stretch).abs() <= 1e-3 * stretch,
                "{p:?}: {back} against {stretch}"
            );
        }
    }

    /// The contraction's backward against central differences, inside the box and out
    /// along each axis.
    #[test]
    fn contraction_backward_matches_finite_differences() {
        let c = Contraction::new(Aabb::new([-1.0, 0.0, 1.0], [1.0, 2.0, 5.0]).unwrap());
        let g = [0.3_f32, -0.7, 0.5];
        let loss = |p: [f32; 3]| -> f64 {
            let q = c.contract(p);
            (0..3).map(|i| f64::from(q[i]) * f64::from(g[i])).sum()
        };
        for p in [
            [0.2, 1.1, 3.0],
            [4.0, 1.5, 2.0],
            [-0.3, -6.0, 3.5],
            [0.5, 1.0, 40.0],
            [-9.0, 7.0, -11.0],
        ] {
            let analytic = c.backward(p, g);
            for k in 0..3 {
                let h = 1e-2_f32 * p[k].abs().max(1.0);
                let (mut a, mut b) = (p, p);
                a[k] += h;
                b[k] -= h;
                let numeric = (loss(a) - loss(b)) / f64::from(2.0 * h);
                assert!(
                    (numeric - f64::from(analytic[k])).abs() < 2e-3 * (1.0 + numeric.abs()),
                    "{p:?} axis {k}: {numeric} vs {}",
                    analytic[k]
                );
            }
        }
    }

    /// A reference camera at (1, 2, 3) looking along world +x (OpenGL: -z is forward), with
    /// focal lengths over half sizes 1.5 and 2.
    fn perspective() -> Contraction {
        // Columns: camera x = world -y, camera y = world z, camera z = world -x.
        let c2w = [[0.0, 0.0, -1.0], [-1.0, 0.0, 0.0], [0.0, 1.0, 0.0]];
        Contraction::perspective(c2w, [1.0, 2.0, 3.0], [1.5, 2.0], 0.5).unwrap()
    }

    /// The perspective map: the near plane's centre at the cube's front, depth to infinity
    /// towards its back, evenly in disparity, the frustum's edge at `2 / m`, points behind
    /// the near plane outside, and its stretch and foreground.
    #[test]
    fn perspective_contraction_is_ndc() {
        let c = perspective();
        let at = |depth: f32, right: f32, up: f32| [1.0 + depth, 2.0 - right, 3.0 + up];
        let q = c.contract(at(0.5, 0.0, 0.0));
        assert!(
            q.iter()
                .zip([0.0, 0.0, -2.0])
                .all(|(a, b)| (a - b).abs() < 1e-6),
            "{q:?}"
        );
        assert!((c.contract(at(1e6, 0.0, 0.0))[2] - 2.0).abs() < 1e-5);
        // Disparity halfway (depth 2 near) is the cube's middle.
        assert!(c.contract(at(1.0, 0.0, 0.0))[2].abs() < 1e-6);
        // The frustum's right edge (x / z = 1 / 1.5) and top edge (y / z = 1 / 2).
        let q = c.contract(at(3.0, 2.0, 1.5));
        assert!((q[0] - 2.0 / PERSPECTIVE_MARGIN).abs() < 1e-5, "{q:?}");
        assert!((q[1] - 2.0 / PERSPECTIVE_MARGIN).abs() < 1e-5, "{q:?}");
        for behind in [at(0.2, 0.0, 0.0), at(-3.0, 0.0, 0.0), [f32::NAN; 3]] {
            assert!(!CONTRACTED_CUBE.contains(c.contract(behind)), "{behind:?}");
        }
        assert_eq!(c.stretch(at(0.5, 0.0, 0.0)), 1.0);
        assert!((c.stretch(at(2.0, 0.3, 0.0)) - 16.0).abs() < 1e-4);
        stretch_of_contracted_is_the_stretch(
            &c,
            &[at(0.5, 0.0, 0.0), at(2.0, 0.3, 0.0), at(40.0, -9.0, 5.0)],
        );
        let f = c.foreground();
        assert!(f.contains(at(1.0, 0.0, 0.0)) && !f.contains(at(3.0, 0.0, 0.0)));
        assert!(Contraction::perspective([[1.0, 0.0, 0.0]; 3], [0.0; 3], [1.0, 0.0], 1.0).is_err());
    }

    /// The perspective map's backward against central differences.
    #[test]
    fn perspective_backward_matches_finite_differences() {
        let c = perspective();
        let g = [0.3_f32, -0.7, 0.5];
        let loss = |p: [f32; 3]| -> f64 {
            let q = c.contract(p);
            (0..3).map(|i| f64::from(q[i]) * f64::from(g[i])).sum()
        };
        for p in [[1.7, 2.1, 3.2], [4.0, 0.5, 2.0], [11.0, 5.0, -1.0]] {
            let analytic = c.backward(p, g);
            for k in 0..3 {
                let h = 1e-3_f32;
                let (mut a, mut b) = (p, p);
                a[k] += h;
                b[k] -= h;
                let numeric = (loss(a) - loss(b)) / f64::from(2.0 * h);
                assert!(
                    (numeric - f64::from(analytic[k])).abs() < 2e-3 * (1.0 + numeric.abs()),
                    "{p:?} axis {k}: {numeric} vs {}",
                    analytic[k]
                );
            }
        }
        assert_eq!(c.backward([0.0, 2.0, 3.0], g), [0.0; 3]);
    }

    #[test]
    fn contracted_marching_reaches_far_with_growing_bounded_steps() {
        let fg = Aabb::new([-1.0; 3], [1.0; 3]).unwrap();
        let grid = OccupancyGrid::new(CONTRACTED_CUBE, 16, 1.0).unwrap();
        assert!(Marcher::contracted(grid.clone(), Contraction::new(fg), 0.01, 0.0, 64).is_err());
        assert!(Marcher::contracted(grid.clone(), Contraction::new(fg), 0.0, 0.01, 64).is_err());
        let boxed = OccupancyGrid::new(fg, 16, 1.0).unwrap();
        assert!(Marcher::contracted(boxed, Contraction::new(fg), 0.01, 0.01, 64).is_err());
        let m =
            Marcher::contracted(grid, Contraction::new(fg), 0.01, 0.02, MAX_MARCH_SAMPLES).unwrap();
        let ray = Ray {
            origin: [0.0, 0.0, 3.0],
            direction: [0.0, 0.0, -2.0],
        };
        let (t, dt) = m.samples(&ray, 0.05, 1e4, None);
        assert_eq!(t.len(), dt.len());
        assert!(t.len() > 50 && t.len() < 1_000, "{}", t.len());
        assert!(t.windows(2).all(|w| w[1] > w[0]));
        // Every interval at least the step and at least cone x distance (t units: / |d|).
        for (&t, &dt) in t.iter().zip(&dt) {
            assert!(dt * 2.0 >= 0.01 * 0.999, "{dt}");
            assert!(
                dt * 2.0 >= 0.02 * t * 2.0 * 0.999 || dt * 2.0 >= 0.01,
                "{t} {dt}"
            );
        }
        // The last samples lie near the cube's surface: far away in the world.
        let last = ray.at(*t.last().unwrap());
        let q = Contraction::new(fg).contract(last);
        assert!(q[2].abs() > 1.9, "reaches far: {last:?} -> {q:?}");
        // Consecutive samples are spaced by their intervals: no gap, no overlap.
        for i in 1..t.len() {
            assert!((t[i] - t[i - 1] - dt[i - 1]).abs() <= 1e-3 * t[i], "{i}");
        }
        // Outside the foreground every step is its foreground length (cone x distance, at
        // least the step 0.01, at most a cell: 4 / 16 of the half side 1) times the stretch at
        // its sample: so a density times `stretch_of_contracted` is what a step sees, the
        // occupancy grid's measure in contracted space.
        let c = Contraction::new(fg);
        let mut far = 0;
        for (&t, &dt) in t.iter().zip(&dt) {
            let q = c.contract(ray.at(t));
            if q.iter().fold(0.0_f32, |m, v| m.max(v.abs())) > 1.2 {
                let foreground_length = dt * 2.0 / c.stretch_of_contracted(q);
                let expected = (0.02 * t * 2.0).clamp(0.01, 0.25);
                assert!(
                    (foreground_length - expected).abs() < 1e-3 * expected,
                    "{t}: {foreground_length} against {expected}"
                );
                far += 1;
            }
        }
        assert!(far > 10, "{far}");
    }

    /// Marching a few samples at a time (inference) gives exactly the samples of one whole
    /// march, in a box and in contracted space, with a partly occupied grid.
    #[test]
    fn marching_in_rounds_equals_one_march() {
        let fg = Aabb::new([-1.0; 3], [1.0; 3]).unwrap();
        let mut rng = ChaCha8Rng::seed_from_u64(4);
        let mut half = |aabb: Aabb| {
            let mut grid = OccupancyGrid::new(aabb, 8, 1.0).unwrap();
            let pts = grid.sample_points(&mut rng);
            let dens: Vec<f32> = pts
                .iter()
                .map(|p| if p[0] + p[1] > 0.0 { 5.0 } else { 0.0 })
                .collect();
            grid.update(&dens, 0.95).unwrap();
            grid
        };
        let boxed = Marcher::new(half(fg), 0.01, 300).unwrap();
        let contracted =
            Marcher::contracted(half(CONTRACTED_CUBE), Contraction::new(fg), 0.01, 0.02, 300)
                .unwrap();
        for m in [&boxed, &contracted] {
            let mut sampled = 0;
            for i in 0..20 {
                let a = f32::from(i as u8) * 0.3;
                let ray = Ray {
                    origin: [3.0 * a.cos(), 3.0 * a.sin(), 0.3],
                    direction: [-a.cos() + 0.1, -a.sin(), -0.05],
                };
                let whole = m.samples(&ray, 0.1, 50.0, None);
                let mut state = m.start(&ray, 0.1, 50.0, None);
                let (mut t, mut dt) = (Vec::new(), Vec::new());
                while !state.done() {
                    m.advance(&ray, &mut state, 7, &mut t, &mut dt);
                }
                assert_eq!((t, dt), whole, "ray {i}");
                sampled += usize::from(whole.0.len() > 7);
            }
            assert!(
                sampled >= 10,
                "only {sampled} of 20 rays take more than one round"
            );
        }
    }

    /// The march as it was before empty cells were skipped: every step's cell tested.
    fn march_testing_every_step(
        m: &Marcher,
        ray: &Ray,
        mut state: MarchState,
    ) -> (Vec<f32>, Vec<f32>) {
        assert!(m.contraction.is_none());
        let (mut t, mut dts) = (Vec::new(), Vec::new());
        while state.steps_left > 0 {
            state.steps_left -= 1;
            if state.t >= state.end || state.t.is_nan() || state.given >= m.max_samples {
                break;
            }
            let occupied = m
                .grid
                .cell_of(ray.at(state.t))
                .is_some_and(|c| m.grid.occupied[c]);
            if m.dense || occupied {
                t.push(state.t);
                dts.push(state.dt);
                state.given += 1;
            }
            state.t += state.dt;
        }
        (t, dts)
    }

    /// A grid over `[lo, hi]^3` of `r` cells a side with the cells `occupied` picks.
    fn grid_with(lo: f32, hi: f32, r: usize, occupied: impl Fn(usize) -> bool) -> OccupancyGrid {
        let aabb = Aabb::new([lo, lo * 0.5, lo * 2.0], [hi, hi * 1.5, hi * 0.25]).unwrap();
        let density: Vec<f32> = (0..r.pow(3))
            .map(|c| if occupied(c) { 10.0 } else { 0.0 })
            .collect();
        let mut grid = OccupancyGrid::new(aabb, r, 1.0).unwrap();
        grid.update(&density, 0.5).unwrap();
        grid
    }

    proptest::proptest! {
        #![proptest_config(proptest::prelude::ProptestConfig::with_cases(200))]

        /// Skipping empty cells and blocks gives exactly the samples of testing every
        /// step, for grids of random occupancy in a random part, cameras near and far, axis-aligned rays included,
        /// in rounds or at once.
        #[test]
        fn skipping_empty_cells_changes_no_sample(
            seed in 0u64..1_000_000,
            r in 1usize..40,
            fill in 0.0f64..0.6,
            distance in proptest::sample::select(vec![1.5f32, 4.0, 60.0, 3.0e4]),
            step in proptest::sample::select(vec![1e-3f32, 7e-3, 0.05, 0.4]),
            axis in 0usize..4,
            round in 1usize..40,
        ) {
            let mut rng = ChaCha8Rng::seed_from_u64(seed);
            let (lo, hi) = (-1.0 - rng.random::<f32>(), 0.5 + rng.random::<f32>());
            // Occupied cells only inside a random sub-box, so that whole blocks are empty.
            let corner: [usize; 3] = std::array::from_fn(|_| rng.random_range(0..r));
            let size: [usize; 3] = std::array::from_fn(|_| rng.random_range(1..=r));
            let keep: Vec<bool> = (0..r.pow(3))
                .map(|c| {
                    let k = [c % r, (c / r) % r, c / (r * r)];
                    let inside = (0..3).all(|i| (corner[i]..corner[i] + size[i]).contains(&k[i]));
                    inside && rng.random::<f64>() < fill
                })
                .collect();
            let grid = grid_with(lo, hi, r, |c| keep[c]);
            let m = Marcher::new(grid, step, MAX_MARCH_SAMPLES).unwrap();
            let mut dir: [f32; 3] = std::array::from_fn(|_| rng.random::<f32>() - 0.5);
            if axis < 3 {
                // Along one axis exactly, or with the other components tiny.
                for (i, d) in dir.iter_mut().enumerate() {
                    if i != axis {
                        *d = if seed % 2 == 0 { 0.0 } else { *d * 1e-7 };
                    }
                }
            }
            let aim: [f32; 3] = std::array::from_fn(|_| 0.6 * (rng.random::<f32>() - 0.5));
            let ray = Ray {
                origin: std::array::from_fn(|i| aim[i] - distance * dir[i]),
                direction: dir,
            };
            let jitter = ChaCha8Rng::seed_from_u64(seed + 1);
            let start = m.start(&ray, 0.0, 2.0 * distance + 10.0, Some(&mut jitter.clone()));
            let reference = march_testing_every_step(&m, &ray, start);
            let mut state = start;
            let (mut t, mut dt) = (Vec::new(), Vec::new());
            while !state.done() {
                m.advance(&ray, &mut state, round, &mut t, &mut dt);
            }
            proptest::prop_assert_eq!(&(t, dt), &reference);
            let whole = m.samples(&ray, 0.0, 2.0 * distance + 10.0, Some(&mut jitter.clone()));
            proptest::prop_assert_eq!(whole, reference);
        }

        /// Every depth of a cell's certain interval lies in that cell, by `cell_of`.
        #[test]
        fn certain_intervals_hold_only_their_cell(
            seed in 0u64..1_000_000,
            r in 1usize..70,
            distance in proptest::sample::select(vec![1.0f32, 5.0, 300.0, 1.0e5]),
        ) {
            let mut rng = ChaCha8Rng::seed_from_u64(seed);
            let grid = grid_with(-1.0, 1.0, r, |_| false);
            let dir: [f32; 3] = std::array::from_fn(|_| rng.random::<f32>() - 0.5);
            let ray = Ray {
                origin: std::array::from_fn(|i| -distance * dir[i]),
                direction: dir,
            };
            let Some((t0, t1)) = grid.aabb.ray_interval(&ray) else { return Ok(()) };
            let mut certain = 0.0;
            for k in 0..200 {
                let t = t0 + (t1 - t0) * (k as f32 + 0.5) / 200.0;
                let Some(cell) = grid.cell_of(ray.at(t)) else { continue };
                let (lo, hi) = grid.certain_interval(&ray, cell);
                proptest::prop_assert!(lo <= hi || hi < lo, "NaN bounds");
                if lo < hi {
                    certain += f64::from(hi - lo);
                    // The ends and points between: all in `cell`.
                    for u in [0.0f32, 1e-3, 0.25, 0.5, 0.75, 0.999, 1.0] {
                        let s = (lo + u * (hi - lo)).min(hi.next_down().max(lo));
                        proptest::prop_assert_eq!(grid.cell_of(ray.at(s)), Some(cell), "t {} in [{}, {})", s, lo, hi);
                    }
                }
            }
            // Near cameras: the certain intervals are most of the box's span.
            if distance <= 5.0 {
                proptest::prop_assert!(certain > 0.0);
            }
        }
    }
}
