//! The warp of `pc`: a marginal distribution over rows, then the chosen row's distribution over
//! its columns (pbrt's `PiecewiseConstant2D`). See [`crate::tabular`] for the trade-offs.

use super::dist1d::{finish_lane, invert_cdf, push_cdf, PiecewiseConstant1D};
use super::{Placed, Warp, LANES};
use glam::Vec2;

/// Rows by the marginal CDF (`u.y`, which also sets the position inside the row), then columns
/// by the row's conditional CDF (`u.x`, which sets phi). All CDFs are normalized f64 prefix sums.
#[derive(Clone, Debug)]
pub struct PcWarp {
    width: usize,
    height: usize,
    /// Over rows, by row sums.
    marginal: PiecewiseConstant1D,
    /// `H` rows of `W + 1` CDF values each, every row from 0 to 1 (uniform for a zero-weight
    /// row), one after another.
    conditional: Vec<f64>,
    /// The last column of positive probability of each row.
    last: Vec<u32>,
}

impl PcWarp {
    /// The CDF of row `row` (`W + 1` values).
    pub fn row_cdf(&self, row: usize) -> &[f64] {
        let n = self.width + 1;
        &self.conditional[row * n..(row + 1) * n]
    }

    /// The distribution over rows.
    pub fn marginal(&self) -> &PiecewiseConstant1D {
        &self.marginal
    }
}

/// Samples one chunk of `n`-cell CDFs, lane `i` in the CDF at `offset[i]` (its `n + 1` values
/// must lie in `cdf`): lockstep binary searches (see [`super::dist1d::search`]), then the cell and
/// offset of each lane (see [`super::dist1d::finish`]).
#[inline(always)]
fn sample_lanes(
    cdf: &[f64],
    offset: &[u32; LANES],
    n: usize,
    last: &[u32; LANES],
    x: &[f64; LANES],
    cell: &mut [u32; LANES],
    t: &mut [f64; LANES],
) {
    assert!(offset.iter().all(|&o| o as usize + n < cdf.len()));
    let mut base = [0u32; LANES];
    let mut len = n as u32;
    while len > 1 {
        let half = len / 2;
        for i in 0..LANES {
            // SAFETY: base + half < n and offset + n < cdf.len() (asserted above).
            let c = unsafe { *cdf.get_unchecked((offset[i] + base[i] + half) as usize) };
            base[i] = if c <= x[i] { base[i] + half } else { base[i] };
        }
        len -= half;
    }
    for i in 0..LANES {
        let k = (offset[i] + base[i]) as usize;
        // SAFETY: base < n, so k + 1 <= offset + n < cdf.len().
        let (a, b) = unsafe { (*cdf.get_unchecked(k), *cdf.get_unchecked(k + 1)) };
        (cell[i], t[i]) = finish_lane(base[i], a, b, last[i], x[i]);
    }
}

impl Warp for PcWarp {
    const NAME: &'static str = "pc";
    const INVERTIBLE: bool = true;

    fn build(width: usize, height: usize, weights: &[f64]) -> Self {
        let mut conditional = Vec::with_capacity(height * (width + 1));
        let mut row_sums = Vec::with_capacity(height);
        let mut last = Vec::with_capacity(height);
        for row in weights.chunks_exact(width) {
            let (sum, l) = push_cdf(row, &mut conditional);
            row_sums.push(sum);
            last.push(l);
        }
        PcWarp {
            width,
            height,
            marginal: PiecewiseConstant1D::new(&row_sums),
            conditional,
            last,
        }
    }

    #[inline(always)]
    fn warp(&self, ux: &[f32; LANES], uy: &[f32; LANES], out: &mut Placed) {
        let (w, h) = (self.width, self.height);
        let x: [f64; LANES] = std::array::from_fn(|i| ux[i] as f64);
        let y: [f64; LANES] = std::array::from_fn(|i| uy[i] as f64);
        let last_row = [self.marginal.last_positive() as u32; LANES];
        let m = self.marginal.cdf();
        sample_lanes(m, &[0; LANES], h, &last_row, &y, &mut out.row, &mut out.ty);
        let offset: [u32; LANES] = std::array::from_fn(|i| out.row[i] * (w as u32 + 1));
        let last: [u32; LANES] = std::array::from_fn(|i| self.last[out.row[i] as usize]);
        sample_lanes(
            &self.conditional,
            &offset,
            w,
            &last,
            &x,
            &mut out.col,
            &mut out.tx,
        );
    }

    fn invert(&self, row: usize, col: usize, tx: f64, ty: f64) -> Option<Vec2> {
        let uy = self.marginal.invert(row, ty);
        let ux = invert_cdf(self.row_cdf(row), col, tx);
        Some(Vec2::new(ux as f32, uy as f32))
    }

    fn memory_bytes(&self) -> usize {
        self.marginal.memory_bytes()
            + self.conditional.capacity() * std::mem::size_of::<f64>()
            + self.last.capacity() * std::mem::size_of::<u32>()
    }
}
