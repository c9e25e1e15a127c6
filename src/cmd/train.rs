//! `nenv train MAP --config NAME --out DIR [--res WxH]`: one map in, one NEnv model folder out.
//!
//! 1. Runs `nenv prepare` into `DIR/.prepared` (the trainer never decodes HDR files itself).
//! 2. Runs the PyTorch trainer, `python -m nenv_train`, with the checkout's `.venv` Python and
//!    `PYTHONPATH=<checkout>/train_py` (override the interpreter with `--python` or `NENV_PYTHON`).
//!    The checkout is the one `nenv_core::project` finds (the current directory, the executable's
//!    folder, and their ancestors), not the folder the binary was compiled in.
//! 3. Checks the exported folder from Rust: loads it with `NeuralModel::load` (manifest, files,
//!    graph interfaces) and reproduces every golden vector in ONNX Runtime within the tolerance
//!    the manifest states (`NeuralModel::check_golden`).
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
    /// Python interpreter with torch (default: $NENV_PYTHON, else REPO/.venv/bin/python).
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

/// The checkout that holds the trainer, found by the project's one rule
/// (`nenv_core::project`: the current directory, the executable's folder, and their ancestors).
fn project_root() -> Result<PathBuf> {
    Ok(nenv_core::project::find(
        "train_py/nenv_train",
        "run nenv inside the nenv checkout, or a binary built there (the trainer is its train_py folder)",
    )?)
}

fn python(explicit: Option<&Path>, root: &Path) -> Result<PathBuf> {
    if let Some(p) = explicit {
        return Ok(p.to_path_buf());
    }
    if let Some(p) = std::env::var_os("NENV_PYTHON") {
        return Ok(PathBuf::from(p));
    }
    let p = root.join(".venv/bin/python");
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
    let root = project_root()?;
    let py = python(args.python.as_deref(), &root)?;
    let res = args.res.unwrap_or_else(|| default_res(&args.config));
    let prepared = args.out.join(".prepared");
    super::prepare::run(super::prepare::Args {
        map: args.map.clone(),
        res,
        out: prepared.clone(),
        replace_invalid: args.replace_invalid,
        // The scratch folder of an earlier run (--keep-prepared) is ours to replace.
        force: true,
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
    let train_py = root.join("train_py");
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

/// Loads a model folder and reproduces its golden vectors (`NeuralModel::check_golden`, with the
/// tolerances the trainer wrote); returns a one-line summary.
pub fn check_model(dir: &Path) -> Result<String> {
    let model = NeuralModel::load(dir)?;
    let manifest_path = dir.join("nenv.json");
    let checks = model.check_golden()?;
    let outputs: Vec<&str> = checks.iter().map(|c| c.output.as_str()).collect();
    for want in [
        "flow_sample.uv",
        "flow_sample.log_pdf_uv",
        "flow_pdf.log_pdf_uv",
        "radiance.rgb",
    ] {
        if !outputs.contains(&want) {
            bail!("{}: no golden vectors for {want}", manifest_path.display());
        }
    }
    if let Some(c) = checks.iter().find(|c| !c.passes()) {
        bail!(
            "{}: golden {} not reproduced by ONNX Runtime ({} of {} values off, largest difference {:.3e})",
            manifest_path.display(),
            c.output,
            c.failures,
            c.values,
            c.max_abs_diff
        );
    }
    let values: usize = checks.iter().map(|c| c.values).sum();
    let m = model.manifest();
    let metric = |k: &str| m.metrics[k].as_f64().unwrap_or(f64::NAN);
    let wall = |k: &str| m.training[k]["wall_s"].as_f64().unwrap_or(f64::NAN);
    Ok(format!(
        "model {}: {values} golden values reproduced; flow {:.0} s, radiance {:.0} s; \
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

    fn repo_root() -> PathBuf {
        PathBuf::from(env!("CARGO_MANIFEST_DIR"))
    }

    #[test]
    fn shipped_tiny_model_passes_the_check() {
        let dir = repo_root().join("assets/models/noon_grass_1k-tiny");
        let report = check_model(&dir).expect("shipped model reproduces its golden vectors");
        assert!(report.contains("golden values reproduced"), "{report}");
    }

    #[test]
    fn a_tampered_golden_vector_is_caught() {
        let src = repo_root().join("assets/models/noon_grass_1k-tiny");
        let tmp = tempfile::tempdir().unwrap();
        for f in ["flow_sample.onnx", "flow_pdf.onnx", "radiance.onnx"] {
            std::fs::copy(src.join(f), tmp.path().join(f)).unwrap();
        }
        let mut m: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(src.join("nenv.json")).unwrap()).unwrap();
        let v = m["golden"]["flow_pdf"]["log_pdf_uv"][3].as_f64().unwrap();
        m["golden"]["flow_pdf"]["log_pdf_uv"][3] = serde_json::json!(v + 0.01);
        std::fs::write(tmp.path().join("nenv.json"), m.to_string()).unwrap();
        let err = check_model(tmp.path()).unwrap_err().to_string();
        assert!(err.contains("flow_pdf.log_pdf_uv"), "{err}");
    }
}
