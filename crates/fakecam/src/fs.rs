//! The FUSE filesystem that makes emulated cameras look like `/dev`.
//!
//! Layout of the mount (it mirrors `/dev`, so a dev root can point at it):
//!
//! ```text
//! <mnt>/video<N>                         one per present camera (regular files answering V4L2 ioctls)
//! <mnt>/v4l/by-id/<by_id name>          -> ../../video<N>
//! <mnt>/v4l/by-path/<by_path name>      -> ../../video<N>
//! <mnt>/control                          write fault commands; read a JSON status snapshot
//! ```
//!
//! Video files are regular files (a FUSE char device would be a real device
//! node): ioctls arrive as restricted FUSE ioctls with the struct bytes; the
//! buffers are regions of the file (`m.offset`), mapped shared by clients from
//! the page cache, which the producer fills with `notify_store`. Entries and
//! attributes have a zero TTL so that unplug/replug is seen at once. This
//! module holds the emulator's unsafe FUSE glue: reading and writing the
//! ioctl caller's memory (`process_vm_readv`/`writev`) for the control arrays
//! of `VIDIOC_G/S_EXT_CTRLS`.

use super::device::{ClientMem, Node, Outcome};
use super::faults::{Command, Fault, Target};
use fuser::{
    Errno, FileAttr, FileHandle, FileType, Filesystem, FopenFlags, INodeNo, IoctlFlags, LockOwner, Notifier, OpenFlags,
    PollEvents, PollFlags, PollNotifier, ReplyAttr, ReplyData, ReplyDirectory, ReplyEmpty, ReplyEntry, ReplyIoctl,
    ReplyOpen, ReplyPoll, ReplyWrite, Request, TimeOrNow, WriteFlags,
};
use gaitrig_core::clock::SharedClock;
use std::collections::{HashMap, VecDeque};
use std::ffi::OsStr;
use std::sync::atomic::{AtomicBool, AtomicU32, AtomicU64, Ordering};
use std::sync::{Mutex, MutexGuard, OnceLock};
use std::time::{Duration, SystemTime};

const INO_ROOT: u64 = 1;
const INO_V4L: u64 = 2;
const INO_BY_ID: u64 = 3;
const INO_BY_PATH: u64 = 4;
const INO_CONTROL: u64 = 5;
const INO_LINK_ID: u64 = 100;
const INO_LINK_PATH: u64 = 10_000;
const INO_VIDEO: u64 = 1_000_000;
const GEN_SPAN: u64 = 100_000;
const TTL: Duration = Duration::ZERO;

/// A DQBUF parked until a frame is done.
pub(crate) struct Pending {
    pub fh: u64,
    pub arg: Vec<u8>,
    pub reply: ReplyIoctl,
}

/// One camera slot: the device plus what the filesystem keeps for it.
pub(crate) struct Cell {
    pub node: Node,
    /// Incremented at each replug; old handles see ENODEV.
    pub generation: u64,
    /// The N of `/dev/videoN`.
    pub video: u32,
    /// Buffer contents (for page-cache misses), by buffer index.
    pub mem: Vec<Vec<u8>>,
    pub pending: VecDeque<Pending>,
    pub pollers: Vec<PollNotifier>,
}

impl Cell {
    pub fn video_ino(&self, idx: usize) -> u64 {
        INO_VIDEO + idx as u64 * GEN_SPAN + self.generation
    }

    /// Fails every parked DQBUF with `errno`.
    pub fn fail_pending(&mut self, errno: i32, only_fh: Option<u64>) {
        let mut keep = VecDeque::new();
        while let Some(p) = self.pending.pop_front() {
            if only_fh.is_none_or(|f| f == p.fh) {
                p.reply.error(Errno::from_i32(errno));
            } else {
                keep.push_back(p);
            }
        }
        self.pending = keep;
    }

    /// Answers parked DQBUFs while buffers are done; then wakes pollers.
    pub fn serve_waiters(&mut self) {
        while self.node.readable() {
            let Some(p) = self.pending.pop_front() else {
                break;
            };
            match self.node.ioctl(p.fh, true, v4l::v4l2::vidioc::VIDIOC_DQBUF as u32, &p.arg, &NoClientMem) {
                Ok(Outcome::Reply(b)) => p.reply.ioctl(0, &b),
                Ok(Outcome::WouldBlock) => p.reply.error(Errno::EAGAIN),
                Err(e) => p.reply.error(Errno::from_i32(e)),
            }
        }
        for p in self.pollers.drain(..) {
            // The kernel may have dropped the poll already; nothing to do then.
            let _ = p.notify();
        }
    }
}

struct NoClientMem;
impl ClientMem for NoClientMem {
    fn read(&self, _: u64, _: usize) -> Result<Vec<u8>, i32> {
        Err(libc::EFAULT)
    }
    fn write(&self, _: u64, _: &[u8]) -> Result<(), i32> {
        Err(libc::EFAULT)
    }
}

/// The memory of the ioctl caller (thread id from the FUSE request).
struct ProcMem {
    pid: libc::pid_t,
}

impl ClientMem for ProcMem {
    fn read(&self, addr: u64, len: usize) -> Result<Vec<u8>, i32> {
        let mut buf = vec![0u8; len];
        let local = libc::iovec { iov_base: buf.as_mut_ptr().cast(), iov_len: len };
        let remote = libc::iovec { iov_base: addr as usize as *mut libc::c_void, iov_len: len };
        // SAFETY: `local` points at `len` writable bytes we own; `remote` is
        // only dereferenced by the kernel, in the other process, with checks.
        let n = unsafe { libc::process_vm_readv(self.pid, &local, 1, &remote, 1, 0) };
        if n < 0 || n as usize != len { Err(libc::EFAULT) } else { Ok(buf) }
    }
    fn write(&self, addr: u64, data: &[u8]) -> Result<(), i32> {
        let local = libc::iovec { iov_base: data.as_ptr() as *mut libc::c_void, iov_len: data.len() };
        let remote = libc::iovec { iov_base: addr as usize as *mut libc::c_void, iov_len: data.len() };
        // SAFETY: `local` points at `data` (only read by the kernel); `remote`
        // is checked by the kernel in the target process.
        let n = unsafe { libc::process_vm_writev(self.pid, &local, 1, &remote, 1, 0) };
        if n < 0 || n as usize != data.len() { Err(libc::EFAULT) } else { Ok(()) }
    }
}

#[derive(Debug, Clone)]
enum FhKind {
    Video { idx: usize, generation: u64, nonblock: bool },
    Control { snapshot: Vec<u8> },
}

/// State shared by the filesystem, the producers and the handle.
pub(crate) struct Shared {
    pub cells: Vec<Mutex<Cell>>,
    pub notifier: OnceLock<Notifier>,
    pub clock: SharedClock,
    pub stop: AtomicBool,
    fhs: Mutex<HashMap<u64, FhKind>>,
    next_fh: AtomicU64,
    next_video: AtomicU32,
    uid: u32,
    gid: u32,
}

impl std::fmt::Debug for Shared {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Shared").field("cells", &self.cells.len()).finish()
    }
}

/// Locks a cell, recovering from a poisoned lock (a panicked producer must
/// not take the other cameras down).
pub(crate) fn lock(m: &Mutex<Cell>) -> MutexGuard<'_, Cell> {
    m.lock().unwrap_or_else(|p| p.into_inner())
}

impl Shared {
    pub fn new(nodes: Vec<Node>, clock: SharedClock) -> Shared {
        let n = nodes.len() as u32;
        Shared {
            cells: nodes
                .into_iter()
                .enumerate()
                .map(|(i, node)| {
                    Mutex::new(Cell {
                        node,
                        generation: 0,
                        video: i as u32,
                        mem: Vec::new(),
                        pending: VecDeque::new(),
                        pollers: Vec::new(),
                    })
                })
                .collect(),
            notifier: OnceLock::new(),
            clock,
            stop: AtomicBool::new(false),
            fhs: Mutex::new(HashMap::new()),
            next_fh: AtomicU64::new(1),
            next_video: AtomicU32::new(n),
            // SAFETY: getuid/getgid cannot fail.
            uid: unsafe { libc::getuid() },
            // SAFETY: as above.
            gid: unsafe { libc::getgid() },
        }
    }

    fn fhs(&self) -> MutexGuard<'_, HashMap<u64, FhKind>> {
        self.fhs.lock().unwrap_or_else(|p| p.into_inner())
    }

    /// Applies a control command.
    pub fn apply(&self, cmd: &Command) -> Result<(), crate::FakecamError> {
        let idxs: Vec<usize> = match &cmd.target {
            Target::All => (0..self.cells.len()).collect(),
            Target::Index(i) if *i < self.cells.len() => vec![*i],
            Target::Index(i) => {
                return Err(crate::FakecamError::NoCamera { index: *i, cameras: self.cells.len() });
            }
            Target::Serial(s) => {
                let found: Vec<usize> =
                    (0..self.cells.len()).filter(|&i| lock(&self.cells[i]).node.spec.serial == *s).collect();
                if found.is_empty() {
                    return Err(crate::FakecamError::NoSerial { serial: s.clone() });
                }
                found
            }
        };
        for i in idxs {
            let mut c = lock(&self.cells[i]);
            match &cmd.fault {
                Fault::Unplug => {
                    if c.node.present {
                        c.node.present = false;
                        c.fail_pending(libc::ENODEV, None);
                        for p in c.pollers.drain(..) {
                            let _ = p.notify();
                        }
                        tracing::info!(camera = %c.node.spec.serial, video = c.video, "fakecam: unplugged");
                    }
                }
                Fault::Replug => {
                    if !c.node.present {
                        let spec = c.node.spec.clone();
                        let faults = c.node.faults.clone();
                        c.node = Node::new(spec);
                        c.node.faults = faults;
                        c.generation += 1;
                        c.video = self.next_video.fetch_add(1, Ordering::SeqCst);
                        c.mem.clear();
                        tracing::info!(camera = %c.node.spec.serial, video = c.video, "fakecam: plugged in");
                    }
                }
                other => c.node.faults.apply(other),
            }
        }
        Ok(())
    }

    /// The status of every camera.
    pub fn status(&self) -> crate::FakecamStatus {
        let cameras = self
            .cells
            .iter()
            .enumerate()
            .map(|(i, m)| {
                let c = lock(m);
                let (width, height, fps) = c.node.mode();
                crate::CameraNodeStatus {
                    index: i,
                    serial: c.node.spec.serial.clone(),
                    video: format!("video{}", c.video),
                    by_id: c.node.spec.by_id.clone(),
                    by_path: c.node.spec.by_path.clone(),
                    bus_info: c.node.spec.bus_info.clone(),
                    present: c.node.present,
                    streaming: c.node.streaming(),
                    mode: crate::ModeStatus { width, height, fps },
                    stats: c.node.stats.clone(),
                    faults: c.node.faults.clone(),
                    sent: c.node.sent.iter().copied().collect(),
                }
            })
            .collect();
        crate::FakecamStatus { version: crate::STATUS_VERSION, cameras }
    }

    fn attr(&self, ino: u64) -> Option<FileAttr> {
        let (kind, perm, size) = match ino {
            INO_ROOT | INO_V4L | INO_BY_ID | INO_BY_PATH => (FileType::Directory, 0o755, 0),
            INO_CONTROL => (FileType::RegularFile, 0o644, 0),
            i if (INO_LINK_ID..INO_LINK_ID + self.cells.len() as u64).contains(&i) => {
                (FileType::Symlink, 0o777, self.link_target(ino)?.len() as u64)
            }
            i if (INO_LINK_PATH..INO_LINK_PATH + self.cells.len() as u64).contains(&i) => {
                (FileType::Symlink, 0o777, self.link_target(ino)?.len() as u64)
            }
            i if i >= INO_VIDEO => {
                let idx = ((i - INO_VIDEO) / GEN_SPAN) as usize;
                let c = lock(self.cells.get(idx)?);
                (FileType::RegularFile, 0o660, c.node.spec.buffer_stride() * super::device::MAX_BUFFERS as u64)
            }
            _ => return None,
        };
        let t = SystemTime::UNIX_EPOCH + Duration::from_secs(1_700_000_000);
        Some(FileAttr {
            ino: INodeNo(ino),
            size,
            blocks: size.div_ceil(512),
            atime: t,
            mtime: t,
            ctime: t,
            crtime: t,
            kind,
            perm,
            nlink: if kind == FileType::Directory { 2 } else { 1 },
            uid: self.uid,
            gid: self.gid,
            rdev: 0,
            blksize: 4096,
            flags: 0,
        })
    }

    fn link_target(&self, ino: u64) -> Option<String> {
        let idx = if ino >= INO_LINK_PATH { ino - INO_LINK_PATH } else { ino - INO_LINK_ID } as usize;
        let c = lock(self.cells.get(idx)?);
        c.node.present.then(|| format!("../../video{}", c.video))
    }

    fn entries(&self, dir: u64) -> Vec<(u64, FileType, String)> {
        let mut v = Vec::new();
        match dir {
            INO_ROOT => {
                v.push((INO_V4L, FileType::Directory, "v4l".to_string()));
                v.push((INO_CONTROL, FileType::RegularFile, "control".to_string()));
                for (i, m) in self.cells.iter().enumerate() {
                    let c = lock(m);
                    if c.node.present {
                        v.push((c.video_ino(i), FileType::RegularFile, format!("video{}", c.video)));
                    }
                }
            }
            INO_V4L => {
                v.push((INO_BY_ID, FileType::Directory, "by-id".to_string()));
                v.push((INO_BY_PATH, FileType::Directory, "by-path".to_string()));
            }
            INO_BY_ID | INO_BY_PATH => {
                for (i, m) in self.cells.iter().enumerate() {
                    let c = lock(m);
                    if c.node.present {
                        let (ino, name) = if dir == INO_BY_ID {
                            (INO_LINK_ID + i as u64, c.node.spec.by_id.clone())
                        } else {
                            (INO_LINK_PATH + i as u64, c.node.spec.by_path.clone())
                        };
                        v.push((ino, FileType::Symlink, name));
                    }
                }
            }
            _ => {}
        }
        v
    }

    fn parent(dir: u64) -> u64 {
        match dir {
            INO_BY_ID | INO_BY_PATH => INO_V4L,
            _ => INO_ROOT,
        }
    }
}

/// The fuser filesystem.
pub(crate) struct FakecamFs {
    pub shared: std::sync::Arc<Shared>,
}

impl Filesystem for FakecamFs {
    fn lookup(&self, _req: &Request, parent: INodeNo, name: &OsStr, reply: ReplyEntry) {
        let s = &self.shared;
        let found = s.entries(parent.0).into_iter().find(|(_, _, n)| OsStr::new(n) == name);
        match found.and_then(|(ino, _, _)| s.attr(ino)) {
            Some(a) => reply.entry(&TTL, &a, fuser::Generation(0)),
            None => reply.error(Errno::ENOENT),
        }
    }

    fn getattr(&self, _req: &Request, ino: INodeNo, _fh: Option<FileHandle>, reply: ReplyAttr) {
        match self.shared.attr(ino.0) {
            Some(a) => reply.attr(&TTL, &a),
            None => reply.error(Errno::ENOENT),
        }
    }

    /// `control` takes a truncation (a shell's `echo 0 unplug > control`
    /// opens it with `O_TRUNC`, which FUSE sends as a size change) and time
    /// stamps (`touch`) as no-ops: it holds no data to cut. Other changes
    /// (mode, owner, the size of a device node) are refused with `EPERM`.
    #[allow(clippy::too_many_arguments)]
    fn setattr(
        &self,
        _req: &Request,
        ino: INodeNo,
        mode: Option<u32>,
        uid: Option<u32>,
        gid: Option<u32>,
        size: Option<u64>,
        _atime: Option<TimeOrNow>,
        _mtime: Option<TimeOrNow>,
        _ctime: Option<SystemTime>,
        _fh: Option<FileHandle>,
        _crtime: Option<SystemTime>,
        _chgtime: Option<SystemTime>,
        _bkuptime: Option<SystemTime>,
        _flags: Option<fuser::BsdFileFlags>,
        reply: ReplyAttr,
    ) {
        let Some(attr) = self.shared.attr(ino.0) else {
            reply.error(Errno::ENOENT);
            return;
        };
        let resize_ok = size.is_none() || (ino.0 == INO_CONTROL && size == Some(0));
        if mode.is_some() || uid.is_some() || gid.is_some() || !resize_ok {
            reply.error(Errno::EPERM);
            return;
        }
        reply.attr(&TTL, &attr);
    }

    fn readlink(&self, _req: &Request, ino: INodeNo, reply: ReplyData) {
        match self.shared.link_target(ino.0) {
            Some(t) => reply.data(t.as_bytes()),
            None => reply.error(Errno::ENOENT),
        }
    }

    fn open(&self, _req: &Request, ino: INodeNo, flags: OpenFlags, reply: ReplyOpen) {
        let s = &self.shared;
        let fh = s.next_fh.fetch_add(1, Ordering::SeqCst);
        if ino.0 == INO_CONTROL {
            let snapshot = serde_json::to_vec_pretty(&s.status()).unwrap_or_default();
            s.fhs().insert(fh, FhKind::Control { snapshot });
            reply.opened(FileHandle(fh), FopenFlags::FOPEN_DIRECT_IO);
            return;
        }
        if ino.0 < INO_VIDEO {
            reply.error(Errno::EISDIR);
            return;
        }
        let idx = ((ino.0 - INO_VIDEO) / GEN_SPAN) as usize;
        let Some(m) = s.cells.get(idx) else {
            reply.error(Errno::ENOENT);
            return;
        };
        let generation = {
            let c = lock(m);
            if !c.node.present || c.video_ino(idx) != ino.0 {
                reply.error(Errno::ENODEV);
                return;
            }
            c.generation
        };
        let nonblock = flags.0 & libc::O_NONBLOCK != 0;
        s.fhs().insert(fh, FhKind::Video { idx, generation, nonblock });
        reply.opened(FileHandle(fh), FopenFlags::FOPEN_KEEP_CACHE);
    }

    fn read(
        &self,
        _req: &Request,
        _ino: INodeNo,
        fh: FileHandle,
        offset: u64,
        size: u32,
        _flags: OpenFlags,
        _lock_owner: Option<LockOwner>,
        reply: ReplyData,
    ) {
        let s = &self.shared;
        let kind = s.fhs().get(&fh.0).cloned();
        match kind {
            Some(FhKind::Control { snapshot }) => {
                let start = (offset as usize).min(snapshot.len());
                let end = (start + size as usize).min(snapshot.len());
                reply.data(&snapshot[start..end]);
            }
            Some(FhKind::Video { idx, .. }) => {
                let mut out = vec![0u8; size as usize];
                if let Some(m) = s.cells.get(idx) {
                    let c = lock(m);
                    if let Some((bi, within)) = c.node.buffer_at(offset)
                        && let Some(mem) = c.mem.get(bi)
                    {
                        let w = within as usize;
                        if w < mem.len() {
                            let n = (mem.len() - w).min(out.len());
                            out[..n].copy_from_slice(&mem[w..w + n]);
                        }
                    }
                }
                reply.data(&out);
            }
            None => reply.error(Errno::EBADF),
        }
    }

    fn write(
        &self,
        _req: &Request,
        ino: INodeNo,
        _fh: FileHandle,
        _offset: u64,
        data: &[u8],
        _write_flags: WriteFlags,
        _flags: OpenFlags,
        _lock_owner: Option<LockOwner>,
        reply: ReplyWrite,
    ) {
        if ino.0 != INO_CONTROL {
            // Write-back of a client's shared mapping: the buffer memory is the driver's; ignore.
            reply.written(data.len() as u32);
            return;
        }
        let text = String::from_utf8_lossy(data);
        for line in text.lines().map(str::trim).filter(|l| !l.is_empty() && !l.starts_with('#')) {
            let res = super::faults::parse_command(line)
                .map_err(crate::FakecamError::from)
                .and_then(|c| self.shared.apply(&c));
            if let Err(e) = res {
                tracing::warn!("{e}");
                reply.error(Errno::EINVAL);
                return;
            }
        }
        reply.written(data.len() as u32);
    }

    fn flush(&self, _req: &Request, _ino: INodeNo, _fh: FileHandle, _lock_owner: LockOwner, reply: ReplyEmpty) {
        reply.ok();
    }

    fn release(
        &self,
        _req: &Request,
        _ino: INodeNo,
        fh: FileHandle,
        _flags: OpenFlags,
        _lock_owner: Option<LockOwner>,
        _flush: bool,
        reply: ReplyEmpty,
    ) {
        let s = &self.shared;
        let kind = s.fhs().remove(&fh.0);
        if let Some(FhKind::Video { idx, generation, .. }) = kind
            && let Some(m) = s.cells.get(idx)
        {
            let mut c = lock(m);
            if c.generation == generation {
                c.fail_pending(libc::EBADF, Some(fh.0));
                c.node.release(fh.0);
            }
        }
        reply.ok();
    }

    fn readdir(&self, _req: &Request, ino: INodeNo, _fh: FileHandle, offset: u64, mut reply: ReplyDirectory) {
        let s = &self.shared;
        let mut all = vec![
            (ino.0, FileType::Directory, ".".to_string()),
            (Shared::parent(ino.0), FileType::Directory, "..".to_string()),
        ];
        all.extend(s.entries(ino.0));
        for (i, (e, kind, name)) in all.into_iter().enumerate().skip(offset as usize) {
            if reply.add(INodeNo(e), (i + 1) as u64, kind, name) {
                break;
            }
        }
        reply.ok();
    }

    fn ioctl(
        &self,
        req: &Request,
        _ino: INodeNo,
        fh: FileHandle,
        _flags: IoctlFlags,
        cmd: u32,
        in_data: &[u8],
        out_size: u32,
        reply: ReplyIoctl,
    ) {
        let s = &self.shared;
        let Some(FhKind::Video { idx, generation, nonblock }) = s.fhs().get(&fh.0).cloned() else {
            reply.error(Errno::ENOTTY);
            return;
        };
        let Some(m) = s.cells.get(idx) else {
            reply.error(Errno::ENODEV);
            return;
        };
        let mut c = lock(m);
        if c.generation != generation || !c.node.present {
            reply.error(Errno::ENODEV);
            return;
        }
        c.node.set_now(s.clock.now().0);
        let mem = ProcMem { pid: req.pid() as libc::pid_t };
        // The argument as the kernel copied it (for _IOR ioctls it is empty: pad it).
        let size = ((cmd >> 16) & 0x3fff) as usize;
        let mut arg = in_data.to_vec();
        arg.resize(size.max(arg.len()), 0);
        let was_streaming = c.node.streaming();
        match c.node.ioctl(fh.0, nonblock, cmd, &arg, &mem) {
            Ok(Outcome::Reply(b)) => {
                let n = b.len().min(out_size as usize);
                reply.ioctl(0, &b[..n]);
                let bufs = c.node.buffer_count();
                if c.mem.len() != bufs {
                    let len = c.node.buffer_len() as usize;
                    c.mem = (0..bufs).map(|_| vec![0u8; len]).collect();
                }
                if was_streaming && !c.node.streaming() {
                    c.fail_pending(libc::EINVAL, None);
                }
            }
            Ok(Outcome::WouldBlock) => c.pending.push_back(Pending { fh: fh.0, arg, reply }),
            Err(e) => reply.error(Errno::from_i32(e)),
        }
    }

    fn poll(
        &self,
        _req: &Request,
        _ino: INodeNo,
        fh: FileHandle,
        ph: PollNotifier,
        _events: PollEvents,
        flags: PollFlags,
        reply: ReplyPoll,
    ) {
        let s = &self.shared;
        let Some(FhKind::Video { idx, generation, .. }) = s.fhs().get(&fh.0).cloned() else {
            reply.poll(PollEvents::POLLIN | PollEvents::POLLOUT);
            return;
        };
        let Some(m) = s.cells.get(idx) else {
            reply.error(Errno::ENODEV);
            return;
        };
        let mut c = lock(m);
        let mask =
            if c.generation != generation { (libc::POLLERR | libc::POLLHUP) as u32 } else { c.node.poll_mask(fh.0) };
        if mask == 0 && flags.contains(PollFlags::FUSE_POLL_SCHEDULE_NOTIFY) {
            c.pollers.push(ph);
        }
        reply.poll(PollEvents::from_bits_truncate(mask));
    }
}
