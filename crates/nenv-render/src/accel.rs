//! A BVH over every triangle of the scene (an 8-wide compressed BVH built by `obvhs`), with
//! closest-hit and shadow (any-hit) queries. Surfaces are two-sided.

use crate::material::Material;
use crate::mesh::{geometric_normal, TriMesh};
use glam::{UVec2, Vec2, Vec3, Vec3A};
use obvhs::cwbvh::builder::build_cwbvh_from_tris;
use obvhs::cwbvh::node::CwBvhNode;
use obvhs::cwbvh::CwBvh;
use obvhs::ray::Ray;
use obvhs::rt_triangle::RtTriangle;
use obvhs::triangle::Triangle;
use obvhs::BvhBuildParams;
use std::time::Duration;

mod lanes;
mod wide;

use lanes::TriLanes;

/// A surface point found by [`Geometry::intersect`].
#[derive(Clone, Copy, Debug)]
pub struct Hit {
    pub t: f32,
    pub position: Vec3,
    /// Unit geometric normal, on the side the ray came from.
    pub geo_normal: Vec3,
    /// Unit shading normal (interpolated where the mesh has normals), on the same side.
    pub shading_normal: Vec3,
    pub material: u32,
}

/// Every triangle of the scene in the BVH's order (as `obvhs`'s `RtTriangle`: the edges and the
/// unnormalized normal kept, one cross product less per test), with its shading data.
pub struct Geometry {
    bvh: Option<CwBvh>,
    tris: Vec<RtTriangle>,
    /// The same triangles as arrays, for the AVX2 leaf test.
    lanes: TriLanes,
    /// The BVH with float child boxes, for [`Traversal::Wide`] (`None` for an empty scene or a
    /// tree deeper than its stack).
    wide: Option<wide::Wide>,
    /// Per triangle: what a hit reads, in one cache line.
    shade: Vec<TriShade>,
    materials: Vec<Material>,
    /// Triangles of the scene (the BVH may list one in several leaves).
    count: usize,
    /// The node test of [`Geometry::intersect`] and [`Geometry::occluded`]: [`Traversal::detect`]
    /// when the geometry was built, never changed after (the only proof that this CPU runs the
    /// AVX2 traversal, which those two call on it).
    traversal: Traversal,
}

/// What a hit on a triangle reads besides its distance, in one cache line.
#[derive(Clone, Copy)]
#[repr(C, align(64))]
struct TriShade {
    /// Vertex normals (equal to the geometric normal for flat meshes).
    normals: [Vec3; 3],
    /// `RtTriangle::compute_normal`: the unit geometric normal.
    unit_normal: Vec3,
    material: u32,
}

/// Up to this many triangles the BVH is built with `obvhs`'s most thorough preset (spatial
/// pre-splits, full reinsertion), which traverses faster than the medium preset but builds
/// slower; larger scenes use the medium preset. `examples/bvh_timing.rs` measures both on any
/// mesh.
pub const VERY_SLOW_BUILD_MAX_TRIS: usize = 200_000;

impl Geometry {
    /// A BVH over the meshes' triangles (see [`VERY_SLOW_BUILD_MAX_TRIS`] for the build preset).
    pub fn new(meshes: &[TriMesh]) -> Geometry {
        let n: usize = meshes.iter().map(|m| m.indices.len()).sum();
        let params = if n <= VERY_SLOW_BUILD_MAX_TRIS {
            BvhBuildParams::very_slow_build()
        } else {
            BvhBuildParams::medium_build()
        };
        Geometry::with_params(meshes, params)
    }

    /// A BVH built with `obvhs`'s `params` (see [`Geometry::new`] for the default).
    ///
    /// Triangles of zero area are left out (they can never be hit), and so are copies of a
    /// triangle already in (the same three corners, in any order, in any mesh: the first is
    /// kept). `obvhs`'s PLOC builder merges one pair per pass over primitives whose merge costs
    /// tie, as copies' do: 20,000 copies of one triangle took 35 s and gave a tree 20,000 levels
    /// deep, deeper than its traversal stack.
    pub fn with_params(meshes: &[TriMesh], params: BvhBuildParams) -> Geometry {
        let mut tris = Vec::new();
        let mut normals = Vec::new();
        let mut material_of = Vec::new();
        let mut materials = Vec::new();
        let mut seen = std::collections::HashSet::new();
        for (mi, mesh) in meshes.iter().enumerate() {
            materials.push(mesh.material);
            for idx in &mesh.indices {
                let [a, b, c] = idx.map(|i| mesh.positions[i as usize]);
                // +0.0 makes -0.0 and 0.0 one key.
                let mut key = [a, b, c].map(|p| p.to_array().map(|x| (x + 0.0).to_bits()));
                key.sort_unstable();
                let tri = Triangle {
                    v0: a.into(),
                    v1: b.into(),
                    v2: c.into(),
                };
                let ng = geometric_normal(a, b, c);
                if ng == Vec3::ZERO || !seen.insert(key) {
                    continue; // degenerate (can never be hit), or a copy
                }
                let ns = match &mesh.normals {
                    Some(n) => {
                        let v = idx.map(|i| n[i as usize]);
                        if v.iter().all(|x| x.length_squared() > 0.0) {
                            v
                        } else {
                            [ng; 3]
                        }
                    }
                    None => [ng; 3],
                };
                tris.push(tri);
                normals.push(ns);
                material_of.push(mi as u32);
            }
        }
        if tris.is_empty() {
            return Geometry {
                bvh: None,
                tris: Vec::new(),
                lanes: TriLanes::new(&[]),
                wide: None,
                shade: Vec::new(),
                materials,
                count: 0,
                traversal: Traversal::detect(),
            };
        }
        let bvh = build_cwbvh_from_tris(&tris, params, &mut Duration::default());
        let order = &bvh.primitive_indices;
        let bvh_tris: Vec<RtTriangle> = order
            .iter()
            .map(|&i| {
                let t = &tris[i as usize];
                RtTriangle::new(t.v0, t.v1, t.v2)
            })
            .collect();
        let shade = order
            .iter()
            .zip(&bvh_tris)
            .map(|(&i, t)| TriShade {
                normals: normals[i as usize],
                unit_normal: Vec3::from(t.compute_normal()),
                material: material_of[i as usize],
            })
            .collect();
        let wide = wide::Wide::new(&bvh, &tris);
        Geometry {
            count: tris.len(),
            lanes: TriLanes::new(&bvh_tris),
            wide,
            bvh: Some(bvh),
            tris: bvh_tris,
            shade,
            materials,
            traversal: Traversal::detect(),
        }
    }

    /// The triangles the BVH was built over: the scene's, less those of zero area and copies.
    pub fn triangle_count(&self) -> usize {
        self.count
    }

    /// Levels of the 8-wide BVH (0 when empty, 1 for a root with only leaves). The traversal
    /// keeps at most `obvhs`'s 32 node groups on its stack, so a correct BVH is shallower.
    pub fn depth(&self) -> usize {
        self.bvh.as_ref().map_or(0, wide::tree_depth)
    }

    pub fn material(&self, id: u32) -> &Material {
        &self.materials[id as usize]
    }

    /// The node test [`Geometry::intersect`] and [`Geometry::occluded`] run: the fastest this CPU
    /// has ([`Traversal::detect`], checked once when the geometry was built).
    pub fn traversal(&self) -> Traversal {
        self.traversal
    }

    /// The closest surface along `origin + t dir`, `t in (0, tmax)`; `dir` need not be unit.
    #[inline]
    pub fn intersect(&self, origin: Vec3, dir: Vec3, tmax: f32) -> Option<Hit> {
        match self.traversal {
            #[cfg(target_arch = "x86_64")]
            // SAFETY: `self.traversal` is `Avx2` only where `Traversal::detect` found the CPU's
            // AVX2 (and the other features `intersect_avx2` enables) at construction.
            Traversal::Avx2 => unsafe { self.intersect_avx2(origin, dir, tmax) },
            #[cfg(target_arch = "x86_64")]
            // SAFETY: as for `Avx2` (`Wide` needs the same features).
            Traversal::Wide => unsafe { self.intersect_wide(origin, dir, tmax) },
            // SAFETY: the baseline node test needs nothing beyond the target's own features.
            _ => unsafe { self.intersect_with::<false, false>(origin, dir, tmax) },
        }
    }

    /// [`Geometry::intersect`] with the given node test (the same hits, bit for bit; a
    /// `traversal` this CPU lacks runs as [`Traversal::Baseline`]).
    pub fn intersect_using(
        &self,
        traversal: Traversal,
        origin: Vec3,
        dir: Vec3,
        tmax: f32,
    ) -> Option<Hit> {
        match traversal.or_baseline() {
            #[cfg(target_arch = "x86_64")]
            // SAFETY: `or_baseline` keeps `Avx2` only where the CPU has it.
            Traversal::Avx2 => unsafe { self.intersect_avx2(origin, dir, tmax) },
            #[cfg(target_arch = "x86_64")]
            // SAFETY: as for `Avx2` (`Wide` needs the same features).
            Traversal::Wide => unsafe { self.intersect_wide(origin, dir, tmax) },
            // SAFETY: the baseline node test needs nothing beyond the target's own features.
            _ => unsafe { self.intersect_with::<false, false>(origin, dir, tmax) },
        }
    }

    /// [`Geometry::intersect_with`] with the AVX2 node test, compiled with AVX2 (it inlines the
    /// traversal). Callers check the CPU first ([`Traversal`]).
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,fma,bmi1,bmi2,lzcnt,popcnt")]
    fn intersect_avx2(&self, origin: Vec3, dir: Vec3, tmax: f32) -> Option<Hit> {
        // SAFETY: compiled with AVX2.
        unsafe { self.intersect_with::<true, false>(origin, dir, tmax) }
    }

    /// [`Geometry::intersect_with`] on the float-box BVH ([`Traversal::Wide`]), compiled with
    /// AVX2. Callers check the CPU first.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,fma,bmi1,bmi2,lzcnt,popcnt")]
    fn intersect_wide(&self, origin: Vec3, dir: Vec3, tmax: f32) -> Option<Hit> {
        // SAFETY: compiled with AVX2.
        unsafe { self.intersect_with::<true, true>(origin, dir, tmax) }
    }

    /// [`Geometry::intersect`], inlined into the caller, with the 8-wide AVX2 node test if
    /// `WIDE`.
    ///
    /// # Safety
    /// With `WIDE`, the CPU must have AVX2, FMA, BMI1, BMI2, LZCNT and POPCNT (call it from a
    /// function compiled with them, so that the node test is inlined with it).
    #[inline(always)]
    unsafe fn intersect_with<const WIDE: bool, const FLOAT: bool>(
        &self,
        origin: Vec3,
        dir: Vec3,
        tmax: f32,
    ) -> Option<Hit> {
        let bvh = self.bvh.as_ref()?;
        let ray = make_ray(origin, dir, tmax);
        let mut t_ray = ray;
        let mut prim = u32::MAX;
        // With `WIDE`: the hit's barycentric numerators and denominator, from the leaf test.
        let mut parts = [0.0f32; 3];
        #[cfg(target_arch = "x86_64")]
        if let (true, Some(w)) = (FLOAT, &self.wide) {
            use std::arch::x86_64::{_mm_prefetch, _MM_HINT_T0};
            // What the hit reads, loaded while the traversal goes on.
            let found = |p: u32| {
                let at = self.shade.as_ptr().wrapping_add(p as usize) as *const i8;
                // SAFETY: SSE is part of x86-64; a prefetch does not fault.
                unsafe { _mm_prefetch::<_MM_HINT_T0>(at) }
            };
            // SAFETY: the caller's contract (`FLOAT` comes with `WIDE`).
            unsafe {
                w.closest_avx2(
                    &self.lanes,
                    &bvh.primitive_indices,
                    &ray,
                    &mut t_ray.tmax,
                    &mut prim,
                    &mut parts,
                    found,
                )
            };
            return self.hit(prim, t_ray.tmax, Some(parts), &ray, origin, dir);
        }
        let mut state = bvh.new_traversal(ray.direction);
        let mut node;
        obvhs::traverse!(
            bvh,
            node,
            state,
            // SAFETY: the caller's contract.
            unsafe { node_hits::<WIDE>(node, &t_ray, state.oct_inv4) },
            {
                #[cfg(target_arch = "x86_64")]
                if WIDE {
                    // Every primitive left in the group at once (`obvhs` takes them one by one,
                    // from the highest bit; the lane test keeps its choice among equal `t`).
                    let first = state.primitive_group.x;
                    let bits = state.primitive_group.y | 1 << (state.primitive_id - first);
                    state.primitive_group.y = 0;
                    // SAFETY: the caller's contract.
                    unsafe {
                        self.lanes.closest_avx2(
                            first,
                            bits,
                            &bvh.primitive_indices,
                            &ray,
                            &mut t_ray.tmax,
                            &mut prim,
                            &mut parts,
                        )
                    };
                    continue;
                }
                let id = state.primitive_id;
                // `intersect` takes `t` up to and including the closest so far: a tie goes to
                // the later scene triangle, as in the lane test.
                let t = self.tris[id as usize].intersect(&t_ray);
                let order = &bvh.primitive_indices;
                if t < t_ray.tmax
                    || (t == t_ray.tmax
                        && prim != u32::MAX
                        && order[id as usize] > order[prim as usize])
                {
                    prim = id;
                    t_ray.tmax = t;
                }
            }
        );
        self.hit(prim, t_ray.tmax, WIDE.then_some(parts), &ray, origin, dir)
    }

    /// The hit on slot `prim` at `t` (none for `u32::MAX`); `parts` are the leaf test's
    /// barycentric numerators and denominator, where the lane test gave them.
    #[inline(always)]
    fn hit(
        &self,
        prim: u32,
        t: f32,
        parts: Option<[f32; 3]>,
        ray: &Ray,
        origin: Vec3,
        dir: Vec3,
    ) -> Option<Hit> {
        if prim == u32::MAX {
            return None;
        }
        let id = prim as usize;
        // RtTriangle divides by the edge cross product (Triangle::compute_barycentric in obvhs 0.4
        // divides by the unit normal, which scales the weights by twice the area). The leaf test
        // has its numerators and denominator already (the same values).
        let bary: Vec2 = match parts {
            Some([a, b, det]) => Vec2::new(a, b) / det,
            None => self.tris[id].compute_barycentric(ray),
        };
        let shade = &self.shade[id];
        let ng = shade.unit_normal;
        let side = if ng.dot(dir) > 0.0 { -1.0 } else { 1.0 };
        let ng = ng * side;
        let [n0, n1, n2] = shade.normals;
        let w = 1.0 - bary.x - bary.y;
        let mut ns = (n0 * w + n1 * bary.x + n2 * bary.y).normalize_or_zero();
        if ns.dot(ng) < 0.0 {
            ns = -ns;
        }
        if ns == Vec3::ZERO || !ns.is_finite() {
            ns = ng;
        }
        let p = Vec3A::from(origin) + Vec3A::from(dir) * t;
        Some(Hit {
            t,
            position: p.into(),
            geo_normal: ng,
            shading_normal: ns,
            material: shade.material,
        })
    }

    /// Whether anything blocks `origin + t dir` for `t in (0, tmax)`.
    #[inline]
    pub fn occluded(&self, origin: Vec3, dir: Vec3, tmax: f32) -> bool {
        match self.traversal {
            #[cfg(target_arch = "x86_64")]
            // SAFETY: as in `intersect`.
            Traversal::Avx2 => unsafe { self.occluded_avx2(origin, dir, tmax) },
            #[cfg(target_arch = "x86_64")]
            // SAFETY: as for `Avx2`.
            Traversal::Wide => unsafe { self.occluded_wide(origin, dir, tmax) },
            // SAFETY: the baseline node test needs nothing beyond the target's own features.
            _ => unsafe { self.occluded_with::<false, false>(origin, dir, tmax) },
        }
    }

    /// [`Geometry::occluded`] with the given node test (see [`Geometry::intersect_using`]).
    pub fn occluded_using(&self, traversal: Traversal, origin: Vec3, dir: Vec3, tmax: f32) -> bool {
        match traversal.or_baseline() {
            #[cfg(target_arch = "x86_64")]
            // SAFETY: `or_baseline` keeps `Avx2` only where the CPU has it.
            Traversal::Avx2 => unsafe { self.occluded_avx2(origin, dir, tmax) },
            #[cfg(target_arch = "x86_64")]
            // SAFETY: as for `Avx2`.
            Traversal::Wide => unsafe { self.occluded_wide(origin, dir, tmax) },
            // SAFETY: the baseline node test needs nothing beyond the target's own features.
            _ => unsafe { self.occluded_with::<false, false>(origin, dir, tmax) },
        }
    }

    /// [`Geometry::occluded_with`] with the AVX2 node test (as [`Geometry::intersect_avx2`]).
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,fma,bmi1,bmi2,lzcnt,popcnt")]
    fn occluded_avx2(&self, origin: Vec3, dir: Vec3, tmax: f32) -> bool {
        // SAFETY: compiled with AVX2.
        unsafe { self.occluded_with::<true, false>(origin, dir, tmax) }
    }

    /// [`Geometry::occluded_with`] on the float-box BVH (as [`Geometry::intersect_wide`]).
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,fma,bmi1,bmi2,lzcnt,popcnt")]
    fn occluded_wide(&self, origin: Vec3, dir: Vec3, tmax: f32) -> bool {
        // SAFETY: compiled with AVX2.
        unsafe { self.occluded_with::<true, true>(origin, dir, tmax) }
    }

    /// [`Geometry::occluded`], inlined into the caller; it stops at the first blocker found.
    ///
    /// # Safety
    /// As [`Geometry::intersect_with`].
    #[inline(always)]
    unsafe fn occluded_with<const WIDE: bool, const FLOAT: bool>(
        &self,
        origin: Vec3,
        dir: Vec3,
        tmax: f32,
    ) -> bool {
        let Some(bvh) = &self.bvh else {
            return false;
        };
        let ray = make_ray(origin, dir, tmax);
        #[cfg(target_arch = "x86_64")]
        if let (true, Some(w)) = (FLOAT, &self.wide) {
            // SAFETY: the caller's contract (`FLOAT` comes with `WIDE`).
            return unsafe { w.any_avx2(&self.lanes, &ray) };
        }
        let mut state = bvh.new_traversal(ray.direction);
        let mut node;
        let mut blocked = false;
        'search: {
            obvhs::traverse!(
                bvh,
                node,
                state,
                // SAFETY: the caller's contract.
                unsafe { node_hits::<WIDE>(node, &ray, state.oct_inv4) },
                {
                    #[cfg(target_arch = "x86_64")]
                    if WIDE {
                        let first = state.primitive_group.x;
                        let bits = state.primitive_group.y | 1 << (state.primitive_id - first);
                        state.primitive_group.y = 0;
                        // SAFETY: the caller's contract.
                        if unsafe { self.lanes.any_avx2(first, bits, &ray) } {
                            blocked = true;
                            break 'search;
                        }
                        continue;
                    }
                    if self.tris[state.primitive_id as usize].intersect(&ray) < ray.tmax {
                        blocked = true;
                        break 'search;
                    }
                }
            );
        }
        blocked
    }
}

/// The node test a traversal runs with. All give the same hits, bit for bit: the two tests of
/// the quantized boxes do the same f32 operations in the same order (one child at a time, or
/// eight at once), and every traversal resolves ties the same way.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Traversal {
    /// `obvhs`'s reference node test of its quantized boxes, one child at a time, for the
    /// target's baseline features (starting boxes at the ray's origin, where `obvhs`'s starts
    /// them at `t = 1e-4`).
    Baseline,
    /// Eight children at once with AVX2 on `obvhs`'s quantized boxes, in its order.
    Avx2,
    /// Eight children at once with AVX2 on float boxes, nearest first (the closest hit is the
    /// brute-force one: ties go to the triangle listed later in the scene), chosen at run time
    /// where the CPU has AVX2 and FMA.
    Wide,
}

impl Traversal {
    /// The fastest node test this CPU runs.
    #[inline]
    pub fn detect() -> Traversal {
        #[cfg(target_arch = "x86_64")]
        if std::arch::is_x86_feature_detected!("avx2")
            && std::arch::is_x86_feature_detected!("fma")
            && std::arch::is_x86_feature_detected!("bmi1")
            && std::arch::is_x86_feature_detected!("bmi2")
            && std::arch::is_x86_feature_detected!("lzcnt")
            && std::arch::is_x86_feature_detected!("popcnt")
        {
            return Traversal::Wide;
        }
        Traversal::Baseline
    }

    /// `self` if this CPU runs it, else [`Traversal::Baseline`].
    #[inline]
    pub fn or_baseline(self) -> Traversal {
        if self == Traversal::Baseline || Traversal::detect() == Traversal::Baseline {
            Traversal::Baseline
        } else {
            self
        }
    }
}

/// Where the node tests of the quantized boxes start a child box at the earliest: at the ray's
/// origin. (`obvhs`'s own test starts at `t = 1e-4`, which made a scene smaller than that
/// invisible.)
const BOX_TMIN: f32 = 0.0;

/// The child hit mask of `node` for `ray`, in `obvhs`'s format (`CwBvhNode::intersect_ray`).
///
/// # Safety
/// With `WIDE`, the CPU must have the features of [`node_hits_avx2`] (AVX2, FMA, BMI1, BMI2,
/// LZCNT, POPCNT).
#[inline(always)]
unsafe fn node_hits<const WIDE: bool>(node: &CwBvhNode, ray: &Ray, oct_inv4: u32) -> u32 {
    #[cfg(target_arch = "x86_64")]
    if WIDE {
        // SAFETY: the caller's contract.
        return unsafe { node_hits_avx2(node, ray, oct_inv4) };
    }
    node_hits_scalar(node, ray, oct_inv4)
}

/// `obvhs`'s slab test of the eight quantized child boxes (`CwBvhNode::intersect_ray_basic`)
/// one child at a time, starting at [`BOX_TMIN`]: the same f32 operations in the same order as
/// [`node_hits_avx2`], so the same mask.
#[inline(always)]
fn node_hits_scalar(node: &CwBvhNode, ray: &Ray, oct_inv4: u32) -> u32 {
    let scale = node.compute_extent() * ray.inv_direction;
    let shift = (Vec3A::from(node.p) - ray.origin) * ray.inv_direction;
    let neg = ray.direction.cmplt(Vec3A::ZERO);
    let (child_bits8, bit_index8) = node.get_child_and_index_bits(oct_inv4);
    let mut mask = 0;
    for c in 0..8 {
        let lo = Vec3A::new(
            node.child_min_x[c] as f32,
            node.child_min_y[c] as f32,
            node.child_min_z[c] as f32,
        );
        let hi = Vec3A::new(
            node.child_max_x[c] as f32,
            node.child_max_y[c] as f32,
            node.child_max_z[c] as f32,
        );
        let near = Vec3A::select(neg, hi, lo) * scale + shift;
        let far = Vec3A::select(neg, lo, hi) * scale + shift;
        let tmin = near.max_element().max(BOX_TMIN);
        let tmax = far.min_element().min(ray.tmax);
        if tmin <= tmax {
            let byte = |x: u64| (x >> (8 * c)) as u32 & 0xff;
            mask |= byte(child_bits8) << byte(bit_index8);
        }
    }
    mask
}

/// `obvhs`'s slab test of the eight quantized child boxes, eight lanes at once: the same f32
/// operations in the same order (a multiply, then an add: no fused multiply-add), so the same
/// mask; the near and far planes are picked by address (no branch), and the child bits are
/// shifted and gathered in vector lanes.
///
/// Compiled with AVX2 (its closures too), it inlines into the AVX2 callers.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma,bmi1,bmi2,lzcnt,popcnt")]
#[inline]
fn node_hits_avx2(node: &CwBvhNode, ray: &Ray, oct_inv4: u32) -> u32 {
    use std::arch::x86_64::*;
    use std::mem::offset_of;
    let scale = node.compute_extent() * ray.inv_direction;
    let shift = (Vec3A::from(node.p) - ray.origin) * ray.inv_direction;
    let d = ray.direction;
    // Byte offsets of an axis's near and far planes: min then max for a positive direction.
    let planes_at = |min: usize, neg: bool| (min + 8 * neg as usize, min + 8 - 8 * neg as usize);
    let (nx, fx) = planes_at(offset_of!(CwBvhNode, child_min_x), d.x < 0.0);
    let (ny, fy) = planes_at(offset_of!(CwBvhNode, child_min_y), d.y < 0.0);
    let (nz, fz) = planes_at(offset_of!(CwBvhNode, child_min_z), d.z < 0.0);
    let base = node as *const CwBvhNode as *const u8;
    let (child_bits8, bit_index8) = node.get_child_and_index_bits(oct_inv4);
    // SAFETY: every load reads the 8 bytes of one of the node's `[u8; 8]` plane arrays.
    unsafe {
        let planes = |at: usize| {
            _mm256_cvtepi32_ps(_mm256_cvtepu8_epi32(_mm_loadl_epi64(
                base.add(at) as *const __m128i
            )))
        };
        let t = |at: usize, s: __m256, o: __m256| _mm256_add_ps(_mm256_mul_ps(planes(at), s), o);
        let (sx, ox) = (_mm256_set1_ps(scale.x), _mm256_set1_ps(shift.x));
        let (sy, oy) = (_mm256_set1_ps(scale.y), _mm256_set1_ps(shift.y));
        let (sz, oz) = (_mm256_set1_ps(scale.z), _mm256_set1_ps(shift.z));
        let tmin = _mm256_max_ps(t(nx, sx, ox), _mm256_max_ps(t(ny, sy, oy), t(nz, sz, oz)));
        let tmax = _mm256_min_ps(t(fx, sx, ox), _mm256_min_ps(t(fy, sy, oy), t(fz, sz, oz)));
        let tmin = _mm256_max_ps(tmin, _mm256_set1_ps(BOX_TMIN));
        let tmax = _mm256_min_ps(tmax, _mm256_set1_ps(ray.tmax));
        let hit = _mm256_castps_si256(_mm256_cmp_ps::<_CMP_LE_OQ>(tmin, tmax));
        // Lane c: child c's bits shifted to their place, kept where the child's box is hit.
        let bytes = |x: u64| _mm256_cvtepu8_epi32(_mm_cvtsi64_si128(x as i64));
        let lanes = _mm256_and_si256(
            _mm256_sllv_epi32(bytes(child_bits8), bytes(bit_index8)),
            hit,
        );
        let x = _mm_or_si128(
            _mm256_castsi256_si128(lanes),
            _mm256_extracti128_si256::<1>(lanes),
        );
        let x = _mm_or_si128(x, _mm_shuffle_epi32::<0b01_00_11_10>(x));
        let x = _mm_or_si128(x, _mm_shuffle_epi32::<0b10_11_00_01>(x));
        _mm_cvtsi128_si32(x) as u32
    }
}

/// An obvhs ray. Negative zeros in the direction are made positive: the wide BVH's traversal
/// takes the octant from the sign bits and the slab test from `1 / d`, and the two disagree for
/// `-0.0` (such rays would miss everything).
/// Built here rather than by `Ray::new` (the same fields, `obvhs::ray::safe_inverse` of the
/// direction) so that it inlines into the traversal.
#[inline(always)]
fn make_ray(origin: Vec3, dir: Vec3, tmax: f32) -> Ray {
    let d = Vec3A::from(dir + Vec3::ZERO);
    // Per lane `if |x| <= EPSILON { signum(x) / EPSILON } else { 1 / x }`, in one division.
    let small = d.abs().cmple(Vec3A::splat(f32::EPSILON));
    let inv = Vec3A::select(small, d.signum() / f32::EPSILON, Vec3A::ONE / d);
    Ray {
        origin: origin.into(),
        direction: d,
        inv_direction: inv,
        tmin: 0.0,
        tmax,
    }
}

/// Origin for a ray leaving `p` on the side of `n`: offset enough to clear the surface it starts
/// on, in proportion to the size of the coordinates (f32 error grows with them).
#[inline]
pub fn offset_origin(p: Vec3, n: Vec3) -> Vec3 {
    let scale = 1e-4 * (1.0 + p.abs().max_element());
    p + n * scale
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mesh::sphere;

    /// A 2,000-corner polygon face, halved into local triangles by the loader (mesh.rs), gives
    /// a shallow tree (a fan's nested slivers gave one level per triangle).
    #[test]
    fn a_large_polygon_gives_a_shallow_tree() {
        let tmp = tempfile::tempdir().unwrap();
        let n = 2000;
        let path = tmp.path().join("disc.obj");
        std::fs::write(&path, crate::mesh::polygon_obj(n)).unwrap();
        let m = TriMesh::load_obj(&path, Material::Diffuse { albedo: Vec3::ONE }).unwrap();
        let g = Geometry::new(&[m]);
        assert_eq!(g.triangle_count(), n - 2);
        assert!(g.depth() <= 10, "{}", g.depth());
    }

    #[test]
    fn closest_hit_and_shadow_on_a_sphere_and_quad() {
        let m = Material::Diffuse { albedo: Vec3::ONE };
        let mut floor = TriMesh::quad([10.0, 10.0], m);
        floor.transform(&glam::Mat4::from_translation(Vec3::new(0.0, -2.0, 0.0)));
        let g = Geometry::new(&[sphere(Vec3::ZERO, 1.0, 4, m), floor]);
        let h = g
            .intersect(Vec3::new(0.0, 0.0, 5.0), -Vec3::Z, f32::INFINITY)
            .unwrap();
        assert!((h.t - 4.0).abs() < 1e-2, "{}", h.t);
        assert!(h.geo_normal.z > 0.99 && h.shading_normal.z > 0.99);
        assert_eq!(h.material, 0);
        // From inside, the normal faces the ray.
        let h = g.intersect(Vec3::ZERO, Vec3::X, f32::INFINITY).unwrap();
        assert!(h.geo_normal.x < -0.99);
        // The floor from above and below.
        let h = g
            .intersect(Vec3::new(3.0, 0.0, 0.0), -Vec3::Y, f32::INFINITY)
            .unwrap();
        assert!((h.t - 2.0).abs() < 1e-5 && h.material == 1 && h.geo_normal.y > 0.999);
        let h = g
            .intersect(Vec3::new(3.0, -5.0, 0.0), Vec3::Y, f32::INFINITY)
            .unwrap();
        assert!((h.t - 3.0).abs() < 1e-5 && h.geo_normal.y < -0.999);
        assert!(g.occluded(Vec3::new(0.0, 0.0, 5.0), -Vec3::Z, 100.0));
        assert!(!g.occluded(Vec3::new(0.0, 0.0, 5.0), -Vec3::Z, 3.0));
        assert!(!g.occluded(Vec3::new(0.0, 0.0, 5.0), Vec3::Z, f32::INFINITY));
        assert!(g
            .intersect(Vec3::new(0.0, 0.0, 5.0), Vec3::Z, f32::INFINITY)
            .is_none());
    }

    #[test]
    fn barycentric_interpolation_of_normals() {
        let m = Material::Diffuse { albedo: Vec3::ONE };
        let mesh = TriMesh {
            positions: vec![Vec3::ZERO, Vec3::X, Vec3::Y],
            normals: Some(vec![Vec3::Z, Vec3::new(1.0, 0.0, 1.0).normalize(), Vec3::Z]),
            indices: vec![[0, 1, 2]],
            material: m,
        };
        let g = Geometry::new(&[mesh]);
        // Near vertex 1 the shading normal tilts towards +X; near vertex 2 it does not.
        let h1 = g
            .intersect(Vec3::new(0.9, 0.05, 1.0), -Vec3::Z, 10.0)
            .unwrap();
        let h2 = g
            .intersect(Vec3::new(0.05, 0.9, 1.0), -Vec3::Z, 10.0)
            .unwrap();
        assert!(h1.shading_normal.x > 0.5, "{}", h1.shading_normal);
        assert!(h2.shading_normal.x < 0.1, "{}", h2.shading_normal);
    }

    /// With angle-weighted vertex normals a coarse sphere shades like a sphere: the shading
    /// normal at a hit is close to the radial direction, much closer than the facet's normal.
    #[test]
    fn smooth_sphere_shading_normals_are_radial() {
        let m = Material::Diffuse { albedo: Vec3::ONE };
        let faceted = Geometry::new(&[sphere(Vec3::ZERO, 1.0, 1, m)]);
        let mut smooth = sphere(Vec3::ZERO, 1.0, 1, m);
        smooth.smooth_normals();
        let smooth = Geometry::new(&[smooth]);
        let (mut err_f, mut err_s) = (0.0f32, 0.0f32);
        for k in 0..64 {
            let a = k as f32 * 0.37;
            let target = Vec3::new(0.3 * a.cos(), 0.3 * a.sin(), 0.0);
            let o = Vec3::new(0.0, 0.0, 4.0);
            let d = (target - o).normalize();
            let hf = faceted.intersect(o, d, f32::INFINITY).unwrap();
            let hs = smooth.intersect(o, d, f32::INFINITY).unwrap();
            assert!((hf.shading_normal - hf.geo_normal).length() < 1e-5);
            err_f = err_f.max(1.0 - hf.shading_normal.dot(hf.position.normalize()));
            err_s = err_s.max(1.0 - hs.shading_normal.dot(hs.position.normalize()));
        }
        assert!(err_s < 0.25 * err_f, "{err_s} vs {err_f}");
    }

    /// A direction uniform on the sphere.
    fn unit_dir(rng: &mut rand_pcg::Pcg32) -> Vec3 {
        use rand::Rng;
        let z: f32 = 2.0 * rng.random::<f32>() - 1.0;
        let phi = std::f32::consts::TAU * rng.random::<f32>();
        let r = (1.0 - z * z).max(0.0).sqrt();
        Vec3::new(r * phi.cos(), r * phi.sin(), z)
    }

    /// The AVX2 node test finds the same hits as `obvhs`'s, bit for bit, for rays from outside,
    /// from inside and from surface points (where this CPU has AVX2; elsewhere both run the
    /// baseline and the test checks the dispatch).
    #[test]
    fn node_tests_agree_bit_for_bit() {
        use rand::{Rng, SeedableRng};
        let m = Material::Diffuse { albedo: Vec3::ONE };
        let mut floor = TriMesh::quad([40.0, 40.0], m);
        floor.transform(&glam::Mat4::from_translation(Vec3::new(0.0, -1.0, 0.0)));
        let g = Geometry::new(&[sphere(Vec3::ZERO, 1.0, 4, m), floor]);
        let mut rng = rand_pcg::Pcg32::seed_from_u64(5);
        let dir = unit_dir;
        let (mut hits, mut blocked) = (0, 0);
        for k in 0..20_000 {
            let o = match k % 3 {
                0 => Vec3::new(0.0, 0.5, 6.0) + 0.5 * dir(&mut rng),
                1 => 0.5 * dir(&mut rng),
                _ => Vec3::new(
                    8.0 * rng.random::<f32>() - 4.0,
                    -1.0 + 1e-3,
                    8.0 * rng.random::<f32>() - 4.0,
                ),
            };
            let mut d = dir(&mut rng);
            if k % 7 == 0 {
                d.x = 0.0; // axis-parallel planes: 1 / d is clamped
            }
            let tmax = if k % 5 == 0 { 2.0 } else { f32::INFINITY };
            let a = g.intersect_using(Traversal::Baseline, o, d, tmax);
            let b = g.intersect_using(Traversal::Avx2, o, d, tmax);
            match (a, b) {
                (None, None) => {}
                (Some(a), Some(b)) => {
                    hits += 1;
                    assert_eq!(a.t.to_bits(), b.t.to_bits(), "ray {k}");
                    assert_eq!(a.position, b.position, "ray {k}");
                    assert_eq!(a.shading_normal, b.shading_normal, "ray {k}");
                    assert_eq!(a.geo_normal, b.geo_normal, "ray {k}");
                    assert_eq!(a.material, b.material, "ray {k}");
                }
                _ => panic!("ray {k}: {a:?} vs {b:?}"),
            }
            let oa = g.occluded_using(Traversal::Baseline, o, d, tmax);
            assert_eq!(oa, g.occluded_using(Traversal::Avx2, o, d, tmax), "ray {k}");
            assert_eq!(oa, a.is_some(), "ray {k}");
            blocked += oa as usize;
        }
        assert!(hits > 5_000 && hits < 19_000, "{hits}");
        assert_eq!(blocked, hits);
        assert_eq!(
            Traversal::Avx2.or_baseline() == Traversal::Avx2,
            Traversal::detect() != Traversal::Baseline,
            "Avx2 runs where the CPU has it"
        );
        // `intersect` and `occluded` run the test found at construction.
        assert_eq!(g.traversal(), Traversal::detect());
    }

    /// The closest hit by every triangle in turn (`RtTriangle::intersect`, the leaf test's
    /// arithmetic), ties to the later scene triangle: what [`Traversal::Wide`] must find.
    /// Also: whether two scene triangles meet the ray at that distance.
    fn brute_force(g: &Geometry, o: Vec3, d: Vec3, tmax: f32) -> (Option<Hit>, bool) {
        let bvh = g.bvh.as_ref().unwrap();
        let ray = make_ray(o, d, tmax);
        let (mut best, mut prim, mut tie) = (tmax, u32::MAX, false);
        for (s, tri) in g.tris.iter().enumerate() {
            let t = tri.intersect(&ray);
            let scene = bvh.primitive_indices[s];
            if t < best {
                (best, prim, tie) = (t, s as u32, false);
            } else if t == best && prim != u32::MAX {
                let current = bvh.primitive_indices[prim as usize];
                tie |= scene != current;
                if scene > current {
                    prim = s as u32;
                }
            }
        }
        (g.hit(prim, best, None, &ray, o, d), tie)
    }

    /// The float-box traversal finds the brute-force closest hit, bit for bit, and the same `t`
    /// as `obvhs`'s traversal, on a mesh with shared edges hit head-on (ties), rays from outside,
    /// inside, surface points and along axes; shadow rays agree with the closest hit.
    #[test]
    fn the_float_box_traversal_finds_the_brute_force_hit() {
        use rand::{Rng, SeedableRng};
        if Traversal::Wide.or_baseline() != Traversal::Wide {
            return; // no AVX2 here: `node_tests_agree_bit_for_bit` checks the dispatch
        }
        let m = Material::Diffuse { albedo: Vec3::ONE };
        let mut floor = TriMesh::quad([40.0, 40.0], m);
        floor.transform(&glam::Mat4::from_translation(Vec3::new(0.0, -1.0, 0.0)));
        let mut grid = TriMesh::quad([2.0, 2.0], m);
        grid.transform(&glam::Mat4::from_translation(Vec3::new(3.0, 0.0, 0.0)));
        let g = Geometry::new(&[sphere(Vec3::ZERO, 1.0, 4, m), floor, grid]);
        assert!(g.wide.is_some());
        let mut rng = rand_pcg::Pcg32::seed_from_u64(9);
        let dir = unit_dir;
        let (mut hits, mut ties) = (0, 0);
        for k in 0..20_000 {
            let (o, mut d) = match k % 4 {
                0 => (
                    Vec3::new(0.0, 0.5, 6.0) + 0.5 * dir(&mut rng),
                    dir(&mut rng),
                ),
                1 => (0.5 * dir(&mut rng), dir(&mut rng)),
                2 => (
                    Vec3::new(
                        8.0 * rng.random::<f32>() - 4.0,
                        -1.0 + 1e-3,
                        8.0 * rng.random::<f32>() - 4.0,
                    ),
                    dir(&mut rng),
                ),
                // Straight down on the quad's diagonal: both of its triangles at one `t`.
                _ => {
                    let a = 2.0 * rng.random::<f32>() - 1.0;
                    (Vec3::new(3.0 + a, 2.0, a), -Vec3::Y)
                }
            };
            if k % 7 == 0 {
                d.x = 0.0; // axis-parallel planes: 1 / d is clamped
            }
            let tmax = if k % 5 == 0 { 2.5 } else { f32::INFINITY };
            let w = g.intersect_using(Traversal::Wide, o, d, tmax);
            let (b, tie) = brute_force(&g, o, d, tmax);
            ties += tie as usize;
            let base = g.intersect_using(Traversal::Baseline, o, d, tmax);
            match (w, b) {
                (None, None) => assert!(base.is_none(), "ray {k}"),
                (Some(w), Some(b)) => {
                    hits += 1;
                    assert_eq!(w.t.to_bits(), b.t.to_bits(), "ray {k}");
                    assert_eq!(w.position, b.position, "ray {k}");
                    assert_eq!(w.geo_normal, b.geo_normal, "ray {k}");
                    assert_eq!(w.shading_normal, b.shading_normal, "ray {k}");
                    assert_eq!(w.material, b.material, "ray {k}");
                    let base = base.unwrap_or_else(|| panic!("ray {k}: obvhs misses"));
                    assert_eq!(w.t.to_bits(), base.t.to_bits(), "ray {k}");
                    assert_eq!(w.geo_normal, base.geo_normal, "ray {k}");
                    assert_eq!(w.shading_normal, base.shading_normal, "ray {k}");
                }
                _ => panic!("ray {k}: {w:?} vs {b:?}"),
            }
            assert_eq!(
                g.occluded_using(Traversal::Wide, o, d, tmax),
                w.is_some(),
                "ray {k}"
            );
        }
        assert!(hits > 8_000 && hits < 19_000, "{hits}");
        assert!(
            ties > 500,
            "rays down the quad's diagonal meet both halves: {ties}"
        );
    }

    /// Rays a renderer should never make but user data can: NaN or infinite origins and
    /// directions, a zero direction, a zero or NaN `tmax`; and a scene far from the origin and
    /// one of huge size. Every traversal misses such rays alike (no panic, no hit from nowhere),
    /// and finds the same hits far away.
    #[test]
    fn traversals_agree_on_degenerate_rays_and_extreme_scenes() {
        let m = Material::Diffuse { albedo: Vec3::ONE };
        let g = Geometry::new(&[sphere(Vec3::ZERO, 1.0, 3, m)]);
        let (n, i) = (f32::NAN, f32::INFINITY);
        let rays = [
            (Vec3::new(n, 0.0, 5.0), -Vec3::Z, i),
            (Vec3::new(0.0, 0.0, 5.0), Vec3::new(0.0, n, -1.0), i),
            (Vec3::new(0.0, 0.0, i), -Vec3::Z, i),
            (Vec3::new(0.0, 0.0, 5.0), Vec3::new(0.0, 0.0, -i), i),
            (Vec3::new(0.0, 0.0, 5.0), Vec3::ZERO, i),
            (Vec3::new(0.0, 0.0, 5.0), -Vec3::Z, 0.0),
            (Vec3::new(0.0, 0.0, 5.0), -Vec3::Z, n),
            (Vec3::new(0.0, 0.0, 5.0), -Vec3::Z, -1.0),
        ];
        for tr in [Traversal::Baseline, Traversal::Avx2, Traversal::Wide] {
            for (k, &(o, d, tmax)) in rays.iter().enumerate() {
                let h = g.intersect_using(tr, o, d, tmax);
                assert!(h.is_none(), "{tr:?} ray {k}: {h:?}");
                assert!(!g.occluded_using(tr, o, d, tmax), "{tr:?} ray {k}");
            }
        }
        for (centre, radius) in [
            (Vec3::splat(1e6), 1.0),
            (Vec3::ZERO, 1e10),
            (Vec3::ZERO, 1e-10),
        ] {
            let g = Geometry::new(&[sphere(centre, radius, 3, m)]);
            let o = centre + Vec3::new(0.1, 0.2, 5.0) * radius;
            let hits = [Traversal::Baseline, Traversal::Avx2, Traversal::Wide].map(|tr| {
                g.intersect_using(tr, o, -Vec3::Z, f32::INFINITY)
                    .map(|h| h.t)
            });
            let t = hits[0].unwrap_or_else(|| panic!("{centre} {radius}: {hits:?}"));
            assert!((t / radius - 4.0).abs() < 0.05, "{t}");
            assert!(hits.iter().all(|h| *h == Some(t)), "{hits:?}");
        }
    }

    /// `make_ray` builds what `Ray::new` builds (after the negative zeros are made positive).
    #[test]
    fn rays_match_obvhs() {
        let o = Vec3::new(1.0, -2.0, 3.0);
        for d in [
            Vec3::new(0.3, -0.4, 0.5),
            Vec3::new(0.0, -0.0, 1.0),
            Vec3::new(1e-9, -1e-9, -1.0),
            Vec3::new(f32::EPSILON, -f32::EPSILON, 2.0 * f32::EPSILON),
            Vec3::new(-1e30, 1e-30, 7.0),
        ] {
            let a = make_ray(o, d, 5.0);
            let b = Ray::new(o.into(), (d + Vec3::ZERO).into(), 0.0, 5.0);
            for (x, y) in [
                (a.origin, b.origin),
                (a.direction, b.direction),
                (a.inv_direction, b.inv_direction),
            ] {
                assert_eq!(
                    x.to_array().map(f32::to_bits),
                    y.to_array().map(f32::to_bits),
                    "{d}"
                );
            }
            assert_eq!((a.tmin, a.tmax), (b.tmin, b.tmax));
        }
    }

    /// Copies of one triangle (in two meshes, corners in other orders) are built over once:
    /// before, 20,000 copies took 35 s (one PLOC merge per pass) and made a tree as deep as
    /// there were copies; the test version of `obvhs` refuses trees deeper than 32.
    #[test]
    fn copies_of_a_triangle_are_built_over_once() {
        let m = Material::Diffuse { albedo: Vec3::ONE };
        let (a, b, c) = (Vec3::ZERO, Vec3::X, Vec3::new(0.0, -0.0, 1.0));
        let copies = |n: usize, tri: [Vec3; 3]| TriMesh {
            positions: (0..n).flat_map(|_| tri).collect(),
            normals: None,
            indices: (0..n as u32)
                .map(|i| [3 * i, 3 * i + 1, 3 * i + 2])
                .collect(),
            material: m,
        };
        let meshes = [
            copies(2000, [a, b, c]),
            copies(1000, [c, a, b]),
            copies(1000, [b, a, c]),
        ];
        let g = Geometry::new(&meshes);
        assert_eq!((g.triangle_count(), g.depth()), (1, 1));
        let h = g
            .intersect(Vec3::new(0.25, 1.0, 0.25), -Vec3::Y, 10.0)
            .unwrap();
        assert_eq!((h.t, h.material), (1.0, 0));
        // Distinct triangles stay, and an ordinary mesh's tree is shallow.
        let g = Geometry::new(&[sphere(Vec3::ZERO, 1.0, 5, m), copies(1, [a, b, c])]);
        assert_eq!(g.triangle_count(), 8 * 4usize.pow(5) + 1);
        assert!((2..=8).contains(&g.depth()), "{}", g.depth());
    }

    #[test]
    fn empty_geometry_misses_everything() {
        let g = Geometry::new(&[]);
        assert_eq!((g.triangle_count(), g.depth()), (0, 0));
        assert!(g.intersect(Vec3::ZERO, Vec3::X, f32::INFINITY).is_none());
        assert!(!g.occluded(Vec3::ZERO, Vec3::X, f32::INFINITY));
    }
}
