//! Triangle meshes: OBJ files (through `tobj`) and quads, with a transform and a material.

use crate::material::Material;
use crate::{RenderError, Result};
use glam::{Mat4, Vec3};
use nenv_core::io::{check_input, read_input, MAX_INPUT_BYTES};
use std::cell::RefCell;
use std::io::Cursor;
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
    /// the file gives one for every vertex. Fails, naming the file, when it is not a regular file
    /// of at most [`MAX_INPUT_BYTES`] (checked before it is read), cannot be parsed, names a
    /// material library (`mtllib`) that is not a regular file, has no triangle of non-zero area,
    /// or has a non-finite vertex.
    ///
    /// Material libraries are checked but not read: materials come from the scene file. One that
    /// does not exist is ignored, as before.
    pub fn load_obj(path: &Path, material: Material) -> Result<TriMesh> {
        if !path.exists() {
            return Err(RenderError::scene(path, "mesh file not found"));
        }
        let bytes = read_input(path, "mesh", MAX_INPUT_BYTES)?;
        let opts = tobj::LoadOptions {
            triangulate: false, // see `triangulate`
            single_index: true,
            ignore_points: true,
            ignore_lines: true,
        };
        let folder = path.parent().unwrap_or(Path::new(""));
        let mtl_error = RefCell::new(None);
        let loaded = tobj::load_obj_buf(&mut Cursor::new(&bytes), &opts, |name| {
            let mtl = folder.join(name);
            if mtl.exists() {
                if let Err(e) = check_input(&mtl, "material library", MAX_INPUT_BYTES) {
                    mtl_error.borrow_mut().get_or_insert(e);
                }
            }
            Err(tobj::LoadError::OpenFileFailed) // not read: tobj goes on without materials
        });
        if let Some(e) = mtl_error.into_inner() {
            return Err(RenderError::scene(path, format!("mtllib {e}")));
        }
        let (models, _materials) =
            loaded.map_err(|e| RenderError::scene(path, format!("cannot read OBJ: {e}")))?;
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
            // Without `face_arities`, every face is a triangle.
            let arities: Vec<usize> = if m.face_arities.is_empty() {
                vec![3; m.indices.len() / 3]
            } else {
                m.face_arities.iter().map(|&a| a as usize).collect()
            };
            let mut at = 0;
            for arity in arities {
                let face = m.indices.get(at..at + arity);
                at += arity;
                let Some(face) = face.filter(|f| f.iter().all(|&i| (i as usize) < count)) else {
                    return Err(RenderError::scene(path, "face index out of range"));
                };
                triangulate(face, |t| indices.push(t.map(|i| base + i)));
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

    /// Checks that there is at least one triangle of non-zero area (see [`TriMesh::area_count`];
    /// the others can never be hit and are dropped by the BVH) and that every vertex (and normal)
    /// is finite. `origin` names the file (or scene key) in the error.
    pub fn validate(&self, origin: &Path) -> Result<()> {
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
        self.check_area()
            .map_err(|msg| RenderError::scene(origin, msg))
    }

    /// `Err` with the message `mesh has no triangles of non-zero area (...)` when the mesh has
    /// no triangle, or only degenerate ones.
    pub fn check_area(&self) -> std::result::Result<(), String> {
        match (self.indices.len(), self.area_count()) {
            (0, _) => Err("mesh has no triangles of non-zero area (no faces)".into()),
            (n, 0) => Err(format!(
                "mesh has no triangles of non-zero area ({n} faces, all degenerate)"
            )),
            _ => Ok(()),
        }
    }

    /// The number of triangles with a unit geometric normal (see [`geometric_normal`]).
    pub fn area_count(&self) -> usize {
        self.indices
            .iter()
            .filter(|t| {
                let [a, b, c] = t.map(|i| self.positions[i as usize]);
                geometric_normal(a, b, c) != Vec3::ZERO
            })
            .count()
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

/// Faces with at most this many corners are split as a fan from their first corner (as `tobj`
/// does, and as every mesh was before); larger ones by [`triangulate`]'s halving.
pub const FAN_MAX_CORNERS: usize = 8;

/// Splits a face (its corners in order) into triangles of the same winding, given to `out`.
///
/// Up to [`FAN_MAX_CORNERS`], a fan. Beyond, the face is halved: the triangle of the first
/// corner, the middle one and the last, then the same for the two arcs left, so that the
/// triangles are local and their boxes small. A fan of a 100,000-corner polygon gives 99,998
/// slivers through one corner whose boxes nest in each other: `obvhs`'s PLOC builder merges one
/// pair per pass over such boxes (their merge costs tie), which took minutes and gave a tree as
/// deep as the polygon has corners.
pub fn triangulate(face: &[u32], mut out: impl FnMut([u32; 3])) {
    let n = face.len();
    if n < 3 {
        return;
    }
    if n <= FAN_MAX_CORNERS {
        for k in 1..n - 1 {
            out([face[0], face[k], face[k + 1]]);
        }
        return;
    }
    let mut arcs = vec![(0, n - 1)];
    while let Some((a, b)) = arcs.pop() {
        if b - a < 2 {
            continue;
        }
        let m = (a + b) / 2;
        out([face[a], face[m], face[b]]);
        arcs.push((m, b));
        arcs.push((a, m));
    }
}

/// The unit normal of triangle `abc` (counter-clockwise), or zero for a triangle of zero (or
/// unrepresentably small) area: such a triangle can never be hit.
#[inline]
pub fn geometric_normal(a: Vec3, b: Vec3, c: Vec3) -> Vec3 {
    (b - a).cross(c - a).normalize_or_zero()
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

/// An OBJ of one face: a regular polygon of `n` corners on the unit circle of the XZ plane (for
/// the tests of the loader's triangulation and of the BVH over it).
#[cfg(test)]
pub(crate) fn polygon_obj(n: usize) -> String {
    let mut obj = String::new();
    for k in 0..n {
        let a = k as f32 / n as f32 * std::f32::consts::TAU;
        obj += &format!("v {} 0 {}\n", a.cos(), -a.sin());
    }
    obj += "f";
    for k in 1..=n {
        obj += &format!(" {k}");
    }
    obj + "\n"
}

#[cfg(test)]
mod tests {
    use super::*;

    fn diffuse() -> Material {
        Material::Diffuse { albedo: Vec3::ONE }
    }

    fn load(dir: &Path, text: &str) -> Result<TriMesh> {
        let p = dir.join("m.obj");
        std::fs::write(&p, text).unwrap();
        TriMesh::load_obj(&p, diffuse())
    }

    /// A 2,000-corner polygon is halved into 1,998 local triangles of its winding (its area,
    /// and a shallow tree); before, a fan of slivers whose boxes nest, which `obvhs` built into
    /// a tree 2,000 levels deep (100,000 corners: minutes). Small faces keep the fan.
    #[test]
    fn large_polygons_are_halved_into_local_triangles() {
        let tmp = tempfile::tempdir().unwrap();
        let n = 2000;
        let m = load(tmp.path(), &polygon_obj(n)).unwrap();
        assert_eq!(m.indices.len(), n - 2);
        let mut area = 0.0f64;
        let mut longest = 0.0f32;
        for t in &m.indices {
            let [a, b, c] = t.map(|i| m.positions[i as usize]);
            let cross = (b - a).cross(c - a);
            assert!(cross.y > 0.0, "winding of {t:?}");
            area += 0.5 * cross.length() as f64;
            longest = longest.max((c - a).length());
        }
        let disc = 0.5 * n as f64 * (std::f64::consts::TAU / n as f64).sin();
        assert!((area - disc).abs() < 1e-4 * disc, "{area} vs {disc}");
        // Only the first levels' triangles are wide (a fan's are nearly all).
        let wide = m.indices.iter().filter(|t| {
            let [a, _, c] = t.map(|i| m.positions[i as usize]);
            (c - a).length() > 0.1
        });
        assert!(wide.count() < n / 10 && longest <= 2.0);
        // The BVH over them stays shallow: accel.rs's tests.

        let m = load(
            tmp.path(),
            "v 0 0 0\nv 1 0 0\nv 1 0 1\nv 0 0 1\nv -1 0 1\nf 1 2 3 4 5\nf 1 2 3\n",
        )
        .unwrap();
        assert_eq!(m.indices, [[0, 1, 2], [0, 2, 3], [0, 3, 4], [0, 1, 2]]);
    }

    /// The files a mesh names are checked before anything is read; faces of zero area are
    /// counted; a face index past the vertices is an error.
    #[test]
    fn obj_files_are_checked() {
        let tmp = tempfile::tempdir().unwrap();
        let e = |text: &str| load(tmp.path(), text).unwrap_err().to_string();
        assert!(e("mtllib /dev/zero\nv 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n")
            .ends_with("m.obj: mtllib /dev/zero: is not a regular file (a device, FIFO or socket); a material library must be a file"));
        assert!(e("v 0 0 0\nv 1 0 0\nv 2 0 0\nf 1 2 3\nf 3 3 3\n")
            .ends_with("m.obj: mesh has no triangles of non-zero area (2 faces, all degenerate)"));
        assert!(
            e("v 0 0 0\n").ends_with("m.obj: mesh has no triangles of non-zero area (no faces)")
        );
        let bad = e("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 4\n");
        assert!(bad.contains("m.obj: cannot read OBJ: "), "{bad}");
        let folder = TriMesh::load_obj(tmp.path(), diffuse())
            .unwrap_err()
            .to_string();
        assert!(folder.ends_with("is a folder, not a mesh file"), "{folder}");
        let missing = TriMesh::load_obj(&tmp.path().join("none.obj"), diffuse()).unwrap_err();
        assert!(missing
            .to_string()
            .ends_with("none.obj: mesh file not found"));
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
