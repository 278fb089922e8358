//! `nerf mesh`, `nerf points`, MP4 video and `nerf explore --record` end to end, on a short
//! `fast` run of the procedural scene; the files are read back by trimesh
//! (`scripts/check_ply.py`), a reader independent of ours.
#![allow(clippy::unwrap_used, clippy::print_stderr)]

mod common;

use std::path::Path;
use std::process::Command;

use common::{nerf, ok, s, scene_at};

/// CI sets this: the external programs (ffmpeg, python3 with trimesh) must be there.
fn tools_required() -> bool {
    std::env::var_os("NERF_REQUIRE_TOOLS").is_some()
}

fn has(program: &str, args: &[&str]) -> bool {
    Command::new(program)
        .args(args)
        .output()
        .is_ok_and(|o| o.status.success())
}

/// trimesh's reading of `files`, one JSON object each; `None` (skipped, said so) without
/// python3 and trimesh outside CI.
fn read_back(files: &[&Path]) -> Option<Vec<serde_json::Value>> {
    if !has("python3", &["-c", "import trimesh"]) {
        assert!(
            !tools_required(),
            "NERF_REQUIRE_TOOLS: python3 with trimesh is missing"
        );
        eprintln!(
            "skipping the independent PLY reader: no python3 with trimesh (pip install trimesh)"
        );
        return None;
    }
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("../scripts/check_ply.py");
    let out = Command::new("python3")
        .arg(script)
        .args(files)
        .output()
        .unwrap();
    let stdout = ok(&out);
    Some(
        stdout
            .lines()
            .map(|l| serde_json::from_str(l).unwrap())
            .collect(),
    )
}

/// The number before `word` in `text` ("... 123 vertices ...").
fn count_before(text: &str, word: &str) -> u64 {
    let at = text
        .find(word)
        .unwrap_or_else(|| panic!("{word:?} in {text}"));
    text[..at]
        .split_whitespace()
        .last()
        .unwrap()
        .parse()
        .unwrap()
}

#[test]
fn meshes_points_videos_and_recorded_flights_of_a_fast_run() {
    let tmp = tempfile::tempdir().unwrap();
    let scene = scene_at(&tmp.path().join("scene"), 32, 30, 2, 1.0);
    let run = tmp.path().join("run");
    ok(&nerf(&[
        "train",
        "--data",
        &scene,
        "--out",
        &s(&run),
        "--preset",
        "fast",
        "--steps",
        "300",
        // A quarter of the preset's rays: as good a field at 32x32 in a third of the time.
        "--set",
        "rays_per_step=1024",
    ]));

    // A coloured mesh, PLY and OBJ; trimesh reads what we say we wrote.
    let ply = tmp.path().join("mesh.ply");
    let said = ok(&nerf(&[
        "mesh",
        "--run",
        &s(&run),
        "--out",
        &s(&ply),
        "--resolution",
        "64",
    ]));
    let (vertices, triangles) = (
        count_before(&said, "vertices"),
        count_before(&said, "triangles"),
    );
    assert!(triangles > 500, "{said}");
    let obj = tmp.path().join("mesh.obj");
    ok(&nerf(&[
        "mesh",
        "--run",
        &s(&run),
        "--out",
        &s(&obj),
        "--resolution",
        "64",
    ]));
    let points = tmp.path().join("points.ply");
    let said_points = ok(&nerf(&[
        "points",
        "--run",
        &s(&run),
        "--out",
        &s(&points),
        "--max",
        "5000",
        "--check",
        "2",
    ]));
    assert!(
        said_points.contains("mean over 2 held-out views"),
        "{said_points}"
    );
    let n_points = count_before(&said_points, "points from");
    assert!((1000..=5000).contains(&n_points), "{said_points}");
    if let Some(read) = read_back(&[&ply, &obj, &points]) {
        for (r, (v, f)) in
            read.iter()
                .zip([(vertices, triangles), (vertices, triangles), (n_points, 0)])
        {
            assert_eq!(
                (r["vertices"].as_u64(), r["faces"].as_u64()),
                (Some(v), Some(f)),
                "{r}"
            );
            assert_eq!(r["colours"], true, "{r}");
        }
    }

    // Bad requests are clear errors, and nothing is written.
    for (args, says) in [
        (vec!["--threshold", "-1"], "--threshold -1"),
        (vec!["--box", "1,2,3"], "six numbers"),
        (vec!["--box", "1,0,0,0,1,1"], "lower corner"),
        (vec!["--threshold", "1e30"], "no surface"),
    ] {
        let bad = tmp.path().join("bad.ply");
        let (run_arg, bad_arg) = (s(&run), s(&bad));
        let mut all = vec![
            "mesh",
            "--run",
            &run_arg,
            "--out",
            &bad_arg,
            "--resolution",
            "16",
        ];
        all.extend(args);
        let out = nerf(&all);
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(!out.status.success() && err.contains(says), "{says}: {err}");
        assert!(!bad.exists());
    }
    let out = nerf(&[
        "mesh",
        "--run",
        &s(&run),
        "--out",
        &s(&tmp.path().join("m.stl")),
    ]);
    assert!(String::from_utf8_lossy(&out.stderr).contains(".ply or .obj"));

    // A flight recorded as keyframes renders through nerf render --path.
    let path = tmp.path().join("flight.json");
    let said = ok(&nerf(&[
        "explore",
        "--run",
        &s(&run),
        "--keys",
        "ww dd ",
        "--out",
        &s(&tmp.path().join("fly")),
        "--record",
        &s(&path),
        "--keyframes",
        "--fps",
        "4",
    ]));
    assert!(said.contains("recorded 2 keyframes"), "{said}");
    let flown = tmp.path().join("flown");
    ok(&nerf(&[
        "render",
        "--run",
        &s(&run),
        "--path",
        &s(&path),
        "--out",
        &s(&flown),
    ]));
    // 2 keyframes, 2 seconds apart, at 4 fps.
    assert!(flown.join("frame_0007.png").is_file() && !flown.join("frame_0008.png").exists());

    // MP4 through ffmpeg, or a clear error without it.
    let mp4 = tmp.path().join("orbit.mp4");
    let out = nerf(&[
        "render",
        "--run",
        &s(&run),
        "--orbit",
        "--frames",
        "6",
        "--total",
        "6",
        "--depth",
        "--fps",
        "12",
        "--out",
        &s(&mp4),
    ]);
    if has("ffmpeg", &["-version"]) {
        ok(&out);
        for video in [&mp4, &tmp.path().join("orbit_depth.mp4")] {
            let bytes = std::fs::read(video).unwrap();
            // An MP4 file starts with its `ftyp` box.
            assert_eq!(&bytes[4..8], b"ftyp", "{}", video.display());
        }
        if has("ffprobe", &["-version"]) {
            let probe = Command::new("ffprobe")
                .args(["-v", "error", "-count_frames", "-select_streams", "v:0"])
                .args([
                    "-show_entries",
                    "stream=codec_name,nb_read_frames",
                    "-of",
                    "csv=p=0",
                ])
                .arg(&mp4)
                .output()
                .unwrap();
            assert_eq!(ok(&probe).trim(), "h264,6");
        }
    } else {
        assert!(!tools_required(), "NERF_REQUIRE_TOOLS: ffmpeg is missing");
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(
            !out.status.success() && err.contains("apt-get install ffmpeg") && err.contains(".gif"),
            "{err}"
        );
        assert!(
            !tmp.path().join("orbit_frames").exists(),
            "no frame is rendered before the error"
        );
    }
}
