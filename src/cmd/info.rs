//! `nenv info MAP`: what a map holds (resolution, value range, energy, brightest direction,
//! invalid values), as text or, with `--json`, as one JSON object. `nenv info MODEL_DIR` describes
//! a trained model folder instead (see `model_info`).

use std::path::PathBuf;

use anyhow::Result;
use nenv_core::summary::MapSummary;

#[derive(clap::Args)]
pub struct Args {
    /// An environment map (.hdr or .exr), or a trained model folder.
    pub map: PathBuf,
    /// Replace NaN, infinite and negative values by 0 (with a warning) instead of failing.
    #[arg(long)]
    pub replace_invalid: bool,
    /// Print one JSON object instead of text.
    #[arg(long)]
    pub json: bool,
    /// For a model folder: the engine that runs its graphs (auto, ort, native).
    #[arg(long, value_enum, default_value_t = nenv_core::neural::Engine::Auto)]
    pub engine: nenv_core::neural::Engine,
}

pub fn run(args: Args) -> Result<()> {
    if args.map.is_dir() {
        return super::model_info::run(&args.map, args.json, args.engine);
    }
    let loaded = super::load_map_for_cli(&args.map, args.replace_invalid)?;
    let s = MapSummary::of(&loaded.map);
    let rep = &loaded.report;
    let b = &s.brightest;
    if args.json {
        let v = serde_json::json!({
            "map": args.map.display().to_string(),
            "width": s.width,
            "height": s.height,
            "min": s.min,
            "max": s.max,
            "mean": s.mean,
            "energy": s.energy,
            "weight_sum": s.weight_sum,
            "brightest": {
                "row": b.row, "col": b.col, "rgb": b.rgb, "luminance": b.luminance,
                "uv": [b.uv.x, b.uv.y], "dir": [b.dir.x, b.dir.y, b.dir.z],
            },
            "invalid": {
                "nan": rep.nan, "pos_inf": rep.pos_inf, "neg_inf": rep.neg_inf,
                "negative": rep.negative, "replaced": rep.replaced,
            },
        });
        crate::say!("{v}");
        return Ok(());
    }
    let rgb = |x: [f64; 3]| format!("R {:.6e}  G {:.6e}  B {:.6e}", x[0], x[1], x[2]);
    let f = |x: [f32; 3]| x.map(|v| v as f64);
    crate::say!("map:        {}", args.map.display());
    crate::say!("resolution: {} x {}", s.width, s.height);
    crate::say!("min:        {}", rgb(f(s.min)));
    crate::say!("max:        {}", rgb(f(s.max)));
    crate::say!("mean:       {}", rgb(s.mean));
    crate::say!(
        "energy:     {:.6e} (integral of luminance over the sphere)",
        s.energy
    );
    crate::say!(
        "brightest:  row {} col {}, luminance {:.6e}, uv ({:.6}, {:.6}), direction ({:.6}, {:.6}, {:.6})",
        b.row, b.col, b.luminance, b.uv.x, b.uv.y, b.dir.x, b.dir.y, b.dir.z
    );
    crate::say!(
        "invalid:    {} NaN, {} +Inf, {} -Inf, {} negative{}",
        rep.nan,
        rep.pos_inf,
        rep.neg_inf,
        rep.negative,
        if rep.replaced {
            " (replaced with 0)"
        } else {
            ""
        }
    );
    if s.weight_sum <= 0.0 {
        crate::say!(
            "note:       the map has no energy; samplers fall back to uniform sphere sampling"
        );
    }
    Ok(())
}
