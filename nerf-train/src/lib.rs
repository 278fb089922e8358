//! Training NeRFs as a library.
//!
//! - [`TrainConfig`]: every setting of a run, in typed sections, from a [`Preset`] (`fast`,
//!   `tiny`, `paper`), a documented TOML file and `key=value` overrides, checked by
//!   [`TrainConfig::validate`].
//! - [`Trainer`]: [`Trainer::new`] on a dataset, [`Trainer::resume`] from a checkpoint,
//!   [`Trainer::step`], [`Trainer::save`], and [`Trainer::run`] with a [`Budget`] and an
//!   [`Observer`] that receives log rows, held-out evaluations, checkpoints and restarts.
//!   The loss watch stops a diverging run with the step and the checkpoint kept.
//! - [`evaluate`]: per-view PSNR, SSIM and seconds on held-out views ([`EvalReport`]).
//! - Run folders: [`RunDir`] names and writes every file of a run (its format version,
//!   checkpoint, `config.toml`, the log through the [`RunLog`] observer, `train.json`,
//!   refined cameras, `metrics.json` from [`evaluate_run`]); [`TrainedRun`] (a checkpoint
//!   with its training state and dataset), [`ScheduleFlags`] over a configuration;
//!   the speed/accuracy table of `nerf bench` ([`bench_variants`], [`BenchRow`]).
//!
//! A resumed run repeats the uninterrupted run's losses exactly: the pixels of step `k`
//! come from the random stream (seed, k), and gradients are summed over a fixed number of
//! lanes recorded in the state.
//!
//! ```
//! use nerf_train::{Budget, Preset, Trainer, evaluate};
//!
//! // A tiny procedural scene (16x16 views), trained for a few steps of the `fast` preset.
//! let scene = nerf_scene::SceneConfig { width: 16, height: 16, train_views: 8, test_views: 2, ..Default::default() };
//! let data = nerf_scene::dataset(&scene);
//! let config = Preset::Fast.config().set("rays_per_step=256")?.set("lanes=1")?;
//! let mut trainer = Trainer::new(config, data, "procedural")?;
//! let summary = trainer.run(Budget { steps: 5, seconds: 0.0 }, &mut ())?;
//! assert_eq!(summary.steps, 5);
//! let test = trainer.split().test.clone();
//! let report = evaluate(trainer.model(), trainer.data(), &test, 1)?;
//! assert!(report.mean_psnr().is_some_and(|p| p > 5.0));
//! # Ok::<(), nerf_train::TrainError>(())
//! ```
#![deny(missing_docs)]

mod bench;
mod capture;
mod config;
mod error;
mod eval;
mod kind;
mod request;
mod run;
mod run_dir;
mod state;
mod trainer;
mod video;

pub use bench::{
    BenchBudget, BenchRow, BenchVariant, bench_csv, bench_markdown, bench_markdown_as_read,
    bench_variants, read_bench_csv, run_measuring_memory,
};
pub use capture::{check_capture, view_names};
pub use config::{
    CheckedConfig, ComputeSettings, ConfigError, DirectionKind, EncodingSettings, FIELDS, Field,
    ForwardMap, NetworkSettings, OccupancySettings, OptimizerSettings, PositionKind, Preset,
    RESUMABLE, RandomBackground, SamplingSettings, ScheduleSettings, TrainConfig,
};
pub use error::{ObserverError, TrainError};
pub use eval::{
    EvalReport, HalfReport, NEAREST_CODES, ViewAppearance, ViewCodes, ViewScore, evaluate,
    evaluate_appearance, evaluate_halves, evaluate_with, fit_appearance, ground_truth,
};
pub use kind::{SceneChoice, SceneDetection, detect_scene};
pub use request::{LoadProgress, TrainRequest};
pub use run::{
    ScheduleFlags, TrainRecord, TrainedRun, finite_or_string, log_up_to, open_to_resume,
};
pub use run_dir::{
    EvalRequest, MetricsHeader, RUN_FILE, RUN_FORMAT, RunDir, RunEvaluation, RunLog, evaluate_run,
};
pub use state::{LOG_HEADER, LogRow, LossWatch, TrainState, read_log};
pub use trainer::{
    Budget, CheckpointEvent, CooldownPlan, EVAL_PIXELS, EvalPlan, Observer, Progress, Restart,
    RestartCause, RunSummary, StepReport, Trainer, colour_layers, depth_colour_range,
    model_config_for, network_shape,
};
pub use video::{Motion, PathRequest, VideoPath, video_path};

/// The examples of `docs/library.md`, compiled and run as doctests.
#[doc = include_str!("../../docs/library.md")]
#[cfg(doctest)]
pub struct LibraryGuide;
