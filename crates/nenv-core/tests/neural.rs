//! Tests of the neural models on both engines (ONNX Runtime through ort, and the native
//! evaluator): golden vectors, agreement between the engines, normalization, sample/pdf
//! agreement, chi-square, extremes, folder validation, engine choice and runtime discovery.
//!
//! The ONNX Runtime library comes from `ORT_DYLIB_PATH` (exported by scripts/test.sh) or the
//! checkout's `.venv`. The main fixture, `tests/fixtures/neural/analytic`, is written by
//! `train_py/tools/make_fixture_model.py`: its "flow" is an exact warp with a closed-form density,
//! so the Rust side can be checked against formulas, not only against itself (it is no coupling
//! flow, so it runs on ONNX Runtime only). Every shipped model under `assets/models/` is checked
//! on both engines.

// Parallel arrays (inputs, outputs, references) read most clearly with one index.
#![allow(clippy::needless_range_loop)]

use glam::{Vec2, Vec3};
use nenv_core::equirect::{self, dir_from_uv, to_model_u, uv_from_dir};
use nenv_core::neural::runtime::{self, find_library_from, LibrarySource};
use nenv_core::neural::{Engine, LoadOptions, NeuralModel, NeuralRadiance, NeuralSampler};
use nenv_core::{stats, EnvRadiance, EnvSampler};
use rand::{Rng, SeedableRng};
use std::path::{Path, PathBuf};
use std::sync::{Arc, OnceLock};

fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
}

fn fixture_dir() -> PathBuf {
    repo().join("tests/fixtures/neural/analytic")
}

fn fixture() -> Arc<NeuralModel> {
    static M: OnceLock<Arc<NeuralModel>> = OnceLock::new();
    M.get_or_init(|| Arc::new(NeuralModel::load(fixture_dir()).expect("load the analytic fixture")))
        .clone()
}

fn load_on(dir: &Path, engine: Engine) -> nenv_core::Result<NeuralModel> {
    NeuralModel::load_with(
        dir,
        &LoadOptions {
            engine,
            ..Default::default()
        },
    )
}

/// The shipped model folders.
fn shipped_dirs() -> Vec<PathBuf> {
    let mut dirs: Vec<PathBuf> = std::fs::read_dir(repo().join("assets/models"))
        .map(|rd| {
            rd.flatten()
                .map(|e| e.path())
                .filter(|p| p.join("nenv.json").is_file())
                .collect()
        })
        .unwrap_or_default();
    dirs.sort();
    assert!(!dirs.is_empty(), "a model is shipped under assets/models");
    dirs
}

/// Every model the tests know, on the engines it runs on: the fixture (ONNX Runtime), each
/// shipped model on the native evaluator, and the tiny model on ONNX Runtime too. (ONNX Runtime
/// is 2-6x slower on the `fast` flows: the contract through it on every model would cost
/// minutes; `the_engines_agree_everywhere_not_only_at_the_golden_points` compares the two
/// engines on every shipped model, and `golden_vectors_reproduce_on_onnx_runtime` checks the
/// golden vectors through it.)
fn all_models() -> &'static [Arc<NeuralModel>] {
    static ALL: OnceLock<Vec<Arc<NeuralModel>>> = OnceLock::new();
    ALL.get_or_init(|| {
        let mut v = vec![fixture()];
        for d in shipped_dirs() {
            let fast = d.to_string_lossy().ends_with("-fast");
            let engines: &[Engine] = if fast {
                &[Engine::Native]
            } else {
                &[Engine::Ort, Engine::Native]
            };
            for &e in engines {
                let m = load_on(&d, e).unwrap_or_else(|err| panic!("{e}: {err}"));
                assert_eq!(m.engines(), [Some(e); 3], "{}", d.display());
                v.push(Arc::new(m));
            }
        }
        v
    })
}

/// A model's folder and engine, for messages.
fn name(m: &NeuralModel) -> String {
    format!("{} ({:?})", m.dir().display(), m.engines()[0])
}

/// The fixture's density on the model's unit square, from the constants in its manifest.
fn analytic_pdf_uv(m: &NeuralModel, u: f64, v: f64) -> f64 {
    let f = &m.manifest().flow;
    let (a, b0, b1) = (
        f["a"].as_f64().unwrap(),
        f["b0"].as_f64().unwrap(),
        f["b1"].as_f64().unwrap(),
    );
    let b = b0 + b1 * (2.0 * u - 1.0);
    (1.0 + a * (2.0 * u - 1.0)) * (1.0 + b * (2.0 * v - 1.0))
}

fn close(a: f32, b: f32, rel: f32) -> bool {
    (a - b).abs() <= rel * b.abs().max(1.0)
}

#[test]
fn golden_vectors_reproduce_on_onnx_runtime() {
    for d in shipped_dirs() {
        let m = load_on(&d, Engine::Ort).unwrap();
        for c in m.check_golden().unwrap() {
            assert!(c.values > 0 && c.passes(), "{}: {c:?}", d.display());
        }
    }
}

#[test]
fn golden_vectors_reproduce() {
    for m in all_models() {
        let name = name(m);
        let checks = m.check_golden().unwrap();
        assert_eq!(&checks[..], m.golden(), "{name}: the checks run at load");
        let outputs: Vec<&str> = checks.iter().map(|c| c.output.as_str()).collect();
        for want in [
            "flow_sample.uv",
            "flow_sample.log_pdf_uv",
            "flow_pdf.log_pdf_uv",
            "radiance.rgb",
        ] {
            assert!(outputs.contains(&want), "{name}: no {want} in {outputs:?}");
        }
        // The flow's inverse is checked where the model stores it.
        if m.manifest()
            .golden
            .flow_pdf
            .as_ref()
            .is_some_and(|g| g.z.is_some())
        {
            assert!(outputs.contains(&"flow_pdf.z"), "{name}: {outputs:?}");
        }
        for c in &checks {
            assert!(c.values > 0 && c.passes(), "{name}: {c:?}");
            // Whatever the manifest allows (its tolerance plus the per-value slack of steep
            // points): positions to 1e-5, and densities to 1e-4 relative (|d log p| <= 1e-4);
            // measured at most 2.3e-5 on the shipped `fast` models (studio_small_09's softbox
            // edges), 4.4e-6 on the tiny one.
            let bound = if c.output.ends_with("log_pdf_uv") {
                1e-4
            } else {
                1e-5
            };
            if c.output != "radiance.rgb" {
                assert!(c.max_abs_diff <= bound, "{name}: {c:?}");
            }
        }
        // Radiance to 1e-5 relative (absolute below 1).
        let g = m.manifest().golden.radiance.clone().unwrap();
        let rgb = m.radiance(&g.uv).unwrap();
        for (a, b) in rgb.as_flattened().iter().zip(g.rgb.as_flattened()) {
            assert!(close(*a, *b, 1e-5), "{name}: radiance {a} vs {b}");
        }
    }
    // The fixture has no tolerance of its own: the default 1e-5 relative applies.
    let m = fixture();
    assert_eq!(m.manifest().tolerance("log_pdf_uv").rel, 1e-5);
    let g = m.manifest().golden.flow_pdf.clone().unwrap();
    let lp = m.flow_pdf(&g.uv).unwrap();
    for (a, b) in lp.iter().zip(&g.log_pdf_uv) {
        assert!(close(*a, *b, 1e-5), "{a} vs {b}");
    }
}

#[test]
fn world_pdf_matches_the_closed_form_with_rotation() {
    let m = fixture();
    assert_eq!(m.u_offset(), 0.25);
    let s = NeuralSampler::new(m.clone());
    let mut rng = rand_pcg::Pcg64::seed_from_u64(1);
    let dirs: Vec<Vec3> = (0..500)
        .map(|_| {
            dir_from_uv(Vec2::new(
                rng.random::<f32>(),
                rng.random::<f32>() * 0.98 + 0.01,
            ))
        })
        .collect();
    let pdf = s.pdf(&dirs).unwrap();
    for (d, p) in dirs.iter().zip(&pdf) {
        let uv = uv_from_dir(*d);
        let um = to_model_u(uv.x, m.u_offset());
        let want = analytic_pdf_uv(&m, um as f64, uv.y as f64) as f32;
        let want = equirect::pdf_omega_from_uv(want, equirect::sin_theta(*d));
        assert!((p - want).abs() <= 2e-5 * want, "{d}: {p} vs {want}");
    }
    // Radiance follows the same rotation: rgb = (0.5 + u, 0.25 + v, 0.1 + u v) in the model frame.
    let r = NeuralRadiance::new(m.clone());
    let rgb = r.eval(&dirs).unwrap();
    for (d, c) in dirs.iter().zip(&rgb) {
        let uv = uv_from_dir(*d);
        let (u, v) = (to_model_u(uv.x, m.u_offset()), uv.y);
        let want = Vec3::new(0.5 + u, 0.25 + v, 0.1 + u * v);
        assert!((*c - want).abs().max_element() < 1e-5, "{d}: {c} vs {want}");
    }
}

/// Adaptive quadrature of `pdf_omega` over the sphere, in `(u, v)` with the Jacobian
/// `2 pi^2 sin(theta)`: a cell whose 4x4 Gauss-Legendre value differs from the sum over its four
/// quarters by more than `tol` times its area is split, down to `levels` times. A trained flow's
/// density peaks at the sun (thousands of times its mean), which a uniform grid needs millions
/// of points to integrate to 1e-3; this needs a few tens of thousands. (`stats::
/// integrate_pdf_over_sphere` is the uniform-grid rule; it is used on the smooth fixture.)
fn adaptive_integral(s: &dyn EnvSampler, tol: f64, levels: usize) -> f64 {
    type Cell = (f64, f64, f64); // u0, v0, size in u (twice that in v: square in angle)
    let (nodes, weights) = stats::gauss_legendre(4);
    let rule = |cells: &[Cell]| -> Vec<f64> {
        let mut dirs = Vec::new();
        let mut w = Vec::new();
        for &(u0, v0, du) in cells {
            let dv = 2.0 * du;
            for (y, wy) in nodes.iter().zip(&weights) {
                let v = v0 + y * dv;
                for (x, wx) in nodes.iter().zip(&weights) {
                    dirs.push(dir_from_uv(Vec2::new((u0 + x * du) as f32, v as f32)));
                    w.push(
                        wx * wy * du * dv * equirect::TWO_PI_SQ * (std::f64::consts::PI * v).sin(),
                    );
                }
            }
        }
        let pdf = s.pdf(&dirs).unwrap();
        let k = nodes.len() * nodes.len();
        (0..cells.len())
            .map(|c| (c * k..(c + 1) * k).map(|i| pdf[i] as f64 * w[i]).sum())
            .collect()
    };
    let n0 = 32;
    let mut cells: Vec<Cell> = (0..n0 / 2)
        .flat_map(|i| {
            (0..n0).map(move |j| {
                (
                    j as f64 / n0 as f64,
                    i as f64 * 2.0 / n0 as f64,
                    1.0 / n0 as f64,
                )
            })
        })
        .collect();
    let mut values = rule(&cells);
    let mut total = 0.0;
    for level in 0..=levels {
        let children: Vec<Cell> = cells
            .iter()
            .flat_map(|&(u0, v0, du)| {
                let h = du / 2.0;
                let hv = 2.0 * h;
                [
                    (u0, v0, h),
                    (u0 + h, v0, h),
                    (u0, v0 + hv, h),
                    (u0 + h, v0 + hv, h),
                ]
            })
            .collect();
        let fine = rule(&children);
        let (mut next, mut next_values) = (Vec::new(), Vec::new());
        for (c, cell) in cells.iter().enumerate() {
            let f: f64 = fine[4 * c..4 * c + 4].iter().sum();
            let area = 2.0 * cell.2 * cell.2;
            if (f - values[c]).abs() <= tol * area || level == levels {
                total += f;
            } else {
                next.extend_from_slice(&children[4 * c..4 * c + 4]);
                next_values.extend_from_slice(&fine[4 * c..4 * c + 4]);
            }
        }
        cells = next;
        values = next_values;
        if cells.is_empty() {
            break;
        }
    }
    total
}

#[test]
fn pdf_integrates_to_one_over_the_sphere() {
    // The fixture's density is smooth: the uniform-grid rule of stats suffices.
    let f = NeuralSampler::new(fixture());
    let total = stats::integrate_pdf_over_sphere(&f, 64, 32, 4).unwrap();
    assert!((total - 1.0).abs() <= 1e-4, "fixture: integral {total}");
    // A second rule (cells square in angle, refined where they disagree) on the tiny model;
    // every model's integral is also held to 1e-3 by the contract check's refined grid rule.
    for m in all_models()
        .iter()
        .filter(|m| !m.dir().to_string_lossy().ends_with("-fast"))
    {
        let s = NeuralSampler::new(m.clone());
        let total = adaptive_integral(&s, 3e-3, 6);
        assert!((total - 1.0).abs() <= 1e-3, "{}: integral {total}", name(m));
    }
}

fn stratified(n: usize) -> Vec<Vec2> {
    let mut rng = rand_pcg::Pcg64::seed_from_u64(7);
    let mut u = Vec::with_capacity(n * n);
    for i in 0..n {
        for j in 0..n {
            u.push(Vec2::new(
                ((i as f32) + rng.random::<f32>()) / n as f32,
                ((j as f32) + rng.random::<f32>()) / n as f32,
            ));
        }
    }
    u
}

/// The contract check's settings for a model (one of a family of `tests` checks).
fn contract_config(m: &NeuralModel, tests: usize) -> stats::CheckConfig {
    let table = m.bright_table().is_some();
    stats::CheckConfig {
        cols: 32,
        rows: 16,
        // The expected counts of the cells at the sun need a fine rule: a `fast` flow's sun
        // is a few texels of a 1k map wide, which a fixed 8x8 sub-cell rule misses (it read
        // 0.88 on noon_grass); sub-cells are refined where their rule and their quarters'
        // disagree.
        quad: stats::Quadrature {
            refine: 6,
            refine_tol: 1e-7,
            ..stats::Quadrature::fixed(4, 3)
        },
        // The model's integral is held to 1e-3 by `pdf_integrates_to_one_over_the_sphere`.
        integral_tol: 1e-3,
        chi2_samples: 100_000,
        seed: 5,
        tests,
        // Two graphs in float32: the sample's density and pdf's agree to rounding, not bit
        // for bit; where the flow is steep (studio_small_09's softbox edges) by up to 2e-4.
        pdf_rel_tol: 1e-3,
        // z -> uv -> direction -> uv -> z in float32 through a steep flow; with a table (a
        // mixture: two preimages), direction -> z -> direction, in length.
        invert_tol: if table { 1e-4 } else { 2e-5 },
        invert_any_preimage: table,
        ..Default::default()
    }
}

/// The contract every sampler's tests check (`stats::check_sampler`: integral, valid samples on
/// the edges and for wild points, sample density == pdf, no density without a direction, the
/// inversion round trip, chi-square), on every model and engine.
#[test]
fn the_sampler_contract_holds_on_every_model_and_engine() {
    let models = all_models();
    for m in models {
        let s = NeuralSampler::new(m.clone());
        let r = stats::check_sampler(&s, &contract_config(m, models.len())).unwrap();
        eprintln!("{}: {r}", name(m));
        assert!(r.passed(), "{}: {r}", name(m));
    }
}

#[test]
fn extremes_give_finite_densities() {
    for m in all_models() {
        extremes_of(m.clone());
    }
}

fn extremes_of(m: Arc<NeuralModel>) {
    let s = NeuralSampler::new(m.clone());
    let one_m = 1.0 - f32::EPSILON / 2.0;
    let edge = [0.0, 1e-7, 0.5, one_m, 1.0];
    let mut u = Vec::new();
    for &a in &edge {
        for &b in &edge {
            u.push(Vec2::new(a, b));
        }
    }
    // Out-of-range and NaN points are clamped, not passed through.
    u.extend([
        Vec2::new(-0.5, 2.0),
        Vec2::new(f32::NAN, 0.5),
        Vec2::new(0.5, f32::INFINITY),
    ]);
    let out = s.sample(&u).unwrap();
    assert_eq!(out.dirs.len(), u.len());
    for (p, d) in out.pdf.iter().zip(&out.dirs) {
        assert!(p.is_finite() && *p > 0.0, "{p} at {d}");
        assert!(d.is_finite());
    }
    // Poles, seam (world u = 0 looks down -Z) and both sides of it, and the model's own seam.
    let seam_model = dir_from_uv(Vec2::new(1.0 - m.u_offset(), 0.5));
    let dirs = [
        Vec3::Y,
        -Vec3::Y,
        Vec3::new(1e-8, 1.0, 0.0),
        Vec3::new(0.0, 0.0, -1.0),
        Vec3::new(1e-7, 0.0, -1.0),
        Vec3::new(-1e-7, 0.0, -1.0),
        seam_model,
        Vec3::new(3.0, -4.0, 0.0),
    ];
    let pdf = s.pdf(&dirs).unwrap();
    for (p, d) in pdf.iter().zip(&dirs) {
        assert!(p.is_finite() && *p > 0.0, "{p} at {d}");
    }
    let bad = s
        .pdf(&[Vec3::ZERO, Vec3::NAN, Vec3::new(f32::INFINITY, 0.0, 0.0)])
        .unwrap();
    assert_eq!(bad, [0.0, 0.0, 0.0]);
    let r = NeuralRadiance::new(m.clone());
    let rgb = r.eval(&[Vec3::NAN, Vec3::Y, -Vec3::Y]).unwrap();
    assert_eq!(rgb[0], Vec3::ZERO);
    assert!(rgb[1].is_finite() && rgb[2].is_finite());
    // Empty batches are fine.
    assert!(s.sample(&[]).unwrap().dirs.is_empty());
    assert!(s.pdf(&[]).unwrap().is_empty());
    // Models invert where flow_pdf gives z (the round trip is its own test).
    assert_eq!(s.is_invertible(), m.has_inverse());
    if m.has_inverse() {
        assert!(s.is_invertible());
        let back = s
            .invert(&[Vec3::ZERO, Vec3::NAN, Vec3::Y, -Vec3::Y])
            .unwrap();
        assert_eq!(back[..2], [None, None]);
        assert!(back[2].is_some() && back[3].is_some());
    } else {
        assert!(!s.is_invertible() && s.invert(&[Vec3::Y]).is_err());
    }
}

#[test]
fn long_batches_split_over_threads_keep_their_order() {
    let m = fixture();
    let s = NeuralSampler::new(m.clone());
    let u = stratified(150); // 22,500 points: split into chunks
    let all = s.sample(&u).unwrap();
    for (k, chunk) in u.chunks(1000).enumerate() {
        let part = s.sample(chunk).unwrap();
        assert_eq!(part.dirs[..], all.dirs[k * 1000..k * 1000 + chunk.len()]);
        assert_eq!(part.pdf[..], all.pdf[k * 1000..k * 1000 + chunk.len()]);
    }
}

#[test]
fn sessions_are_made_once_per_worker_not_per_call() {
    use rayon::prelude::*;
    // A model of its own, so other tests' calls do not count.
    let m = Arc::new(NeuralModel::load(fixture_dir()).unwrap());
    assert_eq!(m.sessions_created(), 3);
    let s = NeuralSampler::new(m.clone());
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(4)
        .build()
        .unwrap();
    pool.install(|| {
        (0..400).into_par_iter().for_each(|i| {
            let u = [Vec2::new(i as f32 / 400.0, 0.5); 16];
            let out = s.sample(&u).unwrap();
            s.pdf(&out.dirs).unwrap();
        })
    });
    // 400 tiles ran on 4 workers: at most 4 sessions per used graph (flow_sample, flow_pdf).
    let n = m.sessions_created();
    assert!((3..=3 + 2 * 3).contains(&n), "{n} sessions");
}

fn copy_fixture(to: &Path) {
    std::fs::create_dir_all(to).unwrap();
    for f in [
        "nenv.json",
        "flow_sample.onnx",
        "flow_pdf.onnx",
        "radiance.onnx",
    ] {
        std::fs::copy(fixture_dir().join(f), to.join(f)).unwrap();
    }
}

fn load_err(dir: &Path) -> String {
    match NeuralModel::load(dir) {
        Ok(_) => panic!("{} loaded", dir.display()),
        Err(e) => e.to_string(),
    }
}

#[test]
fn broken_folders_give_errors_naming_the_file() {
    // The runtime must be up, so that errors below are about the folder.
    fixture();
    let tmp = tempfile::tempdir().unwrap();
    let case = |name: &str, edit: &dyn Fn(&Path)| -> (PathBuf, String) {
        let d = tmp.path().join(name);
        copy_fixture(&d);
        edit(&d);
        let e = load_err(&d);
        (d, e)
    };
    let manifest_edit = |d: &Path, from: &str, to: &str| {
        let p = d.join("nenv.json");
        let t = std::fs::read_to_string(&p).unwrap();
        assert!(t.contains(from));
        std::fs::write(&p, t.replacen(from, to, 1)).unwrap();
    };

    let e = load_err(&tmp.path().join("nowhere"));
    assert!(
        e.contains("nowhere") && e.contains("not a model folder"),
        "{e}"
    );

    let (_, e) = case("no-manifest", &|d| {
        std::fs::remove_file(d.join("nenv.json")).unwrap()
    });
    assert!(e.contains("nenv.json") && e.contains("missing"), "{e}");

    let (_, e) = case("version", &|d| {
        manifest_edit(d, "\"format_version\": 1", "\"format_version\": 2")
    });
    assert!(
        e.contains("nenv.json") && e.contains("format_version 2"),
        "{e}"
    );

    let (_, e) = case("format", &|d| {
        manifest_edit(d, "\"nenv-model\"", "\"nenv-prepared\"")
    });
    assert!(
        e.contains("nenv.json") && e.contains("nenv-prepared"),
        "{e}"
    );

    let (_, e) = case("json", &|d| {
        std::fs::write(d.join("nenv.json"), "{\"format\": ").unwrap()
    });
    assert!(e.contains("nenv.json") && e.contains("JSON"), "{e}");

    let (_, e) = case("offset", &|d| {
        manifest_edit(d, "\"u_offset\": 0.25", "\"u_offset\": \"east\"")
    });
    assert!(e.contains("nenv.json") && e.contains("u_offset"), "{e}");

    let (_, e) = case("missing-pdf", &|d| {
        std::fs::remove_file(d.join("flow_pdf.onnx")).unwrap()
    });
    assert!(e.contains("flow_pdf.onnx") && e.contains("missing"), "{e}");

    let (_, e) = case("corrupt", &|d| {
        let p = d.join("radiance.onnx");
        let b = std::fs::read(&p).unwrap();
        std::fs::write(&p, &b[..b.len() / 2]).unwrap();
    });
    assert!(e.contains("radiance.onnx"), "{e}");

    let (_, e) = case("garbage", &|d| {
        std::fs::write(d.join("flow_sample.onnx"), b"not an onnx file").unwrap()
    });
    assert!(e.contains("flow_sample.onnx"), "{e}");

    // The radiance graph where the pdf graph should be: the output names give it away.
    let (_, e) = case("swapped", &|d| {
        std::fs::copy(d.join("radiance.onnx"), d.join("flow_pdf.onnx")).unwrap();
    });
    assert!(
        e.contains("flow_pdf.onnx") && e.contains("outputs are [\"rgb\"]"),
        "{e}"
    );

    let (_, e) = case("shape", &|d| {
        std::fs::copy(
            repo().join("tests/fixtures/neural/broken/flow_pdf_wrong_shape.onnx"),
            d.join("flow_pdf.onnx"),
        )
        .unwrap();
    });
    assert!(
        e.contains("flow_pdf.onnx") && e.contains("shape") && e.contains("[N, 2]"),
        "{e}"
    );
}

#[test]
fn cuda_is_used_or_refused_clearly() {
    use nenv_core::neural::{ExecutionProvider, LoadOptions};
    fixture();
    let opts = LoadOptions {
        provider: ExecutionProvider::Cuda { device_id: 0 },
        ..Default::default()
    };
    match NeuralModel::load_with(fixture_dir(), &opts) {
        // Built with `cuda`, a GPU and an ONNX Runtime with CUDA: the same densities.
        Ok(m) => {
            let dirs = [Vec3::Y, Vec3::X, Vec3::new(0.3, -0.2, 0.9)];
            let a = NeuralSampler::new(Arc::new(m)).pdf(&dirs).unwrap();
            let b = NeuralSampler::new(fixture()).pdf(&dirs).unwrap();
            for (x, y) in a.iter().zip(&b) {
                assert!((x - y).abs() <= 1e-5 * y, "{x} vs {y}");
            }
        }
        Err(e) => {
            let e = e.to_string();
            assert!(e.contains("flow_sample.onnx"), "{e}");
            if cfg!(not(feature = "cuda")) {
                assert!(e.contains("`cuda` feature"), "{e}");
            }
        }
    }
}

#[test]
fn runtime_discovery_order_and_errors() {
    let tmp = tempfile::tempdir().unwrap();
    let hint = "scripts/setup.sh runtime";

    // An explicit path that does not exist is an error naming it, not a fall-through.
    let bogus = tmp.path().join("libonnxruntime.so.1.31.1");
    let e = find_library_from(Some(&bogus), None, &[])
        .unwrap_err()
        .to_string();
    assert!(
        e.contains(&bogus.display().to_string()) && e.contains(hint),
        "{e}"
    );

    // A file that is no shared library.
    std::fs::write(&bogus, b"hello").unwrap();
    let e = find_library_from(Some(&bogus), None, &[])
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("not a shared library") && e.contains(hint),
        "{e}"
    );

    // A library whose name says it is too old.
    let old = tmp.path().join("libonnxruntime.so.1.20.0");
    std::fs::write(&old, b"\x7fELF and then nothing").unwrap();
    let e = find_library_from(None, Some(old.clone().into()), &[])
        .unwrap_err()
        .to_string();
    if cfg!(target_os = "linux") {
        assert!(
            e.contains("1.20.0") && e.contains("1.31") && e.contains(hint),
            "{e}"
        );
    }

    // Nothing anywhere: one error naming the set-up command.
    let empty = tmp.path().join("empty/deeper");
    std::fs::create_dir_all(&empty).unwrap();
    let e = find_library_from(None, None, std::slice::from_ref(&empty))
        .unwrap_err()
        .to_string();
    assert!(e.contains("not found") && e.contains(hint), "{e}");

    // A .venv above the start folder, pointing at the real library.
    let real = runtime::find_library(None).expect("the test environment has ONNX Runtime");
    let venv = tmp.path().join("empty/.venv");
    std::fs::create_dir_all(&venv).unwrap();
    std::fs::write(
        venv.join("ort-dylib-path"),
        format!("{}\n", real.path.display()),
    )
    .unwrap();
    let found = find_library_from(None, None, std::slice::from_ref(&empty)).unwrap();
    assert_eq!(found.path, real.path);
    assert_eq!(found.source, LibrarySource::Venv(venv.clone()));
    // ORT_DYLIB_PATH comes before the .venv, and an explicit path before both.
    let e = find_library_from(
        None,
        Some(bogus.clone().into()),
        std::slice::from_ref(&empty),
    )
    .unwrap_err();
    assert!(e.to_string().contains("not a shared library"));
    let found = find_library_from(Some(&real.path), Some(bogus.into()), &[empty]).unwrap();
    assert_eq!(found.source, LibrarySource::Explicit);

    // The process's runtime cannot be swapped for another library afterwards.
    fixture();
    let e = nenv_core::neural::OrtRuntime::init(Some(&old))
        .unwrap_err()
        .to_string();
    assert!(e.contains("already loaded"), "{e}");
}

#[test]
fn a_wrong_golden_value_is_caught_at_load() {
    let tmp = tempfile::tempdir().unwrap();
    let d = tmp.path().join("m");
    copy_fixture(&d);
    let p = d.join("nenv.json");
    let mut v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&p).unwrap()).unwrap();
    let x = v["golden"]["flow_pdf"]["log_pdf_uv"][2].as_f64().unwrap();
    v["golden"]["flow_pdf"]["log_pdf_uv"][2] = serde_json::json!(x + 1e-3);
    std::fs::write(&p, serde_json::to_string(&v).unwrap()).unwrap();
    // Loading checks the golden vectors: the model does not load.
    let e = load_err(&d);
    assert!(
        e.contains("nenv.json")
            && e.contains("golden flow_pdf.log_pdf_uv not reproduced by ONNX Runtime")
            && e.contains("1 of"),
        "{e}"
    );
    assert_eq!(e.lines().count(), 1, "{e}");
    // Asked to load anyway, it says what failed.
    let opts = LoadOptions {
        require_golden: false,
        ..Default::default()
    };
    let m = NeuralModel::load_with(&d, &opts).unwrap();
    let bad: Vec<_> = m.golden().iter().filter(|c| !c.passes()).collect();
    assert_eq!(bad.len(), 1, "{:?}", m.golden());
    assert_eq!(bad[0].output, "flow_pdf.log_pdf_uv");
    assert_eq!(bad[0].failures, 1);
    assert!((bad[0].max_abs_diff - 1e-3).abs() < 1e-5);
}

fn copy_model(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).unwrap();
    for e in std::fs::read_dir(from).unwrap().flatten() {
        if e.path().is_file() {
            std::fs::copy(e.path(), to.join(e.file_name())).unwrap();
        }
    }
}

fn edit_manifest(dir: &Path, f: impl FnOnce(&mut serde_json::Value)) {
    let p = dir.join("nenv.json");
    let mut v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&p).unwrap()).unwrap();
    f(&mut v);
    std::fs::write(&p, serde_json::to_string(&v).unwrap()).unwrap();
}

#[test]
fn a_golden_failure_on_a_shipped_model_is_caught_on_both_engines() {
    let tmp = tempfile::tempdir().unwrap();
    let d = tmp.path().join("m");
    copy_model(&shipped_dirs()[0], &d);
    edit_manifest(&d, |v| {
        let x = v["golden"]["flow_sample"]["uv"][4][0].as_f64().unwrap();
        v["golden"]["flow_sample"]["uv"][4][0] = serde_json::json!(x + 1e-3);
    });
    // Auto tries the native evaluator, then ONNX Runtime; both fail and the error says so.
    let e = load_err(&d);
    assert!(
        e.contains("golden flow_sample.uv not reproduced by ONNX Runtime")
            && e.contains("native engine")
            && e.contains("the native evaluator"),
        "{e}"
    );
    let e = load_on(&d, Engine::Native).unwrap_err().to_string();
    assert!(
        e.contains("golden flow_sample.uv not reproduced by the native evaluator"),
        "{e}"
    );
}

/// Points over the whole square: a stratified grid, the edges and corners, and knots.
fn many_points() -> Vec<[f32; 2]> {
    let mut p: Vec<[f32; 2]> = stratified(64).iter().map(|u| [u.x, u.y]).collect();
    let one_m = 1.0 - f32::EPSILON / 2.0;
    for a in [0.0, 1e-7, 0.5, one_m, 1.0] {
        for b in [0.0, 1e-7, 0.25, one_m, 1.0] {
            p.push([a, b]);
        }
    }
    p
}

#[test]
fn the_engines_agree_everywhere_not_only_at_the_golden_points() {
    for d in shipped_dirs() {
        let (o, n) = (
            load_on(&d, Engine::Ort).unwrap(),
            load_on(&d, Engine::Native).unwrap(),
        );
        let m = o.manifest();
        // Each engine is within the manifest's tolerance of PyTorch at the golden points, so
        // within twice that of the other there. Elsewhere a steep flow is ill-conditioned in
        // float32 (what the golden slack measures): a few points may differ by more, but never
        // by more than `worst` (1e-2 in log-density is 1% of the density; the sharpest shipped
        // model, noon_grass_1k-fast, differs by at most 1.1e-3, at one point in about 10^4).
        let mut over = 0usize;
        let mut checked = 0usize;
        let mut close = |what: &str, a: f32, b: f32, worst: f64| {
            let t = m.tolerance(what);
            let lim = 2.0 * (t.abs + t.rel * b.abs() as f64);
            let diff = (a - b).abs() as f64;
            assert!(
                a.is_finite() && diff <= worst.max(lim),
                "{}: {what} {a} vs {b}",
                d.display()
            );
            checked += 1;
            over += usize::from(diff > lim);
        };
        let x = many_points();
        let (uo, lo) = o.flow_sample(&x).unwrap();
        let (un, ln) = n.flow_sample(&x).unwrap();
        for i in 0..x.len() {
            close("uv", un[i][0], uo[i][0], 1e-5);
            close("uv", un[i][1], uo[i][1], 1e-5);
            close("log_pdf_uv", ln[i], lo[i], 1e-2);
        }
        let (po, pn) = (o.flow_pdf(&x).unwrap(), n.flow_pdf(&x).unwrap());
        for i in 0..x.len() {
            close("log_pdf_uv", pn[i], po[i], 1e-2);
        }
        let (ro, rn) = (o.radiance(&x).unwrap(), n.radiance(&x).unwrap());
        for i in 0..x.len() {
            for c in 0..3 {
                close("rgb", rn[i][c], ro[i][c], 1e-3 * ro[i][c].abs() as f64);
            }
        }
        assert!(
            over * 1000 <= checked,
            "{}: {over} of {checked} values differ by more than twice the tolerance",
            d.display()
        );
        assert_eq!((o.nonfinite_outputs(), n.nonfinite_outputs()), (0, 0));
    }
}

#[test]
fn auto_picks_the_native_engine_where_it_runs_the_model() {
    let tiny = &shipped_dirs()[0];
    let m = NeuralModel::load(tiny).unwrap();
    assert_eq!(m.engines(), [Some(Engine::Native); 3]);
    assert_eq!(m.sessions_created(), 0, "ONNX Runtime is not used");
    // The analytic fixture is no coupling flow: ONNX Runtime runs it, and asking for the native
    // engine says why it cannot.
    assert_eq!(fixture().engines(), [Some(Engine::Ort); 3]);
    let e = load_on(&fixture_dir(), Engine::Native)
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("flow_sample.onnx") && e.contains("native engine cannot run this model"),
        "{e}"
    );
    assert_eq!("native".parse::<Engine>().unwrap(), Engine::Native);
    assert!("gpu".parse::<Engine>().is_err());
}

#[test]
fn native_weights_are_checked_against_the_manifest() {
    fixture();
    let tmp = tempfile::tempdir().unwrap();
    let tiny = &shipped_dirs()[0];
    // A manifest that describes another architecture than the weights: the native evaluator
    // names the file and the tensor; Auto falls back to ONNX Runtime for the flow graphs.
    let d = tmp.path().join("hidden");
    copy_model(tiny, &d);
    let hidden = {
        let mut h = 0;
        edit_manifest(&d, |v| {
            h = v["flow"]["hidden"].as_u64().unwrap();
            v["flow"]["hidden"] = serde_json::json!(h + 1);
        });
        h
    };
    let e = load_on(&d, Engine::Native).unwrap_err().to_string();
    assert!(
        e.contains("flow_sample.onnx")
            && e.contains("initializer `flow.couplings.0.cond.")
            && e.contains(&format!("has shape [{hidden}, {hidden}]")),
        "{e}"
    );
    let m = NeuralModel::load(&d).unwrap();
    assert_eq!(
        m.engines(),
        [Some(Engine::Ort), Some(Engine::Ort), Some(Engine::Native)]
    );
    // A truncated graph is an error on either engine, naming the file.
    let d = tmp.path().join("cut");
    copy_model(tiny, &d);
    let p = d.join("flow_pdf.onnx");
    let b = std::fs::read(&p).unwrap();
    std::fs::write(&p, &b[..b.len() / 3]).unwrap();
    let e = load_on(&d, Engine::Native).unwrap_err().to_string();
    assert!(e.contains("flow_pdf.onnx"), "{e}");
    let e = load_err(&d);
    assert!(
        e.contains("flow_pdf.onnx") && e.contains("native engine"),
        "{e}"
    );
}

#[test]
fn invert_undoes_sample() {
    for m in all_models().iter().filter(|m| m.has_inverse()) {
        let s = NeuralSampler::new(m.clone());
        let mut u = stratified(40);
        u.extend([Vec2::new(0.5, 0.5), Vec2::new(1e-3, 0.999)]);
        let out = s.sample(&u).unwrap();
        let back = s.invert(&out.dirs).unwrap();
        let again = s
            .sample(&back.iter().map(|b| b.unwrap()).collect::<Vec<_>>())
            .unwrap();
        for i in 0..u.len() {
            let z = back[i].unwrap();
            // The same direction again (to float32 rounding through a steep flow)...
            let gap = (out.dirs[i] - again.dirs[i]).length();
            assert!(gap < 1e-4, "{}: u {} -> {z}: {gap}", name(m), u[i]);
            // ... and, away from the poles and the seam, the same point (with a bright-texel
            // table, where the flow took it: x >= the table's share; invert gives the flow's
            // preimage).
            let uv = uv_from_dir(out.dirs[i]);
            let a = m.bright_table().map_or(0.0, |t| t.mass()) as f32;
            if uv.y > 0.01 && uv.y < 0.99 && u[i].x >= a {
                assert!(
                    (z - u[i]).abs().max_element() < 2e-4,
                    "{}: {} vs {z}",
                    name(m),
                    u[i]
                );
            }
        }
    }
}

#[test]
fn a_model_of_one_part_loads_and_refuses_the_other_clearly() {
    let tmp = tempfile::tempdir().unwrap();
    for (keep, gone) in [("flow", "radiance"), ("radiance", "flow")] {
        let d = tmp.path().join(keep);
        copy_model(&shipped_dirs()[0], &d);
        edit_manifest(&d, |v| {
            v["parts"] = serde_json::json!([keep]);
            let g = v["golden"].as_object_mut().unwrap();
            if gone == "radiance" {
                g.remove("radiance");
            } else {
                g.remove("flow_sample");
                g.remove("flow_pdf");
            }
        });
        let files: &[&str] = if gone == "radiance" {
            &["radiance.onnx"]
        } else {
            &["flow_sample.onnx", "flow_pdf.onnx"]
        };
        for f in files {
            std::fs::remove_file(d.join(f)).unwrap();
        }
        for engine in [Engine::Ort, Engine::Native] {
            let m = Arc::new(load_on(&d, engine).unwrap());
            let uv = [[0.5f32, 0.5]];
            let e = if gone == "radiance" {
                assert!(m.flow_pdf(&uv).unwrap()[0].is_finite());
                assert_eq!(m.engines()[2], None);
                NeuralRadiance::new(m.clone())
                    .eval(&[Vec3::Y])
                    .unwrap_err()
                    .to_string()
            } else {
                assert!(m.radiance(&uv).unwrap()[0][0].is_finite());
                assert_eq!(m.engines()[..2], [None, None]);
                NeuralSampler::new(m.clone())
                    .sample(&[Vec2::splat(0.5)])
                    .unwrap_err()
                    .to_string()
            };
            assert!(
                e.contains(&d.display().to_string())
                    && e.contains(&format!("the model has no {gone}"))
                    && e.contains(&format!("it holds only: {keep}")),
                "{e}"
            );
        }
    }
}

/// A flow mixed with a table of bright texels (what `flow.bright_texels` trains): the contract
/// holds, the density is the mixture of the flow's and the table's, and the
/// table's share of the primary square lands on its texels.
#[test]
fn a_bright_texel_table_is_mixed_with_the_flow() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("mixed");
    let tiny = repo().join("assets/models/noon_grass_1k-tiny");
    copy_model(&tiny, &dir);
    // Texels of a 64 x 32 grid (model frame), ascending: on the top row, one inside, one at the
    // seam's right end, on the last row at the seam.
    let (gw, gh) = (64u64, 32u64);
    let index = [5, 12 * gw + 30, 20 * gw + 63, 31 * gw];
    let prob = [0.4, 0.3, 0.2, 0.1];
    let mass = 0.25;
    edit_manifest(&dir, |v| {
        v["flow"]["texels"] =
            serde_json::json!({"grid": [gw, gh], "index": index, "prob": prob, "mass": mass});
    });
    let plain = NeuralSampler::new(Arc::new(load_on(&tiny, Engine::Native).unwrap()));
    let table_uv = |m: &NeuralModel, d: Vec3| -> f64 {
        let uv = uv_from_dir(d);
        let (u, v) = (to_model_u(uv.x, m.u_offset()) as f64, uv.y as f64);
        let key = ((v * gh as f64).floor() as u64).min(gh - 1) * gw
            + ((u * gw as f64).floor() as u64).min(gw - 1);
        index
            .iter()
            .position(|&i| i == key)
            .map_or(0.0, |k| prob[k] * (gw * gh) as f64)
    };
    // The mixture is computed above the engines: the native one suffices.
    for engine in [Engine::Native] {
        let m = Arc::new(load_on(&dir, engine).unwrap());
        assert_eq!(m.bright_table().map(|t| t.len()), Some(4));
        let s = NeuralSampler::new(m.clone());
        let r = stats::check_sampler(&s, &contract_config(&m, 2)).unwrap();
        eprintln!("mixed ({engine}): {r}");
        assert!(r.passed(), "mixed ({engine}): {r}");
        let u = stratified(40);
        let out = s.sample(&u).unwrap();
        let flow_pdf = plain.pdf(&out.dirs).unwrap();
        for i in 0..u.len() {
            let d = out.dirs[i];
            let t = table_uv(&m, d);
            if u[i].x < mass as f32 {
                assert!(t > 0.0, "{engine}: u {} -> {d}: not on a table texel", u[i]);
            }
            let sin = (d.x as f64).hypot(d.z as f64) / (d.as_dvec3().length());
            let want = (1.0 - mass) * flow_pdf[i] as f64 + mass * t / (equirect::TWO_PI_SQ * sin);
            assert!(
                (out.pdf[i] as f64 - want).abs() <= 2e-3 * want,
                "{engine}: u {} -> {d}: pdf {} vs the mixture {want}",
                u[i],
                out.pdf[i]
            );
        }
    }
    // A table the loader cannot use is refused naming the manifest.
    edit_manifest(&dir, |v| {
        v["flow"]["texels"]["mass"] = serde_json::json!(1.5)
    });
    let e = load_on(&dir, Engine::Native).unwrap_err().to_string();
    assert!(
        e.contains("nenv.json") && e.contains("flow.texels: mass 1.5"),
        "{e}"
    );
}

/// A flow composed with a coarse warp (what `flow.warp_width` / `warp_height` train), of either
/// kind (`flow.warp.kind`: piecewise-constant or bilinear): the contract holds (with and without a
/// bright-texel table), and the density is the flow's at the warped point times the table's
/// density: `f(T(uv)) d(uv)`.
#[test]
fn a_coarse_warp_is_composed_with_the_flow() {
    use nenv_core::equirect::to_world_u;
    use nenv_core::neural::CoarseWarp;
    let tmp = tempfile::tempdir().unwrap();
    let tiny = repo().join("assets/models/noon_grass_1k-tiny");
    // 8 x 4 cells, uneven (a bright band above the middle, a dark ground), positive.
    let (gw, gh) = (8usize, 4usize);
    let raw: Vec<f64> = (0..gw * gh)
        .map(|k| {
            let (r, c) = (k / gw, k % gw);
            [1.0, 6.0, 0.2, 0.5][r] * (1.0 + (c * 5 % 7) as f64)
        })
        .collect();
    let sum: f64 = raw.iter().sum();
    let prob: Vec<f64> = raw.iter().map(|p| p / sum).collect();
    let plain = NeuralSampler::new(Arc::new(load_on(&tiny, Engine::Native).unwrap()));
    for (kind, with_table) in [
        ("constant", false),
        ("constant", true),
        ("bilinear", false),
        ("bilinear", true),
    ] {
        let warp = if kind == "bilinear" {
            CoarseWarp::bilinear(gw, gh, &prob)
        } else {
            CoarseWarp::new(gw, gh, &prob)
        };
        let dir = tmp.path().join(format!("warped-{kind}-{with_table}"));
        copy_model(&tiny, &dir);
        edit_manifest(&dir, |v| {
            v["flow"]["warp"] = serde_json::json!({"kind": kind, "grid": [gw, gh], "prob": prob});
            if with_table {
                v["flow"]["texels"] = serde_json::json!(
                    {"grid": [64, 32], "index": [5, 400, 1999], "prob": [0.5, 0.3, 0.2], "mass": 0.2});
            }
        });
        let m = Arc::new(load_on(&dir, Engine::Native).unwrap());
        assert_eq!(
            m.warp().map(|w| (w.grid(), w.kind())),
            Some(((gw, gh), kind))
        );
        let s = NeuralSampler::new(m.clone());
        let r = stats::check_sampler(&s, &contract_config(&m, 2)).unwrap();
        eprintln!("warped, {kind} (table {with_table}): {r}");
        assert!(r.passed(), "warped, {kind} (table {with_table}): {r}");
        if with_table {
            continue;
        }
        // pdf(d) = f(T(uv)) d(uv): the plain model's density (per unit square) at the warped
        // point, times the cell's density.
        let off = m.u_offset();
        let out = s.sample(&stratified(30)).unwrap();
        let got = s.pdf(&out.dirs).unwrap();
        let mut at = Vec::new();
        let mut want_factor = Vec::new();
        for d in &out.dirs {
            let w = uv_from_dir(*d);
            let (x, dens) = warp.forward(to_model_u(w.x, off) as f64, w.y as f64);
            at.push(dir_from_uv(Vec2::new(
                to_world_u(x[0] as f32, off),
                x[1] as f32,
            )));
            let sin_d = (d.x as f64).hypot(d.z as f64) / d.as_dvec3().length();
            want_factor.push(dens / (equirect::TWO_PI_SQ * sin_d));
        }
        let f = plain.pdf(&at).unwrap();
        for i in 0..at.len() {
            let sin_x = (at[i].x as f64).hypot(at[i].z as f64) / at[i].as_dvec3().length();
            let want = f[i] as f64 * equirect::TWO_PI_SQ * sin_x * want_factor[i];
            assert!(
                (got[i] as f64 - want).abs() <= 2e-3 * want
                    && (out.pdf[i] as f64 - want).abs() <= 2e-3 * want,
                "{}: pdf {} / sample pdf {} vs f(T(uv)) d(uv) {want}",
                out.dirs[i],
                got[i],
                out.pdf[i]
            );
        }
    }
    // A warp the loader cannot use is refused naming the manifest and the field.
    let dir = tmp.path().join("warped-constant-false");
    edit_manifest(&dir, |v| {
        v["flow"]["warp"]["kind"] = serde_json::json!("bicubic")
    });
    let e = load_on(&dir, Engine::Native).unwrap_err().to_string();
    assert!(
        e.contains("nenv.json") && e.contains("flow.warp: `kind`"),
        "{e}"
    );
    edit_manifest(&dir, |v| {
        v["flow"]["warp"]["kind"] = serde_json::json!("constant");
        v["flow"]["warp"]["prob"][3] = serde_json::json!(0.0)
    });
    let e = load_on(&dir, Engine::Native).unwrap_err().to_string();
    assert!(e.contains("nenv.json") && e.contains("flow.warp"), "{e}");
    edit_manifest(&dir, |v| {
        v["flow"]["warp"]["prob"][3] = serde_json::json!(0.01);
        v["flow"]["warp"]["grid"] = serde_json::json!([7, 4])
    });
    let e = load_on(&dir, Engine::Native).unwrap_err().to_string();
    assert!(e.contains("flow.warp") && e.contains("7x4"), "{e}");
}
