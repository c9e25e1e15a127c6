//! Both tabular samplers on the shipped real maps: density integral, sample/pdf consistency,
//! sample/invert round trip, and the chi-square test.

use glam::Vec2;
use nenv_core::io::{load_map, LoadOptions};
use nenv_core::stats::{
    cell_integrals, chi2_test, uniform_points, valid_sample, Chi2Config, Quadrature,
};
use nenv_core::{build_sampler, EnvMap, Loaded, SamplerKind};
use std::path::PathBuf;

const MAPS: [&str; 3] = [
    "noon_grass_1k.hdr",
    "potsdamer_platz_1k.hdr",
    "studio_small_09_1k.exr",
];

fn load(name: &str) -> EnvMap {
    let path = PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../../assets/envmaps")
        .join(name);
    load_map(&path, &LoadOptions::default())
        .unwrap_or_else(|e| panic!("{e}"))
        .map
}

#[test]
fn real_maps_pass_every_check() {
    let tests = MAPS.len() * SamplerKind::TABULAR.len();
    for name in MAPS {
        let map = load(name);
        assert_eq!((map.width(), map.height()), (1024, 512), "{name}");
        let inputs = Loaded::map(map);
        // 64x32 cells of 16x16 pixels, one midpoint per pixel: exact for these densities.
        let quad = Quadrature { sub: 16, order: 1 };
        for kind in SamplerKind::TABULAR {
            let s = build_sampler(kind, &inputs).unwrap();
            let label = format!("{name}/{kind}");
            let total: f64 = cell_integrals(s.as_ref(), 64, 32, quad)
                .unwrap()
                .iter()
                .sum();
            assert!((total - 1.0).abs() <= 1e-4, "{label}: integral {total}");

            let mut u = uniform_points(20_000, 5);
            u.extend([
                Vec2::ZERO,
                Vec2::ONE,
                Vec2::new(1.0 - f32::EPSILON / 2.0, 0.5),
            ]);
            let out = s.sample(&u).unwrap();
            let pdf = s.pdf(&out.dirs).unwrap();
            let back = s.invert(&out.dirs).unwrap();
            let mut worst = 0.0f32;
            for k in 0..u.len() {
                assert!(valid_sample(out.dirs[k], out.pdf[k]), "{label}: {}", u[k]);
                assert_eq!(out.pdf[k].to_bits(), pdf[k].to_bits(), "{label}: {}", u[k]);
                if u[k].x < 1.0 - 1e-6 && out.dirs[k].y.abs() < 1.0 {
                    let b = back[k].expect("a sampled direction has a preimage");
                    worst = worst.max((b - u[k]).abs().max_element());
                }
            }
            assert!(worst <= 1e-5, "{label}: invert error {worst}");

            let cfg = Chi2Config {
                cols: 64,
                rows: 32,
                samples: 200_000,
                seed: 17,
                quad,
                ..Chi2Config::default()
            };
            let r = chi2_test(s.as_ref(), &cfg).unwrap();
            assert!(r.passes(0.01, tests), "{label}: {r}");
        }
    }
}
