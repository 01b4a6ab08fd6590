//! Frameset statistics for `gaitctl status`: completeness per camera, and
//! skew distributions kept in fixed histograms (no allocation per frame).
//!
//! ```
//! use gaitrig_capture::sync::stats::SkewHistogram;
//! let mut h = SkewHistogram::new();
//! for us in 0..100 { h.record(us * 1_000); }
//! let d = h.summary();
//! assert_eq!(d.count, 100);
//! assert!((d.p50_us - 50.0).abs() <= 5.0, "{d:?}");
//! assert_eq!(d.max_us, 99.0);
//! ```

use serde::{Deserialize, Serialize};

/// Histogram bin width, ns.
pub const BIN_NS: u64 = 5_000;
/// Number of bins (the last one holds everything beyond 81.92 ms... minus a bin).
pub const BINS: usize = 16_384;

/// A histogram of absolute skews (ns) in [`BIN_NS`] bins, with the exact max.
#[derive(Debug, Clone)]
pub struct SkewHistogram {
    bins: Vec<u32>,
    count: u64,
    max_ns: u64,
    sum_ns: u128,
}

impl Default for SkewHistogram {
    fn default() -> Self {
        Self::new()
    }
}

/// Percentiles of a [`SkewHistogram`], microseconds (upper bin edges, so
/// conservative by at most [`BIN_NS`]; `max_us` is exact).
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

impl SkewHistogram {
    /// An empty histogram (allocates its bins once).
    pub fn new() -> SkewHistogram {
        SkewHistogram { bins: vec![0; BINS], count: 0, max_ns: 0, sum_ns: 0 }
    }

    /// Records one absolute skew, ns.
    pub fn record(&mut self, abs_ns: u64) {
        let bin = ((abs_ns / BIN_NS) as usize).min(BINS - 1);
        self.bins[bin] = self.bins[bin].saturating_add(1);
        self.count += 1;
        self.max_ns = self.max_ns.max(abs_ns);
        self.sum_ns += abs_ns as u128;
    }

    /// The value below which a fraction `q` of the records lie (upper bin edge, ns; exact max caps it).
    pub fn quantile_ns(&self, q: f64) -> u64 {
        if self.count == 0 {
            return 0;
        }
        let target = ((q.clamp(0.0, 1.0) * self.count as f64).ceil() as u64).max(1);
        let mut seen = 0u64;
        for (i, &n) in self.bins.iter().enumerate() {
            seen += n as u64;
            if seen >= target {
                return ((i as u64 + 1) * BIN_NS).min(self.max_ns);
            }
        }
        self.max_ns
    }

    /// p50, p99, max and mean.
    pub fn summary(&self) -> SkewSummary {
        SkewSummary {
            count: self.count,
            p50_us: self.quantile_ns(0.5) as f64 / 1e3,
            p99_us: self.quantile_ns(0.99) as f64 / 1e3,
            max_us: self.max_ns as f64 / 1e3,
            mean_us: if self.count == 0 { 0.0 } else { (self.sum_ns / self.count as u128) as f64 / 1e3 },
        }
    }

    /// Forgets everything.
    pub fn clear(&mut self) {
        self.bins.iter_mut().for_each(|b| *b = 0);
        self.count = 0;
        self.max_ns = 0;
        self.sum_ns = 0;
    }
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
