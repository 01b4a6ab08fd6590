//! The capture thread: one per camera, named `cap-<id>`.
//!
//! It owns its [`FrameSource`] and its [`CameraPublisher`], waits for a start
//! command, then loops: take the next frame from the source, publish it to
//! shared memory (one copy, into a loaned sample), show it to the taps, count.
//! It never waits on anything downstream: publishing drops the oldest sample
//! of a slow subscriber, and taps must not block. Errors of a single frame
//! (corrupt, timeout, no free sample) are counted with a rate-limited WARN and
//! the stream goes on; a lost device is reopened by its selector.

use super::stats::{CameraState, CameraStats, RateLimit, sequence_gap};
use crate::publish::{CameraPublisher, PublishError, ServiceSizing};
use crossbeam_channel::{Receiver, RecvTimeoutError, Sender, TryRecvError};
use gaitrig_core::clock::SharedClock;
use gaitrig_core::error::chain;
use gaitrig_core::source::{FrameSource, SourceError};
use gaitrig_core::tap::FrameTap;
use std::sync::Arc;
use std::sync::atomic::Ordering::Relaxed;
use std::time::Duration;
use tracing::{debug, error, info, info_span, trace, warn};

/// How often a rate-limited warning may repeat, ns.
const WARN_INTERVAL_NS: u64 = 5_000_000_000;
/// How often a lost camera is tried again.
const REOPEN_INTERVAL: Duration = Duration::from_millis(1000);
/// How often an idle capture thread shows progress to the watchdog.
const IDLE_TICK: Duration = Duration::from_millis(200);

/// Why a capture thread could not set up or start its camera (sent back to
/// the daemon; shared because a thread that failed to set up answers every
/// later start with the same error).
#[derive(Debug, thiserror::Error)]
pub enum CaptureError {
    /// The camera's shared-memory publisher could not be created.
    #[error("cannot publish: {0}")]
    Publish(#[source] Arc<PublishError>),
    /// The camera did not start streaming.
    #[error(transparent)]
    Start(#[from] SourceError),
}

/// A capture thread's answer to a start (or its setup).
pub type Ack = Result<(), Arc<CaptureError>>;

/// Commands to a capture thread.
#[derive(Debug)]
pub enum Command {
    /// Start streaming, showing frames to these taps; the answer goes to `ack`.
    Start {
        /// Taps of this run.
        taps: Arc<[Arc<dyn FrameTap>]>,
        /// Where to answer.
        ack: Sender<Ack>,
    },
    /// Stop streaming; the answer goes to `ack` once stopped.
    Stop {
        /// Where to answer.
        ack: Sender<()>,
    },
    /// Show the frames from now on to these taps instead (the stream keeps
    /// running, so the camera keeps its exposure phase); the camera's run
    /// counters start over with them. The answer goes to `ack`.
    Retap {
        /// The new taps.
        taps: Arc<[Arc<dyn FrameTap>]>,
        /// Where to answer.
        ack: Sender<()>,
    },
    /// Leave the thread.
    Shutdown,
}

/// What a capture thread needs.
pub struct CaptureContext {
    /// Camera id.
    pub camera_id: String,
    /// Camera index in the rig.
    pub camera_index: u16,
    /// The camera.
    pub source: Box<dyn FrameSource>,
    /// Its counters.
    pub stats: Arc<CameraStats>,
    /// The clock.
    pub clock: SharedClock,
    /// iceoryx2 service prefix.
    pub prefix: String,
    /// Service sizes.
    pub sizing: ServiceSizing,
    /// Frame timeout.
    pub frame_timeout: Duration,
    /// Commands.
    pub commands: Receiver<Command>,
    /// Where the thread reports that its publisher is ready (or why not).
    pub ready: Sender<Ack>,
}

impl std::fmt::Debug for CaptureContext {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("CaptureContext").field("camera_id", &self.camera_id).finish_non_exhaustive()
    }
}

/// The body of a capture thread.
pub fn run(ctx: CaptureContext) {
    let span = info_span!("capture", camera = %ctx.camera_id);
    let _g = span.enter();
    super::rt::promote_capture_thread(&format!("cap-{}", ctx.camera_id));
    let node = match crate::publish::node(&format!("gaitd-{}", ctx.camera_id)) {
        Ok(n) => n,
        Err(e) => return fail_setup(&ctx, e),
    };
    let publisher = match CameraPublisher::new(&node, &ctx.prefix, &ctx.camera_id, ctx.camera_index, ctx.sizing) {
        Ok(p) => p,
        Err(e) => return fail_setup(&ctx, e),
    };
    let _ = ctx.ready.send(Ok(()));
    let mut capture = Capture {
        ctx,
        publisher,
        taps: Arc::from(Vec::new()),
        warn_drop: RateLimit::default(),
        warn_timeout: RateLimit::default(),
        warn_corrupt: RateLimit::default(),
    };
    capture.idle_loop();
}

fn fail_setup(ctx: &CaptureContext, e: PublishError) {
    let e = Arc::new(CaptureError::Publish(Arc::new(e)));
    ctx.stats.set_state(CameraState::Failed);
    ctx.stats.set_error(Some(chain(&*e)));
    let _ = ctx.ready.send(Err(Arc::clone(&e)));
    // Stay alive for commands so that the daemon can report and stop cleanly.
    loop {
        match ctx.commands.recv_timeout(IDLE_TICK) {
            Ok(Command::Start { ack, .. }) => {
                let _ = ack.send(Err(Arc::clone(&e)));
            }
            Ok(Command::Stop { ack }) | Ok(Command::Retap { ack, .. }) => {
                let _ = ack.send(());
            }
            Ok(Command::Shutdown) | Err(RecvTimeoutError::Disconnected) => return,
            Err(RecvTimeoutError::Timeout) => {
                ctx.stats.progress.fetch_add(1, Relaxed);
            }
        }
    }
}

struct Capture {
    ctx: CaptureContext,
    publisher: CameraPublisher,
    /// The taps of the current run.
    taps: Arc<[Arc<dyn FrameTap>]>,
    warn_drop: RateLimit,
    warn_timeout: RateLimit,
    warn_corrupt: RateLimit,
}

enum After {
    Idle,
    Shutdown,
}

impl Capture {
    fn idle_loop(&mut self) {
        loop {
            match self.ctx.commands.recv_timeout(IDLE_TICK) {
                Ok(Command::Start { taps, ack }) => {
                    if let After::Shutdown = self.stream(taps, ack) {
                        return;
                    }
                }
                Ok(Command::Stop { ack }) | Ok(Command::Retap { ack, .. }) => {
                    let _ = ack.send(());
                }
                Ok(Command::Shutdown) | Err(RecvTimeoutError::Disconnected) => return,
                Err(RecvTimeoutError::Timeout) => {
                    self.ctx.stats.progress.fetch_add(1, Relaxed);
                }
            }
        }
    }

    /// Takes new taps (see [`Command::Retap`]).
    fn retap(&mut self, taps: Arc<[Arc<dyn FrameTap>]>, ack: Sender<()>) {
        self.taps = taps;
        self.ctx.stats.reset_run();
        let _ = ack.send(());
        info!("frames go to a new set of taps");
    }

    /// Streams until stopped; the run's taps are released when it ends.
    fn stream(&mut self, taps: Arc<[Arc<dyn FrameTap>]>, ack: Sender<Ack>) -> After {
        self.taps = taps;
        let after = self.stream_run(ack);
        self.taps = Arc::from(Vec::new());
        after
    }

    fn stream_run(&mut self, ack: Sender<Ack>) -> After {
        let stats = Arc::clone(&self.ctx.stats);
        stats.reset_run();
        if let Err(e) = self.ctx.source.start() {
            let e = CaptureError::Start(e);
            stats.set_state(CameraState::Failed);
            stats.set_error(Some(chain(&e)));
            let _ = ack.send(Err(Arc::new(e)));
            return After::Idle;
        }
        stats.set_state(CameraState::Streaming);
        let _ = ack.send(Ok(()));
        info!("streaming");
        let realtime = self.ctx.clock.realtime_mapping();
        let mut previous: Option<u64> = None;
        let stall = super::notify::StallHook::from_env(&self.ctx.camera_id);
        loop {
            match self.ctx.commands.try_recv() {
                Ok(Command::Stop { ack }) => {
                    self.stop_source();
                    let _ = ack.send(());
                    return After::Idle;
                }
                Ok(Command::Shutdown) | Err(TryRecvError::Disconnected) => {
                    self.stop_source();
                    return After::Shutdown;
                }
                Ok(Command::Start { ack, .. }) => {
                    let _ = ack.send(Ok(()));
                }
                Ok(Command::Retap { taps, ack }) => self.retap(taps, ack),
                Err(TryRecvError::Empty) => {}
            }
            if let Some(h) = &stall {
                h.park_while_requested();
            }
            stats.progress.fetch_add(1, Relaxed);
            match self.ctx.source.next(self.ctx.frame_timeout) {
                Ok(frame) => {
                    let ready = self.ctx.clock.now();
                    let meta = frame.meta;
                    let lost = sequence_gap(previous, meta.sequence);
                    previous = Some(meta.sequence);
                    if lost > 0 {
                        stats.lost.fetch_add(lost, Relaxed);
                        let now = self.ctx.clock.now().0;
                        if let Some(n) = self.warn_drop.allow(now, WARN_INTERVAL_NS) {
                            warn!(sequence = meta.sequence, lost, suppressed = n, "camera lost frames (sequence gap)");
                        }
                    }
                    match self.publisher.publish(
                        &meta,
                        lost.min(u32::MAX as u64) as u32,
                        realtime.offset_ns,
                        frame.data,
                        ready,
                    ) {
                        Ok(header) => {
                            for tap in self.taps.iter() {
                                tap.frame(&header, frame.data);
                            }
                            if stats.frames.load(Relaxed) == 0 {
                                stats.first_capture_ns.store(meta.capture.0, Relaxed);
                            }
                            stats.frames.fetch_add(1, Relaxed);
                            stats.bytes.fetch_add(frame.data.len() as u64, Relaxed);
                            stats.last_sequence.store(meta.sequence, Relaxed);
                            stats.last_capture_ns.store(meta.capture.0, Relaxed);
                            if stats.state() == CameraState::Stalled {
                                stats.set_state(CameraState::Streaming);
                            }
                            trace!(sequence = meta.sequence, capture_ns = meta.capture.0, "published");
                        }
                        Err(e) => {
                            stats.publish_dropped.fetch_add(1, Relaxed);
                            if let Some(n) = self.warn_drop.allow(self.ctx.clock.now().0, WARN_INTERVAL_NS) {
                                warn!(sequence = meta.sequence, suppressed = n, "frame not published: {e}");
                            }
                        }
                    }
                }
                Err(SourceError::Timeout { waited_ms, .. }) => {
                    stats.timeouts.fetch_add(1, Relaxed);
                    stats.set_state(CameraState::Stalled);
                    if let Some(n) = self.warn_timeout.allow(self.ctx.clock.now().0, WARN_INTERVAL_NS) {
                        warn!(waited_ms, suppressed = n, "camera stopped delivering frames");
                    }
                }
                Err(SourceError::Corrupt { sequence, reason, .. }) => {
                    stats.corrupt.fetch_add(1, Relaxed);
                    let lost = sequence_gap(previous, sequence);
                    stats.lost.fetch_add(lost, Relaxed);
                    previous = Some(sequence);
                    if let Some(n) = self.warn_corrupt.allow(self.ctx.clock.now().0, WARN_INTERVAL_NS) {
                        warn!(sequence, suppressed = n, "corrupt frame skipped: {reason}");
                    }
                }
                Err(SourceError::EndOfStream { .. }) => {
                    info!("end of stream");
                    stats.set_state(CameraState::Ended);
                    return self.wait_for_stop();
                }
                Err(e @ SourceError::Disconnected { .. }) => {
                    let why = chain(&e);
                    stats.set_state(CameraState::Lost);
                    error!("{why}; the other cameras keep running, it is reopened when it returns");
                    stats.set_error(Some(why));
                    match self.reopen() {
                        Some(after) => return after,
                        None => previous = None,
                    }
                }
                Err(e) => {
                    let why = chain(&e);
                    stats.set_state(CameraState::Failed);
                    error!("capture failed: {why}");
                    stats.set_error(Some(why));
                    self.stop_source();
                    return self.wait_for_stop();
                }
            }
        }
    }

    fn stop_source(&mut self) {
        if let Err(e) = self.ctx.source.stop() {
            debug!("stopping the source: {e}");
        }
        let s = self.ctx.stats.state();
        if matches!(s, CameraState::Streaming | CameraState::Stalled | CameraState::Lost) {
            self.ctx.stats.set_state(CameraState::Idle);
        }
    }

    /// Waits (idle, responsive) until the daemon stops the run.
    fn wait_for_stop(&mut self) -> After {
        loop {
            match self.ctx.commands.recv_timeout(IDLE_TICK) {
                Ok(Command::Stop { ack }) => {
                    let _ = ack.send(());
                    return After::Idle;
                }
                Ok(Command::Start { ack, .. }) => {
                    let _ = ack.send(Ok(()));
                }
                Ok(Command::Retap { taps, ack }) => self.retap(taps, ack),
                Ok(Command::Shutdown) | Err(RecvTimeoutError::Disconnected) => {
                    return After::Shutdown;
                }
                Err(RecvTimeoutError::Timeout) => {
                    self.ctx.stats.progress.fetch_add(1, Relaxed);
                }
            }
        }
    }

    /// Tries to reopen a lost camera until it is back (`None`) or the run ends.
    fn reopen(&mut self) -> Option<After> {
        let _ = self.ctx.source.stop();
        loop {
            match self.ctx.commands.recv_timeout(REOPEN_INTERVAL) {
                Ok(Command::Stop { ack }) => {
                    self.ctx.stats.set_state(CameraState::Idle);
                    let _ = ack.send(());
                    return Some(After::Idle);
                }
                Ok(Command::Shutdown) | Err(RecvTimeoutError::Disconnected) => {
                    return Some(After::Shutdown);
                }
                Ok(Command::Start { ack, .. }) => {
                    let _ = ack.send(Ok(()));
                }
                Ok(Command::Retap { taps, ack }) => self.retap(taps, ack),
                Err(RecvTimeoutError::Timeout) => {}
            }
            self.ctx.stats.progress.fetch_add(1, Relaxed);
            let reopened = self.ctx.source.open().and_then(|_| self.ctx.source.start());
            match reopened {
                Ok(()) => {
                    self.ctx.stats.reopened.fetch_add(1, Relaxed);
                    self.ctx.stats.set_state(CameraState::Streaming);
                    self.ctx.stats.set_error(None);
                    info!("camera is back and streaming again");
                    return None;
                }
                Err(e) => debug!("camera still missing: {e}"),
            }
        }
    }
}
