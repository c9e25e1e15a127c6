//! What can stop an evaluation step.

use crate::metrics::MetricError;

/// What can stop an evaluation step.
#[derive(Debug, thiserror::Error)]
pub enum EvalError {
    #[error(transparent)]
    Core(#[from] nenv_core::NenvError),
    #[error(transparent)]
    Render(#[from] nenv_render::RenderError),
    #[error(transparent)]
    Metric(#[from] MetricError),
    #[error("{0}")]
    Other(String),
}

pub type Result<T> = std::result::Result<T, EvalError>;
