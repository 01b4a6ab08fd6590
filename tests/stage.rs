//! `gaitstage run`: the stage as a process, on a recording of the synthetic
//! rig and live on a running gaitd, through to the gait report.
#![allow(clippy::unwrap_used)]

mod common;

use common::*;
use std::path::Path;
use std::process::{Command, Output};
use std::time::Duration;

fn gaitstage(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_gaitstage")).args(args).output().unwrap()
}

fn json(p: &Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(p).unwrap_or_else(|e| panic!("{e}: {}", p.display()))).unwrap()
}

/// The synthetic rig's cadence (steps/min) at 60 fps, as the digital actor rounds it.
fn rig_cadence(config: &Path) -> f64 {
    let rig = gaitrig::config::load(config).unwrap();
    gaitrig::source::synthetic::actor_for(&rig, 60).0.cadence_steps_per_min
}

fn check_report(out: &Path, cadence: f64) -> serde_json::Value {
    let g = json(&out.join("report/gait.json"));
    let got = g["parameters"]["cadence_steps_per_min"].as_f64().unwrap_or_else(|| panic!("no cadence: {g}"));
    assert!((got - cadence).abs() / cadence < 0.02, "cadence {got} vs the actor's {cadence}");
    let cycles = g["cycles"].as_array().unwrap();
    for side in ["left", "right"] {
        assert!(cycles.iter().any(|c| c["side"].as_str().is_some_and(|s| s.eq_ignore_ascii_case(side))), "{cycles:?}");
    }
    for f in ["gait.c3d", "angles.csv", "footprint.csv", "cycles.csv", "angles.mot"] {
        assert!(out.join("report").join(f).exists(), "{f} missing");
    }
    g
}

#[test]
fn run_on_a_recording_of_the_synthetic_rig_ends_with_the_gait_report() {
    let dir = tempfile::tempdir().unwrap();
    let config = write_rig(dir.path(), |t| small_mode(t, 320, 180, 3));
    // A calibration next to rig.toml (the synthetic lenses' truth): gaitd
    // undistorts with it, and the recording starts with it.
    let rig = gaitrig::config::load(&config).unwrap();
    let mut cal = gaitrig::calib::store::Calibration::default();
    for cam in &rig.cameras {
        let m = gaitrig::source::synthetic::camera_model(&rig, cam);
        cal.upsert(gaitrig::calib::store::CameraCalibration::new(
            &cam.id,
            &m.intrinsics,
            &m.distortion,
            0.0,
            0,
            "test",
        ));
    }
    gaitrig::calib::store::save(&cal, &dir.path().join("calibration.toml")).unwrap();
    let d = Gaitd::spawn(dir.path(), &config, &prefix("stage-rec"));
    let file = dir.path().join("trial.mcap");
    let o = d.ctl(&["start", "--record", file.to_str().unwrap()]);
    assert!(o.status.success(), "{}", text(&o));
    std::thread::sleep(Duration::from_millis(3800));
    assert!(d.ctl(&["stop"]).status.success());
    assert_eq!(d.shutdown().code(), Some(0));
    let i: serde_json::Value =
        serde_json::from_slice(&gaitctl(&["inspect", "--json", file.to_str().unwrap()]).stdout).unwrap();
    assert_eq!(i["calibrated_cameras"], serde_json::json!(["cam0", "cam1", "cam2"]), "{i}");
    assert!(i["framesets"].as_u64().unwrap() > 200, "{i}");

    let out = dir.path().join("stage");
    let o = gaitstage(&["run", "--recording", file.to_str().unwrap(), "--out", out.to_str().unwrap(), "--stride", "2"]);
    assert!(o.status.success(), "{}", text(&o));
    let run = json(&out.join("run.json"));
    let framesets = run["keyframes"]["framesets"].as_u64().unwrap();
    assert!(framesets >= 200, "{run}");
    assert_eq!(run["keyframes"]["keyframes"].as_u64().unwrap(), framesets.div_ceil(2), "{run}");
    assert_eq!(run["ara"]["failed"].as_array().unwrap().len(), 0, "{run}");
    assert!(run["input"]["complete"].as_u64().unwrap() >= framesets - 2, "{run}");
    // The ARA's images are the bytes the cameras sent: JPEGs of the mode's size.
    let img = std::fs::read(out.join("keyframes/frame_000000/cam0.jpg")).unwrap();
    assert_eq!(gaitrig::source::mjpeg::dimensions(&img), Some((320, 180)));
    let g = check_report(&out, rig_cadence(&config));
    // Every CSV the stage wrote, as pandas reads it.
    let cols = |c: &str| c.split(',').map(String::from).collect::<Vec<_>>();
    let n = check_csvs_with_pandas(&out, &|name| match name {
        "footprint.csv" => Some(cols("frame,time_s,left_area_cm2,left_pct,right_area_cm2,right_pct")),
        "angles.csv" => Some(cols(
            "frame,time_s,l_hip_flexion_deg,l_knee_flexion_deg,l_ankle_dorsiflexion_deg,r_hip_flexion_deg,r_knee_flexion_deg,r_ankle_dorsiflexion_deg",
        )),
        "cycles.csv" => {
            Some(cols("side,cycle,start_s,end_s,cycle_pct,hip_flexion_deg,knee_flexion_deg,ankle_dorsiflexion_deg"))
        }
        "keypoints.csv" => Some(cols("frame,time_s,name,x,y,z")),
        _ => None,
    });
    if n > 0 {
        let frames = g["input"]["frames"].as_u64().unwrap() as usize;
        let r = pandas_read(&[out.join("report/footprint.csv"), out.join("report/angles.csv")]).unwrap();
        assert_eq!((r[0].1, r[1].1), (frames, frames), "one row per frame");
    }

    // With the calibration the ARA gets undistorted images of the same size,
    // different from the raw frames.
    let und = dir.path().join("stage-undistorted");
    let cal = dir.path().join("calibration.toml");
    let o = gaitstage(&[
        "run",
        "--recording",
        file.to_str().unwrap(),
        "--out",
        und.to_str().unwrap(),
        "--calibration",
        cal.to_str().unwrap(),
        "--framesets",
        "130",
    ]);
    assert!(o.status.success(), "{}", text(&o));
    let fixed = std::fs::read(und.join("keyframes/frame_000000/cam0.jpg")).unwrap();
    assert_eq!(gaitrig::source::mjpeg::dimensions(&fixed), Some((320, 180)));
    assert_ne!(fixed, img, "undistorted, not the raw frame");
    let run = json(&und.join("run.json"));
    assert_eq!(run["undistorted"], true, "{run}");
    assert_eq!(run["raw_cameras"], serde_json::json!([]), "{run}");
}

#[test]
fn run_live_takes_framesets_from_a_running_gaitd() {
    let dir = tempfile::tempdir().unwrap();
    let config = write_rig(dir.path(), |t| small_mode(t, 320, 180, 3));
    let d = Gaitd::spawn(dir.path(), &config, &prefix("stage-live"));
    let o = d.ctl(&["start"]);
    assert!(o.status.success(), "{}", text(&o));
    let out = dir.path().join("live");
    let o = gaitstage(&[
        "run",
        "--live",
        "--config",
        config.to_str().unwrap(),
        "--service-prefix",
        &d.prefix,
        "--framesets",
        "240",
        "--stride",
        "2",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", text(&o));
    let _ = d.ctl(&["stop"]);
    let run = json(&out.join("run.json"));
    assert_eq!(run["keyframes"]["framesets"].as_u64(), Some(240), "{run}");
    // Every image of every frameset is there, or counted as missing (under
    // heavy load a subscriber buffer can overflow; then it is reported).
    let not_found = run["input"]["images_not_found"].as_u64().unwrap();
    assert!(not_found <= 3, "{run}");
    assert!(run["keyframes"]["missing_images"].as_u64().unwrap() <= not_found, "{run}");
    check_report(&out, rig_cadence(&config));
}

#[test]
fn run_on_a_garbage_recording_names_the_file() {
    let dir = tempfile::tempdir().unwrap();
    let bad = dir.path().join("garbage.mcap");
    std::fs::write(&bad, b"not an mcap file at all").unwrap();
    let o = gaitstage(&["run", "--recording", bad.to_str().unwrap(), "--out", dir.path().join("o").to_str().unwrap()]);
    assert!(!o.status.success());
    assert!(text(&o).contains("garbage.mcap"), "{}", text(&o));
}
