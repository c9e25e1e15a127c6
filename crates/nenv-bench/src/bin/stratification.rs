//! Does the warp keep stratification? Relative RMS error of the Monte Carlo estimate of
//! `E(n) = integral of Y(w) max(0, n . w) dw` (the luminance irradiance of a surface with normal
//! `n`) with `N` samples from each tabular sampler, for independent uniform points and for jittered
//! (stratified `k x k`) points. All samplers have the same density, so with independent points
//! they must agree; with stratified points the warp decides. Prints a Markdown table.
//!
//! `cargo run --release -p nenv-bench --bin stratification`

#![deny(unsafe_op_in_unsafe_fn)]

use glam::{Vec2, Vec3};
use nenv_bench::{load_asset_map, BENCH_MAP};
use nenv_core::equirect::{dir_from_uv, luminance, pixel_centre_uv, pixel_solid_angle};
use nenv_core::lookup::{Filter, ImageRadiance};
use nenv_core::{EnvRadiance, EnvSampler};
use rand::{Rng, SeedableRng};

const TRIALS: usize = 400;

fn points(k: usize, stratified: bool, rng: &mut impl Rng) -> Vec<Vec2> {
    let n = k * k;
    (0..n)
        .map(|i| {
            let (a, b) = (rng.random::<f32>(), rng.random::<f32>());
            if stratified {
                let (x, y) = ((i % k) as f32, (i / k) as f32);
                Vec2::new(((x + a) / k as f32).min(1.0), ((y + b) / k as f32).min(1.0))
            } else {
                Vec2::new(a, b)
            }
        })
        .collect()
}

fn main() -> nenv_core::Result<()> {
    let map = load_asset_map(BENCH_MAP)?;
    let (w, h) = (map.width(), map.height());
    let normals = [
        ("up (+Y)", Vec3::Y),
        ("side (+X)", Vec3::X),
        ("down (-Y)", -Vec3::Y),
    ];
    // Reference by pixel quadrature (midpoint of the cosine; far below the Monte Carlo errors).
    let reference: Vec<f64> = normals
        .iter()
        .map(|(_, n)| {
            let mut e = 0.0;
            for r in 0..h {
                for c in 0..w {
                    let d = dir_from_uv(pixel_centre_uv(r, c, w, h));
                    let y = luminance(map.get(r, c)) as f64;
                    e += y * (n.dot(d).max(0.0) as f64) * pixel_solid_angle(r, w, h);
                }
            }
            e
        })
        .collect();
    let inputs = nenv_core::Loaded::map(map.clone());
    let samplers: Vec<Box<dyn EnvSampler>> = nenv_core::SamplerKind::TABULAR
        .iter()
        .map(|&k| nenv_core::build_sampler(k, &inputs).expect("tabular samplers build"))
        .collect();
    let radiance = ImageRadiance::new(map, Filter::Nearest);

    println!(
        "| normal | N | points | pc rel. RMSE | hier rel. RMSE | alias rel. RMSE | hier / pc | alias / pc |"
    );
    println!("|---|---:|---|---:|---:|---:|---:|---:|");
    for (ni, (label, n)) in normals.iter().enumerate() {
        for k in [8usize, 16, 32] {
            for stratified in [false, true] {
                let mut rmse = vec![0.0f64; samplers.len()];
                for (si, s) in samplers.iter().enumerate() {
                    // Same points for every sampler.
                    let mut rng = rand_pcg::Pcg64::seed_from_u64(1000 + k as u64);
                    let mut se = 0.0;
                    for _ in 0..TRIALS {
                        let u = points(k, stratified, &mut rng);
                        let out = s.sample(&u)?;
                        let l = radiance.eval(&out.dirs)?;
                        let est: f64 = out
                            .dirs
                            .iter()
                            .zip(&out.pdf)
                            .zip(&l)
                            .map(|((d, p), l)| {
                                let y = luminance([l.x, l.y, l.z]) as f64;
                                y * n.dot(*d).max(0.0) as f64 / *p as f64
                            })
                            .sum::<f64>()
                            / u.len() as f64;
                        se += (est - reference[ni]).powi(2);
                    }
                    rmse[si] = (se / TRIALS as f64).sqrt() / reference[ni];
                }
                println!(
                    "| {label} | {} | {} | {:.4} | {:.4} | {:.4} | {:.2} | {:.2} |",
                    k * k,
                    if stratified {
                        "jittered"
                    } else {
                        "independent"
                    },
                    rmse[0],
                    rmse[1],
                    rmse[2],
                    rmse[1] / rmse[0],
                    rmse[2] / rmse[0]
                );
            }
        }
    }
    println!("\n{TRIALS} trials per cell; reference by pixel quadrature.");
    Ok(())
}
