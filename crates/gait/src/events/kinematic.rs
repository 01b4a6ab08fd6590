//! Heel strikes (IC) and toe-offs (TO) from keypoint trajectories alone, by
//! four published methods, and the rule that picks among them.
//!
//! - [`KeypointMethod::Zeni2008`]: Zeni, Richards & Higginson 2008, "Two
//!   simple methods for determining gait events during treadmill and
//!   overground walking using kinematic data", Gait & Posture 27:710-714.
//!   IC at the maxima of the heel's anterior distance from the pelvis, TO at
//!   the minima of the toe's (see [`super::zeni_events`]).
//! - [`KeypointMethod::Hreljac2000`]: Hreljac & Marshall 2000, "Algorithms to
//!   determine event timing during normal walking using kinematic data",
//!   J Biomech 33:783-786. IC where the heel's vertical acceleration peaks
//!   (its jerk crosses zero) as the heel lands, TO where the toe's
//!   horizontal (forward) acceleration peaks as it leaves.
//! - [`KeypointMethod::OConnor2007`]: O'Connor, Thorpe, O'Malley & Vaughan
//!   2007, "Automatic detection of gait events using kinematic data", Gait &
//!   Posture 25:469-474, the foot velocity algorithm: the foot centre is the
//!   midpoint of heel and toe; IC at the trough of its vertical velocity as
//!   the foot comes down, TO at the peak of its vertical velocity as it
//!   lifts.
//! - [`KeypointMethod::Ghoussayni2004`]: Ghoussayni, Stevens, Durham & Ewins
//!   2004, "Assessment and validation of a simple automated method for the
//!   detection of gait events and intervals", Gait & Posture 20:266-272. IC
//!   where the heel's speed in the sagittal plane falls below a threshold
//!   (50 mm/s in the paper, for markers), TO where the toe's rises above it.
//!   On a treadmill a foot in stance moves with the belt, so speeds are taken
//!   relative to the ground frame: the median forward velocity of the heel
//!   while it is in its lowest fifth (the belt's, or zero overground) is
//!   subtracted. Markerless keypoints jitter by several mm per frame, so the
//!   threshold is [`KinematicConfig::ghoussayni_speed_m_s`], not 50 mm/s.
//!
//! Every trajectory is first cleaned the same way: gaps of up to
//! [`KinematicConfig::max_gap_s`] are bridged linearly (longer ones split
//! the signal), then a zero-phase low-pass Butterworth filter (2nd order,
//! run forwards and backwards: 4th order, no lag) at
//! [`KinematicConfig::cutoff_hz`] removes jitter before any derivative.
//! The search windows come from the heel's height: each swing has one
//! height peak; its IC lies in the half stride after it and its TO in the
//! third of a stride before it. Each method then finds its own extremum or
//! crossing in the window, refined to sub-frame time (a parabola through an
//! extremum, linear interpolation of a crossing).
//!
//! The rule ([`KeypointMethod::Consensus`], the default): each IC (and
//! TO) is the mean of Zeni's and Ghoussayni's estimates for that step, or
//! the one of them that found it: Zeni's estimate comes before the contact
//! and Ghoussayni's after it, so their mean is nearly unbiased. Hreljac's
//! and O'Connor's are computed and reported, not combined: on smoothed
//! keypoints they fall well before the contact. Why, with the figures and
//! the commands that reproduce them: `docs/gait-events.md`; `tests/gait.rs`
//! holds the bounds.
//!
//! ```
//! use gaitrig_gait::events::kinematic::{lowpass, KinematicConfig};
//! let fs = 100.0;
//! let x: Vec<f64> = (0..400).map(|i| (i as f64 / fs * 2.0 * std::f64::consts::PI).sin()
//!     + 0.2 * (i as f64 * 2.9).sin()).collect();
//! let y = lowpass(&x, fs, KinematicConfig::default().cutoff_hz);
//! // The 1 Hz wave passes, the 46 Hz ripple does not.
//! assert!((y[200] - x[200] + 0.2 * (200.0f64 * 2.9).sin()).abs() < 0.02);
//! ```

use nalgebra::{Point3, Vector3};
use serde::{Deserialize, Serialize};

use crate::Trial;
use crate::angles::Sagittal;
use gaitrig_core::body::{self, Keypoint, Side};

/// Which keypoint-only detector (see the module docs).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum KeypointMethod {
    /// Zeni et al. 2008, heel and toe relative to the pelvis.
    Zeni2008,
    /// Hreljac & Marshall 2000, heel vertical and toe horizontal acceleration.
    Hreljac2000,
    /// O'Connor et al. 2007, foot-centre vertical velocity.
    #[serde(rename = "oconnor2007")]
    OConnor2007,
    /// Ghoussayni et al. 2004, heel and toe sagittal speed threshold.
    Ghoussayni2004,
    /// The mean of Zeni's and Ghoussayni's per event (the default; see the module docs).
    #[default]
    Consensus,
}

impl KeypointMethod {
    /// The four single methods.
    pub const SINGLE: [KeypointMethod; 4] = [
        KeypointMethod::Zeni2008,
        KeypointMethod::Hreljac2000,
        KeypointMethod::OConnor2007,
        KeypointMethod::Ghoussayni2004,
    ];

    /// Short name.
    pub fn name(self) -> &'static str {
        match self {
            KeypointMethod::Zeni2008 => "zeni2008",
            KeypointMethod::Hreljac2000 => "hreljac2000",
            KeypointMethod::OConnor2007 => "oconnor2007",
            KeypointMethod::Ghoussayni2004 => "ghoussayni2004",
            KeypointMethod::Consensus => "consensus",
        }
    }
}

/// Settings of the keypoint-only detectors.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct KinematicConfig {
    /// Which method ([`KeypointMethod::Consensus`] by default).
    pub method: KeypointMethod,
    /// Low-pass cut-off of the trajectories before differentiation (Hz).
    pub cutoff_hz: f64,
    /// Longest gap in a keypoint's trajectory bridged by interpolation (s).
    pub max_gap_s: f64,
    /// Ghoussayni's sagittal speed threshold (m/s).
    pub ghoussayni_speed_m_s: f64,
}

impl Default for KinematicConfig {
    fn default() -> Self {
        KinematicConfig {
            method: KeypointMethod::Consensus,
            cutoff_hz: 6.0,
            max_gap_s: 0.1,
            ghoussayni_speed_m_s: 0.25,
        }
    }
}

/// Initial-contact and toe-off times (s) of one method, per found step.
type ContactTimes = (Vec<Option<f64>>, Vec<Option<f64>>);

/// A zero-phase low-pass Butterworth filter: one 2nd-order section run
/// forwards then backwards (4th order in effect, no phase lag), with the
/// ends padded by odd reflection so that they do not ring. `x` is sampled
/// at `fs` Hz; a cut-off at or above 0.45 `fs` returns `x` unchanged.
pub fn lowpass(x: &[f64], fs: f64, cutoff_hz: f64) -> Vec<f64> {
    let n = x.len();
    if n < 4 || cutoff_hz.is_nan() || cutoff_hz <= 0.0 || cutoff_hz >= 0.45 * fs {
        return x.to_vec();
    }
    // Bilinear transform of a 2nd-order Butterworth, pre-warped.
    let k = (std::f64::consts::PI * cutoff_hz / fs).tan();
    let q = std::f64::consts::FRAC_1_SQRT_2;
    let norm = 1.0 / (1.0 + k / q + k * k);
    let b0 = k * k * norm;
    let (b1, b2) = (2.0 * b0, b0);
    let a1 = 2.0 * (k * k - 1.0) * norm;
    let a2 = (1.0 - k / q + k * k) * norm;
    let pad = (3 * (fs / cutoff_hz).ceil() as usize).min(n - 1);
    let mut ext = Vec::with_capacity(n + 2 * pad);
    for i in (1..=pad).rev() {
        ext.push(2.0 * x[0] - x[i]);
    }
    ext.extend_from_slice(x);
    for i in 1..=pad {
        ext.push(2.0 * x[n - 1] - x[n - 1 - i]);
    }
    let run = |v: &mut Vec<f64>| {
        // Start at rest on the first value (the step response's steady state).
        let (mut x1, mut x2, mut y1, mut y2) = (v[0], v[0], v[0], v[0]);
        for s in v.iter_mut() {
            let x0 = *s;
            let y0 = b0 * x0 + b1 * x1 + b2 * x2 - a1 * y1 - a2 * y2;
            x2 = x1;
            x1 = x0;
            y2 = y1;
            y1 = y0;
            *s = y0;
        }
    };
    run(&mut ext);
    ext.reverse();
    run(&mut ext);
    ext.reverse();
    ext[pad..pad + n].to_vec()
}

/// A keypoint trajectory cleaned for differentiation: gaps up to
/// `max_gap` frames bridged linearly, each run of present frames
/// low-passed on its own (`None` where a longer gap remains).
pub fn clean_track(track: &[Option<Point3<f64>>], fs: f64, cfg: &KinematicConfig) -> Vec<Option<Point3<f64>>> {
    let n = track.len();
    let max_gap = (cfg.max_gap_s * fs).round().max(0.0) as usize;
    let mut filled: Vec<Option<Point3<f64>>> = track.to_vec();
    let mut i = 0;
    while i < n {
        if filled[i].is_some() {
            i += 1;
            continue;
        }
        let start = i;
        while i < n && filled[i].is_none() {
            i += 1;
        }
        let len = i - start;
        if start > 0 && i < n && len <= max_gap {
            let (a, b) = (track[start - 1].unwrap_or(Point3::origin()), track[i].unwrap_or(Point3::origin()));
            for (j, slot) in filled[start..i].iter_mut().enumerate() {
                let w = (j + 1) as f64 / (len + 1) as f64;
                *slot = Some(a + (b - a) * w);
            }
        }
    }
    let mut out = vec![None; n];
    let mut k = 0;
    while k < n {
        if filled[k].is_none() {
            k += 1;
            continue;
        }
        let start = k;
        while k < n && filled[k].is_some() {
            k += 1;
        }
        let run: Vec<Point3<f64>> = filled[start..k].iter().flatten().copied().collect();
        let comp = |c: usize| lowpass(&run.iter().map(|p| p[c]).collect::<Vec<_>>(), fs, cfg.cutoff_hz);
        let (x, y, z) = (comp(0), comp(1), comp(2));
        for j in 0..run.len() {
            out[start + j] = Some(Point3::new(x[j], y[j], z[j]));
        }
    }
    out
}

/// Central-difference derivative of a sampled signal (`None` where a
/// neighbour is missing).
pub fn derivative(t: &[f64], y: &[Option<f64>]) -> Vec<Option<f64>> {
    (0..y.len())
        .map(|i| {
            if i == 0 || i + 1 >= y.len() {
                return None;
            }
            let (a, b) = (y[i - 1]?, y[i + 1]?);
            let dt = t[i + 1] - t[i - 1];
            (dt > 0.0).then(|| (b - a) / dt)
        })
        .collect()
}

/// The sub-frame time of the largest value of `y` among samples `lo..=hi`
/// (a parabola through it and its neighbours); `None` if none is present
/// or the largest lies on the window's edge (the extremum is outside it).
fn argmax_in(t: &[f64], y: &[Option<f64>], lo: usize, hi: usize) -> Option<f64> {
    let hi = hi.min(y.len().saturating_sub(1));
    let (i, yi) = (lo..=hi).filter_map(|i| y[i].map(|v| (i, v))).max_by(|a, b| a.1.total_cmp(&b.1))?;
    if i == lo || i == hi {
        return None;
    }
    let (Some(a), Some(c)) = (y[i - 1], y[i + 1]) else { return Some(t[i]) };
    let den = a - 2.0 * yi + c;
    let d = if den < 0.0 { (0.5 * (a - c) / den).clamp(-0.5, 0.5) } else { 0.0 };
    let h = if d >= 0.0 { t[i + 1] - t[i] } else { t[i] - t[i - 1] };
    Some(t[i] + d * h)
}

/// The first time in `lo..=hi` where `y` crosses `thr` going the way `up`
/// says (interpolated between the two samples).
fn first_crossing(t: &[f64], y: &[Option<f64>], lo: usize, hi: usize, thr: f64, up: bool) -> Option<f64> {
    let hi = hi.min(y.len().saturating_sub(1));
    (lo..hi).find_map(|i| {
        let (a, b) = (y[i]?, y[i + 1]?);
        let crosses = if up { a < thr && b >= thr } else { a > thr && b <= thr };
        crosses.then(|| t[i] + (thr - a) / (b - a) * (t[i + 1] - t[i]))
    })
}

/// The signals of one foot, cleaned, that the methods read.
#[derive(Debug, Clone)]
struct Foot {
    heel: Vec<Option<Point3<f64>>>,
    toe: Vec<Option<Point3<f64>>>,
    pelvis: Vec<Option<Point3<f64>>>,
}

/// Per foot, the swing peaks of the heel's height (sub-frame) and the
/// median stride between them (s).
fn swing_peaks(t: &[f64], heel_z: &[Option<f64>]) -> (Vec<usize>, f64) {
    let idx: Vec<f64> = t.to_vec();
    let peaks = super::find_peaks(&idx, heel_z, 0.3);
    let frames: Vec<usize> =
        peaks.iter().map(|&tp| t.partition_point(|&x| x < tp).min(t.len().saturating_sub(1))).collect();
    let mut d: Vec<f64> = peaks.windows(2).map(|w| w[1] - w[0]).collect();
    d.sort_by(f64::total_cmp);
    let stride = d.get(d.len() / 2).copied().unwrap_or(1.1);
    (frames, stride)
}

/// IC and TO times of one foot by one single method (not
/// [`KeypointMethod::Consensus`]), one per swing window.
fn single(
    t: &[f64],
    foot: &Foot,
    f: &Vector3<f64>,
    method: KeypointMethod,
    cfg: &KinematicConfig,
) -> (Vec<Option<f64>>, Vec<Option<f64>>) {
    let n = t.len();
    let z = |p: &[Option<Point3<f64>>]| -> Vec<Option<f64>> { p.iter().map(|q| q.map(|q| q.z)).collect() };
    let fwd =
        |p: &[Option<Point3<f64>>]| -> Vec<Option<f64>> { p.iter().map(|q| q.map(|q| q.coords.dot(f))).collect() };
    let heel_z = z(&foot.heel);
    let (peaks, stride) = swing_peaks(t, &heel_z);
    let dt = if n > 1 { (t[n - 1] - t[0]) / (n - 1) as f64 } else { 1.0 };
    let frames = |s: f64| (s / dt).round().max(1.0) as usize;
    let ic_win: Vec<(usize, usize)> = peaks.iter().map(|&p| (p, (p + frames(0.5 * stride)).min(n - 1))).collect();
    let to_win: Vec<(usize, usize)> = peaks.iter().map(|&p| (p.saturating_sub(frames(0.35 * stride)), p)).collect();
    match method {
        KeypointMethod::Zeni2008 | KeypointMethod::Consensus => {
            let rel = |a: &[Option<Point3<f64>>], sign: f64| -> Vec<Option<f64>> {
                a.iter().zip(&foot.pelvis).map(|(p, q)| Some(sign * (p.as_ref()? - q.as_ref()?).dot(f))).collect()
            };
            let heel = rel(&foot.heel, 1.0);
            let toe = rel(&foot.toe, -1.0);
            // The coordinate extremum may fall just past the height window.
            let ext = frames(0.15 * stride);
            (
                ic_win.iter().map(|&(a, b)| argmax_in(t, &heel, a, (b + ext).min(n - 1))).collect(),
                to_win.iter().map(|&(a, b)| argmax_in(t, &toe, a.saturating_sub(ext), b)).collect(),
            )
        }
        KeypointMethod::Hreljac2000 => {
            let az = derivative(t, &derivative(t, &heel_z));
            let ax = derivative(t, &derivative(t, &fwd(&foot.toe)));
            (
                ic_win.iter().map(|&(a, b)| argmax_in(t, &az, a, b)).collect(),
                to_win.iter().map(|&(a, b)| argmax_in(t, &ax, a, b)).collect(),
            )
        }
        KeypointMethod::OConnor2007 => {
            let centre: Vec<Option<f64>> =
                foot.heel.iter().zip(&foot.toe).map(|(h, o)| Some(0.5 * (h.as_ref()?.z + o.as_ref()?.z))).collect();
            let vz = derivative(t, &centre);
            let neg: Vec<Option<f64>> = vz.iter().map(|v| v.map(|v| -v)).collect();
            (
                ic_win.iter().map(|&(a, b)| argmax_in(t, &neg, a, b)).collect(),
                to_win.iter().map(|&(a, b)| argmax_in(t, &vz, a, b)).collect(),
            )
        }
        KeypointMethod::Ghoussayni2004 => {
            let heel_f = fwd(&foot.heel);
            // The ground frame's forward velocity: the heel's while it is lowest.
            let hv = derivative(t, &heel_f);
            let zs: Vec<f64> = heel_z.iter().flatten().copied().collect();
            let (zmin, zmax) = zs.iter().fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &v| (a.min(v), b.max(v)));
            let low = zmin + 0.2 * (zmax - zmin);
            let mut ground: Vec<f64> =
                hv.iter().zip(&heel_z).filter_map(|(v, z)| (z.as_ref()? <= &low).then_some((*v)?)).collect();
            ground.sort_by(f64::total_cmp);
            let g = ground.get(ground.len() / 2).copied().unwrap_or(0.0);
            let speed = |p: &[Option<Point3<f64>>]| -> Vec<Option<f64>> {
                let vf = derivative(t, &fwd(p));
                let vz = derivative(t, &z(p));
                vf.iter().zip(&vz).map(|(a, b)| Some(((*a)? - g).hypot((*b)?))).collect()
            };
            let (hs, ts) = (speed(&foot.heel), speed(&foot.toe));
            let thr = cfg.ghoussayni_speed_m_s;
            (
                ic_win.iter().map(|&(a, b)| first_crossing(t, &hs, a, b, thr, false)).collect(),
                to_win
                    .iter()
                    .map(|&(a, b)| {
                        // The last rise above the threshold before the swing peak.
                        (a..b).rev().find_map(|i| first_crossing(t, &ts, i, i + 1, thr, true))
                    })
                    .collect(),
            )
        }
    }
}

/// The methods [`KeypointMethod::Consensus`] combines (see the module docs).
pub const CONSENSUS_OF: [KeypointMethod; 2] = [KeypointMethod::Zeni2008, KeypointMethod::Ghoussayni2004];

/// The consensus of the combined methods' estimates of one event: their mean.
fn consensus(estimates: &[Option<f64>]) -> Option<f64> {
    let v: Vec<f64> = estimates.iter().flatten().copied().collect();
    (!v.is_empty()).then(|| v.iter().sum::<f64>() / v.len() as f64)
}

/// IC and TO times per foot (`[left, right]`, each sorted) by `method`.
pub fn detect(trial: &Trial, s: &Sagittal, method: KeypointMethod, cfg: &KinematicConfig) -> [(Vec<f64>, Vec<f64>); 2] {
    let t = trial.times();
    let fs = trial.fps.max(1.0);
    let f = s.forward;
    let track = |k: Keypoint| -> Vec<Option<Point3<f64>>> {
        clean_track(&trial.frames.iter().map(|fr| fr.kp(k)).collect::<Vec<_>>(), fs, cfg)
    };
    let pelvis = track(Keypoint::Pelvis);
    [Side::Left, Side::Right].map(|side| {
        let foot = Foot { heel: track(body::heel(side)), toe: track(body::toe(side)), pelvis: pelvis.clone() };
        let (ic, to) = if method == KeypointMethod::Consensus {
            let all: Vec<ContactTimes> = CONSENSUS_OF.iter().map(|&m| single(&t, &foot, &f, m, cfg)).collect();
            let w = all[0].0.len();
            let pick = |which: usize, i: usize| -> Vec<Option<f64>> {
                all.iter().map(|r| if which == 0 { r.0[i] } else { r.1[i] }).collect()
            };
            let ic = (0..w).map(|i| consensus(&pick(0, i))).collect::<Vec<_>>();
            let to = (0..w).map(|i| consensus(&pick(1, i))).collect::<Vec<_>>();
            (ic, to)
        } else {
            single(&t, &foot, &f, method, cfg)
        };
        let mut ic: Vec<f64> = ic.into_iter().flatten().collect();
        let mut to: Vec<f64> = to.into_iter().flatten().collect();
        ic.sort_by(f64::total_cmp);
        to.sort_by(f64::total_cmp);
        ic.dedup_by(|b, a| (*b - *a).abs() < 0.5 / fs);
        to.dedup_by(|b, a| (*b - *a).abs() < 0.5 / fs);
        (ic, to)
    })
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn lowpass_keeps_slow_and_removes_fast_without_lag() {
        let fs = 60.0;
        let x: Vec<f64> = (0..600).map(|i| (i as f64 / fs * 2.0 * std::f64::consts::PI).sin()).collect();
        let noisy: Vec<f64> = x.iter().enumerate().map(|(i, v)| v + 0.05 * (i as f64 * 2.7).sin()).collect();
        let y = lowpass(&noisy, fs, 6.0);
        let err = (50..550).map(|i| (y[i] - x[i]).abs()).fold(0.0, f64::max);
        assert!(err < 0.01, "{err}");
        // A 1 Hz sine passes with no lag: its zero crossings stay put.
        assert!(y[300].abs() < 0.01 && y[330].abs() < 0.01, "{} {}", y[300], y[330]);
    }

    #[test]
    fn short_gaps_are_bridged_and_long_ones_kept() {
        let fs = 100.0;
        let mut tr: Vec<Option<Point3<f64>>> = (0..200).map(|i| Some(Point3::new(i as f64 * 0.01, 0.0, 0.0))).collect();
        for s in &mut tr[50..55] {
            *s = None;
        }
        for s in &mut tr[120..150] {
            *s = None;
        }
        let c = clean_track(&tr, fs, &KinematicConfig::default());
        assert!(c[52].is_some_and(|p| (p.x - 0.52).abs() < 0.01), "{:?}", c[52]);
        assert!(c[130].is_none());
    }
}
