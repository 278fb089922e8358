//! The occupancy grid: each cell's decayed maximum density and whether it is occupied, in
//! blocks an empty stretch of a march crosses in one go, and a ray's path through its cells.

use rand::Rng;
use rand_chacha::ChaCha8Rng;

use super::Aabb;
use crate::{Ray, RenderError};

/// The most cells per side of an occupancy grid (`256^3` cells: 16.8 M, 84 MB).
pub const MAX_OCCUPANCY_RESOLUTION: usize = 256;

/// The most cells one update re-estimates (`64^3`): a finer grid is updated a slice at a time
/// ([`OccupancyGrid::update_slices`]), so that its updates cost what a 64^3 grid's do. Whole,
/// a 128^3 grid's updates every 16 steps doubled the time of a training step of lego at
/// 200x200.
pub const MAX_UPDATE_CELLS: usize = 1 << 18;

/// A grid of `res^3` cells over a box: each cell's decayed maximum density, and whether it is
/// occupied (worth sampling). Its fields are private: a grid is always consistent (as many
/// cells as `resolution^3`, a bounded resolution, a finite box).
#[derive(Debug, Clone, PartialEq)]
pub struct OccupancyGrid {
    pub(super) aabb: Aabb,
    pub(super) resolution: usize,
    pub(super) density: Vec<f32>,
    pub(super) occupied: Vec<bool>,
    pub(super) threshold: f32,
    /// Per block of [`BLOCK`]^3 cells (x fastest, `blocks_per_side()` a side, the last
    /// blocks cut at the grid's edge): whether any of its cells is occupied. Marching
    /// crosses an empty block in one go.
    pub(super) blocks: Vec<bool>,
}

/// Cells per side of the blocks an empty stretch of a march is skipped by.
pub(super) const BLOCK: usize = 4;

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

    pub(super) fn blocks_per_side(&self) -> usize {
        self.resolution.div_ceil(BLOCK)
    }

    /// Recomputes `blocks` from `occupied`.
    pub(super) fn refresh_blocks(&mut self) {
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
    pub(super) fn cell_indices(&self, p: [f32; 3]) -> Option<[usize; 3]> {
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
    pub(super) fn ray_cells(&self, ray: &Ray) -> RayCells {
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
    pub(super) fn empty_span(&self, k: [usize; 3]) -> ([usize; 3], [usize; 3]) {
        let b = self.blocks_per_side();
        let [x, y, z] = k.map(|i| i / BLOCK);
        if self.blocks[x + b * (y + b * z)] {
            (k, k.map(|i| i + 1))
        } else {
            let from = [x, y, z].map(|i| i * BLOCK);
            (from, from.map(|i| (i + BLOCK).min(self.resolution)))
        }
    }

    /// How many updates visit every cell once: 1 up to [`MAX_UPDATE_CELLS`] cells, and
    /// more for a larger grid, so that one update re-estimates at most that many cells.
    pub fn update_slices(&self) -> usize {
        self.density.len().div_ceil(MAX_UPDATE_CELLS)
    }

    /// The cells update slice `slice` (modulo [`Self::update_slices`]) re-estimates: every
    /// `update_slices()`-th cell from it, row-major, so that each slice is spread over the
    /// whole grid and the slices together hold every cell once.
    pub fn slice_cells(&self, slice: usize) -> std::iter::StepBy<std::ops::Range<usize>> {
        let slices = self.update_slices();
        (slice % slices..self.density.len()).step_by(slices)
    }

    /// One random point per cell (from `rng`), row-major like the cells.
    pub fn sample_points(&self, rng: &mut ChaCha8Rng) -> Vec<[f32; 3]> {
        self.points_in((0..self.density.len()).step_by(1), rng)
    }

    /// One random point (from `rng`) in each cell of update slice `slice`
    /// ([`Self::slice_cells`]), in its order. With one slice: [`Self::sample_points`].
    pub fn sample_slice(&self, slice: usize, rng: &mut ChaCha8Rng) -> Vec<[f32; 3]> {
        self.points_in(self.slice_cells(slice), rng)
    }

    fn points_in(
        &self,
        cells: std::iter::StepBy<std::ops::Range<usize>>,
        rng: &mut ChaCha8Rng,
    ) -> Vec<[f32; 3]> {
        let r = self.resolution;
        let size: [f32; 3] =
            std::array::from_fn(|i| (self.aabb.max[i] - self.aabb.min[i]) / r as f32);
        cells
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
        self.fold((0..self.density.len()).step_by(1), densities, decay)
    }

    /// [`Self::update`] of update slice `slice`'s cells only (densities from
    /// [`Self::sample_slice`], in its order); the other cells keep their estimates. Every
    /// cell's flag is decided again, by the mean over all of them.
    ///
    /// # Errors
    /// As [`Self::update`], for the slice's count of cells.
    pub fn update_slice(
        &mut self,
        slice: usize,
        densities: &[f32],
        decay: f32,
    ) -> Result<f32, RenderError> {
        let cells = self.slice_cells(slice);
        if densities.len() != cells.len() {
            return Err(RenderError::Invalid(format!(
                "{} densities for the {} cells of update slice {slice}",
                densities.len(),
                cells.len()
            )));
        }
        self.fold(cells, densities, decay)
    }

    fn fold(
        &mut self,
        cells: std::iter::StepBy<std::ops::Range<usize>>,
        densities: &[f32],
        decay: f32,
    ) -> Result<f32, RenderError> {
        if let Some(i) = densities.iter().position(|d| d.is_nan()) {
            return Err(RenderError::NonFinite {
                what: "occupancy density",
                ray: i,
                sample: 0,
                value: f32::NAN,
            });
        }
        for (c, &new) in cells.zip(densities) {
            let old = self.density[c];
            let decayed = if old.is_finite() { old * decay } else { 0.0 };
            self.density[c] = decayed.max(new);
        }
        // Cells no update has reached yet are still infinite: the cut is then the threshold.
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

/// A ray in a grid's cell coordinates along one axis ([`OccupancyGrid::ray_cells`]):
/// `g(t) = offset + t / inverse_slope` cells, and the margin in cells that covers f32
/// rounding.
#[derive(Debug, Clone, Copy)]
pub(super) struct AxisCells {
    pub(super) offset: f64,
    /// `0` for an axis the ray does not move along.
    pub(super) inverse_slope: f64,
    pub(super) margin: f64,
}

/// A ray in a grid's cell coordinates ([`OccupancyGrid::ray_cells`]).
pub(super) struct RayCells {
    pub(super) axes: [AxisCells; 3],
    /// False where rounding could reach across a cell: nothing is certain.
    pub(super) usable: bool,
}

impl RayCells {
    /// The depths over which the ray is certainly in the cells `from[i]..to[i]` along
    /// each axis `i` ([`OccupancyGrid::certain_interval`] for one cell).
    pub(super) fn certain_interval(&self, from: [usize; 3], to: [usize; 3]) -> (f32, f32) {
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
