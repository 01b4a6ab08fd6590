//! The emulated UVC device: a pure state machine answering V4L2 ioctls.
//!
//! [`Node`] holds what a uvcvideo device holds: the current format and frame
//! interval, the controls, and the videobuf2 queue (buffers, their states,
//! the owner file handle). [`Node::ioctl`] takes the ioctl number and the
//! argument bytes exactly as FUSE delivers them and returns the reply bytes or
//! the errno uvcvideo/videobuf2 would return. Frame delivery is split in two
//! ([`Node::begin_frame`], [`Node::finish_frame`]) so that the caller can copy
//! the frame into the shared page cache without holding the node's lock.
//!
//! Errnos follow the kernel: `ENOTTY` for unknown ioctls, `EINVAL` for a wrong
//! buffer type, memory type, index or an unknown control, `EBUSY` when another
//! file handle owns the queue or when the format is changed with buffers
//! allocated / the frame rate while streaming, `EAGAIN` from a non-blocking
//! `DQBUF` with nothing ready, `EINVAL` from `DQBUF`/`QBUF` in the wrong
//! state, `ENODEV` on an unplugged device, `ENOSPC` from `STREAMON` when the
//! bandwidth fault is armed, `EACCES` when writing a control that its auto
//! mode makes inactive, `ERANGE` for a menu value out of range.

use super::faults::Faults;
use super::wire::{self, Pod};
use std::collections::VecDeque;
use v4l::v4l_sys as sys;
use v4l::v4l2::vidioc;

/// `V4L2_PIX_FMT_MJPEG`.
pub const PIX_FMT_MJPEG: u32 = u32::from_le_bytes(*b"MJPG");
/// The most buffers a queue holds (`VIDEO_MAX_FRAME`).
pub const MAX_BUFFERS: u32 = 32;
/// The smallest number of buffers REQBUFS hands out (uvcvideo asks for 2? vb2 allows 1; we use 2).
pub const MIN_BUFFERS: u32 = 2;
const PAGE: u32 = 4096;

/// A frame size with its frame rates.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ModeSpec {
    /// Width, px.
    pub width: u32,
    /// Height, px.
    pub height: u32,
    /// Frame rates offered at this size, highest first.
    pub fps: Vec<u32>,
}

/// What an emulated camera is: names, USB position, modes.
#[derive(Debug, Clone, PartialEq)]
pub struct NodeSpec {
    /// Card name (`v4l2_capability.card`).
    pub card: String,
    /// USB serial number (in the by-id link name).
    pub serial: String,
    /// Bus info, `usb-<controller>-<port path>` as uvcvideo reports it.
    pub bus_info: String,
    /// The by-id link name, e.g. `usb-Razer_Inc_Razer_Kiyo_Pro_KP0001A1-video-index0`.
    pub by_id: String,
    /// The by-path link name, e.g. `pci-0000:00:14.0-usb-0:1:1.0-video-index0`.
    pub by_path: String,
    /// Supported MJPEG modes.
    pub modes: Vec<ModeSpec>,
    /// The format at power-up: (width, height, fps).
    pub default_mode: (u32, u32, u32),
}

impl NodeSpec {
    /// A Kiyo-Pro-like camera with serial `serial` on controller `controller`
    /// (a PCI address like `0000:00:14.0`) at root port `port`.
    pub fn kiyo_like(serial: &str, controller: &str, port: u32) -> NodeSpec {
        NodeSpec {
            card: "Gaitrig Fakecam Kiyo Pro".to_string(),
            serial: serial.to_string(),
            bus_info: format!("usb-{controller}-{port}"),
            by_id: format!("usb-Gaitrig_Fakecam_{serial}-video-index0"),
            by_path: format!("pci-{controller}-usb-0:{port}:1.0-video-index0"),
            modes: vec![
                ModeSpec { width: 1920, height: 1080, fps: vec![60, 30] },
                ModeSpec { width: 1280, height: 720, fps: vec![60, 30] },
                ModeSpec { width: 640, height: 480, fps: vec![60, 30] },
                ModeSpec { width: 320, height: 240, fps: vec![60, 30] },
            ],
            default_mode: (1920, 1080, 30),
        }
    }

    /// The largest `sizeimage` of any mode, page-aligned: the stride of buffers in the file.
    pub fn buffer_stride(&self) -> u64 {
        let max = self.modes.iter().map(|m| sizeimage(m.width, m.height)).max().unwrap_or(PAGE);
        round_page(max) as u64
    }
}

/// `sizeimage` uvcvideo reports for MJPEG (the camera's dwMaxVideoFrameSize): w*h*2.
pub fn sizeimage(width: u32, height: u32) -> u32 {
    width.saturating_mul(height).saturating_mul(2).max(PAGE)
}

fn round_page(n: u32) -> u32 {
    n.div_ceil(PAGE) * PAGE
}

/// The kind of a control.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum CtrlKind {
    /// Integer with min, max, step.
    Int,
    /// On/off.
    Bool,
    /// Menu with the listed valid items.
    Menu(&'static [(i64, &'static str)]),
}

/// One UVC control.
#[derive(Debug, Clone, PartialEq)]
pub struct Ctrl {
    /// V4L2 control id.
    pub id: u32,
    /// Kernel name, e.g. `Exposure Time, Absolute`.
    pub name: &'static str,
    /// Kind.
    pub kind: CtrlKind,
    /// Minimum.
    pub min: i64,
    /// Maximum.
    pub max: i64,
    /// Step.
    pub step: i64,
    /// Default.
    pub default: i64,
    /// Current value.
    pub value: i64,
    /// Active only while control `.0` has value `.1` (the auto/manual master).
    pub active_when: Option<(u32, i64)>,
}

const EXPOSURE_MENU: &[(i64, &str)] = &[(1, "Manual Mode"), (3, "Aperture Priority Mode")];
const POWER_LINE_MENU: &[(i64, &str)] = &[(0, "Disabled"), (1, "50 Hz"), (2, "60 Hz")];

/// `V4L2_CID_AUTO_WHITE_BALANCE`.
pub const CID_AUTO_WHITE_BALANCE: u32 = sys::V4L2_CID_BASE + 12;
/// `V4L2_CID_POWER_LINE_FREQUENCY`.
pub const CID_POWER_LINE_FREQUENCY: u32 = sys::V4L2_CID_BASE + 24;
/// `V4L2_CID_WHITE_BALANCE_TEMPERATURE`.
pub const CID_WHITE_BALANCE_TEMPERATURE: u32 = sys::V4L2_CID_BASE + 26;
/// `V4L2_CID_EXPOSURE_AUTO`.
pub const CID_EXPOSURE_AUTO: u32 = sys::V4L2_CID_CAMERA_CLASS_BASE + 1;
/// `V4L2_CID_EXPOSURE_ABSOLUTE`.
pub const CID_EXPOSURE_ABSOLUTE: u32 = sys::V4L2_CID_CAMERA_CLASS_BASE + 2;
/// `V4L2_CID_EXPOSURE_AUTO_PRIORITY`.
pub const CID_EXPOSURE_AUTO_PRIORITY: u32 = sys::V4L2_CID_CAMERA_CLASS_BASE + 3;
/// `V4L2_CID_FOCUS_ABSOLUTE`.
pub const CID_FOCUS_ABSOLUTE: u32 = sys::V4L2_CID_CAMERA_CLASS_BASE + 10;
/// `V4L2_CID_FOCUS_AUTO`.
pub const CID_FOCUS_AUTO: u32 = sys::V4L2_CID_CAMERA_CLASS_BASE + 12;

/// The controls of a Kiyo-Pro-class UVC camera, in id order.
pub fn uvc_controls() -> Vec<Ctrl> {
    let c = |id, name, kind, min, max, step, default, active_when| Ctrl {
        id,
        name,
        kind,
        min,
        max,
        step,
        default,
        value: default,
        active_when,
    };
    vec![
        c(sys::V4L2_CID_BRIGHTNESS, "Brightness", CtrlKind::Int, 0, 255, 1, 128, None),
        c(CID_AUTO_WHITE_BALANCE, "White Balance, Automatic", CtrlKind::Bool, 0, 1, 1, 1, None),
        c(CID_POWER_LINE_FREQUENCY, "Power Line Frequency", CtrlKind::Menu(POWER_LINE_MENU), 0, 2, 1, 2, None),
        c(
            CID_WHITE_BALANCE_TEMPERATURE,
            "White Balance Temperature",
            CtrlKind::Int,
            2000,
            7500,
            10,
            5000,
            Some((CID_AUTO_WHITE_BALANCE, 0)),
        ),
        c(CID_EXPOSURE_AUTO, "Auto Exposure", CtrlKind::Menu(EXPOSURE_MENU), 0, 3, 1, 3, None),
        c(
            CID_EXPOSURE_ABSOLUTE,
            "Exposure Time, Absolute",
            CtrlKind::Int,
            3,
            2047,
            1,
            250,
            Some((CID_EXPOSURE_AUTO, 1)),
        ),
        c(CID_EXPOSURE_AUTO_PRIORITY, "Exposure, Dynamic Framerate", CtrlKind::Bool, 0, 1, 1, 0, None),
        c(CID_FOCUS_ABSOLUTE, "Focus, Absolute", CtrlKind::Int, 0, 255, 5, 0, Some((CID_FOCUS_AUTO, 0))),
        c(CID_FOCUS_AUTO, "Focus, Automatic Continuous", CtrlKind::Bool, 0, 1, 1, 1, None),
    ]
}

/// Access to the memory of the process that issued an ioctl, for the
/// pointers inside `v4l2_ext_controls`.
pub trait ClientMem {
    /// Reads `len` bytes at `addr`.
    fn read(&self, addr: u64, len: usize) -> Result<Vec<u8>, i32>;
    /// Writes `data` at `addr`.
    fn write(&self, addr: u64, data: &[u8]) -> Result<(), i32>;
}

/// State of one buffer.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum BufState {
    /// Owned by the application.
    Dequeued,
    /// Queued, waiting for a frame.
    Queued,
    /// Being filled by the producer.
    Filling,
    /// Filled, waiting for DQBUF.
    Done,
}

/// One MMAP buffer.
#[derive(Debug, Clone)]
pub struct Buf {
    /// State.
    pub state: BufState,
    /// Bytes of the last frame.
    pub bytesused: u32,
    /// Sequence of the last frame.
    pub sequence: u32,
    /// Timestamp of the last frame, CLOCK_MONOTONIC ns.
    pub ts_ns: u64,
    /// Whether the last frame is flagged ERROR.
    pub error: bool,
    /// Offset of the buffer in the device file (`m.offset`).
    pub offset: u64,
}

/// What the producer should do at a frame tick.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum FrameAction {
    /// Not streaming (or unplugged, or silenced).
    Idle,
    /// The frame was dropped (fault, or no buffer queued); the sequence advanced.
    Lost {
        /// Its sequence.
        sequence: u32,
        /// Why.
        reason: LostReason,
    },
    /// Fill buffer `index` at file offset `offset` and then call `finish_frame`.
    Fill {
        /// Buffer index.
        index: u32,
        /// File offset of the buffer.
        offset: u64,
        /// Frame sequence.
        sequence: u32,
        /// Timestamp to report.
        ts_ns: u64,
        /// Corrupt the payload (fault).
        corrupt: bool,
        /// Flag the buffer ERROR (fault).
        error: bool,
        /// Negotiated width.
        width: u32,
        /// Negotiated height.
        height: u32,
        /// Buffer capacity.
        capacity: u32,
    },
}

/// Why a frame was lost inside the emulator.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub enum LostReason {
    /// The `drop` fault.
    Injected,
    /// No buffer was queued (the application was too slow), as in a real driver.
    NoBuffer,
}

/// One entry of the emulator's log of frames it produced.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct SentFrame {
    /// Sequence.
    pub sequence: u32,
    /// Timestamp, CLOCK_MONOTONIC ns (0 for a lost frame).
    pub ts_ns: u64,
    /// Payload bytes (0 for lost frames).
    pub bytes: u32,
    /// Delivered to a buffer (possibly corrupt or ERROR-flagged).
    pub delivered: bool,
    /// The payload was corrupted.
    pub corrupt: bool,
    /// The buffer was flagged ERROR.
    pub error: bool,
}

/// Counters a node keeps (read by tests and `control`'s status).
#[derive(Debug, Clone, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct NodeStats {
    /// Frames written into buffers.
    pub delivered: u64,
    /// Frames lost to the `drop` fault.
    pub dropped_injected: u64,
    /// Frames lost because no buffer was queued.
    pub dropped_no_buffer: u64,
    /// Frames corrupted by the fault.
    pub corrupted: u64,
    /// Frames flagged ERROR by the fault.
    pub errored: u64,
    /// STREAMON calls that succeeded.
    pub streamons: u64,
    /// STREAMON calls failed with ENOSPC.
    pub enospc: u64,
    /// Control writes: (control id, value, CLOCK_MONOTONIC ns), last 256.
    pub control_writes: Vec<(u32, i64, u64)>,
}

/// Longest kept log of sent frames per node.
pub const SENT_LOG_LEN: usize = 8192;

/// Result of an ioctl.
#[derive(Debug, PartialEq, Eq)]
pub enum Outcome {
    /// Reply with these bytes (empty for write-only ioctls).
    Reply(Vec<u8>),
    /// A blocking DQBUF with nothing ready: park the request.
    WouldBlock,
}

type IoResult = Result<Outcome, i32>;

/// One emulated camera. See the module docs.
#[derive(Debug)]
pub struct Node {
    /// What the camera is.
    pub spec: NodeSpec,
    /// Unplugged devices answer ENODEV.
    pub present: bool,
    width: u32,
    height: u32,
    fps: u32,
    controls: Vec<Ctrl>,
    owner: Option<u64>,
    bufs: Vec<Buf>,
    buf_len: u32,
    streaming: bool,
    queued: VecDeque<u32>,
    done: VecDeque<u32>,
    sequence: u32,
    last_ts: u64,
    /// Injected faults.
    pub faults: Faults,
    /// Counters.
    pub stats: NodeStats,
    /// Frames produced, oldest first (bounded by [`SENT_LOG_LEN`]).
    pub sent: VecDeque<SentFrame>,
    /// Monotonic time of the next frame tick (set at STREAMON).
    pub next_tick_ns: u64,
    now_ns: u64,
}

fn ok_bytes<T: Pod>(v: &T) -> IoResult {
    Ok(Outcome::Reply(wire::bytes(v)))
}

fn arg<T: Pod>(data: &[u8]) -> Result<T, i32> {
    wire::read::<T>(data).ok_or(libc::EFAULT)
}

const CAP_TYPE: u32 = sys::v4l2_buf_type_V4L2_BUF_TYPE_VIDEO_CAPTURE;
const MMAP: u32 = sys::v4l2_memory_V4L2_MEMORY_MMAP;

impl Node {
    /// A freshly plugged-in camera at its default mode.
    pub fn new(spec: NodeSpec) -> Node {
        let (w, h, fps) = spec.default_mode;
        Node {
            spec,
            present: true,
            width: w,
            height: h,
            fps,
            controls: uvc_controls(),
            owner: None,
            bufs: Vec::new(),
            buf_len: 0,
            streaming: false,
            queued: VecDeque::new(),
            done: VecDeque::new(),
            sequence: 0,
            last_ts: 0,
            faults: Faults::default(),
            stats: NodeStats::default(),
            sent: VecDeque::new(),
            next_tick_ns: 0,
            now_ns: 0,
        }
    }

    /// Current (width, height, fps).
    pub fn mode(&self) -> (u32, u32, u32) {
        (self.width, self.height, self.fps)
    }

    /// Whether the queue is streaming.
    pub fn streaming(&self) -> bool {
        self.streaming
    }

    /// Frame period at the current interval, ns.
    pub fn period_ns(&self) -> u64 {
        1_000_000_000 / self.fps.max(1) as u64
    }

    /// Current value of a control.
    pub fn control(&self, id: u32) -> Option<i64> {
        self.controls.iter().find(|c| c.id == id).map(|c| c.value)
    }

    /// Buffers allocated.
    pub fn buffer_count(&self) -> usize {
        self.bufs.len()
    }

    /// Whether any buffer is done (poll readiness).
    pub fn readable(&self) -> bool {
        !self.done.is_empty()
    }

    /// The buffer, if any, that holds file offset `off`: (index, offset within it).
    pub fn buffer_at(&self, off: u64) -> Option<(usize, u64)> {
        let stride = self.spec.buffer_stride();
        let i = (off / stride) as usize;
        (i < self.bufs.len()).then_some((i, off % stride))
    }

    /// Sets the time the next ioctl happens at (for the control-write log and STREAMON).
    pub fn set_now(&mut self, now_ns: u64) {
        self.now_ns = now_ns;
    }

    /// `poll` mask for file handle `fh`: POLLIN|POLLRDNORM when a buffer is
    /// done, POLLERR when not streaming or not the owner, POLLERR|POLLHUP when unplugged.
    pub fn poll_mask(&self, fh: u64) -> u32 {
        if !self.present {
            return (libc::POLLERR | libc::POLLHUP | libc::POLLPRI) as u32;
        }
        if !self.streaming || self.owner != Some(fh) {
            return libc::POLLERR as u32;
        }
        if self.readable() { (libc::POLLIN | libc::POLLRDNORM) as u32 } else { 0 }
    }

    /// The file handle is closed: if it owned the queue, streaming stops and
    /// the buffers are freed.
    pub fn release(&mut self, fh: u64) {
        if self.owner == Some(fh) {
            self.stream_off();
            self.bufs.clear();
            self.owner = None;
        }
    }

    fn stream_off(&mut self) {
        self.streaming = false;
        self.queued.clear();
        self.done.clear();
        for b in &mut self.bufs {
            b.state = BufState::Dequeued;
        }
    }

    fn check_owner(&mut self, fh: u64) -> Result<(), i32> {
        match self.owner {
            Some(o) if o != fh => Err(libc::EBUSY),
            _ => Ok(()),
        }
    }

    /// Answers one ioctl. `nonblock` is whether the file was opened O_NONBLOCK.
    pub fn ioctl(&mut self, fh: u64, nonblock: bool, cmd: u32, data: &[u8], mem: &dyn ClientMem) -> IoResult {
        if !self.present {
            return Err(libc::ENODEV);
        }
        let cmd = cmd as vidioc::_IOC_TYPE;
        match cmd {
            vidioc::VIDIOC_QUERYCAP => self.querycap(),
            vidioc::VIDIOC_ENUM_FMT => self.enum_fmt(arg(data)?),
            vidioc::VIDIOC_ENUM_FRAMESIZES => self.enum_framesizes(arg(data)?),
            vidioc::VIDIOC_ENUM_FRAMEINTERVALS => self.enum_frameintervals(arg(data)?),
            vidioc::VIDIOC_G_FMT => self.g_fmt(arg(data)?),
            vidioc::VIDIOC_TRY_FMT => self.try_fmt(arg(data)?, false),
            vidioc::VIDIOC_S_FMT => {
                self.check_owner(fh)?;
                self.try_fmt(arg(data)?, true)
            }
            vidioc::VIDIOC_G_PARM => self.g_parm(arg(data)?),
            vidioc::VIDIOC_S_PARM => {
                self.check_owner(fh)?;
                self.s_parm(arg(data)?)
            }
            vidioc::VIDIOC_ENUMINPUT => self.enum_input(arg(data)?),
            vidioc::VIDIOC_G_INPUT => ok_bytes(&0i32),
            vidioc::VIDIOC_S_INPUT => {
                let i: i32 = arg(data)?;
                if i == 0 { ok_bytes(&0i32) } else { Err(libc::EINVAL) }
            }
            vidioc::VIDIOC_QUERYCTRL => self.queryctrl(arg(data)?),
            vidioc::VIDIOC_QUERY_EXT_CTRL => self.query_ext_ctrl(arg(data)?),
            vidioc::VIDIOC_QUERYMENU => self.querymenu(arg(data)?),
            vidioc::VIDIOC_G_CTRL => {
                let mut c: sys::v4l2_control = arg(data)?;
                c.value = self.get_ctrl(c.id)? as i32;
                ok_bytes(&c)
            }
            vidioc::VIDIOC_S_CTRL => {
                let mut c: sys::v4l2_control = arg(data)?;
                c.value = self.set_ctrl(c.id, c.value as i64)? as i32;
                ok_bytes(&c)
            }
            vidioc::VIDIOC_G_EXT_CTRLS | vidioc::VIDIOC_S_EXT_CTRLS | vidioc::VIDIOC_TRY_EXT_CTRLS => {
                self.ext_ctrls(cmd, arg(data)?, mem)
            }
            vidioc::VIDIOC_REQBUFS => self.reqbufs(fh, arg(data)?),
            vidioc::VIDIOC_QUERYBUF => {
                let b: sys::v4l2_buffer = arg(data)?;
                let out = self.buffer_info(b)?;
                ok_bytes(&out)
            }
            vidioc::VIDIOC_QBUF => self.qbuf(fh, arg(data)?),
            vidioc::VIDIOC_DQBUF => self.dqbuf(fh, nonblock, arg(data)?),
            vidioc::VIDIOC_STREAMON => self.streamon(fh, arg(data)?),
            vidioc::VIDIOC_STREAMOFF => {
                let t: i32 = arg(data)?;
                if t as u32 != CAP_TYPE {
                    return Err(libc::EINVAL);
                }
                self.check_owner(fh)?;
                self.stream_off();
                Ok(Outcome::Reply(Vec::new()))
            }
            _ => Err(libc::ENOTTY),
        }
    }

    fn querycap(&self) -> IoResult {
        let mut c: sys::v4l2_capability = wire::zeroed();
        wire::put_str(&mut c.driver, "uvcvideo");
        wire::put_str(&mut c.card, &self.spec.card);
        wire::put_str(&mut c.bus_info, &self.spec.bus_info);
        c.version = (6 << 16) | (1 << 8);
        c.device_caps = sys::V4L2_CAP_VIDEO_CAPTURE | sys::V4L2_CAP_STREAMING | sys::V4L2_CAP_EXT_PIX_FORMAT;
        c.capabilities = c.device_caps | sys::V4L2_CAP_DEVICE_CAPS;
        ok_bytes(&c)
    }

    fn enum_fmt(&self, mut f: sys::v4l2_fmtdesc) -> IoResult {
        if f.type_ != CAP_TYPE || f.index != 0 {
            return Err(libc::EINVAL);
        }
        f.flags = sys::V4L2_FMT_FLAG_COMPRESSED;
        wire::put_str(&mut f.description, "Motion-JPEG");
        f.pixelformat = PIX_FMT_MJPEG;
        f.mbus_code = 0;
        ok_bytes(&f)
    }

    fn enum_framesizes(&self, mut f: sys::v4l2_frmsizeenum) -> IoResult {
        if f.pixel_format != PIX_FMT_MJPEG {
            return Err(libc::EINVAL);
        }
        let m = self.spec.modes.get(f.index as usize).ok_or(libc::EINVAL)?;
        f.type_ = sys::v4l2_frmsizetypes_V4L2_FRMSIZE_TYPE_DISCRETE;
        f.__bindgen_anon_1.discrete = sys::v4l2_frmsize_discrete { width: m.width, height: m.height };
        ok_bytes(&f)
    }

    fn enum_frameintervals(&self, mut f: sys::v4l2_frmivalenum) -> IoResult {
        if f.pixel_format != PIX_FMT_MJPEG {
            return Err(libc::EINVAL);
        }
        let m = self.spec.modes.iter().find(|m| m.width == f.width && m.height == f.height).ok_or(libc::EINVAL)?;
        let fps = *m.fps.get(f.index as usize).ok_or(libc::EINVAL)?;
        f.type_ = sys::v4l2_frmivaltypes_V4L2_FRMIVAL_TYPE_DISCRETE;
        f.__bindgen_anon_1.discrete = sys::v4l2_fract { numerator: 1, denominator: fps };
        ok_bytes(&f)
    }

    fn fill_pix(&self, f: &mut sys::v4l2_format, w: u32, h: u32) {
        let mut pix: sys::v4l2_pix_format = {
            // SAFETY: reading the pix member of a zeroed/user union is reading integers.
            unsafe { f.fmt.pix }
        };
        pix.width = w;
        pix.height = h;
        pix.pixelformat = PIX_FMT_MJPEG;
        pix.field = sys::v4l2_field_V4L2_FIELD_NONE;
        pix.bytesperline = 0;
        pix.sizeimage = sizeimage(w, h);
        pix.colorspace = sys::v4l2_colorspace_V4L2_COLORSPACE_SRGB;
        pix.priv_ = 0;
        pix.flags = 0;
        pix.__bindgen_anon_1.ycbcr_enc = 0;
        pix.quantization = 0;
        pix.xfer_func = 0;
        f.fmt.pix = pix;
    }

    fn g_fmt(&self, mut f: sys::v4l2_format) -> IoResult {
        if f.type_ != CAP_TYPE {
            return Err(libc::EINVAL);
        }
        f.fmt.raw_data = [0; 200];
        self.fill_pix(&mut f, self.width, self.height);
        ok_bytes(&f)
    }

    /// The supported size nearest to the request (as uvc_v4l2_try_format does).
    fn nearest_size(&self, w: u32, h: u32) -> (u32, u32) {
        if let Some((aw, ah, _)) = self.faults.adjust {
            return (aw, ah);
        }
        let mut best = (self.width, self.height);
        let mut best_d = u64::MAX;
        for m in &self.spec.modes {
            let d = (m.width as i64 - w as i64).unsigned_abs() * (m.height as i64 - h as i64).unsigned_abs()
                + (m.width as i64 - w as i64).unsigned_abs()
                + (m.height as i64 - h as i64).unsigned_abs();
            if d < best_d {
                best_d = d;
                best = (m.width, m.height);
            }
        }
        best
    }

    fn try_fmt(&mut self, mut f: sys::v4l2_format, set: bool) -> IoResult {
        if f.type_ != CAP_TYPE {
            return Err(libc::EINVAL);
        }
        // SAFETY: the union's pix member is plain integers.
        let pix = unsafe { f.fmt.pix };
        // Only MJPEG: uvcvideo falls back to the first format for unknown fourccs.
        let (w, h) = self.nearest_size(pix.width, pix.height);
        if set {
            if !self.bufs.is_empty() || self.streaming {
                return Err(libc::EBUSY);
            }
            self.width = w;
            self.height = h;
            let fps_ok = self.mode_fps(w, h);
            if !fps_ok.contains(&self.fps) {
                self.fps = fps_ok.first().copied().unwrap_or(30);
            }
        }
        f.fmt.raw_data = [0; 200];
        self.fill_pix(&mut f, w, h);
        ok_bytes(&f)
    }

    fn mode_fps(&self, w: u32, h: u32) -> Vec<u32> {
        self.spec.modes.iter().find(|m| m.width == w && m.height == h).map(|m| m.fps.clone()).unwrap_or_default()
    }

    fn fill_parm(&self, p: &mut sys::v4l2_streamparm) {
        p.parm.raw_data = [0; 200];
        let cap = sys::v4l2_captureparm {
            capability: sys::V4L2_CAP_TIMEPERFRAME,
            capturemode: 0,
            timeperframe: sys::v4l2_fract { numerator: 1, denominator: self.fps },
            extendedmode: 0,
            readbuffers: 0,
            reserved: [0; 4],
        };
        p.parm.capture = cap;
    }

    fn g_parm(&self, mut p: sys::v4l2_streamparm) -> IoResult {
        if p.type_ != CAP_TYPE {
            return Err(libc::EINVAL);
        }
        self.fill_parm(&mut p);
        ok_bytes(&p)
    }

    fn s_parm(&mut self, mut p: sys::v4l2_streamparm) -> IoResult {
        if p.type_ != CAP_TYPE {
            return Err(libc::EINVAL);
        }
        if self.streaming {
            return Err(libc::EBUSY);
        }
        // SAFETY: the union's capture member is plain integers.
        let tpf = unsafe { p.parm.capture.timeperframe };
        let offered = self.mode_fps(self.width, self.height);
        let wanted = if tpf.numerator == 0 || tpf.denominator == 0 {
            offered.first().copied().unwrap_or(30) as f64
        } else {
            tpf.denominator as f64 / tpf.numerator as f64
        };
        let chosen = if let Some((_, _, f)) = self.faults.adjust {
            f
        } else {
            // The nearest interval, as uvc_v4l2_set_streamparm does.
            offered
                .iter()
                .copied()
                .min_by(|a, b| {
                    let da = (1.0 / *a as f64 - 1.0 / wanted).abs();
                    let db = (1.0 / *b as f64 - 1.0 / wanted).abs();
                    da.total_cmp(&db)
                })
                .unwrap_or(self.fps)
        };
        self.fps = chosen;
        self.fill_parm(&mut p);
        ok_bytes(&p)
    }

    fn enum_input(&self, mut i: sys::v4l2_input) -> IoResult {
        if i.index != 0 {
            return Err(libc::EINVAL);
        }
        wire::put_str(&mut i.name, "Camera 1");
        i.type_ = 2; // V4L2_INPUT_TYPE_CAMERA
        ok_bytes(&i)
    }

    fn find_ctrl(&self, id: u32) -> Option<usize> {
        self.controls.iter().position(|c| c.id == id)
    }

    /// The control for a QUERYCTRL id, honouring `V4L2_CTRL_FLAG_NEXT_CTRL`.
    fn query_target(&self, id: u32) -> Result<usize, i32> {
        if id & sys::V4L2_CTRL_FLAG_NEXT_CTRL != 0 {
            let base = id & sys::V4L2_CTRL_ID_MASK;
            self.controls.iter().position(|c| c.id > base).ok_or(libc::EINVAL)
        } else {
            self.find_ctrl(id).ok_or(libc::EINVAL)
        }
    }

    fn ctrl_flags(&self, c: &Ctrl) -> u32 {
        let mut f = 0;
        if let Some((master, v)) = c.active_when
            && self.control(master) != Some(v)
        {
            f |= sys::V4L2_CTRL_FLAG_INACTIVE;
        }
        f
    }

    fn ctrl_type(c: &Ctrl) -> u32 {
        match c.kind {
            CtrlKind::Int => sys::v4l2_ctrl_type_V4L2_CTRL_TYPE_INTEGER,
            CtrlKind::Bool => sys::v4l2_ctrl_type_V4L2_CTRL_TYPE_BOOLEAN,
            CtrlKind::Menu(_) => sys::v4l2_ctrl_type_V4L2_CTRL_TYPE_MENU,
        }
    }

    fn queryctrl(&self, mut q: sys::v4l2_queryctrl) -> IoResult {
        let c = &self.controls[self.query_target(q.id)?];
        q.id = c.id;
        q.type_ = Self::ctrl_type(c);
        wire::put_str(&mut q.name, c.name);
        q.minimum = c.min as i32;
        q.maximum = c.max as i32;
        q.step = c.step as i32;
        q.default_value = c.default as i32;
        q.flags = self.ctrl_flags(c);
        q.reserved = [0; 2];
        ok_bytes(&q)
    }

    fn query_ext_ctrl(&self, mut q: sys::v4l2_query_ext_ctrl) -> IoResult {
        // NEXT_COMPOUND alone asks for compound controls only: we have none.
        let id = q.id;
        let next = id & (sys::V4L2_CTRL_FLAG_NEXT_CTRL | sys::V4L2_CTRL_FLAG_NEXT_COMPOUND);
        let target = if next == sys::V4L2_CTRL_FLAG_NEXT_COMPOUND {
            return Err(libc::EINVAL);
        } else if next != 0 {
            self.query_target((id & sys::V4L2_CTRL_ID_MASK) | sys::V4L2_CTRL_FLAG_NEXT_CTRL)?
        } else {
            self.query_target(id)?
        };
        let c = &self.controls[target];
        q.id = c.id;
        q.type_ = Self::ctrl_type(c);
        wire::put_cstr(&mut q.name, c.name);
        q.minimum = c.min;
        q.maximum = c.max;
        q.step = c.step as u64;
        q.default_value = c.default;
        q.flags = self.ctrl_flags(c);
        q.elem_size = 4;
        q.elems = 1;
        q.nr_of_dims = 0;
        q.dims = [0; 4];
        q.reserved = [0; 32];
        ok_bytes(&q)
    }

    fn querymenu(&self, mut m: sys::v4l2_querymenu) -> IoResult {
        let c = &self.controls[self.find_ctrl(m.id).ok_or(libc::EINVAL)?];
        let CtrlKind::Menu(items) = c.kind else {
            return Err(libc::EINVAL);
        };
        let name = items.iter().find(|(v, _)| *v == m.index as i64).map(|(_, n)| *n).ok_or(libc::EINVAL)?;
        let mut raw = [0u8; 32];
        wire::put_str(&mut raw, name);
        m.__bindgen_anon_1.name = raw;
        m.reserved = 0;
        ok_bytes(&m)
    }

    fn get_ctrl(&self, id: u32) -> Result<i64, i32> {
        self.control(id).ok_or(libc::EINVAL)
    }

    /// Sets a control as uvcvideo does: integers are clamped and rounded to
    /// the step, booleans clamped, menus checked; returns the value set.
    fn set_ctrl(&mut self, id: u32, value: i64) -> Result<i64, i32> {
        let i = self.find_ctrl(id).ok_or(libc::EINVAL)?;
        let v = self.validate_ctrl(i, value)?;
        self.controls[i].value = v;
        if self.stats.control_writes.len() >= 256 {
            self.stats.control_writes.remove(0);
        }
        self.stats.control_writes.push((id, v, self.now_ns));
        Ok(v)
    }

    fn validate_ctrl(&self, i: usize, value: i64) -> Result<i64, i32> {
        let c = &self.controls[i];
        if self.ctrl_flags(c) & sys::V4L2_CTRL_FLAG_INACTIVE != 0 {
            return Err(libc::EACCES);
        }
        Ok(match c.kind {
            CtrlKind::Int => {
                let v = value.clamp(c.min, c.max);
                let step = c.step.max(1);
                c.min + ((v - c.min + step / 2) / step) * step
            }
            .min(c.max),
            CtrlKind::Bool => value.clamp(0, 1),
            CtrlKind::Menu(items) => {
                if !items.iter().any(|(v, _)| *v == value) {
                    return Err(libc::ERANGE);
                }
                value
            }
        })
    }

    fn ext_ctrls(&mut self, cmd: vidioc::_IOC_TYPE, mut ec: sys::v4l2_ext_controls, mem: &dyn ClientMem) -> IoResult {
        const MAX_CTRLS: u32 = 1024;
        if ec.count == 0 {
            return ok_bytes(&ec);
        }
        if ec.count > MAX_CTRLS {
            return Err(libc::E2BIG);
        }
        // SAFETY: both members of the union are u32.
        let which = unsafe { ec.__bindgen_anon_1.which };
        let elem = std::mem::size_of::<sys::v4l2_ext_control>();
        let addr = ec.controls as u64;
        let raw = mem.read(addr, elem * ec.count as usize)?;
        let mut ctrls: Vec<sys::v4l2_ext_control> = Vec::with_capacity(ec.count as usize);
        for k in 0..ec.count as usize {
            ctrls.push(wire::read(&raw[k * elem..]).ok_or(libc::EFAULT)?);
        }
        // Validate all first, as the kernel does. (An ioctl that fails copies
        // nothing back through FUSE, so `error_idx` cannot be reported.)
        for c in &ctrls {
            let Some(i) = self.find_ctrl(c.id) else {
                return Err(libc::EINVAL);
            };
            if which != sys::V4L2_CTRL_WHICH_CUR_VAL && which != (c.id & 0x0fff_0000) {
                return Err(libc::EINVAL);
            }
            if cmd != vidioc::VIDIOC_G_EXT_CTRLS {
                // SAFETY: value is the s32 member of the union; integer controls use it.
                let v = unsafe { c.__bindgen_anon_1.value } as i64;
                self.validate_ctrl(i, v)?;
            }
        }
        for c in ctrls.iter_mut() {
            match cmd {
                vidioc::VIDIOC_G_EXT_CTRLS => c.__bindgen_anon_1.value = self.get_ctrl(c.id)? as i32,
                vidioc::VIDIOC_S_EXT_CTRLS => {
                    // SAFETY: as above.
                    let v = unsafe { c.__bindgen_anon_1.value } as i64;
                    c.__bindgen_anon_1.value = self.set_ctrl(c.id, v)? as i32;
                }
                _ => {
                    // SAFETY: as above.
                    let v = unsafe { c.__bindgen_anon_1.value } as i64;
                    let i = self.find_ctrl(c.id).ok_or(libc::EINVAL)?;
                    c.__bindgen_anon_1.value = self.validate_ctrl(i, v)? as i32;
                }
            }
        }
        let mut out = Vec::with_capacity(raw.len());
        for c in &ctrls {
            out.extend_from_slice(&wire::bytes(c));
        }
        mem.write(addr, &out)?;
        ec.error_idx = 0;
        ok_bytes(&ec)
    }

    fn reqbufs(&mut self, fh: u64, mut r: sys::v4l2_requestbuffers) -> IoResult {
        if r.type_ != CAP_TYPE || r.memory != MMAP {
            return Err(libc::EINVAL);
        }
        self.check_owner(fh)?;
        if self.streaming {
            return Err(libc::EBUSY);
        }
        self.bufs.clear();
        self.queued.clear();
        self.done.clear();
        if r.count == 0 {
            self.owner = None;
        } else {
            let n = r.count.clamp(MIN_BUFFERS, MAX_BUFFERS);
            let stride = self.spec.buffer_stride();
            self.buf_len = round_page(sizeimage(self.width, self.height));
            self.bufs = (0..n)
                .map(|i| Buf {
                    state: BufState::Dequeued,
                    bytesused: 0,
                    sequence: 0,
                    ts_ns: 0,
                    error: false,
                    offset: i as u64 * stride,
                })
                .collect();
            self.owner = Some(fh);
            r.count = n;
        }
        r.capabilities = sys::V4L2_BUF_CAP_SUPPORTS_MMAP;
        r.flags = 0;
        r.reserved = [0; 3];
        ok_bytes(&r)
    }

    /// Length of each buffer (the current `sizeimage`, page-aligned).
    pub fn buffer_len(&self) -> u32 {
        self.buf_len
    }

    fn buffer_info(&self, req: sys::v4l2_buffer) -> Result<sys::v4l2_buffer, i32> {
        if req.type_ != CAP_TYPE {
            return Err(libc::EINVAL);
        }
        let b = self.bufs.get(req.index as usize).ok_or(libc::EINVAL)?;
        let mut out: sys::v4l2_buffer = wire::zeroed();
        out.index = req.index;
        out.type_ = CAP_TYPE;
        out.memory = MMAP;
        out.length = self.buf_len;
        out.m.offset = b.offset as u32;
        out.field = sys::v4l2_field_V4L2_FIELD_NONE;
        out.flags = sys::V4L2_BUF_FLAG_TIMESTAMP_MONOTONIC | sys::V4L2_BUF_FLAG_TSTAMP_SRC_SOE;
        match b.state {
            BufState::Queued | BufState::Filling => out.flags |= sys::V4L2_BUF_FLAG_QUEUED,
            BufState::Done => out.flags |= sys::V4L2_BUF_FLAG_DONE,
            BufState::Dequeued => {}
        }
        if b.state == BufState::Done || b.state == BufState::Dequeued {
            out.bytesused = b.bytesused;
            out.sequence = b.sequence;
            out.timestamp.tv_sec = (b.ts_ns / 1_000_000_000) as _;
            out.timestamp.tv_usec = ((b.ts_ns % 1_000_000_000) / 1000) as _;
            if b.error {
                out.flags |= sys::V4L2_BUF_FLAG_ERROR;
            }
        }
        Ok(out)
    }

    fn qbuf(&mut self, fh: u64, b: sys::v4l2_buffer) -> IoResult {
        if b.type_ != CAP_TYPE || b.memory != MMAP {
            return Err(libc::EINVAL);
        }
        if self.owner != Some(fh) {
            return Err(if self.owner.is_some() { libc::EBUSY } else { libc::EINVAL });
        }
        let buf = self.bufs.get_mut(b.index as usize).ok_or(libc::EINVAL)?;
        if buf.state != BufState::Dequeued {
            return Err(libc::EINVAL);
        }
        buf.state = BufState::Queued;
        self.queued.push_back(b.index);
        let out = self.buffer_info(b)?;
        ok_bytes(&out)
    }

    fn dqbuf(&mut self, fh: u64, nonblock: bool, b: sys::v4l2_buffer) -> IoResult {
        if b.type_ != CAP_TYPE || b.memory != MMAP {
            return Err(libc::EINVAL);
        }
        if self.owner != Some(fh) {
            return Err(if self.owner.is_some() { libc::EBUSY } else { libc::EINVAL });
        }
        if !self.streaming {
            return Err(libc::EINVAL);
        }
        let Some(index) = self.done.pop_front() else {
            return if nonblock { Err(libc::EAGAIN) } else { Ok(Outcome::WouldBlock) };
        };
        let mut req = b;
        req.index = index;
        let out = self.buffer_info(req)?;
        if let Some(buf) = self.bufs.get_mut(index as usize) {
            buf.state = BufState::Dequeued;
        }
        ok_bytes(&out)
    }

    fn streamon(&mut self, fh: u64, t: i32) -> IoResult {
        if t as u32 != CAP_TYPE {
            return Err(libc::EINVAL);
        }
        if self.owner != Some(fh) {
            return Err(if self.owner.is_some() { libc::EBUSY } else { libc::EINVAL });
        }
        if self.streaming {
            return Ok(Outcome::Reply(Vec::new()));
        }
        if self.bufs.is_empty() {
            return Err(libc::EINVAL);
        }
        if self.faults.take_enospc() {
            self.stats.enospc += 1;
            return Err(libc::ENOSPC);
        }
        self.streaming = true;
        self.sequence = 0;
        self.stats.streamons += 1;
        self.next_tick_ns = self.now_ns + self.period_ns();
        Ok(Outcome::Reply(Vec::new()))
    }

    fn log_sent(&mut self, f: SentFrame) {
        if self.sent.len() >= SENT_LOG_LEN {
            self.sent.pop_front();
        }
        self.sent.push_back(f);
    }

    /// A frame tick at `tick_ns`: decides what happens to the frame. A
    /// returned `Fill` buffer is in state `Filling` until [`Node::finish_frame`].
    pub fn begin_frame(&mut self, tick_ns: u64, jitter_ns: i64) -> FrameAction {
        if !self.present || !self.streaming || self.faults.silent {
            return FrameAction::Idle;
        }
        let sequence = self.sequence;
        self.sequence = self.sequence.wrapping_add(1);
        if self.faults.take_drop() {
            self.stats.dropped_injected += 1;
            self.log_sent(SentFrame { sequence, ts_ns: 0, bytes: 0, delivered: false, corrupt: false, error: false });
            return FrameAction::Lost { sequence, reason: LostReason::Injected };
        }
        let Some(index) = self.queued.pop_front() else {
            self.stats.dropped_no_buffer += 1;
            self.log_sent(SentFrame { sequence, ts_ns: 0, bytes: 0, delivered: false, corrupt: false, error: false });
            return FrameAction::Lost { sequence, reason: LostReason::NoBuffer };
        };
        let ts = ((tick_ns as i64).saturating_add(jitter_ns).max(0) as u64).max(self.last_ts + 1_000);
        // Timestamps are microsecond-resolution in struct timeval: report what the client will see.
        let ts = ts / 1000 * 1000;
        self.last_ts = ts;
        let corrupt = self.faults.take_corrupt();
        let error = self.faults.take_error();
        let Some(buf) = self.bufs.get_mut(index as usize) else {
            return FrameAction::Idle;
        };
        buf.state = BufState::Filling;
        FrameAction::Fill {
            index,
            offset: buf.offset,
            sequence,
            ts_ns: ts,
            corrupt,
            error,
            width: self.width,
            height: self.height,
            capacity: self.buf_len,
        }
    }

    /// The producer has written `bytesused` bytes of the frame into buffer
    /// `index`: it becomes done (unless streaming stopped meanwhile).
    pub fn finish_frame(&mut self, index: u32, sequence: u32, ts_ns: u64, bytesused: u32, corrupt: bool, error: bool) {
        let streaming = self.streaming && self.present;
        let Some(buf) = self.bufs.get_mut(index as usize) else {
            return;
        };
        if buf.state != BufState::Filling {
            return;
        }
        if !streaming {
            buf.state = BufState::Dequeued;
            return;
        }
        buf.state = BufState::Done;
        buf.bytesused = bytesused;
        buf.sequence = sequence;
        buf.ts_ns = ts_ns;
        buf.error = error;
        self.done.push_back(index);
        self.stats.delivered += 1;
        if corrupt {
            self.stats.corrupted += 1;
        }
        if error {
            self.stats.errored += 1;
        }
        self.log_sent(SentFrame { sequence, ts_ns, bytes: bytesused, delivered: true, corrupt, error });
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    struct NoMem;
    impl ClientMem for NoMem {
        fn read(&self, _: u64, _: usize) -> Result<Vec<u8>, i32> {
            Err(libc::EFAULT)
        }
        fn write(&self, _: u64, _: &[u8]) -> Result<(), i32> {
            Err(libc::EFAULT)
        }
    }

    fn node() -> Node {
        Node::new(NodeSpec::kiyo_like("FC0001", "0000:00:14.0", 1))
    }

    fn call<T: Pod>(n: &mut Node, fh: u64, cmd: vidioc::_IOC_TYPE, v: &T) -> Result<Vec<u8>, i32> {
        match n.ioctl(fh, true, cmd as u32, &wire::bytes(v), &NoMem)? {
            Outcome::Reply(b) => Ok(b),
            Outcome::WouldBlock => Err(-1),
        }
    }

    fn reqbufs(n: &mut Node, fh: u64, count: u32) -> Result<u32, i32> {
        let mut r: sys::v4l2_requestbuffers = wire::zeroed();
        r.count = count;
        r.type_ = CAP_TYPE;
        r.memory = MMAP;
        let out: sys::v4l2_requestbuffers = wire::read(&call(n, fh, vidioc::VIDIOC_REQBUFS, &r)?).ok_or(-2)?;
        Ok(out.count)
    }

    fn buf(index: u32) -> sys::v4l2_buffer {
        let mut b: sys::v4l2_buffer = wire::zeroed();
        b.index = index;
        b.type_ = CAP_TYPE;
        b.memory = MMAP;
        b
    }

    #[test]
    fn unknown_ioctl_is_enotty_and_unplugged_is_enodev() {
        let mut n = node();
        assert_eq!(n.ioctl(1, true, 0xdead_beef, &[], &NoMem), Err(libc::ENOTTY));
        n.present = false;
        assert_eq!(n.ioctl(1, true, vidioc::VIDIOC_QUERYCAP as u32, &[0; 104], &NoMem), Err(libc::ENODEV));
    }

    #[test]
    fn queue_state_machine_returns_driver_errnos() {
        let mut n = node();
        let t = CAP_TYPE as i32;
        // STREAMON without buffers.
        assert_eq!(call(&mut n, 1, vidioc::VIDIOC_STREAMON, &t), Err(libc::EINVAL));
        assert_eq!(reqbufs(&mut n, 1, 4), Ok(4));
        // Another handle may not touch the queue.
        assert_eq!(reqbufs(&mut n, 2, 4), Err(libc::EBUSY));
        assert_eq!(call(&mut n, 2, vidioc::VIDIOC_QBUF, &buf(0)), Err(libc::EBUSY));
        // Out of range and double queue.
        assert_eq!(call(&mut n, 1, vidioc::VIDIOC_QBUF, &buf(9)), Err(libc::EINVAL));
        assert!(call(&mut n, 1, vidioc::VIDIOC_QBUF, &buf(0)).is_ok());
        assert_eq!(call(&mut n, 1, vidioc::VIDIOC_QBUF, &buf(0)), Err(libc::EINVAL));
        // DQBUF before STREAMON.
        assert_eq!(call(&mut n, 1, vidioc::VIDIOC_DQBUF, &buf(0)), Err(libc::EINVAL));
        // S_FMT with buffers allocated is busy.
        let mut f: sys::v4l2_format = wire::zeroed();
        f.type_ = CAP_TYPE;
        assert_eq!(call(&mut n, 1, vidioc::VIDIOC_S_FMT, &f), Err(libc::EBUSY));
        assert!(call(&mut n, 1, vidioc::VIDIOC_STREAMON, &t).is_ok());
        assert_eq!(call(&mut n, 1, vidioc::VIDIOC_DQBUF, &buf(0)), Err(libc::EAGAIN));
        assert_eq!(
            n.ioctl(1, false, vidioc::VIDIOC_DQBUF as u32, &wire::bytes(&buf(0)), &NoMem),
            Ok(Outcome::WouldBlock)
        );
        // A frame arrives.
        let FrameAction::Fill { index, sequence, ts_ns, .. } = n.begin_frame(1_000_000, 0) else { panic!("no fill") };
        n.finish_frame(index, sequence, ts_ns, 1234, false, false);
        assert_ne!(n.poll_mask(1) & libc::POLLIN as u32, 0);
        let out: sys::v4l2_buffer = wire::read(&call(&mut n, 1, vidioc::VIDIOC_DQBUF, &buf(0)).unwrap()).unwrap();
        assert_eq!(out.bytesused, 1234);
        assert_eq!(out.sequence, 0);
        assert_eq!(out.flags & sys::V4L2_BUF_FLAG_TSTAMP_SRC_MASK, sys::V4L2_BUF_FLAG_TSTAMP_SRC_SOE);
        assert_eq!(out.timestamp.tv_usec, 1000);
        // No buffer queued: the next frame is lost and the sequence advances.
        assert!(matches!(n.begin_frame(2_000_000, 0), FrameAction::Lost { sequence: 1, reason: LostReason::NoBuffer }));
        // S_PARM while streaming is busy.
        let mut p: sys::v4l2_streamparm = wire::zeroed();
        p.type_ = CAP_TYPE;
        assert_eq!(call(&mut n, 1, vidioc::VIDIOC_S_PARM, &p), Err(libc::EBUSY));
        n.release(1);
        assert_eq!(reqbufs(&mut n, 2, 4), Ok(4));
    }

    #[test]
    fn format_and_rate_snap_to_offered_modes() {
        let mut n = node();
        let mut f: sys::v4l2_format = wire::zeroed();
        f.type_ = CAP_TYPE;
        f.fmt.pix.width = 1300;
        f.fmt.pix.height = 700;
        f.fmt.pix.pixelformat = PIX_FMT_MJPEG;
        let out: sys::v4l2_format = wire::read(&call(&mut n, 1, vidioc::VIDIOC_S_FMT, &f).unwrap()).unwrap();
        // SAFETY: pix member of a format reply.
        let pix = unsafe { out.fmt.pix };
        assert_eq!((pix.width, pix.height), (1280, 720));
        let mut p: sys::v4l2_streamparm = wire::zeroed();
        p.type_ = CAP_TYPE;
        p.parm.capture.timeperframe = sys::v4l2_fract { numerator: 1, denominator: 50 };
        let out: sys::v4l2_streamparm = wire::read(&call(&mut n, 1, vidioc::VIDIOC_S_PARM, &p).unwrap()).unwrap();
        // SAFETY: capture member of a parm reply.
        assert_eq!(unsafe { out.parm.capture.timeperframe.denominator }, 60);
        n.faults.adjust = Some((640, 480, 30));
        let out: sys::v4l2_format = wire::read(&call(&mut n, 1, vidioc::VIDIOC_S_FMT, &f).unwrap()).unwrap();
        // SAFETY: as above.
        assert_eq!(unsafe { out.fmt.pix.width }, 640);
    }

    #[test]
    fn controls_clamp_round_and_respect_auto_modes() {
        let mut n = node();
        // Exposure is inactive in aperture-priority (auto) mode.
        assert_eq!(n.set_ctrl(CID_EXPOSURE_ABSOLUTE, 80), Err(libc::EACCES));
        assert_eq!(n.set_ctrl(CID_EXPOSURE_AUTO, 2), Err(libc::ERANGE));
        assert_eq!(n.set_ctrl(CID_EXPOSURE_AUTO, 1), Ok(1));
        assert_eq!(n.set_ctrl(CID_EXPOSURE_ABSOLUTE, 80), Ok(80));
        assert_eq!(n.set_ctrl(CID_EXPOSURE_ABSOLUTE, 99_999), Ok(2047));
        assert_eq!(n.set_ctrl(CID_FOCUS_AUTO, 0), Ok(0));
        assert_eq!(n.set_ctrl(CID_FOCUS_ABSOLUTE, 12), Ok(10));
        assert_eq!(n.set_ctrl(0x1234, 1), Err(libc::EINVAL));
    }
}
