//! The methods nenv offers, named once, and the one factory that builds them.
//!
//! [`SamplerKind`] names every importance sampler and [`RadianceKind`] every radiance source. The
//! command line (clap), scene files (serde) and tables all use these two enums and their
//! [`SamplerKind::name`] / [`RadianceKind::name`]; [`build_sampler`] and [`build_radiance`] hold
//! the one `match` that turns a kind into an implementation. Adding a method is one variant and
//! one arm.
//!
//! What a method is built from (a map, a trained model) comes through [`Inputs`], asked only when
//! the chosen method needs it: a scene that samples `uniform` with `constant` radiance never opens
//! its map, and ONNX Runtime is loaded only for a neural choice. [`crate::inputs::MethodInputs`] is
//! the implementation every front end uses (lazy, caching, naming the flag or scene key that is
//! missing); [`Loaded`] holds inputs already in memory.
//!
//! Without the `neural` feature the neural kinds still parse (scene files and tables keep one
//! vocabulary) but building one is an error that says so.

use crate::baseline::{SgRadiance, ShRadiance, Tabulated, DEFAULT_SG_LOBES, DEFAULT_SH_BANDS};
use crate::lookup::{Filter, ImageRadiance};
#[cfg(feature = "neural")]
use crate::neural::{NeuralModel, NeuralRadiance, NeuralSampler};
use crate::product::ProductSampler;
use crate::tabular::{Alias2D, Hierarchical2D, PiecewiseConstant2D};
use crate::{ConstantRadiance, EnvMap, EnvRadiance, EnvSampler, NenvError, Result, UniformSphere};
use glam::Vec3;
use std::sync::Arc;

use crate::kinds::kinds;

kinds! {
    /// An importance sampler of directions (`pc` by default).
    #[derive(Default)]
    pub enum SamplerKind ("sampler") {
        /// Piecewise-constant 2D (marginal over rows, conditional per row), built from the map.
        #[default]
        Pc = "pc" | "piecewise",
        /// Hierarchical warping over a MIP pyramid of the map's weights.
        Hier = "hier" | "hierarchical",
        /// Alias tables (Walker / Vose) over rows, then columns: O(1) per sample.
        Alias = "alias",
        /// The map times each shading point's BSDF proxy (cosine, GGX lobe), exact (the map
        /// alone where there is no shading point).
        Product = "product",
        /// The trained flow of a model folder, through ONNX Runtime.
        Neural = "neural",
        /// Uniform on the sphere (ignores the map).
        Uniform = "uniform",
        /// The map's spherical-harmonics approximation ([`RadianceKind::Sh`]), tabulated on the
        /// map's grid and sampled exactly (see [`crate::baseline::Tabulated`]).
        Sh = "sh",
        /// The map's spherical-Gaussian approximation ([`RadianceKind::Sg`]), tabulated on the
        /// map's grid and sampled exactly.
        Sg = "sg",
    }
}

kinds! {
    /// A source of radiance (`image` by default).
    #[derive(Default)]
    pub enum RadianceKind ("radiance") {
        /// A lookup in the map, reconstructed with a [`Filter`] (bilinear by default).
        #[default]
        Image = "image",
        /// The trained radiance network (SIREN) of a model folder, through ONNX Runtime.
        Neural = "neural",
        /// The same radiance in every direction (white-furnace scenes).
        Constant = "constant",
        /// Spherical harmonics projected from the map ([`RadianceOptions::sh_bands`] bands),
        /// clamped at 0 (see [`crate::baseline::ShRadiance`]).
        Sh = "sh",
        /// A spherical-Gaussian mixture fitted to the map ([`RadianceOptions::sg_lobes`] lobes;
        /// see [`crate::baseline::SgRadiance`]).
        Sg = "sg",
    }
}

impl SamplerKind {
    /// The exact samplers built from the map's pixels (the ground truth of every comparison).
    pub const TABULAR: [SamplerKind; 3] = [SamplerKind::Pc, SamplerKind::Hier, SamplerKind::Alias];

    /// The samplers built from the map's pixels, whose distribution MIS compensation can replace
    /// by that of `max(Y - c, 0)`: the tabular ones and the product sampler.
    pub const FROM_PIXELS: [SamplerKind; 4] = [
        SamplerKind::Pc,
        SamplerKind::Hier,
        SamplerKind::Alias,
        SamplerKind::Product,
    ];
}

/// What a method is built from, asked for only when the method needs it. `method` names the
/// method that asks (``sampler `pc` ``), for error messages.
pub trait Inputs {
    /// The environment map.
    fn map(&self, method: &str) -> Result<Arc<EnvMap>>;
    /// The trained model folder, loaded.
    #[cfg(feature = "neural")]
    fn model(&self, method: &str) -> Result<Arc<NeuralModel>>;

    /// The map's spherical-harmonics projection with `bands` bands. By default projected from
    /// [`Inputs::map`] on every call; an implementation may keep it (the `sh` sampler and the
    /// `sh` radiance share one projection).
    fn sh(&self, method: &str, bands: usize) -> Result<Arc<ShRadiance>> {
        Ok(Arc::new(ShRadiance::project(&*self.map(method)?, bands)?))
    }

    /// The map's spherical-Gaussian fit with `lobes` lobes. By default fitted from
    /// [`Inputs::map`] on every call; an implementation may keep it.
    fn sg(&self, method: &str, lobes: usize) -> Result<Arc<SgRadiance>> {
        Ok(Arc::new(SgRadiance::fit(&*self.map(method)?, lobes)?))
    }
}

/// Inputs that are already loaded; a missing one is an error naming the method that needs it.
#[derive(Clone, Debug, Default)]
pub struct Loaded {
    /// The environment map, if loaded.
    pub map: Option<Arc<EnvMap>>,
    /// The trained model, if loaded.
    #[cfg(feature = "neural")]
    pub model: Option<Arc<NeuralModel>>,
}

impl Loaded {
    /// Only a map.
    pub fn map(map: impl Into<Arc<EnvMap>>) -> Self {
        Loaded {
            map: Some(map.into()),
            #[cfg(feature = "neural")]
            model: None,
        }
    }

    /// Only a model.
    #[cfg(feature = "neural")]
    pub fn model(model: impl Into<Arc<NeuralModel>>) -> Self {
        Loaded {
            map: None,
            model: Some(model.into()),
        }
    }
}

impl Inputs for Loaded {
    fn map(&self, method: &str) -> Result<Arc<EnvMap>> {
        self.map
            .clone()
            .ok_or_else(|| NenvError::InvalidArgument(format!("{method} needs a map")))
    }

    #[cfg(feature = "neural")]
    fn model(&self, method: &str) -> Result<Arc<NeuralModel>> {
        self.model
            .clone()
            .ok_or_else(|| NenvError::InvalidArgument(format!("{method} needs a trained model")))
    }
}

/// Settings of the methods that have any. The samplers that tabulate an approximation (`sh`,
/// `sg`) sample the radiance these same settings build.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RadianceOptions {
    /// Reconstruction between pixel centres for [`RadianceKind::Image`].
    pub filter: Filter,
    /// The radiance of [`RadianceKind::Constant`].
    pub constant: Vec3,
    /// Band count of the spherical-harmonics methods (`bands^2` coefficients per channel).
    pub sh_bands: usize,
    /// Lobe count of the spherical-Gaussian methods.
    pub sg_lobes: usize,
}

impl Default for RadianceOptions {
    fn default() -> Self {
        RadianceOptions {
            filter: Filter::default(),
            constant: Vec3::ONE,
            sh_bands: DEFAULT_SH_BANDS,
            sg_lobes: DEFAULT_SG_LOBES,
        }
    }
}

/// Builds the sampler of a kind with default settings. Asks `inputs` only for what that kind
/// needs.
pub fn build_sampler(kind: SamplerKind, inputs: &dyn Inputs) -> Result<Box<dyn EnvSampler>> {
    build_sampler_with(kind, inputs, &RadianceOptions::default())
}

/// Builds the sampler of a kind with `options` (used by the samplers of an approximation).
pub fn build_sampler_with(
    kind: SamplerKind,
    inputs: &dyn Inputs,
    options: &RadianceOptions,
) -> Result<Box<dyn EnvSampler>> {
    let who = format!("sampler `{kind}`");
    Ok(match kind {
        SamplerKind::Pc => Box::new(PiecewiseConstant2D::new(&*inputs.map(&who)?)),
        SamplerKind::Hier => Box::new(Hierarchical2D::new(&*inputs.map(&who)?)),
        SamplerKind::Alias => Box::new(Alias2D::new(&*inputs.map(&who)?)),
        SamplerKind::Product => Box::new(ProductSampler::new(&*inputs.map(&who)?)),
        #[cfg(feature = "neural")]
        SamplerKind::Neural => Box::new(NeuralSampler::new(inputs.model(&who)?)),
        #[cfg(not(feature = "neural"))]
        SamplerKind::Neural => return Err(without_neural(&who)),
        SamplerKind::Uniform => Box::new(UniformSphere),
        SamplerKind::Sh => {
            let map = inputs.map(&who)?;
            let sh = inputs.sh(&who, options.sh_bands)?;
            Box::new(Tabulated::new(
                "sh",
                &sh.at_unit_scale(),
                map.width(),
                map.height(),
            )?)
        }
        SamplerKind::Sg => {
            let map = inputs.map(&who)?;
            let sg = inputs.sg(&who, options.sg_lobes)?;
            Box::new(Tabulated::new(
                "sg",
                &sg.at_unit_scale(),
                map.width(),
                map.height(),
            )?)
        }
    })
}

/// The error for a neural method in a build without the `neural` feature.
#[cfg(not(feature = "neural"))]
fn without_neural(who: &str) -> NenvError {
    NenvError::InvalidArgument(format!(
        "{who} needs nenv-core's `neural` cargo feature (this build has no ONNX support)"
    ))
}

/// Builds the radiance source of a kind. Asks `inputs` only for what that kind needs.
pub fn build_radiance(
    kind: RadianceKind,
    inputs: &dyn Inputs,
    options: &RadianceOptions,
) -> Result<Box<dyn EnvRadiance>> {
    let who = format!("radiance `{kind}`");
    Ok(match kind {
        RadianceKind::Image => Box::new(ImageRadiance::new(inputs.map(&who)?, options.filter)),
        #[cfg(feature = "neural")]
        RadianceKind::Neural => Box::new(NeuralRadiance::new(inputs.model(&who)?)),
        #[cfg(not(feature = "neural"))]
        RadianceKind::Neural => return Err(without_neural(&who)),
        RadianceKind::Constant => Box::new(ConstantRadiance(options.constant)),
        RadianceKind::Sh => Box::new((*inputs.sh(&who, options.sh_bands)?).clone()),
        RadianceKind::Sg => Box::new((*inputs.sg(&who, options.sg_lobes)?).clone()),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_parse_back_and_aliases_are_accepted() {
        for &k in SamplerKind::all() {
            assert_eq!(k.name().parse::<SamplerKind>().unwrap(), k);
            assert_eq!(k.to_string(), k.name());
        }
        for &k in RadianceKind::all() {
            assert_eq!(k.name().parse::<RadianceKind>().unwrap(), k);
        }
        assert_eq!("HIER".parse::<SamplerKind>().unwrap(), SamplerKind::Hier);
        assert_eq!("piecewise".parse::<SamplerKind>().unwrap(), SamplerKind::Pc);
        let e = "sobol".parse::<SamplerKind>().unwrap_err().to_string();
        assert!(e.contains("sobol") && e.contains("pc, hier"), "{e}");
        // Scene files use the same names.
        let k: SamplerKind = serde_json::from_str("\"hierarchical\"").unwrap();
        assert_eq!(k, SamplerKind::Hier);
        assert_eq!(
            serde_json::to_string(&RadianceKind::Image).unwrap(),
            "\"image\""
        );
    }

    #[test]
    fn the_factory_asks_only_for_what_a_method_needs() {
        let none = Loaded::default();
        assert_eq!(
            build_sampler(SamplerKind::Uniform, &none).unwrap().name(),
            "uniform"
        );
        assert!(build_radiance(RadianceKind::Constant, &none, &RadianceOptions::default()).is_ok());
        let e = build_sampler(SamplerKind::Pc, &none)
            .err()
            .unwrap()
            .to_string();
        assert!(e.contains("sampler `pc` needs a map"), "{e}");
        let e = build_radiance(RadianceKind::Neural, &none, &RadianceOptions::default())
            .err()
            .unwrap()
            .to_string();
        #[cfg(feature = "neural")]
        assert!(e.contains("radiance `neural` needs a trained model"), "{e}");
        #[cfg(not(feature = "neural"))]
        assert!(
            e.contains("radiance `neural` needs nenv-core's `neural`"),
            "{e}"
        );
        let map = Loaded::map(EnvMap::constant(8, 4, [1.0; 3]).unwrap());
        for &k in &SamplerKind::TABULAR {
            assert_eq!(build_sampler(k, &map).unwrap().name(), k.name());
        }
    }

    #[test]
    fn the_baselines_build_from_a_map_with_their_settings() {
        let map = Loaded::map(
            EnvMap::from_fn(32, 16, |r, c| [1.0 + (r * c) as f32 * 0.01, 1.0, 0.5]).unwrap(),
        );
        let options = RadianceOptions {
            sh_bands: 3,
            sg_lobes: 4,
            ..RadianceOptions::default()
        };
        for kind in [SamplerKind::Sh, SamplerKind::Sg] {
            let s = build_sampler_with(kind, &map, &options).unwrap();
            assert_eq!(s.name(), kind.name());
            let out = s.sample(&[glam::Vec2::splat(0.3)]).unwrap();
            assert_eq!(s.pdf(&out.dirs).unwrap(), out.pdf);
        }
        for kind in [RadianceKind::Sh, RadianceKind::Sg] {
            let r = build_radiance(kind, &map, &options).unwrap();
            let v = r.eval(&[Vec3::Y]).unwrap()[0];
            assert!(v.min_element() > 0.0 && v.is_finite(), "{kind}: {v}");
        }
        let e = build_radiance(
            RadianceKind::Sh,
            &map,
            &RadianceOptions {
                sh_bands: 0,
                ..options
            },
        )
        .err()
        .unwrap()
        .to_string();
        assert!(e.contains("band count 0"), "{e}");
    }
}
