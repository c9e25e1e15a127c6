//! Finding, checking and loading the ONNX Runtime shared library, once per process.
//!
//! `ort` is built with `load-dynamic`: the library is not linked but opened at run time. Where it
//! comes from, first match wins:
//!
//! 1. an explicit path (a command-line option, or [`OrtRuntime::init`]`(Some(path))`);
//! 2. the `ORT_DYLIB_PATH` environment variable (`scripts/test.sh` exports it);
//! 3. the repository's `.venv`: the file `.venv/ort-dylib-path` written by `scripts/setup.sh`, or
//!    failing that the library inside `.venv/lib/python*/site-packages/onnxruntime/capi/`. The
//!    `.venv` is found by the project's one rule ([`crate::project`]): the current directory and
//!    its ancestors, then the running executable's folder and its ancestors (so
//!    `target/debug/nenv` finds the checkout it was built in).
//!
//! A path from 1 or 2 that is missing or wrong is an error (it is never silently skipped). Before
//! the path is handed to `ort` it is checked here: it must be a regular file, start like a shared
//! library of this platform, and (when its name carries a version, as the wheel's
//! `libonnxruntime.so.1.31.1` does) be ONNX Runtime 1.x with x >= [`ort::MINOR_VERSION`]. `ort`
//! then checks the version the library reports; its loader runs inside `catch_unwind`, so a bad
//! library becomes an error, never a panic. Every such error names the file and ends with the
//! set-up command [`SETUP_HINT`].

use crate::{NenvError, Result};
use std::ffi::OsString;
use std::fmt;
use std::io::Read;
use std::path::{Path, PathBuf};
use std::sync::{Mutex, OnceLock};

/// The command that installs the ONNX Runtime library this build expects.
pub const SETUP_HINT: &str = "run `bash scripts/setup.sh runtime` in the repository (it installs \
onnxruntime 1.31.1 into .venv and writes .venv/ort-dylib-path), or set ORT_DYLIB_PATH to \
libonnxruntime of version 1.31 or newer";

/// Where the library path came from.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum LibrarySource {
    /// Given by the caller.
    Explicit,
    /// The `ORT_DYLIB_PATH` environment variable.
    EnvVar,
    /// Found through the `.venv` at this folder.
    Venv(PathBuf),
}

impl fmt::Display for LibrarySource {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            LibrarySource::Explicit => f.write_str("explicit path"),
            LibrarySource::EnvVar => f.write_str("ORT_DYLIB_PATH"),
            LibrarySource::Venv(v) => write!(f, "{}", v.display()),
        }
    }
}

/// A checked ONNX Runtime library file, not yet loaded.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct RuntimeLibrary {
    /// Absolute path of the library.
    pub path: PathBuf,
    /// `(major, minor, patch)` read from the file name, where it has one.
    pub version_from_name: Option<(u32, u32, u32)>,
    /// How the path was found.
    pub source: LibrarySource,
}

/// Which hardware runs the models' sessions.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum ExecutionProvider {
    /// ONNX Runtime's CPU provider (the default, always available).
    #[default]
    Cpu,
    /// The CUDA provider on this device. Needs the `cuda` cargo feature and an ONNX Runtime build
    /// with CUDA (the `onnxruntime-gpu` wheel); otherwise loading a model fails with an error.
    Cuda {
        /// CUDA device ordinal.
        device_id: i32,
    },
}

impl std::str::FromStr for ExecutionProvider {
    type Err = NenvError;

    /// `cpu`, `cuda` (device 0) or `cuda:N`.
    fn from_str(s: &str) -> Result<Self> {
        match s {
            "cpu" => Ok(ExecutionProvider::Cpu),
            "cuda" => Ok(ExecutionProvider::Cuda { device_id: 0 }),
            _ => match s.strip_prefix("cuda:").map(str::parse::<i32>) {
                Some(Ok(device_id)) if device_id >= 0 => Ok(ExecutionProvider::Cuda { device_id }),
                _ => Err(NenvError::InvalidArgument(format!(
                    "execution provider `{s}`: expected cpu, cuda or cuda:N"
                ))),
            },
        }
    }
}

impl fmt::Display for ExecutionProvider {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            ExecutionProvider::Cpu => f.write_str("cpu"),
            ExecutionProvider::Cuda { device_id } => write!(f, "cuda:{device_id}"),
        }
    }
}

fn runtime_error(path: &Path, cause: impl fmt::Display) -> NenvError {
    NenvError::Model(format!("{}: {cause}; {SETUP_HINT}", path.display()))
}

/// Finds the library in the documented order, looking for `.venv` by the project's one rule
/// ([`crate::project`]: the current directory, the executable's folder, and their ancestors).
/// Checks the file (see [`check_library`]) but does not load it.
pub fn find_library(explicit: Option<&Path>) -> Result<RuntimeLibrary> {
    find_library_from(
        explicit,
        std::env::var_os("ORT_DYLIB_PATH"),
        &crate::project::search_starts(),
    )
}

/// [`find_library`] with its inputs spelled out: the explicit path, the value of
/// `ORT_DYLIB_PATH`, and the folders whose ancestors may hold `.venv`.
pub fn find_library_from(
    explicit: Option<&Path>,
    env_var: Option<OsString>,
    venv_starts: &[PathBuf],
) -> Result<RuntimeLibrary> {
    if let Some(p) = explicit {
        return check_library(p, LibrarySource::Explicit);
    }
    if let Some(v) = env_var.filter(|v| !v.is_empty()) {
        return check_library(Path::new(&v), LibrarySource::EnvVar);
    }
    let mut looked = Vec::new();
    for dir in crate::project::candidates_from(Path::new(".venv"), venv_starts) {
        let venv = dir.join(".venv");
        if !venv.is_dir() {
            continue;
        }
        looked.push(venv.display().to_string());
        if let Some(lib) = library_in_venv(&venv)? {
            return check_library(&lib, LibrarySource::Venv(venv));
        }
    }
    let where_ = if looked.is_empty() {
        "no .venv in the current directory, the executable's folder or their ancestors".to_string()
    } else {
        format!("no ONNX Runtime library in {}", looked.join(", "))
    };
    Err(NenvError::Model(format!(
        "ONNX Runtime library not found: no explicit path, ORT_DYLIB_PATH is unset, and {where_}; \
         {SETUP_HINT}"
    )))
}

/// The library a `.venv` provides: the path in `ort-dylib-path`, else the wheel's file.
fn library_in_venv(venv: &Path) -> Result<Option<PathBuf>> {
    let pointer = venv.join("ort-dylib-path");
    if pointer.is_file() {
        let text = crate::io::read_input_text(&pointer, "library pointer", 64 << 10)?;
        let line = text.lines().next().unwrap_or("").trim();
        if line.is_empty() {
            return Err(runtime_error(&pointer, "empty file"));
        }
        let p = PathBuf::from(line);
        // A relative path in the pointer file is relative to the checkout.
        let p = if p.is_relative() {
            venv.parent().unwrap_or(venv).join(p)
        } else {
            p
        };
        return Ok(Some(p));
    }
    let lib = venv.join("lib");
    let Ok(entries) = std::fs::read_dir(&lib) else {
        return Ok(None);
    };
    let mut found: Vec<PathBuf> = Vec::new();
    for py in entries.flatten() {
        let capi = py.path().join("site-packages/onnxruntime/capi");
        if let Ok(files) = std::fs::read_dir(&capi) {
            for f in files.flatten() {
                let name = f.file_name().to_string_lossy().into_owned();
                if name.starts_with("libonnxruntime.so.")
                    || (name.starts_with("libonnxruntime.") && name.ends_with(".dylib"))
                {
                    found.push(f.path());
                }
            }
        }
    }
    found.sort();
    Ok(found.into_iter().next())
}

/// `(major, minor, patch)` from names such as `libonnxruntime.so.1.31.1`,
/// `libonnxruntime.1.31.1.dylib` or `onnxruntime-1.31.1.dll`; `None` when the name has none.
pub fn version_from_file_name(name: &str) -> Option<(u32, u32, u32)> {
    let digits_start = name.find(|c: char| c.is_ascii_digit())?;
    let rest = &name[digits_start..];
    let mut it = rest
        .split(|c: char| !c.is_ascii_digit())
        .take_while(|s| !s.is_empty());
    let major = it.next()?.parse().ok()?;
    let minor = it.next()?.parse().ok()?;
    let patch = it.next().and_then(|p| p.parse().ok()).unwrap_or(0);
    Some((major, minor, patch))
}

/// Checks that `path` looks like an ONNX Runtime library of a version this build can use,
/// without loading it.
pub fn check_library(path: &Path, source: LibrarySource) -> Result<RuntimeLibrary> {
    let runtime_error =
        |path: &Path, cause: String| runtime_error(path, format!("{cause} (from {source})"));
    let meta = std::fs::metadata(path)
        .map_err(|e| runtime_error(path, format!("cannot read the ONNX Runtime library: {e}")))?;
    if !meta.is_file() {
        return Err(runtime_error(
            path,
            "not a file (expected the ONNX Runtime shared library)".into(),
        ));
    }
    let abs = std::fs::canonicalize(path).map_err(|e| runtime_error(path, e.to_string()))?;
    let mut magic = [0u8; 4];
    let n = std::fs::File::open(&abs)
        .and_then(|mut f| f.read(&mut magic))
        .map_err(|e| runtime_error(path, e.to_string()))?;
    if !looks_like_shared_library(&magic[..n]) {
        return Err(runtime_error(
            path,
            "not a shared library of this platform".into(),
        ));
    }
    let name = abs
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    // Only ONNX Runtime's own names say its version; any other name is left to the check of the
    // version the library reports once loaded.
    let version = if name.contains("onnxruntime") {
        version_from_file_name(&name)
    } else {
        None
    };
    if let Some((major, minor, patch)) = version {
        if major != 1 || minor < ort::MINOR_VERSION {
            return Err(runtime_error(
                path,
                format!(
                    "ONNX Runtime {major}.{minor}.{patch}, but this build needs 1.{} or newer",
                    ort::MINOR_VERSION
                ),
            ));
        }
    }
    if magic[..n] == *b"\x7fELF" {
        // A truncated library would be mapped past its end and crash the process (SIGBUS) when
        // the loader touches the missing pages: check its tables against its size first.
        check_elf_complete(&abs, meta.len()).map_err(|why| runtime_error(path, why))?;
    }
    Ok(RuntimeLibrary {
        path: abs,
        version_from_name: version,
        source,
    })
}

/// Checks that an ELF file holds everything its headers point at: the program header table and
/// every segment's file bytes (what the loader maps), and the section header table and every
/// section with file contents. `Err` says what lies past the end.
pub fn check_elf_complete(path: &Path, len: u64) -> std::result::Result<(), String> {
    use std::io::{Seek, SeekFrom};
    let mut f = std::fs::File::open(path).map_err(|e| e.to_string())?;
    let mut h = [0u8; 64];
    f.read_exact(&mut h[..52.min(len as usize)])
        .map_err(|_| format!("truncated: {len} bytes, shorter than an ELF header"))?;
    let wide = match h[4] {
        1 => false,
        2 => true,
        c => return Err(format!("not a valid ELF file (class {c})")),
    };
    let little = match h[5] {
        1 => true,
        2 => false,
        d => return Err(format!("not a valid ELF file (data encoding {d})")),
    };
    if wide {
        f.read_exact(&mut h[52..64])
            .map_err(|_| format!("truncated: {len} bytes, shorter than an ELF header"))?;
    }
    let get = |b: &[u8], at: usize, size: usize| -> u64 {
        let bytes = &b[at..at + size];
        let mut v = 0u64;
        for i in 0..size {
            let byte = if little {
                bytes[size - 1 - i]
            } else {
                bytes[i]
            };
            v = (v << 8) | byte as u64;
        }
        v
    };
    // (offset, entry size, count) of the program and section header tables.
    let (ph, phent, phnum, sh, shent, shnum) = if wide {
        (
            get(&h, 32, 8),
            get(&h, 54, 2),
            get(&h, 56, 2),
            get(&h, 40, 8),
            get(&h, 58, 2),
            get(&h, 60, 2),
        )
    } else {
        (
            get(&h, 28, 4),
            get(&h, 42, 2),
            get(&h, 44, 2),
            get(&h, 32, 4),
            get(&h, 46, 2),
            get(&h, 48, 2),
        )
    };
    let short = |what: &str, end: u64| {
        format!("truncated: {len} bytes, but its {what} ends at byte {end} (an incomplete copy?)")
    };
    let mut table =
        |what: &str, off: u64, ent: u64, num: u64| -> std::result::Result<Vec<u8>, String> {
            let end = off.saturating_add(ent.saturating_mul(num));
            if end > len {
                return Err(short(what, end));
            }
            let mut buf = vec![0u8; (ent * num) as usize];
            f.seek(SeekFrom::Start(off))
                .and_then(|_| f.read_exact(&mut buf))
                .map_err(|e| e.to_string())?;
            Ok(buf)
        };
    let phs = table("program header table", ph, phent, phnum)?;
    let shs = table("section header table", sh, shent, shnum)?;
    for e in phs.chunks_exact(phent.max(1) as usize) {
        let (off, filesz) = if wide {
            (get(e, 8, 8), get(e, 32, 8))
        } else {
            (get(e, 4, 4), get(e, 16, 4))
        };
        let end = off.saturating_add(filesz);
        if end > len {
            return Err(short("segment", end));
        }
    }
    const SHT_NOBITS: u64 = 8;
    for e in shs.chunks_exact(shent.max(1) as usize) {
        let kind = get(e, 4, 4);
        let (off, size) = if wide {
            (get(e, 24, 8), get(e, 32, 8))
        } else {
            (get(e, 16, 4), get(e, 20, 4))
        };
        let end = off.saturating_add(size);
        if kind != SHT_NOBITS && end > len {
            return Err(short("section", end));
        }
    }
    Ok(())
}

fn looks_like_shared_library(magic: &[u8]) -> bool {
    if cfg!(target_os = "linux") || cfg!(target_os = "freebsd") || cfg!(target_os = "android") {
        magic == b"\x7fELF"
    } else if cfg!(target_os = "macos") || cfg!(target_os = "ios") {
        matches!(
            magic,
            [0xcf, 0xfa, 0xed, 0xfe] | [0xce, 0xfa, 0xed, 0xfe] | [0xca, 0xfe, 0xba, 0xbe]
        )
    } else if cfg!(target_os = "windows") {
        magic.starts_with(b"MZ")
    } else {
        true
    }
}

/// The loaded ONNX Runtime and its one `ort` environment. There is one per process.
pub struct OrtRuntime {
    library: RuntimeLibrary,
    environment: ort::environment::Environment,
}

impl fmt::Debug for OrtRuntime {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("OrtRuntime")
            .field("library", &self.library)
            .finish_non_exhaustive()
    }
}

static RUNTIME: OnceLock<OrtRuntime> = OnceLock::new();
static INIT_LOCK: Mutex<()> = Mutex::new(());

impl OrtRuntime {
    /// The process's runtime, loading it on first use from the documented search order.
    pub fn global() -> Result<&'static OrtRuntime> {
        Self::init(None)
    }

    /// Loads the runtime once per process. With `Some(path)`, that file must be the one loaded:
    /// asking for a second, different library after the first one is an error. A failed attempt
    /// leaves nothing behind, so a later call with a good library still succeeds.
    pub fn init(explicit: Option<&Path>) -> Result<&'static OrtRuntime> {
        if let Some(rt) = RUNTIME.get() {
            return rt.check_same(explicit);
        }
        let _guard = INIT_LOCK.lock().unwrap_or_else(|p| p.into_inner());
        if let Some(rt) = RUNTIME.get() {
            return rt.check_same(explicit);
        }
        let library = find_library(explicit)?;
        let environment = load(&library)?;
        Ok(RUNTIME.get_or_init(|| OrtRuntime {
            library,
            environment,
        }))
    }

    fn check_same(&'static self, explicit: Option<&Path>) -> Result<&'static OrtRuntime> {
        if let Some(p) = explicit {
            let same = std::fs::canonicalize(p)
                .map(|c| c == self.library.path)
                .unwrap_or(false);
            if !same {
                return Err(NenvError::Model(format!(
                    "{}: ONNX Runtime is already loaded from {} in this process",
                    p.display(),
                    self.library.path.display()
                )));
            }
        }
        Ok(self)
    }

    /// The library file that was loaded.
    pub fn library(&self) -> &RuntimeLibrary {
        &self.library
    }

    pub(crate) fn environment(&self) -> &ort::environment::Environment {
        &self.environment
    }
}

fn load(library: &RuntimeLibrary) -> Result<ort::environment::Environment> {
    let path = library.path.clone();
    let attempt = std::panic::catch_unwind(move || -> std::result::Result<_, String> {
        let builder = ort::init_from(&path).map_err(|e| e.to_string())?;
        builder
            .with_name("nenv")
            .with_telemetry(false)
            .build()
            .map_err(|e| e.to_string())
    });
    match attempt {
        Ok(Ok(env)) => Ok(env),
        Ok(Err(e)) => Err(runtime_error(
            &library.path,
            format!("cannot load ONNX Runtime: {e}"),
        )),
        Err(_) => Err(runtime_error(
            &library.path,
            "ONNX Runtime panicked while loading",
        )),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn versions_from_file_names() {
        assert_eq!(
            version_from_file_name("libonnxruntime.so.1.31.1"),
            Some((1, 31, 1))
        );
        assert_eq!(
            version_from_file_name("libonnxruntime.1.20.0.dylib"),
            Some((1, 20, 0))
        );
        assert_eq!(version_from_file_name("libonnxruntime.so"), None);
        assert_eq!(version_from_file_name("onnxruntime.dll"), None);
    }

    #[test]
    fn truncated_elf_files_are_found_out() {
        // This test binary is a complete ELF file; cut copies of it are not.
        let exe = std::env::current_exe().unwrap();
        let len = std::fs::metadata(&exe).unwrap().len();
        check_elf_complete(&exe, len).unwrap();
        let bytes = std::fs::read(&exe).unwrap();
        let tmp = tempfile::tempdir().unwrap();
        for cut in [10, 63, 4096, (len / 2) as usize, len as usize - 1] {
            let p = tmp.path().join(format!("cut{cut}"));
            std::fs::write(&p, &bytes[..cut]).unwrap();
            let e = check_elf_complete(&p, cut as u64).unwrap_err();
            assert!(e.contains("truncated"), "{cut}: {e}");
            let e = check_library(&p, LibrarySource::Explicit)
                .unwrap_err()
                .to_string();
            assert!(e.contains("truncated") && e.contains(SETUP_HINT), "{e}");
        }
    }

    #[test]
    fn providers_parse() {
        assert_eq!(
            "cpu".parse::<ExecutionProvider>().unwrap(),
            ExecutionProvider::Cpu
        );
        assert_eq!(
            "cuda:2".parse::<ExecutionProvider>().unwrap(),
            ExecutionProvider::Cuda { device_id: 2 }
        );
        assert!("gpu".parse::<ExecutionProvider>().is_err());
        assert!("cuda:-1".parse::<ExecutionProvider>().is_err());
    }
}
