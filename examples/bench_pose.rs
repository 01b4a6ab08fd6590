//! Benchmark of the 2D pose detector (issue 18): images per second per core
//! through our client and worker (`gaitrig_pose::blazepose`) against
//! mediapipe's own Python loop (`tools/pose/bench_plain.py`) on the same
//! images, in the same run, interleaved.
//!
//! `cargo run --release --example bench_pose -- [--recording F.mcap] [--framesets 40] [--runs 3] [--json]`
//!
//! - Images: the first `--framesets` frames of each of the seven cameras of a
//!   recording of the synthetic rig, in frameset order (the stage's order).
//!   Without `--recording` the benchmark makes one: `gaitctl demo --seconds 3
//!   --no-calibrate` (the gaitctl built next to this example) into a scratch
//!   directory.
//! - Both sides: tracking mode, one tracker per camera, JPEG decode + RGB +
//!   BlazePose full; the first image of each camera is an untimed warm-up.
//!   Ours: one worker with one thread, fed by `BlazePose::submit`; CPU =
//!   the worker process plus this process (client threads), from
//!   `/proc/<pid>/stat`. Baseline: `mp.solutions.pose.Pose(model_complexity=1)`
//!   per camera with mediapipe's default threads; CPU = its whole process.
//!   Per core = images per CPU-second. A third condition, two workers, shows
//!   the wall-clock rate on the machine's two cores.
//! - Each run also compares our landmarks with the baseline's (the same
//!   graph and the same images must give the same pixels).
//!
//! The triangulation's share of the stage's time is measured by the
//! markerless reconstruction's own benchmark, not here.

#![allow(clippy::unwrap_used, clippy::print_stdout)]

mod common;

use common::arg;
use gaitrig::clock::SystemClock;
use gaitrig_pose::blazepose::{BlazePose, BlazeposeConfig, Image, Mode, PoseOptions, PoseRequest, PoseResult};
use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::Arc;
use std::time::Instant;

/// CPU seconds (user + system, all threads) of a process, from /proc.
fn cpu_s(pid: &str) -> f64 {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).unwrap_or_default();
    // Fields after the command name (which may hold spaces) start at ")".
    let rest = stat.rsplit_once(')').map_or("", |(_, r)| r);
    let f: Vec<&str> = rest.split_whitespace().collect();
    let ticks = |i: usize| f.get(i).and_then(|v| v.parse::<f64>().ok()).unwrap_or(f64::NAN);
    // utime and stime are fields 14 and 15 of the line, 12 and 13 after ")".
    // SAFETY: sysconf has no preconditions.
    let hz = unsafe { libc::sysconf(libc::_SC_CLK_TCK) } as f64;
    (ticks(11) + ticks(12)) / hz
}

struct Images {
    /// (camera, frame, JPEG) in frameset order.
    items: Vec<(String, u64, Vec<u8>)>,
    /// The list file for the Python loop.
    list: PathBuf,
}

fn make_recording(dir: &Path) -> PathBuf {
    let exe = std::env::current_exe().unwrap();
    let gaitctl = exe.parent().and_then(|p| p.parent()).map(|p| p.join("gaitctl")).unwrap();
    let out = dir.join("demo");
    eprintln!("making a recording: {} demo --out {} --seconds 3 --no-calibrate", gaitctl.display(), out.display());
    let st = Command::new(&gaitctl)
        .args(["demo", "--seconds", "3", "--no-calibrate", "--stage-framesets", "2", "--out"])
        .arg(&out)
        .stdout(std::process::Stdio::null())
        .status()
        .unwrap_or_else(|e| panic!("cannot run {}: {e}", gaitctl.display()));
    let rec = out.join("demo.mcap");
    // The recording is what matters; the rest of the demo may fail on 3 s.
    assert!(rec.exists(), "gaitctl demo ({st}) left no {}", rec.display());
    rec
}

fn images(recording: &Path, framesets: usize, dir: &Path) -> Images {
    let rec = gaitrig::record::reader::Recording::open(recording).unwrap();
    let idx = rec.index().unwrap();
    let mut cams: Vec<_> = idx.cameras.iter().collect();
    cams.sort_by(|a, b| a.id.cmp(&b.id));
    let mut items = Vec::new();
    let mut list = String::new();
    let jpg_dir = dir.join("jpeg");
    std::fs::create_dir_all(&jpg_dir).unwrap();
    for k in 0..framesets {
        for c in &cams {
            let Some(f) = c.frames.get(k) else { continue };
            let data = rec.frame_bytes(f).to_vec();
            let p = jpg_dir.join(format!("{}_{k:04}.jpg", c.id));
            std::fs::write(&p, &data).unwrap();
            list.push_str(&format!("{}\t{}\n", c.id, p.display()));
            items.push((c.id.clone(), f.sequence, data));
        }
    }
    let list_path = dir.join("images.tsv");
    std::fs::write(&list_path, list).unwrap();
    Images { items, list: list_path }
}

struct Run {
    images: usize,
    wall_s: f64,
    cpu_s: f64,
    /// Image landmarks of the timed images (None: nobody found).
    landmarks: Vec<Option<Vec<[f64; 2]>>>,
}

fn ours(imgs: &Images, workers: usize) -> Run {
    let cfg = BlazeposeConfig {
        workers,
        options: PoseOptions { mode: Mode::Tracking, ..PoseOptions::default() },
        ..BlazeposeConfig::default()
    };
    let pool = BlazePose::start(cfg, Arc::new(SystemClock)).unwrap_or_else(|e| panic!("{e}"));
    let req = |(cam, frame, data): &(String, u64, Vec<u8>)| PoseRequest {
        camera: cam.clone(),
        frame: *frame,
        timestamp_us: None,
        image: Image::Jpeg(data.clone()),
    };
    // Warm-up: the first image of each camera.
    let mut seen = std::collections::HashSet::new();
    let (warm, timed): (Vec<_>, Vec<_>) = imgs.items.iter().partition(|(c, _, _)| seen.insert(c.clone()));
    for r in pool.detect_all(warm.iter().map(|i| req(i))) {
        r.unwrap();
    }
    let pids: Vec<String> = pool.worker_pids().iter().map(|p| p.to_string()).collect();
    let cpu0: f64 = pids.iter().map(|p| cpu_s(p)).sum::<f64>() + cpu_s("self");
    let t0 = Instant::now();
    let reqs: Vec<PoseRequest> = timed.iter().map(|i| req(i)).collect();
    let out: Vec<PoseResult> = pool.detect_all(reqs).into_iter().map(Result::unwrap).collect();
    let wall_s = t0.elapsed().as_secs_f64();
    let cpu_s = pids.iter().map(|p| cpu_s(p)).sum::<f64>() + cpu_s("self") - cpu0;
    let st = pool.shutdown();
    assert!(st.events.is_empty(), "{st:?}");
    let landmarks = out
        .iter()
        .map(|r| r.detections.people.first().map(|p| p.points.iter().map(|q| [q.x, q.y]).collect()))
        .collect();
    Run { images: out.len(), wall_s, cpu_s, landmarks }
}

fn plain(imgs: &Images, python: &Path, script: &Path, dir: &Path) -> Run {
    let out = dir.join("plain.json");
    let st = Command::new(python)
        .arg(script)
        .arg(&imgs.list)
        .arg(&out)
        .stderr(std::process::Stdio::null())
        .status()
        .unwrap();
    assert!(st.success(), "{} {} failed: {st}", python.display(), script.display());
    let v: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&out).unwrap()).unwrap();
    let landmarks = v["landmarks"]
        .as_array()
        .unwrap()
        .iter()
        .map(|l| {
            l.as_array().map(|pts| {
                pts.iter().map(|p| [p[0].as_f64().unwrap_or(f64::NAN), p[1].as_f64().unwrap_or(f64::NAN)]).collect()
            })
        })
        .collect();
    Run {
        images: v["images"].as_u64().unwrap() as usize,
        wall_s: v["wall_s"].as_f64().unwrap(),
        cpu_s: v["cpu_s"].as_f64().unwrap(),
        landmarks,
    }
}

/// The largest landmark difference (px) over images found by both, and how
/// many images only one of them found a person in.
fn agreement(a: &Run, b: &Run) -> (f64, usize) {
    let mut worst: f64 = 0.0;
    let mut mismatch = 0;
    for (x, y) in a.landmarks.iter().zip(&b.landmarks) {
        match (x, y) {
            (Some(x), Some(y)) => {
                for (p, q) in x.iter().zip(y) {
                    // Ours rounds to 1/1000 px on the wire.
                    worst = worst.max((p[0] - q[0]).abs().max((p[1] - q[1]).abs()));
                }
            }
            (None, None) => {}
            _ => mismatch += 1,
        }
    }
    (worst, mismatch)
}

fn stats(v: &[f64]) -> (f64, f64, f64) {
    let mut s = v.to_vec();
    s.sort_by(f64::total_cmp);
    (s[s.len() / 2], s[0], s[s.len() - 1])
}

fn main() {
    let framesets: usize = arg("--framesets").and_then(|s| s.parse().ok()).unwrap_or(40);
    let runs: usize = arg("--runs").and_then(|s| s.parse().ok()).unwrap_or(3).max(1);
    let json = std::env::args().any(|a| a == "--json");
    let python = gaitrig_pose::blazepose::default_python();
    let script = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tools/pose/bench_plain.py");
    let dir = common::BenchDaemon::scratch("pose").unwrap();
    let recording = arg("--recording").map(PathBuf::from).unwrap_or_else(|| make_recording(&dir));
    let imgs = images(&recording, framesets, &dir);
    let cams = imgs.items.iter().map(|i| &i.0).collect::<std::collections::HashSet<_>>().len();
    let mean_kb = imgs.items.iter().map(|i| i.2.len()).sum::<usize>() as f64 / imgs.items.len() as f64 / 1e3;
    eprintln!(
        "{} images ({cams} cameras x {framesets} framesets, mean {mean_kb:.0} KB JPEG) from {}; {runs} runs, interleaved",
        imgs.items.len(),
        recording.display()
    );
    let mut rows: Vec<(String, Run)> = Vec::new();
    let (mut ratio_cpu, mut ratio_wall, mut diffs) = (Vec::new(), Vec::new(), Vec::new());
    for run in 0..runs {
        let o = ours(&imgs, 1);
        let p = plain(&imgs, &python, &script, &dir);
        let o2 = ours(&imgs, 2);
        let (d, mismatch) = agreement(&o, &p);
        eprintln!(
            "run {run}: ours {:.1} img/CPU-s ({:.1} img/s), plain {:.1} img/CPU-s ({:.1} img/s), ours x2 {:.1} img/s; landmarks differ by at most {d:.3} px, {mismatch} images found by one side only",
            o.images as f64 / o.cpu_s,
            o.images as f64 / o.wall_s,
            p.images as f64 / p.cpu_s,
            p.images as f64 / p.wall_s,
            o2.images as f64 / o2.wall_s
        );
        ratio_cpu.push((o.images as f64 / o.cpu_s) / (p.images as f64 / p.cpu_s));
        ratio_wall.push((o.images as f64 / o.wall_s) / (p.images as f64 / p.wall_s));
        diffs.push(d);
        rows.push(("ours (1 worker)".into(), o));
        rows.push(("mediapipe plain loop".into(), p));
        rows.push(("ours (2 workers)".into(), o2));
    }
    let summary = |name: &str| {
        let r: Vec<&Run> = rows.iter().filter(|(n, _)| n == name).map(|(_, r)| r).collect();
        let per_cpu: Vec<f64> = r.iter().map(|r| r.images as f64 / r.cpu_s).collect();
        let per_wall: Vec<f64> = r.iter().map(|r| r.images as f64 / r.wall_s).collect();
        (stats(&per_cpu), stats(&per_wall))
    };
    let mut out = serde_json::Map::new();
    println!("condition               img per CPU-s: median [min-max]   img/s wall: median [min-max]");
    for name in ["ours (1 worker)", "mediapipe plain loop", "ours (2 workers)"] {
        let ((c, c0, c1), (w, w0, w1)) = summary(name);
        println!("{name:22} {c:8.1} [{c0:5.1}-{c1:5.1}]            {w:8.1} [{w0:5.1}-{w1:5.1}]");
        out.insert(name.into(), serde_json::json!({"img_per_cpu_s": [c, c0, c1], "img_per_s": [w, w0, w1]}));
    }
    let (rc, rc0, rc1) = stats(&ratio_cpu);
    let (rw, rw0, rw1) = stats(&ratio_wall);
    let (dm, _, dmax) = stats(&diffs);
    println!("ours / plain, per core (img per CPU-s): {rc:.2}x [{rc0:.2}-{rc1:.2}] (goal >= 1.0)");
    println!("ours / plain, wall (1 worker vs mediapipe's threads): {rw:.2}x [{rw0:.2}-{rw1:.2}]");
    println!("landmarks ours vs plain: largest difference {dmax:.3} px (median over runs {dm:.3})");
    out.insert("ratio_per_core".into(), serde_json::json!([rc, rc0, rc1]));
    out.insert("ratio_wall".into(), serde_json::json!([rw, rw0, rw1]));
    out.insert("landmark_max_diff_px".into(), serde_json::json!(dmax));
    out.insert("images_per_run".into(), serde_json::json!(rows[0].1.images));
    if json {
        println!("{}", serde_json::to_string_pretty(&serde_json::Value::Object(out)).unwrap());
    }
    let _ = std::fs::remove_dir_all(&dir);
}
