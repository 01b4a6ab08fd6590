//! The recorder: a [`FrameTap`] that copies each published frame into a
//! preallocated buffer and hands it to the `recorder` thread, which writes the
//! MCAP file.
//!
//! Hot path ([`FrameTap::frame`], on each capture thread): take a free buffer
//! from the pool (a bounded crossbeam channel of preallocated, pre-touched
//! `Vec`s), copy the payload behind [`proto::IMAGE_PREFIX_RESERVE`] bytes of
//! room for the protobuf prefix, and `try_send` it to the recorder thread.
//! Nothing blocks and nothing allocates. Drop policy: when no buffer is free
//! (the recorder has fallen behind) or the frame is larger than a buffer, the
//! frame is dropped *for the recording only*, counted per camera, and a WARN is
//! logged at most once per `warn_interval_ms` per camera (timed by the frames'
//! own capture times, so the hot path reads no clock). Capture and publishing
//! go on untouched.
//!
//! The `recorder` thread writes the protobuf prefix in front of the payload in
//! the same buffer, writes the message, returns the buffer to the pool, and
//! closes chunks by size and by age. If a write fails (disk full), the
//! recording ends cleanly ([`McapFileWriter::seal`]), the error is kept in
//! [`RecorderStats::error`] and logged once, later frames are counted as
//! `not_recorded`, and capture continues.
//!
//! ```
//! use gaitrig_core::clock::{MockClock, MonoNs};
//! use gaitrig_core::tap::{FrameTap, FramesetSink, SinkError, StartOptions, TapError, TapFactory};
//! use gaitrig_core::frame::FrameHeader;
//! use gaitrig_record::recorder::{Recorder, RecorderOptions};
//! use std::sync::Arc;
//! let dir = tempfile::tempdir().unwrap();
//! let path = dir.path().join("t.mcap");
//! let clock = Arc::new(MockClock::new(MonoNs(0), 0));
//! let opts = RecorderOptions { slots: 4, slot_bytes: 4096, ..RecorderOptions::default() };
//! let rec = Recorder::start(&path, "version = 1", &["cam0".to_string()], opts, clock).unwrap();
//! let mut h = FrameHeader::new("cam0", 0);
//! h.capture_mono_ns = 1_000;
//! h.payload_len = 4;
//! rec.frame(&h, &[0xFF, 0xD8, 0xFF, 0xD9]);
//! let stats = rec.finish();
//! assert_eq!(stats.cameras[0].written + stats.cameras[0].dropped, 1);
//! assert!(stats.error.is_none());
//! ```

use super::writer::{McapFileWriter, WriterOptions};
use super::{RecordError, proto, schema};
use crossbeam_channel::{Receiver, RecvTimeoutError, Sender, TrySendError, bounded};
use gaitrig_core::clock::{MonoNs, SharedClock};
use gaitrig_core::frame::FrameHeader;
use gaitrig_core::tap::{FrameTap, FramesetSink, SinkError, StartOptions, TapError, TapFactory, TapStatus};
use std::path::{Path, PathBuf};
use std::sync::atomic::{
    AtomicBool, AtomicU8, AtomicU64,
    Ordering::{Acquire, Relaxed, Release},
};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::Duration;

/// Sizing of the recorder.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RecorderOptions {
    /// Frame buffers in the pool (the queue length).
    pub slots: usize,
    /// Bytes per frame buffer; larger frames are dropped and counted.
    pub slot_bytes: usize,
    /// Buffers for framesets, triggers and calibrations.
    pub side_slots: usize,
    /// Bytes per side buffer.
    pub side_slot_bytes: usize,
    /// Chunking.
    pub writer: WriterOptions,
    /// Least time between two drop WARNs of one camera.
    pub warn_interval_ms: u64,
}

impl Default for RecorderOptions {
    fn default() -> Self {
        RecorderOptions {
            slots: 64,
            slot_bytes: (1 << 20) + proto::IMAGE_PREFIX_RESERVE,
            side_slots: 256,
            side_slot_bytes: 16 << 10,
            writer: WriterOptions::default(),
            warn_interval_ms: 1000,
        }
    }
}

impl RecorderOptions {
    /// Options for a rig: about 0.6 s of frames of all cameras queued (16 to
    /// 256 buffers; 7 cameras at 60 fps get 252), each buffer as large as the
    /// largest publishable frame. The queue rides out the recorder thread
    /// being starved of CPU (e.g. by undistortion workers) for that long.
    pub fn for_rig(total_fps: u32, max_payload_bytes: usize) -> RecorderOptions {
        let slots = ((total_fps as usize * 6).div_ceil(10)).clamp(16, 256);
        RecorderOptions { slots, slot_bytes: max_payload_bytes + proto::IMAGE_PREFIX_RESERVE, ..Default::default() }
    }
}

pub use gaitrig_core::tap::status::{CameraRecordStats, RecorderState, RecorderStats};

#[derive(Debug, Default)]
struct CamCounters {
    written: AtomicU64,
    dropped: AtomicU64,
    not_recorded: AtomicU64,
    last_warn_ns: AtomicU64,
    warned: AtomicBool,
}

#[derive(Debug)]
struct Shared {
    path: PathBuf,
    ids: Vec<String>,
    cams: Vec<CamCounters>,
    state: AtomicU8,
    closed: AtomicBool,
    stop: AtomicBool,
    bytes: AtomicU64,
    framesets: AtomicU64,
    triggers: AtomicU64,
    calibrations: AtomicU64,
    side_dropped: AtomicU64,
    unknown_camera: AtomicU64,
    error: Mutex<Option<String>>,
    slot_bytes: usize,
    side_slot_bytes: usize,
    warn_interval_ns: u64,
}

/// What a side message is.
#[derive(Debug, Clone, PartialEq, Eq)]
enum Side {
    Frameset,
    Trigger,
    Calibration(String),
    CalibrationFile,
}

#[derive(Debug)]
enum Job {
    Frame { header: FrameHeader, buf: Vec<u8> },
    Side { side: Side, log_time: MonoNs, buf: Vec<u8> },
}

/// The side channels a producer can write to with [`Recorder::record_encoded`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SideChannel {
    /// `/frameset`, JSON per [`schema::FramesetRecord`].
    Frameset,
    /// `/trigger`, JSON per [`schema::TriggerRecord`].
    Trigger,
}

const STATE_RECORDING: u8 = 0;
const STATE_FINISHING: u8 = 1;
const STATE_FINISHED: u8 = 2;
const STATE_FAILED: u8 = 3;

/// The recorder; see the module docs.
#[derive(Debug)]
pub struct Recorder {
    shared: Arc<Shared>,
    jobs: Sender<Job>,
    free: Receiver<Vec<u8>>,
    side_free: Receiver<Vec<u8>>,
    thread: Mutex<Option<JoinHandle<()>>>,
}

impl Recorder {
    /// Creates the file and starts the `recorder` thread. `cameras` are the rig's
    /// camera ids; a frame's `camera_index` selects one.
    pub fn start(
        path: &Path,
        rig_config_toml: &str,
        cameras: &[String],
        opts: RecorderOptions,
        clock: SharedClock,
    ) -> Result<Arc<Recorder>, RecordError> {
        let writer = McapFileWriter::create(path, rig_config_toml, opts.writer)?;
        let slots = opts.slots.max(1);
        let (jobs_tx, jobs_rx) = bounded::<Job>(slots + opts.side_slots.max(1));
        let (free_tx, free_rx) = bounded::<Vec<u8>>(slots);
        let (side_free_tx, side_free_rx) = bounded::<Vec<u8>>(opts.side_slots.max(1));
        for _ in 0..slots {
            // Pre-touch the pages so the first frames do not fault on a capture thread.
            let mut v = vec![0u8; opts.slot_bytes];
            v.clear();
            let _ = free_tx.try_send(v);
        }
        for _ in 0..opts.side_slots.max(1) {
            let _ = side_free_tx.try_send(Vec::with_capacity(opts.side_slot_bytes));
        }
        let shared = Arc::new(Shared {
            path: path.to_path_buf(),
            ids: cameras.to_vec(),
            cams: cameras.iter().map(|_| CamCounters::default()).collect(),
            state: AtomicU8::new(STATE_RECORDING),
            closed: AtomicBool::new(false),
            stop: AtomicBool::new(false),
            bytes: AtomicU64::new(0),
            framesets: AtomicU64::new(0),
            triggers: AtomicU64::new(0),
            calibrations: AtomicU64::new(0),
            side_dropped: AtomicU64::new(0),
            unknown_camera: AtomicU64::new(0),
            error: Mutex::new(None),
            slot_bytes: opts.slot_bytes,
            side_slot_bytes: opts.side_slot_bytes,
            warn_interval_ns: opts.warn_interval_ms * 1_000_000,
        });
        let thread_shared = shared.clone();
        let n_cameras = cameras.len();
        let handle = std::thread::Builder::new()
            .name("recorder".into())
            .spawn(move || {
                raise_priority();
                let mut t = RecorderThread {
                    shared: thread_shared,
                    writer,
                    channels: vec![None; n_cameras],
                    free: free_tx,
                    side_free: side_free_tx,
                    clock,
                };
                t.run(jobs_rx);
            })
            .map_err(|source| RecordError::Io {
                action: "cannot start the recorder thread",
                source,
                path: path.into(),
            })?;
        tracing::info!(file = %path.display(), slots, slot_bytes = opts.slot_bytes, "recording started");
        Ok(Arc::new(Recorder {
            shared,
            jobs: jobs_tx,
            free: free_rx,
            side_free: side_free_rx,
            thread: Mutex::new(Some(handle)),
        }))
    }

    /// The recording file.
    pub fn path(&self) -> &Path {
        &self.shared.path
    }

    /// A snapshot of the counters.
    pub fn stats(&self) -> RecorderStats {
        let s = &self.shared;
        let state = match s.state.load(Acquire) {
            STATE_RECORDING => RecorderState::Recording,
            STATE_FINISHING => RecorderState::Finishing,
            STATE_FINISHED => RecorderState::Finished,
            _ => RecorderState::Failed,
        };
        RecorderStats {
            file: s.path.clone(),
            state,
            bytes: s.bytes.load(Relaxed),
            cameras: s
                .ids
                .iter()
                .zip(&s.cams)
                .map(|(id, c)| CameraRecordStats {
                    camera: id.clone(),
                    written: c.written.load(Relaxed),
                    dropped: c.dropped.load(Relaxed),
                    not_recorded: c.not_recorded.load(Relaxed),
                })
                .collect(),
            framesets: s.framesets.load(Relaxed),
            triggers: s.triggers.load(Relaxed),
            calibrations: s.calibrations.load(Relaxed),
            side_dropped: s.side_dropped.load(Relaxed),
            unknown_camera: s.unknown_camera.load(Relaxed),
            error: s.error.lock().map(|e| e.clone()).unwrap_or_else(|p| p.into_inner().clone()),
        }
    }

    /// Stops accepting frames, lets the thread write what is queued and the
    /// index, waits for it, and returns the final counters.
    pub fn finish(&self) -> RecorderStats {
        self.shared.stop.store(true, Relaxed);
        let handle = self.thread.lock().ok().and_then(|mut h| h.take());
        if let Some(h) = handle
            && h.join().is_err()
        {
            self.shared.set_error("the recorder thread panicked".into());
        }
        self.stats()
    }

    fn drop_frame(&self, cam: &CamCounters, id: &str, header: &FrameHeader, why: &'static str) {
        let n = cam.dropped.fetch_add(1, Relaxed) + 1;
        let now = header.capture_mono_ns;
        let last = cam.last_warn_ns.load(Relaxed);
        let first = !cam.warned.swap(true, Relaxed);
        if (first || now.saturating_sub(last) >= self.shared.warn_interval_ns)
            && cam.last_warn_ns.compare_exchange(last, now, Relaxed, Relaxed).is_ok()
        {
            tracing::warn!(
                camera = id,
                dropped_total = n,
                sequence = header.sequence,
                "recorder dropped a frame: {why}"
            );
        }
    }

    fn side(&self, side: Side, log_time: MonoNs, fill: impl FnOnce(&mut Vec<u8>) -> bool) -> bool {
        if self.shared.closed.load(Relaxed) {
            return false;
        }
        let Ok(mut buf) = self.side_free.try_recv() else {
            self.shared.side_dropped.fetch_add(1, Relaxed);
            return false;
        };
        buf.clear();
        if !fill(&mut buf) || buf.len() > self.shared.side_slot_bytes {
            self.shared.side_dropped.fetch_add(1, Relaxed);
            buf.clear();
            buf.shrink_to(self.shared.side_slot_bytes);
            // An empty job only hands the buffer back to the pool.
            let _ = self.jobs.try_send(Job::Side { side: Side::Frameset, log_time, buf });
            return false;
        }
        match self.jobs.try_send(Job::Side { side, log_time, buf }) {
            Ok(()) => true,
            Err(_) => {
                self.shared.side_dropped.fetch_add(1, Relaxed);
                false
            }
        }
    }

    /// Records an already encoded side message (JSON following the channel's
    /// schema) at `log_time`. Never blocks; returns false if it was dropped.
    pub fn record_encoded(&self, channel: SideChannel, log_time: MonoNs, bytes: &[u8]) -> bool {
        let side = match channel {
            SideChannel::Frameset => Side::Frameset,
            SideChannel::Trigger => Side::Trigger,
        };
        self.side(side, log_time, |buf| {
            buf.extend_from_slice(bytes);
            true
        })
    }

    /// Records a frameset (log time = its tick time).
    pub fn record_frameset(&self, f: &schema::FramesetRecord) -> bool {
        self.side(Side::Frameset, MonoNs(f.tick_ns), |buf| serde_json::to_writer(&mut *buf, f).is_ok())
    }

    /// Records a trigger event (log time = its time).
    pub fn record_trigger(&self, t: &schema::TriggerRecord) -> bool {
        self.side(Side::Trigger, MonoNs(t.t_ns), |buf| serde_json::to_writer(&mut *buf, t).is_ok())
    }

    /// Records the calibration file's text (`gaitrig.calibration` metadata,
    /// which carries the extrinsics the per-camera messages cannot).
    pub fn record_calibration_file(&self, log_time: MonoNs, toml: &str) -> bool {
        self.side(Side::CalibrationFile, log_time, |buf| {
            buf.extend_from_slice(toml.as_bytes());
            true
        })
    }

    /// Records a camera's calibration (see [`proto::camera_calibration`]) at `log_time`.
    pub fn record_calibration(&self, log_time: MonoNs, c: &proto::CameraCalibration) -> bool {
        self.side(Side::Calibration(c.frame_id.clone()), log_time, |buf| {
            use prost::Message as _;
            c.encode(buf).is_ok()
        })
    }
}

/// Asks for a higher scheduling priority (nice -10) for the calling thread, so
/// that compilers, previews or other load on the lab PC do not starve the
/// recorder. Needs root or CAP_SYS_NICE; without them the thread keeps the
/// normal priority and the queue has to absorb the delays.
fn raise_priority() {
    // SAFETY: gettid and setpriority take no pointers; on Linux PRIO_PROCESS
    // with a thread id sets that thread's nice value.
    let rc = unsafe {
        let tid = libc::syscall(libc::SYS_gettid) as libc::id_t;
        libc::setpriority(libc::PRIO_PROCESS, tid, -10)
    };
    if rc != 0 {
        tracing::debug!("recorder thread keeps normal priority (setpriority: {})", std::io::Error::last_os_error());
    }
}

impl Shared {
    fn set_error(&self, msg: String) {
        match self.error.lock() {
            Ok(mut e) => *e = Some(msg),
            Err(p) => *p.into_inner() = Some(msg),
        }
    }
}

impl Drop for Recorder {
    fn drop(&mut self) {
        // The file must be finished before the process exits.
        let _ = self.finish();
    }
}

/// A frameset sink of the sync engine that records every frameset on
/// `/frameset` and hands it on to the next sink (e.g. the iceoryx2 publisher).
/// Recording never fails the frameset: a full side queue is counted in
/// [`RecorderStats::side_dropped`].
pub struct RecordingFramesetSink {
    recorder: Arc<Recorder>,
    ids: Vec<String>,
    next: Option<Box<dyn FramesetSink>>,
}

impl std::fmt::Debug for RecordingFramesetSink {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("RecordingFramesetSink").field("file", &self.recorder.path()).finish_non_exhaustive()
    }
}

impl RecordingFramesetSink {
    /// Records into `recorder`, then passes framesets to `next`.
    pub fn new(
        recorder: Arc<Recorder>,
        ids: Vec<String>,
        next: Option<Box<dyn FramesetSink>>,
    ) -> RecordingFramesetSink {
        RecordingFramesetSink { recorder, ids, next }
    }
}

impl FramesetSink for RecordingFramesetSink {
    fn publish(&mut self, fs: &gaitrig_core::frameset::Frameset) -> Result<(), SinkError> {
        self.recorder.record_frameset(&schema::FramesetRecord::from_frameset(fs, &self.ids));
        match &mut self.next {
            Some(n) => n.publish(fs),
            None => Ok(()),
        }
    }
}

/// The recorder of a run started with `record = Some(file)`, for the rig's
/// cameras, sized by [`RecorderOptions::for_rig`], with the rig
/// configuration (as TOML) in the file's metadata; `None` without `record`.
pub fn start_for_run(
    options: &StartOptions,
    config: &gaitrig_core::config::RigConfig,
    clock: &SharedClock,
) -> Result<Option<Arc<Recorder>>, TapError> {
    let Some(path) = options.record.as_deref() else {
        return Ok(None);
    };
    let toml = toml::to_string(config).map_err(|e| TapError::new("the recording (rig configuration as TOML)", e))?;
    let ids: Vec<String> = config.cameras.iter().map(|c| c.id.clone()).collect();
    let fps: u32 = config.cameras.iter().map(|c| c.mode.fps).sum();
    let opts = RecorderOptions::for_rig(fps, config.publish.max_payload_bytes);
    Recorder::start(path, &toml, &ids, opts, clock.clone()).map(Some).map_err(|e| TapError::new("the recording", e))
}

/// The daemon's tap factory of the recorder alone ([`start_for_run`]);
/// gaitd's composition root (`gaitrig-appliance`) registers one that also records
/// framesets and trigger events.
pub fn tap_factory(clock: SharedClock) -> TapFactory {
    Box::new(move |options, config| {
        Ok(start_for_run(options, config, &clock)?.into_iter().map(|r| r as Arc<dyn FrameTap>).collect())
    })
}

impl FrameTap for Recorder {
    fn name(&self) -> &str {
        "recorder"
    }

    /// The run did not start: the recording is finished and, when it holds
    /// no frame, removed, so a failed `start --record F` leaves no empty F.
    fn start_failed(&self) {
        let stats = self.finish();
        if stats.cameras.iter().all(|c| c.written == 0) {
            let _ = std::fs::remove_file(&stats.file);
        }
    }

    fn frame(&self, header: &FrameHeader, payload: &[u8]) {
        let idx = header.camera_index as usize;
        let (Some(cam), Some(id)) = (self.shared.cams.get(idx), self.shared.ids.get(idx)) else {
            self.shared.unknown_camera.fetch_add(1, Relaxed);
            return;
        };
        if self.shared.closed.load(Relaxed) || self.shared.stop.load(Relaxed) {
            cam.not_recorded.fetch_add(1, Relaxed);
            return;
        }
        if payload.len() + proto::IMAGE_PREFIX_RESERVE > self.shared.slot_bytes {
            self.drop_frame(cam, id, header, "the frame is larger than a recorder buffer");
            return;
        }
        let Ok(mut buf) = self.free.try_recv() else {
            self.drop_frame(cam, id, header, "the recorder is behind (queue full)");
            return;
        };
        buf.clear();
        buf.resize(proto::IMAGE_PREFIX_RESERVE, 0);
        buf.extend_from_slice(payload);
        match self.jobs.try_send(Job::Frame { header: *header, buf }) {
            Ok(()) => {}
            Err(TrySendError::Full(_)) | Err(TrySendError::Disconnected(_)) => {
                // The buffer goes with the job and is freed; the pool is one short
                // until the recording ends (this cannot happen while the queue is
                // larger than the pool, as it is).
                self.drop_frame(cam, id, header, "the recorder queue is full");
            }
        }
    }

    fn status(&self) -> Option<TapStatus> {
        Some(TapStatus::Recorder(self.stats()))
    }

    fn capture_stopped(&self) {
        self.shared.stop.store(true, Relaxed);
        // Only a recording that has not failed becomes a finishing one.
        let _ = self.shared.state.compare_exchange(STATE_RECORDING, STATE_FINISHING, Relaxed, Relaxed);
    }
}

struct RecorderThread {
    shared: Arc<Shared>,
    writer: McapFileWriter,
    /// Per camera: its channel and the stream's flags.
    channels: Vec<Option<(u16, u32)>>,
    free: Sender<Vec<u8>>,
    side_free: Sender<Vec<u8>>,
    clock: SharedClock,
}

impl RecorderThread {
    fn run(&mut self, jobs: Receiver<Job>) {
        while !self.shared.stop.load(Relaxed) {
            match jobs.recv_timeout(Duration::from_millis(50)) {
                Ok(job) => self.job(job),
                Err(RecvTimeoutError::Timeout) => {}
                Err(RecvTimeoutError::Disconnected) => break,
            }
            if !self.shared.closed.load(Relaxed) {
                let now = self.clock.now();
                if let Err(e) = self.writer.maybe_close_chunk(now) {
                    self.fail(e);
                }
            }
        }
        // Stop: take what is still queued, then end the file.
        while let Ok(job) = jobs.try_recv() {
            self.job(job);
        }
        self.shared.closed.store(true, Relaxed);
        if self.shared.state.load(Relaxed) == STATE_FAILED {
            return;
        }
        if self.shared.state.load(Relaxed) == STATE_RECORDING {
            self.shared.state.store(STATE_FINISHING, Relaxed);
        }
        let stats: Vec<(String, String)> = self
            .shared
            .ids
            .iter()
            .zip(&self.shared.cams)
            .flat_map(|(id, c)| {
                [
                    (format!("{id}.written"), c.written.load(Relaxed).to_string()),
                    (format!("{id}.dropped"), c.dropped.load(Relaxed).to_string()),
                ]
            })
            .collect();
        match self.writer.finish(&stats) {
            Ok(()) => {
                self.shared.state.store(STATE_FINISHED, Relaxed);
                tracing::info!(file = %self.shared.path.display(), bytes = self.shared.bytes.load(Relaxed), "recording finished");
            }
            Err(e) => self.fail(e),
        }
        // A frame that raced with the stop is counted, not silently lost.
        while let Ok(job) = jobs.try_recv() {
            if let Job::Frame { header, .. } = job
                && let Some(c) = self.shared.cams.get(header.camera_index as usize)
            {
                c.not_recorded.fetch_add(1, Relaxed);
            }
        }
    }

    fn fail(&mut self, e: RecordError) {
        if self.shared.state.load(Acquire) == STATE_FAILED {
            return;
        }
        self.shared.closed.store(true, Relaxed);
        let written: u64 = self.shared.cams.iter().map(|c| c.written.load(Relaxed)).sum();
        let sealed = self.writer.seal();
        let tail = match &sealed {
            Ok(len) => format!("the file is closed and readable up to its last complete chunk ({len} bytes)"),
            Err(s) => format!("the file is readable up to its last complete chunk; closing it failed too ({s})"),
        };
        let what = if e.is_disk_full() { "disk full" } else { "write error" };
        let msg = format!(
            "recording ended early ({what}) after {written} frames; capture continues; {tail}; free space and run `gaitctl recover` to index it: {}",
            gaitrig_core::error::chain(&e)
        );
        tracing::error!(file = %self.shared.path.display(), "{msg}");
        // The error is in place before anyone can see the failed state.
        self.shared.set_error(msg);
        self.shared.state.store(STATE_FAILED, Release);
    }

    fn job(&mut self, job: Job) {
        match job {
            Job::Frame { header, mut buf } => {
                if !self.shared.closed.load(Relaxed) {
                    if let Err(e) = self.write_frame(&header, &mut buf) {
                        self.fail(e);
                    }
                } else if let Some(c) = self.shared.cams.get(header.camera_index as usize) {
                    c.not_recorded.fetch_add(1, Relaxed);
                }
                let _ = self.free.try_send(buf);
            }
            Job::Side { side, log_time, buf } => {
                if !buf.is_empty() && !self.shared.closed.load(Relaxed) {
                    let now = self.clock.now();
                    let (res, counter) = match &side {
                        Side::Frameset => (self.writer.write_frameset(log_time, &buf, now), &self.shared.framesets),
                        Side::Trigger => (self.writer.write_trigger(log_time, &buf, now), &self.shared.triggers),
                        Side::Calibration(id) => {
                            (self.writer.write_calibration(id, log_time, &buf, now), &self.shared.calibrations)
                        }
                        Side::CalibrationFile => (
                            match std::str::from_utf8(&buf) {
                                Ok(text) => self.writer.write_calibration_file(text, now),
                                Err(_) => Ok(()),
                            },
                            &self.shared.calibrations,
                        ),
                    };
                    match res {
                        Ok(()) => {
                            counter.fetch_add(1, Relaxed);
                            self.shared.bytes.fetch_add(buf.len() as u64, Relaxed);
                        }
                        Err(e) => self.fail(e),
                    }
                }
                let mut buf = buf;
                buf.clear();
                if buf.capacity() > 0 {
                    let _ = self.side_free.try_send(buf);
                }
            }
        }
    }

    fn write_frame(&mut self, header: &FrameHeader, buf: &mut [u8]) -> Result<(), RecordError> {
        let idx = header.camera_index as usize;
        let (Some(id), Some(slot)) = (self.shared.ids.get(idx), self.channels.get(idx).copied()) else {
            return Ok(());
        };
        let (channel, base_flags) = match slot {
            Some(c) => c,
            None => {
                // A first frame flagged erroneous does not make errors the norm.
                let base = header.flags & !gaitrig_core::frame::flags::DRIVER_ERROR;
                let c = self.writer.add_camera(
                    id,
                    header.camera_index,
                    header.width,
                    header.height,
                    header.fourcc,
                    base,
                )?;
                if let Some(s) = self.channels.get_mut(idx) {
                    *s = Some((c, base));
                }
                (c, base)
            }
        };
        let len = buf.len() - proto::IMAGE_PREFIX_RESERVE;
        let Some(start) = proto::write_image_prefix(buf, header.capture_realtime_ns, id, len) else {
            return Err(RecordError::Setup {
                detail: format!("camera id {id:?} is too long for the frame prefix"),
                path: self.shared.path.clone(),
            });
        };
        let now = self.clock.now();
        let msg = &buf[start..];
        self.writer.write_frame(
            channel,
            header.sequence,
            MonoNs(header.capture_mono_ns),
            header.publish_mono_ns,
            msg,
            now,
        )?;
        if header.flags != base_flags {
            self.writer.write_frame_flags(id, MonoNs(header.capture_mono_ns), header.sequence, header.flags, now)?;
        }
        if let Some(c) = self.shared.cams.get(idx) {
            c.written.fetch_add(1, Relaxed);
        }
        self.shared.bytes.fetch_add(msg.len() as u64, Relaxed);
        Ok(())
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use gaitrig_core::clock::MockClock;

    fn recorder(path: &Path) -> Arc<Recorder> {
        let clock = Arc::new(MockClock::new(MonoNs(0), 0));
        let opts = RecorderOptions { slots: 4, slot_bytes: 4096, ..RecorderOptions::default() };
        Recorder::start(path, "version = 1", &["cam0".to_string()], opts, clock).unwrap()
    }

    #[test]
    fn a_run_that_did_not_start_leaves_no_empty_recording() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("empty.mcap");
        let rec = recorder(&path);
        assert!(path.exists());
        rec.start_failed();
        assert!(!path.exists(), "the empty recording is removed");
    }

    #[test]
    fn a_recording_with_frames_is_kept_when_start_fails_late() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("some.mcap");
        let rec = recorder(&path);
        let mut h = FrameHeader::new("cam0", 0);
        h.capture_mono_ns = 1_000;
        h.payload_len = 4;
        rec.frame(&h, &[0xFF, 0xD8, 0xFF, 0xD9]);
        // Wait until the recorder thread has written it.
        for _ in 0..200 {
            if rec.stats().cameras[0].written == 1 {
                break;
            }
            std::thread::sleep(std::time::Duration::from_millis(5));
        }
        rec.start_failed();
        assert!(path.exists(), "frames already recorded are never thrown away");
    }
}
