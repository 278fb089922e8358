//! `nerf check`'s findings on real captures: the untouched ones pass clean, and copies of the
//! statue with one defect made on purpose each have that defect found and named.
#![allow(clippy::unwrap_used)]

use std::path::{Path, PathBuf};

use image::codecs::jpeg::JpegEncoder;
use nerf_check::{CheckOptions, Report};
use nerf_colmap::Reconstruction;
use nerf_data::LoadOptions;

fn check(path: &Path, downscale: u32) -> Report {
    let options = LoadOptions {
        downscale,
        ..LoadOptions::default()
    };
    let data = nerf_data::load(path, &options).unwrap();
    nerf_train::check_capture(path, &data, &CheckOptions::default())
        .unwrap()
        .0
}

fn warnings(r: &Report) -> Vec<String> {
    r.problems
        .iter()
        .filter(|p| p.severity == nerf_check::Severity::Warning)
        .map(|p| format!("{}: {}", p.code, p.message))
        .collect()
}

#[test]
fn untouched_captures_pass_clean() {
    for (name, downscale) in [("colmap_statue", 2), ("llff_fern", 1), ("lego", 4)] {
        let Some(dir) = nerf_tests::data_dir(name) else {
            continue;
        };
        let r = check(&dir, downscale);
        assert!(r.is_clean(), "{name}: {:?}", warnings(&r));
    }
}

#[test]
fn a_view_colmap_registered_from_the_wrong_side_is_found() {
    // lego_colmap's r_25 is COLMAP's own mistake (PROVENANCE.md: about 7 units from its
    // true centre, turned by 172 degrees; lego is nearly symmetric): its points look
    // different there than in the other views, while the image's exposure is normal.
    let Some(dir) = nerf_tests::data_dir("lego_colmap") else {
        return;
    };
    let r = check(&dir, 4);
    assert_eq!(
        names_of(&r, "inconsistent_points"),
        ["r_25.jpg"],
        "{:?}",
        warnings(&r)
    );
    assert_eq!(warnings(&r).len(), 1, "{:?}", warnings(&r));
}

/// A statue copy in `dir`: symbolic links to the images (all but `skip`), the model as
/// given.
fn statue_copy(source: &Path, dir: &Path, model: &Reconstruction, skip: &[String]) -> PathBuf {
    let images = dir.join("images");
    std::fs::create_dir_all(&images).unwrap();
    for image in model.images.values() {
        if !skip.contains(&image.name) {
            std::os::unix::fs::symlink(
                source.join("images").join(&image.name),
                images.join(&image.name),
            )
            .unwrap();
        }
    }
    let sparse = dir.join("sparse/0");
    std::fs::create_dir_all(&sparse).unwrap();
    model.write_binary(&sparse).unwrap();
    dir.to_path_buf()
}

/// Replaces the copy's link `name` by `edit` of the original image, saved as a JPEG at
/// quality 95.
fn edit(source: &Path, copy: &Path, name: &str, edit: impl Fn(image::RgbImage) -> image::RgbImage) {
    let img = image::open(source.join("images").join(name))
        .unwrap()
        .to_rgb8();
    let path = copy.join("images").join(name);
    std::fs::remove_file(&path).unwrap();
    let mut file = std::fs::File::create(&path).unwrap();
    edit(img)
        .write_with_encoder(JpegEncoder::new_with_quality(&mut file, 95))
        .unwrap();
}

fn names_of(r: &Report, code: &str) -> Vec<String> {
    r.problem(code)
        .unwrap_or_else(|| panic!("{code} not found; found {:?}", warnings(r)))
        .images
        .clone()
}

#[test]
fn defects_made_on_purpose_are_found_and_named() {
    let Some(source) = nerf_tests::data_dir("colmap_statue") else {
        return;
    };
    let model = Reconstruction::read(&source.join("sparse/0")).unwrap();
    let tmp = tempfile::tempdir().unwrap();
    let fresh = |name: &str, skip: &[String], m: &Reconstruction| {
        statue_copy(&source, &tmp.path().join(name), m, skip)
    };

    // One image blurred (Gaussian, sigma 3).
    let blurred = fresh("blurred", &[], &model);
    edit(&source, &blurred, "DSC_5288.jpg", |img| {
        image::imageops::blur(&img, 3.0)
    });
    let r = check(&blurred, 2);
    assert_eq!(
        names_of(&r, "blurred"),
        ["DSC_5288.jpg"],
        "{:?}",
        warnings(&r)
    );
    // Its advice works: without the frame the capture is clean.
    let options = LoadOptions {
        downscale: 2,
        ..LoadOptions::default()
    };
    let data = nerf_data::load(&blurred, &options).unwrap();
    let without = data.exclude(&["DSC_5288.jpg".into()], &blurred).unwrap();
    assert_eq!(without.views.len(), data.views.len() - 1);
    let again = nerf_train::check_capture(&blurred, &without, &CheckOptions::default())
        .unwrap()
        .0;
    assert!(again.problem("blurred").is_none(), "{:?}", warnings(&again));

    // One image darkened by 2 stops (linear light a quarter).
    let dark = fresh("dark", &[], &model);
    edit(&source, &dark, "DSC_5290.jpg", |mut img| {
        for p in img.pixels_mut() {
            for c in &mut p.0 {
                let linear = (f64::from(*c) / 255.0).powf(2.2) * 0.25;
                *c = (linear.powf(1.0 / 2.2) * 255.0).round() as u8;
            }
        }
        img
    });
    let r = check(&dark, 2);
    assert_eq!(
        names_of(&r, "exposure"),
        ["DSC_5290.jpg"],
        "{:?}",
        warnings(&r)
    );
    let stops = r
        .per_image
        .iter()
        .find(|i| i.name == "DSC_5290.jpg")
        .unwrap()
        .exposure_stops
        .unwrap();
    assert!((-2.3..-1.7).contains(&stops), "{stops}");

    // One image rotated 90 degrees, its camera's size swapped to match.
    let mut turned_model = model.clone();
    let id = turned_model
        .images
        .values()
        .find(|i| i.name == "DSC_5292.jpg")
        .unwrap()
        .camera_id;
    let camera = turned_model.cameras.get_mut(&id).unwrap();
    std::mem::swap(&mut camera.width, &mut camera.height);
    let turned = fresh("turned", &[], &turned_model);
    edit(&source, &turned, "DSC_5292.jpg", |img| {
        image::imageops::rotate90(&img)
    });
    let r = check(&turned, 2);
    assert_eq!(
        names_of(&r, "orientation_mix"),
        ["DSC_5292.jpg"],
        "{:?}",
        warnings(&r)
    );

    // One image the model does not register.
    let extra = fresh("extra", &[], &model);
    std::fs::copy(
        source.join("images/DSC_5293.jpg"),
        extra.join("images/extra_0001.jpg"),
    )
    .unwrap();
    let r = check(&extra, 2);
    assert_eq!(
        names_of(&r, "unregistered"),
        ["extra_0001.jpg"],
        "{:?}",
        warnings(&r)
    );

    // One side of the statue removed: the images in a third of the ring, from the model too.
    let clean = check(&source, 2);
    let side: Vec<String> = clean
        .per_image
        .iter()
        .filter(|i| {
            i.direction
                .is_some_and(|d| (0.0..120.0).contains(&d.azimuth))
        })
        .map(|i| i.name.clone())
        .collect();
    assert!((5..=10).contains(&side.len()), "{side:?}");
    let mut cut = model.clone();
    let gone: Vec<u32> = cut
        .images
        .values()
        .filter(|i| side.contains(&i.name))
        .map(|i| i.id)
        .collect();
    for id in &gone {
        cut.images.remove(id);
    }
    for p in cut.points3d.values_mut() {
        p.track.retain(|t| !gone.contains(&t.image_id));
    }
    cut.points3d.retain(|_, p| p.track.len() >= 2);
    let one_sided = fresh("one_sided", &side, &cut);
    let r = check(&one_sided, 2);
    let gap = r.coverage.as_ref().unwrap();
    assert!(
        r.problem("coverage_gap").is_some() && gap.largest_gap_deg > 50.0,
        "{gap:?} {:?}",
        warnings(&r)
    );
    // The gap's axis points at the removed side, in the clean capture's frame: within
    // 40 degrees of the removed arc's middle (azimuth 60), allowing for the new centre.
    let axis = gap.gap_direction.azimuth;
    assert!((20.0..100.0).contains(&axis), "{gap:?}");
}
