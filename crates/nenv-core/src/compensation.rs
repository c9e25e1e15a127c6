//! MIS compensation (Karlik et al. 2019, "MIS Compensation: Optimizing Sampling Techniques in
//! Multiple Importance Sampling"): when light samples are combined with BSDF samples, the light
//! strategy need not cover directions the BSDF strategy already handles well. Sampling the
//! environment from `max(Y - c, 0)` (`Y` the luminance, `c` its mean over the sphere or a chosen
//! level) moves samples from the dim, broad part of the sky, which BSDF sampling finds anyway,
//! to the bright part. The combination stays unbiased because every direction where the
//! compensated density is zero is still reached by BSDF sampling, with MIS weight 1; light-only
//! rendering therefore always uses the full distribution. Where `max(Y - c, 0)` is zero
//! everywhere (a uniform sky, or `c` above the brightest pixel) the full distribution is used.
//!
//! The renderer, the evaluator and the Python bindings (and through them the Mitsuba plugin)
//! build the compensated distribution with [`compensated_map`] and one of the exact samplers.

use crate::{EnvMap, SamplerKind};

/// The level `c` subtracted from the map's luminance for the light samples that MIS combines
/// with BSDF samples (see the module documentation).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub enum Compensation {
    /// The full distribution.
    #[default]
    Off,
    /// `c` = the map's mean luminance over the sphere.
    Mean,
    /// `c` = this luminance, in the map's units (before the environment's `scale`).
    Level(f32),
}

impl Compensation {
    /// The one rule of where compensation applies: a sampler built from the map's pixels (the
    /// compensated distribution is built the same way from `max(Y - c, 0)`). `Err` holds the
    /// cause, for the `environment.compensation` key.
    pub fn check(self, sampler: SamplerKind) -> std::result::Result<(), String> {
        if self != Compensation::Off && !SamplerKind::FROM_PIXELS.contains(&sampler) {
            return Err(format!(
                "needs a sampler built from the map's pixels, not `{sampler}`"
            ));
        }
        Ok(())
    }
}

/// The map's mean luminance over the sphere (pixels weighted by their solid angle; non-finite
/// and negative pixels count 0, as in the samplers' weights).
pub fn mean_luminance(map: &EnvMap) -> f64 {
    let (w, h) = (map.width(), map.height());
    let (mut sum, mut area) = (0.0f64, 0.0f64);
    for r in 0..h {
        let a = crate::equirect::pixel_solid_angle(r, w, h);
        for c in 0..w {
            let y = crate::equirect::luminance(map.get(r, c)) as f64;
            if y.is_finite() && y > 0.0 {
                sum += y * a;
            }
            area += a;
        }
    }
    if area > 0.0 {
        sum / area
    } else {
        0.0
    }
}

/// The map `max(Y - c, 0)` in grey (the samplers weigh pixels by luminance), or `None` where it
/// is zero everywhere (up to a relative `1e-5` of `c`).
pub fn compensated_map(map: &EnvMap, c: f64) -> Option<EnvMap> {
    let mut any = false;
    let pixels: Vec<[f32; 3]> = map
        .pixels()
        .iter()
        .map(|&p| {
            let y = crate::equirect::luminance(p) as f64;
            // Differences within rounding of `c` count as zero, so that a uniform sky is seen as
            // one (its mean, summed in f64, is not exactly its f32 pixel value).
            let v = if y.is_finite() && y - c > 1e-5 * c {
                (y - c) as f32
            } else {
                0.0
            };
            any |= v > 0.0;
            [v; 3]
        })
        .collect();
    if !any {
        return None;
    }
    EnvMap::new(map.width(), map.height(), pixels).ok()
}
