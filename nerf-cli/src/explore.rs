//! `nerf explore`: fly through a trained scene. A desktop window (minifb, X11) with WASD keys,
//! progressive rendering (a quarter-resolution preview while keys are held, refined to full
//! resolution when idle, cancelled when the pose changes), or a headless mode that applies
//! the same controller to a string of keys and writes one frame and pose per key.

use std::path::PathBuf;
use std::time::Instant;

use anyhow::{Context, Result, bail};
use nerf_pose::{Action, CameraToWorld, Flight, Intrinsics, Move, Turn};

use crate::files::write_png;
use nerf_colmap::{FlightRecorder, PoseFile};
use nerf_model::{Model, Rendered};

#[derive(Debug, clap::Args)]
pub struct ExploreArgs {
    /// The run, and the dataset whose first training camera starts the flight.
    #[command(flatten)]
    run: crate::runs::RunArgs,
    /// Headless: apply these keys in turn (w a s d q e, j l yaw, i k pitch, + - step, r reset)
    /// and write one frame and its pose JSON per key into --out.
    #[arg(long)]
    keys: Option<String>,
    /// Where headless frames (and P-key snapshots) go.
    #[arg(long, default_value = "explore")]
    out: PathBuf,
    /// Preview resolution divisor while keys are held.
    #[arg(long, default_value_t = 4)]
    preview: u32,
    /// Move step in scene units (default: 5% of the camera's distance from the origin).
    #[arg(long)]
    step: Option<f64>,
    /// Turn step in degrees.
    #[arg(long, default_value_t = 5.0)]
    turn: f64,
    /// Downscale factor of the rendered view (default: the training one).
    #[arg(long)]
    downscale: Option<u32>,
    /// Write the flight as a nerfstudio camera_path.json (for `nerf render --path`): every
    /// pose the camera takes, or with --keyframes only those marked with Space (a ' ' in
    /// --keys).
    #[arg(long, value_name = "FILE")]
    record: Option<PathBuf>,
    /// Record keyframes only (2 seconds apart when played; `nerf render --path` interpolates).
    #[arg(long, requires = "record")]
    keyframes: bool,
    /// Frames per second of the recorded path.
    #[arg(long, default_value_t = 24.0)]
    fps: f64,
}

/// Writes the flight `--record` asks for.
fn write_recording(rec: &FlightRecorder, args: &ExploreArgs, k: &Intrinsics) -> Result<()> {
    let Some(path) = &args.record else {
        return Ok(());
    };
    nerf_video::check_fps(args.fps).context("--fps")?;
    let Some(file) = rec.camera_path(k, args.fps) else {
        bail!(
            "--record {}: no keyframe was marked (Space in the window, ' ' in --keys); nothing written",
            path.display()
        );
    };
    file.write(path)?;
    println!(
        "recorded {} {} into {} ({:.1} s at {} fps; render it with nerf render --path)",
        rec.poses().len(),
        if rec.keyframes() {
            "keyframes"
        } else {
            "poses"
        },
        path.display(),
        file.seconds,
        args.fps
    );
    Ok(())
}

struct Setup {
    model: Model,
    /// For a model with appearance codes, the codes of views (each frame renders with one
    /// from its nearest training cameras', as `nerf render` does).
    codes: Option<nerf_train::ViewCodes>,
    flight: Flight,
    k: Intrinsics,
    downscale: u32,
}

impl Setup {
    fn render(&self, pose: &CameraToWorld, k: &Intrinsics, downscale: u32) -> Result<Rendered> {
        let code = self.codes.as_ref().map(|c| c.code(pose));
        Ok(self
            .model
            .render_view_with_code(pose, k, downscale, code.as_deref())?)
    }
}

fn setup(args: &ExploreArgs) -> Result<Setup> {
    let open = args.run.open(args.downscale, false)?;
    let (data, downscale) = (open.data, open.downscale);
    let model = open.run.model;
    let train_views = data.train_test_split().train;
    let first = &data.views[*train_views.first().context("the dataset has no views")?];
    let codes =
        nerf_train::ViewCodes::of_training_views(&model, &data, nerf_train::ViewAppearance::Auto)?;
    Ok(Setup {
        model,
        codes,
        flight: Flight::new(first.c2w, args.step, args.turn),
        k: first.intrinsics,
        downscale,
    })
}

pub fn run(args: &ExploreArgs) -> Result<()> {
    let mut s = setup(args)?;
    let mut recorder = FlightRecorder::new(args.keyframes);
    recorder.moved(&s.flight.pose);
    match &args.keys {
        Some(keys) => headless(args, &mut s, keys, &mut recorder)?,
        None => window(args, &mut s, &mut recorder)?,
    }
    write_recording(&recorder, args, &s.k)
}

fn headless(args: &ExploreArgs, s: &mut Setup, keys: &str, rec: &mut FlightRecorder) -> Result<()> {
    crate::files::create_dir(&args.out)?;
    let mut written = 0;
    for (i, c) in keys.chars().enumerate() {
        if c == ' ' {
            rec.mark(&s.flight.pose);
            continue;
        }
        let Some(action) = Action::from_key(c) else {
            bail!("--keys: {c:?} (key {i}) is not a key (w a s d q e j l i k + - r p, space)");
        };
        s.flight.apply(action);
        rec.moved(&s.flight.pose);
        let r = s.render(&s.flight.pose, &s.k, s.downscale)?;
        let name = format!("frame_{i:03}");
        write_png(&args.out.join(format!("{name}.png")), &r.rgb)?;
        PoseFile::new(&s.flight.pose, &s.k).write(&args.out.join(format!("{name}.json")))?;
        written += 1;
    }
    println!(
        "wrote {written} frames and poses to {} (step {:.3})",
        args.out.display(),
        s.flight.step
    );
    Ok(())
}

fn window(args: &ExploreArgs, s: &mut Setup, rec: &mut FlightRecorder) -> Result<()> {
    use minifb::{Key, KeyRepeat, Window, WindowOptions};
    let (w, h) = (s.k.width as usize, s.k.height as usize);
    let scale = (640 / w.max(1)).clamp(1, 8);
    let (ww, wh) = (w * scale, h * scale);
    let mut win = Window::new("nerf explore", ww, wh, WindowOptions::default()).map_err(|e| {
        // minifb's Display drops the reason (a library that would not load, no display...).
        let why = match &e {
            minifb::Error::WindowCreate(why) => format!("{e}: {why}"),
            _ => e.to_string(),
        };
        anyhow::anyhow!(
            "cannot open a window ({why}); the window needs an X display and the X11 client \
             libraries libX11.so.6 and libXcursor.so.1 (Debian: apt-get install libx11-6 \
             libxcursor1); without a display use --keys for the headless mode"
        )
    })?;
    win.set_target_fps(60);
    let mut buffer = vec![0u32; ww * wh];
    let preview_k = s.k.downscaled(args.preview.max(1));
    let mut refined = false;
    let mut fps = 0.0;
    let mut saved = 0;
    let bindings: [(Key, Action); 14] = [
        (Key::W, Action::Move(Move::Forward)),
        (Key::S, Action::Move(Move::Backward)),
        (Key::A, Action::Move(Move::Left)),
        (Key::D, Action::Move(Move::Right)),
        (Key::Q, Action::Move(Move::Down)),
        (Key::E, Action::Move(Move::Up)),
        (Key::Left, Action::Turn(Turn::Left)),
        (Key::Right, Action::Turn(Turn::Right)),
        (Key::Up, Action::Turn(Turn::Up)),
        (Key::Down, Action::Turn(Turn::Down)),
        (Key::Equal, Action::Faster),
        (Key::NumPadPlus, Action::Faster),
        (Key::Minus, Action::Slower),
        (Key::R, Action::Reset),
    ];
    let mut last_mouse: Option<(f32, f32)> = None;
    let mut first = true;
    while win.is_open() && !win.is_key_down(Key::Escape) {
        let mut changed = first;
        first = false;
        for (key, action) in bindings {
            let pressed = if action.repeats() {
                win.is_key_down(key)
            } else {
                win.is_key_pressed(key, KeyRepeat::No)
            };
            if pressed {
                changed |= s.flight.apply(action);
            }
        }
        // Mouse drag turns (yaw with x, pitch with y).
        let mouse = win.get_mouse_pos(minifb::MouseMode::Clamp);
        if win.get_mouse_down(minifb::MouseButton::Left) {
            if let (Some((x0, y0)), Some((x1, y1))) = (last_mouse, mouse) {
                changed |= s.flight.drag(f64::from(x1 - x0), f64::from(y1 - y0), 0.3);
            }
            last_mouse = mouse;
        } else {
            last_mouse = None;
        }
        if win.is_key_pressed(Key::Space, KeyRepeat::No) {
            rec.mark(&s.flight.pose);
        }
        rec.moved(&s.flight.pose);
        let start = Instant::now();
        if changed {
            // Preview while moving.
            let r = s.render(
                &s.flight.pose,
                &preview_k,
                s.downscale * args.preview.max(1),
            )?;
            nerf_plot::to_0rgb(&r.rgb, ww, wh, &mut buffer);
            fps = 1.0 / start.elapsed().as_secs_f64().max(1e-6);
            refined = false;
        } else if !refined {
            // Idle: refine to full resolution, abandoned if a key goes down meanwhile.
            let pose = s.flight.pose;
            let r = s.render(&pose, &s.k, s.downscale)?;
            win.update();
            let interrupted = bindings.iter().any(|(k, _)| win.is_key_down(*k));
            if !interrupted {
                nerf_plot::to_0rgb(&r.rgb, ww, wh, &mut buffer);
                refined = true;
            }
        }
        if win.is_key_pressed(Key::P, KeyRepeat::No) {
            crate::files::create_dir(&args.out)?;
            let r = s.render(&s.flight.pose, &s.k, s.downscale)?;
            let path = args.out.join(format!("snapshot_{saved:03}.png"));
            write_png(&path, &r.rgb)?;
            PoseFile::new(&s.flight.pose, &s.k).write(&path.with_extension("json"))?;
            eprintln!("saved {}", path.display());
            saved += 1;
        }
        let p = s.flight.pose.position();
        let status = format!(
            "{fps:.1} fps  position ({:.2}, {:.2}, {:.2})  step {:.3}  [WASD QE move, arrows turn, +/- step, R reset, P save, Space keyframe, Esc quit]",
            p.x, p.y, p.z, s.flight.step
        );
        nerf_plot::status_line(&mut buffer, ww, wh, &status)?;
        win.update_with_buffer(&buffer, ww, wh)
            .map_err(|e| anyhow::anyhow!("window: {e}"))?;
    }
    Ok(())
}
