//! The undistortion worker pool behind a [`FrameTap`].
//!
//! Cameras are assigned to workers round-robin (camera `i` to worker
//! `i % workers`), so each camera's images come out in capture order and each
//! output service has exactly one publisher. Each worker has `queue_depth`
//! preallocated frame slots of `max_jpeg_bytes`. The tap (on the capture
//! thread) takes a free slot, copies the JPEG in and queues it; it never
//! blocks or allocates. When a worker has no free slot, the tap **drops the
//! oldest queued frame** of that worker (stale images are useless to live
//! consumers) and reuses its slot; drops are counted per camera
//! ([`CameraStats::dropped_queue`]); the next image's `dropped_before` says
//! how many frames of its camera (by sequence) since the previous image have
//! no image, whatever the cause. Oversized and undecodable frames are counted
//! too ([`CameraStats::dropped_oversize`], [`CameraStats::decode_errors`]: a
//! corrupt JPEG is decoded once and counted there, not retried).
//! Each frame is decoded and remapped band by band ([`super::fused`]); a
//! frame that path fails on for another reason goes the unfused way and is
//! counted ([`CameraStats::fused_fallbacks`]). Each camera's images have the
//! chroma subsampling of its [`PoolCamera::chroma`]. The
//! raw MJPEG stream and the recorder are unaffected by any of this.
//!
//! Workers are threads named `undist-<n>`, at nice [`WORKER_NICE`] (so that
//! when the machine is short of CPU, capture, publishing and the subscribers
//! of the raw streams go first and undistortion is what drops); each owns its
//! decoders, maps and output [`ImageSink`] (created on the worker thread, so
//! sinks need not be `Send`).
//!
//! ```
//! use gaitrig::calib::undistort::pool::{VecSink, UndistortPool, PoolCamera, PoolConfig};
//! use gaitrig::calib::model::{Distortion, Intrinsics};
//! use gaitrig::clock::SystemClock;
//! use std::sync::Arc;
//! let k = Intrinsics::from_hfov(64, 32, 70.0);
//! let cams = vec![PoolCamera::new("cam0", 0, &k, &Distortion::default(), k.matrix())];
//! let (sink, _images) = VecSink::factory();
//! let pool = UndistortPool::start(cams, PoolConfig::default(), sink, Arc::new(SystemClock)).unwrap();
//! assert_eq!(pool.stats().cameras[0].processed, 0);
//! pool.stop();
//! ```

use std::collections::HashMap;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::Duration;

use crossbeam_channel::{Receiver, Sender, bounded};
use nalgebra::Matrix3;

use super::image::ImageHeader;
use super::{OutputChroma, Undistorter};
use crate::calib::model::{Distortion, Intrinsics};
use crate::clock::Clock;
use crate::daemon::tap::FrameTap;
use crate::publish::header::FrameHeader;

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
    #[error("undistortion output for camera {camera}: {message}")]
    Sink {
        /// Camera id.
        camera: String,
        /// What failed.
        message: String,
    },
}

/// Pool settings.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PoolConfig {
    /// Worker threads.
    pub workers: usize,
    /// Frame slots per worker (the bounded queue).
    pub queue_depth: usize,
    /// Largest JPEG accepted, bytes.
    pub max_jpeg_bytes: usize,
}

impl Default for PoolConfig {
    fn default() -> Self {
        PoolConfig { workers: 2, queue_depth: 3, max_jpeg_bytes: 1 << 20 }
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
    /// Sequence of the first frame the tap saw (`u64::MAX` before it).
    first_sequence: AtomicU64,
}

/// A snapshot of one camera's counters.
#[derive(Debug, Clone, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
pub struct CameraStats {
    /// Camera id.
    pub id: String,
    /// Frames the tap saw.
    pub received: u64,
    /// Images published.
    pub processed: u64,
    /// Frames dropped because the worker was behind (oldest first).
    pub dropped_queue: u64,
    /// Frames larger than the slots.
    pub dropped_oversize: u64,
    /// Frames that did not decode (corrupt JPEGs, decoded once: not
    /// retried on the unfused path) or had the wrong size.
    pub decode_errors: u64,
    /// Images the output could not take.
    pub sink_errors: u64,
    /// Frames the fused decode-and-remap path failed on for a reason other
    /// than corrupt data or size, sent the unfused way (TurboJPEG, then
    /// remap); if that failed too they are also in `decode_errors`.
    #[serde(default)]
    pub fused_fallbacks: u64,
}

/// A snapshot of the pool's counters.
#[derive(Debug, Clone, PartialEq, Default, serde::Serialize, serde::Deserialize)]
pub struct PoolStats {
    /// Per camera.
    pub cameras: Vec<CameraStats>,
    /// Busy time of each worker, ns (throughput = processed / busy).
    pub worker_busy_ns: Vec<u64>,
}

impl PoolStats {
    /// Total images published.
    pub fn processed(&self) -> u64 {
        self.cameras.iter().map(|c| c.processed).sum()
    }
    /// Total frames dropped for any reason.
    pub fn dropped(&self) -> u64 {
        self.cameras.iter().map(|c| c.dropped_queue + c.dropped_oversize + c.decode_errors + c.sink_errors).sum()
    }
}

#[derive(Debug)]
struct Slot {
    header: FrameHeader,
    len: usize,
    data: Box<[u8]>,
}

#[derive(Debug)]
struct WorkerQueues {
    slots: Vec<Mutex<Slot>>,
    free_tx: Sender<usize>,
    free_rx: Receiver<usize>,
    work_tx: Sender<usize>,
    work_rx: Receiver<usize>,
}

#[derive(Debug)]
struct Shared {
    cameras: Vec<PoolCamera>,
    by_index: HashMap<u16, usize>,
    counters: Vec<CameraCounters>,
    workers: Vec<WorkerQueues>,
    busy_ns: Vec<AtomicU64>,
    stop: AtomicBool,
    max_jpeg: usize,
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
        let w = &s.workers[cam % s.workers.len()];
        let slot = match w.free_rx.try_recv() {
            Ok(i) => i,
            Err(_) => match w.work_rx.try_recv() {
                // Drop the oldest queued frame and reuse its slot.
                Ok(i) => {
                    let victim =
                        w.slots[i].try_lock().ok().and_then(|g| s.by_index.get(&g.header.camera_index).copied());
                    let v = victim.unwrap_or(cam);
                    s.counters[v].dropped_queue.fetch_add(1, Ordering::Relaxed);
                    i
                }
                Err(_) => {
                    // Every slot is being decoded right now.
                    c.dropped_queue.fetch_add(1, Ordering::Relaxed);
                    return;
                }
            },
        };
        match w.slots[slot].try_lock() {
            Ok(mut g) => {
                g.header = *header;
                g.len = payload.len();
                g.data[..payload.len()].copy_from_slice(payload);
            }
            Err(_) => {
                // Cannot happen by the slot protocol; keep the slot and count.
                let _ = w.free_tx.try_send(slot);
                c.dropped_queue.fetch_add(1, Ordering::Relaxed);
                return;
            }
        }
        if w.work_tx.try_send(slot).is_err() {
            let _ = w.free_tx.try_send(slot);
            c.dropped_queue.fetch_add(1, Ordering::Relaxed);
        }
    }

    fn capture_stopped(&self) {}
}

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
        let depth = config.queue_depth.max(1);
        let workers = (0..nw)
            .map(|_| {
                let (free_tx, free_rx) = bounded(depth);
                let (work_tx, work_rx) = bounded(depth);
                for i in 0..depth {
                    let _ = free_tx.try_send(i);
                }
                WorkerQueues {
                    slots: (0..depth)
                        .map(|_| {
                            Mutex::new(Slot {
                                header: FrameHeader::new("", 0),
                                len: 0,
                                data: vec![0u8; config.max_jpeg_bytes].into_boxed_slice(),
                            })
                        })
                        .collect(),
                    free_tx,
                    free_rx,
                    work_tx,
                    work_rx,
                }
            })
            .collect();
        let shared = Arc::new(Shared {
            by_index: cameras.iter().enumerate().map(|(i, c)| (c.index, i)).collect(),
            counters: cameras
                .iter()
                .map(|_| CameraCounters { first_sequence: AtomicU64::new(u64::MAX), ..Default::default() })
                .collect(),
            cameras,
            workers,
            busy_ns: (0..nw).map(|_| AtomicU64::new(0)).collect(),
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

    /// Stops the workers after they finish the frames in hand (queued frames are dropped).
    pub fn stop(mut self) -> PoolStats {
        self.shutdown();
        stats_of(&self.shared)
    }

    fn shutdown(&mut self) {
        self.shared.stop.store(true, Ordering::Relaxed);
        for h in self.handles.drain(..) {
            let _ = h.join();
        }
    }

    /// Waits until every received frame has been processed or dropped, up to `timeout` (for tests and tools).
    pub fn drain(&self, timeout: Duration, clock: &dyn Clock) -> bool {
        let end = clock.now().add_ns(timeout.as_nanos() as u64);
        loop {
            let idle = self.shared.workers.iter().all(|w| w.free_rx.len() == w.slots.len());
            if idle {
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
            })
            .collect(),
        worker_busy_ns: s.busy_ns.iter().map(|b| b.load(Ordering::Relaxed)).collect(),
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

fn worker(wi: usize, s: Arc<Shared>, sink: SinkFactory, clock: Arc<dyn Clock>) {
    lower_priority(wi);
    let nw = s.workers.len();
    let mine: Vec<usize> = (0..s.cameras.len()).filter(|c| c % nw == wi).collect();
    let mut sink = match sink(wi, &s.cameras, &mine) {
        Ok(k) => k,
        Err(e) => {
            tracing::error!(worker = wi, "undistortion worker has no output, its cameras are not undistorted: {e}");
            return;
        }
    };
    let mut und: HashMap<usize, Undistorter> = mine
        .iter()
        .map(|&c| {
            let cam = &s.cameras[c];
            (c, Undistorter::with_chroma(&cam.intrinsics, &cam.distortion, cam.new_k, cam.chroma))
        })
        .collect();
    let q = &s.workers[wi];
    let mut warned_at: u64 = 0;
    // Sequence of each camera's last published image (each camera has one worker).
    let mut prev_seq: Vec<Option<u64>> = vec![None; s.cameras.len()];
    while !s.stop.load(Ordering::Relaxed) {
        let Ok(slot) = q.work_rx.recv_timeout(Duration::from_millis(50)) else {
            continue;
        };
        let t0 = clock.now();
        if let Ok(g) = q.slots[slot].lock() {
            let hdr = g.header;
            if let Some(&cam) = s.by_index.get(&hdr.camera_index)
                && let Some(u) = und.get_mut(&cam)
            {
                // By sequence: every frame between the previous image and this one
                // was dropped (and counted by its cause), whenever that happened.
                let from = match prev_seq[cam] {
                    Some(p) => p.saturating_add(1),
                    None => s.counters[cam].first_sequence.load(Ordering::Acquire).min(hdr.sequence),
                };
                let dropped_before = u32::try_from(hdr.sequence.saturating_sub(from)).unwrap_or(u32::MAX);
                let span = tracing::trace_span!("undistort", camera = %s.cameras[cam].id, sequence = hdr.sequence);
                let _e = span.enter();
                let c = &s.counters[cam];
                let (w, h) = u.size();
                let jpeg = &g.data[..g.len];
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
                            *ih = ImageHeader::new(&s.cameras[cam].id, hdr.camera_index);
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
                        tracing::warn!(camera = %s.cameras[cam].id, sequence = hdr.sequence, count = n, "fused undistortion failed on a frame, it went the unfused way");
                    }
                }
                match (r, decode_failed) {
                    (_, Some(e)) => {
                        c.decode_errors.fetch_add(1, Ordering::Relaxed);
                        let n = c.decode_errors.load(Ordering::Relaxed);
                        if n >= warned_at * 2 {
                            warned_at = n;
                            tracing::warn!(camera = %s.cameras[cam].id, sequence = hdr.sequence, count = n, "frame not undistorted: {e}");
                        }
                    }
                    (Err(e), None) => {
                        c.sink_errors.fetch_add(1, Ordering::Relaxed);
                        let n = c.sink_errors.load(Ordering::Relaxed);
                        if n >= warned_at * 2 {
                            warned_at = n;
                            tracing::warn!(camera = %s.cameras[cam].id, count = n, "undistorted image not published: {e}");
                        }
                    }
                    (Ok(()), None) => {
                        c.processed.fetch_add(1, Ordering::Relaxed);
                        prev_seq[cam] = Some(hdr.sequence);
                    }
                }
            }
        }
        let _ = q.free_tx.try_send(slot);
        s.busy_ns[wi].fetch_add(clock.now().since(t0), Ordering::Relaxed);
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
