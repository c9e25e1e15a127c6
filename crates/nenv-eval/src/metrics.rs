//! Error metrics between pictures (reconstructions, renders) and between distributions.
//!
//! Pictures are linear RGB, row-major ([`Picture`]). Every picture metric takes an optional mask
//! (true = counted): the paper masks the background of its renders.
//!
//! - Tone mapping (the paper's protocol): `clamp(x, 0, 1)^(1 / 2.2)`, after an optional exposure
//!   scale. PSNR, SSIM and FLIP of "tone-mapped" pictures use it.
//! - [`psnr_tonemapped`]: PSNR of the tone-mapped pictures, peak 1, over the three channels.
//! - [`psnr_hdr`]: PSNR of the linear pictures with the reference's largest value as the peak
//!   (HDR PSNR has no standard peak; this one says how far the error is below the brightest value).
//! - [`ssim`]: mean SSIM of the tone-mapped pictures (blazediff-ssim: Wang et al.'s 11x11 Gaussian
//!   window, sigma 1.5, K1 = 0.01, K2 = 0.03, the reference MATLAB code's downsampling of large
//!   pictures), per channel and averaged over R, G, B as PIQ does for colour images.
//! - [`flip`]: NVIDIA's FLIP (LDR-FLIP, the `nv-flip` crate's build of NVIDIA's C++ code) of the
//!   tone-mapped pictures quantized to 8 bits, at FLIP's default 67 pixels per degree; the mean of
//!   the error map.
//! - [`relmse`]: `mean((x - r)^2 / (r^2 + eps))`, `eps = 1e-2`, per channel, of linear pictures.
//! - [`block_relmse`]: the same relMSE between the means of `k x k` pixel blocks: the noise of a
//!   Monte Carlo render (independent per pixel) shrinks `k^2` times in a block mean, a systematic
//!   error (bias) that is smooth at that scale does not. The evaluation's bias measure.
//! - LPIPS is not offered: it needs trained network weights, which cannot be downloaded here.
//! - [`distribution_metrics`]: KL(F||I), KL(I||F) and the chi-square distance between two
//!   distributions on the same grid, each normalized to sum 1 first.

use serde::Serialize;

/// A linear RGB picture, row-major, row 0 at the top.
#[derive(Clone, Debug, PartialEq)]
pub struct Picture {
    pub width: usize,
    pub height: usize,
    pub pixels: Vec<[f32; 3]>,
}

/// Why two pictures cannot be compared.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum MetricError {
    #[error("pictures differ in size: {0}x{1} and {2}x{3}")]
    Size(usize, usize, usize, usize),
    #[error("the mask has {0} entries for {1} pixels")]
    Mask(usize, usize),
    #[error("the mask selects no pixel")]
    EmptyMask,
    #[error("{0}")]
    Other(String),
}

pub type Result<T> = std::result::Result<T, MetricError>;

impl Picture {
    pub fn new(width: usize, height: usize, pixels: Vec<[f32; 3]>) -> Picture {
        assert_eq!(pixels.len(), width * height, "picture size");
        Picture {
            width,
            height,
            pixels,
        }
    }

    /// The tone-mapped picture (values in `[0, 1]`), see [`tonemap`].
    pub fn tonemapped(&self, scale: f32) -> Picture {
        Picture {
            width: self.width,
            height: self.height,
            pixels: self
                .pixels
                .iter()
                .map(|p| p.map(|x| tonemap(x, scale)))
                .collect(),
        }
    }

    /// 8-bit RGB of the tone-mapped picture.
    pub fn to_rgb8(&self, scale: f32) -> Vec<u8> {
        self.pixels
            .iter()
            .flat_map(|p| p.map(|x| (tonemap(x, scale) * 255.0 + 0.5) as u8))
            .collect()
    }
}

/// The paper's tone mapping: `clamp(scale * x, 0, 1)^(1 / 2.2)`; NaN gives 0.
#[inline]
pub fn tonemap(x: f32, scale: f32) -> f32 {
    let v = x * scale;
    if v.is_nan() || v <= 0.0 {
        0.0
    } else {
        v.min(1.0).powf(1.0 / 2.2)
    }
}

fn check(a: &Picture, b: &Picture, mask: Option<&[bool]>) -> Result<usize> {
    if (a.width, a.height) != (b.width, b.height) {
        return Err(MetricError::Size(a.width, a.height, b.width, b.height));
    }
    let n = a.pixels.len();
    match mask {
        Some(m) if m.len() != n => Err(MetricError::Mask(m.len(), n)),
        Some(m) => {
            let k = m.iter().filter(|&&x| x).count();
            if k == 0 {
                Err(MetricError::EmptyMask)
            } else {
                Ok(k)
            }
        }
        None => Ok(n),
    }
}

fn selected(mask: Option<&[bool]>, i: usize) -> bool {
    mask.is_none_or(|m| m[i])
}

/// Mean squared error over the selected pixels and the three channels.
pub fn mse(test: &Picture, reference: &Picture, mask: Option<&[bool]>) -> Result<f64> {
    let n = check(test, reference, mask)?;
    let mut sum = 0.0f64;
    for (i, (a, b)) in test.pixels.iter().zip(&reference.pixels).enumerate() {
        if selected(mask, i) {
            for c in 0..3 {
                let d = a[c] as f64 - b[c] as f64;
                sum += d * d;
            }
        }
    }
    Ok(sum / (3 * n) as f64)
}

/// `10 log10(peak^2 / mse)`; infinite for identical pictures.
pub fn psnr_from_mse(mse: f64, peak: f64) -> f64 {
    if mse <= 0.0 {
        f64::INFINITY
    } else {
        10.0 * (peak * peak / mse).log10()
    }
}

/// PSNR of the tone-mapped pictures (peak 1).
pub fn psnr_tonemapped(
    test: &Picture,
    reference: &Picture,
    scale: f32,
    mask: Option<&[bool]>,
) -> Result<f64> {
    let m = mse(&test.tonemapped(scale), &reference.tonemapped(scale), mask)?;
    Ok(psnr_from_mse(m, 1.0))
}

/// PSNR of the linear pictures, the peak being the reference's largest selected value.
pub fn psnr_hdr(test: &Picture, reference: &Picture, mask: Option<&[bool]>) -> Result<f64> {
    let m = mse(test, reference, mask)?;
    let peak = reference
        .pixels
        .iter()
        .enumerate()
        .filter(|(i, _)| selected(mask, *i))
        .flat_map(|(_, p)| p.iter().copied())
        .filter(|x| x.is_finite())
        .fold(0.0f32, f32::max) as f64;
    Ok(psnr_from_mse(m, peak.max(1e-30)))
}

/// Relative MSE `mean((x - r)^2 / (r^2 + eps))` over the selected pixels and channels.
pub fn relmse(test: &Picture, reference: &Picture, mask: Option<&[bool]>) -> Result<f64> {
    const EPS: f64 = 1e-2;
    let n = check(test, reference, mask)?;
    let mut sum = 0.0f64;
    for (i, (a, b)) in test.pixels.iter().zip(&reference.pixels).enumerate() {
        if selected(mask, i) {
            for c in 0..3 {
                let (x, r) = (a[c] as f64, b[c] as f64);
                sum += (x - r) * (x - r) / (r * r + EPS);
            }
        }
    }
    Ok(sum / (3 * n) as f64)
}

/// relMSE (as [`relmse`]) between the means of `block x block` pixel blocks of the two pictures,
/// a measure of bias: per-pixel noise shrinks `block^2` times in a block mean, a smooth
/// systematic error does not. A block mean is taken over its selected pixels; a block counts
/// only when at least half of a full block's pixels are selected (the partial blocks of the
/// right and bottom edges included on the same terms), so that its noise is averaged alike.
/// An error when no block qualifies.
pub fn block_relmse(
    test: &Picture,
    reference: &Picture,
    mask: Option<&[bool]>,
    block: usize,
) -> Result<f64> {
    const EPS: f64 = 1e-2;
    check(test, reference, mask)?;
    if block == 0 {
        return Err(MetricError::Other("the block size must be positive".into()));
    }
    let (w, h) = (test.width, test.height);
    let need = (block * block).div_ceil(2);
    let (mut sum, mut blocks) = (0.0f64, 0usize);
    for by in (0..h).step_by(block) {
        for bx in (0..w).step_by(block) {
            let (mut a, mut b, mut n) = ([0.0f64; 3], [0.0f64; 3], 0usize);
            for y in by..(by + block).min(h) {
                for x in bx..(bx + block).min(w) {
                    let i = y * w + x;
                    if selected(mask, i) {
                        for c in 0..3 {
                            a[c] += test.pixels[i][c] as f64;
                            b[c] += reference.pixels[i][c] as f64;
                        }
                        n += 1;
                    }
                }
            }
            if n < need {
                continue;
            }
            for c in 0..3 {
                let (x, r) = (a[c] / n as f64, b[c] / n as f64);
                sum += (x - r) * (x - r) / (r * r + EPS);
            }
            blocks += 1;
        }
    }
    if blocks == 0 {
        return Err(MetricError::Other(format!(
            "no {block}x{block} block of the {w}x{h} picture has half of its pixels selected"
        )));
    }
    Ok(sum / (3 * blocks) as f64)
}

/// Mean SSIM of the tone-mapped pictures over the selected pixels (see the module docs). The
/// SSIM map covers the pixels where the window fits; a mask selects map entries by their centre
/// pixel.
pub fn ssim(test: &Picture, reference: &Picture, scale: f32, mask: Option<&[bool]>) -> Result<f64> {
    check(test, reference, mask)?;
    let (w, h) = (test.width, test.height);
    let opts = blazediff_ssim::SsimOptions::default();
    let (ta, tb) = (test.tonemapped(scale), reference.tonemapped(scale));
    let mut total = 0.0;
    for c in 0..3 {
        let plane = |p: &Picture| blazediff_ssim::Plane {
            samples: p.pixels.iter().map(|x| x[c] * 255.0).collect(),
            width: w,
            height: h,
        };
        let out = blazediff_ssim::ssim(&plane(&ta), &plane(&tb), &opts)
            .map_err(|e| MetricError::Other(format!("SSIM: {e}")))?;
        let score = match mask {
            None => out.score,
            Some(m) => {
                // Map entry (x, y) is centred on pixel ((x + half) f, (y + half) f) of the input,
                // f the downsampling factor.
                let f = (w / out.map_width.max(1))
                    .max(1)
                    .min(h / out.map_height.max(1))
                    .max(1);
                let half = opts.window_size / 2;
                let (mut s, mut k) = (0.0f64, 0usize);
                for y in 0..out.map_height {
                    for x in 0..out.map_width {
                        let (px, py) = (((x + half) * f).min(w - 1), ((y + half) * f).min(h - 1));
                        if m[py * w + px] {
                            s += out.map[y * out.map_width + x] as f64;
                            k += 1;
                        }
                    }
                }
                if k == 0 {
                    return Err(MetricError::EmptyMask);
                }
                s / k as f64
            }
        };
        total += score;
    }
    Ok(total / 3.0)
}

/// FLIP of the tone-mapped pictures (see the module docs): the mean over the selected pixels
/// and the error map (values in `[0, 1]`, row-major).
pub fn flip(
    test: &Picture,
    reference: &Picture,
    scale: f32,
    mask: Option<&[bool]>,
) -> Result<(f64, Vec<f32>)> {
    check(test, reference, mask)?;
    let (w, h) = (test.width as u32, test.height as u32);
    let r = nv_flip::FlipImageRgb8::with_data(w, h, &reference.to_rgb8(scale));
    let t = nv_flip::FlipImageRgb8::with_data(w, h, &test.to_rgb8(scale));
    let map = nv_flip::flip(r, t, nv_flip::DEFAULT_PIXELS_PER_DEGREE).to_vec();
    let (mut s, mut k) = (0.0f64, 0usize);
    for (i, v) in map.iter().enumerate() {
        if selected(mask, i) {
            s += *v as f64;
            k += 1;
        }
    }
    Ok((s / k.max(1) as f64, map))
}

/// Divergences between a method's distribution `F` and the map's `I` on one grid.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct DistributionMetrics {
    /// `sum F log(F / I)` (the paper's eq. 7). Infinite where `F` has mass and `I` none.
    pub kl_fi: f64,
    /// `sum I log(I / F)`: infinite where the method cannot sample light that the map has.
    pub kl_if: f64,
    /// Pearson's chi-square distance `sum (F - I)^2 / I`. Infinite where `F` has mass and `I`
    /// none.
    pub chi2: f64,
}

/// KL(F||I), KL(I||F) and chi-square of two non-negative weight vectors of the same grid, each
/// normalized to sum 1 first. Negative or non-finite weights count as 0.
pub fn distribution_metrics(f: &[f64], i: &[f64]) -> Result<DistributionMetrics> {
    if f.len() != i.len() {
        return Err(MetricError::Other(format!(
            "distributions have {} and {} cells",
            f.len(),
            i.len()
        )));
    }
    let clean = |x: f64| if x.is_finite() && x > 0.0 { x } else { 0.0 };
    let (sf, si): (f64, f64) = (
        f.iter().map(|&x| clean(x)).sum(),
        i.iter().map(|&x| clean(x)).sum(),
    );
    if sf <= 0.0 || si <= 0.0 {
        return Err(MetricError::Other("a distribution has no mass".into()));
    }
    let (mut kl_fi, mut kl_if, mut chi2) = (0.0f64, 0.0f64, 0.0f64);
    for (&a, &b) in f.iter().zip(i) {
        let (p, q) = (clean(a) / sf, clean(b) / si);
        if p > 0.0 {
            kl_fi += if q > 0.0 {
                p * (p / q).ln()
            } else {
                f64::INFINITY
            };
        }
        if q > 0.0 {
            kl_if += if p > 0.0 {
                q * (q / p).ln()
            } else {
                f64::INFINITY
            };
            chi2 += (p - q) * (p - q) / q;
        } else if p > 0.0 {
            chi2 = f64::INFINITY;
        }
    }
    Ok(DistributionMetrics {
        kl_fi: kl_fi.max(0.0),
        kl_if: kl_if.max(0.0),
        chi2,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn pic(w: usize, h: usize, f: impl Fn(usize, usize) -> [f32; 3]) -> Picture {
        let mut px = Vec::new();
        for y in 0..h {
            for x in 0..w {
                px.push(f(x, y));
            }
        }
        Picture::new(w, h, px)
    }

    fn texture(x: usize, y: usize) -> [f32; 3] {
        let v = ((x * 7 + y * 13) % 17) as f32 / 17.0;
        [v, 0.5 * v + 0.2, (x % 5) as f32 / 5.0]
    }

    #[test]
    fn identical_pictures_score_perfectly() {
        let a = pic(32, 24, texture);
        assert_eq!(mse(&a, &a, None).unwrap(), 0.0);
        assert_eq!(psnr_tonemapped(&a, &a, 1.0, None).unwrap(), f64::INFINITY);
        assert_eq!(relmse(&a, &a, None).unwrap(), 0.0);
        assert!((ssim(&a, &a, 1.0, None).unwrap() - 1.0).abs() < 1e-9);
        let (f, map) = flip(&a, &a, 1.0, None).unwrap();
        assert_eq!(f, 0.0);
        assert_eq!(map.len(), 32 * 24);
    }

    #[test]
    fn a_constant_offset_gives_the_hand_computed_values() {
        // Linear 0.25 everywhere against 0.25 + 0.1: mse = 0.01, relMSE = 0.01 / (0.0625 + 0.01).
        let a = pic(16, 16, |_, _| [0.35; 3]);
        let r = pic(16, 16, |_, _| [0.25; 3]);
        assert!((mse(&a, &r, None).unwrap() - 0.01).abs() < 1e-8);
        assert!((relmse(&a, &r, None).unwrap() - 0.01 / 0.0725).abs() < 1e-6);
        // HDR PSNR: peak 0.25, mse 0.01 -> 10 log10(0.0625 / 0.01) = 7.9588 dB.
        assert!((psnr_hdr(&a, &r, None).unwrap() - 7.958_800).abs() < 1e-4);
        // Tone-mapped: 0.35^(1/2.2) - 0.25^(1/2.2) = 0.62052 - 0.53252 = 0.08800 -> 21.11 dB.
        let d = 0.35f64.powf(1.0 / 2.2) - 0.25f64.powf(1.0 / 2.2);
        let want = 10.0 * (1.0 / (d * d)).log10();
        assert!((psnr_tonemapped(&a, &r, 1.0, None).unwrap() - want).abs() < 1e-3);
        assert!((want - 21.11).abs() < 0.01, "{want}");
        // A constant offset keeps the structure but not the luminance term: SSIM < 1.
        let t = pic(32, 32, texture);
        let t2 = pic(32, 32, |x, y| texture(x, y).map(|v| v * 0.5));
        let s = ssim(&t2, &t, 1.0, None).unwrap();
        assert!(s < 0.99 && s > 0.3, "{s}");
        let (f, _) = flip(&t2, &t, 1.0, None).unwrap();
        assert!(f > 0.01 && f < 1.0, "{f}");
    }

    #[test]
    fn masks_select_pixels_and_are_checked() {
        // Error only in the left half; the mask selects the right half.
        let r = pic(32, 32, texture);
        let a = pic(32, 32, |x, y| if x < 16 { [1.0; 3] } else { texture(x, y) });
        let right: Vec<bool> = (0..32 * 32).map(|i| i % 32 >= 16).collect();
        assert_eq!(mse(&a, &r, Some(&right)).unwrap(), 0.0);
        assert!(mse(&a, &r, None).unwrap() > 0.0);
        assert!(relmse(&a, &r, Some(&right)).unwrap() == 0.0);
        let s = ssim(&a, &r, 1.0, Some(&right)).unwrap();
        let all = ssim(&a, &r, 1.0, None).unwrap();
        assert!(s > all, "{s} {all}");
        assert_eq!(
            mse(&a, &r, Some(&[true; 3])),
            Err(MetricError::Mask(3, 1024))
        );
        assert_eq!(
            mse(&a, &r, Some(&vec![false; 1024])),
            Err(MetricError::EmptyMask)
        );
        let small = pic(8, 8, texture);
        assert_eq!(mse(&small, &r, None), Err(MetricError::Size(8, 8, 32, 32)));
    }

    #[test]
    fn block_relmse_sees_bias_and_averages_noise() {
        let r = pic(64, 32, |_, _| [1.0, 1.0, 1.0]);
        // A constant offset survives the block means unchanged.
        let biased = pic(64, 32, |_, _| [1.1, 1.1, 1.1]);
        let want = 0.01 / 1.01;
        assert!((block_relmse(&biased, &r, None, 8).unwrap() - want).abs() < 1e-6);
        assert!((relmse(&biased, &r, None).unwrap() - want).abs() < 1e-6);
        // Zero-mean noise (+-0.5 in a checkerboard) has a large pixel relMSE and cancels in
        // every 8x8 block.
        let noisy = pic(64, 32, |x, y| {
            [1.0 + if (x + y) % 2 == 0 { 0.5 } else { -0.5 }; 3]
        });
        assert!(relmse(&noisy, &r, None).unwrap() > 0.2);
        assert!(block_relmse(&noisy, &r, None, 8).unwrap() < 1e-12);
        // Identical pictures: 0; a mask that leaves no half block is an error.
        assert_eq!(block_relmse(&r, &r, None, 8).unwrap(), 0.0);
        let mut m = vec![false; 64 * 32];
        m[0] = true;
        assert!(block_relmse(&biased, &r, Some(&m), 8).is_err());
        // Only the selected pixels of a block count: bias in a masked-out half is ignored.
        let half = pic(64, 32, |x, _| [if x < 32 { 1.0 } else { 5.0 }; 3]);
        let left: Vec<bool> = (0..64 * 32).map(|i| i % 64 < 32).collect();
        assert_eq!(block_relmse(&half, &r, Some(&left), 8).unwrap(), 0.0);
        assert!(block_relmse(&half, &r, None, 8).unwrap() > 1.0);
        assert!(block_relmse(&r, &r, None, 0).is_err());
    }

    #[test]
    fn tonemap_is_the_papers() {
        assert_eq!(tonemap(-1.0, 1.0), 0.0);
        assert_eq!(tonemap(f32::NAN, 1.0), 0.0);
        assert_eq!(tonemap(5.0, 1.0), 1.0);
        assert!((tonemap(0.5, 1.0) - 0.5f32.powf(1.0 / 2.2)).abs() < 1e-7);
        assert!((tonemap(0.25, 2.0) - 0.5f32.powf(1.0 / 2.2)).abs() < 1e-7);
    }

    #[test]
    fn distribution_metrics_match_hand_computed_values() {
        // Identical distributions (after normalization).
        let d = distribution_metrics(&[1.0, 2.0, 3.0], &[2.0, 4.0, 6.0]).unwrap();
        assert!(d.kl_fi.abs() < 1e-12 && d.kl_if.abs() < 1e-12 && d.chi2.abs() < 1e-12);
        // F = (1/2, 1/2), I = (1/4, 3/4).
        let d = distribution_metrics(&[1.0, 1.0], &[1.0, 3.0]).unwrap();
        let kl_fi = 0.5 * (2.0f64).ln() + 0.5 * (2.0f64 / 3.0).ln();
        let kl_if = 0.25 * (0.5f64).ln() + 0.75 * (1.5f64).ln();
        let chi2 = (0.25f64 * 0.25) / 0.25 + (0.25 * 0.25) / 0.75;
        assert!((d.kl_fi - kl_fi).abs() < 1e-12, "{d:?}");
        assert!((d.kl_if - kl_if).abs() < 1e-12);
        assert!((d.chi2 - chi2).abs() < 1e-12);
        // A method with no mass where the map has light: KL(I||F) is infinite, KL(F||I) finite.
        let d = distribution_metrics(&[1.0, 0.0], &[1.0, 1.0]).unwrap();
        assert!(d.kl_if.is_infinite() && d.kl_fi.is_finite());
        assert!(distribution_metrics(&[0.0], &[1.0]).is_err());
        assert!(distribution_metrics(&[1.0], &[1.0, 2.0]).is_err());
    }
}
