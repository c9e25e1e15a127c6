//! One ONNX graph behind ONNX Runtime: the interface it must have, and a pool of sessions on it.

use super::manifest::MAX_GRAPH_BYTES;
use super::runtime::{ExecutionProvider, OrtRuntime};
use crate::io::read_input;
use crate::{NenvError, Result};
use ort::session::builder::GraphOptimizationLevel;
use ort::session::Session;
use ort::value::{TensorElementType, TensorRef, ValueType};
use rayon::prelude::*;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::{Arc, Mutex};

/// Batches longer than this are cut into chunks of [`CHUNK`] run in parallel on rayon's pool
/// (each session has one intra-op thread, so a single big call would use one core).
const PARALLEL_ABOVE: usize = 8192;
const CHUNK: usize = 4096;

/// What a graph must look like: `(name, width)` of each input and output, each `[N, width]`
/// (or `[N]` where the width is `None`), float32, with a dynamic batch axis `N`.
pub(crate) struct Interface {
    inputs: &'static [(&'static str, Option<i64>)],
    outputs: &'static [(&'static str, Option<i64>)],
}

pub(crate) const FLOW_SAMPLE: Interface = Interface {
    inputs: &[("z", Some(2))],
    outputs: &[("uv", Some(2)), ("log_pdf_uv", None)],
};
pub(crate) const FLOW_PDF: Interface = Interface {
    inputs: &[("uv", Some(2))],
    outputs: &[("log_pdf_uv", None)],
};
pub(crate) const RADIANCE: Interface = Interface {
    inputs: &[("uv", Some(2))],
    outputs: &[("rgb", Some(3))],
};

/// One ONNX graph and a pool of sessions on it. A call checks a session out of the pool (making
/// one when the pool is empty) and puts it back, so there are never more sessions than threads
/// that ran the graph at the same time, and a session is made once per worker, not per call.
pub(crate) struct Graph {
    path: PathBuf,
    bytes: Arc<[u8]>,
    provider: ExecutionProvider,
    pool: Mutex<Vec<Session>>,
    created: AtomicUsize,
    split: bool,
    /// Names of the graph's outputs.
    outputs: Vec<String>,
}

fn ort_err(path: &Path, what: &str, e: impl std::fmt::Display) -> NenvError {
    NenvError::Model(format!("{}: {what}: {e}", path.display()))
}

impl Graph {
    pub(crate) fn load(
        path: PathBuf,
        iface: &Interface,
        provider: ExecutionProvider,
        split: bool,
    ) -> Result<Graph> {
        let bytes: Arc<[u8]> = read_input(&path, "ONNX graph", MAX_GRAPH_BYTES)?.into();
        let g = Graph {
            path,
            bytes,
            provider,
            pool: Mutex::new(Vec::new()),
            created: AtomicUsize::new(0),
            split,
            outputs: Vec::new(),
        };
        let s = g.new_session()?;
        g.check_interface(&s, iface)?;
        let mut g = g;
        g.outputs = s.outputs().iter().map(|o| o.name().to_string()).collect();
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
                // Inputs must match exactly (each one is fed); a graph may compute more outputs
                // than are used (flow_pdf.onnx also returns `z`, the sampler's inverse).
                let count_ok = kind == "output" || names.len() == want.len();
                if !count_ok || !wanted.iter().all(|w| names.contains(w)) {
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
    pub(crate) fn run(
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

impl Graph {
    /// Whether the graph has an output of that name.
    pub(crate) fn has_output(&self, name: &str) -> bool {
        self.outputs.iter().any(|o| o == name)
    }

    /// Sessions opened so far on this graph.
    pub(crate) fn sessions_created(&self) -> usize {
        self.created.load(Ordering::Relaxed)
    }
}
