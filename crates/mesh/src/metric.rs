//! The evaluation score: cloud-to-cloud (C2C) distance with a local quadric
//! ("height function", HF) model of the reference surface, as CloudCompare's
//! C2C HF model defines it, computed correctly.
//!
//! For each compared point P: its nearest reference point N; N's k nearest
//! reference neighbours (N included); their PCA frame (normal = the
//! eigenvector of the smallest eigenvalue); a least-squares height function
//! z = a + bx + cy + dx^2 + exy + fy^2 in that frame; and the distance from P
//! to that local surface, never more than |P - N|.
//!
//! Where CloudCompare takes the *vertical* height difference |z_P - f(x_P, y_P)|
//! in the local frame, this module finds the *closest point* of the height
//! field (Newton iterations on the squared distance), which is the distance to
//! the surface; the fit is done in coordinates scaled to the patch size, so it
//! stays well conditioned at any point density. Points whose neighbourhood is
//! degenerate (fewer than 6 neighbours, collinear, or an ill-conditioned fit)
//! fall back to the plane through the neighbours, and then to |P - N|.
//!
//! Results are in millimetres (inputs in metres). Work is spread over all
//! cores with rayon. The reference is indexed once in a uniform grid (cell
//! list) sized to about 3 points per occupied cell, whose exact nearest and
//! k-nearest searches beat a kd-tree here (measured, see `CellGrid`); a
//! heavily clustered cloud (a cell of more than 256 points) gets a kiddo
//! kd-tree instead, and a test checks that both give the same neighbours.
//! The result does not depend on the order of either cloud.
//!
//! ```
//! use gaitrig_mesh::metric::{c2c_hf, C2cOptions};
//! use nalgebra::Point3;
//! // A plane z = 0 against the plane z = 0.01 (1 cm offset).
//! let grid = |z: f64| -> Vec<Point3<f64>> {
//!     (0..40).flat_map(|i| (0..40).map(move |j| Point3::new(i as f64 * 0.01, j as f64 * 0.01, z))).collect()
//! };
//! let s = c2c_hf(&grid(0.01), &grid(0.0), &C2cOptions::default()).unwrap();
//! assert!((s.mean_mm - 10.0).abs() < 1e-6);
//! ```

use crate::Mesh;
use gaitrig_core::body::{Keypoint, Keypoints};
use kiddo::SquaredEuclidean;
use kiddo::immutable::float::kdtree::ImmutableKdTree;
use nalgebra::{Matrix3, Matrix6, Point3, SymmetricEigen, Vector3, Vector6};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use std::num::NonZero;
use std::sync::OnceLock;

/// Which cloud of a comparison.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum CloudRole {
    /// The compared cloud (its points are scored).
    Compared,
    /// The reference cloud (its surface is fitted).
    Reference,
}

impl std::fmt::Display for CloudRole {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            CloudRole::Compared => "compared",
            CloudRole::Reference => "reference",
        })
    }
}

/// Errors of the metric.
#[derive(Debug, thiserror::Error)]
pub enum MetricError {
    /// One of the clouds is empty (after region cropping).
    #[error("the {which} cloud has no points{detail}")]
    Empty {
        /// Which cloud.
        which: CloudRole,
        /// Extra context, e.g. the region.
        detail: String,
    },
    /// The neighbour count is out of range.
    #[error("k = {k} neighbours is outside 3..=200")]
    BadK {
        /// Given k.
        k: usize,
    },
    /// The reference has more points than the index can hold.
    #[error("the reference cloud has {points} points, more than 2^32 - 1")]
    TooMany {
        /// Number of points.
        points: usize,
    },
    /// A coordinate is NaN or infinite.
    #[error("the {which} cloud has a non-finite coordinate at point {index}")]
    NonFinite {
        /// Which cloud.
        which: CloudRole,
        /// Point index.
        index: usize,
    },
}

/// Options of the C2C computation.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct C2cOptions {
    /// Neighbours of N used for the local model (CloudCompare's KNN), N included.
    pub k: usize,
    /// Use the local model (true) or plain nearest-neighbour distance (false).
    pub local_model: bool,
    /// Find the closest point on the height field (true) or take the vertical
    /// height difference in the local frame, as CloudCompare does (false).
    pub closest_point: bool,
}

impl Default for C2cOptions {
    fn default() -> Self {
        C2cOptions { k: 12, local_model: true, closest_point: true }
    }
}

/// Summary statistics of the distances, millimetres.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct C2cStats {
    /// Number of compared points.
    pub points: usize,
    /// Mean distance.
    pub mean_mm: f64,
    /// Root mean square distance.
    pub rms_mm: f64,
    /// Largest distance.
    pub max_mm: f64,
    /// Median.
    pub p50_mm: f64,
    /// 95th percentile.
    pub p95_mm: f64,
    /// 99th percentile.
    pub p99_mm: f64,
}

/// The body region a score is taken over.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Region {
    /// The whole body.
    Full,
    /// Below the ischium (where gait lives).
    Subischial,
    /// The feet.
    Foot,
}

impl std::str::FromStr for Region {
    type Err = crate::UnknownName;
    fn from_str(s: &str) -> Result<Region, crate::UnknownName> {
        Region::from_name(s).ok_or_else(|| crate::UnknownName {
            what: "region",
            name: s.to_string(),
            expected: "full, subischial or foot",
        })
    }
}

impl Region {
    /// Parses `full`, `subischial` or `foot`.
    pub fn from_name(s: &str) -> Option<Region> {
        match s {
            "full" => Some(Region::Full),
            "subischial" => Some(Region::Subischial),
            "foot" => Some(Region::Foot),
            _ => None,
        }
    }
    /// The name.
    pub fn name(self) -> &'static str {
        match self {
            Region::Full => "full",
            Region::Subischial => "subischial",
            Region::Foot => "foot",
        }
    }
}

/// A region test built from body keypoints (see [`RegionFilter::contains`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RegionFilter {
    region: Region,
    ischium_z: f64,
    feet: [(Point3<f64>, Point3<f64>); 2],
    /// Per foot: ankle centre and unit shank axis (ankle -> knee); a foot
    /// point lies less than `foot_top` above the ankle along the shank axis.
    shank: [(Point3<f64>, Vector3<f64>); 2],
    foot_top: f64,
    foot_top_z: [f64; 2],
    foot_radius: f64,
}

impl RegionFilter {
    /// From keypoints (indexed by [`Keypoint::index`]). Subischial: below the
    /// hip joint centres' mean height minus 8 % of the leg length (the
    /// ischial tuberosities). Foot: within 11.5 cm (scaled with the foot length)
    /// of the heel-toe segment and below 6 cm above the ankle centre along the
    /// shank axis.
    pub fn from_keypoints(region: Region, kp: &Keypoints) -> RegionFilter {
        let g = |k: Keypoint| kp[k.index()];
        let hip_z = 0.5 * (g(Keypoint::LHip).z + g(Keypoint::RHip).z);
        let leg =
            0.5 * ((g(Keypoint::LHip) - g(Keypoint::LAnkle)).norm() + (g(Keypoint::RHip) - g(Keypoint::RAnkle)).norm());
        let foot_len =
            0.5 * ((g(Keypoint::LToe) - g(Keypoint::LHeel)).norm() + (g(Keypoint::RToe) - g(Keypoint::RHeel)).norm());
        RegionFilter {
            region,
            ischium_z: hip_z - 0.08 * leg,
            feet: [(g(Keypoint::LHeel), g(Keypoint::LToe)), (g(Keypoint::RHeel), g(Keypoint::RToe))],
            shank: [
                (g(Keypoint::LAnkle), (g(Keypoint::LKnee) - g(Keypoint::LAnkle)).normalize()),
                (g(Keypoint::RAnkle), (g(Keypoint::RKnee) - g(Keypoint::RAnkle)).normalize()),
            ],
            foot_top: 0.06 * foot_len / 0.2,
            foot_top_z: [f64::INFINITY; 2],
            foot_radius: 0.115 * foot_len / 0.2,
        }
    }

    /// Without keypoints: from the reference cloud's extent, for an upright
    /// subject standing on the floor (lowest point): ischium at 48 % of the
    /// height, feet below 8.5 % of the height.
    pub fn from_extent(region: Region, reference: &[Point3<f64>]) -> RegionFilter {
        let zmin = reference.iter().map(|p| p.z).fold(f64::INFINITY, f64::min);
        let zmax = reference.iter().map(|p| p.z).fold(f64::NEG_INFINITY, f64::max);
        let h = (zmax - zmin).max(0.0);
        let far = Point3::new(f64::INFINITY, f64::INFINITY, f64::INFINITY);
        RegionFilter {
            region,
            ischium_z: zmin + 0.48 * h,
            feet: [(far, far), (far, far)],
            shank: [(Point3::origin(), Vector3::z()); 2],
            foot_top: f64::INFINITY,
            foot_top_z: [zmin + 0.085 * h, zmin + 0.085 * h],
            foot_radius: f64::INFINITY,
        }
    }

    /// Whether a point lies in the region.
    pub fn contains(&self, p: &Point3<f64>) -> bool {
        match self.region {
            Region::Full => true,
            Region::Subischial => p.z < self.ischium_z,
            Region::Foot => (0..2).any(|i| {
                if p.z > self.foot_top_z[i] {
                    return false;
                }
                if !self.foot_radius.is_finite() {
                    return true;
                }
                let (ankle, axis) = self.shank[i];
                if (p - ankle).dot(&axis) > self.foot_top {
                    return false;
                }
                let (a, b) = self.feet[i];
                let ab = b - a;
                let u = ((p - a).dot(&ab) / ab.norm_squared().max(1e-12)).clamp(0.0, 1.0);
                (p - (a + ab * u)).norm() < self.foot_radius
            }),
        }
    }
}

/// Leaf size of the kd-tree (the fallback index).
const BUCKET: usize = 16;

/// A cell holding more than this many reference points makes the grid
/// unsuitable (a heavily clustered cloud): the kd-tree is used instead.
const MAX_CELL: usize = 256;

/// The reference surface, indexed for repeated queries.
#[derive(Debug)]
pub struct Reference {
    /// The points in the index's order: cell order of `grid` (within a cell
    /// by coordinates), so that points near in space are near in memory (and
    /// in the model cache), and the order does not depend on the input order.
    pts: Vec<[f64; 3]>,
    grid: CellGrid,
    /// The kd-tree, when the grid does not suit the cloud.
    tree: Option<ImmutableKdTree<f64, u64, 3, BUCKET>>,
}

/// A uniform grid (cell list) over the reference points, specialised for the
/// two searches of the metric: the nearest reference point of a query and
/// the k nearest reference points of a reference point. Exact: cube shells
/// of cells are scanned outwards until no unvisited cell can hold a closer
/// point. Measured on the benchmark's spheres (100k points, one thread):
/// nearest 21 ms and k-NN 29 ms against kiddo's 42 and 52 ms.
#[derive(Debug)]
struct CellGrid {
    lo: [f64; 3],
    h: f64,
    inv_h: f64,
    dims: [usize; 3],
    /// `starts[c]..starts[c + 1]`: the points of cell `c` (x fastest).
    starts: Vec<u32>,
    /// The most points in one cell.
    max_cell: usize,
}

/// Points per occupied cell the grid aims at (measured: 2.5-4 are best,
/// 6 is 20 % slower, 9 is 50 % slower).
const CELL_TARGET: f64 = 3.0;

impl CellGrid {
    /// Builds the grid; returns it and the points in cell order (within a
    /// cell, by coordinates).
    fn new(pts: &[[f64; 3]]) -> (CellGrid, Vec<[f64; 3]>) {
        let n = pts.len().max(1);
        let mut lo = [f64::INFINITY; 3];
        let mut hi = [f64::NEG_INFINITY; 3];
        for p in pts {
            for a in 0..3 {
                lo[a] = lo[a].min(p[a]);
                hi[a] = hi[a].max(p[a]);
            }
        }
        let ext = [0, 1, 2].map(|a| (hi[a] - lo[a]).max(0.0));
        let emax = ext.iter().copied().fold(0.0, f64::max);
        // Cap on the number of cells (the memory of `starts`).
        let max_cells = (8 * n).clamp(1 << 12, 1 << 24);
        let dims_for = |h: f64| -> [usize; 3] {
            // Saturating float-to-int casts; the cap below bounds the product.
            [0, 1, 2].map(|a| ((ext[a] / h).floor() as usize).saturating_add(1).clamp(1, 1 << 24))
        };
        let cells = |d: [usize; 3]| d[0].saturating_mul(d[1]).saturating_mul(d[2]);
        let mut h = if emax > 0.0 { emax / 32.0 } else { 1.0 };
        // Cell size: points per occupied cell measured at a trial size, and
        // scaled as for a surface (points per cell ~ h^2); twice.
        for _ in 0..2 {
            if emax <= 0.0 {
                break;
            }
            let d = dims_for(h);
            let mut seen = vec![false; cells(d)];
            let mut occ = 0usize;
            for p in pts {
                let c = Self::cell_of(p, &lo, 1.0 / h, &d);
                if !seen[c] {
                    seen[c] = true;
                    occ += 1;
                }
            }
            let m = n as f64 / occ.max(1) as f64;
            h *= (CELL_TARGET / m).sqrt();
            while cells(dims_for(h)) > max_cells {
                h *= 1.25;
            }
        }
        let dims = dims_for(h);
        let inv_h = 1.0 / h;
        let nc = cells(dims);
        let mut starts = vec![0u32; nc + 1];
        let ids: Vec<usize> = pts.iter().map(|p| Self::cell_of(p, &lo, inv_h, &dims)).collect();
        for &c in &ids {
            starts[c + 1] += 1;
        }
        let mut max_cell = 0;
        for c in 0..nc {
            max_cell = max_cell.max(starts[c + 1] as usize);
            starts[c + 1] += starts[c];
        }
        let mut fill: Vec<u32> = starts[..nc].to_vec();
        let mut out = vec![[0.0; 3]; pts.len()];
        for (p, &c) in pts.iter().zip(&ids) {
            out[fill[c] as usize] = *p;
            fill[c] += 1;
        }
        for c in 0..nc {
            let (a, b) = (starts[c] as usize, starts[c + 1] as usize);
            if b - a > 1 {
                out[a..b].sort_unstable_by(|p, q| {
                    p[0].total_cmp(&q[0]).then(p[1].total_cmp(&q[1])).then(p[2].total_cmp(&q[2]))
                });
            }
        }
        (CellGrid { lo, h, inv_h, dims, starts, max_cell }, out)
    }

    /// The cell of a point (clamped into the grid).
    fn cell(&self, p: &[f64; 3]) -> usize {
        Self::cell_of(p, &self.lo, self.inv_h, &self.dims)
    }

    fn cell_of(p: &[f64; 3], lo: &[f64; 3], inv_h: f64, dims: &[usize; 3]) -> usize {
        // Saturating cast: NaN and negatives go to 0, huge values to the last cell.
        let i = |a: usize| (((p[a] - lo[a]) * inv_h) as usize).min(dims[a] - 1);
        i(0) + dims[0] * (i(1) + dims[1] * i(2))
    }

    fn coords(&self, q: &[f64; 3]) -> [isize; 3] {
        [0, 1, 2].map(|a| (((q[a] - self.lo[a]) * self.inv_h) as usize).min(self.dims[a] - 1) as isize)
    }

    /// Visits the point ranges of the cells at Chebyshev distance exactly
    /// `r` from cell `c` (rows of cells are contiguous ranges).
    #[inline]
    fn shell(&self, c: [isize; 3], r: isize, mut visit: impl FnMut(std::ops::Range<usize>)) {
        let d = self.dims.map(|x| x as isize);
        let (z0, z1) = ((c[2] - r).max(0), (c[2] + r).min(d[2] - 1));
        let (y0, y1) = ((c[1] - r).max(0), (c[1] + r).min(d[1] - 1));
        let (x0, x1) = ((c[0] - r).max(0), (c[0] + r).min(d[0] - 1));
        let run = |row: usize, a: isize, b: isize| {
            self.starts[row + a as usize] as usize..self.starts[row + b as usize + 1] as usize
        };
        for z in z0..=z1 {
            let zf = (z - c[2]).abs() == r;
            for y in y0..=y1 {
                let row = (d[0] * (y + d[1] * z)) as usize;
                if zf || (y - c[1]).abs() == r {
                    visit(run(row, x0, x1));
                } else {
                    if c[0] - r >= 0 {
                        visit(run(row, c[0] - r, c[0] - r));
                    }
                    if r > 0 && c[0] + r < d[0] {
                        visit(run(row, c[0] + r, c[0] + r));
                    }
                }
            }
        }
    }

    /// Squared lower bound on the distance from `q` to any point outside the
    /// cube of shells 0..=r around cell `c`; `None` when that cube covers
    /// the whole grid.
    #[inline]
    fn outside2(&self, q: &[f64; 3], c: [isize; 3], r: isize) -> Option<f64> {
        let mut b = f64::INFINITY;
        for a in 0..3 {
            if c[a] - r > 0 {
                b = b.min(q[a] - (self.lo[a] + (c[a] - r) as f64 * self.h));
            }
            if c[a] + r + 1 < self.dims[a] as isize {
                b = b.min(self.lo[a] + (c[a] + r + 1) as f64 * self.h - q[a]);
            }
        }
        if b.is_infinite() { None } else { Some(b.max(0.0).powi(2)) }
    }

    /// The nearest of `pts` (this grid's points, in its order) to `q`: its
    /// index and squared distance (of equally near points, the first found).
    fn nearest(&self, pts: &[[f64; 3]], q: &[f64; 3]) -> (usize, f64) {
        let c = self.coords(q);
        let mut best = (0, f64::INFINITY);
        let mut r = 0;
        loop {
            self.shell(c, r, |range| {
                for (i, p) in pts[range.clone()].iter().enumerate() {
                    let d = (p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2) + (p[2] - q[2]).powi(2);
                    if d < best.1 {
                        best = (range.start + i, d);
                    }
                }
            });
            match self.outside2(q, c, r) {
                Some(b) if best.1 > b => r += 1,
                _ => return best,
            }
        }
    }

    /// The `k` nearest of `pts` to `q` into `out`, unordered, as (squared
    /// distance, index); fewer when `pts` has fewer than `k` points.
    fn knn(&self, pts: &[[f64; 3]], q: &[f64; 3], k: usize, out: &mut Vec<(f64, u32)>) {
        out.clear();
        let c = self.coords(q);
        let mut r = 0;
        loop {
            self.shell(c, r, |range| {
                for (i, p) in pts[range.clone()].iter().enumerate() {
                    let d = (p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2) + (p[2] - q[2]).powi(2);
                    out.push((d, (range.start + i) as u32));
                }
            });
            if out.len() > k {
                // Deterministic for the same points; which of equally far
                // points are kept depends only on the (input-independent) order.
                out.select_nth_unstable_by(k - 1, |a, b| a.0.total_cmp(&b.0));
                out.truncate(k);
            }
            let worst = if out.len() == k { out.iter().map(|e| e.0).fold(0.0, f64::max) } else { f64::INFINITY };
            match self.outside2(q, c, r) {
                Some(b) if worst > b => r += 1,
                _ => return,
            }
        }
    }
}

impl Reference {
    /// Indexes a reference cloud.
    pub fn new(points: &[Point3<f64>]) -> Result<Reference, MetricError> {
        if points.is_empty() {
            return Err(MetricError::Empty { which: CloudRole::Reference, detail: String::new() });
        }
        if points.len() > u32::MAX as usize {
            return Err(MetricError::TooMany { points: points.len() });
        }
        if let Some(index) = points.iter().position(|p| !p.coords.iter().all(|c| c.is_finite())) {
            return Err(MetricError::NonFinite { which: CloudRole::Reference, index });
        }
        let raw: Vec<[f64; 3]> = points.iter().map(|p| [p.x, p.y, p.z]).collect();
        let (grid, pts) = CellGrid::new(&raw);
        let tree = (grid.max_cell > MAX_CELL).then(|| ImmutableKdTree::new_from_slice(&pts));
        Ok(Reference { pts, grid, tree })
    }

    fn point(&self, i: usize) -> Vector3<f64> {
        let p = self.pts[i];
        Vector3::new(p[0], p[1], p[2])
    }

    /// The nearest reference point: its index and squared distance.
    fn nearest(&self, q: &[f64; 3]) -> (usize, f64) {
        match &self.tree {
            Some(t) => {
                let nn = t.nearest_one::<SquaredEuclidean>(q);
                (nn.item as usize, nn.distance)
            }
            None => self.grid.nearest(&self.pts, q),
        }
    }

    /// The `k` nearest reference points of reference point `i` (itself
    /// included), unordered.
    fn knn(&self, i: usize, k: usize, out: &mut Vec<(f64, u32)>) {
        let q = self.pts[i];
        match (&self.tree, NonZero::new(k)) {
            (Some(t), Some(kk)) => {
                out.clear();
                // Unsorted (a bounded heap): the fit does not depend on the order.
                let nb = t.nearest_n_within::<SquaredEuclidean>(&q, f64::INFINITY, kk, false);
                out.extend(nb.iter().map(|m| (m.distance, m.item as u32)));
            }
            (None, _) => self.grid.knn(&self.pts, &q, k, out),
            (_, None) => out.clear(),
        }
    }

    /// Distance (metres) from one point to the reference surface.
    pub fn distance(&self, p: &Point3<f64>, opt: &C2cOptions) -> f64 {
        self.distance_with(&[p.x, p.y, p.z], opt, None, &mut Vec::new())
    }

    /// [`Reference::distance`], with the local models of the reference
    /// points cached in `cache` (one slot per reference point, all for the
    /// same `opt.k`): queries whose nearest reference point is the same share
    /// its fit. `buf` is scratch space for the neighbours.
    fn distance_with(
        &self,
        q: &[f64; 3],
        opt: &C2cOptions,
        cache: Option<&[OnceLock<LocalModel>]>,
        buf: &mut Vec<(f64, u32)>,
    ) -> f64 {
        let (ni, d2) = self.nearest(q);
        let d_nn = d2.sqrt();
        if !opt.local_model || d_nn == 0.0 {
            return d_nn;
        }
        let k = opt.k.min(self.pts.len());
        let mut fit = || {
            self.knn(ni, k, buf);
            LocalModel::fit(buf.iter().map(|&(_, j)| self.point(j as usize)), buf.len())
        };
        let p = Vector3::new(q[0], q[1], q[2]);
        let d = match cache.and_then(|c| c.get(ni)) {
            Some(slot) => slot.get_or_init(fit).distance(&p, opt.closest_point),
            None => fit().distance(&p, opt.closest_point),
        };
        d.map_or(d_nn, |d| d.min(d_nn))
    }
}

/// The local frame of a neighbourhood: centroid, in-plane axes, normal and
/// patch scale (coordinates are divided by it for conditioning).
#[derive(Debug, Clone, Copy)]
struct Frame {
    c: Vector3<f64>,
    u: Vector3<f64>,
    v: Vector3<f64>,
    n: Vector3<f64>,
    s: f64,
}

impl Frame {
    fn local(&self, q: &Vector3<f64>) -> (f64, f64, f64) {
        let d = q - self.c;
        (d.dot(&self.u) / self.s, d.dot(&self.v) / self.s, d.dot(&self.n) / self.s)
    }
}

/// The local surface model of one reference point's neighbourhood.
#[derive(Debug, Clone, Copy)]
enum LocalModel {
    /// Degenerate neighbourhood (collinear, coincident, fewer than 3 points).
    Degenerate,
    /// The plane through the neighbours.
    Plane(Frame),
    /// The height function z = a + bx + cy + dx^2 + exy + fy^2 in the frame.
    Quadric(Frame, [f64; 6]),
}

/// Eigenvalues (ascending) and the unit eigenvector of the smallest one of a
/// symmetric positive semi-definite 3x3 matrix, in closed form (trigonometric
/// eigenvalues, eigenvector from the cross products of the rows of A - l0 I).
/// Falls back to nalgebra's iterative solver where the smallest eigenvalue is
/// (nearly) repeated and the cross products lose precision.
fn smallest_eigen(a: &Matrix3<f64>) -> ([f64; 3], Vector3<f64>) {
    let p1 = a[(0, 1)].powi(2) + a[(0, 2)].powi(2) + a[(1, 2)].powi(2);
    let q = a.trace() / 3.0;
    let p2 = (a[(0, 0)] - q).powi(2) + (a[(1, 1)] - q).powi(2) + (a[(2, 2)] - q).powi(2) + 2.0 * p1;
    let p = (p2 / 6.0).sqrt();
    let l = if p1 == 0.0 || p == 0.0 {
        let mut d = [a[(0, 0)], a[(1, 1)], a[(2, 2)]];
        d.sort_by(f64::total_cmp);
        d
    } else {
        let b = (a - Matrix3::identity() * q) / p;
        let r = (b.determinant() / 2.0).clamp(-1.0, 1.0);
        let phi = r.acos() / 3.0;
        let l2 = q + 2.0 * p * phi.cos();
        let l0 = q + 2.0 * p * (phi + 2.0 * std::f64::consts::FRAC_PI_3).cos();
        [l0, 3.0 * q - l2 - l0, l2]
    };
    let m = a - Matrix3::identity() * l[0];
    let (r0, r1, r2) = (m.row(0).transpose(), m.row(1).transpose(), m.row(2).transpose());
    let cands = [r0.cross(&r1), r0.cross(&r2), r1.cross(&r2)];
    let mut best = cands[0];
    for c in &cands[1..] {
        if c.norm_squared() > best.norm_squared() {
            best = *c;
        }
    }
    let scale = l[2] * l[2];
    if scale > 0.0 && best.norm() >= 1e-6 * scale {
        return (l, best.normalize());
    }
    let eig = SymmetricEigen::new(*a);
    let mut idx = [0usize, 1, 2];
    idx.sort_by(|&i, &j| eig.eigenvalues[i].total_cmp(&eig.eigenvalues[j]));
    (idx.map(|i| eig.eigenvalues[i]), eig.eigenvectors.column(idx[0]).into_owned())
}

impl LocalModel {
    /// Fits the model to the `len` neighbours `nb` (iterated several times).
    fn fit<I: Iterator<Item = Vector3<f64>> + Clone>(nb: I, len: usize) -> LocalModel {
        if len < 3 {
            return LocalModel::Degenerate;
        }
        let c = nb.clone().sum::<Vector3<f64>>() / len as f64;
        let mut cov = Matrix3::zeros();
        for q in nb.clone() {
            let d = q - c;
            cov += d * d.transpose();
        }
        let ([l0, l1, l2], n) = smallest_eigen(&cov);
        if l2 <= 0.0 || l1 <= 1e-9 * l2 {
            return LocalModel::Degenerate; // collinear or coincident
        }
        // Any orthonormal in-plane axes do: the quadric's span is invariant
        // under rotations about the normal.
        let (ax, ay, az) = (n.x.abs(), n.y.abs(), n.z.abs());
        let e = if ax <= ay && ax <= az {
            Vector3::x()
        } else if ay <= az {
            Vector3::y()
        } else {
            Vector3::z()
        };
        let u = n.cross(&e).normalize();
        let v = n.cross(&u);
        let s = (l2 / len as f64).sqrt().max(1e-12);
        let frame = Frame { c, u, v, n, s };
        if len < 6 || l0 < 0.0 {
            return LocalModel::Plane(frame);
        }
        // Normal equations, upper triangle only.
        let mut ata = Matrix6::zeros();
        let mut atb = Vector6::zeros();
        for q in nb {
            let (x, y, z) = frame.local(&q);
            let row = [1.0, x, y, x * x, x * y, y * y];
            for i in 0..6 {
                for j in i..6 {
                    ata[(i, j)] += row[i] * row[j];
                }
                atb[i] += row[i] * z;
            }
        }
        for i in 0..6 {
            for j in 0..i {
                ata[(i, j)] = ata[(j, i)];
            }
        }
        let Some(ch) = ata.cholesky() else {
            return LocalModel::Plane(frame);
        };
        let coef: Vector6<f64> = ch.solve(&atb);
        if !coef.iter().all(|c| c.is_finite()) {
            return LocalModel::Plane(frame);
        }
        LocalModel::Quadric(frame, [coef[0], coef[1], coef[2], coef[3], coef[4], coef[5]])
    }

    /// Distance from `p` to the model, or `None` when it is degenerate.
    fn distance(&self, p: &Vector3<f64>, closest: bool) -> Option<f64> {
        let (frame, coef) = match self {
            LocalModel::Degenerate => return None,
            LocalModel::Plane(f) => return Some(f.local(p).2.abs() * f.s),
            LocalModel::Quadric(f, c) => (f, c),
        };
        let s = frame.s;
        let (px, py, pz) = frame.local(p);
        let f =
            |x: f64, y: f64| coef[0] + coef[1] * x + coef[2] * y + coef[3] * x * x + coef[4] * x * y + coef[5] * y * y;
        if !closest {
            return Some((pz - f(px, py)).abs() * s);
        }
        // Closest point on the height field: minimise
        // F(x, y) = 0.5 ((x-px)^2 + (y-py)^2 + (f(x,y)-pz)^2) by Newton, with a
        // Gauss-Newton step where the Hessian is not positive definite; stop
        // when a step is below 1e-7 of the patch scale (nanometres here;
        // measured 4 % faster than 1e-10, same mean to 1e-5 mm).
        let (mut x, mut y) = (px, py);
        let d2 = |x: f64, y: f64| (x - px).powi(2) + (y - py).powi(2) + (f(x, y) - pz).powi(2);
        let mut best = d2(x, y);
        for _ in 0..12 {
            let fx = coef[1] + 2.0 * coef[3] * x + coef[4] * y;
            let fy = coef[2] + coef[4] * x + 2.0 * coef[5] * y;
            let r = f(x, y) - pz;
            let g = [(x - px) + r * fx, (y - py) + r * fy];
            let mut h = [1.0 + fx * fx + r * 2.0 * coef[3], fx * fy + r * coef[4], 1.0 + fy * fy + r * 2.0 * coef[5]];
            let mut det = h[0] * h[2] - h[1] * h[1];
            if h[0] <= 0.0 || det <= 1e-12 {
                h = [1.0 + fx * fx, fx * fy, 1.0 + fy * fy];
                det = h[0] * h[2] - h[1] * h[1];
            }
            let dx = -(h[2] * g[0] - h[1] * g[1]) / det;
            let dy = -(-h[1] * g[0] + h[0] * g[1]) / det;
            // Backtrack if the step does not decrease the distance.
            let mut t = 1.0;
            let mut accepted = false;
            for _ in 0..8 {
                let (nx, ny) = (x + t * dx, y + t * dy);
                let nd = d2(nx, ny);
                if nd <= best {
                    x = nx;
                    y = ny;
                    best = nd;
                    accepted = true;
                    break;
                }
                t *= 0.5;
            }
            if !accepted || (dx * dx + dy * dy) * t * t < 1e-14 {
                break;
            }
        }
        Some(best.sqrt() * s)
    }
}

/// Per-point distances (metres) from `compared` to the `reference` surface.
pub fn c2c_distances(
    compared: &[Point3<f64>],
    reference: &Reference,
    opt: &C2cOptions,
) -> Result<Vec<f64>, MetricError> {
    if !(3..=200).contains(&opt.k) {
        return Err(MetricError::BadK { k: opt.k });
    }
    if compared.is_empty() {
        return Err(MetricError::Empty { which: CloudRole::Compared, detail: String::new() });
    }
    if let Some(index) = compared.iter().position(|p| !p.coords.iter().all(|c| c.is_finite())) {
        return Err(MetricError::NonFinite { which: CloudRole::Compared, index });
    }
    let cache: Vec<OnceLock<LocalModel>> = if opt.local_model {
        (0..reference.pts.len()).into_par_iter().with_min_len(4096).map(|_| OnceLock::new()).collect()
    } else {
        Vec::new()
    };
    // Queries in the reference grid's cell order (a counting sort, with the
    // coordinates gathered), so that successive queries touch the same cells
    // and cached models; results go back to the input order.
    let grid = &reference.grid;
    let qc: Vec<usize> = compared.iter().map(|p| grid.cell(&[p.x, p.y, p.z])).collect();
    let mut starts = vec![0usize; grid.starts.len()];
    for &c in &qc {
        starts[c + 1] += 1;
    }
    for c in 1..starts.len() {
        starts[c] += starts[c - 1];
    }
    let mut queries = vec![([0.0; 3], 0usize); compared.len()];
    for (i, (p, &c)) in compared.iter().zip(&qc).enumerate() {
        queries[starts[c]] = ([p.x, p.y, p.z], i);
        starts[c] += 1;
    }
    let sorted: Vec<f64> = queries
        .par_iter()
        .with_min_len(256)
        .map_init(Vec::new, |buf, (q, _)| reference.distance_with(q, opt, Some(&cache), buf))
        .collect();
    let mut out = vec![0.0; compared.len()];
    for (&(_, i), d) in queries.iter().zip(sorted) {
        out[i] = d;
    }
    Ok(out)
}

/// Summary statistics (millimetres) of distances in metres. Percentiles
/// interpolate linearly between ranks (found by selection, not a sort).
pub fn stats(dist_m: &[f64]) -> C2cStats {
    let n = dist_m.len();
    let mut mm: Vec<f64> = dist_m.iter().map(|d| d * 1000.0).collect();
    let mut pct = |q: f64| {
        if n == 0 {
            return 0.0;
        }
        let r = q * (n - 1) as f64;
        let i = (r.floor() as usize).min(n - 1);
        let f = r - i as f64;
        let (_, lo, rest) = mm.select_nth_unstable_by(i, f64::total_cmp);
        let lo = *lo;
        let hi = rest.iter().copied().fold(f64::INFINITY, f64::min);
        if f > 0.0 && hi.is_finite() { lo * (1.0 - f) + hi * f } else { lo }
    };
    let (p50, p95, p99) = (pct(0.5), pct(0.95), pct(0.99));
    let sum: f64 = mm.iter().sum();
    let sq: f64 = mm.iter().map(|d| d * d).sum();
    C2cStats {
        points: n,
        mean_mm: if n > 0 { sum / n as f64 } else { 0.0 },
        rms_mm: if n > 0 { (sq / n as f64).sqrt() } else { 0.0 },
        max_mm: mm.iter().copied().fold(0.0, f64::max),
        p50_mm: p50,
        p95_mm: p95,
        p99_mm: p99,
    }
}

/// C2C statistics of `compared` against `reference` (both in metres).
pub fn c2c_hf(compared: &[Point3<f64>], reference: &[Point3<f64>], opt: &C2cOptions) -> Result<C2cStats, MetricError> {
    let r = Reference::new(reference)?;
    Ok(stats(&c2c_distances(compared, &r, opt)?))
}

/// C2C statistics over a region: the compared points are cropped to the
/// region; the reference stays whole (the distance is to the true surface).
pub fn c2c_region(
    compared: &[Point3<f64>],
    reference: &Reference,
    filter: &RegionFilter,
    opt: &C2cOptions,
) -> Result<C2cStats, MetricError> {
    let cropped: Vec<Point3<f64>> = compared.iter().filter(|p| filter.contains(p)).copied().collect();
    if cropped.is_empty() {
        return Err(MetricError::Empty {
            which: CloudRole::Compared,
            detail: format!(" in region {}", filter.region.name()),
        });
    }
    Ok(stats(&c2c_distances(&cropped, reference, opt)?))
}

/// Samples `n` points uniformly over a mesh's surface (area-weighted
/// triangles, uniform barycentric), deterministic for a seed.
pub fn sample_surface(mesh: &Mesh, n: usize, seed: u64) -> Vec<Point3<f64>> {
    use rand::{Rng, SeedableRng};
    let mut cum = Vec::with_capacity(mesh.triangles.len());
    let mut total = 0.0;
    for t in &mesh.triangles {
        let [a, b, c] = t.map(|i| mesh.vertices[i as usize]);
        total += (b - a).cross(&(c - a)).norm() * 0.5;
        cum.push(total);
    }
    if total <= 0.0 || n == 0 {
        return Vec::new();
    }
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    (0..n)
        .map(|_| {
            let r: f64 = rng.random::<f64>() * total;
            let i = cum.partition_point(|&c| c < r).min(cum.len() - 1);
            let [a, b, c] = mesh.triangles[i].map(|k| mesh.vertices[k as usize]);
            let (mut u, mut v): (f64, f64) = (rng.random(), rng.random());
            if u + v > 1.0 {
                u = 1.0 - u;
                v = 1.0 - v;
            }
            a + (b - a) * u + (c - a) * v
        })
        .collect()
}

/// Points spread evenly over a sphere (Fibonacci lattice).
pub fn fibonacci_sphere(n: usize, radius: f64, twist: f64) -> Vec<Point3<f64>> {
    let ga = std::f64::consts::PI * (3.0 - 5.0f64.sqrt());
    (0..n)
        .map(|i| {
            let z = 1.0 - 2.0 * (i as f64 + 0.5) / n as f64;
            let r = (1.0 - z * z).sqrt();
            let th = ga * i as f64 + twist;
            Point3::new(radius * r * th.cos(), radius * r * th.sin(), radius * z)
        })
        .collect()
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use rand::seq::SliceRandom;
    use rand::{Rng, SeedableRng};

    fn random_sphere(n: usize, r: f64, seed: u64) -> Vec<Point3<f64>> {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        (0..n)
            .map(|_| {
                let z: f64 = rng.random_range(-1.0..1.0);
                let th: f64 = rng.random_range(0.0..std::f64::consts::TAU);
                let s = (1.0 - z * z).sqrt();
                Point3::new(r * s * th.cos(), r * s * th.sin(), r * z)
            })
            .collect()
    }

    #[test]
    fn concentric_spheres_give_the_radius_difference() {
        // 20k points here (100k in the benchmark); the bias of the vertical
        // distance and of plain NN grows as points get sparser, so this is
        // the harder case.
        let comp = random_sphere(20_000, 1.01, 1);
        let refp = random_sphere(20_000, 1.00, 2);
        let s = c2c_hf(&comp, &refp, &C2cOptions::default()).unwrap();
        assert!((s.mean_mm - 10.0).abs() < 0.2, "HF closest point: {s:?}");
        let nn = c2c_hf(&comp, &refp, &C2cOptions { local_model: false, ..C2cOptions::default() }).unwrap();
        assert!(nn.mean_mm > 11.0, "plain NN overestimates: {nn:?}");
    }

    #[test]
    fn plane_offset_and_resampling() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        let plane = |n: usize, z: f64, rng: &mut rand_chacha::ChaCha8Rng| -> Vec<Point3<f64>> {
            (0..n).map(|_| Point3::new(rng.random_range(0.0..1.0), rng.random_range(0.0..1.0), z)).collect()
        };
        let refp = plane(20_000, 0.0, &mut rng);
        let comp: Vec<Point3<f64>> = plane(5_000, 0.004, &mut rng)
            .into_iter()
            .filter(|p| p.x > 0.05 && p.x < 0.95 && p.y > 0.05 && p.y < 0.95)
            .collect();
        let s = c2c_hf(&comp, &refp, &C2cOptions::default()).unwrap();
        assert!((s.mean_mm - 4.0).abs() < 0.01 && s.max_mm < 4.01, "{s:?}");
        // A curved surface against a finer resampling of itself.
        let fine = fibonacci_sphere(40_000, 0.5, 0.3);
        let coarse = fibonacci_sphere(5_000, 0.5, 1.1);
        let s = c2c_hf(&coarse, &fine, &C2cOptions::default()).unwrap();
        assert!(s.mean_mm < 0.01, "{s:?}");
    }

    #[test]
    fn independent_of_point_order() {
        let comp = random_sphere(3_000, 1.02, 4);
        let refp = random_sphere(6_000, 1.0, 5);
        let a = c2c_hf(&comp, &refp, &C2cOptions::default()).unwrap();
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(6);
        let (mut c2, mut r2) = (comp.clone(), refp.clone());
        c2.shuffle(&mut rng);
        r2.shuffle(&mut rng);
        let b = c2c_hf(&c2, &r2, &C2cOptions::default()).unwrap();
        assert!((a.mean_mm - b.mean_mm).abs() < 1e-9 && (a.p95_mm - b.p95_mm).abs() < 1e-9);
    }

    #[test]
    fn bad_input_is_an_error() {
        let p = vec![Point3::new(0.0, 0.0, 0.0)];
        assert!(matches!(c2c_hf(&[], &p, &C2cOptions::default()), Err(MetricError::Empty { .. })));
        assert!(matches!(c2c_hf(&p, &[], &C2cOptions::default()), Err(MetricError::Empty { .. })));
        let bad = vec![Point3::new(f64::NAN, 0.0, 0.0)];
        assert!(matches!(c2c_hf(&bad, &p, &C2cOptions::default()), Err(MetricError::NonFinite { .. })));
        assert!(matches!(
            c2c_hf(&p, &p, &C2cOptions { k: 1, ..C2cOptions::default() }),
            Err(MetricError::BadK { k: 1 })
        ));
    }

    /// Checks the grid's nearest and k-NN against a kiddo kd-tree over the
    /// same points: same squared distances (the points may differ on ties).
    fn grid_agrees_with_kiddo(refp: &[Point3<f64>], queries: &[Point3<f64>], k: usize) {
        let r = Reference::new(refp).unwrap();
        assert!(r.tree.is_none(), "the grid is used for this cloud");
        let tree: ImmutableKdTree<f64, u64, 3, BUCKET> = ImmutableKdTree::new_from_slice(&r.pts);
        let mut buf = Vec::new();
        for q in queries {
            let q = [q.x, q.y, q.z];
            let (i, d) = r.grid.nearest(&r.pts, &q);
            let t = tree.nearest_one::<SquaredEuclidean>(&q);
            assert_eq!(d, t.distance, "nearest of {q:?}");
            let p = r.pts[i];
            assert_eq!((p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2) + (p[2] - q[2]).powi(2), d);
            r.grid.knn(&r.pts, &p, k, &mut buf);
            let mut a: Vec<f64> = buf.iter().map(|e| e.0).collect();
            let nb = tree.nearest_n_within::<SquaredEuclidean>(&p, f64::INFINITY, NonZero::new(k).unwrap(), false);
            let mut b: Vec<f64> = nb.iter().map(|m| m.distance).collect();
            a.sort_by(f64::total_cmp);
            b.sort_by(f64::total_cmp);
            assert_eq!(a, b, "{k}-NN of {p:?}");
        }
    }

    #[test]
    fn grid_search_agrees_with_kiddo() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(11);
        // A sphere, queried near it, inside it and far outside the grid.
        let refp = random_sphere(20_000, 1.0, 12);
        let mut q = random_sphere(2_000, 1.01, 13);
        q.extend((0..300).map(|_| {
            let s = rng.random_range(0.0..3.0);
            Point3::new(rng.random_range(-s..s), rng.random_range(-s..s), rng.random_range(-s..s))
        }));
        grid_agrees_with_kiddo(&refp, &q, 12);
        grid_agrees_with_kiddo(&refp, &q[..200], 40);
        // A thin plane (one cell thick), a line, and a cloud smaller than k.
        let plane: Vec<Point3<f64>> =
            (0..5_000).map(|_| Point3::new(rng.random_range(0.0..2.0), rng.random_range(0.0..1.0), 0.0)).collect();
        grid_agrees_with_kiddo(&plane, &q[..500], 12);
        let line: Vec<Point3<f64>> = (0..3_000).map(|i| Point3::new(i as f64 * 1e-3, 0.0, 0.0)).collect();
        grid_agrees_with_kiddo(&line, &q[..300], 12);
        grid_agrees_with_kiddo(&refp[..5], &q[..100], 12);
        // A body-like cloud (two legs and a torso, dense and elongated),
        // queried with reconstruction-like jitter.
        let body: Vec<Point3<f64>> = (0..24_000)
            .map(|i| {
                let (part, a) = (i % 3, rng.random_range(0.0..std::f64::consts::TAU));
                let (cx, cy, r, z0, z1) = match part {
                    0 => (0.0, 0.1, 0.06, 0.0, 0.9),
                    1 => (0.05, -0.1, 0.06, 0.0, 0.9),
                    _ => (0.0, 0.0, 0.16, 0.9, 1.5),
                };
                Point3::new(cx + r * a.cos(), cy + r * a.sin(), rng.random_range(z0..z1))
            })
            .collect();
        let jit: Vec<Point3<f64>> = body
            .iter()
            .step_by(40)
            .map(|p| p + Vector3::new(rng.random_range(-0.02..0.02), rng.random_range(-0.02..0.02), 0.0))
            .collect();
        grid_agrees_with_kiddo(&body, &jit, 12);
    }

    #[test]
    fn clustered_cloud_uses_the_tree_and_gives_the_same_result() {
        // 2000 points in a 1 mm ball plus a sparse sphere: a cell would hold
        // far more than the grid's limit.
        let mut refp = random_sphere(3_000, 1.0, 14);
        refp.extend(random_sphere(2_000, 0.001, 15));
        let r = Reference::new(&refp).unwrap();
        assert!(r.tree.is_some());
        let q = random_sphere(500, 1.01, 16);
        let opt = C2cOptions::default();
        let via_tree = stats(&c2c_distances(&q, &r, &opt).unwrap());
        let grid_only = Reference { tree: None, ..Reference::new(&refp).unwrap() };
        let via_grid = stats(&c2c_distances(&q, &grid_only, &opt).unwrap());
        assert!((via_tree.mean_mm - via_grid.mean_mm).abs() < 1e-9, "{via_tree:?} {via_grid:?}");
    }

    proptest::proptest! {
        #[test]
        fn local_distance_never_exceeds_nn(x in -0.05f64..0.05, y in -0.05f64..0.05, z in -0.05f64..0.05) {
            let refp = fibonacci_sphere(2_000, 0.3, 0.0);
            let r = Reference::new(&refp).unwrap();
            let p = Point3::new(0.3 + x, y, z);
            let d = r.distance(&p, &C2cOptions::default());
            let nn = r.distance(&p, &C2cOptions { local_model: false, ..C2cOptions::default() });
            proptest::prop_assert!(d <= nn + 1e-15 && d >= 0.0);
        }
    }
}
