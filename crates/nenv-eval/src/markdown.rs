//! `report.md`: the report as Markdown: the settings in words, a table per map, the mean over
//! the maps, the paper-style tables, the scale study, the recommendation and where the time
//! went. The page ([`crate::html`]) shows the same text.

use crate::analysis::{scale_findings, BIAS_BLOCK, BIAS_FACTOR};
use crate::format::{bytes, mean, mean_std, mean_std_sci, num, sci};
use crate::methods::{one_representation, paper_name};
use crate::report::Report;
use crate::row::{Row, StepTime};
use nenv_core::{RadianceKind, SamplerKind};
use std::fmt::Write as _;

/// The report as Markdown tables.
pub fn document(rep: &Report, command: &str) -> String {
    let mut s = String::new();
    let _ = writeln!(s, "# nenv evaluation\n");
    let _ = writeln!(s, "Command: `{command}`  ");
    let _ = writeln!(s, "Machine: {}  ", rep.settings.machine);
    let _ = writeln!(s, "Wall time: {:.0} s\n", rep.wall_s);
    s.push_str(&settings_md(rep));
    for map in rep.maps() {
        let _ = writeln!(s, "\n## {map}\n");
        s.push_str(&rows_table(rep.rows.iter().filter(|r| r.map == map)));
    }
    if rep.maps().len() > 1 {
        let _ = writeln!(s, "\n## Mean and standard deviation over the maps\n");
        s.push_str(&summary_table(rep));
    }
    if let Some(d) = &rep.dataset {
        s.push_str(&crate::dataset::markdown(d));
    }
    let _ = writeln!(s, "\n## Paper-style tables\n");
    s.push_str(&paper_tables(rep));
    if !rep.scale.is_empty() {
        s.push_str(&scale_md(rep));
    }
    if !rep.recommendations.is_empty() {
        s.push_str(&recommendation_md(rep));
    }
    if !rep.steps.is_empty() {
        s.push_str(&steps_md(rep));
    }
    if !rep.warnings.is_empty() {
        let _ = writeln!(s, "\n## Warnings\n");
        for w in &rep.warnings {
            let _ = writeln!(s, "- {w}");
        }
    }
    s
}

fn settings_md(rep: &Report) -> String {
    let st = &rep.settings;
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

fn summary_table(rep: &Report) -> String {
    let mut methods: Vec<String> = Vec::new();
    for r in &rep.rows {
        if r.method != "-" && !methods.contains(&r.method) {
            methods.push(r.method.clone());
        }
    }
    let mut s = String::from(
        "| method | maps | memory | build s | sample M/s | pdf M/s | KL(F\\|\\|I) | PSNR dB | SSIM | FLIP | relMSE equal spp | relMSE equal time |\n|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|\n",
    );
    for m in methods {
        let rows: Vec<&Row> = rep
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

/// Table 1 (compression), Table 2 (renders, with a scene) and the sampling speeds.
fn paper_tables(rep: &Report) -> String {
    let mut s = compression_table(rep);
    if rep.settings.scene.is_some() {
        s.push_str(&render_table(rep));
    }
    s.push_str(&speed_table(rep));
    s
}

/// Table 1: the radiance representations' reconstructions.
fn compression_table(rep: &Report) -> String {
    let mut s = String::new();
    let _ = writeln!(
        s,
        "Table 1 (radiance compression, reconstructions at {}x{}, tone-mapped; mean and std over the maps). The paper's means over its 32 maps: SH 13.68 dB / 0.276 / 0.505, SG 20.54 dB / 0.559 / 0.248, NEnv C 30.65 dB / 0.873 / 0.062 (PSNR / SSIM / FLIP).\n",
        rep.settings.recon_size[0], rep.settings.recon_size[1]
    );
    s.push_str("| representation | maps | PSNR dB | SSIM | FLIP | LPIPS |\n|---|---:|---:|---:|---:|---|\n");
    let mut groups: Vec<(String, Vec<&Row>)> = Vec::new();
    for r in rep.rows.iter().filter(|r| r.psnr_db.is_some()) {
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
    s
}

/// Table 2: the renders at equal spp, per method.
fn render_table(rep: &Report) -> String {
    let mut s = String::new();
    let _ = writeln!(
        s,
        "\nTable 2 (renders at equal spp against the `pc` reference{}; mean and std over the maps). The paper (1920x1080, 32 spp, its own scene): F 37.97 dB, C 41.05 dB, F+C 35.16 dB; SH 21.77, SG 21.62.\n",
        if rep.settings.mask_background { ", background masked" } else { "" }
    );
    s.push_str(
        "| method | maps | PSNR dB | SSIM | FLIP | relMSE |\n|---|---:|---:|---:|---:|---:|\n",
    );
    let mut methods: Vec<String> = Vec::new();
    for r in rep
        .rows
        .iter()
        .filter(|r| r.render_psnr_equal_spp.is_some())
    {
        if !methods.contains(&r.method) {
            methods.push(r.method.clone());
        }
    }
    for m in methods {
        let rows: Vec<&Row> = rep
            .rows
            .iter()
            .filter(|r| r.method == m && r.render_psnr_equal_spp.is_some())
            .collect();
        let name = rows
            .first()
            .map_or_else(|| format!("`{m}`"), |r| paper_label(&m, r));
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
    s
}

/// The sampling speeds per sampler, against `pc`'s.
fn speed_table(rep: &Report) -> String {
    let mut s = String::new();
    let _ = writeln!(
        s,
        "\nSampling speed (milliseconds per sample, one CPU thread, batch 625; mean and std over the maps). The paper: hierarchical 6.48e-2, piecewise-constant 1.12e-2 (CPU), NEnv F 6.83e-4 (GPU, batch 200000).\n"
    );
    s.push_str("| sampler | maps | ms per sample | ms per pdf | vs pc (sample) |\n|---|---:|---:|---:|---:|\n");
    let mut samplers: Vec<(String, Vec<&Row>)> = Vec::new();
    for r in rep.rows.iter().filter(|r| r.sample_mps.is_some()) {
        let key = match (r.sampler, r.radiance) {
            (Some(SamplerKind::Neural), _) => match &r.model {
                Some(m) => format!("neural [{m}]"),
                None => "neural".into(),
            },
            (Some(s), Some(k)) if one_representation(s, k) => r.method.clone(),
            (s, _) => s.map_or("", |s| s.name()).to_string(),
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
    // The group of the `pc` sampler (its key is the sampler's name).
    let pc_ms = samplers
        .iter()
        .find(|g| {
            g.1.first()
                .is_some_and(|r| r.sampler == Some(SamplerKind::Pc))
        })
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

fn scale_md(rep: &Report) -> String {
    let mut s = format!(
        "\n## Scale study ({}, area-resampled)\n\n| size | method | memory | build s | sample M/s | pdf M/s |\n|---|---|---:|---:|---:|---:|\n",
        rep.scale_map.clone().unwrap_or_default()
    );
    for r in &rep.scale {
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
    for f in scale_findings(&rep.scale) {
        let _ = writeln!(s, "- {f}");
    }
    s
}

/// Where the time went: the total per kind of step (the words after the method in the
/// progress message, sizes and spp dropped) and the ten longest steps.
fn steps_md(rep: &Report) -> String {
    let mut kinds: Vec<(String, f64, usize)> = Vec::new();
    for st in &rep.steps {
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
        rep.wall_s
    );
    for (k, secs, n) in &kinds {
        let _ = writeln!(
            s,
            "| {k} | {n} | {secs:.1} | {:.0}% |",
            100.0 * secs / rep.wall_s.max(1e-9)
        );
    }
    let mut longest: Vec<&StepTime> = rep.steps.iter().collect();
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

fn recommendation_md(rep: &Report) -> String {
    let mut s = format!(
        "\n## Recommendation\n\n{}\n\n",
        tolerance_rule(rep.settings.tolerance)
    );
    for r in &rep.recommendations {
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

/// The recommendation's rule in words (report.md; docs/evaluation.md states the same).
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
    match r.radiance {
        Some(RadianceKind::Neural) => match &r.model {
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
                r.radiance.map_or("", |k| k.name()).to_string()
            }
        }
    }
}

/// A method of Table 2 by its label and, for the neural variants, the paper's name (from the
/// kinds of one of its rows).
fn paper_label(method: &str, r: &Row) -> String {
    match r
        .sampler
        .zip(r.radiance)
        .and_then(|(s, k)| paper_name(s, k))
    {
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::EvalConfig;
    use crate::methods::MethodSpec;

    fn row(label: &str) -> Row {
        let spec = MethodSpec::parse(label).unwrap();
        Row::new("m", label, &spec, None)
    }

    #[test]
    fn labels_and_step_kinds() {
        assert_eq!(
            paper_label("neural/image", &row("neural/image")),
            "NEnv (F) `neural/image`"
        );
        assert_eq!(
            paper_label("neural [a]", &row("neural")),
            "NEnv (F+C) `neural [a]`"
        );
        assert_eq!(paper_label("sh:32", &row("sh:32")), "`sh:32`");
        assert_eq!(radiance_label(&row("pc/sh:32")), "sh:32");
        assert_eq!(radiance_label(&row("sh:32/image")), "image");
        assert_eq!(radiance_label(&row("pc/neural")), "NEnv C");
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

    #[test]
    fn the_speed_table_groups_rows_by_sampler_against_pc() {
        let mut rep = Report::new(&EvalConfig::default());
        for (label, mps) in [
            ("pc", 10.0),
            ("pc/sh:8", 10.0),
            ("sg:32", 5.0),
            ("hier", 2.0),
        ] {
            let mut r = row(label);
            r.sample_mps = Some(mps);
            r.pdf_mps = Some(mps);
            rep.rows.push(r);
        }
        let t = speed_table(&rep);
        // `pc/sh:8` samples with pc: one group of one map.
        assert!(t.contains("| pc | 1 | 1.00e-4 | 1.00e-4 | 1.00x |"), "{t}");
        assert!(
            t.contains("| sg:32 | 1 | 2.00e-4 | 2.00e-4 | 2.00x |"),
            "{t}"
        );
        assert!(
            t.contains("| hier | 1 | 5.00e-4 | 5.00e-4 | 5.00x |"),
            "{t}"
        );
    }

    #[test]
    fn the_recommendation_names_the_methods_that_fail_the_bias_test() {
        let mut rep = Report::new(&EvalConfig::default());
        rep.settings.scene = Some("scene.toml".into());
        rep.rows = crate::analysis::tests::smooth_and_exact_rows();
        rep.pc_relmse.insert("m".into(), 0.06);
        rep.finish();
        let md = document(&rep, "nenv eval");
        assert!(
            md.contains("Bias test failed (pc's bias measure: 9.37e-4): sg:32"),
            "{md}"
        );
        assert!(
            md.contains("fastest per camera sample within tolerance: **alias**"),
            "{md}"
        );
        assert!(md.contains(&tolerance_rule(0.25)), "{md}");
    }
}
