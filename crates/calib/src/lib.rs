//! Camera calibration with OpenCV: the board ([`board`]) and its rendering
//! ([`board_render`]), detection ([`detect`]), intrinsics ([`intrinsics`]),
//! extrinsics in the floor frame ([`extrinsics`]) and the synthetic rig's
//! rendered calibration ([`synthetic`]).
//!
//! Layer: above `gaitrig-core`, `gaitrig-sim` and `gaitrig-record`. It may not
//! import the capture layer's daemon or the offline stage, and nothing in the
//! capture path (gaitd) may import it: it is the only crate that links OpenCV
//! besides the stage's image export.

pub mod board;
pub mod board_render;
pub mod detect;
pub mod export;
pub mod extrinsics;
pub mod intrinsics;
pub mod synthetic;
