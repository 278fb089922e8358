//! `nerf view` in a real browser: headless Chromium (Debian's, through selenium and
//! chromedriver, `scripts/browser_view.py`) loads the page from a running `nerf view`,
//! receives frames, a scripted drag moves the camera, a training camera's still frame equals
//! `nerf render` of that camera, the keyframes it saves render with `nerf render --path`, and
//! Ctrl-C stops the server cleanly.
#![allow(clippy::unwrap_used, clippy::print_stderr)]

mod common;

use std::io::{BufRead, BufReader};
use std::path::Path;
use std::process::{Command, Stdio};

use common::{nerf, ok, s, scene_at};

fn browser_available() -> bool {
    let found = Path::new("/usr/bin/chromium").exists()
        && Path::new("/usr/bin/chromedriver").exists()
        && Command::new("python3")
            .args(["-c", "import selenium"])
            .output()
            .is_ok_and(|o| o.status.success());
    if !found {
        assert!(
            std::env::var_os("NERF_REQUIRE_TOOLS").is_none(),
            "NERF_REQUIRE_TOOLS: chromium, chromedriver or python3's selenium is missing"
        );
        eprintln!("skipped: the browser test needs chromium, chromium-driver and selenium");
    }
    found
}

/// `nerf ARGS...` started with its output piped: the process, the URL it prints, and the rest
/// of its standard output.
fn serving(
    args: &[&str],
) -> (
    std::process::Child,
    String,
    std::io::Lines<BufReader<std::process::ChildStdout>>,
) {
    let mut child = Command::new(env!("CARGO_BIN_EXE_nerf"))
        .args(args)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let mut lines = BufReader::new(child.stdout.take().unwrap()).lines();
    let url = lines
        .by_ref()
        .map_while(Result::ok)
        .find_map(|l| l.strip_prefix("nerf view: open ").map(String::from))
        .expect("nerf prints the page's URL");
    (child, url, lines)
}

#[test]
fn the_page_shows_the_scene_moves_and_saves_a_camera_path() {
    if !browser_available() {
        return;
    }
    let tmp = tempfile::tempdir().unwrap();
    let scene = scene_at(&tmp.path().join("scene"), 32, 12, 2, 1.0);
    let run = tmp.path().join("run");
    ok(&nerf(&[
        "train",
        "--data",
        &scene,
        "--out",
        &s(&run),
        "--steps",
        "40",
    ]));
    let (mut view, url, _lines) = serving(&["view", "--run", &s(&run), "--port", "0"]);
    let out = tmp.path().join("browser");
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("../scripts/browser_view.py");
    let browser = Command::new("python3")
        .arg(script)
        .arg(&url)
        .arg(&out)
        .output()
        .unwrap();
    // Ctrl-C: the server stops cleanly.
    let _ = Command::new("kill")
        .args(["-INT", &view.id().to_string()])
        .status();
    let status = view.wait().unwrap();
    let stdout = ok(&browser);
    assert!(
        status.success(),
        "nerf view exits cleanly on Ctrl-C: {status}"
    );
    let seen: serde_json::Value = serde_json::from_str(stdout.lines().last().unwrap()).unwrap();
    assert_eq!(seen["drag_changed_camera"], true, "{seen}");
    assert!(seen["psnr_against_photo"].as_f64().unwrap() > 5.0, "{seen}");
    // Two keyframes 2 s apart play as 20 frames at 10 per second (some may be skipped
    // when a frame takes longer than its turn).
    assert!(seen["played_frames"].as_u64().unwrap() >= 5, "{seen}");

    // The still frame of the first training camera is what `nerf render` makes of it.
    let rendered = tmp.path().join("render");
    ok(&nerf(&[
        "render",
        "--run",
        &s(&run),
        "--split",
        "train",
        "--views",
        "1",
        "--out",
        &s(&rendered),
    ]));
    let ours = image::open(rendered.join("train_000.png"))
        .unwrap()
        .to_rgb8();
    let page = image::open(out.join("still_camera0.png"))
        .unwrap()
        .to_rgb8();
    assert_eq!(ours.dimensions(), page.dimensions());
    let to_array = |img: &image::RgbImage| {
        let (w, h) = img.dimensions();
        ndarray::Array3::from_shape_fn((h as usize, w as usize, 3), |(y, x, c)| {
            f32::from(img.get_pixel(x as u32, y as u32)[c]) / 255.0
        })
    };
    let psnr = nerf_metrics::psnr(&to_array(&ours).view(), &to_array(&page).view()).unwrap();
    assert!(
        psnr >= 35.0,
        "the page's still frame against nerf render: {psnr} dB"
    );

    // The keyframes saved from the page render as a path.
    let path = run.join("camera_path.json");
    assert_eq!(seen["saved"].as_str().unwrap(), s(&path));
    assert!(seen["command"].as_str().unwrap().contains("--path"));
    ok(&nerf(&[
        "render",
        "--run",
        &s(&run),
        "--path",
        &s(&path),
        "--out",
        &s(&tmp.path().join("path.gif")),
    ]));
    assert!(tmp.path().join("path.gif").is_file());
    assert!(out.join("page.png").is_file());
    if let Some(dir) = std::env::var_os("NERF_VIEW_SCREENSHOT") {
        std::fs::copy(out.join("page.png"), Path::new(&dir).join("view.png")).unwrap();
    }
}

/// `nerf train --view`: the page sees the run as it trains, and Ctrl-C stops both, keeping
/// the checkpoint to resume from.
#[test]
fn training_shows_in_the_page_and_ctrl_c_keeps_the_checkpoint() {
    use tungstenite::Message;
    let tmp = tempfile::tempdir().unwrap();
    let scene = scene_at(&tmp.path().join("scene"), 32, 12, 2, 1.0);
    let run = tmp.path().join("run");
    let (mut train, url, _lines) = serving(&[
        "train",
        "--data",
        &scene,
        "--out",
        &s(&run),
        "--steps",
        "100000",
        "--view",
        "--view-port",
        "0",
    ]);
    // http://127.0.0.1:PORT/ -> ws://127.0.0.1:PORT/ws
    let socket = format!("{}ws", url.replacen("http://", "ws://", 1));
    let (mut ws, _) = tungstenite::connect(&socket).unwrap();
    let mut steps = Vec::new();
    let mut kinds = std::collections::BTreeSet::new();
    while steps.len() < 3 {
        if let Message::Binary(b) = ws.read().unwrap() {
            let n = u32::from_le_bytes([b[0], b[1], b[2], b[3]]) as usize;
            let h: serde_json::Value = serde_json::from_slice(&b[4..4 + n]).unwrap();
            kinds.insert(h["kind"].as_str().unwrap().to_string());
            if let Some(step) = h["info"]["steps"].as_u64()
                && steps.last() != Some(&step)
            {
                steps.push(step);
            }
        }
    }
    assert!(steps.windows(2).all(|w| w[0] < w[1]), "{steps:?}");
    assert_eq!(kinds.into_iter().collect::<Vec<_>>(), ["preview"]);
    let _ = Command::new("kill")
        .args(["-INT", &train.id().to_string()])
        .status();
    let status = train.wait().unwrap();
    let mut stderr = String::new();
    std::io::Read::read_to_string(&mut train.stderr.take().unwrap(), &mut stderr).unwrap();
    assert!(status.success(), "{status}: {stderr}");
    assert!(stderr.contains("interrupted at step"), "{stderr}");
    assert!(run.join("checkpoint.npz").is_file());
}
