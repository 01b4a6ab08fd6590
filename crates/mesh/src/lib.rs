//! Triangle meshes: the type shared by the digital actor, the camera-selection
//! framework's metric, mesh repair and the gait analysis.
//!
//! Invariants: every triangle index is `< vertices.len()`; when `normals` is
//! `Some`, it has one unit normal per vertex. Coordinates are metres in the
//! world frame (z up, floor z = 0, x the walking direction) unless a reader is
//! told otherwise.
//!
//! ```
//! use gaitrig_mesh::Mesh;
//! use nalgebra::Point3;
//! let m = Mesh::new(
//!     vec![Point3::new(0.0, 0.0, 0.0), Point3::new(1.0, 0.0, 0.0), Point3::new(0.0, 1.0, 0.0)],
//!     vec![[0, 1, 2]],
//! ).unwrap();
//! assert!((m.area() - 0.5).abs() < 1e-12);
//! ```

use nalgebra::{Point3, Vector3};

/// Errors of mesh construction.
#[derive(Debug, thiserror::Error)]
pub enum MeshError {
    /// A triangle refers to a vertex that does not exist.
    #[error("triangle {triangle} refers to vertex {index}, but the mesh has {vertices} vertices")]
    BadIndex {
        /// Triangle number.
        triangle: usize,
        /// The offending index.
        index: u32,
        /// Number of vertices.
        vertices: usize,
    },
}

/// A name (of a region, a registration region, ...) that is not one of the
/// known ones; the `FromStr` error of this crate's named choices.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("unknown {what} {name:?} (expected {expected})")]
pub struct UnknownName {
    /// What was named.
    pub what: &'static str,
    /// The name given.
    pub name: String,
    /// The names there are.
    pub expected: &'static str,
}

/// An indexed triangle mesh.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Mesh {
    /// Vertex positions.
    pub vertices: Vec<Point3<f64>>,
    /// Triangles as vertex indices, counter-clockwise seen from outside.
    pub triangles: Vec<[u32; 3]>,
    /// Optional per-vertex unit normals.
    pub normals: Option<Vec<Vector3<f64>>>,
}

impl Mesh {
    /// Builds a mesh, checking the indices.
    pub fn new(vertices: Vec<Point3<f64>>, triangles: Vec<[u32; 3]>) -> Result<Mesh, MeshError> {
        for (t, tri) in triangles.iter().enumerate() {
            for &i in tri {
                if i as usize >= vertices.len() {
                    return Err(MeshError::BadIndex { triangle: t, index: i, vertices: vertices.len() });
                }
            }
        }
        Ok(Mesh { vertices, triangles, normals: None })
    }

    /// Total surface area.
    pub fn area(&self) -> f64 {
        self.triangles
            .iter()
            .map(|t| {
                let [a, b, c] = t.map(|i| self.vertices[i as usize]);
                (b - a).cross(&(c - a)).norm() * 0.5
            })
            .sum()
    }

    /// Area-weighted vertex normals, computed from the triangles.
    pub fn vertex_normals(&self) -> Vec<Vector3<f64>> {
        let mut n = vec![Vector3::zeros(); self.vertices.len()];
        for t in &self.triangles {
            let [a, b, c] = t.map(|i| self.vertices[i as usize]);
            let f = (b - a).cross(&(c - a));
            for &i in t {
                n[i as usize] += f;
            }
        }
        for v in &mut n {
            let l = v.norm();
            if l > 0.0 {
                *v /= l;
            }
        }
        n
    }
}

pub mod icp;
pub mod io;
pub mod metric;
pub mod poisson;
pub mod repair;
