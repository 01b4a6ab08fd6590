//! Calibration boards: the `--board` spec, the board's geometry (corner ids
//! and their positions on the board) and its printed pattern.
//!
//! Specs, sizes in metres:
//! - `chessboard:COLSxROWS:SQUARE`: a chessboard with COLS x ROWS inner
//!   corners (OpenCV's pattern size), e.g. `chessboard:9x6:0.025`.
//! - `charuco:SQX xSQY:SQUARE:MARKER:DICT`: a ChArUco board of SQX x SQY
//!   squares with ArUco markers of side MARKER from dictionary DICT (OpenCV's
//!   names, e.g. `DICT_4X4_50`), e.g. `charuco:7x5:0.04:0.03:DICT_4X4_50`.
//!
//! Board frame: x along the columns, y along the rows, z = x cross y (into
//! the board seen from its printed side), metres. Chessboard inner corner
//! `(i, j)` has id `j * cols + i` and lies at `(i * s, j * s, 0)`; the squares
//! extend one square beyond the inner corners, and a white margin of one more
//! square surrounds them. ChArUco corners and markers are exactly OpenCV's
//! (`CharucoBoard::create`), and the board has a white margin of one square.
//!
//! ```
//! use gaitrig_calib::board::BoardSpec;
//! let b: BoardSpec = "chessboard:9x6:0.025".parse().unwrap();
//! assert_eq!(b.corner_count(), 54);
//! assert_eq!(b.to_string(), "chessboard:9x6:0.025");
//! let c: BoardSpec = "charuco:7x5:0.04:0.03:DICT_4X4_50".parse().unwrap();
//! assert_eq!(c.corner_count(), 24);
//! assert!("chessboard:9x6".parse::<BoardSpec>().is_err());
//! ```

use std::fmt;
use std::str::FromStr;

use nalgebra::{Point2, Point3};
use opencv::core::{Mat, Ptr, Vector};
use opencv::prelude::*;

/// Errors of board specs and board construction.
#[derive(Debug, thiserror::Error)]
pub enum BoardError {
    /// A spec that does not parse.
    #[error("board spec {spec:?}: {reason} (expected chessboard:9x6:0.025 or charuco:7x5:0.04:0.03:DICT_4X4_50)")]
    Spec {
        /// The spec.
        spec: String,
        /// What is wrong.
        reason: String,
    },
    /// OpenCV failed.
    #[error("OpenCV: {0}")]
    OpenCv(#[from] opencv::Error),
}

/// A board as given by `--board`.
#[derive(Debug, Clone, PartialEq)]
pub enum BoardSpec {
    /// Chessboard with inner corners `cols` x `rows`.
    Chessboard {
        /// Inner corners per row.
        cols: u32,
        /// Inner corners per column.
        rows: u32,
        /// Square side, m.
        square_m: f64,
    },
    /// ChArUco board.
    Charuco {
        /// Squares along x.
        squares_x: u32,
        /// Squares along y.
        squares_y: u32,
        /// Square side, m.
        square_m: f64,
        /// Marker side, m.
        marker_m: f64,
        /// The ArUco dictionary of its markers.
        dictionary: ArucoDictionary,
    },
}

/// One of OpenCV's predefined ArUco dictionaries (`DICT_4X4_50` ...
/// `DICT_7X7_1000`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ArucoDictionary(usize);

impl ArucoDictionary {
    /// By OpenCV's name (case-insensitive), e.g. `DICT_4X4_50`.
    pub fn from_name(name: &str) -> Option<ArucoDictionary> {
        let name = name.trim().to_ascii_uppercase();
        DICTS.iter().position(|(n, _)| *n == name).map(ArucoDictionary)
    }
    /// OpenCV's name.
    pub fn name(self) -> &'static str {
        DICTS[self.0].0
    }
    /// Markers in the dictionary.
    pub fn capacity(self) -> u32 {
        [50, 100, 250, 1000][self.0 % 4]
    }
    fn opencv_code(self) -> i32 {
        DICTS[self.0].1
    }
}

impl fmt::Display for ArucoDictionary {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

const DICTS: [(&str, i32); 16] = [
    ("DICT_4X4_50", 0),
    ("DICT_4X4_100", 1),
    ("DICT_4X4_250", 2),
    ("DICT_4X4_1000", 3),
    ("DICT_5X5_50", 4),
    ("DICT_5X5_100", 5),
    ("DICT_5X5_250", 6),
    ("DICT_5X5_1000", 7),
    ("DICT_6X6_50", 8),
    ("DICT_6X6_100", 9),
    ("DICT_6X6_250", 10),
    ("DICT_6X6_1000", 11),
    ("DICT_7X7_50", 12),
    ("DICT_7X7_100", 13),
    ("DICT_7X7_250", 14),
    ("DICT_7X7_1000", 15),
];

impl FromStr for BoardSpec {
    type Err = BoardError;
    fn from_str(s: &str) -> Result<BoardSpec, BoardError> {
        let err = |reason: &str| BoardError::Spec { spec: s.to_string(), reason: reason.to_string() };
        let parts: Vec<&str> = s.split(':').collect();
        let dims = |p: &str| -> Result<(u32, u32), BoardError> {
            let (a, b) = p.split_once(['x', 'X']).ok_or_else(|| err("size must be COLSxROWS"))?;
            let a: u32 = a.trim().parse().map_err(|_| err("size must be two integers"))?;
            let b: u32 = b.trim().parse().map_err(|_| err("size must be two integers"))?;
            Ok((a, b))
        };
        let metres = |p: &str, what: &str| -> Result<f64, BoardError> {
            let v: f64 = p.trim().parse().map_err(|_| err(&format!("{what} must be a number in metres")))?;
            if !(v.is_finite() && v > 0.0 && v < 2.0) {
                return Err(err(&format!("{what} must be between 0 and 2 m")));
            }
            Ok(v)
        };
        match parts.first().map(|p| p.to_ascii_lowercase()).as_deref() {
            Some("chessboard") => {
                if parts.len() != 3 {
                    return Err(err("a chessboard spec has 3 fields"));
                }
                let (cols, rows) = dims(parts[1])?;
                if cols < 3 || rows < 3 {
                    return Err(err("a chessboard needs at least 3x3 inner corners"));
                }
                if cols == rows {
                    return Err(err("a square chessboard is ambiguous in orientation; use different counts"));
                }
                Ok(BoardSpec::Chessboard { cols, rows, square_m: metres(parts[2], "square")? })
            }
            Some("charuco") => {
                if parts.len() != 5 {
                    return Err(err("a charuco spec has 5 fields"));
                }
                let (squares_x, squares_y) = dims(parts[1])?;
                if squares_x < 3 || squares_y < 3 {
                    return Err(err("a ChArUco board needs at least 3x3 squares"));
                }
                let square_m = metres(parts[2], "square")?;
                let marker_m = metres(parts[3], "marker")?;
                if marker_m >= square_m {
                    return Err(err("the marker must be smaller than the square"));
                }
                let Some(dictionary) = ArucoDictionary::from_name(parts[4]) else {
                    return Err(err("unknown dictionary (DICT_4X4_50 ... DICT_7X7_1000)"));
                };
                if (squares_x * squares_y).div_ceil(2) > dictionary.capacity() {
                    return Err(err("the dictionary has too few markers for this board"));
                }
                Ok(BoardSpec::Charuco { squares_x, squares_y, square_m, marker_m, dictionary })
            }
            _ => Err(err("unknown board type")),
        }
    }
}

impl fmt::Display for BoardSpec {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            BoardSpec::Chessboard { cols, rows, square_m } => write!(f, "chessboard:{cols}x{rows}:{square_m}"),
            BoardSpec::Charuco { squares_x, squares_y, square_m, marker_m, dictionary } => {
                write!(f, "charuco:{squares_x}x{squares_y}:{square_m}:{marker_m}:{dictionary}")
            }
        }
    }
}

impl BoardSpec {
    /// Number of corners (ids `0..corner_count`).
    pub fn corner_count(&self) -> usize {
        match self {
            BoardSpec::Chessboard { cols, rows, .. } => (*cols * *rows) as usize,
            BoardSpec::Charuco { squares_x, squares_y, .. } => ((*squares_x - 1) * (*squares_y - 1)) as usize,
        }
    }

    /// Square side, m.
    pub fn square(&self) -> f64 {
        match self {
            BoardSpec::Chessboard { square_m, .. } | BoardSpec::Charuco { square_m, .. } => *square_m,
        }
    }

    /// The printed area including the margin, as `(min, max)` corners in the board frame.
    pub fn extent(&self) -> (Point2<f64>, Point2<f64>) {
        let s = self.square();
        match self {
            BoardSpec::Chessboard { cols, rows, .. } => {
                (Point2::new(-2.0 * s, -2.0 * s), Point2::new((*cols as f64 + 1.0) * s, (*rows as f64 + 1.0) * s))
            }
            BoardSpec::Charuco { squares_x, squares_y, .. } => {
                (Point2::new(-s, -s), Point2::new((*squares_x as f64 + 1.0) * s, (*squares_y as f64 + 1.0) * s))
            }
        }
    }

    /// The centre of the corner grid in the board frame.
    pub fn center(&self) -> Point2<f64> {
        let pts = self.corner_points();
        let n = pts.len().max(1) as f64;
        let (sx, sy) = pts.iter().fold((0.0, 0.0), |a, p| (a.0 + p.x, a.1 + p.y));
        Point2::new(sx / n, sy / n)
    }

    /// OpenCV's dictionary for a ChArUco board.
    pub fn dictionary(&self) -> Result<Option<Ptr<opencv::aruco::Dictionary>>, BoardError> {
        let BoardSpec::Charuco { dictionary, .. } = self else {
            return Ok(None);
        };
        let name = opencv::aruco::PREDEFINED_DICTIONARY_NAME::try_from(dictionary.opencv_code())?;
        Ok(Some(opencv::aruco::get_predefined_dictionary(name)?))
    }

    /// OpenCV's ChArUco board object.
    pub fn charuco_board(&self) -> Result<Option<Ptr<opencv::aruco::CharucoBoard>>, BoardError> {
        let BoardSpec::Charuco { squares_x, squares_y, square_m, marker_m, .. } = self else {
            return Ok(None);
        };
        let Some(dict) = self.dictionary()? else {
            return Ok(None);
        };
        Ok(Some(opencv::aruco::CharucoBoard::create(
            *squares_x as i32,
            *squares_y as i32,
            *square_m as f32,
            *marker_m as f32,
            &dict,
        )?))
    }

    /// Board-frame position of every corner, indexed by id.
    pub fn corner_points(&self) -> Vec<Point3<f64>> {
        match self {
            BoardSpec::Chessboard { cols, rows, square_m } => (0..*rows)
                .flat_map(|j| (0..*cols).map(move |i| Point3::new(i as f64 * square_m, j as f64 * square_m, 0.0)))
                .collect(),
            BoardSpec::Charuco { squares_x, squares_y, square_m, .. } => {
                // OpenCV: corner (x, y) of the inner grid at ((x + 1) s, (y + 1) s), row-major.
                (0..*squares_y - 1)
                    .flat_map(|y| {
                        (0..*squares_x - 1)
                            .map(move |x| Point3::new((x + 1) as f64 * square_m, (y + 1) as f64 * square_m, 0.0))
                    })
                    .collect()
            }
        }
    }
}

/// A marker of a ChArUco board, for rendering.
#[derive(Debug, Clone)]
struct Marker {
    origin: Point2<f64>,
    eu: nalgebra::Vector2<f64>,
    ev: nalgebra::Vector2<f64>,
    /// Cells per side including the one-cell black border.
    cells: usize,
    /// Cell values, row-major, 0 black / 1 white.
    bits: Vec<u8>,
}

/// The printed pattern of a board as a function of board-frame position.
#[derive(Debug, Clone)]
pub struct BoardPattern {
    spec: BoardSpec,
    /// Square colours of a ChArUco board (`true` = black), row-major.
    black: Vec<bool>,
    /// Marker index in each square (ChArUco), row-major.
    marker_in: Vec<Option<usize>>,
    markers: Vec<Marker>,
}

impl BoardPattern {
    /// Prepares the pattern (for ChArUco, takes markers from OpenCV).
    pub fn new(spec: &BoardSpec) -> Result<BoardPattern, BoardError> {
        let mut p = BoardPattern { spec: spec.clone(), black: Vec::new(), marker_in: Vec::new(), markers: Vec::new() };
        if let (BoardSpec::Charuco { squares_x, squares_y, square_m, .. }, Some(board), Some(dict)) =
            (spec, spec.charuco_board()?, spec.dictionary()?)
        {
            let (sx, sy) = (*squares_x as usize, *squares_y as usize);
            p.black = vec![true; sx * sy];
            p.marker_in = vec![None; sx * sy];
            let ids = board.ids();
            let obj = board.obj_points();
            let cells = dict.marker_size() as usize + 2;
            for (n, corners) in obj.iter().enumerate() {
                let id = ids.get(n)?;
                let c: Vec<Point2<f64>> = corners.iter().map(|q| Point2::new(q.x as f64, q.y as f64)).collect();
                if c.len() != 4 {
                    continue;
                }
                let centre = Point2::new((c[0].x + c[2].x) / 2.0, (c[0].y + c[2].y) / 2.0);
                let (qx, qy) = ((centre.x / square_m) as usize, (centre.y / square_m) as usize);
                if qx < sx && qy < sy {
                    p.black[qy * sx + qx] = false;
                    p.marker_in[qy * sx + qx] = Some(p.markers.len());
                }
                let mut img = Mat::default();
                opencv::aruco::draw_marker(&dict, id, cells as i32, &mut img, 1)?;
                let mut bits = Vec::with_capacity(cells * cells);
                for r in 0..cells {
                    for col in 0..cells {
                        bits.push(u8::from(*img.at_2d::<u8>(r as i32, col as i32)? > 127));
                    }
                }
                p.markers.push(Marker { origin: c[0], eu: c[1] - c[0], ev: c[3] - c[0], cells, bits });
            }
        }
        Ok(p)
    }

    /// The board's spec.
    pub fn spec(&self) -> &BoardSpec {
        &self.spec
    }

    /// Reflectance at a board-frame point: `Some(0.0)` black .. `Some(1.0)`
    /// white; `None` off the board.
    #[inline]
    pub fn sample(&self, x: f64, y: f64) -> Option<f64> {
        let (lo, hi) = self.spec.extent();
        if x < lo.x || y < lo.y || x >= hi.x || y >= hi.y {
            return None;
        }
        match &self.spec {
            BoardSpec::Chessboard { cols, rows, square_m } => {
                let a = (x / square_m).floor() as i64;
                let b = (y / square_m).floor() as i64;
                if a < -1 || b < -1 || a > *cols as i64 - 1 || b > *rows as i64 - 1 {
                    return Some(1.0);
                }
                Some(if (a + b).rem_euclid(2) == 0 { 0.0 } else { 1.0 })
            }
            BoardSpec::Charuco { squares_x, squares_y, square_m, .. } => {
                if x < 0.0 || y < 0.0 {
                    return Some(1.0);
                }
                let (a, b) = ((x / square_m) as usize, (y / square_m) as usize);
                if a >= *squares_x as usize || b >= *squares_y as usize {
                    return Some(1.0);
                }
                if self.black[b * *squares_x as usize + a] {
                    return Some(0.0);
                }
                let idx = self.marker_in.get(b * *squares_x as usize + a).copied().flatten();
                if let Some(m) = idx.and_then(|i| self.markers.get(i)) {
                    let d = Point2::new(x, y) - m.origin;
                    let u = d.dot(&m.eu) / m.eu.norm_squared();
                    let v = d.dot(&m.ev) / m.ev.norm_squared();
                    if (0.0..1.0).contains(&u) && (0.0..1.0).contains(&v) {
                        let (cu, cv) = ((u * m.cells as f64) as usize, (v * m.cells as f64) as usize);
                        return Some(m.bits[cv.min(m.cells - 1) * m.cells + cu.min(m.cells - 1)] as f64);
                    }
                }
                Some(1.0)
            }
        }
    }
}

/// Object points of detected corner ids, as OpenCV takes them.
pub fn object_points(spec: &BoardSpec, ids: &[u32]) -> Vector<opencv::core::Point3f> {
    let pts = spec.corner_points();
    ids.iter()
        .filter_map(|&i| pts.get(i as usize))
        .map(|p| opencv::core::Point3f::new(p.x as f32, p.y as f32, p.z as f32))
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn charuco_pattern_has_markers_in_white_squares() {
        let spec: BoardSpec = "charuco:5x4:0.04:0.03:DICT_4X4_50".parse().unwrap();
        let p = BoardPattern::new(&spec).unwrap();
        assert_eq!(p.markers.len(), 10);
        // Corners are where four squares meet: diagonal squares have the same colour.
        let s = 0.04;
        let at = |x: f64, y: f64| p.sample(x, y).unwrap();
        assert_eq!(at(s - 0.001, s - 0.001) == 0.0, at(s + 0.001, s + 0.001) == 0.0);
        assert!(p.sample(-0.05, 0.0).is_none());
    }

    #[test]
    fn dictionaries_round_trip_with_their_capacity() {
        for (name, _) in DICTS {
            let d = ArucoDictionary::from_name(&name.to_ascii_lowercase()).unwrap();
            assert_eq!(d.name(), name);
            assert_eq!(name.rsplit('_').next().unwrap().parse::<u32>().unwrap(), d.capacity());
            let spec: BoardSpec = format!("charuco:5x4:0.04:0.03:{name}").parse().unwrap();
            assert_eq!(spec.to_string().parse::<BoardSpec>().unwrap(), spec);
        }
        assert_eq!(ArucoDictionary::from_name("DICT_8X8_50"), None);
    }

    #[test]
    fn bad_specs_say_why() {
        for (s, why) in [
            ("chessboard:9x9:0.025", "ambiguous"),
            ("charuco:7x5:0.03:0.04:DICT_4X4_50", "smaller"),
            ("charuco:20x20:0.03:0.02:DICT_4X4_50", "too few"),
            ("circles:4x11:0.02", "unknown board"),
        ] {
            let e = s.parse::<BoardSpec>().unwrap_err().to_string();
            assert!(e.contains(why), "{s}: {e}");
        }
    }
}
