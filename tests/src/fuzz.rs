//! What each fuzz target of `fuzz/` feeds its bytes to, shared with the regression test that
//! replays the committed corpora and crashes (`tests/tests/fuzz_regressions.rs`). A parser may
//! return an error for any input; it must never panic, hang or allocate without bound, and
//! what it accepts must be usable: finite poses, positive focal lengths.

use std::collections::BTreeMap;
use std::path::Path;

use nerf_colmap::{
    Camera, CameraModel, ConvertOptions, Reconstruction, TransformsJson, colmap_to_nerf,
    intrinsics_from_colmap,
};
use nerf_data::LoadOptions;

/// The fuzz targets, by the name of their folders under `fuzz/corpus` and `fuzz/regressions`.
pub const TARGETS: &[&str] = &[
    "colmap_cameras_bin",
    "colmap_images_bin",
    "colmap_points3d_bin",
    "colmap_cameras_txt",
    "colmap_images_txt",
    "colmap_points3d_txt",
    "transforms_json",
    "npz_dataset",
    "llff_poses_bounds",
    "checkpoint",
];

/// Feeds `data` to the parser of `target` and checks what it accepts; returns whether the
/// input was accepted.
///
/// # Panics
/// On an unknown target, and where the parser accepted something unusable (the fuzzer
/// reports that as a finding, as it reports the parser's own panics).
pub fn run(target: &str, data: &[u8]) -> bool {
    let path = Path::new(target);
    match target {
        "colmap_cameras_bin" => cameras(nerf_colmap::parse_cameras_binary(data, path).ok()),
        "colmap_cameras_txt" => {
            cameras(text(data).and_then(|t| nerf_colmap::parse_cameras_text(t, path).ok()))
        }
        "colmap_images_bin" => images(nerf_colmap::parse_images_binary(data, path).ok()),
        "colmap_images_txt" => {
            images(text(data).and_then(|t| nerf_colmap::parse_images_text(t, path).ok()))
        }
        "colmap_points3d_bin" => nerf_colmap::parse_points3d_binary(data, path).is_ok(),
        "colmap_points3d_txt" => {
            text(data).is_some_and(|t| nerf_colmap::parse_points3d_text(t, path).is_ok())
        }
        "transforms_json" => transforms(data, path),
        "npz_dataset" => match nerf_data::load_npz_bytes(data, path, &LoadOptions::default()) {
            Ok(dataset) => {
                for v in &dataset.views {
                    assert!(v.c2w.to_matrix().iter().all(|x| x.is_finite()));
                    assert!(v.intrinsics.fx > 0.0 && v.intrinsics.fx.is_finite());
                }
                assert_eq!(dataset.images.len(), dataset.views.len());
                true
            }
            Err(_) => false,
        },
        "llff_poses_bounds" => match nerf_data::parse_poses_bounds(data, path) {
            Ok(poses) => {
                for p in &poses {
                    assert!(p.c2w.to_matrix().iter().all(|x| x.is_finite()));
                    assert!(p.focal > 0.0 && p.near >= 0.0 && p.far > p.near);
                }
                true
            }
            Err(_) => false,
        },
        "checkpoint" => checkpoint(data, path),
        other => panic!("unknown fuzz target {other:?}"),
    }
}

/// A checkpoint that parses must also load as a model (or be refused with an error) and,
/// when it loads, render one ray without panicking or hanging.
fn checkpoint(data: &[u8], path: &Path) -> bool {
    let Ok(ckpt) = nerf_mlp::parse_checkpoint::<f32>(data, path) else {
        return false;
    };
    let Ok(saved) = nerf_model::Model::from_checkpoint(ckpt, path) else {
        return true;
    };
    let k = nerf_pose::Intrinsics::pinhole(1.0, 1.0, 0.5, 0.5, 1, 1);
    let c2w = nerf_pose::pose_spherical(0.0, -30.0, 4.0);
    let _ = saved.model.render_view(&c2w, &k, 1);
    true
}

fn text(data: &[u8]) -> Option<&str> {
    std::str::from_utf8(data).ok()
}

fn cameras(parsed: Option<BTreeMap<u32, Camera>>) -> bool {
    let Some(cameras) = parsed else { return false };
    for camera in cameras.values() {
        if let Ok(k) = intrinsics_from_colmap(camera, Path::new("cameras")) {
            assert!(k.fx.is_finite() && k.fy.is_finite(), "{camera:?} -> {k:?}");
        }
    }
    true
}

/// Accepted images go on through the conversion to NeRF cameras, with a pinhole camera for
/// each camera id they name.
fn images(parsed: Option<BTreeMap<u32, nerf_colmap::Image>>) -> bool {
    let Some(images) = parsed else { return false };
    let cameras = images
        .values()
        .map(|i| {
            let camera = Camera {
                id: i.camera_id,
                model: CameraModel::Pinhole,
                width: 64,
                height: 48,
                params: vec![50.0, 50.0, 32.0, 24.0],
            };
            (i.camera_id, camera)
        })
        .collect();
    let model = Reconstruction {
        cameras,
        images,
        points3d: BTreeMap::new(),
    };
    if let Ok(scene) = colmap_to_nerf(&model, &ConvertOptions::default(), Path::new("model")) {
        for f in &scene.frames {
            assert!(
                f.c2w.to_matrix().iter().all(|x| x.is_finite()),
                "{:?}",
                f.c2w
            );
        }
    }
    true
}

fn transforms(data: &[u8], path: &Path) -> bool {
    let Ok(json) = TransformsJson::parse(data, path) else {
        return false;
    };
    for frame in &json.frames {
        if frame.pose(path).is_ok()
            && let Ok(k) = json.intrinsics(frame, (64, 48), path)
        {
            assert!(k.fx > 0.0 && k.fx.is_finite() && k.width > 0, "{k:?}");
        }
    }
    true
}
