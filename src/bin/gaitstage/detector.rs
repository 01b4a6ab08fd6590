//! The 2D detector of `gaitstage run`: BlazePose, from `gaitrig::pose`.

use anyhow::{Result, bail};
use gaitrig::stage::markerless::Detector2d;

/// The BlazePose worker pool as the stage's detector.
pub fn blazepose() -> Result<Box<dyn Detector2d>> {
    bail!("this build has no BlazePose detector (gaitrig::pose::blazepose); use --pose-json with keypoints made elsewhere")
}
