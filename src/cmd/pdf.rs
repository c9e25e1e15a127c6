//! `nenv pdf MAP --sampler pc|hier (--dirs FILE.npy | --res WxH) --out FILE`: the solid-angle
//! density of a sampler.
//!
//! - `--dirs FILE.npy`: float32/float64 `[N, 3]` (or `[N, k >= 3]`, e.g. the output of
//!   `nenv sample`, whose first three columns are used) world directions; writes float32 `[N]`
//!   `.npy`.
//! - `--res WxH`: the density at the pixel centres of a `W x H` equirect image; writes `.exr`
//!   (linear `pdf_omega` in all three channels), `.npy` (float32 `[H, W]`) or `.png`.
//! - PNG: a grey log scale relative to the largest density: `grey = 1 + log10(pdf / max) / D`,
//!   clamped to `[0, 1]`: white is the peak, black is `D` decades below it (and zero density).
//!   `D = --decades`, by default the span from the peak down to the 1st percentile of the positive
//!   densities (at least 1), so that 99% of the picture shows structure whatever the dynamic range
//!   (a sun at 1e5 times the sky included). The grey level is what the 8-bit sRGB file stores.

use super::sampler::SamplerArgs;
use super::Resolution;
use crate::output::Plan;
use anyhow::{bail, Result};
use clap::Args;
use glam::Vec3;
use nenv_core::equirect::{dir_from_uv, pixel_centre_uv};
use nenv_core::io::{stage_exr_with, stage_png};
use nenv_core::npy::{npy_f32_file_len, read_npy_f32, stage_npy_f32};
use std::path::{Path, PathBuf};

#[derive(Args, Debug)]
#[command(group(clap::ArgGroup::new("at").required(true).args(["dirs", "res"])))]
pub struct PdfArgs {
    /// Environment map (.hdr or .exr).
    pub map: PathBuf,
    #[command(flatten)]
    pub sampler: SamplerArgs,
    /// Directions to evaluate: .npy float [N, 3] (extra columns are ignored).
    #[arg(long)]
    pub dirs: Option<PathBuf>,
    /// Evaluate at the pixel centres of a WxH equirect picture, 1x1..8192x8192 (e.g. 512x256).
    #[arg(long)]
    pub res: Option<Resolution>,
    /// Output: .npy; with --res also .exr (linear) or .png (log scale, see --decades).
    #[arg(long)]
    pub out: PathBuf,
    /// PNG only: decades of density below the peak that the grey scale spans, in (0, 100]
    /// (default: down to the 1st percentile of the positive densities).
    #[arg(long)]
    pub decades: Option<f32>,
    /// Replace the output file if it exists.
    #[arg(long)]
    pub force: bool,
}

/// Batch size of the calls to the sampler.
const BATCH: usize = 1 << 16;

/// The largest `--decades`: more than the whole range of positive float32 values (83 decades).
const MAX_DECADES: f32 = 100.0;

#[derive(Clone, Copy, PartialEq)]
enum OutKind {
    Npy,
    Exr,
    Png,
}

fn out_kind(path: &Path) -> Result<OutKind> {
    match path
        .extension()
        .and_then(|e| e.to_str())
        .map(str::to_ascii_lowercase)
        .as_deref()
    {
        Some("npy") => Ok(OutKind::Npy),
        Some("exr") => Ok(OutKind::Exr),
        Some("png") => Ok(OutKind::Png),
        _ => bail!(
            "{}: the output must end in .npy, .exr or .png",
            path.display()
        ),
    }
}

/// Where the densities are evaluated.
enum At {
    Dirs(Vec<Vec3>),
    Picture(usize, usize),
}

pub fn run(args: &PdfArgs) -> Result<()> {
    let kind = out_kind(&args.out)?;
    if let Some(d) = args.decades {
        if !(d.is_finite() && d > 0.0 && d <= MAX_DECADES) {
            bail!("--decades must be a number in (0, {MAX_DECADES}], got {d}");
        }
    }
    let at = match (&args.dirs, &args.res) {
        (Some(_), _) if kind != OutKind::Npy => bail!(
            "{}: densities at --dirs are written as .npy only",
            args.out.display()
        ),
        (Some(_), _) => At::Dirs(Vec::new()),
        (None, Some(Resolution(w, h))) => At::Picture(*w, *h),
        (None, None) => bail!("give --dirs FILE.npy or --res WxH"),
    };
    let mut plan = Plan::new(args.force);
    plan.input(&args.map);
    if let Some(p) = &args.dirs {
        plan.input(p);
    }
    if let Some(m) = &args.sampler.model {
        plan.input(m);
    }
    let out = plan.file(&args.out)?;
    // Read the inputs before the (slower) sampler build, so that bad input fails fast.
    let at = match (at, &args.dirs) {
        (At::Dirs(_), Some(path)) => At::Dirs(read_dirs(path)?),
        (at, _) => at,
    };
    let count = match &at {
        At::Dirs(d) => d.len(),
        At::Picture(w, h) => w * h,
    };
    if kind == OutKind::Npy {
        plan.need_bytes(&out, npy_f32_file_len(&[count]).unwrap_or(u64::MAX))?;
    }
    let sampler = args.sampler.build(&args.map)?;
    let mut pdf = Vec::with_capacity(count);
    match &at {
        At::Dirs(dirs) => {
            for chunk in dirs.chunks(BATCH) {
                pdf.extend(sampler.pdf(chunk)?);
            }
        }
        At::Picture(w, h) => {
            let (w, h) = (*w, *h);
            let mut chunk = Vec::with_capacity(BATCH);
            for start in (0..count).step_by(BATCH) {
                chunk.clear();
                chunk.extend((start..count.min(start + BATCH)).map(|i| {
                    let (r, c) = (i / w, i % w);
                    dir_from_uv(pixel_centre_uv(r, c, w, h))
                }));
                pdf.extend(sampler.pdf(&chunk)?);
            }
        }
    }
    let staged = match (kind, &at) {
        (OutKind::Npy, At::Dirs(_)) => stage_npy_f32(&out, &[pdf.len()], &pdf)?,
        (OutKind::Npy, At::Picture(w, h)) => stage_npy_f32(&out, &[*h, *w], &pdf)?,
        (OutKind::Exr, At::Picture(w, h)) => {
            let w = *w;
            stage_exr_with(&out, w, *h, |x, y| [pdf[y * w + x]; 3])?
        }
        (OutKind::Png, At::Picture(w, h)) => {
            let decades = args.decades.unwrap_or_else(|| auto_decades(&pdf));
            let rgb: Vec<[f32; 3]> = log_grey(&pdf, decades)
                .into_iter()
                .map(|g| [srgb_decode(g); 3])
                .collect();
            stage_png(&out, *w, *h, &rgb, 0.0)?
        }
        _ => unreachable!("checked above"),
    };
    plan.commit(vec![staged])?;
    crate::note!(
        "wrote {} densities of {} ({}) to {}",
        pdf.len(),
        args.map.display(),
        sampler.name(),
        out.display()
    );
    Ok(())
}

/// Directions from a `.npy` of shape `[N, k]`, `k >= 3`. Rows that are not finite or have no
/// length get a warning (their density is 0).
fn read_dirs(path: &Path) -> Result<Vec<Vec3>> {
    let (shape, data) = read_npy_f32(path)?;
    let k = match shape.as_slice() {
        [_, k] if *k >= 3 => *k,
        _ => bail!(
            "{}: expected directions of shape [N, 3] (or [N, k >= 3]), found {shape:?}",
            path.display()
        ),
    };
    let dirs: Vec<Vec3> = data
        .chunks_exact(k)
        .map(|r| Vec3::new(r[0], r[1], r[2]))
        .collect();
    let bad: Vec<usize> = dirs
        .iter()
        .enumerate()
        // What the samplers cannot place (`equirect::fast::locate`): a direction need not be
        // unit length, so (1e-40, 0, 0) is +X (its squared length underflows in float32).
        .filter(|(_, d)| !d.is_finite() || **d == Vec3::ZERO)
        .map(|(i, _)| i)
        .collect();
    if let Some(first) = bad.first() {
        crate::warn!(
            "{}: {} of {} directions are NaN, infinite or zero (first at row {first}); their density is 0",
            path.display(),
            bad.len(),
            dirs.len()
        );
    }
    Ok(dirs)
}

/// Decades from the largest density down to the 1st percentile of the positive ones, at least 1.
pub fn auto_decades(pdf: &[f32]) -> f32 {
    let mut pos: Vec<f32> = pdf
        .iter()
        .copied()
        .filter(|p| p.is_finite() && *p > 0.0)
        .collect();
    if pos.is_empty() {
        return 1.0;
    }
    pos.sort_by(f32::total_cmp);
    let low = pos[pos.len() / 100];
    let high = pos[pos.len() - 1];
    ((high as f64 / low as f64).log10() as f32).max(1.0)
}

/// Grey levels in `[0, 1]` of densities on a log scale spanning `decades` below the largest.
pub fn log_grey(pdf: &[f32], decades: f32) -> Vec<f32> {
    let max = pdf
        .iter()
        .copied()
        .filter(|p| p.is_finite())
        .fold(0.0f32, f32::max);
    pdf.iter()
        .map(|&p| {
            if max > 0.0 && p > 0.0 && p.is_finite() {
                (1.0 + (p as f64 / max as f64).log10() as f32 / decades).clamp(0.0, 1.0)
            } else {
                0.0
            }
        })
        .collect()
}

/// Linear value whose sRGB encoding is `g` (so the PNG stores exactly the grey level `g`).
fn srgb_decode(g: f32) -> f32 {
    if g <= 0.040_45 {
        g / 12.92
    } else {
        ((g + 0.055) / 1.055).powf(2.4)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn grey_scale_spans_the_peak_to_the_first_percentile() {
        let mut pdf = vec![1e-3f32; 200];
        pdf.push(1.0);
        pdf.push(0.0);
        let d = auto_decades(&pdf);
        assert!((d - 3.0).abs() < 1e-4, "{d}");
        let g = log_grey(&pdf, d);
        assert_eq!(g[200], 1.0);
        assert_eq!(g[201], 0.0);
        assert!(g[0].abs() < 1e-4);
        assert_eq!(auto_decades(&[0.0, f32::NAN]), 1.0);
        assert!((srgb_decode(0.5) - 0.214_041_14).abs() < 1e-6);
    }
}
