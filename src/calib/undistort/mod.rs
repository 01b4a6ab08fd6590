//! Real-time undistortion: MJPEG frame -> planar YUV, each plane remapped
//! through the camera's undistortion map straight into an output buffer (a
//! loaned shared-memory sample on `<prefix>/cam/<id>/image`).
//!
//! Pipeline per frame ([`Undistorter::process`]): libjpeg-turbo decodes the
//! JPEG into per-camera preallocated source planes ([`jpeg`]); each plane is
//! remapped with bilinear interpolation ([`remap`]) through a coarse map
//! ([`map`]) evaluated on the fly, into the output buffer, laid out as
//! described by [`image::ImageHeader`]. The maps are built once per camera
//! from its calibration and a chosen `alpha` (OpenCV's
//! `getOptimalNewCameraMatrix`: 0 = only valid pixels, 1 = all source pixels).
//! [`pool`] runs it on worker threads behind a [`crate::daemon::tap::FrameTap`].
//!
//! ```
//! use gaitrig::calib::model::{Distortion, Intrinsics};
//! use gaitrig::calib::undistort::Undistorter;
//! let k = Intrinsics::from_hfov(64, 32, 70.0);
//! let d = Distortion { k1: -0.1, ..Default::default() };
//! let u = Undistorter::new(&k, &d, k.matrix());
//! // 4:2:2 output: Y 64x32 + U, V 32x32 each.
//! assert_eq!(u.output_len(gaitrig::calib::undistort::jpeg::Subsampling::S422), 64 * 32 * 2);
//! ```

pub mod daemon;
pub mod image;
pub mod jpeg;
pub mod map;
pub mod pool;
pub mod remap;
pub mod shm;

use std::collections::HashMap;

use nalgebra::Matrix3;

use crate::calib::model::{Distortion, Intrinsics};
use image::PlaneDesc;
use jpeg::{JpegDecoder, JpegInfo, Subsampling};
use map::{PlaneGeometry, PlaneMap};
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
    /// OpenCV failed.
    #[error("OpenCV: {0}")]
    OpenCv(#[from] opencv::Error),
}

/// Where the planes of one output image lie.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct OutputLayout {
    /// Planar fourcc.
    pub pixel_format: u32,
    /// Number of planes.
    pub plane_count: usize,
    /// The planes.
    pub planes: [PlaneDesc; 3],
    /// Bytes used.
    pub len: usize,
}

/// Output layout for an image: planes back to back, rows unpadded.
pub fn output_layout(width: usize, height: usize, ss: Subsampling) -> OutputLayout {
    let mut planes = [PlaneDesc::default(); 3];
    let mut off = 0usize;
    for (i, p) in planes.iter_mut().enumerate().take(ss.planes()) {
        let (w, h) = ss.plane_size(i, width, height);
        *p = PlaneDesc { offset: off as u32, stride: w as u32, width: w as u32, height: h as u32 };
        off += w * h;
    }
    OutputLayout { pixel_format: ss.fourcc(), plane_count: ss.planes(), planes, len: off }
}

#[derive(Debug)]
struct Prepared {
    maps: Vec<PlaneMap>,
    srcs: Vec<SrcPlane>,
    /// Planes 1 and 2 have the same map (remapped in one pass).
    chroma_pair: bool,
}

/// One camera's undistortion: maps, decoder and source planes, built once.
#[derive(Debug)]
pub struct Undistorter {
    k: Intrinsics,
    d: Distortion,
    new_k: Matrix3<f64>,
    prepared: HashMap<Subsampling, Prepared>,
    decoder: Option<JpegDecoder>,
}

impl Undistorter {
    /// An undistorter for frames of `k.width` x `k.height` with lens `d`,
    /// producing images with camera matrix `new_k` of the same size. Maps and
    /// buffers for 4:2:2 (the UVC format) are built now; other subsamplings on
    /// their first frame.
    pub fn new(k: &Intrinsics, d: &Distortion, new_k: Matrix3<f64>) -> Undistorter {
        let mut u = Undistorter { k: *k, d: *d, new_k, prepared: HashMap::new(), decoder: None };
        u.prepare(Subsampling::S422);
        u
    }

    /// The undistorted image's camera matrix.
    pub fn new_camera_matrix(&self) -> &Matrix3<f64> {
        &self.new_k
    }

    /// Image size `(width, height)`.
    pub fn size(&self) -> (usize, usize) {
        (self.k.width as usize, self.k.height as usize)
    }

    /// Bytes of an output image.
    pub fn output_len(&self, ss: Subsampling) -> usize {
        let (w, h) = self.size();
        output_layout(w, h, ss).len
    }

    fn prepare(&mut self, ss: Subsampling) -> &mut Prepared {
        let (w, h) = (self.k.width as usize, self.k.height as usize);
        let (k, d, nk) = (self.k, self.d, self.new_k);
        self.prepared.entry(ss).or_insert_with(|| {
            let mut maps = Vec::new();
            let mut srcs = Vec::new();
            for i in 0..ss.planes() {
                let (sx, sy) = ss.factors(i);
                let (pw, ph) = ss.plane_size(i, w, h);
                maps.push(PlaneMap::build_adaptive(
                    &k,
                    &d,
                    &nk,
                    PlaneGeometry { sub_x: sx, sub_y: sy },
                    pw,
                    ph,
                    MAP_MAX_ERROR_PX,
                ));
                srcs.push(SrcPlane::new(pw, ph, if i == 0 { 0 } else { 128 }));
            }
            let chroma_pair = maps.len() == 3 && maps[1] == maps[2];
            Prepared { maps, srcs, chroma_pair }
        })
    }

    /// The maps of each plane for a subsampling (for references and tests).
    pub fn maps(&mut self, ss: Subsampling) -> &[PlaneMap] {
        &self.prepare(ss).maps
    }

    /// Decodes `jpeg` into the source planes (without remapping); for
    /// benchmarks of the decode-only cost and for tests.
    pub fn decode_only(&mut self, jpeg: &[u8]) -> Result<JpegInfo, UndistortError> {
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
        let info = self.check(jpeg)?;
        Ok(output_layout(info.width, info.height, info.subsampling))
    }

    /// The decoded source planes of the last frame.
    pub fn source_planes(&self, ss: Subsampling) -> Option<&[SrcPlane]> {
        self.prepared.get(&ss).map(|p| p.srcs.as_slice())
    }

    /// Decodes and undistorts one JPEG frame into `out`, returning the layout
    /// written. Nothing is allocated unless the frame's subsampling is new.
    pub fn process(&mut self, jpeg: &[u8], out: &mut [u8]) -> Result<OutputLayout, UndistortError> {
        let info = self.decode_only(jpeg)?;
        self.remap_decoded(info.subsampling, out)
    }

    /// Undistorts the planes [`Undistorter::decode_only`] decoded last (of
    /// subsampling `ss`) into `out` (for benchmarks of the remap alone;
    /// [`Undistorter::process`] is decode then this).
    pub fn remap_decoded(&self, ss: Subsampling, out: &mut [u8]) -> Result<OutputLayout, UndistortError> {
        let (w, h) = self.size();
        let layout = output_layout(w, h, ss);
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

/// OpenCV's `getOptimalNewCameraMatrix` for the same image size: `alpha` 0
/// keeps only valid pixels, 1 keeps every source pixel.
pub fn optimal_new_camera_matrix(k: &Intrinsics, d: &Distortion, alpha: f64) -> Result<Matrix3<f64>, UndistortError> {
    use opencv::core::{Mat, Rect, Size};
    use opencv::prelude::*;
    let km = Mat::from_slice_2d(&[[k.fx, 0.0, k.cx], [0.0, k.fy, k.cy], [0.0, 0.0, 1.0]])?;
    let darr = d.as_array();
    let dm = Mat::from_slice(&darr)?;
    let size = Size::new(k.width as i32, k.height as i32);
    let mut roi = Rect::default();
    let nk = opencv::calib3d::get_optimal_new_camera_matrix(&km, &dm, size, alpha, size, Some(&mut roi), false)?;
    let mut m = Matrix3::zeros();
    for r in 0..3 {
        for c in 0..3 {
            m[(r, c)] = *nk.at_2d::<f64>(r as i32, c as i32)?;
        }
    }
    Ok(m)
}
