//! `nenv info MODEL_DIR`: what a trained model folder holds, after loading and checking it.

use anyhow::Result;
use nenv_core::neural::{Engine, LoadOptions, NeuralModel, OrtRuntime};
use serde_json::Value;
use std::path::Path;

fn size(path: &Path) -> String {
    match std::fs::metadata(path) {
        Ok(m) if m.len() >= 1 << 20 => format!("{:.1} MiB", m.len() as f64 / (1 << 20) as f64),
        Ok(m) => format!("{:.1} KiB", m.len() as f64 / 1024.0),
        Err(_) => "?".into(),
    }
}

fn compact(v: &Value) -> String {
    match v {
        Value::Null => "-".into(),
        // Long arrays (the stored bright texels: indices and colours) as their length.
        Value::Array(a) if a.len() > 8 => format!("[{} values]", a.len()),
        Value::Object(o) => o
            .iter()
            .map(|(k, v)| format!("{k}={}", compact(v)))
            .collect::<Vec<_>>()
            .join(", "),
        Value::String(s) => s.clone(),
        other => other.to_string(),
    }
}

/// Prints the manifest summary, the files, the metrics, the engine of each graph and the
/// golden-vector check (as text, or with `json` as one JSON object). Fails, naming the file, when
/// the folder does not load, and (after printing) when a golden vector is not reproduced.
pub fn run(dir: &Path, json: bool, engine: Engine) -> Result<()> {
    let opts = LoadOptions {
        engine,
        require_golden: false,
        ..LoadOptions::default()
    };
    let model = NeuralModel::load_with(dir, &opts)?;
    let m = model.manifest();
    let golden = model.golden().to_vec();
    let engines = model.engines();
    // ONNX Runtime is loaded only when a graph runs on it.
    let lib = engines
        .contains(&Some(Engine::Ort))
        .then(|| OrtRuntime::global().map(|r| r.library().clone()))
        .transpose()?;
    let failed = || -> Result<()> {
        match golden.iter().find(|c| !c.passes()) {
            Some(c) => anyhow::bail!("{}: {}", dir.join("nenv.json").display(), c.describe()),
            None => Ok(()),
        }
    };
    if json {
        let files: serde_json::Map<String, Value> = [
            ("flow_sample", &m.files.flow_sample),
            ("flow_pdf", &m.files.flow_pdf),
            ("radiance", &m.files.radiance),
        ]
        .iter()
        .map(|(k, name)| {
            let bytes = std::fs::metadata(dir.join(name))
                .map(|x| x.len())
                .unwrap_or(0);
            (
                k.to_string(),
                serde_json::json!({"file": name, "bytes": bytes}),
            )
        })
        .collect();
        let v = serde_json::json!({
            "model": dir.display().to_string(),
            "format": m.format,
            "format_version": m.format_version,
            "opset": m.opset,
            "source": {"path": m.source.path, "sha256": m.source.sha256,
                       "width": m.source.width, "height": m.source.height},
            "training_resolution": m.training_resolution,
            "u_offset": m.u_offset,
            "files": files,
            "flow": m.flow,
            "radiance": m.radiance,
            "training": m.training,
            "metrics": m.metrics,
            "golden": golden.iter().map(|c| serde_json::json!({
                "output": c.output, "values": c.values, "max_abs_diff": c.max_abs_diff,
                "tolerance": {"abs": c.tolerance.abs, "rel": c.tolerance.rel},
                "failures": c.failures, "missing": c.is_missing(), "engine": c.engine,
            })).collect::<Vec<_>>(),
            "engines": {"flow_sample": engines[0], "flow_pdf": engines[1], "radiance": engines[2]},
            "onnx_runtime": lib.as_ref().map(|l| l.path.display().to_string()),
        });
        crate::say!("{}", serde_json::to_string_pretty(&v)?);
        return failed();
    }
    crate::say!("model folder: {}", dir.display());
    crate::say!(
        "  format: {} v{}, opset {}",
        m.format,
        m.format_version,
        m.opset.map_or("?".into(), |o| o.to_string())
    );
    let s = &m.source;
    crate::say!(
        "  source: {} ({}x{}), sha256 {}",
        s.path,
        s.width,
        s.height,
        s.sha256
    );
    if let Some([w, h]) = m.training_resolution {
        crate::say!("  training resolution: {w}x{h}");
    }
    crate::say!(
        "  u_offset: {:?} (u_model = wrap(u_world + u_offset))",
        m.u_offset
    );
    for (what, name) in [
        ("flow_sample", &m.files.flow_sample),
        ("flow_pdf", &m.files.flow_pdf),
        ("radiance", &m.files.radiance),
    ] {
        crate::say!("  file {what}: {name} ({})", size(&dir.join(name)));
    }
    crate::say!("  flow: {}", compact(&m.flow));
    crate::say!("  radiance: {}", compact(&m.radiance));
    if let Value::Object(t) = &m.training {
        for (k, v) in t {
            crate::say!("  training {k}: {}", compact(v));
        }
    }
    crate::say!("  metrics: {}", compact(&m.metrics));
    for c in &golden {
        crate::say!(
            "  golden {}: {} values, max |diff| {:.2e} (tolerance {:.0e} + {:.0e} |x|): {}",
            c.output,
            c.values,
            c.max_abs_diff,
            c.tolerance.abs,
            c.tolerance.rel,
            if c.passes() {
                "ok".to_string()
            } else if c.is_missing() {
                "missing (no golden vectors in the manifest)".to_string()
            } else {
                format!("{} outside", c.failures)
            }
        );
    }
    let name = |e: Option<Engine>| e.map_or("- (not in this model)".to_string(), |e| e.to_string());
    crate::say!(
        "  engines: flow_sample {}, flow_pdf {}, radiance {}",
        name(engines[0]),
        name(engines[1]),
        name(engines[2])
    );
    crate::say!(
        "  parts: {}",
        model
            .parts()
            .iter()
            .map(|p| format!("{p:?}").to_lowercase())
            .collect::<Vec<_>>()
            .join(", ")
    );
    match &lib {
        Some(lib) => crate::say!(
            "  onnx runtime: {} (from {})",
            lib.path.display(),
            lib.source
        ),
        None => crate::say!("  onnx runtime: not loaded (every graph runs on the native engine)"),
    }
    failed()
}
