//! The 2D skeletons detectors write: BlazePose GHUM (33 landmarks, mediapipe),
//! OpenPose BODY_25, HALPE_26 (RTMPose, AlphaPose, Pose2Sim's default) and
//! COCO_17 (MMPose, RTMLib), with their landmark names in each format's own
//! order, and the anatomical [`Landmark`]s they share.
//!
//! "Toe" is the big toe where the skeleton has one (BODY_25, HALPE_26) and
//! BlazePose's `foot_index` (the tip of the second toe) otherwise.
//!
//! ```
//! use gaitrig_pose::skeleton::{Landmark, Skeleton};
//! assert_eq!(Skeleton::Blazepose.len(), 33);
//! assert_eq!(Skeleton::Blazepose.index_of(Landmark::LHeel), Some(29));
//! assert_eq!(Skeleton::Body25.index_of(Landmark::RToe), Some(22));
//! assert_eq!("HALPE_26".parse::<Skeleton>().unwrap(), Skeleton::Halpe26);
//! assert_eq!(Landmark::LKnee.mirror(), Landmark::RKnee);
//! ```

use std::str::FromStr;

/// A detector's skeleton.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
pub enum Skeleton {
    /// BlazePose GHUM, 33 landmarks (mediapipe's pose landmarker).
    #[serde(rename = "BLAZEPOSE")]
    Blazepose,
    /// OpenPose BODY_25.
    #[serde(rename = "BODY_25")]
    Body25,
    /// HALPE_26 (RTMPose/AlphaPose body with feet).
    #[serde(rename = "HALPE_26")]
    Halpe26,
    /// COCO-17 (no feet).
    #[serde(rename = "COCO_17")]
    Coco17,
}

/// Anatomical landmarks the skeletons share (left and right are the
/// subject's own).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, serde::Serialize, serde::Deserialize)]
pub enum Landmark {
    /// Nose.
    Nose,
    /// Left shoulder.
    LShoulder,
    /// Right shoulder.
    RShoulder,
    /// Left elbow.
    LElbow,
    /// Right elbow.
    RElbow,
    /// Left wrist.
    LWrist,
    /// Right wrist.
    RWrist,
    /// Left hip.
    LHip,
    /// Right hip.
    RHip,
    /// Left knee.
    LKnee,
    /// Right knee.
    RKnee,
    /// Left ankle.
    LAnkle,
    /// Right ankle.
    RAnkle,
    /// Left heel.
    LHeel,
    /// Right heel.
    RHeel,
    /// Left toe (big toe, or BlazePose's foot index).
    LToe,
    /// Right toe.
    RToe,
}

impl Landmark {
    /// The landmark that stands for a gait keypoint: hips, knees, ankles,
    /// heels and toes are their own landmarks; the pelvis has none (it is
    /// the midpoint of the hips).
    pub fn of_keypoint(k: gaitrig_core::body::Keypoint) -> Option<Landmark> {
        use gaitrig_core::body::Keypoint as K;
        Some(match k {
            K::Pelvis => return None,
            K::LHip => Landmark::LHip,
            K::RHip => Landmark::RHip,
            K::LKnee => Landmark::LKnee,
            K::RKnee => Landmark::RKnee,
            K::LAnkle => Landmark::LAnkle,
            K::RAnkle => Landmark::RAnkle,
            K::LHeel => Landmark::LHeel,
            K::RHeel => Landmark::RHeel,
            K::LToe => Landmark::LToe,
            K::RToe => Landmark::RToe,
        })
    }

    /// Every landmark.
    pub const ALL: [Landmark; 17] = [
        Landmark::Nose,
        Landmark::LShoulder,
        Landmark::RShoulder,
        Landmark::LElbow,
        Landmark::RElbow,
        Landmark::LWrist,
        Landmark::RWrist,
        Landmark::LHip,
        Landmark::RHip,
        Landmark::LKnee,
        Landmark::RKnee,
        Landmark::LAnkle,
        Landmark::RAnkle,
        Landmark::LHeel,
        Landmark::RHeel,
        Landmark::LToe,
        Landmark::RToe,
    ];

    /// The same landmark on the other side (the nose is its own mirror).
    pub fn mirror(self) -> Landmark {
        use Landmark::*;
        match self {
            Nose => Nose,
            LShoulder => RShoulder,
            RShoulder => LShoulder,
            LElbow => RElbow,
            RElbow => LElbow,
            LWrist => RWrist,
            RWrist => LWrist,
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

    /// Snake-case name (`l_knee`), as in CSV and TRC headers.
    pub fn name(self) -> &'static str {
        use Landmark::*;
        match self {
            Nose => "nose",
            LShoulder => "l_shoulder",
            RShoulder => "r_shoulder",
            LElbow => "l_elbow",
            RElbow => "r_elbow",
            LWrist => "l_wrist",
            RWrist => "r_wrist",
            LHip => "l_hip",
            RHip => "r_hip",
            LKnee => "l_knee",
            RKnee => "r_knee",
            LAnkle => "l_ankle",
            RAnkle => "r_ankle",
            LHeel => "l_heel",
            RHeel => "r_heel",
            LToe => "l_toe",
            RToe => "r_toe",
        }
    }
}

const BLAZEPOSE: [&str; 33] = [
    "nose",
    "left_eye_inner",
    "left_eye",
    "left_eye_outer",
    "right_eye_inner",
    "right_eye",
    "right_eye_outer",
    "left_ear",
    "right_ear",
    "mouth_left",
    "mouth_right",
    "left_shoulder",
    "right_shoulder",
    "left_elbow",
    "right_elbow",
    "left_wrist",
    "right_wrist",
    "left_pinky",
    "right_pinky",
    "left_index",
    "right_index",
    "left_thumb",
    "right_thumb",
    "left_hip",
    "right_hip",
    "left_knee",
    "right_knee",
    "left_ankle",
    "right_ankle",
    "left_heel",
    "right_heel",
    "left_foot_index",
    "right_foot_index",
];

const BODY_25: [&str; 25] = [
    "Nose",
    "Neck",
    "RShoulder",
    "RElbow",
    "RWrist",
    "LShoulder",
    "LElbow",
    "LWrist",
    "MidHip",
    "RHip",
    "RKnee",
    "RAnkle",
    "LHip",
    "LKnee",
    "LAnkle",
    "REye",
    "LEye",
    "REar",
    "LEar",
    "LBigToe",
    "LSmallToe",
    "LHeel",
    "RBigToe",
    "RSmallToe",
    "RHeel",
];

const HALPE_26: [&str; 26] = [
    "Nose",
    "LEye",
    "REye",
    "LEar",
    "REar",
    "LShoulder",
    "RShoulder",
    "LElbow",
    "RElbow",
    "LWrist",
    "RWrist",
    "LHip",
    "RHip",
    "LKnee",
    "RKnee",
    "LAnkle",
    "RAnkle",
    "Head",
    "Neck",
    "Hip",
    "LBigToe",
    "RBigToe",
    "LSmallToe",
    "RSmallToe",
    "LHeel",
    "RHeel",
];

const COCO_17: [&str; 17] = [
    "nose",
    "left_eye",
    "right_eye",
    "left_ear",
    "right_ear",
    "left_shoulder",
    "right_shoulder",
    "left_elbow",
    "right_elbow",
    "left_wrist",
    "right_wrist",
    "left_hip",
    "right_hip",
    "left_knee",
    "right_knee",
    "left_ankle",
    "right_ankle",
];

impl Skeleton {
    /// Every skeleton.
    pub const ALL: [Skeleton; 4] = [Skeleton::Blazepose, Skeleton::Body25, Skeleton::Halpe26, Skeleton::Coco17];

    /// The landmark names, in the format's own order.
    pub fn names(self) -> &'static [&'static str] {
        match self {
            Skeleton::Blazepose => &BLAZEPOSE,
            Skeleton::Body25 => &BODY_25,
            Skeleton::Halpe26 => &HALPE_26,
            Skeleton::Coco17 => &COCO_17,
        }
    }

    /// Number of landmarks.
    pub fn len(self) -> usize {
        self.names().len()
    }

    /// Never empty; for clippy's `len` convention.
    pub fn is_empty(self) -> bool {
        false
    }

    /// The name the format uses for the skeleton (`BLAZEPOSE`, `BODY_25`, ...).
    pub fn name(self) -> &'static str {
        match self {
            Skeleton::Blazepose => "BLAZEPOSE",
            Skeleton::Body25 => "BODY_25",
            Skeleton::Halpe26 => "HALPE_26",
            Skeleton::Coco17 => "COCO_17",
        }
    }

    /// Where a landmark is in this skeleton's point list, if it has it.
    pub fn index_of(self, l: Landmark) -> Option<usize> {
        use Landmark::*;
        let name = match (self, l) {
            (Skeleton::Blazepose, Nose) => "nose",
            (Skeleton::Blazepose, LShoulder) => "left_shoulder",
            (Skeleton::Blazepose, RShoulder) => "right_shoulder",
            (Skeleton::Blazepose, LElbow) => "left_elbow",
            (Skeleton::Blazepose, RElbow) => "right_elbow",
            (Skeleton::Blazepose, LWrist) => "left_wrist",
            (Skeleton::Blazepose, RWrist) => "right_wrist",
            (Skeleton::Blazepose, LHip) => "left_hip",
            (Skeleton::Blazepose, RHip) => "right_hip",
            (Skeleton::Blazepose, LKnee) => "left_knee",
            (Skeleton::Blazepose, RKnee) => "right_knee",
            (Skeleton::Blazepose, LAnkle) => "left_ankle",
            (Skeleton::Blazepose, RAnkle) => "right_ankle",
            (Skeleton::Blazepose, LHeel) => "left_heel",
            (Skeleton::Blazepose, RHeel) => "right_heel",
            (Skeleton::Blazepose, LToe) => "left_foot_index",
            (Skeleton::Blazepose, RToe) => "right_foot_index",
            (Skeleton::Coco17, Nose) => "nose",
            (Skeleton::Coco17, LShoulder) => "left_shoulder",
            (Skeleton::Coco17, RShoulder) => "right_shoulder",
            (Skeleton::Coco17, LElbow) => "left_elbow",
            (Skeleton::Coco17, RElbow) => "right_elbow",
            (Skeleton::Coco17, LWrist) => "left_wrist",
            (Skeleton::Coco17, RWrist) => "right_wrist",
            (Skeleton::Coco17, LHip) => "left_hip",
            (Skeleton::Coco17, RHip) => "right_hip",
            (Skeleton::Coco17, LKnee) => "left_knee",
            (Skeleton::Coco17, RKnee) => "right_knee",
            (Skeleton::Coco17, LAnkle) => "left_ankle",
            (Skeleton::Coco17, RAnkle) => "right_ankle",
            (Skeleton::Coco17, _) => return None,
            (Skeleton::Body25 | Skeleton::Halpe26, _) => match l {
                Nose => "Nose",
                LShoulder => "LShoulder",
                RShoulder => "RShoulder",
                LElbow => "LElbow",
                RElbow => "RElbow",
                LWrist => "LWrist",
                RWrist => "RWrist",
                LHip => "LHip",
                RHip => "RHip",
                LKnee => "LKnee",
                RKnee => "RKnee",
                LAnkle => "LAnkle",
                RAnkle => "RAnkle",
                LHeel => "LHeel",
                RHeel => "RHeel",
                LToe => "LBigToe",
                RToe => "RBigToe",
            },
        };
        self.names().iter().position(|n| *n == name)
    }

    /// The point index that mirrors point `i` (left <-> right) in this
    /// skeleton, by name (`left_`/`right_`, `L`/`R` prefixes); a midline
    /// point mirrors to itself.
    pub fn mirror_index(self, i: usize) -> usize {
        let names = self.names();
        let n = names[i];
        let swapped = if let Some(r) = n.strip_prefix("left_") {
            format!("right_{r}")
        } else if let Some(r) = n.strip_prefix("right_") {
            format!("left_{r}")
        } else if let Some(r) = n.strip_suffix("_left") {
            format!("{r}_right")
        } else if let Some(r) = n.strip_suffix("_right") {
            format!("{r}_left")
        } else if let Some(r) = n.strip_prefix('L').filter(|r| r.starts_with(char::is_uppercase)) {
            format!("R{r}")
        } else if let Some(r) = n.strip_prefix('R').filter(|r| r.starts_with(char::is_uppercase)) {
            format!("L{r}")
        } else {
            return i;
        };
        names.iter().position(|m| *m == swapped).unwrap_or(i)
    }
}

/// A skeleton name that is none of `BLAZEPOSE`, `BODY_25`, `HALPE_26`, `COCO_17`.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("unknown skeleton {0:?}: expected one of BLAZEPOSE, BODY_25, HALPE_26, COCO_17")]
pub struct UnknownSkeleton(pub String);

impl FromStr for Skeleton {
    type Err = UnknownSkeleton;
    fn from_str(s: &str) -> Result<Skeleton, UnknownSkeleton> {
        let norm = s.trim().to_ascii_uppercase().replace('-', "_");
        Skeleton::ALL.into_iter().find(|k| k.name() == norm).ok_or_else(|| UnknownSkeleton(s.to_string()))
    }
}

impl std::fmt::Display for Skeleton {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_mapped_landmark_exists_and_mirrors_to_its_mirror() {
        for s in Skeleton::ALL {
            for l in Landmark::ALL {
                if let Some(i) = s.index_of(l) {
                    assert!(i < s.len());
                    let m = s.index_of(l.mirror()).expect("a skeleton with one side has the other");
                    assert_eq!(s.mirror_index(i), m, "{s} {l:?}");
                }
            }
            for i in 0..s.len() {
                assert_eq!(s.mirror_index(s.mirror_index(i)), i, "{s} point {i} mirrors back");
            }
        }
    }

    #[test]
    fn feet_where_the_format_has_them() {
        for s in [Skeleton::Blazepose, Skeleton::Body25, Skeleton::Halpe26] {
            for l in [Landmark::LHeel, Landmark::RHeel, Landmark::LToe, Landmark::RToe] {
                assert!(s.index_of(l).is_some(), "{s} {l:?}");
            }
        }
        assert_eq!(Skeleton::Coco17.index_of(Landmark::LHeel), None);
        assert_eq!(Skeleton::Blazepose.index_of(Landmark::RToe), Some(32));
        assert_eq!(Skeleton::Halpe26.index_of(Landmark::LHeel), Some(24));
        assert!("body-25".parse::<Skeleton>().is_ok() && "openpose".parse::<Skeleton>().is_err());
    }
}
