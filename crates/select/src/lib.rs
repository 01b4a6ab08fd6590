//! The camera-selection framework (paper, section II; SYSTEM.md section 4):
//! the score matrix, Algorithm 1 (MSE of a camera set and the keyframe
//! assignment), the minimum and maximum sets, the forward pass (AII), the
//! reverse pass (ADI), and an exact k-median optimum for every k.
//!
//! Scores `a[c][f]` are in mm, lower is better. MSE(S) = (1/F) sum_f
//! (min_{c in S} `a[c][f]`)^2, in mm^2.
//!
//! File formats (version 1):
//! - scores CSV: header `camera,height_m,angle_deg,f1..fF`, one row per
//!   candidate camera; lines starting with `#` are comments (the simulation
//!   writes `# gaitrig scores v1, SYNTHETIC ...` there).
//! - events CSV: header `event,foot,keyframe`, keyframe 1-based.
//!
//! ```
//! use gaitrig_select::{mse, ScoreMatrix};
//! let m = ScoreMatrix::new(
//!     vec!["a".into(), "b".into()], vec![0.2, 0.4], vec![0.0, 90.0],
//!     vec![vec![1.0, 3.0], vec![2.0, 1.0]],
//! ).unwrap();
//! assert_eq!(mse(&m, &[0, 1]), (1.0 + 1.0) / 2.0);
//! assert_eq!(mse(&m, &[0]), (1.0 + 9.0) / 2.0);
//! ```

pub mod exact;
pub mod report;

use gaitrig_core::body::{GaitEvent, Side};
use serde::{Deserialize, Serialize};
use std::path::Path;

/// Errors of the selection framework.
#[derive(Debug, thiserror::Error)]
pub enum SelectionError {
    /// A file could not be read or written.
    #[error("cannot access file: {source}: {path}")]
    Io {
        /// Underlying error.
        source: std::io::Error,
        /// The file.
        path: String,
    },
    /// A CSV file is malformed.
    #[error("{reason} (line {line}): {path}")]
    Csv {
        /// What is wrong.
        reason: String,
        /// 1-based line.
        line: usize,
        /// The file.
        path: String,
    },
    /// The matrix is inconsistent.
    #[error("score matrix: {reason}")]
    Matrix {
        /// What is wrong.
        reason: String,
    },
}

/// Scores of every candidate camera at every keyframe.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ScoreMatrix {
    /// Camera names (the CSV's `camera` column).
    pub cameras: Vec<String>,
    /// Camera heights, m.
    pub height_m: Vec<f64>,
    /// Camera angles, degrees.
    pub angle_deg: Vec<f64>,
    /// `scores[c][f]`, mm.
    pub scores: Vec<Vec<f64>>,
}

impl ScoreMatrix {
    /// Checks and builds a matrix.
    pub fn new(
        cameras: Vec<String>,
        height_m: Vec<f64>,
        angle_deg: Vec<f64>,
        scores: Vec<Vec<f64>>,
    ) -> Result<ScoreMatrix, SelectionError> {
        let c = cameras.len();
        if c == 0 {
            return Err(SelectionError::Matrix { reason: "no cameras".into() });
        }
        if height_m.len() != c || angle_deg.len() != c || scores.len() != c {
            return Err(SelectionError::Matrix { reason: "column lengths differ".into() });
        }
        let f = scores[0].len();
        if f == 0 {
            return Err(SelectionError::Matrix { reason: "no keyframes".into() });
        }
        for (i, row) in scores.iter().enumerate() {
            if row.len() != f {
                return Err(SelectionError::Matrix {
                    reason: format!("camera {} has {} keyframes, expected {f}", cameras[i], row.len()),
                });
            }
            if let Some(j) = row.iter().position(|v| !v.is_finite() || *v < 0.0) {
                return Err(SelectionError::Matrix {
                    reason: format!("camera {} keyframe f{} is not a finite score >= 0", cameras[i], j + 1),
                });
            }
        }
        Ok(ScoreMatrix { cameras, height_m, angle_deg, scores })
    }

    /// Number of keyframes.
    pub fn frames(&self) -> usize {
        self.scores[0].len()
    }

    /// Reads a scores CSV.
    pub fn read_csv(path: &Path) -> Result<ScoreMatrix, SelectionError> {
        let text = std::fs::read_to_string(path)
            .map_err(|source| SelectionError::Io { source, path: path.display().to_string() })?;
        ScoreMatrix::parse_csv(&text, &path.display().to_string())
    }

    /// Parses scores CSV text; `path` names it in errors.
    pub fn parse_csv(text: &str, path: &str) -> Result<ScoreMatrix, SelectionError> {
        let err = |reason: String, line: usize| SelectionError::Csv { reason, line, path: path.to_string() };
        let mut rows =
            text.lines().enumerate().filter(|(_, l)| !l.trim().is_empty() && !l.trim_start().starts_with('#'));
        let (hl, header) = rows.next().ok_or_else(|| err("empty file".into(), 0))?;
        let h: Vec<&str> = header.split(',').map(str::trim).collect();
        if h.len() < 4 || h[0] != "camera" || h[1] != "height_m" || h[2] != "angle_deg" {
            return Err(err("header must be camera,height_m,angle_deg,f1..fN".into(), hl + 1));
        }
        for (j, name) in h[3..].iter().enumerate() {
            if *name != format!("f{}", j + 1) {
                return Err(err(format!("column {} must be f{}, found {name:?}", j + 4, j + 1), hl + 1));
            }
        }
        let (mut cams, mut hs, mut angs, mut sc) = (Vec::new(), Vec::new(), Vec::new(), Vec::new());
        for (n, line) in rows {
            let f: Vec<&str> = line.split(',').map(str::trim).collect();
            if f.len() != h.len() {
                return Err(err(format!("{} fields, expected {}", f.len(), h.len()), n + 1));
            }
            let num = |i: usize| {
                f[i].parse::<f64>()
                    .ok()
                    .filter(|v| v.is_finite())
                    .ok_or_else(|| err(format!("field {} is not a number: {:?}", h[i], f[i]), n + 1))
            };
            if cams.contains(&f[0].to_string()) {
                return Err(err(format!("camera {} appears twice", f[0]), n + 1));
            }
            cams.push(f[0].to_string());
            hs.push(num(1)?);
            angs.push(num(2)?);
            let mut row = Vec::with_capacity(h.len() - 3);
            #[allow(clippy::needless_range_loop)]
            for i in 3..h.len() {
                let v = num(i)?;
                if v < 0.0 {
                    return Err(err(format!("score {} is negative", h[i]), n + 1));
                }
                row.push(v);
            }
            sc.push(row);
        }
        ScoreMatrix::new(cams, hs, angs, sc).map_err(|e| err(e.to_string(), 0))
    }

    /// The CSV text: the header line and one row per camera (provenance
    /// goes to a sidecar, [`gaitrig_core::csvfile`]).
    pub fn to_csv(&self) -> String {
        let mut s = String::from("camera,height_m,angle_deg");
        for f in 0..self.frames() {
            s.push_str(&format!(",f{}", f + 1));
        }
        s.push('\n');
        for c in 0..self.cameras.len() {
            s.push_str(&format!("{},{},{}", self.cameras[c], self.height_m[c], self.angle_deg[c]));
            for v in &self.scores[c] {
                s.push_str(&format!(",{v:.3}"));
            }
            s.push('\n');
        }
        s
    }
}

/// One event keyframe.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct EventFrame {
    /// The event.
    pub event: GaitEvent,
    /// The foot.
    pub foot: Side,
    /// 0-based keyframe index.
    pub keyframe: usize,
}

/// Reads an events CSV (`event,foot,keyframe`, keyframe 1-based).
pub fn read_events_csv(path: &Path, frames: usize) -> Result<Vec<EventFrame>, SelectionError> {
    let text = std::fs::read_to_string(path)
        .map_err(|source| SelectionError::Io { source, path: path.display().to_string() })?;
    parse_events_csv(&text, frames, &path.display().to_string())
}

/// Parses events CSV text.
pub fn parse_events_csv(text: &str, frames: usize, path: &str) -> Result<Vec<EventFrame>, SelectionError> {
    let err = |reason: String, line: usize| SelectionError::Csv { reason, line, path: path.to_string() };
    let mut rows = text.lines().enumerate().filter(|(_, l)| !l.trim().is_empty() && !l.trim_start().starts_with('#'));
    let (hl, header) = rows.next().ok_or_else(|| err("empty file".into(), 0))?;
    if header.split(',').map(str::trim).collect::<Vec<_>>() != ["event", "foot", "keyframe"] {
        return Err(err("header must be event,foot,keyframe".into(), hl + 1));
    }
    let mut out = Vec::new();
    for (n, line) in rows {
        let f: Vec<&str> = line.split(',').map(str::trim).collect();
        if f.len() != 3 {
            return Err(err(format!("{} fields, expected 3", f.len()), n + 1));
        }
        let event = GaitEvent::from_name(f[0]).ok_or_else(|| err(format!("unknown event {:?}", f[0]), n + 1))?;
        let foot = match f[1] {
            "left" => Side::Left,
            "right" => Side::Right,
            o => {
                return Err(err(format!("foot must be left or right, found {o:?}"), n + 1));
            }
        };
        let k: usize = f[2].parse().map_err(|_| err(format!("keyframe is not an integer: {:?}", f[2]), n + 1))?;
        if k == 0 || k > frames {
            return Err(err(format!("keyframe {k} outside 1..={frames}"), n + 1));
        }
        out.push(EventFrame { event, foot, keyframe: k - 1 });
    }
    if out.is_empty() {
        return Err(err("no events".into(), 0));
    }
    Ok(out)
}

/// Writes an events CSV.
pub fn events_to_csv(events: &[EventFrame]) -> String {
    let mut s = String::from("event,foot,keyframe\n");
    for e in events {
        s.push_str(&format!("{},{},{}\n", e.event.name(), e.foot.name(), e.keyframe + 1));
    }
    s
}

/// Algorithm 1: the best camera of the set for every keyframe (ties: the
/// first in `set`). `set` must not be empty.
pub fn assignment(m: &ScoreMatrix, set: &[usize]) -> Vec<usize> {
    (0..m.frames())
        .map(|f| {
            let mut best = set[0];
            for &c in set {
                if m.scores[c][f] < m.scores[best][f] {
                    best = c;
                }
            }
            best
        })
        .collect()
}

/// Algorithm 1: MSE of a camera set, mm^2 (infinite for the empty set).
pub fn mse(m: &ScoreMatrix, set: &[usize]) -> f64 {
    if set.is_empty() {
        return f64::INFINITY;
    }
    let f = m.frames();
    (0..f)
        .map(|j| {
            let v = set.iter().map(|&c| m.scores[c][j]).fold(f64::INFINITY, f64::min);
            v * v
        })
        .sum::<f64>()
        / f as f64
}

fn dedup_keep_order(v: impl IntoIterator<Item = usize>) -> Vec<usize> {
    let mut out = Vec::new();
    for c in v {
        if !out.contains(&c) {
            out.push(c);
        }
    }
    out
}

fn best_camera(m: &ScoreMatrix, f: usize) -> usize {
    let mut best = 0;
    for c in 0..m.cameras.len() {
        if m.scores[c][f] < m.scores[best][f] {
            best = c;
        }
    }
    best
}

/// Minimum set: the best camera of each event keyframe.
pub fn min_set(m: &ScoreMatrix, events: &[EventFrame]) -> Vec<usize> {
    dedup_keep_order(events.iter().map(|e| best_camera(m, e.keyframe)))
}

/// Maximum set: the best camera of every keyframe.
pub fn max_set(m: &ScoreMatrix) -> Vec<usize> {
    dedup_keep_order((0..m.frames()).map(|f| best_camera(m, f)))
}

/// One step of the forward pass.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ForwardStep {
    /// The set after the step (indices).
    pub cameras: Vec<usize>,
    /// The camera added (None for the starting minimum set).
    pub added: Option<usize>,
    /// MSE of the set, mm^2.
    pub mse: f64,
    /// Attainable improvement index, 0..1.
    pub aii: f64,
}

/// One step of the reverse pass.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ReverseStep {
    /// The set after the step.
    pub cameras: Vec<usize>,
    /// The camera removed (None for the starting forward set).
    pub removed: Option<usize>,
    /// MSE of the set (on the reverse-pass matrix), mm^2.
    pub mse: f64,
    /// Attainable deterioration index, 0..1 (may exceed 1).
    pub adi: f64,
}

/// Algorithm 2: the camera whose addition lowers MSE most (ties: lowest index).
pub fn best_addition(m: &ScoreMatrix, set: &[usize]) -> Option<(usize, f64)> {
    let mut best: Option<(usize, f64)> = None;
    let mut s = set.to_vec();
    for c in 0..m.cameras.len() {
        if set.contains(&c) {
            continue;
        }
        s.push(c);
        let v = mse(m, &s);
        s.pop();
        if best.is_none_or(|(_, b)| v < b) {
            best = Some((c, v));
        }
    }
    best
}

/// Algorithm 3: the camera whose removal raises MSE least.
pub fn best_removal(m: &ScoreMatrix, set: &[usize]) -> Option<(usize, f64)> {
    if set.len() < 2 {
        return None;
    }
    let mut best: Option<(usize, f64)> = None;
    for (i, &c) in set.iter().enumerate() {
        let s: Vec<usize> = set.iter().enumerate().filter(|&(j, _)| j != i).map(|(_, &x)| x).collect();
        let v = mse(m, &s);
        if best.is_none_or(|(_, b)| v < b) {
            best = Some((c, v));
        }
    }
    best
}

/// The forward pass from the minimum set until MSE reaches MSE(maximum set);
/// returns the steps and the index of the stopping step: the last set before
/// the first addition that gains less than `aii_step` of AII.
pub fn forward_pass(m: &ScoreMatrix, min: &[usize], max: &[usize], aii_step: f64) -> (Vec<ForwardStep>, usize) {
    let hi = mse(m, min);
    let lo = mse(m, max);
    let aii = |v: f64| {
        if hi - lo > 0.0 { (hi - v) / (hi - lo) } else { 1.0 }
    };
    let mut steps = vec![ForwardStep { cameras: min.to_vec(), added: None, mse: hi, aii: aii(hi) }];
    let mut set = min.to_vec();
    let mut cur = hi;
    while cur > lo + 1e-9 * lo.max(1.0) {
        let Some((c, v)) = best_addition(m, &set) else {
            break;
        };
        set.push(c);
        cur = v;
        steps.push(ForwardStep { cameras: set.clone(), added: Some(c), mse: v, aii: aii(v) });
    }
    let stop =
        (1..steps.len()).find(|&i| steps[i].aii - steps[i - 1].aii < aii_step).map_or(steps.len() - 1, |i| i - 1);
    (steps, stop)
}

/// The reverse pass from `start` (the forward-pass set), on matrix `m`
/// (the repaired scores, or the same matrix), removing down to one camera.
/// ADI uses MSE_min' = MSE(start) and MSE_max' = MSE(minimum set) on `m`.
/// Returns the steps and the index of the stopping step: the smallest set
/// before ADI first exceeds `adi_max`.
pub fn reverse_pass(m: &ScoreMatrix, start: &[usize], min: &[usize], adi_max: f64) -> (Vec<ReverseStep>, usize) {
    let lo = mse(m, start);
    let hi = mse(m, min);
    let adi = |v: f64| {
        if hi - lo > 0.0 {
            (v - lo) / (hi - lo)
        } else if v > lo {
            f64::INFINITY
        } else {
            0.0
        }
    };
    let mut steps = vec![ReverseStep { cameras: start.to_vec(), removed: None, mse: lo, adi: 0.0 }];
    let mut set = start.to_vec();
    while let Some((c, v)) = best_removal(m, &set) {
        set.retain(|&x| x != c);
        steps.push(ReverseStep { cameras: set.clone(), removed: Some(c), mse: v, adi: adi(v) });
    }
    let stop = (1..steps.len()).find(|&i| steps[i].adi > adi_max).map_or(steps.len() - 1, |i| i - 1);
    (steps, stop)
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    pub(crate) fn matrix(c: usize, f: usize, vals: &[f64]) -> ScoreMatrix {
        ScoreMatrix::new(
            (0..c).map(|i| format!("c{i}")).collect(),
            vec![0.2; c],
            (0..c).map(|i| i as f64 * 15.0).collect(),
            (0..c).map(|i| vals[i * f..(i + 1) * f].to_vec()).collect(),
        )
        .unwrap()
    }

    fn subsets(c: usize, k: usize) -> Vec<Vec<usize>> {
        (0u32..(1 << c))
            .filter(|m| m.count_ones() as usize == k)
            .map(|m| (0..c).filter(|i| m >> i & 1 == 1).collect())
            .collect()
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(24))]
        /// The exact search (with its Lagrangian bound) against enumeration on
        /// larger matrices, including near-ties that stress the pruning.
        #[test]
        fn exact_optimum_equals_enumeration_on_14_cameras(
            vals in proptest::collection::vec(1.0f64..50.0, 14 * 12),
            ties in proptest::collection::vec(0usize..14, 0..6),
        ) {
            let mut vals = vals;
            for (n, &c) in ties.iter().enumerate() {
                // Copy a camera's row onto another: exact ties between cameras.
                let d = (c + n + 1) % 14;
                for t in 0..12 {
                    vals[d * 12 + t] = vals[c * 12 + t];
                }
            }
            let m = matrix(14, 12, &vals);
            for k in 2..=5 {
                let r = exact::optimum(&m, k, &exact::Limits::default());
                prop_assert!(r.proven);
                let brute = subsets(14, k).iter().map(|s| mse(&m, s)).fold(f64::INFINITY, f64::min);
                prop_assert!((r.mse - brute).abs() < 1e-9 * brute.max(1.0), "k {} exact {} brute {}", k, r.mse, brute);
            }
        }
    }

    proptest! {
        #[test]
        fn algorithms_agree_with_brute_force(vals in proptest::collection::vec(1.0f64..200.0, 7 * 6)) {
            let m = matrix(7, 6, &vals);
            // Algorithm 1 against a direct double loop.
            let set = vec![1, 3, 5];
            let mut direct = 0.0;
            for f in 0..6 {
                let mut b = f64::INFINITY;
                for &c in &set { b = b.min(m.scores[c][f]); }
                direct += b * b;
            }
            prop_assert!((mse(&m, &set) - direct / 6.0).abs() < 1e-9);
            let a = assignment(&m, &set);
            for (f, &af) in a.iter().enumerate() { prop_assert!(set.iter().all(|&c| m.scores[af][f] <= m.scores[c][f])); }
            // Algorithm 2 / 3 against enumeration.
            let add = best_addition(&m, &set).unwrap();
            let brute = (0..7).filter(|c| !set.contains(c)).map(|c| { let mut s = set.clone(); s.push(c); mse(&m, &s) }).fold(f64::INFINITY, f64::min);
            prop_assert!((add.1 - brute).abs() < 1e-9);
            let rem = best_removal(&m, &set).unwrap();
            let brute = (0..3).map(|i| { let mut s = set.clone(); s.remove(i); mse(&m, &s) }).fold(f64::INFINITY, f64::min);
            prop_assert!((rem.1 - brute).abs() < 1e-9);
            // Exact optimum against enumeration, and never worse than greedy.
            let events = vec![EventFrame { event: GaitEvent::IC, foot: Side::Right, keyframe: 0 }];
            let min = min_set(&m, &events);
            let max = max_set(&m);
            let (fw, _) = forward_pass(&m, &min, &max, 0.05);
            for k in 1..=4usize {
                let r = exact::optimum(&m, k, &exact::Limits::default());
                let brute = subsets(7, k).iter().map(|s| mse(&m, s)).fold(f64::INFINITY, f64::min);
                prop_assert!(r.proven);
                prop_assert!((r.mse - brute).abs() < 1e-9 * brute.max(1.0), "k {} exact {} brute {}", k, r.mse, brute);
                if let Some(step) = fw.iter().find(|s| s.cameras.len() == k) {
                    prop_assert!(r.mse <= step.mse + 1e-9);
                }
            }
            // Forward pass ends at MSE(max set), AII monotone to 1.
            let last = fw.last().unwrap();
            prop_assert!((last.mse - mse(&m, &max)).abs() < 1e-9 * last.mse.max(1.0) || last.mse <= mse(&m, &max));
            prop_assert!(fw.windows(2).all(|w| w[1].aii >= w[0].aii - 1e-12));
        }
    }

    #[test]
    fn csv_round_trip_and_errors() {
        let m = matrix(3, 2, &[1.0, 2.0, 3.0, 4.0, 5.0, 6.0]);
        let text = format!("# SYNTHETIC (a file written before provenance sidecars)\n{}", m.to_csv());
        let back = ScoreMatrix::parse_csv(&text, "s.csv").unwrap();
        assert_eq!(back, m);
        let e = ScoreMatrix::parse_csv("camera,height_m,angle_deg,f1\nc0,0.2,0,x\n", "s.csv").unwrap_err().to_string();
        assert!(e.contains("line 2") && e.ends_with("s.csv"), "{e}");
        let e = parse_events_csv("event,foot,keyframe\nIC,left,31\n", 30, "e.csv").unwrap_err().to_string();
        assert!(e.contains("keyframe 31"), "{e}");
        let ev = vec![EventFrame { event: GaitEvent::TO, foot: Side::Left, keyframe: 4 }];
        assert_eq!(parse_events_csv(&events_to_csv(&ev), 30, "e.csv").unwrap(), ev);
    }

    #[test]
    fn reverse_pass_stops_at_adi_threshold() {
        // Four cameras each best at one frame, with growing importance.
        let vals = [1.0, 9.0, 9.0, 9.0, 9.0, 1.0, 9.0, 9.0, 9.0, 9.0, 1.0, 9.0, 9.0, 9.0, 9.0, 1.0];
        let m = matrix(4, 4, &vals);
        let (steps, stop) = reverse_pass(&m, &[0, 1, 2, 3], &[0], 0.5);
        assert_eq!(steps.len(), 4);
        assert!(steps[stop].adi <= 0.5 && steps.get(stop + 1).is_none_or(|s| s.adi > 0.5));
    }
}
