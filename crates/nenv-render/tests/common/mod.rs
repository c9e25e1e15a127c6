//! What the integration tests of the renderer share.

use nenv_core::EnvMap;

/// A 32 x 16 sky (0.2 everywhere and a bright Gaussian lobe at u = 0.3, v = 0.25) and the
/// irradiance it gives an up-facing point, summed exactly over its upper rows: each row's `L`
/// times the integral of `cos(theta)` over the row's band.
pub fn lobe_sky_and_floor_irradiance() -> (EnvMap, f64) {
    let (w, h) = (32usize, 16usize);
    let map = EnvMap::from_fn(w, h, |r, c| {
        let (u, v) = ((c as f32 + 0.5) / w as f32, (r as f32 + 0.5) / h as f32);
        let b = 0.2 + 6.0 * (-((u - 0.3).powi(2) + (v - 0.25).powi(2)) / 0.02).exp();
        [b, b, b]
    })
    .unwrap();
    let mut e = 0.0f64;
    let dphi = 2.0 * std::f64::consts::PI / w as f64;
    for r in 0..h / 2 {
        let t0 = std::f64::consts::PI * r as f64 / h as f64;
        let t1 = std::f64::consts::PI * (r + 1) as f64 / h as f64;
        let band = dphi * 0.5 * (t1.sin().powi(2) - t0.sin().powi(2));
        for c in 0..w {
            e += map.get(r, c)[0] as f64 * band;
        }
    }
    (map, e)
}
