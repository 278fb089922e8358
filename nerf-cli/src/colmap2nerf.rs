//! `nerf colmap2nerf`: a COLMAP model and its images -> `transforms.json`, optionally with an
//! alignment report against ground-truth poses.

use std::path::PathBuf;

use anyhow::Result;
use nerf_colmap::{ConvertOptions, Recentre, Reconstruction, TransformsJson};

/// Where to centre the scene.
#[derive(Debug, Clone, Copy, clap::ValueEnum)]
pub enum RecentreArg {
    /// The point closest to all optical axes (mean camera centre if they are parallel).
    Attention,
    /// The mean camera centre.
    Mean,
    /// Keep COLMAP's origin.
    None,
}

/// What to write.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum OutputFormat {
    /// transforms.json (instant-ngp, nerfstudio, nerf-rs).
    Json,
    /// The tiny NeRF's dataset.npz (images, poses, focal); needs one image size and one focal.
    Npz,
    /// Both.
    Both,
}

#[derive(Debug, clap::Args)]
pub struct Args {
    /// The COLMAP model folder (e.g. DIR/sparse/0), binary or text.
    #[arg(long)]
    model: PathBuf,
    /// The folder of the images the model was made from.
    #[arg(long)]
    images: PathBuf,
    /// Output folder; transforms.json is written there.
    #[arg(long)]
    out: PathBuf,
    /// Where to centre the scene.
    #[arg(long, value_enum, default_value_t = RecentreArg::Attention)]
    recentre: RecentreArg,
    /// Do not rotate the mean camera up vector onto +z.
    #[arg(long)]
    no_align_up: bool,
    /// Mean camera distance after rescaling (instant-ngp uses 4).
    #[arg(long, default_value_t = 4.0, conflicts_with = "keep_scale")]
    radius: f64,
    /// Keep COLMAP's scale.
    #[arg(long)]
    keep_scale: bool,
    /// Output format.
    #[arg(long, value_enum, default_value_t = OutputFormat::Json)]
    format: OutputFormat,
    /// Downscale factor for the npz images (area averaging).
    #[arg(long, default_value_t = 1)]
    downscale: u32,
    /// Ground-truth transforms.json to align the result onto and report errors against.
    #[arg(long)]
    compare: Option<PathBuf>,
}

pub fn run(args: &Args) -> Result<()> {
    let model = Reconstruction::read(&args.model)?;
    let options = ConvertOptions {
        recentre: match args.recentre {
            RecentreArg::Attention => Recentre::CentreOfAttention,
            RecentreArg::Mean => Recentre::MeanCameraCentre,
            RecentreArg::None => Recentre::None,
        },
        align_up: !args.no_align_up,
        radius: (!args.keep_scale).then_some(args.radius),
        ..ConvertOptions::default()
    };
    let scene = nerf_colmap::colmap_to_nerf(&model, &options, &args.model)?;
    scene.check_images(&args.images)?;
    crate::files::create_dir(&args.out)?;
    let images = std::path::absolute(&args.images)?;
    let out = std::path::absolute(&args.out)?;
    let relative = pathdiff::diff_paths(&images, &out).unwrap_or(images);
    if args.format != OutputFormat::Npz {
        let json = TransformsJson::from_scene(&scene, &relative.to_string_lossy());
        let path = args.out.join("transforms.json");
        json.write(&path)?;
        let distorted = scene
            .frames
            .iter()
            .filter(|f| f.intrinsics.is_distorted())
            .count();
        println!(
            "wrote {} ({} frames, {} with distortion coefficients kept)",
            path.display(),
            scene.frames.len(),
            distorted
        );
    }
    if args.format != OutputFormat::Json {
        let bar = crate::progress::bar(scene.frames.len() as u64, "loading images");
        let report = |done: usize, _total: usize| bar.set_position(done as u64);
        let options = nerf_data::LoadOptions {
            downscale: args.downscale,
            progress: Some(&report),
            ..Default::default()
        };
        let data = nerf_data::load_colmap(&args.model, &args.images, &options)?;
        bar.finish_and_clear();
        let path = args.out.join("dataset.npz");
        let (focal, spread) = data.write_npz(&path)?;
        let k = &data.views[0].intrinsics;
        println!(
            "wrote {} ({} images of {}x{}, focal {focal:.3} px: the mean of fx and fy, which differ from it by up to {:.3}%)",
            path.display(),
            data.views.len(),
            k.width,
            k.height,
            100.0 * spread
        );
    }
    if let Some(gt_path) = &args.compare {
        let gt = TransformsJson::read(gt_path)?;
        let report = nerf_colmap::compare_to_ground_truth(&scene, &gt, gt_path)?;
        println!("alignment onto {}: {report}", gt_path.display());
        let report_path = args.out.join("alignment.json");
        let text = serde_json::to_string_pretty(&report)?;
        crate::files::write_atomically(&report_path, text.as_bytes())?;
        println!("  per-image errors: {}", report_path.display());
    }
    Ok(())
}
