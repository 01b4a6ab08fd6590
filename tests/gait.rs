#![allow(clippy::unwrap_used)]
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
fn event_errors(
    a: &Analysis,
    gt: &[(Side, GaitEvent, f64)],
    fps: f64,
    edge: f64,
    tol_frames: f64,
) -> (f64, Vec<String>) {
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
            missed.push(format!(
                "spurious {} {} at {:.4}: nearest truth {best:.2} frames",
                e.side.name(),
                e.event.name(),
                e.t
            ));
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

fn data(name: &str) -> std::path::PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/gait").join(name)
}

/// Keypoints-only (Zeni 2008) on real overground walking we did not make:
/// Fukuchi et al. 2018 (CC BY 4.0) as shipped in gaitkit 1.5.0 (MIT), 150 Hz,
/// mm, y up. The annotations are imperfect (see the assertions).
#[test]
fn fukuchi_keypoints_only_heel_strikes_match_annotations() {
    use gaitrig::gait::input::{Axis, Convention, Units, read_keypoints_csv};
    let conv = Convention { up: Axis::Y, forward: None, units: Some(Units::Mm), fps: None };
    let loaded = read_keypoints_csv(&data("fukuchi_healthy_keypoints.csv"), &conv).unwrap();
    assert!((loaded.trial.fps - 150.0).abs() < 1e-3, "{}", loaded.trial.fps);
    let ann: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(data("fukuchi_healthy_annotations.json")).unwrap()).unwrap();
    let trial = loaded.trial.clone();
    let a = report::analyse(loaded.trial, None, &Options::default(), loaded.problems);
    assert_eq!(a.events.method, gaitrig::gait::events::EventMethod::KeypointConsensus);
    let fps = 150.0;
    let frames =
        |v: &serde_json::Value| -> Vec<f64> { v.as_array().unwrap().iter().map(|v| v.as_f64().unwrap()).collect() };
    let mut errors_ms = Vec::new();
    for (side, key) in [(Side::Left, "left"), (Side::Right, "right")] {
        let ic: Vec<f64> = a.events.times(side, GaitEvent::IC).iter().map(|t| t * fps).collect();
        let to: Vec<f64> = a.events.times(side, GaitEvent::TO).iter().map(|t| t * fps).collect();
        // Near-duplicate heel strikes (within 0.15 s of the previous one) are one strike.
        let mut hs = frames(&ann["hs_frames"][key]);
        hs.sort_by(f64::total_cmp);
        hs.dedup_by(|b, a| *b - *a < 0.15 * fps);
        for h in hs {
            if h < 0.1 * fps {
                continue; // the coordinate peak lies before the first frame: not detectable
            }
            let e = ic.iter().map(|d| (d - h).abs()).fold(f64::INFINITY, f64::min) / fps * 1e3;
            eprintln!("{key} heel strike annotated at frame {h}: error {e:.1} ms");
            errors_ms.push(e);
        }
        // Annotated right toe-offs fall in mid stance: inside a detected stance,
        // with heel and toe both on the floor (within 30 mm of their lowest).
        if side == Side::Right {
            for t_off in frames(&ann["to_frames"][key]) {
                let inside = ic.iter().any(|&i| i < t_off && to.iter().any(|&o| o > t_off && o - i < 1.2 * fps));
                assert!(inside, "annotated right TO {t_off} not inside a detected right stance");
                let k = t_off as usize;
                let low = |kp: gaitrig::body::Keypoint| {
                    let z: Vec<f64> = trial.frames.iter().filter_map(|f| f.kp(kp).map(|p| p.z)).collect();
                    let min = z.iter().copied().fold(f64::INFINITY, f64::min);
                    trial.frames[k].kp(kp).unwrap().z - min
                };
                assert!(
                    low(gaitrig::body::Keypoint::RHeel) < 0.03 && low(gaitrig::body::Keypoint::RToe) < 0.03,
                    "right TO {t_off}"
                );
            }
        }
        // Our toe-offs are where the toe leaves the floor: it rises over the next 5 frames.
        for &o in &to {
            let k = o.round() as usize;
            if k < 5 || k + 5 >= trial.frames.len() {
                continue;
            }
            let z = |k: usize| trial.frames[k].kp(gaitrig::body::toe(side)).unwrap().z;
            assert!(z(k + 5) - z(k.saturating_sub(5)) > 0.01, "{key} TO at frame {o}: toe does not rise");
        }
    }
    let mean = errors_ms.iter().sum::<f64>() / errors_ms.len() as f64;
    let max = errors_ms.iter().copied().fold(0.0, f64::max);
    eprintln!("Fukuchi heel strikes: n = {}, mean error {mean:.1} ms, max {max:.1} ms", errors_ms.len());
    assert!(errors_ms.len() >= 4, "{errors_ms:?}");
    assert!(mean < 50.0 && max < 120.0, "{errors_ms:?}");
    assert!(errors_ms.iter().filter(|&&e| e < 30.0).count() >= 3, "{errors_ms:?}");
    // Cadence from our events (the file's own 137.6 counts the near-duplicate strike).
    let cad = a.params.cadence_steps_per_min.unwrap();
    eprintln!("cadence {cad:.1} steps/min");
    assert!((100.0..120.0).contains(&cad), "{cad}");
}

/// Runs python3 with `code`; `None` (and a message) when python3 or `module` is missing.
fn python(module: &str, code: &str, arg: &Path) -> Option<String> {
    let probe = std::process::Command::new("python3").args(["-c", &format!("import {module}")]).output();
    match probe {
        Ok(o) if o.status.success() => {}
        _ => {
            eprintln!("SKIPPED: python3 module {module} is not installed (pip install {module})");
            return None;
        }
    }
    let out = std::process::Command::new("python3").args(["-c", code]).arg(arg).output().unwrap();
    assert!(out.status.success(), "python failed: {}", String::from_utf8_lossy(&out.stderr));
    Some(String::from_utf8(out.stdout).unwrap())
}

const EZC3D_DUMP: &str = r#"
import ezc3d, json, sys
c = ezc3d.c3d(sys.argv[1])
p = c['parameters']
labels = p['POINT']['LABELS']['value']
pts = c['data']['points']
out = {
  'labels': labels,
  'rate': float(p['POINT']['RATE']['value'][0]),
  'frames': int(pts.shape[2]),
  'units': p['POINT']['UNITS']['value'][0],
  'angles': p['POINT']['ANGLES']['value'],
  'angle_units': p['POINT']['ANGLE_UNITS']['value'][0],
  'lknee_x': [None if v != v else float(v) for v in pts[0, labels.index('LKneeAngles'), :]],
  'rheel_z': [None if v != v else float(v) for v in pts[2, labels.index('r_heel'), :]],
  'ev_labels': p['EVENT']['LABELS']['value'],
  'ev_contexts': p['EVENT']['CONTEXTS']['value'],
  'ev_times': [float(t) for t in p['EVENT']['TIMES']['value'][1]],
  'ev_minutes': [float(t) for t in p['EVENT']['TIMES']['value'][0]],
}
print(json.dumps(out))
"#;

/// The C3D opens in ezc3d (a reader we did not write) with the right labels,
/// rates, angles and events.
#[test]
fn c3d_opens_in_ezc3d_with_labels_rates_angles_and_events() {
    let actor = Actor::new(ActorParams::default()).unwrap();
    let fps = 60.0;
    let (trial, fp) = actor_trial(&actor, fps, (2.3 * actor.cycle_s() * fps) as usize, 0.05);
    let a = report::analyse(trial, Some(fp), &options(Some(1.2)), Vec::new());
    let dir = tempfile::tempdir().unwrap();
    let written =
        report::write_all(&a, report::Sources { keypoints: "actor".as_ref(), meshes: None }, dir.path()).unwrap();
    for f in [
        "gait.json",
        "footprint.csv",
        "angles.csv",
        "cycles.csv",
        "footprint.svg",
        "footprint.png",
        "angles.svg",
        "angles.png",
        "gait.c3d",
        "angles.mot",
    ] {
        assert!(written.contains(&dir.path().join(f)), "{f} not written");
        assert!(std::fs::metadata(dir.path().join(f)).unwrap().len() > 100, "{f} is tiny");
    }
    // GAIT_TEST_OUT=<dir> keeps a copy of the report for a look.
    if let Ok(keep) = std::env::var("GAIT_TEST_OUT") {
        std::fs::create_dir_all(&keep).unwrap();
        for f in &written {
            std::fs::copy(f, Path::new(&keep).join(f.file_name().unwrap())).unwrap();
        }
    }
    let Some(out) = python("ezc3d", EZC3D_DUMP, &dir.path().join("gait.c3d")) else {
        return;
    };
    let v: serde_json::Value = serde_json::from_str(&out).unwrap();
    let labels: Vec<&str> = v["labels"].as_array().unwrap().iter().map(|s| s.as_str().unwrap()).collect();
    for k in gaitrig::body::Keypoint::ALL {
        assert!(labels.contains(&k.name()), "{labels:?}");
    }
    let angles: Vec<&str> = v["angles"].as_array().unwrap().iter().map(|s| s.as_str().unwrap()).collect();
    assert_eq!(angles, ["LHipAngles", "LKneeAngles", "LAnkleAngles", "RHipAngles", "RKneeAngles", "RAnkleAngles"]);
    assert_eq!(v["rate"].as_f64().unwrap(), 60.0);
    assert_eq!(v["frames"].as_u64().unwrap() as usize, a.trial.frames.len());
    assert_eq!(v["units"], "mm");
    assert_eq!(v["angle_units"], "deg");
    for (i, x) in v["lknee_x"].as_array().unwrap().iter().enumerate() {
        let want = a.angles[0][i].unwrap().knee_flexion_deg;
        assert!((x.as_f64().unwrap() - want).abs() < 1e-3, "frame {i}: {x} vs {want}");
    }
    for (i, z) in v["rheel_z"].as_array().unwrap().iter().enumerate() {
        let want = a.trial.frames[i].kp(gaitrig::body::Keypoint::RHeel).unwrap().z * 1e3;
        assert!((z.as_f64().unwrap() - want).abs() < 1e-2);
    }
    // Events: Foot Strike = IC, Foot Off = TO, contexts Left/Right, times from the first frame.
    let want: Vec<(&str, &str, f64)> = a
        .events
        .events
        .iter()
        .filter_map(|e| {
            let l = match e.event {
                GaitEvent::IC => "Foot Strike",
                GaitEvent::TO => "Foot Off",
                _ => return None,
            };
            Some((l, if e.side == Side::Left { "Left" } else { "Right" }, e.t - a.trial.frames[0].t))
        })
        .collect();
    assert!(want.len() >= 6, "{want:?}");
    let labels = v["ev_labels"].as_array().unwrap();
    let contexts = v["ev_contexts"].as_array().unwrap();
    let times = v["ev_times"].as_array().unwrap();
    assert_eq!(labels.len(), want.len());
    for (k, (l, c, t)) in want.iter().enumerate() {
        assert_eq!(labels[k].as_str().unwrap(), *l);
        assert_eq!(contexts[k].as_str().unwrap(), *c);
        let got = times[k].as_f64().unwrap() + 60.0 * v["ev_minutes"][k].as_f64().unwrap();
        assert!((got - t).abs() < 1e-4, "event {k}: {got} vs {t}");
    }
}

/// Writes the actor as a mesh directory (PLY per frame) and a keypoint CSV
/// (PLY and OBJ) with damage: frames 40-41 missing, frame 60's mesh without the left foot,
/// a NaN knee at frame 70, rows of frames 80-85 out of order, frame 90's mesh
/// unreadable. Returns the directory, the CSV path and the frame times.
fn write_damaged_actor(
    dir: &Path,
    actor: &Actor,
    fps: f64,
    n: usize,
    t0: f64,
) -> (std::path::PathBuf, std::path::PathBuf) {
    use gaitrig::sim::actor::BodyPart;
    let meshes = dir.join("meshes");
    std::fs::create_dir_all(&meshes).unwrap();
    let mut rows: Vec<(u64, String)> = Vec::new();
    for k in 0..n as u64 {
        if k == 40 || k == 41 {
            continue;
        }
        let t = t0 + k as f64 / fps;
        let kp = actor.keypoints_at(t);
        for key in gaitrig::body::Keypoint::ALL {
            let p = kp[key.index()];
            let x = if k == 70 && key == gaitrig::body::Keypoint::LKnee { f64::NAN } else { p.x };
            rows.push((k, format!("{k},{t:.9},{},{x:.9},{:.9},{:.9}", key.name(), p.y, p.z)));
        }
        // Mostly OBJ (faster to read), every tenth frame PLY: both formats in one sequence.
        let ext = if k % 10 == 0 { "ply" } else { "obj" };
        let path = meshes.join(format!("frame_{k:05}.{ext}"));
        if k == 90 {
            std::fs::write(&path, b"ply\nformat nonsense\n").unwrap();
            continue;
        }
        let am = actor.mesh_at(t);
        let mut mesh = am.mesh;
        if k == 60 {
            // Drop the left foot: its vertices and every triangle touching them.
            let keep: Vec<bool> = am.parts.iter().map(|p| *p != BodyPart::Foot(Side::Left)).collect();
            let mut map = vec![u32::MAX; keep.len()];
            let mut verts = Vec::new();
            for (i, v) in mesh.vertices.iter().enumerate() {
                if keep[i] {
                    map[i] = verts.len() as u32;
                    verts.push(*v);
                }
            }
            let tris = mesh
                .triangles
                .iter()
                .filter(|t| t.iter().all(|&i| keep[i as usize]))
                .map(|t| t.map(|i| map[i as usize]))
                .collect();
            mesh = gaitrig::mesh::Mesh::new(verts, tris).unwrap();
        }
        if ext == "ply" {
            gaitrig::mesh::io::write_ply(&path, &mesh).unwrap();
        } else {
            gaitrig::mesh::io::write_obj(&path, &mesh).unwrap();
        }
    }
    // Frames 80..=85 written in reverse order.
    let (mut head, mut rest): (Vec<_>, Vec<_>) = rows.into_iter().partition(|r| r.0 < 80);
    let (mut mid, tail): (Vec<_>, Vec<_>) = rest.drain(..).partition(|r| r.0 <= 85);
    mid.sort_by_key(|r| std::cmp::Reverse(r.0));
    head.extend(mid);
    head.extend(tail);
    let csv = dir.join("keypoints.csv");
    let mut text = String::from("frame,time_s,name,x,y,z\n");
    for (_, r) in head {
        text.push_str(&r);
        text.push('\n');
    }
    std::fs::write(&csv, text).unwrap();
    (meshes, csv)
}

/// `gaitstage gait` on a damaged sequence: each problem is named with its file
/// and frame, and the rest is analysed as well as the clean sequence.
#[test]
fn cli_reports_bad_input_and_analyses_the_rest() {
    let actor = Actor::new(ActorParams::default()).unwrap();
    let (fps, n, t0) = (60.0, 150usize, 0.031);
    let dir = tempfile::tempdir().unwrap();
    let clock = std::time::Instant::now();
    let (meshes, csv) = write_damaged_actor(dir.path(), &actor, fps, n, t0);
    if let Ok(keep) = std::env::var("GAIT_TEST_KEEP_INPUT") {
        let _ = std::process::Command::new("cp").arg("-r").arg(dir.path()).arg(&keep).status();
    }
    eprintln!("wrote in {:?}, mesh has {} vertices", clock.elapsed(), actor.mesh_at(0.0).mesh.vertices.len());
    let clock = std::time::Instant::now();
    let out = dir.path().join("out");
    let run = std::process::Command::new(env!("CARGO_BIN_EXE_gaitstage"))
        .args(["gait", "--belt-speed", "1.2", "--pelvic-tilt", &PELVIS_TILT_DEG.to_string()])
        .arg("--meshes")
        .arg(&meshes)
        .arg("--keypoints")
        .arg(&csv)
        .arg("--out")
        .arg(&out)
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&run.stderr);
    eprintln!("ran in {:?}", clock.elapsed());
    assert!(run.status.success(), "{stderr}");
    let rep: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("gait.json")).unwrap()).unwrap();
    assert_eq!(rep["format"], "gaitrig.gait");
    assert_eq!(rep["version"], 1);
    assert_eq!(rep["event_method"], "footprint");
    let problems: Vec<String> =
        rep["problems"].as_array().unwrap().iter().map(|p| p.as_str().unwrap().to_string()).collect();
    let has = |needle: &str, file: &str| problems.iter().any(|p| p.contains(needle) && p.ends_with(file));
    let csv_name = csv.display().to_string();
    assert!(has("frames 40..=41 missing", &csv_name), "{problems:#?}");
    assert!(has("frame 70: keypoint l_knee is not finite", &csv_name), "{problems:#?}");
    assert!(
        problems.iter().any(|p| p.contains("is earlier than the previous row") && p.ends_with(&csv_name)),
        "{problems:#?}"
    );
    assert!(has("frame 60: mesh has no left foot", "frame_00060.ply"), "{problems:#?}");
    assert!(has("frame 90: mesh unreadable", "frame_00090.ply"), "{problems:#?}");
    // Every problem is also on stderr as a warning.
    assert!(stderr.contains("frame_00090.ply"), "{stderr}");
    // The rest is analysed: events as in the clean run, within a frame of the
    // truth away from the damaged frames.
    let damaged = [40.0, 41.0, 60.0, 70.0, 90.0];
    let gt = truth(&actor, t0, t0 + (n - 1) as f64 / fps);
    let evs = rep["events"].as_array().unwrap();
    let mut checked = 0;
    for &(side, ev, t) in &gt {
        let fr = (t - t0) * fps;
        if fr < 2.0 || fr > n as f64 - 3.0 || damaged.iter().any(|d| (d - fr).abs() < 2.5) {
            continue;
        }
        let best = evs
            .iter()
            .filter(|e| e["side"] == side.name() && e["event"] == ev.name())
            .map(|e| (e["t"].as_f64().unwrap() - t).abs() * fps)
            .fold(f64::INFINITY, f64::min);
        assert!(best <= 1.0, "{} {} at frame {fr:.1}: {best:.2} frames off", side.name(), ev.name());
        checked += 1;
    }
    assert!(checked >= 15, "{checked}");
    let fp = std::fs::read_to_string(out.join("footprint.csv")).unwrap();
    // Frame 60: left unknown, right known.
    let row60 = fp.lines().find(|l| l.starts_with("60,")).unwrap();
    let cols: Vec<&str> = row60.split(',').collect();
    assert!(cols[2].is_empty() && !cols[4].is_empty(), "{row60}");
    assert!(!fp.lines().any(|l| l.starts_with("40,")));

    // The same with --keypoints alone: the keypoint consensus rule.
    let out2 = dir.path().join("out_kp");
    let run = std::process::Command::new(env!("CARGO_BIN_EXE_gaitstage"))
        .args(["gait", "--keypoints"])
        .arg(&csv)
        .arg("--out")
        .arg(&out2)
        .output()
        .unwrap();
    assert!(run.status.success(), "{}", String::from_utf8_lossy(&run.stderr));
    let rep2: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out2.join("gait.json")).unwrap()).unwrap();
    assert_eq!(rep2["event_method"], "keypoint_consensus");
    // Treadmill without --belt-speed: estimated from the stance feet.
    assert_eq!(rep2["parameters"]["belt_speed_source"], "estimated_from_stance_feet");
    let v = rep2["parameters"]["belt_speed_m_s"].as_f64().unwrap();
    assert!((v - 1.2).abs() < 0.05, "belt speed {v}");
    assert!(!out2.join("footprint.csv").exists());
    assert!(out2.join("gait.c3d").exists() && out2.join("angles.mot").exists());
}

/// A C3D with named markers is an input too: our own `gait.c3d`, read back
/// (via c3dio) and analysed keypoints-only, gives the same events as the CSV path.
#[test]
fn c3d_with_named_markers_is_an_input() {
    use gaitrig::gait::input::{Convention, read_c3d};
    let actor = Actor::new(ActorParams::default()).unwrap();
    let fps = 60.0;
    let n = (2.5 * actor.cycle_s() * fps) as usize;
    let frames: Vec<TrialFrame> = (0..n)
        .map(|k| {
            let t = k as f64 / fps;
            TrialFrame { frame: k as u64, t, keypoints: actor.keypoints_at(t).map(Some) }
        })
        .collect();
    let a = report::analyse(Trial::new(fps, frames), None, &options(None), Vec::new());
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("gait.c3d");
    report::write_c3d(&a, &path).unwrap();
    let loaded = read_c3d(&path, &Convention::default()).unwrap();
    assert!(loaded.problems.is_empty(), "{:?}", loaded.problems);
    assert_eq!(loaded.trial.frames.len(), n);
    assert!((loaded.trial.fps - fps).abs() < 1e-6);
    let b = report::analyse(loaded.trial, None, &options(None), loaded.problems);
    assert_eq!(a.events.events.len(), b.events.events.len());
    for (x, y) in a.events.events.iter().zip(&b.events.events) {
        assert_eq!((x.side, x.event), (y.side, y.event));
        assert!((x.t - y.t).abs() < 1e-4, "{x:?} vs {y:?}");
    }
}

/// Keypoints only on the actor (Zeni 2008): how close IC and TO come to the
/// contact-based ground truth (a coordinate method, not a contact detector:
/// the bound is looser than the footprint path's one frame).
#[test]
fn actor_keypoints_only_zeni_events_are_close() {
    let actor = Actor::new(ActorParams::default()).unwrap();
    let fps = 60.0;
    let n = (3.2 * actor.cycle_s() * fps) as usize;
    let t0 = 0.02;
    let frames: Vec<TrialFrame> = (0..n)
        .map(|k| {
            let t = t0 + k as f64 / fps;
            TrialFrame { frame: k as u64, t, keypoints: actor.keypoints_at(t).map(Some) }
        })
        .collect();
    let a = report::analyse(Trial::new(fps, frames), None, &options(None), Vec::new());
    let gt = truth(&actor, t0, t0 + (n - 1) as f64 / fps);
    for ev in [GaitEvent::IC, GaitEvent::TO, GaitEvent::FF, GaitEvent::HR, GaitEvent::FA] {
        let mut errs = Vec::new();
        for e in a.events.events.iter().filter(|e| e.event == ev) {
            let best = gt
                .iter()
                .filter(|g| g.0 == e.side && g.1 == ev)
                .map(|g| (e.t - g.2) * fps)
                .min_by(|x, y| x.abs().total_cmp(&y.abs()))
                .unwrap();
            errs.push(best);
        }
        let max = errs.iter().map(|e| e.abs()).fold(0.0, f64::max);
        eprintln!(
            "Zeni on the actor, {}: n = {}, signed errors (frames) {errs:.2?}, max |error| {max:.2}",
            ev.name(),
            errs.len()
        );
        assert!(errs.len() >= 4, "{}", ev.name());
        if matches!(ev, GaitEvent::IC | GaitEvent::TO) {
            assert!(max <= 4.0, "{}: {errs:?}", ev.name());
        }
    }
}

/// The actor's keypoints as a markerless system gives them: every
/// coordinate jittered by N(0, `sigma_m`), and short gaps (runs of 1-4
/// frames, about 3 % of each keypoint's frames) dropped.
fn markerless_trial(actor: &Actor, fps: f64, n: usize, t0: f64, sigma_m: f64, seed: u64) -> Trial {
    use rand::{Rng, SeedableRng};
    use rand_distr::{Distribution, Normal};
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    let noise = Normal::new(0.0, sigma_m.max(1e-12)).unwrap();
    let mut gap_left = [0usize; 11];
    let frames: Vec<TrialFrame> = (0..n)
        .map(|k| {
            let t = t0 + k as f64 / fps;
            let kp = actor.keypoints_at(t);
            let mut out = [None; 11];
            for (i, slot) in out.iter_mut().enumerate() {
                if gap_left[i] == 0 && rng.random_bool(0.012) {
                    gap_left[i] = rng.random_range(1..=4);
                }
                if gap_left[i] > 0 {
                    gap_left[i] -= 1;
                    continue;
                }
                let p = kp.0[i];
                let mut j = || noise.sample(&mut rng);
                *slot = Some(nalgebra::Point3::new(p.x + j(), p.y + j(), p.z + j()));
            }
            TrialFrame { frame: k as u64, t, keypoints: out }
        })
        .collect();
    Trial::new(fps, frames)
}

/// Signed IC errors (frames) of `found` against the truth, per true IC away
/// from the edges; `None` for a true IC with no detection within 6 frames.
fn ic_errors(
    found: &gaitrig::gait::events::Events,
    gt: &[(Side, GaitEvent, f64)],
    fps: f64,
    t0: f64,
    t1: f64,
) -> Vec<Option<f64>> {
    gt.iter()
        .filter(|g| g.1 == GaitEvent::IC && g.2 > t0 + 0.3 && g.2 < t1 - 0.3)
        .map(|g| {
            let e = found
                .times(g.0, GaitEvent::IC)
                .iter()
                .map(|t| (t - g.2) * fps)
                .min_by(|a, b| a.abs().total_cmp(&b.abs()))?;
            (e.abs() <= 6.0).then_some(e)
        })
        .collect()
}

/// Heel strikes from keypoints alone on the digital actor, three gaits
/// (1.2 m/s at 110 steps/min, 1.0 m/s at 95, 1.5 m/s at 125), 60 fps, with
/// markerless-like keypoints (jitter 5, 10 and 15 mm, short gaps): each
/// method's IC error against the actor's contact-based truth, side by side,
/// and the bounds each holds. The default (consensus) rule finds all but at
/// most one of the 22 true ICs per noise level within 6 frames.
#[test]
fn keypoint_heel_strikes_on_the_noisy_actor_by_method() {
    use gaitrig::gait::events::kinematic::KeypointMethod;
    use gaitrig::gait::events::{EventConfig, keypoint_events_by};
    let fps = 60.0;
    let cases = [
        ActorParams::default(),
        ActorParams { cadence_steps_per_min: 95.0, speed_m_s: 1.0, step_width_m: 0.10, ..ActorParams::default() },
        ActorParams { cadence_steps_per_min: 125.0, speed_m_s: 1.5, step_width_m: 0.16, ..ActorParams::default() },
    ];
    let methods = [
        KeypointMethod::Zeni2008,
        KeypointMethod::Hreljac2000,
        KeypointMethod::OConnor2007,
        KeypointMethod::Ghoussayni2004,
        KeypointMethod::Consensus,
    ];
    // Per method and noise level: |errors| and misses over the three gaits.
    let sigmas = [0.0, 0.005, 0.010, 0.015];
    let mut table: Vec<Vec<(Vec<f64>, usize)>> = vec![vec![(Vec::new(), 0); sigmas.len()]; methods.len()];
    let cfg = EventConfig::default();
    let s = gaitrig::gait::angles::Sagittal { pelvic_tilt_deg: PELVIS_TILT_DEG, ..Default::default() };
    for (ci, p) in cases.iter().enumerate() {
        let actor = Actor::new(*p).unwrap();
        let n = (4.2 * actor.cycle_s() * fps) as usize;
        let t0 = 0.031 + 0.17 * ci as f64;
        let t1 = t0 + (n - 1) as f64 / fps;
        let gt = truth(&actor, t0, t1);
        for (si, &sigma) in sigmas.iter().enumerate() {
            let trial = markerless_trial(&actor, fps, n, t0, sigma, 11 + ci as u64 * 7 + si as u64);
            for (mi, &m) in methods.iter().enumerate() {
                let ev = keypoint_events_by(&trial, &s, &cfg, m);
                for e in ic_errors(&ev, &gt, fps, t0, t1) {
                    match e {
                        Some(e) => table[mi][si].0.push(e),
                        None => table[mi][si].1 += 1,
                    }
                }
            }
        }
    }
    let stat = |v: &[f64]| {
        let n = v.len().max(1) as f64;
        let mean = v.iter().sum::<f64>() / n;
        let mae = v.iter().map(|e| e.abs()).sum::<f64>() / n;
        let max = v.iter().map(|e| e.abs()).fold(0.0, f64::max);
        (mean, mae, max)
    };
    eprintln!("IC error on the actor, frames at 60 fps (bias / mean |error| / max |error| / missed), 3 gaits:");
    eprintln!("{:<16} {}", "method", sigmas.map(|s| format!("{:>24}", format!("jitter {:.0} mm", s * 1e3))).join(""));
    let mut summary = Vec::new();
    for (mi, m) in methods.iter().enumerate() {
        let cells: Vec<String> = table[mi]
            .iter()
            .map(|(v, miss)| {
                let (b, a, x) = stat(v);
                format!("{:>24}", format!("{b:+.2}/{a:.2}/{x:.2}/{miss}"))
            })
            .collect();
        eprintln!("{:<16} {}", m.name(), cells.join(""));
        summary.push(table[mi].iter().map(|(v, miss)| (stat(v), *miss)).collect::<Vec<_>>());
    }
    // Bounds (frames at 60 fps), measured with margin; see docs/gait-events.md.
    let consensus = &summary[4];
    for (si, ((_, mae, max), miss)) in consensus.iter().enumerate() {
        assert!(*miss <= 1, "consensus missed {miss} ICs at jitter {} mm", sigmas[si] * 1e3);
        assert!(*mae < 2.0 && *max < 5.0, "consensus at jitter {} mm: mean {mae:.2} max {max:.2}", sigmas[si] * 1e3);
    }
    // Zeni and Ghoussayni, the two the rule combines, find every IC within
    // their bounds; Hreljac and O'Connor miss most by more than 6 frames.
    for mi in [0, 3] {
        for (si, ((_, mae, max), miss)) in summary[mi].iter().enumerate() {
            assert!(*miss <= 1, "{}: {miss} missed at jitter {} mm", methods[mi].name(), sigmas[si] * 1e3);
            assert!(
                *mae < 3.0 && *max < 6.0,
                "{} at jitter {} mm: {mae:.2} / {max:.2}",
                methods[mi].name(),
                sigmas[si] * 1e3
            );
        }
    }
    for mi in [1, 2] {
        let missed: usize = summary[mi].iter().map(|r| r.1).sum();
        assert!(missed > 40, "{} now finds ICs within 6 frames: the rule should be revisited", methods[mi].name());
    }
}

/// Sub-frame events: the symmetric actor's stride is 65 frames at 60 fps
/// (cadence rounded as the synthetic rig does), so whole-frame events would
/// split it 32/33; with interpolated crossings its step-time symmetry index
/// is within 0.5 %.
#[test]
fn symmetric_actor_step_time_symmetry_within_half_a_percent() {
    let fps = 60.0;
    let p = ActorParams { cadence_steps_per_min: 120.0 * 60.0 / 65.0, ..ActorParams::default() };
    let actor = Actor::new(p).unwrap();
    let n = (5.2 * actor.cycle_s() * fps) as usize;
    let (trial, fp) = actor_trial(&actor, fps, n, 0.0137);
    let a = report::analyse(trial, Some(fp), &options(Some(p.speed_m_s)), Vec::new());
    assert_eq!(a.events.method, gaitrig::gait::events::EventMethod::Footprint);
    let st = &a.params.step_time_s;
    let si = st.symmetry_index_pct.unwrap();
    eprintln!(
        "symmetric actor, 65-frame stride: step time left {:.4} s right {:.4} s, symmetry index {si:+.3} %",
        st.left.unwrap().mean,
        st.right.unwrap().mean
    );
    assert!(si.abs() < 0.5, "step-time symmetry {si} %");
}

/// The annotated interior heel strikes of the Fukuchi trial (frames), the
/// near-duplicate left strike merged and those too early to detect left out.
fn fukuchi_strikes() -> Vec<(Side, f64)> {
    let ann: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(data("fukuchi_healthy_annotations.json")).unwrap()).unwrap();
    let mut out = Vec::new();
    for (side, key) in [(Side::Left, "left"), (Side::Right, "right")] {
        let mut hs: Vec<f64> = ann["hs_frames"][key].as_array().unwrap().iter().map(|v| v.as_f64().unwrap()).collect();
        hs.sort_by(f64::total_cmp);
        hs.dedup_by(|b, a| *b - *a < 0.15 * 150.0);
        out.extend(hs.into_iter().filter(|&h| h >= 0.1 * 150.0).map(|h| (side, h)));
    }
    out
}

/// Each keypoint method on the real Fukuchi 2018 trial (150 Hz markers),
/// side by side: mean and max |error| of the annotated heel strikes, ms.
#[test]
fn fukuchi_heel_strikes_by_method() {
    use gaitrig::gait::events::kinematic::KeypointMethod;
    use gaitrig::gait::events::{EventConfig, keypoint_events_by};
    use gaitrig::gait::input::{Axis, Convention, Units, read_keypoints_csv};
    let conv = Convention { up: Axis::Y, forward: None, units: Some(Units::Mm), fps: None };
    let loaded = read_keypoints_csv(&data("fukuchi_healthy_keypoints.csv"), &conv).unwrap();
    let fps = loaded.trial.fps;
    let strikes = fukuchi_strikes();
    let cfg = EventConfig::default();
    let s = gaitrig::gait::angles::Sagittal::default();
    let mut rows = Vec::new();
    for m in [
        KeypointMethod::Zeni2008,
        KeypointMethod::Hreljac2000,
        KeypointMethod::OConnor2007,
        KeypointMethod::Ghoussayni2004,
        KeypointMethod::Consensus,
    ] {
        let ev = keypoint_events_by(&loaded.trial, &s, &cfg, m);
        let errs: Vec<f64> = strikes
            .iter()
            .map(|&(side, h)| {
                ev.times(side, GaitEvent::IC).iter().map(|t| (t * fps - h).abs()).fold(f64::INFINITY, f64::min) / fps
                    * 1e3
            })
            .collect();
        let mean = errs.iter().sum::<f64>() / errs.len() as f64;
        let max = errs.iter().copied().fold(0.0, f64::max);
        eprintln!(
            "Fukuchi 2018, {:<15} heel strikes n = {}: mean |error| {mean:5.1} ms, max {max:5.1} ms; {errs:.1?}",
            m.name(),
            errs.len()
        );
        rows.push((m, mean, max));
    }
    let get = |m: KeypointMethod| rows.iter().find(|r| r.0 == m).map(|r| (r.1, r.2)).unwrap();
    let (zm, _) = get(KeypointMethod::Zeni2008);
    let (cm, cx) = get(KeypointMethod::Consensus);
    assert!(cm < zm, "the default rule ({cm:.1} ms) is no better than Zeni alone ({zm:.1} ms)");
    assert!(cm < 30.0 && cx < 90.0, "consensus: mean {cm:.1} ms, max {cx:.1} ms");
}
