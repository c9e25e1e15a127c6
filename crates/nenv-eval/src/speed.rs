//! Throughput of a method's three queries, in million elements per second on each thread, by the
//! one meter of [`nenv_core::timing`] (thread CPU time, best of [`Meter::ROUNDS`] rounds; see
//! its rule): the rates of `nenv eval` ([`sampler_rates`], [`radiance_rate`]) and the table of
//! `nenv bench` ([`tabular_figures`]).
//!
//! Each query runs on fixed inputs (uniform points for `sample`, uniform sphere directions for
//! `pdf` and radiance) into buffers allocated once, as a renderer does. These are measurements
//! for a report, not benchmarks (those are in `nenv-bench`, with criterion).

use glam::{Vec2, Vec3};
use nenv_core::lookup::{Filter, ImageRadiance};
use nenv_core::timing::Meter;
use nenv_core::{
    build_sampler, EnvMap, EnvRadiance, EnvSampler, Loaded, Result, SamplerKind, UniformSphere,
};
use std::sync::Arc;

/// The renderer's tile batch: 25 x 25 pixels, one sample each.
pub const TILE_BATCH: usize = 625;

/// How `nenv eval` measures its rates (`min_time_s` split over the meter's rounds), in words:
/// what its report says beside the rates.
pub const EVAL_RULE: &str = "million elements per second of thread CPU time, one thread, batch \
    625; best of 5 rounds, each at least a fifth of `--speed-time-s` (0.3 s by default) after a \
    warm-up call";

fn one_thread<T: Send>(f: impl FnOnce() -> T + Send) -> T {
    match rayon::ThreadPoolBuilder::new().num_threads(1).build() {
        Ok(pool) => pool.install(f),
        Err(_) => f(),
    }
}

fn points(n: usize) -> Vec<Vec2> {
    nenv_core::stats::uniform_points(n, 0x5eed)
}

fn directions(n: usize) -> Vec<Vec3> {
    directions_seeded(n, 0xd1e5)
}

/// M/s of `call` on one thread (inside a one-thread rayon pool, so that methods that split large
/// batches across threads are measured on one thread too), `batch` elements a call.
fn rate(meter: &Meter, batch: usize, call: &(dyn Fn() -> Result<()> + Sync)) -> Result<f64> {
    one_thread(|| meter.measure(1, batch, &|_| call())).map(|r| r.per_cpu_s * 1e-6)
}

/// `(sample, pdf)` in M/s at the tile batch, over `min_time_s` seconds of thread CPU time for
/// each (see [`EVAL_RULE`]). A product sampler is timed as a renderer uses it: `sample` is one
/// shading point (its frame for a new normal, then one sample), `pdf` one escaped ray's density
/// from its proxy and normalization.
pub fn sampler_rates(sampler: &dyn EnvSampler, min_time_s: f64) -> Result<(f64, f64)> {
    if let Some(p) = nenv_core::product::as_product(sampler) {
        return product_rates(p, min_time_s);
    }
    let meter = Meter::with_total_s(min_time_s);
    let u = points(TILE_BATCH);
    let d = directions(TILE_BATCH);
    let buffers = std::sync::Mutex::new((vec![Vec3::ZERO; TILE_BATCH], vec![0.0f32; TILE_BATCH]));
    // One thread: the lock is never contended.
    let s = rate(&meter, TILE_BATCH, &|| {
        let (dirs, pdf) = &mut *buffers.lock().expect("not poisoned");
        sampler.sample_into(&u, dirs, pdf)
    })?;
    let p = rate(&meter, TILE_BATCH, &|| {
        let (_, pdf) = &mut *buffers.lock().expect("not poisoned");
        sampler.pdf_into(&d, pdf)
    })?;
    Ok((s, p))
}

/// [`sampler_rates`] of a product sampler: cosine proxies of uniform normals (each direction of
/// the batch is a shading point's normal).
fn product_rates(
    sampler: &nenv_core::product::ProductSampler,
    min_time_s: f64,
) -> Result<(f64, f64)> {
    use nenv_core::product::Proxy;
    let meter = Meter::with_total_s(min_time_s);
    let u = points(TILE_BATCH);
    let d = directions(TILE_BATCH);
    let proxies: Vec<Proxy> = d.iter().map(|&n| Proxy::Cosine { normal: n }).collect();
    let state = std::sync::Mutex::new((
        sampler.new_frame(),
        vec![Vec3::ZERO; TILE_BATCH],
        vec![0.0f32; TILE_BATCH],
    ));
    let s = rate(&meter, TILE_BATCH, &|| {
        let (frame, dirs, norms) = &mut *state.lock().expect("not poisoned");
        let mut pdf = [0.0f32; TILE_BATCH];
        sampler.sample_batch(frame, &proxies, &u, dirs, &mut pdf, norms)
    })?;
    let (dirs, norms) = {
        let g = state.lock().expect("not poisoned");
        (g.1.clone(), g.2.clone())
    };
    let out = std::sync::Mutex::new(vec![0.0f32; TILE_BATCH]);
    let p = rate(&meter, TILE_BATCH, &|| {
        let out = &mut *out.lock().expect("not poisoned");
        sampler.pdf_batch(&proxies, &norms, &dirs, out)
    })?;
    Ok((s, p))
}

/// Radiance evaluations in M/s at the tile batch (see [`sampler_rates`]).
pub fn radiance_rate(radiance: &dyn EnvRadiance, min_time_s: f64) -> Result<f64> {
    let meter = Meter::with_total_s(min_time_s);
    let d = directions(TILE_BATCH);
    let buffer = std::sync::Mutex::new(vec![Vec3::ZERO; TILE_BATCH]);
    rate(&meter, TILE_BATCH, &|| {
        radiance.eval_into(&d, &mut buffer.lock().expect("not poisoned"))
    })
}

/// What [`tabular_figures`] measures.
#[derive(Clone, Debug)]
pub struct FiguresConfig {
    /// Samplers whose `sample` and `pdf` are timed.
    pub samplers: Vec<SamplerKind>,
    /// Filters whose radiance lookup is timed.
    pub filters: Vec<Filter>,
    /// Threads working at once.
    pub threads: usize,
    /// Elements per call.
    pub batch: usize,
    /// Elements per pass, over all threads (each thread works through its share, in calls of
    /// `batch`, once per call of the meter).
    pub n: usize,
    /// The meter (the rule every figure follows).
    pub meter: Meter,
}

impl Default for FiguresConfig {
    fn default() -> Self {
        FiguresConfig {
            samplers: SamplerKind::TABULAR.to_vec(),
            filters: vec![Filter::Bilinear, Filter::Nearest],
            threads: 1,
            batch: TILE_BATCH,
            n: 1_000_000,
            meter: Meter::default(),
        }
    }
}

/// One measured figure of [`tabular_figures`]: million elements per second per thread.
#[derive(Clone, Debug, PartialEq)]
pub struct Figure {
    /// `sample`, `pdf` or `radiance`.
    pub op: &'static str,
    /// The sampler or filter.
    pub method: String,
    /// Per second of each thread's CPU time (the best round).
    pub mega_per_s_per_thread: f64,
    /// Per second of wall-clock time, divided by the number of threads (the best round).
    pub mega_per_wall_s_per_thread: f64,
}

/// `nenv bench`'s figures on `map`: `sample` and `pdf` of each sampler of `cfg`, and the radiance
/// lookup with each filter, `cfg.threads` threads at once, each working through its share of
/// `cfg.n` elements in calls of `cfg.batch` into buffers allocated once.
pub fn tabular_figures(map: Arc<EnvMap>, cfg: &FiguresConfig) -> Result<Vec<Figure>> {
    let threads = cfg.threads.max(1);
    let batch = cfg.batch.max(1);
    let per_thread = cfg.n.div_ceil(threads).max(batch);
    let u = nenv_core::stats::uniform_points(per_thread, 1);
    let dirs = directions_seeded(per_thread, 2);
    let measure = |op: &'static str, method: String, pass: &(dyn Fn() -> Result<()> + Sync)| {
        cfg.meter
            .measure(threads, per_thread, &|_| pass())
            .map(|r| Figure {
                op,
                method,
                mega_per_s_per_thread: r.per_cpu_s * 1e-6,
                mega_per_wall_s_per_thread: r.per_wall_s * 1e-6,
            })
    };
    let inputs = Loaded::map(map.clone());
    let mut out = Vec::new();
    for &kind in &cfg.samplers {
        let s = build_sampler(kind, &inputs)?;
        let s: &dyn EnvSampler = s.as_ref();
        let sample = || {
            let mut d = vec![Vec3::ZERO; batch];
            let mut p = vec![0.0f32; batch];
            for c in u.chunks(batch) {
                let n = c.len();
                s.sample_into(c, &mut d[..n], &mut p[..n])?;
            }
            std::hint::black_box((&d, &p));
            Ok(())
        };
        out.push(measure("sample", kind.to_string(), &sample)?);
        let pdf = || {
            let mut p = vec![0.0f32; batch];
            for c in dirs.chunks(batch) {
                s.pdf_into(c, &mut p[..c.len()])?;
            }
            std::hint::black_box(&p);
            Ok(())
        };
        out.push(measure("pdf", kind.to_string(), &pdf)?);
    }
    for &filter in &cfg.filters {
        let r = ImageRadiance::new(map.clone(), filter);
        let eval = || {
            let mut l = vec![Vec3::ZERO; batch];
            for c in dirs.chunks(batch) {
                r.eval_into(c, &mut l[..c.len()])?;
            }
            std::hint::black_box(&l);
            Ok(())
        };
        out.push(measure("radiance", filter.to_string(), &eval)?);
    }
    Ok(out)
}

/// `n` directions uniform on the sphere from the generator seeded with `seed`.
fn directions_seeded(n: usize, seed: u64) -> Vec<Vec3> {
    UniformSphere
        .sample(&nenv_core::stats::uniform_points(n, seed))
        .map(|s| s.dirs)
        .unwrap_or_default()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rates_are_positive_and_errors_propagate() {
        let (s, p) = sampler_rates(&UniformSphere, 0.01).unwrap();
        assert!(s > 0.0 && p > 0.0 && s.is_finite());
        let r = radiance_rate(&nenv_core::ConstantRadiance(Vec3::ONE), 0.01).unwrap();
        assert!(r > 0.0);
        struct Broken;
        impl EnvRadiance for Broken {
            fn eval_into(&self, _: &[Vec3], _: &mut [Vec3]) -> Result<()> {
                Err(nenv_core::NenvError::Model("broken".into()))
            }
        }
        assert!(radiance_rate(&Broken, 0.01).is_err());
    }

    #[test]
    fn eval_rule_says_the_meter_rule() {
        assert!(EVAL_RULE.contains("thread CPU time"));
        assert!(EVAL_RULE.contains(&format!("best of {} rounds", Meter::ROUNDS)));
        assert!(EVAL_RULE.contains(&format!("batch {TILE_BATCH}")));
    }

    #[test]
    fn figures_of_every_sampler_and_filter() {
        let map = EnvMap::from_fn(8, 4, |r, c| [1.0 + r as f32, 2.0, 1.0 + c as f32]).unwrap();
        let map = Arc::new(map);
        let cfg = FiguresConfig {
            threads: 2,
            batch: 7,
            n: 100,
            meter: Meter { min_round_s: 0.0 },
            ..FiguresConfig::default()
        };
        let f = tabular_figures(map, &cfg).unwrap();
        assert_eq!(f.len(), 2 * SamplerKind::TABULAR.len() + 2);
        for x in &f {
            assert!(x.mega_per_s_per_thread.is_finite() && x.mega_per_s_per_thread > 0.0);
            assert!(x.mega_per_wall_s_per_thread.is_finite() && x.mega_per_wall_s_per_thread > 0.0);
        }
        assert_eq!((f[0].op, f[1].op), ("sample", "pdf"));
        assert_eq!(f.last().map(|x| x.op), Some("radiance"));
    }
}
