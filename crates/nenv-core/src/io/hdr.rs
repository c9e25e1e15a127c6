//! Radiance RGBE (`.hdr`) decoding through the `image` crate, with our checks around it.
//!
//! `image` parses the header and the three scanline encodings (new-style per-channel run-length,
//! flat RGBE, old-style `1 1 1 n` repeat markers) and converts RGBE to float as
//! `c * 2^(e - 136)`, `e = 0` being black (as Greg Ward's reference `rgbe.c`, without the half-step
//! offset). `EXPOSURE=` is not applied (like `stb_image`, Mitsuba 3 and pbrt, we take the stored
//! values as the radiance a renderer should see). What we add:
//!
//! - The signature: the first line must start with `#?` (`#?RADIANCE`, `#?RGBE`); `image`'s
//!   lenient mode is used so that any such signature, repeated signature lines, comments and
//!   unparsable `NAME=value` lines are accepted as real files have them.
//! - Sizes before allocating: an empty image or one above [`MAX_WIDTH`] x [`MAX_HEIGHT`] is refused,
//!   and so is a file too short to hold its scanlines in any encoding, so a corrupt header cannot
//!   make us reserve memory the file could never fill.
//! - Messages that say what is wrong ("file is truncated", "unsupported orientation", ...).
//! - A panic inside the decoder on hostile input becomes an ordinary error (as for OpenEXR).
//!
//! Only the standard orientation `-Y H +X W` (rows top to bottom) is supported, and `FORMAT=` must
//! be `32-bit_rle_rgbe` (or absent). Known difference from the reference reader: a scanline narrower
//! than 8 pixels whose first pixel has mantissas `(2, 2, < 128)` is taken as a run-length header
//! (writers store such narrow lines flat); no environment map is that narrow.

use std::io::Cursor;
use std::panic::{catch_unwind, AssertUnwindSafe};

use image::codecs::hdr::HdrDecoder;
use image::{ImageDecoder, ImageError};

use crate::map::{MAX_HEIGHT, MAX_WIDTH};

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
    match catch_unwind(AssertUnwindSafe(|| decode_inner(bytes))) {
        Ok(r) => r,
        Err(_) => Err("the Radiance decoder failed on corrupt data".into()),
    }
}

fn decode_inner(bytes: &[u8]) -> Result<HdrImage, String> {
    if !looks_like_hdr(bytes) {
        return Err("not a Radiance file (no #? signature)".into());
    }
    check_resolution_line(bytes)?;
    let decoder = HdrDecoder::new_nonstrict(Cursor::new(bytes)).map_err(|e| reason(&e))?;
    let (w, h) = decoder.dimensions();
    let (width, height) = (w as usize, h as usize);
    if width == 0 || height == 0 {
        return Err(format!("image is empty ({width}x{height})"));
    }
    if width > MAX_WIDTH || height > MAX_HEIGHT {
        return Err(format!(
            "image size {width}x{height} is above the limit {MAX_WIDTH}x{MAX_HEIGHT}"
        ));
    }
    let need = height * min_scanline_bytes(width);
    if bytes.len() < need {
        return Err(format!(
            "file is truncated ({width}x{height} pixels need at least {need} bytes, the file has {})",
            bytes.len()
        ));
    }
    let mut pixels = vec![[0.0f32; 3]; width * height];
    decoder
        .read_image(bytemuck::cast_slice_mut(&mut pixels))
        .map_err(|e| reason(&e))?;
    Ok(HdrImage {
        width,
        height,
        pixels,
    })
}

/// The fewest bytes any encoding stores a scanline of `width` pixels in: one pixel and enough
/// old-style repeat markers (each multiplies the run by 256), or, for the widths where writers use
/// it, the new-style header and at least one two-byte run per 127 values of each component.
fn min_scanline_bytes(width: usize) -> usize {
    let mut markers = 0;
    let mut covered = 1usize;
    let mut run = 255usize;
    while covered < width {
        covered += run;
        run = run.saturating_mul(256);
        markers += 1;
    }
    let old = 4 * (1 + markers);
    if (8..0x8000).contains(&width) {
        old.min(4 + 4 * 2 * width.div_ceil(127))
    } else {
        old
    }
}

/// Names the faults of the resolution line that `image` reports vaguely: a missing header end, a
/// line that is not `AXIS N AXIS N`, and the orientations other than `-Y H +X W`.
fn check_resolution_line(bytes: &[u8]) -> Result<(), String> {
    let Some(end) = bytes.windows(2).position(|w| w == b"\n\n") else {
        return Err("file is truncated inside the header (no empty line ends it)".into());
    };
    let rest = &bytes[end + 2..];
    let line = match rest.iter().position(|&b| b == b'\n') {
        Some(n) => &rest[..n],
        None => return Err("file is truncated after the header (no resolution line)".into()),
    };
    let line = String::from_utf8_lossy(line.strip_suffix(b"\r").unwrap_or(line)).into_owned();
    let parts: Vec<&str> = line.split_whitespace().collect();
    let bad = || format!("bad resolution line {line:?} (expected \"-Y <height> +X <width>\")");
    let axis = |s: &str| matches!(s, "-Y" | "+Y" | "-X" | "+X");
    let numbers =
        parts.len() == 4 && parts[1].parse::<u64>().is_ok() && parts[3].parse::<u64>().is_ok();
    if !numbers
        || !axis(parts[0])
        || !axis(parts[2])
        || parts[0].as_bytes()[1] == parts[2].as_bytes()[1]
    {
        return Err(bad());
    }
    if parts[0] != "-Y" || parts[2] != "+X" {
        return Err(format!(
            "unsupported orientation {line:?} (only \"-Y H +X W\" is supported)"
        ));
    }
    Ok(())
}

/// A clear reason for an error of the `image` decoder.
fn reason(e: &ImageError) -> String {
    match e {
        ImageError::IoError(io) if io.kind() == std::io::ErrorKind::UnexpectedEof => {
            "file is truncated (the pixel data ends early)".into()
        }
        ImageError::Unsupported(u) => format!("unsupported Radiance file: {u}"),
        other => format!("corrupt Radiance file: {other}"),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// RGBE to float, written from the format's definition (independent of the decoder).
    fn rgbe_to_rgb(p: [u8; 4]) -> [f32; 3] {
        if p[3] == 0 {
            return [0.0; 3];
        }
        let scale = (2.0f64).powi(p[3] as i32 - 136);
        [0, 1, 2].map(|k| (p[k] as f64 * scale) as f32)
    }

    /// The RGBE pixel of a float pixel that came from RGBE (exact; asserted).
    fn rgb_to_rgbe(p: [f32; 3]) -> [u8; 4] {
        let m = p[0].max(p[1]).max(p[2]) as f64;
        if m == 0.0 {
            return [0; 4];
        }
        let e = m.log2().floor() as i32 + 136 - 7;
        let c = p.map(|x| x as f64 * (2.0f64).powi(136 - e));
        for x in c {
            assert!(x.fract() == 0.0 && (0.0..256.0).contains(&x), "{p:?}");
        }
        let px = [c[0] as u8, c[1] as u8, c[2] as u8, e as u8];
        assert_eq!(rgbe_to_rgb(px), p);
        px
    }

    /// A header for a `width x height` file, with the quirks of real files.
    fn header(width: usize, height: usize) -> Vec<u8> {
        format!(
            "#?RADIANCE\n#?RADIANCE\n# Made with a test\nGAMMA=1\nPRIMARIES=0 0 0 0 0 0 0 0\n\
             EXPOSURE=1.0\nEXPOSURE=not a number\nFORMAT=32-bit_rle_rgbe\n\n-Y {height} +X {width}\n"
        )
        .into_bytes()
    }

    /// Encodes a scanline with new-style RLE (runs of >= 3 equal bytes become runs).
    fn encode_new_rle(line: &[[u8; 4]]) -> Vec<u8> {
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

    /// Encodes a scanline flat, with old-style `1 1 1 n` markers for repeats.
    fn encode_old_rle(row: &[[u8; 4]]) -> Vec<u8> {
        let mut out = Vec::new();
        let mut x = 0;
        while x < row.len() {
            out.extend(row[x]);
            let mut run = 1;
            while x + run < row.len() && run < 256 && row[x + run] == row[x] {
                run += 1;
            }
            if run > 1 {
                out.extend([1, 1, 1, (run - 1) as u8]);
            }
            x += run;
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
        let mut f = header(w, h);
        for row in px.chunks(w) {
            f.extend(encode_new_rle(row));
        }
        let img = decode(&f).unwrap();
        assert_eq!((img.width, img.height), (w, h));
        assert_eq!(img.pixels, expect(&px));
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
        // Any `#?` signature, and a 1x1 map.
        let mut f = b"#?RGBE\n\n-Y 1 +X 1\n".to_vec();
        f.extend([128, 64, 0, 129]);
        assert_eq!(decode(&f).unwrap().pixels, vec![[1.0, 0.5, 0.0]]);
    }

    #[test]
    fn a_real_map_decodes_the_same_in_all_three_encodings() {
        let path = concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../../assets/envmaps/noon_grass_1k.hdr"
        );
        let real = decode(&std::fs::read(path).unwrap()).unwrap();
        let (w, h) = (real.width, real.height);
        assert_eq!((w, h), (1024, 512));
        let px: Vec<[u8; 4]> = real.pixels.iter().map(|&p| rgb_to_rgbe(p)).collect();
        let mut rle = header(w, h);
        let mut flat = header(w, h);
        let mut old = header(w, h);
        for row in px.chunks(w) {
            rle.extend(encode_new_rle(row));
            flat.extend(row.iter().flatten());
            old.extend(encode_old_rle(row));
        }
        assert!(old.len() < flat.len());
        for bytes in [&rle, &flat, &old] {
            assert_eq!(decode(bytes).unwrap().pixels, real.pixels);
        }
    }

    #[test]
    fn rgbe_values() {
        let one = |p: [u8; 4]| {
            let mut f = header(1, 1);
            f.extend(p);
            decode(&f).unwrap().pixels[0]
        };
        assert_eq!(one([128, 64, 0, 129]), [1.0, 0.5, 0.0]);
        assert_eq!(one([255, 255, 255, 0]), [0.0; 3]);
        assert!(one([255, 2, 2, 255])[0].is_finite());
        assert!(one([3, 2, 2, 1])[0] > 0.0);
    }

    #[test]
    fn header_errors_are_clear() {
        let err = |s: &[u8]| decode(s).unwrap_err();
        assert!(err(b"").contains("no #? signature"));
        assert!(err(b"P6\n").contains("not a Radiance"));
        assert!(err(b"#?RADIANCE\nFORMAT=32-bit_rle_xyze\n\n-Y 1 +X 1\n").contains("unsupported"));
        for o in ["+Y 4 +X 8", "-Y 4 -X 8", "+X 8 -Y 4", "-X 8 +Y 4"] {
            let f = format!("#?RADIANCE\n\n{o}\n");
            assert!(err(f.as_bytes()).contains("unsupported orientation"), "{o}");
        }
        for o in [
            "-Y 4",
            "-Y x +X 8",
            "-Y 4 +Y 8",
            "-Z 4 +X 8",
            "",
            "-Y 4 +X 8 9",
        ] {
            let f = format!("#?RADIANCE\n\n{o}\n");
            assert!(err(f.as_bytes()).contains("bad resolution"), "{o}");
        }
        assert!(err(b"#?RADIANCE\n\n-Y 0 +X 8\n").contains("empty"));
        assert!(err(b"#?RADIANCE\n\n-Y 4 +X 99999\n").contains("limit"));
        assert!(err(b"#?RADIANCE\n\n-Y 4 +X 99999999999999999999\n").contains("bad resolution"));
        // A header without its end, however long.
        let long = [b"#?RADIANCE\n".to_vec(), vec![b'a'; 100_000]].concat();
        assert!(err(&long).contains("truncated inside the header"));
        assert!(err(b"#?RADIANCE\n\n-Y 4 +X 8").contains("no resolution line"));
    }

    #[test]
    fn sizes_are_checked_before_allocating() {
        // The largest map the limits allow, in a file far too short to hold it: refused before
        // the pixels are allocated (805 MB), naming the bytes it would need.
        let e = decode(b"#?RADIANCE\n\n-Y 8192 +X 8192\n\x02\x02\x20\x00").unwrap_err();
        assert!(
            e.contains("truncated") && e.contains("need at least"),
            "{e}"
        );
        // The bound is a real lower bound: the shortest encodings of a line pass it.
        for w in [1usize, 2, 7, 8, 200, 256, 257, 8192] {
            let mut row = vec![[9, 9, 9, 130]; w];
            row[0] = [200, 1, 1, 130];
            let old = encode_old_rle(&row);
            assert!(old.len() >= min_scanline_bytes(w), "{w}");
            let mut f = header(w, 1);
            f.extend(&old);
            assert_eq!(decode(&f).unwrap().pixels, expect(&row), "{w}");
            if (8..0x8000).contains(&w) {
                assert!(encode_new_rle(&row).len() >= min_scanline_bytes(w), "{w}");
            }
        }
    }

    #[test]
    fn corrupt_scanlines_are_errors() {
        let w = 16;
        let cases: Vec<(Vec<u8>, &str)> = vec![
            // A run that overruns the line.
            ([2, 2, 0, 16, 128 + 17, 5].to_vec(), "corrupt"),
            // A zero-length span, then nothing.
            ([2, 2, 0, 16, 0].to_vec(), "truncated"),
            // An old-style run first in the line.
            ([1, 1, 1, 3].to_vec(), "corrupt"),
        ];
        for (body, want) in cases {
            let mut f = header(w, 1);
            f.extend(&body);
            f.extend([0u8; 8]);
            let e = decode(&f).unwrap_err();
            assert!(e.contains(want), "{body:?}: {e}");
        }
        // Zero-length old-style runs are no-ops, however many (no overflow, in any build).
        let mut f = header(4, 1);
        f.extend(
            [
                [7, 7, 7, 130].to_vec(),
                [1, 1, 1, 0].repeat(12),
                [7, 7, 7, 130].repeat(3),
            ]
            .concat(),
        );
        assert_eq!(
            decode(&f).unwrap().pixels,
            vec![rgbe_to_rgb([7, 7, 7, 130]); 4]
        );
        // Missing rows.
        let mut f = header(w, 2);
        f.extend(encode_new_rle(&[[1, 2, 3, 4]; 16]));
        f.extend([0u8; 10]);
        let e = decode(&f).unwrap_err();
        assert!(e.contains("truncated"), "{e}");
    }
}
