//! A capture that mixes portrait and landscape photos (one COLMAP camera per image, some
//! 1000 wide and some 1000 high) loads, trains and renders every view at its own size. The
//! capture is the real statue with every third photo made a portrait camera: its image turned
//! a quarter turn and its camera, pose and features turned with it, so the same rays and the
//! same scene. In a phone's capture the portrait photos' content stands upright; here it lies
//! on its side, as in photos stored turned (COLMAP ignores EXIF rotation), and the loader's
//! world frame must still be the original's.
#![allow(clippy::unwrap_used)]

use std::f64::consts::FRAC_PI_2;
use std::path::Path;

use nalgebra::{UnitQuaternion, Vector3};
use nerf_colmap::{Camera, CameraModel, Reconstruction};
use nerf_data::{Dataset, LoadOptions};
use nerf_pose::Intrinsics;
use nerf_train::{Preset, Trainer};

/// The statue's images turned upright here: every third by name (3 of its held-out views
/// are every eighth, so the first is turned and the other two are not).
fn turned(i: usize) -> bool {
    i.is_multiple_of(3)
}

/// Writes the statue into `dir` with the images `turned` picks rotated 90 degrees clockwise
/// (saved as PNG under the same stem): each gets a new PINHOLE camera of the turned size
/// (`fx' = fy`, `fy' = fx`, `cx' = H - cy`, `cy' = cx`), its pose a quarter turn about the
/// optical axis (camera coordinates `(x, y, z) -> (-y, x, z)`) and its features moved as its
/// pixels (`(x, y) -> (H - y, x)`). The others are links to the originals. Returns the stems
/// of the turned images.
fn turned_statue(source: &Path, dir: &Path) -> Vec<String> {
    let mut model = Reconstruction::read(&source.join("sparse/0")).unwrap();
    let images = dir.join("images");
    std::fs::create_dir_all(&images).unwrap();
    let mut ids: Vec<u32> = model.images.keys().copied().collect();
    ids.sort_by_key(|id| model.images[id].name.clone());
    let mut next_camera = model.cameras.keys().max().unwrap() + 1;
    let mut stems = Vec::new();
    for (i, id) in ids.iter().enumerate() {
        let image = model.images.get_mut(id).unwrap();
        let original = source.join("images").join(&image.name);
        if !turned(i) {
            std::os::unix::fs::symlink(&original, images.join(&image.name)).unwrap();
            continue;
        }
        let camera = &model.cameras[&image.camera_id];
        assert_eq!(camera.model, CameraModel::Pinhole, "{}", image.name);
        let [fx, fy, cx, cy] = camera.params[..] else {
            panic!("{}: PINHOLE has 4 parameters", image.name)
        };
        let h = camera.height as f64;
        model.cameras.insert(
            next_camera,
            Camera {
                id: next_camera,
                model: CameraModel::Pinhole,
                width: camera.height,
                height: camera.width,
                params: vec![fy, fx, h - cy, cx],
            },
        );
        image.camera_id = next_camera;
        next_camera += 1;
        // R' = Rz(90 degrees) R: the quaternion (cos 45, 0, 0, sin 45) times q; t' = Rz t.
        let s = std::f64::consts::FRAC_1_SQRT_2;
        let [w, x, y, z] = image.qvec;
        image.qvec = [s * (w - z), s * (x - y), s * (y + x), s * (z + w)];
        let [tx, ty, tz] = image.tvec;
        image.tvec = [-ty, tx, tz];
        for p in &mut image.points2d {
            (p.x, p.y) = (h - p.y, p.x);
        }
        let stem = Path::new(&image.name).file_stem().unwrap().to_owned();
        image.name = format!("{}.png", stem.to_string_lossy());
        let pixels = image::open(&original).unwrap().to_rgb8();
        image::imageops::rotate90(&pixels)
            .save(images.join(&image.name))
            .unwrap();
        stems.push(stem.to_string_lossy().into_owned());
    }
    let sparse = dir.join("sparse/0");
    std::fs::create_dir_all(&sparse).unwrap();
    model.write_binary(&sparse).unwrap();
    stems
}

fn stem(data: &Dataset, i: usize) -> String {
    data.views[i]
        .path
        .file_stem()
        .unwrap()
        .to_string_lossy()
        .into_owned()
}

/// The views of `data` whose stem is in `stems`, and the others.
fn split_by(data: &Dataset, stems: &[String]) -> (Vec<usize>, Vec<usize>) {
    (0..data.views.len()).partition(|&i| stems.contains(&stem(data, i)))
}

fn load(dir: &Path, downscale: u32, cameras_only: bool) -> Dataset {
    let options = LoadOptions {
        downscale,
        cameras_only,
        ..LoadOptions::default()
    };
    nerf_data::load(dir, &options).unwrap()
}

#[test]
fn portrait_and_landscape_views_load_train_and_render_at_their_own_sizes() {
    let Some(source) = nerf_tests::data_dir("colmap_statue") else {
        return;
    };
    let tmp = tempfile::tempdir().unwrap();
    let stems = turned_statue(&source, tmp.path());
    assert_eq!(stems.len(), 8);

    // At full size, before any downscale: a turned view is the same camera. Pixel (x', y')
    // of the upright image is pixel (y', H - 1 - x') of the original, and their rays agree.
    let (given, mixed) = (load(&source, 1, true), load(tmp.path(), 1, true));
    assert_eq!(given.views.len(), mixed.views.len());
    let (upright_views, landscape_views) = split_by(&mixed, &stems);
    assert_eq!(upright_views.len(), stems.len());
    // The loader's frame (centred, turned so that the cameras' mean up is +z, scaled) is the
    // original's: turned cameras count with their axis that points up. The plain sum of the
    // up vectors would lean about 7 degrees (7.2 by numpy from the two models' images.bin).
    let plain = mixed
        .views
        .iter()
        .fold(Vector3::zeros(), |a, v| a + v.c2w.up().into_inner());
    let lean = plain.normalize().z.clamp(-1.0, 1.0).acos().to_degrees();
    assert!(
        (6.0..8.5).contains(&lean),
        "the plain sum leans {lean} degrees"
    );
    for &i in &landscape_views {
        assert_eq!(stem(&given, i), stem(&mixed, i));
        let gap = (given.views[i].c2w.to_matrix() - mixed.views[i].c2w.to_matrix()).amax();
        assert!(gap < 1e-9, "{}: poses differ by {gap}", stem(&mixed, i));
    }
    for &i in &upright_views {
        let (a, b) = (&mixed.views[i], &given.views[i]);
        assert_eq!(stem(&given, i), stem(&mixed, i));
        assert_eq!(
            (a.intrinsics.width, a.intrinsics.height),
            (b.intrinsics.height, b.intrinsics.width)
        );
        let h = b.intrinsics.height;
        for (x, y) in [
            (0, 0),
            (17, 400),
            (a.intrinsics.width - 1, a.intrinsics.height - 1),
        ] {
            let turned = nerf_render::pixel_ray(&a.c2w, &a.intrinsics, x, y, 0.5).unwrap();
            let original =
                nerf_render::pixel_ray(&b.c2w, &b.intrinsics, y, h - 1 - x, 0.5).unwrap();
            let gap = (0..3)
                .map(|k| {
                    (turned.origin[k] - original.origin[k]).abs()
                        + (turned.direction[k] - original.direction[k]).abs()
                })
                .fold(0.0_f32, f32::max);
            assert!(
                gap < 1e-5,
                "{}: pixel ({x}, {y}): {turned:?} against {original:?}",
                stem(&mixed, i)
            );
        }
    }

    // Loaded with pixels, every image has its own camera's size, both ways round.
    let data = load(tmp.path(), 8, false);
    let (upright_views, landscape_views) = split_by(&data, &stems);
    for (i, image) in data.images.iter().enumerate() {
        let k = &data.views[i].intrinsics;
        assert_eq!(
            image.dim(),
            (k.height as usize, k.width as usize, 3),
            "{}",
            stem(&data, i)
        );
        assert_eq!(k.height > k.width, upright_views.contains(&i));
    }
    let test = data.train_test_split().test;
    assert!(test.iter().any(|i| upright_views.contains(i)));
    assert!(test.iter().any(|i| landscape_views.contains(i)));

    // It trains on both kinds of image, and held-out views of both render at their own sizes
    // and better than before training.
    let config = Preset::Fast
        .config()
        .set("rays_per_step=512")
        .and_then(|c| c.set("lanes=2"))
        .and_then(|c| c.set("max_samples=128"))
        .unwrap();
    let mut trainer = Trainer::new(config, data, "turned statue").unwrap();
    let before = nerf_train::evaluate(trainer.model(), trainer.data(), &test, 1).unwrap();
    for _ in 0..80 {
        let report = trainer.step().unwrap();
        assert!(report.stats.loss.is_finite() && report.stats.loss > 0.0);
    }
    let (model, data) = (trainer.model(), trainer.data());
    let mut upright_renders = 0;
    let after = nerf_train::evaluate_with(model, data, &test, 1, |_, render, truth| {
        assert_eq!(render.rgb.dim(), truth.dim());
        upright_renders += usize::from(render.rgb.dim().0 > render.rgb.dim().1);
        Ok(())
    })
    .unwrap();
    assert!(upright_renders > 0 && upright_renders < test.len());
    for (a, b) in after.views.iter().zip(&before.views) {
        assert!(
            a.psnr > b.psnr + 3.0,
            "{}: {:.2} dB after 80 steps, {:.2} before",
            a.image.display(),
            a.psnr,
            b.psnr
        );
    }

    // The model renders an upright held-out view as it renders the same camera lying down,
    // turned: the same rays through the other size's pixels.
    let i = *test.iter().find(|i| upright_views.contains(i)).unwrap();
    // The upright camera lying down: `fx = fy'`, `fy = fx'`, `cx = cy'`, `cy = W' - cx'`.
    let lying = {
        let k = &data.views[i].intrinsics;
        Intrinsics::pinhole(
            k.fy,
            k.fx,
            k.cy,
            f64::from(k.width) - k.cx,
            k.height,
            k.width,
        )
    };
    // Its pose lying down: a quarter turn back about the optical axis, so that its up axis
    // is the upright camera's right (OpenGL axes: -90 degrees about z).
    let c2w = data.views[i].c2w;
    let quarter = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), -FRAC_PI_2);
    let c2w_lying =
        nerf_pose::CameraToWorld::from_parts(c2w.rotation() * quarter, c2w.translation());
    assert!((c2w_lying.up().into_inner() - c2w.right().into_inner()).norm() < 1e-12);
    let up = model
        .render_view(&data.views[i].c2w, &data.views[i].intrinsics, 1)
        .unwrap();
    let down = model.render_view(&c2w_lying, &lying, 1).unwrap();
    let (h, w, _) = down.rgb.dim();
    assert_eq!(up.rgb.dim(), (w, h, 3));
    let mut worst = 0.0_f32;
    for y in 0..h {
        for x in 0..w {
            for c in 0..3 {
                // Clockwise: lying pixel (x, y) is upright pixel (h - 1 - y, x).
                worst = worst.max((down.rgb[[y, x, c]] - up.rgb[[x, h - 1 - y, c]]).abs());
            }
        }
    }
    assert!(worst < 1e-4, "largest difference {worst}");
}
