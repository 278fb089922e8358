//! `nerf train --view`'s observer with a real trainer and a real page: no page, no
//! snapshots; with a page, copies of the model arrive as the run trains, as previews only,
//! and the last one renders exactly as the trainer's model.
#![allow(clippy::unwrap_used)]

use std::net::TcpStream;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use nerf_train::{Budget, Preset, Trainer};
use nerf_view::{Live, Scene, SceneCamera, Server, ViewOptions};
use tungstenite::{Message, WebSocket, stream::MaybeTlsStream};

fn trainer() -> Trainer {
    let scene = nerf_scene::SceneConfig {
        width: 24,
        height: 24,
        train_views: 8,
        test_views: 1,
        supersample: 1,
        ..Default::default()
    };
    let config = Preset::Fast
        .config()
        .set("rays_per_step=256")
        .unwrap()
        .set("lanes=1")
        .unwrap();
    Trainer::new(config, nerf_scene::dataset(&scene), "procedural").unwrap()
}

fn steps(n: u64) -> Budget {
    Budget {
        steps: n,
        seconds: 0.0,
    }
}

fn live_scene(t: &Trainer, dir: &std::path::Path) -> Arc<Scene> {
    let cameras = t.data().views.iter().map(SceneCamera::from_view).collect();
    let model = t.model().snapshot().unwrap();
    Arc::new(
        Scene::new(
            model,
            cameras,
            Vec::new(),
            dir.to_path_buf(),
            serde_json::json!({"training": true}),
        )
        .while_training(1),
    )
}

#[test]
fn no_page_means_no_snapshots() {
    let dir = tempfile::tempdir().unwrap();
    let mut t = trainer();
    let mut live = Live::new(live_scene(&t, dir.path()), Duration::ZERO);
    t.run(steps(20), &mut live).unwrap();
    assert_eq!(live.snapshots(), 0);
    assert_eq!(live.scene().version(), 0);
}

#[test]
fn an_open_page_sees_the_run_sharpen_as_previews() {
    let dir = tempfile::tempdir().unwrap();
    let mut t = trainer();
    let scene = live_scene(&t, dir.path());
    let server = Server::bind(&ViewOptions {
        port: 0,
        ..ViewOptions::default()
    })
    .unwrap();
    let addr = server.addr;
    let stop = Arc::new(AtomicBool::new(false));
    let (s, flag) = (Arc::clone(&scene), Arc::clone(&stop));
    std::thread::spawn(move || server.serve(s, flag));

    let (mut ws, _) = tungstenite::connect(format!("ws://{addr}/ws")).unwrap();
    if let MaybeTlsStream::Plain(s) = ws.get_ref() {
        s.set_read_timeout(Some(Duration::from_secs(20))).unwrap();
    }
    // The page counts as open once the server has greeted it.
    let hello = ws.read().unwrap();
    assert!(matches!(hello, Message::Text(_)));
    let deadline = Instant::now() + Duration::from_secs(10);
    while scene.pages() == 0 {
        assert!(Instant::now() < deadline, "the page was never counted");
        std::thread::sleep(Duration::from_millis(10));
    }
    let page = std::thread::spawn(move || read_frames(&mut ws));

    let mut live = Live::new(Arc::clone(&scene), Duration::from_millis(50));
    t.run(steps(150), &mut live).unwrap();
    // The last step's model, published as a final snapshot, renders as the trainer's does.
    let last = t.model().snapshot().unwrap();
    let k = scene.cameras[0].intrinsics;
    let c2w = scene.cameras[0].c2w;
    scene.publish(
        last,
        serde_json::json!({"steps": t.state().step, "training": true}),
    );
    let a = scene.render(&c2w, &k).unwrap();
    let b = t.model().render_view(&c2w, &k, 1).unwrap();
    assert_eq!(a.rgb, b.rgb);
    std::thread::sleep(Duration::from_millis(500));
    stop.store(true, Ordering::Relaxed);
    let frames = page.join().unwrap();

    assert!(live.snapshots() >= 2, "{} snapshots", live.snapshots());
    assert!(
        frames.iter().all(|f| f["kind"] == "preview"),
        "previews only while training: {:?}",
        frames.iter().map(|f| &f["kind"]).collect::<Vec<_>>()
    );
    let steps: Vec<u64> = frames
        .iter()
        .filter_map(|f| f["info"]["steps"].as_u64())
        .collect();
    assert!(
        steps.windows(2).all(|w| w[0] <= w[1]) && steps.last() > steps.first(),
        "the page saw the steps grow: {steps:?}"
    );
    let curve = frames
        .iter()
        .rev()
        .find_map(|f| f["info"]["curve"].as_array().cloned())
        .unwrap();
    assert!(curve.len() >= 2, "the curve: {curve:?}");
}

/// Frame headers until the server closes the page.
fn read_frames(ws: &mut WebSocket<MaybeTlsStream<TcpStream>>) -> Vec<serde_json::Value> {
    let mut frames = Vec::new();
    while let Ok(m) = ws.read() {
        if let Message::Binary(b) = m {
            let n = u32::from_le_bytes([b[0], b[1], b[2], b[3]]) as usize;
            frames.push(serde_json::from_slice(&b[4..4 + n]).unwrap());
        }
    }
    frames
}
