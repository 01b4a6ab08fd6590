//! Live previews: one named thread (`preview`) subscribes to every camera's
//! `<prefix>/cam/<id>/mjpeg` service and, at the preview rate, takes the
//! latest sample of each, copies its JPEG out and lets the sample go at
//! once. Capture never waits for it: the subscribers have a one-sample
//! buffer with iceoryx2's safe overflow, so gaitd overwrites what the
//! screen has not taken, and the screen never holds a sample longer than
//! one copy.
//!
//! The frames go out as ready-made live-feed messages ([`frame_message`]:
//! a 28-byte header, then the JPEG as the browser can decode it, see
//! [`crate::jpeg`]), published through a `tokio::sync::watch` channel that
//! keeps only the latest set: a slow browser skips sets, it never queues
//! them.
//!
//! The subscribers are opened again when gaitd restarts (the poller bumps
//! the target's generation), when they are dropped because gaitd is away,
//! and when a camera sent nothing for [`REOPEN_AFTER_NS`] (a service of a
//! gaitd that died).
//!
//! ```
//! use gaitrig_ui::preview::{frame_message, parse_frame_message, FRAME_HEADER_LEN};
//! let m = frame_message(3, 42, 7, 640, 480, &[0xFF, 0xD8, 0xFF, 0xD9]);
//! assert_eq!(m.len(), FRAME_HEADER_LEN + 4);
//! let (h, jpeg) = parse_frame_message(&m).unwrap();
//! assert_eq!((h.camera_index, h.sequence, h.width, h.height), (3, 42, 640, 480));
//! assert_eq!(jpeg, &[0xFF, 0xD8, 0xFF, 0xD9]);
//! ```

use crate::jpeg::browser_jpeg;
use bytes::Bytes;
use gaitrig_capture::publish::{self, CameraSubscriber};
use gaitrig_core::clock::{MonoNs, SharedClock};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::thread::JoinHandle;
use std::time::Duration;
use tokio::sync::watch;

/// Kind byte of a frame message.
pub const FRAME_KIND: u8 = b'F';
/// Version of the frame message.
pub const FRAME_MESSAGE_VERSION: u8 = 1;
/// Bytes before the JPEG in a frame message.
pub const FRAME_HEADER_LEN: usize = 28;
/// A camera that sent nothing this long has its subscriber opened again, ns.
pub const REOPEN_AFTER_NS: u64 = 5_000_000_000;
/// How often a missing service is looked for again, ns.
const RETRY_OPEN_NS: u64 = 1_000_000_000;

/// The header of a frame message (little-endian).
///
/// | offset | type | field |
/// |---|---|---|
/// | 0 | u8 | kind, `b'F'` |
/// | 1 | u8 | version, 1 |
/// | 2 | u16 | camera index in the rig |
/// | 4 | u64 | camera frame sequence |
/// | 12 | u64 | capture time, CLOCK_MONOTONIC ns |
/// | 20 | u32 | width, px |
/// | 24 | u32 | height, px |
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct FrameMessageHeader {
    /// Camera index in the rig.
    pub camera_index: u16,
    /// Camera frame sequence.
    pub sequence: u64,
    /// Capture time, CLOCK_MONOTONIC ns.
    pub capture_mono_ns: u64,
    /// Width, px.
    pub width: u32,
    /// Height, px.
    pub height: u32,
}

/// A frame message: the header, then `jpeg`.
pub fn frame_message(index: u16, sequence: u64, capture_mono_ns: u64, width: u32, height: u32, jpeg: &[u8]) -> Bytes {
    let mut m = Vec::with_capacity(FRAME_HEADER_LEN + jpeg.len());
    m.push(FRAME_KIND);
    m.push(FRAME_MESSAGE_VERSION);
    m.extend_from_slice(&index.to_le_bytes());
    m.extend_from_slice(&sequence.to_le_bytes());
    m.extend_from_slice(&capture_mono_ns.to_le_bytes());
    m.extend_from_slice(&width.to_le_bytes());
    m.extend_from_slice(&height.to_le_bytes());
    m.extend_from_slice(jpeg);
    Bytes::from(m)
}

/// The header and JPEG of a frame message; `None` when it is not one.
pub fn parse_frame_message(m: &[u8]) -> Option<(FrameMessageHeader, &[u8])> {
    if m.len() < FRAME_HEADER_LEN || m[0] != FRAME_KIND || m[1] != FRAME_MESSAGE_VERSION {
        return None;
    }
    let u16_at = |i: usize| u16::from_le_bytes([m[i], m[i + 1]]);
    let u32_at = |i: usize| u32::from_le_bytes([m[i], m[i + 1], m[i + 2], m[i + 3]]);
    let u64_at = |i: usize| u64::from_le_bytes(m[i..i + 8].try_into().unwrap_or([0; 8]));
    Some((
        FrameMessageHeader {
            camera_index: u16_at(2),
            sequence: u64_at(4),
            capture_mono_ns: u64_at(12),
            width: u32_at(20),
            height: u32_at(24),
        },
        &m[FRAME_HEADER_LEN..],
    ))
}

/// One camera's latest preview.
#[derive(Debug, Clone, PartialEq)]
pub struct PreviewFrame {
    /// Camera frame sequence.
    pub sequence: u64,
    /// When the screen took it.
    pub taken: MonoNs,
    /// The live-feed message (header + JPEG).
    pub message: Bytes,
}

impl PreviewFrame {
    /// The JPEG.
    pub fn jpeg(&self) -> Bytes {
        self.message.slice(FRAME_HEADER_LEN.min(self.message.len())..)
    }
}

/// The latest preview of every camera, by rig index.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct PreviewSet {
    /// Grows with every set published.
    pub tick: u64,
    /// Camera ids, by rig index.
    pub cameras: Vec<String>,
    /// Latest frame, by rig index.
    pub frames: Vec<Option<PreviewFrame>>,
}

/// What the preview thread should subscribe to (set by the poller).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct PreviewTarget {
    /// The iceoryx2 service prefix gaitd publishes under.
    pub prefix: String,
    /// Camera ids, by rig index.
    pub cameras: Vec<String>,
    /// gaitd's generation ([`crate::view::Link::generation`]).
    pub generation: u64,
    /// gaitd is up.
    pub up: bool,
}

/// Counters of the preview thread.
#[derive(Debug, Default)]
pub struct PreviewStats {
    /// Samples received (most are let go without a copy).
    pub samples: AtomicU64,
    /// Frames copied out as previews.
    pub frames: AtomicU64,
    /// Samples that were not a usable JPEG or header.
    pub bad: AtomicU64,
    /// Subscribers opened.
    pub opened: AtomicU64,
}

/// The preview thread.
#[derive(Debug)]
pub struct Previews {
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<()>>,
    /// Its counters.
    pub stats: Arc<PreviewStats>,
}

struct Slot {
    sub: Option<CameraSubscriber>,
    next_try: MonoNs,
    last_sample: MonoNs,
}

impl Previews {
    /// Starts the thread: it follows `target`, takes frames at `fps` and
    /// publishes them on `out`.
    pub fn start(
        fps: f64,
        clock: SharedClock,
        mut target: watch::Receiver<PreviewTarget>,
        out: watch::Sender<Arc<PreviewSet>>,
    ) -> std::io::Result<Previews> {
        let stop = Arc::new(AtomicBool::new(false));
        let stats = Arc::new(PreviewStats::default());
        let (st, stats2) = (stop.clone(), stats.clone());
        let period_ns = (1e9 / fps.clamp(0.1, 60.0)) as u64;
        let thread = std::thread::Builder::new().name("preview".into()).spawn(move || {
            let mut node = None;
            let mut node_retry = MonoNs(0);
            let mut cur = PreviewTarget::default();
            let mut slots: Vec<Slot> = Vec::new();
            let mut set = PreviewSet::default();
            let mut next = clock.now();
            while !st.load(Ordering::Relaxed) {
                next = next.add_ns(period_ns);
                let now = clock.now();
                if next.0 < now.0 {
                    next = now.add_ns(period_ns);
                }
                // Sleep in short steps so that a stop is seen quickly.
                while clock.now().0 < next.0 && !st.load(Ordering::Relaxed) {
                    let left = next.since(clock.now());
                    std::thread::sleep(Duration::from_nanos(left.min(100_000_000)));
                }
                let now = clock.now();
                if target.has_changed().unwrap_or(false) {
                    let t = target.borrow_and_update().clone();
                    if t.generation != cur.generation || t.prefix != cur.prefix || t.cameras != cur.cameras || !t.up {
                        slots.clear();
                    }
                    if t.cameras != cur.cameras {
                        set = PreviewSet {
                            tick: set.tick + 1,
                            cameras: t.cameras.clone(),
                            frames: vec![None; t.cameras.len()],
                        };
                        out.send_replace(Arc::new(set.clone()));
                    }
                    cur = t;
                }
                if !cur.up || cur.cameras.is_empty() {
                    continue;
                }
                if node.is_none() {
                    if now.0 < node_retry.0 {
                        continue;
                    }
                    match publish::node("gaitui-preview") {
                        Ok(n) => node = Some(n),
                        Err(e) => {
                            tracing::warn!("previews: cannot create the iceoryx2 node: {e}");
                            node_retry = now.add_ns(5_000_000_000);
                            continue;
                        }
                    }
                }
                let Some(n) = node.as_ref() else { continue };
                if slots.len() != cur.cameras.len() {
                    slots = cur.cameras.iter().map(|_| Slot { sub: None, next_try: now, last_sample: now }).collect();
                }
                let mut changed = false;
                for (i, (id, slot)) in cur.cameras.iter().zip(slots.iter_mut()).enumerate() {
                    if slot.sub.is_some() && now.since(slot.last_sample) >= REOPEN_AFTER_NS {
                        slot.sub = None;
                        slot.next_try = now;
                    }
                    if slot.sub.is_none() && now.0 >= slot.next_try.0 {
                        slot.next_try = now.add_ns(RETRY_OPEN_NS);
                        match CameraSubscriber::open(n, &cur.prefix, id, 1) {
                            Ok(s) => {
                                stats2.opened.fetch_add(1, Ordering::Relaxed);
                                slot.sub = Some(s);
                                slot.last_sample = now;
                            }
                            Err(e) => tracing::debug!(camera = %id, "previews: {e}"),
                        }
                    }
                    let Some(sub) = slot.sub.as_ref() else { continue };
                    let mut latest = None;
                    loop {
                        match sub.receive() {
                            Ok(Some(s)) => {
                                stats2.samples.fetch_add(1, Ordering::Relaxed);
                                latest = Some(s);
                            }
                            Ok(None) => break,
                            Err(e) => {
                                tracing::debug!(camera = %id, "previews: {e}");
                                latest = None;
                                slot.sub = None;
                                break;
                            }
                        }
                    }
                    let Some(sample) = latest else { continue };
                    slot.last_sample = now;
                    let h = *sample.user_header();
                    let payload = sample.payload();
                    let message = if h.validate().is_ok() && h.payload_len as usize == payload.len() {
                        browser_jpeg(payload)
                            .ok()
                            .map(|j| frame_message(i as u16, h.sequence, h.capture_mono_ns, h.width, h.height, &j))
                    } else {
                        None
                    };
                    drop(sample);
                    match message {
                        Some(message) => {
                            stats2.frames.fetch_add(1, Ordering::Relaxed);
                            if let Some(f) = set.frames.get_mut(i) {
                                *f = Some(PreviewFrame { sequence: h.sequence, taken: now, message });
                                changed = true;
                            }
                        }
                        None => {
                            stats2.bad.fetch_add(1, Ordering::Relaxed);
                        }
                    }
                }
                if changed {
                    set.tick += 1;
                    out.send_replace(Arc::new(set.clone()));
                }
            }
        })?;
        Ok(Previews { stop, thread: Some(thread), stats })
    }
}

impl Drop for Previews {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    proptest! {
        #[test]
        fn frame_messages_round_trip(i in any::<u16>(), seq in any::<u64>(), t in any::<u64>(), w in any::<u32>(), h in any::<u32>(), jpeg in proptest::collection::vec(any::<u8>(), 0..64)) {
            let m = frame_message(i, seq, t, w, h, &jpeg);
            let (hd, j) = parse_frame_message(&m).unwrap();
            prop_assert_eq!(hd, FrameMessageHeader { camera_index: i, sequence: seq, capture_mono_ns: t, width: w, height: h });
            prop_assert_eq!(j, &jpeg[..]);
            prop_assert!(parse_frame_message(&m[..FRAME_HEADER_LEN - 1]).is_none());
        }
    }
}
