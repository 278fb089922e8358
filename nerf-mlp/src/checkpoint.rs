//! Networks and optimizer state in one npz file, with the architecture recorded so that a
//! loaded network needs no flags. Written atomically: a temporary file, then a rename.

use std::borrow::Cow;
use std::fs::File;
use std::io::{BufWriter, Seek, Write};

use std::path::Path;

use nerf_npy::Npz;
use npyz::WriterBuilder;
use npyz::npz::NpzWriter;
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
const VERSION: u32 = 2;
/// Version 1 files (no checksum) are still read.
const OLDEST_VERSION: u32 = 1;
/// Deflate inflates at most ~1032:1: a header that claims more parameters than this many
/// times the file's size cannot be backed by the file, and is refused before allocating.
const MAX_INFLATION: usize = 1100;

/// CRC-32 of values as little-endian f64 bytes, whatever the scalar type.
#[derive(Default)]
struct Checksum {
    crc: crc32fast::Hasher,
    values: u64,
}

impl Checksum {
    fn add<T: Scalar>(&mut self, data: &[T]) {
        let mut buf = Vec::with_capacity(8 * 4096);
        for chunk in data.chunks(4096) {
            buf.clear();
            for v in chunk {
                buf.extend_from_slice(&v.to_f64().unwrap_or(f64::NAN).to_le_bytes());
            }
            self.crc.update(&buf);
        }
        self.values += data.len() as u64;
    }
}

#[derive(Serialize, Deserialize)]
struct Header {
    format: String,
    version: u32,
    dtype: String,
    networks: Vec<NetworkHeader>,
    #[serde(default)]
    arrays: Vec<ArrayHeader>,
    metadata: String,
    /// Version 2: the number of values in every array after the header, and the CRC-32 of
    /// their little-endian bytes (as f64) in file order, so that a file cut short or
    /// overwritten in part is never accepted.
    #[serde(default)]
    values: Option<u64>,
    #[serde(default)]
    crc32: Option<u32>,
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

fn put<T: npyz::AutoSerialize + Copy, W: Write + Seek>(
    w: &mut NpzWriter<W>,
    name: &str,
    shape: &[u64],
    data: &[T],
) -> std::io::Result<()> {
    let mut a = w
        // Stored, not deflated: trained parameters hardly compress, and a checkpoint is
        // written during training, where deflating 50 MB would cost seconds.
        .array::<T>(
            name,
            npyz::zip::write::FileOptions::default()
                .compression_method(npyz::zip::CompressionMethod::Stored),
        )?
        .default_dtype()
        .shape(shape)
        .begin_nd()?;
    a.extend(data.iter().copied())?;
    a.finish()
}

/// The arrays written after the header: name, shape, values.
type Entries<'a, T> = Vec<(String, Vec<u64>, Cow<'a, [T]>)>;

/// Appends the Adam moments of `name`, if any, as `NAME.adam_m` and `NAME.adam_v`.
fn push_adam<'a, T: Scalar>(entries: &mut Entries<'a, T>, name: &str, adam: Option<&'a Adam<T>>) {
    if let Some(adam) = adam {
        let (m, v) = adam.moments();
        for (suffix, data) in [("adam_m", m), ("adam_v", v)] {
            entries.push((
                format!("{name}.{suffix}"),
                vec![data.len() as u64],
                Cow::Borrowed(data),
            ));
        }
    }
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
        values: None,
        crc32: None,
    };
    // Every array after the header, in file order.
    let mut entries: Entries<'_, T> = Vec::new();
    for net in &checkpoint.networks {
        for layer in net.mlp.layers() {
            let (kernel, bias) = net.mlp.layer_params(layer);
            entries.push((
                format!("{}.{}_kernel", net.name, layer.name),
                vec![layer.fan_in as u64, layer.fan_out as u64],
                Cow::Owned(kernel.iter().copied().collect()),
            ));
            entries.push((
                format!("{}.{}_bias", net.name, layer.name),
                vec![layer.fan_out as u64],
                Cow::Owned(bias.to_vec()),
            ));
        }
        push_adam(&mut entries, &net.name, net.adam.as_ref());
    }
    for a in &checkpoint.arrays {
        entries.push((
            format!("{}.values", a.name),
            vec![a.values.len() as u64],
            Cow::Borrowed(&a.values[..]),
        ));
        push_adam(&mut entries, &a.name, a.adam.as_ref());
    }
    let mut sum = Checksum::default();
    for (_, _, data) in &entries {
        sum.add(data);
    }
    let header = Header {
        values: Some(sum.values),
        crc32: Some(sum.crc.finalize()),
        ..header
    };
    let json =
        serde_json::to_vec(&header).map_err(|e| MlpError::io(path, std::io::Error::other(e)))?;
    write_atomically(path, |file| {
        let mut w = NpzWriter::new(file);
        put(&mut w, "header", &[json.len() as u64], &json)?;
        for (name, shape, data) in &entries {
            put(&mut w, name, shape, data)?;
        }
        let file = w.zip_writer().finish().map_err(std::io::Error::other)?;
        file.flush()
    })
}

/// Streams `write`'s output to `path` atomically (`nerf_fs::write_with`).
///
/// # Errors
/// [`MlpError::Io`] naming the file.
fn write_atomically(
    path: &Path,
    write: impl FnOnce(&mut BufWriter<File>) -> std::io::Result<()>,
) -> Result<(), MlpError> {
    nerf_fs::write_with(path, write).map_err(|e| MlpError::io(path, e))
}

/// The bytes of array `name`, or an error naming the file.
fn entry(archive: &mut Npz<'_>, path: &Path, name: &str) -> Result<Vec<u8>, MlpError> {
    archive
        .entry(name)
        .map_err(|e| MlpError::bad_file(path, format!("array {name}: {e}")))?
        .ok_or_else(|| MlpError::bad_file(path, format!("array {name} is missing")))
}

fn read_array<T: Scalar>(
    archive: &mut Npz<'_>,
    path: &Path,
    name: &str,
    shape: &[u64],
    sum: &mut Checksum,
) -> Result<Vec<T>, MlpError> {
    let bytes = entry(archive, path, name)?;
    let (found, values) = nerf_npy::read::<T>(&bytes)
        .map_err(|e| MlpError::bad_file(path, format!("array {name}: {e}")))?;
    if found != shape {
        return Err(MlpError::bad_file(
            path,
            format!("array {name} has shape {found:?}, the recorded architecture needs {shape:?}"),
        ));
    }
    sum.add(&values);
    Ok(values)
}

/// The Adam state `NAME.adam_m`, `NAME.adam_v` of `len` values that `header` records, if any.
fn read_adam<T: Scalar>(
    archive: &mut Npz<'_>,
    path: &Path,
    name: &str,
    len: u64,
    header: Option<AdamHeader>,
    sum: &mut Checksum,
) -> Result<Option<Adam<T>>, MlpError> {
    let Some(h) = header else {
        return Ok(None);
    };
    let m = read_array(archive, path, &format!("{name}.adam_m"), &[len], sum)?;
    let v = read_array(archive, path, &format!("{name}.adam_v"), &[len], sum)?;
    Adam::from_state(h.config, m, v, h.step)
        .map(Some)
        .map_err(|e| MlpError::bad_file(path, e.to_string()))
}

/// Reads a checkpoint written by [`save_checkpoint`] with the same scalar type.
///
/// # Errors
/// [`MlpError::Io`] when the file cannot be opened; [`MlpError::BadFile`] naming the file and
/// the cause when it is not a nerf-rs checkpoint, is truncated, was written with another
/// scalar type, or holds an array whose shape does not match the recorded architecture.
pub fn load_checkpoint<T: Scalar>(path: &Path) -> Result<Checkpoint<T>, MlpError> {
    let bytes = std::fs::read(path).map_err(|e| MlpError::io(path, e))?;
    parse_checkpoint(&bytes, path)
}

/// Parses the bytes of a checkpoint file with the checks of [`load_checkpoint`]; `path` only
/// names the source in errors. Nothing is allocated beyond a bounded multiple of
/// `bytes.len()`, whatever the header claims.
///
/// # Errors
/// As [`load_checkpoint`], and a checksum or value count that does not match the header.
pub fn parse_checkpoint<T: Scalar>(bytes: &[u8], path: &Path) -> Result<Checkpoint<T>, MlpError> {
    let budget = bytes.len().saturating_mul(MAX_INFLATION) / std::mem::size_of::<T>();
    let mut sum = Checksum::default();
    let mut archive =
        Npz::new(bytes).map_err(|e| MlpError::bad_file(path, format!("{e} (truncated?)")))?;
    if !archive.names().iter().any(|n| n == "header") {
        return Err(MlpError::bad_file(
            path,
            "no header: not a nerf-rs checkpoint",
        ));
    }
    let (_, json): (_, Vec<u8>) = nerf_npy::read(&entry(&mut archive, path, "header")?)
        .map_err(|e| MlpError::bad_file(path, format!("header: {e}")))?;
    let header: Header = serde_json::from_slice(&json)
        .map_err(|e| MlpError::bad_file(path, format!("header is not valid: {e}")))?;
    if header.format != FORMAT || !(OLDEST_VERSION..=VERSION).contains(&header.version) {
        return Err(MlpError::bad_file(
            path,
            format!(
                "format {:?} version {}, expected {FORMAT:?} version {OLDEST_VERSION} to {VERSION}",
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
    for net in &header.networks {
        net.config
            .validate()
            .map_err(|e| MlpError::bad_file(path, format!("network {}: {e}", net.name)))?;
    }
    let claimed = header
        .networks
        .iter()
        .map(|n| n.config.num_params().and_then(|p| p.checked_mul(3)))
        .chain(
            header
                .arrays
                .iter()
                .map(|a| usize::try_from(a.len).ok().and_then(|l| l.checked_mul(3))),
        )
        .try_fold(0usize, |acc, n| acc.checked_add(n?));
    if claimed.is_none_or(|c| c > budget) {
        return Err(MlpError::bad_file(
            path,
            format!(
                "the header claims more parameters than a file of {} bytes can hold (truncated or corrupt)",
                bytes.len()
            ),
        ));
    }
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
                &mut sum,
            )?;
            let b: Vec<T> = read_array(
                &mut archive,
                path,
                &format!("{}.{}_bias", net.name, layer.name),
                &[layer.fan_out as u64],
                &mut sum,
            )?;
            let (mut kernel, mut bias) = mlp.layer_params_mut(index);
            kernel.iter_mut().zip(k).for_each(|(d, s)| *d = s);
            bias.iter_mut().zip(b).for_each(|(d, s)| *d = s);
        }
        let n = mlp.num_params() as u64;
        let adam = read_adam(&mut archive, path, &net.name, n, net.adam, &mut sum)?;
        networks.push(NetworkState {
            name: net.name,
            mlp,
            adam,
        });
    }
    let mut arrays = Vec::new();
    for a in header.arrays {
        let n = [a.len];
        let values = read_array(
            &mut archive,
            path,
            &format!("{}.values", a.name),
            &n,
            &mut sum,
        )?;
        let adam = read_adam(&mut archive, path, &a.name, a.len, a.adam, &mut sum)?;
        arrays.push(ArrayState {
            name: a.name,
            values,
            adam,
        });
    }
    if header.version >= 2 {
        let (values, crc) = (sum.values, sum.crc.finalize());
        if header.values != Some(values) || header.crc32 != Some(crc) {
            return Err(MlpError::bad_file(
                path,
                format!(
                    "checksum mismatch: the header records {} values{}, the arrays hold {values}{} (a partly written or corrupted file)",
                    header.values.map_or("no".into(), |v| v.to_string()),
                    if header.crc32.is_some() {
                        " and their CRC-32"
                    } else {
                        ""
                    },
                    if header.values == Some(values) {
                        " with another CRC-32"
                    } else {
                        ""
                    },
                ),
            ));
        }
    }
    Ok(Checkpoint {
        networks,
        arrays,
        metadata: header.metadata,
    })
}
