//! The radiance (`train_py/nenv_train/siren.py`) evaluated natively on a batch: the SIREN's sine
//! layers as one matrix product each over the batch, the decoding of the training space, then the
//! stored bright texels added where a point falls in one.
//!
//! Input encodings: `(cos 2 pi u, sin 2 pi u, 2v - 1)` (a first layer of 3 inputs, continuous
//! across the seam), or `2uv - 1` (2 inputs, models exported before that).

use super::kernels::{sin_scaled, Dense};
use super::onnx::OnnxGraph;
use super::Unsupported;
use crate::Result;

#[derive(Clone, Copy, Debug, PartialEq)]
enum Space {
    /// The network predicts `log(1 + rgb)`: decoded with `exp(min(y, 80)) - 1`.
    Log,
    Linear,
}

/// The brightest texels of the map, stored apart: the radiance above the SIREN's clamp.
#[derive(Clone, Debug, Default)]
struct Texels {
    /// `(W, H)` of the texel grid (the map's own resolution, model frame).
    grid: (u32, u32),
    /// Row-major texel indices, sorted and distinct.
    index: Vec<u64>,
    rgb: Vec<[f32; 3]>,
}

impl Texels {
    fn from_config(cfg: &serde_json::Value) -> std::result::Result<Texels, Unsupported> {
        let Some(t) = cfg.get("texels").filter(|t| !t.is_null()) else {
            return Ok(Texels::default());
        };
        let bad = |why: &str| Unsupported(format!("radiance.texels: {why}"));
        let grid = t
            .get("grid")
            .and_then(|g| g.as_array())
            .filter(|g| g.len() == 2)
            .and_then(|g| Some((g[0].as_u64()?, g[1].as_u64()?)))
            .filter(|&(w, h)| w > 0 && h > 0 && w <= u32::MAX as u64 && h <= u32::MAX as u64)
            .ok_or_else(|| bad("`grid` is not [W, H]"))?;
        let index: Vec<u64> = t
            .get("index")
            .and_then(|i| i.as_array())
            .ok_or_else(|| bad("no `index` list"))?
            .iter()
            .map(|v| v.as_u64())
            .collect::<Option<_>>()
            .ok_or_else(|| bad("`index` holds a value that is no texel index"))?;
        let rgb: Vec<[f32; 3]> = t
            .get("rgb")
            .and_then(|i| i.as_array())
            .ok_or_else(|| bad("no `rgb` list"))?
            .iter()
            .map(|v| {
                let a = v.as_array().filter(|a| a.len() == 3)?;
                Some([
                    a[0].as_f64()? as f32,
                    a[1].as_f64()? as f32,
                    a[2].as_f64()? as f32,
                ])
            })
            .collect::<Option<_>>()
            .ok_or_else(|| bad("`rgb` holds a value that is no [r, g, b]"))?;
        if rgb.len() != index.len() {
            return Err(bad("`index` and `rgb` differ in length"));
        }
        if index.windows(2).any(|w| w[0] >= w[1]) {
            return Err(bad("`index` is not sorted and distinct"));
        }
        Ok(Texels {
            grid: (grid.0 as u32, grid.1 as u32),
            index,
            rgb,
        })
    }

    /// The stored radiance of the texel that holds `(u, v)` (clamped), if one is stored.
    fn at(&self, u: f32, v: f32) -> Option<[f32; 3]> {
        if self.index.is_empty() || !(u.is_finite() && v.is_finite()) {
            return None;
        }
        let (w, h) = self.grid;
        let col = ((u.clamp(0.0, 1.0) * w as f32).floor() as u64).min(w as u64 - 1);
        let row = ((v.clamp(0.0, 1.0) * h as f32).floor() as u64).min(h as u64 - 1);
        let i = self.index.binary_search(&(row * w as u64 + col)).ok()?;
        Some(self.rgb[i])
    }
}

/// A trained SIREN read from `radiance.onnx`'s weights, with its stored bright texels.
#[derive(Clone, Debug)]
pub(crate) struct NativeSiren {
    body: Vec<Dense>,
    head: Dense,
    omega: f32,
    space: Space,
    hidden: usize,
    /// The first layer reads `(cos 2 pi u, sin 2 pi u, 2v - 1)` (else `2uv - 1`).
    periodic_input: bool,
    texels: Texels,
}

pub(crate) struct Scratch {
    x: Vec<f32>,
    a: Vec<f32>,
    b: Vec<f32>,
}

impl NativeSiren {
    /// Reads the SIREN of the manifest's `radiance` config from `g`; see
    /// [`super::flow::NativeFlow::from_graph`] for the two kinds of failure.
    pub fn from_graph(
        g: &OnnxGraph,
        cfg: &serde_json::Value,
    ) -> std::result::Result<Result<NativeSiren>, Unsupported> {
        let get = |k: &str| cfg.get(k).and_then(|v| v.as_u64()).map(|v| v as usize);
        let (Some(hidden), Some(layers)) = (get("hidden"), get("layers")) else {
            return Err(Unsupported(
                "the manifest's radiance has no integer `hidden` and `layers`".into(),
            ));
        };
        let omega = cfg
            .get("omega_0")
            .and_then(|v| v.as_f64())
            .ok_or_else(|| Unsupported("the manifest's radiance has no `omega_0`".into()))?
            as f32;
        let space = match cfg.get("space").and_then(|v| v.as_str()).unwrap_or("log") {
            "log" => Space::Log,
            "linear" => Space::Linear,
            other => {
                return Err(Unsupported(format!(
                    "radiance space `{other}` is not implemented natively"
                )))
            }
        };
        if hidden == 0 || layers == 0 {
            return Err(Unsupported(format!("SIREN of {layers} x {hidden}")));
        }
        for key in ["lobes", "residual"] {
            if cfg.get(key).is_some_and(|v| !v.is_null()) {
                return Err(Unsupported(format!(
                    "radiance `{key}` is not implemented natively"
                )));
            }
        }
        let texels = Texels::from_config(cfg)?;
        // The input encoding, from the first layer's width.
        let root = match g.prefix_of("siren.body.0.lin.weight") {
            Ok(r) => r,
            Err(e) => return Ok(Err(e)),
        };
        let periodic_input = match g.weight_dims(&format!("{root}siren.body.0.lin.weight")) {
            Some([_, 3]) => true,
            Some([_, 2]) => false,
            Some(d) => {
                return Err(Unsupported(format!(
                    "a SIREN whose first layer takes {} inputs",
                    d.get(1).copied().unwrap_or(0)
                )))
            }
            None => false, // reported as a missing weight below
        };
        let build = || -> Result<NativeSiren> {
            // The config's sizes against the graph before anything is allocated from them.
            let have = g.float_count();
            for (key, v) in [("hidden", hidden), ("layers", layers)] {
                if v > have {
                    return Err(crate::NenvError::format(
                        &g.path,
                        format!(
                            "the manifest's radiance.{key} is {v}, more than the {have} weights \
                             the graph holds"
                        ),
                    ));
                }
            }
            let mut body = Vec::new();
            for i in 0..layers {
                let n_in = match i {
                    0 if periodic_input => 3,
                    0 => 2,
                    _ => hidden,
                };
                let p = format!("{root}siren.body.{i}.lin");
                let w = g.weight(&format!("{p}.weight"), &[hidden, n_in])?;
                let b = g.weight(&format!("{p}.bias"), &[hidden])?;
                body.push(Dense::new(n_in, hidden, &w.data, b.data.clone()));
            }
            let w = g.weight(&format!("{root}siren.head.weight"), &[3, hidden])?;
            let b = g.weight(&format!("{root}siren.head.bias"), &[3])?;
            Ok(NativeSiren {
                body,
                head: Dense::new(hidden, 3, &w.data, b.data.clone()),
                omega,
                space,
                hidden,
                periodic_input,
                texels: texels.clone(),
            })
        };
        Ok(build())
    }

    pub fn scratch(&self, n: usize) -> Scratch {
        Scratch {
            x: vec![0.0; n * 3],
            a: vec![0.0; n * self.hidden],
            b: vec![0.0; n * self.hidden],
        }
    }

    /// `rgb` (`[n, 3]`) at the model-frame points `uv` (`[n, 2]`).
    pub fn eval(&self, uv: &[f32], rgb: &mut [f32], s: &mut Scratch) {
        let n = uv.len() / 2;
        // Feature-major input, uv clamped to [0, 1] (NaN stays NaN, as in the graph's `Clip`).
        let two_pi = (2.0 * std::f64::consts::PI) as f32;
        for (i, p) in uv.chunks_exact(2).enumerate() {
            let (u, v) = (p[0].clamp(0.0, 1.0), p[1].clamp(0.0, 1.0));
            if self.periodic_input {
                let a = (two_pi * u) as f64;
                s.x[i] = a.cos() as f32;
                s.x[n + i] = a.sin() as f32;
                s.x[2 * n + i] = 2.0 * v - 1.0;
            } else {
                s.x[i] = 2.0 * u - 1.0;
                s.x[n + i] = 2.0 * v - 1.0;
            }
        }
        let hn = n * self.hidden;
        self.body[0].forward(&s.x, &mut s.a, n);
        sin_scaled(&mut s.a[..hn], self.omega);
        for layer in &self.body[1..] {
            layer.forward(&s.a, &mut s.b, n);
            sin_scaled(&mut s.b[..hn], self.omega);
            std::mem::swap(&mut s.a, &mut s.b);
        }
        self.head.forward_to_rows(&s.a, rgb, n);
        for v in rgb[..3 * n].iter_mut() {
            let y = match self.space {
                Space::Log => (if *v > 80.0 { 80.0 } else { *v }).exp() - 1.0,
                Space::Linear => *v,
            };
            *v = if y < 0.0 { 0.0 } else { y };
        }
        if !self.texels.index.is_empty() {
            for (p, c) in uv.chunks_exact(2).zip(rgb.chunks_exact_mut(3)) {
                if let Some(t) = self.texels.at(p[0], p[1]) {
                    for k in 0..3 {
                        c[k] += t[k];
                    }
                }
            }
        }
    }
}
