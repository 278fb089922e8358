//! COLMAP models and the NeRF dataset formats.
//!
//! This crate will own (issue "nerf-colmap"): reading and writing COLMAP's
//! `cameras`/`images`/`points3D` models in text and binary as COLMAP 3.8 writes them, with
//! typed errors naming the file and line or byte offset; converting a COLMAP model into a NeRF
//! dataset (`transforms.json` as instant-ngp and nerfstudio read it, and the tiny NeRF's
//! `images, poses, focal` npz); and loading every dataset format nerf-rs trains on (Blender
//! `transforms_*.json` scenes, LLFF `poses_bounds.npy`). Pose math comes from `nerf-pose`.
#![deny(missing_docs)]
