//! Loading a trained model folder: the manifest, the three graphs behind their checked
//! interfaces, and the calls that run them in the model's frame.

use super::manifest::Manifest;
use super::runtime::{ExecutionProvider, OrtRuntime};
use super::session::{Graph, FLOW_PDF, FLOW_SAMPLE, RADIANCE};
use crate::equirect::{to_model_u, uv_from_dir};
use crate::{NenvError, Result};
use glam::Vec3;
use std::path::{Path, PathBuf};

/// Options for [`NeuralModel::load_with`].
#[derive(Clone, Debug)]
pub struct LoadOptions {
    /// The ONNX Runtime library; `None` follows the search order of [`super::runtime`].
    pub library: Option<PathBuf>,
    pub provider: ExecutionProvider,
    /// Split batches longer than 8192 into chunks run in parallel on rayon's workers (default
    /// true). Off, every call runs on the calling thread only (benchmarks of one thread).
    pub split_long_batches: bool,
}

impl Default for LoadOptions {
    fn default() -> Self {
        LoadOptions {
            library: None,
            provider: ExecutionProvider::Cpu,
            split_long_batches: true,
        }
    }
}

/// A trained NEnv model folder, loaded and checked: `nenv.json` plus `flow_sample.onnx`,
/// `flow_pdf.onnx` and `radiance.onnx` (names from the manifest's `files`).
///
/// The methods named after the graphs work in the model's rotated frame on the unit square; the
/// [`NeuralSampler`](super::NeuralSampler) and [`NeuralRadiance`](super::NeuralRadiance) built on it work in world directions.
pub struct NeuralModel {
    dir: PathBuf,
    manifest: Manifest,
    flow_sample: Graph,
    flow_pdf: Graph,
    radiance: Graph,
}

impl std::fmt::Debug for NeuralModel {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("NeuralModel")
            .field("dir", &self.dir)
            .field("u_offset", &self.manifest.u_offset)
            .finish_non_exhaustive()
    }
}

fn flat2(v: &[[f32; 2]]) -> &[f32] {
    v.as_flattened()
}

impl NeuralModel {
    /// Loads a model folder on the CPU, with the ONNX Runtime library found as documented in
    /// [`super::runtime`].
    pub fn load(dir: impl AsRef<Path>) -> Result<NeuralModel> {
        Self::load_with(dir, &LoadOptions::default())
    }

    /// Loads a model folder: reads `nenv.json`, checks every required file is there, opens each
    /// graph and checks its input and output names, types and shapes. Errors name the file.
    pub fn load_with(dir: impl AsRef<Path>, opts: &LoadOptions) -> Result<NeuralModel> {
        let dir = dir.as_ref().to_path_buf();
        if !dir.is_dir() {
            return Err(NenvError::format(
                &dir,
                "not a model folder (expected a folder with nenv.json and three .onnx files)",
            ));
        }
        let manifest_path = dir.join("nenv.json");
        if !manifest_path.is_file() {
            return Err(NenvError::format(
                &manifest_path,
                "missing: a model folder needs its manifest nenv.json",
            ));
        }
        let manifest = Manifest::read(&manifest_path)?;
        let files = &manifest.files;
        let path_of = |name: &str| -> Result<PathBuf> {
            let p = dir.join(name);
            if name.is_empty() || !p.is_file() {
                return Err(NenvError::format(
                    &p,
                    format!("missing: listed in {}", manifest_path.display()),
                ));
            }
            Ok(p)
        };
        let (ps, pp, pr) = (
            path_of(&files.flow_sample)?,
            path_of(&files.flow_pdf)?,
            path_of(&files.radiance)?,
        );
        OrtRuntime::init(opts.library.as_deref())?;
        let graph = |p, iface| Graph::load(p, iface, opts.provider, opts.split_long_batches);
        Ok(NeuralModel {
            flow_sample: graph(ps, &FLOW_SAMPLE)?,
            flow_pdf: graph(pp, &FLOW_PDF)?,
            radiance: graph(pr, &RADIANCE)?,
            dir,
            manifest,
        })
    }

    pub fn dir(&self) -> &Path {
        &self.dir
    }

    pub fn manifest(&self) -> &Manifest {
        &self.manifest
    }

    /// The rotation of the model's frame: `u_model = wrap(u_world + u_offset)`.
    pub fn u_offset(&self) -> f32 {
        self.manifest.u_offset
    }

    /// ONNX Runtime sessions opened so far over the three graphs (one per graph at load, then at
    /// most one more per thread that ran a graph concurrently with others).
    pub fn sessions_created(&self) -> usize {
        [&self.flow_sample, &self.flow_pdf, &self.radiance]
            .iter()
            .map(|g| g.sessions_created())
            .sum()
    }

    /// Runs `flow_sample.onnx`: `z` in `[0, 1]^2` to `(uv, log_pdf_uv)` in the model frame.
    pub fn flow_sample(&self, z: &[[f32; 2]]) -> Result<(Vec<[f32; 2]>, Vec<f32>)> {
        let (uv, lp) = self.flow_sample_flat(flat2(z))?;
        Ok((pairs(&uv), lp))
    }

    pub(crate) fn flow_sample_flat(&self, z: &[f32]) -> Result<(Vec<f32>, Vec<f32>)> {
        let mut out = self
            .flow_sample
            .run("z", z, 2, &[("uv", 2), ("log_pdf_uv", 1)])?;
        let lp = out.pop().unwrap_or_default();
        let uv = out.pop().unwrap_or_default();
        Ok((uv, lp))
    }

    /// Runs `flow_pdf.onnx`: `log_pdf_uv` at points of the model frame's unit square.
    pub fn flow_pdf(&self, uv: &[[f32; 2]]) -> Result<Vec<f32>> {
        let mut out = self
            .flow_pdf
            .run("uv", flat2(uv), 2, &[("log_pdf_uv", 1)])?;
        Ok(out.pop().unwrap_or_default())
    }

    /// Runs `radiance.onnx`: linear RGB at points of the model frame, as the network gives it.
    pub fn radiance(&self, uv: &[[f32; 2]]) -> Result<Vec<[f32; 3]>> {
        let mut out = self.radiance.run("uv", flat2(uv), 2, &[("rgb", 3)])?;
        let rgb = out.pop().unwrap_or_default();
        Ok(rgb.chunks_exact(3).map(|c| [c[0], c[1], c[2]]).collect())
    }

    /// Model-frame `uv` of world directions (invalid directions map to `(0, 0)`).
    pub(crate) fn model_uv(&self, dirs: &[Vec3]) -> Vec<[f32; 2]> {
        let off = self.u_offset();
        dirs.iter()
            .map(|&d| {
                let uv = uv_from_dir(d);
                [to_model_u(uv.x, off), uv.y]
            })
            .collect()
    }
}

fn pairs(flat: &[f32]) -> Vec<[f32; 2]> {
    flat.chunks_exact(2).map(|c| [c[0], c[1]]).collect()
}
