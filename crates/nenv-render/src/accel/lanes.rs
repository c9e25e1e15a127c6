//! The leaf test of [`super::Geometry`]'s AVX2 traversals: the scene's triangles in blocks of
//! eight, tested eight lanes at a time with the f32 operations of `obvhs`'s `RtTriangle::intersect`.

use obvhs::ray::Ray;
use obvhs::rt_triangle::RtTriangle;

/// Triangles in blocks of eight (`v0`, `e1`, `e2` of `RtTriangle`, one coordinate of the eight
/// triangles per row; its `ng = e1 x e2` is recomputed, the same bits): the eight triangles of a
/// block load as eight lanes from 288 bytes, four or five cache lines.
pub(super) struct TriLanes {
    blocks: Vec<TriBlock>,
}

/// Lanes of the AVX2 leaf test.
const LANES: usize = 8;

#[derive(Clone, Copy)]
#[repr(C, align(32))]
struct TriBlock([[f32; LANES]; 9]);

impl TriLanes {
    pub(super) fn new(tris: &[RtTriangle]) -> TriLanes {
        let mut blocks = vec![TriBlock([[0.0; LANES]; 9]); tris.len().div_ceil(LANES)];
        for (i, t) in tris.iter().enumerate() {
            for (k, v) in [t.v0, t.e1, t.e2].iter().enumerate() {
                for (a, x) in v.to_array().into_iter().enumerate() {
                    blocks[i / LANES].0[3 * k + a][i % LANES] = x;
                }
            }
        }
        TriLanes { blocks }
    }

    /// For the triangles `first + b` of the set bits `b` of `bits` (below 2^24): their bits
    /// counted from the start of `first`'s block, and the first and last blocks they lie in.
    #[inline(always)]
    fn blocks_of(first: u32, bits: u32) -> (u64, usize, usize) {
        let base = first as usize / LANES;
        let m = (bits as u64) << (first as usize % LANES);
        let lo = base + m.trailing_zeros() as usize / LANES;
        let hi = base + (63 - m.leading_zeros() as usize) / LANES;
        (m, lo, hi)
    }

    /// For the eight triangles of block `j`, those of the set bits of `lane_bits` (lane `k` for
    /// bit `k`): the distance `t` (infinite in lanes where `RtTriangle::intersect` misses or the
    /// bit is clear), and the numerators and denominator of `RtTriangle::compute_barycentric`.
    /// The same f32 operations in the same order as `RtTriangle::intersect` (glam's SSE2 cross
    /// and dot products), so the same `t`.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,fma,bmi1,bmi2,lzcnt,popcnt")]
    #[inline]
    fn chunk_avx2(
        &self,
        j: usize,
        lane_bits: u32,
        ray: &Ray,
        tmax: f32,
    ) -> [std::arch::x86_64::__m256; 4] {
        use std::arch::x86_64::*;
        let block = &self.blocks[j].0;
        // SAFETY: each load reads one `[f32; 8]` row of the (32-byte aligned) block.
        let ld = |k: usize| unsafe { _mm256_load_ps(block[k].as_ptr()) };
        let dot = |a: [__m256; 3], b: [__m256; 3]| {
            _mm256_add_ps(
                _mm256_add_ps(_mm256_mul_ps(a[0], b[0]), _mm256_mul_ps(a[1], b[1])),
                _mm256_mul_ps(a[2], b[2]),
            )
        };
        let o = ray.origin;
        let d = ray.direction;
        let d = [
            _mm256_set1_ps(d.x),
            _mm256_set1_ps(d.y),
            _mm256_set1_ps(d.z),
        ];
        let c = [
            _mm256_sub_ps(ld(0), _mm256_set1_ps(o.x)),
            _mm256_sub_ps(ld(1), _mm256_set1_ps(o.y)),
            _mm256_sub_ps(ld(2), _mm256_set1_ps(o.z)),
        ];
        let e1 = [ld(3), ld(4), ld(5)];
        let e2 = [ld(6), ld(7), ld(8)];
        // `RtTriangle::new`'s `e1.cross(e2)` (glam's SSE2 cross product: each coordinate a
        // difference of two rounded products), so the same bits as the stored normal.
        let cross = |a: __m256, b: __m256, c: __m256, d: __m256| {
            _mm256_sub_ps(_mm256_mul_ps(a, b), _mm256_mul_ps(c, d))
        };
        let ng = [
            cross(e1[1], e2[2], e1[2], e2[1]),
            cross(e1[2], e2[0], e1[0], e2[2]),
            cross(e1[0], e2[1], e1[1], e2[0]),
        ];
        // r = d x c, each coordinate a difference of two rounded products.
        let r = [
            _mm256_sub_ps(_mm256_mul_ps(d[1], c[2]), _mm256_mul_ps(d[2], c[1])),
            _mm256_sub_ps(_mm256_mul_ps(d[2], c[0]), _mm256_mul_ps(d[0], c[2])),
            _mm256_sub_ps(_mm256_mul_ps(d[0], c[1]), _mm256_mul_ps(d[1], c[0])),
        ];
        let det = dot(ng, d);
        let (a, b) = (dot(r, e2), dot(r, e1));
        let inv_det = _mm256_div_ps(_mm256_set1_ps(1.0), det);
        let u = _mm256_mul_ps(a, inv_det);
        let v = _mm256_mul_ps(b, inv_det);
        let w = _mm256_sub_ps(_mm256_sub_ps(_mm256_set1_ps(1.0), u), v);
        let t = _mm256_mul_ps(dot(ng, c), inv_det);
        // Inside: no sign bit among u, v, w; `inv_det != 0` (true for NaN, as in Rust).
        let signs = _mm256_or_ps(_mm256_or_ps(u, v), w);
        let inside = _mm256_andnot_ps(
            _mm256_castsi256_ps(_mm256_srai_epi32::<31>(_mm256_castps_si256(signs))),
            _mm256_cmp_ps::<_CMP_NEQ_UQ>(inv_det, _mm256_setzero_ps()),
        );
        let in_range = _mm256_and_ps(
            _mm256_cmp_ps::<_CMP_GE_OQ>(t, _mm256_set1_ps(ray.tmin)),
            _mm256_cmp_ps::<_CMP_LT_OQ>(t, _mm256_set1_ps(tmax)),
        );
        let lane = _mm256_setr_epi32(1, 2, 4, 8, 16, 32, 64, 128);
        let wanted = _mm256_castsi256_ps(_mm256_cmpeq_epi32(
            _mm256_and_si256(_mm256_set1_epi32(lane_bits as i32), lane),
            lane,
        ));
        let valid = _mm256_and_ps(_mm256_and_ps(inside, in_range), wanted);
        let t = _mm256_blendv_ps(_mm256_set1_ps(f32::INFINITY), t, valid);
        [t, a, b, det]
    }

    /// The closest of the triangles `first + b` (bits `b` of `bits`) nearer than `*tmax`: moves
    /// `*tmax`, `*prim` and `*parts` (barycentric numerators and denominator) to it. A triangle
    /// at the same distance as the closest found so far replaces it where its index in
    /// `original` (slot to scene triangle) is higher, so the closest hit does not depend on the
    /// order in which leaves are visited.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,fma,bmi1,bmi2,lzcnt,popcnt")]
    #[inline]
    #[allow(clippy::too_many_arguments)]
    pub(super) fn closest_avx2(
        &self,
        first: u32,
        bits: u32,
        original: &[u32],
        ray: &Ray,
        tmax: &mut f32,
        prim: &mut u32,
        parts: &mut [f32; 3],
    ) {
        use std::arch::x86_64::*;
        let (mask, lo, hi) = Self::blocks_of(first, bits);
        let base = first as usize / LANES;
        for j in lo..=hi {
            let lane_bits = (mask >> (LANES * (j - base))) as u32 & 0xff;
            // Up to and including `*tmax`: a tie with the closest so far is a candidate.
            let [t, a, b, det] = self.chunk_avx2(j, lane_bits, ray, tmax.next_up());
            let x = _mm256_min_ps(t, _mm256_permute2f128_ps::<1>(t, t));
            let x = _mm256_min_ps(x, _mm256_permute_ps::<0b01_00_11_10>(x));
            let x = _mm256_min_ps(x, _mm256_permute_ps::<0b10_11_00_01>(x));
            let m = _mm256_cvtss_f32(x);
            if m > *tmax || m == f32::INFINITY {
                continue;
            }
            let eq = _mm256_movemask_ps(_mm256_cmp_ps::<_CMP_EQ_OQ>(t, x)) as u32;
            // The tied lane of the highest scene index (one lane unless two triangles meet
            // the ray at the same distance).
            let scene = |lane: u32| original[LANES * j + lane as usize];
            let mut lane = eq.trailing_zeros();
            let mut rest = eq & (eq - 1);
            while rest != 0 {
                let l = rest.trailing_zeros();
                rest &= rest - 1;
                if scene(l) > scene(lane) {
                    lane = l;
                }
            }
            if m < *tmax || (*prim != u32::MAX && scene(lane) > original[*prim as usize]) {
                *tmax = m;
                *prim = (LANES * j) as u32 + lane;
                let mut v = [[0.0f32; 8]; 3];
                // SAFETY: 8 floats into each `[f32; 8]`.
                unsafe {
                    _mm256_storeu_ps(v[0].as_mut_ptr(), a);
                    _mm256_storeu_ps(v[1].as_mut_ptr(), b);
                    _mm256_storeu_ps(v[2].as_mut_ptr(), det);
                }
                let lane = lane as usize;
                *parts = [v[0][lane], v[1][lane], v[2][lane]];
            }
        }
    }

    /// Whether any of the triangles `first + b` (bits `b` of `bits`) blocks `ray` before its
    /// `tmax`.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,fma,bmi1,bmi2,lzcnt,popcnt")]
    #[inline]
    pub(super) fn any_avx2(&self, first: u32, bits: u32, ray: &Ray) -> bool {
        use std::arch::x86_64::*;
        let (mask, lo, hi) = Self::blocks_of(first, bits);
        let base = first as usize / LANES;
        for j in lo..=hi {
            let lane_bits = (mask >> (LANES * (j - base))) as u32 & 0xff;
            let [t, ..] = self.chunk_avx2(j, lane_bits, ray, ray.tmax);
            let hit = _mm256_movemask_ps(_mm256_cmp_ps::<_CMP_LT_OQ>(
                t,
                _mm256_set1_ps(f32::INFINITY),
            ));
            if hit != 0 {
                return true;
            }
        }
        false
    }
}
