//! The report: rows, summaries, the paper-style tables and the recommendation, written as
//! `report.json`, `report.md`, `index.html` and PNG plots.

use crate::methods::MethodSpec;
use crate::runner::{EvalConfig, BIAS_BLOCK};
use crate::{html, plot, EvalError, Result};
use serde::Serialize;
use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

/// One (map, method) row. Every measure is optional: `None` where it does not apply (no scene,
/// image radiance has no reconstruction error) or where the method failed (`error` says why).
/// Rates are millions per second on one thread at the tile batch (625).
#[derive(Clone, Debug, Default, Serialize)]
pub struct Row {
    pub map: String,
    pub method: String,
    pub sampler: String,
    pub radiance: String,
    pub model: Option<String>,
    /// Sampler and radiance together.
    pub memory_bytes: Option<u64>,
    /// The sampler's own memory (for a neural sampler: its flow's graphs).
    pub sampler_memory_bytes: Option<u64>,
    /// Table build, fit or training time (seconds).
    pub build_s: Option<f64>,
    pub sample_mps: Option<f64>,
    pub pdf_mps: Option<f64>,
    pub radiance_mps: Option<f64>,
    /// KL(F||I) on the map's pixel grid.
    pub kl: Option<f64>,
    /// KL(I||F) on the map's pixel grid.
    pub kl_if: Option<f64>,
    /// Chi-square distance on the map's pixel grid.
    pub chi2: Option<f64>,
    /// Reconstruction PSNR (tone-mapped, the paper's protocol), dB.
    pub psnr_db: Option<f64>,
    /// Reconstruction PSNR of linear values, peak = the map's largest value, dB.
    pub psnr_hdr_db: Option<f64>,
    pub ssim: Option<f64>,
    pub flip: Option<f64>,
    pub render_relmse_equal_spp: Option<f64>,
    /// Bias measure: relMSE of the 8x8 block means of the equal-spp render against the
    /// reference's ([`crate::metrics::block_relmse`]).
    pub render_bias_equal_spp: Option<f64>,
    pub render_psnr_equal_spp: Option<f64>,
    pub render_ssim_equal_spp: Option<f64>,
    pub render_flip_equal_spp: Option<f64>,
    pub render_s_equal_spp: Option<f64>,
    /// Render wall time per camera sample at the equal spp, microseconds.
    pub render_us_per_sample: Option<f64>,
    pub render_relmse_equal_time: Option<f64>,
    pub render_spp_equal_time: Option<u32>,
    pub render_s_equal_time: Option<f64>,
    /// `1 / (relMSE x seconds)` at equal time.
    pub efficiency: Option<f64>,
    pub error: Option<String>,
}

impl Row {
    pub fn new(map: &str, label: &str, spec: &MethodSpec, model: Option<String>) -> Row {
        Row {
            map: map.into(),
            method: label.into(),
            sampler: spec.sampler.name().into(),
            radiance: spec.radiance.name().into(),
            model,
            ..Row::default()
        }
    }

    pub fn failed(map: &str, method: &str, error: &str) -> Row {
        Row {
            map: map.into(),
            method: method.into(),
            error: Some(error.into()),
            ..Row::default()
        }
    }
}

/// One row of the scale study.
#[derive(Clone, Debug, Default, Serialize)]
pub struct ScaleRow {
    pub width: usize,
    pub height: usize,
    pub method: String,
    pub memory_bytes: Option<u64>,
    pub build_s: Option<f64>,
    pub sample_mps: Option<f64>,
    pub pdf_mps: Option<f64>,
    pub error: Option<String>,
}

impl ScaleRow {
    pub fn failed(width: usize, height: usize, method: &str, error: &str) -> ScaleRow {
        ScaleRow {
            width,
            height,
            method: method.into(),
            error: Some(error.into()),
            ..ScaleRow::default()
        }
    }
}

/// Pictures of one method on one map (PNG bytes), for the HTML page.
#[derive(Clone, Debug, Default)]
pub struct MethodArtifacts {
    pub method: String,
    pub recon_png: Option<Vec<u8>>,
    pub pdf_png: Option<Vec<u8>>,
    pub render_png: Option<Vec<u8>>,
    pub flip_png: Option<Vec<u8>>,
}

/// Pictures of one map.
#[derive(Clone, Debug, Default)]
pub struct Artifacts {
    pub map: String,
    pub recon_png: Option<Vec<u8>>,
    pub reference_render_png: Option<Vec<u8>>,
    pub reference_pdf_png: Option<Vec<u8>>,
    pub methods: Vec<MethodArtifacts>,
}

/// One step of the evaluation and its wall time (the progress bar's messages, timed).
#[derive(Clone, Debug, Serialize)]
pub struct StepTime {
    pub step: String,
    pub seconds: f64,
}

/// The settings a report was made with (in report.json).
#[derive(Clone, Debug, Serialize)]
pub struct Settings {
    pub maps: Vec<String>,
    pub methods: Vec<String>,
    pub scene: Option<String>,
    pub render_size: Option<[u32; 2]>,
    pub spp: Option<u32>,
    pub reference_spp: Option<u32>,
    pub budget_s: Option<f64>,
    pub recon_size: [usize; 2],
    pub mask_background: bool,
    pub tolerance: f64,
    pub threads: usize,
    pub machine: String,
}

/// The recommendation for one map and scene.
#[derive(Clone, Debug, Serialize)]
pub struct Recommendation {
    pub map: String,
    pub scene: String,
    /// relMSE at equal spp allowed: `(1 + tolerance)` times that of `pc`.
    pub max_relmse: f64,
    /// `pc`'s bias measure (8x8 block relMSE at equal spp): pc is unbiased, so this is what
    /// noise alone leaves in the block means (its own and the reference's).
    pub pc_bias: f64,
    pub fastest: Option<String>,
    pub fastest_us_per_sample: Option<f64>,
    pub smallest: Option<String>,
    pub smallest_bytes: Option<u64>,
    pub most_efficient: Option<String>,
    pub within_tolerance: Vec<String>,
    /// Methods that fail the bias test ([`bias_bar`]): never recommended, however low their
    /// noise.
    pub bias_above_bar: Vec<String>,
}

/// Everything `nenv eval` measured.
#[derive(Debug, Serialize)]
pub struct Report {
    pub settings: Settings,
    pub rows: Vec<Row>,
    pub scale_map: Option<String>,
    pub scale: Vec<ScaleRow>,
    pub recommendations: Vec<Recommendation>,
    pub warnings: Vec<String>,
    /// relMSE of `pc` at the equal spp, per map (the tolerance's reference).
    pub pc_relmse: BTreeMap<String, f64>,
    /// The equal-time budget used per map.
    pub budget_s: BTreeMap<String, Option<f64>>,
    pub wall_s: f64,
    /// Every step with its wall time, in order.
    pub steps: Vec<StepTime>,
    #[serde(skip)]
    pub artifacts: Vec<Artifacts>,
}

/// A short description of the machine (CPU model and core count).
pub fn machine() -> String {
    let cpu = std::fs::read_to_string("/proc/cpuinfo")
        .ok()
        .and_then(|t| {
            t.lines()
                .find(|l| l.starts_with("model name"))
                .and_then(|l| l.split(':').nth(1))
                .map(|s| s.trim().to_string())
        })
        .unwrap_or_else(|| std::env::consts::ARCH.to_string());
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    format!("{cpu}, {cores} cores")
}

impl Report {
    pub fn new(cfg: &EvalConfig) -> Report {
        let r = cfg.render.as_ref();
        Report {
            settings: Settings {
                maps: cfg.maps.iter().map(|p| p.display().to_string()).collect(),
                methods: cfg.methods.iter().map(|m| m.label.clone()).collect(),
                scene: r.map(|r| r.scene.display().to_string()),
                render_size: r.and_then(|r| r.size.map(|(w, h)| [w, h])),
                spp: r.map(|r| r.spp),
                reference_spp: r.map(|r| r.reference_spp),
                budget_s: cfg.budget_s,
                recon_size: [cfg.recon_size.0, cfg.recon_size.1],
                mask_background: cfg.mask_background,
                tolerance: cfg.tolerance,
                threads: r.map_or(0, |r| r.threads),
                machine: machine(),
            },
            rows: Vec::new(),
            scale_map: None,
            scale: Vec::new(),
            recommendations: Vec::new(),
            warnings: Vec::new(),
            pc_relmse: BTreeMap::new(),
            budget_s: BTreeMap::new(),
            wall_s: 0.0,
            steps: Vec::new(),
            artifacts: Vec::new(),
        }
    }

    /// Derives the recommendations from the rows.
    pub fn finish(&mut self) {
        let Some(scene) = self.settings.scene.clone() else {
            return;
        };
        let tol = self.settings.tolerance;
        for (map, &pc) in &self.pc_relmse {
            let max_relmse = pc * (1.0 + tol);
            let rendered = || {
                self.rows
                    .iter()
                    .filter(|r| &r.map == map && r.error.is_none())
                    .filter(|r| r.render_relmse_equal_spp.is_some())
            };
            let pc_bias = rendered()
                .find(|r| r.sampler == "pc" && r.radiance == "image")
                .and_then(|r| r.render_bias_equal_spp)
                .unwrap_or(f64::NAN);
            let unbiased = |r: &&Row| match (r.render_bias_equal_spp, r.render_relmse_equal_spp) {
                (Some(b), Some(e)) => b <= bias_bar(pc_bias, pc, e),
                _ => false,
            };
            let bias_above_bar: Vec<String> = rendered()
                .filter(|r| !unbiased(r))
                .map(|r| r.method.clone())
                .collect();
            let ok: Vec<&Row> = rendered()
                .filter(unbiased)
                .filter(|r| r.render_relmse_equal_spp.is_some_and(|e| e <= max_relmse))
                .collect();
            let fastest = ok
                .iter()
                .filter(|r| r.render_us_per_sample.is_some())
                .min_by(|a, b| {
                    a.render_us_per_sample
                        .partial_cmp(&b.render_us_per_sample)
                        .unwrap_or(std::cmp::Ordering::Equal)
                });
            let smallest = ok
                .iter()
                .filter(|r| r.memory_bytes.is_some())
                .min_by_key(|r| r.memory_bytes);
            // Efficiency trades noise for time, so a noisier method may win it; a biased one
            // may not (its error does not fall with more samples).
            let efficient = rendered()
                .filter(unbiased)
                .filter(|r| r.efficiency.is_some())
                .max_by(|a, b| {
                    a.efficiency
                        .partial_cmp(&b.efficiency)
                        .unwrap_or(std::cmp::Ordering::Equal)
                });
            self.recommendations.push(Recommendation {
                map: map.clone(),
                scene: scene.clone(),
                max_relmse,
                pc_bias,
                fastest: fastest.map(|r| r.method.clone()),
                fastest_us_per_sample: fastest.and_then(|r| r.render_us_per_sample),
                smallest: smallest.map(|r| r.method.clone()),
                smallest_bytes: smallest.and_then(|r| r.memory_bytes),
                most_efficient: efficient.map(|r| r.method.clone()),
                within_tolerance: ok.iter().map(|r| r.method.clone()).collect(),
                bias_above_bar,
            });
        }
    }

    pub fn to_json(&self) -> String {
        serde_json::to_string_pretty(self).unwrap_or_else(|e| format!("{{\"error\": \"{e}\"}}"))
    }

    /// Writes `report.json`, `report.md`, `index.html` and `plots/*.png` into `dir`. Returns the
    /// paths written.
    pub fn write(&self, dir: &Path, command: &str) -> Result<Vec<PathBuf>> {
        std::fs::create_dir_all(dir)
            .map_err(|e| EvalError::Core(nenv_core::NenvError::io(dir, e)))?;
        let plots = plot::plots(self)?;
        let mut written = Vec::new();
        let mut put = |name: &str, bytes: &[u8]| -> Result<()> {
            let p = dir.join(name);
            if let Some(parent) = p.parent() {
                std::fs::create_dir_all(parent)
                    .map_err(|e| EvalError::Core(nenv_core::NenvError::io(parent, e)))?;
            }
            nenv_core::io::write_bytes(&p, bytes)?;
            written.push(p);
            Ok(())
        };
        for (name, png) in &plots {
            put(&format!("plots/{name}"), png)?;
        }
        put("report.json", self.to_json().as_bytes())?;
        put("report.md", self.to_markdown(command).as_bytes())?;
        put("index.html", html::page(self, &plots, command).as_bytes())?;
        Ok(written)
    }

    /// The report as Markdown tables.
    pub fn to_markdown(&self, command: &str) -> String {
        let mut s = String::new();
        let _ = writeln!(s, "# nenv evaluation\n");
        let _ = writeln!(s, "Command: `{command}`  ");
        let _ = writeln!(s, "Machine: {}  ", self.settings.machine);
        let _ = writeln!(s, "Wall time: {:.0} s\n", self.wall_s);
        s.push_str(&self.settings_md());
        for map in self.maps() {
            let _ = writeln!(s, "\n## {map}\n");
            s.push_str(&rows_table(self.rows.iter().filter(|r| r.map == map)));
        }
        if self.maps().len() > 1 {
            let _ = writeln!(s, "\n## Mean and standard deviation over the maps\n");
            s.push_str(&self.summary_table());
        }
        let _ = writeln!(s, "\n## Paper-style tables\n");
        s.push_str(&self.paper_tables());
        if !self.scale.is_empty() {
            s.push_str(&self.scale_md());
        }
        if !self.recommendations.is_empty() {
            s.push_str(&self.recommendation_md());
        }
        if !self.steps.is_empty() {
            s.push_str(&self.steps_md());
        }
        if !self.warnings.is_empty() {
            let _ = writeln!(s, "\n## Warnings\n");
            for w in &self.warnings {
                let _ = writeln!(s, "- {w}");
            }
        }
        s
    }

    pub fn maps(&self) -> Vec<String> {
        let mut out: Vec<String> = Vec::new();
        for r in &self.rows {
            if !out.contains(&r.map) {
                out.push(r.map.clone());
            }
        }
        out
    }

    fn settings_md(&self) -> String {
        let st = &self.settings;
        let mut s = String::new();
        let _ = writeln!(
            s,
            "Reconstructions at {}x{}, tone-mapped `clamp(x, 0, 1)^(1/2.2)` before PSNR, SSIM and FLIP (the paper's protocol); `psnr_hdr` is on linear values with the map's peak. Distributions on each map's pixel grid. Rates: {}. LPIPS is not measured (its network weights cannot be downloaded here).",
            st.recon_size[0], st.recon_size[1], crate::speed::EVAL_RULE
        );
        if let Some(scene) = &st.scene {
            let size = st
                .render_size
                .map(|[w, h]| format!("{w}x{h}"))
                .unwrap_or_else(|| "the scene's size".into());
            let _ = writeln!(
                s,
                "\nRenders: `{scene}` at {size}, {} spp (equal spp) against `pc` at {} spp (reference, other seed){}; equal time = the wall time `pc` takes at {} spp{}. relMSE = mean (x - r)^2 / (r^2 + 0.01); bias = the same relMSE between {b}x{b} pixel-block means (noise averages out in a block mean, bias does not).",
                st.spp.unwrap_or(0),
                st.reference_spp.unwrap_or(0),
                if st.mask_background { ", background masked" } else { "" },
                st.spp.unwrap_or(0),
                st.budget_s.map(|b| format!(" (here given: {b} s)")).unwrap_or_default(),
                b = BIAS_BLOCK
            );
        }
        s
    }

    fn summary_table(&self) -> String {
        let mut methods: Vec<String> = Vec::new();
        for r in &self.rows {
            if r.method != "-" && !methods.contains(&r.method) {
                methods.push(r.method.clone());
            }
        }
        let mut s = String::from(
            "| method | maps | memory | build s | sample M/s | pdf M/s | KL(F\\|\\|I) | PSNR dB | SSIM | FLIP | relMSE equal spp | relMSE equal time |\n|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|\n",
        );
        for m in methods {
            let rows: Vec<&Row> = self
                .rows
                .iter()
                .filter(|r| r.method == m && r.error.is_none())
                .collect();
            let ms = |f: &dyn Fn(&Row) -> Option<f64>, digits: usize| {
                mean_std(rows.iter().filter_map(|r| f(r)), digits)
            };
            let _ = writeln!(
                s,
                "| {m} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} |",
                rows.len(),
                rows.iter()
                    .filter_map(|r| r.memory_bytes)
                    .max()
                    .map(bytes)
                    .unwrap_or_else(|| "-".into()),
                ms(&|r| r.build_s, 2),
                ms(&|r| r.sample_mps, 2),
                ms(&|r| r.pdf_mps, 2),
                ms(&|r| r.kl, 4),
                ms(&|r| r.psnr_db, 2),
                ms(&|r| r.ssim, 3),
                ms(&|r| r.flip, 3),
                ms(&|r| r.render_relmse_equal_spp, 4),
                ms(&|r| r.render_relmse_equal_time, 4),
            );
        }
        s
    }

    fn paper_tables(&self) -> String {
        let mut s = String::new();
        // Table 1: compression.
        let _ = writeln!(
            s,
            "Table 1 (radiance compression, reconstructions at {}x{}, tone-mapped; mean and std over the maps). The paper's means over its 32 maps: SH 13.68 dB / 0.276 / 0.505, SG 20.54 dB / 0.559 / 0.248, NEnv C 30.65 dB / 0.873 / 0.062 (PSNR / SSIM / FLIP).\n",
            self.settings.recon_size[0], self.settings.recon_size[1]
        );
        s.push_str("| representation | maps | PSNR dB | SSIM | FLIP | LPIPS |\n|---|---:|---:|---:|---:|---|\n");
        let mut groups: Vec<(String, Vec<&Row>)> = Vec::new();
        for r in self.rows.iter().filter(|r| r.psnr_db.is_some()) {
            let key = radiance_label(r);
            let entry = match groups.iter_mut().find(|g| g.0 == key) {
                Some(e) => e,
                None => {
                    groups.push((key.clone(), Vec::new()));
                    groups.last_mut().expect("just pushed")
                }
            };
            if !entry.1.iter().any(|x| x.map == r.map) {
                entry.1.push(r);
            }
        }
        for (k, rows) in &groups {
            let _ = writeln!(
                s,
                "| {k} | {} | {} | {} | {} | not measured |",
                rows.len(),
                mean_std(rows.iter().filter_map(|r| r.psnr_db), 2),
                mean_std(rows.iter().filter_map(|r| r.ssim), 3),
                mean_std(rows.iter().filter_map(|r| r.flip), 3)
            );
        }
        // Table 2: renders.
        if self.settings.scene.is_some() {
            let _ = writeln!(
                s,
                "\nTable 2 (renders at equal spp against the `pc` reference{}; mean and std over the maps). The paper (1920x1080, 32 spp, its own scene): F 37.97 dB, C 41.05 dB, F+C 35.16 dB; SH 21.77, SG 21.62.\n",
                if self.settings.mask_background { ", background masked" } else { "" }
            );
            s.push_str("| method | maps | PSNR dB | SSIM | FLIP | relMSE |\n|---|---:|---:|---:|---:|---:|\n");
            let mut methods: Vec<String> = Vec::new();
            for r in self
                .rows
                .iter()
                .filter(|r| r.render_psnr_equal_spp.is_some())
            {
                if !methods.contains(&r.method) {
                    methods.push(r.method.clone());
                }
            }
            for m in methods {
                let rows: Vec<&Row> = self
                    .rows
                    .iter()
                    .filter(|r| r.method == m && r.render_psnr_equal_spp.is_some())
                    .collect();
                let name = paper_label(&m);
                let _ = writeln!(
                    s,
                    "| {name} | {} | {} | {} | {} | {} |",
                    rows.len(),
                    mean_std(rows.iter().filter_map(|r| r.render_psnr_equal_spp), 2),
                    mean_std(rows.iter().filter_map(|r| r.render_ssim_equal_spp), 4),
                    mean_std(rows.iter().filter_map(|r| r.render_flip_equal_spp), 4),
                    mean_std(rows.iter().filter_map(|r| r.render_relmse_equal_spp), 5),
                );
            }
        }
        // Sampling speed.
        let _ = writeln!(
            s,
            "\nSampling speed (milliseconds per sample, one CPU thread, batch 625; mean and std over the maps). The paper: hierarchical 6.48e-2, piecewise-constant 1.12e-2 (CPU), NEnv F 6.83e-4 (GPU, batch 200000).\n"
        );
        s.push_str("| sampler | maps | ms per sample | ms per pdf | vs pc (sample) |\n|---|---:|---:|---:|---:|\n");
        let mut samplers: Vec<(String, Vec<&Row>)> = Vec::new();
        for r in self.rows.iter().filter(|r| r.sample_mps.is_some()) {
            let key = if r.sampler == "neural" {
                match &r.model {
                    Some(m) => format!("neural [{m}]"),
                    None => "neural".into(),
                }
            } else if r.radiance == r.sampler {
                r.method.clone()
            } else {
                r.sampler.clone()
            };
            let entry = match samplers.iter_mut().find(|g| g.0 == key) {
                Some(e) => e,
                None => {
                    samplers.push((key.clone(), Vec::new()));
                    samplers.last_mut().expect("just pushed")
                }
            };
            if !entry.1.iter().any(|x| x.map == r.map) {
                entry.1.push(r);
            }
        }
        let pc_ms = samplers
            .iter()
            .find(|g| g.0 == "pc")
            .map(|g| mean(g.1.iter().filter_map(|r| r.sample_mps.map(|m| 1e-3 / m))));
        for (k, rows) in &samplers {
            let ms: Vec<f64> = rows
                .iter()
                .filter_map(|r| r.sample_mps.map(|m| 1e-3 / m))
                .collect();
            let pdf: Vec<f64> = rows
                .iter()
                .filter_map(|r| r.pdf_mps.map(|m| 1e-3 / m))
                .collect();
            let ratio = match pc_ms {
                Some(p) if p > 0.0 => format!("{:.2}x", mean(ms.iter().copied()) / p),
                _ => "-".into(),
            };
            let _ = writeln!(
                s,
                "| {k} | {} | {} | {} | {ratio} |",
                rows.len(),
                mean_std_sci(ms.iter().copied()),
                mean_std_sci(pdf.iter().copied())
            );
        }
        s
    }

    /// The scale study's crossovers in words.
    pub fn scale_findings(&self) -> Vec<String> {
        let mut out = Vec::new();
        let widths: Vec<usize> = {
            let mut w: Vec<usize> = self.scale.iter().map(|r| r.width).collect();
            w.dedup();
            w
        };
        let models: Vec<&ScaleRow> = {
            let mut seen: Vec<&str> = Vec::new();
            self.scale
                .iter()
                .filter(|r| r.method.starts_with("neural"))
                .filter(|r| {
                    if seen.contains(&r.method.as_str()) {
                        false
                    } else {
                        seen.push(&r.method);
                        true
                    }
                })
                .collect()
        };
        for m in &models {
            let Some(mb) = m.memory_bytes else { continue };
            for tab in ["pc", "hier", "alias"] {
                let rows: Vec<&ScaleRow> = self
                    .scale
                    .iter()
                    .filter(|r| r.method == tab && r.error.is_none())
                    .collect();
                if rows.is_empty() {
                    continue;
                }
                let mem_cross = rows.iter().find(|r| r.memory_bytes.is_some_and(|b| b > mb));
                let first = rows[0];
                let mem = match mem_cross {
                    Some(r) if r.width == first.width => format!(
                        "`{tab}` needs more memory than `{}` ({}) already at {}x{} ({}, {:.0}x)",
                        m.method,
                        bytes(mb),
                        r.width,
                        r.height,
                        bytes(r.memory_bytes.unwrap_or(0)),
                        r.memory_bytes.unwrap_or(0) as f64 / mb as f64
                    ),
                    Some(r) => format!(
                        "`{tab}` needs more memory than `{}` ({}) from {}x{} on",
                        m.method,
                        bytes(mb),
                        r.width,
                        r.height
                    ),
                    None => format!(
                        "`{tab}` stays below `{}`'s {} up to {}x{}",
                        m.method,
                        bytes(mb),
                        rows.last().map_or(0, |r| r.width),
                        rows.last().map_or(0, |r| r.height)
                    ),
                };
                out.push(mem);
                if let Some(ms) = m.sample_mps {
                    let slower = rows.iter().find(|r| r.sample_mps.is_some_and(|s| s < ms));
                    let last = rows.last().expect("non-empty");
                    out.push(match slower {
                        Some(r) => format!(
                            "`{tab}` samples slower than `{}` ({:.2} M/s) from {}x{} on ({:.2} M/s)",
                            m.method,
                            ms,
                            r.width,
                            r.height,
                            r.sample_mps.unwrap_or(0.0)
                        ),
                        None => format!(
                            "no speed crossover up to {}x{}: `{tab}` still samples {:.1}x faster than `{}` there ({:.2} vs {:.2} M/s per thread)",
                            last.width,
                            last.height,
                            last.sample_mps.unwrap_or(0.0) / ms,
                            m.method,
                            last.sample_mps.unwrap_or(0.0),
                            ms
                        ),
                    });
                }
            }
        }
        if models.is_empty() && !widths.is_empty() {
            out.push("no model of this map was evaluated, so there is no crossover to show".into());
        }
        out
    }

    fn scale_md(&self) -> String {
        let mut s = format!(
            "\n## Scale study ({}, area-resampled)\n\n| size | method | memory | build s | sample M/s | pdf M/s |\n|---|---|---:|---:|---:|---:|\n",
            self.scale_map.clone().unwrap_or_default()
        );
        for r in &self.scale {
            let _ = writeln!(
                s,
                "| {}x{} | {} | {} | {} | {} | {} |{}",
                r.width,
                r.height,
                r.method,
                r.memory_bytes.map(bytes).unwrap_or_else(|| "-".into()),
                num(r.build_s, 3),
                num(r.sample_mps, 2),
                num(r.pdf_mps, 2),
                r.error
                    .as_ref()
                    .map(|e| format!(" error: {e}"))
                    .unwrap_or_default()
            );
        }
        s.push('\n');
        for f in self.scale_findings() {
            let _ = writeln!(s, "- {f}");
        }
        s
    }

    /// Where the time went: the total per kind of step (the words after the method in the
    /// progress message, sizes and spp dropped) and the ten longest steps.
    fn steps_md(&self) -> String {
        let mut kinds: Vec<(String, f64, usize)> = Vec::new();
        for st in &self.steps {
            let kind = step_kind(&st.step);
            match kinds.iter_mut().find(|k| k.0 == kind) {
                Some(k) => {
                    k.1 += st.seconds;
                    k.2 += 1;
                }
                None => kinds.push((kind, st.seconds, 1)),
            }
        }
        kinds.sort_by(|a, b| b.1.partial_cmp(&a.1).unwrap_or(std::cmp::Ordering::Equal));
        let mut s = format!(
            "\n## Time per step\n\nWall time {:.0} s. Per kind of step:\n\n| step | count | seconds | share |\n|---|---:|---:|---:|\n",
            self.wall_s
        );
        for (k, secs, n) in &kinds {
            let _ = writeln!(
                s,
                "| {k} | {n} | {secs:.1} | {:.0}% |",
                100.0 * secs / self.wall_s.max(1e-9)
            );
        }
        let mut longest: Vec<&StepTime> = self.steps.iter().collect();
        longest.sort_by(|a, b| {
            b.seconds
                .partial_cmp(&a.seconds)
                .unwrap_or(std::cmp::Ordering::Equal)
        });
        s.push_str("\nLongest steps:\n\n| step | seconds |\n|---|---:|\n");
        for st in longest.iter().take(10) {
            let _ = writeln!(s, "| {} | {:.1} |", st.step.replace('|', "/"), st.seconds);
        }
        s
    }

    fn recommendation_md(&self) -> String {
        let mut s = format!(
            "\n## Recommendation\n\n{}\n\n",
            tolerance_rule(self.settings.tolerance)
        );
        for r in &self.recommendations {
            let _ = writeln!(
                s,
                "- **{}** in `{}`: fastest per camera sample within tolerance: **{}**{}; smallest within tolerance: **{}**{}; lowest error for the time (efficiency, unbiased methods): **{}**. Within tolerance: {}. Bias test failed (pc's bias measure: {:.2e}): {}.",
                r.map,
                r.scene,
                r.fastest.clone().unwrap_or_else(|| "none".into()),
                r.fastest_us_per_sample
                    .map(|u| format!(" ({u:.2} us/sample)"))
                    .unwrap_or_default(),
                r.smallest.clone().unwrap_or_else(|| "none".into()),
                r.smallest_bytes.map(|b| format!(" ({})", bytes(b))).unwrap_or_default(),
                r.most_efficient.clone().unwrap_or_else(|| "none".into()),
                if r.within_tolerance.is_empty() {
                    "none".to_string()
                } else {
                    r.within_tolerance.join(", ")
                },
                r.pc_bias,
                if r.bias_above_bar.is_empty() {
                    "none".to_string()
                } else {
                    r.bias_above_bar.join(", ")
                }
            );
        }
        s
    }
}

/// The kind of a progress message: its last `: `-separated part without numbers, e.g.
/// `render spp (equal time)` of `noon.hdr: pc: render 80 spp (equal time)`.
fn step_kind(msg: &str) -> String {
    let last = msg.rsplit(": ").next().unwrap_or(msg);
    let last = if msg.starts_with("scale study") {
        "scale study"
    } else {
        last
    };
    last.split_whitespace()
        .filter(|w| !w.chars().any(|c| c.is_ascii_digit()))
        .collect::<Vec<_>>()
        .join(" ")
}

/// How far above the noise-only level a bias measure may be: block errors of exact samplers
/// differ by up to 1.25x on a 240x150 render and up to 2.5x on a 48x32 one (24 blocks).
pub const BIAS_FACTOR: f64 = 3.0;

/// The largest bias measure a method with pixel relMSE `relmse` may have: [`BIAS_FACTOR`] times
/// what noise alone leaves in the block means at its noise level, estimated from `pc` (unbiased,
/// so its bias measure `pc_bias` is all noise) and scaled by the method's relMSE over `pc`'s
/// (`pc_relmse`) when that is larger (a noisier unbiased method's block means carry more noise;
/// a quieter one is held to `pc`'s level).
pub fn bias_bar(pc_bias: f64, pc_relmse: f64, relmse: f64) -> f64 {
    BIAS_FACTOR * pc_bias * (relmse / pc_relmse).max(1.0)
}

/// The recommendation's rule in words (report.md; the README states the same).
pub fn tolerance_rule(tolerance: f64) -> String {
    format!(
        "A method is within tolerance when, at the equal spp, (1) its relMSE is at most {:.0}% above that of `pc` (the exact method's own noise) and (2) it passes the bias test. Its bias measure is the relMSE between the {b}x{b} pixel-block means of its render and of the reference: a block mean divides an unbiased render's noise by {}, a smooth systematic error stays. `pc` is unbiased, so its bias measure is what noise alone leaves; a method passes (2) when its bias measure is at most {f} times `pc`'s, times its relMSE over `pc`'s when that ratio is above 1 (a noisier unbiased method carries more noise into its block means). A smooth approximation (SH, SG, a SIREN used as radiance) renders with less noise than `pc` and passes (1), but fails (2). The most efficient method is chosen among those that pass (2).",
        100.0 * tolerance,
        BIAS_BLOCK * BIAS_BLOCK,
        b = BIAS_BLOCK,
        f = BIAS_FACTOR
    )
}

/// The radiance representation of a row, for Table 1.
fn radiance_label(r: &Row) -> String {
    match r.radiance.as_str() {
        "neural" => match &r.model {
            Some(m) => format!("NEnv C [{m}]"),
            None => "NEnv C".into(),
        },
        _ => {
            // The spec's radiance part, e.g. `sh:32` of `sh:32` or `pc/sh:32`.
            let part = r.method.split('/').next_back().unwrap_or(&r.method);
            let part = part.split(' ').next().unwrap_or(part);
            if part.contains(':') {
                part.to_string()
            } else {
                r.radiance.clone()
            }
        }
    }
}

fn paper_label(method: &str) -> String {
    let base = method.split(' ').next().unwrap_or(method);
    match MethodSpec::parse(base).ok().and_then(|m| m.paper_name()) {
        Some(p) => format!("{p} `{method}`"),
        None => format!("`{method}`"),
    }
}

fn rows_table<'a>(rows: impl Iterator<Item = &'a Row>) -> String {
    let mut s = String::from(
        "| method | memory | build s | sample M/s | pdf M/s | radiance M/s | KL(F\\|\\|I) | KL(I\\|\\|F) | chi2 | PSNR dB | PSNR HDR dB | SSIM | FLIP | relMSE equal spp | bias | us/sample | relMSE equal time (spp) | efficiency |\n|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|\n",
    );
    for r in rows {
        if let Some(e) = &r.error {
            let _ = writeln!(
                s,
                "| {} | failed: {} ||||||||||||||||||",
                r.method,
                e.replace('|', "/")
            );
            continue;
        }
        let _ = writeln!(
            s,
            "| {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} |",
            r.method,
            r.memory_bytes.map(bytes).unwrap_or_else(|| "-".into()),
            num(r.build_s, 3),
            num(r.sample_mps, 2),
            num(r.pdf_mps, 2),
            num(r.radiance_mps, 2),
            num(r.kl, 4),
            num(r.kl_if, 4),
            num(r.chi2, 4),
            num(r.psnr_db, 2),
            num(r.psnr_hdr_db, 2),
            num(r.ssim, 3),
            num(r.flip, 3),
            num(r.render_relmse_equal_spp, 5),
            sci(r.render_bias_equal_spp),
            num(r.render_us_per_sample, 2),
            match (r.render_relmse_equal_time, r.render_spp_equal_time) {
                (Some(e), Some(n)) => format!("{e:.5} ({n})"),
                _ => "-".into(),
            },
            sci(r.efficiency),
        );
    }
    s
}

pub fn bytes(b: u64) -> String {
    let b = b as f64;
    if b >= 1024.0 * 1024.0 {
        format!("{:.2} MiB", b / (1024.0 * 1024.0))
    } else if b >= 1024.0 {
        format!("{:.1} KiB", b / 1024.0)
    } else {
        format!("{b:.0} B")
    }
}

pub fn num(x: Option<f64>, digits: usize) -> String {
    match x {
        Some(v) if v.is_finite() => format!("{v:.digits$}"),
        Some(v) if v.is_infinite() => "inf".into(),
        _ => "-".into(),
    }
}

fn sci(x: Option<f64>) -> String {
    match x {
        Some(v) if v.is_finite() => format!("{v:.3e}"),
        _ => "-".into(),
    }
}

fn mean(v: impl Iterator<Item = f64>) -> f64 {
    let v: Vec<f64> = v.filter(|x| x.is_finite()).collect();
    if v.is_empty() {
        f64::NAN
    } else {
        v.iter().sum::<f64>() / v.len() as f64
    }
}

/// `mean ± std` (population std over the maps), or the value alone for one map.
pub fn mean_std(v: impl Iterator<Item = f64>, digits: usize) -> String {
    let v: Vec<f64> = v.filter(|x| x.is_finite()).collect();
    if v.is_empty() {
        return "-".into();
    }
    let m = v.iter().sum::<f64>() / v.len() as f64;
    if v.len() == 1 {
        return format!("{m:.digits$}");
    }
    let sd = (v.iter().map(|x| (x - m) * (x - m)).sum::<f64>() / v.len() as f64).sqrt();
    format!("{m:.digits$} ± {sd:.digits$}")
}

fn mean_std_sci(v: impl Iterator<Item = f64>) -> String {
    let v: Vec<f64> = v.filter(|x| x.is_finite()).collect();
    if v.is_empty() {
        return "-".into();
    }
    let m = v.iter().sum::<f64>() / v.len() as f64;
    if v.len() == 1 {
        return format!("{m:.2e}");
    }
    let sd = (v.iter().map(|x| (x - m) * (x - m)).sum::<f64>() / v.len() as f64).sqrt();
    format!("{m:.2e} ± {sd:.1e}")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn formatting_helpers() {
        assert_eq!(bytes(512), "512 B");
        assert_eq!(bytes(2048), "2.0 KiB");
        assert_eq!(bytes(3 * 1024 * 1024), "3.00 MiB");
        assert_eq!(num(None, 2), "-");
        assert_eq!(num(Some(f64::INFINITY), 2), "inf");
        assert_eq!(mean_std([1.0, 3.0].into_iter(), 1), "2.0 ± 1.0");
        assert_eq!(mean_std([2.0].into_iter(), 2), "2.00");
        assert_eq!(mean_std(std::iter::empty(), 2), "-");
        assert_eq!(paper_label("neural/image"), "NEnv (F) `neural/image`");
        assert_eq!(paper_label("sh:32"), "`sh:32`");
        assert_eq!(
            step_kind("noon.hdr: pc: render 80 spp (equal time)"),
            "render spp (equal time)"
        );
        assert_eq!(
            step_kind("noon.hdr: reference render, pc 1024 spp"),
            "reference render, pc spp"
        );
        assert_eq!(
            step_kind("scale study: noon.hdr at 2048x1024"),
            "scale study"
        );
    }

    fn rendered(method: &str, relmse: f64, bias: f64, us: f64, mem: u64, eff: f64) -> Row {
        Row {
            map: "m".into(),
            method: method.into(),
            memory_bytes: Some(mem),
            render_relmse_equal_spp: Some(relmse),
            render_bias_equal_spp: Some(bias),
            render_us_per_sample: Some(us),
            efficiency: Some(eff),
            ..Row::default()
        }
    }

    /// The known flaw of a noise-only tolerance: a smooth approximation renders with less noise
    /// than `pc` (lower relMSE at equal spp) and is faster, smaller and "more efficient", but it
    /// is biased. The bias test keeps it out of every recommendation.
    #[test]
    fn a_smooth_biased_method_is_not_recommended() {
        let mut rep = Report::new(&EvalConfig::default());
        rep.settings.scene = Some("scene.toml".into());
        rep.rows = vec![
            // pc: relMSE 0.06 of noise, its block means nearly exact (noise / 64).
            rendered("pc", 0.06, 0.06 / 64.0, 2.0, 12 << 20, 8.0),
            rendered("alias", 0.065, 0.07 / 64.0, 1.8, 12 << 20, 9.0),
            rendered("hier", 0.09, 0.09 / 64.0, 1.5, 13 << 20, 7.0),
            // A noisy unbiased sampler: 4x pc's relMSE, its block error 4x pc's as well.
            rendered("noisy", 0.24, 0.24 / 64.0, 0.5, 1 << 10, 5.0),
            // sg: half pc's relMSE, faster, smaller and more efficient, but biased: its block
            // error is 5x pc's though its noise is lower.
            rendered("sg:32", 0.03, 5.0 * 0.06 / 64.0, 1.0, 6 << 20, 20.0),
        ];
        for r in &mut rep.rows {
            let sg = r.method == "sg:32";
            r.sampler = if sg { "sg" } else { "pc" }.into();
            r.radiance = if sg { "sg" } else { "image" }.into();
        }
        rep.pc_relmse.insert("m".into(), 0.06);
        rep.finish();
        let r = &rep.recommendations[0];
        assert_eq!(r.within_tolerance, ["pc", "alias"]);
        // The noisy sampler and hier are outside the noise tolerance but pass the bias test.
        assert_eq!(r.bias_above_bar, ["sg:32"]);
        assert_eq!(r.fastest.as_deref(), Some("alias"));
        assert_eq!(r.smallest.as_deref(), Some("pc"));
        assert_eq!(r.most_efficient.as_deref(), Some("alias"));
        assert!((r.pc_bias - 0.06 / 64.0).abs() < 1e-12 && (r.max_relmse - 0.075).abs() < 1e-12);
        assert!((bias_bar(0.001, 0.06, 0.03) - 0.003).abs() < 1e-12);
        assert!((bias_bar(0.001, 0.06, 0.24) - 0.012).abs() < 1e-12);
        let md = rep.to_markdown("nenv eval");
        assert!(
            md.contains("Bias test failed (pc's bias measure: 9.37e-4): sg:32"),
            "{md}"
        );
        // Without the bias test the same rows would have recommended sg:32 three times.
        rep.rows[4].render_bias_equal_spp = Some(0.0);
        rep.recommendations.clear();
        rep.finish();
        let r = &rep.recommendations[0];
        assert_eq!(r.fastest.as_deref(), Some("sg:32"));
        assert_eq!(r.smallest.as_deref(), Some("sg:32"));
        assert_eq!(r.most_efficient.as_deref(), Some("sg:32"));
    }
}
