//! `nenv train MAP --config NAME --out DIR [--res WxH]`: one map in, one NEnv model folder out.
//!
//! 1. Runs `nenv prepare` into `DIR/.prepared` (the trainer never decodes HDR files itself).
//! 2. Runs the PyTorch trainer, `python -m nenv_train`, with the repository's `.venv` Python and
//!    `PYTHONPATH=<repo>/train_py` (override the interpreter with `--python` or `NENV_PYTHON`).
//! 3. Checks the exported folder from Rust: loads it with `NeuralModel::load` (manifest, files,
//!    graph interfaces) and reproduces every golden vector in ONNX Runtime within the tolerance
//!    the manifest states.
//!
//! The prepared data is removed afterwards unless `--keep-prepared` is given.

use std::path::{Path, PathBuf};
use std::process::Command;

use anyhow::{bail, Context, Result};
use nenv_core::neural::NeuralModel;

use super::Resolution;

/// The configs of `train_py/nenv_train/configs.py`.
const CONFIGS: [&str; 4] = ["tiny", "fast", "paper", "xl"];

#[derive(clap::Args)]
pub struct Args {
    /// An environment map (.hdr or .exr).
    pub map: PathBuf,
    /// Training configuration: tiny, fast, paper or xl (see docs/training.md).
    #[arg(long, default_value = "fast")]
    pub config: String,
    /// Model folder to write.
    #[arg(long)]
    pub out: PathBuf,
    /// Training resolution `WxH` (default: 128x64 for tiny, 256x128 for fast, 1024x512 otherwise).
    #[arg(long)]
    pub res: Option<Resolution>,
    /// Override a trainer setting, `section.key=value` (repeatable; see docs/training.md).
    #[arg(long = "set", value_name = "SECTION.KEY=VALUE")]
    pub set: Vec<String>,
    /// Python interpreter with torch (default: $NENV_PYTHON, else <repo>/.venv/bin/python).
    #[arg(long)]
    pub python: Option<PathBuf>,
    /// CPU threads for torch (1 is fastest on a busy 2-core machine).
    #[arg(long, default_value_t = 1)]
    pub threads: usize,
    /// Keep the prepared training data in DIR/.prepared.
    #[arg(long)]
    pub keep_prepared: bool,
    /// Replace NaN, infinite and negative values by 0 (with a warning) instead of failing.
    #[arg(long)]
    pub replace_invalid: bool,
    /// No progress bars.
    #[arg(long)]
    pub quiet: bool,
}

fn default_res(config: &str) -> Resolution {
    match config {
        "tiny" => Resolution(128, 64),
        "fast" => Resolution(256, 128),
        _ => Resolution(1024, 512),
    }
}

fn repo_root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

fn python(explicit: Option<&Path>) -> Result<PathBuf> {
    if let Some(p) = explicit {
        return Ok(p.to_path_buf());
    }
    if let Some(p) = std::env::var_os("NENV_PYTHON") {
        return Ok(PathBuf::from(p));
    }
    let p = repo_root().join(".venv/bin/python");
    if !p.exists() {
        bail!(
            "{}: not found; run `scripts/setup.sh dev` or pass --python",
            p.display()
        );
    }
    Ok(p)
}

pub fn run(args: Args) -> Result<()> {
    if !CONFIGS.contains(&args.config.as_str()) {
        bail!(
            "unknown config `{}` (choose one of {})",
            args.config,
            CONFIGS.join(", ")
        );
    }
    let py = python(args.python.as_deref())?;
    let res = args.res.unwrap_or_else(|| default_res(&args.config));
    let prepared = args.out.join(".prepared");
    super::prepare::run(super::prepare::Args {
        map: args.map.clone(),
        res,
        out: prepared.clone(),
        replace_invalid: args.replace_invalid,
    })?;

    let mut cmd = Command::new(&py);
    cmd.arg("-m")
        .arg("nenv_train")
        .arg("--prepared")
        .arg(&prepared)
        .arg("--config")
        .arg(&args.config)
        .arg("--out")
        .arg(&args.out)
        .arg("--threads")
        .arg(args.threads.to_string());
    for s in &args.set {
        cmd.arg("--set").arg(s);
    }
    if args.quiet {
        cmd.arg("--quiet");
    }
    let train_py = repo_root().join("train_py");
    let pythonpath = match std::env::var_os("PYTHONPATH") {
        Some(old) if !old.is_empty() => {
            let mut v = train_py.into_os_string();
            v.push(":");
            v.push(old);
            v
        }
        _ => train_py.into_os_string(),
    };
    cmd.env("PYTHONPATH", pythonpath);
    let status = cmd
        .status()
        .with_context(|| format!("{}: cannot run the trainer", py.display()))?;
    if !args.keep_prepared {
        let _ = std::fs::remove_dir_all(&prepared);
    }
    if !status.success() {
        bail!(
            "{}: the trainer failed ({status}); its message is above",
            args.out.display()
        );
    }
    let report = check_model(&args.out)?;
    println!("{report}");
    Ok(())
}

/// The tolerance of one output: `|got - want| <= abs + rel * |want|`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Tolerance {
    pub abs: f32,
    pub rel: f32,
}

/// Tolerances the trainer wrote (`golden_tolerance` in nenv.json), or defaults a little looser
/// than the trainer's own check.
fn tolerance(raw: &serde_json::Value, key: &str, default: Tolerance) -> Tolerance {
    let t = &raw["golden_tolerance"][key];
    match (t["abs"].as_f64(), t["rel"].as_f64()) {
        (Some(a), Some(r)) => Tolerance {
            abs: a as f32,
            rel: r as f32,
        },
        _ => default,
    }
}

fn worst(got: &[f32], want: &[f32], tol: Tolerance) -> Option<(usize, f32)> {
    let mut bad: Option<(usize, f32)> = None;
    for (i, (&g, &w)) in got.iter().zip(want).enumerate() {
        let err = (g - w).abs();
        if !g.is_finite() || err > tol.abs + tol.rel * w.abs() {
            let e = if g.is_finite() { err } else { f32::INFINITY };
            if bad.is_none_or(|(_, b)| e > b) {
                bad = Some((i, e));
            }
        }
    }
    bad
}

/// Loads a model folder and reproduces its golden vectors; returns a one-line summary.
pub fn check_model(dir: &Path) -> Result<String> {
    let model = NeuralModel::load(dir)?;
    let manifest_path = dir.join("nenv.json");
    let text = std::fs::read_to_string(&manifest_path)
        .with_context(|| manifest_path.display().to_string())?;
    let raw: serde_json::Value = serde_json::from_str(&text)
        .with_context(|| format!("{}: not valid JSON", manifest_path.display()))?;
    let m = model.manifest();
    let lp_tol = tolerance(
        &raw,
        "log_pdf_uv",
        Tolerance {
            abs: 1e-4,
            rel: 1e-5,
        },
    );
    let uv_tol = tolerance(
        &raw,
        "uv",
        Tolerance {
            abs: 1e-5,
            rel: 0.0,
        },
    );
    let rgb_tol = tolerance(
        &raw,
        "rgb",
        Tolerance {
            abs: 1e-5,
            rel: 1e-4,
        },
    );
    let fail = |what: &str, (i, e): (usize, f32)| -> anyhow::Error {
        anyhow::anyhow!(
            "{}: golden {what} not reproduced by ONNX Runtime (entry {i}, error {e:.3e})",
            manifest_path.display()
        )
    };
    let mut checked = 0;
    let (Some(gs), Some(gp), Some(gr)) = (
        &m.golden.flow_sample,
        &m.golden.flow_pdf,
        &m.golden.radiance,
    ) else {
        bail!("{}: golden vectors missing", manifest_path.display());
    };
    let (uv, lp) = model.flow_sample(&gs.z)?;
    let flat = |v: &[[f32; 2]]| v.iter().flatten().copied().collect::<Vec<f32>>();
    if let Some(b) = worst(&flat(&uv), &flat(&gs.uv), uv_tol) {
        return Err(fail("flow_sample uv", b));
    }
    if let Some(b) = worst(&lp, &gs.log_pdf_uv, lp_tol) {
        return Err(fail("flow_sample log_pdf_uv", b));
    }
    checked += gs.z.len();
    let lp = model.flow_pdf(&gp.uv)?;
    if let Some(b) = worst(&lp, &gp.log_pdf_uv, lp_tol) {
        return Err(fail("flow_pdf log_pdf_uv", b));
    }
    checked += gp.uv.len();
    let rgb = model.radiance(&gr.uv)?;
    let f3 = |v: &[[f32; 3]]| v.iter().flatten().copied().collect::<Vec<f32>>();
    if let Some(b) = worst(&f3(&rgb), &f3(&gr.rgb), rgb_tol) {
        return Err(fail("radiance rgb", b));
    }
    checked += gr.uv.len();
    let metric = |k: &str| m.metrics[k].as_f64().unwrap_or(f64::NAN);
    let wall = |k: &str| m.training[k]["wall_s"].as_f64().unwrap_or(f64::NAN);
    Ok(format!(
        "model {}: {checked} golden vectors reproduced; flow {:.0} s, radiance {:.0} s; \
         KL(F||I) {:.4}, chi2 {:.4}, PSNR {:.2} dB",
        dir.display(),
        wall("flow"),
        wall("radiance"),
        metric("kl"),
        metric("chi2"),
        metric("psnr_db"),
    ))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn worst_finds_the_largest_violation_and_non_finite_values() {
        let tol = Tolerance {
            abs: 1e-3,
            rel: 0.0,
        };
        assert_eq!(worst(&[1.0, 2.0], &[1.0, 2.0005], tol), None);
        assert_eq!(
            worst(&[1.0, 2.1, 3.5], &[1.0, 2.0, 3.0], tol).map(|b| b.0),
            Some(2)
        );
        assert_eq!(worst(&[f32::NAN], &[0.0], tol).map(|b| b.0), Some(0));
    }

    #[test]
    fn tolerance_comes_from_the_manifest_or_defaults() {
        let d = Tolerance { abs: 1.0, rel: 2.0 };
        let v = serde_json::json!({"golden_tolerance": {"uv": {"abs": 0.5, "rel": 0.25}}});
        assert_eq!(
            tolerance(&v, "uv", d),
            Tolerance {
                abs: 0.5,
                rel: 0.25
            }
        );
        assert_eq!(tolerance(&v, "rgb", d), d);
    }

    #[test]
    fn shipped_tiny_model_passes_the_check() {
        let dir = repo_root().join("assets/models/noon_grass_1k-tiny");
        let report = check_model(&dir).expect("shipped model reproduces its golden vectors");
        assert!(report.contains("golden vectors reproduced"), "{report}");
    }
}
