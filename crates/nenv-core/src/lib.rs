//! nenv-core: environment maps and the samplers that importance-sample them.
//!
//! - [`baseline`]: spherical harmonics and spherical Gaussians (the compact baselines), and the
//!   exact sampler of a tabulated approximation.
//! - [`equirect`]: the one equirectangular parameterization shared by Rust, Python and the models.
//! - [`map`]: HDR maps in memory (loading, validation and preparation live beside it).
//! - [`io`]: loading (`.hdr`, `.exr`) with validation, and writing EXR / PNG pictures.
//! - [`npy`]: NumPy `.npy` files, the exchange format with the Python trainer.
//! - [`prepare`]: area resampling and the rotation that puts the brightest column at u = 1/2.
//! - [`project`]: where the checkout's `.venv` and `train_py` are found at run time (one rule).
//! - [`lookup`]: [`lookup::ImageRadiance`], radiance looked up in the image (bilinear, nearest).
//! - [`method`]: the names of every sampler and radiance source ([`SamplerKind`],
//!   [`RadianceKind`]) and the one factory that builds them.
//! - [`summary`]: range, energy and brightest pixel of a map (what `nenv info` shows).
//! - [`neural`]: NEnv models (flow + SIREN) through ONNX Runtime.
//! - [`sampler`]: the batched [`EnvSampler`] and [`EnvRadiance`] traits every method implements.
//! - [`tabular`]: the exact samplers (piecewise-constant 2D, hierarchical warping).
//! - [`stats`]: sphere quadrature of densities and the chi-square test of samplers.
//! - [`timing`]: the one throughput meter (thread CPU time) and CPU-time clock.
//!
//! Conventions are fixed in `DESIGN.md` (the copy in `docs/DESIGN.md`): +Y up, `u = phi / 2pi`,
//! `v = theta / pi`, row 0 at the top, densities reported per unit solid angle.

#![deny(unsafe_op_in_unsafe_fn)]

pub mod baseline;
pub mod equirect;
pub mod error;
pub mod io;
pub mod lookup;
pub mod map;
pub mod method;
pub mod neural;
pub mod npy;
pub mod prepare;
pub mod project;
pub mod sampler;
pub mod stats;
pub mod summary;
pub mod tabular;
pub mod timing;

pub use error::{NenvError, Result};
pub use map::EnvMap;
pub use method::{
    build_radiance, build_sampler, build_sampler_with, Inputs, Loaded, RadianceKind, SamplerKind,
};
pub use sampler::{ConstantRadiance, EnvRadiance, EnvSampler, Samples, UniformSphere};
