//! BlazePose GHUM (33 landmarks, mediapipe 0.10.14, `pose_landmark_full`)
//! run by a pool of long-lived Python workers that speak the gaitpose
//! protocol ([`protocol`]; its specification is the docstring of
//! `tools/pose/gaitpose_worker.py`, which is embedded in this crate and run
//! with `python -I -c`, so the binary and its worker always match).
//!
//! # What it does
//! [`BlazePose::start`] spawns `workers` processes (one per core by
//! default) and waits for each handshake, checking the protocol version.
//! [`BlazePose::submit`] takes a [`PoseRequest`] (camera, frame, JPEG or RGB
//! bytes) and returns a [`Ticket`] whose [`Ticket::wait`] gives a
//! [`PoseResult`]: the [`Detections`] (pixels of the full image, OpenCV
//! convention; world landmarks in metres, hip-centred, y down), the raw 33
//! landmarks with visibility and presence, and, when asked for, the
//! [`PersonMask`] at the chosen scale.
//!
//! # Invariants
//! - Tracking mode ([`Mode::Tracking`]): each camera is a stream with its
//!   own tracker, and every frame of a camera goes to the same worker (in
//!   submission order), so tracking works per camera. Static mode
//!   ([`Mode::Static`]) runs the detector on every image, any worker serves
//!   any image.
//! - Bounded: each worker has a queue of `queue_depth` waiting requests
//!   (static mode: one shared queue of `workers * queue_depth`) and at
//!   most `pipeline_depth` requests written to it and unanswered.
//!   [`BlazePose::submit`] blocks while the queue is full (back-pressure,
//!   nothing is dropped).
//! - A request the worker refuses (a corrupt JPEG, ...) is an error naming
//!   the camera and frame; the worker and the other requests go on.
//! - A worker that dies (or answers nothing for `request_timeout`, and is
//!   killed) fails only the requests it had in flight, each with an error
//!   naming camera and frame; it is restarted once ([`PoolEvent::Restarted`]).
//!   A second death retires it ([`PoolEvent::Retired`]): its cameras move to
//!   the other workers. With no worker left, requests fail with
//!   [`PoseError::NoWorkers`].
//! - Nothing is downloaded: the models are those inside the mediapipe
//!   wheel. A missing interpreter or package is [`PoseError::NotInstalled`]
//!   or [`PoseError::Startup`], whose message says how to install it.
//!
//! Threads: per worker `pose-wN` (writes requests), `pose-wN-rx` (reads
//! responses) and `pose-wN-err` (keeps the tail of its stderr), plus one
//! `pose-watchdog`.
//!
//! ```no_run
//! use gaitrig_core::clock::SystemClock;
//! use gaitrig_pose::blazepose::{BlazePose, BlazeposeConfig, Image, PoseRequest};
//! use std::sync::Arc;
//! let pool = BlazePose::start(BlazeposeConfig::default(), Arc::new(SystemClock)).unwrap();
//! let jpeg = std::fs::read("cam0_000300.jpg").unwrap();
//! let r = pool
//!     .detect(PoseRequest { camera: "cam0".into(), frame: 300, timestamp_us: None, image: Image::Jpeg(jpeg) })
//!     .unwrap();
//! if let Some(p) = r.detections.people.first() {
//!     println!("left heel at {:?}", p.landmark(gaitrig_pose::skeleton::Landmark::LHeel));
//! }
//! pool.shutdown();
//! ```

pub mod protocol;

mod pool;
mod worker;

pub use pool::{BlazePose, PoolEvent, PoolStats, Ticket};
pub use protocol::WorkerTiming;

use crate::mask::{MaskError, PersonMask};
use crate::skeleton::Skeleton;
use crate::{Detections, Person2d, Point2};
use protocol::{PoseResponse, ProtocolError, RawLandmark};
use std::path::PathBuf;
use std::time::Duration;

/// Where `tools/install-pose` puts the worker's Python environment.
pub const DEFAULT_VENV: &str = "/opt/gaitrig/pose-venv";
/// Environment variable naming another Python interpreter for the worker.
pub const PYTHON_ENV: &str = "GAITRIG_POSE_PYTHON";
/// Environment variable naming a worker script to run instead of the
/// embedded one (for development).
pub const WORKER_ENV: &str = "GAITRIG_POSE_WORKER";
/// How to install what the worker needs.
pub const INSTALL_HINT: &str = "install BlazePose with tools/install-pose (a venv with mediapipe==0.10.14 and numpy<2 \
     at /opt/gaitrig/pose-venv; nothing is downloaded at run time), or set GAITRIG_POSE_PYTHON to a Python that has it";
/// The worker program (`tools/pose/gaitpose_worker.py`).
pub const WORKER_SOURCE: &str = include_str!("../../../tools/pose/gaitpose_worker.py");

/// The default interpreter: `$GAITRIG_POSE_PYTHON`, else the venv's.
pub fn default_python() -> PathBuf {
    std::env::var_os(PYTHON_ENV)
        .filter(|v| !v.is_empty())
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from(DEFAULT_VENV).join("bin/python3"))
}

/// Which worker program runs.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum WorkerScript {
    /// The copy compiled into this crate ([`WORKER_SOURCE`]).
    Embedded,
    /// A file.
    File(PathBuf),
}

/// Detector or tracker.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Mode {
    /// Per camera: the previous frame's landmarks give the next region of
    /// interest (mediapipe's video mode), with landmark smoothing.
    Tracking,
    /// Every image on its own (mediapipe's `static_image_mode`).
    Static,
}

/// How the images are analysed (the same for every camera of a pool).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PoseOptions {
    /// Tracking or static.
    pub mode: Mode,
    /// mediapipe's temporal landmark filter (tracking mode only).
    pub smooth_landmarks: bool,
    /// Person detector threshold, 0..1.
    pub min_detection_confidence: f64,
    /// Tracking threshold, 0..1: below it the detector runs again.
    pub min_tracking_confidence: f64,
    /// Decode JPEGs at 1/N (1, 2, 4 or 8): faster, landmarks still in
    /// pixels of the full image.
    pub decode_reduce: u32,
    /// Return the person mask at 1/N of the full image's size (N a multiple
    /// of `decode_reduce`); `None`: no mask.
    pub mask_downscale: Option<u32>,
}

impl Default for PoseOptions {
    fn default() -> Self {
        PoseOptions {
            mode: Mode::Tracking,
            smooth_landmarks: true,
            min_detection_confidence: 0.5,
            min_tracking_confidence: 0.5,
            decode_reduce: 1,
            mask_downscale: None,
        }
    }
}

impl PoseOptions {
    /// Checks the values.
    pub fn validate(&self) -> Result<(), PoseError> {
        let cfg = |field, message: String| Err(PoseError::Config { field, message });
        for (field, v) in [
            ("min_detection_confidence", self.min_detection_confidence),
            ("min_tracking_confidence", self.min_tracking_confidence),
        ] {
            if !(0.0..=1.0).contains(&v) {
                return cfg(field, format!("{v} is not in 0..1"));
            }
        }
        if ![1, 2, 4, 8].contains(&self.decode_reduce) {
            return cfg("decode_reduce", format!("{} is not 1, 2, 4 or 8", self.decode_reduce));
        }
        if let Some(d) = self.mask_downscale
            && (d == 0 || d % self.decode_reduce != 0 || d / self.decode_reduce > 64)
        {
            return cfg(
                "mask_downscale",
                format!("{d} must be a multiple of decode_reduce {} and at most 64 times it", self.decode_reduce),
            );
        }
        Ok(())
    }

    /// The request's `options` object, for an image of this kind.
    fn to_json(self, raw_image: bool) -> serde_json::Value {
        let reduce = if raw_image { 1 } else { self.decode_reduce };
        serde_json::json!({
            "segmentation": self.mask_downscale.is_some(),
            "mask_format": "u8",
            "mask_downscale": self.mask_downscale.map_or(1, |d| (d / reduce).max(1)),
            "static": self.mode == Mode::Static,
            "smooth_landmarks": self.smooth_landmarks,
            "smooth_segmentation": true,
            "min_detection_confidence": self.min_detection_confidence,
            "min_tracking_confidence": self.min_tracking_confidence,
            "decode_reduce": self.decode_reduce,
        })
    }
}

/// The pool's configuration.
#[derive(Debug, Clone, PartialEq)]
pub struct BlazeposeConfig {
    /// The Python interpreter with mediapipe (default [`default_python`]).
    pub python: PathBuf,
    /// The worker program (default: embedded, or `$GAITRIG_POSE_WORKER`).
    pub script: WorkerScript,
    /// Worker processes (default: the number of cores).
    pub workers: usize,
    /// Threads per worker for mediapipe, XNNPACK and OpenCV (default 1).
    pub threads_per_worker: usize,
    /// Requests waiting per worker before [`BlazePose::submit`] blocks.
    pub queue_depth: usize,
    /// Requests written to a worker and not yet answered (2 keeps it busy).
    pub pipeline_depth: usize,
    /// How the images are analysed.
    pub options: PoseOptions,
    /// The longest a worker may take to start (import mediapipe, handshake).
    pub startup_timeout: Duration,
    /// A worker with requests in flight that answers nothing for this long
    /// is killed (and counts as dead).
    pub request_timeout: Duration,
}

impl Default for BlazeposeConfig {
    /// The defaults, with the interpreter and script from the environment
    /// ([`PYTHON_ENV`], [`WORKER_ENV`]) when set.
    fn default() -> Self {
        BlazeposeConfig {
            python: default_python(),
            script: std::env::var_os(WORKER_ENV)
                .filter(|v| !v.is_empty())
                .map_or(WorkerScript::Embedded, |p| WorkerScript::File(p.into())),
            workers: std::thread::available_parallelism().map_or(1, |n| n.get()),
            threads_per_worker: 1,
            queue_depth: 4,
            pipeline_depth: 2,
            options: PoseOptions::default(),
            startup_timeout: Duration::from_secs(120),
            request_timeout: Duration::from_secs(120),
        }
    }
}

/// An image for the detector.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Image {
    /// A JPEG file's bytes (an MJPEG frame as the camera sent it).
    Jpeg(Vec<u8>),
    /// Packed RGB8 rows.
    Rgb8 {
        /// Width, px.
        width: u32,
        /// Height, px.
        height: u32,
        /// `width * height * 3` bytes.
        data: Vec<u8>,
    },
}

/// One image to analyse.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct PoseRequest {
    /// Camera id (the tracking stream in tracking mode).
    pub camera: String,
    /// Frame (frameset) number.
    pub frame: u64,
    /// Capture time, µs, increasing per camera (tracking filters use it);
    /// `None`: the previous one + 1/30 s.
    pub timestamp_us: Option<u64>,
    /// The image.
    pub image: Image,
}

/// One BlazePose landmark as the network gives it; `NaN` where it gave no
/// finite number.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct BlazeLandmark {
    /// Image: column, px. World: metres, x right.
    pub x: f64,
    /// Image: row, px. World: metres, y down.
    pub y: f64,
    /// Image: depth relative to the hips, in px-like units (smaller =
    /// nearer the camera). World: metres, z away from the camera.
    pub z: f64,
    /// Likelihood of being visible (not occluded), 0..1.
    pub visibility: f64,
    /// Likelihood of being inside the image, 0..1.
    pub presence: f64,
}

impl BlazeLandmark {
    fn from_raw(r: &RawLandmark) -> BlazeLandmark {
        let f = |v: Option<f64>| v.unwrap_or(f64::NAN);
        BlazeLandmark { x: f(r[0]), y: f(r[1]), z: f(r[2]), visibility: f(r[3]), presence: f(r[4]) }
    }
}

/// What the detector made of one image.
#[derive(Debug, Clone, PartialEq)]
pub struct PoseResult {
    /// Camera, frame and the person found (none or one, [`Skeleton::Blazepose`],
    /// score = visibility, world landmarks filled in).
    pub detections: Detections,
    /// The 33 image landmarks with z, visibility and presence (empty: nobody).
    pub image_landmarks: Vec<BlazeLandmark>,
    /// The 33 world landmarks (m, hip-centred, y down; empty: nobody).
    pub world_landmarks: Vec<BlazeLandmark>,
    /// The person mask, when [`PoseOptions::mask_downscale`] asked for it.
    pub mask: Option<PersonMask>,
    /// The input image's size, px.
    pub image_size: (u32, u32),
    /// The camera's tracker was (re)made for this image.
    pub tracker_reset: bool,
    /// The worker's own timing.
    pub timing: WorkerTiming,
    /// From writing the request to reading the response, ns.
    pub round_trip_ns: u64,
    /// Which worker served it.
    pub worker: usize,
}

/// Errors of the BlazePose pool.
#[derive(Debug, thiserror::Error)]
pub enum PoseError {
    /// No interpreter where the configuration says.
    #[error("BlazePose is not installed: no Python interpreter at {python}; {INSTALL_HINT}", python = python.display())]
    NotInstalled {
        /// The interpreter looked for.
        python: PathBuf,
    },
    /// The interpreter could not be started.
    #[error("cannot start the BlazePose worker: {source}: {python}", python = python.display())]
    Spawn {
        /// The interpreter.
        python: PathBuf,
        /// Why.
        source: std::io::Error,
    },
    /// The worker ended before its handshake (exit status 3: mediapipe or a
    /// model is missing).
    #[error("BlazePose worker {worker} exited with {status} before its handshake: {stderr}{hint}")]
    Startup {
        /// Worker index.
        worker: usize,
        /// Its exit status.
        status: String,
        /// The end of its stderr.
        stderr: String,
        /// How to install, when the worker said something is missing.
        hint: String,
    },
    /// No handshake in time.
    #[error("BlazePose worker {worker} sent no handshake within {seconds} s (killed)")]
    HandshakeTimeout {
        /// Worker index.
        worker: usize,
        /// The limit.
        seconds: f64,
    },
    /// The worker broke the protocol (a wrong version, a malformed frame).
    #[error("BlazePose worker {worker}: {source}")]
    Protocol {
        /// Worker index.
        worker: usize,
        /// What was wrong.
        source: ProtocolError,
    },
    /// The worker could not use this image (corrupt JPEG, wrong size, ...).
    #[error("camera {camera} frame {frame}: BlazePose could not use the image: {message}")]
    Refused {
        /// Camera id.
        camera: String,
        /// Frame number.
        frame: u64,
        /// The worker's message.
        message: String,
    },
    /// The worker died while it had this request.
    #[error("camera {camera} frame {frame}: BlazePose worker {worker} died before answering ({reason})")]
    WorkerDied {
        /// Camera id.
        camera: String,
        /// Frame number.
        frame: u64,
        /// Worker index.
        worker: usize,
        /// How it ended (exit status, stderr tail, or the timeout).
        reason: String,
    },
    /// Every worker died twice.
    #[error("camera {camera} frame {frame}: no BlazePose worker is left (each died and its restart died too)")]
    NoWorkers {
        /// Camera id.
        camera: String,
        /// Frame number.
        frame: u64,
    },
    /// The pool closed before answering.
    #[error("camera {camera} frame {frame}: the BlazePose pool closed before answering")]
    Closed {
        /// Camera id.
        camera: String,
        /// Frame number.
        frame: u64,
    },
    /// The worker's mask does not fit the image.
    #[error("camera {camera} frame {frame}: {source}")]
    Mask {
        /// Camera id.
        camera: String,
        /// Frame number.
        frame: u64,
        /// What was wrong.
        source: MaskError,
    },
    /// A configuration value is out of range.
    #[error("BlazePose option {field}: {message}")]
    Config {
        /// The option.
        field: &'static str,
        /// What is wrong.
        message: String,
    },
}

impl PoseError {
    /// The camera and frame the error is about, if it is about one image.
    pub fn frame(&self) -> Option<(&str, u64)> {
        match self {
            PoseError::Refused { camera, frame, .. }
            | PoseError::WorkerDied { camera, frame, .. }
            | PoseError::NoWorkers { camera, frame }
            | PoseError::Closed { camera, frame }
            | PoseError::Mask { camera, frame, .. } => Some((camera, *frame)),
            _ => None,
        }
    }
}

/// Turns a worker's `pose` response into a [`PoseResult`] (pure).
fn to_result(
    r: PoseResponse,
    payload: &[u8],
    camera: &str,
    frame: u64,
    worker: usize,
    round_trip_ns: u64,
) -> Result<PoseResult, PoseError> {
    let image_landmarks: Vec<BlazeLandmark> =
        r.landmarks.as_deref().unwrap_or_default().iter().map(BlazeLandmark::from_raw).collect();
    let world_landmarks: Vec<BlazeLandmark> =
        r.world_landmarks.as_deref().unwrap_or_default().iter().map(BlazeLandmark::from_raw).collect();
    let mut people = Vec::new();
    if r.found {
        let points = image_landmarks
            .iter()
            .map(|l| {
                if l.x.is_finite() && l.y.is_finite() {
                    Point2 {
                        x: l.x,
                        y: l.y,
                        score: if l.visibility.is_finite() { l.visibility.clamp(0.0, 1.0) } else { 0.0 },
                    }
                } else {
                    Point2::MISSING
                }
            })
            .collect();
        let world = (world_landmarks.len() == image_landmarks.len())
            .then(|| world_landmarks.iter().map(|l| [l.x, l.y, l.z]).collect());
        people.push(Person2d { skeleton: Skeleton::Blazepose, points, world });
    }
    let mask = match &r.mask {
        None => None,
        Some(m) => {
            let bad = |message: String| PoseError::Protocol { worker, source: ProtocolError::Response(message) };
            if m.format != "u8" {
                return Err(bad(format!("mask format {:?}, asked for u8", m.format)));
            }
            let bytes = m.offset.checked_add(m.length).and_then(|end| payload.get(m.offset..end)).ok_or_else(|| {
                bad(format!("mask bytes {}+{} outside a payload of {}", m.offset, m.length, payload.len()))
            })?;
            Some(
                PersonMask::new(m.width, m.height, r.width, r.height, bytes.to_vec())
                    .map_err(|source| PoseError::Mask { camera: camera.into(), frame, source })?,
            )
        }
    };
    Ok(PoseResult {
        detections: Detections { camera: camera.to_string(), frame, people },
        image_landmarks,
        world_landmarks,
        mask,
        image_size: (r.width, r.height),
        tracker_reset: r.tracker_reset,
        timing: r.timing_ms,
        round_trip_ns,
        worker,
    })
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    fn response(found: bool, mask: Option<(u32, u32)>) -> PoseResponse {
        let lm: Vec<RawLandmark> =
            (0..33).map(|i| [Some(10.0 * i as f64), Some(5.0), Some(0.1), Some(0.8), Some(0.99)]).collect();
        let mut lm_nan = lm.clone();
        lm_nan[4] = [None, Some(1.0), None, Some(0.5), Some(0.5)];
        PoseResponse {
            id: 1,
            stream: "cam0".into(),
            width: 64,
            height: 32,
            found,
            landmarks: found.then(|| lm_nan.clone()),
            world_landmarks: found.then(|| lm.clone()),
            mask: mask.map(|(w, h)| protocol::RawMask {
                format: "u8".into(),
                width: w,
                height: h,
                offset: 0,
                length: (w * h) as usize,
            }),
            tracker_reset: false,
            timing_ms: WorkerTiming::default(),
        }
    }

    #[test]
    fn a_found_person_becomes_one_blazepose_skeleton_with_world_points() {
        let r = to_result(response(true, None), b"", "cam3", 12, 0, 5).unwrap();
        assert_eq!((r.detections.camera.as_str(), r.detections.frame), ("cam3", 12));
        let p = &r.detections.people[0];
        assert_eq!(p.skeleton, Skeleton::Blazepose);
        assert_eq!(p.points[2], Point2 { x: 20.0, y: 5.0, score: 0.8 });
        assert_eq!(p.points[4], Point2::MISSING); // a null coordinate
        assert_eq!(p.world.as_ref().unwrap()[3], [30.0, 5.0, 0.1]);
        assert!(r.image_landmarks[4].x.is_nan());
    }

    #[test]
    fn nobody_is_an_empty_detection() {
        let r = to_result(response(false, None), b"", "cam0", 1, 0, 5).unwrap();
        assert!(r.detections.people.is_empty() && r.image_landmarks.is_empty());
    }

    #[test]
    fn the_mask_is_typed_and_checked_against_the_payload() {
        let r = to_result(response(true, Some((16, 8))), &[200u8; 128], "cam0", 1, 0, 5).unwrap();
        let m = r.mask.unwrap();
        assert_eq!((m.width(), m.height(), m.scale()), (16, 8, 4.0));
        assert!(m.is_person(63.0, 31.0));
        let e = to_result(response(true, Some((16, 8))), &[0u8; 100], "cam0", 1, 0, 5).unwrap_err();
        assert!(e.to_string().contains("outside a payload"), "{e}");
        let e = to_result(response(true, Some((128, 8))), &[0u8; 1024], "cam5", 9, 0, 5).unwrap_err();
        assert!(e.to_string().starts_with("camera cam5 frame 9:"), "{e}");
    }

    #[test]
    fn options_are_validated_and_mask_scale_accounts_for_the_reduced_decode() {
        let o = PoseOptions { decode_reduce: 2, mask_downscale: Some(4), ..PoseOptions::default() };
        o.validate().unwrap();
        assert_eq!(o.to_json(false)["mask_downscale"], 2);
        assert_eq!(o.to_json(true)["mask_downscale"], 4);
        assert!(PoseOptions { decode_reduce: 4, mask_downscale: Some(2), ..o }.validate().is_err());
        assert!(PoseOptions { decode_reduce: 3, ..PoseOptions::default() }.validate().is_err());
        assert!(PoseOptions { min_detection_confidence: 1.5, ..PoseOptions::default() }.validate().is_err());
    }
}
