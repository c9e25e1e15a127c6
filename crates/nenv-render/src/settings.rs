//! What the integrator is asked to do: [`RenderSettings`] (the scene's `[integrator]` table and
//! the camera's size), the [`Strategy`], and the bounds every value must respect.
//!
//! The bounds are what this renderer can honour on an ordinary machine, and they are checked
//! before anything is allocated or any thread started:
//!
//! | value | bound | why |
//! |---|---|---|
//! | `spp` | 1 ..= [`MAX_SPP`] | a pixel sums its samples in `f32` |
//! | `tile_size` | 1 ..= [`MAX_TILE`] | one tile at 1 spp is one wave of at most [`RenderSettings::max_wave`] paths, so memory stays bounded |
//! | `threads` | 0 ..= [`max_threads`] (0: every core) | every thread is an OS thread with its own stack |
//! | `max_depth` | 0 ..= [`MAX_DEPTH`] | longer paths carry nothing measurable |
//! | width, height | 1 ..= [`MAX_SIDE`], at most [`MAX_PIXELS`] in all | the image is held in memory (12 bytes a pixel) |

use serde::Deserialize;

/// Largest number of samples per pixel.
pub const MAX_SPP: u32 = 1 << 20;
/// Largest tile side, in pixels: `MAX_TILE^2` is the default [`RenderSettings::max_wave`].
pub const MAX_TILE: u32 = 256;
/// Largest number of surface interactions on a path.
pub const MAX_DEPTH: u32 = 1024;
/// Largest image side, in pixels.
pub const MAX_SIDE: u32 = 16384;
/// Largest number of pixels (8192 x 8192).
pub const MAX_PIXELS: u64 = 1 << 26;

/// Largest number of worker threads: four per core, and at least 256.
pub fn max_threads() -> usize {
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    (4 * cores).max(256)
}

/// How direct light from the environment is estimated.
#[derive(Clone, Copy, Debug, Default, Deserialize, PartialEq, Eq)]
#[serde(rename_all = "lowercase")]
pub enum Strategy {
    /// Light and BSDF sampling, power heuristic.
    #[default]
    Mis,
    /// Light sampling only (escaped BSDF rays after the first bounce count zero).
    Light,
    /// BSDF sampling only.
    Bsdf,
}

impl std::str::FromStr for Strategy {
    type Err = String;
    fn from_str(s: &str) -> std::result::Result<Self, String> {
        match s {
            "mis" => Ok(Strategy::Mis),
            "light" => Ok(Strategy::Light),
            "bsdf" => Ok(Strategy::Bsdf),
            _ => Err(format!("unknown strategy `{s}` (mis, light, bsdf)")),
        }
    }
}

/// Integrator settings (the scene's `[integrator]` table).
#[derive(Clone, Debug, PartialEq)]
pub struct RenderSettings {
    pub spp: u32,
    pub max_depth: u32,
    pub russian_roulette: bool,
    pub rr_depth: u32,
    pub seed: u64,
    pub tile_size: u32,
    /// Worker threads; 0 uses every core.
    pub threads: usize,
    pub strategy: Strategy,
    /// Largest number of paths in one wave (bounds memory; larger waves mean larger batches).
    pub max_wave: usize,
    /// Draw a progress bar on stderr.
    pub progress: bool,
}

impl Default for RenderSettings {
    fn default() -> Self {
        RenderSettings {
            spp: 16,
            max_depth: 16,
            russian_roulette: true,
            rr_depth: 3,
            seed: 0,
            tile_size: 25,
            threads: 0,
            strategy: Strategy::Mis,
            max_wave: (MAX_TILE * MAX_TILE) as usize,
            progress: false,
        }
    }
}

impl RenderSettings {
    /// The first value outside its bound, as `key = value: must be ...` (for scenes built in
    /// code; scene files are checked with the file's lines when they are read).
    pub fn check(&self, width: u32, height: u32) -> Result<(), String> {
        let bad = |key: &str, v: &dyn std::fmt::Display, bound: String| {
            Err(format!("{key} = {v}: must be {bound}"))
        };
        if !(1..=MAX_SPP).contains(&self.spp) {
            return bad("spp", &self.spp, format!("in 1..={MAX_SPP}"));
        }
        if !(1..=MAX_TILE).contains(&self.tile_size) {
            return bad("tile_size", &self.tile_size, format!("in 1..={MAX_TILE}"));
        }
        if self.max_depth > MAX_DEPTH {
            return bad("max_depth", &self.max_depth, format!("at most {MAX_DEPTH}"));
        }
        if self.threads > max_threads() {
            return bad(
                "threads",
                &self.threads,
                format!("at most {} (0: every core)", max_threads()),
            );
        }
        if self.max_wave == 0 {
            return bad("max_wave", &self.max_wave, "positive".into());
        }
        check_size(width, height)
    }
}

/// The image size bound: each side in `1..=MAX_SIDE`, at most `MAX_PIXELS` pixels.
pub fn check_size(width: u32, height: u32) -> Result<(), String> {
    for (key, v) in [("width", width), ("height", height)] {
        if !(1..=MAX_SIDE).contains(&v) {
            return Err(format!("{key} = {v}: must be in 1..={MAX_SIDE}"));
        }
    }
    let px = width as u64 * height as u64;
    if px > MAX_PIXELS {
        return Err(format!(
            "{width}x{height} is {px} pixels: at most {MAX_PIXELS} (8192x8192)"
        ));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bounds_name_the_value_and_the_bound() {
        let ok = RenderSettings::default();
        assert_eq!(ok.check(320, 240), Ok(()));
        let cases = [
            (
                RenderSettings {
                    spp: 0,
                    ..ok.clone()
                },
                "spp = 0: must be in 1..=1048576",
            ),
            (
                RenderSettings {
                    tile_size: 100_000,
                    ..ok.clone()
                },
                "tile_size = 100000: must be in 1..=256",
            ),
            (
                RenderSettings {
                    threads: usize::MAX,
                    ..ok.clone()
                },
                "threads = 18446744073709551615: must be at most",
            ),
        ];
        for (s, msg) in cases {
            let e = s.check(320, 240).unwrap_err();
            assert!(e.starts_with(msg), "{e}");
        }
        assert!(ok.check(0, 10).unwrap_err().starts_with("width = 0"));
        assert!(ok
            .check(16384, 16384)
            .unwrap_err()
            .contains("268435456 pixels"));
        assert_eq!(ok.check(16384, 4096), Ok(()));
        assert!(max_threads() >= 256);
    }
}
