//! `nenv eval MAP... --out DIR`: measures every method on every map and writes the report.

use anyhow::{Context, Result};
use clap::Args;
use nenv_eval::render::RenderPlan;
use nenv_eval::{EvalConfig, MethodSpec};
use std::path::PathBuf;

#[derive(Args)]
pub struct EvalArgs {
    /// Environment maps (.hdr, .exr). A map that fails to load is reported, the others still run.
    #[arg(required = true)]
    maps: Vec<PathBuf>,
    /// Output folder: report.json, report.md, index.html, plots/.
    #[arg(long, short)]
    out: PathBuf,
    /// Scene to render each map in (its environment.map is replaced by the map); without it, no
    /// render errors are measured.
    #[arg(long)]
    scene: Option<PathBuf>,
    /// Comma-separated methods, `SAMPLER[/RADIANCE]` with sizes for the baselines (`sh:32`,
    /// `sg:512`); e.g. `pc,hier,neural,neural/image,pc/neural,sh:8,sg:32`
    /// [default: pc, hier and every exact sampler; neural, neural/image, pc/neural when a model
    /// is found; sh:8, sh:16, sh:32; sg:32, sg:128, sg:512].
    #[arg(long, value_name = "LIST")]
    methods: Option<String>,
    /// A trained model folder (repeatable), evaluated on every map (with a warning for a map it
    /// was not trained on).
    #[arg(long = "model", value_name = "DIR")]
    models: Vec<PathBuf>,
    /// Folder searched for models trained on each map (by SHA-256) [default: assets/models when
    /// it exists].
    #[arg(long, value_name = "DIR")]
    model_search: Option<PathBuf>,
    /// Wall time of each equal-time render [default: the time pc takes at --spp].
    #[arg(long, value_name = "S")]
    budget_s: Option<f64>,
    /// Samples per pixel of the equal-spp renders.
    #[arg(long, default_value_t = 64)]
    spp: u32,
    /// Samples per pixel of the pc reference render (rendered once, kept in --cache).
    #[arg(long, default_value_t = 1024)]
    reference_spp: u32,
    /// Render size WxH [default: the scene's].
    #[arg(long, value_name = "WxH")]
    render_size: Option<super::Resolution>,
    /// Reconstruction size WxH (the paper: 512x256).
    #[arg(long, value_name = "WxH", default_value = "512x256")]
    recon_size: super::Resolution,
    /// Count the background in render errors (the paper masks it).
    #[arg(long)]
    no_mask: bool,
    /// Within tolerance: relMSE at equal spp at most (1 + T) times that of pc.
    #[arg(long, default_value_t = 0.25)]
    tolerance: f64,
    /// Map widths of the scale study on the first map (e.g. 1024,2048,4096,8192); none by default.
    #[arg(long, value_name = "LIST", value_delimiter = ',')]
    scales: Vec<usize>,
    /// Seconds spent timing each query of each method.
    #[arg(long, default_value_t = 0.3)]
    speed_time_s: f64,
    /// Render threads (0: every core).
    #[arg(long, default_value_t = 0)]
    threads: usize,
    /// Where reference renders are kept [default: DIR/cache].
    #[arg(long, value_name = "DIR")]
    cache: Option<PathBuf>,
    /// No progress bar.
    #[arg(long, short)]
    quiet: bool,
}

pub fn run(args: EvalArgs) -> Result<()> {
    let methods = match &args.methods {
        Some(list) => MethodSpec::parse_list(list).map_err(anyhow::Error::msg)?,
        None => nenv_eval::methods::default_methods(),
    };
    if methods.is_empty() {
        anyhow::bail!("--methods names no method");
    }
    for (what, v) in [
        ("--budget-s", args.budget_s),
        ("--tolerance", Some(args.tolerance)),
    ] {
        if let Some(x) = v {
            if !(x.is_finite() && x > 0.0) {
                anyhow::bail!("{what} must be a positive number (got {x})");
            }
        }
    }
    if !(args.speed_time_s.is_finite() && args.speed_time_s > 0.0) {
        anyhow::bail!("--speed-time-s must be positive");
    }
    if args.spp == 0 || args.reference_spp == 0 {
        anyhow::bail!("--spp and --reference-spp must be positive");
    }
    if let Some(&w) = args
        .scales
        .iter()
        .find(|&&w| !(2..=nenv_core::map::MAX_WIDTH).contains(&w))
    {
        anyhow::bail!(
            "--scales: width {w} is outside 2..={}",
            nenv_core::map::MAX_WIDTH
        );
    }
    if let Some(scene) = &args.scene {
        if !scene.is_file() {
            anyhow::bail!("{}: no such scene file", scene.display());
        }
    }
    let model_search = args.model_search.clone().or_else(|| {
        let p = PathBuf::from("assets/models");
        p.is_dir().then_some(p)
    });
    let render = args.scene.as_ref().map(|scene| RenderPlan {
        scene: scene.clone(),
        size: args.render_size.map(|r| (r.0 as u32, r.1 as u32)),
        spp: args.spp,
        reference_spp: args.reference_spp,
        threads: args.threads,
        cache: args.cache.clone().unwrap_or_else(|| args.out.join("cache")),
    });
    let cfg = EvalConfig {
        maps: args.maps.clone(),
        methods,
        models: args.models.clone(),
        model_search,
        render,
        budget_s: args.budget_s,
        recon_size: (args.recon_size.0, args.recon_size.1),
        mask_background: !args.no_mask,
        tolerance: args.tolerance,
        scales: args.scales.clone(),
        speed_time_s: args.speed_time_s,
        progress: !args.quiet,
    };
    let report = nenv_eval::run(&cfg)?;
    let command = std::env::args()
        .map(|a| if a.contains(' ') { format!("'{a}'") } else { a })
        .collect::<Vec<_>>()
        .join(" ");
    report
        .write(&args.out, &command)
        .with_context(|| format!("writing the report into {}", args.out.display()))?;
    for w in &report.warnings {
        crate::warn!("{w}");
    }
    let failed = report.rows.iter().filter(|r| r.error.is_some()).count();
    let written = format!("the report in {}", args.out.display());
    crate::output::report_written(&written, || {
        crate::say!(
            "evaluated {} maps x {} methods in {:.0} s ({} rows, {failed} failed); wrote {}",
            report.maps().len(),
            cfg.methods.len(),
            report.wall_s,
            report.rows.len(),
            args.out.join("index.html").display()
        );
        for r in &report.recommendations {
            crate::say!(
                "  {}: fastest within tolerance {}; smallest {}; most efficient {}",
                r.map,
                r.fastest.as_deref().unwrap_or("none"),
                r.smallest.as_deref().unwrap_or("none"),
                r.most_efficient.as_deref().unwrap_or("none")
            );
        }
        Ok(())
    })
}
