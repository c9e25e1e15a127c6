//! Statistical checks of samplers.
//!
//! - [`quadrature`]: Gauss-Legendre rules and the probability of each cell of a texture-space grid
//!   under a sampler's density (its integral over the sphere).
//! - [`special`]: the special functions behind the tests (log-gamma, the regularized incomplete
//!   gamma function, chi-square p-values, the Sidak level).
//! - [`chi2`]: the chi-square goodness-of-fit test of a sampler's samples against its own `pdf`.
//! - [`check`]: [`check_sampler`], the one contract check every sampler's tests run (integral,
//!   sample == pdf, invert round trip, chi-square).
//!
//! Grids are in texture space: `cols x rows` cells, cell `(i, j)` covering
//! `u in [j/cols, (j+1)/cols]`, `v in [i/rows, (i+1)/rows]` (the same layout as map pixels, see
//! [`crate::equirect`]).

pub mod check;
pub mod chi2;
pub mod quadrature;
pub mod special;

pub use check::{check_sampler, CheckConfig, CheckReport};
pub use chi2::{
    chi2_test, chi2_test_dirs, pooled_statistic, uniform_points, valid_sample, Chi2Config,
    Chi2Result,
};
pub use quadrature::{cell_integrals, gauss_legendre, integrate_pdf_over_sphere, Quadrature};
pub use special::{chi2_p_value, gamma_q, ln_gamma, sidak_level};
