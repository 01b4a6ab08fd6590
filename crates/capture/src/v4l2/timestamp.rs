//! The one place where V4L2 buffer timestamps become [`MonoNs`].
//!
//! uvcvideo stamps buffers with CLOCK_MONOTONIC (`V4L2_BUF_FLAG_TIMESTAMP_MONOTONIC`)
//! at the first USB packet of the frame (`V4L2_BUF_FLAG_TSTAMP_SRC_SOE`), or at
//! its end (`TSTAMP_SRC_EOF`). Those are used as they are, with the source flag
//! carried into the frame's `publish::header::flags`. A driver that gives no
//! monotonic stamp (`TIMESTAMP_UNKNOWN` or `COPY`) gets the dequeue time from
//! the passed-in clock instead, and the frame carries neither SOE nor EOF.
//!
//! ```
//! use gaitrig_capture::v4l2::timestamp::{capture_time, Stamp};
//! use gaitrig_core::clock::MonoNs;
//! // MONOTONIC | SOE, 12.000345 s
//! let s = capture_time(0x2000 | 0x10000, 12, 345, MonoNs(99));
//! assert_eq!(s, Stamp { capture: MonoNs(12_000_345_000), flags: gaitrig_core::frame::flags::TS_SOE, from_driver: true });
//! ```

use gaitrig_core::clock::MonoNs;
use gaitrig_core::frame::flags;

const TIMESTAMP_MASK: u32 = 0xe000;
const TIMESTAMP_MONOTONIC: u32 = 0x2000;
const TSTAMP_SRC_MASK: u32 = 0x7_0000;
const TSTAMP_SRC_SOE: u32 = 0x1_0000;

/// A converted timestamp.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Stamp {
    /// Capture time on CLOCK_MONOTONIC.
    pub capture: MonoNs,
    /// `TS_SOE` or `TS_EOF` (or neither when not from the driver).
    pub flags: u32,
    /// Whether the driver's stamp was used (else the dequeue time).
    pub from_driver: bool,
}

/// Converts a buffer's `flags` and `timestamp` (seconds, microseconds) to a
/// capture time; `dequeued` is the clock's time at DQBUF, used when the driver
/// has no monotonic stamp.
pub fn capture_time(buf_flags: u32, sec: i64, usec: i64, dequeued: MonoNs) -> Stamp {
    let monotonic = buf_flags & TIMESTAMP_MASK == TIMESTAMP_MONOTONIC;
    if !monotonic || sec < 0 || !(0..1_000_000).contains(&usec) {
        return Stamp { capture: dequeued, flags: 0, from_driver: false };
    }
    let ns = (sec as u64).saturating_mul(1_000_000_000).saturating_add(usec as u64 * 1000);
    let src = if buf_flags & TSTAMP_SRC_MASK == TSTAMP_SRC_SOE { flags::TS_SOE } else { flags::TS_EOF };
    Stamp { capture: MonoNs(ns), flags: src, from_driver: true }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn eof_and_unknown() {
        let s = capture_time(TIMESTAMP_MONOTONIC, 1, 0, MonoNs(5));
        assert_eq!(s.flags, flags::TS_EOF);
        assert_eq!(s.capture, MonoNs(1_000_000_000));
        let u = capture_time(0x4000, 1, 0, MonoNs(5));
        assert_eq!(u, Stamp { capture: MonoNs(5), flags: 0, from_driver: false });
        let bad = capture_time(TIMESTAMP_MONOTONIC, 1, 2_000_000, MonoNs(7));
        assert!(!bad.from_driver);
    }

    proptest! {
        #[test]
        fn monotonic_in_the_driver_stamp(sec in 0i64..1_000_000, a in 0i64..1_000_000, b in 0i64..1_000_000) {
            let (lo, hi) = (a.min(b), a.max(b));
            let f = TIMESTAMP_MONOTONIC | TSTAMP_SRC_SOE;
            let x = capture_time(f, sec, lo, MonoNs(0)).capture;
            let y = capture_time(f, sec, hi, MonoNs(0)).capture;
            prop_assert!(x <= y);
            prop_assert_eq!(y.0 - x.0, (hi - lo) as u64 * 1000);
        }
    }
}
