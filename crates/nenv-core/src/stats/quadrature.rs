//! Quadrature of a sampler's density over the sphere, cell by cell of a texture-space grid.
//!
//! A cell's probability is the integral of `pdf_omega` over its solid angle, computed in `(u, v)`
//! with the Jacobian `2 pi^2 sin(theta)`:
//!
//! ```text
//! P(cell) = integral over the cell of pdf_omega(dir(u, v)) * 2 pi^2 sin(pi v) du dv
//! ```
//!
//! with `sub x sub` sub-cells per cell and an `order x order` Gauss-Legendre rule in each. For a
//! density that is constant per map pixel in `(u, v)` (the tabular samplers), a grid whose lines
//! include the pixel edges makes this exact up to rounding, for any order.

use crate::equirect::{dir_from_uv, TWO_PI_SQ};
use crate::{EnvSampler, NenvError, Result};
use glam::Vec2;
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

#[cfg(test)]
mod tests {
    use super::*;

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
}
