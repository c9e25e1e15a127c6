//! The equirectangular parameterization, written once for the whole project.
//!
//! Every conversion between world directions, texture coordinates `(u, v)`, pixels and densities
//! goes through this module; no other file repeats these formulas.
//!
//! - World: right-handed, +Y up. `u = phi / (2 pi)`, `v = theta / pi`, theta measured from +Y.
//! - `d = (sin(phi) sin(theta), cos(theta), -cos(phi) sin(theta))`: u = 0 looks down -Z, u = 1/4
//!   is +X, u = 1/2 is +Z, u = 3/4 is -X (as Mitsuba 3's `envmap`).
//! - Pixel `(row i, col j)` of a `W x H` image covers `u in [j/W, (j+1)/W]`, `v in [i/H, (i+1)/H]`.
//! - `pdf_omega = pdf_uv / (2 pi^2 sin(theta))`. `sin(theta)` is clamped below by
//!   [`SIN_THETA_MIN`], so the density stays finite at the poles; the clamp touches a cap of solid
//!   angle about `pi * SIN_THETA_MIN^2`, far below anything a test or a render can see.

pub mod fast;

use glam::{Vec2, Vec3};
use std::f64::consts::PI;

/// Lower bound on `sin(theta)` when converting between `pdf_uv` and `pdf_omega`.
pub const SIN_THETA_MIN: f32 = 1e-6;

/// `2 pi^2`, the Jacobian `d(omega) = 2 pi^2 sin(theta) du dv`.
pub const TWO_PI_SQ: f64 = 2.0 * PI * PI;

/// `1 / (2 pi^2)` in f32, the factor of [`pdf_omega_from_uv`].
pub const INV_TWO_PI_SQ: f32 = (1.0 / TWO_PI_SQ) as f32;

/// Rec. 709 luminance of a linear RGB triple.
#[inline]
pub fn luminance(rgb: [f32; 3]) -> f32 {
    0.2126 * rgb[0] + 0.7152 * rgb[1] + 0.0722 * rgb[2]
}

/// Wraps `x` into `[0, 1)`. Non-finite input returns 0.
#[inline]
pub fn wrap01(x: f32) -> f32 {
    if !x.is_finite() {
        return 0.0;
    }
    let w = x - x.floor();
    if w >= 1.0 {
        0.0
    } else {
        w
    }
}

/// World direction of texture coordinates `uv = (u, v)` in `[0, 1]^2`. Always unit length.
#[inline]
pub fn dir_from_uv(uv: Vec2) -> Vec3 {
    let phi = 2.0 * PI * uv.x as f64;
    let theta = PI * (uv.y as f64).clamp(0.0, 1.0);
    let (sp, cp) = phi.sin_cos();
    let (st, ct) = theta.sin_cos();
    Vec3::new((sp * st) as f32, ct as f32, (-cp * st) as f32)
}

/// Texture coordinates of a world direction: `u` in `[0, 1)`, `v` in `[0, 1]`.
/// The direction need not be normalized; a zero or non-finite direction gives `(0, 0)`.
#[inline]
pub fn uv_from_dir(d: Vec3) -> Vec2 {
    let (x, y, z) = (d.x as f64, d.y as f64, d.z as f64);
    let len = (x * x + y * y + z * z).sqrt();
    if !(len.is_finite() && len > 0.0) {
        return Vec2::ZERO;
    }
    let u = wrap01((x.atan2(-z) / (2.0 * PI)) as f32);
    let r = (x * x + z * z).sqrt();
    // atan2(r, y) is accurate at the poles, where acos(y / len) loses half its digits.
    let v = (r.atan2(y) / PI).clamp(0.0, 1.0) as f32;
    Vec2::new(u, v)
}

/// `sin(theta)` of a direction (need not be normalized); 0 for a zero or non-finite direction.
/// The same f32 operations as the samplers' batch kernels ([`fast::locate`]), so a density
/// computed from it matches theirs bit for bit.
#[inline]
pub fn sin_theta(d: Vec3) -> f32 {
    fast::locate(d.x, d.y, d.z).map_or(0.0, |(_, _, s)| s)
}

/// Solid-angle density from a density on the unit square, at a point with the given `sin(theta)`:
/// `pdf_uv * (1 / (2 pi^2)) / max(sin(theta), SIN_THETA_MIN)` in f32 (the operations of the
/// tabular samplers' density lookup).
#[inline]
pub fn pdf_omega_from_uv(pdf_uv: f32, sin_theta: f32) -> f32 {
    pdf_uv * INV_TWO_PI_SQ / sin_theta.max(SIN_THETA_MIN)
}

/// Density on the unit square from a solid-angle density (inverse of [`pdf_omega_from_uv`]).
#[inline]
pub fn pdf_uv_from_omega(pdf_omega: f32, sin_theta: f32) -> f32 {
    pdf_omega * sin_theta.max(SIN_THETA_MIN) / INV_TWO_PI_SQ
}

/// The pixel `(row, col)` that contains `uv` in a `width x height` image. Coordinates on the far
/// edge (u = 1 or v = 1) belong to the last column or row; out-of-range input is clamped.
#[inline]
pub fn pixel_of_uv(uv: Vec2, width: usize, height: usize) -> (usize, usize) {
    let col = ((uv.x.max(0.0) as f64 * width as f64) as usize).min(width - 1);
    let row = ((uv.y.max(0.0) as f64 * height as f64) as usize).min(height - 1);
    (row, col)
}

/// `(u, v)` of the centre of pixel `(row, col)`.
#[inline]
pub fn pixel_centre_uv(row: usize, col: usize, width: usize, height: usize) -> Vec2 {
    Vec2::new(
        ((col as f64 + 0.5) / width as f64) as f32,
        ((row as f64 + 0.5) / height as f64) as f32,
    )
}

/// `sin(theta)` at the centre of row `row` of an image `height` rows tall.
#[inline]
pub fn row_sin_theta(row: usize, height: usize) -> f64 {
    (PI * (row as f64 + 0.5) / height as f64).sin()
}

/// Exact solid angle covered by row `row` of an image `height` rows tall, per column of a `width`
/// wide image: `(2 pi / W) (cos(theta_0) - cos(theta_1))`.
#[inline]
pub fn pixel_solid_angle(row: usize, width: usize, height: usize) -> f64 {
    let t0 = PI * row as f64 / height as f64;
    let t1 = PI * (row + 1) as f64 / height as f64;
    2.0 * PI / width as f64 * (t0.cos() - t1.cos())
}

/// Maps a world `u` into a model's rotated frame: `u_model = wrap(u_world + offset)`.
#[inline]
pub fn to_model_u(u_world: f32, offset: f32) -> f32 {
    wrap01(u_world + offset)
}

/// Maps a model's rotated `u` back to the world: `u_world = wrap(u_model - offset)`.
#[inline]
pub fn to_world_u(u_model: f32, offset: f32) -> f32 {
    wrap01(u_model - offset)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn axes_match_the_design() {
        let close = |a: Vec3, b: Vec3| (a - b).length() < 1e-6;
        assert!(close(
            dir_from_uv(Vec2::new(0.0, 0.5)),
            Vec3::new(0.0, 0.0, -1.0)
        ));
        assert!(close(dir_from_uv(Vec2::new(0.25, 0.5)), Vec3::X));
        assert!(close(dir_from_uv(Vec2::new(0.5, 0.5)), Vec3::Z));
        assert!(close(dir_from_uv(Vec2::new(0.75, 0.5)), -Vec3::X));
        assert!(close(dir_from_uv(Vec2::new(0.3, 0.0)), Vec3::Y));
        assert!(close(dir_from_uv(Vec2::new(0.3, 1.0)), -Vec3::Y));
    }

    #[test]
    fn round_trip_uv_dir_uv() {
        for i in 0..200 {
            for j in 1..100 {
                let uv = Vec2::new(i as f32 / 200.0, j as f32 / 100.0);
                let back = uv_from_dir(dir_from_uv(uv));
                assert!((back - uv).abs().max_element() < 2e-6, "{uv} -> {back}");
            }
        }
    }

    #[test]
    fn seam_and_poles_are_finite() {
        assert_eq!(uv_from_dir(dir_from_uv(Vec2::new(1.0, 0.5))).x, 0.0);
        let u = uv_from_dir(dir_from_uv(Vec2::new(1.0 - f32::EPSILON / 2.0, 0.5))).x;
        assert!((0.0..1.0).contains(&u));
        for d in [Vec3::Y, -Vec3::Y, Vec3::ZERO, Vec3::NAN] {
            let uv = uv_from_dir(d);
            assert!(uv.is_finite() && (0.0..1.0).contains(&uv.x) && (0.0..=1.0).contains(&uv.y));
            assert!(pdf_omega_from_uv(1.0, sin_theta(d)).is_finite());
        }
        assert_eq!(wrap01(-1e-12), 0.0);
        assert_eq!(wrap01(f32::NAN), 0.0);
    }

    #[test]
    fn pdf_conversions_invert_each_other() {
        let st = sin_theta(dir_from_uv(Vec2::new(0.1, 0.3)));
        let p = pdf_omega_from_uv(2.5, st);
        assert!((pdf_uv_from_omega(p, st) - 2.5).abs() < 1e-6);
        // A uniform density on the square integrates to one on the sphere.
        assert!((pdf_omega_from_uv(1.0, 1.0) as f64 * TWO_PI_SQ - 1.0).abs() < 1e-6);
    }

    #[test]
    fn pixel_lookup_clamps_the_far_edges() {
        assert_eq!(pixel_of_uv(Vec2::new(1.0, 1.0), 4, 2), (1, 3));
        assert_eq!(pixel_of_uv(Vec2::new(0.0, 0.0), 4, 2), (0, 0));
        assert_eq!(pixel_of_uv(Vec2::new(0.26, 0.6), 4, 2), (1, 1));
        let total: f64 = (0..7).map(|r| pixel_solid_angle(r, 5, 7) * 5.0).sum();
        assert!((total - 4.0 * PI).abs() < 1e-12);
    }

    #[test]
    fn rotation_round_trips() {
        for &(u, off) in &[(0.1f32, 0.3f32), (0.9, 0.4), (0.0, 0.5), (0.7, -0.2)] {
            let back = to_world_u(to_model_u(u, off), off);
            assert!((back - u).abs() < 1e-6, "{u} {off} {back}");
        }
    }

    /// The f32 conversions of [`fast`] against the f64 reference of this file.
    #[test]
    fn locate_agrees_with_the_f64_conversion() {
        let mut worst = 0.0f32;
        for i in 0..500 {
            for j in 0..=250 {
                let uv = Vec2::new(i as f32 / 500.0, j as f32 / 250.0);
                let d = dir_from_uv(uv);
                let (u, v, s) = fast::locate(d.x, d.y, d.z).unwrap();
                let want = uv_from_dir(d);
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
                let (x, y, z) = fast::dir_from_uv(uv.x, uv.y);
                assert!((Vec3::new(x, y, z) - d).abs().max_element() < 3e-7, "{uv}");
            }
        }
        assert!(worst < 1e-7, "uv error {worst}");
        assert!(fast::locate(0.0, 0.0, 0.0).is_none());
        assert!(fast::locate(f32::NAN, 0.0, 1.0).is_none());
        assert!(fast::locate(f32::INFINITY, 0.0, 1.0).is_none());
        let (_, v, s) = fast::locate(0.0, 1e-30, 0.0).unwrap();
        assert_eq!((v, s), (0.0, 0.0));
        let (u, v, s) = fast::locate(3e38, 0.0, 0.0).unwrap();
        assert_eq!((u, v, s), (0.25, 0.5, 1.0));
    }
}
