//! Tests of the product sampler: the bounds, the sampler contract of every frame (normals at the
//! poles, on the seam, facing away from the sun; cosine and GGX lobes) on a sun, a studio and a
//! near-uniform sky, and the agreement of the frame-free density with the frame's.

use super::*;
use crate::equirect::dir_from_uv;
use crate::stats::{check_sampler, uniform_points, CheckConfig, Quadrature};
use crate::tabular::PiecewiseConstant2D;
use rand::{Rng, SeedableRng};

/// The chi-square tests of this file (3 maps x 5 normals x 4 proxies, plus the small cases).
const CHI2_TESTS: usize = 3 * 5 * 4 + 6;

const W: usize = 64;
const H: usize = 32;

/// A low sun (about 6 degrees above the horizon, 2 pixels wide) over a blue gradient.
fn sun_map() -> EnvMap {
    EnvMap::from_fn(W, H, |r, c| {
        if (r == 14 || r == 15) && (c == 40 || c == 41) {
            [5e4, 4e4, 3e4]
        } else {
            let sky = 0.2 + 0.8 * (1.0 - r as f32 / H as f32);
            [0.3 * sky, 0.5 * sky, sky]
        }
    })
    .unwrap()
}

/// The sun's direction in `sun_map`.
fn sun_dir() -> Vec3 {
    dir_from_uv(Vec2::new(41.0 / W as f32, 15.0 / H as f32))
}

/// Three soft boxes (one overhead, two at the sides) in a dark room with a grey floor.
fn studio_map() -> EnvMap {
    EnvMap::from_fn(W, H, |r, c| {
        let boxed = (r < 4 && (20..36).contains(&c))
            || ((10..16).contains(&r) && (4..10).contains(&c))
            || ((9..14).contains(&r) && (50..58).contains(&c));
        if boxed {
            [40.0; 3]
        } else if r >= H / 2 {
            [0.05; 3]
        } else {
            [0.01; 3]
        }
    })
    .unwrap()
}

/// An overcast sky: nearly uniform, a little brighter at the zenith.
fn overcast_map() -> EnvMap {
    EnvMap::from_fn(W, H, |r, _| {
        let v = 1.0 + 0.05 * (1.0 - r as f32 / H as f32);
        [v; 3]
    })
    .unwrap()
}

/// Normals of the tests: both poles, the seam (u = 0), away from the sun, and an oblique one.
fn normals() -> Vec<(&'static str, Vec3)> {
    vec![
        ("north pole", Vec3::Y),
        ("south pole", -Vec3::Y),
        ("seam", dir_from_uv(Vec2::new(0.0, 0.5))),
        ("away from the sun", -sun_dir()),
        ("oblique", Vec3::new(0.3, 0.8, 0.5).normalize()),
    ]
}

/// The proxies at a normal: the cosine, two GGX lobes seen from an oblique `wo` and one seen
/// at grazing incidence (about 3 degrees above the surface).
fn proxies(n: Vec3) -> Vec<(String, Proxy)> {
    let t = n
        .cross(if n.y.abs() < 0.9 { Vec3::Y } else { Vec3::X })
        .normalize();
    let wo = (n + 0.8 * t).normalize();
    let mut v = vec![("cosine".to_string(), Proxy::Cosine { normal: n })];
    for alpha in [0.05, 0.3] {
        v.push((format!("ggx {alpha}"), Proxy::conductor(n, wo, alpha)));
    }
    let grazing = (0.05 * n + t).normalize();
    v.push((
        "ggx 0.12 grazing".to_string(),
        Proxy::conductor(n, grazing, 0.12),
    ));
    v
}

fn config(chi2_samples: usize) -> CheckConfig {
    CheckConfig {
        cols: W,
        rows: H,
        quad: Quadrature::fixed(1, 1),
        chi2_samples,
        seed: 5,
        alpha: 0.01,
        tests: CHI2_TESTS,
        points: 1500,
        ..CheckConfig::default()
    }
}

fn check_all(label: &str, map: &EnvMap) {
    let s = ProductSampler::new(map);
    assert!(!s.is_fallback());
    for (nl, n) in normals() {
        for (pl, proxy) in proxies(n) {
            let f = s.at(&proxy);
            let r = check_sampler(&f, &config(40_000)).unwrap();
            assert!(r.passed(), "{label} / {nl} / {pl}: {r}");
        }
    }
}

#[test]
fn every_frame_meets_the_contract_on_a_sun() {
    check_all("sun", &sun_map());
}

#[test]
fn every_frame_meets_the_contract_in_a_studio() {
    check_all("studio", &studio_map());
}

#[test]
fn every_frame_meets_the_contract_under_an_overcast_sky() {
    check_all("overcast", &overcast_map());
}

/// A unit direction uniform in the patch's `(phi, cos theta)` box.
fn in_patch(inner: &Inner, p: usize, rng: &mut impl Rng, w: usize, h: usize) -> Vec3 {
    let (pr, pc) = (p / inner.cols, p % inner.cols);
    let u0 = inner.col_start[pc] as f32 / w as f32;
    let u1 = inner.col_start[pc + 1] as f32 / w as f32;
    let v0 = inner.row_start[pr] as f32 / h as f32;
    let v1 = inner.row_start[pr + 1] as f32 / h as f32;
    let (a, b): (f32, f32) = (rng.random(), rng.random());
    dir_from_uv(Vec2::new(u0 + a * (u1 - u0), v0 + b * (v1 - v0)))
}

#[test]
fn bounds_are_at_least_the_proxy_over_each_patch() {
    let mut rng = rand_pcg::Pcg64::seed_from_u64(3);
    for (w, h, cols, rows) in [
        (64, 32, 16, 8),
        (37, 19, 12, 12),
        (2, 1, 16, 8),
        (5, 3, 4, 2),
    ] {
        let map = EnvMap::constant(w, h, [1.0; 3]).unwrap();
        let s = ProductSampler::with_grid(&map, cols, rows);
        let inner = s.inner.as_ref().unwrap();
        for k in 0..60 {
            let n = {
                let u: Vec2 = Vec2::new(rng.random(), rng.random());
                dir_from_uv(u)
            };
            // Every fifth normal exactly at a pole or on the seam.
            let n = match k % 5 {
                0 => Vec3::Y,
                1 => -Vec3::Y,
                2 => dir_from_uv(Vec2::new(0.0, 0.4)),
                _ => n,
            };
            let wo = dir_from_uv(Vec2::new(rng.random(), rng.random()));
            let wo = if wo.dot(n) < 0.0 { -wo } else { wo };
            // Grazing: wo about 1 degree above the surface.
            let t = (wo - wo.dot(n) * n).normalize_or(n.any_orthonormal_vector());
            let grazing = (0.02 * n + t).normalize();
            for proxy in [
                Proxy::Cosine { normal: n },
                Proxy::conductor(n, wo, 0.05),
                Proxy::conductor(n, wo, 0.4),
                Proxy::conductor(n, n, 0.02),
                Proxy::conductor(n, grazing, 0.1),
            ] {
                for p in 0..inner.share.len() {
                    let b = ProductSampler::bound(inner, &proxy, p);
                    for j in 0..40 {
                        // The first four points are the patch's corners.
                        let d = if j < 4 {
                            patch_corner(inner, p, j, w, h)
                        } else {
                            in_patch(inner, p, &mut rng, w, h)
                        };
                        let v = proxy.eval(d);
                        assert!(
                            v <= b * (1.0 + 1e-5) + 1e-6,
                            "{w}x{h} patch {p}: proxy {v} > bound {b} ({proxy:?}, {d})"
                        );
                    }
                }
            }
        }
    }
}

/// Corner `j` (0..4) of patch `p`.
fn patch_corner(inner: &Inner, p: usize, j: usize, w: usize, h: usize) -> Vec3 {
    let (pr, pc) = (p / inner.cols, p % inner.cols);
    let u = inner.col_start[pc + (j & 1)] as f32 / w as f32;
    let v = inner.row_start[pr + (j >> 1)] as f32 / h as f32;
    dir_from_uv(Vec2::new(u, v))
}

/// The bounds' looseness: `sum_p pi_p B_p` against the same sum of each patch's largest proxy
/// value found by dense sampling (a constant map: `pi_p` is the patch's solid angle share). At
/// most a few times for the cosine and for lobes at normal and at grazing incidence: a loose
/// bound spreads the samples over patches where the BSDF is small.
#[test]
fn bounds_are_close_to_the_proxy_maximum() {
    let map = EnvMap::constant(256, 128, [1.0; 3]).unwrap();
    let s = ProductSampler::new(&map);
    let inner = s.inner.as_ref().unwrap();
    let mut rng = rand_pcg::Pcg64::seed_from_u64(11);
    let n = Vec3::new(0.3, 0.8, 0.5).normalize();
    let t = n.cross(Vec3::Y).normalize();
    let cases = [
        ("cosine", Proxy::Cosine { normal: n }, 1.6),
        ("ggx 0.3 normal incidence", Proxy::conductor(n, n, 0.3), 3.0),
        (
            "ggx 0.3 oblique",
            Proxy::conductor(n, (n + t).normalize(), 0.3),
            3.0,
        ),
        (
            "ggx 0.3 grazing",
            Proxy::conductor(n, (0.05 * n + t).normalize(), 0.3),
            4.0,
        ),
    ];
    for (label, proxy, most) in cases {
        let (mut bound, mut dense) = (0.0f64, 0.0f64);
        for p in 0..inner.share.len() {
            let b = ProductSampler::bound(inner, &proxy, p);
            let mut m = 0.0f32;
            for _ in 0..4000 {
                m = m.max(proxy.eval(in_patch(inner, p, &mut rng, 256, 128)));
            }
            bound += inner.share[p] * b as f64;
            dense += inner.share[p] * m as f64;
        }
        let ratio = bound / dense;
        eprintln!("{label}: bound / dense maximum {ratio:.3}");
        assert!(ratio >= 1.0 - 1e-6 && ratio <= most, "{label}: {ratio}");
    }
}

#[test]
fn the_density_is_positive_wherever_map_times_proxy_is() {
    let map = studio_map();
    let s = ProductSampler::new(&map);
    let dirs: Vec<Vec3> = uniform_points(20_000, 9)
        .iter()
        .map(|&u| dir_from_uv(u))
        .collect();
    for (_, n) in normals() {
        for (pl, proxy) in proxies(n) {
            let f = s.at(&proxy);
            for &d in &dirs {
                if proxy.eval(d) > 0.0 {
                    assert!(f.frame().pdf(&s, d) > 0.0, "{pl} {n} {d}");
                }
            }
        }
    }
}

#[test]
fn the_frame_free_density_is_the_frames_bit_for_bit() {
    let map = sun_map();
    let s = ProductSampler::new(&map);
    let u = uniform_points(2000, 4);
    for (_, n) in normals() {
        for (_, proxy) in proxies(n) {
            let f = s.at(&proxy);
            let out = f.sample(&u).unwrap();
            for (&d, &p) in out.dirs.iter().zip(&out.pdf) {
                assert_eq!(s.pdf_with(&proxy, f.frame().norm(), d), p);
            }
        }
    }
}

#[test]
fn without_a_shading_point_it_is_pc() {
    let map = studio_map();
    let s = ProductSampler::new(&map);
    let pc = PiecewiseConstant2D::new(&map);
    let dirs: Vec<Vec3> = uniform_points(5000, 2)
        .iter()
        .map(|&u| dir_from_uv(u))
        .collect();
    let (a, b) = (s.pdf(&dirs).unwrap(), pc.pdf(&dirs).unwrap());
    for (x, y) in a.iter().zip(&b) {
        assert!((x - y).abs() <= 1e-6 * y, "{x} {y}");
    }
    let r = check_sampler(&s, &config(40_000)).unwrap();
    assert!(r.passed(), "plain: {r}");
}

#[test]
fn the_cosine_product_moves_samples_above_the_surface() {
    // Under a near-uniform sky half the map-alone samples fall below a surface; the product's
    // share below it is only the patches that straddle the horizon.
    let map = overcast_map();
    let s = ProductSampler::new(&map);
    let n = Vec3::new(0.3, 0.8, 0.5).normalize();
    let u = uniform_points(20_000, 1);
    let below = |out: &crate::Samples| {
        out.dirs.iter().filter(|d| d.dot(n) <= 0.0).count() as f64 / u.len() as f64
    };
    let plain = below(&s.sample(&u).unwrap());
    let prod = below(&s.at(&Proxy::Cosine { normal: n }).sample(&u).unwrap());
    assert!(
        plain > 0.4 && prod < 0.15,
        "below: plain {plain}, product {prod}"
    );
}

#[test]
fn small_maps_and_maps_below_the_surface() {
    // 1x1, 2x1 and 3x2 maps (patches wider than the closed form allows).
    let cfg = CheckConfig {
        cols: 24,
        rows: 12,
        quad: Quadrature::fixed(1, 2),
        ..config(30_000)
    };
    for (w, h) in [(1, 1), (2, 1), (3, 2)] {
        let map = EnvMap::from_fn(w, h, |r, c| [1.0 + (r * 3 + c) as f32; 3]).unwrap();
        let s = ProductSampler::new(&map);
        let f = s.at(&Proxy::Cosine {
            normal: Vec3::new(0.2, 0.9, -0.3).normalize(),
        });
        let r = check_sampler(&f, &cfg).unwrap();
        assert!(r.passed(), "{w}x{h}: {r}");
    }
    // Light only in the lower half and a normal straight up: map x cosine is zero everywhere,
    // the frame falls back to the map alone (still a valid sampler).
    let map = EnvMap::from_fn(
        W,
        H,
        |r, _| if r >= H / 2 + 4 { [1.0; 3] } else { [0.0; 3] },
    )
    .unwrap();
    let s = ProductSampler::new(&map);
    let f = s.at(&Proxy::Cosine { normal: Vec3::Y });
    assert_eq!(f.frame().norm(), 0.0);
    let r = check_sampler(&f, &config(30_000)).unwrap();
    assert!(r.passed(), "below the surface: {r}");
    // A map without energy: uniform.
    let zero = EnvMap::constant(8, 4, [0.0; 3]).unwrap();
    let s = ProductSampler::new(&zero);
    assert!(s.is_fallback());
    let f = s.at(&Proxy::Cosine { normal: Vec3::Y });
    let smooth = CheckConfig {
        quad: Quadrature::default(),
        ..config(30_000)
    };
    let r = check_sampler(&f, &smooth).unwrap();
    assert!(r.passed(), "zero map: {r}");
}

#[test]
fn nan_inputs_and_odd_proxies_do_not_panic() {
    let map = sun_map();
    let s = ProductSampler::new(&map);
    for proxy in [
        Proxy::Cosine { normal: Vec3::NAN },
        Proxy::conductor(Vec3::Y, Vec3::Y, 0.0),
        Proxy::conductor(Vec3::Y, Vec3::X, 5.0),
        Proxy::Glossy {
            normal: Vec3::ZERO,
            wo: Vec3::ZERO,
            alpha: 0.1,
        },
        Proxy::Glossy {
            normal: Vec3::Y,
            wo: -Vec3::Y,
            alpha: 0.1,
        },
    ] {
        let f = s.at(&proxy);
        let out = f
            .sample(&[Vec2::NAN, Vec2::new(-1.0, 2.0), Vec2::ONE, Vec2::ZERO])
            .unwrap();
        for (d, p) in out.dirs.iter().zip(&out.pdf) {
            assert!(
                d.is_finite() && p.is_finite() && *p > 0.0,
                "{proxy:?}: {d} {p}"
            );
        }
    }
}

#[test]
fn the_flat_search_is_a_scan() {
    use crate::tabular::dist1d::PiecewiseConstant1D;
    // Zero-weight cells give repeated CDF values: the search must pass them as a scan does.
    let w: Vec<f64> = (0..41).map(|i| ((i * 7) % 5) as f64).collect();
    let d = PiecewiseConstant1D::new(&w);
    let cdf = d.cdf();
    let n = cdf.len() - 1;
    for k in 0..=2000 {
        let x = k as f64 / 2000.0;
        let scan = (0..n).rev().find(|&k| cdf[k] <= x).unwrap_or(0);
        assert_eq!(search_flat(cdf, n, x), scan, "{x}");
    }
}

/// `sample_batch` and `pdf_batch` give what each shading point's frame and `pdf_with` give
/// one at a time, bit for bit, with the points' own normalizations; also on a map below every
/// surface and at the corners of the unit square.
#[test]
fn a_batch_is_its_shading_points_one_by_one() {
    let mut rng = rand_pcg::Pcg64::seed_from_u64(5);
    for map in [sun_map(), studio_map()] {
        let s = ProductSampler::new(&map);
        let mut proxies = Vec::new();
        let mut u = Vec::new();
        for i in 0..300 {
            let n = dir_from_uv(Vec2::new(rng.random(), rng.random()));
            let wo = dir_from_uv(Vec2::new(rng.random(), rng.random()));
            let wo = if wo.dot(n) < 0.0 { -wo } else { wo };
            proxies.push(match i % 3 {
                0 => Proxy::Cosine { normal: n },
                1 => Proxy::conductor(n, wo, 0.05),
                _ => Proxy::conductor(n, wo, 0.3),
            });
            u.push(match i {
                0 => Vec2::ZERO,
                1 => Vec2::ONE,
                2 => Vec2::new(1.0, 0.0),
                _ => Vec2::new(rng.random(), rng.random()),
            });
        }
        let n = u.len();
        let (mut dirs, mut pdf, mut norms) = (vec![Vec3::ZERO; n], vec![0.0; n], vec![0.0; n]);
        let mut frame = s.new_frame();
        s.sample_batch(&mut frame, &proxies, &u, &mut dirs, &mut pdf, &mut norms)
            .unwrap();
        let mut one = s.new_frame();
        for i in 0..n {
            one.set(&s, &proxies[i]);
            let (d, p) = one.sample(&s, u[i]);
            assert_eq!(
                d.to_array().map(f32::to_bits),
                dirs[i].to_array().map(f32::to_bits)
            );
            assert_eq!(
                (p.to_bits(), one.norm().to_bits()),
                (pdf[i].to_bits(), norms[i].to_bits())
            );
            assert!(p > 0.0 && p.is_finite(), "{i}: {p}");
        }
        // The batch density is `pdf_with` one direction at a time, also of odd directions.
        dirs[3] = Vec3::ZERO;
        dirs[4] = Vec3::NAN;
        dirs[5] *= 3.0;
        dirs[6] = -dirs[7] * 0.5;
        let mut dens = vec![0.0; n];
        s.pdf_batch(&proxies, &norms, &dirs, &mut dens).unwrap();
        for i in 0..n {
            let p = s.pdf_with(&proxies[i], norms[i], dirs[i]);
            assert_eq!(p.to_bits(), dens[i].to_bits(), "{i}: {p} {}", dens[i]);
        }
        assert_eq!((dens[3], dens[4]), (0.0, 0.0));
        assert!(
            (dens[5] / pdf[5] - 1.0).abs() < 1e-5,
            "{} {}",
            dens[5],
            pdf[5]
        );
    }
}
