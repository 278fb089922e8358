//! `nerf`: the command line tool of nerf-rs, the only crate that wires the library crates
//! together, prints, and reads the environment.
#![allow(clippy::print_stdout, clippy::print_stderr)]

mod bench;
mod check;
mod colmap2nerf;
mod demo;
mod explore;
mod export;
mod files;
mod poses;
mod process;
mod progress;
mod runs;
mod train;
mod view;
mod views;

use anyhow::Result;
use clap::{Parser, Subcommand};

/// Neural Radiance Fields on a plain CPU: import camera poses, train, evaluate, render.
#[derive(Debug, Parser)]
#[command(name = "nerf", version = env!("NERF_VERSION"), about, long_about = None)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// The built-in demo: a procedural scene, trained, evaluated and rendered (no download).
    Demo(demo::DemoArgs),
    /// Print the build and the compute backend this machine runs (matrix kernels, threads).
    Info,
    /// Make a capture from photos or videos with COLMAP (images/, sparse/0/), then check it.
    Process(process::ProcessArgs),
    /// Convert a COLMAP model into a NeRF dataset (transforms.json).
    Colmap2nerf(colmap2nerf::Args),
    /// Turn the original NeRF's trained weights into a run folder.
    ImportWeights(views::ImportArgs),
    /// Train a NeRF on a dataset (any supported format).
    Train(train::TrainArgs),
    /// Measure the speed/accuracy trade: presets x time budgets (bench.csv, bench.md, bench.png).
    Bench(bench::BenchArgs),
    /// A trained run in the browser: orbit, pan, zoom, fly; its cameras and photos; camera paths.
    View(view::ViewArgs),
    /// Fly through a trained scene (a window with WASD keys, or headless with --keys).
    Explore(explore::ExploreArgs),
    /// Draw a dataset's cameras in 3-D (PNG or SVG).
    Poses(poses::PosesArgs),
    /// Write the built-in procedural scene as a Blender scene folder.
    Scene(SceneArgs),
    /// Render a dataset's views, a 360-degree orbit (GIF) or one pose, with depth maps.
    Render(views::RenderArgs),
    /// Render the held-out views: PSNR and SSIM in RUN/eval/metrics.json, side-by-side images.
    Eval(views::EvalArgs),
    /// PSNR, SSIM and MSE of two images, as JSON.
    Metrics(views::MetricsArgs),
    /// Say what is wrong with a capture before training it (check.json, check.png).
    Check(check::CheckArgs),
    /// A mesh of the trained surface (PLY or OBJ, coloured), in the dataset's frame.
    Mesh(export::MeshArgs),
    /// A coloured point cloud (PLY) from the rendered depth of a split's views.
    Points(export::PointsArgs),
}

fn main() -> std::process::ExitCode {
    let cli = Cli::parse();
    // Library crates log through the `log` facade; RUST_LOG picks the level (info by default).
    env_logger::Builder::from_env(env_logger::Env::default().default_filter_or("info"))
        .format_target(false)
        .init();
    nerf_plot::prefer_font(std::env::var_os("NERF_FONT").map(std::path::PathBuf::from));
    let result = match cli.command {
        Command::Demo(args) => demo::run(&args),
        Command::Info => info(),
        Command::Process(args) => process::run(&args),
        Command::Colmap2nerf(args) => colmap2nerf::run(&args),
        Command::ImportWeights(args) => views::import_weights(&args),
        Command::Train(args) => train::run(&args),
        Command::Scene(args) => scene(&args),
        Command::Poses(args) => poses::run(&args),
        Command::Bench(args) => bench::run(&args),
        Command::View(args) => view::run(&args),
        Command::Explore(args) => explore::run(&args),
        Command::Render(args) => views::render(&args),
        Command::Eval(args) => views::eval(&args),
        Command::Metrics(args) => views::metrics(&args),
        Command::Check(args) => check::run(&args),
        Command::Mesh(args) => export::mesh(&args),
        Command::Points(args) => export::points(&args),
    };
    match result {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {}", error_chain(&e));
            std::process::ExitCode::FAILURE
        }
    }
}

/// The error and its causes, each cause shown once: library errors already include their
/// cause in their message.
fn error_chain(e: &anyhow::Error) -> String {
    let mut out = String::new();
    for cause in e.chain() {
        let text = cause.to_string();
        if !out.contains(&text) {
            if !out.is_empty() {
                out.push_str(": ");
            }
            out.push_str(&text);
        }
    }
    out
}

fn info() -> Result<()> {
    println!("nerf {}", env!("CARGO_PKG_VERSION"));
    println!(
        "matrix products: gemm crate (pure Rust), {} kernels",
        nerf_mlp::gemm_kernel()
    );
    let threads = std::thread::available_parallelism().map_or(1, usize::from);
    println!("hardware threads: {threads}");
    Ok(())
}

#[derive(Debug, clap::Args)]
struct SceneArgs {
    /// The folder to write (transforms_train.json, transforms_test.json, train/, test/).
    #[arg(long)]
    out: std::path::PathBuf,
    /// Image width and height in pixels.
    #[arg(long, default_value_t = 64)]
    size: u32,
    /// Training views.
    #[arg(long, default_value_t = 60)]
    train_views: usize,
    /// Held-out views.
    #[arg(long, default_value_t = 10)]
    test_views: usize,
    /// Units: camera positions and near/far are multiplied by this (the images stay the
    /// same): the scene in other units, for testing scale invariance.
    #[arg(long, default_value_t = 1.0)]
    scale: f64,
    /// A fine texture on every surface and a textured ground, so that COLMAP finds features
    /// (for testing `nerf process`; the plain scene is the demo's).
    #[arg(long)]
    textured: bool,
    /// Training views along one smooth orbit, in order, as a video's frames.
    #[arg(long)]
    orbit: bool,
}

fn scene(args: &SceneArgs) -> Result<()> {
    if !(args.scale.is_finite() && args.scale > 0.0) {
        anyhow::bail!("--scale {}: need a positive number", args.scale);
    }
    let config = nerf_scene::SceneConfig {
        width: args.size,
        height: args.size,
        train_views: args.train_views,
        test_views: args.test_views,
        scale: args.scale,
        textured: args.textured,
        orbit: args.orbit,
        ..nerf_scene::SceneConfig::default()
    };
    nerf_scene::write_blender(&config, &args.out)?;
    println!(
        "wrote the procedural scene to {} ({} + {} views of {}x{})",
        args.out.display(),
        args.train_views,
        args.test_views,
        args.size,
        args.size
    );
    Ok(())
}
