//! The error type of this crate.

use std::path::PathBuf;

/// What went wrong with a model or its file.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum ModelError {
    /// A setting or a part that does not fit the others.
    #[error("{0}")]
    Invalid(String),
    /// A checkpoint that cannot be read or written, naming it.
    #[error("{}: {cause}", path.display())]
    File {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        cause: String,
    },
    /// The checkpoint container (names its file itself).
    #[error(transparent)]
    Checkpoint(#[from] nerf_mlp::MlpError),
    /// An encoding refused its settings.
    #[error(transparent)]
    Encoding(#[from] nerf_encoding::EncodingError),
    /// Rendering failed (a NaN from the network, a bad setting).
    #[error(transparent)]
    Render(#[from] nerf_render::RenderError),
}
