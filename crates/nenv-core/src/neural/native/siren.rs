//! The SIREN (`train_py/nenv_train/siren.py`) evaluated natively on a batch: sine layers as one
//! matrix product each over the batch, then the decoding of the training space.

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

/// A trained SIREN read from `radiance.onnx`'s weights.
#[derive(Clone, Debug)]
pub(crate) struct NativeSiren {
    body: Vec<Dense>,
    head: Dense,
    omega: f32,
    space: Space,
    hidden: usize,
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
        for key in ["bright_texels", "lobes", "residual"] {
            if cfg.get(key).is_some_and(|v| !v.is_null()) {
                return Err(Unsupported(format!(
                    "radiance `{key}` is not implemented natively"
                )));
            }
        }
        let build = || -> Result<NativeSiren> {
            let mut body = Vec::with_capacity(layers);
            for i in 0..layers {
                let n_in = if i == 0 { 2 } else { hidden };
                let p = format!("siren.body.{i}.lin");
                let w = g.weight(&format!("{p}.weight"), &[hidden, n_in])?;
                let b = g.weight(&format!("{p}.bias"), &[hidden])?;
                body.push(Dense::new(n_in, hidden, &w.data, b.data.clone()));
            }
            let w = g.weight("siren.head.weight", &[3, hidden])?;
            let b = g.weight("siren.head.bias", &[3])?;
            Ok(NativeSiren {
                body,
                head: Dense::new(hidden, 3, &w.data, b.data.clone()),
                omega,
                space,
                hidden,
            })
        };
        Ok(build())
    }

    pub fn scratch(&self, n: usize) -> Scratch {
        Scratch {
            x: vec![0.0; n * 2],
            a: vec![0.0; n * self.hidden],
            b: vec![0.0; n * self.hidden],
        }
    }

    /// `rgb` (`[n, 3]`) at the model-frame points `uv` (`[n, 2]`).
    pub fn eval(&self, uv: &[f32], rgb: &mut [f32], s: &mut Scratch) {
        let n = uv.len() / 2;
        // Feature-major input: row 0 is every u, row 1 every v.
        for (i, p) in uv.chunks_exact(2).enumerate() {
            for (c, &u) in p.iter().enumerate() {
                // NaN stays NaN (the graph's `Clip`).
                s.x[c * n + i] = 2.0 * u.clamp(0.0, 1.0) - 1.0;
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
    }
}
