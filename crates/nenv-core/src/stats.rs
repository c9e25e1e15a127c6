//! Statistical checks of samplers: quadrature of a density over the sphere and a chi-square
//! goodness-of-fit test of a sampler's samples against its own `pdf`.
//!
//! Both work on a grid of cells in texture space: `cols x rows` cells, cell `(i, j)` covering
//! `u in [j/cols, (j+1)/cols]`, `v in [i/rows, (i+1)/rows]` (the same layout as map pixels, see
//! [`crate::equirect`]). A cell's probability is the integral of `pdf_omega` over its solid angle,
//! computed in `(u, v)` with the Jacobian `2 pi^2 sin(theta)`:
//!
//! ```text
//! P(cell) = integral over the cell of pdf_omega(dir(u, v)) * 2 pi^2 sin(pi v) du dv
//! ```
//!
//! with `sub x sub` sub-cells per cell and an `order x order` Gauss-Legendre rule in each. For a
//! density that is constant per map pixel in `(u, v)` (the tabular samplers), a grid whose lines
//! include the pixel edges makes this exact up to rounding, for any order.
//!
//! The chi-square test follows the recipe of Mitsuba 3's `chi2.py` (own code): draw `N` samples,
//! bin them, compare with `N * P(cell)`, pool the cells whose expected count is below a threshold
//! (5) into one, and turn the statistic into a p-value with the regularized upper incomplete gamma
//! function. When several tests run together, compare each p-value with the Sidak-corrected level
//! [`sidak_level`] so that the whole family has the nominal false-alarm rate.

use crate::equirect::{dir_from_uv, pixel_of_uv, uv_from_dir, TWO_PI_SQ};
use crate::{EnvSampler, NenvError, Result};
use glam::{Vec2, Vec3};
use rand::{Rng, SeedableRng};
use std::f64::consts::PI;

/// Nodes (in `[0, 1]`) and weights (summing to 1) of the `n`-point Gauss-Legendre rule.
pub fn gauss_legendre(n: usize) -> (Vec<f64>, Vec<f64>) {
    let n = n.max(1);
    let mut nodes = vec![0.0; n];
    let mut weights = vec![0.0; n];
    for i in 0..n {
        // Newton's method on P_n from the classical first guess for the i-th root.
        let mut x = (PI * (i as f64 + 0.75) / (n as f64 + 0.5)).cos();
        let mut dp = 1.0;
        for _ in 0..100 {
            let (mut p0, mut p1) = (1.0, x);
            for k in 2..=n {
                let p2 = ((2 * k - 1) as f64 * x * p1 - (k - 1) as f64 * p0) / k as f64;
                p0 = p1;
                p1 = p2;
            }
            let pn = if n == 1 { x } else { p1 };
            let pn1 = if n == 1 { 1.0 } else { p0 };
            dp = n as f64 * (x * pn - pn1) / (x * x - 1.0);
            let step = pn / dp;
            x -= step;
            if step.abs() < 1e-16 {
                break;
            }
        }
        // Map [-1, 1] to [0, 1]: weights 2 / ((1 - x^2) P_n'(x)^2) on [-1, 1], halved.
        nodes[n - 1 - i] = 0.5 * (x + 1.0);
        weights[n - 1 - i] = 1.0 / ((1.0 - x * x) * dp * dp);
    }
    (nodes, weights)
}

/// How finely [`cell_integrals`] integrates each cell.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Quadrature {
    /// Sub-cells per cell along each axis.
    pub sub: usize,
    /// Gauss-Legendre nodes per sub-cell along each axis.
    pub order: usize,
}

impl Default for Quadrature {
    fn default() -> Self {
        Quadrature { sub: 2, order: 3 }
    }
}

/// Probability of each cell of a `cols x rows` texture-space grid under `sampler.pdf`, row-major
/// (see the module documentation). Their sum is the integral of the density over the sphere.
pub fn cell_integrals(
    sampler: &dyn EnvSampler,
    cols: usize,
    rows: usize,
    quad: Quadrature,
) -> Result<Vec<f64>> {
    if cols == 0 || rows == 0 {
        return Err(NenvError::InvalidArgument(format!(
            "quadrature grid {cols}x{rows} is empty"
        )));
    }
    let (nodes, weights) = gauss_legendre(quad.order);
    let sub = quad.sub.max(1);
    let per_axis = sub * nodes.len();
    // Positions (fraction of a cell) and weights of the points along one axis of one cell.
    let mut pos = Vec::with_capacity(per_axis);
    let mut wts = Vec::with_capacity(per_axis);
    for s in 0..sub {
        for (x, w) in nodes.iter().zip(&weights) {
            pos.push((s as f64 + x) / sub as f64);
            wts.push(w / sub as f64);
        }
    }
    let cell_area = 1.0 / (cols * rows) as f64;
    let mut out = vec![0.0; cols * rows];
    let mut dirs = Vec::with_capacity(cols * per_axis);
    let mut jac = Vec::with_capacity(cols * per_axis);
    for i in 0..rows {
        for (py, wy) in pos.iter().zip(&wts) {
            let v = (i as f64 + py) / rows as f64;
            let sin_t = (PI * v).sin();
            dirs.clear();
            jac.clear();
            for j in 0..cols {
                for (px, wx) in pos.iter().zip(&wts) {
                    let u = (j as f64 + px) / cols as f64;
                    dirs.push(dir_from_uv(Vec2::new(u as f32, v as f32)));
                    jac.push(wx * wy * TWO_PI_SQ * sin_t * cell_area);
                }
            }
            let pdf = sampler.pdf(&dirs)?;
            for (k, (p, w)) in pdf.iter().zip(&jac).enumerate() {
                out[i * cols + k / per_axis] += *p as f64 * w;
            }
        }
    }
    Ok(out)
}

/// Integral of `sampler.pdf` over the sphere on a `cols x rows` texture-space grid with an
/// `order x order` Gauss-Legendre rule per cell. Should be 1 for every sampler.
pub fn integrate_pdf_over_sphere(
    sampler: &dyn EnvSampler,
    cols: usize,
    rows: usize,
    order: usize,
) -> Result<f64> {
    let cells = cell_integrals(sampler, cols, rows, Quadrature { sub: 1, order })?;
    Ok(cells.iter().sum())
}

/// Natural log of the gamma function for `x > 0` (Lanczos approximation, g = 7, 9 terms).
pub fn ln_gamma(x: f64) -> f64 {
    const G: f64 = 7.0;
    const C: [f64; 9] = [
        0.999_999_999_999_809_9,
        676.520_368_121_885_1,
        -1_259.139_216_722_402_8,
        771.323_428_777_653_1,
        -176.615_029_162_140_6,
        12.507_343_278_686_905,
        -0.138_571_095_265_720_12,
        9.984_369_578_019_572e-6,
        1.505_632_735_149_311_6e-7,
    ];
    if x < 0.5 {
        // Reflection: Gamma(x) Gamma(1 - x) = pi / sin(pi x).
        return (PI / (PI * x).sin()).ln() - ln_gamma(1.0 - x);
    }
    let x = x - 1.0;
    let mut a = C[0];
    for (k, c) in C.iter().enumerate().skip(1) {
        a += c / (x + k as f64);
    }
    let t = x + G + 0.5;
    0.5 * (2.0 * PI).ln() + (x + 0.5) * t.ln() - t + a.ln()
}

/// Regularized upper incomplete gamma function `Q(a, x) = Gamma(a, x) / Gamma(a)`, `a > 0`,
/// `x >= 0`: the power series of `P = 1 - Q` below `x = a + 1`, a continued fraction (modified
/// Lentz) above it, both to about 1e-15 relative.
pub fn gamma_q(a: f64, x: f64) -> f64 {
    if a.is_nan() || a <= 0.0 || x.is_nan() {
        return f64::NAN;
    }
    if x <= 0.0 {
        return 1.0;
    }
    if x == f64::INFINITY {
        return 0.0;
    }
    let log_prefactor = -x + a * x.ln() - ln_gamma(a);
    if x < a + 1.0 {
        let mut term = 1.0 / a;
        let mut sum = term;
        for n in 1..1_000_000 {
            term *= x / (a + n as f64);
            sum += term;
            if term < sum * 1e-16 {
                break;
            }
        }
        (1.0 - sum * log_prefactor.exp()).clamp(0.0, 1.0)
    } else {
        const TINY: f64 = 1e-300;
        let mut b = x + 1.0 - a;
        let mut c = 1.0 / TINY;
        let mut d = 1.0 / b;
        let mut h = d;
        for i in 1..1_000_000 {
            let an = -(i as f64) * (i as f64 - a);
            b += 2.0;
            d = an * d + b;
            if d.abs() < TINY {
                d = TINY;
            }
            c = b + an / c;
            if c.abs() < TINY {
                c = TINY;
            }
            d = 1.0 / d;
            let delta = d * c;
            h *= delta;
            if (delta - 1.0).abs() < 1e-16 {
                break;
            }
        }
        (h * log_prefactor.exp()).clamp(0.0, 1.0)
    }
}

/// Probability that a chi-square variable with `dof` degrees of freedom exceeds `statistic`.
pub fn chi2_p_value(statistic: f64, dof: usize) -> f64 {
    if dof == 0 {
        return 1.0;
    }
    gamma_q(dof as f64 / 2.0, statistic / 2.0)
}

/// Per-test significance level that keeps the false-alarm rate of `tests` independent tests at
/// `alpha` (Sidak): `1 - (1 - alpha)^(1 / tests)`.
pub fn sidak_level(alpha: f64, tests: usize) -> f64 {
    1.0 - (1.0 - alpha).powf(1.0 / tests.max(1) as f64)
}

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
        chi2_p_value(statistic, dof)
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
    use crate::UniformSphere;

    #[test]
    fn gauss_legendre_integrates_polynomials_exactly() {
        for n in 1..=8 {
            let (x, w) = gauss_legendre(n);
            assert!((w.iter().sum::<f64>() - 1.0).abs() < 1e-14);
            // Exact for degree 2n - 1 on [0, 1]: integral of x^k is 1 / (k + 1).
            for k in 0..(2 * n) {
                let q: f64 = x.iter().zip(&w).map(|(x, w)| w * x.powi(k as i32)).sum();
                assert!(
                    (q - 1.0 / (k as f64 + 1.0)).abs() < 1e-13,
                    "n={n} k={k} {q}"
                );
            }
        }
    }

    #[test]
    fn ln_gamma_matches_factorials() {
        let mut fact = 1.0f64;
        for n in 1..30 {
            fact *= n as f64;
            // Gamma(n + 1) = n!
            assert!((ln_gamma(n as f64 + 1.0) - fact.ln()).abs() < 1e-12 * fact.ln().max(1.0));
        }
        assert!((ln_gamma(0.5) - PI.sqrt().ln()).abs() < 1e-13);
        assert!((ln_gamma(0.1) - 2.252_712_651_734_206).abs() < 1e-12);
    }

    #[test]
    fn gamma_q_matches_closed_forms() {
        for &x in &[0.0f64, 0.01, 0.5, 1.0, 2.0, 5.0, 20.0, 100.0] {
            // Q(1, x) = exp(-x); Q(2, x) = (1 + x) exp(-x).
            let e = (-x).exp();
            assert!((gamma_q(1.0, x) - e).abs() <= 1e-14 + 1e-12 * e, "{x}");
            assert!((gamma_q(2.0, x) - (1.0 + x) * e).abs() <= 1e-14 + 1e-12 * e);
        }
        // Q(1/2, x) = erfc(sqrt(x)); erfc(1) = 0.157299207050285.
        assert!((gamma_q(0.5, 1.0) - 0.157_299_207_050_285_1).abs() < 1e-13);
    }

    #[test]
    #[allow(clippy::excessive_precision)] // reference digits as printed by mpmath
    fn chi2_p_values_match_tables() {
        // Reference values from mpmath (30 digits), at the tabulated 5% and 1% points and in the tails.
        for &(x, dof, p) in &[
            (3.841_458_820_694_124, 1, 0.050_000_000_000_000_057),
            (18.307_038_053_275_146, 10, 0.050_000_000_000_000_007),
            (124.342_113_404_070_9, 100, 0.049_999_999_999_578_263),
            (135.806_723_492_457_6, 100, 0.009_999_999_505_040_281_8),
            (1_106.969_250_933_231, 1000, 0.009_999_857_072_646_850_1),
            (10_233.749_466_808, 10_000, 0.049_999_591_287_368_709),
            (40.0, 3, 1.065_509_033_425_586_1e-8),
        ] {
            let got = chi2_p_value(x, dof);
            assert!((got - p).abs() < 1e-9 * p, "dof {dof}: {got} vs {p}");
        }
        assert_eq!(chi2_p_value(0.0, 5), 1.0);
        assert!(chi2_p_value(1e6, 10) < 1e-300);
    }

    #[test]
    fn sidak_level_is_the_inverse_of_compounding() {
        let a = sidak_level(0.01, 20);
        assert!((1.0 - (1.0 - a).powi(20) - 0.01).abs() < 1e-15);
        assert!((sidak_level(0.05, 1) - 0.05).abs() < 1e-15);
    }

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
        let total = integrate_pdf_over_sphere(&s, 16, 8, 4).unwrap();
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
}
