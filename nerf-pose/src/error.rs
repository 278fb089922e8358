//! The error type of every fallible function in this crate.

/// What went wrong with a rotation, a pose or a set of poses.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum PoseError {
    /// A quaternion component is NaN or infinite.
    #[error("quaternion (qw, qx, qy, qz) = {components:?} has a non-finite component")]
    NonFiniteQuaternion {
        /// The components as given, COLMAP order.
        components: [f64; 4],
    },
    /// All four quaternion components are zero: no rotation is described.
    #[error("quaternion (qw, qx, qy, qz) is zero: it describes no rotation")]
    ZeroQuaternion,
    /// The quaternion's norm is below the smallest normal `f64`, so its direction is not reliable.
    #[error(
        "quaternion (qw, qx, qy, qz) = {components:?} has norm {norm:e}, below the smallest normal f64: too small to normalise reliably"
    )]
    DenormalQuaternion {
        /// The components as given, COLMAP order.
        components: [f64; 4],
        /// Their Euclidean norm.
        norm: f64,
    },
    /// A matrix entry is NaN or infinite.
    #[error("{what} has a non-finite entry at row {row}, column {col}")]
    NonFiniteMatrix {
        /// Which matrix.
        what: &'static str,
        /// Zero-based row.
        row: usize,
        /// Zero-based column.
        col: usize,
    },
    /// The bottom row of a homogeneous rigid transform is not `[0 0 0 1]`.
    #[error("bottom row of a 4x4 rigid transform must be [0 0 0 1], found {row:?}")]
    BadBottomRow {
        /// The row found.
        row: [f64; 4],
    },
    /// The 3x3 block is not orthonormal within the tolerance.
    #[error(
        "rotation block is not orthonormal: max |R^T R - I| = {error:e} exceeds the tolerance {tolerance:e}"
    )]
    NotOrthonormal {
        /// The largest entry of `|R^T R - I|`.
        error: f64,
        /// The tolerance it was checked against.
        tolerance: f64,
    },
    /// The 3x3 block has a negative determinant: a reflection, not a rotation.
    #[error("rotation block has determinant {det}, expected +1 (it is a reflection)")]
    Reflection {
        /// The determinant found.
        det: f64,
    },
    /// A vector or scalar input is NaN or infinite (or overflowed on the way).
    #[error("{what} is not finite")]
    NonFinite {
        /// Which input.
        what: &'static str,
    },
    /// A vector that must have a direction is zero.
    #[error("{what} is the zero vector: it has no direction")]
    ZeroVector {
        /// Which vector.
        what: &'static str,
    },
    /// `look_at` with the up vector parallel or antiparallel to the view direction.
    #[error("up vector is (anti)parallel to the view direction: the camera's roll is undefined")]
    UpParallelToView,
    /// Too few inputs for a statistic.
    #[error("need at least {needed} {what}, got {got}")]
    TooFew {
        /// What was counted.
        what: &'static str,
        /// How many are needed.
        needed: usize,
        /// How many were given.
        got: usize,
    },
    /// Two point sets that must correspond have different lengths.
    #[error("point sets differ in length: {source_len} source points, {target_len} target points")]
    LengthMismatch {
        /// Number of source points.
        source_len: usize,
        /// Number of target points.
        target_len: usize,
    },
    /// All optical axes are (nearly) parallel, so no point is closest to all of them.
    #[error("the optical axes are (nearly) parallel: no unique point is closest to all of them")]
    ParallelAxes,
    /// A point set is coincident or collinear where a spread is needed.
    #[error("the {what} are degenerate (coincident or collinear)")]
    DegeneratePoints {
        /// Which point set.
        what: &'static str,
    },
    /// A scalar parameter is out of its valid range.
    #[error("invalid {name} = {value}: {reason}")]
    InvalidParameter {
        /// The parameter's name.
        name: &'static str,
        /// The value given.
        value: f64,
        /// What is required of it.
        reason: &'static str,
    },
    /// A frame selection (`N` or `A..B`) that does not parse or selects nothing.
    #[error("frames {spec:?}: {reason}")]
    BadFrames {
        /// The text given.
        spec: String,
        /// What is wrong with it.
        reason: String,
    },
}
