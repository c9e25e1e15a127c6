//! Helpers shared by the end-to-end tests of the `nenv` binary (`tests/*_cli.rs`).
//!
//! Each test file is its own crate and uses only some of these, hence the `dead_code` allowance.
#![allow(dead_code)]

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

/// The repository root.
pub fn repo() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

/// A shipped map under `assets/envmaps`.
pub fn asset(name: &str) -> PathBuf {
    repo().join("assets/envmaps").join(name)
}

/// A path as `&str` (test paths are UTF-8).
pub fn s(p: &Path) -> &str {
    p.to_str().expect("test paths are UTF-8")
}

/// A `Command` for the binary under test.
pub fn nenv_cmd() -> Command {
    Command::new(env!("CARGO_BIN_EXE_nenv"))
}

/// Runs the binary with `args` and collects its output.
pub fn nenv(args: &[&str]) -> Output {
    nenv_cmd()
        .args(args)
        .output()
        .expect("the nenv binary runs")
}

/// Runs the binary with `args` in the folder `cwd`.
pub fn nenv_in(cwd: &Path, args: &[&str]) -> Output {
    nenv_cmd()
        .args(args)
        .current_dir(cwd)
        .output()
        .expect("the nenv binary runs")
}

/// Asserts that the run succeeded (showing its stderr if not) and returns its stdout.
pub fn ok(out: &Output) -> String {
    assert!(
        out.status.success(),
        "failed ({:?}): {}",
        out.status,
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8_lossy(&out.stdout).into_owned()
}

/// A failed run: exit code 1 and exactly one `error: ...` line on stderr that contains `needle`.
pub fn fails_with(out: &Output, needle: &str) {
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "stderr: {err}");
    let lines: Vec<&str> = err.lines().collect();
    assert_eq!(lines.len(), 1, "stderr: {err}");
    assert!(lines[0].starts_with("error: "), "stderr: {err}");
    assert!(lines[0].contains(needle), "'{needle}' not in: {err}");
}

/// The names in a folder, sorted (hidden files included; empty if the folder is missing).
pub fn files_in(dir: &Path) -> Vec<String> {
    let mut v: Vec<String> = std::fs::read_dir(dir)
        .map(|rd| {
            rd.flatten()
                .map(|e| e.file_name().to_string_lossy().into_owned())
                .collect()
        })
        .unwrap_or_default();
    v.sort();
    v
}

/// A tiny scene: a diffuse quad under a constant sky (no mesh files, renders in milliseconds).
pub const QUAD: &str = r#"
[camera]
origin = [0.0, 1.0, 3.0]
target = [0.0, 0.0, 0.0]
width = 16
height = 12

[[objects]]
shape = "quad"
size = [2.0, 2.0]
material = { type = "diffuse", albedo = [0.5, 0.5, 0.5] }

[environment]
sampler = "uniform"
radiance = "constant"
constant = [1.0, 1.0, 1.0]

[integrator]
spp = 2
threads = 1
"#;

/// Writes a scene (or any text) file `name` into `dir`.
pub fn write_scene(dir: &Path, name: &str, text: &str) -> PathBuf {
    let p = dir.join(name);
    std::fs::write(&p, text).unwrap();
    p
}
