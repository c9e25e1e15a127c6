//! The bfloat16 experiment of docs/benchmarks.md ("Half precision"): the native
//! evaluator's dense layers with bfloat16 products (AVX-512 BF16) against its float32 kernel.
//!
//! ```sh
//! cargo run --release -p nenv-bench --features nenv-core/bf16-experiment --example bf16 -- \
//!     assets/models/noon_grass_1k-fast [BATCH [ROUNDS]]
//! ```
//!
//! prints the golden check of both (largest |diff| per output, against the manifest's
//! tolerances), then the thread CPU time of `sample`, `pdf` and `radiance` calls of `BATCH`
//! points (625) on the native engine in float32 and in bfloat16, interleaved call by call over
//! `ROUNDS` rounds (200), medians and their ratio.
//!
//! `--serve-pdf MODEL f32|bf16` instead answers `flow_pdf` queries on stdin (a little-endian
//! `u64` count, then that many float32 `(u, v)` pairs) with float32 log densities on stdout:
//! `crates/nenv-bench/scripts/bf16_kl.py` runs the trainer's flow metrics (KL) through it.

use glam::{Vec2, Vec3};
use nenv_core::neural::native::set_bf16_experiment;
use nenv_core::neural::{Engine, LoadOptions, NeuralModel, NeuralRadiance, NeuralSampler};
use nenv_core::stats::uniform_points;
use nenv_core::{EnvRadiance, EnvSampler, UniformSphere};
use std::io::{Read, Write};
use std::sync::Arc;

const USAGE: &str = "usage: bf16 MODEL [BATCH [ROUNDS]] | bf16 --serve-pdf MODEL f32|bf16";

fn main() {
    if let Err(e) = run() {
        eprintln!("error: {e}");
        std::process::exit(1);
    }
}

fn run() -> Result<(), String> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    if args.first().map(String::as_str) == Some("--serve-pdf") {
        let (Some(dir), Some(mode)) = (args.get(1), args.get(2)) else {
            return Err(USAGE.into());
        };
        let bf16 = match mode.as_str() {
            "f32" => false,
            "bf16" => true,
            _ => return Err(format!("--serve-pdf: mode {mode:?} is not f32 or bf16")),
        };
        return serve_pdf(&load(dir)?, bf16);
    }
    let Some(dir) = args.first() else {
        return Err(USAGE.into());
    };
    let number = |i: usize, default: usize| -> Result<usize, String> {
        args.get(i).map_or(Ok(default), |s| match s.parse() {
            Ok(v) if v > 0 => Ok(v),
            _ => Err(format!("{s:?} is not a positive whole number ({USAGE})")),
        })
    };
    let (n, rounds) = (number(1, 625)?, number(2, 200)?);
    let model = Arc::new(load(dir)?);
    if !set_bf16_experiment(true) {
        return Err(
            "this CPU lacks AVX-512F or AVX-512 BF16: the bfloat16 kernel cannot run".into(),
        );
    }
    set_bf16_experiment(false);

    println!(
        "golden check of {dir} on the native engine (largest |diff|, tolerance abs/rel, outside):"
    );
    for bf16 in [false, true] {
        set_bf16_experiment(bf16);
        let checks = model.check_golden().map_err(|e| e.to_string())?;
        for g in checks {
            println!(
                "  {:<5} {:<22} {:.3e}  ({:.0e}/{:.0e})  {} of {}",
                if bf16 { "bf16" } else { "f32" },
                g.output,
                g.max_abs_diff,
                g.tolerance.abs,
                g.tolerance.rel,
                g.failures,
                g.values
            );
        }
    }
    set_bf16_experiment(false);

    let sampler = NeuralSampler::new(model.clone());
    let radiance = NeuralRadiance::new(model);
    let u: Vec<Vec2> = uniform_points(n, 1);
    let d: Vec<Vec3> = UniformSphere
        .sample(&uniform_points(n, 2))
        .map_err(|e| e.to_string())?
        .dirs;
    println!(
        "thread CPU time per call, batch {n}, {rounds} rounds interleaved (medians; speed of bf16 = f32 time / bf16 time):"
    );
    for op in ["sample", "pdf", "radiance"] {
        let mut t = [Vec::new(), Vec::new()];
        for _ in 0..rounds {
            for (k, times) in t.iter_mut().enumerate() {
                set_bf16_experiment(k == 1);
                let c = cpu_now();
                let r = match op {
                    "sample" => sampler
                        .sample(&u)
                        .map(|s| std::hint::black_box(s).dirs.len()),
                    "pdf" => sampler.pdf(&d).map(|p| std::hint::black_box(p).len()),
                    _ => radiance.eval(&d).map(|v| std::hint::black_box(v).len()),
                };
                times.push(cpu_now() - c);
                r.map_err(|e| e.to_string())?;
            }
        }
        set_bf16_experiment(false);
        let [f32_t, bf16_t] = t.map(|mut v| {
            v.sort_by(f64::total_cmp);
            v[v.len() / 2]
        });
        println!(
            "  {op:<8} f32 {:>8.1} us  bf16 {:>8.1} us  bf16 speed {:.2}x",
            f32_t * 1e6,
            bf16_t * 1e6,
            f32_t / bf16_t
        );
    }
    Ok(())
}

fn load(dir: &str) -> Result<NeuralModel, String> {
    NeuralModel::load_with(
        dir,
        &LoadOptions {
            split_long_batches: false,
            engine: Engine::Native,
            ..Default::default()
        },
    )
    .map_err(|e| e.to_string())
}

fn serve_pdf(model: &NeuralModel, bf16: bool) -> Result<(), String> {
    if bf16 && !set_bf16_experiment(true) {
        return Err(
            "this CPU lacks AVX-512F or AVX-512 BF16: the bfloat16 kernel cannot run".into(),
        );
    }
    let (mut input, mut output) = (std::io::stdin().lock(), std::io::stdout().lock());
    let io = |e: std::io::Error| format!("--serve-pdf: {e}");
    loop {
        let mut count = [0u8; 8];
        match input.read_exact(&mut count) {
            Ok(()) => {}
            Err(e) if e.kind() == std::io::ErrorKind::UnexpectedEof => return Ok(()),
            Err(e) => return Err(io(e)),
        }
        let n = usize::try_from(u64::from_le_bytes(count))
            .ok()
            .filter(|&n| n <= 1 << 28)
            .ok_or("--serve-pdf: a query of more than 2^28 points")?;
        let mut buf = vec![0u8; n * 8];
        input.read_exact(&mut buf).map_err(io)?;
        let f = |c: &[u8]| f32::from_le_bytes([c[0], c[1], c[2], c[3]]);
        let uv: Vec<[f32; 2]> = buf.chunks_exact(8).map(|c| [f(c), f(&c[4..])]).collect();
        let log_pdf = model.flow_pdf(&uv).map_err(|e| e.to_string())?;
        let bytes: Vec<u8> = log_pdf.iter().flat_map(|v| v.to_le_bytes()).collect();
        output.write_all(&bytes).map_err(io)?;
        output.flush().map_err(io)?;
    }
}

/// This thread's CPU time in seconds (what a shared, loaded machine distorts least).
fn cpu_now() -> f64 {
    let mut t = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: `t` is a valid timespec to write; CLOCK_THREAD_CPUTIME_ID exists on Linux.
    unsafe { libc::clock_gettime(libc::CLOCK_THREAD_CPUTIME_ID, &mut t) };
    t.tv_sec as f64 + t.tv_nsec as f64 * 1e-9
}
