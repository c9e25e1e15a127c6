//! The warp of `alias`: Walker's alias method (built with Vose's algorithm) over rows, then over
//! the columns of the chosen row. See [`crate::tabular`] for the trade-offs.
//!
//! A table of `n` slots gives each slot `i` a threshold `q` and an alias `a`: `x * n` picks slot
//! `i = floor(x * n)`; its fraction `f` keeps `i` when `f < q` and goes to `a` otherwise, and what
//! is left of `f` (rescaled to `[0, 1]`) is the offset inside the cell. Pixel `j` is reached from
//! its own slot with probability `q_j / n` and from each slot aliased to it with `(1 - q_i) / n`,
//! which Vose's construction makes its weight. Two tables (rows, then columns) instead of one over
//! all pixels keep the offsets as fine as those of `pc`: the offset inside the pixel carries what
//! the cell choice left of each coordinate's bits.
//!
//! Zero-weight cells get `q = 0` and are never chosen; every alias is a cell of positive weight.

use super::{Placed, Warp, LANES};
use crate::equirect::fast;

/// One slot of an alias table (see the module documentation).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
#[repr(C)]
pub struct Slot {
    /// Probability of keeping the slot's own cell, in `[0, 1]`.
    pub q: f32,
    /// The cell chosen otherwise.
    pub alias: u32,
}

/// Alias tables over rows (by row sums) and over the columns of each row.
#[derive(Clone, Debug)]
pub struct AliasWarp {
    width: usize,
    height: usize,
    rows: Vec<Slot>,
    /// `H` tables of `W` slots, one after another.
    cols: Vec<Slot>,
}

/// Appends the alias table of `w` (non-negative) to `out` (Vose's algorithm, in f64). A zero or
/// non-finite total gives the uniform table.
pub(crate) fn push_alias(w: &[f64], out: &mut Vec<Slot>) {
    let n = w.len();
    let total: f64 = w.iter().sum();
    let start = out.len();
    if !(total.is_finite() && total > 0.0) {
        out.extend((0..n as u32).map(|i| Slot { q: 1.0, alias: i }));
        return;
    }
    let mut p: Vec<f64> = w.iter().map(|&x| x * n as f64 / total).collect();
    let (mut small, mut large): (Vec<u32>, Vec<u32>) =
        (0..n as u32).partition(|&i| p[i as usize] < 1.0);
    out.extend((0..n as u32).map(|i| Slot { q: 1.0, alias: i }));
    let slots = &mut out[start..];
    while let (Some(&s), Some(&l)) = (small.last(), large.last()) {
        small.pop();
        large.pop();
        slots[s as usize] = Slot {
            q: p[s as usize] as f32,
            alias: l,
        };
        p[l as usize] -= 1.0 - p[s as usize];
        if p[l as usize] < 1.0 {
            small.push(l);
        } else {
            large.push(l);
        }
    }
    // What is left is 1 up to rounding: keep it, except for cells of zero weight (left over only
    // by rounding), which go to the heaviest cell.
    let heaviest = (0..n).max_by(|&a, &b| w[a].total_cmp(&w[b])).unwrap_or(0) as u32;
    for i in small.into_iter().chain(large) {
        slots[i as usize] = if w[i as usize] > 0.0 {
            Slot { q: 1.0, alias: i }
        } else {
            Slot {
                q: 0.0,
                alias: heaviest,
            }
        };
    }
}

/// Samples one slot of the table at `table[offset..offset + n]` at `x` in `[0, 1]`: the cell and
/// the offset inside it.
#[inline(always)]
pub(crate) fn sample_slot(table: &[Slot], offset: usize, n: usize, x: f64) -> (u32, f64) {
    let y = x * n as f64;
    let i = fast::trunc_i32_f64(y, 0, n as i32 - 1);
    let f = y - i as f64;
    let i = i as usize;
    // SAFETY: i < n and offset + n <= table.len() (asserted by the callers' construction).
    let slot = unsafe { *table.get_unchecked(offset + i) };
    let q = slot.q as f64;
    let own = f < q || q >= 1.0;
    let t = if own { f / q } else { (f - q) / (1.0 - q) };
    let cell = if own { i as u32 } else { slot.alias };
    (cell, t.clamp(0.0, 1.0))
}

impl AliasWarp {
    /// The table over rows (`H` slots; a row's weight is the sum of its pixels' weights).
    pub fn rows(&self) -> &[Slot] {
        &self.rows
    }

    /// The tables over the columns of each row: `H` tables of `W` slots, row after row.
    pub fn cols(&self) -> &[Slot] {
        &self.cols
    }
}

impl Warp for AliasWarp {
    const NAME: &'static str = "alias";
    const INVERTIBLE: bool = false;

    fn build(width: usize, height: usize, weights: &[f64]) -> Self {
        let mut cols = Vec::with_capacity(width * height);
        let mut sums = Vec::with_capacity(height);
        for row in weights.chunks_exact(width) {
            sums.push(row.iter().sum::<f64>());
            push_alias(row, &mut cols);
        }
        let mut rows = Vec::with_capacity(height);
        push_alias(&sums, &mut rows);
        assert!(rows.len() == height && cols.len() == width * height);
        AliasWarp {
            width,
            height,
            rows,
            cols,
        }
    }

    #[inline(always)]
    fn warp(&self, ux: &[f32; LANES], uy: &[f32; LANES], out: &mut Placed) {
        let (w, h) = (self.width, self.height);
        // Rows first (their table is small), then columns (a load from a large table per lane,
        // with little between them, so that their cache misses overlap).
        for (i, &y) in uy.iter().enumerate() {
            (out.row[i], out.ty[i]) = sample_slot(&self.rows, 0, h, y as f64);
        }
        for (i, &x) in ux.iter().enumerate() {
            let offset = out.row[i] as usize * w;
            (out.col[i], out.tx[i]) = sample_slot(&self.cols, offset, w, x as f64);
        }
    }

    fn memory_bytes(&self) -> usize {
        (self.rows.capacity() + self.cols.capacity()) * std::mem::size_of::<Slot>()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The probability of each cell that a table gives: own slot plus the slots aliased to it.
    fn probabilities(t: &[Slot]) -> Vec<f64> {
        let n = t.len() as f64;
        let mut p = vec![0.0; t.len()];
        for (i, s) in t.iter().enumerate() {
            p[i] += s.q as f64 / n;
            p[s.alias as usize] += (1.0 - s.q as f64) / n;
        }
        p
    }

    #[test]
    fn tables_reproduce_their_weights() {
        for w in [
            vec![1.0, 2.0, 3.0, 4.0],
            vec![0.0, 5.0, 0.0, 0.0, 1e-9],
            vec![1.0; 7],
            vec![1e30, 1.0, 1e-30],
            vec![3.0],
        ] {
            let mut t = Vec::new();
            push_alias(&w, &mut t);
            let total: f64 = w.iter().sum();
            for (p, x) in probabilities(&t).iter().zip(&w) {
                assert!((p - x / total).abs() < 1e-7, "{w:?}: {p} vs {}", x / total);
            }
            for (s, x) in t.iter().zip(&w) {
                assert!(w[s.alias as usize] > 0.0 || s.q == 1.0, "{w:?}");
                if *x == 0.0 {
                    assert_eq!(s.q, 0.0, "{w:?}: a zero cell keeps its slot");
                }
            }
        }
    }

    #[test]
    fn slots_split_their_fraction() {
        let mut t = Vec::new();
        push_alias(&[1.0, 3.0], &mut t);
        // Slot 0 keeps half of its mass (q = 0.5) and gives the rest to cell 1.
        assert_eq!(t[0], Slot { q: 0.5, alias: 1 });
        assert_eq!(sample_slot(&t, 0, 2, 0.125), (0, 0.5));
        assert_eq!(sample_slot(&t, 0, 2, 0.375), (1, 0.5));
        assert_eq!(sample_slot(&t, 0, 2, 0.75), (1, 0.5));
        assert_eq!(sample_slot(&t, 0, 2, 1.0), (1, 1.0));
        assert_eq!(sample_slot(&t, 0, 2, 0.0), (0, 0.0));
    }
}
