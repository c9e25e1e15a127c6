//! A trained model folder: three ONNX graphs behind checked interfaces, and the two traits.

use super::manifest::Manifest;
use super::runtime::{ExecutionProvider, OrtRuntime};
use crate::equirect::{
    dir_from_uv, pdf_omega_from_uv, sin_theta, to_model_u, to_world_u, uv_from_dir,
};
use crate::sampler::{check_batch, EnvRadiance, EnvSampler};
use crate::{NenvError, Result};
use glam::{Vec2, Vec3};
use ort::session::builder::GraphOptimizationLevel;
use ort::session::Session;
use ort::value::{TensorElementType, TensorRef, ValueType};
use rayon::prelude::*;
use std::borrow::Cow;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::{Arc, Mutex};

/// Batches longer than this are cut into chunks of [`CHUNK`] run in parallel on rayon's pool
/// (each session has one intra-op thread, so a single big call would use one core).
const PARALLEL_ABOVE: usize = 8192;
const CHUNK: usize = 4096;

/// How far `sample` keeps the model-frame `u` and `v` from the edges of the unit square: 2^-21.
///
/// A flow's density on the square need not match across its edges (`u = 0` and `u = 1` are the
/// same meridian, the model's seam; `v = 0` or `1` is a pole, where `u` is lost). A direction on
/// the seam or a pole would map back, in `pdf`, to either side, and get either density. Kept this
/// far inside, the direction maps back (within f32 rounding, about 1e-7) to the side it came from.
/// Samples move by at most 5e-7 in `u` or `v`, and those that moved report the density `pdf` gives
/// at their direction (a trained flow's log-density can change by 1e3 per unit of `u`, so the
/// flow's value at the edge would be off by up to 5e-4). `sin(theta)` stays above 1.4e-6, beyond
/// [`crate::equirect::SIN_THETA_MIN`].
pub const EDGE_MARGIN: f32 = 1.0 / (1u32 << 21) as f32;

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

/// What a graph must look like: `(name, width)` of each input and output, each `[N, width]`
/// (or `[N]` where the width is `None`), float32, with a dynamic batch axis `N`.
struct Interface {
    inputs: &'static [(&'static str, Option<i64>)],
    outputs: &'static [(&'static str, Option<i64>)],
}

const FLOW_SAMPLE: Interface = Interface {
    inputs: &[("z", Some(2))],
    outputs: &[("uv", Some(2)), ("log_pdf_uv", None)],
};
const FLOW_PDF: Interface = Interface {
    inputs: &[("uv", Some(2))],
    outputs: &[("log_pdf_uv", None)],
};
const RADIANCE: Interface = Interface {
    inputs: &[("uv", Some(2))],
    outputs: &[("rgb", Some(3))],
};

/// One ONNX graph and a pool of sessions on it. A call checks a session out of the pool (making
/// one when the pool is empty) and puts it back, so there are never more sessions than threads
/// that ran the graph at the same time, and a session is made once per worker, not per call.
struct Graph {
    path: PathBuf,
    bytes: Arc<[u8]>,
    provider: ExecutionProvider,
    pool: Mutex<Vec<Session>>,
    created: AtomicUsize,
    split: bool,
}

fn ort_err(path: &Path, what: &str, e: impl std::fmt::Display) -> NenvError {
    NenvError::Model(format!("{}: {what}: {e}", path.display()))
}

impl Graph {
    fn load(path: PathBuf, iface: &Interface, opts: &LoadOptions) -> Result<Graph> {
        let bytes: Arc<[u8]> = std::fs::read(&path)
            .map_err(|e| NenvError::io(&path, e))?
            .into();
        let g = Graph {
            path,
            bytes,
            provider: opts.provider,
            pool: Mutex::new(Vec::new()),
            created: AtomicUsize::new(0),
            split: opts.split_long_batches,
        };
        let s = g.new_session()?;
        g.check_interface(&s, iface)?;
        g.pool.lock().unwrap_or_else(|p| p.into_inner()).push(s);
        Ok(g)
    }

    fn new_session(&self) -> Result<Session> {
        let rt = OrtRuntime::global()?;
        let make = || -> ort::Result<Session> {
            let mut b = Session::builder(rt.environment())?
                .with_optimization_level(GraphOptimizationLevel::All)?
                .with_intra_threads(1)?
                .with_inter_threads(1)?;
            b = add_provider(b, self.provider)?;
            b.commit_from_memory(&self.bytes)
        };
        let s = make().map_err(|e| ort_err(&self.path, "cannot open the ONNX model", e))?;
        self.created.fetch_add(1, Ordering::Relaxed);
        Ok(s)
    }

    fn check_interface(&self, s: &Session, iface: &Interface) -> Result<()> {
        let bad = |why: String| NenvError::format(&self.path, why);
        let check =
            |kind: &str, have: &[ort::value::Outlet], want: &[(&str, Option<i64>)]| -> Result<()> {
                let names: Vec<&str> = have.iter().map(|o| o.name()).collect();
                let wanted: Vec<&str> = want.iter().map(|w| w.0).collect();
                if names.len() != want.len() || !wanted.iter().all(|w| names.contains(w)) {
                    return Err(bad(format!(
                        "{kind}s are {names:?}, expected {wanted:?} (is this the right file?)"
                    )));
                }
                for &(name, width) in want {
                    let o = have
                        .iter()
                        .find(|o| o.name() == name)
                        .ok_or_else(|| bad(format!("no {kind} `{name}`")))?;
                    let ValueType::Tensor { ty, shape, .. } = o.dtype() else {
                        return Err(bad(format!("{kind} `{name}` is not a tensor")));
                    };
                    if *ty != TensorElementType::Float32 {
                        return Err(bad(format!("{kind} `{name}` is {ty:?}, expected float32")));
                    }
                    let dims: &[i64] = shape;
                    let expect = match width {
                        Some(w) => format!("[N, {w}]"),
                        None => "[N]".to_string(),
                    };
                    let rank_ok = dims.len() == if width.is_some() { 2 } else { 1 };
                    let width_ok = match width {
                        Some(w) => rank_ok && (dims[1] == w || dims[1] < 0),
                        None => rank_ok,
                    };
                    if !width_ok {
                        return Err(bad(format!(
                            "{kind} `{name}` has shape {dims:?}, expected {expect}"
                        )));
                    }
                    if dims[0] >= 0 {
                        return Err(bad(format!(
                            "{kind} `{name}` has a fixed batch size {} (shape {dims:?}); \
                         export it with a dynamic axis N",
                            dims[0]
                        )));
                    }
                }
                Ok(())
            };
        check("input", s.inputs(), iface.inputs)?;
        check("output", s.outputs(), iface.outputs)
    }

    fn with_session<R>(&self, f: impl FnOnce(&mut Session) -> Result<R>) -> Result<R> {
        let taken = self.pool.lock().unwrap_or_else(|p| p.into_inner()).pop();
        let mut s = match taken {
            Some(s) => s,
            None => self.new_session()?,
        };
        let r = f(&mut s);
        self.pool.lock().unwrap_or_else(|p| p.into_inner()).push(s);
        r
    }

    /// Runs the graph on `[n, in_width]` values `input`; returns each named output's values, each
    /// checked to hold `n * width` numbers.
    fn run_chunk(
        &self,
        input_name: &str,
        input: &[f32],
        in_width: usize,
        outputs: &[(&str, usize)],
    ) -> Result<Vec<Vec<f32>>> {
        let n = input.len() / in_width;
        self.with_session(|s| {
            let t = TensorRef::from_array_view(([n, in_width], input))
                .map_err(|e| ort_err(&self.path, "cannot make the input tensor", e))?;
            let out = s
                .run(ort::inputs![input_name => t])
                .map_err(|e| ort_err(&self.path, "inference failed", e))?;
            outputs
                .iter()
                .map(|&(name, width)| {
                    let v = out.get(name).ok_or_else(|| {
                        NenvError::format(&self.path, format!("no output `{name}`"))
                    })?;
                    let (_, data) = v
                        .try_extract_tensor::<f32>()
                        .map_err(|e| ort_err(&self.path, name, e))?;
                    if data.len() != n * width {
                        return Err(NenvError::format(
                            &self.path,
                            format!(
                                "output `{name}` has {} values for a batch of {n}, expected {}",
                                data.len(),
                                n * width
                            ),
                        ));
                    }
                    Ok(data.to_vec())
                })
                .collect()
        })
    }

    /// [`Self::run_chunk`] over a batch of any size: empty batches never reach ONNX Runtime, and
    /// long ones are split over rayon's workers.
    fn run(
        &self,
        input_name: &str,
        input: &[f32],
        in_width: usize,
        outputs: &[(&str, usize)],
    ) -> Result<Vec<Vec<f32>>> {
        let n = input.len() / in_width;
        if n == 0 {
            return Ok(vec![Vec::new(); outputs.len()]);
        }
        if n <= PARALLEL_ABOVE || !self.split {
            return self.run_chunk(input_name, input, in_width, outputs);
        }
        let parts: Vec<Vec<Vec<f32>>> = input
            .par_chunks(CHUNK * in_width)
            .map(|c| self.run_chunk(input_name, c, in_width, outputs))
            .collect::<Result<_>>()?;
        let mut joined: Vec<Vec<f32>> = outputs
            .iter()
            .map(|&(_, w)| Vec::with_capacity(n * w))
            .collect();
        for part in parts {
            for (j, p) in joined.iter_mut().zip(part) {
                j.extend_from_slice(&p);
            }
        }
        Ok(joined)
    }
}

fn add_provider(
    b: ort::session::builder::SessionBuilder,
    provider: ExecutionProvider,
) -> ort::Result<ort::session::builder::SessionBuilder> {
    match provider {
        ExecutionProvider::Cpu => Ok(b),
        #[cfg(feature = "cuda")]
        ExecutionProvider::Cuda { device_id } => {
            Ok(b.with_execution_providers([ort::ep::CUDA::default()
                .with_device_id(device_id)
                .build()
                .error_on_failure()])?)
        }
        #[cfg(not(feature = "cuda"))]
        ExecutionProvider::Cuda { .. } => Err(ort::Error::new(
            "the CUDA execution provider needs nenv built with the `cuda` feature \
             (cargo build --features nenv-core/cuda)",
        )),
    }
}

/// A trained NEnv model folder, loaded and checked: `nenv.json` plus `flow_sample.onnx`,
/// `flow_pdf.onnx` and `radiance.onnx` (names from the manifest's `files`).
///
/// The methods named after the graphs work in the model's rotated frame on the unit square; the
/// [`NeuralSampler`] and [`NeuralRadiance`] built on it work in world directions.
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

fn vec2_as_f32(v: &[Vec2]) -> &[f32] {
    const _: () = assert!(std::mem::size_of::<Vec2>() == 8);
    // SAFETY: glam's Vec2 is `#[repr(C)] struct { x: f32, y: f32 }` with no padding (size 8,
    // checked above), so a slice of n of them is 2n contiguous, initialized f32 values.
    unsafe { std::slice::from_raw_parts(v.as_ptr().cast::<f32>(), v.len() * 2) }
}

/// `exp(log_pdf)` as a usable density: NaN gives 0, overflow gives the largest finite value.
#[inline]
fn density(log_pdf: f32) -> f32 {
    if log_pdf.is_nan() {
        0.0
    } else {
        log_pdf.exp().min(f32::MAX)
    }
}

#[inline]
fn is_direction(d: Vec3) -> bool {
    d.is_finite() && d != Vec3::ZERO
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
        Ok(NeuralModel {
            flow_sample: Graph::load(ps, &FLOW_SAMPLE, opts)?,
            flow_pdf: Graph::load(pp, &FLOW_PDF, opts)?,
            radiance: Graph::load(pr, &RADIANCE, opts)?,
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
            .map(|g| g.created.load(Ordering::Relaxed))
            .sum()
    }

    /// Runs `flow_sample.onnx`: `z` in `[0, 1]^2` to `(uv, log_pdf_uv)` in the model frame.
    pub fn flow_sample(&self, z: &[[f32; 2]]) -> Result<(Vec<[f32; 2]>, Vec<f32>)> {
        let (uv, lp) = self.flow_sample_flat(flat2(z))?;
        Ok((pairs(&uv), lp))
    }

    fn flow_sample_flat(&self, z: &[f32]) -> Result<(Vec<f32>, Vec<f32>)> {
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
    fn model_uv(&self, dirs: &[Vec3]) -> Vec<[f32; 2]> {
        let off = self.u_offset();
        dirs.iter()
            .map(|&d| {
                let uv = uv_from_dir(d);
                [to_model_u(uv.x, off), uv.y]
            })
            .collect()
    }
}

/// How one output of one graph compares with the manifest's golden values.
#[derive(Clone, Debug, PartialEq)]
pub struct GoldenCheck {
    /// `flow_sample.uv`, `flow_sample.log_pdf_uv`, `flow_pdf.log_pdf_uv` or `radiance.rgb`.
    pub output: String,
    /// Numbers compared.
    pub values: usize,
    /// Largest `|got - golden|`.
    pub max_abs_diff: f64,
    pub tolerance: super::manifest::Tolerance,
    /// Numbers outside the tolerance (or not finite).
    pub failures: usize,
}

impl GoldenCheck {
    fn new(output: &str, tol: super::manifest::Tolerance, got: &[f32], want: &[f32]) -> Self {
        let mut c = GoldenCheck {
            output: output.to_string(),
            values: want.len(),
            max_abs_diff: 0.0,
            tolerance: tol,
            failures: 0,
        };
        for (&g, &w) in got.iter().zip(want) {
            let d = (g as f64 - w as f64).abs();
            c.max_abs_diff = if d.is_nan() {
                f64::INFINITY
            } else {
                c.max_abs_diff.max(d)
            };
            if !tol.accepts(g, w) {
                c.failures += 1;
            }
        }
        c.failures += want.len().saturating_sub(got.len());
        c
    }

    pub fn passes(&self) -> bool {
        self.failures == 0
    }
}

impl NeuralModel {
    /// Runs the three graphs on the manifest's golden inputs and compares with its outputs (the
    /// tolerance per output from [`Manifest::tolerance`]). Graphs without golden values are left
    /// out of the list.
    pub fn check_golden(&self) -> Result<Vec<GoldenCheck>> {
        let m = &self.manifest;
        let mut out = Vec::new();
        if let Some(g) = &m.golden.flow_sample {
            let (uv, lp) = self.flow_sample(&g.z)?;
            out.push(GoldenCheck::new(
                "flow_sample.uv",
                m.tolerance("uv"),
                uv.as_flattened(),
                g.uv.as_flattened(),
            ));
            out.push(GoldenCheck::new(
                "flow_sample.log_pdf_uv",
                m.tolerance("log_pdf_uv"),
                &lp,
                &g.log_pdf_uv,
            ));
        }
        if let Some(g) = &m.golden.flow_pdf {
            let lp = self.flow_pdf(&g.uv)?;
            out.push(GoldenCheck::new(
                "flow_pdf.log_pdf_uv",
                m.tolerance("log_pdf_uv"),
                &lp,
                &g.log_pdf_uv,
            ));
        }
        if let Some(g) = &m.golden.radiance {
            let rgb = self.radiance(&g.uv)?;
            out.push(GoldenCheck::new(
                "radiance.rgb",
                m.tolerance("rgb"),
                rgb.as_flattened(),
                g.rgb.as_flattened(),
            ));
        }
        Ok(out)
    }
}

fn pairs(flat: &[f32]) -> Vec<[f32; 2]> {
    flat.chunks_exact(2).map(|c| [c[0], c[1]]).collect()
}

/// The flow of a model as an [`EnvSampler`]: `sample` runs `flow_sample.onnx`, `pdf` runs
/// `flow_pdf.onnx`; directions are world directions and densities are per solid angle
/// (`pdf_omega = pdf_uv / (2 pi^2 sin(theta))`, via [`crate::equirect`]).
///
/// The flow is not inverted (the exported graphs have no inverse), so `invert` is unsupported.
/// Points `u` outside `[0, 1]^2` are clamped into it and NaN is taken as 0; directions that are
/// zero or not finite have density 0.
#[derive(Clone, Debug)]
pub struct NeuralSampler {
    model: Arc<NeuralModel>,
}

impl NeuralSampler {
    pub fn new(model: Arc<NeuralModel>) -> Self {
        NeuralSampler { model }
    }

    /// Loads the folder (see [`NeuralModel::load`]) and wraps its flow.
    pub fn load(dir: impl AsRef<Path>) -> Result<Self> {
        Ok(Self::new(Arc::new(NeuralModel::load(dir)?)))
    }

    pub fn model(&self) -> &Arc<NeuralModel> {
        &self.model
    }
}

impl EnvSampler for NeuralSampler {
    fn name(&self) -> &str {
        "neural"
    }

    fn sample_into(&self, u: &[Vec2], dirs: &mut [Vec3], pdf: &mut [f32]) -> Result<()> {
        check_batch(self.name(), u.len(), &[dirs.len(), pdf.len()])?;
        let inside = |x: f32| (0.0..=1.0).contains(&x);
        let z: Cow<[f32]> = if u.iter().all(|p| inside(p.x) && inside(p.y)) {
            // The caller's points are handed to ONNX Runtime as they are, without a copy.
            Cow::Borrowed(vec2_as_f32(u))
        } else {
            let clamp = |x: f32| if x.is_nan() { 0.0 } else { x.clamp(0.0, 1.0) };
            Cow::Owned(u.iter().flat_map(|p| [clamp(p.x), clamp(p.y)]).collect())
        };
        let (uv, lp) = self.model.flow_sample_flat(&z)?;
        let off = self.model.u_offset();
        let keep_inside = |x: f32, nan: f32| {
            if x.is_nan() {
                nan
            } else {
                x.clamp(EDGE_MARGIN, 1.0 - EDGE_MARGIN)
            }
        };
        let mut moved = Vec::new();
        for (i, (m, &l)) in uv.chunks_exact(2).zip(&lp).enumerate() {
            let um = keep_inside(m[0], EDGE_MARGIN);
            let vm = keep_inside(m[1], 0.5);
            if um != m[0] || vm != m[1] {
                moved.push(i);
            }
            let d = dir_from_uv(Vec2::new(to_world_u(um, off), vm));
            dirs[i] = d;
            pdf[i] = pdf_omega_from_uv(density(l), sin_theta(d));
        }
        // A sample moved inside the margin (rare: z on the square's edge, or a flow that maps
        // onto the edge) takes its density from `pdf` at its direction, where a steep flow may
        // differ from the density at the edge by more than rounding.
        if !moved.is_empty() {
            let at: Vec<Vec3> = moved.iter().map(|&i| dirs[i]).collect();
            for (&i, p) in moved.iter().zip(self.pdf(&at)?) {
                pdf[i] = p;
            }
        }
        Ok(())
    }

    fn pdf_into(&self, dirs: &[Vec3], pdf: &mut [f32]) -> Result<()> {
        check_batch(self.name(), dirs.len(), &[pdf.len()])?;
        let lp = self.model.flow_pdf(&self.model.model_uv(dirs))?;
        for ((&d, l), p) in dirs.iter().zip(lp).zip(pdf.iter_mut()) {
            *p = if is_direction(d) {
                pdf_omega_from_uv(density(l), sin_theta(d))
            } else {
                0.0
            };
        }
        Ok(())
    }
}

/// The SIREN of a model as an [`EnvRadiance`] (runs `radiance.onnx`). Negative or NaN channels
/// become 0; zero or non-finite directions get black.
#[derive(Clone, Debug)]
pub struct NeuralRadiance {
    model: Arc<NeuralModel>,
}

impl NeuralRadiance {
    pub fn new(model: Arc<NeuralModel>) -> Self {
        NeuralRadiance { model }
    }

    pub fn load(dir: impl AsRef<Path>) -> Result<Self> {
        Ok(Self::new(Arc::new(NeuralModel::load(dir)?)))
    }

    pub fn model(&self) -> &Arc<NeuralModel> {
        &self.model
    }
}

impl EnvRadiance for NeuralRadiance {
    fn eval_into(&self, dirs: &[Vec3], out: &mut [Vec3]) -> Result<()> {
        check_batch("neural radiance", dirs.len(), &[out.len()])?;
        let rgb = self.model.radiance(&self.model.model_uv(dirs))?;
        let clean = |x: f32| if x > 0.0 { x.min(f32::MAX) } else { 0.0 };
        for ((&d, c), o) in dirs.iter().zip(rgb).zip(out.iter_mut()) {
            *o = if is_direction(d) {
                Vec3::new(clean(c[0]), clean(c[1]), clean(c[2]))
            } else {
                Vec3::ZERO
            };
        }
        Ok(())
    }
}
