//! `nenv prepare MAP --res WxH --out DIR`: the training data for the Python trainer.
//!
//! Resamples the map (solid-angle box filter), rotates it so its brightest column sits at
//! `u = 1/2`, and writes `rgb.npy` (float32 `[H, W, 3]`), `weights.npy` (float64 `[H, W]`,
//! `Y * sin(theta)`) and `prepared.json` (see docs/FORMATS.md). Everything is computed before anything
//! is written; each file is written atomically and, if one fails, those already written are
//! removed.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use nenv_core::io::{sha256_file, write_bytes};
use nenv_core::npy::{write_npy_f32, write_npy_f64};
use nenv_core::prepare::{resample_area, rotate_brightest_to_centre};

use super::Resolution;

#[derive(clap::Args)]
pub struct Args {
    /// An environment map (.hdr or .exr).
    pub map: PathBuf,
    /// Output resolution, `WxH` (e.g. 256x128).
    #[arg(long)]
    pub res: Resolution,
    /// Output folder (created if missing).
    #[arg(long)]
    pub out: PathBuf,
    /// Replace NaN, infinite and negative values by 0 (with a warning) instead of failing.
    #[arg(long)]
    pub replace_invalid: bool,
}

pub fn run(args: Args) -> Result<()> {
    let loaded = super::load_map_for_cli(&args.map, args.replace_invalid)?;
    let sha = sha256_file(&args.map)?;
    let src = &loaded.map;
    let Resolution(w, h) = args.res;
    let resampled = resample_area(src, w, h).with_context(|| args.map.display().to_string())?;
    let (rotated, u_offset) = rotate_brightest_to_centre(&resampled);
    let rgb: Vec<f32> = rotated.pixels().iter().flatten().copied().collect();
    let weights = rotated.sampling_weights();
    let manifest = serde_json::json!({
        "format": "nenv-prepared",
        "format_version": 1,
        "source": args.map.display().to_string(),
        "source_sha256": sha,
        "source_width": src.width(),
        "source_height": src.height(),
        "width": w,
        "height": h,
        "u_offset": u_offset,
    });
    let manifest = serde_json::to_string_pretty(&manifest)? + "\n";

    let out = &args.out;
    let created = !out.exists();
    std::fs::create_dir_all(out).with_context(|| format!("{}: cannot create", out.display()))?;
    let mut written: Vec<PathBuf> = Vec::new();
    let result = (|| -> Result<()> {
        let p = out.join("rgb.npy");
        write_npy_f32(&p, &[h, w, 3], &rgb)?;
        written.push(p);
        let p = out.join("weights.npy");
        write_npy_f64(&p, &[h, w], &weights)?;
        written.push(p);
        // The manifest last: its presence says the folder is complete.
        write_bytes(&out.join("prepared.json"), manifest.as_bytes())?;
        Ok(())
    })();
    if let Err(e) = result {
        cleanup(out, &written, created);
        return Err(e);
    }
    println!(
        "prepared {} -> {} ({w}x{h}, u_offset {u_offset})",
        args.map.display(),
        out.display()
    );
    Ok(())
}

fn cleanup(out: &Path, written: &[PathBuf], created: bool) {
    for p in written {
        let _ = std::fs::remove_file(p);
    }
    if created {
        let _ = std::fs::remove_dir(out);
    }
}
