//! Measures a running viewer as a page does: the full-size still's render time, the time from
//! a camera move to its first frame, and preview frames per second during a drag; or, with
//! `--hold`, keeps one page open for a while (what `nerf train --view` costs with a page open).
//!
//! ```text
//! cargo run --release -p nerf-view --example view_bench -- ws://127.0.0.1:7007/ws [--moves 20] [--drag 5] [--size WxH]
//! cargo run --release -p nerf-view --example view_bench -- ws://127.0.0.1:7007/ws --hold 60 [--drag-all]
//! ```
//! Prints one JSON line.
#![allow(clippy::unwrap_used, clippy::print_stdout, clippy::print_stderr)]

use std::net::TcpStream;
use std::time::{Duration, Instant};

use tungstenite::{Message, WebSocket, stream::MaybeTlsStream};

type Socket = WebSocket<MaybeTlsStream<TcpStream>>;

fn header(m: &Message) -> Option<serde_json::Value> {
    match m {
        Message::Binary(b) => {
            let n = u32::from_le_bytes([b[0], b[1], b[2], b[3]]) as usize;
            serde_json::from_slice(&b[4..4 + n]).ok()
        }
        _ => None,
    }
}

/// Frames until one of `kind` (preview or still) with a sequence number above `after`.
fn wait_for(ws: &mut Socket, kind: &str, after: u64) -> serde_json::Value {
    loop {
        if let Some(h) = header(&ws.read().unwrap())
            && h["kind"] == kind
            && h["seq"].as_u64().unwrap_or(0) > after
        {
            return h;
        }
    }
}

fn median(mut v: Vec<f64>) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

/// One drag step; `false` once the server has closed the page.
fn orbit(ws: &mut Socket, dx: f64) -> bool {
    ws.send(Message::text(format!(
        r#"{{"type":"orbit","dx":{dx},"dy":0}}"#
    )))
    .is_ok()
}

fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let url = args
        .first()
        .expect("usage: view_bench WS_URL [options]")
        .clone();
    let opt = |name: &str| {
        args.iter()
            .position(|a| a == name)
            .and_then(|i| args.get(i + 1))
            .cloned()
    };
    let (mut ws, _) = tungstenite::connect(&url).unwrap();
    if let MaybeTlsStream::Plain(s) = ws.get_ref() {
        s.set_read_timeout(Some(Duration::from_secs(60))).unwrap();
    }
    if let Some(size) = opt("--size") {
        let (w, h) = size.split_once('x').unwrap();
        ws.send(Message::text(format!(
            r#"{{"type":"size","width":{w},"height":{h}}}"#
        )))
        .unwrap();
    }
    if let Some(hold) = opt("--hold") {
        // One page open for `hold` seconds: idle (it re-renders only what the server
        // publishes), or dragging all the time with --drag-all.
        let drag = args.iter().any(|a| a == "--drag-all");
        if let MaybeTlsStream::Plain(s) = ws.get_ref() {
            s.set_read_timeout(Some(Duration::from_millis(16))).unwrap();
        }
        let end = Instant::now() + Duration::from_secs_f64(hold.parse().unwrap());
        let (mut frames, mut steps) = (0u64, std::collections::BTreeSet::new());
        while Instant::now() < end {
            if drag && !orbit(&mut ws, 0.01) {
                break;
            }
            match ws.read() {
                Ok(m) => {
                    if let Some(h) = header(&m) {
                        frames += 1;
                        if let Some(s) = h["info"]["steps"].as_u64() {
                            steps.insert(s);
                        }
                    }
                }
                Err(tungstenite::Error::Io(_)) => {}
                Err(e) => {
                    eprintln!("view_bench: {e}");
                    break;
                }
            }
        }
        println!(
            "{}",
            serde_json::json!({"held_seconds": hold, "frames": frames, "snapshots_seen": steps.len()})
        );
        return;
    }
    let moves: usize = opt("--moves").map_or(20, |m| m.parse().unwrap());
    let drag: f64 = opt("--drag").map_or(5.0, |d| d.parse().unwrap());
    // The first still: the full-size frame.
    let still = wait_for(&mut ws, "still", 0);
    let mut seq = still["seq"].as_u64().unwrap();
    let (mut latency, mut stills) = (Vec::new(), vec![still["render_ms"].as_f64().unwrap()]);
    for i in 0..moves {
        // From a camera standing still (its still sent), one move: the time to its preview.
        let t = Instant::now();
        assert!(orbit(&mut ws, if i % 2 == 0 { 0.05 } else { -0.05 }));
        let p = wait_for(&mut ws, "preview", seq);
        latency.push(t.elapsed().as_secs_f64() * 1e3);
        seq = p["seq"].as_u64().unwrap();
        let s = wait_for(&mut ws, "still", seq - 1);
        stills.push(s["render_ms"].as_f64().unwrap());
    }
    // A drag: a move every 16 ms (a 60 Hz pointer); previews received per second.
    if let MaybeTlsStream::Plain(s) = ws.get_ref() {
        s.set_read_timeout(Some(Duration::from_millis(16))).unwrap();
    }
    let (start, mut previews, mut preview_ms, mut size) =
        (Instant::now(), 0u32, Vec::new(), String::new());
    while start.elapsed().as_secs_f64() < drag {
        assert!(orbit(&mut ws, 0.01));
        while let Ok(m) = ws.read() {
            if let Some(h) = header(&m)
                && h["kind"] == "preview"
            {
                previews += 1;
                preview_ms.push(h["render_ms"].as_f64().unwrap());
                size = format!("{}x{}", h["width"], h["height"]);
            }
        }
    }
    let fps = f64::from(previews) / start.elapsed().as_secs_f64();
    println!(
        "{}",
        serde_json::json!({
            "still_size": format!("{}x{}", still["width"], still["height"]),
            "still_render_ms_median": median(stills),
            "move_to_frame_ms_median": median(latency.clone()),
            "move_to_frame_ms_max": latency.iter().copied().fold(0.0, f64::max),
            "preview_size": size,
            "preview_fps": fps,
            "preview_render_ms_median": median(preview_ms),
        })
    );
}
