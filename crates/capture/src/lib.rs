//! The capture layer: the V4L2 cameras ([`v4l2`]), iceoryx2 publishing
//! ([`publish`]), the capture threads and their counters ([`daemon`]),
//! framesets, phase alignment and the trigger box ([`sync`]), the control
//! protocol ([`control`]), the real-time undistortion ([`undistort`]) and
//! the replay publisher ([`replay`]).
//!
//! Layer: above `gaitrig-core`, `gaitrig-record` and `gaitrig-sim` (whose
//! synthetic cameras it drives). It may not import the composition root
//! (`gaitrig-appliance`), calibration with OpenCV (`gaitrig-calib`), the gait
//! analysis or the stage: gaitd links no OpenCV.

pub mod control;
pub mod daemon;
pub mod publish;
pub mod replay;
pub mod sync;
pub mod undistort;
pub mod v4l2;
