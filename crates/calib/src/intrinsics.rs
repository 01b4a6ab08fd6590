//! Intrinsic calibration: view selection, degeneracy checks and OpenCV's
//! `calibrateCamera`.
//!
//! View selection ([`ViewSelector`]) keeps a view only if it is sharp
//! (at least [`SHARPNESS_RATIO`] of the sharpest view so far) and new: it
//! covers a cell of a 4x4 grid of the image that no kept view covers, or its
//! pose (image position, scale, and tilt read from the board's perspective)
//! differs enough from every kept view. [`check_views`] refuses sets with
//! too few views, only fronto-parallel views, or poor coverage, and says
//! which image cells lack views.
//!
//! ```
//! use gaitrig_calib::intrinsics::{coverage_gaps, GRID};
//! let mut covered = [[false; GRID]; GRID];
//! covered[0][0] = true;
//! assert!(coverage_gaps(&covered).contains("bottom-right"));
//! ```

use nalgebra::{Matrix3, Vector3};
use opencv::core::{Mat, Point2f, Point3f, Size, TermCriteria, Vector};
use opencv::prelude::*;

use crate::board::{BoardSpec, object_points};
use crate::detect::Detection;
use gaitrig_core::camera::{Distortion, Intrinsics};

/// Cells per side of the coverage grid.
pub const GRID: usize = 4;
/// A view is sharp enough at this fraction of the best sharpness seen.
pub const SHARPNESS_RATIO: f64 = 0.4;
/// Fewest views accepted for a calibration.
pub const MIN_VIEWS: usize = 6;
/// Fewest corners in a view.
pub const MIN_CORNERS: usize = 8;
/// Views whose board edges are all within this many degrees of parallel are fronto-parallel.
pub const FRONTO_DEG: f64 = 4.0;
/// Fraction of coverage cells that must see corners.
pub const MIN_COVERAGE: f64 = 0.6;

/// Errors of intrinsic calibration.
#[derive(Debug, thiserror::Error)]
pub enum IntrinsicsError {
    /// The view set cannot determine the intrinsics.
    #[error("camera {camera}: degenerate view set: {reason}")]
    Degenerate {
        /// Camera id.
        camera: String,
        /// Why, with what is missing.
        reason: String,
    },
    /// OpenCV failed.
    #[error("camera {camera}: OpenCV calibration failed: {source}")]
    OpenCv {
        /// Camera id.
        camera: String,
        /// The error.
        source: opencv::Error,
    },
}

/// What a view shows, from its detection alone (no intrinsics needed).
#[derive(Debug, Clone, PartialEq)]
pub struct ViewGeometry {
    /// Centre of the detected corners, as a fraction of width and height.
    pub centre: (f64, f64),
    /// Board size in the image relative to the image diagonal.
    pub scale: f64,
    /// Perspective: angle between the board's top and bottom edges, deg (signed).
    pub tilt_x_deg: f64,
    /// Angle between its left and right edges, deg (signed).
    pub tilt_y_deg: f64,
    /// Coverage cells `(col, row)` with a corner.
    pub cells: Vec<(usize, usize)>,
}

/// One usable view.
#[derive(Debug, Clone)]
pub struct View {
    /// Name (file, frame) for reports.
    pub name: String,
    /// Corners.
    pub detection: Detection,
    /// [`crate::detect::sharpness`].
    pub sharpness: f64,
    /// Geometry.
    pub geometry: ViewGeometry,
}

fn homography(spec: &BoardSpec, det: &Detection) -> Option<Matrix3<f64>> {
    let obj = object_points(spec, &det.ids);
    let src: Vector<Point2f> = obj.iter().map(|p| Point2f::new(p.x, p.y)).collect();
    let dst: Vector<Point2f> = det.points.iter().map(|&(x, y)| Point2f::new(x as f32, y as f32)).collect();
    if src.len() < 4 || src.len() != dst.len() {
        return None;
    }
    let h = opencv::calib3d::find_homography(&src, &dst, &mut opencv::core::no_array(), 0, 3.0).ok()?;
    if h.rows() != 3 {
        return None;
    }
    let mut m = Matrix3::zeros();
    for r in 0..3 {
        for c in 0..3 {
            m[(r, c)] = *h.at_2d::<f64>(r as i32, c as i32).ok()?;
        }
    }
    Some(m)
}

fn angle_between(a: (f64, f64), b: (f64, f64)) -> f64 {
    let cross = a.0 * b.1 - a.1 * b.0;
    let dot = a.0 * b.0 + a.1 * b.1;
    cross.atan2(dot).to_degrees()
}

/// Analyses a detection in an image of `width` x `height`.
pub fn view_geometry(spec: &BoardSpec, det: &Detection, width: usize, height: usize) -> Option<ViewGeometry> {
    let h = homography(spec, det)?;
    let pts = spec.corner_points();
    let (mut x0, mut y0, mut x1, mut y1) = (f64::MAX, f64::MAX, f64::MIN, f64::MIN);
    for p in &pts {
        x0 = x0.min(p.x);
        y0 = y0.min(p.y);
        x1 = x1.max(p.x);
        y1 = y1.max(p.y);
    }
    let proj = |x: f64, y: f64| {
        let q = h * Vector3::new(x, y, 1.0);
        (q.x / q.z, q.y / q.z)
    };
    let (tl, tr, br, bl) = (proj(x0, y0), proj(x1, y0), proj(x1, y1), proj(x0, y1));
    let top = (tr.0 - tl.0, tr.1 - tl.1);
    let bottom = (br.0 - bl.0, br.1 - bl.1);
    let left = (bl.0 - tl.0, bl.1 - tl.1);
    let right = (br.0 - tr.0, br.1 - tr.1);
    let n = det.points.len().max(1) as f64;
    let (sx, sy) = det.points.iter().fold((0.0, 0.0), |a, p| (a.0 + p.0, a.1 + p.1));
    let diag = (width as f64).hypot(height as f64);
    let scale = ((tl.0 - br.0).hypot(tl.1 - br.1) + (tr.0 - bl.0).hypot(tr.1 - bl.1)) / (2.0 * diag);
    let mut cells: Vec<(usize, usize)> = det
        .points
        .iter()
        .map(|&(x, y)| {
            (
                ((x / width as f64 * GRID as f64) as usize).min(GRID - 1),
                ((y / height as f64 * GRID as f64) as usize).min(GRID - 1),
            )
        })
        .collect();
    cells.sort_unstable();
    cells.dedup();
    Some(ViewGeometry {
        centre: (sx / n / width as f64, sy / n / height as f64),
        scale,
        tilt_x_deg: angle_between(top, bottom),
        tilt_y_deg: angle_between(left, right),
        cells,
    })
}

/// Names the coverage cells nobody covers ("top-left", "middle-right", ...).
pub fn coverage_gaps(covered: &[[bool; GRID]; GRID]) -> String {
    let mut gaps = Vec::new();
    for (row, cells) in covered.iter().enumerate() {
        for (col, &c) in cells.iter().enumerate() {
            if !c {
                let v = match row {
                    0 => "top",
                    r if r == GRID - 1 => "bottom",
                    _ => "middle",
                };
                let h = match col {
                    0 => "left",
                    c if c == GRID - 1 => "right",
                    _ => "centre",
                };
                gaps.push(format!("{v}-{h} (cell {col},{row})"));
            }
        }
    }
    gaps.join(", ")
}

/// Why a view was not kept.
#[derive(Debug, Clone, PartialEq)]
pub enum Verdict {
    /// Kept.
    Kept,
    /// Too blurred compared to the best view so far.
    Blurred {
        /// Its sharpness.
        sharpness: f64,
        /// The best so far.
        best: f64,
    },
    /// Adds neither coverage nor pose diversity.
    Redundant,
    /// Too few corners.
    TooFewCorners(usize),
}

/// Live view selection; see the module docs.
#[derive(Debug, Default)]
pub struct ViewSelector {
    kept: Vec<View>,
    best_sharpness: f64,
    covered: [[bool; GRID]; GRID],
}

impl ViewSelector {
    /// An empty selector.
    pub fn new() -> ViewSelector {
        ViewSelector::default()
    }

    /// Offers a view; keeps it if sharp and new.
    pub fn offer(&mut self, view: View) -> Verdict {
        if view.detection.ids.len() < MIN_CORNERS {
            return Verdict::TooFewCorners(view.detection.ids.len());
        }
        self.best_sharpness = self.best_sharpness.max(view.sharpness);
        if view.sharpness < SHARPNESS_RATIO * self.best_sharpness {
            return Verdict::Blurred { sharpness: view.sharpness, best: self.best_sharpness };
        }
        let g = &view.geometry;
        let new_cell = g.cells.iter().any(|&(c, r)| !self.covered[r][c]);
        let novel = self.kept.iter().all(|k| {
            let kg = &k.geometry;
            let dpos = (g.centre.0 - kg.centre.0).hypot(g.centre.1 - kg.centre.1);
            let dscale = (g.scale / kg.scale.max(1e-9)).ln().abs();
            let dtilt = (g.tilt_x_deg - kg.tilt_x_deg).hypot(g.tilt_y_deg - kg.tilt_y_deg);
            dpos > 0.12 || dscale > 0.2 || dtilt > 6.0
        });
        if !(new_cell || novel) {
            return Verdict::Redundant;
        }
        for &(c, r) in &g.cells {
            self.covered[r][c] = true;
        }
        self.kept.push(view);
        Verdict::Kept
    }

    /// Views kept so far.
    pub fn kept(&self) -> &[View] {
        &self.kept
    }

    /// Cells that still lack views, in words (empty when all are covered).
    pub fn missing(&self) -> String {
        coverage_gaps(&self.covered)
    }

    /// The kept views.
    pub fn into_views(self) -> Vec<View> {
        self.kept
    }
}

/// Refuses view sets that cannot determine the intrinsics; see the module docs.
pub fn check_views(camera: &str, views: &[View]) -> Result<(), IntrinsicsError> {
    let degenerate = |reason: String| IntrinsicsError::Degenerate { camera: camera.to_string(), reason };
    if views.len() < MIN_VIEWS {
        return Err(degenerate(format!(
            "{} usable views, at least {MIN_VIEWS} are needed (tilt the board and move it over the whole image)",
            views.len()
        )));
    }
    let max_tilt =
        views.iter().map(|v| v.geometry.tilt_x_deg.abs().max(v.geometry.tilt_y_deg.abs())).fold(0.0, f64::max);
    if max_tilt < FRONTO_DEG {
        return Err(degenerate(format!(
            "all views are fronto-parallel (largest tilt {max_tilt:.1} deg); the focal length cannot be told from the distance: tilt the board by 20-40 deg in some views"
        )));
    }
    let mut covered = [[false; GRID]; GRID];
    for v in views {
        for &(c, r) in &v.geometry.cells {
            covered[r][c] = true;
        }
    }
    let n = covered.iter().flatten().filter(|&&c| c).count();
    if (n as f64) < MIN_COVERAGE * (GRID * GRID) as f64 {
        return Err(degenerate(format!(
            "poor coverage: corners in {n} of {} image cells; no views in {}",
            GRID * GRID,
            coverage_gaps(&covered)
        )));
    }
    Ok(())
}

/// Options of intrinsic calibration.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct IntrinsicOptions {
    /// Estimate k3 too (off: k3 = 0, the usual choice for webcam lenses).
    pub estimate_k3: bool,
}

/// The result of an intrinsic calibration.
#[derive(Debug, Clone, PartialEq)]
pub struct IntrinsicResult {
    /// Intrinsics.
    pub intrinsics: Intrinsics,
    /// Distortion.
    pub distortion: Distortion,
    /// Overall reprojection RMS, px.
    pub rms_px: f64,
    /// Per-view RMS, px, with the view names.
    pub per_view: Vec<(String, f64)>,
}

/// Calibrates one camera from views of `width` x `height` images.
pub fn calibrate(
    camera: &str,
    spec: &BoardSpec,
    views: &[View],
    width: u32,
    height: u32,
    opts: IntrinsicOptions,
) -> Result<IntrinsicResult, IntrinsicsError> {
    check_views(camera, views)?;
    let cv = |source| IntrinsicsError::OpenCv { camera: camera.to_string(), source };
    let mut obj: Vector<Vector<Point3f>> = Vector::new();
    let mut img: Vector<Vector<Point2f>> = Vector::new();
    for v in views {
        obj.push(object_points(spec, &v.detection.ids));
        img.push(v.detection.points.iter().map(|&(x, y)| Point2f::new(x as f32, y as f32)).collect());
    }
    let mut k = Mat::default();
    let mut d = Mat::default();
    let mut rvecs: Vector<Mat> = Vector::new();
    let mut tvecs: Vector<Mat> = Vector::new();
    let flags = if opts.estimate_k3 { 0 } else { opencv::calib3d::CALIB_FIX_K3 };
    let crit =
        TermCriteria::new(opencv::core::TermCriteria_COUNT + opencv::core::TermCriteria_EPS, 200, 1e-12).map_err(cv)?;
    let rms = opencv::calib3d::calibrate_camera(
        &obj,
        &img,
        Size::new(width as i32, height as i32),
        &mut k,
        &mut d,
        &mut rvecs,
        &mut tvecs,
        flags,
        crit,
    )
    .map_err(cv)?;
    let at = |m: &Mat, r: i32, c: i32| m.at_2d::<f64>(r, c).copied().map_err(cv);
    let intrinsics =
        Intrinsics { width, height, fx: at(&k, 0, 0)?, fy: at(&k, 1, 1)?, cx: at(&k, 0, 2)?, cy: at(&k, 1, 2)? };
    let dv: Vec<f64> = (0..5).map(|i| d.at::<f64>(i).copied().unwrap_or(0.0)).collect();
    let distortion = Distortion { k1: dv[0], k2: dv[1], p1: dv[2], p2: dv[3], k3: dv[4] };
    let mut per_view = Vec::new();
    for (i, v) in views.iter().enumerate() {
        let mut proj: Vector<Point2f> = Vector::new();
        let o = obj.get(i).map_err(cv)?;
        opencv::calib3d::project_points(
            &o,
            &rvecs.get(i).map_err(cv)?,
            &tvecs.get(i).map_err(cv)?,
            &k,
            &d,
            &mut proj,
            &mut opencv::core::no_array(),
            0.0,
        )
        .map_err(cv)?;
        let se: f64 = proj
            .iter()
            .zip(&v.detection.points)
            .map(|(p, &(x, y))| (p.x as f64 - x).powi(2) + (p.y as f64 - y).powi(2))
            .sum();
        per_view.push((v.name.clone(), (se / v.detection.points.len().max(1) as f64).sqrt()));
    }
    Ok(IntrinsicResult { intrinsics, distortion, rms_px: rms, per_view })
}
