//! The report: its settings, its rows and what the analysis derived from them ([`Report`]).
//! It is written as Markdown by [`crate::markdown`], as a page by [`crate::html`], plotted by
//! [`crate::plot`] and put on disk by [`crate::write`].

use crate::analysis::{recommend, Recommendation};
use crate::config::EvalConfig;
use crate::row::{Artifacts, Row, ScaleRow, StepTime};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;

/// The settings a report was made with (in report.json).
#[derive(Clone, Debug, Serialize, Deserialize)]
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

/// Everything `nenv eval` measured.
#[derive(Debug, Serialize, Deserialize)]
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
    /// Over a dataset of maps (the report `nenv eval --each` merges from per-map reports): each
    /// method's measures with mean, standard deviation, median and extremes over the maps.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub dataset: Option<crate::dataset::Dataset>,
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
            dataset: None,
        }
    }

    /// Derives the recommendations from the rows (with a scene; see [`recommend`]).
    pub fn finish(&mut self) {
        let Some(scene) = &self.settings.scene else {
            return;
        };
        let recs = recommend(scene, self.settings.tolerance, &self.pc_relmse, &self.rows);
        self.recommendations.extend(recs);
    }

    /// The report as pretty JSON (report.json).
    pub fn to_json(&self) -> String {
        serde_json::to_string_pretty(self).unwrap_or_else(|e| format!("{{\"error\": \"{e}\"}}"))
    }

    /// One report of a dataset from the reports of its maps (`nenv eval --each`): their rows,
    /// recommendations, warnings and steps together, the settings of the first with every map
    /// listed, the scale study of the first that has one, the wall times summed, and
    /// [`Report::dataset`] computed over all the rows, with `failures` (maps that have no report:
    /// map and error) listed there.
    pub fn merge(reports: Vec<Report>, failures: Vec<(String, String)>) -> Option<Report> {
        let mut it = reports.into_iter();
        let mut out = it.next()?;
        for r in it {
            out.settings.maps.extend(r.settings.maps);
            for m in r.settings.methods {
                if !out.settings.methods.contains(&m) {
                    out.settings.methods.push(m);
                }
            }
            out.rows.extend(r.rows);
            if out.scale.is_empty() && !r.scale.is_empty() {
                out.scale = r.scale;
                out.scale_map = r.scale_map;
            }
            out.recommendations.extend(r.recommendations);
            out.warnings.extend(r.warnings);
            out.pc_relmse.extend(r.pc_relmse);
            out.budget_s.extend(r.budget_s);
            out.wall_s += r.wall_s;
            out.steps.extend(r.steps);
        }
        out.artifacts.clear();
        let mut d = crate::dataset::Dataset::of(&out.rows);
        d.failures.extend(
            failures
                .into_iter()
                .map(|(map, error)| crate::dataset::MapFailure { map, error }),
        );
        out.dataset = Some(d);
        Some(out)
    }

    /// The maps of the rows, in order of first appearance.
    pub fn maps(&self) -> Vec<String> {
        let mut out: Vec<String> = Vec::new();
        for r in &self.rows {
            if !out.contains(&r.map) {
                out.push(r.map.clone());
            }
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_recommendations_come_from_the_rows_only_with_a_scene() {
        let mut rep = Report::new(&EvalConfig::default());
        rep.rows = crate::analysis::tests::smooth_and_exact_rows();
        rep.pc_relmse.insert("m".into(), 0.06);
        rep.finish();
        assert!(rep.recommendations.is_empty());
        rep.settings.scene = Some("scene.toml".into());
        rep.finish();
        assert_eq!(rep.recommendations.len(), 1);
        assert_eq!(rep.recommendations[0].scene, "scene.toml");
        assert_eq!(rep.maps(), ["m"]);
        let j: serde_json::Value = serde_json::from_str(&rep.to_json()).unwrap();
        assert_eq!(j["rows"][0]["sampler"], "pc");
        assert_eq!(j["recommendations"][0]["bias_above_bar"][0], "sg:32");
        assert!(j.get("artifacts").is_none());
    }
}
