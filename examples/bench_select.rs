//! Benchmark: the camera-selection framework on a 168 x 30 score matrix: the
//! greedy passes and the exact optimum for every k, with the greedy gap.
//!
//! Run: `cargo run --release --example bench_select [scores.csv events.csv]`.
//! Without files it simulates the SYNTHETIC matrix first (seed 1, which takes
//! a while) . Prints the time of the greedy passes (the baseline) and of the
//! exact search per k, their ratio, and the gaps.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use gaitrig::selection::exact::{Limits, optimum};
use gaitrig::selection::{ScoreMatrix, forward_pass, max_set, min_set, read_events_csv, reverse_pass};
use gaitrig::sim::actor::{Actor, ActorParams};
use gaitrig::sim::grid::candidate_grid;
use gaitrig::sim::simulate::{SimOptions, event_keyframes, score_matrix};
use std::time::Instant;

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let (m, events, label) = if args.len() >= 3 {
        let m = ScoreMatrix::read_csv(std::path::Path::new(&args[1])).unwrap();
        let e = read_events_csv(std::path::Path::new(&args[2]), m.frames()).unwrap();
        (m, e, args[1].clone())
    } else {
        let actor = Actor::new(ActorParams::default()).unwrap();
        let t0 = Instant::now();
        let m = score_matrix(&actor, &candidate_grid(), &SimOptions::default()).unwrap();
        eprintln!("simulated the SYNTHETIC 168 x 30 matrix in {:.1} s", t0.elapsed().as_secs_f64());
        (m, event_keyframes(&actor), "SYNTHETIC simulation, seed 1".to_string())
    };
    println!("bench_select: {} cameras x {} keyframes ({label})", m.cameras.len(), m.frames());
    let t0 = Instant::now();
    let min = min_set(&m, &events);
    let max = max_set(&m);
    let (fw, fstop) = forward_pass(&m, &min, &max, 0.05);
    let (rv, rstop) = reverse_pass(&m, &fw[fstop].cameras, &min, 0.5);
    let greedy_s = t0.elapsed().as_secs_f64();
    println!(
        "  greedy: min set {}, max set {}, forward stop {} cameras, reverse stop {} cameras, {:.4} s",
        min.len(),
        max.len(),
        fw[fstop].cameras.len(),
        rv[rstop].cameras.len(),
        greedy_s
    );
    let t1 = Instant::now();
    for k in min.len()..=max.len() {
        let tk = Instant::now();
        let o = optimum(&m, k, &Limits::default());
        let g = fw.iter().find(|s| s.cameras.len() == k).map(|s| s.mse);
        println!(
            "  exact k = {k:2}: MSE {:9.2} mm^2, proven {}, greedy gap {}, {} nodes, {:.3} s",
            o.mse,
            o.proven,
            g.map_or("-".into(), |g| format!("{:.3} %", 100.0 * (g - o.mse) / o.mse)),
            o.nodes,
            tk.elapsed().as_secs_f64()
        );
    }
    let exact_s = t1.elapsed().as_secs_f64();
    println!("  exact, all k: {exact_s:.3} s = {:.0}x the greedy passes", exact_s / greedy_s.max(1e-9));
}
