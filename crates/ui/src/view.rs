//! The page model: everything the operator's screen shows, computed from
//! gaitd's status, the rig file, the calibration file and the disk, as a
//! pure function ([`build`]) of what was read, so that every colour and
//! every sentence on the page has a unit test.
//!
//! Health colours per camera ([`camera_health`]): **red** when the camera
//! gives no frames (lost, failed, stalled) or runs far below its target;
//! **amber** when it streams but loses or drops frames now, runs a little
//! slow, times out, or sits off the rig tick by more than the phase
//! tolerance; **green** when it streams at its target; **grey** when there
//! is nothing to judge (capture stopped, gaitd not reachable). The reason is
//! said in words, the worst first.
//!
//! "Now" means within the last [`WINDOW_NS`]: [`History`] keeps the
//! counters of the last few polls, so a camera that lost frames a minute ago
//! turns green again while the run's totals stay on the page.
//!
//! ```
//! use gaitrig_ui::view::{camera_health, Colour, Counters, HealthInputs};
//! use gaitrig_capture::daemon::stats::{CameraState, CameraStatus};
//! let cam = CameraStatus { id: "cam0".into(), state: CameraState::Streaming, frames: 600, fps: 59.9, lost: 0,
//!     corrupt: 0, publish_dropped: 0, timeouts: 0, reopened: 0, bytes: 0, last_sequence: Some(599),
//!     last_capture_ns: Some(1), error: None };
//! let mut h = HealthInputs { capturing: true, target_fps: Some(60.0), ..HealthInputs::default() };
//! assert_eq!(camera_health(&cam, &h).colour, Colour::Green);
//! h.recent = Counters { lost: 3, ..Counters::default() };
//! let amber = camera_health(&cam, &h);
//! assert_eq!(amber.colour, Colour::Amber);
//! assert!(amber.reason.contains("lost 3 frames"), "{}", amber.reason);
//! ```

use crate::overlay::Overlay;
use gaitrig_capture::daemon::Status;
use gaitrig_capture::daemon::stats::{CameraState, CameraStatus};
use gaitrig_capture::sync::stats::SyncStatus;
use gaitrig_core::calibration::Calibration;
use gaitrig_core::clock::MonoNs;
use gaitrig_core::config::{CameraConfig, ControlValue, RigConfig, SourceKind};
use serde::{Deserialize, Serialize};
use std::collections::VecDeque;
use std::path::{Path, PathBuf};

/// The page model's format version (the live feed's `model` messages).
pub const MODEL_VERSION: u32 = 1;
/// How far back "now" reaches for losses, drops and the recording rate, ns.
pub const WINDOW_NS: u64 = 5_000_000_000;
/// How long after gaitd went away the page says "restarting" before "not running", ns.
pub const RESTART_GRACE_NS: u64 = 30_000_000_000;

/// A health colour.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Colour {
    /// Nothing to judge.
    Grey,
    /// Good.
    Green,
    /// Works, but look.
    Amber,
    /// Broken.
    Red,
}

/// A colour and why, in words.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Health {
    /// The worst finding.
    pub colour: Colour,
    /// Every finding, the worst first.
    pub reason: String,
}

/// Counters that only matter when they grow.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct Counters {
    /// Frames lost (sequence gaps).
    pub lost: u64,
    /// Frames not published (no shared-memory sample).
    pub dropped: u64,
    /// Frame timeouts.
    pub timeouts: u64,
    /// Corrupt frames.
    pub corrupt: u64,
}

impl Counters {
    fn of(c: &CameraStatus) -> Counters {
        Counters { lost: c.lost, dropped: c.publish_dropped, timeouts: c.timeouts, corrupt: c.corrupt }
    }
    fn minus(self, o: Counters) -> Counters {
        Counters {
            lost: self.lost.saturating_sub(o.lost),
            dropped: self.dropped.saturating_sub(o.dropped),
            timeouts: self.timeouts.saturating_sub(o.timeouts),
            corrupt: self.corrupt.saturating_sub(o.corrupt),
        }
    }
    fn any_below(self, o: Counters) -> bool {
        self.lost < o.lost || self.dropped < o.dropped || self.timeouts < o.timeouts || self.corrupt < o.corrupt
    }
}

/// What [`camera_health`] judges a camera by, besides its status.
#[derive(Debug, Clone, Default)]
pub struct HealthInputs {
    /// Capture runs.
    pub capturing: bool,
    /// The configured frame rate.
    pub target_fps: Option<f64>,
    /// Counter growth within the window.
    pub recent: Counters,
    /// Exposure phase against the rig tick, ms.
    pub phase_ms: Option<f64>,
    /// The rig's phase tolerance, ms.
    pub phase_tolerance_ms: f64,
    /// The rig's frame timeout, ms.
    pub frame_timeout_ms: u64,
}

/// Frames the fps must rest on before it is judged (about 2 s at 60 fps).
const FPS_JUDGED_AFTER_FRAMES: u64 = 120;

/// One camera's colour and reasons; see the module docs.
pub fn camera_health(c: &CameraStatus, h: &HealthInputs) -> Health {
    let mut found: Vec<(Colour, String)> = Vec::new();
    let err = c.error.as_deref().map(|e| format!(": {e}")).unwrap_or_default();
    match c.state {
        CameraState::Lost => found.push((
            Colour::Red,
            format!("camera gone (unplugged or its USB link dropped); gaitd reopens it when it is back{err}"),
        )),
        CameraState::Failed => found.push((Colour::Red, format!("camera could not be opened or started{err}"))),
        CameraState::Stalled => found.push((
            Colour::Red,
            format!("no frame for more than {} ms although the camera streams{err}", h.frame_timeout_ms),
        )),
        CameraState::Ended => found.push((Colour::Grey, "the recording it replays has ended".into())),
        CameraState::Idle if h.capturing => {
            found.push((Colour::Amber, format!("not streaming although the rig captures{err}")))
        }
        CameraState::Idle => found.push((Colour::Grey, "idle: capture is stopped".into())),
        CameraState::Streaming => {
            if let Some(t) = h.target_fps.filter(|t| *t > 0.0)
                && c.frames >= FPS_JUDGED_AFTER_FRAMES
            {
                let ratio = c.fps / t;
                if ratio < 0.8 {
                    found.push((Colour::Red, format!("runs at {:.1} fps, far below its target {t:.0} fps", c.fps)));
                } else if ratio < 0.97 {
                    found.push((Colour::Amber, format!("runs at {:.1} fps, below its target {t:.0} fps", c.fps)));
                }
            }
            let r = h.recent;
            let secs = WINDOW_NS / 1_000_000_000;
            if r.lost > 0 {
                found.push((
                    Colour::Amber,
                    format!("lost {} frames in the last {secs} s (USB bandwidth or a loose cable?)", r.lost),
                ));
            }
            if r.dropped > 0 {
                found.push((
                    Colour::Amber,
                    format!(
                        "{} frames not published in the last {secs} s (shared memory full: a slow reader?)",
                        r.dropped
                    ),
                ));
            }
            if r.corrupt > 0 {
                found.push((Colour::Amber, format!("{} corrupt frames in the last {secs} s", r.corrupt)));
            }
            if r.timeouts > 0 {
                found.push((Colour::Amber, format!("{} frame timeouts in the last {secs} s", r.timeouts)));
            }
            if let Some(p) = h.phase_ms
                && h.phase_tolerance_ms > 0.0
                && p.abs() > h.phase_tolerance_ms
            {
                found.push((
                    Colour::Amber,
                    format!(
                        "exposure {p:+.2} ms off the rig tick (tolerance {:.2} ms): align the phases",
                        h.phase_tolerance_ms
                    ),
                ));
            }
            if found.is_empty() {
                found.push((Colour::Green, format!("streaming at {:.1} fps", c.fps)));
            }
        }
    }
    found.sort_by_key(|f| std::cmp::Reverse(f.0));
    let colour = found.first().map_or(Colour::Grey, |f| f.0);
    Health { colour, reason: found.into_iter().map(|f| f.1).collect::<Vec<_>>().join("; ") }
}

/// The last few polls' counters, to tell what grows now.
#[derive(Debug, Clone, Default)]
pub struct History {
    run: Option<i64>,
    samples: VecDeque<(MonoNs, Vec<Counters>, Option<u64>)>,
}

impl History {
    /// Takes one status; forgets everything when a new run started or a
    /// counter went backwards (a camera's counters start over on restart).
    pub fn record(&mut self, now: MonoNs, s: &Status, recorder_bytes: Option<u64>) {
        let counters: Vec<Counters> = s.cameras.iter().map(Counters::of).collect();
        let restarted = self.samples.back().is_some_and(|(_, last, _)| {
            last.len() != counters.len() || counters.iter().zip(last).any(|(c, l)| c.any_below(*l))
        });
        if self.run != s.started_realtime_ns || restarted {
            self.samples.clear();
            self.run = s.started_realtime_ns;
        }
        self.samples.push_back((now, counters, recorder_bytes));
        while self.samples.len() > 2 && self.samples.get(1).is_some_and(|(t, _, _)| now.since(*t) >= WINDOW_NS) {
            self.samples.pop_front();
        }
        while self.samples.len() > 256 {
            self.samples.pop_front();
        }
    }

    /// Forgets everything (gaitd went away).
    pub fn clear(&mut self) {
        self.samples.clear();
        self.run = None;
    }

    /// Growth of camera `i`'s counters over the window.
    pub fn recent(&self, i: usize) -> Counters {
        match (self.samples.front(), self.samples.back()) {
            (Some((_, first, _)), Some((_, last, _))) => match (first.get(i), last.get(i)) {
                (Some(f), Some(l)) => l.minus(*f),
                _ => Counters::default(),
            },
            _ => Counters::default(),
        }
    }

    /// The recording's write rate over the window, bytes/s.
    pub fn record_rate(&self) -> Option<f64> {
        let (t0, _, b0) = self.samples.iter().find(|s| s.2.is_some())?;
        let (t1, _, b1) = self.samples.iter().rev().find(|s| s.2.is_some())?;
        let dt = t1.since(*t0) as f64 / 1e9;
        (dt >= 0.5).then(|| b1.unwrap_or(0).saturating_sub(b0.unwrap_or(0)) as f64 / dt)
    }
}

/// Whether gaitd can be reached.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum DaemonState {
    /// Not asked yet.
    Unknown,
    /// Answers.
    Up,
    /// Was up and went away a moment ago: waiting for it.
    Restarting,
    /// Nothing listens on its socket.
    NotRunning,
    /// Its socket refuses us.
    NoAccess,
    /// Does not answer in time or answers nonsense.
    Unresponsive,
}

/// How a status request ended, for [`Link::observe`].
#[derive(Debug, Clone, PartialEq)]
pub enum Poll {
    /// gaitd answered; its pid.
    Answered {
        /// gaitd's process id.
        pid: u32,
    },
    /// Nothing listens.
    NotRunning(String),
    /// Permission denied.
    NoAccess(String),
    /// Timeout, I/O or protocol error.
    Failed(String),
}

/// What changed at an observation.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LinkEvent {
    /// Nothing new.
    Same,
    /// gaitd answered for the first time, or again after being away.
    Came,
    /// gaitd answers with a new pid: it restarted between two polls.
    Restarted,
    /// gaitd stopped answering.
    Went,
}

/// The state machine of gaitd's reachability. `generation` grows whenever
/// the gaitd the page talks to may have changed (its shared-memory services
/// with it), so that the preview subscribers are opened anew.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Link {
    /// The state.
    pub state: DaemonState,
    /// In words.
    pub message: String,
    /// gaitd's pid while up.
    pub pid: Option<u32>,
    /// Grows when the daemon changed or went.
    pub generation: u64,
    /// When it was last seen up.
    #[serde(skip)]
    last_up: Option<MonoNs>,
}

impl Default for Link {
    fn default() -> Self {
        Link { state: DaemonState::Unknown, message: "asking gaitd".into(), pid: None, generation: 0, last_up: None }
    }
}

impl Link {
    /// Takes one poll's outcome.
    pub fn observe(&mut self, now: MonoNs, poll: &Poll) -> LinkEvent {
        let was_up = self.state == DaemonState::Up;
        match poll {
            Poll::Answered { pid } => {
                let event = match (was_up, self.pid) {
                    (true, Some(old)) if old != *pid => {
                        self.generation += 1;
                        LinkEvent::Restarted
                    }
                    (true, _) => LinkEvent::Same,
                    (false, _) => LinkEvent::Came,
                };
                self.state = DaemonState::Up;
                self.message = format!("gaitd is running (pid {pid})");
                self.pid = Some(*pid);
                self.last_up = Some(now);
                event
            }
            Poll::NotRunning(m) | Poll::NoAccess(m) | Poll::Failed(m) => {
                if was_up {
                    self.generation += 1;
                }
                let recent = self.last_up.is_some_and(|t| now.since(t) < RESTART_GRACE_NS);
                (self.state, self.message) = match poll {
                    Poll::NoAccess(_) => (DaemonState::NoAccess, format!("gaitd refuses this screen: {m}")),
                    Poll::NotRunning(_) if recent => {
                        (DaemonState::Restarting, format!("gaitd went away; waiting for it to come back ({m})"))
                    }
                    Poll::NotRunning(_) => (DaemonState::NotRunning, format!("gaitd is not running: {m}")),
                    _ => (DaemonState::Unresponsive, format!("gaitd does not answer: {m}")),
                };
                self.pid = None;
                if was_up { LinkEvent::Went } else { LinkEvent::Same }
            }
        }
    }
}

/// The calibration file as last read.
#[derive(Debug, Clone, PartialEq)]
pub enum CalibrationFile {
    /// Read and valid.
    Loaded {
        /// The file.
        path: PathBuf,
        /// Its content.
        calibration: Calibration,
    },
    /// Not there.
    Missing {
        /// Where it was looked for.
        path: PathBuf,
    },
    /// There but not valid.
    Unreadable {
        /// The file.
        path: PathBuf,
        /// Why.
        message: String,
    },
}

/// A camera's calibration state.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum CalState {
    /// Intrinsics and extrinsics.
    Calibrated,
    /// Intrinsics only: undistorted, but not placed in the room.
    IntrinsicsOnly,
    /// Calibrated for another image size than its mode.
    SizeMismatch,
    /// No entry for this camera.
    Missing,
    /// The file is unreadable.
    Unreadable,
}

/// A camera's calibration on the page.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CalibrationView {
    /// The state.
    pub state: CalState,
    /// In words.
    pub text: String,
    /// When the intrinsics were computed (UTC).
    pub date: Option<String>,
    /// Seconds since then.
    pub age_s: Option<f64>,
    /// Intrinsic reprojection RMS, px.
    pub rms_px: Option<f64>,
}

/// Seconds since the epoch of `YYYY-MM-DDTHH:MM:SSZ` (RFC 3339 in UTC,
/// what the calibration file holds); `None` when it is not that.
///
/// ```
/// use gaitrig_ui::view::parse_utc;
/// assert_eq!(parse_utc("1970-01-02T00:00:01Z"), Some(86_401));
/// assert_eq!(parse_utc("2026-12-13T20:30:00Z"), Some(1_797_193_800));
/// assert_eq!(parse_utc("2026-13-01T00:00:00Z"), None);
/// ```
pub fn parse_utc(s: &str) -> Option<i64> {
    let b = s.trim().as_bytes();
    if b.len() != 20 || b[4] != b'-' || b[7] != b'-' || b[10] != b'T' || b[13] != b':' || b[16] != b':' || b[19] != b'Z'
    {
        return None;
    }
    let num = |r: std::ops::Range<usize>| -> Option<i64> {
        let t = std::str::from_utf8(&b[r]).ok()?;
        t.bytes().all(|c| c.is_ascii_digit()).then(|| t.parse().ok()).flatten()
    };
    let (y, m, d) = (num(0..4)?, num(5..7)?, num(8..10)?);
    let (hh, mm, ss) = (num(11..13)?, num(14..16)?, num(17..19)?);
    if !(1..=12).contains(&m) || !(1..=31).contains(&d) || hh > 23 || mm > 59 || ss > 60 {
        return None;
    }
    // Howard Hinnant's days-from-civil.
    let y2 = if m <= 2 { y - 1 } else { y };
    let era = y2.div_euclid(400);
    let yoe = y2 - era * 400;
    let mp = (m + 9) % 12;
    let doy = (153 * mp + 2) / 5 + d - 1;
    let doe = yoe * 365 + yoe / 4 - yoe / 100 + doy;
    let days = era * 146_097 + doe - 719_468;
    Some(days * 86_400 + hh * 3600 + mm * 60 + ss)
}

/// A duration for people: "40 s", "12 min", "5 h", "3 days".
pub fn age_words(s: f64) -> String {
    if s < 90.0 {
        format!("{:.0} s", s.max(0.0))
    } else if s < 5400.0 {
        format!("{:.0} min", s / 60.0)
    } else if s < 172_800.0 {
        format!("{:.0} h", s / 3600.0)
    } else {
        format!("{:.0} days", s / 86_400.0)
    }
}

/// A camera's calibration state and age.
pub fn calibration_view(file: &CalibrationFile, cam: &CameraConfig, realtime_ns: i64) -> CalibrationView {
    let none = |state, text: String| CalibrationView { state, text, date: None, age_s: None, rms_px: None };
    let (path, cal) = match file {
        CalibrationFile::Loaded { path, calibration } => (path, calibration),
        CalibrationFile::Missing { path } => {
            return none(CalState::Missing, format!("not calibrated (no calibration file {})", path.display()));
        }
        CalibrationFile::Unreadable { path, message } => {
            return none(CalState::Unreadable, format!("calibration file unreadable: {message}: {}", path.display()));
        }
    };
    let Some(c) = cal.camera(&cam.id) else {
        return none(CalState::Missing, format!("not calibrated (no entry in {})", path.display()));
    };
    let age_s = parse_utc(&c.date).map(|t| (realtime_ns as f64 / 1e9 - t as f64).max(0.0));
    let when = age_s.map_or_else(|| "at an unknown date".to_string(), |a| format!("{} ago", age_words(a)));
    let (state, text) = if (c.image_width, c.image_height) != (cam.mode.width, cam.mode.height) {
        (
            CalState::SizeMismatch,
            format!(
                "calibrated for {}x{}, but the camera runs {}x{}: calibrate again",
                c.image_width, c.image_height, cam.mode.width, cam.mode.height
            ),
        )
    } else if c.extrinsics.is_some() {
        (CalState::Calibrated, format!("calibrated {when} ({:.2} px RMS), placed in the room", c.rms_px))
    } else {
        (CalState::IntrinsicsOnly, format!("intrinsics {when} ({:.2} px RMS); no extrinsics yet", c.rms_px))
    };
    CalibrationView { state, text, date: Some(c.date.clone()), age_s, rms_px: Some(c.rms_px) }
}

/// Exposure and gain as the rig file sets them.
pub fn exposure_and_gain(cam: &CameraConfig, source: SourceKind) -> (String, String) {
    if source == SourceKind::Synthetic {
        return ("rendered".into(), "rendered".into());
    }
    let int = |k: &str| match cam.controls.get(k) {
        Some(ControlValue::Int(v)) => Some(*v),
        Some(ControlValue::Bool(b)) => Some(i64::from(*b)),
        None => None,
    };
    // V4L2: auto_exposure 1 = manual; exposure_time_absolute in 100 µs units.
    let exposure = match (int("auto_exposure"), int("exposure_time_absolute")) {
        (Some(1), Some(t)) => format!("{:.1} ms (manual)", t as f64 / 10.0),
        (Some(1), None) => "manual (camera's value)".into(),
        (Some(_), _) | (None, None) => "auto".into(),
        (None, Some(t)) => format!("{:.1} ms", t as f64 / 10.0),
    };
    let gain = int("gain").map_or_else(|| "camera's default".into(), |g| g.to_string());
    (exposure, gain)
}

/// The recorder tap's status as gaitd reports it (read through serde).
#[derive(Debug, Clone, Default, PartialEq, Deserialize)]
#[serde(default)]
pub struct RecorderTap {
    /// The file.
    pub file: PathBuf,
    /// `recording`, `finishing`, `finished` or `failed`.
    pub state: String,
    /// Bytes written.
    pub bytes: u64,
    /// Per camera.
    pub cameras: Vec<RecorderCamera>,
    /// The error that ended it.
    pub error: Option<String>,
}

/// One camera of [`RecorderTap`].
#[derive(Debug, Clone, Default, PartialEq, Deserialize)]
#[serde(default)]
pub struct RecorderCamera {
    /// Camera id.
    pub camera: String,
    /// Frames written.
    pub written: u64,
    /// Frames the recorder dropped.
    pub dropped: u64,
}

/// The taps of a status, read by name.
#[derive(Debug, Clone, Default)]
pub struct Taps {
    /// Frameset assembly.
    pub sync: Option<SyncStatus>,
    /// The recorder.
    pub recorder: Option<RecorderTap>,
}

impl Taps {
    /// Reads the taps this page shows; a tap whose status does not read is left out.
    pub fn of(s: &Status) -> Taps {
        fn read<T: serde::Serialize, U: serde::de::DeserializeOwned>(v: &T) -> Option<U> {
            serde_json::to_value(v).ok().and_then(|v| serde_json::from_value(v).ok())
        }
        let mut taps = Taps::default();
        for tap in &s.taps {
            match tap {
                gaitrig_core::tap::TapStatus::Framesets(sync) => taps.sync = read(sync),
                gaitrig_core::tap::TapStatus::Recorder(r) => taps.recorder = read(r),
                _ => {}
            }
        }
        taps
    }
}

/// Free space where recordings go.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct DiskSpace {
    /// Bytes available to gaitd.
    pub free_bytes: u64,
    /// Size of the file system.
    pub total_bytes: u64,
}

/// Free space of the file system holding `path` (or its nearest existing parent).
pub fn disk_space(path: &Path) -> Option<DiskSpace> {
    let mut p = path;
    loop {
        if let Ok(st) = nix::sys::statvfs::statvfs(p) {
            let f = st.fragment_size();
            return Some(DiskSpace { free_bytes: st.blocks_available() * f, total_bytes: st.blocks() * f });
        }
        p = p.parent()?;
    }
}

/// The recording on the page.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RecordingView {
    /// The file.
    pub file: String,
    /// Its name.
    pub name: String,
    /// The recorder's state.
    pub state: String,
    /// Seconds since capture started.
    pub elapsed_s: f64,
    /// Bytes written.
    pub bytes: u64,
    /// Frames written, all cameras.
    pub frames_written: u64,
    /// Frames the recorder dropped, all cameras.
    pub frames_dropped: u64,
    /// Free space on its disk.
    pub free_bytes: Option<u64>,
    /// Write rate over the last seconds, bytes/s.
    pub rate_bytes_s: Option<f64>,
    /// Seconds until the disk is full at this rate.
    pub time_left_s: Option<f64>,
    /// What ended it, if anything.
    pub error: Option<String>,
}

/// One camera on the page.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CameraView {
    /// Camera id (its name on the page).
    pub id: String,
    /// Rig index (the live feed's image messages carry it).
    pub index: usize,
    /// State.
    pub state: Option<CameraState>,
    /// Measured fps.
    pub fps: f64,
    /// Configured fps.
    pub target_fps: Option<f64>,
    /// Frames in this run.
    pub frames: u64,
    /// Lost frames (sequence gaps) in this run.
    pub lost: u64,
    /// Frames not published in this run.
    pub dropped: u64,
    /// Corrupt frames in this run.
    pub corrupt: u64,
    /// Exposure phase against the rig tick, ms.
    pub phase_ms: Option<f64>,
    /// Exposure as set.
    pub exposure: String,
    /// Gain as set.
    pub gain: String,
    /// Health.
    pub health: Health,
    /// Calibration.
    pub calibration: CalibrationView,
    /// The latest overlay, when overlays are allowed.
    pub overlay: Option<Overlay>,
}

/// The phase alignment job.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
#[serde(tag = "state", rename_all = "snake_case")]
pub enum AlignView {
    /// Not run.
    #[default]
    Idle,
    /// Running.
    Running {
        /// Restarts so far.
        restarts: u32,
        /// Seconds since it began.
        elapsed_s: f64,
    },
    /// Finished.
    Done {
        /// Every camera on the tick.
        aligned: bool,
        /// Restarts it took.
        restarts: u32,
        /// In words.
        message: String,
    },
}

/// The last start/stop/record request from this screen.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ActionView {
    /// What was asked.
    pub what: String,
    /// Whether gaitd did it.
    pub ok: bool,
    /// gaitd's answer or the error.
    pub message: String,
}

/// Everything on the page.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PageModel {
    /// [`MODEL_VERSION`].
    pub version: u32,
    /// gaitd's reachability.
    pub daemon: Link,
    /// Rig name.
    pub rig: Option<String>,
    /// Source kind.
    pub source: Option<SourceKind>,
    /// gaitd's version.
    pub gaitd_version: Option<String>,
    /// Capture runs.
    pub capturing: bool,
    /// Seconds since it started.
    pub capturing_for_s: Option<f64>,
    /// The recording, if the run records.
    pub recording: Option<RecordingView>,
    /// Free space where recordings go.
    pub disk: Option<DiskSpace>,
    /// Frameset completeness, 0..1.
    pub completeness: Option<f64>,
    /// The frameset assembly's warnings.
    pub sync_warnings: Vec<String>,
    /// The phase tolerance, ms.
    pub phase_tolerance_ms: Option<f64>,
    /// Per camera.
    pub cameras: Vec<CameraView>,
    /// Phase alignment.
    pub align: AlignView,
    /// The last action.
    pub action: Option<ActionView>,
    /// Overlays may be shown (not while recording).
    pub overlays_allowed: bool,
    /// Preview refresh, frames per second.
    pub preview_fps: f64,
    /// Problems of this screen itself (rig file unreadable, ...).
    pub problems: Vec<String>,
}

/// What [`build`] takes.
pub struct Inputs<'a> {
    /// Realtime now, ns (calibration ages).
    pub realtime_ns: i64,
    /// gaitd's reachability.
    pub link: &'a Link,
    /// Its last status, when up.
    pub status: Option<&'a Status>,
    /// The rig file.
    pub rig: Option<&'a RigConfig>,
    /// The calibration file.
    pub calibration: &'a CalibrationFile,
    /// Recent counters.
    pub history: &'a History,
    /// Free space where recordings go.
    pub disk: Option<DiskSpace>,
    /// Phase alignment.
    pub align: &'a AlignView,
    /// The last action.
    pub action: Option<&'a ActionView>,
    /// The latest overlay per camera id.
    pub overlays: &'a dyn Fn(&str) -> Option<Overlay>,
    /// Preview refresh.
    pub preview_fps: f64,
    /// Problems of this screen.
    pub problems: Vec<String>,
}

impl std::fmt::Debug for Inputs<'_> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Inputs")
            .field("link", self.link)
            .field("status", &self.status.is_some())
            .finish_non_exhaustive()
    }
}

/// The page model; see the module docs.
pub fn build(i: Inputs<'_>) -> PageModel {
    let status = i.status.filter(|_| i.link.state == DaemonState::Up);
    let taps = status.map(Taps::of).unwrap_or_default();
    let capturing = status.is_some_and(|s| s.capturing);
    let recording_on = status.is_some_and(|s| s.capturing && s.recording.is_some());
    let tolerance = i.rig.map(|r| r.sync.phase_tolerance_ms);
    // Camera list: gaitd's when up, else the rig file's.
    let ids: Vec<String> = match (status, i.rig) {
        (Some(s), _) => s.cameras.iter().map(|c| c.id.clone()).collect(),
        (None, Some(r)) => r.cameras.iter().map(|c| c.id.clone()).collect(),
        (None, None) => Vec::new(),
    };
    let source = status.map(|s| s.source).or(i.rig.map(|r| r.rig.source));
    let cameras = ids
        .iter()
        .enumerate()
        .map(|(index, id)| {
            let cfg = i.rig.and_then(|r| r.camera(id));
            let st = status.and_then(|s| s.cameras.iter().find(|c| &c.id == id));
            let phase_ms =
                taps.sync.as_ref().and_then(|s| s.cameras.get(index)).and_then(|c| c.phase_us).map(|p| p / 1e3);
            let target_fps = cfg.map(|c| f64::from(c.mode.fps));
            let health = match st {
                Some(c) => camera_health(
                    c,
                    &HealthInputs {
                        capturing,
                        target_fps,
                        recent: i.history.recent(index),
                        phase_ms: if capturing { phase_ms } else { None },
                        phase_tolerance_ms: tolerance.unwrap_or(0.0),
                        frame_timeout_ms: i.rig.map_or(1000, |r| r.rig.frame_timeout_ms),
                    },
                ),
                None => Health { colour: Colour::Grey, reason: i.link.message.clone() },
            };
            let (exposure, gain) = cfg.map_or_else(
                || ("unknown".into(), "unknown".into()),
                |c| exposure_and_gain(c, source.unwrap_or(SourceKind::V4l2)),
            );
            let calibration = cfg.map_or_else(
                || CalibrationView {
                    state: CalState::Missing,
                    text: "not in the rig file".into(),
                    date: None,
                    age_s: None,
                    rms_px: None,
                },
                |c| calibration_view(i.calibration, c, i.realtime_ns),
            );
            CameraView {
                id: id.clone(),
                index,
                state: st.map(|c| c.state),
                fps: st.map_or(0.0, |c| c.fps),
                target_fps,
                frames: st.map_or(0, |c| c.frames),
                lost: st.map_or(0, |c| c.lost),
                dropped: st.map_or(0, |c| c.publish_dropped),
                corrupt: st.map_or(0, |c| c.corrupt),
                phase_ms: if capturing { phase_ms } else { None },
                exposure,
                gain,
                health,
                calibration,
                overlay: if recording_on { None } else { (i.overlays)(id) },
            }
        })
        .collect();
    let recording = status.filter(|s| s.capturing).and_then(|s| {
        let file = s.recording.as_ref()?;
        let rec = taps.recorder.clone().unwrap_or_default();
        let rate = i.history.record_rate();
        let free = i.disk.map(|d| d.free_bytes);
        Some(RecordingView {
            file: file.display().to_string(),
            name: file.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default(),
            state: if rec.state.is_empty() { "starting".into() } else { rec.state.clone() },
            elapsed_s: s.capturing_for_s.unwrap_or(0.0),
            bytes: rec.bytes,
            frames_written: rec.cameras.iter().map(|c| c.written).sum(),
            frames_dropped: rec.cameras.iter().map(|c| c.dropped).sum(),
            free_bytes: free,
            rate_bytes_s: rate,
            time_left_s: match (free, rate) {
                (Some(f), Some(r)) if r > 0.0 => Some(f as f64 / r),
                _ => None,
            },
            error: rec.error.clone(),
        })
    });
    PageModel {
        version: MODEL_VERSION,
        daemon: i.link.clone(),
        rig: status.map(|s| s.rig.clone()).or(i.rig.map(|r| r.rig.name.clone())),
        source,
        gaitd_version: status.map(|s| s.version.clone()),
        capturing,
        capturing_for_s: status.and_then(|s| s.capturing_for_s),
        recording,
        disk: i.disk,
        completeness: taps.sync.as_ref().filter(|s| s.framesets > 0).map(|s| s.completeness),
        sync_warnings: taps.sync.map(|s| s.warnings).unwrap_or_default(),
        phase_tolerance_ms: tolerance,
        cameras,
        align: i.align.clone(),
        action: i.action.cloned(),
        overlays_allowed: !recording_on,
        preview_fps: i.preview_fps,
        problems: i.problems,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn cam(state: CameraState) -> CameraStatus {
        CameraStatus {
            id: "cam1".into(),
            state,
            frames: 600,
            fps: 60.0,
            lost: 0,
            corrupt: 0,
            publish_dropped: 0,
            timeouts: 0,
            reopened: 0,
            bytes: 0,
            last_sequence: Some(599),
            last_capture_ns: Some(1),
            error: None,
        }
    }

    fn inputs() -> HealthInputs {
        HealthInputs {
            capturing: true,
            target_fps: Some(60.0),
            phase_tolerance_ms: 1.0,
            frame_timeout_ms: 1000,
            ..HealthInputs::default()
        }
    }

    #[test]
    fn colours_and_words() {
        let h = inputs();
        let mut lost = cam(CameraState::Lost);
        lost.error = Some("ENODEV: device gone".into());
        let r = camera_health(&lost, &h);
        assert_eq!(r.colour, Colour::Red);
        assert!(r.reason.contains("unplugged") && r.reason.contains("ENODEV"), "{}", r.reason);
        assert_eq!(camera_health(&cam(CameraState::Failed), &h).colour, Colour::Red);
        assert!(camera_health(&cam(CameraState::Stalled), &h).reason.contains("1000 ms"));
        assert_eq!(camera_health(&cam(CameraState::Idle), &h).colour, Colour::Amber);
        let idle = camera_health(&cam(CameraState::Idle), &HealthInputs { capturing: false, ..inputs() });
        assert_eq!((idle.colour, idle.reason.as_str()), (Colour::Grey, "idle: capture is stopped"));
        let mut slow = cam(CameraState::Streaming);
        slow.fps = 55.0;
        assert_eq!(camera_health(&slow, &h).colour, Colour::Amber);
        slow.fps = 30.0;
        let r = camera_health(&slow, &h);
        assert_eq!(r.colour, Colour::Red);
        assert!(r.reason.contains("30.0 fps") && r.reason.contains("60 fps"), "{}", r.reason);
        // Too early to judge the rate.
        slow.frames = 10;
        assert_eq!(camera_health(&slow, &h).colour, Colour::Green);
        let off = HealthInputs { phase_ms: Some(-3.25), ..inputs() };
        let r = camera_health(&cam(CameraState::Streaming), &off);
        assert_eq!(r.colour, Colour::Amber);
        assert!(r.reason.contains("-3.25 ms off the rig tick"), "{}", r.reason);
        // Several findings: the worst first, all said.
        let mut both = cam(CameraState::Streaming);
        both.fps = 20.0;
        let r =
            camera_health(&both, &HealthInputs { recent: Counters { dropped: 2, ..Default::default() }, ..inputs() });
        assert_eq!(r.colour, Colour::Red);
        assert!(r.reason.starts_with("runs at 20.0") && r.reason.contains("2 frames not published"), "{}", r.reason);
    }

    fn status(lost: u64, started: i64) -> Status {
        Status {
            rig: "r".into(),
            source: SourceKind::Synthetic,
            config: "r.toml".into(),
            service_prefix: "p".into(),
            pid: 1,
            version: "0".into(),
            capturing: true,
            capturing_for_s: Some(1.0),
            started_realtime_ns: Some(started),
            recording: None,
            runs: 1,
            cameras: vec![CameraStatus { lost, ..cam(CameraState::Streaming) }],
            taps: Default::default(),
        }
    }

    #[test]
    fn history_sees_only_recent_growth_and_starts_over_with_a_run() {
        let mut h = History::default();
        let s = |n: u64| MonoNs(n * 1_000_000_000);
        h.record(s(0), &status(5, 1), Some(0));
        h.record(s(1), &status(8, 1), Some(1_000));
        assert_eq!(h.recent(0).lost, 3);
        assert_eq!(h.record_rate(), Some(1_000.0));
        for t in 2..10 {
            h.record(s(t), &status(8, 1), Some(1_000 * t));
        }
        assert_eq!(h.recent(0).lost, 0, "the loss is older than the window");
        assert!((h.record_rate().unwrap() - 1_000.0).abs() < 1e-9);
        h.record(s(10), &status(2, 2), None);
        assert_eq!(h.recent(0).lost, 0);
        assert_eq!(h.record_rate(), None);
        assert_eq!(h.recent(7), Counters::default());
    }

    #[test]
    fn link_states() {
        let mut l = Link::default();
        let t = |s: u64| MonoNs(s * 1_000_000_000);
        assert_eq!(l.observe(t(0), &Poll::NotRunning("no socket".into())), LinkEvent::Same);
        assert_eq!(l.state, DaemonState::NotRunning);
        assert_eq!(l.observe(t(1), &Poll::Answered { pid: 10 }), LinkEvent::Came);
        assert_eq!((l.state, l.generation), (DaemonState::Up, 0));
        assert_eq!(l.observe(t(2), &Poll::Answered { pid: 10 }), LinkEvent::Same);
        assert_eq!(l.observe(t(3), &Poll::Answered { pid: 11 }), LinkEvent::Restarted);
        assert_eq!(l.generation, 1);
        assert_eq!(l.observe(t(4), &Poll::NotRunning("gone".into())), LinkEvent::Went);
        assert_eq!((l.state, l.generation), (DaemonState::Restarting, 2));
        assert!(l.message.contains("waiting"), "{}", l.message);
        l.observe(t(40), &Poll::NotRunning("gone".into()));
        assert_eq!(l.state, DaemonState::NotRunning);
        l.observe(t(41), &Poll::NoAccess("group".into()));
        assert_eq!(l.state, DaemonState::NoAccess);
        l.observe(t(42), &Poll::Failed("timed out".into()));
        assert_eq!(l.state, DaemonState::Unresponsive);
        assert_eq!(l.observe(t(43), &Poll::Answered { pid: 12 }), LinkEvent::Came);
    }

    #[test]
    fn calibration_states() {
        use gaitrig_core::calibration::{CameraCalibration, Extrinsics};
        let text =
            std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/../../firmware-config/synthetic.toml"))
                .unwrap();
        let rig = gaitrig_core::config::parse(&text, Path::new("synthetic.toml")).unwrap();
        let c0 = &rig.cameras[0];
        let mut cal = Calibration::default();
        let k = gaitrig_core::camera::Intrinsics {
            width: 1920,
            height: 1080,
            fx: 1000.0,
            fy: 1000.0,
            cx: 960.0,
            cy: 540.0,
        };
        cal.upsert(CameraCalibration::new("cam0", &k, &Default::default(), 0.21, 20, "2026-12-10T00:00:00Z"));
        let file = CalibrationFile::Loaded { path: "cal.toml".into(), calibration: cal.clone() };
        let now = parse_utc("2026-12-13T00:00:00Z").unwrap() * 1_000_000_000;
        let v = calibration_view(&file, c0, now);
        assert_eq!(v.state, CalState::IntrinsicsOnly);
        assert_eq!(v.age_s, Some(3.0 * 86_400.0));
        assert!(v.text.contains("3 days ago") && v.text.contains("0.21 px"), "{}", v.text);
        cal.cameras[0].extrinsics =
            Some(Extrinsics { rvec: [0.0; 3], tvec: [0.0; 3], rms_px: 0.3, date: String::new() });
        let file = CalibrationFile::Loaded { path: "cal.toml".into(), calibration: cal.clone() };
        assert_eq!(calibration_view(&file, c0, now).state, CalState::Calibrated);
        assert_eq!(calibration_view(&file, &rig.cameras[1], now).state, CalState::Missing);
        cal.cameras[0].image_width = 1280;
        let file = CalibrationFile::Loaded { path: "cal.toml".into(), calibration: cal };
        let v = calibration_view(&file, c0, now);
        assert_eq!(v.state, CalState::SizeMismatch);
        assert!(v.text.contains("1280x1080") && v.text.contains("1920x1080"), "{}", v.text);
        let v = calibration_view(&CalibrationFile::Missing { path: "/x/cal.toml".into() }, c0, now);
        assert!(v.text.contains("/x/cal.toml"), "{}", v.text);
    }

    #[test]
    fn exposure_words() {
        let text =
            std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/../../firmware-config/rig.toml")).unwrap();
        let rig = gaitrig_core::config::parse(&text, Path::new("rig.toml")).unwrap();
        let (e, g) = exposure_and_gain(&rig.cameras[0], SourceKind::V4l2);
        assert!(e.ends_with("ms (manual)"), "{e}");
        assert!(!g.is_empty());
        assert_eq!(exposure_and_gain(&rig.cameras[0], SourceKind::Synthetic).0, "rendered");
        let mut c = rig.cameras[0].clone();
        c.controls.clear();
        assert_eq!(exposure_and_gain(&c, SourceKind::V4l2), ("auto".to_string(), "camera's default".to_string()));
    }

    proptest! {
        /// parse_utc inverts core's utc_string from 1906 to 2255.
        #[test]
        fn utc_round_trip(secs in -2_000_000_000i64..9_000_000_000) {
            let s = gaitrig_core::calibration::utc_string(secs * 1_000_000_000);
            prop_assert_eq!(parse_utc(&s), Some(secs), "{}", s);
        }

        /// Every camera state gets a colour and a sentence.
        #[test]
        fn every_state_has_words(state in 0u8..6, capturing in any::<bool>(), fps in 0.0f64..100.0, lost in 0u64..5) {
            let states = [CameraState::Idle, CameraState::Streaming, CameraState::Stalled, CameraState::Lost, CameraState::Failed, CameraState::Ended];
            let mut c = cam(states[state as usize]);
            c.fps = fps;
            let h = camera_health(&c, &HealthInputs { capturing, recent: Counters { lost, ..Default::default() }, ..inputs() });
            prop_assert!(!h.reason.is_empty());
            if matches!(c.state, CameraState::Lost | CameraState::Failed | CameraState::Stalled) {
                prop_assert_eq!(h.colour, Colour::Red);
            }
        }
    }
}
