//! HDR environment maps in memory.
//!
//! An [`EnvMap`] is a linear-RGB equirectangular image, row 0 at the top (see [`crate::equirect`]).
//! Loading, validation and preparation (resampling, rotation) build on this type.

use crate::equirect::{luminance, row_sin_theta};
use crate::{NenvError, Result};

/// Largest accepted map, per side (8192 x 4096 and anything smaller).
pub const MAX_WIDTH: usize = 8192;
/// Largest height accepted (rows).
pub const MAX_HEIGHT: usize = 8192;

/// A linear-RGB equirectangular image.
#[derive(Clone, Debug, PartialEq)]
pub struct EnvMap {
    width: usize,
    height: usize,
    /// Row-major, `height * width` pixels.
    pixels: Vec<[f32; 3]>,
}

impl EnvMap {
    /// A map from row-major pixels. Fails if the size is zero, too large, or does not match.
    pub fn new(width: usize, height: usize, pixels: Vec<[f32; 3]>) -> Result<Self> {
        if width == 0 || height == 0 || width > MAX_WIDTH || height > MAX_HEIGHT {
            return Err(NenvError::InvalidArgument(format!(
                "map size {width}x{height} is outside 1x1..{MAX_WIDTH}x{MAX_HEIGHT}"
            )));
        }
        if pixels.len() != width * height {
            return Err(NenvError::InvalidArgument(format!(
                "{} pixels given for a {width}x{height} map",
                pixels.len()
            )));
        }
        Ok(EnvMap {
            width,
            height,
            pixels,
        })
    }

    /// A map of one colour.
    pub fn constant(width: usize, height: usize, rgb: [f32; 3]) -> Result<Self> {
        Self::new(width, height, vec![rgb; width * height])
    }

    /// A map from a function of `(row, col)`.
    pub fn from_fn(
        width: usize,
        height: usize,
        mut f: impl FnMut(usize, usize) -> [f32; 3],
    ) -> Result<Self> {
        let mut pixels = Vec::with_capacity(width.saturating_mul(height).min(1 << 26));
        for r in 0..height {
            for c in 0..width {
                pixels.push(f(r, c));
            }
        }
        Self::new(width, height, pixels)
    }

    /// Columns (along u, the azimuth).
    pub fn width(&self) -> usize {
        self.width
    }

    /// Rows (along v, the polar angle; row 0 at +Y).
    pub fn height(&self) -> usize {
        self.height
    }

    /// The pixels, row-major, linear RGB.
    pub fn pixels(&self) -> &[[f32; 3]] {
        &self.pixels
    }

    /// The pixels, row-major, to change in place.
    pub fn pixels_mut(&mut self) -> &mut [[f32; 3]] {
        &mut self.pixels
    }

    /// The pixels, row-major, taken out of the map.
    pub fn into_pixels(self) -> Vec<[f32; 3]> {
        self.pixels
    }

    /// The pixel at `(row, col)`; panics outside the map.
    #[inline]
    pub fn get(&self, row: usize, col: usize) -> [f32; 3] {
        self.pixels[row * self.width + col]
    }

    /// Sets the pixel at `(row, col)`; panics outside the map.
    #[inline]
    pub fn set(&mut self, row: usize, col: usize, rgb: [f32; 3]) {
        self.pixels[row * self.width + col] = rgb;
    }

    /// The power of two at or below the largest finite value of the pixels (1 for a black map):
    /// the map divided by it has its largest value in `[1, 2)`, exactly (a division by a power
    /// of two). The SH and SG baselines fit and store their parameters at that unit scale, so
    /// that neither the fit nor a sampler of it depends on the map's absolute scale (1e-42,
    /// subnormal, or near `f32::MAX`, where float32 parameters would overflow).
    pub fn unit_scale(&self) -> f32 {
        let max = self
            .pixels
            .iter()
            .flatten()
            .copied()
            .filter(|x| x.is_finite())
            .fold(0.0f32, f32::max);
        if max > 0.0 {
            2f64.powi((max as f64).log2().floor() as i32) as f32
        } else {
            1.0
        }
    }

    /// Sampling weights, row-major: `Y * sin(theta_centre)` per pixel (the design's definition),
    /// in f64. Pixels that are not finite and non-negative weigh 0 (validation reports them).
    pub fn sampling_weights(&self) -> Vec<f64> {
        let mut w = Vec::with_capacity(self.pixels.len());
        for r in 0..self.height {
            let s = row_sin_theta(r, self.height);
            for c in 0..self.width {
                let y = luminance(self.get(r, c)) as f64;
                w.push(if y.is_finite() && y > 0.0 { y * s } else { 0.0 });
            }
        }
        w
    }
}
