//! The scene file (TOML) as written: typed, with defaults, unknown keys rejected. Nothing here
//! opens the files a scene names; [`crate::scene`] checks the values and builds the scene.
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
//! smooth = true                 # interpolated normals (the file's, else angle-weighted)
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
//! engine = "auto"               # neural models: auto | ort | native (default auto)
//! sampler = "pc"                # pc | hier | alias | product | neural | uniform | sh | sg
//!                               # (default pc; product: map x BSDF proxy per shading point)
//! radiance = "image"            # image | neural | constant (default image)
//! constant = [1.0, 1.0, 1.0]    # the radiance when radiance = "constant"
//! scale = 1.0
//! rotation = 0.0                # degrees about +Y
//! filter = "bilinear"           # image lookup: bilinear | nearest
//! compensation = "auto"         # MIS compensation: auto | off | mean | a luminance level (see
//!                               # env; pc, hier, alias and product). auto (the default): mean,
//!                               # except on a near-uniform map and for the other samplers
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
//!
//! The bounds of every value are in [`crate::settings`] and [`crate::scene`].

use crate::settings::{RenderSettings, Strategy};
use crate::{RenderError, Result};
use nenv_core::lookup::Filter;
use nenv_core::neural::Engine;
use nenv_core::{RadianceKind, SamplerKind};
use serde::Deserialize;
use std::collections::HashMap;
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
    /// Where each key was written (empty for a description built in code).
    #[serde(skip)]
    pub lines: KeyLines,
}

/// `origin` and `target` are required; the rest have defaults.
#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CameraDesc {
    pub origin: [f32; 3],
    pub target: [f32; 3],
    #[serde(default = "CameraDesc::default_up")]
    pub up: [f32; 3],
    #[serde(default = "CameraDesc::default_fov")]
    pub fov: f32,
    #[serde(default = "CameraDesc::default_width")]
    pub width: u32,
    #[serde(default = "CameraDesc::default_height")]
    pub height: u32,
}

impl CameraDesc {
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

impl Default for Scale {
    fn default() -> Self {
        Scale::Uniform(1.0)
    }
}

impl Scale {
    pub fn xyz(self) -> [f32; 3] {
        match self {
            Scale::Uniform(s) => [s; 3],
            Scale::PerAxis(v) => v,
        }
    }
}

/// One object: exactly one of `mesh` and `shape`, and a material.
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
    #[serde(default)]
    pub scale: Scale,
    /// Shading normals: interpolated vertex normals (the file's, or angle-weighted ones when
    /// it has none) if true; the triangles' own normals (faceted) if false.
    #[serde(default = "yes")]
    pub smooth: bool,
    pub material: MaterialDesc,
}

fn yes() -> bool {
    true
}

#[derive(Clone, Debug, Deserialize)]
#[serde(tag = "type", rename_all = "lowercase")]
pub enum MaterialDesc {
    Diffuse(DiffuseDesc),
    Conductor(ConductorDesc),
}

#[derive(Clone, Debug, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct DiffuseDesc {
    pub albedo: [f32; 3],
}

impl Default for DiffuseDesc {
    fn default() -> Self {
        DiffuseDesc { albedo: [0.8; 3] }
    }
}

#[derive(Clone, Debug, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ConductorDesc {
    pub f0: [f32; 3],
    pub alpha: f32,
}

impl Default for ConductorDesc {
    fn default() -> Self {
        ConductorDesc {
            f0: [0.9; 3],
            alpha: 0.2,
        }
    }
}

#[derive(Clone, Debug, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct EnvironmentDesc {
    pub map: Option<PathBuf>,
    pub model: Option<PathBuf>,
    /// Which engine runs a neural model (see [`nenv_core::neural::Engine`]).
    pub engine: Engine,
    pub sampler: SamplerKind,
    pub radiance: RadianceKind,
    pub constant: [f32; 3],
    pub scale: f32,
    pub rotation: f32,
    /// Image lookup: `bilinear` (default) or `nearest` (see [`nenv_core::lookup`]).
    pub filter: Filter,
    /// MIS compensation: `"auto"` (default: [`nenv_core::compensation::Compensation::Auto`]),
    /// `"off"`, `"mean"`, or a luminance level (see [`crate::env`]).
    pub compensation: CompensationDesc,
}

/// `compensation = "off" | "mean" | <level>` as written.
#[derive(Clone, Debug, Deserialize, PartialEq)]
#[serde(untagged)]
pub enum CompensationDesc {
    Name(String),
    Level(f32),
}

impl Default for CompensationDesc {
    fn default() -> Self {
        CompensationDesc::Name("auto".into())
    }
}

impl Default for EnvironmentDesc {
    fn default() -> Self {
        EnvironmentDesc {
            map: None,
            model: None,
            engine: Engine::default(),
            sampler: SamplerKind::default(),
            radiance: RadianceKind::default(),
            constant: [1.0; 3],
            scale: 1.0,
            rotation: 0.0,
            filter: Filter::default(),
            compensation: CompensationDesc::default(),
        }
    }
}

#[derive(Clone, Debug, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct IntegratorDesc {
    pub spp: u32,
    pub max_depth: u32,
    pub russian_roulette: bool,
    pub rr_depth: u32,
    pub seed: u64,
    pub tile_size: u32,
    pub threads: usize,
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

/// The line of every key of a scene file (`camera.fov`, `objects[1].material.alpha`, and each
/// table itself), so that an error found after parsing can still point at its line.
#[derive(Clone, Debug, Default)]
pub struct KeyLines(HashMap<String, usize>);

impl KeyLines {
    fn of(text: &str) -> KeyLines {
        let mut offsets = HashMap::new();
        if let Ok(doc) = toml_edit::ImDocument::parse(text) {
            walk_table(doc.as_table(), "", &mut offsets);
        }
        let line = |off: usize| text[..off.min(text.len())].matches('\n').count() + 1;
        KeyLines(offsets.into_iter().map(|(k, o)| (k, line(o))).collect())
    }

    /// The line of `key`, or of the closest enclosing key written in the file (a value left
    /// out takes its default, and its table is what the user wrote).
    pub fn line(&self, key: &str) -> Option<usize> {
        let mut k = key;
        loop {
            if let Some(&l) = self.0.get(k) {
                return Some(l);
            }
            k = &k[..k.rfind(['.', '['])?];
        }
    }
}

fn join(prefix: &str, key: &str) -> String {
    if prefix.is_empty() {
        key.to_string()
    } else {
        format!("{prefix}.{key}")
    }
}

fn walk_table(t: &toml_edit::Table, prefix: &str, out: &mut HashMap<String, usize>) {
    if let Some(s) = t.span() {
        out.entry(prefix.to_string()).or_insert(s.start);
    }
    for (k, item) in t.iter() {
        let path = join(prefix, k);
        if let Some(s) = t.key(k).and_then(|k| k.span()) {
            out.insert(path.clone(), s.start);
        }
        walk_item(item, &path, out);
    }
}

fn walk_item(item: &toml_edit::Item, path: &str, out: &mut HashMap<String, usize>) {
    match item {
        toml_edit::Item::Table(t) => walk_table(t, path, out),
        toml_edit::Item::ArrayOfTables(a) => {
            for (i, t) in a.iter().enumerate() {
                walk_table(t, &format!("{path}[{i}]"), out);
            }
        }
        toml_edit::Item::Value(v) => walk_value(v, path, out),
        toml_edit::Item::None => {}
    }
}

fn walk_value(v: &toml_edit::Value, path: &str, out: &mut HashMap<String, usize>) {
    if let toml_edit::Value::InlineTable(t) = v {
        for (k, v) in t.iter() {
            let p = join(path, k);
            if let Some(s) = t.key(k).and_then(|k| k.span()) {
                out.insert(p.clone(), s.start);
            }
            walk_value(v, &p, out);
        }
    }
}

/// The largest scene file read (a scene is a few hundred bytes of TOML written by hand or by a
/// script; the bound keeps `/dev/zero`-like inputs and runaway files out, see
/// [`nenv_core::io::read_input`]).
pub const MAX_SCENE_BYTES: u64 = 64 << 20;

/// The most characters of a scene line quoted in an error, around the column at fault.
pub const EXCERPT_CHARS: usize = 60;

impl SceneDesc {
    /// Reads and parses a scene file (no files it names are opened): a regular file of at most
    /// [`MAX_SCENE_BYTES`], checked before it is read.
    pub fn read(path: &Path) -> Result<SceneDesc> {
        let text = nenv_core::io::read_input_text(path, "scene", MAX_SCENE_BYTES)?;
        SceneDesc::parse(&text, path)
    }

    /// Parses a scene file's text; errors name `path`, the line, the column and the key, and
    /// quote at most [`EXCERPT_CHARS`] characters of the line, around the column.
    pub fn parse(text: &str, path: &Path) -> Result<SceneDesc> {
        let mut desc: SceneDesc = toml::from_str(text).map_err(|e: toml::de::Error| {
            let msg = crate::shorten(&e.message().trim_end().replace('\n', " "), 200);
            let reason = match e.span() {
                Some(span) => {
                    let start = floor_char_boundary(text, span.start.min(text.len()));
                    let before = &text[..start];
                    let line = before.matches('\n').count() + 1;
                    let line_start = before.rfind('\n').map_or(0, |i| i + 1);
                    let col = before[line_start..].chars().count() + 1;
                    let line_end = text[start..].find('\n').map_or(text.len(), |i| start + i);
                    let src = excerpt(&text[line_start..line_end], start - line_start);
                    format!("line {line}, column {col} (`{src}`): {msg}")
                }
                None => msg,
            };
            RenderError::scene(path, reason)
        })?;
        desc.lines = KeyLines::of(text);
        Ok(desc)
    }
}

fn floor_char_boundary(s: &str, mut i: usize) -> usize {
    while !s.is_char_boundary(i) {
        i -= 1;
    }
    i
}

/// `line` trimmed, or, when longer than [`EXCERPT_CHARS`], the characters around byte `at`
/// with an ellipsis on each side that was cut.
fn excerpt(line: &str, at: usize) -> String {
    let line = line.trim_end_matches('\r');
    if line.chars().count() <= EXCERPT_CHARS {
        return line.trim().to_string();
    }
    let chars: Vec<(usize, char)> = line.char_indices().collect();
    let at = chars.partition_point(|&(i, _)| i < at);
    let from = at.saturating_sub(EXCERPT_CHARS / 2);
    let to = (from + EXCERPT_CHARS).min(chars.len());
    let from = to.saturating_sub(EXCERPT_CHARS);
    let mut out: String = chars[from..to].iter().map(|&(_, c)| c).collect();
    if from > 0 {
        out.insert(0, '…');
    }
    if to < chars.len() {
        out.push('…');
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    pub(crate) const MIN: &str = r#"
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
        assert_eq!(d.environment.filter, Filter::Bilinear);
        assert!(d.objects.is_empty());
        let text = format!(
            "{MIN}\n[[objects]]\nshape = \"quad\"\nmaterial = {{ type = \"conductor\", f0 = [1, 1, 1] }}\n"
        );
        let d = SceneDesc::parse(&text, Path::new("s.toml")).unwrap();
        let o = &d.objects[0];
        assert!(o.smooth && o.scale == Scale::Uniform(1.0));
        match &o.material {
            MaterialDesc::Conductor(c) => assert_eq!((c.f0, c.alpha), ([1.0; 3], 0.2)),
            m => panic!("{m:?}"),
        }
    }

    #[test]
    fn unknown_keys_are_named_with_their_line() {
        for (text, key, line) in [
            (format!("{MIN}\n[integrator]\nspp = 4\nsamples = 3\n"), "samples", 11),
            (MIN.replace("[camera]", "[camera]\nfocal = 3"), "focal", 3),
            (
                format!("{MIN}\n[[objects]]\nshape = \"quad\"\nmaterial = {{ type = \"diffuse\", color = [1, 1, 1] }}\n"),
                "color",
                11,
            ),
            (
                format!("{MIN}\n[[objects]]\nshape = \"quad\"\nmaterial = {{ type = \"glass\" }}\n"),
                "glass",
                11,
            ),
            (MIN.replace("\"uniform\"", "\"fancy\""), "fancy", 6),
        ] {
            let e = SceneDesc::parse(&text, Path::new("bad.toml")).unwrap_err().to_string();
            assert!(e.starts_with(&format!("bad.toml: line {line}, ")) && e.contains(key), "{e}");
        }
    }

    /// An error on a long line quotes a short excerpt around the column, and the whole message
    /// stays short, whatever the value (before, the whole line was quoted: 50 MB for a 50 MB
    /// line).
    #[test]
    fn errors_on_long_lines_quote_an_excerpt() {
        let long = "x".repeat(1 << 20);
        for (text, want) in [
            (
                format!("{MIN}scale = \"{long}\"\n"),
                "`scale = \"xxxxxxxxxx",
            ),
            (
                format!("{MIN}scale = [{}1, \"é\"]\n", "1, ".repeat(100_000)),
                "`scale = [1, 1, 1, 1, ",
            ),
            (format!("{MIN}rotation = 0 {long}\n"), "`rotation = 0 xxxx"),
        ] {
            let e = SceneDesc::parse(&text, Path::new("s.toml"))
                .unwrap_err()
                .to_string();
            assert!(e.len() < 400, "{} bytes: {}", e.len(), &e[..400]);
            assert!(e.starts_with("s.toml: line 8, column "), "{e}");
            assert!(e.contains(want) && e.contains('…'), "{e}");
        }
        assert_eq!(excerpt("  short  ", 3), "short");
        let line = format!("{}é{}", "a".repeat(100), "b".repeat(100));
        assert_eq!(
            excerpt(&line, 100),
            format!("…{}é{}…", "a".repeat(30), "b".repeat(29))
        );
    }

    #[test]
    fn every_key_has_its_line() {
        let text = format!(
            "{MIN}\n[[objects]]\nshape = \"quad\"\nmaterial = {{ type = \"diffuse\", albedo = [1, 1, 1] }}\n\n[[objects]]\nmesh = \"a.obj\"\n[objects.material]\ntype = \"conductor\"\nalpha = 0.5\n[integrator]\nspp = 4\n"
        );
        let d = SceneDesc::parse(&text, Path::new("s.toml")).unwrap();
        let l = &d.lines;
        assert_eq!(l.line("camera"), Some(2));
        assert_eq!(l.line("camera.target"), Some(4));
        assert_eq!(l.line("camera.fov"), Some(2)); // left out: its table
        assert_eq!(l.line("objects[0].material.albedo"), Some(11));
        assert_eq!(l.line("objects[1].mesh"), Some(14));
        assert_eq!(l.line("objects[1].material"), Some(15));
        assert_eq!(l.line("objects[1].material.alpha"), Some(17));
        assert_eq!(l.line("integrator.spp"), Some(19));
        assert_eq!(l.line("integrator.threads"), Some(18));
        assert_eq!(l.line("nothing.here"), None);
    }
}
