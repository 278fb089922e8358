//! Numerics at the extremes, end to end on the procedural scene: the same scene in units a
//! thousand times smaller or larger trains to the same held-out PSNR; images that are all
//! white or all black train without NaN; a learning rate 100x too high is caught and
//! reported with its step, keeping the last good checkpoint.
#![allow(clippy::unwrap_used)]

use std::path::Path;
use std::process::Output;

mod common;
use common::{nerf, ok, s};

/// Settings of a short run of `preset` at a fixed seed and step count.
fn train(scene: &str, out: &Path, preset: &str, steps: u32, extra: &[&str]) -> Output {
    let out = s(out);
    let steps = steps.to_string();
    let mut args = vec![
        "train",
        "--data",
        scene,
        "--out",
        &out,
        "--preset",
        preset,
        "--steps",
        &steps,
        "--seed",
        "1",
        "--set",
        "rays_per_step=256",
        "--set",
        "eval_every=0",
        "--set",
        "log_every=1",
        "--set",
        "restart_check_step=0",
    ];
    args.extend_from_slice(extra);
    nerf(&args)
}

/// The mean held-out PSNR of `nerf eval`.
fn heldout_psnr(run: &Path) -> f64 {
    let out = run.join("eval");
    ok(&nerf(&["eval", "--run", &s(run), "--out", &s(&out)]));
    let metrics: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("metrics.json")).unwrap()).unwrap();
    metrics["mean_psnr"].as_f64().unwrap_or(f64::INFINITY)
}

/// Every parameter and optimizer moment in the run's checkpoint is finite, and the
/// occupancy estimate holds no NaN (+inf marks a cell not yet estimated).
fn checkpoint_is_finite(run: &Path) -> bool {
    let ckpt = nerf_mlp::load_checkpoint::<f32>(&run.join("checkpoint.npz")).unwrap();
    let finite = |v: &[f32]| v.iter().all(|x| x.is_finite());
    ckpt.networks.iter().all(|n| {
        finite(n.mlp.params())
            && n.adam.as_ref().is_none_or(|a| {
                let (m, v) = a.moments();
                finite(m) && finite(v)
            })
    }) && ckpt.arrays.iter().all(|a| {
        if a.name == "occupancy_density" {
            a.values.iter().all(|x| !x.is_nan())
        } else {
            finite(&a.values)
        }
    })
}

/// The losses of log.csv.
fn losses(run: &Path) -> Vec<f64> {
    std::fs::read_to_string(run.join("log.csv"))
        .unwrap()
        .lines()
        .skip(1)
        .map(|l| l.split(',').nth(2).unwrap().parse().unwrap())
        .collect()
}

/// The tiny preset made smaller (it is the slow one); the fast preset is used as it is. At
/// 256 rays per step (512 until CI ran over its time) the 150-step run at scale 1 scores
/// 17.3 dB held-out against 17.9, in half the time (15 s against 29 on a 2-core EPYC).
const TINY_SMALL: [&str; 8] = [
    "--set",
    "width=64",
    "--set",
    "colour_width=32",
    "--set",
    "coarse_samples=32",
    "--set",
    "fine_samples=32",
];

#[test]
fn a_scene_in_millimetres_or_kilometres_trains_to_the_same_psnr() {
    let tmp = tempfile::tempdir().unwrap();
    let scenes: Vec<(f64, String)> = [1.0, 1e-3, 1e3]
        .into_iter()
        .map(|scale| {
            let dir = tmp.path().join(format!("scene_{scale}"));
            (scale, common::scene_at(&dir, 24, 40, 2, scale))
        })
        .collect();
    for (preset, steps, extra) in [("tiny", 150, &TINY_SMALL[..]), ("fast", 100, &[][..])] {
        let mut psnr = Vec::new();
        for (scale, scene) in &scenes {
            let scale = *scale;
            let run = tmp.path().join(format!("{preset}_{scale}"));
            let out = train(scene, &run, preset, steps, extra);
            ok(&out);
            if scale != 1.0 {
                let err = String::from_utf8_lossy(&out.stderr);
                assert!(err.contains("world units x"), "{err}");
            }
            psnr.push(heldout_psnr(&run));
        }
        eprintln!("{preset}: held-out PSNR at scale 1, 1e-3, 1e3: {psnr:?}");
        assert!(psnr[0] > 15.0, "{preset} did not learn: {psnr:?}");
        for p in &psnr[1..] {
            assert!(
                (p - psnr[0]).abs() <= 0.5,
                "{preset}: {psnr:?} differ by more than 0.5 dB"
            );
        }
    }
}

/// Replaces every image of the scene with one colour.
fn paint(scene: &Path, value: u8) {
    for split in ["train", "test"] {
        for e in std::fs::read_dir(scene.join(split)).unwrap() {
            let p = e.unwrap().path();
            let (w, h) = image::image_dimensions(&p).unwrap();
            image::RgbaImage::from_pixel(w, h, image::Rgba([value, value, value, 255]))
                .save(&p)
                .unwrap();
        }
    }
}

#[test]
fn all_white_and_all_black_images_train_without_nan() {
    let tmp = tempfile::tempdir().unwrap();
    for (name, value) in [("white", 255), ("black", 0)] {
        let scene = tmp.path().join(name).join("scene");
        common::scene_at(&scene, 16, 8, 1, 1.0);
        paint(&scene, value);
        for preset in ["tiny", "fast"] {
            let run = tmp.path().join(name).join(preset);
            // The tiny preset narrowed, as above (its 60 steps took 33 s each at full width).
            let extra = if preset == "tiny" {
                &TINY_SMALL[..]
            } else {
                &[]
            };
            ok(&train(&s(&scene), &run, preset, 60, extra));
            let l = losses(&run);
            assert_eq!(l.len(), 60, "{name} {preset}");
            assert!(l.iter().all(|v| v.is_finite()), "{name} {preset}: {l:?}");
            // It learns the colour: the loss ends far below where it started.
            assert!(
                l[59] < 0.1 * l[0] || l[59] < 1e-4,
                "{name} {preset}: {} -> {}",
                l[0],
                l[59]
            );
            assert!(checkpoint_is_finite(&run), "{name} {preset}");
            let psnr = heldout_psnr(&run);
            assert!(psnr > 20.0, "{name} {preset}: held-out PSNR {psnr}");
        }
    }
}

#[test]
fn a_learning_rate_100x_too_high_is_caught_with_the_step_and_the_last_good_checkpoint() {
    let tmp = tempfile::tempdir().unwrap();
    let scene = common::scene_at(&tmp.path().join("scene"), 24, 12, 2, 1.0);
    // The presets' rates are 5e-3 (tiny) and 1e-2 (fast).
    for (preset, lr) in [("tiny", "0.5"), ("fast", "1.0")] {
        let run = tmp.path().join(preset);
        let lr = format!("learning_rate={lr}");
        let out = train(
            &scene,
            &run,
            preset,
            300,
            &["--set", &lr, "--set", "checkpoint_every=5"],
        );
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(!out.status.success(), "{preset}: {err}");
        assert!(!err.contains("panicked"), "{err}");
        // The final error (a divergence before the first checkpoint restarts first).
        let at: u64 = err
            .split("training diverged at step ")
            .nth(1)
            .unwrap_or_else(|| panic!("{preset}: {err}"))
            .split_whitespace()
            .next()
            .unwrap()
            .parse()
            .unwrap();
        assert!(at < 300, "{preset}: caught only at step {at}");
        // The checkpoint kept is one from before the blow-up, and loads. The tiny network
        // saturates at once (the loss doubles at step 2), before its first checkpoint.
        if !run.join("checkpoint.npz").is_file() {
            assert!(err.contains("no checkpoint had been written yet"), "{err}");
            assert!(at <= 12, "{preset}: no checkpoint, caught at {at}");
            // Each start before the last was restarted from the next seed (max_restarts 5).
            assert_eq!(err.matches("restarting from seed").count(), 5, "{err}");
            assert!(err.contains("(restart 5)"), "{err}");
            continue;
        }
        assert!(err.contains("last good checkpoint"), "{preset}: {err}");
        let ckpt = nerf_mlp::load_checkpoint::<f32>(&run.join("checkpoint.npz")).unwrap();
        let meta: serde_json::Value = serde_json::from_str(&ckpt.metadata).unwrap();
        let kept = meta["train"]["step"].as_u64().unwrap();
        assert!(kept < at, "{preset}: kept step {kept}, caught at {at}");
        assert!(
            err.contains(&format!("(step {kept}, restart 0) is kept")),
            "{err}"
        );
        assert!(checkpoint_is_finite(&run));
    }
}
