//! Intrinsic calibration: view selection, degeneracy checks and OpenCV's
//! `calibrateCamera`.
//!
//! View selection ([`ViewSelector`]) judges sharpness on a scale-free
//! measure ([`crate::detect::sharpness`]: the blur of the board's edges,
//! px, beside its square size, px). A view is blurred when its edge spread
//! exceeds [`MAX_EDGE_SPREAD_FRACTION`] of its square size (its corners'
//! refinement windows are then mostly blur) or [`MAX_EDGE_SPREAD_PX`]
//! whatever the board's size (corners of such views are a pixel off).
//! Two policies:
//! - [`ViewSelector::for_photos`], for a person's deliberate photos: every
//!   photo that shows the board and is not blurred by that standard is kept,
//!   near or far, and every photo dropped is listed with its reason
//!   ([`ViewSelector::dropped`], [`ViewSelector::summary`]).
//! - [`ViewSelector::new`], for frames picked out of a stream (a live camera,
//!   a recording), where consecutive frames are near-identical: a view is
//!   also dropped when its relative edge spread is more than
//!   [`STREAM_SPREAD_RATIO`] times the best seen so far (a sharper frame of
//!   the same board will come), or when it is not new: it covers no cell of a
//!   4x4 grid of the image that no kept view covers, and its pose (image
//!   position, scale, and tilt read from the board's perspective) is close
//!   to a kept view's.
//!
//! [`check_views`] refuses sets with too few views, only fronto-parallel
//! views, or poor coverage, and says which image cells lack views.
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
use crate::detect::{Detection, Sharpness};
use gaitrig_core::camera::{Distortion, Intrinsics};

/// Cells per side of the coverage grid.
pub const GRID: usize = 4;
/// A view is blurred when its edge spread exceeds this fraction of its square size.
pub const MAX_EDGE_SPREAD_FRACTION: f64 = 0.1;
/// A view is blurred when its edge spread exceeds this many pixels, whatever its scale.
pub const MAX_EDGE_SPREAD_PX: f64 = 2.5;
/// In a stream, a view is too blurred at this multiple of the best relative edge spread seen.
pub const STREAM_SPREAD_RATIO: f64 = 2.5;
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
    pub sharpness: Sharpness,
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

/// Which blur limit a view exceeds.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum BlurLimit {
    /// [`MAX_EDGE_SPREAD_FRACTION`] of its square size.
    Relative,
    /// [`MAX_EDGE_SPREAD_PX`].
    Absolute,
    /// [`STREAM_SPREAD_RATIO`] times the best view's relative spread (streams only).
    ComparedToBest {
        /// The best relative edge spread so far.
        best_relative: f64,
    },
}

/// Why a view was not kept.
#[derive(Debug, Clone, PartialEq)]
pub enum Verdict {
    /// Kept.
    Kept,
    /// Too blurred.
    Blurred {
        /// Its sharpness.
        sharpness: Sharpness,
        /// The limit it exceeds.
        limit: BlurLimit,
    },
    /// Adds neither coverage nor pose diversity (streams only).
    Redundant,
    /// Too few corners.
    TooFewCorners(usize),
    /// No board was found in it.
    NoBoard,
    /// The board was found but its geometry is not usable (no homography).
    Unusable,
}

impl std::fmt::Display for Verdict {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Verdict::Kept => write!(f, "kept"),
            Verdict::Blurred { sharpness, limit } => {
                let why = match limit {
                    BlurLimit::Relative => {
                        format!("more than {:.0} % of the square size", 100.0 * MAX_EDGE_SPREAD_FRACTION)
                    }
                    BlurLimit::Absolute => format!("more than {MAX_EDGE_SPREAD_PX} px"),
                    BlurLimit::ComparedToBest { best_relative } => format!(
                        "more than {STREAM_SPREAD_RATIO} times the sharpest view's {:.1} %",
                        100.0 * best_relative
                    ),
                };
                write!(f, "too blurred: {sharpness}, {why}")
            }
            Verdict::Redundant => write!(f, "skipped, adds no coverage or new pose"),
            Verdict::TooFewCorners(c) => write!(f, "skipped, only {c} corners (at least {MIN_CORNERS})"),
            Verdict::NoBoard => write!(f, "no board found"),
            Verdict::Unusable => write!(f, "board geometry not usable"),
        }
    }
}

/// Judges a view's sharpness against the absolute and relative limits.
pub fn blur_verdict(sharpness: &Sharpness) -> Option<BlurLimit> {
    if sharpness.edge_spread_px.is_nan() || sharpness.edge_spread_px > MAX_EDGE_SPREAD_PX {
        Some(BlurLimit::Absolute)
    } else if sharpness.relative() > MAX_EDGE_SPREAD_FRACTION {
        Some(BlurLimit::Relative)
    } else {
        None
    }
}

/// Which views a [`ViewSelector`] keeps; see the module docs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Policy {
    /// Frames out of a stream: sharp, and new in coverage or pose.
    #[default]
    Stream,
    /// Deliberate photos: every one that is not blurred.
    Photos,
}

/// View selection; see the module docs.
#[derive(Debug)]
pub struct ViewSelector {
    policy: Policy,
    kept: Vec<View>,
    dropped: Vec<(String, Verdict)>,
    best_relative: f64,
    covered: [[bool; GRID]; GRID],
}

impl Default for ViewSelector {
    fn default() -> Self {
        ViewSelector::new()
    }
}

impl ViewSelector {
    /// An empty selector for frames of a stream ([`Policy::Stream`]).
    pub fn new() -> ViewSelector {
        ViewSelector {
            policy: Policy::Stream,
            kept: Vec::new(),
            dropped: Vec::new(),
            best_relative: f64::INFINITY,
            covered: [[false; GRID]; GRID],
        }
    }

    /// An empty selector for deliberate photos ([`Policy::Photos`]).
    pub fn for_photos() -> ViewSelector {
        ViewSelector { policy: Policy::Photos, ..ViewSelector::new() }
    }

    /// The policy.
    pub fn policy(&self) -> Policy {
        self.policy
    }

    /// Offers a view; keeps it if the policy says so, and remembers why not.
    pub fn offer(&mut self, view: View) -> Verdict {
        let v = self.judge(&view);
        if v == Verdict::Kept {
            for &(c, r) in &view.geometry.cells {
                self.covered[r][c] = true;
            }
            self.kept.push(view);
        } else {
            self.dropped.push((view.name.clone(), v.clone()));
        }
        v
    }

    /// Records a view that never reached [`ViewSelector::offer`] (no board
    /// found, geometry not usable), so that [`ViewSelector::summary`] lists it.
    pub fn note(&mut self, name: impl Into<String>, verdict: Verdict) {
        self.dropped.push((name.into(), verdict));
    }

    fn judge(&mut self, view: &View) -> Verdict {
        if view.detection.ids.len() < MIN_CORNERS {
            return Verdict::TooFewCorners(view.detection.ids.len());
        }
        if let Some(limit) = blur_verdict(&view.sharpness) {
            return Verdict::Blurred { sharpness: view.sharpness, limit };
        }
        if self.policy == Policy::Photos {
            return Verdict::Kept;
        }
        let rel = view.sharpness.relative();
        self.best_relative = self.best_relative.min(rel);
        if rel > STREAM_SPREAD_RATIO * self.best_relative {
            return Verdict::Blurred {
                sharpness: view.sharpness,
                limit: BlurLimit::ComparedToBest { best_relative: self.best_relative },
            };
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
        Verdict::Kept
    }

    /// Views kept so far.
    pub fn kept(&self) -> &[View] {
        &self.kept
    }

    /// Views dropped so far, with the reason, in the order offered.
    pub fn dropped(&self) -> &[(String, Verdict)] {
        &self.dropped
    }

    /// One plain sentence: how many views were kept and, for each dropped
    /// one, its name and why.
    pub fn summary(&self) -> String {
        let n = self.kept.len() + self.dropped.len();
        let what = if self.policy == Policy::Photos { "photos" } else { "views" };
        if self.dropped.is_empty() {
            return format!("kept all {n} {what}");
        }
        let list: Vec<String> = self.dropped.iter().map(|(name, v)| format!("{name} ({v})")).collect();
        format!("kept {} of {n} {what}; dropped: {}", self.kept.len(), list.join("; "))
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

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use crate::board::BoardPattern;
    use crate::board_render::{LensRays, RenderOptions, board_visible, render_board};
    use crate::detect::{Detector, sharpness};
    use gaitrig_core::camera::{CameraModel, CameraPose};
    use nalgebra::{Isometry3, Rotation3, Translation3, UnitQuaternion};

    fn webcam() -> CameraModel {
        CameraModel {
            intrinsics: Intrinsics::from_hfov(1280, 720, 70.0),
            distortion: Distortion { k1: -0.1, k2: 0.02, ..Default::default() },
            pose: CameraPose { rotation: Default::default(), translation: Default::default() },
        }
    }

    /// A person's photos of a 4x7 chessboard (60 mm squares): near to far
    /// (the board spans 62 % down to 15 % of the image width), tilted, over
    /// the whole image.
    fn photo_poses(cam: &CameraModel, spec: &BoardSpec) -> Vec<(f64, Isometry3<f64>)> {
        let k = &cam.intrinsics;
        let (lo, hi) = spec.extent();
        let size = hi.x - lo.x;
        let c = spec.center();
        // (width share of the image, centre in the image, tilts in degrees)
        type Shot = (f64, (f64, f64), (f64, f64));
        let shots: [Shot; 8] = [
            (0.62, (0.5, 0.5), (25.0, 0.0)),
            (0.55, (0.4, 0.4), (0.0, 28.0)),
            (0.45, (0.65, 0.6), (-22.0, 18.0)),
            (0.35, (0.3, 0.7), (18.0, -22.0)),
            (0.28, (0.75, 0.3), (-25.0, 0.0)),
            (0.22, (0.2, 0.25), (0.0, -28.0)),
            (0.18, (0.8, 0.75), (20.0, 20.0)),
            (0.15, (0.5, 0.2), (-20.0, -20.0)),
        ];
        shots
            .iter()
            .map(|&(fill, (cu, cv), (ax, ay))| {
                let dist = size * k.fx / (fill * k.width as f64);
                let rot = Rotation3::from_euler_angles(ax.to_radians(), ay.to_radians(), 0.1);
                let (x, y) = cam.pixel_to_normalized(cu * k.width as f64, cv * k.height as f64);
                let t = nalgebra::Vector3::new(x, y, 1.0) * dist - rot * nalgebra::Vector3::new(c.x, c.y, 0.0);
                let pose = Isometry3::from_parts(Translation3::from(t), UnitQuaternion::from_rotation_matrix(&rot));
                assert!(board_visible(cam, spec, &pose, 3.0), "fill {fill}");
                (fill, pose)
            })
            .collect()
    }

    fn shoot(cam: &CameraModel, spec: &BoardSpec, pose: &Isometry3<f64>, blur: f64, seed: u64) -> Option<View> {
        let opts = RenderOptions { supersample: 3, noise_sigma: 2.0, blur_sigma: blur, seed, ..Default::default() };
        let img = render_board(cam, &LensRays::new(cam), &BoardPattern::new(spec).unwrap(), pose, &opts);
        let det = Detector::new(spec).unwrap().detect(&img).unwrap()?;
        let s = sharpness(&img, &det).unwrap();
        let g = view_geometry(spec, &det, img.width, img.height).unwrap();
        Some(View { name: format!("fill{:.2}-blur{blur}", 0.0), detection: det, sharpness: s, geometry: g })
    }

    /// Sharp photos near and far are all kept (the criterion does not grow
    /// with the board's size in the image) and calibrate the camera; the
    /// same photos blurred on purpose (sigma 3.5 px) are all dropped, each
    /// with its reason; the measured edge spread follows the applied blur.
    #[test]
    fn deliberate_photos_near_to_far_are_kept_and_blurred_ones_dropped() {
        let cam = webcam();
        let spec: BoardSpec = "chessboard:7x4:0.06".parse().unwrap();
        let poses = photo_poses(&cam, &spec);
        let mut sel = ViewSelector::for_photos();
        let mut spreads = Vec::new();
        let mut undetected = Vec::new();
        for (i, (fill, pose)) in poses.iter().enumerate() {
            let mut v = shoot(&cam, &spec, pose, 0.0, i as u64).expect("board found");
            v.name = format!("sharp-{fill:.2}");
            spreads.push((*fill, v.sharpness));
            assert_eq!(sel.offer(v), Verdict::Kept, "{fill}: {}", spreads.last().unwrap().1);
            // A board blurred this much may not be detected at all: then it
            // never reaches the selector, which is also what the user needs.
            let Some(mut b) = shoot(&cam, &spec, pose, 3.5, 100 + i as u64) else {
                undetected.push(*fill);
                continue;
            };
            b.name = format!("blurred-{fill:.2}");
            let s = b.sharpness;
            assert!(matches!(sel.offer(b), Verdict::Blurred { .. }), "blurred photo at fill {fill} kept: {s}");
            assert!((s.edge_spread_px - 3.5).abs() < 0.8, "applied 3.5 px, measured {s}");
        }
        for (fill, s) in &spreads {
            eprintln!("fill {fill:.2}: {s}");
            assert!(s.edge_spread_px < 0.9, "sharp render at fill {fill}: {s}");
        }
        let summary = sel.summary();
        eprintln!("{summary}");
        eprintln!("blurred boards not detected at fill {undetected:?}");
        assert!(undetected.len() <= 2, "most blurred boards are still detected: {undetected:?}");
        let offered = 16 - undetected.len();
        assert!(summary.starts_with(&format!("kept 8 of {offered} photos")), "{summary}");
        if !undetected.contains(&0.15) {
            assert!(summary.contains("blurred-0.15 (too blurred: edge spread"), "{summary}");
        }
        assert_eq!(sel.dropped().len(), 8 - undetected.len());
        let views = sel.into_views();
        let r = calibrate("cam01", &spec, &views, 1280, 720, IntrinsicOptions::default()).unwrap();
        eprintln!("fx {} (truth {}), rms {}", r.intrinsics.fx, cam.intrinsics.fx, r.rms_px);
        assert!((r.intrinsics.fx / cam.intrinsics.fx - 1.0).abs() < 0.01, "fx {}", r.intrinsics.fx);
        assert!(r.rms_px < 0.3, "rms {}", r.rms_px);
    }

    /// The measured edge spread tracks the applied Gaussian blur at a near
    /// and a far board alike, so that one threshold serves both.
    #[test]
    fn edge_spread_follows_the_blur_at_any_distance() {
        let cam = webcam();
        let spec: BoardSpec = "chessboard:7x4:0.06".parse().unwrap();
        let poses = photo_poses(&cam, &spec);
        for idx in [0usize, 7] {
            let (fill, pose) = &poses[idx];
            for blur in [1.0, 2.0] {
                let v = shoot(&cam, &spec, pose, blur, 5).expect("found");
                let expect = (blur * blur + 0.45f64.powi(2)).sqrt();
                eprintln!("fill {fill}: blur {blur}: {}", v.sharpness);
                assert!(
                    (v.sharpness.edge_spread_px - expect).abs() < 0.35 * expect,
                    "fill {fill} blur {blur}: {}",
                    v.sharpness
                );
            }
        }
    }

    /// In a stream, a frame much blurrier than the best one seen is dropped
    /// even when under the absolute limits, and a repeated pose is redundant.
    #[test]
    fn stream_policy_prefers_the_sharp_and_the_new() {
        let cam = webcam();
        let spec: BoardSpec = "chessboard:7x4:0.06".parse().unwrap();
        let poses = photo_poses(&cam, &spec);
        let mut sel = ViewSelector::new();
        let sharp = shoot(&cam, &spec, &poses[1].1, 0.0, 1).unwrap();
        assert_eq!(sel.offer(sharp.clone()), Verdict::Kept);
        assert_eq!(sel.offer(sharp), Verdict::Redundant);
        let soft = shoot(&cam, &spec, &poses[2].1, 1.8, 2).unwrap();
        let v = sel.offer(soft);
        assert!(matches!(v, Verdict::Blurred { limit: BlurLimit::ComparedToBest { .. }, .. }), "{v}");
    }
}
