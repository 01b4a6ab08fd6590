//! The trigger box: a small microcontroller on a serial line that fires the
//! sync flash LED, answers pings with its own clock, and reports edges on
//! its inputs (treadmill, force plates, another mocap system).
//!
//! # Line protocol, version 1
//! ASCII lines ending in `\n` (a `\r` before it is ignored), at most 120
//! bytes, default 115200 baud 8N1, no flow control. Device timestamps are
//! microseconds of the box's free-running counter (u64, never wraps in
//! practice); the box's crystal may be off by up to about 100 ppm.
//!
//! | direction | line | meaning |
//! |-----------|------|---------|
//! | host → box | `HELLO` | identify |
//! | box → host | `HELLO gaittrig <version> <name>` | protocol version and device name |
//! | host → box | `PING <n>` | clock probe, `n` a u32 chosen by the host |
//! | box → host | `PONG <n> <t_us>` | box time when it handled `PING n` |
//! | host → box | `FLASH <n> <duration_us>` | switch the LED on now, for `duration_us` (1..=1000000) |
//! | box → host | `FLASH <n> <t_us>` | box time the LED went on |
//! | box → host | `EDGE <input> <R\|F> <t_us>` | input `input` (0..=15) rose/fell at box time `t_us` (latched in the interrupt) |
//! | box → host | `ERR <text>` | a command was not understood |
//!
//! The same table is in `firmware-config/trigger.toml`, with the box's settings.
//!
//! # Clock mapping
//! The host pings every `ping_interval_ms` and keeps `(sent, t_us,
//! received)` for each answer. [`DeviceClockMap`] fits rig time =
//! `a + b * t_us` to the round-trip midpoints, weighted by round trip (the
//! midpoint's error is at most half of it), without the slowest half, and
//! with a prior of a crystal within about 100 ppm, so a 50 ppm drift of the box's crystal is followed and an
//! edge's box timestamp maps to the rig clock to well under a millisecond.
//!
//! ```
//! use gaitrig_core::clock::MonoNs;
//! use gaitrig_capture::sync::trigger::{parse_device_line, DeviceClockMap, DeviceLine, PingSample};
//! assert_eq!(parse_device_line("EDGE 2 R 1234").unwrap(), DeviceLine::Edge { input: 2, rising: true, t_us: 1234 });
//! let mut map = DeviceClockMap::new(64);
//! // A box whose clock runs 50 ppm fast and started 7 s before the rig clock's origin.
//! let dev = |rig_ns: u64| ((rig_ns as f64 + 7e9) * (1.0 + 50e-6) / 1e3) as u64;
//! for k in 0..50u64 {
//!     let sent = 1_000_000_000 + k * 200_000_000;
//!     map.push(PingSample { sent: MonoNs(sent), t_us: dev(sent + 150_000), received: MonoNs(sent + 300_000) });
//! }
//! let edge_ns = 9_500_000_000u64;
//! let rig = map.to_rig(dev(edge_ns)).unwrap();
//! assert!((rig.0 as i64 - edge_ns as i64).abs() < 10_000);
//! ```

use super::SyncError;
use gaitrig_core::clock::{LineFit, MonoNs, RealtimeMapping, SharedClock};
use iceoryx2::prelude::ZeroCopySend;
use std::collections::{BTreeMap, VecDeque};
use std::io::{Read, Write};
use std::os::fd::AsFd;
use std::path::Path;
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::Duration;

pub use gaitrig_core::config::trigger::{MAX_INPUTS, MAX_LINE, PROTOCOL_VERSION, SUPPORTED_BAUDS, TriggerSettings};

/// A line the box sent.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum DeviceLine {
    /// Answer to `HELLO`.
    Hello {
        /// Protocol version.
        version: u32,
        /// Device name.
        name: String,
    },
    /// Answer to `PING n`.
    Pong {
        /// The host's ping number.
        n: u32,
        /// Box time, µs.
        t_us: u64,
    },
    /// The LED went on.
    Flash {
        /// The host's flash number.
        n: u32,
        /// Box time, µs.
        t_us: u64,
    },
    /// An input edge.
    Edge {
        /// Input number.
        input: u16,
        /// Rising (true) or falling.
        rising: bool,
        /// Box time, µs.
        t_us: u64,
    },
    /// The box did not understand a command.
    Err(String),
}

fn field<T: std::str::FromStr>(parts: &[&str], i: usize, line: &str, what: &'static str) -> Result<T, SyncError> {
    parts
        .get(i)
        .and_then(|s| s.parse().ok())
        .ok_or_else(|| SyncError::Protocol { line: line.to_string(), message: format!("bad or missing {what}") })
}

/// Parses one line from the box (without its newline).
pub fn parse_device_line(line: &str) -> Result<DeviceLine, SyncError> {
    let line = line.trim_end_matches('\r');
    let parts: Vec<&str> = line.split_ascii_whitespace().collect();
    let bad = |message: &str| SyncError::Protocol { line: line.to_string(), message: message.to_string() };
    match parts.first().copied() {
        Some("HELLO") => {
            if parts.get(1) != Some(&"gaittrig") {
                return Err(bad("not a gaittrig device"));
            }
            Ok(DeviceLine::Hello { version: field(&parts, 2, line, "version")?, name: parts[3..].join(" ") })
        }
        Some("PONG") if parts.len() == 3 => {
            Ok(DeviceLine::Pong { n: field(&parts, 1, line, "ping number")?, t_us: field(&parts, 2, line, "time")? })
        }
        Some("FLASH") if parts.len() == 3 => {
            Ok(DeviceLine::Flash { n: field(&parts, 1, line, "flash number")?, t_us: field(&parts, 2, line, "time")? })
        }
        Some("EDGE") if parts.len() == 4 => {
            let input: u16 = field(&parts, 1, line, "input")?;
            if input >= MAX_INPUTS {
                return Err(bad("input out of range"));
            }
            let rising = match parts[2] {
                "R" => true,
                "F" => false,
                _ => return Err(bad("edge must be R or F")),
            };
            Ok(DeviceLine::Edge { input, rising, t_us: field(&parts, 3, line, "time")? })
        }
        Some("ERR") => Ok(DeviceLine::Err(parts[1..].join(" "))),
        _ => Err(bad("unknown line")),
    }
}

/// One answered ping.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct PingSample {
    /// When the host sent `PING`.
    pub sent: MonoNs,
    /// The box's time in the `PONG`.
    pub t_us: u64,
    /// When the host read the `PONG`.
    pub received: MonoNs,
}

impl PingSample {
    fn rtt(&self) -> u64 {
        self.received.since(self.sent)
    }
}

/// Maps box time (µs) to the rig clock; see the module docs.
#[derive(Debug, Clone)]
pub struct DeviceClockMap {
    capacity: usize,
    samples: VecDeque<PingSample>,
    fit: Option<LineFit>,
}

impl DeviceClockMap {
    /// Keeps the last `capacity` pings.
    pub fn new(capacity: usize) -> DeviceClockMap {
        DeviceClockMap { capacity: capacity.max(2), samples: VecDeque::with_capacity(capacity.max(2)), fit: None }
    }

    /// Adds a ping and refits.
    pub fn push(&mut self, s: PingSample) {
        if s.received < s.sent {
            return;
        }
        if self.samples.len() == self.capacity {
            self.samples.pop_front();
        }
        self.samples.push_back(s);
        self.refit();
    }

    fn refit(&mut self) {
        // Each ping brackets the box's time stamp between `sent` and
        // `received`: its midpoint is off by at most half the round trip, so
        // weight pings by 1 / sigma^2 with sigma = rtt / 2 + 50 µs, and drop
        // the slowest half (stalls). The slope has a prior: a crystal within
        // about 100 ppm of nominal (1000 ns per µs), which keeps a short,
        // noisy history from extrapolating a wild slope.
        let mut rtts: Vec<u64> = self.samples.iter().map(PingSample::rtt).collect();
        if rtts.is_empty() {
            return;
        }
        rtts.sort_unstable();
        let limit = rtts[rtts.len() / 2].max(rtts[0] * 2 + 100_000);
        let Some(first) = self.samples.front() else {
            return;
        };
        let (x_ref, y_ref) = (first.t_us as f64, first.sent.0 as f64 + first.rtt() as f64 / 2.0);
        let pts: Vec<(f64, f64, f64)> = self
            .samples
            .iter()
            .filter(|s| s.rtt() <= limit)
            .map(|s| {
                let sigma = s.rtt() as f64 / 2.0 + 50_000.0;
                (s.t_us as f64 - x_ref, s.sent.0 as f64 + s.rtt() as f64 / 2.0 - y_ref, 1.0 / (sigma * sigma))
            })
            .collect();
        let sw: f64 = pts.iter().map(|p| p.2).sum();
        if sw <= 0.0 {
            return;
        }
        let mx = pts.iter().map(|p| p.2 * p.0).sum::<f64>() / sw;
        let my = pts.iter().map(|p| p.2 * p.1).sum::<f64>() / sw;
        let sxx: f64 = pts.iter().map(|p| p.2 * (p.0 - mx) * (p.0 - mx)).sum();
        let sxy: f64 = pts.iter().map(|p| p.2 * (p.0 - mx) * (p.1 - my)).sum();
        const PRIOR_SLOPE: f64 = 1000.0;
        const PRIOR_SIGMA: f64 = 0.1; // 100 ppm of 1000 ns/µs
        let prior_w = 1.0 / (PRIOR_SIGMA * PRIOR_SIGMA);
        let slope = (sxy + prior_w * PRIOR_SLOPE) / (sxx + prior_w);
        let a = my - slope * mx;
        let n = pts.len() as f64;
        let rms = (pts.iter().map(|p| (p.1 - a - slope * p.0).powi(2)).sum::<f64>() / n).sqrt();
        self.fit = Some(LineFit {
            x_ref,
            y_ref,
            a,
            slope,
            inliers: pts.len(),
            outliers: self.samples.len() - pts.len(),
            residual_rms: rms,
        });
    }

    /// Pings kept.
    pub fn len(&self) -> usize {
        self.samples.len()
    }

    /// True before the first ping.
    pub fn is_empty(&self) -> bool {
        self.samples.is_empty()
    }

    /// The box's clock rate against the rig clock, ppm (positive: box runs fast).
    pub fn drift_ppm(&self) -> Option<f64> {
        self.fit.map(|f| (1000.0 / f.slope - 1.0) * 1e6)
    }

    /// RMS residual of the fit, ns.
    pub fn residual_ns(&self) -> Option<f64> {
        self.fit.map(|f| f.residual_rms)
    }

    /// The rig time of a box timestamp (`None` before the first ping).
    pub fn to_rig(&self, t_us: u64) -> Option<MonoNs> {
        self.fit.map(|f| MonoNs(f.eval(t_us as f64).max(0.0).round() as u64))
    }
}

/// The trigger event record's magic ("GRTE").
pub const TRIGGER_MAGIC: u32 = u32::from_le_bytes(*b"GRTE");
/// The trigger event record's version.
pub const TRIGGER_VERSION: u16 = 1;

/// An input edge on the rig clock, as published on `<prefix>/trigger`
/// (iceoryx2 type name `gaitrig::TriggerEvent`) and recorded.
///
/// | offset | type | field | meaning |
/// |-------:|------|-------|---------|
/// | 0  | u32 | `magic` | [`TRIGGER_MAGIC`] |
/// | 4  | u16 | `version` | [`TRIGGER_VERSION`] (1) |
/// | 6  | u16 | `input` | input number (0..16) |
/// | 8  | u32 | `rising` | 1 rising, 0 falling |
/// | 12 | u32 | `map_residual_ns` | RMS residual of the box clock fit when mapped, ns |
/// | 16 | u64 | `device_us` | the box's timestamp, µs |
/// | 24 | u64 | `rig_mono_ns` | the edge on the rig clock, CLOCK_MONOTONIC ns |
/// | 32 | i64 | `rig_realtime_ns` | the same on CLOCK_REALTIME |
/// | 40 | u64 | `sequence` | event counter since the box was opened; a gap means lost events |
///
/// 48 bytes, alignment 8. Fields are only ever added at the end, with a new version.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ZeroCopySend)]
#[type_name("gaitrig::TriggerEvent")]
#[repr(C)]
pub struct TriggerEvent {
    /// [`TRIGGER_MAGIC`].
    pub magic: u32,
    /// [`TRIGGER_VERSION`].
    pub version: u16,
    /// Input number.
    pub input: u16,
    /// 1 rising, 0 falling.
    pub rising: u32,
    /// Fit residual, ns.
    pub map_residual_ns: u32,
    /// Box time, µs.
    pub device_us: u64,
    /// Rig time, CLOCK_MONOTONIC ns.
    pub rig_mono_ns: u64,
    /// Rig time, CLOCK_REALTIME ns.
    pub rig_realtime_ns: i64,
    /// Event counter.
    pub sequence: u64,
}

/// Where trigger events go (iceoryx2, the recorder, a channel in tests).
pub trait TriggerSink {
    /// Takes one event.
    fn event(&mut self, ev: &TriggerEvent) -> Result<(), SyncError>;
}

impl TriggerSink for crossbeam_channel::Sender<TriggerEvent> {
    fn event(&mut self, ev: &TriggerEvent) -> Result<(), SyncError> {
        self.try_send(*ev).map_err(|e| SyncError::Publish { service: "channel".into(), source: Box::new(e) })
    }
}

/// Makes the event sink on the `trigger` thread (iceoryx2 ports must be
/// created on the thread that uses them).
pub type TriggerSinkFactory = Box<dyn FnOnce() -> Result<Box<dyn TriggerSink>, SyncError> + Send>;

/// A factory handing over an existing (sendable) sink.
pub fn trigger_sink_of<S: TriggerSink + Send + 'static>(sink: S) -> TriggerSinkFactory {
    Box::new(move || Ok(Box::new(sink) as Box<dyn TriggerSink>))
}

/// A flash the box confirmed.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct FlashReport {
    /// The flash number.
    pub n: u32,
    /// Box time the LED went on, µs.
    pub t_us: u64,
    /// The same on the rig clock.
    pub rig: MonoNs,
}

fn baud_rate(baud: u32) -> Option<nix::sys::termios::BaudRate> {
    use nix::sys::termios::BaudRate as B;
    Some(match baud {
        9600 => B::B9600,
        19200 => B::B19200,
        38400 => B::B38400,
        57600 => B::B57600,
        115_200 => B::B115200,
        230_400 => B::B230400,
        460_800 => B::B460800,
        921_600 => B::B921600,
        _ => return None,
    })
}

/// Puts a tty into raw mode at `baud`.
pub fn configure_tty(fd: impl AsFd, baud: u32, path: &Path) -> Result<(), SyncError> {
    use nix::sys::termios;
    let io = |e: nix::Error| SyncError::SerialIo { what: "configure", source: Box::new(e), path: path.to_path_buf() };
    let rate = baud_rate(baud).ok_or_else(|| SyncError::Serial {
        message: format!("unsupported baud rate {baud}"),
        path: path.to_path_buf(),
    })?;
    let mut t = termios::tcgetattr(&fd).map_err(io)?;
    termios::cfmakeraw(&mut t);
    termios::cfsetspeed(&mut t, rate).map_err(io)?;
    t.control_flags |= termios::ControlFlags::CLOCAL | termios::ControlFlags::CREAD;
    termios::tcsetattr(&fd, termios::SetArg::TCSANOW, &t).map_err(io)?;
    Ok(())
}

/// Splits a byte stream into lines of at most [`MAX_LINE`] bytes; longer
/// lines are dropped whole (counted).
#[derive(Debug, Default)]
pub struct LineBuffer {
    buf: Vec<u8>,
    overlong: bool,
    /// Lines dropped for being too long.
    pub dropped: u64,
}

impl LineBuffer {
    /// Feeds bytes; calls `line` for each complete line.
    pub fn feed(&mut self, bytes: &[u8], line: &mut dyn FnMut(&str)) {
        for &b in bytes {
            if b == b'\n' {
                if self.overlong {
                    self.dropped += 1;
                } else {
                    line(&String::from_utf8_lossy(&self.buf));
                }
                self.buf.clear();
                self.overlong = false;
            } else if self.buf.len() >= MAX_LINE {
                self.overlong = true;
            } else {
                self.buf.push(b);
            }
        }
    }
}

/// Sees every input edge and every flash as it happens (the recorder, for a
/// recording run). Called on the `trigger` thread (edges) or the flashing
/// thread; must not block.
pub trait TriggerObserver: Send + Sync + std::fmt::Debug {
    /// An input edge, on the rig clock.
    fn edge(&self, ev: &TriggerEvent);
    /// A flash the box confirmed, `duration_us` long.
    fn flash(&self, _flash: &FlashReport, _duration_us: u32) {}
}

struct Shared {
    observer: Option<Arc<dyn TriggerObserver>>,
    map: DeviceClockMap,
    events: VecDeque<TriggerEvent>,
    pending_pings: BTreeMap<u32, MonoNs>,
    flashes: VecDeque<FlashReport>,
    protocol_errors: u64,
    /// Edges that came before the first ping answer (no clock map yet):
    /// dropped, as they cannot be put on the rig clock.
    unmapped_edges: u64,
    events_total: u64,
}

/// Events the box object keeps for recording (oldest dropped).
pub const EVENTS_KEPT: usize = 4096;

/// An open trigger box, with its reader thread `trigger`.
pub struct TriggerBox {
    settings: TriggerSettings,
    clock: SharedClock,
    port: Arc<std::fs::File>,
    write_lock: Mutex<()>,
    shared: Arc<(Mutex<Shared>, std::sync::Condvar)>,
    stop: Arc<std::sync::atomic::AtomicBool>,
    thread: Option<JoinHandle<()>>,
    next_flash: std::sync::atomic::AtomicU32,
    /// The box's name from `HELLO`.
    pub name: String,
}

impl std::fmt::Debug for TriggerBox {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("TriggerBox").field("device", &self.settings.device).field("name", &self.name).finish()
    }
}

fn lock<T>(m: &Mutex<T>) -> std::sync::MutexGuard<'_, T> {
    match m.lock() {
        Ok(g) => g,
        Err(p) => p.into_inner(),
    }
}

impl TriggerBox {
    /// Opens the box: raw mode, `HELLO` (checks the protocol version), a
    /// burst of pings for the first clock fit, then the `trigger` thread
    /// (pings every `ping_interval`, maps edges, hands them to `sink`).
    pub fn open(
        settings: TriggerSettings,
        clock: SharedClock,
        realtime: RealtimeMapping,
        sink: TriggerSinkFactory,
    ) -> Result<TriggerBox, SyncError> {
        use std::os::unix::fs::OpenOptionsExt;
        let path = settings.device.clone();
        let serial = |e: std::io::Error| SyncError::SerialIo { what: "open", source: Box::new(e), path: path.clone() };
        let file = std::fs::OpenOptions::new()
            .read(true)
            .write(true)
            .custom_flags(libc::O_NOCTTY | libc::O_NONBLOCK)
            .open(&path)
            .map_err(serial)?;
        configure_tty(&file, settings.baud, &path)?;
        let port = Arc::new(file);
        let mut lines = LineBuffer::default();
        // HELLO, synchronously.
        (&*port).write_all(b"HELLO\n").map_err(serial)?;
        let deadline = clock.now().add_ns(settings.reply_timeout.as_nanos() as u64);
        let mut name = None;
        let mut buf = [0u8; 256];
        while name.is_none() {
            let now = clock.now();
            if now >= deadline {
                return Err(SyncError::Serial {
                    message: format!(
                        "no HELLO answer within {} ms (is it a gaitrig trigger box?)",
                        settings.reply_timeout.as_millis()
                    ),
                    path,
                });
            }
            wait_readable(&port, deadline.since(now), &path)?;
            let n = match (&*port).read(&mut buf) {
                Ok(n) => n,
                Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => 0,
                Err(e) => return Err(serial(e)),
            };
            let mut result = Ok(());
            lines.feed(&buf[..n], &mut |l| match parse_device_line(l) {
                Ok(DeviceLine::Hello { version, name: nm }) if version == PROTOCOL_VERSION => name = Some(nm),
                Ok(DeviceLine::Hello { version, .. }) => {
                    result = Err(SyncError::Serial {
                        message: format!(
                            "trigger box speaks protocol version {version}, this build speaks {PROTOCOL_VERSION}"
                        ),
                        path: path.clone(),
                    })
                }
                _ => {}
            });
            result?;
        }
        let shared = Arc::new((
            Mutex::new(Shared {
                observer: None,
                map: DeviceClockMap::new(settings.pings_kept),
                events: VecDeque::with_capacity(EVENTS_KEPT),
                pending_pings: BTreeMap::new(),
                flashes: VecDeque::with_capacity(64),
                protocol_errors: 0,
                unmapped_edges: 0,
                events_total: 0,
            }),
            std::sync::Condvar::new(),
        ));
        let stop = Arc::new(std::sync::atomic::AtomicBool::new(false));
        let (ready_tx, ready_rx) = crossbeam_channel::bounded(1);
        let thread = {
            let (port, shared, stop, settings, clock) =
                (port.clone(), shared.clone(), stop.clone(), settings.clone(), clock.clone());
            std::thread::Builder::new()
                .name("trigger".into())
                .spawn(move || {
                    let mut sink = match sink() {
                        Ok(s) => {
                            let _ = ready_tx.send(Ok(()));
                            s
                        }
                        Err(e) => {
                            let _ = ready_tx.send(Err(e));
                            return;
                        }
                    };
                    reader(&port, &shared, &stop, &settings, clock, realtime, sink.as_mut(), lines);
                })
                .map_err(|source| SyncError::Spawn { what: "the trigger thread", source })?
        };
        match ready_rx.recv_timeout(Duration::from_secs(10)) {
            Ok(Ok(())) => {}
            Ok(Err(e)) => return Err(e),
            Err(_) => {
                return Err(SyncError::Thread { what: "the trigger thread did not start" });
            }
        }
        let tb = TriggerBox {
            settings,
            clock,
            port,
            write_lock: Mutex::new(()),
            shared,
            stop,
            thread: Some(thread),
            next_flash: std::sync::atomic::AtomicU32::new(1),
            name: name.unwrap_or_default(),
        };
        tb.wait_for_pings(4)?;
        Ok(tb)
    }

    fn wait_for_pings(&self, n: usize) -> Result<(), SyncError> {
        let (m, cv) = &*self.shared;
        let mut g = lock(m);
        let deadline = self.clock.now().add_ns(self.settings.reply_timeout.as_nanos() as u64 * (n as u64 + 4));
        while g.map.len() < n {
            let left = Duration::from_nanos(deadline.since(self.clock.now()));
            if left.is_zero() {
                return Err(SyncError::Serial {
                    message: format!("trigger box answered {} of {n} pings", g.map.len()),
                    path: self.settings.device.clone(),
                });
            }
            g = match cv.wait_timeout(g, left) {
                Ok((g, _)) => g,
                Err(p) => p.into_inner().0,
            };
        }
        Ok(())
    }

    fn send(&self, line: &str) -> Result<(), SyncError> {
        let _w = lock(&self.write_lock);
        (&*self.port).write_all(line.as_bytes()).map_err(|e| SyncError::SerialIo {
            what: "write",
            source: Box::new(e),
            path: self.settings.device.clone(),
        })
    }

    /// Sets (or clears) the observer of edges and flashes.
    pub fn set_observer(&self, observer: Option<Arc<dyn TriggerObserver>>) {
        lock(&self.shared.0).observer = observer;
    }

    /// Fires the flash for `duration_us` and waits for the box's report.
    pub fn flash(&self, duration_us: u32) -> Result<FlashReport, SyncError> {
        let n = self.next_flash.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
        let duration_us = duration_us.clamp(1, 1_000_000);
        self.send(&format!("FLASH {n} {duration_us}\n"))?;
        let (m, cv) = &*self.shared;
        let mut g = lock(m);
        let deadline = self.clock.now().add_ns(self.settings.reply_timeout.as_nanos() as u64);
        loop {
            if let Some(f) = g.flashes.iter().position(|f| f.n == n).and_then(|i| g.flashes.remove(i)) {
                let observer = g.observer.clone();
                drop(g);
                if let Some(o) = observer {
                    o.flash(&f, duration_us);
                }
                return Ok(f);
            }
            let left = Duration::from_nanos(deadline.since(self.clock.now()));
            if left.is_zero() {
                return Err(SyncError::Serial {
                    message: format!("no report of flash {n} within {} ms", self.settings.reply_timeout.as_millis()),
                    path: self.settings.device.clone(),
                });
            }
            g = match cv.wait_timeout(g, left) {
                Ok((g, _)) => g,
                Err(p) => p.into_inner().0,
            };
        }
    }

    /// The edges kept so far (the last [`EVENTS_KEPT`]), oldest first.
    pub fn events(&self) -> Vec<TriggerEvent> {
        lock(&self.shared.0).events.iter().copied().collect()
    }

    /// The box clock's drift against the rig clock, ppm, and the fit's RMS residual, ns.
    pub fn clock_fit(&self) -> (Option<f64>, Option<f64>) {
        let g = lock(&self.shared.0);
        (g.map.drift_ppm(), g.map.residual_ns())
    }

    /// The tty.
    pub fn device(&self) -> &Path {
        &self.settings.device
    }

    /// Input edges reported since the box was opened.
    pub fn events_total(&self) -> u64 {
        lock(&self.shared.0).events_total
    }

    /// Lines from the box that did not parse.
    pub fn protocol_errors(&self) -> u64 {
        lock(&self.shared.0).protocol_errors
    }

    /// Edges dropped because they came before the first ping answer, when
    /// there is no clock map to put them on the rig clock.
    pub fn unmapped_edges(&self) -> u64 {
        lock(&self.shared.0).unmapped_edges
    }

    /// Stops the reader thread.
    pub fn close(&mut self) {
        self.stop.store(true, std::sync::atomic::Ordering::Relaxed);
        if let Some(h) = self.thread.take()
            && h.join().is_err()
        {
            tracing::error!(device = %self.settings.device.display(), "the trigger thread panicked");
        }
    }
}

impl Drop for TriggerBox {
    fn drop(&mut self) {
        self.close();
    }
}

fn wait_readable(port: &std::fs::File, ns: u64, path: &Path) -> Result<bool, SyncError> {
    use nix::poll::{PollFd, PollFlags, PollTimeout, poll};
    let ms = (ns / 1_000_000).clamp(1, 1000) as u16;
    let mut fds = [PollFd::new(port.as_fd(), PollFlags::POLLIN)];
    match poll(&mut fds, PollTimeout::from(ms)) {
        Ok(n) => Ok(n > 0),
        Err(nix::Error::EINTR) => Ok(false),
        Err(e) => Err(SyncError::SerialIo { what: "poll", source: Box::new(e), path: path.to_path_buf() }),
    }
}

#[allow(clippy::too_many_arguments)]
fn reader(
    port: &std::fs::File,
    shared: &(Mutex<Shared>, std::sync::Condvar),
    stop: &std::sync::atomic::AtomicBool,
    settings: &TriggerSettings,
    clock: SharedClock,
    realtime: RealtimeMapping,
    sink: &mut dyn TriggerSink,
    mut lines: LineBuffer,
) {
    let path = &settings.device;
    let interval = settings.ping_interval.as_nanos() as u64;
    let mut next_ping = clock.now();
    let mut ping_n: u32 = 0;
    let mut buf = [0u8; 512];
    let mut sink_errors = 0u64;
    while !stop.load(std::sync::atomic::Ordering::Relaxed) {
        let now = clock.now();
        if now >= next_ping {
            ping_n = ping_n.wrapping_add(1);
            let sent = clock.now();
            lock(&shared.0).pending_pings.insert(ping_n, sent);
            if let Err(e) = (&*port).write_all(format!("PING {ping_n}\n").as_bytes()) {
                tracing::warn!(device = %path.display(), "trigger box ping failed: {e}");
            }
            // A fast first fit: four pings 10 ms apart, then the interval.
            next_ping = sent.add_ns(if ping_n < 4 { 10_000_000 } else { interval });
            continue;
        }
        match wait_readable(port, next_ping.since(now), path) {
            Ok(false) => continue,
            Ok(true) => {}
            Err(e) => {
                tracing::error!("{e}");
                return;
            }
        }
        let n = match (&*port).read(&mut buf) {
            Ok(0) => continue,
            Ok(n) => n,
            Err(e) if e.kind() == std::io::ErrorKind::WouldBlock || e.kind() == std::io::ErrorKind::Interrupted => {
                continue;
            }
            Err(e) => {
                tracing::error!(device = %path.display(), "trigger box read failed, closing: {e}");
                return;
            }
        };
        let received = clock.now();
        let (m, cv) = shared;
        let mut g = lock(m);
        lines.feed(&buf[..n], &mut |l| match parse_device_line(l) {
            Ok(DeviceLine::Pong { n, t_us }) => {
                if let Some(sent) = g.pending_pings.remove(&n) {
                    g.map.push(PingSample { sent, t_us, received });
                }
                // Forget pings that were never answered.
                let stale: Vec<u32> = g.pending_pings.keys().copied().filter(|&k| k < n).collect();
                for k in stale {
                    g.pending_pings.remove(&k);
                }
            }
            Ok(DeviceLine::Flash { n, t_us }) => {
                if let Some(rig) = g.map.to_rig(t_us) {
                    if g.flashes.len() == 64 {
                        g.flashes.pop_front();
                    }
                    g.flashes.push_back(FlashReport { n, t_us, rig });
                }
            }
            Ok(DeviceLine::Edge { input, rising, t_us }) => {
                let Some(rig) = g.map.to_rig(t_us) else {
                    // Not a protocol error: the box was not pinged back yet.
                    g.unmapped_edges += 1;
                    if g.unmapped_edges.is_power_of_two() {
                        tracing::warn!(device = %path.display(), count = g.unmapped_edges, "trigger edge before the first ping answer, dropped (no clock map yet)");
                    }
                    return;
                };
                let ev = TriggerEvent {
                    magic: TRIGGER_MAGIC,
                    version: TRIGGER_VERSION,
                    input,
                    rising: rising as u32,
                    map_residual_ns: g.map.residual_ns().unwrap_or(0.0).min(u32::MAX as f64) as u32,
                    device_us: t_us,
                    rig_mono_ns: rig.0,
                    rig_realtime_ns: realtime.to_realtime(rig),
                    sequence: g.events_total,
                };
                g.events_total += 1;
                if g.events.len() == EVENTS_KEPT {
                    g.events.pop_front();
                }
                g.events.push_back(ev);
                tracing::debug!(input, rising, rig_mono_ns = rig.0, "trigger edge");
                if let Some(o) = &g.observer {
                    o.edge(&ev);
                }
                if let Err(e) = sink.event(&ev) {
                    sink_errors += 1;
                    if sink_errors.is_power_of_two() {
                        tracing::warn!(errors = sink_errors, "{e}");
                    }
                }
            }
            Ok(DeviceLine::Err(text)) => {
                tracing::warn!(device = %path.display(), "trigger box error: {text}")
            }
            Ok(DeviceLine::Hello { .. }) => {}
            Err(e) => {
                g.protocol_errors += 1;
                tracing::warn!(device = %path.display(), "{e}");
            }
        });
        drop(g);
        cv.notify_all();
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    #[test]
    fn device_lines_parse_and_reject_garbage() {
        assert_eq!(
            parse_device_line("HELLO gaittrig 1 bench box\r").expect("hello"),
            DeviceLine::Hello { version: 1, name: "bench box".into() }
        );
        assert_eq!(parse_device_line("PONG 7 99").expect("pong"), DeviceLine::Pong { n: 7, t_us: 99 });
        assert_eq!(parse_device_line("FLASH 3 5").expect("flash"), DeviceLine::Flash { n: 3, t_us: 5 });
        assert_eq!(
            parse_device_line("EDGE 0 F 5").expect("edge"),
            DeviceLine::Edge { input: 0, rising: false, t_us: 5 }
        );
        for bad in ["", "PONG x 1", "EDGE 16 R 1", "EDGE 1 X 1", "HELLO other 1", "WHAT", "PONG 1"] {
            let e = parse_device_line(bad).expect_err(bad);
            assert!(e.to_string().contains(bad), "{e}");
        }
    }

    #[test]
    fn line_buffer_drops_overlong_lines() {
        let mut lb = LineBuffer::default();
        let mut got = Vec::new();
        let long = vec![b'x'; MAX_LINE + 5];
        lb.feed(b"PONG 1 2\nPO", &mut |l| got.push(l.to_string()));
        lb.feed(b"NG 3 4\n", &mut |l| got.push(l.to_string()));
        lb.feed(&long, &mut |l| got.push(l.to_string()));
        lb.feed(b"\nEDGE 1 R 9\n", &mut |l| got.push(l.to_string()));
        assert_eq!(got, vec!["PONG 1 2", "PONG 3 4", "EDGE 1 R 9"]);
        assert_eq!(lb.dropped, 1);
    }

    /// Ten simulated minutes of a box 50 ppm fast, with asymmetric serial
    /// latency (0.2-4 ms each way, occasional 30 ms stalls): edges map to
    /// the rig clock within 1 ms, where a fixed offset would be 30 ms off.
    #[test]
    fn clock_map_follows_50_ppm_drift_for_ten_minutes() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(4);
        let ppm = 50.0;
        let dev = |rig_ns: f64| ((rig_ns + 3.3e12) * (1.0 + ppm * 1e-6) / 1e3) as u64;
        let mut map = DeviceClockMap::new(512);
        let start = 2_000_000_000u64;
        let mut worst = 0i64;
        let mut naive_worst = 0i64;
        let mut first: Option<PingSample> = None;
        for k in 0..3000u64 {
            let sent = start + k * 200_000_000;
            let mut up = rng.random_range(200_000..4_000_000u64);
            if rng.random_range(0..50) == 0 {
                up += 30_000_000;
            }
            let down = rng.random_range(200_000..4_000_000u64);
            let s =
                PingSample { sent: MonoNs(sent), t_us: dev((sent + up) as f64), received: MonoNs(sent + up + down) };
            first.get_or_insert(s);
            map.push(s);
            // An edge between this ping and the next.
            let edge = sent + rng.random_range(0..200_000_000u64);
            let t_us = dev(edge as f64);
            let rig = map.to_rig(t_us).expect("mapped");
            if k > 10 {
                worst = worst.max((rig.0 as i64 - edge as i64).abs());
            }
            if let Some(f) = first {
                let naive = f.sent.0 as i64 + f.rtt() as i64 / 2 + (t_us as i64 - f.t_us as i64) * 1000;
                naive_worst = naive_worst.max((naive - edge as i64).abs());
            }
        }
        println!(
            "trigger clock map: worst edge error {:.3} ms over 10 min (fixed offset: {:.1} ms)",
            worst as f64 / 1e6,
            naive_worst as f64 / 1e6
        );
        assert!(worst < 1_000_000, "worst edge error {worst} ns");
        assert!(naive_worst > 10_000_000, "a fixed offset should drift: {naive_worst} ns");
        let d = map.drift_ppm().expect("fit");
        assert!((d - ppm).abs() < 5.0, "drift {d} ppm");
    }
}
