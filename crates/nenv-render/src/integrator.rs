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
//! together), as NEnv does on the GPU. A tile's `pixels x spp` paths run in waves of at most
//! [`crate::RenderSettings::max_wave`] paths (all samples of a pixel next to each other), so that a
//! wave's buffers stay in cache while its batches stay large.
//!
//! Every worker thread keeps its buffers (paths, hits, directions, densities, radiance) from tile
//! to tile: after the first wave, a bounce allocates nothing.
//!
//! Depth: `max_depth` is the largest number of surface interactions on a path; both strategies
//! stop at the same lengths, so their combination stays unbiased. Russian roulette starts after
//! `rr_depth` interactions, with survival probability `min(max(throughput), 0.95)`.
//!
//! Every path has its own random stream, derived from `(seed, pixel, sample)`, and each tile sums
//! its samples in a fixed order: the image does not depend on the number of threads.

use crate::accel::{offset_origin, Hit};
use crate::env::{EnvScratch, EnvStats, LightSampling};
use crate::film::Image;
use crate::material::{Frame, Material};
use crate::scene::Scene;
use crate::settings::Strategy;
use crate::{RenderError, Result};
use glam::{Vec2, Vec3};
use indicatif::{ProgressBar, ProgressStyle};
use nenv_core::product::{ProductFrame, Proxy};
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
            .map_init(Workspace::default, |ws, tile| {
                let t0 = Instant::now();
                ws.counts = TileCounts::default();
                let out = render_tile(scene, *tile, ws);
                rays.fetch_add(ws.counts.rays, Ordering::Relaxed);
                nonfinite.fetch_add(ws.counts.nonfinite, Ordering::Relaxed);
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

#[derive(Clone)]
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
    path: u32,
    hit: Hit,
    frame: Frame,
    wo: Vec3,
}

/// One unoccluded light sample: where it goes and what it carries before radiance.
#[derive(Clone, Copy)]
struct LightPath {
    pixel: u32,
    weight: Vec3,
}

/// A light sample's shadow ray, and what it carries if nothing blocks it.
struct ShadowRay {
    origin: Vec3,
    dir: Vec3,
    light: LightPath,
}

/// The buffers of one worker, kept from tile to tile.
#[derive(Default)]
struct Workspace {
    sum: Vec<Vec3>,
    paths: Vec<PathState>,
    next: Vec<PathState>,
    hits: Vec<Interaction>,
    /// Paths whose ray escaped this bounce.
    escaped: Vec<u32>,
    /// MIS weights of the escaped rays.
    esc_w: Vec<f32>,
    u: Vec<Vec2>,
    /// Light samples: directions and densities.
    ls_dirs: Vec<Vec3>,
    ls_pdf: Vec<f32>,
    /// With product sampling: each interaction's proxy and its frame's normalization, the
    /// proxies and normalizations of escaped rays, and the frame buffer.
    proxies: Vec<Proxy>,
    norms: Vec<f32>,
    esc_proxies: Vec<Proxy>,
    esc_norms: Vec<f32>,
    frame: ProductFrame,
    /// With product sampling, beside `paths` (and `next`): the proxy of the shading point that
    /// made each path's `dir` and its frame's normalization (the light density of `dir`, for its
    /// MIS weight if it escapes); `None` where no light sample was taken. Kept out of
    /// `PathState`, which every bounce copies, so that renders without product sampling do not
    /// carry it.
    path_light: Vec<Option<(Proxy, f32)>>,
    next_light: Vec<Option<(Proxy, f32)>>,
    lights: Vec<LightPath>,
    shadow: Vec<ShadowRay>,
    /// Directions of the radiance query (escaped rays, then unoccluded light samples) and of the
    /// density query (escaped rays).
    dirs: Vec<Vec3>,
    pdf: Vec<f32>,
    radiance: Vec<Vec3>,
    env: EnvScratch,
    counts: TileCounts,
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

/// Clears `v` and makes it `n` long (the contents are overwritten by the caller).
#[inline]
fn fit<T: Clone + Default>(v: &mut Vec<T>, n: usize) {
    v.clear();
    v.resize(n, T::default());
}

/// Renders one tile; returns its pixels (row-major, `w x h`), averaged over the samples.
fn render_tile(scene: &Scene, tile: Tile, ws: &mut Workspace) -> Result<Vec<Vec3>> {
    let s = &scene.settings;
    let cam = &scene.camera;
    let npix = (tile.w * tile.h) as u64;
    let spp = s.spp as u64;
    fit(&mut ws.sum, npix as usize);
    let total = npix * spp;
    let wave = s.max_wave.max(1) as u64;
    let mut k0 = 0u64;
    while k0 < total {
        let k1 = (k0 + wave).min(total);
        ws.paths.clear();
        ws.path_light.clear();
        for k in k0..k1 {
            let (p, si) = ((k / spp) as u32, k % spp);
            let (px, py) = (tile.x0 + p % tile.w, tile.y0 + p / tile.w);
            let pixel_id = py as u64 * cam.width() as u64 + px as u64;
            let mut rng = path_rng(s.seed, pixel_id, si);
            let j = uv(&mut rng);
            let dir = cam.direction(px as f32 + j.x, py as f32 + j.y);
            ws.paths.push(PathState {
                rng,
                origin: cam.origin(),
                dir,
                throughput: Vec3::ONE,
                pixel: p,
                bsdf_pdf: 0.0,
            });
        }
        trace_wave(scene, ws)?;
        k0 = k1;
    }
    let inv = 1.0 / s.spp as f32;
    Ok(ws.sum.iter().map(|v| *v * inv).collect())
}

fn add(sum: &mut [Vec3], pixel: u32, v: Vec3, counts: &mut TileCounts) {
    if v.is_finite() {
        sum[pixel as usize] += v;
    } else {
        counts.nonfinite += 1;
    }
}

/// Advances the wave in `ws.paths` bounce by bounce until all have ended. The BVH queries run
/// the fastest node test of this CPU (checked once, when the geometry was built: see
/// [`crate::accel::Traversal`]); every test gives the same image, bit for bit.
fn trace_wave(scene: &Scene, ws: &mut Workspace) -> Result<()> {
    let s = &scene.settings;
    let env = &scene.environment;
    let geo = &scene.geometry;
    let nee = s.strategy != Strategy::Bsdf;
    // Light samples come from the compensated distribution only where BSDF samples cover the
    // directions it leaves out.
    let which = if s.strategy == Strategy::Mis {
        LightSampling::Compensated
    } else {
        LightSampling::Full
    };
    let product = env.product(which).is_some();
    let mut bounce = 0u32;
    while !ws.paths.is_empty() {
        // 1. Closest hits; escaped rays see the environment.
        ws.escaped.clear();
        ws.hits.clear();
        let process_hits = bounce < s.max_depth;
        ws.counts.rays += ws.paths.len() as u64;
        if !process_hits {
            // The last segment only sees the environment: any hit ends it.
            for (i, p) in ws.paths.iter().enumerate() {
                if !geo.occluded(p.origin, p.dir, f32::INFINITY) {
                    ws.escaped.push(i as u32);
                }
            }
        }
        for (i, p) in ws.paths.iter().enumerate().filter(|_| process_hits) {
            match geo.intersect(p.origin, p.dir, f32::INFINITY) {
                None => ws.escaped.push(i as u32),
                Some(hit) => {
                    let wo_world = -p.dir;
                    let mut frame = Frame::new(hit.shading_normal);
                    let mut wo = frame.to_local(wo_world);
                    if wo.z <= 1e-6 {
                        frame = Frame::new(hit.geo_normal);
                        wo = frame.to_local(wo_world);
                    }
                    ws.hits.push(Interaction {
                        path: i as u32,
                        hit,
                        frame,
                        wo,
                    });
                }
            }
        }
        if bounce > 0 && s.strategy == Strategy::Light {
            ws.escaped.clear();
        }
        // MIS weights of escaped rays: one batched pdf call.
        ws.dirs.clear();
        ws.dirs
            .extend(ws.escaped.iter().map(|&i| ws.paths[i as usize].dir));
        ws.esc_w.clear();
        if bounce > 0 && s.strategy == Strategy::Mis && !ws.dirs.is_empty() {
            fit(&mut ws.pdf, ws.dirs.len());
            if product {
                escaped_product_pdf(env, which, ws)?;
            } else {
                env.pdf_into(which, &ws.dirs, &mut ws.pdf, &mut ws.env)?;
            }
            let paths = &ws.paths;
            ws.esc_w.extend(
                ws.escaped
                    .iter()
                    .zip(&ws.pdf)
                    .map(|(&i, &pl)| power_heuristic(paths[i as usize].bsdf_pdf, pl.max(0.0))),
            );
        } else {
            ws.esc_w.resize(ws.escaped.len(), 1.0);
        }

        // 2. Next-event estimation: one batched sample call for every interaction.
        ws.lights.clear();
        ws.shadow.clear();
        if nee && !ws.hits.is_empty() {
            ws.u.clear();
            let paths = &mut ws.paths;
            ws.u.extend(ws.hits.iter().map(|h| uv(&mut paths[h.path as usize].rng)));
            fit(&mut ws.ls_dirs, ws.u.len());
            fit(&mut ws.ls_pdf, ws.u.len());
            if product {
                ws.proxies.clear();
                ws.proxies.extend(ws.hits.iter().map(|h| {
                    let wo = -paths[h.path as usize].dir;
                    proxy_of(geo.material(h.hit.material), h.frame.n, wo)
                }));
                fit(&mut ws.norms, ws.u.len());
                env.product_sample_into(
                    which,
                    &ws.proxies,
                    &ws.u,
                    &mut ws.ls_dirs,
                    &mut ws.ls_pdf,
                    &mut ws.norms,
                    &mut ws.frame,
                )?;
            } else {
                env.sample_into(which, &ws.u, &mut ws.ls_dirs, &mut ws.ls_pdf)?;
            }
            for (h, (&d, &pl)) in ws.hits.iter().zip(ws.ls_dirs.iter().zip(&ws.ls_pdf)) {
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
                let w = if s.strategy == Strategy::Mis {
                    power_heuristic(pl, pb)
                } else {
                    1.0
                };
                let p = &ws.paths[h.path as usize];
                ws.shadow.push(ShadowRay {
                    origin: offset_origin(h.hit.position, h.hit.geo_normal),
                    dir: d,
                    light: LightPath {
                        pixel: p.pixel,
                        weight: p.throughput * f * (w / pl),
                    },
                });
            }
            // The shadow rays in one loop of their own (the traversal alone in it).
            ws.counts.rays += ws.shadow.len() as u64;
            for r in &ws.shadow {
                if !geo.occluded(r.origin, r.dir, f32::INFINITY) {
                    ws.lights.push(r.light);
                    ws.dirs.push(r.dir);
                }
            }
        }

        // 3. One batched radiance call for escaped rays and unoccluded light samples.
        if !ws.dirs.is_empty() {
            fit(&mut ws.radiance, ws.dirs.len());
            env.eval_into(&ws.dirs, &mut ws.radiance, &mut ws.env)?;
            let n_esc = ws.escaped.len();
            for (k, &i) in ws.escaped.iter().enumerate() {
                let p = &ws.paths[i as usize];
                let v = p.throughput * ws.radiance[k] * ws.esc_w[k];
                add(&mut ws.sum, p.pixel, v, &mut ws.counts);
            }
            for (k, l) in ws.lights.iter().enumerate() {
                let v = l.weight * ws.radiance[n_esc + k];
                add(&mut ws.sum, l.pixel, v, &mut ws.counts);
            }
        }

        // 4. Continue every interaction by sampling its BSDF.
        let depth = bounce + 1;
        ws.next.clear();
        ws.next_light.clear();
        for (k, h) in ws.hits.iter().enumerate() {
            let p = &mut ws.paths[h.path as usize];
            let u = uv(&mut p.rng);
            let mat = geo.material(h.hit.material);
            let Some(bs) = mat.sample(h.wo, u) else {
                continue;
            };
            let wi = h.frame.to_world(bs.wi).normalize_or_zero();
            if wi.dot(h.hit.geo_normal) <= 0.0 {
                continue;
            }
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
            ws.next.push(PathState {
                rng: p.rng.clone(),
                origin: offset_origin(h.hit.position, h.hit.geo_normal),
                dir: wi,
                throughput,
                pixel: p.pixel,
                bsdf_pdf: bs.pdf,
            });
            if product {
                ws.next_light
                    .push(nee.then(|| (ws.proxies[k], ws.norms[k])));
            }
        }
        std::mem::swap(&mut ws.paths, &mut ws.next);
        std::mem::swap(&mut ws.path_light, &mut ws.next_light);
        bounce += 1;
    }
    Ok(())
}

/// The BSDF proxy of a material at a shading point of normal `n`, seen from `wo` (world, unit).
pub fn proxy_of(mat: &Material, n: Vec3, wo: Vec3) -> Proxy {
    match *mat {
        Material::Diffuse { .. } => Proxy::Cosine { normal: n },
        Material::Conductor { alpha, .. } => Proxy::conductor(n, wo, alpha),
    }
}

/// The product density of the escaped rays (`ws.dirs`) for the shading points that sent them,
/// into `ws.pdf`.
fn escaped_product_pdf(
    env: &crate::Environment,
    which: LightSampling,
    ws: &mut Workspace,
) -> Result<()> {
    ws.esc_proxies.clear();
    ws.esc_norms.clear();
    for &i in &ws.escaped {
        // Every ray past the camera was sent by a shading point with a light sample.
        let (proxy, norm) = ws.path_light.get(i as usize).copied().flatten().unwrap_or((
            Proxy::Cosine {
                normal: ws.paths[i as usize].dir,
            },
            0.0,
        ));
        ws.esc_proxies.push(proxy);
        ws.esc_norms.push(norm);
    }
    env.product_pdf_into(which, &ws.esc_proxies, &ws.esc_norms, &ws.dirs, &mut ws.pdf)
}
