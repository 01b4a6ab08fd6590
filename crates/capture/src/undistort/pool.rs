//! The undistortion worker pool behind a [`FrameTap`].
//!
//! Cameras are assigned to workers round-robin (camera `i` to worker
//! `i % workers`), so each output service has exactly one publisher. Every
//! camera has its own **mailbox**: room for `queue_depth` pending frames
//! (default 1: only the latest frame) in `queue_depth + 2` preallocated
//! slots of `max_jpeg_bytes` (the slot the tap writes into, the slot the
//! worker decodes from, and the pending ones: triple buffering at depth 1).
//! A worker serves its cameras round-robin among those with a pending frame
//! ([`RoundRobin`]), taking that camera's oldest pending frame. So when the
//! workers are short of CPU every camera of a worker gets the same share of
//! it (within one image), and at depth 1 the frame a worker decodes is the
//! newest its camera had when the worker picked it (why not one queue per
//! worker: `docs/undistortion.md`).
//!
//! Before any of that, the tap offers a frame only if it lies on a rig tick
//! the stride admits ([`super::stride`]: every `m`-th tick, the same ticks
//! for every camera, `m` chosen from the workers' load with `[undistort]
//! stride = "auto"`), so that when the workers cannot keep up the ticks that
//! are undistorted are undistorted for every camera and form framesets.
//! Frames of the other ticks are counted ([`CameraStats::dropped_stride`]).
//!
//! The scheduling is plain values: [`Mailbox`] (which slot the tap writes,
//! which the worker holds, which are pending; what a new frame replaces) and
//! [`RoundRobin`] (which camera next). The pool keeps each camera's
//! [`Mailbox`] packed in one atomic word and changes it only by
//! compare-and-swap of those transitions.
//!
//! # Invariants
//!
//! - **The tap never blocks and never allocates.** On the capture thread it
//!   copies the JPEG into its camera's writer slot, posts it with one
//!   compare-and-swap (retried only if the worker changed the mailbox in
//!   between), and unparks the camera's worker. No lock is ever waited for.
//! - **The tap and the worker never touch the same slot.** The writer slot,
//!   the worker's slot and the pending slots are always distinct, and only
//!   the tap moves the writer slot. Each slot has a mutex only to make that
//!   handoff safe Rust: the tap only try-locks it, which cannot fail by this
//!   protocol; should it ever fail, or two threads tap the same camera at
//!   once (one capture thread per camera never does), the new frame is
//!   dropped and counted rather than waited for.
//! - **Newest wins.** When `queue_depth` frames of a camera are pending, a
//!   new frame replaces the oldest of them, which is counted as dropped
//!   ([`CameraStats::dropped_queue`]).
//! - **Every frame is counted once.** Each frame the tap sees is published
//!   ([`CameraStats::processed`]) or counted in exactly one of
//!   [`CameraStats::dropped_stride`], [`CameraStats::dropped_queue`], [`CameraStats::dropped_oversize`]
//!   (larger than the slots), [`CameraStats::decode_errors`] (a corrupt
//!   JPEG is decoded once and counted there, not retried) or
//!   [`CameraStats::sink_errors`]. Frames still pending when the pool stops
//!   (after capture has stopped) are counted in `dropped_queue`.
//! - **Capture order.** Each camera has one worker, which takes its pending
//!   frames oldest first, so each camera's images come out in capture order;
//!   an image's `dropped_before` says how many frames of its camera (by
//!   sequence) since the previous image have no image, whatever the cause.
//!
//! Each frame is decoded and remapped band by band ([`super::fused`]); a
//! frame that path fails on for another reason goes the unfused way and is
//! counted ([`CameraStats::fused_fallbacks`]). Each camera's images have the
//! chroma subsampling of its [`PoolCamera::chroma`]. The raw MJPEG stream and
//! the recorder are unaffected by any of this.
//!
//! Workers are threads named `undist-<n>`, at nice [`WORKER_NICE`] (so that
//! when the machine is short of CPU, capture, publishing and the subscribers
//! of the raw streams go first and undistortion is what drops); each owns its
//! decoders, maps and output [`ImageSink`] (created on the worker thread, so
//! sinks need not be `Send`).
//!
//! ```
//! use gaitrig_capture::undistort::pool::{Mailbox, RoundRobin, VecSink, UndistortPool, PoolCamera, PoolConfig};
//! use gaitrig_core::camera::{Distortion, Intrinsics};
//! use gaitrig_core::clock::SystemClock;
//! use std::sync::Arc;
//! let k = Intrinsics::from_hfov(64, 32, 70.0);
//! let cams = vec![PoolCamera::new("cam0", 0, &k, &Distortion::default(), k.matrix())];
//! let (sink, _images) = VecSink::factory();
//! let pool = UndistortPool::start(cams, PoolConfig::default(), sink, Arc::new(SystemClock)).unwrap();
//! assert_eq!(pool.stats().cameras[0].processed, 0);
//! pool.stop();
//!
//! // The scheduling core: a newer frame replaces the pending one...
//! let (m, replaced) = Mailbox::new(1).post();
//! assert_eq!(replaced, None);
//! let first = m.pending_slots().next();
//! let (m, replaced) = m.post();
//! assert_eq!(replaced, first, "the older frame is dropped, its slot written next");
//! // ...and a worker takes it, then serves the next camera with a frame.
//! let (m, _slot) = m.take().unwrap();
//! assert_eq!(m.pending(), 0);
//! let mut rr = RoundRobin::new(3);
//! assert_eq!(rr.pick(|_| true), Some(0));
//! assert_eq!(rr.pick(|c| c != 1), Some(2));
//! assert_eq!(rr.pick(|_| true), Some(0));
//! ```

use std::collections::HashMap;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex, OnceLock, PoisonError, TryLockError};
use std::thread::{JoinHandle, Thread};
use std::time::Duration;

use nalgebra::Matrix3;

use super::stride::{Stride, TickGate};
use super::{OutputChroma, Undistorter};
use gaitrig_core::camera::{Distortion, Intrinsics};
use gaitrig_core::clock::Clock;
use gaitrig_core::frame::FrameHeader;
use gaitrig_core::image::ImageHeader;
use gaitrig_core::tap::FrameTap;

/// Errors of the pool.
#[derive(Debug, thiserror::Error)]
pub enum PoolError {
    /// A worker thread could not start.
    #[error("cannot start undistortion worker {worker}: {source}")]
    Spawn {
        /// Worker index.
        worker: usize,
        /// The error.
        source: std::io::Error,
    },
    /// The output could not be set up or written.
    #[error("undistortion output for camera {camera}: {source}")]
    Sink {
        /// Camera id (or its service).
        camera: String,
        /// What failed (iceoryx2's error).
        source: Box<dyn std::error::Error + Send + Sync + 'static>,
    },
    /// A worker was asked to publish for a camera it has no publisher of.
    #[error("undistortion output for camera {camera}: no publisher for this camera")]
    NoPublisher {
        /// Camera index.
        camera: String,
    },
}

/// Largest [`PoolConfig::queue_depth`].
pub const MAX_QUEUE_DEPTH: usize = 8;

/// Pool settings.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PoolConfig {
    /// Worker threads (at most one per camera).
    pub workers: usize,
    /// Pending frames per camera, 1 to [`MAX_QUEUE_DEPTH`] (others are
    /// clamped into that range, with a warning). 1, the default, keeps only
    /// each camera's latest frame; more absorb short stalls of a worker at
    /// the price of staler images when it is behind. Each camera has
    /// `queue_depth + 2` slots of `max_jpeg_bytes`.
    pub queue_depth: usize,
    /// Largest JPEG accepted, bytes.
    pub max_jpeg_bytes: usize,
    /// Which rig ticks are undistorted ([`super::stride`]).
    pub stride: Stride,
    /// The rig tick period, ns (the cameras' frame interval; 0: no ticks,
    /// every frame is offered whatever the stride).
    pub tick_period_ns: u64,
}

impl Default for PoolConfig {
    /// 2 workers, depth 1, 1 MiB JPEGs, every frame offered (stride 1, no
    /// ticks); `gaitd` sets the stride and period from the rig file.
    fn default() -> Self {
        PoolConfig { workers: 2, queue_depth: 1, max_jpeg_bytes: 1 << 20, stride: Stride::Every(1), tick_period_ns: 0 }
    }
}

/// A camera the pool undistorts.
#[derive(Debug, Clone)]
pub struct PoolCamera {
    /// Camera id.
    pub id: String,
    /// Camera index in the rig (`FrameHeader::camera_index`).
    pub index: u16,
    /// Calibrated intrinsics (image size included).
    pub intrinsics: Intrinsics,
    /// Calibrated distortion.
    pub distortion: Distortion,
    /// Camera matrix of the output images.
    pub new_k: Matrix3<f64>,
    /// Output chroma subsampling.
    pub chroma: OutputChroma,
}

impl PoolCamera {
    /// A camera entry, with the default output chroma (4:2:0).
    pub fn new(id: &str, index: u16, k: &Intrinsics, d: &Distortion, new_k: Matrix3<f64>) -> PoolCamera {
        PoolCamera { id: id.to_string(), index, intrinsics: *k, distortion: *d, new_k, chroma: OutputChroma::default() }
    }

    /// The same camera with output chroma `chroma`.
    pub fn with_chroma(self, chroma: OutputChroma) -> PoolCamera {
        PoolCamera { chroma, ..self }
    }
}

/// Where undistorted images go. `send` loans a buffer of `len` bytes for
/// camera `camera` (an index into the pool's camera list), calls `fill` to
/// write payload and header, and publishes it if `fill` returns true.
pub trait ImageSink {
    /// Loans, fills and sends one image.
    fn send(
        &mut self,
        camera: usize,
        len: usize,
        fill: &mut dyn FnMut(&mut [u8], &mut ImageHeader) -> bool,
    ) -> Result<(), PoolError>;
}

/// Creates a worker's sink on the worker thread: `(worker, cameras of the pool, indices of this worker's cameras)`.
pub type SinkFactory =
    Arc<dyn Fn(usize, &[PoolCamera], &[usize]) -> Result<Box<dyn ImageSink>, PoolError> + Send + Sync>;

/// Counters of one camera.
#[derive(Debug, Default)]
struct CameraCounters {
    received: AtomicU64,
    processed: AtomicU64,
    dropped_queue: AtomicU64,
    dropped_oversize: AtomicU64,
    decode_errors: AtomicU64,
    sink_errors: AtomicU64,
    fused_fallbacks: AtomicU64,
    dropped_stride: AtomicU64,
    /// Sequence of the first frame the tap saw (`u64::MAX` before it).
    first_sequence: AtomicU64,
}

/// A snapshot of one camera's counters.
pub use gaitrig_core::tap::status::UndistortCameraStats as CameraStats;

/// A snapshot of the pool's counters.
#[derive(Debug, Clone, PartialEq, Default, serde::Serialize, serde::Deserialize)]
pub struct PoolStats {
    /// Per camera.
    pub cameras: Vec<CameraStats>,
    /// Busy time of each worker, ns (throughput = processed / busy).
    pub worker_busy_ns: Vec<u64>,
    /// The stride in force: every how many rig ticks is undistorted.
    #[serde(default)]
    pub stride: u32,
}

impl PoolStats {
    /// Total images published.
    pub fn processed(&self) -> u64 {
        self.cameras.iter().map(|c| c.processed).sum()
    }
    /// Total frames dropped for any reason.
    pub fn dropped(&self) -> u64 {
        self.cameras
            .iter()
            .map(|c| c.dropped_queue + c.dropped_oversize + c.decode_errors + c.sink_errors + c.dropped_stride)
            .sum()
    }

    /// What `gaitctl status` shows: the totals, throughput and each camera.
    pub fn status(&self) -> gaitrig_core::tap::status::UndistortStatus {
        let busy_s: f64 = self.worker_busy_ns.iter().sum::<u64>() as f64 / 1e9;
        gaitrig_core::tap::status::UndistortStatus {
            images: self.processed(),
            dropped: self.dropped(),
            fused_fallbacks: self.cameras.iter().map(|c| c.fused_fallbacks).sum(),
            decode_errors: self.cameras.iter().map(|c| c.decode_errors).sum(),
            stride: self.stride,
            dropped_stride: self.cameras.iter().map(|c| c.dropped_stride).sum(),
            frames_per_busy_s: if busy_s > 0.0 { self.processed() as f64 / busy_s } else { 0.0 },
            worker_busy_s: self.worker_busy_ns.iter().map(|&b| b as f64 / 1e9).collect(),
            cameras: self.cameras.clone(),
        }
    }
}

/// One camera's mailbox: which of its `depth + 2` slots the tap writes into
/// (the writer slot), which one its worker holds (the reader slot, if any),
/// and which hold pending frames, oldest first. A plain value whose
/// transitions are all the scheduling there is: the pool keeps it packed in
/// one atomic word and replaces it by compare-and-swap. The writer slot, the
/// reader slot and the pending slots are always distinct (see
/// [`Mailbox::is_consistent`]).
///
/// ```
/// use gaitrig_capture::undistort::pool::Mailbox;
/// let m = Mailbox::new(2);
/// let (m, _) = m.post(); // frame 0
/// let (m, _) = m.post(); // frame 1
/// let oldest = m.pending_slots().next();
/// let (m, replaced) = m.post(); // frame 2 replaces frame 0
/// assert_eq!(replaced, oldest);
/// assert_eq!(Some(m.writer()), oldest, "frame 0's slot is written next");
/// let (m, slot) = m.take().unwrap(); // the worker takes frame 1
/// assert_eq!((m.reader(), m.pending()), (Some(slot), 1));
/// assert!(m.take().is_none(), "one frame in hand at a time");
/// let (m, _) = m.release().take().unwrap(); // frame 2
/// assert!(m.release().is_idle());
/// ```
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Mailbox {
    depth: u8,
    writer: u8,
    reader: Option<u8>,
    len: u8,
    pending: [u8; MAX_QUEUE_DEPTH],
}

/// The packed `reader` of a mailbox whose worker holds no slot.
const NO_SLOT: u8 = 0xF;

impl Mailbox {
    /// An empty mailbox for `depth` pending frames (clamped to
    /// 1..=[`MAX_QUEUE_DEPTH`]); the tap writes slot 0 first.
    pub fn new(depth: usize) -> Mailbox {
        let depth = depth.clamp(1, MAX_QUEUE_DEPTH) as u8;
        Mailbox { depth, writer: 0, reader: None, len: 0, pending: [0; MAX_QUEUE_DEPTH] }
    }

    /// Pending frames it holds at most.
    pub fn depth(&self) -> usize {
        self.depth as usize
    }

    /// Slots it needs: `depth + 2`.
    pub fn slots(&self) -> usize {
        self.depth as usize + 2
    }

    /// The slot the tap writes the next frame into.
    pub fn writer(&self) -> usize {
        self.writer as usize
    }

    /// The slot the worker holds, if it holds one.
    pub fn reader(&self) -> Option<usize> {
        self.reader.map(usize::from)
    }

    /// Pending frames.
    pub fn pending(&self) -> usize {
        self.len as usize
    }

    /// The slots of the pending frames, oldest first.
    pub fn pending_slots(&self) -> impl Iterator<Item = usize> + '_ {
        self.pending[..self.pending()].iter().map(|&s| s as usize)
    }

    /// No frame pending and none in the worker's hands.
    pub fn is_idle(&self) -> bool {
        self.len == 0 && self.reader.is_none()
    }

    /// The writer slot, the reader slot and the pending slots are distinct
    /// slots of this mailbox, and at most `depth` frames are pending.
    pub fn is_consistent(&self) -> bool {
        let n = self.slots();
        let mut seen = 0u32;
        let all = std::iter::once(self.writer()).chain(self.reader()).chain(self.pending_slots());
        for s in all {
            if s >= n || seen & (1 << s) != 0 {
                return false;
            }
            seen |= 1 << s;
        }
        self.len <= self.depth
    }

    fn in_use(&self, slot: u8) -> bool {
        slot == self.writer || self.reader == Some(slot) || self.pending[..self.pending()].contains(&slot)
    }

    fn pop_oldest(&mut self) -> u8 {
        let (oldest, n) = (self.pending[0], self.pending());
        self.pending.copy_within(1..n, 0);
        self.len -= 1;
        self.pending[self.pending()] = 0;
        oldest
    }

    /// The tap has filled the writer slot: its frame becomes the newest
    /// pending one. With fewer than `depth` frames pending a free slot
    /// becomes the writer slot; otherwise the oldest pending frame is
    /// replaced: its slot is returned (the caller counts its frame as
    /// dropped) and is the next writer slot.
    #[must_use]
    pub fn post(self) -> (Mailbox, Option<usize>) {
        let mut m = self;
        // Below `depth` pending frames a free slot exists: the writer, the
        // reader and at most `depth - 1` pending frames fill `depth + 1` of
        // the `depth + 2` slots.
        let free = if m.len < m.depth { (0..m.slots() as u8).find(|&s| !m.in_use(s)) } else { None };
        let replaced = match free {
            Some(f) => {
                m.pending[m.pending()] = m.writer;
                m.len += 1;
                m.writer = f;
                None
            }
            None if m.len == 0 => return (m, None), // not reachable, see above
            None => {
                let oldest = m.pop_oldest();
                m.pending[m.pending()] = m.writer;
                m.len += 1;
                m.writer = oldest;
                Some(oldest as usize)
            }
        };
        (m, replaced)
    }

    /// The worker takes the oldest pending frame: returns the new state and
    /// the frame's slot, or `None` when nothing is pending or the worker
    /// still holds a slot.
    #[must_use]
    pub fn take(self) -> Option<(Mailbox, usize)> {
        if self.reader.is_some() || self.len == 0 {
            return None;
        }
        let mut m = self;
        let s = m.pop_oldest();
        m.reader = Some(s);
        Some((m, s as usize))
    }

    /// The worker is done with its slot; it becomes free.
    #[must_use]
    pub fn release(self) -> Mailbox {
        Mailbox { reader: None, ..self }
    }

    /// Empties the mailbox (the pool stopping, its worker gone): returns the
    /// new state and how many frames it held (pending or in the worker's
    /// hands), all of them dropped.
    #[must_use]
    pub fn clear(self) -> (Mailbox, usize) {
        let held = self.pending() + usize::from(self.reader.is_some());
        (Mailbox { len: 0, reader: None, pending: [0; MAX_QUEUE_DEPTH], ..self }, held)
    }

    /// Nibbles: depth, len, writer, reader (`NO_SLOT` for none), then the
    /// pending slots.
    fn pack(self) -> u64 {
        let nibbles = [self.depth, self.len, self.writer, self.reader.unwrap_or(NO_SLOT)];
        nibbles.iter().chain(&self.pending).enumerate().fold(0u64, |b, (i, &v)| b | (u64::from(v) & 0xF) << (4 * i))
    }

    fn unpack(b: u64) -> Mailbox {
        let nib = |i: usize| ((b >> (4 * i)) & 0xF) as u8;
        let reader = nib(3);
        Mailbox {
            depth: nib(0),
            len: nib(1),
            writer: nib(2),
            reader: (reader != NO_SLOT).then_some(reader),
            pending: std::array::from_fn(|i| nib(4 + i)),
        }
    }
}

/// Which of a worker's cameras it serves next: the first with a pending
/// frame at or after the one after the camera served last, wrapping around.
/// A camera with a pending frame is served within `n` picks, and cameras
/// that always have a frame pending are served in turn.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RoundRobin {
    next: usize,
    n: usize,
}

impl RoundRobin {
    /// Round-robin over cameras `0..n` (positions in the worker's list).
    pub fn new(n: usize) -> RoundRobin {
        RoundRobin { next: 0, n }
    }

    /// The next camera for which `ready` is true, if any.
    pub fn pick(&mut self, mut ready: impl FnMut(usize) -> bool) -> Option<usize> {
        let c = (0..self.n).map(|k| (self.next + k) % self.n).find(|&c| ready(c))?;
        self.next = (c + 1) % self.n;
        Some(c)
    }
}

#[derive(Debug)]
struct Slot {
    header: FrameHeader,
    len: usize,
    data: Box<[u8]>,
}

/// What became of a frame the tap offered a camera's mailbox.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Posted {
    /// Pending, nothing replaced.
    Pending,
    /// Pending; it replaced the oldest pending frame, which is dropped.
    Replaced,
    /// Not posted (never expected: another tap call of the same camera in
    /// progress, the writer slot locked, or larger than the slots).
    Refused,
}

/// One camera's mailbox and slots.
#[derive(Debug)]
struct CameraBox {
    /// The packed [`Mailbox`].
    state: AtomicU64,
    slots: Box<[Mutex<Slot>]>,
    /// Set while a tap call writes into this mailbox.
    tapping: AtomicBool,
}

impl CameraBox {
    fn new(depth: usize, max_jpeg: usize) -> CameraBox {
        let m = Mailbox::new(depth);
        CameraBox {
            state: AtomicU64::new(m.pack()),
            slots: (0..m.slots())
                .map(|_| {
                    Mutex::new(Slot {
                        header: FrameHeader::new("", 0),
                        len: 0,
                        data: vec![0u8; max_jpeg].into_boxed_slice(),
                    })
                })
                .collect(),
            tapping: AtomicBool::new(false),
        }
    }

    fn load(&self) -> Mailbox {
        Mailbox::unpack(self.state.load(Ordering::Acquire))
    }

    /// Applies transition `f` by compare-and-swap; `None` when `f` declines.
    fn update<R>(&self, f: impl Fn(Mailbox) -> Option<(Mailbox, R)>) -> Option<R> {
        let mut cur = self.state.load(Ordering::Acquire);
        loop {
            let (next, r) = f(Mailbox::unpack(cur))?;
            match self.state.compare_exchange_weak(cur, next.pack(), Ordering::AcqRel, Ordering::Acquire) {
                Ok(_) => return Some(r),
                Err(now) => cur = now,
            }
        }
    }

    /// The tap's side: copies the frame into the writer slot and posts it.
    fn post(&self, header: &FrameHeader, payload: &[u8]) -> Posted {
        if self.tapping.swap(true, Ordering::Acquire) {
            return Posted::Refused;
        }
        let r = self.post_exclusive(header, payload);
        self.tapping.store(false, Ordering::Release);
        r
    }

    fn post_exclusive(&self, header: &FrameHeader, payload: &[u8]) -> Posted {
        // Only the tap moves the writer slot, so it stays the tap's while it
        // copies, and the worker never holds it.
        let Some(slot) = self.slots.get(self.load().writer()) else {
            return Posted::Refused;
        };
        {
            let mut g = match slot.try_lock() {
                Ok(g) => g,
                Err(TryLockError::Poisoned(p)) => p.into_inner(),
                Err(TryLockError::WouldBlock) => return Posted::Refused,
            };
            let Some(dst) = g.data.get_mut(..payload.len()) else {
                return Posted::Refused;
            };
            dst.copy_from_slice(payload);
            g.header = *header;
            g.len = payload.len();
        }
        match self.update(|m| Some(m.post())) {
            Some(Some(_)) => Posted::Replaced,
            _ => Posted::Pending,
        }
    }

    /// The worker's side: takes the oldest pending frame's slot.
    fn take(&self) -> Option<usize> {
        self.update(Mailbox::take)
    }

    /// The worker is done with its slot.
    fn release(&self) {
        let _ = self.update(|m| Some((m.release(), ())));
    }

    /// Empties the mailbox; returns how many frames it held.
    fn clear(&self) -> usize {
        self.update(|m| Some(m.clear())).unwrap_or(0)
    }
}

#[derive(Debug)]
struct Shared {
    cameras: Vec<PoolCamera>,
    by_index: HashMap<u16, usize>,
    counters: Vec<CameraCounters>,
    boxes: Vec<CameraBox>,
    /// Each worker's thread, set by the worker when it starts (the tap
    /// unparks it when it posts a frame).
    wakers: Vec<OnceLock<Thread>>,
    busy_ns: Vec<AtomicU64>,
    /// Which ticks are offered to the workers.
    gate: TickGate,
    /// Each worker's utilisation at stride 1 (f64 bits), for the automatic stride.
    loads: Vec<AtomicU64>,
    /// When the stride is next set (monotonic ns).
    next_stride_ns: AtomicU64,
    stop: AtomicBool,
    max_jpeg: usize,
}

impl Shared {
    fn worker_of(&self, camera: usize) -> usize {
        camera % self.wakers.len().max(1)
    }
}

/// The capture-side end of the pool; see the module docs.
#[derive(Debug, Clone)]
pub struct UndistortTap {
    shared: Arc<Shared>,
}

impl FrameTap for UndistortTap {
    fn name(&self) -> &str {
        "undistort"
    }

    fn frame(&self, header: &FrameHeader, payload: &[u8]) {
        let s = &*self.shared;
        let Some(&cam) = s.by_index.get(&header.camera_index) else {
            return;
        };
        let c = &s.counters[cam];
        if c.received.fetch_add(1, Ordering::Relaxed) == 0 {
            c.first_sequence.store(header.sequence, Ordering::Release);
        }
        if payload.len() > s.max_jpeg {
            c.dropped_oversize.fetch_add(1, Ordering::Relaxed);
            return;
        }
        if s.stop.load(Ordering::Relaxed) {
            c.dropped_queue.fetch_add(1, Ordering::Relaxed);
            return;
        }
        if !s.gate.admit(header.capture_mono_ns) {
            c.dropped_stride.fetch_add(1, Ordering::Relaxed);
            return;
        }
        match s.boxes[cam].post(header, payload) {
            Posted::Pending => {}
            Posted::Replaced | Posted::Refused => {
                c.dropped_queue.fetch_add(1, Ordering::Relaxed);
            }
        }
        if let Some(t) = s.wakers[s.worker_of(cam)].get() {
            t.unpark();
        }
    }

    fn capture_stopped(&self) {}
}

/// How long an idle worker sleeps between looks at its mailboxes when no
/// tap wakes it.
const IDLE_WAIT: Duration = Duration::from_millis(20);

/// The running pool.
#[derive(Debug)]
pub struct UndistortPool {
    shared: Arc<Shared>,
    handles: Vec<JoinHandle<()>>,
}

impl UndistortPool {
    /// Starts `config.workers` workers (at most one per camera) for `cameras`.
    pub fn start(
        cameras: Vec<PoolCamera>,
        config: PoolConfig,
        sink: SinkFactory,
        clock: Arc<dyn Clock>,
    ) -> Result<UndistortPool, PoolError> {
        let nw = config.workers.clamp(1, cameras.len().max(1));
        let depth = config.queue_depth.clamp(1, MAX_QUEUE_DEPTH);
        if depth != config.queue_depth {
            tracing::warn!(
                queue_depth = config.queue_depth,
                used = depth,
                "undistortion queue depth out of range 1..={MAX_QUEUE_DEPTH}"
            );
        }
        let shared = Arc::new(Shared {
            by_index: cameras.iter().enumerate().map(|(i, c)| (c.index, i)).collect(),
            counters: cameras
                .iter()
                .map(|_| CameraCounters { first_sequence: AtomicU64::new(u64::MAX), ..Default::default() })
                .collect(),
            boxes: cameras.iter().map(|_| CameraBox::new(depth, config.max_jpeg_bytes)).collect(),
            cameras,
            wakers: (0..nw).map(|_| OnceLock::new()).collect(),
            busy_ns: (0..nw).map(|_| AtomicU64::new(0)).collect(),
            gate: TickGate::new(config.stride, config.tick_period_ns),
            loads: (0..nw).map(|_| AtomicU64::new(0)).collect(),
            next_stride_ns: AtomicU64::new(0),
            stop: AtomicBool::new(false),
            max_jpeg: config.max_jpeg_bytes,
        });
        let mut handles = Vec::new();
        for wi in 0..nw {
            let (shared2, sink, clock) = (shared.clone(), sink.clone(), clock.clone());
            let h = std::thread::Builder::new()
                .name(format!("undist-{wi}"))
                .spawn(move || worker(wi, shared2, sink, clock))
                .map_err(|source| PoolError::Spawn { worker: wi, source });
            match h {
                Ok(h) => handles.push(h),
                Err(e) => {
                    shared.stop.store(true, Ordering::Relaxed);
                    return Err(e);
                }
            }
        }
        Ok(UndistortPool { shared, handles })
    }

    /// The tap to register with the daemon.
    pub fn tap(&self) -> UndistortTap {
        UndistortTap { shared: self.shared.clone() }
    }

    /// Counter snapshot.
    pub fn stats(&self) -> PoolStats {
        stats_of(&self.shared)
    }

    /// Stops the workers after they finish the frames in hand; frames still
    /// pending are dropped and counted (`dropped_queue`). Call it after
    /// capture has stopped.
    pub fn stop(mut self) -> PoolStats {
        self.shutdown();
        stats_of(&self.shared)
    }

    fn shutdown(&mut self) {
        let s = &*self.shared;
        s.stop.store(true, Ordering::Relaxed);
        for t in s.wakers.iter().filter_map(OnceLock::get) {
            t.unpark();
        }
        for h in self.handles.drain(..) {
            let _ = h.join();
        }
        for (b, c) in s.boxes.iter().zip(&s.counters) {
            let n = b.clear() as u64;
            if n > 0 {
                c.dropped_queue.fetch_add(n, Ordering::Relaxed);
            }
        }
    }

    /// Waits until every received frame has been processed or dropped, up to `timeout` (for tests and tools).
    pub fn drain(&self, timeout: Duration, clock: &dyn Clock) -> bool {
        let end = clock.now().add_ns(timeout.as_nanos() as u64);
        loop {
            if self.shared.boxes.iter().all(|b| b.load().is_idle()) {
                return true;
            }
            if clock.now().0 >= end.0 {
                return false;
            }
            clock.sleep_until(clock.now().add_ns(1_000_000));
        }
    }
}

impl Drop for UndistortPool {
    fn drop(&mut self) {
        self.shutdown();
    }
}

fn stats_of(s: &Shared) -> PoolStats {
    PoolStats {
        cameras: s
            .cameras
            .iter()
            .zip(&s.counters)
            .map(|(cam, c)| CameraStats {
                id: cam.id.clone(),
                received: c.received.load(Ordering::Relaxed),
                processed: c.processed.load(Ordering::Relaxed),
                dropped_queue: c.dropped_queue.load(Ordering::Relaxed),
                dropped_oversize: c.dropped_oversize.load(Ordering::Relaxed),
                decode_errors: c.decode_errors.load(Ordering::Relaxed),
                sink_errors: c.sink_errors.load(Ordering::Relaxed),
                fused_fallbacks: c.fused_fallbacks.load(Ordering::Relaxed),
                dropped_stride: c.dropped_stride.load(Ordering::Relaxed),
            })
            .collect(),
        worker_busy_ns: s.busy_ns.iter().map(|b| b.load(Ordering::Relaxed)).collect(),
        stride: s.gate.stride(),
    }
}

/// Nice value of the worker threads.
pub const WORKER_NICE: i32 = 10;

fn lower_priority(worker: usize) {
    // SAFETY: plain syscalls on the calling thread; no memory is shared.
    let r = unsafe {
        let tid = libc::syscall(libc::SYS_gettid) as libc::id_t;
        libc::setpriority(libc::PRIO_PROCESS, tid, WORKER_NICE)
    };
    if r != 0 {
        tracing::debug!(worker, "undistortion worker keeps its priority: {}", std::io::Error::last_os_error());
    }
}

/// What a worker keeps per camera of its own.
struct WorkerCamera {
    /// Index into the pool's cameras.
    cam: usize,
    und: Undistorter,
    /// Sequence of the camera's last published image.
    prev_seq: Option<u64>,
}

fn worker(wi: usize, s: Arc<Shared>, sink: SinkFactory, clock: Arc<dyn Clock>) {
    lower_priority(wi);
    let _ = s.wakers[wi].set(std::thread::current());
    let mine: Vec<usize> = (0..s.cameras.len()).filter(|&c| s.worker_of(c) == wi).collect();
    let mut sink = match sink(wi, &s.cameras, &mine) {
        Ok(k) => k,
        Err(e) => {
            tracing::error!(worker = wi, "undistortion worker has no output, its cameras are not undistorted: {e}");
            return;
        }
    };
    let mut cams: Vec<WorkerCamera> = mine
        .iter()
        .map(|&c| {
            let cam = &s.cameras[c];
            let und = Undistorter::with_chroma(&cam.intrinsics, &cam.distortion, cam.new_k, cam.chroma);
            WorkerCamera { cam: c, und, prev_seq: None }
        })
        .collect();
    let mut rr = RoundRobin::new(cams.len());
    let mut service_ns = 0.0f64;
    let mut warned_at: u64 = 0;
    while !s.stop.load(Ordering::Relaxed) {
        let Some(k) = rr.pick(|k| s.boxes[cams[k].cam].load().pending() > 0) else {
            // A tap posting after the look above unparks us, so this returns at once.
            std::thread::park_timeout(IDLE_WAIT);
            continue;
        };
        let wc = &mut cams[k];
        let b = &s.boxes[wc.cam];
        let Some(slot) = b.take() else { continue };
        let t0 = clock.now();
        if let Some(m) = b.slots.get(slot) {
            // Uncontended: the tap never locks a slot the worker holds.
            let g = m.lock().unwrap_or_else(PoisonError::into_inner);
            undistort_one(&s, wc, &g, sink.as_mut(), clock.as_ref(), &mut warned_at);
        }
        b.release();
        let now = clock.now();
        let took = now.since(t0);
        s.busy_ns[wi].fetch_add(took, Ordering::Relaxed);
        service_ns =
            if service_ns == 0.0 { took as f64 } else { service_ns + (took as f64 - service_ns) / SERVICE_EWMA };
        report_load(&s, wi, mine.len(), service_ns, now.0);
    }
}

/// Weight of a new image's time in a worker's mean time per image.
const SERVICE_EWMA: f64 = 16.0;
/// How often the automatic stride is set.
const STRIDE_INTERVAL_NS: u64 = 500_000_000;

/// Stores worker `wi`'s utilisation at stride 1 (`cameras` of its own at the
/// tick rate, `service_ns` an image) and, at most every
/// [`STRIDE_INTERVAL_NS`], sets the stride from the busiest worker's.
fn report_load(s: &Shared, wi: usize, cameras: usize, service_ns: f64, now_ns: u64) {
    let period = s.gate.period();
    if period == 0 {
        return;
    }
    let load = cameras as f64 * service_ns / period as f64;
    s.loads[wi].store(load.to_bits(), Ordering::Relaxed);
    let due = s.next_stride_ns.load(Ordering::Relaxed);
    if now_ns < due
        || s.next_stride_ns
            .compare_exchange(due, now_ns + STRIDE_INTERVAL_NS, Ordering::AcqRel, Ordering::Relaxed)
            .is_err()
    {
        return;
    }
    let busiest = s.loads.iter().map(|l| f64::from_bits(l.load(Ordering::Relaxed))).fold(0.0, f64::max);
    let before = s.gate.stride();
    let after = s.gate.update(busiest);
    if after != before {
        tracing::info!(
            stride = after,
            utilisation_at_stride_1 = busiest,
            "undistorting every {after} rig tick(s), all cameras alike"
        );
    }
}

/// Decodes, remaps and publishes one frame, and counts what became of it.
fn undistort_one(
    s: &Shared,
    wc: &mut WorkerCamera,
    slot: &Slot,
    sink: &mut dyn ImageSink,
    clock: &dyn Clock,
    warned_at: &mut u64,
) {
    let cam = wc.cam;
    let hdr = slot.header;
    let c = &s.counters[cam];
    let id = &s.cameras[cam].id;
    // By sequence: every frame between the previous image and this one was
    // dropped (and counted by its cause), whenever that happened.
    let from = match wc.prev_seq {
        Some(p) => p.saturating_add(1),
        None => c.first_sequence.load(Ordering::Acquire).min(hdr.sequence),
    };
    let dropped_before = u32::try_from(hdr.sequence.saturating_sub(from)).unwrap_or(u32::MAX);
    let span = tracing::trace_span!("undistort", camera = %id, sequence = hdr.sequence);
    let _e = span.enter();
    let u = &mut wc.und;
    let (w, h) = u.size();
    let jpeg = slot.data.get(..slot.len).unwrap_or_default();
    let mut decode_failed = None;
    // The exact output size comes from the JPEG header (subsampling).
    let len = match u.layout_for(jpeg) {
        Ok(l) => l.len,
        Err(e) => {
            decode_failed = Some(e);
            0
        }
    };
    let fallbacks_before = u.fused_fallbacks();
    let r = if decode_failed.is_some() {
        Ok(())
    } else {
        sink.send(cam, len, &mut |buf, ih| match u.process(jpeg, buf) {
            Ok(layout) => {
                let nk = u.new_camera_matrix();
                *ih = ImageHeader::new(id, hdr.camera_index);
                ih.sequence = hdr.sequence;
                ih.capture_mono_ns = hdr.capture_mono_ns;
                ih.capture_realtime_ns = hdr.capture_realtime_ns;
                ih.done_mono_ns = clock.now().0;
                ih.set_layout(w as u32, h as u32, &layout);
                ih.flags = hdr.flags;
                ih.dropped_before = dropped_before;
                ih.fx = nk[(0, 0)];
                ih.fy = nk[(1, 1)];
                ih.cx = nk[(0, 2)];
                ih.cy = nk[(1, 2)];
                true
            }
            Err(e) => {
                decode_failed = Some(e);
                false
            }
        })
    };
    let fell_back = u.fused_fallbacks().saturating_sub(fallbacks_before);
    if fell_back > 0 {
        let n = c.fused_fallbacks.fetch_add(fell_back, Ordering::Relaxed) + fell_back;
        if n.is_power_of_two() {
            tracing::warn!(camera = %id, sequence = hdr.sequence, count = n, "fused undistortion failed on a frame, it went the unfused way");
        }
    }
    match (r, decode_failed) {
        (_, Some(e)) => {
            let n = c.decode_errors.fetch_add(1, Ordering::Relaxed) + 1;
            if n >= *warned_at * 2 {
                *warned_at = n;
                tracing::warn!(camera = %id, sequence = hdr.sequence, count = n, "frame not undistorted: {e}");
            }
        }
        (Err(e), None) => {
            let n = c.sink_errors.fetch_add(1, Ordering::Relaxed) + 1;
            if n >= *warned_at * 2 {
                *warned_at = n;
                tracing::warn!(camera = %id, count = n, "undistorted image not published: {e}");
            }
        }
        (Ok(()), None) => {
            c.processed.fetch_add(1, Ordering::Relaxed);
            wc.prev_seq = Some(hdr.sequence);
        }
    }
}

/// Images collected by a [`VecSink`].
pub type CollectedImages = Arc<Mutex<Vec<(ImageHeader, Vec<u8>)>>>;

/// An in-process sink that keeps the published images (for tests and tools).
#[derive(Debug)]
pub struct VecSink {
    out: CollectedImages,
    buf: Vec<u8>,
}

impl VecSink {
    /// A factory for the pool, and the shared list the images land in.
    pub fn factory() -> (SinkFactory, CollectedImages) {
        let out = Arc::new(Mutex::new(Vec::new()));
        let o2 = out.clone();
        let f: SinkFactory =
            Arc::new(move |_, _, _| Ok(Box::new(VecSink { out: o2.clone(), buf: Vec::new() }) as Box<dyn ImageSink>));
        (f, out)
    }
}

impl ImageSink for VecSink {
    fn send(
        &mut self,
        _camera: usize,
        len: usize,
        fill: &mut dyn FnMut(&mut [u8], &mut ImageHeader) -> bool,
    ) -> Result<(), PoolError> {
        self.buf.resize(len, 0);
        let mut h = ImageHeader::new("", 0);
        if fill(&mut self.buf, &mut h) {
            let n = h.payload_len as usize;
            if let Ok(mut o) = self.out.lock() {
                o.push((h, self.buf[..n.min(len)].to_vec()));
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    /// One worker serving `n` cameras' mailboxes round-robin, with the frame
    /// (by sequence) each live slot holds, as the pool runs them.
    #[derive(Debug)]
    struct Model {
        boxes: Vec<Mailbox>,
        /// The frame in each slot that is pending or in the worker's hands.
        live: Vec<Vec<Option<u64>>>,
        arrived: Vec<u64>,
        processed: Vec<Vec<u64>>,
        dropped: Vec<Vec<u64>>,
        rr: RoundRobin,
        /// (camera, slot, frame) the worker holds.
        hand: Option<(usize, usize, u64)>,
        /// Picks of other cameras since each camera's pending frame waits.
        waited: Vec<usize>,
    }

    impl Model {
        fn new(n: usize, depth: usize) -> Model {
            let m = Mailbox::new(depth);
            Model {
                boxes: vec![m; n],
                live: vec![vec![None; m.slots()]; n],
                arrived: vec![0; n],
                processed: vec![Vec::new(); n],
                dropped: vec![Vec::new(); n],
                rr: RoundRobin::new(n),
                hand: None,
                waited: vec![0; n],
            }
        }

        fn check(&self, cam: usize) {
            let m = self.boxes[cam];
            assert!(m.is_consistent(), "{m:?}");
            assert_eq!(Mailbox::unpack(m.pack()), m);
            // Exactly the pending slots and the reader slot hold live frames.
            for (slot, f) in self.live[cam].iter().enumerate() {
                let held = m.reader() == Some(slot) || m.pending_slots().any(|p| p == slot);
                assert_eq!(f.is_some(), held, "slot {slot} of {m:?}");
            }
        }

        fn arrive(&mut self, cam: usize) {
            let m = self.boxes[cam];
            let w = m.writer();
            assert_eq!(self.live[cam][w], None, "the tap writes over a live frame: {m:?}");
            let seq = self.arrived[cam];
            self.arrived[cam] += 1;
            self.live[cam][w] = Some(seq);
            let (m, replaced) = m.post();
            if let Some(r) = replaced {
                let f = self.live[cam][r].take().expect("the replaced slot held a frame");
                self.dropped[cam].push(f);
                assert_eq!(m.writer(), r);
            }
            self.boxes[cam] = m;
            self.check(cam);
        }

        fn serve(&mut self) -> Option<usize> {
            if self.hand.is_some() {
                return None;
            }
            let n = self.boxes.len();
            let boxes = &self.boxes;
            let k = self.rr.pick(|c| boxes[c].pending() > 0)?;
            for c in (0..n).filter(|&c| c != k && self.boxes[c].pending() > 0) {
                self.waited[c] += 1;
                assert!(self.waited[c] < n, "camera {c} waited {} picks of {n} cameras", self.waited[c]);
            }
            self.waited[k] = 0;
            let (m, slot) = self.boxes[k].take().expect("a pending frame");
            let f = self.live[k][slot].expect("a pending slot holds its frame");
            if m.depth() == 1 {
                assert_eq!(f + 1, self.arrived[k], "depth 1 serves the newest frame");
            }
            self.boxes[k] = m;
            self.hand = Some((k, slot, f));
            self.check(k);
            Some(k)
        }

        fn finish(&mut self) {
            if let Some((k, slot, f)) = self.hand.take() {
                self.live[k][slot] = None;
                self.processed[k].push(f);
                self.boxes[k] = self.boxes[k].release();
                self.check(k);
            }
        }

        /// Stops the pool: the frame in hand is finished, pending ones dropped.
        fn stop(&mut self) {
            self.finish();
            for cam in 0..self.boxes.len() {
                let m = self.boxes[cam];
                for s in m.pending_slots() {
                    let f = self.live[cam][s].take().expect("a pending slot holds its frame");
                    self.dropped[cam].push(f);
                }
                let (m2, n) = m.clear();
                assert_eq!(n, m.pending());
                self.boxes[cam] = m2;
                self.check(cam);
                assert!(m2.is_idle());
            }
        }

        /// Every frame processed (in capture order) or dropped, once.
        fn check_accounting(&self) {
            for cam in 0..self.boxes.len() {
                let p = &self.processed[cam];
                assert!(p.windows(2).all(|w| w[0] < w[1]), "camera {cam} out of order: {p:?}");
                let mut all: Vec<u64> = p.iter().chain(&self.dropped[cam]).copied().collect();
                all.sort_unstable();
                assert_eq!(all, (0..self.arrived[cam]).collect::<Vec<_>>(), "camera {cam}");
            }
        }
    }

    #[derive(Debug, Clone)]
    enum Op {
        Arrive(usize),
        Serve,
        Finish,
    }

    fn op() -> impl Strategy<Value = Op> {
        prop_oneof![3 => (0usize..16).prop_map(Op::Arrive), 1 => Just(Op::Serve), 1 => Just(Op::Finish)]
    }

    proptest! {
        /// Under any interleaving of arrivals, takes and releases: the tap
        /// never writes over a live frame, every frame is processed or
        /// dropped exactly once, each camera's images are in capture order,
        /// a camera with a pending frame waits fewer picks than there are
        /// cameras, and at depth 1 the worker always gets the newest frame.
        #[test]
        fn undistort_mailbox_counts_every_frame_once_in_order(
            n in 1usize..6,
            depth in 1usize..=4,
            ops in proptest::collection::vec(op(), 0..400),
        ) {
            let mut m = Model::new(n, depth);
            for o in ops {
                match o {
                    Op::Arrive(c) => m.arrive(c % n),
                    Op::Serve => {
                        m.serve();
                    }
                    Op::Finish => m.finish(),
                }
            }
            m.stop();
            m.check_accounting();
        }

        /// With every camera always pending (extra frames arriving at random),
        /// each camera of a worker is served within one image of the others.
        #[test]
        fn undistort_round_robin_is_fair_when_all_cameras_are_pending(
            n in 1usize..8,
            depth in 1usize..=3,
            extra in proptest::collection::vec(proptest::collection::vec(0usize..8, 0..4), 1..1500),
        ) {
            let mut m = Model::new(n, depth);
            for more in extra {
                for c in 0..n {
                    if m.boxes[c].pending() == 0 {
                        m.arrive(c);
                    }
                }
                for c in more {
                    m.arrive(c % n);
                }
                prop_assert!(m.serve().is_some());
                m.finish();
            }
            let served: Vec<usize> = m.processed.iter().map(Vec::len).collect();
            let (lo, hi) = (served.iter().min().copied().unwrap_or(0), served.iter().max().copied().unwrap_or(0));
            prop_assert!(hi - lo <= 1, "served {served:?}");
            m.stop();
            m.check_accounting();
        }
    }

    #[test]
    fn undistort_mailbox_latest_frame_replaces_the_pending_one() {
        let m = Mailbox::new(1);
        assert_eq!((m.slots(), m.writer(), m.reader(), m.pending()), (3, 0, None, 0));
        assert_eq!(Mailbox::unpack(m.pack()), m);
        let (m, r) = m.post();
        assert_eq!((r, m.writer(), m.pending_slots().collect::<Vec<_>>()), (None, 1, vec![0]));
        let (m, slot) = m.take().expect("pending");
        assert_eq!((slot, m.reader(), m.pending()), (0, Some(0), 0));
        // While the worker decodes slot 0, frames alternate over slots 1 and 2.
        let (m, r) = m.post();
        assert_eq!((r, m.writer()), (None, 2));
        let (m, r) = m.post();
        assert_eq!((r, m.writer(), m.pending_slots().collect::<Vec<_>>()), (Some(1), 1, vec![2]));
        let (m, r) = m.post();
        assert_eq!((r, m.writer(), m.pending_slots().collect::<Vec<_>>()), (Some(2), 2, vec![1]));
        assert!(m.take().is_none(), "the worker still holds slot 0");
        let (m, slot) = m.release().take().expect("pending");
        assert_eq!(slot, 1);
        let (m, held) = m.clear();
        assert_eq!(held, 1, "the slot in hand");
        assert!(m.is_idle() && m.is_consistent());
    }

    #[test]
    fn undistort_mailbox_depth_is_clamped() {
        assert_eq!(Mailbox::new(0).depth(), 1);
        assert_eq!(Mailbox::new(100).depth(), MAX_QUEUE_DEPTH);
        let mut m = Mailbox::new(MAX_QUEUE_DEPTH);
        for i in 0..MAX_QUEUE_DEPTH {
            let (next, r) = m.post();
            assert_eq!(r, None, "frame {i}");
            m = next;
        }
        let (m, r) = m.post();
        assert_eq!(r, Some(0), "the oldest of a full mailbox is replaced");
        assert!(m.is_consistent());
        assert_eq!(Mailbox::unpack(m.pack()), m);
    }

    #[test]
    fn undistort_round_robin_skips_cameras_without_frames() {
        let mut rr = RoundRobin::new(4);
        assert_eq!(rr.pick(|_| false), None);
        assert_eq!(rr.pick(|c| c == 2), Some(2));
        assert_eq!(rr.pick(|c| c == 2 || c == 1), Some(1), "wraps around");
        assert_eq!(rr.pick(|_| true), Some(2));
        assert_eq!(RoundRobin::new(0).pick(|_| true), None);
    }

    /// A tap thread and a worker thread on one real mailbox: every frame the
    /// worker gets is whole (bytes and header of one frame), in order, and
    /// every frame is taken or counted as replaced; no post is refused.
    #[test]
    fn undistort_mailbox_threads_hand_over_whole_frames() {
        for depth in [1, 2] {
            let b = Arc::new(CameraBox::new(depth, 64));
            let done = Arc::new(AtomicBool::new(false));
            let (b2, done2) = (b.clone(), done.clone());
            let worker = std::thread::spawn(move || {
                let mut got: Vec<u64> = Vec::new();
                loop {
                    if let Some(slot) = b2.take() {
                        let g = b2.slots[slot].lock().expect("slot lock");
                        let seq = g.header.sequence;
                        assert_eq!(g.len, 1 + (seq % 63) as usize, "frame {seq}");
                        assert!(g.data[..g.len].iter().all(|&x| x == seq as u8), "frame {seq} torn");
                        assert!(got.last().is_none_or(|&l| l < seq), "frame {seq} out of order");
                        got.push(seq);
                        drop(g);
                        b2.release();
                    } else if done2.load(Ordering::Acquire) && b2.load().pending() == 0 {
                        return got;
                    } else {
                        std::thread::yield_now();
                    }
                }
            });
            let n = 20_000u64;
            let mut payload = [0u8; 64];
            let (mut replaced, mut refused) = (0u64, 0u64);
            let mut hd = FrameHeader::new("cam0", 0);
            for seq in 0..n {
                let len = 1 + (seq % 63) as usize;
                payload[..len].fill(seq as u8);
                hd.sequence = seq;
                match b.post(&hd, &payload[..len]) {
                    Posted::Pending => {}
                    Posted::Replaced => replaced += 1,
                    Posted::Refused => refused += 1,
                }
            }
            done.store(true, Ordering::Release);
            let got = worker.join().expect("worker thread");
            assert_eq!(refused, 0);
            assert_eq!(got.len() as u64 + replaced, n, "depth {depth}");
            assert!(b.load().is_idle());
        }
    }

    #[test]
    fn undistort_mailbox_refuses_rather_than_waits() {
        let b = CameraBox::new(1, 8);
        let hd = FrameHeader::new("cam0", 0);
        assert_eq!(b.post(&hd, &[0u8; 9]), Posted::Refused, "larger than the slots");
        b.tapping.store(true, Ordering::Relaxed);
        assert_eq!(b.post(&hd, &[1]), Posted::Refused, "another tap call in progress");
        b.tapping.store(false, Ordering::Relaxed);
        let g = b.slots[b.load().writer()].lock().expect("slot lock");
        assert_eq!(b.post(&hd, &[1]), Posted::Refused, "writer slot locked");
        drop(g);
        assert!(b.load().is_idle(), "nothing was posted");
        assert_eq!(b.post(&hd, &[1]), Posted::Pending);
        assert_eq!(b.post(&hd, &[2]), Posted::Replaced);
        assert_eq!(b.clear(), 1);
    }

    /// A sink that reports each image and then waits for the test's go, so
    /// that the test posts frames only while the worker is busy.
    struct GateSink {
        done: crossbeam_channel::Sender<(usize, ImageHeader)>,
        go: crossbeam_channel::Receiver<()>,
        buf: Vec<u8>,
    }

    impl ImageSink for GateSink {
        fn send(
            &mut self,
            camera: usize,
            len: usize,
            fill: &mut dyn FnMut(&mut [u8], &mut ImageHeader) -> bool,
        ) -> Result<(), PoolError> {
            self.buf.resize(len, 0);
            let mut h = ImageHeader::new("", 0);
            if fill(&mut self.buf, &mut h) {
                let _ = self.done.send((camera, h));
                // A guard against a hung test, not a timing check.
                let _ = self.go.recv_timeout(Duration::from_secs(60));
            }
            Ok(())
        }
    }

    fn small_jpeg(w: usize, h: usize) -> Vec<u8> {
        super::super::tests::jpeg(w, h, turbojpeg::Subsamp::Sub2x1, false)
    }

    /// One worker, three cameras that all deliver a frame while the worker
    /// is busy: the worker serves them in turn, each time the camera's newest
    /// frame, and the skipped frames are counted (also in `dropped_before`).
    #[test]
    fn undistort_pool_serves_a_workers_cameras_in_turn_with_their_newest_frame() {
        let k = Intrinsics::from_hfov(64, 32, 70.0);
        let d = Distortion::default();
        let ids = ["cam0", "cam1", "cam2"];
        let cams: Vec<PoolCamera> =
            ids.iter().enumerate().map(|(i, id)| PoolCamera::new(id, i as u16, &k, &d, k.matrix())).collect();
        let (done_tx, done_rx) = crossbeam_channel::unbounded();
        let (go_tx, go_rx) = crossbeam_channel::unbounded::<()>();
        let sink: SinkFactory = Arc::new(move |_, _, _| {
            Ok(Box::new(GateSink { done: done_tx.clone(), go: go_rx.clone(), buf: Vec::new() }) as Box<dyn ImageSink>)
        });
        let clock: Arc<dyn Clock> = Arc::new(gaitrig_core::clock::SystemClock);
        let config = PoolConfig { workers: 1, queue_depth: 1, max_jpeg_bytes: 64 * 1024, ..Default::default() };
        let pool = UndistortPool::start(cams, config, sink, clock.clone()).expect("pool");
        let tap = pool.tap();
        let jpeg = small_jpeg(64, 32);
        let rounds = 12u64;
        let mut images: Vec<(usize, ImageHeader)> = Vec::new();
        for r in 0..rounds {
            for (i, id) in ids.iter().enumerate() {
                let mut hd = FrameHeader::new(id, i as u16);
                hd.sequence = r;
                hd.payload_len = jpeg.len() as u32;
                tap.frame(&hd, &jpeg);
            }
            if r > 0 {
                go_tx.send(()).expect("go");
            }
            let (cam, h) = done_rx.recv_timeout(Duration::from_secs(60)).expect("an image");
            assert_eq!((cam, h.sequence), ((r % 3) as usize, r), "round {r}");
            images.push((cam, h));
        }
        drop(go_tx);
        assert!(pool.drain(Duration::from_secs(60), clock.as_ref()));
        let st = pool.stop();
        images.extend(done_rx.try_iter());
        let served: Vec<u64> = st.cameras.iter().map(|c| c.processed).collect();
        assert_eq!(served, vec![5, 5, 4], "{st:?}");
        for (cam, c) in st.cameras.iter().enumerate() {
            assert_eq!((c.received, c.processed + c.dropped_queue), (rounds, rounds), "{c:?}");
            let mine: Vec<&ImageHeader> = images.iter().filter(|(i, _)| *i == cam).map(|(_, h)| h).collect();
            assert_eq!(mine.len() as u64, c.processed);
            let mut expected_seq = 0u64;
            for h in mine {
                assert!(h.sequence >= expected_seq, "{cam}: in order");
                assert_eq!(u64::from(h.dropped_before), h.sequence - expected_seq, "{cam} at {}", h.sequence);
                expected_seq = h.sequence + 1;
            }
        }
    }

    /// With a stride of 2, every camera's frames of the even rig ticks are
    /// undistorted and those of the odd ticks counted in `dropped_stride`:
    /// the same ticks for every camera, though the cameras are off the
    /// common phase by up to a fifth of a period and deliver in any order.
    #[test]
    fn undistort_pool_stride_undistorts_the_same_ticks_for_every_camera() {
        let k = Intrinsics::from_hfov(64, 32, 70.0);
        let d = Distortion::default();
        let ids = ["cam0", "cam1", "cam2"];
        let cams: Vec<PoolCamera> =
            ids.iter().enumerate().map(|(i, id)| PoolCamera::new(id, i as u16, &k, &d, k.matrix())).collect();
        let (sink, images) = VecSink::factory();
        let clock: Arc<dyn Clock> = Arc::new(gaitrig_core::clock::SystemClock);
        let period = 16_666_667u64;
        let config = PoolConfig { stride: Stride::Every(2), tick_period_ns: period, ..Default::default() };
        let pool = UndistortPool::start(cams, config, sink, clock.clone()).expect("pool");
        let tap = pool.tap();
        let jpeg = small_jpeg(64, 32);
        let offsets = [0i64, 3_000_000, -3_000_000];
        let ticks = 20u64;
        for t in 0..ticks {
            for j in 0..ids.len() {
                let i = (j + t as usize) % ids.len();
                let mut hd = FrameHeader::new(ids[i], i as u16);
                hd.sequence = t;
                hd.capture_mono_ns = (5_000_000_000 + t as i64 * period as i64 + offsets[i]) as u64;
                hd.payload_len = jpeg.len() as u32;
                tap.frame(&hd, &jpeg);
            }
            // One tick at a time, so that no frame is replaced in a mailbox.
            assert!(pool.drain(Duration::from_secs(60), clock.as_ref()));
        }
        let st = pool.stop();
        assert_eq!(st.stride, 2);
        for c in &st.cameras {
            assert_eq!(
                (c.received, c.processed, c.dropped_stride, c.dropped_queue),
                (ticks, ticks / 2, ticks / 2, 0),
                "{c:?}"
            );
        }
        let got = images.lock().expect("images");
        for (i, id) in ids.iter().enumerate() {
            let mut seqs: Vec<u64> =
                got.iter().filter(|(h, _)| h.camera_index == i as u16).map(|(h, _)| h.sequence).collect();
            seqs.sort_unstable();
            assert_eq!(seqs, (0..ticks).step_by(2).collect::<Vec<_>>(), "{id}");
        }
    }
}
