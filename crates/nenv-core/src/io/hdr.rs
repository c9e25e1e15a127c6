//! Radiance RGBE (`.hdr`, `.pic`) decoding, written here rather than taken from `image`.
//!
//! Why our own: the format is small, and we need full control over what real files do and over
//! every failure. Files in the wild repeat the `#?RADIANCE` signature line, carry `# comment`,
//! `GAMMA=`, `PRIMARIES=`, `EXPOSURE=` and other `NAME=value` lines, and may store scanlines in
//! three ways; a truncated or corrupt file must give an error that says what is wrong, never a panic
//! and never an out-of-bounds write.
//!
//! What is decoded:
//! - Header: the first line starts with `#?`; then lines up to an empty line. `FORMAT=` must be
//!   `32-bit_rle_rgbe` (or absent); `32-bit_rle_xyze` is refused as unsupported. All other lines
//!   (comments, a repeated signature, `GAMMA=`, `PRIMARIES=`, `EXPOSURE=`, `SOFTWARE=`, ...) are
//!   skipped. `EXPOSURE=` is deliberately not applied: like `stb_image`, Mitsuba 3 and pbrt, we take
//!   the stored values as the radiance a renderer should see.
//! - Resolution line: only the standard `-Y H +X W` (rows top to bottom, columns left to right);
//!   any other orientation is an "unsupported orientation" error.
//! - Scanlines: new-style run-length encoding (per-channel runs, `2 2 hi lo` line header), flat
//!   (uncompressed) RGBE, and old-style RLE (`1 1 1 n` repeat markers), detected per scanline.
//! - RGBE to float: `c * 2^(e - 136)`, `e = 0` is black (as Greg Ward's reference `rgbe.c`, without
//!   the half-step offset, so black stays exactly 0).

use crate::map::{MAX_HEIGHT, MAX_WIDTH};

/// Longest header we accept before deciding the file is not an HDR image.
const MAX_HEADER_BYTES: usize = 64 * 1024;

/// A decoded Radiance image: `width * height` linear RGB pixels, row 0 at the top.
#[derive(Debug)]
pub(crate) struct HdrImage {
    pub width: usize,
    pub height: usize,
    pub pixels: Vec<[f32; 3]>,
}

/// Whether the bytes start like a Radiance file.
pub(crate) fn looks_like_hdr(bytes: &[u8]) -> bool {
    bytes.starts_with(b"#?")
}

/// Decodes a whole Radiance file held in memory. Errors are plain reasons; the caller adds the path.
pub(crate) fn decode(bytes: &[u8]) -> Result<HdrImage, String> {
    let (width, height, rgbe) = decode_rgbe(bytes)?;
    Ok(HdrImage {
        width,
        height,
        pixels: rgbe.into_iter().map(rgbe_to_rgb).collect(),
    })
}

/// Decodes the header and scanlines into raw RGBE pixels: `(width, height, pixels)`.
fn decode_rgbe(bytes: &[u8]) -> Result<(usize, usize, Vec<[u8; 4]>), String> {
    let mut cur = Cursor { bytes, pos: 0 };
    let (width, height) = read_header(&mut cur)?;
    // Reserve no more than the file could describe, so a corrupt size cannot exhaust memory.
    let mut pixels = Vec::with_capacity((width * height).min(bytes.len()));
    let mut line = vec![[0u8; 4]; width];
    for row in 0..height {
        read_scanline(&mut cur, &mut line)
            .map_err(|e| format!("scanline {row} of {height}: {e}"))?;
        pixels.extend_from_slice(&line);
    }
    Ok((width, height, pixels))
}

/// Converts one RGBE pixel to linear RGB.
#[inline]
pub(crate) fn rgbe_to_rgb(p: [u8; 4]) -> [f32; 3] {
    if p[3] == 0 {
        return [0.0; 3];
    }
    // 2^(e - 136) for e in 1..=255 lies in [2^-135, 2^119]: representable, subnormal at the bottom.
    let scale = (2.0f64).powi(p[3] as i32 - 136) as f32;
    [
        p[0] as f32 * scale,
        p[1] as f32 * scale,
        p[2] as f32 * scale,
    ]
}

/// A read position in the file's bytes; every read checks the bounds.
struct Cursor<'a> {
    bytes: &'a [u8],
    pos: usize,
}

impl Cursor<'_> {
    fn byte(&mut self) -> Result<u8, String> {
        let b = *self
            .bytes
            .get(self.pos)
            .ok_or_else(|| "file is truncated".to_string())?;
        self.pos += 1;
        Ok(b)
    }

    fn take(&mut self, n: usize) -> Result<&[u8], String> {
        let end = self
            .pos
            .checked_add(n)
            .filter(|&e| e <= self.bytes.len())
            .ok_or_else(|| "file is truncated".to_string())?;
        let s = &self.bytes[self.pos..end];
        self.pos = end;
        Ok(s)
    }

    fn peek4(&self) -> Option<[u8; 4]> {
        let s = self.bytes.get(self.pos..self.pos + 4)?;
        Some([s[0], s[1], s[2], s[3]])
    }

    /// One header line without its `\n`; fails past [`MAX_HEADER_BYTES`].
    fn line(&mut self) -> Result<&[u8], String> {
        let start = self.pos;
        loop {
            if self.pos - start > MAX_HEADER_BYTES || self.pos >= MAX_HEADER_BYTES * 2 {
                return Err("header is too long (no end of header found)".into());
            }
            match self.byte() {
                Ok(b'\n') => return Ok(&self.bytes[start..self.pos - 1]),
                Ok(_) => {}
                Err(_) => return Err("file is truncated inside the header".into()),
            }
        }
    }
}

/// Reads the header and resolution line, returning `(width, height)`.
fn read_header(cur: &mut Cursor) -> Result<(usize, usize), String> {
    let first = cur.line()?;
    if !first.starts_with(b"#?") {
        return Err("not a Radiance file (no #? signature)".into());
    }
    loop {
        let line = cur.line()?;
        let line = trim_cr(line);
        if line.is_empty() {
            break;
        }
        if let Some(fmt) = line.strip_prefix(b"FORMAT=") {
            let fmt = String::from_utf8_lossy(fmt);
            match fmt.trim() {
                "32-bit_rle_rgbe" => {}
                other => return Err(format!("unsupported pixel format {other:?}")),
            }
        }
        // Comments, a repeated signature line, GAMMA=, PRIMARIES=, EXPOSURE=, ...: skipped.
    }
    let res = cur.line()?;
    let res = String::from_utf8_lossy(trim_cr(res)).into_owned();
    parse_resolution(&res)
}

fn trim_cr(line: &[u8]) -> &[u8] {
    line.strip_suffix(b"\r").unwrap_or(line)
}

/// Parses `-Y H +X W`; other valid orientations are refused by name.
fn parse_resolution(line: &str) -> Result<(usize, usize), String> {
    let parts: Vec<&str> = line.split_whitespace().collect();
    let bad = || format!("bad resolution line {line:?} (expected \"-Y <height> +X <width>\")");
    if parts.len() != 4 {
        return Err(bad());
    }
    let axes_ok = |a: &str, b: &str| {
        let valid = |s: &str| matches!(s, "-Y" | "+Y" | "-X" | "+X");
        valid(a) && valid(b) && a.as_bytes()[1] != b.as_bytes()[1]
    };
    if !axes_ok(parts[0], parts[2]) {
        return Err(bad());
    }
    let n0: usize = parts[1].parse().map_err(|_| bad())?;
    let n1: usize = parts[3].parse().map_err(|_| bad())?;
    if parts[0] != "-Y" || parts[2] != "+X" {
        return Err(format!(
            "unsupported orientation {:?} (only \"-Y H +X W\" is supported)",
            format!("{} {} {} {}", parts[0], n0, parts[2], n1)
        ));
    }
    let (height, width) = (n0, n1);
    if width == 0 || height == 0 {
        return Err(format!("image is empty ({width}x{height})"));
    }
    if width > MAX_WIDTH || height > MAX_HEIGHT {
        return Err(format!(
            "image size {width}x{height} is above the limit {MAX_WIDTH}x{MAX_HEIGHT}"
        ));
    }
    Ok((width, height))
}

/// Reads one scanline of `line.len()` pixels in whichever of the three encodings it uses.
fn read_scanline(cur: &mut Cursor, line: &mut [[u8; 4]]) -> Result<(), String> {
    let w = line.len();
    if (8..0x8000).contains(&w) {
        if let Some([2, 2, hi, lo]) = cur.peek4() {
            if hi & 0x80 == 0 {
                let n = ((hi as usize) << 8) | lo as usize;
                if n != w {
                    return Err(format!(
                        "run-length line header says {n} pixels, image has {w}"
                    ));
                }
                cur.pos += 4;
                return read_new_rle(cur, line);
            }
        }
    }
    read_flat_or_old_rle(cur, line)
}

/// New-style RLE: the four components one after the other, each as runs and literal spans.
fn read_new_rle(cur: &mut Cursor, line: &mut [[u8; 4]]) -> Result<(), String> {
    let w = line.len();
    for ch in 0..4 {
        let mut x = 0;
        while x < w {
            let code = cur.byte()? as usize;
            if code > 128 {
                let n = code - 128;
                if x + n > w {
                    return Err("run-length data overruns the scanline".into());
                }
                let v = cur.byte()?;
                for p in &mut line[x..x + n] {
                    p[ch] = v;
                }
                x += n;
            } else {
                if code == 0 {
                    return Err("run-length data has a zero-length span".into());
                }
                if x + code > w {
                    return Err("run-length data overruns the scanline".into());
                }
                let vals = cur.take(code)?;
                for (p, &v) in line[x..x + code].iter_mut().zip(vals) {
                    p[ch] = v;
                }
                x += code;
            }
        }
    }
    Ok(())
}

/// Flat RGBE pixels, where `1 1 1 n` repeats the previous pixel `n << shift` times (old-style RLE,
/// `shift` growing by 8 for each consecutive marker).
fn read_flat_or_old_rle(cur: &mut Cursor, line: &mut [[u8; 4]]) -> Result<(), String> {
    let w = line.len();
    let mut x = 0;
    let mut shift = 0u32;
    while x < w {
        let p = cur.take(4)?;
        let p = [p[0], p[1], p[2], p[3]];
        if p[0] == 1 && p[1] == 1 && p[2] == 1 {
            if x == 0 {
                return Err("old-style run at the start of a scanline".into());
            }
            if shift > 16 {
                return Err("old-style run is too long".into());
            }
            let n = (p[3] as usize) << shift;
            if x + n > w {
                return Err("old-style run overruns the scanline".into());
            }
            let prev = line[x - 1];
            for q in &mut line[x..x + n] {
                *q = prev;
            }
            x += n;
            shift += 8;
        } else {
            line[x] = p;
            x += 1;
            shift = 0;
        }
    }
    Ok(())
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;

    /// A header for a `width x height` file, with the quirks of real files.
    pub(crate) fn header(width: usize, height: usize) -> Vec<u8> {
        format!(
            "#?RADIANCE\n#?RADIANCE\n# Made with a test\nGAMMA=1\nPRIMARIES=0 0 0 0 0 0 0 0\n\
             EXPOSURE=1.0\nFORMAT=32-bit_rle_rgbe\n\n-Y {height} +X {width}\n"
        )
        .into_bytes()
    }

    /// Encodes a scanline with new-style RLE (runs of >= 3 equal bytes become runs).
    pub(crate) fn encode_new_rle(line: &[[u8; 4]]) -> Vec<u8> {
        let w = line.len();
        let mut out = vec![2, 2, (w >> 8) as u8, (w & 0xff) as u8];
        for ch in 0..4 {
            let vals: Vec<u8> = line.iter().map(|p| p[ch]).collect();
            let mut x = 0;
            while x < w {
                let mut run = 1;
                while x + run < w && run < 127 && vals[x + run] == vals[x] {
                    run += 1;
                }
                if run >= 3 {
                    out.push(128 + run as u8);
                    out.push(vals[x]);
                    x += run;
                } else {
                    let start = x;
                    while x < w && x - start < 128 {
                        if x + 2 < w && vals[x] == vals[x + 1] && vals[x] == vals[x + 2] {
                            break;
                        }
                        x += 1;
                    }
                    out.push((x - start) as u8);
                    out.extend_from_slice(&vals[start..x]);
                }
            }
        }
        out
    }

    fn pattern(w: usize, h: usize) -> Vec<[u8; 4]> {
        (0..w * h)
            .map(|i| {
                let (r, c) = (i / w, i % w);
                // Long runs in some rows and varied bytes in others; never a `1 1 1` marker.
                if r % 2 == 0 {
                    [200, 100, 50, 130]
                } else {
                    [
                        (c * 7 % 250) as u8 + 2,
                        (r * 3) as u8 + 2,
                        9,
                        120 + (c % 20) as u8,
                    ]
                }
            })
            .collect()
    }

    fn expect(px: &[[u8; 4]]) -> Vec<[f32; 3]> {
        px.iter().map(|&p| rgbe_to_rgb(p)).collect()
    }

    #[test]
    fn decodes_new_rle_flat_and_old_rle() {
        let (w, h) = (37, 5);
        let px = pattern(w, h);
        // New-style RLE.
        let mut f = header(w, h);
        for row in px.chunks(w) {
            f.extend(encode_new_rle(row));
        }
        let img = decode(&f).unwrap();
        assert_eq!((img.width, img.height), (w, h));
        assert_eq!(img.pixels, expect(&px));
        // Flat.
        let mut f = header(w, h);
        f.extend(px.iter().flatten());
        assert_eq!(decode(&f).unwrap().pixels, expect(&px));
        // Old-style RLE: a pixel then `1 1 1 n` repeats; a second marker multiplies by 256.
        let (w, h) = (300, 1);
        let mut f = header(w, h);
        f.extend([10, 20, 30, 128]);
        f.extend([1, 1, 1, 43]); // 43 more
        f.extend([1, 1, 1, 1]); // 256 more: 300 in all
        let img = decode(&f).unwrap();
        assert_eq!(img.pixels, vec![rgbe_to_rgb([10, 20, 30, 128]); 300]);
    }

    #[test]
    fn a_real_map_decodes_the_same_in_all_three_encodings() {
        let path = concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../../assets/envmaps/noon_grass_1k.hdr"
        );
        let real = std::fs::read(path).unwrap();
        let (w, h, px) = decode_rgbe(&real).unwrap();
        assert_eq!((w, h), (1024, 512));
        // Re-encode as new-style RLE (our encoder), flat, and old-style RLE.
        let mut rle = header(w, h);
        let mut flat = header(w, h);
        let mut old = header(w, h);
        for row in px.chunks(w) {
            rle.extend(encode_new_rle(row));
            flat.extend(row.iter().flatten());
            let mut x = 0;
            while x < w {
                old.extend(row[x]);
                let mut run = 1;
                while x + run < w && run < 255 && row[x + run] == row[x] {
                    run += 1;
                }
                if run > 1 {
                    old.extend([1, 1, 1, (run - 1) as u8]);
                }
                x += run;
            }
        }
        assert!(old.len() < flat.len());
        for bytes in [&rle, &flat, &old] {
            assert_eq!(decode_rgbe(bytes).unwrap(), (w, h, px.clone()));
        }
    }

    #[test]
    fn narrow_images_are_flat() {
        // Below 8 pixels the new-style header is never used; a `2 2 ..` pixel is a pixel.
        let mut f = header(2, 1);
        f.extend([2, 2, 0, 2, 5, 6, 7, 129]);
        let img = decode(&f).unwrap();
        assert_eq!(img.pixels, expect(&[[2, 2, 0, 2], [5, 6, 7, 129]]));
    }

    #[test]
    fn rgbe_values() {
        assert_eq!(rgbe_to_rgb([128, 64, 0, 129]), [1.0, 0.5, 0.0]);
        assert_eq!(rgbe_to_rgb([255, 255, 255, 0]), [0.0; 3]);
        assert!(rgbe_to_rgb([255, 1, 1, 255])[0].is_finite());
        assert!(rgbe_to_rgb([1, 1, 1, 1])[0] > 0.0);
    }

    #[test]
    fn header_errors_are_clear() {
        let err = |s: &[u8]| decode(s).unwrap_err();
        assert!(err(b"").contains("truncated"));
        assert!(err(b"P6\n").contains("not a Radiance"));
        assert!(err(b"#?RADIANCE\nFORMAT=32-bit_rle_xyze\n\n-Y 1 +X 1\n").contains("unsupported"));
        for o in ["+Y 4 +X 8", "-Y 4 -X 8", "+X 8 -Y 4", "-X 8 +Y 4"] {
            let f = format!("#?RADIANCE\n\n{o}\n");
            assert!(err(f.as_bytes()).contains("unsupported orientation"), "{o}");
        }
        for o in ["-Y 4", "-Y x +X 8", "-Y 4 +Y 8", "-Z 4 +X 8", ""] {
            let f = format!("#?RADIANCE\n\n{o}\n");
            assert!(err(f.as_bytes()).contains("bad resolution"), "{o}");
        }
        assert!(err(b"#?RADIANCE\n\n-Y 0 +X 8\n").contains("empty"));
        assert!(err(b"#?RADIANCE\n\n-Y 4 +X 99999\n").contains("limit"));
        let long = [b"#?RADIANCE\n".to_vec(), vec![b'a'; MAX_HEADER_BYTES + 10]].concat();
        assert!(err(&long).contains("too long"));
    }

    #[test]
    fn corrupt_scanlines_are_errors() {
        let w = 16;
        // A run that overruns the line.
        let mut f = header(w, 1);
        f.extend([2, 2, 0, 16, 128 + 17, 5]);
        assert!(decode(&f).unwrap_err().contains("overruns"));
        // A zero-length span.
        let mut f = header(w, 1);
        f.extend([2, 2, 0, 16, 0]);
        assert!(decode(&f).unwrap_err().contains("zero-length"));
        // A line header with the wrong width.
        let mut f = header(w, 1);
        f.extend([2, 2, 0, 15]);
        assert!(decode(&f).unwrap_err().contains("says 15"));
        // An old-style run first in the line.
        let mut f = header(w, 1);
        f.extend([1, 1, 1, 3]);
        assert!(decode(&f).unwrap_err().contains("start of a scanline"));
        // Missing rows.
        let mut f = header(w, 2);
        f.extend(encode_new_rle(&[[1, 2, 3, 4]; 16]));
        let e = decode(&f).unwrap_err();
        assert!(e.contains("scanline 1") && e.contains("truncated"), "{e}");
    }
}
