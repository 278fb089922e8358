//! A step's pixels: rays, target colours (and alphas), the training image of each, and with
//! depth supervision the depth targets of pixels that see a sparse point.

use std::path::Path;

use nerf_data::Dataset;
use nerf_model::Model;
use nerf_render::{Ray, pixel_ray, pixel_ray_at, ray_rng};
use rand::Rng;

use super::Trainer;
use crate::{TrainConfig, TrainError};

/// A pixel of a training image where it sees a sparse point of the capture, and the point's
/// depth `t` along the pixel's ray (model units).
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) struct DepthPixel {
    pub(super) x: u32,
    pub(super) y: u32,
    pub(super) t: f32,
}

/// The [`DepthPixel`]s of each training image of `data` (`train`, in order): its observed
/// sparse points ([`nerf_data::observed_points`] of `source`) projected into it, each kept
/// where it lands in the image in front of the camera and its pixel's ray passes within a
/// pixel and a half of it (distortion or rounding aside). Empty when `depth_loss` is 0 or
/// the data has no points.
pub(super) fn depth_pixels_for(
    config: &TrainConfig,
    model: &Model,
    data: &Dataset,
    train: &[usize],
    source: &Path,
) -> Result<Vec<Vec<DepthPixel>>, TrainError> {
    if config.sampling.depth_loss <= 0.0 {
        return Ok(Vec::new());
    }
    let observed = nerf_data::observed_points(source)?;
    if observed.is_empty() {
        return Ok(Vec::new());
    }
    let scale = model.config().scene_scale;
    let offset = model.config().pixel_offset;
    let table = train
        .iter()
        .map(|&i| {
            let v = &data.views[i];
            let Some((_, points)) = observed.iter().find(|(name, _)| v.path.ends_with(name)) else {
                return Vec::new();
            };
            let c2w = model.to_model(&v.c2w);
            let w2c = c2w.inverse();
            let k = &v.intrinsics;
            points
                .iter()
                .filter_map(|p| {
                    let p = nerf_pose::nalgebra::Point3::new(p[0], p[1], p[2]) * scale;
                    let c = w2c.world_to_camera(&p);
                    if c.z.is_nan() || c.z >= 0.0 {
                        return None;
                    }
                    // OpenGL camera axes to OpenCV's normalised coordinates.
                    let (xd, yd) = k.distort(c.x / -c.z, -c.y / -c.z);
                    let (u, w) = (k.fx * xd + k.cx - offset, k.fy * yd + k.cy - offset);
                    let (x, y) = (u.round(), w.round());
                    if !(x >= 0.0 && y >= 0.0 && x < f64::from(k.width) && y < f64::from(k.height))
                    {
                        return None;
                    }
                    let ray = pixel_ray(&c2w, k, x as u32, y as u32, offset)?;
                    let o = nerf_pose::nalgebra::Point3::from(ray.origin.map(f64::from));
                    let d = nerf_pose::nalgebra::Vector3::from(ray.direction.map(f64::from));
                    let t = (p - o).dot(&d) / d.norm_squared();
                    let miss = (p - (o + t * d)).norm();
                    // Within a pixel's footprint at that depth (distortion or rounding aside).
                    let footprint = t * d.norm() / k.fx.min(k.fy);
                    (t > 0.0 && miss <= 1.5 * footprint).then_some(DepthPixel {
                        x: x as u32,
                        y: y as u32,
                        t: t as f32,
                    })
                })
                .collect()
        })
        .collect();
    Ok(table)
}

/// One step's pixels: a ray, a target colour, its alpha (images with alpha only; else empty),
/// its depth target (with depth supervision only, NaN for a ray without one; else empty) and
/// the training image (its place in the training split) of each.
#[derive(Default)]
pub(super) struct Batch {
    pub(super) rays: Vec<Ray>,
    pub(super) targets: Vec<[f32; 3]>,
    pub(super) alphas: Vec<f32>,
    pub(super) depths: Vec<f32>,
    pub(super) images: Vec<u32>,
}

impl Trainer {
    /// The step's rays, target colours and the training image (its place in the training
    /// split) of each: pixels drawn uniformly over the training images (inside the centre
    /// crop during the first steps), from the stream (seed, step).
    pub(super) fn batch(&self) -> Batch {
        let c = &self.state.config;
        let n = c.optimizer.rays_per_step;
        let mut rng = ray_rng(self.state.seed() ^ 0x00ba_7c4e_5eed, self.state.step);
        let crop = self.state.step < c.schedule.centre_crop_steps;
        let fraction = c.schedule.centre_crop_fraction;
        let mut batch = Batch {
            rays: Vec::with_capacity(n),
            targets: Vec::with_capacity(n),
            alphas: Vec::with_capacity(if self.data.alphas.is_empty() { 0 } else { n }),
            images: Vec::with_capacity(n),
            ..Batch::default()
        };
        let train = &self.split.train;
        // Depth rays first: through pixels that see a sparse point, from images that have any.
        let seeing: Vec<usize> = (0..self.depth_pixels.len())
            .filter(|&i| !self.depth_pixels[i].is_empty())
            .collect();
        if !seeing.is_empty() {
            let wanted = ((n as f64 * f64::from(c.sampling.depth_rays)).round() as usize).min(n);
            for _ in 0..wanted {
                let image = seeing[rng.random_range(0..seeing.len())];
                let pixels = &self.depth_pixels[image];
                let p = pixels[rng.random_range(0..pixels.len())];
                if self.push_pixel(&mut batch, &mut rng, image, p.x, p.y) {
                    batch.depths.push(p.t);
                }
            }
        }
        let depth_rays = batch.rays.len();
        let mut misses = 0usize;
        while batch.rays.len() < n {
            let image = rng.random_range(0..train.len());
            let v = &self.data.views[train[image]];
            let (w, h) = (v.intrinsics.width, v.intrinsics.height);
            let range = |n: u32| {
                if crop {
                    let side = ((f64::from(n) * fraction).round() as u32).max(1);
                    let start = (n - side) / 2;
                    start..start + side
                } else {
                    0..n
                }
            };
            let x = rng.random_range(range(w));
            let y = rng.random_range(range(h));
            // A pixel whose distortion cannot be inverted; give up on pathological cameras
            // rather than loop forever.
            if !self.push_pixel(&mut batch, &mut rng, image, x, y) {
                misses += 1;
                if misses > 100 * n {
                    break;
                }
            }
        }
        if depth_rays > 0 {
            batch.depths.resize(batch.rays.len(), f32::NAN);
        }
        batch
    }

    /// Adds the ray through pixel (`x`, `y`) of training image `image` (its place in the
    /// split) to `batch`, with its target colour and alpha; false where the pixel has no ray.
    /// With `pixel_jitter` the ray passes through a random point of the pixel (two draws of
    /// `rng`), else through the model's pixel offset.
    fn push_pixel(
        &self,
        batch: &mut Batch,
        rng: &mut impl Rng,
        image: usize,
        x: u32,
        y: u32,
    ) -> bool {
        let view = self.split.train[image];
        let v = &self.data.views[view];
        let c2w = self.model.to_model(&v.c2w);
        let ray = if self.state.config.sampling.pixel_jitter {
            let (u, w) = (rng.random::<f64>(), rng.random::<f64>());
            pixel_ray_at(&c2w, &v.intrinsics, f64::from(x) + u, f64::from(y) + w)
        } else {
            pixel_ray(&c2w, &v.intrinsics, x, y, self.model.config().pixel_offset)
        };
        let Some(ray) = ray else {
            return false;
        };
        let ray = match self.model.pose_correction(image) {
            Some(c) => {
                let (origin, direction) = c.apply(ray.origin, ray.direction);
                Ray { origin, direction }
            }
            None => ray,
        };
        let img = &self.data.images[view];
        let (x, y) = (x as usize, y as usize);
        batch.rays.push(ray);
        batch
            .targets
            .push([img[[y, x, 0]], img[[y, x, 1]], img[[y, x, 2]]]);
        if let Some(a) = self.data.alphas.get(view) {
            batch.alphas.push(f32::from(a[[y, x]]) / 255.0);
        }
        batch.images.push(image as u32);
        true
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::TrainConfig;

    /// Depth supervision on the statue: nearly every sparse point a training image sees
    /// becomes a depth pixel, each within a pixel and a half of the COLMAP feature that
    /// observed it (at the loaded resolution), at a depth in front of the camera; and the
    /// run says so at start.
    #[test]
    fn the_statues_points_land_on_their_features() {
        let Some(source) = nerf_tests::data_dir("colmap_statue") else {
            return;
        };
        let downscale = 4;
        let options = nerf_data::LoadOptions {
            downscale,
            ..nerf_data::LoadOptions::default()
        };
        let data = nerf_data::load(&source, &options).unwrap();
        let config = TrainConfig::fast().set("depth_loss=0.1").unwrap();
        let trainer = Trainer::new(config, data, &source).unwrap();
        let model = nerf_colmap::Reconstruction::read(&source.join("sparse/0")).unwrap();
        assert!(trainer.describe().contains("depth supervision at"));
        assert_eq!(trainer.depth_pixels.len(), trainer.split.train.len());
        for (pixels, &view) in trainer.depth_pixels.iter().zip(&trainer.split.train) {
            let path = &trainer.data.views[view].path;
            let image = model
                .images
                .values()
                .find(|i| path.ends_with(&i.name))
                .unwrap();
            let features: Vec<(f64, f64)> = image
                .points2d
                .iter()
                .filter(|p| p.point3d_id.is_some())
                .map(|p| (p.x / f64::from(downscale), p.y / f64::from(downscale)))
                .collect();
            assert!(
                features.len() > 50 && pixels.len() * 10 >= features.len() * 9,
                "{}: {} depth pixels of {} points",
                image.name,
                pixels.len(),
                features.len()
            );
            for p in pixels {
                let (x, y) = (f64::from(p.x) + 0.5, f64::from(p.y) + 0.5);
                let nearest = features
                    .iter()
                    .map(|(u, v)| (u - x).hypot(v - y))
                    .fold(f64::INFINITY, f64::min);
                assert!(nearest <= 1.5, "{}: {p:?} is {nearest} px off", image.name);
                assert!(p.t > 0.0 && p.t.is_finite(), "{p:?}");
            }
        }
    }

    /// With `pixel_jitter` every training ray passes through its own pixel, at a random
    /// point of it (not all at one place); without, through the pixel's centre.
    #[test]
    fn jittered_rays_pass_through_their_pixel() {
        let scene = nerf_scene::SceneConfig {
            width: 16,
            height: 12,
            train_views: 3,
            test_views: 1,
            supersample: 1,
            ..Default::default()
        };
        for jitter in [false, true] {
            let config = TrainConfig::fast()
                .set(&format!("pixel_jitter={jitter}"))
                .unwrap();
            let trainer = Trainer::new(config, nerf_scene::dataset(&scene), "procedural").unwrap();
            let mut rng = ray_rng(7, 0);
            let mut batch = Batch::default();
            let v = &trainer.data.views[trainer.split.train[1]];
            let c2w = trainer.model.to_model(&v.c2w);
            let k = &v.intrinsics;
            let mut offsets = Vec::new();
            for (x, y) in (0..k.height).flat_map(|y| (0..k.width).map(move |x| (x, y))) {
                assert!(trainer.push_pixel(&mut batch, &mut rng, 1, x, y));
                let ray = batch.rays.last().unwrap();
                // A point of the ray back into the image: the point of the pixel it passes.
                let p = ray.at(1.0).map(f64::from);
                let c = c2w
                    .inverse()
                    .world_to_camera(&nerf_pose::nalgebra::Point3::new(p[0], p[1], p[2]));
                let (u, w) = (k.fx * c.x / -c.z + k.cx, k.fy * -c.y / -c.z + k.cy);
                let at = (u.floor(), w.floor());
                assert_eq!(at, (f64::from(x), f64::from(y)), "ray through ({u}, {w})");
                offsets.push((u - at.0, w - at.1));
            }
            let centred = offsets
                .iter()
                .filter(|(u, w)| (u - 0.5).abs() < 1e-4 && (w - 0.5).abs() < 1e-4)
                .count();
            if jitter {
                let spread = |f: fn(&(f64, f64)) -> f64| {
                    let (lo, hi) = offsets
                        .iter()
                        .map(f)
                        .fold((1.0_f64, 0.0_f64), |(a, b), x| (a.min(x), b.max(x)));
                    hi - lo
                };
                assert!(
                    centred < 3,
                    "{centred} of {} rays at a pixel centre",
                    offsets.len()
                );
                assert!(
                    spread(|o| o.0) > 0.9 && spread(|o| o.1) > 0.9,
                    "{offsets:?}"
                );
            } else {
                assert_eq!(centred, offsets.len(), "{offsets:?}");
            }
        }
    }
}
