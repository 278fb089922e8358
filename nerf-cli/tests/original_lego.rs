//! The original NeRF's trained lego networks, imported and evaluated end to end by the CLI on
//! two test views at 50x50 (the cheap version of the README's measurement).
#![allow(clippy::unwrap_used)]

use std::process::Command;

use nerf_tests::data_dir;

fn nerf(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_nerf"))
        .args(args)
        .output()
        .unwrap()
}

#[test]
fn imported_original_weights_render_the_lego_test_views() {
    let (Some(weights), Some(lego)) = (data_dir("nerf_lego_weights"), data_dir("lego")) else {
        return;
    };
    let tmp = tempfile::tempdir().unwrap();
    let run = tmp.path().join("run");
    let s = |p: &std::path::Path| p.to_str().unwrap().to_owned();
    let out = nerf(&[
        "import-weights",
        "--original",
        &s(&weights),
        "--out",
        &s(&run),
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let images = tmp.path().join("images");
    let out = nerf(&[
        "eval",
        "--run",
        &s(&run),
        "--data",
        &s(&lego),
        "--limit",
        "2",
        "--downscale",
        "16",
        "--out",
        &s(&images),
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let report: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(images.join("metrics.json")).unwrap())
            .unwrap();
    assert!(report["mean_ssim"].as_f64().unwrap() > 0.5);
    let psnr = report["mean_psnr"].as_f64().unwrap();
    // Measured 23.1 dB at 50x50 (one ray per pixel against the 16x16 box average of the
    // ground truth, so aliasing caps it). For scale, measured on the same two views: an
    // all-white image scores 9.2 dB, the ground truth shifted by one pixel 18.0 dB. 21 dB
    // leaves 2 dB of margin and fails any misaligned or broken renderer.
    assert!(psnr >= 21.0, "mean PSNR {psnr:.2} dB at 50x50");
    assert_eq!(
        (report["width"].as_u64(), report["height"].as_u64()),
        (Some(50), Some(50))
    );
    assert!(images.join("test_100.png").is_file());

    // A damaged checkpoint is a clear error, not a panic.
    let ckpt = run.join("checkpoint.npz");
    let bytes = std::fs::read(&ckpt).unwrap();
    std::fs::write(&ckpt, &bytes[..bytes.len() / 3]).unwrap();
    let out = nerf(&[
        "eval",
        "--run",
        &s(&run),
        "--data",
        &s(&lego),
        "--limit",
        "1",
        "--downscale",
        "16",
    ]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        !out.status.success() && err.contains("checkpoint.npz"),
        "{err}"
    );
    assert!(!err.contains("panicked"), "{err}");
}
