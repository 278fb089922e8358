//! Property tests of the rotation and transform math and cross-crate tests of nerf-rs.
//!
//! The tests live in `tests/tests/*.rs` and run with `cargo test --workspace`. This library
//! holds what they share: finding the real data sets, and the parsers the fuzz targets drive.

pub mod fuzz;

use std::path::PathBuf;

/// The folder of a real data set in `$NERF_DATA` (default: `../shared/data` beside the
/// workspace), or `None` with a message on stderr when it is absent, so that the test can
/// skip. With `NERF_REQUIRE_DATA=1` (set by CI) an absent folder panics instead: real-data
/// tests must never pass by skipping there.
pub fn data_dir(name: &str) -> Option<PathBuf> {
    let root = std::env::var_os("NERF_DATA")
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../shared/data"));
    let dir = root.join(name);
    if dir.is_dir() {
        return Some(dir);
    }
    let required = std::env::var("NERF_REQUIRE_DATA").is_ok_and(|v| v == "1");
    assert!(
        !required,
        "data set {} is missing and NERF_REQUIRE_DATA=1",
        dir.display()
    );
    #[allow(clippy::print_stderr)]
    {
        eprintln!(
            "SKIPPED: data set {} is absent (set NERF_DATA to its parent folder)",
            dir.display()
        );
    }
    None
}
