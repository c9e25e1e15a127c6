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
//!
//! Two kinds of table (`flow.warp.kind`): `"constant"` (the default), the cells' piecewise-constant
//! density, and `"bilinear"`, the bilinear interpolation of values on the cells' corners (each the
//! mean of the four cells around it, wrapped in `u`, clamped in `v`), which has no step at the
//! cells' edges for the flow to undo and is continuous across the seam. Its `x_v` is the marginal
//! CDF in `v` and `x_u` the conditional CDF in `u` at that `v`, both piecewise quadratic; `T^-1`
//! solves the two quadratics in closed form.

use super::texels::{read_grid, read_numbers};
use crate::tabular::PiecewiseConstant1D;
use crate::{NenvError, Result};
use std::path::Path;

/// The warp of a model's flow (see the module notes).
#[derive(Clone, Debug, PartialEq)]
pub struct CoarseWarp {
    w: usize,
    h: usize,
    kind: Kind,
}

#[derive(Clone, Debug, PartialEq)]
enum Kind {
    /// The rows' distribution and each row's distribution over its cells, `pc`'s 1D tables.
    Constant {
        rows: PiecewiseConstant1D,
        /// One per row.
        cells: Vec<PiecewiseConstant1D>,
    },
    Bilinear(Box<Bilinear>),
}

/// The piecewise-bilinear density of the corner values `g` (unnormalized) and its CDFs.
#[derive(Clone, Debug, PartialEq)]
struct Bilinear {
    /// Corner values `g[r][c]`, `(H + 1) x (W + 1)` row-major (row `r` at `v = r / H`).
    g: Vec<f64>,
    /// `s[r][c]`: the integral over `u in [0, c / W]` of corner row `r`'s linear interpolation.
    s: Vec<f64>,
    /// `a[r] = s[r][W]`.
    a: Vec<f64>,
    /// `mc[r]`: the integral of the density over `v in [0, r / H]`; `z = mc[H]`.
    mc: Vec<f64>,
    z: f64,
}

/// The largest cell count a manifest's warp may have (per side).
const MAX_CELLS: u64 = 4096;

/// `t in [0, 1]` with `p t + (q - p) t^2 / 2 = y` (`p, q > 0`, `y >= 0`): where the integral of
/// the line from `p` to `q` reaches `y` (the root without cancellation).
#[inline]
fn quadratic_root(p: f64, q: f64, y: f64) -> f64 {
    let disc = (p * p + 2.0 * (q - p) * y).max(0.0);
    let den = p + disc.sqrt();
    if den > 0.0 {
        (2.0 * y / den).clamp(0.0, 1.0)
    } else {
        0.0
    }
}

impl Bilinear {
    fn new(w: usize, h: usize, prob: &[f64]) -> Bilinear {
        let cell = |r: usize, c: usize| prob[r * w + c];
        let (gw, gh) = (w + 1, h + 1);
        let mut g = vec![0.0; gw * gh];
        for r in 0..gh {
            let (r0, r1) = (r.saturating_sub(1).min(h - 1), r.min(h - 1));
            for c in 0..gw {
                let (c0, c1) = ((c + w - 1) % w, c % w);
                g[r * gw + c] = (cell(r0, c0) + cell(r0, c1) + cell(r1, c0) + cell(r1, c1)) / 4.0;
            }
        }
        let mut s = vec![0.0; gw * gh];
        for r in 0..gh {
            for c in 0..w {
                let seg = (g[r * gw + c] + g[r * gw + c + 1]) / (2 * w) as f64;
                s[r * gw + c + 1] = s[r * gw + c] + seg;
            }
        }
        let a: Vec<f64> = (0..gh).map(|r| s[r * gw + w]).collect();
        let mut mc = vec![0.0; gh];
        for r in 0..h {
            mc[r + 1] = mc[r] + (a[r] + a[r + 1]) / (2 * h) as f64;
        }
        let z = mc[h];
        Bilinear { g, s, a, mc, z }
    }
}

impl CoarseWarp {
    /// The warp of a manifest's `flow` section (`None` when it has none). Errors name `path`
    /// (the manifest) and what is wrong.
    pub fn from_flow_config(flow: &serde_json::Value, path: &Path) -> Result<Option<CoarseWarp>> {
        let Some(t) = flow.get("warp").filter(|t| !t.is_null()) else {
            return Ok(None);
        };
        let bad = |why: String| NenvError::format(path, format!("flow.warp: {why}"));
        let bilinear = match t.get("kind") {
            None => false,
            Some(k) => match k.as_str() {
                Some("constant") => false,
                Some("bilinear") => true,
                _ => {
                    return Err(bad(format!(
                        "`kind` is {k}, not \"constant\" or \"bilinear\""
                    )))
                }
            },
        };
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
        let (w, h) = (w as usize, h as usize);
        Ok(Some(if bilinear {
            CoarseWarp::bilinear(w, h, &prob)
        } else {
            CoarseWarp::new(w, h, &prob)
        }))
    }

    /// The piecewise-constant warp of `W x H` positive cell probabilities (row-major;
    /// normalized here).
    pub fn new(w: usize, h: usize, prob: &[f64]) -> CoarseWarp {
        assert!(w > 0 && h > 0 && prob.len() == w * h);
        let row_sums: Vec<f64> = prob.chunks_exact(w).map(|r| r.iter().sum()).collect();
        CoarseWarp {
            w,
            h,
            kind: Kind::Constant {
                rows: PiecewiseConstant1D::new(&row_sums),
                cells: prob.chunks_exact(w).map(PiecewiseConstant1D::new).collect(),
            },
        }
    }

    /// The piecewise-bilinear warp of `W x H` positive cell probabilities (row-major; the
    /// density is normalized here): see the module notes.
    pub fn bilinear(w: usize, h: usize, prob: &[f64]) -> CoarseWarp {
        assert!(w > 0 && h > 0 && prob.len() == w * h);
        CoarseWarp {
            w,
            h,
            kind: Kind::Bilinear(Box::new(Bilinear::new(w, h, prob))),
        }
    }

    /// `(W, H)` of the cells.
    pub fn grid(&self) -> (usize, usize) {
        (self.w, self.h)
    }

    /// `"constant"` or `"bilinear"` (the manifest's `flow.warp.kind`).
    pub fn kind(&self) -> &'static str {
        match self.kind {
            Kind::Constant { .. } => "constant",
            Kind::Bilinear(_) => "bilinear",
        }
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

    /// The bilinear density at fractions `(s, t)` of cell `(r, c)`, with the corner rows
    /// interpolated at `t`: `(density, hc, hc1)`.
    fn bilinear_at(b: &Bilinear, w: usize, r: usize, c: usize, s: f64, t: f64) -> (f64, f64, f64) {
        let gw = w + 1;
        let g = &b.g;
        let hc = (1.0 - t) * g[r * gw + c] + t * g[(r + 1) * gw + c];
        let hc1 = (1.0 - t) * g[r * gw + c + 1] + t * g[(r + 1) * gw + c + 1];
        ((hc * (1.0 - s) + hc1 * s) / b.z, hc, hc1)
    }

    /// The density at fractions `(s, t)` (in `u`, in `v`) of cell `(r, c)`.
    fn density_in(&self, r: usize, c: usize, s: f64, t: f64) -> f64 {
        match &self.kind {
            Kind::Constant { rows, cells } => rows.pdf(r) * cells[r].pdf(c),
            Kind::Bilinear(b) => Self::bilinear_at(b, self.w, r, c, s, t).0,
        }
    }

    /// The table's density on the unit square at `uv`.
    pub fn density(&self, u: f64, v: f64) -> f64 {
        let (r, c, t, s) = self.cell(u, v);
        self.density_in(r, c, s, t)
    }

    /// `(x = T(uv), d(uv))`: the point the flow sees and the table's density at `uv` (points
    /// outside the square are clamped onto it; its edges stay on its edges).
    pub fn forward(&self, u: f64, v: f64) -> ([f64; 2], f64) {
        let (r, c, fy, fx) = self.cell(u, v);
        match &self.kind {
            Kind::Constant { rows, cells } => {
                let xv = rows.invert(r, fy);
                let xu = cells[r].invert(c, fx);
                (
                    [xu.clamp(0.0, 1.0), xv.clamp(0.0, 1.0)],
                    self.density_in(r, c, fx, fy),
                )
            }
            Kind::Bilinear(b) => {
                let (w, h) = (self.w, self.h);
                let (t, s) = (fy, fx);
                let (a0, a1) = (b.a[r], b.a[r + 1]);
                let m = (1.0 - t) * a0 + t * a1;
                let xv = (b.mc[r] + (a0 * t + (a1 - a0) * t * t / 2.0) / h as f64) / b.z;
                let (d, hc, hc1) = Self::bilinear_at(b, w, r, c, s, t);
                let gw = w + 1;
                let hu = (1.0 - t) * b.s[r * gw + c]
                    + t * b.s[(r + 1) * gw + c]
                    + (hc * s + (hc1 - hc) * s * s / 2.0) / w as f64;
                let edge = |q: f64, x: f64| match q {
                    q if q <= 0.0 => 0.0,
                    q if q >= 1.0 => 1.0,
                    _ => x.clamp(0.0, 1.0),
                };
                ([edge(u, hu / m), edge(v, xv)], d)
            }
        }
    }

    /// `(uv = T^-1(x), d(uv))`: where a flow point lands on the square (each coordinate kept
    /// inside the cell it falls in; points outside the square are clamped onto it).
    pub fn inverse(&self, xu: f64, xv: f64) -> ([f64; 2], f64) {
        let (xu, xv) = (xu.clamp(0.0, 1.0), xv.clamp(0.0, 1.0));
        let (w, h) = (self.w, self.h);
        let (r, fy, c, fx) = match &self.kind {
            Kind::Constant { rows, cells } => {
                let (r, fy) = rows.sample(xv);
                let (c, fx) = cells[r].sample(xu);
                (r, fy, c, fx)
            }
            Kind::Bilinear(b) => {
                let gw = w + 1;
                let target = xv * b.z;
                let r = b.mc[..h]
                    .partition_point(|&m| m <= target)
                    .saturating_sub(1);
                let (a0, a1) = (b.a[r], b.a[r + 1]);
                let t = quadratic_root(a0, a1, (target - b.mc[r]).max(0.0) * h as f64);
                // The cumulative integral in u of the corner rows interpolated at t.
                let sv = |c: usize| (1.0 - t) * b.s[r * gw + c] + t * b.s[(r + 1) * gw + c];
                let target_u = xu * ((1.0 - t) * a0 + t * a1);
                let (mut lo, mut hi) = (0usize, w - 1);
                while lo < hi {
                    let mid = (lo + hi).div_ceil(2);
                    if sv(mid) <= target_u {
                        lo = mid;
                    } else {
                        hi = mid - 1;
                    }
                }
                let c = lo;
                let (_, hc, hc1) = Self::bilinear_at(b, w, r, c, 0.0, t);
                let s = quadratic_root(hc, hc1, (target_u - sv(c)).max(0.0) * w as f64);
                (r, t, c, s)
            }
        };
        let u = ((c as f64 + fx) / w as f64).clamp(0.0, 1.0);
        let v = ((r as f64 + fy) / h as f64).clamp(0.0, 1.0);
        ([u, v], self.density_in(r, c, fx, fy))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Both kinds of warp of one small table.
    fn warps() -> [CoarseWarp; 2] {
        let (w, h) = (5, 3);
        let p: Vec<f64> = (0..w * h).map(|k| 1.0 + (k * 7 % 11) as f64).collect();
        let total: f64 = p.iter().sum();
        let p: Vec<f64> = p.iter().map(|x| x / total).collect();
        [CoarseWarp::new(w, h, &p), CoarseWarp::bilinear(w, h, &p)]
    }

    #[test]
    fn inverse_undoes_forward_and_both_report_the_density() {
        for t in warps() {
            for i in 0..=40 {
                for j in 0..=40 {
                    let (u, v) = (i as f64 / 40.0, j as f64 / 40.0);
                    let (x, d) = t.forward(u, v);
                    let (back, d2) = t.inverse(x[0], x[1]);
                    assert!(
                        (back[0] - u).abs() < 1e-12 && (back[1] - v).abs() < 1e-12,
                        "{}: {u} {v} -> {x:?} -> {back:?}",
                        t.kind()
                    );
                    assert!(
                        (d - t.density(u.min(0.999_999), v.min(0.999_999))).abs() <= 1e-12 * d
                            || u == 1.0
                            || v == 1.0
                    );
                    assert!(d2 > 0.0 && d > 0.0);
                    assert!((d - d2).abs() <= 1e-9 * d, "{}: {d} vs {d2}", t.kind());
                }
            }
            // The corners and the seam stay where they are.
            assert_eq!(t.forward(0.0, 0.0).0, [0.0, 0.0]);
            assert_eq!(t.forward(1.0, 1.0).0, [1.0, 1.0]);
            assert_eq!(t.forward(0.0, 0.37).0[0], 0.0);
            assert_eq!(t.forward(1.0, 0.37).0[0], 1.0);
        }
        // Random flow points land where forward sends them back.
        let mut x = 0.123_f64;
        for t in warps() {
            for _ in 0..2000 {
                x = (x * 997.0 + 0.618).fract();
                let y = (x * 31.0 + 0.25).fract();
                let (uv, _) = t.inverse(x, y);
                let (f, _) = t.forward(uv[0], uv[1]);
                assert!(
                    (f[0] - x).abs() < 1e-12 && (f[1] - y).abs() < 1e-12,
                    "{}: {x} {y} -> {uv:?} -> {f:?}",
                    t.kind()
                );
            }
        }
    }

    #[test]
    fn the_density_is_the_jacobian_and_integrates_to_one() {
        for t in warps() {
            // Midpoint rule on a grid finer than the cells (cell edges on grid lines): exact for
            // a constant and for a bilinear density in each cell.
            let n = 300;
            let mut sum = 0.0;
            for i in 0..n {
                for j in 0..n {
                    sum += t.density((i as f64 + 0.5) / n as f64, (j as f64 + 0.5) / n as f64);
                }
            }
            let mean = sum / (n * n) as f64;
            assert!((mean - 1.0).abs() < 1e-12, "{}: {mean}", t.kind());
            // d(uv) = |dT/duv| by central differences inside a cell.
            for (u, v) in [(0.33, 0.55), (0.01, 0.97), (0.91, 0.12)] {
                let e = 1e-6;
                let (xu0, _) = t.forward(u - e, v);
                let (xu1, _) = t.forward(u + e, v);
                let (xv0, _) = t.forward(u, v - e);
                let (xv1, _) = t.forward(u, v + e);
                let (_, d) = t.forward(u, v);
                let jac = ((xu1[0] - xu0[0]) * (xv1[1] - xv0[1])
                    - (xu1[1] - xu0[1]) * (xv1[0] - xv0[0]))
                    / (4.0 * e * e);
                assert!((jac - d).abs() < 1e-6 * d, "{}: {jac} vs {d}", t.kind());
            }
        }
    }

    /// Extremes: one cell, one row, one column, and a sun cell next to cells floored at 1e-9 of
    /// it (the trainer floors cells at 1e-6 of a uniform cell): every point maps back where it
    /// came from, every density is positive and finite, the density still integrates to 1.
    #[test]
    fn both_kinds_hold_at_the_extremes() {
        let sun: Vec<f64> = (0..64 * 32)
            .map(|k| if k == 64 * 10 + 17 { 1.0 } else { 1e-9 })
            .collect();
        let tables: [(usize, usize, Vec<f64>); 4] = [
            (1, 1, vec![1.0]),
            (1, 4, vec![0.1, 0.2, 0.3, 0.4]),
            (6, 1, vec![1.0, 1e-6, 3.0, 1e-6, 1e-6, 2.0]),
            (64, 32, sun),
        ];
        for (w, h, p) in tables {
            for t in [CoarseWarp::new(w, h, &p), CoarseWarp::bilinear(w, h, &p)] {
                // Cell edges on grid lines (the midpoint rule is exact then).
                let n = 384;
                let mut sum = 0.0;
                for i in 0..n {
                    for j in 0..n {
                        let (u, v) = ((i as f64 + 0.5) / n as f64, (j as f64 + 0.5) / n as f64);
                        let d = t.density(u, v);
                        assert!(
                            d > 0.0 && d.is_finite(),
                            "{} {w}x{h}: {d} at {u} {v}",
                            t.kind()
                        );
                        sum += d;
                    }
                }
                let mean = sum / (n * n) as f64;
                assert!((mean - 1.0).abs() < 1e-9, "{} {w}x{h}: {mean}", t.kind());
                for i in 0..=100 {
                    for j in 0..=100 {
                        let (xu, xv) = (i as f64 / 100.0, j as f64 / 100.0);
                        let (uv, d) = t.inverse(xu, xv);
                        assert!(
                            d > 0.0 && d.is_finite() && uv.iter().all(|c| (0.0..=1.0).contains(c))
                        );
                        let (x, _) = t.forward(uv[0], uv[1]);
                        // Where the density is tiny a flow point moves the square's point far,
                        // and the point back rounds to the flow point within float64 steps.
                        assert!(
                            (x[0] - xu).abs() < 1e-9 && (x[1] - xv).abs() < 1e-9,
                            "{} {w}x{h}: {xu} {xv} -> {uv:?} -> {x:?}",
                            t.kind()
                        );
                    }
                }
                // A flow that misbehaves (NaN, infinities) gets no panic: points off the square
                // are clamped onto it, and a NaN stays NaN for the caller's finiteness checks.
                for (a, b) in [(f64::NAN, 0.5), (0.5, f64::NAN)] {
                    let _ = (t.inverse(a, b), t.forward(a, b));
                }
                for (a, b) in [(f64::INFINITY, -1.0), (1.5, -0.2), (-3.0, 7.0)] {
                    let ((uv, d), (x, d2)) = (t.inverse(a, b), t.forward(a, b));
                    assert!(uv.iter().chain(&x).all(|c| (0.0..=1.0).contains(c)));
                    assert!(d > 0.0 && d2 > 0.0, "{} {w}x{h}: {a} {b}", t.kind());
                }
            }
        }
    }

    #[test]
    fn the_bilinear_density_is_continuous_across_cells_and_the_seam() {
        let [_, t] = warps();
        let e = 1e-9;
        for j in 1..30 {
            let v = j as f64 / 30.0;
            // Across every column edge, and from u = 1 back to u = 0.
            for c in 1..5 {
                let u = c as f64 / 5.0;
                let (a, b) = (t.density(u - e, v), t.density(u + e, v));
                assert!((a - b).abs() < 1e-6 * a, "{u} {v}: {a} vs {b}");
            }
            let (a, b) = (t.density(1.0 - e, v), t.density(e, v));
            assert!((a - b).abs() < 1e-6 * a, "seam at {v}: {a} vs {b}");
        }
        for r in 1..3 {
            let v = r as f64 / 3.0;
            let (a, b) = (t.density(0.4, v - e), t.density(0.4, v + e));
            assert!((a - b).abs() < 1e-6 * a, "row edge {v}: {a} vs {b}");
        }
    }
}
