//! `nenv conventions`: the frame and density conventions, for a quick check against other tools.

use anyhow::Result;

pub fn run() -> Result<()> {
    println!("world: right-handed, +Y up");
    println!("u = phi / (2 pi), v = theta / pi (theta from +Y), row 0 at the top");
    println!("d(u, v) = (sin(phi) sin(theta), cos(theta), -cos(phi) sin(theta))");
    println!("pdf_omega = pdf_uv / (2 pi^2 sin(theta))");
    Ok(())
}
