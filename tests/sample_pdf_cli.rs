//! End-to-end tests of `nenv sample` and `nenv pdf` on a shipped map and on bad input.

mod common;

use common::{asset, fails_with, nenv, ok, s};
use nenv_core::io::{load_map, write_exr, LoadOptions};
use nenv_core::npy::{read_npy_f32, write_npy_f32};
use std::path::Path;

#[test]
fn sample_then_pdf_agree_for_both_samplers() {
    let dir = tempfile::tempdir().unwrap();
    let map = asset("potsdamer_platz_1k.hdr");
    let map = s(&map);
    for sampler in ["pc", "hier"] {
        let a = dir.path().join(format!("{sampler}_a.npy"));
        let b = dir.path().join(format!("{sampler}_b.npy"));
        let c = dir.path().join(format!("{sampler}_c.npy"));
        let run = |out: &Path, seed: &str| {
            nenv(&[
                "sample",
                map,
                "--sampler",
                sampler,
                "--n",
                "3000",
                "--seed",
                seed,
                "--out",
                s(out),
            ])
        };
        ok(&run(&a, "7"));
        ok(&run(&b, "7"));
        ok(&run(&c, "8"));
        let (shape, rows) = read_npy_f32(&a).unwrap();
        assert_eq!(shape, vec![3000, 4]);
        assert_eq!(std::fs::read(&a).unwrap(), std::fs::read(&b).unwrap());
        assert_ne!(std::fs::read(&a).unwrap(), std::fs::read(&c).unwrap());
        for r in rows.chunks_exact(4) {
            let len = (r[0] * r[0] + r[1] * r[1] + r[2] * r[2]).sqrt();
            assert!(
                (len - 1.0).abs() < 1e-5 && r[3].is_finite() && r[3] > 0.0,
                "{r:?}"
            );
        }
        // The densities at the sampled directions are the ones `sample` reported.
        let p = dir.path().join(format!("{sampler}_pdf.npy"));
        ok(&nenv(&[
            "pdf",
            map,
            "--sampler",
            sampler,
            "--dirs",
            s(&a),
            "--out",
            s(&p),
        ]));
        let (shape, pdf) = read_npy_f32(&p).unwrap();
        assert_eq!(shape, vec![3000]);
        for (r, q) in rows.chunks_exact(4).zip(&pdf) {
            assert_eq!(r[3], *q);
        }
    }
}

#[test]
fn pdf_pictures_in_three_formats() {
    let dir = tempfile::tempdir().unwrap();
    let map = asset("noon_grass_1k.hdr");
    let map = s(&map);
    let npy = dir.path().join("p.npy");
    let exr = dir.path().join("p.exr");
    let png = dir.path().join("p.png");
    for out in [&npy, &exr, &png] {
        ok(&nenv(&[
            "pdf",
            map,
            "--sampler",
            "hier",
            "--res",
            "64x32",
            "--out",
            s(out),
        ]));
    }
    let (shape, pdf) = read_npy_f32(&npy).unwrap();
    assert_eq!(shape, vec![32, 64]);
    assert!(pdf.iter().all(|p| p.is_finite() && *p >= 0.0));
    // The EXR holds the same linear densities.
    let pic = load_map(&exr, &LoadOptions::default()).unwrap().map;
    assert_eq!((pic.width(), pic.height()), (64, 32));
    for (px, p) in pic.pixels().iter().zip(&pdf) {
        assert_eq!(px[0], *p);
    }
    let bytes = std::fs::read(&png).unwrap();
    assert_eq!(&bytes[..8], b"\x89PNG\r\n\x1a\n");
}

#[test]
fn a_map_without_energy_samples_uniformly_and_says_so() {
    let dir = tempfile::tempdir().unwrap();
    let map = dir.path().join("black.exr");
    write_exr(&map, 8, 4, &[[0.0; 3]; 32]).unwrap();
    let out_path = dir.path().join("s.npy");
    let out = nenv(&["sample", s(&map), "--n", "10", "--out", s(&out_path)]);
    ok(&out);
    assert!(String::from_utf8_lossy(&out.stderr).contains("uniformly"));
    let (_, rows) = read_npy_f32(&out_path).unwrap();
    for r in rows.chunks_exact(4) {
        assert!((r[3] - 1.0 / (4.0 * std::f32::consts::PI)).abs() < 1e-7);
    }
}

#[test]
fn a_map_used_twice_is_decoded_once_and_warned_about_once() {
    // `--sampler sh` asks for the map twice (its grid and its projection): one decode, so one
    // warning about the replaced pixel, and the hint to pass the flag when it is missing.
    let dir = tempfile::tempdir().unwrap();
    let map = dir.path().join("nan.exr");
    let mut px = vec![[1.0f32, 0.5, 0.25]; 32];
    px[3] = [f32::NAN, 1.0, 1.0];
    write_exr(&map, 8, 4, &px).unwrap();
    let out_path = dir.path().join("s.npy");
    let args = ["sample", s(&map), "--sampler", "sh", "--n", "10"];
    let out = nenv(&[&args[..], &["--replace-invalid", "--out", s(&out_path)]].concat());
    ok(&out);
    let err = String::from_utf8_lossy(&out.stderr);
    let warnings: Vec<&str> = err.lines().filter(|l| l.starts_with("warning:")).collect();
    assert_eq!(warnings.len(), 1, "{err}");
    assert!(
        warnings[0].starts_with(&format!("warning: {}: ", map.display()))
            && warnings[0].contains("NaN"),
        "{err}"
    );
    let (shape, _) = read_npy_f32(&out_path).unwrap();
    assert_eq!(shape, [10, 4]);
    let out = nenv(&[&args[..], &["--out", s(&dir.path().join("t.npy"))]].concat());
    fails_with(&out, "pass --replace-invalid");
    assert!(!dir.path().join("t.npy").exists());
}

#[test]
fn bad_input_gives_one_line_errors() {
    let dir = tempfile::tempdir().unwrap();
    let map = asset("noon_grass_1k.hdr");
    let map = s(&map);
    let out = dir.path().join("o.npy");
    let missing = dir.path().join("missing.hdr");
    fails_with(
        &nenv(&["sample", s(&missing), "--n", "5", "--out", s(&out)]),
        "missing.hdr",
    );
    fails_with(
        &nenv(&[
            "sample",
            map,
            "--n",
            "5",
            "--out",
            s(&dir.path().join("o.txt")),
        ]),
        "o.txt",
    );
    fails_with(&nenv(&["pdf", map, "--res", "64", "--out", s(&out)]), "WxH");
    fails_with(
        &nenv(&["pdf", map, "--res", "0x4", "--out", s(&out)]),
        "0x4",
    );
    let bad_dirs = dir.path().join("bad_dirs.npy");
    write_npy_f32(&bad_dirs, &[4, 2], &[0.0; 8]).unwrap();
    fails_with(
        &nenv(&["pdf", map, "--dirs", s(&bad_dirs), "--out", s(&out)]),
        "bad_dirs.npy",
    );
    fails_with(
        &nenv(&[
            "pdf",
            map,
            "--dirs",
            s(&bad_dirs),
            "--out",
            s(&dir.path().join("o.png")),
        ]),
        "o.png",
    );
    let garbage = dir.path().join("garbage.hdr");
    std::fs::write(&garbage, b"#?RADIANCE\nnot really\n").unwrap();
    fails_with(
        &nenv(&["pdf", s(&garbage), "--res", "8x4", "--out", s(&out)]),
        "garbage.hdr",
    );
    // clap rejects unknown samplers itself (exit code 2).
    let out = nenv(&[
        "sample",
        map,
        "--sampler",
        "nope",
        "--n",
        "5",
        "--out",
        "x.npy",
    ]);
    assert!(!out.status.success());
}
