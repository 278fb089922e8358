//! `nerf import-weights`, `nerf render`, `nerf eval` and `nerf metrics`: a run's networks on
//! a dataset's views, novel paths and single poses.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use nerf_colmap::{CameraPathFile, PoseFile};
use nerf_data::Dataset;
use nerf_pose::nalgebra::{Point3, Vector3};
use nerf_pose::{CameraToWorld, FrameRange, Intrinsics};
use nerf_render::{depth_colours, side_by_side};
use nerf_train::{EvalRequest, Motion, PathRequest, TrainedRun, finite_or_string, video_path};

use crate::files::write_png;
use crate::runs::{OpenRun, RunArgs};
use nerf_model::{Model, Rendered, checkpoint_path};
use nerf_video::{Finished, Frames};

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
    let model = Model::from_original_weights(&args.original)?;
    model.save(&checkpoint_path(&args.out))?;
    println!(
        "wrote {} (original NeRF: 8x256 coarse and fine, near 2, far 6, 64 + 128 samples, white background, pixel corners)",
        checkpoint_path(&args.out).display()
    );
    Ok(())
}

/// Which views, at what size, with which appearance: shared by `eval` and `render`.
#[derive(Debug, clap::Args)]
pub struct ViewArgs {
    /// The split: test (held-out views, as training chose them), train, or any split name.
    #[arg(long, default_value = "test")]
    pub(crate) split: String,
    /// Downscale factor (default: the training one).
    #[arg(long)]
    pub(crate) downscale: Option<u32>,
    /// Runs with appearance codes: the code each view (or frame) renders with: nearest, a blend of
    /// the codes of the 3 training cameras nearest the view (in position and direction; no pixel of
    /// the view is used); mean, the mean of the training images' codes (one look for all); auto,
    /// between the two as far as the training cameras' own codes are predicted by their neighbours'
    /// (leave-one-out; the weight is printed).
    #[arg(long, value_enum, default_value_t = AppearanceArg::Auto)]
    pub(crate) appearance: AppearanceArg,
}

#[derive(Debug, clap::Args)]
pub struct EvalArgs {
    #[command(flatten)]
    pub(crate) run: RunArgs,
    #[command(flatten)]
    pub(crate) views: ViewArgs,
    /// Evaluate only the first K views of the split.
    #[arg(long)]
    pub(crate) limit: Option<usize>,
    /// Output folder (default RUN/eval).
    #[arg(long)]
    pub(crate) out: Option<PathBuf>,
    /// For a marching run: ignore the occupancy grid and sample every step inside the box
    /// (the dense reference the grid must agree with).
    #[arg(long)]
    pub(crate) dense: bool,
    /// Runs with appearance codes: also score each view's right half with the mean code and
    /// with a code fitted to its left half in STEPS steps (NeRF-W's protocol).
    #[arg(long, value_name = "STEPS")]
    pub(crate) fit_appearance: Option<usize>,
}

/// `--appearance`: [`nerf_train::ViewAppearance`] on the command line.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub(crate) enum AppearanceArg {
    Auto,
    Nearest,
    Mean,
}

impl From<AppearanceArg> for nerf_train::ViewAppearance {
    fn from(a: AppearanceArg) -> Self {
        match a {
            AppearanceArg::Auto => Self::Auto,
            AppearanceArg::Nearest => Self::Nearest,
            AppearanceArg::Mean => Self::Mean,
        }
    }
}

pub fn eval(args: &EvalArgs) -> Result<()> {
    let OpenRun {
        dir,
        run: mut lr,
        data_path,
        downscale,
        data,
    } = args.run.open(args.views.downscale, false)?;
    if args.fit_appearance.is_some() && lr.model.config().appearance.is_none() {
        bail!(
            "--fit-appearance: this run has no appearance codes (train with --set appearance=16)"
        );
    }
    if args.dense {
        match lr.model.marcher_mut() {
            Some(m) => m.set_dense(true),
            None => bail!("--dense: this run does not march through an occupancy grid"),
        }
    }
    let request = EvalRequest {
        split: args.views.split.clone(),
        limit: args.limit,
        downscale,
        appearance: args.views.appearance.into(),
    };
    let out = args.out.clone().unwrap_or_else(|| dir.eval_dir());
    crate::files::create_dir(&out)?;
    let bar = crate::progress::bar(request.views(&data, &data_path)?.len() as u64, "evaluating");
    let evaluation =
        nerf_train::evaluate_run(&dir, &lr, &data_path, &data, &request, |v, r, gt| {
            write_png(
                &out.join(format!("{}_{:03}.png", request.split, v.view)),
                &side_by_side(&r.rgb, gt).context("the render and its truth differ in size")?,
            )?;
            bar.inc(1);
            bar.set_message(format!("view {}: PSNR {:.2} dB", v.view, v.psnr));
            Ok(())
        })?;
    bar.finish_and_clear();
    if let (Some(w), Some(name)) = (
        evaluation.header.appearance_weight,
        &evaluation.header.appearance,
    ) {
        println!(
            "appearance codes ({name}): each view's code {w:.2} of the way from the mean code to its nearest training cameras' blend"
        );
    }
    let report = &evaluation.report;
    let mut json = evaluation.to_json();
    if let Some(steps) = args.fit_appearance {
        let views: Vec<usize> = report.views.iter().map(|v| v.view).collect();
        let h = nerf_train::evaluate_halves(&mut lr.model, &data, &views, downscale, steps)?;
        json["right_half"] = h.to_json();
        println!("{h}");
    }
    let path = dir.write_metrics(&out, &json)?;
    let h = &evaluation.header;
    println!(
        "{} view{} of {:?} at {}x{}, the model at step {}: mean PSNR {:.2} dB, mean SSIM {:.4}, {:.2} s per image; wrote {} and side-by-side images (render | truth | error x4)",
        report.views.len(),
        if report.views.len() == 1 { "" } else { "s" },
        request.split,
        h.width,
        h.height,
        h.steps,
        report.mean_psnr().unwrap_or(f64::NAN),
        report.mean_ssim().unwrap_or(f64::NAN),
        report.seconds_per_image(),
        path.display()
    );
    Ok(())
}

#[derive(Debug, clap::Args)]
pub struct MetricsArgs {
    /// The first image (a render).
    pub(crate) a: PathBuf,
    /// The second image (the ground truth); transparent pixels of either go on white.
    pub(crate) b: PathBuf,
}

pub fn metrics(args: &MetricsArgs) -> Result<()> {
    let a = nerf_data::read_image(&args.a, [1.0; 3])?;
    let b = nerf_data::read_image(&args.b, [1.0; 3])?;
    let s = nerf_metrics::compare(&a.view(), &b.view())
        .with_context(|| format!("{} and {}", args.a.display(), args.b.display()))?;
    let report =
        serde_json::json!({"mse": s.mse, "psnr": finite_or_string(s.psnr), "ssim": s.ssim});
    println!("{}", serde_json::to_string_pretty(&report)?);
    Ok(())
}

#[derive(Debug, clap::Args)]
pub struct RenderArgs {
    #[command(flatten)]
    pub(crate) run: RunArgs,
    #[command(flatten)]
    pub(crate) view: ViewArgs,
    /// How many views of the split.
    #[arg(long, default_value_t = 1)]
    pub(crate) views: usize,
    /// Render a video path instead: by default the one the scene's kind suits (see --motion).
    #[arg(long)]
    pub(crate) orbit: bool,
    /// The path's motion: auto (orbit for objects and 360-degree captures, spiral for
    /// forward-facing ones, the smoothed training trajectory for walk-throughs), or one of them.
    #[arg(long, value_enum, default_value_t = Motion::Auto)]
    pub(crate) motion: Motion,
    /// Orbit frames: N, or a slice A..B of --total frames (split a long video across machines:
    /// each writes its PNG frames; whoever completes the set also writes the GIF).
    #[arg(long, default_value = "40")]
    pub(crate) frames: FrameRange,
    /// Frames of the whole path when --frames is a slice.
    #[arg(long, default_value_t = 40)]
    pub(crate) total: usize,
    /// Orbit elevation as the original's phi: -30 looks down from 30 degrees above (default:
    /// -30 for objects, the cameras' median for 360-degree captures).
    #[arg(long, allow_hyphen_values = true)]
    pub(crate) elevation: Option<f64>,
    /// Orbit radius (default: the training cameras' mean distance from the target).
    #[arg(long)]
    pub(crate) radius: Option<f64>,
    /// The point the orbit looks at (default: the origin for objects, else the cameras' centre).
    #[arg(long, value_parser = parse_vec3, allow_hyphen_values = true)]
    pub(crate) target: Option<Vector3<f64>>,
    /// World up of the orbit (default: +z for objects, as Blender scenes; else the cameras' up).
    #[arg(long, value_parser = parse_vec3, allow_hyphen_values = true)]
    pub(crate) up: Option<Vector3<f64>>,
    /// Render one novel view from a pose JSON ({"transform_matrix": ..., optional intrinsics}).
    #[arg(long)]
    pub(crate) pose: Option<PathBuf>,
    /// Render a nerfstudio camera_path.json (every frame, keyframes interpolated to fps x
    /// seconds; its size, over --downscale if given); --orbit writes one beside its frames.
    #[arg(long)]
    pub(crate) path: Option<PathBuf>,
    /// Also write colour-mapped depth maps.
    #[arg(long)]
    pub(crate) depth: bool,
    /// Output: a folder, or for a path (--orbit, --path) a .gif or an .mp4 (H.264, through
    /// the ffmpeg program; with --depth also NAME_depth.mp4); frames go to a folder beside it.
    #[arg(long)]
    pub(crate) out: PathBuf,
    /// Frames per second of a path's GIF, video and camera_path.json.
    #[arg(long, default_value_t = 10.0)]
    pub(crate) fps: f64,
}

/// `n` finite comma-separated numbers, or `None`.
pub(crate) fn finite_numbers(s: &str, n: usize) -> Option<Vec<f64>> {
    let v: Vec<f64> = s
        .split(',')
        .map(|p| p.trim().parse::<f64>())
        .collect::<Result<_, _>>()
        .ok()?;
    (v.len() == n && v.iter().all(|c| c.is_finite())).then_some(v)
}

fn parse_vec3(s: &str) -> Result<Vector3<f64>, String> {
    let v = finite_numbers(s, 3)
        .ok_or_else(|| format!("{s:?}: expected three finite numbers x,y,z"))?;
    Ok(Vector3::new(v[0], v[1], v[2]))
}

pub fn render(args: &RenderArgs) -> Result<()> {
    let OpenRun {
        run: lr,
        data_path,
        downscale,
        data,
        ..
    } = args.run.open(args.view.downscale, false)?;
    let train = data.train_test_split().train;
    let base_k = data.views[*train.first().context("the dataset has no views")?].intrinsics;
    let (near, far) = nerf_train::depth_colour_range(&lr.model, &data, &train);
    let codes =
        nerf_train::ViewCodes::of_training_views(&lr.model, &data, args.view.appearance.into())?;
    let write_view = |dir: &Path, name: &str, c2w: &CameraToWorld, k: &Intrinsics| {
        let code = codes.as_ref().map(|c| c.code(c2w));
        let r = lr
            .model
            .render_view_with_code(c2w, k, downscale, code.as_deref())?;
        write_png(&dir.join(format!("{name}.png")), &r.rgb)?;
        if args.depth {
            write_png(
                &dir.join(format!("{name}_depth.png")),
                &depth_colours(&r.depth, near, far),
            )?;
        }
        Ok::<_, anyhow::Error>(r)
    };
    if let Some(pose_path) = &args.pose {
        let pf = PoseFile::read(pose_path)?;
        let c2w = pf.pose(pose_path)?;
        let k = pf.intrinsics(&base_k, pose_path)?;
        crate::files::create_dir(&args.out)?;
        let stem = pose_path
            .file_stem()
            .map_or("pose".into(), |s| s.to_string_lossy().into_owned());
        let r = write_view(&args.out, &stem, &c2w, &k)?;
        println!(
            "{}: {}x{} in {:.2} s",
            args.out.join(format!("{stem}.png")).display(),
            k.width,
            k.height,
            r.seconds
        );
        return Ok(());
    }
    if let Some(file) = &args.path {
        let cp = CameraPathFile::read(file)?;
        let poses = cp.frames(file)?;
        let k = cp.intrinsics(args.view.downscale.unwrap_or(1));
        let what = format!("{}, {} frames", file.display(), poses.len());
        return write_frames(args, &poses, &k, 0..poses.len(), &what, &write_view);
    }
    if args.orbit {
        let bounds = (data.near, data.far);
        return render_path(args, &lr, &data, &train, &base_k, bounds, &write_view);
    }
    crate::files::create_dir(&args.out)?;
    let views = data.split(&args.view.split, &data_path)?;
    for &i in views.iter().take(args.views.max(1)) {
        let v = &data.views[i];
        let name = format!("{}_{i:03}", args.view.split);
        let r = write_view(&args.out, &name, &v.c2w, &v.intrinsics)?;
        println!(
            "{}: {}x{} in {:.2} s ({:.0} rays/s)",
            args.out.join(format!("{name}.png")).display(),
            v.intrinsics.width,
            v.intrinsics.height,
            r.seconds,
            r.rays as f64 / r.seconds
        );
    }
    Ok(())
}

type ViewWriter<'a> = dyn Fn(&Path, &str, &CameraToWorld, &Intrinsics) -> Result<Rendered> + 'a;

#[allow(clippy::too_many_arguments)]
fn render_path(
    args: &RenderArgs,
    lr: &TrainedRun,
    data: &Dataset,
    train: &[usize],
    k: &Intrinsics,
    (near, far): (f64, f64),
    write_view: &ViewWriter<'_>,
) -> Result<()> {
    let total = args
        .frames
        .check(args.total)
        .context("--frames and --total")?;
    let request = PathRequest {
        motion: args.motion,
        frames: total,
        elevation_deg: args.elevation.map(|phi| -phi),
        radius: args.radius,
        target: args.target.map(Point3::from),
        up: args.up,
    };
    let cameras: Vec<CameraToWorld> = train.iter().map(|&i| data.views[i].c2w).collect();
    let path = video_path(lr.model.config().scene, &request, &cameras, near, far)
        .context("the video path")?;
    let range = args.frames.start..args.frames.end;
    write_frames(args, &path.poses, k, range, &path.description, write_view)
}

/// Renders frames `range` of `poses` into --out (a folder, or a GIF's or MP4's `_frames`
/// folder and, once every frame exists, the animation), each frame with its pose file; the
/// whole path also as a nerfstudio `camera_path.json` beside the frames.
fn write_frames(
    args: &RenderArgs,
    poses: &[CameraToWorld],
    k: &Intrinsics,
    range: std::ops::Range<usize>,
    description: &str,
    write_view: &ViewWriter<'_>,
) -> Result<()> {
    let total = poses.len();
    nerf_video::check_ffmpeg(&args.out).context("--out")?;
    nerf_video::check_fps(args.fps).context("--fps")?;
    let frames = Frames::for_output(&args.out, total);
    crate::files::create_dir(&frames.dir)?;
    CameraPathFile::new(poses, k, args.fps).write(&frames.dir.join("camera_path.json"))?;
    let bar = crate::progress::bar(range.len() as u64, "rendering the path");
    let mut seconds = 0.0;
    for (i, pose) in poses.iter().enumerate().take(range.end).skip(range.start) {
        let name = Frames::stem(i);
        let r = write_view(&frames.dir, &name, pose, k)?;
        PoseFile::new(pose, k).write(&frames.dir.join(format!("{name}.json")))?;
        seconds += r.seconds;
        bar.inc(1);
    }
    bar.finish_and_clear();
    println!(
        "rendered frames {}..{} of {total} ({}x{}, {description}) in {seconds:.1} s into {}",
        range.start,
        range.end,
        k.width,
        k.height,
        frames.dir.display()
    );
    match frames.finish(&args.out, args.fps, args.depth)? {
        Finished::Frames => {}
        Finished::Incomplete(present) => println!(
            "{} of {total} frames exist: the animation is written by the call that completes them",
            present.max(range.len())
        ),
        Finished::Gif => println!("wrote {} ({total} frames)", args.out.display()),
        Finished::Mp4(depth) => {
            let fps = args.fps;
            println!(
                "wrote {} ({total} frames, H.264, {fps} fps)",
                args.out.display()
            );
            if let Some(depth) = depth {
                println!("wrote {} (depth)", depth.display());
            }
        }
    }
    Ok(())
}
