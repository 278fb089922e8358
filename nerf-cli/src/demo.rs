//! `nerf demo`: the built-in procedural scene, trained, evaluated and rendered as an orbit,
//! with no download.

use std::path::PathBuf;
use std::time::Instant;

use anyhow::Result;
use nerf_pose::nalgebra::Vector3;

use crate::train::TrainArgs;
use crate::views::{EvalArgs, Frames, RenderArgs};

#[derive(Debug, clap::Args)]
pub struct DemoArgs {
    /// Where to put the scene and the run.
    #[arg(long, default_value = "nerf-demo")]
    pub out: PathBuf,
    /// Training budget in minutes (steps only; loading, evaluation and the orbit come on top,
    /// about 30 s on 2 cores).
    #[arg(long, default_value_t = 2.0)]
    pub minutes: f64,
    /// Image side in pixels.
    #[arg(long, default_value_t = 64)]
    pub size: u32,
    /// Training preset.
    #[arg(long, value_enum, default_value_t = nerf_train::Preset::Fast)]
    pub preset: nerf_train::Preset,
    /// Extra settings, key=value, over the preset.
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub set: Vec<String>,
    /// Seed.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
}

pub fn run(args: &DemoArgs) -> Result<()> {
    let start = Instant::now();
    let scene_dir = args.out.join("scene");
    let run_dir = args.out.join("run");
    let scene = nerf_scene::SceneConfig {
        width: args.size,
        height: args.size,
        ..nerf_scene::SceneConfig::default()
    };
    nerf_scene::write_blender(&scene, &scene_dir)?;
    eprintln!(
        "demo scene: a striped sphere, a checkered box and a ringed cylinder, ray-traced exactly; {} training and {} held-out views of {}x{} in {}",
        scene.train_views,
        scene.test_views,
        scene.width,
        scene.height,
        scene_dir.display()
    );
    crate::train::run(&TrainArgs {
        data: scene_dir.clone(),
        out: run_dir.clone(),
        preset: args.preset,
        config: None,
        set: args.set.clone(),
        downscale: None,
        steps: None,
        minutes: Some(args.minutes),
        seed: Some(args.seed),
        resume: false,
    })?;
    crate::views::eval(&EvalArgs {
        run: run_dir.clone(),
        data: None,
        split: "test".into(),
        limit: None,
        downscale: None,
        out: None,
        dense: false,
    })?;
    let gif = run_dir.join("orbit.gif");
    crate::views::render(&RenderArgs {
        run: run_dir.clone(),
        data: None,
        split: "test".into(),
        views: 1,
        orbit: true,
        frames: Frames {
            start: 0,
            end: 40,
            total: Some(40),
        },
        total: 40,
        elevation: -30.0,
        radius: None,
        target: Vector3::zeros(),
        up: Vector3::z(),
        pose: None,
        depth: true,
        downscale: None,
        out: gif.clone(),
    })?;
    println!(
        "demo done in {:.0} s: {} (PSNR, SSIM), {} (loss and PSNR curves), {} (orbit; frames and depth maps in {}), run folder {}",
        start.elapsed().as_secs_f64(),
        run_dir.join("eval/metrics.json").display(),
        run_dir.join("curve.png").display(),
        gif.display(),
        run_dir.join("orbit_frames").display(),
        run_dir.display()
    );
    Ok(())
}
