//! The SH and SG baselines' samplers do not depend on the map's absolute scale (issue 19, item
//! 6): they are built through the one factory (`nenv_core::method`) as every command builds them.

use glam::Vec3;
use nenv_core::method::{build_sampler_with, Loaded, RadianceOptions, SamplerKind};
use nenv_core::EnvMap;

/// The densities of the `sh` and `sg` samplers of a constant map at its pixel centres.
fn densities(kind: SamplerKind, value: f32) -> Vec<f32> {
    let (w, h) = (32, 16);
    let map = Loaded::map(EnvMap::constant(w, h, [value; 3]).unwrap());
    let options = RadianceOptions {
        sh_bands: 3,
        sg_lobes: 6,
        ..RadianceOptions::default()
    };
    let s = build_sampler_with(kind, &map, &options).unwrap();
    let dirs: Vec<Vec3> = (0..h)
        .flat_map(|r| {
            (0..w).map(move |c| {
                nenv_core::equirect::dir_from_uv(nenv_core::equirect::pixel_centre_uv(r, c, w, h))
            })
        })
        .collect();
    s.pdf(&dirs).unwrap()
}

/// Sampling an approximation of a map does not depend on the map's absolute scale: a
/// constant map at 1e-42 (subnormal) or at the float32 limit has the densities it has at 1,
/// near 1 / (4 pi), with none zero.
#[test]
fn baseline_samplers_do_not_depend_on_the_map_scale() {
    let uniform = 1.0 / (4.0 * std::f32::consts::PI);
    for kind in [SamplerKind::Sh, SamplerKind::Sg] {
        let at_one = densities(kind, 1.0);
        for &p in &at_one {
            assert!((p / uniform - 1.0).abs() < 0.2, "{kind} at 1: {p}");
        }
        for scale in [1e-42f32, 3e-39, 1e30, f32::MAX] {
            let got = densities(kind, scale);
            for (i, (&a, &b)) in got.iter().zip(&at_one).enumerate() {
                assert!(
                    a.is_finite() && (a / b - 1.0).abs() < 1e-3,
                    "{kind} at {scale:e}: pixel {i} has density {a}, {b} at scale 1"
                );
            }
        }
    }
}
