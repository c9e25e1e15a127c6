//! What the rows mean: the bias test, the recommendation per map ([`recommend`]) and the scale
//! study's crossovers in words ([`scale_findings`]).

use crate::format::bytes;
use crate::row::{Row, ScaleRow};
use nenv_core::SamplerKind;
use serde::{Deserialize, Serialize};
use std::cmp::Ordering;
use std::collections::BTreeMap;

/// Side of the pixel blocks of the bias measure ([`crate::metrics::block_relmse`]): a block mean
/// holds 64 pixels, so an unbiased render's block error is about 1/64 of its pixel error.
pub const BIAS_BLOCK: usize = 8;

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

/// The recommendation for one map and scene.
#[derive(Clone, Debug, Serialize, Deserialize)]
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

/// The recommendation of every map with a `pc` relMSE (`pc_relmse`, the tolerance's
/// reference), in the maps' order, from the rows rendered in `scene`.
pub fn recommend(
    scene: &str,
    tolerance: f64,
    pc_relmse: &BTreeMap<String, f64>,
    rows: &[Row],
) -> Vec<Recommendation> {
    pc_relmse
        .iter()
        .map(|(map, &pc)| recommend_map(map, scene, tolerance, pc, rows))
        .collect()
}

fn by(a: Option<f64>, b: Option<f64>) -> Ordering {
    a.partial_cmp(&b).unwrap_or(Ordering::Equal)
}

/// The recommendation for one map: its rendered rows that pass the bias test and the noise
/// tolerance, and the best of them by time per sample, memory and efficiency.
fn recommend_map(map: &str, scene: &str, tol: f64, pc: f64, rows: &[Row]) -> Recommendation {
    let max_relmse = pc * (1.0 + tol);
    let rendered: Vec<&Row> = rows
        .iter()
        .filter(|r| r.map == map && r.error.is_none())
        .filter(|r| r.render_relmse_equal_spp.is_some())
        .collect();
    let pc_bias = rendered
        .iter()
        .find(|r| r.is_reference())
        .and_then(|r| r.render_bias_equal_spp)
        .unwrap_or(f64::NAN);
    let unbiased = |r: &Row| match (r.render_bias_equal_spp, r.render_relmse_equal_spp) {
        (Some(b), Some(e)) => b <= bias_bar(pc_bias, pc, e),
        _ => false,
    };
    let bias_above_bar: Vec<String> = rendered
        .iter()
        .filter(|r| !unbiased(r))
        .map(|r| r.method.clone())
        .collect();
    let ok: Vec<&Row> = rendered
        .iter()
        .copied()
        .filter(|r| unbiased(r))
        .filter(|r| r.render_relmse_equal_spp.is_some_and(|e| e <= max_relmse))
        .collect();
    let fastest = ok
        .iter()
        .filter(|r| r.render_us_per_sample.is_some())
        .min_by(|a, b| by(a.render_us_per_sample, b.render_us_per_sample));
    let smallest = ok
        .iter()
        .filter(|r| r.memory_bytes.is_some())
        .min_by_key(|r| r.memory_bytes);
    // Efficiency trades noise for time, so a noisier method may win it; a biased one may not
    // (its error does not fall with more samples).
    let efficient = rendered
        .iter()
        .filter(|r| unbiased(r))
        .filter(|r| r.efficiency.is_some())
        .max_by(|a, b| by(a.efficiency, b.efficiency));
    Recommendation {
        map: map.to_string(),
        scene: scene.to_string(),
        max_relmse,
        pc_bias,
        fastest: fastest.map(|r| r.method.clone()),
        fastest_us_per_sample: fastest.and_then(|r| r.render_us_per_sample),
        smallest: smallest.map(|r| r.method.clone()),
        smallest_bytes: smallest.and_then(|r| r.memory_bytes),
        most_efficient: efficient.map(|r| r.method.clone()),
        within_tolerance: ok.iter().map(|r| r.method.clone()).collect(),
        bias_above_bar,
    }
}

/// The scale study's crossovers in words: for each model's flow and each exact sampler, the
/// size from which the sampler needs more memory and from which it samples slower.
pub fn scale_findings(scale: &[ScaleRow]) -> Vec<String> {
    let mut out = Vec::new();
    let models: Vec<&ScaleRow> = {
        let mut seen: Vec<&str> = Vec::new();
        scale
            .iter()
            .filter(|r| r.sampler == Some(SamplerKind::Neural))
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
        for tab in SamplerKind::TABULAR {
            let rows: Vec<&ScaleRow> = scale
                .iter()
                .filter(|r| r.sampler == Some(tab) && r.error.is_none())
                .collect();
            if let Some(first) = rows.first() {
                out.push(memory_crossover(tab, m, mb, first, &rows));
                if let (Some(ms), Some(last)) = (m.sample_mps, rows.last()) {
                    out.push(speed_crossover(tab, m, ms, last, &rows));
                }
            }
        }
    }
    if models.is_empty() && !scale.is_empty() {
        out.push("no model of this map was evaluated, so there is no crossover to show".into());
    }
    out
}

/// Where the exact sampler `tab` (its rows by size, `first` the smallest) outgrows the flow
/// `m` of `mb` bytes.
fn memory_crossover(
    tab: SamplerKind,
    m: &ScaleRow,
    mb: u64,
    first: &ScaleRow,
    rows: &[&ScaleRow],
) -> String {
    let mem_cross = rows.iter().find(|r| r.memory_bytes.is_some_and(|b| b > mb));
    match mem_cross {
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
    }
}

/// Where the exact sampler `tab` (its rows by size, `last` the largest) samples slower than the
/// flow `m` at `ms` million samples per second.
fn speed_crossover(
    tab: SamplerKind,
    m: &ScaleRow,
    ms: f64,
    last: &ScaleRow,
    rows: &[&ScaleRow],
) -> String {
    let slower = rows.iter().find(|r| r.sample_mps.is_some_and(|s| s < ms));
    match slower {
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
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use nenv_core::RadianceKind;

    fn rendered(method: &str, relmse: f64, bias: f64, us: f64, mem: u64, eff: f64) -> Row {
        let sg = method.starts_with("sg");
        Row {
            map: "m".into(),
            method: method.into(),
            sampler: Some(if sg { SamplerKind::Sg } else { SamplerKind::Pc }),
            radiance: Some(if sg {
                RadianceKind::Sg
            } else {
                RadianceKind::Image
            }),
            memory_bytes: Some(mem),
            render_relmse_equal_spp: Some(relmse),
            render_bias_equal_spp: Some(bias),
            render_us_per_sample: Some(us),
            efficiency: Some(eff),
            ..Row::default()
        }
    }

    /// Rendered rows of one map `m`: three exact samplers, a noisy unbiased one and a smooth
    /// biased approximation (`sg:32`); `pc`'s relMSE is 0.06.
    pub(crate) fn smooth_and_exact_rows() -> Vec<Row> {
        vec![
            // pc: relMSE 0.06 of noise, its block means nearly exact (noise / 64).
            rendered("pc", 0.06, 0.06 / 64.0, 2.0, 12 << 20, 8.0),
            rendered("alias", 0.065, 0.07 / 64.0, 1.8, 12 << 20, 9.0),
            rendered("hier", 0.09, 0.09 / 64.0, 1.5, 13 << 20, 7.0),
            // A noisy unbiased sampler: 4x pc's relMSE, its block error 4x pc's as well.
            rendered("noisy", 0.24, 0.24 / 64.0, 0.5, 1 << 10, 5.0),
            // sg: half pc's relMSE, faster, smaller and more efficient, but biased: its block
            // error is 5x pc's though its noise is lower.
            rendered("sg:32", 0.03, 5.0 * 0.06 / 64.0, 1.0, 6 << 20, 20.0),
        ]
    }

    /// The known flaw of a noise-only tolerance: a smooth approximation renders with less noise
    /// than `pc` (lower relMSE at equal spp) and is faster, smaller and "more efficient", but it
    /// is biased. The bias test keeps it out of every recommendation.
    #[test]
    fn a_smooth_biased_method_is_not_recommended() {
        let mut rows = smooth_and_exact_rows();
        let pc = BTreeMap::from([("m".to_string(), 0.06)]);
        let recs = recommend("scene.toml", 0.25, &pc, &rows);
        let r = &recs[0];
        assert_eq!(recs.len(), 1);
        assert_eq!(r.within_tolerance, ["pc", "alias"]);
        // The noisy sampler and hier are outside the noise tolerance but pass the bias test.
        assert_eq!(r.bias_above_bar, ["sg:32"]);
        assert_eq!(r.fastest.as_deref(), Some("alias"));
        assert_eq!(r.smallest.as_deref(), Some("pc"));
        assert_eq!(r.most_efficient.as_deref(), Some("alias"));
        assert!((r.pc_bias - 0.06 / 64.0).abs() < 1e-12 && (r.max_relmse - 0.075).abs() < 1e-12);
        assert!((bias_bar(0.001, 0.06, 0.03) - 0.003).abs() < 1e-12);
        assert!((bias_bar(0.001, 0.06, 0.24) - 0.012).abs() < 1e-12);
        // Without the bias test the same rows would have recommended sg:32 three times.
        rows[4].render_bias_equal_spp = Some(0.0);
        let r = &recommend("scene.toml", 0.25, &pc, &rows)[0];
        assert_eq!(r.fastest.as_deref(), Some("sg:32"));
        assert_eq!(r.smallest.as_deref(), Some("sg:32"));
        assert_eq!(r.most_efficient.as_deref(), Some("sg:32"));
    }

    fn scale_row(w: usize, method: &str, kind: SamplerKind, mem: u64, mps: f64) -> ScaleRow {
        ScaleRow {
            width: w,
            height: w / 2,
            method: method.into(),
            sampler: Some(kind),
            memory_bytes: Some(mem),
            sample_mps: Some(mps),
            ..ScaleRow::default()
        }
    }

    #[test]
    fn the_scale_findings_name_the_crossovers_of_each_exact_sampler() {
        let flow = |w| scale_row(w, "neural/image", SamplerKind::Neural, 100_000, 2.0);
        let scale = vec![
            scale_row(64, "pc", SamplerKind::Pc, 50_000, 20.0),
            flow(64),
            scale_row(1024, "pc", SamplerKind::Pc, 12 << 20, 1.0),
            flow(1024),
        ];
        let f = scale_findings(&scale);
        assert_eq!(
            f,
            [
                "`pc` needs more memory than `neural/image` (97.7 KiB) from 1024x512 on",
                "`pc` samples slower than `neural/image` (2.00 M/s) from 1024x512 on (1.00 M/s)",
            ]
        );
        let only_pc = &scale[..1];
        assert_eq!(
            scale_findings(only_pc),
            ["no model of this map was evaluated, so there is no crossover to show"]
        );
        assert!(scale_findings(&[]).is_empty());
    }
}
