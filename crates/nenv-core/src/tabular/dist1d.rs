//! Piecewise-constant 1D distributions: the building block of the `pc` sampler (its marginal over
//! rows and its conditional per row), in the spirit of pbrt-v4's `PiecewiseConstant1D`.
//!
//! A distribution of `n` cells on `[0, 1]` is its normalized CDF, `n + 1` values in f64 from 0 to 1.
//! The CDFs stay in f64 (the rest of the samplers computes in f32): in f32 a cell whose probability
//! is below about 2^-24 of its row would get an empty CDF step, so `sample` would never reach it
//! while `pdf` says it can (a bias that grows with the map's dynamic range).
//!
//! A zero or non-finite total is handled where it arises, here: the CDF is then uniform, so the
//! distribution stays usable (the 2D samplers never pick such a row: its marginal weight is 0).

/// One distribution over `n` cells.
#[derive(Clone, Debug, PartialEq)]
pub struct PiecewiseConstant1D {
    cdf: Vec<f64>,
    last: u32,
    integral: f64,
}

impl PiecewiseConstant1D {
    /// The distribution proportional to `weights` (non-negative; at least one cell).
    pub fn new(weights: &[f64]) -> Self {
        let mut cdf = Vec::with_capacity(weights.len() + 1);
        let (integral, last) = push_cdf(weights, &mut cdf);
        PiecewiseConstant1D {
            cdf,
            last,
            integral,
        }
    }

    /// Number of cells.
    pub fn len(&self) -> usize {
        self.cdf.len() - 1
    }

    /// True for a distribution of no cells.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Sum of the weights (0 when they were all zero or not finite).
    pub fn integral(&self) -> f64 {
        self.integral
    }

    /// The normalized CDF, `len() + 1` values.
    pub fn cdf(&self) -> &[f64] {
        &self.cdf
    }

    /// The last cell with positive probability (where `x = 1` lands).
    pub fn last_positive(&self) -> usize {
        self.last as usize
    }

    /// The cell of `x` in `[0, 1]` and the offset inside it, in `[0, 1]` (see `sample_cdf`).
    pub fn sample(&self, x: f64) -> (usize, f64) {
        sample_cdf(&self.cdf, self.last, x)
    }

    /// Density on `[0, 1]` inside `cell`: `n` times the cell's probability.
    pub fn pdf(&self, cell: usize) -> f64 {
        (self.cdf[cell + 1] - self.cdf[cell]) * self.len() as f64
    }

    /// The `x` that [`Self::sample`] maps to `(cell, t)`.
    pub fn invert(&self, cell: usize, t: f64) -> f64 {
        invert_cdf(&self.cdf, cell, t)
    }

    /// Heap memory.
    pub fn memory_bytes(&self) -> usize {
        self.cdf.capacity() * std::mem::size_of::<f64>()
    }
}

/// Appends the normalized prefix sums of `w` (`w.len() + 1` values, from 0 to 1) to `out`; a zero
/// or non-finite total gives the uniform CDF. Returns the total and the last cell of positive
/// probability.
pub(crate) fn push_cdf(w: &[f64], out: &mut Vec<f64>) -> (f64, u32) {
    let total: f64 = w.iter().sum();
    let n = w.len();
    let start = out.len();
    out.push(0.0);
    if total.is_finite() && total > 0.0 {
        let mut acc = 0.0;
        for &x in &w[..n - 1] {
            acc += x;
            out.push((acc / total).min(1.0));
        }
    } else {
        for i in 1..n {
            out.push(i as f64 / n as f64);
        }
    }
    out.push(1.0);
    let cdf = &out[start..];
    let mut last = n;
    while last > 1 && cdf[last - 1] >= cdf[last] {
        last -= 1;
    }
    let total = if total.is_finite() { total } else { 0.0 };
    (total, (last - 1) as u32)
}

/// Samples a normalized CDF of `n + 1` values at `x` in `[0, 1]`: the cell `i` with
/// `cdf[i] <= x < cdf[i + 1]` (never a cell of zero probability) and the offset of `x` inside it;
/// `x >= 1` gives the far end of `last`, the last cell of positive probability.
#[inline(always)]
pub(crate) fn sample_cdf(cdf: &[f64], last: u32, x: f64) -> (usize, f64) {
    let i = search(cdf, 0, cdf.len() - 1, x);
    finish(cdf, 0, i, last, x)
}

/// The largest `k` in `[0, n)` with `cdf[offset + k] <= x`, by a binary search whose steps depend
/// only on `n` (so a batch of searches runs in lockstep). Needs `cdf[offset] <= x`.
#[inline(always)]
pub(crate) fn search(cdf: &[f64], offset: usize, n: usize, x: f64) -> usize {
    let mut base = 0;
    let mut len = n;
    while len > 1 {
        let half = len / 2;
        if cdf[offset + base + half] <= x {
            base += half;
        }
        len -= half;
    }
    base
}

/// The cell and offset of `x` once [`search`] found cell `k` (see [`sample_cdf`]).
#[inline(always)]
pub(crate) fn finish(cdf: &[f64], offset: usize, k: usize, last: u32, x: f64) -> (usize, f64) {
    let (k, t) = finish_lane(k as u32, cdf[offset + k], cdf[offset + k + 1], last, x);
    (k as usize, t)
}

/// [`finish`] from the two CDF values around cell `k`, without a branch (for loops over a batch).
#[inline(always)]
pub(crate) fn finish_lane(k: u32, a: f64, b: f64, last: u32, x: f64) -> (u32, f64) {
    let t = ((x - a) / (b - a)).clamp(0.0, 1.0);
    if x >= 1.0 {
        (last, 1.0)
    } else {
        (k, t)
    }
}

/// The `x` that lands at offset `t` of `cell`.
#[inline]
pub(crate) fn invert_cdf(cdf: &[f64], cell: usize, t: f64) -> f64 {
    cdf[cell] + t * (cdf[cell + 1] - cdf[cell])
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sample_pdf_and_invert_agree() {
        let d = PiecewiseConstant1D::new(&[1.0, 0.0, 3.0, 0.0]);
        assert_eq!(d.len(), 4);
        assert_eq!(d.integral(), 4.0);
        assert_eq!(d.cdf(), &[0.0, 0.25, 0.25, 1.0, 1.0]);
        assert_eq!(d.last_positive(), 2);
        assert_eq!(d.sample(0.0), (0, 0.0));
        assert_eq!(d.sample(0.125), (0, 0.5));
        // A knot between a cell and an empty one goes to the next cell of positive probability.
        assert_eq!(d.sample(0.25), (2, 0.0));
        assert_eq!(d.sample(1.0), (2, 1.0));
        assert_eq!((d.pdf(0), d.pdf(1), d.pdf(2)), (1.0, 0.0, 3.0));
        for x in [0.0, 0.1, 0.3, 0.6, 0.999] {
            let (c, t) = d.sample(x);
            assert!((d.invert(c, t) - x).abs() < 1e-15, "{x}");
        }
    }

    #[test]
    fn zero_integral_is_uniform() {
        for w in [vec![0.0; 3], vec![f64::NAN, 1.0, 1.0]] {
            let d = PiecewiseConstant1D::new(&w);
            assert_eq!(d.integral(), 0.0);
            let c = d.cdf();
            assert!((c[1] - 1.0 / 3.0).abs() < 1e-15 && (c[2] - 2.0 / 3.0).abs() < 1e-15);
            assert_eq!(d.sample(1.0), (2, 1.0));
        }
        let one = PiecewiseConstant1D::new(&[5.0]);
        assert_eq!((one.sample(0.3), one.last_positive()), ((0, 0.3), 0));
    }

    #[test]
    fn the_lockstep_search_is_a_binary_search() {
        let w: Vec<f64> = (0..37).map(|i| ((i * 7) % 5) as f64).collect();
        let d = PiecewiseConstant1D::new(&w);
        for k in 0..=1000 {
            let x = k as f64 / 1000.0;
            let want = d.cdf().partition_point(|&c| c <= x);
            if want <= d.len() {
                assert_eq!(d.sample(x).0, want - 1, "{x}");
            }
        }
    }
}
