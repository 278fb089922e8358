//! The viewer's server over real sockets: frames come, moves change them, and bad requests
//! (no or a wrong token, paths outside the page, oversized, malformed or non-finite
//! messages, too many pages, a page that stops reading) are refused without disturbing the
//! pages being served.
#![allow(clippy::unwrap_used)]

use std::io::{Read, Write};
use std::net::{SocketAddr, TcpStream};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use nerf_model::{Model, ModelConfig, NetworkShape};
use nerf_pose::{Intrinsics, pose_spherical};
use nerf_view::{Scene, SceneCamera, Server, ViewOptions};
use tungstenite::{Message, WebSocket, stream::MaybeTlsStream};

type Socket = WebSocket<MaybeTlsStream<TcpStream>>;

struct Running {
    addr: SocketAddr,
    stop: Arc<AtomicBool>,
    run_dir: tempfile::TempDir,
}

impl Drop for Running {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
    }
}

fn start(max_clients: usize, token: Option<&str>) -> Running {
    let shape = NetworkShape {
        width: 16,
        depth: 2,
        skips: vec![],
        colour_width: 8,
        colour_depth: 1,
        view_directions: true,
        fine: false,
    };
    let model = Model::init(ModelConfig::original(), &shape, 0).unwrap();
    let k = Intrinsics::pinhole(24.0, 24.0, 12.0, 12.0, 24, 24);
    let cameras: Vec<SceneCamera> = (0..3)
        .map(|i| SceneCamera {
            name: format!("r_{i}.png"),
            c2w: pose_spherical(120.0 * f64::from(i), -30.0, 4.0),
            intrinsics: k,
        })
        .collect();
    let photos = vec![Some(ndarray::Array3::from_elem((24, 24, 3), 0.5f32)); 3];
    let run_dir = tempfile::tempdir().unwrap();
    let scene = Arc::new(Scene::new(
        model,
        cameras,
        photos,
        run_dir.path().to_path_buf(),
        serde_json::json!({"steps": 1}),
    ));
    let options = ViewOptions {
        port: 0,
        max_clients,
        token: token.map(String::from),
        ..ViewOptions::default()
    };
    let server = Server::bind(&options).unwrap();
    let addr = server.addr;
    let stop = Arc::new(AtomicBool::new(false));
    let flag = Arc::clone(&stop);
    std::thread::spawn(move || server.serve(scene, flag));
    Running {
        addr,
        stop,
        run_dir,
    }
}

fn connect(addr: SocketAddr, query: &str) -> Result<Socket, tungstenite::Error> {
    let (ws, _) = tungstenite::connect(format!("ws://{addr}/ws{query}"))?;
    ws.get_ref_stream()
        .set_read_timeout(Some(Duration::from_secs(20)))
        .unwrap();
    Ok(ws)
}

trait RefStream {
    fn get_ref_stream(&self) -> &TcpStream;
}

impl RefStream for Socket {
    fn get_ref_stream(&self) -> &TcpStream {
        match self.get_ref() {
            MaybeTlsStream::Plain(s) => s,
            _ => unreachable!("plain ws:// only"),
        }
    }
}

/// The next binary frame's header.
fn next_frame(ws: &mut Socket) -> serde_json::Value {
    loop {
        match ws.read().unwrap() {
            Message::Binary(b) => {
                let n = u32::from_le_bytes([b[0], b[1], b[2], b[3]]) as usize;
                return serde_json::from_slice(&b[4..4 + n]).unwrap();
            }
            Message::Text(_) => {}
            other => panic!("unexpected {other:?}"),
        }
    }
}

/// The next preview's header: a still of the view before may arrive first.
fn next_preview(ws: &mut Socket) -> serde_json::Value {
    loop {
        let f = next_frame(ws);
        if f["kind"] == "preview" {
            return f;
        }
    }
}

fn http_status(addr: SocketAddr, request: &str) -> u16 {
    let mut s = TcpStream::connect(addr).unwrap();
    s.set_read_timeout(Some(Duration::from_secs(10))).unwrap();
    s.write_all(request.as_bytes()).unwrap();
    let mut out = String::new();
    let _ = s.read_to_string(&mut out);
    out.split_whitespace()
        .nth(1)
        .and_then(|c| c.parse().ok())
        .unwrap_or(0)
}

/// Whether the server closed the connection (a close frame or the socket ending).
fn closed(ws: &mut Socket) -> bool {
    for _ in 0..100 {
        match ws.read() {
            Ok(Message::Close(_)) | Err(_) => return true,
            Ok(_) => {}
        }
    }
    false
}

#[test]
fn frames_come_and_a_move_changes_them() {
    let server = start(4, None);
    let mut ws = connect(server.addr, "").unwrap();
    let hello = match ws.read().unwrap() {
        Message::Text(t) => serde_json::from_str::<serde_json::Value>(t.as_str()).unwrap(),
        other => panic!("{other:?}"),
    };
    assert_eq!(hello["type"], "hello");
    assert_eq!(hello["cameras"].as_array().unwrap().len(), 3);
    let first = next_frame(&mut ws);
    assert_eq!(first["kind"], "preview");
    let still = next_frame(&mut ws);
    assert_eq!(still["kind"], "still");
    assert_eq!(still["format"], "png");
    ws.send(Message::text(r#"{"type":"orbit","dx":0.5,"dy":0.1}"#))
        .unwrap();
    let moved = next_preview(&mut ws);
    assert_ne!(moved["c2w"], first["c2w"], "the camera moved");
    // Jumping to a training camera renders it exactly, with the PSNR against its photo.
    ws.send(Message::text(r#"{"type":"jump","camera":1}"#))
        .unwrap();
    let mut still = next_frame(&mut ws);
    while still["kind"] != "still" {
        still = next_frame(&mut ws);
    }
    assert_eq!(
        (still["width"].as_u64(), still["height"].as_u64()),
        (Some(24), Some(24))
    );
    assert!(still["psnr"].as_f64().unwrap().is_finite());
    assert_eq!(still["camera"], "r_1.png");

    // Keyframes become a camera_path.json in the run folder.
    ws.send(Message::text(r#"{"type":"keyframe"}"#)).unwrap();
    ws.send(Message::text(r#"{"type":"orbit","dx":1.0,"dy":0.0}"#))
        .unwrap();
    ws.send(Message::text(r#"{"type":"keyframe"}"#)).unwrap();
    ws.send(Message::text(r#"{"type":"save_path"}"#)).unwrap();
    let deadline = Instant::now() + Duration::from_secs(20);
    let saved = loop {
        assert!(Instant::now() < deadline, "no saved message");
        if let Message::Text(t) = ws.read().unwrap() {
            let v: serde_json::Value = serde_json::from_str(t.as_str()).unwrap();
            if v["type"] == "saved" {
                break v;
            }
        }
    };
    assert!(
        saved["command"]
            .as_str()
            .unwrap()
            .contains("nerf render --run")
    );
    let path = server.run_dir.path().join("camera_path.json");
    let file = nerf_colmap::CameraPathFile::read(&path).unwrap();
    assert!(file.frames(&path).unwrap().len() >= 2);
}

#[test]
fn the_token_is_demanded_and_only_the_page_is_served() {
    let server = start(4, Some("s3cret"));
    let a = server.addr;
    assert_eq!(http_status(a, "GET / HTTP/1.1\r\nHost: x\r\n\r\n"), 403);
    assert_eq!(
        http_status(a, "GET /?token=wrong HTTP/1.1\r\nHost: x\r\n\r\n"),
        403
    );
    assert_eq!(
        http_status(a, "GET /?token=s3cret HTTP/1.1\r\nHost: x\r\n\r\n"),
        200
    );
    assert_eq!(
        http_status(a, "GET /../../etc/passwd?token=s3cret HTTP/1.1\r\n\r\n"),
        404
    );
    assert_eq!(
        http_status(a, "GET /Cargo.toml?token=s3cret HTTP/1.1\r\n\r\n"),
        404
    );
    assert_eq!(http_status(a, "not http at all\r\n\r\n"), 400);
    assert!(connect(a, "").is_err(), "a socket without the token");
    assert!(connect(a, "?token=s3creT").is_err(), "a wrong token");
    let mut ws = connect(a, "?token=s3cret").unwrap();
    assert_eq!(next_frame(&mut ws)["kind"], "preview");
}

#[test]
fn bad_messages_close_only_their_own_connection() {
    let server = start(8, None);
    let mut good = connect(server.addr, "").unwrap();
    next_frame(&mut good);
    for bad in [
        "{not json".to_string(),
        r#"{"type":"zoom","factor":NaN}"#.to_string(),
        r#"{"type":"orbit","dx":1e999,"dy":0}"#.to_string(),
        r#"{"type":"launch_missiles"}"#.to_string(),
    ] {
        let mut ws = connect(server.addr, "").unwrap();
        ws.send(Message::text(bad.clone())).unwrap();
        assert!(closed(&mut ws), "{bad}");
    }
    // A 100 MB message: refused by its header's length, never buffered whole.
    let mut s = TcpStream::connect(server.addr).unwrap();
    s.write_all(b"GET /ws HTTP/1.1\r\nHost: x\r\nUpgrade: websocket\r\nConnection: Upgrade\r\nSec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\nSec-WebSocket-Version: 13\r\n\r\n").unwrap();
    // A masked text frame header claiming 100 MB (64-bit length).
    let mut frame = vec![0x81u8, 0xFF];
    frame.extend_from_slice(&(100u64 << 20).to_be_bytes());
    frame.extend_from_slice(&[1, 2, 3, 4]);
    frame.extend_from_slice(&[0u8; 4096]);
    let _ = s.write_all(&frame);
    s.set_read_timeout(Some(Duration::from_secs(10))).unwrap();
    let mut sink = Vec::new();
    let _ = s.read_to_end(&mut sink);
    // The good page is still served.
    good.send(Message::text(r#"{"type":"orbit","dx":0.2,"dy":0}"#))
        .unwrap();
    assert_eq!(next_preview(&mut good)["kind"], "preview");
}

#[test]
fn too_many_pages_are_refused_and_a_stalled_page_blocks_no_one() {
    let server = start(2, None);
    // A page that never reads: its frames pile up until its write times out.
    let stalled = connect(server.addr, "").unwrap();
    let mut served = connect(server.addr, "").unwrap();
    next_frame(&mut served);
    let third = connect(server.addr, "");
    match third {
        Err(tungstenite::Error::Http(r)) => assert_eq!(r.status(), 503),
        other => panic!("a third page is refused, got {:?}", other.map(|_| ())),
    }
    for i in 0..5 {
        served
            .send(Message::text(format!(
                r#"{{"type":"orbit","dx":0.{i},"dy":0}}"#
            )))
            .unwrap();
        assert_eq!(next_preview(&mut served)["kind"], "preview");
    }
    drop(stalled);
}

/// Text messages until one of type `kind`.
fn next_text(ws: &mut Socket, kind: &str) -> serde_json::Value {
    let deadline = Instant::now() + Duration::from_secs(30);
    loop {
        assert!(Instant::now() < deadline, "no {kind} message");
        if let Message::Text(t) = ws.read().unwrap() {
            let v: serde_json::Value = serde_json::from_str(t.as_str()).unwrap();
            if v["type"] == kind {
                return v;
            }
        }
    }
}

#[test]
fn a_saved_path_loads_back_and_plays() {
    let server = start(4, None);
    let mut ws = connect(server.addr, "").unwrap();
    // Nothing saved yet: a clear message, the page stays connected.
    ws.send(Message::text(r#"{"type":"load_path"}"#)).unwrap();
    assert!(
        next_text(&mut ws, "error")["message"]
            .as_str()
            .unwrap()
            .contains("no camera path")
    );
    for dx in ["0.0", "0.8", "0.8"] {
        ws.send(Message::text(format!(
            r#"{{"type":"orbit","dx":{dx},"dy":0}}"#
        )))
        .unwrap();
        ws.send(Message::text(r#"{"type":"keyframe"}"#)).unwrap();
    }
    ws.send(Message::text(r#"{"type":"save_path"}"#)).unwrap();
    next_text(&mut ws, "saved");
    ws.send(Message::text(r#"{"type":"clear_keyframes"}"#))
        .unwrap();
    ws.send(Message::text(r#"{"type":"load_path"}"#)).unwrap();
    let loaded = loop {
        let v = next_text(&mut ws, "keyframes");
        if v.get("loaded").is_some() {
            break v;
        }
    };
    assert_eq!(loaded["count"], 3);
    // Two keyframe gaps of 0.3 s at 10 frames per second.
    ws.send(Message::text(
        r#"{"type":"play","seconds_per_keyframe":0.3}"#,
    ))
    .unwrap();
    let playing = next_text(&mut ws, "playing");
    assert_eq!(playing["frames"], 6);
    let mut poses = std::collections::HashSet::new();
    let deadline = Instant::now() + Duration::from_secs(60);
    loop {
        assert!(Instant::now() < deadline, "the path never ended");
        match ws.read().unwrap() {
            Message::Binary(b) => {
                let n = u32::from_le_bytes([b[0], b[1], b[2], b[3]]) as usize;
                let h: serde_json::Value = serde_json::from_slice(&b[4..4 + n]).unwrap();
                poses.insert(h["c2w"].to_string());
            }
            Message::Text(t) if t.as_str().contains("\"played\"") => break,
            _ => {}
        }
    }
    assert!(poses.len() >= 3, "the path showed {} poses", poses.len());
}

#[test]
fn twenty_pages_at_once_for_thirty_seconds() {
    // 20 pages try for 30 s against 4 places: the 4 served keep moving and receiving frames,
    // the others are refused with a 503 each time they try, and nothing else happens.
    const PAGES: usize = 20;
    const PLACES: usize = 4;
    let server = start(PLACES, None);
    let addr = server.addr;
    let until = Instant::now() + Duration::from_secs(30);
    let pages: Vec<_> = (0..PAGES)
        .map(|i| {
            std::thread::spawn(move || {
                let (mut frames, mut refusals, mut other) = (0u32, 0u32, Vec::new());
                while Instant::now() < until {
                    match connect(addr, "") {
                        Ok(mut ws) => {
                            while Instant::now() < until {
                                let dx = 0.01 * (i as f64 + 1.0);
                                if ws
                                    .send(Message::text(format!(
                                        r#"{{"type":"orbit","dx":{dx},"dy":0}}"#
                                    )))
                                    .is_err()
                                {
                                    other.push("send failed".to_string());
                                    break;
                                }
                                next_preview(&mut ws);
                                frames += 1;
                            }
                            let _ = ws.close(None);
                            break;
                        }
                        Err(tungstenite::Error::Http(r)) if r.status() == 503 => {
                            refusals += 1;
                            std::thread::sleep(Duration::from_millis(200));
                        }
                        Err(e) => {
                            other.push(e.to_string());
                            std::thread::sleep(Duration::from_millis(200));
                        }
                    }
                }
                (frames, refusals, other)
            })
        })
        .collect();
    let results: Vec<_> = pages.into_iter().map(|p| p.join().unwrap()).collect();
    let served = results.iter().filter(|r| r.0 > 0).count();
    let refused: u32 = results.iter().map(|r| r.1).sum();
    let errors: Vec<&String> = results.iter().flat_map(|r| &r.2).collect();
    assert_eq!(served, PLACES, "pages served: {results:?}");
    assert!(
        results.iter().filter(|r| r.0 > 0).all(|r| r.0 >= 10),
        "the served pages kept receiving frames: {results:?}"
    );
    assert!(refused as usize >= PAGES - PLACES, "refusals: {refused}");
    assert!(errors.is_empty(), "unexpected errors: {errors:?}");
    // And the server serves a new page afterwards.
    std::thread::sleep(Duration::from_millis(300));
    let mut ws = connect(addr, "").unwrap();
    assert_eq!(next_frame(&mut ws)["kind"], "preview");
}
