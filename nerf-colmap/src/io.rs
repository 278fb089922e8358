//! Writing files atomically, through `nerf_fs`.

use std::path::Path;

use crate::ColmapError;

/// Writes `bytes` to `path` so that a crash leaves either the old file or the new one.
pub(crate) fn write_atomically(path: &Path, bytes: &[u8]) -> Result<(), ColmapError> {
    nerf_fs::write_bytes(path, bytes).map_err(|e| ColmapError::io(path, e))
}
