//! `nerf import-weights`, `nerf render`, `nerf eval` and `nerf metrics`: a run's networks on
//! a dataset's views, novel paths and single poses.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use nerf_colmap::{CameraPathFile, Dataset, PoseFile};
use nerf_pose::nalgebra::{Point3, Vector3};
use nerf_pose::{CameraToWorld, FrameRange, Intrinsics};
use nerf_render::{depth_colours, side_by_side};
use nerf_train::{Motion, PathRequest, TrainedRun, finite_or_string, video_path};

use crate::files::{write_atomically, write_png};
use nerf_model::{Model, Rendered, checkpoint_path};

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

#[derive(Debug, clap::Args)]
pub struct EvalArgs {
    /// The run folder.
    #[arg(long)]
    pub(crate) run: PathBuf,
    /// The dataset (default: the one the run was trained on).
    #[arg(long)]
    pub(crate) data: Option<PathBuf>,
    /// The split: test (held-out views, as training chose them), train, or any split name.
    #[arg(long, default_value = "test")]
    pub(crate) split: String,
    /// Evaluate only the first K views of the split.
    #[arg(long)]
    pub(crate) limit: Option<usize>,
    /// Downscale factor (default: the training one).
    #[arg(long)]
    pub(crate) downscale: Option<u32>,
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
    /// Runs with appearance codes: the code each view renders with: nearest, a blend of the
    /// codes of the 3 training cameras nearest the view (in position and direction; no pixel
    /// of the view is used); mean, the mean of the training images' codes (one look for all);
    /// auto, between the two as far as the training cameras' own codes are predicted by their
    /// neighbours' (leave-one-out; the weight is printed).
    #[arg(long, value_enum, default_value_t = AppearanceArg::Auto)]
    pub(crate) appearance: AppearanceArg,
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
    let mut lr = TrainedRun::open(&args.run)?;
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
    let data_path = lr.data_path(args.data.as_deref())?;
    let downscale = lr.downscale(args.downscale);
    let bg = lr.model.config().background;
    let data = crate::progress::load_run(&lr, &data_path, downscale, bg, true)?;
    let mut views = data.split(&args.split, &data_path)?;
    if let Some(k) = args.limit {
        views.truncate(k.max(1));
    }
    let out = args.out.clone().unwrap_or_else(|| args.run.join("eval"));
    crate::files::create_dir(&out)?;
    let bar = crate::progress::bar(views.len() as u64, "evaluating");
    let appearance = nerf_train::ViewAppearance::from(args.appearance);
    let codes = nerf_train::ViewCodes::of_training_views(&lr.model, &data, appearance)?;
    let weight = codes.as_ref().map(nerf_train::ViewCodes::weight);
    if let Some(w) = weight {
        println!(
            "appearance codes ({}): each view's code {w:.2} of the way from the mean code to its nearest training cameras' blend",
            appearance.name()
        );
    }
    let report = nerf_train::evaluate_appearance(
        &lr.model,
        &data,
        &views,
        downscale,
        codes.as_ref(),
        |v, r, gt| {
            write_png(
                &out.join(format!("{}_{:03}.png", args.split, v.view)),
                &side_by_side(&r.rgb, gt).context("the render and its truth differ in size")?,
            )?;
            bar.inc(1);
            bar.set_message(format!("view {}: PSNR {:.2} dB", v.view, v.psnr));
            Ok(())
        },
    )?;
    bar.finish_and_clear();
    let halves = match args.fit_appearance {
        Some(s) => Some(nerf_train::evaluate_halves(
            &mut lr.model,
            &data,
            &views,
            downscale,
            s,
        )?),
        None => None,
    };
    let k = &data.views[views[0]].intrinsics;
    let mut json = report.to_json(serde_json::json!({
        "run": args.run,
        "data": data_path,
        "split": args.split,
        "preset": lr.preset_name(),
        "steps": lr.steps(),
        "downscale": downscale,
        "occupancy_grid": lr.model.marcher().map(|m| !m.dense()),
        "appearance": lr.model.config().appearance.map(|_| appearance.name()),
        "appearance_weight": lr.model.config().appearance.map(|_| weight.unwrap_or(0.0)),
        "width": k.width,
        "height": k.height,
    }));
    if let Some(h) = &halves {
        json["right_half"] = h.to_json();
        println!("{h}");
    }
    let path = out.join("metrics.json");
    write_atomically(&path, serde_json::to_string_pretty(&json)?.as_bytes())?;
    println!(
        "{} view{} of {:?} at {}x{}, the model at step {}: mean PSNR {:.2} dB, mean SSIM {:.4}, {:.2} s per image; wrote {} and side-by-side images (render | truth | error x4)",
        report.views.len(),
        if report.views.len() == 1 { "" } else { "s" },
        args.split,
        k.width,
        k.height,
        lr.steps(),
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
    let a = nerf_colmap::read_image(&args.a, [1.0; 3])?;
    let b = nerf_colmap::read_image(&args.b, [1.0; 3])?;
    let s = nerf_metrics::compare(&a.view(), &b.view())
        .with_context(|| format!("{} and {}", args.a.display(), args.b.display()))?;
    let report =
        serde_json::json!({"mse": s.mse, "psnr": finite_or_string(s.psnr), "ssim": s.ssim});
    println!("{}", serde_json::to_string_pretty(&report)?);
    Ok(())
}

#[derive(Debug, clap::Args)]
pub struct RenderArgs {
    /// The run folder.
    #[arg(long)]
    pub(crate) run: PathBuf,
    /// The dataset whose cameras to use (default: the one the run was trained on).
    #[arg(long)]
    pub(crate) data: Option<PathBuf>,
    /// Render the dataset's views of this split (test, train, or a split name).
    #[arg(long, default_value = "test")]
    pub(crate) split: String,
    /// Runs with appearance codes: the code each view or frame renders with, as `nerf eval
    /// --appearance` (auto, nearest or mean; with nearest a path changes look as the photos
    /// did).
    #[arg(long, value_enum, default_value_t = AppearanceArg::Auto)]
    pub(crate) appearance: AppearanceArg,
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
    /// Downscale factor (default: the training one).
    #[arg(long)]
    pub(crate) downscale: Option<u32>,
    /// Output: a folder, or for a path (--orbit, --path) a .gif or an .mp4 (H.264, through
    /// the ffmpeg program; with --depth also NAME_depth.mp4); frames go to a folder beside it.
    #[arg(long)]
    pub(crate) out: PathBuf,
    /// Frames per second of a path's GIF, video and camera_path.json.
    #[arg(long, default_value_t = 10.0)]
    pub(crate) fps: f64,
}

/// What a path is written as besides its frames.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Animation {
    None,
    Gif,
    Mp4,
}

impl Animation {
    fn of(path: &Path) -> Self {
        match path
            .extension()
            .and_then(|e| e.to_str())
            .map(str::to_ascii_lowercase)
            .as_deref()
        {
            Some("gif") => Self::Gif,
            Some("mp4") => Self::Mp4,
            _ => Self::None,
        }
    }
}

/// Fails early, before any frame is rendered, when a video needs ffmpeg and there is none.
fn check_ffmpeg(out: &Path) -> Result<()> {
    let found = std::process::Command::new("ffmpeg")
        .arg("-version")
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .status()
        .is_ok_and(|s| s.success());
    if !found {
        bail!(
            "--out {}: writing MP4 needs the ffmpeg program, which is not on PATH (Debian/Ubuntu: sudo apt-get install ffmpeg, the `ffmpeg` package); or write a .gif instead",
            out.display()
        );
    }
    Ok(())
}

/// Encodes `frames_dir/frame_%04d{suffix}.png` as H.264 MP4 at `fps` into `out`, atomically
/// (ffmpeg writes a temporary sibling, renamed when it succeeds).
fn write_mp4(out: &Path, frames_dir: &Path, suffix: &str, fps: f64) -> Result<()> {
    let tmp = out.with_file_name(
        nerf_fs::temporary_prefix(
            &out.file_name()
                .map_or("video.mp4".into(), |n| n.to_string_lossy().into_owned()),
        ) + ".mp4",
    );
    let output = std::process::Command::new("ffmpeg")
        .args([
            "-y",
            "-loglevel",
            "error",
            "-framerate",
            &fps.to_string(),
            "-start_number",
            "0",
            "-i",
        ])
        .arg(frames_dir.join(format!("frame_%04d{suffix}.png")))
        // H.264 needs even sizes; yuv420p plays everywhere.
        .args([
            "-vf",
            "pad=ceil(iw/2)*2:ceil(ih/2)*2",
            "-c:v",
            "libx264",
            "-pix_fmt",
            "yuv420p",
            "-movflags",
            "+faststart",
        ])
        .arg(&tmp)
        .output()
        .with_context(|| format!("{}: cannot run ffmpeg", out.display()))?;
    if !output.status.success() {
        let _ = std::fs::remove_file(&tmp);
        bail!(
            "{}: ffmpeg failed: {}",
            out.display(),
            String::from_utf8_lossy(&output.stderr).trim()
        );
    }
    std::fs::rename(&tmp, out).with_context(|| format!("{}: cannot write", out.display()))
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
    let lr = TrainedRun::open(&args.run)?;
    let data_path = lr.data_path(args.data.as_deref())?;
    let downscale = lr.downscale(args.downscale);
    let data = crate::progress::load_run(
        &lr,
        &data_path,
        downscale,
        lr.model.config().background,
        true,
    )?;
    let train = data.train_test_split().train;
    let base_k = data.views[*train.first().context("the dataset has no views")?].intrinsics;
    let (near, far) = nerf_train::depth_colour_range(&lr.model, &data, &train);
    let codes = nerf_train::ViewCodes::of_training_views(&lr.model, &data, args.appearance.into())?;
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
        let k = cp.intrinsics(args.downscale.unwrap_or(1));
        let what = format!("{}, {} frames", file.display(), poses.len());
        return write_frames(args, &poses, &k, 0..poses.len(), &what, &write_view);
    }
    if args.orbit {
        let bounds = (data.near, data.far);
        return render_path(args, &lr, &data, &train, &base_k, bounds, &write_view);
    }
    crate::files::create_dir(&args.out)?;
    let views = data.split(&args.split, &data_path)?;
    for &i in views.iter().take(args.views.max(1)) {
        let v = &data.views[i];
        let name = format!("{}_{i:03}", args.split);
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

/// Renders frames `range` of `poses` into --out (a folder, or a GIF's `_frames` folder and,
/// once every frame exists, the GIF), each frame with its pose file; the whole path also as
/// a nerfstudio `camera_path.json` beside the frames.
fn write_frames(
    args: &RenderArgs,
    poses: &[CameraToWorld],
    k: &Intrinsics,
    range: std::ops::Range<usize>,
    description: &str,
    write_view: &ViewWriter<'_>,
) -> Result<()> {
    let total = poses.len();
    let animation = Animation::of(&args.out);
    if animation == Animation::Mp4 {
        check_ffmpeg(&args.out)?;
    }
    if !(args.fps.is_finite() && args.fps > 0.0) {
        bail!("--fps {}: use a positive number", args.fps);
    }
    let frames_dir = if animation != Animation::None {
        let stem = args
            .out
            .file_stem()
            .map_or("orbit".into(), |s| s.to_string_lossy().into_owned());
        args.out.with_file_name(format!("{stem}_frames"))
    } else {
        args.out.clone()
    };
    crate::files::create_dir(&frames_dir)?;
    CameraPathFile::new(poses, k, args.fps).write(&frames_dir.join("camera_path.json"))?;
    let bar = crate::progress::bar(range.len() as u64, "rendering the path");
    let mut seconds = 0.0;
    for (i, pose) in poses.iter().enumerate().take(range.end).skip(range.start) {
        let name = format!("frame_{i:04}");
        let r = write_view(&frames_dir, &name, pose, k)?;
        PoseFile::new(pose, k).write(&frames_dir.join(format!("{name}.json")))?;
        seconds += r.seconds;
        bar.inc(1);
    }
    bar.finish_and_clear();
    let names: Vec<PathBuf> = (0..total)
        .map(|i| frames_dir.join(format!("frame_{i:04}.png")))
        .collect();
    let rendered = range.len();
    println!(
        "rendered frames {}..{} of {total} ({}x{}, {description}) in {seconds:.1} s into {}",
        range.start,
        range.end,
        k.width,
        k.height,
        frames_dir.display()
    );
    if animation == Animation::None {
        return Ok(());
    }
    if !names.iter().all(|p| p.is_file()) {
        println!(
            "{} of {total} frames exist: the animation is written by the call that completes them",
            names.iter().filter(|p| p.is_file()).count().max(rendered)
        );
        return Ok(());
    }
    if animation == Animation::Gif {
        write_gif(&args.out, &names, args.fps)?;
        println!("wrote {} ({total} frames)", args.out.display());
        return Ok(());
    }
    write_mp4(&args.out, &frames_dir, "", args.fps)?;
    println!(
        "wrote {} ({total} frames, H.264, {} fps)",
        args.out.display(),
        args.fps
    );
    if args.depth {
        let stem = args
            .out
            .file_stem()
            .map_or("video".into(), |s| s.to_string_lossy().into_owned());
        let depth = args.out.with_file_name(format!("{stem}_depth.mp4"));
        write_mp4(&depth, &frames_dir, "_depth", args.fps)?;
        println!("wrote {} (depth)", depth.display());
    }
    Ok(())
}

/// An animated GIF from PNG frames (`fps` frames per second, looping), written atomically.
pub fn write_gif(path: &Path, frames: &[PathBuf], fps: f64) -> Result<()> {
    use image::codecs::gif::{GifEncoder, Repeat};
    let mut bytes = Vec::new();
    {
        let mut enc = GifEncoder::new_with_speed(&mut bytes, 10);
        enc.set_repeat(Repeat::Infinite)?;
        for f in frames {
            let img = image::open(f)
                .with_context(|| format!("{}: cannot read frame", f.display()))?
                .to_rgba8();
            let frame = image::Frame::from_parts(
                img,
                0,
                0,
                image::Delay::from_numer_denom_ms((1000.0 / fps).round() as u32, 1),
            );
            enc.encode_frame(frame)
                .with_context(|| format!("{}: cannot encode", path.display()))?;
        }
    }
    write_atomically(path, &bytes)
}
