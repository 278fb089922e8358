//! A run folder made from Rust, the one `nerf train` makes: writes the procedural scene as a
//! Blender folder, trains it, stops half-way (as Ctrl-C does), resumes from the checkpoint to
//! the end of the budget and evaluates the held-out views into `RUN/eval/metrics.json`,
//! which `nerf eval --run RUN` reproduces.
//!
//! `cargo run --release -p nerf-train --example run_folder -- OUT [STEPS]` (OUT/scene is the
//! dataset, OUT/run the run folder; STEPS defaults to 200).
#![allow(clippy::print_stdout)]

use std::path::PathBuf;

use nerf_train::{
    Budget, EvalRequest, Observer, ObserverError, Preset, Progress, RunDir, ScheduleFlags, Trainer,
    evaluate_run,
};

/// Asks the run to stop once it has made `.0` steps (`.1`: the steps so far).
struct StopAt(u64, u64);

impl Observer for StopAt {
    fn on_step(&mut self, p: &Progress) -> Result<(), ObserverError> {
        self.1 = p.step;
        Ok(())
    }
    fn should_stop(&mut self) -> bool {
        self.1 >= self.0
    }
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let mut args = std::env::args().skip(1);
    let out = PathBuf::from(args.next().ok_or("usage: run_folder OUT [STEPS]")?);
    let steps: u64 = args.next().map_or(Ok(200), |s| s.parse())?;

    // The dataset: the procedural scene, written as a Blender folder (32x32 views).
    let scene_dir = out.join("scene");
    let scene = nerf_scene::SceneConfig {
        width: 32,
        height: 32,
        train_views: 30,
        test_views: 4,
        ..Default::default()
    };
    nerf_scene::write_blender(&scene, &scene_dir)?;
    let load = nerf_data::LoadOptions::default();

    // Train, stopping half-way as Ctrl-C stops `nerf train` (the checkpoint is saved).
    let dir = RunDir::create(out.join("run"))?;
    let mut config = Preset::Fast.config();
    let flags = ScheduleFlags {
        steps: Some(steps),
        ..Default::default()
    };
    let config = flags.apply(&mut config, false)?;
    let data = nerf_data::load(&scene_dir, &load)?;
    let mut trainer = Trainer::new(config, data, &scene_dir)?.with_checkpoint(dir.checkpoint());
    dir.write_config(trainer.config())?;
    let mut log = dir.log(trainer.state())?;
    let mut stop = StopAt(steps / 2, 0);
    let budget = Budget::of(trainer.config());
    let first = trainer.run(budget, &mut (&mut log, &mut stop))?;
    println!(
        "stopped at step {} in {}",
        first.steps,
        dir.root().display()
    );

    // Resume from the checkpoint alone, as `nerf train --resume` does.
    let (saved, state) = dir.to_resume()?;
    let data = nerf_data::load(&state.data, &load)?;
    let mut trainer = Trainer::resume_with(saved, state, data)?.with_checkpoint(dir.checkpoint());
    let mut log = dir.log(trainer.state())?;
    let summary = trainer.run(Budget::of(trainer.config()), &mut log)?;
    dir.write_record(&summary)?;
    println!(
        "resumed to step {}: held-out PSNR {:.2} dB; {} log rows",
        summary.steps,
        summary.heldout_psnr.unwrap_or(f64::NAN),
        log.rows().len()
    );

    // Evaluate the saved run as `nerf eval --run` does: its checkpoint, its dataset.
    let run = dir.trained()?;
    let data_path = run.data_path(None)?;
    let request = EvalRequest {
        downscale: run.downscale(None),
        ..EvalRequest::default()
    };
    let options = nerf_data::LoadOptions {
        downscale: request.downscale,
        background: run.model.config().background,
        cameras_only: true,
        ..Default::default()
    };
    let data = run.dataset(&data_path, &options)?;
    let evaluation = evaluate_run(&dir, &run, &data_path, &data, &request, |_, _, _| Ok(()))?;
    let path = dir.write_metrics(&dir.eval_dir(), &evaluation.to_json())?;
    println!(
        "{} held-out views: mean PSNR {:.2} dB, SSIM {:.4}; wrote {}",
        evaluation.report.views.len(),
        evaluation.report.mean_psnr().unwrap_or(f64::NAN),
        evaluation.report.mean_ssim().unwrap_or(f64::NAN),
        path.display()
    );
    Ok(())
}
