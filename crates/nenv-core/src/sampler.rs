//! The two traits every environment representation implements, batched.
//!
//! A renderer asks for many samples, densities or radiance values at once (one call per tile and
//! bounce), so every method takes a slice and returns vectors. Directions are world directions
//! (+Y up, see [`crate::equirect`]); densities are per unit solid angle.
//!
//! Contract, shared by every implementation and checked by its tests:
//! - `sample(u)` maps each `u` in `[0, 1]^2` (both ends included) to a unit direction and the
//!   solid-angle density of that direction, finite and positive.
//! - `pdf(d)` is the same density as a function of direction; a zero-length or non-finite direction
//!   has density 0. Directions need not be normalized.
//! - `invert(d)`, where the method is a bijection, returns the `u` that `sample` maps to `d`.

use crate::equirect::{dir_from_uv, uv_from_dir};
use crate::{NenvError, Result};
use glam::{Vec2, Vec3};

/// A batch of sampled directions and their solid-angle densities.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Samples {
    pub dirs: Vec<Vec3>,
    pub pdf: Vec<f32>,
}

/// Importance sampling of directions on the sphere.
pub trait EnvSampler: Send + Sync {
    /// A short name for tables and logs (`pc`, `hier`, `neural`, `uniform`).
    fn name(&self) -> &str;

    /// Warps uniform points of the unit square to directions; returns them with `pdf_omega`.
    fn sample(&self, u: &[Vec2]) -> Result<Samples>;

    /// Solid-angle density at each direction.
    fn pdf(&self, dirs: &[Vec3]) -> Result<Vec<f32>>;

    /// The inverse of `sample`, where the method is a bijection (see [`Self::is_invertible`]).
    fn invert(&self, _dirs: &[Vec3]) -> Result<Vec<Vec2>> {
        Err(NenvError::Unsupported {
            method: self.name().to_string(),
            operation: "invert",
        })
    }

    /// Whether [`Self::invert`] is available.
    fn is_invertible(&self) -> bool {
        false
    }

    /// Whether the method gave up on its input and samples the sphere uniformly instead (a
    /// tabular sampler of a map with no energy).
    fn is_fallback(&self) -> bool {
        false
    }
}

/// Radiance of the environment along directions.
pub trait EnvRadiance: Send + Sync {
    /// Linear RGB radiance arriving from each direction (the direction points away from the
    /// receiver, towards the environment).
    fn eval(&self, dirs: &[Vec3]) -> Result<Vec<Vec3>>;
}

/// Uniform sampling of the sphere, `pdf = 1 / (4 pi)`: the fallback for maps with no energy, and
/// a reference for tests. Maps `u` to `(phi = 2 pi u.x, cos(theta) = 1 - 2 u.y)`.
#[derive(Clone, Copy, Debug, Default)]
pub struct UniformSphere;

const INV_FOUR_PI: f32 = 1.0 / (4.0 * std::f32::consts::PI);

impl EnvSampler for UniformSphere {
    fn name(&self) -> &str {
        "uniform"
    }

    fn sample(&self, u: &[Vec2]) -> Result<Samples> {
        let dirs = u
            .iter()
            .map(|p| {
                // NaN counts as 0, like the tabular samplers; everything else is clamped.
                let clean = |x: f32| if x.is_nan() { 0.0 } else { x.clamp(0.0, 1.0) };
                let cos_t = (1.0 - 2.0 * clean(p.y) as f64).clamp(-1.0, 1.0);
                let v = cos_t.acos() / std::f64::consts::PI;
                dir_from_uv(Vec2::new(clean(p.x), v as f32))
            })
            .collect();
        Ok(Samples {
            dirs,
            pdf: vec![INV_FOUR_PI; u.len()],
        })
    }

    fn pdf(&self, dirs: &[Vec3]) -> Result<Vec<f32>> {
        Ok(dirs
            .iter()
            .map(|d| {
                if d.is_finite() && *d != Vec3::ZERO {
                    INV_FOUR_PI
                } else {
                    0.0
                }
            })
            .collect())
    }

    fn invert(&self, dirs: &[Vec3]) -> Result<Vec<Vec2>> {
        Ok(dirs
            .iter()
            .map(|&d| {
                let uv = uv_from_dir(d);
                let cos_t = (std::f64::consts::PI * uv.y as f64).cos();
                Vec2::new(uv.x, ((1.0 - cos_t) / 2.0) as f32)
            })
            .collect())
    }

    fn is_invertible(&self) -> bool {
        true
    }
}

/// The same radiance in every direction (white-furnace tests).
#[derive(Clone, Copy, Debug)]
pub struct ConstantRadiance(pub Vec3);

impl EnvRadiance for ConstantRadiance {
    fn eval(&self, dirs: &[Vec3]) -> Result<Vec<Vec3>> {
        Ok(vec![self.0; dirs.len()])
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn uniform_sphere_round_trips_and_has_constant_pdf() {
        let s = UniformSphere;
        let u: Vec<Vec2> = (0..=20)
            .flat_map(|i| (0..=20).map(move |j| Vec2::new(i as f32 / 20.0, j as f32 / 20.0)))
            .collect();
        let out = s.sample(&u).unwrap();
        let back = s.invert(&out.dirs).unwrap();
        for ((a, b), d) in u.iter().zip(&back).zip(&out.dirs) {
            assert!((d.length() - 1.0).abs() < 1e-5);
            // u.x = 1 and u.x = 0 are the same direction; poles forget u.x.
            if a.x < 1.0 && a.y > 0.0 && a.y < 1.0 {
                assert!((*a - *b).abs().max_element() < 1e-5, "{a} {b}");
            }
        }
        assert!(out.pdf.iter().all(|&p| (p - INV_FOUR_PI).abs() < 1e-9));
        assert_eq!(
            s.pdf(&[Vec3::ZERO, Vec3::NAN, Vec3::X]).unwrap()[..2],
            [0.0, 0.0]
        );
        // A tiny direction is still a direction (its squared length underflows to 0).
        assert_eq!(
            s.pdf(&[Vec3::new(0.0, 1e-30, 0.0)]).unwrap()[0],
            INV_FOUR_PI
        );
        let nan = s.sample(&[Vec2::NAN, Vec2::new(f32::NAN, 0.5)]).unwrap();
        assert!(nan
            .dirs
            .iter()
            .all(|d| d.is_finite() && (d.length() - 1.0).abs() < 1e-6));
    }
}
