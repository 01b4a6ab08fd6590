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
//! cores with rayon; the reference is indexed once in a kd-tree (kiddo). The
//! result does not depend on the order of either cloud.
//!
//! ```
//! use gaitrig::mesh::metric::{c2c_hf, C2cOptions};
//! use nalgebra::Point3;
//! // A plane z = 0 against the plane z = 0.01 (1 cm offset).
//! let grid = |z: f64| -> Vec<Point3<f64>> {
//!     (0..40).flat_map(|i| (0..40).map(move |j| Point3::new(i as f64 * 0.01, j as f64 * 0.01, z))).collect()
//! };
//! let s = c2c_hf(&grid(0.01), &grid(0.0), &C2cOptions::default()).unwrap();
//! assert!((s.mean_mm - 10.0).abs() < 1e-6);
//! ```

use crate::body::Keypoint;
use crate::mesh::Mesh;
use kiddo::{ImmutableKdTree, SquaredEuclidean};
use nalgebra::{Matrix3, Matrix6, Point3, SymmetricEigen, Vector3, Vector6};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use std::num::NonZero;

/// Errors of the metric.
#[derive(Debug, thiserror::Error)]
pub enum MetricError {
    /// One of the clouds is empty (after region cropping).
    #[error("the {which} cloud has no points{detail}")]
    Empty {
        /// `"compared"` or `"reference"`.
        which: &'static str,
        /// Extra context, e.g. the region.
        detail: String,
    },
    /// The neighbour count is out of range.
    #[error("k = {k} neighbours is outside 3..=200")]
    BadK {
        /// Given k.
        k: usize,
    },
    /// A coordinate is NaN or infinite.
    #[error("the {which} cloud has a non-finite coordinate at point {index}")]
    NonFinite {
        /// `"compared"` or `"reference"`.
        which: &'static str,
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
    pub fn from_keypoints(region: Region, kp: &[Point3<f64>; 11]) -> RegionFilter {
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

/// The reference surface, indexed for repeated queries.
#[derive(Debug)]
pub struct Reference {
    pts: Vec<[f64; 3]>,
    tree: ImmutableKdTree<f64, 3>,
}

impl Reference {
    /// Indexes a reference cloud.
    pub fn new(points: &[Point3<f64>]) -> Result<Reference, MetricError> {
        if points.is_empty() {
            return Err(MetricError::Empty { which: "reference", detail: String::new() });
        }
        if let Some(index) = points.iter().position(|p| !p.coords.iter().all(|c| c.is_finite())) {
            return Err(MetricError::NonFinite { which: "reference", index });
        }
        let pts: Vec<[f64; 3]> = points.iter().map(|p| [p.x, p.y, p.z]).collect();
        let tree = ImmutableKdTree::new_from_slice(&pts);
        Ok(Reference { pts, tree })
    }

    fn point(&self, i: u64) -> Vector3<f64> {
        let p = self.pts[i as usize];
        Vector3::new(p[0], p[1], p[2])
    }

    /// Distance (metres) from one point to the reference surface.
    pub fn distance(&self, p: &Point3<f64>, opt: &C2cOptions) -> f64 {
        let q = [p.x, p.y, p.z];
        let nn = self.tree.nearest_one::<SquaredEuclidean>(&q);
        let d_nn = nn.distance.sqrt();
        if !opt.local_model || d_nn == 0.0 {
            return d_nn;
        }
        let k = opt.k.min(self.pts.len());
        let Some(kk) = NonZero::new(k) else {
            return d_nn;
        };
        let n = self.point(nn.item);
        let neigh = self.tree.nearest_n::<SquaredEuclidean>(&[n.x, n.y, n.z], kk);
        let nb: Vec<Vector3<f64>> = neigh.iter().map(|m| self.point(m.item)).collect();
        local_distance(&p.coords, &nb, opt.closest_point).map_or(d_nn, |d| d.min(d_nn))
    }
}

/// Distance from `p` to the local surface model of the neighbours `nb`, or
/// `None` when the neighbourhood is degenerate.
fn local_distance(p: &Vector3<f64>, nb: &[Vector3<f64>], closest: bool) -> Option<f64> {
    if nb.len() < 3 {
        return None;
    }
    let c = nb.iter().sum::<Vector3<f64>>() / nb.len() as f64;
    let mut cov = Matrix3::zeros();
    for q in nb {
        let d = q - c;
        cov += d * d.transpose();
    }
    let eig = SymmetricEigen::new(cov);
    let mut idx = [0usize, 1, 2];
    idx.sort_by(|&a, &b| eig.eigenvalues[a].total_cmp(&eig.eigenvalues[b]));
    let (l0, l1, l2) = (eig.eigenvalues[idx[0]], eig.eigenvalues[idx[1]], eig.eigenvalues[idx[2]]);
    if l2 <= 0.0 || l1 <= 1e-9 * l2 {
        return None; // collinear or coincident
    }
    let nrm = eig.eigenvectors.column(idx[0]).into_owned();
    let u = eig.eigenvectors.column(idx[2]).into_owned();
    let v = nrm.cross(&u);
    // Patch scale for conditioning.
    let s = (l2 / nb.len() as f64).sqrt().max(1e-12);
    let to_local = |q: &Vector3<f64>| {
        let d = q - c;
        (d.dot(&u) / s, d.dot(&v) / s, d.dot(&nrm) / s)
    };
    let (px, py, pz) = to_local(p);
    let plane = |pz: f64| pz.abs() * s;
    if nb.len() < 6 || l0 < 0.0 {
        return Some(plane(pz));
    }
    let mut ata = Matrix6::zeros();
    let mut atb = Vector6::zeros();
    for q in nb {
        let (x, y, z) = to_local(q);
        let row = Vector6::new(1.0, x, y, x * x, x * y, y * y);
        ata += row * row.transpose();
        atb += row * z;
    }
    let Some(ch) = ata.cholesky() else {
        return Some(plane(pz));
    };
    let coef = ch.solve(&atb);
    if !coef.iter().all(|c| c.is_finite()) {
        return Some(plane(pz));
    }
    let f = |x: f64, y: f64| coef[0] + coef[1] * x + coef[2] * y + coef[3] * x * x + coef[4] * x * y + coef[5] * y * y;
    if !closest {
        return Some((pz - f(px, py)).abs() * s);
    }
    // Closest point on the height field: minimise
    // F(x, y) = 0.5 ((x-px)^2 + (y-py)^2 + (f(x,y)-pz)^2) by Newton, with a
    // Gauss-Newton step where the Hessian is not positive definite.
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
        if !accepted || (dx * dx + dy * dy) * t * t < 1e-20 {
            break;
        }
    }
    Some(best.sqrt() * s)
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
        return Err(MetricError::Empty { which: "compared", detail: String::new() });
    }
    if let Some(index) = compared.iter().position(|p| !p.coords.iter().all(|c| c.is_finite())) {
        return Err(MetricError::NonFinite { which: "compared", index });
    }
    Ok(compared.par_iter().with_min_len(256).map(|p| reference.distance(p, opt)).collect())
}

/// Summary statistics (millimetres) of distances in metres.
pub fn stats(dist_m: &[f64]) -> C2cStats {
    let n = dist_m.len();
    let mut mm: Vec<f64> = dist_m.iter().map(|d| d * 1000.0).collect();
    mm.sort_by(f64::total_cmp);
    let pct = |q: f64| {
        if n == 0 {
            return 0.0;
        }
        let r = q * (n - 1) as f64;
        let i = r.floor() as usize;
        let f = r - i as f64;
        mm[i] * (1.0 - f) + mm[(i + 1).min(n - 1)] * f
    };
    let sum: f64 = mm.iter().sum();
    let sq: f64 = mm.iter().map(|d| d * d).sum();
    C2cStats {
        points: n,
        mean_mm: if n > 0 { sum / n as f64 } else { 0.0 },
        rms_mm: if n > 0 { (sq / n as f64).sqrt() } else { 0.0 },
        max_mm: mm.last().copied().unwrap_or(0.0),
        p50_mm: pct(0.5),
        p95_mm: pct(0.95),
        p99_mm: pct(0.99),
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
        return Err(MetricError::Empty { which: "compared", detail: format!(" in region {}", filter.region.name()) });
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

    #[test]
    fn regions_from_keypoints() {
        let a = crate::sim::actor::Actor::new(crate::sim::actor::ActorParams::default()).unwrap();
        let kp = a.keypoints_at(0.2);
        let m = a.mesh_at(0.2);
        let sub = RegionFilter::from_keypoints(Region::Subischial, &kp);
        let foot = RegionFilter::from_keypoints(Region::Foot, &kp);
        use crate::sim::actor::BodyPart;
        let (mut nf, mut inf) = (0, 0);
        for (p, part) in m.mesh.vertices.iter().zip(&m.parts) {
            match part {
                BodyPart::Foot(_) => {
                    nf += 1;
                    inf += usize::from(foot.contains(p) && sub.contains(p));
                }
                BodyPart::Head | BodyPart::Torso => assert!(!sub.contains(p) && !foot.contains(p)),
                BodyPart::Thigh(_) if p.z > kp[Keypoint::LHip.index()].z => {
                    assert!(!sub.contains(p))
                }
                _ => {}
            }
        }
        assert!(inf as f64 > 0.97 * nf as f64, "{inf} of {nf} foot vertices in the foot region");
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
