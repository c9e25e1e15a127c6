//! Benchmarks and studies for nenv (see `benches/` and `src/bin/`).
//!
//! Shared helpers: the shipped maps and the inputs every benchmark uses. The throughput that
//! `nenv bench` prints is measured by `nenv_eval::speed` with the meter of `nenv_core::timing`.

#![deny(unsafe_op_in_unsafe_fn)]

use glam::{Vec2, Vec3};
use nenv_core::io::{load_map, LoadOptions};
use nenv_core::{EnvMap, EnvSampler, Result, UniformSphere};
use rand::{Rng, SeedableRng};
use std::path::PathBuf;

/// The 1k map the benchmarks use (shipped in `assets/`).
pub const BENCH_MAP: &str = "noon_grass_1k.hdr";

/// Path of a shipped map.
pub fn asset_map(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../../assets/envmaps")
        .join(name)
}

/// Loads a shipped map (strict validation).
pub fn load_asset_map(name: &str) -> Result<EnvMap> {
    Ok(load_map(&asset_map(name), &LoadOptions::default())?.map)
}

/// `n` uniform points of the unit square from a seeded PCG-64 generator.
pub fn uniform_points(n: usize, seed: u64) -> Vec<Vec2> {
    let mut rng = rand_pcg::Pcg64::seed_from_u64(seed);
    (0..n)
        .map(|_| Vec2::new(rng.random::<f32>(), rng.random::<f32>()))
        .collect()
}

/// `n` directions uniform on the sphere (what a renderer asks the density of after BSDF
/// sampling, for multiple importance sampling).
pub fn uniform_dirs(n: usize, seed: u64) -> Vec<Vec3> {
    UniformSphere
        .sample(&uniform_points(n, seed))
        .map(|s| s.dirs)
        .unwrap_or_default()
}
