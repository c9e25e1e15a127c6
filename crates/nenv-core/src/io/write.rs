//! Writing files all-or-nothing: linear OpenEXR, tonemapped sRGB PNG, raw bytes (and `.npy`, in
//! `npy.rs`).
//!
//! Every file is first written in full to a temporary file in the destination folder (through
//! `tempfile`, so a failed write removes it), flushed and synced: a [`Staged`] file. [`commit`]
//! then moves one or several staged files into place together: if one of them cannot be moved,
//! those already moved are removed again, so a set of outputs (an EXR and its PNG) appears whole
//! or not at all. The `write_*` functions stage and commit one file, replacing an existing one.
//!
//! Interrupts: the temporary files and the folders created for outputs are recorded in one
//! process-wide list. [`abandon_pending`] (called by a signal handler before the process exits)
//! removes them and blocks every later stage or commit, and a commit holds the same lock while it
//! moves its files, so an interrupt never leaves a temporary file or half of a set behind.

use std::collections::BTreeMap;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};
use std::sync::{Mutex, MutexGuard};

use tempfile::TempPath;

use crate::{NenvError, Result};

/// The buffered temporary file a [`stage`] closure writes to (it can seek, as OpenEXR needs).
pub type Sink = BufWriter<std::fs::File>;

/// What an interrupted process must remove: temporary files being written and folders created
/// for outputs. Keyed by a number so that entries can be dropped in any order.
#[derive(Default)]
struct Pending {
    next: u64,
    files: BTreeMap<u64, PathBuf>,
    dirs: BTreeMap<u64, (PathBuf, DirCleanup)>,
}

static PENDING: Mutex<Pending> = Mutex::new(Pending {
    next: 0,
    files: BTreeMap::new(),
    dirs: BTreeMap::new(),
});

fn pending() -> MutexGuard<'static, Pending> {
    // A panic while holding the lock leaves the list itself consistent: keep using it.
    PENDING.lock().unwrap_or_else(|e| e.into_inner())
}

/// How [`abandon_pending`] treats a registered folder.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum DirCleanup {
    /// Remove it if it is empty (a folder created for outputs).
    IfEmpty,
    /// Remove it and everything in it (a scratch folder of our own).
    Tree,
}

/// A folder that an interrupt removes while this guard lives (see [`remove_on_interrupt`]).
#[must_use = "the folder is forgotten when the guard is dropped"]
#[derive(Debug)]
pub struct DirGuard {
    id: u64,
}

impl Drop for DirGuard {
    fn drop(&mut self) {
        pending().dirs.remove(&self.id);
    }
}

/// Records `dir` for removal if the process is interrupted before the guard is dropped. Folders
/// registered later are removed first (register a parent before its children).
pub fn remove_on_interrupt(dir: &Path, how: DirCleanup) -> DirGuard {
    let mut p = pending();
    let id = p.next;
    p.next += 1;
    p.dirs.insert(id, (dir.to_path_buf(), how));
    DirGuard { id }
}

/// Creates and removes a temporary file in `dir`: the real test of whether outputs can be written
/// there. It holds the interrupt list's lock meanwhile, so an interrupt never finds the probe in a
/// folder it must remove while empty (it waits until the probe is gone).
pub fn probe_writable(dir: &Path) -> std::io::Result<()> {
    let _pending = pending();
    tempfile::Builder::new()
        .prefix(".nenv-write-test.")
        .tempfile_in(dir)
        .map(drop)
}

/// Removes every temporary file being written and every registered folder, then keeps the lock,
/// so that no stage or commit can start or finish afterwards: call it only on the way out of the
/// process (a SIGINT/SIGTERM handler). Safe to call from any thread.
pub fn abandon_pending() {
    let p = pending();
    for path in p.files.values() {
        let _ = std::fs::remove_file(path);
    }
    for (dir, how) in p.dirs.values().rev() {
        let _ = match how {
            DirCleanup::IfEmpty => std::fs::remove_dir(dir),
            DirCleanup::Tree => std::fs::remove_dir_all(dir),
        };
    }
    std::mem::forget(p);
}

/// A file written in full to a temporary sibling of its destination, not yet in place. Dropping
/// it removes the temporary file.
#[derive(Debug)]
pub struct Staged {
    tmp: Option<TempPath>,
    dest: PathBuf,
    id: u64,
}

impl Staged {
    /// Where [`commit`] puts the file.
    pub fn dest(&self) -> &Path {
        &self.dest
    }
}

impl Drop for Staged {
    fn drop(&mut self) {
        let mut p = pending();
        // Under the lock, so an interrupt sees either the file or its removal.
        drop(self.tmp.take());
        p.files.remove(&self.id);
    }
}

/// The folder a file path is written in (`.` for a bare name).
pub fn parent_dir(path: &Path) -> &Path {
    match path.parent() {
        Some(p) if !p.as_os_str().is_empty() => p,
        _ => Path::new("."),
    }
}

/// Writes a file through `fill` into a temporary file beside `path` (flushed and synced), to be
/// moved into place by [`commit`]. On any error the temporary file is removed.
pub fn stage<F>(path: &Path, fill: F) -> Result<Staged>
where
    F: FnOnce(&mut Sink) -> Result<()>,
{
    let name = path
        .file_name()
        .ok_or_else(|| NenvError::format(path, "not a file path"))?
        .to_string_lossy()
        .into_owned();
    let (file, id) = {
        let mut p = pending();
        let file = tempfile::Builder::new()
            .prefix(&format!(".{name}."))
            .suffix(".tmp")
            .permissions(output_permissions())
            .tempfile_in(parent_dir(path))
            .map_err(|e| NenvError::io(path, plain_os_error(e)))?;
        let id = p.next;
        p.next += 1;
        p.files.insert(id, file.path().to_path_buf());
        (file, id)
    };
    let (file, tmp) = file.into_parts();
    // `staged` owns the temporary file from here on: an early return removes it.
    let staged = Staged {
        tmp: Some(tmp),
        dest: path.to_path_buf(),
        id,
    };
    let mut w = BufWriter::new(file);
    fill(&mut w)?;
    let file = w
        .into_inner()
        .map_err(|e| NenvError::io(path, e.into_error()))?;
    file.sync_all().map_err(|e| NenvError::io(path, e))?;
    Ok(staged)
}

/// The mode outputs are created with: read and write for everyone, less the process's umask (as
/// any program that creates a file with `open`), so `0644` under the usual umask `022`. A staged
/// file keeps its mode through the rename, so it is set here, at creation.
fn output_permissions() -> std::fs::Permissions {
    use std::os::unix::fs::PermissionsExt;
    std::fs::Permissions::from_mode(0o666)
}

/// Moves the finished folder `staged` to `dest`, replacing an existing `dest` only if `replace`
/// (an empty `dest` is always replaced). The old folder is moved aside to `aside` and the new one
/// renamed into place while interrupts are held off (see [`abandon_pending`]), so an interrupt
/// finds either the old folder or the new one at `dest`, never neither; the old folder is removed
/// afterwards (and by an interrupt that comes before that).
pub fn publish_dir(staged: &Path, dest: &Path, aside: &Path, replace: bool) -> Result<()> {
    let p = pending();
    let nonempty = std::fs::read_dir(dest).is_ok_and(|mut d| d.next().is_some());
    if !nonempty {
        // A missing folder, or an empty one (rename replaces an empty folder).
        return std::fs::rename(staged, dest).map_err(|e| NenvError::io(dest, e));
    }
    if !replace {
        return Err(NenvError::io(
            dest,
            std::io::Error::new(std::io::ErrorKind::AlreadyExists, "exists already"),
        ));
    }
    std::fs::rename(dest, aside).map_err(|e| NenvError::io(dest, e))?;
    if let Err(e) = std::fs::rename(staged, dest) {
        let _ = std::fs::rename(aside, dest);
        return Err(NenvError::io(dest, e));
    }
    drop(p);
    let guard = remove_on_interrupt(aside, DirCleanup::Tree);
    let removed = std::fs::remove_dir_all(aside);
    drop(guard);
    removed.map_err(|e| NenvError::io(aside, e))
}

/// Moves staged files into place, all or none: if one cannot be moved (or, without `replace`, a
/// destination exists), those already moved are removed and the rest stay unwritten. With
/// `replace`, an existing destination is replaced (atomically, by rename).
pub fn commit(mut files: Vec<Staged>, replace: bool) -> Result<()> {
    let mut p = pending();
    let mut done: Vec<PathBuf> = Vec::new();
    let mut failure = None;
    for f in files.iter_mut() {
        let Some(tmp) = f.tmp.take() else { continue };
        let moved = if replace {
            tmp.persist(&f.dest)
        } else {
            tmp.persist_noclobber(&f.dest)
        };
        match moved {
            Ok(()) => {
                p.files.remove(&f.id);
                done.push(f.dest.clone());
            }
            Err(e) => {
                failure = Some(if e.error.kind() == std::io::ErrorKind::AlreadyExists {
                    NenvError::io(
                        &f.dest,
                        std::io::Error::new(e.error.kind(), "exists already"),
                    )
                } else {
                    NenvError::io(&f.dest, plain_os_error(e.error))
                });
                f.tmp = Some(e.path);
                break;
            }
        }
    }
    if failure.is_some() {
        for d in &done {
            let _ = std::fs::remove_file(d);
        }
    }
    drop(p);
    // After the lock: dropping the files not moved removes their temporary files (under the lock).
    drop(files);
    failure.map_or(Ok(()), Err)
}

/// The operating system's error without the temporary file's name that `tempfile` adds to it
/// (the messages name the destination instead).
pub fn plain_os_error(e: std::io::Error) -> std::io::Error {
    e.raw_os_error()
        .map(std::io::Error::from_raw_os_error)
        .unwrap_or(e)
}

/// The error of a failed write into `path`.
pub(crate) fn io_error(path: &Path) -> impl Fn(std::io::Error) -> NenvError + '_ {
    move |e| NenvError::io(path, e)
}

/// Stages `bytes` as the content of `path`.
pub fn stage_bytes(path: &Path, bytes: &[u8]) -> Result<Staged> {
    stage(path, |w| w.write_all(bytes).map_err(io_error(path)))
}

/// Writes `bytes` to `path` atomically (temporary sibling file, then rename).
pub fn write_bytes(path: &Path, bytes: &[u8]) -> Result<()> {
    commit(vec![stage_bytes(path, bytes)?], true)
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

/// Stages linear float32 RGB pixels given by `pixel(x, y)` (row 0 at the top) as an OpenEXR file
/// (ZIP-compressed scanlines), without an image-sized buffer of our own.
pub fn stage_exr_with<F>(path: &Path, width: usize, height: usize, pixel: F) -> Result<Staged>
where
    F: Fn(usize, usize) -> [f32; 3] + Sync,
{
    use exr::prelude::{Encoding, Image, SpecificChannels, WritableImage};
    if width == 0 || height == 0 {
        return Err(NenvError::format(
            path,
            format!("cannot write a {width}x{height} image"),
        ));
    }
    stage(path, |w| {
        let channels = SpecificChannels::rgb(|p: exr::math::Vec2<usize>| {
            let [r, g, b] = pixel(p.0, p.1);
            (r, g, b)
        });
        let image =
            Image::from_encoded_channels((width, height), Encoding::SMALL_LOSSLESS, channels);
        image.write().to_buffered(w).map_err(|e| match e {
            exr::error::Error::Io(io) => NenvError::io(path, io),
            other => NenvError::format(path, format!("writing OpenEXR failed: {other}")),
        })
    })
}

/// Stages linear float32 RGB pixels (row-major, row 0 at the top) as an OpenEXR file.
pub fn stage_exr(path: &Path, width: usize, height: usize, rgb: &[[f32; 3]]) -> Result<Staged> {
    check_size(path, width, height, rgb.len())?;
    stage_exr_with(path, width, height, |x, y| rgb[y * width + x])
}

/// Writes linear float32 RGB pixels (row-major, row 0 at the top) as an OpenEXR file
/// (ZIP-compressed scanlines).
pub fn write_exr(path: &Path, width: usize, height: usize, rgb: &[[f32; 3]]) -> Result<()> {
    commit(vec![stage_exr(path, width, height, rgb)?], true)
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

/// Stages linear RGB pixels as an 8-bit sRGB PNG: each value is multiplied by `2^exposure`
/// (exposure in stops), clamped to `[0, 1]` and sRGB-encoded.
pub fn stage_png(
    path: &Path,
    width: usize,
    height: usize,
    rgb: &[[f32; 3]],
    exposure: f32,
) -> Result<Staged> {
    check_size(path, width, height, rgb.len())?;
    let (w32, h32) = match (u32::try_from(width), u32::try_from(height)) {
        (Ok(w), Ok(h)) => (w, h),
        _ => return Err(NenvError::format(path, "image too large for PNG")),
    };
    let bytes: Vec<u8> = rgb
        .iter()
        .flat_map(|p| p.map(|x| tonemap_srgb8(x, exposure)))
        .collect();
    stage(path, |w| {
        image::ImageEncoder::write_image(
            image::codecs::png::PngEncoder::new(w),
            &bytes,
            w32,
            h32,
            image::ExtendedColorType::Rgb8,
        )
        .map_err(|e| match e {
            image::ImageError::IoError(io) => NenvError::io(path, io),
            other => NenvError::format(path, format!("writing PNG failed: {other}")),
        })
    })
}

/// Writes linear RGB pixels as an 8-bit sRGB PNG (see [`stage_png`]), replacing an existing file.
pub fn write_png(
    path: &Path,
    width: usize,
    height: usize,
    rgb: &[[f32; 3]],
    exposure: f32,
) -> Result<()> {
    commit(vec![stage_png(path, width, height, rgb, exposure)?], true)
}

#[cfg(test)]
mod tests {
    use super::*;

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

    fn names(dir: &Path) -> Vec<String> {
        let mut v: Vec<String> = std::fs::read_dir(dir)
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .collect();
        v.sort();
        v
    }

    #[test]
    fn failed_writes_leave_nothing() {
        let dir = tempfile::tempdir().unwrap();
        let dir = dir.path();
        let path = dir.join("x.bin");
        let err = stage(&path, |_| Err(NenvError::format(&path, "boom"))).unwrap_err();
        assert!(err.to_string().contains("x.bin") && err.to_string().contains("boom"));
        assert!(names(dir).is_empty());
        write_bytes(&path, b"ok").unwrap();
        assert_eq!(std::fs::read(&path).unwrap(), b"ok");
        assert_eq!(names(dir), ["x.bin"]);
        let bad = dir.join("no-such-dir").join("y.exr");
        assert!(write_exr(&bad, 1, 1, &[[1.0; 3]]).is_err());
        assert!(write_png(&path, 2, 2, &[[1.0; 3]], 0.0).is_err());
        assert_eq!(std::fs::read(&path).unwrap(), b"ok");
        // A staged file is a hidden sibling until committed; dropping it removes it.
        let s = stage_bytes(&dir.join("z.bin"), b"z").unwrap();
        assert_eq!(names(dir).len(), 2);
        assert!(names(dir).iter().any(|n| n.starts_with(".z.bin.")));
        drop(s);
        assert_eq!(names(dir), ["x.bin"]);
        // None of this test's files is still registered (other tests, running beside it, may
        // have theirs).
        assert!(!pending().files.values().any(|f| f.starts_with(dir)));
    }

    #[test]
    fn outputs_follow_the_umask() {
        use std::os::unix::fs::PermissionsExt;
        // The test process's umask (read by setting it; restored at once).
        let umask = process_umask();
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("m.bin");
        write_bytes(&path, b"1").unwrap();
        let mode = std::fs::metadata(&path).unwrap().permissions().mode() & 0o777;
        assert_eq!(mode, 0o666 & !umask, "umask {umask:o}");
        // Replacing a file gives the new one the same mode, not a narrower one.
        std::fs::set_permissions(&path, std::fs::Permissions::from_mode(0o644)).unwrap();
        write_bytes(&path, b"2").unwrap();
        let mode = std::fs::metadata(&path).unwrap().permissions().mode() & 0o777;
        assert_eq!(mode, 0o666 & !umask);
    }

    /// The process's umask, from a file created with mode 0o777 in a fresh folder.
    fn process_umask() -> u32 {
        use std::os::unix::fs::{OpenOptionsExt, PermissionsExt};
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("probe");
        std::fs::OpenOptions::new()
            .write(true)
            .create_new(true)
            .mode(0o777)
            .open(&p)
            .unwrap();
        !std::fs::metadata(&p).unwrap().permissions().mode() & 0o777
    }

    #[test]
    fn a_published_folder_replaces_the_old_one_whole() {
        let tmp = tempfile::tempdir().unwrap();
        let (new, dest, aside) = (
            tmp.path().join(".new"),
            tmp.path().join("report"),
            tmp.path().join(".old"),
        );
        std::fs::create_dir(&new).unwrap();
        std::fs::write(new.join("a"), b"new").unwrap();
        publish_dir(&new, &dest, &aside, false).unwrap();
        assert_eq!(std::fs::read(dest.join("a")).unwrap(), b"new");
        std::fs::create_dir(&new).unwrap();
        std::fs::write(new.join("b"), b"newer").unwrap();
        let e = publish_dir(&new, &dest, &aside, false).unwrap_err();
        assert!(e.to_string().contains("exists already"), "{e}");
        assert!(dest.join("a").is_file() && new.join("b").is_file());
        publish_dir(&new, &dest, &aside, true).unwrap();
        assert_eq!(names(tmp.path()), ["report"]);
        assert_eq!(names(&dest), ["b"]);
    }

    #[test]
    fn a_set_of_files_is_committed_whole_or_not_at_all() {
        let dir = tempfile::tempdir().unwrap();
        let dir = dir.path();
        let (a, b) = (dir.join("a.exr"), dir.join("a.png"));
        let px = [[0.5f32; 3]; 6];
        commit(
            vec![
                stage_exr(&a, 3, 2, &px).unwrap(),
                stage_png(&b, 3, 2, &px, 0.0).unwrap(),
            ],
            false,
        )
        .unwrap();
        assert_eq!(names(dir), ["a.exr", "a.png"]);
        // Without `replace`, an existing second file fails the set: the first is not written
        // either, and the existing file is untouched.
        let (c, d) = (dir.join("c.bin"), dir.join("a.png"));
        let old = std::fs::read(&d).unwrap();
        let e = commit(
            vec![
                stage_bytes(&c, b"c").unwrap(),
                stage_bytes(&d, b"d").unwrap(),
            ],
            false,
        )
        .unwrap_err();
        assert!(
            e.to_string().contains("a.png") && e.to_string().contains("exists"),
            "{e}"
        );
        assert_eq!(names(dir), ["a.exr", "a.png"]);
        assert_eq!(std::fs::read(&d).unwrap(), old);
        // With `replace` both are replaced.
        commit(
            vec![
                stage_bytes(&a, b"1").unwrap(),
                stage_bytes(&b, b"2").unwrap(),
            ],
            true,
        )
        .unwrap();
        assert_eq!(std::fs::read(&a).unwrap(), b"1");
        assert_eq!(std::fs::read(&b).unwrap(), b"2");
        assert_eq!(names(dir), ["a.exr", "a.png"]);
    }
}
