//! The multiresolution hash encoding of instant-ngp (Müller et al. 2022).
//!
//! Positions are mapped into the unit cube of an axis-aligned box (outside it they are
//! clamped to its faces, with zero gradient). Level `l` of `L` has resolution
//! `N_l = floor(N_min * b^l)` with `b = exp((ln N_max - ln N_min) / (L - 1))`; a point's cell
//! corners index a table of `F`-feature entries, densely (`x + y (N+1) + z (N+1)^2`) when the
//! level's `(N+1)^3` corners fit in `2^T` entries, else through the spatial hash
//! `(x * 1) xor (y * 2654435761) xor (z * 805459861) mod 2^T`. The features are trilinearly
//! interpolated and the levels concatenated (`L * F` outputs, level-major).
//!
//! The backward pass is a scatter-add into the caller's gradient buffer: one buffer per thread
//! (as `nerf_render::train_step` keeps one per lane) makes it correct under rayon.

use ndarray::{Array2, ArrayView2, ArrayViewMut2};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::{Encoding, EncodingError, Float};

mod simd;

/// The primes of instant-ngp's spatial hash.
pub const HASH_PRIMES: [u32; 3] = [1, 2_654_435_761, 805_459_861];

/// A hash grid's shape and the box it covers.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct HashGridConfig {
    /// Levels `L`.
    pub levels: usize,
    /// Features per entry `F`.
    pub features: usize,
    /// `T`: each level's table holds at most `2^T` entries.
    pub log2_table_size: u32,
    /// Coarsest resolution `N_min`.
    pub base_resolution: u32,
    /// Finest resolution `N_max`.
    pub finest_resolution: u32,
    /// The box's lower corner (world units).
    pub aabb_min: [f64; 3],
    /// The box's upper corner.
    pub aabb_max: [f64; 3],
}

impl Default for HashGridConfig {
    /// instant-ngp's NeRF defaults (16 levels of 2 features, 2^19 entries, 16 to 2048) over
    /// the Blender scenes' `[-1.5, 1.5]^3`.
    fn default() -> Self {
        Self {
            levels: 16,
            features: 2,
            log2_table_size: 19,
            base_resolution: 16,
            finest_resolution: 2048,
            aabb_min: [-1.5; 3],
            aabb_max: [1.5; 3],
        }
    }
}

/// One level's layout.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
struct Level {
    resolution: u32,
    /// Entries in this level's table.
    size: usize,
    /// Dense indexing (no hash collisions).
    dense: bool,
    /// Offset of the level's first parameter.
    offset: usize,
}

/// The trainable hash encoding of 3-D positions.
#[derive(Debug, Clone)]
pub struct HashGrid<T> {
    config: HashGridConfig,
    levels: Vec<Level>,
    params: Vec<T>,
    /// Whether the level passes take the SIMD kernels (`f32`, two features, a CPU with
    /// AVX-512 or AVX2); [`HashGrid::set_simd`] turns them off, for tests and benchmarks.
    simd: bool,
}

/// Equal shape and parameters (whichever level passes each uses).
impl<T: PartialEq> PartialEq for HashGrid<T> {
    fn eq(&self, other: &Self) -> bool {
        self.config == other.config && self.levels == other.levels && self.params == other.params
    }
}

/// Up to this many levels (the per-point scratch lives on the stack).
const MAX_LEVELS: usize = 32;
/// Features per entry at most (instant-ngp supports 1, 2, 4 and 8).
const MAX_FEATURES: usize = 8;

impl<T: Float> HashGrid<T> {
    /// A grid with entries drawn uniformly from `+-1e-4` (instant-ngp's init) from `seed`.
    ///
    /// # Errors
    /// [`EncodingError::Config`] for zero levels or features, more than 32 levels, `T`
    /// outside `4..=26`, resolutions that are zero or decreasing, or an empty box.
    pub fn new(config: HashGridConfig, seed: u64) -> Result<Self, EncodingError> {
        let fail = |m: String| Err(EncodingError::Config(m));
        if config.levels == 0
            || config.levels > MAX_LEVELS
            || config.features == 0
            || config.features > MAX_FEATURES
        {
            return fail(format!(
                "{} levels of {} features: need 1..={MAX_LEVELS} levels and 1..={MAX_FEATURES} features",
                config.levels, config.features
            ));
        }
        if !(4..=26).contains(&config.log2_table_size) {
            return fail(format!(
                "table size 2^{}: T must lie in 4..=26",
                config.log2_table_size
            ));
        }
        if config.base_resolution == 0 || config.finest_resolution < config.base_resolution {
            return fail(format!(
                "resolutions {}..{}: need 0 < base <= finest",
                config.base_resolution, config.finest_resolution
            ));
        }
        if (0..3).any(|i| {
            !(config.aabb_min[i].is_finite()
                && config.aabb_max[i].is_finite()
                && config.aabb_max[i] > config.aabb_min[i])
        }) {
            return fail(format!(
                "box {:?}..{:?} is empty or not finite",
                config.aabb_min, config.aabb_max
            ));
        }
        let growth = if config.levels > 1 {
            ((f64::from(config.finest_resolution).ln() - f64::from(config.base_resolution).ln())
                / (config.levels - 1) as f64)
                .exp()
        } else {
            1.0
        };
        let max_size = 1usize << config.log2_table_size;
        let mut offset = 0;
        let levels = (0..config.levels)
            .map(|l| {
                let resolution = (f64::from(config.base_resolution) * growth.powi(l as i32) + 1e-9)
                    .floor() as u32;
                let corners = (u64::from(resolution) + 1).pow(3);
                let dense = corners <= max_size as u64;
                let size = if dense { corners as usize } else { max_size };
                let level = Level {
                    resolution,
                    size,
                    dense,
                    offset,
                };
                offset += size * config.features;
                level
            })
            .collect();
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let params = (0..offset)
            .map(|_| T::from(rng.random_range(-1e-4..1e-4)).unwrap_or_else(T::zero))
            .collect();
        Ok(Self {
            config,
            levels,
            params,
            simd: simd::available(),
        })
    }

    /// Chooses the SIMD level passes (where the CPU has them, for an `f32` grid of two
    /// features) or the portable ones; both give the same bits. Returns whether the SIMD
    /// passes are in use.
    pub fn set_simd(&mut self, on: bool) -> bool {
        self.simd = on && simd::available();
        self.simd
    }

    /// The configuration.
    pub fn config(&self) -> &HashGridConfig {
        &self.config
    }

    /// Each level's resolution.
    pub fn resolutions(&self) -> Vec<u32> {
        self.levels.iter().map(|l| l.resolution).collect()
    }

    /// Replaces the parameters (a checkpoint's).
    ///
    /// # Errors
    /// [`EncodingError::Shape`] when the length differs.
    pub fn set_params(&mut self, params: Vec<T>) -> Result<(), EncodingError> {
        if params.len() != self.params.len() {
            return Err(EncodingError::Shape {
                what: "hash grid parameters",
                expected: (self.params.len(), 1),
                got: (params.len(), 1),
            });
        }
        self.params = params;
        Ok(())
    }

    fn check(
        &self,
        x: (usize, usize),
        other: (usize, usize),
        what: &'static str,
    ) -> Result<(), EncodingError> {
        if x.1 != 3 {
            return Err(EncodingError::Shape {
                what: "hash grid input (3-D positions)",
                expected: (x.0, 3),
                got: x,
            });
        }
        let out = self.levels.len() * self.config.features;
        if other != (x.0, out) {
            return Err(EncodingError::Shape {
                what,
                expected: (x.0, out),
                got: other,
            });
        }
        Ok(())
    }

    /// The shapes of a backward pass over all parameters.
    fn check_backward(
        &self,
        x: &ArrayView2<'_, T>,
        d_out: &ArrayView2<'_, T>,
        d_params: usize,
    ) -> Result<(), EncodingError> {
        self.check(x.dim(), d_out.dim(), "hash grid output gradient")?;
        if d_params != self.params.len() {
            return Err(EncodingError::Shape {
                what: "hash grid parameter gradients",
                expected: (self.params.len(), 1),
                got: (d_params, 1),
            });
        }
        Ok(())
    }

    /// Unit-cube coordinates of a point and whether each axis was inside the box.
    fn unit(&self, p: [T; 3]) -> ([f64; 3], [bool; 3]) {
        let mut u = [0.0; 3];
        let mut inside = [true; 3];
        for i in 0..3 {
            let lo = self.config.aabb_min[i];
            let v = (p[i].to_f64().unwrap_or(f64::NAN) - lo) / (self.config.aabb_max[i] - lo);
            // NaN clamps to 0 too (a NaN position must not index out of bounds).
            let c = if v.is_nan() { 0.0 } else { v.clamp(0.0, 1.0) };
            inside[i] = c == v;
            u[i] = c;
        }
        (u, inside)
    }

    /// The 8 corner entry indices of level `level` around `u` (corner `k` is `+1` on axis `i`
    /// where bit `i` of `k` is set), the cell fractions.
    #[inline(always)]
    fn corners(level: &Level, u: &[f64; 3]) -> ([usize; 8], [f64; 3]) {
        let n = level.resolution;
        let mut cell = [0u32; 3];
        let mut frac = [0.0; 3];
        for i in 0..3 {
            let pos = u[i] * f64::from(n);
            // `u` lies in [0, 1] (clamped, NaN mapped to 0), so `pos` is non-negative and the
            // truncating cast is its floor (without a libm call).
            let c = (pos as u32).min(n.saturating_sub(1));
            cell[i] = c;
            frac[i] = pos - f64::from(c);
        }
        let idx = if level.dense {
            let side = n as usize + 1;
            let base = cell[0] as usize + side * (cell[1] as usize + side * cell[2] as usize);
            std::array::from_fn(|k| base + (k & 1) + ((k >> 1) & 1) * side + (k >> 2) * side * side)
        } else {
            let axis = |i: usize| {
                [
                    cell[i].wrapping_mul(HASH_PRIMES[i]),
                    (cell[i] + 1).wrapping_mul(HASH_PRIMES[i]),
                ]
            };
            let (hx, hy, hz) = (axis(0), axis(1), axis(2));
            let mask = level.size - 1;
            std::array::from_fn(|k| (hx[k & 1] ^ hy[(k >> 1) & 1] ^ hz[k >> 2]) as usize & mask)
        };
        (idx, frac)
    }

    /// The 8 corner indices and trilinear weights of level `level` around `u`, in `T`.
    #[inline(always)]
    fn corner_weights(level: &Level, u: &[f64; 3]) -> ([usize; 8], [T; 8]) {
        let (idx, frac) = Self::corners(level, u);
        let fr = frac.map(|v| T::from(v).unwrap_or_else(T::zero));
        let one = T::one();
        let (x1, y1, z1) = (fr[0], fr[1], fr[2]);
        let (x0, y0, z0) = (one - x1, one - y1, one - z1);
        let w = [
            x0 * y0 * z0,
            x1 * y0 * z0,
            x0 * y1 * z0,
            x1 * y1 * z0,
            x0 * y0 * z1,
            x1 * y0 * z1,
            x0 * y1 * z1,
            x1 * y1 * z1,
        ];
        (idx, w)
    }

    /// Trilinear weights of the 8 corners.
    fn weights(frac: &[f64; 3]) -> [f64; 8] {
        std::array::from_fn(|k| {
            (0..3)
                .map(|i| {
                    if (k >> i) & 1 == 1 {
                        frac[i]
                    } else {
                        1.0 - frac[i]
                    }
                })
                .product()
        })
    }
    /// `dL/dx` point by point in f64, adding `dL/d(parameters)` into `d_params` when given
    /// (shapes already checked).
    fn backward_point_major(
        &self,
        x: &ArrayView2<'_, T>,
        d_out: &ArrayView2<'_, T>,
        mut d_params: Option<&mut [T]>,
    ) -> Array2<T> {
        let f = self.config.features;
        let mut dx = Array2::zeros(x.dim());
        for ((row, g), mut dxr) in x.rows().into_iter().zip(d_out.rows()).zip(dx.rows_mut()) {
            let (u, inside) = self.unit([row[0], row[1], row[2]]);
            let mut du = [0.0_f64; 3];
            for (l, level) in self.levels.iter().enumerate() {
                let (idx, frac) = Self::corners(level, &u);
                let w = Self::weights(&frac);
                let n = f64::from(level.resolution);
                for j in 0..f {
                    let gj = g[l * f + j].to_f64().unwrap_or(0.0);
                    if gj == 0.0 {
                        continue;
                    }
                    for k in 0..8 {
                        if let Some(d) = d_params.as_deref_mut() {
                            let slot = &mut d[level.offset + idx[k] * f + j];
                            *slot = *slot + T::from(w[k] * gj).unwrap_or_else(T::zero);
                        }
                        let value = self.params[level.offset + idx[k] * f + j]
                            .to_f64()
                            .unwrap_or(0.0);
                        // d w_k / d frac_i: the other two factors, signed by the corner's side.
                        for (i, d) in du.iter_mut().enumerate() {
                            let mut dw = if (k >> i) & 1 == 1 { 1.0 } else { -1.0 };
                            for (m, fr) in frac.iter().enumerate() {
                                if m != i {
                                    dw *= if (k >> m) & 1 == 1 { *fr } else { 1.0 - fr };
                                }
                            }
                            *d += dw * n * value * gj;
                        }
                    }
                }
            }
            for i in 0..3 {
                if inside[i] {
                    let span = self.config.aabb_max[i] - self.config.aabb_min[i];
                    dxr[i] = T::from(du[i] / span).unwrap_or_else(T::zero);
                }
            }
        }
        dx
    }

    /// Unit-cube coordinates of every row of `x` (see [`HashGrid::unit`]).
    fn units(&self, x: &ArrayView2<'_, T>) -> Vec<[f64; 3]> {
        x.rows()
            .into_iter()
            .map(|r| self.unit([r[0], r[1], r[2]]).0)
            .collect()
    }

    /// Encodes level by level, each level over every point: one level's table at a time
    /// stays in cache (a hashed level of `fast` is 1 MiB, a core's L2 here 2 MiB), where
    /// point by point all of them (12 MiB) are touched for every point.
    fn encode_levels(&self, units: &[[f64; 3]], out: &mut [T], width: usize) {
        for (l, level) in self.levels.iter().enumerate() {
            let params =
                &self.params[level.offset..level.offset + level.size * self.config.features];
            if self.config.features == 2
                && self.simd
                && let (Some(params), Some(out)) = (T::as_f32(params), T::as_f32_mut(out))
            {
                simd::encode_level_f2(level, l, units, params, out, width);
                continue;
            }
            match self.config.features {
                2 => encode_level(2, level, l, units, params, out, width),
                4 => encode_level(4, level, l, units, params, out, width),
                f => encode_level(f, level, l, units, params, out, width),
            }
        }
    }

    /// [`Encoding::encode_into`] one point at a time through every level: the plain
    /// implementation the level-major one replaced, kept as its oracle in tests and its
    /// baseline in the `hash_grid` benchmark.
    ///
    /// # Errors
    /// As [`Encoding::encode_into`].
    #[doc(hidden)]
    pub fn encode_point_major(
        &self,
        x: &ArrayView2<'_, T>,
        out: &mut ArrayViewMut2<'_, T>,
    ) -> Result<(), EncodingError> {
        self.check(x.dim(), out.dim(), "hash grid output")?;
        let f = self.config.features;
        let params = &self.params[..];
        for (row, mut o) in x.rows().into_iter().zip(out.rows_mut()) {
            let (u, _) = self.unit([row[0], row[1], row[2]]);
            let write = |o: &mut [T]| {
                for (l, level) in self.levels.iter().enumerate() {
                    let (idx, w) = Self::corner_weights(level, &u);
                    let out = &mut o[l * f..(l + 1) * f];
                    out.fill(T::zero());
                    for k in 0..8 {
                        let base = level.offset + idx[k] * f;
                        for (slot, &p) in out.iter_mut().zip(&params[base..base + f]) {
                            *slot = *slot + w[k] * p;
                        }
                    }
                }
            };
            match o.as_slice_mut() {
                Some(slice) => write(slice),
                None => {
                    let mut tmp = vec![T::zero(); self.levels.len() * f];
                    write(&mut tmp);
                    o.iter_mut().zip(tmp).for_each(|(d, v)| *d = v);
                }
            }
        }
        Ok(())
    }

    /// [`Encoding::backward_params`] one point at a time (the oracle and baseline, as
    /// [`HashGrid::encode_point_major`]).
    ///
    /// # Errors
    /// As [`Encoding::backward_params`].
    #[doc(hidden)]
    pub fn backward_params_point_major(
        &self,
        x: &ArrayView2<'_, T>,
        d_out: &ArrayView2<'_, T>,
        d_params: &mut [T],
    ) -> Result<(), EncodingError> {
        self.check_backward(x, d_out, d_params.len())?;
        let f = self.config.features;
        let mut g_row = vec![T::zero(); self.levels.len() * f];
        for (row, g) in x.rows().into_iter().zip(d_out.rows()) {
            let (u, _) = self.unit([row[0], row[1], row[2]]);
            g_row.iter_mut().zip(g.iter()).for_each(|(d, &v)| *d = v);
            for (l, level) in self.levels.iter().enumerate() {
                let gl = &g_row[l * f..(l + 1) * f];
                if gl.iter().all(|&v| v == T::zero()) {
                    continue;
                }
                let (idx, w) = Self::corner_weights(level, &u);
                for k in 0..8 {
                    let base = level.offset + idx[k] * f;
                    for (slot, &gj) in d_params[base..base + f].iter_mut().zip(gl) {
                        *slot = *slot + w[k] * gj;
                    }
                }
            }
        }
        Ok(())
    }
}

/// One level's features for every point, written at `out[i * width + l * f..]`. Inlined
/// into each call with a constant `f`, so the feature loops unroll.
#[inline(always)]
fn encode_level<T: Float>(
    f: usize,
    level: &Level,
    l: usize,
    units: &[[f64; 3]],
    params: &[T],
    out: &mut [T],
    width: usize,
) {
    let mut idx = [[0u32; BLOCK]; 8];
    let mut w = [[T::zero(); BLOCK]; 8];
    for (block, rows) in units.chunks(BLOCK).zip(out.chunks_mut(BLOCK * width)) {
        block_corners(level, block, &mut idx, &mut w);
        gather_block(f, l, &idx, &w, params, rows, width);
    }
}

/// Writes one block's level-`l` features (`f` values of each of `rows`, `width` each) from
/// `params` through the points' corners `idx[k][j]` and weights `w[k][j]`, summed corner by
/// corner: the one interpolation of the portable and the AVX2 passes.
#[inline(always)]
fn gather_block<T: Float, const B: usize>(
    f: usize,
    l: usize,
    idx: &[[u32; B]; 8],
    w: &[[T; B]; 8],
    params: &[T],
    rows: &mut [T],
    width: usize,
) {
    for (j, row) in rows.chunks_exact_mut(width).enumerate() {
        let mut acc = [T::zero(); MAX_FEATURES];
        for k in 0..8 {
            let at = idx[k][j] as usize * f;
            for (a, &p) in acc[..f].iter_mut().zip(&params[at..at + f]) {
                *a = *a + w[k][j] * p;
            }
        }
        row[l * f..(l + 1) * f].copy_from_slice(&acc[..f]);
    }
}

/// Points per block of the level passes: their corners and weights are computed together
/// (loops the compiler vectorises), then their table entries gathered.
const BLOCK: usize = 16;

/// The corner indices (`idx[k][j]`, corner `k` of point `j`) and trilinear weights of a
/// block of at most [`BLOCK`] points at one level: the arithmetic of
/// [`HashGrid::corner_weights`], operation for operation, so both give the same bits.
#[inline(always)]
fn block_corners<T: Float>(
    level: &Level,
    units: &[[f64; 3]],
    idx: &mut [[u32; BLOCK]; 8],
    w: &mut [[T; BLOCK]; 8],
) {
    let n = level.resolution;
    let m = units.len().min(BLOCK);
    let mut cell = [[0u32; BLOCK]; 3];
    let mut frac = [[T::zero(); BLOCK]; 3];
    for i in 0..3 {
        for j in 0..m {
            let pos = units[j][i] * f64::from(n);
            let c = (pos as u32).min(n.saturating_sub(1));
            cell[i][j] = c;
            frac[i][j] = T::from(pos - f64::from(c)).unwrap_or_else(T::zero);
        }
    }
    if level.dense {
        // Dense levels hold at most 2^26 entries, so their indices fit in u32.
        let side = n + 1;
        for j in 0..m {
            let base = cell[0][j] + side * (cell[1][j] + side * cell[2][j]);
            for (k, corner) in idx.iter_mut().enumerate() {
                corner[j] = base
                    + (k as u32 & 1)
                    + ((k as u32 >> 1) & 1) * side
                    + (k as u32 >> 2) * side * side;
            }
        }
    } else {
        let mask = (level.size - 1) as u32;
        for j in 0..m {
            let h = |i: usize, up: u32| (cell[i][j] + up).wrapping_mul(HASH_PRIMES[i]);
            for (k, corner) in idx.iter_mut().enumerate() {
                let k = k as u32;
                corner[j] = (h(0, k & 1) ^ h(1, (k >> 1) & 1) ^ h(2, k >> 2)) & mask;
            }
        }
    }
    let one = T::one();
    for j in 0..m {
        let (x1, y1, z1) = (frac[0][j], frac[1][j], frac[2][j]);
        let (x0, y0, z0) = (one - x1, one - y1, one - z1);
        w[0][j] = x0 * y0 * z0;
        w[1][j] = x1 * y0 * z0;
        w[2][j] = x0 * y1 * z0;
        w[3][j] = x1 * y1 * z0;
        w[4][j] = x0 * y0 * z1;
        w[5][j] = x1 * y0 * z1;
        w[6][j] = x0 * y1 * z1;
        w[7][j] = x1 * y1 * z1;
    }
}

/// Adds level `l`'s share of the output gradient `g` (rows of `width`) into `table`, the
/// level's slice of the gradient. Each entry receives its contributions in the order of
/// points, then corners, as the point-major pass gives them, so the two sum identically.
#[inline(always)]
fn scatter_level<T: Float>(
    f: usize,
    l: usize,
    level: &Level,
    units: &[[f64; 3]],
    g: &[T],
    width: usize,
    table: &mut [T],
) {
    let mut idx = [[0u32; BLOCK]; 8];
    let mut w = [[T::zero(); BLOCK]; 8];
    for (block, rows) in units.chunks(BLOCK).zip(g.chunks(BLOCK * width)) {
        block_corners(level, block, &mut idx, &mut w);
        scatter_block(f, l, &idx, &w, rows, width, table);
    }
}

/// Adds one block's rows of the output gradient (`rows`, `width` each; level `l`'s `f`
/// values) into `table` through the points' corners `idx[k][j]` and weights `w[k][j]`, point
/// by point and corner by corner: the one scatter-add of the portable and the SIMD passes.
#[inline(always)]
fn scatter_block<T: Float, const B: usize>(
    f: usize,
    l: usize,
    idx: &[[u32; B]; 8],
    w: &[[T; B]; 8],
    rows: &[T],
    width: usize,
    table: &mut [T],
) {
    for (j, row) in rows.chunks_exact(width).enumerate() {
        let gl = &row[l * f..(l + 1) * f];
        if gl.iter().all(|&v| v == T::zero()) {
            continue;
        }
        for k in 0..8 {
            let at = idx[k][j] as usize * f;
            for (slot, &gj) in table[at..at + f].iter_mut().zip(gl) {
                *slot = *slot + w[k][j] * gj;
            }
        }
    }
}

impl<T: Float> Encoding<T> for HashGrid<T> {
    fn input_dim(&self) -> usize {
        3
    }

    fn output_dim(&self) -> usize {
        self.levels.len() * self.config.features
    }

    fn encode_into(
        &self,
        x: &ArrayView2<'_, T>,
        out: &mut ArrayViewMut2<'_, T>,
    ) -> Result<(), EncodingError> {
        self.check(x.dim(), out.dim(), "hash grid output")?;
        let units = self.units(x);
        let width = self.levels.len() * self.config.features;
        match out.as_slice_mut() {
            Some(slice) => self.encode_levels(&units, slice, width),
            None => {
                let mut tmp = vec![T::zero(); units.len() * width];
                self.encode_levels(&units, &mut tmp, width);
                out.iter_mut().zip(tmp).for_each(|(d, v)| *d = v);
            }
        }
        Ok(())
    }

    fn backward(
        &self,
        x: &ArrayView2<'_, T>,
        d_out: &ArrayView2<'_, T>,
        d_params: &mut [T],
    ) -> Result<Array2<T>, EncodingError> {
        self.check_backward(x, d_out, d_params.len())?;
        Ok(self.backward_point_major(x, d_out, Some(d_params)))
    }

    /// The input half alone: no parameter gradient is written (nor a table-sized buffer
    /// needed).
    fn backward_input(
        &self,
        x: &ArrayView2<'_, T>,
        d_out: &ArrayView2<'_, T>,
    ) -> Result<Array2<T>, EncodingError> {
        self.check(x.dim(), d_out.dim(), "hash grid output gradient")?;
        Ok(self.backward_point_major(x, d_out, None))
    }

    fn backward_params(
        &self,
        x: &ArrayView2<'_, T>,
        d_out: &ArrayView2<'_, T>,
        d_params: &mut [T],
    ) -> Result<(), EncodingError> {
        self.backward_params_parts(x, d_out, 0..self.levels.len(), d_params)
    }

    /// One part per level.
    fn param_parts(&self) -> Vec<std::ops::Range<usize>> {
        let f = self.config.features;
        self.levels
            .iter()
            .map(|l| l.offset..l.offset + l.size * f)
            .collect()
    }

    fn backward_params_parts(
        &self,
        x: &ArrayView2<'_, T>,
        d_out: &ArrayView2<'_, T>,
        parts: std::ops::Range<usize>,
        d_parts: &mut [T],
    ) -> Result<(), EncodingError> {
        self.check(x.dim(), d_out.dim(), "hash grid output gradient")?;
        let f = self.config.features;
        let span = match (
            self.levels.get(parts.start),
            self.levels.get(parts.end.wrapping_sub(1)),
        ) {
            (Some(first), Some(last)) if parts.start < parts.end => {
                first.offset..last.offset + last.size * f
            }
            _ => {
                return Err(EncodingError::Shape {
                    what: "hash grid levels",
                    expected: (0, self.levels.len()),
                    got: (parts.start, parts.end),
                });
            }
        };
        if d_parts.len() != span.len() {
            return Err(EncodingError::Shape {
                what: "hash grid parameter gradients",
                expected: (span.len(), 1),
                got: (d_parts.len(), 1),
            });
        }
        let units = self.units(x);
        let d_out = d_out.as_standard_layout();
        let g = d_out.as_slice().unwrap_or(&[]);
        let width = self.levels.len() * f;
        for l in parts {
            let level = &self.levels[l];
            let start = level.offset - span.start;
            let table = &mut d_parts[start..start + level.size * f];
            if f == 2
                && self.simd
                && let (Some(g), Some(table)) = (T::as_f32(g), T::as_f32_mut(table))
            {
                simd::scatter_level_f2(l, level, &units, g, width, table);
                continue;
            }
            match f {
                2 => scatter_level(2, l, level, &units, g, width, table),
                4 => scatter_level(4, l, level, &units, g, width, table),
                f => scatter_level(f, l, level, &units, g, width, table),
            }
        }
        Ok(())
    }

    fn num_params(&self) -> usize {
        self.params.len()
    }

    fn params(&self) -> &[T] {
        &self.params
    }

    fn params_mut(&mut self) -> &mut [T] {
        &mut self.params
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nerf_gradcheck::Tolerance;

    fn small() -> HashGrid<f64> {
        // Levels 2, 3, 5, 8 with T = 5 (32 entries): the first two dense, the rest hashed.
        let mut g = HashGrid::<f64>::new(
            HashGridConfig {
                levels: 4,
                features: 2,
                log2_table_size: 6,
                base_resolution: 2,
                finest_resolution: 8,
                aabb_min: [-1.0, -2.0, 0.0],
                aabb_max: [1.0, 2.0, 3.0],
            },
            7,
        )
        .unwrap();
        // Larger entries than the init so that input gradients are well above rounding.
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        for p in g.params_mut() {
            *p = rng.random_range(-1.0..1.0);
        }
        g
    }

    fn points() -> Array2<f64> {
        Array2::from_shape_fn((6, 3), |(i, j)| {
            let base = [0.13, -0.71, 1.37];
            base[j] + 0.173 * i as f64 * (j as f64 + 1.0) - 0.3
        })
    }

    #[test]
    fn layout_dense_then_hashed() {
        let g = small();
        assert_eq!(g.resolutions(), vec![2, 3, 5, 8]);
        let dense: Vec<bool> = g.levels.iter().map(|l| l.dense).collect();
        assert_eq!(dense, vec![true, true, false, false]);
        assert_eq!(g.num_params(), 2 * (27 + 64 + 64 + 64));
        assert_eq!(Encoding::<f64>::output_dim(&g), 8);
    }

    #[test]
    fn interpolates_corner_values_exactly() {
        let g = small();
        // At a grid corner of level 0 (resolution 2): the corner's features.
        let x = Array2::from_shape_vec((1, 3), vec![0.0, 0.0, 1.5]).unwrap();
        let y = g.encode(&x.view()).unwrap();
        let level = g.levels[0];
        let corner = 1 + 3 * (1 + 3);
        for j in 0..2 {
            assert!((y[[0, j]] - g.params[level.offset + corner * 2 + j]).abs() < 1e-15);
        }
    }

    /// Central differences of a random linear functional, for every table entry touched and
    /// every input coordinate.
    #[test]
    fn backward_matches_finite_differences() {
        let mut g = small();
        let x = points();
        let w = Array2::from_shape_fn((6, 8), |(i, j)| ((i * 7 + j * 3) % 11) as f64 / 11.0 - 0.4);
        let loss = |g: &HashGrid<f64>, x: &Array2<f64>| (g.encode(&x.view()).unwrap() * &w).sum();
        let mut dp = vec![0.0; g.num_params()];
        let dx = g.backward(&x.view(), &w.view(), &mut dp).unwrap();
        let h = 1e-6;
        let touched: Vec<usize> = (0..dp.len()).filter(|&i| dp[i] != 0.0).collect();
        assert!(touched.len() > 20);
        let analytic: Vec<f64> = touched.iter().map(|&i| dp[i]).collect();
        let moved = |k: usize, delta: f64| {
            let mut g = g.clone();
            g.params[touched[k]] += delta;
            loss(&g, &x)
        };
        nerf_gradcheck::check(&analytic, h, Tolerance::new(1e-7, 0.0), moved).unwrap();
        // The parameter-only pass gives the same parameter gradient.
        let mut dp2 = vec![0.0; g.num_params()];
        g.backward_params(&x.view(), &w.view(), &mut dp2).unwrap();
        for (a, b) in dp.iter().zip(&dp2) {
            assert!((a - b).abs() < 1e-12);
        }
        // The input-only pass gives the same input gradient and writes no parameters.
        assert_eq!(g.backward_input(&x.view(), &w.view()).unwrap(), dx);
        // An untouched entry has no effect.
        let untouched = (0..dp.len()).find(|&i| dp[i] == 0.0).unwrap();
        g.params[untouched] += 1.0;
        assert_eq!(loss(&g, &x), loss(&small(), &x));
        let g = small();
        let moved = |i: usize, delta: f64| {
            let mut x = x.clone();
            x[[i / 3, i % 3]] += delta;
            loss(&g, &x)
        };
        let analytic: Vec<f64> = dx.iter().copied().collect();
        nerf_gradcheck::check(&analytic, h, Tolerance::new(1e-5, 1e-5), moved).unwrap();
    }

    /// The level-major passes give the point-major ones' outputs and gradients bit for bit,
    /// in f32 (the training type), with inputs outside the box, a NaN, rows of zero gradient
    /// and a transposed (non-contiguous) output gradient.
    #[test]
    fn level_major_is_bit_identical_to_point_major() {
        // Two features in f32 take the SIMD passes where the CPU has them: both ways here.
        for (features, simd) in [(1, true), (2, true), (2, false), (4, true), (3, true)] {
            let mut g = HashGrid::<f32>::new(
                HashGridConfig {
                    levels: 6,
                    features,
                    log2_table_size: 8,
                    base_resolution: 3,
                    finest_resolution: 40,
                    aabb_min: [-1.0, -2.0, 0.0],
                    aabb_max: [1.0, 2.0, 3.0],
                },
                11,
            )
            .unwrap();
            let uses_simd = g.set_simd(simd);
            assert_eq!(uses_simd, simd && simd::available());
            let mut rng = ChaCha8Rng::seed_from_u64(features as u64);
            for p in g.params_mut() {
                *p = rng.random_range(-1.0..1.0);
            }
            let n = 300;
            let mut x = Array2::from_shape_fn((n, 3), |_| rng.random_range(-2.5f32..3.5));
            x[[7, 1]] = f32::NAN;
            let width = 6 * features;
            let mut a = Array2::zeros((n, width));
            let mut b = Array2::zeros((n, width));
            g.encode_into(&x.view(), &mut a.view_mut()).unwrap();
            g.encode_point_major(&x.view(), &mut b.view_mut()).unwrap();
            assert_eq!(a, b, "{features} features (SIMD {uses_simd}): outputs");
            let mut d = Array2::from_shape_fn((width, n), |_| rng.random_range(-1.0f32..1.0));
            d.column_mut(3).fill(0.0);
            let d = d.t();
            let mut da = vec![0.0; g.num_params()];
            let mut db = vec![0.0; g.num_params()];
            g.backward_params(&x.view(), &d, &mut da).unwrap();
            g.backward_params_point_major(&x.view(), &d, &mut db)
                .unwrap();
            assert!(da.iter().any(|&v| v != 0.0));
            assert!(
                da.iter().zip(&db).all(|(p, q)| p.to_bits() == q.to_bits()),
                "{features} features (SIMD {uses_simd}): gradients"
            );
            // Levels 0..2 and 2..6 as two parts give the same gradient; bad parts are errors.
            let parts = g.param_parts();
            assert_eq!(parts.last().unwrap().end, g.num_params());
            let mut dc = vec![0.0; g.num_params()];
            let (lo, hi) = dc.split_at_mut(parts[2].start);
            g.backward_params_parts(&x.view(), &d, 0..2, lo).unwrap();
            g.backward_params_parts(&x.view(), &d, 2..6, hi).unwrap();
            assert!(g.backward_params_parts(&x.view(), &d, 2..7, hi).is_err());
            assert!(g.backward_params_parts(&x.view(), &d, 0..2, hi).is_err());
            assert!(da.iter().zip(&dc).all(|(p, q)| p.to_bits() == q.to_bits()));
        }
    }

    #[test]
    fn outside_the_box_clamps_and_nan_is_safe() {
        let g = small();
        let x = Array2::from_shape_vec((2, 3), vec![5.0, -9.0, 1.0, f64::NAN, 0.0, 1.0]).unwrap();
        let y = g.encode(&x.view()).unwrap();
        assert!(y.iter().all(|v| v.is_finite()));
        let mut dp = vec![0.0; g.num_params()];
        let dx = g
            .backward(&x.view(), &Array2::ones((2, 8)).view(), &mut dp)
            .unwrap();
        // Clamped axes get no input gradient.
        assert_eq!((dx[[0, 0]], dx[[0, 1]]), (0.0, 0.0));
        assert!(
            HashGrid::<f32>::new(
                HashGridConfig {
                    levels: 0,
                    ..Default::default()
                },
                0
            )
            .is_err()
        );
        assert!(
            HashGrid::<f32>::new(
                HashGridConfig {
                    aabb_max: [1.0, 1.0, -2.0],
                    ..Default::default()
                },
                0
            )
            .is_err()
        );
    }
}
