//! Wiring of undistortion into `gaitd`: load and check the calibration at
//! daemon start (a calibration whose image size does not match a camera mode
//! is refused), and for every run start a worker pool publishing on
//! `<prefix>/cam/<id>/image` with the rig file's `[undistort] chroma`
//! ([`super::UndistortSection`]), registered as a frame tap whose status
//! (`gaitctl status`) shows throughput and drops.
//!
//! ```no_run
//! # fn demo(cfg: &gaitrig_core::config::RigConfig) -> Result<(), Box<dyn std::error::Error>> {
//! use gaitrig_capture::undistort::daemon::{UndistortSettings, tap_factory};
//! let clock: gaitrig_core::clock::SharedClock = std::sync::Arc::new(gaitrig_core::clock::SystemClock);
//! let settings = UndistortSettings::new("firmware-config/calibration.toml".into(), "gaitrig");
//! if let Some(factory) = tap_factory(&settings, cfg, clock)? {
//!     // daemon.add_tap_factory(factory);
//!     # drop(factory);
//! }
//! # Ok(()) }
//! ```

use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};

use super::pool::{PoolCamera, PoolConfig, SinkFactory, UndistortPool, UndistortTap};
use super::shm::ShmImageSink;
use super::{UndistortError, optimal_new_camera_matrix};
use gaitrig_core::calibration::{self, StoreError};
use gaitrig_core::clock::SharedClock;
use gaitrig_core::config::RigConfig;
use gaitrig_core::frame::FrameHeader;
use gaitrig_core::tap::{FrameTap, TapError, TapFactory, TapStatus};

/// How `gaitd` undistorts.
#[derive(Debug, Clone, PartialEq)]
pub struct UndistortSettings {
    /// The calibration file; a missing file means no undistortion.
    pub calibration: PathBuf,
    /// iceoryx2 service prefix.
    pub prefix: String,
    /// `getOptimalNewCameraMatrix` alpha: 0 only valid pixels .. 1 all source pixels.
    pub alpha: f64,
    /// Worker threads.
    pub workers: usize,
    /// Pending frames per camera ([`PoolConfig::queue_depth`]).
    pub queue_depth: usize,
    /// The shared-memory filesystem checked for room before each run.
    pub shm_path: PathBuf,
}

impl UndistortSettings {
    /// Defaults: alpha 0 (no black borders), 2 workers, each camera's latest frame only (`queue_depth` 1).
    pub fn new(calibration: PathBuf, prefix: &str) -> UndistortSettings {
        UndistortSettings {
            calibration,
            prefix: prefix.to_string(),
            alpha: 0.0,
            workers: 2,
            queue_depth: 1,
            shm_path: PathBuf::from("/dev/shm"),
        }
    }
}

/// Errors of the wiring.
#[derive(Debug, thiserror::Error)]
pub enum WiringError {
    /// The calibration is unusable for this rig.
    #[error(transparent)]
    Store(#[from] StoreError),
    /// Maps could not be built.
    #[error("camera {camera}: cannot build undistortion maps: {source}")]
    Maps {
        /// Camera.
        camera: String,
        /// Why.
        source: UndistortError,
    },
}

/// The default calibration path for a rig configuration file: next to it.
pub fn default_calibration_path(config_path: &Path) -> PathBuf {
    config_path.parent().unwrap_or_else(|| Path::new(".")).join("calibration.toml")
}

/// Loads and checks the calibration, and returns the tap factory for the
/// daemon, or `None` when there is no calibration file or it covers none of
/// the rig's cameras. A size mismatch is an error: the daemon must refuse it.
pub fn tap_factory(
    s: &UndistortSettings,
    rig: &RigConfig,
    clock: SharedClock,
) -> Result<Option<TapFactory>, WiringError> {
    if !s.calibration.exists() {
        tracing::info!(path = %s.calibration.display(), "no calibration file: frames are not undistorted");
        return Ok(None);
    }
    let cal = calibration::load(&s.calibration)?;
    let report = calibration::check_against(&cal, rig, &s.calibration)?;
    if !report.uncalibrated.is_empty() {
        tracing::warn!(cameras = ?report.uncalibrated, "cameras without calibration are not undistorted");
    }
    let mut cameras = Vec::new();
    for (i, cam) in rig.cameras.iter().enumerate() {
        let Some(c) = cal.camera(&cam.id) else { continue };
        let (k, d) = (c.intrinsics(), c.distortion());
        let nk = optimal_new_camera_matrix(&k, &d, s.alpha)
            .map_err(|source| WiringError::Maps { camera: cam.id.clone(), source })?;
        cameras.push(PoolCamera::new(&cam.id, i as u16, &k, &d, nk).with_chroma(rig.undistort.chroma));
    }
    if cameras.is_empty() {
        return Ok(None);
    }
    let max_jpeg = rig.publish.max_payload_bytes;
    let max_subs = rig.publish.max_subscribers;
    let prefix = s.prefix.clone();
    // One tick period for the rig: its cameras share a mode (the frameset
    // assembler ticks at the same rate).
    let fps = rig.cameras.first().map_or(0, |c| c.mode.fps);
    let config = PoolConfig {
        workers: s.workers,
        queue_depth: s.queue_depth,
        max_jpeg_bytes: max_jpeg,
        stride: rig.undistort.stride,
        tick_period_ns: if fps > 0 { 1_000_000_000 / fps as u64 } else { 0 },
    };
    let shm_needed: u64 = cameras
        .iter()
        .map(|c| super::shm::image_service_bytes(c.intrinsics.width as usize, c.intrinsics.height as usize, max_subs))
        .sum();
    let shm_path = s.shm_path.clone();
    let factory: TapFactory = Box::new(move |_opts, _rig| {
        // The image services come on top of the MJPEG ones: check for room, so
        // that a full /dev/shm is an error here and not a SIGBUS later.
        crate::publish::check_shm_space(&shm_path, shm_needed).map_err(|e| TapError::new("undistortion", e))?;
        let prefix = prefix.clone();
        let sink: SinkFactory = Arc::new(move |w, cams, mine| {
            Ok(Box::new(ShmImageSink::new(&prefix, w, cams, mine, max_subs)?) as Box<dyn super::pool::ImageSink>)
        });
        let pool = UndistortPool::start(cameras.clone(), config, sink, clock.clone())
            .map_err(|e| TapError::new("undistortion", e))?;
        Ok(vec![Arc::new(UndistortRun::new(pool)) as Arc<dyn FrameTap>])
    });
    Ok(Some(factory))
}

/// One run's undistortion: the pool and its tap.
#[derive(Debug)]
pub struct UndistortRun {
    tap: UndistortTap,
    pool: Mutex<Option<UndistortPool>>,
    last: Mutex<Option<super::pool::PoolStats>>,
}

impl UndistortRun {
    /// Wraps a started pool.
    pub fn new(pool: UndistortPool) -> UndistortRun {
        UndistortRun { tap: pool.tap(), pool: Mutex::new(Some(pool)), last: Mutex::new(None) }
    }

    /// Counters now.
    pub fn stats(&self) -> Option<super::pool::PoolStats> {
        if let Ok(p) = self.pool.lock()
            && let Some(p) = p.as_ref()
        {
            return Some(p.stats());
        }
        self.last.lock().ok().and_then(|l| l.clone())
    }
}

impl FrameTap for UndistortRun {
    fn name(&self) -> &str {
        "undistort"
    }

    fn frame(&self, header: &FrameHeader, payload: &[u8]) {
        self.tap.frame(header, payload);
    }

    fn capture_stopped(&self) {
        let pool = self.pool.lock().ok().and_then(|mut p| p.take());
        if let Some(p) = pool {
            let st = p.stop();
            if let Ok(mut l) = self.last.lock() {
                *l = Some(st);
            }
        }
    }

    fn status(&self) -> Option<TapStatus> {
        self.stats().map(|st| TapStatus::Undistort(st.status()))
    }
}
