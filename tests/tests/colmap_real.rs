//! COLMAP models from real captures: the lego reconstruction made by COLMAP 3.8 (binary, with
//! COLMAP's own text conversion beside it) and the statue capture (PINHOLE per image, and
//! its original SIMPLE_RADIAL model).
#![allow(clippy::unwrap_used)]

use nerf_colmap::{CameraModel, Reconstruction};
use nerf_tests::data_dir;

fn close(a: f64, b: f64) -> bool {
    (a - b).abs() <= 1e-12 * (1.0 + a.abs().max(b.abs()))
}

/// Equal ids, names, references and integers; floats within a relative 1e-12.
fn assert_models_match(ours: &Reconstruction, theirs: &Reconstruction) {
    assert_eq!(ours.cameras.len(), theirs.cameras.len());
    for (id, a) in &ours.cameras {
        let b = &theirs.cameras[id];
        assert_eq!(
            (a.model, a.width, a.height),
            (b.model, b.width, b.height),
            "camera {id}"
        );
        assert!(
            a.params.iter().zip(&b.params).all(|(x, y)| close(*x, *y)),
            "camera {id}"
        );
    }
    assert_eq!(ours.images.len(), theirs.images.len());
    for (id, a) in &ours.images {
        let b = &theirs.images[id];
        assert_eq!(
            (&a.name, a.camera_id, a.points2d.len()),
            (&b.name, b.camera_id, b.points2d.len()),
            "image {id}"
        );
        assert!(
            a.qvec.iter().zip(&b.qvec).all(|(x, y)| close(*x, *y)),
            "image {id} qvec"
        );
        assert!(
            a.tvec.iter().zip(&b.tvec).all(|(x, y)| close(*x, *y)),
            "image {id} tvec"
        );
        for (p, q) in a.points2d.iter().zip(&b.points2d) {
            assert!(
                close(p.x, q.x) && close(p.y, q.y) && p.point3d_id == q.point3d_id,
                "image {id} point"
            );
        }
    }
    assert_eq!(ours.points3d.len(), theirs.points3d.len());
    for (id, a) in &ours.points3d {
        let b = &theirs.points3d[id];
        assert_eq!((a.rgb, &a.track), (b.rgb, &b.track), "point {id}");
        assert!(
            a.xyz.iter().zip(&b.xyz).all(|(x, y)| close(*x, *y)) && close(a.error, b.error),
            "point {id}"
        );
    }
}

#[test]
fn lego_binary_matches_colmaps_own_text_conversion() {
    let Some(dir) = data_dir("lego_colmap") else {
        return;
    };
    let binary = Reconstruction::read_binary(&dir.join("sparse/0")).unwrap();
    let colmap_text = Reconstruction::read_text(&dir.join("sparse_txt")).unwrap();
    // The numbers PROVENANCE.md gives for this reconstruction.
    assert_eq!(
        (
            binary.cameras.len(),
            binary.images.len(),
            binary.points3d.len()
        ),
        (1, 100, 13_588)
    );
    let cam = &binary.cameras[&1];
    assert_eq!(
        (cam.model, cam.width, cam.height),
        (CameraModel::Pinhole, 800, 800)
    );
    assert!(close(cam.params[0], 1101.1967186006577) && close(cam.params[1], 1101.5529704762096));
    let observations: usize = binary.points3d.values().map(|p| p.track.len()).sum();
    assert_eq!(observations, 60_142);
    assert_models_match(&binary, &colmap_text);

    // Our binary -> text conversion, read back, matches COLMAP's text and the binary exactly.
    let tmp = tempfile::tempdir().unwrap();
    binary.write_text(tmp.path()).unwrap();
    let ours = Reconstruction::read_text(tmp.path()).unwrap();
    assert_models_match(&ours, &colmap_text);
    assert_eq!(ours, binary);
    binary.write_binary(tmp.path()).unwrap();
    assert_eq!(Reconstruction::read_binary(tmp.path()).unwrap(), binary);
    // Every pose is a valid rotation.
    assert!(binary.images.values().all(|i| i.world_to_camera().is_ok()));
}

#[test]
fn statue_models_parse_with_their_per_image_cameras() {
    let Some(dir) = data_dir("colmap_statue") else {
        return;
    };
    let model = Reconstruction::read(&dir.join("sparse/0")).unwrap();
    assert_eq!(
        (
            model.cameras.len(),
            model.images.len(),
            model.points3d.len()
        ),
        (23, 23, 1_443)
    );
    assert!(
        model
            .cameras
            .values()
            .all(|c| c.model == CameraModel::Pinhole && c.width == 1000)
    );
    for image in model.images.values() {
        let cam = &model.cameras[&image.camera_id];
        let file = image::ImageReader::open(dir.join("images").join(&image.name)).unwrap();
        let (w, h) = file.into_dimensions().unwrap();
        assert_eq!(
            (u64::from(w), u64::from(h)),
            (cam.width, cam.height),
            "{}",
            image.name
        );
    }
    let original = Reconstruction::read(&dir.join("original_sparse/0")).unwrap();
    assert!(
        original
            .cameras
            .values()
            .all(|c| c.model == CameraModel::SimpleRadial && (c.width, c.height) == (3031, 2006))
    );
    // Same images, names and poses; only the cameras differ.
    assert_eq!(original.images.len(), 23);
    for (id, a) in &model.images {
        let b = &original.images[id];
        assert_eq!(a.name, b.name);
        assert!(a.qvec.iter().zip(&b.qvec).all(|(x, y)| close(*x, *y)));
    }
}

/// The lego reconstruction converted for NeRF and aligned onto the true poses: COLMAP's
/// mis-registered r_25 is the one outlier; every other camera is within the bounds.
#[test]
fn lego_conversion_matches_the_ground_truth_poses() {
    let Some(dir) = data_dir("lego_colmap") else {
        return;
    };
    let model = Reconstruction::read_binary(&dir.join("sparse/0")).unwrap();
    let scene =
        nerf_colmap::colmap_to_nerf(&model, &nerf_colmap::ConvertOptions::default(), &dir).unwrap();
    assert_eq!(scene.frames.len(), 100);
    // The normalised scene: mean camera distance 4, cameras above the object (up = +z).
    let mean_r = scene
        .frames
        .iter()
        .map(|f| f.c2w.position().coords.norm())
        .sum::<f64>()
        / 100.0;
    assert!((mean_r - 4.0).abs() < 1e-9, "{mean_r}");
    assert!(
        scene
            .frames
            .iter()
            .all(|f| f.near.unwrap() > 0.0 && f.far.unwrap() > f.near.unwrap())
    );
    let gt_path = dir.join("gt_transforms_train.json");
    let gt = nerf_colmap::TransformsJson::read(&gt_path).unwrap();
    let report = nerf_colmap::compare_to_ground_truth(&scene, &gt, &gt_path).unwrap();
    let outliers: Vec<&str> = report
        .images
        .iter()
        .filter(|e| !e.inlier)
        .map(|e| e.name.as_str())
        .collect();

    assert_eq!(outliers, ["r_25.jpg"]);
    let r25 = report.images.iter().find(|e| e.name == "r_25.jpg").unwrap();
    assert!(
        r25.rotation_deg > 150.0,
        "r_25 turned by only {}",
        r25.rotation_deg
    );
    assert!(
        report.max_rotation_deg <= 1.0,
        "max rotation error {}",
        report.max_rotation_deg
    );
    assert!(
        report.median_rotation_deg <= 0.25,
        "median rotation error {}",
        report.median_rotation_deg
    );
    assert!(
        report.max_centre_fraction <= 0.015,
        "max centre error {}",
        report.max_centre_fraction
    );
    let focal = report.focal_error.unwrap();
    assert!(focal.abs() <= 0.015, "focal error {focal}");
    eprintln!(
        "lego_colmap: rotation max {:.3} median {:.3} deg, centre max {:.3}% of radius {:.3}, focal {:+.2}%",
        report.max_rotation_deg,
        report.median_rotation_deg,
        100.0 * report.max_centre_fraction,
        report.gt_radius,
        100.0 * focal
    );
    // The converted transforms.json reads back to the same poses.
    let tmp = tempfile::tempdir().unwrap();
    let json = nerf_colmap::TransformsJson::from_scene(&scene, "images");
    let path = tmp.path().join("transforms.json");
    json.write(&path).unwrap();
    let back = nerf_colmap::TransformsJson::read(&path).unwrap();
    assert_eq!(back.frames.len(), 100);
    assert_eq!(back.camera.fl_x, Some(1101.1967186006577));
    for (f, t) in scene.frames.iter().zip(&back.frames) {
        let p = t.pose(&path).unwrap();
        assert!((p.to_matrix() - f.c2w.to_matrix()).amax() < 1e-12);
        assert_eq!(t.file_path, format!("images/{}", f.name));
    }
}

#[test]
fn exported_geometry_goes_back_to_colmaps_frame() {
    // `nerf points` and `nerf mesh` write in the dataset's own frame: the loader's COLMAP
    // points, moved by `to_source_frame`, are COLMAP's own coordinates again.
    for name in ["colmap_statue", "lego_colmap"] {
        let Some(dir) = data_dir(name) else {
            continue;
        };
        let loaded = nerf_data::points(&dir).unwrap();
        let back = nerf_data::to_source_frame(&dir).unwrap();
        let Ok(nerf_data::Format::Colmap { model, .. }) = nerf_data::detect(&dir) else {
            panic!("{name} is not a COLMAP capture");
        };
        let rec = Reconstruction::read(&model).unwrap();
        let size = rec
            .points3d
            .values()
            .map(|p| nalgebra::Vector3::from(p.xyz).norm())
            .fold(0.0, f64::max);
        assert_eq!(loaded.len(), rec.points3d.len());
        for (p, original) in loaded.iter().zip(rec.points3d.values()) {
            let q = back.apply_point(&nalgebra::Point3::from(*p));
            let d = (q - nalgebra::Point3::from(original.xyz)).norm();
            assert!(d < 1e-9 * size.max(1.0), "{name}: {d}");
        }
        assert!(
            back.scale != 1.0 || back.translation.norm() > 0.0,
            "{name}: a real transform is undone"
        );
    }
}

/// The real captures' cameras are upright, so the scene's up is the plain sum of their up
/// vectors, exactly as before cameras stored turned were told apart. (The clubroom's are
/// rolled up to 60 degrees: near enough a quarter turn for the first round, not after it.)
#[test]
fn upright_captures_keep_the_plain_sum_of_their_up_vectors() {
    for name in [
        "colmap_statue",
        "colmap_lab360",
        "colmap_clubroom",
        "lego_colmap",
    ] {
        let Some(dir) = data_dir(name) else { continue };
        let model = Reconstruction::read(&dir.join("sparse/0")).unwrap();
        let poses: Vec<nerf_pose::CameraToWorld> = model
            .images
            .values()
            .map(|image| {
                image
                    .world_to_camera()
                    .unwrap()
                    .inverse()
                    .convert_axes(nerf_pose::CameraAxes::OpenCv, nerf_pose::CameraAxes::OpenGl)
            })
            .collect();
        let sum = poses
            .iter()
            .fold(nalgebra::Vector3::zeros(), |a, p| a + p.up().into_inner());
        // As `mean_up` has always normalised: scaled by the largest component first.
        assert_eq!(
            nerf_pose::mean_up(&poses).unwrap().into_inner(),
            (sum / sum.amax()).normalize(),
            "{name}"
        );
    }
}
