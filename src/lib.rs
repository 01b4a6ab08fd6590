//! gaitrig: a real-time capture appliance for markerless gait analysis, and its
//! offline mesh-and-gait stage.
//!
//! This crate is a facade: it re-exports the layer crates under the module
//! paths the project has always had (`gaitrig::clock`, `gaitrig::calib::model`,
//! `gaitrig::source::synthetic`, ...), and holds the binaries (`gaitd`,
//! `gaitctl`, `gaitstage`, `gaitui`, `gait-fakecam`), the integration tests and the
//! benchmarks. The layers, bottom to top:
//!
//! | crate | owns |
//! |---|---|
//! | [`gaitrig_core`] | clock, body, camera model, calibration file, frame/image headers, `FrameSource`, taps, framesets, config |
//! | [`gaitrig_record`] | MCAP recording, reading, recovery, replay as a frame source |
//! | [`gaitrig_mesh`], [`gaitrig_select`] | meshes and the C2C metric; the camera-selection algorithms |
//! | [`gaitrig_sim`] | the digital actor, the candidate grid, the synthetic rig's cameras |
//! | [`gaitrig_fakecam`] | the emulated UVC camera |
//! | [`gaitrig_capture`] | V4L2, iceoryx2 publishing, capture threads, sync, control, undistortion |
//! | [`gaitrig_appliance`] | gaitd's composition root |
//! | [`gaitrig_calib`] | OpenCV calibration |
//! | [`gaitrig_gait`] | gait analysis and reports |
//! | [`gaitrig_hull`] | silhouettes, the multi-view visual hull, its surface |
//! | [`gaitrig_stage`] | `gaitstage run` |
//! | [`gaitrig_ui`] | `gaitui`, the operator's screen |
//! | [`gaitrig_viz`] | the trial in 3D: glTF, the report page's viewer, Foxglove overlays |

pub use gaitrig_core::{body, clock, config, csvfile};

/// Camera model, calibration and undistortion.
pub mod calib {
    pub use gaitrig_calib::*;
    pub use gaitrig_capture::undistort;
    pub use gaitrig_core::calibration as store;
    pub use gaitrig_core::camera as model;
}

/// Frame sources: the trait, its conformance suite, and the cameras.
pub mod source {
    pub use gaitrig_capture::v4l2;
    pub use gaitrig_core::frame::FrameMeta;
    pub use gaitrig_core::source::*;
    pub use gaitrig_record::replay;
    pub use gaitrig_sim::synthetic;
}

/// iceoryx2 publishing and the frame header.
pub mod publish {
    pub use gaitrig_capture::publish::*;
    pub use gaitrig_core::frame as header;
}

/// Capture threads, counters and taps.
pub mod daemon {
    pub use gaitrig_capture::daemon::*;
    pub use gaitrig_core::tap;
}

/// Framesets, phase alignment, the trigger box and the sync flash.
pub mod sync {
    pub use gaitrig_appliance::wiring;
    pub use gaitrig_capture::sync::*;
    pub use gaitrig_core::flash;
    pub use gaitrig_core::frameset;
}

/// MCAP recording and replay.
pub mod record {
    pub use gaitrig_capture::replay as publish;
    pub use gaitrig_record::*;
}

pub use gaitrig_capture::control;
pub use gaitrig_fakecam as fakecam;
pub use gaitrig_gait as gait;
pub use gaitrig_hull as hull;
pub use gaitrig_markerless as markerless;
pub use gaitrig_mesh as mesh;
pub use gaitrig_pose as pose;
pub use gaitrig_select as selection;
pub use gaitrig_sim as sim;
pub use gaitrig_stage as stage;
pub use gaitrig_sweep as sweep;
pub use gaitrig_ui as ui;
pub use gaitrig_viz as viz;
