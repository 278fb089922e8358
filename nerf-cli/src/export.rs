//! `nerf mesh` and `nerf points`: a trained scene's surface as a mesh, and its rendered depth
//! as a coloured point cloud, in the dataset's own frame.

use crate::runs::RunArgs;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use nerf_data::Dataset;
use nerf_export::{Mesh, MeshOptions, PointOptions, Threshold};
use nerf_pose::{CameraToWorld, Intrinsics};
use nerf_render::Aabb;
use nerf_train::TrainedRun;

/// Views rendered to calibrate the automatic threshold, at most this wide.
const CALIBRATION_WIDTH: u32 = 200;

#[derive(Debug, clap::Args)]
pub struct MeshArgs {
    #[command(flatten)]
    run: RunArgs,
    /// The mesh file: .ply (binary little-endian) or .obj.
    #[arg(long)]
    out: PathBuf,
    /// Grid cells along the box's longest side.
    #[arg(long, default_value_t = 256)]
    resolution: usize,
    /// The surface density: auto (the density where the training views see the surface) or
    /// a number.
    #[arg(long, default_value = "auto", allow_hyphen_values = true)]
    threshold: String,
    /// The box to mesh, in the training frame's world units: auto (the occupancy grid's box,
    /// an unbounded scene's foreground) or x0,y0,z0,x1,y1,z1.
    #[arg(long = "box", default_value = "auto", allow_hyphen_values = true)]
    region: String,
    /// Remove connected pieces with fewer than this fraction of the triangles (0 keeps all).
    #[arg(long, default_value_t = 0.01)]
    min_component: f64,
    /// Grey vertices instead of colours rendered from the field.
    #[arg(long)]
    no_colours: bool,
    /// Write ASCII PLY instead of binary.
    #[arg(long)]
    ascii: bool,
}

#[derive(Debug, clap::Args)]
pub struct PointsArgs {
    #[command(flatten)]
    run: RunArgs,
    /// The point cloud file (.ply).
    #[arg(long)]
    out: PathBuf,
    /// The views whose depth makes the points: train, test, or any split name.
    #[arg(long, default_value = "train")]
    views: String,
    /// At most this many points.
    #[arg(long, default_value_t = 1_000_000)]
    max: usize,
    /// Pixels rendered less opaque than this give no point.
    #[arg(long, default_value_t = 0.95)]
    min_opacity: f32,
    /// Render the views this many times below the training resolution (default 1).
    #[arg(long)]
    downscale: Option<u32>,
    /// Score the points on the first K held-out views: depth agreement and colour.
    #[arg(long, value_name = "K")]
    check: Option<usize>,
    /// Write ASCII PLY instead of binary.
    #[arg(long)]
    ascii: bool,
}

fn parse_threshold(text: &str) -> Result<Threshold> {
    if text == "auto" {
        return Ok(Threshold::Auto);
    }
    match text.parse::<f32>() {
        Ok(v) if v.is_finite() && v > 0.0 => Ok(Threshold::Density(v)),
        _ => bail!("--threshold {text}: use auto or a positive density"),
    }
}

fn parse_box(text: &str, scale: f32) -> Result<Option<Aabb>> {
    if text == "auto" {
        return Ok(None);
    }
    let v: Vec<f32> = crate::views::finite_numbers(text, 6)
        .with_context(|| format!("--box {text}: use auto or six numbers x0,y0,z0,x1,y1,z1"))?
        .into_iter()
        .map(|x| x as f32)
        .collect();
    if (0..3).any(|a| v[a] >= v[a + 3]) {
        bail!("--box {text}: each lower corner coordinate must be below the upper one");
    }
    Ok(Some(Aabb {
        min: [v[0] * scale, v[1] * scale, v[2] * scale],
        max: [v[3] * scale, v[4] * scale, v[5] * scale],
    }))
}

/// The run, its dataset's cameras (at the training resolution) and its path.
fn open(run: &RunArgs, images: bool) -> Result<(TrainedRun, Dataset, PathBuf)> {
    let open = run.open(None, images)?;
    Ok((open.run, open.data, open.data_path))
}

pub fn mesh(args: &MeshArgs) -> Result<()> {
    let threshold = parse_threshold(&args.threshold)?;
    if !matches!(
        args.out.extension().and_then(|e| e.to_str()),
        Some("ply" | "obj")
    ) {
        bail!("--out {}: write .ply or .obj", args.out.display());
    }
    let (lr, data, data_path) = open(&args.run, false)?;
    let scale = lr.model.config().scene_scale as f32;
    let train = data.split("train", &data_path)?;
    let cameras: Vec<_> = train
        .iter()
        .map(|&i| (data.views[i].c2w, data.views[i].intrinsics))
        .collect();
    let (views, view_downscale) = nerf_export::calibration_views(&cameras, 8, CALIBRATION_WIDTH);
    let options = MeshOptions {
        resolution: args.resolution,
        threshold,
        region: parse_box(&args.region, scale)?,
        min_component: args.min_component,
        colours: !args.no_colours,
        views,
        view_downscale,
    };
    let bar = crate::progress::bar(0, "querying the density");
    let report = |done: usize, total: usize| {
        bar.set_length(total as u64);
        bar.set_position(done as u64);
    };
    let (mut mesh, r) = nerf_export::extract_mesh(&lr.model, &options, &report)?;
    bar.finish_and_clear();
    if mesh.triangles.is_empty() {
        bail!(
            "no surface at density {:.3} in the box {:?} to {:?}: try a lower --threshold or another --box",
            r.threshold,
            r.region.min,
            r.region.max
        );
    }
    mesh.transform(&nerf_data::to_source_frame(&data_path)?);
    nerf_export::write_mesh(&args.out, &mesh, args.ascii)?;
    println!(
        "wrote {}: {} vertices, {} triangles ({} pieces kept, {} floating pieces of {} triangles removed); surface density {:.3}{}, grid {}x{}x{} (cell {:.4} world units), {:.1} s querying + {:.1} s colouring",
        args.out.display(),
        mesh.positions.len(),
        mesh.triangles.len(),
        r.components,
        r.removed_components,
        r.removed_triangles,
        r.threshold,
        if matches!(threshold, Threshold::Auto) {
            " (auto, from the training views)"
        } else {
            ""
        },
        r.grid[0],
        r.grid[1],
        r.grid[2],
        r.cell,
        r.seconds.0,
        r.seconds.1
    );
    Ok(())
}

pub fn points(args: &PointsArgs) -> Result<()> {
    if args.out.extension().and_then(|e| e.to_str()) != Some("ply") {
        bail!(
            "--out {}: point clouds are written as .ply",
            args.out.display()
        );
    }
    let (lr, data, data_path) = open(&args.run, args.check.is_some())?;
    let downscale = args.downscale.unwrap_or(1).max(1);
    let split = data.split(&args.views, &data_path)?;
    let views: Vec<(CameraToWorld, Intrinsics)> = split
        .iter()
        .map(|&i| {
            (
                data.views[i].c2w,
                data.views[i].intrinsics.downscaled(downscale),
            )
        })
        .collect();
    let options = PointOptions {
        min_opacity: args.min_opacity,
        max_points: args.max,
        seed: 0,
    };
    let bar = crate::progress::bar(views.len() as u64, "rendering depth");
    let cloud = nerf_export::point_cloud(&lr.model, &views, downscale, &options, &|done, _| {
        bar.set_position(done as u64);
    })?;
    bar.finish_and_clear();
    if cloud.positions.is_empty() {
        bail!(
            "no pixel of the {:?} views is rendered at opacity {} or more",
            args.views,
            args.min_opacity
        );
    }
    if let Some(k) = args.check {
        check_points(&lr, &data, &data_path, &cloud, k, downscale)?;
    }
    let mut out = cloud;
    out.transform(&nerf_data::to_source_frame(&data_path)?);
    nerf_export::write_mesh(&args.out, &out, args.ascii)?;
    println!(
        "wrote {}: {} points from {} {:?} views (opacity >= {}), in the dataset's own frame",
        args.out.display(),
        out.positions.len(),
        views.len(),
        args.views,
        args.min_opacity
    );
    Ok(())
}

/// Prints how the points agree with the first `k` held-out views (depth within 1%).
fn check_points(
    lr: &TrainedRun,
    data: &Dataset,
    data_path: &Path,
    cloud: &Mesh,
    k: usize,
    downscale: u32,
) -> Result<()> {
    let test = data.split("test", data_path)?;
    let mut rows = Vec::new();
    for &i in test.iter().take(k.max(1)) {
        let v = &data.views[i];
        let intrinsics = v.intrinsics.downscaled(downscale);
        let r = lr.model.render_view(&v.c2w, &intrinsics, downscale)?;
        let image = nerf_data::downscale_image(&data.images[i].view(), downscale as usize);
        let a = nerf_export::reprojection_agreement(cloud, &v.c2w, &intrinsics, &r, &image, 0.01);
        println!(
            "held-out view {i}: {} points seen, {:.1}% within 1% of its depth, {:.1}% in front, median depth error {:.2}%, colour {:.2} dB, {:.1}% of its surface covered",
            a.points,
            100.0 * a.consistent,
            100.0 * a.in_front,
            100.0 * a.depth_error,
            a.psnr,
            100.0 * a.coverage
        );
        rows.push(a);
    }
    if let Some(m) = nerf_export::Agreement::mean(&rows) {
        println!(
            "mean over {} held-out views: {:.1}% consistent, {:.1}% in front, median depth error {:.2}%, colour {:.2} dB",
            rows.len(),
            100.0 * m.consistent,
            100.0 * m.in_front,
            100.0 * m.depth_error,
            m.psnr
        );
    }
    Ok(())
}
