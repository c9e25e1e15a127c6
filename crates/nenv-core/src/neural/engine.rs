//! [`Engine`]: which implementation evaluates a model's graphs (its own file so that the golden
//! checks and the loader both name it without importing each other).

use crate::{NenvError, Result};

/// Which implementation evaluates a model's graphs.
#[derive(
    Clone,
    Copy,
    Debug,
    Default,
    PartialEq,
    Eq,
    serde::Serialize,
    serde::Deserialize,
    clap::ValueEnum,
)]
#[serde(rename_all = "lowercase")]
pub enum Engine {
    /// Per graph, the native evaluator where it implements the model and reproduces the golden
    /// vectors, else ONNX Runtime (the native one is the faster: docs/benchmarks.md, "Neural
    /// next to tabular"). With a non-CPU execution provider, ONNX Runtime.
    #[default]
    Auto,
    /// ONNX Runtime (the reference).
    Ort,
    /// The native evaluator ([`super::native`]); a model it cannot run is an error.
    Native,
}

impl Engine {
    /// The command-line names.
    pub const NAMES: [&'static str; 3] = ["auto", "ort", "native"];

    pub(crate) fn describe(self) -> &'static str {
        match self {
            Engine::Auto => "auto",
            Engine::Ort => "ONNX Runtime",
            Engine::Native => "the native evaluator",
        }
    }
}

impl std::fmt::Display for Engine {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Engine::Auto => "auto",
            Engine::Ort => "ort",
            Engine::Native => "native",
        })
    }
}

impl std::str::FromStr for Engine {
    type Err = NenvError;

    fn from_str(s: &str) -> Result<Engine> {
        match s {
            "auto" => Ok(Engine::Auto),
            "ort" => Ok(Engine::Ort),
            "native" => Ok(Engine::Native),
            _ => Err(NenvError::InvalidArgument(format!(
                "engine `{s}`: expected auto, ort or native"
            ))),
        }
    }
}
