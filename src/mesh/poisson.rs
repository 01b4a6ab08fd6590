//! Screened Poisson surface reconstruction (Kazhdan and Hoppe 2013) of an
//! oriented point cloud into a triangle mesh, with low-density parts trimmed.
//!
//! The solver is the `poisson_reconstruction` crate (multigrid screened
//! Poisson on quadratic B-splines over a sparse hierarchical grid); its
//! marching cubes extracts the zero level set, with vertices shared between
//! adjacent cubes (one per grid edge), so a closed surface comes out as a
//! closed, edge-manifold mesh. Why this one: it is a maintained, pure-Rust
//! implementation of the screened method; the benchmark `bench_repair`
//! measures its accuracy (C2C to the truth) next to Kazhdan's own
//! implementation as shipped in Open3D, on the same input.
//!
//! Depth: the finest grid has `2^depth` cells along the longest side of the
//! input's bounding box. A sensible depth makes a leaf cell about the sample
//! spacing: 7 for ~20k points over a 1 m sphere, 8 for the 1.8 m actor.
//!
//! Trimming: Poisson closes every surface, also where there were no samples
//! (holes, cut ends). A triangle is trimmed off when one of its vertices has
//! fewer than `trim_min_samples` input points within `trim_radius_cells`
//! leaf cells (the sample density is low there). A closed, evenly sampled
//! surface loses nothing, so it stays watertight.
//!
//! Invariants of the result: triangles are oriented outwards (positive signed
//! volume for a closed surface) and refer to existing vertices; vertex normals
//! are set.
//!
//! ```
//! use gaitrig::mesh::poisson::{reconstruct, PoissonOptions, boundary_edges};
//! use gaitrig::mesh::metric::fibonacci_sphere;
//! let pts = fibonacci_sphere(4000, 0.5, 0.0);
//! let nrm: Vec<_> = pts.iter().map(|p| p.coords.normalize()).collect();
//! let m = reconstruct(&pts, &nrm, &PoissonOptions { depth: 5, ..PoissonOptions::default() }).unwrap();
//! assert_eq!(boundary_edges(&m), 0);
//! ```

use super::Mesh;
use super::icp::Cloud;
use nalgebra::{Point3, Vector3};
use rayon::prelude::*;
use std::collections::HashMap;

/// Errors of reconstruction.
#[derive(Debug, thiserror::Error)]
pub enum PoissonError {
    /// Too few points.
    #[error("{points} points are too few for a surface (need at least {min})")]
    TooFew {
        /// Points given.
        points: usize,
        /// Minimum.
        min: usize,
    },
    /// Points and normals differ in number.
    #[error("{normals} normals for {points} points")]
    NormalCount {
        /// Normals.
        normals: usize,
        /// Points.
        points: usize,
    },
    /// A point or normal is not finite, or a normal is zero.
    #[error("point {index} has a non-finite coordinate or a zero or non-finite normal")]
    BadPoint {
        /// Index.
        index: usize,
    },
    /// The points span no volume.
    #[error("the points are degenerate (bounding box extent {extent} m)")]
    Degenerate {
        /// Longest extent.
        extent: f64,
    },
    /// A parameter is out of range.
    #[error("option {field} = {value} is out of range ({range})")]
    BadOption {
        /// The option.
        field: &'static str,
        /// Its value.
        value: f64,
        /// The allowed range.
        range: &'static str,
    },
    /// The solver produced no surface.
    #[error("the reconstruction has no surface (all trimmed or no zero crossing)")]
    NoSurface,
}

/// Options of [`reconstruct`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PoissonOptions {
    /// Finest grid level: `2^depth` cells along the longest side.
    pub depth: usize,
    /// Level of the sample density estimation (<= depth).
    pub density_depth: usize,
    /// Screening weight (0: plain Poisson).
    pub screening: f64,
    /// Conjugate-gradient iterations per level.
    pub cg_iterations: usize,
    /// Trimming radius, in leaf cells.
    pub trim_radius_cells: f64,
    /// A vertex with fewer samples than this within the radius is trimmed (0: no trimming).
    pub trim_min_samples: usize,
}

impl Default for PoissonOptions {
    fn default() -> Self {
        PoissonOptions {
            depth: 8,
            density_depth: 6,
            screening: 4.0,
            cg_iterations: 10,
            trim_radius_cells: 2.0,
            trim_min_samples: 1,
        }
    }
}

/// Reconstructs a surface from points and their outward normals.
pub fn reconstruct(
    points: &[Point3<f64>],
    normals: &[Vector3<f64>],
    opt: &PoissonOptions,
) -> Result<Mesh, PoissonError> {
    const MIN: usize = 10;
    if points.len() < MIN {
        return Err(PoissonError::TooFew { points: points.len(), min: MIN });
    }
    if normals.len() != points.len() {
        return Err(PoissonError::NormalCount { normals: normals.len(), points: points.len() });
    }
    if !(1..=11).contains(&opt.depth) {
        return Err(PoissonError::BadOption { field: "depth", value: opt.depth as f64, range: "1..=11" });
    }
    if opt.density_depth > opt.depth {
        return Err(PoissonError::BadOption {
            field: "density_depth",
            value: opt.density_depth as f64,
            range: "0..=depth",
        });
    }
    if !(opt.screening >= 0.0 && opt.screening.is_finite()) {
        return Err(PoissonError::BadOption { field: "screening", value: opt.screening, range: ">= 0" });
    }
    if !(opt.trim_radius_cells > 0.0 && opt.trim_radius_cells.is_finite()) {
        return Err(PoissonError::BadOption { field: "trim_radius_cells", value: opt.trim_radius_cells, range: "> 0" });
    }
    let mut unit = Vec::with_capacity(normals.len());
    for (index, (p, n)) in points.iter().zip(normals).enumerate() {
        let l = n.norm();
        if !p.coords.iter().all(|c| c.is_finite()) || !l.is_finite() || l <= 0.0 {
            return Err(PoissonError::BadPoint { index });
        }
        unit.push(n / l);
    }
    let (mut lo, mut hi) = (points[0], points[0]);
    for p in points {
        lo = lo.inf(p);
        hi = hi.sup(p);
    }
    let extent = (hi - lo).max();
    if extent <= 1e-9 {
        return Err(PoissonError::Degenerate { extent });
    }
    // The crate uses its own nalgebra version; hand it its types.
    use poisson_reconstruction::PoissonReconstruction;
    type P = nalgebra033::Point3<f64>;
    type V = nalgebra033::Vector3<f64>;
    let cp: Vec<P> = points.iter().map(|p| P::new(p.x, p.y, p.z)).collect();
    let cn: Vec<V> = unit.iter().map(|n| V::new(n.x, n.y, n.z)).collect();
    let rec = PoissonReconstruction::from_points_and_normals(
        &cp,
        &cn,
        opt.screening,
        opt.density_depth,
        opt.depth,
        opt.cg_iterations,
    );
    let buf = rec.reconstruct_mesh_buffers();
    let verts: Vec<Point3<f64>> = buf.vertices().iter().map(|p| Point3::new(p.x, p.y, p.z)).collect();
    let tris: Vec<[u32; 3]> = buf.indices().chunks_exact(3).map(|t| [t[0], t[1], t[2]]).collect();
    let leaf = extent / 2f64.powi(opt.depth as i32);
    let keep: Vec<bool> = if opt.trim_min_samples == 0 {
        vec![true; verts.len()]
    } else {
        let cloud = Cloud::new(points);
        let r = opt.trim_radius_cells * leaf;
        verts.par_iter().map(|v| cloud.count_within(v, r) >= opt.trim_min_samples).collect()
    };
    let mut mesh = compact(&verts, &tris, &keep);
    if mesh.triangles.is_empty() {
        return Err(PoissonError::NoSurface);
    }
    // Orient outwards: the implicit function's gradient follows the normals.
    let flip = {
        let mut agree = 0i64;
        let cloud = Cloud::new(&mesh.vertices);
        let vn = mesh.vertex_normals();
        for (p, n) in points.iter().zip(&unit).step_by((points.len() / 2000).max(1)) {
            let (j, _) = cloud.nearest(p);
            agree += if vn[j].dot(n) >= 0.0 { 1 } else { -1 };
        }
        agree < 0
    };
    if flip {
        for t in &mut mesh.triangles {
            t.swap(1, 2);
        }
    }
    mesh.normals = Some(mesh.vertex_normals());
    Ok(mesh)
}

/// Keeps the triangles whose three vertices are kept (and are distinct),
/// dropping unused vertices.
fn compact(verts: &[Point3<f64>], tris: &[[u32; 3]], keep: &[bool]) -> Mesh {
    let mut map = vec![u32::MAX; verts.len()];
    let mut out_v = Vec::new();
    let mut out_t = Vec::with_capacity(tris.len());
    for t in tris {
        if t[0] == t[1] || t[1] == t[2] || t[0] == t[2] {
            continue;
        }
        if !t.iter().all(|&i| keep.get(i as usize).copied().unwrap_or(false)) {
            continue;
        }
        let mut nt = [0u32; 3];
        for (k, &i) in t.iter().enumerate() {
            if map[i as usize] == u32::MAX {
                map[i as usize] = out_v.len() as u32;
                out_v.push(verts[i as usize]);
            }
            nt[k] = map[i as usize];
        }
        out_t.push(nt);
    }
    Mesh { vertices: out_v, triangles: out_t, normals: None }
}

/// Edges used by exactly one triangle (a hole's or a cut's border).
pub fn boundary_edges(mesh: &Mesh) -> usize {
    edge_use(mesh).values().filter(|&&c| c == 1).count()
}

/// Edges used by more than two triangles.
pub fn nonmanifold_edges(mesh: &Mesh) -> usize {
    edge_use(mesh).values().filter(|&&c| c > 2).count()
}

/// Whether every edge is shared by exactly two triangles.
pub fn is_watertight(mesh: &Mesh) -> bool {
    !mesh.triangles.is_empty() && edge_use(mesh).values().all(|&c| c == 2)
}

fn edge_use(mesh: &Mesh) -> HashMap<(u32, u32), u32> {
    let mut e = HashMap::with_capacity(mesh.triangles.len() * 3 / 2);
    for t in &mesh.triangles {
        for k in 0..3 {
            let (a, b) = (t[k], t[(k + 1) % 3]);
            *e.entry((a.min(b), a.max(b))).or_insert(0) += 1;
        }
    }
    e
}

/// Signed volume enclosed by a mesh (positive when oriented outwards).
pub fn signed_volume(mesh: &Mesh) -> f64 {
    mesh.triangles
        .iter()
        .map(|t| {
            let [a, b, c] = t.map(|i| mesh.vertices[i as usize].coords);
            a.dot(&b.cross(&c)) / 6.0
        })
        .sum()
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use crate::mesh::metric::{C2cOptions, c2c_hf, fibonacci_sphere};

    #[test]
    fn small_sphere_is_closed_and_close() {
        let pts = fibonacci_sphere(6000, 0.5, 0.0);
        let nrm: Vec<_> = pts.iter().map(|p| p.coords.normalize()).collect();
        let m = reconstruct(&pts, &nrm, &PoissonOptions { depth: 6, ..PoissonOptions::default() }).unwrap();
        assert!(is_watertight(&m), "boundary {} nonmanifold {}", boundary_edges(&m), nonmanifold_edges(&m));
        assert!(signed_volume(&m) > 0.0);
        let truth = fibonacci_sphere(40_000, 0.5, 0.7);
        let s = c2c_hf(&m.vertices, &truth, &C2cOptions::default()).unwrap();
        assert!(s.mean_mm < 5.0, "{s:?}");
    }

    #[test]
    fn bad_input_is_an_error() {
        let pts = fibonacci_sphere(100, 0.5, 0.0);
        let nrm: Vec<_> = pts.iter().map(|p| p.coords.normalize()).collect();
        let o = PoissonOptions::default();
        assert!(matches!(reconstruct(&pts[..5], &nrm[..5], &o), Err(PoissonError::TooFew { .. })));
        assert!(matches!(reconstruct(&pts, &nrm[..50], &o), Err(PoissonError::NormalCount { .. })));
        let mut bad = nrm.clone();
        bad[7] = Vector3::zeros();
        assert!(matches!(reconstruct(&pts, &bad, &o), Err(PoissonError::BadPoint { index: 7 })));
        let same = vec![Point3::new(1.0, 1.0, 1.0); 20];
        assert!(matches!(reconstruct(&same, &nrm[..20], &o), Err(PoissonError::Degenerate { .. })));
        assert!(matches!(
            reconstruct(&pts, &nrm, &PoissonOptions { depth: 0, ..o }),
            Err(PoissonError::BadOption { field: "depth", .. })
        ));
    }
}
