//! Every dataset format on real data: the Blender lego (train and test), the statue capture
//! through COLMAP, LLFF fern, and our own transforms.json and npz outputs read back.
#![allow(clippy::unwrap_used)]

use nerf_data::{LoadOptions, detect, load, load_blender, load_colmap, load_llff, load_npz};
use nerf_tests::data_dir;

#[test]
fn lego_loads_both_splits_and_downscales_by_box_average() {
    let Some(dir) = data_dir("lego") else { return };
    let progress_calls = std::sync::atomic::AtomicUsize::new(0);
    let progress = |_: usize, _: usize| {
        progress_calls.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
    };
    let options = LoadOptions {
        downscale: 8,
        progress: Some(&progress),
        ..LoadOptions::default()
    };
    let data = load_blender(&dir, &options).unwrap();
    assert_eq!(data.splits["train"].len(), 100);
    assert_eq!(data.splits["test"].len(), 200);
    assert!(!data.splits.contains_key("val"));
    assert_eq!(data.views.len(), 300);
    assert_eq!(progress_calls.into_inner(), 300);
    assert_eq!((data.near, data.far), (2.0, 6.0));
    let k = &data.views[0].intrinsics;
    assert_eq!((k.width, k.height), (100, 100));
    let focal_800 = 0.5 * 800.0 / (0.5 * 0.6911112070083618_f64).tan();
    assert!((k.fx - focal_800 / 8.0).abs() < 1e-9 && (k.cx - 50.0).abs() < 1e-12);
    // Cameras sit 4.031 from the origin.
    assert!(
        data.views
            .iter()
            .all(|v| (v.c2w.position().coords.norm() - 4.031).abs() < 0.01)
    );

    // The 100x100 image equals a box average of the 800x800 RGBA image composited on white,
    // computed here straight from the PNG bytes.
    let png = image::open(dir.join("train/r_0.png")).unwrap().to_rgba8();
    assert_eq!(png.dimensions(), (800, 800));
    let small = &data.images[data.splits["train"][0]];
    assert_eq!(small.dim(), (100, 100, 3));
    let mut max_err = 0.0_f64;
    for y in 0..100 {
        for x in 0..100 {
            for c in 0..3 {
                let mut sum = 0.0;
                for dy in 0..8 {
                    for dx in 0..8 {
                        let p = png.get_pixel(x * 8 + dx, y * 8 + dy).0;
                        let a = f64::from(p[3]) / 255.0;
                        sum += f64::from(p[c]) / 255.0 * a + (1.0 - a);
                    }
                }
                max_err =
                    max_err.max((sum / 64.0 - f64::from(small[[y as usize, x as usize, c]])).abs());
            }
        }
    }
    assert!(
        max_err < 1e-5,
        "downscale differs from a box average by {max_err}"
    );
    assert!(matches!(
        detect(&dir).unwrap(),
        nerf_data::Format::Blender(_)
    ));
}

#[test]
fn statue_loads_every_image_with_its_own_camera() {
    let Some(dir) = data_dir("colmap_statue") else {
        return;
    };
    let data = load_colmap(
        &dir.join("sparse/0"),
        &dir.join("images"),
        &LoadOptions::default(),
    )
    .unwrap();
    assert_eq!(data.views.len(), 23);
    let heights: std::collections::BTreeSet<u32> =
        data.views.iter().map(|v| v.intrinsics.height).collect();
    assert!(
        heights.len() > 1,
        "the undistorter crops each image differently: {heights:?}"
    );
    for (v, img) in data.views.iter().zip(&data.images) {
        assert_eq!(
            (img.dim().1 as u32, img.dim().0 as u32),
            (v.intrinsics.width, v.intrinsics.height)
        );
        assert!(v.intrinsics.fx > 2000.0 && v.intrinsics.fx < 2120.0);
        assert!(v.near.unwrap() > 0.0 && v.far.unwrap() > v.near.unwrap());
    }
    // Same through `load`, which finds sparse/0 and images by itself.
    let again = load(
        &dir,
        &LoadOptions {
            downscale: 4,
            ..LoadOptions::default()
        },
    )
    .unwrap();
    assert_eq!(again.views.len(), 23);
    assert_eq!(again.views[0].intrinsics.width, 250);
    // The original SIMPLE_RADIAL model's cameras do not match these images' sizes.
    let err = load_colmap(
        &dir.join("original_sparse/0"),
        &dir.join("images"),
        &LoadOptions::default(),
    )
    .unwrap_err()
    .to_string();
    assert!(err.contains("but its camera says 3031x"), "{err}");
}

#[test]
fn fern_loads_poses_and_bounds() {
    let Some(dir) = data_dir("llff_fern") else {
        return;
    };
    let data = load_llff(&dir, &LoadOptions::default()).unwrap();
    assert_eq!(data.views.len(), 20);
    let k = &data.views[0].intrinsics;
    assert_eq!((k.width, k.height), (504, 378));
    assert!((k.fx - 3260.526 / 8.0).abs() < 0.01, "{}", k.fx);
    assert!(
        (data.near - 16.99).abs() < 0.01 && (data.far - 80.0).abs() < 0.01,
        "{} {}",
        data.near,
        data.far
    );
    // Forward-facing: every camera looks roughly the same way, along world -z.
    let f0 = data.views[0].c2w.forward();
    assert!(data.views.iter().all(|v| v.c2w.forward().dot(&f0) > 0.95));
    assert_eq!(data.splits["test"], vec![0, 8, 16]);
}

#[test]
fn our_transforms_json_and_npz_read_back() {
    let Some(dir) = data_dir("lego_colmap") else {
        return;
    };
    let tmp = tempfile::tempdir().unwrap();
    let model = nerf_colmap::Reconstruction::read(&dir.join("sparse/0")).unwrap();
    let scene =
        nerf_colmap::colmap_to_nerf(&model, &nerf_colmap::ConvertOptions::default(), &dir).unwrap();
    let json =
        nerf_colmap::TransformsJson::from_scene(&scene, dir.join("images").to_str().unwrap());
    let path = tmp.path().join("transforms.json");
    json.write(&path).unwrap();
    let options = LoadOptions {
        downscale: 16,
        ..LoadOptions::default()
    };
    let data = load(&path, &options).unwrap();
    assert_eq!(data.views.len(), 100);
    assert_eq!(data.images[0].dim(), (50, 50, 3));
    for (v, f) in data.views.iter().zip(&scene.frames) {
        assert!((v.c2w.to_matrix() - f.c2w.to_matrix()).amax() < 1e-12);
        assert!((v.intrinsics.fx - f.intrinsics.fx / 16.0).abs() < 1e-9);
    }
    // npz: f32 images, poses and focal, read back.
    let npz = tmp.path().join("lego.npz");
    // COLMAP's fx and fy differ by 0.03%: one focal, their mean, is written.
    let (focal, spread) = data.write_npz(&npz).unwrap();
    let k = &data.views[0].intrinsics;
    assert!(
        (focal - 0.5 * (k.fx + k.fy)).abs() < 1e-9 && spread < 2e-4,
        "{focal} {spread}"
    );
    let same = data.clone();
    let back = load_npz(&npz, &LoadOptions::default()).unwrap();
    assert_eq!(back.views.len(), 100);
    assert!((back.views[3].intrinsics.fx - focal).abs() < 1e-3);
    assert!((back.views[3].c2w.to_matrix() - same.views[3].c2w.to_matrix()).amax() < 1e-5);
    assert!(
        (&back.images[3] - &same.images[3])
            .iter()
            .all(|d| d.abs() < 1e-7)
    );
}
