//! OpenSim marker files (`.trc`) as Pose2Sim writes them.
//!
//! Five header lines (tab separated): `PathFileType 4 (X/Y/Z) <name>`; the
//! field names `DataRate CameraRate NumFrames NumMarkers Units OrigDataRate
//! OrigDataStartFrame OrigNumFrames`; their values (units `m`, start frame
//! the first frame number); `Frame# Time` and each marker name followed by
//! two empty cells; and `X1 Y1 Z1 X2 ...` after two empty cells. Then one row
//! per frame: the frame number, the time (s) and the coordinates, metres.
//! As Pose2Sim does (its `zup2yup`), a Z-up world point (x, y, z) is written
//! as (y, z, x), the Y-up frame OpenSim expects. A missing marker's cells
//! are empty.
//!
//! ```
//! use gaitrig_markerless::trc::to_string;
//! use nalgebra::Point3;
//! let t = to_string("trial.trc", 60.0, &[(0, 0.0), (1, 1.0 / 60.0)],
//!     &[("l_knee", vec![Some(Point3::new(1.0, 2.0, 3.0)), None])]);
//! let lines: Vec<&str> = t.lines().collect();
//! assert_eq!(lines[0], "PathFileType\t4\t(X/Y/Z)\ttrial.trc");
//! assert_eq!(lines[2], "60\t60\t2\t1\tm\t60\t0\t2");
//! assert_eq!(lines[5], "0\t0.000000\t2.000000\t3.000000\t1.000000");
//! assert_eq!(lines[6], "1\t0.016667\t\t\t");
//! ```

use std::fmt::Write;
use std::path::Path;

use nalgebra::Point3;

/// The TRC text of `markers` (name, one point per frame) over `frames`
/// (frame number, time s) at `rate` Hz; `name` goes into the first line.
pub fn to_string(name: &str, rate: f64, frames: &[(u64, f64)], markers: &[(&str, Vec<Option<Point3<f64>>>)]) -> String {
    let mut s = String::new();
    let first = frames.first().map_or(0, |f| f.0);
    let _ = writeln!(s, "PathFileType\t4\t(X/Y/Z)\t{name}");
    let _ = writeln!(
        s,
        "DataRate\tCameraRate\tNumFrames\tNumMarkers\tUnits\tOrigDataRate\tOrigDataStartFrame\tOrigNumFrames"
    );
    let _ = writeln!(s, "{rate}\t{rate}\t{}\t{}\tm\t{rate}\t{first}\t{}", frames.len(), markers.len(), frames.len());
    s.push_str("Frame#\tTime");
    for (m, _) in markers {
        let _ = write!(s, "\t{m}\t\t");
    }
    s.push('\n');
    s.push('\t');
    for i in 1..=markers.len() {
        let _ = write!(s, "\tX{i}\tY{i}\tZ{i}");
    }
    s.push('\n');
    for (row, (frame, t)) in frames.iter().enumerate() {
        let _ = write!(s, "{frame}\t{t:.6}");
        for (_, pts) in markers {
            match pts.get(row).copied().flatten() {
                Some(p) => {
                    let _ = write!(s, "\t{:.6}\t{:.6}\t{:.6}", p.y, p.z, p.x);
                }
                None => s.push_str("\t\t\t"),
            }
        }
        s.push('\n');
    }
    s
}

/// Writes the TRC file (its file name goes into the header).
pub fn write(
    path: &Path,
    rate: f64,
    frames: &[(u64, f64)],
    markers: &[(&str, Vec<Option<Point3<f64>>>)],
) -> std::io::Result<()> {
    let name = path.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
    std::fs::write(path, to_string(&name, rate, frames, markers))
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn every_row_has_two_plus_three_cells_per_marker() {
        let frames: Vec<(u64, f64)> = (10..15).map(|f| (f, f as f64 / 60.0)).collect();
        let m: Vec<(&str, Vec<Option<Point3<f64>>>)> = vec![
            ("a", (0..5).map(|i| (i != 2).then(|| Point3::new(i as f64, 0.0, 1.0))).collect()),
            ("b", vec![Some(Point3::origin()); 5]),
        ];
        let t = to_string("x.trc", 60.0, &frames, &m);
        let lines: Vec<&str> = t.lines().collect();
        assert_eq!(lines.len(), 5 + 5);
        assert_eq!(lines[3], "Frame#\tTime\ta\t\t\tb\t\t");
        assert_eq!(lines[4], "\t\tX1\tY1\tZ1\tX2\tY2\tZ2");
        for l in &lines[5..] {
            assert_eq!(l.split('\t').count(), 2 + 3 * 2, "{l:?}");
        }
        assert!(lines[7].starts_with("12\t0.200000\t\t\t\t0.000000"), "{}", lines[7]);
        assert_eq!(lines[2].split('\t').nth(6), Some("10"));
    }
}
