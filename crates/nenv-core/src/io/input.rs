//! Reading a user's input file: a regular file of bounded size, checked before any byte is read.
//!
//! `/dev/zero`, a FIFO, a folder or a 40 GB file named where a map, a model, a scene or a mesh is
//! expected must be refused with a one-line message, never read without bound or waited on
//! forever. Every loader of user input reads through [`read_input`] (or checks with
//! [`check_input`] before handing the path to a library that opens it itself).

use std::io::Read;
use std::path::Path;

use crate::{NenvError, Result};

/// The largest input file nenv reads by default (4 GiB: an 8192x8192 float RGB EXR is 805 MiB).
pub const MAX_INPUT_BYTES: u64 = 4 << 30;

/// Checks that `path` is a regular file of at most `max_bytes` bytes (following symbolic links)
/// and returns its size. `what` names the kind of file in the message (`map`, `mesh`, `scene`).
pub fn check_input(path: &Path, what: &str, max_bytes: u64) -> Result<u64> {
    let meta = match std::fs::metadata(path) {
        Ok(m) => m,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
            return Err(NenvError::format(path, format!("no such {what} file")))
        }
        Err(e) => return Err(NenvError::io(path, e)),
    };
    if meta.is_dir() {
        return Err(NenvError::format(
            path,
            format!("is a folder, not a {what} file"),
        ));
    }
    if !meta.is_file() {
        return Err(NenvError::format(
            path,
            format!("is not a regular file (a device, FIFO or socket); a {what} must be a file"),
        ));
    }
    if meta.len() > max_bytes {
        return Err(NenvError::format(
            path,
            format!(
                "is {} bytes, more than the {} bytes nenv reads as a {what}",
                meta.len(),
                max_bytes
            ),
        ));
    }
    Ok(meta.len())
}

/// Reads a whole input file after [`check_input`]; the read stops at `max_bytes` even if the file
/// grows meanwhile (then it is refused).
pub fn read_input(path: &Path, what: &str, max_bytes: u64) -> Result<Vec<u8>> {
    let len = check_input(path, what, max_bytes)?;
    let file = std::fs::File::open(path).map_err(|e| NenvError::io(path, e))?;
    let mut bytes = Vec::with_capacity(len as usize);
    file.take(max_bytes.saturating_add(1))
        .read_to_end(&mut bytes)
        .map_err(|e| NenvError::io(path, e))?;
    if bytes.len() as u64 > max_bytes {
        return Err(NenvError::format(
            path,
            format!("grew past {max_bytes} bytes while it was read"),
        ));
    }
    Ok(bytes)
}

/// [`read_input`] as UTF-8 text.
pub fn read_input_text(path: &Path, what: &str, max_bytes: u64) -> Result<String> {
    let bytes = read_input(path, what, max_bytes)?;
    String::from_utf8(bytes).map_err(|e| {
        NenvError::format(
            path,
            format!("is not UTF-8 text (byte {})", e.utf8_error().valid_up_to()),
        )
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn devices_fifos_folders_and_large_files_are_refused() {
        let e = read_input(Path::new("/dev/zero"), "map", 1 << 20).unwrap_err();
        assert!(e.to_string().contains("not a regular file"), "{e}");
        let tmp = tempfile::tempdir().unwrap();
        let e = read_input(tmp.path(), "map", 1 << 20).unwrap_err();
        assert!(e.to_string().contains("is a folder"), "{e}");
        let f = tmp.path().join("big");
        std::fs::write(&f, vec![7u8; 100]).unwrap();
        let e = read_input(&f, "mesh", 99).unwrap_err();
        assert!(e.to_string().contains("more than the 99 bytes"), "{e}");
        assert_eq!(read_input(&f, "mesh", 100).unwrap().len(), 100);
        let fifo = tmp.path().join("fifo");
        let made = std::process::Command::new("mkfifo")
            .arg(&fifo)
            .status()
            .unwrap();
        assert!(made.success());
        let e = read_input(&fifo, "scene", 1 << 20).unwrap_err();
        assert!(e.to_string().contains("not a regular file"), "{e}");
        let e = read_input(&tmp.path().join("missing"), "scene", 1).unwrap_err();
        assert!(e.to_string().contains("no such scene file"), "{e}");
    }
}
