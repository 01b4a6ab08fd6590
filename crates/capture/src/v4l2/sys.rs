//! The raw V4L2 calls: every `ioctl`, `mmap` and `poll` of the project's
//! V4L2 source is here, on top of the `v4l` crate's device handle and its
//! `v4l2-sys` structs. Each wrapper returns `io::Error` with the driver's errno.

use std::io;
use std::os::raw::c_void;
use std::path::{Path, PathBuf};
use v4l::v4l_sys as sys;
use v4l::v4l2::vidioc;

/// `V4L2_BUF_TYPE_VIDEO_CAPTURE`.
pub const CAPTURE: u32 = sys::v4l2_buf_type_V4L2_BUF_TYPE_VIDEO_CAPTURE;
/// `V4L2_MEMORY_MMAP`.
pub const MMAP: u32 = sys::v4l2_memory_V4L2_MEMORY_MMAP;

/// What VIDIOC_QUERYCAP says.
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize)]
pub struct Caps {
    /// Driver (`uvcvideo`).
    pub driver: String,
    /// Card name.
    pub card: String,
    /// Bus info (`usb-0000:00:14.0-1`).
    pub bus_info: String,
    /// Device capabilities.
    pub device_caps: u32,
}

/// One control as VIDIOC_QUERYCTRL describes it.
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize)]
pub struct CtrlInfo {
    /// Id.
    pub id: u32,
    /// Kernel name (e.g. `Exposure Time, Absolute`).
    pub name: String,
    /// `V4L2_CTRL_TYPE_*`.
    pub kind: u32,
    /// Minimum.
    pub min: i32,
    /// Maximum.
    pub max: i32,
    /// Step.
    pub step: i32,
    /// Default.
    pub default: i32,
    /// `V4L2_CTRL_FLAG_*`.
    pub flags: u32,
}

/// A dequeued buffer.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Dequeued {
    /// Index.
    pub index: u32,
    /// Bytes of payload.
    pub bytesused: u32,
    /// `V4L2_BUF_FLAG_*`.
    pub flags: u32,
    /// Driver sequence.
    pub sequence: u32,
    /// Timestamp seconds.
    pub sec: i64,
    /// Timestamp microseconds.
    pub usec: i64,
}

fn cstr(b: &[u8]) -> String {
    let end = b.iter().position(|&c| c == 0).unwrap_or(b.len());
    String::from_utf8_lossy(&b[..end]).into_owned()
}

fn zeroed<T>() -> T {
    // SAFETY: used only for v4l2-sys structs below, which are plain integers,
    // arrays, raw pointers and unions thereof, for which all-zero is valid.
    unsafe { std::mem::zeroed() }
}

/// An open V4L2 device (opened O_RDWR | O_NONBLOCK by the `v4l` crate).
pub struct Dev {
    dev: v4l::Device,
    fd: i32,
    /// The path it was opened by (after resolving symlinks).
    pub path: PathBuf,
}

impl std::fmt::Debug for Dev {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Dev").field("fd", &self.fd).field("path", &self.path).finish()
    }
}

impl Dev {
    /// Opens `path`.
    pub fn open(path: &Path) -> io::Result<Dev> {
        let dev = v4l::Device::with_path(path)?;
        let fd = dev.handle().fd();
        Ok(Dev { dev, fd, path: path.to_path_buf() })
    }

    /// The `v4l` crate's device (for its safe enumeration calls).
    pub fn device(&self) -> &v4l::Device {
        &self.dev
    }

    fn ioctl<T>(&self, req: vidioc::_IOC_TYPE, arg: &mut T) -> io::Result<()> {
        // SAFETY: `arg` is a live, exclusively borrowed struct of the type the
        // request number encodes (each caller below pairs them as videodev2.h does).
        unsafe { v4l::v4l2::ioctl(self.fd, req, (arg as *mut T).cast::<c_void>()) }
    }

    /// VIDIOC_QUERYCAP.
    pub fn querycap(&self) -> io::Result<Caps> {
        let mut c: sys::v4l2_capability = zeroed();
        self.ioctl(vidioc::VIDIOC_QUERYCAP, &mut c)?;
        let device_caps = if c.capabilities & sys::V4L2_CAP_DEVICE_CAPS != 0 { c.device_caps } else { c.capabilities };
        Ok(Caps { driver: cstr(&c.driver), card: cstr(&c.card), bus_info: cstr(&c.bus_info), device_caps })
    }

    /// VIDIOC_ENUM_FMT: (fourcc, description).
    pub fn enum_formats(&self) -> io::Result<Vec<(u32, String)>> {
        let mut out = Vec::new();
        for index in 0..64 {
            let mut f: sys::v4l2_fmtdesc = zeroed();
            f.index = index;
            f.type_ = CAPTURE;
            match self.ioctl(vidioc::VIDIOC_ENUM_FMT, &mut f) {
                Ok(()) => out.push((f.pixelformat, cstr(&f.description))),
                Err(e) if e.raw_os_error() == Some(libc::EINVAL) => break,
                Err(e) => return Err(e),
            }
        }
        Ok(out)
    }

    /// VIDIOC_ENUM_FRAMESIZES (discrete sizes; a stepwise range gives its max).
    pub fn enum_sizes(&self, fourcc: u32) -> io::Result<Vec<(u32, u32)>> {
        let mut out = Vec::new();
        for index in 0..256 {
            let mut f: sys::v4l2_frmsizeenum = zeroed();
            f.index = index;
            f.pixel_format = fourcc;
            match self.ioctl(vidioc::VIDIOC_ENUM_FRAMESIZES, &mut f) {
                Ok(()) => {
                    if f.type_ == sys::v4l2_frmsizetypes_V4L2_FRMSIZE_TYPE_DISCRETE {
                        // SAFETY: the driver filled the discrete member (type says so).
                        let d = unsafe { f.__bindgen_anon_1.discrete };
                        out.push((d.width, d.height));
                    } else {
                        // SAFETY: stepwise/continuous fill the stepwise member.
                        let s = unsafe { f.__bindgen_anon_1.stepwise };
                        out.push((s.max_width, s.max_height));
                        break;
                    }
                }
                Err(e) if e.raw_os_error() == Some(libc::EINVAL) => break,
                Err(e) => return Err(e),
            }
        }
        Ok(out)
    }

    /// VIDIOC_ENUM_FRAMEINTERVALS: discrete intervals (numerator, denominator).
    pub fn enum_intervals(&self, fourcc: u32, width: u32, height: u32) -> io::Result<Vec<(u32, u32)>> {
        let mut out = Vec::new();
        for index in 0..64 {
            let mut f: sys::v4l2_frmivalenum = zeroed();
            f.index = index;
            f.pixel_format = fourcc;
            f.width = width;
            f.height = height;
            match self.ioctl(vidioc::VIDIOC_ENUM_FRAMEINTERVALS, &mut f) {
                Ok(()) => {
                    // SAFETY: discrete and stepwise both start with a v4l2_fract.
                    let d = unsafe { f.__bindgen_anon_1.discrete };
                    out.push((d.numerator, d.denominator));
                    if f.type_ != sys::v4l2_frmivaltypes_V4L2_FRMIVAL_TYPE_DISCRETE {
                        break;
                    }
                }
                Err(e) if e.raw_os_error() == Some(libc::EINVAL) => break,
                Err(e) => return Err(e),
            }
        }
        Ok(out)
    }

    /// VIDIOC_S_FMT: returns what the driver granted (width, height, fourcc, sizeimage).
    pub fn s_fmt(&self, width: u32, height: u32, fourcc: u32) -> io::Result<(u32, u32, u32, u32)> {
        let mut f: sys::v4l2_format = zeroed();
        f.type_ = CAPTURE;
        let mut pix: sys::v4l2_pix_format = zeroed();
        pix.width = width;
        pix.height = height;
        pix.pixelformat = fourcc;
        pix.field = sys::v4l2_field_V4L2_FIELD_NONE;
        f.fmt.pix = pix;
        self.ioctl(vidioc::VIDIOC_S_FMT, &mut f)?;
        // SAFETY: a capture format reply fills the pix member.
        let p = unsafe { f.fmt.pix };
        Ok((p.width, p.height, p.pixelformat, p.sizeimage))
    }

    /// VIDIOC_S_PARM with a time per frame; returns the granted one.
    pub fn s_parm(&self, numerator: u32, denominator: u32) -> io::Result<(u32, u32)> {
        let mut p: sys::v4l2_streamparm = zeroed();
        p.type_ = CAPTURE;
        let mut cap: sys::v4l2_captureparm = zeroed();
        cap.timeperframe = sys::v4l2_fract { numerator, denominator };
        p.parm.capture = cap;
        self.ioctl(vidioc::VIDIOC_S_PARM, &mut p)?;
        // SAFETY: a capture parm reply fills the capture member.
        let t = unsafe { p.parm.capture.timeperframe };
        Ok((t.numerator, t.denominator))
    }

    /// All controls, by VIDIOC_QUERYCTRL with `V4L2_CTRL_FLAG_NEXT_CTRL`.
    pub fn query_controls(&self) -> io::Result<Vec<CtrlInfo>> {
        let mut out = Vec::new();
        let mut id = 0u32;
        for _ in 0..1024 {
            let mut q: sys::v4l2_queryctrl = zeroed();
            q.id = id | sys::V4L2_CTRL_FLAG_NEXT_CTRL;
            match self.ioctl(vidioc::VIDIOC_QUERYCTRL, &mut q) {
                Ok(()) => {
                    if q.id <= id {
                        break; // a broken driver that does not advance
                    }
                    id = q.id;
                    if q.type_ == sys::v4l2_ctrl_type_V4L2_CTRL_TYPE_CTRL_CLASS {
                        continue;
                    }
                    out.push(CtrlInfo {
                        id: q.id,
                        name: cstr(&q.name),
                        kind: q.type_,
                        min: q.minimum,
                        max: q.maximum,
                        step: q.step,
                        default: q.default_value,
                        flags: q.flags,
                    });
                }
                Err(e) if e.raw_os_error() == Some(libc::EINVAL) => break,
                Err(e) => return Err(e),
            }
        }
        Ok(out)
    }

    fn ext_ctrl(&self, req: vidioc::_IOC_TYPE, id: u32, value: i32) -> io::Result<i32> {
        let mut c: sys::v4l2_ext_control = zeroed();
        c.id = id;
        c.size = 0; // integer controls: size 0, value in `value`
        c.__bindgen_anon_1.value = value;
        let mut cs: sys::v4l2_ext_controls = zeroed();
        cs.__bindgen_anon_1.which = sys::V4L2_CTRL_WHICH_CUR_VAL;
        cs.count = 1;
        cs.controls = &mut c;
        self.ioctl(req, &mut cs)?;
        // SAFETY: integer controls are returned in the s32 member.
        Ok(unsafe { c.__bindgen_anon_1.value })
    }

    /// VIDIOC_S_EXT_CTRLS of one integer/boolean/menu control; returns the value the driver kept.
    pub fn set_control(&self, id: u32, value: i32) -> io::Result<i32> {
        self.ext_ctrl(vidioc::VIDIOC_S_EXT_CTRLS, id, value)
    }

    /// VIDIOC_G_EXT_CTRLS of one control.
    pub fn get_control(&self, id: u32) -> io::Result<i32> {
        self.ext_ctrl(vidioc::VIDIOC_G_EXT_CTRLS, id, 0)
    }

    /// VIDIOC_REQBUFS (MMAP); returns the count granted.
    pub fn reqbufs(&self, count: u32) -> io::Result<u32> {
        let mut r: sys::v4l2_requestbuffers = zeroed();
        r.count = count;
        r.type_ = CAPTURE;
        r.memory = MMAP;
        self.ioctl(vidioc::VIDIOC_REQBUFS, &mut r)?;
        Ok(r.count)
    }

    /// VIDIOC_QUERYBUF: (offset, length).
    pub fn querybuf(&self, index: u32) -> io::Result<(u32, u32)> {
        let mut b: sys::v4l2_buffer = zeroed();
        b.index = index;
        b.type_ = CAPTURE;
        b.memory = MMAP;
        self.ioctl(vidioc::VIDIOC_QUERYBUF, &mut b)?;
        // SAFETY: MMAP buffers report their offset in `m.offset`.
        Ok((unsafe { b.m.offset }, b.length))
    }

    /// VIDIOC_QBUF.
    pub fn qbuf(&self, index: u32) -> io::Result<()> {
        let mut b: sys::v4l2_buffer = zeroed();
        b.index = index;
        b.type_ = CAPTURE;
        b.memory = MMAP;
        self.ioctl(vidioc::VIDIOC_QBUF, &mut b)
    }

    /// VIDIOC_DQBUF (non-blocking: EAGAIN when nothing is ready).
    pub fn dqbuf(&self) -> io::Result<Dequeued> {
        let mut b: sys::v4l2_buffer = zeroed();
        b.type_ = CAPTURE;
        b.memory = MMAP;
        self.ioctl(vidioc::VIDIOC_DQBUF, &mut b)?;
        Ok(Dequeued {
            index: b.index,
            bytesused: b.bytesused,
            flags: b.flags,
            sequence: b.sequence,
            sec: b.timestamp.tv_sec,
            usec: b.timestamp.tv_usec,
        })
    }

    /// VIDIOC_STREAMON.
    pub fn streamon(&self) -> io::Result<()> {
        let mut t = CAPTURE as i32;
        self.ioctl(vidioc::VIDIOC_STREAMON, &mut t)
    }

    /// VIDIOC_STREAMOFF.
    pub fn streamoff(&self) -> io::Result<()> {
        let mut t = CAPTURE as i32;
        self.ioctl(vidioc::VIDIOC_STREAMOFF, &mut t)
    }

    /// `poll` for POLLIN; returns `revents` (0 on timeout).
    pub fn poll(&self, timeout_ms: i32) -> io::Result<i16> {
        let mut p = libc::pollfd { fd: self.fd, events: libc::POLLIN, revents: 0 };
        loop {
            // SAFETY: one valid pollfd.
            let n = unsafe { libc::poll(&mut p, 1, timeout_ms) };
            if n < 0 {
                let e = io::Error::last_os_error();
                if e.kind() == io::ErrorKind::Interrupted {
                    continue;
                }
                return Err(e);
            }
            return Ok(if n == 0 { 0 } else { p.revents });
        }
    }

    /// Maps buffer `(offset, length)` shared, read-only.
    pub fn map(&self, offset: u32, length: u32) -> io::Result<Mapping> {
        // SAFETY: a fresh mapping chosen by the kernel; the fd is open; the
        // mapping is owned by the returned Mapping and unmapped on drop.
        let ptr = unsafe {
            v4l::v4l2::mmap(
                std::ptr::null_mut(),
                length as usize,
                libc::PROT_READ,
                libc::MAP_SHARED,
                self.fd,
                offset as libc::off_t,
            )
        }?;
        Ok(Mapping { ptr: ptr.cast::<u8>(), len: length as usize })
    }
}

/// A shared read-only mapping of one driver buffer.
#[derive(Debug)]
pub struct Mapping {
    ptr: *mut u8,
    len: usize,
}

// SAFETY: the mapping is plain memory owned by this value; it is only read
// through `bytes`, and only the capture thread that owns the source uses it.
unsafe impl Send for Mapping {}

impl Mapping {
    /// The first `n` bytes (at most the mapping's length).
    pub fn bytes(&self, n: usize) -> &[u8] {
        // SAFETY: ptr..ptr+len is a live mapping for the lifetime of self.
        unsafe { std::slice::from_raw_parts(self.ptr, n.min(self.len)) }
    }
    /// Length of the mapping.
    pub fn len(&self) -> usize {
        self.len
    }
    /// Whether the mapping is empty.
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }
}

impl Drop for Mapping {
    fn drop(&mut self) {
        // SAFETY: unmapping exactly the region mmap returned.
        if let Err(e) = unsafe { v4l::v4l2::munmap(self.ptr.cast::<c_void>(), self.len) } {
            tracing::warn!("munmap of a V4L2 buffer failed: {e}");
        }
    }
}
