//! Rigid registration by Iterative Closest Point (ICP): point-to-point
//! (Besl-McKay, closed-form Kabsch step) and point-to-plane (Chen-Medioni,
//! linearised 6x6 least-squares step), on a kd-tree (kiddo) of the target,
//! with correspondences searched on both cores (rayon).
//!
//! Definitions follow Open3D's `registration_icp`, so results can be compared
//! number for number:
//! - a correspondence pairs each (transformed) source point with its nearest
//!   target point, and is an *inlier* when it is closer than the maximum
//!   correspondence distance;
//! - `fitness` = inliers / source points; `inlier_rmse` = RMS distance of the
//!   inliers (metres);
//! - the loop stops when both the fitness and the inlier RMSE change by less
//!   than `relative_fitness` and `relative_rmse` (1e-6 by default) from one
//!   iteration to the next, or after `max_iterations` (30 by default).
//!
//! Robustness: points farther than the maximum correspondence distance (outliers,
//! the part of the source the target does not cover) take no part in a step.
//! [`icp_multiscale`] runs ICP over a decreasing list of distances, coarse to
//! fine, which captures large initial misalignments and then rejects outliers
//! tightly.
//!
//! Point-to-plane needs target normals; [`estimate_normals`] computes them by
//! local PCA over the k nearest neighbours (the same PCA frame the C2C metric
//! fits its height function in). Their orientation does not matter to ICP.
//!
//! ```
//! use gaitrig_mesh::icp::{icp, IcpMethod, IcpOptions};
//! use nalgebra::{Isometry3, Point3, Translation3, UnitQuaternion, Vector3};
//! let target: Vec<Point3<f64>> = gaitrig_mesh::metric::fibonacci_sphere(2000, 0.1, 0.0)
//!     .into_iter().map(|p| Point3::new(p.x * 2.0, p.y, p.z * 0.5)).collect();
//! let truth = Isometry3::from_parts(Translation3::new(0.01, -0.005, 0.0),
//!     UnitQuaternion::from_euler_angles(0.05, 0.0, 0.1));
//! let source: Vec<Point3<f64>> = target.iter().map(|p| truth.inverse() * p).collect();
//! let r = icp(&source, &target, None, &Isometry3::identity(),
//!     &IcpOptions { method: IcpMethod::PointToPlane, max_correspondence_distance: 0.05, max_iterations: 100,
//!                   ..IcpOptions::default() }).unwrap();
//! assert!(r.fitness > 0.99 && r.inlier_rmse < 1e-4);
//! assert!((r.isometry().translation.vector - truth.translation.vector).norm() < 1e-4);
//! ```

use kiddo::{ImmutableKdTree, SquaredEuclidean};
use nalgebra::{
    Isometry3, Matrix3, Matrix4, Matrix6, Point3, Rotation3, SymmetricEigen, Translation3, UnitQuaternion, Vector3,
    Vector6,
};
use rayon::prelude::*;
use serde::Serialize;
use std::num::NonZero;

/// Which cloud of a registration.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum CloudRole {
    /// The cloud that is moved.
    Source,
    /// The cloud it is registered to.
    Target,
}

impl std::fmt::Display for CloudRole {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            CloudRole::Source => "source",
            CloudRole::Target => "target",
        })
    }
}

/// Errors of registration.
#[derive(Debug, thiserror::Error)]
pub enum IcpError {
    /// A cloud has no points.
    #[error("the {which} cloud has no points")]
    Empty {
        /// Which cloud.
        which: CloudRole,
    },
    /// A coordinate is NaN or infinite.
    #[error("the {which} cloud has a non-finite coordinate at point {index}")]
    NonFinite {
        /// Which cloud.
        which: CloudRole,
        /// Point index.
        index: usize,
    },
    /// The maximum correspondence distance is not a positive number.
    #[error("maximum correspondence distance {value} m is not positive")]
    BadDistance {
        /// Given value.
        value: f64,
    },
    /// Target normals do not match the target.
    #[error("{normals} target normals for {points} target points")]
    NormalCount {
        /// Normals given.
        normals: usize,
        /// Target points.
        points: usize,
    },
    /// Too few source points lie within the distance of the target.
    #[error("only {found} correspondences within {distance} m (need at least 3): the clouds do not overlap")]
    NoOverlap {
        /// Inliers found.
        found: usize,
        /// The distance.
        distance: f64,
    },
}

/// The error metric of an ICP step.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum IcpMethod {
    /// Sum of squared point distances (Kabsch step).
    PointToPoint,
    /// Sum of squared distances to the target points' tangent planes.
    PointToPlane,
}

/// Options of [`icp`] (Open3D's defaults).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct IcpOptions {
    /// Error metric.
    pub method: IcpMethod,
    /// Pairs farther apart than this (metres) are not correspondences.
    pub max_correspondence_distance: f64,
    /// Iteration cap.
    pub max_iterations: usize,
    /// Convergence: change of fitness below this ...
    pub relative_fitness: f64,
    /// ... and change of inlier RMSE (metres) below this.
    pub relative_rmse: f64,
    /// Neighbours of the PCA normals (point-to-plane without given normals).
    pub normal_k: usize,
}

impl Default for IcpOptions {
    fn default() -> Self {
        IcpOptions {
            method: IcpMethod::PointToPlane,
            max_correspondence_distance: 0.02,
            max_iterations: 30,
            relative_fitness: 1e-6,
            relative_rmse: 1e-6,
            normal_k: 20,
        }
    }
}

/// The outcome of a registration.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct IcpResult {
    /// Source-to-target rigid transform, homogeneous 4x4 (row-major when serialised).
    #[serde(serialize_with = "ser_matrix")]
    pub transform: Matrix4<f64>,
    /// Inliers / source points, after the last step.
    pub fitness: f64,
    /// RMS distance of the inliers, metres.
    pub inlier_rmse: f64,
    /// Number of inlier correspondences.
    pub correspondences: usize,
    /// Iterations run.
    pub iterations: usize,
    /// Whether the relative criteria were met (false: the cap was reached).
    pub converged: bool,
}

fn ser_matrix<S: serde::Serializer>(m: &Matrix4<f64>, s: S) -> Result<S::Ok, S::Error> {
    use serde::ser::SerializeSeq;
    let mut seq = s.serialize_seq(Some(4))?;
    for r in 0..4 {
        seq.serialize_element(&[m[(r, 0)], m[(r, 1)], m[(r, 2)], m[(r, 3)]])?;
    }
    seq.end()
}

impl IcpResult {
    /// The transform as an isometry.
    pub fn isometry(&self) -> Isometry3<f64> {
        to_isometry(&self.transform)
    }
}

fn to_isometry(m: &Matrix4<f64>) -> Isometry3<f64> {
    let r: Matrix3<f64> = m.fixed_view::<3, 3>(0, 0).into_owned();
    let rot = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(r));
    Isometry3::from_parts(Translation3::new(m[(0, 3)], m[(1, 3)], m[(2, 3)]), rot)
}

fn check(points: &[Point3<f64>], which: CloudRole) -> Result<(), IcpError> {
    if points.is_empty() {
        return Err(IcpError::Empty { which });
    }
    if let Some(index) = points.iter().position(|p| !p.coords.iter().all(|c| c.is_finite())) {
        return Err(IcpError::NonFinite { which, index });
    }
    Ok(())
}

/// A kd-tree over a point cloud.
#[derive(Debug)]
pub struct Cloud {
    pts: Vec<[f64; 3]>,
    tree: ImmutableKdTree<f64, 3>,
}

impl Cloud {
    /// Indexes points (which must be finite).
    pub fn new(points: &[Point3<f64>]) -> Cloud {
        let pts: Vec<[f64; 3]> = points.iter().map(|p| [p.x, p.y, p.z]).collect();
        let tree = ImmutableKdTree::new_from_slice(&pts);
        Cloud { pts, tree }
    }
    /// Number of points.
    pub fn len(&self) -> usize {
        self.pts.len()
    }
    /// Whether there are no points.
    pub fn is_empty(&self) -> bool {
        self.pts.is_empty()
    }
    /// The point `i`.
    pub fn point(&self, i: usize) -> Point3<f64> {
        let p = self.pts[i];
        Point3::new(p[0], p[1], p[2])
    }
    /// Nearest point: (index, distance in metres).
    pub fn nearest(&self, p: &Point3<f64>) -> (usize, f64) {
        let nn = self.tree.nearest_one::<SquaredEuclidean>(&[p.x, p.y, p.z]);
        (nn.item as usize, nn.distance.sqrt())
    }
    /// The `k` nearest points' indices (fewer if the cloud is smaller).
    pub fn knn(&self, p: &Point3<f64>, k: usize) -> Vec<usize> {
        let Some(kk) = NonZero::new(k.min(self.pts.len())) else {
            return Vec::new();
        };
        self.tree.nearest_n::<SquaredEuclidean>(&[p.x, p.y, p.z], kk).iter().map(|n| n.item as usize).collect()
    }
    /// Number of points within `radius` of `p`.
    pub fn count_within(&self, p: &Point3<f64>, radius: f64) -> usize {
        self.tree.within_unsorted::<SquaredEuclidean>(&[p.x, p.y, p.z], radius * radius).len()
    }
}

/// Unit normals by local PCA: for each point, the eigenvector of the smallest
/// eigenvalue of its `k` nearest neighbours' covariance (unoriented). A point
/// with a degenerate neighbourhood gets the zero vector.
pub fn estimate_normals(points: &[Point3<f64>], k: usize) -> Vec<Vector3<f64>> {
    let cloud = Cloud::new(points);
    points
        .par_iter()
        .with_min_len(256)
        .map(|p| {
            let nb = cloud.knn(p, k.max(3));
            pca_normal(nb.iter().map(|&i| cloud.point(i).coords)).unwrap_or_else(Vector3::zeros)
        })
        .collect()
}

/// The PCA normal of a neighbourhood, or `None` when degenerate.
pub(crate) fn pca_normal(nb: impl Iterator<Item = Vector3<f64>> + Clone) -> Option<Vector3<f64>> {
    let n = nb.clone().count();
    if n < 3 {
        return None;
    }
    let c = nb.clone().sum::<Vector3<f64>>() / n as f64;
    let mut cov = Matrix3::zeros();
    for q in nb {
        let d = q - c;
        cov += d * d.transpose();
    }
    let eig = SymmetricEigen::new(cov);
    let mut idx = [0usize, 1, 2];
    idx.sort_by(|&a, &b| eig.eigenvalues[a].total_cmp(&eig.eigenvalues[b]));
    if eig.eigenvalues[idx[1]] <= 1e-12 * eig.eigenvalues[idx[2]].max(1e-300) {
        return None;
    }
    let v = eig.eigenvectors.column(idx[0]).into_owned();
    let l = v.norm();
    (l > 0.0 && l.is_finite()).then(|| v / l)
}

/// Correspondences of the transformed source: (source index, target index,
/// distance) of the inliers.
fn correspond(src: &[Point3<f64>], target: &Cloud, max_d: f64) -> Vec<(usize, usize, f64)> {
    src.par_iter()
        .enumerate()
        .with_min_len(512)
        .filter_map(|(i, p)| {
            let (j, d) = target.nearest(p);
            (d <= max_d).then_some((i, j, d))
        })
        .collect()
}

fn score(corr: &[(usize, usize, f64)], n_src: usize) -> (f64, f64) {
    if corr.is_empty() {
        return (0.0, 0.0);
    }
    let sq: f64 = corr.iter().map(|c| c.2 * c.2).sum();
    (corr.len() as f64 / n_src as f64, (sq / corr.len() as f64).sqrt())
}

/// Kabsch step: the rigid transform best mapping the inlier source points
/// onto their target points.
fn step_point_to_point(src: &[Point3<f64>], target: &Cloud, corr: &[(usize, usize, f64)]) -> Option<Isometry3<f64>> {
    let n = corr.len() as f64;
    let (mut cs, mut ct) = (Vector3::zeros(), Vector3::zeros());
    for &(i, j, _) in corr {
        cs += src[i].coords;
        ct += target.point(j).coords;
    }
    cs /= n;
    ct /= n;
    let mut h = Matrix3::zeros();
    for &(i, j, _) in corr {
        h += (src[i].coords - cs) * (target.point(j).coords - ct).transpose();
    }
    let svd = h.svd(true, true);
    let (u, vt) = (svd.u?, svd.v_t?);
    let mut d = Matrix3::identity();
    if (vt.transpose() * u.transpose()).determinant() < 0.0 {
        d[(2, 2)] = -1.0;
    }
    let r = vt.transpose() * d * u.transpose();
    let rot = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(r));
    let t = ct - rot * cs;
    Some(Isometry3::from_parts(Translation3::from(t), rot))
}

/// Linearised point-to-plane step: minimise sum ((R p + t - q) . n)^2 for a
/// small rotation.
fn step_point_to_plane(
    src: &[Point3<f64>],
    target: &Cloud,
    normals: &[Vector3<f64>],
    corr: &[(usize, usize, f64)],
) -> Option<Isometry3<f64>> {
    let (ata, atb) = corr
        .par_iter()
        .with_min_len(1024)
        .fold(
            || (Matrix6::<f64>::zeros(), Vector6::<f64>::zeros()),
            |(mut a, mut b), &(i, j, _)| {
                let nrm = normals[j];
                if nrm.norm_squared() > 0.5 {
                    let p = src[i].coords;
                    let r = (p - target.point(j).coords).dot(&nrm);
                    let c = p.cross(&nrm);
                    let row = Vector6::new(c.x, c.y, c.z, nrm.x, nrm.y, nrm.z);
                    a += row * row.transpose();
                    b -= row * r;
                }
                (a, b)
            },
        )
        .reduce(|| (Matrix6::zeros(), Vector6::zeros()), |x, y| (x.0 + y.0, x.1 + y.1));
    let mut x = ata.cholesky()?.solve(&atb);
    if !x.iter().all(|v| v.is_finite()) {
        return None;
    }
    // The linearisation holds for small angles: limit a step to 0.1 rad.
    let w = Vector3::new(x[0], x[1], x[2]).norm();
    if w > 0.1 {
        x *= 0.1 / w;
    }
    let rot = UnitQuaternion::from_scaled_axis(Vector3::new(x[0], x[1], x[2]));
    Some(Isometry3::from_parts(Translation3::new(x[3], x[4], x[5]), rot))
}

/// Target normals, borrowed from the caller or estimated.
type Normals<'a> = std::borrow::Cow<'a, [Vector3<f64>]>;

/// The target indexed, with the normals the method needs: none for
/// point-to-point, else the given ones (one per point) or estimated ones.
fn indexed_target<'a>(
    target: &[Point3<f64>],
    target_normals: Option<&'a [Vector3<f64>]>,
    opt: &IcpOptions,
) -> Result<(Cloud, Normals<'a>), IcpError> {
    use std::borrow::Cow;
    check(target, CloudRole::Target)?;
    if let Some(n) = target_normals
        && n.len() != target.len()
    {
        return Err(IcpError::NormalCount { normals: n.len(), points: target.len() });
    }
    let normals = match (opt.method, target_normals) {
        (IcpMethod::PointToPoint, _) => Cow::Borrowed(&[][..]),
        (IcpMethod::PointToPlane, Some(n)) => Cow::Borrowed(n),
        (IcpMethod::PointToPlane, None) => Cow::Owned(estimate_normals(target, opt.normal_k)),
    };
    Ok((Cloud::new(target), normals))
}

/// Registers `source` to `target` from the initial transform `init`. For
/// point-to-plane, `target_normals` (one per target point) are used when
/// given, else estimated by [`estimate_normals`].
pub fn icp(
    source: &[Point3<f64>],
    target: &[Point3<f64>],
    target_normals: Option<&[Vector3<f64>]>,
    init: &Isometry3<f64>,
    opt: &IcpOptions,
) -> Result<IcpResult, IcpError> {
    check(source, CloudRole::Source)?;
    let (cloud, normals) = indexed_target(target, target_normals, opt)?;
    let normals: &[Vector3<f64>] = &normals;
    icp_indexed(source, &cloud, normals, init, opt)
}

/// [`icp`] on an indexed target with its normals (empty for point-to-point).
pub fn icp_indexed(
    source: &[Point3<f64>],
    target: &Cloud,
    normals: &[Vector3<f64>],
    init: &Isometry3<f64>,
    opt: &IcpOptions,
) -> Result<IcpResult, IcpError> {
    check(source, CloudRole::Source)?;
    if target.is_empty() {
        return Err(IcpError::Empty { which: CloudRole::Target });
    }
    let max_d = opt.max_correspondence_distance;
    if !(max_d > 0.0 && max_d.is_finite()) {
        return Err(IcpError::BadDistance { value: max_d });
    }
    if opt.method == IcpMethod::PointToPlane && normals.len() != target.len() {
        return Err(IcpError::NormalCount { normals: normals.len(), points: target.len() });
    }
    let mut total = *init;
    let mut src: Vec<Point3<f64>> = source.iter().map(|p| total * p).collect();
    let mut corr = correspond(&src, target, max_d);
    let (mut fitness, mut rmse) = score(&corr, src.len());
    let mut iterations = 0;
    let mut converged = false;
    for _ in 0..opt.max_iterations {
        if corr.len() < 3 {
            break;
        }
        let step = match opt.method {
            IcpMethod::PointToPoint => step_point_to_point(&src, target, &corr),
            IcpMethod::PointToPlane => step_point_to_plane(&src, target, normals, &corr),
        };
        let Some(step) = step else {
            break;
        };
        iterations += 1;
        total = step * total;
        src.par_iter_mut().zip(source.par_iter()).for_each(|(s, p)| *s = total * p);
        corr = correspond(&src, target, max_d);
        let (f, r) = score(&corr, src.len());
        let done = (f - fitness).abs() < opt.relative_fitness && (r - rmse).abs() < opt.relative_rmse;
        fitness = f;
        rmse = r;
        if done {
            converged = true;
            break;
        }
    }
    if corr.len() < 3 {
        return Err(IcpError::NoOverlap { found: corr.len(), distance: max_d });
    }
    Ok(IcpResult {
        transform: total.to_homogeneous(),
        fitness,
        inlier_rmse: rmse,
        correspondences: corr.len(),
        iterations,
        converged,
    })
}

/// ICP over decreasing maximum correspondence distances (`distances`, metres,
/// coarse to fine), each stage starting from the previous one's transform.
/// The result is the last stage's, with the iterations of all stages.
/// With point-to-plane, the stages before the last two are point-to-point:
/// at coarse distances many correspondences are outliers, and the closed-form
/// Kabsch step stays stable where the linearised plane step does not.
pub fn icp_multiscale(
    source: &[Point3<f64>],
    target: &[Point3<f64>],
    target_normals: Option<&[Vector3<f64>]>,
    init: &Isometry3<f64>,
    distances: &[f64],
    opt: &IcpOptions,
) -> Result<IcpResult, IcpError> {
    check(source, CloudRole::Source)?;
    let (cloud, normals) = indexed_target(target, target_normals, opt)?;
    let normals: &[Vector3<f64>] = &normals;
    let mut cur = *init;
    let mut last: Option<IcpResult> = None;
    let mut iters = 0;
    let ds: Vec<f64> = if distances.is_empty() { vec![opt.max_correspondence_distance] } else { distances.to_vec() };
    let n_stages = ds.len();
    for (i, d) in ds.into_iter().enumerate() {
        let method = if i + 2 < n_stages { IcpMethod::PointToPoint } else { opt.method };
        let r =
            icp_indexed(source, &cloud, normals, &cur, &IcpOptions { max_correspondence_distance: d, method, ..*opt })?;
        iters += r.iterations;
        cur = r.isometry();
        last = Some(r);
    }
    let mut r = last.ok_or(IcpError::Empty { which: CloudRole::Source })?;
    r.iterations = iters;
    Ok(r)
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    /// A solid, asymmetric cloud (random points in an L-shaped block), on
    /// which point-to-point ICP converges fast.
    fn block(n: usize) -> Vec<Point3<f64>> {
        use rand::{Rng, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(11);
        (0..n)
            .map(|i| {
                let (x, y, z): (f64, f64, f64) = (rng.random(), rng.random(), rng.random());
                if i % 3 == 0 {
                    Point3::new(x * 0.04, y * 0.05, 0.03 + z * 0.06)
                } else {
                    Point3::new(x * 0.12, y * 0.05, z * 0.03)
                }
            })
            .collect()
    }

    #[test]
    fn both_methods_recover_a_small_motion() {
        let truth = Isometry3::from_parts(
            Translation3::new(0.01, 0.004, -0.003),
            UnitQuaternion::from_euler_angles(0.05, -0.03, 0.08),
        );
        for method in [IcpMethod::PointToPoint, IcpMethod::PointToPlane] {
            // A solid block for point-to-point, a smooth surface for point-to-plane.
            let target = match method {
                IcpMethod::PointToPoint => block(3000),
                IcpMethod::PointToPlane => crate::metric::fibonacci_sphere(3000, 1.0, 0.2)
                    .into_iter()
                    .map(|p| Point3::new(p.x * 0.12, p.y * 0.05, p.z * 0.04))
                    .collect(),
            };
            let source: Vec<_> = target.iter().map(|p| truth.inverse() * p).collect();
            let r = icp(
                &source,
                &target,
                None,
                &Isometry3::identity(),
                &IcpOptions { method, max_correspondence_distance: 0.05, max_iterations: 100, ..IcpOptions::default() },
            )
            .unwrap();
            let err = r.isometry().inverse() * truth;
            assert!(err.translation.vector.norm() < 1e-5, "{method:?}: {r:?}");
            assert!(err.rotation.angle() < 1e-4, "{method:?}: {r:?}");
            assert!(r.fitness > 0.999 && r.converged, "{method:?}: {r:?}");
        }
    }

    #[test]
    fn fitness_and_rmse_follow_open3d_definitions() {
        // Target: a plane grid; source: the same grid 1 mm above, plus points
        // far away. Identity transform, no iterations.
        let target: Vec<_> =
            (0..20).flat_map(|i| (0..20).map(move |j| Point3::new(i as f64 * 0.01, j as f64 * 0.01, 0.0))).collect();
        let mut source: Vec<_> = target.iter().map(|p| p + Vector3::new(0.0, 0.0, 0.001)).collect();
        source.extend((0..100).map(|i| Point3::new(5.0 + i as f64, 0.0, 0.0)));
        let r = icp(
            &source,
            &target,
            None,
            &Isometry3::identity(),
            &IcpOptions { method: IcpMethod::PointToPoint, max_iterations: 0, ..IcpOptions::default() },
        )
        .unwrap();
        assert!((r.fitness - 400.0 / 500.0).abs() < 1e-12);
        assert!((r.inlier_rmse - 0.001).abs() < 1e-12);
        assert_eq!(r.correspondences, 400);
    }

    #[test]
    fn pca_normals_of_a_plane() {
        let pts: Vec<_> =
            (0..10).flat_map(|i| (0..10).map(move |j| Point3::new(i as f64 * 0.01, j as f64 * 0.01, 0.3))).collect();
        for n in estimate_normals(&pts, 8) {
            assert!((n.z.abs() - 1.0).abs() < 1e-9);
        }
    }

    #[test]
    fn bad_input_is_an_error() {
        let p = vec![Point3::new(0.0, 0.0, 0.0); 4];
        let o = IcpOptions::default();
        assert!(matches!(
            icp(&[], &p, None, &Isometry3::identity(), &o),
            Err(IcpError::Empty { which: CloudRole::Source })
        ));
        assert!(matches!(
            icp(&p, &[], None, &Isometry3::identity(), &o),
            Err(IcpError::Empty { which: CloudRole::Target })
        ));
        let bad = vec![Point3::new(f64::NAN, 0.0, 0.0)];
        assert!(matches!(icp(&bad, &p, None, &Isometry3::identity(), &o), Err(IcpError::NonFinite { .. })));
        let o2 = IcpOptions { max_correspondence_distance: -1.0, ..o };
        assert!(matches!(icp(&p, &p, None, &Isometry3::identity(), &o2), Err(IcpError::BadDistance { .. })));
        let far = vec![Point3::new(10.0, 0.0, 0.0); 4];
        assert!(matches!(icp(&far, &p, None, &Isometry3::identity(), &o), Err(IcpError::NoOverlap { .. })));
    }
}
