//! Product sampling in the renderer: light samples from map x BSDF proxy at each shading point,
//! MIS against BSDF sampling with the escaped rays' densities from the frame they left.

mod common;
use glam::Vec3;
use nenv_core::lookup::{Filter, ImageRadiance};
use nenv_core::product::ProductSampler;
use nenv_core::{build_sampler, ConstantRadiance, EnvMap, EnvSampler, Loaded, SamplerKind};
use nenv_render::env::{compensated_map, mean_luminance};
use nenv_render::mesh::sphere;
use nenv_render::{
    render, Camera, Environment, Material, RenderSettings, Scene, Strategy, TriMesh,
};

fn settings(spp: u32, strategy: Strategy, seed: u64, max_depth: u32) -> RenderSettings {
    RenderSettings {
        spp,
        strategy,
        seed,
        threads: 0,
        tile_size: 8,
        max_depth,
        ..RenderSettings::default()
    }
}

/// A bright blob near the horizon, a dim sky and a darker half.
fn blob_map() -> EnvMap {
    EnvMap::from_fn(64, 32, |r, c| {
        let (u, v) = ((c as f32 + 0.5) / 64.0, (r as f32 + 0.5) / 32.0);
        let b = 0.05 + 60.0 * (-((u - 0.3).powi(2) + (v - 0.42).powi(2)) / 0.003).exp();
        let dark = if u > 0.6 { 0.1 } else { 1.0 };
        [b * dark, 0.8 * b * dark, 0.5 * b * dark]
    })
    .unwrap()
}

fn product(map: &EnvMap) -> Box<dyn EnvSampler> {
    build_sampler(SamplerKind::Product, &Loaded::map(map.clone())).unwrap()
}

/// A white sphere in a constant environment, lit through a product sampler built from a map
/// that looks nothing like it: every pixel is the environment only if light densities (at the
/// shading point, and for escaped rays from the frame they left) are right.
#[test]
fn white_furnace_with_product_sampling() {
    let l = Vec3::new(0.5, 1.0, 2.0);
    for rotation in [0.0, 75.0] {
        let env = Environment::new(product(&blob_map()), Box::new(ConstantRadiance(l)))
            .with_rotation_deg(rotation);
        assert!(env.product(nenv_render::env::LightSampling::Full).is_some());
        let meshes = [sphere(
            Vec3::ZERO,
            1.0,
            3,
            Material::Diffuse { albedo: Vec3::ONE },
        )];
        let cam = Camera::new(Vec3::new(0.0, 0.3, 4.0), Vec3::ZERO, Vec3::Y, 40.0, 6, 6);
        let scene = Scene::new(cam, &meshes, env, settings(4096, Strategy::Mis, 1, 16));
        let (img, stats) = render(&scene).unwrap();
        assert_eq!(stats.nonfinite, 0);
        for (k, p) in img.pixels.iter().enumerate() {
            for c in 0..3 {
                let rel = (p[c] / l[c] - 1.0).abs();
                assert!(
                    rel < 0.015,
                    "rotation {rotation} pixel {k}: {p:?} vs {l} ({rel})"
                );
            }
        }
    }
}

/// A diffuse floor, one bounce: the irradiance by quadrature over the map's pixels. Product
/// sampling with MIS, light-only, and MIS with a compensated product sampler all find it.
#[test]
fn product_sampling_finds_the_irradiance_of_a_floor() {
    let (map, e) = common::lobe_sky_and_floor_irradiance();
    let albedo = 0.5f32;
    let expected = albedo as f64 * e / std::f64::consts::PI;
    let comp = compensated_map(&map, mean_luminance(&map)).unwrap();
    for (strategy, compensate) in [
        (Strategy::Mis, false),
        (Strategy::Mis, true),
        (Strategy::Light, false),
    ] {
        let mut env = Environment::new(
            product(&map),
            Box::new(ImageRadiance::new(map.clone(), Filter::Nearest)),
        )
        .with_rotation_deg(70.0);
        if compensate {
            env = env.with_compensated(product(&comp));
        }
        let floor = TriMesh::quad(
            [100.0, 100.0],
            Material::Diffuse {
                albedo: Vec3::splat(albedo),
            },
        );
        let cam = Camera::new(Vec3::new(0.0, 1.0, 0.0), Vec3::ZERO, Vec3::Z, 60.0, 32, 32);
        let (img, _) = render(&Scene::new(
            cam,
            &[floor],
            env,
            settings(16, strategy, 3, 1),
        ))
        .unwrap();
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

/// Rough and glossy conductors and a diffuse sphere under the blob, rotated: product MIS and
/// BSDF-only agree in mean, and product MIS has less per-pixel variance than `pc` MIS.
#[test]
fn glossy_product_mis_is_unbiased_and_less_noisy_than_pc() {
    let map = blob_map();
    let scene = |sampler: Box<dyn EnvSampler>, strategy: Strategy, seed: u64| {
        let meshes = vec![
            sphere(
                Vec3::new(-0.6, 0.0, 0.0),
                0.55,
                3,
                Material::Conductor {
                    f0: Vec3::splat(0.9),
                    alpha: 0.08,
                },
            ),
            sphere(
                Vec3::new(0.6, 0.0, 0.0),
                0.55,
                3,
                Material::Conductor {
                    f0: Vec3::new(0.95, 0.6, 0.5),
                    alpha: 0.3,
                },
            ),
            sphere(
                Vec3::new(0.0, 0.0, -1.0),
                0.5,
                3,
                Material::Diffuse {
                    albedo: Vec3::splat(0.7),
                },
            ),
        ];
        let env = Environment::new(
            sampler,
            Box::new(ImageRadiance::new(map.clone(), Filter::Nearest)),
        )
        .with_rotation_deg(200.0);
        let cam = Camera::new(Vec3::new(0.0, 0.3, 4.0), Vec3::ZERO, Vec3::Y, 40.0, 12, 12);
        Scene::new(cam, &meshes, env, settings(8, strategy, seed, 3))
    };
    let stats = |make: &dyn Fn() -> Box<dyn EnvSampler>, strategy: Strategy, seeds: u64| {
        let imgs: Vec<Vec<f64>> = (0..seeds)
            .map(|seed| {
                let (img, st) = render(&scene(make(), strategy, seed)).unwrap();
                assert_eq!(st.nonfinite, 0);
                img.pixels
                    .iter()
                    .map(|p| (p[0] + p[1] + p[2]) as f64 / 3.0)
                    .collect()
            })
            .collect();
        let n = seeds as f64;
        let means: Vec<f64> = imgs
            .iter()
            .map(|i| i.iter().sum::<f64>() / i.len() as f64)
            .collect();
        let mean = means.iter().sum::<f64>() / n;
        let var = means.iter().map(|m| (m - mean).powi(2)).sum::<f64>() / (n - 1.0);
        let npix = imgs[0].len();
        let mut pixel_var = 0.0;
        for k in 0..npix {
            let m = imgs.iter().map(|i| i[k]).sum::<f64>() / n;
            pixel_var += imgs.iter().map(|i| (i[k] - m).powi(2)).sum::<f64>() / (n - 1.0);
        }
        (mean, (var / n).sqrt(), pixel_var / npix as f64)
    };
    let prod = || -> Box<dyn EnvSampler> { Box::new(ProductSampler::new(&map)) };
    let pc = || build_sampler(SamplerKind::Pc, &Loaded::map(map.clone())).unwrap();
    let (mp, ep, vp) = stats(&prod, Strategy::Mis, 10);
    let (mb, eb, _) = stats(&prod, Strategy::Bsdf, 10);
    let (mc, ec, vc) = stats(&pc, Strategy::Mis, 10);
    let se = (ep * ep + eb * eb).sqrt();
    assert!(
        (mp - mb).abs() < 4.0 * se,
        "product {mp} +- {ep}, bsdf {mb} +- {eb}"
    );
    let se = (ep * ep + ec * ec).sqrt();
    assert!(
        (mp - mc).abs() < 4.0 * se,
        "product {mp} +- {ep}, pc {mc} +- {ec}"
    );
    assert!(vp < vc, "pixel variance: product {vp}, pc {vc}");
}
