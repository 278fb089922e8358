//! Appearance codes learn what differs between photos: half the training images of the
//! procedural scene are darkened, and the codes of the dark and the bright ones part.
#![allow(clippy::unwrap_used)]

use nerf_train::{Budget, Preset, Trainer};

fn distance(a: &[f32], b: &[f32]) -> f32 {
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).powi(2))
        .sum::<f32>()
        .sqrt()
}

#[test]
fn codes_separate_exposures_and_survive_a_checkpoint() {
    let scene = nerf_scene::SceneConfig {
        width: 16,
        height: 16,
        train_views: 12,
        test_views: 2,
        supersample: 1,
        ..Default::default()
    };
    let mut data = nerf_scene::dataset(&scene);
    let train = data.train_test_split().train;
    // Every other training image two stops darker.
    for (k, &v) in train.iter().enumerate() {
        if k % 2 == 1 {
            data.images[v].mapv_inplace(|x| x * 0.25);
        }
    }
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
        .unwrap();
    let mut trainer = Trainer::new(config, data, "procedural").unwrap();
    trainer
        .run(
            Budget {
                steps: 60,
                seconds: 0.0,
            },
            &mut (),
        )
        .unwrap();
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
    let scene = nerf_scene::SceneConfig {
        width: 16,
        height: 16,
        train_views: 6,
        test_views: 1,
        supersample: 1,
        ..Default::default()
    };
    // The fast preset has codes, but this scene has alpha: an object, one exposure.
    let config = Preset::Fast.config();
    assert!(config.network.appearance > 0);
    let trainer = Trainer::new(config, nerf_scene::dataset(&scene), "procedural").unwrap();
    assert!(trainer.model().config().appearance.is_none());
    assert!(trainer.model().appearance_codes().is_empty());
}
