//! Exact product sampling of the environment with a BSDF proxy at a shading point: directions
//! with a density proportional to `map x bound(proxy)`, where the bound is the proxy's maximum
//! over each patch of a coarse grid (after Conty & Lecocq, "Fast Product Importance Sampling of
//! Environment Maps", 2018).
//!
//! # The two levels
//! The map's pixels are grouped into `cols x rows` patches of the equirectangular image (16 x 8
//! by default, patch edges on pixel edges). Built once per map:
//! - the share `pi_p` of the map's sampling weight (`Y sin(theta)`, the weights of
//!   [`crate::tabular`]) in each patch;
//! - inside each patch, the exact piecewise-constant distribution of its pixels as alias tables
//!   (one over the patch's rows, one per row over the patch's columns: `pc`'s probabilities
//!   restricted to the patch, drawn in two table reads instead of two binary searches, which is
//!   what a shading point waits for: its patch's tables are rarely in cache);
//! - the per-pixel density of `pc` (the same table every tabular sampler uses).
//!
//! Per shading point ([`ProductFrame::set`]): the bound `B_p` of the proxy over every patch (one
//! closed-form maximum each, below) and the small CDF of `pi_p B_p` (f64, `cols x rows + 1`
//! values). A sample picks a patch from that CDF with `u.x` (whose remainder, rescaled, picks the
//! column), then the pixel inside the patch from the patch's tables, and places the point
//! uniformly in the pixel as `pc` does. Its density is exactly
//!
//! ```text
//! pdf(d) = pdf_pc(d) * B_p(d) / sum_q pi_q B_q
//! ```
//!
//! with `p(d)` the patch holding the pixel of `d`; [`ProductFrame::pdf`] computes that same
//! expression for any direction (bit for bit what `sample` returned), and [`ProductSampler::pdf_with`]
//! computes it from the proxy and the normalization alone (what a renderer keeps for the MIS weight
//! of a BSDF ray that escapes later). With `B = 1` everywhere the density is `pc`'s: that is
//! what the sampler does as a plain [`EnvSampler`] (no shading point).
//!
//! # Unbiased by construction
//! The density is positive wherever the map is and `B_p > 0`. The bounds are conservative: `B_p`
//! is at least the proxy's largest value over the patch, so it is positive wherever the proxy is.
//! Where every patch of positive energy has `B_p = 0` (the map lies wholly below the surface, so
//! map x BSDF x cosine is zero everywhere) the frame falls back to the map alone, so that samples
//! and densities stay valid. A map without energy samples the sphere uniformly.
//!
//! # The proxies and their bounds
//! - [`Proxy::Cosine`]: `max(0, n . d)`, the diffuse BSDF times the cosine.
//! - [`Proxy::Glossy`]: the GGX distribution at the half vector, `D(n . normalize(wo + d))`, on
//!   the upper hemisphere of `n`. A conductor's `f cos` is `D G F / (4 cos theta_o)` with `G`
//!   and `F` at most 1: the proxy is the BSDF's own lobe, at every angle of incidence (also at
//!   grazing ones, where the lobe is far from a circle around the mirror direction).
//!
//! Each patch is held by a bounding cone (axis, half-angle `eta`; built once, from the patch's
//! corners). The largest `a . d` over a cone is 1 when `a` lies inside it and `cos(angle - eta)`
//! otherwise: one dot product, a square root and a select per patch. The lobe's bound uses the
//! half-vector map's largest stretch over the cone (see `ggx_cone_max`). Every bound is raised by
//! [`BOUND_MARGIN`] against f32 rounding.

use crate::equirect::fast;
use crate::sampler::{check_batch, sanitize, usable_dir};
use crate::tabular::alias::{push_alias, sample_slot, Slot};
use crate::tabular::{usable_total, Lanes, PixelTable, Placed, LANES as PLACE_LANES};
use crate::{EnvMap, EnvSampler, Result, UniformSphere};
use glam::{Quat, Vec2, Vec3};
use std::f32::consts::FRAC_PI_2;
use std::f64::consts::{PI, TAU};

/// Default patch grid: columns (along phi) and rows (along theta).
pub const DEFAULT_GRID: (usize, usize) = (16, 8);

/// Added to every largest dot product before it is used, so that rounding never makes a patch
/// that reaches above the horizon look as if it did not.
pub const BOUND_MARGIN: f32 = 1e-4;

/// Largest GGX `alpha` sampled with a lobe; at and above 1 the lobe is no longer peaked at the
/// mirror direction and the cosine proxy is used.
pub const MAX_LOBE_ALPHA: f32 = 0.999;

/// Smallest GGX `alpha` of a lobe proxy (the renderer's smallest too).
pub const MIN_LOBE_ALPHA: f32 = 1e-3;

/// What the product is taken with at one shading point, in the map's frame.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Proxy {
    /// `max(0, n . d)` (a diffuse surface).
    Cosine {
        /// The shading normal (unit).
        normal: Vec3,
    },
    /// The GGX distribution of roughness `alpha` at the half vector of `wo` and the incident
    /// direction, `D(n . normalize(wo + d))`, on the hemisphere of `normal` (a conductor: its
    /// `f cos` is `D G F / (4 cos theta_o)`, at most `D / (4 cos theta_o)`).
    Glossy {
        /// The shading normal (unit).
        normal: Vec3,
        /// The outgoing direction (unit, pointing away from the surface).
        wo: Vec3,
        /// GGX roughness, in `[MIN_LOBE_ALPHA, MAX_LOBE_ALPHA)`.
        alpha: f32,
    },
}

impl Proxy {
    /// The proxy of a conductor seen from `wo` (unit, pointing away from the surface): the GGX
    /// lobe, or the cosine where `alpha` is too large for a lobe.
    pub fn conductor(normal: Vec3, wo: Vec3, alpha: f32) -> Proxy {
        if alpha.is_nan() || alpha >= MAX_LOBE_ALPHA {
            return Proxy::Cosine { normal };
        }
        Proxy::Glossy {
            normal,
            wo: wo.normalize_or(normal),
            alpha: alpha.max(MIN_LOBE_ALPHA),
        }
    }

    /// The same proxy with its directions turned by `q` (world to map frame).
    pub fn rotated(self, q: Quat) -> Proxy {
        match self {
            Proxy::Cosine { normal } => Proxy::Cosine { normal: q * normal },
            Proxy::Glossy { normal, wo, alpha } => Proxy::Glossy {
                normal: q * normal,
                wo: q * wo,
                alpha,
            },
        }
    }

    /// The proxy's value in direction `d` (unit): what the bounds bound (for tests and plots).
    pub fn eval(&self, d: Vec3) -> f32 {
        match *self {
            Proxy::Cosine { normal } => normal.dot(d).max(0.0),
            Proxy::Glossy { normal, wo, alpha } => {
                if normal.dot(d) > 0.0 {
                    let h = (wo + d).normalize_or_zero();
                    ggx_d(normal.dot(h).max(0.0), alpha)
                } else {
                    0.0
                }
            }
        }
    }
}

/// The GGX distribution at the half-vector cosine `c` in `[0, 1]`, increasing in `c` for
/// `alpha < 1` (largest, `1 / (pi alpha^2)`, at `c = 1`).
#[inline(always)]
fn ggx_d(c: f32, alpha: f32) -> f32 {
    let c2 = (c * c).clamp(0.0, 1.0);
    let a2 = alpha * alpha;
    let t = c2 * (a2 - 1.0) + 1.0;
    a2 / (std::f32::consts::PI * t * t)
}

/// `(cos x, sin x)` for `x` in `[0, pi / 2]` by their Taylor series to `x^12` and `x^11`
/// (errors below `1e-7`): no call, so that the loop over patches vectorizes.
#[inline(always)]
fn cos_sin(x: f32) -> (f32, f32) {
    let x2 = x * x;
    let c = 1.0
        + x2 * (-1.0 / 2.0
            + x2 * (1.0 / 24.0
                + x2 * (-1.0 / 720.0
                    + x2 * (1.0 / 40320.0 + x2 * (-1.0 / 3628800.0 + x2 * (1.0 / 479001600.0))))));
    let s = x
        * (1.0
            + x2 * (-1.0 / 6.0
                + x2 * (1.0 / 120.0
                    + x2 * (-1.0 / 5040.0 + x2 * (1.0 / 362880.0 + x2 * (-1.0 / 39916800.0))))));
    (c, s)
}

/// The largest GGX value `D(n . h(d))`, `h(d) = normalize(wo + d)`, over the cone of axis `a`,
/// half-angle `eta` (given as `cos(eta / 2)`, `sin(eta / 2)` and `eta / 2`), before the
/// hemisphere test. The half-vector map moves by at most `1 / (2 cos(theta / 2))` radians per
/// radian of `d` (`theta` the angle from `wo` to `d`; half that along the plane of `wo` and
/// `d`), so over the cone `h` stays within `delta = eta / (2 cos((theta_a + eta) / 2))` of
/// `h(a)`, and `n . h <= cos(max(0, angle(n, h(a)) - delta))`. Where the cone reaches close to
/// `-wo` (or `delta` passes 90 degrees) the bound is the peak.
#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn ggx_cone_max(n: Vec3, wo: Vec3, alpha: f32, a: Vec3, cos_q: f32, sin_q: f32, q: f32) -> f32 {
    let s = wo + a;
    let len = s.length();
    // cos and sin of half the angle from wo to the axis.
    let ch = 0.5 * len;
    let sh = larger(1.0 - ch * ch, 0.0).sqrt();
    let cm = ch * cos_q - sh * sin_q;
    let delta = q / larger(cm, 1e-3);
    let c = n.dot(s) / larger(len, 1e-20);
    let (cd, sd) = cos_sin(if delta < FRAC_PI_2 { delta } else { FRAC_PI_2 });
    let off = c * cd + larger(1.0 - c * c, 0.0).sqrt() * sd + BOUND_MARGIN;
    let peak = cm <= 1e-3 || delta >= FRAC_PI_2 || c >= cd || len <= 1e-3;
    let c = if peak || off > 1.0 { 1.0 } else { off };
    ggx_d(c, alpha)
}

/// The bounding cones of the patches, structure of arrays in column-major patch order (patch
/// column `pc`, row `pr` at `pc * rows + pr`: one patch column's rows are adjacent, so that the
/// row sums are sums of whole columns). Each cone holds its patch: the unit axis `(x, y, z)`
/// and the cosine and sine of its half-angle.
#[derive(Clone, Debug, Default)]
struct Cones {
    x: Vec<f32>,
    y: Vec<f32>,
    z: Vec<f32>,
    cos_h: Vec<f32>,
    sin_h: Vec<f32>,
    /// Half the half-angle, its cosine and sine (the lobe's bound).
    q: Vec<f32>,
    cos_q: Vec<f32>,
    sin_q: Vec<f32>,
}

/// The direction of `(phi, theta)` (the convention of [`crate::equirect`]), in f64.
fn dir64(phi: f64, theta: f64) -> [f64; 3] {
    [
        theta.sin() * phi.sin(),
        theta.cos(),
        -theta.sin() * phi.cos(),
    ]
}

fn angle64(a: [f64; 3], b: [f64; 3]) -> f64 {
    (a[0] * b[0] + a[1] * b[1] + a[2] * b[2])
        .clamp(-1.0, 1.0)
        .acos()
}

impl Cones {
    /// Adds the cone of the patch `[phi0, phi1] x [theta0, theta1]`: its axis at the middle
    /// `phi`, at the `theta` that makes the farthest corner nearest. For a half-width of at most
    /// 90 degrees in `phi` the corners are the farthest points of the patch from such an axis:
    /// at a fixed `theta` the angle grows with the distance in `phi`, so the farthest points lie
    /// on the side edges, and along a side edge the cosine to the axis is a sinusoid in `theta`
    /// with its crest towards the axis, smallest at an end. Wider patches (fewer than 3 columns,
    /// or a single row) get the whole sphere.
    fn push(&mut self, phi: (f64, f64), theta: (f64, f64)) {
        let mid = 0.5 * (phi.0 + phi.1);
        let wide = phi.1 - phi.0 > 0.9 * PI || theta.1 - theta.0 > 0.9 * PI;
        let corners = [
            dir64(phi.0, theta.0),
            dir64(phi.0, theta.1),
            dir64(phi.1, theta.0),
            dir64(phi.1, theta.1),
        ];
        let reach = |t: f64| {
            let c = dir64(mid, t);
            corners.iter().map(|&k| angle64(c, k)).fold(0.0, f64::max)
        };
        // The farthest corner's angle is unimodal in the axis' theta: a ternary search.
        let (mut lo, mut hi) = theta;
        for _ in 0..100 {
            let (a, b) = (lo + (hi - lo) / 3.0, hi - (hi - lo) / 3.0);
            if reach(a) <= reach(b) {
                hi = b;
            } else {
                lo = a;
            }
        }
        let t = 0.5 * (lo + hi);
        let axis = dir64(mid, t);
        // A little wider than the corners, for the axis' rounding to f32.
        let half = if wide { PI } else { (reach(t) + 1e-6).min(PI) };
        self.x.push(axis[0] as f32);
        self.y.push(axis[1] as f32);
        self.z.push(axis[2] as f32);
        self.cos_h.push(half.cos() as f32);
        self.sin_h.push(half.sin() as f32);
        self.q.push((0.5 * half) as f32);
        self.cos_q.push((0.5 * half).cos() as f32);
        self.sin_q.push((0.5 * half).sin() as f32);
    }

    /// An entry past a patch column's last row (a cone of no patch, whose weight is zero).
    fn pad(&mut self) {
        self.x.push(0.0);
        self.y.push(1.0);
        self.z.push(0.0);
        self.cos_h.push(1.0);
        self.sin_h.push(0.0);
        self.q.push(0.0);
        self.cos_q.push(1.0);
        self.sin_q.push(0.0);
    }

    fn len(&self) -> usize {
        self.x.len()
    }
}

/// The largest cosine between `a` (unit) and a direction of the cone `(axis, cos_h, sin_h)`:
/// 1 inside the cone, else `cos(angle - half)` = `cos(angle) cos(half) + sin(angle) sin(half)`.
/// A few multiplies and adds, a square root and a select (the loop over patches vectorizes).
#[inline(always)]
fn cone_max(a: Vec3, axis: Vec3, cos_h: f32, sin_h: f32) -> f32 {
    let c = a.dot(axis);
    let s = larger(1.0 - c * c, 0.0).sqrt();
    let off = c * cos_h + s * sin_h;
    if c >= cos_h {
        1.0
    } else {
        off
    }
}

/// Whether the cone `(axis, cos_h, sin_h)` reaches above the plane of `a` (unit), a little
/// generously (by [`BOUND_MARGIN`]): without a square root, since `max(a . d) > 0` over the
/// cone is `angle < 90 degrees + half`, that is `a . axis > -sin(half)` for a half-angle of at
/// most 90 degrees; a wider cone always reaches, and so does one holding `a`.
#[inline(always)]
fn cone_reaches(a: Vec3, axis: Vec3, cos_h: f32, sin_h: f32) -> bool {
    let c = a.dot(axis);
    (c >= cos_h) | (c > -sin_h - BOUND_MARGIN) | (cos_h < 0.0)
}

/// Patch rows summed at once (f32 lanes of an AVX2 register).
const LANES: usize = 8;

/// The larger of two values, as a compare and a select (`f32::max` kept the loops over patches
/// from vectorizing).
#[inline(always)]
fn larger(a: f32, b: f32) -> f32 {
    if a > b {
        a
    } else {
        b
    }
}

/// A binary search of a CDF whose steps depend only on `n` and carry no branch: the largest `k`
/// in `[0, n)` with `cdf[k] <= x` (the result of [`crate::tabular::dist1d`]'s `search`).
#[inline(always)]
fn search_flat(cdf: &[f64], n: usize, x: f64) -> usize {
    let mut base = 0usize;
    let mut len = n;
    while len > 1 {
        let half = len / 2;
        base += half * usize::from(cdf[base + half] <= x);
        len -= half;
    }
    base
}

/// Where one patch's alias tables start in [`Inner::slots`]: its `ph` row slots, then `ph`
/// tables of `pw` column slots.
#[derive(Clone, Copy, Debug)]
struct Patch {
    offset: u32,
}

/// The map's side of the product: the patch grid, the patches' energy and tables, and `pc`'s
/// pixel densities. Build it once per map; [`ProductFrame`] holds one shading point's part.
#[derive(Clone, Debug)]
pub struct ProductSampler {
    inner: Option<Inner>,
    width: usize,
    height: usize,
}

#[derive(Clone, Debug)]
struct Inner {
    table: PixelTable,
    cols: usize,
    rows: usize,
    /// Pixel column where each patch column starts (`cols + 1` values), likewise rows.
    col_start: Vec<u32>,
    row_start: Vec<u32>,
    /// The patch column of each pixel column, the patch row of each pixel row.
    col_patch: Vec<u16>,
    row_patch: Vec<u16>,
    /// The patches' bounding cones (column-major, `stride` entries a patch column).
    cones: Cones,
    /// `rows` rounded up to a multiple of [`LANES`]: the column-major arrays hold `stride`
    /// entries for each patch column, those past `rows` of no weight.
    stride: usize,
    /// The share of the map's weight in each patch (row-major over patches).
    share: Vec<f64>,
    /// The same shares in f32, column-major (the order of [`Cones`]).
    share_cm: Vec<f32>,
    patches: Vec<Patch>,
    /// Every patch's alias tables, one after another.
    slots: Vec<Slot>,
    /// The frame of `B = 1` (the map alone).
    plain: ProductFrame,
}

impl ProductSampler {
    /// The product sampler of a map with the default patch grid.
    pub fn new(map: &EnvMap) -> ProductSampler {
        Self::with_grid(map, DEFAULT_GRID.0, DEFAULT_GRID.1)
    }

    /// With `cols x rows` patches (clamped to `1..=` the map's size on each side).
    pub fn with_grid(map: &EnvMap, cols: usize, rows: usize) -> ProductSampler {
        let (w, h) = (map.width(), map.height());
        let weights = map.sampling_weights();
        let inner = usable_total(&weights).map(|total| {
            let cols = cols.clamp(1, u16::MAX as usize).min(w);
            let rows = rows.clamp(1, u16::MAX as usize).min(h);
            Inner::build(w, h, &weights, total, cols, rows)
        });
        ProductSampler {
            inner,
            width: w,
            height: h,
        }
    }

    /// True when the map has no energy and the sphere is sampled uniformly.
    pub fn is_fallback(&self) -> bool {
        self.inner.is_none()
    }

    /// The patch grid (columns, rows); `None` for the uniform fallback.
    pub fn grid(&self) -> Option<(usize, usize)> {
        self.inner.as_ref().map(|i| (i.cols, i.rows))
    }

    /// The map's width in pixels.
    pub fn width(&self) -> usize {
        self.width
    }

    /// The map's height in pixels.
    pub fn height(&self) -> usize {
        self.height
    }

    /// Heap memory of the tables (the per-shading-point frame is extra: [`ProductFrame::memory_bytes`]).
    pub fn memory_bytes(&self) -> usize {
        self.inner.as_ref().map_or(0, |i| {
            let f64s = i.share.len() + i.share_cm.len() / 2;
            let u32s = i.col_start.len() + i.row_start.len() + i.patches.len();
            i.table.memory_bytes()
                + 8 * f64s
                + 4 * u32s
                + std::mem::size_of::<Slot>() * i.slots.len()
                + 2 * (i.col_patch.len() + i.row_patch.len())
                + 4 * 8 * i.cones.len()
                + i.plain.memory_bytes()
        })
    }

    /// A frame for this sampler, ready for [`ProductFrame::set`] (keep one per thread: `set`
    /// then allocates nothing).
    pub fn new_frame(&self) -> ProductFrame {
        ProductFrame::default()
    }

    /// The frame of one shading point, as an [`EnvSampler`] (tests, tables, plots).
    pub fn at(&self, proxy: &Proxy) -> FrameSampler<'_> {
        let mut frame = self.new_frame();
        frame.set(self, proxy);
        FrameSampler {
            sampler: self,
            frame,
        }
    }

    #[cfg(test)]
    /// The bound of `proxy` over patch `p` (row-major): the same operations as the frame's
    /// loop in [`ProductFrame::set`], so the same value bit for bit.
    #[inline(always)]
    fn bound(inner: &Inner, proxy: &Proxy, p: usize) -> f32 {
        let (pr, pc) = (p / inner.cols, p % inner.cols);
        inner.bound_cm(proxy, pc * inner.stride + pr)
    }

    /// The density at `d` for a shading point whose frame had `proxy` and normalization `norm`
    /// ([`ProductFrame::norm`]): the same value as that frame's [`ProductFrame::pdf`], without
    /// the frame (one patch's bound).
    pub fn pdf_with(&self, proxy: &Proxy, norm: f32, d: Vec3) -> f32 {
        pdf_with_kernel(self, proxy, norm, d)
    }

    /// Product sampling at a batch of shading points, one sample each: for proxy `proxies[i]`,
    /// the frame ([`ProductFrame::set`]), then the direction of `u[i]` (into `dirs`), its
    /// density (into `pdf`) and the frame's normalization (into `norms`). `frame` is the
    /// caller's buffer.
    pub fn sample_batch(
        &self,
        frame: &mut ProductFrame,
        proxies: &[Proxy],
        u: &[Vec2],
        dirs: &mut [Vec3],
        pdf: &mut [f32],
        norms: &mut [f32],
    ) -> Result<()> {
        check_batch(
            "product",
            u.len(),
            &[proxies.len(), dirs.len(), pdf.len(), norms.len()],
        )?;
        sample_batch_kernel(self, frame, proxies, u, dirs, pdf, norms);
        Ok(())
    }

    /// [`Self::pdf_with`] of a batch, into `pdf`.
    pub fn pdf_batch(
        &self,
        proxies: &[Proxy],
        norms: &[f32],
        dirs: &[Vec3],
        pdf: &mut [f32],
    ) -> Result<()> {
        check_batch(
            "product",
            dirs.len(),
            &[proxies.len(), norms.len(), pdf.len()],
        )?;
        pdf_batch_kernel(self, proxies, norms, dirs, pdf);
        Ok(())
    }

    #[inline(always)]
    fn pdf_with_inline(&self, proxy: &Proxy, norm: f32, d: Vec3) -> f32 {
        let Some(inner) = &self.inner else {
            return UniformSphere.pdf(&[d]).map_or(0.0, |p| p[0]);
        };
        if !usable_dir(d) {
            return 0.0;
        }
        let (idx, pc) = inner.table.lookup(d.x, d.y, d.z);
        if pc <= 0.0 {
            return 0.0;
        }
        if norm <= 0.0 {
            return pc;
        }
        let k = inner.patch_of(idx, self.width);
        pc * (inner.bound_cm(proxy, k) / norm)
    }
}

impl Inner {
    fn build(w: usize, h: usize, weights: &[f64], total: f64, cols: usize, rows: usize) -> Inner {
        let edges = |n: usize, parts: usize| -> Vec<u32> {
            (0..=parts).map(|k| ((k * n) / parts) as u32).collect()
        };
        let col_start = edges(w, cols);
        let row_start = edges(h, rows);
        let owner = |starts: &[u32], n: usize| -> Vec<u16> {
            let mut v = Vec::with_capacity(n);
            for k in 0..starts.len() - 1 {
                for _ in starts[k]..starts[k + 1] {
                    v.push(k as u16);
                }
            }
            v
        };
        let col_patch = owner(&col_start, w);
        let row_patch = owner(&row_start, h);
        let stride = rows.div_ceil(LANES) * LANES;
        let mut cones = Cones::default();
        let mut share_cm = Vec::with_capacity(cols * rows);
        for pc in 0..cols {
            let phi = (
                TAU * col_start[pc] as f64 / w as f64,
                TAU * col_start[pc + 1] as f64 / w as f64,
            );
            for pr in 0..rows {
                let theta = (
                    PI * row_start[pr] as f64 / h as f64,
                    PI * row_start[pr + 1] as f64 / h as f64,
                );
                cones.push(phi, theta);
            }
            for _ in rows..stride {
                cones.pad();
            }
        }
        let mut share = Vec::with_capacity(cols * rows);
        let mut patches = Vec::with_capacity(cols * rows);
        let mut slots = Vec::with_capacity(w * h + h * cols);
        let mut row_w = Vec::new();
        for pr in 0..rows {
            for pc in 0..cols {
                let (c0, c1) = (col_start[pc] as usize, col_start[pc + 1] as usize);
                let (r0, r1) = (row_start[pr] as usize, row_start[pr + 1] as usize);
                row_w.clear();
                row_w.extend((r0..r1).map(|r| weights[r * w + c0..r * w + c1].iter().sum::<f64>()));
                patches.push(Patch {
                    offset: u32::try_from(slots.len()).expect("a map of fewer than 2^32 pixels"),
                });
                push_alias(&row_w, &mut slots);
                for r in r0..r1 {
                    push_alias(&weights[r * w + c0..r * w + c1], &mut slots);
                }
                share.push(row_w.iter().sum::<f64>() / total);
            }
        }
        let mut inner = Inner {
            table: PixelTable::new(w, h, weights, total),
            cols,
            rows,
            col_start,
            row_start,
            col_patch,
            row_patch,
            cones,
            stride,
            share_cm: Vec::new(),
            share,
            patches,
            slots,
            plain: ProductFrame::default(),
        };
        for pc in 0..cols {
            for pr in 0..rows {
                share_cm.push(inner.share[pr * cols + pc] as f32);
            }
            share_cm.resize((pc + 1) * stride, 0.0);
        }
        inner.share_cm = share_cm;
        let mut plain = ProductFrame {
            bound: vec![1.0; inner.cones.len()],
            ..ProductFrame::default()
        };
        plain.finish(&inner);
        inner.plain = plain;
        inner
    }

    /// The patch (column-major index) of pixel `idx`.
    #[inline(always)]
    fn patch_of(&self, idx: u32, width: usize) -> usize {
        let (row, col) = (idx as usize / width, idx as usize % width);
        self.col_patch[col] as usize * self.stride + self.row_patch[row] as usize
    }

    /// The bound of `proxy` over patch `k` (column-major).
    #[inline(always)]
    fn bound_cm(&self, proxy: &Proxy, k: usize) -> f32 {
        let c = &self.cones;
        let a = Vec3::new(c.x[k], c.y[k], c.z[k]);
        match *proxy {
            Proxy::Cosine { normal } => cosine_bound(normal, a, c.cos_h[k], c.sin_h[k]),
            Proxy::Glossy { normal, wo, alpha } => {
                let cone = (c.cos_h[k], c.sin_h[k], c.cos_q[k], c.sin_q[k], c.q[k]);
                glossy_bound(normal, wo, alpha, a, cone)
            }
        }
    }
}

/// One shading point's part of the product: the patches' bounds and their CDF (patch arrays in
/// column-major order, as the patches' cones).
#[derive(Clone, Debug, Default)]
pub struct ProductFrame {
    bound: Vec<f32>,
    /// `pi_p B_p` of each patch.
    w: Vec<f32>,
    /// The sum of `w` over each patch row (f32, in column order), and their prefix sums in f64
    /// (`rows + 1` values from 0 to `total`): a patch is picked by row, then by column in its row.
    row_sum: Vec<f32>,
    row_cdf: Vec<f64>,
    total: f64,
    /// The last patch row of positive probability.
    last_row: u32,
    /// `sum_q pi_q B_q`, or 0 where it is zero (the map alone is used then).
    norm: f32,
}

/// The cosine's bound over the cone `(axis a, cos_h, sin_h)`.
#[inline(always)]
fn cosine_bound(normal: Vec3, a: Vec3, cos_h: f32, sin_h: f32) -> f32 {
    larger(cone_max(normal, a, cos_h, sin_h) + BOUND_MARGIN, 0.0)
}

/// The GGX lobe's bound over the cone of axis `a` and `(cos_h, sin_h, cos_q, sin_q, q)`: 0 where
/// the cone lies below the surface.
#[inline(always)]
fn glossy_bound(
    normal: Vec3,
    wo: Vec3,
    alpha: f32,
    a: Vec3,
    cone: (f32, f32, f32, f32, f32),
) -> f32 {
    let (cos_h, sin_h, cos_q, sin_q, q) = cone;
    let up = cone_reaches(normal, a, cos_h, sin_h);
    let l = ggx_cone_max(normal, wo, alpha, a, cos_q, sin_q, q);
    if up {
        l
    } else {
        0.0
    }
}

/// The bounds of `proxy` over every cone into `bound`: [`Inner::bound_cm`]'s operations, as
/// one loop over the patches that the compiler vectorizes (16 patches an instruction on
/// AVX-512).
#[inline(always)]
fn bounds_into(c: &Cones, proxy: &Proxy, bound: &mut [f32]) {
    let n = bound.len();
    let (x, y, z) = (&c.x[..n], &c.y[..n], &c.z[..n]);
    let (ch, sh) = (&c.cos_h[..n], &c.sin_h[..n]);
    match *proxy {
        Proxy::Cosine { normal } => {
            for k in 0..n {
                bound[k] = cosine_bound(normal, Vec3::new(x[k], y[k], z[k]), ch[k], sh[k]);
            }
        }
        Proxy::Glossy { normal, wo, alpha } => {
            let (q, cq, sq) = (&c.q[..n], &c.cos_q[..n], &c.sin_q[..n]);
            for k in 0..n {
                let a = Vec3::new(x[k], y[k], z[k]);
                bound[k] = glossy_bound(normal, wo, alpha, a, (ch[k], sh[k], cq[k], sq[k], q[k]));
            }
        }
    }
}

impl ProductFrame {
    /// Computes the bounds of `proxy` over every patch of `sampler` and their CDF. The bounds
    /// are those of `ProductSampler::bound`, bit for bit.
    pub fn set(&mut self, sampler: &ProductSampler, proxy: &Proxy) {
        set_kernel(self, sampler, proxy);
    }

    #[inline(always)]
    fn set_inline(&mut self, sampler: &ProductSampler, proxy: &Proxy) {
        let Some(inner) = &sampler.inner else {
            return;
        };
        self.bound.resize(inner.cones.len(), 0.0);
        bounds_into(&inner.cones, proxy, &mut self.bound);
        self.finish(inner);
    }

    /// The CDF of `pi_p B_p`; the map alone where it is zero.
    #[inline(always)]
    fn finish(&mut self, inner: &Inner) {
        let acc = self.prefix(inner);
        if acc.is_finite() && acc > 0.0 {
            self.norm = acc as f32;
        } else {
            // Nothing of the map above the surface (or bounds that overflowed): the map alone.
            self.bound.iter_mut().for_each(|b| *b = 1.0);
            self.prefix(inner);
            self.norm = 0.0;
        }
    }

    /// Fills `w`, the row sums and their prefix sums, `total` and `last_row`; returns the total.
    /// The row sums add whole patch columns (vectors of `rows` lanes) in column order; the
    /// columns of the chosen row are scanned when a sample needs them.
    #[inline(always)]
    fn prefix(&mut self, inner: &Inner) -> f64 {
        let (rows, stride) = (inner.rows, inner.stride);
        let n = self.bound.len();
        self.w.resize(n, 0.0);
        let (w, share, bound) = (&mut self.w[..n], &inner.share_cm[..n], &self.bound[..n]);
        for k in 0..n {
            w[k] = share[k] * bound[k];
        }
        // Blocks of LANES rows, summed in registers over the patch columns.
        self.row_sum.clear();
        for r0 in (0..stride).step_by(LANES) {
            let mut acc = [0.0f32; LANES];
            for col in self.w.chunks_exact(stride) {
                let block: &[f32; LANES] = col[r0..r0 + LANES].try_into().expect("LANES values");
                for (a, &x) in acc.iter_mut().zip(block) {
                    *a += x;
                }
            }
            self.row_sum.extend_from_slice(&acc);
        }
        self.row_cdf.clear();
        self.row_cdf.push(0.0);
        let mut acc = 0.0f64;
        let mut last = 0;
        for (k, &r) in self.row_sum[..rows].iter().enumerate() {
            acc += r as f64;
            if r > 0.0 {
                last = k;
            }
            self.row_cdf.push(acc);
        }
        self.total = acc;
        self.last_row = last as u32;
        acc
    }

    /// The patch (row, column) of `x` in `[0, 1]` and the offset inside it (never a patch of
    /// zero probability; `x = 1` gives the far end of the last one): the patch row by the row
    /// CDF, then the column by a scan of the row's `w` without branches (the first column whose
    /// running sum passes the target).
    #[inline(always)]
    fn pick(&self, inner: &Inner, x: f64) -> (usize, usize, f64) {
        let target = x * self.total;
        let (r, t) = if x >= 1.0 || target >= self.total {
            (self.last_row as usize, 1.0)
        } else {
            let k = search_flat(&self.row_cdf, inner.rows, target);
            let (a, b) = (self.row_cdf[k], self.row_cdf[k + 1]);
            (k, ((target - a) / (b - a)).clamp(0.0, 1.0))
        };
        let target = t * self.row_sum[r] as f64;
        let (mut acc, mut below, mut count, mut last) = (0.0f64, 0.0f64, 0usize, 0usize);
        for (c, &w) in self.w[r..].iter().step_by(inner.stride).enumerate() {
            acc += w as f64;
            let passed = acc <= target;
            below = if passed { acc } else { below };
            count += usize::from(passed);
            last = if w > 0.0 { c } else { last };
        }
        if count >= inner.cols {
            return (r, last, 1.0);
        }
        let w = self.w[count * inner.stride + r] as f64;
        (r, count, ((target - below) / w).clamp(0.0, 1.0))
    }

    /// `sum_q pi_q B_q` (0: the map alone is sampled), for [`ProductSampler::pdf_with`].
    pub fn norm(&self) -> f32 {
        self.norm
    }

    /// Heap memory of the frame.
    pub fn memory_bytes(&self) -> usize {
        4 * (self.bound.capacity() + self.w.capacity() + self.row_sum.capacity())
            + 8 * self.row_cdf.capacity()
    }

    /// A direction for the point `u` of the unit square, and its density.
    pub fn sample(&self, sampler: &ProductSampler, u: Vec2) -> (Vec3, f32) {
        sample_kernel(self, sampler, u)
    }

    #[inline(always)]
    fn sample_inline(&self, sampler: &ProductSampler, u: Vec2) -> (Vec3, f32) {
        let Some(inner) = &sampler.inner else {
            return uniform_one(u);
        };
        let (row, col, tx, ty, factor) = self.choose(inner, u);
        let (d, pc_pdf) = inner.table.place_checked_inline(row, col, tx, ty);
        (d, pc_pdf * factor)
    }

    /// The pixel of the point `u` (row, column, the offsets inside it) and this frame's factor
    /// `B_p / norm` for its patch (1 without a frame): the density is `pc`'s times the factor,
    /// what [`Self::scale`] gives, bit for bit.
    #[inline(always)]
    fn choose(&self, inner: &Inner, u: Vec2) -> (u32, u32, f64, f64, f32) {
        let u = sanitize(u);
        let (pr, pc, t) = self.pick(inner, u.x as f64);
        let offset = inner.patches[pr * inner.cols + pc].offset as usize;
        let pw = (inner.col_start[pc + 1] - inner.col_start[pc]) as usize;
        let ph = (inner.row_start[pr + 1] - inner.row_start[pr]) as usize;
        let (sr, ty) = sample_slot(&inner.slots, offset, ph, u.y as f64);
        let (sc, tx) = sample_slot(&inner.slots, offset + ph + sr as usize * pw, pw, t);
        let factor = if self.norm > 0.0 {
            self.bound[pc * inner.stride + pr] / self.norm
        } else {
            1.0
        };
        (
            inner.row_start[pr] + sr,
            inner.col_start[pc] + sc,
            tx,
            ty,
            factor,
        )
    }

    /// `pc_pdf` times this frame's factor for patch `k` (column-major).
    #[inline]
    fn scale(&self, pc_pdf: f32, k: usize) -> f32 {
        if self.norm > 0.0 {
            pc_pdf * (self.bound[k] / self.norm)
        } else {
            pc_pdf
        }
    }

    /// The density of this frame at `d` (any length; 0 for a zero or non-finite direction).
    pub fn pdf(&self, sampler: &ProductSampler, d: Vec3) -> f32 {
        let Some(inner) = &sampler.inner else {
            return if usable_dir(d) {
                1.0 / (4.0 * std::f32::consts::PI)
            } else {
                0.0
            };
        };
        if !usable_dir(d) {
            return 0.0;
        }
        let (idx, pc) = inner.table.lookup(d.x, d.y, d.z);
        if pc <= 0.0 {
            return 0.0;
        }
        self.scale(pc, inner.patch_of(idx, sampler.width))
    }
}

/// The targets the kernels are compiled for, best first (chosen at run time), as in
/// [`crate::tabular`]: the trigonometry of [`crate::equirect::fast`] needs FMA to be quick.
macro_rules! kernel {
    ($item:item) => {
        #[multiversion::multiversion(targets(
            "x86_64+avx512f+avx512bw+avx512vl+avx512dq+avx2+fma+bmi1+bmi2+lzcnt+popcnt",
            "x86_64+avx2+fma+bmi1+bmi2+lzcnt+popcnt",
        ))]
        $item
    };
}

kernel! {
    fn set_kernel(frame: &mut ProductFrame, sampler: &ProductSampler, proxy: &Proxy) {
        frame.set_inline(sampler, proxy);
    }
}

kernel! {
    fn sample_kernel(frame: &ProductFrame, sampler: &ProductSampler, u: Vec2) -> (Vec3, f32) {
        frame.sample_inline(sampler, u)
    }
}

kernel! {
    fn pdf_with_kernel(sampler: &ProductSampler, proxy: &Proxy, norm: f32, d: Vec3) -> f32 {
        sampler.pdf_with_inline(proxy, norm, d)
    }
}

kernel! {
    fn sample_batch_kernel(
        sampler: &ProductSampler,
        frame: &mut ProductFrame,
        proxies: &[Proxy],
        u: &[Vec2],
        dirs: &mut [Vec3],
        pdf: &mut [f32],
        norms: &mut [f32],
    ) {
        let Some(inner) = &sampler.inner else {
            for i in 0..u.len() {
                frame.set_inline(sampler, &proxies[i]);
                (dirs[i], pdf[i]) = frame.sample_inline(sampler, u[i]);
                norms[i] = frame.norm;
            }
            return;
        };
        // Each shading point's frame picks its pixel; the points are then placed in their
        // pixels a chunk at a time by `pc`'s vectorized placement (what `pc`'s own batches use),
        // and those near a pixel edge as a single sample places them: the same results as
        // `sample` one point at a time, bit for bit.
        let mut placed = Placed::default();
        let mut out = Lanes::default();
        let mut factor = [1.0f32; PLACE_LANES];
        for start in (0..u.len()).step_by(PLACE_LANES) {
            let end = (start + PLACE_LANES).min(u.len());
            for (l, i) in (start..end).enumerate() {
                frame.set_inline(sampler, &proxies[i]);
                norms[i] = frame.norm;
                let (row, col, tx, ty, f) = frame.choose(inner, u[i]);
                (placed.row[l], placed.col[l], placed.tx[l], placed.ty[l]) = (row, col, tx, ty);
                factor[l] = f;
            }
            // Lanes past the end of a short chunk keep earlier (valid) pixels; their results
            // are not written.
            inner.table.place_lanes(&placed, &mut out);
            for (l, i) in (start..end).enumerate() {
                let (d, p) = if out.near_edge[l] {
                    let (r, c) = (placed.row[l], placed.col[l]);
                    inner.table.place_checked_inline(r, c, placed.tx[l], placed.ty[l])
                } else {
                    (Vec3::new(out.x[l], out.y[l], out.z[l]), out.pdf[l])
                };
                (dirs[i], pdf[i]) = (d, p * factor[l]);
            }
        }
    }
}

kernel! {
    fn pdf_batch_kernel(
        sampler: &ProductSampler,
        proxies: &[Proxy],
        norms: &[f32],
        dirs: &[Vec3],
        pdf: &mut [f32],
    ) {
        let Some(inner) = &sampler.inner else {
            for i in 0..dirs.len() {
                pdf[i] = sampler.pdf_with_inline(&proxies[i], norms[i], dirs[i]);
            }
            return;
        };
        // `pc`'s densities a chunk at a time (the vectorized lookup of `pc`'s own batches,
        // the same bits as one lookup), then each direction's patch bound.
        let mut idx = [0u32; fast::UNIT_CHUNK];
        let mut dens = [0.0f32; fast::UNIT_CHUNK];
        for start in (0..dirs.len()).step_by(fast::UNIT_CHUNK) {
            let end = (start + fast::UNIT_CHUNK).min(dirs.len());
            let chunk = &dirs[start..end];
            let lanes = idx.iter_mut().zip(dens.iter_mut()).zip(chunk);
            if fast::all_unit(chunk) {
                for ((i, p), d) in lanes {
                    (*i, *p) = inner.table.lookup_in::<true>(d.x, d.y, d.z);
                }
            } else {
                for ((i, p), d) in lanes {
                    (*i, *p) = inner.table.lookup_in::<false>(d.x, d.y, d.z);
                }
            }
            for (l, i) in (start..end).enumerate() {
                let (d, pc, norm) = (dirs[i], dens[l], norms[i]);
                pdf[i] = if !usable_dir(d) || pc <= 0.0 {
                    0.0
                } else if norm <= 0.0 {
                    pc
                } else {
                    let k = inner.patch_of(idx[l], sampler.width);
                    pc * (inner.bound_cm(&proxies[i], k) / norm)
                };
            }
        }
    }
}

fn uniform_one(u: Vec2) -> (Vec3, f32) {
    let mut d = [Vec3::ZERO];
    let mut p = [0.0];
    // The batch has matching lengths: this cannot fail.
    let _ = UniformSphere.sample_into(&[u], &mut d, &mut p);
    (d[0], p[0])
}

/// One shading point's distribution as an [`EnvSampler`].
pub struct FrameSampler<'a> {
    sampler: &'a ProductSampler,
    frame: ProductFrame,
}

impl FrameSampler<'_> {
    /// The shading point's frame.
    pub fn frame(&self) -> &ProductFrame {
        &self.frame
    }
}

impl EnvSampler for FrameSampler<'_> {
    fn name(&self) -> &str {
        "product"
    }

    fn sample_into(&self, u: &[Vec2], dirs: &mut [Vec3], pdf: &mut [f32]) -> Result<()> {
        check_batch("product", u.len(), &[dirs.len(), pdf.len()])?;
        for ((&u, d), p) in u.iter().zip(dirs.iter_mut()).zip(pdf.iter_mut()) {
            (*d, *p) = self.frame.sample(self.sampler, u);
        }
        Ok(())
    }

    fn pdf_into(&self, dirs: &[Vec3], pdf: &mut [f32]) -> Result<()> {
        check_batch("product", dirs.len(), &[pdf.len()])?;
        for (&d, p) in dirs.iter().zip(pdf.iter_mut()) {
            *p = self.frame.pdf(self.sampler, d);
        }
        Ok(())
    }

    fn is_fallback(&self) -> bool {
        self.sampler.is_fallback()
    }
}

/// Without a shading point the product sampler samples the map alone (`B = 1`: `pc`'s density
/// through the two levels).
impl EnvSampler for ProductSampler {
    fn name(&self) -> &str {
        "product"
    }

    fn sample_into(&self, u: &[Vec2], dirs: &mut [Vec3], pdf: &mut [f32]) -> Result<()> {
        let Some(inner) = &self.inner else {
            return UniformSphere.sample_into(u, dirs, pdf);
        };
        check_batch("product", u.len(), &[dirs.len(), pdf.len()])?;
        for ((&u, d), p) in u.iter().zip(dirs.iter_mut()).zip(pdf.iter_mut()) {
            (*d, *p) = inner.plain.sample(self, u);
        }
        Ok(())
    }

    fn pdf_into(&self, dirs: &[Vec3], pdf: &mut [f32]) -> Result<()> {
        let Some(inner) = &self.inner else {
            return UniformSphere.pdf_into(dirs, pdf);
        };
        check_batch("product", dirs.len(), &[pdf.len()])?;
        for (&d, p) in dirs.iter().zip(pdf.iter_mut()) {
            *p = inner.plain.pdf(self, d);
        }
        Ok(())
    }

    fn is_fallback(&self) -> bool {
        self.inner.is_none()
    }

    fn memory_bytes(&self) -> Option<usize> {
        Some(ProductSampler::memory_bytes(self))
    }

    fn as_any(&self) -> Option<&dyn std::any::Any> {
        Some(self)
    }
}

#[cfg(test)]
mod tests;

/// The product sampler behind `sampler`, where it is one.
pub fn as_product(sampler: &dyn EnvSampler) -> Option<&ProductSampler> {
    sampler.as_any()?.downcast_ref::<ProductSampler>()
}
