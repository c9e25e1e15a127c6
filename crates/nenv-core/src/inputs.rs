//! The one source of a method's inputs: [`MethodInputs`], what the command line, the renderer, the
//! evaluator (and bindings outside the workspace) build a method from.
//!
//! A [`MethodInputs`] is told where the inputs are (a map file with its [`InvalidPolicy`], or a
//! map already in memory; a model folder with its engine (`neural::Engine`)) and loads
//! each only when a method asks for it through [`Inputs`], once: the map is decoded at most once
//! however many methods use it, the model loaded at most once, and the spherical-harmonics and
//! spherical-Gaussian fits made once per size, with the time each took
//! ([`MethodInputs::sh_fit_s`], [`MethodInputs::sg_fit_s`]).
//!
//! Nothing is printed here. What the loaders noticed comes back as [`InputWarning`]s
//! ([`MethodInputs::warnings`]), and a model trained on another file than the map is found by
//! [`MethodInputs::model_source_warning`] (or [`check_model_source`] for two paths): each front end
//! shows them its own way. A missing input is an error naming the method that asked and the key
//! the front end calls it by ([`InputNames`]: a flag such as `--model DIR`, or a scene key such
//! as `environment.map` with the scene file).
//!
//! Threads: a [`MethodInputs`] is `Send + Sync`; concurrent callers of the same input wait for the
//! one load, so it can be held in an `Arc` and used from several threads.

use crate::baseline::{SgRadiance, ShRadiance};
use crate::io::{load_map, InvalidPolicy, LoadOptions};
use crate::method::Inputs;
use crate::{EnvMap, NenvError, Result};
use std::collections::HashMap;
use std::fmt;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::Instant;

#[cfg(feature = "neural")]
use crate::neural::{Engine, LoadOptions as ModelOptions, Manifest, NeuralModel};

/// Something a front end should tell the user about its inputs; nothing stops.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum InputWarning {
    /// What the map's loader noticed: pixels replaced under [`InvalidPolicy::ReplaceWithZero`],
    /// EXR layers or chroma channels it did not read.
    Map {
        /// The map file.
        path: PathBuf,
        /// What the loader said.
        message: String,
    },
    /// The model's manifest names another source file than the map (by SHA-256): the model still
    /// samples and evaluates its own density and radiance, which need not follow this map.
    ModelOfAnotherMap {
        /// The map file.
        map: PathBuf,
        /// The model folder.
        model: PathBuf,
        /// SHA-256 of the map file (hex).
        map_sha256: String,
        /// SHA-256 of the source map the manifest names (hex).
        model_sha256: String,
    },
}

impl fmt::Display for InputWarning {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            InputWarning::Map { path, message } => write!(f, "{}: {message}", path.display()),
            InputWarning::ModelOfAnotherMap {
                map,
                model,
                map_sha256,
                model_sha256,
            } => write!(
                f,
                "{}: the model in {} was trained on another file (sha256 {model_sha256}, this map {map_sha256})",
                map.display(),
                model.display()
            ),
        }
    }
}

/// What a front end calls each input, for the error when a method needs one it was not given.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct InputNames {
    /// The file the keys belong to (a scene file), named first; `None` for command-line flags.
    pub file: Option<PathBuf>,
    /// The map's key or flag (`environment.map`; by default `a map`).
    pub map: String,
    /// The model folder's key or flag (`--model DIR`, `environment.model`; by default
    /// `a trained model`).
    pub model: String,
}

impl Default for InputNames {
    fn default() -> Self {
        InputNames {
            file: None,
            map: "a map".into(),
            model: "a trained model".into(),
        }
    }
}

impl InputNames {
    /// The keys of a file (`environment.map` in `scene.toml`): errors read
    /// `scene.toml: environment.map: required by sampler `pc``.
    pub fn in_file(file: impl Into<PathBuf>, map: &str, model: &str) -> Self {
        InputNames {
            file: Some(file.into()),
            map: map.into(),
            model: model.into(),
        }
    }

    /// The error for `key`, missing, asked for by `method` (``sampler `pc` ``).
    pub fn missing(&self, key: &str, method: &str) -> NenvError {
        match &self.file {
            Some(file) => NenvError::format(file, format!("{key}: required by {method}")),
            None => NenvError::InvalidArgument(format!("{method} needs {key}")),
        }
    }
}

/// A fit of one size and the seconds it took.
type FitCache<T> = Mutex<HashMap<usize, (Arc<T>, f64)>>;

/// The map and what is made from it: shared by [`MethodInputs::for_model`]'s copies.
#[derive(Default)]
struct MapState {
    map: Mutex<Option<Arc<EnvMap>>>,
    sh: FitCache<ShRadiance>,
    sg: FitCache<SgRadiance>,
    warnings: Mutex<Vec<InputWarning>>,
}

/// Where a method's inputs are, loaded on first use and kept (see the module documentation).
#[derive(Default)]
pub struct MethodInputs {
    map_path: Option<PathBuf>,
    invalid: InvalidPolicy,
    shared: Arc<MapState>,
    #[cfg(feature = "neural")]
    model_dir: Option<PathBuf>,
    #[cfg(feature = "neural")]
    engine: Engine,
    #[cfg(feature = "neural")]
    model: Mutex<Option<Arc<NeuralModel>>>,
    names: InputNames,
}

/// The guarded value, also after a panic in another holder (every value here is written whole).
fn lock<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    m.lock().unwrap_or_else(|e| e.into_inner())
}

/// The fit of size `n` in `cache`, made by `fit` (and timed) the first time.
fn cached_fit<T>(cache: &FitCache<T>, n: usize, fit: impl FnOnce() -> Result<T>) -> Result<Arc<T>> {
    let mut fits = lock(cache);
    if let Some((f, _)) = fits.get(&n) {
        return Ok(f.clone());
    }
    let t = Instant::now();
    let f = Arc::new(fit()?);
    fits.insert(n, (f.clone(), t.elapsed().as_secs_f64()));
    Ok(f)
}

impl MethodInputs {
    /// No inputs: only the methods that need none build (`uniform`, `constant`).
    pub fn new() -> Self {
        Self::default()
    }

    /// The map in `path`, decoded (and validated with `invalid`) when a method first asks.
    pub fn with_map_file(mut self, path: impl Into<PathBuf>, invalid: InvalidPolicy) -> Self {
        self.map_path = Some(path.into());
        self.invalid = invalid;
        self
    }

    /// A map already in memory. A map file given as well is then only named (in warnings) and
    /// hashed ([`Self::model_source_warning`]), never decoded.
    pub fn with_map(self, map: impl Into<Arc<EnvMap>>) -> Self {
        *lock(&self.shared.map) = Some(map.into());
        self
    }

    /// The model folder `dir`, loaded on `engine` when a method first asks.
    #[cfg(feature = "neural")]
    pub fn with_model_dir(mut self, dir: impl Into<PathBuf>, engine: Engine) -> Self {
        self.model_dir = Some(dir.into());
        self.engine = engine;
        self
    }

    /// What the front end calls the inputs, for the error when one is missing.
    pub fn with_names(mut self, names: InputNames) -> Self {
        self.names = names;
        self
    }

    /// The same map, fits and warnings (each loaded or made once for all the copies) with the
    /// model folder `dir` instead of this one's (the evaluator's several models of one map).
    #[cfg(feature = "neural")]
    pub fn for_model(&self, dir: impl Into<PathBuf>, engine: Engine) -> MethodInputs {
        MethodInputs {
            map_path: self.map_path.clone(),
            invalid: self.invalid,
            shared: self.shared.clone(),
            model_dir: Some(dir.into()),
            engine,
            model: Mutex::new(None),
            names: self.names.clone(),
        }
    }

    /// The map file, where one was given.
    pub fn map_path(&self) -> Option<&Path> {
        self.map_path.as_deref()
    }

    /// The model folder, where one was given.
    #[cfg(feature = "neural")]
    pub fn model_dir(&self) -> Option<&Path> {
        self.model_dir.as_deref()
    }

    /// Whether a method has asked for the model (and it loaded).
    #[cfg(feature = "neural")]
    pub fn model_loaded(&self) -> bool {
        lock(&self.model).is_some()
    }

    /// What loading the inputs warned about so far, in order, each naming its file.
    pub fn warnings(&self) -> Vec<InputWarning> {
        lock(&self.shared.warnings).clone()
    }

    /// The seconds the spherical-harmonics fit with `bands` bands took, where it was made.
    pub fn sh_fit_s(&self, bands: usize) -> Option<f64> {
        lock(&self.shared.sh).get(&bands).map(|f| f.1)
    }

    /// The seconds the spherical-Gaussian fit with `lobes` lobes took, where it was made.
    pub fn sg_fit_s(&self, lobes: usize) -> Option<f64> {
        lock(&self.shared.sg).get(&lobes).map(|f| f.1)
    }

    /// Whether the model folder was trained on another file than the map file (both must be
    /// given; otherwise `None`). Reads the manifest and hashes the map file; decodes nothing and
    /// loads no model.
    #[cfg(feature = "neural")]
    pub fn model_source_warning(&self) -> Result<Option<InputWarning>> {
        match (&self.map_path, &self.model_dir) {
            (Some(map), Some(model)) => check_model_source(map, model),
            _ => Ok(None),
        }
    }
}

/// Whether the model folder `model` was trained on another file than `map`: reads its manifest
/// and hashes the map file (see [`model_of_another_map`]).
#[cfg(feature = "neural")]
pub fn check_model_source(map: &Path, model: &Path) -> Result<Option<InputWarning>> {
    let manifest = Manifest::read(&model.join("nenv.json"))?;
    let sha = crate::io::sha256_file(map)?;
    Ok(model_of_another_map(
        map,
        &sha,
        model,
        &manifest.source.sha256,
    ))
}

/// The one rule: a model whose manifest gives `model_sha256` as its source's hash was trained on
/// another file than the map of hash `map_sha256` unless the two are equal (hex, either case).
pub fn model_of_another_map(
    map: &Path,
    map_sha256: &str,
    model: &Path,
    model_sha256: &str,
) -> Option<InputWarning> {
    (!model_sha256.eq_ignore_ascii_case(map_sha256)).then(|| InputWarning::ModelOfAnotherMap {
        map: map.to_path_buf(),
        model: model.to_path_buf(),
        map_sha256: map_sha256.to_string(),
        model_sha256: model_sha256.to_string(),
    })
}

impl Inputs for MethodInputs {
    fn map(&self, method: &str) -> Result<Arc<EnvMap>> {
        let mut slot = lock(&self.shared.map);
        if let Some(m) = &*slot {
            return Ok(m.clone());
        }
        let path = self
            .map_path
            .as_ref()
            .ok_or_else(|| self.names.missing(&self.names.map, method))?;
        let opts = LoadOptions {
            invalid: self.invalid,
        };
        let loaded = load_map(path, &opts)?;
        lock(&self.shared.warnings).extend(loaded.warnings().into_iter().map(|message| {
            InputWarning::Map {
                path: path.clone(),
                message,
            }
        }));
        let map = Arc::new(loaded.map);
        *slot = Some(map.clone());
        Ok(map)
    }

    #[cfg(feature = "neural")]
    fn model(&self, method: &str) -> Result<Arc<NeuralModel>> {
        let mut slot = lock(&self.model);
        if let Some(m) = &*slot {
            return Ok(m.clone());
        }
        let dir = self
            .model_dir
            .as_ref()
            .ok_or_else(|| self.names.missing(&self.names.model, method))?;
        let opts = ModelOptions {
            engine: self.engine,
            ..ModelOptions::default()
        };
        let model = Arc::new(NeuralModel::load_with(dir, &opts)?);
        *slot = Some(model.clone());
        Ok(model)
    }

    fn sh(&self, method: &str, bands: usize) -> Result<Arc<ShRadiance>> {
        let map = self.map(method)?;
        cached_fit(&self.shared.sh, bands, || ShRadiance::project(&map, bands))
    }

    fn sg(&self, method: &str, lobes: usize) -> Result<Arc<SgRadiance>> {
        let map = self.map(method)?;
        cached_fit(&self.shared.sg, lobes, || SgRadiance::fit(&map, lobes))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::method::{build_radiance, build_sampler, build_sampler_with, RadianceOptions};
    use crate::{EnvRadiance, RadianceKind, SamplerKind};

    fn send_sync<T: Send + Sync>() {}

    /// A 16x8 EXR map with one NaN pixel, in `dir`.
    fn map_with_a_nan(dir: &Path) -> PathBuf {
        let mut px = vec![[1.0f32, 0.5, 0.25]; 16 * 8];
        px[5] = [f32::NAN, 0.0, 0.0];
        let path = dir.join("nan.exr");
        crate::io::write_exr(&path, 16, 8, &px).unwrap();
        path
    }

    #[test]
    fn the_map_is_decoded_once_and_its_warnings_come_back_once() {
        send_sync::<MethodInputs>();
        let tmp = tempfile::tempdir().unwrap();
        let path = map_with_a_nan(tmp.path());
        let inputs = MethodInputs::new().with_map_file(&path, InvalidPolicy::ReplaceWithZero);
        assert!(
            inputs.warnings().is_empty(),
            "nothing is read before a method asks"
        );
        // `sh` asks for the map twice (its grid, its projection): one decode, one warning.
        let s = build_sampler_with(SamplerKind::Sh, &inputs, &RadianceOptions::default()).unwrap();
        assert_eq!(s.name(), "sh");
        let a = inputs.map("x").unwrap();
        let b = inputs.map("y").unwrap();
        assert!(Arc::ptr_eq(&a, &b));
        let w = inputs.warnings();
        assert_eq!(w.len(), 1, "{w:?}");
        assert!(
            matches!(&w[0], InputWarning::Map { path: p, .. } if *p == path),
            "{w:?}"
        );
        assert!(w[0]
            .to_string()
            .starts_with(&format!("{}: ", path.display())));
        // The map's policy is the caller's: the default refuses the NaN, naming the file.
        let strict = MethodInputs::new().with_map_file(&path, InvalidPolicy::Error);
        let e = build_sampler(SamplerKind::Pc, &strict)
            .err()
            .unwrap()
            .to_string();
        assert!(e.contains("nan.exr") && e.contains("NaN"), "{e}");
    }

    #[test]
    fn fits_are_made_once_per_size_and_timed() {
        let map = EnvMap::from_fn(32, 16, |r, c| [1.0 + (r * c) as f32 * 0.01, 1.0, 0.5]).unwrap();
        let inputs = MethodInputs::new().with_map(map);
        assert_eq!(inputs.sh_fit_s(3), None);
        let a = inputs.sh("x", 3).unwrap();
        let b = inputs.sh("y", 3).unwrap();
        assert!(Arc::ptr_eq(&a, &b));
        assert!(inputs.sh_fit_s(3).unwrap() >= 0.0);
        assert_eq!(inputs.sh_fit_s(2), None);
        let c = inputs.sh("z", 2).unwrap();
        assert!(!Arc::ptr_eq(&a, &c));
        let g = inputs.sg("x", 2).unwrap();
        assert!(Arc::ptr_eq(&g, &inputs.sg("y", 2).unwrap()));
        assert!(inputs.sg_fit_s(2).is_some() && inputs.sg_fit_s(3).is_none());
        // The radiance built from the cached fit is the fit.
        let options = RadianceOptions {
            sh_bands: 3,
            ..RadianceOptions::default()
        };
        let r = build_radiance(RadianceKind::Sh, &inputs, &options).unwrap();
        let d = [glam::Vec3::Y, glam::Vec3::X];
        assert_eq!(r.eval(&d).unwrap(), a.eval(&d).unwrap());
    }

    #[test]
    fn a_missing_input_names_the_method_and_the_front_ends_key() {
        let none = MethodInputs::new();
        let e = build_sampler(SamplerKind::Pc, &none)
            .err()
            .unwrap()
            .to_string();
        assert!(e.contains("sampler `pc` needs a map"), "{e}");
        let scene = MethodInputs::new().with_names(InputNames::in_file(
            "s.toml",
            "environment.map",
            "environment.model",
        ));
        let e = build_sampler(SamplerKind::Hier, &scene)
            .err()
            .unwrap()
            .to_string();
        assert_eq!(e, "s.toml: environment.map: required by sampler `hier`");
        #[cfg(feature = "neural")]
        {
            let e = build_sampler(SamplerKind::Neural, &scene)
                .err()
                .unwrap()
                .to_string();
            assert_eq!(e, "s.toml: environment.model: required by sampler `neural`");
        }
    }

    #[cfg(feature = "neural")]
    #[test]
    fn a_model_of_another_file_is_found_without_loading_it() {
        let tmp = tempfile::tempdir().unwrap();
        let map = map_with_a_nan(tmp.path());
        let model = tmp.path().join("model");
        std::fs::create_dir(&model).unwrap();
        let fixture = Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("../../tests/fixtures/neural/analytic/nenv.json");
        let text = std::fs::read_to_string(&fixture).unwrap();
        let sha = crate::io::sha256_file(&map).unwrap();
        let mut json: serde_json::Value = serde_json::from_str(&text).unwrap();
        let inputs = || {
            MethodInputs::new()
                .with_map_file(&map, InvalidPolicy::Error)
                .with_model_dir(&model, Engine::Auto)
        };
        for (source, another) in [("0".repeat(64), true), (sha.to_ascii_uppercase(), false)] {
            json["source"]["sha256"] = serde_json::Value::String(source.clone());
            std::fs::write(model.join("nenv.json"), json.to_string()).unwrap();
            let i = inputs();
            let w = i.model_source_warning().unwrap();
            assert_eq!(w.is_some(), another, "{w:?}");
            if let Some(w) = w {
                assert_eq!(
                    w,
                    InputWarning::ModelOfAnotherMap {
                        map: map.clone(),
                        model: model.clone(),
                        map_sha256: sha.clone(),
                        model_sha256: source,
                    }
                );
                assert!(w.to_string().contains("was trained on another file"));
            }
            // The model was not loaded for it (its graphs are not even there).
            assert!(!i.model_loaded());
        }
        // Without a map file there is nothing to compare.
        let no_map = MethodInputs::new().with_model_dir(&model, Engine::Auto);
        assert_eq!(no_map.model_source_warning().unwrap(), None);
    }
}
