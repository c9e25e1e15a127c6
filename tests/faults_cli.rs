//! The fault suite: what happens around the work when things go wrong. Each case runs the binary
//! and asserts the exit code, the one-line message and the files on disk afterwards: closed and
//! full standard output, read-only and missing output folders, an output that is an input, dotted
//! names, existing results, a full disk, SIGINT/SIGTERM during a long write or a render, values
//! past their bounds, and the warnings for input that would otherwise be used silently.
//!
//! The output policy under test is `src/output.rs`. Neural-model faults (a truncated ONNX Runtime
//! library, a graph that outputs NaN) live with the neural tests in `tests/neural_cli.rs`; they can
//! use the same helpers (`common::fails_with`, `common::files_in`).

mod common;

use common::{asset, fails_with, files_in, nenv, nenv_cmd, nenv_in, ok, s, write_scene, QUAD};
use nenv_core::io::write_exr;
use nenv_core::npy::{read_npy_f32, write_npy_f32};
use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};
use std::time::{Duration, Instant};

fn map() -> PathBuf {
    asset("noon_grass_1k.hdr")
}

/// A folder no file can be created in, even by root: a 0555 folder, or `/sys/kernel` when the
/// permission bits do not stop us (root).
fn read_only_dir(tmp: &Path) -> PathBuf {
    use std::os::unix::fs::PermissionsExt;
    let d = tmp.join("ro");
    std::fs::create_dir(&d).unwrap();
    std::fs::set_permissions(&d, std::fs::Permissions::from_mode(0o555)).unwrap();
    if std::fs::write(d.join("probe"), b"").is_err() {
        return d;
    }
    std::fs::remove_file(d.join("probe")).unwrap();
    let sys = PathBuf::from("/sys/kernel");
    assert!(
        sys.is_dir() && std::fs::write(sys.join("nenv-probe"), b"").is_err(),
        "no read-only folder available for this test"
    );
    sys
}

/// Runs `cmd` with its standard output on a pipe whose reading end is already closed.
fn with_closed_stdout(mut cmd: Command) -> Output {
    let (reader, writer) = std::io::pipe().unwrap();
    drop(reader);
    cmd.stdout(writer).stderr(Stdio::piped());
    cmd.output().unwrap()
}

/// Runs `cmd` with its standard output on `/dev/full` (every write fails with ENOSPC).
fn with_full_stdout(mut cmd: Command) -> Output {
    let full = std::fs::OpenOptions::new()
        .write(true)
        .open("/dev/full")
        .unwrap();
    cmd.stdout(full).stderr(Stdio::piped());
    cmd.output().unwrap()
}

fn cmd(args: &[&str]) -> Command {
    let mut c = nenv_cmd();
    c.args(args);
    c
}

fn stderr(out: &Output) -> String {
    String::from_utf8_lossy(&out.stderr).into_owned()
}

#[test]
fn a_closed_stdout_ends_quietly_and_a_full_one_is_a_one_line_error() {
    let tmp = tempfile::tempdir().unwrap();
    let m = map();
    let scene = write_scene(tmp.path(), "q.toml", QUAD);
    let reports: Vec<Vec<String>> = vec![
        vec!["info".into(), s(&m).into()],
        vec!["info".into(), "--json".into(), s(&m).into()],
        vec!["conventions".into()],
    ];
    for args in &reports {
        let args: Vec<&str> = args.iter().map(String::as_str).collect();
        // 141 is what a shell reports for a process ended by SIGPIPE: quiet, as `cat` does.
        let out = with_closed_stdout(cmd(&args));
        assert_eq!(out.status.code(), Some(141), "{args:?}: {}", stderr(&out));
        assert_eq!(stderr(&out), "", "{args:?}");
        let out = with_full_stdout(cmd(&args));
        fails_with(&out, "standard output: No space left on device");
    }
    // Commands whose results are files: the files are complete, and the message says so.
    let prep = tmp.path().join("prep");
    let out = with_full_stdout(cmd(&["prepare", s(&m), "--res", "8x4", "--out", s(&prep)]));
    fails_with(&out, "standard output: No space left on device");
    fails_with(&out, "prepared");
    assert_eq!(files_in(&prep), ["prepared.json", "rgb.npy", "weights.npy"]);
    let prefix = tmp.path().join("r");
    let mut c = cmd(&["render", s(&scene), "-q", "-o", s(&prefix)]);
    c.current_dir(tmp.path());
    let out = with_closed_stdout(c);
    assert_eq!(out.status.code(), Some(141), "{}", stderr(&out));
    assert!(tmp.path().join("r.exr").is_file() && tmp.path().join("r.png").is_file());
}

#[test]
fn outputs_are_checked_before_the_work() {
    let tmp = tempfile::tempdir().unwrap();
    let ro = read_only_dir(tmp.path());
    let missing_map = tmp.path().join("missing.hdr");
    // The output is refused before the (missing) map is even opened.
    let out = nenv(&[
        "sample",
        s(&missing_map),
        "--n",
        "10",
        "--out",
        s(&ro.join("s.npy")),
    ]);
    fails_with(&out, "cannot write in this folder");
    fails_with(&out, s(&ro));
    let out = nenv(&[
        "pdf",
        s(&missing_map),
        "--res",
        "8x4",
        "--out",
        s(&ro.join("p.exr")),
    ]);
    fails_with(&out, "cannot write in this folder");
    let scene = write_scene(tmp.path(), "q.toml", QUAD);
    let out = nenv(&["render", s(&scene), "-q", "-o", s(&ro.join("r"))]);
    fails_with(&out, "cannot write in this folder");
    let out = nenv(&[
        "prepare",
        s(&missing_map),
        "--res",
        "8x4",
        "--out",
        s(&ro.join("p")),
    ]);
    fails_with(&out, s(&ro.join("p")));
    if ro.starts_with(tmp.path()) {
        assert!(files_in(&ro).is_empty());
    }
    // A file where a folder should be.
    let file = tmp.path().join("file");
    std::fs::write(&file, b"keep").unwrap();
    let out = nenv(&[
        "sample",
        s(&map()),
        "--n",
        "10",
        "--out",
        s(&file.join("s.npy")),
    ]);
    fails_with(&out, "is not a folder");
    assert_eq!(std::fs::read(&file).unwrap(), b"keep");
}

#[test]
fn missing_folders_are_created_and_removed_again_on_failure() {
    let tmp = tempfile::tempdir().unwrap();
    let deep = tmp.path().join("a/b/s.npy");
    ok(&nenv(&[
        "sample",
        s(&map()),
        "--n",
        "10",
        "--out",
        s(&deep),
    ]));
    assert_eq!(read_npy_f32(&deep).unwrap().0, [10, 4]);
    let other = tmp.path().join("x/y/s.npy");
    let out = nenv(&[
        "sample",
        s(&tmp.path().join("missing.hdr")),
        "--n",
        "10",
        "--out",
        s(&other),
    ]);
    fails_with(&out, "missing.hdr");
    assert_eq!(
        files_in(tmp.path()),
        ["a"],
        "the folders made for the output remain"
    );
    // The same for a render whose scene fails to build.
    let scene = write_scene(tmp.path(), "bad.toml", &QUAD.replace("spp = 2", "spp = 0"));
    let out = nenv_in(tmp.path(), &["render", s(&scene), "-q"]);
    fails_with(&out, "spp");
    assert_eq!(files_in(tmp.path()), ["a", "bad.toml"]);
}

#[test]
fn an_input_is_never_an_output_and_results_are_replaced_only_with_force() {
    let tmp = tempfile::tempdir().unwrap();
    let m = map();
    let dirs = tmp.path().join("d.npy");
    ok(&nenv(&["sample", s(&m), "--n", "50", "--out", s(&dirs)]));
    let before = std::fs::read(&dirs).unwrap();
    for force in [&[][..], &["--force"]] {
        let mut args = vec!["pdf", s(&m), "--dirs", s(&dirs), "--out", s(&dirs)];
        args.extend_from_slice(force);
        fails_with(&nenv(&args), "is also an input");
        assert_eq!(std::fs::read(&dirs).unwrap(), before);
    }
    // The scene's map as the render's output.
    let exr = tmp.path().join("env.exr");
    write_exr(&exr, 4, 2, &[[1.0; 3]; 8]).unwrap();
    let scene = write_scene(
        tmp.path(),
        "m.toml",
        &QUAD.replace(
            "sampler = \"uniform\"\nradiance = \"constant\"",
            "map = \"env.exr\"\nsampler = \"pc\"\nradiance = \"image\"",
        ),
    );
    let env_before = std::fs::read(&exr).unwrap();
    let out = nenv(&[
        "render",
        s(&scene),
        "-q",
        "--force",
        "-o",
        s(&tmp.path().join("env")),
    ]);
    fails_with(&out, "is also an input");
    assert_eq!(std::fs::read(&exr).unwrap(), env_before);
    // An existing result: refused, untouched; replaced with --force.
    let again = nenv(&["sample", s(&m), "--n", "7", "--out", s(&dirs)]);
    fails_with(&again, "exists (pass --force to replace it)");
    assert_eq!(std::fs::read(&dirs).unwrap(), before);
    ok(&nenv(&[
        "sample",
        s(&m),
        "--n",
        "7",
        "--out",
        s(&dirs),
        "--force",
    ]));
    assert_eq!(read_npy_f32(&dirs).unwrap().0, [7, 4]);
    // Half of a render pair present: refused, nothing written.
    let prefix = tmp.path().join("half");
    std::fs::write(tmp.path().join("half.png"), b"old").unwrap();
    let out = nenv(&["render", s(&scene), "-q", "-o", s(&prefix)]);
    fails_with(&out, "half.png: exists");
    assert!(!tmp.path().join("half.exr").exists());
    ok(&nenv(&[
        "render",
        s(&scene),
        "-q",
        "-o",
        s(&prefix),
        "--force",
    ]));
    assert_ne!(std::fs::read(tmp.path().join("half.png")).unwrap(), b"old");
    // A second prepare into the same folder.
    let prep = tmp.path().join("prep");
    ok(&nenv(&[
        "prepare",
        s(&m),
        "--res",
        "8x4",
        "--out",
        s(&prep),
    ]));
    let out = nenv(&["prepare", s(&m), "--res", "16x8", "--out", s(&prep)]);
    fails_with(&out, "exists (pass --force");
    assert_eq!(read_npy_f32(&prep.join("rgb.npy")).unwrap().0, [4, 8, 3]);
    ok(&nenv(&[
        "prepare",
        s(&m),
        "--res",
        "16x8",
        "--out",
        s(&prep),
        "--force",
    ]));
    assert_eq!(read_npy_f32(&prep.join("rgb.npy")).unwrap().0, [8, 16, 3]);
}

#[test]
fn names_are_taken_as_given() {
    let tmp = tempfile::tempdir().unwrap();
    let work = tmp.path();
    let scene = write_scene(work, "studio.v2.toml", QUAD);
    for run in ["out/run.1", "out/run.2"] {
        ok(&nenv_in(work, &["render", s(&scene), "-q", "-o", run]));
    }
    // The default name keeps the scene's dots; a folder output gets the default name.
    ok(&nenv_in(work, &["render", s(&scene), "-q"]));
    ok(&nenv_in(
        work,
        &["render", s(&scene), "-q", "-o", "pics/", "--spp", "1"],
    ));
    assert_eq!(
        files_in(&work.join("out")),
        [
            "run.1.exr",
            "run.1.png",
            "run.2.exr",
            "run.2.png",
            "studio.v2_uniform_constant.exr",
            "studio.v2_uniform_constant.png"
        ]
    );
    assert_eq!(
        files_in(&work.join("pics")),
        [
            "studio.v2_uniform_constant.exr",
            "studio.v2_uniform_constant.png"
        ]
    );
    // A final .exr is the format, not part of the name.
    ok(&nenv_in(work, &["render", s(&scene), "-q", "-o", "x.exr"]));
    assert!(work.join("x.exr").is_file() && work.join("x.png").is_file());
    // sample and pdf need the extension they write, and say so.
    let out = nenv_in(work, &["sample", s(&map()), "--n", "5", "--out", "s.1"]);
    fails_with(&out, "s.1: the output must be a .npy file");
    ok(&nenv_in(
        work,
        &["sample", s(&map()), "--n", "5", "--out", "s.1.npy"],
    ));
    assert!(work.join("s.1.npy").is_file());
}

/// Runs `cmd` with the file-size limit `bytes` (writes past it fail with EFBIG, as on a full
/// disk) and SIGXFSZ ignored.
fn with_file_size_limit(mut cmd: Command, bytes: u64) -> Output {
    use std::os::unix::process::CommandExt;
    // SAFETY: only async-signal-safe calls between fork and exec.
    unsafe {
        cmd.pre_exec(move || {
            libc::signal(libc::SIGXFSZ, libc::SIG_IGN);
            let lim = libc::rlimit {
                rlim_cur: bytes,
                rlim_max: bytes,
            };
            if libc::setrlimit(libc::RLIMIT_FSIZE, &lim) != 0 {
                return Err(std::io::Error::last_os_error());
            }
            Ok(())
        });
    }
    cmd.output().unwrap()
}

#[test]
fn a_full_disk_is_a_one_line_error_and_leaves_nothing() {
    let tmp = tempfile::tempdir().unwrap();
    let out_dir = tmp.path().join("o");
    let limit = 200_000;
    let runs: Vec<Vec<String>> = vec![
        [
            "sample",
            s(&map()),
            "--n",
            "100000",
            "--out",
            s(&out_dir.join("s.npy")),
        ]
        .map(String::from)
        .to_vec(),
        [
            "pdf",
            s(&map()),
            "--res",
            "512x256",
            "--out",
            s(&out_dir.join("p.exr")),
        ]
        .map(String::from)
        .to_vec(),
        [
            "prepare",
            s(&map()),
            "--res",
            "256x128",
            "--out",
            s(&out_dir),
        ]
        .map(String::from)
        .to_vec(),
    ];
    for args in &runs {
        let args: Vec<&str> = args.iter().map(String::as_str).collect();
        let out = with_file_size_limit(cmd(&args), limit);
        fails_with(&out, "File too large");
        fails_with(&out, s(&out_dir));
        assert!(!out_dir.exists(), "{args:?}: {:?}", files_in(&out_dir));
    }
}

/// Starts `cmd`, waits until `ready()` holds, then sends `signal`; returns the output.
fn interrupt_when(mut cmd: Command, ready: impl Fn() -> bool, signal: i32) -> Output {
    let child = cmd
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let t0 = Instant::now();
    while !ready() {
        assert!(
            t0.elapsed() < Duration::from_secs(60),
            "the command never got ready"
        );
        std::thread::sleep(Duration::from_millis(2));
    }
    // SAFETY: kill(2) on our own child's pid.
    assert_eq!(unsafe { libc::kill(child.id() as i32, signal) }, 0);
    child.wait_with_output().unwrap()
}

#[test]
fn an_interrupt_during_a_long_write_leaves_nothing() {
    let tmp = tempfile::tempdir().unwrap();
    for (signal, code) in [(libc::SIGINT, 130), (libc::SIGTERM, 143)] {
        let dir = tmp.path().join("new/dir");
        let out = dir.join("s.npy");
        // 2^27 samples (2 GiB): streamed, so the temporary file grows while it is interrupted.
        let c = cmd(&["sample", s(&map()), "--n", "134217728", "--out", s(&out)]);
        let growing = || {
            std::fs::read_dir(&dir)
                .ok()
                .and_then(|mut rd| rd.next())
                .is_some_and(|e| e.is_ok_and(|e| e.metadata().is_ok_and(|m| m.len() > 1 << 20)))
        };
        let run = interrupt_when(c, growing, signal);
        assert_eq!(run.status.code(), Some(code), "{}", stderr(&run));
        assert!(
            !tmp.path().join("new").exists(),
            "left behind: {:?}",
            files_in(&dir)
        );
    }
}

#[test]
fn an_interrupted_render_writes_neither_file() {
    let tmp = tempfile::tempdir().unwrap();
    // Long enough to be interrupted while rendering: 64x48 pixels at 2^16 samples each.
    let scene = write_scene(
        tmp.path(),
        "long.toml",
        &QUAD
            .replace("spp = 2", "spp = 65536")
            .replace("width = 16\nheight = 12", "width = 64\nheight = 48"),
    );
    let out_dir = tmp.path().join("out");
    let mut c = cmd(&["render", s(&scene), "-q"]);
    c.current_dir(tmp.path());
    // The output folder is made before the work starts.
    let run = interrupt_when(c, || out_dir.is_dir(), libc::SIGINT);
    assert_eq!(run.status.code(), Some(130), "{}", stderr(&run));
    assert_eq!(files_in(tmp.path()), ["long.toml"]);
}

#[test]
fn values_past_their_bounds_fail_before_any_work_with_the_bound() {
    let tmp = tempfile::tempdir().unwrap();
    let m = map();
    let scene = write_scene(tmp.path(), "q.toml", QUAD);
    let big_tile = write_scene(
        tmp.path(),
        "tile.toml",
        &QUAD.replace("threads = 1", "threads = 1\ntile_size = 100000"),
    );
    let o = tmp.path().join("o");
    let npy = o.join("x.npy");
    let (png, r) = (o.join("p.png"), o.join("r"));
    let (npy, png, r) = (s(&npy), s(&png), s(&r));
    let cases: Vec<(Vec<&str>, &str)> = vec![
        (
            vec!["sample", s(&m), "--n", "2147483649", "--out", npy],
            "1..=2147483648",
        ),
        (
            vec!["sample", s(&m), "--n", "0", "--out", npy],
            "1..=2147483648",
        ),
        (
            vec!["pdf", s(&m), "--res", "100000x100000", "--out", npy],
            "1x1..8192x8192",
        ),
        (
            vec![
                "pdf",
                s(&m),
                "--res",
                "64x32",
                "--decades",
                "1e9",
                "--out",
                png,
            ],
            "(0, 100]",
        ),
        (
            vec!["prepare", s(&m), "--res", "9000x4", "--out", s(&o)],
            "1x1..8192x8192",
        ),
        (
            vec![
                "render",
                s(&scene),
                "-q",
                "--threads",
                "18446744073709551615",
                "-o",
                r,
            ],
            "--threads 18446744073709551615: must be in 0..=",
        ),
        (
            vec!["render", s(&big_tile), "-q", "-o", r],
            "tile_size: 100000: must be in 1..=",
        ),
        (
            vec!["render", s(&scene), "-q", "--exposure", "nan", "-o", r],
            "-64..=64",
        ),
        (
            vec!["render", s(&scene), "-q", "--exposure", "1e9", "-o", r],
            "-64..=64",
        ),
    ];
    for (args, want) in cases {
        let out = nenv(&args);
        fails_with(&out, want);
        assert_eq!(files_in(tmp.path()), ["q.toml", "tile.toml"], "{args:?}");
    }
}

#[test]
fn input_used_silently_before_now_gets_a_warning() {
    let tmp = tempfile::tempdir().unwrap();
    let m = map();
    // NaN and zero directions: a warning that counts them; their density is 0.
    let dirs = tmp.path().join("d.npy");
    write_npy_f32(
        &dirs,
        &[3, 3],
        &[0.0, 1.0, 0.0, f32::NAN, 0.0, 0.0, 0.0, 0.0, 0.0],
    )
    .unwrap();
    let p = tmp.path().join("p.npy");
    let out = nenv(&["pdf", s(&m), "--dirs", s(&dirs), "--out", s(&p)]);
    ok(&out);
    let err = stderr(&out);
    assert!(
        err.contains("warning: ")
            && err.contains("2 of 3 directions are NaN, infinite or zero (first at row 1)"),
        "{err}"
    );
    let (_, pdf) = read_npy_f32(&p).unwrap();
    assert!(pdf[0] > 0.0 && pdf[1] == 0.0 && pdf[2] == 0.0, "{pdf:?}");
    // A map with NaN: render cannot replace them and does not suggest a flag it lacks.
    let nan = tmp.path().join("nan.exr");
    write_exr(&nan, 2, 1, &[[f32::NAN, 0.0, 0.0], [1.0; 3]]).unwrap();
    let scene = write_scene(
        tmp.path(),
        "nan.toml",
        &QUAD.replace(
            "sampler = \"uniform\"\nradiance = \"constant\"",
            "map = \"nan.exr\"\nsampler = \"pc\"\nradiance = \"image\"",
        ),
    );
    let out = nenv_in(tmp.path(), &["render", s(&scene), "-q"]);
    fails_with(&out, "1 NaN");
    assert!(
        !stderr(&out).contains("--replace-invalid"),
        "{}",
        stderr(&out)
    );
    // The commands that have the flag name it.
    fails_with(&nenv(&["info", s(&nan)]), "pass --replace-invalid");
    // A neural sampler with a map that is not the model's: said before the work (here the
    // scene then fails its spp bound, so ONNX Runtime is never needed).
    let fixture = common::repo().join("tests/fixtures/neural/analytic");
    let scene = write_scene(
        tmp.path(),
        "neural.toml",
        &QUAD.replace(
            "sampler = \"uniform\"\nradiance = \"constant\"",
            &format!(
                "map = {:?}\nmodel = {:?}\nsampler = \"neural\"\nradiance = \"image\"",
                s(&m),
                s(&fixture)
            ),
        ),
    );
    let out = nenv_in(tmp.path(), &["render", s(&scene), "-q", "--spp", "0"]);
    let err = stderr(&out);
    assert_eq!(out.status.code(), Some(1), "{err}");
    let lines: Vec<&str> = err.lines().collect();
    assert_eq!(lines.len(), 2, "{err}");
    assert!(
        lines[0].starts_with("warning: ") && lines[0].contains("trained on another file"),
        "{err}"
    );
    assert!(lines[1].starts_with("error: --spp 0"), "{err}");
}

/// Runs `cmd` and returns its exit status and its peak resident memory in bytes: the child's
/// `VmHWM` (Linux), read every millisecond while it runs. Not wait4's `ru_maxrss`: a child
/// spawned with vfork (as `Command` does) inherits there the peak of the parent's memory, the test
/// process's, which other tests running beside this one raise.
fn run_measuring_memory(mut cmd: Command) -> (std::process::ExitStatus, u64) {
    let mut child = cmd
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let status_file = format!("/proc/{}/status", child.id());
    let mut peak = 0u64;
    loop {
        // The child's own peak so far, once it has replaced the spawning process's image.
        if let Ok(text) = std::fs::read_to_string(&status_file) {
            let kib = text
                .lines()
                .find_map(|l| l.strip_prefix("VmHWM:"))
                .and_then(|v| v.trim().trim_end_matches("kB").trim().parse::<u64>().ok());
            if let Some(kib) = kib {
                peak = peak.max(kib * 1024);
            }
        }
        if let Some(status) = child.try_wait().unwrap() {
            return (status, peak);
        }
        std::thread::sleep(Duration::from_millis(1));
    }
}

#[test]
fn sample_streams_its_rows_in_bounded_memory() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("big.npy");
    // 2^22 samples: a 64 MiB file; holding the rows would take that much memory again.
    let (status, rss) = run_measuring_memory(cmd(&[
        "sample",
        s(&map()),
        "--n",
        "4194304",
        "--out",
        s(&out),
    ]));
    assert!(status.success());
    assert_eq!(
        std::fs::metadata(&out).unwrap().len(),
        128 + (4u64 << 22) * 4
    );
    assert!(rss > 1 << 20, "no memory reading: {rss} bytes");
    assert!(rss < 48 << 20, "peak memory {} MiB", rss >> 20);
}

#[test]
fn bare_nenv_prints_the_usage_with_the_commands() {
    let out = nenv(&[]);
    assert_eq!(out.status.code(), Some(1));
    let err = stderr(&out);
    for want in ["Usage: nenv", "Commands:", "sample", "render", "info"] {
        assert!(err.contains(want), "{want} not in {err}");
    }
    assert!(out.stdout.is_empty());
}
