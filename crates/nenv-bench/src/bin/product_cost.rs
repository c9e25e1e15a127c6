//! Cost of the product sampler per shading point (its frame for a new proxy, then one sample)
//! and per escaped ray (`pdf_with`), for cosine and GGX-lobe proxies, on one thread: prints one
//! line per map and proxy, in ns, after the cost of `pc`'s sample and density (thread CPU time, best of `ROUNDS` rounds of about 0.2 s).
//!
//! `taskset -c 0 cargo run --release -p nenv-bench --bin product_cost -- MAP...`
//! (no argument: the shipped 1k map; `PROXY="ggx 0.05"` in the environment: that proxy only).

use glam::{Vec2, Vec3};
use nenv_bench::{load_asset_map, BENCH_MAP};
use nenv_core::io::{load_map, LoadOptions};
use nenv_core::product::{ProductSampler, Proxy};
use nenv_core::tabular::PiecewiseConstant2D;
use nenv_core::timing::thread_cpu_time;
use nenv_core::{EnvMap, EnvSampler};
use rand::{Rng, SeedableRng};
use std::path::Path;

const BATCH: usize = 625;
const ROUNDS: usize = 5;

fn unit(rng: &mut rand_pcg::Pcg64) -> Vec3 {
    loop {
        let v = Vec3::new(
            rng.random_range(-1.0..1.0),
            rng.random_range(-1.0..1.0),
            rng.random_range(-1.0..1.0),
        );
        let l = v.length_squared();
        if l > 1e-4 && l <= 1.0 {
            return v / l.sqrt();
        }
    }
}

/// Best ns per element of `f` over `ROUNDS` rounds.
fn best_ns(mut f: impl FnMut()) -> f64 {
    let mut best = f64::INFINITY;
    for _ in 0..ROUNDS {
        let t0 = thread_cpu_time();
        let mut calls = 0usize;
        while (thread_cpu_time() - t0).as_secs_f64() < 0.2 {
            f();
            calls += 1;
        }
        let dt = (thread_cpu_time() - t0).as_secs_f64();
        best = best.min(dt * 1e9 / (calls * BATCH) as f64);
    }
    best
}

fn report(label: &str, map: &EnvMap) {
    let sampler = ProductSampler::new(map);
    let mut rng = rand_pcg::Pcg64::seed_from_u64(7);
    let u: Vec<Vec2> = (0..BATCH)
        .map(|_| Vec2::new(rng.random(), rng.random()))
        .collect();
    let normals: Vec<Vec3> = (0..BATCH).map(|_| unit(&mut rng)).collect();
    let wos: Vec<Vec3> = normals
        .iter()
        .map(|&n| {
            let w = unit(&mut rng);
            if w.dot(n) < 0.0 {
                -w
            } else {
                w
            }
        })
        .collect();
    let sets: [(&str, Vec<Proxy>); 3] = [
        (
            "cosine",
            normals
                .iter()
                .map(|&n| Proxy::Cosine { normal: n })
                .collect(),
        ),
        (
            "ggx 0.05",
            normals
                .iter()
                .zip(&wos)
                .map(|(&n, &w)| Proxy::conductor(n, w, 0.05))
                .collect(),
        ),
        (
            "ggx 0.3",
            normals
                .iter()
                .zip(&wos)
                .map(|(&n, &w)| Proxy::conductor(n, w, 0.3))
                .collect(),
        ),
    ];
    let pc = PiecewiseConstant2D::new(map);
    let mut dirs = vec![Vec3::ZERO; BATCH];
    let mut pdf = vec![0.0f32; BATCH];
    let s = best_ns(|| {
        pc.sample_into(&u, &mut dirs, &mut pdf)
            .expect("matching lengths");
        std::hint::black_box(&dirs);
    });
    let p = best_ns(|| {
        pc.pdf_into(&normals, &mut pdf).expect("matching lengths");
        std::hint::black_box(&pdf);
    });
    println!("{label}\tpc\tsample {s:.1} ns\tpdf {p:.1} ns");
    let mut frame = sampler.new_frame();
    let mut norms = vec![0.0f32; BATCH];
    let mut out = vec![0.0f32; BATCH];
    let only = std::env::var("PROXY").ok();
    for (name, proxies) in &sets {
        if only.as_deref().is_some_and(|o| o != *name) {
            continue;
        }
        let s = best_ns(|| {
            sampler
                .sample_batch(&mut frame, proxies, &u, &mut dirs, &mut pdf, &mut norms)
                .expect("matching lengths");
            std::hint::black_box(&dirs);
        });
        let p = best_ns(|| {
            sampler
                .pdf_batch(proxies, &norms, &dirs, &mut out)
                .expect("matching lengths");
            std::hint::black_box(&out);
        });
        let f = best_ns(|| {
            for proxy in proxies {
                frame.set(&sampler, proxy);
                std::hint::black_box(frame.norm());
            }
        });
        // One frame's samples alone (independent of each other, as `pc`'s are).
        frame.set(&sampler, &proxies[0]);
        let one = best_ns(|| {
            for (d, &x) in dirs.iter_mut().zip(&u) {
                *d = frame.sample(&sampler, x).0;
            }
            std::hint::black_box(&dirs);
        });
        println!(
            "{label}\t{name}\tshading point {s:.1} ns (its frame {f:.1} ns, a sample of one frame {one:.1} ns)\tpdf_with {p:.1} ns"
        );
    }
}

fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    if args.is_empty() {
        match load_asset_map(BENCH_MAP) {
            Ok(map) => report(BENCH_MAP, &map),
            Err(e) => eprintln!("{BENCH_MAP}: {e}"),
        }
    }
    for path in &args {
        match load_map(Path::new(path), &LoadOptions::default()) {
            Ok(m) => report(path, &m.map),
            Err(e) => eprintln!("{path}: {e}"),
        }
    }
}
