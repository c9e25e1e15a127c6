//! The evaluation: for each map, every method, every measure; a failure is recorded in its row
//! and the rest goes on. `MapContext::evaluate` runs one method on one map as a sequence of
//! steps (fit, build, cost, sampler measures, radiance measures, renders), each its own
//! function.

pub use crate::analysis::BIAS_BLOCK;
use crate::config::EvalConfig;
use crate::error::{EvalError, Result};
use crate::grids::{cell_probabilities, density_grid, reconstruct, PDF_PICTURE};
use crate::methods::MethodSpec;
use crate::metrics::{self, distribution_metrics, Picture};
use crate::models::{models_for, ModelInfo};
use crate::pictures;
use crate::render::{read_reference, write_reference, MapScene, RenderPlan, REFERENCE_SEED_OFFSET};
use crate::report::Report;
use crate::row::{Artifacts, MethodArtifacts, Row, ScaleRow, StepTime};
use crate::speed;
use indicatif::{ProgressBar, ProgressStyle};
use nenv_core::method::{build_radiance, build_sampler_with, Inputs};
use nenv_core::neural::Engine;
use nenv_core::{
    EnvMap, EnvRadiance, EnvSampler, InputNames, MethodInputs, RadianceKind, SamplerKind,
};
use std::collections::HashMap;
use std::path::Path;
use std::sync::{Arc, Mutex};
use std::time::Instant;

/// What a sampler alone measures (shared by the rows that use it).
#[derive(Clone)]
struct SamplerMeasures {
    sample_mps: f64,
    pdf_mps: f64,
    dist: metrics::DistributionMetrics,
    pdf_png: Vec<u8>,
}

impl SamplerMeasures {
    fn record(self, row: &mut Row, art: &mut MethodArtifacts) {
        row.sample_mps = Some(self.sample_mps);
        row.pdf_mps = Some(self.pdf_mps);
        row.kl = Some(self.dist.kl_fi);
        row.kl_if = Some(self.dist.kl_if);
        row.chi2 = Some(self.dist.chi2);
        art.pdf_png = Some(self.pdf_png);
    }
}

/// A reconstruction's errors against the map and its picture.
#[derive(Clone)]
struct Reconstruction {
    psnr: f64,
    psnr_hdr: f64,
    ssim: f64,
    flip: f64,
    png: Vec<u8>,
}

/// What a radiance source alone measures: its rate and, unless it is the map's own image, its
/// reconstruction.
#[derive(Clone)]
struct RadianceMeasures {
    radiance_mps: f64,
    recon: Option<Reconstruction>,
}

impl RadianceMeasures {
    fn record(self, row: &mut Row, art: &mut MethodArtifacts) {
        row.radiance_mps = Some(self.radiance_mps);
        if let Some(r) = self.recon {
            row.psnr_db = Some(r.psnr);
            row.psnr_hdr_db = Some(r.psnr_hdr);
            row.ssim = Some(r.ssim);
            row.flip = Some(r.flip);
            art.recon_png = Some(r.png);
        }
    }
}

/// What the measures of a sampler or a radiance source are shared by: its kind, its sizes and
/// the model.
type CacheKey<K> = (K, usize, usize, String);

/// A method's sampler and radiance source, built, with the sampler's build time.
struct Built {
    sampler: Box<dyn EnvSampler>,
    /// With MIS compensation: the sampler of `max(Y - mean, 0)` (`None` where that is zero).
    compensated: Option<Box<dyn EnvSampler>>,
    radiance: Box<dyn EnvRadiance>,
    sampler_build_s: f64,
}

/// The render at the equal spp: its relMSE, wall time and spp.
struct EqualSpp {
    relmse: f64,
    wall_s: f64,
    spp: u32,
}

/// One map, prepared: what every method is measured against.
struct MapContext<'a> {
    cfg: &'a EvalConfig,
    name: String,
    map: Arc<EnvMap>,
    weights: Vec<f64>,
    recon_ref: Picture,
    pdf_range: (f32, f32),
    mask: Option<Vec<bool>>,
    reference: Option<Picture>,
    /// The map, and the fits made from it once for every method.
    inputs: MethodInputs,
    bar: &'a Progress,
}

/// What changes while a map's methods are evaluated: the scene (rendered into), the measures
/// shared between methods, and what `pc` sets for the others.
struct MapState {
    scene: Option<MapScene>,
    sampler_cache: HashMap<CacheKey<SamplerKind>, SamplerMeasures>,
    radiance_cache: HashMap<CacheKey<RadianceKind>, RadianceMeasures>,
    /// The equal-time budget: given, or `pc`'s render time at the equal spp.
    budget_s: Option<f64>,
    /// `pc`'s relMSE at the equal spp.
    pc_relmse: Option<f64>,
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
    /// A bar over `len` (map, method) pairs, drawn when `shown`.
    fn new(len: usize, shown: bool) -> Progress {
        let bar = if shown {
            let b = ProgressBar::new(len as u64);
            if let Ok(style) = ProgressStyle::with_template(
                "{spinner} [{elapsed_precise}] {bar:30} {pos}/{len} {msg}",
            ) {
                b.set_style(style);
            }
            b.enable_steady_tick(std::time::Duration::from_millis(200));
            b
        } else {
            ProgressBar::hidden()
        };
        Progress {
            bar,
            log: Mutex::new(Vec::new()),
        }
    }

    /// Each step with its duration (until the next step or `end`), in order.
    fn durations(&self, end: Instant) -> Vec<StepTime> {
        let log = self.log.lock().unwrap_or_else(|e| e.into_inner());
        log.iter()
            .enumerate()
            .map(|(i, (msg, t))| {
                let next = log.get(i + 1).map_or(end, |n| n.1);
                StepTime {
                    step: msg.clone(),
                    seconds: next.duration_since(*t).as_secs_f64(),
                }
            })
            .collect()
    }
}

impl MapContext<'_> {
    /// Evaluates one method (with `model` for a neural one) on this map into `row` and `art`.
    fn evaluate(
        &self,
        state: &mut MapState,
        spec: &MethodSpec,
        model: Option<&ModelInfo>,
        art: &mut MethodArtifacts,
        row: &mut Row,
    ) -> Result<()> {
        let label = row.method.clone();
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
        self.fit_approximations(spec, &label, inputs)?;
        let built = self.build(spec, &label, inputs)?;
        self.cost(spec, model, &built).record(row);
        let model_name = model.map_or("", |m| m.name.as_str());
        let cache = &mut state.sampler_cache;
        self.sampler_measures(cache, spec, model_name, &label, &*built.sampler)?
            .record(row, art);
        let cache = &mut state.radiance_cache;
        self.radiance_measures(cache, spec, model_name, &label, &*built.radiance)?
            .record(row, art);
        self.render(state, spec, &label, inputs, built, row, art)
    }

    /// Fits the approximations the method uses first, so that their time is counted once.
    fn fit_approximations(
        &self,
        spec: &MethodSpec,
        label: &str,
        inputs: &dyn Inputs,
    ) -> Result<()> {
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
        Ok(())
    }

    /// Builds the sampler (timed) and the radiance source.
    fn build(&self, spec: &MethodSpec, label: &str, inputs: &dyn Inputs) -> Result<Built> {
        step(self.bar, format!("{}: {label}: building", self.name));
        let t = Instant::now();
        let sampler = build_sampler_with(spec.sampler, inputs, &spec.sampler_options)?;
        let compensated = build_compensated(spec, inputs)?;
        let sampler_build_s = t.elapsed().as_secs_f64();
        let radiance = build_radiance(spec.radiance, inputs, &spec.radiance_options)?;
        Ok(Built {
            sampler,
            compensated,
            radiance,
            sampler_build_s,
        })
    }

    /// Build (or fit, or training) time and memory of the method.
    fn cost(&self, spec: &MethodSpec, model: Option<&ModelInfo>, built: &Built) -> Cost {
        let mut build = built.sampler_build_s;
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
        let mut memory = built.sampler.memory_bytes().map(|b| b as u64);
        if let (Some(m), Some(c)) = (memory, &built.compensated) {
            memory = c.memory_bytes().map(|b| m + b as u64);
        }
        let rmem = built.radiance.memory_bytes().map(|b| b as u64);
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
        Cost {
            build_s: build,
            sampler_memory_bytes: memory,
            radiance_memory_bytes: rmem,
        }
    }

    /// The sampler's speed, distribution metrics and density picture, measured once per
    /// sampler (`neural` and `neural/image` sample alike).
    fn sampler_measures(
        &self,
        cache: &mut HashMap<CacheKey<SamplerKind>, SamplerMeasures>,
        spec: &MethodSpec,
        model_name: &str,
        label: &str,
        sampler: &dyn EnvSampler,
    ) -> Result<SamplerMeasures> {
        let key = (
            spec.sampler,
            spec.sampler_options.sh_bands,
            spec.sampler_options.sg_lobes,
            model_name.to_string(),
        );
        if let Some(m) = cache.get(&key) {
            return Ok(m.clone());
        }
        step(self.bar, format!("{}: {label}: timing", self.name));
        let (sample_mps, pdf_mps) = speed::sampler_rates(sampler, self.cfg.speed_time_s)?;
        step(self.bar, format!("{}: {label}: densities", self.name));
        let probs = cell_probabilities(sampler, self.map.width(), self.map.height())?;
        let dist = distribution_metrics(&probs, &self.weights)?;
        let (pw, ph) = PDF_PICTURE;
        let grid = density_grid(sampler, pw, ph)?;
        let m = SamplerMeasures {
            sample_mps,
            pdf_mps,
            dist,
            pdf_png: pictures::density_png(&grid, pw, ph, self.pdf_range)?,
        };
        cache.insert(key, m.clone());
        Ok(m)
    }

    /// The radiance source's speed and reconstruction, measured once per source (`neural` and
    /// `pc/neural` have the same radiance).
    fn radiance_measures(
        &self,
        cache: &mut HashMap<CacheKey<RadianceKind>, RadianceMeasures>,
        spec: &MethodSpec,
        model_name: &str,
        label: &str,
        radiance: &dyn EnvRadiance,
    ) -> Result<RadianceMeasures> {
        let key = (
            spec.radiance,
            spec.radiance_options.sh_bands,
            spec.radiance_options.sg_lobes,
            model_name.to_string(),
        );
        if let Some(m) = cache.get(&key) {
            return Ok(m.clone());
        }
        step(self.bar, format!("{}: {label}: timing radiance", self.name));
        let radiance_mps = speed::radiance_rate(radiance, self.cfg.speed_time_s)?;
        // Reconstruction (not for image radiance: that is the reference itself).
        let recon = if spec.radiance != RadianceKind::Image {
            step(self.bar, format!("{}: {label}: reconstruction", self.name));
            Some(self.reconstruction(radiance)?)
        } else {
            None
        };
        let m = RadianceMeasures {
            radiance_mps,
            recon,
        };
        cache.insert(key, m.clone());
        Ok(m)
    }

    /// The radiance at the reconstruction size against the map's.
    fn reconstruction(&self, radiance: &dyn EnvRadiance) -> Result<Reconstruction> {
        let (w, h) = self.cfg.recon_size;
        let rec = reconstruct(radiance, w, h)?;
        let r = &self.recon_ref;
        Ok(Reconstruction {
            psnr: metrics::psnr_tonemapped(&rec, r, 1.0, None)?,
            psnr_hdr: metrics::psnr_hdr(&rec, r, None)?,
            ssim: metrics::ssim(&rec, r, 1.0, None)?,
            flip: metrics::flip(&rec, r, 1.0, None)?.0,
            png: pictures::picture_png(&rec, 1.0)?,
        })
    }

    /// With a scene: the render at the equal spp, then the one at equal time.
    #[allow(clippy::too_many_arguments)]
    fn render(
        &self,
        state: &mut MapState,
        spec: &MethodSpec,
        label: &str,
        inputs: &dyn Inputs,
        built: Built,
        row: &mut Row,
        art: &mut MethodArtifacts,
    ) -> Result<()> {
        let (Some(plan), Some(scene), Some(reference)) = (
            self.cfg.render.as_ref(),
            state.scene.as_mut(),
            self.reference.as_ref(),
        ) else {
            return Ok(());
        };
        let mut r = Renders {
            ctx: self,
            scene,
            reference,
            spp: plan.spp,
            label,
        };
        let eq = r.equal_spp(built, row, art)?;
        if spec.is_reference() {
            state.pc_relmse.get_or_insert(eq.relmse);
            state.budget_s.get_or_insert(eq.wall_s);
        }
        let budget = state.budget_s.unwrap_or(eq.wall_s);
        r.equal_time(spec, inputs, &eq, budget, row)
    }
}

/// A method's renders of one map's scene, against the reference.
struct Renders<'r, 'a> {
    ctx: &'r MapContext<'a>,
    scene: &'r mut MapScene,
    reference: &'r Picture,
    /// The equal spp.
    spp: u32,
    label: &'r str,
}

impl Renders<'_, '_> {
    fn mask(&self) -> Option<&[bool]> {
        if self.ctx.cfg.mask_background {
            self.ctx.mask.as_deref()
        } else {
            None
        }
    }

    /// The render at the equal spp and its errors against the reference.
    fn equal_spp(
        &mut self,
        built: Built,
        row: &mut Row,
        art: &mut MethodArtifacts,
    ) -> Result<EqualSpp> {
        let ctx = self.ctx;
        step(
            ctx.bar,
            format!("{}: {}: render {} spp", ctx.name, self.label, self.spp),
        );
        let eq = self.scene.render(
            built.sampler,
            built.compensated,
            built.radiance,
            self.spp,
            0,
            false,
        )?;
        let (reference, mask) = (self.reference, self.mask());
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
        Ok(EqualSpp {
            relmse: rel,
            wall_s: eq.wall_s,
            spp: eq.spp,
        })
    }

    /// Equal time: the spp that fits `budget` seconds at this method's measured speed, rendered
    /// (with a new sampler and radiance) unless that is the equal spp.
    fn equal_time(
        self,
        spec: &MethodSpec,
        inputs: &dyn Inputs,
        eq: &EqualSpp,
        budget: f64,
        row: &mut Row,
    ) -> Result<()> {
        let spp_t = ((self.spp as f64 * budget / eq.wall_s.max(1e-6)).round() as u32)
            .clamp(1, self.spp.saturating_mul(64).max(1));
        let (rel_t, wall_t) = if spp_t == eq.spp {
            (eq.relmse, eq.wall_s)
        } else {
            let ctx = self.ctx;
            step(
                ctx.bar,
                format!(
                    "{}: {}: render {spp_t} spp (equal time)",
                    ctx.name, self.label
                ),
            );
            let sampler = build_sampler_with(spec.sampler, inputs, &spec.sampler_options)?;
            let compensated = build_compensated(spec, inputs)?;
            let radiance = build_radiance(spec.radiance, inputs, &spec.radiance_options)?;
            let r = self
                .scene
                .render(sampler, compensated, radiance, spp_t, 0, false)?;
            (
                metrics::relmse(&r.picture, self.reference, self.mask())?,
                r.wall_s,
            )
        };
        row.render_relmse_equal_time = Some(rel_t);
        row.render_spp_equal_time = Some(spp_t);
        row.render_s_equal_time = Some(wall_t);
        row.efficiency = Some(1.0 / (rel_t * wall_t).max(1e-300));
        Ok(())
    }
}

/// The compensated sampler of a spec with MIS compensation: the spec's sampler built from
/// `max(Y - c, 0)`, `c` the map's mean luminance; `None` without compensation or where that map
/// is zero everywhere (the full distribution is used then, as in the renderer).
fn build_compensated(
    spec: &MethodSpec,
    inputs: &dyn Inputs,
) -> Result<Option<Box<dyn EnvSampler>>> {
    use nenv_core::compensation::compensated_map;
    if !spec.compensation.applies(spec.sampler) {
        return Ok(None);
    }
    let map = inputs.map("compensation")?;
    let Some(c) = spec.compensation.level(&map, spec.sampler) else {
        return Ok(None);
    };
    match compensated_map(&map, c) {
        None => Ok(None),
        Some(m) => Ok(Some(build_sampler_with(
            spec.sampler,
            &nenv_core::Loaded::map(m),
            &spec.sampler_options,
        )?)),
    }
}

/// A method's build time and memory.
struct Cost {
    build_s: f64,
    sampler_memory_bytes: Option<u64>,
    radiance_memory_bytes: Option<u64>,
}

impl Cost {
    fn record(&self, row: &mut Row) {
        row.sampler_memory_bytes = self.sampler_memory_bytes;
        row.memory_bytes = match (self.sampler_memory_bytes, self.radiance_memory_bytes) {
            (Some(a), Some(b)) => Some(a + b),
            _ => None,
        };
        row.build_s = Some(self.build_s);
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
    methods.sort_by_key(|m| !m.is_reference());
    let bar = Progress::new(cfg.maps.len() * methods.len(), cfg.progress);
    let mut first_ok_map: Option<(String, Arc<EnvMap>)> = None;
    for map_path in &cfg.maps {
        if let Some(map) = evaluate_map(cfg, map_path, &methods, &bar, &mut report) {
            first_ok_map.get_or_insert(map);
        }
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

/// Evaluates every method on one map into `report`; returns the map's name and the map when
/// it loaded.
fn evaluate_map(
    cfg: &EvalConfig,
    map_path: &Path,
    methods: &[MethodSpec],
    bar: &Progress,
    report: &mut Report,
) -> Option<(String, Arc<EnvMap>)> {
    let name = map_path
        .file_name()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_else(|| map_path.display().to_string());
    step(bar, format!("{name}: loading"));
    let Prepared {
        ctx,
        mut state,
        mut warnings,
        models,
    } = match prepare_map(cfg, map_path, &name, bar) {
        Ok(x) => x,
        Err(e) => {
            report.rows.push(Row::failed(&name, "-", &e.to_string()));
            report.warnings.push(format!("{}: {e}", map_path.display()));
            bar.bar.inc(methods.len() as u64);
            return None;
        }
    };
    report.warnings.append(&mut warnings);
    let mut art = map_artifacts(&ctx);
    for spec in methods {
        for model in model_variants(spec, &models) {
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
            } else if let Err(e) = ctx.evaluate(&mut state, spec, model, &mut ma, &mut row) {
                row.error = Some(e.to_string());
            }
            art.methods.push(ma);
            report.rows.push(row);
        }
        bar.bar.inc(1);
    }
    if let (Some(tol_ref), Some(_)) = (state.pc_relmse, ctx.reference.as_ref()) {
        report.pc_relmse.insert(name.clone(), tol_ref);
    }
    report.budget_s.insert(name.clone(), state.budget_s);
    report.artifacts.push(art);
    Some((name, ctx.map.clone()))
}

/// The models a method runs with: each of the map's models for a neural method (`None`, an
/// error row, when there is none), no model otherwise.
fn model_variants<'m>(spec: &MethodSpec, models: &'m [ModelInfo]) -> Vec<Option<&'m ModelInfo>> {
    if spec.needs_model() && !models.is_empty() {
        models.iter().map(Some).collect()
    } else {
        vec![None]
    }
}

/// The map's own pictures: the map, the reference render and the exact density.
fn map_artifacts(ctx: &MapContext) -> Artifacts {
    let pc = nenv_core::tabular::PiecewiseConstant2D::new(&ctx.map);
    let (pw, ph) = PDF_PICTURE;
    Artifacts {
        map: ctx.name.clone(),
        recon_png: pictures::picture_png(&ctx.recon_ref, 1.0).ok(),
        reference_render_png: ctx
            .reference
            .as_ref()
            .and_then(|r| pictures::picture_png(r, 1.0).ok()),
        reference_pdf_png: density_grid(&pc, pw, ph)
            .ok()
            .and_then(|g| pictures::density_png(&g, pw, ph, ctx.pdf_range).ok()),
        methods: Vec::new(),
    }
}

/// A map ready for its methods, with the warnings about its models and the models.
struct Prepared<'a> {
    ctx: MapContext<'a>,
    state: MapState,
    warnings: Vec<String>,
    models: Vec<ModelInfo>,
}

/// Loads a map and everything its methods are measured against: its models, the
/// reconstruction reference, the density pictures' range and, with a scene, the scene and its
/// reference render.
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
    let pdf_range = density_range(&map)?;
    let (scene, mask, reference) = match &cfg.render {
        None => (None, None, None),
        Some(plan) => {
            let (scene, mask, reference) = scene_and_reference(plan, path, &sha, &map, name, bar)?;
            (Some(scene), Some(mask), Some(reference))
        }
    };
    let inputs = MethodInputs::new()
        .with_map(map.clone())
        .with_names(InputNames {
            model: "a trained model of this map".into(),
            ..InputNames::default()
        });
    Ok(Prepared {
        ctx: MapContext {
            cfg,
            name: name.to_string(),
            map,
            weights,
            recon_ref,
            pdf_range,
            mask,
            reference,
            inputs,
            bar,
        },
        state: MapState {
            scene,
            sampler_cache: HashMap::new(),
            radiance_cache: HashMap::new(),
            budget_s: cfg.budget_s,
            pc_relmse: None,
        },
        warnings,
        models,
    })
}

/// Range of the density pictures: the exact density's 1st percentile to its peak.
fn density_range(map: &EnvMap) -> Result<(f32, f32)> {
    let pc = nenv_core::tabular::PiecewiseConstant2D::new(map);
    let mut g: Vec<f32> = density_grid(&pc, PDF_PICTURE.0, PDF_PICTURE.1)?
        .into_iter()
        .filter(|p| *p > 0.0 && p.is_finite())
        .collect();
    g.sort_by(|a, b| a.partial_cmp(b).unwrap_or(std::cmp::Ordering::Equal));
    let peak = g.last().copied().unwrap_or(1.0);
    let low = g.get(g.len() / 100).copied().unwrap_or(peak * 1e-4);
    Ok((low.min(peak * 0.5), peak))
}

/// The scene lit by the map, its foreground mask and the reference render (`pc` at the
/// reference spp), read from the cache or rendered and kept there.
fn scene_and_reference(
    plan: &RenderPlan,
    path: &Path,
    sha: &str,
    map: &Arc<EnvMap>,
    name: &str,
    bar: &Progress,
) -> Result<(MapScene, Vec<bool>, Picture)> {
    let mut scene = MapScene::load(plan, path)?;
    let mask = scene.foreground_mask();
    let key = scene.reference_key(sha, plan.reference_spp);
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
            let out = scene.render(s, None, r, plan.reference_spp, REFERENCE_SEED_OFFSET, false)?;
            write_reference(&file, &out.picture)?;
            out.picture
        }
    };
    Ok((scene, mask, reference))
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
                out.push(ScaleRow::failed(w, h, "-", None, &e.to_string()));
                continue;
            }
        };
        for &kind in SamplerKind::TABULAR.iter() {
            out.push(scale_row(cfg, &scaled, kind));
        }
        // The models' flows: same size and speed at every resolution of the map. The memory is
        // the flow's own (its graphs), not the image that `neural/image` also holds: the scale
        // rows compare samplers.
        for r in rows.iter().filter(|r| {
            r.map == name
                && r.sampler == Some(SamplerKind::Neural)
                && r.radiance == Some(RadianceKind::Image)
        }) {
            out.push(ScaleRow {
                width: w,
                height: h,
                method: r.method.clone(),
                sampler: r.sampler,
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

/// One exact sampler on the resampled map: build time, memory and speed.
fn scale_row(cfg: &EvalConfig, map: &Arc<EnvMap>, kind: SamplerKind) -> ScaleRow {
    let (w, h) = (map.width(), map.height());
    let inputs = nenv_core::Loaded::map(map.clone());
    let t = Instant::now();
    let built = nenv_core::build_sampler(kind, &inputs);
    let build_s = t.elapsed().as_secs_f64();
    match built.and_then(|s| {
        let (a, b) = speed::sampler_rates(&*s, cfg.speed_time_s)?;
        Ok((s.memory_bytes(), a, b))
    }) {
        Ok((mem, a, b)) => ScaleRow {
            width: w,
            height: h,
            method: kind.name().to_string(),
            sampler: Some(kind),
            memory_bytes: mem.map(|m| m as u64),
            build_s: Some(build_s),
            sample_mps: Some(a),
            pdf_mps: Some(b),
            error: None,
        },
        Err(e) => ScaleRow::failed(w, h, kind.name(), Some(kind), &e.to_string()),
    }
}
