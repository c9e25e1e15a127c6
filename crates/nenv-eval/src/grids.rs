//! A method on the pixel grids the measures compare: the probability of each pixel, the
//! radiance and the density at the pixel centres.

use crate::metrics::Picture;
use glam::{Vec2, Vec3};
use nenv_core::equirect::{dir_from_uv, pixel_centre_uv};
use nenv_core::{EnvRadiance, EnvSampler};
use rayon::prelude::*;

/// Probability of each pixel of a `w x h` grid under a sampler: its density integrated over the
/// pixel with a 2x2 Gauss-Legendre rule (exact for the tabular samplers, which are constant per
/// pixel in `(u, v)`).
pub fn cell_probabilities(s: &dyn EnvSampler, w: usize, h: usize) -> nenv_core::Result<Vec<f64>> {
    const NODES: [f64; 2] = [0.211_324_865_405_187_1, 0.788_675_134_594_812_9];
    let rows: Vec<nenv_core::Result<Vec<f64>>> = (0..h)
        .into_par_iter()
        .map(|i| {
            let mut dirs = Vec::with_capacity(w * 4);
            let mut jac = Vec::with_capacity(w * 4);
            for ty in NODES {
                let v = (i as f64 + ty) / h as f64;
                let st = (std::f64::consts::PI * v).sin();
                for j in 0..w {
                    for tx in NODES {
                        let u = (j as f64 + tx) / w as f64;
                        dirs.push(dir_from_uv(Vec2::new(u as f32, v as f32)));
                        jac.push(nenv_core::equirect::TWO_PI_SQ * st / (4 * w * h) as f64);
                    }
                }
            }
            let p = s.pdf(&dirs)?;
            let mut row = vec![0.0f64; w];
            for (k, (pk, jk)) in p.iter().zip(&jac).enumerate() {
                row[(k % (2 * w)) / 2] += *pk as f64 * jk;
            }
            Ok(row)
        })
        .collect();
    let mut out = Vec::with_capacity(w * h);
    for r in rows {
        out.extend(r?);
    }
    Ok(out)
}

/// Radiance at the pixel centres of a `w x h` picture.
pub fn reconstruct(r: &dyn EnvRadiance, w: usize, h: usize) -> nenv_core::Result<Picture> {
    let rows: Vec<nenv_core::Result<Vec<[f32; 3]>>> = (0..h)
        .into_par_iter()
        .map(|i| {
            let dirs: Vec<Vec3> = (0..w)
                .map(|j| dir_from_uv(pixel_centre_uv(i, j, w, h)))
                .collect();
            Ok(r.eval(&dirs)?.iter().map(|v| v.to_array()).collect())
        })
        .collect();
    let mut px = Vec::with_capacity(w * h);
    for r in rows {
        px.extend(r?);
    }
    Ok(Picture::new(w, h, px))
}

/// Densities at the pixel centres of a `w x h` grid.
pub fn density_grid(s: &dyn EnvSampler, w: usize, h: usize) -> nenv_core::Result<Vec<f32>> {
    let dirs: Vec<Vec3> = (0..h)
        .flat_map(|i| (0..w).map(move |j| dir_from_uv(pixel_centre_uv(i, j, w, h))))
        .collect();
    s.pdf(&dirs)
}

/// Size of the density pictures in the HTML page.
pub const PDF_PICTURE: (usize, usize) = (256, 128);
