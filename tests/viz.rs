//! The trial in 3D, end to end: `gaitstage run` on a recording of the
//! synthetic rig writes `report/trial.glb`, `report/index.html` and
//! `analysis.mcap`, and programs we did not write read them: the Khronos glTF
//! validator and the `gltf` crate, Debian's Blender with the GAMA 3D add-on,
//! headless Chromium opening the page from disk, and Python's `mcap` reader
//! with protobuf decoding. One small stage run feeds all of them; Blender,
//! Chromium and Python run side by side.
//!
//! Needs what `tools/lib/deps.sh` installs when missing (`gaitrig_viz` and
//! the test pip list, as `tools/test` runs them): apt blender python3-numpy
//! chromium, Node.js with `npm ci --omit=dev` in tools/viewer (gltf-validator,
//! playwright-core), pip mcap mcap-protobuf-support protobuf.
#![allow(clippy::unwrap_used)]

mod common;

use common::*;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::time::{Duration, Instant};

fn have(cmd: &str, args: &[&str]) -> bool {
    Command::new(cmd).args(args).output().map(|o| o.status.success()).unwrap_or(false)
}

fn require(ok: bool, what: &str) {
    assert!(ok, "{what} is missing: run tools/lib/deps.sh's installers (as tools/test does) or: {what}");
}

/// The JSON after `marker` on a line of the output.
fn result_line(o: &Output, marker: &str) -> serde_json::Value {
    let out = String::from_utf8_lossy(&o.stdout);
    let line =
        out.lines().find_map(|l| l.strip_prefix(marker)).unwrap_or_else(|| panic!("no {marker} in:\n{}", text(o)));
    serde_json::from_str(line).unwrap()
}

const MCAP_CHECK: &str = r#"
import collections, json, sys
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory
analysis, recording, expect = sys.argv[1], sys.argv[2], json.loads(sys.argv[3])
cams, frames = expect["cameras"], expect["frames"]
ns = lambda t: t.seconds * 1_000_000_000 + t.nanos
# The recording's images: (log time, image timestamp) per camera.
images = collections.defaultdict(set)
with open(recording, "rb") as f:
    r = make_reader(f, decoder_factories=[DecoderFactory()])
    for _, ch, m, img in r.iter_decoded_messages(topics=["/cam/%s/mjpeg" % c for c in cams]):
        images[img.frame_id].add((m.log_time, ns(img.timestamp)))
counts, schemas = collections.Counter(), {}
skeleton_times, tf_children, on_image, annotation_times = [], set(), collections.Counter(), collections.defaultdict(list)
with open(analysis, "rb") as f:
    r = make_reader(f, decoder_factories=[DecoderFactory()])
    meta = {m.name: dict(m.metadata) for m in r.iter_metadata()}
    for schema, ch, m, msg in r.iter_decoded_messages():
        counts[ch.topic] += 1
        schemas[ch.topic] = schema.name
        if ch.topic == "/analysis/skeleton":
            e = msg.entities[0]
            assert e.id == "skeleton" and e.frame_id == "world" and len(e.spheres) == 11, e
            assert ns(e.timestamp) > 0
            skeleton_times.append(m.log_time)
        elif schema.name == "foxglove.FrameTransform":
            assert msg.parent_frame_id == "world", msg
            tf_children.add(msg.child_frame_id)
        elif schema.name == "foxglove.ImageAnnotations":
            cam = ch.metadata["camera"]
            assert ch.topic == "/cam/%s/keypoints2d/projected" % cam, ch.topic
            assert len(msg.points) == 2 and len(msg.points[1].points) > 0, msg
            assert msg.texts[0].text.startswith("projected 3D keypoints"), msg.texts[0].text
            stamp = (m.log_time, ns(msg.timestamp))
            on_image[cam] += stamp in images[cam]
            annotation_times[cam].append(m.log_time)
assert meta["gaitrig.analysis"]["keypoints2d"] == "projected", meta
assert meta["gaitrig.analysis"]["time_base"] == "recording", meta
assert counts["/analysis/skeleton"] == frames, counts
assert skeleton_times == sorted(set(skeleton_times)), "skeleton log times not strictly increasing"
assert counts["/analysis/mesh"] == expect["meshes"], counts
assert counts["/analysis/footprints"] == expect["footprints"], counts
assert counts["/tf"] == frames * len(cams), counts
assert tf_children == set(cams), tf_children
for c in cams:
    n = counts["/cam/%s/keypoints2d/projected" % c]
    assert 0.9 * frames <= n <= frames, (c, n, frames)
    assert on_image[c] == n, "%s: %d of %d annotations on a recorded image's log time and timestamp" % (c, on_image[c], n)
    assert len(set(annotation_times[c])) == n, c
print("MCAP RESULT " + json.dumps({"counts": counts, "schemas": schemas, "images_in_recording": {c: len(images[c]) for c in cams}}))
"#;

#[test]
fn a_stage_run_shows_the_trial_in_3d_to_the_gltf_validator_blender_chromium_and_foxglove() {
    let viewer = repo("tools/viewer");
    require(have("node", &["--version"]), "node (apt nodejs)");
    require(viewer.join("node_modules/gltf-validator").is_dir(), "(cd tools/viewer && npm ci --omit=dev)");
    require(viewer.join("node_modules/playwright-core").is_dir(), "(cd tools/viewer && npm ci --omit=dev)");
    require(have("blender", &["-b", "--version"]), "blender (apt blender python3-numpy)");
    require(Path::new("/usr/bin/chromium").exists(), "chromium (apt chromium)");
    require(
        have("python3", &["-c", "import mcap, mcap_protobuf, google.protobuf"]),
        "pip install mcap mcap-protobuf-support protobuf",
    );
    let t0 = Instant::now();

    // A short recording of three small cameras, and the stage on its first 100 framesets.
    let dir = tempfile::tempdir().unwrap();
    let config = write_rig(dir.path(), |t| small_mode(t, 320, 180, 3));
    let d = Gaitd::spawn(dir.path(), &config, &prefix("viz"));
    let rec = dir.path().join("trial.mcap");
    let o = d.ctl(&["start", "--record", rec.to_str().unwrap()]);
    assert!(o.status.success(), "{}", text(&o));
    std::thread::sleep(Duration::from_millis(2900));
    assert!(d.ctl(&["stop"]).status.success());
    assert_eq!(d.shutdown().code(), Some(0));
    let stage = dir.path().join("stage");
    let o = Command::new(env!("CARGO_BIN_EXE_gaitstage"))
        .args([
            "run",
            "--synthetic",
            "--recording",
            rec.to_str().unwrap(),
            "--out",
            stage.to_str().unwrap(),
            "--framesets",
            "100",
        ])
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", text(&o));
    assert!(text(&o).contains("on the recording's times"), "{}", text(&o));
    eprintln!("recording and stage run: {:.1} s", t0.elapsed().as_secs_f64());
    let report = stage.join("report");
    for f in ["trial.glb", "trial.glb.js", "viewer.js", "index.html"] {
        assert!(report.join(f).is_file(), "report/{f} missing");
    }
    assert!(stage.join("analysis.mcap").is_file());

    // The Khronos validator: no errors, no warnings.
    let glb = report.join("trial.glb");
    let o = Command::new("node").arg(viewer.join("validate.mjs")).arg(&glb).output().unwrap();
    let v = result_line(&o, "VALIDATOR RESULT ");
    eprintln!(
        "validator: {} errors, {} warnings, {} infos, {} hints",
        v["errors"], v["warnings"], v["infos"], v["hints"]
    );
    assert!(o.status.success() && v["errors"] == 0, "{v}");
    assert_eq!(v["warnings"], 0, "{v}");

    // Read back with the gltf crate: every keypoint at a frame is the CSV's.
    let bytes = std::fs::read(&glb).unwrap();
    let g = gltf::Gltf::from_slice(&bytes).unwrap();
    let blob = g.blob.as_deref().unwrap();
    let csv = std::fs::read_to_string(stage.join("staged/keypoints.csv")).unwrap();
    let rows: Vec<Vec<&str>> = csv.lines().skip(1).map(|l| l.split(',').collect()).collect();
    let frames: std::collections::BTreeSet<u64> = rows.iter().map(|r| r[0].parse().unwrap()).collect();
    let frames: Vec<u64> = frames.into_iter().collect();
    let t_first: f64 = rows.iter().map(|r| r[1].parse::<f64>().unwrap()).fold(f64::INFINITY, f64::min);
    let f = frames[frames.len() / 2];
    let anim = g.document.animations().next().unwrap();
    let mut checked = 0;
    for r in rows.iter().filter(|r| r[0].parse::<u64>().unwrap() == f) {
        let node = g.document.nodes().find(|n| n.name() == Some(r[2])).unwrap_or_else(|| panic!("node {}", r[2]));
        let ch = anim
            .channels()
            .find(|c| {
                c.target().node().index() == node.index()
                    && c.target().property() == gltf::animation::Property::Translation
            })
            .unwrap();
        let reader = ch.reader(|_| Some(blob));
        let times: Vec<f32> = reader.read_inputs().unwrap().collect();
        let gltf::animation::util::ReadOutputs::Translations(out) = reader.read_outputs().unwrap() else { panic!() };
        let out: Vec<[f32; 3]> = out.collect();
        let t = (r[1].parse::<f64>().unwrap() - t_first) as f32;
        let i = times.iter().position(|&x| (x - t).abs() < 1e-6).unwrap_or_else(|| panic!("no sample at {t} s"));
        let csv_p: Vec<f64> = r[3..6].iter().map(|v| v.parse().unwrap()).collect();
        // glTF (x, y, z) is the floor frame's (x, z, -y).
        let p = [out[i][0] as f64, -out[i][2] as f64, out[i][1] as f64];
        for k in 0..3 {
            assert!((p[k] - csv_p[k]).abs() < 1e-6, "{} at frame {f}: {p:?} vs {csv_p:?}", r[2]);
        }
        checked += 1;
    }
    assert_eq!(checked, 11, "keypoints checked at frame {f}");
    let extras: serde_json::Value =
        serde_json::from_str(g.document.default_scene().unwrap().extras().as_ref().unwrap().get()).unwrap();
    let x = &extras["gaitrig"];
    let cameras: Vec<String> =
        x["cameras"].as_array().unwrap().iter().map(|c| c["id"].as_str().unwrap().to_string()).collect();
    assert_eq!(cameras, ["cam0", "cam1", "cam2"]);
    assert_eq!(g.document.cameras().count(), 3);
    let gait: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(report.join("gait.json")).unwrap()).unwrap();
    let n_events = gait["events"].as_array().unwrap().len();
    assert!(n_events >= 8, "{gait}");
    assert_eq!(x["events"].as_array().unwrap().len(), n_events);
    let html = std::fs::read_to_string(report.join("index.html")).unwrap();
    assert_eq!(html.matches("<tr data-t=").count(), n_events);

    // Blender, Chromium and Python at once.
    let expect = serde_json::json!({
        "cameras": cameras, "frames": frames.len(),
        "meshes": x["meshes"].as_array().unwrap().len(), "footprints": x["footprints"].as_array().unwrap().len(),
    });
    let scripts = tempfile::tempdir().unwrap();
    let blender = {
        let (stage, user) = (stage.clone(), scripts.path().to_path_buf());
        std::thread::spawn(move || {
            Command::new("nice")
                .args(["-n", "5", "blender", "-b", "--factory-startup", "--python-exit-code", "1", "--python"])
                .arg(repo("tools/blender/test_gama3d.py"))
                .arg("--")
                .arg(&stage)
                .arg("3")
                .env("BLENDER_USER_SCRIPTS", user)
                .output()
                .unwrap()
        })
    };
    let shot: PathBuf = dir.path().join("trial3d.png");
    let chromium = {
        let (page, shot, viewer) = (report.join("index.html"), shot.clone(), viewer.clone());
        std::thread::spawn(move || {
            Command::new("node")
                .arg(viewer.join("test_report.mjs"))
                .arg(page)
                .arg(format!("--shot={}", shot.display()))
                .output()
                .unwrap()
        })
    };
    let o = Command::new("python3")
        .args(["-c", MCAP_CHECK])
        .arg(stage.join("analysis.mcap"))
        .arg(&rec)
        .arg(expect.to_string())
        .output()
        .unwrap();
    assert!(o.status.success(), "the Python MCAP check failed:\n{}", text(&o));
    eprintln!("python mcap: {}", result_line(&o, "MCAP RESULT "));

    let o = blender.join().unwrap();
    assert!(o.status.success(), "Blender with the GAMA 3D add-on failed:\n{}", text(&o));
    let b = result_line(&o, "GAMA3D RESULT ");
    eprintln!("blender: {b}");
    assert_eq!(b["frames"], serde_json::json!([frames[0], frames[frames.len() - 1]]), "{b}");
    assert_eq!(b["markers"], n_events, "{b}");

    let o = chromium.join().unwrap();
    assert!(o.status.success(), "headless Chromium on report/index.html failed:\n{}", text(&o));
    let c = result_line(&o, "VIEWER RESULT ");
    eprintln!("chromium: {c}");
    assert!(c["drawn_fraction"].as_f64().unwrap() > 0.05, "{c}");
    assert!(shot.is_file());
    eprintln!("total: {:.1} s", t0.elapsed().as_secs_f64());
}
