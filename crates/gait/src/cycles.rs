//! Gait cycles: joint angles cut from IC to the next IC of the same foot,
//! resampled at 0, 1, ..., 100 % ([`CYCLE_POINTS`] samples), with mean and SD
//! per side and the comparison with a normative band.
//!
//! A cycle is dropped when its angle series has a hole longer than
//! [`MAX_GAP_S`] (missing frames or keypoints); shorter holes are bridged
//! linearly.
//!
//! ```
//! use gaitrig_gait::cycles::{mean_sd, CYCLE_POINTS};
//! let a = vec![1.0; CYCLE_POINTS];
//! let b = vec![3.0; CYCLE_POINTS];
//! let (m, sd) = mean_sd(&[&a, &b]);
//! assert_eq!(m[50], 2.0);
//! assert!((sd[50] - 2f64.sqrt()).abs() < 1e-12); // sample SD
//! ```

use serde::Serialize;

use crate::angles::SagittalAngles;
use crate::events::Events;
use crate::normative::Normative;
use crate::{Trial, interp_gappy};
use gaitrig_core::body::{GaitEvent, Side};

/// Samples per normalised cycle (0..=100 %).
pub const CYCLE_POINTS: usize = 101;
/// Longest bridged hole in a cycle's angle series (s).
pub const MAX_GAP_S: f64 = 0.1;

/// One normalised cycle.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Cycle {
    /// The foot.
    pub side: Side,
    /// IC time (s).
    pub start: f64,
    /// Next IC time (s).
    pub end: f64,
    /// Angles at 0..=100 %, per joint (hip, knee, ankle).
    pub angles: [Vec<f64>; 3],
}

/// Mean and SD over cycles, per side.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SideStats {
    /// The foot.
    pub side: Side,
    /// Number of cycles.
    pub n: usize,
    /// Mean per joint at 0..=100 %.
    pub mean: [Vec<f64>; 3],
    /// Sample SD per joint (0 with one cycle).
    pub sd: [Vec<f64>; 3],
}

/// Mean and sample SD, sample by sample.
pub fn mean_sd(curves: &[&Vec<f64>]) -> (Vec<f64>, Vec<f64>) {
    let n = curves.len();
    let len = curves.first().map_or(0, |c| c.len());
    let mut m = vec![0.0; len];
    let mut s = vec![0.0; len];
    if n == 0 {
        return (m, s);
    }
    for i in 0..len {
        let mu = curves.iter().map(|c| c[i]).sum::<f64>() / n as f64;
        m[i] = mu;
        if n > 1 {
            s[i] = (curves.iter().map(|c| (c[i] - mu).powi(2)).sum::<f64>() / (n - 1) as f64).sqrt();
        }
    }
    (m, s)
}

/// Cuts the per-frame angles (`[left, right]`) into normalised cycles.
pub fn cut_cycles(trial: &Trial, angles: &[Vec<Option<SagittalAngles>>; 2], ev: &Events) -> Vec<Cycle> {
    let t = trial.times();
    let mut out = Vec::new();
    for (si, side) in [Side::Left, Side::Right].into_iter().enumerate() {
        let series: [Vec<Option<f64>>; 3] =
            [0, 1, 2].map(|j| angles[si].iter().map(|a| a.map(|a| a.to_array()[j])).collect());
        let ics = ev.times(side, GaitEvent::IC);
        'cycle: for w in ics.windows(2) {
            let (a, b) = (w[0], w[1]);
            // Holes: present samples inside and around [a, b] must be close together.
            let mut last: Option<f64> = None;
            for (k, &tk) in t.iter().enumerate() {
                if series[0][k].is_none() || series[1][k].is_none() || series[2][k].is_none() {
                    continue;
                }
                if let Some(l) = last
                    && tk > a
                    && l < b
                    && tk - l > MAX_GAP_S
                {
                    continue 'cycle;
                }
                last = Some(tk);
                if tk > b {
                    break;
                }
            }
            let mut curves: [Vec<f64>; 3] = Default::default();
            for p in 0..CYCLE_POINTS {
                let x = a + (b - a) * p as f64 / (CYCLE_POINTS - 1) as f64;
                for j in 0..3 {
                    match interp_gappy(&t, &series[j], x) {
                        Some(v) => curves[j].push(v),
                        None => continue 'cycle,
                    }
                }
            }
            out.push(Cycle { side, start: a, end: b, angles: curves });
        }
    }
    out
}

/// Mean and SD per side.
pub fn side_stats(cycles: &[Cycle]) -> Vec<SideStats> {
    let mut out = Vec::new();
    for side in [Side::Left, Side::Right] {
        let cs: Vec<&Cycle> = cycles.iter().filter(|c| c.side == side).collect();
        if cs.is_empty() {
            continue;
        }
        let mut mean: [Vec<f64>; 3] = Default::default();
        let mut sd: [Vec<f64>; 3] = Default::default();
        for j in 0..3 {
            let refs: Vec<&Vec<f64>> = cs.iter().map(|c| &c.angles[j]).collect();
            (mean[j], sd[j]) = mean_sd(&refs);
        }
        out.push(SideStats { side, n: cs.len(), mean, sd });
    }
    out
}

/// How a side's mean curve compares with the normative band, per joint.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct NormComparison {
    /// The foot.
    pub side: Side,
    /// The joint.
    pub joint: crate::angles::Joint,
    /// RMS difference of the means (degrees).
    pub rms_diff_deg: f64,
    /// Share of samples within mean ± 1 SD (%).
    pub within_1sd_pct: f64,
}

/// Compares the per-side means with a normative band, at the band's percentages.
pub fn compare(stats: &[SideStats], norm: &Normative) -> Vec<NormComparison> {
    let mut out = Vec::new();
    for s in stats {
        for (j, joint) in crate::angles::JOINTS.into_iter().enumerate() {
            let mut se = 0.0;
            let mut inside = 0usize;
            let mut n = 0usize;
            for &p in &norm.pct {
                let Some((m, sd)) = norm.at(j, p) else {
                    continue;
                };
                let i = (p.round() as usize).min(CYCLE_POINTS - 1);
                let v = s.mean[j][i];
                se += (v - m).powi(2);
                if (v - m).abs() <= sd {
                    inside += 1;
                }
                n += 1;
            }
            if n > 0 {
                out.push(NormComparison {
                    side: s.side,
                    joint,
                    rms_diff_deg: (se / n as f64).sqrt(),
                    within_1sd_pct: 100.0 * inside as f64 / n as f64,
                });
            }
        }
    }
    out
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use crate::events::{Event, EventMethod};
    use crate::{TrialFrame, angles::SagittalAngles};
    use proptest::prelude::*;

    proptest! {
        #[test]
        fn cycles_are_normalised_between_ics(cycle in 0.8f64..1.4, ic0 in 0.05f64..0.3, fps in 50.0f64..200.0) {
            // Knee angle = 30 sin(2 pi (t - ic0) / cycle): the same curve in every cycle.
            let n = ((ic0 + 2.0 * cycle) * fps) as usize + 3;
            let frames: Vec<TrialFrame> =
                (0..n).map(|k| TrialFrame { frame: k as u64, t: k as f64 / fps, keypoints: [None; 11] }).collect();
            let trial = Trial::new(fps, frames);
            let f = |t: f64| 30.0 * (2.0 * std::f64::consts::PI * (t - ic0) / cycle).sin();
            let series: Vec<Option<SagittalAngles>> = trial
                .frames
                .iter()
                .map(|fr| Some(SagittalAngles { hip_flexion_deg: 0.0, knee_flexion_deg: f(fr.t), ankle_dorsiflexion_deg: 0.0 }))
                .collect();
            let mut ev = Vec::new();
            for c in 0..3 {
                ev.push(Event { side: Side::Left, event: GaitEvent::IC, t: ic0 + c as f64 * cycle, frame: 0 });
            }
            let ev = Events { method: EventMethod::Footprint, events: ev };
            let cs = cut_cycles(&trial, &[series.clone(), series], &ev);
            let left: Vec<&Cycle> = cs.iter().filter(|c| c.side == Side::Left).collect();
            prop_assert_eq!(left.len(), 2);
            let dt = 1.0 / fps;
            // Linear interpolation error of the sine is at most amplitude * (w dt)^2 / 8.
            let tol = 30.0 * (2.0 * std::f64::consts::PI * dt / cycle).powi(2) / 8.0 + 1e-9;
            for c in &left {
                for (i, v) in c.angles[1].iter().enumerate() {
                    let want = 30.0 * (2.0 * std::f64::consts::PI * i as f64 / 100.0).sin();
                    prop_assert!((v - want).abs() <= tol, "{} vs {}", v, want);
                }
            }
            let st = side_stats(&cs);
            prop_assert_eq!(st[0].n, 2);
            prop_assert!(st[0].sd[1].iter().all(|s| *s < 2.0 * tol));
        }
    }

    #[test]
    fn a_long_hole_drops_the_cycle() {
        let fps = 100.0;
        let frames: Vec<TrialFrame> =
            (0..300).map(|k| TrialFrame { frame: k, t: k as f64 / fps, keypoints: [None; 11] }).collect();
        let trial = Trial::new(fps, frames);
        let a = SagittalAngles { hip_flexion_deg: 1.0, knee_flexion_deg: 2.0, ankle_dorsiflexion_deg: 3.0 };
        let mut series: Vec<Option<SagittalAngles>> = vec![Some(a); 300];
        for s in series.iter_mut().take(70).skip(50) {
            *s = None; // 0.2 s hole in the first cycle
        }
        let ev = Events {
            method: EventMethod::Footprint,
            events: [0.1, 1.1, 2.1]
                .iter()
                .map(|&t| Event { side: Side::Left, event: GaitEvent::IC, t, frame: 0 })
                .collect(),
        };
        let cs = cut_cycles(&trial, &[series, vec![None; 300]], &ev);
        assert_eq!(cs.len(), 1);
        assert!((cs[0].start - 1.1).abs() < 1e-12);
    }
}
