//! Special functions behind the chi-square test: log-gamma, the regularized upper incomplete gamma
//! function, chi-square p-values and the Sidak level of a family of tests.

use crate::{NenvError, Result};
use std::f64::consts::PI;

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
///
/// Fails for `dof = 0`: a test without degrees of freedom (all cells pooled into one, because the
/// grid has one cell or too few samples fall in each) cannot reject any sampler, so it must not
/// pass as if it had.
pub fn chi2_p_value(statistic: f64, dof: usize) -> Result<f64> {
    if dof == 0 {
        return Err(NenvError::InvalidArgument(
            "a chi-square test with 0 degrees of freedom cannot reject anything \
             (too few samples for the grid, or a grid of one cell)"
                .into(),
        ));
    }
    Ok(gamma_q(dof as f64 / 2.0, statistic / 2.0))
}

/// Per-test significance level that keeps the false-alarm rate of `tests` independent tests at
/// `alpha` (Sidak): `1 - (1 - alpha)^(1 / tests)`.
pub fn sidak_level(alpha: f64, tests: usize) -> f64 {
    1.0 - (1.0 - alpha).powf(1.0 / tests.max(1) as f64)
}

#[cfg(test)]
mod tests {
    use super::*;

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
            let got = chi2_p_value(x, dof).unwrap();
            assert!((got - p).abs() < 1e-9 * p, "dof {dof}: {got} vs {p}");
        }
        assert_eq!(chi2_p_value(0.0, 5).unwrap(), 1.0);
        assert!(chi2_p_value(1e6, 10).unwrap() < 1e-300);
        // No degrees of freedom: an error that says why, never a p-value of 1.
        let e = chi2_p_value(0.0, 0).unwrap_err().to_string();
        assert!(
            e.contains("0 degrees of freedom") && e.contains("too few samples"),
            "{e}"
        );
    }
    #[test]
    fn sidak_level_is_the_inverse_of_compounding() {
        let a = sidak_level(0.01, 20);
        assert!((1.0 - (1.0 - a).powi(20) - 0.01).abs() < 1e-15);
        assert!((sidak_level(0.05, 1) - 0.05).abs() < 1e-15);
    }
}
