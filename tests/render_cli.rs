//! End-to-end tests of `nenv render`: a white furnace from a scene file, and bad scenes that must
//! fail with a clear message and write nothing.

mod common;

use common::{files_in, nenv_cmd, repo};
use std::path::Path;

fn nenv(args: &[&str], cwd: &Path) -> std::process::Output {
    common::nenv_in(cwd, args)
}

const FURNACE: &str = r#"
[camera]
origin = [0.0, 0.6, 3.0]
target = [0.0, 0.3, 0.0]
fov = 35
width = 24
height = 18

[[objects]]
mesh = "meshes/spot.obj"
scale = 1.2
rotate = [0, 40, 0]
material = { type = "diffuse", albedo = [1, 1, 1] }

[environment]
sampler = "uniform"
radiance = "constant"
constant = [0.25, 0.5, 1.0]

[integrator]
spp = 16
threads = 2
"#;

/// A scene folder with the low-resolution Spot beside it (relative paths start at the scene).
fn scene_dir(text: &str) -> tempfile::TempDir {
    let dir = tempfile::tempdir().unwrap();
    std::fs::create_dir(dir.path().join("meshes")).unwrap();
    std::fs::copy(
        repo().join("assets/meshes/spot_low_resolution.obj"),
        dir.path().join("meshes/spot.obj"),
    )
    .unwrap();
    std::fs::write(dir.path().join("scene.toml"), text).unwrap();
    dir
}

#[test]
fn renders_a_scene_file_to_exr_and_png() {
    let dir = scene_dir(FURNACE);
    let work = tempfile::tempdir().unwrap();
    let scene = dir.path().join("scene.toml");
    let out = nenv(&["render", scene.to_str().unwrap(), "-q"], work.path());
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{}{}",
        stdout,
        String::from_utf8_lossy(&out.stderr)
    );
    assert_eq!(
        files_in(&work.path().join("out")),
        ["scene_uniform_constant.exr", "scene_uniform_constant.png"]
    );
    assert!(
        stdout.contains("samples/s") && stdout.contains("environment queries"),
        "{stdout}"
    );
    assert!(stdout.contains("1654 triangles"), "{stdout}");

    // Overrides and an explicit output prefix.
    let prefix = work.path().join("custom/f");
    let out = nenv(
        &[
            "render",
            scene.to_str().unwrap(),
            "-q",
            "--spp",
            "2",
            "--strategy",
            "bsdf",
            "--width",
            "8",
            "--height",
            "6",
            "--out",
            prefix.to_str().unwrap(),
        ],
        work.path(),
    );
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(stdout.contains("8x6, 2 spp"), "{stdout}");
    assert_eq!(files_in(&work.path().join("custom")), ["f.exr", "f.png"]);
}

/// Runs a bad scene; checks exit code 1, a one-line error naming `file` and containing `what`,
/// and that nothing was written.
fn assert_fails(text: &str, extra: &[&str], file: &str, what: &str) {
    let dir = scene_dir(text);
    std::fs::write(
        dir.path().join("meshes/empty.obj"),
        "v 0 0 0\nv 1 0 0\nv 0 1 0\n",
    )
    .unwrap();
    std::fs::write(
        dir.path().join("meshes/nan.obj"),
        "v 0 0 0\nv 1 nan 0\nv 0 1 0\nf 1 2 3\n",
    )
    .unwrap();
    let work = tempfile::tempdir().unwrap();
    let scene = dir.path().join("scene.toml");
    let mut args = vec!["render", scene.to_str().unwrap(), "-q"];
    args.extend_from_slice(extra);
    let out = nenv(&args, work.path());
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{text}: {stderr}");
    assert!(stderr.starts_with("error: "), "{stderr}");
    assert!(
        stderr.contains(file) && stderr.contains(what),
        "expected {file} and {what}: {stderr}"
    );
    assert!(
        files_in(work.path()).is_empty(),
        "{:?}",
        files_in(work.path())
    );
}

#[test]
fn bad_scenes_fail_clearly_and_write_nothing() {
    assert_fails("[camera\n", &[], "scene.toml", "line 1");
    assert_fails(
        &FURNACE.replace("fov = 35", "fov = 35\nzoom = 2"),
        &[],
        "scene.toml",
        "zoom",
    );
    assert_fails(
        &FURNACE.replace("spp = 16", "spp = \"many\""),
        &[],
        "scene.toml",
        "spp",
    );
    assert_fails(
        &FURNACE.replace("spot.obj", "cow.obj"),
        &[],
        "cow.obj",
        "not found",
    );
    assert_fails(
        &FURNACE.replace("spot.obj", "empty.obj"),
        &[],
        "empty.obj",
        "no triangles",
    );
    assert_fails(
        &FURNACE.replace("spot.obj", "nan.obj"),
        &[],
        "nan.obj",
        "not finite",
    );
    assert_fails(
        &FURNACE.replace("albedo = [1, 1, 1]", "albedo = [2, 1, 1]"),
        &[],
        "scene.toml",
        "albedo",
    );
    assert_fails(
        &FURNACE.replace(
            "radiance = \"constant\"",
            "radiance = \"image\"\nmap = \"nope.hdr\"",
        ),
        &[],
        "nope.hdr",
        "",
    );
    // The sampler override asks for a map the scene does not name.
    assert_fails(
        FURNACE,
        &["--sampler", "pc"],
        "scene.toml",
        "environment.map",
    );
    assert_fails(
        FURNACE,
        &["--sampler", "neural"],
        "scene.toml",
        "environment.model",
    );
    // A missing scene file.
    let work = tempfile::tempdir().unwrap();
    let out = nenv(&["render", "absent.toml"], work.path());
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1));
    assert!(stderr.contains("absent.toml"), "{stderr}");
    assert!(files_in(work.path()).is_empty());
}

/// Values out of their bounds fail before any work, with the bound in the message; a value
/// given on the command line is blamed on the option, not on the scene file.
#[test]
fn bounds_are_checked_and_blamed_on_their_source() {
    let dir = scene_dir(FURNACE);
    let scene = dir.path().join("scene.toml");
    let work = tempfile::tempdir().unwrap();
    for (args, want) in [
        (
            &["--spp", "0"][..],
            "error: --spp 0: must be in 1..=1048576",
        ),
        (
            &["--threads", "18446744073709551615"],
            "error: --threads 18446744073709551615: must be in 0..=",
        ),
        (
            &["--width", "100000"],
            "error: --width 100000: must be in 1..=16384",
        ),
    ] {
        let mut all = vec!["render", scene.to_str().unwrap(), "-q"];
        all.extend_from_slice(args);
        let out = nenv(&all, work.path());
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(1), "{args:?}: {stderr}");
        assert!(stderr.starts_with(want), "{args:?}: {stderr}");
        assert!(!stderr.contains("scene.toml"), "{stderr}");
        assert_eq!(stderr.lines().count(), 1, "{stderr}");
        assert!(files_in(work.path()).is_empty());
    }
    assert_fails(
        &FURNACE.replace(
            "threads = 2",
            "threads = 2
tile_size = 100000",
        ),
        &[],
        "scene.toml: line 23: integrator.tile_size: 100000: must be in 1..=256",
        "",
    );
    assert_fails(
        &FURNACE.replace("spp = 16", "spp = 0"),
        &[],
        "scene.toml: line 21: integrator.spp: 0: must be in 1..=1048576",
        "",
    );
}

/// The shipped default scene renders (tiny) with both tabular samplers, and never touches ONNX
/// Runtime doing so: with `ORT_DYLIB_PATH` pointing at nothing, a neural scene would fail.
#[test]
fn default_scene_renders_with_tabular_samplers_without_onnx_runtime() {
    let work = tempfile::tempdir().unwrap();
    let scene = repo().join("assets/scenes/default.toml");
    for sampler in ["pc", "hier"] {
        let prefix = work.path().join(sampler);
        let out = nenv_cmd()
            .args(["render", scene.to_str().unwrap(), "-q", "--spp", "1"])
            .args(["--width", "24", "--height", "15", "--sampler", sampler])
            .args(["--out", prefix.to_str().unwrap()])
            .env("ORT_DYLIB_PATH", work.path().join("no-such-library.so"))
            .current_dir(work.path())
            .output()
            .unwrap();
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        assert!(prefix.with_extension("png").is_file() && prefix.with_extension("exr").is_file());
    }
}
