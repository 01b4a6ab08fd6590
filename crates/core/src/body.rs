//! The shared vocabulary of the body and the gait cycle: keypoint names, sides,
//! gait events and gait phases.
//!
//! The digital actor (`sim::actor`) produces these, the camera-selection
//! framework (`selection`) reads events from them, and the gait analysis
//! (`gait`) computes them from meshes and keypoints. Names follow the
//! keypoint CSV format (`frame,time_s,name,x,y,z`).
//!
//! ```
//! use gaitrig_core::body::{Keypoint, Side};
//! assert_eq!(Keypoint::LHeel.name(), "l_heel");
//! assert_eq!(Keypoint::from_name("r_toe"), Some(Keypoint::RToe));
//! assert_eq!(Keypoint::LKnee.side(), Some(Side::Left));
//! ```

use nalgebra::Point3;
use serde::{Deserialize, Serialize};

/// Left or right side of the body.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Side {
    /// The subject's left.
    Left,
    /// The subject's right.
    Right,
}

impl Side {
    /// The other side.
    pub fn other(self) -> Side {
        match self {
            Side::Left => Side::Right,
            Side::Right => Side::Left,
        }
    }
    /// `"left"` or `"right"`.
    pub fn name(self) -> &'static str {
        match self {
            Side::Left => "left",
            Side::Right => "right",
        }
    }
}

/// A body keypoint, in the world frame (z up, floor z = 0, x walking direction, metres).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Keypoint {
    /// Pelvis centre (midpoint of the hip joint centres).
    Pelvis,
    /// Left hip joint centre.
    LHip,
    /// Right hip joint centre.
    RHip,
    /// Left knee joint centre.
    LKnee,
    /// Right knee joint centre.
    RKnee,
    /// Left ankle joint centre.
    LAnkle,
    /// Right ankle joint centre.
    RAnkle,
    /// Left heel (posterior calcaneus, at the sole).
    LHeel,
    /// Right heel.
    RHeel,
    /// Left toe (tip of the longest toe, at the sole).
    LToe,
    /// Right toe.
    RToe,
}

impl Keypoint {
    /// The same keypoint of the other side (the pelvis is its own).
    pub fn mirror(self) -> Keypoint {
        use Keypoint::*;
        match self {
            Pelvis => Pelvis,
            LHip => RHip,
            RHip => LHip,
            LKnee => RKnee,
            RKnee => LKnee,
            LAnkle => RAnkle,
            RAnkle => LAnkle,
            LHeel => RHeel,
            RHeel => LHeel,
            LToe => RToe,
            RToe => LToe,
        }
    }

    /// All keypoints, in CSV order.
    pub const ALL: [Keypoint; 11] = [
        Keypoint::Pelvis,
        Keypoint::LHip,
        Keypoint::RHip,
        Keypoint::LKnee,
        Keypoint::RKnee,
        Keypoint::LAnkle,
        Keypoint::RAnkle,
        Keypoint::LHeel,
        Keypoint::RHeel,
        Keypoint::LToe,
        Keypoint::RToe,
    ];

    /// The CSV name, e.g. `l_hip`.
    pub fn name(self) -> &'static str {
        match self {
            Keypoint::Pelvis => "pelvis",
            Keypoint::LHip => "l_hip",
            Keypoint::RHip => "r_hip",
            Keypoint::LKnee => "l_knee",
            Keypoint::RKnee => "r_knee",
            Keypoint::LAnkle => "l_ankle",
            Keypoint::RAnkle => "r_ankle",
            Keypoint::LHeel => "l_heel",
            Keypoint::RHeel => "r_heel",
            Keypoint::LToe => "l_toe",
            Keypoint::RToe => "r_toe",
        }
    }

    /// Parses a CSV name.
    pub fn from_name(name: &str) -> Option<Keypoint> {
        Keypoint::ALL.into_iter().find(|k| k.name() == name)
    }

    /// The side of the body, `None` for the pelvis.
    pub fn side(self) -> Option<Side> {
        match self {
            Keypoint::Pelvis => None,
            Keypoint::LHip | Keypoint::LKnee | Keypoint::LAnkle | Keypoint::LHeel | Keypoint::LToe => Some(Side::Left),
            _ => Some(Side::Right),
        }
    }

    /// Index into [`Keypoint::ALL`].
    pub fn index(self) -> usize {
        self as usize
    }
}

/// Per-side keypoint helpers.
pub fn hip(side: Side) -> Keypoint {
    match side {
        Side::Left => Keypoint::LHip,
        Side::Right => Keypoint::RHip,
    }
}
/// The knee keypoint of a side.
pub fn knee(side: Side) -> Keypoint {
    match side {
        Side::Left => Keypoint::LKnee,
        Side::Right => Keypoint::RKnee,
    }
}
/// The ankle keypoint of a side.
pub fn ankle(side: Side) -> Keypoint {
    match side {
        Side::Left => Keypoint::LAnkle,
        Side::Right => Keypoint::RAnkle,
    }
}
/// The heel keypoint of a side.
pub fn heel(side: Side) -> Keypoint {
    match side {
        Side::Left => Keypoint::LHeel,
        Side::Right => Keypoint::RHeel,
    }
}
/// The toe keypoint of a side.
pub fn toe(side: Side) -> Keypoint {
    match side {
        Side::Left => Keypoint::LToe,
        Side::Right => Keypoint::RToe,
    }
}

/// The six gait events of SYSTEM.md section 4, for the reference foot.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
pub enum GaitEvent {
    /// Initial contact: the foot's contact with the floor begins.
    IC,
    /// Foot flat: full contact.
    FF,
    /// Heel rise: the heel leaves the floor.
    HR,
    /// Contralateral initial contact: the other foot's IC.
    CIC,
    /// Toe off: contact ends.
    TO,
    /// Feet adjacent: the swing ankle passes the stance ankle.
    FA,
}

impl GaitEvent {
    /// All events in cycle order.
    pub const ALL: [GaitEvent; 6] =
        [GaitEvent::IC, GaitEvent::FF, GaitEvent::HR, GaitEvent::CIC, GaitEvent::TO, GaitEvent::FA];
    /// The short name, e.g. `"IC"`.
    pub fn name(self) -> &'static str {
        match self {
            GaitEvent::IC => "IC",
            GaitEvent::FF => "FF",
            GaitEvent::HR => "HR",
            GaitEvent::CIC => "CIC",
            GaitEvent::TO => "TO",
            GaitEvent::FA => "FA",
        }
    }
    /// Parses a short name.
    pub fn from_name(name: &str) -> Option<GaitEvent> {
        GaitEvent::ALL.into_iter().find(|e| e.name() == name)
    }
}

/// The six gait phases, each from one event to the next.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
pub enum Phase {
    /// Loading response, IC..FF.
    LR,
    /// Mid stance, FF..HR.
    MS,
    /// Terminal stance, HR..CIC.
    TS,
    /// Pre-swing, CIC..TO.
    PS,
    /// Initial swing, TO..FA.
    IS,
    /// Swing (mid and terminal), FA..IC.
    SW,
}

impl Phase {
    /// All phases in cycle order.
    pub const ALL: [Phase; 6] = [Phase::LR, Phase::MS, Phase::TS, Phase::PS, Phase::IS, Phase::SW];
    /// The short name, e.g. `"LR"`.
    pub fn name(self) -> &'static str {
        match self {
            Phase::LR => "LR",
            Phase::MS => "MS",
            Phase::TS => "TS",
            Phase::PS => "PS",
            Phase::IS => "IS",
            Phase::SW => "SW",
        }
    }
    /// The events that open and close the phase.
    pub fn bounds(self) -> (GaitEvent, GaitEvent) {
        match self {
            Phase::LR => (GaitEvent::IC, GaitEvent::FF),
            Phase::MS => (GaitEvent::FF, GaitEvent::HR),
            Phase::TS => (GaitEvent::HR, GaitEvent::CIC),
            Phase::PS => (GaitEvent::CIC, GaitEvent::TO),
            Phase::IS => (GaitEvent::TO, GaitEvent::FA),
            Phase::SW => (GaitEvent::FA, GaitEvent::IC),
        }
    }
}

/// The body's [`Keypoint`]s at one instant, in [`Keypoint::ALL`] order (world
/// frame, metres). Index it with a [`Keypoint`]; it derefs to the array.
///
/// ```
/// use gaitrig_core::body::{Keypoint, Keypoints};
/// use nalgebra::Point3;
/// let mut kp = Keypoints::splat(Point3::origin());
/// kp[Keypoint::LKnee] = Point3::new(0.1, 0.1, 0.5);
/// assert_eq!(kp[Keypoint::LKnee.index()].z, 0.5);
/// ```
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Keypoints(pub [Point3<f64>; 11]);

impl Keypoints {
    /// Every keypoint at `p`.
    pub fn splat(p: Point3<f64>) -> Keypoints {
        Keypoints([p; 11])
    }
}

impl std::ops::Index<Keypoint> for Keypoints {
    type Output = Point3<f64>;
    fn index(&self, k: Keypoint) -> &Point3<f64> {
        &self.0[k.index()]
    }
}

impl std::ops::IndexMut<Keypoint> for Keypoints {
    fn index_mut(&mut self, k: Keypoint) -> &mut Point3<f64> {
        &mut self.0[k.index()]
    }
}

impl std::ops::Index<usize> for Keypoints {
    type Output = Point3<f64>;
    fn index(&self, i: usize) -> &Point3<f64> {
        &self.0[i]
    }
}

impl std::ops::IndexMut<usize> for Keypoints {
    fn index_mut(&mut self, i: usize) -> &mut Point3<f64> {
        &mut self.0[i]
    }
}

impl std::ops::Deref for Keypoints {
    type Target = [Point3<f64>; 11];
    fn deref(&self) -> &[Point3<f64>; 11] {
        &self.0
    }
}

impl std::ops::DerefMut for Keypoints {
    fn deref_mut(&mut self) -> &mut [Point3<f64>; 11] {
        &mut self.0
    }
}

impl From<[Point3<f64>; 11]> for Keypoints {
    fn from(a: [Point3<f64>; 11]) -> Keypoints {
        Keypoints(a)
    }
}
