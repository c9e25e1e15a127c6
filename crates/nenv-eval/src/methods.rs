//! What one row of the evaluation is: a sampler and a radiance source, named by a method spec.
//!
//! A spec is `SAMPLER[/RADIANCE]`, each part a name of [`SamplerKind`] / [`RadianceKind`] with
//! an optional size for the baselines (`sh:B` bands, `sg:K` lobes):
//! - `pc`, `hier` (and every other exact sampler): that sampler with image radiance;
//! - `neural`: the model's flow and SIREN (the paper's F+C); `neural/image` is F alone and
//!   `pc/neural` is C alone;
//! - `sh:32`, `sg:512`: the approximation's radiance, sampled through its tabulation;
//!   `pc/sh:32` renders its radiance with exact sampling, `sh:32/image` samples the approximation
//!   and looks the map up.
//!
//! - `product`: the map times each shading point's BSDF proxy ([`nenv_core::product`]);
//! - a `+comp` suffix (`pc+comp`, `alias+comp`, `product+comp`): MIS compensation, light samples
//!   from `max(Y - mean, 0)` ([`nenv_core::compensation`]), for the samplers built from pixels.
//!
//! Sizes are checked when the spec is parsed, against the limits of the baselines
//! ([`MAX_BANDS`] bands, [`MAX_LOBES`] lobes), so that a bad one is refused before any work.
//!
//! The names and the building come from [`nenv_core::method`]: a new method there is a new spec
//! here with nothing to add.

use nenv_core::baseline::{MAX_BANDS, MAX_LOBES};
use nenv_core::compensation::Compensation;
use nenv_core::method::RadianceOptions;
use nenv_core::{RadianceKind, SamplerKind};
use serde::Serialize;

/// One method of the evaluation: which sampler and which radiance, with their settings.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct MethodSpec {
    /// The spec as written by the user (normalized), e.g. `neural/image`, `sh:32`.
    pub label: String,
    pub sampler: SamplerKind,
    #[serde(skip)]
    pub sampler_options: RadianceOptions,
    pub radiance: RadianceKind,
    #[serde(skip)]
    pub radiance_options: RadianceOptions,
    /// MIS compensation of the light samples (`+comp`: the map's mean).
    #[serde(skip)]
    pub compensation: Compensation,
}

/// The suffix of a spec that turns MIS compensation on.
pub const COMPENSATED_SUFFIX: &str = "+comp";

/// A name with its optional size: `sh:32` -> ("sh", Some(32)).
fn split_size(part: &str) -> Result<(&str, Option<usize>), String> {
    match part.split_once(':') {
        None => Ok((part, None)),
        Some((name, n)) => {
            let n: usize = n
                .trim()
                .parse()
                .map_err(|_| format!("method `{part}`: `{n}` is not a size"))?;
            Ok((name, Some(n)))
        }
    }
}

fn apply_size(
    part: &str,
    is_sh: bool,
    is_sg: bool,
    size: Option<usize>,
    o: &mut RadianceOptions,
) -> Result<(), String> {
    let in_range = |n: usize, max: usize, what: &str| {
        if (1..=max).contains(&n) {
            Ok(n)
        } else {
            Err(format!(
                "method `{part}`: {what} {n} is outside the allowed range 1..={max}"
            ))
        }
    };
    match (size, is_sh, is_sg) {
        (None, _, _) => Ok(()),
        (Some(n), true, _) => {
            o.sh_bands = in_range(n, MAX_BANDS, "band count")?;
            Ok(())
        }
        (Some(n), _, true) => {
            o.sg_lobes = in_range(n, MAX_LOBES, "lobe count")?;
            Ok(())
        }
        (Some(_), _, _) => Err(format!("method `{part}` takes no size")),
    }
}

impl MethodSpec {
    /// Parses a spec (see the module documentation).
    pub fn parse(text: &str) -> Result<MethodSpec, String> {
        let text = text.trim();
        if text.is_empty() {
            return Err("empty method".into());
        }
        let full = text;
        let (text, compensation) = match text.strip_suffix(COMPENSATED_SUFFIX) {
            Some(rest) => (rest.trim(), Compensation::Mean),
            None => (text, Compensation::Off),
        };
        let (s_part, r_part) = match text.split_once('/') {
            Some((a, b)) => (a.trim(), Some(b.trim())),
            None => (text, None),
        };
        let (s_name, s_size) = split_size(s_part)?;
        let sampler: SamplerKind = s_name
            .parse()
            .map_err(|e: nenv_core::NenvError| format!("method `{text}`: {e}"))?;
        let mut sampler_options = RadianceOptions::default();
        apply_size(
            s_part,
            sampler == SamplerKind::Sh,
            sampler == SamplerKind::Sg,
            s_size,
            &mut sampler_options,
        )?;
        let (radiance, radiance_options) = match r_part {
            Some(r) => {
                let (r_name, r_size) = split_size(r)?;
                let radiance: RadianceKind = r_name
                    .parse()
                    .map_err(|e: nenv_core::NenvError| format!("method `{text}`: {e}"))?;
                let mut o = RadianceOptions::default();
                apply_size(
                    r,
                    radiance == RadianceKind::Sh,
                    radiance == RadianceKind::Sg,
                    r_size,
                    &mut o,
                )?;
                (radiance, o)
            }
            None => (default_radiance(sampler), sampler_options),
        };
        compensation
            .check(sampler)
            .map_err(|e| format!("method `{full}`: compensation {e}"))?;
        Ok(MethodSpec {
            label: full.to_string(),
            sampler,
            sampler_options,
            radiance,
            radiance_options,
            compensation,
        })
    }

    /// Parses a comma-separated list.
    pub fn parse_list(text: &str) -> Result<Vec<MethodSpec>, String> {
        text.split(',')
            .filter(|s| !s.trim().is_empty())
            .map(MethodSpec::parse)
            .collect()
    }

    /// Whether the method needs a trained model.
    pub fn needs_model(&self) -> bool {
        self.sampler == SamplerKind::Neural || self.radiance == RadianceKind::Neural
    }

    /// The paper's name of the method, if it has one ([`paper_name`]).
    pub fn paper_name(&self) -> Option<&'static str> {
        paper_name(self.sampler, self.radiance)
    }

    /// Whether this is `pc` with image radiance: the exact method whose noise sets the
    /// tolerance and whose render time sets the equal-time budget.
    pub fn is_reference(&self) -> bool {
        self.sampler == SamplerKind::Pc
            && self.radiance == RadianceKind::Image
            && self.compensation == Compensation::Off
    }
}

/// The paper's names for the neural variants: F (flow, image radiance), C (exact sampling,
/// SIREN radiance), F+C.
pub fn paper_name(sampler: SamplerKind, radiance: RadianceKind) -> Option<&'static str> {
    let exact = SamplerKind::TABULAR.contains(&sampler);
    match (sampler, radiance) {
        (SamplerKind::Neural, RadianceKind::Neural) => Some("NEnv (F+C)"),
        (SamplerKind::Neural, RadianceKind::Image) => Some("NEnv (F)"),
        (_, RadianceKind::Neural) if exact => Some("NEnv (C)"),
        _ => None,
    }
}

/// Whether a sampler and a radiance source are one representation (the approximation's or
/// the model's own sampling of its own radiance: `sh:32`, `sg:512`, `neural`).
pub fn one_representation(sampler: SamplerKind, radiance: RadianceKind) -> bool {
    matches!(
        (sampler, radiance),
        (SamplerKind::Sh, RadianceKind::Sh)
            | (SamplerKind::Sg, RadianceKind::Sg)
            | (SamplerKind::Neural, RadianceKind::Neural)
    )
}

/// The radiance a sampler spec implies when none is named: a representation supplies both.
fn default_radiance(s: SamplerKind) -> RadianceKind {
    match s {
        SamplerKind::Neural => RadianceKind::Neural,
        SamplerKind::Sh => RadianceKind::Sh,
        SamplerKind::Sg => RadianceKind::Sg,
        _ => RadianceKind::Image,
    }
}

/// The default list: every exact sampler, `pc`, `alias` and `product` with MIS compensation
/// (`+comp`: the plain and the compensated rows side by side), the three neural variants (when a model is found),
/// spherical harmonics at 8, 16 and 32 bands (32: the paper's 1024 coefficients) and spherical
/// Gaussians with 32, 128 and 512 lobes (512: the paper's 16 x 32).
pub fn default_methods() -> Vec<MethodSpec> {
    let mut out: Vec<String> = SamplerKind::all()
        .iter()
        .filter(|k| {
            !matches!(
                k,
                SamplerKind::Neural | SamplerKind::Uniform | SamplerKind::Sh | SamplerKind::Sg
            )
        })
        .map(|k| k.name().to_string())
        .collect();
    for s in [
        "pc+comp",
        "alias+comp",
        "product+comp",
        "neural",
        "neural/image",
        "pc/neural",
        "sh:8",
        "sh:16",
        "sh:32",
        "sg:32",
        "sg:128",
        "sg:512",
    ] {
        out.push(s.into());
    }
    out.iter()
        .map(|s| MethodSpec::parse(s).expect("default methods parse"))
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn specs_parse_with_sizes_and_defaults() {
        let m = MethodSpec::parse("sh:16").unwrap();
        assert_eq!((m.sampler, m.radiance), (SamplerKind::Sh, RadianceKind::Sh));
        assert_eq!(m.sampler_options.sh_bands, 16);
        assert_eq!(m.radiance_options.sh_bands, 16);
        let m = MethodSpec::parse("pc/sg:64").unwrap();
        assert_eq!((m.sampler, m.radiance), (SamplerKind::Pc, RadianceKind::Sg));
        assert_eq!(m.radiance_options.sg_lobes, 64);
        let m = MethodSpec::parse("neural").unwrap();
        assert_eq!(m.radiance, RadianceKind::Neural);
        assert_eq!(m.paper_name(), Some("NEnv (F+C)"));
        assert_eq!(
            MethodSpec::parse("neural/image").unwrap().paper_name(),
            Some("NEnv (F)")
        );
        assert_eq!(
            MethodSpec::parse("pc/neural").unwrap().paper_name(),
            Some("NEnv (C)")
        );
        assert!(MethodSpec::parse("hier").unwrap().paper_name().is_none());
        assert_eq!(
            MethodSpec::parse("hier").unwrap().radiance,
            RadianceKind::Image
        );
        for bad in ["", "sobol", "pc:3", "sh:x", "pc/fancy"] {
            assert!(MethodSpec::parse(bad).is_err(), "{bad}");
        }
        let e = MethodSpec::parse("sobol").unwrap_err();
        assert!(e.contains("sobol") && e.contains("pc"), "{e}");
        let list = MethodSpec::parse_list("pc, sh:8,").unwrap();
        assert_eq!(list.len(), 2);
        let d = default_methods();
        assert!(d.iter().any(|m| m.label == "pc") && d.iter().any(|m| m.label == "sg:512"));
        for (plain, comp) in [
            ("pc", "pc+comp"),
            ("alias", "alias+comp"),
            ("product", "product+comp"),
        ] {
            let p = d.iter().find(|m| m.label == plain).expect("plain row");
            let c = d.iter().find(|m| m.label == comp).expect("compensated row");
            assert_eq!(
                (p.compensation, c.compensation),
                (Compensation::Off, Compensation::Mean)
            );
        }
        assert!(!d.iter().any(|m| m.label == "uniform"));
        assert!(MethodSpec::parse("pc").unwrap().is_reference());
        assert!(!MethodSpec::parse("pc/neural").unwrap().is_reference());
        assert!(one_representation(SamplerKind::Sg, RadianceKind::Sg));
        assert!(!one_representation(SamplerKind::Pc, RadianceKind::Image));
        // Serialized by the kinds' names.
        let j = serde_json::to_value(MethodSpec::parse("sh:8/image").unwrap()).unwrap();
        assert_eq!(
            (j["sampler"].as_str(), j["radiance"].as_str()),
            (Some("sh"), Some("image"))
        );
    }

    /// `+comp` turns MIS compensation on for the samplers built from pixels, and only for them;
    /// a compensated `pc` is not the reference.
    #[test]
    fn the_compensated_suffix() {
        for (spec, sampler) in [
            ("pc+comp", SamplerKind::Pc),
            ("alias+comp", SamplerKind::Alias),
            (" product+comp ", SamplerKind::Product),
        ] {
            let m = MethodSpec::parse(spec).unwrap();
            assert_eq!(m.sampler, sampler);
            assert_eq!(m.compensation, Compensation::Mean);
            assert_eq!(m.label, spec.trim());
        }
        assert!(!MethodSpec::parse("pc+comp").unwrap().is_reference());
        assert_eq!(
            MethodSpec::parse("product").unwrap().compensation,
            Compensation::Off
        );
        let e = MethodSpec::parse("sh:8+comp").unwrap_err();
        assert!(
            e.contains("sh:8+comp") && e.contains("built from the map's pixels"),
            "{e}"
        );
    }

    /// Sizes outside what the baselines accept are refused at parsing, in one line naming the
    /// range; the limits themselves parse.
    #[test]
    fn sizes_are_bounded_by_the_baselines_limits() {
        let e = MethodSpec::parse("sh:100000").unwrap_err();
        assert_eq!(
            e,
            format!("method `sh:100000`: band count 100000 is outside the allowed range 1..={MAX_BANDS}")
        );
        let (sh_over, sg_over) = (MAX_BANDS + 1, MAX_LOBES + 1);
        for bad in [
            "sh:0".to_string(),
            format!("pc/sh:{sh_over}"),
            "sg:0".into(),
            format!("sg:{sg_over}"),
            "sh:8/sg:100000".into(),
        ] {
            let e = MethodSpec::parse(&bad).unwrap_err();
            assert!(
                e.contains("outside the allowed range 1..=") && !e.contains('\n'),
                "{bad}: {e}"
            );
        }
        let e = MethodSpec::parse(&format!("sg:{sg_over}")).unwrap_err();
        assert!(
            e.contains(&format!(
                "lobe count {sg_over} is outside the allowed range 1..={MAX_LOBES}"
            )),
            "{e}"
        );
        let m = MethodSpec::parse(&format!("sh:{MAX_BANDS}/sg:{MAX_LOBES}")).unwrap();
        assert_eq!(
            (m.sampler_options.sh_bands, m.radiance_options.sg_lobes),
            (MAX_BANDS, MAX_LOBES)
        );
        let m = MethodSpec::parse("sh:1").unwrap();
        assert_eq!(m.radiance_options.sh_bands, 1);
    }
}
