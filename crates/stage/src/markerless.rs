//! The markerless path of the stage: each frameset's images through a 2D
//! pose detector, then [`gaitrig_markerless::reconstruct`], then the files
//! the gait analysis and other tools read.
//!
//! A [`Detector2d`] finds people in one frameset's images (the BlazePose
//! worker pool, or anything else that returns [`gaitrig_pose::Detections`]).
//! A [`Collector`] takes the framesets in order (from a recording, the live
//! rig or videos), checks each image's size against the calibration, has
//! the detector look at them, and keeps only the detections; what went
//! wrong is an [`InputProblem`] naming the camera and frame, and the rest of
//! the trial is analysed. [`write_outputs`] writes `keypoints.csv` (the gait
//! keypoints: `frame,time_s,name,x,y,z`, in the calibration's world frame
//! and units), `keypoints.trc` (every triangulated landmark of the
//! skeleton, Pose2Sim's layout) and `markerless.json` (format
//! `gaitrig.markerless`, version [`MARKERLESS_JSON_VERSION`]: the settings,
//! per camera and keypoint the detection rate, use and reprojection error,
//! the cameras that disagreed with the others, and the input problems).
//!
//! ```
//! use gaitrig_stage::markerless::{InputProblem, summarize};
//! let p = vec![
//!     InputProblem::Nobody { camera: "cam2".into(), frame: 4 },
//!     InputProblem::Nobody { camera: "cam2".into(), frame: 5 },
//!     InputProblem::Nobody { camera: "cam2".into(), frame: 9 },
//! ];
//! assert_eq!(summarize(&p), vec!["camera cam2: nobody seen in frames 4-5, 9 (3 frames)".to_string()]);
//! ```

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use nalgebra::Point3;

use gaitrig_core::body::Keypoint;
use gaitrig_markerless::rig::{CameraState, Rig};
use gaitrig_markerless::{FrameInput, HipModel, Reconstruction};
use gaitrig_pose::Person2d;
use gaitrig_pose::skeleton::Skeleton;

/// Version of `markerless.json`.
pub const MARKERLESS_JSON_VERSION: u32 = 1;

/// A detector's failure on one image.
pub type DetectError = Box<dyn std::error::Error + Send + Sync>;

/// One camera image handed to a detector.
#[derive(Debug, Clone, Copy)]
pub enum ImageRef<'a> {
    /// A JPEG (an MJPEG frame as the camera sent it).
    Jpeg(&'a [u8]),
    /// Packed BGR rows (decoded video).
    Bgr {
        /// Width, px.
        width: u32,
        /// Height, px.
        height: u32,
        /// `width * height * 3` bytes.
        data: &'a [u8],
    },
}

impl ImageRef<'_> {
    /// The image size, when it can be told without decoding.
    pub fn size(&self) -> Option<(u32, u32)> {
        match self {
            ImageRef::Jpeg(j) => gaitrig_core::source::mjpeg::dimensions(j),
            ImageRef::Bgr { width, height, .. } => Some((*width, *height)),
        }
    }
}

/// Finds people in camera images.
pub trait Detector2d {
    /// The skeleton of its people.
    fn skeleton(&self) -> Skeleton;
    /// What it is, for the report (`BlazePose GHUM full, mediapipe 0.10.14`).
    fn label(&self) -> String;
    /// The people in each image of one frameset (`images[c]` is rig camera
    /// `c`'s, `None` when it has none), in the same order. Images of one
    /// camera come in frame order.
    fn detect(
        &mut self,
        frame: u64,
        images: &[(&str, Option<ImageRef<'_>>)],
    ) -> Vec<Option<Result<Vec<Person2d>, DetectError>>>;
}

/// Something wrong with one camera's input in one frame; the rest is used.
#[derive(Debug, thiserror::Error)]
pub enum InputProblem {
    /// The frameset has no image of the camera.
    #[error("camera {camera} frame {frame}: no image in the frameset")]
    Missing {
        /// Camera.
        camera: String,
        /// Frame.
        frame: u64,
    },
    /// The detector could not read the image.
    #[error("camera {camera} frame {frame}: image unusable ({source})")]
    Unreadable {
        /// Camera.
        camera: String,
        /// Frame.
        frame: u64,
        /// The detector's error.
        source: DetectError,
    },
    /// Nobody was found in the image.
    #[error("camera {camera} frame {frame}: nobody seen")]
    Nobody {
        /// Camera.
        camera: String,
        /// Frame.
        frame: u64,
    },
    /// The image size differs from the calibration's: the camera is left out.
    #[error(
        "camera {camera} frame {frame}: the image is {}x{} but the calibration is for {}x{}; camera left out of the triangulation",
        image.0, image.1, calibrated.0, calibrated.1
    )]
    Size {
        /// Camera.
        camera: String,
        /// The first frame that showed it.
        frame: u64,
        /// The image's size.
        image: (u32, u32),
        /// The calibration's.
        calibrated: (u32, u32),
    },
}

impl InputProblem {
    fn key(&self) -> (&str, &'static str, u64) {
        match self {
            InputProblem::Missing { camera, frame } => (camera, "no image in", *frame),
            InputProblem::Unreadable { camera, frame, .. } => (camera, "image unusable in", *frame),
            InputProblem::Nobody { camera, frame } => (camera, "nobody seen in", *frame),
            InputProblem::Size { camera, frame, .. } => (camera, "size mismatch from", *frame),
        }
    }
}

fn ranges(frames: &[u64]) -> String {
    let mut out: Vec<String> = Vec::new();
    let mut i = 0;
    while i < frames.len() {
        let mut j = i;
        while j + 1 < frames.len() && frames[j + 1] == frames[j] + 1 {
            j += 1;
        }
        out.push(if j > i { format!("{}-{}", frames[i], frames[j]) } else { frames[i].to_string() });
        i = j + 1;
    }
    out.join(", ")
}

/// The problems in a few lines: per camera and kind, the frames as ranges
/// (an unreadable image and a size mismatch also say why, once).
pub fn summarize(problems: &[InputProblem]) -> Vec<String> {
    type Frames = (Vec<u64>, Option<String>);
    let mut by: BTreeMap<(String, &'static str), Frames> = BTreeMap::new();
    for p in problems {
        let (camera, what, frame) = p.key();
        let e = by.entry((camera.to_string(), what)).or_default();
        e.0.push(frame);
        if e.1.is_none() {
            e.1 = match p {
                InputProblem::Unreadable { source, .. } => Some(source.to_string()),
                InputProblem::Size { .. } => Some(p.to_string()),
                _ => None,
            };
        }
    }
    by.into_iter()
        .map(|((camera, what), (mut frames, why))| {
            frames.sort_unstable();
            frames.dedup();
            let n = frames.len();
            let why = why.map(|w| format!("; first: {w}")).unwrap_or_default();
            format!(
                "camera {camera}: {what} frames {} ({n} frame{}){why}",
                ranges(&frames),
                if n == 1 { "" } else { "s" }
            )
        })
        .collect()
}

/// Framesets in, detections kept.
#[derive(Debug)]
pub struct Collector {
    rig: Rig,
    frames: Vec<FrameInput>,
    problems: Vec<InputProblem>,
    first_tick: Option<u64>,
    limit: Option<u64>,
    seen: u64,
    sized: Vec<bool>,
}

impl Collector {
    /// Collects for `rig` (its cameras in the framesets' order); takes the
    /// first `limit` framesets when given.
    pub fn new(rig: Rig, limit: Option<u64>) -> Collector {
        let n = rig.cameras.len();
        Collector {
            rig,
            frames: Vec::new(),
            problems: Vec::new(),
            first_tick: None,
            limit,
            seen: 0,
            sized: vec![false; n],
        }
    }

    /// Framesets beyond the limit are counted here and not used.
    pub fn full(&self) -> bool {
        self.limit.is_some_and(|n| self.seen >= n)
    }

    /// One frameset at `tick_ns` (its frame number counts framesets from the
    /// first, time from the first tick): sizes checked, images detected.
    pub fn frameset(&mut self, det: &mut dyn Detector2d, tick_ns: u64, images: &[(&str, Option<ImageRef<'_>>)]) {
        if self.full() {
            self.seen += 1;
            return;
        }
        let frame = self.seen;
        self.seen += 1;
        let first = *self.first_tick.get_or_insert(tick_ns);
        let t = tick_ns.saturating_sub(first) as f64 * 1e-9;
        // A camera whose first image is of another size than its calibration is left out.
        let mut usable: Vec<(&str, Option<ImageRef<'_>>)> = Vec::with_capacity(images.len());
        for (c, (id, img)) in images.iter().enumerate() {
            let mut img = *img;
            if let (Some(i), false) = (img, self.sized.get(c).copied().unwrap_or(true))
                && let Some(size) = i.size()
            {
                self.sized[c] = true;
                if let Some(CameraState::Ready(m)) = self.rig.cameras.get(c).map(|k| k.state) {
                    let calibrated = (m.intrinsics.width, m.intrinsics.height);
                    if self.rig.check_size(c, size) {
                        self.problems.push(InputProblem::Size {
                            camera: id.to_string(),
                            frame,
                            image: size,
                            calibrated,
                        });
                    }
                }
            }
            if !matches!(self.rig.cameras.get(c).map(|k| &k.state), Some(CameraState::Ready(_))) {
                img = None;
            }
            usable.push((id, img));
        }
        let results = det.detect(frame, &usable);
        let mut views = Vec::with_capacity(images.len());
        for (c, ((id, img), res)) in images.iter().zip(results).enumerate() {
            let ready = matches!(self.rig.cameras.get(c).map(|k| &k.state), Some(CameraState::Ready(_)));
            let view = match (img, res) {
                (None, _) => {
                    if ready {
                        self.problems.push(InputProblem::Missing { camera: id.to_string(), frame });
                    }
                    None
                }
                (Some(_), None) => None,
                (Some(_), Some(Err(source))) => {
                    self.problems.push(InputProblem::Unreadable { camera: id.to_string(), frame, source });
                    None
                }
                (Some(_), Some(Ok(people))) => {
                    if people.is_empty() {
                        self.problems.push(InputProblem::Nobody { camera: id.to_string(), frame });
                    }
                    Some(people)
                }
            };
            views.push(view);
        }
        self.frames.push(FrameInput { frame, t, views });
    }

    /// Adds a frame's detections made elsewhere (OpenPose JSON); `None`
    /// for a camera without a file for the frame.
    pub fn detections(&mut self, frame: u64, t: f64, views: Vec<Option<Vec<Person2d>>>) {
        self.seen += 1;
        for (c, v) in views.iter().enumerate() {
            let id = self.rig.cameras.get(c).map(|k| k.id.clone()).unwrap_or_default();
            match v {
                None => self.problems.push(InputProblem::Missing { camera: id, frame }),
                Some(p) if p.is_empty() => self.problems.push(InputProblem::Nobody { camera: id, frame }),
                _ => {}
            }
        }
        self.frames.push(FrameInput { frame, t, views });
    }

    /// Notes a problem found outside (a corrupt video frame).
    pub fn problem(&mut self, p: InputProblem) {
        self.problems.push(p);
    }

    /// Framesets offered, including those beyond the limit.
    pub fn seen(&self) -> u64 {
        self.seen
    }

    /// The rig (sizes checked), the frames and the problems.
    pub fn finish(self) -> (Rig, Vec<FrameInput>, Vec<InputProblem>) {
        (self.rig, self.frames, self.problems)
    }
}

/// Errors of writing the outputs.
#[derive(Debug, thiserror::Error)]
pub enum OutputError {
    /// A file cannot be written.
    #[error("cannot write {what}: {source}: {}", path.display())]
    Io {
        /// Which output.
        what: &'static str,
        /// Why.
        source: std::io::Error,
        /// The file.
        path: PathBuf,
    },
    /// JSON encoding.
    #[error("cannot encode {what}: {source}")]
    Json {
        /// Which output.
        what: &'static str,
        /// Why.
        source: serde_json::Error,
    },
}

/// What [`write_outputs`] wrote.
#[derive(Debug, Clone)]
pub struct Outputs {
    /// `keypoints.csv`.
    pub keypoints_csv: PathBuf,
    /// `keypoints.trc`.
    pub trc: PathBuf,
    /// `markerless.json`.
    pub json: PathBuf,
    /// The `markerless.json` content (for `gait.json`).
    pub summary: serde_json::Value,
}

/// The skeleton's triangulated landmarks, transformed by `to_world`, as
/// (name, per frame) for the TRC and C3D files.
pub fn landmark_tracks(
    r: &Reconstruction,
    to_world: &dyn Fn(&Point3<f64>) -> Point3<f64>,
) -> Vec<(String, Vec<Option<Point3<f64>>>)> {
    r.skeleton
        .names()
        .iter()
        .zip(&r.points)
        .filter(|(_, p)| p.iter().any(Option::is_some))
        .map(|(n, p)| (n.to_string(), p.iter().map(|q| q.map(|q| to_world(&q))).collect()))
        .collect()
}

/// The markerless summary (`markerless.json`'s content).
pub fn summary(
    r: &Reconstruction,
    rig: &Rig,
    detector: &str,
    hips: HipModel,
    problems: &[InputProblem],
) -> serde_json::Value {
    serde_json::json!({
        "format": "gaitrig.markerless",
        "version": MARKERLESS_JSON_VERSION,
        "detector": detector,
        "skeleton": r.skeleton.name(),
        "hip_model": hips,
        "cameras": rig.cameras.iter().map(|c| c.id.clone()).collect::<Vec<_>>(),
        "disagreeing_cameras": r.stats.disagreeing_cameras(),
        "stats": r.stats,
        "problems": summarize(problems),
    })
}

/// Writes `keypoints.csv` (calibration frame) and `markerless.json` into
/// `dir`; the TRC follows once the world frame is known ([`write_trc`]).
pub fn write_outputs(
    dir: &Path,
    r: &Reconstruction,
    rig: &Rig,
    detector: &str,
    hips: HipModel,
    problems: &[InputProblem],
) -> Result<Outputs, OutputError> {
    std::fs::create_dir_all(dir).map_err(|source| OutputError::Io { what: "directory", source, path: dir.into() })?;
    let kp = r.keypoints(hips);
    let mut s = String::from("frame,time_s,name,x,y,z\n");
    for ((frame, t), k) in r.frames.iter().zip(&kp) {
        for key in Keypoint::ALL {
            if let Some(p) = k[key.index()] {
                let _ = writeln!(s, "{frame},{t:.6},{},{:.6},{:.6},{:.6}", key.name(), p.x, p.y, p.z);
            }
        }
    }
    let csv = dir.join("keypoints.csv");
    std::fs::write(&csv, s).map_err(|source| OutputError::Io { what: "keypoints", source, path: csv.clone() })?;
    let summary = summary(r, rig, detector, hips, problems);
    let json = dir.join("markerless.json");
    let text = serde_json::to_string_pretty(&summary)
        .map_err(|source| OutputError::Json { what: "markerless.json", source })?;
    std::fs::write(&json, text).map_err(|source| OutputError::Io {
        what: "markerless.json",
        source,
        path: json.clone(),
    })?;
    Ok(Outputs { keypoints_csv: csv, trc: dir.join("keypoints.trc"), json, summary })
}

/// Writes the landmark tracks as `path` (TRC, Pose2Sim's layout).
pub fn write_trc(
    path: &Path,
    r: &Reconstruction,
    tracks: &[(String, Vec<Option<Point3<f64>>>)],
) -> Result<(), OutputError> {
    let markers: Vec<(&str, Vec<Option<Point3<f64>>>)> = tracks.iter().map(|(n, p)| (n.as_str(), p.clone())).collect();
    gaitrig_markerless::trc::write(path, r.stats.fps, &r.frames, &markers).map_err(|source| OutputError::Io {
        what: "TRC",
        source,
        path: path.into(),
    })
}

/// A text table of the per-camera records: detection rate and median
/// reprojection error per camera and keypoint (lower body), and the
/// cameras named as disagreeing.
pub fn camera_table(r: &Reconstruction) -> String {
    use gaitrig_pose::skeleton::Landmark::*;
    let lower = [LHip, RHip, LKnee, RKnee, LAnkle, RAnkle, LHeel, RHeel, LToe, RToe];
    let idx: Vec<(usize, &str)> = lower.iter().filter_map(|l| r.skeleton.index_of(*l).map(|i| (i, l.name()))).collect();
    let mut s = String::from("per camera: detection rate % / median reprojection error px of the used detections\n");
    let _ = write!(s, "{:<8} {:>6} {:>8} {:>9}", "camera", "images", "outvoted", "swapped");
    for (_, n) in &idx {
        let _ = write!(s, " {n:>12}");
    }
    s.push('\n');
    for c in &r.stats.cameras {
        let sw = if c.pair_decisions > 0 { 100.0 * c.swapped as f64 / c.pair_decisions as f64 } else { 0.0 };
        let _ = write!(s, "{:<8} {:>6} {:>7.1}% {:>8.1}%", c.camera, c.images, 100.0 * c.outvoted_share, sw);
        for (i, _) in &idx {
            let k = &c.keypoints[*i];
            let e = k.median_error_px.map_or("-".into(), |e| format!("{e:.1}"));
            let _ = write!(s, " {:>6.1}/{:>5}", 100.0 * k.detection_rate, e);
        }
        if c.state != "ready" {
            let _ = write!(s, "  ({})", c.state);
        }
        s.push('\n');
    }
    for d in r.stats.disagreeing_cameras() {
        let _ = writeln!(
            s,
            "camera {} disagreed with the others: {:.0}% of its detections outvoted (median error {} px); check its calibration",
            d.camera,
            100.0 * d.outvoted_share,
            d.median_error_px.map_or("-".into(), |e| format!("{e:.0}"))
        );
    }
    s
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use gaitrig_core::calibration::{Calibration, CameraCalibration, Extrinsics};
    use gaitrig_core::camera::{CameraPose, Distortion, Intrinsics};

    struct Echo;
    impl Detector2d for Echo {
        fn skeleton(&self) -> Skeleton {
            Skeleton::Coco17
        }
        fn label(&self) -> String {
            "echo".into()
        }
        fn detect(
            &mut self,
            _: u64,
            images: &[(&str, Option<ImageRef<'_>>)],
        ) -> Vec<Option<Result<Vec<Person2d>, DetectError>>> {
            images
                .iter()
                .map(|(_, i)| {
                    i.map(|i| match i {
                        ImageRef::Bgr { data: [], .. } => Err("corrupt".into()),
                        ImageRef::Bgr { data, .. } if data[0] == 0 => Ok(Vec::new()),
                        _ => Ok(vec![Person2d::empty(Skeleton::Coco17)]),
                    })
                })
                .collect()
        }
    }

    #[test]
    fn problems_name_camera_and_frame_and_the_rest_is_kept() {
        let k = Intrinsics::from_hfov(64, 48, 70.0);
        let mut cal = Calibration::default();
        for (i, a) in [0.0, 120.0, 240.0].into_iter().enumerate() {
            let mut c = CameraCalibration::new(&format!("c{i}"), &k, &Distortion::default(), 0.1, 1, "");
            c.extrinsics = Some(Extrinsics::from_pose(&CameraPose::on_rig(a, 1.0, 2.5, 0.9), 0.1, ""));
            cal.upsert(c);
        }
        let rig = Rig::from_calibration(&cal, &["c0", "c1", "c2"]);
        let mut col = Collector::new(rig, Some(3));
        let img = vec![1u8; 64 * 48 * 3];
        let small = vec![1u8; 32 * 24 * 3];
        let dark = vec![0u8; 64 * 48 * 3];
        fn bgr(d: &[u8], w: u32, h: u32) -> Option<ImageRef<'_>> {
            Some(ImageRef::Bgr { width: w, height: h, data: d })
        }
        let mut det = Echo;
        col.frameset(&mut det, 1_000, &[("c0", bgr(&img, 64, 48)), ("c1", bgr(&small, 32, 24)), ("c2", None)]);
        col.frameset(
            &mut det,
            1_000 + 16_666_667,
            &[("c0", bgr(&[], 64, 48)), ("c1", bgr(&small, 32, 24)), ("c2", bgr(&dark, 64, 48))],
        );
        col.frameset(
            &mut det,
            1_000 + 33_333_333,
            &[("c0", bgr(&img, 64, 48)), ("c1", bgr(&small, 32, 24)), ("c2", bgr(&img, 64, 48))],
        );
        col.frameset(&mut det, 1_000 + 50_000_000, &[("c0", bgr(&img, 64, 48)), ("c1", None), ("c2", None)]);
        assert!(col.full());
        assert_eq!(col.seen(), 4);
        let (rig, frames, problems) = col.finish();
        assert_eq!(frames.len(), 3);
        assert!((frames[2].t - 0.033333333).abs() < 1e-9);
        assert!(matches!(rig.cameras[1].state, CameraState::SizeMismatch { .. }));
        assert!(frames.iter().all(|f| f.views[1].is_none()), "a camera left out sends nothing");
        assert_eq!(frames[2].views[0].as_ref().map(Vec::len), Some(1));
        let lines = summarize(&problems);
        assert_eq!(lines.len(), 4, "{lines:?}");
        assert!(
            lines.iter().any(|l| l.starts_with("camera c0: image unusable in frames 1 (1 frame); first: corrupt")),
            "{lines:?}"
        );
        assert!(lines.iter().any(|l| l.contains("camera c1: size mismatch from frames 0")
            && l.contains("32x24")
            && l.contains("64x48")));
        assert!(lines.iter().any(|l| l == "camera c2: no image in frames 0 (1 frame)"));
        assert!(lines.iter().any(|l| l == "camera c2: nobody seen in frames 1 (1 frame)"));
    }
}
