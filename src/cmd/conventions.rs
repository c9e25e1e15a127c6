//! `nenv conventions`: the frame and density conventions, for a quick check against other tools.

use anyhow::Result;

pub fn run() -> Result<()> {
    crate::say!("world: right-handed, +Y up");
    crate::say!("u = phi / (2 pi), v = theta / pi (theta from +Y), row 0 at the top");
    crate::say!("d(u, v) = (sin(phi) sin(theta), cos(theta), -cos(phi) sin(theta))");
    crate::say!("pdf_omega = pdf_uv / (2 pi^2 sin(theta))");
    Ok(())
}
