//! Crafted checkpoints: values that would make rendering loop forever, divide by zero or
//! allocate without bound get a clear error from `nerf eval` naming the file, quickly, with
//! no panic (march step 0, occupancy resolution 0, a hash table of 2^40 entries).
#![allow(clippy::unwrap_used)]

use std::path::Path;
use std::process::Command;
use std::time::{Duration, Instant};

mod common;
use common::{ok, s};

/// A marching run with a small hash grid, trained for a few steps in `dir/run`.
fn trained(dir: &Path) -> String {
    let scene = common::scene_at(&dir.join("scene"), 16, 4, 1, 1.0);
    ok(&common::nerf(&[
        "train",
        "--data",
        &scene,
        "--out",
        &s(&dir.join("run")),
        "--preset",
        "fast",
        "--steps",
        "2",
        "--set",
        "hash_levels=2",
        "--set",
        "hash_log2_table_size=8",
        "--set",
        "occupancy_resolution=8",
        "--set",
        "rays_per_step=32",
        "--set",
        "lanes=1",
    ]));
    scene
}

/// Rewrites the checkpoint's model settings with `edit`.
fn craft(path: &Path, edit: impl FnOnce(&mut serde_json::Value)) {
    let mut ckpt = nerf_mlp::load_checkpoint::<f32>(path).unwrap();
    let mut meta: serde_json::Value = serde_json::from_str(&ckpt.metadata).unwrap();
    edit(&mut meta["model"]);
    ckpt.metadata = meta.to_string();
    nerf_mlp::save_checkpoint(path, &ckpt).unwrap();
}

/// `nerf eval` on the crafted run: its last stderr line, after checking it failed within
/// 60 s without a panic.
fn eval_error(dir: &Path, scene: &str) -> String {
    let mut child = Command::new(env!("CARGO_BIN_EXE_nerf"))
        .args(["eval", "--run", &s(&dir.join("run")), "--data", scene])
        .args(["--out", &s(&dir.join("eval"))])
        .stderr(std::process::Stdio::piped())
        .stdout(std::process::Stdio::null())
        .spawn()
        .unwrap();
    let start = Instant::now();
    while child.try_wait().unwrap().is_none() {
        if start.elapsed() > Duration::from_secs(60) {
            child.kill().unwrap();
            panic!("nerf eval hangs on a crafted checkpoint");
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    let out = child.wait_with_output().unwrap();
    let err = String::from_utf8_lossy(&out.stderr).into_owned();
    assert!(!out.status.success(), "a crafted checkpoint was accepted");
    assert!(!err.contains("panicked"), "{err}");
    let last = err.lines().last().unwrap_or_default().to_owned();
    assert!(
        last.contains("checkpoint.npz"),
        "the error does not name the file: {last}"
    );
    last
}

#[test]
fn march_step_zero_is_refused() {
    let tmp = tempfile::tempdir().unwrap();
    let scene = trained(tmp.path());
    craft(&tmp.path().join("run/checkpoint.npz"), |m| {
        m["march"]["step"] = serde_json::json!(0.0);
    });
    let err = eval_error(tmp.path(), &scene);
    assert!(err.contains("march step 0"), "{err}");
}

#[test]
fn occupancy_resolution_zero_and_huge_are_refused() {
    for (resolution, words) in [(0u64, "occupancy resolution 0"), (1 << 20, "1048576")] {
        let tmp = tempfile::tempdir().unwrap();
        let scene = trained(tmp.path());
        craft(&tmp.path().join("run/checkpoint.npz"), |m| {
            m["march"]["resolution"] = serde_json::json!(resolution);
        });
        let err = eval_error(tmp.path(), &scene);
        assert!(err.contains(words), "{err}");
    }
}

#[test]
fn a_hash_table_of_2_to_the_40_entries_is_refused() {
    let tmp = tempfile::tempdir().unwrap();
    let scene = trained(tmp.path());
    craft(&tmp.path().join("run/checkpoint.npz"), |m| {
        m["position_encoding"]["log2_table_size"] = serde_json::json!(40);
    });
    let err = eval_error(tmp.path(), &scene);
    assert!(err.contains("2^40"), "{err}");
    // Features per entry are bounded too (the table is levels x 2^T x F values).
    craft(&tmp.path().join("run/checkpoint.npz"), |m| {
        m["position_encoding"]["log2_table_size"] = serde_json::json!(8);
        m["position_encoding"]["features"] = serde_json::json!(1u64 << 40);
    });
    let err = eval_error(tmp.path(), &scene);
    assert!(err.contains("features"), "{err}");
}
