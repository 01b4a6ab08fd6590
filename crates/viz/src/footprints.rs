//! Footprint contact patches: the part of each foot's sole within the
//! contact height of the floor, as flat triangles on the floor, one patch per
//! stance.
//!
//! The cut is the one the gait analysis measures
//! ([`gaitrig_gait::footprint`]): each triangle facing the floor (outward
//! normal down; outward taken from the sign of the mesh's volume) is clipped
//! to `z <= contact height`, and the piece goes to the foot whose heel-toe
//! segment is nearest its centroid, within the foot radius. Here the pieces
//! are kept as geometry, projected onto the floor. Per stance (IC to TO of a
//! foot, see [`StageOutput::stances`]) the patch is the one of the frame with
//! the largest contact area in `footprint.csv` (full contact); it is shown for
//! the stance.
//!
//! ```
//! use gaitrig_viz::footprints::{contact_patches, patch_area};
//! use gaitrig_gait::footprint::{test_box, FootprintConfig};
//! use gaitrig_core::body::Keypoint;
//! use nalgebra::Point3;
//! // A 0.25 x 0.1 m box standing on the floor under the left foot's keypoints.
//! let m = test_box(Point3::new(-0.05, 0.05, 0.0), Point3::new(0.2, 0.15, 0.06));
//! let mut kp = [None; 11];
//! kp[Keypoint::LHeel.index()] = Some(Point3::new(-0.05, 0.1, 0.0));
//! kp[Keypoint::LToe.index()] = Some(Point3::new(0.2, 0.1, 0.0));
//! let [l, r] = contact_patches(&m, &kp, 0.005, &FootprintConfig::default());
//! assert!((patch_area(&l) - 0.025).abs() < 1e-12);
//! assert!(r.is_empty());
//! assert!(l.iter().flatten().all(|p| p.z == 0.0));
//! ```

use gaitrig_core::body::Side;
use gaitrig_gait::Keypoints;
use gaitrig_gait::footprint::{FootprintConfig, for_each_contact};
use gaitrig_mesh::Mesh;
use nalgebra::Point3;

use crate::stage::StageOutput;

/// A triangle on the floor (z = 0), floor frame.
pub type FloorTriangle = [Point3<f64>; 3];

/// One foot's footprint over one stance.
#[derive(Debug, Clone, PartialEq)]
pub struct FootprintPatch {
    /// The foot.
    pub side: Side,
    /// The stance's start (IC, or the trial's start), s.
    pub from_s: f64,
    /// Its end (TO, or the trial's end), s.
    pub until_s: f64,
    /// The frame whose contact it is (the largest contact of the stance).
    pub frame: u64,
    /// The contact area, m² (of the triangles).
    pub area_m2: f64,
    /// The patch.
    pub triangles: Vec<FloorTriangle>,
}

/// Area of floor triangles, m².
pub fn patch_area(tris: &[FloorTriangle]) -> f64 {
    tris.iter().map(|[a, b, c]| ((b - a).cross(&(c - a))).z.abs() * 0.5).sum()
}

/// The contact patches of the left and right foot in one mesh (floor frame,
/// the triangles projected to z = 0, counter-clockwise seen from above).
pub fn contact_patches(
    mesh: &Mesh,
    kp: &Keypoints,
    contact_height_m: f64,
    cfg: &FootprintConfig,
) -> [Vec<FloorTriangle>; 2] {
    let mut out: [Vec<FloorTriangle>; 2] = [Vec::new(), Vec::new()];
    for_each_contact(mesh, kp, contact_height_m, cfg.foot_radius_m, |s, poly| {
        let flat: Vec<Point3<f64>> = poly.iter().map(|p| Point3::new(p.x, p.y, 0.0)).collect();
        for k in 1..flat.len() - 1 {
            let (p, q, r) = (flat[0], flat[k], flat[k + 1]);
            // Seen from above the piece of a downward face runs clockwise: turn it.
            let tri = if (q - p).cross(&(r - p)).z >= 0.0 { [p, q, r] } else { [p, r, q] };
            out[s].push(tri);
        }
    });
    out
}

/// One footprint per stance of each foot: the contact of the stance's frame
/// with the largest area in `footprint.csv`. `mesh_of(frame)` loads a frame's
/// mesh (`Ok(None)` without one). Empty without `footprint.csv`.
pub fn stance_footprints<E>(
    stage: &StageOutput,
    mut mesh_of: impl FnMut(u64) -> Result<Option<Mesh>, E>,
) -> Result<Vec<FootprintPatch>, E> {
    let Some(fp) = &stage.footprint else { return Ok(Vec::new()) };
    let cfg = FootprintConfig { contact_height_m: stage.contact_height_m, ..FootprintConfig::default() };
    let mut out = Vec::new();
    for (s, side) in [Side::Left, Side::Right].into_iter().enumerate() {
        let Some(area) = fp.column(["left_area_cm2", "right_area_cm2"][s]) else { continue };
        for (from, until) in stage.stances(side) {
            let best = (0..fp.frames.len())
                .filter(|&i| fp.t_s[i] >= from && fp.t_s[i] <= until)
                .filter_map(|i| area[i].filter(|a| *a > 0.0).map(|a| (i, a)))
                .max_by(|a, b| a.1.total_cmp(&b.1));
            let Some((i, _)) = best else { continue };
            let frame = fp.frames[i];
            let Some(kf) = stage.trial.frames.iter().find(|f| f.frame == frame) else { continue };
            let Some(mesh) = mesh_of(frame)? else { continue };
            let tris = std::mem::take(&mut contact_patches(&mesh, &kf.keypoints, cfg.contact_height_m, &cfg)[s]);
            if tris.is_empty() {
                continue;
            }
            out.push(FootprintPatch {
                side,
                from_s: from,
                until_s: until,
                frame,
                area_m2: patch_area(&tris),
                triangles: tris,
            });
        }
    }
    Ok(out)
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use gaitrig_core::body::Keypoint;

    /// A box straddling the contact height, and both feet: the patch is the
    /// box's bottom, its area what the gait analysis measures.
    #[test]
    fn the_patch_area_is_the_gait_analysis_contact_area() {
        let m = gaitrig_gait::footprint::test_box(Point3::new(0.0, -0.2, -0.001), Point3::new(0.24, -0.1, 0.05));
        let mut kp = [None; 11];
        kp[Keypoint::LHeel.index()] = Some(Point3::new(0.0, 0.15, 0.0));
        kp[Keypoint::LToe.index()] = Some(Point3::new(0.24, 0.15, 0.0));
        kp[Keypoint::RHeel.index()] = Some(Point3::new(0.0, -0.15, 0.0));
        kp[Keypoint::RToe.index()] = Some(Point3::new(0.24, -0.15, 0.0));
        let cfg = FootprintConfig::default();
        let [l, r] = contact_patches(&m, &kp, 0.005, &cfg);
        assert!(l.is_empty());
        let want = gaitrig_gait::footprint::foot_areas(&m, &kp, &cfg)[1].unwrap();
        assert!((patch_area(&r) - want).abs() < 1e-12, "{} vs {want}", patch_area(&r));
        // Counter-clockwise from above.
        for [a, b, c] in &r {
            assert!((b - a).cross(&(c - a)).z > 0.0);
        }
    }
}
