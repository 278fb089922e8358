//! A coloured point cloud from rendered depth: for every pixel of the given views where the
//! rendered opacity is high, the point at the expected depth along its ray, with the rendered
//! colour.

use nerf_model::Model;
use nerf_pose::{CameraToWorld, Intrinsics};
use nerf_render::pixel_ray;
use rand::SeedableRng;
use rand::seq::index::sample;

use crate::{ExportError, Mesh};

/// How to make a point cloud.
#[derive(Debug, Clone, PartialEq)]
pub struct PointOptions {
    /// Pixels rendered less opaque than this give no point (edges, background, haze).
    pub min_opacity: f32,
    /// At most this many points in all, spread evenly over the views (each view's pixels
    /// subsampled at random).
    pub max_points: usize,
    /// The seed of that subsampling.
    pub seed: u64,
}

impl Default for PointOptions {
    fn default() -> Self {
        Self {
            min_opacity: 0.95,
            max_points: 1_000_000,
            seed: 0,
        }
    }
}

/// The point cloud of `model` seen from `views` (world-unit poses with their intrinsics at
/// `downscale` times below the training resolution), world units; `progress(done, total)`
/// after each view. Normals are left empty.
///
/// # Errors
/// [`ExportError::Invalid`] for an opacity outside `(0, 1]` or no views;
/// [`ExportError::Model`] when rendering fails.
pub fn point_cloud(
    model: &Model,
    views: &[(CameraToWorld, Intrinsics)],
    downscale: u32,
    options: &PointOptions,
    progress: &dyn Fn(usize, usize),
) -> Result<Mesh, ExportError> {
    if !(options.min_opacity > 0.0 && options.min_opacity <= 1.0) {
        return Err(ExportError::Invalid(format!(
            "a minimum opacity of {}: use a value in (0, 1]",
            options.min_opacity
        )));
    }
    if views.is_empty() {
        return Err(ExportError::Invalid("no views to make points from".into()));
    }
    let per_view = options.max_points.div_ceil(views.len());
    let background = model.config().background;
    let offset = model.ray_offset(downscale);
    let mut cloud = Mesh::default();
    for (v, (c2w, k)) in views.iter().enumerate() {
        let r = model.render_view(c2w, k, downscale)?;
        let (h, w) = r.depth.dim();
        let valid: Vec<(usize, usize)> = (0..h)
            .flat_map(|y| (0..w).map(move |x| (y, x)))
            .filter(|&(y, x)| r.opacity[[y, x]] >= options.min_opacity && r.depth[[y, x]] > 0.0)
            .collect();
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(options.seed ^ ((v as u64) << 32));
        let chosen: Vec<usize> = if valid.len() > per_view {
            let mut c = sample(&mut rng, valid.len(), per_view).into_vec();
            c.sort_unstable();
            c
        } else {
            (0..valid.len()).collect()
        };
        for i in chosen {
            let (y, x) = valid[i];
            let Some(ray) = pixel_ray(c2w, k, x as u32, y as u32, offset) else {
                continue;
            };
            cloud.positions.push(ray.at(r.depth[[y, x]]));
            let rgb = std::array::from_fn(|c| r.rgb[[y, x, c]]);
            cloud
                .colours
                .push(surface_colour(rgb, r.opacity[[y, x]], background));
        }
        progress(v + 1, views.len());
    }
    Ok(cloud)
}

/// The colour of the surface itself in a rendered colour of `opacity` over `background` (the
/// background's share taken out; left as rendered below 5% opacity), as 8 bits.
pub(crate) fn surface_colour(rgb: [f32; 3], opacity: f32, background: [f32; 3]) -> [u8; 3] {
    let surface: [f32; 3] = if opacity > 0.05 {
        std::array::from_fn(|k| (rgb[k] - (1.0 - opacity) * background[k]) / opacity)
    } else {
        rgb
    };
    surface.map(|v| (v.clamp(0.0, 1.0) * 255.0).round() as u8)
}
