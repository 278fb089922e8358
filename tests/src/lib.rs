//! Property tests of the rotation and transform math and cross-crate tests of nerf-rs.
//!
//! This crate holds no library code: the tests live in `tests/tests/*.rs` and run with
//! `cargo test --workspace` (or `cargo test -p nerf-tests`).
