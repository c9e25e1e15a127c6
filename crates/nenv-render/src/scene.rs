//! The scene file (TOML) and the scene built from it.
//!
//! ```toml
//! [camera]                      # pinhole
//! origin = [0.0, 1.0, 4.0]
//! target = [0.0, 0.5, 0.0]
//! up = [0.0, 1.0, 0.0]          # default +Y
//! fov = 40.0                    # horizontal, degrees (default 45)
//! width = 320                   # default 320
//! height = 240                  # default 240
//!
//! [[objects]]                   # an OBJ mesh ...
//! mesh = "../meshes/spot.obj"   # relative paths start at the scene file's folder
//! translate = [0.0, 0.0, 0.0]   # transform: scale, then rotate (degrees about X, Y, Z), then translate
//! rotate = [0.0, 30.0, 0.0]
//! scale = 1.0                   # or [x, y, z]
//! material = { type = "conductor", f0 = [0.95, 0.64, 0.54], alpha = 0.2 }
//!
//! [[objects]]                   # ... or a quad in the XZ plane, facing +Y
//! shape = "quad"                # "plane" is the same
//! size = [10.0, 10.0]
//! material = { type = "diffuse", albedo = [0.5, 0.5, 0.5] }
//!
//! [environment]
//! map = "../envmaps/noon_grass_1k.hdr"  # needed by pc, hier and image
//! model = "../models/noon_grass_1k-tiny" # needed by neural (sampler or radiance)
//! sampler = "pc"                # pc | hier | neural | uniform (default pc)
//! radiance = "image"            # image | neural | constant (default image)
//! constant = [1.0, 1.0, 1.0]    # the radiance when radiance = "constant"
//! scale = 1.0
//! rotation = 0.0                # degrees about +Y
//! filter = "bilinear"           # image lookup: bilinear | nearest
//!
//! [integrator]
//! spp = 16
//! max_depth = 16
//! russian_roulette = true
//! rr_depth = 3
//! seed = 0
//! tile_size = 25
//! threads = 0                   # 0: every core
//! strategy = "mis"              # mis | light | bsdf
//! ```

use crate::accel::Geometry;
use crate::camera::Camera;
use crate::env::{build_environment, EnvSpec, Environment};
use crate::integrator::{RenderSettings, Strategy};
use crate::material::Material;
use crate::mesh::{transform_matrix, TriMesh};
use crate::{RenderError, Result};
use glam::Vec3;
use nenv_core::lookup::Filter;
use nenv_core::{RadianceKind, SamplerKind};
use serde::Deserialize;
use std::path::{Path, PathBuf};

#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SceneDesc {
    pub camera: CameraDesc,
    #[serde(default)]
    pub objects: Vec<ObjectDesc>,
    pub environment: EnvironmentDesc,
    #[serde(default)]
    pub integrator: IntegratorDesc,
}

#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CameraDesc {
    pub origin: [f32; 3],
    pub target: [f32; 3],
    #[serde(default = "default_up")]
    pub up: [f32; 3],
    #[serde(default = "default_fov")]
    pub fov: f32,
    #[serde(default = "default_width")]
    pub width: u32,
    #[serde(default = "default_height")]
    pub height: u32,
}

#[derive(Clone, Copy, Debug, Deserialize, PartialEq, Eq)]
#[serde(rename_all = "lowercase")]
pub enum Shape {
    Quad,
    Plane,
}

#[derive(Clone, Copy, Debug, Deserialize, PartialEq)]
#[serde(untagged)]
pub enum Scale {
    Uniform(f32),
    PerAxis([f32; 3]),
}

impl Scale {
    fn xyz(self) -> [f32; 3] {
        match self {
            Scale::Uniform(s) => [s; 3],
            Scale::PerAxis(v) => v,
        }
    }
}

#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ObjectDesc {
    pub mesh: Option<PathBuf>,
    pub shape: Option<Shape>,
    /// Size of a quad along X and Z.
    pub size: Option<[f32; 2]>,
    #[serde(default)]
    pub translate: [f32; 3],
    #[serde(default)]
    pub rotate: [f32; 3],
    #[serde(default = "default_scale")]
    pub scale: Scale,
    pub material: MaterialDesc,
}

#[derive(Clone, Debug, Deserialize)]
#[serde(tag = "type", rename_all = "lowercase", deny_unknown_fields)]
pub enum MaterialDesc {
    Diffuse {
        #[serde(default = "default_albedo")]
        albedo: [f32; 3],
    },
    Conductor {
        #[serde(default = "default_f0")]
        f0: [f32; 3],
        #[serde(default = "default_alpha")]
        alpha: f32,
    },
}

#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EnvironmentDesc {
    pub map: Option<PathBuf>,
    pub model: Option<PathBuf>,
    #[serde(default)]
    pub sampler: SamplerKind,
    #[serde(default)]
    pub radiance: RadianceKind,
    #[serde(default = "default_constant")]
    pub constant: [f32; 3],
    #[serde(default = "default_one")]
    pub scale: f32,
    #[serde(default)]
    pub rotation: f32,
    /// Image lookup: `bilinear` (default) or `nearest` (see [`nenv_core::lookup`]).
    #[serde(default)]
    pub filter: Filter,
}

#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct IntegratorDesc {
    #[serde(default = "default_spp")]
    pub spp: u32,
    #[serde(default = "default_max_depth")]
    pub max_depth: u32,
    #[serde(default = "default_true")]
    pub russian_roulette: bool,
    #[serde(default = "default_rr_depth")]
    pub rr_depth: u32,
    #[serde(default)]
    pub seed: u64,
    #[serde(default = "default_tile")]
    pub tile_size: u32,
    #[serde(default)]
    pub threads: usize,
    #[serde(default)]
    pub strategy: Strategy,
}

impl Default for IntegratorDesc {
    fn default() -> Self {
        let s = RenderSettings::default();
        IntegratorDesc {
            spp: s.spp,
            max_depth: s.max_depth,
            russian_roulette: s.russian_roulette,
            rr_depth: s.rr_depth,
            seed: s.seed,
            tile_size: s.tile_size,
            threads: s.threads,
            strategy: s.strategy,
        }
    }
}

fn default_up() -> [f32; 3] {
    [0.0, 1.0, 0.0]
}
fn default_fov() -> f32 {
    45.0
}
fn default_width() -> u32 {
    320
}
fn default_height() -> u32 {
    240
}
fn default_scale() -> Scale {
    Scale::Uniform(1.0)
}
fn default_albedo() -> [f32; 3] {
    [0.8; 3]
}
fn default_f0() -> [f32; 3] {
    [0.9; 3]
}
fn default_alpha() -> f32 {
    0.2
}
fn default_constant() -> [f32; 3] {
    [1.0; 3]
}
fn default_one() -> f32 {
    1.0
}
fn default_spp() -> u32 {
    RenderSettings::default().spp
}
fn default_max_depth() -> u32 {
    RenderSettings::default().max_depth
}
fn default_true() -> bool {
    true
}
fn default_rr_depth() -> u32 {
    RenderSettings::default().rr_depth
}
fn default_tile() -> u32 {
    RenderSettings::default().tile_size
}

/// Settings given on the command line, applied over the file's.
#[derive(Clone, Debug, Default)]
pub struct SceneOverrides {
    pub sampler: Option<SamplerKind>,
    pub radiance: Option<RadianceKind>,
    pub spp: Option<u32>,
    pub threads: Option<usize>,
    pub seed: Option<u64>,
    pub width: Option<u32>,
    pub height: Option<u32>,
    pub strategy: Option<Strategy>,
}

/// A scene ready to render.
pub struct Scene {
    pub camera: Camera,
    pub geometry: Geometry,
    pub environment: Environment,
    pub settings: RenderSettings,
}

impl Scene {
    /// A scene from parts (tests and programs that build scenes in code).
    pub fn new(
        camera: Camera,
        meshes: &[TriMesh],
        environment: Environment,
        settings: RenderSettings,
    ) -> Scene {
        Scene {
            camera,
            geometry: Geometry::new(meshes),
            environment,
            settings,
        }
    }

    /// Reads, checks and builds a scene file. Errors name the file and the key.
    pub fn load(path: &Path, overrides: &SceneOverrides) -> Result<Scene> {
        let desc = SceneDesc::read(path)?;
        Scene::from_desc(desc, path, overrides)
    }

    /// Builds a parsed scene; `path` is the scene file (relative paths start at its folder).
    pub fn from_desc(mut desc: SceneDesc, path: &Path, ov: &SceneOverrides) -> Result<Scene> {
        let base = path.parent().unwrap_or(Path::new("")).to_path_buf();
        let resolve = |p: &Path| {
            if p.is_absolute() {
                p.to_path_buf()
            } else {
                base.join(p)
            }
        };
        let err = |key: &str, msg: &str| RenderError::scene(path, format!("{key}: {msg}"));

        if let Some(v) = ov.sampler {
            desc.environment.sampler = v;
        }
        if let Some(v) = ov.radiance {
            desc.environment.radiance = v;
        }
        if let Some(v) = ov.spp {
            desc.integrator.spp = v;
        }
        if let Some(v) = ov.threads {
            desc.integrator.threads = v;
        }
        if let Some(v) = ov.seed {
            desc.integrator.seed = v;
        }
        if let Some(v) = ov.width {
            desc.camera.width = v;
        }
        if let Some(v) = ov.height {
            desc.camera.height = v;
        }
        if let Some(v) = ov.strategy {
            desc.integrator.strategy = v;
        }

        // Camera.
        let c = &desc.camera;
        let (origin, target, up) = (Vec3::from(c.origin), Vec3::from(c.target), Vec3::from(c.up));
        if !(origin.is_finite() && target.is_finite() && up.is_finite()) {
            return Err(err("camera", "origin, target and up must be finite"));
        }
        let forward = target - origin;
        if forward.length() <= 1e-12 {
            return Err(err("camera.target", "must differ from camera.origin"));
        }
        if forward.normalize().cross(up).length() <= 1e-6 {
            return Err(err(
                "camera.up",
                "must not be parallel to the view direction",
            ));
        }
        if !(c.fov > 0.0 && c.fov < 180.0) {
            return Err(err("camera.fov", "must be in (0, 180) degrees"));
        }
        if c.width == 0 || c.height == 0 || c.width > 16384 || c.height > 16384 {
            return Err(err("camera.width/height", "must be in 1..=16384"));
        }
        let camera = Camera::new(origin, target, up, c.fov, c.width, c.height);

        // Integrator.
        let it = &desc.integrator;
        if it.spp == 0 {
            return Err(err("integrator.spp", "must be positive"));
        }
        if it.tile_size == 0 {
            return Err(err("integrator.tile_size", "must be positive"));
        }
        if it.max_depth > 1024 {
            return Err(err("integrator.max_depth", "must be at most 1024"));
        }
        let settings = RenderSettings {
            spp: it.spp,
            max_depth: it.max_depth,
            russian_roulette: it.russian_roulette,
            rr_depth: it.rr_depth,
            seed: it.seed,
            tile_size: it.tile_size,
            threads: it.threads,
            strategy: it.strategy,
            ..RenderSettings::default()
        };

        // Objects.
        let mut meshes = Vec::with_capacity(desc.objects.len());
        for (k, o) in desc.objects.iter().enumerate() {
            let key = format!("objects[{k}]");
            let material = match o.material {
                MaterialDesc::Diffuse { albedo } => {
                    if !albedo.iter().all(|a| (0.0..=1.0).contains(a)) {
                        return Err(err(&format!("{key}.material.albedo"), "must be in [0, 1]"));
                    }
                    Material::Diffuse {
                        albedo: albedo.into(),
                    }
                }
                MaterialDesc::Conductor { f0, alpha } => {
                    if !f0.iter().all(|a| (0.0..=1.0).contains(a)) {
                        return Err(err(&format!("{key}.material.f0"), "must be in [0, 1]"));
                    }
                    if !(alpha > 0.0 && alpha <= 1.0) {
                        return Err(err(&format!("{key}.material.alpha"), "must be in (0, 1]"));
                    }
                    Material::Conductor {
                        f0: f0.into(),
                        alpha,
                    }
                }
            };
            let scale = o.scale.xyz();
            if !(o.translate.iter().chain(&o.rotate).all(|v| v.is_finite())
                && scale.iter().all(|s| s.is_finite() && *s != 0.0))
            {
                return Err(err(
                    &key,
                    "translate, rotate and scale must be finite (scale non-zero)",
                ));
            }
            let mut mesh = match (&o.mesh, o.shape) {
                (Some(m), None) => {
                    if o.size.is_some() {
                        return Err(err(&format!("{key}.size"), "only quads have a size"));
                    }
                    TriMesh::load_obj(&resolve(m), material)?
                }
                (None, Some(_)) => {
                    let size = o.size.unwrap_or([1.0, 1.0]);
                    if !size.iter().all(|s| s.is_finite() && *s > 0.0) {
                        return Err(err(&format!("{key}.size"), "must be positive"));
                    }
                    TriMesh::quad(size, material)
                }
                _ => return Err(err(&key, "needs exactly one of `mesh` and `shape`")),
            };
            mesh.transform(&transform_matrix(o.translate, o.rotate, scale));
            meshes.push(mesh);
        }

        // Environment.
        let e = &desc.environment;
        if !(e.scale.is_finite() && e.scale >= 0.0) {
            return Err(err("environment.scale", "must be finite and >= 0"));
        }
        if !e.rotation.is_finite() {
            return Err(err("environment.rotation", "must be finite"));
        }
        if !e.constant.iter().all(|c| c.is_finite() && *c >= 0.0) {
            return Err(err("environment.constant", "must be finite and >= 0"));
        }
        let spec = EnvSpec {
            map: e.map.as_deref().map(resolve),
            model: e.model.as_deref().map(resolve),
            sampler: e.sampler,
            radiance: e.radiance,
            constant: e.constant,
            scale: e.scale,
            rotation_deg: e.rotation,
            filter: e.filter,
            scene_path: path.to_path_buf(),
        };
        let environment = build_environment(&spec)?;
        Ok(Scene::new(camera, &meshes, environment, settings))
    }
}

impl SceneDesc {
    /// Reads and parses a scene file (no files it names are opened).
    pub fn read(path: &Path) -> Result<SceneDesc> {
        let text = std::fs::read_to_string(path)
            .map_err(|e| RenderError::Core(nenv_core::NenvError::io(path, e)))?;
        SceneDesc::parse(&text, path)
    }

    pub fn parse(text: &str, path: &Path) -> Result<SceneDesc> {
        toml::from_str(text).map_err(|e: toml::de::Error| {
            let msg = e.message().trim_end().replace('\n', " ");
            let reason = match e.span() {
                Some(span) => {
                    let before = &text[..span.start.min(text.len())];
                    let line = before.matches('\n').count() + 1;
                    let col = before.len() - before.rfind('\n').map_or(0, |i| i + 1) + 1;
                    let src = text.lines().nth(line - 1).unwrap_or("").trim();
                    format!("line {line}, column {col} (`{src}`): {msg}")
                }
                None => msg,
            };
            RenderError::scene(path, reason)
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const MIN: &str = r#"
[camera]
origin = [0, 0, 3]
target = [0, 0, 0]
[environment]
sampler = "uniform"
radiance = "constant"
"#;

    #[test]
    fn defaults_fill_what_is_left_out() {
        let d = SceneDesc::parse(MIN, Path::new("s.toml")).unwrap();
        assert_eq!(
            (d.camera.width, d.camera.height, d.camera.fov),
            (320, 240, 45.0)
        );
        assert_eq!(d.integrator.max_depth, 16);
        assert_eq!(d.integrator.tile_size, 25);
        assert_eq!(d.environment.scale, 1.0);
        assert!(d.objects.is_empty());
        let s = Scene::from_desc(d, Path::new("s.toml"), &SceneOverrides::default()).unwrap();
        assert_eq!(s.settings.spp, 16);
        assert_eq!(s.environment.sampler_name(), "uniform");
    }

    #[test]
    fn unknown_keys_are_named() {
        for (text, key) in [
            (format!("{MIN}\n[integrator]\nspp = 4\nsamples = 3\n"), "samples"),
            (MIN.replace("[camera]", "[camera]\nfocal = 3"), "focal"),
            (
                format!("{MIN}\n[[objects]]\nshape = \"quad\"\nmaterial = {{ type = \"diffuse\", color = [1, 1, 1] }}\n"),
                "color",
            ),
            (MIN.replace("\"uniform\"", "\"fancy\""), "fancy"),
        ] {
            let e = SceneDesc::parse(&text, Path::new("bad.toml")).unwrap_err().to_string();
            assert!(e.starts_with("bad.toml: ") && e.contains(key), "{e}");
        }
    }

    #[test]
    fn semantic_errors_name_the_key() {
        for (text, key) in [
            (MIN.replace("target = [0, 0, 0]", "target = [0, 0, 3]"), "camera.target"),
            (format!("{MIN}\n[integrator]\nspp = 0\n"), "integrator.spp"),
            (
                format!("{MIN}\n[[objects]]\nmaterial = {{ type = \"diffuse\" }}\n"),
                "objects[0]",
            ),
            (
                format!("{MIN}\n[[objects]]\nshape = \"quad\"\nmaterial = {{ type = \"conductor\", alpha = 0 }}\n"),
                "objects[0].material.alpha",
            ),
        ] {
            let d = SceneDesc::parse(&text, Path::new("bad.toml")).unwrap();
            let e = Scene::from_desc(d, Path::new("bad.toml"), &SceneOverrides::default())
                .err()
                .unwrap()
                .to_string();
            assert!(e.starts_with("bad.toml: ") && e.contains(key), "{e}");
        }
    }
}
