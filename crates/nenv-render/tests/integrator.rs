//! Integrator tests on small scenes built in code: white furnace, agreement of the three
//! strategies, independence from the number of threads.

mod common;
use glam::{Vec2, Vec3};
use nenv_core::{
    build_sampler, ConstantRadiance, EnvRadiance, EnvSampler, Loaded, SamplerKind, UniformSphere,
};
use nenv_render::mesh::sphere;
use nenv_render::{
    render, Camera, Environment, Material, RenderSettings, Scene, Strategy, TriMesh,
};

fn camera(w: u32, h: u32) -> Camera {
    Camera::new(Vec3::new(0.0, 0.3, 4.0), Vec3::ZERO, Vec3::Y, 40.0, w, h)
}

fn settings(spp: u32, strategy: Strategy, seed: u64, threads: usize) -> RenderSettings {
    RenderSettings {
        spp,
        strategy,
        seed,
        threads,
        tile_size: 8,
        ..RenderSettings::default()
    }
}

/// A closed, convex-or-not white object in a constant environment reflects exactly the
/// environment: every pixel must be `L`, whatever sampler drives next-event estimation.
pub fn assert_white_furnace(sampler: Box<dyn EnvSampler>, meshes: &[TriMesh], spp: u32) {
    let l = Vec3::new(0.5, 1.0, 2.0);
    let env = Environment::new(sampler, Box::new(ConstantRadiance(l)));
    let scene = Scene::new(
        camera(8, 8),
        meshes,
        env,
        settings(spp, Strategy::Mis, 1, 0),
    );
    let (img, stats) = render(&scene).unwrap();
    assert_eq!(stats.nonfinite, 0);
    for (k, p) in img.pixels.iter().enumerate() {
        for c in 0..3 {
            let rel = (p[c] / l[c] - 1.0).abs();
            assert!(rel < 0.01, "pixel {k}: {p:?} vs {l} ({rel})");
        }
    }
}

fn white_sphere() -> Vec<TriMesh> {
    vec![sphere(
        Vec3::ZERO,
        1.0,
        3,
        Material::Diffuse { albedo: Vec3::ONE },
    )]
}

#[test]
fn white_furnace_uniform_sampler() {
    assert_white_furnace(Box::new(UniformSphere), &white_sphere(), 8192);
}

/// A sampler that prefers one hemisphere strongly: NEE is badly matched to the (constant)
/// radiance, so only a correct pdf keeps the furnace white.
struct Lopsided;
impl EnvSampler for Lopsided {
    fn name(&self) -> &str {
        "lopsided"
    }
    fn sample_into(&self, u: &[Vec2], dirs: &mut [Vec3], pdf: &mut [f32]) -> nenv_core::Result<()> {
        // cos(theta) from +X with density (1 + 0.9 c) / (4 pi).
        for ((p, out_d), out_p) in u.iter().zip(dirs.iter_mut()).zip(pdf.iter_mut()) {
            let a = 0.9f32;
            // Invert the CDF of c in [-1, 1]: F(c) = ((c + 1) + a (c^2 - 1) / 2) / 2.
            let t = p.x.clamp(0.0, 1.0);
            let c = ((-1.0 + (1.0 - 2.0 * a + a * a + 4.0 * a * t).max(0.0).sqrt()) / a)
                .clamp(-1.0, 1.0);
            let r = (1.0 - c * c).max(0.0).sqrt();
            let phi = 2.0 * std::f32::consts::PI * p.y;
            let d = Vec3::new(c, r * phi.cos(), r * phi.sin());
            *out_d = d;
            *out_p = (1.0 + a * c) / (4.0 * std::f32::consts::PI);
        }
        Ok(())
    }
    fn pdf_into(&self, dirs: &[Vec3], pdf: &mut [f32]) -> nenv_core::Result<()> {
        for (d, p) in dirs.iter().zip(pdf.iter_mut()) {
            *p = (1.0 + 0.9 * d.normalize().x) / (4.0 * std::f32::consts::PI);
        }
        Ok(())
    }
}

#[test]
fn white_furnace_with_a_mismatched_sampler() {
    assert_white_furnace(Box::new(Lopsided), &white_sphere(), 8192);
}

#[test]
fn white_furnace_non_convex_mesh() {
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../assets/meshes");
    let mut spot = TriMesh::load_obj(
        &root.join("spot_low_resolution.obj"),
        Material::Diffuse { albedo: Vec3::ONE },
    )
    .unwrap();
    spot.transform(&glam::Mat4::from_scale(Vec3::splat(1.5)));
    assert_white_furnace(Box::new(UniformSphere), &[spot], 8192);
}

/// Radiance with a bright lobe, so direct light matters and the strategies differ in noise.
struct Lobe;
impl EnvRadiance for Lobe {
    fn eval_into(&self, dirs: &[Vec3], out: &mut [Vec3]) -> nenv_core::Result<()> {
        let s = Vec3::new(0.4, 0.8, 0.3).normalize();
        for (d, o) in dirs.iter().zip(out.iter_mut()) {
            let c = d.normalize().dot(s).max(0.0);
            *o = Vec3::new(0.2, 0.25, 0.3) + Vec3::new(6.0, 5.0, 4.0) * c.powi(8);
        }
        Ok(())
    }
}

fn mis_scene(strategy: Strategy, seed: u64) -> Scene {
    let mut floor = TriMesh::quad(
        [6.0, 6.0],
        Material::Diffuse {
            albedo: Vec3::splat(0.6),
        },
    );
    floor.transform(&glam::Mat4::from_translation(Vec3::new(0.0, -1.0, 0.0)));
    let meshes = vec![
        sphere(
            Vec3::new(-0.6, 0.0, 0.0),
            0.55,
            3,
            Material::Diffuse {
                albedo: Vec3::new(0.8, 0.5, 0.3),
            },
        ),
        sphere(
            Vec3::new(0.6, 0.0, 0.0),
            0.55,
            3,
            Material::Conductor {
                f0: Vec3::splat(0.9),
                alpha: 0.3,
            },
        ),
        floor,
    ];
    let env = Environment::new(Box::new(UniformSphere), Box::new(Lobe)).with_rotation_deg(30.0);
    Scene::new(
        camera(12, 12),
        &meshes,
        env,
        settings(16, strategy, seed, 0),
    )
}

/// Mean of the image (over seeds) with its standard error, and the mean per-pixel variance.
fn strategy_stats(strategy: Strategy, seeds: u64) -> (f64, f64, f64) {
    let imgs: Vec<_> = (0..seeds)
        .map(|seed| render(&mis_scene(strategy, seed)).unwrap().0)
        .collect();
    let n = seeds as f64;
    let means: Vec<f64> = imgs
        .iter()
        .map(|i| i.mean().iter().sum::<f64>() / 3.0)
        .collect();
    let mean = means.iter().sum::<f64>() / n;
    let var = means.iter().map(|m| (m - mean).powi(2)).sum::<f64>() / (n - 1.0);
    let npix = imgs[0].pixels.len();
    let mut pixel_var = 0.0;
    for k in 0..npix {
        let v: Vec<f64> = imgs
            .iter()
            .map(|i| i.pixels[k].iter().sum::<f32>() as f64 / 3.0)
            .collect();
        let m = v.iter().sum::<f64>() / n;
        pixel_var += v.iter().map(|x| (x - m).powi(2)).sum::<f64>() / (n - 1.0);
    }
    (mean, (var / n).sqrt(), pixel_var / npix as f64)
}

#[test]
fn light_bsdf_and_mis_agree_in_mean() {
    let results: Vec<_> = [Strategy::Mis, Strategy::Light, Strategy::Bsdf]
        .into_iter()
        .map(|s| (s, strategy_stats(s, 12)))
        .collect();
    let (_, (m0, e0, v0)) = results[0];
    for &(s, (m, e, v)) in &results[1..] {
        let se = (e0 * e0 + e * e).sqrt();
        assert!(
            (m - m0).abs() < 4.0 * se,
            "{s:?}: {m} vs MIS {m0} (standard error {se}); all: {results:?}"
        );
        // The power heuristic beats each strategy alone on this scene (uniform light sampling,
        // a peaked environment): a check that the weights are in use and right.
        assert!(
            v0 < v,
            "{s:?} pixel variance {v} vs MIS {v0}; all: {results:?}"
        );
    }
}

#[test]
fn same_seed_same_image_whatever_the_threads() {
    let render_with = |threads, seed| {
        let mut s = mis_scene(Strategy::Mis, seed);
        s.settings.threads = threads;
        s.settings.max_wave = 300; // several waves per tile
        render(&s).unwrap().0
    };
    let a = render_with(1, 7);
    let b = render_with(2, 7);
    assert!(a.pixels.iter().zip(&b.pixels).all(|(x, y)| x == y));
    let c = render_with(2, 8);
    assert_ne!(a.pixels, c.pixels);
}

#[test]
fn environment_queries_are_batched_per_tile_and_bounce() {
    let s = mis_scene(Strategy::Mis, 0);
    let (_, stats) = render(&s).unwrap();
    // 12x12 pixels in 8x8 tiles: 4 tiles, one wave each; at most one call of each kind per bounce.
    let bounces = (s.settings.max_depth + 1) as u64 * stats.tiles as u64;
    assert!(stats.env.sample_calls <= bounces && stats.env.sample_calls >= stats.tiles as u64);
    assert!(stats.env.pdf_calls <= bounces && stats.env.eval_calls <= bounces);
    // Batches are large: on average many directions per call.
    assert!(
        stats.env.sample_dirs / stats.env.sample_calls > 50,
        "{stats:?}"
    );
    assert_eq!(stats.samples, 12 * 12 * 16);
    assert!(stats.env_share > 0.0 && stats.env_share < 1.0);
}

/// A map with a bright blob and a dark half: the tabular samplers built from it are far from the
/// constant radiance they are asked to integrate.
/// A tabular sampler of a map, through the factory.
fn tabular(kind: SamplerKind, map: &nenv_core::EnvMap) -> Box<dyn EnvSampler> {
    build_sampler(kind, &Loaded::map(map.clone())).unwrap()
}

fn blob_map() -> nenv_core::EnvMap {
    nenv_core::EnvMap::from_fn(64, 32, |r, c| {
        let (u, v) = ((c as f32 + 0.5) / 64.0, (r as f32 + 0.5) / 32.0);
        let b = 0.05 + 30.0 * (-((u - 0.3).powi(2) + (v - 0.35).powi(2)) / 0.005).exp();
        let dark = if u > 0.6 { 0.1 } else { 1.0 };
        [b * dark, 0.8 * b * dark, 0.5 * b * dark]
    })
    .unwrap()
}

#[test]
fn white_furnace_piecewise_constant_sampler() {
    assert_white_furnace(tabular(SamplerKind::Pc, &blob_map()), &white_sphere(), 8192);
}

#[test]
fn white_furnace_hierarchical_sampler() {
    assert_white_furnace(
        tabular(SamplerKind::Hier, &blob_map()),
        &white_sphere(),
        8192,
    );
}

/// The neural sampler: the tiny model shipped under assets/models when there is one, and the
/// analytic test model (an exact flow exported to ONNX) in any case.
#[test]
fn white_furnace_neural_sampler() {
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../..");
    let mut dirs = vec![root.join("tests/fixtures/neural/analytic")];
    if let Ok(rd) = std::fs::read_dir(root.join("assets/models")) {
        dirs.extend(
            rd.flatten()
                .map(|e| e.path())
                .filter(|p| p.join("nenv.json").is_file()),
        );
    }
    for dir in dirs {
        let sampler = nenv_core::neural::NeuralSampler::load(&dir)
            .unwrap_or_else(|e| panic!("{}: {e}", dir.display()));
        assert_white_furnace(Box::new(sampler), &white_sphere(), 8192);
    }
}

/// A tabular sampler and the image it was built from, rotated: MIS, light-only and BSDF-only
/// renders agree only if samples, densities and radiance are all turned the same way (MIS weights
/// sum to one only if `pdf` describes the density `sample` draws from).
#[test]
fn rotated_map_light_and_bsdf_agree() {
    use nenv_core::lookup::{Filter, ImageRadiance};
    // A bright blob on a dim sphere: nearly all light comes from one small region.
    let map = nenv_core::EnvMap::from_fn(64, 32, |r, c| {
        let (u, v) = ((c as f32 + 0.5) / 64.0, (r as f32 + 0.5) / 32.0);
        let b = 0.02 + 300.0 * (-((u - 0.3).powi(2) + (v - 0.3).powi(2)) / 0.004).exp();
        [b, b, b]
    })
    .unwrap();
    let mean_of = |strategy: Strategy| {
        let means: Vec<f64> = (0..8)
            .map(|seed| {
                let env = Environment::new(
                    tabular(SamplerKind::Pc, &map),
                    Box::new(ImageRadiance::new(map.clone(), Filter::Nearest)),
                )
                .with_rotation_deg(160.0);
                let meshes = [sphere(
                    Vec3::ZERO,
                    1.0,
                    3,
                    Material::Diffuse {
                        albedo: Vec3::splat(0.8),
                    },
                )];
                let mut st = settings(16, strategy, seed, 0);
                st.max_depth = 1;
                let cam = Camera::new(Vec3::new(0.0, 0.0, 4.0), Vec3::ZERO, Vec3::Y, 25.0, 12, 12);
                let scene = Scene::new(cam, &meshes, env, st);
                render(&scene).unwrap().0.mean().iter().sum::<f64>() / 3.0
            })
            .collect();
        let m = means.iter().sum::<f64>() / 8.0;
        let var = means.iter().map(|x| (x - m).powi(2)).sum::<f64>() / 7.0;
        (m, (var / 8.0).sqrt())
    };
    let (mb, eb) = mean_of(Strategy::Bsdf);
    for s in [Strategy::Mis, Strategy::Light] {
        let (m, e) = mean_of(s);
        let se = (e * e + eb * eb).sqrt();
        assert!(
            (m - mb).abs() < 4.0 * se,
            "{s:?} {m} +- {e}, bsdf {mb} +- {eb}"
        );
    }
}

/// MIS compensation: light samples from `max(Y - mean, 0)` leave the dim sky to BSDF sampling.
/// The compensated MIS render, and a light-only render of the same environment (which must
/// ignore the compensated distribution), agree with BSDF-only rendering; the compensated
/// sampler has no density on the dim sky, and a uniform sky falls back to the full one.
#[test]
fn compensated_mis_is_unbiased() {
    use nenv_core::lookup::{Filter, ImageRadiance};
    use nenv_render::env::{compensated_map, mean_luminance, LightSampling};
    let map = nenv_core::EnvMap::from_fn(64, 32, |r, c| {
        let (u, v) = ((c as f32 + 0.5) / 64.0, (r as f32 + 0.5) / 32.0);
        let b = 0.3 + 40.0 * (-((u - 0.3).powi(2) + (v - 0.3).powi(2)) / 0.01).exp();
        [b, 0.9 * b, 0.8 * b]
    })
    .unwrap();
    let mean = mean_luminance(&map);
    assert!(mean > 0.3 && mean < 3.0, "{mean}");
    let comp = compensated_map(&map, mean).unwrap();
    let environment = || {
        Environment::new(
            tabular(SamplerKind::Pc, &map),
            Box::new(ImageRadiance::new(map.clone(), Filter::Bilinear)),
        )
        .with_compensated(tabular(SamplerKind::Pc, &comp))
        .with_rotation_deg(40.0)
    };
    // The dim sky (the bottom row, turned into the world) has no compensated density.
    let env = environment();
    let down = [Vec3::new(0.0, -1.0, 0.0)];
    let mut pdf = [0.0];
    let mut scratch = nenv_render::env::EnvScratch::default();
    env.pdf_into(LightSampling::Compensated, &down, &mut pdf, &mut scratch)
        .unwrap();
    assert_eq!(pdf[0], 0.0);
    env.pdf_into(LightSampling::Full, &down, &mut pdf, &mut scratch)
        .unwrap();
    assert!(pdf[0] > 0.0);

    let mean_of = |strategy: Strategy| {
        let means: Vec<f64> = (0..8)
            .map(|seed| {
                let meshes = [sphere(
                    Vec3::ZERO,
                    1.0,
                    3,
                    Material::Diffuse {
                        albedo: Vec3::splat(0.8),
                    },
                )];
                let mut st = settings(16, strategy, seed, 0);
                st.max_depth = 2;
                let cam = Camera::new(Vec3::new(0.0, 0.0, 4.0), Vec3::ZERO, Vec3::Y, 25.0, 12, 12);
                let scene = Scene::new(cam, &meshes, environment(), st);
                render(&scene).unwrap().0.mean().iter().sum::<f64>() / 3.0
            })
            .collect();
        let m = means.iter().sum::<f64>() / 8.0;
        let var = means.iter().map(|x| (x - m).powi(2)).sum::<f64>() / 7.0;
        (m, (var / 8.0).sqrt())
    };
    let (mb, eb) = mean_of(Strategy::Bsdf);
    for s in [Strategy::Mis, Strategy::Light] {
        let (m, e) = mean_of(s);
        let se = (e * e + eb * eb).sqrt();
        assert!(
            (m - mb).abs() < 4.0 * se,
            "{s:?} {m} +- {e}, bsdf {mb} +- {eb}"
        );
    }
    // A uniform sky has nothing left after compensation.
    for y in [0.5f32, 0.3, 1e-3, 7.7] {
        let flat = nenv_core::EnvMap::constant(64, 32, [y; 3]).unwrap();
        assert!((mean_luminance(&flat) / y as f64 - 1.0).abs() < 1e-6);
        assert!(compensated_map(&flat, mean_luminance(&flat)).is_none());
    }
}

/// A diffuse floor under a map, one bounce: every pixel is `albedo / pi` times the irradiance,
/// which a quadrature over the map's pixels gives exactly (nearest-pixel radiance). Each strategy,
/// and MIS with compensation (where wrong weights would not sum to one), must find it.
#[test]
fn every_strategy_finds_the_irradiance_of_a_floor() {
    use nenv_core::lookup::{Filter, ImageRadiance};
    use nenv_render::env::{compensated_map, mean_luminance};
    let (map, e) = common::lobe_sky_and_floor_irradiance();
    let albedo = 0.5f32;
    let expected = albedo as f64 * e / std::f64::consts::PI;
    let comp = compensated_map(&map, mean_luminance(&map)).unwrap();
    for (strategy, compensate) in [
        (Strategy::Mis, false),
        (Strategy::Mis, true),
        (Strategy::Light, true),
        (Strategy::Bsdf, false),
    ] {
        let mut env = Environment::new(
            tabular(SamplerKind::Pc, &map),
            Box::new(ImageRadiance::new(map.clone(), Filter::Nearest)),
        )
        .with_rotation_deg(70.0);
        if compensate {
            env = env.with_compensated(tabular(SamplerKind::Pc, &comp));
        }
        let floor = TriMesh::quad(
            [100.0, 100.0],
            Material::Diffuse {
                albedo: Vec3::splat(albedo),
            },
        );
        let cam = Camera::new(Vec3::new(0.0, 1.0, 0.0), Vec3::ZERO, Vec3::Z, 60.0, 32, 32);
        let mut st = settings(32, strategy, 3, 0);
        st.max_depth = 1;
        let (img, _) = render(&Scene::new(cam, &[floor], env, st)).unwrap();
        let v: Vec<f64> = img.pixels.iter().map(|p| p[0] as f64).collect();
        let n = v.len() as f64;
        let m = v.iter().sum::<f64>() / n;
        let se = (v.iter().map(|x| (x - m).powi(2)).sum::<f64>() / (n - 1.0) / n).sqrt();
        assert!(
            (m - expected).abs() < 4.0 * se + 1e-3 * expected,
            "{strategy:?} compensated {compensate}: {m} +- {se}, expected {expected}"
        );
    }
}
