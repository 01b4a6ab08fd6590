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

pub use gaitrig_core::tap::status::{CameraSyncStats, SkewSummary, SyncStatus};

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
