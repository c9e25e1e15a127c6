//! The native module of the `nenv` Python package (`nenv._nenv`; `python/nenv` re-exports it).
//!
//! Every class wraps the method layer the command line uses (`nenv_core::MethodInputs`,
//! `nenv_core::build_sampler_with`, `nenv_core::build_radiance`), so Python gets the numbers of
//! `nenv sample`, `nenv pdf` and the Rust API bit for bit. Batches are NumPy arrays: float32
//! input of the right layout is read in place (`arrays`), the interpreter's lock is released
//! during the work and the batch is spread over rayon's threads (`threads`); errors are the
//! exceptions of `nenv._errors` with the command line's one-line messages (`errors`).

#![deny(unsafe_op_in_unsafe_fn)]

mod arrays;
mod commands;
mod errors;
mod map;
mod sampler;
mod threads;

use pyo3::prelude::*;

/// Sets the number of threads a batch is spread over: 0 (the default) for every core, 1 for the
/// calling thread only.
#[pyfunction]
fn set_threads(py: Python<'_>, n: usize) -> PyResult<()> {
    threads::set(n).map_err(|e| errors::raise(py, "NenvError", e))
}

/// The number of threads a batch is spread over now.
#[pyfunction]
fn get_threads() -> usize {
    threads::count()
}

/// The `n` points of the unit square that `nenv sample --seed SEED` draws, in its order: float32
/// `[n, 2]` (`Sampler.sample` of them gives that command's rows, bit for bit).
#[pyfunction]
#[pyo3(signature = (n, seed = 0))]
fn sample_points(py: Python<'_>, n: usize, seed: u64) -> Bound<'_, numpy::PyArray2<f32>> {
    use rand::{Rng, SeedableRng};
    let mut rng = rand_pcg::Pcg64::seed_from_u64(seed);
    let mut v = Vec::with_capacity(2 * n);
    for _ in 0..n {
        let x: f32 = rng.random();
        let y: f32 = rng.random();
        v.extend_from_slice(&[x, y]);
    }
    let a = numpy::PyArray1::from_vec(py, v);
    numpy::PyArrayMethods::reshape(&a, [n, 2]).expect("2n values")
}

#[pymodule]
fn _nenv(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<map::PyEnvMap>()?;
    m.add_class::<sampler::PySampler>()?;
    m.add_class::<sampler::PyRadiance>()?;
    m.add_function(wrap_pyfunction!(set_threads, m)?)?;
    m.add_function(wrap_pyfunction!(get_threads, m)?)?;
    m.add_function(wrap_pyfunction!(sample_points, m)?)?;
    m.add_function(wrap_pyfunction!(commands::_train, m)?)?;
    m.add_function(wrap_pyfunction!(commands::_evaluate, m)?)?;
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    Ok(())
}
