//! Reading NumPy `.npy` arrays and `.npz` archives from untrusted bytes without panics,
//! hangs or unbounded allocation.
//!
//! `npyz` does the decoding; this crate checks first what it would trust: the header length
//! against the bytes present (npyz allocates what the header claims), the header's bracket
//! nesting (its Python-literal parser backtracks exponentially on deep nesting), the element
//! count against the data present, and, for archives, each entry's declared size against its
//! compressed size (deflate inflates at most ~1032:1) before anything is inflated.
//!
//! ```
//! let mut bytes = Vec::new();
//! {
//!     use npyz::WriterBuilder;
//!     let mut w = npyz::WriteOptions::new().default_dtype().shape(&[2, 2]).writer(&mut bytes).begin_nd().unwrap();
//!     w.extend([1.0f32, 2.0, 3.0, 4.0]).unwrap();
//!     w.finish().unwrap();
//! }
//! let (shape, data) = nerf_npy::read_f64(&bytes).unwrap();
//! assert_eq!((shape, data), (vec![2, 2], vec![1.0, 2.0, 3.0, 4.0]));
//! assert!(nerf_npy::read_f64(&bytes[..bytes.len() - 1]).is_err());
//! ```
#![deny(missing_docs)]

use std::io::{Cursor, Read};

pub use npyz;

/// What is wrong with an array or archive.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum NpyError {
    /// The bytes are not a valid `.npy` file.
    #[error("not a valid .npy array: {0}")]
    Array(String),
    /// The bytes are not a valid `.npz` archive.
    #[error("not a valid .npz archive: {0}")]
    Archive(String),
}

/// Deepest bracket nesting accepted in a header: a plain dtype needs 2 (`{... (2, 3)}`), a
/// structured one a few more.
const MAX_NESTING: usize = 6;
/// Inflation accepted for a deflated entry (deflate's limit is ~1032:1).
const MAX_INFLATION: u64 = 1100;

/// Checks the fixed part of an `.npy` header: the magic, the version, a header length
/// that fits in `bytes`, and a header text that is ASCII with shallow nesting.
///
/// # Errors
/// [`NpyError::Array`] saying which.
pub fn check_header(bytes: &[u8]) -> Result<(), NpyError> {
    let bad = |m: String| Err(NpyError::Array(m));
    if bytes.len() < 10 || &bytes[..6] != b"\x93NUMPY" {
        return bad("no \\x93NUMPY magic (truncated or another format)".into());
    }
    let (len, start) = match bytes[6] {
        1 => (
            usize::from(u16::from_le_bytes([bytes[8], bytes[9]])),
            10usize,
        ),
        2 | 3 if bytes.len() >= 12 => (
            u32::from_le_bytes([bytes[8], bytes[9], bytes[10], bytes[11]]) as usize,
            12,
        ),
        v => return bad(format!("unsupported format version {v}")),
    };
    let Some(header) = bytes.get(start..start.saturating_add(len)) else {
        return bad(format!(
            "the header claims {len} bytes but {} follow: truncated",
            bytes.len() - start.min(bytes.len())
        ));
    };
    if !header.is_ascii() {
        return bad("the header is not ASCII".into());
    }
    let mut depth = 0usize;
    for &b in header {
        match b {
            b'(' | b'[' | b'{' => {
                depth += 1;
                if depth > MAX_NESTING {
                    return bad(format!("the header nests deeper than {MAX_NESTING}"));
                }
            }
            b')' | b']' | b'}' => depth = depth.saturating_sub(1),
            _ => {}
        }
    }
    check_shape(header)
}

/// The shape's element count must fit in a u64 (npyz multiplies without checking).
fn check_shape(header: &[u8]) -> Result<(), NpyError> {
    let bad = |m: &str| Err(NpyError::Array(m.into()));
    let text = std::str::from_utf8(header).unwrap_or_default();
    let Some(at) = text.find("'shape'").or_else(|| text.find("\"shape\"")) else {
        return bad("the header has no 'shape'");
    };
    let rest = &text[at + 7..];
    let (Some(open), Some(close)) = (rest.find('('), rest.find(')')) else {
        return bad("the header's shape is not a tuple");
    };
    if close < open {
        return bad("the header's shape is not a tuple");
    }
    let mut count: u64 = 1;
    for dim in rest[open + 1..close]
        .split(',')
        .map(str::trim)
        .filter(|d| !d.is_empty())
    {
        let Ok(d) = dim.trim_end_matches('L').parse::<u64>() else {
            return bad("the header's shape holds a non-integer");
        };
        let Some(c) = count.checked_mul(d) else {
            return bad("the header's shape overflows");
        };
        count = c;
    }
    Ok(())
}

/// Parses an array of any element type npyz can read as `T`, with its shape.
///
/// # Errors
/// [`NpyError::Array`]: a bad header, an element count that overflows or exceeds the data
/// present, a dtype that cannot be read as `T`, data cut short.
pub fn read<T: npyz::Deserialize>(bytes: &[u8]) -> Result<(Vec<u64>, Vec<T>), NpyError> {
    check_header(bytes)?;
    let file = npyz::NpyFile::new(bytes).map_err(|e| NpyError::Array(e.to_string()))?;
    let shape = file.shape().to_vec();
    let count = shape
        .iter()
        .try_fold(1u64, |acc, &d| acc.checked_mul(d))
        .ok_or_else(|| NpyError::Array(format!("shape {shape:?} overflows")))?;
    let item = file.dtype().num_bytes().unwrap_or(1).max(1) as u64;
    if count
        .checked_mul(item)
        .is_none_or(|n| n > bytes.len() as u64)
    {
        return Err(NpyError::Array(format!(
            "shape {shape:?} needs {count} elements of {item} bytes, the file has {} bytes: truncated",
            bytes.len()
        )));
    }
    let data = file
        .into_vec::<T>()
        .map_err(|e| NpyError::Array(e.to_string()))?;
    Ok((shape, data))
}

/// Parses a float array (f32 or f64 on disk) as f64, with its shape.
///
/// # Errors
/// As [`read`].
pub fn read_f64(bytes: &[u8]) -> Result<(Vec<u64>, Vec<f64>), NpyError> {
    check_header(bytes)?;
    let file = npyz::NpyFile::new(bytes).map_err(|e| NpyError::Array(e.to_string()))?;
    match file.dtype() {
        npyz::DType::Plain(t) if t.size_field() == 4 => {
            let (shape, data) = read::<f32>(bytes)?;
            Ok((shape, data.into_iter().map(f64::from).collect()))
        }
        _ => read::<f64>(bytes),
    }
}

/// An `.npz` archive over bytes in memory.
#[derive(Debug)]
pub struct Npz<'a> {
    zip: npyz::zip::ZipArchive<Cursor<&'a [u8]>>,
}

impl<'a> Npz<'a> {
    /// Opens the archive.
    ///
    /// # Errors
    /// [`NpyError::Archive`] when `bytes` is not a readable zip file (truncated, say).
    pub fn new(bytes: &'a [u8]) -> Result<Self, NpyError> {
        let zip = npyz::zip::ZipArchive::new(Cursor::new(bytes))
            .map_err(|e| NpyError::Archive(e.to_string()))?;
        Ok(Self { zip })
    }

    /// The names of the arrays (entry names without `.npy`).
    pub fn names(&self) -> Vec<String> {
        self.zip
            .file_names()
            .filter_map(|n| n.strip_suffix(".npy"))
            .map(str::to_owned)
            .collect()
    }

    /// The bytes of array `name` (`name.npy` in the archive), or `None` when absent; never
    /// more than the entry's declared size, and the declared size no more than deflate could
    /// produce from the compressed bytes present.
    ///
    /// # Errors
    /// [`NpyError::Archive`]: an implausible declared size, a corrupt or truncated entry
    /// (the zip CRC is checked).
    pub fn entry(&mut self, name: &str) -> Result<Option<Vec<u8>>, NpyError> {
        let bad = |m: String| NpyError::Archive(format!("{name}: {m}"));
        let mut file = match self.zip.by_name(&format!("{name}.npy")) {
            Ok(f) => f,
            Err(npyz::zip::result::ZipError::FileNotFound) => return Ok(None),
            Err(e) => return Err(bad(e.to_string())),
        };
        let (size, packed) = (file.size(), file.compressed_size());
        if size > packed.saturating_mul(MAX_INFLATION).saturating_add(4096) {
            return Err(bad(format!(
                "declares {size} bytes from {packed} compressed: corrupt"
            )));
        }
        let mut out = Vec::with_capacity(size.min(1 << 20) as usize);
        (&mut file)
            .take(size)
            .read_to_end(&mut out)
            .map_err(|e| bad(e.to_string()))?;
        if (out.len() as u64) != size {
            return Err(bad(format!(
                "holds {} of its {size} bytes: truncated",
                out.len()
            )));
        }
        Ok(Some(out))
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    fn npy(shape: &[u64], data: &[f32]) -> Vec<u8> {
        use npyz::WriterBuilder;
        let mut out = Vec::new();
        let mut w = npyz::WriteOptions::new()
            .default_dtype()
            .shape(shape)
            .writer(&mut out)
            .begin_nd()
            .unwrap();
        w.extend(data.iter().copied()).unwrap();
        w.finish().unwrap();
        out
    }

    #[test]
    fn deep_nesting_and_huge_header_lengths_are_refused_quickly() {
        let mut bytes = b"\x93NUMPY\x01\x00\x76\x00".to_vec();
        bytes.extend(std::iter::repeat_n(b'[', 0x76));
        let err = read_f64(&bytes).unwrap_err().to_string();
        assert!(err.contains("nests deeper"), "{err}");
        let mut bytes = b"\x93NUMPY\x02\x00\xff\xff\xff\xd0".to_vec();
        bytes.extend(b"{'descr': '<f4'}");
        let err = read_f64(&bytes).unwrap_err().to_string();
        assert!(err.contains("truncated"), "{err}");
    }

    #[test]
    fn overflowing_shapes_are_refused_before_npyz_multiplies() {
        let mut header =
            b"{'descr': '<f4', 'fortran_order': False, 'shape': (4294967296, 4294967296, 2), }"
                .to_vec();
        header.push(b'\n');
        let mut bytes = b"\x93NUMPY\x01\x00".to_vec();
        bytes.extend((header.len() as u16).to_le_bytes());
        bytes.extend(header);
        let err = read_f64(&bytes).unwrap_err().to_string();
        assert!(err.contains("overflows"), "{err}");
    }

    #[test]
    fn counts_beyond_the_data_are_refused() {
        let good = npy(&[2, 3], &[1.0; 6]);
        assert_eq!(read_f64(&good).unwrap().0, vec![2, 3]);
        for cut in 0..good.len() {
            assert!(read_f64(&good[..cut]).is_err(), "cut at {cut}");
        }
        // A header that claims far more than the 24 bytes of data present.
        let mut header =
            b"{'descr': '<f4', 'fortran_order': False, 'shape': (9999999999, 9999999), }".to_vec();
        while !(header.len() + 11).is_multiple_of(64) {
            header.push(b' ');
        }
        header.push(b'\n');
        let mut bytes = b"\x93NUMPY\x01\x00".to_vec();
        bytes.extend((header.len() as u16).to_le_bytes());
        bytes.extend(header);
        bytes.extend([0u8; 24]);
        let err = read_f64(&bytes).unwrap_err().to_string();
        assert!(err.contains("needs 99999989990000001 elements"), "{err}");
    }
}
