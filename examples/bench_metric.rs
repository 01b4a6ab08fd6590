//! Benchmark: the C2C HF evaluation score against CloudCompare 2.11 (Debian's
//! `cloudcompare`), on the same clouds in the same run.
//!
//! Clouds: concentric spheres of radii 1.00 m (reference) and 1.01 m
//! (compared), N points each (default 100000), uniformly random on the
//! sphere; the analytic truth is 10 mm. Prints both means against the truth
//! and the time ratio. Run: `cargo run --release --example bench_metric [N]`. The
//! timings are interleaved rounds (`GAITRIG_BENCH_ROUNDS`, default 3): per
//! round gaitrig twice and CloudCompare once; the best time of each.
//! CloudCompare runs headless as
//! `QT_QPA_PLATFORM=offscreen CloudCompare -SILENT -AUTO_SAVE OFF -O comp.ply
//! -O ref.ply -C2C_DIST -MODEL HF KNN 12`; when it is missing, only this
//! crate's figures are printed (and the baseline is said to be missing).
#![allow(clippy::unwrap_used, clippy::expect_used)]

use gaitrig::mesh::Mesh;
use gaitrig::mesh::io::write_ply;
use gaitrig::mesh::metric::{C2cOptions, Reference, c2c_distances, stats};
use nalgebra::Point3;
use rand::{Rng, SeedableRng};
use std::time::Instant;

fn sphere(n: usize, r: f64, seed: u64) -> Vec<Point3<f64>> {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    (0..n)
        .map(|_| {
            let z: f64 = rng.random_range(-1.0..1.0);
            let th: f64 = rng.random_range(0.0..std::f64::consts::TAU);
            let s = (1.0 - z * z).sqrt();
            Point3::new(r * s * th.cos(), r * s * th.sin(), r * z)
        })
        .collect()
}

/// Runs CloudCompare; returns (mean distance in m, its own C2C time in s, wall time in s).
fn cloudcompare(dir: &std::path::Path) -> Option<(f64, Option<f64>, f64)> {
    let t0 = Instant::now();
    let out = std::process::Command::new("CloudCompare")
        .env("QT_QPA_PLATFORM", "offscreen")
        .current_dir(dir)
        .args([
            "-SILENT",
            "-AUTO_SAVE",
            "OFF",
            "-O",
            "comp.ply",
            "-O",
            "ref.ply",
            "-C2C_DIST",
            "-MODEL",
            "HF",
            "KNN",
            "12",
        ])
        .output()
        .ok()?;
    let wall = t0.elapsed().as_secs_f64();
    let text = format!("{}{}", String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr));
    let mut mean = None;
    let mut time = None;
    for line in text.lines() {
        let l = line.to_ascii_lowercase();
        if l.contains("mean dist") {
            // "[ComputeDistances] Mean distance = 0.012174 / std deviation = 0.001549"
            mean = l
                .split('=')
                .nth(1)
                .and_then(|s| s.split_whitespace().next())
                .and_then(|s| s.trim_end_matches('/').parse::<f64>().ok());
        }
        // "[ComputeDistances] Time: 0.54 s."
        if l.starts_with("[computedistances] time:") {
            time = l
                .trim_start_matches("[computedistances] time:")
                .split_whitespace()
                .next()
                .and_then(|s| s.parse::<f64>().ok());
        }
    }
    if mean.is_none() {
        eprintln!("CloudCompare output did not contain a mean distance:\n{text}");
    }
    Some((mean?, time, wall))
}

fn main() {
    let n: usize = std::env::args().nth(1).and_then(|s| s.parse().ok()).unwrap_or(100_000);
    let refp = sphere(n, 1.00, 1);
    let comp = sphere(n, 1.01, 2);
    let dir = tempfile::tempdir().expect("temp dir");
    write_ply(&dir.path().join("ref.ply"), &Mesh { vertices: refp.clone(), ..Mesh::default() }).unwrap();
    write_ply(&dir.path().join("comp.ply"), &Mesh { vertices: comp.clone(), ..Mesh::default() }).unwrap();
    let truth_mm = 10.0;
    let opt = C2cOptions::default();
    // Interleaved rounds (the machine is shared): per round, gaitrig twice
    // (index build included) and CloudCompare once; the best of each.
    let rounds: usize = std::env::var("GAITRIG_BENCH_ROUNDS").ok().and_then(|s| s.parse().ok()).unwrap_or(3);
    let mut best = f64::INFINITY;
    let mut mean = 0.0;
    let mut cc: Option<(f64, Option<f64>, f64)> = None;
    let mut cc_missing = false;
    for _ in 0..rounds.max(1) {
        for _ in 0..2 {
            let t0 = Instant::now();
            let r = Reference::new(&refp).unwrap();
            let d = c2c_distances(&comp, &r, &opt).unwrap();
            let s = stats(&d);
            best = best.min(t0.elapsed().as_secs_f64());
            mean = s.mean_mm;
        }
        if cc_missing {
            continue;
        }
        match cloudcompare(dir.path()) {
            Some(run) => {
                let t = |r: &(f64, Option<f64>, f64)| r.1.unwrap_or(r.2);
                if cc.as_ref().is_none_or(|b| t(&run) < t(b)) {
                    cc = Some(run);
                }
            }
            None => cc_missing = true,
        }
    }
    let vertical = {
        let r = Reference::new(&refp).unwrap();
        stats(&c2c_distances(&comp, &r, &C2cOptions { closest_point: false, ..opt }).unwrap()).mean_mm
    };
    let nn = {
        let r = Reference::new(&refp).unwrap();
        stats(&c2c_distances(&comp, &r, &C2cOptions { local_model: false, ..opt }).unwrap()).mean_mm
    };
    println!("bench_metric: concentric spheres r = 1.00 / 1.01 m, {n} points each, truth {truth_mm} mm, HF k = 12");
    println!(
        "  gaitrig HF closest point : mean {mean:.3} mm (error {:+.2} %), {best:.3} s (best of {}, {} threads)",
        100.0 * (mean - truth_mm) / truth_mm,
        2 * rounds.max(1),
        rayon::current_num_threads()
    );
    println!("  gaitrig HF vertical      : mean {vertical:.3} mm (CloudCompare's way of measuring)");
    println!("  gaitrig plain NN         : mean {nn:.3} mm");
    match cc {
        Some((m, t, wall)) => {
            let cc_mm = m * 1000.0;
            let cc_t = t.unwrap_or(wall);
            println!(
                "  CloudCompare 2.11 HF     : mean {cc_mm:.3} mm (error {:+.2} %), {cc_t:.3} s (best of {rounds}, {}; wall {wall:.2} s incl. start-up and loading)",
                100.0 * (cc_mm - truth_mm) / truth_mm,
                if t.is_some() { "its own C2C time" } else { "wall time" }
            );
            println!("  time ratio CloudCompare / gaitrig = {:.2}x", cc_t / best);
            println!(
                "  closer to the truth: {}",
                if (mean - truth_mm).abs() < (cc_mm - truth_mm).abs() { "gaitrig" } else { "CloudCompare" }
            );
        }
        None => {
            println!("  CloudCompare baseline MISSING (apt-get install cloudcompare); no ratio")
        }
    }
}
