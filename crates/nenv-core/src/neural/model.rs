//! Loading a trained model folder: the manifest, the three graphs on the engine that runs each
//! (native or ONNX Runtime, checked against the golden vectors), and the calls that run them in
//! the model's frame.

use super::engine::Engine;
use super::golden::{self, GoldenCheck};
use super::manifest::{Manifest, Part, MAX_GRAPH_BYTES};
use super::native::{NativeFlow, NativeSiren, OnnxGraph, Unsupported};
use super::runtime::{ExecutionProvider, OrtRuntime};
use super::session::{Graph, Interface, FLOW_PDF, FLOW_SAMPLE, RADIANCE};
use super::texels::BrightTable;
use super::warp::CoarseWarp;
use crate::equirect::{to_model_u, uv_from_dir};
use crate::io::{check_input, read_input};
use crate::{NenvError, Result};
use glam::Vec3;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};

/// Options for [`NeuralModel::load_with`].
#[derive(Clone, Debug)]
pub struct LoadOptions {
    /// The ONNX Runtime library; `None` follows the search order of [`super::runtime`].
    pub library: Option<PathBuf>,
    /// Hardware that runs ONNX Runtime's sessions.
    pub provider: ExecutionProvider,
    /// Which engine runs the graphs (default [`Engine::Auto`]).
    pub engine: Engine,
    /// Split batches longer than 8192 into chunks run in parallel on rayon's workers (default
    /// true). Off, every call runs on the calling thread only (benchmarks of one thread).
    pub split_long_batches: bool,
    /// Fail to load when a graph does not reproduce the manifest's golden vectors (default true).
    /// Off, the model loads anyway and [`NeuralModel::golden`] says what failed (`nenv info`
    /// shows the table, then exits non-zero).
    pub require_golden: bool,
}

impl Default for LoadOptions {
    fn default() -> Self {
        LoadOptions {
            library: None,
            provider: ExecutionProvider::Cpu,
            engine: Engine::Auto,
            split_long_batches: true,
            require_golden: true,
        }
    }
}

/// One graph on the engine that runs it.
enum Backend {
    Ort(Graph),
    NativeFlow(Box<NativeFlow>),
    NativeSiren(Box<NativeSiren>),
}

impl Backend {
    fn engine(&self) -> Engine {
        match self {
            Backend::Ort(_) => Engine::Ort,
            _ => Engine::Native,
        }
    }
}

/// Which of the three graphs.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Which {
    FlowSample,
    FlowPdf,
    Radiance,
}

impl Which {
    const ALL: [Which; 3] = [Which::FlowSample, Which::FlowPdf, Which::Radiance];

    fn part(self) -> Part {
        match self {
            Which::FlowSample | Which::FlowPdf => Part::Flow,
            Which::Radiance => Part::Radiance,
        }
    }

    fn name(self) -> &'static str {
        match self {
            Which::FlowSample => "flow_sample",
            Which::FlowPdf => "flow_pdf",
            Which::Radiance => "radiance",
        }
    }

    fn interface(self) -> &'static Interface {
        match self {
            Which::FlowSample => &FLOW_SAMPLE,
            Which::FlowPdf => &FLOW_PDF,
            Which::Radiance => &RADIANCE,
        }
    }
}

/// A trained NEnv model folder, loaded and checked: `nenv.json` plus the graphs of its parts
/// (`flow_sample.onnx` and `flow_pdf.onnx` for the flow, `radiance.onnx` for the radiance; names
/// from the manifest's `files`), each graph on the engine [`LoadOptions::engine`] picks, and each
/// reproducing the manifest's golden vectors. Using a part the folder does not hold is an error
/// that says so.
///
/// The methods named after the graphs work in the model's rotated frame on the unit square; the
/// [`NeuralSampler`](super::NeuralSampler) and [`NeuralRadiance`](super::NeuralRadiance) built on
/// it work in world directions. Outputs that are not finite are counted
/// ([`Self::nonfinite_outputs`]) for the caller to report.
pub struct NeuralModel {
    dir: PathBuf,
    manifest: Manifest,
    /// `flow_sample`, `flow_pdf`, `radiance`; `None` for a part the folder does not hold.
    graphs: [Option<Backend>; 3],
    golden: Vec<GoldenCheck>,
    split: bool,
    nonfinite: AtomicU64,
    /// The flow's bright-texel table, if the model has one (see [`BrightTable`]).
    bright: Option<BrightTable>,
    /// The coarse table the flow is composed with, if the model has one (see [`CoarseWarp`]).
    warp: Option<CoarseWarp>,
}

impl std::fmt::Debug for NeuralModel {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("NeuralModel")
            .field("dir", &self.dir)
            .field("u_offset", &self.manifest.u_offset)
            .field("engines", &self.engines())
            .finish_non_exhaustive()
    }
}

fn flat2(v: &[[f32; 2]]) -> &[f32] {
    v.as_flattened()
}

/// Runs one graph on flat input (`[n, 2]`): flow_sample gives `(uv, log_pdf)`, flow_pdf
/// `(log_pdf, z)` (`z` empty unless `want_z` and the engine computes it), radiance `(rgb, [])`.
fn run_backend(
    b: &Backend,
    which: Which,
    input: &[f32],
    split: bool,
    want_z: bool,
) -> Result<(Vec<f32>, Vec<f32>)> {
    match (b, which) {
        (Backend::Ort(g), Which::FlowPdf) if want_z && g.has_output("z") => {
            let mut out = g.run("uv", input, 2, &[("log_pdf_uv", 1), ("z", 2)])?;
            let z = out.pop().unwrap_or_default();
            Ok((out.pop().unwrap_or_default(), z))
        }
        (Backend::Ort(g), Which::FlowSample) => {
            let mut out = g.run("z", input, 2, &[("uv", 2), ("log_pdf_uv", 1)])?;
            let lp = out.pop().unwrap_or_default();
            Ok((out.pop().unwrap_or_default(), lp))
        }
        (Backend::Ort(g), Which::FlowPdf) => {
            let mut out = g.run("uv", input, 2, &[("log_pdf_uv", 1)])?;
            Ok((out.pop().unwrap_or_default(), Vec::new()))
        }
        (Backend::Ort(g), Which::Radiance) => {
            let mut out = g.run("uv", input, 2, &[("rgb", 3)])?;
            Ok((out.pop().unwrap_or_default(), Vec::new()))
        }
        (Backend::NativeFlow(f), Which::FlowSample) => Ok(f.run_sample(input, split)),
        (Backend::NativeFlow(f), Which::FlowPdf) => {
            let (lp, z) = f.run_pdf(input, split);
            Ok((lp, if want_z { z } else { Vec::new() }))
        }
        (Backend::NativeSiren(s), Which::Radiance) => Ok((s.run(input, split), Vec::new())),
        _ => unreachable!("backends are built for their graph"),
    }
}

fn golden_of(m: &Manifest, b: &Backend, which: Which, split: bool) -> Result<Vec<GoldenCheck>> {
    let e = b.engine();
    match which {
        Which::FlowSample => {
            golden::check_flow_sample(m, e, |z| run_backend(b, which, z, split, false))
        }
        Which::FlowPdf => golden::check_flow_pdf(m, e, |uv| run_backend(b, which, uv, split, true)),
        Which::Radiance => golden::check_radiance(m, e, |uv| {
            run_backend(b, which, uv, split, false).map(|r| r.0)
        }),
    }
}

/// Builds the native evaluator of one graph: `Ok(Err(why))` where it does not implement the
/// model, `Err` where the file cannot be read as the model it should be.
fn build_native(
    path: &Path,
    m: &Manifest,
    which: Which,
) -> Result<std::result::Result<Backend, Unsupported>> {
    let bytes = read_input(path, "ONNX graph", MAX_GRAPH_BYTES)?;
    let g = OnnxGraph::decode(path, &bytes)?;
    Ok(match which {
        Which::FlowSample | Which::FlowPdf => match NativeFlow::from_graph(&g, &m.flow) {
            Ok(f) => Ok(Backend::NativeFlow(Box::new(f?))),
            Err(u) => Err(u),
        },
        Which::Radiance => match NativeSiren::from_graph(&g, &m.radiance) {
            Ok(s) => Ok(Backend::NativeSiren(Box::new(s?))),
            Err(u) => Err(u),
        },
    })
}

impl NeuralModel {
    /// Loads a model folder on the CPU, with the ONNX Runtime library found as documented in
    /// [`super::runtime`] (loaded only if a graph needs it).
    pub fn load(dir: impl AsRef<Path>) -> Result<NeuralModel> {
        Self::load_with(dir, &LoadOptions::default())
    }

    /// Loads a model folder: reads `nenv.json`, checks every required file is there, opens each
    /// graph on its engine (ONNX Runtime checks input and output names, types and shapes; the
    /// native evaluator the weights' names and shapes) and runs the golden vectors. Errors name
    /// the file.
    pub fn load_with(dir: impl AsRef<Path>, opts: &LoadOptions) -> Result<NeuralModel> {
        let dir = dir.as_ref().to_path_buf();
        if !dir.is_dir() {
            return Err(NenvError::format(
                &dir,
                "not a model folder (expected a folder with nenv.json and three .onnx files)",
            ));
        }
        let manifest_path = dir.join("nenv.json");
        if !manifest_path.exists() {
            return Err(NenvError::format(
                &manifest_path,
                "missing: a model folder needs its manifest nenv.json",
            ));
        }
        let manifest = Manifest::read(&manifest_path)?;
        let (bright, warp) = if manifest.has(Part::Flow) {
            (
                BrightTable::from_flow_config(&manifest.flow, &manifest_path)?,
                CoarseWarp::from_flow_config(&manifest.flow, &manifest_path)?,
            )
        } else {
            (None, None)
        };
        let files = &manifest.files;
        let path_of = |which: Which| -> Result<Option<PathBuf>> {
            if !manifest.has(which.part()) {
                return Ok(None);
            }
            let name = match which {
                Which::FlowSample => &files.flow_sample,
                Which::FlowPdf => &files.flow_pdf,
                Which::Radiance => &files.radiance,
            };
            let p = dir.join(name);
            if !p.exists() {
                return Err(NenvError::format(
                    &p,
                    format!("missing: listed in {}", manifest_path.display()),
                ));
            }
            check_input(&p, "ONNX graph", MAX_GRAPH_BYTES)?;
            Ok(Some(p))
        };
        let paths = [
            path_of(Which::FlowSample)?,
            path_of(Which::FlowPdf)?,
            path_of(Which::Radiance)?,
        ];
        let engine = match (opts.engine, opts.provider) {
            (e, ExecutionProvider::Cpu) => e,
            (Engine::Native, p) => {
                return Err(NenvError::InvalidArgument(format!(
                    "the native engine runs on the CPU only, not on {p}; use --engine ort"
                )))
            }
            (_, _) => Engine::Ort,
        };
        let split = opts.split_long_batches;
        let mut golden = Vec::new();
        let mut graphs: [Option<Backend>; 3] = [None, None, None];
        for ((which, path), slot) in Which::ALL.into_iter().zip(&paths).zip(&mut graphs) {
            if let Some(path) = path {
                let (b, checks) = Self::open_graph(&manifest, which, path, engine, opts)?;
                golden.extend(checks);
                *slot = Some(b);
            }
        }
        Ok(NeuralModel {
            graphs,
            golden,
            split,
            nonfinite: AtomicU64::new(0),
            dir,
            manifest,
            bright,
            warp,
        })
    }

    /// Opens one graph on the engine `engine` asks for, with its golden checks. With `Auto`, the
    /// native evaluator where it builds and passes, else ONNX Runtime.
    fn open_graph(
        m: &Manifest,
        which: Which,
        path: &Path,
        engine: Engine,
        opts: &LoadOptions,
    ) -> Result<(Backend, Vec<GoldenCheck>)> {
        let split = opts.split_long_batches;
        let fail = |checks: &[GoldenCheck]| -> Option<NenvError> {
            checks
                .iter()
                .find(|c| !c.passes())
                .map(|c| NenvError::Model(format!("{}: {}", m_path(path).display(), c.describe())))
        };
        let mut native_note = None;
        if engine != Engine::Ort {
            let built = match build_native(path, m, which) {
                Ok(Ok(b)) => Ok(b),
                Ok(Err(Unsupported(why))) => Err(NenvError::Model(format!(
                    "{}: the native engine cannot run this model: {why}",
                    path.display()
                ))),
                Err(e) => Err(e),
            };
            match built {
                Ok(b) => {
                    let checks = golden_of(m, &b, which, split)?;
                    match fail(&checks) {
                        None => return Ok((b, checks)),
                        Some(_) if engine == Engine::Native && !opts.require_golden => {
                            return Ok((b, checks))
                        }
                        Some(e) if engine == Engine::Native => return Err(e),
                        Some(e) => native_note = Some(e.to_string()),
                    }
                }
                Err(e) if engine == Engine::Native => return Err(e),
                Err(e) => native_note = Some(e.to_string()),
            }
        }
        let ort = (|| -> Result<(Backend, Vec<GoldenCheck>)> {
            OrtRuntime::init(opts.library.as_deref())?;
            let g = Graph::load(path.to_path_buf(), which.interface(), opts.provider, split)?;
            let b = Backend::Ort(g);
            let checks = golden_of(m, &b, which, split)?;
            Ok((b, checks))
        })();
        let with_note = |e: NenvError| match &native_note {
            // Both engines failed: the ONNX Runtime error first, then why native was not used.
            Some(n) => NenvError::Model(format!("{e} (native engine: {n})")),
            None => e,
        };
        let (b, checks) = ort.map_err(with_note)?;
        if opts.require_golden {
            if let Some(e) = fail(&checks) {
                return Err(with_note(e));
            }
        }
        Ok((b, checks))
    }

    /// The model folder.
    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// The table of bright texels the flow is mixed with, where the model has one (the sampler
    /// is then that mixture; see [`BrightTable`]).
    pub fn bright_table(&self) -> Option<&BrightTable> {
        self.bright.as_ref()
    }

    /// The coarse table whose warp the flow is composed with, where the model has one (the
    /// flow's graphs then work on the warped square; see [`CoarseWarp`]).
    pub fn warp(&self) -> Option<&CoarseWarp> {
        self.warp.as_ref()
    }

    /// The parsed `nenv.json`.
    pub fn manifest(&self) -> &Manifest {
        &self.manifest
    }

    /// The rotation of the model's frame: `u_model = wrap(u_world + u_offset)`.
    pub fn u_offset(&self) -> f32 {
        self.manifest.u_offset_f32()
    }

    /// The engine running `flow_sample`, `flow_pdf` and `radiance` (`None` for a graph of a
    /// part the folder does not hold).
    pub fn engines(&self) -> [Option<Engine>; 3] {
        self.graphs
            .each_ref()
            .map(|g| g.as_ref().map(Backend::engine))
    }

    /// The parts the folder holds.
    pub fn parts(&self) -> &[Part] {
        &self.manifest.parts
    }

    /// The graph `which`, or an error naming the missing part.
    fn graph(&self, which: Which) -> Result<&Backend> {
        let i = which as usize;
        self.graphs[i].as_ref().ok_or_else(|| {
            let (part, use_) = match which.part() {
                Part::Flow => ("flow", "a tabular sampler (--sampler pc)"),
                Part::Radiance => ("radiance", "the map's radiance (--radiance image)"),
            };
            let parts: Vec<&str> = self
                .manifest
                .parts
                .iter()
                .map(|p| match p {
                    Part::Flow => "flow",
                    Part::Radiance => "radiance",
                })
                .collect();
            NenvError::Model(format!(
                "{}: the model has no {part} (it holds only: {}; {} is part of the {part}); \
                 use {use_} or a model trained with --parts both",
                self.dir.display(),
                parts.join(", "),
                which.name(),
            ))
        })
    }

    /// The golden checks run at load, one per output, on the engine that runs each graph.
    pub fn golden(&self) -> &[GoldenCheck] {
        &self.golden
    }

    /// Runs the golden vectors again on the loaded graphs (the same checks as at load).
    pub fn check_golden(&self) -> Result<Vec<GoldenCheck>> {
        let mut out = Vec::new();
        for (which, g) in Which::ALL.into_iter().zip(&self.graphs) {
            if let Some(b) = g {
                out.extend(golden_of(&self.manifest, b, which, self.split)?);
            }
        }
        Ok(out)
    }

    /// ONNX Runtime sessions opened so far over the three graphs (one per graph at load, then at
    /// most one more per thread that ran a graph concurrently with others; none for graphs on the
    /// native engine).
    pub fn sessions_created(&self) -> usize {
        self.graphs
            .iter()
            .map(|b| match b {
                Some(Backend::Ort(g)) => g.sessions_created(),
                _ => 0,
            })
            .sum()
    }

    /// Outputs (numbers) that were NaN or infinite since the model was loaded, over every call.
    /// The sampler and radiance replace them (density 0, black), so a caller that writes results
    /// should report a count above zero.
    pub fn nonfinite_outputs(&self) -> u64 {
        self.nonfinite.load(Ordering::Relaxed)
    }

    fn count_nonfinite(&self, values: &[f32]) {
        let n = values.iter().filter(|v| !v.is_finite()).count();
        if n > 0 {
            self.nonfinite.fetch_add(n as u64, Ordering::Relaxed);
            NONFINITE_TOTAL.fetch_add(n as u64, Ordering::Relaxed);
        }
    }

    /// Runs `flow_sample`: `z` in `[0, 1]^2` to `(uv, log_pdf_uv)` in the model frame.
    pub fn flow_sample(&self, z: &[[f32; 2]]) -> Result<(Vec<[f32; 2]>, Vec<f32>)> {
        let (uv, lp) = self.flow_sample_flat(flat2(z))?;
        Ok((pairs(&uv), lp))
    }

    pub(crate) fn flow_sample_flat(&self, z: &[f32]) -> Result<(Vec<f32>, Vec<f32>)> {
        let b = self.graph(Which::FlowSample)?;
        let (uv, lp) = run_backend(b, Which::FlowSample, z, self.split, false)?;
        self.count_nonfinite(&uv);
        self.count_nonfinite(&lp);
        Ok((uv, lp))
    }

    /// Runs `flow_pdf`: `log_pdf_uv` at points of the model frame's unit square.
    pub fn flow_pdf(&self, uv: &[[f32; 2]]) -> Result<Vec<f32>> {
        let b = self.graph(Which::FlowPdf)?;
        let (lp, _) = run_backend(b, Which::FlowPdf, flat2(uv), self.split, false)?;
        self.count_nonfinite(&lp);
        Ok(lp)
    }

    /// Whether [`Self::flow_inverse`] is available: the native evaluator computes `z` with every
    /// density; ONNX Runtime needs a `flow_pdf` graph that outputs it (models exported before
    /// that output existed have none).
    pub fn has_inverse(&self) -> bool {
        match &self.graphs[Which::FlowPdf as usize] {
            Some(Backend::NativeFlow(_)) => true,
            Some(Backend::Ort(g)) => g.has_output("z"),
            _ => false,
        }
    }

    /// The flow's inverse, `z = T(uv)`: the point of the unit square that `flow_sample` maps to
    /// each `uv` (computed with the density, by `flow_pdf`).
    pub fn flow_inverse(&self, uv: &[[f32; 2]]) -> Result<Vec<[f32; 2]>> {
        let b = self.graph(Which::FlowPdf)?;
        if !self.has_inverse() {
            return Err(NenvError::Unsupported {
                method: format!("{} on ONNX Runtime", self.dir.display()),
                operation: "invert (its flow_pdf graph has no `z` output)",
            });
        }
        let (lp, z) = run_backend(b, Which::FlowPdf, flat2(uv), self.split, true)?;
        self.count_nonfinite(&lp);
        self.count_nonfinite(&z);
        Ok(pairs(&z))
    }

    /// Runs `radiance`: linear RGB at points of the model frame, as the network gives it.
    pub fn radiance(&self, uv: &[[f32; 2]]) -> Result<Vec<[f32; 3]>> {
        let b = self.graph(Which::Radiance)?;
        let (rgb, _) = run_backend(b, Which::Radiance, flat2(uv), self.split, false)?;
        self.count_nonfinite(&rgb);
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

static NONFINITE_TOTAL: AtomicU64 = AtomicU64::new(0);

/// Outputs that were NaN or infinite over every model of this process since it started (see
/// [`NeuralModel::nonfinite_outputs`]): what a command reports before it exits.
pub fn nonfinite_outputs_total() -> u64 {
    NONFINITE_TOTAL.load(Ordering::Relaxed)
}

/// The manifest beside a graph file (golden values live there).
fn m_path(graph: &Path) -> PathBuf {
    graph.with_file_name("nenv.json")
}

fn pairs(flat: &[f32]) -> Vec<[f32; 2]> {
    flat.chunks_exact(2).map(|c| [c[0], c[1]]).collect()
}
