//! The coupling flow (`train_py/nenv_train/flow.py`) evaluated natively on a batch: each
//! coupling's conditioner (a residual MLP with batch norm folded to affine maps) runs as one
//! matrix product per layer over the batch (activations feature-major, see
//! [`Dense`]), then the fused spline moves one coordinate.

use super::kernels::{sincos_rows, Dense, Epilogue};
use super::onnx::OnnxGraph;
use super::spline::{forward_batch, inverse_batch, n_params, Knots, Mins};
use super::Unsupported;
use crate::Result;

/// The conditioner's input features of the kept coordinate `c`: `2c - 1`, or for the azimuth of
/// a flow with `circular_u` (`periodic`) `cos 2 pi c, sin 2 pi c`; then (the `fourier` encoding)
/// `sin(f_k c)` for each frequency `f_k = 2 pi k` (`k = 1..F`, from 2 when periodic), then
/// `cos(f_k c)`. Products and the periodic argument are float32, as in the graphs.
#[derive(Clone, Debug)]
struct Encoding {
    periodic: bool,
    freqs: Vec<f32>,
}

impl Encoding {
    fn n_in(&self) -> usize {
        (if self.periodic { 2 } else { 1 }) + 2 * self.freqs.len()
    }
}

/// A batch-norm layer in eval mode: `x * scale + shift` per channel.
#[derive(Clone, Debug)]
struct Affine {
    scale: Vec<f32>,
    shift: Vec<f32>,
}

#[derive(Clone, Debug)]
struct Block {
    /// `bn0` (before the first ReLU); the identity without batch norm (then only the ReLU).
    bn0: Affine,
    /// `lin0` with `bn1` folded in.
    lin0: Dense,
    lin1: Dense,
}

#[derive(Clone, Debug)]
struct Conditioner {
    encoding: Encoding,
    inp: Dense,
    blocks: Vec<Block>,
    out: Dense,
}

#[derive(Clone, Debug)]
struct Coupling {
    /// The coordinate this coupling moves (0 = u, 1 = v); the other conditions it.
    transformed: usize,
    /// A circular spline (the azimuth u of a flow with `circular_u`).
    circular: bool,
    cond: Conditioner,
}

/// A trained flow read from an exported graph's weights.
#[derive(Clone, Debug)]
pub(crate) struct NativeFlow {
    couplings: Vec<Coupling>,
    bins: usize,
    hidden: usize,
    mins: Mins,
}

/// Working memory for one batch.
pub(crate) struct Scratch {
    feats: Vec<f32>,
    h: Vec<f32>,
    t: Vec<f32>,
    t2: Vec<f32>,
    params: Vec<f32>,
    knots: Knots,
}

fn config_usize(cfg: &serde_json::Value, key: &str) -> std::result::Result<usize, Unsupported> {
    cfg.get(key)
        .and_then(|v| v.as_u64())
        .map(|v| v as usize)
        .ok_or_else(|| Unsupported(format!("the manifest's flow has no integer `{key}`")))
}

fn config_f64(cfg: &serde_json::Value, key: &str) -> std::result::Result<f64, Unsupported> {
    cfg.get(key)
        .and_then(|v| v.as_f64())
        .ok_or_else(|| Unsupported(format!("the manifest's flow has no number `{key}`")))
}

/// Batch-norm `prefix` of `g` as an affine map, its epsilon from the graph's node.
fn batch_norm(g: &OnnxGraph, prefix: &str, width: usize) -> Result<Affine> {
    let w = g.weight(&format!("{prefix}.weight"), &[width])?;
    let b = g.weight(&format!("{prefix}.bias"), &[width])?;
    let mean = g.weight(&format!("{prefix}.running_mean"), &[width])?;
    let var = g.weight(&format!("{prefix}.running_var"), &[width])?;
    let eps = g
        .node_with_input("BatchNormalization", 1, &format!("{prefix}.weight"))
        .map_or(1e-5, |n| n.float_attr("epsilon", 1e-5));
    let mut scale = Vec::with_capacity(width);
    let mut shift = Vec::with_capacity(width);
    for j in 0..width {
        let s = (w.data[j] as f64 / (var.data[j] as f64 + eps as f64).sqrt()) as f32;
        scale.push(s);
        shift.push(((b.data[j] as f64) - (mean.data[j] as f64) * s as f64) as f32);
    }
    Ok(Affine { scale, shift })
}

fn dense(g: &OnnxGraph, prefix: &str, n_in: usize, n_out: usize) -> Result<Dense> {
    let w = g.weight(&format!("{prefix}.weight"), &[n_out, n_in])?;
    let b = g.weight(&format!("{prefix}.bias"), &[n_out])?;
    Ok(Dense::new(n_in, n_out, &w.data, b.data.clone()))
}

impl NativeFlow {
    /// Reads the flow described by the manifest's `flow` config from the weights of `g` (either
    /// flow graph: both hold the same parameters). `Err(Unsupported)` where the config asks for
    /// something this evaluator does not implement; `Ok(Err(..))` where the graph lacks weights.
    pub fn from_graph(
        g: &OnnxGraph,
        cfg: &serde_json::Value,
    ) -> std::result::Result<Result<NativeFlow>, Unsupported> {
        let couplings = config_usize(cfg, "couplings")?;
        let hidden = config_usize(cfg, "hidden")?;
        let blocks = config_usize(cfg, "blocks")?;
        let bins = config_usize(cfg, "bins")?;
        if couplings == 0 || hidden == 0 || bins < 2 {
            return Err(Unsupported(format!(
                "flow of {couplings} couplings, {hidden} hidden, {bins} bins"
            )));
        }
        let mins = Mins {
            width: config_f64(cfg, "min_bin_width")? as f32,
            height: config_f64(cfg, "min_bin_height")? as f32,
            derivative: config_f64(cfg, "min_derivative")? as f32,
        };
        let with_bn = cfg
            .get("batch_norm")
            .and_then(|v| v.as_bool())
            .unwrap_or(true);
        let fourier = match cfg
            .get("encoding")
            .and_then(|v| v.as_str())
            .unwrap_or("linear")
        {
            "linear" => 0,
            "fourier" => config_usize(cfg, "fourier_features")?,
            other => {
                return Err(Unsupported(format!(
                    "conditioner encoding `{other}` is not implemented natively"
                )))
            }
        };
        // Absent in models exported before the circular spline: bounded in both coordinates.
        let circular_u = match cfg.get("circular_u") {
            None | Some(serde_json::Value::Null) => false,
            Some(v) => v.as_bool().ok_or_else(|| {
                Unsupported(format!(
                    "the manifest's flow.circular_u is {v}, not a boolean"
                ))
            })?,
        };
        let two_pi = (2.0 * std::f64::consts::PI) as f32;
        let encoding = |periodic: bool| Encoding {
            periodic,
            freqs: ((if periodic { 2 } else { 1 })..=fourier)
                .map(|k| two_pi * k as f32)
                .collect(),
        };
        let build = || -> Result<NativeFlow> {
            // The config's sizes against the graph before anything is allocated from them: each
            // coupling, block, hidden unit, bin and frequency has weights in the graph.
            let have = g.float_count();
            for (key, v) in [
                ("couplings", couplings),
                ("hidden", hidden),
                ("blocks", blocks),
                ("bins", bins),
                ("fourier_features", fourier),
            ] {
                if v > have {
                    return Err(crate::NenvError::format(
                        &g.path,
                        format!(
                            "the manifest's flow.{key} is {v}, more than the {have} weights the \
                             graph holds"
                        ),
                    ));
                }
            }
            let root = g.prefix_of("couplings.0.cond.inp.weight")?;
            let mut cs = Vec::new();
            for i in 0..couplings {
                let p = format!("{root}couplings.{i}.cond");
                let mut bs = Vec::new();
                for b in 0..blocks {
                    let q = format!("{p}.blocks.{b}");
                    let mut lin0 = dense(g, &format!("{q}.lin0"), hidden, hidden)?;
                    let bn0 = if with_bn {
                        let bn1 = batch_norm(g, &format!("{q}.bn1"), hidden)?;
                        lin0.fold_affine(&bn1.scale, &bn1.shift);
                        batch_norm(g, &format!("{q}.bn0"), hidden)?
                    } else {
                        // x * 1 + 0 is x exactly: the ReLU alone.
                        Affine {
                            scale: vec![1.0; hidden],
                            shift: vec![0.0; hidden],
                        }
                    };
                    bs.push(Block {
                        bn0,
                        lin0,
                        lin1: dense(g, &format!("{q}.lin1"), hidden, hidden)?,
                    });
                }
                let transformed = (1 + i) % 2;
                // The coupling that moves u has a circular spline; the one that moves v reads u
                // periodically.
                let circular = circular_u && transformed == 0;
                let enc = encoding(circular_u && transformed == 1);
                cs.push(Coupling {
                    transformed,
                    circular,
                    cond: Conditioner {
                        inp: dense(g, &format!("{p}.inp"), enc.n_in(), hidden)?,
                        encoding: enc,
                        blocks: bs,
                        out: dense(g, &format!("{p}.out"), hidden, n_params(bins, circular))?,
                    },
                });
            }
            Ok(NativeFlow {
                couplings: cs,
                bins,
                hidden,
                mins,
            })
        };
        Ok(build())
    }

    pub fn scratch(&self, n: usize) -> Scratch {
        let n_in = self.couplings.iter().map(|c| c.cond.inp.n_in).max();
        Scratch {
            feats: vec![0.0; n * n_in.unwrap_or(1)],
            h: vec![0.0; n * self.hidden],
            t: vec![0.0; n * self.hidden],
            t2: vec![0.0; n * self.hidden],
            params: vec![0.0; n * n_params(self.bins, false)],
            knots: Knots::new(self.bins),
        }
    }

    /// The conditioner of coupling `c` on the kept coordinates `kept`, into `s.params`.
    fn condition(&self, c: &Coupling, kept: &[f32], s: &mut Scratch) {
        let n = kept.len();
        let cond = &c.cond;
        let n_in = cond.inp.n_in;
        // Feature-major: row l of `feats` is feature l of every point.
        let feats = &mut s.feats[..n * n_in];
        let e = &cond.encoding;
        let first = if e.periodic {
            let two_pi = (2.0 * std::f64::consts::PI) as f32;
            let (cos, sin) = feats[..2 * n].split_at_mut(n);
            sincos_rows(kept, two_pi, sin, cos);
            2
        } else {
            for (f, &x) in feats[..n].iter_mut().zip(kept) {
                *f = 2.0 * x - 1.0;
            }
            1
        };
        let m = e.freqs.len();
        // Rows first..first + m are the sines, then m rows of cosines.
        let (sines, cosines) = feats[first * n..(first + 2 * m) * n].split_at_mut(m * n);
        for ((&w, sin), cos) in e
            .freqs
            .iter()
            .zip(sines.chunks_exact_mut(n))
            .zip(cosines.chunks_exact_mut(n))
        {
            sincos_rows(kept, w, sin, cos);
        }
        // h = inp(feats); per block: t = relu(bn0(h)), t2 = relu(lin0(t)) (bn1 folded in),
        // h += lin1(t2); then params = out(h). Each batch norm and ReLU is applied by the layer
        // that produces its input, on the outputs it has in registers: block i's bn0 by the
        // layer before it.
        let next = |i: usize| {
            cond.blocks
                .get(i)
                .map(|b| (b.bn0.scale.as_slice(), b.bn0.shift.as_slice()))
        };
        let (h, t, t2) = (&mut s.h, &mut s.t, &mut s.t2);
        cond.inp.forward_fused(
            feats,
            h,
            n,
            Epilogue {
                then: next(0).map(|(a, b)| (a, b, &mut t[..])),
                ..Default::default()
            },
        );
        for (i, b) in cond.blocks.iter().enumerate() {
            b.lin0.forward_fused(
                t,
                t2,
                n,
                Epilogue {
                    relu: true,
                    ..Default::default()
                },
            );
            b.lin1.forward_fused(
                t2,
                h,
                n,
                Epilogue {
                    residual: true,
                    then: next(i + 1).map(|(a, b)| (a, b, &mut t[..])),
                    ..Default::default()
                },
            );
        }
        cond.out.forward(h, &mut s.params, n);
    }

    /// Density direction (`flow_pdf.onnx`): `uv` as two coordinate arrays, moved to `z` in place;
    /// returns nothing, `log_pdf` receives `log p(uv)`.
    pub fn log_prob(&self, coords: &mut [Vec<f32>; 2], log_pdf: &mut [f32], s: &mut Scratch) {
        let n = log_pdf.len();
        for c in coords.iter_mut() {
            for x in c.iter_mut() {
                *x = clamp01_f32(*x);
            }
        }
        log_pdf.fill(0.0);
        for c in &self.couplings {
            let t = c.transformed;
            let [a, b] = coords;
            let (moved, kept) = if t == 0 { (a, &*b) } else { (b, &*a) };
            self.condition(c, kept, s);
            forward_batch(
                c.circular,
                &mut moved[..n],
                log_pdf,
                &s.params[..n * n_params(self.bins, c.circular)],
                &self.mins,
                &mut s.knots,
            );
        }
    }

    /// Sampling direction (`flow_sample.onnx`): `z` as two coordinate arrays, moved to `uv` in
    /// place; `log_pdf` receives `log p(uv)`.
    pub fn sample(&self, coords: &mut [Vec<f32>; 2], log_pdf: &mut [f32], s: &mut Scratch) {
        let n = log_pdf.len();
        for c in coords.iter_mut() {
            for x in c.iter_mut() {
                *x = clamp01_f32(*x);
            }
        }
        log_pdf.fill(0.0);
        for c in self.couplings.iter().rev() {
            let t = c.transformed;
            let [a, b] = coords;
            let (moved, kept) = if t == 0 { (a, &*b) } else { (b, &*a) };
            self.condition(c, kept, s);
            inverse_batch(
                c.circular,
                &mut moved[..n],
                log_pdf,
                &s.params[..n * n_params(self.bins, c.circular)],
                &self.mins,
                &mut s.knots,
            );
        }
        for l in log_pdf.iter_mut() {
            *l = -*l;
        }
    }
}

/// Clamp to [0, 1] keeping NaN (the graphs' `Clip`).
#[inline]
fn clamp01_f32(x: f32) -> f32 {
    x.clamp(0.0, 1.0)
}
