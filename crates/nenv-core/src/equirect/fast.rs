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
    let q = (k as i32) & 3;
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
/// an unusable direction gives `(0, 0, 0, false)`.
#[inline(always)]
pub fn locate_lanes(x: f32, y: f32, z: f32) -> (f32, f32, f32, bool) {
    let (x, y, z, ok) = scaled(x, y, z);
    let r2 = x * x + z * z;
    let r = r2.sqrt();
    let u = atan2_turns(x, -z);
    let u = if u < 0.0 { u + 1.0 } else { u };
    let u = if u >= 1.0 { 0.0 } else { u };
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
    let (x, y, z, ok) = scaled(x, y, z);
    if ok {
        sin_of_scaled(x, y, z)
    } else {
        0.0
    }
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

#[cfg(test)]
mod tests {
    use super::*;
    use std::f64::consts::PI;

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

    #[test]
    fn locate_agrees_with_the_f64_conversion() {
        use glam::{Vec2, Vec3};
        let mut worst = 0.0f32;
        for i in 0..500 {
            for j in 0..=250 {
                let uv = Vec2::new(i as f32 / 500.0, j as f32 / 250.0);
                let d = super::super::dir_from_uv(uv);
                let (u, v, s) = locate(d.x, d.y, d.z).unwrap();
                let want = super::super::uv_from_dir(d);
                // At the poles every u is the same direction.
                let du = if j == 0 || j == 250 {
                    0.0
                } else {
                    (u - want.x).abs()
                };
                worst = worst.max(du.min(1.0 - du)).max((v - want.y).abs());
                let (x, y, z) = (d.x as f64, d.y as f64, d.z as f64);
                let sin = (x * x + z * z).sqrt() / (x * x + y * y + z * z).sqrt();
                assert!((s as f64 - sin).abs() < 3e-7, "{d}");
                let (x, y, z) = dir_from_uv(uv.x, uv.y);
                assert!((Vec3::new(x, y, z) - d).abs().max_element() < 3e-7, "{uv}");
            }
        }
        assert!(worst < 1e-7, "uv error {worst}");
        assert!(locate(0.0, 0.0, 0.0).is_none());
        assert!(locate(f32::NAN, 0.0, 1.0).is_none());
        assert!(locate(f32::INFINITY, 0.0, 1.0).is_none());
        let (_, v, s) = locate(0.0, 1e-30, 0.0).unwrap();
        assert_eq!((v, s), (0.0, 0.0));
        let (u, v, s) = locate(3e38, 0.0, 0.0).unwrap();
        assert_eq!((u, v, s), (0.25, 0.5, 1.0));
    }
}
