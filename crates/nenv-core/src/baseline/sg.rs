//! Spherical Gaussians: a mixture `L(w) = sum_k a_k exp(lambda_k (mu_k . w - 1))` fitted to a map
//! and evaluated as an [`EnvRadiance`].
//!
//! Fitting, in three steps, all on the map area-resampled to at most [`FIT_WIDTH`] x
//! `FIT_WIDTH / 2` pixels (each pixel weighted by its exact solid angle):
//! 1. Axes `mu_k`: spherical k-means (Lloyd iterations) of the pixels, each pixel weighted by the
//!    square root of its luminance times its solid angle, started from a spherical Fibonacci set.
//!    Plain energy weights would put every lobe on the sun; the square root keeps lobes on the
//!    rest of the sky too. For one lobe the axis is the weighted mean direction, which is the
//!    axis of a map that is itself one lobe.
//! 2. Sharpness: each lobe starts from the angular radius of its cluster
//!    (`lambda = ln 2 / (1 - cos r)`, half height at `r`), times one common factor chosen by a
//!    golden-section search on the L2 error of step 3's fit to a copy of the map whose brightest
//!    0.5% of pixels are clamped (so that the sun does not set every lobe's width). Then each
//!    lobe's sharpness is refined on its own (golden section within 1/8x..8x, the other lobes
//!    held, its amplitude refitted), all lobes in parallel, twice, each pass followed by step 3.
//! 3. Amplitudes: non-negative least squares in L2 over the sphere, per channel. The Gram matrix
//!    `integral G_i G_j` is analytic (a product of two lobes is a lobe:
//!    `4 pi e^(-lambda_i - lambda_j) sinh(r) / r`, `r = |lambda_i mu_i + lambda_j mu_j|`), the
//!    right-hand side `integral L G_i` is the pixel quadrature; projected coordinate descent solves
//!    it. Non-negative amplitudes keep the radiance non-negative everywhere.
//!
//! The paper's "16 x 32" configuration is read as 512 lobes. The fit's wall time is what
//! `nenv eval` reports as the method's build time.

use crate::equirect::{dir_from_uv, luminance, pixel_centre_uv, pixel_solid_angle};
use crate::prepare::resample_area;
use crate::{EnvMap, EnvRadiance, NenvError, Result};
use glam::Vec3;
use rayon::prelude::*;

/// Largest lobe count accepted.
pub const MAX_LOBES: usize = 4096;

/// The fit runs on the map resampled to at most this width (and half of it in height).
pub const FIT_WIDTH: usize = 256;

/// Batches at least this long are evaluated in parallel.
const PAR_MIN: usize = 2048;

/// One lobe: `amplitude * exp(sharpness * (axis . w - 1))`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Lobe {
    /// Unit direction of the lobe's peak.
    pub axis: Vec3,
    /// Sharpness `lambda` of `exp(lambda (cos - 1))` (larger is narrower).
    pub sharpness: f32,
    /// Linear RGB at the peak.
    pub amplitude: [f32; 3],
}

impl Lobe {
    #[inline]
    fn value(&self, d: Vec3) -> f32 {
        (self.sharpness * (self.axis.dot(d) - 1.0)).exp()
    }
}

/// A fitted mixture of spherical Gaussians: lobes fitted to the map divided by `scale` (a power of
/// two near its largest value), so that the fit does not depend on the map's absolute scale (a
/// map at 1e-42 or near `f32::MAX` is fitted as the same map at 1), and the mixture is that of
/// the lobes times `scale`.
#[derive(Clone, Debug, PartialEq)]
pub struct SgRadiance {
    lobes: Vec<Lobe>,
    scale: f32,
}

/// `n` nearly uniform directions (spherical Fibonacci lattice).
pub fn fibonacci_directions(n: usize) -> Vec<Vec3> {
    let golden = std::f64::consts::PI * (3.0 - 5f64.sqrt());
    (0..n)
        .map(|i| {
            let y = 1.0 - 2.0 * (i as f64 + 0.5) / n as f64;
            let r = (1.0 - y * y).max(0.0).sqrt();
            let phi = golden * i as f64;
            Vec3::new((r * phi.cos()) as f32, y as f32, (r * phi.sin()) as f32)
        })
        .collect()
}

/// Integral over the sphere of `exp(l1 (m1 . w - 1)) exp(l2 (m2 . w - 1))`.
fn product_integral(m1: Vec3, l1: f64, m2: Vec3, l2: f64) -> f64 {
    let v = m1.as_dvec3() * l1 + m2.as_dvec3() * l2;
    let r = v.length();
    let four_pi = 4.0 * std::f64::consts::PI;
    if r < 1e-8 {
        return four_pi * (-l1 - l2).exp();
    }
    // 4 pi e^(-l1-l2) sinh(r) / r, with both exponents <= 0.
    2.0 * std::f64::consts::PI * ((r - l1 - l2).exp() - (-r - l1 - l2).exp()) / r
}

/// The fit's pixels: directions, solid angles and colours.
struct Grid {
    dirs: Vec<Vec3>,
    d_omega: Vec<f64>,
    rgb: Vec<[f32; 3]>,
}

impl Grid {
    fn of(map: &EnvMap) -> Result<Grid> {
        let (w, h) = (map.width(), map.height());
        let small;
        let m = if w > FIT_WIDTH || h > FIT_WIDTH / 2 {
            let fw = FIT_WIDTH.min(w);
            let fh = (FIT_WIDTH / 2).min(h).max(1);
            small = resample_area(map, fw, fh)?;
            &small
        } else {
            map
        };
        let (w, h) = (m.width(), m.height());
        let mut g = Grid {
            dirs: Vec::with_capacity(w * h),
            d_omega: Vec::with_capacity(w * h),
            rgb: Vec::with_capacity(w * h),
        };
        for r in 0..h {
            let da = pixel_solid_angle(r, w, h);
            for c in 0..w {
                g.dirs.push(dir_from_uv(pixel_centre_uv(r, c, w, h)));
                g.d_omega.push(da);
                g.rgb.push(m.get(r, c));
            }
        }
        Ok(g)
    }
}

impl Grid {
    /// A copy with each pixel's luminance clamped at the `q` quantile of the luminances (colour
    /// kept).
    fn clamped(&self, q: f64) -> Grid {
        let mut y: Vec<f32> = self.rgb.iter().map(|p| luminance(*p)).collect();
        y.sort_by(|a, b| a.partial_cmp(b).unwrap_or(std::cmp::Ordering::Equal));
        let cap = y[((y.len() - 1) as f64 * q) as usize].max(1e-30);
        Grid {
            dirs: self.dirs.clone(),
            d_omega: self.d_omega.clone(),
            rgb: self
                .rgb
                .iter()
                .map(|p| {
                    let l = luminance(*p);
                    if l > cap {
                        p.map(|c| c * cap / l)
                    } else {
                        *p
                    }
                })
                .collect(),
        }
    }
}

/// Spherical k-means of the grid's pixels with weights `w`: returns the axes and, per axis, the
/// weighted RMS angle of its cluster (radians).
fn kmeans(grid: &Grid, weights: &[f64], k: usize, iterations: usize) -> (Vec<Vec3>, Vec<f64>) {
    let mut axes = fibonacci_directions(k);
    let mut spread = vec![0.0f64; k];
    for it in 0..=iterations {
        let assign: Vec<usize> = grid
            .dirs
            .par_iter()
            .map(|d| {
                let mut best = (f32::MIN, 0usize);
                for (i, a) in axes.iter().enumerate() {
                    let c = a.dot(*d);
                    if c > best.0 {
                        best = (c, i);
                    }
                }
                best.1
            })
            .collect();
        let mut sum = vec![glam::DVec3::ZERO; k];
        let mut wsum = vec![0.0f64; k];
        let mut ang = vec![0.0f64; k];
        for ((d, &a), &w) in grid.dirs.iter().zip(&assign).zip(weights) {
            sum[a] += d.as_dvec3() * w;
            wsum[a] += w;
            let c = (axes[a].dot(*d) as f64).clamp(-1.0, 1.0);
            ang[a] += w * c.acos().powi(2);
        }
        for i in 0..k {
            if wsum[i] > 0.0 {
                spread[i] = (ang[i] / wsum[i]).sqrt();
            }
        }
        if it == iterations {
            break;
        }
        for i in 0..k {
            let s = sum[i];
            if wsum[i] > 0.0 && s.length() > 1e-12 {
                axes[i] = s.normalize().as_vec3();
            }
        }
    }
    (axes, spread)
}

/// Non-negative least squares `min_{a >= 0} a^T G a - 2 b^T a` by cyclic coordinate descent.
fn nnls(gram: &[f64], b: &[f64], n: usize, sweeps: usize) -> Vec<f64> {
    let mut a = vec![0.0f64; n];
    // g = G a - b
    let mut g: Vec<f64> = b.iter().map(|x| -x).collect();
    for _ in 0..sweeps {
        let mut moved = 0.0f64;
        let mut size = 0.0f64;
        for i in 0..n {
            let gii = gram[i * n + i];
            if gii <= 0.0 {
                continue;
            }
            let new = (a[i] - g[i] / gii).max(0.0);
            let delta = new - a[i];
            if delta != 0.0 {
                a[i] = new;
                let col = &gram[i * n..(i + 1) * n];
                for (gj, cj) in g.iter_mut().zip(col) {
                    *gj += delta * cj;
                }
                moved += delta.abs() * gii.sqrt();
            }
            size += a[i].abs() * gii.sqrt();
        }
        if moved <= 1e-7 * size.max(1e-30) {
            break;
        }
    }
    a
}

/// Amplitudes for fixed axes and sharpness; returns the lobes and the L2 error minus the
/// constant `integral L^2` (so errors of different sharpness compare directly).
fn fit_amplitudes(grid: &Grid, axes: &[Vec3], sharp: &[f64]) -> (Vec<Lobe>, f64) {
    let k = axes.len();
    let mut gram = vec![0.0f64; k * k];
    gram.par_chunks_mut(k).enumerate().for_each(|(i, row)| {
        for (j, g) in row.iter_mut().enumerate() {
            *g = product_integral(axes[i], sharp[i], axes[j], sharp[j]);
        }
    });
    // b[i][ch] = sum_p L_p G_i(w_p) dOmega_p
    let b: Vec<[f64; 3]> = (0..k)
        .into_par_iter()
        .map(|i| {
            let lobe = Lobe {
                axis: axes[i],
                sharpness: sharp[i] as f32,
                amplitude: [1.0; 3],
            };
            let mut acc = [0.0f64; 3];
            for ((d, da), rgb) in grid.dirs.iter().zip(&grid.d_omega).zip(&grid.rgb) {
                let g = lobe.value(*d) as f64 * da;
                if g > 0.0 {
                    for ch in 0..3 {
                        acc[ch] += g * rgb[ch] as f64;
                    }
                }
            }
            acc
        })
        .collect();
    let mut amps = vec![[0.0f32; 3]; k];
    let mut err = 0.0;
    for ch in 0..3 {
        let bc: Vec<f64> = b.iter().map(|x| x[ch]).collect();
        let a = nnls(&gram, &bc, k, 500);
        // a^T G a - 2 b^T a
        let mut quad = 0.0;
        for i in 0..k {
            if a[i] == 0.0 {
                continue;
            }
            let row = &gram[i * k..(i + 1) * k];
            quad += a[i] * row.iter().zip(&a).map(|(g, aj)| g * aj).sum::<f64>();
        }
        err += quad - 2.0 * bc.iter().zip(&a).map(|(x, y)| x * y).sum::<f64>();
        for i in 0..k {
            amps[i][ch] = a[i] as f32;
        }
    }
    let lobes = (0..k)
        .map(|i| Lobe {
            axis: axes[i],
            sharpness: sharp[i] as f32,
            amplitude: amps[i],
        })
        .collect();
    (lobes, err)
}

/// Minimum of `f` on `[lo, hi]` by golden-section search with `steps` narrowing steps.
fn golden_min(mut lo: f64, mut hi: f64, steps: usize, mut f: impl FnMut(f64) -> f64) -> f64 {
    let ratio = (5f64.sqrt() - 1.0) / 2.0;
    let mut x1 = hi - ratio * (hi - lo);
    let mut x2 = lo + ratio * (hi - lo);
    let (mut f1, mut f2) = (f(x1), f(x2));
    for _ in 0..steps {
        if f1 <= f2 {
            hi = x2;
            x2 = x1;
            f2 = f1;
            x1 = hi - ratio * (hi - lo);
            f1 = f(x1);
        } else {
            lo = x1;
            x1 = x2;
            f1 = f2;
            x2 = lo + ratio * (hi - lo);
            f2 = f(x2);
        }
    }
    if f1 <= f2 {
        x1
    } else {
        x2
    }
}

/// For each lobe, the sharpness (within 1/8x..8x of its own) that minimizes the L2 error when
/// every other lobe is held and its own amplitude is refitted (non-negative, per channel).
fn refine_sharpness(grid: &Grid, lobes: &[Lobe]) -> Vec<f64> {
    (0..lobes.len())
        .into_par_iter()
        .map(|i| {
            let li = lobes[i];
            let l0 = li.sharpness as f64;
            // The error change of lobe i with sharpness `lambda` and the best amplitude:
            // -sum_c max(r_c, 0)^2 / G_ii, r_c = b_ic - sum_{j != i} G_ij a_jc.
            let err = |log_l: f64| {
                let lam = log_l.exp();
                let probe = Lobe {
                    sharpness: lam as f32,
                    ..li
                };
                let cut = 1.0 + (1e-7f64).ln() / lam; // cos below which the lobe is < 1e-7
                let mut b = [0.0f64; 3];
                for ((d, da), rgb) in grid.dirs.iter().zip(&grid.d_omega).zip(&grid.rgb) {
                    if (li.axis.dot(*d) as f64) < cut {
                        continue;
                    }
                    let g = probe.value(*d) as f64 * da;
                    for c in 0..3 {
                        b[c] += g * rgb[c] as f64;
                    }
                }
                let gii = product_integral(li.axis, lam, li.axis, lam);
                let mut r = b;
                for (j, lj) in lobes.iter().enumerate() {
                    if j == i {
                        continue;
                    }
                    let gij = product_integral(li.axis, lam, lj.axis, lj.sharpness as f64);
                    for (rc, a) in r.iter_mut().zip(lj.amplitude) {
                        *rc -= gij * a as f64;
                    }
                }
                -r.iter().map(|x| x.max(0.0).powi(2)).sum::<f64>() / gii.max(1e-300)
            };
            let best = golden_min(l0.ln() - 8f64.ln(), l0.ln() + 8f64.ln(), 8, err);
            best.exp().clamp(1e-2, 1e7)
        })
        .collect()
}

impl SgRadiance {
    /// Fits `lobes` spherical Gaussians to `map` (see the module documentation).
    pub fn fit(map: &EnvMap, lobes: usize) -> Result<SgRadiance> {
        if lobes == 0 || lobes > MAX_LOBES {
            return Err(NenvError::InvalidArgument(format!(
                "spherical Gaussian lobe count {lobes} is outside 1..={MAX_LOBES}"
            )));
        }
        // The fit runs on the map at unit scale (a division by a power of two, exact) and the
        // result is scaled back, so it is the same fit whatever the map's absolute scale.
        let scale = map.unit_scale();
        let unit;
        let map = if scale == 1.0 {
            map
        } else {
            let inv = 1.0 / scale as f64;
            let px = map
                .pixels()
                .iter()
                .map(|p| p.map(|c| (c as f64 * inv) as f32))
                .collect();
            unit = EnvMap::new(map.width(), map.height(), px)?;
            &unit
        };
        let grid = Grid::of(map)?;
        let weights: Vec<f64> = grid
            .rgb
            .iter()
            .zip(&grid.d_omega)
            .map(|(rgb, da)| (luminance(*rgb).max(0.0) as f64).sqrt() * da)
            .collect();
        let (axes, spread) = kmeans(&grid, &weights, lobes, 12);
        // An empty or degenerate cluster gets the radius of a uniform layout.
        let uniform_r = (4.0 / lobes as f64).sqrt();
        let base: Vec<f64> = spread
            .iter()
            .map(|&r| {
                let r = if r > 1e-4 { r } else { uniform_r };
                let r = r.min(std::f64::consts::PI / 2.0);
                (2f64.ln() / (1.0 - r.cos())).clamp(1e-2, 1e6)
            })
            .collect();
        // The common factor is searched on a copy with the brightest pixels clamped, so that the
        // sun does not set the width of every lobe; each lobe's own width is refined below.
        let clamped = grid.clamped(0.995);
        let fit_with = |g: &Grid, log_f: f64| {
            let f = log_f.exp();
            let sharp: Vec<f64> = base.iter().map(|b| (b * f).clamp(1e-2, 1e7)).collect();
            let (lobes, err) = fit_amplitudes(g, &axes, &sharp);
            (lobes, err, sharp)
        };
        let best = golden_min(0.125f64.ln(), 8f64.ln(), 10, |x| fit_with(&clamped, x).1);
        let (mut lobes, _, _) = fit_with(&grid, best);
        // Each lobe's sharpness, with the others held: two passes, all lobes in parallel.
        for _ in 0..2 {
            let sharp = refine_sharpness(&grid, &lobes);
            lobes = fit_amplitudes(&grid, &axes, &sharp).0;
        }
        Ok(SgRadiance { lobes, scale })
    }

    /// A mixture from given lobes.
    pub fn from_lobes(lobes: Vec<Lobe>) -> SgRadiance {
        SgRadiance { lobes, scale: 1.0 }
    }

    /// The lobes with their amplitudes at the map's scale (saturated at `f32::MAX`, where a fit
    /// to a map near that limit passes it).
    pub fn lobes(&self) -> Vec<Lobe> {
        let s = self.scale as f64;
        self.lobes
            .iter()
            .map(|l| Lobe {
                amplitude: l
                    .amplitude
                    .map(|a| (a as f64 * s).min(f32::MAX as f64) as f32),
                ..*l
            })
            .collect()
    }

    /// The power of two the lobes' fitted amplitudes are multiplied by (see [`SgRadiance`]).
    pub fn scale(&self) -> f32 {
        self.scale
    }

    /// The same mixture divided by [`Self::scale`]: what a sampler of it tabulates, so that the
    /// densities do not depend on the map's absolute scale (neither overflow near `f32::MAX` nor
    /// lose digits in subnormal numbers).
    pub fn at_unit_scale(&self) -> SgRadiance {
        SgRadiance {
            lobes: self.lobes.clone(),
            scale: 1.0,
        }
    }

    /// Bytes of the parameters (axis, sharpness and RGB amplitude in float32: 28 per lobe).
    pub fn memory_bytes(&self) -> usize {
        self.lobes.len() * 7 * 4
    }

    /// The mixture at one direction (need not be normalized; zero or non-finite gives 0).
    pub fn eval_one(&self, d: Vec3) -> Vec3 {
        if !(d.is_finite() && d != Vec3::ZERO) {
            return Vec3::ZERO;
        }
        let d = d.normalize();
        let mut out = Vec3::ZERO;
        for l in &self.lobes {
            out += Vec3::from_array(l.amplitude) * l.value(d);
        }
        if self.scale == 1.0 {
            out
        } else {
            out * self.scale
        }
    }
}

impl EnvRadiance for SgRadiance {
    fn eval_into(&self, dirs: &[Vec3], out: &mut [Vec3]) -> Result<()> {
        crate::sampler::check_batch("sg", dirs.len(), &[out.len()])?;
        if dirs.len() >= PAR_MIN {
            out.par_iter_mut()
                .zip(dirs)
                .for_each(|(o, &d)| *o = self.eval_one(d));
        } else {
            for (o, &d) in out.iter_mut().zip(dirs) {
                *o = self.eval_one(d);
            }
        }
        Ok(())
    }

    fn memory_bytes(&self) -> Option<usize> {
        Some(Self::memory_bytes(self))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn product_integral_matches_quadrature() {
        let (m1, m2) = (Vec3::Y, Vec3::new(0.6, 0.8, 0.0));
        let (l1, l2) = (5.0, 12.0);
        let want = product_integral(m1, l1, m2, l2);
        let map = EnvMap::constant(1024, 512, [1.0; 3]).unwrap();
        let mut got = 0.0;
        for r in 0..512 {
            let da = pixel_solid_angle(r, 1024, 512);
            for c in 0..1024 {
                let d = dir_from_uv(pixel_centre_uv(r, c, 1024, 512));
                got += da
                    * ((l1 * (m1.dot(d) as f64 - 1.0)).exp()
                        * (l2 * (m2.dot(d) as f64 - 1.0)).exp());
            }
        }
        let _ = map;
        assert!((got - want).abs() < 1e-4 * want, "{got} {want}");
        // Coincident opposite axes: r = 0 branch.
        let w = product_integral(Vec3::Y, 1.0, -Vec3::Y, 1.0);
        assert!((w - 4.0 * std::f64::consts::PI * (-2f64).exp()).abs() < 1e-12);
    }

    #[test]
    fn nnls_solves_a_small_system_with_an_active_bound() {
        // G = I, b = (1, -2): a = (1, 0).
        let a = nnls(&[1.0, 0.0, 0.0, 1.0], &[1.0, -2.0], 2, 50);
        assert!((a[0] - 1.0).abs() < 1e-12 && a[1] == 0.0, "{a:?}");
        // G = [[2,1],[1,2]], b = (3,3): a = (1,1).
        let a = nnls(&[2.0, 1.0, 1.0, 2.0], &[3.0, 3.0], 2, 200);
        assert!(
            (a[0] - 1.0).abs() < 1e-6 && (a[1] - 1.0).abs() < 1e-6,
            "{a:?}"
        );
    }

    #[test]
    fn bad_lobe_counts_are_errors_and_output_is_non_negative() {
        let map = EnvMap::from_fn(64, 32, |r, c| [(r + c) as f32 * 0.1, 0.5, 0.0]).unwrap();
        assert!(SgRadiance::fit(&map, 0).is_err());
        assert!(SgRadiance::fit(&map, MAX_LOBES + 1).is_err());
        let sg = SgRadiance::fit(&map, 8).unwrap();
        assert_eq!(sg.lobes().len(), 8);
        assert_eq!(sg.memory_bytes(), 8 * 28);
        let dirs = fibonacci_directions(500);
        let v = sg.eval(&dirs).unwrap();
        assert!(v.iter().all(|x| x.min_element() >= 0.0 && x.is_finite()));
        assert_eq!(sg.eval(&[Vec3::ZERO]).unwrap()[0], Vec3::ZERO);
    }

    /// A map that is one spherical Gaussian (off-axis, coloured) is recovered by a one-lobe fit:
    /// axis, sharpness and amplitude.
    #[test]
    fn fitting_one_lobe_recovers_it() {
        let truth = Lobe {
            axis: Vec3::new(0.3, 0.5, -0.8).normalize(),
            sharpness: 20.0,
            amplitude: [3.0, 2.0, 1.0],
        };
        let (w, h) = (512, 256);
        let map = EnvMap::from_fn(w, h, |r, c| {
            let d = dir_from_uv(pixel_centre_uv(r, c, w, h));
            let g = truth.value(d);
            truth.amplitude.map(|a| a * g)
        })
        .unwrap();
        let fit = SgRadiance::fit(&map, 1).unwrap();
        let l = fit.lobes()[0];
        let angle = l.axis.dot(truth.axis).clamp(-1.0, 1.0).acos();
        assert!(angle < 0.01, "axis off by {angle} rad: {:?}", l.axis);
        assert!(
            (l.sharpness / truth.sharpness - 1.0).abs() < 0.05,
            "sharpness {}",
            l.sharpness
        );
        for ch in 0..3 {
            assert!(
                (l.amplitude[ch] / truth.amplitude[ch] - 1.0).abs() < 0.05,
                "amplitude {:?}",
                l.amplitude
            );
        }
    }
}
