//! Calibration and undistortion: the camera model ([`model`]), and the
//! real-time remap ([`undistort`]).

pub mod board;
pub mod board_render;
pub mod detect;
pub mod extrinsics;
pub mod intrinsics;
pub mod model;
pub mod store;
pub mod synthetic;
pub mod undistort;
