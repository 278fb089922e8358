//! A run that diverges before its first checkpoint starts again from the next seed, up to
//! `max_restarts` times; one that diverges after a checkpoint stops with the checkpoint kept.
#![allow(clippy::unwrap_used)]

use nerf_train::{
    Budget, Observer, ObserverError, Preset, Restart, RestartCause, TrainConfig, TrainError,
    Trainer,
};

#[derive(Default)]
struct Restarts(Vec<Restart>);

impl Observer for Restarts {
    fn on_restart(&mut self, restart: &Restart) -> Result<(), ObserverError> {
        self.0.push(restart.clone());
        Ok(())
    }
}

/// `fast` on a tiny procedural scene with a learning rate no seed survives.
fn blowing_up(extra: &[&str]) -> TrainConfig {
    let mut c = Preset::Fast.config();
    for s in [
        "rays_per_step=64",
        "lanes=1",
        "eval_every=0",
        "learning_rate=1e30",
        "max_restarts=2",
        "seed=7",
    ]
    .iter()
    .chain(extra)
    {
        c = c.set(s).unwrap();
    }
    c
}

fn trainer(config: TrainConfig) -> Trainer {
    let scene = nerf_scene::SceneConfig {
        width: 8,
        height: 8,
        train_views: 4,
        test_views: 1,
        supersample: 1,
        ..Default::default()
    };
    Trainer::new(config, nerf_scene::dataset(&scene), "procedural").unwrap()
}

const STEPS: Budget = Budget {
    steps: 200,
    seconds: 0.0,
};

#[test]
fn an_early_divergence_restarts_from_the_next_seed_until_none_are_left() {
    let mut seen = Restarts::default();
    let err = trainer(blowing_up(&[])).run(STEPS, &mut seen).unwrap_err();
    let TrainError::Diverged { step, restart, .. } = err else {
        panic!("{err}");
    };
    assert_eq!(restart, 2, "the third start's divergence is final");
    assert!(step < 200, "caught at step {step}");
    assert_eq!(seen.0.len(), 2, "{:?}", seen.0);
    for (r, want_seed) in seen.0.iter().zip([8, 9]) {
        assert_eq!(r.next_seed, want_seed, "{r:?}");
        assert!(r.step >= 1 && r.step < 200, "{r:?}");
        let RestartCause::Diverged { cause } = &r.cause else {
            panic!("{r:?}");
        };
        assert!(!cause.is_empty(), "{r:?}");
    }
}

/// Trains `trainer` until it fails: the divergence must be final at once (restart 0, none
/// seen by the observer).
fn stops_without_restarting(mut trainer: Trainer) {
    let mut seen = Restarts::default();
    let err = trainer.run(STEPS, &mut seen).unwrap_err();
    assert!(
        matches!(err, TrainError::Diverged { restart: 0, .. }),
        "{err}"
    );
    assert!(seen.0.is_empty(), "{:?}", seen.0);
}

#[test]
fn no_restart_when_none_are_allowed() {
    stops_without_restarting(trainer(blowing_up(&["max_restarts=0"])));
}

/// After a checkpoint the run stops: a restart would throw away what it had trained.
#[test]
fn a_divergence_after_a_checkpoint_stops_the_run() {
    let tmp = tempfile::tempdir().unwrap();
    let path = tmp.path().join("checkpoint.npz");
    stops_without_restarting(trainer(blowing_up(&["checkpoint_every=1"])).with_checkpoint(&path));
    assert!(path.is_file());
}
