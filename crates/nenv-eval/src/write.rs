//! Putting the report on disk: `report.json`, `report.md`, `index.html` and `plots/*.png`.

use crate::error::{EvalError, Result};
use crate::report::Report;
use crate::{html, markdown, plot};
use std::path::{Path, PathBuf};

impl Report {
    /// Reads a `report.json` that [`Report::write`] wrote (the pictures are not read back).
    pub fn read(path: &Path) -> Result<Report> {
        let text = nenv_core::io::read_input_text(path, "report", 1 << 30)?;
        serde_json::from_str(&text).map_err(|e| {
            EvalError::Core(nenv_core::NenvError::format(
                path,
                format!("not a report.json of this nenv: {e}"),
            ))
        })
    }

    /// Writes `report.json`, `report.md`, `index.html` and `plots/*.png` into `dir`. Returns the
    /// paths written.
    pub fn write(&self, dir: &Path, command: &str) -> Result<Vec<PathBuf>> {
        std::fs::create_dir_all(dir)
            .map_err(|e| EvalError::Core(nenv_core::NenvError::io(dir, e)))?;
        let plots = plot::plots(self)?;
        let mut written = Vec::new();
        let mut put = |name: &str, bytes: &[u8]| -> Result<()> {
            let p = dir.join(name);
            if let Some(parent) = p.parent() {
                std::fs::create_dir_all(parent)
                    .map_err(|e| EvalError::Core(nenv_core::NenvError::io(parent, e)))?;
            }
            nenv_core::io::write_bytes(&p, bytes)?;
            written.push(p);
            Ok(())
        };
        for (name, png) in &plots {
            put(&format!("plots/{name}"), png)?;
        }
        put("report.json", self.to_json().as_bytes())?;
        put("report.md", markdown::document(self, command).as_bytes())?;
        put("index.html", html::page(self, &plots, command).as_bytes())?;
        Ok(written)
    }
}
