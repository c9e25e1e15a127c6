//! Analytic baselines: spherical harmonics ([`ShRadiance`]) and spherical Gaussians
//! ([`SgRadiance`]), the compact representations NEnv is compared with, and [`Tabulated`], which
//! samples any radiance by tabulating it on a grid and handing the table to the exact
//! piecewise-constant sampler.
//!
//! They live in nenv-core (not in the evaluation crate) because they are methods like the others:
//! [`crate::SamplerKind::Sh`] / [`crate::RadianceKind::Sh`] (and `Sg`) are built by the one
//! factory in [`crate::method`], so `nenv render --radiance sh` and `--sampler sg` work as any
//! other choice does.

mod sg;
mod sh;

pub use sg::{fibonacci_directions, Lobe, SgRadiance, FIT_WIDTH, MAX_LOBES};
pub use sh::{ShRadiance, MAX_BANDS};

use crate::equirect::{dir_from_uv, pixel_centre_uv};
use crate::tabular::PiecewiseConstant2D;
use crate::{EnvMap, EnvRadiance, EnvSampler, Result};
use glam::{Vec2, Vec3};

/// The default band count of [`crate::SamplerKind::Sh`] / [`crate::RadianceKind::Sh`]: 32 bands,
/// the paper's 1024 coefficients.
pub const DEFAULT_SH_BANDS: usize = 32;

/// The default lobe count of the SG methods: 512, the paper's "16 x 32".
pub const DEFAULT_SG_LOBES: usize = 512;

/// The floor added to every tabulated pixel, as a fraction of the table's mean (per channel), so
/// that a tabulated sampler never has zero density where the approximation clamped to 0 but the
/// real map has light (zero density there would bias light sampling without MIS).
pub const TABULATION_FLOOR: f32 = 1e-3;

/// `radiance` at the pixel centres of a `width x height` map, each channel clamped at 0 (NaN
/// counts as 0), plus [`TABULATION_FLOOR`] times the channel's mean.
pub fn tabulate(radiance: &dyn EnvRadiance, width: usize, height: usize) -> Result<EnvMap> {
    let dirs: Vec<Vec3> = (0..height)
        .flat_map(|r| (0..width).map(move |c| dir_from_uv(pixel_centre_uv(r, c, width, height))))
        .collect();
    let vals = radiance.eval(&dirs)?;
    let clean = |x: f32| if x.is_finite() && x > 0.0 { x } else { 0.0 };
    let mut pixels: Vec<[f32; 3]> = vals
        .iter()
        .map(|v| [clean(v.x), clean(v.y), clean(v.z)])
        .collect();
    let n = pixels.len().max(1) as f64;
    let mut mean = [0.0f64; 3];
    for p in &pixels {
        for ch in 0..3 {
            mean[ch] += p[ch] as f64 / n;
        }
    }
    for p in &mut pixels {
        for ch in 0..3 {
            p[ch] += TABULATION_FLOOR * mean[ch] as f32;
        }
    }
    EnvMap::new(width, height, pixels)
}

/// An exact piecewise-constant sampler of a tabulated approximation, under the approximation's
/// name (`sh`, `sg`): sampling "a cheap approximation of the map" as one more point of the trade.
pub struct Tabulated {
    name: String,
    inner: PiecewiseConstant2D,
}

impl Tabulated {
    /// Tabulates `radiance` on a `width x height` grid (see [`tabulate`]) and builds the sampler.
    pub fn new(
        name: impl Into<String>,
        radiance: &dyn EnvRadiance,
        width: usize,
        height: usize,
    ) -> Result<Tabulated> {
        let table = tabulate(radiance, width, height)?;
        Ok(Tabulated {
            name: name.into(),
            inner: PiecewiseConstant2D::new(&table),
        })
    }

    /// Bytes of the sampling table (that of `pc` on a map of the same size).
    pub fn memory_bytes(&self) -> usize {
        self.inner.memory_bytes()
    }
}

impl EnvSampler for Tabulated {
    fn name(&self) -> &str {
        &self.name
    }

    fn sample_into(&self, u: &[Vec2], dirs: &mut [Vec3], pdf: &mut [f32]) -> Result<()> {
        self.inner.sample_into(u, dirs, pdf)
    }

    fn pdf_into(&self, dirs: &[Vec3], pdf: &mut [f32]) -> Result<()> {
        self.inner.pdf_into(dirs, pdf)
    }

    fn invert_into(&self, dirs: &[Vec3], out: &mut [Option<Vec2>]) -> Result<()> {
        self.inner.invert_into(dirs, out)
    }

    fn is_invertible(&self) -> bool {
        true
    }

    fn is_fallback(&self) -> bool {
        self.inner.is_fallback()
    }

    fn memory_bytes(&self) -> Option<usize> {
        Some(self.inner.memory_bytes())
    }
}
