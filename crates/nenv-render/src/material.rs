//! The two materials the scenes need: Lambertian diffuse and a rough conductor (GGX microfacets,
//! Smith height-correlated shadowing, Schlick Fresnel, sampled with the distribution of visible
//! normals of Heitz 2018).
//!
//! Everything works in the local shading frame (`z` is the normal). `eval` returns the BSDF times
//! the cosine of the incident direction and the solid-angle density `sample` would have for it;
//! `sample` returns the direction, the same product divided by the density, and the density.

use glam::{Vec2, Vec3};
use std::f32::consts::{FRAC_1_PI, PI};

/// Smallest GGX `alpha`; below it the lobe is so narrow that f32 densities overflow.
pub const MIN_ALPHA: f32 = 1e-3;

#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Material {
    /// Lambertian reflection with the given albedo (each channel in `[0, 1]`).
    Diffuse { albedo: Vec3 },
    /// A rough metal: `f0` is the reflectance at normal incidence (Schlick), `alpha` the GGX
    /// roughness (Mitsuba's `alpha`; the lobe's width, not its square root).
    Conductor { f0: Vec3, alpha: f32 },
}

/// A sampled direction.
#[derive(Clone, Copy, Debug)]
pub struct BsdfSample {
    pub wi: Vec3,
    /// `f * cos(theta_i) / pdf`.
    pub weight: Vec3,
    pub pdf: f32,
}

impl Material {
    /// `(f * cos(theta_i), pdf)` for outgoing `wo` and incident `wi`, both local, unit, `wo.z > 0`.
    #[inline]
    pub fn eval(&self, wo: Vec3, wi: Vec3) -> (Vec3, f32) {
        if wo.z <= 0.0 || wi.z <= 0.0 {
            return (Vec3::ZERO, 0.0);
        }
        match *self {
            Material::Diffuse { albedo } => (albedo * (wi.z * FRAC_1_PI), wi.z * FRAC_1_PI),
            Material::Conductor { f0, alpha } => {
                let a = alpha.max(MIN_ALPHA);
                let m = (wo + wi).normalize_or_zero();
                if m == Vec3::ZERO {
                    return (Vec3::ZERO, 0.0);
                }
                let d = ggx_d(m, a);
                let lo = smith_lambda(wo, a);
                let li = smith_lambda(wi, a);
                let f = schlick(f0, wi.dot(m));
                let denom = 4.0 * wo.z;
                let value = f * (d / ((1.0 + lo + li) * denom));
                let pdf = d / ((1.0 + lo) * denom);
                (value, pdf)
            }
        }
    }

    /// Samples `wi` for `wo` (local, unit, `wo.z > 0`) with two uniform numbers.
    #[inline]
    pub fn sample(&self, wo: Vec3, u: Vec2) -> Option<BsdfSample> {
        if wo.z <= 0.0 {
            return None;
        }
        match *self {
            Material::Diffuse { albedo } => {
                let wi = cosine_hemisphere(u);
                if wi.z <= 0.0 {
                    return None;
                }
                Some(BsdfSample {
                    wi,
                    weight: albedo,
                    pdf: wi.z * FRAC_1_PI,
                })
            }
            Material::Conductor { f0, alpha } => {
                let a = alpha.max(MIN_ALPHA);
                let m = sample_ggx_vndf(wo, a, u);
                let wi = 2.0 * wo.dot(m) * m - wo;
                if wi.z <= 0.0 {
                    return None;
                }
                let lo = smith_lambda(wo, a);
                let li = smith_lambda(wi, a);
                let d = ggx_d(m, a);
                let pdf = d / ((1.0 + lo) * 4.0 * wo.z);
                if !(pdf > 0.0 && pdf.is_finite()) {
                    return None;
                }
                // f cos / pdf = F G2 / G1(wo).
                let weight = schlick(f0, wi.dot(m)) * ((1.0 + lo) / (1.0 + lo + li));
                Some(BsdfSample { wi, weight, pdf })
            }
        }
    }
}

fn schlick(f0: Vec3, cos: f32) -> Vec3 {
    let c = (1.0 - cos.clamp(0.0, 1.0)).powi(5);
    f0 + (Vec3::ONE - f0) * c
}

/// GGX normal distribution, `D(m)` for a unit `m` in the local frame.
fn ggx_d(m: Vec3, a: f32) -> f32 {
    if m.z <= 0.0 {
        return 0.0;
    }
    let a2 = a * a;
    let t = m.z * m.z * (a2 - 1.0) + 1.0;
    a2 / (PI * t * t)
}

/// Smith's `Lambda` for GGX.
fn smith_lambda(w: Vec3, a: f32) -> f32 {
    let c2 = w.z * w.z;
    if c2 <= 0.0 {
        return f32::INFINITY;
    }
    let tan2 = ((1.0 - c2) / c2).max(0.0);
    0.5 * ((1.0 + a * a * tan2).sqrt() - 1.0)
}

/// Visible-normal sampling of GGX (Heitz, "Sampling the GGX Distribution of Visible Normals", 2018).
fn sample_ggx_vndf(wo: Vec3, a: f32, u: Vec2) -> Vec3 {
    let vh = Vec3::new(a * wo.x, a * wo.y, wo.z).normalize();
    let len2 = vh.x * vh.x + vh.y * vh.y;
    let t1 = if len2 > 0.0 {
        Vec3::new(-vh.y, vh.x, 0.0) / len2.sqrt()
    } else {
        Vec3::X
    };
    let t2 = vh.cross(t1);
    let r = u.x.sqrt();
    let phi = 2.0 * PI * u.y;
    let p1 = r * phi.cos();
    let mut p2 = r * phi.sin();
    let s = 0.5 * (1.0 + vh.z);
    p2 = (1.0 - s) * (1.0 - p1 * p1).max(0.0).sqrt() + s * p2;
    let nh = p1 * t1 + p2 * t2 + (1.0 - p1 * p1 - p2 * p2).max(0.0).sqrt() * vh;
    Vec3::new(a * nh.x, a * nh.y, nh.z.max(1e-7)).normalize()
}

/// Cosine-weighted hemisphere (concentric disk mapping lifted to the hemisphere).
#[inline]
pub fn cosine_hemisphere(u: Vec2) -> Vec3 {
    let o = 2.0 * u - Vec2::ONE;
    let d = if o.x == 0.0 && o.y == 0.0 {
        Vec2::ZERO
    } else if o.x.abs() > o.y.abs() {
        let t = 0.25 * PI * o.y / o.x;
        o.x * Vec2::new(t.cos(), t.sin())
    } else {
        let t = 0.5 * PI - 0.25 * PI * o.x / o.y;
        o.y * Vec2::new(t.cos(), t.sin())
    };
    let z = (1.0 - d.length_squared()).max(0.0).sqrt();
    Vec3::new(d.x, d.y, z)
}

/// An orthonormal frame around a unit normal (Duff et al. 2017).
#[derive(Clone, Copy, Debug)]
pub struct Frame {
    pub s: Vec3,
    pub t: Vec3,
    pub n: Vec3,
}

impl Frame {
    #[inline]
    pub fn new(n: Vec3) -> Frame {
        let sign = 1.0f32.copysign(n.z);
        let a = -1.0 / (sign + n.z);
        let b = n.x * n.y * a;
        let s = Vec3::new(1.0 + sign * n.x * n.x * a, sign * b, -sign * n.x);
        let t = Vec3::new(b, sign + n.y * n.y * a, -n.y);
        Frame { s, t, n }
    }

    #[inline]
    pub fn to_local(&self, v: Vec3) -> Vec3 {
        Vec3::new(v.dot(self.s), v.dot(self.t), v.dot(self.n))
    }

    #[inline]
    pub fn to_world(&self, v: Vec3) -> Vec3 {
        self.s * v.x + self.t * v.y + self.n * v.z
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    fn hemisphere_dir(rng: &mut rand_pcg::Pcg32) -> Vec3 {
        let z: f32 = rng.random();
        let phi = 2.0 * PI * rng.random::<f32>();
        let r = (1.0 - z * z).max(0.0).sqrt();
        Vec3::new(r * phi.cos(), r * phi.sin(), z)
    }

    /// Sampling must agree with `eval`: the weight is `f cos / pdf` with `eval`'s values, and the
    /// density integrates to (at most) one over the hemisphere.
    #[test]
    fn sample_matches_eval_and_pdf_integrates() {
        let mut rng = rand_pcg::Pcg32::seed_from_u64(3);
        for mat in [
            Material::Diffuse {
                albedo: Vec3::new(0.2, 0.5, 0.9),
            },
            Material::Conductor {
                f0: Vec3::new(0.9, 0.6, 0.3),
                alpha: 0.3,
            },
            Material::Conductor {
                f0: Vec3::splat(1.0),
                alpha: 0.05,
            },
        ] {
            for &cos_o in &[0.95f32, 0.5, 0.1] {
                let wo = Vec3::new((1.0 - cos_o * cos_o).sqrt(), 0.0, cos_o);
                for _ in 0..200 {
                    let u = Vec2::new(rng.random(), rng.random());
                    if let Some(s) = mat.sample(wo, u) {
                        let (f, pdf) = mat.eval(wo, s.wi);
                        assert!(
                            (pdf - s.pdf).abs() <= 1e-3 * pdf.max(1.0),
                            "{mat:?} {pdf} {}",
                            s.pdf
                        );
                        let w = f / pdf;
                        assert!(
                            (w - s.weight).abs().max_element() < 1e-3,
                            "{mat:?} {w} {}",
                            s.weight
                        );
                    }
                }
                // Uniform-hemisphere estimate of the integral of the pdf (<= 1, = 1 for diffuse,
                // close to the visible fraction for GGX).
                let n = 200_000;
                let mut sum = 0.0f64;
                for _ in 0..n {
                    let wi = hemisphere_dir(&mut rng);
                    sum += mat.eval(wo, wi).1 as f64;
                }
                let integral = sum / n as f64 * 2.0 * std::f64::consts::PI;
                if let Material::Conductor { alpha, .. } = mat {
                    if alpha < 0.1 {
                        continue; // too peaked for a uniform estimate
                    }
                    assert!(
                        integral < 1.02 && integral > 0.85,
                        "{mat:?} {cos_o} {integral}"
                    );
                } else {
                    assert!((integral - 1.0).abs() < 0.01, "{integral}");
                }
            }
        }
    }

    /// The mean sample weight estimates the directional albedo; so does a uniform quadrature of
    /// `eval`. They agree only if `sample` draws directions with the density it reports.
    #[test]
    fn sampled_albedo_matches_quadrature() {
        let mut rng = rand_pcg::Pcg32::seed_from_u64(5);
        for (mat, cos_o) in [
            (
                Material::Conductor {
                    f0: Vec3::ONE,
                    alpha: 0.2,
                },
                0.95f32,
            ),
            (
                Material::Conductor {
                    f0: Vec3::splat(0.5),
                    alpha: 0.5,
                },
                0.4,
            ),
            (
                Material::Diffuse {
                    albedo: Vec3::splat(0.7),
                },
                0.3,
            ),
        ] {
            let wo = Vec3::new((1.0 - cos_o * cos_o).sqrt(), 0.0, cos_o);
            let n = 400_000;
            let (mut sampled, mut quad) = (0.0f64, 0.0f64);
            for _ in 0..n {
                if let Some(s) = mat.sample(wo, Vec2::new(rng.random(), rng.random())) {
                    sampled += s.weight.x as f64;
                }
                quad += mat.eval(wo, hemisphere_dir(&mut rng)).0.x as f64;
            }
            let sampled = sampled / n as f64;
            let quad = quad / n as f64 * 2.0 * std::f64::consts::PI;
            assert!(
                (sampled - quad).abs() < 0.01 * quad,
                "{mat:?}: {sampled} vs {quad}"
            );
            assert!(sampled <= 1.0);
        }
    }

    #[test]
    fn frame_is_orthonormal() {
        for n in [
            Vec3::Z,
            -Vec3::Z,
            Vec3::X,
            Vec3::new(0.3, -0.4, 0.866).normalize(),
        ] {
            let f = Frame::new(n);
            assert!((f.s.dot(f.t)).abs() < 1e-6 && (f.s.dot(f.n)).abs() < 1e-6);
            assert!((f.s.length() - 1.0).abs() < 1e-6 && (f.t.length() - 1.0).abs() < 1e-6);
            let v = Vec3::new(0.1, 0.7, -0.2);
            assert!((f.to_world(f.to_local(v)) - v).length() < 1e-6);
        }
    }
}
