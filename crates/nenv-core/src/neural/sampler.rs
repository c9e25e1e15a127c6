//! The two traits on a loaded model: [`NeuralSampler`] (the flow) and [`NeuralRadiance`] (the
//! SIREN), in world directions and solid-angle densities.

use super::model::NeuralModel;
use super::texels::BrightTable;
use super::warp::CoarseWarp;
use crate::equirect::{
    dir_from_uv, pdf_omega_from_uv, sin_theta, to_model_u, to_world_u, uv_from_dir,
};
use crate::sampler::{check_batch, EnvRadiance, EnvSampler};
use crate::Result;
use glam::{Vec2, Vec3};
use std::borrow::Cow;
use std::path::Path;
use std::sync::Arc;

/// How far `sample` keeps the model-frame `u` and `v` from the edges of the unit square: 2^-21.
///
/// A flow's density on the square need not match across its edges (`u = 0` and `u = 1` are the
/// same meridian, the model's seam; `v = 0` or `1` is a pole, where `u` is lost). A direction on
/// the seam or a pole would map back, in `pdf`, to either side, and get either density. Kept this
/// far inside, the direction maps back (within f32 rounding, about 1e-7) to the side it came from.
/// Samples move by at most 5e-7 in `u` or `v`, and those that moved report the density `pdf` gives
/// at their direction (a trained flow's log-density can change by 1e3 per unit of `u`, so the
/// flow's value at the edge would be off by up to 5e-4). `sin(theta)` stays above 1.4e-6, beyond
/// [`crate::equirect::SIN_THETA_MIN`].
pub const EDGE_MARGIN: f32 = 1.0 / (1u32 << 21) as f32;

fn vec2_as_f32(v: &[Vec2]) -> &[f32] {
    const _: () = assert!(std::mem::size_of::<Vec2>() == 8);
    // SAFETY: glam's Vec2 is `#[repr(C)] struct { x: f32, y: f32 }` with no padding (size 8,
    // checked above), so a slice of n of them is 2n contiguous, initialized f32 values.
    unsafe { std::slice::from_raw_parts(v.as_ptr().cast::<f32>(), v.len() * 2) }
}

/// `exp(log_pdf)` as a usable density: NaN gives 0, overflow gives the largest finite value.
#[inline]
fn density(log_pdf: f32) -> f32 {
    if log_pdf.is_nan() {
        0.0
    } else {
        log_pdf.exp().min(f32::MAX)
    }
}

/// The solid-angle density of the flow mixed with its table at direction `d` (model-frame point
/// `uv`), from the flow part's density `q` there (on the unit square): `(1 - a) q + a t`, per
/// solid angle.
#[inline]
fn mixture(table: &BrightTable, q: f64, uv: [f32; 2], d: Vec3) -> f32 {
    let a = table.mass();
    let p_uv = (1.0 - a) * q + a * table.density(uv[0], uv[1]);
    pdf_omega_from_uv(p_uv.min(f32::MAX as f64) as f32, sin_theta(d))
}

/// The flow part's density on the unit square at a model-frame point, from the flow graph's
/// log-density `log_pdf` at the point the graph saw and the warp's density `w` there (1 without
/// a warp): `f(T(uv)) d(uv)`.
#[inline]
fn flow_part(log_pdf: f32, w: f64) -> f64 {
    (density(log_pdf) as f64 * w).min(f32::MAX as f64)
}

/// The flow's points on the square of its graphs as model-frame points, with the warp's density
/// at each (`T^-1(x)`; the points themselves and 1 without a warp). Lazy: nothing is allocated.
fn unwarp<'a>(
    warp: Option<&'a CoarseWarp>,
    x: &'a [f32],
) -> impl Iterator<Item = ([f32; 2], f64)> + 'a {
    x.chunks_exact(2).map(move |m| match warp {
        Some(t) => {
            let (uv, d) = t.inverse(m[0] as f64, m[1] as f64);
            ([uv[0] as f32, uv[1] as f32], d)
        }
        None => ([m[0], m[1]], 1.0),
    })
}

/// Model-frame points as the points the flow's graphs see, with the warp's density at each
/// (`T(uv)`; `None` without a warp: the points themselves, density 1).
fn warp_points(warp: Option<&CoarseWarp>, uv: &[[f32; 2]]) -> Option<(Vec<[f32; 2]>, Vec<f64>)> {
    let t = warp?;
    Some(
        uv.iter()
            .map(|m| {
                let (x, d) = t.forward(m[0] as f64, m[1] as f64);
                ([x[0] as f32, x[1] as f32], d)
            })
            .unzip(),
    )
}

#[inline]
fn is_direction(d: Vec3) -> bool {
    d.is_finite() && d != Vec3::ZERO
}

/// The flow of a model as an [`EnvSampler`]: `sample` runs `flow_sample.onnx`, `pdf` runs
/// `flow_pdf.onnx`; directions are world directions and densities are per solid angle
/// (`pdf_omega = pdf_uv / (2 pi^2 sin(theta))`, via [`crate::equirect`]).
///
/// A model with a bright-texel table ([`super::BrightTable`]) samples the mixture of the flow and
/// the table, and `pdf` is the mixture's density. A model with a coarse warp
/// ([`super::CoarseWarp`]) runs its graphs on the warped square: the flow's part of the sampler
/// is `f(T(uv)) d(uv)`.
///
/// `invert` maps a direction to the point `z` that `sample` takes to it (the flow's density
/// direction, at the warped point with a warp; with a table, the point of the flow's share
/// `x in [a, 1]` of the square);
/// it is available where the model's `flow_pdf` gives `z`
/// ([`NeuralModel::has_inverse`]: always on the native engine). Points `u` outside `[0, 1]^2`
/// are clamped into it and NaN is taken as 0; directions that are zero or not finite have density
/// 0 and no preimage.
#[derive(Clone, Debug)]
pub struct NeuralSampler {
    model: Arc<NeuralModel>,
}

impl NeuralSampler {
    /// The sampler of a loaded model's flow.
    pub fn new(model: Arc<NeuralModel>) -> Self {
        NeuralSampler { model }
    }

    /// Loads the folder (see [`NeuralModel::load`]) and wraps its flow.
    pub fn load(dir: impl AsRef<Path>) -> Result<Self> {
        Ok(Self::new(Arc::new(NeuralModel::load(dir)?)))
    }

    /// The model.
    pub fn model(&self) -> &Arc<NeuralModel> {
        &self.model
    }

    /// Sets `pdf[i]` to the density `pdf` gives at `dirs[i]` for each `i` in `which`.
    fn fill_from_pdf(&self, which: &[usize], dirs: &[Vec3], pdf: &mut [f32]) -> Result<()> {
        if which.is_empty() {
            return Ok(());
        }
        let at: Vec<Vec3> = which.iter().map(|&i| dirs[i]).collect();
        let mut p = vec![0.0; at.len()];
        self.pdf_into(&at, &mut p)?;
        for (&i, p) in which.iter().zip(p) {
            pdf[i] = p;
        }
        Ok(())
    }
}

impl EnvSampler for NeuralSampler {
    fn name(&self) -> &str {
        "neural"
    }

    fn sample_into(&self, u: &[Vec2], dirs: &mut [Vec3], pdf: &mut [f32]) -> Result<()> {
        check_batch(self.name(), u.len(), &[dirs.len(), pdf.len()])?;
        let inside = |x: f32| (0.0..=1.0).contains(&x);
        let clamp = |x: f32| if x.is_nan() { 0.0 } else { x.clamp(0.0, 1.0) };
        let off = self.model.u_offset();
        let keep_inside = |x: f32, nan: f32| {
            if x.is_nan() {
                nan
            } else {
                x.clamp(EDGE_MARGIN, 1.0 - EDGE_MARGIN)
            }
        };
        let place = |m: [f32; 2]| -> (Vec3, bool) {
            let um = keep_inside(m[0], EDGE_MARGIN);
            let vm = keep_inside(m[1], 0.5);
            let moved = um != m[0] || vm != m[1];
            (dir_from_uv(Vec2::new(to_world_u(um, off), vm)), moved)
        };
        // Samples whose density is taken from `pdf` at their direction: those moved inside the
        // margin (rare: z on the square's edge, or a flow that maps onto the edge: a steep flow
        // may differ there from the density at the edge by more than rounding) and, with a
        // table, those the table chose (their flow density is needed at the point).
        let mut redo = Vec::new();
        let warp = self.model.warp();
        let Some(table) = self.model.bright_table() else {
            let z: Cow<[f32]> = if u.iter().all(|p| inside(p.x) && inside(p.y)) {
                // The caller's points are handed to the engine as they are, without a copy.
                Cow::Borrowed(vec2_as_f32(u))
            } else {
                Cow::Owned(u.iter().flat_map(|p| [clamp(p.x), clamp(p.y)]).collect())
            };
            let (x, lp) = self.model.flow_sample_flat(&z)?;
            for (i, ((m, w), &l)) in unwarp(warp, &x).zip(&lp).enumerate() {
                let (d, moved) = place(m);
                if moved {
                    redo.push(i);
                }
                dirs[i] = d;
                pdf[i] = pdf_omega_from_uv(flow_part(l, w) as f32, sin_theta(d));
            }
            return self.fill_from_pdf(&redo, dirs, pdf);
        };
        // The mixture (see `texels`): x < a picks the table, else the flow at ((x - a) / (1 - a), y).
        let a = table.mass();
        let mut z = Vec::with_capacity(2 * u.len());
        let mut to_flow = Vec::with_capacity(u.len());
        for (i, p) in u.iter().enumerate() {
            let (x, y) = (clamp(p.x) as f64, clamp(p.y));
            if x < a {
                let (d, _) = place(table.sample(x / a, y));
                dirs[i] = d;
                redo.push(i);
            } else {
                z.extend([((x - a) / (1.0 - a)).clamp(0.0, 1.0) as f32, y]);
                to_flow.push(i);
            }
        }
        if !to_flow.is_empty() {
            let (x, lp) = self.model.flow_sample_flat(&z)?;
            for ((&i, (m, w)), &l) in to_flow.iter().zip(unwarp(warp, &x)).zip(&lp) {
                let (d, moved) = place(m);
                dirs[i] = d;
                if moved {
                    redo.push(i);
                    continue;
                }
                let at = uv_from_dir(d);
                pdf[i] = mixture(table, flow_part(l, w), [to_model_u(at.x, off), at.y], d);
            }
        }
        self.fill_from_pdf(&redo, dirs, pdf)
    }

    fn invert_into(&self, dirs: &[Vec3], out: &mut [Option<Vec2>]) -> Result<()> {
        check_batch(self.name(), dirs.len(), &[out.len()])?;
        let uv = self.model.model_uv(dirs);
        let z = match warp_points(self.model.warp(), &uv) {
            Some((x, _)) => self.model.flow_inverse(&x)?,
            None => self.model.flow_inverse(&uv)?,
        };
        // With a table, the flow's part of the primary square is x in [a, 1] (see `sample_into`).
        let a = self.model.bright_table().map_or(0.0, |t| t.mass());
        for ((&d, z), o) in dirs.iter().zip(z).zip(out.iter_mut()) {
            *o = (is_direction(d) && z[0].is_finite() && z[1].is_finite()).then(|| {
                let x = if a > 0.0 {
                    (a + (1.0 - a) * z[0] as f64) as f32
                } else {
                    z[0]
                };
                Vec2::new(x, z[1])
            });
        }
        Ok(())
    }

    fn is_invertible(&self) -> bool {
        self.model.has_inverse()
    }

    fn pdf_into(&self, dirs: &[Vec3], pdf: &mut [f32]) -> Result<()> {
        check_batch(self.name(), dirs.len(), &[pdf.len()])?;
        let uv = self.model.model_uv(dirs);
        // The warp's density at each point (none without a warp: 1).
        let (lp, w) = match warp_points(self.model.warp(), &uv) {
            Some((x, w)) => (self.model.flow_pdf(&x)?, Some(w)),
            None => (self.model.flow_pdf(&uv)?, None),
        };
        let table = self.model.bright_table();
        for (i, (((&d, l), m), p)) in dirs.iter().zip(lp).zip(&uv).zip(pdf.iter_mut()).enumerate() {
            let q = flow_part(l, w.as_ref().map_or(1.0, |w| w[i]));
            *p = if !is_direction(d) {
                0.0
            } else if let Some(t) = table {
                mixture(t, q, *m, d)
            } else {
                pdf_omega_from_uv(q as f32, sin_theta(d))
            };
        }
        Ok(())
    }
}

/// The SIREN of a model as an [`EnvRadiance`] (runs `radiance.onnx`). Negative or NaN channels
/// become 0; zero or non-finite directions get black.
#[derive(Clone, Debug)]
pub struct NeuralRadiance {
    model: Arc<NeuralModel>,
}

impl NeuralRadiance {
    /// The radiance of a loaded model's SIREN.
    pub fn new(model: Arc<NeuralModel>) -> Self {
        NeuralRadiance { model }
    }

    /// Loads the model folder `dir` (checked against its golden vectors) for its radiance.
    pub fn load(dir: impl AsRef<Path>) -> Result<Self> {
        Ok(Self::new(Arc::new(NeuralModel::load(dir)?)))
    }

    /// The model.
    pub fn model(&self) -> &Arc<NeuralModel> {
        &self.model
    }
}

impl EnvRadiance for NeuralRadiance {
    fn eval_into(&self, dirs: &[Vec3], out: &mut [Vec3]) -> Result<()> {
        check_batch("neural radiance", dirs.len(), &[out.len()])?;
        let rgb = self.model.radiance(&self.model.model_uv(dirs))?;
        let clean = |x: f32| if x > 0.0 { x.min(f32::MAX) } else { 0.0 };
        for ((&d, c), o) in dirs.iter().zip(rgb).zip(out.iter_mut()) {
            *o = if is_direction(d) {
                Vec3::new(clean(c[0]), clean(c[1]), clean(c[2]))
            } else {
                Vec3::ZERO
            };
        }
        Ok(())
    }
}
