//! One page's WebSocket: its camera, what it shows, and the progressive rendering loop.

use std::net::{SocketAddr, TcpStream};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use nerf_pose::{CameraToWorld, Intrinsics, Move, Orbit};
use serde_json::json;
use tungstenite::protocol::WebSocketConfig;
use tungstenite::{Message, WebSocket};

use crate::frame::{self, Mode};
use crate::protocol::{self, MAX_MESSAGE, Request};
use crate::scene::Scene;

/// How long the camera must stand still before the full-size frame is rendered.
const SETTLE: Duration = Duration::from_millis(120);
/// Previews are at least this many times smaller on each side ...
const PREVIEW_DIVISOR: u32 = 4;
/// ... and smaller still where the model renders slowly, so that one takes about this long.
const PREVIEW_SECONDS: f64 = 0.15;
/// The smallest a preview gets: this many times smaller on each side.
const MAX_PREVIEW_DIVISOR: u32 = 32;
/// A page that does not take a frame within this long is dropped.
const WRITE_TIMEOUT: Duration = Duration::from_secs(5);
/// How long a read waits for the next message.
const POLL: Duration = Duration::from_millis(10);
/// Frames per second of a camera path played in the page.
const PLAY_FPS: f64 = 10.0;
/// The most keyframes read from a camera_path.json.
const MAX_KEYFRAMES: usize = 2000;

/// A camera path being played.
struct Playback {
    frames: Vec<CameraToWorld>,
    start: Instant,
    shown: usize,
}

/// A page's view.
struct View {
    orbit: Orbit,
    fov_deg: f64,
    width: u32,
    height: u32,
    mode: Mode,
    frustums: bool,
    /// Exact intrinsics of a training camera jumped to (until the camera moves).
    exact: Option<(usize, Intrinsics)>,
    keyframes: Vec<CameraToWorld>,
    playing: Option<Playback>,
    /// How much smaller previews are, from the rate the last frames rendered at.
    preview_divisor: u32,
    /// Rays per second of the last full-size frame (the renderer's throughput).
    rays_per_second: Option<f64>,
}

impl View {
    fn reset(scene: &Scene) -> Self {
        let k = scene.intrinsics();
        let distance = (scene.start.position() - scene.target).norm().max(1e-6);
        let orbit = Orbit::from_pose(&scene.start, distance, &scene.up)
            .or_else(|_| Orbit::from_pose(&scene.start, 1.0, &nerf_pose::nalgebra::Vector3::z()));
        let orbit = orbit.unwrap_or(Orbit {
            target: scene.target,
            distance,
            yaw: 0.0,
            pitch: 0.3,
            up: scene.up,
            start_distance: distance,
        });
        Self {
            orbit,
            fov_deg: (2.0 * (0.5 * f64::from(k.height) / k.fy).atan()).to_degrees(),
            width: k.width,
            height: k.height,
            mode: Mode::Rgb,
            frustums: false,
            exact: None,
            keyframes: Vec::new(),
            playing: None,
            preview_divisor: PREVIEW_DIVISOR,
            rays_per_second: None,
        }
    }

    fn pose(&self, scene: &Scene) -> CameraToWorld {
        if let Some(p) = &self.playing {
            return p.frames[p.shown];
        }
        match self.exact {
            Some((i, _)) => scene.cameras[i].c2w,
            None => self.orbit.pose(),
        }
    }

    /// Continues orbiting from `c2w` (a camera jumped to, the end of a path played).
    fn orbit_from(&mut self, scene: &Scene, c2w: &CameraToWorld) {
        let distance = (c2w.position() - scene.target).norm().max(1e-6);
        if let Ok(o) = Orbit::from_pose(c2w, distance, &scene.up) {
            self.orbit = Orbit {
                start_distance: self.orbit.start_distance,
                ..o
            };
        }
    }

    /// Advances a path being played; whether the frame changed, and whether it ended.
    fn advance(&mut self, scene: &Scene) -> (bool, bool) {
        let Some(p) = &mut self.playing else {
            return (false, false);
        };
        let i = (p.start.elapsed().as_secs_f64() * PLAY_FPS) as usize;
        if i < p.frames.len() {
            let changed = i != p.shown;
            p.shown = i;
            return (changed, false);
        }
        let last = p.frames[p.frames.len() - 1];
        self.playing = None;
        self.orbit_from(scene, &last);
        (true, true)
    }

    fn intrinsics(&self, divisor: u32) -> Intrinsics {
        let (w, h) = match self.exact {
            Some((_, k)) => (k.width, k.height),
            None => (self.width, self.height),
        };
        let (w, h) = ((w / divisor).max(8), (h / divisor).max(8));
        match self.exact {
            Some((_, k)) if divisor == 1 => k,
            Some((_, k)) => k.downscaled(divisor),
            None => {
                let fy = 0.5 * f64::from(h) / (0.5 * self.fov_deg.to_radians()).tan();
                Intrinsics::pinhole(fy, fy, f64::from(w) / 2.0, f64::from(h) / 2.0, w, h)
            }
        }
    }
}

fn hello(scene: &Scene, view: &View) -> String {
    let cameras: Vec<_> = scene
        .cameras
        .iter()
        .map(
            |c| json!({"name": c.name, "width": c.intrinsics.width, "height": c.intrinsics.height}),
        )
        .collect();
    json!({
        "type": "hello", "cameras": cameras, "info": scene.info(),
        "fov": view.fov_deg, "width": view.width, "height": view.height,
        "photos": scene.photos.iter().any(Option::is_some),
    })
    .to_string()
}

/// Applies one request; a text reply to send, if any.
fn apply(scene: &Scene, view: &mut View, request: Request) -> Option<String> {
    let leave_exact = |view: &mut View| {
        // A move stops a path being played, and continues from the frame shown.
        if let Some(p) = view.playing.take() {
            view.orbit_from(scene, &p.frames[p.shown]);
        }
        if let Some((i, _)) = view.exact.take() {
            view.orbit_from(scene, &scene.cameras[i].c2w);
        }
    };
    match request {
        Request::Orbit { dx, dy } => {
            leave_exact(view);
            view.orbit.rotate(dx, dy);
        }
        Request::Pan { dx, dy } => {
            leave_exact(view);
            view.orbit.pan(dx, dy);
        }
        Request::Zoom { factor } => {
            leave_exact(view);
            view.orbit.zoom(factor);
        }
        Request::Fly { key } => {
            leave_exact(view);
            let mv = match key.as_str() {
                "w" => Move::Forward,
                "s" => Move::Backward,
                "a" => Move::Left,
                "d" => Move::Right,
                "q" => Move::Down,
                _ => Move::Up,
            };
            let step = 0.05 * view.orbit.distance;
            let moved = nerf_pose::fly(&view.orbit.pose(), mv, step);
            let shift = moved.position() - view.orbit.pose().position();
            view.orbit.target += shift;
        }
        Request::Fov { degrees } => {
            leave_exact(view);
            view.fov_deg = degrees;
        }
        Request::Size { width, height } => {
            view.width = width;
            view.height = height;
        }
        Request::View { mode } => view.mode = Mode::from_name(&mode),
        Request::Frustums { show } => view.frustums = show,
        Request::Reset => {
            let keyframes = std::mem::take(&mut view.keyframes);
            *view = View {
                keyframes,
                preview_divisor: view.preview_divisor,
                rays_per_second: view.rays_per_second,
                width: view.width,
                height: view.height,
                mode: view.mode,
                frustums: view.frustums,
                ..View::reset(scene)
            };
        }
        Request::Jump { camera } => {
            view.playing = None;
            let Some(c) = scene.cameras.get(camera) else {
                return Some(error(format!("no camera {camera}")));
            };
            view.exact = Some((camera, c.intrinsics));
        }
        Request::Keyframe => {
            view.keyframes.push(view.pose(scene));
            return Some(json!({"type": "keyframes", "count": view.keyframes.len()}).to_string());
        }
        Request::ClearKeyframes => {
            view.keyframes.clear();
            return Some(json!({"type": "keyframes", "count": 0}).to_string());
        }
        Request::SavePath {
            seconds_per_keyframe,
        } => return Some(save_path(scene, view, seconds_per_keyframe.unwrap_or(2.0))),
        Request::LoadPath => return Some(load_path(scene, view)),
        Request::Play {
            seconds_per_keyframe,
        } => {
            leave_exact(view);
            return Some(play(view, seconds_per_keyframe.unwrap_or(2.0)));
        }
    }
    None
}

/// The text message that tells the page what went wrong.
fn error(message: impl std::fmt::Display) -> String {
    json!({"type": "error", "message": message.to_string()}).to_string()
}

/// The run's camera_path.json as the keyframes (its own cameras, and its field of view).
fn load_path(scene: &Scene, view: &mut View) -> String {
    let path = scene.run_dir.join("camera_path.json");
    if !path.is_file() {
        return error(format!(
            "no camera path in {}: add keyframes and save one first",
            scene.run_dir.display()
        ));
    }
    let file = match nerf_colmap::CameraPathFile::read(&path) {
        Ok(f) => f,
        Err(e) => return error(e),
    };
    let poses = (0..file.camera_path.len().min(MAX_KEYFRAMES))
        .map(|i| file.pose(i, &path))
        .collect::<Result<Vec<_>, _>>();
    match poses {
        Ok(poses) => {
            if let Some(first) = file.camera_path.first()
                && (5.0..=150.0).contains(&first.fov)
            {
                view.fov_deg = first.fov;
            }
            view.keyframes = poses;
            log::info!(
                "loaded {} keyframes from {}",
                view.keyframes.len(),
                path.display()
            );
            json!({"type": "keyframes", "count": view.keyframes.len(), "loaded": path.display().to_string()})
                .to_string()
        }
        Err(e) => error(e),
    }
}

/// Starts playing the keyframes, `seconds` apart, at [`PLAY_FPS`].
fn play(view: &mut View, seconds: f64) -> String {
    if view.keyframes.len() < 2 {
        return error("playing a camera path needs at least 2 keyframes");
    }
    let n = ((view.keyframes.len() - 1) as f64 * seconds * PLAY_FPS).round() as usize;
    match nerf_pose::resample_path(&view.keyframes, n.clamp(2, 100_000)) {
        Ok(frames) => {
            let count = frames.len();
            view.playing = Some(Playback {
                frames,
                start: Instant::now(),
                shown: 0,
            });
            json!({"type": "playing", "frames": count, "fps": PLAY_FPS}).to_string()
        }
        Err(e) => error(format!("the camera path: {e}")),
    }
}

fn save_path(scene: &Scene, view: &View, seconds: f64) -> String {
    if view.keyframes.len() < 2 {
        return error("a camera path needs at least 2 keyframes");
    }
    let mut recorder = nerf_colmap::FlightRecorder::new(true);
    for pose in &view.keyframes {
        recorder.mark(pose);
    }
    // FlightRecorder spaces keyframes 2 s apart at `fps`; other spacings scale the rate.
    let fps = 24.0 * 2.0 / seconds;
    let path = scene.run_dir.join("camera_path.json");
    let result = recorder
        .camera_path(&view.intrinsics(1), fps)
        .ok_or_else(|| "no keyframes".to_string())
        .and_then(|file| file.write(&path).map_err(|e| e.to_string()));
    match result {
        Ok(()) => {
            log::info!(
                "saved {} keyframes to {}",
                view.keyframes.len(),
                path.display()
            );
            json!({
                "type": "saved", "path": path.display().to_string(),
                "command": format!("nerf render --run {} --path {} --out video.mp4", scene.run_dir.display(), path.display()),
            })
            .to_string()
        }
        Err(e) => error(format!("{}: {e}", path.display())),
    }
}

/// The next preview's size from the frame just rendered (`k`, in `seconds`): a full frame
/// gives the renderer's throughput, a preview its fixed cost per frame beyond it; previews
/// get as many rays as fit in [`PREVIEW_SECONDS`] after that cost, a quarter of the full
/// frame's size at most.
fn size_previews(view: &mut View, k: &Intrinsics, seconds: f64, still: bool) {
    let rays = f64::from(k.width) * f64::from(k.height);
    if seconds <= 0.0 || !seconds.is_finite() {
        return;
    }
    if still {
        view.rays_per_second = Some(rays / seconds);
        return;
    }
    let rate = view.rays_per_second.unwrap_or(rays / seconds);
    let overhead = (seconds - rays / rate).max(0.0);
    let budget = (PREVIEW_SECONDS - overhead).max(0.25 * PREVIEW_SECONDS) * rate;
    let full = view.intrinsics(1);
    let full = f64::from(full.width) * f64::from(full.height);
    view.preview_divisor =
        ((full / budget.max(1.0)).sqrt().ceil() as u32).clamp(PREVIEW_DIVISOR, MAX_PREVIEW_DIVISOR);
}

/// Renders and sends one frame; `false` when the page is gone.
fn send_frame(
    ws: &mut WebSocket<TcpStream>,
    scene: &Scene,
    view: &mut View,
    still: bool,
    seq: u64,
) -> bool {
    let divisor = if still { 1 } else { view.preview_divisor };
    let k = view.intrinsics(divisor);
    let pose = view.pose(scene);
    let start = Instant::now();
    let rendered = match scene.render(&pose, &k) {
        Ok(r) => r,
        Err(e) => {
            log::warn!("render: {e}");
            return ws.send(Message::text(error(e))).is_ok();
        }
    };
    let mut img = frame::picture(&rendered, view.mode);
    if view.frustums {
        let size = 0.08 * (pose.position() - scene.target).norm().max(1e-6);
        frame::draw_frustums(&mut img, &pose, &k, &scene.cameras, size);
    }
    let render_ms = start.elapsed().as_secs_f64() * 1e3;
    size_previews(view, &k, render_ms / 1e3, still);
    let (bytes, format) = if still {
        (frame::png(&img), "png")
    } else {
        (frame::jpeg(&img, 85), "jpeg")
    };
    let c2w = pose.to_matrix();
    let mut header = json!({
        "kind": if still { "still" } else { "preview" }, "seq": seq, "format": format,
        "width": k.width, "height": k.height, "render_ms": render_ms, "rays": rendered.rays,
        "c2w": (0..3).map(|r| (0..4).map(|c| c2w[(r, c)]).collect::<Vec<_>>()).collect::<Vec<_>>(),
        "fov": view.fov_deg, "info": scene.info(),
    });
    let mut photo = None;
    if let (true, Some((i, _))) = (still, view.exact)
        && let Some(Some(p)) = scene.photos.get(i)
    {
        if let Ok(psnr) = nerf_metrics::psnr(&rendered.rgb.view(), &p.view()) {
            header["psnr"] = json!(psnr);
        }
        header["camera"] = json!(scene.cameras[i].name);
        photo = Some(frame::jpeg(&frame::rgb_image(p), 90));
    }
    if ws
        .send(Message::binary(frame::message(&header, &bytes)))
        .is_err()
    {
        return false;
    }
    if let Some(photo) = photo {
        let h = json!({"kind": "photo", "seq": seq, "format": "jpeg"});
        if ws
            .send(Message::binary(frame::message(&h, &photo)))
            .is_err()
        {
            return false;
        }
    }
    true
}

/// Counts a page as closed however its loop ends.
struct OpenPage<'a>(&'a Scene);

impl Drop for OpenPage<'_> {
    fn drop(&mut self) {
        self.0.page_closed();
    }
}

/// Runs one page's connection until it closes, misbehaves, or `stop` is set.
pub(crate) fn run(stream: TcpStream, peer: SocketAddr, scene: &Scene, stop: &AtomicBool) {
    let config = WebSocketConfig::default()
        .max_message_size(Some(MAX_MESSAGE))
        .max_frame_size(Some(MAX_MESSAGE));
    let _ = stream.set_read_timeout(Some(Duration::from_secs(5)));
    let _ = stream.set_write_timeout(Some(WRITE_TIMEOUT));
    let mut ws = match tungstenite::accept_with_config(stream, Some(config)) {
        Ok(ws) => ws,
        Err(e) => {
            log::warn!("{peer}: WebSocket handshake failed: {e}");
            return;
        }
    };
    let _ = ws.get_ref().set_read_timeout(Some(POLL));
    log::info!("{peer}: page connected");
    scene.page_opened();
    let _open = OpenPage(scene);
    let mut view = View::reset(scene);
    if ws.send(Message::text(hello(scene, &view))).is_err() {
        return;
    }
    let (mut dirty, mut still_due, mut changed) = (true, false, Instant::now());
    let mut seq = 0u64;
    let mut version = scene.version();
    let mut last_frame = Instant::now() - Duration::from_secs(1);
    loop {
        if stop.load(Ordering::Relaxed) {
            let _ = ws.close(None);
            let _ = ws.flush();
            return;
        }
        // Every message waiting is applied before the next render: superseded cameras are
        // never rendered.
        loop {
            match ws.read() {
                Ok(Message::Text(text)) => match protocol::parse(text.as_str()) {
                    Ok(request) => {
                        let moves = !matches!(
                            request,
                            Request::Keyframe
                                | Request::ClearKeyframes
                                | Request::SavePath { .. }
                                | Request::LoadPath
                        );
                        if let Some(reply) = apply(scene, &mut view, request)
                            && ws.send(Message::text(reply)).is_err()
                        {
                            return;
                        }
                        if moves {
                            dirty = true;
                            changed = Instant::now();
                        }
                    }
                    Err(why) => {
                        log::warn!("{peer}: closed: {why}");
                        let frame = tungstenite::protocol::CloseFrame {
                            code: tungstenite::protocol::frame::coding::CloseCode::Policy,
                            reason: why.0.chars().take(100).collect::<String>().into(),
                        };
                        let _ = ws.close(Some(frame));
                        let _ = ws.flush();
                        return;
                    }
                },
                Ok(Message::Close(_)) => {
                    log::info!("{peer}: page closed");
                    return;
                }
                Ok(Message::Binary(_)) => {
                    log::warn!("{peer}: closed: a binary message (the page sends text)");
                    let _ = ws.close(None);
                    let _ = ws.flush();
                    return;
                }
                Ok(_) => {}
                Err(tungstenite::Error::Io(e))
                    if matches!(
                        e.kind(),
                        std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut
                    ) =>
                {
                    break;
                }
                Err(e) => {
                    log::warn!("{peer}: closed: {e}");
                    return;
                }
            }
        }
        let now_version = scene.version();
        if now_version != version {
            version = now_version;
            dirty = true;
        }
        let (next_frame, ended) = view.advance(scene);
        if next_frame {
            dirty = true;
            changed = Instant::now();
        }
        if ended
            && ws
                .send(Message::text(json!({"type": "played"}).to_string()))
                .is_err()
        {
            return;
        }
        if dirty && last_frame.elapsed() < scene.frame_interval() {
            continue;
        }
        if dirty {
            last_frame = Instant::now();
            seq += 1;
            if !send_frame(&mut ws, scene, &mut view, false, seq) {
                log::info!("{peer}: gone");
                return;
            }
            dirty = false;
            still_due = true;
        } else if still_due && !scene.stills() {
            still_due = false;
        } else if still_due && changed.elapsed() >= SETTLE {
            if !send_frame(&mut ws, scene, &mut view, true, seq) {
                log::info!("{peer}: gone");
                return;
            }
            still_due = false;
        }
    }
}
