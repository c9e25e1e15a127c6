//! The 8-wide BVH of [`super::Geometry`] with float child boxes, traversed nearest child first.
//!
//! The tree is `obvhs`'s compressed wide BVH (its nodes, children and leaves), with each child's
//! box stored as six rows of eight f32 planes instead of bytes relative to a quantization grid:
//! a node test is six subtractions and six multiplications per axis pair, no conversions. The
//! boxes are the children's own (the union of their triangles, clipped to `obvhs`'s quantized
//! box where a spatial split gave a leaf part of a triangle), padded outward by a few ulps. The
//! closest-hit query visits hit children nearest first and skips any whose entry lies beyond the
//! nearest hit found so far.
//!
//! Ties (two triangles at the same `t`, as on a shared edge) go to the triangle listed later in
//! the scene, whatever the order of the visit: the closest hit is the brute-force one, bit for bit.

use super::lanes::TriLanes;
use obvhs::aabb::Aabb;
use obvhs::cwbvh::CwBvh;
use obvhs::ray::Ray;
use obvhs::triangle::Triangle;

/// Entries of the traversal stack: a node pushes at most seven, so this holds trees of up to
/// [`MAX_DEPTH`] levels.
const STACK: usize = 256;

/// The deepest tree the traversal takes (deeper trees keep `obvhs`'s traversal).
pub(super) const MAX_DEPTH: usize = (STACK - 8) / 7;

/// Eight child boxes and what each child is.
#[derive(Clone, Copy)]
#[repr(C, align(64))]
pub(super) struct Node {
    /// Rows `min x, max x, min y, max y, min z, max z`, lane `c` for child `c`; an empty child
    /// has `+inf` minima and `-inf` maxima (no ray enters it).
    planes: [[f32; 8]; 6],
    /// An inner child's node; for a leaf child, the node's first primitive slot.
    child: [u32; 8],
    /// A leaf child's primitive slots as bits counted from `child` (at most 24 bits); 0 for
    /// inner and empty children.
    leaf_bits: [u32; 8],
}

const EMPTY: Node = Node {
    planes: [
        [f32::INFINITY; 8],
        [f32::NEG_INFINITY; 8],
        [f32::INFINITY; 8],
        [f32::NEG_INFINITY; 8],
        [f32::INFINITY; 8],
        [f32::NEG_INFINITY; 8],
    ],
    child: [0; 8],
    leaf_bits: [0; 8],
};

/// `1 + 2 gamma(3)` (pbrt's bound on the rounding of a slab test's far distance): the far
/// distance is scaled by it so that no rounding loses a box the ray passes through.
const FAR_SCALE: f32 = 1.0 + 2.0 * (3.0 * f32::EPSILON * 0.5) / (1.0 - 3.0 * f32::EPSILON * 0.5);

/// The wide BVH with float boxes, node `i` for `obvhs`'s node `i`.
pub(super) struct Wide {
    nodes: Vec<Node>,
}

impl Wide {
    /// The float-box twin of `bvh`, built over the scene's triangles `tris` (primitive slot `s`
    /// is `tris[bvh.primitive_indices[s]]`); `None` where the tree is deeper than
    /// [`MAX_DEPTH`].
    pub(super) fn new(bvh: &CwBvh, tris: &[Triangle]) -> Option<Wide> {
        // Checked first: `fill` recurses once a level.
        if tree_depth(bvh) > MAX_DEPTH {
            return None;
        }
        let mut nodes = vec![EMPTY; bvh.nodes.len()];
        fill(bvh, tris, &mut nodes, 0);
        Some(Wide { nodes })
    }

    /// The closest of the triangles nearer than `*tmax`, as [`TriLanes::closest_avx2`] (ties
    /// to the higher index of `original`, the slot's triangle in the scene's order); `found` is
    /// told each new closest slot (to start loading what the hit will read).
    ///
    /// # Safety
    /// The CPU must have AVX2, FMA, BMI1, BMI2, LZCNT and POPCNT.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,fma,bmi1,bmi2,lzcnt,popcnt")]
    #[inline]
    #[allow(clippy::too_many_arguments)]
    pub(super) fn closest_avx2(
        &self,
        lanes: &TriLanes,
        original: &[u32],
        ray: &Ray,
        tmax: &mut f32,
        prim: &mut u32,
        parts: &mut [f32; 3],
        found: impl Fn(u32),
    ) {
        let pre = Pre::new(ray);
        // Not zeroed (2 KB a ray): entries below `sp` are always written before they are read.
        let mut stack = [std::mem::MaybeUninit::<u64>::uninit(); STACK];
        let mut sp = 0usize;
        let mut cur = 0u32;
        loop {
            // SAFETY: `cur` is node 0 or an inner child of a node, all below `nodes.len()`.
            let node = unsafe { self.nodes.get_unchecked(cur as usize) };
            let (inner, leaf_lanes, leaf_bits, near) = hits(node, &pre, *tmax);
            self.prefetch(node, inner);
            if leaf_bits != 0 {
                let first = node.child[leaf_lanes.trailing_zeros() as usize];
                let before = *prim;
                lanes.closest_avx2(first, leaf_bits, original, ray, tmax, prim, parts);
                if *prim != before {
                    found(*prim);
                }
            }
            if inner != 0 {
                if inner & (inner - 1) == 0 {
                    let c = inner.trailing_zeros() as usize;
                    if near[c] <= *tmax {
                        cur = node.child[c];
                        continue;
                    }
                } else {
                    let start = sp;
                    let mut m = inner;
                    while m != 0 {
                        let c = m.trailing_zeros() as usize;
                        m &= m - 1;
                        if near[c] <= *tmax {
                            // Non-negative f32 bits order as the floats: the key sorts by
                            // distance.
                            stack[sp]
                                .write((near[c].to_bits() as u64) << 32 | node.child[c] as u64);
                            sp += 1;
                        }
                    }
                    // Farthest first, so that the nearest is on top.
                    // SAFETY: entries `start..sp` were written just above.
                    let pushed = unsafe { &mut *(&mut stack[start..sp] as *mut _ as *mut [u64]) };
                    for i in 1..pushed.len() {
                        let e = pushed[i];
                        let mut j = i;
                        while j > 0 && pushed[j - 1] < e {
                            pushed[j] = pushed[j - 1];
                            j -= 1;
                        }
                        pushed[j] = e;
                    }
                    if let Some(&e) = pushed.last() {
                        sp -= 1;
                        cur = e as u32;
                        continue;
                    }
                }
            }
            loop {
                if sp == 0 {
                    return;
                }
                sp -= 1;
                // SAFETY: entries below `sp` were written by a push.
                let e = unsafe { stack[sp].assume_init() };
                if f32::from_bits((e >> 32) as u32) <= *tmax {
                    cur = e as u32;
                    break;
                }
            }
        }
    }

    /// Starts loading the nodes of the inner children of `inner` (the leaf test runs
    /// meanwhile).
    #[cfg(target_arch = "x86_64")]
    #[inline(always)]
    fn prefetch(&self, node: &Node, inner: u32) {
        use std::arch::x86_64::*;
        let mut m = inner;
        while m != 0 {
            let c = node.child[m.trailing_zeros() as usize] as usize;
            m &= m - 1;
            let p = self.nodes.as_ptr().wrapping_add(c) as *const i8;
            // SAFETY: a prefetch does not fault.
            unsafe {
                for line in 0..4 {
                    _mm_prefetch::<_MM_HINT_T0>(p.wrapping_add(64 * line));
                }
            }
        }
    }

    /// Whether any triangle blocks `ray` before its `tmax`.
    ///
    /// # Safety
    /// As [`Wide::closest_avx2`].
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,fma,bmi1,bmi2,lzcnt,popcnt")]
    #[inline]
    pub(super) fn any_avx2(&self, lanes: &TriLanes, ray: &Ray) -> bool {
        let pre = Pre::new(ray);
        let mut stack = [std::mem::MaybeUninit::<u32>::uninit(); STACK];
        let mut sp = 0usize;
        let mut cur = 0u32;
        loop {
            // SAFETY: as in `closest_avx2`.
            let node = unsafe { self.nodes.get_unchecked(cur as usize) };
            let (inner, leaf_lanes, leaf_bits, _) = hits(node, &pre, ray.tmax);
            self.prefetch(node, inner);
            if leaf_bits != 0 {
                let first = node.child[leaf_lanes.trailing_zeros() as usize];
                if lanes.any_avx2(first, leaf_bits, ray) {
                    return true;
                }
            }
            let mut m = inner;
            if m != 0 {
                cur = node.child[m.trailing_zeros() as usize];
                m &= m - 1;
                while m != 0 {
                    stack[sp].write(node.child[m.trailing_zeros() as usize]);
                    sp += 1;
                    m &= m - 1;
                }
                continue;
            }
            if sp == 0 {
                return false;
            }
            sp -= 1;
            // SAFETY: entries below `sp` were written by a push.
            cur = unsafe { stack[sp].assume_init() };
        }
    }
}

/// Levels of `bvh` (1 for a root with only leaves).
pub(super) fn tree_depth(bvh: &CwBvh) -> usize {
    let mut deepest = 0;
    let mut stack = vec![(0usize, 1usize)];
    while let Some((i, d)) = stack.pop() {
        deepest = deepest.max(d);
        let node = &bvh.nodes[i];
        for ch in 0..8 {
            if !node.is_child_empty(ch) && !node.is_leaf(ch) {
                stack.push((node.child_node_index(ch) as usize, d + 1));
            }
        }
    }
    deepest
}

/// Writes node `i`'s children into `nodes[i]` (and their subtrees below it); returns the union
/// of its children's boxes.
fn fill(bvh: &CwBvh, tris: &[Triangle], nodes: &mut [Node], i: usize) -> Aabb {
    let n = &bvh.nodes[i];
    let mut node = EMPTY;
    let mut all = Aabb::empty();
    for c in 0..8 {
        if n.is_child_empty(c) {
            continue;
        }
        let own = if n.is_leaf(c) {
            let (first, count) = n.child_primitives(c);
            node.child[c] = n.primitive_base_idx;
            node.leaf_bits[c] = ((1u32 << count) - 1) << (first - n.primitive_base_idx);
            let mut b = Aabb::empty();
            for &k in &bvh.primitive_indices[first as usize..(first + count) as usize] {
                let t = &tris[k as usize];
                for v in [t.v0, t.v1, t.v2] {
                    b.extend(v);
                }
            }
            b
        } else {
            let j = n.child_node_index(c);
            node.child[c] = j;
            fill(bvh, tris, nodes, j as usize)
        };
        // `obvhs`'s quantized box holds the child's part of its triangles (a spatial split
        // gives a leaf part of one); the triangles' own box can be tighter.
        let q = n.child_aabb(c);
        let b = Aabb::new(own.min.max(q.min), own.max.min(q.max));
        // A few ulps of the box's largest coordinate: the triangles' edges and the quantized
        // box are rounded.
        let pad =
            b.min.abs().max(b.max.abs()).max_element() * (8.0 * f32::EPSILON) + f32::MIN_POSITIVE;
        let (lo, hi) = (b.min - pad, b.max + pad);
        for (a, (l, h)) in lo.to_array().into_iter().zip(hi.to_array()).enumerate() {
            node.planes[2 * a][c] = l;
            node.planes[2 * a + 1][c] = h;
        }
        all = all.union(&Aabb::new(lo, hi));
    }
    nodes[i] = node;
    all
}

/// A ray's splats and plane rows for the node test.
#[cfg(target_arch = "x86_64")]
struct Pre {
    origin: [std::arch::x86_64::__m256; 3],
    inv: [std::arch::x86_64::__m256; 3],
    /// Per axis, the row of the near planes (min for a positive direction) and of the far ones.
    near: [usize; 3],
    far: [usize; 3],
}

#[cfg(target_arch = "x86_64")]
impl Pre {
    #[target_feature(enable = "avx2,fma,bmi1,bmi2,lzcnt,popcnt")]
    #[inline]
    fn new(ray: &Ray) -> Pre {
        use std::arch::x86_64::*;
        let o = ray.origin.to_array();
        let i = ray.inv_direction.to_array();
        let neg = ray.direction.to_array().map(|x| (x < 0.0) as usize);
        Pre {
            origin: o.map(|x| _mm256_set1_ps(x)),
            inv: i.map(|x| _mm256_set1_ps(x)),
            near: [neg[0], 2 + neg[1], 4 + neg[2]],
            far: [1 - neg[0], 3 - neg[1], 5 - neg[2]],
        }
    }
}

/// The slab test of `node`'s eight boxes between 0 and `tmax`: the mask of the inner children
/// hit, the mask of the leaf children hit, the union of those leaves' primitive bits, and each
/// child's entry distance (at least 0).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma,bmi1,bmi2,lzcnt,popcnt")]
#[inline]
fn hits(node: &Node, r: &Pre, tmax: f32) -> (u32, u32, u32, [f32; 8]) {
    use std::arch::x86_64::*;
    // SAFETY: each load reads one 32-byte aligned row of the (64-byte aligned) node.
    unsafe {
        let ld = |k: usize| _mm256_load_ps(node.planes.get_unchecked(k).as_ptr());
        let t = |k: usize, a: usize| _mm256_mul_ps(_mm256_sub_ps(ld(k), r.origin[a]), r.inv[a]);
        let near = _mm256_max_ps(
            _mm256_max_ps(t(r.near[0], 0), t(r.near[1], 1)),
            _mm256_max_ps(t(r.near[2], 2), _mm256_setzero_ps()),
        );
        let far = _mm256_min_ps(
            _mm256_min_ps(t(r.far[0], 0), t(r.far[1], 1)),
            t(r.far[2], 2),
        );
        let far = _mm256_min_ps(
            _mm256_mul_ps(far, _mm256_set1_ps(FAR_SCALE)),
            _mm256_set1_ps(tmax),
        );
        let hit = _mm256_castps_si256(_mm256_cmp_ps::<_CMP_LE_OQ>(near, far));
        let bits = _mm256_load_si256(node.leaf_bits.as_ptr() as *const __m256i);
        let inner = _mm256_cmpeq_epi32(bits, _mm256_setzero_si256());
        let inner_hit = _mm256_movemask_ps(_mm256_castsi256_ps(_mm256_and_si256(hit, inner)));
        let leaf_hit = _mm256_movemask_ps(_mm256_castsi256_ps(_mm256_andnot_si256(inner, hit)));
        let x = _mm256_and_si256(bits, hit);
        let x = _mm_or_si128(_mm256_castsi256_si128(x), _mm256_extracti128_si256::<1>(x));
        let x = _mm_or_si128(x, _mm_shuffle_epi32::<0b01_00_11_10>(x));
        let x = _mm_or_si128(x, _mm_shuffle_epi32::<0b10_11_00_01>(x));
        let mut d = [0.0f32; 8];
        _mm256_storeu_ps(d.as_mut_ptr(), near);
        (
            inner_hit as u32,
            leaf_hit as u32,
            _mm_cvtsi128_si32(x) as u32,
            d,
        )
    }
}
