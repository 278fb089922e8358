//! Networks and optimizer state in one npz file, with the architecture recorded so that a
//! loaded network needs no flags. Written atomically: a temporary file, then a rename.

use std::io::{Cursor, Write};
use std::path::{Path, PathBuf};

use npyz::WriterBuilder;
use npyz::npz::{NpzArchive, NpzWriter};
use serde::{Deserialize, Serialize};

use crate::{Adam, AdamConfig, Mlp, MlpConfig, MlpError, Scalar};

/// One named network with its optimizer state, if any.
#[derive(Debug, Clone, PartialEq)]
pub struct NetworkState<T> {
    /// The name (`coarse`, `fine`, ...); arrays are stored as `NAME.LAYER_kernel`.
    pub name: String,
    /// The network.
    pub mlp: Mlp<T>,
    /// Its Adam state.
    pub adam: Option<Adam<T>>,
}

/// A named flat parameter array (a trainable encoding's table, an occupancy grid) with its
/// optimizer state, if any.
#[derive(Debug, Clone, PartialEq)]
pub struct ArrayState<T> {
    /// The name; stored as `NAME.values`.
    pub name: String,
    /// The values.
    pub values: Vec<T>,
    /// Their Adam state.
    pub adam: Option<Adam<T>>,
}

/// What a checkpoint file holds.
#[derive(Debug, Clone, PartialEq)]
pub struct Checkpoint<T> {
    /// The networks.
    pub networks: Vec<NetworkState<T>>,
    /// Other parameter arrays.
    pub arrays: Vec<ArrayState<T>>,
    /// Caller-defined metadata (the CLI stores its run state as JSON here).
    pub metadata: String,
}

const FORMAT: &str = "nerf-rs checkpoint";
const VERSION: u32 = 1;

#[derive(Serialize, Deserialize)]
struct Header {
    format: String,
    version: u32,
    dtype: String,
    networks: Vec<NetworkHeader>,
    #[serde(default)]
    arrays: Vec<ArrayHeader>,
    metadata: String,
}

#[derive(Serialize, Deserialize)]
struct ArrayHeader {
    name: String,
    len: u64,
    adam: Option<AdamHeader>,
}

#[derive(Serialize, Deserialize)]
struct NetworkHeader {
    name: String,
    config: MlpConfig,
    adam: Option<AdamHeader>,
}

#[derive(Serialize, Deserialize)]
struct AdamHeader {
    config: AdamConfig,
    step: u64,
}

fn dtype_name<T: Scalar>() -> &'static str {
    if std::mem::size_of::<T>() == 4 {
        "f32"
    } else {
        "f64"
    }
}

fn put<T: npyz::AutoSerialize + Copy>(
    w: &mut NpzWriter<Cursor<Vec<u8>>>,
    name: &str,
    shape: &[u64],
    data: &[T],
) -> std::io::Result<()> {
    let mut a = w
        .array::<T>(name, npyz::zip::write::FileOptions::default())?
        .default_dtype()
        .shape(shape)
        .begin_nd()?;
    a.extend(data.iter().copied())?;
    a.finish()
}

/// Writes `checkpoint` to `path` atomically (a sibling temporary file, synced, then renamed
/// over `path`), so that a crash leaves either the old file or the new one.
///
/// # Errors
/// [`MlpError::Io`] naming the file that could not be written.
pub fn save_checkpoint<T: Scalar>(path: &Path, checkpoint: &Checkpoint<T>) -> Result<(), MlpError> {
    let header = Header {
        format: FORMAT.into(),
        version: VERSION,
        dtype: dtype_name::<T>().into(),
        networks: checkpoint
            .networks
            .iter()
            .map(|n| NetworkHeader {
                name: n.name.clone(),
                config: n.mlp.config().clone(),
                adam: n.adam.as_ref().map(|a| AdamHeader {
                    config: *a.config(),
                    step: a.step_count(),
                }),
            })
            .collect(),
        arrays: checkpoint
            .arrays
            .iter()
            .map(|a| ArrayHeader {
                name: a.name.clone(),
                len: a.values.len() as u64,
                adam: a.adam.as_ref().map(|adam| AdamHeader {
                    config: *adam.config(),
                    step: adam.step_count(),
                }),
            })
            .collect(),
        metadata: checkpoint.metadata.clone(),
    };
    let json =
        serde_json::to_vec(&header).map_err(|e| MlpError::io(path, std::io::Error::other(e)))?;
    let mut w = NpzWriter::new(Cursor::new(Vec::new()));
    let write = |w: &mut NpzWriter<Cursor<Vec<u8>>>| -> std::io::Result<()> {
        put(w, "header", &[json.len() as u64], &json)?;
        for net in &checkpoint.networks {
            for layer in net.mlp.layers() {
                let (kernel, bias) = net.mlp.layer_params(layer);
                let k: Vec<T> = kernel.iter().copied().collect();
                put(
                    w,
                    &format!("{}.{}_kernel", net.name, layer.name),
                    &[layer.fan_in as u64, layer.fan_out as u64],
                    &k,
                )?;
                put(
                    w,
                    &format!("{}.{}_bias", net.name, layer.name),
                    &[layer.fan_out as u64],
                    &bias.to_vec(),
                )?;
            }
            if let Some(adam) = &net.adam {
                let (m, v) = adam.moments();
                put(w, &format!("{}.adam_m", net.name), &[m.len() as u64], m)?;
                put(w, &format!("{}.adam_v", net.name), &[v.len() as u64], v)?;
            }
        }
        for a in &checkpoint.arrays {
            put(
                w,
                &format!("{}.values", a.name),
                &[a.values.len() as u64],
                &a.values,
            )?;
            if let Some(adam) = &a.adam {
                let (m, v) = adam.moments();
                put(w, &format!("{}.adam_m", a.name), &[m.len() as u64], m)?;
                put(w, &format!("{}.adam_v", a.name), &[v.len() as u64], v)?;
            }
        }
        Ok(())
    };
    write(&mut w).map_err(|e| MlpError::io(path, e))?;
    let bytes = w
        .zip_writer()
        .finish()
        .map_err(|e| MlpError::io(path, std::io::Error::other(e)))?
        .into_inner();
    write_atomically(path, &bytes)
}

/// Writes `bytes` to a temporary sibling of `path`, syncs it, and renames it over `path`.
///
/// # Errors
/// [`MlpError::Io`] naming the file.
pub(crate) fn write_atomically(path: &Path, bytes: &[u8]) -> Result<(), MlpError> {
    let mut tmp: PathBuf = path.to_path_buf();
    let file_name = path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_else(|| "checkpoint".into());
    tmp.set_file_name(format!(".{file_name}.tmp-{}", std::process::id()));
    let result = (|| {
        let mut f = std::fs::File::create(&tmp)?;
        f.write_all(bytes)?;
        f.sync_all()?;
        std::fs::rename(&tmp, path)
    })();
    if let Err(e) = result {
        let _ = std::fs::remove_file(&tmp);
        return Err(MlpError::io(path, e));
    }
    Ok(())
}

fn read_array<T: npyz::Deserialize, R: std::io::Read + std::io::Seek>(
    archive: &mut NpzArchive<R>,
    path: &Path,
    name: &str,
    shape: &[u64],
) -> Result<Vec<T>, MlpError> {
    let file = archive
        .by_name(name)
        .map_err(|e| MlpError::bad_file(path, format!("array {name}: {e}")))?
        .ok_or_else(|| MlpError::bad_file(path, format!("array {name} is missing")))?;
    if file.shape() != shape {
        return Err(MlpError::bad_file(
            path,
            format!(
                "array {name} has shape {:?}, the recorded architecture needs {shape:?}",
                file.shape()
            ),
        ));
    }
    file.into_vec::<T>()
        .map_err(|e| MlpError::bad_file(path, format!("array {name}: {e}")))
}

/// Reads a checkpoint written by [`save_checkpoint`] with the same scalar type.
///
/// # Errors
/// [`MlpError::Io`] when the file cannot be opened; [`MlpError::BadFile`] naming the file and
/// the cause when it is not a nerf-rs checkpoint, is truncated, was written with another
/// scalar type, or holds an array whose shape does not match the recorded architecture.
pub fn load_checkpoint<T: Scalar>(path: &Path) -> Result<Checkpoint<T>, MlpError> {
    let file = std::fs::File::open(path).map_err(|e| MlpError::io(path, e))?;
    let mut archive = NpzArchive::new(std::io::BufReader::new(file)).map_err(|e| {
        MlpError::bad_file(
            path,
            format!("not a readable npz archive (truncated?): {e}"),
        )
    })?;
    let header_file = archive
        .by_name("header")
        .map_err(|e| MlpError::bad_file(path, format!("header: {e}")))?
        .ok_or_else(|| MlpError::bad_file(path, "no header: not a nerf-rs checkpoint"))?;
    let json: Vec<u8> = header_file
        .into_vec()
        .map_err(|e| MlpError::bad_file(path, format!("header: {e}")))?;
    let header: Header = serde_json::from_slice(&json)
        .map_err(|e| MlpError::bad_file(path, format!("header is not valid: {e}")))?;
    if header.format != FORMAT || header.version != VERSION {
        return Err(MlpError::bad_file(
            path,
            format!(
                "format {:?} version {}, expected {FORMAT:?} version {VERSION}",
                header.format, header.version
            ),
        ));
    }
    if header.dtype != dtype_name::<T>() {
        return Err(MlpError::bad_file(
            path,
            format!(
                "written with {} parameters, read as {}",
                header.dtype,
                dtype_name::<T>()
            ),
        ));
    }
    let mut networks = Vec::new();
    for net in header.networks {
        let mut mlp = Mlp::<T>::zeros(net.config)
            .map_err(|e| MlpError::bad_file(path, format!("network {}: {e}", net.name)))?;
        for index in 0..mlp.layers().len() {
            let layer = mlp.layers()[index].clone();
            let k: Vec<T> = read_array(
                &mut archive,
                path,
                &format!("{}.{}_kernel", net.name, layer.name),
                &[layer.fan_in as u64, layer.fan_out as u64],
            )?;
            let b: Vec<T> = read_array(
                &mut archive,
                path,
                &format!("{}.{}_bias", net.name, layer.name),
                &[layer.fan_out as u64],
            )?;
            let (mut kernel, mut bias) = mlp.layer_params_mut(index);
            kernel.iter_mut().zip(k).for_each(|(d, s)| *d = s);
            bias.iter_mut().zip(b).for_each(|(d, s)| *d = s);
        }
        let adam = match net.adam {
            Some(a) => {
                let n = [mlp.num_params() as u64];
                let m = read_array(&mut archive, path, &format!("{}.adam_m", net.name), &n)?;
                let v = read_array(&mut archive, path, &format!("{}.adam_v", net.name), &n)?;
                Some(
                    Adam::from_state(a.config, m, v, a.step)
                        .map_err(|e| MlpError::bad_file(path, e.to_string()))?,
                )
            }
            None => None,
        };
        networks.push(NetworkState {
            name: net.name,
            mlp,
            adam,
        });
    }
    let mut arrays = Vec::new();
    for a in header.arrays {
        let n = [a.len];
        let values = read_array(&mut archive, path, &format!("{}.values", a.name), &n)?;
        let adam = match a.adam {
            Some(h) => {
                let m = read_array(&mut archive, path, &format!("{}.adam_m", a.name), &n)?;
                let v = read_array(&mut archive, path, &format!("{}.adam_v", a.name), &n)?;
                Some(
                    Adam::from_state(h.config, m, v, h.step)
                        .map_err(|e| MlpError::bad_file(path, e.to_string()))?,
                )
            }
            None => None,
        };
        arrays.push(ArrayState {
            name: a.name,
            values,
            adam,
        });
    }
    Ok(Checkpoint {
        networks,
        arrays,
        metadata: header.metadata,
    })
}
