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
    /// The measured default ([`Compensation::level`]): the mean for a sampler built from the
    /// map's pixels, except on a near-uniform map (see [`NEAR_UNIFORM_SHARE`]); off otherwise.
    Auto,
}

/// A map whose luminance above its mean holds less than this share of its energy (over the
/// sphere, [`share_above_mean`]) is near-uniform: there `Compensation::Auto` leaves compensation
/// off. Measured (docs/product.md, "The default strategy"): on a flat sky with 5% pixel noise
/// (share 0.02) compensation cost 1.14-1.21x the relMSE at equal time on the default and diffuse
/// scenes; on a smooth sky gradient (0.125) it gained 1.2-1.5x, on the most uniform real map of
/// our set (pedestrian_overpass, 0.111) it tied, and on every other map (0.40-0.91) it won.
pub const NEAR_UNIFORM_SHARE: f64 = 0.1;

impl Compensation {
    /// The one rule of where compensation applies: a sampler built from the map's pixels (the
    /// compensated distribution is built the same way from `max(Y - c, 0)`). `Err` holds the
    /// cause, for the `environment.compensation` key.
    pub fn check(self, sampler: SamplerKind) -> std::result::Result<(), String> {
        if !matches!(self, Compensation::Off | Compensation::Auto)
            && !SamplerKind::FROM_PIXELS.contains(&sampler)
        {
            return Err(format!(
                "needs a sampler built from the map's pixels, not `{sampler}`"
            ));
        }
        Ok(())
    }

    /// Whether `sampler` may get a compensated distribution at all (then [`Self::level`] needs
    /// the map): not when off, and `Auto` only for a sampler built from the map's pixels.
    pub fn applies(self, sampler: SamplerKind) -> bool {
        match self {
            Compensation::Off => false,
            Compensation::Auto => SamplerKind::FROM_PIXELS.contains(&sampler),
            Compensation::Mean | Compensation::Level(_) => true,
        }
    }

    /// The level `c` of `max(Y - c, 0)` for `sampler` on `map`, or `None` where compensation is
    /// off: `Auto` is the mean where [`Self::applies`] and the map is not near-uniform
    /// ([`share_above_mean`] at least [`NEAR_UNIFORM_SHARE`]).
    pub fn level(self, map: &EnvMap, sampler: SamplerKind) -> Option<f64> {
        match self {
            Compensation::Off => None,
            Compensation::Mean => Some(mean_luminance(map)),
            Compensation::Level(c) => Some(c as f64),
            Compensation::Auto => {
                if !self.applies(sampler) {
                    return None;
                }
                let mean = mean_luminance(map);
                (share_above(map, mean) >= NEAR_UNIFORM_SHARE).then_some(mean)
            }
        }
    }
}

/// Calls `f(y, a)` for every pixel: its luminance `y` (0 where non-finite or negative, as in the
/// samplers' weights) and its solid angle `a`.
fn for_each_pixel(map: &EnvMap, mut f: impl FnMut(f64, f64)) {
    let (w, h) = (map.width(), map.height());
    for r in 0..h {
        let a = crate::equirect::pixel_solid_angle(r, w, h);
        for c in 0..w {
            let y = crate::equirect::luminance(map.get(r, c)) as f64;
            f(if y.is_finite() && y > 0.0 { y } else { 0.0 }, a);
        }
    }
}

/// The map's mean luminance over the sphere (pixels weighted by their solid angle; non-finite
/// and negative pixels count 0, as in the samplers' weights).
pub fn mean_luminance(map: &EnvMap) -> f64 {
    let (mut sum, mut area) = (0.0f64, 0.0f64);
    for_each_pixel(map, |y, a| {
        sum += y * a;
        area += a;
    });
    if area > 0.0 {
        sum / area
    } else {
        0.0
    }
}

/// The share of the map's luminance energy over the sphere that lies above its mean:
/// `integral max(Y - mean, 0) / integral Y` (0 for a uniform or black map, near 1 for a sun).
pub fn share_above_mean(map: &EnvMap) -> f64 {
    share_above(map, mean_luminance(map))
}

fn share_above(map: &EnvMap, mean: f64) -> f64 {
    let (mut above, mut all) = (0.0f64, 0.0f64);
    for_each_pixel(map, |y, a| {
        above += (y - mean).max(0.0) * a;
        all += y * a;
    });
    if all > 0.0 {
        above / all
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

#[cfg(test)]
mod tests {
    use super::*;

    fn map_of(w: usize, h: usize, f: impl Fn(usize, usize) -> f32) -> EnvMap {
        let pixels = (0..h)
            .flat_map(|r| (0..w).map(move |c| (r, c)))
            .map(|(r, c)| [f(r, c); 3])
            .collect();
        EnvMap::new(w, h, pixels).unwrap()
    }

    /// The default rule: off on a uniform map and on a flat sky with a little pixel noise, the
    /// mean on a sun and on a sky gradient; off for samplers not built from pixels, whatever the
    /// map; the explicit choices are kept.
    #[test]
    fn auto_is_off_on_near_uniform_maps_only() {
        let uniform = map_of(64, 32, |_, _| 2.0);
        let noisy = map_of(64, 32, |r, c| {
            1.0 + 0.05 * (((r * 31 + c * 17) % 7) as f32 / 3.0 - 1.0)
        });
        let sun = map_of(64, 32, |r, c| if (r, c) == (10, 20) { 1e4 } else { 0.5 });
        let gradient = map_of(64, 32, |r, _| {
            1.0 + 0.5 * (std::f32::consts::PI * (r as f32 + 0.5) / 32.0).cos()
        });
        assert_eq!(share_above_mean(&uniform), 0.0);
        assert!(
            share_above_mean(&noisy) < 0.05,
            "{}",
            share_above_mean(&noisy)
        );
        assert!(share_above_mean(&sun) > 0.5);
        let g = share_above_mean(&gradient);
        assert!(g > NEAR_UNIFORM_SHARE && g < 0.2, "{g}");
        let auto = Compensation::Auto;
        assert_eq!(auto.level(&uniform, SamplerKind::Pc), None);
        assert_eq!(auto.level(&noisy, SamplerKind::Pc), None);
        for kind in SamplerKind::FROM_PIXELS {
            assert_eq!(auto.level(&sun, kind), Some(mean_luminance(&sun)), "{kind}");
            assert_eq!(auto.level(&gradient, kind), Some(mean_luminance(&gradient)));
        }
        for kind in [
            SamplerKind::Neural,
            SamplerKind::Uniform,
            SamplerKind::Sh,
            SamplerKind::Sg,
        ] {
            assert!(!auto.applies(kind) && auto.check(kind).is_ok());
            assert_eq!(auto.level(&sun, kind), None, "{kind}");
            assert!(Compensation::Mean.check(kind).is_err());
        }
        assert_eq!(
            Compensation::Mean.level(&noisy, SamplerKind::Pc),
            Some(mean_luminance(&noisy))
        );
        assert_eq!(
            Compensation::Level(3.0).level(&uniform, SamplerKind::Alias),
            Some(3.0)
        );
        assert_eq!(Compensation::Off.level(&sun, SamplerKind::Pc), None);
        // A black map: nothing above the mean, and no panic.
        assert_eq!(share_above_mean(&map_of(4, 2, |_, _| 0.0)), 0.0);
    }
}
