//! Writing files atomically, through `nerf_fs`.

use std::path::Path;

use crate::ColmapError;

/// Writes `bytes` to `path` so that a crash leaves either the old file or the new one.
pub(crate) fn write_atomically(path: &Path, bytes: &[u8]) -> Result<(), ColmapError> {
    nerf_fs::write_bytes(path, bytes).map_err(|e| ColmapError::io(path, e))
}

/// `value` as pretty-printed JSON, written atomically.
pub(crate) fn write_json<T: serde::Serialize>(path: &Path, value: &T) -> Result<(), ColmapError> {
    let text = serde_json::to_string_pretty(value)
        .map_err(|e| ColmapError::io(path, std::io::Error::other(e)))?;
    write_atomically(path, text.as_bytes())
}
