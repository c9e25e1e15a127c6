//! Exact (tabular) importance sampling of an environment map: the ground truth that every other
//! representation in nenv is measured against.
//!
//! Both samplers draw pixel `(row, col)` with probability proportional to its sampling weight
//! `Y * sin(theta_centre)` ([`crate::EnvMap::sampling_weights`]) and then place the point uniformly inside
//! the pixel in `(u, v)`. They therefore have *exactly the same density*:
//!
//! ```text
//! pdf_uv(u, v)    = W * H * w(row, col) / sum(w)          (constant per pixel)
//! pdf_omega(dir)  = pdf_uv / (2 pi^2 sin(theta))          (crate::equirect::pdf_omega_from_uv)
//! ```
//!
//! They differ only in *how* a point of the unit square is warped onto that density, which decides
//! everything else:
//!
//! | | [`PiecewiseConstant2D`] (`pc`) | [`Hierarchical2D`] (`hier`) |
//! |---|---|---|
//! | idea | marginal CDF over rows, then a conditional CDF in the chosen row (pbrt's `PiecewiseConstant2D`) | a MIP pyramid of the weights; the point is warped level by level, coarse to fine, choosing one of (up to) four children and rescaling the random number (Clarberg et al. 2005; Mitsuba 3's `Hierarchical2D`) |
//! | memory | `8 (W+1) H + 8 (H+1)` bytes of f64 CDFs, plus 4 bytes per pixel of density: about 12 bytes per pixel | `8 * 4/3` bytes per cell of the f64 pyramid over the map padded to powers of two, plus the 4 bytes of density: about 15 bytes per pixel for power-of-two maps, up to about 4 times more when a side is just above a power of two |
//! | build | one pass of prefix sums: `O(W H)`, the cheapest | one pass per pyramid level: `O(W H)` too, about 4/3 of the work plus the padding |
//! | sample | two binary searches, `O(log W + log H)`, each over a contiguous f64 array | `log2(max(W, H))` levels, each 4 loads and 2 divisions; no search |
//! | pdf | one table lookup (same for both) | one table lookup |
//! | warp | continuous inside a row, torn at every row boundary (neighbouring rows have different conditional CDFs); `u.y` alone sets theta through one smooth monotone 1D map, so stratification in `u.y` becomes stratification in theta | continuous inside each cell of each level, torn along the quadtree's split lines at every scale; theta and phi each depend on bits of both `u.x` and `u.y` |
//! | invert | yes: exact bijection (up to the boundary rule below) | yes: exact bijection (up to the boundary rule below) |
//! | measured (README "Benchmarks"; 1k map, per CPU-second of one thread) | 4 to 5 M samples/s | 3 to 3.5 M samples/s |
//! | measured error with jittered points (`--bin stratification`) | reference | 1.3x to 2.4x the RMS error of `pc` |
//!
//! Which one to pick:
//! - Pick `pc`. For independent random points both give the same variance (same density, measured
//!   within a few percent); with jittered (stratified) points `pc` gave 1.3x to 2.4x lower RMS error
//!   for cosine-weighted irradiance on the shipped sky map, and it is smaller and samples faster.
//! - `hier` is the second exact reference: the same density through a different warp, to check that
//!   a result does not depend on the warp, and the method Mitsuba 3 recommends for structured
//!   (Sobol, Halton) point sets, which we have not measured. Its row-then-column order at each level
//!   follows Mitsuba 3; the column-then-row order measured worse still (1.5x to 3x).
//! - Both invert exactly, so either can back primary-sample-space methods.
//!
//! # Size handling of `Hierarchical2D`
//! The pyramid is built over the map padded with zero-weight cells to `next_pow2(W) x
//! next_pow2(H)` (so 1x1, 2x1, 3x2, 1000x500 all work); zero-weight cells are never chosen, so the
//! padding costs memory but never distorts the result. Levels halve each side until it reaches 1,
//! after which only the other side is split (children 2x1 or 1x2).
//!
//! # Boundaries, seam and poles (the contract of both samplers)
//! - Input `u` is clamped to `[0, 1]^2`; NaN counts as 0. `u.x = 1` and `u.y = 1` are valid.
//! - `pdf(d)` locates `d` with [`crate::equirect::uv_from_dir`] and [`crate::equirect::pixel_of_uv`] (the far
//!   edges u = 1, v = 1 belong to the last column/row; u = 1 itself wraps to 0) and divides by
//!   `sin(theta)` of `d`, clamped below by [`crate::equirect::SIN_THETA_MIN`]. A zero or non-finite
//!   direction has density 0.
//! - `sample` returns, for each point, exactly `pdf(dir)` (bit for bit): it places the point in the
//!   chosen pixel, converts it to a direction, and (for points within 1e-5 in uv of a pixel edge)
//!   checks that the direction maps back to the same pixel. Where f32 rounding would move it
//!   across a pixel edge (a band of about 1e-8 in uv around edges, the u = 1 seam, the pole points
//!   of rows that are not column 0), the in-pixel offset is
//!   pulled towards the pixel centre by the smallest of 1e-7, 1e-6, ... of a pixel that keeps the
//!   direction inside. So a sampled direction never lies in a zero-weight pixel and its density is
//!   always finite and positive.
//! - `invert(d)` returns the point of the unit square that `sample` maps to `d`, and `None` for
//!   directions in zero-weight pixels (density 0), where no such point exists.
//! - Maps whose weights sum to zero (or are not finite) use [`crate::UniformSphere`] instead;
//!   `is_fallback()` says so.

/// The `EnvSampler` impl shared by both tabular samplers: they differ only in their inherent
/// `sample_one` / `invert_one` warps over a common [`PixelTable`], and in the fallback-free case
/// everything else (batching, pdf lookup, uniform fallback) is the same.
macro_rules! impl_env_sampler {
    ($ty:ty, $name:literal) => {
        impl crate::EnvSampler for $ty {
            fn name(&self) -> &str {
                $name
            }

            fn sample_into(
                &self,
                u: &[glam::Vec2],
                dirs: &mut [glam::Vec3],
                pdf: &mut [f32],
            ) -> crate::Result<()> {
                let Some(table) = &self.table else {
                    return super::piecewise::fallback_sample(u, dirs, pdf);
                };
                crate::sampler::check_batch($name, u.len(), &[dirs.len(), pdf.len()])?;
                for ((&p, d), q) in u.iter().zip(dirs.iter_mut()).zip(pdf.iter_mut()) {
                    (*d, *q) = self.sample_one(table, p);
                }
                Ok(())
            }

            fn pdf_into(&self, dirs: &[glam::Vec3], pdf: &mut [f32]) -> crate::Result<()> {
                match &self.table {
                    Some(table) => {
                        crate::sampler::check_batch($name, dirs.len(), &[pdf.len()])?;
                        for (&d, p) in dirs.iter().zip(pdf.iter_mut()) {
                            *p = table.pdf(d);
                        }
                        Ok(())
                    }
                    None => crate::EnvSampler::pdf_into(&crate::UniformSphere, dirs, pdf),
                }
            }

            fn invert_into(
                &self,
                dirs: &[glam::Vec3],
                out: &mut [Option<glam::Vec2>],
            ) -> crate::Result<()> {
                match &self.table {
                    Some(table) => {
                        crate::sampler::check_batch($name, dirs.len(), &[out.len()])?;
                        for (&d, o) in dirs.iter().zip(out.iter_mut()) {
                            *o = self.invert_one(table, d);
                        }
                        Ok(())
                    }
                    None => crate::EnvSampler::invert_into(&crate::UniformSphere, dirs, out),
                }
            }

            fn is_invertible(&self) -> bool {
                true
            }

            fn is_fallback(&self) -> bool {
                self.table.is_none()
            }
        }
    };
}
pub(crate) use impl_env_sampler;

mod hierarchical;
mod piecewise;

pub use hierarchical::Hierarchical2D;
pub use piecewise::PiecewiseConstant2D;

use crate::equirect::{dir_from_uv, pdf_omega_from_uv, pixel_of_uv, sin_theta, uv_from_dir};
use crate::sampler::usable_dir;
use glam::{Vec2, Vec3};

/// Clamps a point of the unit square (NaN counts as 0) and widens it to f64.
#[inline]
pub(crate) fn sanitize(u: Vec2) -> (f64, f64) {
    let c = |x: f32| {
        if x.is_nan() {
            0.0
        } else {
            x.clamp(0.0, 1.0) as f64
        }
    };
    (c(u.x), c(u.y))
}

/// The per-pixel density table shared by both samplers, and the placement of points in pixels.
#[derive(Clone, Debug)]
pub(crate) struct PixelTable {
    pub width: usize,
    pub height: usize,
    /// `pdf_uv` per pixel, row-major. Pixels of positive weight are at least `f32::MIN_POSITIVE`.
    pub pdf_uv: Vec<f32>,
}

/// Distance in uv from a pixel edge beyond which a point's direction always maps back into the
/// pixel. The f32 round trip uv -> direction -> uv moves a point by at most about 1.5e-8 there
/// (measured by the test `round_trip_error_is_far_below_the_safe_margin`, which requires < 1e-6).
pub(crate) const SAFE_UV: f64 = 1e-5;

/// In-pixel margins tried, in order, when a placed point would round into another pixel.
const NUDGE: [f64; 8] = [0.0, 1e-7, 1e-6, 1e-5, 1e-4, 1e-3, 1e-2, 0.5];

impl PixelTable {
    /// The table of a map with the given weights; `total` must be their (positive) sum.
    pub fn new(width: usize, height: usize, weights: &[f64], total: f64) -> Self {
        let scale = (width * height) as f64 / total;
        let pdf_uv = weights
            .iter()
            .map(|&w| {
                if w > 0.0 {
                    ((w * scale) as f32).max(f32::MIN_POSITIVE)
                } else {
                    0.0
                }
            })
            .collect();
        PixelTable {
            width,
            height,
            pdf_uv,
        }
    }

    pub fn memory_bytes(&self) -> usize {
        self.pdf_uv.len() * std::mem::size_of::<f32>()
    }

    /// The direction of the point at offset `(tx, ty)` in `[0, 1]^2` inside pixel `(row, col)`,
    /// moved towards the centre just enough that the direction maps back into that pixel, and
    /// whether it does (always, unless the pixel is too small to hold any direction).
    ///
    /// Points farther than [`SAFE_UV`] from every pixel edge map back by construction; only the
    /// others are converted back and checked.
    #[inline]
    pub fn place(&self, row: usize, col: usize, tx: f64, ty: f64) -> (Vec3, bool) {
        let (w, h) = (self.width as f64, self.height as f64);
        let inside = |t: f64, n: f64| t.min(1.0 - t) > SAFE_UV * n;
        if inside(tx, w) && inside(ty, h) {
            let uv = Vec2::new(
                ((col as f64 + tx) / w) as f32,
                ((row as f64 + ty) / h) as f32,
            );
            return (dir_from_uv(uv), true);
        }
        let mut dir = Vec3::ZERO;
        for m in NUDGE {
            let x = tx.clamp(m, 1.0 - m);
            let y = ty.clamp(m, 1.0 - m);
            let uv = Vec2::new(((col as f64 + x) / w) as f32, ((row as f64 + y) / h) as f32);
            dir = dir_from_uv(uv);
            if pixel_of_uv(uv_from_dir(dir), self.width, self.height) == (row, col) {
                return (dir, true);
            }
        }
        (dir, false)
    }

    /// Places a point (see [`Self::place`]) and returns its direction with `pdf(direction)`.
    #[inline]
    pub fn place_with_pdf(&self, row: usize, col: usize, tx: f64, ty: f64) -> (Vec3, f32) {
        let (d, in_pixel) = self.place(row, col, tx, ty);
        let own = pdf_omega_from_uv(self.pdf_uv[row * self.width + col], sin_theta(d));
        if in_pixel {
            // pdf(d) finds this very pixel and the same sin(theta): the same bits.
            (d, own)
        } else {
            let p = self.pdf(d);
            (d, if p > 0.0 { p } else { own })
        }
    }

    /// The pixel containing a direction and the offset of the direction inside it, or `None` for
    /// a zero or non-finite direction.
    pub fn locate(&self, d: Vec3) -> Option<(usize, usize, f64, f64)> {
        if !usable_dir(d) {
            return None;
        }
        let uv = uv_from_dir(d);
        let (row, col) = pixel_of_uv(uv, self.width, self.height);
        let tx = (uv.x as f64 * self.width as f64 - col as f64).clamp(0.0, 1.0);
        let ty = (uv.y as f64 * self.height as f64 - row as f64).clamp(0.0, 1.0);
        Some((row, col, tx, ty))
    }

    /// Solid-angle density of a direction.
    #[inline]
    pub fn pdf(&self, d: Vec3) -> f32 {
        if !usable_dir(d) {
            return 0.0;
        }
        let (row, col) = pixel_of_uv(uv_from_dir(d), self.width, self.height);
        pdf_omega_from_uv(self.pdf_uv[row * self.width + col], sin_theta(d))
    }
}

/// Sum of the weights if they make a usable distribution (positive and finite).
pub(crate) fn usable_total(weights: &[f64]) -> Option<f64> {
    let total: f64 = weights.iter().sum();
    (total.is_finite() && total > 0.0).then_some(total)
}

#[cfg(test)]
mod tests;
