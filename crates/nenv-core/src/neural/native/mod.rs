//! The native evaluator: the exported flow and SIREN computed in Rust from the weights stored in
//! their ONNX files, beside ONNX Runtime (which stays the reference: both must reproduce the
//! manifest's golden vectors to the same tolerances).
//!
//! What it reads: the architecture from the manifest's `flow` and `radiance` configs
//! (`couplings`, `hidden`, `blocks`, `bins`, the spline floors, `encoding`, `batch_norm`;
//! `hidden`, `layers`, `omega_0`, `space`), and the weights from each graph's float32
//! initializers under the trainer's parameter names (`flow.couplings.{i}.cond.inp.weight`, ...,
//! `siren.body.{i}.lin.weight`, `siren.head.weight`; see docs/FORMATS.md). A config it does not
//! implement is reported as unsupported and the model runs through ONNX Runtime instead; the
//! golden vectors catch anything else that differs.
//!
//! Why it is faster: ONNX Runtime runs the exported flow as about 400 small nodes (casts, slices,
//! gathers, the spline written as tensor ops in float64), each with its own dispatch and
//! allocation; here each conditioner layer is one matrix product over the whole batch
//! (`kernels::Dense`) and the spline is one fused loop per group of points (`spline`:
//! float32 softmaxes with two-part knots, the point's own bin in float64 as in the graphs).
//! [`FlowArithmetic`] counts the flow's multiply-adds per point from the manifest. Batches are cut into blocks of `BLOCK` points so the activations
//! stay in cache; batches above 8192 are split over rayon's workers like the sessions' are.

mod cost;
mod flow;
pub(crate) mod kernels;
mod onnx;
mod siren;
mod spline;

pub use cost::FlowArithmetic;
pub(crate) use flow::NativeFlow;
pub(crate) use onnx::OnnxGraph;
pub(crate) use siren::NativeSiren;

use rayon::prelude::*;

/// Why a model cannot be evaluated natively (a configuration this evaluator does not implement).
#[derive(Clone, Debug, PartialEq)]
pub(crate) struct Unsupported(pub String);

/// Points per block of work (activations of a block stay in the L2 cache).
pub(crate) const BLOCK: usize = 256;
const _: () = assert!(BLOCK.is_multiple_of(spline::LANES));
const PARALLEL_ABOVE: usize = 8192;
const CHUNK: usize = 4096;

/// The work on one block: its flat input, its slices of the outputs, the scratch memory.
type BlockFn<'a, S> = &'a (dyn Fn(&[f32], &mut [&mut [f32]], &mut S) + Sync);

/// Runs `f` on blocks of `BLOCK` points of a flat batch of `n` points, input width `w_in`, writing
/// `[n, w_out]` outputs; long batches go over rayon's workers in chunks when `split`.
/// `scratch(points)` makes the working memory for blocks of at most `points` points.
fn blocked<S>(
    input: &[f32],
    w_in: usize,
    outs: &mut [&mut [f32]],
    w_outs: &[usize],
    split: bool,
    scratch: &(dyn Fn(usize) -> S + Sync),
    f: BlockFn<'_, S>,
) {
    let n = input.len() / w_in;
    if split && n > PARALLEL_ABOVE {
        // One chunk per task: split the outputs alongside the input.
        let mut tasks: Vec<(&[f32], Vec<&mut [f32]>)> = input
            .chunks(CHUNK * w_in)
            .map(|c| (c, Vec::with_capacity(outs.len())))
            .collect();
        for (o, &w) in outs.iter_mut().zip(w_outs) {
            for (t, part) in tasks.iter_mut().zip(o.chunks_mut(CHUNK * w)) {
                t.1.push(part);
            }
        }
        tasks.into_par_iter().for_each(|(inp, mut o)| {
            blocked(inp, w_in, &mut o, w_outs, false, scratch, f);
        });
        return;
    }
    // Scratch for the largest block, padded to whole groups of lanes: a short batch does not
    // pay for zeroing a whole block's worth of activations.
    let mut s = scratch(n.min(BLOCK).next_multiple_of(spline::LANES));
    for (b, inp) in input.chunks(BLOCK * w_in).enumerate() {
        let mut parts: Vec<&mut [f32]> = outs
            .iter_mut()
            .zip(w_outs)
            .map(|(o, &w)| {
                let m = inp.len() / w_in * w;
                &mut o[b * BLOCK * w..b * BLOCK * w + m]
            })
            .collect();
        f(inp, &mut parts, &mut s);
    }
}

impl NativeFlow {
    /// `flow_sample.onnx` natively: `z` (`[n, 2]`) to `uv` (`[n, 2]`) and `log_pdf_uv` (`[n]`).
    pub(crate) fn run_sample(&self, z: &[f32], split: bool) -> (Vec<f32>, Vec<f32>) {
        self.run(z, split, true)
    }

    /// `flow_pdf.onnx` natively: `uv` (`[n, 2]`) to `log_pdf_uv` (`[n]`) and `z` (`[n, 2]`).
    pub(crate) fn run_pdf(&self, uv: &[f32], split: bool) -> (Vec<f32>, Vec<f32>) {
        let (z, lp) = self.run(uv, split, false);
        (lp, z)
    }

    fn run(&self, input: &[f32], split: bool, sampling: bool) -> (Vec<f32>, Vec<f32>) {
        let n = input.len() / 2;
        let mut xy = vec![0.0f32; 2 * n];
        let mut lp = vec![0.0f32; n];
        {
            let mut outs: [&mut [f32]; 2] = [&mut xy, &mut lp];
            blocked(
                input,
                2,
                &mut outs,
                &[2, 1],
                split,
                &|points| (self.scratch(points), [Vec::new(), Vec::new()], Vec::new()),
                &|inp, outs, (s, coords, lp_pad)| {
                    // The block padded to whole groups of lanes (padding points at 0.5).
                    let m = inp.len() / 2;
                    let padded = m.next_multiple_of(spline::LANES);
                    for (k, c) in coords.iter_mut().enumerate() {
                        c.clear();
                        c.extend(inp.chunks_exact(2).map(|p| p[k]));
                        c.resize(padded, 0.5);
                    }
                    lp_pad.resize(padded, 0.0);
                    if sampling {
                        self.sample(coords, lp_pad, s);
                    } else {
                        self.log_prob(coords, lp_pad, s);
                    }
                    let (a, b) = outs.split_at_mut(1);
                    b[0][..m].copy_from_slice(&lp_pad[..m]);
                    for (i, o) in a[0].chunks_exact_mut(2).enumerate() {
                        o[0] = coords[0][i];
                        o[1] = coords[1][i];
                    }
                },
            );
        }
        (xy, lp)
    }
}

impl NativeSiren {
    /// `radiance.onnx` natively: `uv` (`[n, 2]`) to `rgb` (`[n, 3]`).
    pub(crate) fn run(&self, uv: &[f32], split: bool) -> Vec<f32> {
        let n = uv.len() / 2;
        let mut rgb = vec![0.0f32; 3 * n];
        {
            let mut outs: [&mut [f32]; 1] = [&mut rgb];
            blocked(
                uv,
                2,
                &mut outs,
                &[3],
                split,
                &|points| self.scratch(points),
                &|inp, outs, s| self.eval(inp, outs[0], s),
            );
        }
        rgb
    }
}
