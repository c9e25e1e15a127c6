//! The rational-quadratic spline of the flow's couplings, fused: for each point, its network's
//! raw outputs become knots, the bin is found, and the spline (or its inverse) and its
//! log-derivative are evaluated in one pass. A circular spline (the coupling that moves the
//! azimuth u) is the same map with `K` derivative parameters and `d_K = d_0`, so the density is
//! continuous across u = 0 = 1.
//!
//! The arithmetic follows `train_py/nenv_train/spline.py` step by step (the same clamps, the
//! same root formula of the inverse, knots as cumulative sums with the first and last exactly 0
//! and 1, a point on a knot in the bin to its right). Clamps keep NaN, as the graphs' `Clip`
//! does, so a model that computes NaN is reported (see [`super`]) rather than turned into a
//! plausible number.
//!
//! Precision: the graphs run the spline in float64 because a knot near 1, a cumulative sum,
//! keeps only a few digits of a narrow bin's width in float32. Here the work per bin (the two
//! softmaxes, `2K` exponentials per point, most of the spline's time) is float32: twice the
//! lanes of float64 and a polynomial of half the degree. Each knot is held as an unevaluated
//! sum of two float32 (`hi + lo`: the running sum compensated by TwoSum, then normalized by the
//! total; see [`fill_knots`]), which is exact as a float64; the work per point (the chosen bin,
//! the map or its inverse) is float64 as in the graphs, with its two logarithms in float32.
//! Against the float64 graphs this moves `log p` by a few 1e-6 at most (docs/benchmarks.md,
//! "Flow arithmetic"), inside every shipped model's golden tolerance.

use super::kernels::{exp_neg_f32, ln_f32};
use multiversion::{multiversion, target::selected_target};

/// Floors of the spline's bin widths, heights and knot derivatives (from the manifest).
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) struct Mins {
    pub width: f32,
    pub height: f32,
    pub derivative: f32,
}

const TINY: f32 = 1e-30;

/// Clamp to [0, 1]; NaN stays NaN.
#[inline(always)]
fn clamp01(x: f32) -> f32 {
    x.clamp(0.0, 1.0)
}

#[inline(always)]
fn at_least(x: f32, lo: f32) -> f32 {
    if x < lo {
        lo
    } else {
        x
    }
}

/// Raw parameters of one spline of `k` bins: widths, heights, and `K + 1` derivatives (`K` for a
/// circular spline).
pub(crate) fn n_params(k: usize, circular: bool) -> usize {
    3 * k + usize::from(!circular)
}

/// Which way a spline is evaluated: `y = s(x)` (densities) or `x = s^-1(y)` (sampling).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum Direction {
    Forward,
    Inverse,
}

/// Fused multiply-adds of `exp_neg_f32` (3 for the reduction, 6 for the polynomial) and of
/// `ln_f32` (8 for the polynomial, 3 to assemble).
const EXP_FMA: u64 = 9;
const LN_FMA: u64 = 11;

/// Multiply-adds of one point's spline of `k` bins as [`forward_batch`] and [`inverse_batch`]
/// compute it: the `2k` exponentials of the two softmaxes and their `2k` scaled sizes, the two
/// knot derivatives' softplus (`exp` and `ln`), the map and its log-derivative (two `ln`), each
/// multiply that feeds an add counted once.
pub(crate) fn fma_per_point(k: usize, dir: Direction) -> u64 {
    let k = k as u64;
    let softmax = 2 * k * (EXP_FMA + 1);
    let derivatives = 2 * (EXP_FMA + LN_FMA);
    let map = match dir {
        // theta, den, y, num (float64): 8 multiply-adds.
        Direction::Forward => 8,
        // a, b, c, disc, theta, x, den, num (float64): 13.
        Direction::Inverse => 13,
    };
    softmax + derivatives + map + 2 * LN_FMA
}

/// Points evaluated together: every loop over a bin runs across this many points at once (two
/// AVX-512 registers of float32), so the knots' running sums are one dependency chain per group.
pub(crate) const LANES: usize = 32;

type Lanes = [f32; LANES];

/// `a + b` as `s + e` exactly (Knuth's TwoSum, no precondition on the magnitudes).
#[inline(always)]
fn two_sum(a: f32, b: f32) -> (f32, f32) {
    let s = a + b;
    let bb = s - a;
    let e = (a - (s - bb)) + (b - bb);
    (s, e)
}

/// The `K + 1` knots of one axis for the `LANES` points `i0..i0 + LANES` of a feature-major
/// parameter block (`raw` row `j` is raw size `j` of every point, rows `n` long): a softmax
/// floored at `min`, summed up, the first knot 0 and the last 1. Each knot is `hi + lo`: the
/// running sum is compensated (TwoSum), then divided by the sum of all sizes (in two parts), so
/// that the float32 rounding of the sizes moves a knot at `x` by about `1e-7 min(x, 1 - x)`
/// rather than `1e-7`, which for a bin 1e-3 wide at either end is the difference between a
/// log-density good to 1e-6 and one off by 1e-2.
#[inline(always)]
fn fill_knots<const FMA: bool>(
    raw: &[f32],
    n: usize,
    i0: usize,
    k: usize,
    min: f32,
    hi: &mut [Lanes],
    lo: &mut [Lanes],
) {
    let (hi, lo) = (&mut hi[..k + 1], &mut lo[..k + 1]);
    // As arrays, so the loops over lanes carry no bounds checks (and vectorize).
    let row = |j: usize| -> &[f32; LANES] {
        let s = j * n + i0;
        raw[s..s + LANES]
            .try_into()
            .expect("a whole group of lanes")
    };
    let mut max = [f32::NEG_INFINITY; LANES];
    for j in 0..k {
        let r = row(j);
        for l in 0..LANES {
            max[l] = if r[l] > max[l] { r[l] } else { max[l] };
        }
    }
    // e_j = exp(r_j - max), kept in hi[1..] until the sums below overwrite them.
    let mut total = [0.0f32; LANES];
    for j in 0..k {
        let r = row(j);
        let e = &mut hi[j + 1];
        for l in 0..LANES {
            e[l] = exp_neg_f32::<FMA>(r[l] - max[l]);
            total[l] += e[l];
        }
    }
    let mut scale = [0.0f32; LANES];
    for l in 0..LANES {
        scale[l] = (1.0 - min * k as f32) / total[l];
    }
    // Running sums of the sizes: hi the rounded sum, lo the rounding errors summed.
    let (mut acc, mut err) = ([0.0f32; LANES], [0.0f32; LANES]);
    hi[0] = [0.0; LANES];
    lo[0] = [0.0; LANES];
    for (h, o) in hi[1..].iter_mut().zip(lo[1..].iter_mut()) {
        for l in 0..LANES {
            let size = if FMA {
                scale[l].mul_add(h[l], min)
            } else {
                scale[l] * h[l] + min
            };
            let (s, e) = two_sum(acc[l], size);
            acc[l] = s;
            err[l] += e;
            h[l] = s;
            o[l] = err[l];
        }
    }
    // Divided by the total T (hi[k] + lo[k], 1 up to the sizes' rounding): q = hi / T_hi
    // rounded, its remainder hi - q T_hi exactly (a fused multiply-add; in float64 without
    // one), then the low parts.
    let (t_hi, t_lo) = (hi[k], lo[k]);
    for (h, o) in hi[1..k].iter_mut().zip(lo[1..k].iter_mut()) {
        for l in 0..LANES {
            let inv = 1.0 / t_hi[l];
            let q = h[l] * inv;
            let rem = if FMA {
                (-q).mul_add(t_hi[l], h[l])
            } else {
                (h[l] as f64 - q as f64 * t_hi[l] as f64) as f32
            };
            o[l] = (rem + (o[l] - q * t_lo[l])) * inv;
            h[l] = q;
        }
    }
    hi[k] = [1.0; LANES];
    lo[k] = [0.0; LANES];
}

/// For each lane, the bin of `t[l]` among `knots` (`K + 1`): the number of interior knots
/// `<= t`, at most `K - 1`.
#[inline(always)]
fn bins(t: &Lanes, knots: &[Lanes], k: usize) -> [u32; LANES] {
    let mut n = [0u32; LANES];
    for kj in &knots[1..k] {
        for l in 0..LANES {
            n[l] = n[l].wrapping_add((t[l] >= kj[l]) as u32);
        }
    }
    let mut idx = [0u32; LANES];
    for l in 0..LANES {
        idx[l] = n[l].min(k as u32 - 1);
    }
    idx
}

/// Knot derivative from its raw value: `min + softplus(raw)`, softplus written as the graphs
/// write it (`relu(r) + log(1 + exp(-|r|))`).
#[inline(always)]
fn derivative<const FMA: bool>(r: f32, min: f32) -> f32 {
    min + (if r < 0.0 { 0.0 } else { r }) + ln_f32::<FMA>(1.0 + exp_neg_f32::<FMA>(-r.abs()))
}

/// `log |dy/dx|` of a bin (the graphs' formula) from float64 operands; the logarithms in
/// float32 (their arguments are positive and rounded once, so each is good to about 1e-7).
#[inline(always)]
fn log_derivative<const FMA: bool>(
    s: f64,
    d0: f64,
    d1: f64,
    theta: f64,
    one_m: f64,
    den: f64,
) -> f32 {
    let num = s * s * (d1 * theta * theta + 2.0 * s * theta * one_m + d0 * one_m * one_m);
    let lnum = ln_f32::<FMA>(at_least(num as f32, TINY));
    let lden = ln_f32::<FMA>(at_least(den as f32, TINY));
    lnum - 2.0 * lden
}

/// One bin of the spline, in float64: its left knot and width in x and y, its end derivatives
/// and slope.
struct Bin {
    x0: f64,
    w: f64,
    y0: f64,
    h: f64,
    d0: f64,
    d1: f64,
    s: f64,
}

/// Working memory of the spline: the knots in x and y of one group of lanes.
pub(crate) struct Knots {
    x: [Vec<Lanes>; 2],
    y: [Vec<Lanes>; 2],
}

impl Knots {
    pub fn new(bins: usize) -> Knots {
        let v = || vec![[0.0; LANES]; bins + 1];
        Knots {
            x: [v(), v()],
            y: [v(), v()],
        }
    }
}

#[inline(always)]
fn clamp01_f64(x: f64) -> f64 {
    x.clamp(0.0, 1.0)
}

/// `y = s(x)` and `log |dy/dx|` in bin `b` (float64, as the graphs).
#[inline(always)]
fn forward_in<const FMA: bool>(x: f64, b: &Bin) -> (f32, f32) {
    let theta = clamp01_f64((x - b.x0) / b.w);
    let one_m = 1.0 - theta;
    let t1m = theta * one_m;
    let den = b.s + (b.d0 + b.d1 - 2.0 * b.s) * t1m;
    let y = clamp01_f64(b.y0 + b.h * (b.s * theta * theta + b.d0 * t1m) / den);
    let ld = log_derivative::<FMA>(b.s, b.d0, b.d1, theta, one_m, den);
    (y as f32, ld)
}

/// `x = s^-1(y)` and `log |dx/dy|` in bin `b` (float64, as the graphs).
#[inline(always)]
fn inverse_in<const FMA: bool>(y: f64, b: &Bin) -> (f32, f32) {
    let dy = y - b.y0;
    let dsum = b.d0 + b.d1 - 2.0 * b.s;
    let a = b.h * (b.s - b.d0) + dy * dsum;
    let bb = b.h * b.d0 - dy * dsum;
    let c = -b.s * dy;
    let disc = (bb * bb - 4.0 * a * c).max(0.0);
    let root_den = -bb - disc.sqrt();
    let root_den = if root_den > -TINY as f64 {
        -TINY as f64
    } else {
        root_den
    };
    let theta = clamp01_f64(2.0 * c / root_den);
    let x = clamp01_f64(b.x0 + theta * b.w);
    let one_m = 1.0 - theta;
    let den = b.s + dsum * theta * one_m;
    let ld = -log_derivative::<FMA>(b.s, b.d0, b.d1, theta, one_m, den);
    (x as f32, ld)
}

/// Knots of both axes for each group of `LANES` points, then each point's bin and spline.
/// `params` is feature-major, `[3K + 1, n]` (`[3K, n]` when `circular`) with `n` a multiple of
/// `LANES`; `moved` and `logdet` hold `n` values (points past the real batch are padding,
/// computed and ignored).
#[inline(always)]
fn spline_batch<const FMA: bool>(
    inverse: bool,
    circular: bool,
    moved: &mut [f32],
    logdet: &mut [f32],
    params: &[f32],
    mins: &Mins,
    knots: &mut Knots,
) {
    let k = knots.x[0].len() - 1;
    let n = moved.len();
    debug_assert!(n.is_multiple_of(LANES) && params.len() >= n_params(k, circular) * n);
    // The derivative row of knot j (a circular spline's last knot is its first).
    let d_row = |j: usize| if circular && j == k { 0 } else { j };
    let (rw, rest) = params.split_at(k * n);
    let (rh, rd) = rest.split_at(k * n);
    let Knots {
        x: [xh, xl],
        y: [yh, yl],
    } = knots;
    for i0 in (0..n).step_by(LANES) {
        fill_knots::<FMA>(rw, n, i0, k, mins.width, xh, xl);
        fill_knots::<FMA>(rh, n, i0, k, mins.height, yh, yl);
        let mut t = [0.0f32; LANES];
        let m: &[f32; LANES] = moved[i0..i0 + LANES].try_into().expect("whole groups");
        for l in 0..LANES {
            t[l] = clamp01(m[l]);
        }
        let idx = bins(&t, if inverse { yh } else { xh }, k);
        // Each lane's bin gathered (loads only), then the spline of all lanes at once (a loop
        // without calls or branches, which the compiler vectorizes).
        let mut g = [[0.0f32; LANES]; 10];
        for l in 0..LANES {
            let (j, i) = (idx[l] as usize, i0 + l);
            g[0][l] = xh[j][l];
            g[1][l] = xl[j][l];
            g[2][l] = xh[j + 1][l];
            g[3][l] = xl[j + 1][l];
            g[4][l] = yh[j][l];
            g[5][l] = yl[j][l];
            g[6][l] = yh[j + 1][l];
            g[7][l] = yl[j + 1][l];
            g[8][l] = rd[d_row(j) * n + i];
            g[9][l] = rd[d_row(j + 1) * n + i];
        }
        let (mut v, mut ld) = ([0.0f32; LANES], [0.0f32; LANES]);
        for l in 0..LANES {
            // The point's own bin in float64 (a few operations per point, against the
            // softmaxes' hundreds): each two-part knot is exact as a float64, sizes are
            // differences of knots (as the graphs take them).
            let k2 = |hi: f32, lo: f32| hi as f64 + lo as f64;
            let (x0, x1) = (k2(g[0][l], g[1][l]), k2(g[2][l], g[3][l]));
            let (y0, y1) = (k2(g[4][l], g[5][l]), k2(g[6][l], g[7][l]));
            let (w, h) = (x1 - x0, y1 - y0);
            let b = Bin {
                x0,
                w,
                y0,
                h,
                d0: derivative::<FMA>(g[8][l], mins.derivative) as f64,
                d1: derivative::<FMA>(g[9][l], mins.derivative) as f64,
                s: h / w,
            };
            (v[l], ld[l]) = if inverse {
                inverse_in::<FMA>(t[l] as f64, &b)
            } else {
                forward_in::<FMA>(t[l] as f64, &b)
            };
        }
        moved[i0..i0 + LANES].copy_from_slice(&v);
        for (o, d) in logdet[i0..i0 + LANES].iter_mut().zip(&ld) {
            *o += d;
        }
    }
}

#[multiversion(targets(
    "x86_64+avx512f+avx512bw+avx512vl+avx512dq+avx2+fma+bmi1+bmi2+lzcnt+popcnt",
    "x86_64+avx2+fma+bmi1+bmi2+lzcnt+popcnt",
))]
pub(crate) fn forward_batch(
    circular: bool,
    moved: &mut [f32],
    logdet: &mut [f32],
    params: &[f32],
    mins: &Mins,
    knots: &mut Knots,
) {
    // Each point's coordinate replaced by the spline of it; its log-derivative added (in
    // float32, as the graphs add them).
    if selected_target!().supports_feature_str("fma") {
        spline_batch::<true>(false, circular, moved, logdet, params, mins, knots)
    } else {
        spline_batch::<false>(false, circular, moved, logdet, params, mins, knots)
    }
}

#[multiversion(targets(
    "x86_64+avx512f+avx512bw+avx512vl+avx512dq+avx2+fma+bmi1+bmi2+lzcnt+popcnt",
    "x86_64+avx2+fma+bmi1+bmi2+lzcnt+popcnt",
))]
pub(crate) fn inverse_batch(
    circular: bool,
    moved: &mut [f32],
    logdet: &mut [f32],
    params: &[f32],
    mins: &Mins,
    knots: &mut Knots,
) {
    if selected_target!().supports_feature_str("fma") {
        spline_batch::<true>(true, circular, moved, logdet, params, mins, knots)
    } else {
        spline_batch::<false>(true, circular, moved, logdet, params, mins, knots)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const MINS: Mins = Mins {
        width: 1e-3,
        height: 1e-3,
        derivative: 1e-3,
    };

    fn params(k: usize, seed: u32) -> Vec<f32> {
        let mut s = seed;
        (0..3 * k + 1)
            .map(|_| {
                s = s.wrapping_mul(1_664_525).wrapping_add(1_013_904_223);
                ((s >> 8) as f32 / (1u32 << 24) as f32 - 0.5) * 6.0
            })
            .collect()
    }

    /// The spline of one point (`p` its raw parameters), through the batch code: the point
    /// repeated over one group of lanes.
    fn one(inverse: bool, x: f32, p: &[f32], k: usize) -> (f32, f32) {
        one_of(inverse, p.len() == 3 * k, x, p, k)
    }

    fn one_of(inverse: bool, circular: bool, x: f32, p: &[f32], k: usize) -> (f32, f32) {
        let n = LANES;
        let fm: Vec<f32> = p.iter().flat_map(|&v| [v; LANES]).collect();
        let mut moved = vec![x; n];
        let mut ld = vec![0.0; n];
        let mut knots = Knots::new(k);
        if inverse {
            inverse_batch(circular, &mut moved, &mut ld, &fm, &MINS, &mut knots);
        } else {
            forward_batch(circular, &mut moved, &mut ld, &fm, &MINS, &mut knots);
        }
        assert!(moved.iter().all(|&m| m.to_bits() == moved[0].to_bits()));
        (moved[0], ld[0])
    }

    #[test]
    fn inverse_undoes_forward_and_log_derivatives_cancel() {
        let k = 16;
        for seed in 0..20 {
            let p = params(k, seed);
            for i in 0..=100 {
                let x = i as f32 / 100.0;
                let (y, ld) = one(false, x, &p, k);
                assert!((0.0..=1.0).contains(&y) && ld.is_finite());
                let (x2, ld2) = one(true, y, &p, k);
                // y is rounded to float32 (6e-8 near 1): x comes back within that times dx/dy.
                let tol = 1e-6 + 1.2e-7 * (-ld as f64).exp() as f32;
                assert!((x2 - x).abs() < tol, "seed {seed}: {x} -> {y} -> {x2}");
                // The log-derivatives cancel up to what y's rounding moves: the inverse solves
                // for a point up to dx = ulp(y) dx/dy away from x, where log |dy/dx| differs by
                // as much as the forward map's spread over x +- dx (in a steep bin 1e-4 at a
                // slope of 1, 1e-3 where dx/dy ~ 6000).
                let ulp = (f32::from_bits(y.to_bits() + 1) - y).max(f32::EPSILON / 2.0);
                let dx = ulp as f64 * (-ld as f64).exp();
                // The slope of log |dy/dx| from a difference over +-1e-4 (a tenth of the
                // narrowest bin), taken where both ends stay in [0, 1].
                let at = |x: f64| one(false, x.clamp(0.0, 1.0) as f32, &p, k).1 as f64;
                let c = (x as f64).clamp(1e-4, 1.0 - 1e-4);
                let slope = (at(c + 1e-4) - at(c - 1e-4)).abs() / 2e-4;
                let spread = (slope * dx) as f32;
                assert!(
                    (ld + ld2).abs() < 2e-6 + 2.0 * spread,
                    "seed {seed} at {x}: {ld} {ld2} (spread {spread})"
                );
            }
            // The ends are fixed points.
            assert_eq!(one(false, 0.0, &p, k).0, 0.0);
            assert_eq!(one(false, 1.0, &p, k).0, 1.0);
        }
    }

    #[test]
    fn log_derivative_matches_a_finite_difference_and_integrates() {
        let k = 8;
        let p = params(k, 3);
        let n = 20_000;
        let mut integral = 0.0f64;
        for i in 0..n {
            let x = (i as f32 + 0.5) / n as f32;
            let (_, ld) = one(false, x, &p, k);
            integral += (ld as f64).exp() / n as f64;
            if i % 997 == 500 {
                let h = 1e-4f32;
                let (a, _) = one(false, x - h, &p, k);
                let (b, _) = one(false, x + h, &p, k);
                let fd = (b - a) as f64 / ((x + h) - (x - h)) as f64;
                assert!(
                    (fd.ln() - ld as f64).abs() < 0.05,
                    "at {x}: {fd} vs {}",
                    ld.exp()
                );
            }
        }
        // The derivative of a map of [0, 1] onto itself integrates to 1.
        assert!((integral - 1.0).abs() < 1e-3, "{integral}");
    }

    #[test]
    fn lanes_are_independent() {
        // Eight different points with different parameters in one group give what each gives
        // alone.
        let k = 5;
        let ps: Vec<Vec<f32>> = (0..LANES as u32).map(|s| params(k, s + 40)).collect();
        let mut fm = vec![0.0f32; (3 * k + 1) * LANES];
        for (l, p) in ps.iter().enumerate() {
            for (j, &v) in p.iter().enumerate() {
                fm[j * LANES + l] = v;
            }
        }
        let xs: Vec<f32> = (0..LANES).map(|l| l as f32 / 7.5).collect();
        let mut moved = xs.clone();
        let mut ld = vec![0.0; LANES];
        forward_batch(false, &mut moved, &mut ld, &fm, &MINS, &mut Knots::new(k));
        for l in 0..LANES {
            assert_eq!((moved[l], ld[l]), one(false, xs[l], &ps[l], k), "lane {l}");
        }
    }

    #[test]
    fn a_circular_spline_has_the_same_derivative_at_both_ends() {
        let k = 12;
        for seed in 0..10 {
            let mut p = params(k, seed + 100);
            p.truncate(3 * k);
            let (_, l0) = one(false, 0.0, &p, k);
            let (_, l1) = one(false, 1.0, &p, k);
            assert!((l0 - l1).abs() < 1e-5, "seed {seed}: {l0} vs {l1}");
            // Inside, it is the bounded spline whose last derivative is the first one.
            let mut q = p.clone();
            q.push(p[2 * k]);
            for x in [0.01f32, 0.3, 0.77, 0.999] {
                assert_eq!(one(false, x, &p, k), one_of(false, false, x, &q, k));
                let (y, _) = one(false, x, &p, k);
                assert_eq!(one(true, y, &p, k), one_of(true, false, y, &q, k));
            }
            // A bounded spline's ends differ in general.
            let b = params(k, seed + 100);
            let (_, b0) = one(false, 0.0, &b, k);
            let (_, b1) = one(false, 1.0, &b, k);
            assert!((b0 - b1).abs() > 1e-3, "seed {seed}");
        }
    }

    #[test]
    fn nan_parameters_give_nan_not_a_number_that_looks_right() {
        let k = 4;
        let mut p = params(k, 1);
        p[1] = f32::NAN;
        let (y, ld) = one(false, 0.3, &p, k);
        assert!(y.is_nan() || ld.is_nan(), "{y} {ld}");
    }
}
