//! Dataset loaders on small synthetic scenes: formats found, splits, and a clear error naming
//! the file for each kind of broken input.
#![allow(clippy::unwrap_used)]

use std::path::Path;

use nerf_data::{Format, LoadOptions, detect, load, load_blender};

fn png(path: &Path, w: u32, h: u32) {
    let img = image::RgbaImage::from_fn(w, h, |x, y| {
        image::Rgba([
            x as u8 * 10,
            y as u8 * 10,
            128,
            if x % 2 == 0 { 255 } else { 0 },
        ])
    });
    img.save(path).unwrap();
}

const POSE: &str = "[[1,0,0,0],[0,1,0,0],[0,0,1,4],[0,0,0,1]]";

fn blender_scene(dir: &Path, frames: usize) {
    std::fs::create_dir_all(dir.join("train")).unwrap();
    let list: Vec<String> = (0..frames)
        .map(|i| {
            png(&dir.join(format!("train/r_{i}.png")), 8, 6);
            format!(
                r#"{{"file_path": "./train/r_{i}", "rotation": 0.1, "transform_matrix": {POSE}}}"#
            )
        })
        .collect();
    let json = format!(
        r#"{{"camera_angle_x": 0.69, "frames": [{}]}}"#,
        list.join(",")
    );
    std::fs::write(dir.join("transforms_train.json"), json).unwrap();
}

fn err_of(path: &Path) -> String {
    load(path, &LoadOptions::default()).unwrap_err().to_string()
}

#[test]
fn a_blender_scene_without_val_and_test_loads() {
    let tmp = tempfile::tempdir().unwrap();
    blender_scene(tmp.path(), 3);
    assert!(matches!(detect(tmp.path()).unwrap(), Format::Blender(_)));
    let data = load_blender(tmp.path(), &LoadOptions::default()).unwrap();
    assert_eq!(data.splits["train"], vec![0, 1, 2]);
    assert_eq!(data.images[0].dim(), (6, 8, 3));
    // Transparent columns are composited on white, opaque ones keep their colour.
    assert_eq!(data.images[0][[0, 1, 0]], 1.0);
    assert!((data.images[0][[0, 2, 0]] - 20.0 / 255.0).abs() < 1e-6);
    // The alpha is kept, so that a target can go on another background.
    assert!(data.transparent);
    assert_eq!(data.alphas.len(), 3);
    assert_eq!(data.alphas[0].dim(), (6, 8));
    assert_eq!((data.alphas[0][[0, 1]], data.alphas[0][[0, 2]]), (0, 255));
    // Downscaling after loading equals downscaling while loading.
    let half = data.downscale(2);
    let direct = load_blender(
        tmp.path(),
        &LoadOptions {
            downscale: 2,
            ..LoadOptions::default()
        },
    )
    .unwrap();
    assert_eq!(half, direct);
    assert_eq!(
        (half.views[0].intrinsics.width, half.views[0].intrinsics.cx),
        (4, 2.0)
    );
    assert!((half.images[0][[0, 0, 0]] - (0.0 + 1.0 + 0.0 + 1.0) / 4.0).abs() < 1e-6);
    // Two of four pixels opaque: alpha 0.5, stored as 128 of 255.
    assert_eq!(half.alphas[0].dim(), (3, 4));
    assert_eq!(half.alphas[0][[0, 0]], 128);
    // Cameras only: no pixels, same views.
    let cameras = load_blender(
        tmp.path(),
        &LoadOptions {
            cameras_only: true,
            ..LoadOptions::default()
        },
    )
    .unwrap();
    assert!(cameras.images.is_empty() && cameras.alphas.is_empty());
    assert_eq!(cameras.views, data.views);
    let black = load_blender(
        tmp.path(),
        &LoadOptions {
            background: [0.0; 3],
            ..LoadOptions::default()
        },
    )
    .unwrap();
    assert_eq!(black.images[0][[0, 1, 2]], 0.0);
}

#[test]
fn broken_inputs_name_the_file_and_the_cause() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    blender_scene(dir, 2);

    std::fs::remove_file(dir.join("train/r_1.png")).unwrap();
    let err = err_of(dir);
    assert!(err.contains("r_1.png") && err.contains("missing"), "{err}");

    png(&dir.join("train/r_1.png"), 9, 6);
    let err = err_of(dir);
    assert!(
        err.contains("r_1.png") && err.contains("9x6") && err.contains("8x6"),
        "{err}"
    );

    std::fs::write(dir.join("train/r_1.png"), b"not a png").unwrap();
    let err = err_of(dir);
    assert!(err.contains("r_1.png") && err.contains("decode"), "{err}");
    png(&dir.join("train/r_1.png"), 8, 6);

    let json = std::fs::read_to_string(dir.join("transforms_train.json")).unwrap();
    std::fs::write(
        dir.join("transforms_train.json"),
        json.replacen("[0,0,1,4]", "[0,0,2,4]", 1),
    )
    .unwrap();
    let err = err_of(dir);
    assert!(
        err.contains("transforms_train.json") && err.contains("r_0") && err.contains("orthonormal"),
        "{err}"
    );

    std::fs::write(
        dir.join("transforms_train.json"),
        json.replacen("[0,0,1,4]", "[0,0,NaN,4]", 1),
    )
    .unwrap();
    let err = err_of(dir);
    assert!(err.contains("transforms_train.json line"), "{err}");

    std::fs::write(
        dir.join("transforms_train.json"),
        r#"{"camera_angle_x": 0.69, "frames": []}"#,
    )
    .unwrap();
    let err = err_of(dir);
    assert!(
        err.contains("transforms_train.json") && err.contains("no frames"),
        "{err}"
    );

    std::fs::write(
        dir.join("transforms_train.json"),
        json.replace("\"camera_angle_x\": 0.69, ", ""),
    )
    .unwrap();
    let err = err_of(dir);
    assert!(err.contains("no focal length"), "{err}");

    let empty = tmp.path().join("empty");
    std::fs::create_dir_all(&empty).unwrap();
    let err = err_of(&empty);
    assert!(
        err.contains("empty") && err.contains("not a dataset"),
        "{err}"
    );
}

#[test]
fn a_transforms_json_with_per_frame_intrinsics() {
    let tmp = tempfile::tempdir().unwrap();
    png(&tmp.path().join("a.png"), 8, 6);
    png(&tmp.path().join("b.png"), 10, 6);
    let json = format!(
        r#"{{"fl_x": 7.0, "frames": [
            {{"file_path": "a.png", "transform_matrix": {POSE}}},
            {{"file_path": "b.png", "transform_matrix": {POSE}, "fl_x": 9.0, "cx": 4.5, "w": 10, "h": 6, "k1": 0.01}}]}}"#
    );
    std::fs::write(tmp.path().join("transforms.json"), json).unwrap();
    let data = load(tmp.path(), &LoadOptions::default()).unwrap();
    let (a, b) = (&data.views[0].intrinsics, &data.views[1].intrinsics);
    assert_eq!((a.fx, a.fy, a.cx, a.cy, a.width), (7.0, 7.0, 4.0, 3.0, 8));
    assert_eq!((b.fx, b.cx, b.k1, b.width), (9.0, 4.5, 0.01, 10));
    assert_eq!(data.splits["test"], vec![0]);
    assert_eq!(data.splits["train"], vec![1]);
}
