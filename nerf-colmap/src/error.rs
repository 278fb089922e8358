//! The error type of this crate: every error names the file, and the line (text) or byte
//! offset (binary) where it went wrong.

use std::path::PathBuf;

/// What went wrong reading or writing a COLMAP model or a dataset.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum ColmapError {
    /// The file could not be read or written.
    #[error("{}: {source}", path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// The cause.
        source: std::io::Error,
    },
    /// A text file is malformed at a line.
    #[error("{} line {line}: {message}", path.display())]
    Text {
        /// The file.
        path: PathBuf,
        /// One-based line number.
        line: usize,
        /// What is wrong.
        message: String,
    },
    /// A binary file is malformed at a byte offset.
    #[error("{} at byte {offset}: {message}", path.display())]
    Binary {
        /// The file.
        path: PathBuf,
        /// Offset of the field that is wrong.
        offset: u64,
        /// What is wrong.
        message: String,
    },
    /// The model is inconsistent across files (an image naming a missing camera, ...).
    #[error("{}: {message}", path.display())]
    Model {
        /// The file holding the bad reference.
        path: PathBuf,
        /// What is wrong.
        message: String,
    },
}

impl ColmapError {
    /// An I/O error on `path`.
    pub fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        ColmapError::Io {
            path: path.into(),
            source,
        }
    }
}
