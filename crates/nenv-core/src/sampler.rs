//! The two traits every environment representation implements, batched.
//!
//! A renderer asks for many samples, densities or radiance values at once (one call per tile and
//! bounce), so every method works on slices. The required methods write into buffers the caller
//! owns (`sample_into`, `pdf_into`, `eval_into`: a renderer that keeps its buffers allocates
//! nothing per bounce); `sample`, `pdf` and `eval` are the allocating conveniences built on them.
//! Directions are world directions (+Y up, see [`crate::equirect`]); densities are per unit
//! solid angle.
//!
//! Contract, shared by every implementation and checked by its tests (`stats::check_sampler`):
//! - `sample(u)` maps each `u` in `[0, 1]^2` (both ends included) to a unit direction and the
//!   solid-angle density of that direction, finite and positive. Points outside the square are
//!   clamped into it and NaN counts as 0 ([`sanitize`]).
//! - `pdf(d)` is the same density as a function of direction; a zero-length or non-finite direction
//!   has density 0 ([`usable_dir`]). Directions need not be normalized.
//! - `invert(d)`, where the method offers it, returns for each direction a point `u` that `sample`
//!   maps to `d`, or `None` where there is none (a zero-weight pixel, a zero or non-finite
//!   direction).
//! - Every output slice has the length of the input; a different length is an error.

use crate::equirect::{dir_from_uv, uv_from_dir};
use crate::{NenvError, Result};
use glam::{Vec2, Vec3};

/// A batch of sampled directions and their solid-angle densities.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Samples {
    /// Unit world directions.
    pub dirs: Vec<Vec3>,
    /// Densities per unit solid angle, one per direction.
    pub pdf: Vec<f32>,
}

/// Clamps a point of the unit square into `[0, 1]^2`; NaN counts as 0 (every sampler's rule).
#[inline]
pub fn sanitize(u: Vec2) -> Vec2 {
    let c = |x: f32| if x.is_nan() { 0.0 } else { x.clamp(0.0, 1.0) };
    Vec2::new(c(u.x), c(u.y))
}

/// Whether a direction has a density: finite and not zero (however short; it need not be
/// normalized). Every sampler's `pdf` gives 0 where this is false.
#[inline]
pub fn usable_dir(d: Vec3) -> bool {
    d.is_finite() && d != Vec3::ZERO
}

/// Fails unless every output buffer has the input's length `n`.
pub fn check_batch(method: &str, n: usize, outputs: &[usize]) -> Result<()> {
    match outputs.iter().find(|&&m| m != n) {
        None => Ok(()),
        Some(m) => Err(NenvError::InvalidArgument(format!(
            "{method}: output buffer of length {m} for {n} inputs"
        ))),
    }
}

/// Importance sampling of directions on the sphere.
pub trait EnvSampler: Send + Sync {
    /// A short name for tables and logs (`pc`, `hier`, `alias`, `neural`, `uniform`).
    fn name(&self) -> &str;

    /// Warps uniform points of the unit square to directions (into `dirs`) and their `pdf_omega`
    /// (into `pdf`); both buffers have the length of `u`.
    fn sample_into(&self, u: &[Vec2], dirs: &mut [Vec3], pdf: &mut [f32]) -> Result<()>;

    /// Solid-angle density at each direction, into `pdf` (the length of `dirs`).
    fn pdf_into(&self, dirs: &[Vec3], pdf: &mut [f32]) -> Result<()>;

    /// A preimage under `sample` of each direction, into `out` (the length of `dirs`); `None`
    /// where there is none. See [`Self::is_invertible`].
    fn invert_into(&self, _dirs: &[Vec3], _out: &mut [Option<Vec2>]) -> Result<()> {
        Err(NenvError::Unsupported {
            method: self.name().to_string(),
            operation: "invert",
        })
    }

    /// [`Self::sample_into`] into new vectors.
    fn sample(&self, u: &[Vec2]) -> Result<Samples> {
        let mut s = Samples {
            dirs: vec![Vec3::ZERO; u.len()],
            pdf: vec![0.0; u.len()],
        };
        self.sample_into(u, &mut s.dirs, &mut s.pdf)?;
        Ok(s)
    }

    /// [`Self::pdf_into`] into a new vector.
    fn pdf(&self, dirs: &[Vec3]) -> Result<Vec<f32>> {
        let mut p = vec![0.0; dirs.len()];
        self.pdf_into(dirs, &mut p)?;
        Ok(p)
    }

    /// [`Self::invert_into`] into a new vector.
    fn invert(&self, dirs: &[Vec3]) -> Result<Vec<Option<Vec2>>> {
        let mut out = vec![None; dirs.len()];
        self.invert_into(dirs, &mut out)?;
        Ok(out)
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

    /// Bytes of the tables or parameters the method keeps in memory, where it knows them.
    fn memory_bytes(&self) -> Option<usize> {
        None
    }

    /// The sampler as [`std::any::Any`], for a front end that treats one concrete kind
    /// specially (the renderer and the evaluator ask whether it is a
    /// `crate::product::ProductSampler`, which samples per shading point); `None` by default.
    fn as_any(&self) -> Option<&dyn std::any::Any> {
        None
    }
}

/// Radiance of the environment along directions.
pub trait EnvRadiance: Send + Sync {
    /// Linear RGB radiance arriving from each direction (the direction points away from the
    /// receiver, towards the environment), into `out` (the length of `dirs`).
    fn eval_into(&self, dirs: &[Vec3], out: &mut [Vec3]) -> Result<()>;

    /// [`Self::eval_into`] into a new vector.
    fn eval(&self, dirs: &[Vec3]) -> Result<Vec<Vec3>> {
        let mut out = vec![Vec3::ZERO; dirs.len()];
        self.eval_into(dirs, &mut out)?;
        Ok(out)
    }

    /// Bytes of the image or parameters the method keeps in memory, where it knows them.
    fn memory_bytes(&self) -> Option<usize> {
        None
    }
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

    fn sample_into(&self, u: &[Vec2], dirs: &mut [Vec3], pdf: &mut [f32]) -> Result<()> {
        check_batch(self.name(), u.len(), &[dirs.len(), pdf.len()])?;
        for ((p, d), q) in u.iter().zip(dirs.iter_mut()).zip(pdf.iter_mut()) {
            let p = sanitize(*p);
            let cos_t = (1.0 - 2.0 * p.y as f64).clamp(-1.0, 1.0);
            let v = cos_t.acos() / std::f64::consts::PI;
            *d = dir_from_uv(Vec2::new(p.x, v as f32));
            *q = INV_FOUR_PI;
        }
        Ok(())
    }

    fn pdf_into(&self, dirs: &[Vec3], pdf: &mut [f32]) -> Result<()> {
        check_batch(self.name(), dirs.len(), &[pdf.len()])?;
        for (d, p) in dirs.iter().zip(pdf.iter_mut()) {
            *p = if usable_dir(*d) { INV_FOUR_PI } else { 0.0 };
        }
        Ok(())
    }

    fn invert_into(&self, dirs: &[Vec3], out: &mut [Option<Vec2>]) -> Result<()> {
        check_batch(self.name(), dirs.len(), &[out.len()])?;
        for (&d, o) in dirs.iter().zip(out.iter_mut()) {
            *o = usable_dir(d).then(|| {
                let uv = uv_from_dir(d);
                let cos_t = (std::f64::consts::PI * uv.y as f64).cos();
                Vec2::new(uv.x, ((1.0 - cos_t) / 2.0) as f32)
            });
        }
        Ok(())
    }

    fn is_invertible(&self) -> bool {
        true
    }

    fn memory_bytes(&self) -> Option<usize> {
        Some(0)
    }
}

/// The same radiance in every direction (white-furnace tests).
#[derive(Clone, Copy, Debug)]
pub struct ConstantRadiance(pub Vec3);

impl EnvRadiance for ConstantRadiance {
    fn eval_into(&self, dirs: &[Vec3], out: &mut [Vec3]) -> Result<()> {
        check_batch("constant", dirs.len(), &[out.len()])?;
        out.fill(self.0);
        Ok(())
    }

    fn memory_bytes(&self) -> Option<usize> {
        Some(std::mem::size_of::<Vec3>())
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
            let b = b.expect("every unit direction has a preimage");
            assert!((d.length() - 1.0).abs() < 1e-5);
            // u.x = 1 and u.x = 0 are the same direction; poles forget u.x.
            if a.x < 1.0 && a.y > 0.0 && a.y < 1.0 {
                assert!((*a - b).abs().max_element() < 1e-5, "{a} {b}");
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
