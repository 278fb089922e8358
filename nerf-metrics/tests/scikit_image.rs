//! MSE, PSNR and SSIM against scikit-image on the committed image pairs (made and described
//! by `scripts/ssim_reference.py`; rerun it to regenerate `tests/data`).
#![allow(clippy::unwrap_used)]

use std::path::Path;

use ndarray::Array3;

fn read(name: &str) -> Array3<f32> {
    let path = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/data")
        .join(name);
    let img = image::open(&path).unwrap().to_rgb8();
    let (w, h) = img.dimensions();
    Array3::from_shape_fn((h as usize, w as usize, 3), |(y, x, c)| {
        f32::from(img.get_pixel(x as u32, y as u32)[c]) / 255.0
    })
}

#[test]
fn metrics_match_scikit_image_within_1e_4() {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/expected.json");
    let expected: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap();
    let pairs = expected["pairs"].as_array().unwrap();
    assert!(pairs.len() >= 5);
    for p in pairs {
        let name = p["name"].as_str().unwrap();
        let a = read(p["a"].as_str().unwrap());
        let b = read(p["b"].as_str().unwrap());
        let ssim = nerf_metrics::ssim(&a.view(), &b.view()).unwrap();
        let want = p["ssim"].as_f64().unwrap();
        assert!(
            (ssim - want).abs() < 1e-4,
            "{name}: SSIM {ssim} vs scikit-image {want}"
        );
        let mse = nerf_metrics::mse(&a.view(), &b.view()).unwrap();
        let want_mse = p["mse"].as_f64().unwrap();
        assert!(
            (mse - want_mse).abs() < 1e-6,
            "{name}: MSE {mse} vs {want_mse}"
        );
        let psnr = nerf_metrics::psnr(&a.view(), &b.view()).unwrap();
        match p["psnr"].as_f64() {
            Some(want) => assert!((psnr - want).abs() < 1e-4, "{name}: PSNR {psnr} vs {want}"),
            None => assert_eq!(psnr, f64::INFINITY, "{name}: identical images"),
        }
    }
}
