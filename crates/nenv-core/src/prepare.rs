//! Preparing a map for training and for samplers: area resampling and rotation in phi.
//!
//! - [`resample_area`] changes the resolution with a box filter weighted by solid angle: each
//!   output pixel is the mean radiance over the part of the sphere it covers,
//!   `L'(i, j) = integral of L d(omega) / integral of d(omega)` over the output pixel, with `L`
//!   piecewise constant over the source pixels. It works for any pair of sizes (down, up, non-integer
//!   ratios, 1x1 to 8192x4096) and preserves the solid-angle-weighted energy `sum L * Omega` to
//!   rounding. Upsampling by an integer factor replicates pixels, so downsampling back returns the
//!   map. The filter is separable: overlaps in `u` are exact integer ratios, overlaps in `v` are the
//!   exact solid angles `cos(theta_0) - cos(theta_1)` of the overlapping bands.
//! - [`rotate_brightest_to_centre`] shifts columns by a whole number so that the brightest column
//!   (largest sum over rows of `Y * sin(theta)`, the sampling weight) lands in the column that
//!   contains `u = 1/2` (NEnv, section 3.1). The returned offset follows
//!   [`crate::equirect::to_model_u`]: `u_model = wrap(u_world + u_offset)`.

use rayon::prelude::*;
use std::f64::consts::PI;

use crate::equirect::pixel_of_uv;
use crate::map::{MAX_HEIGHT, MAX_WIDTH};
use crate::{EnvMap, NenvError, Result};
use glam::Vec2;

/// Filter taps of one output pixel along one axis: `(source index, normalized weight)`.
type Taps = Vec<Vec<(usize, f64)>>;

/// For each of `dst` output cells of `[0, 1]`, the overlapping source cells among `src`, with
/// the measure of each overlap given by `measure(a, b)` on the integer interval `[a, b]` in units
/// of `1 / (src * dst)`; weights are normalized to sum to one.
fn taps(src: usize, dst: usize, measure: impl Fn(u64, u64) -> f64 + Sync) -> Taps {
    let (s, d) = (src as u64, dst as u64);
    (0..d)
        .into_par_iter()
        .map(|j| {
            let (lo, hi) = (j * s, (j + 1) * s);
            let first = lo / d;
            let last = hi.div_ceil(d).min(s);
            let mut t: Vec<(usize, f64)> = (first..last)
                .filter_map(|c| {
                    let a = lo.max(c * d);
                    let b = hi.min((c + 1) * d);
                    (b > a).then(|| (c as usize, measure(a, b)))
                })
                .collect();
            let total: f64 = t.iter().map(|x| x.1).sum();
            if total > 0.0 {
                for x in &mut t {
                    x.1 /= total;
                }
            }
            t
        })
        .collect()
}

/// Taps in `u`: overlap lengths.
fn u_taps(src: usize, dst: usize) -> Taps {
    taps(src, dst, |a, b| (b - a) as f64)
}

/// Taps in `v`: solid angle of the overlapping band, `cos(theta_a) - cos(theta_b)`, written as a
/// product of sines so it keeps its digits for thin bands.
fn v_taps(src: usize, dst: usize) -> Taps {
    let unit = PI / (src as f64 * dst as f64);
    taps(src, dst, move |a, b| {
        2.0 * (0.5 * unit * (a + b) as f64).sin() * (0.5 * unit * (b - a) as f64).sin()
    })
}

/// Resamples `map` to `width x height` with a solid-angle-weighted box filter (see the module
/// docs). Fails if the requested size is outside 1x1..8192x8192.
pub fn resample_area(map: &EnvMap, width: usize, height: usize) -> Result<EnvMap> {
    if width == 0 || height == 0 || width > MAX_WIDTH || height > MAX_HEIGHT {
        return Err(NenvError::InvalidArgument(format!(
            "resample size {width}x{height} is outside 1x1..{MAX_WIDTH}x{MAX_HEIGHT}"
        )));
    }
    let (w0, h0) = (map.width(), map.height());
    if (w0, h0) == (width, height) {
        return Ok(map.clone());
    }
    let tu = u_taps(w0, width);
    let tv = v_taps(h0, height);
    let src = map.pixels();
    // Run the pass that shrinks the image more first, keeping the intermediate small.
    if width * h0 <= w0 * height {
        let mid = horizontal(src, w0, h0, &tu, width);
        let out = vertical(&mid, width, &tv);
        EnvMap::new(width, height, out)
    } else {
        let mid = vertical(src, w0, &tv);
        let out = horizontal(&mid, w0, height, &tu, width);
        EnvMap::new(width, height, out)
    }
}

/// Filters every row of a `w x h` image with `taps` to `w_out` columns.
fn horizontal(src: &[[f32; 3]], w: usize, h: usize, taps: &Taps, w_out: usize) -> Vec<[f32; 3]> {
    let mut out = vec![[0.0f32; 3]; w_out * h];
    out.par_chunks_mut(w_out)
        .zip(src.par_chunks(w))
        .for_each(|(o, row)| {
            for (px, t) in o.iter_mut().zip(taps) {
                let mut acc = [0.0f64; 3];
                for &(c, wt) in t {
                    for k in 0..3 {
                        acc[k] += wt * row[c][k] as f64;
                    }
                }
                *px = acc.map(|x| x as f32);
            }
        });
    debug_assert_eq!(out.len(), w_out * h);
    out
}

/// Filters every column of a `w`-wide image with `taps` (one entry per output row).
fn vertical(src: &[[f32; 3]], w: usize, taps: &Taps) -> Vec<[f32; 3]> {
    let mut out = vec![[0.0f32; 3]; w * taps.len()];
    out.par_chunks_mut(w).zip(taps).for_each(|(o, t)| {
        let mut acc = vec![[0.0f64; 3]; w];
        for &(r, wt) in t {
            let row = &src[r * w..(r + 1) * w];
            for (a, p) in acc.iter_mut().zip(row) {
                for k in 0..3 {
                    a[k] += wt * p[k] as f64;
                }
            }
        }
        for (px, a) in o.iter_mut().zip(&acc) {
            *px = a.map(|x| x as f32);
        }
    });
    out
}

/// Sum over rows of the sampling weight `Y * sin(theta)`, per column.
pub fn column_weights(map: &EnvMap) -> Vec<f64> {
    let w = map.width();
    let mut cols = vec![0.0f64; w];
    for (i, x) in map.sampling_weights().into_iter().enumerate() {
        cols[i % w] += x;
    }
    cols
}

/// The brightest column (first one on ties), or `None` when every column weighs zero.
pub fn brightest_column(map: &EnvMap) -> Option<usize> {
    let cols = column_weights(map);
    let mut best: Option<(usize, f64)> = None;
    for (c, &x) in cols.iter().enumerate() {
        if x > 0.0 && best.is_none_or(|(_, b)| x > b) {
            best = Some((c, x));
        }
    }
    best.map(|(c, _)| c)
}

/// The column that contains `u = 1/2` in a map `width` columns wide.
pub fn centre_column(width: usize) -> usize {
    pixel_of_uv(Vec2::new(0.5, 0.5), width, 1).1
}

/// Shifts the columns right by `shift` (wrapping): output column `(c + shift) % W` is input
/// column `c`.
pub fn shift_columns(map: &EnvMap, shift: usize) -> EnvMap {
    let w = map.width();
    let shift = shift % w;
    let mut out = map.clone();
    for (o, i) in out.pixels_mut().chunks_mut(w).zip(map.pixels().chunks(w)) {
        o[shift..].copy_from_slice(&i[..w - shift]);
        o[..shift].copy_from_slice(&i[w - shift..]);
    }
    out
}

/// Rotates the map in phi by a whole number of columns so its brightest column lands on the
/// column containing `u = 1/2`; returns the rotated map and `u_offset` (`u_model = wrap(u_world +
/// u_offset)`, the shift divided by the width, in `[0, 1)`). A map with no energy is returned
/// unrotated with offset 0.
pub fn rotate_brightest_to_centre(map: &EnvMap) -> (EnvMap, f32) {
    let w = map.width();
    let Some(best) = brightest_column(map) else {
        return (map.clone(), 0.0);
    };
    let shift = (centre_column(w) + w - best) % w;
    let offset = (shift as f64 / w as f64) as f32;
    (shift_columns(map, shift), offset)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::equirect::{
        dir_from_uv, pixel_centre_uv, pixel_solid_angle, to_model_u, to_world_u, uv_from_dir,
    };

    /// `sum over pixels of L * Omega`, per channel.
    fn energy(m: &EnvMap) -> [f64; 3] {
        let mut e = [0.0f64; 3];
        for r in 0..m.height() {
            let om = pixel_solid_angle(r, m.width(), m.height());
            for c in 0..m.width() {
                let p = m.get(r, c);
                for k in 0..3 {
                    e[k] += p[k] as f64 * om;
                }
            }
        }
        e
    }

    /// A deterministic, uneven test map.
    fn test_map(w: usize, h: usize) -> EnvMap {
        EnvMap::from_fn(w, h, |r, c| {
            let x = ((r * 31 + c * 17) % 23) as f32 + 0.5;
            [x, 1.0 + (c % 5) as f32, if r == 0 { 50.0 } else { 0.1 * x }]
        })
        .unwrap()
    }

    #[test]
    fn energy_is_preserved_for_many_sizes() {
        let sizes = [
            (1, 1),
            (2, 1),
            (3, 2),
            (7, 5),
            (16, 8),
            (37, 19),
            (64, 32),
            (100, 3),
            (1, 64),
            (8192, 2),
            (2, 4096),
        ];
        for &(w0, h0) in &sizes[..9] {
            let src = test_map(w0, h0);
            let e0 = energy(&src);
            for &(w, h) in &sizes {
                let out = resample_area(&src, w, h).unwrap();
                assert_eq!((out.width(), out.height()), (w, h));
                let e = energy(&out);
                for k in 0..3 {
                    let rel = (e[k] - e0[k]).abs() / e0[k];
                    assert!(rel < 1e-6, "{w0}x{h0} -> {w}x{h} channel {k}: {rel:e}");
                }
            }
        }
    }

    #[test]
    fn the_largest_size_works_both_ways() {
        // 4x2 divides 8192x4096, so going up and back down is the identity.
        let src = test_map(4, 2);
        let big = resample_area(&src, 8192, 4096).unwrap();
        assert_eq!((big.width(), big.height()), (8192, 4096));
        let back = resample_area(&big, 4, 2).unwrap();
        let (e0, e1, e2) = (energy(&src), energy(&big), energy(&back));
        for k in 0..3 {
            assert!((e1[k] - e0[k]).abs() / e0[k] < 1e-6);
            assert!((e2[k] - e0[k]).abs() / e0[k] < 1e-6);
        }
        for (a, b) in back.pixels().iter().zip(src.pixels()) {
            for k in 0..3 {
                assert!((a[k] - b[k]).abs() <= 1e-5 * b[k], "{a:?} {b:?}");
            }
        }
    }

    #[test]
    fn up_then_down_by_an_integer_factor_is_the_identity() {
        let src = test_map(13, 7);
        for k in [2, 3, 5] {
            let up = resample_area(&src, 13 * k, 7 * k).unwrap();
            // Upsampling replicates: every fine pixel equals its coarse parent.
            assert_eq!(up.get(7 * k - 1, 13 * k - 1), src.get(6, 12));
            assert_eq!(up.get(k, 2 * k + 1), src.get(1, 2));
            let back = resample_area(&up, 13, 7).unwrap();
            for (a, b) in back.pixels().iter().zip(src.pixels()) {
                for c in 0..3 {
                    assert!(
                        (a[c] - b[c]).abs() <= 1e-6 * b[c].abs().max(1.0),
                        "{a:?} {b:?}"
                    );
                }
            }
        }
    }

    #[test]
    fn constant_maps_stay_constant_and_poles_weigh_less() {
        let m = EnvMap::constant(9, 6, [2.0, 3.0, 4.0]).unwrap();
        for (w, h) in [(4, 3), (1, 1), (20, 11)] {
            for p in resample_area(&m, w, h).unwrap().pixels() {
                for k in 0..3 {
                    assert!((p[k] - [2.0, 3.0, 4.0][k]).abs() < 1e-5);
                }
            }
        }
        // A 1x2 map down to 1x1: the mean weights both hemispheres equally (same solid angle);
        // a 1x3 map down to 1x1: the pole rows weigh (1 - cos 60 deg) = 0.5 each, the equator 1.
        let m = EnvMap::new(1, 3, vec![[1.0; 3], [4.0; 3], [1.0; 3]]).unwrap();
        let one = resample_area(&m, 1, 1).unwrap().get(0, 0)[0];
        assert!((one - 2.5).abs() < 1e-6, "{one}");
        assert!(resample_area(&m, 0, 1).is_err());
        assert!(resample_area(&m, 8193, 1).is_err());
    }

    #[test]
    fn brightest_column_moves_to_the_centre() {
        for w in [1usize, 2, 3, 4, 7, 16, 33] {
            for bright in [0, w / 3, w - 1] {
                let m = EnvMap::from_fn(w, 5, |r, c| {
                    if c == bright && r == 2 {
                        [10.0, 10.0, 10.0]
                    } else {
                        [0.1, 0.2, 0.3]
                    }
                })
                .unwrap();
                let (rot, off) = rotate_brightest_to_centre(&m);
                assert!((0.0..1.0).contains(&off));
                let c = brightest_column(&rot).unwrap();
                let (u0, u1) = (c as f64 / w as f64, (c + 1) as f64 / w as f64);
                assert!(u0 <= 0.5 && 0.5 <= u1, "w {w}: column {c} misses u = 1/2");
                assert_eq!(c, centre_column(w));
                // Every world pixel's direction finds the same radiance in the rotated frame,
                // and back.
                for r in 0..5 {
                    for col in 0..w {
                        let d = dir_from_uv(pixel_centre_uv(r, col, w, 5));
                        let uv = uv_from_dir(d);
                        let um = to_model_u(uv.x, off);
                        let (rr, cm) = pixel_of_uv(Vec2::new(um, uv.y), w, 5);
                        assert_eq!(rot.get(rr, cm), m.get(r, col), "w {w} col {col}");
                        let mc = pixel_centre_uv(r, cm, w, 5);
                        let uw = to_world_u(mc.x, off);
                        assert_eq!(pixel_of_uv(Vec2::new(uw, mc.y), w, 5), (r, col));
                    }
                }
            }
        }
    }

    #[test]
    fn black_maps_are_not_rotated() {
        let m = EnvMap::constant(8, 4, [0.0; 3]).unwrap();
        let (rot, off) = rotate_brightest_to_centre(&m);
        assert_eq!((rot, off), (m.clone(), 0.0));
        assert_eq!(brightest_column(&m), None);
        // Shifting is a permutation: W shifts of one return the map.
        let t = test_map(5, 3);
        let mut s = t.clone();
        for _ in 0..5 {
            s = shift_columns(&s, 1);
        }
        assert_eq!(s, t);
    }
}
