//! Fixed-step runs log the losses a build before the move of training into nerf-model and
//! nerf-train logged (`fixtures/prerefactor/*.log.csv`, 60 steps, `--seed 0`), and that
//! build's checkpoints (metadata `run`, checkpoint version 2) still load and render its
//! numbers.
//!
//! The runs take their settings from pinned configuration files
//! (`fixtures/prerefactor/{tiny,fast}.toml`: every setting as that build had it, lanes=2 and
//! a log row per step), so that the presets may change without touching these fixtures. The
//! first 10 steps of each log are compared: bit for bit where this machine runs the
//! fixtures' matrix kernels (`info.txt`), else within 1e-3, since other kernels sum in
//! another order and training carries the difference from step to step. The `fast` logs are
//! compared within 1e-4 on the fixtures' kernels: the hash grid's parameter gradient sums
//! every lane's samples in ray order in one pass, where that build summed each lane's samples
//! and then the lanes. The checkpoints' metrics are compared to 1e-3 dB / 1e-5 SSIM:
//! inference leaves out the colour of samples that weigh under 1e-4 in their pixel.
#![allow(clippy::unwrap_used)]

use std::path::{Path, PathBuf};

mod common;
use common::{nerf, ok, s};

fn fixtures() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/prerefactor")
}

/// Whether this machine's matrix kernels are the ones the fixtures were made with.
fn same_kernels() -> bool {
    let recorded = std::fs::read_to_string(fixtures().join("info.txt")).unwrap();
    let here = ok(&nerf(&["info"]));
    let kernels = |t: &str| t.lines().find(|l| l.contains("kernels")).map(str::to_owned);
    kernels(&recorded) == kernels(&here)
}

/// step, loss, train PSNR, held-out PSNR, learning rate, restart, samples/ray (not seconds).
fn rows(path: &Path, steps: usize) -> Vec<Vec<String>> {
    std::fs::read_to_string(path)
        .unwrap()
        .lines()
        .skip(1)
        .take(steps)
        .map(|l| {
            let mut f: Vec<String> = l.split(',').map(str::to_owned).collect();
            f.remove(1);
            f
        })
        .collect()
}

fn compare(name: &str, data: &str, extra: &[&str], steps: usize) {
    let tmp = tempfile::tempdir().unwrap();
    let run = tmp.path().join(name);
    let preset = if name.ends_with("tiny") {
        "tiny"
    } else {
        "fast"
    };
    // One step more than compared: the last step of a run is evaluated (held out), which
    // the fixtures' 60-step runs did not do at these steps.
    let n = (steps + 1).to_string();
    let run_s = s(&run);
    let config = fixtures().join(format!("{preset}.toml"));
    let config_s = s(&config);
    let mut args = vec!["train", "--data", data, "--out", &run_s, "--preset", preset];
    args.extend_from_slice(&["--config", &config_s]);
    args.extend_from_slice(&["--steps", &n, "--seed", "0"]);
    args.extend_from_slice(extra);
    ok(&nerf(&args));
    let want = rows(&fixtures().join(format!("{name}.log.csv")), steps);
    let got = rows(&run.join("log.csv"), steps);
    assert_eq!(got.len(), steps, "{name}");
    let same = same_kernels();
    let tolerance = if same { 1e-4 } else { 1e-3 };
    if same && !name.ends_with("fast") {
        assert_eq!(
            got, want,
            "{name}: the losses differ from the build before the move"
        );
    } else {
        for (g, w) in got.iter().zip(&want) {
            for (a, b) in g.iter().zip(w) {
                let (a, b): (f64, f64) = (a.parse().unwrap_or(0.0), b.parse().unwrap_or(0.0));
                assert!(
                    (a - b).abs() <= tolerance * b.abs().max(1.0),
                    "{name}: {g:?} vs {w:?}"
                );
            }
        }
    }
}

#[test]
fn demo_scene_losses_are_those_of_the_build_before_the_move() {
    let tmp = tempfile::tempdir().unwrap();
    let scene = common::scene_at(&tmp.path().join("scene"), 64, 60, 10, 1.0);
    compare("demo_tiny", &scene, &[], 10);
    compare("demo_fast", &scene, &[], 10);
}

#[test]
fn lego_losses_are_those_of_the_build_before_the_move() {
    let Some(lego) = nerf_tests::data_dir("lego") else {
        return;
    };
    let lego = s(&lego);
    compare("lego_tiny", &lego, &["--downscale", "8"], 10);
    compare("lego_fast", &lego, &["--downscale", "8"], 10);
}

#[test]
fn checkpoints_of_the_build_before_the_move_load_and_render_its_numbers() {
    let tmp = tempfile::tempdir().unwrap();
    let small = common::scene_at(&tmp.path().join("small"), 16, 4, 1, 1.0);
    for name in ["legacy_tiny", "legacy_fast"] {
        let run = tmp.path().join(name);
        std::fs::create_dir_all(&run).unwrap();
        std::fs::copy(
            fixtures().join(name).join("checkpoint.npz"),
            run.join("checkpoint.npz"),
        )
        .unwrap();
        let out = run.join("eval");
        ok(&nerf(&[
            "eval",
            "--run",
            &s(&run),
            "--data",
            &small,
            "--out",
            &s(&out),
        ]));
        let read = |p: PathBuf| -> serde_json::Value {
            serde_json::from_str(&std::fs::read_to_string(p).unwrap()).unwrap()
        };
        let got = read(out.join("metrics.json"));
        let want = read(fixtures().join(name).join("metrics.json"));
        for key in ["steps", "preset", "occupancy_grid"] {
            assert_eq!(got[key], want[key], "{name}: {key}");
        }
        // The metrics to float rounding: colour only where seen leaves out the
        // colour of samples that weigh under 1e-4 in their pixel.
        for (key, tolerance) in [("mean_psnr", 1e-3), ("mean_ssim", 1e-5)] {
            let (g, w) = (got[key].as_f64().unwrap(), want[key].as_f64().unwrap());
            assert!((g - w).abs() <= tolerance, "{name}: {key} {g} against {w}");
        }
        // And training resumes from them.
        ok(&nerf(&[
            "train",
            "--data",
            &small,
            "--out",
            &s(&run),
            "--resume",
            "--steps",
            "25",
        ]));
    }
}
