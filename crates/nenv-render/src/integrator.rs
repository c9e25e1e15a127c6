//! Unidirectional path tracing lit by the environment, as a wavefront per tile.
//!
//! At every surface interaction the path samples the environment (next-event estimation, with a
//! shadow ray) and the BSDF (which continues the path); an escaped BSDF ray sees the environment.
//! The two strategies are combined with the power heuristic, which needs the environment's density
//! both for its own samples and for escaped BSDF rays. [`Strategy::Light`] and [`Strategy::Bsdf`]
//! keep only one of the two (for tests and comparisons); they converge to the same image.
//!
//! All paths of a tile advance together, one bounce at a time, so that each bounce makes exactly
//! ONE `sample` call (the light samples of every path that hit a surface), ONE `pdf` call (every
//! escaped BSDF ray) and ONE radiance call (those escaped rays and the unoccluded light samples
//! together), as NEnv does on the GPU. When `pixels x spp` of a tile exceeds
//! [`crate::RenderSettings::max_wave`], the tile's samples run in several such waves.
//!
//! Depth: `max_depth` is the largest number of surface interactions on a path; both strategies
//! stop at the same lengths, so their combination stays unbiased. Russian roulette starts after
//! `rr_depth` interactions, with survival probability `min(max(throughput), 0.95)`.
//!
//! Every path has its own random stream, derived from `(seed, pixel, sample)`, and each tile sums
//! its samples in a fixed order: the image does not depend on the number of threads.

use crate::accel::{offset_origin, Hit};
use crate::env::EnvStats;
use crate::film::Image;
use crate::material::Frame;
use crate::scene::Scene;
use crate::settings::Strategy;
use crate::{RenderError, Result};
use glam::{Vec2, Vec3};
use indicatif::{ProgressBar, ProgressStyle};
use rand::Rng;
use rand_pcg::Pcg32;
use rayon::prelude::*;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::Instant;

/// What a render cost.
#[derive(Clone, Debug, Default)]
pub struct RenderStats {
    pub wall_s: f64,
    /// Camera samples (`width * height * spp`).
    pub samples: u64,
    pub samples_per_s: f64,
    /// Rays traced (camera, continuation and shadow rays).
    pub rays: u64,
    /// Time summed over threads: rendering tiles, and inside environment queries.
    pub thread_s: f64,
    pub env: EnvStats,
    /// `env.total_s() / thread_s`.
    pub env_share: f64,
    /// Contributions dropped because they were not finite (a sampler or model misbehaving).
    pub nonfinite: u64,
    pub threads: usize,
    pub tiles: usize,
}

#[derive(Clone, Copy, Debug)]
struct Tile {
    x0: u32,
    y0: u32,
    w: u32,
    h: u32,
}

/// Renders the scene with its settings.
pub fn render(scene: &Scene) -> Result<(Image, RenderStats)> {
    let s = &scene.settings;
    let (width, height) = (scene.camera.width(), scene.camera.height());
    s.check(width, height).map_err(RenderError::Other)?;
    let ts = s.tile_size;
    let mut tiles = Vec::new();
    for y0 in (0..height).step_by(ts as usize) {
        for x0 in (0..width).step_by(ts as usize) {
            tiles.push(Tile {
                x0,
                y0,
                w: ts.min(width - x0),
                h: ts.min(height - y0),
            });
        }
    }
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(s.threads)
        .build()
        .map_err(|e| RenderError::Other(format!("cannot start worker threads: {e}")))?;
    let bar = if s.progress {
        let b = ProgressBar::new(tiles.len() as u64);
        if let Ok(style) = ProgressStyle::with_template(
            "{spinner} [{elapsed_precise}] {bar:40} {pos}/{len} tiles (eta {eta})",
        ) {
            b.set_style(style);
        }
        b
    } else {
        ProgressBar::hidden()
    };
    let env_before = scene.environment.stats();
    let rays = AtomicU64::new(0);
    let nonfinite = AtomicU64::new(0);
    let thread_nanos = AtomicU64::new(0);
    let start = Instant::now();
    let results: Result<Vec<Vec<Vec3>>> = pool.install(|| {
        tiles
            .par_iter()
            .map(|tile| {
                let t0 = Instant::now();
                let mut counts = TileCounts::default();
                let out = render_tile(scene, *tile, &mut counts);
                rays.fetch_add(counts.rays, Ordering::Relaxed);
                nonfinite.fetch_add(counts.nonfinite, Ordering::Relaxed);
                thread_nanos.fetch_add(t0.elapsed().as_nanos() as u64, Ordering::Relaxed);
                bar.inc(1);
                out
            })
            .collect()
    });
    bar.finish_and_clear();
    let results = results?;
    let wall_s = start.elapsed().as_secs_f64();
    let mut image = Image::new(width, height);
    for (tile, px) in tiles.iter().zip(&results) {
        for j in 0..tile.h {
            for i in 0..tile.w {
                let v = px[(j * tile.w + i) as usize];
                image.set(tile.x0 + i, tile.y0 + j, v.into());
            }
        }
    }
    let env = env_diff(scene.environment.stats(), env_before);
    let thread_s = thread_nanos.load(Ordering::Relaxed) as f64 * 1e-9;
    let samples = width as u64 * height as u64 * s.spp as u64;
    let stats = RenderStats {
        wall_s,
        samples,
        samples_per_s: samples as f64 / wall_s.max(1e-9),
        rays: rays.load(Ordering::Relaxed),
        thread_s,
        env_share: if thread_s > 0.0 {
            env.total_s() / thread_s
        } else {
            0.0
        },
        env,
        nonfinite: nonfinite.load(Ordering::Relaxed),
        threads: pool.current_num_threads(),
        tiles: tiles.len(),
    };
    Ok((image, stats))
}

fn env_diff(a: EnvStats, b: EnvStats) -> EnvStats {
    EnvStats {
        sample_calls: a.sample_calls - b.sample_calls,
        sample_dirs: a.sample_dirs - b.sample_dirs,
        sample_s: a.sample_s - b.sample_s,
        pdf_calls: a.pdf_calls - b.pdf_calls,
        pdf_dirs: a.pdf_dirs - b.pdf_dirs,
        pdf_s: a.pdf_s - b.pdf_s,
        eval_calls: a.eval_calls - b.eval_calls,
        eval_dirs: a.eval_dirs - b.eval_dirs,
        eval_s: a.eval_s - b.eval_s,
    }
}

#[derive(Default)]
struct TileCounts {
    rays: u64,
    nonfinite: u64,
}

struct PathState {
    rng: Pcg32,
    origin: Vec3,
    dir: Vec3,
    throughput: Vec3,
    /// Pixel index within the tile.
    pixel: u32,
    /// Solid-angle density of the BSDF sample that made `dir` (0 for camera rays).
    bsdf_pdf: f32,
}

/// A path that hit a surface this bounce.
struct Interaction {
    path: usize,
    hit: Hit,
    frame: Frame,
    wo: Vec3,
}

fn splitmix64(mut x: u64) -> u64 {
    x = x.wrapping_add(0x9e37_79b9_7f4a_7c15);
    x = (x ^ (x >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    x = (x ^ (x >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    x ^ (x >> 31)
}

/// The random stream of one camera sample.
pub fn path_rng(seed: u64, pixel: u64, sample: u64) -> Pcg32 {
    let a = splitmix64(seed ^ splitmix64(pixel ^ splitmix64(sample ^ 0x6e65_6e76)));
    Pcg32::new(a, splitmix64(a ^ 0x5eed))
}

#[inline]
fn uv(rng: &mut Pcg32) -> Vec2 {
    Vec2::new(rng.random(), rng.random())
}

#[inline]
fn power_heuristic(a: f32, b: f32) -> f32 {
    if !a.is_finite() {
        return 1.0;
    }
    let (a2, b2) = (a * a, b * b);
    if a2 + b2 > 0.0 {
        a2 / (a2 + b2)
    } else {
        0.0
    }
}

/// Renders one tile; returns its pixels (row-major, `w x h`), averaged over the samples.
fn render_tile(scene: &Scene, tile: Tile, counts: &mut TileCounts) -> Result<Vec<Vec3>> {
    let s = &scene.settings;
    let cam = &scene.camera;
    let npix = (tile.w * tile.h) as usize;
    let mut sum = vec![Vec3::ZERO; npix];
    let per_wave = (s.max_wave / npix).clamp(1, s.spp as usize) as u32;
    let mut s0 = 0u32;
    while s0 < s.spp {
        let s1 = (s0 + per_wave).min(s.spp);
        let mut paths = Vec::with_capacity(npix * (s1 - s0) as usize);
        for p in 0..npix as u32 {
            let (px, py) = (tile.x0 + p % tile.w, tile.y0 + p / tile.w);
            let pixel_id = py as u64 * cam.width() as u64 + px as u64;
            for si in s0..s1 {
                let mut rng = path_rng(s.seed, pixel_id, si as u64);
                let j = uv(&mut rng);
                let dir = cam.direction(px as f32 + j.x, py as f32 + j.y);
                paths.push(PathState {
                    rng,
                    origin: cam.origin(),
                    dir,
                    throughput: Vec3::ONE,
                    pixel: p,
                    bsdf_pdf: 0.0,
                });
            }
        }
        trace_wave(scene, paths, &mut sum, counts)?;
        s0 = s1;
    }
    let inv = 1.0 / s.spp as f32;
    Ok(sum.into_iter().map(|v| v * inv).collect())
}

fn add(sum: &mut [Vec3], pixel: u32, v: Vec3, counts: &mut TileCounts) {
    if v.is_finite() {
        sum[pixel as usize] += v;
    } else {
        counts.nonfinite += 1;
    }
}

/// Advances a wave of paths bounce by bounce until all have ended.
fn trace_wave(
    scene: &Scene,
    mut paths: Vec<PathState>,
    sum: &mut [Vec3],
    counts: &mut TileCounts,
) -> Result<()> {
    let s = &scene.settings;
    let env = &scene.environment;
    let geo = &scene.geometry;
    let nee = s.strategy != Strategy::Bsdf;
    let mut bounce = 0u32;
    while !paths.is_empty() {
        // 1. Closest hits; escaped rays see the environment.
        let mut escaped: Vec<usize> = Vec::new();
        let mut hits: Vec<Interaction> = Vec::new();
        let process_hits = bounce < s.max_depth;
        counts.rays += paths.len() as u64;
        for (i, p) in paths.iter().enumerate() {
            match geo.intersect(p.origin, p.dir, f32::INFINITY) {
                None => escaped.push(i),
                Some(hit) if process_hits => {
                    let wo_world = -p.dir;
                    let mut frame = Frame::new(hit.shading_normal);
                    let mut wo = frame.to_local(wo_world);
                    if wo.z <= 1e-6 {
                        frame = Frame::new(hit.geo_normal);
                        wo = frame.to_local(wo_world);
                    }
                    hits.push(Interaction {
                        path: i,
                        hit,
                        frame,
                        wo,
                    });
                }
                Some(_) => {}
            }
        }
        // MIS weights of escaped rays: one batched pdf call.
        if bounce > 0 && s.strategy == Strategy::Light {
            escaped.clear();
        }
        let esc_dirs: Vec<Vec3> = escaped.iter().map(|&i| paths[i].dir).collect();
        let esc_w: Vec<f32> = if bounce > 0 && s.strategy == Strategy::Mis && !esc_dirs.is_empty() {
            let pl = env.pdf(&esc_dirs)?;
            escaped
                .iter()
                .zip(&pl)
                .map(|(&i, &pl)| power_heuristic(paths[i].bsdf_pdf, pl.max(0.0)))
                .collect()
        } else {
            vec![1.0; escaped.len()]
        };

        // 2. Next-event estimation: one batched sample call for every interaction.
        let mut nee_pixel: Vec<u32> = Vec::new();
        let mut nee_weight: Vec<Vec3> = Vec::new();
        let mut nee_dirs: Vec<Vec3> = Vec::new();
        if nee && !hits.is_empty() {
            let us: Vec<Vec2> = hits.iter().map(|h| uv(&mut paths[h.path].rng)).collect();
            let ls = env.sample(&us)?;
            for (h, (&d, &pl)) in hits.iter().zip(ls.dirs.iter().zip(&ls.pdf)) {
                if !(pl > 0.0 && pl.is_finite() && d.is_finite()) {
                    continue;
                }
                let d = d.normalize_or_zero();
                if d.dot(h.hit.geo_normal) <= 0.0 {
                    continue;
                }
                let wi = h.frame.to_local(d);
                let mat = geo.material(h.hit.material);
                let (f, pb) = mat.eval(h.wo, wi);
                if f == Vec3::ZERO {
                    continue;
                }
                let origin = offset_origin(h.hit.position, h.hit.geo_normal);
                counts.rays += 1;
                if geo.occluded(origin, d, f32::INFINITY) {
                    continue;
                }
                let w = if s.strategy == Strategy::Mis {
                    power_heuristic(pl, pb)
                } else {
                    1.0
                };
                let p = &paths[h.path];
                nee_pixel.push(p.pixel);
                nee_weight.push(p.throughput * f * (w / pl));
                nee_dirs.push(d);
            }
        }

        // 3. One batched radiance call for escaped rays and unoccluded light samples.
        let mut dirs = esc_dirs;
        let n_esc = dirs.len();
        dirs.extend_from_slice(&nee_dirs);
        if !dirs.is_empty() {
            let l = env.eval(&dirs)?;
            for (k, &i) in escaped.iter().enumerate() {
                let p = &paths[i];
                add(sum, p.pixel, p.throughput * l[k] * esc_w[k], counts);
            }
            for (k, (&px, &w)) in nee_pixel.iter().zip(&nee_weight).enumerate() {
                add(sum, px, w * l[n_esc + k], counts);
            }
        }

        // 4. Continue every interaction by sampling its BSDF.
        let depth = bounce + 1;
        let mut next = Vec::with_capacity(hits.len());
        for h in &hits {
            let u = uv(&mut paths[h.path].rng);
            let mat = geo.material(h.hit.material);
            let Some(bs) = mat.sample(h.wo, u) else {
                continue;
            };
            let wi = h.frame.to_world(bs.wi).normalize_or_zero();
            if wi.dot(h.hit.geo_normal) <= 0.0 {
                continue;
            }
            let p = &mut paths[h.path];
            let mut throughput = p.throughput * bs.weight;
            if s.russian_roulette && depth >= s.rr_depth {
                let q = throughput.max_element().min(0.95);
                if p.rng.random::<f32>() >= q || q.is_nan() {
                    continue;
                }
                throughput /= q;
            }
            if !throughput.is_finite() || throughput == Vec3::ZERO {
                continue;
            }
            next.push(PathState {
                rng: p.rng.clone(),
                origin: offset_origin(h.hit.position, h.hit.geo_normal),
                dir: wi,
                throughput,
                pixel: p.pixel,
                bsdf_pdf: bs.pdf,
            });
        }
        paths = next;
        bounce += 1;
    }
    Ok(())
}
