//! The fault suite of `nenv render`: hostile scenes, meshes and maps. Each case runs the binary
//! and asserts the exit code, the one-line message and the files on disk afterwards: radiance
//! that overflows the image, cameras whose view overflows, meshes without a triangle of non-zero
//! area, material libraries and meshes that are not regular files, and errors on huge lines.
//!
//! The bounds under test are in `crates/nenv-render/src/{scene,camera,mesh,desc,film}.rs`; the
//! output policy around them is `src/output.rs` (its own faults are in `tests/faults_cli.rs`).

mod common;

use common::{fails_with, files_in, nenv, nenv_cmd, s, write_scene, QUAD};
use nenv_core::io::write_exr;
use std::path::Path;
use std::process::{Command, Output, Stdio};
use std::time::{Duration, Instant};

/// QUAD with its quad replaced by the mesh `obj` (a path relative to the scene).
fn mesh_scene(obj: &str) -> String {
    QUAD.replace(
        "shape = \"quad\"\nsize = [2.0, 2.0]",
        &format!("mesh = \"{obj}\""),
    )
}

/// Runs `cmd` with its output in files (a reader never blocks it), at most 2 GB of address space
/// (an unbounded read fails fast instead of filling the machine) and at most `secs` seconds (a
/// read that blocks fails the test instead of hanging it).
fn run_bounded(mut cmd: Command, tmp: &Path, secs: u64) -> Output {
    use std::os::unix::process::CommandExt;
    let (out, err) = (tmp.join("stdout.txt"), tmp.join("stderr.txt"));
    cmd.stdin(Stdio::null())
        .stdout(std::fs::File::create(&out).unwrap())
        .stderr(std::fs::File::create(&err).unwrap());
    // SAFETY: only async-signal-safe calls between fork and exec.
    unsafe {
        cmd.pre_exec(|| {
            let lim = libc::rlimit {
                rlim_cur: 2 << 30,
                rlim_max: 2 << 30,
            };
            if libc::setrlimit(libc::RLIMIT_AS, &lim) != 0 {
                return Err(std::io::Error::last_os_error());
            }
            Ok(())
        });
    }
    let mut child = cmd.spawn().unwrap();
    let start = Instant::now();
    let status = loop {
        if let Some(st) = child.try_wait().unwrap() {
            break st;
        }
        if start.elapsed() > Duration::from_secs(secs) {
            child.kill().unwrap();
            child.wait().unwrap();
            panic!("{cmd:?} did not end within {secs} s");
        }
        std::thread::sleep(Duration::from_millis(20));
    };
    let output = Output {
        status,
        stdout: std::fs::read(&out).unwrap(),
        stderr: std::fs::read(&err).unwrap(),
    };
    std::fs::remove_file(out).unwrap();
    std::fs::remove_file(err).unwrap();
    output
}

fn render_cmd(scene: &Path, out: &Path) -> Command {
    let mut c = nenv_cmd();
    c.args(["render", s(scene), "-q", "-o", s(out)]);
    c
}

/// Radiance that overflows f32 in the pixel sums (each sample is 1e38, finite, the sum of 4 is
/// not): before, 192 of 192 pixels were written as +inf with exit 0. Now the render fails,
/// saying how many pixels and which first, and writes neither file (an image of `inf` is not a
/// result). The map itself is ordinary (1e26, finite energy by any measure); the scene's
/// `scale` takes it past f32.
#[test]
fn a_render_with_non_finite_pixels_fails_and_writes_nothing() {
    let tmp = tempfile::tempdir().unwrap();
    let map = tmp.path().join("bright.exr");
    write_exr(&map, 8, 4, &[[1e26; 3]; 32]).unwrap();
    let text = QUAD
        .replace(
            "radiance = \"constant\"",
            "radiance = \"image\"\nmap = \"bright.exr\"\nscale = 1e12",
        )
        .replace("spp = 2", "spp = 4");
    let scene = write_scene(tmp.path(), "hot.toml", &text);
    let out = run_bounded(render_cmd(&scene, &tmp.path().join("o/r")), tmp.path(), 60);
    fails_with(&out, "hot.toml: ");
    fails_with(&out, " pixels are not finite (the first at column 0, row 0: [inf, inf, inf]): the radiance overflows f32");
    fails_with(&out, "; nothing written");
    assert_eq!(files_in(tmp.path()), ["bright.exr", "hot.toml"]);
    // The same scene at 1 spp sums nothing: every pixel is finite and both files are written.
    let text = text.replace("spp = 4", "spp = 1");
    let scene = write_scene(tmp.path(), "hot.toml", &text);
    let out = run_bounded(render_cmd(&scene, &tmp.path().join("o/r")), tmp.path(), 60);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert_eq!(files_in(&tmp.path().join("o")), ["r.exr", "r.png"]);
}

/// A view vector that overflows (`-3e38` to `3e38`) passed validation (NaN comparisons) and
/// rendered black; a camera at 1e30 was blamed on `up`. Both are refused, naming the
/// coordinate at fault, before anything is written.
#[test]
fn cameras_whose_view_overflows_are_refused_with_the_cause() {
    let tmp = tempfile::tempdir().unwrap();
    for (origin, target, key, value) in [
        (
            "[-3e38, 1, 0]",
            "[3e38, 1, 0]",
            "camera.origin",
            "[-3e38, 1.0, 0.0]",
        ),
        (
            "[1e30, 0, 0]",
            "[0, 0, 0]",
            "camera.origin",
            "[1e30, 0.0, 0.0]",
        ),
        (
            "[0, 1, 3]",
            "[0, 2e7, 0]",
            "camera.target",
            "[0.0, 20000000.0, 0.0]",
        ),
    ] {
        let text = QUAD
            .replace("origin = [0.0, 1.0, 3.0]", &format!("origin = {origin}"))
            .replace("target = [0.0, 0.0, 0.0]", &format!("target = {target}"));
        let scene = write_scene(tmp.path(), "cam.toml", &text);
        let out = run_bounded(render_cmd(&scene, &tmp.path().join("o/r")), tmp.path(), 60);
        let want = format!("cam.toml: line 3: {key}: {value}: must lie within 1e7 of the origin");
        let want = want.replace("line 3: camera.target", "line 4: camera.target");
        fails_with(&out, &want);
        assert!(!String::from_utf8_lossy(&out.stderr).contains("parallel"));
        assert_eq!(files_in(tmp.path()), ["cam.toml"]);
    }
}

/// An OBJ whose faces all have zero area (one such triangle, or many `f 1 1 1`) rendered with
/// the object missing, exit 0. Now it is the error of an OBJ without faces, with the count.
#[test]
fn meshes_without_a_triangle_of_area_are_one_error() {
    let tmp = tempfile::tempdir().unwrap();
    let many = format!("v 0 0 0\nv 1 0 0\nv 0 1 0\n{}", "f 1 1 1\n".repeat(20_000));
    for (obj, want) in [
        (
            "v 0 0 0\nv 1 0 0\nv 2 0 0\nf 1 2 3\n".to_string(),
            "mesh has no triangles of non-zero area (1 faces, all degenerate)",
        ),
        (
            many,
            "mesh has no triangles of non-zero area (20000 faces, all degenerate)",
        ),
        (
            "v 0 0 0\nv 1 0 0\nv 0 1 0\n".to_string(),
            "mesh has no triangles of non-zero area (no faces)",
        ),
    ] {
        let m = write_scene(tmp.path(), "flat.obj", &obj);
        let scene = write_scene(tmp.path(), "flat.toml", &mesh_scene("flat.obj"));
        let out = run_bounded(render_cmd(&scene, &tmp.path().join("o/r")), tmp.path(), 60);
        fails_with(&out, &format!("{}: {want}", m.display()));
        assert_eq!(files_in(tmp.path()), ["flat.obj", "flat.toml"]);
    }
    // One good triangle among the degenerate ones renders.
    let obj = "v 0 0 0\nv 1 0 0\nv 0 0 1\nf 1 1 1\nf 1 2 2\nf 1 3 2\n";
    write_scene(tmp.path(), "flat.obj", obj);
    let scene = write_scene(tmp.path(), "flat.toml", &mesh_scene("flat.obj"));
    let out = run_bounded(render_cmd(&scene, &tmp.path().join("o/r")), tmp.path(), 60);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
}

/// `mtllib /dev/zero` grew memory without bound and a FIFO as `mtllib` blocked forever; a mesh
/// path that is a folder was "not found". Material libraries are checked (never read: the
/// scene gives the materials), meshes are checked before they are read.
#[test]
fn meshes_and_material_libraries_must_be_regular_files() {
    let tmp = tempfile::tempdir().unwrap();
    let fifo = tmp.path().join("fifo.mtl");
    assert!(Command::new("mkfifo")
        .arg(&fifo)
        .status()
        .unwrap()
        .success());
    let tri = "v 0 0 0\nv 1 0 0\nv 0 0 1\nf 1 3 2\n";
    let cases = [
        ("/dev/zero", "/dev/zero: is not a regular file"),
        ("fifo.mtl", "fifo.mtl: is not a regular file"),
        (".", "/.: is a folder, not a material library file"),
    ];
    for (lib, want) in cases {
        let m = write_scene(tmp.path(), "m.obj", &format!("mtllib {lib}\n{tri}"));
        let scene = write_scene(tmp.path(), "m.toml", &mesh_scene("m.obj"));
        let out = run_bounded(render_cmd(&scene, &tmp.path().join("o/r")), tmp.path(), 30);
        fails_with(&out, &format!("{}: mtllib ", m.display()));
        fails_with(&out, want);
        assert_eq!(files_in(tmp.path()), ["fifo.mtl", "m.obj", "m.toml"]);
    }
    // A material library that is missing, or a plain file, is no error: the scene's material is
    // used either way.
    write_scene(tmp.path(), "real.mtl", "newmtl a\nKd 1 0 0\n");
    let scene = write_scene(tmp.path(), "m.toml", &mesh_scene("m.obj"));
    for lib in ["missing.mtl", "real.mtl"] {
        write_scene(tmp.path(), "m.obj", &format!("mtllib {lib}\n{tri}"));
        let out = run_bounded(render_cmd(&scene, &tmp.path().join("o/r")), tmp.path(), 30);
        assert!(
            out.status.success(),
            "{lib}: {}",
            String::from_utf8_lossy(&out.stderr)
        );
        std::fs::remove_dir_all(tmp.path().join("o")).unwrap();
    }
    // Meshes: a folder, a device, a FIFO.
    std::fs::create_dir(tmp.path().join("dir.obj")).unwrap();
    for (mesh, want) in [
        ("dir.obj", "dir.obj: is a folder, not a mesh file"),
        ("/dev/zero", "/dev/zero: is not a regular file"),
        ("fifo.mtl", "fifo.mtl: is not a regular file"),
    ] {
        let scene = write_scene(tmp.path(), "m.toml", &mesh_scene(mesh));
        let out = run_bounded(render_cmd(&scene, &tmp.path().join("o/r")), tmp.path(), 30);
        fails_with(&out, want);
        assert!(!tmp.path().join("o").exists());
    }
    // The scene file itself.
    let out = run_bounded(render_cmd(&fifo, &tmp.path().join("o/r")), tmp.path(), 30);
    fails_with(&out, "fifo.mtl: is not a regular file");
    let out = run_bounded(
        render_cmd(Path::new("/dev/zero"), &tmp.path().join("o/r")),
        tmp.path(),
        30,
    );
    fails_with(&out, "/dev/zero: is not a regular file");
}

/// A scene error on a huge line printed the whole line (50 MB for a 50 MB line): now a short
/// excerpt around the column, with ellipses. Huge paths are refused before any use.
#[test]
fn errors_on_huge_lines_are_short() {
    let tmp = tempfile::tempdir().unwrap();
    let long = "x".repeat(4 << 20);
    for (text, want) in [
        (
            QUAD.replace(
                "[environment]",
                &format!("[environment]\nrotation = \"{long}\""),
            ),
            "big.toml: line 14, column 12 (`rotation = \"xxxxxxxxxxxxxxxx",
        ),
        (
            QUAD.replace("[environment]", &format!("[environment]\nmap = \"{long}\"")),
            "big.toml: line 14: environment.map: a path of 4194304 bytes: longer than any",
        ),
        (
            QUAD.replace("sampler = \"uniform\"", &format!("sampler = \"{long}\"")),
            "big.toml: line 14, column 11 (`sampler = \"xxxxx",
        ),
    ] {
        let scene = write_scene(tmp.path(), "big.toml", &text);
        let out = nenv(&["render", s(&scene), "-q", "-o", s(&tmp.path().join("o/r"))]);
        fails_with(&out, want);
        assert!(out.stderr.len() < 1000, "{} bytes", out.stderr.len());
        assert_eq!(files_in(tmp.path()), ["big.toml"]);
    }
}
