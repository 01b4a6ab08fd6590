//! The exports of a small stage output directory written here (a walking
//! stick figure with box feet, two cameras), read back with readers we did
//! not write: the `gltf` crate for trial.glb, the `mcap` crate and prost for
//! analysis.mcap.
#![allow(clippy::unwrap_used)]

use std::path::Path;

use gaitrig_core::body::{GaitEvent, Keypoint, Side};
use gaitrig_core::camera::{CameraModel, CameraPose, Distortion, Intrinsics};
use gaitrig_gait::events::Event;
use gaitrig_viz::cameras::{LensSource, PoseSource, ViewCamera};
use gaitrig_viz::clock::{FrameStamp, FramesetStamp, TrialClock};
use gaitrig_viz::frame::{from_gltf, to_gltf};
use gaitrig_viz::overlay::Keypoints2dSource;
use gaitrig_viz::{ExportInputs, ExportOptions, export};
use nalgebra::{Point3, UnitQuaternion, Vector3};

const FPS: f64 = 60.0;
const FRAMES: u64 = 90;

/// A keypoint at time t: a figure walking in place, feet sliding back in stance.
fn keypoint(k: Keypoint, t: f64) -> Point3<f64> {
    let w = std::f64::consts::TAU; // one stride per second
    let (y, phase) = match k.side() {
        Some(Side::Left) => (0.1, 0.0),
        Some(Side::Right) => (-0.1, 0.5),
        None => (0.0, 0.0),
    };
    let s = (w * (t + phase)).sin();
    let lift = (w * (t + phase)).cos().max(0.0) * 0.08;
    match k {
        Keypoint::Pelvis => Point3::new(0.0, 0.0, 0.95 + 0.01 * (2.0 * w * t).cos()),
        Keypoint::LHip | Keypoint::RHip => Point3::new(0.0, y, 0.92),
        Keypoint::LKnee | Keypoint::RKnee => Point3::new(0.15 * s, y, 0.5 + 0.3 * lift),
        Keypoint::LAnkle | Keypoint::RAnkle => Point3::new(0.3 * s, y, 0.08 + lift),
        Keypoint::LHeel | Keypoint::RHeel => Point3::new(0.3 * s - 0.05, y, lift),
        Keypoint::LToe | Keypoint::RToe => Point3::new(0.3 * s + 0.2, y, lift),
    }
}

fn t_of(f: u64) -> f64 {
    f as f64 / FPS
}

/// Writes a stage output directory like `gaitstage run`'s.
fn write_stage(dir: &Path) -> Vec<Event> {
    let staged = dir.join("staged");
    let meshes = staged.join("meshes");
    let report = dir.join("report");
    for d in [&meshes, &report] {
        std::fs::create_dir_all(d).unwrap();
    }
    let mut csv = String::from("frame,time_s,name,x,y,z\n");
    let mut angles = String::from(
        "frame,time_s,l_hip_flexion_deg,l_knee_flexion_deg,l_ankle_dorsiflexion_deg,r_hip_flexion_deg,r_knee_flexion_deg,r_ankle_dorsiflexion_deg\n",
    );
    let mut fp = String::from("frame,time_s,left_area_cm2,left_pct,right_area_cm2,right_pct\n");
    for f in 0..FRAMES {
        let t = t_of(f);
        for k in Keypoint::ALL {
            let p = keypoint(k, t);
            csv.push_str(&format!("{f},{t:.6},{},{},{},{}\n", k.name(), p.x, p.y, p.z));
        }
        let knee = 30.0 * (std::f64::consts::TAU * t).sin();
        angles.push_str(&format!("{f},{t:.6},1,{knee:.6},3,4,,6\n"));
        // Two box feet, on the floor when the heel is.
        let mut parts = Vec::new();
        let mut area = [0.0; 2];
        for (s, side) in [Side::Left, Side::Right].into_iter().enumerate() {
            let h = keypoint(gaitrig_core::body::heel(side), t);
            let toe = keypoint(gaitrig_core::body::toe(side), t);
            let z0 = if h.z < 0.001 { -0.002 } else { h.z };
            parts.push(gaitrig_gait::footprint::test_box(
                Point3::new(h.x, h.y - 0.04, z0),
                Point3::new(toe.x, h.y + 0.04, z0 + 0.06),
            ));
            if h.z < 0.001 {
                area[s] = (toe.x - h.x) * 0.08 * 1e4;
            }
        }
        fp.push_str(&format!("{f},{t:.6},{},{},{},{}\n", area[0], area[0] / 2.0, area[1], area[1] / 2.0));
        let n = parts[0].vertices.len() as u32;
        let mut m = parts[0].clone();
        m.vertices.extend(parts[1].vertices.iter());
        m.triangles.extend(parts[1].triangles.iter().map(|t| t.map(|i| i + n)));
        gaitrig_mesh::io::write_obj(&meshes.join(format!("frame_{f:06}.obj")), &m).unwrap();
    }
    std::fs::write(staged.join("keypoints.csv"), csv).unwrap();
    std::fs::write(report.join("angles.csv"), angles).unwrap();
    std::fs::write(report.join("footprint.csv"), fp).unwrap();
    // Stance of the left foot: heel on the floor when cos(w t) <= 0, t in [0.25, 0.75] mod 1.
    let mut events = Vec::new();
    for (side, shift) in [(Side::Left, 0.0), (Side::Right, 0.5)] {
        for c in -1..2 {
            for (ev, at) in [(GaitEvent::IC, 0.25), (GaitEvent::TO, 0.75)] {
                let t: f64 = c as f64 + at - shift;
                if (0.0..t_of(FRAMES - 1)).contains(&t) {
                    events.push(Event { side, event: ev, t, frame: (t * FPS).round() as u64 });
                }
            }
        }
    }
    let gait = serde_json::json!({
        "format": "gaitrig.gait", "version": 1,
        "input": { "keypoints": staged.join("keypoints.csv"), "meshes": meshes, "frames": FRAMES, "fps": FPS, "duration_s": t_of(FRAMES - 1) },
        "event_method": "footprint",
        "events": events,
        "phases": [],
        "parameters": { "cadence_steps_per_min": 120.0, "stride_time_s": { "left": {"mean": 1.0, "sd": 0.0, "n": 1}, "right": null, "both": null, "symmetry_index_pct": null } },
        "cycles": [], "normative": {}, "footprint": { "full_contact_cm2_left": 200.0, "full_contact_cm2_right": 200.0, "contact_height_m": 0.005 },
        "problems": [],
    });
    std::fs::write(report.join("gait.json"), serde_json::to_string_pretty(&gait).unwrap()).unwrap();
    events
}

fn cameras() -> Vec<ViewCamera> {
    [("front", 0.0), ("left", 90.0)]
        .into_iter()
        .map(|(id, a)| ViewCamera {
            id: id.into(),
            model: CameraModel {
                intrinsics: Intrinsics::from_hfov(640, 360, 70.0),
                distortion: Distortion { k1: -0.05, ..Distortion::default() },
                pose: CameraPose::on_rig(a, 1.0, 2.5, 0.9),
            },
            lens: LensSource::Synthetic,
            pose: PoseSource::RigNominal,
        })
        .collect()
}

/// A recorded clock: ticks every 1/60 s from 10 s; the second camera misses frame 5.
fn clock() -> TrialClock {
    let framesets = (0..FRAMES)
        .map(|f| {
            let tick = 10_000_000_000 + f * 16_666_667;
            let cam = |c: u64| FrameStamp {
                log_time_ns: tick + 1000 * c,
                timestamp_ns: (tick + 1000 * c) as i64 + 7_000_000_000_000,
            };
            FramesetStamp { tick_mono_ns: tick, cameras: vec![Some(cam(0)), (f != 5).then(|| cam(1))] }
        })
        .collect();
    TrialClock::new(vec!["front".into(), "left".into()], framesets)
}

#[test]
fn the_exports_read_back_with_the_gltf_and_mcap_crates() {
    let dir = tempfile::tempdir().unwrap();
    let events = write_stage(dir.path());
    let cams = cameras();
    let clock = clock();
    // A budget of 10 meshes.
    let m = gaitrig_mesh::io::read_mesh(&dir.path().join("staged/meshes/frame_000000.obj")).unwrap();
    let opts = ExportOptions { mesh_budget_bytes: gaitrig_viz::meshes::mesh_bytes(&m) * 10 };
    let inputs = ExportInputs {
        stage_dir: dir.path(),
        cameras: &cams,
        clock: &clock,
        keypoints2d: Keypoints2dSource::Projected,
    };
    let done = export(&inputs, &opts).unwrap();
    assert_eq!((done.meshes.available, done.meshes.chosen), (FRAMES as usize, 10));
    // One footprint per stance within the trial: left [0.25, 0.75] and [1.25, end],
    // right [start, 0.25] (the trial starts in its stance) and [0.75, 1.25].
    assert_eq!(done.footprints, 4, "{done:?}");

    // trial.glb through the gltf crate.
    let bytes = std::fs::read(&done.glb).unwrap();
    let g = gltf::Gltf::from_slice(&bytes).unwrap();
    let blob = g.blob.as_deref().unwrap();
    let doc = &g.document;
    let node = |name: &str| doc.nodes().find(|n| n.name() == Some(name)).unwrap_or_else(|| panic!("node {name}"));
    let anim = doc.animations().next().unwrap();
    let channels = |n: &gltf::Node<'_>, prop: gltf::animation::Property| {
        let ch =
            anim.channels().find(|c| c.target().node().index() == n.index() && c.target().property() == prop).unwrap();
        let r = ch.reader(|_| Some(blob));
        let t: Vec<f32> = r.read_inputs().unwrap().collect();
        let v: Vec<Vec<f32>> = match r.read_outputs().unwrap() {
            gltf::animation::util::ReadOutputs::Translations(it) => it.map(|v| v.to_vec()).collect(),
            gltf::animation::util::ReadOutputs::Scales(it) => it.map(|v| v.to_vec()).collect(),
            gltf::animation::util::ReadOutputs::Rotations(r) => r.into_f32().map(|v| v.to_vec()).collect(),
            _ => panic!("unexpected output"),
        };
        (t, v, ch.sampler().interpolation())
    };
    // Every keypoint at every frame is the CSV's, in glTF coordinates.
    for k in Keypoint::ALL {
        let (t, v, interp) = channels(&node(k.name()), gltf::animation::Property::Translation);
        assert_eq!(interp, gltf::animation::Interpolation::Linear);
        assert_eq!(t.len(), FRAMES as usize);
        for f in [0, 17, FRAMES - 1] {
            let want = to_gltf(&keypoint(k, t_of(f)));
            let got = &v[f as usize];
            let back = from_gltf([got[0] as f64, got[1] as f64, got[2] as f64]);
            assert!((back - keypoint(k, t_of(f))).norm() < 1e-6, "{} frame {f}: {got:?} vs {want:?}", k.name());
            assert!((t[f as usize] as f64 - t_of(f)).abs() < 1e-6);
        }
    }
    // A bone runs from its first keypoint to its second at any frame.
    let bone = node("bone_l_knee_l_ankle");
    let (t, tr, _) = channels(&bone, gltf::animation::Property::Translation);
    let (_, rot, _) = channels(&bone, gltf::animation::Property::Rotation);
    let (_, sc, _) = channels(&bone, gltf::animation::Property::Scale);
    for f in [3usize, 44] {
        let q = UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(
            rot[f][3] as f64,
            rot[f][0] as f64,
            rot[f][1] as f64,
            rot[f][2] as f64,
        ));
        let end = Vector3::new(tr[f][0] as f64, tr[f][1] as f64, tr[f][2] as f64)
            + q * Vector3::new(0.0, sc[f][1] as f64, 0.0);
        let want = Vector3::from(to_gltf(&keypoint(Keypoint::LAnkle, t[f] as f64)));
        assert!((end - want).norm() < 1e-5, "frame {f}: {end} vs {want}");
    }
    // One keyframe mesh shown at any time.
    let meshes: Vec<_> = doc.nodes().filter(|n| n.name().is_some_and(|s| s.starts_with("mesh_"))).collect();
    assert_eq!(meshes.len(), 10);
    for f in 0..FRAMES {
        let t = t_of(f) as f32;
        let shown = meshes
            .iter()
            .filter(|n| {
                let (times, v, interp) = channels(n, gltf::animation::Property::Scale);
                assert_eq!(interp, gltf::animation::Interpolation::Step);
                let i = times.partition_point(|&x| x <= t).max(1) - 1;
                v[i][0] == 1.0
            })
            .count();
        assert_eq!(shown, 1, "frame {f}");
    }
    // Cameras at their poses: the glTF camera's view axis points at the aim point.
    let cam = node("left");
    assert!(cam.camera().is_some());
    let (tr, q, _) = cam.transform().decomposed();
    let q =
        UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(q[3] as f64, q[0] as f64, q[1] as f64, q[2] as f64));
    let view = q * -Vector3::z();
    let aim =
        Vector3::from(to_gltf(&Point3::new(0.0, 0.0, 0.9))) - Vector3::new(tr[0] as f64, tr[1] as f64, tr[2] as f64);
    assert!(view.angle(&aim) < 1e-5, "{view} vs {aim}");
    let camera = cam.camera().unwrap();
    let gltf::camera::Projection::Perspective(p) = camera.projection() else { panic!() };
    assert!((p.aspect_ratio().unwrap() - 640.0 / 360.0).abs() < 1e-6);
    // The extras.
    let scene = doc.default_scene().unwrap();
    let x: serde_json::Value = serde_json::from_str(scene.extras().as_ref().unwrap().get()).unwrap();
    let x = &x["gaitrig"];
    assert_eq!(x["format"], "gaitrig.trial");
    assert_eq!(x["events"].as_array().unwrap().len(), events.len());
    assert!(x["events"].as_array().unwrap().iter().any(|e| e["marker"] == "IC_L"));
    assert_eq!(x["series"]["l_knee_flexion_deg"].as_array().unwrap().len(), FRAMES as usize);
    assert_eq!(x["series"]["r_knee_flexion_deg"][0], serde_json::Value::Null);
    assert_eq!(x["parameters"][0]["label"], "cadence (steps/min)");
    assert_eq!(x["cameras"].as_array().unwrap().len(), 2);
    assert_eq!(x["footprints"].as_array().unwrap().len(), done.footprints);
    let fp0 = node(x["footprints"][0]["node"].as_str().unwrap());
    assert_eq!(fp0.mesh().unwrap().primitives().next().unwrap().material().name(), Some("footprint_left"));

    // analysis.mcap through the mcap crate, the messages through prost.
    use prost::Message as _;
    let data = std::fs::read(&done.mcap).unwrap();
    let mut counts = std::collections::BTreeMap::<String, u64>::new();
    let mut annotations = Vec::new();
    let mut skeleton_times = Vec::new();
    for m in mcap::MessageStream::new(&data).unwrap() {
        let m = m.unwrap();
        *counts.entry(m.channel.topic.clone()).or_default() += 1;
        let schema = m.channel.schema.as_ref().unwrap();
        match schema.name.as_str() {
            "foxglove.ImageAnnotations" => {
                let a = foxglove::messages::ImageAnnotations::decode(&m.data[..]).unwrap();
                annotations.push((m.channel.topic.clone(), m.log_time, a));
            }
            "foxglove.SceneUpdate" if m.channel.topic == "/analysis/skeleton" => {
                let u = foxglove::messages::SceneUpdate::decode(&m.data[..]).unwrap();
                assert_eq!(u.entities[0].spheres.len(), 11);
                assert_eq!(u.entities[0].lines[0].points.len(), 24);
                skeleton_times.push(m.log_time);
            }
            "foxglove.FrameTransform" => {
                let tf = foxglove::messages::FrameTransform::decode(&m.data[..]).unwrap();
                assert_eq!(tf.parent_frame_id, "world");
                let c = cams.iter().find(|c| c.id == tf.child_frame_id).unwrap();
                let tr = tf.translation.unwrap();
                assert!((Point3::new(tr.x, tr.y, tr.z) - c.model.pose.center()).norm() < 1e-12);
            }
            _ => {}
        }
    }
    assert_eq!(counts["/analysis/skeleton"], FRAMES);
    assert_eq!(counts["/analysis/mesh"], 10);
    assert_eq!(counts["/analysis/footprints"], done.footprints as u64);
    assert_eq!(counts["/tf"], FRAMES * 2);
    assert_eq!(counts["/cam/front/keypoints2d/projected"], FRAMES);
    assert_eq!(counts["/cam/left/keypoints2d/projected"], FRAMES - 1, "the frame camera left missed");
    let want_skel: Vec<u64> = (0..FRAMES).map(|f| 10_000_000_000 + f * 16_666_667).collect();
    assert_eq!(skeleton_times, want_skel);
    // Each annotation on its camera's frame: log time and image timestamp.
    for (topic, log, a) in &annotations {
        let c = u64::from(topic.contains("/left/"));
        let f = (0..FRAMES).find(|f| 10_000_000_000 + f * 16_666_667 + 1000 * c == *log).unwrap();
        let ts = a.timestamp.unwrap();
        let ns = (log + 7_000_000_000_000) as i64;
        let want = foxglove::messages::Timestamp::new((ns / 1_000_000_000) as u32, (ns % 1_000_000_000) as u32);
        assert_eq!(ts, want, "{topic} frame {f}");
        // The pelvis's projection, half a pixel on for Foxglove.
        let cam = &cams[c as usize];
        let (u, v) = cam.model.project(&keypoint(Keypoint::Pelvis, t_of(f))).unwrap();
        let names = &a.points[1].metadata[0].value;
        assert!(names.starts_with("pelvis"), "{names}");
        let p = a.points[1].points[0];
        assert!((p.x - (u + 0.5)).abs() < 1e-9 && (p.y - (v + 0.5)).abs() < 1e-9);
        assert!(a.texts[0].text.starts_with("projected 3D keypoints"));
    }

    // The page.
    let html = std::fs::read_to_string(&done.page).unwrap();
    assert_eq!(html.matches("<tr data-t=").count(), events.len());
    assert!(html.contains("cadence (steps/min)"));
    assert!(
        html.contains("<script src=\"trial.glb.js\"></script>") && html.contains("<script src=\"viewer.js\"></script>")
    );
    let viewer = std::fs::read(dir.path().join("report/viewer.js")).unwrap();
    assert_eq!(viewer, gaitrig_viz::report::VIEWER_JS);
    let js = std::fs::read_to_string(dir.path().join("report/trial.glb.js")).unwrap();
    use base64::Engine as _;
    let b64 = js.trim().strip_prefix("window.GAITRIG_TRIAL_GLB_B64=\"").unwrap().strip_suffix("\";").unwrap();
    assert_eq!(base64::engine::general_purpose::STANDARD.decode(b64).unwrap(), bytes);
}

#[test]
fn a_stage_directory_without_a_report_names_the_file() {
    let dir = tempfile::tempdir().unwrap();
    let e = gaitrig_viz::stage::StageOutput::read(dir.path()).unwrap_err().to_string();
    assert!(e.starts_with("cannot read: ") && e.ends_with("report/gait.json"), "{e}");
    std::fs::create_dir_all(dir.path().join("report")).unwrap();
    std::fs::write(dir.path().join("report/gait.json"), r#"{"format": "other", "version": 9}"#).unwrap();
    let e = gaitrig_viz::stage::StageOutput::read(dir.path()).unwrap_err().to_string();
    assert!(e.contains("missing field") && e.ends_with("gait.json"), "{e}");
}
