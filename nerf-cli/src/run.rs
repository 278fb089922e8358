//! A run folder: the networks and everything needed to render with them, in one checkpoint
//! (`RUN/checkpoint.npz`, the render settings in its metadata).

use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, Result, bail};
use ndarray::{Array2, Array3};
use std::sync::Arc;

use nerf_encoding::{Encoding, HashGrid, HashGridConfig, PositionalEncoding, SphericalHarmonics};
use nerf_mlp::{Adam, ArrayState, Checkpoint, Mlp, NetworkState};
use nerf_pose::{CameraToWorld, Intrinsics};
use nerf_render::{
    Aabb, DensityActivation, Field, Marcher, OccupancyGrid, RenderConfig, Spacing, camera_rays,
    render_rays,
};
use serde::{Deserialize, Serialize};

/// Adam states of the coarse network, the fine network and the position encoding.
pub type Optimizers = [Option<Adam<f32>>; 3];

/// How a run's networks are queried and rendered.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RunConfig {
    /// Octaves of the position encoding.
    pub position_frequencies: usize,
    /// Octaves of the direction encoding (used when the network takes directions).
    pub direction_frequencies: usize,
    /// Whether encodings keep the raw input.
    pub include_input: bool,
    /// Near bound.
    pub near: f32,
    /// Far bound.
    pub far: f32,
    /// Coarse samples per ray.
    pub coarse_samples: usize,
    /// Fine samples per ray.
    pub fine_samples: usize,
    /// Background colour.
    pub background: [f32; 3],
    /// Where rays cross a pixel at the training resolution: 0.5 through centres, 0.0 through
    /// corners (the original).
    pub pixel_offset: f64,
    /// `relu` (the original) or `softplus`.
    pub density: String,
    /// The position encoding: absent, the frequency encoding above; else a hash grid.
    #[serde(default)]
    pub hash_grid: Option<HashGridConfig>,
    /// Directions by spherical harmonics of this degree instead of the frequency encoding.
    #[serde(default)]
    pub spherical_harmonics: Option<usize>,
    /// Ray marching through an occupancy grid instead of stratified + hierarchical samples.
    #[serde(default)]
    pub march: Option<MarchConfig>,
    /// World units to model units: every position the networks see is the world position
    /// times this (see [`scene_scale_for`]); `near`, `far`, the scene box and
    /// the marching step are in model units. Poses given to and depths returned by [`Run`]
    /// are in world units.
    #[serde(default = "unit_scale")]
    pub scene_scale: f64,
}

fn unit_scale() -> f64 {
    1.0
}

/// The factor that brings a scene's far bound to 6, the scale the presets are tuned at
/// (Blender scenes have far 6: scale exactly 1, nothing changes). The same scene measured in
/// millimetres or kilometres then trains alike: the networks see the same numbers.
pub fn scene_scale_for(far: f64) -> f64 {
    if far.is_finite() && far > 0.0 {
        (6.0 / far).clamp(1e-30, 1e30)
    } else {
        1.0
    }
}

/// The occupancy grid and marching settings of a run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct MarchConfig {
    /// The scene box (from the training cameras).
    pub aabb_min: [f32; 3],
    pub aabb_max: [f32; 3],
    /// Cells per side.
    pub resolution: usize,
    /// Step between samples, world units.
    pub step: f32,
    /// Samples per ray at most.
    pub max_samples: usize,
}

impl RunConfig {
    /// The original NeRF's lego settings.
    pub fn original() -> Self {
        Self {
            position_frequencies: 10,
            direction_frequencies: 4,
            include_input: true,
            near: 2.0,
            far: 6.0,
            coarse_samples: 64,
            fine_samples: 128,
            background: [1.0; 3],
            pixel_offset: nerf_render::PIXEL_CORNER,
            density: "relu".into(),
            hash_grid: None,
            spherical_harmonics: None,
            march: None,
            scene_scale: 1.0,
        }
    }
}

/// `c2w` with its position multiplied by `scale`.
pub fn scaled_pose(c2w: &CameraToWorld, scale: f64) -> CameraToWorld {
    CameraToWorld::from_parts(c2w.rotation(), c2w.translation() * scale)
}

/// Pixels rendered per block (bounds the per-ray results held at once).
const BLOCK_RAYS: usize = 16_384;

/// A loaded run.
pub struct Run {
    pub config: RunConfig,
    pub coarse: Mlp<f32>,
    pub fine: Option<Mlp<f32>>,
    pub position_encoding: Box<dyn Encoding<f32>>,
    direction_encoding: Box<dyn Encoding<f32>>,
    /// The occupancy grid and marching settings, when the run marches.
    pub marcher: Option<Arc<Marcher>>,
}

/// One rendered view.
pub struct Rendered {
    pub rgb: Array3<f32>,
    /// Expected depth of the visible surface (0 where nothing is hit).
    pub depth: Array2<f32>,
    pub seconds: f64,
    pub rays: usize,
}

pub fn checkpoint_path(run: &Path) -> PathBuf {
    run.join("checkpoint.npz")
}

impl Run {
    /// A run with fresh encodings (a hash grid initialised from `seed`) and, when it marches,
    /// an occupancy grid with every cell occupied.
    pub fn new(config: RunConfig, coarse: Mlp<f32>, fine: Option<Mlp<f32>>) -> Result<Self> {
        Self::with_seed(config, coarse, fine, 0)
    }

    pub fn with_seed(
        config: RunConfig,
        coarse: Mlp<f32>,
        fine: Option<Mlp<f32>>,
        seed: u64,
    ) -> Result<Self> {
        let position_encoding: Box<dyn Encoding<f32>> = match &config.hash_grid {
            Some(h) => Box::new(HashGrid::<f32>::new(h.clone(), seed)?),
            None => Box::new(PositionalEncoding::new(
                3,
                config.position_frequencies,
                config.include_input,
                1.0,
            )?),
        };
        let direction_encoding: Box<dyn Encoding<f32>> = match config.spherical_harmonics {
            Some(degree) => Box::new(SphericalHarmonics::new(degree)?),
            None => Box::new(PositionalEncoding::new(
                3,
                config.direction_frequencies,
                config.include_input,
                1.0,
            )?),
        };
        for mlp in std::iter::once(&coarse).chain(&fine) {
            if mlp.config().position_dim != position_encoding.output_dim() {
                bail!(
                    "the network takes {} position inputs but the encoding gives {}",
                    mlp.config().position_dim,
                    position_encoding.output_dim()
                );
            }
            if mlp.config().uses_directions()
                && mlp.config().direction_dim != direction_encoding.output_dim()
            {
                bail!(
                    "the network takes {} direction inputs but the encoding gives {}",
                    mlp.config().direction_dim,
                    direction_encoding.output_dim()
                );
            }
        }
        let marcher = config.march.as_ref().map(|m| {
            let aabb = Aabb {
                min: m.aabb_min,
                max: m.aabb_max,
            };
            Arc::new(Marcher {
                grid: OccupancyGrid::new(aabb, m.resolution, 0.01 / m.step),
                step: m.step,
                max_samples: m.max_samples,
                dense: false,
            })
        });
        Ok(Self {
            config,
            coarse,
            fine,
            position_encoding,
            direction_encoding,
            marcher,
        })
    }

    pub fn save(&self, dir: &Path) -> Result<()> {
        self.save_state(dir, [None, None, None], serde_json::Value::Null)
    }

    /// Writes the checkpoint (atomically) with the networks' Adam states (coarse, fine) and
    /// the training state under `train` in the metadata.
    pub fn save_state(&self, dir: &Path, adam: Optimizers, train: serde_json::Value) -> Result<()> {
        std::fs::create_dir_all(dir)
            .with_context(|| format!("{}: cannot create", dir.display()))?;
        let [adam_coarse, adam_fine, adam_encoding] = adam;
        let mut networks = vec![NetworkState {
            name: "coarse".into(),
            mlp: self.coarse.clone(),
            adam: adam_coarse,
        }];
        if let Some(fine) = &self.fine {
            networks.push(NetworkState {
                name: "fine".into(),
                mlp: fine.clone(),
                adam: adam_fine,
            });
        }
        let metadata =
            serde_json::to_string(&serde_json::json!({ "run": self.config, "train": train }))?;
        let mut arrays = vec![];
        if self.position_encoding.num_params() > 0 {
            arrays.push(ArrayState {
                name: "position_encoding".into(),
                values: self.position_encoding.params().to_vec(),
                adam: adam_encoding,
            });
        }
        if let Some(m) = &self.marcher {
            arrays.push(ArrayState {
                name: "occupancy_density".into(),
                values: m.grid.density.clone(),
                adam: None,
            });
            arrays.push(ArrayState {
                name: "occupancy_occupied".into(),
                values: m
                    .grid
                    .occupied
                    .iter()
                    .map(|&o| f32::from(u8::from(o)))
                    .collect(),
                adam: None,
            });
        }
        nerf_mlp::save_checkpoint(
            &checkpoint_path(dir),
            &Checkpoint {
                networks,
                arrays,
                metadata,
            },
        )?;
        Ok(())
    }

    /// The run, its Adam states (coarse, fine) and the training state of its metadata
    /// (`null` for a run that was not trained here).
    pub fn load_state(dir: &Path) -> Result<(Self, Optimizers, serde_json::Value)> {
        let path = checkpoint_path(dir);
        let ckpt = nerf_mlp::load_checkpoint::<f32>(&path)?;
        let meta: serde_json::Value = serde_json::from_str(&ckpt.metadata)
            .with_context(|| format!("{}: metadata is not JSON", path.display()))?;
        let config: RunConfig = serde_json::from_value(meta["run"].clone())
            .with_context(|| format!("{}: no run settings in the metadata", path.display()))?;
        let mut coarse = None;
        let mut fine = None;
        let mut adam = [None, None, None];
        for net in ckpt.networks {
            match net.name.as_str() {
                "coarse" => {
                    coarse = Some(net.mlp);
                    adam[0] = net.adam;
                }
                "fine" => {
                    fine = Some(net.mlp);
                    adam[1] = net.adam;
                }
                _ => {}
            }
        }
        let coarse = coarse.with_context(|| format!("{}: no coarse network", path.display()))?;
        let mut run =
            Self::new(config, coarse, fine).with_context(|| format!("{}", path.display()))?;
        let mut density = None;
        let mut occupied = None;
        let mut table = false;
        for a in ckpt.arrays {
            match a.name.as_str() {
                "position_encoding" => {
                    let want = run.position_encoding.num_params();
                    if a.values.len() != want {
                        bail!(
                            "{}: position encoding has {} parameters, the run's needs {want}",
                            path.display(),
                            a.values.len()
                        );
                    }
                    run.position_encoding
                        .params_mut()
                        .copy_from_slice(&a.values);
                    adam[2] = a.adam;
                    table = true;
                }
                "occupancy_density" => density = Some(a.values),
                "occupancy_occupied" => occupied = Some(a.values),
                _ => {}
            }
        }
        if run.position_encoding.num_params() > 0 && !table {
            bail!(
                "{}: no position encoding table in the checkpoint",
                path.display()
            );
        }
        if let (Some(m), Some(d), Some(o)) = (run.marcher.as_mut(), density, occupied) {
            let grid = &mut Arc::make_mut(m).grid;
            if d.len() != grid.density.len() || o.len() != grid.occupied.len() {
                bail!("{}: the occupancy grid has the wrong size", path.display());
            }
            grid.density = d;
            grid.occupied = o.iter().map(|&v| v > 0.5).collect();
        }
        Ok((run, adam, meta["train"].clone()))
    }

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
            density_activation: if self.config.density == "softplus" {
                DensityActivation::Softplus
            } else {
                DensityActivation::Relu
            },
            background: self.config.background,
            chunk_rays: 256,
            march: self.marcher.clone(),
        }
    }

    pub fn field<'a>(&'a self, mlp: &'a Mlp<f32>) -> Field<'a> {
        Field {
            mlp,
            position_encoding: self.position_encoding.as_ref(),
            direction_encoding: mlp
                .config()
                .uses_directions()
                .then_some(self.direction_encoding.as_ref()),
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

    /// Renders one view `downscale` times smaller than the training resolution; pixels whose
    /// lens distortion cannot be inverted get the background.
    ///
    /// A low-resolution pixel covers `downscale` training pixels, and its ground truth is
    /// their average, so the ray goes through its centre less the training offset's shift:
    /// `0.5 - (0.5 - pixel_offset) / downscale` (the original's corners: 0 at full size,
    /// 0.469 at 1/16).
    pub fn render(&self, c2w: &CameraToWorld, k: &Intrinsics, downscale: u32) -> Result<Rendered> {
        let start = Instant::now();
        let offset = 0.5 - (0.5 - self.config.pixel_offset) / f64::from(downscale.max(1));
        let rays = camera_rays(&self.to_model(c2w), k, offset);
        let to_world = (1.0 / self.config.scene_scale) as f32;
        let coarse = self.field(&self.coarse);
        let fine = self.fine.as_ref().map(|f| self.field(f));
        let config = self.render_config();
        let (w, h) = (k.width as usize, k.height as usize);
        let mut rgb = Array3::<f32>::zeros((h, w, 3));
        let mut depth = Array2::<f32>::zeros((h, w));
        // Blocks of pixels, so that per-ray results (weights included) never exist for the
        // whole image at once: memory does not grow with the image size.
        let mut traced = 0;
        for (block, pixels) in rays.chunks(BLOCK_RAYS).enumerate() {
            let valid: Vec<nerf_render::Ray> = pixels.iter().flatten().copied().collect();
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
            seconds: start.elapsed().as_secs_f64(),
            rays: traced,
        })
    }
}

/// Writes `bytes` to `path` through a temporary file in the same folder and a rename, so
/// that `path` is either the old file or the complete new one.
pub fn write_atomically(path: &Path, bytes: &[u8]) -> Result<()> {
    let dir = match path.parent() {
        Some(p) if !p.as_os_str().is_empty() => p,
        _ => Path::new("."),
    };
    let mut tmp = tempfile::NamedTempFile::new_in(dir)
        .with_context(|| format!("{}: cannot create a temporary file", dir.display()))?;
    tmp.write_all(bytes)
        .and_then(|()| tmp.as_file().sync_all())
        .with_context(|| format!("{}: cannot write", path.display()))?;
    // Temporary files are private (0600); outputs get the usual rw-r--r--.
    #[cfg(unix)]
    {
        use std::os::unix::fs::PermissionsExt;
        tmp.as_file()
            .set_permissions(std::fs::Permissions::from_mode(0o644))
            .with_context(|| format!("{}: cannot set permissions", path.display()))?;
    }
    tmp.persist(path)
        .with_context(|| format!("{}: cannot write", path.display()))?;
    Ok(())
}

/// Writes an RGB image in `[0, 1]` as an 8-bit PNG, atomically.
pub fn write_png(path: &Path, rgb: &Array3<f32>) -> Result<()> {
    let (h, w, _) = rgb.dim();
    let img = image::RgbImage::from_fn(w as u32, h as u32, |x, y| {
        image::Rgb(std::array::from_fn(|c| {
            (rgb[[y as usize, x as usize, c]].clamp(0.0, 1.0) * 255.0).round() as u8
        }))
    });
    let mut bytes = std::io::Cursor::new(Vec::new());
    img.write_to(&mut bytes, image::ImageFormat::Png)
        .with_context(|| format!("{}: cannot encode", path.display()))?;
    write_atomically(path, bytes.get_ref())
}

/// The coarse network's density `sigma` (activated) at `points`, in parallel chunks.
pub fn densities(run: &Run, points: &[[f32; 3]]) -> Result<Vec<f32>> {
    use rayon::prelude::*;
    let field = run.field(&run.coarse);
    let activation = run.render_config().density_activation;
    let chunks: Vec<Vec<f32>> =
        points
            .par_chunks(8192)
            .map(|chunk| -> Result<Vec<f32>> {
                let p = Array2::from_shape_fn((chunk.len(), 3), |(i, c)| chunk[i][c]);
                let enc = field.position_encoding.encode(&p.view())?;
                let out =
                    match field.direction_encoding {
                        Some(d) => {
                            let dirs = Array2::from_shape_fn((chunk.len(), 3), |(_, c)| {
                                if c == 2 { 1.0 } else { 0.0 }
                            });
                            let de = d.encode(&dirs.view())?;
                            field.mlp.forward(&enc.view(), Some(&de.view()))?
                        }
                        None => field.mlp.forward(&enc.view(), None)?,
                    };
                Ok(out
                    .density
                    .iter()
                    .map(|&raw| match activation {
                        DensityActivation::Relu => raw.max(0.0),
                        _ => raw.max(0.0) + (-raw.abs()).exp().ln_1p(),
                    })
                    .collect())
            })
            .collect::<Result<_>>()?;
    Ok(chunks.concat())
}
