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
    /// into place together (`nenv_core::io::commit`): both files or neither. (`nenv render` applies
    /// the command-line output policy around the same two calls.)
    pub fn write(&self, exr: &Path, png: &Path, exposure: f32) -> Result<()> {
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
