//! Bilinear remap kernels: a [`SrcPlane`] (a decoded plane with a constant
//! border around it) through a [`PlaneMap`] into an output plane.
//!
//! Arithmetic: source positions are rounded to 1/32 px (as OpenCV's
//! fixed-point maps, `INTER_BITS` = 5) and clamped to one pixel outside the
//! image, where the border holds the border value; so pixels that map
//! outside get the border value and pixels within one pixel of the edge blend
//! with it, as OpenCV's `BORDER_CONSTANT`. The scalar and the AVX2 kernels
//! give bit-identical output.
//!
//! ```
//! use gaitrig::calib::model::{Distortion, Intrinsics};
//! use gaitrig::calib::undistort::map::{PlaneGeometry, PlaneMap};
//! use gaitrig::calib::undistort::remap::{remap_plane, SrcPlane};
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

/// Border columns left of the image.
pub const PAD_LEFT: usize = 1;
/// Border rows above the image.
pub const PAD_TOP: usize = 1;
/// Border columns right of the image (the vector kernel reads 4 bytes at a time).
pub const PAD_RIGHT: usize = 4;
/// Border rows below the image.
pub const PAD_BOTTOM: usize = 2;

/// One decoded source plane with a constant border; see the module docs.
#[derive(Debug, Clone)]
pub struct SrcPlane {
    buf: Vec<u8>,
    /// Width, samples.
    pub width: usize,
    /// Height, samples.
    pub height: usize,
    /// Row stride of the buffer, bytes.
    pub stride: usize,
    /// The border value.
    pub border: u8,
}

impl SrcPlane {
    /// A plane of `width` x `height` filled with `border`.
    pub fn new(width: usize, height: usize, border: u8) -> SrcPlane {
        let stride = (width + PAD_LEFT + PAD_RIGHT).next_multiple_of(64);
        let rows = height + PAD_TOP + PAD_BOTTOM;
        SrcPlane { buf: vec![border; stride * rows + 64], width, height, stride, border }
    }

    /// Offset of sample (0, 0) in the buffer.
    #[inline]
    pub fn origin(&self) -> usize {
        self.stride * PAD_TOP + PAD_LEFT
    }

    /// The image rows as a mutable slice starting at sample (0, 0), with
    /// [`SrcPlane::stride`] bytes per row (for a decoder to write into).
    pub fn image_mut(&mut self) -> &mut [u8] {
        let o = self.origin();
        &mut self.buf[o..]
    }

    /// Sample `(x, y)` of the image.
    pub fn get(&self, x: usize, y: usize) -> u8 {
        self.buf[self.origin() + y * self.stride + x]
    }

    /// Copies an image with row stride `stride` in.
    pub fn fill_from(&mut self, pixels: &[u8], stride: usize) {
        let (w, s, o) = (self.width, self.stride, self.origin());
        for y in 0..self.height {
            let Some(row) = pixels.get(y * stride..y * stride + w) else {
                break;
            };
            self.buf[o + y * s..o + y * s + w].copy_from_slice(row);
        }
    }

    /// Restores the border after a decoder wrote past the image width.
    pub fn restore_border(&mut self) {
        let (w, s, o, b) = (self.width, self.stride, self.origin(), self.border);
        for y in 0..self.height {
            let start = o + y * s + w;
            self.buf[start..start + PAD_RIGHT].fill(b);
        }
        let bottom = o - PAD_LEFT + self.height * s;
        self.buf[bottom..].fill(b);
    }
}

/// Which kernel runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Kernel {
    /// Portable Rust.
    Scalar,
    /// AVX2 gathers (x86_64 with AVX2 only).
    Avx2,
}

impl Kernel {
    /// The fastest kernel this CPU runs.
    pub fn best() -> Kernel {
        #[cfg(target_arch = "x86_64")]
        {
            if std::arch::is_x86_feature_detected!("avx2") {
                return Kernel::Avx2;
            }
        }
        Kernel::Scalar
    }
}

/// Remaps `src` through `map` into `out` (row stride `out_stride`) with the
/// fastest kernel.
pub fn remap_plane(map: &PlaneMap, src: &SrcPlane, out: &mut [u8], out_stride: usize) -> Result<(), UndistortError> {
    remap_plane_with(Kernel::best(), map, src, out, out_stride)
}

/// Remaps with a chosen kernel; [`Kernel::Avx2`] falls back to scalar where
/// the CPU lacks AVX2.
pub fn remap_plane_with(
    kernel: Kernel,
    map: &PlaneMap,
    src: &SrcPlane,
    out: &mut [u8],
    out_stride: usize,
) -> Result<(), UndistortError> {
    let (w, h) = (map.out_width, map.out_height);
    let need = if h == 0 { 0 } else { out_stride * (h - 1) + w };
    if out.len() < need || out_stride < w {
        return Err(UndistortError::OutputTooSmall { needed: need, got: out.len() });
    }
    let mut row = vec![(0i32, 0i32); map.grid_width()];
    for y in 0..h {
        map.node_row(y, &mut row);
        let dst = &mut out[y * out_stride..y * out_stride + w];
        match kernel {
            #[cfg(target_arch = "x86_64")]
            Kernel::Avx2 if std::arch::is_x86_feature_detected!("avx2") => {
                // SAFETY: AVX2 is present (checked above); see `row_avx2` for the bounds argument.
                unsafe { avx2::row_avx2(map.step, &row, src, dst) }
            }
            _ => row_scalar(map.step, &row, src, dst, 0),
        }
    }
    Ok(())
}

/// Fixed-point limits of a source plane: positions in 1/32 px clamped to
/// `[-32, 32 * width]` (one pixel into the border on each side).
#[inline]
fn limits(src: &SrcPlane) -> (i32, i32) {
    ((src.width as i32) * 32, (src.height as i32) * 32)
}

const ROUND: i32 = 1 << (FRAC_BITS - 6);
const SHIFT: u32 = FRAC_BITS - 5;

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
        let top = a * (32 - fx) + b * fx;
        let bot = c * (32 - fx) + d * fx;
        *out = ((top * (32 - fy) + bot * fy + 512) >> 10) as u8;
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
        let c512 = _mm256_set1_epi32(512);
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
            let tb = _mm256_or_si256(top, _mm256_slli_epi32::<16>(bot));
            let wy = _mm256_or_si256(_mm256_sub_epi32(c32, fy), _mm256_slli_epi32::<16>(fy));
            let r = _mm256_srli_epi32::<10>(_mm256_add_epi32(_mm256_madd_epi16(tb, wy), c512));
            let packed = _mm256_permutevar8x32_epi32(_mm256_shuffle_epi8(r, bytes), gather_lo);
            let v = _mm256_castsi256_si128(packed);
            // SAFETY: x + 8 <= w = dst.len().
            unsafe { _mm_storel_epi64(dst.as_mut_ptr().add(x) as *mut __m128i, v) };
            x += 8;
        }
        row_scalar(1 << shift, nodes, src, dst, x);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::calib::model::{Distortion, Intrinsics};
    use crate::calib::undistort::map::PlaneGeometry;
    use proptest::prelude::*;

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(16))]
        #[test]
        fn avx2_and_scalar_agree(seed in 0u64..1000, w in 9usize..120, h in 2usize..40, k1 in -0.4f64..0.2, step_pow in 3u32..6) {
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
            prop_assert_eq!(a, b);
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
