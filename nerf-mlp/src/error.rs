//! The error type of this crate.

/// What went wrong in a network operation.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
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
}
