//! The environment as the renderer sees it: a sampler and a radiance source chosen independently,
//! a radiance scale and a rotation about +Y, with the time of every query counted.
//!
//! The rotation turns the map by `rotation` degrees about +Y (right-handed). It is applied the
//! same way to all three queries: sampled directions are turned into the world, and world
//! directions are turned back into the map's frame before `pdf` and radiance lookups. A rotation
//! keeps solid angle, so densities need no Jacobian.
//!
//! [`build_environment`] is the one place that turns a scene's `[environment]` table into an
//! [`Environment`]; maps and neural models are loaded there only when the choice needs them.

use crate::{RenderError, Result};
use glam::{Quat, Vec2, Vec3};
use nenv_core::io::LoadOptions;
use nenv_core::lookup::Filter;
use nenv_core::method::RadianceOptions;
use nenv_core::neural::NeuralModel;
use nenv_core::{
    build_radiance, build_sampler_with, EnvMap, EnvRadiance, EnvSampler, Inputs, NenvError,
    RadianceKind, SamplerKind, Samples,
};
use std::path::PathBuf;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, OnceLock};
use std::time::Instant;

/// A resolved `[environment]` table: paths are absolute (or relative to the working directory).
#[derive(Clone, Debug)]
pub struct EnvSpec {
    pub map: Option<PathBuf>,
    pub model: Option<PathBuf>,
    pub sampler: SamplerKind,
    pub radiance: RadianceKind,
    pub constant: [f32; 3],
    pub scale: f32,
    pub rotation_deg: f32,
    /// Reconstruction of the map between pixel centres (image radiance).
    pub filter: Filter,
    /// The scene file, for error messages.
    pub scene_path: PathBuf,
}

/// Builds the environment a scene asks for, through [`nenv_core::method`]'s factory. The map is
/// loaded only if the sampler or the radiance needs it, the model likewise, and each once.
pub fn build_environment(spec: &EnvSpec) -> Result<Environment> {
    let inputs = SceneInputs {
        spec,
        map: OnceLock::new(),
        model: OnceLock::new(),
    };
    let options = RadianceOptions {
        filter: spec.filter,
        constant: Vec3::from(spec.constant),
        ..RadianceOptions::default()
    };
    let sampler = build_sampler_with(spec.sampler, &inputs, &options)?;
    let radiance = build_radiance(spec.radiance, &inputs, &options)?;
    Ok(Environment::new(sampler, radiance)
        .with_scale(spec.scale)
        .with_rotation_deg(spec.rotation_deg))
}

/// The `[environment]` table's files, loaded on first use; a missing key is an error naming the
/// scene file and the key.
struct SceneInputs<'a> {
    spec: &'a EnvSpec,
    map: OnceLock<Arc<EnvMap>>,
    model: OnceLock<Arc<NeuralModel>>,
}

impl SceneInputs<'_> {
    fn missing(&self, key: &str, method: &str) -> NenvError {
        NenvError::format(
            &self.spec.scene_path,
            format!("environment.{key}: required by {method}"),
        )
    }
}

impl Inputs for SceneInputs<'_> {
    fn map(&self, method: &str) -> nenv_core::Result<Arc<EnvMap>> {
        if let Some(m) = self.map.get() {
            return Ok(m.clone());
        }
        let path = self
            .spec
            .map
            .as_ref()
            .ok_or_else(|| self.missing("map", method))?;
        let map = Arc::new(nenv_core::io::load_map(path, &LoadOptions::default())?.map);
        Ok(self.map.get_or_init(|| map).clone())
    }

    fn model(&self, method: &str) -> nenv_core::Result<Arc<NeuralModel>> {
        if let Some(m) = self.model.get() {
            return Ok(m.clone());
        }
        let dir = self
            .spec
            .model
            .as_ref()
            .ok_or_else(|| self.missing("model", method))?;
        let model = Arc::new(NeuralModel::load(dir)?);
        Ok(self.model.get_or_init(|| model).clone())
    }
}

/// Time spent in, and work done by, the environment's queries (summed over threads).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct EnvStats {
    pub sample_calls: u64,
    pub sample_dirs: u64,
    pub sample_s: f64,
    pub pdf_calls: u64,
    pub pdf_dirs: u64,
    pub pdf_s: f64,
    pub eval_calls: u64,
    pub eval_dirs: u64,
    pub eval_s: f64,
}

impl EnvStats {
    pub fn total_s(&self) -> f64 {
        self.sample_s + self.pdf_s + self.eval_s
    }
}

#[derive(Default)]
struct Counter {
    calls: AtomicU64,
    dirs: AtomicU64,
    nanos: AtomicU64,
}

impl Counter {
    fn add(&self, dirs: usize, start: Instant) {
        self.calls.fetch_add(1, Ordering::Relaxed);
        self.dirs.fetch_add(dirs as u64, Ordering::Relaxed);
        self.nanos
            .fetch_add(start.elapsed().as_nanos() as u64, Ordering::Relaxed);
    }

    fn read(&self) -> (u64, u64, f64) {
        (
            self.calls.load(Ordering::Relaxed),
            self.dirs.load(Ordering::Relaxed),
            self.nanos.load(Ordering::Relaxed) as f64 * 1e-9,
        )
    }
}

/// A sampler and a radiance source, scaled and rotated, with timers.
pub struct Environment {
    sampler: Box<dyn EnvSampler>,
    radiance: Box<dyn EnvRadiance>,
    scale: f32,
    to_world: Quat,
    to_map: Quat,
    rotated: bool,
    sample_t: Counter,
    pdf_t: Counter,
    eval_t: Counter,
}

impl Environment {
    pub fn new(sampler: Box<dyn EnvSampler>, radiance: Box<dyn EnvRadiance>) -> Environment {
        Environment {
            sampler,
            radiance,
            scale: 1.0,
            to_world: Quat::IDENTITY,
            to_map: Quat::IDENTITY,
            rotated: false,
            sample_t: Counter::default(),
            pdf_t: Counter::default(),
            eval_t: Counter::default(),
        }
    }

    /// Multiplies every radiance value by `scale`.
    pub fn with_scale(mut self, scale: f32) -> Environment {
        self.scale = scale;
        self
    }

    /// Turns the map by `deg` degrees about +Y.
    pub fn with_rotation_deg(mut self, deg: f32) -> Environment {
        self.to_world = Quat::from_rotation_y(deg.to_radians());
        self.to_map = self.to_world.inverse();
        self.rotated = deg.rem_euclid(360.0) != 0.0;
        self
    }

    pub fn sampler_name(&self) -> &str {
        self.sampler.name()
    }

    /// World directions and their solid-angle densities for points of the unit square.
    pub fn sample(&self, u: &[Vec2]) -> Result<Samples> {
        let start = Instant::now();
        let mut s = self.sampler.sample(u)?;
        if s.dirs.len() != u.len() || s.pdf.len() != u.len() {
            return Err(RenderError::Other(format!(
                "sampler `{}` returned {} samples for {} inputs",
                self.sampler.name(),
                s.dirs.len(),
                u.len()
            )));
        }
        if self.rotated {
            for d in &mut s.dirs {
                *d = self.to_world * *d;
            }
        }
        self.sample_t.add(u.len(), start);
        Ok(s)
    }

    /// Solid-angle density of the environment's sampler at world directions.
    pub fn pdf(&self, dirs: &[Vec3]) -> Result<Vec<f32>> {
        let start = Instant::now();
        let p = if self.rotated {
            let local: Vec<Vec3> = dirs.iter().map(|&d| self.to_map * d).collect();
            self.sampler.pdf(&local)?
        } else {
            self.sampler.pdf(dirs)?
        };
        if p.len() != dirs.len() {
            return Err(RenderError::Other(format!(
                "sampler `{}` returned {} densities for {} directions",
                self.sampler.name(),
                p.len(),
                dirs.len()
            )));
        }
        self.pdf_t.add(dirs.len(), start);
        Ok(p)
    }

    /// Scaled radiance arriving from world directions.
    pub fn eval(&self, dirs: &[Vec3]) -> Result<Vec<Vec3>> {
        let start = Instant::now();
        let mut l = if self.rotated {
            let local: Vec<Vec3> = dirs.iter().map(|&d| self.to_map * d).collect();
            self.radiance.eval(&local)?
        } else {
            self.radiance.eval(dirs)?
        };
        if l.len() != dirs.len() {
            return Err(RenderError::Other(format!(
                "radiance returned {} values for {} directions",
                l.len(),
                dirs.len()
            )));
        }
        if self.scale != 1.0 {
            for v in &mut l {
                *v *= self.scale;
            }
        }
        self.eval_t.add(dirs.len(), start);
        Ok(l)
    }

    pub fn stats(&self) -> EnvStats {
        let (sample_calls, sample_dirs, sample_s) = self.sample_t.read();
        let (pdf_calls, pdf_dirs, pdf_s) = self.pdf_t.read();
        let (eval_calls, eval_dirs, eval_s) = self.eval_t.read();
        EnvStats {
            sample_calls,
            sample_dirs,
            sample_s,
            pdf_calls,
            pdf_dirs,
            pdf_s,
            eval_calls,
            eval_dirs,
            eval_s,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A sampler that always returns +X (density 1) and reports density 2 only around +X: enough
    /// to see which frame each query runs in.
    struct Pointy;
    impl EnvSampler for Pointy {
        fn name(&self) -> &str {
            "pointy"
        }
        fn sample_into(
            &self,
            _u: &[Vec2],
            dirs: &mut [Vec3],
            pdf: &mut [f32],
        ) -> nenv_core::Result<()> {
            dirs.fill(Vec3::X);
            pdf.fill(1.0);
            Ok(())
        }
        fn pdf_into(&self, d: &[Vec3], pdf: &mut [f32]) -> nenv_core::Result<()> {
            for (d, p) in d.iter().zip(pdf.iter_mut()) {
                *p = if d.x > 0.99 { 2.0 } else { 0.5 };
            }
            Ok(())
        }
    }
    struct XRadiance;
    impl EnvRadiance for XRadiance {
        fn eval_into(&self, d: &[Vec3], out: &mut [Vec3]) -> nenv_core::Result<()> {
            for (d, o) in d.iter().zip(out.iter_mut()) {
                *o = Vec3::splat(d.x.max(0.0));
            }
            Ok(())
        }
    }

    #[test]
    fn rotation_is_applied_consistently() {
        let env = Environment::new(Box::new(Pointy), Box::new(XRadiance))
            .with_scale(3.0)
            .with_rotation_deg(90.0);
        let s = env.sample(&[Vec2::splat(0.5)]).unwrap();
        // +X turned by 90 degrees about +Y is -Z.
        assert!((s.dirs[0] - -Vec3::Z).length() < 1e-6, "{}", s.dirs[0]);
        // The sampled direction, asked back, lands on the map's +X.
        assert_eq!(env.pdf(&s.dirs).unwrap(), vec![2.0]);
        assert!((env.eval(&s.dirs).unwrap()[0] - Vec3::splat(3.0)).length() < 1e-5);
        assert_eq!(env.pdf(&[Vec3::X]).unwrap(), vec![0.5]);
        let st = env.stats();
        assert_eq!((st.sample_calls, st.pdf_calls, st.eval_calls), (1, 2, 1));
        assert_eq!(st.pdf_dirs, 2);
    }

    #[test]
    fn missing_inputs_name_the_key() {
        let spec = EnvSpec {
            map: None,
            model: None,
            sampler: SamplerKind::Pc,
            radiance: RadianceKind::Constant,
            constant: [1.0; 3],
            scale: 1.0,
            rotation_deg: 0.0,
            filter: Filter::Nearest,
            scene_path: "s.toml".into(),
        };
        let e = build_environment(&spec).err().unwrap().to_string();
        assert!(e.contains("s.toml") && e.contains("environment.map"), "{e}");
        assert!(e.contains("required by sampler `pc`"), "{e}");
        let spec = EnvSpec {
            sampler: SamplerKind::Uniform,
            radiance: RadianceKind::Neural,
            ..spec
        };
        let e = build_environment(&spec).err().unwrap().to_string();
        assert!(e.contains("environment.model"), "{e}");
    }
}
