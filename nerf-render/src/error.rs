//! The error type of this crate.

/// What went wrong while rendering.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum RenderError {
    /// The network produced a NaN or infinite value where a finite one is needed.
    #[error("non-finite {what} at ray {ray}, sample {sample}: {value}")]
    NonFinite {
        /// Which quantity.
        what: &'static str,
        /// The ray's index in the batch.
        ray: usize,
        /// The sample's index along the ray.
        sample: usize,
        /// The value.
        value: f32,
    },
    /// Inputs of inconsistent sizes, or an invalid configuration.
    #[error("invalid render input: {0}")]
    Invalid(String),
    /// The network failed.
    #[error(transparent)]
    Mlp(#[from] nerf_mlp::MlpError),
    /// The encoding failed.
    #[error(transparent)]
    Encoding(#[from] nerf_encoding::EncodingError),
}
