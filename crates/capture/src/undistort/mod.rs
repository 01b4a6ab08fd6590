//! Real-time undistortion: MJPEG frame -> planar YUV, each plane remapped
//! through the camera's undistortion map straight into an output buffer (a
//! loaned shared-memory sample on `<prefix>/cam/<id>/image`).
//!
//! Output chroma ([`OutputChroma`], per rig: `[undistort] chroma` in the rig
//! file, default `"420"`): 4:2:0 (I420, JPEG/MPEG-1 siting: each chroma
//! sample centred in its 2x2 luma block) or 4:2:2 whatever the JPEG's
//! subsampling (grey JPEGs give grey images), or the JPEG's own
//! ([`Undistorter::new`]). The chroma planes are remapped from the JPEG's
//! chroma planes with the same bilinear kernel at the output's chroma sites
//! (the map takes separate source and output plane geometries,
//! [`map::PlaneMap::build_between`]): 4:2:2 to 4:2:0 samples between two
//! source chroma rows, a 2-tap box decimation. 4:2:0 is the default because
//! it is what encoders and pose-estimation input pipelines take and because
//! it is cheaper (half the chroma output; `bench_undistort` prints both).
//!
//! Pipeline per frame ([`Undistorter::process`]), fused ([`fused`]):
//! libjpeg-turbo decodes the JPEG one iMCU row at a time ([`rawjpeg`]) into
//! small per-plane row rings ([`ring`]), and each output row is remapped with
//! bilinear interpolation ([`remap`]) through a coarse map ([`map`])
//! evaluated on the fly, into the output buffer (laid out as described by
//! [`ImageHeader`](gaitrig_core::image::ImageHeader)), as soon as its source rows are in. Should that
//! path fail on a frame for a reason the other path does not share (not a
//! corrupt JPEG, which both decoders refuse alike, nor a wrong size), the
//! frame goes the unfused way ([`Undistorter::process_unfused`]: TurboJPEG
//! decodes the whole frame into preallocated planes ([`jpeg`]), then each
//! plane is remapped), with the same output bit for bit, and
//! [`Undistorter::fused_fallbacks`] counts it. The maps are built once per camera
//! from its calibration and a chosen `alpha` (OpenCV's
//! `getOptimalNewCameraMatrix`: 0 = only valid pixels, 1 = all source pixels).
//! [`pool`] runs it on worker threads behind a [`gaitrig_core::tap::FrameTap`].
//!
//! ```
//! use gaitrig_core::camera::{Distortion, Intrinsics};
//! use gaitrig_capture::undistort::Undistorter;
//! let k = Intrinsics::from_hfov(64, 32, 70.0);
//! let d = Distortion { k1: -0.1, ..Default::default() };
//! use gaitrig_capture::undistort::{OutputChroma, jpeg::Subsampling};
//! let u = Undistorter::new(&k, &d, k.matrix());
//! // The JPEG's chroma: a 4:2:2 JPEG gives Y 64x32 + U, V 32x32 each.
//! assert_eq!(u.output_len(Subsampling::S422), 64 * 32 * 2);
//! // 4:2:0 output from the same JPEG: Y 64x32 + U, V 32x16 each.
//! let u = Undistorter::with_chroma(&k, &d, k.matrix(), OutputChroma::S420);
//! assert_eq!(u.output_len(Subsampling::S422), 64 * 32 * 3 / 2);
//! assert_eq!("420".parse::<OutputChroma>().unwrap(), OutputChroma::S420);
//! ```

pub mod daemon;
pub mod fused;
pub mod jpeg;
pub mod map;
pub mod pool;
pub mod rawjpeg;
pub mod remap;
pub mod ring;
pub mod shm;
pub mod stride;

use std::collections::HashMap;

use nalgebra::Matrix3;

use fused::FusedPlan;
use gaitrig_core::camera::{Distortion, Intrinsics};
pub use gaitrig_core::image::{OutputLayout, output_layout};
use jpeg::{JpegDecoder, JpegInfo, Subsampling};
use map::{PlaneGeometry, PlaneMap};
use rawjpeg::RawDecoder;
use remap::{SrcPlane, remap_plane, remap_plane_pair};

/// Largest interpolation error of the coarse maps, px (the 1/32 px
/// resolution of the fixed-point positions).
pub const MAP_MAX_ERROR_PX: f64 = 1.0 / 32.0;

/// Errors of undistortion.
#[derive(Debug, thiserror::Error)]
pub enum UndistortError {
    /// The output buffer is too small.
    #[error("undistortion output needs {needed} bytes, the buffer has {got}")]
    OutputTooSmall {
        /// Bytes needed.
        needed: usize,
        /// Bytes available.
        got: usize,
    },
    /// The JPEG could not be decoded.
    #[error("corrupt JPEG frame: {message}")]
    Corrupt {
        /// libjpeg-turbo's message.
        message: String,
    },
    /// The decoder failed to start.
    #[error("JPEG decoder: {message}")]
    Decoder {
        /// Message.
        message: String,
    },
    /// A format this path does not handle.
    #[error("unsupported frame format: {what}")]
    Unsupported {
        /// What.
        what: String,
    },
    /// The frame's size is not the calibrated one.
    #[error("frame is {}x{}, the calibration is for {}x{}", got.0, got.1, expected.0, expected.1)]
    SizeMismatch {
        /// Calibrated size.
        expected: (u32, u32),
        /// Frame size.
        got: (u32, u32),
    },
}

pub use gaitrig_core::config::undistort::{ChromaParseError, OutputChroma, UndistortSection};

#[derive(Debug)]
struct Prepared {
    /// The output subsampling.
    out: Subsampling,
    maps: Vec<PlaneMap>,
    srcs: Vec<SrcPlane>,
    /// Planes 1 and 2 have the same map (remapped in one pass).
    chroma_pair: bool,
    /// Rings and schedule of the fused path (built on its first frame).
    fused: Option<FusedPlan>,
}

/// One camera's undistortion: maps, decoder and source planes, built once.
#[derive(Debug)]
pub struct Undistorter {
    k: Intrinsics,
    d: Distortion,
    new_k: Matrix3<f64>,
    prepared: HashMap<Subsampling, Prepared>,
    decoder: Option<JpegDecoder>,
    raw: Option<RawDecoder>,
    fallbacks: u64,
    chroma: OutputChroma,
}

impl Undistorter {
    /// An undistorter for frames of `k.width` x `k.height` with lens `d`,
    /// producing images with camera matrix `new_k` of the same size, with
    /// the JPEG's chroma subsampling ([`OutputChroma::Source`]). Maps and
    /// buffers for 4:2:2 JPEGs (the UVC format) are built now; other
    /// subsamplings on their first frame.
    pub fn new(k: &Intrinsics, d: &Distortion, new_k: Matrix3<f64>) -> Undistorter {
        Undistorter::with_chroma(k, d, new_k, OutputChroma::Source)
    }

    /// [`Undistorter::new`] with output chroma `chroma`.
    pub fn with_chroma(k: &Intrinsics, d: &Distortion, new_k: Matrix3<f64>, chroma: OutputChroma) -> Undistorter {
        let mut u = Undistorter {
            k: *k,
            d: *d,
            new_k,
            prepared: HashMap::new(),
            decoder: None,
            raw: None,
            fallbacks: 0,
            chroma,
        };
        u.prepare(Subsampling::S422);
        u
    }

    /// The output chroma setting.
    pub fn chroma(&self) -> OutputChroma {
        self.chroma
    }

    /// The output subsampling of a JPEG of subsampling `src`.
    pub fn output_subsampling(&self, src: Subsampling) -> Subsampling {
        self.chroma.output_for(src)
    }

    /// The undistorted image's camera matrix.
    pub fn new_camera_matrix(&self) -> &Matrix3<f64> {
        &self.new_k
    }

    /// Image size `(width, height)`.
    pub fn size(&self) -> (usize, usize) {
        (self.k.width as usize, self.k.height as usize)
    }

    /// Bytes of the output image of a JPEG of subsampling `ss`.
    pub fn output_len(&self, ss: Subsampling) -> usize {
        let (w, h) = self.size();
        output_layout(w, h, self.output_subsampling(ss)).len
    }

    fn prepare(&mut self, ss: Subsampling) -> &mut Prepared {
        let (k, d, nk, out) = (self.k, self.d, self.new_k, self.output_subsampling(ss));
        self.prepared.entry(ss).or_insert_with(|| prepare(&k, &d, &nk, ss, out))
    }

    /// The maps of each output plane for JPEGs of subsampling `ss` (for
    /// references and tests; output plane `i` reads source plane `i`).
    pub fn maps(&mut self, ss: Subsampling) -> &[PlaneMap] {
        &self.prepare(ss).maps
    }

    /// Decodes `jpeg` into the source planes (without remapping); for
    /// benchmarks of the decode-only cost and for tests.
    pub fn decode_only(&mut self, jpeg: &[u8]) -> Result<JpegInfo, UndistortError> {
        let r = self.decode_only_inner(jpeg);
        self.reset_after(r)
    }

    fn decode_only_inner(&mut self, jpeg: &[u8]) -> Result<JpegInfo, UndistortError> {
        let info = self.check(jpeg)?;
        let dec = match &mut self.decoder {
            Some(d) => d,
            None => self.decoder.insert(JpegDecoder::new()?),
        };
        let p =
            self.prepared.get_mut(&info.subsampling).ok_or(UndistortError::Unsupported { what: "plane set".into() })?;
        dec.decode(jpeg, &info, &mut p.srcs)?;
        Ok(info)
    }

    fn check(&mut self, jpeg: &[u8]) -> Result<JpegInfo, UndistortError> {
        let dec = match &mut self.decoder {
            Some(d) => d,
            None => self.decoder.insert(JpegDecoder::new()?),
        };
        let info = dec.header(jpeg)?;
        let (w, h) = self.size();
        if (info.width, info.height) != (w, h) {
            return Err(UndistortError::SizeMismatch {
                expected: (w as u32, h as u32),
                got: (info.width as u32, info.height as u32),
            });
        }
        self.prepare(info.subsampling);
        Ok(info)
    }

    /// The output layout a JPEG frame will have (reads only its header).
    pub fn layout_for(&mut self, jpeg: &[u8]) -> Result<OutputLayout, UndistortError> {
        let r = self.check(jpeg);
        let info = self.reset_after(r)?;
        Ok(output_layout(info.width, info.height, self.output_subsampling(info.subsampling)))
    }

    /// The decoded source planes of the last frame.
    pub fn source_planes(&self, ss: Subsampling) -> Option<&[SrcPlane]> {
        self.prepared.get(&ss).map(|p| p.srcs.as_slice())
    }

    /// Decodes and undistorts one JPEG frame into `out`, returning the layout
    /// written: the fused path, or the unfused one should the fused one fail
    /// on this frame for a reason the unfused path can get past (counted by
    /// [`Undistorter::fused_fallbacks`]). A corrupt JPEG, a frame of the wrong
    /// size and a short output buffer are errors without a second try: both
    /// paths use the same libjpeg-turbo and treat its warnings alike, so the
    /// second try would fail the same way. Nothing is allocated unless the
    /// frame's subsampling is new.
    pub fn process(&mut self, jpeg: &[u8], out: &mut [u8]) -> Result<OutputLayout, UndistortError> {
        match self.process_fused(jpeg, out) {
            Ok(l) => Ok(l),
            Err(
                e @ (UndistortError::SizeMismatch { .. }
                | UndistortError::OutputTooSmall { .. }
                | UndistortError::Corrupt { .. }),
            ) => Err(e),
            Err(e) => {
                self.fallbacks += 1;
                tracing::debug!(count = self.fallbacks, "fused undistortion failed, trying the unfused path: {e}");
                self.process_unfused(jpeg, out)
            }
        }
    }

    /// Frames [`Undistorter::process`] sent the unfused way because the fused
    /// path failed on them (not counting corrupt frames, which are not retried).
    pub fn fused_fallbacks(&self) -> u64 {
        self.fallbacks
    }

    /// The unfused path: TurboJPEG decodes the whole frame into the source
    /// planes ([`Undistorter::decode_only`]), then each plane is remapped
    /// ([`Undistorter::remap_decoded`]).
    pub fn process_unfused(&mut self, jpeg: &[u8], out: &mut [u8]) -> Result<OutputLayout, UndistortError> {
        let info = self.decode_only(jpeg)?;
        self.remap_decoded(info.subsampling, out)
    }

    /// Drops the TurboJPEG handle after a corrupt frame (it is recreated
    /// for the next one): a handle that failed on some malformed streams
    /// fails on good frames after them.
    fn reset_after<T>(&mut self, r: Result<T, UndistortError>) -> Result<T, UndistortError> {
        if matches!(r, Err(UndistortError::Corrupt { .. })) {
            self.decoder = None;
        }
        r
    }

    /// The fused path alone (see the module docs and [`fused`]).
    pub fn process_fused(&mut self, jpeg: &[u8], out: &mut [u8]) -> Result<OutputLayout, UndistortError> {
        Ok(self.run_fused(jpeg, Some(out))?.1)
    }

    /// Decodes `jpeg` with the fused path's decoder into its row rings,
    /// without remapping (for benchmarks of its decode-only cost).
    pub fn decode_fused_only(&mut self, jpeg: &[u8]) -> Result<JpegInfo, UndistortError> {
        Ok(self.run_fused(jpeg, None)?.0)
    }

    /// Padded rows of memory behind each plane's ring in the fused plan of
    /// `ss` (empty before its first fused frame); a ring as tall as the
    /// padded plane means whole-plane buffers.
    pub fn ring_rows(&self, ss: Subsampling) -> Vec<usize> {
        self.prepared.get(&ss).and_then(|p| p.fused.as_ref()).map(|f| f.ring_rows()).unwrap_or_default()
    }

    fn run_fused(&mut self, jpeg: &[u8], out: Option<&mut [u8]>) -> Result<(JpegInfo, OutputLayout), UndistortError> {
        let (w, h) = self.size();
        let raw = match &mut self.raw {
            Some(d) => d,
            None => self.raw.insert(RawDecoder::new()?),
        };
        let mut session = raw.begin(jpeg)?;
        let ri = session.info();
        let info = ri.info;
        if (info.width, info.height) != (w, h) {
            return Err(UndistortError::SizeMismatch {
                expected: (w as u32, h as u32),
                got: (info.width as u32, info.height as u32),
            });
        }
        let (k, d, nk, out_ss) = (self.k, self.d, self.new_k, self.chroma.output_for(info.subsampling));
        let p = self.prepared.entry(info.subsampling).or_insert_with(|| prepare(&k, &d, &nk, info.subsampling, out_ss));
        if !p.fused.as_ref().is_some_and(|f| f.fits(&ri)) {
            p.fused = Some(FusedPlan::new(&p.maps, info.subsampling, p.out, w, h, &ri));
        }
        let Some(plan) = p.fused.as_mut() else {
            return Err(UndistortError::Unsupported { what: "fused plan".into() });
        };
        let layout = plan.run(&mut session, &p.maps, p.chroma_pair, out)?;
        session.finish()?;
        Ok((info, layout))
    }

    /// Undistorts the planes [`Undistorter::decode_only`] decoded last (of
    /// subsampling `ss`) into `out` (for benchmarks of the remap alone;
    /// [`Undistorter::process`] is decode then this).
    pub fn remap_decoded(&self, ss: Subsampling, out: &mut [u8]) -> Result<OutputLayout, UndistortError> {
        let (w, h) = self.size();
        let layout = output_layout(w, h, self.output_subsampling(ss));
        if out.len() < layout.len {
            return Err(UndistortError::OutputTooSmall { needed: layout.len, got: out.len() });
        }
        let p = self.prepared.get(&ss).ok_or(UndistortError::Unsupported { what: "plane set".into() })?;
        let planes = if p.chroma_pair && layout.plane_count == 3 { 1 } else { layout.plane_count };
        for i in 0..planes {
            let d = layout.planes[i];
            let dst = &mut out[d.offset as usize..d.offset as usize + (d.stride * d.height) as usize];
            remap_plane(&p.maps[i], &p.srcs[i], dst, d.stride as usize)?;
        }
        if planes == 1 && layout.plane_count == 3 {
            // U and V share their map: one pass for both.
            let (u, v) = (layout.planes[1], layout.planes[2]);
            let (lo, hi) = out.split_at_mut(v.offset as usize);
            let du = &mut lo[u.offset as usize..u.offset as usize + (u.stride * u.height) as usize];
            let dv = &mut hi[..(v.stride * v.height) as usize];
            remap_plane_pair(&p.maps[1], [&p.srcs[1], &p.srcs[2]], [du, dv], u.stride as usize)?;
        }
        Ok(layout)
    }
}

/// Maps and whole-plane source buffers of JPEGs of subsampling `ss`, for
/// output subsampling `out` (same plane count).
fn prepare(k: &Intrinsics, d: &Distortion, nk: &Matrix3<f64>, ss: Subsampling, out: Subsampling) -> Prepared {
    let (w, h) = (k.width as usize, k.height as usize);
    let mut maps = Vec::new();
    let mut srcs = Vec::new();
    let geom = |s: Subsampling, i: usize| {
        let (sub_x, sub_y) = s.factors(i);
        PlaneGeometry { sub_x, sub_y }
    };
    for i in 0..ss.planes() {
        let (pw, ph) = ss.plane_size(i, w, h);
        let (ow, oh) = out.plane_size(i, w, h);
        maps.push(PlaneMap::build_adaptive_between(k, d, nk, geom(ss, i), geom(out, i), ow, oh, MAP_MAX_ERROR_PX));
        srcs.push(SrcPlane::new(pw, ph, if i == 0 { 0 } else { 128 }));
    }
    let chroma_pair = maps.len() == 3 && maps[1] == maps[2];
    Prepared { out, maps, srcs, chroma_pair, fused: None }
}

/// OpenCV's `getOptimalNewCameraMatrix` for the same image size (and no
/// centred principal point): `alpha` 0 keeps only valid pixels, 1 keeps every
/// source pixel.
///
/// The same computation as OpenCV's: a 9 x 9 grid over the image, from
/// `(0, 0)` to `(width, height)`, undistorted to normalised coordinates by 5
/// fixed-point iterations (`undistortPoints`' default); the rectangle
/// inscribed in the grid's border and the one around all of it, each mapped
/// onto the viewport `[0, size - 1]`; `alpha` interpolates the two.
/// `gaitrig-calib`'s tests compare it with OpenCV's own.
pub fn optimal_new_camera_matrix(k: &Intrinsics, d: &Distortion, alpha: f64) -> Result<Matrix3<f64>, UndistortError> {
    const N: usize = 9;
    let (w, h) = (k.width as f64, k.height as f64);
    if k.width < 2 || k.height < 2 || k.fx <= 0.0 || k.fy <= 0.0 {
        return Err(UndistortError::Unsupported {
            what: format!("camera matrix for a {}x{} image", k.width, k.height),
        });
    }
    let undistort5 = |u: f64, v: f64| {
        let (x0, y0) = ((u - k.cx) / k.fx, (v - k.cy) / k.fy);
        let (mut x, mut y) = (x0, y0);
        for _ in 0..5 {
            let r2 = x * x + y * y;
            let icdist = 1.0 / (1.0 + r2 * (d.k1 + r2 * (d.k2 + r2 * d.k3)));
            let dx = 2.0 * d.p1 * x * y + d.p2 * (r2 + 2.0 * x * x);
            let dy = d.p1 * (r2 + 2.0 * y * y) + 2.0 * d.p2 * x * y;
            x = (x0 - dx) * icdist;
            y = (y0 - dy) * icdist;
        }
        (x, y)
    };
    let (mut ix0, mut ix1, mut iy0, mut iy1) = (f64::MIN, f64::MAX, f64::MIN, f64::MAX);
    let (mut ox0, mut ox1, mut oy0, mut oy1) = (f64::MAX, f64::MIN, f64::MAX, f64::MIN);
    for j in 0..N {
        for i in 0..N {
            let (x, y) = undistort5(i as f64 * w / (N - 1) as f64, j as f64 * h / (N - 1) as f64);
            ox0 = ox0.min(x);
            ox1 = ox1.max(x);
            oy0 = oy0.min(y);
            oy1 = oy1.max(y);
            if i == 0 {
                ix0 = ix0.max(x);
            }
            if i == N - 1 {
                ix1 = ix1.min(x);
            }
            if j == 0 {
                iy0 = iy0.max(y);
            }
            if j == N - 1 {
                iy1 = iy1.min(y);
            }
        }
    }
    if !(ix1 > ix0 && iy1 > iy0 && ox1 > ox0 && oy1 > oy0) {
        return Err(UndistortError::Unsupported { what: "lens whose undistorted image folds over itself".into() });
    }
    let (fx0, fy0) = ((w - 1.0) / (ix1 - ix0), (h - 1.0) / (iy1 - iy0));
    let (fx1, fy1) = ((w - 1.0) / (ox1 - ox0), (h - 1.0) / (oy1 - oy0));
    let mix = |a: f64, b: f64| a * (1.0 - alpha) + b * alpha;
    Ok(Matrix3::new(
        mix(fx0, fx1),
        0.0,
        mix(-fx0 * ix0, -fx1 * ox0),
        0.0,
        mix(fy0, fy1),
        mix(-fy0 * iy0, -fy1 * oy0),
        0.0,
        0.0,
        1.0,
    ))
}

#[cfg(test)]
pub(super) mod tests {
    use super::*;
    use proptest::prelude::*;

    /// A colour JPEG of `w` x `h` with detail everywhere (a tinted pattern).
    pub(in crate::undistort) fn jpeg(w: usize, h: usize, ss: turbojpeg::Subsamp, gray: bool) -> Vec<u8> {
        let mut rgb = vec![0u8; w * h * 3];
        for y in 0..h {
            for x in 0..w {
                let v = (((x / 7 + y / 5) % 2) * 160 + (x * 3 + y * 5) % 90) as u8;
                let i = (y * w + x) * 3;
                rgb[i] = v.wrapping_add((x * 255 / w) as u8 / 4);
                rgb[i + 1] = v;
                rgb[i + 2] = v.wrapping_sub((y * 255 / h) as u8 / 4);
            }
        }
        let image = turbojpeg::Image {
            pixels: rgb.as_slice(),
            width: w,
            pitch: w * 3,
            height: h,
            format: turbojpeg::PixelFormat::RGB,
        };
        let ss = if gray { turbojpeg::Subsamp::Gray } else { ss };
        turbojpeg::compress(image, 90, ss).expect("encode").to_vec()
    }

    fn undistorter(w: u32, h: u32) -> Undistorter {
        undistorter_with(w, h, OutputChroma::Source)
    }

    fn undistorter_with(w: u32, h: u32, chroma: OutputChroma) -> Undistorter {
        let k = Intrinsics { cx: w as f64 / 2.0 + 3.0, cy: h as f64 / 2.0 - 2.0, ..Intrinsics::from_hfov(w, h, 80.0) };
        let d = Distortion { k1: -0.15, k2: 0.04, p1: 0.0008, p2: -0.0005, k3: 0.0 };
        let mut nk = k.matrix();
        nk[(0, 0)] *= 0.85;
        nk[(1, 1)] *= 0.85;
        Undistorter::with_chroma(&k, &d, nk, chroma)
    }

    #[test]
    fn fused_output_equals_the_unfused_path_bit_for_bit() {
        let cases = [
            (1280, 720, turbojpeg::Subsamp::Sub2x1, false),
            (1280, 720, turbojpeg::Subsamp::Sub2x2, false),
            (333, 250, turbojpeg::Subsamp::Sub2x2, false),
            (333, 251, turbojpeg::Subsamp::Sub2x1, false),
            (320, 240, turbojpeg::Subsamp::None, false),
            (320, 240, turbojpeg::Subsamp::Sub1x2, false),
            (321, 243, turbojpeg::Subsamp::None, true),
        ];
        for (w, h, ss, gray) in cases {
            let j = jpeg(w, h, ss, gray);
            for chroma in [OutputChroma::Source, OutputChroma::S420, OutputChroma::S422] {
                let mut u = undistorter_with(w as u32, h as u32, chroma);
                let layout = u.layout_for(&j).expect("header");
                let src_ss = u.decode_only(&j).expect("decode").subsampling;
                let out_ss = chroma.output_for(src_ss);
                assert_eq!(layout, output_layout(w, h, out_ss));
                assert_eq!(layout.pixel_format, out_ss.fourcc());
                let mut a = vec![1u8; layout.len];
                let mut b = vec![2u8; layout.len];
                let la = u.process_unfused(&j, &mut a).expect("unfused");
                let lb = u.process_fused(&j, &mut b).expect("fused");
                assert_eq!(la, lb);
                assert!(a == b, "{w}x{h} {ss:?} gray {gray} {chroma:?}: fused output differs");
                // Again, with the rings holding the previous frame.
                let mut c = vec![3u8; layout.len];
                u.process(&j, &mut c).expect("process");
                assert!(a == c, "{w}x{h} {ss:?} {chroma:?}: second fused frame differs");
                assert_eq!(u.fused_fallbacks(), 0);
                let info = u.decode_fused_only(&j).expect("decode only");
                assert_eq!((info.width, info.height), (w, h));
            }
        }
    }

    /// Without a lens, 4:2:0 output chroma from a 4:2:2 JPEG is the rounded
    /// mean of the two source chroma rows it sits between (a 2-tap box), and
    /// luma is the source's.
    #[test]
    fn chroma_420_from_422_without_a_lens_is_a_two_row_box() {
        let (w, h) = (320, 240);
        let j = jpeg(w, h, turbojpeg::Subsamp::Sub2x1, false);
        let k = Intrinsics::from_hfov(w as u32, h as u32, 70.0);
        let mut u = Undistorter::with_chroma(&k, &Distortion::default(), k.matrix(), OutputChroma::S420);
        let mut out = vec![0u8; u.output_len(Subsampling::S422)];
        let layout = u.process(&j, &mut out).expect("process");
        assert_eq!(layout.pixel_format, u32::from_le_bytes(*b"YU12"));
        assert_eq!((layout.planes[1].width, layout.planes[1].height), (w as u32 / 2, h as u32 / 2));
        u.decode_only(&j).expect("decode");
        let src = u.source_planes(Subsampling::S422).expect("planes");
        for y in 0..h {
            for x in 0..w {
                assert_eq!(out[y * w + x], src[0].get(x, y), "Y ({x}, {y})");
            }
        }
        for (c, (p, sp)) in layout.planes.iter().zip(src).enumerate().skip(1) {
            for y in 0..h / 2 {
                for x in 0..w / 2 {
                    let (a, b) = (sp.get(x, 2 * y) as u32, sp.get(x, 2 * y + 1) as u32);
                    let got = out[p.offset as usize + y * p.stride as usize + x] as u32;
                    assert_eq!(got, (a + b + 1) >> 1, "plane {c} ({x}, {y})");
                }
            }
        }
    }

    #[test]
    fn a_720p_frame_goes_through_rings_not_whole_planes() {
        let (w, h) = (1280, 720);
        let j = jpeg(w, h, turbojpeg::Subsamp::Sub2x1, false);
        let mut u = undistorter(w as u32, h as u32);
        let mut out = vec![0u8; u.output_len(Subsampling::S422)];
        u.process_fused(&j, &mut out).expect("fused");
        let rings = u.ring_rows(Subsampling::S422);
        assert_eq!(rings.len(), 3);
        for r in rings {
            assert!(r < h / 2, "ring of {r} rows for {h} rows");
        }
    }

    #[test]
    fn corrupt_frames_are_errors_without_a_second_try() {
        let (w, h) = (320, 240);
        let j = jpeg(w, h, turbojpeg::Subsamp::Sub2x1, false);
        let mut u = undistorter(w as u32, h as u32);
        let mut out = vec![0u8; u.output_len(Subsampling::S422)];
        // Truncated: libjpeg warns (premature end), which is an error on both paths;
        // `process` does not retry it on the unfused path.
        let cut = &j[..j.len() / 2];
        assert!(matches!(u.process_fused(cut, &mut out), Err(UndistortError::Corrupt { .. })));
        assert!(matches!(u.process_unfused(cut, &mut out), Err(UndistortError::Corrupt { .. })));
        assert!(matches!(u.process(cut, &mut out), Err(UndistortError::Corrupt { .. })));
        assert_eq!(u.fused_fallbacks(), 0);
        // Garbage in the entropy-coded data, a broken header, nothing at all.
        let mut bad = j.clone();
        let n = bad.len();
        for (i, b) in bad[n / 3..n / 3 + 200].iter_mut().enumerate() {
            *b = (i * 37) as u8;
        }
        let _ = u.process(&bad, &mut out);
        let mut header = j.clone();
        header[2..40].fill(0xff);
        assert!(u.process(&header, &mut out).is_err());
        assert!(u.process(&[], &mut out).is_err());
        assert!(u.process(&[0xff, 0xd8, 0xff], &mut out).is_err());
        assert_eq!(u.fused_fallbacks(), 0, "corrupt frames are never retried");
        // A good frame after all that decodes as before.
        let mut a = vec![0u8; out.len()];
        u.process_unfused(&j, &mut a).expect("unfused");
        u.process_fused(&j, &mut out).expect("fused after errors");
        assert!(a == out);
        // Wrong size: an error, no second try.
        let other = jpeg(160, 120, turbojpeg::Subsamp::Sub2x1, false);
        let before = u.fused_fallbacks();
        assert!(matches!(u.process(&other, &mut out), Err(UndistortError::SizeMismatch { .. })));
        assert_eq!(u.fused_fallbacks(), before);
    }

    #[test]
    fn rig_file_chroma_is_parsed_and_a_bad_value_names_field_and_file() {
        let shipped = include_str!("../../../../firmware-config/synthetic.toml");
        let path = std::path::Path::new("/etc/gaitrig/rig.toml");
        let cfg = gaitrig_core::config::parse(shipped, path).expect("rig file");
        assert_eq!(cfg.undistort.chroma, OutputChroma::S420, "as shipped");
        // The shipped file without its [undistort] section (up to the next table).
        let start = shipped.find("\n[undistort]\n").expect("the shipped file states [undistort]");
        let end = shipped[start + 1..].find("\n[").map_or(shipped.len(), |i| start + 1 + i);
        let base = &format!("{}{}", &shipped[..start], &shipped[end..]);
        let cfg = gaitrig_core::config::parse(base, path).expect("rig file without [undistort]");
        assert_eq!(cfg.undistort.chroma, OutputChroma::S420, "default");
        for (v, want) in [("420", OutputChroma::S420), ("422", OutputChroma::S422), ("source", OutputChroma::Source)] {
            let cfg = gaitrig_core::config::parse(&format!("{base}\n[undistort]\nchroma = \"{v}\"\n"), path).expect(v);
            assert_eq!(cfg.undistort.chroma, want);
            // It serializes back to the same spelling (rig files are stored in recordings).
            assert_eq!(
                toml::to_string(&cfg.undistort).expect("toml"),
                format!("chroma = \"{v}\"\nstride = \"auto\"\n")
            );
        }
        for (v, want) in [("\"auto\"", stride::Stride::Auto), ("2", stride::Stride::Every(2))] {
            let cfg = gaitrig_core::config::parse(&format!("{base}\n[undistort]\nstride = {v}\n"), path).expect(v);
            assert_eq!(cfg.undistort.stride, want);
        }
        assert_eq!(cfg.undistort.stride, stride::Stride::Auto, "default");
        for bad in ["stride = 0", "stride = \"fast\""] {
            let text = format!("{base}\n[undistort]\n{bad}\n");
            let e = gaitrig_core::config::parse(&text, path).expect_err(bad).to_string();
            assert!(e.contains("/etc/gaitrig/rig.toml") && e.contains("undistort.stride"), "{bad}: {e}");
        }
        for bad in ["chroma = \"411\"", "chroma = 420", "colour = \"420\""] {
            let text = format!("{base}\n[undistort]\n{bad}\n");
            let e = gaitrig_core::config::parse(&text, path).expect_err(bad).to_string();
            let line = text.lines().count();
            assert!(e.contains("/etc/gaitrig/rig.toml") && e.contains(&format!("line {line}")), "{bad}: {e}");
            if bad.starts_with("chroma = \"") {
                assert!(e.contains("undistort.chroma") && e.contains("\"411\""), "{e}");
            }
        }
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(64))]
        /// Replaying the schedule on a ring of the planned size, every row an
        /// output row reads is still in its slot when that row is remapped.
        #[test]
        fn planned_ring_holds_every_row_when_it_is_read(
            height in 8usize..200,
            imcu_pow in 3u32..5,
            spans in proptest::collection::vec((0usize..40, 0usize..30), 8..200),
        ) {
            let imcu = 1usize << imcu_pow;
            let padded = height + remap::PAD_TOP + remap::PAD_BOTTOM;
            let n = spans.len();
            // Output row y reads around source row y * height / n, with a random spread.
            let rows: Vec<(usize, usize)> = spans
                .iter()
                .enumerate()
                .map(|(y, &(below, span))| {
                    let c = y * height / n;
                    let lo = c.saturating_sub(below).min(padded - 1);
                    (lo, (lo + span + 1).min(padded - 1))
                })
                .collect();
            let count = height.div_ceil(imcu);
            let ring = fused::ring_rows_needed(&rows, height, imcu, count);
            let mut slot: Vec<Option<usize>> = vec![None; ring];
            slot[0] = Some(0);
            let mut next = 0;
            let end = height + remap::PAD_TOP;
            let check = |b: usize, next: &mut usize, slot: &[Option<usize>]| -> Result<(), TestCaseError> {
                while *next < n && rows[*next].1 < b {
                    for p in rows[*next].0..=rows[*next].1 {
                        prop_assert_eq!(slot[p % ring], Some(p), "row {} of output row {}", p, *next);
                    }
                    *next += 1;
                }
                Ok(())
            };
            for k in 0..count {
                let (a, b) = ((1 + k * imcu).min(end), (1 + (k + 1) * imcu).min(end));
                for p in a..b {
                    slot[p % ring] = Some(p);
                }
                check(b, &mut next, &slot)?;
            }
            for p in end..end + remap::PAD_BOTTOM {
                slot[p % ring] = Some(p);
            }
            check(end + remap::PAD_BOTTOM, &mut next, &slot)?;
            prop_assert_eq!(next, n);
        }
    }
}
