//! `ImageHeader`: the versioned, `#[repr(C)]` header of every undistorted
//! frame in shared memory (iceoryx2 user header of the
//! `<prefix>/cam/<id>/image` services; iceoryx2 type name
//! `gaitrig::ImageHeader`; payload `[u8]`).
//!
//! The payload holds the planes of one undistorted image, planar YUV with the
//! chroma subsampling the camera's JPEG had (UVC webcams: 4:2:2), JFIF full
//! range (BT.601, Y 0..255, black = Y 0 / U,V 128). Pixels that see no part of
//! the camera image are black. Native byte order (little-endian), no padding,
//! 176 bytes, alignment 8.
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
//! | 48     | u32           | `pixel_format`        | fourcc: `422P` (4:2:2), `YU12` (4:2:0), `444P`, `440P`, `GREY` |
//! | 52     | u32           | `payload_len`         | bytes of the payload used by the planes |
//! | 56     | u32           | `flags`               | the camera frame's [`flags`](crate::publish::header::flags) |
//! | 60     | u32           | `dropped_before`      | undistorted frames of this camera dropped since the previous image |
//! | 64     | u16           | `camera_index`        | camera index in the rig |
//! | 66     | u16           | `plane_count`         | 1 (grey) or 3 (Y, U, V) |
//! | 68     | u32           | `reserved`            | zero |
//! | 72     | [u8; 24]      | `camera_id`           | camera id, UTF-8, NUL-padded |
//! | 96     | 3 x [`PlaneDesc`] | `planes`          | per plane: `offset`, `stride`, `width`, `height` (u32 each) |
//! | 144    | f64 x 4       | `fx`, `fy`, `cx`, `cy`| pinhole intrinsics of the undistorted image, px |
//!
//! Plane `i` starts `planes[i].offset` bytes into the payload; row `y` of it at
//! `offset + y * stride`. Unused plane entries are zero. Invariants: planes do
//! not overlap and lie inside `payload_len`; the image is distortion-free with
//! camera matrix `[[fx 0 cx] [0 fy cy] [0 0 1]]`.
//!
//! ```
//! use gaitrig::calib::undistort::image::{ImageHeader, IMAGE_HEADER_VERSION};
//! let h = ImageHeader::new("cam0", 0);
//! assert_eq!(std::mem::size_of::<ImageHeader>(), 176);
//! assert_eq!(h.version, IMAGE_HEADER_VERSION);
//! assert!(h.validate().is_ok());
//! ```

use iceoryx2::prelude::ZeroCopySend;

use crate::publish::header::CAMERA_ID_LEN;

/// The header's magic number ("GRIM").
pub const IMAGE_MAGIC: u32 = 0x4D49_5247;
/// The header's current version.
pub const IMAGE_HEADER_VERSION: u16 = 1;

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

impl Default for ImageHeader {
    fn default() -> Self {
        ImageHeader::new("", 0)
    }
}

impl ImageHeader {
    /// A zeroed header with magic, version and length set.
    pub fn new(camera_id: &str, camera_index: u16) -> ImageHeader {
        let id = crate::publish::header::pack_camera_id(camera_id);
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

    /// Checks magic, version and that planes lie inside the payload.
    pub fn validate(&self) -> Result<(), ImageHeaderError> {
        if self.magic != IMAGE_MAGIC {
            return Err(ImageHeaderError::Magic { found: self.magic });
        }
        if self.version != IMAGE_HEADER_VERSION {
            return Err(ImageHeaderError::Version { found: self.version });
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
        h.plane_count = 1;
        h.planes[0] = PlaneDesc { offset: 0, stride: 10, width: 10, height: 10 };
        h.payload_len = 99;
        assert!(matches!(h.validate(), Err(ImageHeaderError::Plane { plane: 0, end: 100, .. })));
        h.payload_len = 100;
        assert!(h.validate().is_ok());
    }
}
