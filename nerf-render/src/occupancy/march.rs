//! Ray marching through an occupancy grid: samples only in occupied cells, in rounds
//! ([`Marcher::start`], [`Marcher::advance`]), with the contraction's cone steps in
//! unbounded space.

use rand::Rng;
use rand_chacha::ChaCha8Rng;

use super::grid::RayCells;
use super::{Aabb, CONTRACTED_CUBE, Contraction, OccupancyGrid};
use crate::{Ray, RenderError};

/// The most samples per ray a [`Marcher`] may be asked for.
pub const MAX_MARCH_SAMPLES: usize = 1 << 16;

/// The most marching steps across the scene box's diagonal (bounds the work per ray, even
/// in empty space).
pub const MAX_STEPS_PER_DIAGONAL: f32 = 65_536.0;

/// How rays are marched through an occupancy grid. Built by [`Marcher::new`], which bounds
/// the work per ray: at most [`MAX_STEPS_PER_DIAGONAL`] steps across the box and
/// [`MAX_MARCH_SAMPLES`] samples.
#[derive(Debug, Clone, PartialEq)]
pub struct Marcher {
    pub(super) grid: OccupancyGrid,
    pub(super) step: f32,
    pub(super) max_samples: usize,
    pub(super) dense: bool,
    pub(super) contraction: Option<Contraction>,
    pub(super) cone: f32,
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

    /// Folds the field's densities at `points` (the grid's [`OccupancyGrid::sample_slice`]
    /// of update slice `slice`, or with `None` its [`OccupancyGrid::sample_points`]) into
    /// the grid in the march's measure, and returns the occupied fraction. In NDC a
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
    /// As [`OccupancyGrid::update_slice`]; [`RenderError::Invalid`] when `points` and
    /// `densities` differ in length.
    pub fn update_grid(
        &mut self,
        slice: Option<usize>,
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
        match slice {
            Some(slice) => self.grid.update_slice(slice, &densities, decay),
            None => self.grid.update(&densities, decay),
        }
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
    pub(super) t: f32,
    /// Where the march ends.
    pub(super) end: f32,
    /// The step inside a box (unbounded steps grow with depth).
    pub(super) dt: f32,
    /// Steps it may still take.
    pub(super) steps_left: usize,
    /// Samples it has given.
    pub(super) given: usize,
}

impl MarchState {
    /// Whether the march is over (no more samples will come).
    pub fn done(&self) -> bool {
        self.steps_left == 0
    }
}
