//! `nerf bench`: the speed/accuracy trade. Trains each preset (or each value of a swept
//! setting) for each wall-clock budget with a fixed seed, evaluates the same held-out views,
//! and writes bench.csv, bench.md and bench.png. Every run is a child `nerf train` / `nerf
//! eval` process, so that its peak memory is its own.

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::Duration;

use anyhow::{Context, Result, bail};
use plotters::prelude::*;

#[derive(Debug, clap::Args)]
pub struct BenchArgs {
    /// The dataset.
    #[arg(long)]
    data: PathBuf,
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
}

/// One configuration to benchmark.
struct Variant {
    label: String,
    preset: nerf_train::Preset,
    set: Vec<String>,
}

/// One measured row.
#[derive(Debug, Clone)]
struct Row {
    label: String,
    minutes: f64,
    steps: u64,
    samples_per_ray: f64,
    psnr: f64,
    ssim: f64,
    peak_rss_mib: f64,
    rays_per_s: f64,
    render_s: f64,
}

/// Runs `nerf ARGS` as a child, polling its peak resident memory (VmHWM).
fn child(args: &[String]) -> Result<(String, f64)> {
    let exe = std::env::current_exe().context("cannot find the nerf executable")?;
    let mut c = Command::new(exe)
        .args(args)
        .stdout(Stdio::piped())
        .stderr(Stdio::inherit())
        .spawn()
        .context("cannot start a child nerf")?;
    let status_path = format!("/proc/{}/status", c.id());
    let mut peak_kib = 0.0_f64;
    let mut stdout = c.stdout.take().context("child stdout")?;
    let reader = std::thread::spawn(move || {
        let mut s = String::new();
        let _ = std::io::Read::read_to_string(&mut stdout, &mut s);
        s
    });
    loop {
        if let Ok(text) = std::fs::read_to_string(&status_path)
            && let Some(line) = text.lines().find(|l| l.starts_with("VmHWM:"))
            && let Some(v) = line
                .split_whitespace()
                .nth(1)
                .and_then(|v| v.parse::<f64>().ok())
        {
            peak_kib = peak_kib.max(v);
        }
        if let Some(status) = c.try_wait()? {
            if !status.success() {
                bail!("`nerf {}` failed ({status})", args.join(" "));
            }
            break;
        }
        std::thread::sleep(Duration::from_millis(200));
    }
    let out = reader.join().unwrap_or_default();
    Ok((out, peak_kib / 1024.0))
}

fn variants(args: &BenchArgs) -> Result<Vec<Variant>> {
    match &args.sweep {
        None => Ok(args
            .presets
            .iter()
            .map(|p| Variant {
                label: p.to_string(),
                preset: *p,
                set: args.set.clone(),
            })
            .collect()),
        Some(s) => {
            let Some((field, values)) = s.split_once('=') else {
                bail!("--sweep {s:?}: expected field=v1,v2,...");
            };
            let preset = args.presets.first().context("--presets is empty")?;
            Ok(values
                .split(',')
                .map(|v| {
                    let mut set = args.set.clone();
                    set.push(format!("{field}={v}"));
                    Variant {
                        label: format!("{preset} {field}={v}"),
                        preset: *preset,
                        set,
                    }
                })
                .collect())
        }
    }
}

pub fn run(args: &BenchArgs) -> Result<()> {
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("{}: cannot create", args.out.display()))?;
    let mut rows = Vec::new();
    for v in variants(args)? {
        for &m in &args.minutes {
            let name = format!("{}_{m}min", v.label.replace([' ', '=', '/'], "_"));
            let run = args.out.join(&name);
            eprintln!("bench: {} for {m} min -> {}", v.label, run.display());
            let mut train: Vec<String> = [
                "train",
                "--data",
                &args.data.display().to_string(),
                "--out",
                &run.display().to_string(),
                "--preset",
                v.preset.name(),
                "--minutes",
                &m.to_string(),
                "--downscale",
                &args.downscale.to_string(),
                "--seed",
                &args.seed.to_string(),
            ]
            .iter()
            .map(|s| s.to_string())
            .collect();
            for s in &v.set {
                train.push("--set".into());
                train.push(s.clone());
            }
            let (_, peak_train) = child(&train)?;
            // The child's structured summary (RUN/train.json), not its printed line.
            let summary: serde_json::Value = serde_json::from_str(
                &std::fs::read_to_string(run.join("train.json"))
                    .context("bench: train wrote no train.json")?,
            )?;
            let rays_per_s = summary["rays_per_second"].as_f64().unwrap_or(f64::NAN);
            let eval: Vec<String> = [
                "eval",
                "--run",
                &run.display().to_string(),
                "--limit",
                &args.eval_views.to_string(),
            ]
            .iter()
            .map(|s| s.to_string())
            .collect();
            let (_, peak_eval) = child(&eval)?;
            let metrics: serde_json::Value = serde_json::from_str(
                &std::fs::read_to_string(run.join("eval/metrics.json"))
                    .context("bench: eval wrote no metrics.json")?,
            )?;
            let log = nerf_train::read_log(&run.join("log.csv"));
            let spr = if log.is_empty() {
                f64::NAN
            } else {
                log.iter().map(|r| r.samples_per_ray).sum::<f64>() / log.len() as f64
            };
            let row = Row {
                label: v.label.clone(),
                minutes: m,
                steps: metrics["steps"].as_u64().unwrap_or(0),
                samples_per_ray: spr,
                psnr: metrics["mean_psnr"].as_f64().unwrap_or(f64::NAN),
                ssim: metrics["mean_ssim"].as_f64().unwrap_or(f64::NAN),
                peak_rss_mib: peak_train.max(peak_eval),
                rays_per_s,
                render_s: metrics["seconds_per_image"].as_f64().unwrap_or(f64::NAN),
            };
            eprintln!(
                "bench: {} {m} min: {} steps, {:.2} dB, SSIM {:.3}",
                row.label, row.steps, row.psnr, row.ssim
            );
            rows.push(row);
            write_outputs(&args.out, &rows, args)?;
        }
    }
    println!(
        "wrote {}, {} and {}",
        args.out.join("bench.csv").display(),
        args.out.join("bench.md").display(),
        args.out.join("bench.png").display()
    );
    Ok(())
}

fn write_outputs(dir: &Path, rows: &[Row], args: &BenchArgs) -> Result<()> {
    let mut csv = String::from(
        "preset,minutes,steps,samples_per_ray,heldout_psnr,ssim,peak_rss_mib,rays_per_s,render_s_per_image\n",
    );
    let mut md = format!(
        "Held-out PSNR/SSIM on the first {} test views of `{}` at downscale {}, seed {}.\n\n\
         | preset | minutes | steps | samples/ray | PSNR (dB) | SSIM | peak RSS (MiB) | train rays/s | render s/image |\n\
         | --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |\n",
        args.eval_views,
        args.data.display(),
        args.downscale,
        args.seed
    );
    for r in rows {
        csv.push_str(&format!(
            "{},{},{},{:.1},{:.3},{:.4},{:.0},{:.0},{:.3}\n",
            r.label,
            r.minutes,
            r.steps,
            r.samples_per_ray,
            r.psnr,
            r.ssim,
            r.peak_rss_mib,
            r.rays_per_s,
            r.render_s
        ));
        md.push_str(&format!(
            "| {} | {} | {} | {:.1} | {:.2} | {:.3} | {:.0} | {:.0} | {:.2} |\n",
            r.label,
            r.minutes,
            r.steps,
            r.samples_per_ray,
            r.psnr,
            r.ssim,
            r.peak_rss_mib,
            r.rays_per_s,
            r.render_s
        ));
    }
    crate::files::write_atomically(&dir.join("bench.csv"), csv.as_bytes())?;
    crate::files::write_atomically(&dir.join("bench.md"), md.as_bytes())?;
    plot(&dir.join("bench.png"), rows)
}

fn plot(path: &Path, rows: &[Row]) -> Result<()> {
    let err = |e: &dyn std::fmt::Display| anyhow::anyhow!("plot: {e}");
    let mut labels: Vec<&str> = Vec::new();
    for r in rows {
        if !labels.contains(&r.label.as_str()) {
            labels.push(&r.label);
        }
    }
    let finite: Vec<f64> = rows
        .iter()
        .map(|r| r.psnr)
        .filter(|p| p.is_finite())
        .collect();
    let lo = finite
        .iter()
        .copied()
        .fold(f64::INFINITY, f64::min)
        .min(40.0)
        .floor()
        - 1.0;
    let hi = finite
        .iter()
        .copied()
        .fold(f64::NEG_INFINITY, f64::max)
        .max(lo + 2.0)
        .ceil()
        + 1.0;
    let xmin = rows
        .iter()
        .map(|r| r.minutes)
        .fold(f64::INFINITY, f64::min)
        .min(1.0)
        * 0.8;
    let xmax = rows.iter().map(|r| r.minutes).fold(0.0, f64::max).max(1.0) * 1.25;
    crate::plot::png(path, (900, 600), |root| {
        let mut chart = ChartBuilder::on(&root)
            .caption("held-out PSNR against training time", ("sans-serif", 22))
            .margin(15)
            .x_label_area_size(40)
            .y_label_area_size(55)
            .build_cartesian_2d((xmin..xmax).log_scale(), lo..hi)
            .map_err(|e| err(&e))?;
        chart
            .configure_mesh()
            .x_desc("training minutes (log)")
            .y_desc("PSNR (dB)")
            .draw()
            .map_err(|e| err(&e))?;
        for (i, label) in labels.iter().enumerate() {
            let colour = Palette99::pick(i).to_rgba();
            let pts: Vec<(f64, f64)> = rows
                .iter()
                .filter(|r| r.label == *label && r.psnr.is_finite())
                .map(|r| (r.minutes, r.psnr))
                .collect();
            chart
                .draw_series(LineSeries::new(pts.clone(), colour.stroke_width(2)))
                .map_err(|e| err(&e))?
                .label(label.to_string())
                .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], colour));
            chart
                .draw_series(pts.iter().map(|&p| Circle::new(p, 4, colour.filled())))
                .map_err(|e| err(&e))?;
        }
        chart
            .configure_series_labels()
            .position(SeriesLabelPosition::LowerRight)
            .background_style(WHITE.mix(0.8))
            .border_style(BLACK)
            .draw()
            .map_err(|e| err(&e))?;
        Ok(())
    })
}
