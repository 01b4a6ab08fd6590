//! Reading keypoints: the keypoint CSV (`frame,time_s,name,x,y,z`, version 1)
//! and C3D files with named markers, with axis and unit conventions.
//!
//! The keypoint CSV has a header row naming at least the columns `frame`,
//! `name`, `x`, `y`, `z` (any order), and optionally `time_s`. One row per
//! keypoint per frame; names as in [`gaitrig_core::body::Keypoint::name`]; other
//! names are ignored. An empty `time_s` is taken as `frame / fps`.
//!
//! Conventions ([`Convention`]): the input's up axis (`--up`), its walking
//! direction (`--forward`; by default the pelvis's net horizontal travel when it
//! travels more than 0.5 m, i.e. overground, else the input's +x) and units
//! (`--units`). The world frame is x = forward, z = up, y = z × x (the
//! subject's left), metres.
//!
//! Bad rows never stop the reading: each becomes a [`GaitError`] in
//! [`Loaded::problems`] naming the file and frame, and the rest is kept.
//!
//! ```
//! use gaitrig_gait::input::{parse_keypoints_csv, Convention};
//! let csv = "frame,time_s,name,x,y,z\n0,0.0,l_heel,1,2,3\n1,,l_heel,1,2,NaN\n";
//! let conv = Convention { fps: Some(100.0), ..Convention::default() };
//! let l = parse_keypoints_csv(csv.as_bytes(), "t.csv".as_ref(), &conv).unwrap();
//! assert_eq!(l.trial.frames.len(), 2);
//! assert!((l.trial.frames[1].t - 0.01).abs() < 1e-12);
//! // The NaN is named with its frame and file (then: the keypoints never given).
//! assert_eq!(l.problems.len(), 2);
//! assert_eq!(l.problems[0].to_string(), "frame 1: keypoint l_heel is not finite, dropped: t.csv");
//! ```

use std::collections::BTreeMap;
use std::io::Read;
use std::path::Path;
use std::str::FromStr;

use nalgebra::{Point3, Rotation3, Vector3};

use crate::{GaitError, Keypoints, Trial, TrialFrame};
use gaitrig_core::body::Keypoint;

/// A signed coordinate axis of the input (`x`, `-y`, ...).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Axis {
    /// 0 = x, 1 = y, 2 = z.
    pub index: usize,
    /// True for the negative direction.
    pub negative: bool,
}

impl Axis {
    /// +x.
    pub const X: Axis = Axis { index: 0, negative: false };
    /// +y.
    pub const Y: Axis = Axis { index: 1, negative: false };
    /// +z.
    pub const Z: Axis = Axis { index: 2, negative: false };
    /// The unit vector.
    pub fn vector(self) -> Vector3<f64> {
        let mut v = Vector3::zeros();
        v[self.index] = if self.negative { -1.0 } else { 1.0 };
        v
    }
}

impl FromStr for Axis {
    type Err = String;
    fn from_str(s: &str) -> Result<Axis, String> {
        let t = s.trim().to_ascii_lowercase();
        let (neg, rest) = match t.strip_prefix('-') {
            Some(r) => (true, r),
            None => (false, t.strip_prefix('+').unwrap_or(&t)),
        };
        let index = match rest {
            "x" => 0,
            "y" => 1,
            "z" => 2,
            _ => return Err(format!("axis must be x, y, z, -x, -y or -z, not {s:?}")),
        };
        Ok(Axis { index, negative: neg })
    }
}

/// Length units of the input.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Units {
    /// Metres.
    M,
    /// Millimetres.
    Mm,
}

impl Units {
    /// Factor to metres.
    pub fn to_m(self) -> f64 {
        match self {
            Units::M => 1.0,
            Units::Mm => 1e-3,
        }
    }
}

impl FromStr for Units {
    type Err = String;
    fn from_str(s: &str) -> Result<Units, String> {
        match s.trim().to_ascii_lowercase().as_str() {
            "m" => Ok(Units::M),
            "mm" => Ok(Units::Mm),
            _ => Err(format!("units must be m or mm, not {s:?}")),
        }
    }
}

/// How the input's coordinates map to the world frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Convention {
    /// The input's up axis.
    pub up: Axis,
    /// The input's walking direction; `None` = automatic (see module docs).
    pub forward: Option<Axis>,
    /// Units; `None` = metres for CSV, the file's `POINT:UNITS` for C3D.
    pub units: Option<Units>,
    /// Frame rate; `None` = from the times (CSV) or the file (C3D).
    pub fps: Option<f64>,
}

impl Default for Convention {
    fn default() -> Self {
        Convention { up: Axis::Z, forward: None, units: None, fps: None }
    }
}

/// A trial and the problems met while reading it.
#[derive(Debug)]
pub struct Loaded {
    /// The trial, in the world frame.
    pub trial: Trial,
    /// Non-fatal problems, each naming the file and frame.
    pub problems: Vec<GaitError>,
    /// How input coordinates were put in the world frame (apply the same to meshes).
    pub to_world: WorldTransform,
}

/// Input coordinates to world: `rotation * (p * scale)`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct WorldTransform {
    /// Axis change.
    pub rotation: Rotation3<f64>,
    /// Units to metres.
    pub scale: f64,
}

impl WorldTransform {
    /// Applies the transform to an input point.
    pub fn apply(&self, p: &Point3<f64>) -> Point3<f64> {
        Point3::from(self.rotation * (p.coords * self.scale))
    }
}

/// Reads a keypoint CSV file.
pub fn read_keypoints_csv(path: &Path, conv: &Convention) -> Result<Loaded, GaitError> {
    let f = std::fs::File::open(path).map_err(|source| GaitError::Io { action: "read", source, path: path.into() })?;
    parse_keypoints_csv(std::io::BufReader::new(f), path, conv)
}

struct RawFrame {
    t: Option<f64>,
    kp: Keypoints,
}

/// Parses keypoint CSV text; `path` is used in messages. The rows are read
/// by the project's one keypoint CSV reader, [`gaitrig_core::csvfile::read_keypoint_rows`].
pub fn parse_keypoints_csv<R: Read>(reader: R, path: &Path, conv: &Convention) -> Result<Loaded, GaitError> {
    use gaitrig_core::csvfile::{RowProblem, read_keypoint_rows};
    let read = read_keypoint_rows(reader).map_err(|e| GaitError::Csv {
        line: 1,
        message: e.to_string(),
        path: path.into(),
    })?;
    let scale = conv.units.unwrap_or(Units::M).to_m();
    let mut problems: Vec<GaitError> = read
        .problems
        .iter()
        .map(|p| match p {
            RowProblem::Csv { line, message } => {
                GaitError::Csv { line: *line, message: message.clone(), path: path.into() }
            }
            RowProblem::Frame { line, value } => GaitError::Csv {
                line: *line,
                message: format!("frame {value:?} is not a non-negative integer, row skipped"),
                path: path.into(),
            },
            RowProblem::Time { line, frame, value } => GaitError::Csv {
                line: *line,
                message: format!("frame {frame}: time_s {value:?} is not a number, row skipped"),
                path: path.into(),
            },
        })
        .collect();
    let mut frames: BTreeMap<u64, RawFrame> = BTreeMap::new();
    let mut order: Vec<u64> = Vec::new();
    for row in &read.rows {
        let (frame, k, t) = (row.frame, row.keypoint, row.t);
        let entry = frames.entry(frame).or_insert_with(|| {
            order.push(frame);
            RawFrame { t, kp: [None; 11] }
        });
        if entry.t.is_none() {
            entry.t = t;
        }
        let Some(xyz) = row.xyz else {
            problems.push(GaitError::NonFinite { frame, name: k.name().into(), path: path.into() });
            continue;
        };
        if entry.kp[k.index()].is_some() {
            problems.push(GaitError::DuplicateFrame { frame, path: path.into() });
            continue;
        }
        entry.kp[k.index()] = Some(Point3::new(xyz[0] * scale, xyz[1] * scale, xyz[2] * scale));
    }
    if frames.is_empty() {
        return Err(GaitError::Unusable { message: "no keypoint rows".into(), path: path.into() });
    }
    // Frame rate.
    let fps = match conv.fps {
        Some(f) if f > 0.0 && f.is_finite() => f,
        _ => estimate_fps(&frames).ok_or_else(|| GaitError::Unusable {
            message: "cannot tell the frame rate: give --fps or a time_s column".into(),
            path: path.into(),
        })?,
    };
    // Times in file order: report unsorted ones.
    let mut prev: Option<f64> = None;
    for &fr in &order {
        let t = frames.get(&fr).and_then(|f| f.t).unwrap_or(fr as f64 / fps);
        if let Some(p) = prev
            && t < p
        {
            problems.push(GaitError::UnsortedTime { frame: fr, t, previous: p, path: path.into() });
        }
        prev = Some(t);
    }
    let raw: Vec<TrialFrame> = frames
        .into_iter()
        .map(|(frame, r)| TrialFrame { frame, t: r.t.unwrap_or(frame as f64 / fps), keypoints: r.kp })
        .collect();
    finish(raw, fps, conv, path, problems, scale)
}

fn estimate_fps(frames: &BTreeMap<u64, RawFrame>) -> Option<f64> {
    // The slope of frame number over time between the first and last timed
    // frames (the rounding of time_s then hardly matters), checked against
    // the median step so that a single bad time does not set the rate.
    let pts: Vec<(u64, f64)> = frames.iter().filter_map(|(&f, r)| r.t.map(|t| (f, t))).collect();
    let mut rates: Vec<f64> = pts
        .windows(2)
        .filter_map(|w| {
            let df = w[1].0.checked_sub(w[0].0)? as f64;
            let dt = w[1].1 - w[0].1;
            (dt > 0.0).then_some(df / dt)
        })
        .collect();
    if rates.is_empty() {
        return None;
    }
    rates.sort_by(f64::total_cmp);
    let median = rates[rates.len() / 2];
    let (a, b) = (pts.first()?, pts.last()?);
    let span = (b.0 - a.0) as f64 / (b.1 - a.1);
    Some(if span.is_finite() && (span / median - 1.0).abs() < 0.01 { span } else { median })
}

/// Common tail of the readers: axes, sorting, gaps, missing keypoints.
fn finish(
    mut raw: Vec<TrialFrame>,
    fps: f64,
    conv: &Convention,
    path: &Path,
    mut problems: Vec<GaitError>,
    scale: f64,
) -> Result<Loaded, GaitError> {
    let rot = world_rotation(&raw, conv, path)?;
    for f in &mut raw {
        for p in f.keypoints.iter_mut().flatten() {
            *p = Point3::from(rot * p.coords);
        }
    }
    // Duplicate times (after frame-number dedup) are reported by Trial::new's dedup.
    let n_before = raw.len();
    let mut times: Vec<(f64, u64)> = raw.iter().map(|f| (f.t, f.frame)).collect();
    times.sort_by(|a, b| a.0.total_cmp(&b.0));
    for w in times.windows(2) {
        if w[0].0 == w[1].0 {
            problems.push(GaitError::DuplicateFrame { frame: w[1].1, path: path.into() });
        }
    }
    let trial = Trial::new(fps, raw);
    debug_assert!(trial.frames.len() <= n_before);
    // Gaps in frame numbers (in time order).
    for w in trial.frames.windows(2) {
        if w[1].frame > w[0].frame + 1 {
            problems.push(GaitError::MissingFrames {
                first: w[0].frame + 1,
                last: w[1].frame - 1,
                count: w[1].frame - w[0].frame - 1,
                path: path.into(),
            });
        }
    }
    // Keypoints present somewhere but missing in a frame (unless already
    // reported as not finite).
    let nonfinite: std::collections::HashSet<(u64, String)> = problems
        .iter()
        .filter_map(|p| match p {
            GaitError::NonFinite { frame, name, .. } => Some((*frame, name.clone())),
            _ => None,
        })
        .collect();
    let mut absent = Vec::new();
    for k in Keypoint::ALL {
        if k == Keypoint::Pelvis {
            continue;
        }
        if trial.frames.iter().any(|f| f.kp(k).is_some()) {
            for f in &trial.frames {
                if f.kp(k).is_none() && !nonfinite.contains(&(f.frame, k.name().to_string())) {
                    problems.push(GaitError::MissingKeypoint { frame: f.frame, name: k.name(), path: path.into() });
                }
            }
        } else {
            absent.push(k.name());
        }
    }
    if !absent.is_empty() {
        problems.push(GaitError::Unusable {
            message: format!("keypoints absent from every frame: {}", absent.join(", ")),
            path: path.into(),
        });
    }
    Ok(Loaded { trial, problems, to_world: WorldTransform { rotation: rot, scale } })
}

/// The rotation from input coordinates to the world frame.
fn world_rotation(raw: &[TrialFrame], conv: &Convention, path: &Path) -> Result<Rotation3<f64>, GaitError> {
    let up = conv.up.vector();
    let fwd = match conv.forward {
        Some(a) => {
            if a.index == conv.up.index {
                return Err(GaitError::Unusable {
                    message: "--forward must differ from --up".into(),
                    path: path.into(),
                });
            }
            a.vector()
        }
        None => {
            let pel = |f: &TrialFrame| {
                f.kp(Keypoint::Pelvis)
                    .or_else(|| Some(nalgebra::center(&f.kp(Keypoint::LHip)?, &f.kp(Keypoint::RHip)?)))
            };
            let first = raw.iter().find_map(pel);
            let last = raw.iter().rev().find_map(pel);
            let d = match (first, last) {
                (Some(a), Some(b)) => b - a,
                _ => Vector3::zeros(),
            };
            let h = d - up * d.dot(&up);
            if h.norm() > 0.5 {
                h.normalize()
            } else {
                // Treadmill: the input's first axis that is not up.
                if conv.up.index == 0 { Vector3::y() } else { Vector3::x() }
            }
        }
    };
    let left = up.cross(&fwd);
    // Rows of the rotation are the world axes in input coordinates.
    let m = nalgebra::Matrix3::from_rows(&[fwd.transpose(), left.transpose(), up.transpose()]);
    Ok(Rotation3::from_matrix_unchecked(m))
}

/// Marker-name aliases accepted from a C3D, per keypoint (case-insensitive):
/// our CSV names, then common Plug-in Gait / CGM labels.
pub fn c3d_aliases(k: Keypoint) -> &'static [&'static str] {
    match k {
        Keypoint::Pelvis => &["pelvis", "SACR", "PELVIS_CENTRE", "PelvisCenter"],
        Keypoint::LHip => &["l_hip", "LHJC", "LHIP", "left_hip"],
        Keypoint::RHip => &["r_hip", "RHJC", "RHIP", "right_hip"],
        Keypoint::LKnee => &["l_knee", "LKJC", "LKNE", "left_knee"],
        Keypoint::RKnee => &["r_knee", "RKJC", "RKNE", "right_knee"],
        Keypoint::LAnkle => &["l_ankle", "LAJC", "LANK", "left_ankle"],
        Keypoint::RAnkle => &["r_ankle", "RAJC", "RANK", "right_ankle"],
        Keypoint::LHeel => &["l_heel", "LHEE", "left_heel"],
        Keypoint::RHeel => &["r_heel", "RHEE", "right_heel"],
        Keypoint::LToe => &["l_toe", "LTOE", "left_toe"],
        Keypoint::RToe => &["r_toe", "RTOE", "right_toe"],
    }
}

/// Reads the named markers of a C3D file (via the `c3dio` crate).
///
/// Markers are matched by [`c3d_aliases`]; a point with a negative residual
/// is missing. Units come from `POINT:UNITS` unless the convention says.
pub fn read_c3d(path: &Path, conv: &Convention) -> Result<Loaded, GaitError> {
    let bytes = std::fs::read(path).map_err(|source| GaitError::Io { action: "read", source, path: path.into() })?;
    // c3dio indexes into the file without checking every offset: contain a
    // malformed file's panic and report it as an error on that file.
    let parsed = std::panic::catch_unwind(|| c3dio::C3d::from_bytes(&bytes).map_err(|e| format!("{e:?}")));
    let c3d = match parsed {
        Ok(Ok(c)) => c,
        Ok(Err(e)) => {
            return Err(GaitError::C3d { message: format!("unreadable ({e})"), path: path.into() });
        }
        Err(_) => {
            return Err(GaitError::C3d { message: "malformed file (parser aborted)".into(), path: path.into() });
        }
    };
    let pts = &c3d.points;
    let units: String = pts.units.iter().collect::<String>().trim().trim_matches('\0').to_ascii_lowercase();
    let scale = match conv.units {
        Some(u) => u.to_m(),
        None if units == "m" => 1.0,
        None if units == "cm" => 1e-2,
        None => 1e-3,
    };
    let fps = match conv.fps {
        Some(f) if f > 0.0 => f,
        _ => f64::from(pts.frame_rate),
    };
    if fps <= 0.0 || !fps.is_finite() {
        return Err(GaitError::C3d { message: "POINT:RATE missing or zero; give --fps".into(), path: path.into() });
    }
    let mut cols: [Option<usize>; 11] = [None; 11];
    for k in Keypoint::ALL {
        cols[k.index()] =
            c3d_aliases(k).iter().find_map(|a| pts.labels.iter().position(|l| l.trim().eq_ignore_ascii_case(a)));
    }
    if cols.iter().all(Option::is_none) {
        return Err(GaitError::C3d {
            message: format!("no known marker labels (have: {})", pts.labels.join(", ")),
            path: path.into(),
        });
    }
    let mut problems = Vec::new();
    let first = u64::from(pts.first_frame);
    let mut raw = Vec::with_capacity(pts.rows());
    for r in 0..pts.rows() {
        let frame = first + r as u64;
        let mut kp: Keypoints = [None; 11];
        for k in Keypoint::ALL {
            let Some(c) = cols[k.index()] else { continue };
            let Some(mp) = pts.get(r, c) else { continue };
            let p = mp.point.map(f64::from);
            if mp.residual < 0.0 {
                continue;
            }
            if p.iter().any(|v| !v.is_finite()) {
                problems.push(GaitError::NonFinite { frame, name: k.name().into(), path: path.into() });
                continue;
            }
            kp[k.index()] = Some(Point3::new(p[0], p[1], p[2]) * scale);
        }
        raw.push(TrialFrame { frame, t: r as f64 / fps, keypoints: kp });
    }
    finish(raw, fps, conv, path, problems, scale)
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn axes_and_units() {
        // y up, walking along -z in mm.
        let csv = "frame,time_s,name,x,y,z\n0,0,pelvis,0,900,0\n1,0.01,pelvis,0,900,-10\n";
        let conv = Convention { up: Axis::Y, forward: Some("-z".parse().unwrap()), units: Some(Units::Mm), fps: None };
        let l = parse_keypoints_csv(csv.as_bytes(), "a.csv".as_ref(), &conv).unwrap();
        let p = l.trial.frames[1].kp(Keypoint::Pelvis).unwrap();
        assert!((p - Point3::new(0.01, 0.0, 0.9)).norm() < 1e-12, "{p}");
        assert!((l.trial.fps - 100.0).abs() < 1e-9);
    }

    #[test]
    fn unsorted_missing_and_duplicates_are_reported_and_kept() {
        let csv = "frame,time_s,name,x,y,z\n2,0.2,l_heel,2,0,0\n0,0.0,l_heel,0,0,0\n0,0.0,l_heel,9,9,9\n5,0.5,l_heel,5,0,0\nx,1,l_heel,1,1,1\n";
        let l = parse_keypoints_csv(csv.as_bytes(), "b.csv".as_ref(), &Convention::default()).unwrap();
        let t: Vec<f64> = l.trial.times();
        assert_eq!(t, vec![0.0, 0.2, 0.5]);
        let msgs: Vec<String> = l.problems.iter().map(|p| p.to_string()).collect();
        assert!(msgs.iter().any(|m| m.contains("frame 0: time 0 s is earlier") && m.ends_with("b.csv")), "{msgs:?}");
        assert!(msgs.iter().any(|m| m.contains("frame 0: duplicate")), "{msgs:?}");
        assert!(msgs.iter().any(|m| m.contains("frames 1..=1 missing")), "{msgs:?}");
        assert!(msgs.iter().any(|m| m.contains("frames 3..=4 missing")), "{msgs:?}");
        assert!(msgs.iter().any(|m| m.contains("line 6")), "{msgs:?}");
        // first copy kept
        assert_eq!(l.trial.frames[0].kp(Keypoint::LHeel), Some(Point3::origin()));
    }

    #[test]
    fn missing_column_is_an_error_naming_the_file() {
        let e =
            parse_keypoints_csv("frame,name,x,y\n".as_bytes(), "c.csv".as_ref(), &Convention::default()).unwrap_err();
        assert!(e.to_string().contains("\"z\"") && e.to_string().ends_with("c.csv"), "{e}");
    }
}
