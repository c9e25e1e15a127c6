//! The `--sampler` choice shared by `nenv sample` and `nenv pdf`.
//!
//! The methods are [`nenv_core::SamplerKind`], built by [`nenv_core::build_sampler`] from a
//! [`MethodInputs`]: a new method needs nothing here. This module only says where the inputs come
//! from on the command line (the map argument, loaded with the `--replace-invalid` policy, and
//! `--model DIR`) and prints what loading them warned about.

use anyhow::Result;
use clap::Args;
use nenv_core::io::InvalidPolicy;
use nenv_core::neural::Engine;
use nenv_core::{build_sampler, EnvSampler, InputNames, MethodInputs, SamplerKind};
use std::path::{Path, PathBuf};

/// Arguments that choose and build a sampler for a map.
#[derive(Args, Debug)]
pub struct SamplerArgs {
    /// Sampling method.
    #[arg(long, value_enum, default_value_t = SamplerKind::Pc)]
    pub sampler: SamplerKind,
    /// Replace NaN, infinite and negative pixels by 0 (with a warning) instead of failing.
    #[arg(long)]
    pub replace_invalid: bool,
    /// Trained model folder (nenv.json + ONNX files), for `--sampler neural`.
    #[arg(long, value_name = "DIR")]
    pub model: Option<PathBuf>,
    /// Which engine runs the model: auto (the native evaluator where it reproduces the golden
    /// vectors, else ONNX Runtime), ort, native.
    #[arg(long, value_enum, default_value_t = Engine::Auto)]
    pub engine: Engine,
}

impl SamplerArgs {
    /// Builds the chosen sampler for the map. Warnings (replaced pixels, a map without energy
    /// sampled uniformly, a model trained on another file) go to stderr.
    pub fn build(&self, map_path: &Path) -> Result<Box<dyn EnvSampler>> {
        let invalid = if self.replace_invalid {
            InvalidPolicy::ReplaceWithZero
        } else {
            InvalidPolicy::Error
        };
        let mut inputs = MethodInputs::new()
            .with_map_file(map_path, invalid)
            .with_names(InputNames {
                model: "--model DIR".into(),
                ..InputNames::default()
            });
        if let Some(dir) = &self.model {
            inputs = inputs.with_model_dir(dir, self.engine);
        }
        let built = build_sampler(self.sampler, &inputs).map_err(super::replace_invalid_hint);
        // What the map's loader noticed is said also when the build then fails.
        for w in inputs.warnings() {
            crate::warn!("{w}");
        }
        let sampler = built?;
        if self.model.is_some() {
            if !inputs.model_loaded() {
                anyhow::bail!(
                    "--model is only for samplers that use a trained model (--sampler neural)"
                );
            }
            // The model still samples its own density; the map is only hashed for this.
            if let Some(w) = inputs.model_source_warning()? {
                crate::warn!("{w}");
            }
        }
        if sampler.is_fallback() {
            crate::warn!(
                "{}: the map has no energy; sampling the sphere uniformly",
                map_path.display()
            );
        }
        Ok(sampler)
    }
}
