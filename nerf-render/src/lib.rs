//! Volume rendering for NeRF: rays, samples, compositing and its gradients, and a parallel
//! renderer.
//!
//! - [`camera_rays`] / [`pixel_ray`]: one [`Ray`] per pixel from a `nerf_pose::CameraToWorld`
//!   (OpenGL axes) and `nerf_pose::Intrinsics`, through pixel centres ([`PIXEL_CENTRE`]) or
//!   corners ([`PIXEL_CORNER`], the original's); lens distortion is removed here.
//! - [`stratified`] and [`sample_pdf`]: stratified samples (in depth or disparity) and the
//!   original's inverse-CDF hierarchical sampling; [`ray_rng`] gives each ray its own random
//!   stream, so results do not depend on threads.
//! - [`composite`] / [`composite_backward`]: exclusive transmittance in log space, weights,
//!   colour on a background, depth and opacity, and the gradients with respect to density and
//!   colour; finite at the extremes, NaN from the network reported.
//! - [`render_rays`]: rayon over bounded chunks of rays, coarse and fine passes.
//! - [`train_step`]: the same passes with the loss gradient back through compositing, the
//!   networks and trainable encodings, into reusable [`TrainWorkspace`] buffers.
//!
//! ```
//! use nerf_render::{DensityActivation, RaySamples, composite};
//! // An opaque sample at depth 3 in front of a white background.
//! let s = RaySamples { t: &[2.0, 3.0, 4.0], raw_density: &[0.0, 1e30, 0.0], rgb: &[[0.0; 3], [1.0, 0.0, 0.0], [0.0; 3]], direction_norm: 1.0, steps: None };
//! let c = composite(&s, [1.0; 3], DensityActivation::Relu, 0).unwrap();
//! assert_eq!(c.rgb, [1.0, 0.0, 0.0]);
//! assert_eq!((c.opacity, c.depth), (1.0, 3.0));
//! ```
#![deny(missing_docs)]

mod composite;
mod error;
mod images;
mod occupancy;
mod rays;
mod renderer;
mod sampling;
mod train;

pub use composite::{
    Composite, CompositeGradients, DEPTH_WINDOW, DensityActivation, LAST_DELTA, RaySamples,
    composite, composite_backward, composite_backward_weights, depth_loss, distortion_loss,
};
pub use error::RenderError;
pub use images::{depth_colours, side_by_side};
pub use occupancy::{
    Aabb, CONTRACTED_CUBE, Contraction, MAX_MARCH_SAMPLES, MAX_OCCUPANCY_RESOLUTION,
    MAX_STEPS_PER_DIAGONAL, MAX_UPDATE_CELLS, MarchState, Marcher, OccupancyGrid,
    PERSPECTIVE_MARGIN, scene_bounds,
};
pub use rays::{PIXEL_CENTRE, PIXEL_CORNER, Ray, camera_rays, pixel_ray, pixel_ray_at};
pub use renderer::{
    Appearance, AppearanceRows, COLOUR_MIN_WEIGHT, EARLY_STOP_TRANSMITTANCE, Field, RenderConfig,
    RenderedRay, render_rays,
};
pub use sampling::{
    PlannedSamples, Spacing, add_raw_noise, hierarchical, merge_sorted, plan_samples, ray_rng,
    sample_pdf, stratified,
};
pub use train::{
    FieldGradients, RayGradient, StepStats, Targets, TrainWorkspace, loss, train_step,
};
