//! `Frameset`: the versioned, `#[repr(C)]` record of one rig tick, published
//! on iceoryx2 `<prefix>/frameset` (iceoryx2 type name `gaitrig::Frameset`)
//! and stored by the recorder.
//!
//! Layout (native byte order, little-endian on the lab PC; no padding;
//! 568 bytes; alignment 8):
//!
//! | offset | type     | field               | meaning |
//! |-------:|----------|---------------------|---------|
//! | 0      | u32      | `magic`             | [`FRAMESET_MAGIC`] ("GRFS" in memory order) |
//! | 4      | u16      | `version`           | [`FRAMESET_VERSION`] (1) |
//! | 6      | u16      | `camera_count`      | cameras in the rig; entries `0..camera_count` of `cameras` are meaningful |
//! | 8      | u64      | `tick_id`           | tick number; increases by one per rig period, also across stalls (it jumps by the ticks skipped) |
//! | 16     | u64      | `tick_mono_ns`      | the tick instant, CLOCK_MONOTONIC ns |
//! | 24     | i64      | `tick_realtime_ns`  | the tick instant on CLOCK_REALTIME, ns since the Unix epoch |
//! | 32     | u64      | `emitted_mono_ns`   | when the frameset was assembled, CLOCK_MONOTONIC ns |
//! | 40     | u32      | `period_ns`         | nominal rig tick period, ns |
//! | 44     | u32      | `tolerance_ns`      | largest allowed \|skew\|, ns |
//! | 48     | u16      | `present`           | number of cameras present |
//! | 50     | u16      | `reserved0`         | zero |
//! | 52     | u32      | `spread_ns`         | max - min corrected exposure time of the present cameras, ns (0 with fewer than two) |
//! | 56     | [`FramesetCamera`; 16] | `cameras` | per camera, by rig camera index |
//!
//! [`FramesetCamera`] (32 bytes):
//!
//! | offset | type | field              | meaning |
//! |-------:|------|--------------------|---------|
//! | 0      | u64  | `sequence`         | the camera's frame sequence (as in its `FrameHeader`); 0 when missing |
//! | 8      | u64  | `exposure_mono_ns` | offset-corrected exposure start, CLOCK_MONOTONIC ns; 0 when missing |
//! | 16     | u64  | `capture_mono_ns`  | the driver's raw capture timestamp; 0 when missing |
//! | 24     | i32  | `skew_ns`          | `exposure_mono_ns - tick_mono_ns`, ns; \|skew\| <= `tolerance_ns` |
//! | 28     | u32  | `flags`            | [`camera_flags`] bits |
//!
//! Invariants: a camera is present exactly when its `PRESENT` flag is set;
//! a (camera, sequence) pair appears in at most one frameset; `tick_id` and
//! `tick_mono_ns` strictly increase; `present` counts the `PRESENT` flags.
//! Fields are only ever added at the end, with a new version.
//!
//! ```
//! use gaitrig_core::frameset::{Frameset, FRAMESET_VERSION, camera_flags};
//! let mut f = Frameset::empty(3, 16_666_666, 5_555_555);
//! f.cameras[1].flags = camera_flags::PRESENT;
//! f.present = 1;
//! assert_eq!(std::mem::size_of::<Frameset>(), 568);
//! assert!(f.validate().is_ok());
//! assert!(!f.is_present(0) && f.is_present(1));
//! assert_eq!(f.version, FRAMESET_VERSION);
//! ```

use iceoryx2_bb_derive_macros::ZeroCopySend;
use iceoryx2_bb_elementary_traits::zero_copy_send::ZeroCopySend;

/// The frameset's magic number ("GRFS").
pub const FRAMESET_MAGIC: u32 = u32::from_le_bytes(*b"GRFS");
/// The frameset's current version.
pub const FRAMESET_VERSION: u16 = 1;
/// Most cameras a frameset carries.
pub const MAX_CAMERAS: usize = 16;

/// Bits of [`FramesetCamera::flags`].
pub mod camera_flags {
    /// The camera contributed a frame to this tick.
    pub const PRESENT: u32 = 1 << 0;
    /// The camera had more than one frame within tolerance; the nearest was used, the others dropped.
    pub const EXTRA_DROPPED: u32 = 1 << 1;
    /// A frame of this camera for this tick arrived after the frameset was emitted (set on later framesets' stats only; reserved here).
    pub const LATE: u32 = 1 << 2;
    /// The camera's frame sequence skipped just before this frame (frames lost in the driver).
    pub const SEQUENCE_GAP: u32 = 1 << 3;
}

/// One camera's entry in a [`Frameset`]; see the module docs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, ZeroCopySend)]
#[repr(C)]
pub struct FramesetCamera {
    /// Frame sequence, 0 when missing.
    pub sequence: u64,
    /// Corrected exposure start, CLOCK_MONOTONIC ns.
    pub exposure_mono_ns: u64,
    /// Raw capture timestamp, CLOCK_MONOTONIC ns.
    pub capture_mono_ns: u64,
    /// Exposure minus tick, ns.
    pub skew_ns: i32,
    /// [`camera_flags`] bits.
    pub flags: u32,
}

/// One rig tick's frames; see the module docs for the layout.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ZeroCopySend)]
#[type_name("gaitrig::Frameset")]
#[repr(C)]
pub struct Frameset {
    /// [`FRAMESET_MAGIC`].
    pub magic: u32,
    /// [`FRAMESET_VERSION`].
    pub version: u16,
    /// Cameras in the rig.
    pub camera_count: u16,
    /// Tick number.
    pub tick_id: u64,
    /// Tick time, CLOCK_MONOTONIC ns.
    pub tick_mono_ns: u64,
    /// Tick time, CLOCK_REALTIME ns.
    pub tick_realtime_ns: i64,
    /// Assembly time, CLOCK_MONOTONIC ns.
    pub emitted_mono_ns: u64,
    /// Nominal tick period, ns.
    pub period_ns: u32,
    /// Skew tolerance, ns.
    pub tolerance_ns: u32,
    /// Cameras present.
    pub present: u16,
    /// Zero.
    pub reserved0: u16,
    /// Exposure spread of the present cameras, ns.
    pub spread_ns: u32,
    /// Per camera, by rig index.
    pub cameras: [FramesetCamera; MAX_CAMERAS],
}

/// Errors of frameset validation.
#[derive(Debug, thiserror::Error, PartialEq, Eq)]
pub enum FramesetError {
    /// Wrong magic.
    #[error("frameset magic is {found:#010x}, expected {FRAMESET_MAGIC:#010x}")]
    Magic {
        /// What was found.
        found: u32,
    },
    /// Unsupported version.
    #[error("frameset version {found} is not supported (this build reads version {FRAMESET_VERSION})")]
    Version {
        /// What was found.
        found: u16,
    },
    /// More cameras than the layout holds.
    #[error("frameset says {found} cameras, at most {MAX_CAMERAS} fit")]
    CameraCount {
        /// What was found.
        found: u16,
    },
}

impl Frameset {
    /// An all-missing frameset for `camera_count` cameras (clamped to [`MAX_CAMERAS`]).
    pub fn empty(camera_count: usize, period_ns: u64, tolerance_ns: u64) -> Frameset {
        Frameset {
            magic: FRAMESET_MAGIC,
            version: FRAMESET_VERSION,
            camera_count: camera_count.min(MAX_CAMERAS) as u16,
            tick_id: 0,
            tick_mono_ns: 0,
            tick_realtime_ns: 0,
            emitted_mono_ns: 0,
            period_ns: period_ns.min(u32::MAX as u64) as u32,
            tolerance_ns: tolerance_ns.min(u32::MAX as u64) as u32,
            present: 0,
            reserved0: 0,
            spread_ns: 0,
            cameras: [FramesetCamera::default(); MAX_CAMERAS],
        }
    }

    /// Checks magic, version and camera count.
    pub fn validate(&self) -> Result<(), FramesetError> {
        if self.magic != FRAMESET_MAGIC {
            return Err(FramesetError::Magic { found: self.magic });
        }
        if self.version != FRAMESET_VERSION {
            return Err(FramesetError::Version { found: self.version });
        }
        if self.camera_count as usize > MAX_CAMERAS {
            return Err(FramesetError::CameraCount { found: self.camera_count });
        }
        Ok(())
    }

    /// Whether camera `index` is present.
    pub fn is_present(&self, index: usize) -> bool {
        index < self.camera_count as usize
            && self.cameras.get(index).is_some_and(|c| c.flags & camera_flags::PRESENT != 0)
    }

    /// True when every camera is present.
    pub fn is_complete(&self) -> bool {
        self.present == self.camera_count
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::mem::offset_of;

    #[test]
    fn layout_matches_the_documented_table() {
        assert_eq!(std::mem::size_of::<FramesetCamera>(), 32);
        assert_eq!(std::mem::size_of::<Frameset>(), 568);
        assert_eq!(std::mem::align_of::<Frameset>(), 8);
        assert_eq!(offset_of!(Frameset, tick_id), 8);
        assert_eq!(offset_of!(Frameset, tick_mono_ns), 16);
        assert_eq!(offset_of!(Frameset, tick_realtime_ns), 24);
        assert_eq!(offset_of!(Frameset, emitted_mono_ns), 32);
        assert_eq!(offset_of!(Frameset, period_ns), 40);
        assert_eq!(offset_of!(Frameset, tolerance_ns), 44);
        assert_eq!(offset_of!(Frameset, present), 48);
        assert_eq!(offset_of!(Frameset, spread_ns), 52);
        assert_eq!(offset_of!(Frameset, cameras), 56);
        assert_eq!(offset_of!(FramesetCamera, exposure_mono_ns), 8);
        assert_eq!(offset_of!(FramesetCamera, capture_mono_ns), 16);
        assert_eq!(offset_of!(FramesetCamera, skew_ns), 24);
        assert_eq!(offset_of!(FramesetCamera, flags), 28);
    }

    #[test]
    fn validation_rejects_foreign_records() {
        let mut f = Frameset::empty(40, 1, 1);
        assert_eq!(f.camera_count as usize, MAX_CAMERAS);
        assert!(f.validate().is_ok());
        f.version = 2;
        assert_eq!(f.validate(), Err(FramesetError::Version { found: 2 }));
        f.version = FRAMESET_VERSION;
        f.magic = 0;
        assert_eq!(f.validate(), Err(FramesetError::Magic { found: 0 }));
        f.magic = FRAMESET_MAGIC;
        f.camera_count = 17;
        assert_eq!(f.validate(), Err(FramesetError::CameraCount { found: 17 }));
        assert!(!f.is_present(16));
    }
}
