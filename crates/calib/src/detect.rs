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

/// Sharpness of the image region around a detection: the variance of the
/// Laplacian there divided by the variance of the grey levels (so that
/// contrast and exposure do not matter). Motion blur lowers it.
pub fn sharpness(img: &GrayImage, det: &Detection) -> Result<f64, DetectError> {
    let mat = to_mat(img)?;
    let (mut x0, mut y0, mut x1, mut y1) = (f64::MAX, f64::MAX, f64::MIN, f64::MIN);
    for &(x, y) in &det.points {
        x0 = x0.min(x);
        y0 = y0.min(y);
        x1 = x1.max(x);
        y1 = y1.max(y);
    }
    let clampx = |v: f64| v.clamp(0.0, img.width as f64 - 1.0) as i32;
    let clampy = |v: f64| v.clamp(0.0, img.height as f64 - 1.0) as i32;
    let rect = opencv::core::Rect::new(
        clampx(x0),
        clampy(y0),
        (clampx(x1) - clampx(x0)).max(1),
        (clampy(y1) - clampy(y0)).max(1),
    );
    let roi = Mat::roi(&mat, rect)?;
    let mut lap = Mat::default();
    opencv::imgproc::laplacian(&roi, &mut lap, opencv::core::CV_32F, 3, 1.0, 0.0, opencv::core::BORDER_REPLICATE)?;
    let (mut m1, mut s1, mut m2, mut s2) = (Mat::default(), Mat::default(), Mat::default(), Mat::default());
    opencv::core::mean_std_dev(&lap, &mut m1, &mut s1, &opencv::core::no_array())?;
    opencv::core::mean_std_dev(&roi, &mut m2, &mut s2, &opencv::core::no_array())?;
    let sl = *s1.at::<f64>(0)?;
    let si = *s2.at::<f64>(0)?;
    Ok(if si > 1e-9 { (sl * sl) / (si * si) } else { 0.0 })
}
