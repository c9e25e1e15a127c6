//! `nenv sample MAP --sampler pc|hier --n N --seed S --out FILE.npy`: draws `N` directions.
//!
//! Writes float32 `[N, 4]` rows `(x, y, z, pdf_omega)`: world directions (+Y up) and their
//! solid-angle densities, for uniform points of the unit square from a PCG-64 generator seeded
//! with `S` (the same seed gives the same file). The rows are streamed to the file batch by batch,
//! so memory stays bounded whatever `N`; the free space is checked before sampling starts.

use super::sampler::SamplerArgs;
use crate::output::Plan;
use anyhow::{bail, Result};
use clap::Args;
use glam::Vec2;
use nenv_core::npy::{npy_f32_file_len, stage_npy_f32_stream};
use rand::{Rng, SeedableRng};
use std::path::PathBuf;

/// The largest `--n`: 2^31 samples, a 32 GiB file.
pub const MAX_N: u64 = 1 << 31;

#[derive(Args, Debug)]
pub struct SampleArgs {
    /// Environment map (.hdr or .exr).
    pub map: PathBuf,
    #[command(flatten)]
    pub sampler: SamplerArgs,
    /// Number of samples, 1..=2147483648 (2^31; 16 bytes each in the file).
    #[arg(long, value_parser = clap::value_parser!(u64).range(1..=MAX_N))]
    pub n: u64,
    /// Seed of the uniform random points.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Output file (.npy, float32 [N, 4]: x, y, z, pdf_omega).
    #[arg(long)]
    pub out: PathBuf,
    /// Replace the output file if it exists.
    #[arg(long)]
    pub force: bool,
}

/// Batch size of the calls to the sampler.
const BATCH: usize = 1 << 16;

pub fn run(args: &SampleArgs) -> Result<()> {
    if !has_extension(&args.out, "npy") {
        bail!("{}: the output must be a .npy file", args.out.display());
    }
    let n = usize::try_from(args.n)?;
    let mut plan = Plan::new(args.force);
    plan.input(&args.map);
    if let Some(m) = &args.sampler.model {
        plan.input(m);
    }
    let out = plan.file(&args.out)?;
    let bytes = npy_f32_file_len(&[n, 4]).unwrap_or(u64::MAX);
    plan.need_bytes(&out, bytes)?;

    let sampler = args.sampler.build(&args.map)?;
    let mut rng = rand_pcg::Pcg64::seed_from_u64(args.seed);
    let progress = super::progress_bar(args.n, "samples");
    let staged = stage_npy_f32_stream(&out, &[n, 4], |w| {
        let mut u = Vec::with_capacity(BATCH.min(n));
        let mut rows = Vec::with_capacity(4 * BATCH.min(n));
        let mut left = n;
        while left > 0 {
            let m = left.min(BATCH);
            u.clear();
            u.extend((0..m).map(|_| Vec2::new(rng.random::<f32>(), rng.random::<f32>())));
            let s = sampler.sample(&u)?;
            rows.clear();
            for (d, p) in s.dirs.iter().zip(&s.pdf) {
                rows.extend_from_slice(&[d.x, d.y, d.z, *p]);
            }
            w.write(&rows)?;
            left -= m;
            progress.inc(m as u64);
        }
        Ok(())
    })?;
    plan.commit(vec![staged])?;
    progress.finish_and_clear();
    crate::note!(
        "wrote {n} samples of {} ({}) to {}",
        args.map.display(),
        sampler.name(),
        out.display()
    );
    Ok(())
}

/// Whether the file name ends in `.EXT` (any case).
pub fn has_extension(path: &std::path::Path, ext: &str) -> bool {
    path.extension()
        .and_then(|e| e.to_str())
        .is_some_and(|e| e.eq_ignore_ascii_case(ext))
}
