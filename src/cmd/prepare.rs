//! `nenv prepare MAP --res WxH --out DIR`: the training data for the Python trainer.
//!
//! Resamples the map (solid-angle box filter), rotates it so its brightest column sits at
//! `u = 1/2`, and writes `rgb.npy` (float32 `[H, W, 3]`), `weights.npy` (float64 `[H, W]`,
//! `Y * sin(theta)`) and `prepared.json` (see docs/FORMATS.md). The folder is checked before the
//! work; the three files are written together or not at all (see `src/output.rs`).

use std::path::PathBuf;

use anyhow::{Context, Result};
use nenv_core::io::{sha256_file, stage_bytes};
use nenv_core::npy::{stage_npy_f32, stage_npy_f64};
use nenv_core::prepare::{resample_area, rotate_brightest_to_centre};

use super::Resolution;
use crate::output::Plan;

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
    /// Replace the files of an earlier `prepare` in the output folder.
    #[arg(long)]
    pub force: bool,
}

pub fn run(args: Args) -> Result<()> {
    run_loaded(args, None)
}

/// [`run`], with the map already loaded when `loaded` is given (`nenv train` loads it first for
/// its size, and the map is then decoded, and its warnings printed, once).
pub fn run_loaded(args: Args, loaded: Option<nenv_core::io::LoadedMap>) -> Result<()> {
    let out = &args.out;
    let mut plan = Plan::new(args.force);
    plan.input(&args.map);
    plan.folder(out)?;
    let [rgb_path, weights_path, manifest_path] =
        ["rgb.npy", "weights.npy", "prepared.json"].map(|f| out.join(f));
    for p in [&rgb_path, &weights_path, &manifest_path] {
        plan.file(p)?;
    }
    let loaded = match loaded {
        Some(l) => l,
        None => super::load_map_for_cli(&args.map, args.replace_invalid)?,
    };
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

    // The manifest last in the set: its presence says the folder is complete.
    let staged = vec![
        stage_npy_f32(&rgb_path, &[h, w, 3], &rgb)?,
        stage_npy_f64(&weights_path, &[h, w], &weights)?,
        stage_bytes(&manifest_path, manifest.as_bytes())?,
    ];
    plan.commit(staged)?;
    crate::output::report_written(&format!("prepared data in {}", out.display()), || {
        crate::say!(
            "prepared {} -> {} ({w}x{h}, u_offset {u_offset})",
            args.map.display(),
            out.display()
        );
        Ok(())
    })
}
