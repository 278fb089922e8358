//! The model's file: one checkpoint (`nerf_mlp`'s npz with a count and CRC-32 of its values)
//! holding the networks, the hash table, the occupancy grid, optimizer states and JSON
//! metadata `{"model": ModelConfig, "train": ...}`. Files written before typed settings
//! (metadata `{"run": ...}`, checkpoint versions 1 and 2) still load.

use std::path::{Path, PathBuf};

use nerf_mlp::{Adam, ArrayState, Checkpoint, NetworkState};

use crate::config::LegacyRunConfig;
use crate::{Model, ModelConfig, ModelError};

/// The checkpoint's name inside a run folder.
pub const CHECKPOINT_FILE: &str = "checkpoint.npz";

/// `RUN/checkpoint.npz`.
pub fn checkpoint_path(run: &Path) -> PathBuf {
    run.join(CHECKPOINT_FILE)
}

/// Removes the temporaries a killed writer left beside the checkpoint in `run` (they are
/// never read); the number removed.
pub fn remove_stale_temporaries(run: &Path) -> usize {
    nerf_fs::remove_stale_temporaries(run, CHECKPOINT_FILE)
}

/// The Adam states of the trainable parts.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Optimizers {
    /// The coarse network's.
    pub coarse: Option<Adam<f32>>,
    /// The fine network's.
    pub fine: Option<Adam<f32>>,
    /// The position encoding's (a hash table).
    pub position_encoding: Option<Adam<f32>>,
    /// The appearance codes'.
    pub appearance: Option<Adam<f32>>,
    /// The pose corrections'.
    pub poses: Option<Adam<f32>>,
}

/// What a checkpoint holds besides the model.
#[derive(Debug)]
pub struct Saved {
    /// The model.
    pub model: Model,
    /// The optimizer states (all `None` for a model saved without them).
    pub optimizers: Optimizers,
    /// The trainer's state (`null` for a model that was not trained by nerf-rs).
    pub train: serde_json::Value,
}

const DENSITY: &str = "occupancy_density";
const OCCUPIED: &str = "occupancy_occupied";
const TABLE: &str = "position_encoding";
const APPEARANCE: &str = "appearance_codes";
const POSES: &str = "pose_corrections";

impl Model {
    /// Writes the model alone (no optimizer or training state) to `path`, atomically.
    ///
    /// # Errors
    /// [`ModelError::File`] naming the file.
    pub fn save(&self, path: &Path) -> Result<(), ModelError> {
        self.save_checkpoint(path, &Optimizers::default(), serde_json::Value::Null)
    }

    /// Writes the model, the optimizer states and the trainer's state to `path`, atomically
    /// (a killed process leaves the old file or the new one).
    ///
    /// # Errors
    /// [`ModelError::File`] naming the file.
    pub fn save_checkpoint(
        &self,
        path: &Path,
        optimizers: &Optimizers,
        train: serde_json::Value,
    ) -> Result<(), ModelError> {
        if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
            std::fs::create_dir_all(dir).map_err(|e| ModelError::File {
                path: dir.to_path_buf(),
                cause: format!("cannot create: {e}"),
            })?;
        }
        let checkpoint =
            self.to_checkpoint(optimizers, train)
                .map_err(|cause| ModelError::File {
                    path: path.to_path_buf(),
                    cause,
                })?;
        nerf_mlp::save_checkpoint(path, &checkpoint)?;
        Ok(())
    }

    /// An independent copy of the model, made in memory through its checkpoint form (what a
    /// viewer shows of a run while it trains on).
    ///
    /// # Errors
    /// [`ModelError::File`] (named `snapshot`) if the copy does not read back.
    pub fn snapshot(&self) -> Result<Self, ModelError> {
        let name = Path::new("snapshot");
        let checkpoint = self
            .to_checkpoint(&Optimizers::default(), serde_json::Value::Null)
            .map_err(|cause| ModelError::File {
                path: name.to_path_buf(),
                cause,
            })?;
        Ok(Self::from_checkpoint(checkpoint, name)?.model)
    }

    /// The model (and the optimizer states and trainer state given) as a checkpoint.
    fn to_checkpoint(
        &self,
        optimizers: &Optimizers,
        train: serde_json::Value,
    ) -> Result<Checkpoint<f32>, String> {
        let mut networks = vec![NetworkState {
            name: "coarse".into(),
            mlp: self.coarse().clone(),
            adam: optimizers.coarse.clone(),
        }];
        if let Some(fine) = self.fine() {
            networks.push(NetworkState {
                name: "fine".into(),
                mlp: fine.clone(),
                adam: optimizers.fine.clone(),
            });
        }
        let metadata =
            serde_json::to_string(&serde_json::json!({ "model": self.config(), "train": train }))
                .map_err(|e| format!("cannot write the metadata: {e}"))?;
        let mut arrays = vec![];
        if self.position_encoding().num_params() > 0 {
            arrays.push(ArrayState {
                name: TABLE.into(),
                values: self.position_encoding().params().to_vec(),
                adam: optimizers.position_encoding.clone(),
            });
        }
        if self.config().appearance.is_some() {
            arrays.push(ArrayState {
                name: APPEARANCE.into(),
                values: self.appearance_codes().to_vec(),
                adam: optimizers.appearance.clone(),
            });
        }
        if self.config().pose_refinement.is_some() {
            arrays.push(ArrayState {
                name: POSES.into(),
                values: self.pose_corrections().to_vec(),
                adam: optimizers.poses.clone(),
            });
        }
        if let Some(m) = self.marcher() {
            arrays.push(ArrayState {
                name: DENSITY.into(),
                values: m.grid().density().to_vec(),
                adam: None,
            });
            arrays.push(ArrayState {
                name: OCCUPIED.into(),
                values: m
                    .grid()
                    .occupied()
                    .iter()
                    .map(|&o| f32::from(u8::from(o)))
                    .collect(),
                adam: None,
            });
        }
        Ok(Checkpoint {
            networks,
            arrays,
            metadata,
        })
    }

    /// Reads the model of a checkpoint (`nerf eval`, `render`, `explore`).
    ///
    /// # Errors
    /// As [`Model::load_checkpoint`].
    pub fn load(path: &Path) -> Result<Self, ModelError> {
        Ok(Self::load_checkpoint(path)?.model)
    }

    /// Reads a checkpoint: the model, its optimizer states and the trainer's state. Every
    /// value is checked before anything is built from it (the settings, then the encodings'
    /// and the grid's sizes, then the arrays against them), so a crafted file gets an error
    /// naming it, never a panic, a hang or an unbounded allocation.
    ///
    /// # Errors
    /// [`ModelError::File`] naming the file and what is wrong with it.
    pub fn load_checkpoint(path: &Path) -> Result<Saved, ModelError> {
        Self::from_checkpoint(nerf_mlp::load_checkpoint::<f32>(path)?, path)
    }

    /// [`Model::load_checkpoint`] for a checkpoint already parsed (from memory, by
    /// `nerf_mlp::parse_checkpoint`); `path` names it in errors.
    ///
    /// # Errors
    /// As [`Model::load_checkpoint`].
    pub fn from_checkpoint(ckpt: Checkpoint<f32>, path: &Path) -> Result<Saved, ModelError> {
        let named = |e: ModelError| match e {
            ModelError::File { .. } => e,
            other => ModelError::File {
                path: path.to_path_buf(),
                cause: other.to_string(),
            },
        };
        let file = |cause: String| ModelError::File {
            path: path.to_path_buf(),
            cause,
        };
        let meta: serde_json::Value = serde_json::from_str(&ckpt.metadata)
            .map_err(|e| file(format!("metadata is not JSON: {e}")))?;
        let config: ModelConfig = if let Some(m) = meta.get("model") {
            serde_json::from_value(m.clone())
                .map_err(|e| file(format!("the model settings in the metadata: {e}")))?
        } else if let Some(r) = meta.get("run") {
            serde_json::from_value::<LegacyRunConfig>(r.clone())
                .map_err(|e| file(format!("the run settings in the metadata: {e}")))?
                .into()
        } else {
            return Err(file("no model settings in the metadata".into()));
        };
        let mut optimizers = Optimizers::default();
        let (mut coarse, mut fine) = (None, None);
        for net in ckpt.networks {
            match net.name.as_str() {
                "coarse" => {
                    coarse = Some(net.mlp);
                    optimizers.coarse = net.adam;
                }
                "fine" => {
                    fine = Some(net.mlp);
                    optimizers.fine = net.adam;
                }
                _ => {}
            }
        }
        let coarse = coarse.ok_or_else(|| file("no coarse network".into()))?;
        let mut model = Self::new(config, coarse, fine, 0).map_err(named)?;
        let (mut density, mut occupied, mut table, mut codes) = (None, None, false, false);
        let mut poses = false;
        for a in ckpt.arrays {
            match a.name.as_str() {
                TABLE => {
                    let want = model.position_encoding().num_params();
                    if a.values.len() != want {
                        return Err(file(format!(
                            "position encoding has {} parameters, the model's needs {want}",
                            a.values.len()
                        )));
                    }
                    model
                        .position_encoding_params_mut()
                        .copy_from_slice(&a.values);
                    optimizers.position_encoding = a.adam;
                    table = true;
                }
                APPEARANCE => {
                    let want = model.appearance_codes().len();
                    if a.values.len() != want || !a.values.iter().all(|v| v.is_finite()) {
                        return Err(file(format!(
                            "appearance codes: {} values (finite), the model's settings need {want}",
                            a.values.len()
                        )));
                    }
                    model.appearance_codes_mut().copy_from_slice(&a.values);
                    model.set_render_appearance(None).map_err(named)?;
                    optimizers.appearance = a.adam;
                    codes = true;
                }
                POSES => {
                    let want = model.pose_corrections().len();
                    if a.values.len() != want || !a.values.iter().all(|v| v.is_finite()) {
                        return Err(file(format!(
                            "pose corrections: {} values (finite), the model's settings need {want}",
                            a.values.len()
                        )));
                    }
                    model.pose_corrections_mut().copy_from_slice(&a.values);
                    optimizers.poses = a.adam;
                    poses = true;
                }
                DENSITY => density = Some(a.values),
                OCCUPIED => occupied = Some(a.values),
                _ => {}
            }
        }
        if model.config().appearance.is_some() && !codes {
            return Err(file("no appearance codes in the checkpoint".into()));
        }
        if model.config().pose_refinement.is_some() && !poses {
            return Err(file("no pose corrections in the checkpoint".into()));
        }
        if model.position_encoding().num_params() > 0 && !table {
            return Err(file("no position encoding table in the checkpoint".into()));
        }
        // Optimizer states have their arrays' lengths: the checkpoint reader checks them.
        if let (Some(m), Some(d), Some(o)) = (model.marcher_mut(), density, occupied) {
            let grid = m.grid().clone();
            let occupied = o.iter().map(|&v| v > 0.5).collect();
            *m.grid_mut() = grid
                .with_state(d, occupied)
                .map_err(|e| file(format!("the occupancy grid: {e}")))?;
        }
        Ok(Saved {
            model,
            optimizers,
            train: meta
                .get("train")
                .cloned()
                .unwrap_or(serde_json::Value::Null),
        })
    }
}
