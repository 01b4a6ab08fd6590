//! Calibration and undistortion: the camera model, and (later) intrinsic and
//! extrinsic calibration and the real-time remap.

pub mod model;
