//! The pool of workers: routing, the per-worker writer and reader threads,
//! restarts and the watchdog. See the parent module for the invariants.

use super::protocol::{self, Answer};
use super::worker::{self, Process};
use super::{BlazeposeConfig, Image, Mode, PoseError, PoseRequest, PoseResult, to_result};
use crossbeam_channel::{Receiver, RecvTimeoutError, Sender, bounded, never, select};
use gaitrig_core::clock::{MonoNs, SharedClock};
use std::collections::HashMap;
use std::io::{BufReader, BufWriter, Write};
use std::process::{Child, ChildStdout};
use std::sync::atomic::{AtomicBool, AtomicU64, AtomicUsize, Ordering};
use std::sync::{Arc, Mutex, MutexGuard};
use std::thread::JoinHandle;
use std::time::Duration;

type Reply = Sender<Result<PoseResult, PoseError>>;

struct Job {
    req: PoseRequest,
    reply: Reply,
}

struct Pending {
    id: u64,
    camera: String,
    frame: u64,
    reply: Reply,
    sent: MonoNs,
}

/// Something that happened to a worker.
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize)]
pub enum PoolEvent {
    /// The worker died and was started again (tracking restarts afresh).
    Restarted {
        /// Worker index.
        worker: usize,
        /// How it ended.
        reason: String,
    },
    /// Starting it again failed.
    RestartFailed {
        /// Worker index.
        worker: usize,
        /// The start-up error.
        error: String,
    },
    /// The worker died a second time (or could not restart) and is gone;
    /// its cameras moved to the other workers.
    Retired {
        /// Worker index.
        worker: usize,
        /// How it ended.
        reason: String,
    },
}

/// Counters of a pool.
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize)]
pub struct PoolStats {
    /// Workers started.
    pub workers: usize,
    /// Workers still serving.
    pub live: usize,
    /// Images answered (a person found or not).
    pub served: u64,
    /// Images the worker refused (corrupt, ...).
    pub refused: u64,
    /// Images lost in a worker that died.
    pub lost: u64,
    /// Restarts and retirements, in order.
    pub events: Vec<PoolEvent>,
}

struct Slot {
    tx: Sender<Job>,
    rx: Receiver<Job>,
    retired: AtomicBool,
    cameras: AtomicUsize,
    child: Mutex<Option<Child>>,
    inflight: AtomicUsize,
    busy_since: AtomicU64,
    kill_reason: Mutex<Option<String>>,
}

struct Inner {
    cfg: BlazeposeConfig,
    clock: SharedClock,
    slots: Vec<Slot>,
    any_tx: Sender<Job>,
    any_rx: Receiver<Job>,
    routes: Mutex<HashMap<String, usize>>,
    events: Mutex<Vec<PoolEvent>>,
    next_id: AtomicU64,
    live: AtomicUsize,
    served: AtomicU64,
    refused: AtomicU64,
    lost: AtomicU64,
    stop_rx: Receiver<()>,
}

fn lock<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    m.lock().unwrap_or_else(|p| p.into_inner())
}

/// A pool of BlazePose workers (see the module documentation).
pub struct BlazePose {
    inner: Arc<Inner>,
    stop_tx: Option<Sender<()>>,
    watchdog_stop: Option<Sender<()>>,
    threads: Vec<JoinHandle<()>>,
    watchdog: Option<JoinHandle<()>>,
}

impl std::fmt::Debug for BlazePose {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("BlazePose").field("workers", &self.inner.slots.len()).finish_non_exhaustive()
    }
}

/// The answer to one submitted image, to wait for.
#[derive(Debug)]
pub struct Ticket {
    camera: String,
    frame: u64,
    rx: Receiver<Result<PoseResult, PoseError>>,
}

impl Ticket {
    /// The camera of the request.
    pub fn camera(&self) -> &str {
        &self.camera
    }
    /// The frame of the request.
    pub fn frame(&self) -> u64 {
        self.frame
    }
    /// Waits for the answer.
    pub fn wait(self) -> Result<PoseResult, PoseError> {
        self.rx.recv().unwrap_or(Err(PoseError::Closed { camera: self.camera, frame: self.frame }))
    }
}

impl BlazePose {
    /// Starts the workers (in parallel) and waits for their handshakes. If
    /// any fails to start, the others are stopped and its error returned.
    pub fn start(cfg: BlazeposeConfig, clock: SharedClock) -> Result<BlazePose, PoseError> {
        cfg.options.validate()?;
        for (field, v) in
            [("workers", cfg.workers), ("queue_depth", cfg.queue_depth), ("pipeline_depth", cfg.pipeline_depth)]
        {
            if v == 0 {
                return Err(PoseError::Config { field, message: "must be at least 1".into() });
            }
        }
        let started: Vec<Result<Process, PoseError>> = std::thread::scope(|s| {
            let hs: Vec<_> = (0..cfg.workers)
                .map(|i| {
                    s.spawn({
                        let cfg = &cfg;
                        move || worker::start(cfg, i)
                    })
                })
                .collect();
            hs.into_iter()
                .enumerate()
                .map(|(i, h)| {
                    h.join().unwrap_or_else(|_| {
                        Err(PoseError::Spawn {
                            python: cfg.python.clone(),
                            source: std::io::Error::other(format!("starting worker {i} panicked")),
                        })
                    })
                })
                .collect()
        });
        if started.iter().any(Result::is_err) {
            let mut first = None;
            for r in started {
                match r {
                    Ok(mut p) => {
                        let _ = p.child.kill();
                        let _ = p.reap();
                    }
                    Err(e) => {
                        first.get_or_insert(e);
                    }
                }
            }
            return Err(
                first.unwrap_or_else(|| PoseError::Config { field: "workers", message: "no worker started".into() })
            );
        }
        let (stop_tx, stop_rx) = bounded::<()>(0);
        let (any_tx, any_rx) = bounded(cfg.workers * cfg.queue_depth);
        let slots = (0..cfg.workers)
            .map(|_| {
                let (tx, rx) = bounded(cfg.queue_depth);
                Slot {
                    tx,
                    rx,
                    retired: AtomicBool::new(false),
                    cameras: AtomicUsize::new(0),
                    child: Mutex::new(None),
                    inflight: AtomicUsize::new(0),
                    busy_since: AtomicU64::new(0),
                    kill_reason: Mutex::new(None),
                }
            })
            .collect();
        let inner = Arc::new(Inner {
            live: AtomicUsize::new(cfg.workers),
            cfg,
            clock,
            slots,
            any_tx,
            any_rx,
            routes: Mutex::new(HashMap::new()),
            events: Mutex::new(Vec::new()),
            next_id: AtomicU64::new(1),
            served: AtomicU64::new(0),
            refused: AtomicU64::new(0),
            lost: AtomicU64::new(0),
            stop_rx,
        });
        let mut threads = Vec::new();
        let mut spawn_error = None;
        for (i, p) in started.into_iter().flatten().enumerate() {
            let inner2 = inner.clone();
            match std::thread::Builder::new().name(format!("pose-w{i}")).spawn(move || slot_main(inner2, i, p)) {
                Ok(h) => threads.push(h),
                Err(source) => spawn_error = Some(PoseError::Spawn { python: inner.cfg.python.clone(), source }),
            }
        }
        let (watchdog_stop, wd_rx) = bounded::<()>(0);
        let inner2 = inner.clone();
        let watchdog =
            std::thread::Builder::new().name("pose-watchdog".into()).spawn(move || watchdog_main(inner2, wd_rx));
        let pool =
            BlazePose { inner, stop_tx: Some(stop_tx), watchdog_stop: Some(watchdog_stop), threads, watchdog: None };
        let mut pool = pool;
        match (watchdog, spawn_error) {
            (Ok(h), None) => {
                pool.watchdog = Some(h);
                Ok(pool)
            }
            (Ok(h), Some(e)) => {
                pool.watchdog = Some(h);
                pool.stop();
                Err(e)
            }
            (Err(source), _) => {
                pool.stop();
                Err(PoseError::Spawn { python: pool.inner.cfg.python.clone(), source })
            }
        }
    }

    /// Queues one image (blocks while the queue is full) and returns the
    /// ticket to wait on. Errors arrive through the ticket.
    pub fn submit(&self, req: PoseRequest) -> Ticket {
        let (tx, rx) = bounded(1);
        let ticket = Ticket { camera: req.camera.clone(), frame: req.frame, rx };
        self.inner.dispatch(Job { req, reply: tx });
        ticket
    }

    /// One image, waited for.
    pub fn detect(&self, req: PoseRequest) -> Result<PoseResult, PoseError> {
        self.submit(req).wait()
    }

    /// Several images (e.g. one frameset), in parallel over the workers;
    /// the results in request order.
    pub fn detect_all(&self, reqs: impl IntoIterator<Item = PoseRequest>) -> Vec<Result<PoseResult, PoseError>> {
        let tickets: Vec<Ticket> = reqs.into_iter().map(|r| self.submit(r)).collect();
        tickets.into_iter().map(Ticket::wait).collect()
    }

    /// The workers' process ids (0 for a retired one), for diagnostics.
    pub fn worker_pids(&self) -> Vec<u32> {
        self.inner.slots.iter().map(|s| lock(&s.child).as_ref().map_or(0, Child::id)).collect()
    }

    /// The counters so far.
    pub fn stats(&self) -> PoolStats {
        self.inner.stats()
    }

    /// Answers what was submitted, stops the workers and returns the counters.
    pub fn shutdown(mut self) -> PoolStats {
        self.stop();
        self.inner.stats()
    }

    fn stop(&mut self) {
        self.stop_tx.take();
        for t in self.threads.drain(..) {
            let _ = t.join();
        }
        self.watchdog_stop.take();
        if let Some(w) = self.watchdog.take() {
            let _ = w.join();
        }
    }
}

impl Drop for BlazePose {
    fn drop(&mut self) {
        self.stop();
    }
}

impl Inner {
    fn stats(&self) -> PoolStats {
        PoolStats {
            workers: self.slots.len(),
            live: self.live.load(Ordering::SeqCst),
            served: self.served.load(Ordering::Relaxed),
            refused: self.refused.load(Ordering::Relaxed),
            lost: self.lost.load(Ordering::Relaxed),
            events: lock(&self.events).clone(),
        }
    }

    fn event(&self, e: PoolEvent) {
        tracing::warn!("BlazePose: {e:?}");
        lock(&self.events).push(e);
    }

    fn fail_no_workers(job: Job) {
        let _ = job.reply.send(Err(PoseError::NoWorkers { camera: job.req.camera, frame: job.req.frame }));
    }

    /// The live worker of a camera (tracking mode), assigned on first use
    /// to the live worker with the fewest cameras.
    fn route(&self, camera: &str) -> Option<usize> {
        let mut routes = lock(&self.routes);
        if let Some(&i) = routes.get(camera)
            && !self.slots[i].retired.load(Ordering::SeqCst)
        {
            return Some(i);
        }
        let i = (0..self.slots.len())
            .filter(|&i| !self.slots[i].retired.load(Ordering::SeqCst))
            .min_by_key(|&i| self.slots[i].cameras.load(Ordering::Relaxed))?;
        self.slots[i].cameras.fetch_add(1, Ordering::Relaxed);
        routes.insert(camera.to_string(), i);
        Some(i)
    }

    fn dispatch(&self, job: Job) {
        if self.live.load(Ordering::SeqCst) == 0 {
            return Inner::fail_no_workers(job);
        }
        if self.cfg.options.mode == Mode::Static {
            let _ = self.any_tx.send(job);
            if self.live.load(Ordering::SeqCst) == 0 {
                self.any_rx.try_iter().for_each(Inner::fail_no_workers);
            }
            return;
        }
        let Some(i) = self.route(&job.req.camera) else {
            return Inner::fail_no_workers(job);
        };
        let _ = self.slots[i].tx.send(job);
        if self.slots[i].retired.load(Ordering::SeqCst) {
            // Lost a race with the retirement: move its queue on.
            let moved: Vec<Job> = self.slots[i].rx.try_iter().collect();
            moved.into_iter().for_each(|j| self.dispatch(j));
        }
    }

    fn request_header(&self, id: u64, req: &PoseRequest) -> Vec<u8> {
        let o = &self.cfg.options;
        let raw = matches!(req.image, Image::Rgb8 { .. });
        let stream = if o.mode == Mode::Static { "static" } else { req.camera.as_str() };
        let mut h = serde_json::json!({ "op": "pose", "id": id, "stream": stream, "options": o.to_json(raw) });
        match &req.image {
            Image::Jpeg(_) => h["format"] = "jpeg".into(),
            Image::Rgb8 { width, height, .. } => {
                h["format"] = "rgb8".into();
                h["width"] = (*width).into();
                h["height"] = (*height).into();
            }
        }
        if o.mode == Mode::Tracking
            && let Some(ts) = req.timestamp_us
        {
            h["timestamp_us"] = ts.into();
        }
        h.to_string().into_bytes()
    }
}

fn slot_main(inner: Arc<Inner>, i: usize, mut proc: Process) {
    let mut restarted = false;
    let mut carry = None;
    loop {
        let (died, left) = serve(&inner, i, proc, carry);
        carry = left;
        let Some(reason) = died else { return };
        if !restarted {
            restarted = true;
            inner.event(PoolEvent::Restarted { worker: i, reason: reason.clone() });
            match worker::start(&inner.cfg, i) {
                Ok(p) => {
                    proc = p;
                    continue;
                }
                Err(e) => inner.event(PoolEvent::RestartFailed { worker: i, error: e.to_string() }),
            }
        }
        retire(&inner, i, reason);
        if let Some(j) = carry {
            inner.dispatch(j);
        }
        return;
    }
}

fn retire(inner: &Inner, i: usize, reason: String) {
    let slot = &inner.slots[i];
    slot.retired.store(true, Ordering::SeqCst);
    let left = inner.live.fetch_sub(1, Ordering::SeqCst) - 1;
    inner.event(PoolEvent::Retired { worker: i, reason });
    lock(&inner.routes).retain(|_, s| *s != i);
    let moved: Vec<Job> = slot.rx.try_iter().collect();
    moved.into_iter().for_each(|j| inner.dispatch(j));
    if left == 0 {
        inner.any_rx.try_iter().for_each(Inner::fail_no_workers);
    }
}

/// Serves requests with one process until it dies (`Some(reason)`) or the
/// pool stops (`None`). `carry` is a job taken but not yet written; a job
/// taken but not written when the process died is handed back.
fn serve(inner: &Arc<Inner>, i: usize, proc: Process, mut carry: Option<Job>) -> (Option<String>, Option<Job>) {
    let slot = &inner.slots[i];
    let Process { child, stdin, stdout, stderr, stderr_thread, .. } = proc;
    *lock(&slot.child) = Some(child);
    *lock(&slot.kill_reason) = None;
    let depth = inner.cfg.pipeline_depth;
    let (inflight_tx, inflight_rx) = bounded::<Pending>(depth);
    // One token per request that may be in flight; the reader returns them.
    let (tokens_tx, tokens_rx) = bounded::<()>(depth);
    for _ in 0..depth {
        let _ = tokens_tx.try_send(());
    }
    let (dead_tx, dead_rx) = bounded::<String>(1);
    let reader = {
        let (inner, inflight_rx) = (inner.clone(), inflight_rx.clone());
        std::thread::Builder::new().name(format!("pose-w{i}-rx")).spawn(move || {
            let reason = reader_main(&inner, i, stdout, &inflight_rx, &tokens_tx);
            let _ = dead_tx.send(reason);
        })
    };
    let never_jobs = never::<Job>();
    let shared = if inner.cfg.options.mode == Mode::Static { &inner.any_rx } else { &never_jobs };
    let mut w = BufWriter::with_capacity(1 << 16, stdin);
    let mut stopping = false;
    let died: Option<String> = loop {
        if let Err(e) = &reader {
            break Some(format!("cannot start its reader thread: {e}"));
        }
        let job = if let Some(j) = carry.take() {
            j
        } else if stopping {
            match slot.rx.try_recv().or_else(|_| shared.try_recv()) {
                Ok(j) => j,
                Err(_) => break None,
            }
        } else {
            select! {
                recv(slot.rx) -> j => match j { Ok(j) => j, Err(_) => continue },
                recv(shared) -> j => match j { Ok(j) => j, Err(_) => continue },
                recv(dead_rx) -> r => break Some(r.unwrap_or_else(|_| "its reader ended".into())),
                recv(inner.stop_rx) -> _ => { stopping = true; continue; }
            }
        };
        // Wait for room in the pipeline, or for the worker's death (then
        // the job was not written and goes to the next process).
        select! {
            recv(tokens_rx) -> _ => {},
            recv(dead_rx) -> r => {
                carry = Some(job);
                break Some(r.unwrap_or_else(|_| "its reader ended".into()));
            }
        }
        let id = inner.next_id.fetch_add(1, Ordering::Relaxed);
        let header = inner.request_header(id, &job.req);
        let Job { req, reply } = job;
        let pending = Pending { id, camera: req.camera.clone(), frame: req.frame, reply, sent: inner.clock.now() };
        if let Err(e) = inflight_tx.try_send(pending) {
            let p = e.into_inner();
            let _ = p.reply.send(Err(PoseError::WorkerDied {
                camera: p.camera,
                frame: p.frame,
                worker: i,
                reason: "its in-flight queue overflowed".into(),
            }));
            break Some("its in-flight queue overflowed".into());
        }
        if slot.inflight.fetch_add(1, Ordering::SeqCst) == 0 {
            slot.busy_since.store(inner.clock.now().0, Ordering::SeqCst);
        }
        let payload: &[u8] = match &req.image {
            Image::Jpeg(b) => b,
            Image::Rgb8 { data, .. } => data,
        };
        let written = protocol::write_frame(&mut w, &header, payload).and_then(|_| w.flush().map_err(Into::into));
        if let Err(e) = written {
            break Some(format!("writing to it failed: {e}"));
        }
    };
    // Close its input: a stopping worker answers what it has and exits.
    drop(w);
    if died.is_some()
        && let Some(c) = lock(&slot.child).as_mut()
    {
        let _ = c.kill();
    }
    if let Ok(r) = reader {
        let _ = r.join();
    }
    let child = lock(&slot.child).take();
    let status = child.map(|mut c| c.wait().map_or_else(|e| format!("wait failed: {e}"), |s| s.to_string()));
    if let Some(t) = stderr_thread {
        let _ = t.join();
    }
    let died = died.map(|r| {
        let r = lock(&slot.kill_reason).take().unwrap_or(r);
        let tail = stderr.last(3);
        let mut s = format!("{r}; {}", status.unwrap_or_else(|| "no process".into()));
        if !tail.is_empty() {
            s.push_str("; stderr: ");
            s.push_str(&tail);
        }
        s
    });
    let reason = died.clone().unwrap_or_else(|| "the pool stopped".into());
    for p in inflight_rx.try_iter() {
        inner.lost.fetch_add(1, Ordering::Relaxed);
        let _ = p.reply.send(Err(PoseError::WorkerDied {
            camera: p.camera,
            frame: p.frame,
            worker: i,
            reason: reason.clone(),
        }));
    }
    slot.inflight.store(0, Ordering::SeqCst);
    slot.busy_since.store(0, Ordering::SeqCst);
    (died, carry)
}

fn reader_main(
    inner: &Inner,
    i: usize,
    mut stdout: BufReader<ChildStdout>,
    inflight: &Receiver<Pending>,
    tokens: &Sender<()>,
) -> String {
    let slot = &inner.slots[i];
    loop {
        let (header, payload) = match protocol::read_frame(&mut stdout) {
            Ok(Some(f)) => f,
            Ok(None) => return "it closed its output".into(),
            Err(e) => return format!("reading its output: {e}"),
        };
        let Ok(p) = inflight.try_recv() else {
            return "it sent a response to no request".into();
        };
        let now = inner.clock.now();
        let left = slot.inflight.fetch_sub(1, Ordering::SeqCst).saturating_sub(1);
        slot.busy_since.store(if left > 0 { now.0 } else { 0 }, Ordering::SeqCst);
        let (res, broken) = match protocol::classify(header, p.id) {
            Ok(Answer::Pose(r)) => (to_result(*r, &payload, &p.camera, p.frame, i, now.since(p.sent)), None),
            Ok(Answer::Refused(message)) => {
                (Err(PoseError::Refused { camera: p.camera.clone(), frame: p.frame, message }), None)
            }
            Ok(Answer::Other(_)) => {
                let why = "it answered a pose request with another op".to_string();
                (
                    Err(PoseError::Protocol { worker: i, source: protocol::ProtocolError::Response(why.clone()) }),
                    Some(why),
                )
            }
            Err(source) => {
                let why = source.to_string();
                (Err(PoseError::Protocol { worker: i, source }), Some(why))
            }
        };
        match &res {
            Ok(_) => inner.served.fetch_add(1, Ordering::Relaxed),
            Err(PoseError::Refused { .. }) => inner.refused.fetch_add(1, Ordering::Relaxed),
            Err(_) => inner.lost.fetch_add(1, Ordering::Relaxed),
        };
        let _ = p.reply.send(res);
        let _ = tokens.try_send(());
        if let Some(why) = broken {
            return why;
        }
    }
}

fn watchdog_main(inner: Arc<Inner>, stop: Receiver<()>) {
    let limit = inner.cfg.request_timeout.as_nanos().min(u64::MAX as u128) as u64;
    loop {
        match stop.recv_timeout(Duration::from_millis(200)) {
            Err(RecvTimeoutError::Timeout) => {}
            _ => return,
        }
        let now = inner.clock.now();
        for (i, s) in inner.slots.iter().enumerate() {
            let since = s.busy_since.load(Ordering::SeqCst);
            if s.inflight.load(Ordering::SeqCst) > 0 && since > 0 && now.since(MonoNs(since)) > limit {
                let mut child = lock(&s.child);
                if let Some(c) = child.as_mut() {
                    *lock(&s.kill_reason) =
                        Some(format!("no answer within {} s, killed", inner.cfg.request_timeout.as_secs_f64()));
                    tracing::warn!(
                        worker = i,
                        "BlazePose worker answered nothing for {} s: killing it",
                        limit / 1_000_000_000
                    );
                    let _ = c.kill();
                    s.busy_since.store(0, Ordering::SeqCst);
                }
            }
        }
    }
}
