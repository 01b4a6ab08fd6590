//! Bilinear remap kernels: a [`SrcPlane`] (a decoded plane with a constant
//! border around it) through a [`PlaneMap`] into an output plane.
//!
//! Arithmetic: source positions are rounded to 1/32 px (as OpenCV's
//! fixed-point maps, `INTER_BITS` = 5) and clamped to one pixel outside the
//! image, where the border holds the border value; so pixels that map
//! outside get the border value and pixels within one pixel of the edge blend
//! with it, as OpenCV's `BORDER_CONSTANT`. Each pixel is
//! `h0 = a*(32-fx) + b*fx`, `h1 = c*(32-fx) + d*fx` (exact),
//! `v = h0 + (((h1 - h0) * (fy << 10) + 2^14) >> 15)` (the rounding of the
//! x86 `pmulhrsw`), `out = (v + 16) >> 5`. The scalar, AVX2 and AVX-512
//! kernels give bit-identical output.
//!
//! The AVX-512 kernel (AVX-512 BW + VBMI: Ice Lake and later Xeons, Zen 4)
//! uses no gathers: for 64 output pixels it loads 128 source bytes of each
//! source row a half group (32 pixels) touches and picks the pixel pairs
//! with one byte permute (`vpermi2b`) per row and half, selecting rows per
//! lane with masks. Per row it first sets up every grid segment's start
//! and step 16 segments at a time; per group it computes positions with
//! `madd_epi16` (steps packed in 16-bit pairs, exact below 128 px a pixel)
//! and finds the footprint from the ends of each 8-pixel run, where a
//! position that is linear in the pixel index has its extremes. Groups
//! whose footprint is too wide (more than 126 columns or 9 rows, which only
//! extreme lenses produce) take the scalar path. It runs maps of grid step
//! 16 or 8 (what [`PlaneMap::build_adaptive`] picks for ordinary lenses;
//! step 8 is also the 4:2:0 chroma maps); other steps take the AVX2 kernel.
//!
//! ```
//! use gaitrig_core::camera::{Distortion, Intrinsics};
//! use gaitrig_capture::undistort::map::{PlaneGeometry, PlaneMap};
//! use gaitrig_capture::undistort::remap::{remap_plane, SrcPlane};
//! let k = Intrinsics::from_hfov(32, 16, 60.0);
//! let map = PlaneMap::build(&k, &Distortion::default(), &k.matrix(), PlaneGeometry::LUMA, 32, 16, 8);
//! let mut src = SrcPlane::new(32, 16, 0);
//! let pixels: Vec<u8> = (0..32 * 16).map(|i| (i % 251) as u8).collect();
//! src.fill_from(&pixels, 32);
//! let mut out = vec![0u8; 32 * 16];
//! remap_plane(&map, &src, &mut out, 32).unwrap();
//! assert_eq!(out, pixels); // identity map
//! ```

use super::UndistortError;
use super::map::{FRAC_BITS, PlaneMap};
use super::ring::RingMap;

/// Border columns left of the image.
pub const PAD_LEFT: usize = 1;
/// Border rows above the image.
pub const PAD_TOP: usize = 1;
/// Columns right of the image a kernel may read: the AVX2 kernel reads 4
/// bytes at a time, the AVX-512 kernel 128 from the group's leftmost column.
pub const PAD_RIGHT: usize = 132;
/// Border columns right of the image that hold the border value (the
/// kernels give any column beyond these a zero weight).
pub const BORDER_RIGHT: usize = 4;
/// Border rows below the image.
pub const PAD_BOTTOM: usize = 2;

/// Storage of a [`SrcPlane`]: a heap buffer, or a [`RingMap`] whose rows
/// repeat every `ring_rows` rows (see [`super::ring`]).
#[derive(Debug)]
enum PlaneBuf {
    Heap(Vec<u8>),
    Ring(RingMap),
}

impl std::ops::Deref for PlaneBuf {
    type Target = [u8];
    fn deref(&self) -> &[u8] {
        match self {
            PlaneBuf::Heap(v) => v,
            // SAFETY: the whole range is mapped read-write; reads through this
            // slice happen while nothing writes (see the ring's docs).
            PlaneBuf::Ring(r) => unsafe { std::slice::from_raw_parts(r.as_ptr(), r.len()) },
        }
    }
}

/// One decoded source plane with a constant border; see the module docs.
#[derive(Debug)]
pub struct SrcPlane {
    buf: PlaneBuf,
    /// Width, samples.
    pub width: usize,
    /// Height, samples.
    pub height: usize,
    /// Row stride of the buffer, bytes.
    pub stride: usize,
    /// The border value.
    pub border: u8,
    /// Padded rows of memory: `height + PAD_TOP + PAD_BOTTOM` for a whole
    /// plane, fewer for a ring.
    ring_rows: usize,
}

impl SrcPlane {
    fn stride_for(width: usize) -> usize {
        (width + PAD_LEFT + PAD_RIGHT).next_multiple_of(64)
    }

    /// A plane of `width` x `height` filled with `border`.
    pub fn new(width: usize, height: usize, border: u8) -> SrcPlane {
        let stride = SrcPlane::stride_for(width);
        let rows = height + PAD_TOP + PAD_BOTTOM;
        SrcPlane {
            buf: PlaneBuf::Heap(vec![border; stride * rows + 64]),
            width,
            height,
            stride,
            border,
            ring_rows: rows,
        }
    }

    /// A plane backed by a ring of at least `ring_rows` padded rows (rounded
    /// up so that the ring is whole pages), for filling band by band; a
    /// whole plane ([`SrcPlane::new`]) when the ring would not be smaller or
    /// cannot be mapped.
    pub fn ring(width: usize, height: usize, border: u8, ring_rows: usize) -> SrcPlane {
        let stride = SrcPlane::stride_for(width);
        let rows = height + PAD_TOP + PAD_BOTTOM;
        let page = super::ring::page_size();
        // Rows per page-aligned unit: stride * unit is a multiple of the page.
        let unit = page / gcd(page, stride);
        let ring = ring_rows.max(1).next_multiple_of(unit);
        // One copy more than the plane needs covers the kernels' reads past the last row.
        let copies = rows.div_ceil(ring) + 1;
        if ring >= rows || copies < 3 {
            return SrcPlane::new(width, height, border);
        }
        match RingMap::new(ring * stride, copies) {
            Ok(map) => {
                // SAFETY: the first copy is `ring * stride` writable bytes.
                unsafe { std::ptr::write_bytes(map.as_ptr(), border, ring * stride) };
                SrcPlane { buf: PlaneBuf::Ring(map), width, height, stride, border, ring_rows: ring }
            }
            Err(e) => {
                tracing::debug!("undistortion falls back to whole-plane buffers: {e}");
                SrcPlane::new(width, height, border)
            }
        }
    }

    /// Padded rows of memory behind the plane (see [`SrcPlane::ring`]).
    pub fn ring_rows(&self) -> usize {
        self.ring_rows
    }

    /// Whether rows repeat (a ring).
    pub fn is_ring(&self) -> bool {
        matches!(self.buf, PlaneBuf::Ring(_))
    }

    /// Offset of sample (0, 0) in the buffer.
    #[inline]
    pub fn origin(&self) -> usize {
        self.stride * PAD_TOP + PAD_LEFT
    }

    fn base_mut(&mut self) -> *mut u8 {
        match &mut self.buf {
            PlaneBuf::Heap(v) => v.as_mut_ptr(),
            PlaneBuf::Ring(r) => r.as_ptr(),
        }
    }

    /// Pointer to sample 0 of padded row `p` (image row `p - PAD_TOP`), for a
    /// decoder to write `stride - PAD_LEFT` bytes at; `None` past the last
    /// image row.
    pub fn row_ptr(&mut self, p: usize) -> Option<*mut u8> {
        if p < PAD_TOP || p >= self.height + PAD_TOP {
            return None;
        }
        let off = p * self.stride + PAD_LEFT;
        // SAFETY: padded row p < height + PAD_TOP lies inside the buffer (or the ring's virtual range).
        Some(unsafe { self.base_mut().add(off) })
    }

    /// Sets the top border row to the border value (before a frame is
    /// decoded into a ring, whose first row held image data).
    pub fn reset_top(&mut self) {
        let (s, b) = (self.stride, self.border);
        // SAFETY: padded row 0 is `stride` bytes inside the buffer.
        unsafe { std::ptr::write_bytes(self.base_mut(), b, s) };
    }

    /// Restores the right border of the padded rows `rows` after a decoder
    /// wrote past the image width.
    pub fn restore_right_border(&mut self, rows: std::ops::Range<usize>) {
        let (w, s, b) = (self.width, self.stride, self.border);
        let base = self.base_mut();
        for p in rows.start.max(PAD_TOP)..rows.end.min(self.height + PAD_TOP) {
            // SAFETY: the BORDER_RIGHT bytes after the image row lie inside its stride.
            unsafe { std::ptr::write_bytes(base.add(p * s + PAD_LEFT + w), b, BORDER_RIGHT) };
        }
    }

    /// Sets the rows below the image to the border value (after the last row
    /// was decoded into a ring).
    pub fn fill_bottom(&mut self) {
        let (s, b, h) = (self.stride, self.border, self.height);
        let base = self.base_mut();
        for p in h + PAD_TOP..h + PAD_TOP + PAD_BOTTOM {
            // SAFETY: the padded rows below the image lie inside the buffer.
            unsafe { std::ptr::write_bytes(base.add(p * s), b, s) };
        }
    }

    /// The image rows as a mutable slice starting at sample (0, 0), with
    /// [`SrcPlane::stride`] bytes per row (for a decoder to write into);
    /// `None` for a ring, whose rows repeat.
    pub fn image_mut(&mut self) -> Option<&mut [u8]> {
        let o = self.origin();
        match &mut self.buf {
            PlaneBuf::Heap(v) => Some(&mut v[o..]),
            PlaneBuf::Ring(_) => None,
        }
    }

    /// Sample `(x, y)` of the image.
    pub fn get(&self, x: usize, y: usize) -> u8 {
        self.buf[self.origin() + y * self.stride + x]
    }

    /// Copies an image with row stride `stride` in (whole planes only; a
    /// ring is left as it is).
    pub fn fill_from(&mut self, pixels: &[u8], stride: usize) {
        let (w, s, o, h) = (self.width, self.stride, self.origin(), self.height);
        let PlaneBuf::Heap(buf) = &mut self.buf else {
            return;
        };
        for y in 0..h {
            let Some(row) = pixels.get(y * stride..y * stride + w) else {
                break;
            };
            buf[o + y * s..o + y * s + w].copy_from_slice(row);
        }
    }

    /// Restores the border after a decoder wrote past the image width.
    pub fn restore_border(&mut self) {
        let rows = PAD_TOP..self.height + PAD_TOP;
        self.restore_right_border(rows);
        if let PlaneBuf::Heap(buf) = &mut self.buf {
            let bottom = (self.height + PAD_TOP) * self.stride;
            buf[bottom..].fill(self.border);
        }
    }
}

fn gcd(a: usize, b: usize) -> usize {
    if b == 0 { a } else { gcd(b, a % b) }
}

/// Which kernel runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Kernel {
    /// Portable Rust.
    Scalar,
    /// AVX2 gathers (x86_64 with AVX2 only).
    Avx2,
    /// AVX-512 BW + VBMI byte permutes (x86_64 only); rows with a grid step
    /// under 8 use the AVX2 kernel.
    Avx512,
}

impl Kernel {
    /// The fastest kernel this CPU runs.
    pub fn best() -> Kernel {
        #[cfg(target_arch = "x86_64")]
        {
            if avx512_available() {
                return Kernel::Avx512;
            }
            if std::arch::is_x86_feature_detected!("avx2") {
                return Kernel::Avx2;
            }
        }
        Kernel::Scalar
    }
}

#[cfg(target_arch = "x86_64")]
fn avx512_available() -> bool {
    std::arch::is_x86_feature_detected!("avx512f")
        && std::arch::is_x86_feature_detected!("avx512bw")
        && std::arch::is_x86_feature_detected!("avx512vbmi")
        && std::arch::is_x86_feature_detected!("avx2")
}

/// Remaps `src` through `map` into `out` (row stride `out_stride`) with the
/// fastest kernel.
pub fn remap_plane(map: &PlaneMap, src: &SrcPlane, out: &mut [u8], out_stride: usize) -> Result<(), UndistortError> {
    remap_plane_with(Kernel::best(), map, src, out, out_stride)
}

/// Per-row buffers of the kernels, reusable across calls with maps of the
/// same grid width (they grow otherwise).
#[derive(Debug)]
pub struct RemapScratch {
    row: Vec<(i32, i32)>,
    #[cfg(target_arch = "x86_64")]
    avx: avx512::RowScratch,
}

impl RemapScratch {
    /// Buffers for `map`.
    pub fn new(map: &PlaneMap) -> RemapScratch {
        RemapScratch {
            row: vec![(0, 0); map.grid_width()],
            #[cfg(target_arch = "x86_64")]
            avx: avx512::RowScratch::new(map.grid_width()),
        }
    }

    fn fit(&mut self, map: &PlaneMap) {
        if self.row.len() != map.grid_width() {
            *self = RemapScratch::new(map);
        }
    }
}

fn check_out(
    map: &PlaneMap,
    out: &[u8],
    out_stride: usize,
    rows: &std::ops::Range<usize>,
) -> Result<(), UndistortError> {
    let w = map.out_width;
    let need = if rows.end == 0 { 0 } else { out_stride * (rows.end - 1) + w };
    if out.len() < need || out_stride < w {
        return Err(UndistortError::OutputTooSmall { needed: need, got: out.len() });
    }
    Ok(())
}

/// Remaps with a chosen kernel; a vector kernel the CPU lacks falls back to
/// the next one it has (AVX-512 to AVX2 to scalar).
pub fn remap_plane_with(
    kernel: Kernel,
    map: &PlaneMap,
    src: &SrcPlane,
    out: &mut [u8],
    out_stride: usize,
) -> Result<(), UndistortError> {
    remap_rows_with(kernel, map, src, out, out_stride, 0..map.out_height, &mut RemapScratch::new(map))
}

/// Remaps output rows `rows` only (`out` is the whole output plane, row `y`
/// at `y * out_stride`), with the fastest kernel; the result equals those
/// rows of [`remap_plane`].
pub fn remap_rows(
    map: &PlaneMap,
    src: &SrcPlane,
    out: &mut [u8],
    out_stride: usize,
    rows: std::ops::Range<usize>,
    scratch: &mut RemapScratch,
) -> Result<(), UndistortError> {
    remap_rows_with(Kernel::best(), map, src, out, out_stride, rows, scratch)
}

/// [`remap_rows`] with a chosen kernel (see [`remap_plane_with`]).
pub fn remap_rows_with(
    kernel: Kernel,
    map: &PlaneMap,
    src: &SrcPlane,
    out: &mut [u8],
    out_stride: usize,
    rows: std::ops::Range<usize>,
    scratch: &mut RemapScratch,
) -> Result<(), UndistortError> {
    let rows = rows.start..rows.end.min(map.out_height);
    check_out(map, out, out_stride, &rows)?;
    let w = map.out_width;
    scratch.fit(map);
    #[cfg(target_arch = "x86_64")]
    let has_avx512 = avx512_available();
    for y in rows {
        map.node_row(y, &mut scratch.row);
        let row = &scratch.row;
        let dst = &mut out[y * out_stride..y * out_stride + w];
        match kernel {
            #[cfg(target_arch = "x86_64")]
            Kernel::Avx512 if has_avx512 => {
                // SAFETY: AVX-512 F/BW/VBMI and AVX2 are present (checked above); see
                // `avx512::row` for the bounds argument.
                unsafe { avx512::row(map.step, row, &mut scratch.avx, [src], [dst]) }
            }
            #[cfg(target_arch = "x86_64")]
            Kernel::Avx2 | Kernel::Avx512 if std::arch::is_x86_feature_detected!("avx2") => {
                // SAFETY: AVX2 is present (checked above); see `row_avx2` for the bounds argument.
                unsafe { avx2::row_avx2(map.step, row, src, dst) }
            }
            _ => row_scalar(map.step, row, src, dst, 0),
        }
    }
    Ok(())
}

/// Remaps two planes of the same size through the same map (the U and V
/// planes) in one pass, sharing the position arithmetic; the output equals
/// two [`remap_plane`] calls.
pub fn remap_plane_pair(
    map: &PlaneMap,
    srcs: [&SrcPlane; 2],
    outs: [&mut [u8]; 2],
    out_stride: usize,
) -> Result<(), UndistortError> {
    remap_rows_pair(map, srcs, outs, out_stride, 0..map.out_height, &mut RemapScratch::new(map))
}

/// [`remap_plane_pair`] for output rows `rows` only (see [`remap_rows`]).
pub fn remap_rows_pair(
    map: &PlaneMap,
    srcs: [&SrcPlane; 2],
    outs: [&mut [u8]; 2],
    out_stride: usize,
    rows: std::ops::Range<usize>,
    scratch: &mut RemapScratch,
) -> Result<(), UndistortError> {
    let [out_a, out_b] = outs;
    let rows = rows.start..rows.end.min(map.out_height);
    check_out(map, out_a, out_stride, &rows)?;
    check_out(map, out_b, out_stride, &rows)?;
    let w = map.out_width;
    #[cfg(target_arch = "x86_64")]
    if Kernel::best() == Kernel::Avx512 && srcs[0].stride == srcs[1].stride {
        scratch.fit(map);
        for y in rows {
            map.node_row(y, &mut scratch.row);
            let da = &mut out_a[y * out_stride..y * out_stride + w];
            let db = &mut out_b[y * out_stride..y * out_stride + w];
            // SAFETY: Kernel::best() returned Avx512, so AVX-512 F/BW/VBMI and AVX2
            // are present; see `avx512::row` for the bounds argument.
            unsafe { avx512::row(map.step, &scratch.row, &mut scratch.avx, srcs, [da, db]) }
        }
        return Ok(());
    }
    remap_rows(map, srcs[0], out_a, out_stride, rows.clone(), scratch)?;
    remap_rows(map, srcs[1], out_b, out_stride, rows, scratch)
}

/// The padded source rows (`PAD_TOP` + image row) each output row of `map`
/// reads from a plane of `src_height` rows, as inclusive `(first, last)`:
/// exactly the rows the kernels touch (the rows of every pixel's bilinear
/// pair after clamping), so a plane filled band by band can be remapped
/// row by row as soon as its rows are in.
pub fn source_rows(map: &PlaneMap, src_height: usize) -> Vec<(usize, usize)> {
    let w = map.out_width;
    let (mut xs, mut ys) = (vec![0i32; w], vec![0i32; w]);
    let ymax = src_height as i32 * 32;
    (0..map.out_height)
        .map(|y| {
            map.row_coords(y, &mut xs, &mut ys);
            let (mut lo, mut hi) = (i32::MAX, i32::MIN);
            for &fy in &ys {
                let yi = ((fy + ROUND) >> SHIFT).clamp(-32, ymax) >> 5;
                lo = lo.min(yi);
                hi = hi.max(yi);
            }
            if w == 0 { (0, 0) } else { ((lo + PAD_TOP as i32) as usize, (hi + 1 + PAD_TOP as i32) as usize) }
        })
        .collect()
}

/// Fixed-point limits of a source plane: positions in 1/32 px clamped to
/// `[-32, 32 * width]` (one pixel into the border on each side).
#[inline]
fn limits(src: &SrcPlane) -> (i32, i32) {
    ((src.width as i32) * 32, (src.height as i32) * 32)
}

const ROUND: i32 = 1 << (FRAC_BITS - 6);
const SHIFT: u32 = FRAC_BITS - 5;

/// The vertical step of every kernel (see the module docs).
#[inline]
fn blend_rows(top: i32, bot: i32, fy: i32) -> u8 {
    let v = top + (((bot - top) * (fy << 10) + (1 << 14)) >> 15);
    ((v + 16) >> 5) as u8
}

/// Scalar kernel for one output row from pixel `from` on.
fn row_scalar(step: usize, nodes: &[(i32, i32)], src: &SrcPlane, dst: &mut [u8], from: usize) {
    let shift = step.trailing_zeros();
    let (xmax, ymax) = limits(src);
    let (s, o) = (src.stride, src.origin());
    let buf = &src.buf;
    for (x, out) in dst.iter_mut().enumerate().skip(from) {
        let k = x >> shift;
        let i = (x - (k << shift)) as i32;
        let (x0, y0) = nodes[k];
        let (x1, y1) = nodes[k + 1];
        let fxp = x0 + i * ((x1 - x0) >> shift);
        let fyp = y0 + i * ((y1 - y0) >> shift);
        let vx = ((fxp + ROUND) >> SHIFT).clamp(-32, xmax);
        let vy = ((fyp + ROUND) >> SHIFT).clamp(-32, ymax);
        let (xi, fx) = (vx >> 5, (vx & 31) as u32);
        let (yi, fy) = (vy >> 5, (vy & 31) as u32);
        let idx = (o as isize + yi as isize * s as isize + xi as isize) as usize;
        let (a, b) = (buf[idx] as u32, buf[idx + 1] as u32);
        let (c, d) = (buf[idx + s] as u32, buf[idx + s + 1] as u32);
        let top = (a * (32 - fx) + b * fx) as i32;
        let bot = (c * (32 - fx) + d * fx) as i32;
        *out = blend_rows(top, bot, fy as i32);
    }
}

#[cfg(target_arch = "x86_64")]
mod avx2 {
    use super::{ROUND, SHIFT, SrcPlane, limits, row_scalar};
    use std::arch::x86_64::*;

    /// AVX2 kernel for one output row: 8 pixels per iteration, two gathers
    /// (rows y and y+1, 4 bytes each) per 8 pixels.
    ///
    /// # Safety
    /// The CPU must support AVX2. Bounds: every position is clamped to
    /// `[-1, width] x [-1, height]`; the gathers read 4 bytes from
    /// `origin + y * stride + x`, i.e. at most `PAD_RIGHT` = 4 bytes right of
    /// column `width - 1`... `width + 3` and row `height`, all inside the
    /// padded buffer (`PAD_LEFT`, `PAD_TOP` = 1; `PAD_RIGHT` = 4; `PAD_BOTTOM` = 2;
    /// plus 64 spare bytes).
    #[target_feature(enable = "avx2")]
    pub(super) unsafe fn row_avx2(step: usize, nodes: &[(i32, i32)], src: &SrcPlane, dst: &mut [u8]) {
        let shift = step.trailing_zeros();
        let (xmax, ymax) = limits(src);
        let w = dst.len();
        let base = src.buf.as_ptr();
        let stride = src.stride as i32;
        let origin = src.origin() as i32;
        let lane = _mm256_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7);
        let round = _mm256_set1_epi32(ROUND);
        let lo = _mm256_set1_epi32(-32);
        let vxmax = _mm256_set1_epi32(xmax);
        let vymax = _mm256_set1_epi32(ymax);
        let m31 = _mm256_set1_epi32(31);
        let c32 = _mm256_set1_epi32(32);
        let c16 = _mm256_set1_epi32(16);
        let c4000 = _mm256_set1_epi32(1 << 14);
        let vstride = _mm256_set1_epi32(stride);
        let vorigin = _mm256_set1_epi32(origin);
        let pairs = _mm256_setr_epi8(
            0, -128, 1, -128, 4, -128, 5, -128, 8, -128, 9, -128, 12, -128, 13, -128, 0, -128, 1, -128, 4, -128, 5,
            -128, 8, -128, 9, -128, 12, -128, 13, -128,
        );
        let bytes = _mm256_setr_epi8(
            0, 4, 8, 12, -128, -128, -128, -128, -128, -128, -128, -128, -128, -128, -128, -128, 0, 4, 8, 12, -128,
            -128, -128, -128, -128, -128, -128, -128, -128, -128, -128, -128,
        );
        let gather_lo = _mm256_setr_epi32(0, 4, 0, 0, 0, 0, 0, 0);
        let mut x = 0usize;
        while x + 8 <= w {
            let k = x >> shift;
            let i0 = (x - (k << shift)) as i32;
            if i0 + 8 > (1 << shift) {
                break; // a group of 8 must stay inside one segment (step >= 8 keeps it so)
            }
            let (x0, y0) = nodes[k];
            let (x1, y1) = nodes[k + 1];
            let dx = (x1 - x0) >> shift;
            let dy = (y1 - y0) >> shift;
            let li = _mm256_add_epi32(lane, _mm256_set1_epi32(i0));
            let fxp = _mm256_add_epi32(_mm256_set1_epi32(x0), _mm256_mullo_epi32(li, _mm256_set1_epi32(dx)));
            let fyp = _mm256_add_epi32(_mm256_set1_epi32(y0), _mm256_mullo_epi32(li, _mm256_set1_epi32(dy)));
            let vx = _mm256_min_epi32(
                _mm256_max_epi32(_mm256_srai_epi32::<{ SHIFT as i32 }>(_mm256_add_epi32(fxp, round)), lo),
                vxmax,
            );
            let vy = _mm256_min_epi32(
                _mm256_max_epi32(_mm256_srai_epi32::<{ SHIFT as i32 }>(_mm256_add_epi32(fyp, round)), lo),
                vymax,
            );
            let xi = _mm256_srai_epi32::<5>(vx);
            let yi = _mm256_srai_epi32::<5>(vy);
            let fx = _mm256_and_si256(vx, m31);
            let fy = _mm256_and_si256(vy, m31);
            let off = _mm256_add_epi32(_mm256_add_epi32(_mm256_mullo_epi32(yi, vstride), xi), vorigin);
            // SAFETY: offsets are inside the padded buffer (see the function docs).
            let g0 = unsafe { _mm256_i32gather_epi32::<1>(base as *const i32, off) };
            let g1 = unsafe { _mm256_i32gather_epi32::<1>(base.add(src.stride) as *const i32, off) };
            let wx = _mm256_or_si256(_mm256_sub_epi32(c32, fx), _mm256_slli_epi32::<16>(fx));
            let top = _mm256_madd_epi16(_mm256_shuffle_epi8(g0, pairs), wx);
            let bot = _mm256_madd_epi16(_mm256_shuffle_epi8(g1, pairs), wx);
            // (bot - top) fits 16 bits and its upper half is its sign, fy << 10 has a
            // zero upper half: madd gives the exact 32-bit product.
            let prod = _mm256_madd_epi16(_mm256_sub_epi32(bot, top), _mm256_slli_epi32::<10>(fy));
            let v = _mm256_add_epi32(top, _mm256_srai_epi32::<15>(_mm256_add_epi32(prod, c4000)));
            let r = _mm256_srli_epi32::<5>(_mm256_add_epi32(v, c16));
            let packed = _mm256_permutevar8x32_epi32(_mm256_shuffle_epi8(r, bytes), gather_lo);
            let v = _mm256_castsi256_si128(packed);
            // SAFETY: x + 8 <= w = dst.len().
            unsafe { _mm_storel_epi64(dst.as_mut_ptr().add(x) as *mut __m128i, v) };
            x += 8;
        }
        row_scalar(1 << shift, nodes, src, dst, x);
    }
}

#[cfg(target_arch = "x86_64")]
mod avx512 {
    use super::{ROUND, SHIFT, SrcPlane, row_scalar};
    use std::arch::x86_64::*;

    /// Per-row scratch of the AVX-512 kernel: each grid segment's start
    /// position (rounding and the one-pixel pad folded in) and per-pixel step
    /// packed as [`pack_step`] gives it.
    #[derive(Debug)]
    pub(super) struct RowScratch {
        bx: Vec<i32>,
        by: Vec<i32>,
        dx: Vec<i32>,
        dy: Vec<i32>,
    }

    impl RowScratch {
        pub(super) fn new(grid_width: usize) -> RowScratch {
            let n = grid_width.max(1);
            RowScratch { bx: vec![0; n], by: vec![0; n], dx: vec![0; n], dy: vec![0; n] }
        }
    }

    /// Output byte order after `packus_epi32` then `packus_epi16` of four
    /// 16-lane vectors: `FIX[pixel]` is the byte holding `pixel`.
    const FIX: [u8; 64] = {
        let mut t = [0u8; 64];
        let mut p = 0;
        while p < 64 {
            let (j, b) = (p / 16, p % 16);
            let (h, s) = (b / 8, b % 8);
            let (z, e) = if s < 4 { (2 * h, 4 * j + s) } else { (2 * h + 1, 4 * j + s - 4) };
            t[z * 16 + e] = p as u8;
            p += 1;
        }
        t
    };

    /// Byte indices (into `xi[0]`, `xi[1]` as one 128-byte table) of the
    /// ends of each half block: lanes 0, 7, 8 and 15 of blocks 0-3, where
    /// lane `e` of block `q` sits at word `8 (e / 4) + 4 (q % 2) + e % 4` of
    /// vector `q / 2` (the order of `packus_epi32`). `ENDS_X` puts them in
    /// bytes 0-31, `ENDS_Y` in bytes 32-63.
    const fn ends(at: usize) -> [u8; 64] {
        let mut t = [0u8; 64];
        let lanes = [0usize, 7, 8, 15];
        let mut i = 0;
        while i < 16 {
            let (q, e) = (i / 4, lanes[i % 4]);
            let word = 8 * (e / 4) + 4 * (q % 2) + e % 4;
            let byte = 64 * (q / 2) + 2 * word;
            t[at + 2 * i] = byte as u8;
            t[at + 2 * i + 1] = byte as u8 + 1;
            i += 1;
        }
        t
    }
    const ENDS_X: [u8; 64] = ends(0);
    const ENDS_Y: [u8; 64] = ends(32);

    /// Lane `l` as the 16-bit pair `(l mod m, 256 (l mod m))` (the partner
    /// of [`pack_step`] in `madd_epi16`).
    const fn lane_pairs(m: i32) -> [i32; 16] {
        let mut t = [0i32; 16];
        let mut l = 0;
        while l < 16 {
            let i = l as i32 % m;
            t[l] = i | ((256 * i) << 16);
            l += 1;
        }
        t
    }
    /// Lane pairs of a 16-pixel block in one segment (step 16).
    const IOTA16: [i32; 16] = lane_pairs(16);
    /// Lane pairs of a block over two 8-pixel segments (step 8).
    const IOTA8: [i32; 16] = lane_pairs(8);

    /// Per-pixel steps the packed form holds: `|step| < 2^23`.
    const STEP_RANGE: std::ops::Range<i32> = -(1 << 23)..(1 << 23);

    /// A step `d` as the 16-bit pair `(d & 255, d >> 8)`, so that
    /// `madd_epi16((l, 256 l), pack_step(d)) = l * d` exactly for
    /// `d` in [`STEP_RANGE`] and `l < 128`.
    #[inline]
    fn pack_step(d: i32) -> i32 {
        (d & 255) | (d >> 8).wrapping_shl(16)
    }

    /// Each 128-bit lane's minimum (unsigned 16-bit) in its word 0.
    #[inline]
    #[target_feature(enable = "avx512f,avx512bw")]
    fn reduce_min(c: __m512i) -> __m512i {
        let c = _mm512_min_epu16(c, _mm512_shuffle_epi32::<0x4e>(c));
        let c = _mm512_min_epu16(c, _mm512_shuffle_epi32::<0xb1>(c));
        _mm512_min_epu16(c, _mm512_srli_epi32::<16>(c))
    }

    /// [`pack_step`] of each lane.
    #[inline]
    #[target_feature(enable = "avx512f")]
    fn pack_steps(d: __m512i) -> __m512i {
        _mm512_or_si512(_mm512_and_si512(d, _mm512_set1_epi32(255)), _mm512_slli_epi32::<16>(_mm512_srai_epi32::<8>(d)))
    }

    /// Start position (rounding and the one-pixel pad folded in) and packed
    /// per-pixel step ([`pack_step`]) of every grid segment of a row, into
    /// `sc`; whether every step lies in [`STEP_RANGE`] (a row with a larger
    /// one, over 128 px a pixel, must take another kernel). 16 segments at
    /// a time; the result equals the scalar tail's formula for each.
    ///
    /// # Safety
    /// The CPU must support AVX-512 F and BW; `sc` holds at least
    /// `nodes.len() - 1` entries.
    #[target_feature(enable = "avx512f,avx512bw,avx2")]
    unsafe fn segments(nodes: &[(i32, i32)], shift: u32, sc: &mut RowScratch) -> bool {
        let segs = nodes.len().saturating_sub(1);
        let base = ROUND + (32 << SHIFT);
        let count = _mm_cvtsi32_si128(shift as i32);
        let even = _mm512_setr_epi32(0, 2, 4, 6, 8, 10, 12, 14, 16, 18, 20, 22, 24, 26, 28, 30);
        let odd = _mm512_add_epi32(even, _mm512_set1_epi32(1));
        let vbase = _mm512_set1_epi32(base);
        let (mut lo, mut hi) = (_mm512_set1_epi32(i32::MAX), _mm512_set1_epi32(i32::MIN));
        let p = nodes.as_ptr() as *const i32;
        let mut k = 0;
        // Segments k .. k + 16 read nodes k ..= k + 16.
        while k + 16 <= segs {
            // SAFETY: nodes k .. k + 17 exist (k + 16 <= segs = nodes.len() - 1);
            // the scratch holds `segs` >= k + 16 entries.
            unsafe {
                let (a0, a1) =
                    (_mm512_loadu_si512(p.add(2 * k) as *const _), _mm512_loadu_si512(p.add(2 * k + 16) as *const _));
                let (b0, b1) = (
                    _mm512_loadu_si512(p.add(2 * k + 2) as *const _),
                    _mm512_loadu_si512(p.add(2 * k + 18) as *const _),
                );
                let (x0, y0) = (_mm512_permutex2var_epi32(a0, even, a1), _mm512_permutex2var_epi32(a0, odd, a1));
                let (x1, y1) = (_mm512_permutex2var_epi32(b0, even, b1), _mm512_permutex2var_epi32(b0, odd, b1));
                let dx = _mm512_sra_epi32(_mm512_sub_epi32(x1, x0), count);
                let dy = _mm512_sra_epi32(_mm512_sub_epi32(y1, y0), count);
                lo = _mm512_min_epi32(lo, _mm512_min_epi32(dx, dy));
                hi = _mm512_max_epi32(hi, _mm512_max_epi32(dx, dy));
                _mm512_storeu_si512(sc.bx.as_mut_ptr().add(k) as *mut _, _mm512_add_epi32(x0, vbase));
                _mm512_storeu_si512(sc.by.as_mut_ptr().add(k) as *mut _, _mm512_add_epi32(y0, vbase));
                _mm512_storeu_si512(sc.dx.as_mut_ptr().add(k) as *mut _, pack_steps(dx));
                _mm512_storeu_si512(sc.dy.as_mut_ptr().add(k) as *mut _, pack_steps(dy));
            }
            k += 16;
        }
        let mut fit = _mm512_reduce_min_epi32(lo) >= STEP_RANGE.start && _mm512_reduce_max_epi32(hi) < STEP_RANGE.end;
        for k in k..segs {
            let (x0, y0) = nodes[k];
            let (x1, y1) = nodes[k + 1];
            let (dx, dy) = ((x1 - x0) >> shift, (y1 - y0) >> shift);
            fit &= STEP_RANGE.contains(&dx) && STEP_RANGE.contains(&dy);
            sc.bx[k] = x0 + base;
            sc.by[k] = y0 + base;
            sc.dx[k] = pack_step(dx);
            sc.dy[k] = pack_step(dy);
        }
        fit
    }

    /// One output row of `N` planes that share one map and one geometry
    /// (the U and V planes), 64 pixels per group; see the module docs.
    ///
    /// # Safety
    /// The CPU must support AVX-512 F, BW, VBMI and AVX2. Bounds: positions
    /// are clamped to padded columns `[0, width + 1]` and padded rows
    /// `[0, height + 1]`; a group reads 128 bytes from its leftmost column
    /// (so up to padded column `width + 129`, inside the `PAD_LEFT + width +
    /// PAD_RIGHT` bytes of a row) of padded rows up to `height + 2` (the last
    /// row of the buffer, `PAD_BOTTOM` = 2). The planes of `srcs` have the
    /// same width, height and stride; the rows of `dsts` the same length.
    #[target_feature(enable = "avx512f,avx512bw,avx512vbmi,avx2,sse4.1")]
    pub(super) unsafe fn row<const N: usize>(
        step: usize,
        nodes: &[(i32, i32)],
        sc: &mut RowScratch,
        srcs: [&SrcPlane; N],
        mut dsts: [&mut [u8]; N],
    ) {
        let shift = step.trailing_zeros();
        let src = srcs[0];
        let w = dsts[0].len();
        let same = srcs.iter().all(|p| (p.width, p.height, p.stride) == (src.width, src.height, src.stride))
            && dsts.iter().all(|d| d.len() == w);
        if !(3..=4).contains(&shift) || nodes.len() < 2 || !same {
            for (p, d) in srcs.iter().zip(dsts.iter_mut()) {
                // SAFETY: AVX2 is present (caller's contract).
                unsafe { super::avx2::row_avx2(step, nodes, p, d) };
            }
            return;
        }
        let segs = nodes.len() - 1;
        if sc.bx.len() < segs {
            *sc = RowScratch::new(segs);
        }
        // SAFETY: the scratch holds `segs` entries (just ensured); AVX-512 F
        // and BW are present (caller's contract).
        let steps_fit = unsafe { segments(nodes, shift, sc) };
        if !steps_fit {
            for (p, d) in srcs.iter().zip(dsts.iter_mut()) {
                // SAFETY: AVX2 is present (caller's contract).
                unsafe { super::avx2::row_avx2(step, nodes, p, d) };
            }
            return;
        }
        let xlim = _mm512_set1_epi16(((src.width as i32 + 1) * 32) as i16);
        let ylim = _mm512_set1_epi16(((src.height as i32 + 1) * 32) as i16);
        // Lane l of a block: (l, 256 l) (step 16) or, with l = lane mod 8,
        // the same (step 8), so that madd_epi16 with a packed step gives
        // l * step exactly.
        // SAFETY: both tables are 64 bytes.
        let (iota, iota8) = unsafe {
            (_mm512_loadu_si512(IOTA16.as_ptr() as *const _), _mm512_loadu_si512(IOTA8.as_ptr() as *const _))
        };
        let m31 = _mm512_set1_epi16(31);
        let c32 = _mm512_set1_epi16(32);
        let c255 = _mm512_set1_epi16(255);
        let c257 = _mm512_set1_epi16(0x0101);
        let c256 = _mm512_set1_epi16(0x0100);
        let c16 = _mm512_set1_epi16(16);
        let ones = _mm512_set1_epi32(-1);
        // SAFETY: FIX, ENDS_X and ENDS_Y are 64 bytes.
        let (fix, ends_x, ends_y) = unsafe {
            (
                _mm512_loadu_si512(FIX.as_ptr() as *const _),
                _mm512_loadu_si512(ENDS_X.as_ptr() as *const _),
                _mm512_loadu_si512(ENDS_Y.as_ptr() as *const _),
            )
        };
        let bases = srcs.map(|p| p.buf.as_ptr());
        let stride = src.stride;
        let mut x = 0usize;
        let mut red = [0u16; 64];
        // Groups of 64 whose four 16-pixel blocks each lie in one grid segment
        // (step 16 or more) or two (step 8).
        while x + 64 <= w && ((x + 63) >> shift) < segs {
            let mut vx = [_mm512_setzero_si512(); 4];
            let mut vy = [_mm512_setzero_si512(); 4];
            for q in 0..4 {
                let xq = x + 16 * q;
                if shift == 4 {
                    // Step 16: the block is segment xq / 16.
                    let k = xq >> 4;
                    vx[q] = _mm512_srai_epi32::<{ SHIFT }>(_mm512_add_epi32(
                        _mm512_set1_epi32(sc.bx[k]),
                        _mm512_madd_epi16(iota, _mm512_set1_epi32(sc.dx[k])),
                    ));
                    vy[q] = _mm512_srai_epi32::<{ SHIFT }>(_mm512_add_epi32(
                        _mm512_set1_epi32(sc.by[k]),
                        _mm512_madd_epi16(iota, _mm512_set1_epi32(sc.dy[k])),
                    ));
                } else {
                    // Step 8: xq is a multiple of 16, so lanes 0-7 lie in
                    // segment k and lanes 8-15 in segment k + 1, each from its
                    // segment's start (k + 1 < segs by the group condition).
                    let k = xq >> shift;
                    let pick = |v: &[i32]| {
                        _mm512_mask_blend_epi32(0xff00, _mm512_set1_epi32(v[k]), _mm512_set1_epi32(v[k + 1]))
                    };
                    vx[q] = _mm512_srai_epi32::<{ SHIFT }>(_mm512_add_epi32(
                        pick(&sc.bx),
                        _mm512_madd_epi16(iota8, pick(&sc.dx)),
                    ));
                    vy[q] = _mm512_srai_epi32::<{ SHIFT }>(_mm512_add_epi32(
                        pick(&sc.by),
                        _mm512_madd_epi16(iota8, pick(&sc.dy)),
                    ));
                }
            }
            // Padded positions in 1/32 px: packus clamps below at 0 (one pixel
            // left of / above the image), min clamps at one pixel past its end.
            let px = [
                _mm512_min_epu16(_mm512_packus_epi32(vx[0], vx[1]), xlim),
                _mm512_min_epu16(_mm512_packus_epi32(vx[2], vx[3]), xlim),
            ];
            let py = [
                _mm512_min_epu16(_mm512_packus_epi32(vy[0], vy[1]), ylim),
                _mm512_min_epu16(_mm512_packus_epi32(vy[2], vy[3]), ylim),
            ];
            let xi = [_mm512_srli_epi16::<5>(px[0]), _mm512_srli_epi16::<5>(px[1])];
            let yi = [_mm512_srli_epi16::<5>(py[0]), _mm512_srli_epi16::<5>(py[1])];
            // Extremes: within a half block (8 lanes of one segment) a
            // position is a monotone function of the lane, so its extremes
            // are at the half block's ends. Gather those ends (the 16 of x
            // into 128-bit lanes 0-1, the 8 of y of each half group, blocks
            // 0-1 and 2-3, into lanes 2 and 3), fold the x lanes into the
            // minimum and the complemented maximum, and reduce each lane: x
            // over the group, y over each half (each half reads its own rows).
            let ends = _mm512_mask_blend_epi64(
                0xf0,
                _mm512_permutex2var_epi8(xi[0], ends_x, xi[1]),
                _mm512_permutex2var_epi8(yi[0], ends_y, yi[1]),
            );
            let swapped = _mm512_shuffle_i64x2::<0xb1>(ends, ends);
            let folded = _mm512_mask_blend_epi64(
                0x0c,
                _mm512_min_epu16(ends, swapped),
                _mm512_xor_si512(_mm512_max_epu16(ends, swapped), ones),
            );
            let lows = reduce_min(_mm512_mask_blend_epi64(0xf0, folded, ends));
            let highs = reduce_min(_mm512_xor_si512(ends, ones));
            // SAFETY: `red` is 128 bytes.
            unsafe {
                _mm512_storeu_si512(red.as_mut_ptr() as *mut _, lows);
                _mm512_storeu_si512(red.as_mut_ptr().add(32) as *mut _, highs);
            }
            let (xmin, xmax) = (red[0] as u32, (red[8] ^ 0xffff) as u32);
            let ylo = [red[16] as u32, red[24] as u32];
            let yhi = [(red[48] ^ 0xffff) as u32, (red[56] ^ 0xffff) as u32];
            if xmax - xmin > 126 || yhi[0] - ylo[0] > 8 || yhi[1] - ylo[1] > 8 {
                for (p, d) in srcs.iter().zip(dsts.iter_mut()) {
                    row_scalar(1 << shift, nodes, p, &mut d[..x + 64], x);
                }
                x += 64;
                continue;
            }
            let vmin = _mm512_set1_epi16(xmin as i16);
            // Byte pairs (x - xmin, x - xmin + 1) into the 128 loaded bytes.
            let idx = [
                _mm512_add_epi16(_mm512_mullo_epi16(_mm512_sub_epi16(xi[0], vmin), c257), c256),
                _mm512_add_epi16(_mm512_mullo_epi16(_mm512_sub_epi16(xi[1], vmin), c257), c256),
            ];
            let fx = [_mm512_and_si512(px[0], m31), _mm512_and_si512(px[1], m31)];
            // Weight pairs (32 - fx, fx) as signed bytes.
            let wts = [
                _mm512_add_epi16(_mm512_mullo_epi16(fx[0], c255), c32),
                _mm512_add_epi16(_mm512_mullo_epi16(fx[1], c255), c32),
            ];
            let fy = [
                _mm512_slli_epi16::<10>(_mm512_and_si512(py[0], m31)),
                _mm512_slli_epi16::<10>(_mm512_and_si512(py[1], m31)),
            ];
            let mut top = [[_mm512_setzero_si512(); 2]; N];
            let mut bot = [[_mm512_setzero_si512(); 2]; N];
            // The pixel pairs of half `h` from padded source row `r` of plane `n`.
            macro_rules! pairs {
                ($n:expr, $r:expr, $h:expr) => {{
                    // SAFETY: padded row r <= height + 2 and columns xmin .. xmin + 127
                    // lie inside the buffer (see the function docs).
                    let (t0, t1) = unsafe {
                        let p = bases[$n].add(($r) as usize * stride + xmin as usize);
                        (_mm512_loadu_si512(p as *const _), _mm512_loadu_si512(p.add(64) as *const _))
                    };
                    _mm512_permutex2var_epi8(t0, idx[$h], t1)
                }};
            }
            for h in 0..2 {
                let (y0, y1) = (ylo[h], yhi[h]);
                if y1 == y0 {
                    // Every pixel of the half between rows y0 and y0 + 1
                    // (y0 + 1 <= height + 2 as yi <= height + 1).
                    for n in 0..N {
                        top[n][h] = pairs!(n, y0, h);
                        bot[n][h] = pairs!(n, y0 + 1, h);
                    }
                } else if y1 == y0 + 1 {
                    // Pixels between rows y0 and y0 + 1, or y0 + 1 and y0 + 2
                    // (= y1 + 1 <= height + 2).
                    let lower = _mm512_cmpeq_epi16_mask(yi[h], _mm512_set1_epi16(y1 as i16));
                    for n in 0..N {
                        let (r0, r1, r2) = (pairs!(n, y0, h), pairs!(n, y0 + 1, h), pairs!(n, y0 + 2, h));
                        top[n][h] = _mm512_mask_mov_epi16(r0, lower, r1);
                        bot[n][h] = _mm512_mask_mov_epi16(r1, lower, r2);
                    }
                } else {
                    let mut prev: __mmask32 = 0;
                    for r in y0..=y1 + 1 {
                        let m = _mm512_cmpeq_epi16_mask(yi[h], _mm512_set1_epi16(r as i16));
                        for n in 0..N {
                            let hr = pairs!(n, r, h);
                            top[n][h] = _mm512_mask_mov_epi16(top[n][h], m, hr);
                            bot[n][h] = _mm512_mask_mov_epi16(bot[n][h], prev, hr);
                        }
                        prev = m;
                    }
                }
            }
            for n in 0..N {
                let mut v = [_mm512_setzero_si512(); 2];
                for h in 0..2 {
                    let t = _mm512_maddubs_epi16(top[n][h], wts[h]);
                    let b = _mm512_maddubs_epi16(bot[n][h], wts[h]);
                    let s = _mm512_add_epi16(t, _mm512_mulhrs_epi16(_mm512_sub_epi16(b, t), fy[h]));
                    v[h] = _mm512_srli_epi16::<5>(_mm512_add_epi16(s, c16));
                }
                let out = _mm512_permutexvar_epi8(fix, _mm512_packus_epi16(v[0], v[1]));
                // SAFETY: x + 64 <= w = the length of every row of `dsts`.
                unsafe { _mm512_storeu_si512(dsts[n].as_mut_ptr().add(x) as *mut _, out) };
            }
            x += 64;
        }
        for (p, d) in srcs.iter().zip(dsts.iter_mut()) {
            row_scalar(1 << shift, nodes, p, d, x);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::undistort::map::PlaneGeometry;
    use gaitrig_core::camera::{Distortion, Intrinsics};
    use proptest::prelude::*;

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(16))]
        #[test]
        fn vector_kernels_and_scalar_agree(seed in 0u64..1000, w in 9usize..300, h in 2usize..40, k1 in -0.4f64..0.2, step_pow in 3u32..6) {
            let k = Intrinsics::from_hfov(w as u32, h as u32, 80.0);
            let d = Distortion { k1, k2: 0.02, p1: 0.001, p2: -0.001, k3: 0.0 };
            let mut nk = k.matrix();
            nk[(0, 0)] *= 0.8;
            nk[(1, 1)] *= 0.8;
            let map = PlaneMap::build(&k, &d, &nk, PlaneGeometry::LUMA, w, h, 1 << step_pow);
            let mut src = SrcPlane::new(w, h, 77);
            let px: Vec<u8> = (0..w * h).map(|i| ((i as u64 * 2654435761 + seed) >> 7) as u8).collect();
            src.fill_from(&px, w);
            let mut a = vec![0u8; w * h];
            let mut b = vec![0u8; w * h];
            remap_plane_with(Kernel::Scalar, &map, &src, &mut a, w).unwrap();
            remap_plane_with(Kernel::Avx2, &map, &src, &mut b, w).unwrap();
            prop_assert_eq!(&a, &b);
            let mut c = vec![0u8; w * h];
            remap_plane_with(Kernel::Avx512, &map, &src, &mut c, w).unwrap();
            prop_assert_eq!(&a, &c);
            // Two planes through one map in one pass equal two single passes.
            let mut src2 = SrcPlane::new(w, h, 128);
            let px2: Vec<u8> = px.iter().map(|v| v.wrapping_mul(7).wrapping_add(3)).collect();
            src2.fill_from(&px2, w);
            let mut a2 = vec![0u8; w * h];
            remap_plane_with(Kernel::Scalar, &map, &src2, &mut a2, w).unwrap();
            let (mut p, mut q) = (vec![0u8; w * h], vec![0u8; w * h]);
            remap_plane_pair(&map, [&src, &src2], [&mut p, &mut q], w).unwrap();
            prop_assert_eq!(&a, &p);
            prop_assert_eq!(&a2, &q);
        }
    }

    /// Step-8 maps (the AVX-512 kernel's two-segment blocks), wide enough for
    /// many 64-pixel groups, single and paired: bit-identical to scalar.
    #[test]
    fn step_8_maps_agree_across_kernels() {
        for (w, h, k1) in [(256usize, 24usize, -0.12), (333, 17, 0.1), (640, 12, -0.3)] {
            let k = Intrinsics::from_hfov(w as u32, h as u32 * 4, 80.0);
            let d = Distortion { k1, k2: 0.02, p1: 0.001, p2: -0.001, k3: 0.0 };
            let geom = PlaneGeometry { sub_x: 2, sub_y: 2 };
            let map = PlaneMap::build_between(&k, &d, &k.matrix(), PlaneGeometry { sub_x: 2, sub_y: 1 }, geom, w, h, 8);
            assert_eq!(map.step, 8);
            let mut src = SrcPlane::new(w, h * 2, 128);
            let px: Vec<u8> = (0..w * h * 2).map(|i| ((i as u64 * 2654435761) >> 9) as u8).collect();
            src.fill_from(&px, w);
            let mut a = vec![0u8; w * h];
            let mut c = vec![0u8; w * h];
            remap_plane_with(Kernel::Scalar, &map, &src, &mut a, w).unwrap();
            remap_plane_with(Kernel::Avx512, &map, &src, &mut c, w).unwrap();
            assert_eq!(a, c, "{w}x{h} k1 {k1}");
            let (mut p, mut q) = (vec![0u8; w * h], vec![0u8; w * h]);
            remap_plane_pair(&map, [&src, &src], [&mut p, &mut q], w).unwrap();
            assert_eq!((&a, &a), (&p, &q), "{w}x{h} k1 {k1} pair");
        }
    }

    /// Full-width 1080p rows (the 16-segment vector setup, groups spanning
    /// many source rows at the corners) and extreme lenses (steps over
    /// 128 px a pixel where positions reach the coordinate limit, which
    /// the AVX-512 kernel hands to the AVX2 one): every kernel agrees.
    #[test]
    fn full_width_and_extreme_rows_agree_across_kernels() {
        let (w, h) = (1920usize, 1080usize);
        let mut src = SrcPlane::new(w, h, 40);
        let px: Vec<u8> = (0..w * h).map(|i| ((i as u64 * 2654435761) >> 11) as u8).collect();
        src.fill_from(&px, w);
        for (k1, step, hfov) in [
            (-0.12, 16, 78.0),
            (-0.35, 16, 100.0),
            (0.2, 8, 78.0),
            (8.0, 16, 120.0),
            (8.0, 8, 120.0),
            (400.0, 16, 150.0),
        ] {
            let k = Intrinsics::from_hfov(w as u32, h as u32, hfov);
            let d = Distortion { k1, k2: 0.03, p1: 0.0005, p2: -0.0003, k3: 0.0 };
            let mut nk = k.matrix();
            nk[(0, 0)] *= 0.7;
            nk[(1, 1)] *= 0.7;
            let map = PlaneMap::build(&k, &d, &nk, PlaneGeometry::LUMA, w, h, step);
            let mut outs = Vec::new();
            for kernel in [Kernel::Scalar, Kernel::Avx2, Kernel::Avx512] {
                let mut out = vec![0u8; w * h];
                let mut scratch = RemapScratch::new(&map);
                for rows in [0..6, 200..204, 538..542, 1074..1080] {
                    remap_rows_with(kernel, &map, &src, &mut out, w, rows, &mut scratch).unwrap();
                }
                outs.push(out);
            }
            assert!(outs[0] == outs[1], "k1 {k1} step {step}: AVX2 differs from scalar");
            assert!(outs[0] == outs[2], "k1 {k1} step {step}: AVX-512 differs from scalar");
        }
    }

    #[test]
    fn short_output_is_an_error() {
        let k = Intrinsics::from_hfov(16, 8, 60.0);
        let map = PlaneMap::build(&k, &Distortion::default(), &k.matrix(), PlaneGeometry::LUMA, 16, 8, 8);
        let src = SrcPlane::new(16, 8, 0);
        let mut out = vec![0u8; 10];
        assert!(matches!(remap_plane(&map, &src, &mut out, 16), Err(UndistortError::OutputTooSmall { .. })));
    }
}
