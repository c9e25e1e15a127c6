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
//! A zero-length or non-finite direction has no radiance (black).

use glam::{Vec2, Vec3};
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
}

/// Batches at least this long are evaluated in parallel.
const PAR_MIN: usize = 4096;

impl ImageRadiance {
    /// A lookup in `map` (owned, or shared with a sampler built from the same map).
    pub fn new(map: impl Into<Arc<EnvMap>>, filter: Filter) -> Self {
        ImageRadiance {
            map: map.into(),
            filter,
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
        match self.filter {
            Filter::Nearest => self.nearest(u, uv.y),
            Filter::Bilinear => self.bilinear(u, uv.y),
        }
    }

    /// The pixel at `(r, c)` (both in range).
    #[inline(always)]
    fn texel(&self, r: u32, c: u32) -> Vec3 {
        let px = self.map.pixels();
        let i = (r * self.map.width() as u32 + c) as usize;
        debug_assert!(i < px.len());
        // SAFETY: callers pass r < height and c < width, so i < width * height = px.len().
        Vec3::from_array(unsafe { *px.get_unchecked(i) })
    }

    /// The pixel containing `(u, v)`, `u` in `[0, 1)`: the same rule as the tabular samplers'
    /// density lookup.
    #[inline(always)]
    fn nearest(&self, u: f32, v: f32) -> Vec3 {
        let (w, h) = (self.map.width() as i32, self.map.height() as i32);
        let col = fast::trunc_i32(u * w as f32, 0, w - 1);
        let row = fast::trunc_i32(v.clamp(0.0, 1.0) * h as f32, 0, h - 1);
        self.texel(row as u32, col as u32)
    }

    /// Bilinear interpolation between pixel centres at `(u, v)`, `u` in `[0, 1)`: wraps in `u`,
    /// clamps in `v`.
    #[inline(always)]
    fn bilinear(&self, u: f32, v: f32) -> Vec3 {
        let (w, h) = (self.map.width() as i32, self.map.height() as i32);
        let x = u * w as f32 - 0.5;
        let y = v.clamp(0.0, 1.0) * h as f32 - 0.5;
        let (x0, y0) = (x.floor(), y.floor());
        let (fx, fy) = (x - x0, y - y0);
        // x0 in [-1, w - 1], y0 in [-1, h - 1].
        let c0 = fast::trunc_i32(x0, -1, w - 1);
        let c0 = if c0 < 0 { c0 + w } else { c0.min(w - 1) };
        let c1 = if c0 + 1 >= w { 0 } else { c0 + 1 };
        let r = fast::trunc_i32(y0, -1, h - 1);
        // max/min, not clamp: clamp's check of its bounds would keep the loop from vectorizing.
        let (r0, r1) = (r.max(0).min(h - 1), (r + 1).max(0).min(h - 1));
        let (c0, c1, r0, r1) = (c0 as u32, c1 as u32, r0 as u32, r1 as u32);
        let top = self.texel(r0, c0) * (1.0 - fx) + self.texel(r0, c1) * fx;
        let bottom = self.texel(r1, c0) * (1.0 - fx) + self.texel(r1, c1) * fx;
        top * (1.0 - fy) + bottom * fy
    }

    /// Radiance of a chunk of directions, every one of them unit length with `UNIT`.
    #[inline(always)]
    fn lookup_lanes<const BILINEAR: bool, const UNIT: bool>(
        &self,
        dirs: &[Vec3],
        out: &mut [Vec3],
    ) {
        // Two passes over the chunk: the coordinates (arithmetic only), then the texel loads,
        // which then have little between them, so that more of their cache misses overlap.
        const N: usize = fast::UNIT_CHUNK;
        let mut u = [0.0f32; N];
        let mut v = [0.0f32; N];
        let mut ok = [false; N];
        for (dirs, out) in dirs.chunks(N).zip(out.chunks_mut(N)) {
            for (i, d) in dirs.iter().enumerate() {
                (u[i], v[i], _, ok[i]) = fast::locate_in::<UNIT>(d.x, d.y, d.z);
            }
            for (i, o) in out.iter_mut().enumerate() {
                let rgb = if BILINEAR {
                    self.bilinear(u[i], v[i])
                } else {
                    self.nearest(u[i], v[i])
                };
                *o = if ok[i] { rgb } else { Vec3::ZERO };
            }
        }
    }

    fn eval_chunk(&self, dirs: &[Vec3], out: &mut [Vec3]) {
        match self.filter {
            Filter::Nearest => lookup_batch::<false>(self, dirs, out),
            Filter::Bilinear => lookup_batch::<true>(self, dirs, out),
        }
    }
}

#[multiversion(targets(
    "x86_64+avx512f+avx512bw+avx512vl+avx512dq+avx2+fma+bmi1+bmi2+lzcnt+popcnt",
    "x86_64+avx2+fma+bmi1+bmi2+lzcnt+popcnt",
))]
fn lookup_batch<const BILINEAR: bool>(l: &ImageRadiance, dirs: &[Vec3], out: &mut [Vec3]) {
    // Chunks of unit directions (the usual case) take the unit path whole, with the same results
    // as the per-lane choice (see `fast::locate_in`).
    let (chunks, rest) = dirs.as_chunks::<{ fast::UNIT_CHUNK }>();
    let (out_chunks, out_rest) = out.as_chunks_mut::<{ fast::UNIT_CHUNK }>();
    for (d, o) in chunks.iter().zip(out_chunks.iter_mut()) {
        if fast::all_unit(d) {
            l.lookup_lanes::<BILINEAR, true>(d, o);
        } else {
            l.lookup_lanes::<BILINEAR, false>(d, o);
        }
    }
    if fast::all_unit(rest) {
        l.lookup_lanes::<BILINEAR, true>(rest, out_rest);
    } else {
        l.lookup_lanes::<BILINEAR, false>(rest, out_rest);
    }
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

    /// The map's pixels (float32 RGB).
    fn memory_bytes(&self) -> Option<usize> {
        Some(std::mem::size_of_val(self.map.pixels()))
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
                    let mut o = [Vec3::NAN];
                    match filter {
                        Filter::Nearest => l.lookup_lanes::<false, false>(&[*d], &mut o),
                        Filter::Bilinear => l.lookup_lanes::<true, false>(&[*d], &mut o),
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
