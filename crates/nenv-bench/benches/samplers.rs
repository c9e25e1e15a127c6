//! Sampling and density throughput of the tabular samplers.
//!
//! Matrix: map (the shipped 1k map, and the same map area-upsampled to 4096x2048) x sampler
//! (`pc`, `hier`) x operation (`sample` of uniform points, `pdf` of uniform sphere directions) x
//! threads (`t1`: one call on the whole batch; `tN`: the batch split into one rayon chunk per
//! thread of the global pool) x batch size (1, 625 = a 25x25 tile, 65536). Throughput is in
//! elements (samples or densities) per second.
//!
//! `cargo bench -p nenv-bench --bench samplers`; `python3 crates/nenv-bench/scripts/bench_table.py`
//! turns the results into the README table.

use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion, Throughput};
use glam::{Vec2, Vec3};
use nenv_bench::{load_asset_map, uniform_dirs, uniform_points, BENCH_MAP};
use nenv_core::prepare::resample_area;
use nenv_core::tabular::{build, TabularKind};
use nenv_core::{EnvMap, EnvSampler};
use rayon::prelude::*;
use std::hint::black_box;
use std::time::Duration;

const BATCHES: [usize; 3] = [1, 625, 65536];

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

fn bench_map(c: &mut Criterion, label: &str, map: &EnvMap) {
    let threads = rayon::current_num_threads();
    let u = uniform_points(*BATCHES.iter().max().unwrap(), 1);
    let d = uniform_dirs(u.len(), 2);
    for kind in TabularKind::ALL {
        let s = build(kind, map);
        let s = s.as_ref();
        for op in ["sample", "pdf"] {
            let mut g = c.benchmark_group(format!("{label}/{kind}/{op}"));
            for &n in &BATCHES {
                g.throughput(Throughput::Elements(n as u64));
                let chunk = n.div_ceil(threads).max(1);
                let (u, d) = (&u[..n], &d[..n]);
                match op {
                    "sample" => {
                        g.bench_with_input(BenchmarkId::new("t1", n), &n, |b, _| {
                            b.iter(|| black_box(s.sample(black_box(u)).unwrap()))
                        });
                        g.bench_with_input(
                            BenchmarkId::new(format!("t{threads}"), n),
                            &n,
                            |b, _| b.iter(|| black_box(sample_par(s, black_box(u), chunk))),
                        );
                    }
                    _ => {
                        g.bench_with_input(BenchmarkId::new("t1", n), &n, |b, _| {
                            b.iter(|| black_box(s.pdf(black_box(d)).unwrap()))
                        });
                        g.bench_with_input(
                            BenchmarkId::new(format!("t{threads}"), n),
                            &n,
                            |b, _| b.iter(|| black_box(pdf_par(s, black_box(d), chunk))),
                        );
                    }
                }
            }
            g.finish();
        }
    }
}

fn samplers(c: &mut Criterion) {
    let map = load_asset_map(BENCH_MAP).expect("the shipped benchmark map loads");
    bench_map(c, "1k", &map);
    let big = resample_area(&map, 4096, 2048).expect("upsampling to 4096x2048 works");
    drop(map);
    bench_map(c, "4k", &big);
}

criterion_group! {
    name = benches;
    // Short runs: the benchmark machine is small and shared.
    config = Criterion::default()
        .warm_up_time(Duration::from_millis(300))
        .measurement_time(Duration::from_millis(1200))
        .sample_size(10);
    targets = samplers
}
criterion_main!(benches);
