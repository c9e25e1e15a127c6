//! NEnv models (a normalizing flow for sampling and PDF, a SIREN for radiance) run through ONNX
//! Runtime, as an [`EnvSampler`](crate::EnvSampler) and an [`EnvRadiance`](crate::EnvRadiance).
//!
//! - [`runtime`]: finding and loading the ONNX Runtime library once per process (search order,
//!   version checks, the error that names the set-up command), and the execution provider.
//! - [`manifest`]: `nenv.json`, the manifest of a model folder.
//! - `session`: one ONNX graph, the interface it must have, and its pool of sessions.
//! - [`NeuralModel`] (`model`): a loaded, validated folder and the calls that run its graphs.
//! - [`GoldenCheck`] (`golden`): the manifest's golden vectors reproduced by the loaded graphs.
//! - [`NeuralSampler`] and [`NeuralRadiance`] (`sampler`): the two traits, in world directions.
//!
//! Threads: ONNX Runtime sessions are not shared between concurrent calls. Each graph keeps a
//! pool of sessions with one intra-op thread each; a call borrows one (creating it only when all
//! are busy), so a render with `T` rayon workers ends up with at most `T` sessions per graph,
//! made once, reused for every tile. A long batch is split into chunks over rayon's workers.
//! Inputs that need no conversion (the `z` of `sample`) are passed to ONNX Runtime without a copy.
//!
//! Frames: the graphs work on the unit square of the model's rotated frame
//! (`u_model = wrap(u_world + u_offset)`, [`crate::equirect::to_model_u`]); everything outside
//! this module sees world directions and solid-angle densities.

mod golden;
pub mod manifest;
mod model;
pub mod runtime;
mod sampler;
mod session;

pub use golden::GoldenCheck;
pub use manifest::Manifest;
pub use model::{LoadOptions, NeuralModel};
pub use runtime::{ExecutionProvider, OrtRuntime};
pub use sampler::{NeuralRadiance, NeuralSampler, EDGE_MARGIN};
