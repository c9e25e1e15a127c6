//! The output policy (`src/output.rs`) for every command that writes: no command deletes,
//! replaces or truncates one of its inputs, named or implied, with or without `--force`;
//! `--force` replaces only what the command itself writes; outputs follow the umask; a report
//! with failed rows exits non-zero; out-of-range options are refused before the work. Each case
//! asserts the exit code, the one-line message and what is on disk afterwards.

mod common;

use common::{asset, fails_with, files_in, nenv_cmd, repo};
use std::os::unix::fs::PermissionsExt;
use std::path::Path;
use std::process::Output;

/// Runs `nenv ARGS` in `cwd` under umask 022 (whatever the test runner's umask is).
fn nenv_022(cwd: &Path, args: &[&str]) -> Output {
    std::process::Command::new("sh")
        .arg("-c")
        .arg("umask 022 && exec \"$0\" \"$@\"")
        .arg(nenv_cmd().get_program())
        .args(args)
        .current_dir(cwd)
        .output()
        .expect("sh runs")
}

/// A small map, a folder of "user maps", a scene with a mesh, and a model-search folder holding
/// a (copied) shipped model.
fn setup(d: &Path) {
    let loaded = nenv_core::io::load_map(&asset("noon_grass_1k.hdr"), &Default::default()).unwrap();
    let small = nenv_core::prepare::resample_area(&loaded.map, 32, 16).unwrap();
    nenv_core::io::write_exr(&d.join("tiny.exr"), 32, 16, small.pixels()).unwrap();
    std::fs::create_dir(d.join("maps")).unwrap();
    for name in ["a.exr", "b.exr"] {
        std::fs::copy(d.join("tiny.exr"), d.join("maps").join(name)).unwrap();
    }
    std::fs::create_dir(d.join("meshes")).unwrap();
    std::fs::copy(
        repo().join("assets/meshes/spot_low_resolution.obj"),
        d.join("meshes/spot.obj"),
    )
    .unwrap();
    std::fs::write(
        d.join("scene.toml"),
        r#"
[camera]
origin = [0.0, 1.0, 3.0]
target = [0.0, 0.3, 0.0]
width = 32
height = 32

[[objects]]
mesh = "meshes/spot.obj"
material = { type = "diffuse", albedo = [0.5, 0.5, 0.5] }

[environment]
map = "tiny.exr"

[integrator]
spp = 2
threads = 1
"#,
    )
    .unwrap();
    let models = d.join("assets/models/m");
    std::fs::create_dir_all(&models).unwrap();
    let shipped = repo().join("assets/models/noon_grass_1k-tiny");
    for f in files_in(&shipped) {
        std::fs::copy(shipped.join(&f), models.join(&f)).unwrap();
    }
}

/// Every file below `dir` with its bytes, sorted by path.
fn snapshot(dir: &Path) -> Vec<(String, Vec<u8>)> {
    fn walk(base: &Path, dir: &Path, out: &mut Vec<(String, Vec<u8>)>) {
        for name in files_in(dir) {
            let p = dir.join(&name);
            if p.is_dir() {
                walk(base, &p, out);
            } else {
                let rel = p.strip_prefix(base).unwrap().to_string_lossy().into_owned();
                out.push((rel, std::fs::read(&p).unwrap()));
            }
        }
    }
    let mut v = Vec::new();
    walk(dir, dir, &mut v);
    v
}

fn mode(p: &Path) -> u32 {
    std::fs::metadata(p).unwrap().permissions().mode() & 0o777
}

const TRAIN_QUICK: [&str; 5] = ["--config", "tiny", "--res", "32x16", "--quiet"];

#[test]
fn train_never_replaces_its_inputs_or_what_it_did_not_write() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    setup(d);
    std::fs::write(d.join("notes.txt"), b"my notes").unwrap();
    let before = snapshot(d);
    let cases: [(&str, &str, &str); 4] = [
        // A folder of maps, the map being trained, a plain file, a model-search folder.
        (
            "maps/a.exr",
            "maps",
            "maps: is not a model folder (it has no nenv.json)",
        ),
        (
            "tiny.exr",
            "tiny.exr",
            "tiny.exr: is also an input of this command",
        ),
        (
            "tiny.exr",
            "notes.txt",
            "notes.txt: exists and is not a folder",
        ),
        (
            "tiny.exr",
            "assets/models",
            "assets/models: is not a model folder",
        ),
    ];
    for (map, out, want) in cases {
        let mut args = vec!["train", map, "--out", out, "--force"];
        args.extend(TRAIN_QUICK);
        let o = nenv_022(d, &args);
        fails_with(&o, want);
        assert_eq!(
            snapshot(d),
            before,
            "train --out {out} --force changed files"
        );
    }
    // A model folder that holds the map it would be replaced by is refused too.
    std::fs::copy(d.join("tiny.exr"), d.join("assets/models/m/in.exr")).unwrap();
    let before = snapshot(d);
    let mut args = vec![
        "train",
        "assets/models/m/in.exr",
        "--out",
        "assets/models/m",
    ];
    args.push("--force");
    args.extend(TRAIN_QUICK);
    fails_with(
        &nenv_022(d, &args),
        "is inside the model folder assets/models/m",
    );
    assert_eq!(snapshot(d), before);
    // Without --force, an existing model folder is kept.
    let mut args = vec!["train", "tiny.exr", "--out", "assets/models/m"];
    args.extend(TRAIN_QUICK);
    fails_with(&nenv_022(d, &args), "exists and is not empty (pass --force");
    assert_eq!(snapshot(d), before);
    // A training that fails leaves nothing: not the folders made for --out, no working folder.
    let mut args = vec!["train", "tiny.exr", "--out", "new/deeper/m"];
    args.extend(TRAIN_QUICK);
    args.extend([
        "--set",
        "flow.bins=1000",
        "--set",
        "flow_train.iterations=2",
    ]);
    fails_with(&nenv_022(d, &args), "too large");
    assert!(!d.join("new").exists());
    assert_eq!(snapshot(d), before);
    // A file in the way of the folders to make.
    let mut args = vec!["train", "tiny.exr", "--out", "notes.txt/m"];
    args.extend(TRAIN_QUICK);
    fails_with(&nenv_022(d, &args), "notes.txt: is not a folder");
    assert_eq!(snapshot(d), before);
}

fn eval_args<'a>(extra: &[&'a str]) -> Vec<&'a str> {
    let mut v = vec![
        "eval",
        "tiny.exr",
        "--methods",
        "pc",
        "--recon-size",
        "16x8",
    ];
    v.extend(["--speed-time-s", "0.01", "-q"]);
    v.extend_from_slice(extra);
    v
}

#[test]
fn eval_never_replaces_the_model_search_folder_the_meshes_or_a_folder_it_did_not_write() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    setup(d);
    let before = snapshot(d);
    // The default --model-search folder (assets/models in the working folder).
    let o = nenv_022(d, &eval_args(&["--out", "assets/models", "--force"]));
    fails_with(&o, "assets/models: is also an input of this command");
    // A folder of other things.
    let o = nenv_022(d, &eval_args(&["--out", "maps", "--force"]));
    fails_with(&o, "maps: is not a report folder (it has no report.json)");
    assert_eq!(snapshot(d), before);
    // Even a folder that looks like a report is not replaced while it holds an input: the
    // model-search folder, or the meshes a scene loads.
    std::fs::write(d.join("assets/report.json"), b"{}").unwrap();
    std::fs::write(d.join("meshes/report.json"), b"{}").unwrap();
    let before = snapshot(d);
    let o = nenv_022(d, &eval_args(&["--out", "assets", "--force"]));
    fails_with(
        &o,
        "is inside the report folder assets, which --force would replace",
    );
    assert_eq!(snapshot(d), before);
    let o = nenv_022(
        d,
        &eval_args(&[
            "--scene",
            "scene.toml",
            "--model-search",
            "none",
            "--out",
            "meshes",
            "--force",
        ]),
    );
    fails_with(&o, "meshes/spot.obj: is inside the report folder meshes");
    assert_eq!(snapshot(d), before);
}

#[test]
fn outputs_follow_the_umask_even_when_replaced() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    setup(d);
    // A render: EXR and PNG.
    let o = nenv_022(d, &["render", "scene.toml", "-o", "r", "--quiet"]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    for f in ["r.exr", "r.png"] {
        assert_eq!(mode(&d.join(f)), 0o644, "{f}");
    }
    // --force keeps a readable file readable.
    let o = nenv_022(
        d,
        &["render", "scene.toml", "-o", "r", "--quiet", "--force"],
    );
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert_eq!(mode(&d.join("r.exr")), 0o644);
    // A prepared folder, a sample file.
    let o = nenv_022(
        d,
        &["prepare", "tiny.exr", "--res", "16x8", "--out", "prep"],
    );
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert_eq!(mode(&d.join("prep")), 0o755);
    for f in ["rgb.npy", "weights.npy", "prepared.json"] {
        assert_eq!(mode(&d.join("prep").join(f)), 0o644, "{f}");
    }
    let o = nenv_022(d, &["sample", "tiny.exr", "--n", "16", "--out", "s.npy"]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert_eq!(mode(&d.join("s.npy")), 0o644);
    // A report folder and what is in it (replaced with --force).
    for extra in [&[][..], &["--force"][..]] {
        let mut args = vec!["--out", "rep", "--model-search", "none"];
        args.extend_from_slice(extra);
        let o = nenv_022(d, &eval_args(&args));
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        assert_eq!(mode(&d.join("rep")), 0o755);
        for f in ["report.json", "report.md", "index.html"] {
            assert_eq!(mode(&d.join("rep").join(f)), 0o644, "{f}");
        }
    }
}

#[test]
fn sample_and_pdf_never_replace_a_file_of_an_input_model() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    setup(d);
    std::fs::write(d.join("assets/models/m/kept.npy"), b"not to be replaced").unwrap();
    let before = snapshot(d);
    let o = nenv_022(
        d,
        &[
            "sample",
            "tiny.exr",
            "--sampler",
            "neural",
            "--model",
            "assets/models/m",
            "--n",
            "4",
            "--out",
            "assets/models/m/kept.npy",
            "--force",
        ],
    );
    fails_with(&o, "is inside assets/models/m, an input of this command");
    assert_eq!(snapshot(d), before);
}

#[test]
fn eval_refuses_options_out_of_range_and_fails_when_a_row_fails() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    setup(d);
    let before = snapshot(d);
    for (extra, want) in [
        (
            &["--spp", "4294967295"][..],
            "--spp 4294967295: must be in 1..=",
        ),
        (
            &["--reference-spp", "0"][..],
            "--reference-spp 0: must be in 1..=",
        ),
        (
            &["--threads", "100000"][..],
            "--threads 100000: must be at most",
        ),
        (
            &["--scene", "scene.toml", "--render-size", "8x8"][..],
            "--render-size 8x8: each side must be at least 32",
        ),
    ] {
        let mut args = extra.to_vec();
        args.extend(["--out", "rep", "--model-search", "none"]);
        let o = nenv_022(d, &eval_args(&args));
        fails_with(&o, want);
        assert_eq!(snapshot(d), before, "{extra:?}");
    }
    // A map that fails: the report is written and names it, and the exit status is 1.
    let o = nenv_022(
        d,
        &[
            "eval",
            "tiny.exr",
            "missing.hdr",
            "--methods",
            "pc",
            "--recon-size",
            "16x8",
            "--speed-time-s",
            "0.01",
            "-q",
            "--model-search",
            "none",
            "--out",
            "rep",
        ],
    );
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(1), "{err}");
    let last = err.lines().last().unwrap_or_default();
    assert!(
        last.starts_with("error: 1 of 2 rows failed") && last.contains("missing.hdr"),
        "{err}"
    );
    let report = std::fs::read_to_string(d.join("rep/report.json")).unwrap();
    assert!(report.contains("missing.hdr"), "{report}");
}
