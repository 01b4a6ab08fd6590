//! The mesh layer's metric regions and foot repair on the digital actor's
//! body: the actor lives above the mesh crate, so these tests live here.

#![allow(clippy::unwrap_used)]

use gaitrig_core::body::{Keypoint, Keypoints};
use gaitrig_mesh::Mesh;
use gaitrig_mesh::metric::{Reference, Region, RegionFilter};
use gaitrig_mesh::poisson::PoissonOptions;
use gaitrig_mesh::repair::{FootCut, RepairOptions, merge, merge_feet, per_foot_scores};
use nalgebra::Vector3;

#[test]
fn regions_from_keypoints() {
    let a = gaitrig_sim::actor::Actor::new(gaitrig_sim::actor::ActorParams::default()).unwrap();
    let kp = a.keypoints_at(0.2);
    let m = a.mesh_at(0.2);
    let sub = RegionFilter::from_keypoints(Region::Subischial, &kp);
    let foot = RegionFilter::from_keypoints(Region::Foot, &kp);
    use gaitrig_sim::actor::BodyPart;
    let (mut nf, mut inf) = (0, 0);
    for (p, part) in m.mesh.vertices.iter().zip(&m.parts) {
        match part {
            BodyPart::Foot(_) => {
                nf += 1;
                inf += usize::from(foot.contains(p) && sub.contains(p));
            }
            BodyPart::Head | BodyPart::Torso => assert!(!sub.contains(p) && !foot.contains(p)),
            BodyPart::Thigh(_) if p.z > kp[Keypoint::LHip.index()].z => {
                assert!(!sub.contains(p))
            }
            _ => {}
        }
    }
    assert!(inf as f64 > 0.97 * nf as f64, "{inf} of {nf} foot vertices in the foot region");
}

#[test]
fn cut_splits_the_actor_at_the_feet() {
    use gaitrig_sim::actor::{Actor, ActorParams, BodyPart};
    let a = Actor::new(ActorParams::default()).unwrap();
    let t = a.keyframe_times()[5];
    let m = a.mesh_at(t);
    let cut = FootCut::from_keypoints(&a.keypoints_at(t));
    let (mut below_foot, mut foot, mut below_other) = (0, 0, 0);
    for (p, part) in m.mesh.vertices.iter().zip(&m.parts) {
        match part {
            BodyPart::Foot(_) => {
                foot += 1;
                below_foot += usize::from(cut.below(p));
            }
            BodyPart::Thigh(_) | BodyPart::Torso | BodyPart::Head | BodyPart::Pelvis => {
                below_other += usize::from(cut.below(p))
            }
            _ => {}
        }
    }
    assert!(below_foot as f64 > 0.9 * foot as f64, "{below_foot} of {foot}");
    assert_eq!(below_other, 0);
}

fn actor_frame(k: usize) -> (gaitrig_sim::actor::ActorMesh, Keypoints) {
    use gaitrig_sim::actor::{Actor, ActorParams};
    let a = Actor::new(ActorParams::default()).unwrap();
    let t = a.keyframe_times()[k];
    (a.mesh_at(t), a.keypoints_at(t))
}

#[test]
fn points_belong_to_the_nearer_foot() {
    use gaitrig_core::body::Side;
    use gaitrig_sim::actor::BodyPart;
    let (m, kp) = actor_frame(9);
    let cut = FootCut::from_keypoints(&kp);
    for (side, want) in [(Side::Left, 0), (Side::Right, 1)] {
        let feet: Vec<_> = m.mesh.vertices.iter().zip(&m.parts).filter(|(_, p)| **p == BodyPart::Foot(side)).collect();
        let right = feet.iter().filter(|(p, _)| cut.foot_index(p) == want).count();
        assert!(right as f64 > 0.97 * feet.len() as f64, "{side:?}: {right} of {}", feet.len());
    }
    let ext = FootCut::from_extent(&m.mesh.vertices);
    assert_eq!(ext.foot_index(&m.mesh.vertices[0]), 0);
    assert_eq!(ext.foot_areas(&m.mesh)[0], ext.foot_areas(&m.mesh)[1]);
}

/// The actor's mesh with one foot moved by `off` (a misplaced foot).
fn with_foot_moved(m: &gaitrig_sim::actor::ActorMesh, side: gaitrig_core::body::Side, off: Vector3<f64>) -> Mesh {
    use gaitrig_sim::actor::BodyPart;
    let mut out = m.mesh.clone();
    for (v, p) in out.vertices.iter_mut().zip(&m.parts) {
        if *p == BodyPart::Foot(side) {
            *v += off;
        }
    }
    out.normals = None;
    out
}

#[test]
fn a_misplaced_rfg_foot_is_not_taken_and_the_alp_keeps_it() {
    use gaitrig_core::body::Side;
    let (m, kp) = actor_frame(4);
    let rfg = with_foot_moved(&m, Side::Right, Vector3::new(0.0, 0.0, 0.25));
    let opt = RepairOptions { poisson: PoissonOptions { depth: 6, ..PoissonOptions::default() }, ..Default::default() };
    let (out, rep) = merge(&m.mesh, &rfg, Some(&kp), None, &opt).unwrap();
    assert_eq!(rep.rfg_feet, [true, false], "{:?}", rep.foot_areas_cm2);
    let cut = FootCut::from_keypoints(&kp);
    let (before, after) = (cut.foot_areas(&m.mesh), cut.foot_areas(&out));
    for i in 0..2 {
        assert!((after[i] / before[i] - 1.0).abs() < 0.1, "foot {i}: {before:?} -> {after:?}");
    }
    // Only the ankle's skin is left on the RFG's right foot side.
    let [alp_r, rfg_r] = rep.foot_areas_cm2[1];
    assert!(rfg_r < 0.3 * alp_r, "{:?}", rep.foot_areas_cm2);
    // Both feet of the merge are on the true surface.
    let rf = Reference::new(&m.mesh.vertices).unwrap();
    let s = per_foot_scores(&out.vertices, &rf, &cut).unwrap();
    assert!(s[0].unwrap() < 1.0 && s[1].unwrap() < 1.0, "{s:?}");
    // Keeping the ALP's foot (None) is the same decision made by the caller.
    let (_, rep) = merge_feet(&m.mesh, [Some(&m.mesh), None], Some(&kp), None, &opt).unwrap();
    assert_eq!(rep.rfg_feet, [true, false]);
    assert!(rep.icp_right.is_none());
}
