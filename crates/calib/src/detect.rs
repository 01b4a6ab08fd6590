//! Board detection with OpenCV: chessboard corners (`findChessboardCorners`
//! then `cornerSubPix`) and ChArUco corners (`aruco::detectMarkers`, then
//! `interpolateCornersCharuco` and `cornerSubPix`), plus a sharpness measure
//! for view selection.
//!
//! A [`Detection`] lists corner ids (see [`crate::board`]) and their
//! sub-pixel image positions (pixel centres at integers).

use opencv::core::{Mat, Point2f, Size, TermCriteria, Vector};
use opencv::prelude::*;

use crate::board::{BoardError, BoardSpec};
use crate::board_render::GrayImage;

/// Errors of detection.
#[derive(Debug, thiserror::Error)]
pub enum DetectError {
    /// The image buffer does not match its size.
    #[error("image of {width}x{height} has {len} bytes")]
    Image {
        /// Width.
        width: usize,
        /// Height.
        height: usize,
        /// Bytes.
        len: usize,
    },
    /// Board setup failed.
    #[error(transparent)]
    Board(#[from] BoardError),
    /// OpenCV failed.
    #[error("OpenCV: {0}")]
    OpenCv(#[from] opencv::Error),
}

/// Detected board corners in one image.
#[derive(Debug, Clone, PartialEq)]
pub struct Detection {
    /// Corner ids.
    pub ids: Vec<u32>,
    /// Image positions, px, in the order of `ids`.
    pub points: Vec<(f64, f64)>,
}

/// A board detector with its OpenCV objects prepared once.
#[derive(Debug)]
pub struct Detector {
    spec: BoardSpec,
    dict: Option<opencv::core::Ptr<opencv::aruco::Dictionary>>,
    board: Option<opencv::core::Ptr<opencv::aruco::CharucoBoard>>,
    params: Option<opencv::core::Ptr<opencv::aruco::DetectorParameters>>,
}

/// Wraps a grey image as an OpenCV matrix (copy; detection is not on the capture path).
pub fn to_mat(img: &GrayImage) -> Result<Mat, DetectError> {
    if img.data.len() != img.width * img.height || img.width == 0 {
        return Err(DetectError::Image { width: img.width, height: img.height, len: img.data.len() });
    }
    let m = Mat::from_slice(&img.data)?;
    Ok(m.reshape(1, img.height as i32)?.try_clone()?)
}

impl Detector {
    /// A detector for a board.
    pub fn new(spec: &BoardSpec) -> Result<Detector, DetectError> {
        let params = match spec {
            BoardSpec::Charuco { .. } => Some(opencv::aruco::DetectorParameters::create()?),
            BoardSpec::Chessboard { .. } => None,
        };
        Ok(Detector { spec: spec.clone(), dict: spec.dictionary()?, board: spec.charuco_board()?, params })
    }

    /// The board.
    pub fn spec(&self) -> &BoardSpec {
        &self.spec
    }

    /// Finds the board; `None` if it is not (fully, for a chessboard) visible.
    pub fn detect(&self, img: &GrayImage) -> Result<Option<Detection>, DetectError> {
        let mat = to_mat(img)?;
        match &self.spec {
            BoardSpec::Chessboard { cols, rows, square_m: _ } => {
                let mut corners: Vector<Point2f> = Vector::new();
                let found = opencv::calib3d::find_chessboard_corners(
                    &mat,
                    Size::new(*cols as i32, *rows as i32),
                    &mut corners,
                    opencv::calib3d::CALIB_CB_ADAPTIVE_THRESH | opencv::calib3d::CALIB_CB_NORMALIZE_IMAGE,
                )?;
                if !found || corners.len() != self.spec.corner_count() {
                    return Ok(None);
                }
                // Refinement window: a third of the smallest corner spacing, 2..=11 px.
                let mut spacing = f64::MAX;
                for j in 0..*rows as usize {
                    for i in 1..*cols as usize {
                        let (a, b) = (corners.get(j * *cols as usize + i - 1)?, corners.get(j * *cols as usize + i)?);
                        spacing = spacing.min(((a.x - b.x) as f64).hypot((a.y - b.y) as f64));
                    }
                }
                let win = ((spacing / 3.0) as i32).clamp(2, 11);
                opencv::imgproc::corner_sub_pix(
                    &mat,
                    &mut corners,
                    Size::new(win, win),
                    Size::new(-1, -1),
                    TermCriteria::new(opencv::core::TermCriteria_COUNT + opencv::core::TermCriteria_EPS, 100, 1e-4)?,
                )?;
                Ok(Some(Detection {
                    ids: (0..corners.len() as u32).collect(),
                    points: corners.iter().map(|p| (p.x as f64, p.y as f64)).collect(),
                }))
            }
            BoardSpec::Charuco { .. } => {
                let (Some(dict), Some(board), Some(params)) = (&self.dict, &self.board, &self.params) else {
                    return Ok(None);
                };
                let mut mcorners: Vector<Vector<Point2f>> = Vector::new();
                let mut mids: Vector<i32> = Vector::new();
                let mut rejected: Vector<Vector<Point2f>> = Vector::new();
                opencv::aruco::detect_markers(&mat, dict, &mut mcorners, &mut mids, params, &mut rejected)?;
                if mids.len() < 2 {
                    return Ok(None);
                }
                let mut cc: Vector<Point2f> = Vector::new();
                let mut cids: Vector<i32> = Vector::new();
                let n = opencv::aruco::interpolate_corners_charuco(
                    &mcorners,
                    &mids,
                    &mat,
                    board,
                    &mut cc,
                    &mut cids,
                    &opencv::core::no_array(),
                    &opencv::core::no_array(),
                    2,
                )?;
                if n < 6 {
                    return Ok(None);
                }
                // OpenCV 4.6 leaves ChArUco corners about half a pixel off
                // (measured on renders); refine them as chessboard corners.
                let mut spacing = f64::MAX;
                for (i, a) in cc.iter().enumerate() {
                    for b in cc.iter().skip(i + 1) {
                        spacing = spacing.min(((a.x - b.x) as f64).hypot((a.y - b.y) as f64));
                    }
                }
                // The window must stay inside the white margin around the markers.
                let margin = match &self.spec {
                    BoardSpec::Charuco { square_m, marker_m, .. } => (1.0 - marker_m / square_m) / 2.0,
                    BoardSpec::Chessboard { .. } => 1.0 / 3.0,
                };
                let win = ((spacing * margin).floor() as i32 - 1).min((spacing / 3.0) as i32).clamp(2, 11);
                opencv::imgproc::corner_sub_pix(
                    &mat,
                    &mut cc,
                    Size::new(win, win),
                    Size::new(-1, -1),
                    TermCriteria::new(opencv::core::TermCriteria_COUNT + opencv::core::TermCriteria_EPS, 100, 1e-4)?,
                )?;
                Ok(Some(Detection {
                    ids: cids.iter().map(|i| i.max(0) as u32).collect(),
                    points: cc.iter().map(|p| (p.x as f64, p.y as f64)).collect(),
                }))
            }
        }
    }
}

/// How sharp a board's edges are in one image, on a scale that does not
/// depend on how large the board appears there; see [`sharpness`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Sharpness {
    /// Edge spread, px: the standard deviation of the Gaussian blur that
    /// gives the board's black-white edges their measured 10-90 % rise
    /// (of the worse of the two edge directions, so that motion blur along
    /// one of them counts). A sharp render measures about 0.4 px;
    /// `f64::INFINITY` when no edge could be measured.
    pub edge_spread_px: f64,
    /// Median distance between neighbouring corners, px: the board's size in the image.
    pub square_px: f64,
    /// Edges measured.
    pub edges: usize,
}

impl Sharpness {
    /// The edge spread as a fraction of the square size (scale-free).
    pub fn relative(&self) -> f64 {
        self.edge_spread_px / self.square_px.max(1e-9)
    }
}

impl std::fmt::Display for Sharpness {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        if self.edges == 0 || !self.edge_spread_px.is_finite() {
            return write!(f, "no board edge with contrast measured ({:.1} px squares)", self.square_px);
        }
        write!(
            f,
            "edge spread {:.2} px, {:.1} % of its {:.1} px squares",
            self.edge_spread_px,
            100.0 * self.relative(),
            self.square_px
        )
    }
}

/// 10-90 % rise of a unit step blurred by a Gaussian of sigma 1.
const RISE_10_90_PER_SIGMA: f64 = 2.563_103;

/// Bilinear sample at `(x, y)` (pixel centres at integers), clamped to the image.
fn bilinear(img: &GrayImage, x: f64, y: f64) -> f64 {
    let (w, h) = (img.width as f64, img.height as f64);
    let x = x.clamp(0.0, w - 1.0);
    let y = y.clamp(0.0, h - 1.0);
    let (x0, y0) = (x.floor(), y.floor());
    let (fx, fy) = (x - x0, y - y0);
    let (x0, y0) = (x0 as usize, y0 as usize);
    let x1 = (x0 + 1).min(img.width - 1);
    let y1 = (y0 + 1).min(img.height - 1);
    let at = |xx: usize, yy: usize| img.data[yy * img.width + xx] as f64;
    (at(x0, y0) * (1.0 - fx) + at(x1, y0) * fx) * (1.0 - fy) + (at(x0, y1) * (1.0 - fx) + at(x1, y1) * fx) * fy
}

/// The 10-90 % rise, px, of the edge crossing the segment from corner `a`
/// to corner `b` at its midpoint, with the contrast of that edge (grey
/// levels); `None` when the profile shows no step (the segment is a
/// square's diagonal) or lies outside the image.
fn edge_rise(img: &GrayImage, a: (f64, f64), b: (f64, f64), half_width: f64) -> Option<(f64, f64)> {
    let (dx, dy) = (b.0 - a.0, b.1 - a.1);
    let len = dx.hypot(dy);
    if len < 4.0 || half_width < 1.5 {
        return None;
    }
    let (ux, uy) = (dx / len, dy / len);
    let (nx, ny) = (-uy, ux);
    let m = ((a.0 + b.0) / 2.0, (a.1 + b.1) / 2.0);
    let inside = |x: f64, y: f64| x >= 0.0 && y >= 0.0 && x <= img.width as f64 - 1.0 && y <= img.height as f64 - 1.0;
    // A band along the edge (a quarter of the segment each way, away from
    // the corners), averaged into one profile across it.
    let band = (len * 0.25).max(1.0);
    let step = 0.25;
    let n = (2.0 * half_width / step).round() as usize + 1;
    let along: Vec<f64> = {
        let k = (2.0 * band).round().max(1.0) as usize;
        (0..=k).map(|i| -band + 2.0 * band * i as f64 / k as f64).collect()
    };
    let mut profile = Vec::with_capacity(n);
    for i in 0..n {
        let t = -half_width + i as f64 * step;
        let mut acc = 0.0;
        for &s in &along {
            let (x, y) = (m.0 + s * ux + t * nx, m.1 + s * uy + t * ny);
            if !inside(x, y) {
                return None;
            }
            acc += bilinear(img, x, y);
        }
        profile.push(acc / along.len() as f64);
    }
    let ends = (n / 6).max(2);
    let lo_end = profile[..ends].iter().sum::<f64>() / ends as f64;
    let hi_end = profile[n - ends..].iter().sum::<f64>() / ends as f64;
    let contrast = (hi_end - lo_end).abs();
    if contrast < 1e-6 {
        return None;
    }
    let q: Vec<f64> = if hi_end >= lo_end {
        profile.iter().map(|v| (v - lo_end) / contrast).collect()
    } else {
        profile.iter().rev().map(|v| (v - hi_end) / contrast).collect()
    };
    // A step, not a flat square: the middle is near half way.
    let mid = q[n / 2];
    if !(0.15..=0.85).contains(&mid) {
        return None;
    }
    let t_at = |i: usize| -half_width + i as f64 * step;
    let cross = |i: usize, level: f64| {
        let (v0, v1) = (q[i], q[i + 1]);
        let f = if (v1 - v0).abs() > 1e-12 { ((level - v0) / (v1 - v0)).clamp(0.0, 1.0) } else { 0.5 };
        t_at(i) + f * step
    };
    // The half-way crossing nearest the middle, then outwards to 10 % and 90 %.
    let c50 = (0..n - 1).filter(|&i| (q[i] - 0.5) * (q[i + 1] - 0.5) <= 0.0).min_by_key(|&i| i.abs_diff(n / 2))?;
    let t10 = (0..=c50).rev().find(|&i| q[i] <= 0.1 && q[i + 1] > 0.1).map_or(t_at(0), |i| cross(i, 0.1));
    let t90 = (c50..n - 1).find(|&i| q[i] < 0.9 && q[i + 1] >= 0.9).map_or(t_at(n - 1), |i| cross(i, 0.9));
    Some(((t90 - t10).max(0.0), contrast))
}

fn median(v: &mut [f64]) -> Option<f64> {
    if v.is_empty() {
        return None;
    }
    v.sort_by(f64::total_cmp);
    let n = v.len();
    Some(if n % 2 == 1 { v[n / 2] } else { (v[n / 2 - 1] + v[n / 2]) / 2.0 })
}

/// Sharpness of a detected board, scale-free: the blur of its black-white
/// edges, measured across every edge between two neighbouring corners (the
/// 10-90 % rise of the grey levels across the edge, averaged along a band
/// of it, as a Gaussian sigma), together with the board's square size in
/// pixels, so that a far board is judged by the same standard as a near
/// one ([`Sharpness::relative`]). Low-contrast edges (under a third of the
/// board's best) are left out. Corners need not be ordered: neighbours are
/// found by distance, and a square's diagonal shows no step and is skipped.
pub fn sharpness(img: &GrayImage, det: &Detection) -> Result<Sharpness, DetectError> {
    if img.data.len() != img.width * img.height || img.width < 2 || img.height < 2 {
        return Err(DetectError::Image { width: img.width, height: img.height, len: img.data.len() });
    }
    let p = &det.points;
    let d2 = |i: usize, j: usize| (p[i].0 - p[j].0).hypot(p[i].1 - p[j].1);
    let nearest: Vec<f64> = (0..p.len())
        .map(|i| (0..p.len()).filter(|&j| j != i).map(|j| d2(i, j)).fold(f64::INFINITY, f64::min))
        .collect();
    let square_px = median(&mut nearest.iter().copied().filter(|d| d.is_finite()).collect::<Vec<_>>()).unwrap_or(0.0);
    // (rise, contrast, direction) of every measurable edge.
    let mut edges: Vec<(f64, f64, f64)> = Vec::new();
    for i in 0..p.len() {
        for j in i + 1..p.len() {
            let d = d2(i, j);
            let near = nearest[i].min(nearest[j]);
            if !(d < 1.5 * near) {
                continue;
            }
            if let Some((rise, contrast)) = edge_rise(img, p[i], p[j], 0.3 * near) {
                edges.push((rise, contrast, (p[j].1 - p[i].1).atan2(p[j].0 - p[i].0)));
            }
        }
    }
    let best = edges.iter().map(|e| e.1).fold(0.0, f64::max);
    edges.retain(|e| e.1 >= best / 3.0);
    if edges.is_empty() {
        return Ok(Sharpness { edge_spread_px: f64::INFINITY, square_px, edges: 0 });
    }
    // Two edge directions: the worse one counts (motion blur smears one).
    let theta0 = edges[0].2;
    let (mut a, mut b): (Vec<f64>, Vec<f64>) = (Vec::new(), Vec::new());
    for e in &edges {
        if (e.2 - theta0).sin().abs() < 0.5 { a.push(e.0) } else { b.push(e.0) }
    }
    let all: Vec<f64> = edges.iter().map(|e| e.0).collect();
    let rise = match (a.len() >= 3, b.len() >= 3) {
        (true, true) => median(&mut a).unwrap_or(0.0).max(median(&mut b).unwrap_or(0.0)),
        _ => median(&mut all.clone()).unwrap_or(0.0),
    };
    Ok(Sharpness { edge_spread_px: rise / RISE_10_90_PER_SIGMA, square_px, edges: edges.len() })
}
