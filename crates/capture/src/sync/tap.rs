//! [`FramesetAssembler`]: the frame tap that feeds the pure
//! [`Assembler`] on its own thread, `sync`.
//!
//! The capture threads call [`FrameTap::frame`]; it copies the few header
//! fields the assembler needs into a bounded queue (`try_send`, never
//! blocks; when the queue is full the header is dropped for sync only,
//! counted in `tap_dropped`, with a WARN at most once a second). The `sync`
//! thread corrects each capture time by the camera's offset, pushes it,
//! polls at the next tick deadline, and hands each [`Frameset`] to a
//! [`FramesetSink`] (iceoryx2 `<prefix>/frameset`, a channel in tests).
//!
//! ```
//! use gaitrig_core::clock::{CameraOffsets, Clock, SharedClock, SystemClock};
//! use gaitrig_core::tap::FrameTap;
//! use gaitrig_core::frame::FrameHeader;
//! use gaitrig_capture::sync::assemble::AssemblerConfig;
//! use gaitrig_capture::sync::tap::{sink_of, ChannelSink, FramesetAssembler, SyncSettings};
//! use std::sync::Arc;
//! let clock: SharedClock = Arc::new(SystemClock);
//! let (tx, rx) = crossbeam_channel::bounded(64);
//! let period = 10_000_000;
//! let settings = SyncSettings::raw(AssemblerConfig::for_period(1, period), CameraOffsets::zero(1));
//! let tap = FramesetAssembler::start(settings, clock.clone(), sink_of(ChannelSink(tx))).unwrap();
//! for k in 0..4 {
//!     let mut h = FrameHeader::new("cam0", 0);
//!     h.sequence = k;
//!     h.capture_mono_ns = clock.now().0;
//!     tap.frame(&h, &[]);
//!     clock.sleep_until(clock.now().add_ns(period));
//! }
//! tap.capture_stopped();
//! let fs = rx.recv_timeout(std::time::Duration::from_secs(2)).unwrap();
//! assert!(fs.is_present(0));
//! ```

use super::SyncError;
use super::assemble::{Assembler, AssemblerConfig};
use super::stats::SyncStatus;
use crossbeam_channel::{Receiver, RecvTimeoutError, Sender, TrySendError};
use gaitrig_core::clock::{CameraOffsets, Dejitter, MonoNs, RealtimeTracker, SharedClock};
use gaitrig_core::config::RigConfig;
use gaitrig_core::frame::FrameHeader;
use gaitrig_core::frameset::Frameset;
use gaitrig_core::tap::{FrameTap, FramesetSink, SinkError, TapStatus};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::Duration;

/// Framesets into a bounded channel (tests, in-process consumers); a full
/// channel is an error for that frameset, counted by the sync thread.
#[derive(Debug, Clone)]
pub struct ChannelSink(pub Sender<Frameset>);

impl FramesetSink for ChannelSink {
    fn publish(&mut self, fs: &Frameset) -> Result<(), SinkError> {
        self.0.try_send(*fs).map_err(|e| SinkError { service: "channel".into(), source: Box::new(e) })
    }
}

/// The assembler settings of a rig: ticks at the first camera's rate.
pub fn assembler_config(cfg: &RigConfig) -> AssemblerConfig {
    let period = cfg.cameras.first().map_or(16_666_667, |c| c.mode.period_ns());
    let mut a = AssemblerConfig::for_period(cfg.cameras.len(), period);
    a.tolerance_ns = ((period as f64 * cfg.sync.tolerance_fraction) as u64).max(1);
    a.max_delay_ns = (cfg.sync.max_delay_ms * 1e6) as u64;
    a.phase_warn_ns = (cfg.sync.phase_tolerance_ms * 1e6) as u64;
    a
}

/// Everything the `sync` thread needs from a rig configuration.
pub fn sync_settings(cfg: &RigConfig) -> SyncSettings {
    SyncSettings {
        assembler: assembler_config(cfg),
        offsets: cfg.sync.offsets(cfg),
        dejitter_periods_ns: if cfg.sync.dejitter {
            cfg.cameras.iter().map(|c| c.mode.period_ns()).collect()
        } else {
            Vec::new()
        },
    }
}

/// Frame header fields the assembler needs.
#[derive(Debug, Clone, Copy)]
struct FrameNote {
    camera_index: u16,
    sequence: u64,
    capture_mono_ns: u64,
}

#[derive(Debug)]
enum Msg {
    Frame(FrameNote),
    Offsets(CameraOffsets),
    ResetStats,
    Stopped,
    Exit,
}

/// Capacity of the tap-to-thread queue, frames.
pub const QUEUE_FRAMES: usize = 1024;

/// The frameset assembly tap; see the module docs.
#[derive(Debug)]
pub struct FramesetAssembler {
    tx: Sender<Msg>,
    dropped: Arc<AtomicU64>,
    last_warn_ns: AtomicU64,
    status: Arc<Mutex<SyncStatus>>,
    thread: Mutex<Option<JoinHandle<()>>>,
}

/// Makes the sink on the `sync` thread (iceoryx2 ports must be created on
/// the thread that uses them).
pub type FramesetSinkFactory = Box<dyn FnOnce() -> Result<Box<dyn FramesetSink>, SyncError> + Send>;

/// A factory handing over an existing (sendable) sink.
pub fn sink_of<S: FramesetSink + Send + 'static>(sink: S) -> FramesetSinkFactory {
    Box::new(move || Ok(Box::new(sink) as Box<dyn FramesetSink>))
}

/// What the `sync` thread needs.
#[derive(Debug, Clone)]
pub struct SyncSettings {
    /// The assembler.
    pub assembler: AssemblerConfig,
    /// Per-camera timestamp offsets (from `gaitctl sync`).
    pub offsets: CameraOffsets,
    /// Nominal frame period per camera, ns: when given, exposure times are
    /// de-jittered ([`Dejitter`]) before assembly; empty: raw timestamps.
    pub dejitter_periods_ns: Vec<u64>,
}

impl SyncSettings {
    /// Settings with raw (not de-jittered) timestamps.
    pub fn raw(assembler: AssemblerConfig, offsets: CameraOffsets) -> SyncSettings {
        SyncSettings { assembler, offsets, dejitter_periods_ns: Vec::new() }
    }
}

impl FramesetAssembler {
    /// Starts the `sync` thread; it makes its sink first and this returns
    /// that sink's error, if any.
    pub fn start(
        settings: SyncSettings,
        clock: SharedClock,
        sink: FramesetSinkFactory,
    ) -> Result<FramesetAssembler, SyncError> {
        let asm = Assembler::new(settings.assembler)?;
        let (tx, rx) = crossbeam_channel::bounded(QUEUE_FRAMES);
        let dropped = Arc::new(AtomicU64::new(0));
        let status = Arc::new(Mutex::new(SyncStatus::default()));
        let (ready_tx, ready_rx) = crossbeam_channel::bounded(1);
        let dejitter =
            settings.dejitter_periods_ns.iter().map(|&p| Dejitter::new(p, 256, 16, (p / 4).max(1))).collect();
        let (d, st) = (dropped.clone(), status.clone());
        let thread = std::thread::Builder::new()
            .name("sync".into())
            .spawn(move || {
                let sink = match sink() {
                    Ok(s) => {
                        let _ = ready_tx.send(Ok(()));
                        s
                    }
                    Err(e) => {
                        let _ = ready_tx.send(Err(e));
                        return;
                    }
                };
                Worker {
                    asm,
                    offsets: settings.offsets,
                    dejitter,
                    realtime: RealtimeTracker::new(clock.as_ref(), 1_000_000_000, 64),
                    clock,
                    sink,
                    rx,
                    dropped: d,
                    status: st,
                    publish_errors: 0,
                    reset_at: None,
                }
                .run()
            })
            .map_err(|source| SyncError::Spawn { what: "the sync thread", source })?;
        match ready_rx.recv_timeout(Duration::from_secs(10)) {
            Ok(Ok(())) => {}
            Ok(Err(e)) => return Err(e),
            Err(_) => {
                return Err(SyncError::Thread { what: "the sync thread did not start" });
            }
        }
        Ok(FramesetAssembler { tx, dropped, last_warn_ns: AtomicU64::new(0), status, thread: Mutex::new(Some(thread)) })
    }

    /// The latest statistics (refreshed by the thread about 4 times a second
    /// and after every flush).
    pub fn status(&self) -> SyncStatus {
        let mut s = match self.status.lock() {
            Ok(g) => g.clone(),
            Err(p) => p.into_inner().clone(),
        };
        s.tap_dropped = self.dropped.load(Ordering::Relaxed);
        s
    }

    /// Replaces the per-camera offsets (after `gaitctl sync`): the buffered
    /// frames are assembled, the tick is re-acquired on the corrected
    /// times, and the statistics start over half a second later.
    pub fn set_offsets(&self, offsets: CameraOffsets) -> Result<(), SyncError> {
        self.tx.try_send(Msg::Offsets(offsets)).map_err(|e| SyncError::queue("the new offsets", e))
    }

    /// Forgets the statistics (e.g. after re-aligning phases).
    pub fn reset_stats(&self) -> Result<(), SyncError> {
        self.tx.try_send(Msg::ResetStats).map_err(|e| SyncError::queue("a statistics reset", e))
    }

    /// Flushes and stops the thread, waiting for it.
    pub fn shutdown(&self) {
        let handle = match self.thread.lock() {
            Ok(mut g) => g.take(),
            Err(p) => p.into_inner().take(),
        };
        if let Some(h) = handle {
            // Blocking send: shutdown is not on the capture path.
            let _ = self.tx.send(Msg::Exit);
            if h.join().is_err() {
                tracing::error!("the sync thread panicked");
            }
        }
    }
}

impl Drop for FramesetAssembler {
    fn drop(&mut self) {
        self.shutdown();
    }
}

impl FrameTap for FramesetAssembler {
    fn name(&self) -> &str {
        "sync"
    }

    fn frame(&self, header: &FrameHeader, _payload: &[u8]) {
        let note = FrameNote {
            camera_index: header.camera_index,
            sequence: header.sequence,
            capture_mono_ns: header.capture_mono_ns,
        };
        if let Err(TrySendError::Full(_)) = self.tx.try_send(Msg::Frame(note)) {
            let n = self.dropped.fetch_add(1, Ordering::Relaxed) + 1;
            let t = header.publish_mono_ns.max(header.capture_mono_ns);
            let last = self.last_warn_ns.load(Ordering::Relaxed);
            if t.saturating_sub(last) >= 1_000_000_000
                && self.last_warn_ns.compare_exchange(last, t, Ordering::Relaxed, Ordering::Relaxed).is_ok()
            {
                tracing::warn!(
                    camera = header.camera_id_str(),
                    dropped = n,
                    "sync queue full: frame headers dropped for frameset assembly"
                );
            }
        }
    }

    fn capture_stopped(&self) {
        let _ = self.tx.try_send(Msg::Stopped);
    }

    fn offsets_changed(&self, offsets: &CameraOffsets) {
        if let Err(e) = FramesetAssembler::set_offsets(self, offsets.clone()) {
            tracing::warn!("frameset assembly did not take the new offsets: {e}");
        }
    }

    fn status(&self) -> Option<TapStatus> {
        Some(TapStatus::Framesets(FramesetAssembler::status(self)))
    }
}

struct Worker {
    asm: Assembler,
    offsets: CameraOffsets,
    dejitter: Vec<Dejitter>,
    realtime: RealtimeTracker,
    clock: SharedClock,
    sink: Box<dyn FramesetSink>,
    rx: Receiver<Msg>,
    dropped: Arc<AtomicU64>,
    status: Arc<Mutex<SyncStatus>>,
    publish_errors: u64,
    /// When to forget the statistics after an offset change.
    reset_at: Option<MonoNs>,
}

/// How long after an offset change the statistics start over (the frames
/// buffered across the change are assembled first).
const RESET_AFTER_OFFSETS_NS: u64 = 500_000_000;

impl Worker {
    fn run(mut self) {
        let mut next_status = self.clock.now();
        loop {
            let now = self.clock.now();
            let wait = match self.asm.next_deadline() {
                Some(d) => Duration::from_nanos(d.since(now).min(250_000_000)),
                None => Duration::from_millis(250),
            };
            match self.rx.recv_timeout(wait) {
                Ok(Msg::Exit) => {
                    self.flush();
                    return;
                }
                Ok(Msg::Frame(n)) => {
                    let cap = MonoNs(n.capture_mono_ns);
                    let idx = n.camera_index as usize;
                    let fitted = match self.dejitter.get_mut(idx) {
                        Some(d) => d.correct(n.sequence, cap),
                        None => cap,
                    };
                    let exposure = self.offsets.correct(idx, fitted);
                    let outcome = self.asm.push(idx, n.sequence, cap, exposure, self.clock.now());
                    tracing::trace!(camera = idx, sequence = n.sequence, ?outcome, "sync push");
                }
                Ok(Msg::Offsets(o)) => {
                    tracing::info!(offsets = ?o, "frameset assembly: new camera offsets");
                    self.offsets = o;
                    let Worker { asm, sink, publish_errors, .. } = &mut self;
                    asm.retime(&mut |fs| publish(sink.as_mut(), fs, publish_errors));
                    self.reset_at = Some(self.clock.now().add_ns(RESET_AFTER_OFFSETS_NS));
                }
                Ok(Msg::ResetStats) => self.asm.reset_stats(),
                Ok(Msg::Stopped) => self.flush(),
                Err(RecvTimeoutError::Timeout) => {}
                Err(RecvTimeoutError::Disconnected) => {
                    self.flush();
                    return;
                }
            }
            let now = self.clock.now();
            if self.reset_at.is_some_and(|t| now >= t) {
                self.reset_at = None;
                self.asm.reset_stats();
            }
            if self.realtime.update(self.clock.as_ref()).is_some() {
                self.asm.set_realtime_mapping(self.realtime.mapping());
            }
            let Worker { asm, sink, publish_errors, .. } = &mut self;
            asm.poll(now, &mut |fs| publish(sink.as_mut(), fs, publish_errors));
            if now >= next_status {
                self.store_status();
                next_status = now.add_ns(250_000_000);
            }
        }
    }

    fn flush(&mut self) {
        let Worker { asm, sink, publish_errors, .. } = self;
        asm.flush(&mut |fs| publish(sink.as_mut(), fs, publish_errors));
        self.store_status();
    }

    fn store_status(&self) {
        let mut s = self.asm.status();
        s.tap_dropped = self.dropped.load(Ordering::Relaxed);
        if self.publish_errors > 0 {
            s.warnings.push(format!("{} framesets could not be published", self.publish_errors));
        }
        match self.status.lock() {
            Ok(mut g) => *g = s,
            Err(p) => *p.into_inner() = s,
        }
    }
}

fn publish(sink: &mut dyn FramesetSink, fs: &Frameset, errors: &mut u64) {
    if let Err(e) = sink.publish(fs) {
        *errors += 1;
        if errors.is_power_of_two() {
            tracing::warn!(tick = fs.tick_id, errors = *errors, "{e}");
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use gaitrig_core::clock::SystemClock;

    #[test]
    fn tap_assembles_offset_corrected_framesets_on_its_thread() {
        let clock: SharedClock = Arc::new(SystemClock);
        let (tx, rx) = crossbeam_channel::bounded(1024);
        let period = 5_000_000;
        // A loaded machine may stall this thread: wait long for stragglers.
        let mut cfg = AssemblerConfig::for_period(3, period);
        cfg.max_delay_ns = 2_000_000_000;
        let tap = FramesetAssembler::start(
            SyncSettings::raw(cfg, CameraOffsets::from_ms(&[0.0, 1.0, 2.0])),
            clock.clone(),
            sink_of(ChannelSink(tx)),
        )
        .expect("start");
        let t0 = clock.now().0;
        for k in 0..40u64 {
            let base = t0 + k * period;
            clock.sleep_until(MonoNs(base + 2_500_000));
            for c in 0..3u16 {
                let mut h = FrameHeader::new(&format!("cam{c}"), c);
                h.sequence = k;
                // Same exposure instant, reported 0/1/2 ms late.
                h.capture_mono_ns = base + c as u64 * 1_000_000;
                tap.frame(&h, &[]);
            }
        }
        tap.capture_stopped();
        tap.shutdown();
        let got: Vec<Frameset> = rx.try_iter().collect();
        assert!(got.len() >= 39, "{} framesets", got.len());
        for f in &got {
            assert!(f.is_complete(), "tick {} incomplete: {f:?}", f.tick_id);
            assert_eq!(f.spread_ns, 0, "offset correction leaves no spread");
            assert_eq!(f.cameras[2].capture_mono_ns - f.cameras[2].exposure_mono_ns, 2_000_000);
        }
        let st = tap.status();
        assert_eq!(st.framesets, got.len() as u64);
        assert!((st.completeness - 1.0).abs() < 1e-9);
        assert_eq!(st.tap_dropped, 0);
    }
}
