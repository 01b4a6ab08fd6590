//! Accuracy against a known truth (the digital actor's keypoints): per gait
//! keypoint the median and 95th-percentile 3D error, and how many frames
//! had the keypoint at all.
//!
//! ```
//! use gaitrig_markerless::eval::{errors, table};
//! use nalgebra::Point3;
//! let truth = vec![[Point3::origin(); 11]; 4];
//! let mut got = vec![[Some(Point3::new(0.01, 0.0, 0.0)); 11]; 4];
//! got[3][0] = None;
//! let e = errors(&got, &truth);
//! assert_eq!(e[0].frames, 3);
//! assert!((e[0].median_mm.unwrap() - 10.0).abs() < 1e-9);
//! assert!(table(&e).contains("pelvis"));
//! ```

use std::fmt::Write;

use nalgebra::Point3;

use gaitrig_core::body::Keypoint;

/// One keypoint's 3D error.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct KeypointError {
    /// The keypoint's name (`l_knee`).
    pub name: &'static str,
    /// Frames compared (the keypoint present).
    pub frames: usize,
    /// Frames where it was missing.
    pub missing: usize,
    /// Median error, mm.
    pub median_mm: Option<f64>,
    /// 95th percentile, mm.
    pub p95_mm: Option<f64>,
    /// Mean signed offset (reconstruction minus truth), mm, world axes.
    pub bias_mm: Option<[f64; 3]>,
}

fn percentile(sorted: &[f64], q: f64) -> Option<f64> {
    if sorted.is_empty() {
        return None;
    }
    let i = ((sorted.len() - 1) as f64 * q).round() as usize;
    Some(sorted[i])
}

/// Errors of `got` against `truth`, frame by frame (same length), per
/// [`Keypoint::ALL`].
pub fn errors(got: &[[Option<Point3<f64>>; 11]], truth: &[[Point3<f64>; 11]]) -> Vec<KeypointError> {
    Keypoint::ALL
        .iter()
        .map(|k| {
            let i = k.index();
            let mut e = Vec::new();
            let mut bias = nalgebra::Vector3::zeros();
            let mut missing = 0;
            for (g, t) in got.iter().zip(truth) {
                match g[i] {
                    Some(p) => {
                        e.push((p - t[i]).norm() * 1e3);
                        bias += (p - t[i]) * 1e3;
                    }
                    None => missing += 1,
                }
            }
            e.sort_by(f64::total_cmp);
            let n = e.len();
            KeypointError {
                name: k.name(),
                frames: n,
                missing,
                median_mm: percentile(&e, 0.5),
                p95_mm: percentile(&e, 0.95),
                bias_mm: (n > 0).then(|| [bias.x / n as f64, bias.y / n as f64, bias.z / n as f64]),
            }
        })
        .collect()
}

/// The errors as a text table.
pub fn table(e: &[KeypointError]) -> String {
    let mut s = String::from("keypoint   frames missing  median mm   p95 mm   bias x/y/z mm\n");
    let f = |v: Option<f64>| v.map_or("-".to_string(), |v| format!("{v:.1}"));
    for k in e {
        let b = k.bias_mm.map_or("-".into(), |b| format!("{:+.0}/{:+.0}/{:+.0}", b[0], b[1], b[2]));
        let _ = writeln!(
            s,
            "{:<10} {:>6} {:>7} {:>10} {:>8}   {b}",
            k.name,
            k.frames,
            k.missing,
            f(k.median_mm),
            f(k.p95_mm)
        );
    }
    s
}
