//! Recording and replay of frame dumps, in MCAP (the log format Foxglove opens).
//!
//! # The recording format (gaitrig recording version 1)
//!
//! An MCAP file, written with the `mcap` crate, chunked and **uncompressed**
//! (MJPEG does not compress further, and uncompressed chunks let replay lend
//! frames straight out of the memory map). It holds:
//!
//! | channel / record            | schema (encoding)                         | message |
//! |-----------------------------|-------------------------------------------|---------|
//! | `/cam/<id>/mjpeg`           | `foxglove.CompressedImage` (protobuf)     | one camera frame: `data` = the bytes the camera sent, `format` = `jpeg`, `frame_id` = camera id, `timestamp` = capture time on CLOCK_REALTIME |
//! | `/cam/<id>/frame_flags`     | `gaitrig.FrameFlags` (jsonschema, json)   | only for a frame whose header flags differ from the stream's (e.g. `DRIVER_ERROR`): its sequence and flags |
//! | `/cam/<id>/calibration`     | `foxglove.CameraCalibration` (protobuf)   | the camera's calibration, when one exists |
//! | `/frameset`                 | `gaitrig.Frameset` (jsonschema, json)     | [`schema::FramesetRecord`] |
//! | `/trigger`                  | `gaitrig.TriggerEvent` (jsonschema, json) | [`schema::TriggerRecord`] |
//! | metadata `gaitrig.recording`| -                                         | `format_version`, `software`, `software_version`, `rig_config` (the rig TOML) |
//! | metadata `gaitrig.recording_stats` | -                                  | written at a clean end: per camera `<id>.written`, `<id>.dropped` (frames the recorder had to drop) |
//! | metadata `gaitrig.calibration` | -                                     | when a calibration file exists: `format_version` (1) and `calibration_toml`, the whole file (intrinsics and extrinsics, `gaitrig_core::calibration`'s format) |
//!
//! Invariants of a frame message: `log_time` = the capture time, CLOCK_MONOTONIC
//! ns (exactly `FrameHeader::capture_mono_ns`); `publish_time` = the
//! header's `publish_mono_ns`; the MCAP `sequence` = the camera sequence
//! (V4L2 sequences are 32-bit; the reader unwraps wrap-arounds); per channel
//! the sequence strictly increases, and a gap is a lost frame. The camera
//! channel's metadata holds `camera_id`, `camera_index`, `width`, `height`,
//! `fourcc` and `flags` (the header flags of the stream). Chunks are closed
//! after [`writer::WriterOptions::chunk_max_ms`] (500 ms) or `chunk_bytes`
//! (8 MiB), whichever comes first, so a crash loses at most the open chunk:
//! about half a second, plus what was queued.
//!
//! ```no_run
//! use gaitrig_record::reader::Recording;
//! let rec = Recording::open(std::path::Path::new("trial.mcap"))?;
//! let index = rec.index()?;
//! for cam in &index.cameras {
//!     println!("{}: {} frames", cam.id, cam.frames.len());
//! }
//! # Ok::<(), gaitrig_record::RecordError>(())
//! ```

pub mod inspect;
pub mod proto;
pub mod reader;
pub mod recorder;
pub mod recover;
pub mod replay;
pub mod schema;
pub mod writer;

use std::path::PathBuf;

/// Version of the gaitrig recording layout (channels, metadata) described above.
pub const RECORDING_FORMAT_VERSION: u32 = 1;
/// Metadata record of the recording (software, rig config).
pub const META_RECORDING: &str = "gaitrig.recording";
/// Metadata record of the calibration file in force when the recording started.
pub const META_CALIBRATION: &str = "gaitrig.calibration";
/// Metadata record of the recorder's counters at a clean end.
pub const META_STATS: &str = "gaitrig.recording_stats";
/// Topic of framesets.
pub const TOPIC_FRAMESET: &str = "/frameset";
/// Topic of trigger events.
pub const TOPIC_TRIGGER: &str = "/trigger";

/// The topic of a camera's frames.
pub fn camera_topic(camera_id: &str) -> String {
    format!("/cam/{camera_id}/mjpeg")
}

/// The topic of a camera's calibration.
pub fn calibration_topic(camera_id: &str) -> String {
    format!("/cam/{camera_id}/calibration")
}

/// The topic of a camera's per-frame flag exceptions.
pub fn frame_flags_topic(camera_id: &str) -> String {
    format!("/cam/{camera_id}/frame_flags")
}

/// The camera id of a frame topic, if it is one.
pub fn camera_of_topic(topic: &str) -> Option<&str> {
    topic.strip_prefix("/cam/")?.strip_suffix("/mjpeg").filter(|id| !id.is_empty() && !id.contains('/'))
}

/// Errors of recording, reading and recovering. Each names the file, last.
#[derive(Debug, thiserror::Error)]
pub enum RecordError {
    /// An I/O error.
    #[error("{action}: {source}: {path}")]
    Io {
        /// What was being done.
        action: &'static str,
        /// The error.
        source: std::io::Error,
        /// The file.
        path: PathBuf,
    },
    /// The file exists and would be overwritten.
    #[error("recording file already exists (refusing to overwrite it): {path}")]
    Exists {
        /// The file.
        path: PathBuf,
    },
    /// Not an MCAP file at all.
    #[error("not an MCAP recording (the file does not start with the MCAP magic bytes): {path}")]
    NotMcap {
        /// The file.
        path: PathBuf,
    },
    /// Damaged content.
    #[error("recording is damaged at byte {offset}: {detail}: {path}")]
    Corrupt {
        /// Byte offset of the damaged record.
        offset: u64,
        /// What is wrong.
        detail: String,
        /// The file.
        path: PathBuf,
    },
    /// A record or message that does not decode.
    #[error("recording is damaged at byte {offset}: {what} ({source}): {path}")]
    Undecodable {
        /// Byte offset of the damaged record.
        offset: u64,
        /// What it should have been.
        what: String,
        /// The decoder's error.
        source: Box<dyn std::error::Error + Send + Sync + 'static>,
        /// The file.
        path: PathBuf,
    },
    /// Valid MCAP that this build cannot read (e.g. compressed chunks).
    #[error("recording uses {detail}, which gaitrig does not read: {path}")]
    Unsupported {
        /// What.
        detail: String,
        /// The file.
        path: PathBuf,
    },
    /// The MCAP writer failed.
    /// The message holds the writer's whole cause chain (its I/O error
    /// too) before the path, so the path stays last however it is shown.
    #[error("writing the recording failed: {}: {}", gaitrig_core::error::chain(source), path.display())]
    Mcap {
        /// The writer's error.
        source: mcap::McapError,
        /// The file.
        path: PathBuf,
    },
    /// The recorder was misused (e.g. a camera id the MCAP topic cannot carry).
    #[error("recorder: {detail}: {path}")]
    Setup {
        /// What.
        detail: String,
        /// The file.
        path: PathBuf,
    },
}

impl RecordError {
    /// True if this is the disk (or quota) being full.
    pub fn is_disk_full(&self) -> bool {
        let io = match self {
            RecordError::Io { source, .. } => Some(source),
            RecordError::Mcap { source: mcap::McapError::Io(e), .. } => Some(e),
            _ => None,
        };
        io.and_then(|e| e.raw_os_error()).is_some_and(|c| c == libc::ENOSPC || c == libc::EDQUOT)
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn topics_round_trip() {
        assert_eq!(camera_of_topic(&camera_topic("cam3")), Some("cam3"));
        assert_eq!(camera_of_topic("/cam//mjpeg"), None);
        assert_eq!(camera_of_topic("/frameset"), None);
        assert_eq!(camera_of_topic(&calibration_topic("cam3")), None);
    }

    #[test]
    fn disk_full_is_recognised() {
        let e = RecordError::Io {
            action: "write",
            source: std::io::Error::from_raw_os_error(libc::ENOSPC),
            path: "x".into(),
        };
        assert!(e.is_disk_full());
        assert!(e.to_string().ends_with(": x"));
    }
}
