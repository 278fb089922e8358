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
    /// Print the shell completion script for bash, zsh, fish, elvish or PowerShell.
    Completions {
        /// The shell.
        #[arg(value_enum)]
        shell: clap_complete::Shell,
    },
    /// Write the manual pages (nerf.1 and one per command) into a folder.
    Manpages {
        /// The folder (made if missing).
        #[arg(long)]
        out: std::path::PathBuf,
    },
    /// Print this command line reference as Markdown (docs/cli.md).
    #[command(hide = true)]
    Reference,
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
        Command::Completions { shell } => {
            let mut cmd = <Cli as clap::CommandFactory>::command();
            clap_complete::generate(shell, &mut cmd, "nerf", &mut std::io::stdout());
            Ok(())
        }
        Command::Manpages { out } => manpages(&out),
        Command::Reference => {
            print!("{}", reference());
            Ok(())
        }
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

/// The command line reference in Markdown: every command and option, from clap.
fn reference() -> String {
    let options = clap_markdown::MarkdownOptions::new()
        .title("The nerf command line".into())
        .show_footer(false)
        .show_table_of_contents(true);
    clap_markdown::help_markdown_custom::<Cli>(&options)
}

/// Writes `nerf.1` and `nerf-COMMAND.1` for every command into `dir`.
fn manpages(dir: &std::path::Path) -> Result<()> {
    use anyhow::Context;
    std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
    let cmd = <Cli as clap::CommandFactory>::command();
    let mut pages = vec![("nerf".to_string(), cmd.clone())];
    for sub in cmd.get_subcommands().filter(|c| !c.is_hide_set()) {
        let name = format!("nerf-{}", sub.get_name());
        let page = sub
            .clone()
            .display_name(name.clone())
            .bin_name(format!("nerf {}", sub.get_name()));
        pages.push((name, page));
    }
    for (name, page) in pages {
        let mut bytes = Vec::new();
        clap_mangen::Man::new(page)
            .title(name.to_uppercase())
            .render(&mut bytes)?;
        let path = dir.join(format!("{name}.1"));
        nerf_fs::write_bytes(&path, &bytes)
            .with_context(|| format!("cannot write {}", path.display()))?;
    }
    println!("wrote the manual pages into {}", dir.display());
    Ok(())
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

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;

    fn root() -> std::path::PathBuf {
        std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
    }

    #[test]
    fn docs_cli_md_is_the_binarys_own_reference() {
        let path = root().join("docs/cli.md");
        let file = std::fs::read_to_string(&path).unwrap_or_default();
        assert!(
            file == reference(),
            "{} differs from the command line: regenerate it with `cargo run -p nerf-cli -- reference > docs/cli.md`",
            path.display()
        );
    }

    /// The `nerf ...` command lines in the Markdown text's code blocks.
    fn commands(text: &str) -> Vec<String> {
        let (mut out, mut inside, mut pending) = (Vec::new(), false, String::new());
        for line in text.lines() {
            if line.trim_start().starts_with("```") {
                inside = !inside;
                continue;
            }
            if !inside {
                continue;
            }
            let line = line.trim().trim_start_matches("$ ");
            let line = if pending.is_empty() {
                line
            } else {
                line.trim()
            };
            if pending.is_empty() && !line.starts_with("nerf ") {
                continue;
            }
            // A comment after the command ends it.
            let line = match line.find(" #") {
                Some(i) => &line[..i],
                None => line,
            };
            match line.strip_suffix('\\') {
                Some(head) => {
                    pending.push_str(head);
                    pending.push(' ');
                }
                None => {
                    pending.push_str(line);
                    out.push(std::mem::take(&mut pending));
                }
            }
        }
        out
    }

    #[test]
    fn every_command_in_the_readme_and_docs_parses() {
        let mut files = vec![root().join("README.md")];
        for entry in std::fs::read_dir(root().join("docs")).unwrap() {
            let path = entry.unwrap().path();
            if path.extension().is_some_and(|e| e == "md") && !path.ends_with("cli.md") {
                files.push(path);
            }
        }
        let mut bad = Vec::new();
        let mut seen = 0;
        for file in &files {
            let text = std::fs::read_to_string(file).unwrap();
            for command in commands(&text) {
                seen += 1;
                // Only what `nerf` reads: up to a pipe, a redirection or the next command.
                let words: Vec<&str> = command
                    .split_whitespace()
                    .take_while(|w| !matches!(*w, "|" | ">" | "2>&1" | "&&" | ";" | "&"))
                    .map(|w| w.trim_matches(|c| c == '"' || c == '\''))
                    .collect();
                if let Err(e) = Cli::try_parse_from(&words) {
                    use clap::error::ErrorKind::{DisplayHelp, DisplayVersion};
                    if !matches!(e.kind(), DisplayHelp | DisplayVersion) {
                        let why = e.to_string().lines().next().unwrap_or("").to_string();
                        bad.push(format!("{}: {command}\n    {why}", file.display()));
                    }
                }
            }
        }
        assert!(seen > 10, "only {seen} commands found");
        assert!(
            bad.is_empty(),
            "{} commands do not parse:\n{}",
            bad.len(),
            bad.join("\n")
        );
    }
}
