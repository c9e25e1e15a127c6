//! Finding the project's own files at run time: the checkout's `.venv` (ONNX Runtime, the Python
//! trainer's interpreter) and `train_py` (the trainer's sources).
//!
//! One rule for every lookup: a file or folder `marker` (a path relative to the checkout) is looked
//! for in the current directory and each of its ancestors, then in the folder of the running
//! executable and each of its ancestors; the first folder that holds it is the project folder.
//! So `nenv` run anywhere inside a checkout finds that checkout, and `target/release/nenv` run from
//! elsewhere finds the checkout it was built in. Nothing depends on where the binary was compiled.
//! Callers that take an explicit path (an option, an environment variable) try it first and never
//! fall back from a wrong one silently.

use crate::{NenvError, Result};
use std::path::{Path, PathBuf};

/// The folders whose ancestors are searched, in order: the current directory, then the folder of
/// the running executable (each only where it can be read).
pub fn search_starts() -> Vec<PathBuf> {
    let mut starts = Vec::new();
    if let Ok(cwd) = std::env::current_dir() {
        starts.push(cwd);
    }
    if let Some(dir) = std::env::current_exe()
        .ok()
        .and_then(|e| e.parent().map(Path::to_path_buf))
    {
        if !starts.contains(&dir) {
            starts.push(dir);
        }
    }
    starts
}

/// Every folder, in search order and without repeats, that holds `marker`, over the ancestors of
/// each of `starts` (the first is what [`find_from`] returns; ONNX Runtime's discovery goes on to
/// the next `.venv` when one has no library).
pub fn candidates_from(marker: &Path, starts: &[PathBuf]) -> Vec<PathBuf> {
    let mut found: Vec<PathBuf> = Vec::new();
    for start in starts {
        for dir in start.ancestors() {
            if dir.join(marker).exists() && !found.iter().any(|f| f == dir) {
                found.push(dir.to_path_buf());
            }
        }
    }
    found
}

/// The project folder that holds `marker`, searched from `starts` (see the module notes).
///
/// The error names the marker, every start folder, and `hint` (what to do about it).
pub fn find_from(marker: &Path, starts: &[PathBuf], hint: &str) -> Result<PathBuf> {
    candidates_from(marker, starts)
        .into_iter()
        .next()
        .ok_or_else(|| {
            let looked: Vec<String> = starts.iter().map(|s| s.display().to_string()).collect();
            let looked = if looked.is_empty() {
                "nowhere (neither the current directory nor the executable's folder is readable)"
                    .to_string()
            } else {
                format!("{} or their ancestors", looked.join(", "))
            };
            NenvError::NotFound(format!(
                "{} not found in {looked}; {hint}",
                marker.display()
            ))
        })
}

/// [`find_from`] from [`search_starts`].
pub fn find(marker: impl AsRef<Path>, hint: &str) -> Result<PathBuf> {
    find_from(marker.as_ref(), &search_starts(), hint)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_nearest_ancestor_wins_and_starts_keep_their_order() {
        let tmp = tempfile::tempdir().unwrap();
        let root = tmp.path();
        let inner = root.join("a/b/c");
        let other = root.join("x/y");
        std::fs::create_dir_all(&inner).unwrap();
        std::fs::create_dir_all(&other).unwrap();
        std::fs::create_dir_all(root.join(".venv")).unwrap();
        std::fs::create_dir_all(root.join("a/b/.venv")).unwrap();
        std::fs::create_dir_all(root.join("x/.venv")).unwrap();
        let m = Path::new(".venv");
        let starts = [inner.clone(), other.clone()];
        assert_eq!(find_from(m, &starts, "").unwrap(), root.join("a/b"));
        let all = candidates_from(m, &starts);
        assert_eq!(all, [root.join("a/b"), root.to_path_buf(), root.join("x")]);
        // The second start is searched when the first finds nothing.
        let starts = [root.join("a/b/c"), other];
        assert_eq!(
            find_from(Path::new("x/.venv"), &starts, "").unwrap(),
            root.to_path_buf()
        );
        // A marker may be a nested path.
        std::fs::create_dir_all(root.join("a/train_py/nenv_train")).unwrap();
        assert_eq!(
            find_from(Path::new("train_py/nenv_train"), &[inner], "").unwrap(),
            root.join("a")
        );
    }

    #[test]
    fn nothing_found_names_the_marker_the_folders_and_the_hint() {
        let tmp = tempfile::tempdir().unwrap();
        let start = tmp.path().join("deep/er");
        std::fs::create_dir_all(&start).unwrap();
        let marker = Path::new("no-such-marker-7f3a/inside");
        let e = find_from(marker, std::slice::from_ref(&start), "run the set-up")
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("no-such-marker-7f3a/inside")
                && e.contains(&start.display().to_string())
                && e.contains("ancestors")
                && e.ends_with("run the set-up"),
            "{e}"
        );
        let e = find_from(marker, &[], "hint").unwrap_err().to_string();
        assert!(e.contains("nowhere"), "{e}");
    }
}
