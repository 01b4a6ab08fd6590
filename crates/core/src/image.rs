//! `ImageHeader`: the versioned, `#[repr(C)]` header of every undistorted
//! frame in shared memory (iceoryx2 user header of the
//! `<prefix>/cam/<id>/image` services; iceoryx2 type name
//! `gaitrig::ImageHeader`; payload `[u8]`).
//!
//! The payload holds the planes of one undistorted image, planar YUV, JFIF
//! full range (BT.601, Y 0..255, black = Y 0 / U,V 128), with the chroma
//! subsampling the rig file's `[undistort] chroma` chooses
//! ([`OutputChroma`](crate::config::undistort::OutputChroma)): 4:2:0 (`YU12`, the default) or 4:2:2 (`422P`)
//! whatever the camera's JPEG had, or the JPEG's own; a grey JPEG gives a
//! `GREY` image. Chroma siting is JPEG's (and MPEG-1's): each chroma sample is
//! centred in its block of luma samples (2x2 for 4:2:0, 2x1 for 4:2:2).
//! Readers must take the format from `pixel_format` and the plane geometry
//! from `planes` ([`ImageHeader::subsampling`]). Pixels that see no part of
//! the camera image are black. Native byte order (little-endian), no padding,
//! 176 bytes, alignment 8. Version 1 has always allowed every listed
//! `pixel_format`; what `gaitd` publishes by default changed from `422P` to
//! `YU12` without a layout change.
//!
//! | offset | type          | field                 | meaning |
//! |-------:|---------------|-----------------------|---------|
//! | 0      | u32           | `magic`               | `0x4D495247` ("GRIM" in memory order) |
//! | 4      | u16           | `version`             | [`IMAGE_HEADER_VERSION`] (1) |
//! | 6      | u16           | `header_len`          | 176 |
//! | 8      | u64           | `sequence`            | sequence of the camera frame it came from |
//! | 16     | u64           | `capture_mono_ns`     | capture time of that frame, CLOCK_MONOTONIC ns |
//! | 24     | i64           | `capture_realtime_ns` | the same on CLOCK_REALTIME |
//! | 32     | u64           | `done_mono_ns`        | when undistortion finished, CLOCK_MONOTONIC ns |
//! | 40     | u32           | `width`               | image (luma) width, px |
//! | 44     | u32           | `height`              | image (luma) height, px |
//! | 48     | u32           | `pixel_format`        | fourcc: `YU12` (4:2:0, I420: Y, then U and V of `ceil(w/2)` x `ceil(h/2)`), `422P` (4:2:2: U, V `ceil(w/2)` x `h`), `444P`, `440P` (U, V `w` x `ceil(h/2)`), `GREY` (Y only) |
//! | 52     | u32           | `payload_len`         | bytes of the payload used by the planes |
//! | 56     | u32           | `flags`               | the camera frame's [`flags`](crate::frame::flags) |
//! | 60     | u32           | `dropped_before`      | undistorted frames of this camera dropped since the previous image |
//! | 64     | u16           | `camera_index`        | camera index in the rig |
//! | 66     | u16           | `plane_count`         | 1 (grey) or 3 (Y, U, V) |
//! | 68     | u32           | `reserved`            | zero |
//! | 72     | [u8; 24]      | `camera_id`           | camera id, UTF-8, NUL-padded |
//! | 96     | 3 x [`PlaneDesc`] | `planes`          | per plane: `offset`, `stride`, `width`, `height` (u32 each) |
//! | 144    | f64 x 4       | `fx`, `fy`, `cx`, `cy`| pinhole intrinsics of the undistorted image, px |
//!
//! Plane `i` starts `planes[i].offset` bytes into the payload; row `y` of it at
//! `offset + y * stride`. Unused plane entries are zero. Invariants (checked
//! by [`ImageHeader::validate`]): `pixel_format` is one of the listed
//! fourccs, `plane_count` and each plane's size are the ones it implies for
//! `width` x `height`; planes lie inside `payload_len` (and do not overlap);
//! the image is distortion-free with camera matrix `[[fx 0 cx] [0 fy cy] [0 0 1]]`.
//!
//! ```
//! use gaitrig_core::image::{ImageHeader, IMAGE_HEADER_VERSION};
//! use gaitrig_core::image::{Subsampling, output_layout};
//! let mut h = ImageHeader::new("cam0", 0);
//! assert_eq!(std::mem::size_of::<ImageHeader>(), 176);
//! assert_eq!(h.version, IMAGE_HEADER_VERSION);
//! assert!(h.validate().is_err()); // no pixel format yet
//! h.set_layout(64, 48, &output_layout(64, 48, Subsampling::S420));
//! assert_eq!(h.subsampling(), Some(Subsampling::S420));
//! assert_eq!((h.planes[2].offset, h.planes[2].width, h.planes[2].height), (64 * 48 + 32 * 24, 32, 24));
//! assert!(h.validate().is_ok());
//! ```

use iceoryx2_bb_derive_macros::ZeroCopySend;
use iceoryx2_bb_elementary_traits::zero_copy_send::ZeroCopySend;

use crate::frame::{CAMERA_ID_LEN, Preamble, PreambleMismatch};

/// The header's magic number ("GRIM").
pub const IMAGE_MAGIC: u32 = 0x4D49_5247;
/// The header's current version.
pub const IMAGE_HEADER_VERSION: u16 = 1;

/// Chroma subsampling of a JPEG, as planes and factors.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Subsampling {
    /// 4:4:4, three full planes.
    S444,
    /// 4:2:2, chroma halved horizontally (what UVC webcams send).
    S422,
    /// 4:2:0, chroma halved in both directions.
    S420,
    /// 4:4:0, chroma halved vertically.
    S440,
    /// Grayscale, one plane.
    Gray,
}

impl Subsampling {
    /// Subsampling factors `(x, y)` of plane `i` (0 = Y).
    pub fn factors(self, plane: usize) -> (u32, u32) {
        if plane == 0 {
            return (1, 1);
        }
        match self {
            Subsampling::S444 | Subsampling::Gray => (1, 1),
            Subsampling::S422 => (2, 1),
            Subsampling::S420 => (2, 2),
            Subsampling::S440 => (1, 2),
        }
    }

    /// Number of planes.
    pub fn planes(self) -> usize {
        if self == Subsampling::Gray { 1 } else { 3 }
    }

    /// Plane `i`'s size for an image of `w` x `h`.
    pub fn plane_size(self, plane: usize, w: usize, h: usize) -> (usize, usize) {
        let (sx, sy) = self.factors(plane);
        (w.div_ceil(sx as usize), h.div_ceil(sy as usize))
    }

    /// The fourcc that names the planar output layout (V4L2 names where V4L2
    /// has one: `YU12` I420, `422P`, `GREY`; `444P` and `440P` are ours).
    pub fn fourcc(self) -> u32 {
        u32::from_le_bytes(*match self {
            Subsampling::S420 => b"YU12",
            Subsampling::S422 => b"422P",
            Subsampling::S444 => b"444P",
            Subsampling::S440 => b"440P",
            Subsampling::Gray => b"GREY",
        })
    }

    /// The subsampling a fourcc of [`Subsampling::fourcc`] names.
    pub fn from_fourcc(fourcc: u32) -> Option<Subsampling> {
        [Subsampling::S420, Subsampling::S422, Subsampling::S444, Subsampling::S440, Subsampling::Gray]
            .into_iter()
            .find(|s| s.fourcc() == fourcc)
    }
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

/// Where one plane lies in the payload.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, ZeroCopySend)]
#[type_name("gaitrig::PlaneDesc")]
#[repr(C)]
pub struct PlaneDesc {
    /// Offset of the plane's first row in the payload, bytes.
    pub offset: u32,
    /// Bytes per row.
    pub stride: u32,
    /// Samples per row.
    pub width: u32,
    /// Rows.
    pub height: u32,
}

/// The header of an undistorted image; see the module docs.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("gaitrig::ImageHeader")]
#[repr(C)]
pub struct ImageHeader {
    /// [`IMAGE_MAGIC`].
    pub magic: u32,
    /// [`IMAGE_HEADER_VERSION`].
    pub version: u16,
    /// `size_of::<ImageHeader>()`.
    pub header_len: u16,
    /// Camera frame sequence.
    pub sequence: u64,
    /// Capture time, CLOCK_MONOTONIC ns.
    pub capture_mono_ns: u64,
    /// Capture time, CLOCK_REALTIME ns.
    pub capture_realtime_ns: i64,
    /// Undistortion finished, CLOCK_MONOTONIC ns.
    pub done_mono_ns: u64,
    /// Luma width, px.
    pub width: u32,
    /// Luma height, px.
    pub height: u32,
    /// Planar layout fourcc.
    pub pixel_format: u32,
    /// Payload bytes used.
    pub payload_len: u32,
    /// Camera frame flags.
    pub flags: u32,
    /// Undistorted frames dropped since the previous image of this camera.
    pub dropped_before: u32,
    /// Camera index.
    pub camera_index: u16,
    /// Number of planes.
    pub plane_count: u16,
    /// Zero.
    pub reserved: u32,
    /// Camera id, NUL-padded.
    pub camera_id: [u8; CAMERA_ID_LEN],
    /// Plane layout.
    pub planes: [PlaneDesc; 3],
    /// Undistorted focal length x, px.
    pub fx: f64,
    /// Undistorted focal length y, px.
    pub fy: f64,
    /// Undistorted principal point x, px.
    pub cx: f64,
    /// Undistorted principal point y, px.
    pub cy: f64,
}

impl ImageHeader {
    /// The chroma subsampling `pixel_format` names, `None` for an unknown fourcc.
    pub fn subsampling(&self) -> Option<Subsampling> {
        Subsampling::from_fourcc(self.pixel_format)
    }

    /// Sets size, pixel format, payload length and planes from an output layout.
    pub fn set_layout(&mut self, width: u32, height: u32, layout: &OutputLayout) {
        self.width = width;
        self.height = height;
        self.pixel_format = layout.pixel_format;
        self.payload_len = layout.len as u32;
        self.plane_count = layout.plane_count as u16;
        self.planes = layout.planes;
    }
}

/// Errors of image header validation.
#[derive(Debug, thiserror::Error, PartialEq, Eq)]
pub enum ImageHeaderError {
    /// Wrong magic.
    #[error("image header magic is {found:#010x}, expected {IMAGE_MAGIC:#010x}")]
    Magic {
        /// Found.
        found: u32,
    },
    /// Other version.
    #[error("image header version {found} is not supported (this build reads version {IMAGE_HEADER_VERSION})")]
    Version {
        /// Found.
        found: u16,
    },
    /// Wrong length.
    #[error("image header says it is {found} bytes, expected {expected}")]
    Length {
        /// Found.
        found: u16,
        /// What this build uses.
        expected: u16,
    },
    /// Unknown pixel format.
    #[error("image pixel format {found:#010x} is none of YU12, 422P, 444P, 440P, GREY")]
    PixelFormat {
        /// Found.
        found: u32,
    },
    /// Plane count or a plane's size is not what the pixel format implies.
    #[error(
        "image plane {plane} is {got:?} (width x height, of {planes} planes), the {format} format implies {expected:?}"
    )]
    Geometry {
        /// Plane index.
        plane: usize,
        /// Planes in the header.
        planes: u16,
        /// The format's name.
        format: String,
        /// The header's plane size.
        got: (u32, u32),
        /// The size the format implies.
        expected: (u32, u32),
    },
    /// Rows shorter than the plane.
    #[error("image plane {plane} has stride {stride}, below its width {width}")]
    Stride {
        /// Plane index.
        plane: usize,
        /// Stride.
        stride: u32,
        /// Width.
        width: u32,
    },
    /// A plane starts inside the previous one.
    #[error("image plane {plane} starts at byte {offset}, inside the previous plane (which ends at {prev_end})")]
    Overlap {
        /// Plane index.
        plane: usize,
        /// Its offset.
        offset: u32,
        /// End of the previous plane.
        prev_end: u64,
    },
    /// Planes outside the payload.
    #[error("image plane {plane} ends at byte {end}, beyond the payload of {payload_len} bytes")]
    Plane {
        /// Plane index.
        plane: usize,
        /// End offset.
        end: u64,
        /// Payload length.
        payload_len: u32,
    },
}

impl From<PreambleMismatch> for ImageHeaderError {
    fn from(m: PreambleMismatch) -> Self {
        match m {
            PreambleMismatch::Magic(found) => ImageHeaderError::Magic { found },
            PreambleMismatch::Version(found) => ImageHeaderError::Version { found },
            PreambleMismatch::Length { found, expected } => ImageHeaderError::Length { found, expected },
        }
    }
}

impl Default for ImageHeader {
    fn default() -> Self {
        ImageHeader::new("", 0)
    }
}

impl ImageHeader {
    /// A zeroed header with magic, version and length set.
    pub fn new(camera_id: &str, camera_index: u16) -> ImageHeader {
        let id = crate::frame::pack_camera_id(camera_id);
        ImageHeader {
            magic: IMAGE_MAGIC,
            version: IMAGE_HEADER_VERSION,
            header_len: std::mem::size_of::<ImageHeader>() as u16,
            sequence: 0,
            capture_mono_ns: 0,
            capture_realtime_ns: 0,
            done_mono_ns: 0,
            width: 0,
            height: 0,
            pixel_format: 0,
            payload_len: 0,
            flags: 0,
            dropped_before: 0,
            camera_index,
            plane_count: 0,
            reserved: 0,
            camera_id: id,
            planes: [PlaneDesc::default(); 3],
            fx: 0.0,
            fy: 0.0,
            cx: 0.0,
            cy: 0.0,
        }
    }

    /// Checks magic, version, length, that the pixel format is known and the
    /// planes have the sizes it implies, and that planes lie inside the
    /// payload, in order, without overlapping.
    pub fn validate(&self) -> Result<(), ImageHeaderError> {
        let expected = Preamble {
            magic: IMAGE_MAGIC,
            version: IMAGE_HEADER_VERSION,
            header_len: std::mem::size_of::<ImageHeader>() as u16,
        };
        Preamble { magic: self.magic, version: self.version, header_len: self.header_len }.check(expected)?;
        let ss = self.subsampling().ok_or(ImageHeaderError::PixelFormat { found: self.pixel_format })?;
        let format = String::from_utf8_lossy(&self.pixel_format.to_le_bytes()).into_owned();
        for i in 0..3 {
            let expected = if i < ss.planes() {
                let (w, h) = ss.plane_size(i, self.width as usize, self.height as usize);
                (w as u32, h as u32)
            } else {
                (0, 0)
            };
            let got = (self.planes[i].width, self.planes[i].height);
            if got != expected || self.plane_count as usize != ss.planes() {
                return Err(ImageHeaderError::Geometry {
                    plane: i,
                    planes: self.plane_count,
                    format: format.clone(),
                    got,
                    expected,
                });
            }
        }
        for (i, p) in self.planes.iter().enumerate().take(self.plane_count as usize) {
            let end = if p.height == 0 {
                p.offset as u64
            } else {
                p.offset as u64 + p.stride as u64 * (p.height as u64 - 1) + p.width as u64
            };
            if end > self.payload_len as u64 {
                return Err(ImageHeaderError::Plane { plane: i, end, payload_len: self.payload_len });
            }
            if p.stride < p.width {
                return Err(ImageHeaderError::Stride { plane: i, stride: p.stride, width: p.width });
            }
            if i > 0 {
                let q = self.planes[i - 1];
                let prev_end = q.offset as u64 + q.stride as u64 * q.height as u64;
                if (p.offset as u64) < prev_end && p.height > 0 {
                    return Err(ImageHeaderError::Overlap { plane: i, offset: p.offset, prev_end });
                }
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::mem::offset_of;

    #[test]
    fn layout_matches_the_documented_table() {
        assert_eq!(std::mem::size_of::<ImageHeader>(), 176);
        assert_eq!(std::mem::align_of::<ImageHeader>(), 8);
        assert_eq!(offset_of!(ImageHeader, done_mono_ns), 32);
        assert_eq!(offset_of!(ImageHeader, pixel_format), 48);
        assert_eq!(offset_of!(ImageHeader, dropped_before), 60);
        assert_eq!(offset_of!(ImageHeader, plane_count), 66);
        assert_eq!(offset_of!(ImageHeader, camera_id), 72);
        assert_eq!(offset_of!(ImageHeader, planes), 96);
        assert_eq!(offset_of!(ImageHeader, fx), 144);
        assert_eq!(offset_of!(ImageHeader, cy), 168);
    }

    #[test]
    fn planes_beyond_the_payload_are_rejected() {
        let mut h = ImageHeader::new("c", 0);
        h.set_layout(10, 10, &output_layout(10, 10, Subsampling::Gray));
        h.payload_len = 99;
        assert!(matches!(h.validate(), Err(ImageHeaderError::Plane { plane: 0, end: 100, .. })));
        h.payload_len = 100;
        assert!(h.validate().is_ok());
    }

    #[test]
    fn both_output_formats_validate_and_wrong_geometry_is_rejected() {
        use output_layout;
        for (ss, chroma) in [(Subsampling::S420, (960, 540)), (Subsampling::S422, (960, 1080))] {
            let mut h = ImageHeader::new("c", 0);
            h.set_layout(1920, 1080, &output_layout(1920, 1080, ss));
            h.validate().expect("valid");
            assert_eq!(h.subsampling(), Some(ss));
            assert_eq!((h.planes[1].width, h.planes[1].height), chroma);
            // The other format's fourcc with these planes is wrong.
            let other = if ss == Subsampling::S420 { Subsampling::S422 } else { Subsampling::S420 };
            let mut bad = h;
            bad.pixel_format = other.fourcc();
            assert!(matches!(bad.validate(), Err(ImageHeaderError::Geometry { plane: 1, .. })), "{ss:?}");
            let mut bad = h;
            bad.pixel_format = u32::from_le_bytes(*b"NV12");
            assert!(matches!(bad.validate(), Err(ImageHeaderError::PixelFormat { .. })));
            let mut bad = h;
            bad.planes[2].offset = bad.planes[1].offset + 1;
            assert!(matches!(bad.validate(), Err(ImageHeaderError::Overlap { plane: 2, .. })));
            let mut bad = h;
            bad.header_len = 100;
            assert!(matches!(bad.validate(), Err(ImageHeaderError::Length { found: 100, expected: 176 })));
        }
    }
}
