//! Nothing changed for users when training moved into nerf-model and nerf-train: fixed-step
//! runs log the losses the build before the move logged (`fixtures/prerefactor/*.log.csv`,
//! 60 steps, written by that build with `--seed 0 --set lanes=2 --set log_every=1`), and its
//! checkpoints (metadata `run`, checkpoint version 2) still load and render its numbers.
//!
//! The CI runs compare the first 10 steps of each log (the full 60 were compared when the
//! fixtures were made, see the closing note of issue 14; 20 until CI's time on a 2-core
//! machine without AVX-512 ran over its budget: these two tests took 300 s of it). The
//! comparison is bit for bit where this machine runs the fixtures' matrix kernels
//! (`info.txt`), else within 1e-3: the
//! kernels' sums run in another order, and training carries the difference from step to step
//! (measured on an AVX2 machine against the fixtures' AVX-512 kernels: the tiny lego's rows
//! differ by up to 2.0e-4 relative in 20 steps, 1.7e-4 at step 16; with `--seed 1` they differ
//! by 5e-3 or more at every step, 7e-2 at the first).
//! The `fast` logs are compared within 1e-4 on the fixtures' kernels since issue 16: the hash
//! grid's parameter gradient now sums every lane's samples in ray order in one pass, where the
//! build before summed each lane's samples and then the lanes (the losses differ from the
//! seventh significant digit). The checkpoints' metrics are compared to 1e-3 dB / 1e-5
//! SSIM since issue 15's colour only where seen (inference leaves out the colour of samples
//! that weigh under 1e-4 in their pixel).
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
    let mut args = vec!["train", "--data", data, "--out"];
    let run_s = s(&run);
    args.push(&run_s);
    args.extend_from_slice(&["--preset", preset, "--steps", &n, "--seed", "0"]);
    // One held-out view for the final evaluation, which lands after the compared rows (two
    // cost the tiny lego 13 s).
    args.extend_from_slice(&["--set", "lanes=2", "--set", "log_every=1"]);
    args.extend_from_slice(&["--set", "eval_views=1"]);
    // The fixtures were made with every ray on the fixed background (the presets composite
    // images with alpha on random colours since session 21).
    args.extend_from_slice(&["--set", "random_background=off"]);
    // The fixtures were made with Adam's beta2 at 0.999, `fast`'s until session 18, and
    // with every marched sample trained (`fast` leaves out those behind opaque since
    // session 19, and the all but empty ones since session 22), and with one colour layer
    // (`fast` has two since session 23), and without a cooldown at the end of the budget
    // (`fast` cools its last quarter down since session 26: these runs' steps 9-11).
    if preset == "fast" {
        args.extend_from_slice(&["--set", "adam_beta2=0.999", "--set", "stop_transmittance=0"]);
        args.extend_from_slice(&["--set", "min_alpha=0", "--set", "colour_depth=1"]);
        args.extend_from_slice(&["--set", "cooldown=0"]);
    }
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
        // The metrics to float rounding: colour only where seen (issue 15) leaves out the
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
