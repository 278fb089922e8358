//! What can go wrong while processing footage.

use std::path::PathBuf;

/// An error of `nerf process`, naming the file, the program or the stage.
#[derive(Debug, thiserror::Error)]
pub enum ProcessError {
    /// A program the inputs need is not installed.
    #[error(
        "{program}: cannot run it ({why}): install Debian's `{package}` package (apt-get install {package}){hint}"
    )]
    MissingProgram {
        /// The program (`colmap`, `ffmpeg`, ...).
        program: String,
        /// What running it said.
        why: String,
        /// The Debian package that has it.
        package: &'static str,
        /// Another way out (a flag that names another binary).
        hint: &'static str,
    },
    /// An input cannot be used.
    #[error("{path}: {message}")]
    Input {
        /// The input.
        path: PathBuf,
        /// What is wrong with it.
        message: String,
    },
    /// The output folder holds something else.
    #[error("{path}: {message}")]
    Output {
        /// The output folder.
        path: PathBuf,
        /// What is wrong with it.
        message: String,
    },
    /// A stage's program ran and failed.
    #[error("{stage} failed: {message}\nlast lines of {log}:\n{tail}\ntry: {advice}")]
    Stage {
        /// The stage.
        stage: crate::Stage,
        /// What failed.
        message: String,
        /// The log with the program's whole output.
        log: PathBuf,
        /// Its last lines.
        tail: String,
        /// What to try.
        advice: String,
    },
    /// Reading or writing a file.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The I/O error.
        source: std::io::Error,
    },
    /// Reading COLMAP's model.
    #[error(transparent)]
    Colmap(#[from] nerf_colmap::ColmapError),
}

impl ProcessError {
    pub(crate) fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        Self::Io {
            path: path.into(),
            source,
        }
    }

    pub(crate) fn input(path: impl Into<PathBuf>, message: impl Into<String>) -> Self {
        Self::Input {
            path: path.into(),
            message: message.into(),
        }
    }
}
