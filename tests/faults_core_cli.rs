//! End-to-end tests of the faults of maps and model folders that the loaders must refuse or
//! report (exit code, the one-line message, what is on disk): maps whose energy overflows
//! float32, inputs that are not regular files, model manifests without golden vectors, with
//! sizes the graphs do not hold, with file names outside the folder, numbers shown so that they
//! are right, `--help` and `--version` into a full disk, and tiny directions of `pdf --dirs`.

mod common;

use common::{asset, fails_with, nenv, ok, repo, s};
use nenv_core::io::write_exr;
use nenv_core::npy::{read_npy_f32, write_npy_f32};
use serde_json::Value;
use std::path::{Path, PathBuf};

fn map() -> String {
    s(&asset("noon_grass_1k.hdr")).to_owned()
}

/// A copy of a model folder under `tmp` (named `name`), its manifest changed by `edit`.
fn model_copy(tmp: &Path, from: &str, name: &str, edit: impl FnOnce(&mut Value)) -> PathBuf {
    let src = repo().join(from);
    let d = tmp.join(name);
    std::fs::create_dir(&d).unwrap();
    for e in std::fs::read_dir(&src).unwrap().flatten() {
        std::fs::copy(e.path(), d.join(e.file_name())).unwrap();
    }
    let p = d.join("nenv.json");
    let mut v: Value = serde_json::from_str(&std::fs::read_to_string(&p).unwrap()).unwrap();
    edit(&mut v);
    std::fs::write(&p, serde_json::to_string_pretty(&v).unwrap()).unwrap();
    d
}

const TINY: &str = "assets/models/noon_grass_1k-tiny";
const ANALYTIC: &str = "tests/fixtures/neural/analytic";

/// Issue 19, item 4: a constant map of 3e38 has an energy (4 pi 3e38 = 3.8e39) above what
/// float32 holds: `info` and the commands refuse it instead of computing infinities.
#[test]
fn a_map_whose_energy_overflows_float32_is_refused() {
    let tmp = tempfile::tempdir().unwrap();
    let big = tmp.path().join("big.exr");
    write_exr(&big, 16, 8, &[[3e38; 3]; 128]).unwrap();
    fails_with(
        &nenv(&["info", s(&big)]),
        "big.exr: the map's energy is too large for float32 arithmetic: the integral of channel R \
         over the sphere is 3.770e39",
    );
    let out = tmp.path().join("s.npy");
    let r = nenv(&["sample", s(&big), "--n", "10", "--out", s(&out)]);
    fails_with(&r, "energy is too large");
    assert!(!out.exists());
    // One pixel at the float32 limit in an otherwise dark map: refused as well.
    let sun = tmp.path().join("sun.exr");
    let mut px = vec![[1.0f32; 3]; 128];
    px[40] = [f32::MAX, 0.0, 0.0];
    write_exr(&sun, 16, 8, &px).unwrap();
    fails_with(&nenv(&["info", s(&sun)]), "integral of channel R");
    // A bright but ordinary map loads, and its numbers are finite.
    let ok_map = tmp.path().join("bright.exr");
    write_exr(&ok_map, 16, 8, &[[1e30; 3]; 128]).unwrap();
    let v: Value = serde_json::from_str(&ok(&nenv(&["info", s(&ok_map), "--json"]))).unwrap();
    let e = v["energy"].as_f64().unwrap();
    assert!(
        (e / (4.0 * std::f64::consts::PI * 1e30) - 1.0).abs() < 1e-5,
        "{v}"
    );
    assert!(v["weight_sum"].as_f64().unwrap() > 0.0, "{v}");
}

/// Issue 19, item 11: maps, manifests, graphs and `.npy` files that are not regular files are
/// refused before anything is read (a device would be read without bound).
#[test]
fn inputs_that_are_not_regular_files_are_refused() {
    let tmp = tempfile::tempdir().unwrap();
    fails_with(
        &nenv(&["info", "/dev/zero"]),
        "/dev/zero: is not a regular file",
    );
    // A model whose graph is a device.
    let d = model_copy(tmp.path(), TINY, "devgraph", |_| {});
    std::fs::remove_file(d.join("flow_pdf.onnx")).unwrap();
    std::os::unix::fs::symlink("/dev/zero", d.join("flow_pdf.onnx")).unwrap();
    fails_with(
        &nenv(&["info", s(&d)]),
        "flow_pdf.onnx: is not a regular file (a device, FIFO or socket); a ONNX graph",
    );
    // A manifest that is a device.
    let d = model_copy(tmp.path(), TINY, "devmanifest", |_| {});
    std::fs::remove_file(d.join("nenv.json")).unwrap();
    std::os::unix::fs::symlink("/dev/zero", d.join("nenv.json")).unwrap();
    fails_with(&nenv(&["info", s(&d)]), "nenv.json: is not a regular file");
    // Directions from a device.
    let out = tmp.path().join("p.npy");
    let r = nenv(&["pdf", &map(), "--dirs", "/dev/zero", "--out", s(&out)]);
    fails_with(&r, "/dev/zero: is not a regular file");
    assert!(!out.exists());
}

/// Issue 19, item 7: a manifest without golden vectors (section missing, or empty) is a failed
/// check: `info` prints the table and fails, the commands refuse the model.
#[test]
fn a_model_without_golden_vectors_fails_its_check() {
    let tmp = tempfile::tempdir().unwrap();
    let none = model_copy(tmp.path(), TINY, "none", |v| {
        v.as_object_mut().unwrap().remove("golden");
    });
    let r = nenv(&["info", s(&none)]);
    fails_with(&r, "the manifest has no golden vectors for it");
    let text = String::from_utf8_lossy(&r.stdout);
    assert!(
        text.contains("golden flow_sample.uv: 0 values")
            && text.contains("missing (no golden vectors in the manifest)"),
        "{text}"
    );
    let r = nenv(&["info", s(&none), "--json"]);
    fails_with(&r, "no golden vectors");
    let json: Value = serde_json::from_slice(&r.stdout).unwrap();
    assert_eq!(json["golden"][0]["missing"], true, "{json}");
    let empty = model_copy(tmp.path(), TINY, "empty", |v| {
        v["golden"]["flow_pdf"] = serde_json::json!({"uv": [], "log_pdf_uv": []});
    });
    fails_with(
        &nenv(&["info", s(&empty)]),
        "golden flow_pdf.log_pdf_uv: the manifest has no golden vectors for it",
    );
    let out = tmp.path().join("s.npy");
    let r = nenv(&[
        "sample",
        &map(),
        "--sampler",
        "neural",
        "--model",
        s(&none),
        "--n",
        "10",
        "--out",
        s(&out),
    ]);
    fails_with(&r, "no golden vectors");
    assert!(!out.exists());
    // The model that computes NaN, without its golden vectors: no longer accepted.
    let nan = model_copy(tmp.path(), "tests/fixtures/neural/nan", "nan", |v| {
        v.as_object_mut().unwrap().remove("golden");
    });
    fails_with(&nenv(&["info", s(&nan)]), "no golden vectors");
}

/// Issue 19, item 10: layer counts and widths the graph does not hold are an error of the
/// native evaluator before it allocates (not an abort), and `auto` falls back to ONNX Runtime.
#[test]
fn model_sizes_the_graph_does_not_hold_are_errors() {
    let tmp = tempfile::tempdir().unwrap();
    let cases: [(&str, &str, Value); 5] = [
        ("couplings", "flow", Value::from(1_000_000_000u64)),
        ("blocks", "flow", Value::from(1_000_000_000u64)),
        ("couplings", "flow", Value::from(1u64 << 63)),
        ("bins", "flow", Value::from(u64::MAX)),
        ("layers", "radiance", Value::from(1_000_000_000u64)),
    ];
    for (i, (key, part, value)) in cases.into_iter().enumerate() {
        let want = format!("the manifest's {part}.{key} is {value}, more than the");
        let d = model_copy(tmp.path(), TINY, &format!("m{i}"), |v| v[part][key] = value);
        fails_with(&nenv(&["info", s(&d), "--engine", "native"]), &want);
        let text = ok(&nenv(&["info", s(&d)]));
        let engine = if part == "flow" {
            "flow_sample ort, flow_pdf ort"
        } else {
            "radiance ort"
        };
        assert!(text.contains(engine), "{text}");
    }
}

/// Issue 19, item 19: a model's files are names inside its folder.
#[test]
fn model_files_outside_the_folder_are_refused() {
    let tmp = tempfile::tempdir().unwrap();
    let other = model_copy(tmp.path(), ANALYTIC, "other", |_| {});
    assert!(other.join("flow_pdf.onnx").is_file());
    for name in [
        "../other/flow_pdf.onnx",
        "/etc/passwd",
        "sub/flow_pdf.onnx",
        "..",
        "",
    ] {
        let d = model_copy(tmp.path(), ANALYTIC, "m", |v| {
            v["files"]["flow_pdf"] = Value::from(name)
        });
        fails_with(
            &nenv(&["info", s(&d)]),
            &format!(
                "nenv.json: files.flow_pdf is {name:?}: a model's files are names inside its folder"
            ),
        );
        std::fs::remove_dir_all(&d).unwrap();
    }
}

/// Issue 19, item 20: numbers in messages and in `info` are shown so that they are right.
#[test]
fn numbers_are_shown_as_they_are() {
    let tmp = tempfile::tempdir().unwrap();
    // A rotation just below a whole turn is shown as written (it rounds to 1 in float32, the
    // same rotation as 0).
    let d = model_copy(tmp.path(), ANALYTIC, "offset", |v| {
        v["u_offset"] = serde_json::from_str("0.9999999999").unwrap()
    });
    let text = ok(&nenv(&["info", s(&d)]));
    assert!(text.contains("u_offset: 0.9999999999 "), "{text}");
    // A bright-texel table whose probabilities sum to 1e308: the sum in scientific notation.
    let d = model_copy(
        tmp.path(),
        ANALYTIC,
        "sum",
        |v| {
            v["flow"]["texels"] = serde_json::json!({"grid": [8, 4], "index": [3, 5], "prob": [1e308, 1.0], "mass": 0.5})
        },
    );
    fails_with(
        &nenv(&["info", s(&d)]),
        "flow.texels: `prob` sums to 1e308, not 1",
    );
}

/// Issue 19, item 20: `--help` and `--version` whose output is lost fail.
#[test]
fn help_and_version_into_a_full_disk_fail() {
    for arg in ["--help", "--version"] {
        let full = std::fs::OpenOptions::new()
            .write(true)
            .open("/dev/full")
            .unwrap();
        let r = common::nenv_cmd().arg(arg).stdout(full).output().unwrap();
        fails_with(&r, "standard output: No space left on device");
    }
    // Into a closed pipe: quiet, 141 as the other commands.
    for arg in ["--help", "--version"] {
        let mut child = common::nenv_cmd()
            .arg(arg)
            .stdout(std::process::Stdio::piped())
            .stderr(std::process::Stdio::piped())
            .spawn()
            .unwrap();
        drop(child.stdout.take());
        let r = child.wait_with_output().unwrap();
        assert!(
            matches!(r.status.code(), Some(0) | Some(141)),
            "{arg}: {:?} {}",
            r.status,
            String::from_utf8_lossy(&r.stderr)
        );
        assert!(
            r.stderr.is_empty(),
            "{}",
            String::from_utf8_lossy(&r.stderr)
        );
    }
    let text = ok(&nenv(&["--version"]));
    assert!(text.starts_with("nenv "), "{text}");
}

/// Issue 19, item 15: a direction of length 1e-40 is a direction (its squared length underflows
/// in float32, but the samplers place it): no warning, the density of +X.
#[test]
fn tiny_directions_get_their_density_without_a_warning() {
    let tmp = tempfile::tempdir().unwrap();
    let dirs = tmp.path().join("d.npy");
    write_npy_f32(
        &dirs,
        &[3, 3],
        &[1e-40, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0],
    )
    .unwrap();
    let out = tmp.path().join("p.npy");
    let r = nenv(&["pdf", &map(), "--dirs", s(&dirs), "--out", s(&out)]);
    ok(&r);
    let err = String::from_utf8_lossy(&r.stderr);
    assert!(
        err.contains("1 of 3 directions are NaN, infinite or zero (first at row 2)"),
        "{err}"
    );
    let (_, pdf) = read_npy_f32(&out).unwrap();
    assert!(
        pdf[0] > 0.0 && (pdf[0] / pdf[1] - 1.0).abs() < 1e-5 && pdf[2] == 0.0,
        "{pdf:?}"
    );
}
