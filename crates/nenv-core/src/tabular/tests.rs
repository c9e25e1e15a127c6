//! Tests of the tabular samplers on synthetic maps (real maps: `tests/tabular_maps.rs`).

use super::*;
use crate::stats::{
    check_sampler, integrate_pdf_over_sphere, uniform_points, valid_sample, CheckConfig, Quadrature,
};
use crate::{EnvMap, EnvSampler, UniformSphere};
use rand::{Rng, SeedableRng};

/// Number of chi-square tests in this file, for the Sidak correction.
const CHI2_TESTS: usize = 3 * 15;
const ALPHA: f64 = 0.01;

fn both(map: &EnvMap) -> [(Box<dyn EnvSampler>, bool); 2] {
    let pc = PiecewiseConstant2D::new(map);
    let hier = Hierarchical2D::new(map);
    let (fp, fh) = (pc.is_fallback(), hier.is_fallback());
    [(Box::new(pc), fp), (Box::new(hier), fh)]
}

/// Every tabular sampler of a map, and whether it fell back to uniform sampling.
fn all(map: &EnvMap) -> Vec<(Box<dyn EnvSampler>, bool)> {
    let alias = Alias2D::new(map);
    let fa = alias.is_fallback();
    let mut v: Vec<(Box<dyn EnvSampler>, bool)> = both(map).into_iter().collect();
    v.push((Box::new(alias), fa));
    v
}

/// Grid and quadrature for the chi-square test and the integral, exact for densities that are
/// constant per pixel: small maps get a multiple of their resolution (cell lines include the pixel
/// edges), maps larger than `cols x rows` a divisor of it with one midpoint per pixel.
fn grid_for(map: &EnvMap, cols: usize, rows: usize) -> (usize, usize, Quadrature) {
    let (w, h) = (map.width(), map.height());
    if w >= cols && h >= rows && w % cols == 0 && h % rows == 0 && w / cols == h / rows {
        let sub = w / cols;
        (cols, rows, Quadrature::fixed(sub, 1))
    } else {
        let (c, r) = (w * cols.div_ceil(w), h * rows.div_ceil(h));
        (c, r, Quadrature::fixed(1, 2))
    }
}

/// Every property of the sampler contract (`stats::check_sampler`), on one map, for every
/// tabular sampler.
fn check_map(label: &str, map: &EnvMap, expect_fallback: bool, chi2_samples: usize) {
    let (cols, rows, quad) = grid_for(map, 64, 32);
    for (s, fallback) in all(map) {
        let name = format!("{label}/{}", s.name());
        assert_eq!(fallback, expect_fallback, "{name}: fallback");
        let cfg = CheckConfig {
            cols,
            rows,
            quad,
            chi2_samples,
            seed: 11,
            alpha: ALPHA,
            tests: CHI2_TESTS,
            ..CheckConfig::default()
        };
        let r = check_sampler(s.as_ref(), &cfg).unwrap();
        assert!(r.passed(), "{name}: {r}");
    }
}

fn random_map(w: usize, h: usize, seed: u64, log10_range: f32) -> EnvMap {
    let mut rng = rand_pcg::Pcg64::seed_from_u64(seed);
    EnvMap::from_fn(w, h, |_, _| {
        let e = log10_range * (rng.random::<f32>() - 0.5);
        let v = 10f32.powf(e);
        [v, v * rng.random::<f32>(), v]
    })
    .unwrap()
}

fn one_bright(w: usize, h: usize, row: usize, col: usize, background: f32) -> EnvMap {
    EnvMap::from_fn(w, h, |r, c| {
        if (r, c) == (row, col) {
            [1000.0; 3]
        } else {
            [background; 3]
        }
    })
    .unwrap()
}

#[test]
fn tiny_maps() {
    check_map(
        "1x1",
        &EnvMap::constant(1, 1, [1.0; 3]).unwrap(),
        false,
        50_000,
    );
    let m = EnvMap::new(2, 1, vec![[1.0; 3], [3.0; 3]]).unwrap();
    check_map("2x1", &m, false, 50_000);
    check_map("3x2", &random_map(3, 2, 3, 2.0), false, 50_000);
}

#[test]
fn odd_and_power_of_two_sizes() {
    check_map("7x5", &random_map(7, 5, 5, 3.0), false, 50_000);
    check_map("64x32", &random_map(64, 32, 6, 4.0), false, 100_000);
}

#[test]
fn one_bright_pixel_anywhere() {
    check_map("bright", &one_bright(16, 8, 3, 5, 0.0), false, 50_000);
    check_map("bright+bg", &one_bright(16, 8, 5, 9, 1e-2), false, 50_000);
    check_map("seam u=0", &one_bright(16, 8, 4, 0, 0.0), false, 50_000);
    check_map("seam u=1", &one_bright(16, 8, 4, 15, 1e-3), false, 50_000);
    check_map("north pole", &one_bright(16, 8, 0, 3, 0.0), false, 50_000);
    check_map("south pole", &one_bright(16, 8, 7, 12, 1e-3), false, 50_000);
}

#[test]
fn huge_dynamic_range() {
    // Luminance spread over 1e30 (1e-15 .. 1e15), and a map of 1 with one pixel of 1e30.
    check_map("1e30 range", &random_map(32, 16, 8, 30.0), false, 100_000);
    let mut m = EnvMap::constant(32, 16, [1.0; 3]).unwrap();
    m.set(9, 20, [1e30; 3]);
    check_map("1e30 pixel", &m, false, 50_000);
}

#[test]
fn all_zero_map_falls_back_to_uniform() {
    let m = EnvMap::constant(8, 4, [0.0; 3]).unwrap();
    check_map("zero", &m, true, 50_000);
    // Non-finite pixels weigh nothing either.
    let m = EnvMap::constant(4, 2, [f32::NAN, f32::INFINITY, -1.0]).unwrap();
    for (s, fallback) in all(&m) {
        assert!(fallback);
        let p = s.pdf(&[Vec3::X]).unwrap()[0];
        assert_eq!(p, UniformSphere.pdf(&[Vec3::X]).unwrap()[0]);
    }
}

#[test]
fn nan_and_inf_inputs_do_not_panic() {
    let map = random_map(9, 4, 1, 2.0);
    let zero = EnvMap::constant(2, 1, [0.0; 3]).unwrap();
    for m in [&map, &zero] {
        for (s, _) in all(m) {
            let u = [
                Vec2::new(f32::NAN, 0.5),
                Vec2::new(0.5, f32::NAN),
                Vec2::new(f32::INFINITY, f32::NEG_INFINITY),
                Vec2::new(-3.0, 7.0),
            ];
            let out = s.sample(&u).unwrap();
            for (d, p) in out.dirs.iter().zip(&out.pdf) {
                assert!(valid_sample(*d, *p), "{}: {d} {p}", s.name());
            }
            let dirs = [
                Vec3::NAN,
                Vec3::new(f32::INFINITY, 0.0, 0.0),
                Vec3::ZERO,
                Vec3::new(0.0, 1e-30, 0.0),
                Vec3::new(3.0, -4.0, 0.0),
            ];
            let p = s.pdf(&dirs).unwrap();
            assert_eq!(&p[..3], &[0.0, 0.0, 0.0], "{}", s.name());
            assert!(p[3] > 0.0 && p[3].is_finite() && p[4] > 0.0 && p[4].is_finite());
            if s.is_invertible() {
                let inv = s.invert(&dirs).unwrap();
                // No preimage for a direction without density; a preimage for every other.
                assert_eq!(&inv[..3], &[None, None, None], "{}", s.name());
                assert!(inv[3..].iter().all(|q| q.is_some_and(|q| q.is_finite())));
            } else {
                assert!(s.invert(&dirs).is_err(), "{}", s.name());
            }
        }
    }
}

#[test]
fn boundaries_between_zero_and_bright_pixels_never_leak() {
    // Alternating zero and bright columns and rows: every pixel edge borders a zero pixel.
    let map = EnvMap::from_fn(12, 6, |r, c| {
        if (r + c) % 2 == 0 {
            [1.0 + c as f32; 3]
        } else {
            [0.0; 3]
        }
    })
    .unwrap();
    // Points exactly on, and one ulp around, the CDF knots of both samplers.
    let mut u = Vec::new();
    for i in 0..=240 {
        let x = i as f32 / 240.0;
        for x in [
            x,
            f32::from_bits(x.to_bits().saturating_sub(1)),
            x.next_up_or(x),
        ] {
            for j in 0..=60 {
                u.push(Vec2::new(x.clamp(0.0, 1.0), j as f32 / 60.0));
            }
        }
    }
    for (s, _) in all(&map) {
        let out = s.sample(&u).unwrap();
        let pdf = s.pdf(&out.dirs).unwrap();
        for ((d, p), q) in out.dirs.iter().zip(&out.pdf).zip(&pdf) {
            assert!(valid_sample(*d, *p), "{}", s.name());
            assert_eq!(p.to_bits(), q.to_bits(), "{}", s.name());
        }
    }
}

trait NextUp {
    fn next_up_or(self, fallback: f32) -> f32;
}
impl NextUp for f32 {
    fn next_up_or(self, fallback: f32) -> f32 {
        if self >= 1.0 {
            fallback
        } else {
            f32::from_bits(self.to_bits() + 1)
        }
    }
}

#[test]
fn both_samplers_share_one_density() {
    let map = random_map(13, 7, 4, 6.0);
    let [(a, _), (b, _)] = both(&map);
    let c = Alias2D::new(&map);
    let dirs = UniformSphere.sample(&uniform_points(5000, 3)).unwrap().dirs;
    assert_eq!(a.pdf(&dirs).unwrap(), b.pdf(&dirs).unwrap());
    assert_eq!(a.pdf(&dirs).unwrap(), c.pdf(&dirs).unwrap());
    // One midpoint per pixel is exact for this density.
    for s in [&a, &b] {
        let total = integrate_pdf_over_sphere(s.as_ref(), 13, 7, 1).unwrap();
        assert!((total - 1.0).abs() < 1e-6, "{total}");
    }
}

#[test]
fn pdf_is_proportional_to_luminance_times_sin_ratio() {
    // pdf_uv of a pixel is W H w / sum(w); check one pixel of a 4x2 map by hand.
    let map = EnvMap::from_fn(4, 2, |r, c| [(1 + r * 4 + c) as f32; 3]).unwrap();
    let w = map.sampling_weights();
    let total: f64 = w.iter().sum();
    let s = PiecewiseConstant2D::new(&map);
    let uv = Vec2::new(0.6, 0.7); // pixel (1, 2)
    let d = crate::equirect::dir_from_uv(uv);
    let want = crate::equirect::pdf_omega_from_uv(
        (8.0 * w[6] / total) as f32,
        crate::equirect::sin_theta(d),
    );
    assert_eq!(s.pdf(&[d]).unwrap()[0], want);
}

#[test]
fn hierarchical_pads_to_powers_of_two() {
    for (w, h, levels) in [
        (1, 1, 1),
        (2, 1, 2),
        (3, 2, 3),
        (1024, 512, 11),
        (1000, 3, 11),
    ] {
        let m = EnvMap::constant(w, h, [1.0; 3]).unwrap();
        let s = Hierarchical2D::new(&m);
        assert_eq!(s.levels(), levels, "{w}x{h}");
        let pc = PiecewiseConstant2D::new(&m);
        let alias = Alias2D::new(&m);
        assert!(s.memory_bytes() > 0 && pc.memory_bytes() > 0 && alias.memory_bytes() > 0);
    }
}

#[test]
fn large_map_round_trip() {
    // A 1024x512 sky: gradient plus a small sun, as the real maps (tests/ has those).
    let map = EnvMap::from_fn(1024, 512, |r, c| {
        let sun = if (100..104).contains(&r) && (700..706).contains(&c) {
            5e4
        } else {
            0.0
        };
        let sky = 0.2 + (r as f32 / 512.0) + 0.1 * ((c as f32) * 0.01).sin();
        [sky + sun, sky + sun, sky * 1.3 + sun]
    })
    .unwrap();
    check_map("sky1k", &map, false, 200_000);
}

#[test]
fn round_trip_error_is_far_below_the_safe_margin() {
    // Where `place` skips its check (farther than SAFE_UV from the edges of the unit square),
    // uv -> direction -> uv must stay well within SAFE_UV, near the poles and the seam too.
    use crate::equirect::{dir_from_uv, uv_from_dir};
    let mut rng = rand_pcg::Pcg64::seed_from_u64(99);
    let lo = SAFE_UV as f32;
    let mut worst = 0.0f32;
    for k in 0..300_000 {
        let mut t = || rng.random::<f32>();
        let v = match k % 3 {
            0 => lo + t() * (1.0 - 2.0 * lo),
            1 => lo * (1.0 + 1e3 * t() * t() * t()),
            _ => 1.0 - lo * (1.0 + 1e3 * t() * t() * t()),
        };
        let u = if k % 5 == 0 {
            1.0 - lo * (1.0 + t())
        } else {
            lo + t() * (1.0 - 2.0 * lo)
        };
        let uv = Vec2::new(u, v);
        let back = uv_from_dir(dir_from_uv(uv));
        let du = (back.x - uv.x).abs();
        let err = du.min(1.0 - du).max((back.y - uv.y).abs());
        worst = worst.max(err);
    }
    assert!(worst < lo / 10.0, "round-trip error {worst}");
}

#[test]
fn fast_round_trip_is_far_below_the_edge_margin() {
    // What the boundary rule of `sample` relies on: uv -> direction -> uv -> pixel through the
    // f32 conversions moves a point by less than EDGE_UV / 4 (near the poles and the seam too,
    // and with the rounding of u * W of the widest maps).
    use crate::equirect::fast::{dir_from_uv, locate};
    let mut rng = rand_pcg::Pcg64::seed_from_u64(98);
    let lo = EDGE_UV as f32;
    let mut worst = 0.0f64;
    for k in 0..400_000 {
        let mut t = || rng.random::<f32>();
        let v = match k % 3 {
            0 => lo + t() * (1.0 - 2.0 * lo),
            1 => lo * (1.0 + 1e4 * t() * t() * t()),
            _ => 1.0 - lo * (1.0 + 1e4 * t() * t() * t()),
        };
        let u = if k % 5 == 0 {
            1.0 - lo * (1.0 + t())
        } else {
            lo + t() * (1.0 - 2.0 * lo)
        };
        let (x, y, z) = dir_from_uv(u, v);
        let (bu, bv, _) = locate(x, y, z).unwrap();
        // The pixel lookup multiplies by the width in f32: include that rounding at W = 8192.
        let w = 8192.0f32;
        let du = ((bu * w) as f64 / w as f64 - u as f64).abs();
        let err = du.min(1.0 - du).max((bv as f64 - v as f64).abs());
        worst = worst.max(err);
    }
    assert!(worst < EDGE_UV / 4.0, "round-trip error {worst}");
}

#[test]
fn unit_chunks_give_the_per_lane_densities_bit_for_bit() {
    // `pdf` takes the unit path for a whole chunk when every direction of it is unit length; the
    // densities must be those of the per-lane rule (`PixelTable::lookup`, which `sample`'s
    // boundary rule and `invert` use), bit for bit, for every mix and every alignment of the
    // batch. Zero-weight pixels next to bright ones, so that a wrong pixel shows.
    use crate::equirect::fast::{edge_directions, mixed_directions};
    let (w, h) = (37, 19);
    let map = EnvMap::from_fn(w, h, |r, c| {
        if (r * w + c) % 5 == 0 {
            [0.0; 3]
        } else {
            [1.0 + ((r * 7 + c * 3) % 11) as f32 * 100.0; 3]
        }
    })
    .unwrap();
    let dirs = mixed_directions(&edge_directions(w, h));
    let s = PiecewiseConstant2D::new(&map);
    let (table, _) = s.inner.as_ref().unwrap();
    let want: Vec<u32> = dirs
        .iter()
        .map(|d| table.lookup(d.x, d.y, d.z).1.to_bits())
        .collect();
    assert!(want.contains(&0) && want.iter().any(|&p| p > 0));
    for start in [0, 1, 7, 63, 64, 100] {
        for len in [dirs.len() - start, 625, 64, 5, 1] {
            let end = (start + len).min(dirs.len());
            let batch = &dirs[start..end];
            let mut got = vec![-1.0f32; batch.len()];
            s.pdf_into(batch, &mut got).unwrap();
            for (i, g) in got.iter().enumerate() {
                assert_eq!(g.to_bits(), want[start + i], "{} at {start}+{i}", batch[i]);
            }
        }
    }
    // And `sample` still returns exactly the density `pdf` gives its direction, through the
    // unit path of its placement, for points near the same edges.
    let u: Vec<Vec2> = edge_directions(w, h)
        .iter()
        .map(|d| crate::equirect::uv_from_dir(*d).clamp(Vec2::ZERO, Vec2::ONE))
        .collect();
    for s in all(&map).iter().map(|(s, _)| s) {
        let out = s.sample(&u).unwrap();
        let pdf = s.pdf(&out.dirs).unwrap();
        for (d, (p, q)) in out.dirs.iter().zip(out.pdf.iter().zip(&pdf)) {
            assert_eq!(p.to_bits(), q.to_bits(), "{}: {d}", s.name());
            assert!(*p > 0.0, "{}: {d} in a zero-weight pixel", s.name());
        }
    }
}
