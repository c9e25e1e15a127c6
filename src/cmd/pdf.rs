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

use super::sampler::{parse_resolution, SamplerArgs};
use anyhow::{bail, Result};
use clap::Args;
use glam::Vec3;
use nenv_core::equirect::{dir_from_uv, pixel_centre_uv};
use nenv_core::io::{write_exr, write_png};
use nenv_core::npy::{read_npy_f32, write_npy_f32};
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
    /// Evaluate at the pixel centres of a WxH equirect picture (e.g. 512x256).
    #[arg(long)]
    pub res: Option<String>,
    /// Output: .npy; with --res also .exr (linear) or .png (log scale, see --decades).
    #[arg(long)]
    pub out: PathBuf,
    /// PNG only: decades of density below the peak that the grey scale spans (default: down to
    /// the 1st percentile of the positive densities).
    #[arg(long)]
    pub decades: Option<f32>,
}

/// Batch size of the calls to the sampler.
const BATCH: usize = 1 << 16;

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

pub fn run(args: &PdfArgs) -> Result<()> {
    let kind = out_kind(&args.out)?;
    if let Some(d) = args.decades {
        if !(d.is_finite() && d > 0.0) {
            bail!("--decades must be a positive number");
        }
    }
    // Read the inputs before the (slower) sampler build, so that bad input fails fast.
    let (dirs, image) = match (&args.dirs, &args.res) {
        (Some(path), _) => {
            if kind != OutKind::Npy {
                bail!(
                    "{}: densities at --dirs are written as .npy only",
                    args.out.display()
                );
            }
            (read_dirs(path)?, None)
        }
        (None, Some(res)) => {
            let (w, h) = parse_resolution(res)?;
            let dirs = (0..h)
                .flat_map(|r| (0..w).map(move |c| dir_from_uv(pixel_centre_uv(r, c, w, h))))
                .collect();
            (dirs, Some((w, h)))
        }
        (None, None) => bail!("give --dirs FILE.npy or --res WxH"),
    };
    let sampler = args.sampler.build(&args.map)?;
    let mut pdf = Vec::with_capacity(dirs.len());
    for chunk in dirs.chunks(BATCH) {
        pdf.extend(sampler.pdf(chunk)?);
    }
    match (kind, image) {
        (OutKind::Npy, None) => write_npy_f32(&args.out, &[pdf.len()], &pdf)?,
        (OutKind::Npy, Some((w, h))) => write_npy_f32(&args.out, &[h, w], &pdf)?,
        (OutKind::Exr, Some((w, h))) => {
            let rgb: Vec<[f32; 3]> = pdf.iter().map(|&p| [p; 3]).collect();
            write_exr(&args.out, w, h, &rgb)?;
        }
        (OutKind::Png, Some((w, h))) => {
            let decades = args.decades.unwrap_or_else(|| auto_decades(&pdf));
            let rgb: Vec<[f32; 3]> = log_grey(&pdf, decades)
                .into_iter()
                .map(|g| [srgb_decode(g); 3])
                .collect();
            write_png(&args.out, w, h, &rgb, 0.0)?;
        }
        _ => unreachable!("checked above"),
    }
    eprintln!(
        "wrote {} densities of {} ({}) to {}",
        pdf.len(),
        args.map.display(),
        sampler.name(),
        args.out.display()
    );
    Ok(())
}

/// Directions from a `.npy` of shape `[N, k]`, `k >= 3`.
fn read_dirs(path: &Path) -> Result<Vec<Vec3>> {
    let (shape, data) = read_npy_f32(path)?;
    let k = match shape.as_slice() {
        [_, k] if *k >= 3 => *k,
        _ => bail!(
            "{}: expected directions of shape [N, 3] (or [N, k >= 3]), found {shape:?}",
            path.display()
        ),
    };
    Ok(data
        .chunks_exact(k)
        .map(|r| Vec3::new(r[0], r[1], r[2]))
        .collect())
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
