//! Taubin's λ|μ smoothing (Taubin 1995): alternating a shrinking Laplacian
//! step (`λ > 0`) and an inflating one (`μ < -λ`), a low-pass filter that
//! removes the voxel steps and noise without the shrinkage of plain
//! Laplacian smoothing. Uniform (umbrella) weights over each vertex's
//! neighbours; vertices on no triangle stay put. Optionally no vertex goes
//! below a floor (the hull stands on it).
//!
//! ```
//! use gaitrig_hull::smooth::{taubin, Taubin};
//! use gaitrig_mesh::Mesh;
//! use nalgebra::Point3;
//! // A flat square fan stays flat and keeps its corners' span.
//! let v = vec![Point3::new(0.0, 0.0, 0.0), Point3::new(1.0, 0.0, 0.0), Point3::new(1.0, 1.0, 0.0), Point3::new(0.0, 1.0, 0.0), Point3::new(0.5, 0.5, 0.0)];
//! let mut m = Mesh::new(v, vec![[0, 1, 4], [1, 2, 4], [2, 3, 4], [3, 0, 4]]).unwrap();
//! taubin(&mut m, &Taubin::default());
//! assert!(m.vertices.iter().all(|p| p.z.abs() < 1e-12));
//! ```

use gaitrig_mesh::Mesh;
use nalgebra::{Point3, Vector3};
use rayon::prelude::*;

/// Smoothing parameters.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Taubin {
    /// The shrinking step's factor (0 < λ < 1).
    pub lambda: f64,
    /// The inflating step's factor (μ < -λ).
    pub mu: f64,
    /// λ|μ pairs.
    pub iterations: usize,
    /// No vertex below this height (m).
    pub floor_z: Option<f64>,
}

impl Default for Taubin {
    /// λ = 0.5, μ = -0.53 (pass band k_PB = 1/λ + 1/μ ≈ 0.11), 10 pairs, no floor.
    fn default() -> Self {
        Taubin { lambda: 0.5, mu: -0.53, iterations: 10, floor_z: None }
    }
}

/// Each vertex's neighbours (compressed rows), from the triangles' edges.
fn neighbours(m: &Mesh) -> (Vec<u32>, Vec<u32>) {
    let n = m.vertices.len();
    let mut pairs: Vec<(u32, u32)> = Vec::with_capacity(m.triangles.len() * 6);
    for t in &m.triangles {
        for (a, b) in [(t[0], t[1]), (t[1], t[2]), (t[2], t[0])] {
            if a != b {
                pairs.push((a, b));
                pairs.push((b, a));
            }
        }
    }
    pairs.par_sort_unstable();
    pairs.dedup();
    let mut start = vec![0u32; n + 1];
    for &(a, _) in &pairs {
        start[a as usize + 1] += 1;
    }
    for i in 0..n {
        start[i + 1] += start[i];
    }
    (start, pairs.into_iter().map(|(_, b)| b).collect())
}

fn step(points: &[Point3<f64>], start: &[u32], adj: &[u32], factor: f64, out: &mut [Point3<f64>]) {
    out.par_iter_mut().enumerate().for_each(|(i, o)| {
        let (s, e) = (start[i] as usize, start[i + 1] as usize);
        if s == e {
            *o = points[i];
            return;
        }
        let mut c = Vector3::zeros();
        for &j in &adj[s..e] {
            c += points[j as usize].coords;
        }
        let lap = c / (e - s) as f64 - points[i].coords;
        *o = points[i] + lap * factor;
    });
}

/// Smooths the mesh in place (see the module docs); normals are dropped.
pub fn taubin(m: &mut Mesh, p: &Taubin) {
    let (start, adj) = neighbours(m);
    let mut a = std::mem::take(&mut m.vertices);
    let mut b = a.clone();
    for _ in 0..p.iterations {
        step(&a, &start, &adj, p.lambda, &mut b);
        step(&b, &start, &adj, p.mu, &mut a);
        if let Some(f) = p.floor_z {
            for v in &mut a {
                v.z = v.z.max(f);
            }
        }
    }
    m.vertices = a;
    m.normals = None;
}

/// Plain Laplacian smoothing (λ steps only), the shrinking reference of the tests.
pub fn laplacian(m: &mut Mesh, lambda: f64, iterations: usize) {
    let (start, adj) = neighbours(m);
    let mut a = std::mem::take(&mut m.vertices);
    let mut b = a.clone();
    for _ in 0..iterations {
        step(&a, &start, &adj, lambda, &mut b);
        std::mem::swap(&mut a, &mut b);
    }
    m.vertices = a;
    m.normals = None;
}
