//! `nenv sample MAP --sampler pc|hier --n N --seed S --out FILE.npy`: draws `N` directions.
//!
//! Writes float32 `[N, 4]` rows `(x, y, z, pdf_omega)`: world directions (+Y up) and their
//! solid-angle densities, for uniform points of the unit square from a PCG-64 generator seeded
//! with `S` (the same seed gives the same file).

use super::sampler::SamplerArgs;
use anyhow::Result;
use clap::Args;
use glam::Vec2;
use nenv_core::npy::write_npy_f32;
use rand::{Rng, SeedableRng};
use std::path::PathBuf;

#[derive(Args, Debug)]
pub struct SampleArgs {
    /// Environment map (.hdr or .exr).
    pub map: PathBuf,
    #[command(flatten)]
    pub sampler: SamplerArgs,
    /// Number of samples.
    #[arg(long, value_parser = clap::value_parser!(u64).range(1..=(1u64 << 31)))]
    pub n: u64,
    /// Seed of the uniform random points.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Output file (.npy, float32 [N, 4]: x, y, z, pdf_omega).
    #[arg(long)]
    pub out: PathBuf,
}

/// Batch size of the calls to the sampler.
const BATCH: usize = 1 << 16;

pub fn run(args: &SampleArgs) -> Result<()> {
    if args.out.extension().and_then(|e| e.to_str()) != Some("npy") {
        anyhow::bail!("{}: the output must be a .npy file", args.out.display());
    }
    let sampler = args.sampler.build(&args.map)?;
    let n = args.n as usize;
    let mut rng = rand_pcg::Pcg64::seed_from_u64(args.seed);
    let mut rows = Vec::with_capacity(n * 4);
    let mut u = Vec::with_capacity(BATCH.min(n));
    let mut left = n;
    while left > 0 {
        let m = left.min(BATCH);
        u.clear();
        u.extend((0..m).map(|_| Vec2::new(rng.random::<f32>(), rng.random::<f32>())));
        let s = sampler.sample(&u)?;
        for (d, p) in s.dirs.iter().zip(&s.pdf) {
            rows.extend_from_slice(&[d.x, d.y, d.z, *p]);
        }
        left -= m;
    }
    write_npy_f32(&args.out, &[n, 4], &rows)?;
    eprintln!(
        "wrote {n} samples of {} ({}) to {}",
        args.map.display(),
        sampler.name(),
        args.out.display()
    );
    Ok(())
}
