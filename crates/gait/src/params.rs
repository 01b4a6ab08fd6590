//! Spatio-temporal gait parameters.
//!
//! Definitions (IC and TO from [`crate::events`]; a *step* ends with the
//! IC of its side and starts at the previous IC of the other side):
//! - stride time: IC to the next IC of the same foot; step time: IC to the
//!   next IC of the other foot; cadence = 60 / mean step time (steps/min);
//! - stance % = (TO - IC) / stride time; swing % = 100 - stance %;
//!   double support % = (IC..other foot's TO + CIC..TO) / stride time;
//! - step length = `(heel_s(t2) - heel_o(t1))·f + v (t2 - t1)` and stride
//!   length = `(heel_s(t2) - heel_s(t1))·f + v (t2 - t1)`, with `v` the
//!   treadmill belt speed (0 overground): the distance between the heels at
//!   their own ICs, plus how far the belt carried the ground in between. When
//!   the belt speed is not given and the pelvis does not travel (a treadmill),
//!   it is estimated as the median backward speed of the heel in mid stance;
//! - step width: the mediolateral distance between the heels at successive ICs;
//! - symmetry index SI = 200 (L - R) / (L + R) % (Robinson et al. 1987), signed:
//!   positive when the left value is larger.
//!
//! ```
//! use gaitrig_gait::params::{symmetry_index, Stat};
//! assert!((symmetry_index(1.1, 0.9).unwrap() - 20.0).abs() < 1e-9);
//! let s = Stat::of(&[1.0, 2.0, 3.0]).unwrap();
//! assert_eq!((s.mean, s.sd, s.n), (2.0, 1.0, 3));
//! ```

use serde::Serialize;

use crate::angles::Sagittal;
use crate::events::Events;
use crate::{Trial, interp_gappy};
use gaitrig_core::body::{self, GaitEvent, Keypoint, Side};

/// Mean, sample SD and count.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Stat {
    /// Mean.
    pub mean: f64,
    /// Sample SD (0 for one value).
    pub sd: f64,
    /// Number of values.
    pub n: usize,
}

impl Stat {
    /// Statistics of the values; `None` when empty.
    pub fn of(v: &[f64]) -> Option<Stat> {
        if v.is_empty() {
            return None;
        }
        let n = v.len();
        let mean = v.iter().sum::<f64>() / n as f64;
        let sd = if n > 1 { (v.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / (n - 1) as f64).sqrt() } else { 0.0 };
        Some(Stat { mean, sd, n })
    }
}

/// Left/right pair.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct PerSide {
    /// Left foot.
    pub left: Option<Stat>,
    /// Right foot.
    pub right: Option<Stat>,
    /// Both feet together.
    pub both: Option<Stat>,
    /// Symmetry index (%).
    pub symmetry_index_pct: Option<f64>,
}

impl PerSide {
    fn from(l: &[f64], r: &[f64]) -> PerSide {
        let (left, right) = (Stat::of(l), Stat::of(r));
        let all: Vec<f64> = l.iter().chain(r).copied().collect();
        PerSide {
            left,
            right,
            both: Stat::of(&all),
            symmetry_index_pct: match (left, right) {
                (Some(a), Some(b)) => symmetry_index(a.mean, b.mean),
                _ => None,
            },
        }
    }
}

/// Where the belt speed came from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum BeltSource {
    /// Given by the user (`--belt-speed`).
    Given,
    /// Estimated from the stance feet (treadmill detected).
    EstimatedFromStanceFeet,
    /// Overground (the pelvis travels): zero.
    Overground,
}

/// The spatio-temporal parameters of a trial.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Params {
    /// Steps per minute.
    pub cadence_steps_per_min: Option<f64>,
    /// Stride time (s).
    pub stride_time_s: PerSide,
    /// Step time (s), by the side whose IC ends the step.
    pub step_time_s: PerSide,
    /// Stance (% of stride).
    pub stance_pct: PerSide,
    /// Swing (% of stride).
    pub swing_pct: PerSide,
    /// Double support (% of stride).
    pub double_support_pct: PerSide,
    /// Step length (m).
    pub step_length_m: PerSide,
    /// Stride length (m).
    pub stride_length_m: PerSide,
    /// Step width (m).
    pub step_width_m: Option<Stat>,
    /// Walking speed = mean stride length / mean stride time (m/s).
    pub speed_m_s: Option<f64>,
    /// Belt speed used (m/s).
    pub belt_speed_m_s: f64,
    /// Its source.
    pub belt_speed_source: BeltSource,
}

/// Robinson's symmetry index, 200 (l - r) / (l + r); `None` when l + r = 0.
pub fn symmetry_index(l: f64, r: f64) -> Option<f64> {
    let s = l + r;
    (s.abs() > 1e-12).then(|| 200.0 * (l - r) / s)
}

/// Estimates the belt speed as the median backward heel speed between FF and
/// HR (or the middle half of IC..TO when those are missing).
pub fn estimate_belt_speed(trial: &Trial, ev: &Events, s: &Sagittal) -> Option<f64> {
    let t = trial.times();
    let mut speeds = Vec::new();
    for side in [Side::Left, Side::Right] {
        let x: Vec<Option<f64>> =
            trial.frames.iter().map(|f| f.kp(body::heel(side)).map(|p| p.coords.dot(&s.forward))).collect();
        for ic in ev.times(side, GaitEvent::IC) {
            let Some(to) = ev.times(side, GaitEvent::TO).into_iter().find(|&v| v > ic) else {
                continue;
            };
            let ff = ev.times(side, GaitEvent::FF).into_iter().find(|&v| v > ic && v < to);
            let hr = ev.times(side, GaitEvent::HR).into_iter().find(|&v| v > ic && v < to);
            let (a, b) = match (ff, hr) {
                (Some(a), Some(b)) if b > a => (a, b),
                _ => (ic + 0.25 * (to - ic), ic + 0.75 * (to - ic)),
            };
            for k in 1..t.len() {
                if t[k - 1] >= a
                    && t[k] <= b
                    && let (Some(x0), Some(x1)) = (x[k - 1], x[k])
                {
                    speeds.push(-(x1 - x0) / (t[k] - t[k - 1]));
                }
            }
        }
    }
    if speeds.is_empty() {
        return None;
    }
    speeds.sort_by(f64::total_cmp);
    Some(speeds[speeds.len() / 2])
}

/// Computes the parameters. `belt_speed`: the treadmill belt speed if known.
pub fn compute(trial: &Trial, ev: &Events, s: &Sagittal, belt_speed: Option<f64>) -> Params {
    let t = trial.times();
    let f = s.forward;
    let lat = s.left();
    // Belt speed.
    let pel: Vec<f64> =
        trial.frames.iter().filter_map(|fr| fr.kp(Keypoint::Pelvis).map(|p| p.coords.dot(&f))).collect();
    let travel = match (pel.first(), pel.last()) {
        (Some(a), Some(b)) => (b - a).abs(),
        _ => 0.0,
    };
    let dur = trial.duration().max(1e-9);
    let (v, source) = match belt_speed {
        Some(v) => (v, BeltSource::Given),
        None if travel / dur < 0.2 => match estimate_belt_speed(trial, ev, s) {
            Some(v) => (v, BeltSource::EstimatedFromStanceFeet),
            None => (0.0, BeltSource::Overground),
        },
        None => (0.0, BeltSource::Overground),
    };
    let heel_at = |side: Side, x: f64| -> Option<nalgebra::Vector3<f64>> {
        let k = body::heel(side);
        let c = |j: usize| -> Vec<Option<f64>> { trial.frames.iter().map(|fr| fr.kp(k).map(|p| p[j])).collect() };
        Some(nalgebra::Vector3::new(
            interp_gappy(&t, &c(0), x)?,
            interp_gappy(&t, &c(1), x)?,
            interp_gappy(&t, &c(2), x)?,
        ))
    };

    let mut stride_t = [Vec::new(), Vec::new()];
    let mut stride_l = [Vec::new(), Vec::new()];
    let mut stance = [Vec::new(), Vec::new()];
    let mut swing = [Vec::new(), Vec::new()];
    let mut dsup = [Vec::new(), Vec::new()];
    for (si, side) in [Side::Left, Side::Right].into_iter().enumerate() {
        let ics = ev.times(side, GaitEvent::IC);
        let tos = ev.times(side, GaitEvent::TO);
        let o_tos = ev.times(side.other(), GaitEvent::TO);
        let o_ics = ev.times(side.other(), GaitEvent::IC);
        for w in ics.windows(2) {
            let (a, b) = (w[0], w[1]);
            let st = b - a;
            stride_t[si].push(st);
            if let (Some(p), Some(q)) = (heel_at(side, a), heel_at(side, b)) {
                stride_l[si].push((q - p).dot(&f) + v * st);
            }
            let Some(to) = tos.iter().copied().find(|&x| x > a && x < b) else {
                continue;
            };
            stance[si].push(100.0 * (to - a) / st);
            swing[si].push(100.0 * (b - to) / st);
            let o_to = o_tos.iter().copied().find(|&x| x > a && x < to);
            let o_ic = o_ics.iter().copied().find(|&x| x > a && x < to);
            if let (Some(ot), Some(oi)) = (o_to, o_ic)
                && ot < oi
            {
                dsup[si].push(100.0 * ((ot - a) + (to - oi)) / st);
            }
        }
    }
    // Steps.
    let mut all_ic: Vec<(f64, Side)> = [Side::Left, Side::Right]
        .into_iter()
        .flat_map(|s| ev.times(s, GaitEvent::IC).into_iter().map(move |t| (t, s)))
        .collect();
    all_ic.sort_by(|a, b| a.0.total_cmp(&b.0));
    let mut step_t = [Vec::new(), Vec::new()];
    let mut step_l = [Vec::new(), Vec::new()];
    let mut width = Vec::new();
    for w in all_ic.windows(2) {
        let ((t1, s1), (t2, s2)) = (w[0], w[1]);
        if s1 == s2 {
            continue; // a missed IC of the other foot: not a step
        }
        let si = if s2 == Side::Left { 0 } else { 1 };
        step_t[si].push(t2 - t1);
        if let (Some(p), Some(q)) = (heel_at(s1, t1), heel_at(s2, t2)) {
            step_l[si].push((q - p).dot(&f) + v * (t2 - t1));
            width.push((q - p).dot(&lat).abs());
        }
    }
    let step_time = PerSide::from(&step_t[0], &step_t[1]);
    let stride_time = PerSide::from(&stride_t[0], &stride_t[1]);
    let stride_length = PerSide::from(&stride_l[0], &stride_l[1]);
    Params {
        cadence_steps_per_min: step_time.both.map(|s| 60.0 / s.mean),
        speed_m_s: match (stride_length.both, stride_time.both) {
            (Some(l), Some(t)) if t.mean > 0.0 => Some(l.mean / t.mean),
            _ => None,
        },
        stride_time_s: stride_time,
        step_time_s: step_time,
        stance_pct: PerSide::from(&stance[0], &stance[1]),
        swing_pct: PerSide::from(&swing[0], &swing[1]),
        double_support_pct: PerSide::from(&dsup[0], &dsup[1]),
        step_length_m: PerSide::from(&step_l[0], &step_l[1]),
        stride_length_m: stride_length,
        step_width_m: Stat::of(&width),
        belt_speed_m_s: v,
        belt_speed_source: source,
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use crate::events::{Event, EventMethod};
    use crate::{Keypoints, TrialFrame};
    use nalgebra::Point3;
    use proptest::prelude::*;

    /// An ideal treadmill gait: each heel rests on the belt (moving back at v)
    /// from its IC to its TO and swings forward in between; right IC at 0,
    /// left IC at half a cycle; heels at y = +-w/2.
    fn ideal(v: f64, cycle: f64, stance: f64, w: f64, fps: f64) -> (Trial, Events) {
        let step = v * cycle / 2.0; // step length on the belt
        let heel_x = |t: f64, phase0: f64| {
            let p = ((t / cycle - phase0).rem_euclid(1.0)) * cycle;
            let ts = stance * cycle;
            if p < ts {
                step - v * p // lands ahead (x = step) and is carried back
            } else {
                let s = (p - ts) / (cycle - ts);
                let back = step - v * ts;
                back + (step - back) * s
            }
        };
        let n = (4.0 * cycle * fps) as usize;
        let frames: Vec<TrialFrame> = (0..n)
            .map(|k| {
                let t = k as f64 / fps;
                let mut kp: Keypoints = [None; 11];
                kp[Keypoint::Pelvis.index()] = Some(Point3::new(step / 2.0, 0.0, 0.9));
                kp[Keypoint::RHeel.index()] = Some(Point3::new(heel_x(t, 0.0), -w / 2.0, 0.0));
                kp[Keypoint::LHeel.index()] = Some(Point3::new(heel_x(t, 0.5), w / 2.0, 0.0));
                TrialFrame { frame: k as u64, t, keypoints: kp }
            })
            .collect();
        let trial = Trial::new(fps, frames);
        let mut ev = Vec::new();
        for c in 0..4 {
            for (side, off) in [(Side::Right, 0.0), (Side::Left, 0.5)] {
                let ic = (c as f64 + off) * cycle;
                for (e, t) in [(GaitEvent::IC, ic), (GaitEvent::TO, ic + stance * cycle)] {
                    if t < trial.duration() {
                        ev.push(Event { side, event: e, t, frame: 0 });
                    }
                }
            }
        }
        ev.sort_by(|a, b| a.t.total_cmp(&b.t));
        (trial, Events { method: EventMethod::Footprint, events: ev })
    }

    proptest! {
        #[test]
        fn ideal_treadmill_gait(v in 0.6f64..1.8, cycle in 0.9f64..1.4, stance in 0.55f64..0.68, w in 0.05f64..0.25) {
            // ICs on frames: a heel's track has a kink there, which linear
            // interpolation between frames would round off.
            let cycle = (cycle * 50.0).round() / 50.0;
            let (trial, ev) = ideal(v, cycle, stance, w, 100.0);
            let s = Sagittal::default();
            let p = compute(&trial, &ev, &s, Some(v));
            prop_assert!((p.cadence_steps_per_min.unwrap() - 120.0 / cycle).abs() < 1e-9);
            prop_assert!((p.stride_time_s.both.unwrap().mean - cycle).abs() < 1e-9);
            prop_assert!((p.stance_pct.both.unwrap().mean - 100.0 * stance).abs() < 1e-6);
            prop_assert!((p.swing_pct.both.unwrap().mean - 100.0 * (1.0 - stance)).abs() < 1e-6);
            // Two double supports of (stance - 0.5) cycles each.
            prop_assert!((p.double_support_pct.both.unwrap().mean - 200.0 * (stance - 0.5)).abs() < 1e-6);
            let step = v * cycle / 2.0;
            prop_assert!((p.step_length_m.both.unwrap().mean - step).abs() < 1e-3);
            prop_assert!((p.stride_length_m.both.unwrap().mean - 2.0 * step).abs() < 1e-3);
            prop_assert!((p.step_width_m.unwrap().mean - w).abs() < 1e-9);
            prop_assert!((p.speed_m_s.unwrap() - v).abs() < 1e-3);
            prop_assert!(p.step_time_s.symmetry_index_pct.unwrap().abs() < 1e-6);
            // Without the belt speed: a treadmill, estimated from the stance heels.
            let q = compute(&trial, &ev, &s, None);
            prop_assert_eq!(q.belt_speed_source, BeltSource::EstimatedFromStanceFeet);
            prop_assert!((q.belt_speed_m_s - v).abs() < 1e-6);
        }
    }
}
