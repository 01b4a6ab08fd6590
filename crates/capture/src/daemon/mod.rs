//! The capture daemon's wiring: capture threads, taps and status.
//!
//! [`Daemon::new`] opens every camera and spawns its capture thread (which
//! creates the camera's shared-memory services at once, so subscribers can
//! connect before capture starts). [`Daemon::start`] and [`Daemon::stop`]
//! start and stop all cameras together; a camera that fails is reported and
//! the others go on. [`Daemon::status`] snapshots the counters.

pub mod capture;
pub mod logging;
pub mod notify;
pub mod rt;
pub mod signals;
pub mod stats;

use crate::publish::{ServiceSizing, check_shm_space};
use capture::{CaptureContext, Command};
use crossbeam_channel::{Sender, bounded};
use gaitrig_core::clock::SharedClock;
use gaitrig_core::config::{RigConfig, SourceKind};
use gaitrig_core::source::FrameSource;
use gaitrig_core::tap::status::{RecorderStats, SyncStatus, TriggerBoxStatus, UndistortStatus};
use gaitrig_core::tap::{FrameTap, StartOptions, TapError, TapFactory, TapStatus};
use serde::{Deserialize, Serialize};
use stats::{CameraState, CameraStats, CameraStatus};
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::thread::JoinHandle;
use std::time::Duration;
use tracing::{info, warn};

/// Errors of the daemon.
#[derive(Debug, thiserror::Error)]
pub enum DaemonError {
    /// Shared memory cannot hold the services.
    #[error(transparent)]
    Publish(#[from] crate::publish::PublishError),
    /// A thread could not be spawned.
    #[error("cannot spawn capture thread for camera {camera}: {source}")]
    Spawn {
        /// Camera id.
        camera: String,
        /// The OS error.
        source: std::io::Error,
    },
    /// No camera of that id in this rig.
    #[error("no camera {camera:?} in this rig")]
    UnknownCamera {
        /// The id asked for.
        camera: String,
    },
    /// A camera's stream did not start again.
    #[error("camera {camera} did not restart: {source}")]
    Restart {
        /// Camera id.
        camera: String,
        /// What its capture thread reported.
        source: Arc<capture::CaptureError>,
    },
    /// A camera's capture thread could not set up its publisher.
    #[error("camera {camera}: {source}")]
    Setup {
        /// Camera id.
        camera: String,
        /// What its capture thread reported.
        source: Arc<capture::CaptureError>,
    },
    /// A capture thread is gone.
    #[error("capture thread of camera {camera} is not answering")]
    ThreadGone {
        /// Camera id.
        camera: String,
    },
    /// Starting a tap (e.g. opening a recording) failed.
    #[error(transparent)]
    Tap(#[from] TapError),
}

/// Daemon-wide settings that are not in the rig file.
#[derive(Debug, Clone)]
pub struct DaemonOptions {
    /// The configuration file this daemon runs.
    pub config_path: PathBuf,
    /// iceoryx2 service prefix (overrides `publish.service_prefix`).
    pub service_prefix: String,
    /// The shared-memory filesystem to check for room.
    pub shm_path: PathBuf,
}

struct CameraThread {
    id: String,
    stats: Arc<CameraStats>,
    commands: Sender<Command>,
    handle: Option<JoinHandle<()>>,
}

/// The capture daemon.
pub struct Daemon {
    config: RigConfig,
    options: DaemonOptions,
    clock: SharedClock,
    cameras: Vec<CameraThread>,
    taps: Arc<[Arc<dyn FrameTap>]>,
    tap_factories: Vec<TapFactory>,
    run: Option<RunInfo>,
    runs: u64,
}

impl std::fmt::Debug for Daemon {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Daemon").field("rig", &self.config.rig.name).field("run", &self.run).finish_non_exhaustive()
    }
}

#[derive(Debug, Clone)]
struct RunInfo {
    started_mono_ns: u64,
    started_realtime_ns: i64,
    options: StartOptions,
}

/// Whether a start or stop changed anything.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct Outcome {
    /// False when the daemon was already in the asked state.
    pub changed: bool,
    /// A plain sentence for the operator.
    pub message: String,
}

/// Daemon-wide status.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Status {
    /// Rig name.
    pub rig: String,
    /// Source kind.
    pub source: SourceKind,
    /// The configuration file.
    pub config: PathBuf,
    /// iceoryx2 service prefix.
    pub service_prefix: String,
    /// Process id.
    pub pid: u32,
    /// Software version.
    pub version: String,
    /// Whether capture runs.
    pub capturing: bool,
    /// Seconds since capture started.
    pub capturing_for_s: Option<f64>,
    /// Start time of the run, CLOCK_REALTIME ns.
    pub started_realtime_ns: Option<i64>,
    /// The recording of this run, if any.
    pub recording: Option<PathBuf>,
    /// Runs since the daemon started.
    pub runs: u64,
    /// Per camera.
    pub cameras: Vec<CameraStatus>,
    /// Per tap of the run (recorder, framesets, undistortion, ...), typed by kind.
    pub taps: Vec<TapStatus>,
}

impl Status {
    /// The recorder's counters, when this run records.
    pub fn recorder(&self) -> Option<&RecorderStats> {
        self.taps.iter().find_map(|t| match t {
            TapStatus::Recorder(s) => Some(s),
            _ => None,
        })
    }
    /// Frameset assembly's counters, while capturing.
    pub fn framesets(&self) -> Option<&SyncStatus> {
        self.taps.iter().find_map(|t| match t {
            TapStatus::Framesets(s) => Some(s),
            _ => None,
        })
    }
    /// The undistortion's counters, when cameras are calibrated.
    pub fn undistort(&self) -> Option<&UndistortStatus> {
        self.taps.iter().find_map(|t| match t {
            TapStatus::Undistort(s) => Some(s),
            _ => None,
        })
    }
    /// The status as a table for people (`gaitctl status`): the daemon, one
    /// line per camera, then each tap in its own words.
    pub fn to_text(&self) -> String {
        use std::fmt::Write;
        let s = self;
        let mut out = String::new();
        let state = match (s.capturing, s.capturing_for_s) {
            (true, Some(t)) => format!("capturing for {t:.1} s"),
            _ => "stopped".to_string(),
        };
        let _ = writeln!(out, "rig {} ({:?}), gaitd {} pid {}: {state}", s.rig, s.source, s.version, s.pid);
        if let Some(r) = &s.recording {
            let _ = writeln!(out, "recording to {}", r.display());
        }
        let _ = writeln!(
            out,
            "{:<10} {:<10} {:>8} {:>7} {:>6} {:>7} {:>7} {:>8} {:>10} {:>16}",
            "camera", "state", "frames", "fps", "lost", "corrupt", "dropped", "timeouts", "last seq", "last ts (s)"
        );
        for c in &s.cameras {
            let _ = writeln!(
                out,
                "{:<10} {:<10} {:>8} {:>7.2} {:>6} {:>7} {:>7} {:>8} {:>10} {:>16}",
                c.id,
                format!("{:?}", c.state).to_lowercase(),
                c.frames,
                c.fps,
                c.lost,
                c.corrupt,
                c.publish_dropped,
                c.timeouts,
                c.last_sequence.map(|v| v.to_string()).unwrap_or_else(|| "-".into()),
                c.last_capture_ns.map(|v| format!("{:.6}", v as f64 / 1e9)).unwrap_or_else(|| "-".into()),
            );
            if let Some(e) = &c.error {
                let _ = writeln!(out, "           ! {e}");
            }
        }
        for t in &s.taps {
            out.push_str(&t.to_text());
        }
        out
    }

    /// The trigger box's state, when it is open.
    pub fn trigger_box(&self) -> Option<&TriggerBoxStatus> {
        self.taps.iter().find_map(|t| match t {
            TapStatus::TriggerBox(s) => Some(s),
            _ => None,
        })
    }
}

/// Checks, before any camera is opened, that shared memory can hold the services.
pub fn preflight(config: &RigConfig, options: &DaemonOptions) -> Result<(), DaemonError> {
    let sizing = ServiceSizing::from_config(&config.publish);
    check_shm_space(&options.shm_path, sizing.bytes() * config.cameras.len() as u64)?;
    Ok(())
}

impl Daemon {
    /// Checks shared memory, opens the cameras and spawns their threads.
    pub fn new(
        config: RigConfig,
        options: DaemonOptions,
        clock: SharedClock,
        sources: Vec<Box<dyn FrameSource>>,
    ) -> Result<Daemon, DaemonError> {
        let sizing = ServiceSizing::from_config(&config.publish);
        let needed = sizing.bytes() * config.cameras.len() as u64;
        check_shm_space(&options.shm_path, needed)?;
        info!(
            cameras = config.cameras.len(),
            shm_mib = needed >> 20,
            "shared memory: {} slots of {} KiB per camera",
            sizing.publisher_slots(),
            sizing.max_payload_bytes >> 10
        );
        let mut cameras = Vec::with_capacity(sources.len());
        let mut readies = Vec::new();
        for (index, (mut source, cam)) in sources.into_iter().zip(&config.cameras).enumerate() {
            let stats = Arc::new(CameraStats::default());
            match source.open() {
                Ok(info) => {
                    info!(camera = %cam.id, "{}: {}x{} at {:.2} fps", info.description, info.width, info.height, 1e9 / info.frame_period_ns as f64)
                }
                Err(e) => {
                    let why = gaitrig_core::error::chain(&e);
                    warn!(camera = %cam.id, "cannot open camera: {why}");
                    stats.set_state(CameraState::Failed);
                    stats.set_error(Some(why));
                }
            }
            let (tx, rx) = bounded(8);
            let (ready_tx, ready_rx) = bounded(1);
            let ctx = CaptureContext {
                camera_id: cam.id.clone(),
                camera_index: index as u16,
                source,
                stats: Arc::clone(&stats),
                clock: clock.clone(),
                prefix: options.service_prefix.clone(),
                sizing,
                frame_timeout: Duration::from_millis(config.rig.frame_timeout_ms),
                commands: rx,
                ready: ready_tx,
            };
            let handle = std::thread::Builder::new()
                .name(format!("cap-{}", cam.id))
                .spawn(move || capture::run(ctx))
                .map_err(|source| DaemonError::Spawn { camera: cam.id.clone(), source })?;
            readies.push((cam.id.clone(), ready_rx));
            cameras.push(CameraThread { id: cam.id.clone(), stats, commands: tx, handle: Some(handle) });
        }
        for (id, ready) in readies {
            match ready.recv_timeout(Duration::from_secs(10)) {
                Ok(Ok(())) => {}
                Ok(Err(source)) => return Err(DaemonError::Setup { camera: id, source }),
                Err(_) => return Err(DaemonError::ThreadGone { camera: id }),
            }
        }
        Ok(Daemon {
            config,
            options,
            clock,
            cameras,
            taps: Arc::from(Vec::new()),
            tap_factories: Vec::new(),
            run: None,
            runs: 0,
        })
    }

    /// Adds a factory of taps for every run.
    pub fn add_tap_factory(&mut self, f: TapFactory) {
        self.tap_factories.push(f);
    }

    /// The configuration.
    pub fn config(&self) -> &RigConfig {
        &self.config
    }

    /// Per-camera counters (for the watchdog and tests).
    pub fn camera_stats(&self) -> Vec<(String, Arc<CameraStats>)> {
        self.cameras.iter().map(|c| (c.id.clone(), Arc::clone(&c.stats))).collect()
    }

    /// Whether capture runs.
    pub fn is_capturing(&self) -> bool {
        self.run.is_some()
    }

    /// Starts all cameras. A second start answers plainly and changes nothing.
    pub fn start(&mut self, options: StartOptions) -> Result<Outcome, DaemonError> {
        if let Some(run) = &self.run {
            let secs = self.clock.now().0.saturating_sub(run.started_mono_ns) as f64 / 1e9;
            return Ok(Outcome {
                changed: false,
                message: format!("already capturing (for {secs:.1} s); nothing changed"),
            });
        }
        // Release the previous run's taps first: they may hold services (the
        // frameset publisher) that the new run's taps create again.
        self.taps = Arc::from(Vec::new());
        let mut taps: Vec<Arc<dyn FrameTap>> = Vec::new();
        for f in &self.tap_factories {
            match f(&options, &self.config) {
                Ok(t) => taps.extend(t),
                Err(e) => {
                    for t in &taps {
                        t.start_failed();
                    }
                    return Err(e.into());
                }
            }
        }
        self.taps = Arc::from(taps);
        let mut acks = Vec::new();
        for cam in &self.cameras {
            let (tx, rx) = bounded(1);
            if cam.commands.send(Command::Start { taps: Arc::clone(&self.taps), ack: tx }).is_err() {
                return Err(DaemonError::ThreadGone { camera: cam.id.clone() });
            }
            acks.push((cam.id.clone(), rx));
        }
        let mut failed = Vec::new();
        for (id, rx) in acks {
            match rx.recv_timeout(Duration::from_secs(10)) {
                Ok(Ok(())) => {}
                Ok(Err(e)) => failed.push(format!("{id}: {}", gaitrig_core::error::chain(&*e))),
                Err(_) => failed.push(format!("{id}: no answer from its capture thread")),
            }
        }
        self.runs += 1;
        self.run = Some(RunInfo {
            started_mono_ns: self.clock.now().0,
            started_realtime_ns: self.clock.realtime_ns(),
            options,
        });
        let n = self.cameras.len();
        if n > 0 && failed.len() == n {
            // Nothing captures: the taps' files (an empty recording) go.
            for t in self.taps.iter() {
                t.start_failed();
            }
        }
        let message = if failed.is_empty() {
            format!("capturing from {n} cameras")
        } else {
            format!("capturing from {} of {n} cameras; not started: {}", n - failed.len(), failed.join("; "))
        };
        info!("{message}");
        Ok(Outcome { changed: true, message })
    }

    /// Stops all cameras. Stopping when stopped answers plainly.
    pub fn stop(&mut self) -> Result<Outcome, DaemonError> {
        if self.run.is_none() {
            return Ok(Outcome { changed: false, message: "not capturing; nothing to stop".into() });
        }
        let mut acks = Vec::new();
        for cam in &self.cameras {
            let (tx, rx) = bounded(1);
            if cam.commands.send(Command::Stop { ack: tx }).is_ok() {
                acks.push((cam.id.clone(), rx));
            }
        }
        for (id, rx) in acks {
            if rx.recv_timeout(Duration::from_secs(10)).is_err() {
                warn!(camera = %id, "capture thread did not confirm the stop");
            }
        }
        for tap in self.taps.iter() {
            tap.capture_stopped();
        }
        let frames: u64 = self.cameras.iter().map(|c| c.stats.frames.load(std::sync::atomic::Ordering::Relaxed)).sum();
        self.run = None;
        let message = format!("stopped; {frames} frames published in this run");
        info!("{message}");
        Ok(Outcome { changed: true, message })
    }

    /// Restarts one camera's stream (stop, then start with this run's taps),
    /// so that a free-running UVC camera picks a new exposure phase. Used by
    /// `gaitctl sync --align-phase`. The camera's run counters start over.
    pub fn restart_camera(&mut self, id: &str) -> Result<Outcome, DaemonError> {
        if self.run.is_none() {
            return Ok(Outcome { changed: false, message: "not capturing; nothing to restart".into() });
        }
        let gone = || DaemonError::ThreadGone { camera: id.to_string() };
        let cam = self
            .cameras
            .iter()
            .find(|c| c.id == id)
            .ok_or_else(|| DaemonError::UnknownCamera { camera: id.to_string() })?;
        let (tx, rx) = bounded(1);
        cam.commands.send(Command::Stop { ack: tx }).map_err(|_| gone())?;
        rx.recv_timeout(Duration::from_secs(10)).map_err(|_| gone())?;
        let (tx, rx) = bounded(1);
        cam.commands.send(Command::Start { taps: Arc::clone(&self.taps), ack: tx }).map_err(|_| gone())?;
        match rx.recv_timeout(Duration::from_secs(10)) {
            Ok(Ok(())) => Ok(Outcome { changed: true, message: format!("restarted the stream of camera {id}") }),
            Ok(Err(source)) => Err(DaemonError::Restart { camera: id.to_string(), source }),
            Err(_) => Err(gone()),
        }
    }

    /// Replaces this run's taps by those made for `options` (e.g. to start
    /// recording once `gaitctl sync --align-phase` has put the cameras on
    /// the rig tick) without restarting any stream, so that every camera
    /// keeps its exposure phase. The old taps are handed `capture_stopped`
    /// (a recording is closed) before the new ones are made; each camera's
    /// run counters start over at the frame its new taps see first. When the
    /// new taps cannot be made, the run goes on with taps made without a
    /// recording and the error is returned.
    pub fn retap(&mut self, options: StartOptions) -> Result<Outcome, DaemonError> {
        if self.run.is_none() {
            return Ok(Outcome { changed: false, message: "not capturing; run `gaitctl start` first".into() });
        }
        self.send_taps(Arc::from(Vec::new()))?;
        let old = std::mem::replace(&mut self.taps, Arc::from(Vec::new()));
        for tap in old.iter() {
            tap.capture_stopped();
        }
        drop(old);
        let (taps, failed) = match self.make_taps(&options) {
            Ok(t) => (t, None),
            Err(e) => (self.make_taps(&StartOptions::default()).unwrap_or_default(), Some(e)),
        };
        self.taps = Arc::from(taps);
        self.send_taps(Arc::clone(&self.taps))?;
        if let Some(e) = failed {
            if let Some(run) = &mut self.run {
                run.options = StartOptions::default();
            }
            return Err(e.into());
        }
        let message = match &options.record {
            Some(p) => format!("recording to {} (streams not restarted)", p.display()),
            None => "not recording (streams not restarted)".to_string(),
        };
        if let Some(run) = &mut self.run {
            run.options = options;
        }
        info!("{message}");
        Ok(Outcome { changed: true, message })
    }

    /// Every tap factory's taps for `options`; on an error, the taps made
    /// so far are told that the run did not start.
    fn make_taps(&self, options: &StartOptions) -> Result<Vec<Arc<dyn FrameTap>>, TapError> {
        let mut taps: Vec<Arc<dyn FrameTap>> = Vec::new();
        for f in &self.tap_factories {
            match f(options, &self.config) {
                Ok(t) => taps.extend(t),
                Err(e) => {
                    for t in &taps {
                        t.start_failed();
                    }
                    return Err(e);
                }
            }
        }
        Ok(taps)
    }

    /// Hands `taps` to every capture thread and waits for each to take them.
    fn send_taps(&self, taps: Arc<[Arc<dyn FrameTap>]>) -> Result<(), DaemonError> {
        let mut acks = Vec::new();
        for cam in &self.cameras {
            let (tx, rx) = bounded(1);
            cam.commands
                .send(Command::Retap { taps: Arc::clone(&taps), ack: tx })
                .map_err(|_| DaemonError::ThreadGone { camera: cam.id.clone() })?;
            acks.push((cam.id.clone(), rx));
        }
        for (id, rx) in acks {
            rx.recv_timeout(Duration::from_secs(10)).map_err(|_| DaemonError::ThreadGone { camera: id })?;
        }
        Ok(())
    }

    /// Takes new per-camera timestamp offsets (ms, by camera id; cameras
    /// not named keep theirs) into the running configuration and hands the
    /// whole table to this run's taps (frameset assembly uses it at once).
    pub fn apply_offsets(&mut self, offsets_ms: &std::collections::BTreeMap<String, f64>) {
        for (id, v) in offsets_ms {
            if self.config.camera(id).is_some() {
                self.config.sync.offsets_ms.insert(id.clone(), *v);
            }
        }
        let table = self.config.sync.offsets(&self.config);
        for tap in self.taps.iter() {
            tap.offsets_changed(&table);
        }
    }

    /// A snapshot of everything `gaitctl status` shows.
    pub fn status(&self) -> Status {
        let now = self.clock.now().0;
        let taps = self.taps.iter().filter_map(|t| t.status()).collect();
        Status {
            rig: self.config.rig.name.clone(),
            source: self.config.rig.source,
            config: self.options.config_path.clone(),
            service_prefix: self.options.service_prefix.clone(),
            pid: std::process::id(),
            version: env!("CARGO_PKG_VERSION").to_string(),
            capturing: self.run.is_some(),
            capturing_for_s: self.run.as_ref().map(|r| now.saturating_sub(r.started_mono_ns) as f64 / 1e9),
            started_realtime_ns: self.run.as_ref().map(|r| r.started_realtime_ns),
            recording: self.run.as_ref().and_then(|r| r.options.record.clone()),
            runs: self.runs,
            cameras: self.cameras.iter().map(|c| c.stats.snapshot(&c.id)).collect(),
            taps,
        }
    }

    /// Stops capture and joins all threads.
    pub fn shutdown(mut self) {
        if self.run.is_some() {
            let _ = self.stop();
        }
        for cam in &self.cameras {
            let _ = cam.commands.send(Command::Shutdown);
        }
        for cam in &mut self.cameras {
            if let Some(h) = cam.handle.take()
                && h.join().is_err()
            {
                warn!(camera = %cam.id, "capture thread panicked");
            }
        }
    }

    /// The options the daemon was started with.
    pub fn options(&self) -> &DaemonOptions {
        &self.options
    }

    /// The config path.
    pub fn config_path(&self) -> &Path {
        &self.options.config_path
    }
}
