//! The synthetic rig: the digital actor walking on a treadmill, seen by the
//! configured cameras through their intrinsics and Brown-Conrady lenses,
//! encoded as MJPEG, and delivered at the configured rate with monotonic
//! timestamps that carry per-camera latency offsets, jitter, exposure phase
//! and clock drift.
//!
//! Rendering and encoding 420 frames/s live is beyond two cores, and a
//! treadmill walk is periodic, so [`SyntheticRig::prepare`] renders one gait
//! cycle per camera ahead and caches it on disk, keyed by everything that
//! changes the pixels; the cameras then loop it with fresh timestamps and
//! sequence numbers. The cadence is rounded so that one cycle is a whole
//! number of frames (at 60 fps and 110 steps/min: 65 frames, 110.77 steps/min).
//!
//! Cache layout (format version [`CACHE_VERSION`]):
//! `<cache_dir>/<camera id>-<sha256 key>/NNNN.jpg` plus `manifest.json`
//! written last (atomically, by rename), so a half-written entry is never used.
//!
//! Timing model of camera `i`, frame `k` (all CLOCK_MONOTONIC):
//! exposure `e_k = t0 + phase_i + k * T * (1 + drift_i)`, with `t0` the start
//! time rounded up to a multiple of the period `T` (so cameras started together
//! share a grid), and reported timestamp `e_k + offset_i + N(0, jitter_i)`,
//! kept strictly increasing; the frame is delivered at its reported time.
//!
//! The exposure phase `phase_i` is where the camera's free-running sensor
//! clock happens to be when its stream starts, so it changes at every start,
//! as with a UVC camera: start number `n` (0 for the first) of camera `i`
//! takes [`start_phase_ns`]`(seed, i, n)`, uniform over the period and the
//! same on every run with the same seed. The configured `phase_ms` is the
//! phase of the first start only (unless `random_phase` is set, which draws
//! that one too); `gaitctl sync --align-phase` relies on restarts landing
//! somewhere new.
//!
//! Delivery writes the frame into the camera's own transfer buffer first, as
//! a UVC driver does: uvcvideo copies each USB packet's payload into the V4L2
//! buffer with the CPU as it arrives, so a dequeued buffer is warm in cache
//! and the capture thread's copy into shared memory reads it from there. A
//! synthetic camera that lent its cached cycle directly would instead make
//! that copy read a cold 60 MB loop from DRAM, which no real camera does.
//!
//! ```no_run
//! use gaitrig_core::{clock::SystemClock, config};
//! use gaitrig_sim::synthetic::SyntheticRig;
//! use std::sync::Arc;
//! let cfg = config::load("firmware-config/synthetic.toml".as_ref()).unwrap();
//! let rig = SyntheticRig::prepare(&cfg, Arc::new(SystemClock)).unwrap();
//! assert_eq!(rig.into_sources().len(), 7);
//! ```

pub mod render;

use crate::actor::{Actor, ActorParams};
use gaitrig_core::camera::{CameraModel, CameraPose, Distortion, Intrinsics};
use gaitrig_core::clock::{MonoNs, SharedClock};
use gaitrig_core::config::trigger::FlashSection;
use gaitrig_core::config::{CameraConfig, RigConfig};
use gaitrig_core::flash::FlashLed;
use gaitrig_core::flash::{FlashWindow, RowTiming, overlay_flash};
use gaitrig_core::frame::FrameMeta;
use gaitrig_core::frame::{FOURCC_MJPG, flags};
use gaitrig_core::source::{Frame, FrameSource, SourceError, SourceInfo};
use rand::SeedableRng;
use rand_distr::{Distribution, Normal};
use rayon::prelude::*;
use sha2::{Digest, Sha256};
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Duration;
use tracing::info;

/// Version of the render cache (bump when the renderer changes its pixels).
pub const CACHE_VERSION: u32 = 1;
/// The default lens distortion of the synthetic cameras.
pub const DEFAULT_DISTORTION: Distortion = Distortion { k1: -0.12, k2: 0.03, p1: 0.0005, p2: -0.0003, k3: 0.0 };

/// Errors of the synthetic rig.
#[derive(Debug, thiserror::Error)]
pub enum SyntheticError {
    /// The actor rejected its parameters.
    #[error("synthetic actor: {0}")]
    Actor(#[from] crate::actor::ActorError),
    /// The cache could not be written or read.
    #[error("synthetic render cache: {source}: {path}")]
    Cache {
        /// The I/O error.
        source: std::io::Error,
        /// The file.
        path: PathBuf,
    },
    /// JPEG encoding failed.
    #[error("camera {camera}: JPEG encoding failed: {message}")]
    Encode {
        /// Camera id.
        camera: String,
        /// The encoder's message.
        message: String,
    },
}

/// The exposure phase, ns in `0..period_ns`, of start number `start` (0 for
/// the first) of camera `index` of a rig with `seed`: uniform over the
/// period, independent between cameras and starts, and reproducible.
pub fn start_phase_ns(seed: u64, index: usize, start: u64, period_ns: u64) -> u64 {
    let mut h = Sha256::new();
    h.update(b"gaitrig synthetic start phase v1");
    h.update(seed.to_le_bytes());
    h.update((index as u64).to_le_bytes());
    h.update(start.to_le_bytes());
    let d = h.finalize();
    let mut b = [0u8; 8];
    b.copy_from_slice(&d[..8]);
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(u64::from_le_bytes(b));
    rand::Rng::random_range(&mut rng, 0..period_ns.max(1))
}

/// One rendered gait cycle of one camera.
#[derive(Debug)]
pub struct Cycle {
    /// The MJPEG frames of one cycle, in order.
    pub frames: Vec<Vec<u8>>,
    /// Where they are cached.
    pub dir: PathBuf,
}

/// The synthetic rig, prepared.
#[derive(Debug)]
pub struct SyntheticRig {
    cameras: Vec<SyntheticCamera>,
    /// The actor as rendered (cadence rounded to whole frames).
    pub actor_params: ActorParams,
    /// Frames per gait cycle.
    pub frames_per_cycle: usize,
}

/// The camera model of a configured synthetic camera.
pub fn camera_model(rig: &RigConfig, cam: &CameraConfig) -> CameraModel {
    let intrinsics = Intrinsics::from_hfov(cam.mode.width, cam.mode.height, rig.synthetic.hfov_deg);
    let distortion = cam
        .synthetic
        .distortion
        .map(|d| Distortion { k1: d[0], k2: d[1], p1: d[2], p2: d[3], k3: d[4] })
        .unwrap_or(DEFAULT_DISTORTION);
    let pose = CameraPose::on_rig(cam.angle_deg, cam.height_m, cam.radius_m, rig.rig.aim_height_m);
    CameraModel { intrinsics, distortion, pose }
}

/// Frames per cycle and the actor parameters rounded to them.
pub fn actor_for(rig: &RigConfig, fps: u32) -> (ActorParams, usize) {
    let s = &rig.synthetic;
    let cycle_s = 120.0 / s.cadence_steps_per_min;
    let frames = (cycle_s * fps as f64).round().max(2.0) as usize;
    let cadence = 120.0 * fps as f64 / frames as f64;
    let params = ActorParams {
        height_m: s.subject_height_m,
        cadence_steps_per_min: cadence,
        speed_m_s: rig.rig.belt_speed_m_s,
        ..ActorParams::default()
    };
    (params, frames)
}

fn cache_key(model: &CameraModel, params: &ActorParams, frames: usize, fps: u32, quality: u8, seed: u64) -> String {
    let mut h = Sha256::new();
    let k = &model.intrinsics;
    let d = model.distortion.as_array();
    let c = model.pose.center();
    let f = model.pose.forward();
    let text = format!(
        "v{CACHE_VERSION}|{}x{}|{:.9},{:.9},{:.9},{:.9}|{:?}|{:.9},{:.9},{:.9}|{:.9},{:.9},{:.9}|{:?}|{frames}|{fps}|{quality}|{seed}",
        k.width, k.height, k.fx, k.fy, k.cx, k.cy, d, c.x, c.y, c.z, f.x, f.y, f.z, params
    );
    h.update(text.as_bytes());
    hex::encode(&h.finalize()[..12])
}

fn io_err(path: &Path) -> impl Fn(std::io::Error) -> SyntheticError + '_ {
    move |source| SyntheticError::Cache { source, path: path.to_path_buf() }
}

fn read_cached(dir: &Path, frames: usize) -> Option<Vec<Vec<u8>>> {
    let manifest = std::fs::read_to_string(dir.join("manifest.json")).ok()?;
    let v: serde_json::Value = serde_json::from_str(&manifest).ok()?;
    if v.get("version")?.as_u64()? != CACHE_VERSION as u64 || v.get("frames")?.as_u64()? != frames as u64 {
        return None;
    }
    (0..frames).map(|i| std::fs::read(dir.join(format!("{i:04}.jpg"))).ok()).collect()
}

/// Renders (or loads from the cache) one gait cycle of one camera.
pub fn render_cycle(
    rig: &RigConfig,
    cam: &CameraConfig,
    actor: &Actor,
    frames: usize,
) -> Result<Cycle, SyntheticError> {
    let model = camera_model(rig, cam);
    let key = cache_key(&model, actor.params(), frames, cam.mode.fps, rig.synthetic.jpeg_quality, rig.synthetic.seed);
    let dir = rig.synthetic.cache_dir.join(format!("{}-{key}", cam.id));
    if let Some(frames) = read_cached(&dir, frames) {
        info!(camera = %cam.id, dir = %dir.display(), "synthetic cycle loaded from cache");
        return Ok(Cycle { frames, dir });
    }
    // One renderer per cache entry at a time, across processes: others wait and then load it.
    std::fs::create_dir_all(&rig.synthetic.cache_dir).map_err(io_err(&rig.synthetic.cache_dir))?;
    let lock_path = rig.synthetic.cache_dir.join(format!(".{}-{key}.lock", cam.id));
    let lock_file = std::fs::File::create(&lock_path).map_err(io_err(&lock_path))?;
    let _lock = nix::fcntl::Flock::lock(lock_file, nix::fcntl::FlockArg::LockExclusive)
        .map_err(|(_, e)| io_err(&lock_path)(std::io::Error::from(e)))?;
    if let Some(frames) = read_cached(&dir, frames) {
        return Ok(Cycle { frames, dir });
    }
    info!(camera = %cam.id, frames, "rendering one synthetic gait cycle");
    let tmp = rig.synthetic.cache_dir.join(format!(".{}-{key}.{}", cam.id, std::process::id()));
    std::fs::create_dir_all(&tmp).map_err(io_err(&tmp))?;
    let mut renderer = render::Renderer::new(model);
    let period = actor.cycle_s() / frames as f64;
    let mut out = Vec::with_capacity(frames);
    for i in 0..frames {
        let mesh = actor.mesh_at(i as f64 * period);
        let canvas = renderer.render(&mesh, rig.synthetic.seed ^ ((i as u64) << 20));
        let jpeg = render::encode_jpeg(canvas, rig.synthetic.jpeg_quality)
            .map_err(|message| SyntheticError::Encode { camera: cam.id.clone(), message })?;
        let path = tmp.join(format!("{i:04}.jpg"));
        std::fs::write(&path, &jpeg).map_err(io_err(&path))?;
        out.push(jpeg);
    }
    let manifest = serde_json::json!({
        "version": CACHE_VERSION, "frames": frames, "camera": cam.id,
        "what": "synthetic rig: one gait cycle of the digital actor, MJPEG",
    });
    let mpath = tmp.join("manifest.json");
    std::fs::write(&mpath, manifest.to_string()).map_err(io_err(&mpath))?;
    match std::fs::rename(&tmp, &dir) {
        Ok(()) => {}
        // Another process rendered the same entry first: keep theirs.
        Err(_) if read_cached(&dir, frames).is_some() => {
            let _ = std::fs::remove_dir_all(&tmp);
        }
        Err(e) => return Err(io_err(&dir)(e)),
    }
    Ok(Cycle { frames: out, dir })
}

impl SyntheticRig {
    /// Renders or loads one gait cycle per camera (in parallel) and makes the cameras.
    pub fn prepare(rig: &RigConfig, clock: SharedClock) -> Result<SyntheticRig, SyntheticError> {
        let fps = rig.cameras.first().map(|c| c.mode.fps).unwrap_or(60);
        let (params, frames) = actor_for(rig, fps);
        let actor = Actor::new(params)?;
        let cycles: Vec<Result<Cycle, SyntheticError>> =
            rig.cameras.par_iter().map(|cam| render_cycle(rig, cam, &actor, frames)).collect();
        let mut cameras = Vec::with_capacity(rig.cameras.len());
        for (index, (cam, cycle)) in rig.cameras.iter().zip(cycles).enumerate() {
            let cycle = cycle?;
            cameras.push(SyntheticCamera::new(cam, index, rig.synthetic.seed, Arc::new(cycle.frames), clock.clone()));
        }
        Ok(SyntheticRig { cameras, actor_params: params, frames_per_cycle: frames })
    }

    /// Lets every camera see the sync flash LED of the simulated trigger
    /// box, with the sensor timing of `flash` (exposure, rolling-shutter
    /// readout, the lit region); see [`SyntheticCamera::attach_flash`].
    pub fn attach_flash(&mut self, rig: &RigConfig, led: &Arc<FlashLed>, flash: &FlashSection) {
        for (cam, cfg) in self.cameras.iter_mut().zip(&rig.cameras) {
            let t = gaitrig_core::flash::camera_timing(cfg, flash);
            cam.attach_flash(FlashRender {
                led: Arc::clone(led),
                line_ns: t.line_ns,
                exposure_ns: t.exposure_ns,
                region: t.region,
                gain: gaitrig_core::flash::LED_GAIN,
                quality: rig.synthetic.jpeg_quality,
            });
        }
    }

    /// The cameras, as frame sources.
    pub fn into_sources(self) -> Vec<Box<dyn FrameSource>> {
        self.cameras.into_iter().map(|c| Box::new(c) as Box<dyn FrameSource>).collect()
    }

    /// The cameras, as their concrete type.
    pub fn into_cameras(self) -> Vec<SyntheticCamera> {
        self.cameras
    }
}

/// How a synthetic camera renders the sync flash LED.
#[derive(Debug, Clone)]
pub struct FlashRender {
    /// The LED (switched by the simulated trigger box).
    pub led: Arc<FlashLed>,
    /// Rolling-shutter line time, ns.
    pub line_ns: f64,
    /// Exposure time, ns.
    pub exposure_ns: f64,
    /// Region the LED lights (fractions).
    pub region: [f64; 4],
    /// Brightening of a fully lit row, grey levels.
    pub gain: f32,
    /// JPEG quality of re-encoded frames.
    pub quality: u8,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum State {
    Closed,
    Open,
    Streaming,
}

/// One synthetic camera: loops its rendered cycle in real time.
#[derive(Debug)]
pub struct SyntheticCamera {
    id: String,
    frames: Arc<Vec<Vec<u8>>>,
    width: u32,
    height: u32,
    period_ns: u64,
    offset_ns: i64,
    jitter: Option<Normal<f64>>,
    phase_ns: u64,
    /// The phase of the first start (`phase_ms`), unless `random_phase`.
    first_phase_ns: Option<u64>,
    /// A phase set by [`SyntheticCamera::set_phase_ns`] for the next start.
    next_phase_ns: Option<u64>,
    seed: u64,
    index: usize,
    starts: u64,
    drift: f64,
    rng: rand_chacha::ChaCha8Rng,
    clock: SharedClock,
    state: State,
    next_k: u64,
    t0: MonoNs,
    last_reported: Option<MonoNs>,
    flash: Option<FlashRender>,
    flash_frame: Vec<u8>,
    flash_windows: Vec<FlashWindow>,
    /// The camera's transfer buffer (see the module docs), preallocated.
    transfer: Vec<u8>,
}

impl SyntheticCamera {
    /// A camera looping `frames` with the configured timing.
    pub fn new(
        cam: &CameraConfig,
        index: usize,
        seed: u64,
        frames: Arc<Vec<Vec<u8>>>,
        clock: SharedClock,
    ) -> SyntheticCamera {
        let s = &cam.synthetic;
        let jitter_ns = s.jitter_ms * 1e6;
        let largest = frames.iter().map(Vec::len).max().unwrap_or(0);
        SyntheticCamera {
            id: cam.id.clone(),
            frames,
            width: cam.mode.width,
            height: cam.mode.height,
            period_ns: cam.mode.period_ns(),
            offset_ns: (s.offset_ms * 1e6).round() as i64,
            jitter: (jitter_ns > 0.0).then(|| Normal::new(0.0, jitter_ns)).and_then(Result::ok),
            phase_ns: 0,
            first_phase_ns: (!s.random_phase).then(|| (s.phase_ms * 1e6).round() as u64),
            next_phase_ns: None,
            seed,
            index,
            starts: 0,
            drift: s.drift_ppm * 1e-6,
            rng: rand_chacha::ChaCha8Rng::seed_from_u64(seed ^ (index as u64).wrapping_mul(0x5851_F42D_4C95_7F2D)),
            clock,
            state: State::Closed,
            next_k: 0,
            t0: MonoNs(0),
            last_reported: None,
            flash: None,
            flash_frame: Vec::new(),
            flash_windows: Vec::with_capacity(4),
            transfer: Vec::with_capacity(largest),
        }
    }

    /// Renders the sync flash: every frame whose rows expose while the LED
    /// is on is brightened row by row ([`overlay_flash`] with this frame's
    /// [`RowTiming`]). A camera cannot deliver a frame before its last row
    /// is exposed, so with a flash attached each frame is delivered at
    /// `max(reported, row-0 start + readout + exposure)`; its timestamp is
    /// unchanged.
    pub fn attach_flash(&mut self, render: FlashRender) {
        self.flash = Some(render);
    }

    /// The exposure time of frame `k` of the current stream.
    pub fn exposure_time(&self, k: u64) -> MonoNs {
        let t = k as f64 * self.period_ns as f64 * (1.0 + self.drift);
        self.t0.add_ns(self.phase_ns + t.round() as u64)
    }

    /// Sets the exposure phase of the next start only (instead of
    /// [`start_phase_ns`]).
    pub fn set_phase_ns(&mut self, phase_ns: u64) {
        self.next_phase_ns = Some(phase_ns % self.period_ns.max(1));
    }

    /// The exposure phase of the current (or last) stream, ns.
    pub fn phase_ns(&self) -> u64 {
        self.phase_ns
    }

    /// Streams started so far.
    pub fn starts(&self) -> u64 {
        self.starts
    }

    /// The frames of one cycle.
    pub fn cycle(&self) -> &Arc<Vec<Vec<u8>>> {
        &self.frames
    }
}

impl FrameSource for SyntheticCamera {
    fn camera_id(&self) -> &str {
        &self.id
    }

    fn open(&mut self) -> Result<SourceInfo, SourceError> {
        if self.frames.is_empty() {
            return Err(SourceError::Setup { camera: self.id.clone(), message: "no rendered frames".into() });
        }
        if self.state == State::Closed {
            self.state = State::Open;
        }
        Ok(SourceInfo {
            camera_id: self.id.clone(),
            width: self.width,
            height: self.height,
            fourcc: FOURCC_MJPG,
            frame_period_ns: self.period_ns,
            description: format!("synthetic camera ({} frames per gait cycle)", self.frames.len()),
            flags: flags::SYNTHETIC | flags::TS_SOE,
        })
    }

    fn start(&mut self) -> Result<(), SourceError> {
        match self.state {
            State::Closed => Err(SourceError::State { camera: self.id.clone(), call: "start", state: "closed" }),
            State::Streaming => Ok(()),
            State::Open => {
                let now = self.clock.now().0 + 5_000_000;
                self.t0 = MonoNs(now.div_ceil(self.period_ns) * self.period_ns);
                let period = self.period_ns.max(1);
                self.phase_ns = match (self.next_phase_ns.take(), self.starts, self.first_phase_ns) {
                    (Some(p), _, _) => p,
                    (None, 0, Some(p)) => p % period,
                    (None, n, _) => start_phase_ns(self.seed, self.index, n, period),
                };
                self.starts += 1;
                self.next_k = 0;
                self.last_reported = None;
                self.state = State::Streaming;
                Ok(())
            }
        }
    }

    fn next(&mut self, timeout: Duration) -> Result<Frame<'_>, SourceError> {
        if self.state != State::Streaming {
            let state = if self.state == State::Open { "open, not streaming" } else { "closed" };
            return Err(SourceError::State { camera: self.id.clone(), call: "next", state });
        }
        let k = self.next_k;
        let exposure = self.exposure_time(k);
        let jitter = self.jitter.map(|n| n.sample(&mut self.rng).round() as i64).unwrap_or(0);
        let mut reported = exposure.offset(self.offset_ns + jitter);
        if let Some(last) = self.last_reported
            && reported <= last
        {
            reported = last.add_ns(1);
        }
        let timing = self.flash.as_ref().map(|f| RowTiming {
            row0_start: exposure,
            line_ns: f.line_ns,
            exposure_ns: f.exposure_ns,
            height: self.height,
        });
        let exposed = timing.map(|t| {
            exposure.add_ns((t.line_ns * self.height.saturating_sub(1) as f64 + t.exposure_ns).max(0.0) as u64)
        });
        let deliver = exposed.map_or(reported, |e| e.max(reported));
        let now = self.clock.now();
        let deadline = now.add_ns(timeout.as_nanos() as u64);
        if deliver > deadline {
            self.clock.sleep_until(deadline);
            return Err(SourceError::Timeout { camera: self.id.clone(), waited_ms: timeout.as_millis() as u64 });
        }
        self.clock.sleep_until(deliver);
        self.next_k += 1;
        self.last_reported = Some(reported);
        let cycle = &self.frames[(k % self.frames.len() as u64) as usize];
        let mut flashed = false;
        if let (Some(f), Some(t), Some(end)) = (&self.flash, timing, exposed) {
            f.led.windows_between(exposure, end, &mut self.flash_windows);
            if !self.flash_windows.is_empty() {
                match overlay_flash(&self.id, cycle, &t, &self.flash_windows, f.region, f.gain, f.quality) {
                    Ok(Some(jpeg)) => {
                        self.flash_frame = jpeg;
                        flashed = true;
                    }
                    Ok(None) => {}
                    Err(e) => tracing::debug!(camera = %self.id, sequence = k, "flash not rendered: {e}"),
                }
            }
        }
        // The flash frame was just encoded, so it is warm already; a cycle
        // frame goes through the transfer buffer (no allocation: it holds the
        // largest frame of the cycle).
        let data = if flashed {
            &self.flash_frame
        } else {
            self.transfer.clear();
            self.transfer.extend_from_slice(cycle);
            &self.transfer
        };
        Ok(Frame {
            meta: FrameMeta {
                sequence: k,
                capture: reported,
                width: self.width,
                height: self.height,
                fourcc: FOURCC_MJPG,
                flags: flags::SYNTHETIC | flags::TS_SOE,
            },
            data,
        })
    }

    fn stop(&mut self) -> Result<(), SourceError> {
        if self.state == State::Streaming {
            self.state = State::Open;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use gaitrig_core::clock::MockClock;
    use gaitrig_core::config::{Mode, SyntheticCamera as SynCfg};

    fn camera(offset_ms: f64, jitter_ms: f64, phase_ms: f64, drift_ppm: f64) -> CameraConfig {
        CameraConfig {
            id: "c".into(),
            selector: "synthetic:0".into(),
            mode: Mode { width: 64, height: 48, format: "MJPG".into(), fps: 60 },
            angle_deg: 90.0,
            height_m: 0.5,
            radius_m: 2.5,
            controls: Default::default(),
            synthetic: SynCfg { offset_ms, jitter_ms, phase_ms, drift_ppm, distortion: None, random_phase: false },
        }
    }

    fn frames() -> Arc<Vec<Vec<u8>>> {
        let rgb = vec![100u8; 64 * 48 * 3];
        let img = turbojpeg::Image {
            pixels: rgb.as_slice(),
            width: 64,
            pitch: 192,
            height: 48,
            format: turbojpeg::PixelFormat::RGB,
        };
        Arc::new(vec![turbojpeg::compress(img, 80, turbojpeg::Subsamp::Sub2x1).unwrap().to_vec(); 3])
    }

    #[test]
    fn timestamps_carry_offset_jitter_phase_and_drift() {
        let clock = Arc::new(MockClock::new(MonoNs(1_000_000_000), 0));
        let mut cam = SyntheticCamera::new(&camera(4.0, 0.5, 3.0, 100.0), 0, 7, frames(), clock.clone());
        cam.open().unwrap();
        cam.start().unwrap();
        let n = 3000;
        let mut residuals = Vec::new();
        let mut last = 0;
        for k in 0..n {
            let cycle = Arc::clone(cam.cycle());
            let f = cam.next(Duration::from_secs(1)).unwrap();
            let (meta, len) = (f.meta, f.data.len());
            assert_eq!(meta.sequence, k);
            assert!(meta.capture.0 > last, "strictly increasing");
            last = meta.capture.0;
            residuals.push(meta.capture.diff(cam.exposure_time(k)) as f64);
            // Frames come from the cycle in order.
            assert_eq!(len, cycle[(k % 3) as usize].len());
        }
        let mean = residuals.iter().sum::<f64>() / n as f64;
        let sd = (residuals.iter().map(|r| (r - mean).powi(2)).sum::<f64>() / n as f64).sqrt();
        assert!((mean - 4e6).abs() < 0.05e6, "mean offset {mean}");
        assert!((sd - 0.5e6).abs() < 0.05e6, "jitter sd {sd}");
        // Exposure grid: phase and drift.
        let t0 = cam.exposure_time(0).0 - 3_000_000;
        assert_eq!(t0 % 16_666_666, 0, "start on the period grid");
        let span = cam.exposure_time(1000).0 - cam.exposure_time(0).0;
        let expect = 1000.0 * 16_666_666.0 * (1.0 + 100e-6);
        assert!((span as f64 - expect).abs() < 2.0, "drift: {span} vs {expect}");
    }

    /// The flash LED: frames whose rows expose while it is on come out
    /// brightened row by row (the onset row where the rolling shutter meets
    /// the LED), the others byte-identical; timestamps keep their model, and
    /// a frame is delivered once its last row is exposed.
    #[test]
    fn flash_is_rendered_at_the_right_frame_and_row() {
        let clock = Arc::new(MockClock::new(MonoNs(1_000_000_000), 0));
        let mut cam = SyntheticCamera::new(&camera(3.0, 0.0, 0.0, 0.0), 0, 7, frames(), clock.clone());
        let led = Arc::new(FlashLed::default());
        let (line_ns, exposure_ns) = (16_666_666.0 * 0.9 / 48.0, 2_000_000.0);
        cam.attach_flash(FlashRender {
            led: led.clone(),
            line_ns,
            exposure_ns,
            region: [0.0, 0.0, 1.0, 1.0],
            gain: 40.0,
            quality: 90,
        });
        cam.open().unwrap();
        cam.start().unwrap();
        // LED on so that frame 3's half-lit row is row 24 (the middle).
        let s3 = cam.exposure_time(3);
        let on = s3.add_ns((exposure_ns / 2.0 + 24.0 * line_ns) as u64);
        led.switch_on(FlashWindow { on, duration_ns: 60_000_000 });
        let mut means = Vec::new();
        for k in 0..8u64 {
            let cycle = Arc::clone(cam.cycle());
            let expect = cam.exposure_time(k).add_ns(3_000_000);
            let f = cam.next(Duration::from_secs(1)).unwrap();
            assert_eq!(f.meta.capture, expect, "the timestamp keeps its model");
            let img = turbojpeg::decompress(f.data, turbojpeg::PixelFormat::GRAY).unwrap();
            let row_mean = |y: usize| {
                img.pixels[y * img.pitch..][..img.width].iter().map(|&v| v as f64).sum::<f64>() / img.width as f64
            };
            means.push((row_mean(2), row_mean(45)));
            if k < 3 {
                assert_eq!(f.data, &cycle[(k % 3) as usize][..], "frame {k} is before the flash");
            }
        }
        let base = means[0].0;
        // Frame 3: top rows dark, bottom rows lit; frame 4 and 5 fully lit.
        assert!((means[3].0 - base).abs() < 4.0, "{means:?}");
        assert!(means[3].1 - means[0].1 > 30.0, "{means:?}");
        assert!(means[5].0 - base > 30.0 && means[5].1 - means[0].1 > 30.0, "{means:?}");
        // The delivery waits for the last row: readout + exposure after row 0 starts.
        let readout_end = cam.exposure_time(7).add_ns((line_ns * 47.0 + exposure_ns) as u64);
        assert!(
            gaitrig_core::clock::Clock::now(clock.as_ref()) >= readout_end,
            "delivered before its last row was exposed"
        );
    }

    /// A restarted stream starts at a new exposure phase (as a UVC camera's
    /// does), the first at the configured one; the phases depend only on
    /// the seed, the camera and the start count, and spread over the period.
    #[test]
    fn restarts_pick_new_reproducible_phases() {
        let period = 16_666_666u64;
        let run = |seed: u64, index: usize| {
            let clock = Arc::new(MockClock::new(MonoNs(1_000_000_000), 0));
            let mut cam = SyntheticCamera::new(&camera(2.0, 0.3, 3.0, 0.0), index, seed, frames(), clock);
            cam.open().unwrap();
            let mut phases = Vec::new();
            for _ in 0..40 {
                cam.start().unwrap();
                let _ = cam.next(Duration::from_secs(1)).unwrap();
                let e = cam.exposure_time(0).0;
                assert_eq!(e % period, cam.phase_ns(), "the phase is the exposure's offset from the grid");
                phases.push(cam.phase_ns());
                cam.stop().unwrap();
            }
            assert_eq!(cam.starts(), 40);
            phases
        };
        let a = run(7, 0);
        assert_eq!(a[0], 3_000_000, "the first start keeps phase_ms");
        assert_eq!(a, run(7, 0), "reproducible from seed, camera and start count");
        assert_ne!(a, run(8, 0), "another seed, other phases");
        assert_ne!(a, run(7, 1), "another camera, other phases");
        let mut distinct = a.clone();
        distinct.sort_unstable();
        distinct.dedup();
        assert_eq!(distinct.len(), a.len(), "every restart lands somewhere new");
        // Spread over the whole period: every sixth of it is hit.
        let mut bins = [0; 6];
        for p in &a[1..] {
            bins[(*p * 6 / period) as usize] += 1;
        }
        assert!(bins.iter().all(|&b| b > 0), "{bins:?}");
    }

    #[test]
    fn wrong_calls_are_state_errors() {
        let clock = Arc::new(MockClock::new(MonoNs(0), 0));
        let mut cam = SyntheticCamera::new(&camera(0.0, 0.0, 0.0, 0.0), 0, 1, frames(), clock);
        assert!(matches!(cam.start(), Err(SourceError::State { .. })));
        assert!(matches!(cam.next(Duration::from_millis(1)), Err(SourceError::State { .. })));
        cam.open().unwrap();
        assert!(matches!(cam.next(Duration::from_millis(1)), Err(SourceError::State { .. })));
        cam.start().unwrap();
        // A frame that is not due within the timeout is a timeout.
        let _ = cam.next(Duration::from_secs(1)).unwrap();
        assert!(matches!(cam.next(Duration::from_nanos(1)), Err(SourceError::Timeout { .. })));
    }

    #[test]
    fn cadence_rounds_to_whole_frames_per_cycle() {
        let text =
            std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/../../firmware-config/synthetic.toml"))
                .unwrap();
        let cfg = gaitrig_core::config::parse(&text, Path::new("synthetic.toml")).unwrap();
        let (p, n) = actor_for(&cfg, 60);
        assert_eq!(n, 65);
        assert!((p.cadence_steps_per_min - 120.0 * 60.0 / 65.0).abs() < 1e-9);
    }
}
