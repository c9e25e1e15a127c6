//! Radiance from an equirectangular image: the first [`EnvRadiance`] implementation.
//!
//! - [`Filter::Bilinear`] (the default) interpolates between the four nearest pixel centres
//!   (`((j + 0.5) / W, (i + 0.5) / H)`), wrapping in `u` across the seam at `u = 0 = 1` and
//!   clamping in `v`: above the first row's centres and below the last row's, the value is
//!   constant in `v` (so at a pole it still varies with `u`, as the image does). It is what a
//!   renderer user expects to see (a smooth background, no blocky texels when the map is seen
//!   directly at a higher resolution than its own) and what Mitsuba 3's `envmap` does, so renders
//!   compare with it directly.
//! - [`Filter::Nearest`] returns the pixel that contains the direction's `(u, v)` (the far
//!   edges u = 1, v = 1 belong to the last column and row). It is exactly the piecewise-constant function the tabular
//!   samplers importance-sample, so `radiance / pdf` of a light sample is constant inside a pixel
//!   (up to `sin(theta)`): the lowest-variance choice for direct light from `pc` / `hier`, and what
//!   pbrt-v4's image infinite light does. Both are unbiased under MIS with any sampler.
//!
//! Texel convention: pixel `(i, j)` of a `W x H` map has its centre at `u = (j + 0.5) / W`,
//! `v = (i + 0.5) / H` (Mitsuba 3 places columns the same way but rows at `v = i / (H - 1)`, so
//! its row 0 lies on the pole; see `docs/DESIGN.md`).
//!
//! Lookups run in f32 on batches that the compiler vectorizes (the direction is located with
//! [`crate::equirect::fast`]; AVX-512, AVX2 or baseline chosen at run time), so `nearest` finds
//! exactly the pixel whose density the tabular samplers report for the same direction.
//!
//! Speed: a lookup of a map larger than the caches waits on memory, so the lookup keeps its own
//! copy of the pixels as 16-byte RGBA texels with the first column repeated after the last (each
//! texel one vector load, the two texels of a row adjacent; `W + 1` texels a row, 16 bytes each:
//! 8.4 MB for a 1024 x 512 map, reported by `memory_bytes` with the map's own 6.3 MB), and a batch
//! runs software pipelined: the texel indices of 64 directions are computed (vectorized) while the
//! previous 64 are blended, and each blend prefetches the texels of its counterpart in the next
//! chunk. The arithmetic is the per-channel float32 blend in the same order, so the radiance is
//! the same, bit for bit, as a lookup in the map's float32 RGB pixels.
//!
//! A zero-length or non-finite direction has no radiance (black).

use glam::{Vec2, Vec3, Vec4};
use multiversion::multiversion;
use rayon::prelude::*;

use crate::equirect::fast;
use crate::kinds::kinds;
use crate::sampler::check_batch;
use crate::{EnvMap, EnvRadiance, Result};
use std::sync::Arc;

kinds! {
    /// How [`ImageRadiance`] reconstructs the image between pixels (see the module documentation).
    #[derive(Default)]
    pub enum Filter ("filter") {
        /// Interpolation between the four nearest pixel centres (the default).
        #[default]
        Bilinear = "bilinear",
        /// The pixel that contains the direction.
        Nearest = "nearest",
    }
}

/// An image lookup of a map, in world directions.
#[derive(Clone, Debug)]
pub struct ImageRadiance {
    map: Arc<EnvMap>,
    filter: Filter,
    texels: Texels,
}

/// Batches at least this long are evaluated in parallel.
const PAR_MIN: usize = 4096;

/// The map's pixels laid out for lookups: float32 RGBA texels (alpha 0, unused), 16-byte
/// aligned, in rows of `W + 1` whose last texel repeats the row's first. A texel is one aligned
/// 16-byte load instead of three scalar loads or gathers, and the two texels of a row that
/// bilinear interpolation blends are always adjacent (32 bytes, in one 64-byte cache line three
/// times in four), so the seam needs no wrap. The values are the map's, unchanged: results are
/// those of the float32 RGB pixels, bit for bit.
#[derive(Clone, Debug)]
struct Texels {
    data: Vec<Vec4>,
    /// Texels per row, `W + 1`.
    stride: u32,
    width: u32,
    height: u32,
}

impl Texels {
    fn new(map: &EnvMap) -> Self {
        let (w, h) = (map.width(), map.height());
        let stride = w + 1;
        let mut data = vec![Vec4::ZERO; stride * h];
        data.par_chunks_mut(stride)
            .zip(map.pixels().par_chunks(w))
            .for_each(|(row, px)| {
                for (t, p) in row.iter_mut().zip(px.iter().chain(&px[..1])) {
                    *t = Vec4::new(p[0], p[1], p[2], 0.0);
                }
            });
        // The map's size is at most 8192 x 8192, so every index fits a u32.
        Texels {
            data,
            stride: stride as u32,
            width: w as u32,
            height: h as u32,
        }
    }

    fn bytes(&self) -> usize {
        std::mem::size_of_val(self.data.as_slice())
    }

    /// The texel at index `i` (as [`Texels::at`] or [`Texels::corners`] compute it), RGB.
    #[inline(always)]
    fn rgb(&self, i: u32) -> Vec3 {
        self.data[i as usize].truncate()
    }

    /// The index of the pixel containing `(u, v)`, `u` in `[0, 1)`: the same rule as the tabular
    /// samplers' density lookup.
    #[inline(always)]
    fn nearest(&self, u: f32, v: f32) -> u32 {
        let (w, h) = (self.width as i32, self.height as i32);
        let col = fast::trunc_i32(u * w as f32, 0, w - 1);
        let row = fast::trunc_i32(v.clamp(0.0, 1.0) * h as f32, 0, h - 1);
        row as u32 * self.stride + col as u32
    }

    /// Where bilinear interpolation at `(u, v)`, `u` in `[0, 1)`, reads: the indices of the
    /// left texel of the upper and of the lower row (the right one follows each), and the
    /// weights `fx`, `fy` of the right texels and the lower row. Wraps in `u`, clamps in `v`.
    #[inline(always)]
    fn corners(&self, u: f32, v: f32) -> (u32, u32, f32, f32) {
        let (w, h) = (self.width as i32, self.height as i32);
        let x = u * w as f32 - 0.5;
        let y = v.clamp(0.0, 1.0) * h as f32 - 0.5;
        let (x0, y0) = (x.floor(), y.floor());
        let (fx, fy) = (x - x0, y - y0);
        // x0 in [-1, w - 1], y0 in [-1, h - 1]. Column -1 is column w - 1 (its right neighbour,
        // column 0, is then texel 0 of the row); column w - 1's right neighbour is texel w, the
        // copy of column 0.
        let c0 = fast::trunc_i32(x0, -1, w - 1);
        let c0 = if c0 < 0 { c0 + w } else { c0.min(w - 1) };
        let r = fast::trunc_i32(y0, -1, h - 1);
        // max/min, not clamp: clamp's check of its bounds would keep the loop from vectorizing.
        let (r0, r1) = (r.max(0).min(h - 1), (r + 1).max(0).min(h - 1));
        let s = self.stride;
        (r0 as u32 * s + c0 as u32, r1 as u32 * s + c0 as u32, fx, fy)
    }

    /// Asks for the cache line of texel `i` ahead of its load (a hint: no effect on results).
    #[inline(always)]
    fn prefetch(&self, i: u32) {
        #[cfg(target_arch = "x86_64")]
        {
            use std::arch::x86_64::{_mm_prefetch, _MM_HINT_T0};
            let p = self.data.as_ptr().wrapping_add(i as usize).cast::<i8>();
            // SAFETY: a prefetch only hints the cache and never faults, whatever the address
            // (here one inside the texels); SSE, which it needs, is part of every x86-64 CPU.
            unsafe { _mm_prefetch::<_MM_HINT_T0>(p) };
        }
        #[cfg(not(target_arch = "x86_64"))]
        let _ = i;
    }

    /// The bilinear blend of the texels at `i0`, `i0 + 1` (upper row) and `i1`, `i1 + 1` (lower
    /// row) with the weights of [`Texels::corners`]: the operations of a per-channel float32
    /// blend in the same order, so the same bits, four channels at once.
    #[inline(always)]
    fn blend(&self, i0: u32, i1: u32, fx: f32, fy: f32) -> Vec3 {
        // One bounds check a row: the slice of two covers both texels.
        let (i0, i1) = (i0 as usize, i1 as usize);
        let (upper, lower) = (&self.data[i0..i0 + 2], &self.data[i1..i1 + 2]);
        let top = upper[0] * (1.0 - fx) + upper[1] * fx;
        let bottom = lower[0] * (1.0 - fx) + lower[1] * fx;
        (top * (1.0 - fy) + bottom * fy).truncate()
    }
}

impl ImageRadiance {
    /// A lookup in `map` (owned, or shared with a sampler built from the same map).
    pub fn new(map: impl Into<Arc<EnvMap>>, filter: Filter) -> Self {
        let map = map.into();
        let texels = Texels::new(&map);
        ImageRadiance {
            map,
            filter,
            texels,
        }
    }

    /// The map looked up.
    pub fn map(&self) -> &EnvMap {
        &self.map
    }

    /// The reconstruction between pixel centres.
    pub fn filter(&self) -> Filter {
        self.filter
    }

    /// Radiance at texture coordinates `uv` (`u` is wrapped, `v` clamped to `[0, 1]`); black for
    /// non-finite coordinates.
    pub fn eval_uv(&self, uv: Vec2) -> Vec3 {
        if !uv.is_finite() {
            return Vec3::ZERO;
        }
        let u = uv.x - uv.x.floor();
        let u = if u >= 1.0 { 0.0 } else { u };
        let t = &self.texels;
        match self.filter {
            Filter::Nearest => t.rgb(t.nearest(u, uv.y)),
            Filter::Bilinear => {
                let (i0, i1, fx, fy) = t.corners(u, uv.y);
                t.blend(i0, i1, fx, fy)
            }
        }
    }

    fn eval_chunk(&self, dirs: &[Vec3], out: &mut [Vec3]) {
        match self.filter {
            Filter::Nearest => lookup_batch::<false>(&self.texels, dirs, out),
            Filter::Bilinear => lookup_batch::<true>(&self.texels, dirs, out),
        }
    }
}

/// Directions per chunk of the batch kernel.
const N: usize = fast::UNIT_CHUNK;

/// Where the lookups of one chunk of directions read: texel indices and weights (see
/// [`Texels::corners`]; only `i0` for `nearest`), and whether each direction is usable.
struct Plan {
    i0: [u32; N],
    i1: [u32; N],
    fx: [f32; N],
    fy: [f32; N],
    ok: [bool; N],
}

impl Default for Plan {
    fn default() -> Self {
        Plan {
            i0: [0; N],
            i1: [0; N],
            fx: [0.0; N],
            fy: [0.0; N],
            ok: [false; N],
        }
    }
}

impl Plan {
    /// The plan of a chunk of at most `N` directions (arithmetic only: loops the compiler
    /// vectorizes). A chunk of unit directions (the usual case) takes the unit path whole, with
    /// the same results as the per-lane choice (see [`fast::locate_in`]).
    #[inline(always)]
    fn fill<const BILINEAR: bool>(&mut self, t: &Texels, dirs: &[Vec3]) {
        if fast::all_unit(dirs) {
            self.locate::<BILINEAR, true>(t, dirs);
        } else {
            self.locate::<BILINEAR, false>(t, dirs);
        }
    }

    /// Prefetches the texels that lookup `k` of the plan reads.
    #[inline(always)]
    fn prefetch<const BILINEAR: bool>(&self, t: &Texels, k: usize) {
        t.prefetch(self.i0[k]);
        if BILINEAR {
            t.prefetch(self.i0[k] + 1);
            t.prefetch(self.i1[k]);
            t.prefetch(self.i1[k] + 1);
        }
    }

    /// The indices and weights of a chunk of directions, every one of them unit length with
    /// `UNIT`.
    #[inline(always)]
    fn locate<const BILINEAR: bool, const UNIT: bool>(&mut self, t: &Texels, dirs: &[Vec3]) {
        for (k, d) in dirs.iter().enumerate() {
            let (u, v, _, usable) = fast::locate_in::<UNIT>(d.x, d.y, d.z);
            self.ok[k] = usable;
            if BILINEAR {
                (self.i0[k], self.i1[k], self.fx[k], self.fy[k]) = t.corners(u, v);
            } else {
                self.i0[k] = t.nearest(u, v);
            }
        }
    }

    /// The radiance of the planned chunk into `out` (as long as the chunk), prefetching the
    /// texels of the first `ahead_len` lookups of the plan `ahead` along the way (one lookup's
    /// for each, so that the prefetches go out at the pace of the loads).
    #[inline(always)]
    fn blend<const BILINEAR: bool>(
        &self,
        t: &Texels,
        out: &mut [Vec3],
        ahead: &Plan,
        ahead_len: usize,
    ) {
        for (k, o) in out.iter_mut().enumerate() {
            if k < ahead_len {
                ahead.prefetch::<BILINEAR>(t, k);
            }
            let rgb = if BILINEAR {
                t.blend(self.i0[k], self.i1[k], self.fx[k], self.fy[k])
            } else {
                t.rgb(self.i0[k])
            };
            *o = if self.ok[k] { rgb } else { Vec3::ZERO };
        }
    }
}

#[multiversion(targets(
    "x86_64+avx512f+avx512bw+avx512vl+avx512dq+avx2+fma+bmi1+bmi2+lzcnt+popcnt",
    "x86_64+avx2+fma+bmi1+bmi2+lzcnt+popcnt",
))]
fn lookup_batch<const BILINEAR: bool>(t: &Texels, dirs: &[Vec3], out: &mut [Vec3]) {
    // Software pipelined: chunk k is planned before chunk k - 1 is blended, and the blend of
    // chunk k - 1 prefetches the texels of chunk k, so that each load finds its cache line
    // arrived or on the way (a chunk of lookups later).
    let (chunks, rest) = dirs.as_chunks::<N>();
    let (out_chunks, out_rest) = out.as_chunks_mut::<N>();
    let (mut a, mut b) = (Plan::default(), Plan::default());
    let (mut plan, mut ready) = (&mut a, &mut b);
    for (k, d) in chunks.iter().enumerate() {
        plan.fill::<BILINEAR>(t, d);
        match k.checked_sub(1) {
            Some(k) => ready.blend::<BILINEAR>(t, &mut out_chunks[k], plan, N),
            None => (0..N).for_each(|j| plan.prefetch::<BILINEAR>(t, j)),
        }
        std::mem::swap(&mut plan, &mut ready);
    }
    plan.fill::<BILINEAR>(t, rest);
    match out_chunks.last_mut() {
        Some(last) => ready.blend::<BILINEAR>(t, last, plan, rest.len()),
        None => (0..rest.len()).for_each(|j| plan.prefetch::<BILINEAR>(t, j)),
    }
    plan.blend::<BILINEAR>(t, out_rest, ready, 0);
}

impl EnvRadiance for ImageRadiance {
    fn eval_into(&self, dirs: &[Vec3], out: &mut [Vec3]) -> Result<()> {
        check_batch("image radiance", dirs.len(), &[out.len()])?;
        if dirs.len() >= PAR_MIN {
            out.par_chunks_mut(1024)
                .zip(dirs.par_chunks(1024))
                .for_each(|(o, d)| self.eval_chunk(d, o));
        } else {
            self.eval_chunk(dirs, out);
        }
        Ok(())
    }

    /// The lookup's texels (float32 RGBA, one extra column) and the map they were made from
    /// (float32 RGB), which the lookup keeps for [`ImageRadiance::map`].
    fn memory_bytes(&self) -> Option<usize> {
        Some(self.texels.bytes() + std::mem::size_of_val(self.map.pixels()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::equirect::{dir_from_uv, pixel_centre_uv};

    fn map() -> EnvMap {
        EnvMap::from_fn(4, 3, |r, c| [(r * 4 + c) as f32, 1.0, 0.0]).unwrap()
    }

    fn close(a: Vec3, b: Vec3) -> bool {
        (a - b).abs().max_element() < 1e-4
    }

    #[test]
    fn unit_chunks_give_the_per_lane_radiance_bit_for_bit() {
        // Chunks of unit directions take the unit path whole; the radiance must be that of the
        // per-lane choice of `fast::locate_lanes`, for every mix and alignment of the batch.
        use crate::equirect::fast::{edge_directions, mixed_directions};
        let m = EnvMap::from_fn(37, 19, |r, c| [(r * 37 + c) as f32, 1.0, (c % 3) as f32]).unwrap();
        let dirs = mixed_directions(&edge_directions(37, 19));
        assert!(dirs.len() < PAR_MIN);
        for filter in [Filter::Nearest, Filter::Bilinear] {
            let l = ImageRadiance::new(m.clone(), filter);
            let want: Vec<Vec3> = dirs
                .iter()
                .map(|d| {
                    let mut p = Plan::default();
                    let mut o = [Vec3::NAN];
                    match filter {
                        Filter::Nearest => {
                            p.locate::<false, false>(&l.texels, &[*d]);
                            p.blend::<false>(&l.texels, &mut o, &p, 0);
                        }
                        Filter::Bilinear => {
                            p.locate::<true, false>(&l.texels, &[*d]);
                            p.blend::<true>(&l.texels, &mut o, &p, 0);
                        }
                    }
                    o[0]
                })
                .collect();
            for start in [0, 1, 7, 63, 64, 100] {
                let got = l.eval(&dirs[start..]).unwrap();
                for (i, g) in got.iter().enumerate() {
                    let w = want[start + i];
                    assert_eq!(
                        g.to_array().map(f32::to_bits),
                        w.to_array().map(f32::to_bits)
                    );
                }
            }
        }
    }

    /// The radiance of one direction computed from the map's float32 RGB pixels directly, per
    /// channel, with the wrap at the seam as an index rule: the lookup before the texel layout,
    /// which the layout must reproduce bit for bit.
    fn reference(m: &EnvMap, filter: Filter, d: Vec3) -> Vec3 {
        let (u, v, _, ok) = fast::locate_lanes(d.x, d.y, d.z);
        if !ok {
            return Vec3::ZERO;
        }
        let (w, h) = (m.width() as i32, m.height() as i32);
        let px = |r: i32, c: i32| Vec3::from_array(m.get(r as usize, c as usize));
        match filter {
            Filter::Nearest => px(
                fast::trunc_i32(v.clamp(0.0, 1.0) * h as f32, 0, h - 1),
                fast::trunc_i32(u * w as f32, 0, w - 1),
            ),
            Filter::Bilinear => {
                let x = u * w as f32 - 0.5;
                let y = v.clamp(0.0, 1.0) * h as f32 - 0.5;
                let (fx, fy) = (x - x.floor(), y - y.floor());
                let c0 = (x.floor() as i32).rem_euclid(w);
                let c1 = (c0 + 1) % w;
                let r = y.floor() as i32;
                let (r0, r1) = (r.clamp(0, h - 1), (r + 1).clamp(0, h - 1));
                let top = px(r0, c0) * (1.0 - fx) + px(r0, c1) * fx;
                let bottom = px(r1, c0) * (1.0 - fx) + px(r1, c1) * fx;
                top * (1.0 - fy) + bottom * fy
            }
        }
    }

    #[test]
    fn the_texel_layout_gives_the_rgb_lookup_bit_for_bit() {
        // Every size class of the layout (one column, one row, odd sizes), directions at pixel
        // edges, poles and the seam, uniform ones and unusable ones, in batches whose lengths
        // reach every branch of the pipeline (no full chunk, one, several, with and without a
        // remainder).
        use crate::equirect::fast::{edge_directions, mixed_directions};
        for (w, h) in [(1, 1), (1, 5), (6, 1), (2, 2), (37, 19), (64, 32)] {
            let m = EnvMap::from_fn(w, h, |r, c| {
                let k = (r * w + c) as f32;
                [k * 0.37 + 0.1, (k * 1.7).sin().abs() * 1e4, 1.0 / (k + 1.0)]
            })
            .unwrap();
            let mut dirs = mixed_directions(&edge_directions(w, h));
            dirs.extend(
                crate::stats::uniform_points(300, 7)
                    .iter()
                    .map(|p| dir_from_uv(*p)),
            );
            for filter in [Filter::Nearest, Filter::Bilinear] {
                let l = ImageRadiance::new(m.clone(), filter);
                let want: Vec<[u32; 3]> = dirs
                    .iter()
                    .map(|d| reference(&m, filter, *d).to_array().map(f32::to_bits))
                    .collect();
                for len in [0, 1, 5, 63, 64, 65, 128, 129, 200, dirs.len()] {
                    for start in [0, 3] {
                        let Some(batch) = dirs.get(start..start + len) else {
                            continue;
                        };
                        let got = l.eval(batch).unwrap();
                        for (i, g) in got.iter().enumerate() {
                            assert_eq!(
                                g.to_array().map(f32::to_bits),
                                want[start + i],
                                "{filter} {w}x{h}: direction {:?}",
                                batch[i]
                            );
                        }
                    }
                }
            }
        }
    }

    #[test]
    fn memory_counts_the_texels_and_the_map() {
        let m = EnvMap::from_fn(37, 19, |_, _| [1.0, 2.0, 3.0]).unwrap();
        let l = ImageRadiance::new(m, Filter::Bilinear);
        assert_eq!(l.memory_bytes(), Some(38 * 19 * 16 + 37 * 19 * 12));
    }

    #[test]
    fn nearest_returns_the_containing_pixel() {
        let m = map();
        let l = ImageRadiance::new(m.clone(), Filter::Nearest);
        for r in 0..3 {
            for c in 0..4 {
                let d = dir_from_uv(pixel_centre_uv(r, c, 4, 3));
                assert_eq!(l.eval(&[d]).unwrap()[0], Vec3::from_array(m.get(r, c)));
            }
        }
        // The seam (u = 0 and u = 1 are the same direction) and the poles.
        assert_eq!(l.eval_uv(Vec2::new(1.0, 0.5)).x, 4.0);
        assert_eq!(l.eval_uv(Vec2::new(0.0, 0.5)).x, 4.0);
        // At a pole every u is the same direction; the lookup stays in the first / last row.
        assert!(l.eval(&[Vec3::Y]).unwrap()[0].x < 4.0);
        assert!(l.eval(&[-Vec3::Y]).unwrap()[0].x >= 8.0);
        assert_eq!(l.eval_uv(Vec2::new(0.9, 0.0)).x, 3.0);
        assert_eq!(l.eval_uv(Vec2::new(0.1, 1.0)).x, 8.0);
        assert_eq!(
            l.eval(&[Vec3::ZERO, Vec3::NAN]).unwrap(),
            vec![Vec3::ZERO; 2]
        );
    }

    #[test]
    fn bilinear_interpolates_centres_wraps_in_u_and_clamps_in_v() {
        let m = map();
        let l = ImageRadiance::new(m.clone(), Filter::Bilinear);
        // Exactly at centres: the pixel value.
        for r in 0..3 {
            for c in 0..4 {
                let uv = pixel_centre_uv(r, c, 4, 3);
                assert!(close(l.eval_uv(uv), Vec3::from_array(m.get(r, c))));
            }
        }
        // Halfway between centres of columns 1 and 2 in row 1: mean of 5 and 6.
        assert!(close(
            l.eval_uv(Vec2::new(0.5, 0.5)),
            Vec3::new(5.5, 1.0, 0.0)
        ));
        // Across the seam: u = 0 lies between column 3 (value 7) and column 0 (value 4).
        assert!(close(
            l.eval_uv(Vec2::new(0.0, 0.5)),
            Vec3::new(5.5, 1.0, 0.0)
        ));
        assert!(close(
            l.eval_uv(Vec2::new(1.0, 0.5)),
            Vec3::new(5.5, 1.0, 0.0)
        ));
        let d = dir_from_uv(Vec2::new(1.0 - 1e-7, 0.5));
        assert!(close(l.eval(&[d]).unwrap()[0], Vec3::new(5.5, 1.0, 0.0)));
        // At the poles, clamped to the first / last row, still interpolating in u.
        assert!(close(
            l.eval_uv(Vec2::new(0.25, 0.0)),
            Vec3::new(0.5, 1.0, 0.0)
        ));
        assert!(close(
            l.eval_uv(Vec2::new(0.25, 1.0)),
            Vec3::new(8.5, 1.0, 0.0)
        ));
        assert!(close(
            l.eval_uv(Vec2::new(0.125, 0.1)),
            Vec3::new(0.0, 1.0, 0.0)
        ));
        let pole = l.eval(&[Vec3::Y, -Vec3::Y]).unwrap();
        assert!(pole.iter().all(|p| p.is_finite()));
        // Batches large enough to go parallel agree with single lookups.
        let dirs: Vec<Vec3> = (0..5000)
            .map(|i| dir_from_uv(Vec2::new(i as f32 / 5000.0, (i % 97) as f32 / 96.0)))
            .collect();
        let batch = l.eval(&dirs).unwrap();
        for (d, b) in dirs.iter().zip(&batch).step_by(37) {
            assert_eq!(l.eval(&[*d]).unwrap()[0], *b);
        }
    }
}
