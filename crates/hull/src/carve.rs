//! Carving the visual hull: the hull's implicit field, evaluated coarse to
//! fine in the floor frame.
//!
//! # The field
//! For a world point X and camera c that sees it (X in front of the camera,
//! its projection through the camera's lens within the image), `s_c(X)` is
//! the mask's signed distance ([`crate::sdf`]) at the projection, scaled from
//! pixels to metres at X's depth (`s_px * z / f`). The hull's field is the
//! `(k + 1)`-th smallest `s_c` over the cameras that see X, where `k` is
//! [`CarveConfig::tolerance`]: X is inside (`F > 0`) when at most `k` of
//! those cameras see it outside their mask. A point seen by fewer than
//! [`CarveConfig::min_views`] cameras is outside. With a floor, `F` is also
//! at most the height above it (the floor is opaque: the hull stops there).
//!
//! # Coarse to fine
//! The volume is a grid of cubes of [`CarveConfig::voxel_m`], in blocks of
//! [`CarveConfig::block`]³ cubes. Each block, then each octant down to
//! single cubes, is tested per camera against its bounding sphere's
//! projection: the sphere of radius `R` around a centre at camera-frame
//! `(x, y, z)` projects within `R (1 + |(x, y)| / z) / (z - R)` of the
//! centre's normalised image point, times the lens's largest local
//! magnification and the focal length. A camera whose signed distance at the
//! centre exceeds that radius (times `sqrt(2)`, the bilinear field's
//! steepest slope, plus 1 px) sees the whole cell inside, or outside;
//! cameras decided for a cell stay decided for its octants. A cell is
//! outside when `k + 1` cameras see it outside, inside when at most `k`
//! cameras are undecided or outside and enough see it inside; otherwise it
//! is split. Cubes still undecided at the finest level are *surface cubes*:
//! the field is evaluated exactly at their corners, and only there. Every
//! cube where the field changes sign is a surface cube, so the surface
//! extracted from them ([`crate::surface`]) is the one a dense grid gives.
//!
//! [`dense_field`] is the plain dense-grid carving of the same field (every
//! grid point tested, then exact values at the corners of the cubes where
//! the occupancy changes), the baseline of the benchmark.
//!
//! ```
//! use gaitrig_hull::carve::{CarveConfig, HullCamera, carve};
//! use gaitrig_hull::image::Mask;
//! use gaitrig_core::camera::{CameraModel, CameraPose, Distortion, Intrinsics};
//! use nalgebra::Point3;
//! // A 0.2 m sphere at 1 m height seen by four cameras; masks drawn exactly.
//! let centre = Point3::new(0.0, 0.0, 1.0);
//! let cams: Vec<HullCamera> = (0..4).map(|i| {
//!     let pose = CameraPose::on_rig(i as f64 * 90.0 + 10.0, 1.0, 2.5, 1.0);
//!     let model = CameraModel { intrinsics: Intrinsics::from_hfov(160, 120, 60.0), distortion: Distortion::default(), pose };
//!     let mask = gaitrig_hull::carve::sphere_mask(&model, &centre, 0.2);
//!     HullCamera::new(format!("cam{i}"), model, &mask)
//! }).collect();
//! let cfg = CarveConfig { voxel_m: 0.02, tolerance: 0, floor_z: None, ..CarveConfig::default() };
//! let field = carve(&cams, &cfg);
//! let mesh = gaitrig_hull::surface::extract(&field);
//! let r = mesh.vertices.iter().map(|v| (v - centre).norm()).sum::<f64>() / mesh.vertices.len() as f64;
//! assert!((r - 0.2).abs() < 0.02, "mean radius {r}");
//! ```

use gaitrig_core::camera::CameraModel;
use nalgebra::{Point3, Vector3};
use rayon::prelude::*;

use crate::image::Mask;
use crate::sdf::SignedDistance;

/// Most cameras a hull takes.
pub const MAX_CAMERAS: usize = 32;

/// Field value of a point no camera set can confirm (m).
const FAR_OUTSIDE: f32 = -1.0;

/// How to carve.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CarveConfig {
    /// Edge of the finest cube (m).
    pub voxel_m: f64,
    /// Cubes per block edge (a power of two): the coarsest level.
    pub block: usize,
    /// Cameras that may see a hull point outside their mask (`k`).
    pub tolerance: usize,
    /// Cameras that must see a point for it to be in the hull (at least `tolerance + 1`).
    pub min_views: usize,
    /// The carved volume, floor frame (m): lower corner.
    pub min: Point3<f64>,
    /// Upper corner.
    pub max: Point3<f64>,
    /// The floor's height (m): the hull stops there. `None`: no floor.
    pub floor_z: Option<f64>,
    /// Margin (px) of exact signed distance around each mask's bounding box.
    pub sdf_margin: usize,
}

impl Default for CarveConfig {
    /// 5 mm cubes in blocks of 16, one bad camera tolerated, at least 3
    /// views, the volume over the treadmill up to 2.1 m, floor at z = 0.
    fn default() -> Self {
        CarveConfig {
            voxel_m: 0.005,
            block: 16,
            tolerance: 1,
            min_views: 3,
            min: Point3::new(-0.9, -0.6, 0.0),
            max: Point3::new(0.9, 0.6, 2.1),
            floor_z: Some(0.0),
            sdf_margin: 48,
        }
    }
}

/// One camera as the carving sees it: its model and its mask's signed distance.
#[derive(Debug, Clone)]
pub struct HullCamera {
    /// Camera id (for messages).
    pub id: String,
    /// The calibrated model (floor frame).
    pub model: CameraModel,
    /// The mask's signed distance.
    pub sdf: SignedDistance,
    rot: [f64; 9],
    focal: f64,
    /// Largest local magnification of the lens over the image (≥ 1 - small).
    magnification: f64,
    /// Undistorted normalised coordinates of the image: `(x0, x1, y0, y1)`.
    norm_box: (f64, f64, f64, f64),
}

/// The box of undistorted normalised coordinates the image's pixels come
/// from (its border, sampled, grown by 1 %): a point outside it is not seen,
/// however the lens polynomial folds beyond the image.
fn normalised_box(model: &CameraModel) -> (f64, f64, f64, f64) {
    let k = &model.intrinsics;
    let (w, h) = (k.width as f64 - 1.0, k.height as f64 - 1.0);
    let mut b = (f64::INFINITY, f64::NEG_INFINITY, f64::INFINITY, f64::NEG_INFINITY);
    let n = 64;
    for i in 0..=n {
        let t = i as f64 / n as f64;
        for (u, v) in [(t * w, 0.0), (t * w, h), (0.0, t * h), (w, t * h)] {
            let (x, y) = model.pixel_to_normalized(u, v);
            b = (b.0.min(x), b.1.max(x), b.2.min(y), b.3.max(y));
        }
    }
    let (gx, gy) = (0.01 * (b.1 - b.0), 0.01 * (b.3 - b.2));
    (b.0 - gx, b.1 + gx, b.2 - gy, b.3 + gy)
}

/// Largest spectral norm of the distortion's Jacobian over the image.
fn lens_magnification(model: &CameraModel) -> f64 {
    let k = &model.intrinsics;
    let d = &model.distortion;
    let mut worst: f64 = 1.0;
    let n = 24;
    for iy in 0..=n {
        for ix in 0..=n {
            let u = ix as f64 / n as f64 * (k.width as f64 - 1.0);
            let v = iy as f64 / n as f64 * (k.height as f64 - 1.0);
            let (x, y) = model.pixel_to_normalized(u, v);
            let e = 1e-6;
            let (x0, y0) = d.distort(x, y);
            let (x1, y1) = d.distort(x + e, y);
            let (x2, y2) = d.distort(x, y + e);
            let (a, b, c, dd) = ((x1 - x0) / e, (y1 - y0) / e, (x2 - x0) / e, (y2 - y0) / e);
            // Spectral norm of [[a, c], [b, dd]].
            let t = a * a + b * b + c * c + dd * dd;
            let det = a * dd - b * c;
            let s = ((t + ((t * t - 4.0 * det * det).max(0.0)).sqrt()) / 2.0).sqrt();
            worst = worst.max(s);
        }
    }
    worst * 1.02
}

impl HullCamera {
    /// A camera with its mask (the signed distance is computed here).
    pub fn new(id: impl Into<String>, model: CameraModel, mask: &Mask) -> HullCamera {
        HullCamera::with_margin(id, model, mask, CarveConfig::default().sdf_margin)
    }

    /// As [`HullCamera::new`], with the signed distance exact `margin` px around the mask.
    pub fn with_margin(id: impl Into<String>, model: CameraModel, mask: &Mask, margin: usize) -> HullCamera {
        let r = model.pose.rotation.matrix();
        let rot = [r[(0, 0)], r[(0, 1)], r[(0, 2)], r[(1, 0)], r[(1, 1)], r[(1, 2)], r[(2, 0)], r[(2, 1)], r[(2, 2)]];
        let focal = 0.5 * (model.intrinsics.fx + model.intrinsics.fy);
        let magnification = lens_magnification(&model);
        let norm_box = normalised_box(&model);
        HullCamera { id: id.into(), model, sdf: SignedDistance::new(mask, margin), rot, focal, magnification, norm_box }
    }

    #[inline]
    fn to_camera(&self, p: &Point3<f64>) -> Vector3<f64> {
        let r = &self.rot;
        let t = &self.model.pose.translation;
        Vector3::new(
            r[0] * p.x + r[1] * p.y + r[2] * p.z + t.x,
            r[3] * p.x + r[4] * p.y + r[5] * p.z + t.y,
            r[6] * p.x + r[7] * p.y + r[8] * p.z + t.z,
        )
    }

    #[inline]
    fn pixel(&self, c: &Vector3<f64>) -> (f64, f64) {
        let (xd, yd) = self.model.distortion.distort(c.x / c.z, c.y / c.z);
        let k = &self.model.intrinsics;
        (k.fx * xd + k.cx, k.fy * yd + k.cy)
    }

    #[inline]
    fn in_image(&self, u: f64, v: f64, margin: f64) -> bool {
        let k = &self.model.intrinsics;
        u >= margin && v >= margin && u <= k.width as f64 - 1.0 - margin && v <= k.height as f64 - 1.0 - margin
    }

    /// `s_c(X)` in metres, `None` when the camera does not see X.
    #[inline]
    pub fn signed_distance(&self, p: &Point3<f64>) -> Option<f32> {
        let c = self.to_camera(p);
        if c.z < 1e-3 {
            return None;
        }
        let (xn, yn) = (c.x / c.z, c.y / c.z);
        let b = &self.norm_box;
        if xn < b.0 || xn > b.1 || yn < b.2 || yn > b.3 {
            return None;
        }
        let (u, v) = self.pixel(&c);
        if !self.in_image(u, v, 0.0) {
            return None;
        }
        Some(self.sdf.sample(u, v) * (c.z / self.focal) as f32)
    }

    /// How this camera sees a ball (centre, radius): inside or outside its
    /// mask as a whole, not at all, or undecided.
    #[inline]
    fn ball(&self, centre: &Point3<f64>, radius: f64) -> View {
        let c = self.to_camera(centre);
        if c.z - radius < 1e-3 {
            return if c.z + radius < 1e-3 { View::Unseen } else { View::Mixed };
        }
        let rho = (c.x * c.x + c.y * c.y).sqrt();
        let r_norm = radius * (1.0 + rho / c.z) / (c.z - radius);
        let k = &self.model.intrinsics;
        let r_px = r_norm * k.fx.max(k.fy) * self.magnification;
        let (xn, yn) = (c.x / c.z, c.y / c.z);
        let b = &self.norm_box;
        if xn + r_norm < b.0 || xn - r_norm > b.1 || yn + r_norm < b.2 || yn - r_norm > b.3 {
            return View::Unseen;
        }
        if xn - r_norm < b.0 || xn + r_norm > b.1 || yn - r_norm < b.2 || yn + r_norm > b.3 {
            return View::Mixed;
        }
        let (u, v) = self.pixel(&c);
        if !self.in_image(u, v, r_px) {
            return View::Mixed;
        }
        let s = self.sdf.sample(u, v) as f64;
        let need = std::f64::consts::SQRT_2 * r_px + 1.0;
        if s > need {
            View::Inside
        } else if s < -need {
            View::Outside
        } else {
            View::Mixed
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum View {
    Inside,
    Outside,
    Unseen,
    Mixed,
}

/// The grid of the carving.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Grid {
    /// Position of grid point (0, 0, 0), m.
    pub origin: Point3<f64>,
    /// Cube edge, m.
    pub h: f64,
    /// Cubes along x, y, z (multiples of `block`).
    pub n: [usize; 3],
    /// Cubes per block edge.
    pub block: usize,
}

impl Grid {
    /// The grid for a configuration: over `min..max`, with the floor (if
    /// any) half-way through a layer of cubes.
    pub fn new(cfg: &CarveConfig) -> Grid {
        let h = cfg.voxel_m;
        let b = cfg.block.max(1).next_power_of_two();
        let mut origin = cfg.min;
        if let Some(f) = cfg.floor_z {
            origin.z = f - 1.5 * h;
        }
        let ext = cfg.max - origin;
        let cubes = |e: f64| ((e / h).ceil().max(1.0) as usize).div_ceil(b) * b;
        Grid { origin, h, n: [cubes(ext.x), cubes(ext.y), cubes(ext.z)], block: b }
    }

    /// Blocks along x, y, z.
    pub fn blocks(&self) -> [usize; 3] {
        [self.n[0] / self.block, self.n[1] / self.block, self.n[2] / self.block]
    }

    /// The world position of grid point `(i, j, k)`.
    #[inline]
    pub fn point(&self, i: usize, j: usize, k: usize) -> Point3<f64> {
        Point3::new(
            self.origin.x + i as f64 * self.h,
            self.origin.y + j as f64 * self.h,
            self.origin.z + k as f64 * self.h,
        )
    }

    /// Grid points along x, y, z.
    pub fn points(&self) -> [usize; 3] {
        [self.n[0] + 1, self.n[1] + 1, self.n[2] + 1]
    }
}

/// The field at a point, and its sign as the carving tests it.
#[inline]
fn field_at(cams: &[HullCamera], cfg: &CarveConfig, p: &Point3<f64>) -> f32 {
    let mut vals = [0f32; MAX_CAMERAS];
    let mut n = 0;
    for c in cams.iter().take(MAX_CAMERAS) {
        if let Some(s) = c.signed_distance(p) {
            vals[n] = s;
            n += 1;
        }
    }
    let mut f = if n < cfg.min_views.max(cfg.tolerance + 1) {
        FAR_OUTSIDE
    } else {
        let v = &mut vals[..n];
        v.sort_unstable_by(f32::total_cmp);
        v[cfg.tolerance]
    };
    if let Some(z) = cfg.floor_z {
        f = f.min((p.z - z) as f32);
    }
    f
}

/// Whether a point is inside (the sign of [`field_at`]), stopping at the
/// `k + 1`-th camera that sees it outside.
#[inline]
fn inside_at(cams: &[HullCamera], cfg: &CarveConfig, p: &Point3<f64>) -> bool {
    if let Some(z) = cfg.floor_z
        && ((p.z - z) as f32) <= 0.0
    {
        return false;
    }
    let (mut seen, mut out) = (0usize, 0usize);
    for c in cams.iter().take(MAX_CAMERAS) {
        if let Some(s) = c.signed_distance(p) {
            seen += 1;
            if s <= 0.0 {
                out += 1;
                if out > cfg.tolerance {
                    return false;
                }
            }
        }
    }
    seen >= cfg.min_views.max(cfg.tolerance + 1)
}

/// The carved field of one block: its surface cubes and the exact field at their corners.
#[derive(Debug, Clone)]
pub struct Block {
    /// Block coordinates.
    pub coord: [usize; 3],
    /// Local indices (`x + b (y + b z)`) of its surface cubes, ascending.
    pub cubes: Vec<u32>,
    /// Field at the local grid points `0..=b` per axis (`x + (b+1) (y + (b+1) z)`);
    /// NaN where not evaluated (not a corner of a surface cube).
    pub corners: Vec<f32>,
}

/// What [`carve`] found: the grid, the blocks holding surface cubes, and
/// counters.
#[derive(Debug, Clone)]
pub struct CarvedField {
    /// The grid.
    pub grid: Grid,
    /// Blocks with surface cubes, in block order (z, then y, then x).
    pub blocks: Vec<Block>,
    /// Index into `blocks` per block coordinate (`usize::MAX`: none).
    pub block_index: Vec<usize>,
    /// What it cost.
    pub stats: CarveStats,
}

/// Counters of one carving.
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize)]
pub struct CarveStats {
    /// Cells tested (all levels).
    pub cells_tested: u64,
    /// Camera tests of cells.
    pub camera_tests: u64,
    /// Surface cubes.
    pub surface_cubes: u64,
    /// Exact field evaluations.
    pub field_evaluations: u64,
    /// Blocks inside the hull as a whole.
    pub inside_blocks: u64,
}

impl CarvedField {
    /// The index into `blocks` (and the local cube index) of a global cube,
    /// if its block has surface cubes.
    #[inline]
    pub fn slot_of(&self, i: usize, j: usize, k: usize) -> Option<(usize, usize)> {
        let b = self.grid.block;
        let nb = self.grid.blocks();
        let (bi, bj, bk) = (i / b, j / b, k / b);
        if bi >= nb[0] || bj >= nb[1] || bk >= nb[2] {
            return None;
        }
        let idx = self.block_index[bi + nb[0] * (bj + nb[1] * bk)];
        if idx == usize::MAX {
            return None;
        }
        Some((idx, (i % b) + b * ((j % b) + b * (k % b))))
    }
}

struct Descent<'a> {
    cams: &'a [HullCamera],
    cfg: &'a CarveConfig,
    grid: Grid,
    cubes: Vec<u32>,
    cells: u64,
    tests: u64,
}

impl Descent<'_> {
    /// Tests the cell of `size` cubes at local cube `(x, y, z)` of the block at
    /// `base`; `undecided` are the cameras still to test, `inside`/`outside`
    /// those that decided for the parent.
    #[allow(clippy::too_many_arguments)]
    fn cell(
        &mut self,
        base: [usize; 3],
        x: usize,
        y: usize,
        z: usize,
        size: usize,
        undecided: u32,
        inside: usize,
        outside: usize,
        unseen: usize,
    ) -> Class {
        self.cells += 1;
        let h = self.grid.h;
        let lo = self.grid.point(base[0] + x, base[1] + y, base[2] + z);
        let half = 0.5 * size as f64 * h;
        let centre = lo + Vector3::new(half, half, half);
        let radius = half * 3f64.sqrt();
        let k = self.cfg.tolerance;
        let (mut inside, mut outside, mut unseen) = (inside, outside, unseen);
        let mut still = 0u32;
        let mut bits = undecided;
        while bits != 0 {
            let c = bits.trailing_zeros() as usize;
            bits &= bits - 1;
            self.tests += 1;
            match self.cams[c].ball(&centre, radius) {
                View::Inside => inside += 1,
                View::Outside => outside += 1,
                View::Unseen => unseen += 1,
                View::Mixed => still |= 1 << c,
            }
        }
        let n = self.cams.len().min(MAX_CAMERAS);
        let min_views = self.cfg.min_views.max(k + 1);
        if outside > k || n - unseen < min_views {
            return Class::Outside;
        }
        // The floor.
        let floor = self.cfg.floor_z.map(|f| {
            if lo.z + size as f64 * h <= f {
                View::Outside
            } else if lo.z > f {
                View::Inside
            } else {
                View::Mixed
            }
        });
        if floor == Some(View::Outside) {
            return Class::Outside;
        }
        let mixed = still.count_ones() as usize;
        if outside + mixed <= k && inside >= min_views && floor != Some(View::Mixed) {
            return Class::Inside;
        }
        if size == 1 {
            self.cubes.push((x + self.grid.block * (y + self.grid.block * z)) as u32);
            return Class::Surface;
        }
        let s = size / 2;
        let mut any_surface = false;
        for o in 0..8 {
            let (ox, oy, oz) = (x + (o & 1) * s, y + ((o >> 1) & 1) * s, z + ((o >> 2) & 1) * s);
            any_surface |= self.cell(base, ox, oy, oz, s, still, inside, outside, unseen) == Class::Surface;
        }
        if any_surface { Class::Surface } else { Class::Split }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Class {
    Inside,
    Outside,
    Surface,
    /// Split, but no surface cube inside (octants all inside or outside).
    Split,
}

/// Carves coarse to fine (see the module docs).
pub fn carve(cams: &[HullCamera], cfg: &CarveConfig) -> CarvedField {
    let grid = Grid::new(cfg);
    let nb = grid.blocks();
    let b = grid.block;
    let all: u32 = if cams.len() >= 32 { u32::MAX } else { (1u32 << cams.len()) - 1 };
    let coords: Vec<[usize; 3]> =
        (0..nb[2]).flat_map(|k| (0..nb[1]).flat_map(move |j| (0..nb[0]).map(move |i| [i, j, k]))).collect();
    let results: Vec<(Option<Block>, CarveStats)> = coords
        .par_iter()
        .map(|&coord| {
            let base = [coord[0] * b, coord[1] * b, coord[2] * b];
            let mut d = Descent { cams, cfg, grid, cubes: Vec::new(), cells: 0, tests: 0 };
            let class = d.cell(base, 0, 0, 0, b, all, 0, 0, 0);
            let mut stats = CarveStats { cells_tested: d.cells, camera_tests: d.tests, ..CarveStats::default() };
            if class == Class::Inside {
                stats.inside_blocks = 1;
            }
            if d.cubes.is_empty() {
                return (None, stats);
            }
            let mut cubes = d.cubes;
            cubes.sort_unstable();
            let p = b + 1;
            let mut corners = vec![f32::NAN; p * p * p];
            for &c in &cubes {
                let c = c as usize;
                let (x, y, z) = (c % b, (c / b) % b, c / (b * b));
                for o in 0..8 {
                    let (cx, cy, cz) = (x + (o & 1), y + ((o >> 1) & 1), z + ((o >> 2) & 1));
                    let li = cx + p * (cy + p * cz);
                    if corners[li].is_nan() {
                        corners[li] = field_at(cams, cfg, &grid.point(base[0] + cx, base[1] + cy, base[2] + cz));
                        stats.field_evaluations += 1;
                    }
                }
            }
            stats.surface_cubes = cubes.len() as u64;
            (Some(Block { coord, cubes, corners }), stats)
        })
        .collect();
    let mut stats = CarveStats::default();
    let mut blocks = Vec::new();
    let mut block_index = vec![usize::MAX; nb[0] * nb[1] * nb[2]];
    for (blk, s) in results {
        stats.cells_tested += s.cells_tested;
        stats.camera_tests += s.camera_tests;
        stats.surface_cubes += s.surface_cubes;
        stats.field_evaluations += s.field_evaluations;
        stats.inside_blocks += s.inside_blocks;
        if let Some(blk) = blk {
            let c = blk.coord;
            block_index[c[0] + nb[0] * (c[1] + nb[1] * c[2])] = blocks.len();
            blocks.push(blk);
        }
    }
    CarvedField { grid, blocks, block_index, stats }
}

/// The field on every grid point of the volume (`x + nx (y + ny z)` over
/// [`Grid::points`]) as a plain dense carving computes it: every point's
/// occupancy (stopping at the `k + 1`-th camera that sees it outside), then
/// the exact field at the points next to a change of occupancy. Values have
/// the surface extraction's sign, negative inside: `-F` where exact, `-1` or
/// `+1` elsewhere.
pub fn dense_field(cams: &[HullCamera], cfg: &CarveConfig) -> (Grid, Vec<f32>) {
    let grid = Grid::new(cfg);
    let [px, py, pz] = grid.points();
    let inside: Vec<bool> = (0..px * py * pz)
        .into_par_iter()
        .with_min_len(4096)
        .map(|i| {
            let (x, y, z) = (i % px, (i / px) % py, i / (px * py));
            inside_at(cams, cfg, &grid.point(x, y, z))
        })
        .collect();
    // A point needs its exact value when a cube it is a corner of changes occupancy.
    let at = |x: usize, y: usize, z: usize| inside[x + px * (y + py * z)];
    let needs = |x: usize, y: usize, z: usize| -> bool {
        let me = at(x, y, z);
        for dz in [-1i64, 0, 1] {
            for dy in [-1i64, 0, 1] {
                for dx in [-1i64, 0, 1] {
                    let (a, b, c) = (x as i64 + dx, y as i64 + dy, z as i64 + dz);
                    if a < 0 || b < 0 || c < 0 || a >= px as i64 || b >= py as i64 || c >= pz as i64 {
                        continue;
                    }
                    if at(a as usize, b as usize, c as usize) != me {
                        return true;
                    }
                }
            }
        }
        false
    };
    let values: Vec<f32> = (0..px * py * pz)
        .into_par_iter()
        .with_min_len(4096)
        .map(|i| {
            let (x, y, z) = (i % px, (i / px) % py, i / (px * py));
            if needs(x, y, z) {
                -field_at(cams, cfg, &grid.point(x, y, z))
            } else if inside[i] {
                -1.0
            } else {
                1.0
            }
        })
        .collect();
    (grid, values)
}

/// The exact mask of a sphere in a camera (pixels whose ray meets it), for
/// examples and tests.
pub fn sphere_mask(model: &CameraModel, centre: &Point3<f64>, radius: f64) -> Mask {
    let (w, h) = (model.intrinsics.width as usize, model.intrinsics.height as usize);
    let mut m = Mask::new(w, h);
    let o = model.pose.center();
    let rinv = model.pose.rotation.inverse();
    for y in 0..h {
        for x in 0..w {
            let (xn, yn) = model.pixel_to_normalized(x as f64, y as f64);
            let d = (rinv * Vector3::new(xn, yn, 1.0)).normalize();
            let oc = o - centre;
            let b = oc.dot(&d);
            let c = oc.norm_squared() - radius * radius;
            if b * b - c >= 0.0 && -b > 0.0 {
                m.set(x, y, true);
            }
        }
    }
    m
}
