//! Numbers that describe a map at a glance (what `nenv info` prints).
//!
//! Kept in the library, not the command line, so the same numbers can be asserted in tests and
//! reported next to a trained model.

use glam::{Vec2, Vec3};

use crate::equirect::{dir_from_uv, luminance, pixel_centre_uv, pixel_solid_angle};
use crate::EnvMap;

/// `integral of L_c d(omega)` over the sphere for each channel `c`, in f64 (each pixel's exact
/// solid angle; NaN and infinite values count as they are).
pub fn channel_energies(map: &EnvMap) -> [f64; 3] {
    let (w, h) = (map.width(), map.height());
    let mut e = [0.0f64; 3];
    for r in 0..h {
        let omega = pixel_solid_angle(r, w, h);
        let mut row = [0.0f64; 3];
        for c in 0..w {
            let p = map.get(r, c);
            for k in 0..3 {
                row[k] += p[k] as f64;
            }
        }
        for k in 0..3 {
            e[k] += row[k] * omega;
        }
    }
    e
}

/// The brightest pixel of a map (largest luminance; first one on ties).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct BrightestPixel {
    /// Its row (0 at the top).
    pub row: usize,
    /// Its column.
    pub col: usize,
    /// Its linear RGB.
    pub rgb: [f32; 3],
    /// Its Rec. 709 luminance.
    pub luminance: f32,
    /// Centre of the pixel.
    pub uv: Vec2,
    /// World direction of the pixel centre.
    pub dir: Vec3,
}

/// Per-channel range and mean, the energy, and the brightest pixel of a map.
#[derive(Clone, Debug, PartialEq)]
pub struct MapSummary {
    /// Columns.
    pub width: usize,
    /// Rows.
    pub height: usize,
    /// Smallest value of each channel.
    pub min: [f32; 3],
    /// Largest value of each channel.
    pub max: [f32; 3],
    /// Mean over pixels (not weighted by solid angle).
    pub mean: [f64; 3],
    /// `integral of Y d(omega)` over the sphere, with each pixel's exact solid angle.
    pub energy: f64,
    /// The pixel of largest luminance.
    pub brightest: BrightestPixel,
    /// Sum of the sampling weights `Y * sin(theta)`: zero means the samplers fall back to uniform.
    pub weight_sum: f64,
}

impl MapSummary {
    /// The summary of `map`.
    pub fn of(map: &EnvMap) -> Self {
        let (w, h) = (map.width(), map.height());
        let mut min = [f32::INFINITY; 3];
        let mut max = [f32::NEG_INFINITY; 3];
        let mut sum = [0.0f64; 3];
        let mut energy = 0.0f64;
        let mut best = (0usize, 0usize, f32::NEG_INFINITY);
        for r in 0..h {
            let omega = pixel_solid_angle(r, w, h);
            for c in 0..w {
                let p = map.get(r, c);
                for k in 0..3 {
                    min[k] = min[k].min(p[k]);
                    max[k] = max[k].max(p[k]);
                    sum[k] += p[k] as f64;
                }
                let y = luminance(p);
                energy += y as f64 * omega;
                if y > best.2 {
                    best = (r, c, y);
                }
            }
        }
        let n = (w * h) as f64;
        let (row, col, _) = best;
        let uv = pixel_centre_uv(row, col, w, h);
        let rgb = map.get(row, col);
        MapSummary {
            width: w,
            height: h,
            min,
            max,
            mean: sum.map(|s| s / n),
            energy,
            brightest: BrightestPixel {
                row,
                col,
                rgb,
                luminance: luminance(rgb),
                uv,
                dir: dir_from_uv(uv),
            },
            weight_sum: map.sampling_weights().iter().sum(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn constant_map_energy_is_four_pi_times_luminance() {
        let m = EnvMap::constant(13, 7, [1.0, 2.0, 3.0]).unwrap();
        let s = MapSummary::of(&m);
        let y = luminance([1.0, 2.0, 3.0]) as f64;
        assert!((s.energy - 4.0 * std::f64::consts::PI * y).abs() < 1e-9);
        assert_eq!((s.min, s.max), ([1.0, 2.0, 3.0], [1.0, 2.0, 3.0]));
        assert!((s.mean[2] - 3.0).abs() < 1e-12);
        assert!(s.weight_sum > 0.0);
    }

    /// A map at the float32 limit (which loading refuses, see `io::MAX_MAP_ENERGY`) still has
    /// finite numbers in the library: energies, weights and the tabular samplers' densities.
    #[test]
    fn a_map_at_the_float32_limit_has_finite_numbers() {
        let m = EnvMap::constant(16, 8, [f32::MAX; 3]).unwrap();
        assert!(luminance([f32::MAX; 3]).is_finite());
        let s = MapSummary::of(&m);
        let four_pi = 4.0 * std::f64::consts::PI;
        assert!(
            (s.energy / (four_pi * f32::MAX as f64) - 1.0).abs() < 1e-6,
            "{}",
            s.energy
        );
        assert!(s.weight_sum.is_finite() && s.weight_sum > 0.0);
        assert!(s.mean.iter().all(|x| x.is_finite()));
        for e in channel_energies(&m) {
            assert!((e / (four_pi * f32::MAX as f64) - 1.0).abs() < 1e-9, "{e}");
        }
        // The same densities as the map at 1 (a constant map: near 1 / (4 pi)).
        let dirs = crate::baseline::fibonacci_directions(64);
        let pdf = |m: EnvMap, k| {
            let s = crate::build_sampler(k, &crate::method::Loaded::map(m)).unwrap();
            assert!(!s.is_fallback(), "{k}");
            s.pdf(&dirs).unwrap()
        };
        for &k in &crate::SamplerKind::TABULAR {
            let one = pdf(EnvMap::constant(16, 8, [1.0; 3]).unwrap(), k);
            for (a, b) in pdf(m.clone(), k).iter().zip(&one) {
                assert!((a / b - 1.0).abs() < 1e-6, "{k}: {a} {b}");
            }
        }
    }

    #[test]
    fn brightest_pixel_and_black_maps() {
        let mut m = EnvMap::constant(8, 4, [0.0; 3]).unwrap();
        assert_eq!(MapSummary::of(&m).weight_sum, 0.0);
        m.set(1, 2, [0.0, 5.0, 0.0]);
        let b = MapSummary::of(&m).brightest;
        assert_eq!((b.row, b.col, b.rgb), (1, 2, [0.0, 5.0, 0.0]));
        assert_eq!(b.uv, Vec2::new(2.5 / 8.0, 1.5 / 4.0));
        assert!((b.dir - dir_from_uv(b.uv)).length() < 1e-7 && b.dir.x > 0.0 && b.dir.y > 0.0);
    }
}
