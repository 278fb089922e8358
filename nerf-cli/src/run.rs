//! A run folder: the networks and everything needed to render with them, in one checkpoint
//! (`RUN/checkpoint.npz`, the render settings in its metadata).

use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, Result, bail};
use ndarray::{Array2, Array3};
use nerf_encoding::PositionalEncoding;
use nerf_mlp::{Adam, Checkpoint, Mlp, NetworkState};
use nerf_pose::{CameraToWorld, Intrinsics};
use nerf_render::{DensityActivation, Field, RenderConfig, Spacing, camera_rays, render_rays};
use serde::{Deserialize, Serialize};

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
        }
    }
}

/// Pixels rendered per block (bounds the per-ray results held at once).
const BLOCK_RAYS: usize = 16_384;

/// A loaded run.
pub struct Run {
    pub config: RunConfig,
    pub coarse: Mlp<f32>,
    pub fine: Option<Mlp<f32>>,
    position_encoding: PositionalEncoding,
    direction_encoding: PositionalEncoding,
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
    pub fn new(config: RunConfig, coarse: Mlp<f32>, fine: Option<Mlp<f32>>) -> Result<Self> {
        let position_encoding =
            PositionalEncoding::new(3, config.position_frequencies, config.include_input, 1.0)?;
        let direction_encoding =
            PositionalEncoding::new(3, config.direction_frequencies, config.include_input, 1.0)?;
        for mlp in std::iter::once(&coarse).chain(&fine) {
            if mlp.config().position_dim != position_encoding.output_dim() {
                bail!(
                    "the network takes {} position inputs but the encoding gives {}",
                    mlp.config().position_dim,
                    position_encoding.output_dim()
                );
            }
        }
        Ok(Self {
            config,
            coarse,
            fine,
            position_encoding,
            direction_encoding,
        })
    }

    pub fn save(&self, dir: &Path) -> Result<()> {
        self.save_state(dir, [None, None], serde_json::Value::Null)
    }

    /// Writes the checkpoint (atomically) with the networks' Adam states (coarse, fine) and
    /// the training state under `train` in the metadata.
    pub fn save_state(
        &self,
        dir: &Path,
        adam: [Option<Adam<f32>>; 2],
        train: serde_json::Value,
    ) -> Result<()> {
        std::fs::create_dir_all(dir)
            .with_context(|| format!("{}: cannot create", dir.display()))?;
        let [adam_coarse, adam_fine] = adam;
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
        let arrays = vec![];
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
    pub fn load_state(dir: &Path) -> Result<(Self, [Option<Adam<f32>>; 2], serde_json::Value)> {
        let path = checkpoint_path(dir);
        let ckpt = nerf_mlp::load_checkpoint::<f32>(&path)?;
        let meta: serde_json::Value = serde_json::from_str(&ckpt.metadata)
            .with_context(|| format!("{}: metadata is not JSON", path.display()))?;
        let config: RunConfig = serde_json::from_value(meta["run"].clone())
            .with_context(|| format!("{}: no run settings in the metadata", path.display()))?;
        let mut coarse = None;
        let mut fine = None;
        let mut adam = [None, None];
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
        let run = Self::new(config, coarse, fine).with_context(|| format!("{}", path.display()))?;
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
            march: None,
        }
    }

    pub fn field<'a>(&'a self, mlp: &'a Mlp<f32>) -> Field<'a> {
        Field {
            mlp,
            position_encoding: &self.position_encoding,
            direction_encoding: mlp
                .config()
                .uses_directions()
                .then_some(&self.direction_encoding as &dyn nerf_encoding::Encoding<f32>),
        }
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
        let rays = camera_rays(c2w, k, offset);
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
                        depth[[y, x]] = best.surface_depth().unwrap_or(0.0);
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
