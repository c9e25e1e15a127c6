//! `nenv.Sampler` and `nenv.Radiance`: the methods of the method layer
//! (`nenv_core::build_sampler_with`, `nenv_core::build_radiance`) over NumPy batches.

use crate::arrays::{
    as_vec2, as_vec3, as_vec3_mut, new_rows, new_vec, out_rows, out_vec, rows_f32,
};
use crate::errors;
use crate::map::PyEnvMap;
use crate::threads;
use glam::Vec2;
use nenv_core::compensation::{compensated_map, Compensation};
use nenv_core::equirect::SIN_THETA_MIN;
use nenv_core::lookup::Filter;
use nenv_core::method::RadianceOptions;
use nenv_core::neural::Engine;
use nenv_core::tabular::{Alias2D, PiecewiseConstant2D};
use nenv_core::{
    build_radiance, build_sampler_with, EnvMap, EnvRadiance, EnvSampler, InputNames, Inputs,
    Loaded, MethodInputs, NenvError, RadianceKind, SamplerKind,
};
use numpy::{PyArray1, PyArray2, PyArrayMethods};
use pyo3::exceptions::PyNotImplementedError;
use pyo3::prelude::*;
use pyo3::types::PyDict;
use rayon::prelude::*;
use std::path::PathBuf;
use std::sync::Arc;

/// Directions and densities, as `Sampler.sample` returns them.
type Sampled<'py> = (Bound<'py, PyArray2<f32>>, Bound<'py, PyArray1<f32>>);

/// A method name with an optional size: `sh:4` (bands), `sg:8` (lobes), `pc`.
fn split_spec(spec: &str) -> (&str, Option<&str>) {
    match spec.split_once(':') {
        Some((k, n)) => (k.trim(), Some(n.trim())),
        None => (spec.trim(), None),
    }
}

/// The size of `sh:N` / `sg:N` (a positive integer).
fn parse_size(spec: &str, n: &str) -> Result<usize, NenvError> {
    n.parse::<usize>().ok().filter(|&n| n > 0).ok_or_else(|| {
        NenvError::InvalidArgument(format!(
            "`{spec}`: the size after `:` must be a positive integer"
        ))
    })
}

/// A sampler kind and its options from `pc`, `sh:4`, `sg:8`, ...
fn sampler_spec(spec: &str) -> Result<(SamplerKind, RadianceOptions), NenvError> {
    let (name, size) = split_spec(spec);
    let kind: SamplerKind = name.parse()?;
    let mut options = RadianceOptions::default();
    match (kind, size) {
        (_, None) => {}
        (SamplerKind::Sh, Some(n)) => options.sh_bands = parse_size(spec, n)?,
        (SamplerKind::Sg, Some(n)) => options.sg_lobes = parse_size(spec, n)?,
        (k, Some(_)) => {
            return Err(NenvError::InvalidArgument(format!(
                "`{spec}`: only `sh:N` and `sg:N` take a size, not `{k}`"
            )))
        }
    }
    Ok((kind, options))
}

/// The radiance kind and options of `bilinear`, `nearest`, `image`, `sh:N`, `sg:N`, `neural`,
/// `constant`.
fn radiance_spec(spec: &str) -> Result<(RadianceKind, RadianceOptions), NenvError> {
    let (name, size) = split_spec(spec);
    let mut options = RadianceOptions::default();
    let kind = match name.to_ascii_lowercase().as_str() {
        "bilinear" | "nearest" => {
            options.filter = name.parse::<Filter>()?;
            RadianceKind::Image
        }
        _ => name.parse::<RadianceKind>().map_err(|_| {
            NenvError::InvalidArgument(format!(
                "unknown radiance '{name}' (expected one of: bilinear, nearest, sh:N, sg:N, neural, constant)"
            ))
        })?,
    };
    match (kind, size) {
        (_, None) => {}
        (RadianceKind::Sh, Some(n)) => options.sh_bands = parse_size(spec, n)?,
        (RadianceKind::Sg, Some(n)) => options.sg_lobes = parse_size(spec, n)?,
        (_, Some(_)) => {
            return Err(NenvError::InvalidArgument(format!(
                "`{spec}`: only `sh:N` and `sg:N` take a size"
            )))
        }
    }
    Ok((kind, options))
}

/// The compensation argument: `"off"`, `None` or `False`; `"mean"` or `True`; a level (a
/// finite number >= 0, in the map's units).
fn compensation_arg(py: Python<'_>, arg: Option<&Bound<'_, PyAny>>) -> PyResult<Compensation> {
    let Some(a) = arg else {
        return Ok(Compensation::Off);
    };
    if a.is_none() {
        return Ok(Compensation::Off);
    }
    if let Ok(b) = a.extract::<bool>() {
        return Ok(if b {
            Compensation::Mean
        } else {
            Compensation::Off
        });
    }
    if let Ok(s) = a.extract::<String>() {
        return match s.to_ascii_lowercase().as_str() {
            "off" | "none" => Ok(Compensation::Off),
            "mean" => Ok(Compensation::Mean),
            "auto" => Ok(Compensation::Auto),
            _ => Err(errors::argument(
                py,
                format!(
                    "compensation: expected \"off\", \"mean\", \"auto\" or a level >= 0, got {s:?}"
                ),
            )),
        };
    }
    match a.extract::<f64>() {
        Ok(c) if c.is_finite() && c >= 0.0 => Ok(Compensation::Level(c as f32)),
        _ => Err(errors::argument(
            py,
            format!(
                "compensation: expected \"off\", \"mean\", \"auto\" or a level >= 0, got {}",
                a.repr()?
            ),
        )),
    }
}

/// The inputs of a method: the map already loaded (its file only named, for warnings and the
/// model's source check) and the model folder.
fn inputs_of(map: Option<&PyEnvMap>, model: Option<&PathBuf>, engine: Engine) -> MethodInputs {
    let mut inputs = MethodInputs::new().with_names(InputNames {
        map: "a map (nenv.EnvMap)".into(),
        model: "model=DIR".into(),
        ..InputNames::default()
    });
    if let Some(m) = map {
        if let Some(p) = &m.path {
            inputs = inputs.with_map_file(p, nenv_core::io::InvalidPolicy::Error);
        }
        inputs = inputs.with_map(m.map.clone());
    }
    if let Some(dir) = model {
        inputs = inputs.with_model_dir(dir, engine);
    }
    inputs
}

fn engine_arg(engine: &str) -> Result<Engine, NenvError> {
    engine.parse::<Engine>()
}

/// Warnings of a method's inputs, and the error for `model=` given to a method without a model.
fn after_build(
    py: Python<'_>,
    inputs: &MethodInputs,
    model: Option<&PathBuf>,
    which: &str,
) -> PyResult<()> {
    for w in inputs.warnings() {
        errors::warn(py, &w.to_string())?;
    }
    if model.is_some() {
        if !inputs.model_loaded() {
            return Err(errors::argument(
                py,
                format!("model= is only for the {which} that use a trained model (neural)"),
            ));
        }
        if let Some(w) = inputs
            .model_source_warning()
            .map_err(|e| errors::core(py, e))?
        {
            errors::warn(py, &w.to_string())?;
        }
    }
    Ok(())
}

/// An importance sampler of directions for a map: `Sampler(map, kind, compensation=..., model=,
/// engine=)`.
///
/// `kind`: `pc` (default), `hier`, `alias`, `sh:N` / `sg:N` (the map's spherical-harmonics /
/// spherical-Gaussian approximation with N bands / lobes, tabulated and sampled exactly; `sh`
/// and `sg` alone use the command line's defaults), `neural` (the trained flow of `model=DIR`,
/// run by `engine=` `auto` | `ort` | `native`; `map` may be None), `uniform`.
///
/// `compensation` (the exact samplers `pc`, `hier`, `alias` only): `"off"` (default), `"mean"`
/// (the map's mean luminance), `"auto"` (the mean, except on a near-uniform map: the
/// renderer's default, `nenv_core::compensation::NEAR_UNIFORM_SHARE`) or a level `c >= 0`: the
/// sampler then samples the map
/// `max(Y - c, 0)` (MIS compensation, for light samples combined with BSDF samples), or the full
/// distribution where that map is zero everywhere (as the renderer does); `compensation_level`
/// is `c` and `compensated` says whether the compensated distribution is the one used.
///
/// Every method takes batches (NumPy arrays, float32 where it can read them in place), releases
/// the interpreter's lock while it works and spreads the batch over `nenv.set_threads`' threads.
/// The numbers are those of `nenv sample` / `nenv pdf` for the same points, bit for bit.
#[pyclass(frozen, name = "Sampler", module = "nenv")]
pub struct PySampler {
    kind: SamplerKind,
    spec: String,
    sampler: Arc<dyn EnvSampler>,
    /// The map the distribution is built from (compensated or full), for `tables()`.
    dist_map: Option<Arc<EnvMap>>,
    level: Option<f64>,
    compensated: bool,
}

impl PySampler {
    fn neural(&self) -> bool {
        self.kind == SamplerKind::Neural
    }
}

#[pymethods]
impl PySampler {
    #[new]
    #[pyo3(signature = (map, kind = "pc", *, compensation = None, model = None, engine = "auto"))]
    fn new(
        py: Python<'_>,
        map: Option<PyRef<'_, PyEnvMap>>,
        kind: &str,
        compensation: Option<&Bound<'_, PyAny>>,
        model: Option<PathBuf>,
        engine: &str,
    ) -> PyResult<Self> {
        let (kind_, options) = sampler_spec(kind).map_err(|e| errors::core(py, e))?;
        let engine = engine_arg(engine).map_err(|e| errors::core(py, e))?;
        let comp = compensation_arg(py, compensation)?;
        comp.check(kind_)
            .map_err(|cause| errors::argument(py, format!("compensation: {cause}")))?;
        let inputs = inputs_of(map.as_deref(), model.as_ref(), engine);
        type Built = (Box<dyn EnvSampler>, Option<Arc<EnvMap>>, Option<f64>, bool);
        let built: Result<Built, NenvError> = py.detach(|| {
            let sampler = build_sampler_with(kind_, &inputs, &options)?;
            let tabular = SamplerKind::TABULAR.contains(&kind_);
            if !comp.applies(kind_) {
                let dist = if tabular {
                    Some(inputs.map("tables")?)
                } else {
                    None
                };
                return Ok((sampler, dist, None, false));
            }
            let full = inputs.map("compensation")?;
            let Some(c) = comp.level(&full, kind_) else {
                return Ok((sampler, tabular.then_some(full), None, false));
            };
            Ok(match compensated_map(&full, c) {
                Some(m) => {
                    let m = Arc::new(m);
                    let s = build_sampler_with(kind_, &Loaded::map(m.clone()), &options)?;
                    (s, Some(m), Some(c), true)
                }
                None => (sampler, Some(full), Some(c), false),
            })
        });
        let (sampler, dist_map, level, compensated) = built.map_err(|e| errors::core(py, e))?;
        after_build(py, &inputs, model.as_ref(), "samplers")?;
        if sampler.is_fallback() {
            let name = map
                .as_ref()
                .and_then(|m| m.path.as_ref())
                .map_or("the map".to_string(), |p| p.display().to_string());
            errors::warn(
                py,
                &format!("{name}: the map has no energy; sampling the sphere uniformly"),
            )?;
        }
        Ok(PySampler {
            kind: kind_,
            spec: kind.trim().to_string(),
            sampler: Arc::from(sampler),
            dist_map,
            level,
            compensated,
        })
    }

    /// The method's name (`pc`, `alias`, `sh`, ...).
    #[getter]
    fn name(&self) -> String {
        self.sampler.name().to_string()
    }

    /// The kind as given (`sh:4`).
    #[getter]
    fn kind(&self) -> String {
        self.spec.clone()
    }

    /// The level `c` of MIS compensation (None when off).
    #[getter]
    fn compensation_level(&self) -> Option<f64> {
        self.level
    }

    /// Whether the compensated distribution is the one sampled (False when compensation is off,
    /// or where `max(Y - c, 0)` is zero everywhere and the full distribution is used).
    #[getter]
    fn compensated(&self) -> bool {
        self.compensated
    }

    /// Whether `invert` is available (`pc`, `hier`, `neural`, `uniform`).
    #[getter]
    fn is_invertible(&self) -> bool {
        self.sampler.is_invertible()
    }

    /// Whether the map has no energy and the sphere is sampled uniformly instead.
    #[getter]
    fn is_fallback(&self) -> bool {
        self.sampler.is_fallback()
    }

    /// Bytes of the method's tables or parameters, where it knows them.
    #[getter]
    fn memory_bytes(&self) -> Option<usize> {
        self.sampler.memory_bytes()
    }

    /// Warps points `u` (float32 `[N, 2]` in `[0, 1]^2`; outside it clamped, NaN as 0) to
    /// directions: returns `(dirs, pdf)`, float32 `[N, 3]` (unit, +Y up) and `[N]` (per unit
    /// solid angle, exactly `pdf(dirs)`). `out=(dirs, pdf)`: arrays to write into instead
    /// (C-contiguous, writeable float32 of those shapes), returned; a caller that keeps them
    /// allocates nothing per batch.
    #[pyo3(signature = (u, *, out = None))]
    fn sample<'py>(
        &self,
        py: Python<'py>,
        u: &Bound<'py, PyAny>,
        out: Option<(Bound<'py, PyAny>, Bound<'py, PyAny>)>,
    ) -> PyResult<Sampled<'py>> {
        let u = rows_f32(u, 2, "u")?;
        let n = u.shape_n();
        let (dirs, pdf) = match out {
            Some((d, p)) => (out_rows(&d, n, 3, "out[0]")?, out_vec(&p, n, "out[1]")?),
            None => (new_rows(py, n, 3), new_vec(py, n)),
        };
        {
            let mut d = dirs.try_readwrite()?;
            let mut p = pdf.try_readwrite()?;
            let (us, ds, ps) = (as_vec2(u.as_slice()?), d.as_slice_mut()?, p.as_slice_mut()?);
            let ds = as_vec3_mut(ds);
            let s = &*self.sampler;
            let size = threads::chunk(n, self.neural());
            py.detach(|| {
                if threads::parallel(n, size) {
                    threads::run(|| {
                        us.par_chunks(size)
                            .zip(ds.par_chunks_mut(size))
                            .zip(ps.par_chunks_mut(size))
                            .try_for_each(|((u, d), p)| s.sample_into(u, d, p))
                    })
                } else {
                    us.chunks(size)
                        .zip(ds.chunks_mut(size))
                        .zip(ps.chunks_mut(size))
                        .try_for_each(|((u, d), p)| s.sample_into(u, d, p))
                }
            })
            .map_err(|e| errors::core(py, e))?;
        }
        Ok((dirs, pdf))
    }

    /// The solid-angle density of directions `dirs` (float32 `[N, 3]`, any length; zero or
    /// non-finite rows have density 0): float32 `[N]`. `out=`: a C-contiguous, writeable float32
    /// `[N]` array to write into instead (returned).
    #[pyo3(signature = (dirs, *, out = None))]
    fn pdf<'py>(
        &self,
        py: Python<'py>,
        dirs: &Bound<'py, PyAny>,
        out: Option<Bound<'py, PyAny>>,
    ) -> PyResult<Bound<'py, PyArray1<f32>>> {
        let dirs = rows_f32(dirs, 3, "dirs")?;
        let n = dirs.shape_n();
        let pdf = match out {
            Some(p) => out_vec(&p, n, "out")?,
            None => new_vec(py, n),
        };
        {
            let mut p = pdf.try_readwrite()?;
            let (ds, ps) = (as_vec3(dirs.as_slice()?), p.as_slice_mut()?);
            let s = &*self.sampler;
            let size = threads::chunk(n, self.neural());
            py.detach(|| {
                if threads::parallel(n, size) {
                    threads::run(|| {
                        ds.par_chunks(size)
                            .zip(ps.par_chunks_mut(size))
                            .try_for_each(|(d, p)| s.pdf_into(d, p))
                    })
                } else {
                    ds.chunks(size)
                        .zip(ps.chunks_mut(size))
                        .try_for_each(|(d, p)| s.pdf_into(d, p))
                }
            })
            .map_err(|e| errors::core(py, e))?;
        }
        Ok(pdf)
    }

    /// The points of the unit square that `sample` maps to `dirs` (float32 `[N, 3]`): float32
    /// `[N, 2]`, with a row of NaN where there is none (a direction of density 0: a zero-weight
    /// pixel, a zero or non-finite direction). Only for the methods that invert (`pc`, `hier`,
    /// `neural`, `uniform`); the others raise `nenv.UnsupportedError` (a `NotImplementedError`).
    fn invert<'py>(
        &self,
        py: Python<'py>,
        dirs: &Bound<'py, PyAny>,
    ) -> PyResult<Bound<'py, PyArray2<f32>>> {
        if !self.sampler.is_invertible() {
            return Err(errors::core(
                py,
                NenvError::Unsupported {
                    method: self.sampler.name().to_string(),
                    operation: "invert",
                },
            ));
        }
        let dirs = rows_f32(dirs, 3, "dirs")?;
        let n = dirs.shape_n();
        let out = new_rows(py, n, 2);
        {
            let mut o = out.try_readwrite()?;
            let (ds, os) = (as_vec3(dirs.as_slice()?), o.as_slice_mut()?);
            let s = &*self.sampler;
            let size = threads::chunk(n, self.neural());
            let one = |d: &[glam::Vec3], o: &mut [f32]| -> Result<(), NenvError> {
                let mut uv: Vec<Option<Vec2>> = vec![None; d.len()];
                s.invert_into(d, &mut uv)?;
                for (row, p) in o.chunks_exact_mut(2).zip(uv) {
                    let p = p.unwrap_or(Vec2::NAN);
                    row.copy_from_slice(&[p.x, p.y]);
                }
                Ok(())
            };
            py.detach(|| {
                if threads::parallel(n, size) {
                    threads::run(|| {
                        ds.par_chunks(size)
                            .zip(os.par_chunks_mut(2 * size))
                            .try_for_each(|(d, o)| one(d, o))
                    })
                } else {
                    ds.chunks(size)
                        .zip(os.chunks_mut(2 * size))
                        .try_for_each(|(d, o)| one(d, o))
                }
            })
            .map_err(|e| errors::core(py, e))?;
        }
        Ok(out)
    }

    /// The tables of the exact samplers `pc` and `alias`, for renderers that port the sampler to
    /// their own kernels (the Mitsuba 3 plugin uploads them). A dict:
    ///
    /// - `kind` (str), `width`, `height` (int), `fallback` (bool: the map has no energy, the
    ///   sampler is uniform on the sphere and the arrays below are absent), `sin_theta_min`;
    /// - `density`: float32 `[H, W]`, per pixel `pdf_uv / (2 pi^2)`, so that the solid-angle
    ///   density of a direction with `(u, v)` (`u = phi / 2pi`, `v = theta / pi`) is
    ///   `density[row, col] / max(sin(theta), sin_theta_min)` with `row = trunc(v H)`,
    ///   `col = trunc(u W)`, each clamped into the map;
    /// - `pc`: `marginal_cdf` float64 `[H + 1]` (over rows, 0 to 1) and `conditional_cdf`
    ///   float64 `[H, W + 1]` (each row's CDF over its columns, 0 to 1; uniform for a row of zero
    ///   weight). A point `(ux, uy)` picks the row `r` with `cdf[r] <= uy < cdf[r + 1]`, then
    ///   the column likewise from `ux` in row `r`'s CDF; the remainders, rescaled to `[0, 1]`,
    ///   place the point inside the pixel;
    /// - `alias`: `row_q` float32 `[H]`, `row_alias` uint32 `[H]` (the table over rows), `col_q`
    ///   float32 `[H, W]`, `col_alias` uint32 `[H, W]` (one table over the columns of each row).
    ///   A table of `n` slots is sampled at `x` in `[0, 1]`: `y = x n`, slot `i = trunc(y)`
    ///   (clamped to `n - 1`), `f = y - i`; the cell is `i` when `f < q[i]` or `q[i] >= 1`, with
    ///   offset `f / q[i]`, else `alias[i]` with offset `(f - q[i]) / (1 - q[i])`. Rows are
    ///   sampled with `uy`, then the columns of the chosen row with `ux`; the offsets place the
    ///   point inside the pixel. Cells of zero weight have `q = 0` and are never chosen.
    ///
    /// With compensation these are the tables of the compensated map. `hier` and the other
    /// methods raise `NotImplementedError`.
    fn tables<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let wrong = || {
            PyNotImplementedError::new_err(format!(
                "tables() is for the samplers with tables (pc, alias), not `{}`",
                self.spec
            ))
        };
        let kind = match self.kind {
            SamplerKind::Pc | SamplerKind::Alias => self.kind,
            _ => return Err(wrong()),
        };
        let map = self.dist_map.clone().ok_or_else(wrong)?;
        let (w, h) = (map.width(), map.height());
        let d = PyDict::new(py);
        d.set_item("kind", kind.name())?;
        d.set_item("width", w)?;
        d.set_item("height", h)?;
        d.set_item("sin_theta_min", SIN_THETA_MIN as f64)?;
        let density_array = |density: &[f32]| -> PyResult<Bound<'py, PyArray2<f32>>> {
            PyArray1::from_slice(py, density).reshape([h, w])
        };
        match kind {
            SamplerKind::Pc => {
                let t = py.detach(|| PiecewiseConstant2D::new(&map));
                d.set_item("fallback", t.is_fallback())?;
                if let (Some(density), Some(warp)) = (t.density(), t.warp()) {
                    d.set_item("density", density_array(density)?)?;
                    d.set_item(
                        "marginal_cdf",
                        PyArray1::from_slice(py, warp.marginal().cdf()),
                    )?;
                    let mut cond = Vec::with_capacity(h * (w + 1));
                    for r in 0..h {
                        cond.extend_from_slice(warp.row_cdf(r));
                    }
                    d.set_item(
                        "conditional_cdf",
                        PyArray1::from_vec(py, cond).reshape([h, w + 1])?,
                    )?;
                }
            }
            _ => {
                let t = py.detach(|| Alias2D::new(&map));
                d.set_item("fallback", t.is_fallback())?;
                if let (Some(density), Some(warp)) = (t.density(), t.warp()) {
                    d.set_item("density", density_array(density)?)?;
                    let q = |s: &[nenv_core::tabular::AliasSlot]| -> Vec<f32> {
                        s.iter().map(|s| s.q).collect()
                    };
                    let a = |s: &[nenv_core::tabular::AliasSlot]| -> Vec<u32> {
                        s.iter().map(|s| s.alias).collect()
                    };
                    d.set_item("row_q", PyArray1::from_vec(py, q(warp.rows())))?;
                    d.set_item("row_alias", PyArray1::from_vec(py, a(warp.rows())))?;
                    d.set_item(
                        "col_q",
                        PyArray1::from_vec(py, q(warp.cols())).reshape([h, w])?,
                    )?;
                    d.set_item(
                        "col_alias",
                        PyArray1::from_vec(py, a(warp.cols())).reshape([h, w])?,
                    )?;
                }
            }
        }
        Ok(d)
    }

    fn __repr__(&self) -> String {
        match self.level {
            Some(c) => format!("Sampler({:?}, compensation_level={c})", self.spec),
            None => format!("Sampler({:?})", self.spec),
        }
    }
}

/// The radiance of a map along directions: `Radiance(map, kind, model=, engine=)`.
///
/// `kind`: `bilinear` (default) or `nearest` (a lookup in the image), `sh:N` / `sg:N` (the map's
/// spherical-harmonics / spherical-Gaussian approximation), `neural` (the radiance network of
/// `model=DIR`; `map` may be None), `constant` (1 everywhere).
#[pyclass(frozen, name = "Radiance", module = "nenv")]
pub struct PyRadiance {
    kind: RadianceKind,
    spec: String,
    radiance: Arc<dyn EnvRadiance>,
}

#[pymethods]
impl PyRadiance {
    #[new]
    #[pyo3(signature = (map, kind = "bilinear", *, model = None, engine = "auto"))]
    fn new(
        py: Python<'_>,
        map: Option<PyRef<'_, PyEnvMap>>,
        kind: &str,
        model: Option<PathBuf>,
        engine: &str,
    ) -> PyResult<Self> {
        let (kind_, options) = radiance_spec(kind).map_err(|e| errors::core(py, e))?;
        let engine = engine_arg(engine).map_err(|e| errors::core(py, e))?;
        let inputs = inputs_of(map.as_deref(), model.as_ref(), engine);
        let radiance = py
            .detach(|| build_radiance(kind_, &inputs, &options))
            .map_err(|e| errors::core(py, e))?;
        after_build(py, &inputs, model.as_ref(), "radiance sources")?;
        Ok(PyRadiance {
            kind: kind_,
            spec: kind.trim().to_string(),
            radiance: Arc::from(radiance),
        })
    }

    /// The kind as given (`bilinear`, `sh:4`).
    #[getter]
    fn kind(&self) -> String {
        self.spec.clone()
    }

    /// Bytes of the image or parameters, where known.
    #[getter]
    fn memory_bytes(&self) -> Option<usize> {
        self.radiance.memory_bytes()
    }

    /// Linear RGB radiance arriving from each direction of `dirs` (float32 `[N, 3]`, pointing
    /// towards the environment): float32 `[N, 3]`.
    fn eval<'py>(
        &self,
        py: Python<'py>,
        dirs: &Bound<'py, PyAny>,
    ) -> PyResult<Bound<'py, PyArray2<f32>>> {
        let dirs = rows_f32(dirs, 3, "dirs")?;
        let n = dirs.shape_n();
        let out = new_rows(py, n, 3);
        {
            let mut o = out.try_readwrite()?;
            let (ds, os) = (as_vec3(dirs.as_slice()?), as_vec3_mut(o.as_slice_mut()?));
            let r = &*self.radiance;
            let size = threads::chunk(n, self.kind == RadianceKind::Neural);
            py.detach(|| {
                if threads::parallel(n, size) {
                    threads::run(|| {
                        ds.par_chunks(size)
                            .zip(os.par_chunks_mut(size))
                            .try_for_each(|(d, o)| r.eval_into(d, o))
                    })
                } else {
                    ds.chunks(size)
                        .zip(os.chunks_mut(size))
                        .try_for_each(|(d, o)| r.eval_into(d, o))
                }
            })
            .map_err(|e| errors::core(py, e))?;
        }
        Ok(out)
    }

    fn __repr__(&self) -> String {
        format!("Radiance({:?})", self.spec)
    }
}

/// Rows of a borrowed `[N, k]` array.
trait ShapeN {
    fn shape_n(&self) -> usize;
}

impl ShapeN for numpy::PyReadonlyArray2<'_, f32> {
    fn shape_n(&self) -> usize {
        numpy::PyUntypedArrayMethods::shape(&**self)[0]
    }
}
