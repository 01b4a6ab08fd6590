//! Triangulating one keypoint (or one left/right pair of keypoints) of one
//! frameset from the cameras' 2D observations.
//!
//! Observations are undistorted first ([`Cam::observe`]: the camera's own
//! lens model, as OpenCV's `undistortPoints`), so the geometry is that of
//! ideal pinholes. The point is the confidence-weighted linear
//! triangulation (DLT: each camera adds the two rows `w (x P3 - P1)`,
//! `w (y P3 - P2)` of its projection matrix `P = [R | t]` in normalised
//! coordinates, weighted by the detector's confidence `w`; the point is the
//! right singular vector of the smallest singular value).
//!
//! Cameras that disagree are voted out, MSAC style: every pair of cameras
//! proposes a point (midpoint of the two rays), each proposal costs
//! `sum_c min((e_c / thr_c)^2, 1)` over all cameras (`e_c` the reprojection
//! error in pixels, `thr_c` the threshold), the cheapest wins, and its
//! inliers (error under the threshold) are re-triangulated, twice. With
//! fewer than `min_cameras` inliers the keypoint is missing; nothing is
//! invented. Unlike Pose2Sim's "drop the worst cameras until the error is
//! small", this is indifferent to how many cameras are wrong as long as the
//! agreeing ones are the largest consistent group.
//!
//! Left/right pairs ([`fit_pair`]) are fitted together: each proposal takes
//! two cameras and both ways of pairing their left and right labels, and
//! every camera is scored with its labels as given or swapped, whichever
//! fits. The winner's labelling holds for the side the majority of the
//! agreeing cameras label as given (detectors swap legs in some views, but
//! not in most at once); a tie is flagged as ambiguous for the caller to
//! settle by continuity in time.
//!
//! ```
//! use gaitrig_core::camera::{CameraModel, CameraPose, Distortion, Intrinsics};
//! use gaitrig_markerless::triangulate::{fit_point, Cam};
//! use nalgebra::Point3;
//! let k = Intrinsics::from_hfov(1920, 1080, 78.0);
//! let cams: Vec<Option<Cam>> = [0.0, 100.0, 220.0]
//!     .iter()
//!     .map(|&a| {
//!         let m = CameraModel { intrinsics: k, distortion: Distortion::default(), pose: CameraPose::on_rig(a, 1.0, 2.5, 0.9) };
//!         Some(Cam::new(&m, 20.0))
//!     })
//!     .collect();
//! let x = Point3::new(0.1, -0.05, 0.5);
//! let mut obs: Vec<_> = cams.iter().map(|c| c.as_ref().and_then(|c| c.observe_point(&x, 1.0))).collect();
//! obs[2].as_mut().unwrap().x += 0.2; // camera 2 is far off
//! let fit = fit_point(&cams, &obs, 2);
//! assert!((fit.point.unwrap() - x).norm() < 1e-9);
//! assert_eq!(fit.inlier, vec![true, true, false]);
//! ```

use nalgebra::{Matrix3, Matrix4, Point3, SymmetricEigen, Vector3, Vector4};

use gaitrig_core::camera::CameraModel;

/// One camera, as the triangulation uses it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Cam {
    r: Matrix3<f64>,
    t: Vector3<f64>,
    r_inv: Matrix3<f64>,
    center: Point3<f64>,
    model: CameraModel,
    /// Reprojection threshold of this camera, px.
    pub threshold_px: f64,
}

/// One observation in undistorted normalised image coordinates, with its weight.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Obs {
    /// x / z.
    pub x: f64,
    /// y / z.
    pub y: f64,
    /// Weight (the detector's confidence), > 0.
    pub w: f64,
}

/// Nearer than this to a camera's image plane (m) is behind it.
const MIN_DEPTH_M: f64 = 0.05;

impl Cam {
    /// A camera from its model; `threshold_px_1920` is the reprojection
    /// threshold for a 1920-pixel-wide image, scaled to this camera's width.
    pub fn new(model: &CameraModel, threshold_px_1920: f64) -> Cam {
        let r = *model.pose.rotation.matrix();
        Cam {
            r,
            t: model.pose.translation,
            r_inv: r.transpose(),
            center: model.pose.center(),
            model: *model,
            threshold_px: threshold_px_1920 * model.intrinsics.width as f64 / 1920.0,
        }
    }

    /// The camera model.
    pub fn model(&self) -> &CameraModel {
        &self.model
    }

    /// Undistorts a detected pixel (distorted image, OpenCV convention).
    pub fn observe(&self, u: f64, v: f64, w: f64) -> Obs {
        let (x, y) = self.model.pixel_to_normalized(u, v);
        Obs { x, y, w }
    }

    /// The exact observation of a world point (for tests and synthetic
    /// input); `None` behind the camera.
    pub fn observe_point(&self, p: &Point3<f64>, w: f64) -> Option<Obs> {
        let c = self.r * p.coords + self.t;
        (c.z > MIN_DEPTH_M).then(|| Obs { x: c.x / c.z, y: c.y / c.z, w })
    }

    /// Reprojection error of world point `p` against `o`, in (undistorted)
    /// pixels; infinite behind the camera.
    #[inline]
    pub fn error_px(&self, p: &Point3<f64>, o: &Obs) -> f64 {
        let c = self.r * p.coords + self.t;
        if c.z <= MIN_DEPTH_M {
            return f64::INFINITY;
        }
        let k = &self.model.intrinsics;
        let dx = (c.x / c.z - o.x) * k.fx;
        let dy = (c.y / c.z - o.y) * k.fy;
        (dx * dx + dy * dy).sqrt()
    }

    /// The viewing ray of an observation: origin and unit direction (world).
    #[inline]
    fn ray(&self, o: &Obs) -> (Point3<f64>, Vector3<f64>) {
        (self.center, (self.r_inv * Vector3::new(o.x, o.y, 1.0)).normalize())
    }

    /// The point in front of the camera.
    #[inline]
    fn in_front(&self, p: &Point3<f64>) -> bool {
        (self.r * p.coords + self.t).z > MIN_DEPTH_M
    }
}

/// Rays closer than this to parallel (or antiparallel) propose no point:
/// cos 10 deg. Opposite cameras see a point along nearly the same line, and
/// any two points on that line would fit them.
const MAX_RAY_COS: f64 = 0.985;

/// The point halfway between two rays where they pass closest; `None` for
/// rays within 10 degrees of parallel or antiparallel.
pub fn midpoint(a: &Cam, oa: &Obs, b: &Cam, ob: &Obs) -> Option<Point3<f64>> {
    let (pa, da) = a.ray(oa);
    let (pb, db) = b.ray(ob);
    let w0 = pa - pb;
    let bb = da.dot(&db);
    let d = da.dot(&w0);
    let e = db.dot(&w0);
    let den = 1.0 - bb * bb;
    if bb.abs() > MAX_RAY_COS {
        return None;
    }
    let s = (bb * e - d) / den;
    let t = (e - bb * d) / den;
    Some(Point3::from(((pa + da * s).coords + (pb + db * t).coords) * 0.5))
}

/// Confidence-weighted DLT over `(camera, observation)` pairs; `None` with
/// fewer than two or a degenerate system.
pub fn dlt(views: &[(&Cam, &Obs)]) -> Option<Point3<f64>> {
    if views.len() < 2 {
        return None;
    }
    let mut m = Matrix4::<f64>::zeros();
    for (c, o) in views {
        let p = |i: usize| Vector4::new(c.r[(i, 0)], c.r[(i, 1)], c.r[(i, 2)], c.t[i]);
        let (p1, p2, p3) = (p(0), p(1), p(2));
        for row in [(p3 * o.x - p1) * o.w, (p3 * o.y - p2) * o.w] {
            m += row * row.transpose();
        }
    }
    let eig = SymmetricEigen::new(m);
    let (i, _) = eig.eigenvalues.iter().enumerate().min_by(|a, b| a.1.total_cmp(b.1))?;
    let v = eig.eigenvectors.column(i);
    if v[3].abs() < 1e-12 {
        return None;
    }
    let p = Point3::new(v[0] / v[3], v[1] / v[3], v[2] / v[3]);
    p.coords.iter().all(|x| x.is_finite()).then_some(p)
}

/// The fit of one keypoint.
#[derive(Debug, Clone, PartialEq)]
pub struct Fit {
    /// The point, when at least `min_cameras` cameras agree.
    pub point: Option<Point3<f64>>,
    /// Per camera: its observation was used.
    pub inlier: Vec<bool>,
    /// Per camera: its reprojection error against the point, px (NaN
    /// without an observation or a point).
    pub error_px: Vec<f64>,
}

impl Fit {
    fn none(n: usize) -> Fit {
        Fit { point: None, inlier: vec![false; n], error_px: vec![f64::NAN; n] }
    }
}

#[inline]
fn msac(e: f64, thr: f64) -> f64 {
    let r = e / thr;
    (r * r).min(1.0)
}

/// Re-triangulates `x` from its inliers twice; the final fit.
fn refine(cams: &[Option<Cam>], obs: &[Option<Obs>], mut x: Point3<f64>, min_cameras: usize) -> Fit {
    let n = cams.len();
    let used = |x: &Point3<f64>| -> Vec<bool> {
        (0..n)
            .map(|c| match (&cams[c], &obs[c]) {
                (Some(k), Some(o)) => k.error_px(x, o) < k.threshold_px,
                _ => false,
            })
            .collect()
    };
    let mut inlier = used(&x);
    for _ in 0..2 {
        let views: Vec<(&Cam, &Obs)> =
            (0..n).filter(|&c| inlier[c]).filter_map(|c| Some((cams[c].as_ref()?, obs[c].as_ref()?))).collect();
        if views.len() < min_cameras.max(2) {
            return Fit::none(n);
        }
        let Some(y) = dlt(&views) else { return Fit::none(n) };
        x = y;
        let next = used(&x);
        if next == inlier {
            break;
        }
        inlier = next;
    }
    if inlier.iter().filter(|&&u| u).count() < min_cameras.max(2) {
        return Fit::none(n);
    }
    let error_px = (0..n)
        .map(|c| match (&cams[c], &obs[c]) {
            (Some(k), Some(o)) => k.error_px(&x, o),
            _ => f64::NAN,
        })
        .collect();
    Fit { point: Some(x), inlier, error_px }
}

/// Fits one keypoint seen (or not) by each camera; cameras without a model
/// (`None`) never take part.
pub fn fit_point(cams: &[Option<Cam>], obs: &[Option<Obs>], min_cameras: usize) -> Fit {
    let n = cams.len();
    let seen: Vec<usize> = (0..n).filter(|&c| cams[c].is_some() && obs.get(c).is_some_and(Option::is_some)).collect();
    if seen.len() < min_cameras.max(2) {
        return Fit::none(n);
    }
    let mut best: Option<(f64, Point3<f64>)> = None;
    for (i, &a) in seen.iter().enumerate() {
        for &b in &seen[i + 1..] {
            let (Some(ka), Some(kb), Some(oa), Some(ob)) = (&cams[a], &cams[b], &obs[a], &obs[b]) else { continue };
            let Some(x) = midpoint(ka, oa, kb, ob) else { continue };
            if !(ka.in_front(&x) && kb.in_front(&x)) {
                continue;
            }
            let cost: f64 = seen
                .iter()
                .filter_map(|&c| {
                    Some(msac(cams[c].as_ref()?.error_px(&x, obs[c].as_ref()?), cams[c].as_ref()?.threshold_px))
                })
                .sum();
            if best.is_none_or(|(b, _)| cost < b) {
                best = Some((cost, x));
            }
        }
    }
    match best {
        Some((_, x)) => refine(cams, obs, x, min_cameras),
        None => Fit::none(n),
    }
}

/// The fit of a left/right pair.
#[derive(Debug, Clone, PartialEq)]
pub struct PairFit {
    /// The left keypoint (the subject's left, after the vote).
    pub left: Fit,
    /// The right keypoint.
    pub right: Fit,
    /// Per camera: its labels were swapped (`None`: the camera took no part).
    pub swapped: Vec<Option<bool>>,
    /// As many agreeing cameras swapped as not: the side is a guess.
    pub ambiguous: bool,
}

impl PairFit {
    /// Exchanges the two sides (the caller's verdict on an ambiguous pair).
    pub fn exchange(&mut self) {
        std::mem::swap(&mut self.left, &mut self.right);
        for s in self.swapped.iter_mut().flatten() {
            *s = !*s;
        }
    }
}

/// Cost of camera `c` for points `xl`, `xr`: (cost as labelled, cost swapped).
fn pair_cost(k: &Cam, l: Option<&Obs>, r: Option<&Obs>, xl: &Point3<f64>, xr: &Point3<f64>) -> (f64, f64) {
    let t = k.threshold_px;
    match (l, r) {
        (Some(l), Some(r)) => (
            msac(k.error_px(xl, l), t) + msac(k.error_px(xr, r), t),
            msac(k.error_px(xl, r), t) + msac(k.error_px(xr, l), t),
        ),
        (Some(l), None) => (msac(k.error_px(xl, l), t), msac(k.error_px(xr, l), t)),
        (None, Some(r)) => (msac(k.error_px(xr, r), t), msac(k.error_px(xl, r), t)),
        (None, None) => (0.0, 0.0),
    }
}

/// Fits a left/right pair with per-camera swaps (see the module docs).
pub fn fit_pair(cams: &[Option<Cam>], left: &[Option<Obs>], right: &[Option<Obs>], min_cameras: usize) -> PairFit {
    let n = cams.len();
    let both: Vec<usize> = (0..n).filter(|&c| cams[c].is_some() && left[c].is_some() && right[c].is_some()).collect();
    let any: Vec<usize> = (0..n).filter(|&c| cams[c].is_some() && (left[c].is_some() || right[c].is_some())).collect();
    let mut best: Option<(f64, Point3<f64>, Point3<f64>)> = None;
    for (i, &a) in both.iter().enumerate() {
        for &b in &both[i + 1..] {
            let (Some(ka), Some(kb)) = (&cams[a], &cams[b]) else { continue };
            let (Some(al), Some(ar), Some(bl), Some(br)) = (&left[a], &right[a], &left[b], &right[b]) else {
                continue;
            };
            for flip in [false, true] {
                let (bl2, br2) = if flip { (br, bl) } else { (bl, br) };
                let (Some(xl), Some(xr)) = (midpoint(ka, al, kb, bl2), midpoint(ka, ar, kb, br2)) else { continue };
                if !(ka.in_front(&xl) && kb.in_front(&xl) && ka.in_front(&xr) && kb.in_front(&xr)) {
                    continue;
                }
                let cost: f64 = any
                    .iter()
                    .filter_map(|&c| {
                        let k = cams[c].as_ref()?;
                        let (s, w) = pair_cost(k, left[c].as_ref(), right[c].as_ref(), &xl, &xr);
                        Some(s.min(w))
                    })
                    .sum();
                if best.is_none_or(|(b, _, _)| cost < b) {
                    best = Some((cost, xl, xr));
                }
            }
        }
    }
    let Some((_, xl, xr)) = best else {
        // Fewer than two cameras see both sides: each side alone, labels as given.
        return PairFit {
            left: fit_point(cams, left, min_cameras),
            right: fit_point(cams, right, min_cameras),
            swapped: vec![None; n],
            ambiguous: false,
        };
    };
    // Each camera's labelling under the winning proposal, and its observations relabelled.
    let mut swapped = vec![None; n];
    let (mut l2, mut r2) = (vec![None; n], vec![None; n]);
    for &c in &any {
        let Some(k) = &cams[c] else { continue };
        let (s, w) = pair_cost(k, left[c].as_ref(), right[c].as_ref(), &xl, &xr);
        let sw = w < s;
        swapped[c] = Some(sw);
        if sw {
            (l2[c], r2[c]) = (right[c], left[c]);
        } else {
            (l2[c], r2[c]) = (left[c], right[c]);
        }
    }
    let mut lf = refine(cams, &l2, xl, min_cameras);
    let mut rf = refine(cams, &r2, xr, min_cameras);
    // Cameras that agree on at least one side vote on which side is which.
    let (mut as_given, mut exchanged) = (0.0, 0.0);
    for c in 0..n {
        if let Some(sw) = swapped[c] {
            if lf.inlier[c] || rf.inlier[c] {
                let w = l2[c].or(r2[c]).map_or(1.0, |o| o.w);
                if sw {
                    exchanged += w.max(1e-6);
                } else {
                    as_given += w.max(1e-6);
                }
            } else {
                swapped[c] = None;
            }
        }
    }
    // Votes are counted per camera; weights only break exact count ties.
    let count = |want: bool| (0..n).filter(|&c| swapped[c] == Some(want)).count();
    let (ng, ne) = (count(false), count(true));
    let mut fit = PairFit { left: Fit::none(n), right: Fit::none(n), swapped, ambiguous: ng == ne };
    std::mem::swap(&mut fit.left, &mut lf);
    std::mem::swap(&mut fit.right, &mut rf);
    if ne > ng || (ne == ng && exchanged > as_given) {
        fit.exchange();
    }
    fit
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use gaitrig_core::camera::{CameraPose, Distortion, Intrinsics};
    use proptest::prelude::*;

    fn rig(n: usize) -> Vec<Option<Cam>> {
        let k = Intrinsics::from_hfov(1920, 1080, 78.0);
        let d = Distortion { k1: -0.12, k2: 0.03, p1: 0.0005, p2: -0.0003, k3: 0.0 };
        (0..n)
            .map(|i| {
                let a = 360.0 * i as f64 / n as f64 + 15.0;
                let pose = CameraPose::on_rig(a, 0.3 + 0.15 * i as f64, 2.5, 0.9);
                Some(Cam::new(&CameraModel { intrinsics: k, distortion: d, pose }, 20.0))
            })
            .collect()
    }

    fn pixel(c: &Cam, p: &Point3<f64>) -> (f64, f64) {
        c.model().project(p).unwrap()
    }

    #[test]
    fn distorted_pixels_are_undistorted_before_triangulation() {
        let cams = rig(4);
        let x = Point3::new(0.2, 0.1, 1.2);
        let obs: Vec<Option<Obs>> = cams
            .iter()
            .map(|c| {
                let c = c.as_ref().unwrap();
                let (u, v) = pixel(c, &x);
                Some(c.observe(u, v, 0.9))
            })
            .collect();
        let fit = fit_point(&cams, &obs, 2);
        assert!((fit.point.unwrap() - x).norm() < 1e-7);
        assert!(fit.error_px.iter().all(|e| *e < 1e-4));
    }

    #[test]
    fn fewer_than_two_agreeing_cameras_is_missing() {
        let cams = rig(3);
        let x = Point3::new(0.0, 0.0, 1.0);
        let mut obs: Vec<Option<Obs>> = cams.iter().map(|c| c.as_ref().unwrap().observe_point(&x, 1.0)).collect();
        obs[0] = None;
        obs[1].as_mut().unwrap().y += 0.3;
        let fit = fit_point(&cams, &obs, 2);
        assert_eq!(fit.point, None);
        assert_eq!(fit.inlier, vec![false; 3]);
        // A camera without a model never counts.
        let mut cams2 = cams.clone();
        cams2[2] = None;
        let obs2: Vec<Option<Obs>> = cams.iter().map(|c| c.as_ref().unwrap().observe_point(&x, 1.0)).collect();
        assert!(fit_point(&cams2, &obs2, 2).point.is_some());
        assert_eq!(fit_point(&cams2, &obs2, 3).point, None);
    }

    #[test]
    fn swapped_cameras_are_relabelled_and_outvoted_on_the_side() {
        let cams = rig(7);
        let (xl, xr) = (Point3::new(0.1, 0.1, 0.1), Point3::new(-0.2, -0.1, 0.12));
        let see = |c: &Option<Cam>, p: &Point3<f64>| c.as_ref().unwrap().observe_point(p, 0.8);
        let mut l: Vec<Option<Obs>> = cams.iter().map(|c| see(c, &xl)).collect();
        let mut r: Vec<Option<Obs>> = cams.iter().map(|c| see(c, &xr)).collect();
        // Cameras 1 and 4 swap; camera 2 sees only the left point; camera
        // 5 only the left one too, labelled right.
        for c in [1, 4] {
            std::mem::swap(&mut l[c], &mut r[c]);
        }
        r[2] = None;
        r[5] = l[5].take();
        let fit = fit_pair(&cams, &l, &r, 2);
        assert!((fit.left.point.unwrap() - xl).norm() < 1e-9);
        assert!((fit.right.point.unwrap() - xr).norm() < 1e-9);
        let sw: Vec<Option<bool>> = fit.swapped.clone();
        assert_eq!(sw, vec![Some(false), Some(true), Some(false), Some(false), Some(true), Some(true), Some(false)]);
        assert!(!fit.ambiguous);
        // A majority of swapped cameras wins: the labels follow the majority.
        std::mem::swap(&mut l[0], &mut r[0]);
        let fit = fit_pair(&cams, &l, &r, 2);
        assert!((fit.left.point.unwrap() - xr).norm() < 1e-9, "the majority's left");
    }

    proptest! {
        /// With up to three of seven cameras anywhere else in the image, the
        /// point is the one the others agree on, to the noise.
        #[test]
        fn outliers_do_not_move_the_point(
            seed in 0u64..1000, bad in proptest::collection::btree_set(0usize..7, 0..=3),
            x in -0.3f64..0.3, y in -0.3f64..0.3, z in 0.05f64..1.6,
        ) {
            use rand::{Rng, SeedableRng};
            let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
            let cams = rig(7);
            let p = Point3::new(x, y, z);
            let obs: Vec<Option<Obs>> = cams
                .iter()
                .enumerate()
                .map(|(i, c)| {
                    let c = c.as_ref().unwrap();
                    let (mut u, mut v) = pixel(c, &p);
                    if bad.contains(&i) {
                        u += rng.random_range(80.0..400.0) * if rng.random_bool(0.5) { 1.0 } else { -1.0 };
                        v += rng.random_range(-300.0..300.0);
                    } else {
                        u += rng.random_range(-2.0..2.0);
                        v += rng.random_range(-2.0..2.0);
                    }
                    Some(c.observe(u, v, rng.random_range(0.3..1.0)))
                })
                .collect();
            let fit = fit_point(&cams, &obs, 2);
            let q = fit.point.unwrap();
            prop_assert!((q - p).norm() < 0.01, "{q} vs {p}");
            for i in 0..7 {
                prop_assert_eq!(fit.inlier[i], !bad.contains(&i));
            }
        }
    }
}
