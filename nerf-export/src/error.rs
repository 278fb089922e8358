//! The error type of this crate.

use std::path::PathBuf;

/// What went wrong exporting a scene.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum ExportError {
    /// A setting that cannot work (a resolution of 0, an empty box).
    #[error("{0}")]
    Invalid(String),
    /// Rendering or querying the model failed.
    #[error(transparent)]
    Model(#[from] nerf_model::ModelError),
    /// A file that could not be written, naming it.
    #[error("{}: {source}", path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// The cause.
        source: std::io::Error,
    },
}
