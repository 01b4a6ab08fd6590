//! `gaitstage run`, markerless, against the digital actor's truth: from the
//! rig's own pixels (gaitd records the synthetic rig, BlazePose per camera,
//! triangulation, the gait report), and from OpenPose-style JSON made
//! elsewhere (the actor's keypoints projected into each camera, with noise,
//! swaps, a bystander, a miscalibrated camera and bad files).
#![allow(clippy::unwrap_used)]

mod common;

use common::*;
use gaitrig::body::{GaitEvent, Keypoint, Side};
use gaitrig::calib::store::{Calibration, CameraCalibration, Extrinsics};
use gaitrig::pose::skeleton::{Landmark, Skeleton};
use gaitrig::pose::{Detections, Person2d, Point2};
use gaitrig::sim::actor::Actor;
use nalgebra::{Point3, Rotation3, Vector3};
use std::collections::BTreeMap;
use std::path::Path;
use std::process::{Command, Output};
use std::time::Duration;

fn gaitstage(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_gaitstage")).args(args).output().unwrap()
}

fn json(p: &Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(p).unwrap_or_else(|e| panic!("{e}: {}", p.display()))).unwrap()
}

/// The rig's truth: its cameras and the actor, at 60 fps.
struct Truth {
    rig: gaitrig::config::RigConfig,
    actor: Actor,
    frames_per_cycle: usize,
}

impl Truth {
    fn new(config: &Path) -> Truth {
        let rig = gaitrig::config::load(config).unwrap();
        let (params, frames_per_cycle) = gaitrig::source::synthetic::actor_for(&rig, 60);
        Truth { rig, actor: Actor::new(params).unwrap(), frames_per_cycle }
    }

    /// The actor's time of frame `k` of a trial that starts at cycle frame 0.
    fn time_of_frame(&self, k: u64) -> f64 {
        (k % self.frames_per_cycle as u64) as f64 * self.actor.cycle_s() / self.frames_per_cycle as f64
    }

    /// The calibration the synthetic lenses and poses are (every camera
    /// with extrinsics).
    fn calibration(&self) -> Calibration {
        let mut cal = Calibration::default();
        for cam in &self.rig.cameras {
            let m = gaitrig::source::synthetic::camera_model(&self.rig, cam);
            let mut c = CameraCalibration::new(&cam.id, &m.intrinsics, &m.distortion, 0.0, 0, "test");
            c.extrinsics = Some(Extrinsics::from_pose(&m.pose, 0.0, "test"));
            cal.upsert(c);
        }
        cal
    }
}

/// `keypoints.csv` by frame.
fn read_keypoints(p: &Path) -> BTreeMap<u64, [Option<Point3<f64>>; 11]> {
    let mut out: BTreeMap<u64, [Option<Point3<f64>>; 11]> = BTreeMap::new();
    for line in std::fs::read_to_string(p).unwrap().lines().skip(1) {
        let f: Vec<&str> = line.split(',').collect();
        let k = Keypoint::ALL.iter().position(|k| k.name() == f[2]).unwrap();
        let v = |i: usize| f[i].parse::<f64>().unwrap();
        out.entry(f[0].parse().unwrap()).or_insert([None; 11])[k] = Some(Point3::new(v(3), v(4), v(5)));
    }
    out
}

/// Median and 95th percentile of the 3D error (mm) per keypoint, against
/// the truth at `actor_t(frame)`; every keypoint must be present in at
/// least `min_share` of the frames.
fn keypoint_errors(
    truth: &Truth,
    got: &BTreeMap<u64, [Option<Point3<f64>>; 11]>,
    frames: u64,
    actor_t: &dyn Fn(u64) -> f64,
    min_share: f64,
) -> Vec<(Keypoint, f64, f64)> {
    let mut per: Vec<Vec<f64>> = vec![Vec::new(); 11];
    for (f, k) in got {
        let t = truth.actor.keypoints_at(actor_t(*f));
        for (i, p) in k.iter().enumerate() {
            if let Some(p) = p {
                per[i].push((p - t.0[i]).norm() * 1e3);
            }
        }
    }
    Keypoint::ALL
        .iter()
        .map(|k| {
            let e = &mut per[k.index()];
            assert!(e.len() as f64 >= min_share * frames as f64, "{}: only {} of {frames} frames", k.name(), e.len());
            e.sort_by(f64::total_cmp);
            let q = |x: f64| e[((e.len() - 1) as f64 * x).round() as usize];
            (*k, q(0.5), q(0.95))
        })
        .collect()
}

/// Bounds on the sagittal angle errors from pixels, (median, p95, RMS)
/// degrees, by joint: hip, knee, ankle.
const ANGLE_BOUNDS_DEG: [(f64, f64, f64); 3] = [(4.0, 12.0, 12.0), (7.0, 18.0, 14.0), (9.0, 30.0, 16.0)];

/// Median, 95th percentile and RMS of the error (degrees) of each sagittal joint
/// angle per side, against the angle of the truth's keypoints at the same
/// instant; every frame of the recording must have the angles.
fn angle_errors(
    truth: &Truth,
    got: &BTreeMap<u64, [Option<Point3<f64>>; 11]>,
    frames: u64,
    actor_t: &dyn Fn(u64) -> f64,
) -> Vec<(gaitrig::gait::angles::Joint, Side, f64, f64, f64)> {
    use gaitrig::gait::angles::{JOINTS, Sagittal, joint_angles};
    let s = Sagittal::default();
    let mut out = Vec::new();
    for side in [Side::Left, Side::Right] {
        let mut per: [Vec<f64>; 3] = Default::default();
        for (f, k) in got {
            let t = truth.actor.keypoints_at(actor_t(*f));
            let t: [Option<Point3<f64>>; 11] = t.0.map(Some);
            if let (Some(a), Some(b)) = (joint_angles(k, side, &s), joint_angles(&t, side, &s)) {
                for (j, (x, y)) in a.to_array().iter().zip(b.to_array()).enumerate() {
                    per[j].push((x - y).abs());
                }
            }
        }
        for (j, e) in per.iter_mut().enumerate() {
            assert!(
                e.len() as f64 >= 0.9 * frames as f64,
                "{side:?} {}: {} of {frames} frames",
                JOINTS[j].name(),
                e.len()
            );
            e.sort_by(f64::total_cmp);
            let rms = (e.iter().map(|x| x * x).sum::<f64>() / e.len() as f64).sqrt();
            let q = |x: f64| e[((e.len() - 1) as f64 * x).round() as usize];
            out.push((JOINTS[j], side, q(0.5), q(0.95), rms));
        }
    }
    out
}

/// Per event kind, the timing errors (frames at 60 fps) of the report's
/// initial contacts and toe-offs against the actor's, matched to the
/// nearest truth event of the same foot within a cycle.
fn event_errors(truth: &Truth, report: &serde_json::Value, actor_t: &dyn Fn(u64) -> f64) -> Vec<(String, f64)> {
    let cycle = truth.actor.cycle_s();
    let mut out = Vec::new();
    for e in report["events"].as_array().unwrap() {
        let kind = e["event"].as_str().unwrap().to_string();
        let side = e["side"].as_str().unwrap();
        let want = match kind.as_str() {
            "IC" => GaitEvent::IC,
            "TO" => GaitEvent::TO,
            _ => continue,
        };
        let side = if side == "left" { Side::Left } else { Side::Right };
        // The event's actor time: its frame's, plus the fraction of a frame it is off that frame.
        let frame = e["frame"].as_u64().unwrap();
        let t = actor_t(frame);
        let err = truth
            .actor
            .events()
            .iter()
            .filter(|x| x.event == want && x.side == side)
            .map(|x| {
                let d = (t - x.t).rem_euclid(cycle);
                d.min(cycle - d)
            })
            .fold(f64::INFINITY, f64::min);
        out.push((format!("{kind} {side:?}"), err * 60.0));
    }
    out
}

fn print_events(what: &str, ev: &[(String, f64)]) {
    let mut by: BTreeMap<&str, Vec<f64>> = BTreeMap::new();
    for (k, e) in ev {
        by.entry(k.as_str()).or_default().push(*e);
    }
    for (k, e) in by {
        let max = e.iter().copied().fold(0.0, f64::max);
        println!("{what}: {k:<9} {} events, largest error {max:.2} frames", e.len());
    }
}

fn print_errors(what: &str, e: &[(Keypoint, f64, f64)]) {
    for (k, med, p95) in e {
        println!("{what}: {:<8} median {med:6.1} mm, p95 {p95:6.1} mm", k.name());
    }
}

// ---------------------------------------------------------------------------
// From the rig's own pixels.

/// gaitd records the seven synthetic cameras (640x360) with a calibration
/// that has extrinsics; `gaitstage run --recording` reconstructs
/// markerlessly by default (BlazePose per camera, triangulation) and writes
/// the report; keypoints and events are compared with the actor's truth.
#[test]
fn run_on_a_recording_reconstructs_from_the_pixels_within_the_bounds() {
    pixel_trial(false);
}

/// The same with the rig calibrated as the demo calibrates it (`gaitctl
/// calibrate synthetic`: intrinsics and extrinsics from rendered boards, at
/// the test's 640x360) instead of the true cameras.
#[test]
fn with_its_own_calibration_the_rig_reconstructs_from_the_pixels_within_the_bounds() {
    pixel_trial(true);
}

fn pixel_trial(own_calibration: bool) {
    let dir = tempfile::tempdir().unwrap();
    let config = write_rig(dir.path(), |t| small_mode(t, 640, 360, 7));
    let truth = Truth::new(&config);
    let cal = dir.path().join("calibration.toml");
    if own_calibration {
        let o =
            gaitctl(&["calibrate", "synthetic", "--config", config.to_str().unwrap(), "--out", cal.to_str().unwrap()]);
        assert!(o.status.success(), "{}", text(&o));
        println!("{}", text(&o));
    } else {
        gaitrig::calib::store::save(&truth.calibration(), &cal).unwrap();
    }
    let d = Gaitd::spawn(dir.path(), &config, &prefix("markerless-rec"));
    let file = dir.path().join("trial.mcap");
    let o = d.ctl(&["start", "--record", file.to_str().unwrap()]);
    assert!(o.status.success(), "{}", text(&o));
    std::thread::sleep(Duration::from_millis(4500));
    assert!(d.ctl(&["stop"]).status.success());
    assert_eq!(d.shutdown().code(), Some(0));

    let out = dir.path().join("stage");
    let o = gaitstage(&["run", "--recording", file.to_str().unwrap(), "--out", out.to_str().unwrap()]);
    assert!(o.status.success(), "{}", text(&o));
    let log = text(&o);
    assert!(log.contains("reconstruction: markerless"), "{log}");
    assert!(log.contains("BlazePose"), "{log}");
    assert!(!log.contains("unusable"), "every image reaches the detector: {log}");
    for f in ["keypoints.csv", "keypoints.trc", "markerless.json", "report/gait.json", "report/gait.c3d"] {
        assert!(out.join(f).exists(), "{f} missing: {log}");
    }

    // The truth of each frameset: the pose the cameras showed at its tick.
    let rec = gaitrig::record::reader::Recording::open(&file).unwrap();
    let mut ticks = Vec::new();
    gaitrig::stage::input::from_recording(&rec, &mut |(tick, _)| {
        ticks.push(tick);
        Ok(())
    })
    .unwrap();
    let period = truth.rig.cameras[0].mode.period_ns();
    let (n, cycle) = (truth.frames_per_cycle, truth.actor.cycle_s());
    let actor_t =
        |f: u64| gaitrig::source::synthetic::actor_time(gaitrig::clock::MonoNs(ticks[f as usize]), period, n, cycle);
    let got = read_keypoints(&out.join("keypoints.csv"));
    let e = keypoint_errors(&truth, &got, ticks.len() as u64, &actor_t, 0.9);
    print_errors("pixels", &e);
    let g = json(&out.join("report/gait.json"));
    let ev = event_errors(&truth, &g, &actor_t);
    print_events("pixels", &ev);
    let cadence = g["parameters"]["cadence_steps_per_min"].as_f64().unwrap();
    let want = truth.actor.params().cadence_steps_per_min;
    println!("pixels: cadence {cadence:.2} steps/min, the actor's {want:.2}");
    // On the treadmill a step is the belt's travel in a step time.
    let step = g["parameters"]["step_length_m"]["both"]["mean"].as_f64().unwrap();
    let want_step = truth.actor.params().speed_m_s * 60.0 / want;
    println!("pixels: step length {:.1} mm, the actor's {:.1} mm", step * 1e3, want_step * 1e3);
    let angles = angle_errors(&truth, &got, ticks.len() as u64, &actor_t);
    for (joint, side, med, p95, rms) in &angles {
        println!("pixels: {side:?} {} error median {med:.1} deg, p95 {p95:.1} deg, RMS {rms:.1} deg", joint.name());
    }
    assert!((step - want_step).abs() < 0.015, "step length {step} m vs {want_step} m");
    for (joint, side, med, p95, rms) in &angles {
        let (med_bound, p95_bound, rms_bound) = ANGLE_BOUNDS_DEG[*joint as usize];
        assert!(
            *med < med_bound && *p95 < p95_bound && *rms < rms_bound,
            "{side:?} {}: median {med:.1}, p95 {p95:.1}, RMS {rms:.1} deg",
            joint.name()
        );
    }
    // The toe tips' tails vary most between runs of the live rig (right toe
    // p95 from 95 to 125 mm over four runs with the true cameras). The rig's
    // own calibration at 640x360 puts the cameras 11-41 mm and 0.4-0.6 deg
    // off (heel median 57 mm, toe p95 144 mm in its first run).
    let (median_bound, p95_bound, toe_p95_bound) =
        if own_calibration { (75.0, 150.0, 190.0) } else { (60.0, 120.0, 150.0) };
    for (k, med, p95) in &e {
        assert!(*med < median_bound, "{}: median {med:.1} mm", k.name());
        let p95_bound = if matches!(k, Keypoint::LToe | Keypoint::RToe) { toe_p95_bound } else { p95_bound };
        assert!(*p95 < p95_bound, "{}: p95 {p95:.1} mm", k.name());
    }
    assert!(ev.iter().filter(|(k, _)| k.starts_with("IC")).count() >= 4, "{ev:?}");
    // A live recording's events: each one near a true event within its
    // bound; at most one detection with no true event of its kind and foot
    // within 5 frames (a false event), which is counted and shown.
    let (near, false_events): (Vec<_>, Vec<_>) = ev.iter().partition(|(_, f)| *f <= 5.0);
    println!("pixels: {} false events {false_events:?}", false_events.len());
    assert!(false_events.len() <= 1, "false events {false_events:?} among {ev:?}");
    for (k, frames) in &near {
        assert!(*frames <= event_bound(k) + 1e-6, "{k}: {frames} frames off; all events {ev:?}");
    }
    // Three runs of the live rig: 110.72 to 111.85 against 110.77.
    assert!((cadence - want).abs() / want < 0.02, "cadence {cadence} vs {want}");
    assert!(g["markerless"]["stats"]["cameras"].as_array().unwrap().len() == 7, "{}", g["markerless"]);
}

// ---------------------------------------------------------------------------
// From OpenPose JSON made elsewhere.

/// Deterministic noise in [-1, 1).
fn noise(a: u64, b: u64, c: u64) -> f64 {
    let mut x = a.wrapping_mul(0x9E37_79B9_7F4A_7C15)
        ^ b.wrapping_mul(0xC2B2_AE3D_27D4_EB4F)
        ^ c.wrapping_mul(0x1656_67B1_9E37_79F9);
    x ^= x >> 31;
    x = x.wrapping_mul(0xBF58_476D_1CE4_E5B9);
    x ^= x >> 29;
    (x >> 11) as f64 / (1u64 << 52) as f64 - 1.0
}

/// The lower-body landmarks and the actor keypoints they are.
const LOWER: [(Landmark, Keypoint); 10] = [
    (Landmark::LHip, Keypoint::LHip),
    (Landmark::RHip, Keypoint::RHip),
    (Landmark::LKnee, Keypoint::LKnee),
    (Landmark::RKnee, Keypoint::RKnee),
    (Landmark::LAnkle, Keypoint::LAnkle),
    (Landmark::RAnkle, Keypoint::RAnkle),
    (Landmark::LHeel, Keypoint::LHeel),
    (Landmark::RHeel, Keypoint::RHeel),
    (Landmark::LToe, Keypoint::LToe),
    (Landmark::RToe, Keypoint::RToe),
];

/// What to do to the 2D keypoints.
#[derive(Default)]
struct Faults {
    /// Cameras whose left and right legs are swapped in every third frame.
    swapped: Vec<&'static str>,
    /// A second person this far beside the subject (m, along world y).
    bystander_m: Option<f64>,
    /// Cameras without a directory (switched off).
    off: Vec<&'static str>,
}

/// Writes `frames` frames of BODY_25 OpenPose JSON per camera into `dir`:
/// the actor's keypoints projected, 1.5 px of noise.
fn write_pose_json(truth: &Truth, dir: &Path, frames: u64, faults: &Faults) {
    let sk = Skeleton::Body25;
    for (ci, cam) in truth.rig.cameras.iter().enumerate() {
        if faults.off.contains(&cam.id.as_str()) {
            continue;
        }
        let m = gaitrig::source::synthetic::camera_model(&truth.rig, cam);
        let person = |kp: &gaitrig::body::Keypoints, swap: bool, seed: u64| {
            let mut p = Person2d::empty(sk);
            for (j, (l, k)) in LOWER.iter().enumerate() {
                let l = if swap { l.mirror() } else { *l };
                let Some((u, v)) = m.project(&kp.0[k.index()]) else { continue };
                let i = sk.index_of(l).unwrap();
                p.points[i] =
                    Point2 { x: u + 1.5 * noise(seed, j as u64, 1), y: v + 1.5 * noise(seed, j as u64, 2), score: 0.9 };
            }
            p
        };
        let dets: Vec<Detections> = (0..frames)
            .map(|f| {
                let kp = truth.actor.keypoints_at(truth.time_of_frame(f));
                let swap = faults.swapped.contains(&cam.id.as_str()) && f % 3 == 0;
                let mut people = Vec::new();
                if let Some(dy) = faults.bystander_m {
                    let mut other = kp;
                    for p in &mut other.0 {
                        *p += Vector3::new(0.3, dy, 0.0);
                    }
                    people.push(person(&other, false, f * 31 + ci as u64 + 7));
                }
                people.push(person(&kp, swap, f * 31 + ci as u64));
                Detections { camera: cam.id.clone(), frame: f, people }
            })
            .collect();
        gaitrig::pose::openpose::write_dir(&dir.join(format!("{}_json", cam.id)), &dets).unwrap();
    }
}

fn run_pose_json(poses: &Path, cal: &Path, out: &Path) -> Output {
    gaitstage(&[
        "run",
        "--pose-json",
        poses.to_str().unwrap(),
        "--skeleton",
        "BODY_25",
        "--calibration",
        cal.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
        "--belt-speed",
        "1.2",
    ])
}

/// Bounds met on 10 s of clean OpenPose JSON (1.5 px noise).
fn check_json_accuracy(truth: &Truth, out: &Path, frames: u64, median_mm: f64, p95_mm: f64) -> serde_json::Value {
    let got = read_keypoints(&out.join("keypoints.csv"));
    let t = |f: u64| truth.time_of_frame(f);
    let e = keypoint_errors(truth, &got, frames, &t, 0.95);
    print_errors("json", &e);
    for (k, med, p95) in &e {
        assert!(*med < median_mm, "{}: median {med:.1} mm", k.name());
        assert!(*p95 < p95_mm, "{}: p95 {p95:.1} mm", k.name());
    }
    let g = json(&out.join("report/gait.json"));
    let ev = event_errors(truth, &g, &t);
    print_events("json", &ev);
    assert!(ev.iter().filter(|(k, _)| k.starts_with("IC")).count() >= 12, "{ev:?}");
    for (k, frames) in &ev {
        assert!(*frames <= event_bound(k) + 1e-6, "{k}: {frames} frames off");
    }
    let cadence = g["parameters"]["cadence_steps_per_min"].as_f64().unwrap();
    let want = truth.actor.params().cadence_steps_per_min;
    assert!((cadence - want).abs() / want < 0.01, "cadence {cadence} vs {want}");
    g
}

/// BODY_25 JSON, named skeleton; a corrupt file, a frame where nobody is
/// seen and a camera without extrinsics are each named, and the rest of
/// the trial is analysed within the bounds.
#[test]
fn pose_json_with_bad_input_names_file_camera_and_frame() {
    let dir = tempfile::tempdir().unwrap();
    let config = write_rig(dir.path(), |_| {});
    let truth = Truth::new(&config);
    let poses = dir.path().join("pose");
    let frames = 600;
    write_pose_json(&truth, &poses, frames, &Faults::default());
    // cam3 frame 100: not JSON; cam4 frame 200: nobody.
    let bad = poses.join("cam3_json").join(format!("cam3_{:012}_keypoints.json", 100));
    std::fs::write(&bad, "{ truncated").unwrap();
    let empty = poses.join("cam4_json").join(format!("cam4_{:012}_keypoints.json", 200));
    std::fs::write(&empty, r#"{"version":1.3,"people":[]}"#).unwrap();
    let mut cal = truth.calibration();
    cal.cameras.iter_mut().find(|c| c.id == "cam6").unwrap().extrinsics = None;
    let cal_path = dir.path().join("calibration.toml");
    gaitrig::calib::store::save(&cal, &cal_path).unwrap();

    let out = dir.path().join("out");
    let o = run_pose_json(&poses, &cal_path, &out);
    let log = text(&o);
    assert!(o.status.success(), "{log}");
    assert!(log.contains("camera cam6 has no extrinsics"), "{log}");
    assert!(log.contains("cam3_000000000100_keypoints.json"), "the corrupt file is named: {log}");
    assert!(log.contains("camera cam4: nobody seen in frames 200 (1 frame)"), "{log}");
    let g = check_json_accuracy(&truth, &out, frames, 5.0, 40.0);
    assert!(out.join("keypoints.trc").exists());
    assert_eq!(g["markerless"]["skeleton"], "BODY_25", "{}", g["markerless"]);

    // The wrong skeleton is a clear error naming a file.
    let o = gaitstage(&[
        "run",
        "--pose-json",
        poses.to_str().unwrap(),
        "--skeleton",
        "HALPE_26",
        "--calibration",
        cal_path.to_str().unwrap(),
        "--out",
        dir.path().join("halpe").to_str().unwrap(),
    ]);
    let log = text(&o);
    assert!(log.contains("HALPE_26") && log.contains("_keypoints.json"), "{log}");
}

/// One camera switched off, one camera's extrinsics rotated by 3 degrees
/// (outvoted and named), left/right swaps in a third camera's keypoints and
/// a bystander beside the treadmill: the subject is still within the bounds.
#[test]
fn pose_json_outvotes_a_rotated_camera_and_ignores_swaps_and_a_bystander() {
    let dir = tempfile::tempdir().unwrap();
    let config = write_rig(dir.path(), |_| {});
    let truth = Truth::new(&config);
    let poses = dir.path().join("pose");
    let frames = 600;
    write_pose_json(
        &truth,
        &poses,
        frames,
        &Faults { swapped: vec!["cam0"], bystander_m: Some(1.2), off: vec!["cam5"] },
    );
    let mut cal = truth.calibration();
    let c = cal.cameras.iter_mut().find(|c| c.id == "cam2").unwrap();
    let pose = c.extrinsics.as_ref().unwrap().pose();
    let centre = pose.center();
    let rotation = Rotation3::from_axis_angle(&Vector3::y_axis(), 3f64.to_radians()) * pose.rotation;
    let rotated = gaitrig::calib::model::CameraPose { rotation, translation: -(rotation * centre.coords) };
    c.extrinsics = Some(Extrinsics::from_pose(&rotated, 0.0, "test"));
    let cal_path = dir.path().join("calibration.toml");
    gaitrig::calib::store::save(&cal, &cal_path).unwrap();

    let out = dir.path().join("out");
    let o = run_pose_json(&poses, &cal_path, &out);
    let log = text(&o);
    assert!(o.status.success(), "{log}");
    assert!(log.contains("camera cam5: no directory"), "{log}");
    assert!(log.contains("camera cam2 disagreed with the others"), "{log}");
    let g = check_json_accuracy(&truth, &out, frames, 15.0, 40.0);
    let dis = g["markerless"]["disagreeing_cameras"].as_array().unwrap();
    assert_eq!(dis.len(), 1, "{dis:?}");
    assert_eq!(dis[0]["camera"], "cam2", "{dis:?}");
    let cams = g["markerless"]["stats"]["cameras"].as_array().unwrap();
    let cam0 = cams.iter().find(|c| c["camera"] == "cam0").unwrap();
    let (sw, n) = (cam0["swapped"].as_f64().unwrap(), cam0["pair_decisions"].as_f64().unwrap());
    assert!((sw / n - 1.0 / 3.0).abs() < 0.05, "cam0's swaps found: {sw} of {n}");
}

/// Largest event timing error allowed (frames at 60 fps): initial contacts
/// within 2 frames; toe-offs within 3.5 (the keypoint consensus rule puts
/// the right toe-off of the synthetic trial 2.2 frames off from the pixels
/// and 3.2 from the projected truth).
fn event_bound(event: &str) -> f64 {
    if event.starts_with("TO") { 3.5 } else { 2.0 }
}

// ---------------------------------------------------------------------------
// Footage gaitd did not record.

/// Encodes JPEG frames into a video with the `ffmpeg` program: H.264 when
/// `h264`, else the JPEGs as they are (MJPEG).
struct Encoder(std::process::Child);

impl Encoder {
    fn new(path: &Path, fps: u32, h264: bool) -> Encoder {
        let mut c = Command::new("ffmpeg");
        c.args(["-loglevel", "error", "-y", "-f", "image2pipe", "-framerate", &fps.to_string(), "-c:v", "mjpeg"]);
        c.args(["-i", "-"]);
        if h264 {
            c.args(["-c:v", "libx264", "-preset", "ultrafast", "-pix_fmt", "yuv420p", "-g", "30"]);
        } else {
            c.args(["-c:v", "copy"]);
        }
        let child = c.arg(path).stdin(std::process::Stdio::piped()).spawn().expect("ffmpeg (tools/test installs it)");
        Encoder(child)
    }

    fn push(&mut self, jpeg: &[u8]) {
        use std::io::Write;
        self.0.stdin.as_mut().unwrap().write_all(jpeg).unwrap();
    }

    fn finish(mut self) {
        drop(self.0.stdin.take());
        assert!(self.0.wait().unwrap().success(), "ffmpeg failed");
    }
}

/// `gaitstage run --videos PATHS --calibration CAL --out OUT EXTRA...`.
fn run_videos(paths: &[String], cal: &Path, out: &Path, extra: &[&str]) -> Output {
    let videos = paths.join(",");
    let mut args =
        vec!["run", "--videos", &videos, "--calibration", cal.to_str().unwrap(), "--out", out.to_str().unwrap()];
    args.extend(extra);
    gaitstage(&args)
}

/// `gaitstage run --videos`: the synthetic rig's lab rendered at 60 fps for
/// 3 s, one file per camera named after it (H.264 for cam0-cam3, MJPEG for
/// the others), with the truth calibration: the keypoints from BlazePose and
/// triangulation within the pixel test's bounds, the cadence within 2 %; a
/// camera calibrated for another image size is named and left out; a file
/// of another frame rate is refused, naming both files and rates.
#[test]
fn videos_made_elsewhere_reconstruct_within_the_bounds_and_another_rate_is_named() {
    let dir = tempfile::tempdir().unwrap();
    let config = write_rig(dir.path(), |t| small_mode(t, 640, 360, 7));
    let truth = Truth::new(&config);
    let cal = dir.path().join("calibration.toml");
    gaitrig::calib::store::save(&truth.calibration(), &cal).unwrap();
    let videos = dir.path().join("videos");
    std::fs::create_dir_all(&videos).unwrap();
    let file = |id: &str, i: usize| videos.join(format!("{id}.{}", if i < 4 { "mp4" } else { "avi" }));
    let mut enc: Vec<Encoder> =
        truth.rig.cameras.iter().enumerate().map(|(i, c)| Encoder::new(&file(&c.id, i), 60, i < 4)).collect();
    let slow_path = dir.path().join("cam6_30fps.avi");
    let mut slow = Encoder::new(&slow_path, 30, false);
    let mut rs = gaitrig::sim::synthetic::lab::renderers(&truth.rig);
    let frames = 180u64;
    for k in 0..frames {
        let views =
            gaitrig::sim::synthetic::lab::render_frameset(&truth.rig, &truth.actor, k as f64 / 60.0, None, &mut rs)
                .unwrap();
        for (e, v) in enc.iter_mut().zip(&views) {
            e.push(&v.jpeg);
        }
        if k < 30 {
            slow.push(&views[6].jpeg);
        }
    }
    enc.into_iter().for_each(Encoder::finish);
    slow.finish();
    let paths: Vec<String> =
        truth.rig.cameras.iter().enumerate().map(|(i, c)| file(&c.id, i).to_str().unwrap().to_string()).collect();

    let out = dir.path().join("stage");
    let o = run_videos(&paths, &cal, &out, &[]);
    assert!(o.status.success(), "{}", text(&o));
    let log = text(&o);
    assert!(!log.contains("unusable"), "every decoded frame reaches the detector: {log}");
    let got = read_keypoints(&out.join("keypoints.csv"));
    let t = |f: u64| f as f64 / 60.0;
    let e = keypoint_errors(&truth, &got, frames, &t, 0.9);
    print_errors("videos", &e);
    for (k, med, p95) in &e {
        assert!(*med < 60.0, "{}: median {med:.1} mm", k.name());
        let p95_bound = if matches!(k, Keypoint::LToe | Keypoint::RToe) { 150.0 } else { 120.0 };
        assert!(*p95 < p95_bound, "{}: p95 {p95:.1} mm", k.name());
    }
    let g = json(&out.join("report/gait.json"));
    let cadence = g["parameters"]["cadence_steps_per_min"].as_f64().unwrap();
    let want = truth.actor.params().cadence_steps_per_min;
    println!("videos: cadence {cadence:.2} steps/min, the actor's {want:.2}");
    assert!((cadence - want).abs() / want < 0.02, "cadence {cadence} vs {want}");

    // A calibration made for another image size than cam5's videos: cam5 is
    // named and left out, the others are reconstructed.
    let mut other = truth.calibration();
    let c5 = other.cameras.iter_mut().find(|c| c.id == "cam5").unwrap();
    (c5.image_width, c5.image_height) = (1280, 720);
    let other_path = dir.path().join("calibration-720p-cam5.toml");
    gaitrig::calib::store::save(&other, &other_path).unwrap();
    let sized = dir.path().join("sized");
    let o = run_videos(&paths, &other_path, &sized, &["--framesets", "60"]);
    let log = text(&o);
    assert!(o.status.success(), "{log}");
    assert!(log.contains("camera cam5 is calibrated for 1280x720 but its images are 640x360"), "{log}");
    assert!(log.contains("6 of 7 cameras calibrated inside and out"), "{log}");
    assert!(sized.join("report/gait.json").is_file(), "{log}");

    // cam6 at 30 fps beside the others at 60: refused, both named.
    let mut mixed = paths.clone();
    mixed[6] = slow_path.to_str().unwrap().to_string();
    let o = run_videos(&mixed, &cal, &dir.path().join("mixed"), &[]);
    assert!(!o.status.success());
    let err = text(&o);
    assert!(err.contains("different frame rates") && err.contains("cam6_30fps.avi") && err.contains("30 fps"), "{err}");
}
