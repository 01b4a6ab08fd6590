//! The V4L2 camera source: real UVC webcams (or `gait-fakecam`'s emulated
//! ones) behind [`FrameSource`].
//!
//! All V4L2 and `unsafe` code of the capture path is in this module
//! ([`sys`] holds every ioctl, mmap and poll). [`V4l2Source`]:
//!
//! - **open** resolves the configured [selector] (by-id / by-path link, or
//!   `serial:`), checks the device can capture and stream, negotiates format,
//!   size and frame rate (S_FMT, S_PARM) and reports plainly, at WARN and in
//!   [`V4l2Source::adjustments`], whatever the driver changed; then writes the
//!   configured UVC [controls] in auto-switch-first order, at least 50 ms apart
//!   on the passed-in clock, reading each back.
//! - **start** requests at least [`MIN_BUFFERS`] MMAP buffers, maps them, queues
//!   them and starts streaming. ENOSPC gets a message naming USB bandwidth, the
//!   controller and the rig cameras sharing it ([`topology`]).
//! - **next** polls with the timeout, dequeues, and hands back (requeued at
//!   once, counted, as [`SourceError::Corrupt`]) buffers the driver flagged
//!   ERROR and payloads that are not a complete JPEG of the negotiated size;
//!   it counts sequence gaps as lost frames, converts the
//!   driver timestamp once ([`timestamp`]) and lends the mapped buffer cut to
//!   `bytesused`. The buffer goes back to the driver on the following call, so
//!   the driver keeps at least `buffers - 1` to fill.
//! - ENODEV anywhere is [`SourceError::Disconnected`]; the caller marks the
//!   camera lost and calls `open` + `start` again until it is back (same
//!   selector, whatever `/dev/videoN` it now has).
//!
//! Invariants: sequences are the driver's, widened to u64 across u32 wrap,
//! and restart with each stream; `capture` is CLOCK_MONOTONIC; a lent frame's
//! bytes are exactly `bytesused` bytes of one buffer.
//!
//! ```no_run
//! use gaitrig_capture::v4l2::{V4l2Options, V4l2Source};
//! use gaitrig_core::source::FrameSource;
//! use gaitrig_core::clock::SystemClock;
//! use std::{sync::Arc, time::Duration};
//! # fn cam() -> gaitrig_core::config::CameraConfig { unimplemented!() }
//! let mut src = V4l2Source::new(cam(), Arc::new(SystemClock), V4l2Options::default());
//! let info = src.open()?;
//! src.start()?;
//! let f = src.next(Duration::from_millis(1000))?;
//! println!("{} bytes, seq {}", f.data.len(), f.meta.sequence);
//! # Ok::<(), gaitrig_core::source::SourceError>(())
//! ```

pub mod controls;
pub mod list;
pub mod sys;
pub mod timestamp;
pub mod topology;

use gaitrig_core::clock::SharedClock;
use gaitrig_core::config::selector;
use gaitrig_core::config::{CameraConfig, ControlValue};
use gaitrig_core::frame::FrameMeta;
use gaitrig_core::frame::{FOURCC_MJPG, flags};
use gaitrig_core::source::{Frame, FrameSource, SourceError, SourceInfo};
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::Duration;

/// Fewest MMAP buffers a stream uses.
pub const MIN_BUFFERS: u32 = 4;

/// Options of a V4L2 source.
#[derive(Debug, Clone)]
pub struct V4l2Options {
    /// MMAP buffers to request (at least [`MIN_BUFFERS`]).
    pub buffers: u32,
    /// Where `/dev` is (an emulator's mount point in tests and demos).
    pub dev_root: PathBuf,
    /// Where `/sys` is.
    pub sys_root: PathBuf,
    /// The rig's cameras (id, selector), to name the ones sharing a USB controller.
    pub peers: Vec<(String, String)>,
}

impl Default for V4l2Options {
    fn default() -> Self {
        V4l2Options {
            buffers: MIN_BUFFERS,
            dev_root: PathBuf::from("/dev"),
            sys_root: PathBuf::from("/sys"),
            peers: Vec::new(),
        }
    }
}

/// Counters of one V4L2 source (shared, readable while it runs).
#[derive(Debug, Default)]
pub struct V4l2Counters {
    /// Frames lent out.
    pub frames: AtomicU64,
    /// Frames lost (driver sequence gaps).
    pub lost: AtomicU64,
    /// Buffers the driver flagged ERROR (skipped).
    pub driver_errors: AtomicU64,
    /// Payloads that were not a complete JPEG of the negotiated size (skipped).
    pub bad_jpeg: AtomicU64,
    /// `next` calls that timed out.
    pub timeouts: AtomicU64,
    /// Times the device went away (ENODEV).
    pub disconnects: AtomicU64,
    /// Successful opens.
    pub opens: AtomicU64,
}

/// A snapshot of [`V4l2Counters`].
#[derive(Debug, Default, Clone, Copy, PartialEq, Eq, serde::Serialize)]
pub struct V4l2Stats {
    /// Frames lent out.
    pub frames: u64,
    /// Frames lost (sequence gaps).
    pub lost: u64,
    /// ERROR-flagged buffers skipped.
    pub driver_errors: u64,
    /// Undecodable payloads skipped.
    pub bad_jpeg: u64,
    /// Timeouts.
    pub timeouts: u64,
    /// Disconnects.
    pub disconnects: u64,
    /// Opens.
    pub opens: u64,
}

impl V4l2Counters {
    /// A snapshot.
    pub fn snapshot(&self) -> V4l2Stats {
        let l = |a: &AtomicU64| a.load(Ordering::Relaxed);
        V4l2Stats {
            frames: l(&self.frames),
            lost: l(&self.lost),
            driver_errors: l(&self.driver_errors),
            bad_jpeg: l(&self.bad_jpeg),
            timeouts: l(&self.timeouts),
            disconnects: l(&self.disconnects),
            opens: l(&self.opens),
        }
    }
}

fn bump(a: &AtomicU64) {
    a.fetch_add(1, Ordering::Relaxed);
}

/// Widens u32 driver sequences to u64 across wrap-around, and counts gaps.
#[derive(Debug, Default, Clone, Copy)]
pub struct SequenceTracker {
    last: Option<u64>,
}

impl SequenceTracker {
    /// Takes the next driver sequence; returns (widened sequence, frames lost before it).
    pub fn observe(&mut self, seq: u32) -> (u64, u64) {
        let Some(last) = self.last else {
            self.last = Some(seq as u64);
            return (seq as u64, 0);
        };
        let hi = last & !0xffff_ffff;
        let mut wide = hi | seq as u64;
        if wide <= last {
            // A u32 wrap (the driver never repeats or goes back within a stream).
            wide += 1 << 32;
        }
        self.last = Some(wide);
        (wide, wide - last - 1)
    }
    /// Forgets the stream (a new STREAMON restarts sequences).
    pub fn reset(&mut self) {
        self.last = None;
    }
}

/// An OS error named by its errno (`ENODEV`), as the operator's tools show it.
#[derive(Debug, thiserror::Error)]
#[error("{0} ({name})", name = errno_name(.0))]
pub struct Errno(pub std::io::Error);

fn errno_name(e: &std::io::Error) -> &'static str {
    match e.raw_os_error() {
        Some(libc::ENODEV) => "ENODEV",
        Some(libc::ENOENT) => "ENOENT",
        Some(libc::ENOSPC) => "ENOSPC",
        Some(libc::EBUSY) => "EBUSY",
        Some(libc::EIO) => "EIO",
        _ => "errno",
    }
}

/// An error about a file, path last.
#[derive(Debug, thiserror::Error)]
#[error("{source}: {}", path.display())]
pub struct PathError {
    /// The error.
    pub source: Errno,
    /// The file.
    pub path: PathBuf,
}

/// Why a payload is not a complete JPEG of the stream's size.
#[derive(Debug, thiserror::Error)]
pub enum JpegCheckError {
    /// It does not begin with SOI.
    #[error("no JPEG start marker")]
    NoStart,
    /// It does not end with EOI.
    #[error("no JPEG end marker (truncated frame)")]
    NoEnd,
    /// Its header does not parse.
    #[error("bad JPEG header: {0}")]
    Header(#[source] turbojpeg::Error),
    /// Another size than the stream's.
    #[error("JPEG is {}x{}, the stream is {}x{}", got.0, got.1, stream.0, stream.1)]
    Size {
        /// The JPEG's width and height.
        got: (usize, usize),
        /// The stream's.
        stream: (u32, u32),
    },
}

/// Checks a payload is one complete JPEG (SOI first, EOI last, trailing
/// padding of zero bytes allowed) whose header says `width` x `height`.
pub fn check_jpeg(
    data: &[u8],
    width: u32,
    height: u32,
    dec: &mut turbojpeg::Decompressor,
) -> Result<(), JpegCheckError> {
    if data.len() < 4 || data[0] != 0xFF || data[1] != 0xD8 {
        return Err(JpegCheckError::NoStart);
    }
    let end = data.iter().rposition(|&b| b != 0).map(|i| i + 1).unwrap_or(0);
    if end < 2 || data[end - 2] != 0xFF || data[end - 1] != 0xD9 {
        return Err(JpegCheckError::NoEnd);
    }
    let h = dec.read_header(data).map_err(JpegCheckError::Header)?;
    if h.width != width as usize || h.height != height as usize {
        return Err(JpegCheckError::Size { got: (h.width, h.height), stream: (width, height) });
    }
    Ok(())
}

fn fourcc_str(f: u32) -> String {
    f.to_le_bytes().iter().map(|&b| if b.is_ascii_graphic() { b as char } else { '?' }).collect()
}

struct Stream {
    maps: Vec<sys::Mapping>,
    lent: Option<u32>,
}

/// A V4L2 camera. See the module docs.
pub struct V4l2Source {
    cfg: CameraConfig,
    clock: SharedClock,
    opts: V4l2Options,
    dev: Option<sys::Dev>,
    stream: Option<Stream>,
    caps: Option<sys::Caps>,
    info: Option<SourceInfo>,
    seq: SequenceTracker,
    adjustments: Vec<String>,
    counters: Arc<V4l2Counters>,
    spacer: controls::ControlSpacer,
    dec: Option<turbojpeg::Decompressor>,
    warned_clock: bool,
}

impl std::fmt::Debug for V4l2Source {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("V4l2Source")
            .field("camera", &self.cfg.id)
            .field("selector", &self.cfg.selector)
            .field("dev", &self.dev)
            .finish()
    }
}

impl V4l2Source {
    /// A source for one configured camera; nothing is opened yet.
    pub fn new(cfg: CameraConfig, clock: SharedClock, opts: V4l2Options) -> V4l2Source {
        V4l2Source {
            cfg,
            clock,
            opts,
            dev: None,
            stream: None,
            caps: None,
            info: None,
            seq: SequenceTracker::default(),
            adjustments: Vec::new(),
            counters: Arc::new(V4l2Counters::default()),
            spacer: controls::ControlSpacer::default(),
            dec: None,
            warned_clock: false,
        }
    }

    /// The shared counters.
    pub fn counters(&self) -> Arc<V4l2Counters> {
        self.counters.clone()
    }

    /// What the driver changed at the last open, in plain words.
    pub fn adjustments(&self) -> &[String] {
        &self.adjustments
    }

    /// The device path the selector resolved to at the last open.
    pub fn device_path(&self) -> Option<&Path> {
        self.dev.as_ref().map(|d| d.path.as_path())
    }

    /// What QUERYCAP said at the last open.
    pub fn caps(&self) -> Option<&sys::Caps> {
        self.caps.as_ref()
    }

    fn selector_path(&self) -> PathBuf {
        selector::remap(&self.cfg.selector, &self.opts.dev_root)
    }

    /// Maps an errno from a call to a source error (ENODEV: disconnected).
    fn fail(&mut self, call: &'static str, e: std::io::Error) -> SourceError {
        let camera = self.cfg.id.clone();
        if e.raw_os_error() == Some(libc::ENODEV) {
            bump(&self.counters.disconnects);
            self.stream = None;
            self.dev = None;
            return SourceError::Disconnected { camera, call, source: Box::new(Errno(e)) };
        }
        SourceError::Io {
            camera,
            call,
            source: e,
            path: self.dev.as_ref().map(|d| d.path.clone()).unwrap_or_else(|| self.selector_path()),
        }
    }

    fn setup(&self, message: String) -> SourceError {
        SourceError::Setup { camera: self.cfg.id.clone(), message }
    }

    fn close(&mut self) {
        if let (Some(d), Some(_)) = (&self.dev, &self.stream) {
            let _ = d.streamoff();
        }
        self.stream = None;
        if let Some(d) = &self.dev {
            let _ = d.reqbufs(0);
        }
        self.dev = None;
    }

    fn negotiate(&mut self, dev: &sys::Dev) -> Result<(u32, u32, u32, u64), SourceError> {
        let m = self.cfg.mode.clone();
        let want = m.fourcc();
        let formats = dev.enum_formats().map_err(|e| self.fail("VIDIOC_ENUM_FMT", e))?;
        if !formats.iter().any(|(f, _)| *f == want) {
            let offered: Vec<String> = formats.iter().map(|(f, d)| format!("{} ({d})", fourcc_str(*f))).collect();
            return Err(self.setup(format!(
                "the device does not offer format {} (it offers {}): {}",
                m.format,
                if offered.is_empty() { "none".into() } else { offered.join(", ") },
                dev.path.display()
            )));
        }
        let (w, h, f, _size) = dev.s_fmt(m.width, m.height, want).map_err(|e| self.fail("VIDIOC_S_FMT", e))?;
        if f != want {
            return Err(self.setup(format!(
                "asked for {} {}x{}, the driver set {} {w}x{h}; gaitrig needs {}: {}",
                m.format,
                m.width,
                m.height,
                fourcc_str(f),
                m.format,
                dev.path.display()
            )));
        }
        if (w, h) != (m.width, m.height) {
            self.adjustments.push(format!(
                "frame size: asked {}x{}, the driver set {w}x{h} (calibration for {}x{} does not apply)",
                m.width, m.height, m.width, m.height
            ));
        }
        let (num, den) = dev.s_parm(1, m.fps).map_err(|e| self.fail("VIDIOC_S_PARM", e))?;
        let period_ns = if den == 0 { m.period_ns() } else { num as u64 * 1_000_000_000 / den as u64 };
        let granted_fps = if num == 0 { 0.0 } else { den as f64 / num as f64 };
        if (granted_fps - m.fps as f64).abs() > 0.01 {
            self.adjustments.push(format!("frame rate: asked {} fps, the driver set {granted_fps:.2} fps", m.fps));
        }
        Ok((w, h, f, period_ns))
    }

    fn apply_controls(&mut self, dev: &sys::Dev) -> Result<(), SourceError> {
        if self.cfg.controls.is_empty() {
            return Ok(());
        }
        let offered = dev.query_controls().map_err(|e| self.fail("VIDIOC_QUERYCTRL", e))?;
        let by_name: std::collections::HashMap<String, sys::CtrlInfo> =
            offered.iter().map(|c| (controls::v4l2_ctl_name(&c.name), c.clone())).collect();
        let wanted: Vec<(String, ControlValue)> = self.cfg.controls.iter().map(|(k, v)| (k.clone(), *v)).collect();
        let order = controls::write_order(wanted.iter().map(|(k, _)| k.as_str()));
        for name in order {
            let Some((_, value)) = wanted.iter().find(|(k, _)| k == name) else {
                continue;
            };
            let v = match value {
                ControlValue::Int(i) => (*i).clamp(i32::MIN as i64, i32::MAX as i64) as i32,
                ControlValue::Bool(b) => *b as i32,
            };
            let Some(info) = by_name.get(name) else {
                let mut names: Vec<&String> = by_name.keys().collect();
                names.sort();
                self.adjustments.push(format!(
                    "control {name}: the device has no such control (it has {})",
                    names.iter().map(|s| s.as_str()).collect::<Vec<_>>().join(", ")
                ));
                continue;
            };
            self.spacer.wait(self.clock.as_ref());
            let set = dev.set_control(info.id, v);
            self.spacer.written(self.clock.as_ref());
            match set {
                Ok(_) => {}
                Err(e) if e.raw_os_error() == Some(libc::ENODEV) => {
                    return Err(self.fail("VIDIOC_S_EXT_CTRLS", e));
                }
                Err(e) => {
                    let why = match e.raw_os_error() {
                        Some(libc::EACCES) => " (inactive: its automatic mode is on)".to_string(),
                        Some(libc::ERANGE) => format!(" (out of range {}..{})", info.min, info.max),
                        _ => String::new(),
                    };
                    self.adjustments.push(format!("control {name}: setting {v} failed: {e}{why}"));
                    continue;
                }
            }
            match dev.get_control(info.id) {
                Ok(got) if got != v => {
                    self.adjustments.push(format!("control {name}: asked {v}, the driver kept {got}"));
                }
                Ok(_) => {}
                Err(e) if e.raw_os_error() == Some(libc::ENODEV) => {
                    return Err(self.fail("VIDIOC_G_EXT_CTRLS", e));
                }
                Err(e) => self.adjustments.push(format!("control {name}: reading it back failed: {e}")),
            }
        }
        Ok(())
    }

    /// The other rig cameras on the same USB controller as this one: (label, bus info).
    fn sharing_controller(&self, controller: Option<&str>) -> Vec<(String, String)> {
        let Some(controller) = controller else {
            return Vec::new();
        };
        let mut out = Vec::new();
        for (id, sel) in &self.opts.peers {
            if *id == self.cfg.id {
                continue;
            }
            let Ok(path) = selector::resolve(sel, &self.opts.dev_root) else {
                continue;
            };
            let Ok(d) = sys::Dev::open(&path) else {
                continue;
            };
            let Ok(c) = d.querycap() else { continue };
            let ctl = self.controller_of(&path, &c.bus_info);
            if ctl.as_deref() == Some(controller) {
                out.push((id.clone(), c.bus_info));
            }
        }
        out
    }

    fn controller_of(&self, path: &Path, bus_info: &str) -> Option<String> {
        let name = path.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
        topology::controller_from_sysfs(&name, &self.opts.sys_root)
            .map(|(c, _)| c)
            .or_else(|| topology::controller_of_bus_info(bus_info))
    }
}

impl FrameSource for V4l2Source {
    fn camera_id(&self) -> &str {
        &self.cfg.id
    }

    fn open(&mut self) -> Result<SourceInfo, SourceError> {
        self.close();
        self.adjustments.clear();
        let path = selector::resolve(&self.cfg.selector, &self.opts.dev_root).map_err(|e| {
            SourceError::Disconnected { camera: self.cfg.id.clone(), call: "find the device", source: Box::new(e) }
        })?;
        let dev = sys::Dev::open(&path).map_err(|e| {
            if matches!(e.raw_os_error(), Some(libc::ENODEV) | Some(libc::ENOENT)) {
                SourceError::Disconnected {
                    camera: self.cfg.id.clone(),
                    call: "open",
                    source: Box::new(PathError { source: Errno(e), path: path.clone() }),
                }
            } else {
                SourceError::Io { camera: self.cfg.id.clone(), call: "open", source: e, path: path.clone() }
            }
        })?;
        let caps = dev.querycap().map_err(|e| self.fail("VIDIOC_QUERYCAP", e))?;
        let need = sys_caps::VIDEO_CAPTURE | sys_caps::STREAMING;
        if caps.device_caps & need != need {
            return Err(self.setup(format!(
                "{} ({}) cannot stream video capture (device caps {:#x}); is this the metadata node? use video-index0: {}",
                caps.card,
                caps.driver,
                caps.device_caps,
                path.display()
            )));
        }
        let (w, h, fourcc, period_ns) = self.negotiate(&dev)?;
        self.apply_controls(&dev)?;
        for a in &self.adjustments {
            tracing::warn!(camera = %self.cfg.id, "driver adjusted: {a}: {}", path.display());
        }
        let mut src_flags = 0;
        if caps.card.starts_with("Gaitrig Fakecam") {
            src_flags |= flags::EMULATED;
        }
        let mut description = format!("{} ({}, {}) at {}", caps.card, caps.driver, caps.bus_info, path.display());
        if !self.adjustments.is_empty() {
            description.push_str("; driver adjusted: ");
            description.push_str(&self.adjustments.join("; "));
        }
        let info = SourceInfo {
            camera_id: self.cfg.id.clone(),
            width: w,
            height: h,
            fourcc,
            frame_period_ns: period_ns,
            description,
            flags: src_flags,
        };
        if self.dec.is_none() {
            self.dec = turbojpeg::Decompressor::new().ok();
        }
        self.dev = Some(dev);
        self.caps = Some(caps);
        self.info = Some(info.clone());
        bump(&self.counters.opens);
        tracing::info!(camera = %self.cfg.id, "opened {}", info.description);
        Ok(info)
    }

    fn start(&mut self) -> Result<(), SourceError> {
        let Some(dev) = self.dev.take() else {
            return Err(SourceError::State { camera: self.cfg.id.clone(), call: "start", state: "not open" });
        };
        let r = self.start_on(&dev);
        self.dev = Some(dev);
        if r.is_err() {
            // A failed start leaves the device open and idle.
            if let Some(d) = &self.dev {
                let _ = d.reqbufs(0);
            }
            self.stream = None;
        }
        r
    }

    fn next(&mut self, timeout: Duration) -> Result<Frame<'_>, SourceError> {
        let camera = self.cfg.id.clone();
        let Some(dev) = self.dev.as_ref() else {
            return Err(SourceError::State { camera, call: "next", state: "not open" });
        };
        let Some(stream) = self.stream.as_mut() else {
            return Err(SourceError::State { camera, call: "next", state: "not streaming" });
        };
        if let Some(i) = stream.lent.take()
            && let Err(e) = dev.qbuf(i)
        {
            return Err(self.fail("VIDIOC_QBUF", e));
        }
        let deadline = self.clock.now().add_ns(timeout.as_nanos() as u64);
        let info = self.info.clone().unwrap_or(SourceInfo {
            camera_id: camera.clone(),
            width: 0,
            height: 0,
            fourcc: 0,
            frame_period_ns: 0,
            description: String::new(),
            flags: 0,
        });
        loop {
            let Some(dev) = self.dev.as_ref() else {
                return Err(SourceError::State { camera, call: "next", state: "not open" });
            };
            let now = self.clock.now();
            if now >= deadline {
                bump(&self.counters.timeouts);
                return Err(SourceError::Timeout { camera, waited_ms: timeout.as_millis() as u64 });
            }
            let wait_ms = deadline.since(now).div_ceil(1_000_000).min(i32::MAX as u64) as i32;
            let revents = match dev.poll(wait_ms) {
                Ok(r) => r,
                Err(e) => return Err(self.fail("poll", e)),
            };
            if revents == 0 {
                continue;
            }
            let b = match dev.dqbuf() {
                Ok(b) => b,
                Err(e) if e.raw_os_error() == Some(libc::EAGAIN) => continue,
                Err(e) => return Err(self.fail("VIDIOC_DQBUF", e)),
            };
            let dequeued_at = self.clock.now();
            let n_maps = self.stream.as_ref().map(|s| s.maps.len()).unwrap_or(0);
            let (wide, lost) = self.seq.observe(b.sequence);
            if lost > 0 {
                self.counters.lost.fetch_add(lost, Ordering::Relaxed);
                tracing::warn!(camera = %camera, lost, sequence = wide, "frames lost (driver sequence gap)");
            }
            let mut skip: Option<gaitrig_core::source::BoxError> = None;
            if b.index as usize >= n_maps {
                skip = Some(format!("driver returned buffer index {} of {n_maps}", b.index).into());
                bump(&self.counters.driver_errors);
            } else if b.flags & v4l::v4l_sys::V4L2_BUF_FLAG_ERROR != 0 {
                skip = Some("buffer flagged ERROR by the driver".into());
                bump(&self.counters.driver_errors);
            } else if b.bytesused == 0 {
                skip = Some("empty buffer".into());
                bump(&self.counters.driver_errors);
            }
            if skip.is_none() && info.fourcc == FOURCC_MJPG {
                let data = self.stream.as_ref().map(|s| s.maps[b.index as usize].bytes(b.bytesused as usize));
                if let (Some(data), Some(dec)) = (data, self.dec.as_mut())
                    && let Err(why) = check_jpeg(data, info.width, info.height, dec)
                {
                    skip = Some(Box::new(why));
                    bump(&self.counters.bad_jpeg);
                }
            }
            if let Some(reason) = skip {
                // Back to the driver at once; the caller counts it (rate-limited WARN there).
                if (b.index as usize) < n_maps
                    && let Some(dev) = self.dev.as_ref()
                    && let Err(e) = dev.qbuf(b.index)
                {
                    return Err(self.fail("VIDIOC_QBUF", e));
                }
                tracing::trace!(camera = %camera, sequence = wide, "frame skipped: {reason}");
                return Err(SourceError::Corrupt { camera, sequence: wide, reason });
            }
            let stamp = timestamp::capture_time(b.flags, b.sec, b.usec, dequeued_at);
            if !stamp.from_driver && !self.warned_clock {
                self.warned_clock = true;
                tracing::warn!(camera = %camera, "driver gives no monotonic timestamps; using dequeue time");
            }
            bump(&self.counters.frames);
            tracing::trace!(camera = %camera, sequence = wide, bytes = b.bytesused, "frame");
            let Some(stream) = self.stream.as_mut() else {
                return Err(SourceError::State { camera, call: "next", state: "not streaming" });
            };
            stream.lent = Some(b.index);
            let data = stream.maps[b.index as usize].bytes(b.bytesused as usize);
            return Ok(Frame {
                meta: FrameMeta {
                    sequence: wide,
                    capture: stamp.capture,
                    width: info.width,
                    height: info.height,
                    fourcc: info.fourcc,
                    flags: info.flags | stamp.flags,
                },
                data,
            });
        }
    }

    fn stop(&mut self) -> Result<(), SourceError> {
        let Some(dev) = self.dev.as_ref() else {
            self.stream = None;
            return Ok(());
        };
        if self.stream.is_some() {
            if let Err(e) = dev.streamoff() {
                self.stream = None;
                if e.raw_os_error() == Some(libc::ENODEV) {
                    self.dev = None;
                    return Ok(()); // already gone: nothing left to stop
                }
                return Err(self.fail("VIDIOC_STREAMOFF", e));
            }
            self.stream = None;
            let _ = dev.reqbufs(0);
        }
        Ok(())
    }
}

impl V4l2Source {
    fn start_on(&mut self, dev: &sys::Dev) -> Result<(), SourceError> {
        if self.stream.is_some() {
            return Ok(());
        }
        let want = self.opts.buffers.max(MIN_BUFFERS);
        let got = dev.reqbufs(want).map_err(|e| self.fail("VIDIOC_REQBUFS", e))?;
        if got < MIN_BUFFERS {
            return Err(self.setup(format!(
                "the driver granted {got} MMAP buffers, gaitrig needs at least {MIN_BUFFERS}: {}",
                dev.path.display()
            )));
        }
        let mut maps = Vec::with_capacity(got as usize);
        for i in 0..got {
            let (off, len) = dev.querybuf(i).map_err(|e| self.fail("VIDIOC_QUERYBUF", e))?;
            let m = dev.map(off, len).map_err(|e| self.fail("mmap", e))?;
            maps.push(m);
        }
        for i in 0..got {
            dev.qbuf(i).map_err(|e| self.fail("VIDIOC_QBUF", e))?;
        }
        if let Err(e) = dev.streamon() {
            if e.raw_os_error() == Some(libc::ENOSPC) {
                let bus = self.caps.as_ref().map(|c| c.bus_info.clone()).unwrap_or_default();
                let controller = self.controller_of(&dev.path, &bus);
                let sharing = self.sharing_controller(controller.as_deref());
                let m = &self.cfg.mode;
                let mode = format!("{}x{} {} @ {} fps", m.width, m.height, m.format, m.fps);
                let msg = topology::enospc_message(
                    &self.cfg.id,
                    controller.as_deref(),
                    &mode,
                    &sharing,
                    &self.selector_path(),
                );
                // The message already names camera and path; strip the duplicate camera prefix.
                let msg = msg.strip_prefix(&format!("camera {}: ", self.cfg.id)).unwrap_or(&msg).to_string();
                return Err(self.setup(msg));
            }
            return Err(self.fail("VIDIOC_STREAMON", e));
        }
        self.seq.reset();
        self.stream = Some(Stream { maps, lent: None });
        Ok(())
    }
}

/// The rig's V4L2 cameras, as the daemon runs them (`[v4l2]` settings, and
/// every camera's selector as a peer for the ENOSPC message).
pub fn rig_sources(config: &gaitrig_core::config::RigConfig, clock: &SharedClock) -> Vec<Box<dyn FrameSource>> {
    let peers: Vec<(String, String)> = config.cameras.iter().map(|c| (c.id.clone(), c.selector.clone())).collect();
    let opts = V4l2Options {
        buffers: config.v4l2.buffers.max(MIN_BUFFERS),
        dev_root: config.v4l2.dev_root.clone(),
        sys_root: PathBuf::from("/sys"),
        peers,
    };
    config
        .cameras
        .iter()
        .map(|c| Box::new(V4l2Source::new(c.clone(), clock.clone(), opts.clone())) as Box<dyn FrameSource>)
        .collect()
}

impl Drop for V4l2Source {
    fn drop(&mut self) {
        self.close();
    }
}

/// Capability bits.
mod sys_caps {
    pub const VIDEO_CAPTURE: u32 = v4l::v4l_sys::V4L2_CAP_VIDEO_CAPTURE;
    pub const STREAMING: u32 = v4l::v4l_sys::V4L2_CAP_STREAMING;
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn sequence_gaps_and_wrap() {
        let mut t = SequenceTracker::default();
        assert_eq!(t.observe(5), (5, 0));
        assert_eq!(t.observe(6), (6, 0));
        assert_eq!(t.observe(9), (9, 2));
        let mut w = SequenceTracker::default();
        w.observe(u32::MAX - 1);
        assert_eq!(w.observe(u32::MAX), (u32::MAX as u64, 0));
        assert_eq!(w.observe(1), ((1u64 << 32) + 1, 1));
    }

    #[test]
    fn jpeg_checks() {
        let mut dec = turbojpeg::Decompressor::new().unwrap();
        let good = gaitrig_fakecam::feed::pattern_jpeg(0, 32, 16, 0).unwrap();
        assert!(check_jpeg(&good, 32, 16, &mut dec).is_ok());
        let mut padded = good.clone();
        padded.extend_from_slice(&[0, 0, 0]);
        assert!(check_jpeg(&padded, 32, 16, &mut dec).is_ok());
        assert!(check_jpeg(&good, 64, 16, &mut dec).unwrap_err().to_string().contains("32x16"));
        let mut bad = good.clone();
        gaitrig_fakecam::faults::corrupt_jpeg(&mut bad);
        assert!(matches!(check_jpeg(&bad, 32, 16, &mut dec), Err(JpegCheckError::NoEnd)));
        assert!(check_jpeg(&[1, 2, 3], 32, 16, &mut dec).is_err());
    }

    proptest! {
        #[test]
        fn tracker_counts_every_gap(steps in proptest::collection::vec(1u32..5, 1..50), start in any::<u32>()) {
            let mut t = SequenceTracker::default();
            let mut s = start;
            let (mut prev, _) = t.observe(s);
            let mut lost_total = 0;
            for st in steps {
                s = s.wrapping_add(st);
                let (w, lost) = t.observe(s);
                prop_assert_eq!(w - prev, st as u64);
                prop_assert_eq!(lost, st as u64 - 1);
                lost_total += lost;
                prev = w;
            }
            let _ = lost_total;
        }

        #[test]
        fn jpeg_check_never_panics(data in proptest::collection::vec(any::<u8>(), 0..300)) {
            let mut dec = turbojpeg::Decompressor::new().unwrap();
            let _ = check_jpeg(&data, 8, 8, &mut dec);
        }
    }
}
