//! The BlazePose client against the real worker (mediapipe 0.10.14) on
//! images the synthetic renderer draws. These tests need the worker's
//! Python environment (`tools/install-pose`; `tools/test` installs it); when
//! it is missing they fail with the install hint instead of skipping.

#![allow(clippy::unwrap_used)]

use gaitrig_core::body::{Keypoint, Keypoints};
use gaitrig_core::camera::CameraModel;
use gaitrig_core::clock::SystemClock;
use gaitrig_pose::blazepose::{
    BlazePose, BlazeposeConfig, Image, Mode, PoolEvent, PoseError, PoseOptions, PoseRequest, WorkerScript,
};
use gaitrig_pose::skeleton::{Landmark, Skeleton};
use gaitrig_sim::actor::Actor;
use gaitrig_sim::synthetic::{self, render};
use std::path::PathBuf;
use std::sync::Arc;

fn rig() -> gaitrig_core::config::RigConfig {
    let p = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../firmware-config/synthetic.toml");
    gaitrig_core::config::load(&p).unwrap()
}

/// The seven rig cameras, the actor, and a renderer per camera.
struct Scene {
    ids: Vec<String>,
    cams: Vec<CameraModel>,
    actor: Actor,
    period: f64,
}

fn scene() -> Scene {
    let rig = rig();
    let fps = rig.cameras[0].mode.fps;
    let (params, frames) = synthetic::actor_for(&rig, fps);
    let actor = Actor::new(params).unwrap();
    Scene {
        ids: rig.cameras.iter().map(|c| c.id.clone()).collect(),
        cams: rig.cameras.iter().map(|c| synthetic::camera_model(&rig, c)).collect(),
        period: actor.cycle_s() / frames as f64,
        actor,
    }
}

fn jpeg_of(r: &mut render::Renderer, actor: &Actor, t: f64, seed: u64) -> Vec<u8> {
    render::encode_jpeg(r.render(&actor.mesh_at(t), seed), 90).unwrap()
}

/// A pool, or a failure that says how to install BlazePose.
fn pool(cfg: BlazeposeConfig) -> BlazePose {
    match BlazePose::start(cfg, Arc::new(SystemClock)) {
        Ok(p) => p,
        Err(e) => panic!("BlazePose is needed by this test and did not start: {e}"),
    }
}

fn config(workers: usize, mode: Mode) -> BlazeposeConfig {
    BlazeposeConfig { workers, options: PoseOptions { mode, ..PoseOptions::default() }, ..BlazeposeConfig::default() }
}

/// The actor's hips, knees, ankles, heels and toes (left, right
/// alternating) and their BlazePose ids.
fn lower() -> Vec<(usize, Keypoint)> {
    Keypoint::ALL
        .into_iter()
        .filter_map(|k| Skeleton::Blazepose.index_of(Landmark::of_keypoint(k)?).map(|i| (i, k)))
        .collect()
}

/// Median pixel distance of the lower-body landmarks from the projected
/// truth, under the better of the two left/right labellings (single views
/// swap the legs now and then; the triangulation sorts that out).
fn lower_body_px(points: &[gaitrig_pose::Point2], kp: &Keypoints, cam: &CameraModel) -> f64 {
    let lower = lower();
    let errs = |swap: bool| {
        let mut e: Vec<f64> = lower
            .iter()
            .enumerate()
            .map(|(j, &(_, k))| {
                let (id, _) = lower[if swap { j ^ 1 } else { j }];
                let (u, v) = cam.project(&kp[k.index()]).unwrap();
                ((points[id].x - u).powi(2) + (points[id].y - v).powi(2)).sqrt()
            })
            .collect();
        e.sort_by(f64::total_cmp);
        (e[4] + e[5]) / 2.0
    };
    errs(false).min(errs(true))
}

#[test]
fn the_actor_is_found_in_all_seven_cameras_near_the_projected_truth() {
    let s = scene();
    let bp = pool(config(2, Mode::Tracking));
    let mut renderers: Vec<_> = s.cams.iter().map(|c| render::Renderer::new(*c)).collect();
    let mut errors = Vec::new();
    for f in 0..3u64 {
        let t = f as f64 * s.period * 7.0;
        let reqs: Vec<PoseRequest> = renderers
            .iter_mut()
            .zip(&s.ids)
            .map(|(r, id)| PoseRequest {
                camera: id.clone(),
                frame: f,
                timestamp_us: Some(1 + (t * 1e6) as u64),
                image: Image::Jpeg(jpeg_of(r, &s.actor, t, f)),
            })
            .collect();
        let kp = s.actor.keypoints_at(t);
        for ((res, cam), id) in bp.detect_all(reqs).into_iter().zip(&s.cams).zip(&s.ids) {
            let res = res.unwrap();
            assert_eq!(res.detections.camera, *id);
            assert_eq!(res.detections.frame, f);
            assert_eq!(res.image_size, (1920, 1080));
            assert_eq!(res.detections.people.len(), 1, "{id} frame {f}: the actor is not found");
            let p = &res.detections.people[0];
            assert_eq!(p.skeleton, Skeleton::Blazepose);
            assert!(p.landmark(Landmark::LHeel).is_some() && p.landmark(Landmark::RToe).is_some());
            let e = lower_body_px(&p.points, &kp, cam);
            eprintln!("{id} frame {f}: {e:.1} px");
            errors.push(e);
            // World landmarks: metres around the hips, a leg about 0.8 m long.
            let w = p.world.as_ref().unwrap();
            let hip_mid = [0, 1, 2].map(|k| (w[23][k] + w[24][k]) / 2.0);
            assert!(hip_mid.iter().all(|c| c.abs() < 0.05), "{id}: world hips {hip_mid:?}");
            let leg = (0..3).map(|k| (w[23][k] - w[27][k]).powi(2)).sum::<f64>().sqrt();
            assert!((0.6..1.0).contains(&leg), "{id}: world hip-ankle {leg:.2} m");
        }
        // Tracking: each camera's stream was made once, on its first frame.
        assert_eq!(bp.stats().served, 7 * (f + 1));
    }
    // Per image: the median distance of the ten lower-body landmarks from
    // the projected truth (better left/right labelling). Measured over
    // these 21 images (1080p): median 15 px, worst 60 px (cam6, whose legs
    // overlap in that frame).
    errors.sort_by(f64::total_cmp);
    let (median, worst) = (errors[errors.len() / 2], errors[errors.len() - 1]);
    eprintln!("lower-body error per image: median {median:.1} px, worst {worst:.1} px");
    assert!(median < 25.0, "median lower-body error {median:.1} px");
    assert!(worst < 90.0, "worst lower-body error {worst:.1} px");
    let st = bp.shutdown();
    assert!(st.events.is_empty() && st.lost == 0 && st.refused == 0, "{st:?}");
}

#[test]
fn a_missing_interpreter_is_an_error_that_says_how_to_install() {
    let cfg = BlazeposeConfig { python: "/nonexistent/pose-venv/bin/python3".into(), ..config(1, Mode::Static) };
    let e = BlazePose::start(cfg, Arc::new(SystemClock)).unwrap_err();
    assert!(matches!(e, PoseError::NotInstalled { .. }), "{e:?}");
    let msg = e.to_string();
    assert!(msg.contains("/nonexistent/pose-venv/bin/python3") && msg.contains("tools/install-pose"), "{msg}");
}

#[test]
fn a_python_without_mediapipe_fails_at_startup_with_the_install_hint() {
    // A fresh venv has no mediapipe (and no numpy, no OpenCV).
    let dir = tempfile::tempdir().unwrap();
    let st = std::process::Command::new("python3")
        .args(["-m", "venv", "--without-pip"])
        .arg(dir.path())
        .status()
        .expect("python3 (Debian: python3, python3-venv) is needed by this test");
    assert!(st.success());
    let cfg = BlazeposeConfig { python: dir.path().join("bin/python3"), ..config(1, Mode::Static) };
    let e = BlazePose::start(cfg, Arc::new(SystemClock)).unwrap_err();
    let msg = e.to_string();
    assert!(matches!(e, PoseError::Startup { .. }), "{e:?}");
    assert!(msg.contains("exit status: 3") && msg.contains("tools/install-pose"), "{msg}");
}

#[test]
fn a_missing_worker_script_is_an_error_naming_it() {
    let cfg = BlazeposeConfig {
        script: WorkerScript::File("/nonexistent/gaitpose_worker.py".into()),
        ..config(1, Mode::Static)
    };
    let e = BlazePose::start(cfg, Arc::new(SystemClock)).unwrap_err();
    assert!(e.to_string().contains("/nonexistent/gaitpose_worker.py"), "{e}");
}

#[test]
fn a_corrupt_jpeg_and_an_empty_scene_are_answered_and_the_rest_goes_on() {
    let s = scene();
    let bp = pool(config(1, Mode::Tracking));
    let mut r = render::Renderer::new(s.cams[0]);
    let good = jpeg_of(&mut r, &s.actor, 0.0, 1);
    // Truncated in the middle of its entropy-coded data, then garbage.
    let mut corrupt = good[..good.len() / 3].to_vec();
    corrupt.extend_from_slice(&[0xde, 0xad, 0xbe, 0xef]);
    let nobody = {
        let mut empty = s.actor.mesh_at(0.0);
        empty.mesh.triangles.clear();
        render::encode_jpeg(r.render(&empty, 2), 90).unwrap()
    };
    let req = |frame, image| PoseRequest { camera: "cam0".into(), frame, timestamp_us: None, image };
    let out = bp.detect_all([
        req(1, Image::Jpeg(good.clone())),
        req(2, Image::Jpeg(b"not a jpeg at all".to_vec())),
        req(3, Image::Jpeg(corrupt)),
        req(4, Image::Jpeg(nobody)),
        req(5, Image::Jpeg(good)),
    ]);
    assert_eq!(out[0].as_ref().unwrap().detections.people.len(), 1);
    let e = out[1].as_ref().unwrap_err();
    assert!(matches!(e, PoseError::Refused { .. }), "{e:?}");
    assert!(e.to_string().starts_with("camera cam0 frame 2:"), "{e}");
    assert_eq!(e.frame(), Some(("cam0", 2)));
    // libjpeg may decode a truncated JPEG partly (grey below the cut) or refuse it.
    match &out[2] {
        Ok(r) => assert_eq!(r.detections.frame, 3),
        Err(e) => assert!(e.to_string().starts_with("camera cam0 frame 3:"), "{e}"),
    }
    let empty = out[3].as_ref().unwrap();
    assert!(empty.detections.people.is_empty() && empty.image_landmarks.is_empty(), "somebody in an empty lab");
    assert_eq!(out[4].as_ref().unwrap().detections.people.len(), 1, "the stream goes on after bad frames");
    let st = bp.shutdown();
    assert!(st.refused >= 1 && st.lost == 0 && st.events.is_empty(), "{st:?}");
}

#[test]
fn the_person_mask_covers_the_actor_at_the_chosen_scale() {
    let s = scene();
    let mut cfg = config(1, Mode::Static);
    cfg.options.decode_reduce = 2;
    cfg.options.mask_downscale = Some(4);
    let bp = pool(cfg);
    let mut r = render::Renderer::new(s.cams[2]);
    let t = 0.3;
    let res = bp
        .detect(PoseRequest {
            camera: "cam2".into(),
            frame: 9,
            timestamp_us: None,
            image: Image::Jpeg(jpeg_of(&mut r, &s.actor, t, 3)),
        })
        .unwrap();
    let m = res.mask.expect("a mask was asked for");
    assert_eq!((m.width(), m.height(), m.scale()), (480, 270, 4.0));
    let kp = s.actor.keypoints_at(t);
    for k in [Keypoint::Pelvis, Keypoint::LKnee, Keypoint::RKnee] {
        let (u, v) = s.cams[2].project(&kp[k.index()]).unwrap();
        assert!(m.is_person(u, v), "{k:?} at ({u:.0}, {v:.0}) is not in the mask");
    }
    // The actor is a small part of a 78-degree view; the corners are lab.
    assert!((0.005..0.2).contains(&m.person_fraction()), "{}", m.person_fraction());
    assert!(!m.is_person(5.0, 5.0) && !m.is_person(1914.0, 5.0));
}

fn kill(pid: u32) {
    assert!(pid > 0);
    let st = std::process::Command::new("kill").args(["-9", &pid.to_string()]).status().unwrap();
    assert!(st.success());
}

#[test]
fn a_worker_that_dies_fails_only_its_frames_in_flight_and_is_restarted_once_then_retired() {
    let s = scene();
    let bp = pool(config(2, Mode::Tracking));
    let mut r = render::Renderer::new(s.cams[1]);
    let img = jpeg_of(&mut r, &s.actor, 0.1, 1);
    let req = |camera: &str, frame| PoseRequest {
        camera: camera.into(),
        frame,
        timestamp_us: None,
        image: Image::Jpeg(img.clone()),
    };
    // Warm both cameras up: cam1 and cam2 land on different workers.
    for out in bp.detect_all([req("cam1", 0), req("cam2", 0)]) {
        out.unwrap();
    }
    let victim = bp.detect(req("cam1", 1)).unwrap().worker;
    let other = 1 - victim;
    // Frames in flight on the victim when it is killed fail, naming camera
    // and frame; cam2 on the other worker is untouched.
    let tickets: Vec<_> = (2..6).map(|f| bp.submit(req("cam1", f))).collect();
    let t2 = bp.submit(req("cam2", 1));
    let victim_pid_before = bp.worker_pids()[victim];
    kill(victim_pid_before);
    let mut died = 0;
    for t in tickets {
        match t.wait() {
            Ok(r) => assert_eq!(r.detections.camera, "cam1"),
            Err(e) => {
                assert!(matches!(e, PoseError::WorkerDied { worker, .. } if worker == victim), "{e:?}");
                assert!(e.to_string().starts_with("camera cam1 frame "), "{e}");
                died += 1;
            }
        }
    }
    assert!(died >= 1, "no frame was in flight on the killed worker");
    assert_eq!(t2.wait().unwrap().worker, other);
    // A restarted worker serves cam1 again.
    let again = bp.detect(req("cam1", 10)).unwrap();
    assert_eq!(again.worker, victim);
    let victim_pid = bp.worker_pids()[victim];
    assert!(victim_pid != victim_pid_before && victim_pid != 0);
    assert!(
        matches!(bp.stats().events.as_slice(), [PoolEvent::Restarted { worker, reason }]
        if *worker == victim && reason.contains("signal: 9")),
        "{:?}",
        bp.stats().events
    );
    // A second death retires it; its camera moves to the other worker.
    kill(victim_pid);
    let mut moved = None;
    for f in 11..40 {
        match bp.detect(req("cam1", f)) {
            Ok(r) => {
                moved = Some(r.worker);
                break;
            }
            Err(e) => assert!(e.frame().is_some(), "{e}"),
        }
        std::thread::sleep(std::time::Duration::from_millis(50));
    }
    assert_eq!(moved, Some(other));
    let st = bp.shutdown();
    assert_eq!((st.workers, st.live), (2, 1));
    assert!(matches!(st.events.last(), Some(PoolEvent::Retired { worker, .. }) if *worker == victim), "{st:?}");
}

#[test]
fn with_every_worker_gone_requests_fail_with_no_workers() {
    let s = scene();
    let bp = pool(config(1, Mode::Static));
    let mut r = render::Renderer::new(s.cams[0]);
    let img = jpeg_of(&mut r, &s.actor, 0.0, 1);
    let req = |frame| PoseRequest { camera: "cam0".into(), frame, timestamp_us: None, image: Image::Jpeg(img.clone()) };
    bp.detect(req(0)).unwrap();
    for round in 0..2 {
        let pid = bp.worker_pids()[0];
        kill(pid);
        // Until the pool notices, a request may still be lost in the dead
        // worker; then the restart (round 0) or the retirement (round 1).
        let done = |p: u32| if round == 0 { p != pid && p != 0 } else { p == 0 && bp.stats().live == 0 };
        for f in 1..1000 {
            if done(bp.worker_pids()[0]) {
                break;
            }
            if let Err(e) = bp.detect(req(f)) {
                assert!(e.frame() == Some(("cam0", f)), "{e}");
            }
            std::thread::sleep(std::time::Duration::from_millis(20));
        }
        assert!(done(bp.worker_pids()[0]), "round {round}: pids {:?}, {:?}", bp.worker_pids(), bp.stats());
    }
    let e = bp.detect(req(200)).unwrap_err();
    assert!(matches!(e, PoseError::NoWorkers { .. }), "{e:?}");
    assert!(e.to_string().starts_with("camera cam0 frame 200:"), "{e}");
    assert_eq!(bp.shutdown().live, 0);
}
