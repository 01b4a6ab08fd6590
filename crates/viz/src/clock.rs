//! The trial's time base: for each frameset of the trial, its tick and, per
//! camera, the recorded frame it holds (log time and image timestamp), so
//! that the analysis lines up with the recording in Foxglove.
//!
//! In a recording each camera frame is a `foxglove.CompressedImage` whose
//! log time is the capture time (CLOCK_MONOTONIC) and whose `timestamp` is the
//! capture time on CLOCK_REALTIME ([`gaitrig_record::reader::FrameRef`]).
//! The stage hands each frameset's JPEGs over as slices of the memory-mapped
//! file, so the offset of a slice in the file names its frame exactly:
//! [`RecordingStamps`] collects, frameset by frameset, the frames the stage's
//! own assembly chose. Frameset `n` (counted from 0) is trial frame `n`, as the
//! stage numbers keyframes.
//!
//! Without a recording (a live run) there are no camera frames to point at:
//! [`TrialClock::from_trial`] puts the trial's times on a clock starting at 0.
//!
//! ```
//! use gaitrig_viz::clock::{FrameStamp, FramesetStamp, TrialClock};
//! let f = FrameStamp { log_time_ns: 5_000, timestamp_ns: 1_700_000_000_000_005_000 };
//! let clock = TrialClock::new(
//!     vec!["cam0".into()],
//!     vec![FramesetStamp { tick_mono_ns: 4_990, cameras: vec![Some(f)] }],
//! );
//! assert_eq!(clock.realtime_minus_mono_ns, Some(1_700_000_000_000_000_000));
//! assert_eq!(clock.log_time_ns(0, 0.0), 4_990);
//! assert_eq!(clock.header_time_ns(4_990), 1_700_000_000_000_004_990);
//! assert_eq!(clock.camera_frame(0, 0), Some(f));
//! ```

use std::collections::HashMap;

use gaitrig_record::reader::{Recording, RecordingIndex};

/// A recorded camera frame's times.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
pub struct FrameStamp {
    /// The message's log time: capture, CLOCK_MONOTONIC ns.
    pub log_time_ns: u64,
    /// The image's `timestamp`: capture, CLOCK_REALTIME ns.
    pub timestamp_ns: i64,
}

/// One frameset: its tick and each camera's frame, in rig order.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct FramesetStamp {
    /// The frameset's tick, CLOCK_MONOTONIC ns.
    pub tick_mono_ns: u64,
    /// Per camera (as [`TrialClock::cameras`]), its frame, `None` if missing.
    pub cameras: Vec<Option<FrameStamp>>,
}

/// The time base of a trial.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct TrialClock {
    /// Camera ids, in rig order.
    pub cameras: Vec<String>,
    /// Framesets, by trial frame number (empty without a recording).
    pub framesets: Vec<FramesetStamp>,
    /// CLOCK_REALTIME - CLOCK_MONOTONIC, the median over the frames; `None`
    /// without recorded frames.
    pub realtime_minus_mono_ns: Option<i64>,
}

impl TrialClock {
    /// From framesets; the clock offset is measured on their frames.
    pub fn new(cameras: Vec<String>, framesets: Vec<FramesetStamp>) -> TrialClock {
        let mut d: Vec<i64> = framesets
            .iter()
            .flat_map(|f| f.cameras.iter().flatten())
            .map(|s| s.timestamp_ns.wrapping_sub(s.log_time_ns as i64))
            .collect();
        let realtime_minus_mono_ns = if d.is_empty() {
            None
        } else {
            let mid = d.len() / 2;
            Some(*d.select_nth_unstable(mid).1)
        };
        TrialClock { cameras, framesets, realtime_minus_mono_ns }
    }

    /// A clock without a recording: trial time `t` is `t` s after 0.
    pub fn from_trial(cameras: Vec<String>) -> TrialClock {
        TrialClock { cameras, framesets: Vec::new(), realtime_minus_mono_ns: None }
    }

    /// Whether the times are the recording's.
    pub fn is_recorded(&self) -> bool {
        !self.framesets.is_empty()
    }

    /// The log time of trial frame `frame` at trial time `t_s`: its
    /// frameset's tick, else `t_s` after the first tick (or after 0).
    pub fn log_time_ns(&self, frame: u64, t_s: f64) -> u64 {
        match usize::try_from(frame).ok().and_then(|i| self.framesets.get(i)) {
            Some(f) => f.tick_mono_ns,
            None => {
                let base = self.framesets.first().map_or(0, |f| f.tick_mono_ns);
                base.saturating_add((t_s.max(0.0) * 1e9).round() as u64)
            }
        }
    }

    /// The header timestamp for a log time: on CLOCK_REALTIME when the
    /// recording tells its offset, else the log time itself.
    pub fn header_time_ns(&self, log_time_ns: u64) -> i64 {
        (log_time_ns as i64).wrapping_add(self.realtime_minus_mono_ns.unwrap_or(0))
    }

    /// The recorded frame of camera `camera` (index in [`TrialClock::cameras`]) in trial frame `frame`.
    pub fn camera_frame(&self, frame: u64, camera: usize) -> Option<FrameStamp> {
        let f = self.framesets.get(usize::try_from(frame).ok()?)?;
        f.cameras.get(camera).copied().flatten()
    }

    /// The index of a camera id.
    pub fn camera_index(&self, id: &str) -> Option<usize> {
        self.cameras.iter().position(|c| c == id)
    }
}

/// Collects the recorded frames of the stage's framesets (see the module docs).
#[derive(Debug)]
pub struct RecordingStamps {
    base: usize,
    len: usize,
    by_offset: HashMap<usize, FrameStamp>,
    cameras: Vec<String>,
    framesets: Vec<FramesetStamp>,
}

impl RecordingStamps {
    /// For the framesets of `rec` (indexed as `index`).
    pub fn new(rec: &Recording, index: &RecordingIndex) -> RecordingStamps {
        let by_offset = index
            .cameras
            .iter()
            .flat_map(|t| t.frames.iter())
            .map(|f| (f.offset, FrameStamp { log_time_ns: f.capture.0, timestamp_ns: f.realtime_ns }))
            .collect();
        RecordingStamps {
            base: rec.bytes().as_ptr() as usize,
            len: rec.bytes().len(),
            by_offset,
            cameras: Vec::new(),
            framesets: Vec::new(),
        }
    }

    /// Takes the next frameset: its tick and, per camera in rig order, the
    /// JPEG the stage's frameset callback was handed (a slice of the
    /// recording; `None` for a missing camera).
    pub fn frameset(&mut self, tick_mono_ns: u64, images: &[(&str, Option<&[u8]>)]) {
        if self.cameras.is_empty() {
            self.cameras = images.iter().map(|(c, _)| c.to_string()).collect();
        }
        let cameras = images
            .iter()
            .map(|(_, jpeg)| {
                let j = (*jpeg)?;
                let off = (j.as_ptr() as usize).checked_sub(self.base).filter(|&o| o < self.len)?;
                self.by_offset.get(&off).copied()
            })
            .collect();
        self.framesets.push(FramesetStamp { tick_mono_ns, cameras });
    }

    /// The clock.
    pub fn finish(self) -> TrialClock {
        TrialClock::new(self.cameras, self.framesets)
    }
}
