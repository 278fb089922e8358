//! `nerf import-weights`, `nerf render` and `nerf eval`: a run's networks on a dataset's views.

use std::path::PathBuf;

use anyhow::{Context, Result, bail};
use nerf_colmap::{Dataset, LoadOptions};
use nerf_mlp::Mlp;

use crate::run::{Run, RunConfig, write_depth_png, write_png};

#[derive(Debug, clap::Args)]
pub struct ImportArgs {
    /// The original NeRF's exported weights (a folder with coarse/ and fine/).
    #[arg(long)]
    original: PathBuf,
    /// The run folder to create.
    #[arg(long)]
    out: PathBuf,
}

pub fn import_weights(args: &ImportArgs) -> Result<()> {
    let coarse = Mlp::<f32>::from_tf_weights(&args.original.join("coarse"))?;
    let fine = Mlp::<f32>::from_tf_weights(&args.original.join("fine"))?;
    let run = Run::new(RunConfig::original(), coarse, Some(fine))?;
    run.save(&args.out)?;
    println!(
        "wrote {} (original NeRF: 8x256 coarse and fine, near 2, far 6, 64 + 128 samples, white background, pixel corners)",
        crate::run::checkpoint_path(&args.out).display()
    );
    Ok(())
}

#[derive(Debug, clap::Args)]
pub struct ViewArgs {
    /// The run folder.
    #[arg(long)]
    run: PathBuf,
    /// The dataset whose cameras to render (any format `nerf` reads).
    #[arg(long)]
    data: PathBuf,
    /// The split to take views from.
    #[arg(long, default_value = "test")]
    split: String,
    /// How many views of the split, from its start.
    #[arg(long, default_value_t = 1)]
    views: usize,
    /// Downscale factor (area average for the ground truth, focal scaled).
    #[arg(long, default_value_t = 1)]
    downscale: u32,
    /// Where to write rendered images (render: required; eval: optional).
    #[arg(long)]
    out: Option<PathBuf>,
}

/// The run, the dataset's cameras (pixels only for npz), and the views to use.
fn load(args: &ViewArgs) -> Result<(Run, Dataset, Vec<usize>)> {
    let run = Run::load(&args.run)?;
    let bar = crate::progress::bar(0, "loading images");
    let report = |done: usize, total: usize| {
        bar.set_length(total as u64);
        bar.set_position(done as u64);
    };
    let options = LoadOptions {
        downscale: args.downscale,
        background: run.config.background,
        progress: Some(&report),
        cameras_only: true,
    };
    let data = nerf_colmap::load(&args.data, &options)?;
    bar.finish_and_clear();
    let split = data.splits.get(&args.split).with_context(|| {
        format!(
            "{}: no split {:?} (have {:?})",
            args.data.display(),
            args.split,
            data.splits.keys().collect::<Vec<_>>()
        )
    })?;
    let views: Vec<usize> = split.iter().take(args.views).copied().collect();
    if views.is_empty() {
        bail!("{}: split {:?} is empty", args.data.display(), args.split);
    }
    Ok((run, data, views))
}

pub fn render(args: &ViewArgs) -> Result<()> {
    let Some(out) = &args.out else {
        bail!("--out is required: the folder for the rendered images")
    };
    std::fs::create_dir_all(out).with_context(|| format!("{}: cannot create", out.display()))?;
    let (run, data, views) = load(args)?;
    for &i in &views {
        let v = &data.views[i];
        let r = run.render(&v.c2w, &v.intrinsics, args.downscale)?;
        let name = format!("{}_{i:03}", args.split);
        write_png(&out.join(format!("{name}.png")), &r.rgb)?;
        write_depth_png(
            &out.join(format!("{name}_depth.png")),
            &r.depth,
            run.config.near,
            run.config.far,
        )?;
        println!(
            "{name}: {}x{} in {:.2} s ({:.0} rays/s)",
            v.intrinsics.width,
            v.intrinsics.height,
            r.seconds,
            r.rays as f64 / r.seconds
        );
    }
    Ok(())
}

pub fn eval(args: &ViewArgs) -> Result<()> {
    let (run, data, views) = load(args)?;
    if let Some(out) = &args.out {
        std::fs::create_dir_all(out)
            .with_context(|| format!("{}: cannot create", out.display()))?;
    }
    let mut rows = Vec::new();
    let (mut seconds, mut rays) = (0.0, 0usize);
    for &i in &views {
        let v = &data.views[i];
        let r = run.render(&v.c2w, &v.intrinsics, args.downscale)?;
        // Only the evaluated views' pixels are decoded (npz datasets already hold theirs).
        let truth = match data.images.get(i) {
            Some(img) => img.clone(),
            None => nerf_colmap::downscale_image(
                &nerf_colmap::read_image(&v.path, run.config.background)?.view(),
                args.downscale.max(1) as usize,
            ),
        };
        let psnr = nerf_metrics::psnr(&r.rgb.view(), &truth.view())?;
        eprintln!(
            "{} view {i}: PSNR {psnr:.2} dB, {:.2} s",
            args.split, r.seconds
        );
        if let Some(out) = &args.out {
            write_png(&out.join(format!("{}_{i:03}.png", args.split)), &r.rgb)?;
        }
        seconds += r.seconds;
        rays += r.rays;
        rows.push(serde_json::json!({ "view": i, "psnr": psnr, "seconds": r.seconds }));
    }
    let mean = rows.iter().filter_map(|r| r["psnr"].as_f64()).sum::<f64>() / rows.len() as f64;
    let k = &data.views[views[0]].intrinsics;
    let report = serde_json::json!({
        "split": args.split,
        "width": k.width,
        "height": k.height,
        "views": rows,
        "mean_psnr": mean,
        "seconds_per_frame": seconds / views.len() as f64,
        "rays_per_second": rays as f64 / seconds,
    });
    println!("{}", serde_json::to_string_pretty(&report)?);
    Ok(())
}
