//! Renders of the evaluation: one scene per map (the scene file with its map replaced), any
//! sampler and radiance swapped in, a converged reference rendered once and kept on disk, and the
//! background mask.

use crate::error::{EvalError, Result};
use crate::metrics::Picture;
use nenv_core::{EnvRadiance, EnvSampler, RadianceKind, SamplerKind};
use nenv_render::scene::SceneDesc;
use nenv_render::{render, Environment, Scene, SceneOverrides};
use sha2::{Digest, Sha256};
use std::path::{Path, PathBuf};

/// How the evaluation renders.
#[derive(Clone, Debug)]
pub struct RenderPlan {
    pub scene: PathBuf,
    /// Picture size; `None` keeps the scene's.
    pub size: Option<(u32, u32)>,
    /// Samples per pixel of the equal-spp renders.
    pub spp: u32,
    /// Samples per pixel of the reference (`pc`, image radiance).
    pub reference_spp: u32,
    /// Worker threads (0: every core).
    pub threads: usize,
    /// Where references are kept between runs.
    pub cache: PathBuf,
}

/// A scene lit by one map, ready to take any environment.
pub struct MapScene {
    scene: Scene,
    desc: SceneDesc,
    scene_text: String,
    scale: f32,
    rotation: f32,
    seed: u64,
    pub width: u32,
    pub height: u32,
}

/// One finished render.
pub struct Rendered {
    pub picture: Picture,
    pub wall_s: f64,
    pub spp: u32,
}

fn absolute(p: &Path) -> PathBuf {
    std::fs::canonicalize(p).unwrap_or_else(|_| p.to_path_buf())
}

impl MapScene {
    /// The scene of `plan` lit by `map` (its `environment.map` replaced; everything else kept).
    pub fn load(plan: &RenderPlan, map: &Path) -> Result<MapScene> {
        let scene_text = std::fs::read_to_string(&plan.scene)
            .map_err(|e| EvalError::Core(nenv_core::NenvError::io(&plan.scene, e)))?;
        let mut desc = SceneDesc::parse(&scene_text, &plan.scene)?;
        desc.environment.map = Some(absolute(map));
        desc.environment.model = None;
        let scale = desc.environment.scale;
        let rotation = desc.environment.rotation;
        let seed = desc.integrator.seed;
        let (width, height) = plan.size.unwrap_or((desc.camera.width, desc.camera.height));
        // Built with a constant environment (no map loaded); every render swaps in its own.
        let overrides = SceneOverrides {
            sampler: Some(SamplerKind::Uniform),
            radiance: Some(RadianceKind::Constant),
            threads: Some(plan.threads),
            width: Some(width),
            height: Some(height),
            ..SceneOverrides::default()
        };
        let scene = Scene::from_desc(desc.clone(), &plan.scene, &overrides)?;
        Ok(MapScene {
            scene,
            desc,
            scene_text,
            scale,
            rotation,
            seed,
            width,
            height,
        })
    }

    /// Background pixels: those whose primary ray through the pixel centre misses every object.
    /// `true` = foreground (counted by a masked metric).
    pub fn foreground_mask(&self) -> Vec<bool> {
        let cam = &self.scene.camera;
        let mut m = Vec::with_capacity((self.width * self.height) as usize);
        for y in 0..self.height {
            for x in 0..self.width {
                let d = cam.direction(x as f32 + 0.5, y as f32 + 0.5);
                m.push(
                    self.scene
                        .geometry
                        .intersect(cam.origin(), d, f32::INFINITY)
                        .is_some(),
                );
            }
        }
        m
    }

    /// Renders with `sampler` (and `compensated` for the light samples MIS combines, where
    /// given) and `radiance` at `spp`, with `seed` added to the scene's.
    pub fn render(
        &mut self,
        sampler: Box<dyn EnvSampler>,
        compensated: Option<Box<dyn EnvSampler>>,
        radiance: Box<dyn EnvRadiance>,
        spp: u32,
        seed_offset: u64,
        progress: bool,
    ) -> Result<Rendered> {
        let mut env = Environment::new(sampler, radiance)
            .with_scale(self.scale)
            .with_rotation_deg(self.rotation);
        if let Some(c) = compensated {
            env = env.with_compensated(c);
        }
        self.scene.environment = env;
        self.scene.settings.spp = spp.max(1);
        self.scene.settings.seed = self.seed.wrapping_add(seed_offset);
        self.scene.settings.progress = progress;
        let (image, stats) = render(&self.scene)?;
        Ok(Rendered {
            picture: Picture::new(image.width as usize, image.height as usize, image.pixels),
            wall_s: stats.wall_s,
            spp: self.scene.settings.spp,
        })
    }

    /// The key of a reference render: the scene file's text, the map's content, the size, spp
    /// and seed. Any change renders a new reference.
    pub fn reference_key(&self, map_sha256: &str, spp: u32) -> String {
        let mut h = Sha256::new();
        h.update(self.scene_text.as_bytes());
        h.update(map_sha256.as_bytes());
        h.update(
            format!(
                "{}x{} spp {spp} seed {}",
                self.width, self.height, self.seed
            )
            .as_bytes(),
        );
        h.update(format!("{:?}", self.desc.integrator.max_depth).as_bytes());
        let d = h.finalize();
        d.iter().take(12).map(|b| format!("{b:02x}")).collect()
    }
}

/// Seed offset of reference renders, so that their noise is independent of the renders they
/// judge.
pub const REFERENCE_SEED_OFFSET: u64 = 0x5eed_0f4e;

/// Reads a cached reference (float32 little-endian: width, height, then RGB pixels).
pub fn read_reference(path: &Path, width: u32, height: u32) -> Option<Picture> {
    let bytes = std::fs::read(path).ok()?;
    if bytes.len() < 8 {
        return None;
    }
    let w = u32::from_le_bytes(bytes[0..4].try_into().ok()?);
    let h = u32::from_le_bytes(bytes[4..8].try_into().ok()?);
    let n = (w as usize) * (h as usize);
    if (w, h) != (width, height) || bytes.len() != 8 + n * 12 {
        return None;
    }
    let px: Vec<[f32; 3]> = bytes[8..]
        .chunks_exact(12)
        .map(|c| {
            let f = |i: usize| f32::from_le_bytes(c[i..i + 4].try_into().unwrap_or([0; 4]));
            [f(0), f(4), f(8)]
        })
        .collect();
    Some(Picture::new(w as usize, h as usize, px))
}

/// Writes a reference for [`read_reference`] (atomically).
pub fn write_reference(path: &Path, p: &Picture) -> Result<()> {
    if let Some(dir) = path.parent() {
        std::fs::create_dir_all(dir)
            .map_err(|e| EvalError::Core(nenv_core::NenvError::io(dir, e)))?;
    }
    let mut bytes = Vec::with_capacity(8 + p.pixels.len() * 12);
    bytes.extend_from_slice(&(p.width as u32).to_le_bytes());
    bytes.extend_from_slice(&(p.height as u32).to_le_bytes());
    for px in &p.pixels {
        for c in px {
            bytes.extend_from_slice(&c.to_le_bytes());
        }
    }
    nenv_core::io::write_bytes(path, &bytes)?;
    Ok(())
}
