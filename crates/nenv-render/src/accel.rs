//! A BVH over every triangle of the scene (an 8-wide compressed BVH built by `obvhs`), with
//! closest-hit and shadow (any-hit) queries. Surfaces are two-sided.

use crate::material::Material;
use crate::mesh::TriMesh;
use glam::{Vec2, Vec3, Vec3A};
use obvhs::cwbvh::builder::build_cwbvh_from_tris;
use obvhs::cwbvh::CwBvh;
use obvhs::ray::{Ray, RayHit};
use obvhs::rt_triangle::RtTriangle;
use obvhs::triangle::Triangle;
use obvhs::BvhBuildParams;
use std::time::Duration;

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
    /// Per triangle: vertex normals (equal to the geometric normal for flat meshes).
    normals: Vec<[Vec3; 3]>,
    material_of: Vec<u32>,
    materials: Vec<Material>,
    /// Triangles of the scene (the BVH may list one in several leaves).
    count: usize,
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
    pub fn with_params(meshes: &[TriMesh], params: BvhBuildParams) -> Geometry {
        let mut tris = Vec::new();
        let mut normals = Vec::new();
        let mut material_of = Vec::new();
        let mut materials = Vec::new();
        for (mi, mesh) in meshes.iter().enumerate() {
            materials.push(mesh.material);
            for idx in &mesh.indices {
                let [a, b, c] = idx.map(|i| mesh.positions[i as usize]);
                let tri = Triangle {
                    v0: a.into(),
                    v1: b.into(),
                    v2: c.into(),
                };
                let ng: Vec3 = (b - a).cross(c - a).normalize_or_zero();
                if ng == Vec3::ZERO {
                    continue; // degenerate: can never be hit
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
                normals,
                material_of,
                materials,
                count: 0,
            };
        }
        let bvh = build_cwbvh_from_tris(&tris, params, &mut Duration::default());
        let order = &bvh.primitive_indices;
        let bvh_tris = order
            .iter()
            .map(|&i| {
                let t = &tris[i as usize];
                RtTriangle::new(t.v0, t.v1, t.v2)
            })
            .collect();
        let normals = order.iter().map(|&i| normals[i as usize]).collect();
        let material_of = order.iter().map(|&i| material_of[i as usize]).collect();
        Geometry {
            bvh: Some(bvh),
            count: tris.len(),
            tris: bvh_tris,
            normals,
            material_of,
            materials,
        }
    }

    pub fn triangle_count(&self) -> usize {
        self.count
    }

    pub fn material(&self, id: u32) -> &Material {
        &self.materials[id as usize]
    }

    /// The closest surface along `origin + t dir`, `t in (0, tmax)`; `dir` need not be unit.
    pub fn intersect(&self, origin: Vec3, dir: Vec3, tmax: f32) -> Option<Hit> {
        let bvh = self.bvh.as_ref()?;
        let ray = make_ray(origin, dir, tmax);
        let mut hit = RayHit::none();
        if !bvh.ray_traverse(ray, &mut hit, |r, id| self.tris[id].intersect(r)) {
            return None;
        }
        let id = hit.primitive_id as usize;
        let tri = &self.tris[id];
        // RtTriangle divides by the edge cross product (Triangle::compute_barycentric in obvhs 0.4
        // divides by the unit normal, which scales the weights by twice the area).
        let bary: Vec2 = tri.compute_barycentric(&ray);
        let ng: Vec3 = Vec3::from(tri.compute_normal());
        let side = if ng.dot(dir) > 0.0 { -1.0 } else { 1.0 };
        let ng = ng * side;
        let [n0, n1, n2] = self.normals[id];
        let w = 1.0 - bary.x - bary.y;
        let mut ns = (n0 * w + n1 * bary.x + n2 * bary.y).normalize_or_zero();
        if ns.dot(ng) < 0.0 {
            ns = -ns;
        }
        if ns == Vec3::ZERO || !ns.is_finite() {
            ns = ng;
        }
        let p = Vec3A::from(origin) + Vec3A::from(dir) * hit.t;
        Some(Hit {
            t: hit.t,
            position: p.into(),
            geo_normal: ng,
            shading_normal: ns,
            material: self.material_of[id],
        })
    }

    /// Whether anything blocks `origin + t dir` for `t in (0, tmax)`.
    pub fn occluded(&self, origin: Vec3, dir: Vec3, tmax: f32) -> bool {
        match &self.bvh {
            None => false,
            Some(bvh) => {
                let ray = make_ray(origin, dir, tmax);
                !bvh.ray_traverse_miss(ray, |r, id| self.tris[id].intersect(r))
            }
        }
    }
}

/// An obvhs ray. Negative zeros in the direction are made positive: the wide BVH's traversal
/// takes the octant from the sign bits and the slab test from `1 / d`, and the two disagree for
/// `-0.0` (such rays would miss everything).
#[inline]
fn make_ray(origin: Vec3, dir: Vec3, tmax: f32) -> Ray {
    let d = dir + Vec3::ZERO;
    Ray::new(origin.into(), d.into(), 0.0, tmax)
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

    #[test]
    fn empty_geometry_misses_everything() {
        let g = Geometry::new(&[]);
        assert!(g.intersect(Vec3::ZERO, Vec3::X, f32::INFINITY).is_none());
        assert!(!g.occluded(Vec3::ZERO, Vec3::X, f32::INFINITY));
    }
}
