//! The evaluation: for each map, every method, every measure; a failure is recorded in its row
//! and the rest goes on.

use crate::methods::MethodSpec;
use crate::metrics::{self, distribution_metrics, Picture};
use crate::render::{read_reference, write_reference, MapScene, RenderPlan, REFERENCE_SEED_OFFSET};
use crate::report::{Artifacts, MethodArtifacts, Report, Row, ScaleRow};
use crate::{pictures, speed, EvalError, Result};
use glam::{Vec2, Vec3};
use indicatif::{ProgressBar, ProgressStyle};
use nenv_core::equirect::{dir_from_uv, pixel_centre_uv};
use nenv_core::inputs::model_of_another_map;
use nenv_core::method::{build_radiance, build_sampler_with, Inputs};
use nenv_core::neural::Engine;
use nenv_core::{
    EnvMap, EnvRadiance, EnvSampler, InputNames, MethodInputs, RadianceKind, SamplerKind,
};
use rayon::prelude::*;
use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};
use std::time::Instant;

/// Everything `nenv eval` can be told.
#[derive(Clone, Debug)]
pub struct EvalConfig {
    pub maps: Vec<PathBuf>,
    pub methods: Vec<MethodSpec>,
    /// Model folders given explicitly (used for every map; a warning names a map the model was
    /// not trained on).
    pub models: Vec<PathBuf>,
    /// Folder searched for models by the map's SHA-256 (`assets/models`).
    pub model_search: Option<PathBuf>,
    /// With a scene: how to render.
    pub render: Option<RenderPlan>,
    /// Wall time of each equal-time render; `None`: the time `pc` takes at the equal spp.
    pub budget_s: Option<f64>,
    /// Size of the reconstructions (the paper: 512x256).
    pub recon_size: (usize, usize),
    /// Mask the background in render metrics (the paper does).
    pub mask_background: bool,
    /// A method is "within tolerance" when its equal-spp relMSE is at most `1 + tolerance`
    /// times that of `pc`.
    pub tolerance: f64,
    /// Map widths of the scale study (on the first map); empty: none.
    pub scales: Vec<usize>,
    /// Time spent measuring each query of each method.
    pub speed_time_s: f64,
    pub progress: bool,
}

impl Default for EvalConfig {
    fn default() -> Self {
        EvalConfig {
            maps: Vec::new(),
            methods: crate::methods::default_methods(),
            models: Vec::new(),
            model_search: None,
            render: None,
            budget_s: None,
            recon_size: (512, 256),
            mask_background: true,
            tolerance: 0.25,
            scales: Vec::new(),
            speed_time_s: 0.3,
            progress: false,
        }
    }
}

/// A model folder and what the report needs from it.
#[derive(Clone)]
struct ModelInfo {
    dir: PathBuf,
    name: String,
    flow_bytes: u64,
    radiance_bytes: u64,
    flow_train_s: f64,
    radiance_train_s: f64,
}

fn file_len(p: &Path) -> u64 {
    std::fs::metadata(p).map(|m| m.len()).unwrap_or(0)
}

fn model_info(dir: &Path) -> Result<(ModelInfo, String)> {
    let m = nenv_core::neural::Manifest::read(&dir.join("nenv.json"))?;
    let wall = |part: &str| {
        m.training
            .get(part)
            .and_then(|p| p.get("wall_s"))
            .and_then(|v| v.as_f64())
            .unwrap_or(0.0)
    };
    let info = ModelInfo {
        dir: dir.to_path_buf(),
        name: dir
            .file_name()
            .map(|s| s.to_string_lossy().into_owned())
            .unwrap_or_else(|| dir.display().to_string()),
        flow_bytes: file_len(&dir.join(&m.files.flow_sample))
            + file_len(&dir.join(&m.files.flow_pdf)),
        radiance_bytes: file_len(&dir.join(&m.files.radiance)),
        flow_train_s: wall("flow"),
        radiance_train_s: wall("radiance"),
    };
    Ok((info, m.source.sha256.to_ascii_lowercase()))
}

/// The models of a map: every explicit one (with a warning when it was trained on another
/// file), then those under the search folder whose source hash is the map's.
fn models_for(
    cfg: &EvalConfig,
    map: &str,
    sha: &str,
    warnings: &mut Vec<String>,
) -> Vec<ModelInfo> {
    let mut out = Vec::new();
    for dir in &cfg.models {
        match model_info(dir) {
            Ok((info, src)) => {
                if let Some(w) = model_of_another_map(Path::new(map), sha, dir, &src) {
                    warnings.push(format!("{w}; evaluated anyway"));
                }
                out.push(info);
            }
            Err(e) => warnings.push(format!("{}: {e}", dir.display())),
        }
    }
    if let Some(root) = &cfg.model_search {
        let mut dirs: Vec<PathBuf> = std::fs::read_dir(root)
            .map(|rd| rd.filter_map(|e| e.ok().map(|e| e.path())).collect())
            .unwrap_or_default();
        dirs.sort();
        for dir in dirs {
            if !dir.join("nenv.json").is_file() || out.iter().any(|m: &ModelInfo| m.dir == dir) {
                continue;
            }
            if let Ok((info, src)) = model_info(&dir) {
                if src == sha {
                    out.push(info);
                }
            }
        }
    }
    out
}

/// Probability of each pixel of a `w x h` grid under a sampler: its density integrated over the
/// pixel with a 2x2 Gauss-Legendre rule (exact for the tabular samplers, which are constant per
/// pixel in `(u, v)`).
fn cell_probabilities(s: &dyn EnvSampler, w: usize, h: usize) -> nenv_core::Result<Vec<f64>> {
    const NODES: [f64; 2] = [0.211_324_865_405_187_1, 0.788_675_134_594_812_9];
    let rows: Vec<nenv_core::Result<Vec<f64>>> = (0..h)
        .into_par_iter()
        .map(|i| {
            let mut dirs = Vec::with_capacity(w * 4);
            let mut jac = Vec::with_capacity(w * 4);
            for ty in NODES {
                let v = (i as f64 + ty) / h as f64;
                let st = (std::f64::consts::PI * v).sin();
                for j in 0..w {
                    for tx in NODES {
                        let u = (j as f64 + tx) / w as f64;
                        dirs.push(dir_from_uv(Vec2::new(u as f32, v as f32)));
                        jac.push(nenv_core::equirect::TWO_PI_SQ * st / (4 * w * h) as f64);
                    }
                }
            }
            let p = s.pdf(&dirs)?;
            let mut row = vec![0.0f64; w];
            for (k, (pk, jk)) in p.iter().zip(&jac).enumerate() {
                row[(k % (2 * w)) / 2] += *pk as f64 * jk;
            }
            Ok(row)
        })
        .collect();
    let mut out = Vec::with_capacity(w * h);
    for r in rows {
        out.extend(r?);
    }
    Ok(out)
}

/// Radiance at the pixel centres of a `w x h` picture.
fn reconstruct(r: &dyn EnvRadiance, w: usize, h: usize) -> nenv_core::Result<Picture> {
    let rows: Vec<nenv_core::Result<Vec<[f32; 3]>>> = (0..h)
        .into_par_iter()
        .map(|i| {
            let dirs: Vec<Vec3> = (0..w)
                .map(|j| dir_from_uv(pixel_centre_uv(i, j, w, h)))
                .collect();
            Ok(r.eval(&dirs)?.iter().map(|v| v.to_array()).collect())
        })
        .collect();
    let mut px = Vec::with_capacity(w * h);
    for r in rows {
        px.extend(r?);
    }
    Ok(Picture::new(w, h, px))
}

/// Densities at the pixel centres of a `w x h` grid.
fn density_grid(s: &dyn EnvSampler, w: usize, h: usize) -> nenv_core::Result<Vec<f32>> {
    let dirs: Vec<Vec3> = (0..h)
        .flat_map(|i| (0..w).map(move |j| dir_from_uv(pixel_centre_uv(i, j, w, h))))
        .collect();
    s.pdf(&dirs)
}

/// Size of the density pictures in the HTML page.
const PDF_PICTURE: (usize, usize) = (256, 128);

/// Side of the pixel blocks of the bias measure ([`metrics::block_relmse`]): a block mean holds
/// 64 pixels, so an unbiased render's block error is about 1/64 of its pixel error.
pub const BIAS_BLOCK: usize = 8;

/// What a sampler alone measures (shared by the rows that use it).
#[derive(Clone)]
struct SamplerMeasures {
    sample_mps: f64,
    pdf_mps: f64,
    dist: metrics::DistributionMetrics,
    pdf_png: Vec<u8>,
}

/// What a radiance source alone measures: its rate and reconstruction `(PSNR, HDR PSNR, SSIM,
/// FLIP, picture)`.
#[derive(Clone)]
struct RadianceMeasures {
    radiance_mps: f64,
    recon: Option<(f64, f64, f64, f64, Vec<u8>)>,
}

struct MapContext<'a> {
    cfg: &'a EvalConfig,
    name: String,
    map: Arc<EnvMap>,
    weights: Vec<f64>,
    recon_ref: Picture,
    pdf_range: (f32, f32),
    scene: Option<MapScene>,
    mask: Option<Vec<bool>>,
    reference: Option<Picture>,
    /// The map, and the fits made from it once for every method.
    inputs: MethodInputs,
    sampler_cache: HashMap<String, SamplerMeasures>,
    radiance_cache: HashMap<String, RadianceMeasures>,
    budget_s: Option<f64>,
    pc_relmse: Option<f64>,
    bar: &'a Progress,
}

/// The progress bar and the log of the steps' start times (report.json's `steps`, report.md's
/// time per step: where the evaluation's time goes).
struct Progress {
    bar: ProgressBar,
    log: Mutex<Vec<(String, Instant)>>,
}

fn step(p: &Progress, msg: String) {
    p.log
        .lock()
        .unwrap_or_else(|e| e.into_inner())
        .push((msg.clone(), Instant::now()));
    p.bar.set_message(msg);
}

impl Progress {
    /// Each step with its duration (until the next step or `end`), in order.
    fn durations(&self, end: Instant) -> Vec<crate::report::StepTime> {
        let log = self.log.lock().unwrap_or_else(|e| e.into_inner());
        log.iter()
            .enumerate()
            .map(|(i, (msg, t))| {
                let next = log.get(i + 1).map_or(end, |n| n.1);
                crate::report::StepTime {
                    step: msg.clone(),
                    seconds: next.duration_since(*t).as_secs_f64(),
                }
            })
            .collect()
    }
}

impl MapContext<'_> {
    fn evaluate(
        &mut self,
        spec: &MethodSpec,
        model: Option<&ModelInfo>,
        art: &mut MethodArtifacts,
        row: &mut Row,
    ) -> Result<()> {
        let label = &row.method;
        let with_model;
        let inputs = match model {
            Some(m) => {
                with_model = self.inputs.for_model(&m.dir, Engine::Auto);
                // Loaded before the build is timed (its training time is the method's build).
                with_model.model("the model")?;
                &with_model
            }
            None => &self.inputs,
        };
        // Fit the approximations first, so that their time is counted once.
        for (k, o) in [
            (spec.sampler == SamplerKind::Sh, spec.sampler_options),
            (spec.radiance == RadianceKind::Sh, spec.radiance_options),
        ] {
            if k {
                step(self.bar, format!("{}: {label}: projecting", self.name));
                inputs.sh("sh", o.sh_bands)?;
            }
        }
        for (k, o) in [
            (spec.sampler == SamplerKind::Sg, spec.sampler_options),
            (spec.radiance == RadianceKind::Sg, spec.radiance_options),
        ] {
            if k {
                step(self.bar, format!("{}: {label}: fitting", self.name));
                inputs.sg("sg", o.sg_lobes)?;
            }
        }
        step(self.bar, format!("{}: {label}: building", self.name));
        let t = Instant::now();
        let sampler = build_sampler_with(spec.sampler, inputs, &spec.sampler_options)?;
        let sampler_build = t.elapsed().as_secs_f64();
        let radiance = build_radiance(spec.radiance, inputs, &spec.radiance_options)?;

        // Build (or training) time and memory.
        let mut build = sampler_build;
        let mut fits_used: Vec<(bool, usize)> = Vec::new(); // (is_sh, size)
        if spec.sampler == SamplerKind::Sh {
            fits_used.push((true, spec.sampler_options.sh_bands));
        }
        if spec.radiance == RadianceKind::Sh {
            fits_used.push((true, spec.radiance_options.sh_bands));
        }
        if spec.sampler == SamplerKind::Sg {
            fits_used.push((false, spec.sampler_options.sg_lobes));
        }
        if spec.radiance == RadianceKind::Sg {
            fits_used.push((false, spec.radiance_options.sg_lobes));
        }
        fits_used.sort_unstable();
        fits_used.dedup();
        for (is_sh, n) in fits_used {
            let fit_s = if is_sh {
                self.inputs.sh_fit_s(n)
            } else {
                self.inputs.sg_fit_s(n)
            };
            build += fit_s.unwrap_or(0.0);
        }
        let mut memory = sampler.memory_bytes().map(|b| b as u64);
        let rmem = radiance.memory_bytes().map(|b| b as u64);
        if let Some(m) = model {
            if spec.sampler == SamplerKind::Neural {
                build += m.flow_train_s;
                memory = Some(m.flow_bytes);
            }
            if spec.radiance == RadianceKind::Neural {
                build += m.radiance_train_s;
            }
        }
        let rmem = match (spec.radiance, model) {
            (RadianceKind::Neural, Some(m)) => Some(m.radiance_bytes),
            _ => rmem,
        };
        row.sampler_memory_bytes = memory;
        row.memory_bytes = match (memory, rmem) {
            (Some(a), Some(b)) => Some(a + b),
            _ => None,
        };
        row.build_s = Some(build);

        // Measures of the sampler alone and of the radiance alone, shared by the rows that use
        // the same one (`neural` and `neural/image` sample alike; `neural` and `pc/neural` have
        // the same radiance).
        let model_name = model.map_or("", |m| m.name.as_str());
        let skey = format!(
            "{}:{}:{}:{model_name}",
            spec.sampler, spec.sampler_options.sh_bands, spec.sampler_options.sg_lobes
        );
        let sm = match self.sampler_cache.get(&skey) {
            Some(m) => m.clone(),
            None => {
                step(self.bar, format!("{}: {label}: timing", self.name));
                let (sample_mps, pdf_mps) = speed::sampler_rates(&*sampler, self.cfg.speed_time_s)?;
                step(self.bar, format!("{}: {label}: densities", self.name));
                let probs = cell_probabilities(&*sampler, self.map.width(), self.map.height())?;
                let dist = distribution_metrics(&probs, &self.weights)?;
                let (pw, ph) = PDF_PICTURE;
                let grid = density_grid(&*sampler, pw, ph)?;
                let m = SamplerMeasures {
                    sample_mps,
                    pdf_mps,
                    dist,
                    pdf_png: pictures::density_png(&grid, pw, ph, self.pdf_range)?,
                };
                self.sampler_cache.insert(skey, m.clone());
                m
            }
        };
        row.sample_mps = Some(sm.sample_mps);
        row.pdf_mps = Some(sm.pdf_mps);
        row.kl = Some(sm.dist.kl_fi);
        row.kl_if = Some(sm.dist.kl_if);
        row.chi2 = Some(sm.dist.chi2);
        art.pdf_png = Some(sm.pdf_png);

        let rkey = format!(
            "{}:{}:{}:{model_name}",
            spec.radiance, spec.radiance_options.sh_bands, spec.radiance_options.sg_lobes
        );
        let rm = match self.radiance_cache.get(&rkey) {
            Some(m) => m.clone(),
            None => {
                step(self.bar, format!("{}: {label}: timing radiance", self.name));
                let radiance_mps = speed::radiance_rate(&*radiance, self.cfg.speed_time_s)?;
                // Reconstruction (not for image radiance: that is the reference itself).
                let recon = if spec.radiance != RadianceKind::Image {
                    step(self.bar, format!("{}: {label}: reconstruction", self.name));
                    let (w, h) = self.cfg.recon_size;
                    let rec = reconstruct(&*radiance, w, h)?;
                    Some((
                        metrics::psnr_tonemapped(&rec, &self.recon_ref, 1.0, None)?,
                        metrics::psnr_hdr(&rec, &self.recon_ref, None)?,
                        metrics::ssim(&rec, &self.recon_ref, 1.0, None)?,
                        metrics::flip(&rec, &self.recon_ref, 1.0, None)?.0,
                        pictures::picture_png(&rec, 1.0)?,
                    ))
                } else {
                    None
                };
                let m = RadianceMeasures {
                    radiance_mps,
                    recon,
                };
                self.radiance_cache.insert(rkey, m.clone());
                m
            }
        };
        row.radiance_mps = Some(rm.radiance_mps);
        if let Some((psnr, psnr_hdr, ssim, flip, png)) = rm.recon {
            row.psnr_db = Some(psnr);
            row.psnr_hdr_db = Some(psnr_hdr);
            row.ssim = Some(ssim);
            row.flip = Some(flip);
            art.recon_png = Some(png);
        }

        // Renders.
        let plan = self.cfg.render.clone();
        if let (Some(plan), Some(scene), Some(reference)) =
            (plan, self.scene.as_mut(), self.reference.as_ref())
        {
            let mask = if self.cfg.mask_background {
                self.mask.as_deref()
            } else {
                None
            };
            step(
                self.bar,
                format!("{}: {label}: render {} spp", self.name, plan.spp),
            );
            let eq = scene.render(sampler, radiance, plan.spp, 0, false)?;
            let rel = metrics::relmse(&eq.picture, reference, mask)?;
            row.render_relmse_equal_spp = Some(rel);
            row.render_bias_equal_spp = Some(metrics::block_relmse(
                &eq.picture,
                reference,
                mask,
                BIAS_BLOCK,
            )?);
            row.render_psnr_equal_spp =
                Some(metrics::psnr_tonemapped(&eq.picture, reference, 1.0, mask)?);
            row.render_ssim_equal_spp = Some(metrics::ssim(&eq.picture, reference, 1.0, mask)?);
            let (fl, fmap) = metrics::flip(&eq.picture, reference, 1.0, mask)?;
            row.render_flip_equal_spp = Some(fl);
            row.render_s_equal_spp = Some(eq.wall_s);
            row.render_us_per_sample =
                Some(eq.wall_s / (eq.picture.pixels.len() as f64 * eq.spp as f64) * 1e6);
            art.render_png = Some(pictures::picture_png(&eq.picture, 1.0)?);
            art.flip_png = Some(pictures::flip_png(
                &fmap,
                eq.picture.width,
                eq.picture.height,
            )?);
            if spec.sampler == SamplerKind::Pc && spec.radiance == RadianceKind::Image {
                self.pc_relmse.get_or_insert(rel);
                if self.budget_s.is_none() {
                    self.budget_s = Some(eq.wall_s);
                }
            }
            // Equal time: the spp that fits the budget at this method's measured speed.
            let budget = self.budget_s.unwrap_or(eq.wall_s);
            let spp_t = ((plan.spp as f64 * budget / eq.wall_s.max(1e-6)).round() as u32)
                .clamp(1, plan.spp.saturating_mul(64).max(1));
            let (rel_t, wall_t) = if spp_t == eq.spp {
                (rel, eq.wall_s)
            } else {
                step(
                    self.bar,
                    format!("{}: {label}: render {spp_t} spp (equal time)", self.name),
                );
                let sampler = build_sampler_with(spec.sampler, inputs, &spec.sampler_options)?;
                let radiance = build_radiance(spec.radiance, inputs, &spec.radiance_options)?;
                let r = scene.render(sampler, radiance, spp_t, 0, false)?;
                (metrics::relmse(&r.picture, reference, mask)?, r.wall_s)
            };
            row.render_relmse_equal_time = Some(rel_t);
            row.render_spp_equal_time = Some(spp_t);
            row.render_s_equal_time = Some(wall_t);
            row.efficiency = Some(1.0 / (rel_t * wall_t).max(1e-300));
        }
        Ok(())
    }
}

/// Runs the whole evaluation (see [`EvalConfig`]) and returns the report (not yet written).
pub fn run(cfg: &EvalConfig) -> Result<Report> {
    if cfg.maps.is_empty() {
        return Err(EvalError::Other("no map to evaluate".into()));
    }
    if cfg.methods.is_empty() {
        return Err(EvalError::Other("no method to evaluate".into()));
    }
    let started = Instant::now();
    let mut report = Report::new(cfg);
    // pc first: its render time is the equal-time budget.
    let mut methods = cfg.methods.clone();
    methods.sort_by_key(|m| !(m.sampler == SamplerKind::Pc && m.radiance == RadianceKind::Image));
    let bar_only = if cfg.progress {
        let b = ProgressBar::new((cfg.maps.len() * methods.len()) as u64);
        if let Ok(style) =
            ProgressStyle::with_template("{spinner} [{elapsed_precise}] {bar:30} {pos}/{len} {msg}")
        {
            b.set_style(style);
        }
        b.enable_steady_tick(std::time::Duration::from_millis(200));
        b
    } else {
        ProgressBar::hidden()
    };
    let bar = Progress {
        bar: bar_only,
        log: Mutex::new(Vec::new()),
    };
    let mut first_ok_map: Option<(String, Arc<EnvMap>)> = None;
    for map_path in &cfg.maps {
        let name = map_path
            .file_name()
            .map(|s| s.to_string_lossy().into_owned())
            .unwrap_or_else(|| map_path.display().to_string());
        step(&bar, format!("{name}: loading"));
        let prepared = prepare_map(cfg, map_path, &name, &bar);
        let (mut ctx, models) = match prepared {
            Ok(x) => x,
            Err(e) => {
                report.rows.push(Row::failed(&name, "-", &e.to_string()));
                report.warnings.push(format!("{}: {e}", map_path.display()));
                bar.bar.inc(methods.len() as u64);
                continue;
            }
        };
        report.warnings.append(&mut ctx.1);
        let ctx_ref = &mut ctx.0;
        if first_ok_map.is_none() {
            first_ok_map = Some((name.clone(), ctx_ref.map.clone()));
        }
        let mut art = Artifacts {
            map: name.clone(),
            recon_png: pictures::picture_png(&ctx_ref.recon_ref, 1.0).ok(),
            reference_render_png: ctx_ref
                .reference
                .as_ref()
                .and_then(|r| pictures::picture_png(r, 1.0).ok()),
            reference_pdf_png: None,
            methods: Vec::new(),
        };
        {
            let pc = nenv_core::tabular::PiecewiseConstant2D::new(&ctx_ref.map);
            let (pw, ph) = PDF_PICTURE;
            if let Ok(g) = density_grid(&pc, pw, ph) {
                art.reference_pdf_png = pictures::density_png(&g, pw, ph, ctx_ref.pdf_range).ok();
            }
        }
        for spec in &methods {
            let variants: Vec<Option<&ModelInfo>> = if spec.needs_model() {
                if models.is_empty() {
                    vec![None]
                } else {
                    models.iter().map(Some).collect()
                }
            } else {
                vec![None]
            };
            for model in variants {
                let label = match model {
                    Some(m) if models.len() > 1 => format!("{} [{}]", spec.label, m.name),
                    _ => spec.label.clone(),
                };
                let mut row = Row::new(&name, &label, spec, model.map(|m| m.name.clone()));
                let mut ma = MethodArtifacts {
                    method: label.clone(),
                    ..MethodArtifacts::default()
                };
                if spec.needs_model() && model.is_none() {
                    row.error = Some("no trained model of this map (give --model DIR)".into());
                } else if let Err(e) = ctx_ref.evaluate(spec, model, &mut ma, &mut row) {
                    row.error = Some(e.to_string());
                }
                art.methods.push(ma);
                report.rows.push(row);
            }
            bar.bar.inc(1);
        }
        if let (Some(tol_ref), Some(_)) = (ctx_ref.pc_relmse, ctx_ref.reference.as_ref()) {
            report.pc_relmse.insert(name.clone(), tol_ref);
        }
        report.budget_s.insert(name.clone(), ctx_ref.budget_s);
        report.artifacts.push(art);
    }
    if !cfg.scales.is_empty() {
        if let Some((name, map)) = &first_ok_map {
            report.scale = scale_study(cfg, name, map, &report.rows, &bar);
            report.scale_map = Some(name.clone());
        }
    }
    bar.bar.finish_and_clear();
    let end = Instant::now();
    report.steps = bar.durations(end);
    report.wall_s = end.duration_since(started).as_secs_f64();
    report.finish();
    Ok(report)
}

type Prepared<'a> = ((MapContext<'a>, Vec<String>), Vec<ModelInfo>);

fn prepare_map<'a>(
    cfg: &'a EvalConfig,
    path: &Path,
    name: &str,
    bar: &'a Progress,
) -> Result<Prepared<'a>> {
    let loaded = nenv_core::io::load_map(path, &nenv_core::io::LoadOptions::default())?;
    let map = Arc::new(loaded.map);
    let sha = nenv_core::io::sha256_file(path)?.to_ascii_lowercase();
    let mut warnings = Vec::new();
    let models = models_for(cfg, name, &sha, &mut warnings);
    let weights = map.sampling_weights();
    let total: f64 = weights.iter().sum();
    if total.is_nan() || total <= 0.0 {
        return Err(EvalError::Other(format!(
            "{}: the map has no energy: nothing to compare distributions with",
            path.display()
        )));
    }
    let (w, h) = cfg.recon_size;
    let small = nenv_core::prepare::resample_area(&map, w, h)?;
    let recon_ref = Picture::new(w, h, small.into_pixels());
    // Range of the density pictures: the exact density's 1st percentile to its peak.
    let pc = nenv_core::tabular::PiecewiseConstant2D::new(&map);
    let mut g: Vec<f32> = density_grid(&pc, PDF_PICTURE.0, PDF_PICTURE.1)?
        .into_iter()
        .filter(|p| *p > 0.0 && p.is_finite())
        .collect();
    g.sort_by(|a, b| a.partial_cmp(b).unwrap_or(std::cmp::Ordering::Equal));
    let peak = g.last().copied().unwrap_or(1.0);
    let low = g.get(g.len() / 100).copied().unwrap_or(peak * 1e-4);
    let pdf_range = (low.min(peak * 0.5), peak);
    let (scene, mask, reference) = match &cfg.render {
        None => (None, None, None),
        Some(plan) => {
            let mut scene = MapScene::load(plan, path)?;
            let mask = scene.foreground_mask();
            let key = scene.reference_key(&sha, plan.reference_spp);
            let file = plan.cache.join(format!("reference-{key}.bin"));
            let reference = match read_reference(&file, scene.width, scene.height) {
                Some(r) => r,
                None => {
                    step(
                        bar,
                        format!("{name}: reference render, pc {} spp", plan.reference_spp),
                    );
                    let inputs = nenv_core::Loaded::map(map.clone());
                    let s = nenv_core::build_sampler(SamplerKind::Pc, &inputs)?;
                    let r = build_radiance(
                        RadianceKind::Image,
                        &inputs,
                        &nenv_core::method::RadianceOptions::default(),
                    )?;
                    let out =
                        scene.render(s, r, plan.reference_spp, REFERENCE_SEED_OFFSET, false)?;
                    write_reference(&file, &out.picture)?;
                    out.picture
                }
            };
            (Some(scene), Some(mask), Some(reference))
        }
    };
    let inputs = MethodInputs::new()
        .with_map(map.clone())
        .with_names(InputNames {
            model: "a trained model of this map".into(),
            ..InputNames::default()
        });
    Ok((
        (
            MapContext {
                cfg,
                name: name.to_string(),
                map,
                weights,
                recon_ref,
                pdf_range,
                scene,
                mask,
                reference,
                inputs,
                sampler_cache: HashMap::new(),
                radiance_cache: HashMap::new(),
                budget_s: cfg.budget_s,
                pc_relmse: None,
                bar,
            },
            warnings,
        ),
        models,
    ))
}

/// The scale study: the exact samplers on the map area-resampled to each width, next to the
/// map's models (whose size does not change).
fn scale_study(
    cfg: &EvalConfig,
    name: &str,
    map: &EnvMap,
    rows: &[Row],
    bar: &Progress,
) -> Vec<ScaleRow> {
    let mut out = Vec::new();
    for &w in &cfg.scales {
        let h = (w / 2).max(1);
        step(bar, format!("scale study: {name} at {w}x{h}"));
        let scaled = match nenv_core::prepare::resample_area(map, w, h) {
            Ok(m) => Arc::new(m),
            Err(e) => {
                out.push(ScaleRow::failed(w, h, "-", &e.to_string()));
                continue;
            }
        };
        for &kind in SamplerKind::TABULAR.iter() {
            let inputs = nenv_core::Loaded::map(scaled.clone());
            let t = Instant::now();
            let built = nenv_core::build_sampler(kind, &inputs);
            let build_s = t.elapsed().as_secs_f64();
            match built.and_then(|s| {
                let (a, b) = speed::sampler_rates(&*s, cfg.speed_time_s)?;
                Ok((s.memory_bytes(), a, b))
            }) {
                Ok((mem, a, b)) => out.push(ScaleRow {
                    width: w,
                    height: h,
                    method: kind.name().to_string(),
                    memory_bytes: mem.map(|m| m as u64),
                    build_s: Some(build_s),
                    sample_mps: Some(a),
                    pdf_mps: Some(b),
                    error: None,
                }),
                Err(e) => out.push(ScaleRow::failed(w, h, kind.name(), &e.to_string())),
            }
        }
        // The models' flows: same size and speed at every resolution of the map. The memory is
        // the flow's own (its graphs), not the image that `neural/image` also holds: the scale
        // rows compare samplers.
        for r in rows
            .iter()
            .filter(|r| r.map == name && r.sampler == "neural" && r.radiance == "image")
        {
            out.push(ScaleRow {
                width: w,
                height: h,
                method: r.method.clone(),
                memory_bytes: r.sampler_memory_bytes,
                build_s: r.build_s,
                sample_mps: r.sample_mps,
                pdf_mps: r.pdf_mps,
                error: r.error.clone(),
            });
        }
    }
    out
}
