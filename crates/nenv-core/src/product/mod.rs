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
//! - inside each patch, the exact piecewise-constant table of its pixels (a marginal CDF over the
//!   patch's rows, a conditional CDF per row over the patch's columns: `pc` restricted to the
//!   patch);
//! - the per-pixel density of `pc` (the same table every tabular sampler uses).
//!
//! Per shading point ([`ProductFrame::set`]): the bound `B_p` of the proxy over every patch (one
//! closed-form maximum each, below) and the small CDF of `pi_p B_p` (f64, `cols x rows + 1`
//! values). A sample picks a patch from that CDF with `u.x` (whose remainder, rescaled, picks the
//! column), then the pixel inside the patch from the patch's table, and places the point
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
//! - [`Proxy::Glossy`]: a GGX lobe around the mirror direction `r` of the outgoing direction,
//!   `D(cos^2 theta_h = (1 + r . d) / 2)` (the half-vector angle taken as half the angle from `r`,
//!   exact at normal incidence), on the upper hemisphere of `n`. A conductor's `f cos` is
//!   `D G F / (4 cos theta_o)`: no cosine of the incident direction, so none in the proxy.
//!
//! The largest `a . d` over a patch `[phi0, phi1] x [theta0, theta1]` (both spans below pi) is in
//! closed form: `a . d = a_y cos(theta) + sin(theta) h(phi)` with `h(phi) = a_x sin(phi) - a_z
//! cos(phi)`; `h` is a sinusoid, largest at its crest when the crest lies in the span (the
//! derivative changes sign from + to - across it) and at an end otherwise, and then `a_y cos +
//! H sin` is a sinusoid in theta, treated the same way. Both factors of the glossy bound (the
//! hemisphere and the lobe, increasing in `r . d` for `alpha < 1`) are bounded that way. Every
//! bound is raised by [`BOUND_MARGIN`] against f32 rounding.

use crate::sampler::{check_batch, sanitize, usable_dir};
use crate::tabular::dist1d::{finish, push_cdf};
use crate::tabular::{usable_total, PixelTable};
use crate::{EnvMap, EnvSampler, Result, UniformSphere};
use glam::{Quat, Vec2, Vec3};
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
    /// A GGX lobe of roughness `alpha` around `lobe` (the mirror direction of the outgoing
    /// direction), on the hemisphere of `normal` (a conductor).
    Glossy {
        /// The shading normal (unit).
        normal: Vec3,
        /// The lobe's axis (unit).
        lobe: Vec3,
        /// GGX roughness, in `[MIN_LOBE_ALPHA, MAX_LOBE_ALPHA)`.
        alpha: f32,
    },
}

impl Proxy {
    /// The proxy of a conductor seen from `wo` (unit, pointing away from the surface): a lobe
    /// around the mirror direction, or the cosine where `alpha` is too large for a lobe.
    pub fn conductor(normal: Vec3, wo: Vec3, alpha: f32) -> Proxy {
        if alpha.is_nan() || alpha >= MAX_LOBE_ALPHA {
            return Proxy::Cosine { normal };
        }
        let lobe = (2.0 * normal.dot(wo) * normal - wo).normalize_or(normal);
        Proxy::Glossy {
            normal,
            lobe,
            alpha: alpha.max(MIN_LOBE_ALPHA),
        }
    }

    /// The same proxy with its directions turned by `q` (world to map frame).
    pub fn rotated(self, q: Quat) -> Proxy {
        match self {
            Proxy::Cosine { normal } => Proxy::Cosine { normal: q * normal },
            Proxy::Glossy {
                normal,
                lobe,
                alpha,
            } => Proxy::Glossy {
                normal: q * normal,
                lobe: q * lobe,
                alpha,
            },
        }
    }

    /// The proxy's value in direction `d` (unit): what the bounds bound (for tests and plots).
    pub fn eval(&self, d: Vec3) -> f32 {
        match *self {
            Proxy::Cosine { normal } => normal.dot(d).max(0.0),
            Proxy::Glossy {
                normal,
                lobe,
                alpha,
            } => {
                if normal.dot(d) > 0.0 {
                    ggx_lobe(lobe.dot(d), alpha)
                } else {
                    0.0
                }
            }
        }
    }
}

/// The GGX distribution at the half-vector cosine `cos^2 = (1 + x) / 2` (`x` the cosine from the
/// lobe's axis), increasing in `x` for `alpha < 1`.
#[inline(always)]
fn ggx_lobe(x: f32, alpha: f32) -> f32 {
    let c2 = (0.5 * (1.0 + x)).clamp(0.0, 1.0);
    let a2 = alpha * alpha;
    let t = c2 * (a2 - 1.0) + 1.0;
    a2 / (std::f32::consts::PI * t * t)
}

/// The sines and cosines of one span's two ends; `wide` for a span too long for the closed form
/// (a map of fewer than 3 columns or 2 rows), whose bound is then the amplitude.
#[derive(Clone, Copy, Debug, Default)]
struct Span {
    s0: f32,
    c0: f32,
    s1: f32,
    c1: f32,
    wide: bool,
}

impl Span {
    fn new(a: f64, b: f64) -> Span {
        Span {
            s0: a.sin() as f32,
            c0: a.cos() as f32,
            s1: b.sin() as f32,
            c1: b.cos() as f32,
            wide: b - a > 0.9 * PI,
        }
    }
}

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

/// `sample_cdf` of [`crate::tabular::dist1d`] through [`search_flat`].
#[inline(always)]
fn sample_flat(cdf: &[f64], last: u32, x: f64) -> (usize, f64) {
    let i = search_flat(cdf, cdf.len() - 1, x);
    finish(cdf, 0, i, last, x)
}

/// The largest `h(phi) = a_x sin(phi) - a_z cos(phi)` over a column's span.
#[inline(always)]
fn column_max(ax: f32, az: f32, col: &Span) -> f32 {
    let g0 = ax * col.c0 + az * col.s0;
    let g1 = ax * col.c1 + az * col.s1;
    let crest = (ax * ax + az * az).sqrt();
    let ends = larger(ax * col.s0 - az * col.c0, ax * col.s1 - az * col.c1);
    if col.wide || (g0 >= 0.0 && g1 <= 0.0) {
        crest
    } else {
        ends
    }
}

/// The largest `a_y cos(theta) + h sin(theta)` over a row's span, `h` the column's largest.
#[inline(always)]
fn row_max(ay: f32, h: f32, row: &Span) -> f32 {
    let d0 = -ay * row.s0 + h * row.c0;
    let d1 = -ay * row.s1 + h * row.c1;
    // Both candidates, then a select (no branch: the loop over patches vectorizes).
    let crest = (ay * ay + h * h).sqrt();
    let ends = larger(ay * row.c0 + h * row.s0, ay * row.c1 + h * row.s1);
    if row.wide || (d0 >= 0.0 && d1 <= 0.0) {
        crest
    } else {
        ends
    }
}

/// One patch's table: `pc` restricted to its pixels.
#[derive(Clone, Debug)]
struct Patch {
    /// Over the patch's rows (`ph + 1` values).
    marginal: Vec<f64>,
    marginal_last: u32,
    /// `ph` CDFs of `pw + 1` values each.
    conditional: Vec<f64>,
    last: Vec<u32>,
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
    col_span: Vec<Span>,
    row_span: Vec<Span>,
    /// The share of the map's weight in each patch (row-major over patches).
    share: Vec<f64>,
    share_f32: Vec<f32>,
    patches: Vec<Patch>,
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
            let f64s = i.share.len()
                + i.share_f32.len() / 2
                + i.patches
                    .iter()
                    .map(|p| p.marginal.len() + p.conditional.len())
                    .sum::<usize>();
            let u32s = i.col_start.len()
                + i.row_start.len()
                + i.patches.iter().map(|p| p.last.len()).sum::<usize>();
            i.table.memory_bytes()
                + 8 * f64s
                + 4 * u32s
                + 2 * (i.col_patch.len() + i.row_patch.len())
                + std::mem::size_of::<Span>() * (i.col_span.len() + i.row_span.len())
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

    /// The bound of `proxy` over patch `p`.
    #[inline(always)]
    fn bound(inner: &Inner, proxy: &Proxy, p: usize) -> f32 {
        let (pr, pc) = (p / inner.cols, p % inner.cols);
        let (col, row) = (&inner.col_span[pc], &inner.row_span[pr]);
        let dmax = |a: Vec3| row_max(a.y, column_max(a.x, a.z, col), row) + BOUND_MARGIN;
        match *proxy {
            Proxy::Cosine { normal } => larger(dmax(normal), 0.0),
            Proxy::Glossy {
                normal,
                lobe,
                alpha,
            } => {
                if dmax(normal) > 0.0 {
                    ggx_lobe(dmax(lobe), alpha)
                } else {
                    0.0
                }
            }
        }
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
        let p = inner.patch_of(idx, self.width);
        pc * (Self::bound(inner, proxy, p) / norm)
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
        let col_span = (0..cols)
            .map(|k| {
                let a = TAU * col_start[k] as f64 / w as f64;
                let b = TAU * col_start[k + 1] as f64 / w as f64;
                Span::new(a, b)
            })
            .collect();
        let row_span = (0..rows)
            .map(|k| {
                let a = PI * row_start[k] as f64 / h as f64;
                let b = PI * row_start[k + 1] as f64 / h as f64;
                Span::new(a, b)
            })
            .collect();
        let mut share = Vec::with_capacity(cols * rows);
        let mut patches = Vec::with_capacity(cols * rows);
        let mut row_w = Vec::new();
        for pr in 0..rows {
            for pc in 0..cols {
                let (c0, c1) = (col_start[pc] as usize, col_start[pc + 1] as usize);
                let (r0, r1) = (row_start[pr] as usize, row_start[pr + 1] as usize);
                let mut conditional = Vec::with_capacity((c1 - c0 + 1) * (r1 - r0));
                let mut last = Vec::with_capacity(r1 - r0);
                row_w.clear();
                for r in r0..r1 {
                    let (s, l) = push_cdf(&weights[r * w + c0..r * w + c1], &mut conditional);
                    row_w.push(s);
                    last.push(l);
                }
                let mut marginal = Vec::with_capacity(r1 - r0 + 1);
                let (e, marginal_last) = push_cdf(&row_w, &mut marginal);
                share.push(e / total);
                patches.push(Patch {
                    marginal,
                    marginal_last,
                    conditional,
                    last,
                });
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
            col_span,
            row_span,
            share_f32: share.iter().map(|&x| x as f32).collect(),
            share,
            patches,
            plain: ProductFrame::default(),
        };
        let mut plain = ProductFrame {
            bound: vec![1.0; inner.share.len()],
            ..ProductFrame::default()
        };
        plain.finish(&inner);
        inner.plain = plain;
        inner
    }

    #[inline(always)]
    fn patch_of(&self, idx: u32, width: usize) -> usize {
        let (row, col) = (idx as usize / width, idx as usize % width);
        self.row_patch[row] as usize * self.cols + self.col_patch[col] as usize
    }
}

/// One shading point's part of the product: the patches' bounds and their CDF.
#[derive(Clone, Debug, Default)]
pub struct ProductFrame {
    bound: Vec<f32>,
    /// `pi_p B_p` of each patch.
    w: Vec<f32>,
    /// The sum of `w` over each patch row (in column order), and their prefix sums (`rows + 1`
    /// values from 0 to `total`): a patch is picked by row, then by column in its row.
    row_sum: Vec<f64>,
    row_cdf: Vec<f64>,
    total: f64,
    /// The last patch row of positive probability.
    last_row: u32,
    /// `sum_q pi_q B_q`, or 0 where it is zero (the map alone is used then).
    norm: f32,
    /// The largest `h(phi)` of each patch column, for the normal and for the lobe.
    col_n: Vec<f32>,
    col_l: Vec<f32>,
}

impl ProductFrame {
    /// Computes the bounds of `proxy` over every patch of `sampler` and their CDF. The bounds
    /// are those of `ProductSampler::bound`, bit for bit: the column maxima once per column,
    /// then one row maximum per patch.
    pub fn set(&mut self, sampler: &ProductSampler, proxy: &Proxy) {
        set_kernel(self, sampler, proxy);
    }

    #[inline(always)]
    fn set_inline(&mut self, sampler: &ProductSampler, proxy: &Proxy) {
        let Some(inner) = &sampler.inner else {
            return;
        };
        let (cols, n) = (inner.cols, inner.share.len());
        self.bound.resize(n, 0.0);
        self.col_n.resize(cols, 0.0);
        self.col_l.resize(cols, 0.0);
        let colmax = |a: Vec3, out: &mut [f32]| {
            for (o, span) in out.iter_mut().zip(&inner.col_span) {
                *o = column_max(a.x, a.z, span);
            }
        };
        match *proxy {
            Proxy::Cosine { normal } => {
                colmax(normal, &mut self.col_n);
                for (b, row) in self.bound.chunks_exact_mut(cols).zip(&inner.row_span) {
                    for (b, &h) in b.iter_mut().zip(&self.col_n) {
                        *b = larger(row_max(normal.y, h, row) + BOUND_MARGIN, 0.0);
                    }
                }
            }
            Proxy::Glossy {
                normal,
                lobe,
                alpha,
            } => {
                colmax(normal, &mut self.col_n);
                colmax(lobe, &mut self.col_l);
                for (b, row) in self.bound.chunks_exact_mut(cols).zip(&inner.row_span) {
                    for ((b, &hn), &hl) in b.iter_mut().zip(&self.col_n).zip(&self.col_l) {
                        let up = row_max(normal.y, hn, row) + BOUND_MARGIN;
                        let l = ggx_lobe(row_max(lobe.y, hl, row) + BOUND_MARGIN, alpha);
                        *b = if up > 0.0 { l } else { 0.0 };
                    }
                }
            }
        }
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
    /// Only the patch rows are summed in sequence (a few independent chains of `cols` adds);
    /// the columns of the chosen row are scanned when a sample needs them.
    #[inline(always)]
    fn prefix(&mut self, inner: &Inner) -> f64 {
        let cols = inner.cols;
        self.w.resize(self.bound.len(), 0.0);
        for ((w, &s), &b) in self.w.iter_mut().zip(&inner.share_f32).zip(&self.bound) {
            *w = s * b;
        }
        self.row_sum.clear();
        self.row_sum.extend(
            self.w
                .chunks_exact(cols)
                .map(|r| r.iter().fold(0.0f64, |a, &x| a + x as f64)),
        );
        self.row_cdf.clear();
        self.row_cdf.push(0.0);
        let mut acc = 0.0f64;
        let mut last = 0;
        for (k, &r) in self.row_sum.iter().enumerate() {
            acc += r;
            if r > 0.0 {
                last = k;
            }
            self.row_cdf.push(acc);
        }
        self.total = acc;
        self.last_row = last as u32;
        acc
    }

    /// The patch of `x` in `[0, 1]` and the offset inside it (never a patch of zero probability;
    /// `x = 1` gives the far end of the last one): the patch row by the row CDF, then the
    /// column by a scan of the row's `w`.
    #[inline(always)]
    fn pick(&self, cols: usize, x: f64) -> (usize, f64) {
        let target = x * self.total;
        let (r, t) = if x >= 1.0 || target >= self.total {
            (self.last_row as usize, 1.0)
        } else {
            let k = search_flat(&self.row_cdf, self.row_sum.len(), target);
            let (a, b) = (self.row_cdf[k], self.row_cdf[k + 1]);
            (k, ((target - a) / (b - a)).clamp(0.0, 1.0))
        };
        let row = &self.w[r * cols..(r + 1) * cols];
        let target = t * self.row_sum[r];
        let mut acc = 0.0f64;
        let mut last = 0;
        for (c, &w) in row.iter().enumerate() {
            let next = acc + w as f64;
            if w > 0.0 {
                if target < next {
                    return (
                        r * cols + c,
                        ((target - acc) / (next - acc)).clamp(0.0, 1.0),
                    );
                }
                last = c;
            }
            acc = next;
        }
        (r * cols + last, 1.0)
    }

    /// `sum_q pi_q B_q` (0: the map alone is sampled), for [`ProductSampler::pdf_with`].
    pub fn norm(&self) -> f32 {
        self.norm
    }

    /// Heap memory of the frame.
    pub fn memory_bytes(&self) -> usize {
        4 * (self.bound.capacity() + self.col_n.capacity() + self.col_l.capacity())
            + 4 * self.w.capacity()
            + 8 * (self.row_sum.capacity() + self.row_cdf.capacity())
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
        let u = sanitize(u);
        let (p, t) = self.pick(inner.cols, u.x as f64);
        let patch = &inner.patches[p];
        let (pr, pc) = (p / inner.cols, p % inner.cols);
        let pw = (inner.col_start[pc + 1] - inner.col_start[pc]) as usize;
        let (sr, ty) = sample_flat(&patch.marginal, patch.marginal_last, u.y as f64);
        let row_cdf = &patch.conditional[sr * (pw + 1)..(sr + 1) * (pw + 1)];
        let (sc, tx) = sample_flat(row_cdf, patch.last[sr], t);
        let row = inner.row_start[pr] + sr as u32;
        let col = inner.col_start[pc] + sc as u32;
        let (d, pc_pdf) = inner.table.place_checked_inline(row, col, tx, ty);
        (d, self.scale(pc_pdf, p))
    }

    #[inline]
    fn scale(&self, pc_pdf: f32, p: usize) -> f32 {
        if self.norm > 0.0 {
            pc_pdf * (self.bound[p] / self.norm)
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
        for i in 0..u.len() {
            frame.set_inline(sampler, &proxies[i]);
            (dirs[i], pdf[i]) = frame.sample_inline(sampler, u[i]);
            norms[i] = frame.norm;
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
        for i in 0..dirs.len() {
            pdf[i] = sampler.pdf_with_inline(&proxies[i], norms[i], dirs[i]);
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
