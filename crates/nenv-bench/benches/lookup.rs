//! Throughput of the image radiance lookup (`nenv_core::lookup::ImageRadiance`).
//!
//! Matrix: map (the shipped 1k map, and the same map area-upsampled to 4096x2048, far larger
//! than the caches) x filter (`bilinear`, `nearest`) x batch (625 = a 25x25 tile, the renderer's
//! batch, and 4000), one thread, timed by the thread's CPU time (see `cpu_time.rs`). Each call
//! takes the next `batch` directions of a pool of 2^20 uniform ones, so that successive calls
//! do not find their texels in the cache as a repeated batch would.
//! `cargo bench -p nenv-bench --bench lookup`.

mod cpu_time;

use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion, Throughput};
use glam::Vec3;
use nenv_bench::{load_asset_map, uniform_dirs, BENCH_MAP};
use nenv_core::lookup::{Filter, ImageRadiance};
use nenv_core::prepare::resample_area;
use nenv_core::EnvRadiance;
use std::hint::black_box;
use std::time::Duration;

/// A tile, and the largest batch that runs on the calling thread alone (from 4096 directions
/// on, `eval_into` splits the batch over the thread pool, whose work the thread's clock misses).
const BATCHES: [usize; 2] = [625, 4000];
const POOL: usize = 1 << 20;

fn lookups(c: &mut Criterion<cpu_time::CpuTime>) {
    let map = load_asset_map(BENCH_MAP).expect("the shipped benchmark map loads");
    let big = resample_area(&map, 4096, 2048).expect("upsampling to 4096x2048 works");
    let dirs = uniform_dirs(POOL, 2);
    let mut out = vec![Vec3::ZERO; *BATCHES.iter().max().unwrap()];
    for (label, map) in [("1k", map), ("4k", big)] {
        for filter in [Filter::Bilinear, Filter::Nearest] {
            let r = ImageRadiance::new(map.clone(), filter);
            let mut g = c.benchmark_group(format!("{label}/radiance/{filter}"));
            for n in BATCHES {
                g.throughput(Throughput::Elements(n as u64));
                let mut at = 0;
                g.bench_function(BenchmarkId::new("t1cpu", n), |b| {
                    b.iter(|| {
                        let d = &dirs[at..at + n];
                        at = (at + n) % (POOL - n);
                        r.eval_into(black_box(d), &mut out[..n]).unwrap();
                        black_box(&out);
                    })
                });
            }
            g.finish();
        }
    }
}

// Short runs: the benchmark machine is small and shared.
criterion_group! {
    name = thread_cpu;
    config = Criterion::default()
        .with_measurement(cpu_time::CpuTime::THREAD)
        .warm_up_time(Duration::from_millis(300))
        .measurement_time(Duration::from_millis(1200))
        .sample_size(10);
    targets = lookups
}
criterion_main!(thread_cpu);
