//! `nerf bench`: the speed/accuracy trade. Trains each preset (or each value of a swept
//! setting) for each wall-clock budget with a fixed seed, evaluates the same held-out views,
//! and writes bench.csv, bench.md and bench.png. Every run is a child `nerf train` / `nerf
//! eval` process, so that its peak memory is its own.

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};

use anyhow::{Context, Result};
use nerf_train::{BenchBudget, BenchRow};

#[derive(Debug, clap::Args)]
pub struct BenchArgs {
    /// The dataset.
    #[arg(long, required_unless_present = "merge")]
    data: Option<PathBuf>,
    /// Presets, comma-separated.
    #[arg(
        long,
        value_enum,
        default_value = "tiny,fast,paper",
        value_delimiter = ','
    )]
    presets: Vec<nerf_train::Preset>,
    /// Training budgets in minutes, comma-separated.
    #[arg(long, default_value = "1,2,5,10", value_delimiter = ',')]
    minutes: Vec<f64>,
    /// Training budgets in steps instead, comma-separated: what each variant buys at equal
    /// work (for sweeps); the table's minutes are then the training minutes each run took.
    #[arg(long, value_delimiter = ',', conflicts_with = "minutes")]
    steps: Vec<u64>,
    /// Downscale factor.
    #[arg(long, default_value_t = 8)]
    downscale: u32,
    /// Held-out views evaluated (the first K of the test split).
    #[arg(long, default_value_t = 25)]
    eval_views: usize,
    /// Seed of every run.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Sweep one setting of the first preset instead: `field=v1,v2,...` (e.g.
    /// `coarse_samples=32,64,128`, `width=64,128,256`, `depth=1,2,4`).
    #[arg(long)]
    sweep: Option<String>,
    /// Extra settings for every run, key=value.
    #[arg(long = "set", value_name = "KEY=VALUE")]
    set: Vec<String>,
    /// Output folder (runs, bench.csv, bench.md, bench.png).
    #[arg(long, default_value = "bench")]
    out: PathBuf,
    /// Train nothing: merge the tables of benches run apart into one bench.csv, bench.md
    /// and bench.png in --out. Each `SUFFIX=PATH` is a bench.csv whose labels get ` SUFFIX`
    /// (`--merge 100x100=b8/bench.csv --merge 200x200=b4/bench.csv`); repeatable.
    #[arg(long, value_name = "SUFFIX=PATH", conflicts_with_all = ["data", "sweep"])]
    merge: Vec<String>,
}

/// Runs `nerf ARGS` as a child: its stdout and peak memory in MiB.
fn child<S: AsRef<std::ffi::OsStr>>(args: &[S]) -> Result<(String, f64)> {
    let mut command =
        Command::new(std::env::current_exe().context("cannot find the nerf executable")?);
    command.args(args).stderr(Stdio::inherit());
    Ok(nerf_train::run_measuring_memory(command)?)
}

pub fn run(args: &BenchArgs) -> Result<()> {
    let Some(data) = &args.data else {
        return merge(args);
    };
    crate::files::create_dir(&args.out)?;
    let mut caption = format!(
        "Held-out PSNR/SSIM on the first {} test views of `{}` at downscale {}, seed {}.",
        args.eval_views,
        data.display(),
        args.downscale,
        args.seed
    );
    if !args.steps.is_empty() {
        caption.push_str(" Equal steps: minutes are the training minutes each run took.");
    }
    let budgets: Vec<BenchBudget> = if args.steps.is_empty() {
        args.minutes
            .iter()
            .map(|&m| BenchBudget::Minutes(m))
            .collect()
    } else {
        args.steps.iter().map(|&s| BenchBudget::Steps(s)).collect()
    };
    let mut rows = Vec::new();
    for v in nerf_train::bench_variants(&args.presets, args.sweep.as_deref(), &args.set)? {
        for &budget in &budgets {
            let name = format!(
                "{}_{}",
                v.label.replace([' ', '=', '/'], "_"),
                budget.name()
            );
            let run = args.out.join(&name);
            eprintln!("bench: {} for {budget} -> {}", v.label, run.display());
            let out = run.display().to_string();
            let train = v.train_args(data, &run, budget, args.downscale, args.seed);
            let (_, peak_train) = child(&train)?;
            let limit = args.eval_views.to_string();
            let (_, peak_eval) = child(&["eval", "--run", &out, "--limit", &limit])?;
            // The children's structured summaries, not their printed lines.
            let row = BenchRow::read(&v.label, budget, &run, peak_train.max(peak_eval))?;
            eprintln!(
                "bench: {} {budget}: {} steps in {} min, {:.2} dB, SSIM {:.3}",
                row.label, row.steps, row.minutes, row.psnr, row.ssim
            );
            rows.push(row);
            let md = nerf_train::bench_markdown(&caption, &rows);
            write_outputs(&args.out, &rows, &md)?;
        }
    }
    print_written(&args.out);
    Ok(())
}

fn print_written(dir: &Path) {
    println!(
        "wrote {}, {} and {}",
        dir.join("bench.csv").display(),
        dir.join("bench.md").display(),
        dir.join("bench.png").display()
    );
}

/// `--merge`: the rows of several bench.csv files, each label with its suffix, as one table.
fn merge(args: &BenchArgs) -> Result<()> {
    let mut rows = Vec::new();
    let mut sources = Vec::new();
    for entry in &args.merge {
        let (suffix, path) = entry
            .split_once('=')
            .with_context(|| format!("--merge {entry:?}: expected SUFFIX=PATH"))?;
        let text = std::fs::read_to_string(path)
            .with_context(|| format!("--merge {entry:?}: cannot read {path}"))?;
        rows.extend(nerf_train::read_bench_csv(&text, path, suffix.trim())?);
        sources.push(format!("`{path}` as {:?}", suffix.trim()));
    }
    let caption = format!(
        "Merged by `nerf bench --merge` from {}.",
        sources.join(", ")
    );
    crate::files::create_dir(&args.out)?;
    let md = nerf_train::bench_markdown_as_read(&caption, &rows);
    write_outputs(&args.out, &rows, &md)?;
    print_written(&args.out);
    Ok(())
}

/// bench.csv, the Markdown `md` as bench.md, and bench.png.
fn write_outputs(dir: &Path, rows: &[BenchRow], md: &str) -> Result<()> {
    crate::files::write_atomically(
        &dir.join("bench.csv"),
        nerf_train::bench_csv(rows).as_bytes(),
    )?;
    crate::files::write_atomically(&dir.join("bench.md"), md.as_bytes())?;
    Ok(nerf_plot::bench_plot(&dir.join("bench.png"), rows)?)
}
