//! Scoring one single-view reconstruction against the digital actor's
//! truth (pure functions).
//!
//! # Keypoints (BlazePose world landmarks)
//! BlazePose's world landmarks are metric, centred between its two hip
//! landmarks, with x to the right of the image, y down and z away from the
//! camera: the axes of the camera frame. The truth is put into that
//! camera's frame ([`gaitrig_core::camera::CameraPose::to_camera`]) and both are centred on their
//! hips (the truth's pelvis, the midpoint of the hip joint centres; the
//! landmarks' midpoint of 23 and 24). That is the whole alignment:
//! translation only.
//!
//! Rotation is not aligned. A single view's hard part is depth: which leg
//! is in front, how far forward the swinging foot is. A best-fit rotation
//! of the lower body would turn those errors into a small turn of the whole
//! body and hide exactly what the sweep measures; the camera's orientation
//! is known, so none is needed. Scale is not aligned either (the landmarks
//! are metric). The error of the Procrustes-aligned landmarks (rotation
//! fitted on the scored keypoints) is kept beside the score as a
//! diagnostic.
//!
//! Scored keypoints: knees, ankles, heels and toes (BlazePose 25-32; "toe"
//! is its foot index). The subischial score is their mean 3D error in mm;
//! the far-leg score is the mean of the far leg's four
//! ([`gaitrig_sim::recon::far_leg`]), the near-leg score the other four.
//!
//! # Meshes (an external reconstructor)
//! The mesh is taken in the world frame (the ARA recipe), translated so that
//! its pelvis keypoint lands on the truth's (a single view fixes no absolute
//! position), and scored with the C2C HF metric against the ground-truth
//! mesh in the subischial region. Leg scores label each reconstructed
//! vertex with the side of the nearest leg segment of the reconstruction's
//! own skeleton (thigh, shank, foot from its keypoints) and score it
//! against the truth surface of that leg, so that a leg reconstructed where
//! the other one is counts as misplaced.
//!
//! # Failed views
//! A view where nobody is found (or the reconstructor fails) is scored as
//! the null reconstruction: every point at the pelvis. For keypoints that
//! is the mean distance of the scored keypoints from the pelvis; for a mesh,
//! the mean distance of the truth's region vertices from the pelvis. Both
//! are far worse than any real reconstruction, so the selection avoids the
//! view unless no camera sees that keyframe.
//!
//! ```
//! use gaitrig_core::body::{Keypoint, Keypoints, Side};
//! use gaitrig_sweep::score::{blazepose_id, score_landmarks, Truth};
//! use nalgebra::Point3;
//! // The truth in the camera frame (its pelvis midway between the hips), and
//! // a reconstruction of it shifted by 1 m: translation does not count.
//! let mut kp = [Point3::origin(); 11];
//! for k in Keypoint::ALL { kp[k.index()] = Point3::new(0.1 * k.index() as f64, 0.5 * k.index() as f64, 2.0); }
//! kp[Keypoint::Pelvis.index()] = nalgebra::center(&kp[Keypoint::LHip.index()], &kp[Keypoint::RHip.index()]);
//! let truth = Truth::new(Keypoints(kp), Side::Left);
//! let mut world = vec![[0.0; 3]; 33];
//! for k in Keypoint::ALL {
//!     if let Some(i) = blazepose_id(k) {
//!         let p = truth.centred(k);
//!         world[i] = [p.x + 1.0, p.y, p.z];
//!     }
//! }
//! let s = score_landmarks(&world, &truth).unwrap();
//! assert!(s.scores.subischial_mm < 1e-9 && s.scores.far_leg_mm < 1e-9);
//! ```

use gaitrig_core::body::{Keypoint, Keypoints, Side};
use gaitrig_pose::skeleton::{Landmark, Skeleton};
use nalgebra::{Matrix3, Point3, Vector3};

/// The BlazePose landmark id of a keypoint (none for the pelvis, which is
/// the midpoint of the hips).
pub fn blazepose_id(k: Keypoint) -> Option<usize> {
    Skeleton::Blazepose.index_of(Landmark::of_keypoint(k)?)
}

/// The scored keypoints (subischial).
pub const SCORED: [Keypoint; 8] = [
    Keypoint::LKnee,
    Keypoint::RKnee,
    Keypoint::LAnkle,
    Keypoint::RAnkle,
    Keypoint::LHeel,
    Keypoint::RHeel,
    Keypoint::LToe,
    Keypoint::RToe,
];

/// The truth of one view: keypoints in the camera frame, and which leg is
/// far from the camera.
#[derive(Debug, Clone, PartialEq)]
pub struct Truth {
    /// Keypoints in the camera frame (x right, y down, z forward), m.
    pub camera_frame: Keypoints,
    /// The leg farther from the camera.
    pub far: Side,
}

impl Truth {
    /// The truth of a view.
    pub fn new(camera_frame: Keypoints, far: Side) -> Truth {
        Truth { camera_frame, far }
    }
    /// A keypoint relative to the pelvis, camera frame.
    pub fn centred(&self, k: Keypoint) -> Point3<f64> {
        Point3::from(self.camera_frame[k.index()] - self.camera_frame[Keypoint::Pelvis.index()])
    }
}

/// The scores of one view, mm.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct ViewScores {
    /// Mean error of knees, ankles, heels and toes.
    pub subischial_mm: f64,
    /// Mean error of the far leg's four.
    pub far_leg_mm: f64,
    /// Mean error of the near leg's four.
    pub near_leg_mm: f64,
}

/// A scored keypoint view, with diagnostics.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct LandmarkScores {
    /// The scores (translation-only alignment).
    #[serde(flatten)]
    pub scores: ViewScores,
    /// Error of each scored keypoint, mm, in [`SCORED`] order.
    pub keypoint_mm: Vec<f64>,
    /// Subischial score after also fitting a rotation (Procrustes, no
    /// scale) on the scored keypoints: how much is orientation.
    pub procrustes_subischial_mm: f64,
    /// Subischial score with the left and right labels exchanged: lower
    /// than the score when the network swapped the legs.
    pub swapped_subischial_mm: f64,
}

/// Why landmarks cannot be scored.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum ScoreError {
    /// Not 33 landmarks.
    #[error("{0} world landmarks, expected 33")]
    Count(usize),
    /// A landmark the score needs is not a finite number.
    #[error("world landmark {0} is not finite")]
    NotFinite(usize),
}

fn scores_of(err: impl Fn(Keypoint) -> f64, far: Side) -> ViewScores {
    let mean = |ks: &mut dyn Iterator<Item = Keypoint>| {
        let v: Vec<f64> = ks.map(&err).collect();
        v.iter().sum::<f64>() / v.len() as f64
    };
    let near = far.other();
    ViewScores {
        subischial_mm: mean(&mut SCORED.into_iter()),
        far_leg_mm: mean(&mut SCORED.into_iter().filter(|k| k.side() == Some(far))),
        near_leg_mm: mean(&mut SCORED.into_iter().filter(|k| k.side() == Some(near))),
    }
}

/// The best rotation taking the `a` points onto the `b` points (Kabsch).
fn kabsch(a: &[Vector3<f64>], b: &[Vector3<f64>]) -> Matrix3<f64> {
    let mut h = Matrix3::zeros();
    for (p, q) in a.iter().zip(b) {
        h += p * q.transpose();
    }
    let svd = h.svd(true, true);
    let (Some(u), Some(vt)) = (svd.u, svd.v_t) else { return Matrix3::identity() };
    let mut d = Matrix3::identity();
    if (vt.transpose() * u.transpose()).determinant() < 0.0 {
        d[(2, 2)] = -1.0;
    }
    vt.transpose() * d * u.transpose()
}

/// Scores BlazePose's 33 world landmarks (m, hip-centred, camera axes)
/// against the truth of the view.
pub fn score_landmarks(world: &[[f64; 3]], truth: &Truth) -> Result<LandmarkScores, ScoreError> {
    if world.len() != 33 {
        return Err(ScoreError::Count(world.len()));
    }
    let get = |i: usize| {
        let w = world[i];
        if w.iter().all(|c| c.is_finite()) { Ok(Vector3::new(w[0], w[1], w[2])) } else { Err(ScoreError::NotFinite(i)) }
    };
    let id_of = |k: Keypoint| blazepose_id(k).map_or(0, |i| i);
    let hip = (get(id_of(Keypoint::LHip))? + get(id_of(Keypoint::RHip))?) / 2.0;
    let mut pred = std::collections::HashMap::new();
    for k in SCORED {
        pred.insert(k, get(id_of(k))? - hip);
    }
    let t = |k: Keypoint| truth.centred(k).coords;
    let err = |k: Keypoint| (pred[&k] - t(k)).norm() * 1000.0;
    let scores = scores_of(err, truth.far);
    let swapped = scores_of(|k| (pred[&k.mirror()] - t(k)).norm() * 1000.0, truth.far).subischial_mm;
    let a: Vec<Vector3<f64>> = SCORED.iter().map(|k| pred[k]).collect();
    let b: Vec<Vector3<f64>> = SCORED.iter().map(|&k| t(k)).collect();
    let r = kabsch(&a, &b);
    let procrustes = a.iter().zip(&b).map(|(p, q)| (r * p - q).norm()).sum::<f64>() / a.len() as f64 * 1000.0;
    Ok(LandmarkScores {
        keypoint_mm: SCORED.iter().map(|&k| err(k)).collect(),
        scores,
        procrustes_subischial_mm: procrustes,
        swapped_subischial_mm: swapped,
    })
}

/// The null reconstruction's scores (every keypoint at the pelvis): what a
/// failed view scores.
pub fn null_landmark_scores(truth: &Truth) -> ViewScores {
    scores_of(|k| truth.centred(k).coords.norm() * 1000.0, truth.far)
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn truth() -> Truth {
        let mut kp = [Point3::origin(); 11];
        // A plausible lower body in a side camera's frame, metres.
        let pts = [
            (Keypoint::Pelvis, [0.0, 0.0, 2.5]),
            (Keypoint::LHip, [0.0, 0.0, 2.41]),
            (Keypoint::RHip, [0.0, 0.0, 2.59]),
            (Keypoint::LKnee, [0.15, 0.42, 2.42]),
            (Keypoint::RKnee, [-0.05, 0.43, 2.58]),
            (Keypoint::LAnkle, [0.1, 0.85, 2.44]),
            (Keypoint::RAnkle, [-0.25, 0.8, 2.56]),
            (Keypoint::LHeel, [0.05, 0.92, 2.44]),
            (Keypoint::RHeel, [-0.3, 0.88, 2.56]),
            (Keypoint::LToe, [0.25, 0.92, 2.44]),
            (Keypoint::RToe, [-0.12, 0.9, 2.56]),
        ];
        for (k, p) in pts {
            kp[k.index()] = Point3::new(p[0], p[1], p[2]);
        }
        Truth::new(Keypoints(kp), Side::Right)
    }

    fn perfect(t: &Truth, shift: Vector3<f64>) -> Vec<[f64; 3]> {
        let mut w = vec![[0.0; 3]; 33];
        for k in Keypoint::ALL {
            if let Some(i) = blazepose_id(k) {
                let p = t.centred(k).coords + shift;
                w[i] = [p.x, p.y, p.z];
            }
        }
        w
    }

    #[test]
    fn a_swapped_pair_of_legs_scores_badly_and_its_mirror_well() {
        let t = truth();
        let mut w = perfect(&t, Vector3::zeros());
        for pair in [(25, 26), (27, 28), (29, 30), (31, 32)] {
            w.swap(pair.0, pair.1);
        }
        let s = score_landmarks(&w, &t).unwrap();
        assert!(s.scores.subischial_mm > 100.0, "{s:?}");
        assert!(s.swapped_subischial_mm < 1e-9);
    }

    #[test]
    fn a_failed_view_scores_far_worse_than_a_poor_one() {
        let t = truth();
        let null = null_landmark_scores(&t);
        assert!(null.subischial_mm > 500.0 && null.far_leg_mm > 500.0, "{null:?}");
        let w = perfect(&t, Vector3::new(0.0, 0.0, 0.05));
        assert!(score_landmarks(&w, &t).unwrap().scores.subischial_mm < 1e-9);
    }

    #[test]
    fn bad_landmarks_are_errors() {
        let t = truth();
        assert_eq!(score_landmarks(&[[0.0; 3]; 10], &t).unwrap_err(), ScoreError::Count(10));
        let mut w = perfect(&t, Vector3::zeros());
        w[29][1] = f64::NAN;
        assert_eq!(score_landmarks(&w, &t).unwrap_err(), ScoreError::NotFinite(29));
    }

    proptest! {
        #[test]
        fn translation_is_free_and_rotation_is_not(dx in -1.0..1.0f64, dy in -1.0..1.0f64, dz in -1.0..1.0f64, yaw in 0.1..1.0f64) {
            let t = truth();
            let s = score_landmarks(&perfect(&t, Vector3::new(dx, dy, dz)), &t).unwrap();
            prop_assert!(s.scores.subischial_mm < 1e-6);
            // The same body turned about the vertical (camera y) axis.
            let r = nalgebra::Rotation3::from_axis_angle(&Vector3::y_axis(), yaw);
            let mut w = perfect(&t, Vector3::zeros());
            for p in &mut w {
                let q = r * Vector3::new(p[0], p[1], p[2]);
                *p = [q.x, q.y, q.z];
            }
            let s = score_landmarks(&w, &t).unwrap();
            prop_assert!(s.scores.subischial_mm > 10.0);
            prop_assert!(s.procrustes_subischial_mm < 1e-6);
            // Each leg's score is the mean of its four keypoints.
            let far: Vec<f64> = SCORED.iter().zip(&s.keypoint_mm).filter(|(k, _)| k.side() == Some(t.far)).map(|(_, e)| *e).collect();
            prop_assert!((s.scores.far_leg_mm - far.iter().sum::<f64>() / 4.0).abs() < 1e-9);
            prop_assert!((s.scores.subischial_mm - (s.scores.far_leg_mm + s.scores.near_leg_mm) / 2.0).abs() < 1e-9);
        }
    }
}
