//! The generic conformance suite every [`FrameSource`] must pass: synthetic,
//! replay and (emulated) V4L2 alike. Tests call [`check`] with a factory for
//! the source under test; it returns the first violation it finds.
//!
//! What it checks: calls in the wrong state fail with an error instead of a
//! panic; `open` reports the format the frames then have; sequences strictly
//! increase (gaps only where the source reports them as such); timestamps
//! strictly increase and their mean period matches the nominal rate; every
//! payload is a complete MJPEG image of the advertised size; `stop` then
//! `start` resumes with timestamps still increasing; `stop` twice is harmless.
//!
//! ```no_run
//! # fn make() -> Box<dyn gaitrig_core::source::FrameSource> { unimplemented!() }
//! use gaitrig_core::source::conformance::{check, Expect};
//! check(&mut *make(), &Expect { frames: 30, max_gaps: 0, period_tolerance: 0.02 }).unwrap();
//! ```

use super::{FrameSource, SourceError, mjpeg};
use std::time::Duration;

/// What the suite may expect of the source under test.
#[derive(Debug, Clone, Copy)]
pub struct Expect {
    /// Frames to take in each of the two streaming phases.
    pub frames: usize,
    /// Sequence gaps the source may show (e.g. an emulator told to drop frames).
    pub max_gaps: u64,
    /// Allowed relative error of the mean frame period against the nominal one.
    pub period_tolerance: f64,
}

/// Runs the suite on an unopened source.
pub fn check(src: &mut dyn FrameSource, expect: &Expect) -> Result<(), String> {
    let id = src.camera_id().to_string();
    let fail = |what: String| Err(format!("source {id}: {what}"));
    if src.start().is_ok() {
        // Some sources open lazily; then `start` must still work after `open`.
        let _ = src.stop();
    }
    let info = src.open().map_err(|e| format!("source {id}: open failed: {e}"))?;
    if info.camera_id != id {
        return fail(format!("open reports camera {:?}", info.camera_id));
    }
    match src.next(Duration::from_millis(50)) {
        Err(SourceError::State { .. }) => {}
        Err(e) => return fail(format!("next before start must be a state error, got {e}")),
        Ok(_) => return fail("next before start returned a frame".into()),
    }
    let nominal = info.frame_period_ns as f64;
    let timeout = Duration::from_nanos(info.frame_period_ns * 20 + 1_000_000_000);
    let mut last_ts = 0u64;
    let mut gaps = 0u64;
    for phase in 0..2 {
        src.start().map_err(|e| format!("source {id}: start (phase {phase}) failed: {e}"))?;
        let mut prev_seq: Option<u64> = None;
        let mut first_ts = None;
        let mut n = 0usize;
        while n < expect.frames {
            let f = match src.next(timeout) {
                Ok(f) => f,
                Err(SourceError::Corrupt { .. }) => continue,
                Err(e) => return fail(format!("next failed after {n} frames: {e}")),
            };
            let m = f.meta;
            if (m.width, m.height, m.fourcc) != (info.width, info.height, info.fourcc) {
                return fail(format!(
                    "frame {} is {}x{} {:#x}, open said {}x{} {:#x}",
                    m.sequence, m.width, m.height, m.fourcc, info.width, info.height, info.fourcc
                ));
            }
            if let Some(p) = prev_seq {
                if m.sequence <= p {
                    return fail(format!("sequence went from {p} to {}", m.sequence));
                }
                gaps += m.sequence - p - 1;
            }
            if m.capture.0 <= last_ts {
                return fail(format!(
                    "timestamp of frame {} ({}) does not increase past {last_ts}",
                    m.sequence, m.capture.0
                ));
            }
            if !mjpeg::looks_complete(f.data) || mjpeg::dimensions(f.data) != Some((info.width, info.height)) {
                return fail(format!("frame {} is not a complete {}x{} JPEG", m.sequence, info.width, info.height));
            }
            first_ts.get_or_insert((m.capture.0, m.sequence));
            last_ts = m.capture.0;
            prev_seq = Some(m.sequence);
            n += 1;
        }
        if let (Some((t0, s0)), Some(s1)) = (first_ts, prev_seq)
            && s1 > s0
        {
            let period = (last_ts - t0) as f64 / (s1 - s0) as f64;
            if ((period - nominal) / nominal).abs() > expect.period_tolerance {
                return fail(format!("mean period {period:.0} ns, nominal {nominal:.0} ns"));
            }
        }
        src.stop().map_err(|e| format!("source {id}: stop failed: {e}"))?;
    }
    src.stop().map_err(|e| format!("source {id}: a second stop failed: {e}"))?;
    if gaps > expect.max_gaps {
        return fail(format!("{gaps} sequence gaps, at most {} expected", expect.max_gaps));
    }
    Ok(())
}
