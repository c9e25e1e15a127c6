//! `nenv.EnvMap`: a loaded, validated map and what `nenv info` says about it.

use crate::errors;
use nenv_core::io::{load_map, InvalidPolicy, LoadOptions, ValidationReport};
use nenv_core::summary::MapSummary;
use nenv_core::{EnvMap, NenvError};
use numpy::{PyArray3, PyArrayMethods};
use pyo3::prelude::*;
use pyo3::types::PyDict;
use std::path::PathBuf;
use std::sync::{Arc, OnceLock};

/// An environment map (equirectangular, linear RGB), loaded from a `.hdr` or `.exr` file with the
/// command line's validation: NaN, infinite and negative values are an error (a `FormatError`
/// naming the file and the first bad value) unless `replace_invalid=True`, which replaces them
/// with 0 and issues a `nenv.NenvWarning` per kind of bad value.
///
/// The properties are those of `nenv info`: `width`, `height`, `energy` (the integral of the
/// luminance over the sphere), `min`, `max`, `mean` (per channel), `weight_sum` (the sum of the
/// samplers' pixel weights, 0 for a map the samplers sample uniformly), `brightest` and
/// `invalid` (dicts); `summary()` is the object `nenv info --json` prints.
#[pyclass(frozen, name = "EnvMap", module = "nenv")]
pub struct PyEnvMap {
    pub map: Arc<EnvMap>,
    pub path: Option<PathBuf>,
    report: ValidationReport,
    warnings: Vec<String>,
    summary: OnceLock<MapSummary>,
}

impl PyEnvMap {
    fn summary_ref(&self) -> &MapSummary {
        self.summary.get_or_init(|| MapSummary::of(&self.map))
    }
}

/// The `--replace-invalid` hint of the command line, in Python's words.
fn replace_invalid_hint(e: NenvError) -> NenvError {
    match e {
        NenvError::InvalidPixels { path, reason } => NenvError::InvalidPixels {
            path,
            reason: format!("{reason} (pass replace_invalid=True to replace them with 0)"),
        },
        other => other,
    }
}

#[pymethods]
impl PyEnvMap {
    /// Loads and validates a `.hdr` or `.exr` map (see the class documentation).
    #[staticmethod]
    #[pyo3(signature = (path, *, replace_invalid = false))]
    fn load(py: Python<'_>, path: PathBuf, replace_invalid: bool) -> PyResult<Self> {
        let opts = LoadOptions {
            invalid: if replace_invalid {
                InvalidPolicy::ReplaceWithZero
            } else {
                InvalidPolicy::Error
            },
        };
        let loaded = py
            .detach(|| load_map(&path, &opts).map_err(replace_invalid_hint))
            .map_err(|e| errors::core(py, e))?;
        let warnings: Vec<String> = loaded
            .warnings()
            .into_iter()
            .map(|w| format!("{}: {w}", path.display()))
            .collect();
        for w in &warnings {
            errors::warn(py, w)?;
        }
        Ok(PyEnvMap {
            map: Arc::new(loaded.map),
            path: Some(path),
            report: loaded.report,
            warnings,
            summary: OnceLock::new(),
        })
    }

    /// The file the map was loaded from.
    #[getter]
    fn path(&self) -> Option<String> {
        self.path.as_ref().map(|p| p.display().to_string())
    }

    #[getter]
    fn width(&self) -> usize {
        self.map.width()
    }

    #[getter]
    fn height(&self) -> usize {
        self.map.height()
    }

    /// The integral of the luminance over the sphere.
    #[getter]
    fn energy(&self) -> f64 {
        self.summary_ref().energy
    }

    /// The smallest value of each channel.
    #[getter]
    fn min(&self) -> [f32; 3] {
        self.summary_ref().min
    }

    /// The largest value of each channel.
    #[getter]
    fn max(&self) -> [f32; 3] {
        self.summary_ref().max
    }

    /// The mean of each channel over the pixels.
    #[getter]
    fn mean(&self) -> [f64; 3] {
        self.summary_ref().mean
    }

    /// The sum of the samplers' pixel weights (luminance x sin(theta)); 0 where the map has no
    /// energy and the samplers sample the sphere uniformly.
    #[getter]
    fn weight_sum(&self) -> f64 {
        self.summary_ref().weight_sum
    }

    /// The brightest pixel: `row`, `col`, `rgb`, `luminance`, `uv`, `dir`.
    #[getter]
    fn brightest<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let b = &self.summary_ref().brightest;
        let d = PyDict::new(py);
        d.set_item("row", b.row)?;
        d.set_item("col", b.col)?;
        d.set_item("rgb", b.rgb)?;
        d.set_item("luminance", b.luminance)?;
        d.set_item("uv", [b.uv.x, b.uv.y])?;
        d.set_item("dir", [b.dir.x, b.dir.y, b.dir.z])?;
        Ok(d)
    }

    /// Counts of bad values found while loading (`nan`, `pos_inf`, `neg_inf`, `negative`) and
    /// whether they were `replaced` with 0.
    #[getter]
    fn invalid<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let r = &self.report;
        let d = PyDict::new(py);
        d.set_item("nan", r.nan)?;
        d.set_item("pos_inf", r.pos_inf)?;
        d.set_item("neg_inf", r.neg_inf)?;
        d.set_item("negative", r.negative)?;
        d.set_item("replaced", r.replaced)?;
        Ok(d)
    }

    /// What loading warned about (each line names the file).
    #[getter]
    fn warnings(&self) -> Vec<String> {
        self.warnings.clone()
    }

    /// The object `nenv info --json` prints for this map.
    fn summary<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let s = self.summary_ref();
        let d = PyDict::new(py);
        d.set_item("map", self.path())?;
        d.set_item("width", s.width)?;
        d.set_item("height", s.height)?;
        d.set_item("min", s.min)?;
        d.set_item("max", s.max)?;
        d.set_item("mean", s.mean)?;
        d.set_item("energy", s.energy)?;
        d.set_item("weight_sum", s.weight_sum)?;
        d.set_item("brightest", self.brightest(py)?)?;
        d.set_item("invalid", self.invalid(py)?)?;
        Ok(d)
    }

    /// The pixels, float32 `[height, width, 3]` (a copy; row 0 is the top, theta = 0).
    fn pixels<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArray3<f32>>> {
        let (w, h) = (self.map.width(), self.map.height());
        let a = PyArray3::<f32>::zeros(py, [h, w, 3], false);
        {
            let mut rw = a.try_readwrite()?;
            let out = rw.as_slice_mut()?;
            for (o, p) in out.chunks_exact_mut(3).zip(self.map.pixels()) {
                o.copy_from_slice(p);
            }
        }
        Ok(a)
    }

    fn __repr__(&self) -> String {
        match &self.path {
            Some(p) => format!(
                "EnvMap({:?}, {}x{})",
                p.display().to_string(),
                self.map.width(),
                self.map.height()
            ),
            None => format!("EnvMap({}x{})", self.map.width(), self.map.height()),
        }
    }
}
