//! The error type of this crate.

/// What an observer may fail with (the CLI's log file, a plot).
pub type ObserverError = Box<dyn std::error::Error + Send + Sync>;

/// What went wrong while configuring, training or evaluating.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum TrainError {
    /// A setting that does not read or does not fit.
    #[error(transparent)]
    Setting(#[from] crate::ConfigError),
    /// A configuration that does not go with the run (a resumed run's seed changed, no
    /// budget, a checkpoint without a training state).
    #[error("{0}")]
    Config(String),
    /// A dataset that cannot be trained on (no training or held-out views, no valid ray).
    #[error("{0}")]
    Data(String),
    /// The loss or a gradient went non-finite or blew up; training stopped at `step`.
    #[error("training diverged at step {step} (restart {restart}): {cause}; {kept}; {advice}")]
    Diverged {
        /// The step under way.
        step: u64,
        /// Restarts before it.
        restart: u32,
        /// What was seen.
        cause: String,
        /// Which checkpoint is kept.
        kept: String,
        /// What to try: a lower learning rate, or the occupancy grid's settings when its
        /// update had just emptied much of it.
        advice: String,
    },
    /// A run folder whose run cannot be continued: no checkpoint, or one that does not read.
    #[error("cannot read the run in {}: {source}", run.display())]
    Unreadable {
        /// The run folder.
        run: std::path::PathBuf,
        /// Why.
        source: Box<TrainError>,
    },
    /// The model or its file.
    #[error(transparent)]
    Model(#[from] nerf_model::ModelError),
    /// Rendering.
    #[error(transparent)]
    Render(#[from] nerf_render::RenderError),
    /// The networks or the optimizer.
    #[error(transparent)]
    Mlp(#[from] nerf_mlp::MlpError),
    /// A metric.
    #[error(transparent)]
    Metric(#[from] nerf_metrics::MetricError),
    /// Reading an image.
    #[error(transparent)]
    Dataset(#[from] nerf_colmap::ColmapError),
    /// Poses or a camera path.
    #[error(transparent)]
    Pose(#[from] nerf_pose::PoseError),
    /// An observer failed.
    #[error("{0}")]
    Observer(ObserverError),
}

/// A conversion that cannot fail (a [`crate::CheckedConfig`] handed on as it is).
impl From<std::convert::Infallible> for TrainError {
    fn from(never: std::convert::Infallible) -> Self {
        match never {}
    }
}
