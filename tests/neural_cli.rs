//! End-to-end tests of the command line on model folders: `nenv info DIR`, and `nenv sample` /
//! `nenv pdf` with `--sampler neural --model DIR`. Uses the analytic fixture model (see
//! `train_py/tools/make_fixture_model.py`); ONNX Runtime from `ORT_DYLIB_PATH` or the `.venv`.

mod common;

use common::{asset, fails_with, nenv, ok, repo, s};
use nenv_core::neural::NeuralSampler;
use nenv_core::npy::{read_npy_f32, write_npy_f32};
use nenv_core::EnvSampler;
use std::path::{Path, PathBuf};

fn fixture() -> String {
    repo()
        .join("tests/fixtures/neural/analytic")
        .to_string_lossy()
        .into_owned()
}

fn map() -> String {
    s(&asset("noon_grass_1k.hdr")).to_owned()
}

#[test]
fn info_describes_a_model_folder() {
    let text = ok(&nenv(&["info", &fixture()]));
    for needle in [
        "nenv-model v1",
        "u_offset: 0.25",
        "flow_pdf.onnx",
        "golden flow_pdf.log_pdf_uv",
        "onnx runtime",
    ] {
        assert!(text.contains(needle), "'{needle}' not in:\n{text}");
    }
    assert!(!text.contains("outside"), "{text}");
    let json: serde_json::Value =
        serde_json::from_str(&ok(&nenv(&["info", &fixture(), "--json"]))).unwrap();
    assert_eq!(json["u_offset"], 0.25);
    // flow_sample uv and log_pdf_uv, flow_pdf log_pdf_uv and z, radiance rgb.
    assert_eq!(json["golden"].as_array().unwrap().len(), 5);
    assert!(json["files"]["radiance"]["bytes"].as_u64().unwrap() > 0);
}

#[test]
fn info_on_a_broken_folder_names_the_file() {
    let tmp = tempfile::tempdir().unwrap();
    let d = tmp.path().join("m");
    std::fs::create_dir(&d).unwrap();
    for f in ["nenv.json", "flow_sample.onnx", "flow_pdf.onnx"] {
        std::fs::copy(Path::new(&fixture()).join(f), d.join(f)).unwrap();
    }
    fails_with(&nenv(&["info", s(&d)]), "radiance.onnx");
}

#[test]
fn neural_sample_and_pdf_agree_with_the_library() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("s.npy");
    let run = nenv(&[
        "sample",
        &map(),
        "--sampler",
        "neural",
        "--model",
        &fixture(),
        "--n",
        "2000",
        "--seed",
        "3",
        "--out",
        s(&out),
    ]);
    ok(&run);
    // The fixture was not trained on this map: a warning says so.
    assert!(String::from_utf8_lossy(&run.stderr).contains("trained on another file"));
    let (shape, rows) = read_npy_f32(&out).unwrap();
    assert_eq!(shape, [2000, 4]);
    let dirs: Vec<glam::Vec3> = rows
        .chunks_exact(4)
        .map(|r| glam::Vec3::new(r[0], r[1], r[2]))
        .collect();
    let lib = NeuralSampler::load(fixture()).unwrap();
    let want = lib.pdf(&dirs).unwrap();
    for (r, w) in rows.chunks_exact(4).zip(&want) {
        assert!((r[3] - w).abs() <= 1e-4 * w, "{} vs {w}", r[3]);
    }
    // nenv pdf on those directions gives the library's density.
    let pdf_out = tmp.path().join("p.npy");
    ok(&nenv(&[
        "pdf",
        &map(),
        "--sampler",
        "neural",
        "--model",
        &fixture(),
        "--dirs",
        s(&out),
        "--out",
        s(&pdf_out),
    ]));
    let (shape, pdf) = read_npy_f32(&pdf_out).unwrap();
    assert_eq!(shape, [2000]);
    for (p, w) in pdf.iter().zip(&want) {
        assert!((p - w).abs() <= 1e-6 * w, "{p} vs {w}");
    }
    // A NaN direction has density 0.
    let bad = tmp.path().join("bad.npy");
    write_npy_f32(&bad, &[2, 3], &[f32::NAN, 0.0, 0.0, 0.0, 1.0, 0.0]).unwrap();
    ok(&nenv(&[
        "pdf",
        &map(),
        "--sampler",
        "neural",
        "--model",
        &fixture(),
        "--dirs",
        s(&bad),
        "--out",
        s(&pdf_out),
        "--force",
    ]));
    let (_, pdf) = read_npy_f32(&pdf_out).unwrap();
    assert_eq!(pdf[0], 0.0);
    assert!(pdf[1].is_finite() && pdf[1] > 0.0);
}

#[test]
fn neural_needs_a_model_and_a_model_needs_neural() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("s.npy");
    fails_with(
        &nenv(&[
            "sample",
            &map(),
            "--sampler",
            "neural",
            "--n",
            "10",
            "--out",
            s(&out),
        ]),
        "--model",
    );
    fails_with(
        &nenv(&[
            "sample",
            &map(),
            "--sampler",
            "pc",
            "--model",
            &fixture(),
            "--n",
            "10",
            "--out",
            s(&out),
        ]),
        "--sampler neural",
    );
    let missing = tmp.path().join("no-such-model");
    fails_with(
        &nenv(&[
            "sample",
            &map(),
            "--sampler",
            "neural",
            "--model",
            s(&missing),
            "--n",
            "10",
            "--out",
            s(&out),
        ]),
        "no-such-model",
    );
}

/// The binary, hard-linked (or copied) outside the checkout, run from a folder outside it: neither
/// `.venv` nor `train_py` can be found, and both lookups say so the same way (one rule,
/// `nenv_core::project`), before anything is written.
#[test]
fn outside_a_checkout_the_project_files_are_not_found_clearly() {
    let tmp = tempfile::tempdir().unwrap();
    let bin = tmp.path().join("bin");
    std::fs::create_dir(&bin).unwrap();
    let exe = bin.join("nenv");
    if std::fs::hard_link(env!("CARGO_BIN_EXE_nenv"), &exe).is_err() {
        std::fs::copy(env!("CARGO_BIN_EXE_nenv"), &exe).unwrap();
    }
    let run = |args: &[&str]| {
        std::process::Command::new(&exe)
            .args(args)
            .current_dir(tmp.path())
            .env_remove("ORT_DYLIB_PATH")
            .env_remove("NENV_PYTHON")
            .output()
            .unwrap()
    };
    let out = tmp.path().join("model");
    let r = run(&["train", &map(), "--config", "tiny", "--out", s(&out)]);
    fails_with(&r, "train_py/nenv_train not found");
    let err = String::from_utf8_lossy(&r.stderr);
    assert!(
        err.contains(&tmp.path().display().to_string()) && err.contains("ancestors"),
        "{err}"
    );
    assert!(
        !out.exists(),
        "nothing is written when the trainer is not found"
    );
    let r = run(&["info", &fixture()]);
    fails_with(&r, "ONNX Runtime library not found");
    assert!(
        String::from_utf8_lossy(&r.stderr).contains("scripts/setup.sh runtime"),
        "{}",
        String::from_utf8_lossy(&r.stderr)
    );
}

fn fixture_named(name: &str) -> String {
    repo()
        .join("tests/fixtures/neural")
        .join(name)
        .to_string_lossy()
        .into_owned()
}

fn shipped_model() -> String {
    repo()
        .join("assets/models/noon_grass_1k-tiny")
        .to_string_lossy()
        .into_owned()
}

/// Faults of model folders and of the runtime library: each one line, exit 1, nothing written.
#[test]
fn model_faults_are_one_line_errors() {
    let tmp = tempfile::tempdir().unwrap();
    // Golden vectors that the graphs do not reproduce: `info` shows the table, then fails.
    let bad = fixture_named("bad-golden");
    let r = nenv(&["info", &bad]);
    fails_with(
        &r,
        "golden flow_pdf.log_pdf_uv not reproduced by ONNX Runtime",
    );
    let text = String::from_utf8_lossy(&r.stdout);
    assert!(text.contains("1 outside"), "{text}");
    let r = nenv(&["info", &bad, "--json"]);
    fails_with(&r, "golden flow_pdf.log_pdf_uv");
    let json: serde_json::Value = serde_json::from_slice(&r.stdout).unwrap();
    assert_eq!(json["golden"][2]["failures"], 1);
    // ... and `sample` (like `pdf` and `render`) refuses the model before any work.
    let out = tmp.path().join("s.npy");
    let r = nenv(&[
        "sample",
        &map(),
        "--sampler",
        "neural",
        "--model",
        &bad,
        "--n",
        "10",
        "--out",
        s(&out),
    ]);
    fails_with(&r, "golden flow_pdf.log_pdf_uv not reproduced");
    assert!(!out.exists());

    // A rotation that is no fraction of a turn.
    let d = tmp.path().join("offset");
    std::fs::create_dir(&d).unwrap();
    for f in [
        "flow_sample.onnx",
        "flow_pdf.onnx",
        "radiance.onnx",
        "nenv.json",
    ] {
        std::fs::copy(Path::new(&fixture()).join(f), d.join(f)).unwrap();
    }
    let p = d.join("nenv.json");
    let t = std::fs::read_to_string(&p).unwrap();
    std::fs::write(
        &p,
        t.replacen("\"u_offset\": 0.25", "\"u_offset\": 1e30", 1),
    )
    .unwrap();
    fails_with(&nenv(&["info", s(&d)]), "u_offset is 1e30, outside [0, 1)");

    // A truncated ONNX Runtime library is refused before it is loaded (it would crash the
    // process with SIGBUS when mapped).
    let lib = std::env::var("ORT_DYLIB_PATH")
        .ok()
        .filter(|p| !p.is_empty())
        .map(PathBuf::from)
        .unwrap_or_else(|| nenv_core::neural::runtime::find_library(None).unwrap().path);
    let bytes = std::fs::read(&lib).unwrap();
    let cut = tmp.path().join("libonnxruntime.so.1.31.1");
    std::fs::write(&cut, &bytes[..1_000_000.min(bytes.len() / 2)]).unwrap();
    let r = common::nenv_cmd()
        .args(["info", &fixture()])
        .env("ORT_DYLIB_PATH", &cut)
        .output()
        .unwrap();
    fails_with(&r, "truncated");
    assert!(String::from_utf8_lossy(&r.stderr).contains(&cut.display().to_string()));
    // The native engine needs no ONNX Runtime at all: the shipped model still runs.
    let r = common::nenv_cmd()
        .args(["info", &shipped_model(), "--engine", "native"])
        .env("ORT_DYLIB_PATH", &cut)
        .output()
        .unwrap();
    let text = ok(&r);
    assert!(
        text.contains("engines: flow_sample native, flow_pdf native, radiance native")
            && text.contains("onnx runtime: not loaded"),
        "{text}"
    );
}

/// A model that computes NaN somewhere (past the meridian u = 0.9 of its frame): the densities
/// there are written as 0 and the count is reported, never silently.
#[test]
fn non_finite_model_outputs_are_counted_and_reported() {
    let tmp = tempfile::tempdir().unwrap();
    let nan = fixture_named("nan");
    // Directions at model-frame u = 0.5 and u = 0.95 (world u = model u - 0.25).
    let dirs = tmp.path().join("d.npy");
    let d = |u: f32| nenv_core::equirect::dir_from_uv(glam::Vec2::new(u - 0.25, 0.5));
    let (a, b) = (d(0.5), d(0.95));
    write_npy_f32(&dirs, &[2, 3], &[a.x, a.y, a.z, b.x, b.y, b.z]).unwrap();
    let out = tmp.path().join("p.npy");
    let r = nenv(&[
        "pdf",
        &map(),
        "--sampler",
        "neural",
        "--model",
        &nan,
        "--dirs",
        s(&dirs),
        "--out",
        s(&out),
    ]);
    ok(&r);
    let err = String::from_utf8_lossy(&r.stderr);
    assert!(
        err.contains("warning: 1 outputs of the neural model were NaN or infinite"),
        "{err}"
    );
    let (_, pdf) = read_npy_f32(&out).unwrap();
    assert!(pdf[0] > 0.0 && pdf[1] == 0.0, "{pdf:?}");
    // A model without NaN reports nothing.
    let out = tmp.path().join("p2.npy");
    let r = nenv(&[
        "pdf",
        &map(),
        "--sampler",
        "neural",
        "--model",
        &fixture(),
        "--dirs",
        s(&dirs),
        "--out",
        s(&out),
    ]);
    ok(&r);
    assert!(!String::from_utf8_lossy(&r.stderr).contains("NaN"));
}

#[test]
fn engines_are_chosen_on_the_command_line() {
    let tmp = tempfile::tempdir().unwrap();
    let m = shipped_model();
    let text = ok(&nenv(&["info", &m]));
    assert!(text.contains("engines: flow_sample native"), "{text}");
    let text = ok(&nenv(&["info", &m, "--engine", "ort"]));
    assert!(
        text.contains("engines: flow_sample ort, flow_pdf ort, radiance ort")
            && text.contains("onnx runtime: /"),
        "{text}"
    );
    // The analytic fixture is no coupling flow: the native engine refuses it, naming the file.
    fails_with(
        &nenv(&["info", &fixture(), "--engine", "native"]),
        "native engine cannot run this model",
    );
    // Samples of both engines agree.
    let run = |engine: &str| {
        let out = tmp.path().join(format!("{engine}.npy"));
        ok(&nenv(&[
            "sample",
            &map(),
            "--sampler",
            "neural",
            "--model",
            &m,
            "--engine",
            engine,
            "--n",
            "500",
            "--seed",
            "9",
            "--out",
            s(&out),
        ]));
        read_npy_f32(&out).unwrap().1
    };
    let (a, b) = (run("ort"), run("native"));
    for (x, y) in a.chunks_exact(4).zip(b.chunks_exact(4)) {
        for k in 0..3 {
            assert!((x[k] - y[k]).abs() < 1e-4, "{x:?} vs {y:?}");
        }
        assert!((x[3] - y[3]).abs() <= 1e-3 * y[3], "{x:?} vs {y:?}");
    }
    fails_with(
        &nenv(&["info", &m, "--engine", "gpu"]),
        "invalid value 'gpu' for '--engine",
    );
}
