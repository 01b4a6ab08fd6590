//! C3D export (the biomechanics standard; <https://www.c3d.org>), Intel
//! little-endian, floating-point data.
//!
//! Written content:
//! - `POINT`: the keypoints (labels as in the CSV, millimetres, world frame
//!   z up, x forward) and the angles `LHipAngles`, `LKneeAngles`,
//!   `LAnkleAngles`, `RHipAngles`, `RKneeAngles`, `RAnkleAngles` (degrees;
//!   X = sagittal flexion / dorsiflexion with clinical signs, Y = Z = 0 since
//!   only the sagittal plane is measured), listed in `POINT:ANGLES` with
//!   `POINT:ANGLE_UNITS = deg`. A missing value has residual -1 (invalid).
//! - `EVENT`: "Foot Strike" (IC) and "Foot Off" (TO) with contexts "Left" /
//!   "Right"; `EVENT:TIMES` holds (minutes, seconds) from the first frame, so
//!   that C3D frame = 1 + seconds × rate. FF, HR, CIC and FA are in `gait.json`.
//! - `TRIAL:ACTUAL_START_FIELD/ACTUAL_END_FIELD`, `ANALOG:USED = 0`,
//!   `MANUFACTURER`.
//!
//! The format is versioned by the C3D standard itself; the parameter section
//! carries `MANUFACTURER:VERSION_LABEL` = this crate's version.
//!
//! ```
//! use gaitrig_gait::c3d::{C3dEvent, C3dEventKind, C3dWriter};
//! use gaitrig_core::body::Side;
//! let mut w = C3dWriter::new(100.0, 2);
//! w.add_point("l_heel", "keypoint", vec![Some([1.0, 2.0, 3.0]), None]);
//! w.add_event(C3dEvent { kind: C3dEventKind::FootStrike, side: Side::Left, time_s: 0.01 });
//! let bytes = w.to_bytes().unwrap();
//! assert_eq!(bytes.len() % 512, 0);
//! assert_eq!(bytes[1], 0x50);
//! ```

use std::path::Path;

use crate::GaitError;
use gaitrig_core::body::Side;

/// Why a trial does not fit a C3D file.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum C3dWriteError {
    /// The header counts frames in 16 bits.
    #[error("{0} frames: more than a C3D header can hold (65535)")]
    TooManyFrames(usize),
    /// The header counts points in 16 bits.
    #[error("{0} points: more than a C3D header can hold (65535)")]
    TooManyPoints(usize),
    /// A point has another number of frames than the file.
    #[error("point {label} has {found} frames, expected {expected}")]
    PointFrames {
        /// The point's label.
        label: String,
        /// Its frames.
        found: usize,
        /// The file's.
        expected: usize,
    },
    /// A parameter is larger than its record can hold.
    #[error("parameter {group}:{name} too large for C3D")]
    ParameterTooLarge {
        /// Its group.
        group: &'static str,
        /// Its name.
        name: &'static str,
    },
    /// The parameter section needs more than 255 blocks.
    #[error("parameter section too large ({blocks} blocks of 512 bytes, at most 255)")]
    ParametersTooLarge {
        /// Blocks needed.
        blocks: usize,
    },
}

/// The events a C3D file carries (`EVENT:LABELS`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum C3dEventKind {
    /// "Foot Strike": initial contact (IC).
    FootStrike,
    /// "Foot Off": toe off (TO).
    FootOff,
}

impl C3dEventKind {
    /// The C3D label.
    pub fn label(self) -> &'static str {
        match self {
            C3dEventKind::FootStrike => "Foot Strike",
            C3dEventKind::FootOff => "Foot Off",
        }
    }
    fn description(self) -> &'static str {
        match self {
            C3dEventKind::FootStrike => "Initial contact",
            C3dEventKind::FootOff => "Toe off",
        }
    }
    /// `EVENT:ICON_IDS`.
    fn icon(self) -> i16 {
        match self {
            C3dEventKind::FootStrike => 1,
            C3dEventKind::FootOff => 2,
        }
    }
}

/// One event for the `EVENT` group.
#[derive(Debug, Clone, PartialEq)]
pub struct C3dEvent {
    /// Which event.
    pub kind: C3dEventKind,
    /// The foot (`EVENT:CONTEXTS` "Left" or "Right").
    pub side: Side,
    /// Seconds from the first frame.
    pub time_s: f64,
}

#[derive(Debug, Clone)]
struct Point {
    label: String,
    description: String,
    data: Vec<Option<[f64; 3]>>,
    angle: bool,
}

/// Builds a C3D file in memory.
#[derive(Debug, Clone)]
pub struct C3dWriter {
    rate: f64,
    frames: usize,
    points: Vec<Point>,
    events: Vec<C3dEvent>,
}

enum Data {
    Int(Vec<i16>),
    Float(Vec<f32>),
    /// Strings padded to a common length: dims [len, count].
    Strings(Vec<String>),
}

struct Param {
    name: &'static str,
    desc: &'static str,
    dims: Vec<u8>,
    data: Data,
}

fn p_int(name: &'static str, desc: &'static str, v: Vec<i16>, dims: Vec<u8>) -> Param {
    Param { name, desc, dims, data: Data::Int(v) }
}
fn p_float(name: &'static str, desc: &'static str, v: Vec<f32>, dims: Vec<u8>) -> Param {
    Param { name, desc, dims, data: Data::Float(v) }
}
fn p_strings(name: &'static str, desc: &'static str, v: Vec<String>) -> Param {
    Param { name, desc, dims: Vec::new(), data: Data::Strings(v) }
}

impl C3dWriter {
    /// A writer for `frames` frames at `rate` Hz.
    pub fn new(rate: f64, frames: usize) -> C3dWriter {
        C3dWriter { rate, frames, points: Vec::new(), events: Vec::new() }
    }

    /// Adds a point (a marker) with one value per frame (millimetres).
    pub fn add_point(&mut self, label: &str, description: &str, data: Vec<Option<[f64; 3]>>) {
        self.points.push(Point { label: label.into(), description: description.into(), data, angle: false });
    }

    /// Adds an angle "point" (degrees), listed in `POINT:ANGLES`.
    pub fn add_angle(&mut self, label: &str, description: &str, data: Vec<Option<[f64; 3]>>) {
        self.points.push(Point { label: label.into(), description: description.into(), data, angle: true });
    }

    /// Adds an event.
    pub fn add_event(&mut self, e: C3dEvent) {
        self.events.push(e);
    }

    /// Writes the file.
    pub fn write(&self, path: &Path) -> Result<(), GaitError> {
        let bytes = self.to_bytes().map_err(|source| GaitError::C3dWrite { source, path: path.into() })?;
        std::fs::write(path, bytes).map_err(|source| GaitError::Io { action: "write", source, path: path.into() })
    }

    fn groups(&self, data_start: u16) -> Vec<(&'static str, &'static str, Vec<Param>)> {
        let labels: Vec<String> = self.points.iter().map(|p| p.label.clone()).collect();
        let descs: Vec<String> = self.points.iter().map(|p| p.description.clone()).collect();
        let angles: Vec<String> = self.points.iter().filter(|p| p.angle).map(|p| p.label.clone()).collect();
        let n = self.points.len() as i16;
        let frames = self.frames.min(i16::MAX as usize) as i16;
        let mut point = vec![
            p_int("USED", "Number of points", vec![n], vec![]),
            p_int("FRAMES", "Number of frames", vec![frames], vec![]),
            p_int("DATA_START", "First block of data", vec![data_start as i16], vec![]),
            p_float("SCALE", "Negative: floating-point data", vec![-1.0], vec![]),
            p_float("RATE", "Frame rate (Hz)", vec![self.rate as f32], vec![]),
            p_strings("UNITS", "Point units", vec!["mm".into()]),
            p_strings("ANGLE_UNITS", "Angle units", vec!["deg".into()]),
            p_strings("X_SCREEN", "", vec!["+X".into()]),
            p_strings("Y_SCREEN", "", vec!["+Z".into()]),
        ];
        if !labels.is_empty() {
            point.push(p_strings("LABELS", "Point labels", labels));
            point.push(p_strings("DESCRIPTIONS", "Point descriptions", descs));
        }
        if !angles.is_empty() {
            point.push(p_strings("ANGLES", "Angle outputs", angles));
        }
        let analog = vec![
            p_int("USED", "Number of analog channels", vec![0], vec![]),
            p_float("RATE", "Analog rate (Hz)", vec![self.rate as f32], vec![]),
            p_float("GEN_SCALE", "General scale", vec![1.0], vec![]),
        ];
        let nf = self.frames as u32;
        let trial = vec![
            p_int("ACTUAL_START_FIELD", "First frame", vec![1, 0], vec![2]),
            p_int(
                "ACTUAL_END_FIELD",
                "Last frame",
                vec![(nf & 0xFFFF) as u16 as i16, (nf >> 16) as u16 as i16],
                vec![2],
            ),
            p_float("CAMERA_RATE", "Frame rate (Hz)", vec![self.rate as f32], vec![]),
        ];
        let ne = self.events.len();
        let mut event = vec![p_int("USED", "Number of events", vec![ne as i16], vec![])];
        if ne > 0 {
            let times: Vec<f32> = self
                .events
                .iter()
                .flat_map(|e| {
                    let m = (e.time_s / 60.0).floor();
                    [m as f32, (e.time_s - 60.0 * m) as f32]
                })
                .collect();
            let context = |s: Side| if s == Side::Left { "Left" } else { "Right" };
            event.push(p_strings("CONTEXTS", "Context", self.events.iter().map(|e| context(e.side).into()).collect()));
            event.push(p_strings("LABELS", "Label", self.events.iter().map(|e| e.kind.label().into()).collect()));
            event.push(p_strings(
                "DESCRIPTIONS",
                "Description",
                self.events.iter().map(|e| e.kind.description().into()).collect(),
            ));
            event.push(p_strings("SUBJECTS", "Subject", vec![String::new(); ne]));
            event.push(p_float("TIMES", "Minutes, seconds from the first frame", times, vec![2, ne as u8]));
            event.push(p_int("ICON_IDS", "Icon", self.events.iter().map(|e| e.kind.icon()).collect(), vec![ne as u8]));
            event.push(p_int("GENERIC_FLAGS", "Generic flag", vec![0; ne], vec![ne as u8]));
        }
        let manu = vec![
            p_strings("COMPANY", "", vec!["gaitrig".into()]),
            p_strings("SOFTWARE", "", vec!["gaitstage gait".into()]),
            p_strings("VERSION_LABEL", "", vec![env!("CARGO_PKG_VERSION").into()]),
        ];
        vec![
            ("POINT", "3-D point parameters", point),
            ("ANALOG", "Analog data parameters", analog),
            ("TRIAL", "Trial parameters", trial),
            ("EVENT", "Event parameters", event),
            ("MANUFACTURER", "Writer", manu),
        ]
    }

    fn params_bytes(&self, data_start: u16) -> Result<Vec<u8>, C3dWriteError> {
        let mut b: Vec<u8> = vec![0x01, 0x50, 0, 84];
        let groups = self.groups(data_start);
        let ng = groups.len();
        for (gi, (gname, gdesc, params)) in groups.into_iter().enumerate() {
            let id = (gi + 1) as i8;
            b.push(gname.len() as u8);
            b.push((-id) as u8);
            b.extend_from_slice(gname.as_bytes());
            b.extend_from_slice(&((3 + gdesc.len()) as i16).to_le_bytes());
            b.push(gdesc.len() as u8);
            b.extend_from_slice(gdesc.as_bytes());
            let np = params.len();
            for (pi, p) in params.into_iter().enumerate() {
                let (ty, dims, payload): (i8, Vec<u8>, Vec<u8>) = match &p.data {
                    Data::Int(v) => (2, p.dims.clone(), v.iter().flat_map(|x| x.to_le_bytes()).collect()),
                    Data::Float(v) => (4, p.dims.clone(), v.iter().flat_map(|x| x.to_le_bytes()).collect()),
                    Data::Strings(v) => {
                        let len = v.iter().map(|s| s.len()).max().unwrap_or(0).max(1);
                        if len > 255 || v.len() > 255 {
                            return Err(C3dWriteError::ParameterTooLarge { group: gname, name: p.name });
                        }
                        let mut bytes = Vec::with_capacity(len * v.len());
                        for s in v {
                            let mut sb: Vec<u8> = s.bytes().map(|c| if c.is_ascii() { c } else { b'?' }).collect();
                            sb.resize(len, b' ');
                            bytes.extend(sb);
                        }
                        let dims = if v.len() == 1 && p.name != "LABELS" && p.name != "ANGLES" {
                            vec![len as u8]
                        } else {
                            vec![len as u8, v.len() as u8]
                        };
                        (-1, dims, bytes)
                    }
                };
                let last = gi + 1 == ng && pi + 1 == np;
                b.push(p.name.len() as u8);
                b.push(id as u8);
                b.extend_from_slice(p.name.as_bytes());
                let next = 2 + 1 + 1 + dims.len() + payload.len() + 1 + p.desc.len();
                let next = if last {
                    0i16
                } else {
                    i16::try_from(next).map_err(|_| C3dWriteError::ParameterTooLarge { group: gname, name: p.name })?
                };
                b.extend_from_slice(&next.to_le_bytes());
                b.push(ty as u8);
                b.push(dims.len() as u8);
                b.extend_from_slice(&dims);
                b.extend_from_slice(&payload);
                b.push(p.desc.len() as u8);
                b.extend_from_slice(p.desc.as_bytes());
            }
        }
        let blocks = b.len().div_ceil(512);
        if blocks > 255 {
            return Err(C3dWriteError::ParametersTooLarge { blocks });
        }
        b[2] = blocks as u8;
        b.resize(blocks * 512, 0);
        Ok(b)
    }

    /// The whole file.
    pub fn to_bytes(&self) -> Result<Vec<u8>, C3dWriteError> {
        if self.frames > u16::MAX as usize {
            return Err(C3dWriteError::TooManyFrames(self.frames));
        }
        if self.points.len() > u16::MAX as usize {
            return Err(C3dWriteError::TooManyPoints(self.points.len()));
        }
        for p in &self.points {
            if p.data.len() != self.frames {
                return Err(C3dWriteError::PointFrames {
                    label: p.label.clone(),
                    found: p.data.len(),
                    expected: self.frames,
                });
            }
        }
        // The parameter size does not depend on DATA_START's value: size it first.
        let probe = self.params_bytes(0)?;
        let data_start = (2 + probe.len() / 512) as u16;
        let params = self.params_bytes(data_start)?;
        let mut h = vec![0u8; 512];
        let w16 = |h: &mut Vec<u8>, word: usize, v: u16| h[2 * (word - 1)..2 * word].copy_from_slice(&v.to_le_bytes());
        let wf =
            |h: &mut Vec<u8>, word: usize, v: f32| h[2 * (word - 1)..2 * word + 2].copy_from_slice(&v.to_le_bytes());
        h[0] = 2;
        h[1] = 0x50;
        w16(&mut h, 2, self.points.len() as u16);
        w16(&mut h, 3, 0);
        w16(&mut h, 4, 1);
        w16(&mut h, 5, self.frames as u16);
        w16(&mut h, 6, 10);
        wf(&mut h, 7, -1.0);
        w16(&mut h, 9, data_start);
        w16(&mut h, 10, 0);
        wf(&mut h, 11, self.rate as f32);
        w16(&mut h, 150, 0x3039);
        let mut out = h;
        out.extend(params);
        for f in 0..self.frames {
            for p in &self.points {
                match p.data[f] {
                    Some(v) if v.iter().all(|x| x.is_finite()) => {
                        for x in v {
                            out.extend_from_slice(&(x as f32).to_le_bytes());
                        }
                        out.extend_from_slice(&0f32.to_le_bytes());
                    }
                    _ => {
                        for _ in 0..3 {
                            out.extend_from_slice(&0f32.to_le_bytes());
                        }
                        out.extend_from_slice(&(-1f32).to_le_bytes());
                    }
                }
            }
        }
        let pad = out.len().div_ceil(512) * 512;
        out.resize(pad, 0);
        Ok(out)
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use crate::input::{Convention, read_c3d};
    use gaitrig_core::body::Keypoint;

    #[test]
    fn c3dio_reads_back_what_we_write() {
        let n = 30;
        let mut w = C3dWriter::new(60.0, n);
        w.add_point("l_heel", "kp", (0..n).map(|i| if i == 5 { None } else { Some([i as f64, 2.0, 3.0]) }).collect());
        w.add_angle("LKneeAngles", "deg", (0..n).map(|i| Some([i as f64 * 0.5, 0.0, 0.0])).collect());
        w.add_event(C3dEvent { kind: C3dEventKind::FootStrike, side: Side::Left, time_s: 0.25 });
        w.add_event(C3dEvent { kind: C3dEventKind::FootOff, side: Side::Right, time_s: 61.5 });
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("t.c3d");
        w.write(&path).unwrap();
        let c = c3dio::C3d::load_path(path.clone()).unwrap();
        assert_eq!(
            c.points.labels.iter().map(|s| s.trim().to_string()).collect::<Vec<_>>(),
            vec!["l_heel", "LKneeAngles"]
        );
        assert_eq!(c.points.rows(), n);
        assert!((c.points.frame_rate - 60.0).abs() < 1e-6);
        let p = c.points.get(7, 0).unwrap();
        assert_eq!(p.point, [7.0, 2.0, 3.0]);
        assert!(c.points.get(5, 0).unwrap().residual < 0.0);
        assert_eq!(c.events.len(), 2);
        assert_eq!(c.events[0].label.trim(), "Foot Strike");
        assert_eq!(c.events[0].context.trim(), "Left");
        // c3dio 0.8 does not read EVENT:TIMES (its loop runs `0..len % 2` times);
        // the times are checked with ezc3d in tests/gait.rs.
        // and our reader (on c3dio) sees the keypoint in metres, frame 5 missing
        let l = read_c3d(&path, &Convention { forward: Some(crate::input::Axis::X), ..Convention::default() }).unwrap();
        assert_eq!(l.trial.frames.len(), n);
        assert!(l.trial.frames[5].kp(Keypoint::LHeel).is_none());
        let q = l.trial.frames[7].kp(Keypoint::LHeel).unwrap();
        assert!((q.x - 0.007).abs() < 1e-9 && (q.z - 0.003).abs() < 1e-9);
    }

    #[test]
    fn malformed_c3d_is_an_error_not_a_panic() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("bad.c3d");
        std::fs::write(&path, [0u8, 1, 2, 3]).unwrap();
        let e = read_c3d(&path, &Convention::default()).unwrap_err();
        assert!(e.to_string().ends_with("bad.c3d"), "{e}");
    }
}
