//! OpenEXR decoding through the `exr` crate.
//!
//! We read the first layer at its largest resolution level, with all its channels, and pick the
//! colour channels by name, so the channel order in the file (`A,B,G,R` is the usual one), the
//! sample type (half, float, uint), alpha, and scanline or tiled storage do not matter. A layer
//! with only a luminance channel `Y` is read as grey. Channel names are matched on their last
//! `.`-separated part, case-insensitively (`R`, `diffuse.R`, `r`), within one layer of channels
//! (the part before the last `.`): the unnamed one where it has colour, else the first that has.
//!
//! What is not read is said, as notes the caller shows as warnings: the other layers of a
//! multi-layer file (other parts, or other colour layers of channels in the part read, as
//! `A.RGB` beside `B.RGB`), and the chroma channels (`RY`, `BY`) of a luminance/chroma file,
//! which is read as grey from its `Y`.
//!
//! The `exr` crate returns errors for the malformed files we have tried; as a last line of defence
//! against a panic deep inside a decoder on hostile input, decoding runs under `catch_unwind` and a
//! panic becomes an ordinary error.

use exr::prelude::{FlatSamples, ReadChannels, ReadLayers};
use std::io::Cursor;
use std::panic::{catch_unwind, AssertUnwindSafe};

use crate::map::{MAX_HEIGHT, MAX_WIDTH};

/// Whether the bytes start with the OpenEXR magic number.
pub(crate) fn looks_like_exr(bytes: &[u8]) -> bool {
    bytes.starts_with(&[0x76, 0x2f, 0x31, 0x01])
}

/// A decoded OpenEXR file: `width * height` linear RGB pixels and notes on what was not read.
pub(crate) struct ExrImage {
    pub width: usize,
    pub height: usize,
    pub pixels: Vec<[f32; 3]>,
    pub notes: Vec<String>,
}

/// Decodes an OpenEXR file held in memory.
pub(crate) fn decode(bytes: &[u8]) -> Result<ExrImage, String> {
    match catch_unwind(AssertUnwindSafe(|| decode_inner(bytes))) {
        Ok(r) => r,
        Err(_) => Err("the OpenEXR decoder failed on corrupt data".into()),
    }
}

pub(crate) fn decode_inner(bytes: &[u8]) -> Result<ExrImage, String> {
    // Check the sizes in the headers first, so a corrupt header cannot ask for a huge allocation.
    let meta = exr::meta::MetaData::read_from_buffered(Cursor::new(bytes), false)
        .map_err(|e| format!("not a readable OpenEXR file: {e}"))?;
    for h in meta.headers.iter() {
        let (w, hh) = (h.layer_size.0, h.layer_size.1);
        if w > MAX_WIDTH || hh > MAX_HEIGHT {
            return Err(format!(
                "image size {w}x{hh} is above the limit {MAX_WIDTH}x{MAX_HEIGHT}"
            ));
        }
    }
    let mut notes = Vec::new();
    if meta.headers.len() > 1 {
        let names: Vec<String> = meta
            .headers
            .iter()
            .enumerate()
            .map(|(i, h)| match &h.own_attributes.layer_name {
                Some(n) => n.to_string(),
                None => format!("#{i}"),
            })
            .collect();
        notes.push(format!(
            "the file has {} layers ({}); reading only the first, {}",
            names.len(),
            names.join(", "),
            names[0]
        ));
    }
    let image = exr::prelude::read()
        .no_deep_data()
        .largest_resolution_level()
        .all_channels()
        .first_valid_layer()
        .all_attributes()
        .from_buffered(Cursor::new(bytes))
        .map_err(|e| format!("not a readable OpenEXR file: {e}"))?;
    let layer = &image.layer_data;
    let (width, height) = (layer.size.0, layer.size.1);
    if width == 0 || height == 0 {
        return Err(format!("image is empty ({width}x{height})"));
    }
    if width > MAX_WIDTH || height > MAX_HEIGHT {
        return Err(format!(
            "image size {width}x{height} is above the limit {MAX_WIDTH}x{MAX_HEIGHT}"
        ));
    }
    let n = width * height;
    let channels = &layer.channel_data.list;
    // Channel names are `layer.channel` (`A.R`, `diffuse.G`) or a bare channel (`R`): a part
    // may hold several layers of colour. The bare one is read if it has colour, else the first
    // layer that has it (names sorted, as the file lists them), with a note naming the others.
    let split = |c: &exr::prelude::AnyChannel<FlatSamples>| {
        let full = c.name.to_string();
        match full.rsplit_once('.') {
            Some((layer, ch)) => (layer.to_string(), ch.to_string()),
            None => (String::new(), full),
        }
    };
    let has = |layer: &str, name: &str| {
        channels.iter().any(|c| {
            let (l, ch) = split(c);
            l == layer && ch.eq_ignore_ascii_case(name)
        })
    };
    let mut layers: Vec<String> = Vec::new();
    for c in channels.iter() {
        let l = split(c).0;
        if !layers.contains(&l) {
            layers.push(l);
        }
    }
    let coloured: Vec<&String> = layers
        .iter()
        .filter(|l| (has(l, "R") && has(l, "G") && has(l, "B")) || has(l, "Y"))
        .collect();
    let chosen = if coloured.iter().any(|l| l.is_empty()) {
        String::new()
    } else {
        coloured.first().map_or(String::new(), |l| l.to_string())
    };
    if coloured.len() > 1 {
        let show = |l: &str| {
            if l.is_empty() {
                "(unnamed)".to_string()
            } else {
                l.to_string()
            }
        };
        notes.push(format!(
            "the file's channels hold {} layers of colour ({}); reading only {}",
            coloured.len(),
            coloured
                .iter()
                .map(|l| show(l))
                .collect::<Vec<_>>()
                .join(", "),
            show(&chosen)
        ));
    }
    let find = |name: &str| {
        channels.iter().find(|c| {
            let (l, ch) = split(c);
            l == chosen && ch.eq_ignore_ascii_case(name)
        })
    };
    let names = || {
        channels
            .iter()
            .map(|c| c.name.to_string())
            .collect::<Vec<_>>()
            .join(",")
    };
    let values = |c: &exr::prelude::AnyChannel<FlatSamples>| -> Result<Vec<f32>, String> {
        if c.sample_data.len() != n {
            return Err(format!(
                "channel {} has {} samples for a {width}x{height} image (subsampled channels are not supported)",
                c.name,
                c.sample_data.len()
            ));
        }
        Ok(match &c.sample_data {
            FlatSamples::F16(v) => v.iter().map(|h| h.to_f32()).collect(),
            FlatSamples::F32(v) => v.clone(),
            FlatSamples::U32(v) => v.iter().map(|&u| u as f32).collect(),
        })
    };
    let pixels = match (find("R"), find("G"), find("B"), find("Y")) {
        (Some(r), Some(g), Some(b), _) => {
            let (r, g, b) = (values(r)?, values(g)?, values(b)?);
            (0..n).map(|i| [r[i], g[i], b[i]]).collect()
        }
        (None, None, None, Some(y)) => {
            if find("RY").is_some() || find("BY").is_some() {
                notes.push(format!(
                    "luminance/chroma channels [{}]: read as grey from Y, the colour (RY, BY) is dropped",
                    names()
                ));
            }
            values(y)?.into_iter().map(|y| [y, y, y]).collect()
        }
        _ => {
            return Err(format!(
                "unsupported channels [{}] (need R, G and B, or a single Y)",
                names()
            ))
        }
    };
    Ok(ExrImage {
        width,
        height,
        pixels,
        notes,
    })
}
