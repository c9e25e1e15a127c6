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

    /// Writes `stem.exr` (linear) and `stem.png` (tonemapped with `exposure` stops). Both are
    /// written to temporary files first and renamed into place only when both succeeded.
    pub fn write(&self, exr: &Path, png: &Path, exposure: f32) -> Result<()> {
        for p in [exr, png] {
            if let Some(dir) = p.parent().filter(|d| !d.as_os_str().is_empty()) {
                std::fs::create_dir_all(dir)
                    .map_err(|e| RenderError::Core(nenv_core::NenvError::io(dir, e)))?;
            }
        }
        write_exr(exr, self.width as usize, self.height as usize, &self.pixels)?;
        write_png(
            png,
            self.width as usize,
            self.height as usize,
            &self.pixels,
            exposure,
        )?;
        Ok(())
    }
}

fn tmp_path(path: &Path) -> std::path::PathBuf {
    let mut name = path.file_name().unwrap_or_default().to_os_string();
    name.push(".tmp");
    path.with_file_name(name)
}

fn write_exr(path: &Path, w: usize, h: usize, px: &[[f32; 3]]) -> Result<()> {
    let tmp = tmp_path(path);
    let r = exr::prelude::write_rgb_file(&tmp, w, h, |x, y| {
        let p = px[y * w + x];
        (p[0], p[1], p[2])
    });
    finish(r.map_err(|e| e.to_string()), &tmp, path)
}

fn write_png(path: &Path, w: usize, h: usize, px: &[[f32; 3]], exposure: f32) -> Result<()> {
    let k = 2f32.powf(exposure);
    let mut bytes = Vec::with_capacity(w * h * 3);
    for p in px {
        for c in p {
            let v = (c * k).max(0.0);
            let v = if v.is_finite() { v } else { 0.0 };
            let s = if v <= 0.003_130_8 {
                12.92 * v
            } else {
                1.055 * v.powf(1.0 / 2.4) - 0.055
            };
            bytes.push((s.clamp(0.0, 1.0) * 255.0 + 0.5) as u8);
        }
    }
    let tmp = tmp_path(path);
    let r = image::save_buffer_with_format(
        &tmp,
        &bytes,
        w as u32,
        h as u32,
        image::ExtendedColorType::Rgb8,
        image::ImageFormat::Png,
    );
    finish(r.map_err(|e| e.to_string()), &tmp, path)
}

fn finish(r: std::result::Result<(), String>, tmp: &Path, path: &Path) -> Result<()> {
    match r {
        Ok(()) => std::fs::rename(tmp, path)
            .map_err(|e| RenderError::Core(nenv_core::NenvError::io(path, e))),
        Err(e) => {
            let _ = std::fs::remove_file(tmp);
            Err(RenderError::Core(nenv_core::NenvError::format(path, e)))
        }
    }
}
