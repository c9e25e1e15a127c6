//! NEnv models (a normalizing flow for sampling and PDF, a SIREN for radiance), as an
//! [`EnvSampler`](crate::EnvSampler) and an [`EnvRadiance`](crate::EnvRadiance), on two engines:
//! ONNX Runtime (the reference; the ONNX files are the interchange format) and a native evaluator
//! of the same graphs in Rust ([`native`]), several times faster on the CPU. [`Engine::Auto`]
//! (the default) runs each graph natively where the native evaluator implements the model and
//! reproduces the manifest's golden vectors, else on ONNX Runtime, which is then loaded.
//!
//! - [`runtime`]: finding and loading the ONNX Runtime library once per process (search order,
//!   version checks, the error that names the set-up command), and the execution provider.
//! - [`manifest`]: `nenv.json`, the manifest of a model folder.
//! - `session`: one ONNX graph on ONNX Runtime, the interface it must have, its session pool.
//! - [`native`]: the native evaluator (weights read from the ONNX files).
//! - [`NeuralModel`] (`model`): a loaded folder, each graph on its engine, checked against the
//!   golden vectors at every load; the calls that run the graphs; non-finite outputs counted.
//! - [`GoldenCheck`] (`golden`): the manifest's golden vectors reproduced by the loaded graphs.
//! - [`NeuralSampler`] and [`NeuralRadiance`] (`sampler`): the two traits, in world directions.
//! - [`BrightTable`] (`texels`): the exact table of bright texels a flow may be mixed with.
//! - [`CoarseWarp`] (`warp`): the coarse table whose warp a flow may be composed with.
//!
//! Threads: both engines run a call on the calling thread and split batches longer than 8192
//! into chunks over rayon's workers. ONNX Runtime sessions are not shared between concurrent
//! calls: each graph keeps a pool of sessions with one intra-op thread each; a call borrows one
//! (creating it only when all are busy), so a render with `T` rayon workers ends up with at most
//! `T` sessions per graph, made once, reused for every tile. The native evaluator shares its
//! weights between threads and needs nothing per thread but a call's working memory.
//!
//! Frames: the graphs work on the unit square of the model's rotated frame
//! (`u_model = wrap(u_world + u_offset)`, [`crate::equirect::to_model_u`]); everything outside
//! this module sees world directions and solid-angle densities.

mod engine;
mod golden;
pub mod manifest;
mod model;
pub mod native;
pub mod runtime;
mod sampler;
mod session;
pub mod texels;
pub mod warp;

pub use engine::Engine;
pub use golden::GoldenCheck;
pub use manifest::{Manifest, Part};
pub use model::{nonfinite_outputs_total, LoadOptions, NeuralModel};
pub use runtime::{ExecutionProvider, OrtRuntime};
pub use sampler::{NeuralRadiance, NeuralSampler, EDGE_MARGIN};
pub use texels::BrightTable;
pub use warp::CoarseWarp;
