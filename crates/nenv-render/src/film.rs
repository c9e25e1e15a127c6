//! The rendered image and its files: linear EXR and a tonemapped PNG.

use crate::{RenderError, Result};
use std::path::Path;

/// Linear RGB, row-major, row 0 at the top.
#[derive(Clone, Debug, PartialEq)]
pub struct Image {
    pub width: u32,
    pub height: u32,
    pub pixels: Vec<[f32; 3]>,
}

/// The pixels of an image with a channel that is not finite (`inf` or NaN): how many, and the
/// first in row-major order (column `x`, row `y`, its value).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct NonFinite {
    pub count: usize,
    pub total: usize,
    pub x: u32,
    pub y: u32,
    pub value: [f32; 3],
}

impl std::fmt::Display for NonFinite {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "{} of {} pixels are not finite (the first at column {}, row {}: {:?})",
            self.count, self.total, self.x, self.y, self.value
        )
    }
}

impl Image {
    pub fn new(width: u32, height: u32) -> Image {
        Image {
            width,
            height,
            pixels: vec![[0.0; 3]; width as usize * height as usize],
        }
    }

    #[inline]
    pub fn get(&self, x: u32, y: u32) -> [f32; 3] {
        self.pixels[(y * self.width + x) as usize]
    }

    #[inline]
    pub fn set(&mut self, x: u32, y: u32, v: [f32; 3]) {
        self.pixels[(y * self.width + x) as usize] = v;
    }

    /// The pixels that are not finite, or `None` when every pixel is finite.
    pub fn non_finite(&self) -> Option<NonFinite> {
        let bad = |p: &&[f32; 3]| !p.iter().all(|c| c.is_finite());
        let first = self.pixels.iter().position(|p| bad(&p))?;
        Some(NonFinite {
            count: self.pixels.iter().filter(bad).count(),
            total: self.pixels.len(),
            x: (first % self.width as usize) as u32,
            y: (first / self.width as usize) as u32,
            value: self.pixels[first],
        })
    }

    /// Mean of each channel over the image.
    pub fn mean(&self) -> [f64; 3] {
        let mut m = [0.0f64; 3];
        for p in &self.pixels {
            for c in 0..3 {
                m[c] += p[c] as f64;
            }
        }
        let n = self.pixels.len().max(1) as f64;
        m.map(|v| v / n)
    }

    /// Writes `exr` (linear) and `png` (tonemapped with `exposure` stops, sRGB), creating their
    /// folders and replacing existing files. Both are written to temporary files first and moved
    /// into place together (`nenv_core::io::commit`): both files or neither, and neither when a
    /// pixel is not finite (see [`Image::non_finite`]). (`nenv render` applies the command-line
    /// output policy around the same two calls.)
    pub fn write(&self, exr: &Path, png: &Path, exposure: f32) -> Result<()> {
        if let Some(bad) = self.non_finite() {
            return Err(RenderError::Other(format!(
                "{}: {bad}; nothing written",
                exr.display()
            )));
        }
        for p in [exr, png] {
            if let Some(dir) = p.parent().filter(|d| !d.as_os_str().is_empty()) {
                std::fs::create_dir_all(dir)
                    .map_err(|e| RenderError::Core(nenv_core::NenvError::io(dir, e)))?;
            }
        }
        let (w, h) = (self.width as usize, self.height as usize);
        let staged = vec![
            nenv_core::io::stage_exr(exr, w, h, &self.pixels)?,
            nenv_core::io::stage_png(png, w, h, &self.pixels, exposure)?,
        ];
        nenv_core::io::commit(staged, true)?;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn non_finite_pixels_are_counted_and_not_written() {
        let mut img = Image::new(4, 3);
        assert_eq!(img.non_finite(), None);
        img.set(2, 1, [1.0, f32::INFINITY, 0.0]);
        img.set(3, 2, [f32::NAN, 0.0, 0.0]);
        img.set(0, 2, [f32::MAX, 0.0, 0.0]);
        let bad = img.non_finite().unwrap();
        assert_eq!((bad.count, bad.total, bad.x, bad.y), (2, 12, 2, 1));
        assert_eq!(
            bad.to_string(),
            "2 of 12 pixels are not finite (the first at column 2, row 1: [1.0, inf, 0.0])"
        );
        let tmp = tempfile::tempdir().unwrap();
        let (exr, png) = (tmp.path().join("a/i.exr"), tmp.path().join("a/i.png"));
        let e = img.write(&exr, &png, 0.0).unwrap_err().to_string();
        assert!(e.ends_with("pixels are not finite (the first at column 2, row 1: [1.0, inf, 0.0]); nothing written"), "{e}");
        assert!(!exr.exists() && !png.exists() && !tmp.path().join("a").exists());
    }
}
