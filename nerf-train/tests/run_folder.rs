//! A run folder through the library alone: a run stopped and resumed from its folder repeats
//! the uninterrupted run's losses bit for bit, its log continues across the resume, and the
//! observer hears of log rows, evaluations and checkpoints in order.
#![allow(clippy::unwrap_used)]

use std::path::Path;

use nerf_train::{
    Budget, CheckpointEvent, LogRow, Observer, ObserverError, Preset, Progress, RunDir,
    ScheduleFlags, TrainRequest,
};

/// Asks the run to stop once it has made `at` steps, as Ctrl-C does.
struct StopAt {
    at: u64,
    done: u64,
}

impl Observer for StopAt {
    fn on_step(&mut self, p: &Progress) -> Result<(), ObserverError> {
        self.done = p.step;
        Ok(())
    }
    fn should_stop(&mut self) -> bool {
        self.done >= self.at
    }
}

/// What a run told its observer, in order.
#[derive(Debug, Default)]
struct Events(Vec<String>);

impl Observer for Events {
    fn on_log(&mut self, row: &LogRow) -> Result<(), ObserverError> {
        self.0.push(format!("log {}", row.step));
        Ok(())
    }
    fn on_evaluation(&mut self, p: &Progress) -> Result<(), ObserverError> {
        self.0.push(format!("evaluation {}", p.step));
        Ok(())
    }
    fn on_checkpoint(&mut self, event: &CheckpointEvent) -> Result<(), ObserverError> {
        if let CheckpointEvent::Saved { step, .. } = event {
            self.0.push(format!("checkpoint {step}"));
        }
        Ok(())
    }
}

fn scene(dir: &Path) -> std::path::PathBuf {
    let path = dir.join("scene");
    let config = nerf_scene::SceneConfig {
        width: 12,
        height: 12,
        train_views: 8,
        test_views: 2,
        ..Default::default()
    };
    nerf_scene::write_blender(&config, &path).unwrap();
    path
}

fn request(data: &Path, steps: u64) -> TrainRequest {
    TrainRequest {
        data: data.to_path_buf(),
        preset: Preset::Fast,
        sets: [
            "rays_per_step=128",
            "lanes=2",
            "log_every=2",
            "eval_every=6",
            "eval_views=1",
            "checkpoint_every=4",
        ]
        .map(String::from)
        .to_vec(),
        flags: ScheduleFlags {
            steps: Some(steps),
            ..Default::default()
        },
        ..Default::default()
    }
}

#[test]
fn a_run_resumed_from_its_folder_repeats_the_uninterrupted_one() {
    let tmp = tempfile::tempdir().unwrap();
    let data = scene(tmp.path());

    let straight = RunDir::create(tmp.path().join("straight")).unwrap();
    let mut t = request(&data, 12).start(&straight, None).unwrap();
    let mut log = straight.log(t.state()).unwrap();
    let mut events = Events::default();
    t.run(Budget::of(t.config()), &mut (&mut log, &mut events))
        .unwrap();
    let straight_rows = log.rows().to_vec();
    assert_eq!(
        events.0,
        [
            "log 1",
            "log 2",
            "log 4",
            "checkpoint 4",
            "log 6",
            "evaluation 6",
            "log 8",
            "checkpoint 8",
            "log 10",
            "log 12",
            "evaluation 12",
            "checkpoint 12",
        ],
        "the events in order: a step's log row, then its evaluation or checkpoint; the last \
         step's checkpoint once"
    );

    // Stopped after 5 steps of the same budget, resumed from the folder alone.
    let split = RunDir::create(tmp.path().join("split")).unwrap();
    let mut t = request(&data, 12).start(&split, None).unwrap();
    let mut log = split.log(t.state()).unwrap();
    let mut stop = StopAt { at: 5, done: 0 };
    let summary = t
        .run(Budget::of(t.config()), &mut (&mut log, &mut stop))
        .unwrap();
    assert!(summary.interrupted && summary.steps == 5, "{summary:?}");
    drop(t);
    let more = TrainRequest {
        sets: vec![],
        ..request(&data, 12)
    };
    let mut t = more.resume(&split, None).unwrap();
    assert_eq!(t.state().step, 5, "the checkpoint of the stop");
    let mut log = split.log(t.state()).unwrap();
    t.run(Budget::of(t.config()), &mut log).unwrap();
    // The log as written: every row of the uninterrupted run (the rows before the stop
    // come back from the file, at its precision).
    let csv = |rows: &[LogRow]| -> Vec<String> {
        rows.iter()
            .map(|r| {
                let line = r.to_csv();
                let mut fields: Vec<&str> = line.split(',').collect();
                fields.remove(1); // seconds
                fields.join(",")
            })
            .collect()
    };
    assert_eq!(csv(log.rows()), csv(&straight_rows));
    assert_eq!(
        nerf_train::read_log(&split.log_file()).len(),
        straight_rows.len()
    );
}
