//! Scoring one external reconstruction (a mesh and its keypoints in the
//! world frame, the ARA recipe of [`gaitrig_gait::ara`]) against the digital
//! actor's truth with the C2C HF metric, as the paper does.
//!
//! Alignment: translation only. The mesh is moved so that its pelvis
//! keypoint lands on the truth's pelvis (one view fixes no absolute
//! position; the world frame's orientation is the recipe's, so no rotation
//! is fitted, for the reason given in [`crate::score`]).
//!
//! - Subischial score: C2C HF mean (mm) of the reconstructed vertices below
//!   the truth's ischium against the whole ground-truth surface.
//! - Leg scores: each reconstructed subischial vertex is labelled with the
//!   side of the nearest leg segment (thigh, shank, foot) of the
//!   reconstruction's own skeleton, and scored against the ground-truth
//!   surface of that leg, so a leg reconstructed where the other one is
//!   counts as misplaced. A leg with no vertex scores as the null leg.
//! - Null reconstruction (a failed view): every point at the pelvis; its
//!   score is the mean distance of the truth's region vertices from the
//!   pelvis.
//!
//! ```
//! use gaitrig_sim::actor::{Actor, ActorParams};
//! use gaitrig_sweep::mesh_score::{MeshTruth, score_mesh};
//! let a = Actor::new(ActorParams::default()).unwrap();
//! let t = a.keyframe_times()[4];
//! let truth = MeshTruth::new(a.mesh_at(t), a.keypoints_at(t)).unwrap();
//! let far = gaitrig_core::body::Side::Left;
//! // The truth itself, shifted by 30 cm: translation does not count.
//! let mut m = a.mesh_at(t).mesh;
//! let mut kp = a.keypoints_at(t);
//! for v in &mut m.vertices { v.x += 0.3; }
//! for p in &mut kp.0 { p.x += 0.3; }
//! let s = score_mesh(&m, &kp, &truth, far).unwrap();
//! // The leg scores keep the floor of the nearest-segment labelling.
//! assert!(s.subischial_mm < 1.0 && s.far_leg_mm < 20.0, "{s:?}");
//! assert!(truth.null_scores(far).subischial_mm > 300.0);
//! ```

use crate::score::ViewScores;
use gaitrig_core::body::{Keypoint, Keypoints, Side, ankle, heel, hip, knee, toe};
use gaitrig_mesh::Mesh;
use gaitrig_mesh::metric::{C2cOptions, MetricError, Reference, Region, RegionFilter, c2c_region};
use gaitrig_sim::actor::{ActorMesh, BodyPart};
use nalgebra::Point3;

/// The truth of one keyframe, ready for C2C.
#[derive(Debug)]
pub struct MeshTruth {
    kp: Keypoints,
    reference: Reference,
    subischial: RegionFilter,
    full: RegionFilter,
    /// Ground-truth surface of the left and right leg.
    legs: [Reference; 2],
    /// Mean distance of the truth's subischial and per-leg vertices from the pelvis, mm.
    null_mm: [f64; 3],
}

fn is_leg(p: BodyPart, s: Side) -> bool {
    matches!(p, BodyPart::Thigh(x) | BodyPart::Shank(x) | BodyPart::Foot(x) if x == s)
}

fn segment_distance(p: &Point3<f64>, a: &Point3<f64>, b: &Point3<f64>) -> f64 {
    let ab = b - a;
    let l2 = ab.norm_squared();
    let w = if l2 > 0.0 { ((p - a).dot(&ab) / l2).clamp(0.0, 1.0) } else { 0.0 };
    (p - (a + ab * w)).norm()
}

/// Distance of `p` from a side's leg skeleton (hip-knee, knee-ankle, heel-toe, ankle-heel).
fn leg_distance(kp: &Keypoints, s: Side, p: &Point3<f64>) -> f64 {
    let g = |k: Keypoint| kp[k];
    [(hip(s), knee(s)), (knee(s), ankle(s)), (heel(s), toe(s)), (ankle(s), heel(s))]
        .iter()
        .map(|(a, b)| segment_distance(p, &g(*a), &g(*b)))
        .fold(f64::INFINITY, f64::min)
}

impl MeshTruth {
    /// From the actor's mesh and keypoints at a keyframe.
    pub fn new(gt: ActorMesh, kp: Keypoints) -> Result<MeshTruth, MetricError> {
        let reference = Reference::new(&gt.mesh.vertices)?;
        let leg = |s: Side| -> Vec<Point3<f64>> {
            gt.mesh.vertices.iter().zip(&gt.parts).filter(|(_, p)| is_leg(**p, s)).map(|(v, _)| *v).collect()
        };
        let (l, r) = (leg(Side::Left), leg(Side::Right));
        let subischial = RegionFilter::from_keypoints(Region::Subischial, &kp);
        let pelvis = kp[Keypoint::Pelvis];
        let mean_from_pelvis = |v: &mut dyn Iterator<Item = Point3<f64>>| {
            let d: Vec<f64> = v.map(|p| (p - pelvis).norm() * 1000.0).collect();
            d.iter().sum::<f64>() / d.len().max(1) as f64
        };
        let sub_null = mean_from_pelvis(&mut gt.mesh.vertices.iter().copied().filter(|p| subischial.contains(p)));
        let null_mm = [sub_null, mean_from_pelvis(&mut l.iter().copied()), mean_from_pelvis(&mut r.iter().copied())];
        Ok(MeshTruth {
            full: RegionFilter::from_keypoints(Region::Full, &kp),
            legs: [Reference::new(&l)?, Reference::new(&r)?],
            subischial,
            reference,
            kp,
            null_mm,
        })
    }

    /// The keypoints of the truth (world frame).
    pub fn keypoints(&self) -> &Keypoints {
        &self.kp
    }

    /// What the null reconstruction scores (a failed view).
    pub fn null_scores(&self, far: Side) -> ViewScores {
        let leg = |s: Side| self.null_mm[1 + usize::from(s == Side::Right)];
        ViewScores { subischial_mm: self.null_mm[0], far_leg_mm: leg(far), near_leg_mm: leg(far.other()) }
    }
}

/// Scores a reconstructed mesh with its keypoints (world frame) against the truth.
pub fn score_mesh(mesh: &Mesh, kp: &Keypoints, truth: &MeshTruth, far: Side) -> Result<ViewScores, MetricError> {
    let shift = truth.kp[Keypoint::Pelvis] - kp[Keypoint::Pelvis];
    let pts: Vec<Point3<f64>> = mesh.vertices.iter().map(|v| v + shift).collect();
    let mut moved = *kp;
    for p in &mut moved.0 {
        *p += shift;
    }
    let copt = C2cOptions::default();
    let sub = c2c_region(&pts, &truth.reference, &truth.subischial, &copt)?.mean_mm;
    let region: Vec<Point3<f64>> = pts.into_iter().filter(|p| truth.subischial.contains(p)).collect();
    let leg = |s: Side| -> Result<f64, MetricError> {
        let mine: Vec<Point3<f64>> = region
            .iter()
            .filter(|p| {
                let (mine, other) = (leg_distance(&moved, s, p), leg_distance(&moved, s.other(), p));
                if s == Side::Left { mine <= other } else { mine < other }
            })
            .copied()
            .collect();
        if mine.is_empty() {
            return Ok(truth.null_mm[1 + usize::from(s == Side::Right)]);
        }
        Ok(c2c_region(&mine, &truth.legs[usize::from(s == Side::Right)], &truth.full, &copt)?.mean_mm)
    };
    Ok(ViewScores { subischial_mm: sub, far_leg_mm: leg(far)?, near_leg_mm: leg(far.other())? })
}

/// Why a keypoint file cannot be read.
#[derive(Debug, thiserror::Error)]
pub enum KeypointFileError {
    /// The file could not be read.
    #[error("cannot read keypoints: {source}: {}", path.display())]
    Io {
        /// Why.
        source: std::io::Error,
        /// The file.
        path: std::path::PathBuf,
    },
    /// A line is not `frame,time_s,name,x,y,z`.
    #[error("line {line}: {reason}: {}", path.display())]
    Line {
        /// 1-based line.
        line: usize,
        /// What is wrong.
        reason: String,
        /// The file.
        path: std::path::PathBuf,
    },
    /// A keypoint the score needs is missing.
    #[error("no {name} keypoint: {}", path.display())]
    Missing {
        /// The keypoint.
        name: &'static str,
        /// The file.
        path: std::path::PathBuf,
    },
}

/// Reads the recipe's `keypoints.csv` (`frame,time_s,name,x,y,z`; one frame).
pub fn read_keypoints(path: &std::path::Path) -> Result<Keypoints, KeypointFileError> {
    let text = std::fs::read_to_string(path).map_err(|source| KeypointFileError::Io { source, path: path.into() })?;
    let mut kp = Keypoints::splat(Point3::new(f64::NAN, f64::NAN, f64::NAN));
    for (i, line) in text.lines().enumerate() {
        let line = line.trim();
        if i == 0 || line.is_empty() || line.starts_with('#') {
            continue;
        }
        let bad = |reason: String| KeypointFileError::Line { line: i + 1, reason, path: path.into() };
        let f: Vec<&str> = line.split(',').collect();
        if f.len() != 6 {
            return Err(bad(format!("{} fields, expected 6", f.len())));
        }
        let Some(k) = Keypoint::from_name(f[2].trim()) else { continue };
        let mut p = [0.0; 3];
        for (j, v) in f[3..].iter().enumerate() {
            p[j] = v.trim().parse().map_err(|_| bad(format!("{v:?} is not a number")))?;
        }
        kp[k] = Point3::new(p[0], p[1], p[2]);
    }
    for k in Keypoint::ALL {
        if !kp[k].coords.iter().all(|c| c.is_finite()) {
            return Err(KeypointFileError::Missing { name: k.name(), path: path.into() });
        }
    }
    Ok(kp)
}
