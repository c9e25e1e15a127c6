//! The arithmetic of one flow evaluation, counted from the manifest's `flow` config (so the count
//! follows the model): the multiply-adds of the conditioners' dense layers, and those of the
//! spline as this evaluator computes it (its polynomials' fused multiply-adds), per point, for
//! `flow_sample` and `flow_pdf` (the two run the same layers; their splines differ a little).
//!
//! With a core's peak rate of fused multiply-adds this gives the rate a kernel at that peak would
//! reach, the yardstick of docs/benchmarks.md's "Flow arithmetic" (`nenv-bench`'s `flow_peak`).

use super::spline::{self, Direction};

/// Multiply-adds of one point through the flow, one direction.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FlowArithmetic {
    /// Couplings of the flow.
    pub couplings: usize,
    /// Multiply-adds of the dense layers (encoding, residual blocks, output), all couplings.
    pub dense: u64,
    /// Fused multiply-adds of the spline (the softmaxes' `exp`, the derivatives' softplus, the
    /// rational-quadratic map and its log-derivative), all couplings.
    pub spline: u64,
    /// Sines and cosines of the Fourier features (each an 8-term polynomial pair after one
    /// reduction), all couplings: counted here as their fused multiply-adds.
    pub encoding: u64,
}

impl FlowArithmetic {
    /// Every multiply-add of one point.
    pub fn total(&self) -> u64 {
        self.dense + self.spline + self.encoding
    }

    /// The count of the flow the manifest's `flow` config describes (see [`super`] for the keys
    /// read), in the sampling (`sample`) or density direction; `None` where a key is missing.
    pub fn of_config(cfg: &serde_json::Value, sample: bool) -> Option<FlowArithmetic> {
        let get = |k: &str| cfg.get(k).and_then(|v| v.as_u64()).map(|v| v as usize);
        let (couplings, hidden, blocks, bins) = (
            get("couplings")?,
            get("hidden")?,
            get("blocks")?,
            get("bins")?,
        );
        let fourier = match cfg.get("encoding").and_then(|v| v.as_str()) {
            Some("fourier") => get("fourier_features")?,
            _ => 0,
        };
        let circular_u = cfg
            .get("circular_u")
            .and_then(|v| v.as_bool())
            .unwrap_or(false);
        let dir = if sample {
            Direction::Inverse
        } else {
            Direction::Forward
        };
        let mut a = FlowArithmetic {
            couplings,
            dense: 0,
            spline: 0,
            encoding: 0,
        };
        for i in 0..couplings {
            let transformed = (1 + i) % 2;
            let circular = circular_u && transformed == 0;
            let periodic = circular_u && transformed == 1;
            let first = if periodic { 2 } else { 1 };
            let freqs = (first..=fourier).count();
            let n_in = first + 2 * freqs;
            let h = hidden as u64;
            a.dense += n_in as u64 * h
                + blocks as u64 * 2 * h * h
                + h * spline::n_params(bins, circular) as u64;
            a.encoding += (freqs + usize::from(periodic)) as u64 * SINCOS_FMA;
            a.spline += spline::fma_per_point(bins, dir);
        }
        Some(a)
    }
}

/// Fused multiply-adds of one `sincos_f32` (reduction 3, the two polynomials 4 + 4).
const SINCOS_FMA: u64 = 11;
