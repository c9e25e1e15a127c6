//! The row model: what one (map, method) pair measured ([`Row`]), the scale study's rows
//! ([`ScaleRow`]), the steps' wall times ([`StepTime`]) and the pictures kept for the page
//! ([`Artifacts`]).

use crate::methods::MethodSpec;
use nenv_core::{RadianceKind, SamplerKind};
use serde::{Deserialize, Deserializer, Serialize, Serializer};

/// One (map, method) row. Every measure is optional: `None` where it does not apply (no scene,
/// image radiance has no reconstruction error) or where the method failed (`error` says why).
/// Rates are millions per second on one thread at the tile batch (625).
#[derive(Clone, Debug, Default, Serialize, Deserialize)]
#[serde(default)]
pub struct Row {
    pub map: String,
    pub method: String,
    /// The sampler's name; `None` (written `""`) in the row of a map that failed to load.
    #[serde(serialize_with = "name_or_empty", deserialize_with = "kind_or_empty")]
    pub sampler: Option<SamplerKind>,
    /// The radiance source's name; `None` (written `""`) as for `sampler`.
    #[serde(serialize_with = "name_or_empty", deserialize_with = "kind_or_empty")]
    pub radiance: Option<RadianceKind>,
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

/// A kind by its name (serde on the kinds gives the names), `""` for none.
fn name_or_empty<K: Serialize, S: Serializer>(k: &Option<K>, s: S) -> Result<S::Ok, S::Error> {
    match k {
        Some(k) => k.serialize(s),
        None => s.serialize_str(""),
    }
}

/// A kind read back by its name, `None` for `""` (a report.json read again: `nenv eval --each`'s
/// dataset report).
fn kind_or_empty<'de, K, D>(d: D) -> Result<Option<K>, D::Error>
where
    K: serde::de::DeserializeOwned,
    D: Deserializer<'de>,
{
    let name = String::deserialize(d)?;
    if name.is_empty() {
        return Ok(None);
    }
    K::deserialize(serde::de::value::StringDeserializer::<D::Error>::new(name)).map(Some)
}

impl Row {
    pub fn new(map: &str, label: &str, spec: &MethodSpec, model: Option<String>) -> Row {
        Row {
            map: map.into(),
            method: label.into(),
            sampler: Some(spec.sampler),
            radiance: Some(spec.radiance),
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

    /// Whether the row is `pc` with image radiance: the exact method every other is held to
    /// (see [`MethodSpec::is_reference`]).
    pub fn is_reference(&self) -> bool {
        self.sampler == Some(SamplerKind::Pc) && self.radiance == Some(RadianceKind::Image)
    }
}

/// One row of the scale study.
#[derive(Clone, Debug, Default, Serialize, Deserialize)]
#[serde(default)]
pub struct ScaleRow {
    pub width: usize,
    pub height: usize,
    pub method: String,
    /// The sampler measured (`None` where resampling the map failed). Not written: `method`
    /// names it.
    #[serde(skip)]
    pub sampler: Option<SamplerKind>,
    pub memory_bytes: Option<u64>,
    pub build_s: Option<f64>,
    pub sample_mps: Option<f64>,
    pub pdf_mps: Option<f64>,
    pub error: Option<String>,
}

impl ScaleRow {
    pub fn failed(
        width: usize,
        height: usize,
        method: &str,
        sampler: Option<SamplerKind>,
        error: &str,
    ) -> ScaleRow {
        ScaleRow {
            width,
            height,
            method: method.into(),
            sampler,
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
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct StepTime {
    pub step: String,
    pub seconds: f64,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn kinds_are_written_by_name_and_a_failed_map_row_by_empty_strings() {
        let spec = MethodSpec::parse("sh:8/image").unwrap();
        let j = serde_json::to_value(Row::new("m", "sh:8/image", &spec, None)).unwrap();
        assert_eq!(
            (j["sampler"].as_str(), j["radiance"].as_str()),
            (Some("sh"), Some("image"))
        );
        let j = serde_json::to_value(Row::failed("m", "-", "bad")).unwrap();
        assert_eq!(
            (j["sampler"].as_str(), j["radiance"].as_str()),
            (Some(""), Some(""))
        );
        let j = serde_json::to_value(ScaleRow::failed(4, 2, "pc", Some(SamplerKind::Pc), "x"));
        assert!(j.unwrap().get("sampler").is_none());
        assert!(Row::new("m", "pc", &MethodSpec::parse("pc").unwrap(), None).is_reference());
        assert!(!Row::new("m", "pc/sh", &MethodSpec::parse("pc/sh").unwrap(), None).is_reference());
    }
}
