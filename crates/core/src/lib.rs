//! The types every layer of gaitrig shares, and nothing that runs: the only
//! clock reader ([`clock`]), the body's keypoints and gait events ([`body`]),
//! the camera model ([`camera`]) and its calibration file ([`calibration`]),
//! the versioned shared-memory headers of frames ([`frame`]) and undistorted
//! images ([`image`]), the [`source::FrameSource`] trait every camera
//! implements with its conformance suite, the frame taps ([`tap`]), the
//! frameset record ([`frameset`]), the sync flash's timing model ([`flash`])
//! the rig configuration ([`config`]), and the project's CSV files: their
//! provenance sidecars and the one keypoint CSV reader ([`csvfile`]).
//!
//! Layer: the bottom. It may not import any other gaitrig crate, nor iceoryx2's
//! runtime, OpenCV, V4L2 or MCAP: only the iceoryx2 derive that marks the
//! headers as shared-memory safe.

pub mod body;
pub mod calibration;
pub mod camera;
pub mod clock;
pub mod config;
pub mod csvfile;
pub mod error;
pub mod flash;
pub mod frame;
pub mod frameset;
pub mod image;
pub mod source;
pub mod tap;
