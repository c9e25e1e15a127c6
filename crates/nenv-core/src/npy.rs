//! NumPy `.npy` files: the exchange format with the Python trainer and for sample dumps.
//!
//! The format is small enough to own: a magic string, a version, a header length, a Python-dict
//! header (`{'descr': '<f4', 'fortran_order': False, 'shape': (H, W, 3), }`) padded with spaces to
//! a multiple of 64 bytes and ended by `\n`, then the raw data in C order.
//!
//! - Writers emit version 1.0, little-endian `<f4` or `<f8`, C order, all-or-nothing: the
//!   `stage_*` functions write a temporary file for [`crate::io::commit`], the `write_*` ones also
//!   commit it (replacing an existing file). [`stage_npy_f32_stream`] takes the values in pieces,
//!   so an array larger than memory can be written.
//! - The reader accepts versions 1.0, 2.0 and 3.0, `<f4` and `<f8` (converted to f32), C order
//!   only, and checks that the data length matches the shape. Every error names the file.

use std::io::Write;
use std::path::Path;

use crate::io::{commit, read_input, stage, Sink, Staged, MAX_INPUT_BYTES};
use crate::{NenvError, Result};

const MAGIC: &[u8] = b"\x93NUMPY";

/// The largest `.npy` file read (that of [`crate::io::read_input`]: 4 GiB, 268 million
/// directions of `[N, 4]` float32; the whole array is held in memory).
pub const MAX_NPY_BYTES: u64 = MAX_INPUT_BYTES;

/// Writes `data` (C order) with the given shape as `<f4`, replacing an existing file.
pub fn write_npy_f32(path: &Path, shape: &[usize], data: &[f32]) -> Result<()> {
    commit(vec![stage_npy_f32(path, shape, data)?], true)
}

/// Writes `data` (C order) with the given shape as `<f8`, replacing an existing file.
pub fn write_npy_f64(path: &Path, shape: &[usize], data: &[f64]) -> Result<()> {
    commit(vec![stage_npy_f64(path, shape, data)?], true)
}

/// Stages `data` (C order) with the given shape as `<f4`.
pub fn stage_npy_f32(path: &Path, shape: &[usize], data: &[f32]) -> Result<Staged> {
    stage_npy_f32_stream(path, shape, |w| w.write(data))
}

/// Stages `data` (C order) with the given shape as `<f8`.
pub fn stage_npy_f64(path: &Path, shape: &[usize], data: &[f64]) -> Result<Staged> {
    check_len(path, shape, data.len())?;
    let header = header(path, shape, "<f8")?;
    stage(path, |w| {
        (|| {
            w.write_all(&header)?;
            for x in data {
                w.write_all(&x.to_le_bytes())?;
            }
            Ok(())
        })()
        .map_err(|e| NenvError::io(path, e))
    })
}

/// Stages a `<f4` array of `shape` whose values (C order) `fill` hands, in pieces of any size,
/// to [`F32Values::write`]; fails unless exactly as many values as the shape holds were written.
pub fn stage_npy_f32_stream<F>(path: &Path, shape: &[usize], fill: F) -> Result<Staged>
where
    F: FnOnce(&mut F32Values) -> Result<()>,
{
    let n = shape_len(shape)
        .ok_or_else(|| NenvError::format(path, format!("shape {shape:?} is too large")))?;
    let header = header(path, shape, "<f4")?;
    stage(path, |w| {
        w.write_all(&header).map_err(|e| NenvError::io(path, e))?;
        let mut values = F32Values {
            w,
            path,
            left: n,
            bytes: Vec::new(),
        };
        fill(&mut values)?;
        if values.left != 0 {
            return Err(NenvError::format(
                path,
                format!(
                    "{} values do not fill an array of shape {shape:?}",
                    n - values.left
                ),
            ));
        }
        Ok(())
    })
}

/// The values of an array being written by [`stage_npy_f32_stream`].
pub struct F32Values<'a> {
    w: &'a mut Sink,
    path: &'a Path,
    left: usize,
    bytes: Vec<u8>,
}

impl F32Values<'_> {
    /// Appends `values` (C order) to the array.
    pub fn write(&mut self, values: &[f32]) -> Result<()> {
        if values.len() > self.left {
            return Err(NenvError::format(
                self.path,
                "more values than the array's shape holds",
            ));
        }
        self.left -= values.len();
        self.bytes.clear();
        self.bytes
            .extend(values.iter().flat_map(|x| x.to_le_bytes()));
        self.w
            .write_all(&self.bytes)
            .map_err(|e| NenvError::io(self.path, e))
    }
}

/// The size in bytes of the `.npy` file of a `<f4` array of `shape` (for a free-space check).
pub fn npy_f32_file_len(shape: &[usize]) -> Option<u64> {
    let header = header(Path::new(""), shape, "<f4").ok()?;
    let n = shape_len(shape)? as u64;
    n.checked_mul(4)?.checked_add(header.len() as u64)
}

fn shape_len(shape: &[usize]) -> Option<usize> {
    shape.iter().try_fold(1usize, |a, &d| a.checked_mul(d))
}

fn check_len(path: &Path, shape: &[usize], len: usize) -> Result<()> {
    if shape_len(shape) != Some(len) {
        return Err(NenvError::format(
            path,
            format!("{len} values do not fill an array of shape {shape:?}"),
        ));
    }
    Ok(())
}

/// Magic, version 1.0, header length and the header dict, padded to a multiple of 64 bytes.
fn header(path: &Path, shape: &[usize], descr: &str) -> Result<Vec<u8>> {
    let dims: Vec<String> = shape.iter().map(|d| d.to_string()).collect();
    let shape_txt = match dims.len() {
        1 => format!("({},)", dims[0]),
        _ => format!("({})", dims.join(", ")),
    };
    let mut header =
        format!("{{'descr': '{descr}', 'fortran_order': False, 'shape': {shape_txt}, }}");
    // magic (6) + version (2) + length (2) + header + '\n' must be a multiple of 64.
    let total = 10 + header.len() + 1;
    header.push_str(&" ".repeat((64 - total % 64) % 64));
    header.push('\n');
    let hlen = u16::try_from(header.len())
        .map_err(|_| NenvError::format(path, "array has too many dimensions for a .npy header"))?;
    let mut out = MAGIC.to_vec();
    out.extend([1, 0]);
    out.extend(hlen.to_le_bytes());
    out.extend(header.as_bytes());
    Ok(out)
}

/// Element type of a `.npy` file we can read.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Dtype {
    F4,
    F8,
}

/// Reads a `<f4` or `<f8` C-order array as f32: `(shape, data)`.
pub fn read_npy_f32(path: &Path) -> Result<(Vec<usize>, Vec<f32>)> {
    let bytes = read_input(path, ".npy array", MAX_NPY_BYTES)?;
    let (shape, dtype, data) = parse(&bytes).map_err(|r| NenvError::format(path, r))?;
    let out = match dtype {
        Dtype::F4 => data
            .chunks_exact(4)
            .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
            .collect(),
        Dtype::F8 => data
            .chunks_exact(8)
            .map(|c| f64::from_le_bytes(c.try_into().unwrap_or([0; 8])) as f32)
            .collect(),
    };
    Ok((shape, out))
}

/// Reads a `<f4` or `<f8` C-order array as f64: `(shape, data)`.
pub fn read_npy_f64(path: &Path) -> Result<(Vec<usize>, Vec<f64>)> {
    let bytes = read_input(path, ".npy array", MAX_NPY_BYTES)?;
    let (shape, dtype, data) = parse(&bytes).map_err(|r| NenvError::format(path, r))?;
    let out = match dtype {
        Dtype::F4 => data
            .chunks_exact(4)
            .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]) as f64)
            .collect(),
        Dtype::F8 => data
            .chunks_exact(8)
            .map(|c| f64::from_le_bytes(c.try_into().unwrap_or([0; 8])))
            .collect(),
    };
    Ok((shape, out))
}

/// Splits a `.npy` file into shape, dtype and the data bytes (length checked).
fn parse(bytes: &[u8]) -> std::result::Result<(Vec<usize>, Dtype, &[u8]), String> {
    if bytes.is_empty() {
        return Err("file is empty".into());
    }
    if !bytes.starts_with(MAGIC) {
        return Err("not a .npy file (bad magic)".into());
    }
    let (hlen, start): (usize, usize) = match bytes.get(6) {
        Some(1) if bytes.len() >= 10 => (u16::from_le_bytes([bytes[8], bytes[9]]) as usize, 10),
        Some(2 | 3) if bytes.len() >= 12 => (
            u32::from_le_bytes([bytes[8], bytes[9], bytes[10], bytes[11]]) as usize,
            12,
        ),
        Some(1..=3) | None => return Err("file is truncated inside the header".into()),
        Some(v) => return Err(format!("unsupported .npy version {v}")),
    };
    let end = start
        .checked_add(hlen)
        .filter(|&e| e <= bytes.len())
        .ok_or("file is truncated inside the header")?;
    let header = std::str::from_utf8(&bytes[start..end]).map_err(|_| "header is not text")?;
    let descr = dict_value(header, "descr")?;
    let dtype = match descr.trim_matches(|c| c == '\'' || c == '"') {
        "<f4" => Dtype::F4,
        "<f8" => Dtype::F8,
        other => {
            return Err(format!(
                "unsupported dtype {other:?} (only little-endian float32 <f4 and float64 <f8)"
            ))
        }
    };
    match dict_value(header, "fortran_order")? {
        "False" => {}
        "True" => return Err("Fortran-order arrays are not supported (save in C order)".into()),
        other => return Err(format!("bad fortran_order value {other:?}")),
    }
    let shape_txt = dict_value(header, "shape")?;
    let inner = shape_txt
        .strip_prefix('(')
        .and_then(|s| s.strip_suffix(')'))
        .ok_or_else(|| format!("bad shape {shape_txt:?}"))?;
    let shape = inner
        .split(',')
        .map(str::trim)
        .filter(|s| !s.is_empty())
        .map(|s| s.parse::<usize>())
        .collect::<std::result::Result<Vec<_>, _>>()
        .map_err(|_| format!("bad shape {shape_txt:?}"))?;
    let n = shape_len(&shape).ok_or_else(|| format!("shape {shape:?} is too large"))?;
    let size = match dtype {
        Dtype::F4 => 4,
        Dtype::F8 => 8,
    };
    let data = &bytes[end..];
    let want = n.checked_mul(size).ok_or("shape is too large")?;
    if data.len() != want {
        return Err(format!(
            "data is {} bytes, shape {shape:?} needs {want}{}",
            data.len(),
            if data.len() < want {
                " (file is truncated)"
            } else {
                ""
            }
        ));
    }
    Ok((shape, dtype, data))
}

/// The raw text of `'key': value` in a numpy header dict: a quoted string, a tuple, or a word.
fn dict_value<'a>(header: &'a str, key: &str) -> std::result::Result<&'a str, String> {
    let missing = || format!("header has no {key:?} entry");
    let pat_single = format!("'{key}'");
    let pat_double = format!("\"{key}\"");
    let at = header
        .find(&pat_single)
        .or_else(|| header.find(&pat_double))
        .ok_or_else(missing)?;
    let rest = header[at + key.len() + 2..].trim_start();
    let rest = rest.strip_prefix(':').ok_or_else(missing)?.trim_start();
    let len = match rest.chars().next() {
        Some('(') => rest.find(')').map(|i| i + 1),
        Some(q @ ('\'' | '"')) => rest[1..].find(q).map(|i| i + 2),
        Some(_) => rest.find([',', '}']),
        None => None,
    }
    .ok_or_else(|| format!("header entry {key:?} is malformed"))?;
    Ok(rest[..len].trim())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tmp(name: &str) -> std::path::PathBuf {
        let dir = std::env::temp_dir().join(format!("nenv-npy-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        dir.join(name)
    }

    #[test]
    fn round_trips_and_header_is_aligned() {
        let p = tmp("a.npy");
        let data: Vec<f32> = (0..24).map(|i| i as f32 * 0.5 - 3.0).collect();
        write_npy_f32(&p, &[2, 4, 3], &data).unwrap();
        let bytes = std::fs::read(&p).unwrap();
        let hlen = u16::from_le_bytes([bytes[8], bytes[9]]) as usize;
        assert_eq!((10 + hlen) % 64, 0);
        assert_eq!(bytes[10 + hlen - 1], b'\n');
        assert_eq!(read_npy_f32(&p).unwrap(), (vec![2, 4, 3], data.clone()));
        let d64: Vec<f64> = (0..5).map(|i| 1.0 / (i as f64 + 3.0)).collect();
        write_npy_f64(&p, &[5], &d64).unwrap();
        assert_eq!(read_npy_f64(&p).unwrap(), (vec![5], d64.clone()));
        let (s, f) = read_npy_f32(&p).unwrap();
        assert_eq!(s, vec![5]);
        assert_eq!(f[0], (1.0f64 / 3.0) as f32);
        write_npy_f32(&p, &[0, 3], &[]).unwrap();
        assert_eq!(read_npy_f32(&p).unwrap(), (vec![0, 3], vec![]));
        assert!(write_npy_f32(&p, &[2, 2], &[1.0]).is_err());
    }

    #[test]
    fn streamed_arrays_are_whole_or_errors() {
        let p = tmp("s.npy");
        let data: Vec<f32> = (0..30).map(|i| i as f32).collect();
        let staged = stage_npy_f32_stream(&p, &[10, 3], |w| {
            for piece in data.chunks(7) {
                w.write(piece)?;
            }
            Ok(())
        })
        .unwrap();
        crate::io::commit(vec![staged], true).unwrap();
        assert_eq!(read_npy_f32(&p).unwrap(), (vec![10, 3], data.clone()));
        assert_eq!(
            npy_f32_file_len(&[10, 3]),
            Some(std::fs::metadata(&p).unwrap().len())
        );
        let short = stage_npy_f32_stream(&p, &[10, 3], |w| w.write(&data[..29]));
        assert!(short.unwrap_err().to_string().contains("29 values"));
        let long = stage_npy_f32_stream(&p, &[2], |w| w.write(&data[..3]));
        assert!(long.unwrap_err().to_string().contains("more values"));
        // The failed streams left the committed file alone.
        assert_eq!(read_npy_f32(&p).unwrap().1, data);
    }

    /// A file with a hand-written header and `n` data bytes.
    fn raw(header: &str, n: usize) -> Vec<u8> {
        let mut b = MAGIC.to_vec();
        b.extend([1, 0]);
        b.extend((header.len() as u16).to_le_bytes());
        b.extend(header.as_bytes());
        b.extend(vec![0u8; n]);
        b
    }

    #[test]
    fn reads_numpy_written_variants() {
        // What numpy writes for a scalar shape and for version 2.0; double quotes too.
        let (s, d, _) = parse(&raw(
            "{'descr': '<f4', 'fortran_order': False, 'shape': (), }\n",
            4,
        ))
        .unwrap();
        assert_eq!((s, d), (vec![], Dtype::F4));
        let mut v2 = MAGIC.to_vec();
        let h = "{\"descr\": \"<f8\", \"fortran_order\": False, \"shape\": (3,)}\n";
        v2.extend([2, 0]);
        v2.extend((h.len() as u32).to_le_bytes());
        v2.extend(h.as_bytes());
        v2.extend([0u8; 24]);
        assert_eq!(parse(&v2).unwrap().0, vec![3]);
    }

    #[test]
    fn malformed_files_are_clear_errors() {
        let ok = "{'descr': '<f4', 'fortran_order': False, 'shape': (2, 3), }\n";
        let cases: Vec<(Vec<u8>, &str)> = vec![
            (vec![], "empty"),
            (b"PK\x03\x04 not npy".to_vec(), "bad magic"),
            (MAGIC.to_vec(), "truncated"),
            ([MAGIC, &[9, 0, 0, 0]].concat(), "version 9"),
            (raw(ok, 23), "truncated"),
            (raw(ok, 25), "needs 24"),
            (raw(&ok.replace("<f4", ">f4"), 24), "unsupported dtype"),
            (raw(&ok.replace("<f4", "<i8"), 24), "unsupported dtype"),
            (raw(&ok.replace("False", "True"), 24), "Fortran"),
            (raw(&ok.replace("(2, 3)", "(2, x)"), 24), "bad shape"),
            (raw(&ok.replace("(2, 3)", "[2, 3]"), 24), "bad shape"),
            (raw(&ok.replace("(2, 3)", "(2, 3"), 24), "malformed"),
            (
                raw("{'descr': '<f4', 'shape': (2, 3), }\n", 24),
                "fortran_order",
            ),
            (
                raw("{'descr': '<f4', 'fortran_order': False}\n", 24),
                "shape",
            ),
            (
                raw(
                    &ok.replace("(2, 3)", "(99999999999, 99999999999, 99999999999)"),
                    24,
                ),
                "too large",
            ),
        ];
        let mut truncated_header = raw(ok, 24);
        truncated_header.truncate(30);
        let p = tmp("bad.npy");
        for (bytes, want) in cases.into_iter().chain([(truncated_header, "truncated")]) {
            std::fs::write(&p, &bytes).unwrap();
            let e = read_npy_f32(&p).unwrap_err().to_string();
            assert!(e.contains("bad.npy") && e.contains(want), "{want}: {e}");
        }
        let e = read_npy_f32(&tmp("missing.npy")).unwrap_err().to_string();
        assert!(e.contains("missing.npy"), "{e}");
    }
}
