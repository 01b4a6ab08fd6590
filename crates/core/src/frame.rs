//! `FrameHeader`: the versioned, `#[repr(C)]` header of every camera frame in
//! shared memory (iceoryx2 user header of the `gaitrig/cam/<id>/mjpeg` services).
//!
//! The payload is a byte slice (`[u8]`, iceoryx2 type name `u8`) holding the
//! frame exactly as the camera sent it (MJPEG: one JFIF/JPEG image), of
//! `payload_len` bytes. A client in another language reads the header with
//! this layout (native byte order, little-endian on the lab PC; no padding;
//! 96 bytes; alignment 8). Its iceoryx2 type name is `gaitrig::FrameHeader`.
//!
//! | offset | type     | field                 | meaning |
//! |-------:|----------|-----------------------|---------|
//! | 0      | u32      | `magic`               | `0x4D415247` ("GRAM" in memory order) |
//! | 4      | u16      | `version`             | header version, [`FRAME_HEADER_VERSION`] (1) |
//! | 6      | u16      | `header_len`          | `size_of::<FrameHeader>()` = 96 |
//! | 8      | u64      | `sequence`            | the camera's frame sequence (V4L2 `sequence`, widened); a gap means lost frames |
//! | 16     | u64      | `capture_mono_ns`     | capture time, CLOCK_MONOTONIC ns (V4L2 SOE stamp for UVC) |
//! | 24     | i64      | `capture_realtime_ns` | the same instant on CLOCK_REALTIME, ns since the Unix epoch |
//! | 32     | u64      | `publish_mono_ns`     | when the capture thread had the frame in hand (start of publishing), CLOCK_MONOTONIC ns |
//! | 40     | u32      | `width`               | image width, px |
//! | 44     | u32      | `height`              | image height, px |
//! | 48     | u32      | `fourcc`              | pixel format, V4L2 fourcc (`MJPG` = 0x47504A4D) |
//! | 52     | u32      | `payload_len`         | payload bytes (the V4L2 `bytesused`) |
//! | 56     | u32      | `flags`               | bit set, see [`flags`] |
//! | 60     | u32      | `lost_before`         | frames lost (sequence gap) between the previous published frame and this one |
//! | 64     | u16      | `camera_index`        | index of the camera in the rig configuration |
//! | 66     | u16      | `reserved0`           | zero |
//! | 68     | u32      | `reserved1`           | zero |
//! | 72     | [u8; 24] | `camera_id`           | the camera id from the configuration, UTF-8, NUL-padded |
//!
//! Invariants: `magic` and `version` identify the layout; a reader must reject
//! other values. Per camera, `sequence` and `capture_mono_ns` strictly
//! increase within one stream; `lost_before` > 0 exactly when `sequence`
//! skipped. Fields are only ever added at the end, with a new version.
//!
//! ```
//! use gaitrig_core::frame::{FrameHeader, FRAME_HEADER_VERSION, flags};
//! let mut h = FrameHeader::new("cam0", 0);
//! h.sequence = 7;
//! h.flags = flags::SYNTHETIC | flags::TS_SOE;
//! assert_eq!(std::mem::size_of::<FrameHeader>(), 96);
//! assert!(h.validate().is_ok());
//! assert_eq!(h.camera_id_str(), "cam0");
//! assert_eq!(h.version, FRAME_HEADER_VERSION);
//! ```

use crate::clock::MonoNs;
use iceoryx2_bb_derive_macros::ZeroCopySend;
use iceoryx2_bb_elementary_traits::zero_copy_send::ZeroCopySend;

/// The header's magic number.
pub const FRAME_MAGIC: u32 = 0x4D41_5247;
/// The header's current version.
pub const FRAME_HEADER_VERSION: u16 = 1;
/// The V4L2 fourcc of MJPEG.
pub const FOURCC_MJPG: u32 = u32::from_le_bytes(*b"MJPG");
/// Longest camera id the header carries.
pub const CAMERA_ID_LEN: usize = 24;

/// Bits of [`FrameHeader::flags`].
pub mod flags {
    /// The frame comes from a replayed recording, not a live camera.
    pub const REPLAY: u32 = 1 << 0;
    /// The frame comes from the synthetic rig.
    pub const SYNTHETIC: u32 = 1 << 1;
    /// The capture timestamp marks the start of exposure/first packet (V4L2 `TSTAMP_SRC_SOE`).
    pub const TS_SOE: u32 = 1 << 2;
    /// The capture timestamp marks the end of frame (V4L2 `TSTAMP_SRC_EOF`).
    pub const TS_EOF: u32 = 1 << 3;
    /// The driver flagged the buffer as erroneous (V4L2 `BUF_FLAG_ERROR`); the payload may be damaged.
    pub const DRIVER_ERROR: u32 = 1 << 4;
    /// The frame came from an emulated V4L2 device.
    pub const EMULATED: u32 = 1 << 5;
}

/// The header of a frame in shared memory; see the module docs for the layout.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ZeroCopySend)]
#[type_name("gaitrig::FrameHeader")]
#[repr(C)]
pub struct FrameHeader {
    /// [`FRAME_MAGIC`].
    pub magic: u32,
    /// [`FRAME_HEADER_VERSION`].
    pub version: u16,
    /// `size_of::<FrameHeader>()`.
    pub header_len: u16,
    /// Camera frame sequence.
    pub sequence: u64,
    /// Capture time, CLOCK_MONOTONIC ns.
    pub capture_mono_ns: u64,
    /// Capture time, CLOCK_REALTIME ns since the epoch.
    pub capture_realtime_ns: i64,
    /// Publish time, CLOCK_MONOTONIC ns.
    pub publish_mono_ns: u64,
    /// Width, px.
    pub width: u32,
    /// Height, px.
    pub height: u32,
    /// V4L2 fourcc.
    pub fourcc: u32,
    /// Payload length, bytes.
    pub payload_len: u32,
    /// [`flags`] bits.
    pub flags: u32,
    /// Frames lost just before this one.
    pub lost_before: u32,
    /// Camera index in the rig.
    pub camera_index: u16,
    /// Zero.
    pub reserved0: u16,
    /// Zero.
    pub reserved1: u32,
    /// Camera id, UTF-8, NUL-padded.
    pub camera_id: [u8; CAMERA_ID_LEN],
}

/// Errors of header validation.
#[derive(Debug, thiserror::Error, PartialEq, Eq)]
pub enum HeaderError {
    /// Wrong magic number.
    #[error("frame header magic is {found:#010x}, expected {FRAME_MAGIC:#010x}")]
    Magic {
        /// What was found.
        found: u32,
    },
    /// Unsupported version.
    #[error("frame header version {found} is not supported (this build reads version {FRAME_HEADER_VERSION})")]
    Version {
        /// What was found.
        found: u16,
    },
    /// Wrong length.
    #[error("frame header says it is {found} bytes, expected {expected}")]
    Length {
        /// What was found.
        found: u16,
        /// What this build uses.
        expected: u16,
    },
}

/// The first three fields of every versioned shared-memory header of ours
/// (this one and `calib::undistort::image::ImageHeader`): magic, version,
/// length. [`Preamble::check`] is the check both headers' `validate` start with.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Preamble {
    /// Magic number.
    pub magic: u32,
    /// Format version.
    pub version: u16,
    /// Header length, bytes.
    pub header_len: u16,
}

/// The first field of a [`Preamble`] that differs from what this build reads.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PreambleMismatch {
    /// Magic found.
    Magic(u32),
    /// Version found.
    Version(u16),
    /// Length found and expected.
    Length {
        /// Found.
        found: u16,
        /// Expected.
        expected: u16,
    },
}

impl Preamble {
    /// Compares magic, then version, then length with `expected`.
    pub fn check(self, expected: Preamble) -> Result<(), PreambleMismatch> {
        if self.magic != expected.magic {
            return Err(PreambleMismatch::Magic(self.magic));
        }
        if self.version != expected.version {
            return Err(PreambleMismatch::Version(self.version));
        }
        if self.header_len != expected.header_len {
            return Err(PreambleMismatch::Length { found: self.header_len, expected: expected.header_len });
        }
        Ok(())
    }
}

impl From<PreambleMismatch> for HeaderError {
    fn from(m: PreambleMismatch) -> Self {
        match m {
            PreambleMismatch::Magic(found) => HeaderError::Magic { found },
            PreambleMismatch::Version(found) => HeaderError::Version { found },
            PreambleMismatch::Length { found, expected } => HeaderError::Length { found, expected },
        }
    }
}

/// A camera id as the headers carry it: UTF-8, NUL-padded to
/// [`CAMERA_ID_LEN`] bytes, cut at that length.
pub fn pack_camera_id(camera_id: &str) -> [u8; CAMERA_ID_LEN] {
    let mut id = [0u8; CAMERA_ID_LEN];
    let bytes = camera_id.as_bytes();
    let n = bytes.len().min(CAMERA_ID_LEN);
    id[..n].copy_from_slice(&bytes[..n]);
    id
}

impl Default for FrameHeader {
    /// A header with magic, version and length set and everything else zero.
    fn default() -> Self {
        FrameHeader::new("", 0)
    }
}

impl FrameHeader {
    /// A zeroed header for a camera, with magic, version and length set.
    pub fn new(camera_id: &str, camera_index: u16) -> FrameHeader {
        let id = pack_camera_id(camera_id);
        FrameHeader {
            magic: FRAME_MAGIC,
            version: FRAME_HEADER_VERSION,
            header_len: std::mem::size_of::<FrameHeader>() as u16,
            sequence: 0,
            capture_mono_ns: 0,
            capture_realtime_ns: 0,
            publish_mono_ns: 0,
            width: 0,
            height: 0,
            fourcc: FOURCC_MJPG,
            payload_len: 0,
            flags: 0,
            lost_before: 0,
            camera_index,
            reserved0: 0,
            reserved1: 0,
            camera_id: id,
        }
    }

    /// Checks magic, version and length.
    pub fn validate(&self) -> Result<(), HeaderError> {
        let expected = Preamble {
            magic: FRAME_MAGIC,
            version: FRAME_HEADER_VERSION,
            header_len: std::mem::size_of::<FrameHeader>() as u16,
        };
        Preamble { magic: self.magic, version: self.version, header_len: self.header_len }.check(expected)?;
        Ok(())
    }

    /// The camera id as a string (up to the first NUL; invalid UTF-8 is cut).
    pub fn camera_id_str(&self) -> &str {
        let end = self.camera_id.iter().position(|&b| b == 0).unwrap_or(CAMERA_ID_LEN);
        match std::str::from_utf8(&self.camera_id[..end]) {
            Ok(s) => s,
            Err(e) => std::str::from_utf8(&self.camera_id[..e.valid_up_to()]).unwrap_or(""),
        }
    }
}

/// Metadata of one frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct FrameMeta {
    /// Camera sequence number (V4L2 `sequence`); gaps mean lost frames.
    pub sequence: u64,
    /// Capture time on CLOCK_MONOTONIC, converted once by the source.
    pub capture: MonoNs,
    /// Width, px.
    pub width: u32,
    /// Height, px.
    pub height: u32,
    /// V4L2 fourcc.
    pub fourcc: u32,
    /// [`flags`] bits for this frame.
    pub flags: u32,
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::mem::offset_of;

    #[test]
    fn layout_matches_the_documented_table() {
        assert_eq!(std::mem::size_of::<FrameHeader>(), 96);
        assert_eq!(std::mem::align_of::<FrameHeader>(), 8);
        assert_eq!(offset_of!(FrameHeader, sequence), 8);
        assert_eq!(offset_of!(FrameHeader, capture_mono_ns), 16);
        assert_eq!(offset_of!(FrameHeader, capture_realtime_ns), 24);
        assert_eq!(offset_of!(FrameHeader, publish_mono_ns), 32);
        assert_eq!(offset_of!(FrameHeader, width), 40);
        assert_eq!(offset_of!(FrameHeader, fourcc), 48);
        assert_eq!(offset_of!(FrameHeader, payload_len), 52);
        assert_eq!(offset_of!(FrameHeader, flags), 56);
        assert_eq!(offset_of!(FrameHeader, lost_before), 60);
        assert_eq!(offset_of!(FrameHeader, camera_index), 64);
        assert_eq!(offset_of!(FrameHeader, camera_id), 72);
    }

    #[test]
    fn validation_rejects_foreign_headers() {
        let mut h = FrameHeader::new("a-very-long-camera-identifier-beyond-24", 3);
        assert_eq!(h.camera_id_str().len(), CAMERA_ID_LEN);
        h.magic = 1;
        assert_eq!(h.validate(), Err(HeaderError::Magic { found: 1 }));
        h.magic = FRAME_MAGIC;
        h.version = 9;
        assert_eq!(h.validate(), Err(HeaderError::Version { found: 9 }));
    }

    #[test]
    fn fourcc_is_v4l2s() {
        assert_eq!(FOURCC_MJPG, 0x47504A4D);
    }
}
