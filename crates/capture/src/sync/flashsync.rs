//! `gaitctl sync` in flash mode, inside gaitd: fire the trigger box's LED a
//! few times, find each flash's onset in every camera's frames, and estimate
//! each camera's timestamp latency offset.
//!
//! # How a run goes
//! 1. [`FlashCollector`] (a frame tap present in every capture run, idle
//!    until armed) is armed: from then on it keeps, per camera, the
//!    `(sequence, timestamp)` of every frame and a ring of the last
//!    [`RING_FRAMES`] frames' bytes.
//! 2. After a lead-in, the box fires `count` flashes `interval` apart; each
//!    report gives the LED's on time on the rig clock (the box clock mapped
//!    through the ping fit). Once the frames up to 8 periods after a flash
//!    have arrived, the frames from 3 periods before to 5 after are copied
//!    out of the ring.
//! 3. Per camera, the frames' timestamps are de-jittered by a line fit over
//!    all frames of the run ([`PeriodEstimator`]: the sensor's own clock is
//!    regular, USB arrival adds the jitter), and every flash is measured
//!    with [`measure_offset`]; the camera's offset is the median over the
//!    flashes that show a usable onset (at least [`MIN_FLASHES`], or every
//!    flash when fewer were fired).
//!
//! The collector copies frames only while armed (a few seconds); its ring
//! buffers grow to the frame size once, are reused, and are freed when the
//! run ends. Its tap never
//! blocks: when the run's thread holds a camera's ring (to copy frames
//! out), that frame is skipped for the sync, and counted.
//!
//! ```
//! use gaitrig_core::config::trigger::FlashSection;
//! let cfg = gaitrig_core::config::load(concat!(env!("CARGO_MANIFEST_DIR"), "/../../firmware-config/synthetic.toml").as_ref()).unwrap();
//! let t = gaitrig_capture::sync::flashsync::camera_timing(&cfg.cameras[0], &FlashSection::default());
//! // 60 fps, readout 0.9 of the period over 1080 rows; 8 ms exposure by default.
//! assert!((t.line_ns - 16_666_666.0 * 0.9 / 1080.0).abs() < 1.0);
//! assert_eq!(t.exposure_ns, 8_000_000.0);
//! ```

use super::SyncError;
use super::trigger::TriggerBox;
use gaitrig_core::clock::{MonoNs, PeriodEstimator, SharedClock};
use gaitrig_core::config::RigConfig;
use gaitrig_core::config::trigger::FlashSection;
use gaitrig_core::flash::{CameraTiming, measure_offset, median_offset};
use gaitrig_core::frame::FrameHeader;
use gaitrig_core::tap::status::FlashCollectorStatus;
use gaitrig_core::tap::{FrameTap, TapStatus};
use serde::{Deserialize, Serialize};
use std::sync::Mutex;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};

/// Frames kept per camera while armed.
pub const RING_FRAMES: usize = 40;
/// Timestamps kept per camera while armed (a minute at 60 fps).
pub const TIMES_KEPT: usize = 4096;
/// Fewest usable flashes per camera (when at least that many were fired).
pub const MIN_FLASHES: usize = 2;
pub use gaitrig_core::flash::{MIN_STEP, camera_timing};

#[derive(Debug, Default)]
struct Ring {
    /// `(sequence, capture ns, bytes)`, oldest overwritten.
    slots: Vec<(u64, u64, Vec<u8>)>,
    next: usize,
    filled: usize,
    times: Vec<(u64, u64)>,
}

impl Ring {
    fn reset(&mut self) {
        if self.slots.len() != RING_FRAMES {
            self.slots = (0..RING_FRAMES).map(|_| (0, 0, Vec::new())).collect();
        }
        self.slots.iter_mut().for_each(|s| s.2.clear());
        self.next = 0;
        self.filled = 0;
        self.times.clear();
        self.times.reserve(TIMES_KEPT);
    }

    fn push(&mut self, sequence: u64, capture: u64, payload: &[u8]) {
        if self.slots.is_empty() {
            return;
        }
        if self.times.len() < TIMES_KEPT {
            self.times.push((sequence, capture));
        }
        let slot = &mut self.slots[self.next];
        slot.0 = sequence;
        slot.1 = capture;
        slot.2.clear();
        slot.2.extend_from_slice(payload);
        self.next = (self.next + 1) % self.slots.len();
        self.filled = (self.filled + 1).min(self.slots.len());
    }

    fn newest(&self) -> Option<u64> {
        (self.filled > 0).then(|| self.slots[(self.next + self.slots.len() - 1) % self.slots.len()].1)
    }
}

/// The frame tap behind flash sync; see the module docs.
#[derive(Debug)]
pub struct FlashCollector {
    cams: Vec<Mutex<Ring>>,
    armed: AtomicBool,
    skipped: AtomicU64,
}

fn lock(m: &Mutex<Ring>) -> std::sync::MutexGuard<'_, Ring> {
    m.lock().unwrap_or_else(std::sync::PoisonError::into_inner)
}

/// One frame copied out of the collector.
#[derive(Debug, Clone)]
pub struct CollectedFrame {
    /// Camera sequence.
    pub sequence: u64,
    /// Reported capture time.
    pub capture: MonoNs,
    /// The MJPEG bytes.
    pub data: Vec<u8>,
}

impl FlashCollector {
    /// A collector for `cameras` cameras (by rig index), idle.
    pub fn new(cameras: usize) -> FlashCollector {
        FlashCollector {
            cams: (0..cameras).map(|_| Mutex::new(Ring::default())).collect(),
            armed: AtomicBool::new(false),
            skipped: AtomicU64::new(0),
        }
    }

    /// Starts keeping frames (forgets what an earlier run kept).
    pub fn arm(&self) {
        for c in &self.cams {
            lock(c).reset();
        }
        self.skipped.store(0, Ordering::Relaxed);
        self.armed.store(true, Ordering::Release);
    }

    /// Stops keeping frames and frees the ring buffers.
    pub fn disarm(&self) {
        self.armed.store(false, Ordering::Release);
        for c in &self.cams {
            let mut g = lock(c);
            g.slots = Vec::new();
            g.times = Vec::new();
            g.filled = 0;
            g.next = 0;
        }
    }

    /// Frames skipped because their ring was busy.
    pub fn skipped(&self) -> u64 {
        self.skipped.load(Ordering::Relaxed)
    }

    /// The newest kept capture time of a camera.
    pub fn newest(&self, camera: usize) -> Option<MonoNs> {
        self.cams.get(camera).and_then(|c| lock(c).newest()).map(MonoNs)
    }

    /// Copies out the kept frames of `camera` captured in `[from, to]`, in capture order.
    pub fn frames_between(&self, camera: usize, from: MonoNs, to: MonoNs) -> Vec<CollectedFrame> {
        let Some(c) = self.cams.get(camera) else { return Vec::new() };
        let g = lock(c);
        let mut v: Vec<CollectedFrame> = g
            .slots
            .iter()
            .filter(|s| !s.2.is_empty() && s.1 >= from.0 && s.1 <= to.0)
            .map(|s| CollectedFrame { sequence: s.0, capture: MonoNs(s.1), data: s.2.clone() })
            .collect();
        v.sort_by_key(|f| f.capture);
        v
    }

    /// The `(sequence, capture)` of every frame of `camera` since arming.
    pub fn timestamps(&self, camera: usize) -> Vec<(u64, MonoNs)> {
        self.cams.get(camera).map(|c| lock(c).times.iter().map(|&(s, t)| (s, MonoNs(t))).collect()).unwrap_or_default()
    }
}

impl FrameTap for FlashCollector {
    fn name(&self) -> &str {
        "flash"
    }

    fn frame(&self, header: &FrameHeader, payload: &[u8]) {
        if !self.armed.load(Ordering::Acquire) {
            return;
        }
        let Some(c) = self.cams.get(header.camera_index as usize) else { return };
        match c.try_lock() {
            Ok(mut g) => g.push(header.sequence, header.capture_mono_ns, payload),
            Err(std::sync::TryLockError::Poisoned(p)) => {
                p.into_inner().push(header.sequence, header.capture_mono_ns, payload)
            }
            Err(std::sync::TryLockError::WouldBlock) => {
                self.skipped.fetch_add(1, Ordering::Relaxed);
            }
        }
    }

    fn status(&self) -> Option<TapStatus> {
        Some(TapStatus::FlashCollector(FlashCollectorStatus {
            cameras: self.cams.len(),
            armed: self.armed.load(Ordering::Relaxed),
            skipped: self.skipped(),
        }))
    }
}

/// What a flash sync run does.
#[derive(Debug, Clone, PartialEq)]
pub struct FlashPlan {
    /// Camera ids, by rig index.
    pub ids: Vec<String>,
    /// Their timing.
    pub timings: Vec<CameraTiming>,
    /// Flashes to fire.
    pub count: u32,
    /// Time between flashes, ns.
    pub interval_ns: u64,
    /// LED on time, µs.
    pub duration_us: u32,
    /// Frames to collect before the first flash, ns.
    pub lead_in_ns: u64,
}

impl FlashPlan {
    /// The plan for a rig and its trigger box's `[flash]` section.
    pub fn for_rig(cfg: &RigConfig, flash: &FlashSection, count: Option<u32>) -> FlashPlan {
        FlashPlan {
            ids: cfg.cameras.iter().map(|c| c.id.clone()).collect(),
            timings: cfg.cameras.iter().map(|c| camera_timing(c, flash)).collect(),
            count: count.unwrap_or(flash.count).clamp(1, 100),
            interval_ns: (flash.interval_ms * 1e6) as u64,
            duration_us: (flash.duration_ms * 1e3) as u32,
            lead_in_ns: 700_000_000,
        }
    }
}

/// One flash the box fired.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct FiredFlash {
    /// The flash number.
    pub n: u32,
    /// LED on, rig clock (CLOCK_MONOTONIC ns).
    pub rig_mono_ns: u64,
    /// LED on, box clock, µs.
    pub device_us: u64,
}

/// One camera's result.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CameraOffsetResult {
    /// Camera id.
    pub camera: String,
    /// The measured offset (reported timestamp minus row-0 exposure start), ms.
    pub offset_ms: Option<f64>,
    /// The offset in effect before, ms.
    pub previous_ms: f64,
    /// Per fired flash: the offset it gave, ms (`None`: no usable onset).
    pub flash_offsets_ms: Vec<Option<f64>>,
    /// Largest minus smallest per-flash offset, ms (a quality figure).
    pub spread_ms: f64,
    /// Frames seen during the run.
    pub frames: u64,
    /// RMS timestamp jitter around the camera's frame clock, ms.
    pub jitter_ms: Option<f64>,
    /// Why there is no offset.
    pub error: Option<String>,
}

/// The result of a flash sync run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FlashSyncReport {
    /// The flashes fired.
    pub flashes: Vec<FiredFlash>,
    /// Per camera, by rig index.
    pub cameras: Vec<CameraOffsetResult>,
    /// The box clock's drift against the rig clock, ppm.
    pub box_drift_ppm: Option<f64>,
    /// Frames the collector skipped.
    pub skipped_frames: u64,
    /// The rig file the offsets were written to (`None`: dry run or nothing measured).
    pub written: Option<std::path::PathBuf>,
    /// Whether the running frameset assembly uses the new offsets.
    pub applied: bool,
    /// Why the offsets could not be written to the rig file (they apply to the running capture anyway).
    #[serde(default)]
    pub write_error: Option<String>,
}

/// What a flash sync run left undone (its report says the rest).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum FlashSyncShortfall {
    /// The offsets were measured and applied, but the rig file is unchanged.
    #[error("the offsets apply to this capture run only; the rig file is unchanged: {write_error}")]
    NotWritten {
        /// Why the rig file could not be written (formatted in gaitd).
        write_error: String,
    },
    /// Some cameras have no offset.
    #[error("no offset measured for {} (their offsets are unchanged)", cameras.join(", "))]
    NotMeasured {
        /// Their ids.
        cameras: Vec<String>,
    },
}

impl FlashSyncReport {
    /// The measured offsets by camera id, ms.
    pub fn offsets_ms(&self) -> std::collections::BTreeMap<String, f64> {
        self.cameras.iter().filter_map(|c| c.offset_ms.map(|o| (c.camera.clone(), o))).collect()
    }

    /// Whether the run did all it should: every camera measured and the rig
    /// file written (unless `dry_run`).
    pub fn shortfall(&self) -> Result<(), FlashSyncShortfall> {
        if let Some(e) = &self.write_error {
            return Err(FlashSyncShortfall::NotWritten { write_error: e.clone() });
        }
        let failed: Vec<String> =
            self.cameras.iter().filter(|c| c.offset_ms.is_none()).map(|c| c.camera.clone()).collect();
        if !failed.is_empty() {
            return Err(FlashSyncShortfall::NotMeasured { cameras: failed });
        }
        Ok(())
    }

    /// The report for people (`gaitctl sync`): the flashes, one line per
    /// camera, and where the offsets went.
    pub fn to_text(&self, dry_run: bool) -> String {
        use std::fmt::Write;
        let mut out = String::new();
        let _ = writeln!(
            out,
            "{} flashes fired; trigger box clock {}",
            self.flashes.len(),
            self.box_drift_ppm.map_or("not fitted".into(), |d| format!("{d:+.1} ppm off the rig clock"))
        );
        let _ = writeln!(
            out,
            "{:<10} {:>12} {:>12} {:>8} {:>10} {:>10}",
            "camera", "offset ms", "before ms", "flashes", "spread ms", "jitter ms"
        );
        for c in &self.cameras {
            let used = c.flash_offsets_ms.iter().flatten().count();
            let _ = writeln!(
                out,
                "{:<10} {:>12} {:>12.3} {:>8} {:>10.3} {:>10}",
                c.camera,
                c.offset_ms.map_or("-".into(), |o| format!("{o:.3}")),
                c.previous_ms,
                format!("{used}/{}", c.flash_offsets_ms.len()),
                c.spread_ms,
                c.jitter_ms.map_or("-".into(), |j| format!("{j:.3}"))
            );
            if let Some(e) = &c.error {
                let _ = writeln!(out, "           ! {e}");
            }
        }
        let _ = match (&self.written, self.applied) {
            (Some(p), true) => writeln!(out, "offsets written to {} and applied", p.display()),
            (Some(p), false) => writeln!(out, "offsets written to {}", p.display()),
            (None, _) if dry_run => writeln!(out, "dry run: nothing written"),
            (None, _) => writeln!(out, "nothing written"),
        };
        out
    }
}

struct Disarm<'a>(&'a FlashCollector);

impl Drop for Disarm<'_> {
    fn drop(&mut self) {
        self.0.disarm();
    }
}

/// Runs flash sync (see the module docs): fires the flashes through `tb`,
/// collects frames through `collector` (which must be a tap of the running
/// capture) and measures every camera. `previous` are the offsets in effect, ms.
pub fn run(
    tb: &TriggerBox,
    collector: &FlashCollector,
    plan: &FlashPlan,
    previous: &[f64],
    clock: &SharedClock,
) -> Result<FlashSyncReport, SyncError> {
    let n_cams = plan.ids.len();
    let max_period = plan.timings.iter().map(|t| t.period_ns).fold(0.0f64, f64::max) as u64;
    let settle = 8 * max_period + 60_000_000;
    collector.arm();
    let guard = Disarm(collector);
    let start = clock.now().add_ns(plan.lead_in_ns);
    let mut fired = Vec::new();
    // Per flash, per camera: the frames around it.
    let mut windows: Vec<Vec<Vec<CollectedFrame>>> = Vec::new();
    let mut last_error = None;
    for i in 0..plan.count as u64 {
        clock.sleep_until(start.add_ns(i * plan.interval_ns));
        let report = match tb.flash(plan.duration_us) {
            Ok(r) => r,
            Err(e) => {
                tracing::warn!("sync flash {} not confirmed: {e}", i + 1);
                last_error = Some(e);
                continue;
            }
        };
        fired.push(FiredFlash { n: report.n, rig_mono_ns: report.rig.0, device_us: report.t_us });
        clock.sleep_until(report.rig.add_ns(settle));
        let per_cam = (0..n_cams)
            .map(|c| {
                let p = plan.timings[c].period_ns as u64;
                collector.frames_between(c, MonoNs(report.rig.0.saturating_sub(3 * p)), report.rig.add_ns(5 * p))
            })
            .collect();
        windows.push(per_cam);
    }
    if fired.is_empty() {
        return Err(last_error.unwrap_or(SyncError::Thread { what: "no flash was fired" }));
    }
    let all_times: Vec<Vec<(u64, MonoNs)>> = (0..n_cams).map(|c| collector.timestamps(c)).collect();
    let skipped = collector.skipped();
    drop(guard);
    let need = MIN_FLASHES.min(fired.len());
    let mut cameras = Vec::with_capacity(n_cams);
    for c in 0..n_cams {
        let id = &plan.ids[c];
        let timing = &plan.timings[c];
        let times = &all_times[c];
        let mut est = PeriodEstimator::new(timing.period_ns as u64, times.len().max(8));
        for &(s, t) in times {
            est.push(s, t);
        }
        let fit = est.estimate();
        let mut per_flash = Vec::with_capacity(fired.len());
        let mut errors = Vec::new();
        for (f, w) in fired.iter().zip(&windows) {
            let frames = &w[c];
            let Some(fit) = fit else {
                per_flash.push(None);
                continue;
            };
            // De-jittered times; a frame from before a stream restart keeps its own.
            let view: Vec<(MonoNs, &[u8])> = frames
                .iter()
                .map(|fr| {
                    let p = fit.predict(fr.sequence);
                    let t = if p.0.abs_diff(fr.capture.0) <= (timing.period_ns / 4.0) as u64 { p } else { fr.capture };
                    (t, fr.data.as_slice())
                })
                .collect();
            match measure_offset(id, &view, MonoNs(f.rig_mono_ns), timing) {
                Ok(o) => per_flash.push(o),
                Err(e) => {
                    errors.push(e);
                    per_flash.push(None);
                }
            }
        }
        let got: Vec<i64> = per_flash.iter().flatten().copied().collect();
        let spread = match (got.iter().min(), got.iter().max()) {
            (Some(a), Some(b)) => (b - a) as f64 / 1e6,
            _ => 0.0,
        };
        let error = if fit.is_none() {
            Some(format!("camera {id}: too few frames during the sync ({})", times.len()))
        } else if got.len() < need {
            Some(format!(
                "camera {id}: the flash showed in {} of {} flashes, {need} needed (is the LED in view? {})",
                got.len(),
                fired.len(),
                errors.first().map_or("no brightness step found".to_string(), |e| gaitrig_core::error::chain(e))
            ))
        } else {
            None
        };
        let offset_ms = if error.is_none() { median_offset(&got).map(|o| o as f64 / 1e6) } else { None };
        cameras.push(CameraOffsetResult {
            camera: id.clone(),
            offset_ms,
            previous_ms: previous.get(c).copied().unwrap_or(0.0),
            flash_offsets_ms: per_flash.iter().map(|o| o.map(|v| v as f64 / 1e6)).collect(),
            spread_ms: spread,
            frames: times.len() as u64,
            jitter_ms: fit.map(|f| f.jitter_rms_ns / 1e6),
            error,
        });
    }
    Ok(FlashSyncReport {
        flashes: fired,
        cameras,
        box_drift_ppm: tb.clock_fit().0,
        skipped_frames: skipped,
        written: None,
        applied: false,
        write_error: None,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn collector_keeps_frames_only_while_armed_and_in_a_bounded_ring() {
        let c = FlashCollector::new(2);
        let mut h = FrameHeader::new("cam1", 1);
        h.capture_mono_ns = 5;
        c.frame(&h, &[1, 2, 3]);
        assert!(c.timestamps(1).is_empty(), "idle collector keeps nothing");
        c.arm();
        for k in 0..(RING_FRAMES as u64 + 10) {
            h.sequence = k;
            h.capture_mono_ns = 1_000 + k * 100;
            c.frame(&h, &[k as u8; 4]);
        }
        assert_eq!(c.timestamps(1).len(), RING_FRAMES + 10);
        assert!(c.timestamps(0).is_empty());
        let all = c.frames_between(1, MonoNs(0), MonoNs(u64::MAX));
        assert_eq!(all.len(), RING_FRAMES, "the ring is bounded");
        assert_eq!(all.first().map(|f| f.sequence), Some(10));
        assert!(all.windows(2).all(|w| w[0].capture < w[1].capture));
        let some = c.frames_between(1, MonoNs(1_000 + 20 * 100), MonoNs(1_000 + 22 * 100));
        assert_eq!(some.iter().map(|f| f.sequence).collect::<Vec<_>>(), vec![20, 21, 22]);
        assert_eq!(some[0].data, vec![20u8; 4]);
        assert_eq!(c.newest(1), Some(MonoNs(1_000 + (RING_FRAMES as u64 + 9) * 100)));
        c.disarm();
        h.capture_mono_ns = 99_999;
        c.frame(&h, &[0]);
        assert!(c.timestamps(1).is_empty() && c.frames_between(1, MonoNs(0), MonoNs(u64::MAX)).is_empty());
        // An unknown camera index is ignored.
        c.arm();
        c.frame(&FrameHeader::new("x", 9), &[0]);
        assert_eq!(c.skipped(), 0);
    }
}
