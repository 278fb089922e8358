//! Real captures: every shared capture's kind is detected from its cameras, and the statue
//! (a 360-degree photo capture) trains a few steps in contracted space and renders a view.
#![allow(clippy::unwrap_used)]

mod common;

use common::{nerf, ok, s};
use nerf_model::SceneKind;
use nerf_tests::data_dir;

fn kind_of(dir: &std::path::Path) -> (SceneKind, String) {
    let options = nerf_data::LoadOptions {
        cameras_only: true,
        ..Default::default()
    };
    let data = nerf_data::load(dir, &options).unwrap();
    let train = data.train_test_split().train;
    let d = nerf_train::detect_scene(&data, &train, nerf_train::SceneChoice::Auto);
    (d.kind, d.reason)
}

#[test]
fn each_capture_kind_is_detected_from_its_cameras() {
    for (name, kind) in [
        ("lego", SceneKind::Object),
        ("lego_colmap", SceneKind::Object),
        ("colmap_statue", SceneKind::Unbounded),
        ("colmap_lab360", SceneKind::Unbounded),
        ("llff_fern", SceneKind::Forward),
        ("colmap_clubroom", SceneKind::Walk),
    ] {
        let Some(dir) = data_dir(name) else { continue };
        let (found, reason) = kind_of(&dir);
        assert_eq!(found, kind, "{name}: {reason}");
    }
}

#[test]
fn an_objects_far_bound_follows_its_views_not_stray_points() {
    // COLMAP's points put lego_colmap's scene-wide far at 11.8 (a few views see stray
    // points); the Blender scene's far is 6, and the model should march about as far.
    let Some(dir) = data_dir("lego_colmap") else {
        return;
    };
    let options = nerf_data::LoadOptions {
        cameras_only: true,
        ..Default::default()
    };
    let data = nerf_data::load(&dir, &options).unwrap();
    let train = data.train_test_split().train;
    let config =
        nerf_train::model_config_for(&nerf_train::TrainConfig::fast(), &data, &train).unwrap();
    let far = f64::from(config.far) / config.scene_scale;
    assert!(data.far > 11.0, "the dataset's far {}", data.far);
    assert!((5.5..7.0).contains(&far), "the model's far {far}");
}

/// Trains `dir` 4 steps at `downscale` with `extra` settings (pairs for `--set`), checks
/// that the start-of-run report contains each of `report`, that every logged loss is finite
/// and positive, that the run renders a view and, with appearance codes, evaluates with
/// either code; returns the saved model.
fn train_a_few_steps_and_render(
    dir: &std::path::Path,
    downscale: &str,
    extra: &[&str],
    report: &[&str],
) -> nerf_model::Model {
    let tmp = tempfile::tempdir().unwrap();
    let run = tmp.path().join("run");
    let (data, run_s) = (s(dir), s(&run));
    let mut args = vec![
        "train",
        "--data",
        &data,
        "--out",
        &run_s,
        "--downscale",
        downscale,
        "--steps",
        "4",
    ];
    for setting in ["rays_per_step=128", "lanes=2", "log_every=1"]
        .iter()
        .chain(extra)
    {
        args.extend(["--set", setting]);
    }
    let out = nerf(&args);
    ok(&out);
    let stderr = String::from_utf8_lossy(&out.stderr);
    for part in report {
        assert!(stderr.contains(part), "no {part:?} in {stderr}");
    }
    let log = nerf_train::read_log(&run.join("log.csv"));
    assert_eq!(log.len(), 4);
    assert!(
        log.iter().all(|r| r.loss.is_finite() && r.loss > 0.0),
        "{log:?}"
    );
    let views = tmp.path().join("views");
    ok(&nerf(&["render", "--run", &run_s, "--out", &s(&views)]));
    assert_eq!(std::fs::read_dir(&views).unwrap().count(), 1);
    let saved = nerf_model::Model::load(&run.join("checkpoint.npz")).unwrap();
    // Photos with appearance codes: held-out views with codes from their nearest cameras'
    // (auto, the default; nearest) or the mean code, the protocol in metrics.json.
    if saved.config().appearance.is_some() {
        for (how, args) in [
            ("auto", &[][..]),
            ("nearest", &["--appearance", "nearest"][..]),
            ("mean", &["--appearance", "mean"][..]),
        ] {
            let out = tmp.path().join(format!("eval_{how}"));
            let (out_s, mut eval) = (s(&out), vec!["eval", "--run", &run_s, "--limit", "1"]);
            eval.extend(["--out", &out_s]);
            eval.extend(args);
            ok(&nerf(&eval));
            let m: serde_json::Value =
                serde_json::from_slice(&std::fs::read(out.join("metrics.json")).unwrap()).unwrap();
            assert_eq!(m["appearance"], how, "{m}");
            assert!(m["mean_psnr"].as_f64().is_some_and(f64::is_finite), "{m}");
            let weight = m["appearance_weight"].as_f64().unwrap();
            assert!((0.0..=1.0).contains(&weight), "{m}");
            assert!(how != "nearest" || weight == 1.0, "{m}");
            assert!(how != "mean" || weight == 0.0, "{m}");
        }
    }
    saved
}

#[test]
fn the_statue_trains_in_contracted_space_and_renders() {
    let Some(dir) = data_dir("colmap_statue") else {
        return;
    };
    let saved = train_a_few_steps_and_render(
        &dir,
        "16",
        &["max_samples=64"],
        &["scene: unbounded", "contracted"],
    );
    assert_eq!(saved.config().scene, SceneKind::Unbounded);
    assert!(saved.marcher().is_some_and(|m| m.contraction().is_some()));
}

/// With no flag: a forward-facing capture gets NDC.
#[test]
fn the_fern_trains_in_ndc_space_and_renders() {
    let Some(dir) = data_dir("llff_fern") else {
        return;
    };
    let saved = train_a_few_steps_and_render(&dir, "8", &[], &["scene: forward", "(NDC)"]);
    assert_eq!(saved.config().scene, SceneKind::Forward);
    assert!(
        saved
            .marcher()
            .and_then(|m| m.contraction())
            .is_some_and(|c| c.is_perspective())
    );
}
