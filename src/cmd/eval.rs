//! `nenv eval MAP... --out DIR`: measures every method on every map and writes the report.
//!
//! The output policy (`crate::output`) applied to a folder of results: DIR is taken as given and
//! checked before any work (an existing non-empty DIR is replaced only with `--force`; no input
//! may lie inside a DIR that would be replaced); the report is written into a hidden sibling
//! folder, removed on an error or on SIGINT/SIGTERM/SIGHUP, and moved into place when complete
//! (the old DIR is moved aside first and removed once the new one is in place). The reference
//! renders kept in the default cache (`DIR/cache`) are carried over into the new DIR.

use anyhow::{bail, Context, Result};
use clap::Args;
use nenv_eval::render::RenderPlan;
use nenv_eval::{EvalConfig, MethodSpec};
use std::path::{Path, PathBuf};

#[derive(Args)]
pub struct EvalArgs {
    /// Environment maps (.hdr, .exr). A map that fails to load is reported, the others still run.
    #[arg(required = true)]
    maps: Vec<PathBuf>,
    /// Output folder: report.json, report.md, index.html, plots/ (and cache/). An existing
    /// non-empty folder is replaced only with --force.
    #[arg(long, short)]
    out: PathBuf,
    /// Replace an existing report folder.
    #[arg(long)]
    force: bool,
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
    // The destination, checked before the work.
    let out = args.out.clone();
    let mut inputs: Vec<&Path> = args.maps.iter().map(PathBuf::as_path).collect();
    inputs.extend(args.scene.as_deref());
    inputs.extend(args.models.iter().map(PathBuf::as_path));
    inputs.extend(args.model_search.as_deref());
    let mut plan = check_out(&out, args.force, &inputs)?;
    let work = WorkDir::create(&out)?;
    // A cache inside DIR (the default DIR/cache) is staged with the report and seeded with the
    // reference renders already there; one elsewhere is used in place.
    let cache = match &args.cache {
        Some(c) if !inside(c, &out) => c.clone(),
        Some(c) => {
            let rel = relative_to(c, &out).unwrap_or_else(|| PathBuf::from("cache"));
            seed_cache(c, &work.path.join(&rel))?;
            work.path.join(rel)
        }
        None => {
            seed_cache(&out.join("cache"), &work.path.join("cache"))?;
            work.path.join("cache")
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
    let command = std::env::args()
        .map(|a| if a.contains(' ') { format!("'{a}'") } else { a })
        .collect::<Vec<_>>()
        .join(" ");
    report
        .write(&work.path, &command)
        .with_context(|| format!("writing the report into {}", out.display()))?;
    work.publish(&out, args.force)?;
    plan.commit(Vec::new())?;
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

/// Checks the report folder before any work: a folder name, not an existing file, empty or
/// replaced only with `--force`, and no input inside a folder that would be replaced. Creates its
/// missing parents (removed again on failure) and checks that they can be written.
fn check_out(out: &Path, force: bool, inputs: &[&Path]) -> Result<crate::output::Plan> {
    let shown = out.display();
    if out.as_os_str().is_empty() || out.file_name().is_none() {
        bail!("{shown}: not a folder name for the report");
    }
    let existing = match std::fs::metadata(out) {
        Ok(m) if m.is_dir() => std::fs::read_dir(out)
            .with_context(|| format!("{shown}: cannot read the folder"))?
            .next()
            .is_some(),
        Ok(_) => bail!("{shown}: exists and is not a folder"),
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => false,
        Err(e) => return Err(e).with_context(|| format!("{shown}: cannot check the output")),
    };
    if existing {
        if !force {
            bail!("{shown}: exists and is not empty (pass --force to replace it)");
        }
        if let Some(i) = inputs.iter().find(|i| inside(i, out)) {
            bail!(
                "{}: is inside the report folder {shown}, which --force would replace; choose another output",
                i.display()
            );
        }
    }
    let mut plan = crate::output::Plan::new(force);
    plan.folder(&parent_of(out))?;
    Ok(plan)
}

/// The folder `path` is in (`.` for a bare name).
fn parent_of(path: &Path) -> PathBuf {
    match path.parent() {
        Some(p) if !p.as_os_str().is_empty() => p.to_path_buf(),
        _ => PathBuf::from("."),
    }
}

/// An absolute, resolved form of `path` (of its parent when it does not exist yet).
fn resolved(path: &Path) -> PathBuf {
    if let Ok(p) = std::fs::canonicalize(path) {
        return p;
    }
    match (path.file_name(), std::fs::canonicalize(parent_of(path))) {
        (Some(name), Ok(parent)) => parent.join(name),
        _ => std::path::absolute(path).unwrap_or_else(|_| path.to_path_buf()),
    }
}

/// Whether `path` is `dir` or lies inside it.
fn inside(path: &Path, dir: &Path) -> bool {
    resolved(path).starts_with(resolved(dir))
}

/// `path` relative to `dir`, when it lies inside it.
fn relative_to(path: &Path, dir: &Path) -> Option<PathBuf> {
    resolved(path)
        .strip_prefix(resolved(dir))
        .ok()
        .map(Path::to_path_buf)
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

/// The hidden sibling folder the report is written in: removed on an error (drop) and on
/// SIGINT/SIGTERM/SIGHUP (the output policy's handler), renamed into place when complete.
struct WorkDir {
    path: PathBuf,
    _interrupt: nenv_core::io::DirGuard,
}

impl WorkDir {
    fn create(out: &Path) -> Result<WorkDir> {
        let name = out
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_else(|| "report".into());
        let path = parent_of(out).join(format!(".{name}.nenv-eval-{}", std::process::id()));
        std::fs::create_dir(&path)
            .with_context(|| format!("{}: cannot create a working folder", path.display()))?;
        let guard = nenv_core::io::remove_on_interrupt(&path, nenv_core::io::DirCleanup::Tree);
        Ok(WorkDir {
            path,
            _interrupt: guard,
        })
    }

    /// Moves the finished report to `out`; an existing `out` (checked up front: empty, or
    /// `--force`) is moved aside first and removed once the new one is in place.
    fn publish(&self, out: &Path, force: bool) -> Result<()> {
        let shown = out.display();
        let nonempty = std::fs::read_dir(out).is_ok_and(|mut d| d.next().is_some());
        if nonempty && !force {
            bail!("{shown}: was filled while the report ran (pass --force to replace it)");
        }
        if nonempty {
            let mut old = self.path.clone().into_os_string();
            old.push(".replaced");
            let old = PathBuf::from(old);
            std::fs::rename(out, &old)
                .with_context(|| format!("{shown}: cannot move the old report aside"))?;
            if let Err(e) = std::fs::rename(&self.path, out) {
                let _ = std::fs::rename(&old, out);
                return Err(e)
                    .with_context(|| format!("{shown}: cannot move the report into place"));
            }
            std::fs::remove_dir_all(&old)
                .with_context(|| format!("{}: cannot remove the old report", old.display()))?;
        } else {
            // A missing DIR, or an empty one (rename replaces an empty folder).
            std::fs::rename(&self.path, out)
                .with_context(|| format!("{shown}: cannot move the report into place"))?;
        }
        Ok(())
    }
}

impl Drop for WorkDir {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.path);
    }
}
