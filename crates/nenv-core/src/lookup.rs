//! Radiance from an equirectangular image: the first [`EnvRadiance`] implementation.
//!
//! - [`Filter::Bilinear`] (the default) interpolates between the four nearest pixel centres
//!   (`((j + 0.5) / W, (i + 0.5) / H)`), wrapping in `u` across the seam at `u = 0 = 1` and
//!   clamping in `v`: above the first row's centres and below the last row's, the value is
//!   constant in `v` (so at a pole it still varies with `u`, as the image does). It is what a
//!   renderer user expects to see (a smooth background, no blocky texels when the map is seen
//!   directly at a higher resolution than its own) and what Mitsuba 3's `envmap` does, so renders
//!   compare with it directly.
//! - [`Filter::Nearest`] returns the pixel that contains the direction's `(u, v)`
//!   ([`crate::equirect::pixel_of_uv`]). It is exactly the piecewise-constant function the tabular
//!   samplers importance-sample, so `radiance / pdf` of a light sample is constant inside a pixel
//!   (up to `sin(theta)`): the lowest-variance choice for direct light from `pc` / `hier`, and what
//!   pbrt-v4's image infinite light does. Both are unbiased under MIS with any sampler.
//!
//! A zero-length or non-finite direction has no radiance (black).

use glam::{Vec2, Vec3};
use rayon::prelude::*;

use crate::equirect::{pixel_of_uv, uv_from_dir};
use crate::method::kinds;
use crate::{EnvMap, EnvRadiance, Result};
use std::sync::Arc;

kinds! {
    /// How [`ImageRadiance`] reconstructs the image between pixels (see the module documentation).
    #[derive(Default)]
    pub enum Filter ("filter") {
        /// Interpolation between the four nearest pixel centres (the default).
        #[default]
        Bilinear = "bilinear",
        /// The pixel that contains the direction.
        Nearest = "nearest",
    }
}

/// An image lookup of a map, in world directions.
#[derive(Clone, Debug)]
pub struct ImageRadiance {
    map: Arc<EnvMap>,
    filter: Filter,
}

/// Batches at least this long are evaluated in parallel.
const PAR_MIN: usize = 4096;

impl ImageRadiance {
    /// A lookup in `map` (owned, or shared with a sampler built from the same map).
    pub fn new(map: impl Into<Arc<EnvMap>>, filter: Filter) -> Self {
        ImageRadiance {
            map: map.into(),
            filter,
        }
    }

    pub fn map(&self) -> &EnvMap {
        &self.map
    }

    pub fn filter(&self) -> Filter {
        self.filter
    }

    /// Radiance at texture coordinates `uv` (`u` is wrapped, `v` clamped to `[0, 1]`).
    pub fn eval_uv(&self, uv: Vec2) -> Vec3 {
        let (w, h) = (self.map.width(), self.map.height());
        match self.filter {
            Filter::Nearest => {
                let u = crate::equirect::wrap01(uv.x);
                let (r, c) = pixel_of_uv(Vec2::new(u, uv.y), w, h);
                Vec3::from_array(self.map.get(r, c))
            }
            Filter::Bilinear => {
                let x = uv.x as f64 * w as f64 - 0.5;
                let y = (uv.y as f64).clamp(0.0, 1.0) * h as f64 - 0.5;
                if !(x.is_finite() && y.is_finite()) {
                    return Vec3::ZERO;
                }
                let (x0, y0) = (x.floor(), y.floor());
                let (fx, fy) = ((x - x0) as f32, (y - y0) as f32);
                let wrap = |i: f64| i.rem_euclid(w as f64) as usize % w;
                let clamp = |i: f64| i.clamp(0.0, (h - 1) as f64) as usize;
                let (c0, c1) = (wrap(x0), wrap(x0 + 1.0));
                let (r0, r1) = (clamp(y0), clamp(y0 + 1.0));
                let p = |r, c| Vec3::from_array(self.map.get(r, c));
                let top = p(r0, c0) * (1.0 - fx) + p(r0, c1) * fx;
                let bottom = p(r1, c0) * (1.0 - fx) + p(r1, c1) * fx;
                top * (1.0 - fy) + bottom * fy
            }
        }
    }

    fn eval_one(&self, d: Vec3) -> Vec3 {
        if !(d.is_finite() && d.length_squared() > 0.0) {
            return Vec3::ZERO;
        }
        self.eval_uv(uv_from_dir(d))
    }
}

impl EnvRadiance for ImageRadiance {
    fn eval_into(&self, dirs: &[Vec3], out: &mut [Vec3]) -> Result<()> {
        crate::sampler::check_batch("image radiance", dirs.len(), &[out.len()])?;
        if dirs.len() >= PAR_MIN {
            out.par_iter_mut()
                .zip(dirs.par_iter())
                .for_each(|(o, &d)| *o = self.eval_one(d));
        } else {
            for (o, &d) in out.iter_mut().zip(dirs) {
                *o = self.eval_one(d);
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::equirect::{dir_from_uv, pixel_centre_uv};

    fn map() -> EnvMap {
        EnvMap::from_fn(4, 3, |r, c| [(r * 4 + c) as f32, 1.0, 0.0]).unwrap()
    }

    fn close(a: Vec3, b: Vec3) -> bool {
        (a - b).abs().max_element() < 1e-4
    }

    #[test]
    fn nearest_returns_the_containing_pixel() {
        let m = map();
        let l = ImageRadiance::new(m.clone(), Filter::Nearest);
        for r in 0..3 {
            for c in 0..4 {
                let d = dir_from_uv(pixel_centre_uv(r, c, 4, 3));
                assert_eq!(l.eval(&[d]).unwrap()[0], Vec3::from_array(m.get(r, c)));
            }
        }
        // The seam (u = 0 and u = 1 are the same direction) and the poles.
        assert_eq!(l.eval_uv(Vec2::new(1.0, 0.5)).x, 4.0);
        assert_eq!(l.eval_uv(Vec2::new(0.0, 0.5)).x, 4.0);
        // At a pole every u is the same direction; the lookup stays in the first / last row.
        assert!(l.eval(&[Vec3::Y]).unwrap()[0].x < 4.0);
        assert!(l.eval(&[-Vec3::Y]).unwrap()[0].x >= 8.0);
        assert_eq!(l.eval_uv(Vec2::new(0.9, 0.0)).x, 3.0);
        assert_eq!(l.eval_uv(Vec2::new(0.1, 1.0)).x, 8.0);
        assert_eq!(
            l.eval(&[Vec3::ZERO, Vec3::NAN]).unwrap(),
            vec![Vec3::ZERO; 2]
        );
    }

    #[test]
    fn bilinear_interpolates_centres_wraps_in_u_and_clamps_in_v() {
        let m = map();
        let l = ImageRadiance::new(m.clone(), Filter::Bilinear);
        // Exactly at centres: the pixel value.
        for r in 0..3 {
            for c in 0..4 {
                let uv = pixel_centre_uv(r, c, 4, 3);
                assert!(close(l.eval_uv(uv), Vec3::from_array(m.get(r, c))));
            }
        }
        // Halfway between centres of columns 1 and 2 in row 1: mean of 5 and 6.
        assert!(close(
            l.eval_uv(Vec2::new(0.5, 0.5)),
            Vec3::new(5.5, 1.0, 0.0)
        ));
        // Across the seam: u = 0 lies between column 3 (value 7) and column 0 (value 4).
        assert!(close(
            l.eval_uv(Vec2::new(0.0, 0.5)),
            Vec3::new(5.5, 1.0, 0.0)
        ));
        assert!(close(
            l.eval_uv(Vec2::new(1.0, 0.5)),
            Vec3::new(5.5, 1.0, 0.0)
        ));
        let d = dir_from_uv(Vec2::new(1.0 - 1e-7, 0.5));
        assert!(close(l.eval(&[d]).unwrap()[0], Vec3::new(5.5, 1.0, 0.0)));
        // At the poles, clamped to the first / last row, still interpolating in u.
        assert!(close(
            l.eval_uv(Vec2::new(0.25, 0.0)),
            Vec3::new(0.5, 1.0, 0.0)
        ));
        assert!(close(
            l.eval_uv(Vec2::new(0.25, 1.0)),
            Vec3::new(8.5, 1.0, 0.0)
        ));
        assert!(close(
            l.eval_uv(Vec2::new(0.125, 0.1)),
            Vec3::new(0.0, 1.0, 0.0)
        ));
        let pole = l.eval(&[Vec3::Y, -Vec3::Y]).unwrap();
        assert!(pole.iter().all(|p| p.is_finite()));
        // Batches large enough to go parallel agree with single lookups.
        let dirs: Vec<Vec3> = (0..5000)
            .map(|i| dir_from_uv(Vec2::new(i as f32 / 5000.0, (i % 97) as f32 / 96.0)))
            .collect();
        let batch = l.eval(&dirs).unwrap();
        for (d, b) in dirs.iter().zip(&batch).step_by(37) {
            assert_eq!(l.eval(&[*d]).unwrap()[0], *b);
        }
    }
}
