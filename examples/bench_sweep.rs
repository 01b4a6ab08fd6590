//! Benchmark of the view sweep (issue 20): views per second per core through
//! render + BlazePose + score, the share of each step, against mediapipe's
//! own Python loop on the same views' images in the same run (interleaved).
//!
//! `cargo run --release --example bench_sweep -- [--runs 3] [--keyframes 4]`
//!
//! - Views: 8 candidate cameras (every 45 degrees at 0.6 m) x `--keyframes`
//!   keyframes, the sweep's own jobs ([`gaitrig::sweep::sweep::ViewSweep`]),
//!   one job thread and one BlazePose worker (static mode), in a fresh sweep
//!   directory per run. The first view is an untimed warm-up (it starts the
//!   worker). CPU = this process (rendering, encoding, scoring, the client)
//!   plus the worker process, from `/proc/<pid>/stat`. Step shares: the
//!   jobs' own step times (render + encode, BlazePose round trip, score).
//! - Baseline: `tools/pose/bench_plain.py LIST OUT static`: the same views'
//!   JPEGs (rendered once beforehand, not timed) through
//!   `mp.solutions.pose.Pose(model_complexity=1, static_image_mode=True)` in
//!   a plain loop; CPU = its whole process. It does only the detection, so
//!   ours/baseline per core is the cost of the whole view against the
//!   network's alone.

#![allow(clippy::unwrap_used, clippy::print_stdout)]

mod common;

use common::arg;
use gaitrig::sweep::sweep::{Manifest, Reconstructor, ViewSweep};
use gaitrig::sweep::view::{ViewRenderer, camera_of};
use gaitrig_exec::{Jobs, Progress, local};
use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::atomic::AtomicBool;
use std::time::Instant;

fn cpu_s(pid: &str) -> f64 {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).unwrap_or_default();
    let rest = stat.rsplit_once(')').map_or("", |(_, r)| r);
    let f: Vec<&str> = rest.split_whitespace().collect();
    let ticks = |i: usize| f.get(i).and_then(|v| v.parse::<f64>().ok()).unwrap_or(f64::NAN);
    // SAFETY: sysconf has no preconditions.
    let hz = unsafe { libc::sysconf(libc::_SC_CLK_TCK) } as f64;
    (ticks(11) + ticks(12)) / hz
}

struct Ours {
    views: usize,
    cpu_s: f64,
    wall_s: f64,
    /// render, reconstruct, score seconds summed over the timed views.
    steps: [f64; 3],
}

fn ours(manifest: &Manifest, dir: &Path) -> Ours {
    let _ = std::fs::remove_dir_all(dir);
    let s = ViewSweep::create(dir, manifest.clone()).unwrap();
    // Warm-up: view 0 starts the worker.
    s.run(0).unwrap();
    let pids: Vec<String> = s.pose_worker_pids().iter().map(u32::to_string).collect();
    let cpu = || pids.iter().map(|p| cpu_s(p)).sum::<f64>() + cpu_s("self");
    let c0 = cpu();
    let t0 = Instant::now();
    let r = local::run(&s, 1, &Progress::hidden(), &AtomicBool::new(false)).unwrap();
    let wall_s = t0.elapsed().as_secs_f64();
    let cpu_s = cpu() - c0;
    assert!(r.failed.is_empty(), "{r:?}");
    let mut steps = [0.0; 3];
    for i in 1..s.count() {
        let t = s.result(i).unwrap().timing;
        steps[0] += t.render_s;
        steps[1] += t.reconstruct_s;
        steps[2] += t.score_s;
    }
    Ours { views: s.count() - 1, cpu_s, wall_s, steps }
}

fn plain(list: &Path, dir: &Path) -> (usize, f64, f64) {
    let python = gaitrig_pose::blazepose::default_python();
    let script = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tools/pose/bench_plain.py");
    let out = dir.join("plain.json");
    let st = Command::new(&python)
        .arg(&script)
        .arg(list)
        .arg(&out)
        .arg("static")
        .stderr(std::process::Stdio::null())
        .status()
        .unwrap();
    assert!(st.success(), "{} {} failed: {st}", python.display(), script.display());
    let v: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&out).unwrap()).unwrap();
    (v["images"].as_u64().unwrap() as usize, v["cpu_s"].as_f64().unwrap(), v["wall_s"].as_f64().unwrap())
}

fn stats(v: &[f64]) -> (f64, f64, f64) {
    let mut s = v.to_vec();
    s.sort_by(f64::total_cmp);
    (s[s.len() / 2], s[0], s[s.len() - 1])
}

fn main() {
    let runs: usize = arg("--runs").and_then(|s| s.parse().ok()).unwrap_or(3).max(1);
    let nk: usize = arg("--keyframes").and_then(|s| s.parse().ok()).unwrap_or(4).clamp(1, 30);
    let cameras: Vec<usize> = (0..8).map(|a| 72 + 3 * a).collect();
    let keyframes: Vec<usize> = (0..nk).map(|k| k * 30 / nk).collect();
    let manifest = Manifest::new(Reconstructor::Blazepose { workers: 1 }, cameras.clone(), keyframes.clone());
    let dir = common::BenchDaemon::scratch("sweep").unwrap();
    // The baseline's images: the same views, rendered once.
    let grid = gaitrig::sim::grid::candidate_grid();
    let actor = gaitrig::sim::actor::Actor::new(manifest.actor).unwrap();
    let times = actor.keyframe_times();
    let mut list = String::new();
    let mut r = ViewRenderer::new(manifest.jpeg_quality);
    for i in 0..manifest.views() {
        let (c, k) = manifest.view(i);
        let jpeg = r.jpeg(&camera_of(&grid[c], manifest.lens), &actor.mesh_at(times[k]), i as u64).unwrap();
        let p = dir.join(format!("view{i:04}.jpg"));
        std::fs::write(&p, jpeg).unwrap();
        list.push_str(&format!("static\t{}\n", p.display()));
    }
    let list_path = dir.join("images.tsv");
    std::fs::write(&list_path, list).unwrap();
    eprintln!("{} views ({} cameras x {nk} keyframes), {runs} runs, interleaved", manifest.views(), cameras.len());
    let (mut o_rate, mut p_rate, mut ratio, mut o_wall) = (Vec::new(), Vec::new(), Vec::new(), Vec::new());
    let mut shares: [Vec<f64>; 3] = Default::default();
    for run in 0..runs {
        let o = ours(&manifest, &dir.join(format!("run{run}")));
        let (pn, pc, pw) = plain(&list_path, &dir);
        let (or, pr) = (o.views as f64 / o.cpu_s, pn as f64 / pc);
        let total: f64 = o.steps.iter().sum();
        eprintln!(
            "run {run}: ours {or:.2} views/CPU-s ({:.2} views/s), plain mediapipe {pr:.2} img/CPU-s ({:.2} img/s); steps render {:.0} %, BlazePose {:.0} %, score {:.2} %",
            o.views as f64 / o.wall_s,
            pn as f64 / pw,
            100.0 * o.steps[0] / total,
            100.0 * o.steps[1] / total,
            100.0 * o.steps[2] / total
        );
        o_rate.push(or);
        p_rate.push(pr);
        ratio.push(or / pr);
        o_wall.push(o.views as f64 / o.wall_s);
        for (share, step) in shares.iter_mut().zip(o.steps) {
            share.push(step / total);
        }
    }
    let show = |name: &str, v: &[f64], scale: f64| {
        let (m, lo, hi) = stats(v);
        println!("{name:48} {:8.3} [{:.3}-{:.3}]", m * scale, lo * scale, hi * scale);
    };
    println!("figure                                           median [min-max] over {runs} runs");
    show("ours: views per CPU-second (render+detect+score)", &o_rate, 1.0);
    show("ours: views per second (wall, 1 job, 1 worker)", &o_wall, 1.0);
    show("baseline: mediapipe static loop, img per CPU-s", &p_rate, 1.0);
    show("ours / baseline, per core", &ratio, 1.0);
    show("share: render + encode, %", &shares[0], 100.0);
    show("share: BlazePose round trip (decode+infer), %", &shares[1], 100.0);
    show("share: score, %", &shares[2], 100.0);
    let _ = std::fs::remove_dir_all(&dir);
}
