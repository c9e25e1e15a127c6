//! Throughput of a method's three queries: millions per second on one thread, at the renderer's
//! tile batch (625).
//!
//! Each query runs on fixed inputs (uniform points for `sample`, uniform sphere directions for
//! `pdf` and radiance) inside a one-thread rayon pool, so that methods that split large batches
//! across threads are measured on one thread too. One warm-up call, then calls until
//! `min_time_s` has passed (at least 3); the best of three such rounds is kept, which filters
//! the noise of a shared machine a little. These are measurements for a report, not benchmarks
//! (those are in `nenv-bench`, with criterion).

use glam::{Vec2, Vec3};
use nenv_core::{EnvRadiance, EnvSampler, Result, UniformSphere};
use std::time::Instant;

/// The renderer's tile batch: 25 x 25 pixels, one sample each.
pub const TILE_BATCH: usize = 625;

/// Millions of calls' elements per second for `f`, which handles `batch` elements a call.
fn rate(mut f: impl FnMut() -> Result<()>, batch: usize, min_time_s: f64) -> Result<f64> {
    f()?;
    let mut best = 0.0f64;
    for _ in 0..3 {
        let start = Instant::now();
        let mut calls = 0u64;
        while calls < 3 || start.elapsed().as_secs_f64() < min_time_s / 3.0 {
            f()?;
            calls += 1;
        }
        let s = start.elapsed().as_secs_f64().max(1e-9);
        best = best.max(calls as f64 * batch as f64 / s * 1e-6);
    }
    Ok(best)
}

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
    UniformSphere
        .sample(&nenv_core::stats::uniform_points(n, 0xd1e5))
        .map(|s| s.dirs)
        .unwrap_or_default()
}

/// `(sample, pdf)` in M/s.
pub fn sampler_rates(sampler: &dyn EnvSampler, min_time_s: f64) -> Result<(f64, f64)> {
    let u = points(TILE_BATCH);
    let d = directions(TILE_BATCH);
    one_thread(|| {
        let s = rate(|| sampler.sample(&u).map(|_| ()), TILE_BATCH, min_time_s)?;
        let p = rate(|| sampler.pdf(&d).map(|_| ()), TILE_BATCH, min_time_s)?;
        Ok((s, p))
    })
}

/// Radiance evaluations in M/s.
pub fn radiance_rate(radiance: &dyn EnvRadiance, min_time_s: f64) -> Result<f64> {
    let d = directions(TILE_BATCH);
    one_thread(|| rate(|| radiance.eval(&d).map(|_| ()), TILE_BATCH, min_time_s))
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
}
