//! End-to-end tests of `nenv info` and `nenv prepare`: the binary on shipped and broken maps.

mod common;

use common::{asset, fails_with, nenv, s};
use nenv_core::equirect::{luminance, row_sin_theta};
use nenv_core::io::{load_map, write_exr, LoadOptions};
use nenv_core::npy::{read_npy_f32, read_npy_f64};
use nenv_core::prepare::{centre_column, resample_area};

#[test]
fn info_describes_shipped_maps() {
    for name in ["noon_grass_1k.hdr", "studio_small_09_1k.exr"] {
        let out = nenv(&["info", s(&asset(name))]);
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        let text = String::from_utf8(out.stdout).unwrap();
        assert!(text.contains("resolution: 1024 x 512"), "{text}");
        assert!(
            text.contains("invalid:    0 NaN, 0 +Inf, 0 -Inf, 0 negative"),
            "{text}"
        );

        let out = nenv(&["info", "--json", s(&asset(name))]);
        assert!(out.status.success());
        let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
        assert_eq!(
            (v["width"].as_u64(), v["height"].as_u64()),
            (Some(1024), Some(512))
        );
        let map = load_map(&asset(name), &LoadOptions::default()).unwrap().map;
        // The brightest pixel really is the brightest, and its direction matches its uv.
        let (row, col) = (
            v["brightest"]["row"].as_u64().unwrap() as usize,
            v["brightest"]["col"].as_u64().unwrap() as usize,
        );
        let best = map
            .pixels()
            .iter()
            .map(|&p| luminance(p))
            .fold(0.0f32, f32::max);
        assert_eq!(luminance(map.get(row, col)), best);
        let uv: Vec<f64> = serde_json::from_value(v["brightest"]["uv"].clone()).unwrap();
        assert!((uv[0] - (col as f64 + 0.5) / 1024.0).abs() < 1e-6);
        let dir: Vec<f64> = serde_json::from_value(v["brightest"]["dir"].clone()).unwrap();
        assert!((dir[1] - (std::f64::consts::PI * uv[1]).cos()).abs() < 1e-5);
        assert!(v["energy"].as_f64().unwrap() > 0.0);
        assert_eq!(v["invalid"]["nan"].as_u64(), Some(0));
    }
}

#[test]
fn info_reports_and_replaces_invalid_pixels() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("nan.exr");
    let mut px = vec![[0.5f32; 3]; 8];
    px[3][1] = f32::NAN;
    px[6][0] = -1.0;
    write_exr(&p, 4, 2, &px).unwrap();
    let out = nenv(&["info", s(&p)]);
    fails_with(
        &out,
        "1 NaN, 0 +Inf, 0 -Inf, 1 negative values; first at row 0, col 3, channel G",
    );
    fails_with(&out, "nan.exr");
    let out = nenv(&["info", "--replace-invalid", s(&p)]);
    assert!(out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("warning:"));
    let text = String::from_utf8(out.stdout).unwrap();
    assert!(
        text.contains("1 NaN, 0 +Inf, 0 -Inf, 1 negative (replaced with 0)"),
        "{text}"
    );
    // A black map is fine, and says the samplers will fall back.
    write_exr(&p, 4, 2, &[[0.0; 3]; 8]).unwrap();
    let out = nenv(&["info", s(&p)]);
    assert!(out.status.success());
    assert!(String::from_utf8(out.stdout)
        .unwrap()
        .contains("fall back to uniform"));
}

#[test]
fn bad_inputs_fail_with_one_line() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let real = std::fs::read(asset("noon_grass_1k.hdr")).unwrap();
    std::fs::write(d.join("cut.hdr"), &real[..real.len() / 2]).unwrap();
    std::fs::write(d.join("empty.exr"), b"").unwrap();
    std::fs::write(d.join("junk.hdr"), b"hello world").unwrap();
    let exr = std::fs::read(asset("studio_small_09_1k.exr")).unwrap();
    std::fs::write(d.join("cut.exr"), &exr[..exr.len() / 3]).unwrap();
    for (name, want) in [
        ("cut.hdr", "truncated"),
        ("empty.exr", "file is empty"),
        ("junk.hdr", "unsupported file format"),
        ("cut.exr", "cut.exr"),
        ("missing.hdr", "no such map file"),
    ] {
        let p = d.join(name);
        fails_with(&nenv(&["info", s(&p)]), want);
        fails_with(&nenv(&["info", s(&p)]), name);
    }
    fails_with(&nenv(&["info", s(d)]), "folder");
    fails_with(&nenv(&["info"]), "required");
}

#[test]
fn prepare_writes_the_contracted_format() {
    let dir = tempfile::tempdir().unwrap();
    let out_dir = dir.path().join("prep");
    let src = asset("potsdamer_platz_1k.hdr");
    let out = nenv(&["prepare", s(&src), "--res", "64x32", "--out", s(&out_dir)]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );

    let (w, h) = (64usize, 32usize);
    let (shape, rgb) = read_npy_f32(&out_dir.join("rgb.npy")).unwrap();
    assert_eq!(shape, vec![h, w, 3]);
    let (shape, weights) = read_npy_f64(&out_dir.join("weights.npy")).unwrap();
    assert_eq!(shape, vec![h, w]);
    let m: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out_dir.join("prepared.json")).unwrap()).unwrap();
    assert_eq!(m["format"], "nenv-prepared");
    assert_eq!(m["format_version"], 1);
    assert_eq!(m["source"], s(&src));
    assert_eq!(
        m["source_sha256"].as_str().unwrap(),
        nenv_core::io::sha256_file(&src).unwrap()
    );
    assert_eq!(m["source_sha256"].as_str().unwrap().len(), 64);
    assert_eq!(
        (m["source_width"].as_u64(), m["source_height"].as_u64()),
        (Some(1024), Some(512))
    );
    assert_eq!(
        (m["width"].as_u64(), m["height"].as_u64()),
        (Some(64), Some(32))
    );
    let u_offset = m["u_offset"].as_f64().unwrap();
    assert!((0.0..1.0).contains(&u_offset));

    // rgb.npy is the resampled map shifted by u_offset * W columns (the model frame).
    let shift = (u_offset * w as f64).round() as usize;
    assert!((shift as f64 - u_offset * w as f64).abs() < 1e-4);
    let map = load_map(&src, &LoadOptions::default()).unwrap().map;
    let small = resample_area(&map, w, h).unwrap();
    for r in 0..h {
        for c in 0..w {
            let mc = (c + shift) % w;
            let got = &rgb[(r * w + mc) * 3..(r * w + mc) * 3 + 3];
            assert_eq!(got, &small.get(r, c)[..]);
            // weights.npy is Y * sin(theta) of that same map.
            let want = luminance(small.get(r, c)) as f64 * row_sin_theta(r, h);
            assert!((weights[r * w + mc] - want).abs() <= 1e-12 * want.max(1.0));
        }
    }
    // The brightest column is the one containing u = 1/2.
    let cols: Vec<f64> = (0..w)
        .map(|c| (0..h).map(|r| weights[r * w + c]).sum())
        .collect();
    let best = (0..w).max_by(|&a, &b| cols[a].total_cmp(&cols[b])).unwrap();
    assert_eq!(best, centre_column(w));
    assert_eq!(std::fs::read_dir(&out_dir).unwrap().count(), 3);
}

#[test]
fn prepare_writes_nothing_on_failure() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let good = asset("noon_grass_1k.hdr");
    let bad = d.join("bad.exr");
    write_exr(&bad, 2, 1, &[[f32::INFINITY, 0.0, 0.0], [1.0; 3]]).unwrap();
    let out_dir = d.join("out");
    let cases: Vec<(Vec<&str>, &str)> = vec![
        (vec![s(&good), "--res", "0x4"], "outside"),
        (vec![s(&good), "--res", "64by32"], "bad resolution"),
        (vec![s(&good), "--res", "9000x4"], "outside"),
        (vec![s(&bad), "--res", "8x4"], "1 +Inf"),
        (vec!["/no/such/map.hdr", "--res", "8x4"], "map.hdr"),
    ];
    for (args, want) in cases {
        let mut full = vec!["prepare"];
        full.extend(args);
        full.extend(["--out", s(&out_dir)]);
        fails_with(&nenv(&full), want);
        assert!(!out_dir.exists(), "{full:?} created the output folder");
    }
    // --replace-invalid accepts the bad map.
    let out = nenv(&[
        "prepare",
        s(&bad),
        "--res",
        "4x2",
        "--out",
        s(&out_dir),
        "--replace-invalid",
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let (_, rgb) = read_npy_f32(&out_dir.join("rgb.npy")).unwrap();
    assert!(rgb.iter().all(|x| x.is_finite()));
    // An output path that is a file: an error, and the file is untouched.
    let file = d.join("file");
    std::fs::write(&file, b"keep").unwrap();
    let out = nenv(&["prepare", s(&good), "--res", "8x4", "--out", s(&file)]);
    fails_with(&out, "file");
    assert_eq!(std::fs::read(&file).unwrap(), b"keep");
}
