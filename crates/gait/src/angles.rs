//! Sagittal joint angles from keypoints, with clinical signs.
//!
//! The pelvis frame is rebuilt from the keypoints: its lateral axis `y_p` runs
//! from the right to the left hip joint centre, `z0` is the world vertical made
//! perpendicular to `y_p`, and the pelvis vertical `z_p` is `z0` tilted forward
//! about `y_p` by [`Sagittal::pelvic_tilt_deg`] (keypoints do not show the
//! pelvic tilt; give it when known, e.g. from a static trial; default 0);
//! `x_p = y_p × z_p` points forward. Then, per side:
//!
//! - hip flexion = `atan2(d·x_p, -d·z_p)` with `d = knee - hip`: the thigh
//!   against the pelvis vertical in the pelvis sagittal plane;
//! - knee flexion = 180° minus the hip-knee-ankle angle, negative
//!   (hyperextension) when the shank is ahead of the thigh in the sagittal plane;
//! - ankle dorsiflexion = 90° minus the angle between the shank (knee - ankle)
//!   and the sole line (toe - heel): 0° with the sole perpendicular to the
//!   shank, dorsiflexion positive.
//!
//! Without both hips the walking direction [`Sagittal::forward`] stands in for `x_p`.
//!
//! ```
//! use gaitrig_gait::angles::{inclination_deg, Sagittal};
//! use nalgebra::Vector3;
//! let s = Sagittal::default();
//! // A thigh pointing forward-down at 30 degrees.
//! let v = Vector3::new(30f64.to_radians().sin(), 0.0, -30f64.to_radians().cos());
//! assert!((inclination_deg(&s, &v) - 30.0).abs() < 1e-9);
//! ```

use nalgebra::Vector3;
use serde::{Deserialize, Serialize};

use crate::{Keypoints, Trial};
use gaitrig_core::body::{self, Keypoint, Side};

/// The sagittal plane: the walking direction (unit, horizontal) and up = +z.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Sagittal {
    /// Unit walking direction in the floor plane.
    pub forward: Vector3<f64>,
    /// Anterior pelvic tilt added to the keypoint pelvis frame (degrees).
    pub pelvic_tilt_deg: f64,
}

impl Default for Sagittal {
    fn default() -> Self {
        Sagittal { forward: Vector3::x(), pelvic_tilt_deg: 0.0 }
    }
}

impl Sagittal {
    /// A plane from any direction; its horizontal part is used. Falls back
    /// to +x for a vertical or zero direction.
    pub fn from_direction(d: Vector3<f64>) -> Sagittal {
        let h = Vector3::new(d.x, d.y, 0.0);
        let n = h.norm();
        if n > 1e-9 && n.is_finite() { Sagittal { forward: h / n, pelvic_tilt_deg: 0.0 } } else { Sagittal::default() }
    }
    /// The lateral (left) unit axis, `z × f`.
    pub fn left(&self) -> Vector3<f64> {
        Vector3::z().cross(&self.forward)
    }
}

/// Angle (degrees) of a downward segment from the downward vertical in the
/// sagittal plane, positive when the distal end is anterior.
pub fn inclination_deg(s: &Sagittal, v: &Vector3<f64>) -> f64 {
    v.dot(&s.forward).atan2(-v.z).to_degrees()
}

/// Angle (degrees) of a forward segment above the horizontal in the sagittal plane.
pub fn pitch_deg(s: &Sagittal, v: &Vector3<f64>) -> f64 {
    v.z.atan2(v.dot(&s.forward)).to_degrees()
}

/// The three sagittal angles of one side at one instant (degrees).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct SagittalAngles {
    /// Hip flexion (+) / extension (-).
    pub hip_flexion_deg: f64,
    /// Knee flexion (+) / hyperextension (-).
    pub knee_flexion_deg: f64,
    /// Ankle dorsiflexion (+) / plantarflexion (-).
    pub ankle_dorsiflexion_deg: f64,
}

impl SagittalAngles {
    /// The angles as an array in the order hip, knee, ankle.
    pub fn to_array(self) -> [f64; 3] {
        [self.hip_flexion_deg, self.knee_flexion_deg, self.ankle_dorsiflexion_deg]
    }
}

/// A sagittal joint angle; serialised by its [`Joint::name`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Joint {
    /// Hip flexion.
    HipFlexion,
    /// Knee flexion.
    KneeFlexion,
    /// Ankle dorsiflexion.
    AnkleDorsiflexion,
}

impl Joint {
    /// `hip_flexion`, `knee_flexion`, `ankle_dorsiflexion`: the column stems
    /// of the angle and normative CSVs.
    pub fn name(self) -> &'static str {
        match self {
            Joint::HipFlexion => "hip_flexion",
            Joint::KneeFlexion => "knee_flexion",
            Joint::AnkleDorsiflexion => "ankle_dorsiflexion",
        }
    }
}

/// The joints in the order of [`SagittalAngles::to_array`].
pub const JOINTS: [Joint; 3] = [Joint::HipFlexion, Joint::KneeFlexion, Joint::AnkleDorsiflexion];

/// Sagittal angles of one side; `None` when a needed keypoint is missing.
pub fn joint_angles(kp: &Keypoints, side: Side, s: &Sagittal) -> Option<SagittalAngles> {
    let hip = kp[body::hip(side).index()]?;
    let knee = kp[body::knee(side).index()]?;
    let ankle = kp[body::ankle(side).index()]?;
    let heel = kp[body::heel(side).index()]?;
    let toe = kp[body::toe(side).index()]?;
    let (xp, zp) = pelvis_axes(kp, s);
    let d = knee - hip;
    let hip_flexion_deg = d.dot(&xp).atan2(-d.dot(&zp)).to_degrees();
    let mut knee_flexion_deg = 180.0 - angle_deg(&(hip - knee), &(ankle - knee));
    // Sign from the sagittal plane: hyperextension when the shank leans ahead of the thigh.
    let plane = Sagittal { forward: xp, pelvic_tilt_deg: 0.0 };
    if inclination_deg(&plane, &(ankle - knee)) > inclination_deg(&plane, &d) {
        knee_flexion_deg = -knee_flexion_deg;
    }
    let ankle_dorsiflexion_deg = 90.0 - angle_deg(&(knee - ankle), &(toe - heel));
    Some(SagittalAngles { hip_flexion_deg, knee_flexion_deg, ankle_dorsiflexion_deg })
}

fn angle_deg(a: &Vector3<f64>, b: &Vector3<f64>) -> f64 {
    let n = a.norm() * b.norm();
    if n <= 0.0 {
        return 0.0;
    }
    (a.dot(b) / n).clamp(-1.0, 1.0).acos().to_degrees()
}

/// The pelvis forward (`x_p`) and vertical (`z_p`) axes (see module docs).
pub fn pelvis_axes(kp: &Keypoints, s: &Sagittal) -> (Vector3<f64>, Vector3<f64>) {
    let tilt = s.pelvic_tilt_deg.to_radians();
    let lat = match (kp[Keypoint::LHip.index()], kp[Keypoint::RHip.index()]) {
        (Some(l), Some(r)) if (l - r).norm() > 1e-6 => (l - r).normalize(),
        _ => s.left(),
    };
    let z = Vector3::z();
    let z0 = z - lat * z.dot(&lat);
    let z0 = if z0.norm() > 1e-9 { z0.normalize() } else { z };
    let x0 = lat.cross(&z0);
    let zp = z0 * tilt.cos() + x0 * tilt.sin();
    (lat.cross(&zp), zp)
}

/// Per-frame angles of both sides over a trial: `[left, right]`, one entry per frame.
pub fn trial_angles(trial: &Trial, s: &Sagittal) -> [Vec<Option<SagittalAngles>>; 2] {
    [Side::Left, Side::Right].map(|side| trial.frames.iter().map(|f| joint_angles(&f.keypoints, side, s)).collect())
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use gaitrig_core::body::Keypoint;
    use nalgebra::Point3;
    use proptest::prelude::*;

    #[test]
    fn joints_serialise_by_their_name() {
        for j in JOINTS {
            assert_eq!(serde_json::to_string(&j).unwrap(), format!("\"{}\"", j.name()));
        }
    }

    fn leg(thigh: f64, knee: f64, ankle: f64) -> Keypoints {
        // Build a left leg from clinical angles, thigh 0.42 m, shank 0.42 m, foot 0.25 m.
        let s = Sagittal::default();
        let hip = Point3::new(0.0, 0.1, 0.9);
        let dir = |incl: f64| Vector3::new(incl.to_radians().sin(), 0.0, -incl.to_radians().cos());
        let k = hip + dir(thigh) * 0.42;
        let shank_incl = thigh - knee;
        let a = k + dir(shank_incl) * 0.42;
        let pitch = ankle + shank_incl;
        let heel = a + Vector3::new(-0.05, 0.0, -0.07);
        let toe = heel + Vector3::new(pitch.to_radians().cos(), 0.0, pitch.to_radians().sin()) * 0.25;
        let mut kp: Keypoints = [None; 11];
        kp[Keypoint::LHip.index()] = Some(hip);
        kp[Keypoint::LKnee.index()] = Some(k);
        kp[Keypoint::LAnkle.index()] = Some(a);
        kp[Keypoint::LHeel.index()] = Some(heel);
        kp[Keypoint::LToe.index()] = Some(toe);
        let _ = s;
        kp
    }

    proptest! {
        #[test]
        fn recovers_constructed_angles(t in -30.0f64..50.0, k in -10.0f64..70.0, a in -30.0f64..25.0, yaw in -1.0f64..1.0) {
            let kp = leg(t, k, a);
            let got = joint_angles(&kp, Side::Left, &Sagittal::default()).unwrap();
            prop_assert!((got.hip_flexion_deg - t).abs() < 1e-9);
            prop_assert!((got.knee_flexion_deg - k).abs() < 1e-9);
            prop_assert!((got.ankle_dorsiflexion_deg - a).abs() < 1e-9);
            // Rotating the whole leg and the walking direction about z changes nothing.
            let r = nalgebra::Rotation3::from_axis_angle(&Vector3::z_axis(), yaw);
            let kr: Keypoints = kp.map(|p| p.map(|p| r * p));
            let s = Sagittal::from_direction(r * Vector3::x());
            let got2 = joint_angles(&kr, Side::Left, &s).unwrap();
            prop_assert!((got2.knee_flexion_deg - k).abs() < 1e-9);
            prop_assert!((got2.ankle_dorsiflexion_deg - a).abs() < 1e-9);
        }
    }

    #[test]
    fn missing_keypoint_gives_none() {
        let mut kp = leg(10.0, 10.0, 0.0);
        kp[Keypoint::LKnee.index()] = None;
        assert!(joint_angles(&kp, Side::Left, &Sagittal::default()).is_none());
    }
}
