//! What `nenv eval` can be told ([`EvalConfig`]).

use crate::methods::{default_methods, MethodSpec};
use crate::render::RenderPlan;
use std::path::PathBuf;

/// Everything `nenv eval` can be told.
#[derive(Clone, Debug)]
pub struct EvalConfig {
    pub maps: Vec<PathBuf>,
    pub methods: Vec<MethodSpec>,
    /// Model folders given explicitly (used for every map; a warning names a map the model was
    /// not trained on).
    pub models: Vec<PathBuf>,
    /// Folder searched for models by the map's SHA-256 (`assets/models`).
    pub model_search: Option<PathBuf>,
    /// With a scene: how to render.
    pub render: Option<RenderPlan>,
    /// Wall time of each equal-time render; `None`: the time `pc` takes at the equal spp.
    pub budget_s: Option<f64>,
    /// Size of the reconstructions (the paper: 512x256).
    pub recon_size: (usize, usize),
    /// Mask the background in render metrics (the paper does).
    pub mask_background: bool,
    /// A method is "within tolerance" when its equal-spp relMSE is at most `1 + tolerance`
    /// times that of `pc`.
    pub tolerance: f64,
    /// Map widths of the scale study (on the first map); empty: none.
    pub scales: Vec<usize>,
    /// Time spent measuring each query of each method.
    pub speed_time_s: f64,
    pub progress: bool,
}

impl Default for EvalConfig {
    fn default() -> Self {
        EvalConfig {
            maps: Vec::new(),
            methods: default_methods(),
            models: Vec::new(),
            model_search: None,
            render: None,
            budget_s: None,
            recon_size: (512, 256),
            mask_background: true,
            tolerance: 0.25,
            scales: Vec::new(),
            speed_time_s: 0.3,
            progress: false,
        }
    }
}
