//! Pose refinement: a training camera turned off its true pose is turned back by the
//! corrections learned with the scene, and the corrections survive a checkpoint and resume
//! exactly.
#![allow(clippy::unwrap_used, clippy::print_stderr)]

use nerf_pose::CameraToWorld;
use nerf_pose::nalgebra::{UnitQuaternion, Vector3};
use nerf_train::{Budget, Preset, TrainConfig, Trainer};

/// The angle between two poses' orientations, degrees.
fn angle_deg(a: &CameraToWorld, b: &CameraToWorld) -> f64 {
    a.rotation().angle_to(&b.rotation()).to_degrees()
}

fn config() -> TrainConfig {
    Preset::Fast
        .config()
        .set("rays_per_step=1024")
        .unwrap()
        .set("lanes=2")
        .unwrap()
        .set("pose_learning_rate=1e-3")
        .unwrap()
        // Pose refinement is for photos, which `auto` leaves on the fixed background; on this
        // object a random one (300 steps) left the turned camera 0.93 degrees off, above the
        // bound below.
        .set("random_background=off")
        .unwrap()
        // Photos get one colour layer; this object would get two, and with them (300 steps)
        // the turned camera stayed 1.03 degrees off: a deeper view-dependent branch explains
        // part of a pose error as colour that changes with the view.
        .set("colour_depth=1")
        .unwrap()
        // The resume below compares 3 steps of a 3-step budget with the first 3 of 6, which a
        // cooldown (it follows the budget) would tell apart; `schedule.rs` resumes inside one.
        .set("cooldown=0")
        .unwrap()
}

fn steps(n: u64) -> Budget {
    Budget {
        steps: n,
        seconds: 0.0,
    }
}

#[test]
fn a_turned_camera_is_turned_back_and_resumes_exactly() {
    let scene = nerf_scene::SceneConfig {
        width: 32,
        height: 32,
        train_views: 16,
        test_views: 2,
        supersample: 1,
        ..Default::default()
    };
    let mut data = nerf_scene::dataset(&scene);
    let train = data.train_test_split().train;
    let (turned, truth) = (train[5], data.views[train[5]].c2w);
    // Three degrees about an axis across the view.
    let turn = UnitQuaternion::from_scaled_axis(
        Vector3::new(0.6, -0.3, 0.74).normalize() * 3f64.to_radians(),
    );
    data.views[turned].c2w =
        CameraToWorld::from_parts(turn * truth.rotation(), truth.position().coords);
    let before = angle_deg(&data.views[turned].c2w, &truth);
    let mut trainer = Trainer::new(config(), data.clone(), "procedural").unwrap();
    trainer.run(steps(300), &mut ()).unwrap();
    let model = trainer.model();
    assert_eq!(model.pose_corrections().len(), 16 * 6);
    assert!(model.pose_corrections().iter().all(|v| v.is_finite()));
    let refined = model.refined_pose(5, &data.views[turned].c2w);
    let after = angle_deg(&refined, &truth);
    // The other cameras were right: their corrections stay small.
    let others = (0..16)
        .filter(|&k| k != 5)
        .map(|k| {
            angle_deg(
                &model.refined_pose(k, &data.views[train[k]].c2w),
                &data.views[train[k]].c2w,
            )
        })
        .fold(0.0, f64::max);
    // A pixel here spans 1.29 degrees: both within two thirds of one.
    let pixel = (1.0 / data.views[turned].intrinsics.fx).atan().to_degrees();
    let angles = format!(
        "the turned camera: {before:.2} -> {after:.2} degrees off; the others moved at most {others:.2} (a pixel: {pixel:.2})"
    );
    eprintln!("{angles}");
    assert!(after < 0.66 * pixel && others < 0.66 * pixel, "{angles}");

    // The refined cameras, for export: the training views' paths and refined poses.
    let cameras = trainer.refined_cameras().unwrap();
    assert_eq!(cameras.frames.len(), 16);
    let m = refined.to_matrix();
    assert_eq!(cameras.frames[5].transform_matrix[0][3], m[(0, 3)]);
    assert_eq!(cameras.frames[5].transform_matrix[2][1], m[(2, 1)]);

    // Checkpoint after 3 steps, resume to 6: the corrections match an uninterrupted run.
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("checkpoint.npz");
    let mut straight = Trainer::new(config(), data.clone(), "procedural").unwrap();
    straight.run(steps(6), &mut ()).unwrap();
    let mut first = Trainer::new(config(), data.clone(), "procedural").unwrap();
    first.run(steps(3), &mut ()).unwrap();
    first.save(&path).unwrap();
    let saved = nerf_model::Model::load_checkpoint(&path).unwrap();
    assert_eq!(
        saved.model.pose_corrections(),
        first.model().pose_corrections()
    );
    assert!(saved.optimizers.poses.is_some());
    let mut resumed = Trainer::resume(saved, data).unwrap();
    resumed.run(steps(6), &mut ()).unwrap();
    assert!(
        straight
            .model()
            .pose_corrections()
            .iter()
            .any(|&v| v != 0.0)
    );
    assert_eq!(
        resumed.model().pose_corrections(),
        straight.model().pose_corrections()
    );
}

#[test]
fn a_negative_pose_learning_rate_is_refused() {
    let e = Preset::Fast
        .config()
        .set("pose_learning_rate=-1")
        .map(|_| ())
        .unwrap_err()
        .to_string();
    assert!(e.contains("pose_learning_rate"), "{e}");
}
