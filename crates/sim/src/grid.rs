//! The 168-camera candidate grid (SYSTEM.md section 4): 24 angles (0..345
//! deg, step 15; 0 = in front of the subject, 90 = its left) x 7 heights
//! (0.0..1.2 m, step 0.2) on a cylinder of radius 2.5 m, each camera looking
//! horizontally at the subject's axis (at its own height, as in the paper).
//!
//! ```
//! let g = gaitrig_sim::grid::candidate_grid();
//! assert_eq!(g.len(), 168);
//! assert_eq!(g[0].name, "a000_h0.0");
//! ```

use gaitrig_core::camera::{CameraModel, CameraPose, Distortion, Intrinsics};

/// Grid radius, m.
pub const RADIUS_M: f64 = 2.5;

/// One candidate camera.
#[derive(Debug, Clone)]
pub struct Candidate {
    /// Name, `aAAA_hH.H`.
    pub name: String,
    /// Angle around the subject, degrees.
    pub angle_deg: f64,
    /// Height, m.
    pub height_m: f64,
    /// Radius, m.
    pub radius_m: f64,
    /// The camera (1920x1080, 70 deg horizontal field of view, no distortion).
    pub camera: CameraModel,
}

/// The 24 x 7 grid, ordered by height then angle.
pub fn candidate_grid() -> Vec<Candidate> {
    let mut out = Vec::with_capacity(168);
    for hi in 0..7 {
        for ai in 0..24 {
            let angle_deg = ai as f64 * 15.0;
            // Whole centimetres, so that 3 x 0.2 is written as 0.6.
            let height_m = (hi * 20) as f64 / 100.0;
            let pose = CameraPose::on_rig(angle_deg, height_m, RADIUS_M, height_m);
            out.push(Candidate {
                name: format!("a{:03}_h{:.1}", angle_deg as u32, height_m),
                angle_deg,
                height_m,
                radius_m: RADIUS_M,
                camera: CameraModel {
                    intrinsics: Intrinsics::from_hfov(1920, 1080, 70.0),
                    distortion: Distortion::default(),
                    pose,
                },
            });
        }
    }
    out
}
