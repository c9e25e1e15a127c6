//! Reading and writing environment maps.
//!
//! - [`load_map`] reads Radiance `.hdr` (through the `image` crate, with our size checks; see
//!   `hdr.rs`) and OpenEXR (through the `exr` crate), recognised by their first bytes rather than
//!   the file name, then validates the pixels (see [`ValidationReport`] and [`InvalidPolicy`]).
//! - Writing is all-or-nothing (see `write.rs`): [`stage`] writes a file to a temporary sibling,
//!   [`commit`] moves one or several staged files into place together, and [`abandon_pending`]
//!   removes what an interrupted process was writing. [`write_exr`], [`write_png`] and
//!   [`write_bytes`] stage and commit one file.
//! - [`sha256_file`] hashes a source map for the manifests that record where data came from.
//!
//! Every error names the file and the cause; no input makes these functions panic.

mod exr;
mod hdr;
mod input;
mod validate;
mod write;

pub use input::{check_input, read_input, read_input_text, MAX_INPUT_BYTES};
pub use validate::{BadValue, InvalidPolicy, ValidationReport};
pub use write::{
    abandon_pending, commit, parent_dir, plain_os_error, probe_writable, publish_dir,
    remove_on_interrupt, stage, stage_bytes, stage_exr, stage_exr_with, stage_png, tonemap_srgb8,
    write_bytes, write_exr, write_png, DirCleanup, DirGuard, Sink, Staged,
};

use std::path::Path;

use crate::{EnvMap, NenvError, Result};

/// Options for [`load_map`].
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct LoadOptions {
    /// What to do with NaN, infinite and negative pixels.
    pub invalid: InvalidPolicy,
}

/// A loaded, validated map with the report of what validation found (and replaced).
#[derive(Clone, Debug)]
pub struct LoadedMap {
    /// The map, validated.
    pub map: EnvMap,
    /// What validation found (and replaced, under [`InvalidPolicy::ReplaceWithZero`]).
    pub report: ValidationReport,
    /// What the decoder did not read (other layers, chroma channels), one line each.
    pub notes: Vec<String>,
}

impl LoadedMap {
    /// Lines to show the user (empty when the map was clean and read whole).
    pub fn warnings(&self) -> Vec<String> {
        let mut w = self.notes.clone();
        w.extend(self.report.warnings());
        w
    }
}

/// Loads a `.hdr` or `.exr` map and validates it according to `opts`.
pub fn load_map(path: &Path, opts: &LoadOptions) -> Result<LoadedMap> {
    let bytes = read_input(path, "map", MAX_INPUT_BYTES)?;
    load_map_from_bytes(path, &bytes, opts)
}

/// As [`load_map`], from bytes already in memory; `path` is only used in messages.
pub fn load_map_from_bytes(path: &Path, bytes: &[u8], opts: &LoadOptions) -> Result<LoadedMap> {
    let (width, height, mut pixels, notes) =
        decode_any(bytes).map_err(|r| NenvError::format(path, r))?;
    let mut report = ValidationReport::scan(&pixels, width);
    if !report.is_clean() {
        match opts.invalid {
            InvalidPolicy::Error => {
                return Err(NenvError::InvalidPixels {
                    path: path.to_path_buf(),
                    reason: report.summary(),
                })
            }
            InvalidPolicy::ReplaceWithZero => {
                validate::replace_invalid(&mut pixels);
                report.replaced = true;
            }
        }
    }
    let map =
        EnvMap::new(width, height, pixels).map_err(|e| NenvError::format(path, e.to_string()))?;
    check_energy(&map).map_err(|r| NenvError::format(path, r))?;
    Ok(LoadedMap { map, report, notes })
}

/// The largest energy of a map's channel (`integral of L_c d(omega)`) nenv accepts:
/// `f32::MAX / 2^24`, about 2.0e31.
///
/// Samplers, renders and estimates compute in float32: an estimate `L / pdf` is about the map's
/// energy (`4 pi L` for a constant map), and a pixel sums up to millions of them. A map whose
/// energy comes near `f32::MAX` (a constant 3e38 has 3.8e39) would give infinite pixels and
/// estimates, so it is refused rather than silently computed wrong; the 2^24 of headroom covers
/// the sums of 16 million samples. Scaling it down is the user's choice (nenv would not know to
/// scale the results back); no physical map comes near (a sun of 1e9 over 1e-4 sr is 1e5).
pub const MAX_MAP_ENERGY: f64 = f32::MAX as f64 / (1u64 << 24) as f64;

/// Refuses a map whose energy is above [`MAX_MAP_ENERGY`]; the reason names the channel.
fn check_energy(map: &EnvMap) -> std::result::Result<(), String> {
    let e = crate::summary::channel_energies(map);
    let (k, top) = e
        .iter()
        .copied()
        .enumerate()
        .fold((0, 0.0f64), |a, (k, x)| if x > a.1 { (k, x) } else { a });
    if top > MAX_MAP_ENERGY {
        return Err(format!(
            "the map's energy is too large for float32 arithmetic: the integral of channel {} \
             over the sphere is {top:.3e}, above the {MAX_MAP_ENERGY:.3e} nenv accepts (its \
             samples and renders would overflow to infinity); scale the map down",
            ["R", "G", "B"][k]
        ));
    }
    Ok(())
}

/// Width, height, pixels and notes on what was not read.
type Decoded = (usize, usize, Vec<[f32; 3]>, Vec<String>);

fn decode_any(bytes: &[u8]) -> std::result::Result<Decoded, String> {
    if bytes.is_empty() {
        return Err("file is empty".into());
    }
    if hdr::looks_like_hdr(bytes) {
        let img = hdr::decode(bytes)?;
        Ok((img.width, img.height, img.pixels, Vec::new()))
    } else if exr::looks_like_exr(bytes) {
        let img = exr::decode(bytes)?;
        Ok((img.width, img.height, img.pixels, img.notes))
    } else {
        Err("unsupported file format (expected a Radiance .hdr or an OpenEXR .exr)".into())
    }
}

/// The SHA-256 of a file's bytes, as lowercase hex.
pub fn sha256_file(path: &Path) -> Result<String> {
    use sha2::{Digest, Sha256};
    let bytes = read_input(path, "input", MAX_INPUT_BYTES)?;
    let digest = Sha256::digest(&bytes);
    Ok(digest.iter().map(|b| format!("{b:02x}")).collect())
}

#[cfg(test)]
mod tests {
    use super::*;
    use ::exr::prelude::{
        f16, AnyChannel, AnyChannels, Blocks, Compression, Encoding, FlatSamples, Image, Layer,
        LayerAttributes, LineOrder, SmallVec, WritableImage,
    };
    use std::path::PathBuf;

    fn asset(name: &str) -> PathBuf {
        Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("../../assets/envmaps")
            .join(name)
    }

    fn tmp_dir(tag: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("nenv-io-{tag}-{}", std::process::id()));
        std::fs::create_dir_all(&d).unwrap();
        d
    }

    fn load(p: &Path) -> Result<LoadedMap> {
        load_map(p, &LoadOptions::default())
    }

    #[test]
    fn shipped_hdr_maps_load_as_image_reads_them() {
        for name in ["noon_grass_1k.hdr", "potsdamer_platz_1k.hdr"] {
            let path = asset(name);
            let ours = load(&path).unwrap();
            assert!(ours.report.is_clean());
            assert_eq!((ours.map.width(), ours.map.height()), (1024, 512));
            let theirs = image::open(&path).unwrap().into_rgb32f();
            assert_eq!(theirs.dimensions(), (1024, 512));
            for (a, b) in ours.map.pixels().iter().zip(theirs.pixels()) {
                assert_eq!(a, &b.0, "{name}");
            }
        }
    }

    #[test]
    fn shipped_exr_map_loads() {
        let m = load(&asset("studio_small_09_1k.exr")).unwrap().map;
        assert_eq!((m.width(), m.height()), (1024, 512));
        let mean: f64 =
            m.pixels().iter().map(|p| p[1] as f64).sum::<f64>() / m.pixels().len() as f64;
        assert!(mean > 0.01 && mean < 100.0, "{mean}");
        assert!(m.pixels().iter().flatten().any(|&x| x != m.get(0, 0)[0]));
    }

    #[test]
    fn exr_round_trip_is_exact() {
        let d = tmp_dir("rt");
        let p = d.join("m.exr");
        let px: Vec<[f32; 3]> = (0..35)
            .map(|i| [i as f32 * 1.5e3, 1.0 / (i as f32 + 1.0), 0.0])
            .collect();
        write_exr(&p, 7, 5, &px).unwrap();
        let m = load(&p).unwrap().map;
        assert_eq!((m.width(), m.height()), (7, 5));
        assert_eq!(m.pixels(), &px[..]);
        assert!(write_exr(&p, 7, 4, &px).is_err());
        let png = d.join("m.png");
        write_png(&png, 7, 5, &px, -2.0).unwrap();
        let back = image::open(&png).unwrap().into_rgb8();
        assert_eq!(back.dimensions(), (7, 5));
        assert_eq!(back.get_pixel(3, 0).0[0], tonemap_srgb8(px[3][0], -2.0));
        std::fs::remove_dir_all(&d).unwrap();
    }

    /// Writes an EXR with the given channels (any order, any sample type) and encoding.
    fn write_channels(
        p: &Path,
        w: usize,
        h: usize,
        chans: Vec<(&str, FlatSamples)>,
        enc: Encoding,
    ) {
        let list: Vec<_> = chans
            .into_iter()
            .map(|(n, s)| AnyChannel::new(n, s))
            .collect();
        let layer = Layer::new(
            (w, h),
            LayerAttributes::default(),
            enc,
            AnyChannels::sort(SmallVec::from_vec(list)),
        );
        Image::from_layer(layer).write().to_file(p).unwrap();
    }

    #[test]
    fn exr_channels_are_picked_by_name_in_any_layout() {
        let d = tmp_dir("chan");
        let (w, h) = (19, 11);
        let n = w * h;
        let val = |k: usize, i: usize| (k * 1000 + i) as f32 * 0.25;
        let half = |k| FlatSamples::F16((0..n).map(|i| f16::from_f32(val(k, i))).collect());
        let float = |k| FlatSamples::F32((0..n).map(|i| val(k, i)).collect());
        let tiled = Encoding {
            compression: Compression::ZIP16,
            blocks: Blocks::Tiles((8, 4).into()),
            line_order: LineOrder::Increasing,
        };
        let cases: Vec<(Vec<(&str, FlatSamples)>, Encoding)> = vec![
            (
                vec![
                    ("R", half(0)),
                    ("G", half(1)),
                    ("B", half(2)),
                    ("A", half(3)),
                ],
                tiled,
            ),
            (
                vec![("B", float(2)), ("R", float(0)), ("G", float(1))],
                Encoding::FAST_LOSSLESS,
            ),
            (vec![("R", half(0)), ("G", float(1)), ("B", half(2))], tiled),
        ];
        let p = d.join("c.exr");
        for (chans, enc) in cases {
            write_channels(&p, w, h, chans, enc);
            let m = load(&p).unwrap().map;
            assert_eq!((m.width(), m.height()), (w, h));
            for (i, px) in m.pixels().iter().enumerate() {
                for k in 0..3 {
                    // Values up to 2.3e3 in steps of 0.25: exact in half below 512, within 1 above.
                    assert!((px[k] - val(k, i)).abs() <= 1.0, "{k} {i} {px:?}");
                }
            }
        }
        // Luminance only: grey, without a warning.
        write_channels(&p, w, h, vec![("Y", float(1))], Encoding::FAST_LOSSLESS);
        let lm = load(&p).unwrap();
        assert_eq!(lm.map.get(2, 3), [val(1, 2 * w + 3); 3]);
        assert!(lm.warnings().is_empty(), "{:?}", lm.warnings());
        // Luminance and chroma: grey from Y, and a warning that the colour is dropped.
        write_channels(
            &p,
            w,
            h,
            vec![("Y", float(1)), ("RY", float(0)), ("BY", float(2))],
            Encoding::FAST_LOSSLESS,
        );
        let lm = load(&p).unwrap();
        assert_eq!(lm.map.get(2, 3), [val(1, 2 * w + 3); 3]);
        let warn = lm.warnings();
        assert!(
            warn.len() == 1 && warn[0].contains("luminance/chroma") && warn[0].contains("dropped"),
            "{warn:?}"
        );
        // Missing channels: a clear error naming the file and what is there.
        write_channels(
            &p,
            w,
            h,
            vec![("R", float(0)), ("G", float(1))],
            Encoding::FAST_LOSSLESS,
        );
        let e = load(&p).unwrap_err().to_string();
        assert!(
            e.contains("c.exr") && e.contains("unsupported channels [G,R]"),
            "{e}"
        );
        std::fs::remove_dir_all(&d).unwrap();
    }

    #[test]
    fn a_multi_layer_file_says_which_layer_it_reads() {
        use ::exr::prelude::{Image, SpecificChannels, WritableImage};
        let d = tmp_dir("layers");
        let p = d.join("layers.exr");
        let layer = |name: &str, v: f32| {
            Layer::new(
                (4, 2),
                LayerAttributes::named(name),
                Encoding::FAST_LOSSLESS,
                SpecificChannels::rgb(move |_: ::exr::math::Vec2<usize>| (v, v, v)),
            )
        };
        Image::from_layers(
            ::exr::prelude::ImageAttributes::with_size((4, 2)),
            vec![layer("beauty", 1.5), layer("albedo", 0.25)],
        )
        .write()
        .to_file(&p)
        .unwrap();
        let lm = load(&p).unwrap();
        assert_eq!(lm.map.get(1, 1), [1.5; 3]);
        let w = lm.warnings();
        assert!(
            w.len() == 1
                && w[0].contains("2 layers (beauty, albedo)")
                && w[0].contains("first, beauty"),
            "{w:?}"
        );
        std::fs::remove_dir_all(&d).unwrap();
    }

    #[test]
    fn colour_layers_of_channels_in_one_part_are_named() {
        let d = tmp_dir("chlayers");
        let p = d.join("ab.exr");
        let (w, h) = (4, 2);
        let f = |v: f32| FlatSamples::F32(vec![v; w * h]);
        let enc = Encoding::FAST_LOSSLESS;
        let rgb = |l: &str, v: f32| -> Vec<(String, FlatSamples)> {
            ["R", "G", "B"]
                .iter()
                .zip([v, v + 1.0, v + 2.0])
                .map(|(c, x)| {
                    let name = if l.is_empty() {
                        c.to_string()
                    } else {
                        format!("{l}.{c}")
                    };
                    (name, f(x))
                })
                .collect()
        };
        let write = |chans: Vec<(String, FlatSamples)>| {
            let list = chans.iter().map(|(n, s)| (n.as_str(), s.clone())).collect();
            write_channels(&p, w, h, list, enc);
        };
        // Two named layers: the first, with a note naming both.
        write([rgb("A", 1.0), rgb("B", 5.0)].concat());
        let lm = load(&p).unwrap();
        assert_eq!(lm.map.get(1, 1), [1.0, 2.0, 3.0]);
        let warn = lm.warnings();
        assert!(
            warn.len() == 1
                && warn[0].contains("2 layers of colour (A, B)")
                && warn[0].contains("reading only A"),
            "{warn:?}"
        );
        // Unnamed colour beside a named layer: the unnamed one, with a note.
        write([rgb("B", 5.0), rgb("", 1.0)].concat());
        let lm = load(&p).unwrap();
        assert_eq!(lm.map.get(0, 3), [1.0, 2.0, 3.0]);
        let warn = lm.warnings();
        assert!(
            warn.len() == 1 && warn[0].contains("reading only (unnamed)"),
            "{warn:?}"
        );
        // One colour layer beside other data: read without a note.
        let mut chans = rgb("diffuse", 7.0);
        chans.push(("depth.Z".to_string(), f(100.0)));
        write(chans);
        let lm = load(&p).unwrap();
        assert_eq!(lm.map.get(0, 0), [7.0, 8.0, 9.0]);
        assert!(lm.warnings().is_empty(), "{:?}", lm.warnings());
        std::fs::remove_dir_all(&d).unwrap();
    }

    #[test]
    fn a_map_whose_energy_overflows_float32_is_refused() {
        let d = tmp_dir("energy");
        let p = d.join("big.exr");
        write_exr(&p, 8, 4, &[[3e38; 3]; 32]).unwrap();
        let e = load(&p).unwrap_err().to_string();
        assert!(
            e.starts_with(&p.display().to_string())
                && e.contains("integral of channel R over the sphere is 3.770e39"),
            "{e}"
        );
        // Blue alone counts as well.
        write_exr(&p, 8, 4, &[[0.0, 0.0, 1e31]; 32]).unwrap();
        let e = load(&p).unwrap_err().to_string();
        assert!(e.contains("channel B"), "{e}");
        // Below the limit (4 pi 1e30 = 1.3e31): loaded as it is.
        write_exr(&p, 8, 4, &[[1e30; 3]; 32]).unwrap();
        assert_eq!(load(&p).unwrap().map.get(0, 0), [1e30; 3]);
        std::fs::remove_dir_all(&d).unwrap();
    }

    #[test]
    fn invalid_pixels_error_or_are_replaced() {
        let d = tmp_dir("inv");
        let p = d.join("bad.exr");
        let mut px = vec![[1.0f32; 3]; 12];
        px[5][2] = f32::NAN;
        px[7][0] = -2.0;
        px[8][1] = f32::INFINITY;
        px[9] = [f32::NEG_INFINITY; 3];
        write_exr(&p, 4, 3, &px).unwrap();
        let e = load(&p).unwrap_err().to_string();
        assert!(e.starts_with(&p.display().to_string()), "{e}");
        assert!(
            e.contains(
                "1 NaN, 1 +Inf, 3 -Inf, 1 negative values; first at row 1, col 1, channel B: NaN"
            ),
            "{e}"
        );
        let opts = LoadOptions {
            invalid: InvalidPolicy::ReplaceWithZero,
        };
        let lm = load_map(&p, &opts).unwrap();
        assert_eq!(lm.map.get(1, 1), [1.0, 1.0, 0.0]);
        assert_eq!(lm.map.get(2, 1), [0.0; 3]);
        assert!(lm.report.replaced && lm.report.total() == 6);
        let w = lm.warnings();
        assert!(w.len() == 1 && w[0].contains("replaced with 0"), "{w:?}");
        // An all-black map is valid.
        write_exr(&p, 2, 1, &[[0.0; 3]; 2]).unwrap();
        assert!(load(&p).unwrap().warnings().is_empty());
        std::fs::remove_dir_all(&d).unwrap();
    }

    /// Decoding must never panic: checks the decoder itself (no `catch_unwind` net for the EXR
    /// one) and that the public path returns an error naming the file.
    fn decode_no_panic(bytes: &[u8]) -> bool {
        let caught = std::panic::catch_unwind(|| {
            if hdr::looks_like_hdr(bytes) {
                hdr::decode(bytes).is_ok()
            } else if exr::looks_like_exr(bytes) {
                exr::decode_inner(bytes).is_ok()
            } else {
                false
            }
        });
        let ok = caught.unwrap_or_else(|_| panic!("decoder panicked on {} bytes", bytes.len()));
        let via_api = load_map_from_bytes(Path::new("cut.file"), bytes, &LoadOptions::default());
        if let Err(e) = &via_api {
            assert!(e.to_string().starts_with("cut.file: "), "{e}");
        }
        ok
    }

    #[test]
    fn truncated_and_corrupt_files_are_errors_not_panics() {
        for name in ["noon_grass_1k.hdr", "studio_small_09_1k.exr"] {
            let bytes = std::fs::read(asset(name)).unwrap();
            let n = bytes.len();
            let cuts = [
                0,
                1,
                3,
                4,
                10,
                40,
                80,
                100,
                120,
                400,
                5000,
                n / 3,
                n / 2,
                n - 100,
                n - 1,
            ];
            for &cut in &cuts {
                assert!(
                    !decode_no_panic(&bytes[..cut]),
                    "{name} cut at {cut} loaded"
                );
            }
            let mut state = 0x9e37_79b9_7f4a_7c15u64;
            for k in 0..40 {
                state = state
                    .wrapping_mul(6364136223846793005)
                    .wrapping_add(1442695040888963407);
                // Half the flips in the first 400 bytes (headers, offset tables), half anywhere.
                let pos = if k % 2 == 0 {
                    (state >> 33) as usize % 400
                } else {
                    (state >> 33) as usize % n
                };
                let mut b = bytes.clone();
                b[pos] ^= 1 << ((state >> 20) % 8);
                b[(pos * 7 + 13) % n] ^= 0xff;
                decode_no_panic(&b);
            }
        }
        // A flipped signature byte or resolution letter is an error.
        let bytes = std::fs::read(asset("noon_grass_1k.hdr")).unwrap();
        let mut b = bytes.clone();
        b[1] = b'!';
        assert!(!decode_no_panic(&b));
        let at = bytes.windows(2).position(|w| w == b"-Y").unwrap();
        let mut b = bytes.clone();
        b[at + 1] = b'Q';
        assert!(!decode_no_panic(&b));
    }

    #[test]
    fn corrupt_exr_files_of_every_compression_never_panic() {
        let comps = [
            Compression::Uncompressed,
            Compression::RLE,
            Compression::ZIP1,
            Compression::ZIP16,
            Compression::PIZ,
            Compression::PXR24,
            Compression::B44,
        ];
        let d = tmp_dir("comp");
        let p = d.join("c.exr");
        let mut state = 12345u64;
        let mut next = || {
            state = state
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (state >> 33) as usize
        };
        let (w, h) = (61, 33);
        let grey = |i: usize| {
            FlatSamples::F16(
                (0..w * h)
                    .map(|j| f16::from_f32((i + j) as f32 * 0.01))
                    .collect(),
            )
        };
        for c in comps {
            for blocks in [Blocks::ScanLines, Blocks::Tiles((16, 8).into())] {
                let enc = Encoding {
                    compression: c,
                    blocks,
                    line_order: LineOrder::Increasing,
                };
                let chans = vec![
                    ("A", grey(0)),
                    ("B", grey(1)),
                    ("G", grey(2)),
                    ("R", grey(3)),
                ];
                write_channels(&p, w, h, chans, enc);
                let good = std::fs::read(&p).unwrap();
                assert!(decode_no_panic(&good), "{c:?} {blocks:?}");
                for k in 0..60 {
                    let mut b = good.clone();
                    if k % 4 == 0 {
                        b.truncate(next() % b.len());
                    } else {
                        for _ in 0..1 + next() % 4 {
                            let pos = next() % b.len();
                            b[pos] ^= (1 + next() % 255) as u8;
                        }
                    }
                    decode_no_panic(&b);
                }
            }
        }
        std::fs::remove_dir_all(&d).unwrap();
    }

    #[test]
    fn unreadable_inputs_name_the_file() {
        let d = tmp_dir("unr");
        let cases: [(&str, &[u8], &str); 3] = [
            ("empty.hdr", b"", "file is empty"),
            (
                "junk.hdr",
                b"\x89PNG\r\n\x1a\n....",
                "unsupported file format",
            ),
            (
                "flipped.hdr",
                b"#?RADIANCE\n\n+Y 2 +X 2\n",
                "unsupported orientation",
            ),
        ];
        for (name, bytes, want) in cases {
            let p = d.join(name);
            std::fs::write(&p, bytes).unwrap();
            let e = load(&p).unwrap_err().to_string();
            assert!(e.contains(name) && e.contains(want), "{e}");
        }
        let e = load(&d.join("missing.exr")).unwrap_err().to_string();
        assert!(e.contains("missing.exr"), "{e}");
        let e = load(&d).unwrap_err().to_string();
        assert!(e.contains("folder"), "{e}");
        std::fs::remove_dir_all(&d).unwrap();
    }
}
