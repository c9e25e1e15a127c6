//! NumPy arrays in and out: rows of float32 read in place, results written into new arrays.
//!
//! An input that is already a C-contiguous float32 array of the right shape is read where it
//! lies (no copy); anything else (float64, a list, a strided view) goes through
//! `numpy.ascontiguousarray(x, dtype=float32)` first. A wrong shape is an `ArgumentError` (a
//! `ValueError`) naming the shape expected.

use crate::errors;
use glam::{Vec2, Vec3};
use numpy::{
    PyArray1, PyArray2, PyArrayDyn, PyArrayMethods, PyReadonlyArray2, PyUntypedArrayMethods,
};
use pyo3::prelude::*;

// `Vec2` and `Vec3` are `#[repr(C)]` structs of 2 and 3 f32: rows of a float32 array.
const _: () = assert!(std::mem::size_of::<Vec2>() == 8 && std::mem::align_of::<Vec2>() == 4);
const _: () = assert!(std::mem::size_of::<Vec3>() == 12 && std::mem::align_of::<Vec3>() == 4);

/// An `[N, cols]` float32 array borrowed in place, converted first where it must be.
pub fn rows_f32<'py>(
    obj: &Bound<'py, PyAny>,
    cols: usize,
    name: &str,
) -> PyResult<PyReadonlyArray2<'py, f32>> {
    let py = obj.py();
    if let Ok(a) = obj.cast::<PyArray2<f32>>() {
        if a.is_c_contiguous() && a.shape()[1] == cols {
            return Ok(a.try_readonly()?);
        }
    }
    let np = py.import("numpy")?;
    let converted = np
        .call_method1("ascontiguousarray", (obj, np.getattr("float32")?))
        .map_err(|e| {
            errors::argument(
                py,
                format!("{name}: expected a float32 array of shape [N, {cols}] ({e})"),
            )
        })?;
    let a = converted.cast_into::<PyArrayDyn<f32>>()?;
    let shape = a.shape().to_vec();
    if shape.len() != 2 || shape[1] != cols {
        return Err(errors::argument(
            py,
            format!("{name}: expected an array of shape [N, {cols}], got shape {shape:?}"),
        ));
    }
    Ok(a.cast_into::<PyArray2<f32>>()?.try_readonly()?)
}

/// The rows of an `[N, 2]` float32 slice as points.
pub fn as_vec2(s: &[f32]) -> &[Vec2] {
    assert!(s.len().is_multiple_of(2));
    // SAFETY: Vec2 is two f32 in `repr(C)` with f32's alignment (asserted above).
    unsafe { std::slice::from_raw_parts(s.as_ptr().cast::<Vec2>(), s.len() / 2) }
}

/// The rows of an `[N, 3]` float32 slice as directions.
pub fn as_vec3(s: &[f32]) -> &[Vec3] {
    assert!(s.len().is_multiple_of(3));
    // SAFETY: Vec3 is three f32 in `repr(C)` with f32's alignment (asserted above).
    unsafe { std::slice::from_raw_parts(s.as_ptr().cast::<Vec3>(), s.len() / 3) }
}

/// The rows of an `[N, 3]` float32 slice as directions, writable.
pub fn as_vec3_mut(s: &mut [f32]) -> &mut [Vec3] {
    assert!(s.len().is_multiple_of(3));
    // SAFETY: as in `as_vec3`; the borrow is unique.
    unsafe { std::slice::from_raw_parts_mut(s.as_mut_ptr().cast::<Vec3>(), s.len() / 3) }
}

/// A new float32 `[n, cols]` array (zeros).
pub fn new_rows(py: Python<'_>, n: usize, cols: usize) -> Bound<'_, PyArray2<f32>> {
    PyArray2::zeros(py, [n, cols], false)
}

/// A new float32 `[n]` array (zeros).
pub fn new_vec(py: Python<'_>, n: usize) -> Bound<'_, PyArray1<f32>> {
    PyArray1::zeros(py, [n], false)
}

/// An output array given by the caller: float32, C-contiguous, writeable, of `shape`.
fn checked_out<'py, D: numpy::ndarray::Dimension>(
    obj: &Bound<'py, PyAny>,
    shape: &[usize],
    name: &str,
) -> PyResult<Bound<'py, numpy::PyArray<f32, D>>> {
    let py = obj.py();
    let want = |got: String| {
        errors::argument(
            py,
            format!(
                "{name}: expected a C-contiguous, writeable float32 array of shape {shape:?}, got {got}"
            ),
        )
    };
    let a = obj.cast::<numpy::PyArray<f32, D>>().map_err(|_| {
        want(
            obj.repr()
                .map_or("another object".into(), |r| r.to_string()),
        )
    })?;
    let writeable: bool = a.getattr("flags")?.getattr("writeable")?.extract()?;
    if a.shape() != shape || !a.is_c_contiguous() || !writeable {
        return Err(want(format!(
            "shape {:?}{}{}",
            a.shape(),
            if a.is_c_contiguous() {
                ""
            } else {
                ", not C-contiguous"
            },
            if writeable { "" } else { ", read-only" }
        )));
    }
    Ok(a.clone())
}

/// The caller's `[n, cols]` output array (see [`checked_out`]).
pub fn out_rows<'py>(
    obj: &Bound<'py, PyAny>,
    n: usize,
    cols: usize,
    name: &str,
) -> PyResult<Bound<'py, PyArray2<f32>>> {
    checked_out(obj, &[n, cols], name)
}

/// The caller's `[n]` output array (see [`checked_out`]).
pub fn out_vec<'py>(
    obj: &Bound<'py, PyAny>,
    n: usize,
    name: &str,
) -> PyResult<Bound<'py, PyArray1<f32>>> {
    checked_out(obj, &[n], name)
}
