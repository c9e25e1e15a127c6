//! PNG pictures for the report: tone-mapped renders and reconstructions, FLIP error maps, and
//! densities on a log scale.

use crate::error::{EvalError, Result};
use crate::metrics::Picture;

/// PNG bytes of 8-bit RGB pixels.
pub fn rgb8_png(rgb: &[u8], width: usize, height: usize) -> Result<Vec<u8>> {
    let mut out = Vec::new();
    image::ImageEncoder::write_image(
        image::codecs::png::PngEncoder::new(&mut out),
        rgb,
        width as u32,
        height as u32,
        image::ExtendedColorType::Rgb8,
    )
    .map_err(|e| EvalError::Other(format!("PNG encoding failed: {e}")))?;
    Ok(out)
}

/// A picture tone-mapped as the metrics see it ([`crate::metrics::tonemap`]).
pub fn picture_png(p: &Picture, scale: f32) -> Result<Vec<u8>> {
    rgb8_png(&p.to_rgb8(scale), p.width, p.height)
}

/// A FLIP error map (values in `[0, 1]`) with FLIP's magma colour map.
pub fn flip_png(map: &[f32], width: usize, height: usize) -> Result<Vec<u8>> {
    let lut = nv_flip::magma_lut();
    let img = nv_flip::FlipImageFloat::with_data(width as u32, height as u32, map);
    let rgb = img.apply_color_lut(&lut).to_vec();
    rgb8_png(&rgb, width, height)
}

/// Densities on a grey log scale: white at `range.1`, black at `range.0` and below.
pub fn density_png(pdf: &[f32], width: usize, height: usize, range: (f32, f32)) -> Result<Vec<u8>> {
    let (lo, hi) = (range.0.max(1e-30).ln(), range.1.max(1e-30).ln());
    let span = (hi - lo).max(1e-6);
    let rgb: Vec<u8> = pdf
        .iter()
        .flat_map(|&p| {
            let t = if p > 0.0 && p.is_finite() {
                ((p.ln() - lo) / span).clamp(0.0, 1.0)
            } else {
                0.0
            };
            let g = (t * 255.0 + 0.5) as u8;
            [g, g, g]
        })
        .collect();
    rgb8_png(&rgb, width, height)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pictures_decode_back_to_their_size() {
        let p = Picture::new(6, 4, vec![[0.5, 0.2, 2.0]; 24]);
        for png in [
            picture_png(&p, 1.0).unwrap(),
            flip_png(&[0.3; 24], 6, 4).unwrap(),
            density_png(&[1.0; 24], 6, 4, (0.01, 10.0)).unwrap(),
        ] {
            let img = image::load_from_memory(&png).unwrap();
            assert_eq!((img.width(), img.height()), (6, 4));
        }
        let d = density_png(&[10.0, 0.0, 0.1, 1e9], 4, 1, (0.1, 10.0)).unwrap();
        let img = image::load_from_memory(&d).unwrap().to_rgb8();
        let g: Vec<u8> = img.pixels().map(|p| p[0]).collect();
        assert_eq!(g, vec![255, 0, 0, 255]);
    }
}
