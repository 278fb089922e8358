//! A run folder made through the library (`nerf_train::RunDir`, as
//! `nerf-train/examples/run_folder.rs` does) is one the command line reads: `nerf eval --run`
//! gives the metrics the library wrote, and `nerf train --resume` continues it.
#![allow(clippy::unwrap_used)]

mod common;

use std::path::Path;

use common::{nerf, ok, s, scene_at};
use nerf_train::{Budget, EvalRequest, Preset, RunDir, ScheduleFlags, Trainer, evaluate_run};

fn load(path: &Path) -> nerf_data::Dataset {
    nerf_data::load(path, &nerf_data::LoadOptions::default()).unwrap()
}

#[test]
fn a_library_run_folder_evaluates_the_same_through_nerf_eval() {
    let tmp = tempfile::tempdir().unwrap();
    let scene = tmp.path().join("scene");
    scene_at(&scene, 16, 12, 3, 1.0);
    let dir = RunDir::create(tmp.path().join("run")).unwrap();
    let mut config = Preset::Fast
        .config()
        .set("rays_per_step=256")
        .unwrap()
        .set("eval_views=1")
        .unwrap();
    let flags = ScheduleFlags {
        steps: Some(12),
        ..Default::default()
    };
    let config = flags.apply(&mut config, false).unwrap();

    // Train 6 of 12 steps, then resume from the folder alone to the end.
    let mut t = Trainer::new(config, load(&scene), &scene)
        .unwrap()
        .with_checkpoint(dir.checkpoint());
    dir.write_config(t.config()).unwrap();
    let mut log = dir.log(t.state()).unwrap();
    let half = Budget {
        steps: 6,
        seconds: 0.0,
    };
    assert_eq!(t.run(half, &mut log).unwrap().steps, 6);
    let (saved, state) = dir.to_resume().unwrap();
    let data = load(&state.data);
    let mut t = Trainer::resume_with(saved, state, data)
        .unwrap()
        .with_checkpoint(dir.checkpoint());
    let mut log = dir.log(t.state()).unwrap();
    let summary = t.run(Budget::of(t.config()), &mut log).unwrap();
    assert_eq!(summary.steps, 12);
    dir.write_record(&summary).unwrap();
    let logged: Vec<u64> = log.rows().iter().map(|r| r.step).collect();
    assert_eq!(logged.first(), Some(&1), "{logged:?}");
    assert_eq!(logged.last(), Some(&12), "{logged:?}");
    assert!(logged.windows(2).all(|w| w[0] < w[1]), "{logged:?}");

    let run = dir.trained().unwrap();
    let data_path = run.data_path(None).unwrap();
    let request = EvalRequest::default();
    let options = nerf_data::LoadOptions {
        background: run.model.config().background,
        cameras_only: true,
        ..Default::default()
    };
    let data = run.dataset(&data_path, &options).unwrap();
    let ours = evaluate_run(&dir, &run, &data_path, &data, &request, |_, _, _| Ok(()))
        .unwrap()
        .to_json();
    dir.write_metrics(&dir.eval_dir(), &ours).unwrap();

    let cli_out = tmp.path().join("cli_eval");
    ok(&nerf(&[
        "eval",
        "--run",
        &s(dir.root()),
        "--out",
        &s(&cli_out),
    ]));
    let text = std::fs::read_to_string(cli_out.join("metrics.json")).unwrap();
    let theirs: serde_json::Value = serde_json::from_str(&text).unwrap();
    // Everything but the timings agrees: the same views, scores and header.
    let strip = |mut v: serde_json::Value| {
        for key in ["seconds_per_image", "rays_per_second"] {
            v.as_object_mut().unwrap().remove(key);
        }
        for image in v["images"].as_array_mut().unwrap() {
            image.as_object_mut().unwrap().remove("seconds");
        }
        v
    };
    assert_eq!(strip(ours.clone()), strip(theirs));
    assert_eq!(ours["steps"], 12);
    assert!(ours["views"].as_u64().unwrap() >= 1);
    assert!(
        ours["mean_psnr"].as_f64().is_some_and(|p| p > 5.0),
        "{ours}"
    );

    // The command line continues the library's run folder.
    let out = ok(&nerf(&[
        "train",
        "--data",
        &s(&scene),
        "--out",
        &s(dir.root()),
        "--resume",
        "--steps",
        "14",
    ]));
    assert!(out.contains("trained 14 steps"), "{out}");
    let rows = nerf_train::read_log(&dir.log_file());
    assert_eq!(rows.last().map(|r| r.step), Some(14));
    assert!(rows.iter().any(|r| r.step == 6));
}
