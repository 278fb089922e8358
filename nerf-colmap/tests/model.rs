//! COLMAP models: exact round trips through both formats, and a typed error naming the file
//! and the line or byte offset for every kind of bad input.
#![allow(clippy::unwrap_used)]

use std::path::Path;

use nerf_colmap::{
    Camera, CameraModel, ColmapError, Image, Point2D, Point3D, Reconstruction, TrackElement,
    read_cameras_binary, read_cameras_text, read_images_binary, read_images_text,
    read_points3d_binary,
};

/// A model with every camera model, an image without points, and points with tracks.
fn sample() -> Reconstruction {
    let mut m = Reconstruction::default();
    for (i, &model) in CameraModel::all().iter().enumerate() {
        let id = i as u32 + 1;
        let params = (0..model.num_params())
            .map(|k| 100.0 + k as f64 * 0.125 - 1e-9 * id as f64)
            .collect();
        m.cameras.insert(
            id,
            Camera {
                id,
                model,
                width: 640 + id as u64,
                height: 480,
                params,
            },
        );
    }
    m.images.insert(
        7,
        Image {
            id: 7,
            qvec: [0.7, 0.1, -0.2, 0.3],
            tvec: [1.5, -2.25, 1e-17],
            camera_id: 2,
            name: "dir/with space.jpg".into(),
            points2d: vec![
                Point2D {
                    x: 10.5,
                    y: 20.25,
                    point3d_id: Some(3),
                },
                Point2D {
                    x: 0.1,
                    y: 0.2,
                    point3d_id: None,
                },
            ],
        },
    );
    m.images.insert(
        9,
        Image {
            id: 9,
            qvec: [1.0, 0.0, 0.0, 0.0],
            tvec: [0.0; 3],
            camera_id: 11,
            name: "b.png".into(),
            points2d: vec![],
        },
    );
    m.points3d.insert(
        3,
        Point3D {
            id: 3,
            xyz: [0.1, -1e10, 3.0],
            rgb: [255, 0, 17],
            error: 0.5,
            track: vec![
                TrackElement {
                    image_id: 7,
                    point2d_idx: 0,
                },
                TrackElement {
                    image_id: 9,
                    point2d_idx: 4,
                },
            ],
        },
    );
    m.points3d.insert(
        4,
        Point3D {
            id: 4,
            xyz: [1.0, 2.0, 3.0],
            rgb: [1, 2, 3],
            error: 0.0,
            track: vec![],
        },
    );
    m
}

#[test]
fn text_and_binary_round_trip_exactly() {
    let m = sample();
    let dir = tempfile::tempdir().unwrap();
    m.write_text(dir.path()).unwrap();
    assert_eq!(Reconstruction::read_text(dir.path()).unwrap(), m);
    m.write_binary(dir.path()).unwrap();
    assert_eq!(Reconstruction::read_binary(dir.path()).unwrap(), m);
    // With both present, `read` prefers binary; both agree anyway.
    assert_eq!(Reconstruction::read(dir.path()).unwrap(), m);
}

fn write(dir: &Path, name: &str, text: &str) -> std::path::PathBuf {
    let p = dir.join(name);
    std::fs::write(&p, text).unwrap();
    p
}

fn text_error(err: ColmapError) -> (usize, String) {
    match err {
        ColmapError::Text {
            line,
            message,
            path,
        } => (line, format!("{}: {message}", path.display())),
        other => panic!("expected a text error, got {other}"),
    }
}

#[test]
fn text_comments_blank_lines_and_empty_points_lines() {
    let dir = tempfile::tempdir().unwrap();
    let p = write(
        dir.path(),
        "images.txt",
        "# header\n\n1 1 0 0 0 0 0 0 1 a.jpg\n\n# between\n2 1 0 0 0 1 2 3 1 b.jpg\n1.5 2.5 -1 3 4 7\n",
    );
    let images = read_images_text(&p).unwrap();
    assert_eq!(images.len(), 2);
    assert!(images[&1].points2d.is_empty());
    assert_eq!(
        images[&2].points2d[1],
        Point2D {
            x: 3.0,
            y: 4.0,
            point3d_id: Some(7)
        }
    );
    assert_eq!(images[&2].points2d[0].point3d_id, None);
}

#[test]
fn bad_text_names_the_file_and_line() {
    let dir = tempfile::tempdir().unwrap();
    let cases: &[(&str, &str, usize, &str)] = &[
        (
            "cameras.txt",
            "# c\n1 PINHOLE 800 800 1 2 3\n",
            2,
            "takes 4 parameters, found 3",
        ),
        (
            "cameras.txt",
            "1 PINHOLE 800 800 1 2 3 4\n2 FISHEYE_X 8 8 1\n",
            2,
            "unknown camera model",
        ),
        (
            "cameras.txt",
            "1 SIMPLE_PINHOLE 8 8 nan 1 1\n",
            1,
            "parameter 0 is NaN",
        ),
        (
            "cameras.txt",
            "1 SIMPLE_PINHOLE 8 8 1 1 1\n1 SIMPLE_PINHOLE 8 8 1 1 1\n",
            2,
            "duplicate camera id 1",
        ),
        (
            "cameras.txt",
            "1 SIMPLE_PINHOLE 8 8 1 one 1\n",
            1,
            "cannot parse \"one\"",
        ),
        ("images.txt", "1 0 0 0 0 0 0 0 1 a.jpg\n\n", 1, "zero"),
        (
            "images.txt",
            "1 1 0 0 0 0 inf 0 1 a.jpg\n\n",
            1,
            "not finite",
        ),
        (
            "images.txt",
            "1 1 0 0 0 0 0 0 1 a.jpg\n",
            2,
            "POINTS2D line is missing",
        ),
        (
            "images.txt",
            "1 1 0 0 0 0 0 0 1 a.jpg\n1 2\n",
            2,
            "not a multiple of 3",
        ),
        ("images.txt", "1 1 0 0 0 0 0 0 1\n\n", 1, "found 9 fields"),
        (
            "points3D.txt",
            "1 0 0 0 255 255 256 0.1\n",
            1,
            "B: cannot parse \"256\"",
        ),
        ("points3D.txt", "1 0 0 0 1 1 1 0.1 5\n", 1, "pairs"),
        ("points3D.txt", "1 0 NaN 0 1 1 1 0.1\n", 1, "not finite"),
    ];
    for &(file, text, line, needle) in cases {
        let p = write(dir.path(), file, text);
        let err = match file {
            "cameras.txt" => read_cameras_text(&p).map(|_| ()),
            "images.txt" => read_images_text(&p).map(|_| ()),
            _ => nerf_colmap::read_points3d_text(&p).map(|_| ()),
        }
        .unwrap_err();
        let (got_line, message) = text_error(err);
        assert_eq!(got_line, line, "{file} {text:?}: {message}");
        assert!(
            message.contains(needle) && message.contains(file),
            "{file} {text:?}: {message}"
        );
    }
}

#[test]
fn an_image_with_a_missing_camera_is_an_error() {
    let mut m = sample();
    m.images.get_mut(&9).unwrap().camera_id = 99;
    let dir = tempfile::tempdir().unwrap();
    m.write_text(dir.path()).unwrap();
    let err = Reconstruction::read_text(dir.path())
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("images.txt") && err.contains("camera 99"),
        "{err}"
    );
    m.write_binary(dir.path()).unwrap();
    let err = Reconstruction::read_binary(dir.path())
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("images.bin") && err.contains("camera 99"),
        "{err}"
    );
}

/// Every truncation of every binary file is an error naming the file and an offset.
#[test]
fn every_truncated_binary_file_is_an_error() {
    let m = sample();
    let dir = tempfile::tempdir().unwrap();
    m.write_binary(dir.path()).unwrap();
    for name in ["cameras.bin", "images.bin", "points3D.bin"] {
        let bytes = std::fs::read(dir.path().join(name)).unwrap();
        let cut = dir.path().join(format!("cut-{name}"));
        for len in 0..bytes.len() {
            std::fs::write(&cut, &bytes[..len]).unwrap();
            let err = match name {
                "cameras.bin" => read_cameras_binary(&cut).map(|_| ()),
                "images.bin" => read_images_binary(&cut).map(|_| ()),
                _ => read_points3d_binary(&cut).map(|_| ()),
            }
            .unwrap_err();
            assert!(
                matches!(err, ColmapError::Binary { .. }),
                "{name} cut at {len}: {err}"
            );
            assert!(err.to_string().contains(&format!("cut-{name}")), "{err}");
        }
        // Trailing garbage is an error too.
        let mut longer = bytes.clone();
        longer.push(0);
        std::fs::write(&cut, &longer).unwrap();
        let err = match name {
            "cameras.bin" => read_cameras_binary(&cut).map(|_| ()),
            "images.bin" => read_images_binary(&cut).map(|_| ()),
            _ => read_points3d_binary(&cut).map(|_| ()),
        };
        assert!(err.is_err(), "{name} with a trailing byte was accepted");
    }
}

#[test]
fn huge_counts_and_bad_fields_in_binary_files() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("cameras.bin");
    // A count of 2^40 cameras in a 56-byte file: refused before allocating.
    let mut bytes = (1u64 << 40).to_le_bytes().to_vec();
    bytes.extend([0u8; 48]);
    std::fs::write(&p, &bytes).unwrap();
    let err = read_cameras_binary(&p).unwrap_err().to_string();
    assert!(
        err.contains("at byte 0") && err.contains("1099511627776"),
        "{err}"
    );
    // An unknown model id at byte 12.
    let mut bytes = 1u64.to_le_bytes().to_vec();
    bytes.extend(1u32.to_le_bytes());
    bytes.extend(42i32.to_le_bytes());
    bytes.extend([0u8; 40]);
    std::fs::write(&p, &bytes).unwrap();
    let err = read_cameras_binary(&p).unwrap_err().to_string();
    assert!(
        err.contains("at byte 12") && err.contains("unknown camera model id 42"),
        "{err}"
    );
    // A zero quaternion in images.bin.
    let mut m = sample();
    m.images.get_mut(&7).unwrap().qvec = [0.0; 4];
    m.write_binary(dir.path()).unwrap();
    let err = read_images_binary(&dir.path().join("images.bin"))
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("images.bin at byte 8") && err.contains("zero"),
        "{err}"
    );
    // A 2-D point count larger than the file.
    let mut m = sample();
    m.points3d.clear();
    m.write_binary(dir.path()).unwrap();
    let path = dir.path().join("images.bin");
    let mut bytes = std::fs::read(&path).unwrap();
    // Image 7: id 4, pose 56, camera 4, name "dir/with space.jpg\0" (19): the count is at 8 + 83.
    bytes[91..99].copy_from_slice(&u64::MAX.to_le_bytes());
    std::fs::write(&path, &bytes).unwrap();
    let err = read_images_binary(&path).unwrap_err().to_string();
    assert!(
        err.contains("at byte 91") && err.contains("number of 2-D points"),
        "{err}"
    );
    // A missing file names itself.
    let err = read_cameras_binary(&dir.path().join("nope.bin"))
        .unwrap_err()
        .to_string();
    assert!(err.contains("nope.bin"), "{err}");
}
