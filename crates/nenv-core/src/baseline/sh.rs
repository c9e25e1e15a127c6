//! Spherical harmonics: a map projected onto the real SH basis up to a band count, evaluated as an
//! [`EnvRadiance`].
//!
//! - Basis: the real, orthonormal spherical harmonics `Y_lm` for `l < bands`, `-l <= m <= l`
//!   (`bands^2` functions; the paper's 1024 coefficients are 32 bands), in the project's angles
//!   (theta from +Y, `phi = 2 pi u`). The associated Legendre functions come from the usual
//!   normalized three-term recurrence in `cos(theta)`, stable far beyond the 64 bands accepted here.
//! - Projection: `c_lm = sum over pixels L(p) * integral of Y_lm over p`, the exact projection of
//!   the map read as constant over each pixel (the `phi` integrals in closed form, the `theta`
//!   integrals by 4-point Gauss-Legendre per row). It separates into rows (Legendre integrals) and
//!   columns (`cos(m phi)`, `sin(m phi)` sums), so a 1k map projects to 32 bands in a fraction of
//!   a second. A constant map has no energy above band 0, and a function that is band-limited to
//!   the chosen bands, sampled at the pixel centres, comes back up to the error of that sampling
//!   (tested).
//! - Ringing and negative values: a truncated expansion of a map with a sun rings (Gibbs), and the
//!   ripples go below zero. Nothing is windowed or damped (so the numbers are those of the plain
//!   projection, as in the paper's comparison); [`ShRadiance::eval`] clamps each channel at 0,
//!   because a renderer cannot use negative radiance. [`ShRadiance::eval_signed`] gives the raw
//!   expansion.

use crate::equirect::uv_from_dir;
use crate::{EnvMap, EnvRadiance, NenvError, Result};
use glam::Vec3;
use rayon::prelude::*;
use std::f64::consts::PI;

/// Largest band count accepted (4096 coefficients per channel).
pub const MAX_BANDS: usize = 64;

/// Batches at least this long are evaluated in parallel.
const PAR_MIN: usize = 2048;

/// A map's projection onto the first `bands` bands of the real spherical harmonics.
#[derive(Clone, Debug, PartialEq)]
pub struct ShRadiance {
    bands: usize,
    /// The Legendre recurrence's constants, computed once (see [`Recurrence`]).
    rec: Recurrence,
    /// RGB coefficients, ordered by `m >= 0` first: for each `m` in `0..bands`, for each `l` in
    /// `m..bands`, the cosine coefficient and (for `m > 0`) the sine coefficient. See [`Layout`].
    coeffs: Vec<[f32; 3]>,
    /// The power of two the coefficients are multiplied by (they are stored at the map's unit
    /// scale, see `EnvMap::unit_scale`): `coeffs * scale` is the expansion of the map.
    scale: f32,
}

/// Where the coefficient of `(l, m)` lives in [`ShRadiance`]'s array: grouped by `|m|`, so that
/// evaluation walks the array once per direction.
struct Layout {
    bands: usize,
}

impl Layout {
    /// Index of the first coefficient with this `|m|`.
    fn start(&self, m: usize) -> usize {
        // m = 0 holds `bands` cosine terms; each m > 0 holds 2 (bands - m) terms.
        if m == 0 {
            0
        } else {
            let b = self.bands;
            // bands + sum_{k=1}^{m-1} 2 (b - k)
            b + (m - 1) * (2 * b - m)
        }
    }

    fn len(&self) -> usize {
        self.bands * self.bands
    }
}

/// The normalized associated Legendre values `N_l^m(x)` for `0 <= m <= l < bands` at
/// `x = cos(theta)`, `s = sin(theta)`, written to `out` in the order `m` major, `l` minor (the
/// order of [`Layout`], one value per `(l, m)`). `N_l^m = sqrt((2l+1)/(4 pi) (l-m)!/(l+m)!) P_l^m`
/// without the Condon-Shortley phase.
fn legendre(bands: usize, x: f64, s: f64, out: &mut Vec<f64>) {
    out.clear();
    let mut pmm = 1.0 / (4.0 * PI).sqrt();
    for m in 0..bands {
        if m > 0 {
            pmm *= s * ((2 * m + 1) as f64 / (2 * m) as f64).sqrt();
        }
        out.push(pmm);
        if m + 1 < bands {
            let mut p_prev = pmm;
            let mut p = x * ((2 * m + 3) as f64).sqrt() * pmm;
            out.push(p);
            for l in (m + 2)..bands {
                let (lf, mf) = (l as f64, m as f64);
                let a = ((4.0 * lf * lf - 1.0) / (lf * lf - mf * mf)).sqrt();
                let b = (((lf - 1.0) * (lf - 1.0) - mf * mf)
                    / (4.0 * (lf - 1.0) * (lf - 1.0) - 1.0))
                    .sqrt();
                let next = a * (x * p - b * p_prev);
                p_prev = p;
                p = next;
                out.push(p);
            }
        }
    }
}

/// The constants of the normalized Legendre recurrence for one band count:
/// `N_m^m = diag[m] sin(theta) N_{m-1}^{m-1}`, `N_{m+1}^m = first[m] cos(theta) N_m^m`,
/// `N_l^m = a (cos(theta) N_{l-1}^m - b N_{l-2}^m)` with `(a, b) = step[...]` for `l >= m + 2`,
/// in the order `m` major, `l` minor.
#[derive(Clone, Debug, PartialEq)]
struct Recurrence {
    diag: Vec<f64>,
    first: Vec<f64>,
    step: Vec<(f64, f64)>,
}

impl Recurrence {
    fn new(bands: usize) -> Recurrence {
        let mut r = Recurrence {
            diag: Vec::with_capacity(bands),
            first: Vec::with_capacity(bands),
            step: Vec::new(),
        };
        for m in 0..bands {
            r.diag.push(if m == 0 {
                1.0
            } else {
                ((2 * m + 1) as f64 / (2 * m) as f64).sqrt()
            });
            r.first.push(((2 * m + 3) as f64).sqrt());
            for l in (m + 2)..bands {
                let (lf, mf) = (l as f64, m as f64);
                let a = ((4.0 * lf * lf - 1.0) / (lf * lf - mf * mf)).sqrt();
                let b = (((lf - 1.0) * (lf - 1.0) - mf * mf)
                    / (4.0 * (lf - 1.0) * (lf - 1.0) - 1.0))
                    .sqrt();
                r.step.push((a, b));
            }
        }
        r
    }
}

fn check_bands(bands: usize) -> Result<()> {
    if bands == 0 || bands > MAX_BANDS {
        return Err(NenvError::InvalidArgument(format!(
            "spherical harmonics band count {bands} is outside 1..={MAX_BANDS}"
        )));
    }
    Ok(())
}

impl ShRadiance {
    /// Projects `map` onto `bands` bands (`bands^2` coefficients per channel) by pixel quadrature.
    pub fn project(map: &EnvMap, bands: usize) -> Result<ShRadiance> {
        check_bands(bands)?;
        let (w, h) = (map.width(), map.height());
        let layout = Layout { bands };
        // cos(m phi_j), sin(m phi_j) at the column centres.
        let trig: Vec<(Vec<f64>, Vec<f64>)> = (0..bands)
            .map(|m| {
                (0..w)
                    .map(|j| {
                        let phi = 2.0 * PI * (j as f64 + 0.5) / w as f64;
                        ((m as f64 * phi).cos(), (m as f64 * phi).sin())
                    })
                    .unzip()
            })
            .collect();
        let sqrt2 = 2f64.sqrt();
        let d_phi = 2.0 * PI / w as f64;
        // Exact integral of cos(m phi) over a column, relative to d_phi * cos(m phi_centre).
        let sinc: Vec<f64> = (0..bands)
            .map(|m| {
                let x = 0.5 * m as f64 * d_phi;
                if x == 0.0 {
                    1.0
                } else {
                    x.sin() / x
                }
            })
            .collect();
        let (gl_x, gl_w) = crate::stats::gauss_legendre(4);
        let rows: Vec<Vec<[f64; 3]>> = (0..h)
            .into_par_iter()
            .map(|i| {
                // integral over the row of N_l^m(cos theta) sin(theta) d theta, per (l, m).
                let (t0, t1) = (PI * i as f64 / h as f64, PI * (i + 1) as f64 / h as f64);
                let mut p = vec![0.0f64; bands * (bands + 1) / 2];
                let mut tmp = Vec::with_capacity(p.len());
                for (x, wx) in gl_x.iter().zip(&gl_w) {
                    let theta = t0 + x * (t1 - t0);
                    let (s, c) = theta.sin_cos();
                    legendre(bands, c, s, &mut tmp);
                    let wt = wx * (t1 - t0) * s;
                    for (a, b) in p.iter_mut().zip(&tmp) {
                        *a += wt * b;
                    }
                }
                let row = &map.pixels()[i * w..(i + 1) * w];
                let mut acc = vec![[0.0f64; 3]; layout.len()];
                let mut k = 0; // index into p
                for (m, (cos_m, sin_m)) in trig.iter().enumerate() {
                    let (mut c, mut sn) = ([0.0f64; 3], [0.0f64; 3]);
                    for ((px, cm), sm) in row.iter().zip(cos_m).zip(sin_m) {
                        for ch in 0..3 {
                            c[ch] += px[ch] as f64 * cm;
                            sn[ch] += px[ch] as f64 * sm;
                        }
                    }
                    let scale = d_phi * sinc[m] * if m == 0 { 1.0 } else { sqrt2 };
                    let start = layout.start(m);
                    for l in m..bands {
                        let pl = p[k] * scale;
                        k += 1;
                        let idx = if m == 0 {
                            start + l
                        } else {
                            start + 2 * (l - m)
                        };
                        for ch in 0..3 {
                            acc[idx][ch] += pl * c[ch];
                            if m > 0 {
                                acc[idx + 1][ch] += pl * sn[ch];
                            }
                        }
                    }
                }
                acc
            })
            .collect();
        let mut total = vec![[0.0f64; 3]; layout.len()];
        for r in &rows {
            for (t, a) in total.iter_mut().zip(r) {
                for ch in 0..3 {
                    t[ch] += a[ch];
                }
            }
        }
        // Stored at unit scale: a division by a power of two, exact for an ordinary map, and the
        // coefficients of a map near f32::MAX (4 pi times its values) do not overflow.
        let scale = map.unit_scale();
        let inv = 1.0 / scale as f64;
        Ok(ShRadiance {
            bands,
            rec: Recurrence::new(bands),
            coeffs: total.iter().map(|c| c.map(|x| (x * inv) as f32)).collect(),
            scale,
        })
    }

    /// The same expansion divided by its scale (a power of two near the map's largest value):
    /// what a sampler of it tabulates, so that the densities do not depend on the map's absolute
    /// scale.
    pub fn at_unit_scale(&self) -> ShRadiance {
        ShRadiance {
            scale: 1.0,
            ..self.clone()
        }
    }

    /// The band count.
    pub fn bands(&self) -> usize {
        self.bands
    }

    /// Coefficients per channel (`bands^2`).
    pub fn coefficient_count(&self) -> usize {
        self.coeffs.len()
    }

    /// Bytes of the coefficients (float32 RGB).
    pub fn memory_bytes(&self) -> usize {
        self.coeffs.len() * std::mem::size_of::<[f32; 3]>()
    }

    /// The coefficient of `Y_lm` (`-l <= m <= l < bands`), RGB.
    pub fn coefficient(&self, l: usize, m: i64) -> [f32; 3] {
        let layout = Layout { bands: self.bands };
        let am = m.unsigned_abs() as usize;
        assert!(l < self.bands && am <= l, "no SH coefficient ({l}, {m})");
        let c = if am == 0 {
            self.coeffs[l]
        } else {
            self.coeffs[layout.start(am) + 2 * (l - am) + usize::from(m < 0)]
        };
        c.map(|x| (x as f64 * self.scale as f64) as f32)
    }

    /// The expansion at a direction, without clamping (NaN-free; a zero or non-finite direction
    /// gives 0).
    pub fn eval_signed_one(&self, d: Vec3) -> Vec3 {
        if !(d.is_finite() && d != Vec3::ZERO) {
            return Vec3::ZERO;
        }
        let uv = uv_from_dir(d);
        let theta = PI * uv.y as f64;
        let phi = 2.0 * PI * uv.x as f64;
        let (s, x) = theta.sin_cos();
        let bands = self.bands;
        let rec = &self.rec;
        let (sp, cp) = phi.sin_cos();
        let mut out = [0.0f64; 3];
        let mut pmm = 1.0 / (4.0 * PI).sqrt();
        // cos(m phi), sin(m phi) by the angle-addition recurrence.
        let (mut cm, mut sm) = (1.0f64, 0.0f64);
        let sqrt2 = 2f64.sqrt();
        let mut k = 0;
        let mut st = 0;
        for m in 0..bands {
            if m > 0 {
                pmm *= s * rec.diag[m];
                let c2 = cm * cp - sm * sp;
                sm = sm * cp + cm * sp;
                cm = c2;
            }
            // sum_l N_l^m c_lm (cos part) and s_lm (sin part), walking l upward.
            let (mut a, mut b) = ([0.0f64; 3], [0.0f64; 3]);
            let mut p_prev = 0.0;
            let mut p = pmm;
            for l in m..bands {
                if l == m + 1 {
                    p_prev = p;
                    p = x * rec.first[m] * pmm;
                } else if l > m + 1 {
                    let (ra, rb) = rec.step[st];
                    st += 1;
                    let next = ra * (x * p - rb * p_prev);
                    p_prev = p;
                    p = next;
                }
                if m == 0 {
                    let c = self.coeffs[k];
                    k += 1;
                    for ch in 0..3 {
                        a[ch] += p * c[ch] as f64;
                    }
                } else {
                    let c = self.coeffs[k];
                    let sn = self.coeffs[k + 1];
                    k += 2;
                    for ch in 0..3 {
                        a[ch] += p * c[ch] as f64;
                        b[ch] += p * sn[ch] as f64;
                    }
                }
            }
            if m == 0 {
                for ch in 0..3 {
                    out[ch] += a[ch];
                }
            } else {
                for ch in 0..3 {
                    out[ch] += sqrt2 * (cm * a[ch] + sm * b[ch]);
                }
            }
        }
        let k = self.scale as f64;
        Vec3::new(
            (out[0] * k) as f32,
            (out[1] * k) as f32,
            (out[2] * k) as f32,
        )
    }

    /// The raw expansion at each direction (may be negative: see the module documentation).
    pub fn eval_signed(&self, dirs: &[Vec3]) -> Vec<Vec3> {
        if dirs.len() >= PAR_MIN {
            dirs.par_iter().map(|&d| self.eval_signed_one(d)).collect()
        } else {
            dirs.iter().map(|&d| self.eval_signed_one(d)).collect()
        }
    }
}

impl EnvRadiance for ShRadiance {
    /// The expansion, each channel clamped at 0.
    fn eval_into(&self, dirs: &[Vec3], out: &mut [Vec3]) -> Result<()> {
        crate::sampler::check_batch("sh", dirs.len(), &[out.len()])?;
        let one = |d: Vec3| self.eval_signed_one(d).max(Vec3::ZERO);
        if dirs.len() >= PAR_MIN {
            out.par_iter_mut().zip(dirs).for_each(|(o, &d)| *o = one(d));
        } else {
            for (o, &d) in out.iter_mut().zip(dirs) {
                *o = one(d);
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
    use crate::equirect::{dir_from_uv, pixel_centre_uv};

    /// Orthonormality of the basis, by a fine Gauss-Legendre x uniform quadrature: the unit
    /// coefficient of each basis function projects back to itself.
    #[test]
    fn basis_is_orthonormal() {
        let bands = 6;
        let (nodes, weights) = crate::stats::gauss_legendre(24);
        let nphi = 48;
        let n = bands * bands;
        let mut gram = vec![0.0f64; n * n];
        let unit = |i: usize| {
            let mut s = ShRadiance {
                bands,
                rec: Recurrence::new(bands),
                coeffs: vec![[0.0; 3]; n],
                scale: 1.0,
            };
            s.coeffs[i] = [1.0; 3];
            s
        };
        let basis: Vec<ShRadiance> = (0..n).map(unit).collect();
        for (x, wx) in nodes.iter().zip(&weights) {
            // x in [0, 1] -> cos(theta) in [-1, 1].
            let ct = 2.0 * x - 1.0;
            let theta = ct.acos();
            for j in 0..nphi {
                let phi = 2.0 * PI * (j as f64 + 0.5) / nphi as f64;
                let d = dir_from_uv(glam::Vec2::new(
                    (phi / (2.0 * PI)) as f32,
                    (theta / PI) as f32,
                ));
                let vals: Vec<f64> = basis
                    .iter()
                    .map(|b| b.eval_signed_one(d).x as f64)
                    .collect();
                let wgt = 2.0 * wx * 2.0 * PI / nphi as f64;
                for a in 0..n {
                    for b in 0..n {
                        gram[a * n + b] += wgt * vals[a] * vals[b];
                    }
                }
            }
        }
        for a in 0..n {
            for b in 0..n {
                let want = if a == b { 1.0 } else { 0.0 };
                assert!(
                    (gram[a * n + b] - want).abs() < 1e-5,
                    "<Y{a}, Y{b}> = {}",
                    gram[a * n + b]
                );
            }
        }
    }

    #[test]
    fn bad_band_counts_are_errors() {
        let map = EnvMap::constant(8, 4, [1.0; 3]).unwrap();
        assert!(ShRadiance::project(&map, 0).is_err());
        assert!(ShRadiance::project(&map, MAX_BANDS + 1).is_err());
    }

    #[test]
    fn a_constant_map_is_band_zero_only_and_negative_lobes_clamp() {
        let map = EnvMap::constant(64, 32, [2.0, 1.0, 0.5]).unwrap();
        let sh = ShRadiance::project(&map, 4).unwrap();
        let y00 = 1.0 / (4.0 * PI).sqrt();
        let c = sh.coefficient(0, 0);
        // integral of 2 * Y00 over the sphere = 2 * 4 pi * Y00.
        assert!((c[0] as f64 - 2.0 * 4.0 * PI * y00).abs() < 1e-4, "{c:?}");
        for l in 1..4 {
            for m in -(l as i64)..=(l as i64) {
                let c = sh.coefficient(l, m)[0];
                assert!(c.abs() < 1e-5, "({l},{m}) {c}");
            }
        }
        let d = dir_from_uv(pixel_centre_uv(3, 5, 64, 32));
        assert!((sh.eval(&[d]).unwrap()[0] - Vec3::new(2.0, 1.0, 0.5)).length() < 1e-4);
        // A map that is bright in one half: the truncated expansion dips below 0 somewhere, and
        // eval clamps there.
        let half =
            EnvMap::from_fn(64, 32, |_, c| if c < 8 { [10.0; 3] } else { [0.0; 3] }).unwrap();
        let sh = ShRadiance::project(&half, 6).unwrap();
        let dirs: Vec<Vec3> = (0..32)
            .flat_map(|r| (0..64).map(move |c| dir_from_uv(pixel_centre_uv(r, c, 64, 32))))
            .collect();
        let raw = sh.eval_signed(&dirs);
        assert!(raw.iter().any(|v| v.x < -1e-3));
        assert!(sh
            .eval(&dirs)
            .unwrap()
            .iter()
            .all(|v| v.min_element() >= 0.0));
        assert_eq!(
            sh.eval(&[Vec3::ZERO, Vec3::NAN]).unwrap(),
            vec![Vec3::ZERO; 2]
        );
    }

    /// A function that is exactly band-limited (random coefficients up to 5 bands), sampled at
    /// the pixel centres of a 512x256 map, projects back to its coefficients and reproduces its
    /// values.
    #[test]
    fn a_band_limited_function_is_reproduced() {
        use rand::{Rng, SeedableRng};
        let bands = 5;
        let mut rng = rand_pcg::Pcg64::seed_from_u64(7);
        let truth = ShRadiance {
            bands,
            rec: Recurrence::new(bands),
            coeffs: (0..bands * bands)
                .map(|_| {
                    [
                        rng.random_range(-1.0..1.0),
                        rng.random_range(-1.0..1.0),
                        0.5,
                    ]
                })
                .collect(),
            scale: 1.0,
        };
        let (w, h) = (512, 256);
        let dirs: Vec<Vec3> = (0..h)
            .flat_map(|r| (0..w).map(move |c| dir_from_uv(pixel_centre_uv(r, c, w, h))))
            .collect();
        let vals = truth.eval_signed(&dirs);
        let map = EnvMap::new(w, h, vals.iter().map(|v| v.to_array()).collect()).unwrap();
        let got = ShRadiance::project(&map, bands).unwrap();
        for l in 0..bands {
            for m in -(l as i64)..=(l as i64) {
                let (a, b) = (got.coefficient(l, m), truth.coefficient(l, m));
                for ch in 0..3 {
                    assert!((a[ch] - b[ch]).abs() < 2e-4, "({l},{m}) {a:?} vs {b:?}");
                }
            }
        }
        let back = got.eval_signed(&dirs);
        let worst = back
            .iter()
            .zip(&vals)
            .map(|(a, b)| (*a - *b).abs().max_element())
            .fold(0.0f32, f32::max);
        assert!(worst < 1e-3, "largest difference {worst}");
        // Projecting onto more bands than the function has leaves the extra bands empty.
        let more = ShRadiance::project(&map, bands + 2).unwrap();
        for l in bands..bands + 2 {
            for m in -(l as i64)..=(l as i64) {
                assert!(more.coefficient(l, m)[0].abs() < 2e-4, "({l},{m})");
            }
        }
    }
}
