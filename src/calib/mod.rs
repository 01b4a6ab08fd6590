//! Calibration and undistortion: the camera model ([`model`]), and the
//! real-time remap ([`undistort`]).

pub mod model;
pub mod undistort;
