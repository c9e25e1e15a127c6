//! `nenv.json`, the manifest beside a model's ONNX files (format in docs/FORMATS.md).

use crate::io::read_input_text;
use crate::{NenvError, Result};
use serde::{Deserialize, Serialize};
use std::path::{Component, Path};

/// The largest `nenv.json` read (64 MiB: the golden vectors and the bright-texel tables of a
/// trained model take a few MiB at most).
pub const MAX_MANIFEST_BYTES: u64 = 64 << 20;

/// The largest ONNX file of a model read (2 GiB, the most one protobuf message can hold).
pub const MAX_GRAPH_BYTES: u64 = 2 << 30;

/// The `format` string of a model manifest.
pub const MODEL_FORMAT: &str = "nenv-model";
/// The manifest version this build reads.
pub const MODEL_FORMAT_VERSION: u32 = 1;

/// The source map a model was trained on.
#[derive(Clone, Debug, Default, Serialize, Deserialize, PartialEq)]
pub struct SourceInfo {
    /// The source map's path as the trainer saw it.
    #[serde(default)]
    pub path: String,
    /// SHA-256 of the source map file (hex).
    #[serde(default)]
    pub sha256: String,
    /// Width of the source map in pixels.
    #[serde(default)]
    pub width: u32,
    /// Height of the source map in pixels.
    #[serde(default)]
    pub height: u32,
}

/// File names of the three graphs, relative to the model folder (a name the manifest leaves out
/// gets the standard one; only the graphs of the model's [`Manifest::parts`] are read).
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
#[serde(default)]
pub struct ModelFiles {
    /// File name of the sampling graph (`z -> uv, log_pdf_uv`).
    pub flow_sample: String,
    /// File name of the density graph (`uv -> log_pdf_uv`, and `z` where exported).
    pub flow_pdf: String,
    /// File name of the radiance graph (`uv -> rgb`).
    pub radiance: String,
}

impl Default for ModelFiles {
    fn default() -> Self {
        ModelFiles {
            flow_sample: "flow_sample.onnx".into(),
            flow_pdf: "flow_pdf.onnx".into(),
            radiance: "radiance.onnx".into(),
        }
    }
}

impl ModelFiles {
    /// `(key, name)` of the three graphs.
    pub fn entries(&self) -> [(&'static str, &str); 3] {
        [
            ("flow_sample", &self.flow_sample),
            ("flow_pdf", &self.flow_pdf),
            ("radiance", &self.radiance),
        ]
    }
}

/// Whether `name` is the name of a file directly inside a folder: one normal path component, no
/// separator of either kind, no `.` or `..`, not absolute.
pub fn is_plain_file_name(name: &str) -> bool {
    let mut parts = Path::new(name).components();
    matches!(
        (parts.next(), parts.next()),
        (Some(Component::Normal(_)), None)
    ) && !name.contains(['/', '\\', '\0'])
}

/// What a model folder holds: the flow (sampling and density: `flow_sample`, `flow_pdf`), the
/// radiance (the SIREN), or both (`nenv train --parts`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Part {
    /// The flow: sampling and density.
    Flow,
    /// The radiance network.
    Radiance,
}

fn both_parts() -> Vec<Part> {
    vec![Part::Flow, Part::Radiance]
}

/// Golden vectors of `flow_sample.onnx`. A `*_slack` array (same shape as its output, >= 0) widens
/// the tolerance of each value (docs/FORMATS.md); absent, it counts as 0.
#[derive(Clone, Debug, Default, Serialize, Deserialize, PartialEq)]
pub struct GoldenSample {
    /// Inputs: points of the unit square.
    pub z: Vec<[f32; 2]>,
    /// Expected `uv` (model frame).
    pub uv: Vec<[f32; 2]>,
    /// Per-value widening of the `uv` tolerance.
    #[serde(default)]
    pub uv_slack: Option<Vec<[f32; 2]>>,
    /// Expected `log_pdf_uv`.
    pub log_pdf_uv: Vec<f32>,
    /// Per-value widening of the `log_pdf_uv` tolerance.
    #[serde(default)]
    pub log_pdf_uv_slack: Option<Vec<f32>>,
}

/// Golden vectors of `flow_pdf.onnx` (`z`, the flow's inverse, where the graph gives it).
#[derive(Clone, Debug, Default, Serialize, Deserialize, PartialEq)]
pub struct GoldenPdf {
    /// Inputs: points of the model's uv square.
    pub uv: Vec<[f32; 2]>,
    /// Expected `log_pdf_uv`.
    pub log_pdf_uv: Vec<f32>,
    /// Per-value widening of the `log_pdf_uv` tolerance.
    #[serde(default)]
    pub log_pdf_uv_slack: Option<Vec<f32>>,
    /// Expected inverse `z`, where the graph gives it.
    #[serde(default)]
    pub z: Option<Vec<[f32; 2]>>,
    /// Per-value widening of the `z` tolerance.
    #[serde(default)]
    pub z_slack: Option<Vec<[f32; 2]>>,
}

/// Golden vectors of `radiance.onnx`.
#[derive(Clone, Debug, Default, Serialize, Deserialize, PartialEq)]
pub struct GoldenRadiance {
    /// Inputs: points of the model's uv square.
    pub uv: Vec<[f32; 2]>,
    /// Expected linear RGB.
    pub rgb: Vec<[f32; 3]>,
    /// Per-value widening of the `rgb` tolerance.
    #[serde(default)]
    pub rgb_slack: Option<Vec<[f32; 3]>>,
}

/// Input/output pairs computed by the exporter, to be reproduced by every runtime.
#[derive(Clone, Debug, Default, Serialize, Deserialize, PartialEq)]
pub struct Golden {
    /// Vectors of `flow_sample.onnx`.
    #[serde(default)]
    pub flow_sample: Option<GoldenSample>,
    /// Vectors of `flow_pdf.onnx`.
    #[serde(default)]
    pub flow_pdf: Option<GoldenPdf>,
    /// Vectors of `radiance.onnx`.
    #[serde(default)]
    pub radiance: Option<GoldenRadiance>,
}

/// The parsed `nenv.json`. Configs, training records and metrics are kept as JSON values, since
/// only people (and `nenv info`) read them.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct Manifest {
    /// Always `nenv-model`.
    pub format: String,
    /// Version of the folder format (docs/FORMATS.md).
    pub format_version: u32,
    /// What the folder holds (absent: both parts).
    #[serde(default = "both_parts")]
    pub parts: Vec<Part>,
    /// The map the model was trained on.
    #[serde(default)]
    pub source: SourceInfo,
    /// `[width, height]` of the training data.
    #[serde(default)]
    pub training_resolution: Option<[u32; 2]>,
    /// The rotation of the model's frame as written, a fraction of a turn in `[0, 1)`; the
    /// sampler uses it in float32 ([`Manifest::u_offset_f32`]).
    pub u_offset: f64,
    /// ONNX opset of the graphs.
    #[serde(default)]
    pub opset: Option<u32>,
    /// The graph files, inside the folder.
    #[serde(default)]
    pub files: ModelFiles,
    /// The flow's configuration (couplings, bins, widths).
    #[serde(default)]
    pub flow: serde_json::Value,
    /// The radiance network's configuration.
    #[serde(default)]
    pub radiance: serde_json::Value,
    /// How the model was trained (recipe, iterations, seconds).
    #[serde(default)]
    pub training: serde_json::Value,
    /// Metrics the trainer measured (KL, PSNR).
    #[serde(default)]
    pub metrics: serde_json::Value,
    /// Golden input/output vectors every runtime must reproduce.
    #[serde(default)]
    pub golden: Golden,
    /// Per output (`uv`, `log_pdf_uv`, `rgb`): how far a runtime may be from the golden values,
    /// `|got - golden| <= abs + rel * |golden|`. The trainer writes it (its golden values come
    /// from PyTorch, which a trained spline reproduces only to ~1e-4 in float32); when absent,
    /// [`DEFAULT_GOLDEN_TOLERANCE`] applies.
    #[serde(default)]
    pub golden_tolerance: std::collections::BTreeMap<String, Tolerance>,
}

/// `|got - want| <= abs + rel * |want|`.
#[derive(Clone, Copy, Debug, Serialize, Deserialize, PartialEq)]
pub struct Tolerance {
    /// Absolute part.
    #[serde(default)]
    pub abs: f64,
    /// Relative part (times `|want|`).
    #[serde(default)]
    pub rel: f64,
}

impl Tolerance {
    /// True when `got` is within the tolerance of `want`.
    pub fn accepts(&self, got: f32, want: f32) -> bool {
        self.accepts_with_slack(got, want, 0.0)
    }

    /// `|got - want| <= abs + rel * |want| + slack` (the per-value slack of docs/FORMATS.md).
    pub fn accepts_with_slack(&self, got: f32, want: f32, slack: f32) -> bool {
        got.is_finite()
            && ((got - want).abs() as f64)
                <= self.abs + self.rel * (want.abs() as f64) + (slack.max(0.0) as f64)
    }
}

/// Golden tolerance when the manifest gives none: 1e-5 relative, 1e-5 absolute near zero.
pub const DEFAULT_GOLDEN_TOLERANCE: Tolerance = Tolerance {
    abs: 1e-5,
    rel: 1e-5,
};

impl Manifest {
    /// [`Manifest::u_offset`] in float32, the precision of the frame's arithmetic: a value just
    /// below 1 that rounds to 1 is the whole turn, the rotation 0.
    pub fn u_offset_f32(&self) -> f32 {
        let u = self.u_offset as f32;
        if u >= 1.0 {
            0.0
        } else {
            u
        }
    }

    /// Whether the folder holds `part`.
    pub fn has(&self, part: Part) -> bool {
        self.parts.contains(&part)
    }

    /// The tolerance for one output name.
    pub fn tolerance(&self, output: &str) -> Tolerance {
        self.golden_tolerance
            .get(output)
            .copied()
            .unwrap_or(DEFAULT_GOLDEN_TOLERANCE)
    }
}

impl Manifest {
    /// Reads and checks `path` (a `nenv.json`): format name and version, a `u_offset` in
    /// `[0, 1)`, golden vectors of matching lengths.
    pub fn read(path: &Path) -> Result<Manifest> {
        let text = read_input_text(path, "model manifest", MAX_MANIFEST_BYTES)?;
        // Check the format before the full structure, so an unrelated JSON file gets a clear cause.
        let value: serde_json::Value = serde_json::from_str(&text)
            .map_err(|e| NenvError::format(path, format!("not valid JSON: {e}")))?;
        match value.get("format").and_then(|f| f.as_str()) {
            Some(MODEL_FORMAT) => {}
            Some(other) => {
                return Err(NenvError::format(
                    path,
                    format!("format is `{other}`, expected `{MODEL_FORMAT}`"),
                ))
            }
            None => {
                return Err(NenvError::format(
                    path,
                    format!("no `format` field (expected `{MODEL_FORMAT}`)"),
                ))
            }
        }
        match value.get("format_version").and_then(|v| v.as_u64()) {
            Some(v) if v == MODEL_FORMAT_VERSION as u64 => {}
            Some(v) => {
                return Err(NenvError::format(
                    path,
                    format!(
                        "format_version {v} is not supported (this build reads version {MODEL_FORMAT_VERSION})"
                    ),
                ))
            }
            None => return Err(NenvError::format(path, "no integer `format_version` field")),
        }
        match value.get("u_offset") {
            Some(v) if v.is_number() => {}
            Some(v) => {
                return Err(NenvError::format(
                    path,
                    format!("u_offset is {v}, expected a number"),
                ))
            }
            None => return Err(NenvError::format(path, "no `u_offset` field")),
        }
        let m: Manifest = serde_json::from_value(value)
            .map_err(|e| NenvError::format(path, format!("bad manifest: {e}")))?;
        // The rotation is a fraction of a turn in [0, 1) (what `nenv prepare` writes). Anything
        // else is no rotation the trainer made: far outside, float32 keeps no fraction at all
        // (1e30 + u is 1e30 for every u), so it is refused rather than reduced.
        if !(0.0..1.0).contains(&m.u_offset) {
            return Err(NenvError::format(
                path,
                format!(
                    "u_offset is {:?}, outside [0, 1) (the rotation of the model's frame, a fraction of a turn)",
                    m.u_offset
                ),
            ));
        }
        let g = &m.golden;
        let bad = |what: &str| {
            Err(NenvError::format(
                path,
                format!("golden.{what}: lengths differ"),
            ))
        };
        let len_ok = |n: usize, opt: Option<usize>| opt.is_none_or(|m| m == n);
        if let Some(s) = &g.flow_sample {
            let n = s.z.len();
            if s.uv.len() != n
                || s.log_pdf_uv.len() != n
                || !len_ok(n, s.uv_slack.as_ref().map(Vec::len))
                || !len_ok(n, s.log_pdf_uv_slack.as_ref().map(Vec::len))
            {
                return bad("flow_sample");
            }
        }
        if let Some(s) = &g.flow_pdf {
            let n = s.uv.len();
            if s.log_pdf_uv.len() != n
                || !len_ok(n, s.log_pdf_uv_slack.as_ref().map(Vec::len))
                || !len_ok(n, s.z.as_ref().map(Vec::len))
                || !len_ok(n, s.z_slack.as_ref().map(Vec::len))
            {
                return bad("flow_pdf");
            }
        }
        if let Some(s) = &g.radiance {
            if s.uv.len() != s.rgb.len() || !len_ok(s.uv.len(), s.rgb_slack.as_ref().map(Vec::len))
            {
                return bad("radiance");
            }
        }
        if m.parts.is_empty() {
            return Err(NenvError::format(path, "`parts` is empty"));
        }
        // A model's files are names inside its folder: a path would open another model's graph
        // or any file of the machine.
        for (key, name) in m.files.entries() {
            if !is_plain_file_name(name) {
                return Err(NenvError::format(
                    path,
                    format!(
                        "files.{key} is {name:?}: a model's files are names inside its folder \
                         (no folder, `..` or absolute path)"
                    ),
                ));
            }
        }
        Ok(m)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn file_names_are_plain_names() {
        for ok in ["flow_pdf.onnx", "a b.onnx", "..x.onnx", "x..onnx"] {
            assert!(is_plain_file_name(ok), "{ok}");
        }
        for bad in [
            "",
            ".",
            "..",
            "../m/flow_pdf.onnx",
            "/etc/passwd",
            "sub/x.onnx",
            "x.onnx/",
            "./x.onnx",
            "a\\b.onnx",
            "nul\0.onnx",
        ] {
            assert!(!is_plain_file_name(bad), "{bad:?}");
        }
    }

    #[test]
    fn a_rotation_that_rounds_to_a_whole_turn_is_no_rotation() {
        let text = |u: &str| {
            format!(r#"{{"format": "nenv-model", "format_version": 1, "u_offset": {u}}}"#)
        };
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("nenv.json");
        std::fs::write(&p, text("0.9999999999")).unwrap();
        let m = Manifest::read(&p).unwrap();
        assert_eq!(m.u_offset, 0.9999999999);
        assert_eq!(m.u_offset_f32(), 0.0);
        std::fs::write(&p, text("0.25")).unwrap();
        assert_eq!(Manifest::read(&p).unwrap().u_offset_f32(), 0.25);
        std::fs::write(&p, text("1e30")).unwrap();
        let e = Manifest::read(&p).unwrap_err().to_string();
        assert!(e.contains("u_offset is 1e30, outside [0, 1)"), "{e}");
    }
}
