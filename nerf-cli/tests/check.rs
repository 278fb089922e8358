//! `nerf check` end to end on the procedural scene, and `nerf train --exclude` following its
//! advice.
#![allow(clippy::unwrap_used)]

mod common;

use common::{nerf, ok, s, scene_at};

#[test]
fn check_finds_a_blurred_frame_and_train_leaves_it_out() {
    let tmp = tempfile::tempdir().unwrap();
    let scene = scene_at(&tmp.path().join("scene"), 48, 16, 4, 1.0);
    let report = tmp.path().join("report");
    let out = ok(&nerf(&["check", "--data", &scene, "--out", &s(&report)]));
    assert!(out.contains("verdict: no problem found"), "{out}");
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(report.join("check.json")).unwrap()).unwrap();
    assert_eq!(json["images"], 20);
    for key in [
        "per_image",
        "problems",
        "coverage",
        "geometry",
        "unregistered",
    ] {
        assert!(json.get(key).is_some(), "{key} missing: {json}");
    }
    assert!(image::open(report.join("check.png")).is_ok());

    // Blur one training frame: the check names it and says how to leave it out.
    let frame = tmp.path().join("scene/train/r_005.png");
    let img = image::open(&frame).unwrap().to_rgba8();
    image::imageops::blur(&img, 3.0).save(&frame).unwrap();
    let out = ok(&nerf(&["check", "--data", &scene, "--out", &s(&report)]));
    assert!(
        out.contains("[blurred]") && out.contains("--exclude train/r_005.png"),
        "{out}"
    );

    // Training warns at start; with --exclude the frame is left out, and the run remembers.
    let run = tmp.path().join("run");
    let run_arg = s(&run);
    let train = |extra: &[&str]| {
        let mut args = vec![
            "train", "--data", &scene, "--out", &run_arg, "--preset", "tiny", "--steps", "4",
        ];
        args.extend(extra);
        nerf(&args)
    };
    let warned = train(&[]);
    ok(&warned);
    assert!(String::from_utf8_lossy(&warned.stderr).contains("check: 1 image(s) are blurred"));
    let left = train(&["--exclude", "train/r_005.png"]);
    ok(&left);
    let err = String::from_utf8_lossy(&left.stderr);
    assert!(
        err.contains("left out 1 image(s)") && !err.contains("[blurred]"),
        "{err}"
    );
    let eval = ok(&nerf(&["eval", "--run", &s(&run)]));
    assert!(eval.starts_with("4 views"), "{eval}");
    let bad = train(&["--exclude", "r_999"]);
    assert!(
        !bad.status.success()
            && String::from_utf8_lossy(&bad.stderr).contains("no image is named \"r_999\"")
    );
}
