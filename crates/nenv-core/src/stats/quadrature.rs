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
    /// Adaptive refinement: up to this many times, a sub-cell whose rule and the sum of the same
    /// rule over its four quarters differ by more than `refine_tol` (absolute probability) is
    /// replaced by its quarters. 0 keeps the fixed rule. For densities with features smaller than
    /// the sub-cells (a sun a few texels wide in a trained flow), where a fixed rule fine enough
    /// everywhere would cost too many evaluations.
    pub refine: usize,
    /// See `refine`.
    pub refine_tol: f64,
}

impl Quadrature {
    /// A fixed rule: `sub x sub` sub-cells per cell, `order x order` nodes in each.
    pub const fn fixed(sub: usize, order: usize) -> Self {
        Quadrature {
            sub,
            order,
            refine: 0,
            refine_tol: 0.0,
        }
    }
}

impl Default for Quadrature {
    fn default() -> Self {
        Quadrature::fixed(2, 3)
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
    if quad.refine > 0 {
        return adaptive_cell_integrals(sampler, cols, rows, quad);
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

/// A rectangle of texture space: the cell it belongs to, its corner and its size.
#[derive(Clone, Copy)]
struct Rect {
    cell: usize,
    u0: f64,
    v0: f64,
    du: f64,
    dv: f64,
}

impl Rect {
    fn quarters(&self) -> [Rect; 4] {
        let (du, dv) = (0.5 * self.du, 0.5 * self.dv);
        [(0.0, 0.0), (du, 0.0), (0.0, dv), (du, dv)].map(|(a, b)| Rect {
            cell: self.cell,
            u0: self.u0 + a,
            v0: self.v0 + b,
            du,
            dv,
        })
    }
}

/// The Gauss-Legendre rule over each rectangle (probability under `sampler.pdf`), in batches of
/// bounded size.
fn rect_rule(
    sampler: &dyn EnvSampler,
    rects: &[Rect],
    nodes: &[f64],
    weights: &[f64],
) -> Result<Vec<f64>> {
    let k = nodes.len() * nodes.len();
    let per_batch = (65_536 / k).max(1);
    let mut out = Vec::with_capacity(rects.len());
    let (mut dirs, mut jac) = (Vec::new(), Vec::new());
    for chunk in rects.chunks(per_batch) {
        dirs.clear();
        jac.clear();
        for r in chunk {
            for (y, wy) in nodes.iter().zip(weights) {
                let v = r.v0 + y * r.dv;
                let sin_t = (PI * v).sin();
                for (x, wx) in nodes.iter().zip(weights) {
                    let u = r.u0 + x * r.du;
                    dirs.push(dir_from_uv(Vec2::new(u as f32, v as f32)));
                    jac.push(wx * wy * r.du * r.dv * TWO_PI_SQ * sin_t);
                }
            }
        }
        let pdf = sampler.pdf(&dirs)?;
        out.extend((0..chunk.len()).map(|c| {
            (c * k..(c + 1) * k)
                .map(|i| pdf[i] as f64 * jac[i])
                .sum::<f64>()
        }));
    }
    Ok(out)
}

/// [`cell_integrals`] with adaptive refinement (`quad.refine > 0`).
fn adaptive_cell_integrals(
    sampler: &dyn EnvSampler,
    cols: usize,
    rows: usize,
    quad: Quadrature,
) -> Result<Vec<f64>> {
    let (nodes, weights) = gauss_legendre(quad.order);
    let sub = quad.sub.max(1);
    let (du, dv) = (1.0 / (cols * sub) as f64, 1.0 / (rows * sub) as f64);
    let mut rects = Vec::with_capacity(cols * rows * sub * sub);
    for i in 0..rows * sub {
        for j in 0..cols * sub {
            let cell = (i / sub) * cols + j / sub;
            rects.push(Rect {
                cell,
                u0: j as f64 * du,
                v0: i as f64 * dv,
                du,
                dv,
            });
        }
    }
    let mut coarse = rect_rule(sampler, &rects, &nodes, &weights)?;
    let mut out = vec![0.0; cols * rows];
    for level in 0..quad.refine {
        let quarters: Vec<Rect> = rects.iter().flat_map(Rect::quarters).collect();
        let fine = rect_rule(sampler, &quarters, &nodes, &weights)?;
        let (mut next, mut next_val) = (Vec::new(), Vec::new());
        for (i, (r, c)) in rects.iter().zip(&coarse).enumerate() {
            let q = &fine[4 * i..4 * i + 4];
            let f: f64 = q.iter().sum();
            if (f - c).abs() <= quad.refine_tol || level + 1 == quad.refine {
                out[r.cell] += f;
            } else {
                next.extend_from_slice(&quarters[4 * i..4 * i + 4]);
                next_val.extend_from_slice(q);
            }
        }
        rects = next;
        coarse = next_val;
        if rects.is_empty() {
            break;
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
    let cells = cell_integrals(sampler, cols, rows, Quadrature::fixed(1, order))?;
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

    /// A von Mises-Fisher lobe (kappa = 1e4, about 0.01 rad wide: a sun of one or two texels of
    /// a 1k map), normalized on the sphere.
    struct Lobe(glam::Vec3);

    impl EnvSampler for Lobe {
        fn name(&self) -> &str {
            "lobe"
        }
        fn sample_into(&self, _: &[Vec2], _: &mut [glam::Vec3], _: &mut [f32]) -> Result<()> {
            unreachable!("only the density is integrated")
        }
        fn pdf_into(&self, dirs: &[glam::Vec3], pdf: &mut [f32]) -> Result<()> {
            let k = 1e4f64;
            for (d, p) in dirs.iter().zip(pdf.iter_mut()) {
                let c = d.normalize().dot(self.0) as f64;
                *p = (k / (2.0 * PI) * (k * (c - 1.0)).exp()) as f32;
            }
            Ok(())
        }
    }

    #[test]
    fn refinement_finds_a_feature_smaller_than_the_sub_cells() {
        let lobe = Lobe(dir_from_uv(Vec2::new(0.3437, 0.4221)));
        let fixed: f64 = cell_integrals(&lobe, 16, 8, Quadrature::fixed(4, 3))
            .unwrap()
            .iter()
            .sum();
        assert!(
            (fixed - 1.0).abs() > 0.05,
            "the fixed rule is too coarse: {fixed}"
        );
        let q = Quadrature {
            refine: 8,
            refine_tol: 1e-7,
            ..Quadrature::fixed(4, 3)
        };
        let cells = cell_integrals(&lobe, 16, 8, q).unwrap();
        let total: f64 = cells.iter().sum();
        assert!((total - 1.0).abs() < 1e-3, "refined: {total}");
        // The mass stays in the lobe's own cell: (0.3437 * 16, 0.4221 * 8) is cell (5, 3).
        assert!(cells[3 * 16 + 5] > 0.999, "{}", cells[3 * 16 + 5]);
    }
}
