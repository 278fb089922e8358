//! A mesh of the scene's surface: the density sampled on a grid, its level set at a threshold
//! by naive surface nets, small floating pieces removed, vertex colours rendered along the
//! surface normal.

use std::time::Instant;

use fast_surface_nets::ndshape::{RuntimeShape, Shape};
use fast_surface_nets::{SurfaceNetsBuffer, surface_nets};
use nerf_model::Model;
use nerf_pose::nalgebra::{Point3, Vector3};
use nerf_pose::{CameraToWorld, Intrinsics, Similarity};
use nerf_render::{Aabb, Ray};

use crate::ExportError;

/// Rays rendered per call when colouring vertices (bounds the memory of one call).
const COLOUR_CHUNK: usize = 65_536;

/// A triangle mesh (or, without triangles, a point cloud) with per-vertex normals and colours.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Mesh {
    /// Vertex positions.
    pub positions: Vec<[f32; 3]>,
    /// Unit vertex normals, pointing out of the surface (empty for a point cloud without them).
    pub normals: Vec<[f32; 3]>,
    /// Vertex colours, 8-bit sRGB as the images were.
    pub colours: Vec<[u8; 3]>,
    /// Triangles as vertex indices, counter-clockwise seen from outside (empty for a point
    /// cloud).
    pub triangles: Vec<[u32; 3]>,
}

impl Mesh {
    /// Moves the mesh by `s` (positions scaled, rotated and translated; normals rotated).
    pub fn transform(&mut self, s: &Similarity) {
        for p in &mut self.positions {
            let q = s.apply_point(&Point3::new(
                f64::from(p[0]),
                f64::from(p[1]),
                f64::from(p[2]),
            ));
            *p = [q.x as f32, q.y as f32, q.z as f32];
        }
        for n in &mut self.normals {
            let m = s.rotation * Vector3::new(f64::from(n[0]), f64::from(n[1]), f64::from(n[2]));
            *n = [m.x as f32, m.y as f32, m.z as f32];
        }
    }
}

/// The density the surface is drawn at.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Threshold {
    /// The density the field has where the views see its surface: the lower quartile of the
    /// density at the rendered depth of their opaque pixels ([`MeshOptions::views`]), so that
    /// the level set passes through the surface the renders show, whatever the density's
    /// scale (three quarters of those points inside it: a median leaves holes where a thin
    /// shell's density peaks lower). Without views, the density at which one grid cell is
    /// half opaque (`ln 2 / cell`).
    Auto,
    /// This density (`sigma`, per model unit).
    Density(f32),
}

/// How to extract a mesh.
#[derive(Debug, Clone, PartialEq)]
pub struct MeshOptions {
    /// Grid cells along the region's longest side.
    pub resolution: usize,
    /// The density of the surface.
    pub threshold: Threshold,
    /// The region to mesh, model units ([`default_region`] when `None`).
    pub region: Option<Aabb>,
    /// Connected pieces with fewer than this fraction of all triangles are removed (floaters);
    /// 0 keeps everything.
    pub min_component: f64,
    /// Whether to render vertex colours (else grey).
    pub colours: bool,
    /// Views that calibrate [`Threshold::Auto`] (world-unit poses with their intrinsics at
    /// `view_downscale` below the training resolution); a few training views suffice.
    pub views: Vec<(CameraToWorld, Intrinsics)>,
    /// See `views`.
    pub view_downscale: u32,
}

impl Default for MeshOptions {
    fn default() -> Self {
        Self {
            resolution: 256,
            threshold: Threshold::Auto,
            region: None,
            min_component: 0.01,
            colours: true,
            views: Vec::new(),
            view_downscale: 1,
        }
    }
}

/// What [`extract_mesh`] did.
#[derive(Debug, Clone, PartialEq)]
pub struct MeshReport {
    /// The density of the surface.
    pub threshold: f32,
    /// Grid points along each axis.
    pub grid: [usize; 3],
    /// The grid's cell edge, world units.
    pub cell: f32,
    /// The region meshed, world units.
    pub region: Aabb,
    /// Connected pieces kept.
    pub components: usize,
    /// Pieces removed as floaters, and their triangles.
    pub removed_components: usize,
    /// Triangles removed with them.
    pub removed_triangles: usize,
    /// Seconds spent querying the density, and colouring.
    pub seconds: (f64, f64),
}

/// The region a mesh covers by default, model units: the foreground of an unbounded scene's
/// contraction, the occupancy grid's box of a bounded one, and for a model without a grid the
/// cube around the origin whose side is `far - near` (the Blender scenes' objects fit it).
pub fn default_region(model: &Model) -> Aabb {
    match model.marcher() {
        Some(m) => match m.contraction() {
            Some(c) => c.foreground(),
            None => m.grid().aabb(),
        },
        None => {
            let h = 0.5 * (model.config().far - model.config().near);
            Aabb {
                min: [-h; 3],
                max: [h; 3],
            }
        }
    }
}

/// The mesh of `model`'s surface, world units; `progress(done, total)` is called as grid
/// slices are queried.
///
/// # Errors
/// [`ExportError::Invalid`] for a resolution below 2, an empty region or a bad threshold;
/// [`ExportError::Model`] when the networks fail.
pub fn extract_mesh(
    model: &Model,
    options: &MeshOptions,
    progress: &(dyn Fn(usize, usize) + Sync),
) -> Result<(Mesh, MeshReport), ExportError> {
    let region = options.region.unwrap_or_else(|| default_region(model));
    let extent: [f32; 3] = std::array::from_fn(|a| region.max[a] - region.min[a]);
    if !extent.iter().all(|e| e.is_finite() && *e > 0.0) {
        return Err(ExportError::Invalid(format!(
            "the region to mesh is empty or not finite: {:?} to {:?}",
            region.min, region.max
        )));
    }
    if !(2..=2048).contains(&options.resolution) {
        return Err(ExportError::Invalid(format!(
            "a mesh resolution of {} cells: use 2 to 2048",
            options.resolution
        )));
    }
    let cell = extent.iter().copied().fold(0.0, f32::max) / options.resolution as f32;
    let threshold = match options.threshold {
        Threshold::Auto if !options.views.is_empty() => {
            surface_density(model, &options.views, options.view_downscale)?
                .unwrap_or(std::f32::consts::LN_2 / cell)
        }
        Threshold::Auto => std::f32::consts::LN_2 / cell,
        Threshold::Density(t) if t.is_finite() && t > 0.0 => t,
        Threshold::Density(t) => {
            return Err(ExportError::Invalid(format!(
                "a surface density of {t}: use a positive number"
            )));
        }
    };
    let grid: [usize; 3] = std::array::from_fn(|a| (extent[a] / cell).ceil() as usize + 1);
    // One padding layer all round, outside the surface, closes the mesh at the region's faces.
    let padded = grid.map(|n| n as u32 + 2);
    let shape = RuntimeShape::<u32, 3>::new(padded);
    let mut sdf = vec![threshold; shape.usize()];
    let start = Instant::now();
    let mut slice = Vec::with_capacity(grid[0] * grid[1]);
    for z in 0..grid[2] {
        slice.clear();
        for y in 0..grid[1] {
            for x in 0..grid[0] {
                let i = [x, y, z];
                slice.push(std::array::from_fn(|a| region.min[a] + i[a] as f32 * cell));
            }
        }
        let sigma = model.densities(&slice)?;
        for (j, s) in sigma.iter().enumerate() {
            let (x, y) = (j % grid[0], j / grid[0]);
            let at = shape.linearize([x as u32 + 1, y as u32 + 1, z as u32 + 1]) as usize;
            // Inside (negative) where the density is above the threshold; NaN counts outside.
            sdf[at] = if s.is_nan() { threshold } else { threshold - s };
        }
        progress(z + 1, grid[2]);
    }
    let query_seconds = start.elapsed().as_secs_f64();
    let mut buffer = SurfaceNetsBuffer::default();
    surface_nets(&sdf, &shape, [0; 3], padded.map(|n| n - 1), &mut buffer);
    drop(sdf);
    let to_model =
        |p: [f32; 3]| -> [f32; 3] { std::array::from_fn(|a| region.min[a] + (p[a] - 1.0) * cell) };
    let positions: Vec<[f32; 3]> = buffer.positions.iter().map(|&p| to_model(p)).collect();
    let normals: Vec<[f32; 3]> = buffer.normals.iter().map(|&n| unit(n)).collect();
    let triangles: Vec<[u32; 3]> = buffer
        .indices
        .chunks_exact(3)
        .map(|t| oriented([t[0], t[1], t[2]], &positions, &normals))
        .collect();
    let mut mesh = Mesh {
        positions,
        normals,
        colours: Vec::new(),
        triangles,
    };
    let (kept, removed, removed_triangles) =
        remove_small_components(&mut mesh, options.min_component);
    let start = Instant::now();
    mesh.colours = if options.colours {
        vertex_colours(model, &mesh, cell)?
    } else {
        vec![[180; 3]; mesh.positions.len()]
    };
    let colour_seconds = start.elapsed().as_secs_f64();
    let to_world = 1.0 / model.config().scene_scale as f32;
    for p in &mut mesh.positions {
        *p = p.map(|v| v * to_world);
    }
    let report = MeshReport {
        threshold,
        grid,
        cell: cell * to_world,
        region: Aabb {
            min: region.min.map(|v| v * to_world),
            max: region.max.map(|v| v * to_world),
        },
        components: kept,
        removed_components: removed,
        removed_triangles,
        seconds: (query_seconds, colour_seconds),
    };
    Ok((mesh, report))
}

/// The lower quartile of the density at the rendered surface of `views` (`None` when no
/// pixel is opaque).
fn surface_density(
    model: &Model,
    views: &[(CameraToWorld, Intrinsics)],
    downscale: u32,
) -> Result<Option<f32>, ExportError> {
    let options = crate::PointOptions {
        max_points: 20_000,
        ..crate::PointOptions::default()
    };
    let cloud = crate::point_cloud(model, views, downscale, &options, &|_, _| {})?;
    let scale = model.config().scene_scale as f32;
    let points: Vec<[f32; 3]> = cloud
        .positions
        .iter()
        .map(|p| p.map(|v| v * scale))
        .collect();
    let mut sigma: Vec<f32> = model
        .densities(&points)?
        .into_iter()
        .filter(|s| s.is_finite() && *s > 0.0)
        .collect();
    if sigma.is_empty() {
        return Ok(None);
    }
    let rank = sigma.len() / 4;
    let (_, quartile, _) = sigma.select_nth_unstable_by(rank, f32::total_cmp);
    Ok(Some(*quartile))
}

fn unit(v: [f32; 3]) -> [f32; 3] {
    let n = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
    if n > 0.0 && n.is_finite() {
        v.map(|c| c / n)
    } else {
        [0.0; 3]
    }
}

/// The triangle wound counter-clockwise seen from outside (its face normal along its
/// vertices' normals).
fn oriented(t: [u32; 3], positions: &[[f32; 3]], normals: &[[f32; 3]]) -> [u32; 3] {
    let p = t.map(|i| positions[i as usize]);
    let e1: [f32; 3] = std::array::from_fn(|a| p[1][a] - p[0][a]);
    let e2: [f32; 3] = std::array::from_fn(|a| p[2][a] - p[0][a]);
    let face = [
        e1[1] * e2[2] - e1[2] * e2[1],
        e1[2] * e2[0] - e1[0] * e2[2],
        e1[0] * e2[1] - e1[1] * e2[0],
    ];
    let along: f32 = t
        .iter()
        .map(|&i| {
            let n = normals[i as usize];
            face[0] * n[0] + face[1] * n[1] + face[2] * n[2]
        })
        .sum();
    if along < 0.0 { [t[0], t[2], t[1]] } else { t }
}

fn find(parent: &mut [u32], mut i: u32) -> u32 {
    while parent[i as usize] != i {
        let up = parent[parent[i as usize] as usize];
        parent[i as usize] = up;
        i = up;
    }
    i
}

/// Removes connected pieces with fewer than `fraction` of the triangles; returns the pieces
/// kept, removed, and the triangles removed.
fn remove_small_components(mesh: &mut Mesh, fraction: f64) -> (usize, usize, usize) {
    let n = mesh.positions.len();
    let mut parent: Vec<u32> = (0..n as u32).collect();
    for t in &mesh.triangles {
        let (a, b, c) = (
            find(&mut parent, t[0]),
            find(&mut parent, t[1]),
            find(&mut parent, t[2]),
        );
        parent[b as usize] = a;
        parent[c as usize] = a;
    }
    let roots: Vec<u32> = (0..n as u32).map(|i| find(&mut parent, i)).collect();
    let mut size = vec![0usize; n];
    for t in &mesh.triangles {
        size[roots[t[0] as usize] as usize] += 1;
    }
    let total = mesh.triangles.len();
    let pieces = size.iter().filter(|&&s| s > 0).count();
    let keep_root = |r: u32| size[r as usize] as f64 >= fraction * total as f64;
    let kept = size
        .iter()
        .enumerate()
        .filter(|&(r, &s)| s > 0 && keep_root(r as u32))
        .count();
    if kept == pieces {
        return (pieces, 0, 0);
    }
    let mut index = vec![u32::MAX; n];
    let mut next = 0u32;
    let (mut positions, mut normals) = (Vec::new(), Vec::new());
    for i in 0..n {
        if size[roots[i] as usize] > 0 && keep_root(roots[i]) {
            index[i] = next;
            next += 1;
            positions.push(mesh.positions[i]);
            normals.push(mesh.normals[i]);
        }
    }
    let before = mesh.triangles.len();
    mesh.triangles = mesh
        .triangles
        .iter()
        .filter(|t| index[t[0] as usize] != u32::MAX)
        .map(|t| t.map(|i| index[i as usize]))
        .collect();
    mesh.positions = positions;
    mesh.normals = normals;
    (kept, pieces - kept, before - mesh.triangles.len())
}

/// Each vertex's colour: a short ray rendered from three cells outside straight in along the
/// normal, with the background's share taken out (the colour of the surface itself).
fn vertex_colours(model: &Model, mesh: &Mesh, cell: f32) -> Result<Vec<[u8; 3]>, ExportError> {
    let background = model.config().background;
    let lead = 3.0 * cell;
    let mut colours = Vec::with_capacity(mesh.positions.len());
    for (positions, normals) in mesh
        .positions
        .chunks(COLOUR_CHUNK)
        .zip(mesh.normals.chunks(COLOUR_CHUNK))
    {
        let rays: Vec<Ray> = positions
            .iter()
            .zip(normals)
            .map(|(&p, &n)| {
                // A vertex without a normal is looked at from above.
                let n = if n == [0.0; 3] { [0.0, 0.0, 1.0] } else { n };
                Ray {
                    origin: std::array::from_fn(|a| p[a] + lead * n[a]),
                    direction: n.map(|v| -v),
                }
            })
            .collect();
        for c in model.render_model_rays(&rays, 0.25 * cell, 2.0 * lead)? {
            colours.push(crate::points::surface_colour(c.rgb, c.opacity, background));
        }
    }
    Ok(colours)
}

/// Up to `n` of `views` (pose and intrinsics), evenly spread, each at most `width` pixels
/// wide (the views [`MeshOptions::views`] calibrates the threshold and colours with): the
/// poses with the intrinsics at the rendered size, and that size's factor below the given one.
pub fn calibration_views(
    views: &[(CameraToWorld, Intrinsics)],
    n: usize,
    width: u32,
) -> (Vec<(CameraToWorld, Intrinsics)>, u32) {
    let Some((_, first)) = views.first() else {
        return (Vec::new(), 1);
    };
    let step = views.len().div_ceil(n.max(1)).max(1);
    let factor = first.width.div_ceil(width.max(1)).max(1);
    let chosen = views
        .iter()
        .step_by(step)
        .map(|(c2w, k)| (*c2w, k.downscaled(factor)))
        .collect();
    (chosen, factor)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn two_triangles_and_a_speck() -> Mesh {
        Mesh {
            positions: vec![
                [0.0; 3],
                [1.0, 0.0, 0.0],
                [0.0, 1.0, 0.0],
                [1.0, 1.0, 0.0],
                [5.0; 3],
                [6.0, 5.0, 5.0],
                [5.0, 6.0, 5.0],
            ],
            normals: vec![[0.0, 0.0, 1.0]; 7],
            colours: Vec::new(),
            triangles: vec![[0, 1, 2], [1, 3, 2], [4, 5, 6]],
        }
    }

    #[test]
    fn small_pieces_are_removed_and_indices_stay_valid() {
        let mut mesh = two_triangles_and_a_speck();
        assert_eq!(remove_small_components(&mut mesh.clone(), 0.0), (2, 0, 0));
        // The speck has 1 of 3 triangles: below a half, it goes.
        assert_eq!(remove_small_components(&mut mesh, 0.5), (1, 1, 1));
        assert_eq!(mesh.positions.len(), 4);
        assert_eq!(mesh.triangles, vec![[0, 1, 2], [1, 3, 2]]);
    }

    #[test]
    fn triangles_turn_to_face_their_normals() {
        let mesh = two_triangles_and_a_speck();
        // [0, 1, 2] is counter-clockwise seen from +z: kept; wound the other way, flipped.
        assert_eq!(
            oriented([0, 1, 2], &mesh.positions, &mesh.normals),
            [0, 1, 2]
        );
        assert_eq!(
            oriented([0, 2, 1], &mesh.positions, &mesh.normals),
            [0, 1, 2]
        );
    }

    #[test]
    fn calibration_views_are_spread_and_no_wider_than_asked() {
        let k = Intrinsics::pinhole(800.0, 800.0, 400.0, 400.0, 800, 800);
        let pose = CameraToWorld::from_isometry(nerf_pose::nalgebra::Isometry3::identity());
        let views: Vec<_> = (0..20).map(|_| (pose, k)).collect();
        let (chosen, factor) = calibration_views(&views, 8, 200);
        assert_eq!(
            (chosen.len(), factor),
            (7, 4),
            "every third of 20 views, 800 / 4 = 200"
        );
        assert_eq!(chosen[0].1.width, 200);
        assert!((chosen[0].1.fx - 200.0).abs() < 1e-9);
        assert_eq!(calibration_views(&[], 8, 200).0.len(), 0);
    }
}
