//! `nerf colmap2nerf` end to end on a small synthetic model: the output file, and clear
//! errors (non-zero exit, the file named, no backtrace) for bad input.
#![allow(clippy::unwrap_used)]

use std::process::Command;

use nerf_colmap::{
    Camera, CameraModel, Image, Point2D, Point3D, Reconstruction, TrackElement, TransformsJson,
};
use nerf_pose::nalgebra::{Point3, Vector3};
use nerf_pose::{CameraAxes, OrbitConfig, colmap_quaternion, orbit};

/// Eight cameras on an orbit around a cube of points, as COLMAP would store them.
fn model() -> Reconstruction {
    let mut m = Reconstruction::default();
    m.cameras.insert(
        1,
        Camera {
            id: 1,
            model: CameraModel::SimpleRadial,
            width: 64,
            height: 48,
            params: vec![60.0, 32.0, 24.0, 0.01],
        },
    );
    let poses = orbit(&OrbitConfig {
        frames: 8,
        target: Point3::new(1.0, 2.0, 3.0),
        up: Vector3::y(),
        ..OrbitConfig::default()
    })
    .unwrap();
    let points: Vec<Point3<f64>> = (0..27)
        .map(|i| {
            Point3::new(
                1.0 + (i % 3) as f64 * 0.3,
                2.0 + (i / 3 % 3) as f64 * 0.3,
                3.0 + (i / 9) as f64 * 0.3,
            )
        })
        .collect();
    for (k, p) in points.iter().enumerate() {
        let track = (1..=8)
            .map(|image_id| TrackElement {
                image_id,
                point2d_idx: k as u32,
            })
            .collect();
        m.points3d.insert(
            k as u64,
            Point3D {
                id: k as u64,
                xyz: [p.x, p.y, p.z],
                rgb: [9, 9, 9],
                error: 0.1,
                track,
            },
        );
    }
    for (i, c2w) in poses.iter().enumerate() {
        let w2c = c2w
            .convert_axes(CameraAxes::OpenGl, CameraAxes::OpenCv)
            .inverse();
        let t = w2c.translation();
        let id = i as u32 + 1;
        let points2d = (0..points.len() as u64)
            .map(|k| Point2D {
                x: 1.0,
                y: 1.0,
                point3d_id: Some(k),
            })
            .collect();
        m.images.insert(
            id,
            Image {
                id,
                qvec: colmap_quaternion(&w2c.rotation()),
                tvec: [t.x, t.y, t.z],
                camera_id: 1,
                name: format!("img_{i}.png"),
                points2d,
            },
        );
    }
    m
}

fn nerf(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_nerf"))
        .args(args)
        .output()
        .unwrap()
}

#[test]
fn converts_a_model_and_reports_bad_input() {
    let tmp = tempfile::tempdir().unwrap();
    let (model_dir, images, out) = (
        tmp.path().join("sparse"),
        tmp.path().join("images"),
        tmp.path().join("out"),
    );
    std::fs::create_dir_all(&model_dir).unwrap();
    std::fs::create_dir_all(&images).unwrap();
    let m = model();
    m.write_binary(&model_dir).unwrap();
    for i in 0..8 {
        std::fs::write(images.join(format!("img_{i}.png")), b"stand-in").unwrap();
    }
    let s = |p: &std::path::Path| p.to_str().unwrap().to_owned();
    let run = nerf(&[
        "colmap2nerf",
        "--model",
        &s(&model_dir),
        "--images",
        &s(&images),
        "--out",
        &s(&out),
    ]);
    assert!(
        run.status.success(),
        "{}",
        String::from_utf8_lossy(&run.stderr)
    );
    let json = TransformsJson::read(&out.join("transforms.json")).unwrap();
    assert_eq!(json.frames.len(), 8);
    assert_eq!(json.frames[0].file_path, "../images/img_0.png");
    assert_eq!(
        (
            json.camera.fl_x,
            json.camera.k1,
            json.camera.camera_model.as_deref()
        ),
        (Some(60.0), Some(0.01), Some("OPENCV"))
    );
    // Recentred on the target, up along +z, mean radius 4: the orbit's cameras sit at 4.
    for f in &json.frames {
        let p = f.pose(&out).unwrap().position();
        assert!((p.coords.norm() - 4.0).abs() < 1e-9);
        assert!(f.near.unwrap() > 0.0 && f.far.unwrap() > f.near.unwrap());
    }

    // A missing image names the file.
    std::fs::remove_file(images.join("img_3.png")).unwrap();
    let run = nerf(&[
        "colmap2nerf",
        "--model",
        &s(&model_dir),
        "--images",
        &s(&images),
        "--out",
        &s(&out),
    ]);
    let err = String::from_utf8_lossy(&run.stderr);
    assert!(
        !run.status.success() && err.contains("img_3.png") && err.contains("missing"),
        "{err}"
    );
    assert!(
        !err.contains("panicked") && !err.contains("backtrace"),
        "{err}"
    );

    // A truncated images.bin names the file and the byte offset.
    let bin = model_dir.join("images.bin");
    let bytes = std::fs::read(&bin).unwrap();
    std::fs::write(&bin, &bytes[..bytes.len() - 5]).unwrap();
    let run = nerf(&[
        "colmap2nerf",
        "--model",
        &s(&model_dir),
        "--images",
        &s(&images),
        "--out",
        &s(&out),
    ]);
    let err = String::from_utf8_lossy(&run.stderr);
    assert!(
        !run.status.success() && err.contains("images.bin at byte") && err.contains("bytes left"),
        "{err}"
    );
}
