//! Undistortion maps on a coarse grid, evaluated on the fly.
//!
//! A [`PlaneMap`] holds, for one image plane, the source position of every
//! `step`-th output pixel (grid nodes, 16 fractional bits). The remap kernels
//! interpolate the nodes bilinearly: once per output row between two grid
//! rows, then linearly along the row. The exact per-pixel coordinates the
//! kernels use are what [`PlaneMap::row_coords`] returns, so a full-resolution
//! map for a reference (OpenCV's `remap`) can be produced from the same
//! numbers. The map is a few kilobytes instead of the 8 MB of a per-pixel
//! 1080p map, so remapping reads only the source and writes only the output.
//!
//! The output plane and the source plane may sample the luma grid
//! differently ([`PlaneMap::build_between`]): a 4:2:0 output chroma plane
//! remapped from a 4:2:2 source chroma plane has its samples centred in 2x2
//! luma blocks while the source's are centred in 2x1 blocks, so without
//! distortion output chroma row `j` reads source chroma rows `2j` and `2j + 1`
//! half and half (a 2-tap box filter, the decimation the bilinear kernel
//! gives for free).
//!
//! Invariants: `step` is a power of two; the grid covers the output with one
//! node beyond its last pixel in each direction; node coordinates are clamped
//! to `[-COORD_LIMIT, COORD_LIMIT]` px so that fixed-point arithmetic cannot
//! overflow.
//!
//! ```
//! use gaitrig_core::camera::{Distortion, Intrinsics};
//! use gaitrig_capture::undistort::map::{PlaneMap, PlaneGeometry};
//! let k = Intrinsics::from_hfov(64, 48, 70.0);
//! let m = PlaneMap::build(&k, &Distortion::default(), &k.matrix(), PlaneGeometry::LUMA, 64, 48, 8);
//! let mut xs = vec![0i32; 64];
//! let mut ys = vec![0i32; 64];
//! m.row_coords(10, &mut xs, &mut ys);
//! // Without distortion and with the same camera matrix, the map is the identity.
//! assert!((xs[5] as f64 / 65536.0 - 5.0).abs() < 1e-3);
//! assert!((ys[5] as f64 / 65536.0 - 10.0).abs() < 1e-3);
//! ```

use nalgebra::{Matrix3, Vector3};

use gaitrig_core::camera::{Distortion, Intrinsics};

/// Fractional bits of node and pixel coordinates.
pub const FRAC_BITS: u32 = 16;
/// Largest magnitude of a source coordinate, px.
pub const COORD_LIMIT: f64 = 16384.0;

/// How a plane samples the luma grid (JPEG siting: chroma samples centred in
/// their block of luma samples).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct PlaneGeometry {
    /// Horizontal subsampling factor (1 or 2).
    pub sub_x: u32,
    /// Vertical subsampling factor (1 or 2).
    pub sub_y: u32,
}

impl PlaneGeometry {
    /// A full-resolution plane.
    pub const LUMA: PlaneGeometry = PlaneGeometry { sub_x: 1, sub_y: 1 };

    /// Luma position of the centre of plane sample `i` along one axis.
    #[inline]
    fn to_luma(i: f64, sub: u32) -> f64 {
        i * sub as f64 + (sub as f64 - 1.0) / 2.0
    }

    #[inline]
    fn from_luma(l: f64, sub: u32) -> f64 {
        (l - (sub as f64 - 1.0) / 2.0) / sub as f64
    }
}

/// A coarse undistortion map of one plane; see the module docs.
#[derive(Debug, Clone, PartialEq)]
pub struct PlaneMap {
    /// Output plane width, samples.
    pub out_width: usize,
    /// Output plane height, samples.
    pub out_height: usize,
    /// Grid step, output samples (a power of two).
    pub step: usize,
    shift: u32,
    grid_w: usize,
    grid_h: usize,
    /// Node source coordinates (x, y), 16 fractional bits, row-major.
    nodes: Vec<(i32, i32)>,
    /// Every vertical node difference is below [`SMALL_STEP`] (and the step
    /// at most 16): node rows can be interpolated in 32 bits.
    small_steps: bool,
}

impl PlaneMap {
    /// Builds the map of one plane: output pixel -> ray through `new_k` ->
    /// distortion -> source pixel through `k`. `out_width`/`out_height` are
    /// the plane's sizes; `step` is rounded up to a power of two (at least 2).
    /// Source and output plane sample the luma grid alike (`geom`).
    pub fn build(
        k: &Intrinsics,
        d: &Distortion,
        new_k: &Matrix3<f64>,
        geom: PlaneGeometry,
        out_width: usize,
        out_height: usize,
        step: usize,
    ) -> PlaneMap {
        PlaneMap::build_between(k, d, new_k, geom, geom, out_width, out_height, step)
    }

    /// [`PlaneMap::build`] for a source plane of geometry `src` and an
    /// output plane of geometry `out` (e.g. 4:2:2 source chroma, 4:2:0
    /// output chroma); `out_width`/`out_height` are the output plane's sizes.
    #[allow(clippy::too_many_arguments)]
    pub fn build_between(
        k: &Intrinsics,
        d: &Distortion,
        new_k: &Matrix3<f64>,
        src: PlaneGeometry,
        out: PlaneGeometry,
        out_width: usize,
        out_height: usize,
        step: usize,
    ) -> PlaneMap {
        let step = step.max(2).next_power_of_two();
        let shift = step.trailing_zeros();
        let grid_w = out_width.div_ceil(step) + 1;
        let grid_h = out_height.div_ceil(step) + 1;
        let inv = new_k.try_inverse().unwrap_or_else(Matrix3::identity);
        let mut nodes = Vec::with_capacity(grid_w * grid_h);
        let scale = (1u64 << FRAC_BITS) as f64;
        for gy in 0..grid_h {
            for gx in 0..grid_w {
                let u = PlaneGeometry::to_luma((gx * step) as f64, out.sub_x);
                let v = PlaneGeometry::to_luma((gy * step) as f64, out.sub_y);
                let r = inv * Vector3::new(u, v, 1.0);
                let (sx, sy) = if r.z.abs() < 1e-12 {
                    (COORD_LIMIT, COORD_LIMIT)
                } else {
                    let (xd, yd) = d.distort(r.x / r.z, r.y / r.z);
                    (k.fx * xd + k.cx, k.fy * yd + k.cy)
                };
                let px = PlaneGeometry::from_luma(sx, src.sub_x);
                let py = PlaneGeometry::from_luma(sy, src.sub_y);
                let clamp = |c: f64| {
                    if c.is_finite() { c.clamp(-COORD_LIMIT, COORD_LIMIT) } else { COORD_LIMIT }
                };
                nodes.push(((clamp(px) * scale).round() as i32, (clamp(py) * scale).round() as i32));
            }
        }
        let small_steps = shift <= 4
            && nodes.iter().zip(nodes.iter().skip(grid_w)).all(|(p, q)| {
                (q.0 as i64 - p.0 as i64).abs() < SMALL_STEP && (q.1 as i64 - p.1 as i64).abs() < SMALL_STEP
            });
        PlaneMap { out_width, out_height, step, shift, grid_w, grid_h, nodes, small_steps }
    }

    /// Builds with the coarsest step (16, 8 or 4) whose interpolation error,
    /// checked at every grid cell centre, is at most `max_error_px`; strong
    /// lenses get finer grids.
    pub fn build_adaptive(
        k: &Intrinsics,
        d: &Distortion,
        new_k: &Matrix3<f64>,
        geom: PlaneGeometry,
        out_width: usize,
        out_height: usize,
        max_error_px: f64,
    ) -> PlaneMap {
        PlaneMap::build_adaptive_between(k, d, new_k, geom, geom, out_width, out_height, max_error_px)
    }

    /// [`PlaneMap::build_adaptive`] between a source plane of geometry `src`
    /// and an output plane of geometry `out` (see [`PlaneMap::build_between`]).
    #[allow(clippy::too_many_arguments)]
    pub fn build_adaptive_between(
        k: &Intrinsics,
        d: &Distortion,
        new_k: &Matrix3<f64>,
        src: PlaneGeometry,
        out: PlaneGeometry,
        out_width: usize,
        out_height: usize,
        max_error_px: f64,
    ) -> PlaneMap {
        let mut step = 16;
        loop {
            let m = PlaneMap::build_between(k, d, new_k, src, out, out_width, out_height, step);
            if step <= 4 || m.max_error_between(k, d, new_k, src, out) <= max_error_px {
                return m;
            }
            step /= 2;
        }
    }

    /// Largest difference between the interpolated and the exact source
    /// position at the grid cell centres (where bilinear interpolation errs
    /// most), px.
    pub fn max_error(&self, k: &Intrinsics, d: &Distortion, new_k: &Matrix3<f64>, geom: PlaneGeometry) -> f64 {
        self.max_error_between(k, d, new_k, geom, geom)
    }

    /// [`PlaneMap::max_error`] of a map built between geometries `src` and `out`.
    pub fn max_error_between(
        &self,
        k: &Intrinsics,
        d: &Distortion,
        new_k: &Matrix3<f64>,
        src: PlaneGeometry,
        out: PlaneGeometry,
    ) -> f64 {
        let mut xs = vec![0i32; self.out_width];
        let mut ys = vec![0i32; self.out_width];
        let s = (1u64 << FRAC_BITS) as f64;
        let half = self.step / 2;
        let mut worst: f64 = 0.0;
        let mut y = half.min(self.out_height.saturating_sub(1));
        while y < self.out_height {
            self.row_coords(y, &mut xs, &mut ys);
            let mut x = half.min(self.out_width.saturating_sub(1));
            while x < self.out_width {
                let (ex, ey) = exact_source_between(k, d, new_k, src, out, x as f64, y as f64);
                // Only positions that see the source image matter.
                if ex > -1.0 && ey > -1.0 && ex < self.out_width as f64 * 4.0 && ey < self.out_height as f64 * 4.0 {
                    worst = worst.max((xs[x] as f64 / s - ex).abs()).max((ys[x] as f64 / s - ey).abs());
                }
                x += self.step;
            }
            y += self.step;
        }
        worst
    }

    /// Number of grid nodes per row.
    pub fn grid_width(&self) -> usize {
        self.grid_w
    }

    /// The interpolated node row for output row `y`: `(x, y)` of each grid
    /// column, written into `row` (length [`PlaneMap::grid_width`]).
    pub fn node_row(&self, y: usize, row: &mut [(i32, i32)]) {
        let gy = (y >> self.shift).min(self.grid_h.saturating_sub(2));
        let r = (y - (gy << self.shift)) as i64;
        let a = &self.nodes[gy * self.grid_w..(gy + 1) * self.grid_w];
        let b = &self.nodes[(gy + 1).min(self.grid_h - 1) * self.grid_w..][..self.grid_w];
        #[cfg(target_arch = "x86_64")]
        if self.small_steps && node_avx2() {
            // SAFETY: AVX2 is present (checked).
            unsafe { node_row_i32(a, b, r as i32, self.shift, row) };
            return;
        }
        for ((o, p), q) in row.iter_mut().zip(a).zip(b) {
            let x = p.0 as i64 + (((q.0 as i64 - p.0 as i64) * r) >> self.shift);
            let y = p.1 as i64 + (((q.1 as i64 - p.1 as i64) * r) >> self.shift);
            *o = (x as i32, y as i32);
        }
    }

    /// The exact per-pixel source coordinates (16 fractional bits) the
    /// kernels use for output row `y`; `xs` and `ys` have `out_width` entries.
    pub fn row_coords(&self, y: usize, xs: &mut [i32], ys: &mut [i32]) {
        let mut row = vec![(0, 0); self.grid_w];
        self.node_row(y, &mut row);
        for x in 0..self.out_width.min(xs.len()).min(ys.len()) {
            let k = x >> self.shift;
            let i = (x - (k << self.shift)) as i32;
            let (x0, y0) = row[k];
            let (x1, y1) = row[k + 1];
            let dx = (x1 - x0) >> self.shift;
            let dy = (y1 - y0) >> self.shift;
            xs[x] = x0 + i * dx;
            ys[x] = y0 + i * dy;
        }
    }

    /// The map at full resolution in pixels, as OpenCV's `remap` takes it
    /// (`CV_32FC1` x and y maps, row-major); for references and tests.
    pub fn to_float_maps(&self) -> (Vec<f32>, Vec<f32>) {
        let n = self.out_width * self.out_height;
        let (mut mx, mut my) = (Vec::with_capacity(n), Vec::with_capacity(n));
        let mut xs = vec![0i32; self.out_width];
        let mut ys = vec![0i32; self.out_width];
        let scale = 1.0 / (1u64 << FRAC_BITS) as f64;
        for y in 0..self.out_height {
            self.row_coords(y, &mut xs, &mut ys);
            mx.extend(xs.iter().map(|&v| (v as f64 * scale) as f32));
            my.extend(ys.iter().map(|&v| (v as f64 * scale) as f32));
        }
        (mx, my)
    }
}

#[cfg(target_arch = "x86_64")]
fn node_avx2() -> bool {
    static ON: std::sync::OnceLock<bool> = std::sync::OnceLock::new();
    *ON.get_or_init(|| std::arch::is_x86_feature_detected!("avx2"))
}

/// [`PlaneMap::node_row`] in 32-bit arithmetic, which the compiler
/// vectorizes: exact when every vertical node difference is below
/// [`SMALL_STEP`] (then `(q - p) * r` cannot overflow for `r < 2^shift <= 16`).
///
/// # Safety
/// The CPU must support AVX2.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn node_row_i32(a: &[(i32, i32)], b: &[(i32, i32)], r: i32, shift: u32, row: &mut [(i32, i32)]) {
    for ((o, p), q) in row.iter_mut().zip(a).zip(b) {
        let x = p.0 + (((q.0 - p.0) * r) >> shift);
        let y = p.1 + (((q.1 - p.1) * r) >> shift);
        *o = (x, y);
    }
}

/// Largest vertical node difference for the 32-bit node interpolation (2^27,
/// 2048 px in 16.16 fixed point).
const SMALL_STEP: i64 = 1 << 27;

/// The exact source position of output pixel `(u, v)` of a plane (no grid),
/// for accuracy checks.
pub fn exact_source(
    k: &Intrinsics,
    d: &Distortion,
    new_k: &Matrix3<f64>,
    geom: PlaneGeometry,
    u: f64,
    v: f64,
) -> (f64, f64) {
    exact_source_between(k, d, new_k, geom, geom, u, v)
}

/// [`exact_source`] for output pixel `(u, v)` of a plane of geometry `out`
/// reading a source plane of geometry `src`.
pub fn exact_source_between(
    k: &Intrinsics,
    d: &Distortion,
    new_k: &Matrix3<f64>,
    src: PlaneGeometry,
    out: PlaneGeometry,
    u: f64,
    v: f64,
) -> (f64, f64) {
    let inv = new_k.try_inverse().unwrap_or_else(Matrix3::identity);
    let r = inv * Vector3::new(PlaneGeometry::to_luma(u, out.sub_x), PlaneGeometry::to_luma(v, out.sub_y), 1.0);
    let (xd, yd) = d.distort(r.x / r.z, r.y / r.z);
    (PlaneGeometry::from_luma(k.fx * xd + k.cx, src.sub_x), PlaneGeometry::from_luma(k.fy * yd + k.cy, src.sub_y))
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn lens() -> (Intrinsics, Distortion) {
        (Intrinsics::from_hfov(1920, 1080, 78.0), Distortion { k1: -0.13, k2: 0.035, p1: 0.0003, p2: 0.0004, k3: 0.0 })
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(64))]
        #[test]
        fn grid_interpolation_is_within_a_fiftieth_of_a_pixel(u in 0usize..1920, v in 0usize..1080) {
            let (k, d) = lens();
            let c422 = PlaneGeometry { sub_x: 2, sub_y: 1 };
            let c420 = PlaneGeometry { sub_x: 2, sub_y: 2 };
            // (source, output, step): luma, 4:2:2 chroma, and 4:2:2 source chroma to
            // 4:2:0 output chroma (whose step 8 spans 16 luma rows, as the others').
            for (src, out, step) in [(PlaneGeometry::LUMA, PlaneGeometry::LUMA, 16), (c422, c422, 16), (c422, c420, 8)] {
                let (w, h) = (1920 / out.sub_x as usize, 1080 / out.sub_y as usize);
                let m = PlaneMap::build_between(&k, &d, &k.matrix(), src, out, w, h, step);
                let (u, v) = (u / out.sub_x as usize, v / out.sub_y as usize);
                let mut xs = vec![0; w];
                let mut ys = vec![0; w];
                m.row_coords(v, &mut xs, &mut ys);
                let (ex, ey) = exact_source_between(&k, &d, &k.matrix(), src, out, u as f64, v as f64);
                let s = 65536.0;
                prop_assert!((xs[u] as f64 / s - ex).abs() < 0.02, "x {} vs {}", xs[u] as f64 / s, ex);
                prop_assert!((ys[u] as f64 / s - ey).abs() < 0.02, "y {} vs {}", ys[u] as f64 / s, ey);
            }
        }
    }

    #[test]
    fn chroma_420_from_422_reads_between_two_source_rows() {
        // No lens: output 4:2:0 chroma sample (i, j) sits at luma (2i + 0.5, 2j + 0.5),
        // which is 4:2:2 source chroma (i, 2j + 0.5): a 2-tap vertical box.
        let k = Intrinsics::from_hfov(64, 32, 70.0);
        let (src, out) = (PlaneGeometry { sub_x: 2, sub_y: 1 }, PlaneGeometry { sub_x: 2, sub_y: 2 });
        let m = PlaneMap::build_between(&k, &Distortion::default(), &k.matrix(), src, out, 32, 16, 8);
        let (mut xs, mut ys) = (vec![0i32; 32], vec![0i32; 32]);
        for j in 0..16 {
            m.row_coords(j, &mut xs, &mut ys);
            for (i, (&x, &y)) in xs.iter().zip(&ys).enumerate() {
                assert!((x as f64 / 65536.0 - i as f64).abs() < 1e-3, "x of ({i}, {j})");
                assert!((y as f64 / 65536.0 - (2 * j) as f64 - 0.5).abs() < 1e-3, "y of ({i}, {j})");
            }
        }
        // The same geometry on both sides is the plain build.
        let a = PlaneMap::build_between(&k, &Distortion::default(), &k.matrix(), src, src, 32, 32, 8);
        assert_eq!(a, PlaneMap::build(&k, &Distortion::default(), &k.matrix(), src, 32, 32, 8));
    }
}
