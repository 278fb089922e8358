//! `nerf`: the command line tool of nerf-rs, the only crate that wires the library crates
//! together, prints, and reads the environment.
#![allow(clippy::print_stdout, clippy::print_stderr)]

use anyhow::Result;
use clap::{Parser, Subcommand};

/// Neural Radiance Fields on a plain CPU: import camera poses, train, evaluate, render.
#[derive(Debug, Parser)]
#[command(name = "nerf", version, about, long_about = None)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Print the build and the compute backend this machine runs (matrix kernels, threads).
    Info,
}

fn main() -> Result<()> {
    let cli = Cli::parse();
    match cli.command {
        Command::Info => info(),
    }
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
