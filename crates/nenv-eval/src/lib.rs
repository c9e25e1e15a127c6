//! nenv-eval: the evaluation behind `nenv eval`. For each map and each method (a sampler and a
//! radiance source, see [`methods`]) it measures memory, build or training time, throughput,
//! the distribution's divergence from the map's, the reconstruction's error and, with a scene,
//! render errors at equal spp and at equal time against a converged reference; then it writes
//! the report (JSON, Markdown, a self-contained HTML page, PNG plots) with the paper-style
//! tables, a scale study and a recommendation.
//!
//! The files, each using only those listed before it (`scripts/check_import_loops.py` checks
//! that no two files use each other):
//! - [`error`]: what can stop a step; [`metrics`]: PSNR (tone-mapped and HDR), SSIM, FLIP,
//!   relMSE, KL and chi-square; [`speed`]: per-thread throughput by the one meter of
//!   `nenv_core::timing` (also `nenv bench`'s table).
//! - [`methods`]: the method specs (`pc`, `neural/image`, `sh:32`, ...), typed by
//!   [`nenv_core::SamplerKind`] / [`nenv_core::RadianceKind`].
//! - [`pictures`]: PNG encoding; [`render`]: scenes lit by each map, references kept on disk,
//!   background masks; [`config`]: what the evaluation is told ([`EvalConfig`]).
//! - [`row`]: the row model (one row per map and method, the scale study's rows, the
//!   pictures); [`format`](mod@format): numbers in tables.
//! - [`analysis`]: the bias test, the recommendation, the scale study's crossovers.
//! - [`grids`]: a method on the pixel grids the measures compare; [`models`]: a map's trained
//!   models.
//! - [`dataset`]: each method's measures over a dataset of maps (mean, std, median, extremes).
//! - [`report`]: the report's settings, rows and recommendations ([`Report`]).
//! - [`markdown`], [`plot`], [`html`]: `report.md`, the PNG plots, `index.html`;
//!   [`write`](mod@write): all of them on disk ([`Report::write`]).
//! - [`runner`]: the evaluation itself ([`runner::run`]).
//!
//! The analytic baselines (spherical harmonics, spherical Gaussians) are in
//! [`nenv_core::baseline`], built by the same factory as every other method.

#![deny(unsafe_op_in_unsafe_fn)]

pub mod analysis;
pub mod config;
pub mod dataset;
pub mod error;
pub mod format;
pub mod grids;
pub mod html;
pub mod markdown;
pub mod methods;
pub mod metrics;
pub mod models;
pub mod pictures;
pub mod plot;
pub mod render;
pub mod report;
pub mod row;
pub mod runner;
pub mod speed;
pub mod write;

pub use config::EvalConfig;
pub use error::{EvalError, Result};
pub use methods::MethodSpec;
pub use report::Report;
pub use runner::run;
