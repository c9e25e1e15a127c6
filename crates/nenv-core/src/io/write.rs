//! Writing pictures: linear OpenEXR and tonemapped sRGB PNG, both all-or-nothing.
//!
//! Every file is first written to a temporary file in the destination folder and then renamed
//! over the destination, so a reader never sees a half-written file and a failed write leaves no
//! debris (see [`write_atomic`], also used by the `npy` writer).

use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};

use crate::{NenvError, Result};

/// Writes a file through `fill`, atomically: a temporary sibling file, flushed and synced, then
/// renamed into place. On any error the temporary file is removed and the destination untouched.
pub(crate) fn write_atomic<F>(path: &Path, fill: F) -> Result<()>
where
    F: FnOnce(&mut BufWriter<File>) -> std::result::Result<(), String>,
{
    static COUNTER: AtomicU64 = AtomicU64::new(0);
    let dir = match path.parent() {
        Some(p) if !p.as_os_str().is_empty() => p.to_path_buf(),
        _ => PathBuf::from("."),
    };
    let name = path
        .file_name()
        .ok_or_else(|| NenvError::format(path, "not a file path"))?
        .to_string_lossy()
        .into_owned();
    let tmp = dir.join(format!(
        ".{name}.tmp-{}-{}",
        std::process::id(),
        COUNTER.fetch_add(1, Ordering::Relaxed)
    ));
    let result = (|| {
        let file = File::create(&tmp).map_err(|e| NenvError::io(path, e))?;
        let mut w = BufWriter::new(file);
        fill(&mut w).map_err(|reason| NenvError::format(path, reason))?;
        let file = w
            .into_inner()
            .map_err(|e| NenvError::io(path, e.into_error()))?;
        file.sync_all().map_err(|e| NenvError::io(path, e))?;
        std::fs::rename(&tmp, path).map_err(|e| NenvError::io(path, e))
    })();
    if result.is_err() {
        let _ = std::fs::remove_file(&tmp);
    }
    result
}

/// Writes `bytes` to `path` atomically (temporary sibling file, then rename).
pub fn write_bytes(path: &Path, bytes: &[u8]) -> Result<()> {
    write_atomic(path, |w| {
        std::io::Write::write_all(w, bytes).map_err(|e| e.to_string())
    })
}

fn check_size(path: &Path, width: usize, height: usize, n: usize) -> Result<()> {
    if width == 0 || height == 0 || width.checked_mul(height) != Some(n) {
        return Err(NenvError::format(
            path,
            format!("cannot write {n} pixels as a {width}x{height} image"),
        ));
    }
    Ok(())
}

/// Writes linear float32 RGB pixels (row-major, row 0 at the top) as an OpenEXR file
/// (ZIP-compressed scanlines).
pub fn write_exr(path: &Path, width: usize, height: usize, rgb: &[[f32; 3]]) -> Result<()> {
    use exr::prelude::{Encoding, Image, SpecificChannels, WritableImage};
    check_size(path, width, height, rgb.len())?;
    write_atomic(path, |w| {
        let channels = SpecificChannels::rgb(|p: exr::math::Vec2<usize>| {
            let [r, g, b] = rgb[p.1 * width + p.0];
            (r, g, b)
        });
        let image =
            Image::from_encoded_channels((width, height), Encoding::SMALL_LOSSLESS, channels);
        image
            .write()
            .to_buffered(w)
            .map_err(|e| format!("writing OpenEXR failed: {e}"))
    })
}

/// sRGB transfer function of a linear value in `[0, 1]`.
#[inline]
fn srgb_encode(x: f32) -> f32 {
    if x <= 0.003_130_8 {
        12.92 * x
    } else {
        1.055 * x.powf(1.0 / 2.4) - 0.055
    }
}

/// The 8-bit sRGB value of a linear value after scaling by `2^exposure`: clamped to `[0, 1]`,
/// sRGB-encoded and rounded. NaN and negative values give 0.
#[inline]
pub fn tonemap_srgb8(x: f32, exposure: f32) -> u8 {
    let v = x * exposure.exp2();
    let v = if v.is_nan() { 0.0 } else { v.clamp(0.0, 1.0) };
    (srgb_encode(v) * 255.0 + 0.5) as u8
}

/// Writes linear RGB pixels as an 8-bit sRGB PNG: each value is multiplied by `2^exposure`
/// (exposure in stops), clamped to `[0, 1]` and sRGB-encoded.
pub fn write_png(
    path: &Path,
    width: usize,
    height: usize,
    rgb: &[[f32; 3]],
    exposure: f32,
) -> Result<()> {
    check_size(path, width, height, rgb.len())?;
    let (w32, h32) = match (u32::try_from(width), u32::try_from(height)) {
        (Ok(w), Ok(h)) => (w, h),
        _ => return Err(NenvError::format(path, "image too large for PNG")),
    };
    let bytes: Vec<u8> = rgb
        .iter()
        .flat_map(|p| p.map(|x| tonemap_srgb8(x, exposure)))
        .collect();
    write_atomic(path, |w| {
        image::ImageEncoder::write_image(
            image::codecs::png::PngEncoder::new(w),
            &bytes,
            w32,
            h32,
            image::ExtendedColorType::Rgb8,
        )
        .map_err(|e| format!("writing PNG failed: {e}"))?;
        Ok(())
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::io::Write;

    #[test]
    fn tonemap_is_srgb_and_clamps() {
        assert_eq!(tonemap_srgb8(0.0, 0.0), 0);
        assert_eq!(tonemap_srgb8(1.0, 0.0), 255);
        assert_eq!(tonemap_srgb8(100.0, 0.0), 255);
        assert_eq!(tonemap_srgb8(f32::NAN, 0.0), 0);
        assert_eq!(tonemap_srgb8(-1.0, 0.0), 0);
        // Linear 0.5 is sRGB 0.7354 (188); one stop down from 1.0 is the same; 0.001 is linear.
        assert_eq!(tonemap_srgb8(0.5, 0.0), 188);
        assert_eq!(tonemap_srgb8(1.0, -1.0), 188);
        assert_eq!(tonemap_srgb8(0.000_25, 2.0), 3);
    }

    #[test]
    fn failed_writes_leave_nothing() {
        let dir = std::env::temp_dir().join(format!("nenv-write-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("x.bin");
        let err = write_atomic(&path, |_| Err("boom".into())).unwrap_err();
        assert!(err.to_string().contains("x.bin") && err.to_string().contains("boom"));
        assert_eq!(std::fs::read_dir(&dir).unwrap().count(), 0);
        write_atomic(&path, |w| w.write_all(b"ok").map_err(|e| e.to_string())).unwrap();
        assert_eq!(std::fs::read(&path).unwrap(), b"ok");
        assert_eq!(std::fs::read_dir(&dir).unwrap().count(), 1);
        let bad = dir.join("no-such-dir").join("y.exr");
        assert!(write_exr(&bad, 1, 1, &[[1.0; 3]]).is_err());
        assert!(write_png(&path, 2, 2, &[[1.0; 3]], 0.0).is_err());
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
