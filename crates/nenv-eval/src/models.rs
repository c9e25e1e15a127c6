//! The trained models of a map: given on the command line or found by the map's SHA-256, with
//! what the report needs from their manifests (file sizes, training times).

use crate::config::EvalConfig;
use crate::error::Result;
use std::path::{Path, PathBuf};

/// A model folder and what the report needs from it.
#[derive(Clone)]
pub struct ModelInfo {
    pub dir: PathBuf,
    pub name: String,
    pub flow_bytes: u64,
    pub radiance_bytes: u64,
    pub flow_train_s: f64,
    pub radiance_train_s: f64,
}

fn file_len(p: &Path) -> u64 {
    std::fs::metadata(p).map(|m| m.len()).unwrap_or(0)
}

fn model_info(dir: &Path) -> Result<(ModelInfo, String)> {
    let m = nenv_core::neural::Manifest::read(&dir.join("nenv.json"))?;
    let wall = |part: &str| {
        m.training
            .get(part)
            .and_then(|p| p.get("wall_s"))
            .and_then(|v| v.as_f64())
            .unwrap_or(0.0)
    };
    let info = ModelInfo {
        dir: dir.to_path_buf(),
        name: dir
            .file_name()
            .map(|s| s.to_string_lossy().into_owned())
            .unwrap_or_else(|| dir.display().to_string()),
        flow_bytes: file_len(&dir.join(&m.files.flow_sample))
            + file_len(&dir.join(&m.files.flow_pdf)),
        radiance_bytes: file_len(&dir.join(&m.files.radiance)),
        flow_train_s: wall("flow"),
        radiance_train_s: wall("radiance"),
    };
    Ok((info, m.source.sha256.to_ascii_lowercase()))
}

/// The models of a map: every explicit one (with a warning when it was trained on another
/// file), then those under the search folder whose source hash is the map's.
pub fn models_for(
    cfg: &EvalConfig,
    map: &str,
    sha: &str,
    warnings: &mut Vec<String>,
) -> Vec<ModelInfo> {
    let mut out = Vec::new();
    for dir in &cfg.models {
        match model_info(dir) {
            Ok((info, src)) => {
                if src != sha {
                    warnings.push(format!(
                        "{map}: the model {} was trained on another file (sha256 {src}); evaluated anyway",
                        dir.display()
                    ));
                }
                out.push(info);
            }
            Err(e) => warnings.push(format!("{}: {e}", dir.display())),
        }
    }
    if let Some(root) = &cfg.model_search {
        let mut dirs: Vec<PathBuf> = std::fs::read_dir(root)
            .map(|rd| rd.filter_map(|e| e.ok().map(|e| e.path())).collect())
            .unwrap_or_default();
        dirs.sort();
        for dir in dirs {
            if !dir.join("nenv.json").is_file() || out.iter().any(|m: &ModelInfo| m.dir == dir) {
                continue;
            }
            if let Ok((info, src)) = model_info(&dir) {
                if src == sha {
                    out.push(info);
                }
            }
        }
    }
    out
}
