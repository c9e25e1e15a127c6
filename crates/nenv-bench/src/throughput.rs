//! Throughput of the environment queries on one map: what `nenv bench` prints.
//!
//! Each figure is elements per second per thread (sampled directions with their densities,
//! densities of uniform sphere directions, radiance lookups of the same directions), the best of
//! a few runs (the least disturbed by other work on the machine). Every thread works through its
//! share of the elements in batches of `batch` (625 = a 25x25 tile, the renderer's batch) into
//! buffers allocated once, as a renderer does.
//!
//! Time is each thread's CPU time (`CLOCK_THREAD_CPUTIME_ID`), which other work sharing the
//! machine distorts much less than wall-clock time (it still shows through the caches); the
//! wall-clock figure is reported beside it.

use glam::Vec3;
use nenv_core::lookup::{Filter, ImageRadiance};
use nenv_core::{build_sampler, EnvMap, EnvRadiance, EnvSampler, Loaded, Result, SamplerKind};
use std::sync::Arc;
use std::time::Instant;

/// What to measure.
#[derive(Clone, Debug)]
pub struct ThroughputConfig {
    /// Samplers whose `sample` and `pdf` are timed.
    pub samplers: Vec<SamplerKind>,
    /// Filters whose radiance lookup is timed.
    pub filters: Vec<Filter>,
    /// Threads working at once.
    pub threads: usize,
    /// Elements per call.
    pub batch: usize,
    /// Elements per run, over all threads.
    pub n: usize,
    /// Timed runs per figure (the best counts), after one warm-up run.
    pub runs: usize,
}

impl Default for ThroughputConfig {
    fn default() -> Self {
        ThroughputConfig {
            samplers: SamplerKind::TABULAR.to_vec(),
            filters: vec![Filter::Bilinear, Filter::Nearest],
            threads: 1,
            batch: 625,
            n: 1_000_000,
            runs: 5,
        }
    }
}

/// One measured figure: million elements per second per thread.
#[derive(Clone, Debug, PartialEq)]
pub struct Figure {
    /// `sample`, `pdf` or `radiance`.
    pub op: &'static str,
    /// The sampler or filter.
    pub method: String,
    /// Per second of each thread's CPU time (the mean over threads of the best run).
    pub mega_per_s_per_thread: f64,
    /// Per second of wall-clock time, divided by the number of threads (best run).
    pub mega_per_wall_s_per_thread: f64,
}

/// CPU time of the calling thread, in seconds.
fn thread_cpu_s() -> f64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: `ts` is a valid, writable timespec; the clock id is a constant Linux provides.
    let rc = unsafe { libc::clock_gettime(libc::CLOCK_THREAD_CPUTIME_ID, &mut ts) };
    if rc != 0 {
        return f64::NAN;
    }
    ts.tv_sec as f64 + ts.tv_nsec as f64 * 1e-9
}

/// Runs `f(thread)` on `threads` threads at once, `runs + 1` times (the first to warm up);
/// the best timed run: (mean thread CPU seconds, wall seconds).
fn best_of(threads: usize, runs: usize, f: &(dyn Fn(usize) + Sync)) -> (f64, f64) {
    let (mut cpu, mut wall) = (f64::INFINITY, f64::INFINITY);
    for run in 0..=runs {
        let t = Instant::now();
        let total: f64 = std::thread::scope(|s| {
            let handles: Vec<_> = (0..threads)
                .map(|k| {
                    s.spawn(move || {
                        let c = thread_cpu_s();
                        f(k);
                        thread_cpu_s() - c
                    })
                })
                .collect();
            handles
                .into_iter()
                .map(|h| h.join().unwrap_or(f64::NAN))
                .sum()
        });
        if run > 0 {
            wall = wall.min(t.elapsed().as_secs_f64());
            cpu = cpu.min(total / threads as f64);
        }
    }
    (cpu, wall)
}

/// Measures every figure of `cfg` on `map`.
pub fn measure(map: Arc<EnvMap>, cfg: &ThroughputConfig) -> Result<Vec<Figure>> {
    let threads = cfg.threads.max(1);
    let batch = cfg.batch.max(1);
    let per_thread = cfg.n.div_ceil(threads).max(batch);
    let u = crate::uniform_points(per_thread, 1);
    let dirs = crate::uniform_dirs(per_thread, 2);
    let figure = |op: &'static str, method: String, (cpu, wall): (f64, f64)| Figure {
        op,
        method,
        mega_per_s_per_thread: per_thread as f64 / cpu / 1e6,
        mega_per_wall_s_per_thread: per_thread as f64 / wall / 1e6,
    };
    let inputs = Loaded::map(map.clone());
    let mut out = Vec::new();
    for &kind in &cfg.samplers {
        let s = build_sampler(kind, &inputs)?;
        let s: &dyn EnvSampler = s.as_ref();
        // Errors cannot happen with buffers of the right length; the first one is kept anyway.
        let failed = std::sync::Mutex::new(None);
        let sample = |_k: usize| {
            let mut d = vec![Vec3::ZERO; batch];
            let mut p = vec![0.0f32; batch];
            for c in u.chunks(batch) {
                let n = c.len();
                if let Err(e) = s.sample_into(c, &mut d[..n], &mut p[..n]) {
                    *failed.lock().expect("not poisoned") = Some(e);
                }
            }
            std::hint::black_box((&d, &p));
        };
        out.push(figure(
            "sample",
            kind.to_string(),
            best_of(threads, cfg.runs, &sample),
        ));
        let pdf = |_k: usize| {
            let mut p = vec![0.0f32; batch];
            for c in dirs.chunks(batch) {
                if let Err(e) = s.pdf_into(c, &mut p[..c.len()]) {
                    *failed.lock().expect("not poisoned") = Some(e);
                }
            }
            std::hint::black_box(&p);
        };
        out.push(figure(
            "pdf",
            kind.to_string(),
            best_of(threads, cfg.runs, &pdf),
        ));
        if let Some(e) = failed.into_inner().expect("not poisoned") {
            return Err(e);
        }
    }
    for &filter in &cfg.filters {
        let r = ImageRadiance::new(map.clone(), filter);
        let eval = |_k: usize| {
            let mut l = vec![Vec3::ZERO; batch];
            for c in dirs.chunks(batch) {
                // Batches below the parallel threshold: never fails with the right length.
                let _ = r.eval_into(c, &mut l[..c.len()]);
            }
            std::hint::black_box(&l);
        };
        let t = best_of(threads, cfg.runs, &eval);
        out.push(figure("radiance", filter.to_string(), t));
    }
    Ok(out)
}
