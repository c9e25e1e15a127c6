//! The arithmetic under the native evaluator: dense layers as one matrix product per batch
//! (hand-written AVX-512 and AVX2 + FMA kernels that also apply what follows the layer, see
//! [`Dense::forward_fused`]; elsewhere `matrixmultiply`), and branch-free `exp`, `ln`, `sin` and `sincos` (float32) that the compiler
//! vectorizes over a batch.
//!
//! The batch loops are compiled three times (the `multiversion` crate, as the tabular kernels):
//! for the baseline target, with AVX2 and FMA, and with AVX-512, the one the CPU has chosen at
//! run time. The elementwise loops give the same numbers on all three (Rust never contracts
//! `a * b + c` into a fused multiply-add on its own); the matrix products and the `exp` and `ln`
//! of the spline use fused multiply-adds where the CPU has them (one rounding per step, not two).

use multiversion::{multiversion, target::selected_target};

/// A dense layer `y = W x + b` (`W` is `[n_out, n_in]`, PyTorch's layout), on a batch held
/// feature-major: `x` is `[n_in, n]` (each input channel's values over the batch in one row).
///
/// Feature-major activations and the transposed weights kept here make every operand of the
/// product contiguous the way `matrixmultiply` packs it (its fast copy path), so packing is a
/// memcpy rather than a gather.
#[derive(Clone, Debug)]
pub(crate) struct Dense {
    pub n_in: usize,
    pub n_out: usize,
    /// `W^T`, `[n_in, n_out]` row-major: `wt[l * n_out + j] = W[j, l]`.
    wt: Vec<f32>,
    b: Vec<f32>,
}

impl Dense {
    /// From PyTorch's `weight` (`[n_out, n_in]`, row-major) and `bias` (`[n_out]`).
    pub fn new(n_in: usize, n_out: usize, w: &[f32], b: Vec<f32>) -> Dense {
        assert_eq!(w.len(), n_in * n_out);
        assert_eq!(b.len(), n_out);
        let mut wt = vec![0.0; n_in * n_out];
        for j in 0..n_out {
            for l in 0..n_in {
                wt[l * n_out + j] = w[j * n_in + l];
            }
        }
        Dense { n_in, n_out, wt, b }
    }

    /// Scales output channel `j` (its weights and bias) by `scale[j]` and adds `shift[j]` to its
    /// bias: a following per-channel affine map (batch norm in eval mode) folded in.
    pub fn fold_affine(&mut self, scale: &[f32], shift: &[f32]) {
        for row in self.wt.chunks_exact_mut(self.n_out) {
            for (w, s) in row.iter_mut().zip(scale) {
                *w *= s;
            }
        }
        for ((b, s), t) in self.b.iter_mut().zip(scale).zip(shift) {
            *b = *b * s + t;
        }
    }

    /// Feature-major in and out: `x` is `[n_in, n]`, `y` is `[n_out, n]`.
    pub fn forward(&self, x: &[f32], y: &mut [f32], n: usize) {
        self.forward_fused(x, y, n, Epilogue::default());
    }

    /// [`Self::forward`] with the work that follows a layer done on its outputs while they are
    /// in registers (see [`Epilogue`]): `y = act(W x + b)`, or `y += W x + b` with
    /// `residual`, then `then` receives `relu(y * scale + shift)` per output channel.
    ///
    /// On a CPU with AVX-512 this is one hand-written kernel (tiles of 8 output channels by 32
    /// points, 16 accumulators, operands read in place: no packing), with AVX2 + FMA its 256-bit
    /// twin (tiles of 6 channels by 16 points; the same bits); elsewhere `matrixmultiply` and the
    /// elementwise loops. The kernels and `matrixmultiply` round differently (fused
    /// multiply-adds, the order of the sums) within float32 rounding of each product.
    pub fn forward_fused(&self, x: &[f32], y: &mut [f32], n: usize, ep: Epilogue<'_>) {
        self.fused_on(x, y, n, ep, true);
    }

    /// [`Self::forward_fused`], on a hand-written kernel only where `simd` (and the CPU has one).
    fn fused_on(&self, x: &[f32], y: &mut [f32], n: usize, ep: Epilogue<'_>, simd: bool) {
        let (k, m) = (self.n_in, self.n_out);
        assert!(x.len() >= n * k && y.len() >= n * m);
        if let Some((scale, shift, out)) = &ep.then {
            assert!(scale.len() == m && shift.len() == m && out.len() >= n * m);
        }
        if n == 0 {
            return;
        }
        #[cfg(target_arch = "x86_64")]
        if simd && k > 4 && std::arch::is_x86_feature_detected!("avx512f") {
            // SAFETY: the CPU has AVX-512F (checked); the lengths are checked above.
            unsafe { avx512::dense(&self.wt, &self.b, k, m, x, y, n, ep) };
            return;
        }
        #[cfg(target_arch = "x86_64")]
        if simd
            && k > 4
            && std::arch::is_x86_feature_detected!("avx2")
            && std::arch::is_x86_feature_detected!("fma")
        {
            // SAFETY: the CPU has AVX2 and FMA (checked); the lengths are checked above.
            unsafe { avx2::dense(&self.wt, &self.b, k, m, x, y, n, ep) };
            return;
        }
        let yv = &mut y[..n * m];
        // y = b (or y += b), then the product accumulates onto it.
        for (row, &b) in yv.chunks_exact_mut(n).zip(&self.b) {
            if ep.residual {
                row.iter_mut().for_each(|v| *v += b);
            } else {
                row.fill(b);
            }
        }
        self.product(x, yv, n);
        if ep.relu {
            relu(yv);
        }
        if let Some((scale, shift, out)) = ep.then {
            affine_relu(yv, scale, shift, &mut out[..n * m]);
        }
    }

    /// `y += W x` (feature-major), through `matrixmultiply` or plain loops for a thin `W` (a
    /// product this thin is cheaper as loops than packed for a kernel).
    fn product(&self, x: &[f32], y: &mut [f32], n: usize) {
        let (k, m) = (self.n_in, self.n_out);
        if k <= 4 {
            for (j, row) in y[..n * m].chunks_exact_mut(n).enumerate() {
                for l in 0..k {
                    axpy(self.wt[l * m + j], &x[l * n..(l + 1) * n], row);
                }
            }
            return;
        }
        // Y (m x n) = W (m x k, stored transposed: row stride 1, column stride m) times
        // X (k x n, row stride n): both packed by straight copies.
        // SAFETY: `wt` holds m * k values, `x` at least k * n, `y` at least m * n (the callers
        // check); the strides stay inside them; `y` does not overlap the inputs.
        unsafe {
            matrixmultiply::sgemm(
                m,
                k,
                n,
                1.0,
                self.wt.as_ptr(),
                1,
                m as isize,
                x.as_ptr(),
                n as isize,
                1,
                1.0,
                y.as_mut_ptr(),
                n as isize,
                1,
            );
        }
    }

    /// Feature-major in, batch-major out: `x` is `[n_in, n]`, `y` is `[n, n_out]` (one point's
    /// outputs together, as the spline reads them).
    pub fn forward_to_rows(&self, x: &[f32], y: &mut [f32], n: usize) {
        let (k, m) = (self.n_in, self.n_out);
        assert!(x.len() >= n * k && y.len() >= n * m);
        for row in y[..n * m].chunks_exact_mut(m) {
            row.copy_from_slice(&self.b);
        }
        if n == 0 {
            return;
        }
        // Y (n x m) = X^T (n x k: row stride 1, column stride n) times W^T (k x m, row stride m).
        // SAFETY: as in `forward`, with the operands' roles swapped.
        unsafe {
            matrixmultiply::sgemm(
                n,
                k,
                m,
                1.0,
                x.as_ptr(),
                1,
                n as isize,
                self.wt.as_ptr(),
                m as isize,
                1,
                1.0,
                y.as_mut_ptr(),
                m as isize,
                1,
            );
        }
    }
}

/// What [`Dense::forward_fused`] does with a layer's outputs.
#[derive(Debug, Default)]
pub(crate) struct Epilogue<'a> {
    /// `y = relu(W x + b)` (NaN stays NaN).
    pub relu: bool,
    /// `y += W x + b` (a residual connection; `relu` then applies to the sum).
    pub residual: bool,
    /// Also writes `relu(y * scale + shift)` (per output channel: a batch norm and ReLU) here.
    pub then: Option<(&'a [f32], &'a [f32], &'a mut [f32])>,
}

#[cfg(target_arch = "x86_64")]
mod avx512 {
    use super::Epilogue;
    use std::arch::x86_64::*;

    /// Output channels per tile.
    const MR: usize = 8;
    /// Points per tile (two registers).
    const NR: usize = 32;

    /// The mask of the first `c` of 16 lanes.
    #[inline]
    fn lanes(c: usize) -> __mmask16 {
        if c >= 16 {
            0xFFFF
        } else {
            ((1u32 << c) - 1) as __mmask16
        }
    }

    /// `Y = epilogue(W X + b)` (see [`super::Dense::forward_fused`]): `wt` is `W^T` (`[k, m]`),
    /// `x` feature-major `[k, n]`, `y` `[m, n]`.
    ///
    /// # Safety
    /// The CPU has AVX-512F; `wt` holds `k * m` values, `b` `m`, `x` `k * n`, `y` (and `then`'s
    /// output) `m * n`, `then`'s scale and shift `m`.
    #[allow(clippy::too_many_arguments)]
    #[target_feature(enable = "avx512f")]
    pub(super) unsafe fn dense(
        wt: &[f32],
        b: &[f32],
        k: usize,
        m: usize,
        x: &[f32],
        y: &mut [f32],
        n: usize,
        mut ep: Epilogue<'_>,
    ) {
        for c0 in (0..n).step_by(NR) {
            let masks = [lanes(n - c0), lanes((n - c0).saturating_sub(16))];
            let mut j0 = 0;
            // SAFETY (both): this function's contract; `c0 < n`, and the tiles' channels
            // `j0..j0 + R` stay below `m`.
            while j0 + MR <= m {
                unsafe { tile::<MR>(wt, b, k, m, x, y, n, c0, j0, masks, &mut ep) };
                j0 += MR;
            }
            while j0 < m {
                unsafe { tile::<1>(wt, b, k, m, x, y, n, c0, j0, masks, &mut ep) };
                j0 += 1;
            }
        }
    }

    /// The epilogue of one tile: bias, residual, ReLU, and the next block's batch norm + ReLU.
    /// Writes `y` (and `then`'s output) at channels `j0..j0 + R`, points `c0..c0 + 32` where
    /// `masks` has lanes.
    ///
    /// # Safety
    /// The CPU has AVX-512F; `b` (and `then`'s scale and shift) hold at least `j0 + R` values;
    /// `y` (and `then`'s output) hold at least `(j0 + R) * n` values; the lanes of `masks` are
    /// points below `n` (`masks` as [`dense`] makes them for `c0`).
    #[allow(clippy::too_many_arguments)]
    #[inline]
    #[target_feature(enable = "avx512f")]
    unsafe fn store<const R: usize>(
        acc: &[[__m512; 2]; R],
        b: &[f32],
        y: &mut [f32],
        n: usize,
        c0: usize,
        j0: usize,
        masks: [__mmask16; 2],
        ep: &mut Epilogue<'_>,
    ) {
        let zero = _mm512_setzero_ps();
        for (r, a) in acc.iter().enumerate() {
            let j = j0 + r;
            // Pointers by wrapping arithmetic: the lanes `masks` leaves out may lie past the
            // end of a row (and of the buffer); masked loads and stores never touch them.
            let yr = y.as_mut_ptr().wrapping_add(j * n + c0);
            for (h, &mask) in masks.iter().enumerate() {
                let p = yr.wrapping_add(16 * h);
                // (W x) + b, then h + that: the sums in the order of the separate steps.
                let mut v = _mm512_add_ps(a[h], _mm512_set1_ps(b[j]));
                if ep.residual {
                    // SAFETY: the lanes of `mask` are points of row `j` of `y` (the contract).
                    v = _mm512_add_ps(unsafe { _mm512_maskz_loadu_ps(mask, p) }, v);
                }
                if ep.relu {
                    // max(0, v) returns v where v is NaN.
                    v = _mm512_max_ps(zero, v);
                }
                // SAFETY: as the load.
                unsafe { _mm512_mask_storeu_ps(p, mask, v) };
                if let Some((scale, shift, out)) = &mut ep.then {
                    // Rounded after the product and after the sum, as `affine_relu`.
                    let t = _mm512_mul_ps(v, _mm512_set1_ps(scale[j]));
                    let t = _mm512_add_ps(t, _mm512_set1_ps(shift[j]));
                    let q = out.as_mut_ptr().wrapping_add(j * n + c0 + 16 * h);
                    // SAFETY: the lanes of `mask` are points of row `j` of `then`'s output.
                    unsafe { _mm512_mask_storeu_ps(q, mask, _mm512_max_ps(zero, t)) };
                }
            }
        }
    }

    /// Output channels `j0..j0 + R` at points `c0..c0 + 32` (the lanes of `masks`): the
    /// product accumulated in registers, then [`store`].
    ///
    /// # Safety
    /// As [`store`], and `wt` holds `k * m` values with `j0 + R <= m`, `x` holds `k * n`.
    #[allow(clippy::too_many_arguments)]
    #[inline]
    #[target_feature(enable = "avx512f")]
    unsafe fn tile<const R: usize>(
        wt: &[f32],
        b: &[f32],
        k: usize,
        m: usize,
        x: &[f32],
        y: &mut [f32],
        n: usize,
        c0: usize,
        j0: usize,
        masks: [__mmask16; 2],
        ep: &mut Epilogue<'_>,
    ) {
        let mut acc = [[_mm512_setzero_ps(); 2]; R];
        let (wp, xp) = (wt.as_ptr(), x.as_ptr());
        for l in 0..k {
            // Row l of X from point c0 (wrapping: the lanes `masks` leaves out may lie past the
            // buffer's end, and masked loads never touch them).
            let xr = xp.wrapping_add(l * n + c0);
            // SAFETY: the masked lanes are points below `n` of row `l < k` (the contract).
            let (x0, x1) = unsafe {
                (
                    _mm512_maskz_loadu_ps(masks[0], xr),
                    _mm512_maskz_loadu_ps(masks[1], xr.wrapping_add(16)),
                )
            };
            let w = wp.wrapping_add(l * m + j0);
            for (r, a) in acc.iter_mut().enumerate() {
                // SAFETY: W^T[l, j0 + r] lies inside its k * m values (`j0 + R <= m`).
                let wv = _mm512_set1_ps(unsafe { *w.add(r) });
                a[0] = _mm512_fmadd_ps(wv, x0, a[0]);
                a[1] = _mm512_fmadd_ps(wv, x1, a[1]);
            }
        }
        // SAFETY: this function's contract.
        unsafe { store(&acc, b, y, n, c0, j0, masks, ep) };
    }
}

/// The AVX2 + FMA twin of [`avx512`]: tiles of 6 output channels by 16 points (12 accumulators
/// of 8 lanes, two rows of `X` and one broadcast weight: 15 of the 16 registers), the same sums in
/// the same order (one fused multiply-add per input from zero, then the bias), so the two kernels
/// give the same bits. Tails of the batch go through masked loads and stores.
#[cfg(target_arch = "x86_64")]
mod avx2 {
    use super::Epilogue;
    use std::arch::x86_64::*;

    /// Output channels per tile.
    const MR: usize = 6;
    /// Points per tile (two registers).
    const NR: usize = 16;

    /// The mask of the first `c` of 8 lanes (a lane's sign bit set where it is kept).
    #[inline]
    #[target_feature(enable = "avx2")]
    fn lanes(c: usize) -> __m256i {
        let c = c.min(8) as i32;
        _mm256_cmpgt_epi32(
            _mm256_set1_epi32(c),
            _mm256_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7),
        )
    }

    /// As [`super::avx512::dense`].
    ///
    /// # Safety
    /// The CPU has AVX2 and FMA; `wt` holds `k * m` values, `b` `m`, `x` `k * n`, `y` (and
    /// `then`'s output) `m * n`, `then`'s scale and shift `m`.
    #[allow(clippy::too_many_arguments)]
    #[target_feature(enable = "avx2,fma")]
    pub(super) unsafe fn dense(
        wt: &[f32],
        b: &[f32],
        k: usize,
        m: usize,
        x: &[f32],
        y: &mut [f32],
        n: usize,
        mut ep: Epilogue<'_>,
    ) {
        for c0 in (0..n).step_by(NR) {
            let rest = n - c0;
            let masks = [lanes(rest), lanes(rest.saturating_sub(8))];
            let full = rest >= NR;
            let mut j0 = 0;
            // SAFETY (all): this function's contract; `c0 < n`, and the tiles' channels
            // `j0..j0 + R` stay below `m`.
            unsafe {
                while j0 + MR <= m {
                    tile::<MR>(wt, b, k, m, x, y, n, c0, j0, masks, full, &mut ep);
                    j0 += MR;
                }
                match m - j0 {
                    5 => tile::<5>(wt, b, k, m, x, y, n, c0, j0, masks, full, &mut ep),
                    4 => tile::<4>(wt, b, k, m, x, y, n, c0, j0, masks, full, &mut ep),
                    3 => tile::<3>(wt, b, k, m, x, y, n, c0, j0, masks, full, &mut ep),
                    2 => tile::<2>(wt, b, k, m, x, y, n, c0, j0, masks, full, &mut ep),
                    1 => tile::<1>(wt, b, k, m, x, y, n, c0, j0, masks, full, &mut ep),
                    _ => {}
                }
            }
        }
    }

    /// Loads 8 floats from `p`, only the lanes of `mask` unless `full`.
    ///
    /// # Safety
    /// The CPU has AVX2; the 8 floats (`full`) or the lanes of `mask` lie inside an allocation.
    #[inline]
    #[target_feature(enable = "avx2")]
    unsafe fn load(p: *const f32, mask: __m256i, full: bool) -> __m256 {
        // SAFETY: the contract.
        unsafe {
            if full {
                _mm256_loadu_ps(p)
            } else {
                _mm256_maskload_ps(p, mask)
            }
        }
    }

    /// Stores `v` at `p`, only the lanes of `mask` unless `full`.
    ///
    /// # Safety
    /// As [`load`], for writing.
    #[inline]
    #[target_feature(enable = "avx2")]
    unsafe fn save(p: *mut f32, mask: __m256i, full: bool, v: __m256) {
        // SAFETY: the contract.
        unsafe {
            if full {
                _mm256_storeu_ps(p, v)
            } else {
                _mm256_maskstore_ps(p, mask, v)
            }
        }
    }

    /// The epilogue of one tile, as [`super::avx512`]'s.
    ///
    /// # Safety
    /// The CPU has AVX2; `b` (and `then`'s scale and shift) hold at least `j0 + R` values; `y`
    /// (and `then`'s output) hold at least `(j0 + R) * n` values; the lanes of `masks` are
    /// points below `n`, all 16 where `full`.
    #[allow(clippy::too_many_arguments)]
    #[inline]
    #[target_feature(enable = "avx2,fma")]
    unsafe fn store<const R: usize>(
        acc: &[[__m256; 2]; R],
        b: &[f32],
        y: &mut [f32],
        n: usize,
        c0: usize,
        j0: usize,
        masks: [__m256i; 2],
        full: bool,
        ep: &mut Epilogue<'_>,
    ) {
        let zero = _mm256_setzero_ps();
        for (r, a) in acc.iter().enumerate() {
            let j = j0 + r;
            // Wrapping pointers: the lanes `masks` leaves out may lie past the buffer's end.
            let yr = y.as_mut_ptr().wrapping_add(j * n + c0);
            for (h, &mask) in masks.iter().enumerate() {
                let p = yr.wrapping_add(8 * h);
                let mut v = _mm256_add_ps(a[h], _mm256_set1_ps(b[j]));
                if ep.residual {
                    // SAFETY: the kept lanes are points of row `j` of `y` (the contract).
                    v = _mm256_add_ps(unsafe { load(p, mask, full) }, v);
                }
                if ep.relu {
                    // max(0, v) returns v where v is NaN (the second operand).
                    v = _mm256_max_ps(zero, v);
                }
                // SAFETY: as the load.
                unsafe { save(p, mask, full, v) };
                if let Some((scale, shift, out)) = &mut ep.then {
                    let t = _mm256_mul_ps(v, _mm256_set1_ps(scale[j]));
                    let t = _mm256_add_ps(t, _mm256_set1_ps(shift[j]));
                    let q = out.as_mut_ptr().wrapping_add(j * n + c0 + 8 * h);
                    // SAFETY: the kept lanes are points of row `j` of `then`'s output.
                    unsafe { save(q, mask, full, _mm256_max_ps(zero, t)) };
                }
            }
        }
    }

    /// Output channels `j0..j0 + R` at points `c0..c0 + 16`: the product accumulated in
    /// registers, then [`store`].
    ///
    /// # Safety
    /// As [`store`], and `wt` holds `k * m` values with `j0 + R <= m`, `x` holds `k * n`.
    #[allow(clippy::too_many_arguments)]
    #[inline]
    #[target_feature(enable = "avx2,fma")]
    unsafe fn tile<const R: usize>(
        wt: &[f32],
        b: &[f32],
        k: usize,
        m: usize,
        x: &[f32],
        y: &mut [f32],
        n: usize,
        c0: usize,
        j0: usize,
        masks: [__m256i; 2],
        full: bool,
        ep: &mut Epilogue<'_>,
    ) {
        let mut acc = [[_mm256_setzero_ps(); 2]; R];
        let (wp, xp) = (wt.as_ptr(), x.as_ptr());
        for l in 0..k {
            let xr = xp.wrapping_add(l * n + c0);
            // SAFETY: the kept lanes are points below `n` of row `l < k` (the contract).
            let (x0, x1) = unsafe {
                (
                    load(xr, masks[0], full),
                    load(xr.wrapping_add(8), masks[1], full),
                )
            };
            let w = wp.wrapping_add(l * m + j0);
            for (r, a) in acc.iter_mut().enumerate() {
                // SAFETY: W^T[l, j0 + r] lies inside its k * m values (`j0 + R <= m`).
                let wv = _mm256_set1_ps(unsafe { *w.add(r) });
                a[0] = _mm256_fmadd_ps(wv, x0, a[0]);
                a[1] = _mm256_fmadd_ps(wv, x1, a[1]);
            }
        }
        // SAFETY: this function's contract.
        unsafe { store(&acc, b, y, n, c0, j0, masks, full, ep) };
    }
}

#[multiversion(targets(
    "x86_64+avx512f+avx512bw+avx512vl+avx512dq+avx2+fma+bmi1+bmi2+lzcnt+popcnt",
    "x86_64+avx2+fma+bmi1+bmi2+lzcnt+popcnt",
))]
pub(crate) fn axpy(a: f32, x: &[f32], y: &mut [f32]) {
    for (v, &u) in y.iter_mut().zip(x) {
        *v += a * u;
    }
}

#[multiversion(targets(
    "x86_64+avx512f+avx512bw+avx512vl+avx512dq+avx2+fma+bmi1+bmi2+lzcnt+popcnt",
    "x86_64+avx2+fma+bmi1+bmi2+lzcnt+popcnt",
))]
pub(crate) fn relu(x: &mut [f32]) {
    for v in x.iter_mut() {
        // NaN stays NaN (as in the graphs' Relu).
        *v = if *v < 0.0 { 0.0 } else { *v };
    }
}

#[multiversion(targets(
    "x86_64+avx512f+avx512bw+avx512vl+avx512dq+avx2+fma+bmi1+bmi2+lzcnt+popcnt",
    "x86_64+avx2+fma+bmi1+bmi2+lzcnt+popcnt",
))]
pub(crate) fn affine_relu(x: &[f32], scale: &[f32], shift: &[f32], y: &mut [f32]) {
    // Feature-major: row j of x (one channel over the batch) to
    // relu(x * scale[j] + shift[j]).
    let n = x.len() / scale.len();
    for (j, (xr, yr)) in x.chunks_exact(n).zip(y.chunks_exact_mut(n)).enumerate() {
        let (a, b) = (scale[j], shift[j]);
        for (u, v) in xr.iter().zip(yr.iter_mut()) {
            let t = u * a + b;
            *v = if t < 0.0 { 0.0 } else { t };
        }
    }
}

#[multiversion(targets(
    "x86_64+avx512f+avx512bw+avx512vl+avx512dq+avx2+fma+bmi1+bmi2+lzcnt+popcnt",
    "x86_64+avx2+fma+bmi1+bmi2+lzcnt+popcnt",
))]
pub(crate) fn sin_scaled(x: &mut [f32], omega: f32) {
    // x = sin(omega * x), the product rounded to float32 first (as the graphs compute it).
    if selected_target!().supports_feature_str("fma") {
        x.iter_mut().for_each(|v| *v = sin_f32::<true>(omega * *v));
    } else {
        x.iter_mut().for_each(|v| *v = sin_f32::<false>(omega * *v));
    }
}

// 1.5 * 2^23: adding and subtracting it rounds a float32 of magnitude below 2^22 to an integer.
const ROUND_F32: f32 = 12_582_912.0;
// pi / 2 in three float32 parts (Cephes' split of pi / 4, doubled): the first two have few
// significant bits, so `q * PIO2_1` and `q * PIO2_2` are exact for the quadrants that occur.
const PIO2_1: f32 = 1.570_312_5;
const PIO2_2: f32 = 4.837_513e-4;
const PIO2_3: f32 = (std::f64::consts::FRAC_PI_2 - PIO2_1 as f64 - PIO2_2 as f64) as f32;

// pi in three float32 parts (Cephes' split of pi / 4, times 4): the first two have few
// significant bits, so `j * PI_1` and `j * PI_2` are exact for the half-turns that occur.
const PI_1: f32 = 3.140_625;
const PI_2: f32 = 9.675_026e-4;
const PI_3: f32 = (std::f64::consts::PI - PI_1 as f64 - PI_2 as f64) as f32;
/// `(-1)^k / (2k + 1)!` for `k = 1..=6`: the Taylor series of `sin r / r - 1` in `r^2`; on
/// `|r| <= pi / 2` the first omitted term is below 7e-10.
const SIN_TAYLOR: [f32; 6] = [
    -1.0 / 6.0,
    1.0 / 120.0,
    -1.0 / 5040.0,
    1.0 / 362_880.0,
    -1.0 / 39_916_800.0,
    1.0 / 6_227_020_800.0,
];

/// `sin(x)` in float32 without branches (vectorizable): Cody-Waite reduction by half-turns to
/// `|r| <= pi / 2`, `sin x = (-1)^j sin r`, one odd polynomial. An absolute error below 2.5e-7
/// for |x| < 8192, the range a SIREN's pre-activations stay far inside. `FMA` as for
/// [`exp_neg_f64`].
#[inline(always)]
pub(crate) fn sin_f32<const FMA: bool>(x: f32) -> f32 {
    let t = x * std::f32::consts::FRAC_1_PI + ROUND_F32;
    let q = t.to_bits(); // the half-turn j in its low bits
    let j = t - ROUND_F32;
    let r = ((x - j * PI_1) - j * PI_2) - j * PI_3;
    let z = r * r;
    let p = SIN_TAYLOR.iter().rev().fold(
        0.0,
        |p: f32, &c| {
            if FMA {
                p.mul_add(z, c)
            } else {
                p * z + c
            }
        },
    );
    let v = if FMA {
        (r * z).mul_add(p, r)
    } else {
        r * z * p + r
    };
    // Odd j: the sign bit flipped.
    f32::from_bits(v.to_bits() ^ (q << 31))
}

/// `(sin x, cos x)` in float32 without branches, one reduction for both: Cody-Waite reduction to
/// `|r| <= pi / 4` and Cephes' minimax polynomials (`sinf`, `cosf`). An absolute error below
/// 2.5e-7 for |x| < 8192.
#[inline(always)]
pub(crate) fn sincos_f32(x: f32) -> (f32, f32) {
    let t = x * std::f32::consts::FRAC_2_PI + ROUND_F32;
    let q = t.to_bits();
    let j = t - ROUND_F32;
    let r = ((x - j * PIO2_1) - j * PIO2_2) - j * PIO2_3;
    let z = r * r;
    let s = ((-1.951_529_6e-4 * z + 8.332_161e-3) * z - 1.666_665_5e-1) * z * r + r;
    let c = ((2.443_315_7e-5 * z - 1.388_731_6e-3) * z + 4.166_664_6e-2) * z * z - 0.5 * z + 1.0;
    // sin x is +-s or +-c by the quadrant q; cos x = sin(x + pi / 2), the quadrant q + 1.
    let (vs, vc) = if q & 1 == 0 { (s, c) } else { (c, s) };
    let sin = if q & 2 == 0 { vs } else { -vs };
    let cos = if q.wrapping_add(1) & 2 == 0 { vc } else { -vc };
    (sin, cos)
}

#[multiversion(targets(
    "x86_64+avx512f+avx512bw+avx512vl+avx512dq+avx2+fma+bmi1+bmi2+lzcnt+popcnt",
    "x86_64+avx2+fma+bmi1+bmi2+lzcnt+popcnt",
))]
pub(crate) fn sincos_rows(x: &[f32], w: f32, sin: &mut [f32], cos: &mut [f32]) {
    // sin(w x) and cos(w x), the product rounded to float32 first (as the graphs compute it).
    for ((&v, s), c) in x.iter().zip(sin.iter_mut()).zip(cos.iter_mut()) {
        (*s, *c) = sincos_f32(w * v);
    }
}

const LN2_HI_F32: f32 = 0.693_359_4;
const LN2_LO_F32: f32 = -2.121_944_4e-4;

/// Cephes' `expf` polynomial: `exp(r) = 1 + r + r^2 P(r)` on `|r| <= ln(2) / 2`.
const EXP_P: [f32; 6] = [
    1.987_569_1e-4,
    1.398_199_9e-3,
    8.333_452e-3,
    4.166_579_6e-2,
    1.666_666_5e-1,
    0.5,
];

#[inline(always)]
fn fma<const FMA: bool>(a: f32, b: f32, c: f32) -> f32 {
    if FMA {
        a.mul_add(b, c)
    } else {
        a * b + c
    }
}

/// `exp(x)` in float32 for `x <= 0`, about 1 ulp, without branches (vectorizable): Cody-Waite
/// reduction by `ln 2`, Cephes' minimax polynomial. Below -87 it returns `exp(-87)` (1.6e-38)
/// instead of a subnormal or 0, which no sum of a softmax can tell apart; NaN gives NaN. With
/// `FMA` the steps are fused multiply-adds (call it so only where the CPU has them: elsewhere
/// `mul_add` is a library call).
#[inline(always)]
pub(crate) fn exp_neg_f32<const FMA: bool>(x: f32) -> f32 {
    let x = if x < -87.0 { -87.0 } else { x };
    let t = fma::<FMA>(x, std::f32::consts::LOG2_E, ROUND_F32);
    // Wrapping integer arithmetic: no overflow check, so the loops that call this vectorize.
    let n = (t.to_bits() as i32).wrapping_sub(ROUND_F32.to_bits() as i32);
    let j = t - ROUND_F32;
    let r = fma::<FMA>(-j, LN2_LO_F32, fma::<FMA>(-j, LN2_HI_F32, x));
    let p = EXP_P[1..]
        .iter()
        .fold(EXP_P[0], |p, &c| fma::<FMA>(p, r, c));
    let e = fma::<FMA>(p, r * r, r) + 1.0;
    let scale = f32::from_bits((n.wrapping_add(127) as u32) << 23);
    e * scale
}

/// Cephes' `logf` polynomial: `ln(1 + f) = f - f^2 / 2 + f^3 P(f)` on `[sqrt(1/2) - 1,
/// sqrt(2) - 1)`.
const LN_P: [f32; 9] = [
    7.037_683_6e-2,
    -1.151_461e-1,
    1.167_699_9e-1,
    -1.242_014_1e-1,
    1.424_932_3e-1,
    -1.666_805_8e-1,
    2.000_071_4e-1,
    -2.499_999_4e-1,
    0.333_333_3,
];

/// `ln(x)` in float32 for positive normal `x`, about 1 ulp, without branches (vectorizable):
/// `x = m 2^e` with `m` in `[sqrt(1/2), sqrt(2))`, Cephes' polynomial in `m - 1`. NaN and
/// infinity give themselves; 0, negative and subnormal `x` do not occur where it is used
/// (clamped above 1e-30). `FMA` as for [`exp_neg_f32`].
#[inline(always)]
pub(crate) fn ln_f32<const FMA: bool>(x: f32) -> f32 {
    const MANTISSA: u32 = (1 << 23) - 1;
    let bits = x.to_bits();
    let mut e = ((bits >> 23) & 0xFF) as i32 - 127;
    let mut m = f32::from_bits((bits & MANTISSA) | 0x3F80_0000); // [1, 2)
    let big = m > std::f32::consts::SQRT_2;
    m = if big { m * 0.5 } else { m };
    e += big as i32;
    let f = m - 1.0;
    let z = f * f;
    let p = LN_P[1..].iter().fold(LN_P[0], |p, &c| fma::<FMA>(p, f, c));
    let ef = e as f32;
    // Small to large: f^3 P, e ln2_lo, -f^2 / 2, then f and e ln2_hi.
    let y = fma::<FMA>(ef, LN2_LO_F32, f * z * p);
    let y = fma::<FMA>(-0.5, z, y);
    let r = fma::<FMA>(ef, LN2_HI_F32, f + y);
    if x.is_finite() {
        r
    } else {
        x
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sin_and_exp_match_the_standard_library() {
        let mut worst_sin = 0.0f64;
        let mut worst_exp = 0.0f64;
        for i in 0..200_001 {
            let x = (i as f32 - 100_000.0) * 1e-3 * 1.7; // [-170, 170]
            for s in [sin_f32::<false>(x), sin_f32::<true>(x)] {
                worst_sin = worst_sin.max((s as f64 - (x as f64).sin()).abs());
            }
            let y = -(i as f32) * 4.3e-4; // [0, -86]
            for e in [exp_neg_f32::<false>(y), exp_neg_f32::<true>(y)] {
                let want = (y as f64).exp();
                worst_exp = worst_exp.max(((e as f64 - want) / want).abs());
            }
        }
        assert!(worst_sin < 2.5e-7, "sin: {worst_sin}");
        // Two float32 ulps (1.2e-7 each near 1).
        assert!(worst_exp < 2.4e-7, "exp: {worst_exp}");
        assert_eq!(exp_neg_f32::<false>(0.0), 1.0);
        assert_eq!(exp_neg_f32::<true>(0.0), 1.0);
        assert!(exp_neg_f32::<false>(-1e6) > 0.0 && exp_neg_f32::<true>(-1e6) < 1e-37);
        assert!(exp_neg_f32::<true>(f32::NAN).is_nan() && sin_f32::<true>(f32::NAN).is_nan());
        assert!(sin_f32::<false>(f32::NAN).is_nan());
        for s in [sin_f32::<false>(8000.0), sin_f32::<true>(8000.0)] {
            assert!((s as f64 - 8000f64.sin()).abs() < 1e-6);
        }
        let mut worst_sc = 0.0f64;
        for i in 0..200_001 {
            let x = (i as f32 - 100_000.0) * 1e-3 * 1.7;
            let (s, c) = sincos_f32(x);
            let x = x as f64;
            worst_sc = worst_sc.max((s as f64 - x.sin()).abs().max((c as f64 - x.cos()).abs()));
        }
        assert!(worst_sc < 2.5e-7, "sincos: {worst_sc}");
        let (s, c) = sincos_f32(f32::NAN);
        assert!(s.is_nan() && c.is_nan());
    }

    #[test]
    fn ln_matches_the_standard_library() {
        let mut worst = 0.0f64;
        let mut x = 1e-30f32;
        while x < 1e30 {
            for y in [x, x * 1.000_1, x * 1.414, x * 1.415, x * 1.999_999] {
                for v in [ln_f32::<false>(y), ln_f32::<true>(y)] {
                    // Relative to max(|ln y|, 1): near y = 1, ln y is small and its absolute
                    // error is what matters.
                    let want = (y as f64).ln();
                    worst = worst.max((v as f64 - want).abs() / want.abs().max(1.0));
                }
            }
            x *= 1.37;
        }
        for i in 0..=10_000 {
            let y = 1.0 + i as f32 / 10_000.0;
            worst = worst.max((ln_f32::<true>(y) as f64 - (y as f64).ln()).abs());
        }
        assert!(worst < 1.5e-7, "ln: {worst}");
        assert_eq!(ln_f32::<true>(1.0), 0.0);
        assert!(ln_f32::<true>(f32::NAN).is_nan() && ln_f32::<false>(f32::NAN).is_nan());
        assert_eq!(ln_f32::<true>(f32::INFINITY), f32::INFINITY);
    }

    #[test]
    fn dense_layers_match_a_plain_product() {
        for (k, m, n) in [(1, 5, 3), (3, 7, 4), (16, 9, 33), (64, 193, 100), (8, 3, 1)] {
            // x feature-major: x[l * n + i] is input l of point i.
            let (w, b, x, _) = layer_inputs(k, m, n);
            let d = Dense::new(k, m, &w, b.clone());
            let mut y = vec![0.0; n * m];
            let mut rows = vec![0.0; n * m];
            d.forward(&x, &mut y, n);
            d.forward_to_rows(&x, &mut rows, n);
            for i in 0..n {
                for j in 0..m {
                    let want: f64 = b[j] as f64
                        + (0..k)
                            .map(|l| x[l * n + i] as f64 * w[j * k + l] as f64)
                            .sum::<f64>();
                    for got in [y[j * n + i], rows[i * m + j]] {
                        let got = got as f64;
                        assert!(
                            (got - want).abs() <= 1e-4 * want.abs().max(1.0),
                            "{got} {want}"
                        );
                    }
                }
            }
        }
    }

    /// A layer of `k` inputs and `m` outputs at `n` points: weights, biases, inputs and a
    /// residual, deterministic and not exact in binary (their products round).
    fn layer_inputs(k: usize, m: usize, n: usize) -> (Vec<f32>, Vec<f32>, Vec<f32>, Vec<f32>) {
        let w = (0..k * m)
            .map(|i| ((i * 37 % 101) as f32 - 50.0) / 63.0)
            .collect();
        let b = (0..m).map(|j| j as f32 * 0.3 - 1.1).collect();
        let x = (0..n * k)
            .map(|i| ((i * 13 % 29) as f32 - 14.0) / 7.0)
            .collect();
        let h0 = (0..n * m)
            .map(|i| ((i * 7 % 11) as f32 - 5.0) / 3.0)
            .collect();
        (w, b, x, h0)
    }

    #[test]
    fn hand_written_kernels_sum_in_one_order() {
        // The AVX-512 and AVX2 kernels: per output, one fused multiply-add per input from zero in
        // input order, then the bias (and the residual after it): bit for bit a scalar loop.
        #[cfg(target_arch = "x86_64")]
        if !(std::arch::is_x86_feature_detected!("avx512f")
            || (std::arch::is_x86_feature_detected!("avx2")
                && std::arch::is_x86_feature_detected!("fma")))
        {
            return;
        }
        #[cfg(not(target_arch = "x86_64"))]
        return;
        for (k, m, n) in [
            (5, 6, 16),
            (33, 64, 625),
            (64, 193, 17),
            (7, 11, 9),
            (64, 1, 1),
        ] {
            let (w, b, x, h0) = layer_inputs(k, m, n);
            let d = Dense::new(k, m, &w, b.clone());
            let mut y = h0.clone();
            let ep = Epilogue {
                residual: true,
                relu: true,
                ..Default::default()
            };
            d.fused_on(&x, &mut y, n, ep, true);
            for j in 0..m {
                for i in 0..n {
                    let mut acc = 0.0f32;
                    for l in 0..k {
                        acc = w[j * k + l].mul_add(x[l * n + i], acc);
                    }
                    let want = (h0[j * n + i] + (acc + b[j])).max(0.0);
                    assert_eq!(
                        y[j * n + i].to_bits(),
                        want.to_bits(),
                        "{k} {m} {n}: {j} {i}"
                    );
                }
            }
        }
    }

    #[test]
    fn fused_layers_match_the_separate_steps_on_both_paths() {
        // Shapes around the tile sizes (8 channels, 32 points), thin and wide layers, tails.
        for (k, m, n) in [
            (5, 8, 32),
            (33, 64, 96),
            (64, 193, 70),
            (64, 64, 1),
            (7, 3, 17),
        ] {
            let (w, b, x, h0) = layer_inputs(k, m, n);
            let scale: Vec<f32> = (0..m).map(|j| 0.5 + j as f32 / m as f32).collect();
            let shift: Vec<f32> = (0..m).map(|j| (j % 3) as f32 - 1.0).collect();
            let d = Dense::new(k, m, &w, b);
            // The steps one by one.
            let mut plain = vec![0.0; n * m];
            d.forward(&x, &mut plain, n);
            let close = |got: f32, want: f32| (got - want).abs() <= 1e-5 * want.abs().max(1.0);
            for simd in [false, true] {
                let mut y = vec![f32::NAN; n * m];
                d.fused_on(&x, &mut y, n, Epilogue::default(), simd);
                assert!(
                    y.iter().zip(&plain).all(|(&g, &w)| close(g, w)),
                    "{k} {m} {n}"
                );
                let mut y = vec![f32::NAN; n * m];
                let relu_on = Epilogue {
                    relu: true,
                    ..Default::default()
                };
                d.fused_on(&x, &mut y, n, relu_on, simd);
                assert!(y.iter().zip(&plain).all(|(&g, &w)| close(g, w.max(0.0))));
                // Residual, then a batch norm and ReLU of the sum into a second output.
                let mut y = h0.clone();
                let mut t = vec![f32::NAN; n * m];
                let ep = Epilogue {
                    residual: true,
                    then: Some((&scale, &shift, &mut t)),
                    ..Default::default()
                };
                d.fused_on(&x, &mut y, n, ep, simd);
                for i in 0..n * m {
                    let want = h0[i] + plain[i];
                    assert!(
                        close(y[i], want),
                        "{k} {m} {n} simd {simd}: {} {want}",
                        y[i]
                    );
                    let j = i / n;
                    let tw = (want * scale[j] + shift[j]).max(0.0);
                    assert!(
                        (t[i] - tw).abs() <= 2e-5 * tw.abs().max(1.0),
                        "{} {tw}",
                        t[i]
                    );
                }
            }
            // NaN in, NaN out through the ReLU of either path.
            let mut xn = x.clone();
            xn[0] = f32::NAN;
            for simd in [false, true] {
                let mut y = vec![0.0; n * m];
                let relu_on = Epilogue {
                    relu: true,
                    ..Default::default()
                };
                d.fused_on(&xn, &mut y, n, relu_on, simd);
                assert!(y[0].is_nan(), "simd {simd}");
            }
        }
    }

    #[test]
    fn elementwise_kernels() {
        let mut x = vec![-1.0, 0.5, f32::NAN, 2.0];
        relu(&mut x);
        assert_eq!(x[0], 0.0);
        assert_eq!(x[1], 0.5);
        assert!(x[2].is_nan());
        let mut y = vec![0.0; 4];
        // Two channels of two points each.
        affine_relu(&[1.0, -2.0, 3.0, 4.0], &[2.0, 1.0], &[-1.0, 0.5], &mut y);
        assert_eq!(y, [1.0, 0.0, 3.5, 4.5]);
        let mut s = vec![0.1f32, -0.3, 2.0];
        sin_scaled(&mut s, 30.0);
        for (v, x) in s.iter().zip([0.1f32, -0.3, 2.0]) {
            assert!((v - (30.0 * x).sin()).abs() < 1e-6);
        }
    }
}
