//! Runs a view sweep with the local executor and writes its matrices:
//! the library path of `gaitstage simulate --ara blazepose` (resumable).
//!
//! `cargo run --release -p gaitrig-sweep --example view_sweep -- OUT [JOB_THREADS] [POSE_WORKERS] [CAMERA_STEP] [KEYFRAME_STEP] [CAMERAS]`
//! (`CAMERAS`: only the first N of the grid, height-major)
//! `cargo run --release -p gaitrig-sweep --example view_sweep -- --synthetic OUT`: the SYNTHETIC
//! matrices (`gaitstage simulate --out OUT`) to compare with.

#![allow(clippy::unwrap_used, clippy::print_stdout)]

use gaitrig_exec::{ExecutorConfig, Progress, TaskCommand, execute};
use gaitrig_sweep::sweep::{Manifest, Reconstructor, ViewSweep};
use std::sync::atomic::AtomicBool;

fn main() {
    let args: Vec<String> = std::env::args().collect();
    if args[1] == "--select" {
        // What `gaitstage select --scores DIR/scores.csv --events DIR/events.csv` computes.
        let d = std::path::Path::new(&args[2]);
        let m = gaitrig_select::ScoreMatrix::read_csv(&d.join("scores.csv")).unwrap();
        let ev = gaitrig_select::read_events_csv(&d.join("events.csv"), m.frames()).unwrap();
        let lim = gaitrig_select::exact::Limits { max_nodes: 2_000_000 };
        let r = gaitrig_select::report::run(&m, &ev, None, 0.05, 0.5, &lim, Vec::new()).unwrap();
        println!("{}", serde_json::to_string_pretty(&r).unwrap());
        return;
    }
    if args[1] == "--synthetic" {
        let opt = gaitrig_sim::simulate::SimOptions::default();
        gaitrig_sim::simulate::run(std::path::Path::new(&args[2]), &opt).unwrap();
        return;
    }
    let out = std::path::PathBuf::from(&args[1]);
    let num = |i: usize, d: usize| args.get(i).and_then(|s| s.parse().ok()).unwrap_or(d);
    let (threads, workers, cstep, kstep, ncam) = (num(2, 3), num(3, 2), num(4, 1), num(5, 1), num(6, 168));
    let m = Manifest::new(
        Reconstructor::Blazepose { workers },
        (0..ncam.min(168)).step_by(cstep).collect(),
        (0..30).step_by(kstep).collect(),
    );
    let s = ViewSweep::create(&out, m).unwrap();
    let r = execute(
        &ExecutorConfig::local(threads),
        &s,
        s.dir(),
        &TaskCommand(vec![]),
        &Progress::bar("views"),
        &AtomicBool::new(false),
    )
    .unwrap();
    println!("{}", serde_json::to_string(&r).unwrap());
    let sum = s.collect().unwrap();
    sum.write(&out).unwrap();
    println!("{} views, {} failed", sum.results.len(), sum.failed().len());
}
