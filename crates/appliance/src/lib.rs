//! gaitd's composition root: the taps each run gets (recorder, frameset
//! assembly, trigger box, flash collector, undistortion) wired from the rig
//! configuration ([`wiring`]).
//!
//! Layer: the top of the capture stack, above `gaitrig-capture`,
//! `gaitrig-record`, `gaitrig-sim` and `gaitrig-core`. Nothing below may
//! import it; it may not import OpenCV calibration, the gait analysis or the
//! stage.

pub mod gaitd;
pub mod sources;
pub mod wiring;
