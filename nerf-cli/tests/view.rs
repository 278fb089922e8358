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
    let mut view = Command::new(env!("CARGO_BIN_EXE_nerf"))
        .args(["view", "--run", &s(&run), "--port", "0"])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let mut lines = BufReader::new(view.stdout.take().unwrap()).lines();
    let url = lines
        .by_ref()
        .map_while(Result::ok)
        .find_map(|l| l.strip_prefix("nerf view: open ").map(String::from))
        .expect("nerf view prints its URL");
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
