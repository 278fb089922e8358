//! The model: networks, encodings and the occupancy grid, rendering views in world units.

use std::sync::Arc;
use std::time::Instant;

use ndarray::{Array2, Array3};
use nerf_encoding::{Encoding, HashGrid, PositionalEncoding, SphericalHarmonics};
use nerf_mlp::{Mlp, MlpConfig};
use nerf_pose::{CameraToWorld, Intrinsics};
use nerf_render::{
    Aabb, Appearance, AppearanceRows, Contraction, Field, Marcher, OccupancyGrid, Ray,
    RenderConfig, Spacing, camera_rays, render_rays,
};

use crate::{DirectionEncoding, ModelConfig, ModelError, PositionEncoding};

/// Pixels rendered per block (bounds the per-ray results held at once).
const BLOCK_RAYS: usize = 16_384;
/// Points per network call when querying densities.
const DENSITY_CHUNK: usize = 8192;

/// The networks' shape, for [`Model::init`]: the trunk, the colour branch, view directions,
/// and whether there is a fine network.
#[derive(Debug, Clone, PartialEq)]
pub struct NetworkShape {
    /// Width of the trunk layers.
    pub width: usize,
    /// Number of trunk layers.
    pub depth: usize,
    /// Trunk layers after which the encoded position is concatenated again.
    pub skips: Vec<usize>,
    /// Width of the colour branch's hidden layers.
    pub colour_width: usize,
    /// Number of the colour branch's hidden layers.
    pub colour_depth: usize,
    /// Whether colour depends on the view direction.
    pub view_directions: bool,
    /// Whether a fine network gets hierarchical samples.
    pub fine: bool,
}

/// A trained (or training) scene.
pub struct Model {
    config: ModelConfig,
    coarse: Mlp<f32>,
    fine: Option<Mlp<f32>>,
    position_encoding: Box<dyn Encoding<f32>>,
    direction_encoding: Box<dyn Encoding<f32>>,
    marcher: Option<Arc<Marcher>>,
    /// `(images + 1) x dim` appearance codes: one per training image, then the code views are
    /// rendered with (the mean of the others unless set).
    appearance: Vec<f32>,
    /// `images x 6` pose corrections (rotation, then translation; model units), when the
    /// model refines its training cameras.
    poses: Vec<f32>,
}

impl std::fmt::Debug for Model {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Model")
            .field("config", &self.config)
            .field("coarse", self.coarse.config())
            .field("fine", &self.fine.as_ref().map(|m| m.config()))
            .finish_non_exhaustive()
    }
}

/// One rendered view.
#[derive(Debug, Clone)]
pub struct Rendered {
    /// `H x W x 3` colour.
    pub rgb: Array3<f32>,
    /// Expected depth of the visible surface, world units (0 where nothing is hit).
    pub depth: Array2<f32>,
    /// Opacity `sum w_i` in `[0, 1]` (how much of the pixel the surface covers).
    pub opacity: Array2<f32>,
    /// Wall-clock seconds.
    pub seconds: f64,
    /// Rays traced.
    pub rays: usize,
}

/// `c2w` with its position multiplied by `scale`.
pub fn scaled_pose(c2w: &CameraToWorld, scale: f64) -> CameraToWorld {
    CameraToWorld::from_parts(c2w.rotation(), c2w.translation() * scale)
}

fn position_encoding(
    config: &PositionEncoding,
    seed: u64,
) -> Result<Box<dyn Encoding<f32>>, ModelError> {
    Ok(match config {
        PositionEncoding::HashGrid(h) => Box::new(HashGrid::<f32>::new(h.clone(), seed)?),
        PositionEncoding::Frequency {
            frequencies,
            include_input,
        } => Box::new(PositionalEncoding::new(
            3,
            *frequencies,
            *include_input,
            1.0,
        )?),
    })
}

fn direction_encoding(config: &DirectionEncoding) -> Result<Box<dyn Encoding<f32>>, ModelError> {
    Ok(match config {
        DirectionEncoding::SphericalHarmonics { degree } => {
            Box::new(SphericalHarmonics::new(*degree)?)
        }
        DirectionEncoding::Frequency {
            frequencies,
            include_input,
        } => Box::new(PositionalEncoding::new(
            3,
            *frequencies,
            *include_input,
            1.0,
        )?),
    })
}

fn marcher(config: &ModelConfig) -> Result<Option<Arc<Marcher>>, ModelError> {
    let Some(m) = &config.march else {
        return Ok(None);
    };
    let aabb = Aabb::new(m.aabb_min, m.aabb_max)?;
    // instant-ngp's rule: occupied above the density whose opacity over one step is 0.01.
    let threshold = 0.01 / m.step;
    let grid = OccupancyGrid::new(aabb, m.resolution, threshold)?;
    let marcher = match &m.contraction {
        None => Marcher::new(grid, m.step, m.max_samples)?,
        Some(c) => {
            let foreground = Aabb::new(c.foreground_min, c.foreground_max)?;
            let contraction = match &c.perspective {
                None => Contraction::new(foreground),
                Some(p) => Contraction::perspective(p.rotation, p.origin, p.focal, p.near)?,
            };
            Marcher::contracted(grid, contraction, m.step, c.cone, m.max_samples)?
        }
    };
    Ok(Some(Arc::new(marcher)))
}

impl Model {
    /// The original NeRF's published lego model from its exported TensorFlow weights (a
    /// folder with `coarse/` and `fine/`): 8x256 networks, near 2, far 6, 64 + 128 samples,
    /// white background, rays through pixel corners ([`ModelConfig::original`]).
    ///
    /// # Errors
    /// The weight files' errors ([`ModelError::Checkpoint`]), as for [`Model::new`].
    pub fn from_original_weights(dir: &std::path::Path) -> Result<Self, ModelError> {
        let coarse = Mlp::<f32>::from_tf_weights(&dir.join("coarse"))?;
        let fine = Mlp::<f32>::from_tf_weights(&dir.join("fine"))?;
        Self::new(ModelConfig::original(), coarse, Some(fine), 0)
    }

    /// A model from its settings and networks, with fresh encodings (a hash grid initialised
    /// from `encoding_seed`) and, when it marches, an occupancy grid with every cell
    /// occupied. Every setting is checked first.
    ///
    /// # Errors
    /// [`ModelError::Invalid`] for bad settings or networks whose inputs do not match the
    /// encodings; the encodings' and the marcher's own checks.
    pub fn new(
        config: ModelConfig,
        coarse: Mlp<f32>,
        fine: Option<Mlp<f32>>,
        encoding_seed: u64,
    ) -> Result<Self, ModelError> {
        config.validate()?;
        let position_encoding = position_encoding(&config.position_encoding, encoding_seed)?;
        Self::assemble(config, coarse, fine, position_encoding)
    }

    fn assemble(
        config: ModelConfig,
        coarse: Mlp<f32>,
        fine: Option<Mlp<f32>>,
        position_encoding: Box<dyn Encoding<f32>>,
    ) -> Result<Self, ModelError> {
        let direction_encoding = direction_encoding(&config.direction_encoding)?;
        let app_dim = config.appearance.map_or(0, |a| a.dim);
        for mlp in std::iter::once(&coarse).chain(&fine) {
            if app_dim > 0 && !mlp.config().uses_directions() {
                return Err(ModelError::Invalid(
                    "appearance codes need a network with view directions (their colour branch takes them)".into(),
                ));
            }
            if mlp.config().position_dim != position_encoding.output_dim() {
                return Err(ModelError::Invalid(format!(
                    "the network takes {} position inputs but the encoding gives {}",
                    mlp.config().position_dim,
                    position_encoding.output_dim()
                )));
            }
            if mlp.config().uses_directions()
                && mlp.config().direction_dim != direction_encoding.output_dim() + app_dim
            {
                return Err(ModelError::Invalid(format!(
                    "the network takes {} direction inputs but the encoding and appearance codes give {}",
                    mlp.config().direction_dim,
                    direction_encoding.output_dim() + app_dim
                )));
            }
        }
        let marcher = marcher(&config)?;
        let appearance = vec![0.0; config.appearance.map_or(0, |a| (a.images + 1) * a.dim)];
        let poses = vec![0.0; config.pose_refinement.map_or(0, |p| p.images * 6)];
        Ok(Self {
            config,
            coarse,
            fine,
            position_encoding,
            direction_encoding,
            marcher,
            appearance,
            poses,
        })
    }

    /// A freshly initialised model: networks of `shape` sized to the encodings, from `seed`
    /// (coarse `2 seed`, fine `2 seed + 1`, the hash grid `2 seed + 7`). A marching model
    /// has no fine network.
    ///
    /// # Errors
    /// As [`Model::new`], and the network's own checks of `shape`.
    pub fn init(config: ModelConfig, shape: &NetworkShape, seed: u64) -> Result<Self, ModelError> {
        config.validate()?;
        let position_encoding = position_encoding(
            &config.position_encoding,
            seed.wrapping_mul(2).wrapping_add(7),
        )?;
        let direction_dim = if shape.view_directions {
            direction_encoding(&config.direction_encoding)?.output_dim()
                + config.appearance.map_or(0, |a| a.dim)
        } else {
            0
        };
        let mlp_config = MlpConfig {
            position_dim: position_encoding.output_dim(),
            direction_dim,
            width: shape.width,
            depth: shape.depth,
            skips: shape.skips.clone(),
            colour_width: shape.colour_width,
            colour_depth: shape.colour_depth,
            ..MlpConfig::original(0, 0)
        };
        let coarse = Mlp::new(mlp_config.clone(), seed.wrapping_mul(2))?;
        let fine = if shape.fine && config.march.is_none() {
            Some(Mlp::new(mlp_config, seed.wrapping_mul(2).wrapping_add(1))?)
        } else {
            None
        };
        Self::assemble(config, coarse, fine, position_encoding)
    }

    /// The settings.
    pub fn config(&self) -> &ModelConfig {
        &self.config
    }

    /// The coarse (or only) network.
    pub fn coarse(&self) -> &Mlp<f32> {
        &self.coarse
    }

    /// The coarse network, to train it.
    pub fn coarse_mut(&mut self) -> &mut Mlp<f32> {
        &mut self.coarse
    }

    /// The fine network, if any.
    pub fn fine(&self) -> Option<&Mlp<f32>> {
        self.fine.as_ref()
    }

    /// The fine network, to train it.
    pub fn fine_mut(&mut self) -> Option<&mut Mlp<f32>> {
        self.fine.as_mut()
    }

    /// The position encoding (shared by the coarse and fine networks).
    pub fn position_encoding(&self) -> &dyn Encoding<f32> {
        self.position_encoding.as_ref()
    }

    /// The position encoding's trainable parameters (empty for a fixed encoding).
    pub fn position_encoding_params_mut(&mut self) -> &mut [f32] {
        self.position_encoding.params_mut()
    }

    /// The occupancy grid and marching settings, when the model marches.
    pub fn marcher(&self) -> Option<&Marcher> {
        self.marcher.as_deref()
    }

    /// The marcher, to update its grid or switch it to dense sampling.
    pub fn marcher_mut(&mut self) -> Option<&mut Marcher> {
        self.marcher.as_mut().map(Arc::make_mut)
    }

    /// The field of `mlp` (the coarse or the fine network) with this model's encodings, and
    /// the rendering appearance code ([`Model::set_render_appearance`]) if it has codes.
    pub fn field<'a>(&'a self, mlp: &'a Mlp<f32>) -> Field<'a> {
        let images = self.config.appearance.map_or(0, |a| a.images);
        self.field_with(mlp, AppearanceRows::All(images))
    }

    /// The field of `mlp` for a training batch whose ray `i` comes from training image
    /// `images[i]` (its own appearance code).
    pub fn training_field<'a>(&'a self, mlp: &'a Mlp<f32>, images: &'a [u32]) -> Field<'a> {
        self.field_with(mlp, AppearanceRows::PerRay(images))
    }

    /// The field of `mlp` with every ray on appearance code `code` (the model's length).
    fn field_with_code<'a>(&'a self, mlp: &'a Mlp<f32>, code: &'a [f32]) -> Field<'a> {
        let mut field = self.field_with(mlp, AppearanceRows::All(0));
        if let Some(a) = field.appearance.as_mut() {
            a.codes = code;
        }
        field
    }

    fn field_with<'a>(&'a self, mlp: &'a Mlp<f32>, rows: AppearanceRows<'a>) -> Field<'a> {
        Field {
            mlp,
            position_encoding: self.position_encoding.as_ref(),
            direction_encoding: mlp
                .config()
                .uses_directions()
                .then_some(self.direction_encoding.as_ref()),
            appearance: self.config.appearance.map(|a| Appearance {
                codes: &self.appearance,
                dim: a.dim,
                rows,
            }),
        }
    }

    /// The training images' appearance codes, `images x dim` (empty without codes).
    pub fn appearance_codes(&self) -> &[f32] {
        let n = self.config.appearance.map_or(0, |a| a.images * a.dim);
        &self.appearance[..n]
    }

    /// The training images' appearance codes, to train them; call
    /// [`Model::set_render_appearance`] after changing them.
    pub fn appearance_codes_mut(&mut self) -> &mut [f32] {
        let n = self.config.appearance.map_or(0, |a| a.images * a.dim);
        &mut self.appearance[..n]
    }

    /// The code views are rendered with: the mean of the training images' codes (`None`), or
    /// `code`, e.g. one fitted to part of a held-out image (NeRF-W's protocol). Without codes
    /// it does nothing.
    ///
    /// # Errors
    /// [`ModelError::Invalid`] for a code of the wrong length or with non-finite values.
    pub fn set_render_appearance(&mut self, code: Option<&[f32]>) -> Result<(), ModelError> {
        let Some(a) = self.config.appearance else {
            return Ok(());
        };
        let mean = self.mean_appearance();
        let code = code.unwrap_or(&mean);
        self.check_code(code)?;
        self.appearance[a.images * a.dim..].copy_from_slice(code);
        Ok(())
    }

    /// The mean of the training images' appearance codes (empty without codes).
    pub fn mean_appearance(&self) -> Vec<f32> {
        let Some(a) = self.config.appearance else {
            return Vec::new();
        };
        (0..a.dim)
            .map(|k| {
                let sum: f64 = (0..a.images)
                    .map(|i| f64::from(self.appearance[i * a.dim + k]))
                    .sum();
                (sum / a.images as f64) as f32
            })
            .collect()
    }

    /// [`ModelError::Invalid`] unless `code` is one of this model's codes: its length, finite.
    fn check_code(&self, code: &[f32]) -> Result<(), ModelError> {
        let dim = self.config.appearance.map_or(0, |a| a.dim);
        if code.len() != dim || !code.iter().all(|c| c.is_finite()) {
            return Err(ModelError::Invalid(format!(
                "an appearance code of {dim} values (finite) is needed, got {} values",
                code.len()
            )));
        }
        Ok(())
    }

    /// The training cameras' pose corrections, `images x 6` (each a rotation then a
    /// translation, model units, as `nerf_pose::PoseCorrection`); empty without pose
    /// refinement.
    pub fn pose_corrections(&self) -> &[f32] {
        &self.poses
    }

    /// The pose corrections, to train them.
    pub fn pose_corrections_mut(&mut self) -> &mut [f32] {
        &mut self.poses
    }

    /// Training image `image`'s pose correction (model units), if the model has one.
    pub fn pose_correction(&self, image: usize) -> Option<nerf_pose::PoseCorrection> {
        let c = self.poses.get(image * 6..image * 6 + 6)?;
        let mut v = [0.0_f32; 6];
        v.copy_from_slice(c);
        Some(nerf_pose::PoseCorrection::from_slice(&v))
    }

    /// A training camera's pose (world units) with its learned correction applied: its
    /// centre moved, its orientation turned about the centre; the pose itself without one.
    pub fn refined_pose(&self, image: usize, c2w: &CameraToWorld) -> CameraToWorld {
        let Some(c) = self.pose_correction(image) else {
            return *c2w;
        };
        c.apply_to_pose(c2w, self.config.scene_scale)
    }

    /// The code views are rendered with (empty without codes).
    pub fn render_appearance(&self) -> &[f32] {
        let n = self.config.appearance.map_or(0, |a| a.images * a.dim);
        &self.appearance[n..]
    }

    /// The settings rays are rendered with at inference (no jitter, no noise).
    pub fn render_config(&self) -> RenderConfig {
        RenderConfig {
            near: self.config.near,
            far: self.config.far,
            coarse_samples: self.config.coarse_samples,
            fine_samples: if self.fine.is_some() {
                self.config.fine_samples
            } else {
                0
            },
            spacing: Spacing::Depth,
            perturb: false,
            raw_noise_std: 0.0,
            density_activation: self.config.density,
            background: self.config.background,
            chunk_rays: 256,
            march: self.marcher.clone(),
            distortion: 0.0,
            random_background: false,
            train_stop_transmittance: 0.0,
            train_min_alpha: 0.0,
            depth_weight: 0.0,
        }
    }

    /// A world-unit pose in model units (its position times the scene scale).
    pub fn to_model(&self, c2w: &CameraToWorld) -> CameraToWorld {
        scaled_pose(c2w, self.config.scene_scale)
    }

    /// Near and far in world units.
    pub fn world_bounds(&self) -> (f32, f32) {
        let s = self.config.scene_scale as f32;
        (self.config.near / s, self.config.far / s)
    }

    /// The depths a depth map's colours span, world units: near to far, or for an unbounded
    /// scene (whose far bound is nearly infinity) near to twice the foreground's diagonal.
    pub fn depth_range(&self) -> (f32, f32) {
        let (near, far) = self.world_bounds();
        let foreground = self
            .marcher()
            .and_then(|m| m.contraction())
            .map(|c| c.foreground().diagonal() / self.config.scene_scale as f32);
        match foreground {
            Some(d) => (near, far.min(near + 2.0 * d)),
            None => (near, far),
        }
    }

    /// Where rays cross a pixel of an image `downscale` times below the training resolution
    /// (see [`Model::render_view`]).
    pub fn ray_offset(&self, downscale: u32) -> f64 {
        0.5 - (0.5 - self.config.pixel_offset) / f64::from(downscale.max(1))
    }

    /// Renders one view of a camera at `downscale` times below the training resolution (`k`
    /// is the camera at the rendered size); pixels whose lens distortion cannot be inverted
    /// get the background.
    ///
    /// A low-resolution pixel covers `downscale` training pixels, and its ground truth is
    /// their average, so the ray goes through its centre less the training offset's shift:
    /// `0.5 - (0.5 - pixel_offset) / downscale` (the original's corners: 0 at full size,
    /// 0.469 at 1/16).
    ///
    /// # Errors
    /// [`ModelError::Render`] when the networks fail or return NaN.
    pub fn render_view(
        &self,
        c2w: &CameraToWorld,
        k: &Intrinsics,
        downscale: u32,
    ) -> Result<Rendered, ModelError> {
        self.render_view_with_code(c2w, k, downscale, None)
    }

    /// [`Model::render_view`] with the appearance code `code` (e.g. one chosen for the view
    /// from the nearest training cameras) instead of the model's rendering code; `None`, or a
    /// model without codes, renders as [`Model::render_view`].
    ///
    /// # Errors
    /// As [`Model::render_view`]; [`ModelError::Invalid`] for a code of the wrong length or
    /// with non-finite values.
    pub fn render_view_with_code(
        &self,
        c2w: &CameraToWorld,
        k: &Intrinsics,
        downscale: u32,
        code: Option<&[f32]>,
    ) -> Result<Rendered, ModelError> {
        let start = Instant::now();
        let code = match (code, self.config.appearance) {
            (Some(c), Some(_)) => {
                self.check_code(c)?;
                Some(c)
            }
            _ => None,
        };
        let field = |mlp| match code {
            Some(c) => self.field_with_code(mlp, c),
            None => self.field(mlp),
        };
        let offset = self.ray_offset(downscale);
        let rays = camera_rays(&self.to_model(c2w), k, offset);
        let to_world = (1.0 / self.config.scene_scale) as f32;
        let coarse = field(&self.coarse);
        let fine = self.fine.as_ref().map(field);
        let config = self.render_config();
        let (w, h) = (k.width as usize, k.height as usize);
        let mut rgb = Array3::<f32>::zeros((h, w, 3));
        let mut depth = Array2::<f32>::zeros((h, w));
        let mut opacity = Array2::<f32>::zeros((h, w));
        // Blocks of pixels, so that per-ray results (weights included) never exist for the
        // whole image at once: memory does not grow with the image size.
        let mut traced = 0;
        for (block, pixels) in rays.chunks(BLOCK_RAYS).enumerate() {
            let valid: Vec<Ray> = pixels.iter().flatten().copied().collect();
            let out = render_rays(&coarse, fine.as_ref(), &valid, &config, block as u64)?;
            traced += valid.len();
            let mut results = out.iter();
            for (j, ray) in pixels.iter().enumerate() {
                let i = block * BLOCK_RAYS + j;
                let (y, x) = (i / w, i % w);
                match ray.and_then(|_| results.next()) {
                    Some(r) => {
                        let best = r.best();
                        for c in 0..3 {
                            rgb[[y, x, c]] = best.rgb[c];
                        }
                        depth[[y, x]] = best.surface_depth().unwrap_or(0.0) * to_world;
                        opacity[[y, x]] = best.opacity;
                    }
                    None => {
                        for c in 0..3 {
                            rgb[[y, x, c]] = self.config.background[c];
                        }
                    }
                }
            }
        }
        Ok(Rendered {
            rgb,
            depth,
            opacity,
            seconds: start.elapsed().as_secs_f64(),
            rays: traced,
        })
    }

    /// Renders rays given in model units between depths `near` and `far` (model units,
    /// `0 < near < far`), with the rendering settings otherwise: the best pass of each ray.
    ///
    /// # Errors
    /// [`ModelError::Render`] for bad bounds or when the networks fail.
    pub fn render_model_rays(
        &self,
        rays: &[Ray],
        near: f32,
        far: f32,
    ) -> Result<Vec<nerf_render::Composite>, ModelError> {
        let config = RenderConfig {
            near,
            far,
            ..self.render_config()
        };
        let coarse = self.field(&self.coarse);
        let fine = self.fine.as_ref().map(|f| self.field(f));
        let out = render_rays(&coarse, fine.as_ref(), rays, &config, 0)?;
        Ok(out
            .into_iter()
            .map(|r| r.fine.unwrap_or(r.coarse))
            .collect())
    }

    /// The coarse network's density `sigma` (activated) at `points` (model units), in
    /// parallel chunks; the direction, where the network takes one, is `+z`.
    ///
    /// # Errors
    /// [`ModelError::Render`] when the network or an encoding fails.
    pub fn densities(&self, points: &[[f32; 3]]) -> Result<Vec<f32>, ModelError> {
        match self.marcher() {
            Some(m) if m.contraction().is_some() => {
                let field: Vec<[f32; 3]> = points.iter().map(|&p| m.field_point(p)).collect();
                self.field_densities(&field)
            }
            _ => self.field_densities(points),
        }
    }

    /// [`Model::densities`] at points where the field sees them: contracted for an unbounded
    /// scene (the occupancy grid's cells are there), else model units.
    ///
    /// # Errors
    /// As [`Model::densities`].
    pub fn field_densities(&self, points: &[[f32; 3]]) -> Result<Vec<f32>, ModelError> {
        use rayon::prelude::*;
        let field = self.field(&self.coarse);
        let activation = self.config.density;
        let chunks: Vec<Vec<f32>> = points
            .par_chunks(DENSITY_CHUNK)
            .map(|chunk| -> Result<Vec<f32>, ModelError> {
                let p = Array2::from_shape_fn((chunk.len(), 3), |(i, c)| chunk[i][c]);
                let enc = field.position_encoding.encode(&p.view())?;
                let out =
                    match field.direction_encoding {
                        Some(d) => {
                            let dirs = Array2::from_shape_fn((chunk.len(), 3), |(_, c)| {
                                if c == 2 { 1.0 } else { 0.0 }
                            });
                            // Density does not depend on the colour branch's appearance columns.
                            let mut de = Array2::zeros((chunk.len(), field.direction_dim()));
                            d.encode_into(
                                &dirs.view(),
                                &mut de.slice_mut(ndarray::s![.., ..d.output_dim()]),
                            )?;
                            field.mlp.forward(&enc.view(), Some(&de.view()))?
                        }
                        None => field.mlp.forward(&enc.view(), None)?,
                    };
                Ok(out
                    .density
                    .iter()
                    .map(|&raw| activation.sigma(raw))
                    .collect())
            })
            .collect::<Result<_, _>>()?;
        Ok(chunks.concat())
    }
}
