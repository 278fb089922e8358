//! `nerf poses`: the cameras of a dataset in 3-D (a frustum per camera, the world axes, COLMAP
//! points when there are any), from three viewpoints in one picture, PNG or SVG.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use nerf_data::LoadOptions;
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

/// The cameras of the dataset at `path` (and COLMAP points, in the same frame).
pub fn scene_of(path: &Path) -> Result<Cameras> {
    let data = nerf_data::load(
        path,
        &LoadOptions {
            cameras_only: true,
            ..LoadOptions::default()
        },
    )?;
    let points = nerf_data::points(path)?;
    let held_out = data.train_test_split().test;
    Ok(Cameras {
        title: format!(
            "{}: {} cameras ({} held out, orange){}",
            path.display(),
            data.views.len(),
            held_out.len(),
            if points.is_empty() {
                String::new()
            } else {
                format!(", {} COLMAP points", points.len())
            }
        ),
        views: data.views,
        held_out,
        points,
    })
}

pub fn run(args: &PosesArgs) -> Result<()> {
    let scene = scene_of(&args.data)
        .with_context(|| format!("{}: cannot read the cameras", args.data.display()))?;
    nerf_plot::poses_plot(&args.out, &scene)?;
    println!("wrote {} ({})", args.out.display(), scene.title);
    Ok(())
}
