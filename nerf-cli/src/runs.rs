//! `--run` and `--data`, shared by the commands that open a trained run (`eval`, `render`,
//! `explore`, `mesh`, `points`).

use std::path::PathBuf;

use anyhow::{Context, Result};
use nerf_data::Dataset;
use nerf_train::{RunDir, TrainedRun};

#[derive(Debug, Clone, clap::Args)]
pub struct RunArgs {
    /// The run folder.
    #[arg(long)]
    pub run: PathBuf,
    /// The dataset whose cameras to use (default: the one the run was trained on).
    #[arg(long)]
    pub data: Option<PathBuf>,
}

/// A run opened with its dataset.
pub struct OpenRun {
    pub dir: RunDir,
    pub run: TrainedRun,
    pub data_path: PathBuf,
    /// The downscale the dataset was loaded at.
    pub downscale: u32,
    pub data: Dataset,
}

impl RunArgs {
    /// The run, and its dataset at `downscale` (default: the training one) less the images
    /// it left out, with a progress bar; `images`: decode the pixels too (else the cameras).
    pub fn open(&self, downscale: Option<u32>, images: bool) -> Result<OpenRun> {
        let dir = RunDir::open(&self.run)?;
        let run = dir.trained()?;
        let data_path = run.data_path(self.data.as_deref()).context("--data")?;
        let downscale = run.downscale(downscale);
        let background = run.model.config().background;
        let data = crate::progress::load(&data_path, downscale, background, !images, Some(&run))?;
        Ok(OpenRun {
            dir,
            run,
            data_path,
            downscale,
            data,
        })
    }
}
