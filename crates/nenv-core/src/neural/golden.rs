//! Golden vectors: the manifest's input/output pairs, reproduced by the loaded graphs.

use super::manifest::Tolerance;
use super::model::NeuralModel;
use crate::Result;

/// How one output of one graph compares with the manifest's golden values.
#[derive(Clone, Debug, PartialEq)]
pub struct GoldenCheck {
    /// `flow_sample.uv`, `flow_sample.log_pdf_uv`, `flow_pdf.log_pdf_uv` or `radiance.rgb`.
    pub output: String,
    /// Numbers compared.
    pub values: usize,
    /// Largest `|got - golden|`.
    pub max_abs_diff: f64,
    pub tolerance: Tolerance,
    /// Numbers outside the tolerance (or not finite).
    pub failures: usize,
}

impl GoldenCheck {
    fn new(output: &str, tol: Tolerance, got: &[f32], want: &[f32]) -> Self {
        let mut c = GoldenCheck {
            output: output.to_string(),
            values: want.len(),
            max_abs_diff: 0.0,
            tolerance: tol,
            failures: 0,
        };
        for (&g, &w) in got.iter().zip(want) {
            let d = (g as f64 - w as f64).abs();
            c.max_abs_diff = if d.is_nan() {
                f64::INFINITY
            } else {
                c.max_abs_diff.max(d)
            };
            if !tol.accepts(g, w) {
                c.failures += 1;
            }
        }
        c.failures += want.len().saturating_sub(got.len());
        c
    }

    pub fn passes(&self) -> bool {
        self.failures == 0
    }
}

impl NeuralModel {
    /// Runs the three graphs on the manifest's golden inputs and compares with its outputs (the
    /// tolerance per output from [`Manifest::tolerance`](super::Manifest::tolerance)). Graphs without golden values are left
    /// out of the list.
    pub fn check_golden(&self) -> Result<Vec<GoldenCheck>> {
        let m = self.manifest();
        let mut out = Vec::new();
        if let Some(g) = &m.golden.flow_sample {
            let (uv, lp) = self.flow_sample(&g.z)?;
            out.push(GoldenCheck::new(
                "flow_sample.uv",
                m.tolerance("uv"),
                uv.as_flattened(),
                g.uv.as_flattened(),
            ));
            out.push(GoldenCheck::new(
                "flow_sample.log_pdf_uv",
                m.tolerance("log_pdf_uv"),
                &lp,
                &g.log_pdf_uv,
            ));
        }
        if let Some(g) = &m.golden.flow_pdf {
            let lp = self.flow_pdf(&g.uv)?;
            out.push(GoldenCheck::new(
                "flow_pdf.log_pdf_uv",
                m.tolerance("log_pdf_uv"),
                &lp,
                &g.log_pdf_uv,
            ));
        }
        if let Some(g) = &m.golden.radiance {
            let rgb = self.radiance(&g.uv)?;
            out.push(GoldenCheck::new(
                "radiance.rgb",
                m.tolerance("rgb"),
                rgb.as_flattened(),
                g.rgb.as_flattened(),
            ));
        }
        Ok(out)
    }
}
