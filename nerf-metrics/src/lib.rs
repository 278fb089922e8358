//! Image quality metrics for NeRF evaluation.
//!
//! This crate will own (issue "the main job"): MSE, PSNR (`-10 log10 MSE`, `+inf` for identical
//! images) and SSIM with an 11x11 Gaussian window (sigma 1.5, K1 0.01, K2 0.03), matching
//! scikit-image's `structural_similarity`. It depends on no other nerf crate.
#![deny(missing_docs)]
