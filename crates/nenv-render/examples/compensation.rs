//! MIS compensation study: relMSE at equal time against a converged reference, with and without
//! compensation (`environment.compensation = "mean"`), on a scene file.
//!
//! ```text
//! cargo run --release -p nenv-render --example compensation -- SCENE REF_SPP SPP SEEDS [WIDTH HEIGHT] [uniform | near_uniform]
//! ```
//!
//! `uniform` replaces the scene's map by a constant map of the same mean luminance (the case
//! where compensation leaves nothing and falls back to the full distribution); `near_uniform` by
//! that constant times `1 + 0.05 cos(2 pi u)` (compensation keeps only the brighter half of the
//! azimuths). Times are this
//! process's CPU seconds per render (the machine may be shared); "relMSE at equal time" scales each
//! relMSE by its render time over the uncompensated render's time (Monte Carlo error falls as
//! 1 / time), and the gain is the uncompensated figure over the compensated one.

use nenv_render::desc::CompensationDesc;
use nenv_render::env::mean_luminance;
use nenv_render::{render, Image, Scene, SceneDesc, SceneOverrides};
use std::path::{Path, PathBuf};

/// User + system CPU seconds of this process so far (Linux `/proc/self/stat`).
fn cpu_s() -> f64 {
    let stat = std::fs::read_to_string("/proc/self/stat").unwrap_or_default();
    let after = stat.rsplit_once(')').map_or("", |(_, r)| r);
    after
        .split_whitespace()
        .skip(11)
        .take(2)
        .filter_map(|x| x.parse::<f64>().ok())
        .sum::<f64>()
        / 100.0
}

/// The relMSE of compare.py in the Mitsuba harness: per pixel and channel
/// `(a - b)^2 / (b^2 + 1e-2)`, averaged.
fn relmse(a: &Image, b: &Image) -> f64 {
    let mut s = 0.0;
    for (p, q) in a.pixels.iter().zip(&b.pixels) {
        for c in 0..3 {
            let (x, y) = (p[c] as f64, q[c] as f64);
            s += (x - y).powi(2) / (y * y + 1e-2);
        }
    }
    s / (3 * a.pixels.len()) as f64
}

fn build(
    desc: &SceneDesc,
    path: &Path,
    comp: &str,
    spp: u32,
    seed: u64,
    size: Option<(u32, u32)>,
) -> Result<Scene, Box<dyn std::error::Error>> {
    let mut d = desc.clone();
    d.environment.compensation = CompensationDesc::Name(comp.into());
    let ov = SceneOverrides {
        spp: Some(spp),
        seed: Some(seed),
        width: size.map(|s| s.0),
        height: size.map(|s| s.1),
        ..Default::default()
    };
    Ok(Scene::from_desc(d, path, &ov)?)
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    if args.len() < 4 {
        return Err(
            "usage: compensation SCENE REF_SPP SPP SEEDS [WIDTH HEIGHT] [uniform | near_uniform]"
                .into(),
        );
    }
    let path = PathBuf::from(&args[0]);
    let (ref_spp, spp, seeds): (u32, u32, u64) =
        (args[1].parse()?, args[2].parse()?, args[3].parse()?);
    let size = match (args.get(4), args.get(5)) {
        (Some(w), Some(h)) if w.parse::<u32>().is_ok() => Some((w.parse()?, h.parse()?)),
        _ => None,
    };
    let uniform = args.iter().skip(4).any(|a| a == "uniform");
    let near = args.iter().skip(4).any(|a| a == "near_uniform");
    let mut desc = SceneDesc::read(&path)?;
    let tmp = tempfile_path("uniform_sky.exr");
    if uniform || near {
        let map_path = desc
            .environment
            .map
            .as_ref()
            .map(|m| path.parent().unwrap_or(Path::new("")).join(m))
            .ok_or("the scene names no map")?;
        let map = nenv_core::io::load_map(&map_path, &Default::default())?.map;
        let y = mean_luminance(&map) as f32;
        let w = map.width();
        let pixels: Vec<[f32; 3]> = (0..w * map.height())
            .map(|k| {
                let u = ((k % w) as f32 + 0.5) / w as f32;
                let f = if near {
                    1.0 + 0.05 * (std::f32::consts::TAU * u).cos()
                } else {
                    1.0
                };
                [y * f; 3]
            })
            .collect();
        nenv_core::io::write_exr(&tmp, map.width(), map.height(), &pixels)?;
        desc.environment.map = Some(tmp.clone());
    }
    let t = cpu_s();
    let reference = render(&build(&desc, &path, "off", ref_spp, 1_000_003, size)?)?.0;
    eprintln!("reference: {ref_spp} spp, {:.1} CPU s", cpu_s() - t);
    let mut rows = Vec::new();
    for comp in ["off", "mean"] {
        let (mut err, mut time) = (0.0, 0.0);
        let mut note = String::new();
        for seed in 0..seeds {
            let scene = build(&desc, &path, comp, spp, seed, size)?;
            if let Some((c, used)) = scene.environment.compensation() {
                note = format!(
                    "c = {c:.4}{}",
                    if used {
                        ""
                    } else {
                        ", nothing left: full distribution"
                    }
                );
            }
            let t = cpu_s();
            let img = render(&scene)?.0;
            time += cpu_s() - t;
            err += relmse(&img, &reference);
        }
        rows.push((comp, err / seeds as f64, time / seeds as f64, note));
    }
    if uniform || near {
        std::fs::remove_file(&tmp)?;
    }
    let t_off = rows[0].2;
    let at_equal = |r: &(&str, f64, f64, String)| r.1 * r.2 / t_off;
    println!(
        "{} ({}), {spp} spp x {seeds} seeds, reference {ref_spp} spp{}",
        path.display(),
        size.map_or("scene size".into(), |(w, h)| format!("{w}x{h}")),
        if uniform {
            ", uniform sky"
        } else if near {
            ", near-uniform sky"
        } else {
            ""
        }
    );
    println!("| compensation | CPU s / render | relMSE | relMSE at equal time | gain |");
    println!("|---|---:|---:|---:|---:|");
    for r in &rows {
        println!(
            "| {}{} | {:.2} | {:.5} | {:.5} | {:.2}x |",
            r.0,
            if r.3.is_empty() {
                String::new()
            } else {
                format!(" ({})", r.3)
            },
            r.2,
            r.1,
            at_equal(r),
            at_equal(&rows[0]) / at_equal(r)
        );
    }
    Ok(())
}

fn tempfile_path(name: &str) -> PathBuf {
    std::env::temp_dir().join(format!("nenv-{}-{name}", std::process::id()))
}
