//! `gaitctl inspect`: what a recording holds, computed from its index.
//!
//! Lost frames are the gaps in each camera's sequence numbers (a gap of 3 to 7
//! is 3 lost frames), whatever lost them: the camera, the driver, or the
//! recorder's queue; `recorder_dropped` says how many of them the recorder
//! itself dropped, when the recording ended cleanly and wrote its counters.
//!
//! ```
//! use gaitrig_record::inspect::sequence_gaps;
//! assert_eq!(sequence_gaps(&[1, 2, 3, 7, 8]), (3, 1));
//! assert_eq!(sequence_gaps(&[]), (0, 0));
//! ```

use super::reader::{End, Recording, RecordingIndex};
use super::{RecordError, TOPIC_FRAMESET, TOPIC_TRIGGER};
use serde::Serialize;
use std::fmt::Write as _;
use std::path::PathBuf;

/// Frames lost and number of gaps in a sequence list (in capture order).
pub fn sequence_gaps(seqs: &[u64]) -> (u64, u64) {
    let mut lost = 0;
    let mut gaps = 0;
    for w in seqs.windows(2) {
        if w[1] > w[0] + 1 {
            lost += w[1] - w[0] - 1;
            gaps += 1;
        }
    }
    (lost, gaps)
}

/// One camera in a recording.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct CameraSummary {
    /// Camera id.
    pub camera: String,
    /// Topic.
    pub topic: String,
    /// Width x height, px.
    pub width: u32,
    /// Height, px.
    pub height: u32,
    /// Frames in the file.
    pub frames: u64,
    /// First and last sequence.
    pub first_sequence: Option<u64>,
    /// Last sequence.
    pub last_sequence: Option<u64>,
    /// Frames lost (sequence gaps).
    pub lost: u64,
    /// Number of gaps.
    pub gaps: u64,
    /// Of the lost frames, dropped by the recorder (from its counters).
    pub recorder_dropped: Option<u64>,
    /// Mean frame rate over the camera's span.
    pub fps: Option<f64>,
    /// JPEG bytes.
    pub bytes: u64,
}

/// A recording summarised.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Inspection {
    /// The file.
    pub file: PathBuf,
    /// File size.
    pub file_bytes: u64,
    /// Complete (Data End, footer, magic).
    pub complete: bool,
    /// Has a summary (index).
    pub indexed: bool,
    /// How the file ends.
    pub end: End,
    /// Software that wrote it.
    pub software: Option<String>,
    /// gaitrig recording format version.
    pub format_version: Option<String>,
    /// First log time, ns.
    pub start_ns: Option<u64>,
    /// Last log time, ns.
    pub end_ns: Option<u64>,
    /// Duration, s.
    pub duration_s: f64,
    /// Per camera.
    pub cameras: Vec<CameraSummary>,
    /// Framesets.
    pub framesets: u64,
    /// Trigger events.
    pub trigger_events: u64,
    /// Cameras with a calibration.
    pub calibrated_cameras: Vec<String>,
    /// All messages.
    pub messages: u64,
    /// Complete chunks.
    pub chunks: u64,
    /// Messages read from a half-written last chunk.
    pub salvaged: u64,
    /// Rig configuration recorded (TOML), present or not.
    pub has_rig_config: bool,
}

/// Summarises an index.
pub fn summarise(file: PathBuf, rec: &Recording, ix: &RecordingIndex) -> Inspection {
    let stats = ix.metadata_named(super::META_STATS);
    let cameras = ix
        .cameras
        .iter()
        .map(|c| {
            let seqs: Vec<u64> = c.frames.iter().map(|f| f.sequence).collect();
            let (lost, gaps) = sequence_gaps(&seqs);
            let span = match (c.frames.first(), c.frames.last()) {
                (Some(a), Some(b)) if c.frames.len() > 1 => Some(b.capture.since(a.capture)),
                _ => None,
            };
            CameraSummary {
                camera: c.id.clone(),
                topic: super::camera_topic(&c.id),
                width: c.width,
                height: c.height,
                frames: c.frames.len() as u64,
                first_sequence: seqs.first().copied(),
                last_sequence: seqs.last().copied(),
                lost,
                gaps,
                recorder_dropped: stats.and_then(|m| m.get(&format!("{}.dropped", c.id))).and_then(|v| v.parse().ok()),
                fps: span.filter(|&s| s > 0).map(|s| (c.frames.len() - 1) as f64 * 1e9 / s as f64),
                bytes: c.frames.iter().map(|f| f.len as u64).sum(),
            }
        })
        .collect();
    let start_ns = ix.messages.iter().map(|m| m.log_time).min();
    let end_ns = ix.messages.iter().map(|m| m.log_time).max();
    let meta = ix.metadata_named(super::META_RECORDING);
    let _ = rec;
    Inspection {
        file,
        file_bytes: ix.file_len,
        complete: ix.end.is_complete(),
        indexed: ix.summary,
        end: ix.end.clone(),
        software: meta.and_then(|m| m.get("software_version")).map(|v| format!("gaitrig {v}")),
        format_version: meta.and_then(|m| m.get("format_version")).cloned(),
        start_ns,
        end_ns,
        duration_s: match (start_ns, end_ns) {
            (Some(a), Some(b)) => (b - a) as f64 / 1e9,
            _ => 0.0,
        },
        cameras,
        framesets: ix.messages_on(TOPIC_FRAMESET).count() as u64,
        trigger_events: ix.messages_on(TOPIC_TRIGGER).count() as u64,
        calibrated_cameras: ix
            .channels
            .values()
            .filter_map(|c| c.topic.strip_prefix("/cam/")?.strip_suffix("/calibration").map(str::to_string))
            .collect(),
        messages: ix.messages.len() as u64,
        chunks: ix.chunks as u64,
        salvaged: ix.salvaged as u64,
        has_rig_config: meta.is_some_and(|m| m.contains_key("rig_config")),
    }
}

/// Opens, indexes and summarises a file.
pub fn inspect(path: &std::path::Path) -> Result<Inspection, RecordError> {
    let rec = Recording::open(path)?;
    let ix = rec.index()?;
    Ok(summarise(path.to_path_buf(), &rec, &ix))
}

impl Inspection {
    /// The human-readable report.
    pub fn to_text(&self) -> String {
        let mut s = String::new();
        let _ = writeln!(s, "file:       {}", self.file.display());
        let _ = writeln!(s, "size:       {:.1} MB", self.file_bytes as f64 / 1e6);
        let state = match &self.end {
            End::Complete if self.indexed => "complete, indexed".to_string(),
            End::Complete => "complete, not indexed (run `gaitctl recover` to add the index)".to_string(),
            End::Truncated { good_len, reason } => format!(
                "TRUNCATED: {reason}; read {good_len} of {} bytes (run `gaitctl recover` to fix it)",
                self.file_bytes
            ),
        };
        let _ = writeln!(s, "state:      {state}");
        if let Some(v) = &self.software {
            let _ = writeln!(s, "written by: {v} (recording format {})", self.format_version.as_deref().unwrap_or("?"));
        }
        let _ = writeln!(s, "duration:   {:.3} s", self.duration_s);
        let _ = writeln!(s, "chunks:     {}  messages: {}", self.chunks, self.messages);
        if self.salvaged > 0 {
            let _ = writeln!(s, "salvaged:   {} messages from a half-written chunk", self.salvaged);
        }
        let _ = writeln!(s, "cameras:    {}", self.cameras.len());
        for c in &self.cameras {
            let fps = c.fps.map(|f| format!("{f:.2} fps")).unwrap_or_else(|| "-".into());
            let dropped = c.recorder_dropped.map(|d| format!(" (recorder dropped {d})")).unwrap_or_default();
            let _ = writeln!(
                s,
                "  {:<10} {}x{}  frames {:>7}  lost {:>5} in {} gaps{}  {}  {:.1} MB",
                c.camera,
                c.width,
                c.height,
                c.frames,
                c.lost,
                c.gaps,
                dropped,
                fps,
                c.bytes as f64 / 1e6
            );
        }
        let _ = writeln!(s, "framesets:  {}", self.framesets);
        let _ = writeln!(s, "triggers:   {}", self.trigger_events);
        let cal = if self.calibrated_cameras.is_empty() { "none".into() } else { self.calibrated_cameras.join(", ") };
        let _ = writeln!(s, "calibrated: {cal}");
        s
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    proptest! {
        #[test]
        fn gaps_count_exactly_the_missing_numbers(keep in proptest::collection::vec(any::<bool>(), 1..300)) {
            let seqs: Vec<u64> = keep.iter().enumerate().filter(|(_, k)| **k).map(|(i, _)| i as u64).collect();
            let (lost, _) = sequence_gaps(&seqs);
            let expected = match (seqs.first(), seqs.last()) {
                (Some(a), Some(b)) => b - a + 1 - seqs.len() as u64,
                _ => 0,
            };
            prop_assert_eq!(lost, expected);
        }
    }
}
