//! Surface extraction: Naive Surface Nets (a dual method: one vertex per
//! cube the surface crosses, at the centroid of the edge crossings; one quad
//! per crossed edge, between the four cubes around it), watertight and free
//! of marching cubes' ambiguous cases.
//!
//! [`extract`] runs on the carving's surface cubes only ([`crate::carve`]:
//! every cube the surface crosses is one of them, and the field is exact at
//! their corners), with the same vertex rule, quad rule, diagonal choice and
//! winding as the `fast-surface-nets` crate, which [`extract_dense`] runs on
//! a dense grid: on the same field the two give the same mesh (a test checks
//! it). Output: metres in the grid's frame, triangles counter-clockwise seen
//! from outside.
//!
//! ```
//! use gaitrig_hull::carve::Grid;
//! use gaitrig_hull::surface::extract_dense;
//! use nalgebra::Point3;
//! // A sphere of radius 5 (grid units) on a 16³ grid.
//! let grid = Grid { origin: Point3::origin(), h: 1.0, n: [16; 3], block: 16 };
//! let v: Vec<f32> = (0..17 * 17 * 17).map(|i| {
//!     let (x, y, z) = ((i % 17) as f32 - 8.0, ((i / 17) % 17) as f32 - 8.0, (i / 289) as f32 - 8.0);
//!     (x * x + y * y + z * z).sqrt() - 5.0
//! }).collect();
//! let m = extract_dense(&grid, &v);
//! let volume: f64 = m.triangles.iter().map(|t| {
//!     let [a, b, c] = t.map(|i| m.vertices[i as usize].coords);
//!     a.dot(&b.cross(&c)) / 6.0
//! }).sum();
//! assert!((volume - 4.0 / 3.0 * std::f64::consts::PI * 125.0).abs() < 25.0, "{volume}");
//! ```

use fast_surface_nets::ndshape::{RuntimeShape, Shape};
use fast_surface_nets::{SurfaceNetsBuffer, surface_nets};
use gaitrig_mesh::Mesh;
use nalgebra::{Point3, Vector3};
use rayon::prelude::*;

use crate::carve::{CarvedField, Grid};

const CORNERS: [[usize; 3]; 8] =
    [[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0], [0, 0, 1], [1, 0, 1], [0, 1, 1], [1, 1, 1]];
const EDGES: [[usize; 2]; 12] =
    [[0, 1], [0, 2], [0, 4], [1, 3], [1, 5], [2, 3], [2, 6], [3, 7], [4, 5], [4, 6], [5, 7], [6, 7]];

/// The centroid of the edge crossings of a cube with corner values `d`
/// (negative inside), in cube units; `None` without a crossing.
fn centroid(d: &[f32; 8]) -> Option<Vector3<f32>> {
    let neg = d.iter().filter(|v| **v < 0.0).count();
    if neg == 0 || neg == 8 {
        return None;
    }
    let mut sum = Vector3::zeros();
    let mut n = 0;
    for [a, b] in EDGES {
        let (d1, d2) = (d[a], d[b]);
        if (d1 < 0.0) != (d2 < 0.0) {
            let t = d1 / (d1 - d2);
            let ca = CORNERS[a].map(|c| c as f32);
            let cb = CORNERS[b].map(|c| c as f32);
            sum += Vector3::new(ca[0], ca[1], ca[2]) * (1.0 - t) + Vector3::new(cb[0], cb[1], cb[2]) * t;
            n += 1;
        }
    }
    Some(sum / n as f32)
}

/// The quad's two triangles, as `fast-surface-nets` chooses them.
fn quad(v: [u32; 4], p: [Point3<f64>; 4], negative_face: bool) -> [[u32; 3]; 2] {
    let [v1, v2, v3, v4] = v;
    if (p[0] - p[3]).norm_squared() < (p[1] - p[2]).norm_squared() {
        if negative_face { [[v1, v4, v2], [v1, v3, v4]] } else { [[v1, v2, v4], [v1, v4, v3]] }
    } else if negative_face {
        [[v2, v3, v4], [v2, v1, v3]]
    } else {
        [[v2, v4, v3], [v2, v3, v1]]
    }
}

/// What [`extract`] found besides the mesh.
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize)]
pub struct ExtractStats {
    /// Quads skipped because a cube around a crossed edge had no vertex
    /// (0 on a sound carving: a test checks it).
    pub missing_quads: u64,
}

/// Surface Nets over the carving's surface cubes (see the module docs).
pub fn extract(field: &CarvedField) -> gaitrig_mesh::Mesh {
    extract_with_stats(field).0
}

/// [`extract`], with its counters.
pub fn extract_with_stats(field: &CarvedField) -> (Mesh, ExtractStats) {
    let grid = field.grid;
    let b = grid.block;
    let p = b + 1;
    // Vertices per block: (local cube, position in grid units).
    let verts: Vec<Vec<(u32, Point3<f64>)>> = field
        .blocks
        .par_iter()
        .map(|blk| {
            let base = blk.coord.map(|c| c * b);
            let mut out = Vec::new();
            for &c in &blk.cubes {
                let c = c as usize;
                let (x, y, z) = (c % b, (c / b) % b, c / (b * b));
                let mut d = [0f32; 8];
                for (o, corner) in CORNERS.iter().enumerate() {
                    d[o] = -blk.corners[(x + corner[0]) + p * ((y + corner[1]) + p * (z + corner[2]))];
                }
                if let Some(cen) = centroid(&d) {
                    let q = Point3::new(
                        grid.origin.x + ((base[0] + x) as f64 + cen.x as f64) * grid.h,
                        grid.origin.y + ((base[1] + y) as f64 + cen.y as f64) * grid.h,
                        grid.origin.z + ((base[2] + z) as f64 + cen.z as f64) * grid.h,
                    );
                    out.push((c as u32, q));
                }
            }
            out
        })
        .collect();
    let mut offsets = Vec::with_capacity(verts.len() + 1);
    offsets.push(0u32);
    for v in &verts {
        offsets.push(offsets[offsets.len() - 1] + v.len() as u32);
    }
    let vertex_of = |i: i64, j: i64, k: i64| -> Option<u32> {
        if i < 0 || j < 0 || k < 0 {
            return None;
        }
        let (bi, local) = field.slot_of(i as usize, j as usize, k as usize)?;
        let list = &verts[bi];
        let at = list.binary_search_by_key(&(local as u32), |(c, _)| *c).ok()?;
        Some(offsets[bi] + at as u32)
    };
    let position = |v: u32| -> Point3<f64> {
        let bi = offsets.partition_point(|&o| o <= v) - 1;
        verts[bi][(v - offsets[bi]) as usize].1
    };
    let tris: Vec<(Vec<[u32; 3]>, u64)> = field
        .blocks
        .par_iter()
        .zip(&verts)
        .map(|(blk, list)| {
            let base = blk.coord.map(|c| c * b);
            let mut out = Vec::new();
            let mut missing = 0u64;
            let g = |x: usize, y: usize, z: usize| -blk.corners[x + p * (y + p * z)];
            for &(c, _) in list {
                let c = c as usize;
                let (x, y, z) = (c % b, (c / b) % b, c / (b * b));
                let (gi, gj, gk) = ((base[0] + x) as i64, (base[1] + y) as i64, (base[2] + z) as i64);
                let d1 = g(x, y, z);
                // (axis A's far corner, -B offset, -C offset) as fast-surface-nets orders them.
                type Axis = ((usize, usize, usize), [i64; 3], [i64; 3]);
                let axes: [Axis; 3] = [
                    ((x + 1, y, z), [0, 1, 0], [0, 0, 1]),
                    ((x, y + 1, z), [0, 0, 1], [1, 0, 0]),
                    ((x, y, z + 1), [1, 0, 0], [0, 1, 0]),
                ];
                for ((ax, ay, az), bo, co) in axes {
                    let d2 = g(ax, ay, az);
                    let negative_face = match (d1 < 0.0, d2 < 0.0) {
                        (true, false) => false,
                        (false, true) => true,
                        _ => continue,
                    };
                    let q = [
                        vertex_of(gi, gj, gk),
                        vertex_of(gi - bo[0], gj - bo[1], gk - bo[2]),
                        vertex_of(gi - co[0], gj - co[1], gk - co[2]),
                        vertex_of(gi - bo[0] - co[0], gj - bo[1] - co[1], gk - bo[2] - co[2]),
                    ];
                    let (Some(v1), Some(v2), Some(v3), Some(v4)) = (q[0], q[1], q[2], q[3]) else {
                        missing += 1;
                        continue;
                    };
                    let v = [v1, v2, v3, v4];
                    out.extend(quad(v, v.map(position), negative_face));
                }
            }
            (out, missing)
        })
        .collect();
    let vertices: Vec<Point3<f64>> = verts.into_iter().flatten().map(|(_, q)| q).collect();
    let mut stats = ExtractStats::default();
    let mut triangles = Vec::new();
    for (t, m) in tris {
        triangles.extend(t);
        stats.missing_quads += m;
    }
    (outward(Mesh { vertices, triangles, normals: None }), stats)
}

/// `fast-surface-nets` on a dense grid of values (negative inside; layout
/// `x + nx (y + ny z)` over [`Grid::points`]).
pub fn extract_dense(grid: &Grid, values: &[f32]) -> Mesh {
    let [px, py, pz] = grid.points();
    let shape = RuntimeShape::<u32, 3>::new([px as u32, py as u32, pz as u32]);
    debug_assert_eq!(shape.usize(), values.len());
    let mut buf = SurfaceNetsBuffer::default();
    surface_nets(values, &shape, [0; 3], [px as u32 - 1, py as u32 - 1, pz as u32 - 1], &mut buf);
    let vertices = buf
        .positions
        .iter()
        .map(|q| {
            Point3::new(
                grid.origin.x + q[0] as f64 * grid.h,
                grid.origin.y + q[1] as f64 * grid.h,
                grid.origin.z + q[2] as f64 * grid.h,
            )
        })
        .collect();
    let triangles = buf.indices.chunks_exact(3).map(|t| [t[0], t[1], t[2]]).collect();
    outward(Mesh { vertices, triangles, normals: None })
}

/// `fast-surface-nets`' winding with negative inside is already the
/// project's (counter-clockwise seen from outside; the doc example checks
/// the volume's sign).
fn outward(m: Mesh) -> Mesh {
    m
}
