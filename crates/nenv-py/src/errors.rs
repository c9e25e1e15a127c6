//! nenv's errors as Python exceptions, and its warnings as Python warnings.
//!
//! The classes live in `python/nenv/_errors.py` (a Python hierarchy can inherit from both
//! `NenvError` and the built-in class a user expects: `ValueError`, `OSError`,
//! `NotImplementedError`); each carries the one-line message the command line prints.

use nenv_core::NenvError;
use pyo3::prelude::*;
use pyo3::types::PyType;
use std::ffi::CString;

/// The class `name` of `nenv._errors`.
fn class<'py>(py: Python<'py>, name: &str) -> PyResult<Bound<'py, PyType>> {
    Ok(py
        .import("nenv._errors")?
        .getattr(name)?
        .cast_into::<PyType>()?)
}

/// An exception of class `name` (of `nenv._errors`) with `message`.
pub fn raise(py: Python<'_>, name: &str, message: impl Into<String>) -> PyErr {
    match class(py, name) {
        Ok(t) => PyErr::from_type(t, message.into()),
        Err(e) => e,
    }
}

/// An `ArgumentError` (a `ValueError`): a wrong argument, shape or kind name.
pub fn argument(py: Python<'_>, message: impl Into<String>) -> PyErr {
    raise(py, "ArgumentError", message)
}

/// The exception of a library error, with the message the command line prints for it.
pub fn core(py: Python<'_>, e: NenvError) -> PyErr {
    let name = match &e {
        NenvError::Io { .. } => "FileError",
        // A file that is not there (the loaders say so in their own words).
        NenvError::Format { path, .. } if !path.exists() => "FileError",
        NenvError::Format { .. } | NenvError::InvalidPixels { .. } => "FormatError",
        NenvError::InvalidArgument(_) => "ArgumentError",
        NenvError::Unsupported { .. } => "UnsupportedError",
        NenvError::NotFound(_) => "SetupError",
        NenvError::Model(_) => "ModelError",
    };
    raise(py, name, e.to_string())
}

/// A command's error: the class of the library error it holds (if any) and the one line `nenv`
/// prints after `error: `.
pub fn command(py: Python<'_>, e: &anyhow::Error) -> PyErr {
    let name = match e.chain().find_map(|c| c.downcast_ref::<NenvError>()) {
        Some(NenvError::Io { .. }) => "FileError",
        Some(NenvError::Format { .. } | NenvError::InvalidPixels { .. }) => "FormatError",
        Some(NenvError::InvalidArgument(_)) => "ArgumentError",
        Some(NenvError::Unsupported { .. }) => "UnsupportedError",
        Some(NenvError::NotFound(_)) => "SetupError",
        Some(NenvError::Model(_)) => "ModelError",
        None => "NenvError",
    };
    raise(py, name, nenv::output::error_chain(e))
}

/// Issues `message` as a `nenv.NenvWarning` (what the command line prints as `warning: ...`).
pub fn warn(py: Python<'_>, message: &str) -> PyResult<()> {
    let category = class(py, "NenvWarning")?;
    let text = CString::new(message.replace('\0', " ")).unwrap_or_default();
    PyErr::warn(py, category.as_any(), &text, 2)
}
