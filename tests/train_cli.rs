//! End-to-end tests of `nenv train`: prepare, the Python trainer, the Rust check of the folder, and
//! what is left on disk when something goes wrong.

mod common;

use common::{asset, files_in as names, nenv, s};
use std::process::Output;

fn map() -> String {
    s(&asset("noon_grass_1k.hdr")).to_owned()
}

/// A quick tiny training: 32x16, 20 steps of each network (`--config tiny` unless `extra` names
/// another).
fn quick<'a>(out: &'a str, extra: &[&'a str]) -> Vec<&'a str> {
    let mut v = vec![];
    if !extra.contains(&"--config") {
        v.extend(["--config", "tiny"]);
    }
    v.extend([
        "--res",
        "32x16",
        "--out",
        out,
        "--quiet",
        "--set",
        "flow_train.iterations=20",
        "--set",
        "siren_train.iterations=20",
    ]);
    v.extend_from_slice(extra);
    v
}

fn train(out: &str, extra: &[&str]) -> Output {
    let m = map();
    let mut args = vec!["train", m.as_str()];
    args.extend(quick(out, extra));
    nenv(&args)
}

fn one_line_error(o: &Output) -> String {
    let err = String::from_utf8_lossy(&o.stderr).into_owned();
    assert_eq!(o.status.code(), Some(1), "{err}");
    let last = err.lines().last().unwrap_or("").to_string();
    assert!(last.starts_with("error: "), "{err}");
    last
}

#[test]
fn train_writes_a_checked_model_folder_and_resumes_from_its_checkpoint() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("model");
    let o = train(out.to_str().unwrap(), &["--keep-checkpoint"]);
    let stderr = String::from_utf8_lossy(&o.stderr);
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(o.status.success(), "stdout: {stdout}\nstderr: {stderr}");
    assert!(stdout.contains("golden values reproduced"), "{stdout}");
    assert_eq!(
        names(&out),
        [
            "flow_pdf.onnx",
            "flow_sample.onnx",
            "nenv.json",
            "radiance.onnx"
        ]
    );
    assert_eq!(names(tmp.path()), ["model", "model.checkpoint.pt"]);
    let m: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("nenv.json")).unwrap()).unwrap();
    assert_eq!(m["training_resolution"], serde_json::json!([32, 16]));
    assert_eq!(m["source"]["width"], 1024);
    assert_eq!(m["training"]["flow"]["iterations"], 20);
    assert_eq!(m["parts"], serde_json::json!(["flow", "radiance"]));
    // metrics against the map at its own resolution
    assert_eq!(m["metrics"]["native_cells"], serde_json::json!([1024, 512]));
    assert_eq!(m["metrics"]["kl_cells"], serde_json::json!([512, 256]));

    // an existing result is not replaced without --force, and nothing is done
    let o = train(out.to_str().unwrap(), &[]);
    assert!(one_line_error(&o).contains("--force"));
    assert_eq!(names(tmp.path()), ["model", "model.checkpoint.pt"]);

    // the checkpoint exports again without training
    let out2 = tmp.path().join("again");
    let ckpt = tmp.path().join("model.checkpoint.pt");
    let o = train(
        out2.to_str().unwrap(),
        &["--resume", ckpt.to_str().unwrap()],
    );
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let m2: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out2.join("nenv.json")).unwrap()).unwrap();
    assert_eq!(m2["training"], m["training"]);
    assert_eq!(m2["golden"]["flow_pdf"], m["golden"]["flow_pdf"]);
    assert_eq!(names(tmp.path()), ["again", "model", "model.checkpoint.pt"]);
}

#[test]
fn bad_arguments_fail_in_one_line_before_any_work() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("m");
    let o = train(out.to_str().unwrap(), &["--config", "huge"]);
    assert!(one_line_error(&o).contains("unknown config"));
    let o = train(out.to_str().unwrap(), &["--set", "flow.batch_norm=flase"]);
    assert!(one_line_error(&o).contains("not a boolean"));
    let o = train(out.to_str().unwrap(), &["--parts", "sky"]);
    assert!(one_line_error(&o).contains("parts"));
    let o = train(out.to_str().unwrap(), &["--python", "/nonexistent/python"]);
    assert!(one_line_error(&o).contains("/nonexistent/python"));
    // nothing was created: no model folder, no working folder, no prepared data
    assert!(names(tmp.path()).is_empty(), "{:?}", names(tmp.path()));
}

#[test]
fn a_failing_trainer_leaves_nothing_behind() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("m");
    // 1000 bins of at least 1e-3 do not fit in [0, 1]: the trainer fails when it builds the flow
    let o = train(out.to_str().unwrap(), &["--set", "flow.bins=1000"]);
    assert!(one_line_error(&o).contains("too large"));
    assert!(names(tmp.path()).is_empty(), "{:?}", names(tmp.path()));
    // an existing folder survives a failed --force
    std::fs::create_dir(&out).unwrap();
    std::fs::write(out.join("keep.txt"), "x").unwrap();
    std::fs::write(out.join("nenv.json"), "{}").unwrap();
    let o = train(
        out.to_str().unwrap(),
        &["--force", "--set", "flow.bins=1000"],
    );
    assert!(one_line_error(&o).contains("too large"));
    assert_eq!(names(tmp.path()), ["m"]);
    assert_eq!(names(&out), ["keep.txt", "nenv.json"]);
}

#[test]
fn an_interrupt_during_training_leaves_nothing_behind() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("m");
    let m = map();
    let mut child = common::nenv_cmd()
        .args([
            "train",
            m.as_str(),
            "--config",
            "tiny",
            "--res",
            "32x16",
            "--quiet",
        ])
        .args(["--set", "flow_train.iterations=1000000", "--out", s(&out)])
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap();
    // wait until the trainer is at work (its working folder holds the prepared map)
    let t0 = std::time::Instant::now();
    while !names(tmp.path())
        .iter()
        .any(|n| n.starts_with(".m.nenv-train"))
        || t0.elapsed().as_secs() < 4
    {
        assert!(t0.elapsed().as_secs() < 120, "the trainer never started");
        std::thread::sleep(std::time::Duration::from_millis(200));
    }
    let pid = child.id().to_string();
    // The trainer: the one child once the map is prepared.
    let prepared = || {
        names(tmp.path())
            .iter()
            .any(|n| n.starts_with(".m.nenv-train") && tmp.path().join(n).join("prepared").is_dir())
    };
    let mut trainers = Vec::new();
    while trainers.len() != 1 || !prepared() {
        assert!(t0.elapsed().as_secs() < 120, "the trainer never started");
        std::thread::sleep(std::time::Duration::from_millis(100));
        trainers = children_of(child.id());
    }
    assert!(std::process::Command::new("kill")
        .args(["-INT", &pid])
        .status()
        .unwrap()
        .success());
    let status = child.wait().unwrap();
    assert_eq!(status.code(), Some(130));
    // nenv has stopped the trainer before it exited: nothing can be written afterwards.
    let trainer = format!("/proc/{}", trainers[0]);
    assert!(
        !std::path::Path::new(&trainer).exists(),
        "the trainer outlived nenv"
    );
    // the trainer (told by its parent's death) removes its own files too
    let t1 = std::time::Instant::now();
    while !names(tmp.path()).is_empty() && t1.elapsed().as_secs() < 20 {
        std::thread::sleep(std::time::Duration::from_millis(200));
    }
    assert!(names(tmp.path()).is_empty(), "{:?}", names(tmp.path()));
}

/// The processes whose parent is `pid` (from /proc).
fn children_of(pid: u32) -> Vec<u32> {
    let mut v = Vec::new();
    for e in std::fs::read_dir("/proc").unwrap().flatten() {
        let Ok(stat) = std::fs::read_to_string(e.path().join("stat")) else {
            continue;
        };
        // pid (comm) state ppid ...: the comm may hold spaces, so split after its ')'.
        let Some((head, rest)) = stat.rsplit_once(')') else {
            continue;
        };
        let ppid = rest
            .split_whitespace()
            .nth(1)
            .and_then(|p| p.parse::<u32>().ok());
        if ppid == Some(pid) {
            if let Some(me) = head.split_whitespace().next().and_then(|p| p.parse().ok()) {
                v.push(me);
            }
        }
    }
    v
}

#[test]
fn trainer_errors_are_said_once_and_in_nenvs_words() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("m");
    // A value outside the config's bounds: refused by the argument check, naming the field.
    let o = train(s(&out), &["--set", "flow.hidden=-5"]);
    assert!(one_line_error(&o).contains("flow.hidden = -5: must be in 1..="));
    // A failure inside the trainer: one error line, not the trainer's and then nenv's.
    let o = train(s(&out), &["--set", "flow.bins=1000"]);
    one_line_error(&o);
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(
        err.lines().filter(|l| l.contains("error: ")).count(),
        1,
        "{err}"
    );
    // A file that is not a checkpoint: said so, without calling it the kept networks.
    let readme = common::repo().join("README.md");
    let o = train(s(&out), &["--resume", s(&readme)]);
    let e = one_line_error(&o);
    assert!(e.contains("README.md") && !e.contains("kept in"), "{e}");
    assert!(names(tmp.path()).is_empty(), "{:?}", names(tmp.path()));
}

#[test]
fn a_list_training_cut_short_by_its_budget_says_so_in_the_summary() {
    // One map through the per-map contract; a CPU budget far below what the flow's steps cost
    // stops it early: the summary row and batch.md name it, an uncut one does not.
    let tmp = tempfile::tempdir().unwrap();
    let lib = tmp.path().join("lib");
    let m = map();
    let run = |lib: &std::path::Path, extra: &[&str]| {
        let mut args = vec!["train", m.as_str(), "--index", "0"];
        args.extend(quick(s(lib), extra));
        let o = nenv(&args);
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        let mut args = vec!["train", m.as_str(), "--summary"];
        args.extend(quick(s(lib), extra));
        let o = nenv(&args);
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        let text = std::fs::read_to_string(lib.join("batch.json")).unwrap();
        let j: serde_json::Value = serde_json::from_str(&text).unwrap();
        let md = std::fs::read_to_string(lib.join("batch.md")).unwrap();
        (j["rows"][0]["model"].clone(), md)
    };
    let (model, md) = run(&lib, &[]);
    assert_eq!(model["cut_short"], false, "{model}");
    assert_eq!(model["flow_iterations"], 20, "{model}");
    assert!(!md.contains("(cut short)"), "{md}");
    let cut = [
        "--set",
        "flow_train.iterations=1000000",
        "--set",
        "flow_train.cpu_budget_s=0.2",
    ];
    let (model, md) = run(&tmp.path().join("cut"), &cut);
    assert_eq!(model["cut_short"], true, "{model}");
    let it = model["flow_iterations"].as_u64().unwrap();
    assert!(it > 0 && it < 1_000_000, "{model}");
    assert!(md.contains("(cut short)"), "{md}");
}
