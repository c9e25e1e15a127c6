//! [`Engine`]: which implementation evaluates a model's graphs (its own file so that the golden
//! checks and the loader both name it without importing each other).

use crate::kinds::kinds;

kinds! {
    /// Which implementation evaluates a model's graphs.
    #[derive(Default)]
    pub enum Engine ("engine") {
        /// Per graph, the native evaluator where it implements the model and reproduces the
        /// golden vectors, else ONNX Runtime (the native one is the faster: docs/benchmarks.md,
        /// "Neural next to tabular"). With a non-CPU execution provider, ONNX Runtime.
        #[default]
        Auto = "auto",
        /// ONNX Runtime (the reference).
        Ort = "ort",
        /// The native evaluator ([`super::native`]); a model it cannot run is an error.
        Native = "native",
    }
}

impl Engine {
    pub(crate) fn describe(self) -> &'static str {
        match self {
            Engine::Auto => "auto",
            Engine::Ort => "ONNX Runtime",
            Engine::Native => "the native evaluator",
        }
    }
}
