//! Gait events and phases.
//!
//! **From footprints** ([`footprint_events`]): per foot, a *contact* is a run of
//! frames whose footprint area exceeds [`EventConfig::contact_frac`] of the
//! foot's full contact (runs shorter than [`EventConfig::min_stance_s`] are
//! noise, unless cut by the trial's edges). Where the footprint lies along the foot (`u`, 0 at the heel
//! keypoint, 1 at the toe keypoint) tells the rest: IC is where the run
//! begins; FF the first frame whose footprint covers both the heel region
//! (`u <` [`EventConfig::heel_region_u`]) and the forefoot region (`u >`
//! [`EventConfig::toe_region_u`]); HR the first frame after FF without the heel
//! region; TO where the run ends. Each event is placed between frames
//! `k-1` and `k` (the first frame that meets its condition) at the sub-frame
//! time where its curve crosses the threshold ([`crossing`]): the area
//! through `contact_frac` of full contact for IC and TO, the footprint's
//! front end through `toe_region_u` for FF, its back end through
//! `heel_region_u` for HR. Where the neighbour outside the condition carries
//! no information (no contact at all before an IC, or after a TO) the
//! crossing is extrapolated from the two frames inside; without two usable
//! frames the event falls back to the midpoint. An area jumps at contact,
//! so the ICs are then timed within their frame by the foot's rotation onto
//! the floor that follows ([`align_contacts`]). Whole-frame (or midpoint)
//! times would split a 65-frame stride 32/33 between the feet and make a
//! symmetric gait look 3 % asymmetric.
//!
//! **From keypoints only** ([`zeni_events`]): Zeni, Richards & Higginson 2008,
//! "Two simple methods for determining gait events during treadmill and
//! overground walking using kinematic data" (Gait & Posture 27:710-714), the
//! coordinate-based method: IC at the maxima of the heel's anterior distance
//! from the pelvis, `(heel - pelvis)·f`, TO at the minima of the toe's,
//! `(toe - pelvis)·f`, with a parabolic sub-frame peak. Zeni gives no FF or HR;
//! here FF is where the toe comes within [`EventConfig::kp_height_tol_m`] of its
//! lowest height in that stance, and HR where the heel rises that much above its
//! lowest (a documented heuristic, not a published method).
//!
//! **Both**: CIC of a foot is the other foot's IC during its stance; FA is
//! where, during the foot's swing, its ankle passes the other ankle in the
//! walking direction. [`phases`] cuts each IC..IC cycle into LR, MS, TS, PS,
//! IS, SW when its events come in order.
//!
//! ```
//! use gaitrig_gait::events::find_peaks;
//! let t: Vec<f64> = (0..200).map(|i| i as f64 / 100.0).collect();
//! let y: Vec<Option<f64>> = t.iter().map(|t| Some((2.0 * std::f64::consts::PI * t).sin())).collect();
//! let p = find_peaks(&t, &y, 0.3);
//! assert_eq!(p.len(), 2);
//! assert!((p[0] - 0.25).abs() < 1e-3 && (p[1] - 1.25).abs() < 1e-3);
//! ```

pub mod kinematic;

use serde::{Deserialize, Serialize};

use crate::Trial;
use crate::angles::Sagittal;
use crate::footprint::FootContact;
use gaitrig_core::body::{self, GaitEvent, Keypoint, Phase, Side};

/// Thresholds of the event detectors.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct EventConfig {
    /// Contact when the area exceeds this fraction of full contact.
    pub contact_frac: f64,
    /// The heel region is the footprint behind this fraction of the heel-toe length.
    pub heel_region_u: f64,
    /// The forefoot region is the footprint ahead of this fraction.
    pub toe_region_u: f64,
    /// Shortest stance accepted (s).
    pub min_stance_s: f64,
    /// Half-window of the peak search (s); shorter than half a stride.
    pub peak_half_window_s: f64,
    /// Height tolerance of the keypoint-only FF/HR heuristic (m).
    pub kp_height_tol_m: f64,
    /// The keypoint-only IC/TO detectors ([`kinematic`]).
    #[serde(default)]
    pub kinematic: kinematic::KinematicConfig,
}

impl Default for EventConfig {
    fn default() -> Self {
        EventConfig {
            contact_frac: 0.01,
            heel_region_u: 0.3,
            toe_region_u: 0.65,
            min_stance_s: 0.15,
            peak_half_window_s: 0.3,
            kp_height_tol_m: 0.01,
            kinematic: kinematic::KinematicConfig::default(),
        }
    }
}

/// One detected event.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Event {
    /// The foot it belongs to (the reference foot for CIC and FA).
    pub side: Side,
    /// Which event.
    pub event: GaitEvent,
    /// Time (s).
    pub t: f64,
    /// Nearest frame number.
    pub frame: u64,
}

/// How the events were found.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum EventMethod {
    /// From the footprint curves of the meshes.
    Footprint,
    /// Zeni et al. 2008 coordinate-based, from keypoints alone.
    Zeni2008,
    /// Hreljac & Marshall 2000, from keypoints alone ([`kinematic`]).
    Hreljac2000,
    /// O'Connor et al. 2007, from keypoints alone ([`kinematic`]).
    #[serde(rename = "oconnor2007")]
    OConnor2007,
    /// Ghoussayni et al. 2004, from keypoints alone ([`kinematic`]).
    Ghoussayni2004,
    /// The consensus of the keypoint methods ([`kinematic`]).
    KeypointConsensus,
}

impl EventMethod {
    /// What people read.
    pub fn describe(self) -> &'static str {
        match self {
            EventMethod::Footprint => "footprints of the meshes",
            EventMethod::Zeni2008 => "keypoints (Zeni 2008)",
            EventMethod::Hreljac2000 => "keypoints (Hreljac & Marshall 2000)",
            EventMethod::OConnor2007 => "keypoints (O'Connor 2007)",
            EventMethod::Ghoussayni2004 => "keypoints (Ghoussayni 2004)",
            EventMethod::KeypointConsensus => "keypoints (mean of Zeni 2008 and Ghoussayni 2004)",
        }
    }
}

/// Events of a trial, sorted by time.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Events {
    /// How they were found.
    pub method: EventMethod,
    /// The events, sorted by time.
    pub events: Vec<Event>,
}

impl Events {
    /// Times of one event type on one side, sorted.
    pub fn times(&self, side: Side, ev: GaitEvent) -> Vec<f64> {
        self.events.iter().filter(|e| e.side == side && e.event == ev).map(|e| e.t).collect()
    }
}

/// Local maxima of a sampled signal: a sample higher than every present sample
/// within `half_window` seconds before it and at least as high as those after,
/// and above the signal's mean; refined by a parabola through its neighbours.
pub fn find_peaks(t: &[f64], y: &[Option<f64>], half_window: f64) -> Vec<f64> {
    let vals: Vec<f64> = y.iter().flatten().copied().collect();
    if vals.is_empty() {
        return Vec::new();
    }
    let mean = vals.iter().sum::<f64>() / vals.len() as f64;
    let mut out = Vec::new();
    for i in 0..t.len() {
        let Some(yi) = y[i] else { continue };
        if yi <= mean {
            continue;
        }
        let mut lo = i;
        while lo > 0 && t[i] - t[lo - 1] <= half_window {
            lo -= 1;
        }
        let mut hi = i;
        while hi + 1 < t.len() && t[hi + 1] - t[i] <= half_window {
            hi += 1;
        }
        // A peak at the very edge of the data may be a cut-off slope.
        if t[i] - t[0] < half_window * 0.25 || t[t.len() - 1] - t[i] < half_window * 0.25 {
            continue;
        }
        let before = (lo..i).all(|j| y[j].is_none_or(|v| v < yi));
        let after = (i + 1..=hi).all(|j| y[j].is_none_or(|v| v <= yi));
        if !(before && after) {
            continue;
        }
        let mut tp = t[i];
        if i > 0
            && i + 1 < t.len()
            && let (Some(a), Some(c)) = (y[i - 1], y[i + 1])
        {
            let (h0, h1) = (t[i] - t[i - 1], t[i + 1] - t[i]);
            if (h0 - h1).abs() < 1e-6 * h0.max(h1) {
                let den = a - 2.0 * yi + c;
                if den < 0.0 {
                    let d = 0.5 * (a - c) / den;
                    tp = t[i] + d.clamp(-0.5, 0.5) * h0;
                }
            }
        }
        out.push(tp);
    }
    out
}

/// The nearest frame number to time `t`.
pub fn nearest_frame(trial: &Trial, t: f64) -> u64 {
    let i = trial.frames.partition_point(|f| f.t < t);
    let cand = [i.saturating_sub(1), i.min(trial.frames.len().saturating_sub(1))];
    cand.iter()
        .filter_map(|&j| trial.frames.get(j))
        .min_by(|a, b| (a.t - t).abs().total_cmp(&(b.t - t).abs()))
        .map(|f| f.frame)
        .unwrap_or(0)
}

/// Contact intervals found in one foot's footprint curve.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Stance {
    /// IC (None when the contact was already on at the first frame).
    pub ic: Option<f64>,
    /// FF.
    pub ff: Option<f64>,
    /// HR.
    pub hr: Option<f64>,
    /// TO (None when the contact is still on at the last frame).
    pub to: Option<f64>,
}

/// IC, FF, HR and TO of each contact in one foot's footprint series
/// (`None` = unknown frame); `full` is the foot's full contact area (m²).
pub fn contact_events(t: &[f64], fp: &[Option<FootContact>], full: f64, cfg: &EventConfig) -> Vec<Stance> {
    let n = t.len();
    let on: Vec<Option<bool>> = fp.iter().map(|c| c.map(|c| c.area_m2 > cfg.contact_frac * full)).collect();
    let heel_on = |c: &FootContact| c.u_range.is_some_and(|(lo, _)| lo < cfg.heel_region_u);
    let flat: Vec<Option<bool>> =
        fp.iter().map(|c| c.map(|c| heel_on(&c) && c.u_range.is_some_and(|(_, hi)| hi > cfg.toe_region_u))).collect();
    let heel: Vec<Option<bool>> = fp.iter().map(|c| c.map(|c| heel_on(&c))).collect();
    let mut out = Vec::new();
    let mut i = 0;
    while i < n {
        if on[i] != Some(true) {
            i += 1;
            continue;
        }
        // Run of contact frames (unknown frames do not break it).
        let start = i;
        let mut end = i; // last frame known in contact
        let mut j = i + 1;
        while j < n && on[j] != Some(false) {
            if on[j] == Some(true) {
                end = j;
            }
            j += 1;
        }
        i = j;
        // Was the foot known to be off before the run?
        let prev_known_off = (0..start).rev().find_map(|k| on[k]).is_some_and(|v| !v);
        let next_known_off = j < n;
        // A short contact seen whole is noise; one cut by the trial's edge is not.
        if prev_known_off && next_known_off && t[end] - t[start] < cfg.min_stance_s {
            continue;
        }
        let area = |k: usize| fp[k].map(|c| c.area_m2);
        let front = |k: usize| fp[k].and_then(|c| c.u_range).map(|r| r.1);
        let back = |k: usize| fp[k].and_then(|c| c.u_range).map(|r| r.0);
        let thr = cfg.contact_frac * full;
        let ic = prev_known_off.then(|| crossing(t, &on, start, &area, thr, Rising::Up, true));
        let to = next_known_off.then(|| crossing(t, &on, end + 1, &area, thr, Rising::Down, true));
        let ff_k = (start..=end).find(|&k| flat[k] == Some(true));
        let ff = ff_k
            .filter(|&k| k > start || prev_known_off)
            .map(|k| crossing(t, &flat, k, &front, cfg.toe_region_u, Rising::Up, false).max(ic.unwrap_or(f64::MIN)));
        let hr = ff_k.and_then(|k0| {
            let k = (k0..=end).find(|&k| heel[k] == Some(false))?;
            Some(crossing(t, &heel, k, &back, cfg.heel_region_u, Rising::Up, false))
        });
        out.push(Stance { ic, ff, hr, to });
    }
    out
}

/// Which way a curve crosses its threshold at an event.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Rising {
    /// From below to above (IC: the area grows; FF, HR: the footprint's ends move forward).
    Up,
    /// From above to below (TO: the area shrinks).
    Down,
}

/// The sub-frame time of an event whose condition (`state`) first holds at
/// frame `k` (for [`Rising::Down`]: first fails at `k`), from the curve
/// `value(k)` crossing `thr`: interpolated between the last known frame
/// before `k` and `k` when both carry the curve and straddle the threshold;
/// else extrapolated from the two frames on the inside of the event (a
/// foot in the air has area 0, which says nothing about when the contact
/// began: `silent_zero` says so for an area), clamped to that frame
/// interval; else the midpoint.
pub fn crossing(
    t: &[f64],
    state: &[Option<bool>],
    k: usize,
    value: &dyn Fn(usize) -> Option<f64>,
    thr: f64,
    dir: Rising,
    silent_zero: bool,
) -> f64 {
    if k >= t.len() {
        return t[t.len() - 1];
    }
    let Some(prev) = (0..k).rev().find(|&j| state[j].is_some()) else { return t[k] };
    let (ta, tb) = (t[prev], t[k]);
    let mid = 0.5 * (ta + tb);
    let clamp = |x: f64| if x.is_finite() { x.clamp(ta, tb) } else { mid };
    let lin = |t0: f64, v0: f64, t1: f64, v1: f64| {
        if (v1 - v0).abs() > 1e-15 { t0 + (thr - v0) / (v1 - v0) * (t1 - t0) } else { f64::NAN }
    };
    // Both sides of the crossing carry the curve: interpolate.
    if let (Some(a), Some(b)) = (value(prev), value(k)) {
        let straddles = match dir {
            Rising::Up => a < thr && b >= thr,
            Rising::Down => a >= thr && b < thr,
        };
        let informative = !silent_zero
            || match dir {
                Rising::Up => a > 0.0,
                Rising::Down => b > 0.0,
            };
        if straddles && informative {
            return clamp(lin(ta, a, tb, b));
        }
    }
    if silent_zero {
        // An area jumps at contact (a heel pad lands whole): no extrapolation.
        return mid;
    }
    // Extrapolate from the inside: k and the next frame (Up), the frame
    // before prev and prev (Down).
    let inside = match dir {
        Rising::Up => (k + 1 < t.len()).then_some((k, k + 1)),
        Rising::Down => (0..prev).rev().find(|&j| state[j].is_some()).map(|j| (j, prev)),
    };
    if let Some((i, j)) = inside
        && let (Some(a), Some(b)) = (value(i), value(j))
    {
        let ok = match dir {
            Rising::Up => b > a && a >= thr,
            Rising::Down => b < a && b >= thr,
        };
        if ok {
            return clamp(lin(t[i], a, t[j], b));
        }
    }
    mid
}

/// Events from the footprint curves (`areas[side]` per frame, full contact per side).
pub fn footprint_events(
    trial: &Trial,
    areas: &[Vec<Option<FootContact>>; 2],
    full: [f64; 2],
    s: &Sagittal,
    cfg: &EventConfig,
) -> Events {
    let t = trial.times();
    let mut stances: [Vec<Stance>; 2] = Default::default();
    for (si, side) in [Side::Left, Side::Right].into_iter().enumerate() {
        stances[si] = if full[si] > 0.0 { contact_events(&t, &areas[si], full[si], cfg) } else { Vec::new() };
        let _ = side;
    }
    let toe_z = [Side::Left, Side::Right]
        .map(|side| trial.frames.iter().map(|f| f.kp(body::toe(side)).map(|p| p.z)).collect::<Vec<_>>());
    align_contacts(&t, &toe_z, &mut stances, ALIGN_TOE_FRAC);
    assemble(trial, stances, s, EventMethod::Footprint)
}

/// The toe height [`align_contacts`] times the contacts by: this fraction
/// of the toe's median height at the first frame in contact.
pub const ALIGN_TOE_FRAC: f64 = 0.5;

/// Sub-frame ICs from what follows the contact. A landing heel shows a
/// patch of footprint at once (and a mesh's footprint area is too uneven
/// from frame to frame to interpolate), so when within a frame the contact
/// began is read from the foot's rotation onto the floor after it: the
/// time `tA` at which the toe keypoint comes down through a fixed height
/// (`frac` of its median height at the first frame in contact, interpolated
/// between two frames in contact) is a fixed delay `D` after the contact.
/// Each stance bounds `D` (its contact began between the last frame off and
/// the first frame on: `tA - t_on <= D < tA - t_off`); `D` is the middle of
/// what all stances of both feet allow, and each IC is `tA - D`, kept
/// within its frame interval. Stances sampled at different phases of the
/// frame interval (as the two feet of any gait whose step is not a whole
/// number of frames) narrow `D` down; when the bounds disagree (an uneven
/// gait, noisy keypoints) the ICs stay where [`contact_events`] put them.
pub fn align_contacts(t: &[f64], toe_z: &[Vec<Option<f64>>; 2], stances: &mut [Vec<Stance>; 2], frac: f64) {
    let first_on = |ic: f64| t.partition_point(|&x| x < ic);
    let mut at_on: Vec<f64> = Vec::new();
    for si in 0..2 {
        for st in &stances[si] {
            if let Some(z) = st.ic.map(first_on).and_then(|k| toe_z[si].get(k).copied().flatten()) {
                at_on.push(z);
            }
        }
    }
    if at_on.len() < 2 {
        return;
    }
    at_on.sort_by(f64::total_cmp);
    let level = frac * at_on[at_on.len() / 2];
    // (side, stance, tA, t_off, t_on)
    let mut found: Vec<(usize, usize, f64, f64, f64)> = Vec::new();
    for si in 0..2 {
        let z = |k: usize| toe_z[si].get(k).copied().flatten();
        for (j, st) in stances[si].iter().enumerate() {
            let Some(ic) = st.ic else { continue };
            let k_on = first_on(ic);
            if k_on == 0 || k_on + 1 >= t.len() {
                continue;
            }
            let end = st.to.map_or(t.len(), first_on).min(t.len());
            let Some(k) = (k_on + 1..end).find(|&k| z(k).is_some_and(|v| v <= level)) else { continue };
            let (Some(a), Some(b)) = (z(k - 1), z(k)) else { continue };
            if a <= level || b >= a {
                continue;
            }
            let ta = t[k - 1] + (a - level) / (a - b) * (t[k] - t[k - 1]);
            found.push((si, j, ta, t[k_on - 1], t[k_on]));
        }
    }
    if found.len() < 2 {
        return;
    }
    let lo = found.iter().map(|f| f.2 - f.4).fold(f64::NEG_INFINITY, f64::max);
    let hi = found.iter().map(|f| f.2 - f.3).fold(f64::INFINITY, f64::min);
    if !(lo <= hi) {
        return;
    }
    let d = 0.5 * (lo + hi);
    for (si, j, ta, off, on) in found {
        if let Some(st) = stances[si].get_mut(j) {
            let ic = (ta - d).clamp(off, on);
            st.ic = Some(ic);
            if let Some(ff) = st.ff.as_mut() {
                *ff = ff.max(ic);
            }
        }
    }
}

/// Events from keypoints alone, by Zeni et al. 2008 (see module docs).
pub fn zeni_events(trial: &Trial, s: &Sagittal, cfg: &EventConfig) -> Events {
    let t = trial.times();
    let f = s.forward;
    let mut stances: [Vec<Stance>; 2] = Default::default();
    for (si, side) in [Side::Left, Side::Right].into_iter().enumerate() {
        let rel = |k: Keypoint| -> Vec<Option<f64>> {
            trial.frames.iter().map(|fr| Some((fr.kp(k)? - fr.kp(Keypoint::Pelvis)?).dot(&f))).collect()
        };
        let heel = rel(body::heel(side));
        let toe_neg: Vec<Option<f64>> = rel(body::toe(side)).into_iter().map(|v| v.map(|v| -v)).collect();
        let ics = find_peaks(&t, &heel, cfg.peak_half_window_s);
        let tos = find_peaks(&t, &toe_neg, cfg.peak_half_window_s);
        stances[si] = pair_stances(&ics, &tos, &t);
        height_ff_hr(trial, &t, side, &mut stances[si], cfg);
    }
    assemble(trial, stances, s, EventMethod::Zeni2008)
}

/// The keypoint-only FF/HR heuristic (see the module docs) on stances
/// whose IC and TO are known.
fn height_ff_hr(trial: &Trial, t: &[f64], side: Side, stances: &mut [Stance], cfg: &EventConfig) {
    let hz = |k: Keypoint| -> Vec<Option<f64>> { trial.frames.iter().map(|fr| fr.kp(k).map(|p| p.z)).collect() };
    let heel_z = hz(body::heel(side));
    let toe_z = hz(body::toe(side));
    for st in stances {
        let (Some(a), Some(b)) = (st.ic, st.to) else {
            continue;
        };
        let idx: Vec<usize> = (0..t.len()).filter(|&k| t[k] >= a && t[k] <= b).collect();
        let min_of = |z: &[Option<f64>]| idx.iter().filter_map(|&k| z[k]).fold(f64::INFINITY, f64::min);
        let (hmin, tmin) = (min_of(&heel_z), min_of(&toe_z));
        let ff_k = idx.iter().copied().find(|&k| toe_z[k].is_some_and(|z| z <= tmin + cfg.kp_height_tol_m));
        st.ff = ff_k.map(|k| if k > 0 { 0.5 * (t[k - 1] + t[k]) } else { t[k] }).map(|v| v.max(a));
        if let Some(k0) = ff_k {
            st.hr = idx
                .iter()
                .copied()
                .filter(|&k| k > k0)
                .find(|&k| heel_z[k].is_some_and(|z| z > hmin + cfg.kp_height_tol_m))
                .map(|k| 0.5 * (t[k - 1] + t[k]));
        }
    }
}

/// Events from keypoints alone by the configured method
/// ([`kinematic::KinematicConfig::method`]; see [`kinematic`] for the
/// methods and the rule that combines them); FF and HR by the height
/// heuristic, CIC and FA as for the other methods.
pub fn keypoint_events(trial: &Trial, s: &Sagittal, cfg: &EventConfig) -> Events {
    keypoint_events_by(trial, s, cfg, cfg.kinematic.method)
}

/// [`keypoint_events`] with an explicit method.
pub fn keypoint_events_by(trial: &Trial, s: &Sagittal, cfg: &EventConfig, method: kinematic::KeypointMethod) -> Events {
    use kinematic::KeypointMethod as M;
    if method == M::Zeni2008 {
        return zeni_events(trial, s, cfg);
    }
    let t = trial.times();
    let found = kinematic::detect(trial, s, method, &cfg.kinematic);
    let mut stances: [Vec<Stance>; 2] = Default::default();
    for (si, side) in [Side::Left, Side::Right].into_iter().enumerate() {
        let (ics, tos) = &found[si];
        stances[si] = pair_stances(ics, tos, &t);
        height_ff_hr(trial, &t, side, &mut stances[si], cfg);
    }
    let m = match method {
        M::Zeni2008 => EventMethod::Zeni2008,
        M::Hreljac2000 => EventMethod::Hreljac2000,
        M::OConnor2007 => EventMethod::OConnor2007,
        M::Ghoussayni2004 => EventMethod::Ghoussayni2004,
        M::Consensus => EventMethod::KeypointConsensus,
    };
    assemble(trial, stances, s, m)
}

/// Pairs each IC with the next TO (before the next IC) into stances.
fn pair_stances(ics: &[f64], tos: &[f64], t: &[f64]) -> Vec<Stance> {
    let mut out = Vec::new();
    // A TO before the first IC: a stance already under way.
    if let Some(&to0) = tos.first()
        && ics.first().is_none_or(|&ic| to0 < ic)
        && t.first().is_some_and(|&t0| to0 > t0)
    {
        out.push(Stance { ic: None, ff: None, hr: None, to: Some(to0) });
    }
    for (k, &ic) in ics.iter().enumerate() {
        let next_ic = ics.get(k + 1).copied().unwrap_or(f64::INFINITY);
        let to = tos.iter().copied().find(|&x| x > ic && x < next_ic);
        out.push(Stance { ic: Some(ic), ff: None, hr: None, to });
    }
    out
}

fn assemble(trial: &Trial, stances: [Vec<Stance>; 2], s: &Sagittal, method: EventMethod) -> Events {
    let mut ev = Vec::new();
    let mk = |side, event, t: f64| Event { side, event, t, frame: nearest_frame(trial, t) };
    for (si, side) in [Side::Left, Side::Right].into_iter().enumerate() {
        for st in &stances[si] {
            for (e, v) in
                [(GaitEvent::IC, st.ic), (GaitEvent::FF, st.ff), (GaitEvent::HR, st.hr), (GaitEvent::TO, st.to)]
            {
                if let Some(v) = v {
                    ev.push(mk(side, e, v));
                }
            }
        }
    }
    // CIC: the other foot's IC inside this foot's stance.
    let mut extra = Vec::new();
    for (si, side) in [Side::Left, Side::Right].into_iter().enumerate() {
        let other_ic: Vec<f64> = stances[1 - si].iter().filter_map(|s| s.ic).collect();
        for st in &stances[si] {
            let lo = st.ic.unwrap_or(f64::NEG_INFINITY);
            let hi = st.to.unwrap_or(f64::INFINITY);
            for &c in &other_ic {
                if c > lo && c < hi {
                    extra.push(mk(side, GaitEvent::CIC, c));
                }
            }
        }
        // FA: during swing (TO .. next IC), the ankle passes the other ankle.
        let t = trial.times();
        let d: Vec<Option<f64>> = trial
            .frames
            .iter()
            .map(|f| Some((f.kp(body::ankle(side))? - f.kp(body::ankle(side.other()))?).dot(&s.forward)))
            .collect();
        let mut swings: Vec<(f64, f64)> = stances[si]
            .iter()
            .enumerate()
            .filter_map(|(k, st)| {
                let to = st.to?;
                let next = stances[si].get(k + 1).and_then(|n| n.ic).unwrap_or(f64::INFINITY);
                Some((to, next))
            })
            .collect();
        // A swing already under way at the first frame.
        if let Some(ic) = stances[si].first().and_then(|st| st.ic) {
            swings.insert(0, (f64::NEG_INFINITY, ic));
        }
        for (a, b) in swings {
            let mut last: Option<(f64, f64)> = None;
            for k in 0..t.len() {
                if t[k] < a || t[k] > b {
                    continue;
                }
                let Some(v) = d[k] else { continue };
                if let Some((tp, vp)) = last
                    && vp < 0.0
                    && v >= 0.0
                {
                    let w = if v - vp != 0.0 { -vp / (v - vp) } else { 0.0 };
                    extra.push(mk(side, GaitEvent::FA, tp + w * (t[k] - tp)));
                    break;
                }
                last = Some((t[k], v));
            }
        }
    }
    ev.extend(extra);
    ev.sort_by(|a, b| a.t.total_cmp(&b.t));
    Events { method, events: ev }
}

/// One phase of one foot's cycle.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct PhaseSpan {
    /// The foot.
    pub side: Side,
    /// The phase.
    pub phase: Phase,
    /// Start time (s).
    pub start: f64,
    /// End time (s).
    pub end: f64,
}

/// The six phases of every complete IC..IC cycle whose events come in order
/// IC < FF < HR < CIC < TO < FA < next IC.
pub fn phases(ev: &Events) -> Vec<PhaseSpan> {
    let mut out = Vec::new();
    for side in [Side::Left, Side::Right] {
        let ics = ev.times(side, GaitEvent::IC);
        for w in ics.windows(2) {
            let (a, b) = (w[0], w[1]);
            let pick = |e: GaitEvent| ev.times(side, e).into_iter().find(|&x| x > a && x < b);
            let seq = [
                Some(a),
                pick(GaitEvent::FF),
                pick(GaitEvent::HR),
                pick(GaitEvent::CIC),
                pick(GaitEvent::TO),
                pick(GaitEvent::FA),
                Some(b),
            ];
            let Some(ts) = seq.iter().copied().collect::<Option<Vec<f64>>>() else {
                continue;
            };
            if ts.windows(2).any(|p| p[1] < p[0]) {
                continue;
            }
            for (k, ph) in Phase::ALL.into_iter().enumerate() {
                out.push(PhaseSpan { side, phase: ph, start: ts[k], end: ts[k + 1] });
            }
        }
    }
    out
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    /// A footprint that grows from the heel (ic..ff), is full (ff..hr) and
    /// shrinks to the toe (hr..to).
    fn sample(t: f64, ic: f64, ff: f64, hr: f64, to: f64) -> Option<FootContact> {
        let (area, lo, hi) = if t <= ic || t >= to {
            return Some(FootContact { area_m2: 0.0, u_range: None });
        } else if t < ff {
            let w = (t - ic) / (ff - ic);
            (0.1 + 0.6 * w, -0.05, 0.65 * w + 0.01)
        } else if t <= hr {
            (1.0, -0.05, 1.05)
        } else {
            let w = (t - hr) / (to - hr);
            (0.9 * (1.0 - w) + 0.02, 0.3 + 0.7 * w, 1.05)
        };
        Some(FootContact { area_m2: area, u_range: Some((lo, hi)) })
    }

    proptest! {
        #[test]
        fn contact_events_within_a_frame(ic in 0.1f64..0.3, fps in 30.0f64..200.0) {
            let (ff, hr, to) = (ic + 0.1, ic + 0.4, ic + 0.6);
            let t: Vec<f64> = (0..(1.2 * fps) as usize).map(|i| i as f64 / fps).collect();
            let a: Vec<Option<FootContact>> = t.iter().map(|&x| sample(x, ic, ff, hr, to)).collect();
            let st = contact_events(&t, &a, 1.0, &EventConfig::default());
            prop_assert_eq!(st.len(), 1);
            let dt = 1.0 / fps;
            prop_assert!((st[0].ic.unwrap() - ic).abs() <= dt);
            prop_assert!((st[0].to.unwrap() - to).abs() <= dt);
            prop_assert!((st[0].ff.unwrap() - ff).abs() <= dt, "ff {} vs {}", st[0].ff.unwrap(), ff);
            prop_assert!((st[0].hr.unwrap() - hr).abs() <= dt);
        }
    }

    #[test]
    fn unknown_frames_do_not_split_a_contact() {
        let t: Vec<f64> = (0..100).map(|i| i as f64 / 100.0).collect();
        let mut a: Vec<Option<FootContact>> = t.iter().map(|&x| sample(x, 0.2, 0.3, 0.6, 0.8)).collect();
        a[50] = None;
        a[51] = None;
        let st = contact_events(&t, &a, 1.0, &EventConfig::default());
        assert_eq!(st.len(), 1);
        assert!(st[0].ic.is_some() && st[0].to.is_some());
    }

    #[test]
    fn a_contact_at_the_edges_has_no_ic_or_to() {
        let t: Vec<f64> = (0..100).map(|i| i as f64 / 100.0).collect();
        let a: Vec<Option<FootContact>> = t
            .iter()
            .map(|&x| {
                Some(FootContact { area_m2: if x < 0.4 { 1.0 } else { 0.0 }, u_range: (x < 0.4).then_some((0.0, 1.0)) })
            })
            .collect();
        let st = contact_events(&t, &a, 1.0, &EventConfig::default());
        assert_eq!(st.len(), 1);
        assert!(st[0].ic.is_none() && st[0].ff.is_none() && st[0].to.is_some());
    }
}
