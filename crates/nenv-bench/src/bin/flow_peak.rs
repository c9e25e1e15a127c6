//! The native flow against the FMA limit of one core: prints, per model, the flow's multiply-adds
//! per point (counted from its manifest, `nenv_core::neural::native::FlowArithmetic`), the
//! measured peak rate of fused multiply-adds of this core, the rate a kernel at that peak would
//! reach, the measured rates of `flow_sample` and `flow_pdf` on the native evaluator at one batch
//! size, and the fraction of the peak, as a Markdown table (docs/benchmarks.md, "Flow
//! arithmetic").
//!
//! `cargo run --release -p nenv-bench --bin flow_peak [-- [--batch B] [MODEL_DIR...]]`
//! (default: batch 625, every folder of `assets/models/` with a `nenv.json`).
//!
//! Rates: `nenv_core::timing::Meter` (thread CPU time, best of 5 rounds of at least 0.2 s), one
//! call of B points at a time on the calling thread. The peak: the same meter on a loop of
//! independent fused multiply-adds (12 accumulators, enough to cover the FMA latency), with
//! 512-bit registers where the CPU has AVX-512F and with 256-bit ones (AVX2 + FMA); the better is
//! the peak. Pin it for per-core figures: `taskset -c 0`.

#![deny(unsafe_op_in_unsafe_fn)]

use nenv_core::neural::native::FlowArithmetic;
use nenv_core::neural::{Engine, LoadOptions, NeuralModel};
use nenv_core::timing::Meter;
use std::path::PathBuf;

/// Iterations of the peak loop per call.
const PEAK_ITERS: u64 = 1 << 20;
/// Independent accumulators of the peak loop.
const ACC: usize = 12;

#[cfg(target_arch = "x86_64")]
mod peak {
    use super::{ACC, PEAK_ITERS};
    use std::arch::x86_64::*;

    /// `PEAK_ITERS * ACC` 512-bit fused multiply-adds (16 float32 each); returns a value that
    /// depends on all of them.
    ///
    /// # Safety
    /// The CPU has AVX-512F.
    #[target_feature(enable = "avx512f")]
    pub unsafe fn fma512(seed: f32) -> f32 {
        let mut acc = [_mm512_set1_ps(seed); ACC];
        let a = _mm512_set1_ps(0.999_999);
        let b = _mm512_set1_ps(1e-7);
        for _ in 0..PEAK_ITERS {
            for v in acc.iter_mut() {
                *v = _mm512_fmadd_ps(*v, a, b);
            }
        }
        let s = acc
            .iter()
            .fold(_mm512_setzero_ps(), |s, &v| _mm512_add_ps(s, v));
        _mm512_reduce_add_ps(s)
    }

    /// `PEAK_ITERS * ACC` 256-bit fused multiply-adds (8 float32 each).
    ///
    /// # Safety
    /// The CPU has AVX2 and FMA.
    #[target_feature(enable = "avx2,fma")]
    pub unsafe fn fma256(seed: f32) -> f32 {
        let mut acc = [_mm256_set1_ps(seed); ACC];
        let a = _mm256_set1_ps(0.999_999);
        let b = _mm256_set1_ps(1e-7);
        for _ in 0..PEAK_ITERS {
            for v in acc.iter_mut() {
                *v = _mm256_fmadd_ps(*v, a, b);
            }
        }
        let s = acc
            .iter()
            .fold(_mm256_setzero_ps(), |s, &v| _mm256_add_ps(s, v));
        let mut out = [0.0f32; 8];
        // SAFETY: `out` holds 8 floats.
        unsafe { _mm256_storeu_ps(out.as_mut_ptr(), s) };
        out.iter().sum()
    }
}

/// Measured float32 fused multiply-adds per second of thread CPU time: (512-bit, 256-bit).
fn peaks(meter: &Meter) -> (Option<f64>, Option<f64>) {
    #[cfg(target_arch = "x86_64")]
    {
        let run = |lanes: usize, f: &(dyn Fn(f32) -> f32 + Sync)| {
            let fmas = PEAK_ITERS as usize * ACC * lanes;
            meter
                .measure(1, fmas, &|_| -> Result<(), ()> {
                    std::hint::black_box(f(std::hint::black_box(0.5)));
                    Ok(())
                })
                .ok()
                .map(|r| r.per_cpu_s)
        };
        let z = if std::arch::is_x86_feature_detected!("avx512f") {
            // SAFETY: the CPU has AVX-512F (checked).
            run(16, &|s| unsafe { peak::fma512(s) })
        } else {
            None
        };
        let y = if std::arch::is_x86_feature_detected!("avx2")
            && std::arch::is_x86_feature_detected!("fma")
        {
            // SAFETY: the CPU has AVX2 and FMA (checked).
            run(8, &|s| unsafe { peak::fma256(s) })
        } else {
            None
        };
        (z, y)
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        let _ = meter;
        (None, None)
    }
}

fn main() {
    let mut batch = 625usize;
    let mut dirs: Vec<PathBuf> = Vec::new();
    let mut args = std::env::args().skip(1);
    while let Some(a) = args.next() {
        if a == "--batch" {
            match args.next().and_then(|v| v.parse().ok()) {
                Some(b) if b > 0 => batch = b,
                _ => {
                    eprintln!("error: --batch needs a positive integer");
                    std::process::exit(2);
                }
            }
        } else {
            dirs.push(PathBuf::from(a));
        }
    }
    if dirs.is_empty() {
        let root = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../assets/models");
        dirs = std::fs::read_dir(&root)
            .map(|rd| {
                rd.flatten()
                    .map(|e| e.path())
                    .filter(|p| p.join("nenv.json").is_file())
                    .collect()
            })
            .unwrap_or_default();
        dirs.sort();
    }
    let meter = Meter { min_round_s: 0.2 };
    let (p512, p256) = peaks(&meter);
    let peak = p512.into_iter().chain(p256).fold(0.0f64, f64::max);
    let g = |p: Option<f64>| p.map_or("-".to_string(), |v| format!("{:.1}", v / 1e9));
    println!(
        "Peak float32 FMA/s of this core (thread CPU time): 512-bit {} G, 256-bit {} G; the \
         peak used: {:.1} G (measured again at the end). Batch {batch}; {}.",
        g(p512),
        g(p256),
        peak / 1e9,
        meter.rule()
    );
    println!();
    println!(
        "| model | op | dense FMA | spline FMA | encoding FMA | total FMA | peak M/s | \
         measured M/s | of peak | max abs diff log p, uv vs ONNX Runtime |"
    );
    println!("|---|---|---:|---:|---:|---:|---:|---:|---:|---:|");
    let opts = LoadOptions {
        engine: Engine::Native,
        split_long_batches: false,
        ..Default::default()
    };
    let mut failed = false;
    for dir in &dirs {
        let name = dir
            .file_name()
            .map_or_else(|| dir.display().to_string(), |n| n.to_string_lossy().into());
        let model = match NeuralModel::load_with(dir, &opts) {
            Ok(m) => m,
            Err(e) => {
                eprintln!("error: {}: {e}", dir.display());
                failed = true;
                continue;
            }
        };
        // Points of a low-discrepancy lattice, away from the edges.
        let pts: Vec<[f32; 2]> = (0..batch)
            .map(|i| {
                let a = (i as f64 + 0.5) / batch as f64;
                let b = (i as f64 * 0.618_033_988_749_895).fract();
                [a as f32, b.clamp(1e-4, 1.0 - 1e-4) as f32]
            })
            .collect();
        // The same model on ONNX Runtime (the float64 spline of the graphs), where it loads.
        let ort = NeuralModel::load_with(
            dir,
            &LoadOptions {
                engine: Engine::Ort,
                ..opts.clone()
            },
        )
        .ok();
        let probe = probe_points();
        for (op, sample) in [("sample", true), ("pdf", false)] {
            let Some(a) = FlowArithmetic::of_config(&model.manifest().flow, sample) else {
                eprintln!(
                    "error: {}: the manifest's flow config is incomplete",
                    dir.display()
                );
                failed = true;
                continue;
            };
            let rate = meter.measure(1, batch, &|_| -> nenv_core::Result<()> {
                if sample {
                    std::hint::black_box(model.flow_sample(&pts)?);
                } else {
                    std::hint::black_box(model.flow_pdf(&pts)?);
                }
                Ok(())
            });
            let rate = match rate {
                Ok(r) => r.per_cpu_s,
                Err(e) => {
                    eprintln!("error: {}: {e}", dir.display());
                    failed = true;
                    continue;
                }
            };
            let at_peak = peak / a.total() as f64;
            let diff = ort
                .as_ref()
                .and_then(|o| max_diff(&model, o, &probe, sample))
                .map_or("-".to_string(), |(l, u)| format!("{l:.1e}, {u:.1e}"));
            println!(
                "| {name} | {op} | {} | {} | {} | {} | {:.3} | {:.3} | {:.2} | {diff} |",
                a.dense,
                a.spline,
                a.encoding,
                a.total(),
                at_peak / 1e6,
                rate / 1e6,
                rate / at_peak
            );
        }
    }
    let (q512, q256) = peaks(&meter);
    println!();
    println!(
        "Peak at the end: 512-bit {} G, 256-bit {} G. Differences: over {} points (a 100x100 \
         lattice, 2000 points within 1e-3 of the edges, the corners), the sample's log p and uv, \
         the density's log p.",
        g(q512),
        g(q256),
        probe_points().len()
    );
    if failed {
        std::process::exit(1);
    }
}

/// Points to compare the engines on: a lattice, points near the edges, the corners.
fn probe_points() -> Vec<[f32; 2]> {
    let mut p: Vec<[f32; 2]> = (0..100 * 100)
        .map(|i| {
            let (a, b) = (i % 100, i / 100);
            [(a as f32 + 0.5) / 100.0, (b as f32 + 0.5) / 100.0]
        })
        .collect();
    for i in 0..500 {
        let t = (i as f32 + 0.5) / 500.0;
        let e = 1e-3 * ((i * 7919) % 500) as f32 / 500.0;
        p.extend([[t, e], [t, 1.0 - e], [e, t], [1.0 - e, t]]);
    }
    for c in [0.0f32, 1.0] {
        for d in [0.0f32, 1.0] {
            p.push([c, d]);
        }
    }
    p
}

/// The largest `|log p|` and `|uv|` differences of `a` and `b` on `pts` (`uv` only when
/// sampling); `None` where a call fails.
fn max_diff(
    a: &NeuralModel,
    b: &NeuralModel,
    pts: &[[f32; 2]],
    sample: bool,
) -> Option<(f64, f64)> {
    let d = |x: f32, y: f32| (x as f64 - y as f64).abs();
    if sample {
        let (ua, la) = a.flow_sample(pts).ok()?;
        let (ub, lb) = b.flow_sample(pts).ok()?;
        let l = la
            .iter()
            .zip(&lb)
            .map(|(&x, &y)| d(x, y))
            .fold(0.0, f64::max);
        let u = ua
            .iter()
            .zip(&ub)
            .map(|(x, y)| d(x[0], y[0]).max(d(x[1], y[1])))
            .fold(0.0, f64::max);
        Some((l, u))
    } else {
        let la = a.flow_pdf(pts).ok()?;
        let lb = b.flow_pdf(pts).ok()?;
        let l = la
            .iter()
            .zip(&lb)
            .map(|(&x, &y)| d(x, y))
            .fold(0.0, f64::max);
        Some((l, 0.0))
    }
}
