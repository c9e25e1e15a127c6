//! Fast f32 trigonometry of the parameterization, written so that the compiler vectorizes it.
//!
//! Every function here is a fixed sequence of correctly rounded IEEE operations (`+ - * /`,
//! `sqrt`, fused multiply-add through `mul_add`, `floor`, comparisons and selects; no table, no
//! branch that depends on the data, no approximate reciprocal), so a scalar call and the same
//! function inlined into a loop over a batch (baseline x86-64, AVX2 or AVX-512) give the same bits.
//! (`mul_add` is one instruction with FMA, a correctly rounded library call without it: the same
//! result, much slower; every x86-64 CPU since 2013 has FMA.) That is what lets the tabular samplers promise that `sample` returns exactly
//! `pdf(direction)` while the two run through different code.
//!
//! Accuracy (the tests measure it against f64 over the whole domain):
//! - [`sincospi`]: `sin(pi x)`, `cos(pi x)` with an absolute error below 2.5e-7 (polynomials of
//!   degree 7 and 8 on `|r| <= 1/4` after an exact reduction by half turns);
//! - [`atan2_turns`]: `atan2(y, x) / (2 pi)` with an absolute error below 4e-8 turns (2.5e-7
//!   radians; an odd polynomial of degree 11 after reduction to `|t| <= tan(pi/8)`);
//! - [`locate`]: `u` and `v` within 1e-7 of the f64 [`super::uv_from_dir`].
//!
//! `theta` comes from `atan2(sqrt(x^2 + z^2), y)`, never from `acos(y)`, which loses half its
//! digits at the poles.

/// `(sin(pi x), cos(pi x))` for finite `x`.
#[inline(always)]
pub fn sincospi(x: f32) -> (f32, f32) {
    // x = r + k / 2 with |r| <= 1/4; the subtraction is exact (Sterbenz).
    let k = (2.0 * x + 0.5).floor();
    let r = x - 0.5 * k;
    let q = trunc_i32(k, i32::MIN, i32::MAX) & 3;
    let r2 = r * r;
    let s = r * r2.mul_add(
        r2.mul_add(r2.mul_add(-0.589_007_9, 2.549_760_6), -5.167_707_4),
        std::f32::consts::PI,
    );
    let c = r2.mul_add(
        r2.mul_add(
            r2.mul_add(r2.mul_add(0.231_330_38, -1.335_044_6), 4.058_707),
            -4.934_802,
        ),
        1.0,
    );
    // sin(pi (r + q/2)) and cos(pi (r + q/2)) for the quarter turn q.
    let swap = q & 1 != 0;
    let (sn, cs) = if swap { (c, s) } else { (s, c) };
    let sn = if q & 2 != 0 { -sn } else { sn };
    let cs = if (q + 1) & 2 != 0 { -cs } else { cs };
    (sn, cs)
}

/// `x` rounded towards zero after clamping it to `[lo, hi]` (NaN gives `lo`): `(x as i32).max(lo).min(hi)`
/// for `|lo|, |hi| <= 2^24`, in a form the compiler vectorizes. (`as i32` saturates at the ends of
/// the `i32` range, which LLVM compiles to a scalar conversion and two branches per lane.)
#[inline(always)]
pub fn trunc_i32(x: f32, lo: i32, hi: i32) -> i32 {
    // The largest f32 below 2^31 and -2^31 itself: every value in between converts exactly.
    let (lo, hi) = (
        (lo as f32).max(-2_147_483_648.0),
        (hi as f32).min(2_147_483_520.0),
    );
    let c = x.max(lo).min(hi);
    // SAFETY: `c` is finite and within the range of i32 (f32::max / min return the other operand
    // for NaN, and lo, hi are finite and in range).
    unsafe { c.to_int_unchecked() }
}

/// [`trunc_i32`] for `f64`: `(x as i32).max(lo).min(hi)`, vectorized.
#[inline(always)]
pub fn trunc_i32_f64(x: f64, lo: i32, hi: i32) -> i32 {
    let c = x.max(lo as f64).min(hi as f64);
    // SAFETY: `c` is finite and within [lo, hi], a range of i32 (max / min skip NaN).
    unsafe { c.to_int_unchecked() }
}

/// `atan2(y, x) / (2 pi)`, in `[-1/2, 1/2]`, for finite `x` and `y`; 0 when both are 0.
#[inline(always)]
pub fn atan2_turns(y: f32, x: f32) -> f32 {
    const TAN_PI_8: f32 = 0.414_213_57;
    let (ax, ay) = (x.abs(), y.abs());
    let (mx, mn) = (ax.max(ay), ax.min(ay));
    // a = mn / mx in [0, 1]; above tan(pi/8), atan(a) = pi/4 + atan((a - 1) / (a + 1)), and
    // (a - 1) / (a + 1) = (mn - mx) / (mn + mx): one division either way.
    let big = mn > TAN_PI_8 * mx;
    let (num, den) = if big { (mn - mx, mn + mx) } else { (mn, mx) };
    let t = if den > 0.0 { num / den } else { 0.0 };
    let s = t * t;
    let q = s.mul_add(-0.060_341_448, 0.105_731_64);
    let q = s.mul_add(q, -0.142_400_28);
    let q = s.mul_add(q, 0.199_982_12);
    let q = s.mul_add(q, -0.333_333_08);
    let p = t * s.mul_add(q, 1.0);
    // In turns from here on.
    let p = p * (1.0 / std::f32::consts::TAU);
    let r = if big { 0.125 + p } else { p };
    let r = if ay > ax { 0.25 - r } else { r };
    let r = if x < 0.0 { 0.5 - r } else { r };
    r.copysign(y)
}

/// The unit direction of `(u, v)` (`u` in `[0, 1]`, `v` clamped to `[0, 1]`), as `(x, y, z)`.
#[inline(always)]
pub fn dir_from_uv(u: f32, v: f32) -> (f32, f32, f32) {
    let (sp, cp) = sincospi(2.0 * u);
    let (st, ct) = sincospi(v.clamp(0.0, 1.0));
    (sp * st, ct, -cp * st)
}

/// Where a direction points: `(u, v, sin(theta))`, `u` in `[0, 1)`, `v` in `[0, 1]`, or `None` for
/// a zero or non-finite direction. The direction need not be normalized: it is scaled by its
/// largest component first, so neither tiny nor huge directions underflow or overflow.
#[inline(always)]
pub fn locate(x: f32, y: f32, z: f32) -> Option<(f32, f32, f32)> {
    let (u, v, sin, ok) = locate_lanes(x, y, z);
    ok.then_some((u, v, sin))
}

/// [`locate`] without the `Option`, for loops over a batch: `(u, v, sin(theta), usable)`, where
/// an unusable direction gives `(0, 0, 0, false)`. A unit direction ([`is_unit`]) gives exactly
/// [`locate_unit`]'s values, any other the general computation: the result depends on the
/// direction alone, so a batch may take [`locate_unit`] whole when all of it is unit length.
#[inline(always)]
pub fn locate_lanes(x: f32, y: f32, z: f32) -> (f32, f32, f32, bool) {
    let (uu, uv, us) = locate_unit(x, y, z);
    let (gu, gv, gs, ok) = locate_general(x, y, z);
    if is_unit(x, y, z) {
        (uu, uv, us, true)
    } else {
        (gu, gv, gs, ok)
    }
}

/// [`locate_lanes`] inside a batch kernel that has checked the whole chunk: with `UNIT` (every
/// direction of the chunk [`is_unit`], see [`all_unit`]) it is [`locate_unit`] alone, which is
/// what `locate_lanes` returns for such a direction, bit for bit; without, `locate_lanes`. So a
/// kernel may take the unit path for a chunk without changing any result, and skips the general
/// path (scaling, a division and a second square root per lane) that a per-lane choice computes
/// and throws away.
#[inline(always)]
pub fn locate_in<const UNIT: bool>(x: f32, y: f32, z: f32) -> (f32, f32, f32, bool) {
    if UNIT {
        let (u, v, s) = locate_unit(x, y, z);
        (u, v, s, true)
    } else {
        locate_lanes(x, y, z)
    }
}

/// [`sin_theta_lanes`] inside a checked chunk, as [`locate_in`]: [`sin_theta_unit`] with `UNIT`.
#[inline(always)]
pub fn sin_theta_in<const UNIT: bool>(x: f32, y: f32, z: f32) -> f32 {
    if UNIT {
        sin_theta_unit(x, y, z)
    } else {
        sin_theta_lanes(x, y, z)
    }
}

/// Directions per chunk for which the batch kernels check [`all_unit`] once and then take
/// [`locate_in`]`::<true>` or `::<false>` for the whole chunk.
pub const UNIT_CHUNK: usize = 64;

/// `|x^2 + y^2 + z^2 - 1| < UNIT_LEN2_TOL`: the direction takes the unit path of [`locate_lanes`]
/// and [`sin_theta_lanes`]. False for NaN, infinite and zero directions.
#[inline(always)]
pub fn is_unit(x: f32, y: f32, z: f32) -> bool {
    (len2(x, y, z) - 1.0).abs() < UNIT_LEN2_TOL
}

/// Whether every direction of a batch [`is_unit`] (a loop the compiler vectorizes, no early exit).
#[inline(always)]
pub fn all_unit(dirs: &[glam::Vec3]) -> bool {
    dirs.iter()
        .fold(true, |all, d| all & is_unit(d.x, d.y, d.z))
}

/// How far from 1 the squared length of a direction may be for the unit path: a direction
/// normalized in f32 is within about 1e-6, one of [`dir_from_uv`] too.
pub const UNIT_LEN2_TOL: f32 = 1e-4;

/// [`locate_lanes`] of a direction that [`is_unit`], without checking it: no scaling, and
/// `sin(theta) = sqrt(x^2 + z^2) (3 - len^2) / 2`, the first two terms of `r / len` around
/// `len = 1` (relative error below `3/8 (len^2 - 1)^2 < 4e-9`, plus rounding), instead of a
/// division and a second square root. The angles need no scaling: the components of a unit
/// direction cannot overflow, and where they underflow (within 1e-19 of a pole) the pixel and
/// the clamped `sin(theta)` stay the same.
#[inline(always)]
pub fn locate_unit(x: f32, y: f32, z: f32) -> (f32, f32, f32) {
    let r2 = x.mul_add(x, z * z);
    let r = r2.sqrt();
    let u = wrap_turns(atan2_turns(x, -z));
    let v = (2.0 * atan2_turns(r, y)).clamp(0.0, 1.0);
    (u, v, r * unit_correction(y, r2))
}

/// `(3 - len^2) / 2` from `y` and `x^2 + z^2` (the correction of [`locate_unit`]).
#[inline(always)]
fn unit_correction(y: f32, r2: f32) -> f32 {
    (-0.5f32).mul_add(y.mul_add(y, r2), 1.5)
}

/// `x^2 + y^2 + z^2`, the same operations as [`locate_unit`] uses.
#[inline(always)]
fn len2(x: f32, y: f32, z: f32) -> f32 {
    y.mul_add(y, x.mul_add(x, z * z))
}

/// A turn in `[-1/2, 1/2]` moved into `[0, 1)`.
#[inline(always)]
fn wrap_turns(u: f32) -> f32 {
    let u = if u < 0.0 { u + 1.0 } else { u };
    if u >= 1.0 {
        0.0
    } else {
        u
    }
}

/// The general path of [`locate_lanes`]: any finite non-zero direction, scaled first.
#[inline(always)]
fn locate_general(x: f32, y: f32, z: f32) -> (f32, f32, f32, bool) {
    let (x, y, z, ok) = scaled(x, y, z);
    let r2 = x * x + z * z;
    let r = r2.sqrt();
    let u = wrap_turns(atan2_turns(x, -z));
    let v = (2.0 * atan2_turns(r, y)).clamp(0.0, 1.0);
    let sin = sin_of_scaled(x, y, z);
    if ok {
        (u, v, sin, true)
    } else {
        (0.0, 0.0, 0.0, false)
    }
}

/// `sin(theta)` of a direction, the very value [`locate`] gives (0 for an unusable direction),
/// without the trigonometry.
#[inline(always)]
pub fn sin_theta_lanes(x: f32, y: f32, z: f32) -> f32 {
    let us = sin_theta_unit(x, y, z);
    let (sx, sy, sz, ok) = scaled(x, y, z);
    let gs = if ok { sin_of_scaled(sx, sy, sz) } else { 0.0 };
    if is_unit(x, y, z) {
        us
    } else {
        gs
    }
}

/// [`sin_theta_lanes`] of a direction that [`is_unit`] (the `sin(theta)` of [`locate_unit`]).
#[inline(always)]
pub fn sin_theta_unit(x: f32, y: f32, z: f32) -> f32 {
    let r2 = x.mul_add(x, z * z);
    r2.sqrt() * unit_correction(y, r2)
}

/// The direction scaled by the power of two `2^-e` nearest below `1 / max(|x|, |y|, |z|)` (exact,
/// no division: the largest component lands in `[1/2, 2)`, so squares neither underflow nor
/// overflow), and whether it is usable (finite, not zero).
#[inline(always)]
fn scaled(x: f32, y: f32, z: f32) -> (f32, f32, f32, bool) {
    let finite = x.is_finite() && y.is_finite() && z.is_finite();
    let m = x.abs().max(y.abs()).max(z.abs());
    let ok = finite && m > 0.0;
    let e = ((m.to_bits() >> 23) & 0xff) as i32;
    let inv = f32::from_bits(((254 - e).clamp(1, 254) as u32) << 23);
    (x * inv, y * inv, z * inv, ok)
}

#[inline(always)]
fn sin_of_scaled(x: f32, y: f32, z: f32) -> f32 {
    let r2 = x * x + z * z;
    (r2 / (r2 + y * y)).sqrt()
}

/// Unit directions at and next to the pixel edges of a `w x h` map (offsets 0, 1e-7 and 1e-6 in
/// uv on both sides), at the poles and across the seam, through both conversions (the f32 one of
/// this module and the DESIGN formula in f64, as `super::dir_from_uv` computes it), for the tests
/// of the unit path.
#[cfg(test)]
pub(crate) fn edge_directions(w: usize, h: usize) -> Vec<glam::Vec3> {
    let offsets = [0.0f32, 1e-7, -1e-7, 1e-6, -1e-6];
    let mut us: Vec<f32> = (0..=w).map(|c| c as f32 / w as f32).collect();
    let mut vs: Vec<f32> = (0..=h).map(|r| r as f32 / h as f32).collect();
    us.extend([0.5 / w as f32, 1.0 - 1e-7, 1.0]);
    vs.extend([1e-7, 1e-5, 1.0 - 1e-7, 0.5]);
    let mut dirs = Vec::new();
    for (i, &u0) in us.iter().enumerate() {
        for (j, &v0) in vs.iter().enumerate() {
            let o = offsets[(i + 2 * j) % offsets.len()];
            let (u, v) = ((u0 + o).clamp(0.0, 1.0), (v0 - o).clamp(0.0, 1.0));
            let (x, y, z) = dir_from_uv(u, v);
            dirs.push(glam::Vec3::new(x, y, z));
            // f64, as the reference conversion (this file does not use the parent's items: the
            // parent uses this file's).
            let (phi, theta) = (
                std::f64::consts::TAU * u as f64,
                std::f64::consts::PI * v as f64,
            );
            let (sp, cp) = phi.sin_cos();
            let (st, ct) = theta.sin_cos();
            dirs.push(glam::Vec3::new(
                (sp * st) as f32,
                ct as f32,
                (-cp * st) as f32,
            ));
        }
    }
    dirs.extend([glam::Vec3::Y, -glam::Vec3::Y, glam::Vec3::Z, -glam::Vec3::Z]);
    dirs
}

/// `dirs` with runs of unit directions and runs that mix in directions the unit path does not
/// take (scaled up and down, just outside the tolerance, zero, NaN, infinite), so that a batch
/// kernel sees whole unit chunks, mixed chunks and a short remainder.
#[cfg(test)]
pub(crate) fn mixed_directions(dirs: &[glam::Vec3]) -> Vec<glam::Vec3> {
    use glam::Vec3;
    let odd = [
        2.0,
        1e-20,
        3e19,
        1.0 + 1e-4,
        1.0 - 1e-4,
        0.0,
        f32::NAN,
        f32::INFINITY,
    ];
    dirs.iter()
        .enumerate()
        .map(|(i, &d)| {
            // Chunks 0, 2, 4, ... of UNIT_CHUNK stay unit; the others get an odd direction
            // every 13th lane.
            if (i / UNIT_CHUNK) % 2 == 1 && i % 13 == 0 {
                let k = odd[(i / 13) % odd.len()];
                if k == 0.0 {
                    Vec3::ZERO
                } else {
                    d * k
                }
            } else {
                d
            }
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f64::consts::PI;

    #[test]
    fn unit_and_general_paths_agree_near_edges_poles_and_the_seam() {
        // A unit direction takes `locate_unit` (no scaling, sin(theta) by a correction instead of
        // a division); the general path must find the same place: u bit for bit (atan2 of the
        // same ratios), v within an ulp or two, sin(theta) to 1e-6 relative, the same pixel
        // except within 1e-6 of an edge, where either side is a valid answer (`sample` and
        // `pdf` both choose by the direction alone).
        for (w, h) in [(1024usize, 512usize), (37, 19), (1, 1)] {
            let mut differ = 0;
            let dirs = edge_directions(w, h);
            for d in &dirs {
                assert!(is_unit(d.x, d.y, d.z), "{d} is unit length");
                let (uu, uv, us) = locate_unit(d.x, d.y, d.z);
                let (gu, gv, gs, ok) = locate_general(d.x, d.y, d.z);
                assert!(ok);
                assert_eq!(uu.to_bits(), gu.to_bits(), "u of {d}");
                assert!((uv - gv).abs() <= 2.0 * f32::EPSILON, "v of {d}: {uv} {gv}");
                assert!(
                    (us - gs).abs() <= 1e-6 * gs.max(1e-30),
                    "sin of {d}: {us} {gs}"
                );
                assert_eq!(us, sin_theta_unit(d.x, d.y, d.z));
                assert_eq!((uu, uv, us, true), locate_lanes(d.x, d.y, d.z));
                assert_eq!(us, sin_theta_lanes(d.x, d.y, d.z));
                let pixel = |u: f32, v: f32| {
                    let c = trunc_i32(u * w as f32, 0, w as i32 - 1);
                    let r = trunc_i32(v * h as f32, 0, h as i32 - 1);
                    (r, c)
                };
                if pixel(uu, uv) != pixel(gu, gv) {
                    differ += 1;
                    let fv = gv as f64 * h as f64;
                    let edge = (fv - fv.round()).abs() / h as f64;
                    assert!(edge < 1e-6, "{d}: pixels differ {edge} from an edge");
                }
            }
            assert!(
                differ * 100 < dirs.len(),
                "{w}x{h}: {differ} of {}",
                dirs.len()
            );
        }
        // What the unit path takes and what it leaves to the general one.
        assert!(is_unit(1.0 + 0.4e-4, 0.0, 0.0));
        for (x, y, z) in [
            (1.0 + 0.6e-4, 0.0, 0.0),
            (0.0, 0.99, 0.0),
            (0.0, 0.0, 0.0),
            (f32::NAN, 0.0, 1.0),
            (f32::INFINITY, 0.0, 0.0),
            (1e-20, 0.0, 0.0),
        ] {
            assert!(!is_unit(x, y, z), "({x}, {y}, {z})");
        }
        let dirs = edge_directions(8, 4);
        assert!(all_unit(&dirs) && all_unit(&[]));
        let mixed = mixed_directions(&dirs);
        assert!(!all_unit(&mixed));
        assert!(all_unit(&mixed[..UNIT_CHUNK]));
    }

    #[test]
    fn directions_of_uv_are_always_unit() {
        // `sample` computes sin(theta) of its directions on the unit path (with a fallback it
        // should never need): dir_from_uv is unit length far inside the tolerance.
        let mut worst = 0.0f32;
        for i in 0..=2000 {
            for j in 0..=1000 {
                let (x, y, z) = dir_from_uv(i as f32 / 2000.0, j as f32 / 1000.0);
                worst = worst.max((len2(x, y, z) - 1.0).abs());
            }
        }
        assert!(worst < UNIT_LEN2_TOL / 10.0, "|len^2 - 1| up to {worst}");
    }

    #[test]
    fn sincospi_is_within_its_bound() {
        let mut worst = 0.0f64;
        for i in 0..=2_000_000 {
            let x = i as f32 * 1e-6;
            let (s, c) = sincospi(x);
            let xf = PI * x as f64;
            worst = worst
                .max((s as f64 - xf.sin()).abs())
                .max((c as f64 - xf.cos()).abs());
        }
        assert!(worst < 2.5e-7, "sincospi error {worst}");
        // Exact where the answer is.
        assert_eq!(sincospi(0.0), (0.0, 1.0));
        assert_eq!(sincospi(0.5), (1.0, 0.0));
        assert_eq!(sincospi(1.0).1, -1.0);
        assert_eq!(sincospi(1.0).0.abs(), 0.0);
    }

    #[test]
    fn atan2_is_within_its_bound() {
        let mut worst = 0.0f64;
        let n = 400_000;
        for i in 0..n {
            let a = 2.0 * PI * (i as f64 + 0.5) / n as f64;
            for r in [1.0f64, 1e-20, 3e7] {
                let (y, x) = ((a.sin() * r) as f32, (a.cos() * r) as f32);
                let want = (y as f64).atan2(x as f64) / (2.0 * PI);
                worst = worst.max((atan2_turns(y, x) as f64 - want).abs());
            }
        }
        assert!(worst < 4e-8, "atan2 error {worst} turns");
        assert_eq!(atan2_turns(0.0, 0.0), 0.0);
        assert_eq!(atan2_turns(0.0, 1.0), 0.0);
        assert_eq!(atan2_turns(1.0, 0.0), 0.25);
        assert_eq!(atan2_turns(-1.0, 0.0), -0.25);
        assert_eq!(atan2_turns(0.0, -1.0), 0.5);
    }
}
