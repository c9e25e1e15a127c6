//! Golden vectors: the manifest's input/output pairs, reproduced by the loaded graphs.

use super::engine::Engine;
use super::manifest::{Manifest, Tolerance};
use crate::Result;

/// How one output of one graph compares with the manifest's golden values.
#[derive(Clone, Debug, PartialEq)]
pub struct GoldenCheck {
    /// `flow_sample.uv`, `flow_sample.log_pdf_uv`, `flow_pdf.log_pdf_uv` or `radiance.rgb`.
    pub output: String,
    /// Numbers compared; 0 when the manifest has no golden vectors for the output, which is a
    /// failed check (a model that cannot be checked is not trusted).
    pub values: usize,
    /// Largest `|got - golden|`.
    pub max_abs_diff: f64,
    /// The tolerance the value was checked with.
    pub tolerance: Tolerance,
    /// Numbers outside the tolerance (or not finite).
    pub failures: usize,
    /// The engine that computed the values.
    pub engine: Engine,
}

impl GoldenCheck {
    fn new(
        output: &str,
        engine: Engine,
        tol: Tolerance,
        got: &[f32],
        want: &[f32],
        slack: Option<&[f32]>,
    ) -> Self {
        let mut c = GoldenCheck {
            output: output.to_string(),
            values: want.len(),
            max_abs_diff: 0.0,
            tolerance: tol,
            failures: 0,
            engine,
        };
        for (i, (&g, &w)) in got.iter().zip(want).enumerate() {
            let d = (g as f64 - w as f64).abs();
            c.max_abs_diff = if d.is_nan() {
                f64::INFINITY
            } else {
                c.max_abs_diff.max(d)
            };
            let slack = slack.and_then(|s| s.get(i)).copied().unwrap_or(0.0);
            if !tol.accepts_with_slack(g, w, slack) {
                c.failures += 1;
            }
        }
        c.failures += want.len().saturating_sub(got.len());
        c
    }

    /// The check of an output the manifest has no golden vectors for: it fails.
    fn missing(output: &str, engine: Engine, tol: Tolerance) -> Self {
        GoldenCheck {
            output: output.to_string(),
            values: 0,
            max_abs_diff: 0.0,
            tolerance: tol,
            failures: 0,
            engine,
        }
    }

    /// Whether the manifest had no golden vectors for this output.
    pub fn is_missing(&self) -> bool {
        self.values == 0
    }

    /// True when every checked value was within its tolerance.
    pub fn passes(&self) -> bool {
        self.failures == 0 && !self.is_missing()
    }

    /// One line: what failed, how many values, by how much, on which engine.
    pub fn describe(&self) -> String {
        if self.is_missing() {
            let graph = self.output.split('.').next().unwrap_or(&self.output);
            return format!(
                "golden {}: the manifest has no golden vectors for it (golden.{graph} is missing \
                 or empty), so the graph on {} is unchecked",
                self.output,
                self.engine.describe()
            );
        }
        format!(
            "golden {} not reproduced by {} ({} of {} values outside |diff| <= {:e} + {:e} |golden| \
             + slack, largest |diff| {:.3e})",
            self.output,
            self.engine.describe(),
            self.failures,
            self.values,
            self.tolerance.abs,
            self.tolerance.rel,
            self.max_abs_diff
        )
    }
}

fn flat<const N: usize>(v: &Option<Vec<[f32; N]>>) -> Option<&[f32]> {
    v.as_ref().map(|v| v.as_flattened())
}

/// The checks of `flow_sample` (`uv`, `log_pdf_uv`), `run` mapping flat `z` to `(uv, log_pdf)`.
pub(crate) fn check_flow_sample(
    m: &Manifest,
    engine: Engine,
    run: impl FnOnce(&[f32]) -> Result<(Vec<f32>, Vec<f32>)>,
) -> Result<Vec<GoldenCheck>> {
    let Some(g) = m.golden.flow_sample.as_ref().filter(|g| !g.z.is_empty()) else {
        return Ok(vec![
            GoldenCheck::missing("flow_sample.uv", engine, m.tolerance("uv")),
            GoldenCheck::missing("flow_sample.log_pdf_uv", engine, m.tolerance("log_pdf_uv")),
        ]);
    };
    let (uv, lp) = run(g.z.as_flattened())?;
    Ok(vec![
        GoldenCheck::new(
            "flow_sample.uv",
            engine,
            m.tolerance("uv"),
            &uv,
            g.uv.as_flattened(),
            flat(&g.uv_slack),
        ),
        GoldenCheck::new(
            "flow_sample.log_pdf_uv",
            engine,
            m.tolerance("log_pdf_uv"),
            &lp,
            &g.log_pdf_uv,
            g.log_pdf_uv_slack.as_deref(),
        ),
    ])
}

/// The checks of `flow_pdf` (`log_pdf_uv`, and `z` where both the manifest and the engine have
/// it), `run` mapping flat `uv` to `(log_pdf, z)` (`z` empty when the graph has none).
pub(crate) fn check_flow_pdf(
    m: &Manifest,
    engine: Engine,
    run: impl FnOnce(&[f32]) -> Result<(Vec<f32>, Vec<f32>)>,
) -> Result<Vec<GoldenCheck>> {
    let Some(g) = m.golden.flow_pdf.as_ref().filter(|g| !g.uv.is_empty()) else {
        return Ok(vec![GoldenCheck::missing(
            "flow_pdf.log_pdf_uv",
            engine,
            m.tolerance("log_pdf_uv"),
        )]);
    };
    let (lp, z) = run(g.uv.as_flattened())?;
    let mut out = vec![GoldenCheck::new(
        "flow_pdf.log_pdf_uv",
        engine,
        m.tolerance("log_pdf_uv"),
        &lp,
        &g.log_pdf_uv,
        g.log_pdf_uv_slack.as_deref(),
    )];
    if let (Some(want), false) = (&g.z, z.is_empty()) {
        out.push(GoldenCheck::new(
            "flow_pdf.z",
            engine,
            m.tolerance("z"),
            &z,
            want.as_flattened(),
            flat(&g.z_slack),
        ));
    }
    Ok(out)
}

/// The checks of `radiance` (`rgb`), `run` mapping flat `uv` to flat `rgb`.
pub(crate) fn check_radiance(
    m: &Manifest,
    engine: Engine,
    run: impl FnOnce(&[f32]) -> Result<Vec<f32>>,
) -> Result<Vec<GoldenCheck>> {
    let Some(g) = m.golden.radiance.as_ref().filter(|g| !g.uv.is_empty()) else {
        return Ok(vec![GoldenCheck::missing(
            "radiance.rgb",
            engine,
            m.tolerance("rgb"),
        )]);
    };
    let rgb = run(g.uv.as_flattened())?;
    Ok(vec![GoldenCheck::new(
        "radiance.rgb",
        engine,
        m.tolerance("rgb"),
        &rgb,
        g.rgb.as_flattened(),
        flat(&g.rgb_slack),
    )])
}
