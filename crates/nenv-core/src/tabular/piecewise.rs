//! Piecewise-constant 2D distribution: a marginal CDF over rows and a conditional CDF per row.
//! See the module documentation of [`crate::tabular`] for the trade-offs and the boundary rules.

use super::{sanitize, usable_total, PixelTable};
use crate::{EnvMap, EnvSampler, Result, UniformSphere};
use glam::{Vec2, Vec3};

/// Importance sampling of a map by rows, then columns (pbrt's `PiecewiseConstant2D`).
///
/// `u.y` picks the row through the marginal CDF and sets the position inside the row (`v`);
/// `u.x` picks the column through the chosen row's conditional CDF and sets `phi`. All CDFs are
/// normalized prefix sums in f64.
#[derive(Clone, Debug)]
pub struct PiecewiseConstant2D {
    table: Option<PixelTable>,
    /// `H + 1` entries, `marginal[0] = 0`, `marginal[H] = 1`.
    marginal: Vec<f64>,
    /// `H` rows of `W + 1` entries each, every row from 0 to 1 (uniform for a zero-weight row).
    conditional: Vec<f64>,
    width: usize,
    height: usize,
}

/// Writes the normalized prefix sums of `w` (`w.len() + 1` values) to `out`; a zero or
/// non-finite total gives the uniform CDF. Returns the total.
pub(crate) fn push_cdf(w: &[f64], out: &mut Vec<f64>) -> f64 {
    let total: f64 = w.iter().sum();
    let n = w.len();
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
    total
}

/// Samples a normalized CDF of `n + 1` entries at `x` in `[0, 1]`: the cell `i` with
/// `cdf[i] <= x < cdf[i + 1]` (never a zero-probability cell) and the offset inside it.
#[inline]
pub(crate) fn sample_cdf(cdf: &[f64], x: f64) -> (usize, f64) {
    let n = cdf.len() - 1;
    let i = cdf.partition_point(|&c| c <= x);
    if i > n {
        // x >= 1: the far end of the last cell with positive probability.
        let mut j = n;
        while j > 1 && cdf[j - 1] >= cdf[j] {
            j -= 1;
        }
        return (j - 1, 1.0);
    }
    let cell = i - 1;
    let (a, b) = (cdf[cell], cdf[i]);
    (cell, ((x - a) / (b - a)).clamp(0.0, 1.0))
}

impl PiecewiseConstant2D {
    pub fn new(map: &EnvMap) -> Self {
        let (width, height) = (map.width(), map.height());
        let weights = map.sampling_weights();
        let Some(total) = usable_total(&weights) else {
            return PiecewiseConstant2D {
                table: None,
                marginal: Vec::new(),
                conditional: Vec::new(),
                width,
                height,
            };
        };
        let mut conditional = Vec::with_capacity(height * (width + 1));
        let mut row_sums = Vec::with_capacity(height);
        for row in weights.chunks_exact(width) {
            row_sums.push(push_cdf(row, &mut conditional));
        }
        let mut marginal = Vec::with_capacity(height + 1);
        push_cdf(&row_sums, &mut marginal);
        PiecewiseConstant2D {
            table: Some(PixelTable::new(width, height, &weights, total)),
            marginal,
            conditional,
            width,
            height,
        }
    }

    /// True when the map has no energy and uniform sphere sampling is used instead.
    pub fn is_fallback(&self) -> bool {
        self.table.is_none()
    }

    /// Heap memory held by the sampler (tables only).
    pub fn memory_bytes(&self) -> usize {
        self.table.as_ref().map_or(0, PixelTable::memory_bytes)
            + (self.marginal.capacity() + self.conditional.capacity()) * std::mem::size_of::<f64>()
    }

    pub fn width(&self) -> usize {
        self.width
    }

    pub fn height(&self) -> usize {
        self.height
    }

    #[inline]
    fn row_cdf(&self, row: usize) -> &[f64] {
        let n = self.width + 1;
        &self.conditional[row * n..(row + 1) * n]
    }

    #[inline]
    fn sample_one(&self, table: &PixelTable, u: Vec2) -> (Vec3, f32) {
        let (ux, uy) = sanitize(u);
        let (row, ty) = sample_cdf(&self.marginal, uy);
        let (col, tx) = sample_cdf(self.row_cdf(row), ux);
        table.place_with_pdf(row, col, tx, ty)
    }

    #[inline]
    fn invert_one(&self, table: &PixelTable, d: Vec3) -> Option<Vec2> {
        let (row, col, tx, ty) = table.locate(d)?;
        if table.pdf_uv[row * self.width + col] == 0.0 {
            return None;
        }
        let lerp = |cdf: &[f64], i: usize, t: f64| cdf[i] + t * (cdf[i + 1] - cdf[i]);
        let uy = lerp(&self.marginal, row, ty);
        let ux = lerp(self.row_cdf(row), col, tx);
        Some(Vec2::new(ux as f32, uy as f32))
    }
}

super::impl_env_sampler!(PiecewiseConstant2D, "pc");

/// Uniform sphere sampling (the fallback of both tabular samplers).
pub(crate) fn fallback_sample(u: &[Vec2], dirs: &mut [Vec3], pdf: &mut [f32]) -> Result<()> {
    UniformSphere.sample_into(u, dirs, pdf)
}
