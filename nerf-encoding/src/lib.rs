//! Input encodings for NeRF networks.
//!
//! This crate will own (issue "nerf-encoding and nerf-mlp"): the positional (Fourier)
//! encoding of the original NeRF, `[p, sin(2^0 p), cos(2^0 p), ..., sin(2^(L-1) p),
//! cos(2^(L-1) p)]`, and a small trait for encodings so that trainable ones (the
//! multiresolution hash grid, with its own parameters and backward pass) sit beside it. It
//! depends on no other nerf crate.
#![deny(missing_docs)]
