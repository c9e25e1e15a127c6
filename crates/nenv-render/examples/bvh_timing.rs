//! Times the BVH on the rays of a path tracer: camera rays, diffuse bounce rays (closest hit) and
//! shadow rays (any hit), for several `obvhs` build settings and each traversal (the scalar node
//! test of `obvhs`'s quantized boxes, the AVX2 one, and the float boxes, where the CPU has AVX2),
//! interleaved, best of each.
//!
//! `cargo run --release -p nenv-render --example bvh_timing -- MESH.obj [REPEATS]`
//! (the mesh stands on a 40 x 40 floor, seen as in the Mitsuba parity scene; 16 camera rays a pixel,
//! so that each timing spans many scheduler ticks).

use glam::{Vec2, Vec3};
use nenv_render::accel::{offset_origin, Geometry, Traversal};
use nenv_render::material::{cosine_hemisphere, Frame};
use nenv_render::{Camera, Material, TriMesh};
use obvhs::BvhBuildParams;
use rand::{Rng, SeedableRng};
use std::time::Instant;

/// Seconds this thread has run on a CPU (Linux `/proc/thread-self/schedstat`): on a shared
/// machine, wall time also counts the time other processes had the core.
fn thread_cpu_s() -> f64 {
    let s = std::fs::read_to_string("/proc/thread-self/schedstat").unwrap_or_default();
    s.split_whitespace()
        .next()
        .and_then(|n| n.parse::<f64>().ok())
        .unwrap_or(0.0)
        * 1e-9
}

/// Passes over each set of rays per timing: the thread clock advances in scheduler ticks (about
/// 4 ms on some virtual machines), so one pass (about 0.1 s) would be quantized by several percent.
const PASSES: usize = 4;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let mesh = args.first().ok_or("usage: bvh_timing MESH.obj [REPEATS]")?;
    let repeats: usize = args.get(1).map_or(Ok(5), |r| r.parse())?;
    let m = Material::Diffuse {
        albedo: Vec3::splat(0.8),
    };
    let meshes = vec![
        TriMesh::load_obj(std::path::Path::new(mesh), m)?,
        TriMesh::quad([40.0, 40.0], m),
    ];
    let cam = Camera::new(
        Vec3::new(0.0, 2.2, 6.5),
        Vec3::new(0.0, 0.8, 0.0),
        Vec3::Y,
        40.0,
        256,
        256,
    );
    let mut rng = rand_pcg::Pcg32::seed_from_u64(1);
    let reference = Geometry::new(&meshes);
    let (mut camera, mut bounce, mut shadow) = (Vec::new(), Vec::new(), Vec::new());
    for k in 0..16 * 256 * 256 {
        let (x, y) = ((k % 256) as f32, ((k / 256) % 256) as f32);
        let d = cam.direction(x + rng.random::<f32>(), y + rng.random::<f32>());
        camera.push((cam.origin(), d));
        if let Some(h) = reference.intersect(cam.origin(), d, f32::INFINITY) {
            let f = Frame::new(h.geo_normal);
            let o = offset_origin(h.position, h.geo_normal);
            let u = Vec2::new(rng.random(), rng.random());
            bounce.push((o, f.to_world(cosine_hemisphere(u))));
            let u = Vec2::new(rng.random(), rng.random());
            shadow.push((o, f.to_world(cosine_hemisphere(u))));
        }
    }
    let variants = [
        ("medium", BvhBuildParams::medium_build()),
        ("slow", BvhBuildParams::slow_build()),
        ("very_slow", BvhBuildParams::very_slow_build()),
        ("fast", BvhBuildParams::fast_build()),
        (
            "very_slow, 1 per leaf",
            BvhBuildParams {
                max_prims_per_leaf: 1,
                ..BvhBuildParams::very_slow_build()
            },
        ),
        (
            "very_slow, 2 per leaf",
            BvhBuildParams {
                max_prims_per_leaf: 2,
                ..BvhBuildParams::very_slow_build()
            },
        ),
    ];
    let geos: Vec<(f64, Geometry)> = variants
        .iter()
        .map(|(_, p)| {
            let t = Instant::now();
            let g = Geometry::with_params(&meshes, *p);
            (t.elapsed().as_secs_f64(), g)
        })
        .collect();
    let traversals: Vec<Traversal> = [Traversal::Baseline, Traversal::Avx2, Traversal::Wide]
        .into_iter()
        .filter(|t| t.or_baseline() == *t)
        .collect();
    let rows: Vec<(usize, Traversal)> = (0..variants.len())
        .flat_map(|k| traversals.iter().map(move |&t| (k, t)))
        .collect();
    let mut best = vec![[f64::INFINITY; 3]; rows.len()];
    let mut checks = vec![0usize; rows.len()];
    for _ in 0..repeats {
        for (r, &(k, tr)) in rows.iter().enumerate() {
            let g = &geos[k].1;
            let mut hits = 0;
            for (i, rays) in [&camera, &bounce].into_iter().enumerate() {
                let t = thread_cpu_s();
                for _ in 0..PASSES {
                    for &(o, d) in rays.iter() {
                        hits += g.intersect_using(tr, o, d, f32::INFINITY).is_some() as usize;
                    }
                }
                best[r][i] = best[r][i].min((thread_cpu_s() - t) / PASSES as f64);
            }
            let t = thread_cpu_s();
            for _ in 0..PASSES {
                for &(o, d) in shadow.iter() {
                    hits += g.occluded_using(tr, o, d, f32::INFINITY) as usize;
                }
            }
            best[r][2] = best[r][2].min((thread_cpu_s() - t) / PASSES as f64);
            checks[r] = hits / PASSES;
        }
    }
    println!(
        "{} camera rays, {} bounce rays, {} shadow rays; M rays/s of thread CPU time, best of {repeats} timings of {PASSES} passes",
        camera.len(),
        bounce.len(),
        shadow.len()
    );
    println!("| build | node test | build s | camera | bounce | shadow | hits |");
    println!("|---|---|---:|---:|---:|---:|---:|");
    for (r, &(k, tr)) in rows.iter().enumerate() {
        let n = [camera.len(), bounce.len(), shadow.len()];
        let m: Vec<String> = (0..3)
            .map(|i| format!("{:.2}", n[i] as f64 / best[r][i] * 1e-6))
            .collect();
        println!(
            "| {} | {tr:?} | {:.3} | {} | {} | {} | {} |",
            variants[k].0, geos[k].0, m[0], m[1], m[2], checks[r]
        );
    }
    Ok(())
}
