//! Exact (tabular) importance sampling of an environment map: the ground truth that every other
//! representation in nenv is measured against.
//!
//! Every tabular sampler draws pixel `(row, col)` with probability proportional to its sampling
//! weight `Y * sin(theta_centre)` ([`crate::EnvMap::sampling_weights`]) and then places the point
//! uniformly inside the pixel in `(u, v)`. They therefore have *exactly the same density*:
//!
//! ```text
//! pdf_uv(u, v)    = W * H * w(row, col) / sum(w)          (constant per pixel)
//! pdf_omega(dir)  = pdf_uv / (2 pi^2 sin(theta))          (crate::equirect::pdf_omega_from_uv)
//! ```
//!
//! They differ only in the [`Warp`], *how* a point of the unit square is mapped onto a pixel and
//! an offset inside it, which decides everything else. One generic type, [`Tabular`], holds what
//! they share (the density table, the placement of points in pixels, the boundary rule, the batch
//! kernels and the uniform fallback); each method is a `Warp`:
//!
//! | | [`PiecewiseConstant2D`] (`pc`) | [`Hierarchical2D`] (`hier`) | [`Alias2D`] (`alias`) |
//! |---|---|---|---|
//! | idea | marginal CDF over rows, then a conditional CDF in the chosen row ([`PiecewiseConstant1D`]; pbrt's `PiecewiseConstant2D`) | a MIP pyramid of the weights; the point is warped level by level, coarse to fine, choosing one of (up to) four children and rescaling the random number (Clarberg et al. 2005; Mitsuba 3's `Hierarchical2D`) | an alias table over rows, then one per row over its columns (Walker 1977, Vose 1991): a cell and a coin flip per axis |
//! | memory | `8 (W+1) H` bytes of f64 CDFs plus 4 bytes per pixel of density: about 12 bytes per pixel | `8 * 4/3` bytes per cell of the f64 pyramid over the map padded to powers of two, plus the density: about 15 bytes per pixel for power-of-two maps, up to about 4 times more when a side is just above a power of two | 8 bytes per pixel (an f32 threshold and a u32 alias) plus the density: about 12 bytes per pixel |
//! | build | one pass of prefix sums, the cheapest | one pass per pyramid level, about 4/3 of the work plus the padding | prefix sums plus Vose's two-list pass per row: the dearest of the three, still `O(W H)` |
//! | sample | two binary searches, `O(log W + log H)`, over contiguous f64 arrays | `log2(max(W, H))` levels of 4 loads and 2 divisions | `O(1)`: two table entries, no search |
//! | pdf | one table lookup (the same code for all three) | one table lookup | one table lookup |
//! | warp | monotone in `u.y` (theta) and, inside a row, in `u.x` (phi): torn only at row boundaries; stratification in `u` carries over to the sphere | continuous inside each cell of each level, torn along the quadtree's split lines at every scale | torn everywhere: neighbouring points of the square land in unrelated pixels, so stratified points are no better than independent ones |
//! | invert | exact bijection | exact bijection | no (not a bijection: a pixel is reached from its own slot and from the slots that alias to it) |
//!
//! Measured speed, and the warp quality with jittered points, are in docs/benchmarks.md.
//!
//! Which one to pick:
//! - Pick `pc`. For independent random points all three give the same variance (same density);
//!   with jittered (stratified) points `pc` gave the lowest error of the three on the shipped sky,
//!   and it inverts, so it can back primary-sample-space methods.
//! - `alias` when sampling cost matters more than stratification (independent points, GPU-style
//!   wavefronts): no search, no data-dependent loop.
//! - `hier` is a second exact reference: the same density through a different warp, to check that
//!   a result does not depend on the warp, and the method Mitsuba 3 recommends for structured
//!   (Sobol, Halton) point sets, which we have not measured. Its row-then-column order at each level
//!   follows Mitsuba 3; the column-then-row order measured worse.
//!
//! # Batches and arithmetic
//! A batch is cut into chunks of [`LANES`] points kept as structure-of-arrays on the stack; each
//! step (the warp, the placement, the density lookup) is a loop over the chunk with no
//! data-dependent branch, which the compiler vectorizes, compiled for AVX-512, AVX2 and baseline
//! x86-64 and chosen at run time (the `multiversion` crate). Loads from the large tables (the alias
//! column slots, the pixels' densities; the texels in [`crate::lookup`]) get a pass over the chunk
//! of their own, after the arithmetic that computes their indices: with random points each of them
//! misses the cache, and a pass with little else in it keeps many of those misses in flight.
//! Directions, `(u, v)` and densities are f32 with the trigonometry of [`crate::equirect::fast`]
//! (stated error bounds). What stays f64:
//! the CDFs and the pyramid (see [`PiecewiseConstant1D`]: f32 would drop cells of tiny
//! probability) and the offsets a warp computes inside a pixel (they carry the low bits of `u`;
//! in f32 they would be coarse for dim pixels).
//!
//! Directions of unit length (squared length within 1e-4 of 1, [`fast::is_unit`]: what renderers
//! and the samplers themselves produce) are located without the scaling, the division and the
//! second square root that an arbitrary direction needs ([`fast::locate_unit`]). Each kernel
//! checks a chunk of [`fast::UNIT_CHUNK`] directions once and takes that path for the whole chunk
//! when all of them are unit length; the per-lane rule ([`fast::locate_lanes`]) picks the same
//! path by the direction alone, so the results do not depend on the batch (tests compare the two
//! bit for bit). Float-to-index conversions go through [`fast::trunc_i32`]: a saturating `as`
//! cast kept these loops from vectorizing well.
//!
//! # Size handling of `Hierarchical2D`
//! The pyramid is built over the map padded with zero-weight cells to `next_pow2(W) x
//! next_pow2(H)` (so 1x1, 2x1, 3x2, 1000x500 all work); zero-weight cells are never chosen, so the
//! padding costs memory but never distorts the result. Levels halve each side until it reaches 1,
//! after which only the other side is split (children 2x1 or 1x2).
//!
//! # Boundaries, seam and poles (the contract of every tabular sampler)
//! - Input `u` is clamped to `[0, 1]^2`; NaN counts as 0 ([`crate::sampler::sanitize`]).
//!   `u.x = 1` and `u.y = 1` are valid.
//! - `pdf(d)` locates `d` with [`crate::equirect::fast::locate`] (the far edges u = 1, v = 1 belong
//!   to the last column/row; u = 1 itself wraps to 0) and divides by `sin(theta)` of `d`, clamped
//!   below by [`crate::equirect::SIN_THETA_MIN`]. A zero or non-finite direction has density 0.
//! - `sample` returns, for each point, exactly `pdf(dir)` (bit for bit), and never a direction in
//!   a zero-weight pixel. The boundary rule: the point is placed in the chosen pixel and turned
//!   into a direction in f32 ([`crate::equirect::fast`]); that round trip moves a point by less
//!   than 2.5e-7 in uv (measured by a test), so a point farther than `EDGE_UV` = 1e-6 from every
//!   edge of its pixel stays in it, and its density is the pixel's over `sin(theta)` of the
//!   direction, computed by the very code `pdf` uses (no `atan2`, no branch, in the vectorized
//!   pass). The few points nearer an edge (a band of 1e-6 in uv, about 0.4% of the points on a 1k
//!   map) are located as `pdf` locates them, on a scalar path; where rounding moved one into
//!   another pixel (at the u = 1 seam, at the pole points of rows that are not column 0, within
//!   about 1e-7 of an edge), its in-pixel offset is pulled towards the pixel centre by the
//!   smallest of 1e-7, 1e-6, ... of a pixel that keeps the direction inside. The previous rule
//!   ran this check in f64 trigonometry; it cost about half of `pc` sampling.
//! - `invert(d)` (`pc`, `hier`) returns the point of the unit square that `sample` maps to `d`,
//!   and `None` for directions in zero-weight pixels (density 0), where no such point exists.
//! - Maps whose weights sum to zero (or are not finite) use [`crate::UniformSphere`] itself;
//!   `is_fallback()` says so.

pub(crate) mod alias;
pub(crate) mod dist1d;
mod hierarchical;
mod piecewise;

pub use alias::{AliasWarp, Slot as AliasSlot};
pub use dist1d::PiecewiseConstant1D;
pub use hierarchical::HierWarp;
pub use piecewise::PcWarp;

/// Piecewise-constant 2D sampling (`pc`): rows by a marginal CDF, then columns by the row's CDF.
pub type PiecewiseConstant2D = Tabular<PcWarp>;
/// Hierarchical sample warping over a MIP pyramid of the weights (`hier`).
pub type Hierarchical2D = Tabular<HierWarp>;
/// Alias-table sampling (`alias`): rows, then columns, each in `O(1)`.
pub type Alias2D = Tabular<AliasWarp>;

use crate::equirect::{fast, SIN_THETA_MIN};
use crate::sampler::{check_batch, sanitize};
use crate::{EnvMap, EnvSampler, NenvError, Result, UniformSphere};
use glam::{Vec2, Vec3};
use multiversion::multiversion;

/// Points per chunk of a batch (structure-of-arrays on the stack).
pub const LANES: usize = 64;

/// Where a warp put each point of a chunk: the pixel and the offset inside it, in `[0, 1]^2`.
#[derive(Clone, Debug)]
pub struct Placed {
    /// Row of each point's pixel.
    pub row: [u32; LANES],
    /// Column of each point's pixel.
    pub col: [u32; LANES],
    /// Offset inside the pixel along u, in `[0, 1]`.
    pub tx: [f64; LANES],
    /// Offset inside the pixel along v, in `[0, 1]`.
    pub ty: [f64; LANES],
}

impl Default for Placed {
    fn default() -> Self {
        Placed {
            row: [0; LANES],
            col: [0; LANES],
            tx: [0.5; LANES],
            ty: [0.5; LANES],
        }
    }
}

/// How a tabular method maps the unit square onto pixels of positive weight: the one part that
/// differs between `pc`, `hier` and `alias`. A new exact method is a new `Warp`.
pub trait Warp: Send + Sync + Sized {
    /// The method's name (`pc`, `hier`, `alias`).
    const NAME: &'static str;
    /// Whether [`Self::invert`] is available (the warp is a bijection).
    const INVERTIBLE: bool;

    /// The warp of `width x height` weights, row-major, non-negative, with a positive finite sum.
    fn build(width: usize, height: usize, weights: &[f64]) -> Self;

    /// Warps one chunk of points, each already in `[0, 1]^2`, to pixels of positive weight and
    /// offsets inside them.
    fn warp(&self, ux: &[f32; LANES], uy: &[f32; LANES], out: &mut Placed);

    /// The point that [`Self::warp`] maps to offset `(tx, ty)` of pixel `(row, col)`, a pixel of
    /// positive weight.
    fn invert(&self, _row: usize, _col: usize, _tx: f64, _ty: f64) -> Option<Vec2> {
        None
    }

    /// Heap memory of the warp's tables.
    fn memory_bytes(&self) -> usize;
}

/// An exact sampler of a map: the density table shared by every method, and the method's warp.
#[derive(Clone, Debug)]
pub struct Tabular<W: Warp> {
    /// `None` for a map without energy: the sampler is [`UniformSphere`] then.
    inner: Option<(PixelTable, W)>,
    width: usize,
    height: usize,
}

impl<W: Warp> Tabular<W> {
    /// The sampler of `map`'s pixels (uniform on the sphere for a map without energy).
    pub fn new(map: &EnvMap) -> Self {
        let (width, height) = (map.width(), map.height());
        let weights = map.sampling_weights();
        let inner = usable_total(&weights).map(|total| {
            (
                PixelTable::new(width, height, &weights, total),
                W::build(width, height, &weights),
            )
        });
        Tabular {
            inner,
            width,
            height,
        }
    }

    /// True when the map has no energy and uniform sphere sampling is used instead.
    pub fn is_fallback(&self) -> bool {
        self.inner.is_none()
    }

    /// Heap memory held by the sampler (tables only).
    pub fn memory_bytes(&self) -> usize {
        self.inner
            .as_ref()
            .map_or(0, |(t, w)| t.memory_bytes() + w.memory_bytes())
    }

    /// Columns of the map the tables were built from.
    pub fn width(&self) -> usize {
        self.width
    }

    /// Rows of the map the tables were built from.
    pub fn height(&self) -> usize {
        self.height
    }

    /// The warp (`None` for the uniform fallback).
    pub fn warp(&self) -> Option<&W> {
        self.inner.as_ref().map(|(_, w)| w)
    }

    /// The density table every tabular sampler shares (`None` for the uniform fallback): per
    /// pixel, row-major, `pdf_uv / (2 pi^2)` in f32, so that `pdf_omega(d)` is the entry of the
    /// pixel holding `d` (`row = trunc(v H)`, `col = trunc(u W)`, clamped into the map) over
    /// `max(sin(theta), SIN_THETA_MIN)` (see the module documentation). Renderers that port the
    /// sampler to their own kernels (the Python bindings hand it to Mitsuba 3) read it here.
    pub fn density(&self) -> Option<&[f32]> {
        self.inner.as_ref().map(|(t, _)| t.density.as_slice())
    }
}

impl<W: Warp> EnvSampler for Tabular<W> {
    fn name(&self) -> &str {
        W::NAME
    }

    fn sample_into(&self, u: &[Vec2], dirs: &mut [Vec3], pdf: &mut [f32]) -> Result<()> {
        let Some((table, warp)) = &self.inner else {
            return UniformSphere.sample_into(u, dirs, pdf);
        };
        check_batch(W::NAME, u.len(), &[dirs.len(), pdf.len()])?;
        sample_batch(table, warp, u, dirs, pdf);
        Ok(())
    }

    fn pdf_into(&self, dirs: &[Vec3], pdf: &mut [f32]) -> Result<()> {
        let Some((table, _)) = &self.inner else {
            return UniformSphere.pdf_into(dirs, pdf);
        };
        check_batch(W::NAME, dirs.len(), &[pdf.len()])?;
        pdf_batch(table, dirs, pdf);
        Ok(())
    }

    fn invert_into(&self, dirs: &[Vec3], out: &mut [Option<Vec2>]) -> Result<()> {
        if !W::INVERTIBLE {
            return Err(NenvError::Unsupported {
                method: W::NAME.to_string(),
                operation: "invert",
            });
        }
        let Some((table, warp)) = &self.inner else {
            return UniformSphere.invert_into(dirs, out);
        };
        check_batch(W::NAME, dirs.len(), &[out.len()])?;
        for (&d, o) in dirs.iter().zip(out.iter_mut()) {
            *o = table
                .locate(d)
                .and_then(|(row, col, tx, ty)| warp.invert(row, col, tx, ty));
        }
        Ok(())
    }

    fn is_invertible(&self) -> bool {
        W::INVERTIBLE
    }

    fn is_fallback(&self) -> bool {
        self.inner.is_none()
    }

    fn memory_bytes(&self) -> Option<usize> {
        Some(Tabular::memory_bytes(self))
    }
}

/// The targets the batch kernels are compiled for, best first (chosen at run time).
macro_rules! kernel {
    ($item:item) => {
        #[multiversion(targets(
            "x86_64+avx512f+avx512bw+avx512vl+avx512dq+avx2+fma+bmi1+bmi2+lzcnt+popcnt",
            "x86_64+avx2+fma+bmi1+bmi2+lzcnt+popcnt",
        ))]
        $item
    };
}

kernel! {
    /// Samples a batch: warp, place, locate and look up, chunk by chunk.
    fn sample_batch<W: Warp>(
        table: &PixelTable,
        warp: &W,
        u: &[Vec2],
        dirs: &mut [Vec3],
        pdf: &mut [f32],
    ) {
        let mut ux = [0.5f32; LANES];
        let mut uy = [0.5f32; LANES];
        let mut placed = Placed::default();
        let mut out = Lanes::default();
        for ((uc, dc), pc) in u
            .chunks(LANES)
            .zip(dirs.chunks_mut(LANES))
            .zip(pdf.chunks_mut(LANES))
        {
            // Lanes past the end of a short chunk keep earlier (valid) points; their results are
            // not written.
            for ((p, x), y) in uc.iter().zip(ux.iter_mut()).zip(uy.iter_mut()) {
                let p = sanitize(*p);
                (*x, *y) = (p.x, p.y);
            }
            warp.warp(&ux, &uy, &mut placed);
            table.place_lanes(&placed, &mut out);
            for (i, (d, p)) in dc.iter_mut().zip(pc.iter_mut()).enumerate() {
                *d = Vec3::new(out.x[i], out.y[i], out.z[i]);
                *p = out.pdf[i];
            }
            // Points near a pixel edge: locate the direction as `pdf` does (rare).
            for i in 0..uc.len() {
                if out.near_edge[i] {
                    let (r, c) = (placed.row[i], placed.col[i]);
                    (dc[i], pc[i]) = table.place_checked(r, c, placed.tx[i], placed.ty[i]);
                }
            }
        }
    }
}

kernel! {
    /// The density of a batch of directions.
    /// Chunks whose directions are all of unit length (the usual case) take the unit path
    /// whole; the results are those of the per-lane choice (see [`fast::locate_in`]).
    fn pdf_batch(table: &PixelTable, dirs: &[Vec3], pdf: &mut [f32]) {
        let (chunks, rest) = dirs.as_chunks::<{ fast::UNIT_CHUNK }>();
        let (pdf_chunks, pdf_rest) = pdf.as_chunks_mut::<{ fast::UNIT_CHUNK }>();
        for (d, p) in chunks.iter().zip(pdf_chunks.iter_mut()) {
            if fast::all_unit(d) {
                table.pdf_lanes::<true>(d, p);
            } else {
                table.pdf_lanes::<false>(d, p);
            }
        }
        if fast::all_unit(rest) {
            table.pdf_lanes::<true>(rest, pdf_rest);
        } else {
            table.pdf_lanes::<false>(rest, pdf_rest);
        }
    }
}

/// Directions and densities of one chunk.
pub(crate) struct Lanes {
    pub(crate) x: [f32; LANES],
    pub(crate) y: [f32; LANES],
    pub(crate) z: [f32; LANES],
    pub(crate) pdf: [f32; LANES],
    /// Whether the point lies within [`EDGE_UV`] of an edge of its pixel (its direction may
    /// round into a neighbour).
    pub(crate) near_edge: [bool; LANES],
}

impl Default for Lanes {
    fn default() -> Self {
        Lanes {
            x: [0.0; LANES],
            y: [0.0; LANES],
            z: [0.0; LANES],
            pdf: [0.0; LANES],
            near_edge: [false; LANES],
        }
    }
}

/// The per-pixel density shared by every tabular sampler, and the placement of points in pixels.
#[derive(Clone, Debug)]
pub(crate) struct PixelTable {
    width: usize,
    height: usize,
    /// `pdf_uv / (2 pi^2)` per pixel, row-major, in f32: dividing it by `sin(theta)` gives
    /// `pdf_omega` (the same operations as [`crate::equirect::pdf_omega_from_uv`]). Pixels of
    /// positive weight are positive.
    density: Vec<f32>,
}

/// Distance in uv from a pixel edge beyond which a point's direction always lands back in the
/// pixel through the f32 conversions ([`fast::dir_from_uv`], then [`fast::locate`] and the pixel
/// lookup): their round trip moves a point by less than 2.5e-7 in uv, rounding of `u * W`
/// included (the test `fast_round_trip_is_far_below_the_edge_margin` measures it). Only points
/// within it are located and checked.
pub(crate) const EDGE_UV: f64 = 1e-6;

/// Distance in uv from a pixel edge beyond which the f64 round trip of
/// [`crate::equirect::dir_from_uv`] and [`crate::equirect::uv_from_dir`] maps back into the pixel
/// (with a factor of ten to spare, measured by `round_trip_error_is_far_below_the_safe_margin`).
#[cfg(test)]
pub(crate) const SAFE_UV: f64 = 1e-5;

/// In-pixel margins tried, in order, when a placed point would round into another pixel.
const NUDGE: [f64; 8] = [0.0, 1e-7, 1e-6, 1e-5, 1e-4, 1e-3, 1e-2, 0.5];

impl PixelTable {
    /// The table of a map with the given weights; `total` must be their (positive) sum.
    pub(crate) fn new(width: usize, height: usize, weights: &[f64], total: f64) -> Self {
        assert!(width * height == weights.len() && weights.len() <= i32::MAX as usize);
        let scale = (width * height) as f64 / total;
        let density = weights
            .iter()
            .map(|&w| {
                if w > 0.0 {
                    let pdf_uv = ((w * scale) as f32).max(f32::MIN_POSITIVE);
                    pdf_uv * crate::equirect::INV_TWO_PI_SQ
                } else {
                    0.0
                }
            })
            .collect();
        PixelTable {
            width,
            height,
            density,
        }
    }

    pub(crate) fn memory_bytes(&self) -> usize {
        self.density.capacity() * std::mem::size_of::<f32>()
    }

    /// The pixel index of a direction and its density (0 and index 0 for an unusable direction).
    /// `pdf` and the boundary rule of `sample` both use this one function.
    #[inline(always)]
    pub(crate) fn lookup(&self, x: f32, y: f32, z: f32) -> (u32, f32) {
        self.lookup_in::<false>(x, y, z)
    }

    /// [`Self::lookup`] inside a batch kernel: with `UNIT`, of a direction that
    /// [`fast::is_unit`] (the same result, through [`fast::locate_in`]).
    #[inline(always)]
    pub(crate) fn lookup_in<const UNIT: bool>(&self, x: f32, y: f32, z: f32) -> (u32, f32) {
        let (u, v, sin, ok) = fast::locate_in::<UNIT>(x, y, z);
        let (w, h) = (self.width as i32, self.height as i32);
        let col = fast::trunc_i32(u * w as f32, 0, w - 1);
        let row = fast::trunc_i32(v * h as f32, 0, h - 1);
        let idx = row * w + col;
        // SAFETY: 0 <= row < h and 0 <= col < w (u, v >= 0), so 0 <= idx < w * h =
        // density.len() (checked in `new`, below 2^31). A signed index gathers 16 lanes at once.
        let dens = unsafe { *self.density.as_ptr().offset(idx as isize) };
        let pdf = if ok {
            dens / sin.max(SIN_THETA_MIN)
        } else {
            0.0
        };
        (idx as u32, pdf)
    }

    /// The densities of a chunk of directions, every one of them unit length with `UNIT`.
    #[inline(always)]
    fn pdf_lanes<const UNIT: bool>(&self, dirs: &[Vec3], pdf: &mut [f32]) {
        for (d, p) in dirs.iter().zip(pdf.iter_mut()) {
            *p = self.lookup_in::<UNIT>(d.x, d.y, d.z).1;
        }
    }

    /// The `(u, v)` of offset `(tx, ty)` in pixel `(row, col)`.
    #[inline(always)]
    fn uv(&self, row: u32, col: u32, tx: f64, ty: f64) -> (f32, f32) {
        let (iw, ih) = (1.0 / self.width as f64, 1.0 / self.height as f64);
        (
            ((col as f64 + tx) * iw) as f32,
            ((row as f64 + ty) * ih) as f32,
        )
    }

    /// Places a chunk of points: direction and density, and whether the point lies near an edge
    /// of its pixel. Away from the edges the direction stays in the pixel, so the density is that
    /// pixel's over the direction's `sin(theta)`, the same bits as `pdf` (no `atan2`).
    ///
    /// The directions of [`fast::dir_from_uv`] are of unit length to about 1e-6, so `sin(theta)`
    /// takes the unit path ([`fast::sin_theta_unit`]); should a chunk hold a direction that is
    /// not [`fast::is_unit`], its densities are computed again the way `pdf` computes them.
    #[inline(always)]
    pub(crate) fn place_lanes(&self, p: &Placed, out: &mut Lanes) {
        let (mx, my) = (EDGE_UV * self.width as f64, EDGE_UV * self.height as f64);
        // The pixels' densities first (a load per lane from a large table, overlapping).
        let density: [f32; LANES] = std::array::from_fn(|i| self.placed_density(p, i));
        let mut all_unit = true;
        for (i, &dens) in density.iter().enumerate() {
            let (u, v) = self.uv(p.row[i], p.col[i], p.tx[i], p.ty[i]);
            let (x, y, z) = fast::dir_from_uv(u, v);
            all_unit &= fast::is_unit(x, y, z);
            let sin = fast::sin_theta_unit(x, y, z);
            out.x[i] = x;
            out.y[i] = y;
            out.z[i] = z;
            out.pdf[i] = dens / sin.max(SIN_THETA_MIN);
            let (tx, ty) = (p.tx[i], p.ty[i]);
            out.near_edge[i] = tx.min(1.0 - tx) < mx || ty.min(1.0 - ty) < my;
        }
        if !all_unit {
            self.place_general(p, out);
        }
    }

    /// The density of the pixel where a warp placed point `i`.
    #[inline(always)]
    fn placed_density(&self, p: &Placed, i: usize) -> f32 {
        let idx = p.row[i] * self.width as u32 + p.col[i];
        // SAFETY: a warp places points in pixels of the map: idx < w * h = density.len().
        unsafe { *self.density.as_ptr().add(idx as usize) }
    }

    /// The densities of [`Self::place_lanes`] through the per-lane choice of
    /// [`fast::sin_theta_lanes`], for a chunk with a direction that is not of unit length.
    #[cold]
    fn place_general(&self, p: &Placed, out: &mut Lanes) {
        for i in 0..LANES {
            let sin = fast::sin_theta_lanes(out.x[i], out.y[i], out.z[i]);
            out.pdf[i] = self.placed_density(p, i) / sin.max(SIN_THETA_MIN);
        }
    }

    /// The direction of a point near an edge of its pixel and `pdf` of it: located as `pdf`
    /// locates it and, where it rounded into another pixel, moved towards the centre just enough
    /// to stay inside (see the module documentation).
    #[cold]
    pub(crate) fn place_checked(&self, row: u32, col: u32, tx: f64, ty: f64) -> (Vec3, f32) {
        self.place_checked_inline(row, col, tx, ty)
    }

    /// [`Self::place_checked`], inlined into the caller (the product sampler places every point
    /// this way, inside its own vectorized kernels).
    #[inline(always)]
    pub(crate) fn place_checked_inline(&self, row: u32, col: u32, tx: f64, ty: f64) -> (Vec3, f32) {
        let own = row * self.width as u32 + col;
        let mut last = (Vec3::Y, 0.0);
        for m in NUDGE {
            let (u, v) = self.uv(row, col, tx.clamp(m, 1.0 - m), ty.clamp(m, 1.0 - m));
            let (x, y, z) = fast::dir_from_uv(u, v);
            let (idx, pdf) = self.lookup(x, y, z);
            if idx == own {
                return (Vec3::new(x, y, z), pdf);
            }
            last = (Vec3::new(x, y, z), pdf);
        }
        // The pixel is too small to hold a direction of its own (it never happens on a map of
        // at most 8192 x 8192): keep the last direction with its own density if it has one.
        let (d, pdf) = last;
        let d_pdf = if pdf > 0.0 {
            pdf
        } else {
            let s = fast::sin_theta_lanes(d.x, d.y, d.z);
            self.density[own as usize] / s.max(SIN_THETA_MIN)
        };
        (d, d_pdf)
    }

    /// The pixel containing a direction of positive density (the pixel `pdf` finds) and the
    /// offset of the direction inside it, or `None` (zero, non-finite, or in a zero-weight
    /// pixel). The offset comes from the f64 conversion ([`crate::equirect::uv_from_dir`]
    /// without its rounding to f32): `invert` needs the low bits that f32 `(u, v)` would drop.
    fn locate(&self, d: Vec3) -> Option<(usize, usize, f64, f64)> {
        let (idx, pdf) = self.lookup(d.x, d.y, d.z);
        if pdf <= 0.0 {
            return None;
        }
        let (row, col) = (idx as usize / self.width, idx as usize % self.width);
        let (x, y, z) = (d.x as f64, d.y as f64, d.z as f64);
        let tau = std::f64::consts::TAU;
        let u = x.atan2(-z).rem_euclid(tau) / tau;
        let v = (x * x + z * z).sqrt().atan2(y) / std::f64::consts::PI;
        // Across the seam, u near 1 belongs to column 0 and u near 0 to the last column.
        let mut fx = u * self.width as f64 - col as f64;
        if fx > 1.5 {
            fx -= self.width as f64;
        } else if fx < -0.5 {
            fx += self.width as f64;
        }
        let tx = fx.clamp(0.0, 1.0);
        let ty = (v * self.height as f64 - row as f64).clamp(0.0, 1.0);
        Some((row, col, tx, ty))
    }
}

/// Sum of the weights if they make a usable distribution (positive and finite).
pub(crate) fn usable_total(weights: &[f64]) -> Option<f64> {
    let total: f64 = weights.iter().sum();
    (total.is_finite() && total > 0.0).then_some(total)
}

#[cfg(test)]
mod tests;
