//! What the end-to-end tests of the `nerf` binary share.
#![allow(dead_code, clippy::unwrap_used)]

use std::path::Path;
use std::process::{Command, Output};

/// Runs `nerf ARGS`.
pub fn nerf(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_nerf"))
        .args(args)
        .output()
        .unwrap()
}

/// Asserts success, showing stderr and stdout otherwise; the stdout.
pub fn ok(out: &Output) -> String {
    assert!(
        out.status.success(),
        "stderr: {}\nstdout: {}",
        String::from_utf8_lossy(&out.stderr),
        String::from_utf8_lossy(&out.stdout)
    );
    String::from_utf8_lossy(&out.stdout).into_owned()
}

/// A path as an argument.
pub fn s(p: &Path) -> String {
    p.display().to_string()
}

/// Writes the procedural scene to `dir` (`size` pixels square, the given views, in units
/// of `scale`); its path.
pub fn scene_at(dir: &Path, size: u32, train: usize, test: usize, scale: f64) -> String {
    ok(&nerf(&[
        "scene",
        "--out",
        &s(dir),
        "--size",
        &size.to_string(),
        "--train-views",
        &train.to_string(),
        "--test-views",
        &test.to_string(),
        "--scale",
        &scale.to_string(),
    ]));
    s(dir)
}
