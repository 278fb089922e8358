//! `nerf view`: a trained run in the browser (nerf-view's server), with the run's cameras and
//! photos, until Ctrl-C.

use std::net::IpAddr;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

use anyhow::{Context, Result};
use nerf_view::{Scene, SceneCamera, Server, ViewOptions};

#[derive(Debug, clap::Args)]
pub struct ViewArgs {
    /// The run, and the dataset whose cameras and photos the page shows.
    #[command(flatten)]
    run: crate::runs::RunArgs,
    /// The port (the next free one when it is taken).
    #[arg(long, default_value_t = 7007)]
    port: u16,
    /// The address to listen on: 127.0.0.1 is this machine only (reach it from elsewhere
    /// through an SSH tunnel); any other address requires a random token, printed in the URL.
    #[arg(long, default_value = "127.0.0.1")]
    host: IpAddr,
    /// Require this token (default: a random one when --host is not loopback, none on it).
    #[arg(long)]
    token: Option<String>,
    /// Pages served at once (the rest are refused).
    #[arg(long, default_value_t = 4)]
    max_clients: usize,
    /// Downscale factor of the rendered views (default: the training one).
    #[arg(long)]
    downscale: Option<u32>,
}

fn run_info(open: &crate::runs::OpenRun) -> serde_json::Value {
    let steps = open.run.state.as_ref().map(|s| s.step);
    let psnr = std::fs::read_to_string(open.dir.eval_dir().join("metrics.json"))
        .ok()
        .and_then(|t| serde_json::from_str::<serde_json::Value>(&t).ok())
        .and_then(|v| v["mean_psnr"].as_f64());
    serde_json::json!({ "steps": steps, "psnr": psnr, "run": open.dir.root().display().to_string() })
}

/// Prints where the page is, and how to reach it safely from another machine.
pub fn announce(server: &Server) {
    if let Some(port) = server.port_taken {
        eprintln!(
            "port {port} is taken; listening on {} instead",
            server.addr.port()
        );
    }
    println!("nerf view: open {}", server.url());
    if server.token.is_some() {
        println!(
            "the token travels in plain HTTP: anyone on the network path can read it. Safer: keep the default --host 127.0.0.1 and tunnel, ssh -L {p}:127.0.0.1:{p} HOST, then open http://127.0.0.1:{p}/",
            p = server.addr.port()
        );
    } else {
        println!(
            "from another machine: ssh -L {p}:127.0.0.1:{p} HOST, then open http://127.0.0.1:{p}/ there",
            p = server.addr.port()
        );
    }
}

pub fn run(args: &ViewArgs) -> Result<()> {
    let open = args.run.open(args.downscale, true)?;
    let cameras: Vec<SceneCamera> = open.data.views.iter().map(SceneCamera::from_view).collect();
    anyhow::ensure!(
        !cameras.is_empty(),
        "{}: the dataset has no cameras",
        open.data_path.display()
    );
    let info = run_info(&open);
    let root = open.dir.root().to_path_buf();
    let photos = open.data.images.into_iter().map(Some).collect();
    let scene = Arc::new(Scene::new(open.run.model, cameras, photos, root, info));
    let options = ViewOptions {
        host: args.host,
        port: args.port,
        max_clients: args.max_clients,
        token: args.token.clone(),
    };
    let server = Server::bind(&options).context("nerf view")?;
    announce(&server);
    println!("Ctrl-C stops");
    let stop = Arc::new(AtomicBool::new(false));
    let flag = Arc::clone(&stop);
    let _ = ctrlc::set_handler(move || flag.store(true, Ordering::Relaxed));
    server.serve(scene, stop);
    eprintln!("nerf view: stopped");
    Ok(())
}
