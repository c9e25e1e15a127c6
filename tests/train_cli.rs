//! End-to-end test of `nenv train`: prepare, the Python trainer and the Rust check of the folder.

mod common;

use common::{asset, nenv};

#[test]
fn train_writes_a_checked_model_folder() {
    let map = asset("noon_grass_1k.hdr");
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("model");
    let o = nenv(&[
        "train",
        map.to_str().unwrap(),
        "--config",
        "tiny",
        "--res",
        "32x16",
        "--out",
        out.to_str().unwrap(),
        "--quiet",
        "--set",
        "flow_train.iterations=20",
        "--set",
        "siren_train.iterations=20",
    ]);
    let stderr = String::from_utf8_lossy(&o.stderr);
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(o.status.success(), "stdout: {stdout}\nstderr: {stderr}");
    assert!(stdout.contains("golden values reproduced"), "{stdout}");
    for f in [
        "nenv.json",
        "flow_sample.onnx",
        "flow_pdf.onnx",
        "radiance.onnx",
    ] {
        assert!(out.join(f).is_file(), "{f} missing");
    }
    assert!(!out.join(".prepared").exists(), "prepared data left behind");
    let m: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("nenv.json")).unwrap()).unwrap();
    assert_eq!(m["training_resolution"], serde_json::json!([32, 16]));
    assert_eq!(m["source"]["width"], 1024);
    assert_eq!(m["training"]["flow"]["iterations"], 20);
}

#[test]
fn train_rejects_an_unknown_config_in_one_line() {
    let tmp = tempfile::tempdir().unwrap();
    let o = nenv(&[
        "train",
        "whatever.hdr",
        "--config",
        "huge",
        "--out",
        tmp.path().to_str().unwrap(),
    ]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(1), "{err}");
    assert_eq!(err.lines().count(), 1, "{err}");
    assert!(
        err.starts_with("error: ") && err.contains("unknown config"),
        "{err}"
    );
}
