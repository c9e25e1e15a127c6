//! The `--sampler` choice shared by `nenv sample` and `nenv pdf`.
//!
//! One enum and one match: a new method is a new variant here, its arguments in [`SamplerArgs`],
//! and one arm in [`SamplerArgs::build`]. `--sampler neural --model DIR` loads a trained model
//! folder instead of building a table from the map.

use anyhow::{Context, Result};
use clap::{Args, ValueEnum};
use nenv_core::io::sha256_file;
use nenv_core::neural::NeuralSampler;
use nenv_core::tabular::{Hierarchical2D, PiecewiseConstant2D};
use nenv_core::EnvSampler;
use std::path::{Path, PathBuf};

/// The sampling methods the command line offers.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum SamplerKind {
    /// Piecewise-constant 2D (marginal over rows, conditional per row).
    Pc,
    /// Hierarchical warping over a MIP pyramid of the weights.
    Hier,
    /// A trained NEnv flow (`--model DIR`), run through ONNX Runtime.
    Neural,
}

/// Arguments that choose and build a sampler for a map.
#[derive(Args, Debug)]
pub struct SamplerArgs {
    /// Sampling method.
    #[arg(long, value_enum, default_value = "pc")]
    pub sampler: SamplerKind,
    /// Replace NaN, infinite and negative pixels by 0 (with a warning) instead of failing.
    #[arg(long)]
    pub replace_invalid: bool,
    /// Trained model folder (nenv.json + ONNX files), for `--sampler neural`.
    #[arg(long, value_name = "DIR")]
    pub model: Option<PathBuf>,
}

impl SamplerArgs {
    /// Loads the map and builds the chosen sampler. Warnings (replaced pixels, a map without
    /// energy sampled uniformly) go to stderr.
    pub fn build(&self, map_path: &Path) -> Result<Box<dyn EnvSampler>> {
        match (self.sampler, &self.model) {
            (SamplerKind::Neural, Some(dir)) => return build_neural(map_path, dir),
            (SamplerKind::Neural, None) => anyhow::bail!("--sampler neural needs --model DIR"),
            (_, Some(_)) => anyhow::bail!("--model is only for --sampler neural"),
            _ => {}
        }
        let loaded = super::load_map_for_cli(map_path, self.replace_invalid)?;
        let (sampler, fallback): (Box<dyn EnvSampler>, bool) = match self.sampler {
            SamplerKind::Pc => {
                let s = PiecewiseConstant2D::new(&loaded.map);
                let f = s.is_fallback();
                (Box::new(s), f)
            }
            SamplerKind::Hier => {
                let s = Hierarchical2D::new(&loaded.map);
                let f = s.is_fallback();
                (Box::new(s), f)
            }
            SamplerKind::Neural => unreachable!("handled above"),
        };
        if fallback {
            eprintln!(
                "warning: {}: the map has no energy; sampling the sphere uniformly",
                map_path.display()
            );
        }
        Ok(sampler)
    }
}

/// The flow of a model folder. The map is not read, only hashed: a model trained on another
/// file gets a warning (it still samples its own density).
fn build_neural(map_path: &Path, dir: &Path) -> Result<Box<dyn EnvSampler>> {
    let sampler = NeuralSampler::load(dir)?;
    let want = &sampler.model().manifest().source.sha256;
    let have = sha256_file(map_path)?;
    if !want.eq_ignore_ascii_case(&have) {
        eprintln!(
            "warning: {}: the model in {} was trained on another file (sha256 {want}, this map {have})",
            map_path.display(),
            dir.display()
        );
    }
    Ok(Box::new(sampler))
}

/// Parses `WxH` (e.g. `512x256`).
pub fn parse_resolution(s: &str) -> Result<(usize, usize)> {
    let (w, h) = s
        .split_once(['x', 'X'])
        .with_context(|| format!("resolution '{s}' is not WxH (e.g. 512x256)"))?;
    let w: usize = w
        .trim()
        .parse()
        .with_context(|| format!("resolution '{s}': bad width"))?;
    let h: usize = h
        .trim()
        .parse()
        .with_context(|| format!("resolution '{s}': bad height"))?;
    if w == 0 || h == 0 || w > nenv_core::map::MAX_WIDTH || h > nenv_core::map::MAX_HEIGHT {
        anyhow::bail!(
            "resolution '{s}' is outside 1x1..{}x{}",
            nenv_core::map::MAX_WIDTH,
            nenv_core::map::MAX_HEIGHT
        );
    }
    Ok((w, h))
}
