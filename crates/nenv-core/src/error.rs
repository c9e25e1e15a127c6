//! The one error type of the library crates.

use std::path::PathBuf;

/// Everything that can go wrong in nenv-core. Errors about files always name the file.
#[derive(Debug, thiserror::Error)]
pub enum NenvError {
    /// Reading or writing a file failed at the operating-system level.
    #[error("{}: {source}", path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// What the operating system said.
        #[source]
        source: std::io::Error,
    },
    /// A file could be read but its content is wrong (truncated, corrupt, unsupported).
    #[error("{}: {reason}", path.display())]
    Format {
        /// The file.
        path: PathBuf,
        /// What is wrong with it.
        reason: String,
    },
    /// Pixels that are NaN, infinite or negative, found while validating a map.
    #[error("{}: {reason}", path.display())]
    InvalidPixels {
        /// The map file.
        path: PathBuf,
        /// How many and where.
        reason: String,
    },
    /// An argument outside what a function accepts (a zero resolution, a size above the limit).
    #[error("invalid argument: {0}")]
    InvalidArgument(String),
    /// The method does not offer this operation (e.g. `invert` on a sampler that is no bijection).
    #[error("{method} does not support {operation}")]
    Unsupported {
        /// The method's name (`hier`, `sh`, ...).
        method: String,
        /// The operation it lacks (`invert`).
        operation: &'static str,
    },
    /// A file the project needs at run time (its `.venv`, `train_py`) is not where it is looked
    /// for (see [`crate::project`]).
    #[error("{0}")]
    NotFound(String),
    /// A neural model or ONNX Runtime failed.
    #[error("{0}")]
    Model(String),
}

/// The result of every fallible function of the crate.
pub type Result<T> = std::result::Result<T, NenvError>;

impl NenvError {
    /// An [`NenvError::Io`] about `path`.
    pub fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        NenvError::Io {
            path: path.into(),
            source,
        }
    }

    /// A [`NenvError::Format`] about `path`.
    pub fn format(path: impl Into<PathBuf>, reason: impl Into<String>) -> Self {
        NenvError::Format {
            path: path.into(),
            reason: reason.into(),
        }
    }
}
