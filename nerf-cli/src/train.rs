//! `nerf train`: arguments, loading, and the observers of `nerf_train::Trainer::run` (the
//! progress bar, `log.csv`, `curve.png`, messages) with Ctrl-C.

use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

use anyhow::{Context, Result};
use indicatif::ProgressBar;
use nerf_train::{
    Budget, CheckpointEvent, LogRow, Observer, ObserverError, Preset, Progress, Restart, RunDir,
    RunLog, TrainRequest, Trainer,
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
    /// --config; all of them are applied before the result is checked, so settings that
    /// only fit together may come in any order.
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
    /// The kind of scene (default: detected from the cameras; the same as --set scene=...).
    #[arg(long, value_enum)]
    pub scene: Option<nerf_train::SceneChoice>,
    /// Continue the run in --out from its checkpoint (its config; --steps and --minutes may
    /// extend the budget, and --set may change the learning rate, its decay, the batch size
    /// and how often it logs, evaluates and saves).
    #[arg(long)]
    pub resume: bool,
    /// Leave these images out (comma-separated names, as `nerf check` lists them: a file
    /// name, its stem, or its path in the images folder); recorded in the run, so eval,
    /// render and resume leave them out too.
    #[arg(long, value_delimiter = ',', value_name = "NAMES")]
    pub exclude: Vec<String>,
    /// Show the run in the browser while it trains (the page of `nerf view`): while a page
    /// is open, a copy of the model every few seconds, rendered as previews on one thread of
    /// its own; with no page open, training runs as without it.
    #[arg(long)]
    pub view: bool,
    /// --view's port (the next free one when it is taken).
    #[arg(long, default_value_t = 7007, requires = "view")]
    pub view_port: u16,
    /// --view's address: 127.0.0.1 is this machine only (reach it through an SSH tunnel);
    /// any other address requires a random token, printed in the URL.
    #[arg(long, default_value = "127.0.0.1", requires = "view")]
    pub view_host: std::net::IpAddr,
}

/// How often a page sees a new copy of the model while the run trains.
const SNAPSHOT_EVERY: std::time::Duration = std::time::Duration::from_secs(3);

/// Starts `--view`'s server on a thread of its own: the observer that feeds it, and the flag
/// that stops it.
fn start_view(
    args: &TrainArgs,
    t: &Trainer,
    dir: &RunDir,
) -> Result<(nerf_view::Live, Arc<AtomicBool>)> {
    let cameras = t
        .data()
        .views
        .iter()
        .map(nerf_view::SceneCamera::from_view)
        .collect();
    let info = serde_json::json!({"steps": t.state().step, "training": true});
    let model = t.model().snapshot()?;
    let scene = nerf_view::Scene::new(model, cameras, Vec::new(), dir.root().to_path_buf(), info)
        .while_training(1);
    let scene = Arc::new(scene);
    let options = nerf_view::ViewOptions {
        host: args.view_host,
        port: args.view_port,
        ..nerf_view::ViewOptions::default()
    };
    let server = nerf_view::Server::bind(&options).context("--view")?;
    crate::view::announce(&server);
    let stop = Arc::new(AtomicBool::new(false));
    let (s, flag) = (Arc::clone(&scene), Arc::clone(&stop));
    std::thread::Builder::new()
        .name("nerf-view".into())
        .spawn(move || server.serve(s, flag))?;
    Ok((nerf_view::Live::new(scene, SNAPSHOT_EVERY), stop))
}

/// Builds the trainer for `args`: a fresh run, or the checkpoint's with `--resume`.
pub fn prepare(args: &TrainArgs, dir: &RunDir) -> Result<Trainer> {
    let request = TrainRequest {
        data: args.data.clone(),
        preset: args.preset,
        config_file: args.config.clone(),
        sets: args.set.clone(),
        flags: nerf_train::ScheduleFlags {
            downscale: args.downscale,
            steps: args.steps,
            minutes: args.minutes,
            seed: args.seed,
            scene: args.scene,
        },
        exclude: args.exclude.clone(),
    };
    if args.resume {
        let resumed = crate::progress::loading("loading images", |p| request.resume(dir, p));
        return resumed.context("--resume");
    }
    let t = crate::progress::loading("loading images", |progress| request.start(dir, progress))?;
    if !args.exclude.is_empty() {
        let names = args.exclude.join(", ");
        eprintln!("left out {} image(s): {names}", args.exclude.len());
    }
    crate::check::warn_at_start(&args.data, t.data());
    Ok(t)
}

/// The CLI's observer: the progress bar, `log.csv` (through the run's [`RunLog`]),
/// `curve.png` at every held-out evaluation, messages, and Ctrl-C.
struct Cli {
    bar: ProgressBar,
    by_steps: bool,
    log: RunLog,
    curve: PathBuf,
    stop: Arc<AtomicBool>,
}

impl Observer for Cli {
    fn on_step(&mut self, p: &Progress) -> Result<(), ObserverError> {
        self.bar.set_message(p.to_string());
        self.bar.set_position(if self.by_steps {
            p.step
        } else {
            p.seconds as u64
        });
        Ok(())
    }

    fn on_log(&mut self, row: &LogRow) -> Result<(), ObserverError> {
        self.log.on_log(row)
    }

    fn on_evaluation(&mut self, p: &Progress) -> Result<(), ObserverError> {
        nerf_plot::training_curves(&self.curve, self.log.rows())?;
        self.bar.suspend(|| eprintln!("{}", p.evaluation_line()));
        Ok(())
    }

    fn on_restart(&mut self, r: &Restart) -> Result<(), ObserverError> {
        self.bar.suspend(|| eprintln!("{r}"));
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

/// A short summary of the configuration file: its settings without comments.
fn summary(config_text: &str) -> String {
    config_text
        .lines()
        .filter(|l| !l.starts_with('#') && !l.starts_with('[') && !l.is_empty())
        .collect::<Vec<_>>()
        .join(", ")
}

pub fn run(args: &TrainArgs) -> Result<()> {
    // The folder is made once the run is ready: bad settings or data leave nothing behind.
    let mut t = prepare(args, &RunDir::planned(&args.out))?;
    let dir = RunDir::create(&args.out)?;
    let config_text = dir.write_config_noted(t.config(), t.sizing())?;
    let (step, restart) = (t.state().step, t.state().restarts);
    let verb = match args.resume {
        true => format!("resuming from step {step} (restart {restart}) in"),
        false => "training".into(),
    };
    eprintln!("{verb} {}: {}", dir.root().display(), t.describe());
    eprintln!("scene: {}", t.scene_summary());
    for note in t.sizing() {
        eprintln!("{note}");
    }
    let plan = t.eval_plan();
    if plan.every != t.config().schedule.eval_every || plan.stride > 1 {
        eprintln!(
            "held-out views: scored every {} steps on every {} pixel(s) along each axis ({} pixels), about a tenth of the training time; the last score at full size",
            plan.every, plan.stride, plan.pixels
        );
    }
    eprintln!(
        "config ({}): {}",
        dir.config_file().display(),
        summary(&config_text)
    );
    if !args.resume {
        let poses = dir.poses_file();
        if let Err(e) =
            // The cameras as loaded for training: the dataset is not read again.
            crate::poses::cameras(&args.data, t.data())
                .and_then(|s| Ok(nerf_plot::poses_plot(&poses, &s)?))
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
    let bar = match c.schedule.steps {
        0 => crate::progress::seconds_bar(budget.seconds as u64, "training"),
        steps => crate::progress::bar(steps, "training").with_position(t.state().step),
    };
    let mut cli = Cli {
        bar,
        by_steps: c.schedule.steps > 0,
        log: dir.log(t.state())?,
        curve: dir.curve_file(),
        stop,
    };
    let result = if args.view {
        let (live, stop_view) = start_view(args, &t, &dir)?;
        let result = t.run(budget, &mut (&mut cli, live));
        stop_view.store(true, Ordering::Relaxed);
        result
    } else {
        t.run(budget, &mut cli)
    };
    cli.bar.finish_and_clear();
    let summary = result?;
    nerf_plot::training_curves(&cli.curve, cli.log.rows())?;
    if summary.interrupted {
        eprintln!(
            "interrupted at step {}: saved {}; continue with --resume",
            summary.steps,
            dir.checkpoint().display()
        );
        return Ok(());
    }
    // A structured summary beside the log, for `nerf bench` and scripts.
    let record = dir.write_record(&summary)?;
    let restarts = match summary.restarts {
        0 => String::new(),
        n => format!(", {n} restart(s)"),
    };
    println!(
        "trained {} steps in {:.1} s ({:.0} rays/s{}); held-out PSNR {:.2} dB on {} view(s); wrote {}, {}, {}",
        summary.steps,
        summary.seconds,
        record.rays_per_second,
        restarts,
        summary.heldout_psnr.unwrap_or(f64::NAN),
        summary.heldout_views,
        dir.checkpoint().display(),
        cli.log.path().display(),
        cli.curve.display()
    );
    if let Some(path) = dir.write_refined_cameras(&t)? {
        println!(
            "wrote {} (the training cameras' refined poses)",
            path.display()
        );
    }
    Ok(())
}
