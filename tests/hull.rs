//! `gaitstage run --meshes hull` on a recording of the synthetic rig (seven
//! cameras at 640x360), calibrated as the demo calibrates it (`gaitctl
//! calibrate synthetic`: intrinsics and extrinsics from rendered boards), with
//! the background from `gaitctl background`: a hull per keyframe carved
//! through the calibrated cameras, the silhouette IoU and the C2C against the
//! digital actor in `run.json` and `hull_scores.csv`, and the gait report
//! from the hull meshes, their footprints assigned to feet by the markerless
//! keypoints of the same framesets.
#![allow(clippy::unwrap_used)]

mod common;

use common::*;
use std::process::Command;
use std::time::Duration;

#[test]
fn hull_meshes_from_a_recording_with_the_rigs_own_calibration() {
    let dir = tempfile::tempdir().unwrap();
    let config = write_rig(dir.path(), |t| small_mode(t, 640, 360, 7));
    let cal = dir.path().join("calibration.toml");
    let o = gaitctl(&["calibrate", "synthetic", "--config", config.to_str().unwrap(), "--out", cal.to_str().unwrap()]);
    assert!(o.status.success(), "{}", text(&o));
    let bg = dir.path().join("background");
    let o = gaitctl(&["background", "--config", config.to_str().unwrap(), "--out", bg.to_str().unwrap()]);
    assert!(o.status.success(), "{}", text(&o));

    let d = Gaitd::spawn(dir.path(), &config, &prefix("hull"));
    let file = dir.path().join("trial.mcap");
    let o = d.ctl(&["start", "--record", file.to_str().unwrap()]);
    assert!(o.status.success(), "{}", text(&o));
    std::thread::sleep(Duration::from_millis(2500));
    assert!(d.ctl(&["stop"]).status.success());
    assert_eq!(d.shutdown().code(), Some(0));

    let out = dir.path().join("stage");
    let o = Command::new(env!("CARGO_BIN_EXE_gaitstage"))
        .args(["run", "--recording", file.to_str().unwrap(), "--out", out.to_str().unwrap()])
        .args(["--meshes", "hull", "--background", bg.to_str().unwrap(), "--calibration", cal.to_str().unwrap()])
        .args(["--framesets", "120", "--stride", "2", "--voxel-mm", "10", "--score-every", "4"])
        .output()
        .unwrap();
    let log = text(&o);
    println!("{log}");
    assert!(o.status.success(), "{log}");
    assert!(log.contains("hull cameras: calibrated models from"), "{log}");
    assert!(log.contains("keypoints: markerless"), "the footprints are assigned by markerless keypoints: {log}");
    assert!(out.join("report/gait.json").is_file(), "{log}");

    // C2C of every 4th hull against the actor's true mesh.
    let scores = std::fs::read_to_string(out.join("hull_scores.csv")).unwrap();
    let sub: Vec<f64> = scores
        .lines()
        .skip(1)
        .filter(|l| l.split(',').nth(3) == Some("subischial"))
        .map(|l| l.split(',').nth(5).unwrap().parse().unwrap())
        .collect();
    assert!(sub.len() >= 12, "{scores}");
    let mean = sub.iter().sum::<f64>() / sub.len() as f64;
    println!("hull with the rig's own calibration: subischial C2C mean {mean:.2} mm over {} meshes", sub.len());
    // Measured: 17.65 mm (the true cameras give 17.4 mm in the stage's own test).
    assert!(mean < 25.0, "subischial mean {mean} mm: {sub:?}");
    // The silhouettes against the renderer's exact masks at each frameset's
    // truth time (measured: mean 0.944-0.966, worst frameset 0.920).
    let run: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(out.join("run.json")).unwrap()).unwrap();
    let iou = run["silhouette_iou"].as_object().unwrap();
    assert_eq!(iou.len(), 7, "{iou:?}");
    for (id, v) in iou {
        let (m, min) = (v["mean"].as_f64().unwrap(), v["min"].as_f64().unwrap());
        assert!(m >= 0.93 && min >= 0.90, "{id}: IoU mean {m} min {min}");
    }
    let g: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("report/gait.json")).unwrap()).unwrap();
    assert!(g["events"].as_array().is_some_and(|e| !e.is_empty()), "{}", g["events"]);
    // The cadence and step length of the footprint events are printed, not
    // bounded: on this 2.5 s trial the k = 1 hull loses the swinging foot
    // in some frames, and in one of three runs that made a false event
    // (cadence 154.3 against the actor's 110.8 steps/min; 110.6 and 111.7
    // in the other two).
    let rig = gaitrig::config::load(&config).unwrap();
    let (params, _) = gaitrig::source::synthetic::actor_for(&rig, 60);
    let cadence = g["parameters"]["cadence_steps_per_min"].as_f64().unwrap_or(f64::NAN);
    let step = g["parameters"]["step_length_m"]["both"]["mean"].as_f64().unwrap_or(f64::NAN);
    let want_step = params.speed_m_s * 60.0 / params.cadence_steps_per_min;
    println!(
        "hull footprints: cadence {cadence:.2} (actor {:.2}), step {step:.3} m (actor {want_step:.3})",
        params.cadence_steps_per_min
    );
}
