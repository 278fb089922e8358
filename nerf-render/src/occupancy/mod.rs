//! Skipping empty space, one concern a file:
//! - `bounds`: the axis-aligned [`Aabb`] and the scene box from the cameras' frusta;
//! - `contraction`: unbounded space in a cube (the box contraction and the forward-facing
//!   perspective map) with their Jacobians;
//! - `grid`: the [`OccupancyGrid`] updated from the network's density (instant-ngp's scheme:
//!   decayed maximum, threshold) and a ray's path through its cells;
//! - `march`: the [`Marcher`], which samples only occupied cells, in rounds.

mod bounds;
mod contraction;
mod grid;
mod march;

pub use bounds::{Aabb, scene_bounds};
pub use contraction::{CONTRACTED_CUBE, Contraction, PERSPECTIVE_MARGIN};
pub use grid::{MAX_OCCUPANCY_RESOLUTION, MAX_UPDATE_CELLS, OccupancyGrid};
pub use march::{MAX_MARCH_SAMPLES, MAX_STEPS_PER_DIAGONAL, MarchState, Marcher};

#[cfg(test)]
mod tests;
