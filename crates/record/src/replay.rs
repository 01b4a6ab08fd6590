//! Replay of a recording as camera sources: one [`ReplayCamera`] per camera
//! in the file, each a [`FrameSource`], so `gaitd` runs its whole pipeline on a
//! recording (`rig.source = "replay"`), and `gaitctl replay` publishes it.
//!
//! The file is memory-mapped once ([`ReplayFile`]); `next` lends each JPEG
//! straight out of the map (no copy, no allocation). Frames carry their
//! recorded metadata: sequence, capture time (CLOCK_MONOTONIC of the
//! recording), size, fourcc and the stream's flags, plus
//! [`flags::REPLAY`]. Pacing is the pure [`Pacer`]: frame `t` of pass `k` is
//! due at `start + (k * loop_period + t - t0) / speed` on the replay clock, so
//! inter-frame timing is the original one (scaled by `speed`), all cameras of
//! a file share one origin and stay in step, and `Pace::Max` sends as fast as
//! the consumer takes. With looping, pass `k` shifts capture times by
//! `k * loop_period` (duration of the recording plus one frame period) and
//! sequences by `k * (last - first + 1)`, so both keep increasing.
//!
//! ```
//! use gaitrig_core::clock::MonoNs;
//! use gaitrig_record::replay::{Pace, Pacer};
//! let p = Pacer { rec_start: MonoNs(1_000), loop_period_ns: 10_000, pace: Pace::Speed(2.0) };
//! // 4 us into the recording is 2 us into a replay at double speed.
//! assert_eq!(p.due(MonoNs(50), 0, MonoNs(5_000)), Some(MonoNs(2_050)));
//! // The second pass starts one loop period later.
//! assert_eq!(p.shift(1, MonoNs(5_000)), MonoNs(15_000));
//! assert_eq!(Pacer { pace: Pace::Max, ..p }.due(MonoNs(50), 0, MonoNs(5_000)), None);
//! ```

use crate::RecordError;
use crate::reader::{CameraTrack, FrameRef, IndexOptions, Recording, RecordingIndex};
use gaitrig_core::clock::{MonoNs, SharedClock};
use gaitrig_core::frame::FrameMeta;
use gaitrig_core::frame::flags;
use gaitrig_core::source::{Frame, FrameSource, SourceError, SourceInfo};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU8, Ordering};
use std::sync::{Arc, OnceLock};
use std::time::Duration;

/// How fast to replay.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Pace {
    /// The original timing divided by this factor (1 = as recorded).
    Speed(f64),
    /// As fast as possible.
    Max,
}

/// Replay options.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ReplayOptions {
    /// Pacing.
    pub pace: Pace,
    /// Start again at the end.
    pub looping: bool,
    /// Check each chunk's CRC before its first frame goes out (catches
    /// flipped bytes; costs one more read of the data, from cache).
    pub verify: bool,
}

impl Default for ReplayOptions {
    fn default() -> Self {
        ReplayOptions { pace: Pace::Speed(1.0), looping: false, verify: true }
    }
}

/// The pacing rule; pure. See the module docs.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Pacer {
    /// First capture time of the recording (all cameras).
    pub rec_start: MonoNs,
    /// Length of one pass: last minus first capture time plus one frame period.
    pub loop_period_ns: u64,
    /// Speed.
    pub pace: Pace,
}

impl Pacer {
    /// When frame `t` of pass `pass` is due, on the clock where the replay
    /// started at `start`; `None` for [`Pace::Max`] (due at once).
    pub fn due(&self, start: MonoNs, pass: u64, t: MonoNs) -> Option<MonoNs> {
        let Pace::Speed(speed) = self.pace else {
            return None;
        };
        let offset = pass.saturating_mul(self.loop_period_ns).saturating_add(t.since(self.rec_start));
        let scaled = if speed == 1.0 { offset } else { (offset as f64 / speed).round() as u64 };
        Some(start.add_ns(scaled))
    }

    /// The capture time frame `t` carries in pass `pass`.
    pub fn shift(&self, pass: u64, t: MonoNs) -> MonoNs {
        t.add_ns(pass.saturating_mul(self.loop_period_ns))
    }
}

/// A memory-mapped recording shared by its cameras' sources.
pub struct ReplayFile {
    rec: Recording,
    index: RecordingIndex,
    pacer: Pacer,
    opts: ReplayOptions,
    origin: OnceLock<MonoNs>,
    /// Per chunk: 0 not yet checked, 1 CRC good, 2 CRC bad.
    verified: Vec<AtomicU8>,
    clock: SharedClock,
}

impl std::fmt::Debug for ReplayFile {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ReplayFile").field("file", &self.rec.path()).field("pacer", &self.pacer).finish()
    }
}

fn median_period(track: &CameraTrack) -> u64 {
    let mut d: Vec<u64> = track.frames.windows(2).map(|w| w[1].capture.since(w[0].capture)).collect();
    if d.is_empty() {
        return 0;
    }
    d.sort_unstable();
    d[d.len() / 2]
}

impl ReplayFile {
    /// Maps and indexes a recording. A truncated file replays up to its last
    /// complete chunk (and says so in the log).
    pub fn open(path: &Path, opts: ReplayOptions, clock: SharedClock) -> Result<Arc<ReplayFile>, SourceError> {
        let setup = |e: crate::RecordError| SourceError::Backend {
            camera: "replay".into(),
            what: "the recording",
            source: Box::new(e),
        };
        if let Pace::Speed(s) = opts.pace
            && !(s.is_finite() && s > 0.0)
        {
            return Err(SourceError::Setup {
                camera: "replay".into(),
                message: format!("replay speed {s} must be a positive number: {}", path.display()),
            });
        }
        let rec = Recording::open(path).map_err(setup)?;
        rec.advise_sequential();
        // Chunk CRCs are checked lazily, just before a chunk's first frame goes
        // out, so the file is read once (CRC, then copy from cache), not twice.
        let index = rec.index_with(IndexOptions { verify_crc: false, salvage: false }).map_err(setup)?;
        let verified = index.chunk_table.iter().map(|_| AtomicU8::new(0)).collect();
        if let crate::reader::End::Truncated { good_len, reason } = &index.end {
            tracing::warn!(file = %path.display(), good_len, "replaying a truncated recording: {reason}");
        }
        let first = index.cameras.iter().filter_map(|c| c.frames.first()).map(|f| f.capture).min();
        let last = index.cameras.iter().filter_map(|c| c.frames.last()).map(|f| f.capture).max();
        let period = index.cameras.iter().map(median_period).max().unwrap_or(0);
        let (rec_start, loop_period_ns) = match (first, last) {
            (Some(a), Some(b)) => (a, b.since(a) + period.max(1)),
            _ => (MonoNs(0), 1),
        };
        Ok(Arc::new(ReplayFile {
            rec,
            index,
            pacer: Pacer { rec_start, loop_period_ns, pace: opts.pace },
            opts,
            origin: OnceLock::new(),
            verified,
            clock,
        }))
    }

    /// The file.
    pub fn path(&self) -> &Path {
        self.rec.path()
    }

    /// The index.
    pub fn index(&self) -> &RecordingIndex {
        &self.index
    }

    /// The recording.
    pub fn recording(&self) -> &Recording {
        &self.rec
    }

    /// The pacing rule.
    pub fn pacer(&self) -> &Pacer {
        &self.pacer
    }

    /// Camera ids in the file.
    pub fn camera_ids(&self) -> Vec<String> {
        self.index.cameras.iter().map(|c| c.id.clone()).collect()
    }

    /// The replay's start on the clock (set by the first frame asked for).
    pub fn origin(&self) -> MonoNs {
        *self.origin.get_or_init(|| self.clock.now())
    }

    /// A source for one camera of the file.
    pub fn camera(self: &Arc<Self>, camera_id: &str) -> Result<ReplayCamera, SourceError> {
        let Some(track) = self.index.cameras.iter().position(|c| c.id == camera_id) else {
            return Err(SourceError::Setup {
                camera: camera_id.into(),
                message: format!(
                    "not in the recording (it has {}): {}",
                    self.camera_ids().join(", "),
                    self.path().display()
                ),
            });
        };
        Ok(ReplayCamera {
            file: self.clone(),
            camera_id: camera_id.to_string(),
            track,
            pos: 0,
            pass: 0,
            state: State::Closed,
        })
    }

    /// Sources for every camera in the file.
    pub fn cameras(self: &Arc<Self>) -> Vec<ReplayCamera> {
        (0..self.index.cameras.len())
            .map(|track| ReplayCamera {
                file: self.clone(),
                camera_id: self.index.cameras[track].id.clone(),
                track,
                pos: 0,
                pass: 0,
                state: State::Closed,
            })
            .collect()
    }

    /// All frames of all cameras in capture order, as (camera track, frame) indices.
    pub fn schedule(&self) -> Vec<(usize, usize)> {
        let mut all: Vec<(MonoNs, usize, usize)> = self
            .index
            .cameras
            .iter()
            .enumerate()
            .flat_map(|(c, t)| t.frames.iter().enumerate().map(move |(i, f)| (f.capture, c, i)))
            .collect();
        all.sort_unstable();
        all.into_iter().map(|(_, c, i)| (c, i)).collect()
    }

    /// The metadata a replayed frame carries in pass `pass`.
    pub fn frame_meta(&self, track: usize, frame: usize, pass: u64) -> Option<FrameMeta> {
        let t = self.index.cameras.get(track)?;
        let f = t.frames.get(frame)?;
        let seq_span = match (t.frames.first(), t.frames.last()) {
            (Some(a), Some(b)) => b.sequence - a.sequence + 1,
            _ => 0,
        };
        Some(FrameMeta {
            sequence: f.sequence + pass * seq_span,
            capture: self.pacer.shift(pass, f.capture),
            width: t.width,
            height: t.height,
            fourcc: t.fourcc,
            flags: f.flags | flags::REPLAY,
        })
    }

    /// Whether the replay loops.
    pub fn looping(&self) -> bool {
        self.opts.looping
    }

    /// Checks the CRC of a frame's chunk, once per chunk (shared by all cameras).
    pub fn check(&self, f: &FrameRef) -> Result<(), RecordError> {
        if !self.opts.verify {
            return Ok(());
        }
        let Some((chunk, state)) =
            self.index.chunk_table.get(f.chunk as usize).zip(self.verified.get(f.chunk as usize))
        else {
            return Ok(());
        };
        match state.load(Ordering::Acquire) {
            1 => Ok(()),
            _ => {
                let res = chunk.verify(self.rec.bytes(), self.rec.path());
                state.store(if res.is_ok() { 1 } else { 2 }, Ordering::Release);
                res
            }
        }
    }

    /// The clock.
    pub fn clock(&self) -> &SharedClock {
        &self.clock
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum State {
    Closed,
    Open,
    Streaming,
}

impl State {
    fn name(self) -> &'static str {
        match self {
            State::Closed => "closed",
            State::Open => "open",
            State::Streaming => "streaming",
        }
    }
}

/// One camera of a recording, as a source.
#[derive(Debug)]
pub struct ReplayCamera {
    file: Arc<ReplayFile>,
    camera_id: String,
    track: usize,
    pos: usize,
    pass: u64,
    state: State,
}

impl ReplayCamera {
    /// The recording.
    pub fn file(&self) -> &Arc<ReplayFile> {
        &self.file
    }
}

impl FrameSource for ReplayCamera {
    fn camera_id(&self) -> &str {
        &self.camera_id
    }

    fn open(&mut self) -> Result<SourceInfo, SourceError> {
        let t = &self.file.index.cameras[self.track];
        self.state = State::Open;
        Ok(SourceInfo {
            camera_id: self.camera_id.clone(),
            width: t.width,
            height: t.height,
            fourcc: t.fourcc,
            frame_period_ns: median_period(t),
            description: format!("replay of {} frames from {}", t.frames.len(), self.file.path().display()),
            flags: t.flags | flags::REPLAY,
        })
    }

    fn start(&mut self) -> Result<(), SourceError> {
        if self.state == State::Closed {
            return Err(SourceError::State { camera: self.camera_id.clone(), call: "start", state: self.state.name() });
        }
        self.state = State::Streaming;
        Ok(())
    }

    fn next(&mut self, timeout: Duration) -> Result<Frame<'_>, SourceError> {
        if self.state != State::Streaming {
            return Err(SourceError::State { camera: self.camera_id.clone(), call: "next", state: self.state.name() });
        }
        let file = &*self.file;
        let frames = &file.index.cameras[self.track].frames;
        if self.pos >= frames.len() {
            if !file.opts.looping || frames.is_empty() {
                return Err(SourceError::EndOfStream { camera: self.camera_id.clone() });
            }
            self.pos = 0;
            self.pass += 1;
        }
        let f = frames[self.pos];
        let start = file.origin();
        if let Some(due) = file.pacer.due(start, self.pass, f.capture) {
            let now = file.clock.now();
            let limit = now.add_ns(timeout.as_nanos() as u64);
            if due > limit {
                file.clock.sleep_until(limit);
                return Err(SourceError::Timeout {
                    camera: self.camera_id.clone(),
                    waited_ms: timeout.as_millis() as u64,
                });
            }
            file.clock.sleep_until(due);
        }
        file.check(&f).map_err(|e| SourceError::Backend {
            camera: self.camera_id.clone(),
            what: "the recording",
            source: Box::new(e),
        })?;
        let meta = file
            .frame_meta(self.track, self.pos, self.pass)
            .ok_or_else(|| SourceError::EndOfStream { camera: self.camera_id.clone() })?;
        self.pos += 1;
        Ok(Frame { meta, data: file.rec.frame_bytes(&f) })
    }

    fn stop(&mut self) -> Result<(), SourceError> {
        if self.state == State::Streaming {
            self.state = State::Open;
        }
        Ok(())
    }
}

/// The sources of a configuration with `rig.source = "replay"`: the file of
/// `[replay] file` at `[replay] speed`, one source per configured camera,
/// whose `selector` is the camera id in the recording.
pub fn sources_for_config(
    config: &gaitrig_core::config::RigConfig,
    clock: SharedClock,
) -> Result<Vec<Box<dyn FrameSource>>, SourceError> {
    let Some(path) = config.replay.file.as_deref() else {
        return Err(SourceError::Setup {
            camera: "replay".into(),
            message: "rig.source = \"replay\" needs [replay] file".into(),
        });
    };
    let opts = ReplayOptions { pace: Pace::Speed(config.replay.speed.unwrap_or(1.0)), ..ReplayOptions::default() };
    let file = ReplayFile::open(path, opts, clock)?;
    config
        .cameras
        .iter()
        .map(|c| {
            file.camera(&c.selector).map(|mut cam| {
                cam.camera_id = c.id.clone();
                Box::new(cam) as Box<dyn FrameSource>
            })
        })
        .collect()
}

/// The recording a config's `[replay] file` names, resolved against the config file's directory.
pub fn resolve_file(config_path: &Path, file: &Path) -> PathBuf {
    if file.is_absolute() {
        file.to_path_buf()
    } else {
        config_path.parent().map(|d| d.join(file)).unwrap_or_else(|| file.to_path_buf())
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn pacer(speed: f64) -> Pacer {
        Pacer { rec_start: MonoNs(5_000_000_000), loop_period_ns: 2_000_000_000, pace: Pace::Speed(speed) }
    }

    proptest! {
        #[test]
        fn speed_one_keeps_the_original_intervals_exactly(
            start in 0u64..1 << 50, ts in proptest::collection::vec(0u64..1_000_000_000_000, 2..50)
        ) {
            let p = pacer(1.0);
            let mut ts = ts;
            ts.sort_unstable();
            let dues: Vec<u64> = ts.iter().map(|&t| p.due(MonoNs(start), 0, MonoNs(5_000_000_000 + t)).unwrap().0).collect();
            for (d, t) in dues.iter().zip(&ts) {
                prop_assert_eq!(d - start, *t);
            }
        }

        #[test]
        fn speed_scales_intervals_and_stays_monotonic(
            speed in 0.05f64..50.0, ts in proptest::collection::vec(0u64..100_000_000_000, 2..50)
        ) {
            let p = pacer(speed);
            let mut ts = ts;
            ts.sort_unstable();
            let dues: Vec<u64> = ts.iter().map(|&t| p.due(MonoNs(0), 0, MonoNs(5_000_000_000 + t)).unwrap().0).collect();
            for w in dues.windows(2) {
                prop_assert!(w[1] >= w[0]);
            }
            for (d, t) in dues.iter().zip(&ts) {
                let expected = *t as f64 / speed;
                prop_assert!((*d as f64 - expected).abs() <= 1.0 + expected * 1e-12);
            }
        }

        #[test]
        fn later_passes_come_after_earlier_ones(t1 in 0u64..2_000_000_000, t2 in 0u64..2_000_000_000, pass in 0u64..1000) {
            let p = pacer(1.0);
            let a = p.due(MonoNs(0), pass, MonoNs(5_000_000_000 + t1)).unwrap();
            let b = p.due(MonoNs(0), pass + 1, MonoNs(5_000_000_000 + t2)).unwrap();
            prop_assert!(b > a);
            prop_assert!(p.shift(pass + 1, MonoNs(t2 + 5_000_000_000)) > p.shift(pass, MonoNs(t1 + 5_000_000_000)));
        }
    }

    #[test]
    fn max_speed_is_never_due_later() {
        let p = Pacer { pace: Pace::Max, ..pacer(1.0) };
        assert_eq!(p.due(MonoNs(0), 3, MonoNs(9_000_000_000)), None);
    }

    #[test]
    fn relative_replay_files_resolve_next_to_the_config() {
        assert_eq!(
            resolve_file(Path::new("/etc/gaitrig/rig.toml"), Path::new("t.mcap")),
            PathBuf::from("/etc/gaitrig/t.mcap")
        );
        assert_eq!(resolve_file(Path::new("rig.toml"), Path::new("/d/t.mcap")), PathBuf::from("/d/t.mcap"));
    }
}
