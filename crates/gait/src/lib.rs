//! Gait analysis: footprints, gait events and phases, sagittal joint angles,
//! normalised cycles against a normative band, spatio-temporal parameters,
//! and the standard result files (JSON, CSV, C3D, OpenSim `.mot`, SVG/PNG).
//!
//! This is the paper's section III (the GAMA 3D Blender add-on) and V-C/V-D
//! (Fig. 15 and 16), plus the spatio-temporal parameters the paper left for
//! future work (SYSTEM.md section 6).
//!
//! # Pipeline
//! 1. [`input`] reads a keypoint CSV (`frame,time_s,name,x,y,z`) or a C3D with
//!    named markers into a [`Trial`], converting axes and units to the world
//!    frame (z up, floor z = 0, x walking direction, metres). Bad rows (NaN,
//!    unknown frames, unsorted times, duplicate frames) are reported as
//!    [`GaitError`] values that name the file and frame; the rest is kept.
//! 2. [`footprint`] cuts each foot's sole out of each frame's mesh (the foot
//!    is told apart by the heel, ankle and toe keypoints) and measures its
//!    contact area in cm² and as % of the foot's full contact.
//! 3. [`events`] finds IC, FF, HR and TO per foot from the footprint curves
//!    (or, without meshes, IC and TO from the keypoints by four published
//!    methods and a rule that combines them, [`events::kinematic`]), CIC
//!    from the other foot and FA from the ankles passing, and derives the
//!    six phases LR, MS, TS, PS, IS, SW.
//! 4. [`angles`] computes sagittal hip flexion, knee flexion and ankle
//!    dorsiflexion per frame with clinical signs; [`cycles`] cuts them into
//!    IC..IC cycles normalised to 0-100 % with mean and SD per side, against a
//!    [`normative`] band.
//! 5. [`params`] computes cadence, stride/step time, stance/swing/double
//!    support %, step and stride length (treadmill belt speed given or
//!    estimated), step width and the left/right symmetry index.
//! 6. [`report`] writes `gait.json` (format [`report::GAIT_JSON_VERSION`]),
//!    `footprint.csv`, `angles.csv`, `cycles.csv`, plots, `gait.c3d` ([`c3d`])
//!    and `angles.mot`.
//!
//! Upstream of the analysis, [`ara`] runs an avatar-reconstruction program per
//! keyframe (an external command following a documented recipe, or the built-in
//! synthetic actor), retries a failed job once and reports it, and stages the
//! returned meshes and keypoints as the inputs above; [`meshes`] reads a mesh
//! directory (PLY/OBJ per frame).
//!
//! Invariants: a [`Trial`]'s frames are sorted by strictly increasing time;
//! every event time lies inside the trial; cycle curves have
//! [`cycles::CYCLE_POINTS`] samples at 0, 1, ..., 100 %.
//!
//! ```
//! use gaitrig_gait::{angles, Trial, TrialFrame};
//! use gaitrig_core::body::{Keypoint, Side};
//! use nalgebra::Point3;
//! // A standing subject: straight legs, flat feet -> all angles zero.
//! let mut kp = [None; 11];
//! for (k, p) in [
//!     (Keypoint::Pelvis, [0.0, 0.0, 0.95]),
//!     (Keypoint::LHip, [0.0, 0.1, 0.9]), (Keypoint::LKnee, [0.0, 0.1, 0.5]),
//!     (Keypoint::LAnkle, [0.0, 0.1, 0.08]), (Keypoint::LHeel, [-0.05, 0.1, 0.0]),
//!     (Keypoint::LToe, [0.2, 0.1, 0.0]),
//! ] {
//!     kp[k.index()] = Some(Point3::new(p[0], p[1], p[2]));
//! }
//! let trial = Trial::new(60.0, vec![TrialFrame { frame: 0, t: 0.0, keypoints: kp }]);
//! let a = angles::joint_angles(&trial.frames[0].keypoints, Side::Left, &angles::Sagittal::default()).unwrap();
//! assert!(a.hip_flexion_deg.abs() < 1e-9 && a.knee_flexion_deg.abs() < 1e-9);
//! assert!(a.ankle_dorsiflexion_deg.abs() < 1e-9);
//! ```

pub mod angles;
pub mod ara;
pub mod c3d;
pub mod cycles;
pub mod events;
pub mod footprint;
pub mod input;
pub mod meshes;
pub mod normative;
pub mod params;
pub mod plots;
pub mod report;

use nalgebra::Point3;
use std::path::PathBuf;

use gaitrig_core::body::{Keypoint, Side};

/// Errors and input problems of the gait analysis.
///
/// The per-frame variants are also used as non-fatal *problems*: the
/// analysis collects them, skips the bad datum and goes on.
#[derive(Debug, thiserror::Error)]
pub enum GaitError {
    /// A file could not be read or written.
    #[error("cannot {action}: {source}: {path}")]
    Io {
        /// What was being done ("read", "write", "create directory").
        action: &'static str,
        /// The I/O error.
        source: std::io::Error,
        /// The file.
        path: PathBuf,
    },
    /// A CSV row could not be parsed.
    #[error("line {line}: {message}: {path}")]
    Csv {
        /// 1-based line number.
        line: u64,
        /// What is wrong.
        message: String,
        /// The file.
        path: PathBuf,
    },
    /// The CSV reader could not read a record (or the header row).
    #[error("line {line}: {source}: {path}")]
    CsvRead {
        /// 1-based line number.
        line: u64,
        /// The CSV reader's error.
        source: std::sync::Arc<csv::Error>,
        /// The file.
        path: PathBuf,
    },
    /// A keypoint CSV's header cannot be used.
    #[error("{source}: {path}")]
    KeypointHeader {
        /// What is wrong with it.
        source: gaitrig_core::csvfile::CsvFileError,
        /// The file.
        path: PathBuf,
    },
    /// A keypoint value is not finite.
    #[error("frame {frame}: keypoint {name} is not finite, dropped: {path}")]
    NonFinite {
        /// Frame number.
        frame: u64,
        /// Keypoint name.
        name: String,
        /// The file.
        path: PathBuf,
    },
    /// Frames are not in time order; they were sorted.
    #[error("frame {frame}: time {t} s is earlier than the previous row's {previous} s; rows sorted by time: {path}")]
    UnsortedTime {
        /// Frame number.
        frame: u64,
        /// Its time.
        t: f64,
        /// The previous row's time.
        previous: f64,
        /// The file.
        path: PathBuf,
    },
    /// The same frame number (or the same time) appears twice; the first was kept.
    #[error("frame {frame}: duplicate frame or time, later copy dropped: {path}")]
    DuplicateFrame {
        /// Frame number.
        frame: u64,
        /// The file.
        path: PathBuf,
    },
    /// Frame numbers jump: frames are missing from the sequence.
    #[error("frames {first}..={last} missing ({count} frames), analysis interpolates across the gap: {path}")]
    MissingFrames {
        /// First missing frame.
        first: u64,
        /// Last missing frame.
        last: u64,
        /// How many.
        count: u64,
        /// The file or directory.
        path: PathBuf,
    },
    /// A frame lacks keypoints that a computation needs.
    #[error("frame {frame}: keypoint {} missing: {path}", keypoint.name())]
    MissingKeypoint {
        /// Frame number.
        frame: u64,
        /// The keypoint.
        keypoint: Keypoint,
        /// The file.
        path: PathBuf,
    },
    /// A mesh could not be read (the reader's error names the file).
    #[error("frame {frame}: mesh unreadable, frame skipped: {source}")]
    BadMesh {
        /// Frame number.
        frame: u64,
        /// The reader's error.
        source: gaitrig_mesh::io::MeshIoError,
    },
    /// A mesh of a frame that the keypoints do not have: the mesh is not used.
    #[error("frame {frame}: no keypoints for this mesh, mesh not used: {path}")]
    UnmatchedMesh {
        /// Frame number.
        frame: u64,
        /// The mesh file.
        path: PathBuf,
    },
    /// A mesh has no surface near a foot's keypoints.
    #[error("frame {frame}: mesh has no {} foot near the keypoints, footprint unknown for that frame: {path}", side.name())]
    NoFoot {
        /// Frame number.
        frame: u64,
        /// The foot.
        side: Side,
        /// The mesh file.
        path: PathBuf,
    },
    /// The trial is unusable as a whole.
    #[error("{message}: {path}")]
    Unusable {
        /// What is wrong.
        message: String,
        /// The input.
        path: PathBuf,
    },
    /// A C3D file cannot be written: the trial does not fit the format.
    #[error("C3D: {source}: {path}")]
    C3dWrite {
        /// What does not fit.
        source: c3d::C3dWriteError,
        /// The file.
        path: PathBuf,
    },
    /// A JSON document could not be produced.
    #[error("cannot encode JSON: {source}: {path}")]
    Json {
        /// The encoder's error.
        source: serde_json::Error,
        /// The output file.
        path: PathBuf,
    },
    /// A normative data file is not CSV.
    #[error("normative data, {what}: {source}: {path}")]
    NormativeCsv {
        /// Where: "header" or "row N".
        what: String,
        /// The CSV reader's error.
        source: csv::Error,
        /// The file (or `<built-in ...>`).
        path: PathBuf,
    },
    /// The C3D parser refused a file.
    #[error("C3D unreadable: {source}: {path}")]
    C3dRead {
        /// The parser's error.
        source: Box<c3dio::C3dParseError>,
        /// The file.
        path: PathBuf,
    },
    /// A C3D file is malformed or unsupported.
    #[error("C3D: {message}: {path}")]
    C3d {
        /// What is wrong.
        message: String,
        /// The file.
        path: PathBuf,
    },
    /// A normative data file is malformed.
    #[error("normative data, {message}: {path}")]
    Normative {
        /// What is wrong.
        message: String,
        /// The file (or `<built-in ...>`).
        path: PathBuf,
    },
    /// Plotting failed.
    #[error("plot failed: {source}: {path}")]
    Plot {
        /// The plotting backend's error.
        source: Box<dyn std::error::Error + Send + Sync>,
        /// The output file.
        path: PathBuf,
    },
}

/// Keypoints of one frame, indexed by [`Keypoint::index`]; `None` where missing.
pub type Keypoints = [Option<Point3<f64>>; 11];

/// One frame of a trial.
#[derive(Debug, Clone, PartialEq)]
pub struct TrialFrame {
    /// The frame number as given in the input.
    pub frame: u64,
    /// Time in seconds.
    pub t: f64,
    /// Keypoints in the world frame, metres.
    pub keypoints: Keypoints,
}

impl TrialFrame {
    /// A keypoint, if present.
    pub fn kp(&self, k: Keypoint) -> Option<Point3<f64>> {
        self.keypoints[k.index()]
    }
}

/// A sequence of keypoint frames in the world frame, sorted by time.
#[derive(Debug, Clone, PartialEq)]
pub struct Trial {
    /// Nominal frame rate (Hz).
    pub fps: f64,
    /// Frames, strictly increasing in time.
    pub frames: Vec<TrialFrame>,
}

impl Trial {
    /// Builds a trial; frames are sorted by time (stable) and later copies of an
    /// equal time dropped. A missing pelvis is filled in from the hips' midpoint.
    pub fn new(fps: f64, mut frames: Vec<TrialFrame>) -> Trial {
        frames.sort_by(|a, b| a.t.total_cmp(&b.t));
        frames.dedup_by(|b, a| b.t == a.t);
        for f in &mut frames {
            if f.keypoints[Keypoint::Pelvis.index()].is_none()
                && let (Some(l), Some(r)) = (f.kp(Keypoint::LHip), f.kp(Keypoint::RHip))
            {
                f.keypoints[Keypoint::Pelvis.index()] = Some(nalgebra::center(&l, &r));
            }
        }
        Trial { fps, frames }
    }

    /// Frame times.
    pub fn times(&self) -> Vec<f64> {
        self.frames.iter().map(|f| f.t).collect()
    }

    /// Duration from the first to the last frame.
    pub fn duration(&self) -> f64 {
        match (self.frames.first(), self.frames.last()) {
            (Some(a), Some(b)) => b.t - a.t,
            _ => 0.0,
        }
    }

    /// The series of one keypoint coordinate-wise (`None` where missing).
    pub fn series(&self, k: Keypoint) -> Vec<Option<Point3<f64>>> {
        self.frames.iter().map(|f| f.kp(k)).collect()
    }
}

/// Linear interpolation of a sampled signal `(t[i], y[i])` at time `x`
/// (`None` outside the range or when a neighbour is missing).
pub fn interp(t: &[f64], y: &[Option<f64>], x: f64) -> Option<f64> {
    if t.is_empty() || x < t[0] || x > t[t.len() - 1] {
        return None;
    }
    let i = t.partition_point(|&v| v <= x);
    if i == 0 {
        return y[0];
    }
    if i >= t.len() {
        return y[t.len() - 1];
    }
    let (t0, t1) = (t[i - 1], t[i]);
    match (y[i - 1], y[i]) {
        (Some(a), Some(b)) => {
            let w = if t1 > t0 { (x - t0) / (t1 - t0) } else { 0.0 };
            Some(a + (b - a) * w)
        }
        (Some(a), None) if x == t0 => Some(a),
        _ => None,
    }
}

/// Linear interpolation over the nearest *present* samples on either side,
/// bridging gaps (missing frames, dropped keypoints).
pub fn interp_gappy(t: &[f64], y: &[Option<f64>], x: f64) -> Option<f64> {
    if t.is_empty() || x < t[0] || x > t[t.len() - 1] {
        return None;
    }
    let i = t.partition_point(|&v| v <= x);
    let before = (0..i).rev().find(|&j| y[j].is_some());
    let after = (i.saturating_sub(1)..t.len()).find(|&j| y[j].is_some() && t[j] >= x);
    match (before, after) {
        (Some(a), Some(b)) if a == b => y[a],
        (Some(a), Some(b)) => {
            let (ya, yb) = (y[a]?, y[b]?);
            let w = (x - t[a]) / (t[b] - t[a]);
            Some(ya + (yb - ya) * w)
        }
        _ => None,
    }
}
