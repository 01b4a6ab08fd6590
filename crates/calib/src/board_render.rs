//! Renders calibration boards through a known lens, for tests, the synthetic
//! rig and `gaitctl demo`.
//!
//! For each output pixel, `supersample` x `supersample` sample positions are
//! turned into undistorted rays (interpolated from exact rays at the pixel
//! corners, [`LensRays`]), intersected with the board plane and the board
//! pattern is sampled there; the pixel is the mean (a box filter). Optional
//! Gaussian blur and noise follow. Pixel centres are at integer coordinates
//! (OpenCV's convention), so rendered corners sit exactly where
//! [`CameraModel::project`] puts them.
//!
//! ```
//! use gaitrig_calib::board::{BoardPattern, BoardSpec};
//! use gaitrig_calib::board_render::{calibration_poses, render_board, LensRays, RenderOptions};
//! use gaitrig_core::camera::{CameraModel, CameraPose, Distortion, Intrinsics};
//! let k = Intrinsics::from_hfov(160, 120, 70.0);
//! let cam = CameraModel { intrinsics: k, distortion: Distortion::default(),
//!     pose: CameraPose { rotation: Default::default(), translation: Default::default() } };
//! let spec: BoardSpec = "chessboard:5x4:0.03".parse().unwrap();
//! let poses = calibration_poses(&cam, &spec, 4, 1);
//! let img = render_board(&cam, &LensRays::new(&cam), &BoardPattern::new(&spec).unwrap(), &poses[0], &RenderOptions::default());
//! assert_eq!(img.data.len(), 160 * 120);
//! ```

use nalgebra::{Isometry3, Matrix3, Point3, Rotation3, Translation3, UnitQuaternion, Vector3};
use rand::SeedableRng;
use rand_distr::{Distribution, Normal};
use rayon::prelude::*;

use crate::board::{BoardPattern, BoardSpec};
use gaitrig_core::camera::CameraModel;

/// An 8-bit grey image, row-major, no padding.
#[derive(Debug, Clone, PartialEq)]
pub struct GrayImage {
    /// Width, px.
    pub width: usize,
    /// Height, px.
    pub height: usize,
    /// Pixels.
    pub data: Vec<u8>,
}

/// How to render.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RenderOptions {
    /// Samples per pixel along each axis.
    pub supersample: u32,
    /// Grey level of black print (0..255).
    pub black: f64,
    /// Grey level of white paper.
    pub white: f64,
    /// Grey level off the board.
    pub background: f64,
    /// Gaussian blur sigma, px (0 = none).
    pub blur_sigma: f64,
    /// Gaussian noise sigma, grey levels (0 = none).
    pub noise_sigma: f64,
    /// Noise seed.
    pub seed: u64,
}

impl Default for RenderOptions {
    fn default() -> Self {
        RenderOptions {
            supersample: 4,
            black: 25.0,
            white: 225.0,
            background: 110.0,
            blur_sigma: 0.0,
            noise_sigma: 0.0,
            seed: 1,
        }
    }
}

/// Undistorted normalised rays at the pixel corners of a camera, computed once
/// per lens and reused for every view.
#[derive(Debug, Clone)]
pub struct LensRays {
    width: usize,
    height: usize,
    rays: Vec<(f64, f64)>,
}

impl LensRays {
    /// Rays of every pixel corner `(u - 0.5, v - 0.5)`, `u` in `0..=width`.
    pub fn new(cam: &CameraModel) -> LensRays {
        let (w, h) = (cam.intrinsics.width as usize, cam.intrinsics.height as usize);
        let rays = (0..=h)
            .into_par_iter()
            .flat_map_iter(|v| (0..=w).map(move |u| cam.pixel_to_normalized(u as f64 - 0.5, v as f64 - 0.5)))
            .collect();
        LensRays { width: w, height: h, rays }
    }

    #[inline]
    fn at(&self, u: usize, v: usize) -> (f64, f64) {
        self.rays[v * (self.width + 1) + u]
    }
}

/// Renders `pattern` placed at `board_to_world` as seen by `cam`.
pub fn render_board(
    cam: &CameraModel,
    rays: &LensRays,
    pattern: &BoardPattern,
    board_to_world: &Isometry3<f64>,
    opts: &RenderOptions,
) -> GrayImage {
    let (w, h) = (rays.width, rays.height);
    // Board -> camera: X_c = R_cw (R_wb X_b + t_wb) + t_cw; its plane z = 0 maps by [r1 r2 t].
    let r_cw = cam.pose.rotation;
    let r = r_cw * board_to_world.rotation.to_rotation_matrix();
    let t = r_cw * board_to_world.translation.vector + cam.pose.translation;
    let m = Matrix3::from_columns(&[r.matrix().column(0).into(), r.matrix().column(1).into(), t]);
    let minv = m.try_inverse().unwrap_or_else(Matrix3::zeros);
    let n = opts.supersample.max(1) as usize;
    let (black, white, bg) = (opts.black, opts.white, opts.background);
    let mut data: Vec<f64> = vec![0.0; w * h];
    data.par_chunks_mut(w.max(1)).enumerate().for_each(|(v, row)| {
        for (u, px) in row.iter_mut().enumerate() {
            let (a, b, c, d) = (rays.at(u, v), rays.at(u + 1, v), rays.at(u, v + 1), rays.at(u + 1, v + 1));
            let mut acc = 0.0;
            for j in 0..n {
                let fy = (j as f64 + 0.5) / n as f64;
                for i in 0..n {
                    let fx = (i as f64 + 0.5) / n as f64;
                    let x = (a.0 * (1.0 - fx) + b.0 * fx) * (1.0 - fy) + (c.0 * (1.0 - fx) + d.0 * fx) * fy;
                    let y = (a.1 * (1.0 - fx) + b.1 * fx) * (1.0 - fy) + (c.1 * (1.0 - fx) + d.1 * fx) * fy;
                    let q = minv * Vector3::new(x, y, 1.0);
                    let val = if q.z > 1e-12 {
                        match pattern.sample(q.x / q.z, q.y / q.z) {
                            Some(refl) => black + (white - black) * refl,
                            None => bg,
                        }
                    } else {
                        bg
                    };
                    acc += val;
                }
            }
            *px = acc / (n * n) as f64;
        }
    });
    if opts.blur_sigma > 0.0 {
        gaussian_blur(&mut data, w, h, opts.blur_sigma);
    }
    if opts.noise_sigma > 0.0 {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(opts.seed);
        if let Ok(normal) = Normal::new(0.0, opts.noise_sigma) {
            for p in data.iter_mut() {
                *p += normal.sample(&mut rng);
            }
        }
    }
    GrayImage { width: w, height: h, data: data.iter().map(|&p| p.round().clamp(0.0, 255.0) as u8).collect() }
}

fn gaussian_blur(data: &mut [f64], w: usize, h: usize, sigma: f64) {
    let r = (3.0 * sigma).ceil() as isize;
    let k: Vec<f64> = (-r..=r).map(|i| (-(i * i) as f64 / (2.0 * sigma * sigma)).exp()).collect();
    let s: f64 = k.iter().sum();
    let k: Vec<f64> = k.iter().map(|v| v / s).collect();
    let mut tmp = vec![0.0; data.len()];
    for y in 0..h {
        for x in 0..w {
            let mut acc = 0.0;
            for (i, kv) in k.iter().enumerate() {
                let xx = (x as isize + i as isize - r).clamp(0, w as isize - 1) as usize;
                acc += kv * data[y * w + xx];
            }
            tmp[y * w + x] = acc;
        }
    }
    for y in 0..h {
        for x in 0..w {
            let mut acc = 0.0;
            for (i, kv) in k.iter().enumerate() {
                let yy = (y as isize + i as isize - r).clamp(0, h as isize - 1) as usize;
                acc += kv * tmp[yy * w + x];
            }
            data[y * w + x] = acc;
        }
    }
}

/// Whether every corner and the margin of the board project inside the image
/// (with `margin_px` to spare).
pub fn board_visible(cam: &CameraModel, spec: &BoardSpec, board_to_world: &Isometry3<f64>, margin_px: f64) -> bool {
    let (lo, hi) = spec.extent();
    let (w, h) = (cam.intrinsics.width as f64, cam.intrinsics.height as f64);
    let mut pts: Vec<Point3<f64>> = spec.corner_points();
    for (x, y) in [(lo.x, lo.y), (hi.x, lo.y), (lo.x, hi.y), (hi.x, hi.y)] {
        pts.push(Point3::new(x, y, 0.0));
    }
    pts.iter().all(|p| match cam.project(&(board_to_world * p)) {
        Some((u, v)) => u > margin_px && v > margin_px && u < w - 1.0 - margin_px && v < h - 1.0 - margin_px,
        None => false,
    })
}

/// Deterministic, diverse board poses (board -> world) for intrinsic
/// calibration of `cam`: the board tilted up to about 35 degrees about both
/// axes, at several distances, its centre spread over a 3x3 grid of the
/// image. Only fully visible poses are returned (up to `count`).
pub fn calibration_poses(cam: &CameraModel, spec: &BoardSpec, count: usize, seed: u64) -> Vec<Isometry3<f64>> {
    let k = &cam.intrinsics;
    let (lo, hi) = spec.extent();
    let size = (hi.x - lo.x).max(hi.y - lo.y);
    let centre = spec.center();
    let cam_to_world = Isometry3::from_parts(
        Translation3::from(cam.pose.center().coords),
        UnitQuaternion::from_rotation_matrix(&cam.pose.rotation.inverse()),
    );
    let mut out = Vec::new();
    let tilts: [(f64, f64); 9] = [
        (0.0, 0.0),
        (30.0, 0.0),
        (-30.0, 0.0),
        (0.0, 30.0),
        (0.0, -30.0),
        (22.0, 22.0),
        (-22.0, 22.0),
        (22.0, -22.0),
        (-22.0, -22.0),
    ];
    let cells = [
        (0.5, 0.5),
        (0.25, 0.25),
        (0.75, 0.25),
        (0.25, 0.75),
        (0.75, 0.75),
        (0.5, 0.22),
        (0.5, 0.78),
        (0.2, 0.5),
        (0.8, 0.5),
    ];
    let mut i = seed as usize;
    let mut tries = 0;
    while out.len() < count && tries < count * 40 + 100 {
        tries += 1;
        i += 1;
        let (ax, ay) = tilts[i % tilts.len()];
        let (cu, cv) = cells[(i / tilts.len() + i) % cells.len()];
        let fill = [0.55, 0.45, 0.38][(i / 7) % 3];
        // Distance at which the board spans `fill` of the image width.
        let dist = size * k.fx / (fill * k.width as f64);
        let az = ((i * 37) % 21) as f64 - 10.0;
        let rot = Rotation3::from_euler_angles(ax.to_radians(), ay.to_radians(), az.to_radians());
        let (x, y) = cam.pixel_to_normalized(cu * k.width as f64, cv * k.height as f64);
        let p = Vector3::new(x, y, 1.0) * dist;
        let t = p - rot * Vector3::new(centre.x, centre.y, 0.0);
        let board_to_cam = Isometry3::from_parts(Translation3::from(t), UnitQuaternion::from_rotation_matrix(&rot));
        let pose = cam_to_world * board_to_cam;
        if board_visible(cam, spec, &pose, 3.0) {
            out.push(pose);
        }
    }
    out
}

/// Renders a set of intrinsic calibration views of `spec` through `cam`
/// (poses from [`calibration_poses`]), named `view-NN`. This is what the
/// synthetic rig and `gaitctl demo` call to calibrate a simulated camera.
pub fn render_calibration_set(
    cam: &CameraModel,
    spec: &BoardSpec,
    count: usize,
    opts: &RenderOptions,
) -> Result<Vec<(String, Isometry3<f64>, GrayImage)>, crate::board::BoardError> {
    let pattern = BoardPattern::new(spec)?;
    let rays = LensRays::new(cam);
    Ok(calibration_poses(cam, spec, count, opts.seed)
        .into_iter()
        .enumerate()
        .map(|(i, pose)| {
            let o = RenderOptions { seed: opts.seed.wrapping_add(i as u64), ..*opts };
            (format!("view-{i:02}"), pose, render_board(cam, &rays, &pattern, &pose, &o))
        })
        .collect())
}

#[cfg(test)]
mod tests {
    use super::*;
    use gaitrig_core::camera::{CameraPose, Distortion, Intrinsics};

    #[test]
    fn rendered_corner_is_where_the_model_projects_it() {
        let k = Intrinsics::from_hfov(200, 150, 70.0);
        let cam = CameraModel {
            intrinsics: k,
            distortion: Distortion { k1: -0.2, ..Default::default() },
            pose: CameraPose { rotation: Default::default(), translation: Default::default() },
        };
        let spec: BoardSpec = "chessboard:4x3:0.05".parse().unwrap();
        let pose = Isometry3::translation(-0.075, -0.05, 0.6);
        let img = render_board(
            &cam,
            &LensRays::new(&cam),
            &BoardPattern::new(&spec).unwrap(),
            &pose,
            &RenderOptions::default(),
        );
        // Corner id 0 sits at board (0, 0); around it the squares alternate.
        let (u, v) = cam.project(&(pose * Point3::origin())).unwrap();
        let at = |du: f64, dv: f64| img.data[(v + dv).round() as usize * 200 + (u + du).round() as usize] as i32;
        assert!((at(-3.0, -3.0) - at(3.0, 3.0)).abs() < 30, "diagonal squares alike");
        assert!((at(-3.0, -3.0) - at(3.0, -3.0)).abs() > 150, "neighbours differ");
    }
}
