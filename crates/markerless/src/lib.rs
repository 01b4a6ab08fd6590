//! Markerless 3D: from each camera's 2D keypoints of each frameset to the
//! subject's 3D keypoints in the calibration's world frame.
//!
//! [`reconstruct`] runs, over a trial's frames:
//! 1. **Subject** ([`subject`]): per frame, which detected person in each
//!    camera is the subject (the person seen by most cameras, nearest the
//!    rig's focus, followed in time); bystanders are never triangulated.
//! 2. **Triangulation** ([`triangulate`]) of every keypoint of the skeleton:
//!    undistort, confidence-weighted DLT, cameras that disagree voted out,
//!    left/right swaps per camera and pair of keypoints, at least
//!    [`Options::min_cameras`] agreeing cameras or the keypoint is missing
//!    (and counted). Frames are triangulated in parallel (rayon).
//! 3. **Smoothing** ([`smooth`]): short gaps filled, zero-lag Butterworth.
//! 4. **Statistics** ([`Stats`]): per camera and keypoint the detection
//!    rate, how often the camera was used, outvoted or swapped, and its
//!    reprojection error; cameras that mostly disagree with the others are
//!    named ([`Stats::disagreeing_cameras`]).
//!
//! [`Reconstruction::keypoints`] turns the skeleton's points into the gait
//! analysis' keypoints ([`gaitrig_core::body::Keypoint`]); how the hip joint
//! centres are got from the hip landmarks is [`HipModel`]'s. [`trc`] writes
//! the points as Pose2Sim does; [`eval`] compares with a known truth.
//!
//! Layer: above `gaitrig-core` and `gaitrig-pose` only. It may not import
//! the recording, the capture layer, the simulation, the gait analysis or
//! the stage: frames come in as plain detections, results go out as points.
//!
//! ```
//! use gaitrig_core::calibration::{Calibration, CameraCalibration, Extrinsics};
//! use gaitrig_core::camera::{CameraPose, Distortion, Intrinsics};
//! use gaitrig_markerless::{reconstruct, FrameInput, Options, rig::Rig};
//! use gaitrig_pose::{Person2d, Point2, skeleton::{Landmark, Skeleton}};
//! use nalgebra::Point3;
//! let k = Intrinsics::from_hfov(1920, 1080, 78.0);
//! let mut cal = Calibration::default();
//! for (i, a) in [0.0, 120.0, 240.0].into_iter().enumerate() {
//!     let mut c = CameraCalibration::new(&format!("c{i}"), &k, &Distortion::default(), 0.1, 10, "");
//!     c.extrinsics = Some(Extrinsics::from_pose(&CameraPose::on_rig(a, 1.0, 2.5, 0.9), 0.1, ""));
//!     cal.upsert(c);
//! }
//! let rig = Rig::from_calibration(&cal, &["c0", "c1", "c2"]);
//! // A knee at (0.1, 0.1, 0.5) and hips, seen exactly by every camera.
//! let truth = [(Landmark::LKnee, [0.1, 0.1, 0.5]), (Landmark::LHip, [0.1, 0.1, 0.9]), (Landmark::RHip, [0.1, -0.1, 0.9])];
//! let person = |c: usize| {
//!     let m = rig.cameras[c].model().unwrap();
//!     let mut p = Person2d::empty(Skeleton::Coco17);
//!     for (l, x) in truth {
//!         let (u, v) = m.project(&Point3::from(x)).unwrap();
//!         p.points[Skeleton::Coco17.index_of(l).unwrap()] = Point2 { x: u, y: v, score: 0.9 };
//!     }
//!     p
//! };
//! let frames: Vec<FrameInput> = (0..3)
//!     .map(|f| FrameInput { frame: f, t: f as f64 / 60.0, views: (0..3).map(|c| Some(vec![person(c)])).collect() })
//!     .collect();
//! let opts = Options { smooth: gaitrig_markerless::smooth::SmoothOptions { cutoff_hz: None, ..Default::default() }, ..Options::default() };
//! let r = reconstruct(&rig, Skeleton::Coco17, &frames, &opts).unwrap();
//! let knee = r.landmark(Landmark::LKnee).unwrap();
//! assert!((knee[1].unwrap() - Point3::new(0.1, 0.1, 0.5)).norm() < 1e-6);
//! assert_eq!(r.stats.keypoints[Skeleton::Coco17.index_of(Landmark::LKnee).unwrap()].triangulated, 3);
//! ```

pub mod eval;
pub mod rig;
pub mod smooth;
pub mod subject;
pub mod trc;
pub mod triangulate;

use nalgebra::{Point3, Vector3};
use rayon::prelude::*;

use gaitrig_core::body::Keypoint;
use gaitrig_pose::Person2d;
use gaitrig_pose::skeleton::{Landmark, Skeleton};

use rig::{CameraState, Rig};
use smooth::{SmoothError, SmoothOptions, SmoothStats};
use subject::{Anchors, AssocOptions, Associator};
use triangulate::{Cam, Fit, Obs, PairFit, fit_pair, fit_point};

/// Errors of a reconstruction.
#[derive(Debug, thiserror::Error)]
pub enum MarkerlessError {
    /// Fewer than two cameras can triangulate.
    #[error("only {ready} camera(s) have intrinsics and extrinsics ({detail}); triangulation needs at least 2")]
    TooFewCameras {
        /// Cameras ready.
        ready: usize,
        /// Each camera's state.
        detail: String,
    },
    /// A frame's views do not match the rig.
    #[error("frame {frame}: {views} views for a rig of {cameras} cameras")]
    Views {
        /// Frame number.
        frame: u64,
        /// Views given.
        views: usize,
        /// Rig cameras.
        cameras: usize,
    },
    /// A person of another skeleton than the trial's.
    #[error("camera {camera} frame {frame}: a person of skeleton {got}, the trial's is {want}")]
    Skeleton {
        /// Camera id.
        camera: String,
        /// Frame number.
        frame: u64,
        /// The person's skeleton.
        got: Skeleton,
        /// The trial's.
        want: Skeleton,
    },
    /// The smoothing filter cannot be designed.
    #[error(transparent)]
    Smooth(#[from] SmoothError),
    /// No frames.
    #[error("no frames to reconstruct")]
    NoFrames,
}

/// How hip joint centres are got from the detector's hip landmarks.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub enum HipModel {
    /// The triangulated hip landmarks are the hip joint centres.
    Landmarks,
    /// The hip landmarks moved in the pelvis frame (origin their midpoint,
    /// `lateral` from right to left hip, `up` the trunk's direction made
    /// perpendicular to it, `forward = lateral x up`), in fractions of the
    /// distance between them: each hip moves `medial` towards the other,
    /// `down` along -up and `forward` along forward.
    Offset {
        /// Medial shift, fraction of the hip width.
        medial: f64,
        /// Downward shift, fraction of the hip width.
        down: f64,
        /// Forward shift, fraction of the hip width.
        forward: f64,
    },
}

/// Settings of [`reconstruct`].
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct Options {
    /// Reprojection threshold, px of a 1920-wide image (scaled to each camera).
    pub threshold_px: f64,
    /// Agreeing cameras needed for a keypoint.
    pub min_cameras: usize,
    /// Detections below this confidence are ignored.
    pub min_score: f64,
    /// Try left/right swaps per camera.
    pub swaps: bool,
    /// Subject association.
    pub association: AssocOptions,
    /// Gap filling and filtering.
    pub smooth: SmoothOptions,
    /// Frame rate (Hz); `None`: from the frame times.
    pub fps: Option<f64>,
}

impl Default for Options {
    fn default() -> Self {
        Options {
            threshold_px: 20.0,
            min_cameras: 2,
            min_score: 0.3,
            swaps: true,
            association: AssocOptions::default(),
            smooth: SmoothOptions::default(),
            fps: None,
        }
    }
}

/// One frameset's detections.
#[derive(Debug, Clone, PartialEq)]
pub struct FrameInput {
    /// Frame number (consecutive over the trial).
    pub frame: u64,
    /// Time, s.
    pub t: f64,
    /// Per rig camera: the people it saw (empty: nobody), or `None` when it
    /// has no image of this frameset.
    pub views: Vec<Option<Vec<Person2d>>>,
}

/// One camera's record for one keypoint.
#[derive(Debug, Clone, PartialEq, Default, serde::Serialize)]
pub struct CameraKeypointStats {
    /// Keypoint (the skeleton's name).
    pub name: String,
    /// Frames in which the camera's subject had this keypoint (confidence at least `min_score`).
    pub detected: usize,
    /// `detected` / frames with an image.
    pub detection_rate: f64,
    /// Frames whose triangulation used it.
    pub used: usize,
    /// Frames where it was detected but disagreed with the triangulated point.
    pub outvoted: usize,
    /// Median reprojection error of the used detections, px.
    pub median_error_px: Option<f64>,
    /// Median error of every detection against the triangulated point (used or not), px.
    pub median_error_all_px: Option<f64>,
    #[serde(skip)]
    errors: Vec<f64>,
    #[serde(skip)]
    errors_all: Vec<f64>,
}

/// One camera's record.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct CameraStats {
    /// Camera id.
    pub camera: String,
    /// `ready`, or why the camera took no part.
    pub state: String,
    /// Frames with an image from it.
    pub images: usize,
    /// Frames whose image showed nobody.
    pub nobody: usize,
    /// Frames in which one of its people was the subject.
    pub subject: usize,
    /// Left/right decisions in which its labels were swapped, of those it took part in.
    pub swapped: usize,
    /// Left/right decisions it took part in.
    pub pair_decisions: usize,
    /// Of its detections, the share outvoted (0..1).
    pub outvoted_share: f64,
    /// Median reprojection error of its used detections, px.
    pub median_error_px: Option<f64>,
    /// Median error of all its detections against the triangulated points, px.
    pub median_error_all_px: Option<f64>,
    /// Per keypoint, in skeleton order.
    pub keypoints: Vec<CameraKeypointStats>,
}

/// One keypoint's record over the trial.
#[derive(Debug, Clone, PartialEq, Default, serde::Serialize)]
pub struct KeypointStats {
    /// The skeleton's name.
    pub name: String,
    /// Frames triangulated.
    pub triangulated: usize,
    /// Frames without an agreeing pair of cameras.
    pub missing: usize,
    /// Of the missing, frames filled by interpolation.
    pub filled: usize,
    /// Frames left unfiltered (in runs too short to filter).
    pub unfiltered: usize,
    /// Mean cameras used where triangulated.
    pub mean_cameras: f64,
    /// Left/right decisions settled by continuity (as many cameras swapped as not).
    pub ambiguous: usize,
}

/// What a reconstruction found.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct Stats {
    /// Frames.
    pub frames: usize,
    /// Frames in which no subject was found.
    pub no_subject: usize,
    /// Per camera, in rig order.
    pub cameras: Vec<CameraStats>,
    /// Per keypoint, in skeleton order.
    pub keypoints: Vec<KeypointStats>,
    /// Frame rate used for filtering, Hz.
    pub fps: f64,
    /// The settings.
    pub options: Options,
}

/// A camera named in the report: it disagreed with the others.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct Disagreement {
    /// Camera id.
    pub camera: String,
    /// Share of its detections outvoted.
    pub outvoted_share: f64,
    /// Median error of its detections against the triangulated points, px.
    pub median_error_px: Option<f64>,
}

impl Stats {
    /// Cameras whose detections were outvoted more often than used
    /// (`outvoted_share` > 0.5): a moved camera, a stale calibration.
    pub fn disagreeing_cameras(&self) -> Vec<Disagreement> {
        self.cameras
            .iter()
            .filter(|c| c.outvoted_share > 0.5)
            .map(|c| Disagreement {
                camera: c.camera.clone(),
                outvoted_share: c.outvoted_share,
                median_error_px: c.median_error_all_px,
            })
            .collect()
    }
}

/// The subject's 3D keypoints over a trial.
#[derive(Debug, Clone, PartialEq)]
pub struct Reconstruction {
    /// The skeleton of the points.
    pub skeleton: Skeleton,
    /// Camera ids, rig order.
    pub cameras: Vec<String>,
    /// (frame number, time s) per frame.
    pub frames: Vec<(u64, f64)>,
    /// As triangulated, `[frame][point]`.
    pub raw: Vec<Vec<Option<Point3<f64>>>>,
    /// Filled and filtered, `[point][frame]`.
    pub points: Vec<Vec<Option<Point3<f64>>>>,
    /// The records.
    pub stats: Stats,
}

fn median(v: &mut [f64]) -> Option<f64> {
    if v.is_empty() {
        return None;
    }
    v.sort_by(f64::total_cmp);
    Some(v[v.len() / 2])
}

fn state_name(s: &CameraState) -> String {
    match s {
        CameraState::Ready(_) => "ready".into(),
        CameraState::NoCalibration => "no calibration".into(),
        CameraState::NoExtrinsics => "no extrinsics".into(),
        CameraState::SizeMismatch { calibrated, images } => {
            format!("calibrated for {}x{}, images are {}x{}", calibrated.0, calibrated.1, images.0, images.1)
        }
    }
}

/// The result of one frame.
struct FrameFit {
    singles: Vec<(usize, Fit)>,
    pairs: Vec<(usize, usize, PairFit)>,
}

impl Reconstruction {
    /// The filtered trajectory of a landmark, when the skeleton has it.
    pub fn landmark(&self, l: Landmark) -> Option<&Vec<Option<Point3<f64>>>> {
        self.skeleton.index_of(l).and_then(|i| self.points.get(i))
    }

    /// The gait keypoints per frame (indexed by [`Keypoint::index`]): knees,
    /// ankles, heels and toes are the landmarks; the hips per `hips`; the
    /// pelvis is the midpoint of the hips.
    pub fn keypoints(&self, hips: HipModel) -> Vec<[Option<Point3<f64>>; 11]> {
        let get = |l: Landmark, f: usize| self.landmark(l).and_then(|v| v[f]);
        (0..self.frames.len())
            .map(|f| {
                let mut k = [None; 11];
                let (lh, rh) = hip_centres(hips, get(Landmark::LHip, f), get(Landmark::RHip, f), shoulders(self, f));
                k[Keypoint::LHip.index()] = lh;
                k[Keypoint::RHip.index()] = rh;
                if let (Some(l), Some(r)) = (lh, rh) {
                    k[Keypoint::Pelvis.index()] = Some(nalgebra::center(&l, &r));
                }
                // The hips come from the hip model above; the rest are their landmarks.
                for kp in Keypoint::ALL.into_iter().filter(|k| !matches!(k, Keypoint::LHip | Keypoint::RHip)) {
                    if let Some(l) = Landmark::of_keypoint(kp) {
                        k[kp.index()] = get(l, f);
                    }
                }
                k
            })
            .collect()
    }
}

fn shoulders(r: &Reconstruction, f: usize) -> Option<Point3<f64>> {
    let l = r.landmark(Landmark::LShoulder).and_then(|v| v[f])?;
    let s = r.landmark(Landmark::RShoulder).and_then(|v| v[f])?;
    Some(nalgebra::center(&l, &s))
}

/// The hip joint centres from the hip landmarks (see [`HipModel`]);
/// `shoulders` is the shoulders' midpoint, for the trunk's direction (world
/// z when unknown).
pub fn hip_centres(
    model: HipModel,
    l: Option<Point3<f64>>,
    r: Option<Point3<f64>>,
    shoulders: Option<Point3<f64>>,
) -> (Option<Point3<f64>>, Option<Point3<f64>>) {
    match model {
        HipModel::Landmarks => (l, r),
        HipModel::Offset { medial, down, forward } => {
            let (Some(l), Some(r)) = (l, r) else { return (None, None) };
            let mid = nalgebra::center(&l, &r);
            let lat = l - r;
            let w = lat.norm();
            if w < 1e-6 {
                return (Some(l), Some(r));
            }
            let lat = lat / w;
            let up0 = shoulders.map(|s| s - mid).filter(|v| v.norm() > 1e-6).unwrap_or_else(Vector3::z);
            let up = up0 - lat * lat.dot(&up0);
            let up = if up.norm() > 1e-6 { up.normalize() } else { Vector3::z() };
            let fwd = lat.cross(&up);
            let shift = |side: f64| (-lat * side * medial - up * down + fwd * forward) * w;
            (Some(l + shift(1.0)), Some(r + shift(-1.0)))
        }
    }
}

/// Frame rate from the times: the median frame interval.
fn fps_of(frames: &[FrameInput]) -> f64 {
    let mut d: Vec<f64> = frames.windows(2).map(|w| w[1].t - w[0].t).filter(|d| *d > 0.0).collect();
    median(&mut d).map_or(60.0, |d| 1.0 / d)
}

/// Reconstructs the subject over a trial (see the crate docs).
pub fn reconstruct(
    rig: &Rig,
    skeleton: Skeleton,
    frames: &[FrameInput],
    opts: &Options,
) -> Result<Reconstruction, MarkerlessError> {
    if frames.is_empty() {
        return Err(MarkerlessError::NoFrames);
    }
    let n = rig.cameras.len();
    if rig.ready() < 2 {
        let detail =
            rig.cameras.iter().map(|c| format!("{}: {}", c.id, state_name(&c.state))).collect::<Vec<_>>().join(", ");
        return Err(MarkerlessError::TooFewCameras { ready: rig.ready(), detail });
    }
    let cams: Vec<Option<Cam>> =
        rig.cameras.iter().map(|c| c.model().map(|m| Cam::new(m, opts.threshold_px))).collect();
    for f in frames {
        if f.views.len() != n {
            return Err(MarkerlessError::Views { frame: f.frame, views: f.views.len(), cameras: n });
        }
        for (c, v) in f.views.iter().enumerate() {
            if let Some(p) = v.iter().flatten().find(|p| p.skeleton != skeleton) {
                return Err(MarkerlessError::Skeleton {
                    camera: rig.cameras[c].id.clone(),
                    frame: f.frame,
                    got: p.skeleton,
                    want: skeleton,
                });
            }
        }
    }
    let fps = opts.fps.unwrap_or_else(|| fps_of(frames));
    // Validate the filter before the work.
    if let Some(fc) = opts.smooth.cutoff_hz {
        smooth::design(fps, fc, opts.smooth.order)?;
    }
    let np = skeleton.len();
    let (li, ri) = (skeleton.index_of(Landmark::LHip), skeleton.index_of(Landmark::RHip));
    let (ls, rs) = (skeleton.index_of(Landmark::LShoulder), skeleton.index_of(Landmark::RShoulder));

    // 1. The subject, frame by frame in order.
    let mut assoc = Associator::new(opts.association, rig.focus());
    let chosen: Vec<Vec<Option<usize>>> = frames
        .iter()
        .map(|f| {
            let anchors: Vec<Vec<Anchors>> = (0..n)
                .map(|c| {
                    let (Some(k), Some(people)) = (&cams[c], &f.views[c]) else { return Vec::new() };
                    people
                        .iter()
                        .map(|p| {
                            let mid = |a: Option<usize>, b: Option<usize>| {
                                let (a, b) = (p.points.get(a?)?, p.points.get(b?)?);
                                (a.score >= opts.min_score && b.score >= opts.min_score)
                                    .then(|| k.observe((a.x + b.x) / 2.0, (a.y + b.y) / 2.0, 1.0))
                            };
                            [mid(li, ri), mid(ls, rs)]
                        })
                        .collect()
                })
                .collect();
            assoc.assign(f.t, &cams, &anchors).person
        })
        .collect();

    // 2. Triangulation, frames in parallel.
    let pairs: Vec<(usize, usize)> = (0..np)
        .filter_map(|i| {
            let j = skeleton.mirror_index(i);
            (opts.swaps && j > i).then_some((i, j))
        })
        .collect();
    let singles: Vec<usize> = (0..np)
        .filter(|&i| {
            let j = skeleton.mirror_index(i);
            !opts.swaps || j == i
        })
        .collect();
    let obs_of = |f: &FrameInput, who: &[Option<usize>], i: usize| -> Vec<Option<Obs>> {
        (0..n)
            .map(|c| {
                let k = cams[c].as_ref()?;
                let p = f.views[c].as_ref()?.get(who[c]?)?.points.get(i)?;
                (p.score >= opts.min_score && p.x.is_finite() && p.y.is_finite()).then(|| k.observe(p.x, p.y, p.score))
            })
            .collect()
    };
    let mut fits: Vec<FrameFit> = frames
        .par_iter()
        .zip(chosen.par_iter())
        .map(|(f, who)| FrameFit {
            singles: singles.iter().map(|&i| (i, fit_point(&cams, &obs_of(f, who, i), opts.min_cameras))).collect(),
            pairs: pairs
                .iter()
                .map(|&(i, j)| (i, j, fit_pair(&cams, &obs_of(f, who, i), &obs_of(f, who, j), opts.min_cameras)))
                .collect(),
        })
        .collect();

    // Ambiguous sides: continuity with the previous frame's points.
    let mut ambiguous = vec![0usize; np];
    for k in 1..fits.len() {
        let (before, after) = fits.split_at_mut(k);
        let prev = &before[k - 1];
        for (pi, (i, j, pf)) in after[0].pairs.iter_mut().enumerate() {
            if !pf.ambiguous {
                continue;
            }
            ambiguous[*i] += 1;
            ambiguous[*j] += 1;
            let (_, _, q) = &prev.pairs[pi];
            if let (Some(l), Some(r), Some(pl), Some(pr)) = (pf.left.point, pf.right.point, q.left.point, q.right.point)
                && (l - pr).norm() + (r - pl).norm() < (l - pl).norm() + (r - pr).norm()
            {
                pf.exchange();
            }
        }
    }

    // 3. Points per frame, and the records.
    let mut raw = vec![vec![None; np]; frames.len()];
    let mut cam_stats: Vec<CameraStats> = rig
        .cameras
        .iter()
        .map(|c| CameraStats {
            camera: c.id.clone(),
            state: state_name(&c.state),
            images: 0,
            nobody: 0,
            subject: 0,
            swapped: 0,
            pair_decisions: 0,
            outvoted_share: 0.0,
            median_error_px: None,
            median_error_all_px: None,
            keypoints: skeleton
                .names()
                .iter()
                .map(|s| CameraKeypointStats { name: s.to_string(), ..Default::default() })
                .collect(),
        })
        .collect();
    let mut kp_stats: Vec<KeypointStats> =
        skeleton.names().iter().map(|s| KeypointStats { name: s.to_string(), ..Default::default() }).collect();
    let mut used_sum = vec![0usize; np];
    let mut no_subject = 0;
    for (fi, (f, fit)) in frames.iter().zip(&fits).enumerate() {
        let who = &chosen[fi];
        if who.iter().all(Option::is_none) {
            no_subject += 1;
        }
        for ((st, view), w) in cam_stats.iter_mut().zip(&f.views).zip(who.iter()).take(n) {
            if let Some(v) = view {
                st.images += 1;
                st.nobody += usize::from(v.is_empty());
                st.subject += usize::from(w.is_some());
            }
        }
        for (_, _, p) in &fit.pairs {
            for (st, sw) in cam_stats.iter_mut().zip(&p.swapped).take(n) {
                if let Some(sw) = *sw {
                    st.pair_decisions += 1;
                    st.swapped += usize::from(sw);
                }
            }
        }
        let mut record = |i: usize, fit: &Fit, detected: &[bool]| {
            raw[fi][i] = fit.point;
            if fit.point.is_some() {
                kp_stats[i].triangulated += 1;
                used_sum[i] += fit.inlier.iter().filter(|&&u| u).count();
            }
            for c in 0..n {
                if !detected[c] {
                    continue;
                }
                let s = &mut cam_stats[c].keypoints[i];
                s.detected += 1;
                if fit.point.is_none() {
                    continue;
                }
                let e = fit.error_px[c];
                if fit.inlier[c] {
                    s.used += 1;
                    s.errors.push(e);
                } else {
                    s.outvoted += 1;
                }
                if e.is_finite() {
                    s.errors_all.push(e);
                }
            }
        };
        let detected_of = |i: usize| -> Vec<bool> { obs_of(f, who, i).iter().map(Option::is_some).collect() };
        for (i, s) in &fit.singles {
            record(*i, s, &detected_of(*i));
        }
        for (i, j, p) in &fit.pairs {
            // A camera's detection of the left label may have served the right side.
            let (dl, dr) = (detected_of(*i), detected_of(*j));
            let (mut sl, mut sr) = (dl.clone(), dr.clone());
            for c in 0..n {
                if p.swapped[c] == Some(true) {
                    (sl[c], sr[c]) = (dr[c], dl[c]);
                }
            }
            record(*i, &p.left, &sl);
            record(*j, &p.right, &sr);
        }
    }
    for c in &mut cam_stats {
        let (mut all, mut used) = (Vec::new(), Vec::new());
        let (mut det, mut out) = (0usize, 0usize);
        for k in &mut c.keypoints {
            k.detection_rate = if c.images > 0 { k.detected as f64 / c.images as f64 } else { 0.0 };
            k.median_error_px = median(&mut k.errors);
            k.median_error_all_px = median(&mut k.errors_all);
            used.extend_from_slice(&k.errors);
            all.extend_from_slice(&k.errors_all);
            det += k.used + k.outvoted;
            out += k.outvoted;
        }
        c.outvoted_share = if det > 0 { out as f64 / det as f64 } else { 0.0 };
        c.median_error_px = median(&mut used);
        c.median_error_all_px = median(&mut all);
    }

    // 4. Smoothing, per keypoint.
    let per_point: Vec<Vec<Option<Point3<f64>>>> = (0..np).map(|i| raw.iter().map(|fr| fr[i]).collect()).collect();
    let smoothed: Vec<(Vec<Option<Point3<f64>>>, SmoothStats)> =
        per_point.par_iter().map(|p| smooth::smooth_points(p, fps, &opts.smooth)).collect::<Result<_, _>>()?;
    let mut points = Vec::with_capacity(np);
    for (i, (p, s)) in smoothed.into_iter().enumerate() {
        let k = &mut kp_stats[i];
        k.missing = frames.len() - k.triangulated;
        k.filled = s.filled;
        k.unfiltered = s.unfiltered;
        k.mean_cameras = if k.triangulated > 0 { used_sum[i] as f64 / k.triangulated as f64 } else { 0.0 };
        k.ambiguous = ambiguous[i];
        points.push(p);
    }
    Ok(Reconstruction {
        skeleton,
        cameras: rig.cameras.iter().map(|c| c.id.clone()).collect(),
        frames: frames.iter().map(|f| (f.frame, f.t)).collect(),
        raw,
        points,
        stats: Stats { frames: frames.len(), no_subject, cameras: cam_stats, keypoints: kp_stats, fps, options: *opts },
    })
}
