//! Volume rendering for NeRF.
//!
//! This crate will own (issue "nerf-render"): pinhole rays for a `nerf_pose::CameraToWorld`
//! and per-image intrinsics, stratified and hierarchical (inverse-CDF) sampling, volume
//! compositing with its manual backward pass, stable at the extremes, and rayon-parallel
//! rendering that equals a plain per-ray reference. Networks come from `nerf-mlp`, encodings
//! from `nerf-encoding`.
#![deny(missing_docs)]
