//! End-to-end tests of the command line on model folders: `nenv info DIR`, and `nenv sample` /
//! `nenv pdf` with `--sampler neural --model DIR`. Uses the analytic fixture model (see
//! `train_py/tools/make_fixture_model.py`); ONNX Runtime from `ORT_DYLIB_PATH` or the `.venv`.

mod common;

use common::{asset, fails_with, nenv, ok, repo, s};
use nenv_core::neural::NeuralSampler;
use nenv_core::npy::{read_npy_f32, write_npy_f32};
use nenv_core::EnvSampler;
use std::path::Path;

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
    assert_eq!(json["golden"].as_array().unwrap().len(), 4);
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
