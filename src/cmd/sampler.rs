//! The `--sampler` choice shared by `nenv sample` and `nenv pdf`.
//!
//! The methods are [`nenv_core::SamplerKind`], built by [`nenv_core::build_sampler`]: a new method
//! needs nothing here. This module only says where the inputs come from on the command line: the
//! map argument (loaded with the `--replace-invalid` policy) and `--model DIR`.

use anyhow::Result;
use clap::Args;
use nenv_core::io::sha256_file;
use nenv_core::neural::{Engine, LoadOptions, NeuralModel};
use nenv_core::{build_sampler, EnvMap, EnvSampler, Inputs, NenvError, SamplerKind};
use std::path::{Path, PathBuf};
use std::sync::{Arc, OnceLock};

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
        let inputs = CliInputs {
            args: self,
            map_path,
            model_used: OnceLock::new(),
        };
        let sampler = build_sampler(self.sampler, &inputs)?;
        if self.model.is_some() && inputs.model_used.get().is_none() {
            anyhow::bail!(
                "--model is only for samplers that use a trained model (--sampler neural)"
            );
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

/// The map argument and `--model`, loaded when the method asks for them.
struct CliInputs<'a> {
    args: &'a SamplerArgs,
    map_path: &'a Path,
    model_used: OnceLock<()>,
}

impl Inputs for CliInputs<'_> {
    fn map(&self, _method: &str) -> nenv_core::Result<Arc<EnvMap>> {
        let loaded = super::load_map_for_cli(self.map_path, self.args.replace_invalid)?;
        Ok(Arc::new(loaded.map))
    }

    /// The model of `--model`. The map is not read, only hashed: a model trained on another file
    /// gets a warning (it still samples its own density).
    fn model(&self, method: &str) -> nenv_core::Result<Arc<NeuralModel>> {
        let dir = self
            .args
            .model
            .as_ref()
            .ok_or_else(|| NenvError::InvalidArgument(format!("{method} needs --model DIR")))?;
        let _ = self.model_used.set(());
        let opts = LoadOptions {
            engine: self.args.engine,
            ..LoadOptions::default()
        };
        let model = NeuralModel::load_with(dir, &opts)?;
        let want = &model.manifest().source.sha256;
        let have = sha256_file(self.map_path)?;
        if !want.eq_ignore_ascii_case(&have) {
            crate::warn!(
                "{}: the model in {} was trained on another file (sha256 {want}, this map {have})",
                self.map_path.display(),
                dir.display()
            );
        }
        Ok(Arc::new(model))
    }
}
