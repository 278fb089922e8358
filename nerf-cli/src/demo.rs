//! `nerf demo`: the built-in procedural scene, trained, evaluated and rendered as an orbit,
//! with no download.

use std::path::PathBuf;
use std::time::Instant;

use anyhow::Result;

use crate::train::TrainArgs;
use crate::views::{EvalArgs, RenderArgs};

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
    let (scene_s, run_s) = (
        scene_dir.display().to_string(),
        run_dir.display().to_string(),
    );
    let mut train = vec![
        "--data",
        &scene_s,
        "--out",
        &run_s,
        "--preset",
        args.preset.name(),
    ];
    let (minutes, seed) = (args.minutes.to_string(), args.seed.to_string());
    train.extend(["--minutes", &minutes, "--seed", &seed]);
    for s in &args.set {
        train.extend(["--set", s]);
    }
    crate::train::run(&parse::<TrainArgs>(&train)?)?;
    crate::views::eval(&parse::<EvalArgs>(&["--run", &run_s])?)?;
    let gif = run_dir.join("orbit.gif");
    let gif_s = gif.display().to_string();
    crate::views::render(&parse::<RenderArgs>(&[
        "--run", &run_s, "--orbit", "--depth", "--out", &gif_s,
    ])?)?;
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

/// A subcommand's arguments parsed as the command line would, so that the demo runs with the
/// commands' own defaults.
fn parse<T: clap::Args>(argv: &[&str]) -> Result<T> {
    #[derive(clap::Parser)]
    struct With<T: clap::Args> {
        #[command(flatten)]
        inner: T,
    }
    let argv = std::iter::once("nerf").chain(argv.iter().copied());
    Ok(<With<T> as clap::Parser>::try_parse_from(argv)?.inner)
}
