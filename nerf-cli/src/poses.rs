//! `nerf poses`: the cameras of a dataset in 3-D (a frustum per camera, the world axes, COLMAP
//! points when there are any), from three viewpoints in one picture, PNG or SVG.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use nerf_data::{Dataset, LoadOptions};
use nerf_plot::Cameras;

#[derive(Debug, clap::Args)]
pub struct PosesArgs {
    /// Any dataset nerf reads (Blender, transforms.json, npz, LLFF, COLMAP).
    #[arg(long)]
    pub data: PathBuf,
    /// The picture: .png or .svg.
    #[arg(long, default_value = "poses.png")]
    pub out: PathBuf,
}

/// The cameras of the dataset at `path`, loaded as `data` (any downscale, images or not), and
/// its COLMAP points in the same frame.
pub fn cameras(path: &Path, data: &Dataset) -> Result<Cameras> {
    let points = nerf_data::points(path)?;
    let held_out = data.train_test_split().test;
    let seen = match points.len() {
        0 => String::new(),
        n => format!(", {n} COLMAP points"),
    };
    Ok(Cameras {
        title: format!(
            "{}: {} cameras ({} held out, orange){seen}",
            path.display(),
            data.views.len(),
            held_out.len(),
        ),
        views: data.views.clone(),
        held_out,
        points,
    })
}

pub fn run(args: &PosesArgs) -> Result<()> {
    let options = LoadOptions {
        cameras_only: true,
        ..LoadOptions::default()
    };
    let scene = nerf_data::load(&args.data, &options)
        .map_err(anyhow::Error::from)
        .and_then(|data| cameras(&args.data, &data))
        .with_context(|| format!("{}: cannot read the cameras", args.data.display()))?;
    nerf_plot::poses_plot(&args.out, &scene)?;
    println!("wrote {} ({})", args.out.display(), scene.title);
    Ok(())
}
