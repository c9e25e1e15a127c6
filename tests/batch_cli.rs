//! End-to-end tests of the per-map contract (`nenv eval --each`, `nenv train` over a list) and of
//! `nenv batch` on a local Dask cluster. The trainings on Dask (a killed worker, a rerun) are in
//! python/tests/test_batch.py; here the per-map work is an evaluation of the tabular samplers,
//! which takes no Python.

mod common;

use common::{fails_with, files_in, nenv, nenv_cmd, ok, s};
use std::path::{Path, PathBuf};

/// A small Radiance map (flat RGBE scanlines): a sky gradient and one bright sun at (u, v).
fn write_hdr(path: &Path, w: usize, h: usize, sun: (f64, f64)) {
    let mut data = format!("#?RADIANCE\nFORMAT=32-bit_rle_rgbe\n\n-Y {h} +X {w}\n").into_bytes();
    for y in 0..h {
        for x in 0..w {
            let (u, v) = ((x as f64 + 0.5) / w as f64, (y as f64 + 0.5) / h as f64);
            let d2 = (u - sun.0).powi(2) + (v - sun.1).powi(2);
            let val = 0.2 + 0.8 * (1.0 - v) + 200.0 * (-d2 / 0.002).exp();
            let rgb = [val, 0.9 * val, 0.8 * val];
            let e = rgb[0].log2().floor() as i32 + 1;
            let scale = 256.0 / 2f64.powi(e);
            data.extend(rgb.iter().map(|c| (c * scale) as u8));
            data.push((e + 128) as u8);
        }
    }
    std::fs::write(path, data).unwrap();
}

/// Three maps m0, m1, m2 in `dir/maps`.
fn maps(dir: &Path) -> PathBuf {
    let d = dir.join("maps");
    std::fs::create_dir(&d).unwrap();
    for (i, sun) in [(0.2, 0.3), (0.6, 0.4), (0.85, 0.2)]
        .into_iter()
        .enumerate()
    {
        write_hdr(&d.join(format!("m{i}.hdr")), 64, 32, sun);
    }
    d
}

/// The per-map evaluation: two exact samplers, no scene, short timings.
const EVAL: [&str; 7] = [
    "--methods",
    "pc,hier",
    "--speed-time-s",
    "0.01",
    "--recon-size",
    "32x16",
    "--quiet",
];

fn eval_each(specs: &[&str], lib: &Path, extra: &[&str]) -> std::process::Command {
    let mut c = nenv_cmd();
    c.arg("eval")
        .arg("--each")
        .args(specs)
        .arg("--out")
        .arg(lib);
    c.args(EVAL).args(extra);
    c.env_remove("SLURM_ARRAY_TASK_ID")
        .env_remove("JOB_COMPLETION_INDEX");
    c
}

fn json(path: &Path) -> serde_json::Value {
    let text = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    serde_json::from_str(&text).unwrap()
}

/// The per-map folders of a library (not rows/, report/, batch.*).
fn map_folders(lib: &Path) -> Vec<String> {
    files_in(lib)
        .into_iter()
        .filter(|n| n.starts_with('m') || n.starts_with("bad") || n.starts_with('.'))
        .collect()
}

#[test]
fn a_list_run_keys_a_folder_per_map_skips_done_maps_and_keeps_a_failed_one_as_a_row() {
    let tmp = tempfile::tempdir().unwrap();
    let d = maps(tmp.path());
    std::fs::write(d.join("bad.hdr"), b"not a map").unwrap();
    // A manifest (relative to itself) and a glob, together: four maps, m0 once.
    let list = tmp.path().join("list.txt");
    std::fs::write(&list, "# two maps\nmaps/m0.hdr\nmaps/bad.hdr\n").unwrap();
    let glob = d.join("m[0-2].hdr");
    let lib = tmp.path().join("lib");
    let specs = [s(&list), s(&glob)];
    let o = eval_each(&specs, &lib, &[]).output().unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(1), "{err}");
    let last = err.lines().last().unwrap();
    assert!(
        last.starts_with("error: 1 of 4 maps failed") && last.contains("bad.hdr"),
        "{err}"
    );
    let folders = map_folders(&lib);
    assert_eq!(folders.len(), 3, "{folders:?}");
    for (i, f) in folders.iter().enumerate() {
        // STEM-SHA12-KEY8, each a whole report folder.
        let parts: Vec<&str> = f.split('-').collect();
        assert_eq!(parts[0], format!("m{i}"));
        assert_eq!((parts[1].len(), parts[2].len()), (12, 8), "{f}");
        assert!(lib.join(f).join("report.json").is_file());
    }
    let summary = json(&lib.join("batch.json"));
    assert_eq!(
        (&summary["maps"], &summary["done"], &summary["failed"]),
        (&4.into(), &3.into(), &1.into())
    );
    let rows = summary["rows"].as_array().unwrap();
    assert_eq!(rows[1]["status"], "failed");
    assert!(rows[1]["error"].as_str().unwrap().contains("bad.hdr"));
    assert!(rows[0]["cpu_s"].as_f64().unwrap() > 0.0);
    // The dataset report: both methods over the three maps, the failed map named.
    let report = json(&lib.join("report/report.json"));
    let ds = &report["dataset"];
    assert_eq!(ds["maps"].as_array().unwrap().len(), 3);
    assert_eq!(ds["failures"][0]["map"], s(&d.join("bad.hdr")));
    let pc = ds["methods"]
        .as_array()
        .unwrap()
        .iter()
        .find(|m| m["method"] == "pc")
        .unwrap();
    assert_eq!(pc["maps"], 3);
    let kl = &pc["measures"]["kl"];
    assert!(kl["max"].as_f64().unwrap() >= kl["median"].as_f64().unwrap());
    assert!(kl["std"].as_f64().unwrap().is_finite());
    let md = std::fs::read_to_string(lib.join("report/report.md")).unwrap();
    assert!(
        md.contains("Mean and standard deviation over the maps"),
        "{md}"
    );
    assert!(md.contains("Over the dataset (3 maps)"), "{md}");
    assert!(lib.join("report/index.html").is_file());

    // The listing says what is done; a rerun skips the three, tries the bad map again.
    let listed = ok(&eval_each(&specs, &lib, &["--list"]).output().unwrap());
    let entries: Vec<serde_json::Value> = listed
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    let done: Vec<bool> = entries.iter().map(|e| e["done"] == true).collect();
    assert_eq!(done, [true, false, true, true]);
    let o = eval_each(&specs, &lib, &[]).output().unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(1), "{err}");
    assert_eq!(err.matches("skipped").count(), 3, "{err}");
    assert_eq!(map_folders(&lib), folders);
    // Another recipe is another key: nothing of it is done.
    let mut other = vec!["eval", "--each", specs[0], specs[1], "--out", s(&lib)];
    other.extend(["--methods", "pc", "--list"]);
    let listed = ok(&nenv(&other));
    assert!(!listed.contains("\"done\":true"), "{listed}");
}

#[test]
fn index_runs_exactly_one_map_and_the_job_array_variables_choose_it() {
    let tmp = tempfile::tempdir().unwrap();
    let d = maps(tmp.path());
    let lib = tmp.path().join("lib");
    let specs = [s(&d)];
    ok(&eval_each(&specs, &lib, &["--index", "1"]).output().unwrap());
    let one = map_folders(&lib);
    assert_eq!(one.len(), 1, "{one:?}");
    assert!(one[0].starts_with("m1-"), "{one:?}");
    assert!(!lib.join("batch.json").exists());
    let o = eval_each(&specs, &lib, &[])
        .env("SLURM_ARRAY_TASK_ID", "2")
        .output()
        .unwrap();
    ok(&o);
    let o = eval_each(&specs, &lib, &[])
        .env("JOB_COMPLETION_INDEX", "0")
        .output()
        .unwrap();
    ok(&o);
    let all = map_folders(&lib);
    assert_eq!(all.len(), 3, "{all:?}");
    // The summary of what the array did.
    let out = ok(&eval_each(&specs, &lib, &["--summary"]).output().unwrap());
    assert!(out.contains("3 maps: 3 done, 0 failed"), "{out}");
    assert!(lib.join("report/report.json").is_file());
    fails_with(
        &eval_each(&specs, &lib, &["--index", "3"]).output().unwrap(),
        "--index 3: the list has 3 maps",
    );
    fails_with(
        &eval_each(&specs, &lib, &[])
            .env("SLURM_ARRAY_TASK_ID", "x")
            .output()
            .unwrap(),
        "$SLURM_ARRAY_TASK_ID=\"x\": not an index",
    );
}

#[test]
fn list_options_are_refused_where_they_do_not_apply() {
    let tmp = tempfile::tempdir().unwrap();
    let d = maps(tmp.path());
    let lib = tmp.path().join("lib");
    let (dm, l) = (s(&d), s(&lib));
    fails_with(
        &nenv(&["eval", dm, "--out", l, "--index", "0"]),
        "need --each",
    );
    fails_with(
        &nenv(&["train", dm, "--out", l, "--force"]),
        "--force: not with a list of maps",
    );
    fails_with(
        &nenv(&["train", s(&d.join("*.exr")), "--out", l]),
        "matches no file",
    );
    fails_with(
        &nenv(&["train", dm, "--out", l, "--index", "5"]),
        "--index 5: the list has 3 maps",
    );
    assert!(!lib.join("rows").exists());
}

#[test]
fn nenv_batch_runs_the_list_on_a_local_dask_cluster() {
    let tmp = tempfile::tempdir().unwrap();
    let d = maps(tmp.path());
    let lib = tmp.path().join("lib");
    let mut args = vec![
        "batch",
        "eval",
        s(&d),
        "--out",
        s(&lib),
        "--workers",
        "2",
        "--",
    ];
    args.extend(EVAL);
    let out = ok(&nenv(&args));
    assert!(out.contains("3 maps: 3 done, 0 failed"), "{out}");
    assert_eq!(map_folders(&lib).len(), 3);
    let report = json(&lib.join("report/report.json"));
    assert_eq!(report["dataset"]["maps"].as_array().unwrap().len(), 3);
    // Everything done: the rerun starts no cluster and skips all three.
    let o = nenv(&args);
    let err = String::from_utf8_lossy(&o.stderr);
    ok(&o);
    assert_eq!(err.matches("skipped").count(), 3, "{err}");
    assert!(!err.contains("Dask scheduler"), "{err}");
}

#[test]
fn an_evaluation_keys_its_folder_by_the_models_it_finds_too() {
    let tmp = tempfile::tempdir().unwrap();
    let d = maps(tmp.path());
    let lib = tmp.path().join("lib");
    let models = tmp.path().join("models");
    std::fs::create_dir(&models).unwrap();
    let specs = [s(&d)];
    let search = ["--model-search", s(&models)];
    ok(&eval_each(&specs, &lib, &search)
        .arg("--index")
        .arg("0")
        .output()
        .unwrap());
    let listed = |extra: &[&str]| -> Vec<serde_json::Value> {
        let out = ok(&eval_each(&specs, &lib, extra)
            .arg("--list")
            .output()
            .unwrap());
        out.lines()
            .map(|l| serde_json::from_str(l).unwrap())
            .collect()
    };
    let before = listed(&search);
    assert_eq!(before[0]["done"], true);
    // A model of m0 appears in the search folder: m0's evaluation is not done any more (another
    // folder), the other maps keep theirs.
    let sha = before[0]["name"]
        .as_str()
        .unwrap()
        .split('-')
        .nth(1)
        .unwrap()
        .to_string();
    let full = sha256sum(&d.join("m0.hdr"));
    assert!(full.starts_with(&sha));
    let m = models.join("m0-model");
    std::fs::create_dir(&m).unwrap();
    std::fs::write(
        m.join("nenv.json"),
        format!("{{\"source\": {{\"sha256\": \"{full}\"}}}}"),
    )
    .unwrap();
    let after = listed(&search);
    assert_eq!(after[0]["done"], false);
    assert_ne!(after[0]["name"], before[0]["name"]);
    assert_eq!(after[1]["name"], before[1]["name"]);
}

/// The SHA-256 of a file, by `sha256sum` (the test does not link nenv's own).
fn sha256sum(p: &Path) -> String {
    let o = std::process::Command::new("sha256sum")
        .arg(p)
        .output()
        .unwrap();
    String::from_utf8_lossy(&o.stdout)
        .split_whitespace()
        .next()
        .unwrap()
        .to_string()
}
