//! `gait-fakecam`: emulated UVC cameras on FUSE, to run the real V4L2 code
//! path without hardware.
//!
//! [`Fakecam::mount`] mounts a FUSE filesystem shaped like `/dev`:
//!
//! ```text
//! <mnt>/video<N>                      one per present camera (regular files answering V4L2 ioctls)
//! <mnt>/v4l/by-id/<by_id name>       -> ../../video<N>
//! <mnt>/v4l/by-path/<by_path name>   -> ../../video<N>
//! <mnt>/control                       write fault commands; read a JSON status snapshot
//! ```
//!
//! with one `video<N>` file per emulated camera. Each
//! answers the V4L2 ioctls the project and `v4l2-ctl` use ([`device`]),
//! streams MJPEG frames from a [`feed::FrameFeed`] into MMAP buffers at the
//! negotiated rate, stamps them with CLOCK_MONOTONIC start-of-exposure
//! timestamps (from the [`Clock`](gaitrig_core::clock::Clock) it is given) and
//! sequence numbers, and signals `poll` readiness. Faults are injected while
//! it runs, by writing commands to `<mnt>/control` or calling
//! [`Fakecam::command`] ([`faults`] lists them).
//!
//! Unsafe code: this module is the emulator's side of the FUSE and V4L2
//! boundary, so besides the V4L2 source (`source::v4l2`) it is the only place
//! with `unsafe`: struct bytes ([`wire`](self)) and the caller-memory access
//! of `VIDIOC_*_EXT_CTRLS` in `fs.rs`.
//!
//! Invariants: per camera, sequence numbers count every frame tick while
//! streaming (a dropped frame leaves a gap, as in uvcvideo); timestamps are
//! microsecond-rounded, strictly increasing, and never later than the moment
//! the buffer becomes dequeueable; [`Fakecam::sent`] logs exactly what was
//! delivered.
//!
//! ```no_run
//! use gaitrig_fakecam::{Fakecam, device::NodeSpec, feed::PatternFeed};
//! use gaitrig_core::clock::SystemClock;
//! use std::sync::Arc;
//! let dir = std::path::Path::new("/tmp/fakecam");
//! let specs = vec![NodeSpec::kiyo_like("FC0001", "0000:00:14.0", 1)];
//! let cam = Fakecam::mount(dir, specs, |_| Box::new(PatternFeed::default()), Arc::new(SystemClock)).unwrap();
//! cam.command("0 drop 3").unwrap();
//! println!("{}", cam.by_id_path(0).display());
//! ```

pub mod device;
pub mod faults;
pub mod feed;
pub(crate) mod fs;
mod wire;

use device::{FrameAction, Node, NodeSpec, NodeStats, SentFrame};
use feed::FrameFeed;
use fs::{FakecamFs, Shared, lock};
use gaitrig_core::clock::SharedClock;
use rand::{Rng, SeedableRng};
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::Ordering;
use std::thread::JoinHandle;

/// Errors of the emulator.
#[derive(Debug, thiserror::Error)]
pub enum FakecamError {
    /// /dev/fuse is missing.
    #[error("fakecam: FUSE is not available ({0}); the emulated cameras need /dev/fuse")]
    NoFuse(#[source] FuseUnavailable),
    /// Mounting failed.
    #[error("fakecam: mounting failed: {source}: {path}")]
    Mount {
        /// The error.
        source: std::io::Error,
        /// The mount point.
        path: PathBuf,
    },
    /// A thread could not be started.
    #[error("fakecam: starting a thread failed: {0}")]
    Thread(std::io::Error),
    /// A control command did not parse.
    #[error(transparent)]
    Command(#[from] faults::CommandError),
    /// A command named a camera index the emulator does not have.
    #[error("no camera {index} (there are {cameras})")]
    NoCamera {
        /// The index.
        index: usize,
        /// Cameras emulated.
        cameras: usize,
    },
    /// A command named a serial no camera has.
    #[error("no camera with serial {serial}")]
    NoSerial {
        /// The serial.
        serial: String,
    },
}

/// `/dev/fuse` cannot be used.
#[derive(Debug, thiserror::Error)]
#[error("{0}: /dev/fuse")]
pub struct FuseUnavailable(#[source] pub std::io::Error);

/// Emulated cameras for a rig file: one per `[[camera]]`, with the by-id (or
/// by-path) link name of its selector, the serial in it, and its mode offered
/// and set at power-up; `per_controller` cameras share each USB controller
/// (bus info `usb-0000:0N:00.0-P`).
pub fn specs_for_rig(cfg: &gaitrig_core::config::RigConfig, per_controller: usize) -> Vec<NodeSpec> {
    let per = per_controller.max(1);
    cfg.cameras
        .iter()
        .enumerate()
        .map(|(i, c)| {
            let base = c.selector.rsplit('/').next().unwrap_or("").to_string();
            let serial = c
                .selector
                .strip_prefix("serial:")
                .map(str::to_string)
                .or_else(|| gaitrig_core::config::selector::serial_of_by_id(&base).map(str::to_string))
                .unwrap_or_else(|| format!("FC{:04}", i + 1));
            let controller = format!("0000:{:02x}:00.0", 1 + i / per);
            let mut s = NodeSpec::kiyo_like(&serial, &controller, (i % per) as u32 + 1);
            if c.selector.contains("/by-id/") {
                s.by_id = base;
            } else if c.selector.contains("/by-path/") {
                s.by_path = base;
            }
            let m = &c.mode;
            match s.modes.iter_mut().find(|x| x.width == m.width && x.height == m.height) {
                Some(x) if !x.fps.contains(&m.fps) => x.fps.insert(0, m.fps),
                Some(_) => {}
                None => s.modes.insert(0, device::ModeSpec { width: m.width, height: m.height, fps: vec![m.fps] }),
            }
            s.default_mode = (m.width, m.height, m.fps);
            s
        })
        .collect()
}

/// Whether this machine can run the emulator (`/dev/fuse` exists); the reason if not.
pub fn fuse_available() -> Result<(), FuseUnavailable> {
    std::fs::metadata("/dev/fuse").map(|_| ()).map_err(FuseUnavailable)
}

/// Running emulated cameras; unmounted on drop.
pub struct Fakecam {
    shared: Arc<Shared>,
    session: Option<fuser::BackgroundSession>,
    producers: Vec<JoinHandle<()>>,
    dir: PathBuf,
}

impl std::fmt::Debug for Fakecam {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Fakecam").field("dir", &self.dir).field("cameras", &self.shared.cells.len()).finish()
    }
}

impl Fakecam {
    /// Mounts cameras `specs` at `dir` (created if missing); `feed(i)` makes
    /// camera i's frame feed.
    pub fn mount(
        dir: &Path,
        specs: Vec<NodeSpec>,
        mut feed: impl FnMut(usize) -> Box<dyn FrameFeed>,
        clock: SharedClock,
    ) -> Result<Fakecam, FakecamError> {
        fuse_available().map_err(FakecamError::NoFuse)?;
        if let Err(e) = std::fs::metadata(dir)
            && e.raw_os_error() == Some(libc::ENOTCONN)
        {
            // A mount left behind by an emulator that died: clear it.
            lazy_unmount(dir);
        }
        std::fs::create_dir_all(dir).map_err(|e| FakecamError::Mount { source: e, path: dir.to_path_buf() })?;
        let nodes: Vec<Node> = specs.into_iter().map(Node::new).collect();
        let shared = Arc::new(Shared::new(nodes, clock));
        let fsys = FakecamFs { shared: shared.clone() };
        let mut config = fuser::Config::default();
        config.mount_options =
            vec![fuser::MountOption::FSName("gait-fakecam".into()), fuser::MountOption::Subtype("gait-fakecam".into())];
        config.acl = fuser::SessionACL::All;
        config.n_threads = Some(1);
        let session = fuser::Session::new(fsys, dir, &config)
            .map_err(|e| FakecamError::Mount { source: e, path: dir.to_path_buf() })?;
        let _ = shared.notifier.set(session.notifier());
        let session = session.spawn().map_err(|e| FakecamError::Mount { source: e, path: dir.to_path_buf() })?;
        let mut producers = Vec::new();
        for i in 0..shared.cells.len() {
            let sh = shared.clone();
            let f = feed(i);
            let h = std::thread::Builder::new()
                .name(format!("fakecam-{i}"))
                .spawn(move || produce(sh, i, f))
                .map_err(FakecamError::Thread)?;
            producers.push(h);
        }
        Ok(Fakecam { shared, session: Some(session), producers, dir: dir.to_path_buf() })
    }

    /// The mount point (use it as the dev root: it holds `video*` and `v4l/`).
    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// Number of cameras.
    pub fn len(&self) -> usize {
        self.shared.cells.len()
    }

    /// Whether there are no cameras.
    pub fn is_empty(&self) -> bool {
        self.shared.cells.is_empty()
    }

    /// The current `video<N>` path of camera `i`.
    pub fn video_path(&self, i: usize) -> PathBuf {
        let n = self.shared.cells.get(i).map(|m| lock(m).video).unwrap_or(u32::MAX);
        self.dir.join(format!("video{n}"))
    }

    /// The stable by-id path of camera `i`.
    pub fn by_id_path(&self, i: usize) -> PathBuf {
        let name = self.shared.cells.get(i).map(|m| lock(m).node.spec.by_id.clone()).unwrap_or_default();
        self.dir.join("v4l/by-id").join(name)
    }

    /// The stable by-path path of camera `i`.
    pub fn by_path_path(&self, i: usize) -> PathBuf {
        let name = self.shared.cells.get(i).map(|m| lock(m).node.spec.by_path.clone()).unwrap_or_default();
        self.dir.join("v4l/by-path").join(name)
    }

    /// Applies a control command (see [`faults`]).
    pub fn command(&self, line: &str) -> Result<(), FakecamError> {
        let c = faults::parse_command(line)?;
        self.shared.apply(&c)
    }

    /// The frames camera `i` produced (delivered or lost), oldest first.
    pub fn sent(&self, i: usize) -> Vec<SentFrame> {
        self.shared.cells.get(i).map(|m| lock(m).node.sent.iter().copied().collect()).unwrap_or_default()
    }

    /// Camera `i`'s counters.
    pub fn stats(&self, i: usize) -> NodeStats {
        self.shared.cells.get(i).map(|m| lock(m).node.stats.clone()).unwrap_or_default()
    }

    /// Camera `i`'s current (width, height, fps) and whether it streams.
    pub fn mode(&self, i: usize) -> Option<((u32, u32, u32), bool)> {
        self.shared.cells.get(i).map(|m| {
            let c = lock(m);
            (c.node.mode(), c.node.streaming())
        })
    }

    /// The current value of a control of camera `i`.
    pub fn control(&self, i: usize, id: u32) -> Option<i64> {
        self.shared.cells.get(i).and_then(|m| lock(m).node.control(id))
    }

    /// The status (what reading `control` returns, as JSON).
    pub fn status(&self) -> FakecamStatus {
        self.shared.status()
    }

    /// What `gait-fakecam` prints on its first line once every camera is up.
    pub fn ready(&self) -> Ready {
        Ready {
            ready: true,
            mount: self.dir().to_path_buf(),
            control: self.dir().join("control"),
            cameras: (0..self.len())
                .map(|i| ReadyCamera {
                    index: i,
                    video: self.video_path(i),
                    by_id: self.by_id_path(i),
                    by_path: self.by_path_path(i),
                })
                .collect(),
        }
    }
}

/// Version of [`FakecamStatus`] (what reading `control` returns).
pub const STATUS_VERSION: u32 = 1;

/// A camera's mode.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct ModeStatus {
    /// Width, px.
    pub width: u32,
    /// Height, px.
    pub height: u32,
    /// Frames per second.
    pub fps: u32,
}

/// One emulated camera's state.
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct CameraNodeStatus {
    /// Index in the emulator.
    pub index: usize,
    /// USB serial.
    pub serial: String,
    /// Its `videoN` node now (it changes on replug).
    pub video: String,
    /// Its `v4l/by-id` name.
    pub by_id: String,
    /// Its `v4l/by-path` name.
    pub by_path: String,
    /// V4L2 bus info.
    pub bus_info: String,
    /// Plugged in.
    pub present: bool,
    /// Streaming.
    pub streaming: bool,
    /// The mode set.
    pub mode: ModeStatus,
    /// Its counters.
    pub stats: device::NodeStats,
    /// The faults armed.
    pub faults: faults::Faults,
    /// The log of frames it produced (last [`device::SENT_LOG_LEN`]).
    pub sent: Vec<device::SentFrame>,
}

/// What reading the mount's `control` file returns (as JSON).
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct FakecamStatus {
    /// [`STATUS_VERSION`].
    pub version: u32,
    /// Per camera.
    pub cameras: Vec<CameraNodeStatus>,
}

/// Where one camera's nodes are.
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct ReadyCamera {
    /// Index.
    pub index: usize,
    /// Its video node.
    pub video: PathBuf,
    /// Its `v4l/by-id` link.
    pub by_id: PathBuf,
    /// Its `v4l/by-path` link.
    pub by_path: PathBuf,
}

/// `gait-fakecam`'s first line on stdout (JSON) once every camera is up.
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct Ready {
    /// Always true.
    pub ready: bool,
    /// The mount.
    pub mount: PathBuf,
    /// The control file.
    pub control: PathBuf,
    /// Per camera.
    pub cameras: Vec<ReadyCamera>,
}

impl Drop for Fakecam {
    fn drop(&mut self) {
        self.shared.stop.store(true, Ordering::SeqCst);
        for c in &self.shared.cells {
            let mut c = lock(c);
            c.node.present = false;
            c.fail_pending(libc::ENODEV, None);
        }
        for h in self.producers.drain(..) {
            let _ = h.join();
        }
        if let Some(s) = self.session.take()
            && let Err(e) = s.umount_and_join()
        {
            // Still in use (a client holds a node open): detach lazily.
            tracing::warn!("fakecam: unmount failed ({e}), detaching lazily: {}", self.dir.display());
            lazy_unmount(&self.dir);
        }
    }
}

fn lazy_unmount(dir: &Path) {
    use std::os::unix::ffi::OsStrExt;
    let Ok(c) = std::ffi::CString::new(dir.as_os_str().as_bytes()) else {
        return;
    };
    // SAFETY: `c` is a valid NUL-terminated path for the duration of the call.
    let rc = unsafe { libc::umount2(c.as_ptr(), libc::MNT_DETACH) };
    if rc != 0 {
        tracing::warn!("fakecam: lazy unmount failed: {}: {}", std::io::Error::last_os_error(), dir.display());
    }
}

/// The frame producer of camera `i`: one named thread per camera.
fn produce(sh: Arc<Shared>, i: usize, mut feed: Box<dyn FrameFeed>) {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(0x5eed + i as u64);
    let idle_ns = 2_000_000;
    while !sh.stop.load(Ordering::SeqCst) {
        let tick = {
            let c = lock(&sh.cells[i]);
            (c.node.streaming() && c.node.present).then_some(c.node.next_tick_ns)
        };
        let Some(tick) = tick else {
            sh.clock.sleep_until(sh.clock.now().add_ns(idle_ns));
            continue;
        };
        sh.clock.sleep_until(gaitrig_core::clock::MonoNs(tick));
        let (action, ino) = {
            let mut c = lock(&sh.cells[i]);
            if c.node.next_tick_ns != tick || !c.node.streaming() {
                continue; // restarted or stopped meanwhile
            }
            let j = c.node.faults.jitter_us as i64 * 1000;
            let jitter = if j > 0 { rng.random_range(-j..=j) } else { 0 };
            let a = c.node.begin_frame(tick, jitter);
            c.node.next_tick_ns = tick + c.node.period_ns();
            (a, c.video_ino(i))
        };
        let FrameAction::Fill { index, offset, sequence, ts_ns, corrupt, error, width, height, capacity } = action
        else {
            continue;
        };
        let mut data: Vec<u8> = match feed.frame(sequence as u64, width, height) {
            Ok(d) => d.as_ref().clone(),
            Err(e) => {
                tracing::warn!(camera = i, "{e}");
                Vec::new()
            }
        };
        if corrupt {
            faults::corrupt_jpeg(&mut data);
        }
        data.truncate(capacity as usize);
        if let Some(n) = sh.notifier.get() {
            // ENOENT means the kernel has no cached inode (nobody has it open); fine.
            let _ = n.store(fuser::INodeNo(ino), offset, &data);
        }
        let mut c = lock(&sh.cells[i]);
        if let Some(m) = c.mem.get_mut(index as usize) {
            let n = data.len().min(m.len());
            m[..n].copy_from_slice(&data[..n]);
        }
        c.node.finish_frame(index, sequence, ts_ns, data.len() as u32, corrupt, error);
        c.serve_waiters();
    }
}
