//! Trains the `fast` preset on the procedural scene for 60 seconds and prints the held-out
//! PSNR: `cargo run -p nerf-train --example train_demo --release`.
#![allow(clippy::print_stdout)]

use nerf_train::{Budget, Observer, Preset, Progress, Trainer, evaluate};

/// Prints a line at every held-out evaluation.
struct Print;

impl Observer for Print {
    fn on_evaluation(&mut self, p: &Progress) -> Result<(), nerf_train::ObserverError> {
        let psnr = p.heldout_psnr.unwrap_or(f64::NAN);
        println!(
            "step {} ({:.0} s): held-out PSNR {psnr:.2} dB",
            p.step, p.seconds
        );
        Ok(())
    }
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let scene = nerf_scene::SceneConfig::default(); // 60 + 10 views of 64x64
    let data = nerf_scene::dataset(&scene);
    let mut trainer = Trainer::new(Preset::Fast.config(), data, "procedural scene")?;
    let budget = Budget {
        steps: 0,
        seconds: 60.0,
    };
    let summary = trainer.run(budget, &mut Print)?;
    let test = trainer.split().test.clone();
    let report = evaluate(trainer.model(), trainer.data(), &test, 1)?;
    println!(
        "{} steps in {:.0} s: held-out PSNR {:.2} dB, SSIM {:.3} on {} views",
        summary.steps,
        summary.seconds,
        report.mean_psnr().unwrap_or(f64::NAN),
        report.mean_ssim().unwrap_or(f64::NAN),
        report.views.len()
    );
    Ok(())
}
