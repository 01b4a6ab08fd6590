//! `gaitstage simulate --ara blazepose` on a reduced grid (12 cameras: 4
//! angles x 3 heights, at 3 keyframes), through the real BlazePose network:
//! the matrices and heatmaps are written, failed views are counted (in the
//! scores' provenance, `failed_views.csv` and the summary line) and scored
//! as the null reconstruction, a rerun redoes nothing (and a lost view
//! alone), and `gaitstage select` runs on the result.

#![allow(clippy::unwrap_used)]

use std::path::Path;
use std::process::Command;

fn gaitstage(args: &[&str]) -> String {
    let o = Command::new(env!("CARGO_BIN_EXE_gaitstage")).args(args).env("RUST_LOG", "warn").output().unwrap();
    let stdout = String::from_utf8_lossy(&o.stdout).to_string();
    assert!(o.status.success(), "gaitstage {args:?}: {}\n{stdout}", String::from_utf8_lossy(&o.stderr));
    stdout
}

fn mtimes(dir: &Path) -> Vec<(String, std::time::SystemTime)> {
    let mut v: Vec<_> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| {
            let e = e.unwrap();
            (e.file_name().to_string_lossy().to_string(), e.metadata().unwrap().modified().unwrap())
        })
        .collect();
    v.sort();
    v
}

#[test]
fn blazepose_sweep_on_a_reduced_grid_counts_failures_resumes_and_feeds_select() {
    let d = tempfile::tempdir().unwrap();
    let out = d.path().join("bp");
    let o = out.to_str().unwrap();
    // Angles 0, 90, 180, 270 at heights 0.0, 0.6, 1.2.
    let args = [
        "simulate",
        "--ara",
        "blazepose",
        "--out",
        o,
        "--cameras",
        "0,6,12,18,72,78,84,90,144,150,156,162",
        "--keyframes",
        "0,10,20",
        "--workers",
        "3",
        "--pose-workers",
        "2",
    ];
    let first = gaitstage(&args);
    assert!(first.contains("12 cameras x 3 keyframes, 36 views run now, 0 resumed"), "{first}");
    for f in [
        "scores.csv",
        "scores_far_leg.csv",
        "scores_near_leg.csv",
        "events.csv",
        "views.csv",
        "failed_views.csv",
        "heatmaps/scores/heatmap.png",
        "heatmaps/far_leg/heatmap.svg",
        "heatmaps/near_leg/heatmap.png",
    ] {
        assert!(out.join(f).is_file(), "{f}");
    }
    let views = std::fs::read_to_string(out.join("views.csv")).unwrap();
    let rows: Vec<Vec<&str>> = views.lines().skip(1).map(|l| l.split(',').collect()).collect();
    assert_eq!(rows.len(), 36);
    let failed: Vec<&Vec<&str>> = rows.iter().filter(|r| r[2] != "ok").collect();
    let failed_csv = std::fs::read_to_string(out.join("failed_views.csv")).unwrap();
    assert_eq!(failed_csv.lines().count() - 1, failed.len());
    assert!(first.contains(&format!("; {} failed views", failed.len())), "{first}");
    let scores = std::fs::read_to_string(out.join("scores.csv.json")).unwrap();
    assert!(scores.contains(&format!("failed views: {} of 36", failed.len())), "{scores}");
    assert!(scores.contains("BlazePose") && !scores.contains("SYNTHETIC"));
    // A failed view stays in the matrix with the null score; the network
    // finds the actor in most views above the floor, within 350 mm.
    let sub = |r: &Vec<&str>| r[4].parse::<f64>().unwrap();
    assert!(failed.iter().all(|r| sub(r) > 500.0), "{failed:?}");
    let ok: Vec<f64> = rows.iter().filter(|r| r[2] == "ok").map(sub).collect();
    let above_floor_ok = rows.iter().filter(|r| r[2] == "ok" && !r[0].ends_with("h0.0")).count();
    assert!(above_floor_ok >= 18, "{above_floor_ok} of 24 views above the floor found\n{views}");
    let mut sorted = ok.clone();
    sorted.sort_by(f64::total_cmp);
    assert!(sorted[sorted.len() / 2] < 350.0, "median subischial error {sorted:?}");
    let m = gaitrig::selection::ScoreMatrix::read_csv(&out.join("scores.csv")).unwrap();
    assert_eq!((m.cameras.len(), m.frames()), (12, 3));

    // Resumed: nothing is redone.
    let results = out.join("results");
    let before = mtimes(&results);
    let again = gaitstage(&args);
    assert!(again.contains("0 views run now, 36 resumed"), "{again}");
    assert_eq!(mtimes(&results), before);
    // A lost view is redone alone.
    std::fs::remove_file(results.join("000004.json")).unwrap();
    let third = gaitstage(&args);
    assert!(third.contains("1 views run now, 35 resumed"), "{third}");
    assert_eq!(std::fs::read_to_string(out.join("views.csv")).unwrap().lines().count(), 37);

    // gaitstage select reads it unchanged.
    let sel = out.join("select");
    let s = gaitstage(&[
        "select",
        "--scores",
        out.join("scores.csv").to_str().unwrap(),
        "--events",
        out.join("events.csv").to_str().unwrap(),
        "--out",
        sel.to_str().unwrap(),
    ]);
    assert!(s.contains("(measured scores)") && s.contains("reverse stop"), "{s}");
    assert!(sel.join("heatmap.png").is_file() && sel.join("layout.toml").is_file());
}
