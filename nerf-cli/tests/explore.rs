//! `nerf explore`: the headless mode's frames follow the keys, and the real window under
//! Xvfb reacts to keys sent with xdotool (skipped without Xvfb and xdotool, except where
//! `NERF_REQUIRE_XVFB=1`, as CI sets it).
#![allow(clippy::unwrap_used)]

use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};
use std::time::Duration;

use nerf_pose::nalgebra::{Matrix4, Vector3};

mod common;
use common::{nerf, s};

fn ok(out: &Output) {
    common::ok(out);
}

/// A briefly trained run on a small procedural scene.
fn trained(dir: &Path) -> PathBuf {
    let scene = PathBuf::from(common::scene_at(&dir.join("scene"), 24, 8, 1, 1.0));
    let run = dir.join("run");
    ok(&nerf(&[
        "train",
        "--data",
        &s(&scene),
        "--out",
        &s(&run),
        "--preset",
        "tiny",
        "--steps",
        "3",
        "--set",
        "width=16",
        "--set",
        "colour_width=8",
        "--set",
        "coarse_samples=8",
        "--set",
        "fine_samples=4",
        "--set",
        "rays_per_step=64",
        "--set",
        "eval_every=0",
        "--set",
        "restart_check_step=0",
    ]));
    run
}

fn pose(path: &Path) -> Matrix4<f64> {
    let v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap();
    Matrix4::from_fn(|r, c| v["transform_matrix"][r][c].as_f64().unwrap())
}

fn column(m: &Matrix4<f64>, c: usize) -> Vector3<f64> {
    Vector3::new(m[(0, c)], m[(1, c)], m[(2, c)])
}

#[test]
fn headless_frames_follow_the_keys() {
    let tmp = tempfile::tempdir().unwrap();
    let run = trained(tmp.path());
    let out = tmp.path().join("frames");
    ok(&nerf(&[
        "explore",
        "--run",
        &s(&run),
        "--keys",
        "wajk",
        "--step",
        "0.25",
        "--out",
        &s(&out),
    ]));
    let p: Vec<Matrix4<f64>> = (0..4)
        .map(|i| pose(&out.join(format!("frame_{i:03}.json"))))
        .collect();
    assert!(out.join("frame_003.png").is_file());
    let start = pose_of_first_training_view(tmp.path());
    // W: 0.25 along the camera's -z.
    let moved = column(&p[0], 3) - column(&start, 3);
    assert!(
        (moved - (-column(&start, 2) * 0.25)).norm() < 1e-9,
        "{moved}"
    );
    // A: 0.25 along the camera's -x.
    let moved = column(&p[1], 3) - column(&p[0], 3);
    assert!(
        (moved - (-column(&p[0], 0) * 0.25)).norm() < 1e-9,
        "{moved}"
    );
    // J, K turn in place.
    for i in [2, 3] {
        assert!((column(&p[i], 3) - column(&p[1], 3)).norm() < 1e-12);
        assert!((column(&p[i], 2) - column(&p[i - 1], 2)).norm() > 1e-3);
    }
    let bad = nerf(&[
        "explore",
        "--run",
        &s(&run),
        "--keys",
        "wz",
        "--out",
        &s(&out),
    ]);
    assert!(!bad.status.success());
    assert!(String::from_utf8_lossy(&bad.stderr).contains("'z'"));
}

fn pose_of_first_training_view(dir: &Path) -> Matrix4<f64> {
    let v: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(dir.join("scene/transforms_train.json")).unwrap(),
    )
    .unwrap();
    Matrix4::from_fn(|r, c| v["frames"][0]["transform_matrix"][r][c].as_f64().unwrap())
}

fn have(tool: &str) -> bool {
    Command::new("sh")
        .args(["-c", &format!("command -v {tool}")])
        .stdout(Stdio::null())
        .status()
        .is_ok_and(|s| s.success())
}

fn xdotool(display: &str, args: &[&str]) -> Output {
    Command::new("xdotool")
        .args(args)
        .env("DISPLAY", display)
        .output()
        .unwrap()
}

#[test]
fn the_window_reacts_to_keys_under_xvfb() {
    if !(have("Xvfb") && have("xdotool")) {
        assert!(
            std::env::var("NERF_REQUIRE_XVFB").as_deref() != Ok("1"),
            "NERF_REQUIRE_XVFB=1 but Xvfb or xdotool is missing (apt-get install xvfb xdotool)"
        );
        eprintln!("skipping: Xvfb and xdotool are not installed (apt-get install xvfb xdotool)");
        return;
    }
    let tmp = tempfile::tempdir().unwrap();
    let run = trained(tmp.path());
    let display = format!(":{}", 90 + std::process::id() % 500);
    // -noreset: by default Xvfb resets when its last client leaves, and a client that connects
    // during the reset gets no display. The xdotool polls below connect and leave over and over,
    // so without it `nerf explore`'s XOpenDisplay failed now and then (47 of 400 connections
    // under two polling loops, none with it).
    let mut xvfb = Command::new("Xvfb")
        .args([
            display.as_str(),
            "-screen",
            "0",
            "800x600x24",
            "-nolisten",
            "tcp",
            "-noreset",
        ])
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    // Xvfb answers once it is up; under load that takes longer than a fixed pause.
    let up = (0..300).any(|_| {
        std::thread::sleep(Duration::from_millis(100));
        xdotool(&display, &["getdisplaygeometry"]).status.success()
    });
    assert!(up, "Xvfb did not start on {display} within 30 s");
    let shots = tmp.path().join("shots");
    let mut app = Command::new(env!("CARGO_BIN_EXE_nerf"))
        .args([
            "explore",
            "--run",
            &s(&run),
            "--step",
            "0.5",
            "--out",
            &s(&shots),
        ])
        .env("DISPLAY", &display)
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let mut window = String::new();
    for _ in 0..300 {
        let out = xdotool(&display, &["search", "--name", "nerf explore"]);
        window = String::from_utf8_lossy(&out.stdout)
            .lines()
            .next()
            .unwrap_or("")
            .to_owned();
        if !window.is_empty() {
            break;
        }
        std::thread::sleep(Duration::from_millis(100));
    }
    let result = std::panic::catch_unwind(|| {
        assert!(!window.is_empty(), "no window appeared");
        xdotool(&display, &["windowfocus", "--sync", &window]);
        std::thread::sleep(Duration::from_millis(500));
        // Held long enough for the window's frame loop to see the key down.
        let key = |k: &str| {
            xdotool(&display, &["keydown", k]);
            std::thread::sleep(Duration::from_millis(400));
            xdotool(&display, &["keyup", k]);
            std::thread::sleep(Duration::from_millis(600));
        };
        key("p");
        for _ in 0..4 {
            key("w");
        }
        key("Left");
        key("p");
        key("Escape");
    });
    let exited = (0..50).any(|_| {
        std::thread::sleep(Duration::from_millis(100));
        app.try_wait().unwrap().is_some()
    });
    if !exited {
        let _ = app.kill();
    }
    let _ = xvfb.kill();
    let _ = xvfb.wait();
    let out = app.wait_with_output().unwrap();
    let err = String::from_utf8_lossy(&out.stderr).into_owned();
    if let Err(e) = result {
        let what = e
            .downcast_ref::<String>()
            .cloned()
            .or_else(|| e.downcast_ref::<&str>().map(|m| (*m).to_owned()))
            .unwrap_or_default();
        panic!("{what}; nerf explore wrote: {err}");
    }
    assert!(exited, "Escape did not close the window: {err}");
    let a = std::fs::read(shots.join("snapshot_000.png")).unwrap_or_else(|e| panic!("{e}: {err}"));
    let b = std::fs::read(shots.join("snapshot_001.png")).unwrap_or_else(|e| panic!("{e}: {err}"));
    assert_ne!(a, b, "the picture did not change after W W W W Left");
    let (p0, p1) = (
        pose(&shots.join("snapshot_000.json")),
        pose(&shots.join("snapshot_001.json")),
    );
    assert!(
        (column(&p1, 3) - column(&p0, 3)).norm() > 0.5,
        "the camera did not move"
    );
}
