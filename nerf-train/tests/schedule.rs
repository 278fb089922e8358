//! The learning rate decays over the run's budget when `lr_decay_steps = 0`: from
//! `learning_rate` at the first step to `lr_decay_rate` times it at the end, following the
//! budget given to `Trainer::run` (not the preset's `minutes`). The `fast` preset's cooldown
//! takes the last quarter of the budget a further tenfold down, and a run resumed inside it
//! with the same budget repeats the uninterrupted run.
#![allow(clippy::unwrap_used)]

use nerf_train::{Budget, LogRow, Observer, ObserverError, Preset, TrainConfig, Trainer};

#[derive(Default)]
struct Rates(Vec<(u64, f64)>);

impl Observer for Rates {
    fn on_log(&mut self, row: &LogRow) -> Result<(), ObserverError> {
        self.0.push((row.step, row.learning_rate));
        Ok(())
    }
}

fn config(decay_steps: f64) -> TrainConfig {
    Preset::Fast
        .config()
        .set("rays_per_step=64")
        .unwrap()
        .set("lanes=1")
        .unwrap()
        .set("log_every=1")
        .unwrap()
        .set("eval_every=0")
        .unwrap()
        .set("lr_decay_rate=0.1")
        .unwrap()
        .set(&format!("lr_decay_steps={decay_steps}"))
        .unwrap()
        // The decay alone; the preset's cooldown has its own tests below.
        .set("cooldown=0")
        .unwrap()
}

fn scene() -> nerf_scene::SceneConfig {
    nerf_scene::SceneConfig {
        width: 8,
        height: 8,
        train_views: 4,
        test_views: 1,
        supersample: 1,
        ..Default::default()
    }
}

fn rates(config: TrainConfig, budget: Budget) -> Vec<(u64, f64)> {
    let mut trainer = Trainer::new(config, nerf_scene::dataset(&scene()), "procedural").unwrap();
    let mut rates = Rates::default();
    trainer.run(budget, &mut rates).unwrap();
    rates.0
}

fn steps(n: u64) -> Budget {
    Budget {
        steps: n,
        seconds: 0.0,
    }
}

#[test]
fn the_rate_reaches_the_decay_rate_at_the_end_of_a_step_budget() {
    let lr = Preset::Fast.config().optimizer.learning_rate;
    for n in [10, 20] {
        let got = rates(config(0.0), steps(n));
        assert_eq!(got.len(), n as usize, "one row per step");
        for &(step, rate) in &got {
            // The rate of the step that led to `step`: (step - 1) of n spent.
            let want = lr * 0.1_f64.powf((step - 1) as f64 / n as f64);
            approx::assert_relative_eq!(rate, want, max_relative = 1e-6);
        }
        let last = got.last().unwrap().1;
        assert!(
            last < 0.13 * lr && last > 0.1 * lr,
            "{n} steps end at {last}"
        );
    }
}

#[test]
fn a_step_count_for_the_decay_ignores_the_budget() {
    let lr = Preset::Fast.config().optimizer.learning_rate;
    for n in [10, 20] {
        let got = rates(config(100.0), steps(n));
        let (step, rate) = got[9];
        approx::assert_relative_eq!(rate, lr * 0.1_f64.powf((step - 1) as f64 / 100.0));
    }
}

#[test]
fn a_time_budget_decays_with_the_seconds_spent() {
    let lr = Preset::Fast.config().optimizer.learning_rate;
    let got = rates(
        config(0.0),
        Budget {
            steps: 0,
            seconds: 2.0,
        },
    );
    assert!(got.len() >= 2, "{got:?}");
    assert!(
        got.windows(2).all(|w| w[1].1 <= w[0].1),
        "not decreasing: {got:?}"
    );
    let last = got.last().unwrap().1;
    assert!((0.1 * lr..lr).contains(&last), "{last}");
}

#[test]
fn a_negative_or_infinite_decay_is_refused() {
    for bad in ["lr_decay_steps=-1", "lr_decay_rate=0", "lr_decay_steps=inf"] {
        let e = Preset::Fast.config().set(bad).unwrap_err().to_string();
        assert!(e.contains("lr_decay"), "{bad}: {e}");
    }
}

#[test]
fn the_fast_preset_cools_down_over_the_last_quarter() {
    let fast = Preset::Fast.config().optimizer;
    assert_eq!(fast.cooldown, 0.25);
    let lr = fast.learning_rate;
    // The helper's config pins the cooldown to 0; this takes the preset's back.
    let cooled = config(100.0).set(&format!("cooldown={}", fast.cooldown));
    let got = rates(cooled.unwrap(), steps(20));
    assert_eq!(got.len(), 20);
    for &(step, rate) in &got {
        let spent = (step - 1) as f64 / 20.0;
        let decay = lr * 0.1_f64.powf((step - 1) as f64 / 100.0);
        // Untouched up to 3/4 of the budget, then down to a tenth at its end.
        let cool = 0.1_f64.powf(((spent - 0.75) / 0.25).max(0.0));
        approx::assert_relative_eq!(rate, decay * cool, max_relative = 1e-9);
    }
    let (last, before) = (got[19].1, got[15].1);
    assert!(last < 0.2 * before, "{before} -> {last}");
}

/// The cooldown follows the run's budget, and a checkpoint keeps it: stopped inside the
/// cooldown and resumed with the same budget, a run takes the uninterrupted run's rates and
/// ends with its parameters.
#[test]
fn a_run_resumed_inside_its_cooldown_repeats_the_uninterrupted_one() {
    let c = config(100.0)
        .set("cooldown=0.5")
        .unwrap()
        .set("steps=8")
        .unwrap();
    let data = nerf_scene::dataset(&scene());
    let mut straight = Trainer::new(c.clone(), data.clone(), "procedural").unwrap();
    let mut all = Rates::default();
    straight.run(steps(8), &mut all).unwrap();
    // Six steps of the same 8-step budget (two into the cooldown), saved, resumed.
    let mut first = Trainer::new(c, data.clone(), "procedural").unwrap();
    for _ in 0..6 {
        first.step().unwrap();
    }
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("checkpoint.npz");
    first.save(&path).unwrap();
    let saved = nerf_model::Model::load_checkpoint(&path).unwrap();
    let mut resumed = Trainer::resume(saved, data).unwrap();
    let mut rest = Rates::default();
    resumed.run(steps(8), &mut rest).unwrap();
    assert_eq!(rest.0, all.0[6..], "the rates of steps 7 and 8");
    assert!(rest.0[1].1 < 0.8 * all.0[3].1, "no cooldown: {:?}", all.0);
    assert_eq!(
        resumed.model().coarse().params(),
        straight.model().coarse().params()
    );
}

/// With a time budget the cooldown's steps are fixed when the run first reaches it
/// (`CooldownPlan`) and kept in the checkpoint: saved inside its cooldown and resumed with
/// the same budget, a run takes the rates of the run that went on, step for step, and ends
/// with its parameters, however long its steps took.
#[test]
fn a_time_budget_fixes_its_cooldown_in_steps_and_a_resume_repeats_it() {
    let c = config(100.0)
        .set("cooldown=0.5")
        .unwrap()
        .set("steps=0")
        .unwrap()
        // Half a second: the cooldown starts after a quarter of a second of steps.
        .set(&format!("minutes={}", 0.5 / 60.0))
        .unwrap();
    let data = nerf_scene::dataset(&scene());
    let mut straight = Trainer::new(c, data.clone(), "procedural").unwrap();
    let mut before = Vec::new();
    while straight.state().cooldown.is_none() {
        before.push(straight.step().unwrap().learning_rate);
        assert!(before.len() < 1_000_000, "no cooldown planned");
    }
    let plan = straight.state().cooldown.unwrap();
    assert_eq!(plan.budget.seconds, 0.5);
    assert!(plan.start >= 1 && plan.end > plan.start, "{plan:?}");
    // Up to the plan's first step the rate is the decay's alone.
    assert_eq!(plan.start, before.len() as u64 - 1);
    let decay = |step: u64| 1e-2 * 0.1_f64.powf(step as f64 / 100.0);
    for (i, &rate) in before.iter().enumerate() {
        approx::assert_relative_eq!(rate, decay(i as u64), max_relative = 1e-9);
    }
    for _ in 0..3 {
        straight.step().unwrap();
    }
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("checkpoint.npz");
    straight.save(&path).unwrap();
    let went_on: Vec<f64> = (0..5)
        .map(|_| straight.step().unwrap().learning_rate)
        .collect();
    let saved = nerf_model::Model::load_checkpoint(&path).unwrap();
    let mut resumed = Trainer::resume(saved, data).unwrap();
    assert_eq!(resumed.state().cooldown, Some(plan));
    let again: Vec<f64> = (0..5)
        .map(|_| resumed.step().unwrap().learning_rate)
        .collect();
    assert_eq!(again, went_on);
    // Inside the cooldown: below the decay's rate, by the plan's factor (the plan's first
    // step, three more, then these).
    let step = plan.start + 4;
    approx::assert_relative_eq!(
        went_on[0],
        decay(step) * plan.factor(step),
        max_relative = 1e-9
    );
    assert!(plan.factor(step + 1) < 1.0);
    assert_eq!(
        resumed.model().coarse().params(),
        straight.model().coarse().params()
    );
}

#[test]
fn large_views_are_scored_on_a_pixel_grid_and_less_often() {
    let data = |size: u32| {
        nerf_scene::dataset(&nerf_scene::SceneConfig {
            width: size,
            height: size,
            train_views: 2,
            test_views: 1,
            supersample: 1,
            ..Default::default()
        })
    };
    let fast = Preset::Fast.config().set("rays_per_step=256").unwrap();
    // Small views: every pixel, the preset's cadence.
    let small = Trainer::new(fast.clone(), data(32), "procedural").unwrap();
    let plan = small.eval_plan();
    assert_eq!((plan.stride, plan.every), (1, 100));
    // 300x300: every other pixel (150x150); 22500 rays take about 29 steps' time at 256
    // rays a step, so evaluations come every 300 steps (a multiple of the preset's 100, at
    // least ten times 29).
    let large = Trainer::new(fast.clone(), data(300), "procedural").unwrap();
    let plan = large.eval_plan();
    assert_eq!((plan.stride, plan.pixels, plan.every), (2, 150 * 150, 300));
    // The grid's PSNR estimates the full view's.
    let (grid, full) = (
        large.heldout_psnr_on(plan.stride).unwrap(),
        large.heldout_psnr().unwrap(),
    );
    assert!((grid - full).abs() < 0.5, "grid {grid} dB, full {full} dB");
    // No evaluations stay none.
    let none = Trainer::new(fast.set("eval_every=0").unwrap(), data(300), "procedural").unwrap();
    assert_eq!(none.eval_plan().every, 0);
}
