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

/// The call of the [`FrameSource`] API that failed.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Call {
    /// `open`.
    Open,
    /// `start` of a streaming phase (0 or 1).
    Start(u8),
    /// `next`, after this many frames of the phase.
    Next(usize),
    /// `stop` after a phase.
    Stop,
    /// A second `stop`.
    SecondStop,
}

impl std::fmt::Display for Call {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Call::Open => write!(f, "open"),
            Call::Start(p) => write!(f, "start (phase {p})"),
            Call::Next(n) => write!(f, "next after {n} frames"),
            Call::Stop => write!(f, "stop"),
            Call::SecondStop => write!(f, "a second stop"),
        }
    }
}

/// The first violation the suite found.
#[derive(Debug, thiserror::Error)]
pub enum ConformanceError {
    /// A call that must succeed failed.
    #[error("source {camera}: {call} failed: {source}")]
    Failed {
        /// The source's camera id.
        camera: String,
        /// Which call.
        call: Call,
        /// Its error.
        source: SourceError,
    },
    /// `open` reported another camera.
    #[error("source {camera}: open reports camera {reported:?}")]
    WrongCamera {
        /// The source's camera id.
        camera: String,
        /// What `open` said.
        reported: String,
    },
    /// `next` before `start` failed with another error than [`SourceError::State`].
    #[error("source {camera}: next before start must be a state error, got {source}")]
    NextBeforeStart {
        /// The source's camera id.
        camera: String,
        /// What it returned instead.
        source: SourceError,
    },
    /// `next` before `start` returned a frame.
    #[error("source {camera}: next before start returned a frame")]
    FrameBeforeStart {
        /// The source's camera id.
        camera: String,
    },
    /// A frame of another format than `open` reported.
    #[error("source {camera}: frame {sequence} is {}x{} {:#x}, open said {}x{} {:#x}", got.0, got.1, got.2, opened.0, opened.1, opened.2)]
    Format {
        /// The source's camera id.
        camera: String,
        /// The frame.
        sequence: u64,
        /// Its width, height and fourcc.
        got: (u32, u32, u32),
        /// What `open` reported.
        opened: (u32, u32, u32),
    },
    /// A sequence number did not increase.
    #[error("source {camera}: sequence went from {from} to {to}")]
    Sequence {
        /// The source's camera id.
        camera: String,
        /// The previous one.
        from: u64,
        /// This one.
        to: u64,
    },
    /// A timestamp did not increase.
    #[error("source {camera}: timestamp of frame {sequence} ({capture_ns}) does not increase past {previous_ns}")]
    Timestamp {
        /// The source's camera id.
        camera: String,
        /// The frame.
        sequence: u64,
        /// Its capture time, ns.
        capture_ns: u64,
        /// The previous frame's, ns.
        previous_ns: u64,
    },
    /// A payload that is not a complete JPEG of the advertised size.
    #[error("source {camera}: frame {sequence} is not a complete {width}x{height} JPEG")]
    Payload {
        /// The source's camera id.
        camera: String,
        /// The frame.
        sequence: u64,
        /// Advertised width.
        width: u32,
        /// Advertised height.
        height: u32,
    },
    /// The mean frame period is off the nominal one.
    #[error("source {camera}: mean period {period_ns:.0} ns, nominal {nominal_ns:.0} ns")]
    Period {
        /// The source's camera id.
        camera: String,
        /// Measured, ns.
        period_ns: f64,
        /// Nominal, ns.
        nominal_ns: f64,
    },
    /// More sequence gaps than allowed.
    #[error("source {camera}: {gaps} sequence gaps, at most {allowed} expected")]
    Gaps {
        /// The source's camera id.
        camera: String,
        /// Gaps seen.
        gaps: u64,
        /// Gaps allowed.
        allowed: u64,
    },
}

/// Runs the suite on an unopened source.
pub fn check(src: &mut dyn FrameSource, expect: &Expect) -> Result<(), ConformanceError> {
    let camera = src.camera_id().to_string();
    let failed = |call: Call| {
        let camera = camera.clone();
        move |source| ConformanceError::Failed { camera, call, source }
    };
    if src.start().is_ok() {
        // Some sources open lazily; then `start` must still work after `open`.
        let _ = src.stop();
    }
    let info = src.open().map_err(failed(Call::Open))?;
    if info.camera_id != camera {
        return Err(ConformanceError::WrongCamera { camera, reported: info.camera_id });
    }
    match src.next(Duration::from_millis(50)) {
        Err(SourceError::State { .. }) => {}
        Err(source) => return Err(ConformanceError::NextBeforeStart { camera, source }),
        Ok(_) => return Err(ConformanceError::FrameBeforeStart { camera }),
    }
    let nominal = info.frame_period_ns as f64;
    let timeout = Duration::from_nanos(info.frame_period_ns * 20 + 1_000_000_000);
    let opened = (info.width, info.height, info.fourcc);
    let mut last_ts = 0u64;
    let mut gaps = 0u64;
    for phase in 0..2u8 {
        src.start().map_err(failed(Call::Start(phase)))?;
        let mut prev_seq: Option<u64> = None;
        let mut first_ts = None;
        let mut n = 0usize;
        while n < expect.frames {
            let f = match src.next(timeout) {
                Ok(f) => f,
                Err(SourceError::Corrupt { .. }) => continue,
                Err(e) => return Err(failed(Call::Next(n))(e)),
            };
            let m = f.meta;
            if (m.width, m.height, m.fourcc) != opened {
                return Err(ConformanceError::Format {
                    camera,
                    sequence: m.sequence,
                    got: (m.width, m.height, m.fourcc),
                    opened,
                });
            }
            if let Some(p) = prev_seq {
                if m.sequence <= p {
                    return Err(ConformanceError::Sequence { camera, from: p, to: m.sequence });
                }
                gaps += m.sequence - p - 1;
            }
            if m.capture.0 <= last_ts {
                return Err(ConformanceError::Timestamp {
                    camera,
                    sequence: m.sequence,
                    capture_ns: m.capture.0,
                    previous_ns: last_ts,
                });
            }
            if !mjpeg::looks_complete(f.data) || mjpeg::dimensions(f.data) != Some((info.width, info.height)) {
                return Err(ConformanceError::Payload {
                    camera,
                    sequence: m.sequence,
                    width: info.width,
                    height: info.height,
                });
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
                return Err(ConformanceError::Period { camera, period_ns: period, nominal_ns: nominal });
            }
        }
        src.stop().map_err(failed(Call::Stop))?;
    }
    src.stop().map_err(failed(Call::SecondStop))?;
    if gaps > expect.max_gaps {
        return Err(ConformanceError::Gaps { camera, gaps, allowed: expect.max_gaps });
    }
    Ok(())
}
