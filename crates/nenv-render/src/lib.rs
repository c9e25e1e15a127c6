//! The path tracer of nenv: meshes lit only by an environment map.
//!
//! - [`desc`]: the TOML scene file as written (typed, with defaults; unknown keys are errors).
//! - [`scene`]: the build step (every value checked against its bound, then meshes, map and model
//!   loaded) and the [`Scene`] it makes.
//! - [`settings`]: what the integrator is asked to do ([`RenderSettings`], [`Strategy`]) and the
//!   bounds of every value.
//! - [`camera`], [`mesh`], [`accel`] (a BVH over all triangles, built with `obvhs`), [`material`].
//! - [`env`](mod@env): the environment as the renderer sees it (any [`nenv_core::EnvSampler`] with any
//!   [`nenv_core::EnvRadiance`], a scale and a rotation), with timers around every query.
//! - [`integrator`]: unidirectional path tracing with next-event estimation of the environment and
//!   BSDF sampling, combined with the power heuristic; a wavefront per tile, so that the environment
//!   is asked once per tile and bounce for all its samples, densities and radiance values.
//! - [`film`]: the image and its output files.

#![deny(unsafe_op_in_unsafe_fn)]

pub mod accel;
pub mod camera;
pub mod desc;
pub mod env;
pub mod film;
pub mod integrator;
pub mod material;
pub mod mesh;
pub mod scene;
pub mod settings;

pub use camera::Camera;
pub use desc::SceneDesc;
pub use env::{EnvStats, Environment};
pub use film::Image;
pub use integrator::{render, RenderStats};
pub use material::Material;
pub use mesh::TriMesh;
pub use scene::{Scene, SceneOverrides};
pub use settings::{RenderSettings, Strategy};

use std::path::PathBuf;

/// Everything that can go wrong while loading or rendering a scene.
#[derive(Debug, thiserror::Error)]
pub enum RenderError {
    /// A scene or mesh file is wrong: the message names the file and, where there is one, the key.
    #[error("{}: {reason}", path.display())]
    Scene { path: PathBuf, reason: String },
    /// A command-line value out of its bound: the message names the option and the bound.
    #[error("{0}")]
    Option(String),
    /// A failure inside nenv-core (map loading, a sampler, a model, writing an image).
    #[error(transparent)]
    Core(#[from] nenv_core::NenvError),
    /// Something else (a thread pool that cannot start, ...).
    #[error("{0}")]
    Other(String),
}

/// The most characters of a reason in a [`RenderError::Scene`] (a value quoted from a scene can
/// be megabytes long).
pub const MAX_REASON_CHARS: usize = 400;

impl RenderError {
    /// A scene or mesh error; a reason longer than [`MAX_REASON_CHARS`] is cut, with an ellipsis.
    pub fn scene(path: impl Into<PathBuf>, reason: impl Into<String>) -> Self {
        RenderError::Scene {
            path: path.into(),
            reason: shorten(&reason.into(), MAX_REASON_CHARS),
        }
    }
}

/// `s` cut to its first `max` characters and an ellipsis when it is longer.
pub(crate) fn shorten(s: &str, max: usize) -> String {
    match s.char_indices().nth(max) {
        Some((i, _)) => format!("{}…", &s[..i]),
        None => s.to_string(),
    }
}

pub type Result<T> = std::result::Result<T, RenderError>;
