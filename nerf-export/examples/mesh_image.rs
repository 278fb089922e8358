//! A picture of a mesh, headless: a small z-buffer rasterizer (vertex colours, Lambert shading
//! under a head light) over a PLY file, for READMEs and quick looks without a viewer.
//!
//! ```text
//! cargo run --release -p nerf-export --example mesh_image -- mesh.ply mesh.png [azimuth] [elevation]
//! ```
#![allow(clippy::print_stdout, clippy::print_stderr)]

use std::path::Path;
use std::process::ExitCode;

use nerf_pose::nalgebra::{Point3, Vector3};

const SIZE: usize = 640;

fn main() -> ExitCode {
    let args: Vec<String> = std::env::args().collect();
    if args.len() < 3 {
        eprintln!("usage: mesh_image MESH.ply OUT.png [azimuth-degrees] [elevation-degrees]");
        return ExitCode::FAILURE;
    }
    let angle =
        |i: usize, default: f64| args.get(i).and_then(|a| a.parse().ok()).unwrap_or(default);
    match draw(
        Path::new(&args[1]),
        Path::new(&args[2]),
        angle(3, 30.0),
        angle(4, 25.0),
    ) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::FAILURE
        }
    }
}

fn draw(input: &Path, output: &Path, azimuth: f64, elevation: f64) -> Result<(), String> {
    let mesh = nerf_export::read_ply(input).map_err(|e| e.to_string())?;
    let point = |p: &[f32; 3]| Point3::new(f64::from(p[0]), f64::from(p[1]), f64::from(p[2]));
    let (mut lo, mut hi) = (
        Point3::from([f64::INFINITY; 3]),
        Point3::from([f64::NEG_INFINITY; 3]),
    );
    for p in &mesh.positions {
        let q = point(p);
        lo = lo.inf(&q);
        hi = hi.sup(&q);
    }
    let centre = nerf_pose::nalgebra::center(&lo, &hi);
    let radius = 0.5 * (hi - lo).norm();
    // A camera on a sphere around the box, z up, looking at its centre.
    let (a, e) = (azimuth.to_radians(), elevation.to_radians());
    let back = Vector3::new(e.cos() * a.cos(), e.cos() * a.sin(), e.sin());
    let eye = centre + back * (2.6 * radius);
    let right = Vector3::z().cross(&back).normalize();
    let up = back.cross(&right);
    let focal = SIZE as f64 / (2.0 * 0.45_f64.tan());
    let project = |p: &[f32; 3]| {
        let v = point(p) - eye;
        let depth = -v.dot(&back);
        (
            0.5 * SIZE as f64 + focal * v.dot(&right) / depth,
            0.5 * SIZE as f64 - focal * v.dot(&up) / depth,
            depth,
        )
    };
    let screen: Vec<(f64, f64, f64)> = mesh.positions.iter().map(project).collect();
    let mut zbuffer = vec![f64::INFINITY; SIZE * SIZE];
    let mut image = image::RgbImage::from_pixel(SIZE as u32, SIZE as u32, image::Rgb([255; 3]));
    for t in &mesh.triangles {
        let [a, b, c] = t.map(|i| screen[i as usize]);
        let area = (b.0 - a.0) * (c.1 - a.1) - (b.1 - a.1) * (c.0 - a.0);
        if area.abs() < 1e-12 || a.2 <= 0.0 || b.2 <= 0.0 || c.2 <= 0.0 {
            continue;
        }
        let x0 = a.0.min(b.0).min(c.0).floor().max(0.0) as usize;
        let x1 = (a.0.max(b.0).max(c.0).ceil() as usize).min(SIZE - 1);
        let y0 = a.1.min(b.1).min(c.1).floor().max(0.0) as usize;
        let y1 = (a.1.max(b.1).max(c.1).ceil() as usize).min(SIZE - 1);
        // Flat shading from the face normal, the light at the eye.
        let [pa, pb, pc] = t.map(|i| point(&mesh.positions[i as usize]));
        let n = (pb - pa).cross(&(pc - pa)).normalize();
        let shade = 0.3 + 0.7 * n.dot(&back).abs();
        for y in y0..=y1 {
            for x in x0..=x1 {
                let (px, py) = (x as f64 + 0.5, y as f64 + 0.5);
                let w0 = ((b.0 - px) * (c.1 - py) - (b.1 - py) * (c.0 - px)) / area;
                let w1 = ((c.0 - px) * (a.1 - py) - (c.1 - py) * (a.0 - px)) / area;
                let w2 = 1.0 - w0 - w1;
                if w0 < 0.0 || w1 < 0.0 || w2 < 0.0 {
                    continue;
                }
                let z = w0 * a.2 + w1 * b.2 + w2 * c.2;
                if z >= zbuffer[y * SIZE + x] {
                    continue;
                }
                zbuffer[y * SIZE + x] = z;
                let colour = |k: usize| {
                    let [ca, cb, cc] = t.map(|i| f64::from(mesh.colours[i as usize][k]));
                    ((w0 * ca + w1 * cb + w2 * cc) * shade).clamp(0.0, 255.0) as u8
                };
                image.put_pixel(
                    x as u32,
                    y as u32,
                    image::Rgb([colour(0), colour(1), colour(2)]),
                );
            }
        }
    }
    image
        .save(output)
        .map_err(|e| format!("{}: {e}", output.display()))?;
    println!(
        "{}: {} triangles seen from azimuth {azimuth}, elevation {elevation}",
        output.display(),
        mesh.triangles.len()
    );
    Ok(())
}
