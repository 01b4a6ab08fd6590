//! Frameset assembly on the rig tick: the pure state machine.
//!
//! Feed it each camera's frames ([`Assembler::push`]: camera index, sequence,
//! raw capture time, offset-corrected exposure time, and "now") and poll it
//! with the current time ([`Assembler::poll`]); it emits one [`Frameset`] per
//! tick, in tick order.
//!
//! # The tick
//! Ticks are `period` apart. The first tick's phase is the circular median of
//! the cameras' first exposure times; after each tick the next tick moves by
//! `phase_gain` times the median skew of the cameras present, clamped to
//! `max_step` (so the tick follows the cameras slowly, through their common
//! drift, without jumping with one camera's jitter or restart).
//!
//! # Invariants (checked by the property tests below)
//! With `tolerance < 0.45 period` and `max_step <= period / 100`, the
//! tolerance windows `[tick - tolerance, tick + tolerance]` of successive
//! ticks never overlap, so a frame is a candidate of at most one tick:
//! - **At most once**: a frame lands in at most one frameset (frames are
//!   consumed when a tick is assembled).
//! - **Never missing when there**: if a camera has a frame within tolerance
//!   of a tick that was pushed before the tick's frameset was emitted, the
//!   camera is present in it, with the frame nearest the tick among those
//!   (ties: the earlier frame).
//! - **Bounded skew**: every present camera has `|exposure - tick| <= tolerance`.
//! - **Bounded delay**: a tick is emitted by the first poll at or after
//!   `tick + tolerance + max_delay`, earlier as soon as every camera has
//!   delivered a frame beyond its window (per camera, frames arrive in
//!   exposure order, so nothing can still come).
//!
//! Frames that arrive after their tick was emitted are counted as late,
//! frames outside every window (a camera off the rig phase) as unmatched.
//!
//! ```
//! use gaitrig_core::clock::MonoNs;
//! use gaitrig_capture::sync::assemble::{Assembler, AssemblerConfig};
//! let cfg = AssemblerConfig::for_period(2, 10_000_000);
//! let mut asm = Assembler::new(cfg).unwrap();
//! let mut out = Vec::new();
//! for k in 0..5u64 {
//!     let t = 1_000_000_000 + k * 10_000_000;
//!     asm.push(0, k, MonoNs(t + 500_000), MonoNs(t), MonoNs(t + 600_000));
//!     asm.push(1, k, MonoNs(t + 3_000_000), MonoNs(t + 200_000), MonoNs(t + 3_100_000));
//!     asm.poll(MonoNs(t + 3_100_000), &mut |f| out.push(*f));
//! }
//! assert_eq!(out.len(), 4); // the fifth tick waits for later frames or its deadline
//! assert!(out.iter().all(|f| f.is_complete()));
//! assert!(out.iter().all(|f| f.spread_ns == 200_000));
//! ```

use super::SyncError;
use super::stats::{CameraSyncStats, SkewHistogram, SyncStatus};
use gaitrig_core::clock::{MonoNs, RealtimeMapping, wrap_phase};
use gaitrig_core::frameset::{Frameset, MAX_CAMERAS, camera_flags};
use std::collections::VecDeque;

/// Settings of an [`Assembler`].
#[derive(Debug, Clone, PartialEq)]
pub struct AssemblerConfig {
    /// Number of cameras (1..=[`MAX_CAMERAS`]).
    pub cameras: usize,
    /// Rig tick period, ns (default: the camera period).
    pub period_ns: u64,
    /// Largest |exposure - tick| a frame may have, ns (default period / 3; must be < 0.45 period).
    pub tolerance_ns: u64,
    /// How long after `tick + tolerance` a tick waits for stragglers, ns.
    pub max_delay_ns: u64,
    /// Fraction of the median skew the tick moves by per tick (0..=1).
    pub phase_gain: f64,
    /// Largest tick phase step per tick, ns (at most period / 100).
    pub max_step_ns: u64,
    /// Frames buffered per camera before the oldest is dropped.
    pub buffer_per_camera: usize,
    /// With no frame from any camera for this long, the assembler stops
    /// ticking and re-acquires the phase on the next frames, ns.
    pub idle_ns: u64,
    /// Status warns when a camera's mean skew exceeds this, ns.
    pub phase_warn_ns: u64,
}

impl AssemblerConfig {
    /// Defaults for a rig of `cameras` cameras ticking every `period_ns`.
    pub fn for_period(cameras: usize, period_ns: u64) -> AssemblerConfig {
        AssemblerConfig {
            cameras,
            period_ns,
            tolerance_ns: period_ns / 3,
            max_delay_ns: period_ns * 3,
            phase_gain: 0.05,
            max_step_ns: period_ns / 200,
            buffer_per_camera: 16,
            idle_ns: 500_000_000.max(period_ns * 10),
            phase_warn_ns: 1_000_000,
        }
    }

    /// Checks the settings keep the invariants in the module docs.
    pub fn validate(&self) -> Result<(), SyncError> {
        let bad = |field: &'static str, message: String| Err(SyncError::Config { field, message });
        if self.cameras == 0 || self.cameras > MAX_CAMERAS {
            return bad("cameras", format!("must be 1..={MAX_CAMERAS}, got {}", self.cameras));
        }
        if !(1_000_000..=1_000_000_000).contains(&self.period_ns) {
            return bad("period_ns", format!("must be 1 ms..1 s, got {} ns", self.period_ns));
        }
        if self.tolerance_ns == 0 || self.tolerance_ns as f64 >= 0.45 * self.period_ns as f64 {
            return bad(
                "tolerance_ns",
                format!("must be > 0 and < 0.45 x period ({} ns), got {}", self.period_ns, self.tolerance_ns),
            );
        }
        if self.max_step_ns > self.period_ns / 100 {
            return bad("max_step_ns", format!("must be at most period / 100, got {}", self.max_step_ns));
        }
        if !(0.0..=1.0).contains(&self.phase_gain) {
            return bad("phase_gain", format!("must be 0..=1, got {}", self.phase_gain));
        }
        if self.buffer_per_camera == 0 || self.buffer_per_camera > 4096 {
            return bad("buffer_per_camera", format!("must be 1..=4096, got {}", self.buffer_per_camera));
        }
        if self.max_delay_ns > 10_000_000_000 {
            return bad("max_delay_ns", format!("must be at most 10 s, got {} ns", self.max_delay_ns));
        }
        Ok(())
    }
}

/// What happened to a pushed frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PushOutcome {
    /// Buffered for assembly.
    Buffered,
    /// Buffered, but the camera's buffer was full and its oldest frame was dropped.
    BufferedDroppedOldest,
    /// Its tick was already emitted: dropped, counted late.
    Late,
    /// Outside the tolerance of every tick still to come: dropped, counted unmatched.
    Unmatched,
    /// Its exposure time did not increase: dropped.
    OutOfOrder,
    /// No such camera index.
    UnknownCamera,
}

#[derive(Debug, Clone, Copy)]
struct Pending {
    sequence: u64,
    capture: MonoNs,
    exposure: MonoNs,
    gap: bool,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct Tick {
    id: u64,
    time: MonoNs,
}

/// The frameset assembler; see the module docs.
#[derive(Debug)]
pub struct Assembler {
    cfg: AssemblerConfig,
    buffers: Vec<VecDeque<Pending>>,
    newest: Vec<Option<MonoNs>>,
    last_seq: Vec<Option<u64>>,
    tick: Option<Tick>,
    last_emitted: Option<Tick>,
    acquiring_since: Option<MonoNs>,
    last_arrival: Option<MonoNs>,
    realtime: RealtimeMapping,
    cams: Vec<CameraSyncStats>,
    mean_init: Vec<bool>,
    skew: SkewHistogram,
    spread: SkewHistogram,
    framesets: u64,
    complete: u64,
    reacquired: u64,
    scratch: Vec<i64>,
    phase_ring: Vec<[i64; PHASE_FRAMES]>,
    phase_n: Vec<usize>,
    /// Set by [`Assembler::retime`]: the next acquisition may jump to the new phase.
    retimed: bool,
}

/// Frames per camera behind its phase measurement.
pub const PHASE_FRAMES: usize = 16;

impl Assembler {
    /// A new assembler (validates the settings; allocates all its storage).
    pub fn new(cfg: AssemblerConfig) -> Result<Assembler, SyncError> {
        cfg.validate()?;
        let n = cfg.cameras;
        Ok(Assembler {
            buffers: (0..n).map(|_| VecDeque::with_capacity(cfg.buffer_per_camera)).collect(),
            newest: vec![None; n],
            last_seq: vec![None; n],
            tick: None,
            last_emitted: None,
            acquiring_since: None,
            last_arrival: None,
            realtime: RealtimeMapping { offset_ns: 0 },
            cams: vec![CameraSyncStats::default(); n],
            mean_init: vec![false; n],
            skew: SkewHistogram::new(),
            spread: SkewHistogram::new(),
            framesets: 0,
            complete: 0,
            reacquired: 0,
            scratch: Vec::with_capacity(n),
            phase_ring: vec![[0; PHASE_FRAMES]; n],
            phase_n: vec![0; n],
            retimed: false,
            cfg,
        })
    }

    /// The settings.
    pub fn config(&self) -> &AssemblerConfig {
        &self.cfg
    }

    /// Sets the realtime mapping used for `tick_realtime_ns`.
    pub fn set_realtime_mapping(&mut self, m: RealtimeMapping) {
        self.realtime = m;
    }

    /// The next tick's time, once the phase is acquired.
    pub fn next_tick(&self) -> Option<MonoNs> {
        self.tick.map(|t| t.time)
    }

    /// When [`poll`](Self::poll) will next have something to do at the latest.
    pub fn next_deadline(&self) -> Option<MonoNs> {
        match (self.tick, self.acquiring_since) {
            (Some(t), _) => Some(t.time.add_ns(self.cfg.tolerance_ns + self.cfg.max_delay_ns)),
            (None, Some(since)) => Some(since.add_ns(self.startup_wait())),
            (None, None) => None,
        }
    }

    fn startup_wait(&self) -> u64 {
        2 * self.cfg.period_ns + self.cfg.max_delay_ns
    }

    /// Hands the assembler one frame of camera `camera` (rig index).
    /// `exposure` is the offset-corrected exposure time, `now` its arrival.
    pub fn push(
        &mut self,
        camera: usize,
        sequence: u64,
        capture: MonoNs,
        exposure: MonoNs,
        now: MonoNs,
    ) -> PushOutcome {
        if camera >= self.cfg.cameras {
            return PushOutcome::UnknownCamera;
        }
        if self.newest[camera].is_some_and(|n| exposure <= n) {
            self.cams[camera].out_of_order += 1;
            return PushOutcome::OutOfOrder;
        }
        self.newest[camera] = Some(exposure);
        if self.last_seq[camera].is_some_and(|s| sequence <= s) {
            // The stream restarted: its phase is new.
            self.cams[camera].restarts += 1;
            self.phase_n[camera] = 0;
        }
        if let Some(t) = self.tick.or(self.last_emitted) {
            let n = self.phase_n[camera];
            self.phase_ring[camera][n % PHASE_FRAMES] = wrap_phase(exposure.diff(t.time), self.cfg.period_ns);
            self.phase_n[camera] = n + 1;
        }
        let gap = self.last_seq[camera].is_some_and(|s| sequence != s.wrapping_add(1));
        self.last_seq[camera] = Some(sequence);
        self.last_arrival = Some(now);
        if let Some(t) = self.tick {
            if exposure.0.saturating_add(self.cfg.tolerance_ns) < t.time.0 {
                let late = self.last_emitted.is_some_and(|prev| {
                    wrap_phase(exposure.diff(prev.time), self.cfg.period_ns).unsigned_abs() <= self.cfg.tolerance_ns
                });
                return if late {
                    self.cams[camera].late += 1;
                    PushOutcome::Late
                } else {
                    self.cams[camera].unmatched += 1;
                    PushOutcome::Unmatched
                };
            }
        } else if self.acquiring_since.is_none() {
            self.acquiring_since = Some(now);
        }
        let buf = &mut self.buffers[camera];
        let mut outcome = PushOutcome::Buffered;
        if buf.len() >= self.cfg.buffer_per_camera {
            buf.pop_front();
            self.cams[camera].overflow += 1;
            outcome = PushOutcome::BufferedDroppedOldest;
        }
        buf.push_back(Pending { sequence, capture, exposure, gap });
        outcome
    }

    /// Emits every tick that is due at `now`, in order; returns how many.
    pub fn poll(&mut self, now: MonoNs, emit: &mut dyn FnMut(&Frameset)) -> usize {
        let mut emitted = 0;
        loop {
            if self.tick.is_none() && !self.try_acquire(now) {
                return emitted;
            }
            let Some(t) = self.tick else { return emitted };
            let window_end = t.time.add_ns(self.cfg.tolerance_ns);
            let deadline = window_end.add_ns(self.cfg.max_delay_ns);
            let all_past = self.newest.iter().all(|n| n.is_some_and(|e| e > window_end));
            if !all_past && now < deadline {
                return emitted;
            }
            let nothing_buffered = self.buffers.iter().all(|b| b.is_empty());
            let silent = self.last_arrival.is_none_or(|a| now.since(a) >= self.cfg.idle_ns);
            if nothing_buffered && silent {
                // All cameras stopped: stop ticking; the next frames re-acquire the phase.
                self.tick = None;
                self.acquiring_since = None;
                return emitted;
            }
            self.assemble(t, now, emit);
            emitted += 1;
        }
    }

    /// Capture stopped: emits every tick that still has buffered frames, then
    /// goes idle (the next frames re-acquire the phase).
    pub fn flush(&mut self, emit: &mut dyn FnMut(&Frameset)) -> usize {
        let mut emitted = 0;
        while self.buffers.iter().any(|b| !b.is_empty()) {
            if self.tick.is_none() && !self.try_acquire(MonoNs(u64::MAX)) {
                break;
            }
            let Some(t) = self.tick else { break };
            let deadline = t.time.add_ns(self.cfg.tolerance_ns + self.cfg.max_delay_ns);
            self.assemble(t, deadline, emit);
            emitted += 1;
        }
        self.tick = None;
        self.acquiring_since = None;
        emitted
    }

    /// The cameras' offsets changed (`gaitctl sync`): emits the buffered
    /// frames as [`flush`](Self::flush) does, then forgets the newest
    /// exposure per camera (corrected exposures may step back by the
    /// offset change) and the phases, so the next frames re-acquire the
    /// tick. Tick ids keep increasing and the new tick never falls into the
    /// last emitted tick's window.
    pub fn retime(&mut self, emit: &mut dyn FnMut(&Frameset)) -> usize {
        let n = self.flush(emit);
        self.newest.iter_mut().for_each(|e| *e = None);
        self.phase_n.iter_mut().for_each(|p| *p = 0);
        self.retimed = true;
        n
    }

    /// Acquires the tick phase from the buffered frames once every camera
    /// has one, or the startup wait has passed.
    fn try_acquire(&mut self, now: MonoNs) -> bool {
        let Some(since) = self.acquiring_since else {
            return false;
        };
        let firsts = self.buffers.iter().filter_map(|b| b.front().map(|p| p.exposure));
        let have = firsts.clone().count();
        if have == 0 || (have < self.cfg.cameras && now.since(since) < self.startup_wait()) {
            return false;
        }
        let p = self.cfg.period_ns;
        self.scratch.clear();
        self.scratch.extend(firsts.map(|e| e.0 as i64));
        let Some(anchor) = circular_median(&mut self.scratch, p) else {
            return false;
        };
        let Some(e_min) = self.buffers.iter().filter_map(|b| b.front().map(|f| f.exposure)).min() else {
            return false;
        };
        let d = wrap_phase(anchor - e_min.0 as i64, p);
        let mut t0 = e_min.offset(d);
        if t0.add_ns(self.cfg.tolerance_ns) < e_min {
            t0 = t0.add_ns(p);
        }
        let mut id = match self.last_emitted {
            Some(prev) if t0 > prev.time => {
                self.reacquired += 1;
                prev.id + ((t0.since(prev.time) as f64 / p as f64).round() as u64).max(1)
            }
            Some(prev) => prev.id + 1,
            None => 0,
        };
        if let Some(prev) = self.last_emitted {
            if std::mem::take(&mut self.retimed) {
                // New offsets: jump to the new phase at the first tick whose
                // window does not overlap the previous tick's.
                let min_t = prev.time.add_ns(2 * self.cfg.tolerance_ns + 1);
                while t0 < min_t {
                    t0 = t0.add_ns(p);
                }
                id = prev.id + ((t0.since(prev.time) as f64 / p as f64).round() as u64).max(1);
            } else {
                // Never tick into the previous tick's window.
                let min_t = prev.time.add_ns(p - self.cfg.max_step_ns);
                if t0 < min_t {
                    t0 = min_t;
                }
            }
        }
        self.tick = Some(Tick { id, time: t0 });
        true
    }

    fn assemble(&mut self, t: Tick, now: MonoNs, emit: &mut dyn FnMut(&Frameset)) {
        let tol = self.cfg.tolerance_ns;
        let mut fs = Frameset::empty(self.cfg.cameras, self.cfg.period_ns, tol);
        fs.tick_id = t.id;
        fs.tick_mono_ns = t.time.0;
        fs.tick_realtime_ns = self.realtime.to_realtime(t.time);
        fs.emitted_mono_ns = now.0;
        let lo = t.time.0.saturating_sub(tol);
        let hi = t.time.0.saturating_add(tol);
        self.scratch.clear();
        let (mut min_e, mut max_e) = (u64::MAX, 0u64);
        for c in 0..self.cfg.cameras {
            let buf = &mut self.buffers[c];
            while buf.front().is_some_and(|f| f.exposure.0 < lo) {
                buf.pop_front();
                self.cams[c].unmatched += 1;
            }
            let mut best: Option<Pending> = None;
            let mut extra = 0u64;
            while let Some(f) = buf.front().copied().filter(|f| f.exposure.0 <= hi) {
                buf.pop_front();
                match best {
                    Some(b) if f.exposure.diff(t.time).abs() >= b.exposure.diff(t.time).abs() => extra += 1,
                    Some(_) => {
                        extra += 1;
                        best = Some(f);
                    }
                    None => best = Some(f),
                }
            }
            let entry = &mut fs.cameras[c];
            let st = &mut self.cams[c];
            st.unmatched += extra;
            match best {
                Some(b) => {
                    let skew = b.exposure.diff(t.time);
                    entry.sequence = b.sequence;
                    entry.exposure_mono_ns = b.exposure.0;
                    entry.capture_mono_ns = b.capture.0;
                    entry.skew_ns = skew as i32;
                    entry.flags = camera_flags::PRESENT
                        | if extra > 0 { camera_flags::EXTRA_DROPPED } else { 0 }
                        | if b.gap { camera_flags::SEQUENCE_GAP } else { 0 };
                    fs.present += 1;
                    st.present += 1;
                    let skew_us = skew as f64 / 1e3;
                    if self.mean_init[c] {
                        st.mean_skew_us += 0.02 * (skew_us - st.mean_skew_us);
                    } else {
                        st.mean_skew_us = skew_us;
                        self.mean_init[c] = true;
                    }
                    self.skew.record(skew.unsigned_abs());
                    self.scratch.push(skew);
                    min_e = min_e.min(b.exposure.0);
                    max_e = max_e.max(b.exposure.0);
                }
                None => st.missing += 1,
            }
        }
        if fs.present >= 2 {
            fs.spread_ns = (max_e - min_e).min(u32::MAX as u64) as u32;
            self.spread.record(max_e - min_e);
        }
        let step = match median_i64(&mut self.scratch) {
            Some(m) => {
                let s = (m as f64 * self.cfg.phase_gain).round() as i64;
                s.clamp(-(self.cfg.max_step_ns as i64), self.cfg.max_step_ns as i64)
            }
            None => 0,
        };
        self.framesets += 1;
        if fs.is_complete() {
            self.complete += 1;
        }
        self.last_emitted = Some(t);
        self.tick = Some(Tick { id: t.id + 1, time: t.time.add_ns(self.cfg.period_ns).offset(step) });
        emit(&fs);
    }

    /// A snapshot of the statistics.
    pub fn status(&self) -> SyncStatus {
        let slots = self.framesets * self.cfg.cameras as u64;
        let present: u64 = self.cams.iter().map(|c| c.present).sum();
        let mut warnings = Vec::new();
        for (i, c) in self.cams.iter().enumerate() {
            if c.present >= 10 && c.mean_skew_us.abs() * 1e3 > self.cfg.phase_warn_ns as f64 {
                warnings.push(format!(
                    "camera {i}: exposure phase is {:.2} ms off the rig tick (limit {:.2} ms); run `gaitctl sync --align-phase`",
                    c.mean_skew_us / 1e3,
                    self.cfg.phase_warn_ns as f64 / 1e6
                ));
            }
            let n = c.present + c.missing;
            if n >= 10 && c.missing * 2 > n {
                warnings.push(format!(
                    "camera {i}: missing from {} of {} framesets (stalled, or its phase is off the tick)",
                    c.missing, n
                ));
            }
        }
        let mut cameras = self.cams.clone();
        for (c, st) in cameras.iter_mut().enumerate() {
            let n = self.phase_n[c].min(PHASE_FRAMES);
            st.phase_samples = n as u32;
            let mut v = self.phase_ring[c];
            st.phase_us = circular_median(&mut v[..n], self.cfg.period_ns)
                .map(|m| wrap_phase(m, self.cfg.period_ns) as f64 / 1e3);
        }
        SyncStatus {
            framesets: self.framesets,
            complete: self.complete,
            completeness: if slots == 0 { 0.0 } else { present as f64 / slots as f64 },
            skew: self.skew.summary(),
            spread: self.spread.summary(),
            cameras,
            reacquired: self.reacquired,
            tap_dropped: 0,
            warnings,
        }
    }

    /// Forgets the statistics (not the state).
    pub fn reset_stats(&mut self) {
        self.cams.iter_mut().for_each(|c| *c = CameraSyncStats { restarts: c.restarts, ..CameraSyncStats::default() });
        self.mean_init.iter_mut().for_each(|m| *m = false);
        self.skew.clear();
        self.spread.clear();
        self.framesets = 0;
        self.complete = 0;
    }
}

fn median_i64(v: &mut [i64]) -> Option<i64> {
    if v.is_empty() {
        return None;
    }
    v.sort_unstable();
    let n = v.len();
    Some(if n % 2 == 1 { v[n / 2] } else { (v[n / 2 - 1] + v[n / 2]) / 2 })
}

/// The circular median of times modulo `period`: the time (one of the
/// inputs shifted by the median of the wrapped differences to it) that
/// minimises the sum of absolute wrapped deviations. O(n^2), n <= 16.
pub fn circular_median(times: &mut [i64], period: u64) -> Option<i64> {
    let mut best: Option<(u64, i64)> = None;
    let mut devs = [0i64; MAX_CAMERAS];
    let n = times.len().min(MAX_CAMERAS);
    for r in 0..n {
        let base = times[r];
        for (i, d) in devs.iter_mut().take(n).enumerate() {
            *d = wrap_phase(times[i] - base, period);
        }
        let m = median_i64(&mut devs[..n])?;
        let cand = base + m;
        let cost: u64 = times[..n].iter().map(|&t| wrap_phase(t - cand, period).unsigned_abs()).sum();
        if best.is_none_or(|(c, _)| cost < c) {
            best = Some((cost, cand));
        }
    }
    best.map(|(_, t)| t)
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;
    use rand::{Rng, SeedableRng};
    use std::collections::{BTreeMap, HashSet};

    #[derive(Debug, Clone, Copy)]
    struct Frame {
        cam: usize,
        seq: u64,
        exposure: u64,
        arrival: u64,
    }

    #[derive(Debug, Clone)]
    struct Scenario {
        cams: usize,
        period: u64,
        phases: Vec<u64>,
        drift_ppm: Vec<f64>,
        jitter: u64,
        drop_per_mille: u32,
        late_per_mille: u32,
        frames: usize,
        seed: u64,
        /// Rig period = camera period x this (a slower rig sees several frames per window).
        rig_factor: u64,
    }

    fn scenario(max_phase_frac: f64) -> impl Strategy<Value = Scenario> {
        (1usize..=8, prop::sample::select(vec![16_666_667u64, 33_333_333, 10_000_000]), any::<u64>()).prop_flat_map(
            move |(cams, period, seed)| {
                let max_phase = ((period as f64 * max_phase_frac) as u64).max(1);
                (
                    Just(cams),
                    Just(period),
                    prop::collection::vec(0..max_phase, cams),
                    prop::collection::vec(-300.0f64..300.0, cams),
                    0..period / 10,
                    0u32..100,
                    0u32..50,
                    50usize..250,
                    Just(seed),
                )
                    .prop_map(
                        |(cams, period, phases, drift_ppm, jitter, drop_per_mille, late_per_mille, frames, seed)| {
                            Scenario {
                                cams,
                                period,
                                phases,
                                drift_ppm,
                                jitter,
                                drop_per_mille,
                                late_per_mille,
                                frames,
                                seed,
                                rig_factor: 1,
                            }
                        },
                    )
            },
        )
    }

    /// Frames of every camera, with per-camera in-order arrival.
    fn generate(s: &Scenario) -> Vec<Frame> {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(s.seed);
        let start = 5_000_000_000u64;
        let mut all = Vec::new();
        for c in 0..s.cams {
            let period = s.period as f64 * (1.0 + s.drift_ppm[c] * 1e-6);
            let mut last_arrival = 0u64;
            for k in 0..s.frames as u64 {
                if rng.random_range(0..1000) < s.drop_per_mille {
                    continue;
                }
                let j = if s.jitter > 0 { rng.random_range(0..=2 * s.jitter) as i64 - s.jitter as i64 } else { 0 };
                let exposure = (start as f64 + s.phases[c] as f64 + k as f64 * period) as i64 + j;
                let mut latency = rng.random_range(1_000_000..4_000_000u64);
                if rng.random_range(0..1000) < s.late_per_mille {
                    latency += rng.random_range(2..8) * s.period;
                }
                let arrival = (exposure.max(0) as u64 + latency).max(last_arrival + 1);
                last_arrival = arrival;
                all.push(Frame { cam: c, seq: k, exposure: exposure as u64, arrival });
            }
        }
        all.sort_by_key(|f| (f.arrival, f.cam));
        all
    }

    /// Runs the assembler over the frames (in push order), polling every
    /// `grid` ns and at every arrival (poll first, then push). Returns each
    /// frameset with the number of frames pushed before it was emitted.
    fn run(s: &Scenario, frames: &[Frame], grid: u64) -> (Vec<(Frameset, usize)>, AssemblerConfig) {
        let cfg = AssemblerConfig::for_period(s.cams, s.period * s.rig_factor);
        let mut asm = Assembler::new(cfg.clone()).expect("valid config");
        let mut out = Vec::new();
        let mut next_poll = frames.first().map_or(0, |f| f.arrival);
        for (pushed, f) in frames.iter().enumerate() {
            while next_poll < f.arrival {
                asm.poll(MonoNs(next_poll), &mut |fs| out.push((*fs, pushed)));
                next_poll += grid;
            }
            asm.poll(MonoNs(f.arrival), &mut |fs| out.push((*fs, pushed)));
            asm.push(f.cam, f.seq, MonoNs(f.exposure + 1_000), MonoNs(f.exposure), MonoNs(f.arrival));
        }
        let end = frames.last().map_or(0, |f| f.arrival) + 20 * s.period * s.rig_factor;
        while next_poll < end {
            asm.poll(MonoNs(next_poll), &mut |fs| out.push((*fs, frames.len())));
            next_poll += grid;
        }
        (out, cfg)
    }

    fn check_invariants(
        s: &Scenario,
        frames: &[Frame],
        out: &[(Frameset, usize)],
        cfg: &AssemblerConfig,
        grid: u64,
    ) -> Result<(), TestCaseError> {
        let tol = cfg.tolerance_ns;
        let by_key: BTreeMap<(usize, u64), Frame> = frames.iter().map(|f| ((f.cam, f.seq), *f)).collect();
        let mut used = HashSet::new();
        for w in out.windows(2) {
            let (a, b) = (&w[0].0, &w[1].0);
            prop_assert!(b.tick_id > a.tick_id, "tick ids must increase");
            let dt = b.tick_mono_ns - a.tick_mono_ns;
            prop_assert!(dt >= cfg.period_ns - cfg.max_step_ns, "ticks {dt} ns apart, period {}", cfg.period_ns);
        }
        // Ticks before the phase was acquired may come out together with the first.
        let first_emission = out.first().map_or(0, |f| f.0.emitted_mono_ns);
        for (fs, pushed) in out {
            prop_assert!(fs.validate().is_ok());
            // Bounded delay.
            prop_assert!(
                fs.emitted_mono_ns == first_emission
                    || fs.emitted_mono_ns <= fs.tick_mono_ns + tol + cfg.max_delay_ns + grid,
                "tick {} emitted {} ns after",
                fs.tick_id,
                fs.emitted_mono_ns - fs.tick_mono_ns
            );
            let mut present = 0;
            for c in 0..s.cams {
                let e = fs.cameras[c];
                // Candidates: frames of c within tolerance that arrived before emission.
                let cands: Vec<&Frame> = frames[..*pushed]
                    .iter()
                    .filter(|f| f.cam == c && f.exposure.abs_diff(fs.tick_mono_ns) <= tol)
                    .collect();
                if fs.is_present(c) {
                    present += 1;
                    prop_assert!(used.insert((c, e.sequence)), "camera {c} frame {} used twice", e.sequence);
                    let f = by_key.get(&(c, e.sequence)).ok_or_else(|| TestCaseError::fail("unknown frame"))?;
                    prop_assert_eq!(f.exposure, e.exposure_mono_ns);
                    let skew = e.exposure_mono_ns as i64 - fs.tick_mono_ns as i64;
                    prop_assert_eq!(skew, e.skew_ns as i64);
                    prop_assert!(skew.unsigned_abs() <= tol, "skew {skew} beyond tolerance {tol}");
                    // Nearest among the candidates.
                    let best = cands.iter().map(|f| f.exposure.abs_diff(fs.tick_mono_ns)).min();
                    prop_assert_eq!(best, Some(skew.unsigned_abs()), "camera {} not the nearest frame", c);
                } else {
                    prop_assert!(
                        cands.is_empty(),
                        "camera {c} reported missing at tick {} but frame {} (skew {} ns) arrived in time",
                        fs.tick_id,
                        cands[0].seq,
                        cands[0].exposure as i64 - fs.tick_mono_ns as i64
                    );
                }
            }
            prop_assert_eq!(present, fs.present as usize);
        }
        Ok(())
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(96))]

        /// Random phases over the whole period (free-running cameras),
        /// drift, jitter, drops and late frames: every invariant holds.
        #[test]
        fn assembly_invariants_hold_for_free_running_cameras(mut s in scenario(1.0), rig_factor in 1u64..=2) {
            s.rig_factor = rig_factor;
            let frames = generate(&s);
            let grid = 1_000_000;
            let (out, cfg) = run(&s, &frames, grid);
            prop_assert!(!out.is_empty());
            check_invariants(&s, &frames, &out, &cfg, grid)?;
        }

        /// Cameras within a sixth of a period of each other and nothing lost
        /// or late: after the first tick every frameset is complete.
        #[test]
        fn phased_rig_without_losses_gives_complete_framesets(mut s in scenario(1.0 / 6.0)) {
            s.drop_per_mille = 0;
            s.late_per_mille = 0;
            let frames = generate(&s);
            let grid = 1_000_000;
            let (out, cfg) = run(&s, &frames, grid);
            check_invariants(&s, &frames, &out, &cfg, grid)?;
            // Ticks up to the last frames (after them come the all-missing
            // ticks of the stalled rig until it goes idle).
            let last = frames.iter().map(|f| f.exposure).max().unwrap_or(0);
            let live: Vec<&Frameset> = out.iter().map(|f| &f.0).filter(|f| f.tick_mono_ns + s.period < last).collect();
            let incomplete = live.iter().skip(1).filter(|f| !f.is_complete()).count();
            prop_assert_eq!(incomplete, 0, "incomplete framesets among {}", live.len());
            prop_assert!(live.len() + 3 >= s.frames, "{} framesets for {} frames per camera", live.len(), s.frames);
        }
    }

    #[test]
    fn late_frames_are_counted_not_used() {
        let p = 10_000_000;
        let mut asm = Assembler::new(AssemblerConfig::for_period(2, p)).expect("config");
        let mut out = Vec::new();
        let t0 = 1_000_000_000;
        asm.push(0, 0, MonoNs(t0), MonoNs(t0), MonoNs(t0 + 1));
        asm.push(1, 0, MonoNs(t0), MonoNs(t0), MonoNs(t0 + 1));
        asm.poll(MonoNs(t0 + 1), &mut |f| out.push(*f));
        asm.push(0, 1, MonoNs(t0 + p), MonoNs(t0 + p), MonoNs(t0 + p));
        // Camera 1's frame 1 is delayed past the deadline of tick 1.
        asm.poll(MonoNs(t0 + p + p / 3 + 3 * p), &mut |f| out.push(*f));
        assert_eq!(out.len(), 2);
        assert!(out[0].is_complete());
        assert!(out[1].is_present(0) && !out[1].is_present(1));
        assert_eq!(asm.push(1, 1, MonoNs(t0 + p), MonoNs(t0 + p), MonoNs(t0 + 5 * p)), PushOutcome::Late);
        let st = asm.status();
        assert_eq!(st.cameras[1].late, 1);
        assert_eq!(st.cameras[1].missing, 1);
        assert_eq!(st.framesets, 2);
        assert!((st.completeness - 0.75).abs() < 1e-9);
    }

    #[test]
    fn stall_goes_idle_and_reacquires_with_continuing_tick_ids() {
        let p = 10_000_000;
        let cfg = AssemblerConfig::for_period(1, p);
        let idle = cfg.idle_ns;
        let mut asm = Assembler::new(cfg).expect("config");
        let mut out = Vec::new();
        let t0 = 1_000_000_000u64;
        for k in 0..5 {
            let t = t0 + k * p;
            asm.push(0, k, MonoNs(t), MonoNs(t), MonoNs(t + 1));
            asm.poll(MonoNs(t + 1), &mut |f| out.push(*f));
        }
        // A long silence: a bounded number of all-missing framesets, then idle.
        let mut now = t0 + 5 * p;
        while now < t0 + 5 * p + 2 * idle {
            asm.poll(MonoNs(now), &mut |f| out.push(*f));
            now += 1_000_000;
        }
        let before = out.len();
        assert!(before < 5 + (idle / p) as usize + 5, "{before} framesets during a stall");
        assert!(asm.next_deadline().is_none());
        let t1 = t0 + 5 * p + 2 * idle + 3_000_000;
        for k in 0..3 {
            let t = t1 + k * p;
            asm.push(0, 100 + k, MonoNs(t), MonoNs(t), MonoNs(t + 1));
            asm.poll(MonoNs(t + 1), &mut |f| out.push(*f));
        }
        asm.flush(&mut |f| out.push(*f));
        let resumed = &out[before];
        assert!(resumed.is_present(0));
        let expect_id = out[before - 1].tick_id + (resumed.tick_mono_ns - out[before - 1].tick_mono_ns + p / 2) / p;
        assert_eq!(resumed.tick_id, expect_id);
        assert_eq!(asm.status().reacquired, 1);
    }

    /// Status warns (naming the camera and `--align-phase`) once a camera's
    /// clock has drifted its exposure phase beyond the tolerance, and not before.
    #[test]
    fn a_drifting_camera_raises_a_phase_warning() {
        let p = 16_666_667u64;
        let mut cfg = AssemblerConfig::for_period(3, p);
        cfg.phase_warn_ns = 1_000_000;
        let mut asm = Assembler::new(cfg).expect("config");
        let t0 = 1_000_000_000u64;
        let mut warned_at = None;
        for k in 0..1500u64 {
            let t = t0 + k * p;
            // Camera 2 runs 100 ppm slow: 1.67 µs later every frame.
            let e2 = t + (k as f64 * p as f64 * 100e-6) as u64;
            for (c, e) in [(0, t), (1, t + 100_000), (2, e2)] {
                asm.push(c, k, MonoNs(e), MonoNs(e), MonoNs(e + 1));
            }
            asm.poll(MonoNs(e2.max(t + 100_000) + 2), &mut |_| {});
            if k == 180 {
                assert!(asm.status().warnings.is_empty(), "{:?}", asm.status().warnings);
            }
            if warned_at.is_none() && !asm.status().warnings.is_empty() {
                warned_at = Some(k);
            }
        }
        let st = asm.status();
        let k = warned_at.expect("a warning");
        let drift_ms = k as f64 * p as f64 * 100e-6 / 1e6;
        assert!((1.0..2.0).contains(&drift_ms), "warned at {drift_ms:.2} ms of drift");
        assert!(st.warnings.iter().any(|w| w.contains("camera 2") && w.contains("--align-phase")), "{:?}", st.warnings);
        assert!(!st.warnings.iter().any(|w| w.contains("camera 0") || w.contains("camera 1")), "{:?}", st.warnings);
    }

    /// New offsets: the tick jumps to the corrected phase at once, tick ids
    /// keep increasing, and no frame is used twice.
    #[test]
    fn retime_jumps_to_the_corrected_phase() {
        let p = 16_666_667u64;
        let mut asm = Assembler::new(AssemblerConfig::for_period(2, p)).expect("config");
        let t0 = 1_000_000_000u64;
        let mut out = Vec::new();
        let late = 4_000_000u64;
        for k in 0..60u64 {
            let t = t0 + k * p;
            asm.push(0, k, MonoNs(t), MonoNs(t), MonoNs(t + 1));
            asm.push(1, k, MonoNs(t + late), MonoNs(t + late), MonoNs(t + late + 1));
            asm.poll(MonoNs(t + late + 2), &mut |f| out.push(*f));
        }
        let before = out.len();
        assert!(out[before - 1].spread_ns as u64 >= late - 1);
        asm.retime(&mut |f| out.push(*f));
        let flushed = out.len();
        for k in 60..90u64 {
            let t = t0 + k * p;
            // Camera 1 corrected: its frames now carry the true exposure time.
            asm.push(0, k, MonoNs(t), MonoNs(t), MonoNs(t + 1));
            asm.push(1, k, MonoNs(t + late), MonoNs(t), MonoNs(t + late + 1));
            asm.poll(MonoNs(t + late + 2), &mut |f| out.push(*f));
        }
        let after = &out[flushed..];
        assert!(after.len() >= 28, "{} framesets after retime", after.len());
        for f in after {
            assert!(f.is_complete(), "{f:?}");
            assert_eq!(f.spread_ns, 0);
            for c in 0..2 {
                assert!(f.cameras[c].skew_ns.unsigned_abs() < 100_000, "tick not on the new phase: {f:?}");
            }
        }
        assert!(out.windows(2).all(|w| w[1].tick_id > w[0].tick_id));
        let mut seen = HashSet::new();
        for f in &out {
            for c in 0..2 {
                if f.is_present(c) {
                    assert!(seen.insert((c, f.cameras[c].sequence)), "frame used twice");
                }
            }
        }
    }

    #[test]
    fn phase_is_measured_for_cameras_off_the_tick_and_reset_on_restart() {
        let p = 16_666_667u64;
        let mut asm = Assembler::new(AssemblerConfig::for_period(3, p)).expect("config");
        let t0 = 1_000_000_000u64;
        let mut out = 0;
        let mut run = |asm: &mut Assembler, from: u64, to: u64, seq0: u64, off1: u64| {
            for k in from..to {
                let t = t0 + k * p;
                asm.push(0, k, MonoNs(t), MonoNs(t), MonoNs(t + 1));
                asm.push(2, k, MonoNs(t + 300_000), MonoNs(t + 300_000), MonoNs(t + 300_001));
                let e = t + off1;
                asm.push(1, seq0 + k - from, MonoNs(e), MonoNs(e), MonoNs(e + 1));
                asm.poll(MonoNs(t + off1 + 2), &mut |_| out += 1);
            }
        };
        run(&mut asm, 0, 40, 0, 7_000_000);
        let st = asm.status();
        let ph = st.cameras[1].phase_us.expect("measured");
        assert!((ph - 6_850.0).abs() < 200.0, "phase {ph} µs");
        assert_eq!(st.cameras[1].present, 0, "7 ms is outside the 5.6 ms tolerance");
        // Restart camera 1 (sequence from 0) with a new phase of 0.5 ms.
        run(&mut asm, 40, 41, 0, 500_000);
        let st = asm.status();
        assert_eq!(st.cameras[1].restarts, 1);
        assert_eq!(st.cameras[1].phase_samples, 1);
        run(&mut asm, 41, 60, 1, 500_000);
        let ph = asm.status().cameras[1].phase_us.expect("measured");
        assert!((ph - 350.0).abs() < 200.0, "phase {ph} µs");
        assert!(out > 50);
    }

    #[test]
    fn circular_median_handles_wrap() {
        let p = 100;
        let mut v = vec![98, 1, 3, 1002, 50_099];
        let m = circular_median(&mut v, p).expect("median");
        assert!(wrap_phase(m - 1, p).abs() <= 2, "{m}");
    }

    #[test]
    fn bad_settings_are_rejected_by_name() {
        let mut c = AssemblerConfig::for_period(2, 10_000_000);
        c.tolerance_ns = 5_000_000;
        let e = Assembler::new(c).expect_err("tolerance too large");
        assert!(e.to_string().contains("tolerance_ns"), "{e}");
        let c = AssemblerConfig::for_period(17, 10_000_000);
        assert!(Assembler::new(c).expect_err("too many").to_string().contains("cameras"));
    }
}
