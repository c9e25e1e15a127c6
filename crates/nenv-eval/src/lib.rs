//! nenv-eval: the evaluation behind `nenv eval`. For each map and each method (a sampler and a
//! radiance source, see [`methods`]) it measures memory, build or training time, throughput,
//! the distribution's divergence from the map's, the reconstruction's error and, with a scene,
//! render errors at equal spp and at equal time against a converged reference; then it writes
//! the report (JSON, Markdown, a self-contained HTML page, PNG plots) with the paper-style
//! tables, a scale study and a recommendation.
//!
//! - [`metrics`]: PSNR (tone-mapped and HDR), SSIM, FLIP, relMSE, KL and chi-square.
//! - [`methods`]: the method specs (`pc`, `neural/image`, `sh:32`, ...).
//! - [`runner`]: the evaluation itself ([`runner::run`]).
//! - [`render`]: scenes lit by each map, references kept on disk, background masks.
//! - [`report`], [`html`], [`plot`], [`pictures`]: what is written.
//! - [`speed`]: per-thread throughput by the meter of `nenv_core::timing` (also `nenv bench`'s).
//!
//! The analytic baselines (spherical harmonics, spherical Gaussians) are in
//! [`nenv_core::baseline`], built by the same factory as every other method.

#![deny(unsafe_op_in_unsafe_fn)]

pub mod html;
pub mod methods;
pub mod metrics;
pub mod pictures;
pub mod plot;
pub mod render;
pub mod report;
pub mod runner;
pub mod speed;

pub use methods::MethodSpec;
pub use report::Report;
pub use runner::{run, EvalConfig};

/// What can stop an evaluation step.
#[derive(Debug, thiserror::Error)]
pub enum EvalError {
    #[error(transparent)]
    Core(#[from] nenv_core::NenvError),
    #[error(transparent)]
    Render(#[from] nenv_render::RenderError),
    #[error(transparent)]
    Metric(#[from] metrics::MetricError),
    #[error("{0}")]
    Other(String),
}

pub type Result<T> = std::result::Result<T, EvalError>;
