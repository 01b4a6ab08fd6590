//! A subscriber that checks a camera stream as a client sees it: headers
//! decode, sequences have no gaps, timestamps strictly increase, payloads are
//! MJPEG of the advertised size, and the latency from publish to receive.
//! Used by `gaitctl demo`, the tests and the latency benchmark; one named
//! thread per camera (`mon-<id>`), each woken by the publisher's event, or
//! one polling thread for all of them ([`Wait::Spin`]).

use super::{CameraSubscriber, PublishError};
use gaitrig_core::source::mjpeg;
use serde::{Deserialize, Serialize};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::thread::JoinHandle;
use std::time::Duration;

/// What a monitor saw on one camera.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct StreamReport {
    /// Camera id.
    pub camera: String,
    /// Samples received.
    pub frames: u64,
    /// First and last sequence received.
    pub first_sequence: Option<u64>,
    /// Last sequence received.
    pub last_sequence: Option<u64>,
    /// Missing sequence numbers between first and last.
    pub sequence_gaps: u64,
    /// Frames whose capture timestamp did not increase.
    pub non_increasing_timestamps: u64,
    /// Headers that failed validation.
    pub bad_headers: u64,
    /// Payloads that are not complete JPEGs of the header's size.
    pub bad_payloads: u64,
    /// Frames the daemon itself reported lost (`lost_before`).
    pub reported_lost: u64,
    /// Publish-to-receive latencies, ns (only when recording latencies).
    #[serde(skip)]
    pub latencies_ns: Vec<u64>,
    /// Capture timestamps, ns (only when recording timestamps).
    #[serde(skip)]
    pub capture_ns: Vec<u64>,
    /// One payload, kept for decoding checks.
    #[serde(skip)]
    pub sample_payload: Option<Vec<u8>>,
}

/// Monitors several cameras until stopped.
#[derive(Debug)]
pub struct Monitor {
    stop: Arc<AtomicBool>,
    threads: Vec<JoinHandle<Result<Vec<StreamReport>, PublishError>>>,
}

/// What to keep besides the counters.
#[derive(Debug, Clone, Copy, Default)]
pub struct MonitorOptions {
    /// Keep every latency (preallocated for this many frames per camera).
    pub keep_latencies: Option<usize>,
    /// Keep every capture timestamp.
    pub keep_timestamps: bool,
    /// Subscriber buffer size.
    pub buffer: usize,
    /// How the monitor waits for samples.
    pub wait: Wait,
}

/// How a monitor waits for samples.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub enum Wait {
    /// One thread per camera (`mon-<id>`), each asleep on the publisher's
    /// event until a sample arrives. Costs no CPU while idle; the latency
    /// includes the kernel's wake-up of the thread.
    #[default]
    Event,
    /// One thread (`mon-spin`) that polls every camera's subscriber in turn
    /// and yields the CPU between empty rounds. It keeps a core busy, and
    /// takes the wake-up out of the latency: what a low-latency client on a
    /// dedicated core would do.
    Spin,
}

impl Monitor {
    /// Subscribes to each camera: on its own thread ([`Wait::Event`]), or all
    /// on one polling thread ([`Wait::Spin`]).
    pub fn start(
        prefix: &str,
        cameras: &[String],
        options: MonitorOptions,
        clock: gaitrig_core::clock::SharedClock,
    ) -> Result<Monitor, PublishError> {
        let stop = Arc::new(AtomicBool::new(false));
        let groups: Vec<Vec<String>> = match options.wait {
            Wait::Event => cameras.iter().map(|c| vec![c.clone()]).collect(),
            Wait::Spin => vec![cameras.to_vec()],
        };
        let mut threads = Vec::new();
        let (ready_tx, ready_rx) = crossbeam_channel::bounded(groups.len().max(1));
        for group in &groups {
            let name = match options.wait {
                Wait::Event => format!("mon-{}", group.first().map(String::as_str).unwrap_or_default()),
                Wait::Spin => "mon-spin".to_string(),
            };
            let (prefix, group, stop, clock, ready) =
                (prefix.to_string(), group.clone(), Arc::clone(&stop), clock.clone(), ready_tx.clone());
            let h = std::thread::Builder::new()
                .name(name)
                .spawn(move || watch(&prefix, &group, options, &stop, &*clock, ready))
                .map_err(|source| PublishError::Spawn { source, service: cameras.join(",") })?;
            threads.push(h);
        }
        for _ in &groups {
            match ready_rx.recv_timeout(Duration::from_secs(10)) {
                Ok(Ok(())) => {}
                Ok(Err(e)) => return Err(e),
                Err(_) => {
                    return Err(PublishError::Thread { what: "monitor thread did not start", service: prefix.into() });
                }
            }
        }
        Ok(Monitor { stop, threads })
    }

    /// Stops and returns the reports, in camera order.
    pub fn finish(self) -> Result<Vec<StreamReport>, PublishError> {
        self.stop.store(true, Ordering::Relaxed);
        let mut out = Vec::new();
        for t in self.threads {
            match t.join() {
                Ok(r) => out.extend(r?),
                Err(_) => {
                    return Err(PublishError::Thread { what: "monitor thread panicked", service: String::new() });
                }
            }
        }
        Ok(out)
    }
}

/// The checks of one camera's stream, fed one sample at a time.
struct Checker {
    report: StreamReport,
    last_ts: Option<u64>,
    options: MonitorOptions,
}

impl Checker {
    fn new(id: &str, options: MonitorOptions) -> Checker {
        let mut report = StreamReport { camera: id.to_string(), ..Default::default() };
        if let Some(n) = options.keep_latencies {
            report.latencies_ns.reserve(n);
            if options.keep_timestamps {
                report.capture_ns.reserve(n);
            }
        }
        Checker { report, last_ts: None, options }
    }

    /// `now` is read before anything else is done with the sample.
    fn sample(&mut self, now: u64, h: &super::FrameHeader, payload: &[u8]) {
        let r = &mut self.report;
        r.frames += 1;
        if h.validate().is_err() {
            r.bad_headers += 1;
            return;
        }
        if self.options.keep_latencies.is_some() {
            r.latencies_ns.push(now.saturating_sub(h.publish_mono_ns));
        }
        if self.options.keep_timestamps {
            r.capture_ns.push(h.capture_mono_ns);
        }
        if let Some(prev) = r.last_sequence {
            r.sequence_gaps += crate::daemon::stats::sequence_gap(Some(prev), h.sequence);
        } else {
            r.first_sequence = Some(h.sequence);
        }
        r.last_sequence = Some(h.sequence);
        if let Some(t) = self.last_ts
            && h.capture_mono_ns <= t
        {
            r.non_increasing_timestamps += 1;
        }
        self.last_ts = Some(h.capture_mono_ns);
        r.reported_lost += h.lost_before as u64;
        let ok = payload.len() == h.payload_len as usize
            && mjpeg::looks_complete(payload)
            && mjpeg::dimensions(payload) == Some((h.width, h.height));
        if !ok {
            r.bad_payloads += 1;
        }
        if r.sample_payload.is_none() {
            r.sample_payload = Some(payload.to_vec());
        }
    }

    /// Drains every sample waiting on `sub`; returns how many there were.
    fn drain(&mut self, sub: &CameraSubscriber, clock: &dyn gaitrig_core::clock::Clock) -> Result<usize, PublishError> {
        let mut n = 0;
        while let Some(sample) = sub.receive()? {
            let now = clock.now().0;
            self.sample(now, sample.user_header(), sample.payload());
            n += 1;
        }
        Ok(n)
    }
}

fn watch(
    prefix: &str,
    ids: &[String],
    options: MonitorOptions,
    stop: &AtomicBool,
    clock: &dyn gaitrig_core::clock::Clock,
    ready: crossbeam_channel::Sender<Result<(), PublishError>>,
) -> Result<Vec<StreamReport>, PublishError> {
    // A real-time client (the latency benchmark with --realtime) runs its
    // subscribers at the capture threads' priority; otherwise a no-op.
    let _ = crate::daemon::rt::promote_capture_thread(&format!("monitor {}", ids.join(",")));
    let setup = (|| {
        let node = super::node(&format!("monitor-{}-{}", ids.join("-"), std::process::id()))?;
        let subs = ids
            .iter()
            .map(|id| CameraSubscriber::open(&node, prefix, id, options.buffer.max(1)))
            .collect::<Result<Vec<_>, _>>()?;
        Ok::<_, PublishError>((node, subs))
    })();
    let (_node, subs) = match setup {
        Ok(v) => {
            let _ = ready.send(Ok(()));
            v
        }
        Err(e) => {
            // Reported once, to `Monitor::start`, which then fails.
            let _ = ready.send(Err(e));
            return Ok(Vec::new());
        }
    };
    let mut checkers: Vec<Checker> = ids.iter().map(|id| Checker::new(id, options)).collect();
    while !stop.load(Ordering::Relaxed) {
        match (options.wait, subs.as_slice(), checkers.as_mut_slice()) {
            (Wait::Event, [sub], [checker]) => {
                sub.wait(Duration::from_millis(50))?;
                checker.drain(sub, clock)?;
            }
            _ => {
                let mut got = 0;
                for (sub, checker) in subs.iter().zip(checkers.iter_mut()) {
                    got += checker.drain(sub, clock)?;
                }
                if got == 0 {
                    std::thread::yield_now();
                }
            }
        }
    }
    Ok(checkers.into_iter().map(|c| c.report).collect())
}
