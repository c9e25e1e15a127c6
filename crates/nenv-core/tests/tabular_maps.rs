//! Every tabular sampler on the shipped real maps, through the shared contract check
//! (`stats::check_sampler`: density integral, sample/pdf consistency, sample/invert round trip,
//! chi-square).

use nenv_core::io::{load_map, LoadOptions};
use nenv_core::stats::{check_sampler, CheckConfig, Quadrature};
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
        for kind in SamplerKind::TABULAR {
            let s = build_sampler(kind, &inputs).unwrap();
            let cfg = CheckConfig {
                // 64x32 cells of 16x16 pixels, one midpoint per pixel: exact for these densities.
                cols: 64,
                rows: 32,
                quad: Quadrature::fixed(16, 1),
                points: 20_000,
                chi2_samples: 200_000,
                seed: 17,
                tests,
                ..CheckConfig::default()
            };
            let r = check_sampler(s.as_ref(), &cfg).unwrap();
            assert!(r.passed(), "{name}/{kind}: {r}");
        }
    }
}
