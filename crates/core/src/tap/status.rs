//! What each kind of frame tap reports in `gaitctl status`: one typed
//! variant of [`TapStatus`] per tap kind, each a plain struct of counters.
//!
//! The enum is internally tagged (`"tap": "recorder"`, `"tap": "framesets"`,
//! ...) so that the control protocol's JSON names the kind; a client reads
//! the counters from the types, never by string key. The structs live here,
//! at the bottom of the layers, so that the daemon (which collects them), the
//! taps (which fill them, in `gaitrig-record` and `gaitrig-capture`) and
//! `gaitctl` (which renders them) share one definition.
//!
//! ```
//! use gaitrig_core::tap::status::{FlashCollectorStatus, TapStatus};
//! let s = TapStatus::FlashCollector(FlashCollectorStatus { cameras: 7, armed: false, skipped: 0 });
//! let json = serde_json::to_string(&s).unwrap();
//! assert_eq!(json, r#"{"tap":"flash_collector","cameras":7,"armed":false,"skipped":0}"#);
//! let back: TapStatus = serde_json::from_str(&json).unwrap();
//! assert_eq!(back, s);
//! assert_eq!(back.kind(), "flash_collector");
//! ```

use serde::{Deserialize, Serialize};
use std::fmt::Write;
use std::path::PathBuf;

/// One tap's status, by kind.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "tap", rename_all = "snake_case")]
pub enum TapStatus {
    /// The MCAP recorder of a `start --record` run.
    Recorder(RecorderStats),
    /// Frameset assembly (the sync of the cameras to the rig tick).
    Framesets(SyncStatus),
    /// Real-time undistortion.
    Undistort(UndistortStatus),
    /// The flash sync's frame collector.
    FlashCollector(FlashCollectorStatus),
    /// The trigger box (it takes no frames; it shows its clock fit and edges).
    TriggerBox(TriggerBoxStatus),
}

impl TapStatus {
    /// The kind, as in the JSON tag.
    pub fn kind(&self) -> &'static str {
        match self {
            TapStatus::Recorder(_) => "recorder",
            TapStatus::Framesets(_) => "framesets",
            TapStatus::Undistort(_) => "undistort",
            TapStatus::FlashCollector(_) => "flash_collector",
            TapStatus::TriggerBox(_) => "trigger_box",
        }
    }

    /// The status for people, one or more lines each ending in a newline.
    pub fn to_text(&self) -> String {
        match self {
            TapStatus::Recorder(s) => s.to_text(),
            TapStatus::Framesets(s) => s.to_text(),
            TapStatus::Undistort(s) => s.to_text(),
            TapStatus::FlashCollector(s) => s.to_text(),
            TapStatus::TriggerBox(s) => s.to_text(),
        }
    }
}

/// Where the recording is.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum RecorderState {
    /// Writing.
    Recording,
    /// Capture stopped; writing what is queued and the index.
    Finishing,
    /// Ended normally: the file is complete and indexed.
    Finished,
    /// Ended by an error (e.g. disk full); the file is complete up to its last chunk.
    Failed,
}

/// One camera's recording counters.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct CameraRecordStats {
    /// Camera id.
    pub camera: String,
    /// Frames written to the file.
    pub written: u64,
    /// Frames the recorder dropped (queue full or frame larger than a buffer).
    pub dropped: u64,
    /// Frames that came after the recording had ended (stopped or failed).
    pub not_recorded: u64,
}

/// The recorder's counters.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct RecorderStats {
    /// The recording.
    pub file: PathBuf,
    /// State.
    pub state: RecorderState,
    /// Message bytes written.
    pub bytes: u64,
    /// Per camera.
    pub cameras: Vec<CameraRecordStats>,
    /// Framesets written.
    pub framesets: u64,
    /// Trigger events written.
    pub triggers: u64,
    /// Calibrations written.
    pub calibrations: u64,
    /// Side messages (framesets, triggers, calibrations) dropped.
    pub side_dropped: u64,
    /// Frames whose header named a camera index outside the rig.
    pub unknown_camera: u64,
    /// The error that ended the recording, with its causes (formatted once,
    /// where it happened, because it crosses to `gaitctl`).
    pub error: Option<String>,
}

impl RecorderStats {
    /// For people.
    pub fn to_text(&self) -> String {
        let written: u64 = self.cameras.iter().map(|c| c.written).sum();
        let dropped: u64 = self.cameras.iter().map(|c| c.dropped).sum();
        let mut out = format!(
            "recorder: {}, {written} frames ({dropped} dropped), {} framesets, {} triggers, {:.1} MB: {}\n",
            self.state.as_str(),
            self.framesets,
            self.triggers,
            self.bytes as f64 / 1e6,
            self.file.display()
        );
        if let Some(e) = &self.error {
            let _ = writeln!(out, "  ! {e}");
        }
        out
    }
}

impl RecorderState {
    /// The state as in the JSON.
    pub fn as_str(self) -> &'static str {
        match self {
            RecorderState::Recording => "recording",
            RecorderState::Finishing => "finishing",
            RecorderState::Finished => "finished",
            RecorderState::Failed => "failed",
        }
    }
}

/// Percentiles of a skew histogram, microseconds (upper bin edges, so
/// conservative by at most one bin; `max_us` is exact).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct SkewSummary {
    /// Values recorded.
    pub count: u64,
    /// Median, µs.
    pub p50_us: f64,
    /// 99th percentile, µs.
    pub p99_us: f64,
    /// Maximum, µs.
    pub max_us: f64,
    /// Mean, µs.
    pub mean_us: f64,
}

/// Per-camera frameset counters.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct CameraSyncStats {
    /// Framesets this camera was present in.
    pub present: u64,
    /// Framesets it was missing from.
    pub missing: u64,
    /// Frames that arrived after their tick's frameset was emitted.
    pub late: u64,
    /// Frames outside the tolerance of every tick (or extra frames in one tick's window).
    pub unmatched: u64,
    /// Frames whose exposure time did not increase (dropped).
    pub out_of_order: u64,
    /// Frames dropped because the per-camera buffer was full.
    pub overflow: u64,
    /// Slowly averaged signed skew (exposure - tick), µs, over the framesets it was in.
    pub mean_skew_us: f64,
    /// The camera's exposure phase against the tick (median of its last
    /// frames, wrapped to half a period), µs, whether or not it is within
    /// tolerance; `None` until measured (again, after a stream restart).
    pub phase_us: Option<f64>,
    /// Frames behind `phase_us` (at most 16).
    pub phase_samples: u32,
    /// Stream restarts seen (sequence going backwards).
    pub restarts: u64,
}

/// What `gaitctl status` shows about framesets.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct SyncStatus {
    /// Framesets emitted.
    pub framesets: u64,
    /// Framesets with every camera present.
    pub complete: u64,
    /// Fraction of camera slots filled, 0..=1.
    pub completeness: f64,
    /// Per-camera |exposure - tick| distribution.
    pub skew: SkewSummary,
    /// Per-frameset exposure spread (max - min over present cameras).
    pub spread: SkewSummary,
    /// Per camera, by rig index.
    pub cameras: Vec<CameraSyncStats>,
    /// Times the assembler went idle (no frames for a while) and re-acquired the phase.
    pub reacquired: u64,
    /// Frame headers the tap dropped because its queue to the sync thread was full.
    pub tap_dropped: u64,
    /// Warnings for the operator (e.g. a camera drifted off the tick).
    pub warnings: Vec<String>,
}

impl SyncStatus {
    /// For people: the totals, then one line per camera and the warnings.
    pub fn to_text(&self) -> String {
        let s = self;
        let mut out = String::new();
        let _ = writeln!(
            out,
            "framesets {} ({} complete, completeness {:.3}); skew |exposure - tick| p50 {:.3} p99 {:.3} max {:.3} ms; spread p50 {:.3} p99 {:.3} max {:.3} ms",
            s.framesets,
            s.complete,
            s.completeness,
            s.skew.p50_us / 1e3,
            s.skew.p99_us / 1e3,
            s.skew.max_us / 1e3,
            s.spread.p50_us / 1e3,
            s.spread.p99_us / 1e3,
            s.spread.max_us / 1e3
        );
        for (i, c) in s.cameras.iter().enumerate() {
            let _ = writeln!(
                out,
                "  camera {i}: present {} missing {} late {} unmatched {} phase {}",
                c.present,
                c.missing,
                c.late,
                c.unmatched,
                c.phase_us.map_or("-".into(), |p| format!("{:+.3} ms", p / 1e3))
            );
        }
        for w in &s.warnings {
            let _ = writeln!(out, "  ! {w}");
        }
        if s.tap_dropped > 0 {
            let _ = writeln!(out, "  ! {} frame headers dropped by the sync queue", s.tap_dropped);
        }
        out
    }
}

/// A snapshot of one camera's undistortion counters.
#[derive(Debug, Clone, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct UndistortCameraStats {
    /// Camera id.
    pub id: String,
    /// Frames the tap saw.
    pub received: u64,
    /// Images published.
    pub processed: u64,
    /// Frames dropped because the worker was behind: replaced in the
    /// camera's mailbox by a newer frame before the worker took them, still
    /// pending when the pool stopped, or not posted because the tap found
    /// the mailbox busy.
    pub dropped_queue: u64,
    /// Frames larger than the slots.
    pub dropped_oversize: u64,
    /// Frames that did not decode (corrupt JPEGs, decoded once: not
    /// retried on the unfused path) or had the wrong size.
    pub decode_errors: u64,
    /// Images the output could not take.
    pub sink_errors: u64,
    /// Frames the fused decode-and-remap path failed on for a reason other
    /// than corrupt data or size, sent the unfused way (TurboJPEG, then
    /// remap); if that failed too they are also in `decode_errors`.
    #[serde(default)]
    pub fused_fallbacks: u64,
    /// Frames of the rig ticks the stride leaves out: not offered to the
    /// workers, so that the ticks that are undistorted are undistorted for
    /// every camera.
    #[serde(default)]
    pub dropped_stride: u64,
}

/// The undistortion tap's counters: throughput, the stride, and each
/// camera's images and drops by cause.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct UndistortStatus {
    /// Images published, all cameras.
    pub images: u64,
    /// Frames dropped for any reason, all cameras.
    pub dropped: u64,
    /// Frames sent the unfused way, all cameras.
    pub fused_fallbacks: u64,
    /// Frames that did not decode, all cameras.
    pub decode_errors: u64,
    /// The stride in force: every how many rig ticks is undistorted.
    pub stride: u32,
    /// Frames the stride left out, all cameras.
    pub dropped_stride: u64,
    /// Images per second of busy worker time.
    pub frames_per_busy_s: f64,
    /// Busy time of each worker, s.
    pub worker_busy_s: Vec<f64>,
    /// Per camera.
    pub cameras: Vec<UndistortCameraStats>,
}

impl UndistortStatus {
    /// For people: throughput, the stride, and each camera's images and drops by cause.
    pub fn to_text(&self) -> String {
        let mut out = String::new();
        let _ = writeln!(
            out,
            "undistort: {} images, every {} rig tick(s); {:.1} images per busy worker-second; {} frames dropped ({} by the stride)",
            self.images, self.stride, self.frames_per_busy_s, self.dropped, self.dropped_stride,
        );
        for c in &self.cameras {
            let _ = writeln!(
                out,
                "  {:<8} received {} images {} | dropped: stride {} behind {} oversize {} undecodable {} output {} | fused fallbacks {}",
                c.id,
                c.received,
                c.processed,
                c.dropped_stride,
                c.dropped_queue,
                c.dropped_oversize,
                c.decode_errors,
                c.sink_errors,
                c.fused_fallbacks
            );
        }
        out
    }
}

/// The flash sync collector's state.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct FlashCollectorStatus {
    /// Cameras it keeps frames of.
    pub cameras: usize,
    /// Whether it keeps frames now (a flash sync is running).
    pub armed: bool,
    /// Frames skipped because their camera's ring was busy.
    pub skipped: u64,
}

impl FlashCollectorStatus {
    /// For people.
    pub fn to_text(&self) -> String {
        format!(
            "flash collector: {} ({} cameras), {} frames skipped\n",
            if self.armed { "collecting" } else { "idle" },
            self.cameras,
            self.skipped
        )
    }
}

/// The trigger box: its clock fit against the rig clock and its edges.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct TriggerBoxStatus {
    /// The box's name (from its protocol file).
    pub name: String,
    /// Its serial device.
    pub device: PathBuf,
    /// Drift of its clock against the rig clock, ppm, once fitted.
    pub clock_drift_ppm: Option<f64>,
    /// Residual of that fit, µs.
    pub clock_residual_us: Option<f64>,
    /// Edges received.
    pub edges: u64,
    /// Lines that were not the protocol.
    pub protocol_errors: u64,
    /// Edges on inputs the rig does not name.
    pub unmapped_edges: u64,
}

impl TriggerBoxStatus {
    /// For people.
    pub fn to_text(&self) -> String {
        format!(
            "trigger box {}: clock {}, {} edges, {} protocol errors, {} unmapped edges: {}\n",
            self.name,
            match (self.clock_drift_ppm, self.clock_residual_us) {
                (Some(d), Some(r)) => format!("{d:+.1} ppm off the rig clock (residual {r:.0} us)"),
                (Some(d), None) => format!("{d:+.1} ppm off the rig clock"),
                _ => "not fitted".to_string(),
            },
            self.edges,
            self.protocol_errors,
            self.unmapped_edges,
            self.device.display()
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn undistort() -> UndistortStatus {
        let cam = UndistortCameraStats {
            id: "cam3".into(),
            received: 600,
            processed: 190,
            dropped_queue: 4,
            dropped_stride: 400,
            decode_errors: 6,
            ..Default::default()
        };
        UndistortStatus {
            images: 190,
            dropped: 410,
            dropped_stride: 400,
            stride: 3,
            frames_per_busy_s: 120.25,
            cameras: vec![cam],
            ..Default::default()
        }
    }

    #[test]
    fn undistort_renders_stride_and_drops_by_cause_per_camera() {
        let text = undistort().to_text();
        assert!(text.starts_with("undistort: 190 images, every 3 rig tick(s); 120.2 images per busy worker-second; 410 frames dropped (400 by the stride)"), "{text}");
        assert!(
            text.contains(
                "cam3     received 600 images 190 | dropped: stride 400 behind 4 oversize 0 undecodable 6 output 0"
            ),
            "{text}"
        );
    }

    #[test]
    fn every_kind_round_trips_through_json_with_its_tag() {
        let all = vec![
            TapStatus::Recorder(RecorderStats {
                file: "/tmp/a.mcap".into(),
                state: RecorderState::Finished,
                bytes: 10,
                cameras: vec![CameraRecordStats { camera: "c".into(), written: 3, dropped: 1, not_recorded: 0 }],
                framesets: 2,
                triggers: 0,
                calibrations: 1,
                side_dropped: 0,
                unknown_camera: 0,
                error: Some("disk full".into()),
            }),
            TapStatus::Framesets(SyncStatus {
                framesets: 4,
                cameras: vec![CameraSyncStats::default()],
                ..Default::default()
            }),
            TapStatus::Undistort(undistort()),
            TapStatus::FlashCollector(FlashCollectorStatus { cameras: 2, armed: true, skipped: 5 }),
            TapStatus::TriggerBox(TriggerBoxStatus { name: "box".into(), edges: 9, ..Default::default() }),
        ];
        for s in &all {
            let v = serde_json::to_string(s).unwrap();
            assert!(v.starts_with(&format!("{{\"tap\":\"{}\"", s.kind())), "{v}");
            let back: TapStatus = serde_json::from_str(&v).unwrap();
            assert_eq!(&back, s);
            assert!(s.to_text().ends_with('\n'));
        }
        let rec = all[0].to_text();
        assert!(rec.starts_with("recorder: finished, 3 frames (1 dropped), 2 framesets"), "{rec}");
        assert!(rec.contains("! disk full"), "{rec}");
        // An unknown kind is an error, not a silent default.
        assert!(serde_json::from_str::<TapStatus>(r#"{"tap":"camera_fan"}"#).is_err());
    }
}
