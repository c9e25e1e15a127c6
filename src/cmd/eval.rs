//! `nenv eval MAP... --out DIR`: measures every method on every map and writes the report.
//!
//! The output policy (`crate::output`, [`crate::output::Plan::whole_folder`]) applied to a folder
//! of results: DIR is taken as given and checked before any work (an existing non-empty DIR is
//! replaced only with `--force`, only if it is a report folder, and never if it holds an input:
//! a map, a model, the model-search folder, the scene or a file the scene loads); the report is
//! written into a hidden sibling folder, removed on an error or on SIGINT/SIGTERM/SIGHUP, and
//! moved into place when complete. The reference renders kept in the default cache (`DIR/cache`)
//! are carried over into the new DIR. Options out of range are refused before the work; a row
//! that fails is in the report, and makes the command exit with status 1 after writing it.

use anyhow::{bail, Context, Result};
use clap::Args;
use nenv_eval::render::RenderPlan;
use nenv_eval::{EvalConfig, MethodSpec};
use std::path::{Path, PathBuf};

#[derive(Args, Clone, Debug)]
pub struct EvalArgs {
    /// Environment maps (.hdr, .exr). A map that fails to load is reported, the others still run.
    #[arg(required = true)]
    pub maps: Vec<PathBuf>,
    /// Output folder: report.json, report.md, index.html, plots/ (and cache/). An existing
    /// non-empty folder is replaced only with --force.
    #[arg(long, short)]
    pub out: PathBuf,
    /// Replace an existing report folder.
    #[arg(long)]
    pub force: bool,
    /// Scene to render each map in (its environment.map is replaced by the map); without it, no
    /// render errors are measured.
    #[arg(long)]
    pub scene: Option<PathBuf>,
    /// Comma-separated methods, `SAMPLER[/RADIANCE]` with sizes for the baselines (`sh:32`,
    /// `sg:512`) and `+comp` for MIS compensation (`pc+comp`, `alias+comp`, `product+comp`);
    /// e.g. `pc,hier,product,neural,neural/image,pc/neural,sh:8,sg:32`
    /// [default: every exact sampler; pc+comp, alias+comp, product+comp; neural, neural/image, pc/neural when a model
    /// is found; sh:8, sh:16, sh:32; sg:32, sg:128, sg:512].
    #[arg(long, value_name = "LIST")]
    pub methods: Option<String>,
    /// A trained model folder (repeatable), evaluated on every map (with a warning for a map it
    /// was not trained on).
    #[arg(long = "model", value_name = "DIR")]
    pub models: Vec<PathBuf>,
    /// Folder searched for models trained on each map (by SHA-256) [default: assets/models when
    /// it exists].
    #[arg(long, value_name = "DIR")]
    pub model_search: Option<PathBuf>,
    /// Wall time of each equal-time render [default: the time pc takes at --spp].
    #[arg(long, value_name = "S")]
    pub budget_s: Option<f64>,
    /// Samples per pixel of the equal-spp renders.
    #[arg(long, default_value_t = 64)]
    pub spp: u32,
    /// Samples per pixel of the pc reference render (rendered once, kept in --cache).
    #[arg(long, default_value_t = 1024)]
    pub reference_spp: u32,
    /// Render size WxH [default: the scene's].
    #[arg(long, value_name = "WxH")]
    pub render_size: Option<super::Resolution>,
    /// Reconstruction size WxH (the paper: 512x256).
    #[arg(long, value_name = "WxH", default_value = "512x256")]
    pub recon_size: super::Resolution,
    /// Count the background in render errors (the paper masks it).
    #[arg(long)]
    pub no_mask: bool,
    /// Within tolerance: relMSE at equal spp at most (1 + T) times that of pc.
    #[arg(long, default_value_t = 0.25)]
    pub tolerance: f64,
    /// Map widths of the scale study on the first map (e.g. 1024,2048,4096,8192); none by default.
    #[arg(long, value_name = "LIST", value_delimiter = ',')]
    pub scales: Vec<usize>,
    /// Thread CPU seconds spent timing each query of each method (five rounds of a fifth each;
    /// the best round counts).
    #[arg(long, default_value_t = 0.3)]
    pub speed_time_s: f64,
    /// Render threads (0: every core).
    #[arg(long, default_value_t = 0)]
    pub threads: usize,
    /// Where reference renders are kept [default: DIR/cache].
    #[arg(long, value_name = "DIR")]
    pub cache: Option<PathBuf>,
    /// No progress bar.
    #[arg(long, short)]
    pub quiet: bool,
}

pub fn run(args: EvalArgs) -> Result<()> {
    let out = args.out.clone();
    let report = run_report(args)?;
    let failed = report.rows.iter().filter(|r| r.error.is_some()).count();
    if failed > 0 {
        // The report is written (it names each failure); the exit status says it is incomplete.
        let first = report
            .rows
            .iter()
            .find_map(|r| r.error.as_deref())
            .unwrap_or_default();
        bail!(
            "{failed} of {} rows failed (the report in {} names each; the first: {})",
            report.rows.len(),
            out.display(),
            first
        );
    }
    Ok(())
}

/// [`run`] up to the written report, which it returns (the Python bindings hand its rows over);
/// rows that failed are in it and are not an error here.
pub fn run_report(args: EvalArgs) -> Result<nenv_eval::Report> {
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
    let max_spp = nenv_render::settings::MAX_SPP;
    for (what, spp) in [("--spp", args.spp), ("--reference-spp", args.reference_spp)] {
        if !(1..=max_spp).contains(&spp) {
            bail!("{what} {spp}: must be in 1..={max_spp}");
        }
    }
    let max_threads = nenv_render::settings::max_threads();
    if args.threads > max_threads {
        bail!(
            "--threads {}: must be at most {max_threads} (0: every core)",
            args.threads
        );
    }
    if let Some(super::Resolution(w, h)) = args.render_size {
        let min = MIN_RENDER_SIDE;
        if w < min || h < min {
            bail!(
                "--render-size {w}x{h}: each side must be at least {min} (the bias measure averages \
                 {b}x{b} blocks)",
                b = nenv_eval::runner::BIAS_BLOCK
            );
        }
        nenv_render::settings::check_size(w as u32, h as u32)
            .map_err(|e| anyhow::anyhow!("--render-size: {e}"))?;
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
    // The scene and the files it loads (its meshes, map and model) are inputs too: a report
    // folder replaced with --force may not hold them.
    let scene_files = match &args.scene {
        Some(scene) => scene_inputs(scene)?,
        None => Vec::new(),
    };
    let model_search = args.model_search.clone().or_else(|| {
        let p = PathBuf::from("assets/models");
        p.is_dir().then_some(p)
    });
    // The destination, checked before the work (crate::output).
    let out = args.out.clone();
    let mut plan = crate::output::Plan::new(args.force);
    for input in args
        .maps
        .iter()
        .chain(&args.models)
        .chain(&model_search)
        .chain(&scene_files)
    {
        plan.input(input);
    }
    if let Some(c) = args
        .cache
        .as_ref()
        .filter(|c| !crate::output::inside(c, &out))
    {
        plan.input(c);
    }
    let folder = plan.whole_folder(&out, crate::output::FolderKind::Report)?;
    // A cache inside DIR (the default DIR/cache) is staged with the report and seeded with the
    // reference renders already there; one elsewhere is used in place.
    let cache = match &args.cache {
        Some(c) if !crate::output::inside(c, &out) => c.clone(),
        Some(c) => {
            let rel = crate::output::relative_to(c, &out).unwrap_or_else(|| PathBuf::from("cache"));
            seed_cache(c, &folder.path().join(&rel))?;
            folder.path().join(rel)
        }
        None => {
            seed_cache(&out.join("cache"), &folder.path().join("cache"))?;
            folder.path().join("cache")
        }
    };
    let render = args.scene.as_ref().map(|scene| RenderPlan {
        scene: scene.clone(),
        size: args.render_size.map(|r| (r.0 as u32, r.1 as u32)),
        spp: args.spp,
        reference_spp: args.reference_spp,
        threads: args.threads,
        cache: cache.clone(),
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
    let command = crate::output::command_line();
    report
        .write(folder.path(), &command)
        .with_context(|| format!("writing the report into {}", out.display()))?;
    plan.publish(folder)?;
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
    })?;
    Ok(report)
}

/// Smallest side of `--render-size`: the bias measure needs a few blocks of
/// [`nenv_eval::runner::BIAS_BLOCK`] pixels.
const MIN_RENDER_SIDE: usize = 4 * nenv_eval::runner::BIAS_BLOCK;

/// The files a scene loads: the scene file, its meshes, and its map and model (resolved by the
/// renderer's own rule, `SceneFiles::of`). A scene that does not parse is refused
/// here, before the work.
fn scene_inputs(scene: &Path) -> Result<Vec<PathBuf>> {
    if !scene.is_file() {
        bail!("{}: no such scene file", scene.display());
    }
    let desc = nenv_render::SceneDesc::read(scene)?;
    let found = nenv_render::scene::SceneFiles::of(&desc, scene);
    let mut files = vec![scene.to_path_buf()];
    files.extend(found.meshes);
    files.extend(found.map);
    files.extend(found.model);
    Ok(files)
}

/// Fills the staged cache `to` with the files of the existing cache `from` (hard links, or copies
/// across file systems); nothing when there is none.
fn seed_cache(from: &Path, to: &Path) -> Result<()> {
    let Ok(entries) = std::fs::read_dir(from) else {
        return Ok(());
    };
    std::fs::create_dir_all(to).with_context(|| format!("{}: cannot create", to.display()))?;
    for e in entries.flatten() {
        let src = e.path();
        if !src.is_file() {
            continue;
        }
        let dst = to.join(e.file_name());
        if std::fs::hard_link(&src, &dst).is_err() {
            std::fs::copy(&src, &dst).with_context(|| {
                format!("{}: cannot carry the cached render over", src.display())
            })?;
        }
    }
    Ok(())
}
