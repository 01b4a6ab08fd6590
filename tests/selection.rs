//! Camera-selection framework end to end: the SYNTHETIC simulation on a few
//! candidate cameras, its qualitative findings, and `gaitstage select`.
#![allow(clippy::unwrap_used)]

use gaitrig::selection::exact::Limits;
use gaitrig::selection::report::{layout_toml, run};
use gaitrig::selection::{ScoreMatrix, events_to_csv};
use gaitrig::sim::actor::{Actor, ActorParams};
use gaitrig::sim::grid::candidate_grid;
use gaitrig::sim::simulate::{SimOptions, event_keyframes, provenance, score_matrices, score_matrix};

fn index(name: &str) -> usize {
    candidate_grid().iter().position(|c| c.name == name).unwrap()
}

#[test]
fn simulation_is_deterministic_and_side_views_score_best() {
    let actor = Actor::new(ActorParams::default()).unwrap();
    let grid = candidate_grid();
    let names = ["a000_h0.4", "a090_h0.4", "a180_h0.4", "a270_h0.4"];
    let opt = SimOptions { cameras: names.iter().map(|n| index(n)).collect(), stride: 8, ..SimOptions::default() };
    let m = score_matrix(&actor, &grid, &opt).unwrap();
    assert_eq!(m.cameras, names);
    assert_eq!(m.frames(), 30);
    let again = score_matrix(&actor, &grid, &opt).unwrap();
    assert_eq!(m, again, "deterministic for a seed");
    let other = score_matrix(&actor, &grid, &SimOptions { seed: 2, ..opt.clone() }).unwrap();
    assert_ne!(m, other, "the seed matters");
    let mean = |c: usize| m.scores[c].iter().sum::<f64>() / 30.0;
    let (front, left, rear, right) = (mean(0), mean(1), mean(2), mean(3));
    assert!(
        left < front && left < rear && right < front && right < rear,
        "side views best: front {front} left {left} rear {rear} right {right}"
    );

    // The whole framework on this small matrix.
    let events = event_keyframes(&actor);
    let r = run(&m, &events, None, 0.05, 0.5, &Limits::default(), provenance(&opt)).unwrap();
    let v = serde_json::to_value(&r).unwrap();
    for key in ["min_set", "max_set", "forward", "forward_stop", "reverse", "reverse_stop", "assignment", "optimal"] {
        assert!(v.get(key).is_some(), "JSON key {key}");
    }
    for o in &r.optimal {
        assert!(o.proven);
        if let Some(g) = o.greedy_mse {
            assert!(o.mse <= g + 1e-9);
        }
    }
    assert_eq!(r.assignment.len(), 30);
    let toml_text = layout_toml(&m, &r.reverse_stop.cameras, 2.5, &provenance(&opt));
    let t: toml::Table = toml::from_str(&toml_text).unwrap();
    let cams = t["camera"].as_array().unwrap();
    assert_eq!(cams.len(), r.reverse_stop.cameras.len());
    for c in cams {
        for k in ["id", "angle_deg", "height_m", "radius_m"] {
            assert!(c.get(k).is_some(), "layout key {k}");
        }
    }
}

/// The other finding: frontal and rear views place the far leg
/// worst (the paper's Table II picks side views for 21 of 30 keyframes). The far leg of a camera is the leg
/// farther from it at that keyframe (the one the near leg hides, whose
/// fore-aft placement lies along the viewing ray in a frontal or rear view);
/// its score is the C2C of that leg's reconstructed vertices against its
/// own ground-truth surface.
#[test]
fn frontal_and_rear_views_score_worst_for_the_far_leg() {
    let actor = Actor::new(ActorParams::default()).unwrap();
    let grid = candidate_grid();
    let angles = [0, 45, 90, 135, 180, 225, 270, 315];
    let names: Vec<String> = angles.iter().map(|a| format!("a{a:03}_h0.4")).collect();
    // Leg swaps are rare random events that weigh heavily on one leg's
    // score: the mean over three seeds.
    let seeds = [1, 2, 3];
    let (mut far, mut near) = (vec![0.0; angles.len()], vec![0.0; angles.len()]);
    for seed in seeds {
        let opt =
            SimOptions { cameras: names.iter().map(|n| index(n)).collect(), stride: 16, seed, ..SimOptions::default() };
        let s = score_matrices(&actor, &grid, &opt).unwrap();
        if seed == 1 {
            assert_eq!(s.subischial, score_matrix(&actor, &grid, &opt).unwrap(), "the same subischial scores");
        }
        let mean = |m: &gaitrig::selection::ScoreMatrix, c: usize| m.scores[c].iter().sum::<f64>() / m.frames() as f64;
        for c in 0..angles.len() {
            far[c] += mean(&s.far_leg, c) / seeds.len() as f64;
            near[c] += mean(&s.near_leg, c) / seeds.len() as f64;
        }
    }
    let table: Vec<String> =
        angles.iter().zip(far.iter().zip(&near)).map(|(a, (f, n))| format!("{a}: far {f:.1} near {n:.1}")).collect();
    let table = table.join(", ");
    // Every frontal and rear view (within 45 deg of the walking axis: 315,
    // 0, 45 and 135, 180, 225) places the far leg worse than both side views.
    let side = far[2].max(far[6]);
    for (i, &a) in angles.iter().enumerate() {
        if a != 90 && a != 270 {
            assert!(far[i] > side, "far leg at {a} deg worse than the side views (mm): {table}");
        }
    }
    eprintln!("far / near leg mean scores at 0.4 m (mm): {table}");
}

#[test]
fn select_cli_prints_the_json_report_and_writes_pictures() {
    let d = tempfile::tempdir().unwrap();
    // A 6-camera matrix with a known structure: camera i is best at frames
    // congruent to i mod 6.
    let m = ScoreMatrix::new(
        (0..6).map(|i| format!("cam{i}")).collect(),
        vec![0.2, 0.2, 0.4, 0.4, 0.6, 0.6],
        vec![0.0, 90.0, 180.0, 270.0, 45.0, 135.0],
        (0..6)
            .map(|i| (0..30).map(|f| if f % 6 == i { 10.0 } else { 20.0 + (i * 7 + f) as f64 % 5.0 }).collect())
            .collect(),
    )
    .unwrap();
    std::fs::write(d.path().join("scores.csv"), m.to_csv()).unwrap();
    let actor = Actor::new(ActorParams::default()).unwrap();
    std::fs::write(d.path().join("events.csv"), events_to_csv(&event_keyframes(&actor))).unwrap();
    let out = d.path().join("out");
    let o = std::process::Command::new(env!("CARGO_BIN_EXE_gaitstage"))
        .args(["select", "--json", "--scores"])
        .arg(d.path().join("scores.csv"))
        .arg("--events")
        .arg(d.path().join("events.csv"))
        .arg("--out")
        .arg(&out)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(v["max_set"].as_array().unwrap().len(), 6);
    assert!(v["optimal"].as_array().unwrap().iter().all(|o| o["proven"] == true));
    for f in ["heatmap.svg", "heatmap.png", "passes.svg", "passes.png", "layout.toml", "select.json"] {
        assert!(out.join(f).is_file(), "{f}");
    }
    // A broken scores file names the file and line.
    std::fs::write(d.path().join("bad.csv"), "camera,height_m,angle_deg,f1\nc,0.2,0,abc\n").unwrap();
    let o = std::process::Command::new(env!("CARGO_BIN_EXE_gaitstage"))
        .args(["select", "--scores"])
        .arg(d.path().join("bad.csv"))
        .arg("--events")
        .arg(d.path().join("events.csv"))
        .output()
        .unwrap();
    assert!(!o.status.success());
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(e.contains("line 2") && e.contains("bad.csv"), "{e}");
}
