//! The clock: the only code in gaitrig that reads the system clocks.
//!
//! Everything else receives time as a [`MonoNs`] (CLOCK_MONOTONIC nanoseconds,
//! the clock V4L2 drivers stamp buffers with) from a [`Clock`] it was given.
//! [`SystemClock`] reads the kernel; [`MockClock`] is driven by tests.
//! CLOCK_REALTIME is never used for ordering: it is kept as a mapping
//! ([`RealtimeMapping`]) sampled from both clocks, so that recordings line up
//! with other lab systems.
//!
//! Beyond reading clocks, this module keeps the rig's time bookkeeping:
//!
//! - [`RealtimeTracker`]: the monotonic-to-realtime mapping, re-sampled at an
//!   interval and kept as a bounded history of [`RealtimeSample`]s (each new
//!   sample is returned so the recorder can store it; NTP steps show as jumps).
//! - [`CameraOffsets`]: per-camera timestamp latency offsets (what `gaitctl
//!   sync` measures): `exposure = capture - offset`.
//! - [`PeriodEstimator`]: each camera's actual frame period, drift and phase,
//!   from a robust linear fit of timestamp against sequence number
//!   ([`robust_line_fit`]): gaps in the sequence are simply missing x values,
//!   late frames and outliers are rejected by their residual.
//!
//! ```
//! use gaitrig_core::clock::{MonoNs, PeriodEstimator};
//! let mut est = PeriodEstimator::new(16_666_667, 256);
//! // A camera 100 ppm slow, with frame 5 lost and frame 9 delivered 6 ms late.
//! for seq in (0..40u64).filter(|&s| s != 5) {
//!     let mut t = 1_000_000_000 + (seq as f64 * 16_666_667.0 * 1.0001) as u64;
//!     if seq == 9 { t += 6_000_000; }
//!     est.push(seq, MonoNs(t));
//! }
//! let e = est.estimate().unwrap();
//! assert!((e.drift_ppm - 100.0).abs() < 1.0, "{e:?}");
//! assert_eq!(e.outliers, 1);
//! ```
//!
//! ```
//! use gaitrig_core::clock::{Clock, MockClock, MonoNs};
//! let clock = MockClock::new(MonoNs(1_000), 1_700_000_000_000_000_000);
//! clock.advance(500);
//! assert_eq!(clock.now(), MonoNs(1_500));
//! let map = clock.realtime_mapping();
//! assert_eq!(map.to_realtime(MonoNs(2_000)), 1_700_000_000_000_001_000);
//! ```

use std::collections::VecDeque;
use std::fmt::Debug;
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};

/// A CLOCK_MONOTONIC instant in nanoseconds.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Default, serde::Serialize, serde::Deserialize)]
pub struct MonoNs(pub u64);

impl MonoNs {
    /// Nanoseconds from `earlier` to `self`, saturating at zero.
    pub fn since(self, earlier: MonoNs) -> u64 {
        self.0.saturating_sub(earlier.0)
    }
    /// Signed nanoseconds `self - other`.
    pub fn diff(self, other: MonoNs) -> i64 {
        self.0 as i64 - other.0 as i64
    }
    /// `self + ns`.
    pub fn add_ns(self, ns: u64) -> MonoNs {
        MonoNs(self.0.saturating_add(ns))
    }
    /// Adds a signed offset, saturating at zero.
    pub fn offset(self, ns: i64) -> MonoNs {
        MonoNs((self.0 as i64).saturating_add(ns).max(0) as u64)
    }
}

/// Maps CLOCK_MONOTONIC to CLOCK_REALTIME: `realtime = mono + offset_ns`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct RealtimeMapping {
    /// CLOCK_REALTIME minus CLOCK_MONOTONIC, in ns, at the time of sampling.
    pub offset_ns: i64,
}

impl RealtimeMapping {
    /// The CLOCK_REALTIME ns (since the Unix epoch) of a monotonic instant.
    pub fn to_realtime(&self, t: MonoNs) -> i64 {
        (t.0 as i64).saturating_add(self.offset_ns)
    }
}

/// A source of time. Only implementations of this trait read clocks.
pub trait Clock: Send + Sync + Debug {
    /// The current CLOCK_MONOTONIC time.
    fn now(&self) -> MonoNs;
    /// The current CLOCK_REALTIME time, ns since the Unix epoch.
    fn realtime_ns(&self) -> i64;
    /// Sleeps until the monotonic clock reaches `t` (returns at once if past).
    fn sleep_until(&self, t: MonoNs);
    /// Samples the monotonic-to-realtime mapping, bracketing the realtime read
    /// between two monotonic reads to halve the sampling error.
    fn realtime_mapping(&self) -> RealtimeMapping {
        let a = self.now();
        let r = self.realtime_ns();
        let b = self.now();
        let mid = a.0 + (b.0 - a.0) / 2;
        RealtimeMapping { offset_ns: r - mid as i64 }
    }
}

/// A shared clock handle.
pub type SharedClock = Arc<dyn Clock>;

/// The kernel's clocks.
#[derive(Debug, Clone, Copy, Default)]
pub struct SystemClock;

fn read(clock: libc::clockid_t) -> libc::timespec {
    let mut ts = libc::timespec { tv_sec: 0, tv_nsec: 0 };
    // SAFETY: `ts` is a valid, writable timespec; clock_gettime only writes it.
    // CLOCK_MONOTONIC and CLOCK_REALTIME always exist on Linux, so it cannot fail.
    unsafe {
        libc::clock_gettime(clock, &mut ts);
    }
    ts
}

impl Clock for SystemClock {
    fn now(&self) -> MonoNs {
        let ts = read(libc::CLOCK_MONOTONIC);
        MonoNs(ts.tv_sec as u64 * 1_000_000_000 + ts.tv_nsec as u64)
    }

    fn realtime_ns(&self) -> i64 {
        let ts = read(libc::CLOCK_REALTIME);
        ts.tv_sec * 1_000_000_000 + ts.tv_nsec
    }

    fn sleep_until(&self, t: MonoNs) {
        let ts = libc::timespec {
            tv_sec: (t.0 / 1_000_000_000) as libc::time_t,
            tv_nsec: (t.0 % 1_000_000_000) as libc::c_long,
        };
        loop {
            // SAFETY: `ts` is a valid timespec; the remainder pointer may be null
            // with TIMER_ABSTIME.
            let rc =
                unsafe { libc::clock_nanosleep(libc::CLOCK_MONOTONIC, libc::TIMER_ABSTIME, &ts, std::ptr::null_mut()) };
            if rc != libc::EINTR {
                break;
            }
        }
    }
}

/// A clock that tests drive by hand. `sleep_until` jumps the clock forward, so
/// single-threaded code under test runs at full speed with exact timing.
#[derive(Debug)]
pub struct MockClock {
    now: AtomicU64,
    realtime_offset_ns: i64,
}

impl MockClock {
    /// A mock clock at `start`, whose realtime reads `realtime_at_start` then.
    pub fn new(start: MonoNs, realtime_at_start: i64) -> MockClock {
        MockClock { now: AtomicU64::new(start.0), realtime_offset_ns: realtime_at_start - start.0 as i64 }
    }
    /// Moves the clock forward by `ns`.
    pub fn advance(&self, ns: u64) {
        self.now.fetch_add(ns, Ordering::SeqCst);
    }
    /// Sets the clock (never backwards).
    pub fn set(&self, t: MonoNs) {
        self.now.fetch_max(t.0, Ordering::SeqCst);
    }
}

impl Clock for MockClock {
    fn now(&self) -> MonoNs {
        MonoNs(self.now.load(Ordering::SeqCst))
    }
    fn realtime_ns(&self) -> i64 {
        self.now().0 as i64 + self.realtime_offset_ns
    }
    fn sleep_until(&self, t: MonoNs) {
        self.set(t);
    }
}

/// One sample of the monotonic-to-realtime mapping, kept for recordings.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct RealtimeSample {
    /// When it was taken, CLOCK_MONOTONIC.
    pub mono: MonoNs,
    /// CLOCK_REALTIME minus CLOCK_MONOTONIC then, ns.
    pub offset_ns: i64,
}

/// Keeps the monotonic-to-realtime mapping fresh: re-samples it every
/// `interval_ns` and keeps the last `capacity` samples (oldest dropped).
///
/// NTP slews and steps CLOCK_REALTIME but never CLOCK_MONOTONIC, so the
/// mapping changes over time; every sample [`update`](Self::update) takes is
/// returned so it can be recorded next to the frames it applies to.
#[derive(Debug, Clone)]
pub struct RealtimeTracker {
    interval_ns: u64,
    capacity: usize,
    history: VecDeque<RealtimeSample>,
}

impl RealtimeTracker {
    /// Takes the first sample now.
    pub fn new(clock: &dyn Clock, interval_ns: u64, capacity: usize) -> RealtimeTracker {
        let mut t = RealtimeTracker {
            interval_ns: interval_ns.max(1),
            capacity: capacity.max(1),
            history: VecDeque::with_capacity(capacity.max(1)),
        };
        t.sample(clock);
        t
    }

    fn sample(&mut self, clock: &dyn Clock) -> RealtimeSample {
        let map = clock.realtime_mapping();
        let s = RealtimeSample { mono: clock.now(), offset_ns: map.offset_ns };
        if self.history.len() == self.capacity {
            self.history.pop_front();
        }
        self.history.push_back(s);
        s
    }

    /// Re-samples if the interval has passed; returns the new sample then.
    pub fn update(&mut self, clock: &dyn Clock) -> Option<RealtimeSample> {
        let due = match self.history.back() {
            Some(last) => clock.now().since(last.mono) >= self.interval_ns,
            None => true,
        };
        due.then(|| self.sample(clock))
    }

    /// The latest mapping.
    pub fn mapping(&self) -> RealtimeMapping {
        RealtimeMapping { offset_ns: self.history.back().map_or(0, |s| s.offset_ns) }
    }

    /// The kept samples, oldest first.
    pub fn history(&self) -> impl Iterator<Item = &RealtimeSample> {
        self.history.iter()
    }

    /// How much the mapping moved between the last two samples, ns (0 with
    /// fewer than two): a large value means CLOCK_REALTIME was stepped.
    pub fn last_step_ns(&self) -> i64 {
        let n = self.history.len();
        if n < 2 {
            return 0;
        }
        self.history[n - 1].offset_ns - self.history[n - 2].offset_ns
    }
}

/// Per-camera timestamp offsets, by camera index: the latency between the
/// start of a frame's exposure and the timestamp the driver put on it.
/// `exposure = capture - offset`. Measured by `gaitctl sync`; zero when unknown.
#[derive(Debug, Clone, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct CameraOffsets {
    offsets_ns: Vec<i64>,
}

impl CameraOffsets {
    /// All-zero offsets for `cameras` cameras.
    pub fn zero(cameras: usize) -> CameraOffsets {
        CameraOffsets { offsets_ns: vec![0; cameras] }
    }
    /// Offsets from milliseconds (as kept in the configuration).
    pub fn from_ms(ms: &[f64]) -> CameraOffsets {
        CameraOffsets { offsets_ns: ms.iter().map(|m| (m * 1e6).round() as i64).collect() }
    }
    /// Number of cameras.
    pub fn len(&self) -> usize {
        self.offsets_ns.len()
    }
    /// True when there are no cameras.
    pub fn is_empty(&self) -> bool {
        self.offsets_ns.is_empty()
    }
    /// Sets the offset of camera `index` (grows the table if needed).
    pub fn set(&mut self, index: usize, offset_ns: i64) {
        if index >= self.offsets_ns.len() {
            self.offsets_ns.resize(index + 1, 0);
        }
        self.offsets_ns[index] = offset_ns;
    }
    /// The offset of camera `index`, ns (0 for unknown cameras).
    pub fn get(&self, index: usize) -> i64 {
        self.offsets_ns.get(index).copied().unwrap_or(0)
    }
    /// The exposure time of a frame of camera `index` captured at `capture`.
    pub fn correct(&self, index: usize, capture: MonoNs) -> MonoNs {
        capture.offset(-self.get(index))
    }
}

/// A straight line `y = y_ref + a + b (x - x_ref)` from [`robust_line_fit`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LineFit {
    /// Reference x (the first point's), kept for precision.
    pub x_ref: f64,
    /// Reference y (the first point's).
    pub y_ref: f64,
    /// Intercept at `x_ref`, relative to `y_ref`.
    pub a: f64,
    /// Slope.
    pub slope: f64,
    /// Points used in the final fit.
    pub inliers: usize,
    /// Points rejected as outliers.
    pub outliers: usize,
    /// RMS residual of the inliers.
    pub residual_rms: f64,
}

impl LineFit {
    /// The fitted y at `x`.
    pub fn eval(&self, x: f64) -> f64 {
        self.y_ref + self.a + self.slope * (x - self.x_ref)
    }
}

fn median_in_place(v: &mut [f64]) -> Option<f64> {
    if v.is_empty() {
        return None;
    }
    v.sort_by(f64::total_cmp);
    let n = v.len();
    Some(if n % 2 == 1 { v[n / 2] } else { 0.5 * (v[n / 2 - 1] + v[n / 2]) })
}

/// Fits a line to `points` robustly: a median-of-slopes start (pairs half the
/// set apart), then least squares on the points whose residual is within
/// `max(3 x 1.4826 x MAD, floor)`, twice. Tolerates up to about a quarter of
/// outliers. Returns `None` with fewer than two distinct x values.
pub fn robust_line_fit(points: &[(f64, f64)], floor: f64) -> Option<LineFit> {
    let &(x_ref, y_ref) = points.first()?;
    let n = points.len();
    if n < 2 {
        return None;
    }
    let rel: Vec<(f64, f64)> = points.iter().map(|&(x, y)| (x - x_ref, y - y_ref)).collect();
    let half = n.div_ceil(2);
    let mut slopes: Vec<f64> = (0..n - half)
        .filter_map(|i| {
            let (x0, y0) = rel[i];
            let (x1, y1) = rel[i + half];
            let dx = x1 - x0;
            (dx != 0.0).then(|| (y1 - y0) / dx)
        })
        .collect();
    let mut slope = median_in_place(&mut slopes)?;
    let mut icpt: Vec<f64> = rel.iter().map(|&(x, y)| y - slope * x).collect();
    let mut a = median_in_place(&mut icpt)?;
    let mut inliers = n;
    let mut rms = 0.0;
    for _ in 0..3 {
        let mut abs_res: Vec<f64> = rel.iter().map(|&(x, y)| (y - a - slope * x).abs()).collect();
        let mad = median_in_place(&mut abs_res).unwrap_or(0.0);
        let thresh = (3.0 * 1.4826 * mad).max(floor);
        let keep: Vec<(f64, f64)> = rel.iter().copied().filter(|&(x, y)| (y - a - slope * x).abs() <= thresh).collect();
        let m = keep.len() as f64;
        if keep.len() < 2 {
            break;
        }
        let mx = keep.iter().map(|p| p.0).sum::<f64>() / m;
        let my = keep.iter().map(|p| p.1).sum::<f64>() / m;
        let sxx: f64 = keep.iter().map(|p| (p.0 - mx) * (p.0 - mx)).sum();
        let sxy: f64 = keep.iter().map(|p| (p.0 - mx) * (p.1 - my)).sum();
        if sxx <= 0.0 {
            break;
        }
        slope = sxy / sxx;
        a = my - slope * mx;
        inliers = keep.len();
        rms = (keep.iter().map(|&(x, y)| (y - a - slope * x).powi(2)).sum::<f64>() / m).sqrt();
    }
    Some(LineFit { x_ref, y_ref, a, slope, inliers, outliers: n - inliers, residual_rms: rms })
}

/// Wraps a time difference into `(-period/2, period/2]`: the phase of an
/// event relative to a periodic tick.
pub fn wrap_phase(dt_ns: i64, period_ns: u64) -> i64 {
    let p = period_ns.max(1) as i64;
    let mut r = dt_ns.rem_euclid(p);
    if r > p / 2 {
        r -= p;
    }
    r
}

/// A camera's actual frame timing, from [`PeriodEstimator::estimate`].
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct PeriodEstimate {
    /// Measured frame period, ns.
    pub period_ns: f64,
    /// Deviation from the nominal period, ppm (positive: slower frames).
    pub drift_ppm: f64,
    /// RMS timestamp jitter around the fit (inliers), ns.
    pub jitter_rms_ns: f64,
    /// Frames used.
    pub inliers: usize,
    /// Frames rejected as outliers (late or early timestamps).
    pub outliers: usize,
    /// Sequence number of the newest frame in the window.
    pub last_sequence: u64,
    /// Fitted (de-jittered) timestamp of the newest frame.
    pub last_fitted: MonoNs,
}

impl PeriodEstimate {
    /// The fitted timestamp of frame `sequence` (extrapolated if outside the window).
    pub fn predict(&self, sequence: u64) -> MonoNs {
        let dseq = sequence as f64 - self.last_sequence as f64;
        MonoNs((self.last_fitted.0 as f64 + dseq * self.period_ns).max(0.0).round() as u64)
    }
    /// This camera's phase relative to a tick at `tick` with period `period_ns`,
    /// in `(-period/2, period/2]`.
    pub fn phase_ns(&self, tick: MonoNs, period_ns: u64) -> i64 {
        wrap_phase(self.last_fitted.diff(tick), period_ns)
    }
}

/// Estimates a camera's frame period, drift and phase from its
/// `(sequence, timestamp)` stream over a sliding window of the last
/// `capacity` frames. A sequence or timestamp that goes backwards means the
/// stream restarted: the window starts over (counted in [`resets`](Self::resets)).
#[derive(Debug, Clone)]
pub struct PeriodEstimator {
    nominal_ns: u64,
    capacity: usize,
    window: VecDeque<(u64, MonoNs)>,
    resets: u64,
}

impl PeriodEstimator {
    /// Fewest frames [`estimate`](Self::estimate) needs.
    pub const MIN_FRAMES: usize = 8;

    /// An estimator for a camera with a nominal period, keeping `capacity` frames.
    pub fn new(nominal_ns: u64, capacity: usize) -> PeriodEstimator {
        let capacity = capacity.max(Self::MIN_FRAMES);
        PeriodEstimator {
            nominal_ns: nominal_ns.max(1),
            capacity,
            window: VecDeque::with_capacity(capacity),
            resets: 0,
        }
    }

    /// Adds a frame.
    pub fn push(&mut self, sequence: u64, capture: MonoNs) {
        if let Some(&(s, t)) = self.window.back()
            && (sequence <= s || capture <= t)
        {
            self.window.clear();
            self.resets += 1;
        }
        if self.window.len() == self.capacity {
            self.window.pop_front();
        }
        self.window.push_back((sequence, capture));
    }

    /// Forgets the window (e.g. when the stream is restarted on purpose).
    pub fn clear(&mut self) {
        self.window.clear();
    }

    /// How often the stream restarted.
    pub fn resets(&self) -> u64 {
        self.resets
    }

    /// Frames in the window.
    pub fn len(&self) -> usize {
        self.window.len()
    }

    /// True when the window is empty.
    pub fn is_empty(&self) -> bool {
        self.window.is_empty()
    }

    /// The current estimate (`None` with fewer than [`MIN_FRAMES`](Self::MIN_FRAMES)
    /// frames). Outliers are timestamps more than `max(3 sigma, period/100)`
    /// off the fitted line.
    pub fn estimate(&self) -> Option<PeriodEstimate> {
        if self.window.len() < Self::MIN_FRAMES {
            return None;
        }
        let pts: Vec<(f64, f64)> = self.window.iter().map(|&(s, t)| (s as f64, t.0 as f64)).collect();
        let fit = robust_line_fit(&pts, self.nominal_ns as f64 / 100.0)?;
        let &(last_seq, _) = self.window.back()?;
        Some(PeriodEstimate {
            period_ns: fit.slope,
            drift_ppm: (fit.slope / self.nominal_ns as f64 - 1.0) * 1e6,
            jitter_rms_ns: fit.residual_rms,
            inliers: fit.inliers,
            outliers: fit.outliers,
            last_sequence: last_seq,
            last_fitted: MonoNs(fit.eval(last_seq as f64).max(0.0).round() as u64),
        })
    }
}

/// Removes host-side timestamp jitter: a camera's sensor runs on its own
/// crystal, so its true exposure times lie on a line against the sequence
/// number; USB arrival adds the jitter. `Dejitter` refits a
/// [`PeriodEstimator`] every `refit_every` frames and returns the fitted
/// time of each frame, or the raw time until a fit exists, or when the raw
/// time is more than `max_dev_ns` off the line (a glitch the fit has not
/// seen; counted in [`rejected`](Self::rejected)). A stream restart (sequence
/// or time going backwards) starts over.
///
/// ```
/// use gaitrig_core::clock::{Dejitter, MonoNs};
/// let mut d = Dejitter::new(10_000_000, 128, 8, 2_000_000);
/// let mut worst = 0i64;
/// for k in 0..200u64 {
///     let truth = 1_000_000_000 + k * 10_000_000;
///     let jitter = [300_000i64, -250_000, 100_000, -400_000][(k % 4) as usize];
///     let t = d.correct(k, MonoNs((truth as i64 + jitter) as u64));
///     if k > 50 { worst = worst.max((t.0 as i64 - truth as i64).abs()); }
/// }
/// assert!(worst < 100_000, "{worst}");
/// ```
#[derive(Debug, Clone)]
pub struct Dejitter {
    est: PeriodEstimator,
    fit: Option<PeriodEstimate>,
    since_fit: usize,
    refit_every: usize,
    max_dev_ns: u64,
    rejected: u64,
}

impl Dejitter {
    /// A de-jitterer for a camera of nominal period `nominal_ns`, fitting
    /// over the last `window` frames.
    pub fn new(nominal_ns: u64, window: usize, refit_every: usize, max_dev_ns: u64) -> Dejitter {
        Dejitter {
            est: PeriodEstimator::new(nominal_ns, window),
            fit: None,
            since_fit: 0,
            refit_every: refit_every.max(1),
            max_dev_ns,
            rejected: 0,
        }
    }

    /// The de-jittered time of frame `sequence` reported at `raw`.
    pub fn correct(&mut self, sequence: u64, raw: MonoNs) -> MonoNs {
        let resets = self.est.resets();
        self.est.push(sequence, raw);
        if self.est.resets() != resets {
            self.fit = None;
            self.since_fit = 0;
        }
        self.since_fit += 1;
        if self.since_fit >= self.refit_every
            || (self.fit.is_none() && self.est.len() >= 2 * PeriodEstimator::MIN_FRAMES)
        {
            if let Some(f) = self.est.estimate() {
                self.fit = Some(f);
            }
            self.since_fit = 0;
        }
        match self.fit {
            Some(f) => {
                let p = f.predict(sequence);
                if p.0.abs_diff(raw.0) <= self.max_dev_ns {
                    p
                } else {
                    self.rejected += 1;
                    raw
                }
            }
            None => raw,
        }
    }

    /// Frames whose raw time was too far off the fit to be replaced.
    pub fn rejected(&self) -> u64 {
        self.rejected
    }

    /// The latest fit.
    pub fn estimate(&self) -> Option<&PeriodEstimate> {
        self.fit.as_ref()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn system_clock_is_monotonic_and_maps_to_realtime() {
        let c = SystemClock;
        let a = c.now();
        let b = c.now();
        assert!(b >= a);
        let m = c.realtime_mapping();
        let r = m.to_realtime(c.now());
        // Within a second of a direct read (2026-ish epoch ns, no wrap).
        assert!((r - c.realtime_ns()).abs() < 1_000_000_000);
        assert!(r > 1_600_000_000_000_000_000);
    }

    #[test]
    fn system_sleep_until_reaches_the_deadline() {
        let c = SystemClock;
        let t = c.now().add_ns(2_000_000);
        c.sleep_until(t);
        assert!(c.now() >= t);
    }

    #[test]
    fn mock_sleep_jumps_and_never_goes_back() {
        let c = MockClock::new(MonoNs(10), 0);
        c.sleep_until(MonoNs(100));
        assert_eq!(c.now(), MonoNs(100));
        c.set(MonoNs(50));
        assert_eq!(c.now(), MonoNs(100));
    }

    #[test]
    fn realtime_tracker_resamples_on_interval_and_keeps_bounded_history() {
        let c = MockClock::new(MonoNs(1_000_000_000), 1_700_000_000_000_000_000);
        let mut t = RealtimeTracker::new(&c, 1_000_000_000, 3);
        assert!(t.update(&c).is_none());
        c.advance(999_999_999);
        assert!(t.update(&c).is_none());
        c.advance(1);
        let s = t.update(&c).expect("due");
        assert_eq!(s.mono, MonoNs(2_000_000_000));
        for _ in 0..5 {
            c.advance(1_000_000_000);
            assert!(t.update(&c).is_some());
        }
        assert_eq!(t.history().count(), 3);
        assert_eq!(t.last_step_ns(), 0);
        assert_eq!(t.mapping().to_realtime(MonoNs(1_000_000_000)), 1_700_000_000_000_000_000);
    }

    #[test]
    fn camera_offsets_correct_captures() {
        let mut o = CameraOffsets::from_ms(&[0.0, 2.5]);
        assert_eq!(o.correct(1, MonoNs(10_000_000)), MonoNs(7_500_000));
        assert_eq!(o.correct(7, MonoNs(10)), MonoNs(10));
        o.set(3, -1_000);
        assert_eq!(o.len(), 4);
        assert_eq!(o.correct(3, MonoNs(10)), MonoNs(1_010));
    }

    #[test]
    fn wrap_phase_is_centred() {
        assert_eq!(wrap_phase(0, 100), 0);
        assert_eq!(wrap_phase(49, 100), 49);
        assert_eq!(wrap_phase(51, 100), -49);
        assert_eq!(wrap_phase(-51, 100), 49);
        assert_eq!(wrap_phase(250, 100), 50);
    }

    #[test]
    fn period_estimator_resets_on_restart() {
        let mut e = PeriodEstimator::new(10_000_000, 64);
        for s in 0..20u64 {
            e.push(s, MonoNs(1_000_000_000 + s * 10_000_000));
        }
        assert_eq!(e.len(), 20);
        e.push(0, MonoNs(5_000_000_000));
        assert_eq!(e.resets(), 1);
        assert_eq!(e.len(), 1);
        assert!(e.estimate().is_none());
    }

    #[test]
    fn line_fit_needs_two_distinct_x() {
        assert!(robust_line_fit(&[], 1.0).is_none());
        assert!(robust_line_fit(&[(1.0, 2.0)], 1.0).is_none());
        assert!(robust_line_fit(&[(1.0, 2.0), (1.0, 3.0)], 1.0).is_none());
        let f = robust_line_fit(&[(1.0, 2.0), (3.0, 6.0)], 1.0).expect("fit");
        assert!((f.eval(2.0) - 4.0).abs() < 1e-9);
    }

    use proptest::prelude::*;

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(256))]
        /// Drift, jitter, gaps and a few grossly late frames: the estimator
        /// finds the true drift within the least-squares error bound, rejects
        /// every late frame, and predicts exposure times within the jitter.
        #[test]
        fn period_estimator_recovers_drift_under_gaps_and_outliers(
            fps in prop::sample::select(vec![25u32, 30, 50, 60, 90]),
            drift_ppm in -300.0f64..300.0,
            jitter_ns in 0.0f64..300_000.0,
            start in 1_000_000_000u64..1_000_000_000_000,
            drop_mask in prop::collection::vec(0u8..20, 300),
            late_mask in prop::collection::vec(0u8..40, 300),
            late_ns in 2_000_000u64..6_000_000,
            seed in any::<u64>(),
        ) {
            use rand::{Rng, SeedableRng};
            let nominal = 1_000_000_000 / fps as u64;
            let period = nominal as f64 * (1.0 + drift_ppm * 1e-6);
            let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
            let mut est = PeriodEstimator::new(nominal, 512);
            let mut lates = 0;
            for s in 0..300u64 {
                if drop_mask[s as usize] == 0 { continue; } // ~5% lost frames
                let j: f64 = rng.random_range(-1.0..1.0) * jitter_ns;
                let mut t = start as f64 + s as f64 * period + j;
                if late_mask[s as usize] == 0 { t += late_ns as f64; lates += 1; }
                est.push(s, MonoNs(t as u64));
            }
            let e = est.estimate().expect("enough frames");
            // Least-squares slope error: sigma / (sqrt(n) * std(seq)); allow 5 sigma + 0.5 ppm.
            let sigma = jitter_ns / 3f64.sqrt();
            let slope_sigma_ppm = sigma / (270f64.sqrt() * 86.6) / nominal as f64 * 1e6;
            let tol_ppm = 0.5 + 5.0 * slope_sigma_ppm;
            prop_assert!((e.drift_ppm - drift_ppm).abs() < tol_ppm, "drift {} vs {} (tol {})", e.drift_ppm, drift_ppm, tol_ppm);
            // Late frames (>= 2 ms, far beyond 3 sigma of the jitter) are all rejected.
            prop_assert!(e.outliers >= lates, "outliers {} < late frames {}", e.outliers, lates);
            let truth = start as f64 + e.last_sequence as f64 * period;
            prop_assert!((e.last_fitted.0 as f64 - truth).abs() < jitter_ns * 0.5 + 20_000.0,
                "fitted {} truth {}", e.last_fitted.0, truth);
        }
    }
}
