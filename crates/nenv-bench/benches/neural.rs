//! The neural sampler and radiance on both engines (ONNX Runtime through ort, and the native
//! evaluator) next to the tabular samplers, in the same criterion groups, so their ratios are
//! read from one run.
//!
//! Model: `$NENV_BENCH_MODEL` if set, else the first folder under `assets/models/` whose manifest
//! says `"config": "fast"`, else the first with a `nenv.json` (the shipped tiny model), else the
//! analytic test fixture (printed at start; the fixture runs on ONNX Runtime only). Tabular
//! samplers are built on the model's own radiance tabulated at 1024x512, so every method samples
//! the same content.
//!
//! Groups `neural/sample`, `neural/pdf` (methods `pc`, `hier`, `neural-ort`, `neural-native`) and
//! `neural/radiance` (`siren-ort`, `siren-native` next to `bilinear`, a lookup in the tabulated
//! map), each over batch sizes 1, 64, 625 (a 25x25 tile), 4096 and 65536; `t1` is one call on the
//! calling thread (the model loaded with `split_long_batches: false`), `tN` the batch split into
//! one rayon chunk per thread of the global pool. Throughput is in elements per second.
//!
//! `t1` is timed in the process's CPU time (`CLOCK_PROCESS_CPUTIME_ID`: what a call costs in CPU
//! seconds, over all of the process's threads), so that other processes of a shared machine,
//! which take the core away for a while, do not count. The neural samplers and ONNX Runtime (one
//! intra-op thread) run on the calling thread; `bilinear` splits batches of 4096 and more over
//! rayon's workers itself and is charged for all of them. `tN` is wall-clock time.
//!
//! `cargo bench -p nenv-bench --bench neural` (criterion's name filter selects a part, e.g.
//! `-- 'neural/sample/neural'`).

mod cpu_time;

use criterion::measurement::Measurement;

use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion, Throughput};
use glam::{Vec2, Vec3};
use nenv_core::equirect::{dir_from_uv, pixel_centre_uv};
use nenv_core::lookup::{Filter, ImageRadiance};
use nenv_core::neural::{Engine, LoadOptions, NeuralModel, NeuralRadiance, NeuralSampler};
use nenv_core::stats::uniform_points;
use nenv_core::{EnvMap, EnvRadiance, EnvSampler, UniformSphere};
use rayon::prelude::*;
use std::hint::black_box;
use std::path::PathBuf;
use std::sync::{Arc, OnceLock};
use std::time::Duration;

const BATCHES: [usize; 5] = [1, 64, 625, 4096, 65536];

fn model_dir() -> PathBuf {
    if let Some(d) = std::env::var_os("NENV_BENCH_MODEL") {
        return PathBuf::from(d);
    }
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../..");
    let mut shipped: Vec<PathBuf> = std::fs::read_dir(root.join("assets/models"))
        .map(|rd| {
            rd.flatten()
                .map(|e| e.path())
                .filter(|p| p.join("nenv.json").is_file())
                .collect()
        })
        .unwrap_or_default();
    shipped.sort();
    let is_fast = |p: &PathBuf| {
        std::fs::read_to_string(p.join("nenv.json"))
            .ok()
            .and_then(|t| serde_json::from_str::<serde_json::Value>(&t).ok())
            .is_some_and(|m| m["config"] == "fast")
    };
    shipped
        .iter()
        .find(|p| is_fast(p))
        .or(shipped.first())
        .cloned()
        .unwrap_or_else(|| root.join("tests/fixtures/neural/analytic"))
}

/// The model's radiance at the pixel centres of a `w x h` map, in world directions.
fn tabulate(r: &dyn EnvRadiance, w: usize, h: usize) -> EnvMap {
    let dirs: Vec<Vec3> = (0..h)
        .flat_map(|i| (0..w).map(move |j| dir_from_uv(pixel_centre_uv(i, j, w, h))))
        .collect();
    let rgb = r.eval(&dirs).expect("radiance of the benchmark model");
    EnvMap::new(w, h, rgb.iter().map(|c| [c.x, c.y, c.z]).collect()).expect("a valid map")
}

fn par_sample(s: &dyn EnvSampler, u: &[Vec2], chunk: usize) -> usize {
    u.par_chunks(chunk)
        .map(|c| s.sample(c).map(|r| r.dirs.len()).unwrap_or(0))
        .sum()
}

fn par_pdf(s: &dyn EnvSampler, d: &[Vec3], chunk: usize) -> usize {
    d.par_chunks(chunk)
        .map(|c| s.pdf(c).map(|r| r.len()).unwrap_or(0))
        .sum()
}

fn par_eval(r: &dyn EnvRadiance, d: &[Vec3], chunk: usize) -> usize {
    d.par_chunks(chunk)
        .map(|c| r.eval(c).map(|r| r.len()).unwrap_or(0))
        .sum()
}

/// What both measurements share: the samplers and radiances, built once.
struct Setup {
    samplers: Vec<(String, Box<dyn EnvSampler>)>,
    radiances: Vec<(String, Box<dyn EnvRadiance>)>,
    u: Vec<Vec2>,
    d: Vec<Vec3>,
}

fn setup() -> &'static Setup {
    static SETUP: OnceLock<Setup> = OnceLock::new();
    SETUP.get_or_init(build_setup)
}

fn build_setup() -> Setup {
    let dir = model_dir();
    let load = |engine| {
        let opts = LoadOptions {
            split_long_batches: false,
            engine,
            ..Default::default()
        };
        NeuralModel::load_with(&dir, &opts).map(Arc::new)
    };
    let ort = load(Engine::Ort).expect("the benchmark model loads on ONNX Runtime");
    let native = match load(Engine::Native) {
        Ok(m) => Some(m),
        Err(e) => {
            eprintln!("neural bench: no native engine for this model: {e}");
            None
        }
    };
    eprintln!("neural bench: model {}", dir.display());
    let mut models = vec![("ort", ort.clone())];
    models.extend(native.map(|m| ("native", m)));
    let radiance = NeuralRadiance::new(models[models.len() - 1].1.clone());
    let map = tabulate(&radiance, 1024, 512);
    let inputs = nenv_core::Loaded::map(map.clone());
    let mut samplers: Vec<(String, Box<dyn EnvSampler>)> = nenv_core::SamplerKind::TABULAR
        .iter()
        .map(|&k| {
            let s = nenv_core::build_sampler(k, &inputs).expect("tabular samplers build");
            (k.to_string(), s)
        })
        .collect();
    for (engine, m) in &models {
        samplers.push((
            format!("neural-{engine}"),
            Box::new(NeuralSampler::new(m.clone())),
        ));
    }

    let nmax = *BATCHES.iter().max().unwrap_or(&1);
    let u = uniform_points(nmax, 1);
    let d = UniformSphere
        .sample(&uniform_points(nmax, 2))
        .expect("uniform directions")
        .dirs;
    let lookup = ImageRadiance::new(map, Filter::Bilinear);
    let mut radiances: Vec<(String, Box<dyn EnvRadiance>)> =
        vec![("bilinear".into(), Box::new(lookup))];
    for (engine, m) in &models {
        radiances.push((
            format!("siren-{engine}"),
            Box::new(NeuralRadiance::new(m.clone())),
        ));
    }
    Setup {
        samplers,
        radiances,
        u,
        d,
    }
}

/// One thread: each call on the calling thread, timed in the process's CPU time.
fn neural_t1(c: &mut Criterion<cpu_time::CpuTime>) {
    let Setup {
        samplers,
        radiances,
        u,
        d,
    } = setup();
    for op in ["sample", "pdf"] {
        let mut g = c.benchmark_group(format!("neural/{op}"));
        for &n in &BATCHES {
            g.throughput(Throughput::Elements(n as u64));
            let (u, d) = (&u[..n], &d[..n]);
            for (name, s) in samplers {
                let s = s.as_ref();
                g.bench_with_input(BenchmarkId::new(format!("{name}/t1"), n), &n, |b, _| {
                    if op == "sample" {
                        b.iter(|| black_box(s.sample(black_box(u)).unwrap()))
                    } else {
                        b.iter(|| black_box(s.pdf(black_box(d)).unwrap()))
                    }
                });
            }
        }
        g.finish();
    }
    let mut g = c.benchmark_group("neural/radiance");
    for &n in &BATCHES {
        g.throughput(Throughput::Elements(n as u64));
        let d = &d[..n];
        for (name, r) in radiances {
            let r = r.as_ref();
            g.bench_with_input(BenchmarkId::new(format!("{name}/t1"), n), &n, |b, _| {
                b.iter(|| black_box(r.eval(black_box(d)).unwrap()))
            });
        }
    }
    g.finish();
}

/// All threads: the batch split over rayon's pool, timed on the wall clock.
fn neural_tn(c: &mut Criterion) {
    let Setup {
        samplers,
        radiances,
        u,
        d,
    } = setup();
    let threads = rayon::current_num_threads();
    for op in ["sample", "pdf"] {
        let mut g = c.benchmark_group(format!("neural/{op}"));
        for &n in &BATCHES {
            g.throughput(Throughput::Elements(n as u64));
            let chunk = n.div_ceil(threads).max(1);
            let (u, d) = (&u[..n], &d[..n]);
            for (name, s) in samplers {
                let s = s.as_ref();
                if op == "sample" {
                    g.bench_with_input(
                        BenchmarkId::new(format!("{name}/t{threads}"), n),
                        &n,
                        |b, _| b.iter(|| black_box(par_sample(s, black_box(u), chunk))),
                    );
                } else {
                    g.bench_with_input(
                        BenchmarkId::new(format!("{name}/t{threads}"), n),
                        &n,
                        |b, _| b.iter(|| black_box(par_pdf(s, black_box(d), chunk))),
                    );
                }
            }
        }
        g.finish();
    }

    let mut g = c.benchmark_group("neural/radiance");
    for &n in &BATCHES {
        g.throughput(Throughput::Elements(n as u64));
        let chunk = n.div_ceil(threads).max(1);
        let d = &d[..n];
        for (name, r) in radiances {
            let r = r.as_ref();
            g.bench_with_input(
                BenchmarkId::new(format!("{name}/t{threads}"), n),
                &n,
                |b, _| b.iter(|| black_box(par_eval(r, black_box(d), chunk))),
            );
        }
    }
    g.finish();
}

fn config<M: Measurement>(c: Criterion<M>) -> Criterion<M> {
    c.warm_up_time(Duration::from_millis(300))
        .measurement_time(Duration::from_secs(1))
        .sample_size(10)
}

criterion_group! {
    name = t1;
    config = config(Criterion::default().with_measurement(cpu_time::CpuTime::PROCESS));
    targets = neural_t1
}
criterion_group! {
    name = tn;
    config = config(Criterion::default());
    targets = neural_tn
}
criterion_main!(t1, tn);
