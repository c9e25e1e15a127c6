//! `nenv train MAP --config NAME --out DIR [--parts flow|radiance|both]`: one map in, one NEnv
//! model folder out.
//!
//! 1. Asks the trainer to validate the arguments (`python -m nenv_train --check`: config name,
//!    overrides, parts, resolution; the configs live in `train_py/nenv_train/configs.py` only),
//!    and refuses an existing output folder unless `--force`, before anything is written.
//! 2. Runs `nenv prepare` at the map's own resolution into a hidden working folder beside DIR (the
//!    trainer never decodes HDR files itself; it resamples for training as its config says, and
//!    measures against the map itself).
//! 3. Runs the PyTorch trainer, `python -m nenv_train`, with the checkout's `.venv` Python and
//!    `PYTHONPATH=<checkout>/train_py` (override the interpreter with `--python` or `NENV_PYTHON`).
//!    The checkout is the one `nenv_core::project` finds (the current directory, the executable's
//!    folder, and their ancestors), not the folder the binary was compiled in.
//!    Right after training it saves the networks to `DIR.checkpoint.pt`, so a failure later
//!    (export, the check below, an interrupt) loses no training: `--resume DIR.checkpoint.pt`
//!    exports it again without training.
//! 4. Checks the exported folder from Rust: loads it with `NeuralModel::load` (manifest, files,
//!    graph interfaces) and reproduces every golden vector in ONNX Runtime within the tolerance
//!    the manifest states (`NeuralModel::check_golden`).
//! 5. Moves the folder into place (replacing an existing one only with `--force`) and removes the
//!    working folder and the checkpoint. On any failure nothing but the checkpoint (if training
//!    had finished) is left behind.

use std::io::{Read, Write};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};

use anyhow::{bail, Context, Result};
use nenv_core::neural::NeuralModel;

use super::Resolution;

#[derive(clap::Args, Clone, Debug)]
pub struct Args {
    /// An environment map (.hdr or .exr).
    pub map: PathBuf,
    /// Training configuration (see docs/training.md; `tiny`, `fast`, `paper`, `xl`).
    #[arg(long, default_value = "fast")]
    pub config: String,
    /// Model folder to write.
    #[arg(long)]
    pub out: PathBuf,
    /// What to train: `flow` (sampling), `radiance` (the SIREN) or `both`.
    #[arg(long, default_value = "both")]
    pub parts: String,
    /// Training resolution `WxH` of both networks (default: the config's; metrics are always taken
    /// against the map at its own resolution).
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
    /// Replace an existing model folder.
    #[arg(long)]
    pub force: bool,
    /// Skip training: measure, export and check the networks saved in this checkpoint (written by
    /// an earlier `nenv train` of the same map whose export failed).
    #[arg(long, value_name = "CHECKPOINT")]
    pub resume: Option<PathBuf>,
    /// Keep the checkpoint (DIR.checkpoint.pt) after a successful export, for a later `--resume`.
    #[arg(long)]
    pub keep_checkpoint: bool,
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

/// The checkout that holds the trainer, found by the project's one rule
/// (`nenv_core::project`: the current directory, the executable's folder, and their ancestors).
pub fn project_root() -> Result<PathBuf> {
    Ok(nenv_core::project::find(
        "train_py/nenv_train",
        "run nenv inside the nenv checkout, or a binary built there (the trainer is its train_py folder)",
    )?)
}

pub fn python(explicit: Option<&Path>, root: &Path) -> Result<PathBuf> {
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

/// The trainer's command line: `python -m nenv_train` with `PYTHONPATH` set to `train_py`.
fn trainer(py: &Path, root: &Path) -> Command {
    let mut cmd = Command::new(py);
    cmd.arg("-m").arg("nenv_train");
    // On SIGINT/SIGTERM/SIGHUP nenv's handler stops the trainer (SIGTERM, then waits for it:
    // `crate::output::watch_child`) before it exits, so that nothing the trainer would write
    // appears afterwards. If nenv dies without its handler (SIGKILL), the trainer still gets
    // SIGTERM from the kernel and exits instead of training on as an orphan.
    #[cfg(target_os = "linux")]
    {
        use std::os::unix::process::CommandExt;
        // SAFETY: the closure only makes one async-signal-safe system call (prctl).
        unsafe {
            cmd.pre_exec(|| {
                rustix::process::set_parent_process_death_signal(Some(
                    rustix::process::Signal::TERM,
                ))
                .map_err(std::io::Error::from)
            });
        }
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
    cmd
}

/// The arguments that choose what is trained, shared by the check and the run.
fn training_args(args: &Args, cmd: &mut Command) {
    cmd.arg("--config").arg(&args.config);
    cmd.arg("--parts").arg(&args.parts);
    if let Some(Resolution(w, h)) = args.res {
        cmd.arg("--res").arg(format!("{w}x{h}"));
    }
    for s in &args.set {
        cmd.arg("--set").arg(s);
    }
}

/// The trainer's own one-line message (`error: ...`) from its stderr, without the prefix and
/// without its hint about `--resume` (this command gives its own).
fn trainer_message(stderr: &str) -> Option<String> {
    let line = stderr
        .split(['\n', '\r'])
        .rev()
        .find_map(|l| l.trim().strip_prefix("error: "))?;
    let line = line.split("; training had finished").next().unwrap_or(line);
    Some(line.trim().to_string())
}

/// Validates config, overrides, parts and resolution in the trainer before any work; returns
/// the trainer's resolved recipe (its JSON: every setting the config and the overrides give,
/// and the parts), so that a changed config is a changed recipe.
fn check_arguments(py: &Path, root: &Path, args: &Args) -> Result<String> {
    let mut cmd = trainer(py, root);
    cmd.arg("--check");
    training_args(args, &mut cmd);
    let out = cmd
        .stdin(Stdio::null())
        .output()
        .with_context(|| format!("{}: cannot run the trainer", py.display()))?;
    if !out.status.success() {
        let stderr = String::from_utf8_lossy(&out.stderr);
        match trainer_message(&stderr) {
            Some(m) => bail!("{m}"),
            None => bail!(
                "{}: the trainer's argument check failed ({}): {}",
                py.display(),
                out.status,
                stderr.trim().replace('\n', " ")
            ),
        }
    }
    Ok(String::from_utf8_lossy(&out.stdout).trim().to_string())
}

/// The trainer's resolved recipe for `args` (the JSON of `python -m nenv_train --check`), for
/// the keys of `nenv batch train`'s folders.
pub fn resolved_recipe(args: &Args) -> Result<String> {
    let root = project_root()?;
    let py = python(args.python.as_deref(), &root)?;
    check_arguments(&py, &root, args)
}

/// Runs a command with its stderr passed through as it comes (progress bars), keeping the last
/// few kilobytes to find its error message. The trainer's own `error: ...` line is held back:
/// this command reports the failure in its own words, once. Returns (success, kept stderr).
fn run_forwarding_stderr(cmd: &mut Command, what: &Path) -> Result<(bool, String)> {
    let mut child = cmd
        .stdin(Stdio::null())
        .stdout(Stdio::null()) // its JSON summary: the manifest holds the same, and we print ours
        .stderr(Stdio::piped())
        .spawn()
        .with_context(|| format!("{}: cannot run the trainer", what.display()))?;
    // An interrupt stops the trainer and waits for it before this process exits.
    let watch = crate::output::watch_child(child.id());
    let mut pipe = child.stderr.take().expect("piped stderr");
    let mut tail: Vec<u8> = Vec::new();
    let mut filter = ErrorLineFilter::default();
    let mut buf = [0u8; 4096];
    let mut err = std::io::stderr();
    loop {
        match pipe.read(&mut buf) {
            Ok(0) => break,
            Ok(n) => {
                let _ = err.write_all(&filter.push(&buf[..n]));
                let _ = err.flush();
                tail.extend_from_slice(&buf[..n]);
                if tail.len() > 16384 {
                    tail.drain(..tail.len() - 8192);
                }
            }
            Err(e) if e.kind() == std::io::ErrorKind::Interrupted => continue,
            Err(_) => break,
        }
    }
    let _ = err.write_all(&filter.finish());
    let status = child.wait().context("waiting for the trainer");
    drop(watch);
    let status = status?;
    Ok((
        status.success(),
        String::from_utf8_lossy(&tail).into_owned(),
    ))
}

/// Passes a byte stream through as it comes, less its lines that start with `error: `: progress
/// frames (ended by `\r`) go out at once, a line is held only until its end shows what it is.
#[derive(Default)]
struct ErrorLineFilter {
    pending: Vec<u8>,
}

impl ErrorLineFilter {
    /// The bytes of `chunk` (with what was held) that can go out now.
    fn push(&mut self, chunk: &[u8]) -> Vec<u8> {
        self.pending.extend_from_slice(chunk);
        let mut out = Vec::new();
        // Complete pieces end with '\n' or '\r'; the rest waits.
        while let Some(i) = self.pending.iter().position(|&b| b == b'\n' || b == b'\r') {
            let piece: Vec<u8> = self.pending.drain(..=i).collect();
            if !piece.starts_with(b"error: ") {
                out.extend_from_slice(&piece);
            }
        }
        // A partial piece that cannot be an error line any more goes out too.
        let prefix = b"error: ";
        let n = self.pending.len().min(prefix.len());
        if self.pending[..n] != prefix[..n] {
            out.append(&mut self.pending);
        }
        out
    }

    /// What is left at the end of the stream.
    fn finish(&mut self) -> Vec<u8> {
        let rest = std::mem::take(&mut self.pending);
        if rest.starts_with(b"error: ") {
            Vec::new()
        } else {
            rest
        }
    }
}

fn sibling(path: &Path, prefix: &str, suffix: &str) -> PathBuf {
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_else(|| "model".into());
    crate::output::parent_dir(path).join(format!("{prefix}{name}{suffix}"))
}

/// `DIR.checkpoint.pt`, beside the model folder.
pub fn checkpoint_path(out: &Path) -> PathBuf {
    sibling(out, "", ".checkpoint.pt")
}

pub fn run(args: Args) -> Result<()> {
    let out = args.out.clone();
    // The destination, checked before any work (crate::output): a model folder is replaced only
    // with --force, only if it is one, and never if it holds an input.
    let mut plan = crate::output::Plan::new(args.force);
    plan.input(&args.map);
    if let Some(r) = &args.resume {
        plan.input(r);
    }
    nenv_core::io::check_input(&args.map, "map", nenv_core::io::MAX_INPUT_BYTES)?;
    let folder = plan.whole_folder(&out, crate::output::FolderKind::Model)?;
    let ckpt = checkpoint_path(&out);
    let resume = args.resume.clone();
    if let Some(r) = &resume {
        if !r.is_file() {
            bail!("{}: no such checkpoint file", r.display());
        }
    } else if ckpt.exists() {
        bail!(
            "{}: a checkpoint of an earlier training of this model is in the way; export it with \
             `nenv train {} --out {} --resume {}`, or remove it",
            ckpt.display(),
            args.map.display(),
            out.display(),
            ckpt.display()
        );
    }
    let root = project_root()?;
    let py = python(args.python.as_deref(), &root)?;
    check_arguments(&py, &root, &args)?;

    let prepared = folder.scratch().join("prepared");
    let staged = folder.path().to_path_buf();
    let loaded = super::load_map_for_cli(&args.map, args.replace_invalid)?;
    let (w, h) = (loaded.map.width(), loaded.map.height());
    super::prepare::run_loaded(
        super::prepare::Args {
            map: args.map.clone(),
            res: Resolution(w, h),
            out: prepared.clone(),
            replace_invalid: args.replace_invalid,
            force: false,
        },
        Some(loaded),
    )?;

    let mut cmd = trainer(&py, &root);
    cmd.arg("--prepared")
        .arg(&prepared)
        .arg("--out")
        .arg(&staged)
        .arg("--checkpoint")
        .arg(resume.as_ref().unwrap_or(&ckpt))
        .arg("--keep-checkpoint")
        .arg("--threads")
        .arg(args.threads.to_string());
    training_args(&args, &mut cmd);
    if let Some(r) = &resume {
        cmd.arg("--resume").arg(r);
    }
    if args.quiet {
        cmd.arg("--quiet");
    }
    let (ok, stderr) = run_forwarding_stderr(&mut cmd, &py)?;
    let retry = |what: String| -> anyhow::Error {
        // Only a checkpoint this run wrote is news to the user (a --resume file is theirs).
        if resume.is_none() && ckpt.is_file() {
            anyhow::anyhow!(
                "{what}; training had finished and the trained networks are kept in {}: retry with \
                 `nenv train {} --out {} --resume {}`",
                ckpt.display(),
                args.map.display(),
                out.display(),
                ckpt.display()
            )
        } else {
            anyhow::anyhow!("{what}")
        }
    };
    if !ok {
        let msg = trainer_message(&stderr).unwrap_or_else(|| "the trainer failed".into());
        return Err(retry(format!("{}: {msg}", out.display())));
    }
    let report = check_model(&staged).map_err(|e| retry(format!("{e:#}")))?;
    if args.keep_prepared {
        std::fs::rename(&prepared, staged.join(".prepared"))
            .with_context(|| format!("{}: cannot keep the prepared data", staged.display()))?;
    }
    plan.publish(folder)?;
    if resume.is_none() && !args.keep_checkpoint {
        let _ = std::fs::remove_file(&ckpt);
    }
    crate::output::report_written(&format!("the model {}", out.display()), || {
        crate::say!(
            "{}",
            report.replace(&staged.display().to_string(), &out.display().to_string())
        );
        Ok(())
    })
}

/// The parts a model folder's manifest lists (`flow`, `radiance`; both when the key is absent).
fn manifest_parts(dir: &Path) -> Result<Vec<String>> {
    let path = dir.join("nenv.json");
    let text = nenv_core::io::read_input_text(
        &path,
        "model manifest",
        nenv_core::neural::manifest::MAX_MANIFEST_BYTES,
    )?;
    let v: serde_json::Value =
        serde_json::from_str(&text).with_context(|| format!("{}: not JSON", path.display()))?;
    Ok(match v.get("parts").and_then(|p| p.as_array()) {
        Some(a) => a
            .iter()
            .filter_map(|p| p.as_str().map(String::from))
            .collect(),
        None => vec!["flow".into(), "radiance".into()],
    })
}

/// Loads a model folder and reproduces its golden vectors (`NeuralModel::check_golden`, with the
/// tolerances the trainer wrote); returns a one-line summary. A model of one part is checked by
/// the trainer only (its ONNX Runtime parity run), until the loader reads such models.
pub fn check_model(dir: &Path) -> Result<String> {
    let parts = manifest_parts(dir)?;
    if parts.len() < 2 {
        return Ok(format!(
            "model {} ({} only): golden values reproduced by the trainer's ONNX Runtime check",
            dir.display(),
            parts.join(", ")
        ));
    }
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
         KL(F||I) {:.4} (512x256 cells), {:.4} (map's texels), PSNR {:.2} dB",
        dir.display(),
        wall("flow"),
        wall("radiance"),
        metric("kl"),
        metric("kl_native"),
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

    #[test]
    fn trainer_messages_lose_their_prefix_and_python_hint() {
        let s =
            "flow: 100%|###| 20/20\rsome warning\nerror: export broke; training had finished and \
                 the trained networks are saved in X: retry with --resume X\n";
        assert_eq!(trainer_message(s).as_deref(), Some("export broke"));
        assert_eq!(trainer_message("no message\n"), None);
    }

    #[test]
    fn the_trainers_error_line_is_held_back_and_progress_is_not() {
        let mut f = ErrorLineFilter::default();
        let mut out = f.push(b"flow:  10%\rflow:  20%\rerr");
        out.extend(f.push(b"or: export broke\nwarn"));
        out.extend(f.push(b"ing: x\n"));
        out.extend(f.push(b"error: last"));
        out.extend(f.finish());
        assert_eq!(
            String::from_utf8(out).unwrap(),
            "flow:  10%\rflow:  20%\rwarning: x\n"
        );
        let mut f = ErrorLineFilter::default();
        let mut out = f.push(b"e");
        out.extend(f.push(b"poch 3\n"));
        out.extend(f.finish());
        assert_eq!(String::from_utf8(out).unwrap(), "epoch 3\n");
    }

    #[test]
    fn working_names_sit_beside_the_output() {
        assert_eq!(
            checkpoint_path(Path::new("models/noon.v2")),
            PathBuf::from("models/noon.v2.checkpoint.pt")
        );
        assert_eq!(sibling(Path::new("m"), ".", ".x"), PathBuf::from("./.m.x"));
    }
}
