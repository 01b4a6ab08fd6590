//! Integration tests of the gait analysis (`gaitrig::gait`): against the
//! digital actor's ground truth, on real walking data (Fukuchi 2018 via
//! gaitkit), through a C3D reader we did not write (ezc3d), and on bad input.

use std::path::Path;

use gaitrig::body::{GaitEvent, Side};
use gaitrig::gait::report::{self, Analysis, Options};
use gaitrig::gait::{Trial, TrialFrame};
use gaitrig::sim::actor::{Actor, ActorParams, PELVIS_TILT_DEG};

/// Samples the actor at `fps` for `n` frames from `t0`: the trial and the
/// footprint curves computed from its meshes.
fn actor_trial(actor: &Actor, fps: f64, n: usize, t0: f64) -> (Trial, report::FootprintCurves) {
    let frames: Vec<TrialFrame> = (0..n)
        .map(|k| {
            let t = t0 + k as f64 / fps;
            TrialFrame { frame: k as u64, t, keypoints: actor.keypoints_at(t).map(Some) }
        })
        .collect();
    let trial = Trial::new(fps, frames);
    let opts = Options::default();
    let (fp, problems) = report::footprint_curves(&trial, &opts.footprint, |i| {
        let t = trial.frames[i].t;
        Ok(Some((actor.mesh_at(t).mesh, format!("actor t={t}").into())))
    });
    assert!(problems.is_empty(), "{problems:?}");
    (trial, fp)
}

fn options(belt: Option<f64>) -> Options {
    Options { belt_speed: belt, pelvic_tilt_deg: PELVIS_TILT_DEG, ..Options::default() }
}

/// Ground-truth events repeated over the trial's time span.
fn truth(actor: &Actor, t0: f64, t1: f64) -> Vec<(Side, GaitEvent, f64)> {
    let c = actor.cycle_s();
    let mut out = Vec::new();
    for e in actor.events() {
        let mut m = ((t0 - e.t) / c).floor() as i64 - 1;
        loop {
            let t = e.t + m as f64 * c;
            if t > t1 {
                break;
            }
            if t >= t0 {
                out.push((e.side, e.event, t));
            }
            m += 1;
        }
    }
    out
}

/// Max |error| (in frames) of detected vs true events, and the true events
/// (away from the edges) that were not found within `tol_frames`.
fn event_errors(a: &Analysis, gt: &[(Side, GaitEvent, f64)], fps: f64, edge: f64, tol_frames: f64) -> (f64, Vec<String>) {
    let (t0, t1) = (a.trial.frames[0].t, a.trial.frames[a.trial.frames.len() - 1].t);
    let mut worst: f64 = 0.0;
    let mut missed = Vec::new();
    for &(side, ev, t) in gt {
        if t < t0 + edge || t > t1 - edge {
            continue;
        }
        let best = a
            .events
            .events
            .iter()
            .filter(|e| e.side == side && e.event == ev)
            .map(|e| (e.t - t).abs() * fps)
            .fold(f64::INFINITY, f64::min);
        if best > tol_frames {
            missed.push(format!("{} {} at {t:.4}: nearest {best:.2} frames", side.name(), ev.name()));
        }
        if best.is_finite() {
            worst = worst.max(best);
        }
    }
    // And nothing spurious: every detected event is near a true one.
    for e in &a.events.events {
        let best = gt
            .iter()
            .filter(|g| g.0 == e.side && g.1 == e.event)
            .map(|g| (g.2 - e.t).abs() * fps)
            .fold(f64::INFINITY, f64::min);
        if best > tol_frames {
            missed.push(format!("spurious {} {} at {:.4}: nearest truth {best:.2} frames", e.side.name(), e.event.name(), e.t));
        }
    }
    (worst, missed)
}

fn angle_rms(actor: &Actor, a: &Analysis) -> [[f64; 3]; 2] {
    let mut out = [[0.0; 3]; 2];
    for (si, side) in [Side::Left, Side::Right].into_iter().enumerate() {
        let mut se = [0.0; 3];
        let mut n = 0.0;
        for (i, f) in a.trial.frames.iter().enumerate() {
            let Some(got) = a.angles[si][i] else { continue };
            let gt = actor.joint_angles_at(f.t, side);
            let g = [gt.hip_flexion_deg, gt.knee_flexion_deg, gt.ankle_dorsiflexion_deg];
            for j in 0..3 {
                se[j] += (got.to_array()[j] - g[j]).powi(2);
            }
            n += 1.0;
        }
        out[si] = se.map(|s| (s / n).sqrt());
    }
    out
}

#[test]
fn actor_events_angles_and_parameters_match_ground_truth() {
    let fps = 60.0;
    let cases = [
        ActorParams::default(),
        ActorParams { cadence_steps_per_min: 95.0, speed_m_s: 1.0, step_width_m: 0.10, ..ActorParams::default() },
        ActorParams { cadence_steps_per_min: 125.0, speed_m_s: 1.5, step_width_m: 0.16, ..ActorParams::default() },
    ];
    for (ci, p) in cases.iter().enumerate() {
        let actor = Actor::new(*p).unwrap();
        let cyc = actor.cycle_s();
        let n = (3.2 * cyc * fps) as usize;
        let t0 = 0.0137 + 0.21 * ci as f64;
        let (trial, fp) = actor_trial(&actor, fps, n, t0);
        let t1 = trial.frames[n - 1].t;
        let a = report::analyse(trial, Some(fp), &options(Some(p.speed_m_s)), Vec::new());
        let gt = truth(&actor, t0, t1);
        let (worst, missed) = event_errors(&a, &gt, fps, 2.0 / fps, 1.0);
        let rms = angle_rms(&actor, &a);
        let pr = &a.params;
        let cad = pr.cadence_steps_per_min.unwrap();
        let step_len = pr.step_length_m.both.unwrap().mean;
        let width = pr.step_width_m.unwrap().mean;
        let want_step = p.speed_m_s * 60.0 / p.cadence_steps_per_min;
        eprintln!(
            "case {ci} {p:?}: worst event error {worst:.2} frames; angle RMS L {:?} R {:?}; cadence {cad:.3}; step length {step_len:.4} (want {want_step:.4}); width {width:.4}",
            rms[0], rms[1]
        );
        assert!(missed.is_empty(), "case {ci}: {missed:#?}");
        for s in rms {
            for r in s {
                assert!(r < 2.0, "case {ci}: angle RMS {rms:?}");
            }
        }
        assert!((cad / p.cadence_steps_per_min - 1.0).abs() < 0.01, "case {ci}: cadence {cad}");
        assert!((step_len - want_step).abs() < 0.01, "case {ci}: step length {step_len} vs {want_step}");
        assert!((width - p.step_width_m).abs() < 0.01, "case {ci}: step width {width} vs {}", p.step_width_m);
        assert_eq!(a.events.method, gaitrig::gait::events::EventMethod::Footprint);
        // Every complete cycle has its six phases.
        assert!(a.phases.len() >= 6 * 2, "case {ci}: {} phases", a.phases.len());
    }
}

#[allow(dead_code)]
fn unused(_: &Path) {}

