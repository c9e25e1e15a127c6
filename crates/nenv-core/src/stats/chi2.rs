//! The chi-square goodness-of-fit test of a sampler's samples against its own `pdf`.
//!
//! It follows the recipe of Mitsuba 3's `chi2.py` (own code): draw `N` samples, bin them on a
//! texture-space grid, compare with `N * P(cell)` ([`super::cell_integrals`]), pool the cells whose
//! expected count is below a threshold (5) into one, and turn the statistic into a p-value with the
//! regularized upper incomplete gamma function. A test left with no degrees of freedom after
//! pooling (too few samples for the grid) is an error, not a pass. When several tests run
//! together, compare each p-value with the Sidak-corrected level [`super::sidak_level`] so that the
//! whole family has the nominal false-alarm rate.

use super::quadrature::{cell_integrals, Quadrature};
use super::special::{chi2_p_value, sidak_level};
use crate::equirect::{pixel_of_uv, uv_from_dir};
use crate::{EnvSampler, NenvError, Result};
use glam::{Vec2, Vec3};
use rand::{Rng, SeedableRng};

/// Settings of [`chi2_test`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Chi2Config {
    /// Grid cells along u (phi).
    pub cols: usize,
    /// Grid cells along v (theta).
    pub rows: usize,
    /// Number of samples drawn.
    pub samples: usize,
    /// Seed of the uniform points (PCG-64).
    pub seed: u64,
    /// Quadrature of the expected counts.
    pub quad: Quadrature,
    /// Cells expecting fewer samples than this are pooled.
    pub min_expected: f64,
}

impl Default for Chi2Config {
    fn default() -> Self {
        Chi2Config {
            cols: 64,
            rows: 32,
            samples: 100_000,
            seed: 1,
            quad: Quadrature::default(),
            min_expected: 5.0,
        }
    }
}

/// Outcome of [`chi2_test`].
#[derive(Clone, Debug, PartialEq)]
pub struct Chi2Result {
    /// The chi-square statistic after pooling.
    pub statistic: f64,
    /// Degrees of freedom (cells after pooling, minus one).
    pub dof: usize,
    /// `P(X >= statistic)` for a chi-square `X` with `dof` degrees of freedom; 0 when a sample fell
    /// into a cell of zero expected count.
    pub p_value: f64,
    /// Cells merged into the pooled cell.
    pub pooled_cells: usize,
    /// Sum of the cell probabilities (the integral of the pdf; should be 1).
    pub pdf_integral: f64,
    /// Samples with a non-unit or non-finite direction or a non-finite or non-positive density.
    pub invalid_samples: usize,
    /// Samples inside cells whose expected count is exactly zero.
    pub samples_in_empty_cells: usize,
    /// Observed counts per cell, row-major.
    pub observed: Vec<f64>,
    /// Expected counts per cell, row-major.
    pub expected: Vec<f64>,
}

impl Chi2Result {
    /// Whether the test passes at family significance `alpha` among `tests` tests (Sidak), with
    /// every sample valid.
    pub fn passes(&self, alpha: f64, tests: usize) -> bool {
        self.invalid_samples == 0 && self.p_value >= sidak_level(alpha, tests)
    }
}

impl std::fmt::Display for Chi2Result {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "chi2 = {:.3}, dof = {}, p = {:.3e}, pooled {} cells, pdf integral {:.6}, \
             {} invalid samples, {} samples in empty cells",
            self.statistic,
            self.dof,
            self.p_value,
            self.pooled_cells,
            self.pdf_integral,
            self.invalid_samples,
            self.samples_in_empty_cells
        )
    }
}

/// Uniform points of `[0, 1)^2` from a seeded PCG-64 generator (the points [`chi2_test`] uses).
pub fn uniform_points(n: usize, seed: u64) -> Vec<Vec2> {
    let mut rng = rand_pcg::Pcg64::seed_from_u64(seed);
    (0..n)
        .map(|_| Vec2::new(rng.random::<f32>(), rng.random::<f32>()))
        .collect()
}

/// Whether a sampled direction and density are usable: unit length (1e-4), finite, pdf > 0.
pub fn valid_sample(d: Vec3, pdf: f32) -> bool {
    d.is_finite() && (d.length() - 1.0).abs() <= 1e-4 && pdf.is_finite() && pdf > 0.0
}

/// Chi-square goodness-of-fit test of `sampler.sample` against `sampler.pdf`.
pub fn chi2_test(sampler: &dyn EnvSampler, cfg: &Chi2Config) -> Result<Chi2Result> {
    let points = uniform_points(cfg.samples, cfg.seed);
    let mut dirs = Vec::with_capacity(cfg.samples);
    let mut invalid = 0;
    for chunk in points.chunks(1 << 16) {
        let s = sampler.sample(chunk)?;
        for (d, p) in s.dirs.iter().zip(&s.pdf) {
            if valid_sample(*d, *p) {
                dirs.push(*d);
            } else {
                invalid += 1;
            }
        }
    }
    let mut result = chi2_test_dirs(sampler, &dirs, cfg.samples, cfg)?;
    result.invalid_samples += invalid;
    Ok(result)
}

/// The chi-square test for directions drawn elsewhere: `dirs` are the valid samples out of
/// `drawn` draws (the difference counts as invalid samples).
pub fn chi2_test_dirs(
    sampler: &dyn EnvSampler,
    dirs: &[Vec3],
    drawn: usize,
    cfg: &Chi2Config,
) -> Result<Chi2Result> {
    let probs = cell_integrals(sampler, cfg.cols, cfg.rows, cfg.quad)?;
    let pdf_integral: f64 = probs.iter().sum();
    let expected: Vec<f64> = probs.iter().map(|p| p * drawn as f64).collect();
    let mut observed = vec![0.0; cfg.cols * cfg.rows];
    for &d in dirs {
        let (i, j) = pixel_of_uv(uv_from_dir(d), cfg.cols, cfg.rows);
        observed[i * cfg.cols + j] += 1.0;
    }
    let (statistic, dof, pooled_cells, in_empty) =
        pooled_statistic(&observed, &expected, cfg.min_expected);
    let p_value = if in_empty > 0 {
        0.0
    } else {
        chi2_p_value(statistic, dof).map_err(|_| {
            NenvError::InvalidArgument(format!(
                "chi-square test of `{}`: 0 degrees of freedom after pooling the cells that \
                 expect fewer than {} samples ({drawn} samples over {}x{} cells): too few \
                 samples for the grid",
                sampler.name(),
                cfg.min_expected,
                cfg.cols,
                cfg.rows
            ))
        })?
    };
    Ok(Chi2Result {
        statistic,
        dof,
        p_value,
        pooled_cells,
        pdf_integral,
        invalid_samples: drawn.saturating_sub(dirs.len()),
        samples_in_empty_cells: in_empty,
        observed,
        expected,
    })
}

/// Chi-square statistic with small cells pooled: every cell expecting less than `min_expected`
/// goes into one pool; if the pool is still below `min_expected`, the next smallest cells join it.
/// Returns `(statistic, dof, pooled cells, samples in cells of zero expectation)`.
pub fn pooled_statistic(
    observed: &[f64],
    expected: &[f64],
    min_expected: f64,
) -> (f64, usize, usize, usize) {
    let mut order: Vec<usize> = (0..expected.len()).collect();
    order.sort_by(|&a, &b| expected[a].total_cmp(&expected[b]));
    let mut in_empty = 0usize;
    let (mut pool_obs, mut pool_exp, mut pooled) = (0.0, 0.0, 0usize);
    let (mut stat, mut cells) = (0.0, 0usize);
    for &k in &order {
        let (o, e) = (observed[k], expected[k]);
        if e <= 0.0 {
            in_empty += o as usize;
            continue;
        }
        if e < min_expected || (pooled > 0 && pool_exp < min_expected) {
            pool_obs += o;
            pool_exp += e;
            pooled += 1;
        } else {
            stat += (o - e) * (o - e) / e;
            cells += 1;
        }
    }
    if pooled > 0 {
        stat += (pool_obs - pool_exp) * (pool_obs - pool_exp) / pool_exp;
        cells += 1;
    }
    (stat, cells.saturating_sub(1), pooled, in_empty)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::equirect::dir_from_uv;
    use crate::UniformSphere;

    #[test]
    fn pooling_merges_small_cells() {
        let exp = [1.0, 2.0, 2.5, 100.0, 100.0];
        let obs = [2.0, 1.0, 1.0, 110.0, 90.0];
        let (stat, dof, pooled, empty) = pooled_statistic(&obs, &exp, 5.0);
        // Pool of the three small cells: obs 4, exp 5.5; plus two cells of 100.
        let want = 2.25 / 5.5 + 1.0 + 1.0;
        assert!((stat - want).abs() < 1e-12, "{stat}");
        assert_eq!((dof, pooled, empty), (2, 3, 0));
        // A pool still below 5 takes in the next smallest cell.
        let exp = [1.0, 2.0, 1.5, 100.0, 100.0];
        let (stat, dof, pooled, _) = pooled_statistic(&obs, &exp, 5.0);
        let want = (114.0f64 - 104.5).powi(2) / 104.5 + 1.0;
        assert!((stat - want).abs() < 1e-12, "{stat}");
        assert_eq!((dof, pooled), (1, 4));
        let (_, _, _, empty) = pooled_statistic(&[3.0, 5.0], &[0.0, 8.0], 5.0);
        assert_eq!(empty, 3);
    }
    #[test]
    fn uniform_sphere_passes_and_integrates_to_one() {
        let s = UniformSphere;
        let total = crate::stats::integrate_pdf_over_sphere(&s, 16, 8, 4).unwrap();
        assert!((total - 1.0).abs() < 1e-6, "{total}");
        let r = chi2_test(&s, &Chi2Config::default()).unwrap();
        assert!(r.passes(0.01, 1), "{r}");
        assert!(r.dof > 1000, "{r}");
    }

    /// A sampler whose samples do not follow its pdf must fail: uniform in (u, v) instead of
    /// uniform on the sphere, with the uniform-sphere density.
    struct Wrong;
    impl EnvSampler for Wrong {
        fn name(&self) -> &str {
            "wrong"
        }
        fn sample_into(&self, u: &[Vec2], dirs: &mut [Vec3], pdf: &mut [f32]) -> Result<()> {
            for ((p, d), q) in u.iter().zip(dirs.iter_mut()).zip(pdf.iter_mut()) {
                *d = dir_from_uv(*p);
                *q = 1.0 / (4.0 * std::f32::consts::PI);
            }
            Ok(())
        }
        fn pdf_into(&self, d: &[Vec3], pdf: &mut [f32]) -> Result<()> {
            UniformSphere.pdf_into(d, pdf)
        }
    }
    #[test]
    fn a_wrong_sampler_fails() {
        let cfg = Chi2Config {
            samples: 20_000,
            ..Chi2Config::default()
        };
        let r = chi2_test(&Wrong, &cfg).unwrap();
        assert!(!r.passes(0.01, 1), "{r}");
        assert!(r.p_value < 1e-20, "{r}");
    }

    #[test]
    fn a_wrong_sampler_on_a_tiny_grid_fails_with_a_reason() {
        // One cell, or too few samples for every cell to expect 5: nothing left to test. This
        // used to pass with p = 1 whatever the sampler did.
        for (cols, rows, samples) in [(1, 1, 20_000), (4, 2, 30)] {
            let cfg = Chi2Config {
                cols,
                rows,
                samples,
                ..Chi2Config::default()
            };
            let e = chi2_test(&Wrong, &cfg).unwrap_err().to_string();
            assert!(
                e.contains("wrong") && e.contains("0 degrees of freedom") && e.contains("too few"),
                "{cols}x{rows}: {e}"
            );
        }
        // With enough samples for a small grid (four bands of theta), the same sampler is caught.
        let cfg = Chi2Config {
            cols: 1,
            rows: 4,
            samples: 20_000,
            ..Chi2Config::default()
        };
        let r = chi2_test(&Wrong, &cfg).unwrap();
        assert!(r.dof == 3 && !r.passes(0.01, 1), "{r}");
    }
}
