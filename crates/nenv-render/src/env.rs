//! The environment as the renderer sees it: a sampler and a radiance source chosen independently,
//! a radiance scale and a rotation about +Y, with the time of every query counted.
//!
//! The rotation turns the map by `rotation` degrees about +Y (right-handed). It is applied the
//! same way to all three queries: sampled directions are turned into the world, and world
//! directions are turned back into the map's frame before `pdf` and radiance lookups. A rotation
//! keeps solid angle, so densities need no Jacobian.
//!
//! MIS compensation of the light samples is [`nenv_core::compensation`]'s (re-exported here).
//!
//! [`build_environment`] is the one place that turns a scene's `[environment]` table into an
//! [`Environment`]; maps and neural models are loaded there only when the choice needs them.

use crate::{RenderError, Result};
use glam::{Quat, Vec2, Vec3};
pub use nenv_core::compensation::{compensated_map, mean_luminance, Compensation};
use nenv_core::io::InvalidPolicy;
use nenv_core::lookup::Filter;
use nenv_core::method::RadianceOptions;
use nenv_core::neural::Engine;
use nenv_core::product::{ProductFrame, ProductSampler, Proxy};
use nenv_core::{
    build_radiance, build_sampler_with, EnvRadiance, EnvSampler, InputNames, Inputs, Loaded,
    MethodInputs, RadianceKind, SamplerKind, Samples,
};
use std::path::PathBuf;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::Instant;

/// A resolved `[environment]` table: paths are absolute (or relative to the working directory).
#[derive(Clone, Debug)]
pub struct EnvSpec {
    pub map: Option<PathBuf>,
    pub model: Option<PathBuf>,
    /// Which engine runs the neural model.
    pub engine: Engine,
    pub sampler: SamplerKind,
    pub radiance: RadianceKind,
    pub constant: [f32; 3],
    pub scale: f32,
    pub rotation_deg: f32,
    /// Reconstruction of the map between pixel centres (image radiance).
    pub filter: Filter,
    /// The scene file, for error messages.
    pub scene_path: PathBuf,
    /// MIS compensation of the light samples.
    pub compensation: Compensation,
}

/// Which distribution light samples come from: the full one, or the compensated one where the
/// environment has it and the light samples are combined with BSDF samples.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum LightSampling {
    Full,
    Compensated,
}

/// Builds the environment a scene asks for, through [`nenv_core::method`]'s factory and one
/// [`MethodInputs`]: the map is loaded only if the sampler or the radiance needs it, the model
/// likewise, and each once; a missing one is an error naming the scene file and its key.
pub fn build_environment(spec: &EnvSpec) -> Result<Environment> {
    spec.compensation.check(spec.sampler).map_err(|cause| {
        RenderError::scene(
            &spec.scene_path,
            format!("environment.compensation: {cause}"),
        )
    })?;
    let mut inputs = MethodInputs::new().with_names(InputNames::in_file(
        &spec.scene_path,
        "environment.map",
        "environment.model",
    ));
    if let Some(map) = &spec.map {
        inputs = inputs.with_map_file(map, InvalidPolicy::Error);
    }
    if let Some(model) = &spec.model {
        inputs = inputs.with_model_dir(model, spec.engine);
    }
    let options = RadianceOptions {
        filter: spec.filter,
        constant: Vec3::from(spec.constant),
        ..RadianceOptions::default()
    };
    let sampler = build_sampler_with(spec.sampler, &inputs, &options)?;
    let radiance = build_radiance(spec.radiance, &inputs, &options)?;
    let mut env = Environment::new(sampler, radiance)
        .with_scale(spec.scale)
        .with_rotation_deg(spec.rotation_deg);
    if spec.compensation.applies(spec.sampler) {
        let map = inputs.map("environment.compensation")?;
        if let Some(c) = spec.compensation.level(&map, spec.sampler) {
            env.compensation_level = Some(c);
            if let Some(m) = compensated_map(&map, c) {
                let sampler = build_sampler_with(spec.sampler, &Loaded::map(m), &options)?;
                env.compensated = Some(sampler);
            }
        }
    }
    env.warnings = inputs.warnings().iter().map(|w| w.to_string()).collect();
    Ok(env)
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

/// A caller's buffer for the directions turned into the map's frame (a renderer keeps one per
/// thread, so that rotated queries allocate nothing).
#[derive(Default)]
pub struct EnvScratch {
    local: Vec<Vec3>,
}

/// A sampler and a radiance source, scaled and rotated, with timers.
pub struct Environment {
    sampler: Box<dyn EnvSampler>,
    /// The sampler of `max(Y - c, 0)`, where compensation is on and that is not zero everywhere.
    compensated: Option<Box<dyn EnvSampler>>,
    compensation_level: Option<f64>,
    radiance: Box<dyn EnvRadiance>,
    scale: f32,
    to_world: Quat,
    to_map: Quat,
    rotated: bool,
    sample_t: Counter,
    pdf_t: Counter,
    eval_t: Counter,
    warnings: Vec<String>,
}

impl Environment {
    pub fn new(sampler: Box<dyn EnvSampler>, radiance: Box<dyn EnvRadiance>) -> Environment {
        Environment {
            sampler,
            compensated: None,
            compensation_level: None,
            radiance,
            scale: 1.0,
            to_world: Quat::IDENTITY,
            to_map: Quat::IDENTITY,
            rotated: false,
            sample_t: Counter::default(),
            pdf_t: Counter::default(),
            eval_t: Counter::default(),
            warnings: Vec::new(),
        }
    }

    /// What building the environment warned about (the map's loader: several EXR layers,
    /// luminance/chroma channels read as grey), each naming the file; the caller shows them.
    pub fn warnings(&self) -> &[String] {
        &self.warnings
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

    /// Uses `sampler` for the light samples that MIS combines with BSDF samples (a sampler of
    /// `max(Y - c, 0)` for MIS compensation; see the module documentation).
    pub fn with_compensated(mut self, sampler: Box<dyn EnvSampler>) -> Environment {
        self.compensated = Some(sampler);
        self
    }

    /// The compensation level `c` where compensation was asked for, and whether the compensated
    /// distribution is in use (`false`: it was zero everywhere, the full one is used).
    pub fn compensation(&self) -> Option<(f64, bool)> {
        self.compensation_level
            .map(|c| (c, self.compensated.is_some()))
    }

    fn light_sampler(&self, which: LightSampling) -> &dyn EnvSampler {
        match (which, &self.compensated) {
            (LightSampling::Compensated, Some(s)) => s.as_ref(),
            _ => self.sampler.as_ref(),
        }
    }

    /// The product sampler behind the distribution `which`, where the scene asked for one
    /// (`sampler = "product"`): light samples then come from [`Self::product_sample_into`].
    pub fn product(&self, which: LightSampling) -> Option<&ProductSampler> {
        nenv_core::product::as_product(self.light_sampler(which))
    }

    /// Product sampling at a batch of shading points, one sample each: for shading point `i` of
    /// world proxy `proxies[i]`, the world direction of `u[i]` (into `dirs`), its density (into
    /// `pdf`) and the frame's normalization (into `norms`, for [`Self::product_pdf_into`]).
    /// `frame` is the caller's buffer. Without a product sampler behind `which`, an error.
    #[allow(clippy::too_many_arguments)]
    pub fn product_sample_into(
        &self,
        which: LightSampling,
        proxies: &[Proxy],
        u: &[Vec2],
        dirs: &mut [Vec3],
        pdf: &mut [f32],
        norms: &mut [f32],
        frame: &mut ProductFrame,
    ) -> Result<()> {
        let start = Instant::now();
        let sampler = self.product_or_err(which)?;
        if self.rotated {
            let local: Vec<Proxy> = proxies.iter().map(|&p| self.proxy_in_map(p)).collect();
            sampler.sample_batch(frame, &local, u, dirs, pdf, norms)?;
            for d in dirs.iter_mut() {
                *d = self.to_world * *d;
            }
        } else {
            sampler.sample_batch(frame, proxies, u, dirs, pdf, norms)?;
        }
        self.sample_t.add(u.len(), start);
        Ok(())
    }

    /// The product density at world directions `dirs[i]` for the shading points of world proxy
    /// `proxies[i]` and normalization `norms[i]` (what [`Self::product_sample_into`] gave), into
    /// `pdf`.
    pub fn product_pdf_into(
        &self,
        which: LightSampling,
        proxies: &[Proxy],
        norms: &[f32],
        dirs: &[Vec3],
        pdf: &mut [f32],
    ) -> Result<()> {
        let start = Instant::now();
        let sampler = self.product_or_err(which)?;
        if self.rotated {
            let local: Vec<Proxy> = proxies.iter().map(|&p| self.proxy_in_map(p)).collect();
            let dirs: Vec<Vec3> = dirs.iter().map(|&d| self.to_map * d).collect();
            sampler.pdf_batch(&local, norms, &dirs, pdf)?;
        } else {
            sampler.pdf_batch(proxies, norms, dirs, pdf)?;
        }
        self.pdf_t.add(dirs.len(), start);
        Ok(())
    }

    fn product_or_err(&self, which: LightSampling) -> Result<&ProductSampler> {
        self.product(which).ok_or_else(|| {
            RenderError::Other(format!(
                "sampler `{}` is not a product sampler",
                self.sampler_name()
            ))
        })
    }

    fn proxy_in_map(&self, proxy: Proxy) -> Proxy {
        if self.rotated {
            proxy.rotated(self.to_map)
        } else {
            proxy
        }
    }

    /// World directions (into `dirs`) and their solid-angle densities (into `pdf`) for points of
    /// the unit square, from the distribution `which`; both buffers have the length of `u`.
    pub fn sample_into(
        &self,
        which: LightSampling,
        u: &[Vec2],
        dirs: &mut [Vec3],
        pdf: &mut [f32],
    ) -> Result<()> {
        let start = Instant::now();
        self.light_sampler(which).sample_into(u, dirs, pdf)?;
        if self.rotated {
            for d in dirs.iter_mut() {
                *d = self.to_world * *d;
            }
        }
        self.sample_t.add(u.len(), start);
        Ok(())
    }

    /// Solid-angle density of the distribution `which` at world directions, into `pdf`.
    /// `scratch` holds the turned directions when the map is rotated.
    pub fn pdf_into(
        &self,
        which: LightSampling,
        dirs: &[Vec3],
        pdf: &mut [f32],
        scratch: &mut EnvScratch,
    ) -> Result<()> {
        let start = Instant::now();
        let local = self.to_map_frame(dirs, scratch);
        self.light_sampler(which).pdf_into(local, pdf)?;
        self.pdf_t.add(dirs.len(), start);
        Ok(())
    }

    /// Scaled radiance arriving from world directions, into `out`.
    pub fn eval_into(
        &self,
        dirs: &[Vec3],
        out: &mut [Vec3],
        scratch: &mut EnvScratch,
    ) -> Result<()> {
        let start = Instant::now();
        let local = self.to_map_frame(dirs, scratch);
        self.radiance.eval_into(local, out)?;
        if self.scale != 1.0 {
            for v in out.iter_mut() {
                *v *= self.scale;
            }
        }
        self.eval_t.add(dirs.len(), start);
        Ok(())
    }

    fn to_map_frame<'a>(&self, dirs: &'a [Vec3], scratch: &'a mut EnvScratch) -> &'a [Vec3] {
        if !self.rotated {
            return dirs;
        }
        scratch.local.clear();
        scratch.local.extend(dirs.iter().map(|&d| self.to_map * d));
        &scratch.local
    }

    /// [`Self::sample_into`] from the full distribution, into new vectors.
    pub fn sample(&self, u: &[Vec2]) -> Result<Samples> {
        let mut s = Samples {
            dirs: vec![Vec3::ZERO; u.len()],
            pdf: vec![0.0; u.len()],
        };
        self.sample_into(LightSampling::Full, u, &mut s.dirs, &mut s.pdf)?;
        Ok(s)
    }

    /// [`Self::pdf_into`] of the full distribution, into a new vector.
    pub fn pdf(&self, dirs: &[Vec3]) -> Result<Vec<f32>> {
        let mut p = vec![0.0; dirs.len()];
        self.pdf_into(
            LightSampling::Full,
            dirs,
            &mut p,
            &mut EnvScratch::default(),
        )?;
        Ok(p)
    }

    /// [`Self::eval_into`] into a new vector.
    pub fn eval(&self, dirs: &[Vec3]) -> Result<Vec<Vec3>> {
        let mut l = vec![Vec3::ZERO; dirs.len()];
        self.eval_into(dirs, &mut l, &mut EnvScratch::default())?;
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
            engine: Engine::Auto,
            sampler: SamplerKind::Pc,
            radiance: RadianceKind::Constant,
            constant: [1.0; 3],
            scale: 1.0,
            rotation_deg: 0.0,
            filter: Filter::Nearest,
            scene_path: "s.toml".into(),
            compensation: Compensation::Off,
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

    #[test]
    fn the_map_loader_warnings_reach_the_caller() {
        use exr::prelude::*;
        let dir = std::env::temp_dir().join(format!("nenv-env-warn-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("two layers.exr");
        let layer = |name: &str, v: f32| {
            Layer::new(
                (4, 2),
                LayerAttributes::named(name),
                Encoding::FAST_LOSSLESS,
                SpecificChannels::rgb(move |_: exr::math::Vec2<usize>| (v, v, v)),
            )
        };
        Image::from_layers(
            ImageAttributes::with_size((4, 2)),
            vec![layer("beauty", 1.5), layer("albedo", 0.25)],
        )
        .write()
        .to_file(&path)
        .unwrap();
        let spec = EnvSpec {
            map: Some(path.clone()),
            model: None,
            engine: Engine::Auto,
            sampler: SamplerKind::Pc,
            radiance: RadianceKind::Image,
            constant: [1.0; 3],
            scale: 1.0,
            rotation_deg: 0.0,
            filter: Filter::Bilinear,
            scene_path: "s.toml".into(),
            compensation: Compensation::Off,
        };
        let env = build_environment(&spec).unwrap();
        let w = env.warnings();
        std::fs::remove_dir_all(&dir).unwrap();
        assert_eq!(w.len(), 1, "{w:?}");
        assert!(
            w[0].starts_with(&format!("{}: ", path.display())) && w[0].contains("2 layers"),
            "{w:?}"
        );
    }

    /// The default compensation (`auto`): the mean on a map with a sun, off on a near-uniform
    /// sky, and off (no map needed) for a sampler not built from pixels.
    #[test]
    fn auto_compensation_follows_the_map() {
        use exr::prelude::*;
        let dir = std::env::temp_dir().join(format!("nenv-env-auto-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let write = |name: &str, f: fn(usize, usize) -> f32| {
            let path = dir.join(name);
            write_rgb_file(&path, 32, 16, |x, y| (f(x, y), f(x, y), f(x, y))).unwrap();
            path
        };
        let sun = write("sun.exr", |x, y| if (x, y) == (20, 5) { 1e4 } else { 0.5 });
        let flat = write("flat.exr", |x, y| 1.0 + 0.01 * ((x * 7 + y * 3) % 5) as f32);
        let spec = |map: Option<PathBuf>, sampler| EnvSpec {
            map,
            model: None,
            engine: Engine::Auto,
            sampler,
            radiance: RadianceKind::Constant,
            constant: [1.0; 3],
            scale: 1.0,
            rotation_deg: 0.0,
            filter: Filter::Bilinear,
            scene_path: "s.toml".into(),
            compensation: Compensation::Auto,
        };
        let on_sun = build_environment(&spec(Some(sun), SamplerKind::Pc)).unwrap();
        let on_flat = build_environment(&spec(Some(flat), SamplerKind::Alias)).unwrap();
        let uniform = build_environment(&spec(None, SamplerKind::Uniform)).unwrap();
        std::fs::remove_dir_all(&dir).unwrap();
        let (c, compensated) = on_sun.compensation().expect("compensated on a sun");
        assert!(compensated && c > 0.5 && c < 1e4, "{c}");
        assert_eq!(on_flat.compensation(), None);
        assert_eq!(uniform.compensation(), None);
        assert_eq!(
            crate::desc::EnvironmentDesc::default().compensation,
            crate::desc::CompensationDesc::Name("auto".into())
        );
    }
}
