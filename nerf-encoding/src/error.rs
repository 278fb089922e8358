//! The error type of this crate.

/// What went wrong with an encoding.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[non_exhaustive]
pub enum EncodingError {
    /// An array has the wrong shape.
    #[error("{what}: expected shape {expected:?}, got {got:?}")]
    Shape {
        /// Which array.
        what: &'static str,
        /// The expected shape.
        expected: (usize, usize),
        /// The shape given.
        got: (usize, usize),
    },
    /// The configuration describes no valid encoding.
    #[error("invalid encoding configuration: {0}")]
    Config(String),
}
