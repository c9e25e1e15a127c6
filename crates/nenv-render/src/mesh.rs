//! Triangle meshes: OBJ files (through `tobj`) and quads, with a transform and a material.

use crate::material::Material;
use crate::{RenderError, Result};
use glam::{Mat4, Vec3};
use std::path::Path;

/// Triangles in world space, with optional per-vertex normals, and one material.
///
/// Shading: a mesh with normals is shaded with their barycentric interpolation (normals of
/// zero length fall back to the triangle's own); without them, it is faceted.
#[derive(Clone, Debug)]
pub struct TriMesh {
    pub positions: Vec<Vec3>,
    /// One normal per position, or none (flat shading with the geometric normal).
    pub normals: Option<Vec<Vec3>>,
    pub indices: Vec<[u32; 3]>,
    pub material: Material,
}

impl TriMesh {
    /// Loads every model of an OBJ file (faces triangulated) into one mesh. Normals are kept when
    /// the file gives one for every vertex. Fails, naming the file, when it cannot be read, has no
    /// triangles, or has a non-finite vertex.
    pub fn load_obj(path: &Path, material: Material) -> Result<TriMesh> {
        if !path.is_file() {
            return Err(RenderError::scene(path, "mesh file not found"));
        }
        let opts = tobj::LoadOptions {
            triangulate: true,
            single_index: true,
            ignore_points: true,
            ignore_lines: true,
        };
        let (models, _materials) = tobj::load_obj(path, &opts)
            .map_err(|e| RenderError::scene(path, format!("cannot read OBJ: {e}")))?;
        let mut positions = Vec::new();
        let mut normals = Vec::new();
        let mut all_have_normals = true;
        let mut indices = Vec::new();
        for model in &models {
            let m = &model.mesh;
            let base = positions.len() as u32;
            let count = m.positions.len() / 3;
            for p in m.positions.chunks_exact(3) {
                positions.push(Vec3::new(p[0], p[1], p[2]));
            }
            if m.normals.len() == m.positions.len() {
                for n in m.normals.chunks_exact(3) {
                    normals.push(Vec3::new(n[0], n[1], n[2]));
                }
            } else {
                all_have_normals = false;
            }
            for t in m.indices.chunks_exact(3) {
                if t.iter().any(|&i| i as usize >= count) {
                    return Err(RenderError::scene(path, "face index out of range"));
                }
                indices.push([base + t[0], base + t[1], base + t[2]]);
            }
        }
        let normals = (all_have_normals && !normals.is_empty()).then_some(normals);
        let mesh = TriMesh {
            positions,
            normals,
            indices,
            material,
        };
        mesh.validate(path)?;
        Ok(mesh)
    }

    /// A unit square in the XZ plane centred at the origin, facing +Y, scaled to `size = [x, z]`.
    pub fn quad(size: [f32; 2], material: Material) -> TriMesh {
        let (hx, hz) = (0.5 * size[0], 0.5 * size[1]);
        TriMesh {
            positions: vec![
                Vec3::new(-hx, 0.0, -hz),
                Vec3::new(hx, 0.0, -hz),
                Vec3::new(hx, 0.0, hz),
                Vec3::new(-hx, 0.0, hz),
            ],
            normals: None,
            // Counter-clockwise seen from +Y.
            indices: vec![[0, 2, 1], [0, 3, 2]],
            material,
        }
    }

    /// Checks that there is at least one triangle and that every vertex (and normal) is finite.
    /// `origin` names the file (or scene key) in the error.
    pub fn validate(&self, origin: &Path) -> Result<()> {
        if self.indices.is_empty() {
            return Err(RenderError::scene(origin, "mesh has no triangles"));
        }
        if let Some(i) = self.positions.iter().position(|p| !p.is_finite()) {
            return Err(RenderError::scene(
                origin,
                format!("vertex {} is not finite: {}", i + 1, self.positions[i]),
            ));
        }
        if let Some(n) = &self.normals {
            if let Some(i) = n.iter().position(|p| !p.is_finite()) {
                return Err(RenderError::scene(
                    origin,
                    format!("normal {} is not finite", i + 1),
                ));
            }
        }
        Ok(())
    }

    /// Applies an affine transform to positions (and its inverse transpose to normals).
    pub fn transform(&mut self, m: &Mat4) {
        for p in &mut self.positions {
            *p = m.transform_point3(*p);
        }
        if let Some(ns) = &mut self.normals {
            let nm = m.inverse().transpose();
            for n in ns.iter_mut() {
                *n = nm.transform_vector3(*n).normalize_or_zero();
            }
        }
    }

    pub fn triangle_count(&self) -> usize {
        self.indices.len()
    }

    /// Gives the mesh angle-weighted vertex normals (Thürmer and Wüthrich 1998: each triangle
    /// adds its unit normal weighted by its angle at the vertex) if it has no normals. Vertices
    /// at the same position share one normal, so that seams where a file splits a vertex (for
    /// texture coordinates) stay smooth.
    pub fn smooth_normals(&mut self) {
        if self.normals.is_some() {
            return;
        }
        let mut group = std::collections::HashMap::with_capacity(self.positions.len());
        let ids: Vec<usize> = self
            .positions
            .iter()
            .map(|p| {
                let key = p.to_array().map(|c| (c + 0.0).to_bits());
                let next = group.len();
                *group.entry(key).or_insert(next)
            })
            .collect();
        let mut sum = vec![Vec3::ZERO; group.len()];
        for t in &self.indices {
            let p = t.map(|i| self.positions[i as usize]);
            let n = (p[1] - p[0]).cross(p[2] - p[0]).normalize_or_zero();
            if n == Vec3::ZERO {
                continue;
            }
            for k in 0..3 {
                let a = (p[(k + 1) % 3] - p[k]).normalize_or_zero();
                let b = (p[(k + 2) % 3] - p[k]).normalize_or_zero();
                let angle = a.dot(b).clamp(-1.0, 1.0).acos();
                sum[ids[t[k] as usize]] += n * angle;
            }
        }
        self.normals = Some(ids.iter().map(|&g| sum[g].normalize_or_zero()).collect());
    }
}

/// `translate * rotate * scale`, rotation in degrees about X, then Y, then Z.
pub fn transform_matrix(translate: [f32; 3], rotate_deg: [f32; 3], scale: [f32; 3]) -> Mat4 {
    let r = glam::Quat::from_euler(
        glam::EulerRot::ZYX,
        rotate_deg[2].to_radians(),
        rotate_deg[1].to_radians(),
        rotate_deg[0].to_radians(),
    );
    Mat4::from_scale_rotation_translation(Vec3::from(scale), r, Vec3::from(translate))
}

/// A closed sphere (a subdivided octahedron pushed onto the sphere), flat-shaded: for tests.
pub fn sphere(centre: Vec3, radius: f32, subdivisions: u32, material: Material) -> TriMesh {
    let mut tris: Vec<[Vec3; 3]> = Vec::new();
    let (x, y, z) = (Vec3::X, Vec3::Y, Vec3::Z);
    for &(a, b, c) in &[
        (x, y, z),
        (y, -x, z),
        (-x, -y, z),
        (-y, x, z),
        (y, x, -z),
        (-x, y, -z),
        (-y, -x, -z),
        (x, -y, -z),
    ] {
        tris.push([a, b, c]);
    }
    for _ in 0..subdivisions {
        let mut next = Vec::with_capacity(tris.len() * 4);
        for [a, b, c] in tris {
            let ab = ((a + b) * 0.5).normalize();
            let bc = ((b + c) * 0.5).normalize();
            let ca = ((c + a) * 0.5).normalize();
            next.extend([[a, ab, ca], [ab, b, bc], [ca, bc, c], [ab, bc, ca]]);
        }
        tris = next;
    }
    let mut positions = Vec::with_capacity(tris.len() * 3);
    let mut indices = Vec::with_capacity(tris.len());
    for (i, t) in tris.iter().enumerate() {
        positions.extend(t.iter().map(|&p| centre + p * radius));
        let i = 3 * i as u32;
        indices.push([i, i + 1, i + 2]);
    }
    TriMesh {
        positions,
        normals: None,
        indices,
        material,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn diffuse() -> Material {
        Material::Diffuse { albedo: Vec3::ONE }
    }

    /// On a subdivided sphere the angle-weighted normal of every vertex is close to the radial
    /// direction, and the split vertices of one position get the same normal.
    #[test]
    fn smooth_normals_of_a_sphere_are_radial() {
        let mut m = sphere(Vec3::new(1.0, 2.0, 3.0), 2.0, 3, diffuse());
        assert!(m.normals.is_none());
        m.smooth_normals();
        let n = m.normals.as_ref().unwrap();
        assert_eq!(n.len(), m.positions.len());
        for (p, n) in m.positions.iter().zip(n) {
            let radial = (*p - Vec3::new(1.0, 2.0, 3.0)).normalize();
            assert!(n.dot(radial) > 0.995, "{n} vs {radial}");
            assert!((n.length() - 1.0).abs() < 1e-5);
        }
        // The sphere's triangles are all split (3 vertices each): equal positions, equal normals.
        let key = |p: Vec3| p.to_array().map(f32::to_bits);
        let mut seen = std::collections::HashMap::new();
        for (p, n) in m.positions.iter().zip(n) {
            let first = *seen.entry(key(*p)).or_insert(*n);
            assert_eq!(first, *n);
        }
    }

    /// A corner of a cube: the angle weights make the normal the diagonal whatever the
    /// triangulation (one face split into two triangles, the others not).
    #[test]
    fn angle_weights_do_not_depend_on_triangulation() {
        let o = Vec3::ZERO;
        let (x, y, z) = (Vec3::X, Vec3::Y, Vec3::Z);
        let mut m = TriMesh {
            positions: vec![o, x, y, z, x + y],
            normals: None,
            // Face z = 0 (two triangles, normals -Z), face y = 0 (one, -Y), face x = 0 (one, -X).
            indices: vec![[0, 2, 4], [0, 4, 1], [0, 1, 3], [0, 3, 2]],
            material: diffuse(),
        };
        m.smooth_normals();
        let n0 = m.normals.as_ref().unwrap()[0];
        let want = -Vec3::ONE.normalize();
        assert!((n0 - want).length() < 1e-5, "{n0}");
        // Normals given by a file are kept.
        let given = vec![Vec3::Z; 5];
        m.normals = Some(given.clone());
        m.smooth_normals();
        assert_eq!(m.normals, Some(given));
    }
}
