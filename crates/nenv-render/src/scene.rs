//! The scene ready to render, and the step that builds it from a [`SceneDesc`]: every value is
//! checked against its bound (with the file, the line and the key, or the command-line option it
//! came from) before any mesh, map or model is loaded.

pub use crate::desc::SceneDesc;

use crate::accel::Geometry;
use crate::camera::Camera;
use crate::desc::{CompensationDesc, MaterialDesc, ObjectDesc};
use crate::env::{build_environment, Compensation, EnvSpec, Environment};
use crate::material::Material;
use crate::mesh::{transform_matrix, TriMesh};
use crate::settings::{self, RenderSettings, Strategy, MAX_DEPTH, MAX_SPP, MAX_TILE};
use crate::{RenderError, Result};
use glam::Vec3;
use nenv_core::{RadianceKind, SamplerKind};
use std::fmt::Display;
use std::ops::RangeInclusive;
use std::path::{Path, PathBuf};

/// Largest coordinate of a transformed vertex: beyond it, `f32` positions are too coarse for
/// rays to leave a surface cleanly.
pub const MAX_COORD: f32 = 1e7;
/// Longest file name a scene may give (Linux's `PATH_MAX`): a longer one cannot be opened, and
/// quoting it in the error would print megabytes.
pub const MAX_PATH_BYTES: usize = 4096;
/// Largest environment `scale` and `constant` radiance (radiance stays finite in `f32`).
pub const MAX_RADIANCE_SCALE: f32 = 1e12;

/// Settings given on the command line, applied over the file's. An error about one of them
/// names the option (`--spp 0`), not the scene file.
#[derive(Clone, Debug, Default)]
pub struct SceneOverrides {
    pub sampler: Option<SamplerKind>,
    pub engine: Option<nenv_core::neural::Engine>,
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

/// Errors of the build step: `FILE: line N: KEY = VALUE: REASON`, or `--OPTION VALUE: REASON`
/// for a command-line value.
struct Checker<'a> {
    desc: &'a SceneDesc,
    path: &'a Path,
}

impl Checker<'_> {
    fn err(&self, key: &str, msg: impl Display) -> RenderError {
        let reason = match self.desc.lines.line(key) {
            Some(line) => format!("line {line}: {key}: {msg}"),
            None => format!("{key}: {msg}"),
        };
        RenderError::scene(self.path, reason)
    }

    /// The value of a bounded setting: the command line's if given, else the file's; out of
    /// `range`, an error naming where it came from and the bound.
    fn bounded<T: PartialOrd + Display + Copy>(
        &self,
        key: &str,
        file: T,
        flag: &str,
        cli: Option<T>,
        range: RangeInclusive<T>,
        note: &str,
    ) -> Result<T> {
        let v = cli.unwrap_or(file);
        if range.contains(&v) {
            return Ok(v);
        }
        let bound = format!("must be in {}..={}{note}", range.start(), range.end());
        Err(match cli {
            Some(v) => RenderError::Option(format!("{flag} {v}: {bound}")),
            None => self.err(key, format!("{v}: {bound}")),
        })
    }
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

    /// Reads, checks and builds a scene file. Errors name the file, the line and the key.
    pub fn load(path: &Path, overrides: &SceneOverrides) -> Result<Scene> {
        let desc = SceneDesc::read(path)?;
        Scene::from_desc(desc, path, overrides)
    }

    /// Checks and builds a parsed scene; `path` is the scene file (relative paths start at its
    /// folder). Every value is checked before the first file is opened.
    pub fn from_desc(desc: SceneDesc, path: &Path, ov: &SceneOverrides) -> Result<Scene> {
        let ck = Checker { desc: &desc, path };
        let resolve = |p: &Path| resolve_path(path, p);

        let (camera, settings) = check_camera_and_settings(&ck, ov)?;
        let objects: Vec<(Material, [f32; 3])> = desc
            .objects
            .iter()
            .enumerate()
            .map(|(k, o)| check_object(&ck, k, o))
            .collect::<Result<_>>()?;
        let e = &desc.environment;
        let named = desc.objects.iter().enumerate();
        let named =
            named.filter_map(|(k, o)| Some((format!("objects[{k}].mesh"), o.mesh.as_ref()?)));
        let env_files = [("environment.map", &e.map), ("environment.model", &e.model)];
        let env_files = env_files
            .into_iter()
            .filter_map(|(k, p)| Some((k.to_string(), p.as_ref()?)));
        for (key, p) in named.chain(env_files) {
            let len = p.as_os_str().len();
            if len > MAX_PATH_BYTES {
                let msg = format!(
                    "a path of {len} bytes: longer than any the system opens ({MAX_PATH_BYTES})"
                );
                return Err(ck.err(&key, msg));
            }
        }
        if !(e.scale.is_finite() && (0.0..=MAX_RADIANCE_SCALE).contains(&e.scale)) {
            let msg = format!("{}: must be in 0..={MAX_RADIANCE_SCALE:e}", e.scale);
            return Err(ck.err("environment.scale", msg));
        }
        if !e.rotation.is_finite() {
            return Err(ck.err("environment.rotation", "must be finite"));
        }
        if !e
            .constant
            .iter()
            .all(|c| c.is_finite() && (0.0..=MAX_RADIANCE_SCALE).contains(c))
        {
            let msg = format!("each must be in 0..={MAX_RADIANCE_SCALE:e}");
            return Err(ck.err("environment.constant", msg));
        }

        let compensation = match &e.compensation {
            CompensationDesc::Name(n) if n == "auto" => Compensation::Auto,
            CompensationDesc::Name(n) if n == "off" => Compensation::Off,
            CompensationDesc::Name(n) if n == "mean" => Compensation::Mean,
            CompensationDesc::Level(c) if c.is_finite() && *c >= 0.0 => Compensation::Level(*c),
            other => {
                let v = match other {
                    CompensationDesc::Name(n) => format!("`{n}`"),
                    CompensationDesc::Level(c) => c.to_string(),
                };
                let msg =
                    format!("{v}: must be \"auto\", \"off\", \"mean\" or a luminance level >= 0");
                return Err(ck.err("environment.compensation", msg));
            }
        };

        let sampler = ov.sampler.unwrap_or(e.sampler);
        if let Err(msg) = compensation.check(sampler) {
            return Err(ck.err("environment.compensation", msg));
        }

        // Only now are files opened: meshes, then the map and the model.
        let mut meshes = Vec::with_capacity(objects.len());
        for (k, (o, (material, scale))) in desc.objects.iter().zip(objects).enumerate() {
            let mut mesh = match &o.mesh {
                Some(m) => TriMesh::load_obj(&resolve(m), material)?,
                None => TriMesh::quad(o.size.unwrap_or([1.0, 1.0]), material),
            };
            mesh.transform(&transform_matrix(o.translate, o.rotate, scale));
            if mesh
                .positions
                .iter()
                .any(|p| !(p.is_finite() && p.abs().max_element() <= MAX_COORD))
            {
                let msg =
                    format!("transformed vertices must lie within {MAX_COORD:e} of the origin");
                return Err(ck.err(&format!("objects[{k}]"), msg));
            }
            if let Err(msg) = mesh.check_area() {
                return Err(ck.err(&format!("objects[{k}]"), format!("transformed, {msg}")));
            }
            if o.smooth {
                mesh.smooth_normals();
            } else {
                mesh.normals = None;
            }
            meshes.push(mesh);
        }
        let spec = EnvSpec {
            map: e.map.as_deref().map(resolve),
            model: e.model.as_deref().map(resolve),
            engine: ov.engine.unwrap_or(e.engine),
            sampler,
            radiance: ov.radiance.unwrap_or(e.radiance),
            constant: e.constant,
            scale: e.scale,
            rotation_deg: e.rotation,
            filter: e.filter,
            scene_path: path.to_path_buf(),
            compensation,
        };
        let environment = build_environment(&spec)?;
        Ok(Scene::new(camera, &meshes, environment, settings))
    }
}

/// A path given in a scene file, relative to the scene file's folder (an absolute one unchanged):
/// the one rule for meshes, maps and models.
pub fn resolve_path(scene: &Path, p: &Path) -> PathBuf {
    scene.parent().unwrap_or(Path::new("")).join(p)
}

/// The files a scene reads, resolved ([`resolve_path`]): what a front end checks before the work
/// (that no output overwrites them, that a model was trained on the map).
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct SceneFiles {
    pub map: Option<PathBuf>,
    pub model: Option<PathBuf>,
    /// The objects' mesh files, in order (objects without one are skipped).
    pub meshes: Vec<PathBuf>,
}

impl SceneFiles {
    /// The files of `desc`, read from the scene file `scene`.
    pub fn of(desc: &SceneDesc, scene: &Path) -> SceneFiles {
        let e = &desc.environment;
        SceneFiles {
            map: e.map.as_deref().map(|p| resolve_path(scene, p)),
            model: e.model.as_deref().map(|p| resolve_path(scene, p)),
            meshes: desc
                .objects
                .iter()
                .filter_map(|o| o.mesh.as_deref())
                .map(|p| resolve_path(scene, p))
                .collect(),
        }
    }
}

fn check_camera_and_settings(
    ck: &Checker,
    ov: &SceneOverrides,
) -> Result<(Camera, RenderSettings)> {
    let c = &ck.desc.camera;
    let (origin, target, up) = (Vec3::from(c.origin), Vec3::from(c.target), Vec3::from(c.up));
    // Like vertices, the camera lies within MAX_COORD of the origin: beyond, f32 rays lose their
    // precision and the view vector can overflow (see `Camera::checked`).
    for (key, p) in [("camera.origin", origin), ("camera.target", target)] {
        if !(p.is_finite() && p.abs().max_element() <= MAX_COORD) {
            let msg = format!(
                "{:?}: must lie within {MAX_COORD:e} of the origin in each coordinate",
                p.to_array()
            );
            return Err(ck.err(key, msg));
        }
    }
    let side = 1..=settings::MAX_SIDE;
    let width = ck.bounded(
        "camera.width",
        c.width,
        "--width",
        ov.width,
        side.clone(),
        "",
    )?;
    let height = ck.bounded("camera.height", c.height, "--height", ov.height, side, "")?;
    if let Err(msg) = settings::check_size(width, height) {
        return Err(if ov.width.is_some() || ov.height.is_some() {
            RenderError::Option(format!("--width/--height: {msg}"))
        } else {
            ck.err("camera.width", msg)
        });
    }
    let camera = Camera::checked(origin, target, up, c.fov, width, height)
        .map_err(|e| ck.err(e.key, e.reason))?;

    let it = &ck.desc.integrator;
    let spp = ck.bounded("integrator.spp", it.spp, "--spp", ov.spp, 1..=MAX_SPP, "")?;
    let tile_size = ck.bounded(
        "integrator.tile_size",
        it.tile_size,
        "",
        None,
        1..=MAX_TILE,
        " (memory grows with tile pixels)",
    )?;
    let threads = ck.bounded(
        "integrator.threads",
        it.threads,
        "--threads",
        ov.threads,
        0..=settings::max_threads(),
        " (0: every core)",
    )?;
    let max_depth = ck.bounded(
        "integrator.max_depth",
        it.max_depth,
        "",
        None,
        0..=MAX_DEPTH,
        "",
    )?;
    let settings = RenderSettings {
        spp,
        max_depth,
        russian_roulette: it.russian_roulette,
        rr_depth: it.rr_depth,
        seed: ov.seed.unwrap_or(it.seed),
        tile_size,
        threads,
        strategy: ov.strategy.unwrap_or(it.strategy),
        ..RenderSettings::default()
    };
    Ok((camera, settings))
}

/// The material and scale of `objects[k]`, checked (nothing is loaded).
fn check_object(ck: &Checker, k: usize, o: &ObjectDesc) -> Result<(Material, [f32; 3])> {
    let key = format!("objects[{k}]");
    let unit = |v: &[f32; 3]| v.iter().all(|a| (0.0..=1.0).contains(a));
    let material = match &o.material {
        MaterialDesc::Diffuse(d) => {
            if !unit(&d.albedo) {
                return Err(ck.err(&format!("{key}.material.albedo"), "must be in [0, 1]"));
            }
            Material::Diffuse {
                albedo: d.albedo.into(),
            }
        }
        MaterialDesc::Conductor(c) => {
            if !unit(&c.f0) {
                return Err(ck.err(&format!("{key}.material.f0"), "must be in [0, 1]"));
            }
            if !(c.alpha > 0.0 && c.alpha <= 1.0) {
                let msg = format!("{}: must be in (0, 1]", c.alpha);
                return Err(ck.err(&format!("{key}.material.alpha"), msg));
            }
            Material::Conductor {
                f0: c.f0.into(),
                alpha: c.alpha,
            }
        }
    };
    let scale = o.scale.xyz();
    if !(o.translate.iter().chain(&o.rotate).all(|v| v.is_finite())
        && scale.iter().all(|s| s.is_finite() && *s != 0.0))
    {
        return Err(ck.err(
            &key,
            "translate, rotate and scale must be finite (scale non-zero)",
        ));
    }
    match (&o.mesh, o.shape) {
        (Some(_), None) if o.size.is_some() => {
            Err(ck.err(&format!("{key}.size"), "only quads have a size"))
        }
        (Some(_), None) => Ok((material, scale)),
        (None, Some(_)) => {
            let size = o.size.unwrap_or([1.0, 1.0]);
            if !size.iter().all(|s| s.is_finite() && *s > 0.0) {
                return Err(ck.err(&format!("{key}.size"), "must be positive"));
            }
            Ok((material, scale))
        }
        _ => Err(ck.err(&key, "needs exactly one of `mesh` and `shape`")),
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

    fn build(text: &str, ov: &SceneOverrides) -> Result<Scene> {
        let d = SceneDesc::parse(text, Path::new("bad.toml")).unwrap();
        Scene::from_desc(d, Path::new("bad.toml"), ov)
    }

    #[test]
    fn defaults_build() {
        let s = build(MIN, &SceneOverrides::default()).unwrap();
        assert_eq!(s.settings.spp, 16);
        assert_eq!(s.settings.tile_size, 25);
        assert_eq!((s.camera.width(), s.camera.height()), (320, 240));
        assert_eq!(s.environment.sampler_name(), "uniform");
    }

    #[test]
    fn scene_paths_start_at_the_scene_folder_by_one_rule() {
        let scene = Path::new("scenes/a.toml");
        const MAT: &str = "material = { type = \"diffuse\" }";
        let text = format!(
            "{MIN}map = \"sky/noon.exr\"\nmodel = \"/models/noon\"\n\n[[objects]]\nmesh = \"m/x.obj\"\n{MAT}\n[[objects]]\nshape = \"quad\"\n{MAT}\n"
        )
        .replace("sampler = \"uniform\"", "sampler = \"pc\"");
        let d = SceneDesc::parse(&text, scene).unwrap();
        let files = SceneFiles::of(&d, scene);
        assert_eq!(files.map.as_deref(), Some(Path::new("scenes/sky/noon.exr")));
        assert_eq!(files.model.as_deref(), Some(Path::new("/models/noon")));
        assert_eq!(files.meshes, vec![PathBuf::from("scenes/m/x.obj")]);
        // The build opens the same files: the first it opens is the mesh, named as resolved.
        let e = Scene::from_desc(d, scene, &SceneOverrides::default())
            .err()
            .unwrap()
            .to_string();
        assert!(e.contains("scenes/m/x.obj"), "{e}");
        assert_eq!(
            resolve_path(Path::new("a.toml"), Path::new("b")),
            Path::new("b")
        );
    }

    #[test]
    fn semantic_errors_name_the_line_and_key() {
        let ov = SceneOverrides::default();
        for (text, want) in [
            (
                MIN.replace("target = [0, 0, 0]", "target = [0, 0, 3]"),
                "line 4: camera.target: must differ",
            ),
            (
                format!("{MIN}\n[integrator]\nspp = 0\n"),
                "line 10: integrator.spp: 0: must be in 1..=1048576",
            ),
            (
                format!("{MIN}\n[integrator]\nthreads = 1000000\n"),
                "line 10: integrator.threads: 1000000: must be in 0..=",
            ),
            (
                format!("{MIN}\n[integrator]\nseed = 3\ntile_size = 100000\n"),
                "line 11: integrator.tile_size: 100000: must be in 1..=256 (memory grows",
            ),
            (
                MIN.replace("[camera]", "[camera]\nwidth = 16384\nheight = 16384"),
                "line 3: camera.width: 16384x16384 is 268435456 pixels: at most 67108864",
            ),
            (
                MIN.replace("[camera]", "[camera]\nheight = 0"),
                "line 3: camera.height: 0: must be in 1..=16384",
            ),
            (
                format!("{MIN}\n[[objects]]\nmaterial = {{ type = \"diffuse\" }}\n"),
                "line 9: objects[0]: needs exactly one",
            ),
            (
                format!("{MIN}\n[[objects]]\nshape = \"quad\"\nmaterial = {{ type = \"conductor\", alpha = 0 }}\n"),
                "line 11: objects[0].material.alpha: 0: must be in (0, 1]",
            ),
            (
                format!("{MIN}scale = 1e30\n"),
                "line 8: environment.scale: 1000000000000000000000000000000: must be in 0..=1e12",
            ),
            (
                format!("{MIN}compensation = \"half\"\n"),
                "line 8: environment.compensation: `half`: must be \"auto\", \"off\", \"mean\" or a luminance level >= 0",
            ),
            (
                format!("{MIN}compensation = \"mean\"\n"),
                "line 8: environment.compensation: needs a sampler built from the map's pixels, not `uniform`",
            ),
            (
                format!("{MIN}\n[[objects]]\nshape = \"quad\"\nscale = 1e30\nmaterial = {{ type = \"diffuse\" }}\n"),
                "line 9: objects[0]: transformed vertices must lie within 1e7",
            ),
            (
                format!("{MIN}\n[[objects]]\nshape = \"quad\"\nscale = 1e-30\nmaterial = {{ type = \"diffuse\" }}\n"),
                "line 9: objects[0]: transformed, mesh has no triangles of non-zero area (2 faces, all degenerate)",
            ),
            (
                MIN.replace("origin = [0, 0, 3]", "origin = [1e30, 0, 0]"),
                "line 3: camera.origin: [1e30, 0.0, 0.0]: must lie within 1e7 of the origin",
            ),
            (
                MIN.replace("target = [0, 0, 0]", "target = [0, -3e38, 0]"),
                "line 4: camera.target: [0.0, -3e38, 0.0]: must lie within 1e7",
            ),
            (
                MIN.replace("[camera]", "[camera]\nup = [0, 0, 1e30]"),
                "line 3: camera.up: must not be parallel to the view direction",
            ),
            (
                MIN.replace("[camera]", "[camera]\nup = [0, 0, 0]"),
                "line 3: camera.up: must not be zero",
            ),
            (
                format!("{MIN}\n[[objects]]\nmesh = \"{}\"\nmaterial = {{ type = \"diffuse\" }}\n", "a".repeat(5000)),
                "line 10: objects[0].mesh: a path of 5000 bytes: longer than any the system opens (4096)",
            ),
        ] {
            let e = build(&text, &ov).err().unwrap().to_string();
            assert!(e.starts_with(&format!("bad.toml: {want}")), "{e}\nwant: {want}");
        }
    }

    /// A bad value given on the command line is blamed on the option, not on the file.
    #[test]
    fn override_errors_name_the_option() {
        let text = format!("{MIN}\n[integrator]\nspp = 4\n");
        for (ov, want) in [
            (
                SceneOverrides {
                    spp: Some(0),
                    ..Default::default()
                },
                "--spp 0: must be in 1..=1048576",
            ),
            (
                SceneOverrides {
                    threads: Some(usize::MAX),
                    ..Default::default()
                },
                "--threads 18446744073709551615: must be in 0..=",
            ),
            (
                SceneOverrides {
                    width: Some(16384),
                    height: Some(16384),
                    ..Default::default()
                },
                "--width/--height: 16384x16384 is 268435456 pixels",
            ),
            (
                SceneOverrides {
                    height: Some(20000),
                    ..Default::default()
                },
                "--height 20000: must be in 1..=16384",
            ),
        ] {
            let e = build(&text, &ov).err().unwrap().to_string();
            assert!(e.starts_with(want), "{e}");
            assert!(!e.contains("bad.toml"), "{e}");
        }
        // A good override replaces a bad value of the file.
        let text = format!("{MIN}\n[integrator]\nspp = 0\n");
        let ov = SceneOverrides {
            spp: Some(2),
            ..Default::default()
        };
        assert_eq!(build(&text, &ov).unwrap().settings.spp, 2);
    }

    /// Values are checked before any file is opened: a bad value after a missing mesh is what
    /// the error names.
    #[test]
    fn checks_come_before_loading() {
        let text = format!(
            "{MIN}\n[[objects]]\nmesh = \"absent.obj\"\nmaterial = {{ type = \"diffuse\" }}\n[integrator]\nspp = 0\n"
        );
        let e = build(&text, &SceneOverrides::default())
            .err()
            .unwrap()
            .to_string();
        assert!(e.contains("integrator.spp"), "{e}");
        let text = format!(
            "{MIN}\n[[objects]]\nmesh = \"absent.obj\"\nmaterial = {{ type = \"diffuse\" }}\n"
        );
        let e = build(&text, &SceneOverrides::default())
            .err()
            .unwrap()
            .to_string();
        assert!(e.contains("absent.obj") && e.contains("not found"), "{e}");
    }
}
