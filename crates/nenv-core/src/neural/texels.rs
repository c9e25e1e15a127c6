//! The flow's bright-texel table (`flow.texels` in `nenv.json`, docs/FORMATS.md): the excess of a
//! map's brightest texels above a clamp, kept exact beside the flow, which learned the clamped rest.
//!
//! The sampler is the mixture `p(uv) = (1 - a) q(uv) + a t(uv)`: `q` the flow's density, `t` the
//! table's (piecewise constant: `W H prob_i` on the texel of entry `i`, 0 elsewhere), `a` the
//! table's `mass`. Both parts are distributions, so `p` integrates to 1 whatever the flow learned.
//! A primary sample `(x, y)` picks the table when `x < a` (then `x / a` chooses the entry by its
//! cumulative probability, the remainder and `y` place the point inside the texel), else the flow
//! with `((x - a) / (1 - a), y)`. A model without the table (`a = 0`) is the flow alone, unchanged.

use crate::{NenvError, Result};
use std::path::Path;

/// The table of a model's flow (see the module notes).
#[derive(Clone, Debug, PartialEq)]
pub struct BrightTable {
    /// `(W, H)` of the texel grid (the map's resolution, model frame).
    grid: (u32, u32),
    /// Row-major texel indices, ascending.
    index: Vec<u64>,
    /// Each entry's probability within the table (sum 1).
    prob: Vec<f64>,
    /// Cumulative `prob`, the last value exactly 1.
    cdf: Vec<f64>,
    /// The table's share `a` of the mixture, in `(0, 1)`.
    mass: f64,
}

/// `[W, H]` of a manifest table's `grid`, each in `1..=max` (`None` when it is not that).
pub(crate) fn read_grid(t: &serde_json::Value, max: u64) -> Option<(u64, u64)> {
    t.get("grid")
        .and_then(|g| g.as_array())
        .filter(|g| g.len() == 2)
        .and_then(|g| Some((g[0].as_u64()?, g[1].as_u64()?)))
        .filter(|&(w, h)| (1..=max).contains(&w) && (1..=max).contains(&h))
}

/// The list `key` of a manifest table: finite numbers that `ok` accepts. The error is the
/// message's tail: `Some(..)` for a missing list, `None` for a bad value (the caller says which).
pub(crate) fn read_numbers(
    t: &serde_json::Value,
    key: &str,
    ok: impl Fn(f64) -> bool,
) -> std::result::Result<Vec<f64>, Option<String>> {
    t.get(key)
        .and_then(|i| i.as_array())
        .ok_or_else(|| Some(format!("no `{key}` list")))?
        .iter()
        .map(|v| v.as_f64().filter(|p| p.is_finite() && ok(*p)))
        .collect::<Option<_>>()
        .ok_or(None)
}

impl BrightTable {
    /// The table of a manifest's `flow` section (`None` when it has none or it is empty). Errors
    /// name `path` (the manifest) and what is wrong.
    pub fn from_flow_config(flow: &serde_json::Value, path: &Path) -> Result<Option<BrightTable>> {
        let Some(t) = flow.get("texels").filter(|t| !t.is_null()) else {
            return Ok(None);
        };
        let bad = |why: String| NenvError::format(path, format!("flow.texels: {why}"));
        let grid = read_grid(t, 1 << 16)
            .ok_or_else(|| bad("`grid` is not [W, H] with 1 <= W, H <= 65536".into()))?;
        let cells = grid.0 * grid.1;
        let index: Vec<u64> = t
            .get("index")
            .and_then(|i| i.as_array())
            .ok_or_else(|| bad("no `index` list".into()))?
            .iter()
            .map(|v| v.as_u64().filter(|&i| i < cells))
            .collect::<Option<_>>()
            .ok_or_else(|| {
                bad(format!(
                    "`index` holds a value that is no texel of {}x{}",
                    grid.0, grid.1
                ))
            })?;
        let prob = read_numbers(t, "prob", |p| p >= 0.0).map_err(|e| {
            bad(e.unwrap_or_else(|| "`prob` holds a value that is not a finite number >= 0".into()))
        })?;
        let mass = t
            .get("mass")
            .and_then(|m| m.as_f64())
            .ok_or_else(|| bad("no number `mass`".into()))?;
        if prob.len() != index.len() {
            return Err(bad(format!(
                "`index` has {} entries and `prob` {}",
                index.len(),
                prob.len()
            )));
        }
        if index.windows(2).any(|w| w[0] >= w[1]) {
            return Err(bad("`index` is not ascending and distinct".into()));
        }
        if index.is_empty() {
            return if mass == 0.0 {
                Ok(None)
            } else {
                Err(bad(format!("mass {mass:?} for an empty table")))
            };
        }
        if !(mass > 0.0 && mass < 1.0) {
            return Err(bad(format!("mass {mass:?} is outside (0, 1)")));
        }
        let total: f64 = prob.iter().sum();
        if (total - 1.0).abs() > 1e-6 || total.is_nan() {
            return Err(bad(format!("`prob` sums to {total:?}, not 1")));
        }
        let mut acc = 0.0;
        let mut cdf: Vec<f64> = prob
            .iter()
            .map(|p| {
                acc += p / total;
                acc
            })
            .collect();
        *cdf.last_mut().expect("not empty") = 1.0;
        Ok(Some(BrightTable {
            grid: (grid.0 as u32, grid.1 as u32),
            index,
            prob: prob.iter().map(|p| p / total).collect(),
            cdf,
            mass,
        }))
    }

    /// The table's share `a` of the mixture.
    pub fn mass(&self) -> f64 {
        self.mass
    }

    /// Number of texels in the table.
    pub fn len(&self) -> usize {
        self.index.len()
    }

    /// Whether the table has no texels (never true for a loaded table).
    pub fn is_empty(&self) -> bool {
        self.index.is_empty()
    }

    /// `t(u, v)`: the table's density on the unit square (model frame) at a point (clamped into
    /// it; NaN has density 0).
    pub fn density(&self, u: f32, v: f32) -> f64 {
        if !(u.is_finite() && v.is_finite()) {
            return 0.0;
        }
        let (w, h) = (self.grid.0 as u64, self.grid.1 as u64);
        let col = ((u.clamp(0.0, 1.0) as f64 * w as f64).floor() as u64).min(w - 1);
        let row = ((v.clamp(0.0, 1.0) as f64 * h as f64).floor() as u64).min(h - 1);
        match self.index.binary_search(&(row * w + col)) {
            Ok(i) => self.prob[i] * (w * h) as f64,
            Err(_) => 0.0,
        }
    }

    /// The point of the table's distribution for `xi` and `y` in `[0, 1]`: the entry whose
    /// cumulative probability first exceeds `xi`, at `(col + r, row + y) / (W, H)` where `r` is
    /// where `xi` falls inside the entry's share.
    pub fn sample(&self, xi: f64, y: f32) -> [f32; 2] {
        let n = self.cdf.len();
        let k = self.cdf.partition_point(|&c| c <= xi).min(n - 1);
        let lo = if k == 0 { 0.0 } else { self.cdf[k - 1] };
        let r = if self.prob[k] > 0.0 {
            ((xi - lo) / self.prob[k]).clamp(0.0, 1.0)
        } else {
            0.5
        };
        let (w, h) = (self.grid.0 as u64, self.grid.1 as u64);
        let (row, col) = (self.index[k] / w, self.index[k] % w);
        [
            ((col as f64 + r) / w as f64) as f32,
            ((row as f64 + y.clamp(0.0, 1.0) as f64) / h as f64) as f32,
        ]
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde_json::json;

    fn table(v: serde_json::Value) -> Result<Option<BrightTable>> {
        BrightTable::from_flow_config(&json!({ "texels": v }), Path::new("m/nenv.json"))
    }

    #[test]
    fn density_integrates_to_one_and_samples_land_on_the_texels() {
        let t = table(
            json!({"grid": [8, 4], "index": [3, 9, 31], "prob": [0.5, 0.25, 0.25], "mass": 0.4}),
        )
        .unwrap()
        .unwrap();
        // Midpoint rule on a grid finer than the texels.
        let n = 64;
        let mut s = 0.0;
        for i in 0..n {
            for j in 0..n {
                s += t.density((j as f32 + 0.5) / n as f32, (i as f32 + 0.5) / n as f32);
            }
        }
        assert!((s / (n * n) as f64 - 1.0).abs() < 1e-12, "{s}");
        for k in 0..1000 {
            let xi = k as f64 / 1000.0;
            let p = t.sample(xi, (k % 7) as f32 / 7.0);
            assert!(t.density(p[0], p[1]) > 0.0, "{xi} -> {p:?}");
        }
        // The cumulative split: xi < 0.5 is texel 3 (row 0, col 3), then 9 (row 1, col 1).
        let p = t.sample(0.25, 0.5);
        assert_eq!(((p[0] * 8.0) as u32, (p[1] * 4.0) as u32), (3, 0));
        assert!((p[0] - 3.5 / 8.0).abs() < 1e-6);
        let p = t.sample(0.6, 0.5);
        assert_eq!(((p[0] * 8.0) as u32, (p[1] * 4.0) as u32), (1, 1));
        let p = t.sample(1.0, 1.0);
        assert!(p[0] <= 1.0 && p[1] <= 1.0);
        assert_eq!(t.density(f32::NAN, 0.5), 0.0);
        assert_eq!(t.density(2.0, -1.0), t.density(1.0, 0.0));
    }

    #[test]
    fn bad_tables_are_refused_with_the_reason() {
        let cases = [
            (
                json!({"grid": [8, 4], "index": [3, 40], "prob": [0.5, 0.5], "mass": 0.4}),
                "no texel of 8x4",
            ),
            (
                json!({"grid": [8, 4], "index": [9, 3], "prob": [0.5, 0.5], "mass": 0.4}),
                "not ascending",
            ),
            (
                json!({"grid": [8, 4], "index": [3], "prob": [0.5, 0.5], "mass": 0.4}),
                "1 entries and `prob` 2",
            ),
            (
                json!({"grid": [8, 4], "index": [3], "prob": [1.0], "mass": 1.0}),
                "outside (0, 1)",
            ),
            (
                json!({"grid": [8, 4], "index": [3], "prob": [1.0], "mass": -0.1}),
                "outside (0, 1)",
            ),
            (
                json!({"grid": [8, 4], "index": [3, 4], "prob": [0.5, 0.6], "mass": 0.1}),
                "sums to",
            ),
            (
                json!({"grid": [8, 4], "index": [3], "prob": [-1.0], "mass": 0.1}),
                "finite number",
            ),
            (
                json!({"grid": [0, 4], "index": [], "prob": [], "mass": 0.0}),
                "grid",
            ),
            (
                json!({"grid": [8, 4], "index": [], "prob": [], "mass": 0.5}),
                "empty table",
            ),
            (json!({"grid": [8, 4], "index": [1], "prob": [1.0]}), "mass"),
        ];
        for (v, want) in cases {
            let e = table(v.clone()).unwrap_err().to_string();
            assert!(
                e.contains("m/nenv.json") && e.contains("flow.texels") && e.contains(want),
                "{v}: {e}"
            );
        }
        assert!(
            table(json!({"grid": [8, 4], "index": [], "prob": [], "mass": 0.0}))
                .unwrap()
                .is_none()
        );
        assert!(BrightTable::from_flow_config(&json!({}), Path::new("x"))
            .unwrap()
            .is_none());
    }
}
