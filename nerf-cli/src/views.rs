//! `nerf import-weights`, `nerf render`, `nerf eval` and `nerf metrics`: a run's networks on
//! a dataset's views, novel paths and single poses.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use ndarray::{Array2, Array3, s};
use nerf_colmap::{CameraFields, Dataset, LoadOptions};
use nerf_mlp::Mlp;
use nerf_pose::nalgebra::{Matrix4, Point3, Vector3};
use nerf_pose::{CameraToWorld, Intrinsics, OrbitConfig};
use serde::{Deserialize, Serialize};

use crate::files::{write_atomically, write_png};
use nerf_model::{Model, ModelConfig, Rendered, checkpoint_path};
use nerf_train::TrainState;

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
    let model = Model::new(ModelConfig::original(), coarse, Some(fine), 0)?;
    model.save(&checkpoint_path(&args.out))?;
    println!(
        "wrote {} (original NeRF: 8x256 coarse and fine, near 2, far 6, 64 + 128 samples, white background, pixel corners)",
        checkpoint_path(&args.out).display()
    );
    Ok(())
}

/// A run's model with what it was trained on (when `nerf train` made it).
pub(crate) struct LoadedRun {
    pub(crate) model: Model,
    state: Option<TrainState>,
}

pub(crate) fn load_run(dir: &Path) -> Result<LoadedRun> {
    let saved = Model::load_checkpoint(&checkpoint_path(dir))?;
    let state = TrainState::from_json(&saved.train).ok();
    Ok(LoadedRun {
        model: saved.model,
        state,
    })
}

impl LoadedRun {
    /// `--data`, else the dataset the run was trained on.
    pub(crate) fn data_path(&self, data: Option<&PathBuf>) -> Result<PathBuf> {
        match (data, &self.state) {
            (Some(d), _) => Ok(d.clone()),
            (None, Some(s)) => Ok(s.data.clone()),
            (None, None) => bail!("--data is required: this run does not record its dataset"),
        }
    }

    /// `--downscale`, else the training downscale (1 for imported weights).
    pub(crate) fn downscale(&self, downscale: Option<u32>) -> u32 {
        downscale
            .or(self.state.as_ref().map(|s| s.config.schedule.downscale))
            .unwrap_or(1)
            .max(1)
    }

    fn preset(&self) -> String {
        self.state
            .as_ref()
            .map_or_else(|| "imported".into(), |s| s.config.preset.to_string())
    }

    fn steps(&self) -> u64 {
        self.state.as_ref().map_or(0, |s| s.step)
    }
}

fn load_dataset(path: &Path, downscale: u32, background: [f32; 3]) -> Result<Dataset> {
    let bar = crate::progress::bar(0, "loading cameras");
    let report = |done: usize, total: usize| {
        bar.set_length(total as u64);
        bar.set_position(done as u64);
    };
    let options = LoadOptions {
        downscale,
        background,
        progress: Some(&report),
        cameras_only: true,
    };
    let data = nerf_colmap::load(path, &options)?;
    bar.finish_and_clear();
    Ok(data)
}

/// The views of `split`: `test` and `train` as training splits them (the test split, else
/// every 8th view), any other name from the dataset.
fn split_of(data: &Dataset, path: &Path, split: &str) -> Result<Vec<usize>> {
    let nerf_colmap::TrainTestSplit { train, test } = data.train_test_split();
    let views = match split {
        "test" => test,
        "train" => train,
        other => data.splits.get(other).cloned().with_context(|| {
            format!(
                "{}: no split {other:?} (have {:?})",
                path.display(),
                data.splits.keys().collect::<Vec<_>>()
            )
        })?,
    };
    if views.is_empty() {
        bail!("{}: split {split:?} is empty", path.display());
    }
    Ok(views)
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
}

/// `render | ground truth | |error| x 4` side by side.
fn side_by_side(render: &Array3<f32>, truth: &Array3<f32>) -> Array3<f32> {
    let (h, w, _) = render.dim();
    let mut out = Array3::<f32>::zeros((h, 3 * w, 3));
    out.slice_mut(s![.., ..w, ..]).assign(render);
    out.slice_mut(s![.., w..2 * w, ..]).assign(truth);
    let err = (render - truth).mapv(|v| (4.0 * v.abs()).min(1.0));
    out.slice_mut(s![.., 2 * w.., ..]).assign(&err);
    out
}

pub fn eval(args: &EvalArgs) -> Result<()> {
    let mut lr = load_run(&args.run)?;
    if args.dense {
        match lr.model.marcher_mut() {
            Some(m) => m.set_dense(true),
            None => bail!("--dense: this run does not march through an occupancy grid"),
        }
    }
    let data_path = lr.data_path(args.data.as_ref())?;
    let downscale = lr.downscale(args.downscale);
    let bg = lr.model.config().background;
    let data = load_dataset(&data_path, downscale, bg)?;
    let mut views = split_of(&data, &data_path, &args.split)?;
    if let Some(k) = args.limit {
        views.truncate(k.max(1));
    }
    let out = args.out.clone().unwrap_or_else(|| args.run.join("eval"));
    std::fs::create_dir_all(&out).with_context(|| format!("{}: cannot create", out.display()))?;
    let bar = crate::progress::bar(views.len() as u64, "evaluating");
    let report = nerf_train::evaluate_with(&lr.model, &data, &views, downscale, |v, r, gt| {
        write_png(
            &out.join(format!("{}_{:03}.png", args.split, v.view)),
            &side_by_side(&r.rgb, gt),
        )?;
        bar.inc(1);
        bar.set_message(format!("view {}: PSNR {:.2} dB", v.view, v.psnr));
        Ok(())
    })?;
    bar.finish_and_clear();
    let rows: Vec<serde_json::Value> = report
        .views
        .iter()
        .map(|v| {
            serde_json::json!({
                "view": v.view,
                "image": v.image,
                "psnr": finite_or_string(v.psnr),
                "ssim": v.ssim,
                "seconds": v.seconds,
            })
        })
        .collect();
    let k = &data.views[views[0]].intrinsics;
    let json = serde_json::json!({
        "run": args.run,
        "data": data_path,
        "split": args.split,
        "preset": lr.preset(),
        "steps": lr.steps(),
        "downscale": downscale,
        "occupancy_grid": lr.model.marcher().map(|m| !m.dense()),
        "width": k.width,
        "height": k.height,
        "views": rows.len(),
        "mean_psnr": report.mean_psnr(),
        "mean_ssim": report.mean_ssim(),
        "seconds_per_image": report.seconds_per_image(),
        "rays_per_second": report.rays_per_second(),
        "images": rows,
    });
    let path = out.join("metrics.json");
    write_atomically(&path, serde_json::to_string_pretty(&json)?.as_bytes())?;
    println!(
        "{} views of {:?} at {}x{}: mean PSNR {:.2} dB, mean SSIM {:.4}, {:.2} s per image; wrote {} and side-by-side images (render | truth | error x4)",
        rows.len(),
        args.split,
        k.width,
        k.height,
        report.mean_psnr().unwrap_or(f64::NAN),
        report.mean_ssim().unwrap_or(f64::NAN),
        report.seconds_per_image(),
        path.display()
    );
    Ok(())
}

/// JSON cannot hold infinity: identical images report `"inf"`.
fn finite_or_string(v: f64) -> serde_json::Value {
    if v.is_finite() {
        serde_json::json!(v)
    } else {
        serde_json::json!(v.to_string())
    }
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
    if a.dim() != b.dim() {
        bail!(
            "{} is {}x{} but {} is {}x{}",
            args.a.display(),
            a.dim().1,
            a.dim().0,
            args.b.display(),
            b.dim().1,
            b.dim().0
        );
    }
    let report = serde_json::json!({
        "mse": nerf_metrics::mse(&a.view(), &b.view())?,
        "psnr": finite_or_string(nerf_metrics::psnr(&a.view(), &b.view())?),
        "ssim": nerf_metrics::ssim(&a.view(), &b.view())
            .with_context(|| format!("{} and {}", args.a.display(), args.b.display()))?,
    });
    println!("{}", serde_json::to_string_pretty(&report)?);
    Ok(())
}

/// A single camera for `--pose`: a camera-to-world matrix (OpenGL axes, as transforms.json)
/// and optionally its intrinsics (`camera_angle_x` or `fl_x`, `w`, `h`, ...); missing
/// intrinsics come from the run's dataset.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct PoseFile {
    pub transform_matrix: [[f64; 4]; 4],
    #[serde(flatten)]
    pub camera: CameraFields,
}

impl PoseFile {
    pub fn new(c2w: &CameraToWorld, k: &Intrinsics) -> Self {
        let m = c2w.to_matrix();
        Self {
            transform_matrix: std::array::from_fn(|r| std::array::from_fn(|c| m[(r, c)])),
            camera: CameraFields {
                fl_x: Some(k.fx),
                fl_y: Some(k.fy),
                cx: Some(k.cx),
                cy: Some(k.cy),
                w: Some(k.width),
                h: Some(k.height),
                ..CameraFields::default()
            },
        }
    }

    fn read(path: &Path) -> Result<Self> {
        let text = std::fs::read_to_string(path)
            .with_context(|| format!("{}: cannot read", path.display()))?;
        serde_json::from_str(&text).with_context(|| {
            format!(
                "{}: expected {{\"transform_matrix\": 4x4, optional camera_angle_x / fl_x, w, h}}",
                path.display()
            )
        })
    }

    fn pose(&self, path: &Path) -> Result<CameraToWorld> {
        let m = Matrix4::from_fn(|r, c| self.transform_matrix[r][c]);
        CameraToWorld::from_matrix_reorthonormalized(&m, nerf_pose::DEFAULT_RIGID_TOLERANCE)
            .with_context(|| format!("{}: transform_matrix", path.display()))
    }

    /// The intrinsics, defaults from `base` (scaled when only the size is given).
    fn intrinsics(&self, base: &Intrinsics) -> Intrinsics {
        let c = &self.camera;
        let w = c.w.unwrap_or(base.width);
        let h = c.h.unwrap_or(base.height);
        let sx = f64::from(w) / f64::from(base.width);
        let fx = c
            .fl_x
            .or(c
                .camera_angle_x
                .map(|a| 0.5 * f64::from(w) / (0.5 * a).tan()))
            .unwrap_or(base.fx * sx);
        let fy = c.fl_y.unwrap_or(fx);
        Intrinsics::pinhole(
            fx,
            fy,
            c.cx.unwrap_or(0.5 * f64::from(w)),
            c.cy.unwrap_or(0.5 * f64::from(h)),
            w,
            h,
        )
    }
}

/// Which frames of a path to render: `N` (all of N) or `A..B` (a slice of `--total`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Frames {
    pub start: usize,
    pub end: usize,
    pub total: Option<usize>,
}

pub fn parse_frames(s: &str) -> Result<Frames, String> {
    if let Some((a, b)) = s.split_once("..") {
        let a: usize = a
            .trim()
            .parse()
            .map_err(|_| format!("{s:?}: expected A..B"))?;
        let b: usize = b
            .trim()
            .parse()
            .map_err(|_| format!("{s:?}: expected A..B"))?;
        if b <= a {
            return Err(format!("{s:?}: the slice is empty"));
        }
        Ok(Frames {
            start: a,
            end: b,
            total: None,
        })
    } else {
        let n: usize = s
            .trim()
            .parse()
            .map_err(|_| format!("{s:?}: expected N or A..B"))?;
        if n == 0 {
            return Err("--frames 0: nothing to render".into());
        }
        Ok(Frames {
            start: 0,
            end: n,
            total: Some(n),
        })
    }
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
    /// How many views of the split.
    #[arg(long, default_value_t = 1)]
    pub(crate) views: usize,
    /// Render a 360-degree orbit instead (the original's video path).
    #[arg(long)]
    pub(crate) orbit: bool,
    /// Orbit frames: N, or a slice A..B of --total frames (split a long video across machines:
    /// each writes its PNG frames; whoever completes the set also writes the GIF).
    #[arg(long, default_value = "40", value_parser = parse_frames)]
    pub(crate) frames: Frames,
    /// Frames of the whole path when --frames is a slice.
    #[arg(long, default_value_t = 40)]
    pub(crate) total: usize,
    /// Orbit elevation as the original's phi: -30 looks down from 30 degrees above.
    #[arg(long, default_value_t = -30.0, allow_hyphen_values = true)]
    pub(crate) elevation: f64,
    /// Orbit radius (default: the training cameras' mean distance from the target).
    #[arg(long)]
    pub(crate) radius: Option<f64>,
    /// The point the orbit looks at.
    #[arg(long, default_value = "0,0,0", value_parser = parse_vec3, allow_hyphen_values = true)]
    pub(crate) target: Vector3<f64>,
    /// World up of the orbit (Blender scenes and colmap2nerf output: +z).
    #[arg(long, default_value = "0,0,1", value_parser = parse_vec3, allow_hyphen_values = true)]
    pub(crate) up: Vector3<f64>,
    /// Render one novel view from a pose JSON ({"transform_matrix": ..., optional intrinsics}).
    #[arg(long)]
    pub(crate) pose: Option<PathBuf>,
    /// Also write colour-mapped depth maps.
    #[arg(long)]
    pub(crate) depth: bool,
    /// Downscale factor (default: the training one).
    #[arg(long)]
    pub(crate) downscale: Option<u32>,
    /// Output: a folder, or for --orbit a .gif (frames go to a folder beside it).
    #[arg(long)]
    pub(crate) out: PathBuf,
}

fn parse_vec3(s: &str) -> Result<Vector3<f64>, String> {
    let v: Vec<f64> = s
        .split(',')
        .map(|p| p.trim().parse::<f64>())
        .collect::<Result<_, _>>()
        .map_err(|_| format!("{s:?}: expected x,y,z"))?;
    match v.as_slice() {
        [x, y, z] if v.iter().all(|c| c.is_finite()) => Ok(Vector3::new(*x, *y, *z)),
        _ => Err(format!("{s:?}: expected three finite numbers x,y,z")),
    }
}

/// Depth as a turbo colour map: near red, far blue, nothing hit white.
pub fn depth_colours(depth: &Array2<f32>, near: f32, far: f32) -> Array3<f32> {
    Array3::from_shape_fn((depth.nrows(), depth.ncols(), 3), |(y, x, c)| {
        let d = depth[[y, x]];
        if d <= 0.0 {
            return 1.0;
        }
        let t = 1.0 - f64::from(((d - near) / (far - near)).clamp(0.0, 1.0));
        let rgb = colorous::TURBO.eval_continuous(t);
        f32::from([rgb.r, rgb.g, rgb.b][c]) / 255.0
    })
}

pub fn render(args: &RenderArgs) -> Result<()> {
    let lr = load_run(&args.run)?;
    let data_path = lr.data_path(args.data.as_ref())?;
    let downscale = lr.downscale(args.downscale);
    let data = load_dataset(&data_path, downscale, lr.model.config().background)?;
    let train = data.train_test_split().train;
    let base_k = data.views[*train.first().context("the dataset has no views")?].intrinsics;
    let (near, far) = lr.model.world_bounds();
    let write_view = |dir: &Path, name: &str, c2w: &CameraToWorld, k: &Intrinsics| {
        let r = lr.model.render_view(c2w, k, downscale)?;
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
        let k = pf.intrinsics(&base_k);
        std::fs::create_dir_all(&args.out)
            .with_context(|| format!("{}: cannot create", args.out.display()))?;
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
    if args.orbit {
        return render_orbit(args, &data, &train, &base_k, &write_view);
    }
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("{}: cannot create", args.out.display()))?;
    let views = split_of(&data, &data_path, &args.split)?;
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

fn render_orbit(
    args: &RenderArgs,
    data: &Dataset,
    train: &[usize],
    k: &Intrinsics,
    write_view: &ViewWriter<'_>,
) -> Result<()> {
    let total = args.frames.total.unwrap_or(args.total);
    if args.frames.end > total {
        bail!(
            "--frames {}..{} lies outside the {total} frames of the path (--total)",
            args.frames.start,
            args.frames.end
        );
    }
    let target = Point3::from(args.target);
    let radius = match args.radius {
        Some(r) => r,
        None => {
            train
                .iter()
                .map(|&i| (data.views[i].c2w.position() - target).norm())
                .sum::<f64>()
                / train.len() as f64
        }
    };
    let poses = nerf_pose::orbit(&OrbitConfig {
        frames: total,
        elevation_deg: -args.elevation,
        radius,
        target,
        up: args.up,
        start_azimuth_deg: 0.0,
    })?;
    let is_gif = args
        .out
        .extension()
        .is_some_and(|e| e.eq_ignore_ascii_case("gif"));
    let frames_dir = if is_gif {
        let stem = args
            .out
            .file_stem()
            .map_or("orbit".into(), |s| s.to_string_lossy().into_owned());
        args.out.with_file_name(format!("{stem}_frames"))
    } else {
        args.out.clone()
    };
    std::fs::create_dir_all(&frames_dir)
        .with_context(|| format!("{}: cannot create", frames_dir.display()))?;
    let bar = crate::progress::bar(
        (args.frames.end - args.frames.start) as u64,
        "rendering orbit",
    );
    let mut seconds = 0.0;
    for (i, pose) in poses
        .iter()
        .enumerate()
        .take(args.frames.end)
        .skip(args.frames.start)
    {
        let name = format!("frame_{i:04}");
        let r = write_view(&frames_dir, &name, pose, k)?;
        let json = serde_json::to_string_pretty(&PoseFile::new(pose, k))?;
        write_atomically(&frames_dir.join(format!("{name}.json")), json.as_bytes())?;
        seconds += r.seconds;
        bar.inc(1);
    }
    bar.finish_and_clear();
    let names: Vec<PathBuf> = (0..total)
        .map(|i| frames_dir.join(format!("frame_{i:04}.png")))
        .collect();
    let rendered = args.frames.end - args.frames.start;
    println!(
        "rendered frames {}..{} of {total} ({}x{}, radius {radius:.3}, phi {}) in {seconds:.1} s into {}",
        args.frames.start,
        args.frames.end,
        k.width,
        k.height,
        args.elevation,
        frames_dir.display()
    );
    if is_gif {
        if names.iter().all(|p| p.is_file()) {
            write_gif(&args.out, &names)?;
            println!("wrote {} ({total} frames)", args.out.display());
        } else {
            println!(
                "{} of {total} frames exist: the GIF is written by the call that completes them",
                names.iter().filter(|p| p.is_file()).count().max(rendered)
            );
        }
    }
    Ok(())
}

/// An animated GIF from PNG frames (10 frames per second, looping), written atomically.
pub fn write_gif(path: &Path, frames: &[PathBuf]) -> Result<()> {
    use image::codecs::gif::{GifEncoder, Repeat};
    let mut bytes = Vec::new();
    {
        let mut enc = GifEncoder::new_with_speed(&mut bytes, 10);
        enc.set_repeat(Repeat::Infinite)?;
        for f in frames {
            let img = image::open(f)
                .with_context(|| format!("{}: cannot read frame", f.display()))?
                .to_rgba8();
            let frame =
                image::Frame::from_parts(img, 0, 0, image::Delay::from_numer_denom_ms(100, 1));
            enc.encode_frame(frame)
                .with_context(|| format!("{}: cannot encode", path.display()))?;
        }
    }
    write_atomically(path, &bytes)
}
