//! Measures a mesh or point cloud of the procedural scene (`nerf demo`'s) against its analytic
//! surface: the distance from every vertex to the true surface, and from the surface the
//! training cameras see to the nearest vertex, as fractions of the objects' box diagonal.
//!
//! ```text
//! nerf demo --out demo && nerf mesh --run demo/run --out demo/mesh.ply
//! cargo run --release -p nerf-export --example chamfer -- demo/mesh.ply
//! ```
#![allow(clippy::print_stdout, clippy::print_stderr)]

use std::process::ExitCode;

use nerf_export::Chamfer;
use nerf_pose::nalgebra::Point3;

fn main() -> ExitCode {
    let Some(path) = std::env::args().nth(1) else {
        eprintln!("usage: chamfer MESH.ply (of nerf demo's procedural scene, default settings)");
        return ExitCode::FAILURE;
    };
    let points = match nerf_export::read_ply(std::path::Path::new(&path)) {
        Ok(m) => m.positions,
        Err(e) => {
            eprintln!("error: {e}");
            return ExitCode::FAILURE;
        }
    };
    // The demo's cameras; the sampling of the seen surface is finer than its images.
    let scene = nerf_scene::SceneConfig {
        width: 256,
        height: 256,
        ..nerf_scene::SceneConfig::default()
    };
    let truth: Vec<[f32; 3]> = scene
        .visible_surface(1)
        .iter()
        .map(|p| [p.x as f32, p.y as f32, p.z as f32])
        .collect();
    let c = Chamfer::measure(&points, &truth, |p| {
        scene.surface_distance(&Point3::new(
            f64::from(p[0]),
            f64::from(p[1]),
            f64::from(p[2]),
        ))
    });
    let diagonal = 2.0 * 3f64.sqrt() * nerf_scene::SCENE_RADIUS * scene.scale;
    let (to, from) = (
        c.to_truth.relative_to(diagonal),
        c.from_truth.relative_to(diagonal),
    );
    println!(
        "{path}: {} vertices, {} true surface samples; as % of the box diagonal ({diagonal:.3}):",
        points.len(),
        truth.len()
    );
    println!(
        "  vertex -> surface: mean {:.3}%, 95th percentile {:.3}%, max {:.3}%",
        100.0 * to.mean,
        100.0 * to.p95,
        100.0 * to.max
    );
    println!(
        "  surface -> vertex: mean {:.3}%, 95th percentile {:.3}%, max {:.3}%",
        100.0 * from.mean,
        100.0 * from.p95,
        100.0 * from.max
    );
    println!(
        "  Chamfer (mean of the two means): {:.3}%",
        100.0 * c.mean() / diagonal
    );
    ExitCode::SUCCESS
}
