//! Per-camera counters, written by the capture thread with relaxed atomics and
//! read by `gaitctl status`. Nothing here blocks or allocates on the hot path.

use serde::{Deserialize, Serialize};
use std::sync::Mutex;
use std::sync::atomic::{AtomicU8, AtomicU64, Ordering::Relaxed};

/// A camera's state as `gaitctl status` shows it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum CameraState {
    /// Opened, not streaming.
    Idle,
    /// Streaming frames.
    Streaming,
    /// Streaming, but no frame arrived within the frame timeout.
    Stalled,
    /// The device is gone; it is reopened when it comes back.
    Lost,
    /// The camera could not be opened or started; see `error`.
    Failed,
    /// The source ran out of frames (end of a recording).
    Ended,
}

impl CameraState {
    fn from_u8(v: u8) -> CameraState {
        match v {
            1 => CameraState::Streaming,
            2 => CameraState::Stalled,
            3 => CameraState::Lost,
            4 => CameraState::Failed,
            5 => CameraState::Ended,
            _ => CameraState::Idle,
        }
    }
    fn to_u8(self) -> u8 {
        match self {
            CameraState::Idle => 0,
            CameraState::Streaming => 1,
            CameraState::Stalled => 2,
            CameraState::Lost => 3,
            CameraState::Failed => 4,
            CameraState::Ended => 5,
        }
    }
}

/// Live counters of one camera.
#[derive(Debug, Default)]
pub struct CameraStats {
    state: AtomicU8,
    /// Frames published in this run.
    pub frames: AtomicU64,
    /// Frames lost: sequence gaps reported by the camera.
    pub lost: AtomicU64,
    /// Frames skipped as corrupt (driver error flag, undecodable JPEG).
    pub corrupt: AtomicU64,
    /// Frames captured but not published (no free shared-memory sample).
    pub publish_dropped: AtomicU64,
    /// Frame timeouts (no frame within the frame timeout).
    pub timeouts: AtomicU64,
    /// Payload bytes published.
    pub bytes: AtomicU64,
    /// Sequence of the last frame (valid when `frames > 0`).
    pub last_sequence: AtomicU64,
    /// Capture timestamp of the first frame of this run, CLOCK_MONOTONIC ns.
    pub first_capture_ns: AtomicU64,
    /// Capture timestamp of the last frame, CLOCK_MONOTONIC ns.
    pub last_capture_ns: AtomicU64,
    /// Incremented on every pass of the capture loop, streaming or idle: the
    /// watchdog's evidence that the thread is alive.
    pub progress: AtomicU64,
    /// Times the camera was reopened after it was lost.
    pub reopened: AtomicU64,
    error: Mutex<Option<String>>,
}

impl CameraStats {
    /// The current state.
    pub fn state(&self) -> CameraState {
        CameraState::from_u8(self.state.load(Relaxed))
    }
    /// Sets the state.
    pub fn set_state(&self, s: CameraState) {
        self.state.store(s.to_u8(), Relaxed);
    }
    /// Records the last error message (rare paths only, never per frame).
    pub fn set_error(&self, msg: Option<String>) {
        if let Ok(mut e) = self.error.lock() {
            *e = msg;
        }
    }
    /// The last error message.
    pub fn error(&self) -> Option<String> {
        self.error.lock().ok().and_then(|e| e.clone())
    }
    /// Clears the per-run counters at the start of a run.
    pub fn reset_run(&self) {
        for c in [
            &self.frames,
            &self.lost,
            &self.corrupt,
            &self.publish_dropped,
            &self.timeouts,
            &self.bytes,
            &self.first_capture_ns,
            &self.last_capture_ns,
            &self.reopened,
        ] {
            c.store(0, Relaxed);
        }
        self.set_error(None);
    }

    /// A snapshot for status.
    pub fn snapshot(&self, id: &str) -> CameraStatus {
        let frames = self.frames.load(Relaxed);
        let first = self.first_capture_ns.load(Relaxed);
        let last = self.last_capture_ns.load(Relaxed);
        let fps = if frames > 1 && last > first { (frames - 1) as f64 * 1e9 / (last - first) as f64 } else { 0.0 };
        CameraStatus {
            id: id.to_string(),
            state: self.state(),
            frames,
            fps,
            lost: self.lost.load(Relaxed),
            corrupt: self.corrupt.load(Relaxed),
            publish_dropped: self.publish_dropped.load(Relaxed),
            timeouts: self.timeouts.load(Relaxed),
            reopened: self.reopened.load(Relaxed),
            bytes: self.bytes.load(Relaxed),
            last_sequence: (frames > 0).then(|| self.last_sequence.load(Relaxed)),
            last_capture_ns: (frames > 0).then_some(last),
            error: self.error(),
        }
    }
}

/// One camera in `gaitctl status`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CameraStatus {
    /// Camera id.
    pub id: String,
    /// State.
    pub state: CameraState,
    /// Frames published in this run.
    pub frames: u64,
    /// Measured frame rate over this run, from capture timestamps.
    pub fps: f64,
    /// Frames lost (sequence gaps).
    pub lost: u64,
    /// Corrupt frames skipped.
    pub corrupt: u64,
    /// Frames not published for lack of a shared-memory sample.
    pub publish_dropped: u64,
    /// Frame timeouts.
    pub timeouts: u64,
    /// Reopens after a loss.
    pub reopened: u64,
    /// Payload bytes published.
    pub bytes: u64,
    /// Last sequence number.
    pub last_sequence: Option<u64>,
    /// Last capture timestamp, CLOCK_MONOTONIC ns.
    pub last_capture_ns: Option<u64>,
    /// Last error, if any.
    pub error: Option<String>,
}

/// Frames lost between two consecutive sequence numbers.
///
/// ```
/// use gaitrig_capture::daemon::stats::sequence_gap;
/// assert_eq!(sequence_gap(None, 0), 0);
/// assert_eq!(sequence_gap(Some(4), 5), 0);
/// assert_eq!(sequence_gap(Some(4), 8), 3);
/// assert_eq!(sequence_gap(Some(9), 2), 0); // a restart, not a loss
/// ```
pub fn sequence_gap(previous: Option<u64>, current: u64) -> u64 {
    match previous {
        Some(p) if current > p => current - p - 1,
        _ => 0,
    }
}

/// A rate limiter for warnings: at most one per `interval_ns`, counting the
/// suppressed ones.
#[derive(Debug, Default)]
pub struct RateLimit {
    last_ns: AtomicU64,
    suppressed: AtomicU64,
}

impl RateLimit {
    /// Returns `Some(suppressed_since_last)` when a warning may be emitted now.
    pub fn allow(&self, now_ns: u64, interval_ns: u64) -> Option<u64> {
        let last = self.last_ns.load(Relaxed);
        if last == 0 || now_ns.saturating_sub(last) >= interval_ns {
            self.last_ns.store(now_ns.max(1), Relaxed);
            Some(self.suppressed.swap(0, Relaxed))
        } else {
            self.suppressed.fetch_add(1, Relaxed);
            None
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    proptest! {
        #[test]
        fn gaps_add_up_to_missing_sequences(mut seqs in proptest::collection::btree_set(0u64..10_000, 1..200)) {
            let v: Vec<u64> = std::mem::take(&mut seqs).into_iter().collect();
            let mut prev = None;
            let mut lost = 0;
            for &s in &v {
                lost += sequence_gap(prev, s);
                prev = Some(s);
            }
            let span = v[v.len() - 1] - v[0] + 1;
            prop_assert_eq!(lost, span - v.len() as u64);
        }
    }

    #[test]
    fn rate_limit_counts_suppressed() {
        let r = RateLimit::default();
        assert_eq!(r.allow(1_000, 100), Some(0));
        assert_eq!(r.allow(1_050, 100), None);
        assert_eq!(r.allow(1_060, 100), None);
        assert_eq!(r.allow(1_100, 100), Some(2));
    }

    #[test]
    fn fps_from_timestamps() {
        let s = CameraStats::default();
        s.frames.store(61, Relaxed);
        s.first_capture_ns.store(1_000_000_000, Relaxed);
        s.last_capture_ns.store(2_000_000_000, Relaxed);
        let st = s.snapshot("c");
        assert!((st.fps - 60.0).abs() < 1e-9);
    }
}
