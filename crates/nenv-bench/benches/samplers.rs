//! Sampling and density throughput of the tabular samplers.
//!
//! Matrix: map (the shipped 1k map, and the same map area-upsampled to 4096x2048) x sampler
//! (`pc`, `hier`) x operation (`sample` of uniform points, `pdf` of uniform sphere directions) x
//! threads x batch size (1, 625 = a 25x25 tile, 65536). Threads:
//! - `t1`: one call on the whole batch, wall-clock time;
//! - `tN`: the batch split into one rayon chunk per thread of the global pool (N threads),
//!   wall-clock time;
//! - `t1cpu`: as `t1`, timed by the thread's CPU time (see `cpu_time.rs`), which a busy shared
//!   machine distorts much less.
//!
//! Throughput is in elements (samples or densities) per second.
//! `cargo bench -p nenv-bench --bench samplers`, then
//! `python3 crates/nenv-bench/scripts/bench_table.py` for a Markdown table (docs/benchmarks.md).

mod cpu_time;

use criterion::measurement::{Measurement, WallTime};
use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion, Throughput};
use glam::{Vec2, Vec3};
use nenv_bench::{load_asset_map, uniform_dirs, uniform_points, BENCH_MAP};
use nenv_core::prepare::resample_area;
use nenv_core::{build_sampler, EnvMap, EnvSampler, Loaded, SamplerKind};
use rayon::prelude::*;
use std::hint::black_box;
use std::sync::OnceLock;
use std::time::Duration;

const BATCHES: [usize; 3] = [1, 625, 65536];

/// The 1k map and its 4096x2048 area upsample, loaded once for both measurements.
fn maps() -> &'static [(&'static str, EnvMap); 2] {
    static MAPS: OnceLock<[(&'static str, EnvMap); 2]> = OnceLock::new();
    MAPS.get_or_init(|| {
        let map = load_asset_map(BENCH_MAP).expect("the shipped benchmark map loads");
        let big = resample_area(&map, 4096, 2048).expect("upsampling to 4096x2048 works");
        [("1k", map), ("4k", big)]
    })
}

fn sample_par(s: &dyn EnvSampler, u: &[Vec2], chunk: usize) -> usize {
    u.par_chunks(chunk)
        .map(|c| s.sample(c).map(|r| r.dirs.len()).unwrap_or(0))
        .sum()
}

fn pdf_par(s: &dyn EnvSampler, d: &[Vec3], chunk: usize) -> usize {
    d.par_chunks(chunk)
        .map(|c| s.pdf(c).map(|r| r.len()).unwrap_or(0))
        .sum()
}

/// Benchmarks every cell of the matrix under measurement `M`; `parallel` adds the `tN` runs.
fn matrix<M: Measurement>(c: &mut Criterion<M>, t1_name: &str, parallel: bool) {
    let threads = rayon::current_num_threads();
    let u = uniform_points(*BATCHES.iter().max().unwrap(), 1);
    let d = uniform_dirs(u.len(), 2);
    for (label, map) in maps() {
        let inputs = Loaded::map(map.clone());
        for kind in SamplerKind::TABULAR {
            let s = build_sampler(kind, &inputs).expect("tabular samplers build from a map");
            let s = s.as_ref();
            for op in ["sample", "pdf"] {
                let mut g = c.benchmark_group(format!("{label}/{kind}/{op}"));
                for &n in &BATCHES {
                    g.throughput(Throughput::Elements(n as u64));
                    let chunk = n.div_ceil(threads).max(1);
                    let (u, d) = (&u[..n], &d[..n]);
                    let tn = format!("t{threads}");
                    if op == "sample" {
                        g.bench_function(BenchmarkId::new(t1_name, n), |b| {
                            b.iter(|| black_box(s.sample(black_box(u)).unwrap()))
                        });
                        if parallel {
                            g.bench_function(BenchmarkId::new(&tn, n), |b| {
                                b.iter(|| black_box(sample_par(s, black_box(u), chunk)))
                            });
                        }
                    } else {
                        g.bench_function(BenchmarkId::new(t1_name, n), |b| {
                            b.iter(|| black_box(s.pdf(black_box(d)).unwrap()))
                        });
                        if parallel {
                            g.bench_function(BenchmarkId::new(&tn, n), |b| {
                                b.iter(|| black_box(pdf_par(s, black_box(d), chunk)))
                            });
                        }
                    }
                }
                g.finish();
            }
        }
    }
}

fn wall(c: &mut Criterion<WallTime>) {
    matrix(c, "t1", true);
}

fn cpu(c: &mut Criterion<cpu_time::CpuTime>) {
    matrix(c, "t1cpu", false);
}

// Short runs: the benchmark machine is small and shared.
criterion_group! {
    name = wall_clock;
    config = Criterion::default()
        .warm_up_time(Duration::from_millis(300))
        .measurement_time(Duration::from_millis(1200))
        .sample_size(10);
    targets = wall
}
criterion_group! {
    name = thread_cpu;
    config = Criterion::default()
        .with_measurement(cpu_time::CpuTime::THREAD)
        .warm_up_time(Duration::from_millis(300))
        .measurement_time(Duration::from_millis(1200))
        .sample_size(10);
    targets = cpu
}
criterion_main!(wall_clock, thread_cpu);
