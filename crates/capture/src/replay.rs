//! `gaitctl replay`: publishes a recording through the same iceoryx2 services
//! and headers as live capture (`<prefix>/cam/<id>/mjpeg`, [`FrameHeader`]).
//!
//! One thread walks all cameras' frames in capture order, waits for each
//! frame's due time ([`gaitrig_record::replay::Pacer`]), and publishes it with
//! [`CameraPublisher::publish`]: the JPEG goes from the memory map into the
//! loaned sample (the one copy), with no allocation per frame. A subscriber
//! sees the recorded sequence, capture times (monotonic and realtime), size,
//! fourcc and flags, with [`flags::REPLAY`] added; `lost_before` is the gap to
//! the camera's previous frame, as live.
//!
//! [`FrameHeader`]: gaitrig_core::frame::FrameHeader
//! [`flags::REPLAY`]: gaitrig_core::frame::flags::REPLAY
//!
//! ```no_run
//! use gaitrig_core::clock::SystemClock;
//! use gaitrig_capture::publish::ServiceSizing;
//! use gaitrig_capture::replay::publish_recording;
//! use gaitrig_record::replay::{ReplayFile, ReplayOptions};
//! use std::sync::{Arc, atomic::AtomicBool};
//! let file = ReplayFile::open("trial.mcap".as_ref(), ReplayOptions::default(), Arc::new(SystemClock))?;
//! let sizing = ServiceSizing { max_payload_bytes: 1 << 20, max_subscribers: 4, subscriber_buffer: 8, subscriber_max_borrowed: 2 };
//! let report = publish_recording(&file, "gaitrig", sizing, &AtomicBool::new(false))?;
//! println!("{} frames", report.frames);
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```

use crate::publish::{CameraPublisher, PublishError, ServiceSizing, node};
use gaitrig_record::replay::ReplayFile;
use serde::Serialize;
use std::sync::atomic::{AtomicBool, Ordering};

/// Why a replay stopped.
#[derive(Debug, thiserror::Error)]
pub enum ReplayError {
    /// Publishing failed.
    #[error(transparent)]
    Publish(#[from] PublishError),
    /// The recording is damaged (a chunk's CRC does not match).
    #[error(transparent)]
    Damaged(#[from] gaitrig_record::RecordError),
}

/// What a replay published.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ReplayReport {
    /// Frames published.
    pub frames: u64,
    /// JPEG bytes published.
    pub bytes: u64,
    /// Frames that could not be published (no free sample).
    pub dropped: u64,
    /// Passes over the file (more than one when looping).
    pub passes: u64,
    /// Wall time, ns.
    pub elapsed_ns: u64,
}

impl ReplayReport {
    /// Frames per second.
    pub fn fps(&self) -> f64 {
        self.frames as f64 * 1e9 / self.elapsed_ns.max(1) as f64
    }
    /// MB (10^6 bytes) per second.
    pub fn mb_per_s(&self) -> f64 {
        self.bytes as f64 * 1e3 / self.elapsed_ns.max(1) as f64
    }
}

/// Publishes the whole file (again and again when looping, until `stop`).
pub fn publish_recording(
    file: &ReplayFile,
    prefix: &str,
    sizing: ServiceSizing,
    stop: &AtomicBool,
) -> Result<ReplayReport, ReplayError> {
    let ix = file.index();
    let largest = ix.cameras.iter().flat_map(|c| c.frames.iter().map(|f| f.len)).max().unwrap_or(0);
    let sizing = ServiceSizing { max_payload_bytes: sizing.max_payload_bytes.max(largest), ..sizing };
    let node = node("gaitctl-replay")?;
    let publishers = ix
        .cameras
        .iter()
        .map(|c| CameraPublisher::new(&node, prefix, &c.id, c.camera_index, sizing))
        .collect::<Result<Vec<_>, _>>()?;
    let schedule = file.schedule();
    let clock = file.clock();
    let pacer = *file.pacer();
    let rec = file.recording();
    let mut prev_seq: Vec<Option<u64>> = vec![None; ix.cameras.len()];
    let mut report = ReplayReport { frames: 0, bytes: 0, dropped: 0, passes: 0, elapsed_ns: 0 };
    let start = file.origin();
    let mut pass = 0u64;
    'outer: loop {
        for &(c, i) in &schedule {
            if stop.load(Ordering::Relaxed) {
                break 'outer;
            }
            let (Some(track), Some(publisher), Some(meta)) =
                (ix.cameras.get(c), publishers.get(c), file.frame_meta(c, i, pass))
            else {
                continue;
            };
            let Some(f) = track.frames.get(i) else {
                continue;
            };
            if let Some(due) = pacer.due(start, pass, f.capture) {
                clock.sleep_until(due);
            }
            let lost_before = match prev_seq[c] {
                Some(p) if meta.sequence > p + 1 => (meta.sequence - p - 1).min(u64::from(u32::MAX)) as u32,
                _ => 0,
            };
            prev_seq[c] = Some(meta.sequence);
            let realtime_offset = if f.realtime_ns != 0 { f.realtime_ns - f.capture.0 as i64 } else { 0 };
            file.check(f)?;
            let data = rec.frame_bytes(f);
            match publisher.publish(&meta, lost_before, realtime_offset, data, clock.now()) {
                Ok(_) => {
                    report.frames += 1;
                    report.bytes += data.len() as u64;
                }
                Err(e @ PublishError::Loan { .. }) => {
                    report.dropped += 1;
                    tracing::trace!(camera = %track.id, "replay frame not published: {e}");
                }
                Err(e) => return Err(e.into()),
            }
        }
        report.passes += 1;
        if !file.looping() || schedule.is_empty() {
            break;
        }
        pass += 1;
    }
    report.elapsed_ns = clock.now().since(start);
    Ok(report)
}
