//! gaitrig: a real-time capture appliance for markerless gait analysis, and its
//! offline mesh-and-gait stage.
//!
//! Capture path (`gaitd`): [`source`] (cameras: synthetic, replay, V4L2) ->
//! [`publish`] (iceoryx2 shared memory), driven by `daemon` and steered over
//! `control`. Time comes only from [`clock`]. Configuration is [`config`].
//!
//! Offline stage (`gaitstage`): `sim` (the digital actor and simulation),
//! [`mesh`] (meshes, formats and the C2C metric), [`calib`] (camera model,
//! calibration, undistortion), selection and gait analysis.

pub mod body;
pub mod calib;
pub mod clock;
pub mod config;
pub mod control;
pub mod daemon;
pub mod fakecam;
pub mod gait;
pub mod mesh;
pub mod publish;
pub mod record;
pub mod selection;
pub mod sim;
pub mod source;
pub mod stage;
pub mod sync;
