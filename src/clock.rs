//! The clock: the only code in gaitrig that reads the system clocks.
//!
//! Everything else receives time as a [`MonoNs`] (CLOCK_MONOTONIC nanoseconds,
//! the clock V4L2 drivers stamp buffers with) from a [`Clock`] it was given.
//! [`SystemClock`] reads the kernel; [`MockClock`] is driven by tests.
//! CLOCK_REALTIME is never used for ordering: it is kept as a mapping
//! ([`RealtimeMapping`]) sampled from both clocks, so that recordings line up
//! with other lab systems.
//!
//! ```
//! use gaitrig::clock::{Clock, MockClock, MonoNs};
//! let clock = MockClock::new(MonoNs(1_000), 1_700_000_000_000_000_000);
//! clock.advance(500);
//! assert_eq!(clock.now(), MonoNs(1_500));
//! let map = clock.realtime_mapping();
//! assert_eq!(map.to_realtime(MonoNs(2_000)), 1_700_000_000_000_001_000);
//! ```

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
}
