//! The flow's coarse warp (`flow.warp` in `nenv.json`, docs/FORMATS.md): a piecewise-constant
//! table of the map at a few cells (`W x H`, e.g. 32 x 16) whose inverse-CDF warp the flow is
//! composed with, so that the flow learns the map *relative to the table* instead of the map itself.
//!
//! The table's cells (row-major, row 0 at `v in [0, 1/H)`) hold probabilities `P[r][c] > 0` summing
//! to 1. Its warp `x = T(uv)` is the classic two-step inverse CDF read forwards: `x_v` is the
//! marginal CDF of the rows at `v`, `x_u` the conditional CDF of row `r = floor(v H)` at `u`, both
//! linear inside a cell. Its Jacobian determinant is the table's density `d(uv) = P[r][c] W H`.
//! The flow's part of the sampler is then
//!
//! ```text
//! q(uv) = f(T(uv)) d(uv)
//! ```
//!
//! with `f` the density of the flow graphs: a sample runs the flow to `x` and takes `uv = T^-1(x)`;
//! a density query takes `x = T(uv)` and runs the flow's density there. `q` integrates to 1
//! whatever the flow learned (a change of variables of a distribution on the unit square), and an
//! untrained flow (the identity) is the table itself. A map's sharp, large-scale structure (a
//! horizon, a bright sky above dark ground) is the table's, which the flow's 64-bin splines smear
//! when they must learn it themselves (docs/training.md). The warp keeps `u = 0` and `u = 1` on
//! `x_u = 0` and `x_u = 1`, so the flow's circular `u` still meets itself at the seam.

use super::texels::{read_grid, read_numbers};
use crate::tabular::PiecewiseConstant1D;
use crate::{NenvError, Result};
use std::path::Path;

/// The warp of a model's flow (see the module notes): the rows' distribution and each row's
/// distribution over its cells, `pc`'s 1D tables.
#[derive(Clone, Debug, PartialEq)]
pub struct CoarseWarp {
    w: usize,
    h: usize,
    rows: PiecewiseConstant1D,
    /// One per row.
    cells: Vec<PiecewiseConstant1D>,
}

/// The largest cell count a manifest's warp may have (per side).
const MAX_CELLS: u64 = 4096;

impl CoarseWarp {
    /// The warp of a manifest's `flow` section (`None` when it has none). Errors name `path`
    /// (the manifest) and what is wrong.
    pub fn from_flow_config(flow: &serde_json::Value, path: &Path) -> Result<Option<CoarseWarp>> {
        let Some(t) = flow.get("warp").filter(|t| !t.is_null()) else {
            return Ok(None);
        };
        let bad = |why: String| NenvError::format(path, format!("flow.warp: {why}"));
        let (w, h) = read_grid(t, MAX_CELLS).ok_or_else(|| {
            bad(format!(
                "`grid` is not [W, H] with 1 <= W, H <= {MAX_CELLS}"
            ))
        })?;
        let prob = read_numbers(t, "prob", |p| p > 0.0).map_err(|e| {
            bad(e.unwrap_or_else(|| "`prob` holds a value that is not a finite number > 0".into()))
        })?;
        if prob.len() as u64 != w * h {
            return Err(bad(format!(
                "`prob` has {} values, the {w}x{h} grid {}",
                prob.len(),
                w * h
            )));
        }
        let sum: f64 = prob.iter().sum();
        if (sum - 1.0).abs() > 1e-6 {
            return Err(bad(format!("`prob` sums to {sum:?}, not 1")));
        }
        Ok(Some(CoarseWarp::new(w as usize, h as usize, &prob)))
    }

    /// The warp of `W x H` positive cell probabilities (row-major; normalized here).
    pub fn new(w: usize, h: usize, prob: &[f64]) -> CoarseWarp {
        assert!(w > 0 && h > 0 && prob.len() == w * h);
        let row_sums: Vec<f64> = prob.chunks_exact(w).map(|r| r.iter().sum()).collect();
        CoarseWarp {
            w,
            h,
            rows: PiecewiseConstant1D::new(&row_sums),
            cells: prob.chunks_exact(w).map(PiecewiseConstant1D::new).collect(),
        }
    }

    /// `(W, H)` of the cells.
    pub fn grid(&self) -> (usize, usize) {
        (self.w, self.h)
    }

    fn cell(&self, u: f64, v: f64) -> (usize, usize, f64, f64) {
        let (y, x) = (
            v.clamp(0.0, 1.0) * self.h as f64,
            u.clamp(0.0, 1.0) * self.w as f64,
        );
        let r = (y as usize).min(self.h - 1);
        let c = (x as usize).min(self.w - 1);
        (r, c, y - r as f64, x - c as f64)
    }

    /// The density of cell `(r, c)` on the unit square (`P[r][c] W H`).
    fn cell_density(&self, r: usize, c: usize) -> f64 {
        self.rows.pdf(r) * self.cells[r].pdf(c)
    }

    /// The table's density on the unit square at `uv` (`P[r][c] W H`).
    pub fn density(&self, u: f64, v: f64) -> f64 {
        let (r, c, _, _) = self.cell(u, v);
        self.cell_density(r, c)
    }

    /// `(x = T(uv), d(uv))`: the point the flow sees and the table's density at `uv` (points
    /// outside the square are clamped onto it).
    pub fn forward(&self, u: f64, v: f64) -> ([f64; 2], f64) {
        let (r, c, fy, fx) = self.cell(u, v);
        let xv = self.rows.invert(r, fy);
        let xu = self.cells[r].invert(c, fx);
        (
            [xu.clamp(0.0, 1.0), xv.clamp(0.0, 1.0)],
            self.cell_density(r, c),
        )
    }

    /// `(uv = T^-1(x), d(uv))`: where a flow point lands on the square (each coordinate kept
    /// inside the cell it falls in; points outside the square are clamped onto it).
    pub fn inverse(&self, xu: f64, xv: f64) -> ([f64; 2], f64) {
        let (r, fy) = self.rows.sample(xv.clamp(0.0, 1.0));
        let (c, fx) = self.cells[r].sample(xu.clamp(0.0, 1.0));
        let u = ((c as f64 + fx) / self.w as f64).clamp(0.0, 1.0);
        let v = ((r as f64 + fy) / self.h as f64).clamp(0.0, 1.0);
        ([u, v], self.cell_density(r, c))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn warp() -> CoarseWarp {
        let (w, h) = (5, 3);
        let p: Vec<f64> = (0..w * h).map(|k| 1.0 + (k * 7 % 11) as f64).collect();
        CoarseWarp::new(w, h, &p)
    }

    #[test]
    fn inverse_undoes_forward_and_both_report_the_cells_density() {
        let t = warp();
        for i in 0..=40 {
            for j in 0..=40 {
                let (u, v) = (i as f64 / 40.0, j as f64 / 40.0);
                let (x, d) = t.forward(u, v);
                let (back, d2) = t.inverse(x[0], x[1]);
                assert!(
                    (back[0] - u).abs() < 1e-12 && (back[1] - v).abs() < 1e-12,
                    "{u} {v} -> {x:?} -> {back:?}"
                );
                assert!(
                    (d - t.density(u.min(0.999_999), v.min(0.999_999))).abs() <= 1e-12 * d
                        || u == 1.0
                        || v == 1.0
                );
                assert!(d2 > 0.0 && d > 0.0);
            }
        }
        // The corners and the seam stay where they are.
        assert_eq!(t.forward(0.0, 0.0).0, [0.0, 0.0]);
        assert_eq!(t.forward(1.0, 1.0).0, [1.0, 1.0]);
        assert_eq!(t.forward(0.0, 0.37).0[0], 0.0);
        assert_eq!(t.forward(1.0, 0.37).0[0], 1.0);
    }

    #[test]
    fn the_density_is_the_jacobian_and_integrates_to_one() {
        let t = warp();
        // Midpoint rule on a grid finer than the cells (cell edges on grid lines).
        let n = 300;
        let mut sum = 0.0;
        for i in 0..n {
            for j in 0..n {
                sum += t.density((i as f64 + 0.5) / n as f64, (j as f64 + 0.5) / n as f64);
            }
        }
        assert!(
            (sum / (n * n) as f64 - 1.0).abs() < 1e-12,
            "{}",
            sum / (n * n) as f64
        );
        // d(uv) = |dT/duv| by finite differences inside a cell.
        let (u, v, e) = (0.33, 0.55, 1e-6);
        let (x0, d) = t.forward(u, v);
        let (xu, _) = t.forward(u + e, v);
        let (xv, _) = t.forward(u, v + e);
        let jac = ((xu[0] - x0[0]) * (xv[1] - x0[1]) - (xu[1] - x0[1]) * (xv[0] - x0[0])) / (e * e);
        assert!((jac - d).abs() < 1e-6 * d, "{jac} vs {d}");
    }
}
