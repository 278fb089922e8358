//! `nerf train`, `eval`, `render` and `metrics` end to end on the procedural scene (small).
#![allow(clippy::unwrap_used)]

use std::path::Path;
use std::process::{Command, Output};

mod common;
use common::{nerf, ok, s};

/// A small scene: 24 x 24, 12 training and 2 held-out views.
fn scene(dir: &Path) -> String {
    common::scene_at(&dir.join("scene"), 24, 12, 2, 1.0)
}

/// Settings for a quick run.
const SMALL: &[&str] = &[
    "--preset",
    "tiny",
    "--set",
    "width=32",
    "--set",
    "colour_width=16",
    "--set",
    "coarse_samples=16",
    "--set",
    "fine_samples=8",
    "--set",
    "rays_per_step=128",
    "--set",
    "log_every=1",
    "--set",
    "eval_every=5",
    "--set",
    "eval_views=1",
    "--set",
    "checkpoint_every=4",
    "--set",
    "restart_check_step=0",
    "--set",
    "lanes=2",
];

fn train(scene: &str, out: &Path, extra: &[&str]) -> Output {
    let mut args = vec!["train", "--data", scene, "--out"];
    let out = s(out);
    args.push(&out);
    args.extend_from_slice(SMALL);
    args.extend_from_slice(extra);
    nerf(&args)
}

fn losses(run: &Path) -> Vec<(String, String)> {
    std::fs::read_to_string(run.join("log.csv"))
        .unwrap()
        .lines()
        .skip(1)
        .map(|l| {
            let f: Vec<&str> = l.split(',').collect();
            (f[0].to_owned(), f[2].to_owned())
        })
        .collect()
}

#[test]
fn resumed_run_reproduces_the_uninterrupted_losses() {
    let tmp = tempfile::tempdir().unwrap();
    let scene = scene(tmp.path());
    let straight = tmp.path().join("straight");
    ok(&train(&scene, &straight, &["--steps", "12", "--seed", "3"]));
    let split = tmp.path().join("split");
    ok(&train(&scene, &split, &["--steps", "7", "--seed", "3"]));
    // Resume from the step-7 checkpoint (written at the end) to step 12.
    ok(&nerf(&[
        "train",
        "--data",
        &scene,
        "--out",
        &s(&split),
        "--resume",
        "--steps",
        "12",
    ]));
    let (a, b) = (losses(&straight), losses(&split));
    assert_eq!(a.len(), 12);
    assert_eq!(a, b, "resumed losses differ from the uninterrupted run");
    // A different seed gives different losses (the comparison can fail).
    let other = tmp.path().join("other");
    ok(&train(&scene, &other, &["--steps", "3", "--seed", "4"]));
    assert_ne!(losses(&other)[..3], a[..3]);
    // The documented config is there and reads back as the run's settings.
    let config = std::fs::read_to_string(straight.join("config.toml")).unwrap();
    assert!(
        config.contains("# Width of the trunk layers.\nwidth = 32"),
        "{config}"
    );
    assert!(straight.join("curve.png").is_file());
    assert!(straight.join("poses.png").is_file());
}

/// `--resume --set` changes the learning rate from the resumed step on (and the checkpoint
/// keeps it); a setting of the model's shape is refused, naming it, and so is `--config`.
#[test]
fn a_resumed_run_takes_a_new_learning_rate_and_refuses_a_new_shape() {
    let tmp = tempfile::tempdir().unwrap();
    let scene = scene(tmp.path());
    let run = tmp.path().join("run");
    ok(&train(&scene, &run, &["--steps", "4"]));
    let resume = |extra: &[&str]| {
        let run = s(&run);
        let mut args = vec!["train", "--data", &scene, "--out", &run, "--resume"];
        args.extend_from_slice(extra);
        nerf(&args)
    };
    ok(&resume(&["--steps", "6", "--set", "learning_rate=1e-4"]));
    ok(&resume(&["--steps", "7"]));
    let rates: Vec<f64> = std::fs::read_to_string(run.join("log.csv"))
        .unwrap()
        .lines()
        .skip(1)
        .map(|l| l.split(',').nth(5).unwrap().parse().unwrap())
        .collect();
    assert_eq!(rates.len(), 7);
    assert!(rates[3] > 1e-3, "{rates:?}");
    assert!(rates[4..].iter().all(|&r| r < 1.01e-4), "{rates:?}");
    let out = resume(&["--steps", "8", "--set", "width=64"]);
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("network.width"), "{err}");
    let config = tmp.path().join("more.toml");
    std::fs::write(&config, "width = 64\n").unwrap();
    let out = resume(&["--steps", "8", "--config", &s(&config)]);
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("applies when a run starts"), "{err}");
}

#[test]
fn training_learns_and_eval_render_metrics_write_their_outputs() {
    let tmp = tempfile::tempdir().unwrap();
    let scene = scene(tmp.path());
    let run = tmp.path().join("run");
    let out = ok(&train(
        &scene,
        &run,
        &["--steps", "60", "--set", "learning_rate=5e-3"],
    ));
    assert!(out.contains("held-out PSNR"), "{out}");
    let rows = losses(&run);
    let first: f64 = rows[0].1.parse().unwrap();
    let last: f64 = rows.last().unwrap().1.parse().unwrap();
    assert!(last < 0.5 * first, "loss {first} -> {last}");

    ok(&nerf(&["eval", "--run", &s(&run)]));
    let report: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(run.join("eval/metrics.json")).unwrap())
            .unwrap();
    assert_eq!(report["views"], 2);
    assert_eq!(report["steps"], 60);
    assert_eq!(report["preset"], "tiny");
    let psnr = report["mean_psnr"].as_f64().unwrap();
    let ssim = report["mean_ssim"].as_f64().unwrap();
    assert!(psnr > 10.0 && (0.0..=1.0).contains(&ssim), "{report}");
    let side = image::open(run.join("eval/test_012.png")).unwrap();
    assert_eq!((side.width(), side.height()), (72, 24));

    // An orbit split in two slices: the GIF appears when the second completes the set.
    let gif = run.join("orbit.gif");
    let slice = |frames: &str| {
        nerf(&[
            "render",
            "--run",
            &s(&run),
            "--orbit",
            "--frames",
            frames,
            "--total",
            "4",
            "--depth",
            "--out",
            &s(&gif),
        ])
    };
    ok(&slice("0..2"));
    assert!(run.join("orbit_frames/frame_0001.png").is_file());
    assert!(run.join("orbit_frames/frame_0001_depth.png").is_file());
    assert!(!gif.exists());
    ok(&slice("2..4"));
    let decoder = image::codecs::gif::GifDecoder::new(std::io::BufReader::new(
        std::fs::File::open(&gif).unwrap(),
    ))
    .unwrap();
    use image::AnimationDecoder;
    assert_eq!(decoder.into_frames().count(), 4);

    // One novel view from a pose file: the written frame pose renders the same picture.
    let pose = run.join("orbit_frames/frame_0002.json");
    let single = tmp.path().join("single");
    ok(&nerf(&[
        "render",
        "--run",
        &s(&run),
        "--pose",
        &s(&pose),
        "--out",
        &s(&single),
    ]));
    let a = s(&single.join("frame_0002.png"));
    let b = s(&run.join("orbit_frames/frame_0002.png"));
    let m: serde_json::Value = serde_json::from_str(&ok(&nerf(&["metrics", &a, &b]))).unwrap();
    assert_eq!(m["psnr"], "inf", "{m}");
    assert_eq!(m["ssim"], 1.0);
    // The orbit's camera_path.json (nerfstudio's format) renders the same frames again; a
    // broken one is a clear error naming the file and the camera.
    let cp = run.join("orbit_frames/camera_path.json");
    let again = tmp.path().join("again");
    ok(&nerf(&[
        "render",
        "--run",
        &s(&run),
        "--path",
        &s(&cp),
        "--out",
        &s(&again),
    ]));
    for i in 0..4 {
        let name = format!("frame_{i:04}.png");
        let a = s(&again.join(&name));
        let b = s(&run.join("orbit_frames").join(&name));
        let m: serde_json::Value = serde_json::from_str(&ok(&nerf(&["metrics", &a, &b]))).unwrap();
        assert!(
            m["psnr"] == "inf" || m["psnr"].as_f64().unwrap() > 50.0,
            "{name}: {m}"
        );
    }
    let mut broken: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&cp).unwrap()).unwrap();
    broken["camera_path"][2]["camera_to_world"][5] = serde_json::json!(9.0);
    let bad = tmp.path().join("bad_path.json");
    std::fs::write(&bad, broken.to_string()).unwrap();
    let out = nerf(&[
        "render",
        "--run",
        &s(&run),
        "--path",
        &s(&bad),
        "--out",
        &s(&again),
    ]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        !out.status.success() && err.contains("bad_path.json") && err.contains("camera 2"),
        "{err}"
    );
    let truth = s(&Path::new(&scene).join("test/r_000.png"));
    let m: serde_json::Value = serde_json::from_str(&ok(&nerf(&["metrics", &a, &truth]))).unwrap();
    assert!(m["psnr"].as_f64().unwrap() < 60.0 && m["ssim"].as_f64().unwrap() < 1.0);
}

#[test]
fn restarts_when_held_out_psnr_stays_low() {
    let tmp = tempfile::tempdir().unwrap();
    let scene = scene(tmp.path());
    let run = tmp.path().join("run");
    let out = train(
        &scene,
        &run,
        &[
            "--steps",
            "6",
            "--set",
            "restart_check_step=3",
            "--set",
            "restart_min_psnr=99",
            "--set",
            "max_restarts=2",
        ],
    );
    ok(&out);
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(err.matches("restarting from seed").count(), 2, "{err}");
    let log = std::fs::read_to_string(run.join("log.csv")).unwrap();
    let last = log.lines().last().unwrap();
    let fields: Vec<&str> = last.split(',').collect();
    assert!(fields[0] == "6" && fields[6] == "2", "{log}");
}

#[test]
fn bad_settings_are_clear_errors() {
    let tmp = tempfile::tempdir().unwrap();
    let scene = scene(tmp.path());
    let run = tmp.path().join("run");
    let out = train(&scene, &run, &["--steps", "2", "--set", "widht=3"]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        !out.status.success() && err.contains("unknown setting \"widht\""),
        "{err}"
    );
    let out = nerf(&[
        "train",
        "--data",
        &scene,
        "--out",
        &s(&run),
        "--resume",
        "--steps",
        "2",
    ]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        !out.status.success() && err.contains("checkpoint.npz"),
        "{err}"
    );
    let out = train(&s(&tmp.path().join("nowhere")), &run, &["--steps", "2"]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success() && err.contains("nowhere"), "{err}");
    assert!(!err.contains("panicked"), "{err}");
}

#[test]
fn ctrl_c_checkpoints_and_resume_continues() {
    let tmp = tempfile::tempdir().unwrap();
    let scene = scene(tmp.path());
    let run = tmp.path().join("run");
    let mut args: Vec<String> = [
        "train",
        "--data",
        &scene,
        "--out",
        &s(&run),
        "--steps",
        "100000",
    ]
    .iter()
    .map(|a| a.to_string())
    .collect();
    args.extend(SMALL.iter().map(|a| a.to_string()));
    args.extend(["--set".into(), "checkpoint_every=100000".into()]);
    let child = Command::new(env!("CARGO_BIN_EXE_nerf"))
        .args(&args)
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    // Wait until training is under way.
    let log = run.join("log.csv");
    for _ in 0..600 {
        if losses_if_any(&log) >= 3 {
            break;
        }
        std::thread::sleep(std::time::Duration::from_millis(50));
    }
    let status = Command::new("kill")
        .args(["-INT", &child.id().to_string()])
        .status()
        .unwrap();
    assert!(status.success());
    let out = child.wait_with_output().unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        out.status.success() && err.contains("interrupted at step"),
        "{err}"
    );
    let ckpt_step = |run: &Path| {
        let rows = losses(run);
        rows.last().unwrap().0.parse::<u64>().unwrap()
    };
    let stopped = ckpt_step(&run);
    assert!(stopped >= 3);
    let target = (stopped + 2).to_string();
    ok(&nerf(&[
        "train",
        "--data",
        &scene,
        "--out",
        &s(&run),
        "--resume",
        "--steps",
        &target,
    ]));
    assert_eq!(ckpt_step(&run), stopped + 2);
}

fn losses_if_any(log: &Path) -> usize {
    std::fs::read_to_string(log).map_or(0, |t| t.lines().count().saturating_sub(1))
}

/// The fast preset (hash grid, spherical harmonics, occupancy grid) learns, resumes with the
/// same losses (its table, Adam state and occupancy grid are in the checkpoint), and
/// rendering through the grid agrees with dense marching within 0.2 dB.
#[test]
fn fast_preset_learns_resumes_and_the_grid_matches_dense_sampling() {
    let tmp = tempfile::tempdir().unwrap();
    let scene = scene(tmp.path());
    let fast: &[&str] = &[
        "--preset",
        "fast",
        "--set",
        "hash_log2_table_size=12",
        "--set",
        "hash_finest_resolution=64",
        "--set",
        "occupancy_resolution=16",
        "--set",
        "occupancy_every=4",
        "--set",
        "rays_per_step=256",
        "--set",
        "log_every=1",
        "--set",
        "eval_every=0",
        "--set",
        "lanes=2",
        // The split run's first leg has a budget of 22 steps, and the cooldown follows the
        // budget (nerf-train's `schedule.rs` resumes a run inside its cooldown).
        "--set",
        "cooldown=0",
    ];
    let run = |dir: &Path, extra: &[&str]| {
        let mut args = vec!["train", "--data", &scene, "--out"];
        let d = s(dir);
        args.push(&d);
        args.extend_from_slice(fast);
        args.extend_from_slice(extra);
        nerf(&args)
    };
    let straight = tmp.path().join("straight");
    ok(&run(&straight, &["--steps", "40"]));
    let split = tmp.path().join("split");
    ok(&run(&split, &["--steps", "22"]));
    ok(&nerf(&[
        "train",
        "--data",
        &scene,
        "--out",
        &s(&split),
        "--resume",
        "--steps",
        "40",
    ]));
    assert_eq!(
        losses(&straight),
        losses(&split),
        "resumed fast run differs"
    );
    let rows = losses(&straight);
    let first: f64 = rows[0].1.parse().unwrap();
    let last: f64 = rows.last().unwrap().1.parse().unwrap();
    assert!(last < 0.5 * first, "loss {first} -> {last}");
    ok(&nerf(&["eval", "--run", &s(&straight)]));
    ok(&nerf(&[
        "eval",
        "--run",
        &s(&straight),
        "--dense",
        "--out",
        &s(&straight.join("dense")),
    ]));
    let psnr = |p: &Path| -> f64 {
        let m: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(p).unwrap()).unwrap();
        m["mean_psnr"].as_f64().unwrap()
    };
    let (grid, dense) = (
        psnr(&straight.join("eval/metrics.json")),
        psnr(&straight.join("dense/metrics.json")),
    );
    assert!(
        (grid - dense).abs() <= 0.2,
        "grid {grid:.3} dB vs dense {dense:.3} dB"
    );
}

/// A learning rate far too high: training stops with the step and a clear message, keeps the
/// last good checkpoint, and does not panic.
#[test]
fn divergence_stops_with_the_step_and_keeps_the_checkpoint() {
    let tmp = tempfile::tempdir().unwrap();
    let scene = scene(tmp.path());
    let run = tmp.path().join("run");
    let out = train(
        &scene,
        &run,
        &[
            "--steps",
            "50",
            "--set",
            "learning_rate=1e30",
            "--set",
            "checkpoint_every=1",
        ],
    );
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "{err}");
    assert!(err.contains("training diverged at step"), "{err}");
    assert!(err.contains("last good checkpoint"), "{err}");
    assert!(!err.contains("panicked"), "{err}");
    assert!(run.join("checkpoint.npz").is_file());
}

#[test]
fn poses_are_drawn_as_png_and_svg() {
    let tmp = tempfile::tempdir().unwrap();
    let scene = scene(tmp.path());
    for name in ["poses.png", "poses.svg"] {
        let out = tmp.path().join(name);
        ok(&nerf(&["poses", "--data", &scene, "--out", &s(&out)]));
        assert!(std::fs::metadata(&out).unwrap().len() > 1000, "{name}");
    }
    let svg = std::fs::read_to_string(tmp.path().join("poses.svg")).unwrap();
    assert!(
        svg.starts_with("<svg") && svg.contains("14 cameras"),
        "{}",
        &svg[..200]
    );
}
