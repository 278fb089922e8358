//! `nerf train`: arguments, loading, and the observers of `nerf_train::Trainer::run` (the
//! progress bar, `log.csv`, `curve.png`, messages) with Ctrl-C.

use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

use anyhow::{Context, Result, bail};
use indicatif::ProgressBar;
use nerf_colmap::{Dataset, LoadOptions};
use nerf_model::{Model, checkpoint_path};
use nerf_train::{
    Budget, CheckpointEvent, LOG_HEADER, LogRow, Observer, ObserverError, Preset, Progress,
    Restart, TrainConfig, TrainState, Trainer,
};

#[derive(Debug, clap::Args)]
pub struct TrainArgs {
    /// The dataset: a Blender scene folder, a transforms.json, a tiny NeRF npz, an LLFF folder
    /// or a COLMAP model folder (with images/ beside it).
    #[arg(long)]
    pub data: PathBuf,
    /// The run folder (checkpoint.npz, config.toml, log.csv, curve.png).
    #[arg(long)]
    pub out: PathBuf,
    /// Starting configuration.
    #[arg(long, value_enum, default_value_t = Preset::Fast)]
    pub preset: Preset,
    /// A TOML file of settings over the preset (see RUN/config.toml for every field).
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// One setting, `key=value` or `section.key=value` (repeatable), over the preset and
    /// --config.
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub set: Vec<String>,
    /// Image downscale factor.
    #[arg(long)]
    pub downscale: Option<u32>,
    /// Total steps to train.
    #[arg(long)]
    pub steps: Option<u64>,
    /// Training time budget in minutes (training steps only).
    #[arg(long)]
    pub minutes: Option<f64>,
    /// Seed.
    #[arg(long)]
    pub seed: Option<u64>,
    /// Continue the run in --out from its checkpoint (its config; --steps and --minutes may
    /// extend the budget).
    #[arg(long)]
    pub resume: bool,
}

fn load_data(path: &Path, downscale: u32) -> Result<Dataset> {
    let bar = crate::progress::bar(0, "loading images");
    let report = |done: usize, total: usize| {
        bar.set_length(total as u64);
        bar.set_position(done as u64);
    };
    let options = LoadOptions {
        downscale,
        background: [1.0; 3],
        progress: Some(&report),
        cameras_only: false,
    };
    let data = nerf_colmap::load(path, &options)?;
    bar.finish_and_clear();
    Ok(data)
}

/// The flags over a configuration: `--downscale`, `--steps`, `--minutes`, `--seed` (the
/// last two may not change a resumed run).
fn apply_flags(args: &TrainArgs, c: &mut TrainConfig) -> Result<()> {
    let s = &mut c.schedule;
    if let Some(d) = args.downscale {
        if args.resume && d != s.downscale {
            bail!(
                "--resume: the run was trained at --downscale {}, not {d}",
                s.downscale
            );
        }
        s.downscale = d;
    }
    if let Some(steps) = args.steps {
        s.steps = steps;
        if args.minutes.is_none() {
            s.minutes = 0.0;
        }
    }
    if let Some(m) = args.minutes {
        s.minutes = m;
        if args.steps.is_none() {
            s.steps = 0;
        }
    }
    if let Some(seed) = args.seed {
        if args.resume && seed != s.seed {
            bail!(
                "--resume: the run was trained with --seed {}, not {seed}",
                s.seed
            );
        }
        s.seed = seed;
    }
    c.validate()?;
    if c.schedule.steps == 0 && c.schedule.minutes == 0.0 {
        bail!("nothing to do: give --steps or --minutes");
    }
    Ok(())
}

/// Builds the trainer for `args`: a fresh run, or the checkpoint's with `--resume`.
pub fn prepare(args: &TrainArgs) -> Result<Trainer> {
    let ckpt = checkpoint_path(&args.out);
    let trainer = if args.resume {
        if !ckpt.is_file() {
            bail!(
                "--resume: {} does not exist: {} has no checkpoint yet (start without --resume)",
                ckpt.display(),
                args.out.display()
            );
        }
        nerf_model::remove_stale_temporaries(&args.out);
        let saved = Model::load_checkpoint(&ckpt)
            .with_context(|| format!("--resume: cannot read the run in {}", args.out.display()))?;
        let mut state = TrainState::from_json(&saved.train).with_context(|| {
            format!(
                "{}: not a checkpoint of `nerf train` (no training state)",
                ckpt.display()
            )
        })?;
        apply_flags(args, &mut state.config)?;
        let data = load_data(&args.data, state.config.schedule.downscale)?;
        state.data = args.data.clone();
        Trainer::resume_with(saved, state, data).with_context(|| format!("{}", ckpt.display()))?
    } else {
        let mut config = args.preset.config();
        if let Some(file) = &args.config {
            config = config.merge_file(file)?;
        }
        for s in &args.set {
            config = config.set(s)?;
        }
        apply_flags(args, &mut config)?;
        let data = load_data(&args.data, config.schedule.downscale)?;
        Trainer::new(config, data, args.data.clone())?
    };
    Ok(trainer.with_checkpoint(ckpt))
}

/// The CLI's observer: the progress bar, `log.csv` (appended row by row), `curve.png` at
/// every held-out evaluation, messages, and Ctrl-C.
struct Cli {
    bar: ProgressBar,
    by_steps: bool,
    log: Vec<LogRow>,
    log_file: std::fs::File,
    log_path: PathBuf,
    curve: PathBuf,
    stop: Arc<AtomicBool>,
}

impl Observer for Cli {
    fn on_step(&mut self, p: &Progress) -> Result<(), ObserverError> {
        self.bar.set_message(format!(
            "step {} loss {:.5} psnr {:.2} dB held-out {} {:.0} rays/s {:.0} samples/ray{}",
            p.step,
            p.loss,
            p.train_psnr,
            p.heldout_psnr.map_or("-".into(), |p| format!("{p:.2} dB")),
            p.rays_per_second,
            p.samples_per_ray,
            p.occupancy
                .map_or(String::new(), |o| format!(" occupancy {:.1}%", 100.0 * o))
        ));
        self.bar.set_position(if self.by_steps {
            p.step
        } else {
            p.seconds as u64
        });
        Ok(())
    }

    fn on_log(&mut self, row: &LogRow) -> Result<(), ObserverError> {
        writeln!(self.log_file, "{}", row.to_csv())
            .with_context(|| format!("{}: cannot write", self.log_path.display()))?;
        self.log.push(row.clone());
        Ok(())
    }

    fn on_evaluation(&mut self, p: &Progress) -> Result<(), ObserverError> {
        crate::plot::training_curves(&self.curve, &self.log)?;
        self.bar.suspend(|| {
            eprintln!(
                "step {} ({:.0} s): loss {:.5}, train PSNR {:.2} dB, held-out PSNR {:.2} dB, {:.0} rays/s, {:.1} samples/ray",
                p.step,
                p.seconds,
                p.loss,
                p.train_psnr,
                p.heldout_psnr.unwrap_or(f64::NAN),
                p.rays_per_second,
                p.samples_per_ray
            );
        });
        Ok(())
    }

    fn on_restart(&mut self, r: &Restart) -> Result<(), ObserverError> {
        self.bar.suspend(|| {
            eprintln!(
                "held-out PSNR {:.2} dB < {} dB after {} steps: restarting from seed {}",
                r.psnr, r.min_psnr, r.step, r.next_seed
            );
        });
        Ok(())
    }

    fn on_checkpoint(&mut self, event: &CheckpointEvent) -> Result<(), ObserverError> {
        if let CheckpointEvent::Deferred { step } = event {
            self.bar.suspend(|| {
                eprintln!(
                    "step {step}: the loss is rising; checkpoint deferred (the last one is kept)"
                );
            });
        }
        Ok(())
    }

    fn should_stop(&mut self) -> bool {
        self.stop.load(Ordering::SeqCst)
    }
}

fn write_log(path: &Path, rows: &[LogRow]) -> Result<()> {
    let mut text = String::from(LOG_HEADER);
    text.push('\n');
    for r in rows {
        text.push_str(&r.to_csv());
        text.push('\n');
    }
    crate::files::write_atomically(path, text.as_bytes())
}

/// A short summary of the configuration file: its settings without comments.
fn summary(config_text: &str) -> String {
    config_text
        .lines()
        .filter(|l| !l.starts_with('#') && !l.starts_with('[') && !l.is_empty())
        .collect::<Vec<_>>()
        .join(", ")
}

pub fn run(args: &TrainArgs) -> Result<()> {
    let mut t = prepare(args)?;
    let dir = args.out.clone();
    std::fs::create_dir_all(&dir).with_context(|| format!("{}: cannot create", dir.display()))?;
    let config_text = t.config().to_documented_toml()?;
    crate::files::write_atomically(&dir.join("config.toml"), config_text.as_bytes())?;
    let state = t.state();
    let k = &t.data().views[t.split().train[0]].intrinsics;
    let (near, far) = t.model().world_bounds();
    let scale = t.model().config().scene_scale;
    eprintln!(
        "{} {}: {} training and {} held-out views of {}x{}, near {near} far {far}{}, {} lanes",
        if args.resume {
            format!(
                "resuming from step {} (restart {}) in",
                state.step, state.restarts
            )
        } else {
            "training".into()
        },
        dir.display(),
        t.split().train.len(),
        t.split().test.len(),
        k.width,
        k.height,
        if scale == 1.0 {
            String::new()
        } else {
            format!(" (world units x {scale} in the model)")
        },
        state.lanes,
    );
    eprintln!(
        "config ({}): {}",
        dir.join("config.toml").display(),
        summary(&config_text)
    );
    if !args.resume {
        let poses = dir.join("poses.png");
        if let Err(e) =
            crate::poses::scene_of(&args.data).and_then(|s| crate::poses::write(&poses, &s))
        {
            eprintln!("warning: {}: {e:#}", poses.display());
        }
    }

    let stop = Arc::new(AtomicBool::new(false));
    {
        let stop = stop.clone();
        // A second Ctrl-C quits at once (every file is written atomically).
        let _ = ctrlc::set_handler(move || {
            if stop.swap(true, Ordering::SeqCst) {
                std::process::exit(130);
            }
        });
    }
    let c = t.config().clone();
    let budget = Budget::of(&c);
    let bar = if c.schedule.steps > 0 {
        let b = crate::progress::bar(c.schedule.steps, "training");
        b.set_position(t.state().step);
        b
    } else {
        crate::progress::seconds_bar(budget.seconds as u64, "training")
    };
    // The log of a resumed run keeps its rows up to the checkpoint.
    let log_path = dir.join("log.csv");
    let mut log = if args.resume {
        nerf_train::read_log(&log_path)
    } else {
        Vec::new()
    };
    let (restarts, step) = (t.state().restarts, t.state().step);
    log.retain(|r| r.restart < restarts || (r.restart == restarts && r.step <= step));
    write_log(&log_path, &log)?;
    let log_file = std::fs::OpenOptions::new()
        .append(true)
        .open(&log_path)
        .with_context(|| format!("{}: cannot open", log_path.display()))?;
    let mut cli = Cli {
        bar,
        by_steps: c.schedule.steps > 0,
        log,
        log_file,
        log_path: log_path.clone(),
        curve: dir.join("curve.png"),
        stop,
    };
    let result = t.run(budget, &mut cli);
    cli.bar.finish_and_clear();
    let summary = result?;
    crate::plot::training_curves(&cli.curve, &cli.log)?;
    let ckpt = checkpoint_path(&dir);
    if summary.interrupted {
        eprintln!(
            "interrupted at step {}: saved {}; continue with --resume",
            summary.steps,
            ckpt.display()
        );
        return Ok(());
    }
    let rays = summary.steps as f64 * summary.rays_per_step as f64;
    println!(
        "trained {} steps in {:.1} s ({:.0} rays/s{}); held-out PSNR {:.2} dB on {} view(s); wrote {}, {}, {}",
        summary.steps,
        summary.seconds,
        rays / summary.seconds.max(1e-9),
        if summary.restarts > 0 {
            format!(", {} restart(s)", summary.restarts)
        } else {
            String::new()
        },
        summary.heldout_psnr.unwrap_or(f64::NAN),
        summary.heldout_views,
        ckpt.display(),
        log_path.display(),
        cli.curve.display()
    );
    // A structured summary beside the log, for `nerf bench` and scripts.
    let json = serde_json::json!({
        "steps": summary.steps,
        "seconds": summary.seconds,
        "restarts": summary.restarts,
        "rays_per_second": rays / summary.seconds.max(1e-9),
        "heldout_psnr": summary.heldout_psnr,
        "heldout_views": summary.heldout_views,
    });
    crate::files::write_atomically(
        &dir.join("train.json"),
        serde_json::to_string_pretty(&json)?.as_bytes(),
    )?;
    Ok(())
}
