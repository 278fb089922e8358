//! The error type of this crate.

use std::path::PathBuf;

/// What went wrong in a network operation.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum MlpError {
    /// The operands of a matrix operation have incompatible shapes.
    #[error("{op}: shapes do not match: lhs {lhs:?}, rhs {rhs:?}, output {out:?}")]
    ShapeMismatch {
        /// The operation.
        op: &'static str,
        /// Shape of the left operand.
        lhs: (usize, usize),
        /// Shape of the right operand.
        rhs: (usize, usize),
        /// Shape of the output.
        out: (usize, usize),
    },
    /// An input array has the wrong shape.
    #[error("{what}: expected shape {expected:?}, got {got:?}")]
    Shape {
        /// Which array.
        what: &'static str,
        /// The expected shape.
        expected: (usize, usize),
        /// The shape given.
        got: (usize, usize),
    },
    /// A network or optimizer configuration is invalid.
    #[error("invalid configuration: {0}")]
    Config(String),
    /// A gradient or parameter is NaN or infinite.
    #[error("{what} has a non-finite value at index {index}")]
    NonFinite {
        /// Which buffer.
        what: &'static str,
        /// The first bad index.
        index: usize,
    },
    /// Reading or writing a file failed.
    #[error("{}: {source}", path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// The cause.
        source: std::io::Error,
    },
    /// A weights or checkpoint file does not hold what it should.
    #[error("{}: {reason}", path.display())]
    BadFile {
        /// The file.
        path: PathBuf,
        /// What is wrong with it.
        reason: String,
    },
}

impl MlpError {
    pub(crate) fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        MlpError::Io {
            path: path.into(),
            source,
        }
    }

    pub(crate) fn bad_file(path: impl Into<PathBuf>, reason: impl Into<String>) -> Self {
        MlpError::BadFile {
            path: path.into(),
            reason: reason.into(),
        }
    }
}
