//! The bad-input table of `docs/bad-input.md`, one test per row: each broken input makes the
//! CLI exit non-zero with exactly the documented message (which names the file and the
//! cause) and no panic or backtrace. Paths are relative: each test runs `nerf` in its own
//! temporary folder.
#![allow(clippy::unwrap_used)]

use std::collections::BTreeMap;
use std::path::Path;
use std::process::Command;

use nerf_colmap::{Camera, CameraModel, Image, Reconstruction};

/// The documented message of row `id`: the last cell of the table row `| id | ...`.
fn documented(id: &str) -> String {
    let doc = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/../docs/bad-input.md"))
        .unwrap();
    let row = doc
        .lines()
        .find(|l| l.starts_with(&format!("| {id} |")))
        .unwrap_or_else(|| panic!("docs/bad-input.md has no row {id}"));
    // Cells are split at unescaped pipes; `\|` stands for a pipe inside a message.
    let row = row.replace("\\|", "\u{0}");
    let cell = row.trim_end_matches('|').rsplit('|').next().unwrap().trim();
    cell.trim_matches('`').replace('\u{0}', "|")
}

/// Runs `nerf ARGS` in `dir` and checks row `id`: a failure whose last stderr line is the
/// documented message, with no panic, and which names the file and the cause (`must`: the
/// file's path and the words of the cause, chosen here, not taken from the output).
fn check(id: &str, dir: &Path, args: &[&str], must: &[&str]) {
    let out = Command::new(env!("CARGO_BIN_EXE_nerf"))
        .current_dir(dir)
        .args(args)
        .env_remove("RUST_BACKTRACE")
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{id}: {stderr}");
    assert!(
        !stderr.contains("panicked") && !stderr.contains("backtrace"),
        "{id}: {stderr}"
    );
    let last = stderr.lines().last().unwrap_or_default();
    for word in must {
        assert!(last.contains(word), "{id}: {last:?} does not say {word:?}");
    }
    assert_eq!(
        last,
        documented(id),
        "{id}: the message differs from the table"
    );
}

fn pinhole(id: u32) -> Camera {
    Camera {
        id,
        model: CameraModel::Pinhole,
        width: 64,
        height: 48,
        params: vec![50.0, 50.0, 32.0, 24.0],
    }
}

/// A valid binary model of two images in `dir/sparse` (and an `images` folder).
fn model(dir: &Path) -> Reconstruction {
    let image = |id: u32| Image {
        id,
        qvec: [1.0, 0.0, 0.0, 0.0],
        tvec: [0.0, 0.0, 4.0 + f64::from(id)],
        camera_id: 1,
        name: format!("img_{id}.png"),
        points2d: vec![],
    };
    let m = Reconstruction {
        cameras: BTreeMap::from([(1, pinhole(1))]),
        images: BTreeMap::from([(1, image(1)), (2, image(2))]),
        points3d: BTreeMap::new(),
    };
    std::fs::create_dir_all(dir.join("sparse")).unwrap();
    std::fs::create_dir_all(dir.join("images")).unwrap();
    m.write_binary(&dir.join("sparse")).unwrap();
    m
}

const COLMAP2NERF: &[&str] = &[
    "colmap2nerf",
    "--model",
    "sparse",
    "--images",
    "images",
    "--out",
    "out",
];

/// A text model in `dir/sparse` with `cameras.txt` and `images.txt` as given.
fn text_model(dir: &Path, cameras: &str, images: &str) {
    std::fs::create_dir_all(dir.join("sparse")).unwrap();
    std::fs::create_dir_all(dir.join("images")).unwrap();
    std::fs::write(dir.join("sparse/cameras.txt"), cameras).unwrap();
    std::fs::write(dir.join("sparse/images.txt"), images).unwrap();
    std::fs::write(dir.join("sparse/points3D.txt"), "").unwrap();
}

const GOOD_CAMERA: &str = "1 PINHOLE 64 48 50 50 32 24\n";
const GOOD_IMAGE: &str = "1 1 0 0 0 0 0 4 1 img_1.png\n\n";

#[test]
fn r01_truncated_binary() {
    let tmp = tempfile::tempdir().unwrap();
    model(tmp.path());
    let path = tmp.path().join("sparse/cameras.bin");
    let bytes = std::fs::read(&path).unwrap();
    std::fs::write(&path, &bytes[..bytes.len() - 5]).unwrap();
    check(
        "R01",
        tmp.path(),
        COLMAP2NERF,
        &["sparse/cameras.bin", "truncated"],
    );
}

#[test]
fn r02_count_larger_than_the_file_can_hold() {
    let tmp = tempfile::tempdir().unwrap();
    model(tmp.path());
    let path = tmp.path().join("sparse/images.bin");
    let mut bytes = std::fs::read(&path).unwrap();
    bytes[..8].copy_from_slice(&1_000_000_000_000u64.to_le_bytes());
    std::fs::write(&path, bytes).unwrap();
    check(
        "R02",
        tmp.path(),
        COLMAP2NERF,
        &["sparse/images.bin", "1000000000000"],
    );
}

#[test]
fn r03_unknown_camera_model() {
    let tmp = tempfile::tempdir().unwrap();
    text_model(tmp.path(), "1 PINHOLE_360 64 48 50 50 32 24\n", GOOD_IMAGE);
    check(
        "R03",
        tmp.path(),
        COLMAP2NERF,
        &[
            "sparse/cameras.txt",
            "line 1",
            "unknown camera model",
            "PINHOLE_360",
        ],
    );
}

#[test]
fn r04_wrong_parameter_count() {
    let tmp = tempfile::tempdir().unwrap();
    text_model(tmp.path(), "1 PINHOLE 64 48 50 32 24\n", GOOD_IMAGE);
    check(
        "R04",
        tmp.path(),
        COLMAP2NERF,
        &["sparse/cameras.txt", "PINHOLE", "4 parameters", "found 3"],
    );
}

#[test]
fn r05_zero_quaternion() {
    let tmp = tempfile::tempdir().unwrap();
    text_model(tmp.path(), GOOD_CAMERA, "1 0 0 0 0 0 0 4 1 img_1.png\n\n");
    check(
        "R05",
        tmp.path(),
        COLMAP2NERF,
        &["sparse/images.txt", "image 1", "zero"],
    );
}

#[test]
fn r06_nan_quaternion() {
    let tmp = tempfile::tempdir().unwrap();
    text_model(tmp.path(), GOOD_CAMERA, "1 nan 0 0 0 0 0 4 1 img_1.png\n\n");
    check(
        "R06",
        tmp.path(),
        COLMAP2NERF,
        &["sparse/images.txt", "image 1", "NaN"],
    );
}

#[test]
fn r07_image_references_a_missing_camera() {
    let tmp = tempfile::tempdir().unwrap();
    text_model(tmp.path(), GOOD_CAMERA, "1 1 0 0 0 0 0 4 9 img_1.png\n\n");
    check(
        "R07",
        tmp.path(),
        COLMAP2NERF,
        &["sparse/images.txt", "camera 9"],
    );
}

/// The procedural scene in `dir/scene`, 16 x 16, 4 + 1 views.
fn scene(dir: &Path) {
    let out = Command::new(env!("CARGO_BIN_EXE_nerf"))
        .current_dir(dir)
        .args(["scene", "--out", "scene", "--size", "16"])
        .args(["--train-views", "4", "--test-views", "1"])
        .output()
        .unwrap();
    assert!(out.status.success());
}

const TRAIN: &[&str] = &[
    "train", "--data", "scene", "--out", "run", "--preset", "tiny", "--steps", "1",
];

#[test]
fn r08_missing_image_file() {
    let tmp = tempfile::tempdir().unwrap();
    scene(tmp.path());
    std::fs::remove_file(tmp.path().join("scene/train/r_002.png")).unwrap();
    check("R08", tmp.path(), TRAIN, &["r_002.png", "missing"]);
}

#[test]
fn r09_unreadable_image() {
    let tmp = tempfile::tempdir().unwrap();
    scene(tmp.path());
    std::fs::write(
        tmp.path().join("scene/train/r_001.png"),
        b"\x89PNG\r\n\x1a\nnot really",
    )
    .unwrap();
    check("R09", tmp.path(), TRAIN, &["r_001.png", "decod"]);
}

#[test]
fn r10_differently_sized_image() {
    let tmp = tempfile::tempdir().unwrap();
    scene(tmp.path());
    image::RgbaImage::new(10, 12)
        .save(tmp.path().join("scene/train/r_003.png"))
        .unwrap();
    check("R10", tmp.path(), TRAIN, &["r_003.png", "10x12", "16x16"]);
}

/// Edits `scene/transforms_SPLIT.json` as JSON.
fn edit_split(dir: &Path, split: &str, edit: impl FnOnce(&mut serde_json::Value)) {
    let path = dir.join(format!("scene/transforms_{split}.json"));
    let mut json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
    edit(&mut json);
    std::fs::write(&path, serde_json::to_string_pretty(&json).unwrap()).unwrap();
}

#[test]
fn r11_empty_split() {
    let tmp = tempfile::tempdir().unwrap();
    scene(tmp.path());
    edit_split(tmp.path(), "test", |j| j["frames"] = serde_json::json!([]));
    check(
        "R11",
        tmp.path(),
        TRAIN,
        &["transforms_test.json", "no frames"],
    );
}

#[test]
fn r12_missing_split() {
    let tmp = tempfile::tempdir().unwrap();
    scene(tmp.path());
    let out = Command::new(env!("CARGO_BIN_EXE_nerf"))
        .current_dir(tmp.path())
        .args(TRAIN)
        .args(["--set", "width=8", "--set", "colour_width=4"])
        .args(["--set", "coarse_samples=4", "--set", "fine_samples=4"])
        .args(["--set", "rays_per_step=16"])
        .output()
        .unwrap();
    assert!(out.status.success());
    check(
        "R12",
        tmp.path(),
        &[
            "render", "--run", "run", "--split", "val", "--out", "renders",
        ],
        &["val"],
    );
}

#[test]
fn r13_non_rigid_transform_matrix() {
    let tmp = tempfile::tempdir().unwrap();
    scene(tmp.path());
    edit_split(tmp.path(), "train", |j| {
        for r in 0..3 {
            let v = j["frames"][1]["transform_matrix"][r][0].as_f64().unwrap();
            j["frames"][1]["transform_matrix"][r][0] = serde_json::json!(2.0 * v);
        }
    });
    check(
        "R13",
        tmp.path(),
        TRAIN,
        &["transforms_train.json", "r_001", "orthonormal"],
    );
}

#[test]
fn r14_nan_transform_matrix() {
    let tmp = tempfile::tempdir().unwrap();
    scene(tmp.path());
    // Python's json module writes NaN as a bare NaN, which is not JSON.
    let path = tmp.path().join("scene/transforms_train.json");
    let text = std::fs::read_to_string(&path).unwrap();
    let at = text
        .find("\"transform_matrix\": [\n        [\n          ")
        .unwrap();
    let start = at + "\"transform_matrix\": [\n        [\n          ".len();
    let end = start + text[start..].find(',').unwrap();
    std::fs::write(&path, format!("{}NaN{}", &text[..start], &text[end..])).unwrap();
    check(
        "R14",
        tmp.path(),
        TRAIN,
        &["transforms_train.json", "line 8", "NaN"],
    );
}

/// A briefly trained run in `dir/run`.
fn trained(dir: &Path) {
    scene(dir);
    let out = Command::new(env!("CARGO_BIN_EXE_nerf"))
        .current_dir(dir)
        .args(TRAIN)
        .args(["--set", "width=8", "--set", "colour_width=4"])
        .args(["--set", "coarse_samples=4", "--set", "fine_samples=4"])
        .args(["--set", "rays_per_step=16", "--set", "lanes=2"])
        .output()
        .unwrap();
    assert!(out.status.success());
}

#[test]
fn r15_checkpoint_of_another_architecture() {
    let tmp = tempfile::tempdir().unwrap();
    trained(tmp.path());
    // The run's settings say 4 position octaves; its networks were built for 10.
    let path = tmp.path().join("run/checkpoint.npz");
    let mut ckpt = nerf_mlp::load_checkpoint::<f32>(&path).unwrap();
    let mut meta: serde_json::Value = serde_json::from_str(&ckpt.metadata).unwrap();
    meta["model"]["position_encoding"]["frequencies"] = serde_json::json!(4);
    ckpt.metadata = meta.to_string();
    nerf_mlp::save_checkpoint(&path, &ckpt).unwrap();
    check(
        "R15",
        tmp.path(),
        &["eval", "--run", "run", "--out", "eval"],
        &["run/checkpoint.npz", "63", "27"],
    );
}

#[test]
fn r16_truncated_checkpoint() {
    let tmp = tempfile::tempdir().unwrap();
    trained(tmp.path());
    let path = tmp.path().join("run/checkpoint.npz");
    let bytes = std::fs::read(&path).unwrap();
    std::fs::write(&path, &bytes[..bytes.len() * 2 / 3]).unwrap();
    check(
        "R16",
        tmp.path(),
        &["eval", "--run", "run", "--out", "eval"],
        &["run/checkpoint.npz", "truncated"],
    );
}

#[test]
fn r17_checkpoint_with_a_changed_byte() {
    let tmp = tempfile::tempdir().unwrap();
    trained(tmp.path());
    let path = tmp.path().join("run/checkpoint.npz");
    let mut bytes = std::fs::read(&path).unwrap();
    let mid = bytes.len() / 2;
    bytes[mid] ^= 0x40;
    std::fs::write(&path, bytes).unwrap();
    check(
        "R17",
        tmp.path(),
        &["train", "--data", "scene", "--out", "run", "--resume"],
        &["run/checkpoint.npz", "checksum"],
    );
}

/// A folder of one photo (the procedural scene's first view).
fn photo_folder(dir: &Path) {
    scene(dir);
    std::fs::create_dir_all(dir.join("photos")).unwrap();
    std::fs::copy(
        dir.join("scene/train/r_000.png"),
        dir.join("photos/r_000.png"),
    )
    .unwrap();
}

#[test]
fn r18_capture_still_being_made() {
    let tmp = tempfile::tempdir().unwrap();
    let cap = tmp.path().join("cap");
    std::fs::create_dir_all(cap.join("images")).unwrap();
    std::fs::create_dir_all(cap.join("sparse/0")).unwrap();
    std::fs::write(cap.join(".nerf-process-in-progress"), "").unwrap();
    check(
        "R18",
        tmp.path(),
        &["train", "--data", "cap", "--out", "run"],
        &["cap", "still being made"],
    );
}

#[test]
fn r19_no_colmap_program() {
    let tmp = tempfile::tempdir().unwrap();
    photo_folder(tmp.path());
    check(
        "R19",
        tmp.path(),
        &["process", "photos", "--out", "cap", "--colmap", "no-colmap"],
        &["no-colmap", "apt-get install colmap"],
    );
    assert!(!tmp.path().join("cap").exists(), "nothing is written");
}

#[test]
fn r20_folder_without_photos() {
    let tmp = tempfile::tempdir().unwrap();
    std::fs::create_dir_all(tmp.path().join("notes")).unwrap();
    std::fs::write(tmp.path().join("notes/list.txt"), "milk").unwrap();
    check(
        "R20",
        tmp.path(),
        &["process", "notes", "--out", "cap"],
        &["notes", "no photos or videos"],
    );
}

#[test]
fn r21_out_folder_with_other_files() {
    let tmp = tempfile::tempdir().unwrap();
    photo_folder(tmp.path());
    std::fs::create_dir_all(tmp.path().join("full")).unwrap();
    std::fs::write(tmp.path().join("full/thesis.tex"), "keep me").unwrap();
    check(
        "R21",
        tmp.path(),
        &["process", "photos", "--out", "full"],
        &["full", "not a capture made by nerf process"],
    );
    assert_eq!(
        std::fs::read_to_string(tmp.path().join("full/thesis.tex")).unwrap(),
        "keep me"
    );
}
