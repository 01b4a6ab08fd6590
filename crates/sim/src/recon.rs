//! A SYNTHETIC reconstruction model standing in for a single-view avatar
//! reconstruction algorithm (ECON etc.) when none is available. It is not a
//! reconstruction: it perturbs the ground-truth mesh with view-dependent
//! errors, and everything it produces is labelled synthetic.
//!
//! Errors, per camera and keyframe (deterministic for a seed):
//! - depth ambiguity: every point's offset from the pelvis along the optical
//!   axis is shrunk by 35 % (single-view depth is flattened: the legs' fore-aft
//!   placement is lost in frontal and rear views) plus a random rigid depth
//!   offset per body part (sigma 8 mm);
//! - the occluded far leg: each part (thigh, shank, foot) of the leg
//!   farther from the camera (see [`far_leg`]) gets a random rigid offset
//!   growing with how much the same part of the near leg covers it in the
//!   image: 1 - (their separation across the line of sight / 0.14 m, a leg's
//!   width), clamped to 0..1. (v1 took the angle between the line joining
//!   the legs and the optical axis, which counted legs side by side in a
//!   frontal view, 15 cm apart and both fully visible, as occluded);
//! - foreshortening and low / steep viewpoints: a random offset of the leg
//!   parts growing with the elevation angle from the camera to the shanks,
//!   and of the feet as the view of the sole becomes grazing (camera at
//!   floor level);
//! - leg-swap failures (a depth-order flip: which leg is in front): with a
//!   probability growing with the legs' alignment along the ray and their
//!   fore-aft spread (so mostly in frontal and rear views), the two legs
//!   exchange their fore-aft positions;
//! - surface noise (sigma 3 mm per vertex).
//!
//! ```
//! use gaitrig_sim::{actor::{Actor, ActorParams}, grid::candidate_grid, recon::reconstruct};
//! let a = Actor::new(ActorParams::default()).unwrap();
//! let g = candidate_grid();
//! let t = a.keyframe_times()[3];
//! let m1 = reconstruct(&a, t, &g[30].camera, 7, 30, 3);
//! let m2 = reconstruct(&a, t, &g[30].camera, 7, 30, 3);
//! assert_eq!(m1.mesh, m2.mesh);
//! ```

use super::actor::{Actor, ActorMesh, BodyPart};
use gaitrig_core::body::{Keypoint, Keypoints, Side};
use gaitrig_core::camera::CameraModel;
use nalgebra::{Point3, Vector3};
use rand::SeedableRng;
use rand_distr::{Distribution, Normal};

/// A label for every output of this model.
pub const SYNTHETIC_LABEL: &str = "SYNTHETIC reconstruction model (gaitrig sim::recon v2), not a real ARA";

fn rng_for(seed: u64, camera: usize, frame: usize) -> rand_chacha::ChaCha8Rng {
    let s =
        seed ^ (camera as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15) ^ (frame as u64).wrapping_mul(0xC2B2_AE3D_27D4_EB4F);
    rand_chacha::ChaCha8Rng::seed_from_u64(s)
}

/// The far leg of a camera: the leg whose centre (the knee-ankle midpoint)
/// is farther from the camera centre, the one the near leg occludes.
pub fn far_leg(kp: &Keypoints, camera_center: &Point3<f64>) -> Side {
    let leg_c =
        |s: Side| nalgebra::center(&kp[gaitrig_core::body::knee(s).index()], &kp[gaitrig_core::body::ankle(s).index()]);
    if (leg_c(Side::Left) - camera_center).norm() > (leg_c(Side::Right) - camera_center).norm() {
        Side::Left
    } else {
        Side::Right
    }
}

/// How much the near leg's part covers the far leg's in the image (0..1):
/// 1 - (the horizontal distance of the far part's centre from the line of
/// sight through the near part's centre) / `LEG_WIDTH`.
fn image_overlap(c: &Point3<f64>, near: &Point3<f64>, far: &Point3<f64>) -> f64 {
    let u = (near - c).xy();
    let w = (far - c).xy();
    let un = u.norm();
    if un < 1e-9 {
        return 1.0;
    }
    let along = w.dot(&u) / un;
    let across = (w.norm_squared() - along * along).max(0.0).sqrt();
    (1.0 - across / LEG_WIDTH).clamp(0.0, 1.0)
}

/// The width of a leg seen from any side (metres), for the occlusion.
const LEG_WIDTH: f64 = 0.14;

fn leg_of(p: BodyPart) -> Option<Side> {
    match p {
        BodyPart::Thigh(s) | BodyPart::Shank(s) | BodyPart::Foot(s) => Some(s),
        _ => None,
    }
}

/// The synthetic reconstruction of the actor at time `t` seen by `camera`
/// (`camera_index` and `frame` only seed the randomness).
pub fn reconstruct(
    actor: &Actor,
    t: f64,
    camera: &CameraModel,
    seed: u64,
    camera_index: usize,
    frame: usize,
) -> ActorMesh {
    reconstruct_from(&actor.mesh_at(t), &actor.keypoints_at(t), camera, seed, camera_index, frame)
}

/// [`reconstruct`] from a ground-truth mesh and its keypoints.
pub fn reconstruct_from(
    gt: &ActorMesh,
    kp: &Keypoints,
    camera: &CameraModel,
    seed: u64,
    camera_index: usize,
    frame: usize,
) -> ActorMesh {
    let mut rng = rng_for(seed, camera_index, frame);
    let n01 = Normal::new(0.0, 1.0).unwrap_or_else(|_| unreachable!());
    let mut g = || n01.sample(&mut rng);
    let c = camera.pose.center();
    let pelvis = kp[Keypoint::Pelvis.index()];
    // Depth is along the optical axis (the grid's cameras look horizontally).
    let ray = camera.pose.forward().normalize();
    // Leg centroids (knee-ankle midpoints) and which is far.
    let leg_c = |s: Side| {
        let k = kp[gaitrig_core::body::knee(s).index()];
        let a = kp[gaitrig_core::body::ankle(s).index()];
        nalgebra::center(&k, &a)
    };
    let (cl, cr) = (leg_c(Side::Left), leg_c(Side::Right));
    let far = far_leg(kp, &c);
    let near = if far == Side::Left { Side::Right } else { Side::Left };
    // Part centres, for the image overlap of the far leg's parts.
    let part_c = |p: BodyPart| -> Option<Point3<f64>> {
        let g = |k: gaitrig_core::body::Keypoint| kp[k.index()];
        use gaitrig_core::body::{ankle, heel, hip, knee, toe};
        match p {
            BodyPart::Thigh(s) => Some(nalgebra::center(&g(hip(s)), &g(knee(s)))),
            BodyPart::Shank(s) => Some(nalgebra::center(&g(knee(s)), &g(ankle(s)))),
            BodyPart::Foot(s) => Some(nalgebra::center(&g(heel(s)), &g(toe(s)))),
            _ => None,
        }
    };
    let same_part = |p: BodyPart, s: Side| match p {
        BodyPart::Thigh(_) => BodyPart::Thigh(s),
        BodyPart::Shank(_) => BodyPart::Shank(s),
        BodyPart::Foot(_) => BodyPart::Foot(s),
        other => other,
    };
    let between = cl - cr;
    // Overlap: 1 when one leg is straight behind the other along the ray.
    let overlap = (between.normalize().dot(&ray)).abs().powi(2);
    // Fore-aft spread of the legs seen along the ray (depth ambiguity of leg placement).
    let spread_along_ray = between.dot(&ray).abs();
    // Elevation of the camera over the feet and the knees.
    let elev = |p: &Point3<f64>| ((c.z - p.z) / ((c - p).xy().norm()).max(1e-6)).atan();
    let foot_elev = 0.5 * (elev(&kp[Keypoint::LAnkle.index()]) + elev(&kp[Keypoint::RAnkle.index()]));
    let shank_elev = 0.5 * (elev(&cl) + elev(&cr));
    // Per-part rigid offsets.
    let parts = [
        BodyPart::Head,
        BodyPart::Torso,
        BodyPart::Pelvis,
        BodyPart::Arm(Side::Left),
        BodyPart::Arm(Side::Right),
        BodyPart::Thigh(Side::Left),
        BodyPart::Thigh(Side::Right),
        BodyPart::Shank(Side::Left),
        BodyPart::Shank(Side::Right),
        BodyPart::Foot(Side::Left),
        BodyPart::Foot(Side::Right),
    ];
    let mut offs = std::collections::HashMap::new();
    for p in parts {
        let mut o = ray * (0.008 * g());
        let lat = Vector3::new(g(), g(), g()) * 0.003;
        o += lat;
        if let Some(s) = leg_of(p) {
            if s == far {
                let covered = match (part_c(p), part_c(same_part(p, near))) {
                    (Some(f), Some(n)) => image_overlap(&c, &n, &f),
                    _ => 0.0,
                };
                let sig = 0.004 + 0.020 * covered;
                o += Vector3::new(g(), g(), g()) * sig;
            }
            if matches!(p, BodyPart::Foot(_)) {
                // Grazing view of the sole (camera at floor level) and steep views.
                // The sole seen edge-on from the floor.
                let graze = (1.0 - (foot_elev.abs() / 0.08).min(1.0)).powi(2);
                o += Vector3::new(g(), g(), g() * 0.5) * (0.003 + 0.012 * graze);
            }
            // Steep views foreshorten the legs.
            o += Vector3::new(g(), g(), g()) * (0.06 * shank_elev.abs());
        }
        offs.insert(p, o);
    }
    // Leg swap (which leg is in front, a depth-order flip): more likely the
    // more of the legs' fore-aft spread lies along the ray, where the image
    // cannot show it (frontal and rear views). v1 multiplied by
    // max(1 - overlap, 0.2), which made the flip least likely exactly there.
    let p_swap = 0.20 * (spread_along_ray / 0.35).min(1.0) * overlap;
    let swap = rand::Rng::random::<f64>(&mut rng) < p_swap;
    let dx = cl.x - cr.x;
    let mut out = gt.clone();
    let mut noise_rng = rng_for(seed.wrapping_add(1), camera_index, frame);
    for (v, part) in out.mesh.vertices.iter_mut().zip(&gt.parts) {
        let d = (*v - pelvis).dot(&ray);
        let mut p = *v - ray * (0.35 * d);
        p += offs.get(part).copied().unwrap_or_else(Vector3::zeros);
        if swap && let Some(s) = leg_of(*part) {
            p.x += if s == Side::Left { -dx } else { dx };
        }
        p += Vector3::new(n01.sample(&mut noise_rng), n01.sample(&mut noise_rng), n01.sample(&mut noise_rng)) * 0.003;
        *v = p;
    }
    out
}
