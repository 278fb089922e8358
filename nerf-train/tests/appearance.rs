//! Appearance codes learn what differs between photos: half the training images of the
//! procedural scene are darkened, and the codes of the dark and the bright ones part.
#![allow(clippy::unwrap_used)]

use nerf_train::{Budget, Preset, Trainer, ViewAppearance};

fn distance(a: &[f32], b: &[f32]) -> f32 {
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).powi(2))
        .sum::<f32>()
        .sqrt()
}

/// The procedural scene at 16x16 with `train` training and `test` held-out views.
fn scene(train: usize, test: usize) -> nerf_data::Dataset {
    nerf_scene::dataset(&nerf_scene::SceneConfig {
        width: 16,
        height: 16,
        train_views: train,
        test_views: test,
        supersample: 1,
        ..Default::default()
    })
}

/// `fast` with codes of 4 trained `steps` steps on `data`.
fn trained_with_codes(data: nerf_data::Dataset, steps: u64) -> Trainer {
    let config = Preset::Fast
        .config()
        .set("rays_per_step=512")
        .unwrap()
        .set("lanes=1")
        .unwrap()
        .set("appearance=4")
        .unwrap()
        // Codes are for photos: objects (this scene has alpha) train without them.
        .set("scene=unbounded")
        .unwrap()
        // And as photos, on the fixed background (`auto` would draw random ones for alpha).
        .set("random_background=off")
        .unwrap();
    let mut trainer = Trainer::new(config, data, "procedural").unwrap();
    trainer
        .run(
            Budget {
                steps,
                seconds: 0.0,
            },
            &mut (),
        )
        .unwrap();
    trainer
}

#[test]
fn codes_separate_exposures_and_survive_a_checkpoint() {
    let mut data = scene(12, 2);
    let train = data.train_test_split().train;
    // Every other training image two stops darker.
    for (k, &v) in train.iter().enumerate() {
        if k % 2 == 1 {
            data.images[v].mapv_inplace(|x| x * 0.25);
        }
    }
    let mut trainer = trained_with_codes(data, 60);
    let model = trainer.model();
    let codes = model.appearance_codes().to_vec();
    let render = model.render_appearance().to_vec();
    assert_eq!(codes.len(), 12 * 4);
    let code = |k: usize| &codes[k * 4..(k + 1) * 4];
    let (mut within, mut between, mut nw, mut nb) = (0.0, 0.0, 0, 0);
    for a in 0..12 {
        for b in a + 1..12 {
            if a % 2 == b % 2 {
                within += distance(code(a), code(b));
                nw += 1;
            } else {
                between += distance(code(a), code(b));
                nb += 1;
            }
        }
    }
    let (within, between) = (within / nw as f32, between / nb as f32);
    assert!(
        between > 2.0 * within,
        "between exposures {between}, within {within}"
    );
    // Rendering uses the mean code.
    let mean: Vec<f32> = (0..4)
        .map(|c| (0..12).map(|k| code(k)[c]).sum::<f32>() / 12.0)
        .collect();
    assert!(distance(&render, &mean) < 1e-5);
    // Exposure does not follow the camera here (every other image, wherever it stands), so
    // neighbours do not predict a camera's code and auto stays near the mean.
    let cameras: Vec<_> = train.iter().map(|&v| trainer.data().views[v].c2w).collect();
    let auto = nerf_train::ViewCodes::new(model, cameras, ViewAppearance::Auto)
        .unwrap()
        .unwrap();
    assert!(auto.weight() < 0.3, "auto weight {}", auto.weight());
    // The codes and their optimizer state are in the checkpoint.
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("checkpoint.npz");
    trainer.save(&path).unwrap();
    let saved = nerf_model::Model::load_checkpoint(&path).unwrap();
    assert_eq!(saved.model.appearance_codes(), codes.as_slice());
    assert_eq!(saved.model.render_appearance(), render.as_slice());
    assert!(saved.optimizers.appearance.is_some());
    let mut m = saved.model;
    assert!(m.set_render_appearance(Some(&[0.0; 3])).is_err());
    m.set_render_appearance(Some(code(1))).unwrap();
    assert_eq!(m.render_appearance(), code(1));
    // NeRF-W's protocol on a dark image: a code fitted on its left half renders its right
    // half better than the mean code, and the model renders with the mean code afterwards.
    let h = nerf_train::evaluate_halves(&mut m, trainer.data(), &[train[1]], 1, 40).unwrap();
    let (mean_db, fitted_db) = (
        h.mean_code.mean_psnr().unwrap(),
        h.fitted_code.mean_psnr().unwrap(),
    );
    assert!(
        fitted_db > mean_db + 1.0,
        "fitted {fitted_db} dB, mean code {mean_db} dB"
    );
    assert!(distance(m.render_appearance(), &mean) < 1e-5);
    assert!(h.to_string().contains("right halves of 1 views"), "{h}");
}

#[test]
fn appearance_needs_view_directions() {
    let c = Preset::Fast
        .config()
        .set("appearance=4")
        .unwrap()
        .set("view_directions=false");
    let e = c.map(|_| ()).unwrap_err().to_string();
    assert!(e.contains("view_directions"), "{e}");
}

#[test]
fn objects_train_without_codes() {
    // The fast preset has codes, but this scene has alpha: an object, one exposure.
    let config = Preset::Fast.config();
    assert!(config.network.appearance > 0);
    let trainer = Trainer::new(config, scene(6, 1), "procedural").unwrap();
    assert!(trainer.model().config().appearance.is_none());
    assert!(trainer.model().appearance_codes().is_empty());
}

/// Exposure that follows where the camera stands (as an auto-exposure follows what it sees):
/// brightness from 0.3 on one side of the scene to 1 on the other.
fn exposure(c2w: &nerf_pose::CameraToWorld) -> f32 {
    let p = c2w.position();
    let x = (p.x / p.coords.norm().max(1e-9)) as f32;
    0.3 + 0.35 * (x + 1.0)
}

#[test]
fn held_out_views_take_the_codes_of_their_nearest_training_cameras() {
    let mut data = scene(24, 4);
    for (v, img) in data.views.iter().zip(data.images.iter_mut()) {
        let e = exposure(&v.c2w);
        img.mapv_inplace(|x| x * e);
    }
    let split = data.train_test_split();
    let trainer = trained_with_codes(data, 120);
    let (data, model) = (trainer.data(), trainer.model());
    let train: Vec<_> = split.train.iter().map(|&i| data.views[i].c2w).collect();
    let codes = model.appearance_codes().to_vec();
    let nearest = nerf_train::ViewCodes::new(model, train.clone(), ViewAppearance::Nearest)
        .unwrap()
        .unwrap();
    assert_eq!(nearest.weight(), 1.0);
    // A training camera's own pose gives its own code.
    for (k, c2w) in train.iter().enumerate() {
        let own = nearest.code(c2w);
        assert!(
            distance(&own, &codes[k * 4..(k + 1) * 4]) < 1e-4,
            "camera {k}"
        );
    }
    // The code moves continuously as a view moves between the cameras.
    let (a, b) = (train[0], train[1]);
    let mut last: Option<Vec<f32>> = None;
    for t in 0..=200 {
        let f = f64::from(t) / 200.0;
        let code = nearest.code(&a.with_position(a.position() + (b.position() - a.position()) * f));
        if let Some(l) = &last {
            let spread = distance(&codes[..4], &codes[4..8]).max(1e-3);
            assert!(distance(l, &code) < 0.2 * spread, "a jump at t = {f}");
        }
        last = Some(code);
    }
    assert!(nerf_train::ViewCodes::new(model, train[1..].to_vec(), ViewAppearance::Auto).is_err());
    assert!(
        nerf_train::ViewCodes::new(model, train.clone(), ViewAppearance::Mean)
            .unwrap()
            .is_none()
    );
    // Exposure follows the camera here, so each training camera's code is predicted by its
    // neighbours': auto moves most of the way to them.
    let auto = nerf_train::ViewCodes::new(model, train, ViewAppearance::Auto)
        .unwrap()
        .unwrap();
    assert!(auto.weight() > 0.5, "auto weight {}", auto.weight());
    // Held-out views, exposed as their neighbours are, render closer with the nearest codes
    // (and with auto's) than with the mean code.
    let score = |how| {
        let codes = nerf_train::ViewCodes::of_training_views(model, data, how).unwrap();
        nerf_train::evaluate_appearance(model, data, &split.test, 1, codes.as_ref(), |_, _, _| {
            Ok(())
        })
        .unwrap()
        .mean_psnr()
        .unwrap()
    };
    let mean = score(ViewAppearance::Mean);
    let near = score(ViewAppearance::Nearest);
    assert!(near > mean + 1.0, "nearest {near} dB, mean {mean} dB");
    assert!(score(ViewAppearance::Auto) > mean + 0.5);
    // And the model renders with the mean code again afterwards.
    let m: Vec<f32> = (0..4)
        .map(|c| (0..24).map(|k| codes[k * 4 + c]).sum::<f32>() / 24.0)
        .collect();
    assert!(distance(model.render_appearance(), &m) < 1e-5);
}
