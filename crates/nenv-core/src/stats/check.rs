//! The one contract check of a sampler ([`check_sampler`]), run by every sampler's tests, so that a
//! new method gets the same checks as the others by calling it once per map.
//!
//! It checks, on one sampler:
//! 1. the density integrates to one over the sphere (quadrature on the test grid);
//! 2. every sample is valid (unit, finite, positive density), also for points on the edges and
//!    corners of the unit square and for NaN / infinite / out-of-range points;
//! 3. the density returned with each sample is `pdf(direction)`, bit for bit by default;
//! 4. `pdf` is 0 for zero and non-finite directions;
//! 5. where the sampler inverts: `invert(sample(u)) == u` (away from the seam and the poles, where
//!    one direction has many preimages; for a sampler that takes several points to a direction,
//!    `sample(invert(d)) == d`), and `invert` is `None` for directions without density;
//! 6. the samples follow the density (chi-square test on the same grid).

use super::chi2::{chi2_test, uniform_points, valid_sample, Chi2Config, Chi2Result};
use super::quadrature::{cell_integrals, Quadrature};
use crate::{EnvSampler, Result};
use glam::{Vec2, Vec3};

/// Settings of [`check_sampler`].
#[derive(Clone, Debug, PartialEq)]
pub struct CheckConfig {
    /// Grid cells along u, for the integral and the chi-square test.
    pub cols: usize,
    /// Grid cells along v.
    pub rows: usize,
    /// Quadrature of each cell (choose one exact for the density: see [`super::quadrature`]).
    pub quad: Quadrature,
    /// Largest accepted `|integral - 1|`.
    pub integral_tol: f64,
    /// Samples drawn for the chi-square test.
    pub chi2_samples: usize,
    /// Seed of every set of uniform points.
    pub seed: u64,
    /// Family significance level of the chi-square tests, and the number of tests in the family
    /// (Sidak correction, [`super::sidak_level`]).
    pub alpha: f64,
    /// How many tests were run.
    pub tests: usize,
    /// Random points checked for validity, sample == pdf and inversion (edge points are added).
    pub points: usize,
    /// Largest accepted `|sample pdf - pdf(dir)| / pdf(dir)`; 0 means bit for bit.
    pub pdf_rel_tol: f32,
    /// Largest accepted round-trip error `|invert(sample(u)) - u|` (max norm).
    pub invert_tol: f32,
    /// The sampler takes several points to most directions (a mixture: the neural flow with its
    /// bright-texel table), so `invert` returns one preimage of many: the round trip is then
    /// checked in directions, `|sample(invert(sample(u))) - sample(u)| <= invert_tol` (length).
    pub invert_any_preimage: bool,
}

impl Default for CheckConfig {
    fn default() -> Self {
        CheckConfig {
            cols: 64,
            rows: 32,
            quad: Quadrature::default(),
            integral_tol: 1e-4,
            chi2_samples: 100_000,
            seed: 11,
            alpha: 0.01,
            tests: 1,
            points: 4000,
            pdf_rel_tol: 0.0,
            invert_tol: 1e-5,
            invert_any_preimage: false,
        }
    }
}

/// What [`check_sampler`] found. `failures` is empty when every property holds.
#[derive(Clone, Debug, PartialEq)]
pub struct CheckReport {
    /// Integral of the density over the sphere.
    pub integral: f64,
    /// Largest relative difference between a sample's density and `pdf` at its direction.
    pub worst_pdf_rel: f32,
    /// Largest inversion round-trip error (0 when the sampler does not invert).
    pub worst_invert: f32,
    /// The chi-square test.
    pub chi2: Chi2Result,
    /// One line per failed property (the first few cases of each).
    pub failures: Vec<String>,
}

impl CheckReport {
    /// True when every test passed.
    pub fn passed(&self) -> bool {
        self.failures.is_empty()
    }
}

impl std::fmt::Display for CheckReport {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "integral {:.6}, worst sample/pdf difference {:.2e}, worst invert error {:.2e}; {}",
            self.integral, self.worst_pdf_rel, self.worst_invert, self.chi2
        )?;
        for line in &self.failures {
            write!(f, "\n  FAILED: {line}")?;
        }
        Ok(())
    }
}

/// Points on the edges and corners of the unit square (exactly 0, 1 and 1 - 1 ulp among them).
pub fn edge_points() -> Vec<Vec2> {
    let below_one = 1.0 - f32::EPSILON / 2.0;
    let vals = [
        0.0,
        f32::MIN_POSITIVE,
        1e-7,
        0.25,
        0.5,
        0.75,
        below_one,
        1.0,
    ];
    vals.iter()
        .flat_map(|&x| vals.iter().map(move |&y| Vec2::new(x, y)))
        .collect()
}

/// Points outside the unit square or not finite (a sampler clamps them and takes NaN as 0).
fn wild_points() -> [Vec2; 5] {
    [
        Vec2::new(f32::NAN, 0.5),
        Vec2::new(0.5, f32::NAN),
        Vec2::new(f32::INFINITY, f32::NEG_INFINITY),
        Vec2::new(-3.0, 7.0),
        Vec2::NAN,
    ]
}

/// Records a failure, keeping the first few of each kind.
fn fail(
    failures: &mut Vec<String>,
    counts: &mut [usize],
    kind: usize,
    msg: impl FnOnce() -> String,
) {
    counts[kind] += 1;
    if counts[kind] <= 3 {
        failures.push(msg());
    }
}

/// Runs every check of the sampler contract on `sampler` (see the module documentation).
/// Errors are the sampler's own errors; failed properties are listed in the report.
pub fn check_sampler(sampler: &dyn EnvSampler, cfg: &CheckConfig) -> Result<CheckReport> {
    let mut failures = Vec::new();
    let mut counts = [0usize; 6];
    let name = sampler.name().to_string();

    // 1. The integral.
    let integral: f64 = cell_integrals(sampler, cfg.cols, cfg.rows, cfg.quad)?
        .iter()
        .sum();
    if (integral - 1.0).abs() > cfg.integral_tol || !integral.is_finite() {
        failures.push(format!(
            "{name}: the density integrates to {integral}, not 1 (tolerance {:e})",
            cfg.integral_tol
        ));
    }

    // 2. and 3. Valid samples whose density is pdf(direction).
    let mut u = uniform_points(cfg.points, cfg.seed.wrapping_add(1));
    u.extend(edge_points());
    let in_square = u.len();
    u.extend(wild_points());
    let out = sampler.sample(&u)?;
    let pdf = sampler.pdf(&out.dirs)?;
    let mut worst_pdf_rel = 0.0f32;
    for k in 0..u.len() {
        let (d, p, q) = (out.dirs[k], out.pdf[k], pdf[k]);
        if !valid_sample(d, p) {
            fail(&mut failures, &mut counts, 0, || {
                format!(
                    "{name}: u {} gives an invalid sample: direction {d}, pdf {p}",
                    u[k]
                )
            });
            continue;
        }
        let rel = if p.to_bits() == q.to_bits() {
            0.0
        } else {
            (p - q).abs() / q.abs().max(f32::MIN_POSITIVE)
        };
        worst_pdf_rel = worst_pdf_rel.max(rel);
        let same = if cfg.pdf_rel_tol == 0.0 {
            p.to_bits() == q.to_bits()
        } else {
            rel <= cfg.pdf_rel_tol
        };
        if !same {
            fail(&mut failures, &mut counts, 1, || {
                format!("{name}: u {} -> {d}: sample pdf {p} but pdf(dir) {q}", u[k])
            });
        }
    }

    // 4. No density without a direction.
    let bad_dirs = [
        Vec3::ZERO,
        Vec3::NAN,
        Vec3::new(f32::INFINITY, 0.0, 0.0),
        Vec3::new(0.0, f32::NAN, 1.0),
    ];
    let p = sampler.pdf(&bad_dirs)?;
    if p.iter().any(|&p| p != 0.0) {
        failures.push(format!(
            "{name}: pdf of zero / non-finite directions is {p:?}, not 0"
        ));
    }

    // 5. Inversion.
    let mut worst_invert = 0.0f32;
    if sampler.is_invertible() {
        let dirs = &out.dirs[..in_square];
        let back = sampler.invert(dirs)?;
        let again = if cfg.invert_any_preimage {
            let pre: Vec<Vec2> = back.iter().map(|b| b.unwrap_or(Vec2::ZERO)).collect();
            sampler.sample(&pre)?.dirs
        } else {
            Vec::new()
        };
        for k in 0..in_square {
            let d = dirs[k];
            let Some(b) = back[k] else {
                fail(&mut failures, &mut counts, 2, || {
                    format!(
                        "{name}: the sampled direction {d} (u {}) has no preimage",
                        u[k]
                    )
                });
                continue;
            };
            // Away from the seam and the poles, where one direction has many preimages.
            let err = if cfg.invert_any_preimage {
                (again[k] - d).length()
            } else if u[k].x >= 1.0 - 1e-6 || d.y.abs() >= 1.0 {
                0.0
            } else {
                (b - u[k]).abs().max_element()
            };
            worst_invert = worst_invert.max(err);
            if err.is_nan() || err > cfg.invert_tol {
                fail(&mut failures, &mut counts, 3, || {
                    format!("{name}: u {} -> {d} -> {b}: round-trip error {err:e}", u[k])
                });
            }
        }
        let none = sampler.invert(&bad_dirs)?;
        if none.iter().any(Option::is_some) {
            failures.push(format!(
                "{name}: invert of zero / non-finite directions is {none:?}, not None"
            ));
        }
    }

    // 6. The samples follow the density.
    let chi2 = chi2_test(
        sampler,
        &Chi2Config {
            cols: cfg.cols,
            rows: cfg.rows,
            samples: cfg.chi2_samples,
            seed: cfg.seed,
            quad: cfg.quad,
            ..Chi2Config::default()
        },
    )?;
    if !chi2.passes(cfg.alpha, cfg.tests) {
        failures.push(format!(
            "{name}: the samples do not follow the density (family level {} over {} tests): {chi2}",
            cfg.alpha, cfg.tests
        ));
    }
    Ok(CheckReport {
        integral,
        worst_pdf_rel,
        worst_invert,
        chi2,
        failures,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::UniformSphere;

    #[test]
    fn uniform_sphere_meets_the_contract() {
        let r = check_sampler(&UniformSphere, &CheckConfig::default()).unwrap();
        assert!(r.passed(), "{r}");
        assert!((r.integral - 1.0).abs() < 1e-6, "{r}");
    }

    /// A sampler that breaks one promise: its sampled densities are 1% too high.
    struct Overstated;
    impl EnvSampler for Overstated {
        fn name(&self) -> &str {
            "overstated"
        }
        fn sample_into(&self, u: &[Vec2], dirs: &mut [Vec3], pdf: &mut [f32]) -> Result<()> {
            UniformSphere.sample_into(u, dirs, pdf)?;
            pdf.iter_mut().for_each(|p| *p *= 1.01);
            Ok(())
        }
        fn pdf_into(&self, dirs: &[Vec3], pdf: &mut [f32]) -> Result<()> {
            UniformSphere.pdf_into(dirs, pdf)
        }
    }

    #[test]
    fn a_broken_promise_is_reported() {
        let cfg = CheckConfig {
            chi2_samples: 20_000,
            ..CheckConfig::default()
        };
        let r = check_sampler(&Overstated, &cfg).unwrap();
        assert!(!r.passed());
        assert!(r.failures[0].contains("sample pdf"), "{r}");
        // Within a stated tolerance it passes.
        let r = check_sampler(
            &Overstated,
            &CheckConfig {
                pdf_rel_tol: 0.02,
                ..cfg
            },
        )
        .unwrap();
        assert!(r.passed(), "{r}");
    }
}
