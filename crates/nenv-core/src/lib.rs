//! nenv-core: environment maps and the samplers that importance-sample them.
//!
//! - [`baseline`]: spherical harmonics and spherical Gaussians (the compact baselines), and the
//!   exact sampler of a tabulated approximation.
//! - [`compensation`]: MIS compensation, the map `max(Y - c, 0)` light samples may come from.
//! - [`equirect`]: the one equirectangular parameterization shared by Rust, Python and the models.
//! - [`map`]: HDR maps in memory (loading, validation and preparation live beside it).
//! - [`io`]: loading (`.hdr`, `.exr`) with validation, and writing EXR / PNG pictures.
//! - [`npy`]: NumPy `.npy` files, the exchange format with the Python trainer.
//! - [`prepare`]: area resampling and the rotation that puts the brightest column at u = 1/2.
//! - [`product`]: exact product sampling of the map with a shading point's BSDF proxy (cosine,
//!   GGX lobe): a coarse patch level bounded per shading point, then `pc` inside the patch.
//! - [`project`]: where the checkout's `.venv` and `train_py` are found at run time (one rule).
//! - [`lookup`]: [`lookup::ImageRadiance`], radiance looked up in the image (bilinear, nearest).
//! - [`method`]: the names of every sampler and radiance source ([`SamplerKind`],
//!   [`RadianceKind`]) and the one factory that builds them.
//! - [`inputs`]: [`MethodInputs`], the one lazy, caching source of what a method is built from
//!   (a map file, a model folder, the SH/SG fits), with its warnings as data.
//! - [`summary`]: range, energy and brightest pixel of a map (what `nenv info` shows).
//! - `neural` (cargo feature `neural`, on by default): NEnv models (flow + SIREN) through ONNX
//!   Runtime or the native evaluator. Without it the crate builds without `ort`, `prost`,
//!   `ndarray` and `matrixmultiply`: the exact samplers, the baselines, map I/O and the statistics.
//! - [`sampler`]: the batched [`EnvSampler`] and [`EnvRadiance`] traits every method implements.
//! - [`tabular`]: the exact samplers (piecewise-constant 2D, hierarchical warping).
//! - [`stats`]: sphere quadrature of densities and the chi-square test of samplers.
//! - [`timing`]: the one throughput meter (thread CPU time) and CPU-time clock.
//!
//! Conventions are fixed in `docs/DESIGN.md`: +Y up, `u = phi / 2pi`, `v = theta / pi`, row 0 at
//! the top, densities reported per unit solid angle.
//!
//! # Example
//!
//! Exact importance sampling of a map with `alias` from another renderer: load and validate the
//! map, build the sampler and the radiance lookup once, then ask for one batch per tile and
//! bounce (`sample_into`, `pdf_into` and `eval_into` write into buffers the caller keeps).
//!
//! ```
//! use std::path::Path;
//!
//! use glam::Vec2;
//! use nenv_core::io::{load_map, LoadOptions};
//! use nenv_core::lookup::{Filter, ImageRadiance};
//! use nenv_core::tabular::Alias2D;
//! use nenv_core::{EnvRadiance, EnvSampler};
//!
//! fn main() -> nenv_core::Result<()> {
//! #   std::env::set_current_dir(concat!(env!("CARGO_MANIFEST_DIR"), "/../..")).unwrap();
//!     let path = Path::new("assets/envmaps/noon_grass_1k.hdr");
//!     let map = load_map(path, &LoadOptions::default())?.map; // NaN, Inf, < 0: an error
//!     let sampler = Alias2D::new(&map); // density proportional to luminance x sin(theta)
//!     let radiance = ImageRadiance::new(map, Filter::Bilinear);
//!
//!     // Points of [0, 1]^2 in; world directions (+Y up) and densities per steradian out.
//!     let u: Vec<Vec2> = (0..625).map(|_| Vec2::new(rand::random(), rand::random())).collect();
//!     let s = sampler.sample(&u)?; // s.dirs, s.pdf
//!     let rgb = radiance.eval(&s.dirs)?; // linear RGB arriving from each direction
//!     let pdf = sampler.pdf(&s.dirs)?; // the density of any direction, e.g. for MIS
//!     assert_eq!(pdf, s.pdf);
//!     assert!(rgb.iter().all(|c| c.is_finite() && c.min_element() >= 0.0));
//!     Ok(())
//! }
//! ```

#![deny(unsafe_op_in_unsafe_fn)]
#![warn(missing_docs)]

pub mod baseline;
pub mod compensation;
pub mod equirect;
pub mod error;
pub mod inputs;
pub mod io;
mod kinds;
pub mod lookup;
pub mod map;
pub mod method;
#[cfg(feature = "neural")]
pub mod neural;
pub mod npy;
pub mod prepare;
pub mod product;
pub mod project;
pub mod sampler;
pub mod stats;
pub mod summary;
pub mod tabular;
pub mod timing;

pub use error::{NenvError, Result};
pub use inputs::{InputNames, InputWarning, MethodInputs};
pub use map::EnvMap;
pub use method::{
    build_radiance, build_sampler, build_sampler_with, Inputs, Loaded, RadianceKind, SamplerKind,
};
pub use sampler::{ConstantRadiance, EnvRadiance, EnvSampler, Samples, UniformSphere};
