//! Mesh repair (paper, section II-F): the legs of the mesh with accurate leg
//! positioning (ALP) joined with the feet of the mesh with robust foot
//! geometry (RFG).
//!
//! 1. Align ([`AlignOn`], default none): the RFG mesh's vertices are
//!    registered to the ALP mesh's (those of the foot region, or all) by
//!    point-to-plane ICP ([`super::icp`]), coarse to fine over
//!    [`RepairOptions::icp_distances`] (3, 1.5, 0.75 cm), from the identity.
//!    Without registration ICP only evaluates how well the feet agree as
//!    given (fitness and inlier RMSE of the identity at 0.75 cm).
//! 2. Cut: per foot, a plane across the shank axis (ankle -> knee) at the
//!    foot height above the ankle centre: `foot_top` of the foot region, 6 cm
//!    for a 20 cm foot, scaled with the heel-toe length. A point belongs to
//!    the foot with the nearer heel-toe segment ([`FootCut::foot_index`]) and
//!    is on its foot side when it is below that plane and within the foot
//!    radius (11.5 cm for a 20 cm foot) of the segment; the ALP side drops a
//!    replaced foot within twice that radius (its feet may lie off). Without
//!    keypoints, the cut is horizontal at 8.5 % of the ALP mesh's height and
//!    both feet are one.
//! 3. Per foot, whether to take the RFG's: [`merge_feet`] takes an RFG mesh
//!    per foot (`None`: the ALP is that foot's best camera and keeps it), and
//!    a foot is taken only if the RFG's triangles on its foot side cover at
//!    least [`MIN_FOOT_AREA_RATIO`] (half) of the ALP's area there. Else the
//!    ALP keeps that foot.
//! 4. Join: the ALP vertices above the cut and the aligned RFG vertices below
//!    it, each with its mesh's (area-weighted, outward) vertex normal, are
//!    reconstructed by screened Poisson ([`super::poisson`]), trimmed where
//!    the sample density is low. The repaired mesh ([`join`]) is the kept
//!    input surface (the input triangles whose vertices were all kept) as
//!    it is, plus the Poisson triangles with a vertex farther than
//!    [`RepairOptions::snap_cells`] cells (3) from it in the join zone of a
//!    replaced foot (within the ALP margin of it, up to one cut height above
//!    the cut, [`FootCut::near_cut`]): Poisson only fills the join, and its
//!    vertices near the kept surface are projected onto it ([`snap`]) so
//!    that the fill meets it. Vertices whose closest kept point is on the
//!    kept surface's border are not projected, so the fill spans the seam;
//!    the repaired mesh is therefore not watertight: the fill overlaps the
//!    kept surfaces' borders by up to 3 cells instead of sharing their
//!    vertices.
//! 5. Score (with a reference): the full, subischial and foot-region C2C HF
//!    means (mm) of the ALP, the RFG and the repaired mesh against the
//!    reference, each mesh sampled uniformly over its surface
//!    ([`score_mesh`]; vertices would weight the reconstruction's dense rings
//!    and the Poisson mesh's even grid differently).
//! 6. Check the feet taken ([`FootCheck`]): per foot, how far the RFG's foot
//!    surface lies from the ALP's own (no reference needed), and with a
//!    reference each one's foot score on that foot alone; a taken RFG foot
//!    whose score is worse than the ALP's own is named in
//!    [`MergeReport::warnings`] (the area check of step 3 does not see a foot
//!    that is present but worse). Without a reference, a disagreement over
//!    [`FOOT_DISAGREEMENT_MM`] is reported as a reason to check.
//!
//! Registration region ([`AlignOn`]): the default is [`AlignOn::None`],
//! for meshes that share the world frame (the synthetic model's): a rigid
//! fit onto the ALP moves good RFG feet towards the ALP's errors. `Foot`
//! and `Body` are for meshes in different frames (a real ARA's normalised
//! outputs). The measurements behind steps 3 and 4, the join zone and this
//! default are in `docs/mesh-repair.md`.
//!
//! The merge report is JSON with a `version` field ([`MergeReport`]).
//!
//! ```no_run
//! use gaitrig_mesh::{io::read_mesh, repair::{merge, RepairOptions}};
//! let alp = read_mesh("alp.ply".as_ref()).unwrap();
//! let rfg = read_mesh("rfg.ply".as_ref()).unwrap();
//! let (mesh, report) = merge(&alp, &rfg, None, None, &RepairOptions::default()).unwrap();
//! assert!(report.icp.fitness > 0.0 && !mesh.triangles.is_empty());
//! ```

use super::icp::{IcpError, IcpMethod, IcpOptions, IcpResult, icp_multiscale};
use super::metric::{C2cOptions, MetricError, Reference, Region, RegionFilter, c2c_region, sample_surface};
use super::poisson::{PoissonError, PoissonOptions, reconstruct};
use super::{Mesh, UnknownName};
use gaitrig_core::body::{Keypoint, Keypoints};
use nalgebra::{Point3, Vector3};
use serde::Serialize;
use std::path::{Path, PathBuf};

/// Which mesh of a repair an error or a score is about.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum MeshRole {
    /// The mesh with accurate leg positioning (ALP): its legs are kept.
    Legs,
    /// The mesh with robust foot geometry (RFG): its feet are kept.
    Feet,
    /// The ground truth the meshes are scored against.
    Reference,
    /// The repaired mesh.
    Repaired,
    /// A reconstruction scored on its own (a candidate for either part).
    Reconstruction,
}

impl std::fmt::Display for MeshRole {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            MeshRole::Legs => "legs",
            MeshRole::Feet => "feet",
            MeshRole::Reference => "reference",
            MeshRole::Repaired => "repaired",
            MeshRole::Reconstruction => "reconstruction",
        })
    }
}

/// A side of the foot cut.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum CutSide {
    /// Above the cut: the legs.
    Above,
    /// Below the cut: the feet.
    Below,
}

impl std::fmt::Display for CutSide {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            CutSide::Above => "above",
            CutSide::Below => "below",
        })
    }
}

/// Errors of mesh repair; the CLI adds the file of the mesh `which` names.
#[derive(Debug, thiserror::Error)]
pub enum RepairError {
    /// A mesh has no triangles, so no oriented normals.
    #[error("the {which} mesh has no triangles (repair needs a surface with oriented normals)")]
    NoFaces {
        /// Which mesh.
        which: MeshRole,
    },
    /// A mesh has too few vertices in the foot region.
    #[error("the {which} mesh has {found} vertices in the foot region (need at least {min})")]
    EmptyFoot {
        /// Which mesh.
        which: MeshRole,
        /// Found.
        found: usize,
        /// Needed.
        min: usize,
    },
    /// [`merge_feet`] was given no RFG mesh for either foot.
    #[error("no feet mesh for either foot: nothing to merge")]
    NoFeetMesh,
    /// Nothing is left of a mesh on its side of the cut.
    #[error("the {which} mesh has no vertices {side} the foot cut")]
    EmptyCut {
        /// Which mesh.
        which: MeshRole,
        /// The side that is empty.
        side: CutSide,
    },
    /// ICP failed.
    #[error("aligning the feet mesh to the legs mesh on the foot region: {0}")]
    Icp(#[from] IcpError),
    /// Poisson failed.
    #[error("Poisson reconstruction of the merged points: {0}")]
    Poisson(#[from] PoissonError),
    /// Scoring failed.
    #[error("scoring the {which} mesh against the reference: {source}")]
    Metric {
        /// Which mesh.
        which: MeshRole,
        /// Cause.
        source: MetricError,
    },
    /// The keypoint file cannot be read.
    #[error("cannot read keypoints: {source}: {}", path.display())]
    KeypointsIo {
        /// Why.
        source: std::io::Error,
        /// The file.
        path: PathBuf,
    },
    /// The keypoint file is malformed or incomplete.
    #[error("keypoints: {source}: {}", path.display())]
    Keypoints {
        /// What is wrong.
        source: KeypointsError,
        /// The file.
        path: PathBuf,
    },
}

/// What is wrong with a keypoint CSV ([`parse_keypoints`]).
#[derive(Debug, Clone, thiserror::Error)]
pub enum KeypointsError {
    /// No header row.
    #[error("empty file")]
    Empty,
    /// A needed column is missing from the header.
    #[error("no column {0:?}")]
    NoColumn(&'static str),
    /// A frame number is not an integer.
    #[error("line {line}: frame {value:?} is not an integer")]
    BadFrame {
        /// 1-based line.
        line: usize,
        /// The text.
        value: String,
    },
    /// A `time_s` is not a number.
    #[error("line {line}: time_s {value:?} is not a number")]
    BadTime {
        /// 1-based line.
        line: usize,
        /// The text.
        value: String,
    },
    /// A coordinate is not a finite number.
    #[error("line {line}: a {} coordinate is not a number", keypoint.name())]
    BadCoordinate {
        /// 1-based line.
        line: usize,
        /// The keypoint.
        keypoint: Keypoint,
    },
    /// The CSV reader could not read a row.
    #[error("line {line}: {source}")]
    Csv {
        /// 1-based line.
        line: usize,
        /// The CSV reader's error.
        source: std::sync::Arc<csv::Error>,
    },
    /// No frame was asked for, and the file holds several.
    #[error("{0} frames in the file: say which one")]
    SeveralFrames(usize),
    /// The frame asked for is not in the file.
    #[error("no frame {0}")]
    NoFrame(u64),
    /// A keypoint is missing from the frame.
    #[error("keypoint {} missing", .0.name())]
    Missing(Keypoint),
}

/// Where the RFG mesh is registered to the ALP mesh.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum AlignOn {
    /// No registration: the meshes share a frame (world-frame
    /// reconstructions, as the synthetic model's). ICP only evaluates the
    /// agreement of the feet as given (fitness and RMSE of the identity).
    None,
    /// The foot region (issue 8's choice): right when the ALP feet are in
    /// the right place and only their surface is broken.
    Foot,
    /// The whole body: right when the ALP feet are misplaced too, since then
    /// aligning the RFG feet onto them carries the misplacement over.
    Body,
}

impl std::str::FromStr for AlignOn {
    type Err = UnknownName;
    fn from_str(s: &str) -> Result<AlignOn, UnknownName> {
        match s {
            "none" => Ok(AlignOn::None),
            "foot" => Ok(AlignOn::Foot),
            "body" => Ok(AlignOn::Body),
            _ => Err(UnknownName { what: "registration region", name: s.to_string(), expected: "none, foot or body" }),
        }
    }
}

/// Options of [`merge`].
#[derive(Debug, Clone, PartialEq)]
pub struct RepairOptions {
    /// The registration region.
    pub align: AlignOn,
    /// ICP metric and convergence (its distance is overridden by the schedule).
    pub icp: IcpOptions,
    /// Maximum correspondence distances, coarse to fine (metres).
    pub icp_distances: Vec<f64>,
    /// Poisson options.
    pub poisson: PoissonOptions,
    /// The join's distance, in Poisson cells: Poisson triangles with all
    /// vertices within it of the kept input surface (not on its border) are
    /// left out, and their vertices there projected onto it ([`join`]). 0:
    /// the repaired mesh is the Poisson surface alone.
    pub snap_cells: f64,
}

impl Default for RepairOptions {
    fn default() -> Self {
        RepairOptions {
            align: AlignOn::None,
            icp: IcpOptions { method: IcpMethod::PointToPlane, max_iterations: 50, ..IcpOptions::default() },
            icp_distances: vec![0.03, 0.015, 0.0075],
            poisson: PoissonOptions::default(),
            snap_cells: 3.0,
        }
    }
}

/// Mean C2C HF (mm) per region.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct RegionScores {
    /// Whole body.
    pub full: f64,
    /// Below the ischium.
    pub subischial: f64,
    /// Feet.
    pub foot: f64,
}

/// Scores before and after.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct ScoreComparison {
    /// The ALP (legs) mesh.
    pub legs: RegionScores,
    /// The RFG (feet) mesh, as given (before alignment; the left foot's with
    /// an RFG per foot).
    pub feet: RegionScores,
    /// The repaired mesh.
    pub repaired: RegionScores,
}

/// A taken RFG foot and the ALP's own disagree by more than this (mean, mm):
/// without a reference, the report says to check the merge.
pub const FOOT_DISAGREEMENT_MM: f64 = 15.0;

/// The check of one foot ([`merge_feet`], step 6).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct FootCheck {
    /// Whether the RFG's foot was taken.
    pub taken: bool,
    /// Mean distance from the RFG's foot surface (samples on the foot side
    /// of the cut) to the ALP's foot surface, mm: how far the two disagree.
    pub disagreement_mm: Option<f64>,
    /// With a reference: the ALP's own foot's mean C2C, mm.
    pub legs_foot_mm: Option<f64>,
    /// With a reference: the RFG's foot's mean C2C, mm.
    pub feet_foot_mm: Option<f64>,
    /// With a reference: the RFG's foot is worse than the ALP's own.
    pub feet_worse: Option<bool>,
}

/// What [`merge`] did.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct MergeReport {
    /// Format version (4).
    pub version: u32,
    /// The registration region.
    pub align: AlignOn,
    /// The registration of the RFG to the ALP mesh (of the left foot's RFG
    /// with an RFG per foot).
    pub icp: IcpResult,
    /// With two different RFG meshes ([`merge_feet`]): the right foot's.
    pub icp_right: Option<IcpResult>,
    /// Foot-region vertices of the ALP and of the RFG mesh used by ICP.
    pub icp_points: [usize; 2],
    /// How the cut was placed.
    pub cut_from: CutFrom,
    /// Cut height above the ankle centre along the shank (keypoints) or above the floor (extent), m.
    pub cut_height_m: f64,
    /// Per foot (left, right; both alike for an extent cut): whether the
    /// RFG's foot was taken (see [`MIN_FOOT_AREA_RATIO`]).
    pub rfg_feet: [bool; 2],
    /// Per foot: the surface area of the ALP's and of the (aligned) RFG's
    /// triangles on the foot side of the cut, cm^2.
    pub foot_areas_cm2: [[f64; 2]; 2],
    /// ALP points kept (above the cut) and RFG points kept (below it).
    pub merged_points: [usize; 2],
    /// Vertices and triangles of the repaired mesh.
    pub vertices: usize,
    /// Triangles of the repaired mesh.
    pub triangles: usize,
    /// Region scores, with a reference.
    pub scores: Option<ScoreComparison>,
    /// Per foot (left, right): the RFG's foot against the ALP's own.
    pub foot_check: [FootCheck; 2],
    /// Plain sentences about feet taken that are (or may be) worse than the
    /// legs' own; empty when nothing is wrong.
    pub warnings: Vec<String>,
}

/// How the foot cut was placed (JSON `"keypoints"` or `"extent"`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum CutFrom {
    /// Per foot, from the keypoints ([`FootCut::Keypoints`]).
    Keypoints,
    /// Horizontal, from the legs mesh's extent ([`FootCut::Extent`]).
    Extent,
}

impl std::fmt::Display for CutFrom {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            CutFrom::Keypoints => "keypoints",
            CutFrom::Extent => "extent",
        })
    }
}

/// Ankle centre, unit shank axis, heel and toe of one foot.
pub type FootAxes = (Point3<f64>, Vector3<f64>, Point3<f64>, Point3<f64>);

/// The foot side of the cut.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum FootCut {
    /// From keypoints: per foot, shank-axis plane and heel-toe neighbourhood.
    Keypoints {
        /// Per foot: ankle centre, unit shank axis, heel, toe.
        feet: [FootAxes; 2],
        /// Cut height above the ankle along the shank axis, m.
        height: f64,
        /// Radius around the heel-toe segment, m.
        radius: f64,
    },
    /// Horizontal, from the extent.
    Extent {
        /// Cut height, m (world z).
        z: f64,
        /// Floor height (lowest point), m.
        floor: f64,
    },
}

impl FootCut {
    /// From keypoints (indexed by [`Keypoint::index`]), with the foot region's
    /// dimensions.
    pub fn from_keypoints(kp: &Keypoints) -> FootCut {
        let g = |k: Keypoint| kp[k.index()];
        let foot_len =
            0.5 * ((g(Keypoint::LToe) - g(Keypoint::LHeel)).norm() + (g(Keypoint::RToe) - g(Keypoint::RHeel)).norm());
        let axis = |a: Keypoint, k: Keypoint| {
            let v = g(k) - g(a);
            if v.norm() > 1e-9 { v.normalize() } else { Vector3::z() }
        };
        FootCut::Keypoints {
            feet: [
                (g(Keypoint::LAnkle), axis(Keypoint::LAnkle, Keypoint::LKnee), g(Keypoint::LHeel), g(Keypoint::LToe)),
                (g(Keypoint::RAnkle), axis(Keypoint::RAnkle, Keypoint::RKnee), g(Keypoint::RHeel), g(Keypoint::RToe)),
            ],
            height: 0.06 * foot_len / 0.2,
            radius: 0.115 * foot_len / 0.2,
        }
    }

    /// Horizontal at 8.5 % of the height of `points` above their lowest point.
    pub fn from_extent(points: &[Point3<f64>]) -> FootCut {
        let zmin = points.iter().map(|p| p.z).fold(f64::INFINITY, f64::min);
        let zmax = points.iter().map(|p| p.z).fold(f64::NEG_INFINITY, f64::max);
        FootCut::Extent { z: zmin + 0.085 * (zmax - zmin).max(0.0), floor: zmin }
    }

    /// Whether `p` is on the foot side.
    pub fn below(&self, p: &Point3<f64>) -> bool {
        self.below_within(p, 1.0)
    }

    /// [`FootCut::below`] with the radius scaled by `scale`.
    pub fn below_within(&self, p: &Point3<f64>, scale: f64) -> bool {
        match *self {
            FootCut::Keypoints { feet, height, radius } => feet.iter().any(|&(ankle, axis, heel, toe)| {
                let radius = radius * scale;
                if (p - ankle).dot(&axis) >= height {
                    return false;
                }
                let ab = toe - heel;
                let u = ((p - heel).dot(&ab) / ab.norm_squared().max(1e-12)).clamp(0.0, 1.0);
                (p - (heel + ab * u)).norm() < radius
            }),
            FootCut::Extent { z, .. } => p.z < z,
        }
    }

    /// The foot a point belongs to: the one with the nearest heel-toe
    /// segment (0 for an extent cut, which treats both feet as one).
    pub fn foot_index(&self, p: &Point3<f64>) -> usize {
        match *self {
            FootCut::Keypoints { feet, .. } => {
                let d = |(_, _, heel, toe): FootAxes| {
                    let ab = toe - heel;
                    let u = ((p - heel).dot(&ab) / ab.norm_squared().max(1e-12)).clamp(0.0, 1.0);
                    (p - (heel + ab * u)).norm()
                };
                usize::from(d(feet[1]) < d(feet[0]))
            }
            FootCut::Extent { .. } => 0,
        }
    }

    /// Whether `p` is on the foot side of foot `i`'s cut, its radius scaled
    /// by `scale` (an extent cut: below its height, for either `i`).
    pub fn below_foot(&self, i: usize, p: &Point3<f64>, scale: f64) -> bool {
        match *self {
            FootCut::Keypoints { feet, height, radius } => {
                let (ankle, axis, heel, toe) = feet[i.min(1)];
                if (p - ankle).dot(&axis) >= height {
                    return false;
                }
                let ab = toe - heel;
                let u = ((p - heel).dot(&ab) / ab.norm_squared().max(1e-12)).clamp(0.0, 1.0);
                (p - (heel + ab * u)).norm() < radius * scale
            }
            FootCut::Extent { z, .. } => p.z < z,
        }
    }

    /// Whether `p` is in foot `i`'s join zone: within `scale` radii of its
    /// heel-toe segment and below twice the cut height (one cut height
    /// above the cut; an extent cut: below twice its height above the floor).
    pub fn near_cut(&self, i: usize, p: &Point3<f64>, scale: f64) -> bool {
        match *self {
            FootCut::Keypoints { feet, height, radius } => {
                let doubled = FootCut::Keypoints { feet, height: 2.0 * height, radius };
                doubled.below_foot(i, p, scale)
            }
            FootCut::Extent { z, floor } => p.z < floor + 2.0 * (z - floor),
        }
    }

    /// Per foot, the area (m^2) of the triangles of `mesh` whose centroid
    /// belongs to that foot ([`FootCut::foot_index`]) and lies on its foot
    /// side. An extent cut counts everything below it as foot 0, and foot 1
    /// gets the same figure.
    pub fn foot_areas(&self, mesh: &Mesh) -> [f64; 2] {
        let mut area = [0.0; 2];
        for t in &mesh.triangles {
            let [Some(a), Some(b), Some(c)] = t.map(|i| mesh.vertices.get(i as usize)) else {
                continue;
            };
            let g = Point3::from((a.coords + b.coords + c.coords) / 3.0);
            let f = self.foot_index(&g);
            if self.below_foot(f, &g, 1.0) {
                area[f] += 0.5 * (b - a).cross(&(c - a)).norm();
            }
        }
        if matches!(self, FootCut::Extent { .. }) {
            area[1] = area[0];
        }
        area
    }

    fn height(&self) -> f64 {
        match *self {
            FootCut::Keypoints { height, .. } => height,
            FootCut::Extent { z, floor } => z - floor,
        }
    }
}

/// The radius scale of the foot cut on the ALP side.
pub const ALP_MARGIN: f64 = 2.0;

/// The RFG's foot is taken only where its area on the foot side of the
/// cut is at least this share of the ALP's there (a foot moved out of the
/// foot region, as a leg swap or a large offset leaves it, would otherwise
/// replace the ALP's foot by nothing).
pub const MIN_FOOT_AREA_RATIO: f64 = 0.5;

/// Fewest foot-region vertices ICP works with.
pub const MIN_FOOT_POINTS: usize = 30;

/// Surface samples per square metre of [`score_mesh`] (2 per cm^2).
pub const SAMPLES_PER_M2: f64 = 20_000.0;

/// Region scores of a mesh's surface, sampled uniformly ([`SAMPLES_PER_M2`],
/// seed 1), so that meshes with different vertex layouts (a reconstruction
/// and its Poisson repair) are weighted alike.
pub fn score_mesh(
    mesh: &Mesh,
    reference: &Reference,
    filter_of: &dyn Fn(Region) -> RegionFilter,
    which: MeshRole,
) -> Result<RegionScores, RepairError> {
    let n = (mesh.area() * SAMPLES_PER_M2).ceil() as usize;
    let pts = sample_surface(mesh, n.clamp(1, 2_000_000), 1);
    score_regions(&pts, reference, filter_of, 1, which)
}

/// Region scores of `points` against an indexed reference.
pub fn score_regions(
    points: &[Point3<f64>],
    reference: &Reference,
    filter_of: &dyn Fn(Region) -> RegionFilter,
    stride: usize,
    which: MeshRole,
) -> Result<RegionScores, RepairError> {
    let pts: Vec<Point3<f64>> = points.iter().step_by(stride.max(1)).copied().collect();
    let s = |r: Region| {
        c2c_region(&pts, reference, &filter_of(r), &C2cOptions::default())
            .map(|s| s.mean_mm)
            .map_err(|source| RepairError::Metric { which, source })
    };
    Ok(RegionScores { full: s(Region::Full)?, subischial: s(Region::Subischial)?, foot: s(Region::Foot)? })
}

/// Per foot (left, right), the C2C HF mean (mm) of the `points` on that
/// foot's side of the cut ([`FootCut::foot_index`], [`FootCut::below_foot`];
/// the foot region split between the feet); `None` where none lies there.
pub fn per_foot_scores(
    points: &[Point3<f64>],
    reference: &Reference,
    cut: &FootCut,
) -> Result<[Option<f64>; 2], MetricError> {
    let (pts, side): (Vec<Point3<f64>>, Vec<usize>) = points
        .iter()
        .filter_map(|p| {
            let f = cut.foot_index(p);
            cut.below_foot(f, p, 1.0).then_some((*p, f))
        })
        .unzip();
    if pts.is_empty() {
        return Ok([None, None]);
    }
    let d = super::metric::c2c_distances(&pts, reference, &C2cOptions::default())?;
    let mut sum = [0.0; 2];
    let mut n = [0usize; 2];
    for (d, &f) in d.iter().zip(&side) {
        sum[f] += d * 1000.0;
        n[f] += 1;
    }
    Ok([0, 1].map(|i| (n[i] > 0).then(|| sum[i] / n[i] as f64)))
}

/// Merges the ALP `legs` with the RFG `feet`. `keypoints` place the foot
/// region and the cut (else the ALP mesh's extent does); with a `reference`
/// the region scores before and after are reported.
pub fn merge(
    legs: &Mesh,
    feet: &Mesh,
    keypoints: Option<&Keypoints>,
    reference: Option<&Mesh>,
    opt: &RepairOptions,
) -> Result<(Mesh, MergeReport), RepairError> {
    merge_feet(legs, [Some(feet), Some(feet)], keypoints, reference, opt)
}

/// [`merge`] with an RFG per foot (left, right; an extent cut uses the left
/// one for both): `None` keeps the ALP's own foot (the ALP is that foot's
/// best camera); both `None` is [`RepairError::NoFeetMesh`]. Each distinct
/// RFG mesh is registered on its own.
pub fn merge_feet(
    legs: &Mesh,
    feet: [Option<&Mesh>; 2],
    keypoints: Option<&Keypoints>,
    reference: Option<&Mesh>,
    opt: &RepairOptions,
) -> Result<(Mesh, MergeReport), RepairError> {
    if legs.triangles.is_empty() {
        return Err(RepairError::NoFaces { which: MeshRole::Legs });
    }
    let feet = match keypoints {
        Some(_) => feet,
        None => [feet[0], feet[0]],
    };
    // The distinct RFG meshes, and which of them each foot takes.
    let mut rfgs: Vec<&Mesh> = Vec::new();
    let mut of_foot = [None; 2];
    for (i, m) in feet.iter().enumerate() {
        if let Some(m) = m {
            if m.triangles.is_empty() {
                return Err(RepairError::NoFaces { which: MeshRole::Feet });
            }
            let j = rfgs.iter().position(|r| std::ptr::eq(*r, *m)).unwrap_or_else(|| {
                rfgs.push(m);
                rfgs.len() - 1
            });
            of_foot[i] = Some(j);
        }
    }
    let Some(&first) = rfgs.first() else {
        return Err(RepairError::NoFeetMesh);
    };
    let filter_of = |r: Region| match keypoints {
        Some(kp) => RegionFilter::from_keypoints(r, kp),
        None => RegionFilter::from_extent(r, &legs.vertices),
    };
    let foot = filter_of(Region::Foot);
    let cut = keypoints.map_or_else(|| FootCut::from_extent(&legs.vertices), FootCut::from_keypoints);
    // 1. Align on the foot region.
    let legs_n = legs.vertex_normals();
    let (tgt, tgt_n): (Vec<Point3<f64>>, Vec<Vector3<f64>>) = legs
        .vertices
        .iter()
        .zip(&legs_n)
        .filter(|(p, n)| (opt.align == AlignOn::Body || foot.contains(p)) && n.norm_squared() > 0.5)
        .map(|(p, n)| (*p, *n))
        .unzip();
    // Both meshes must have feet, whatever the registration region.
    let n_foot = |m: &Mesh| m.vertices.iter().filter(|p| foot.contains(p)).count();
    for (which, found) in
        std::iter::once((MeshRole::Legs, n_foot(legs))).chain(rfgs.iter().map(|m| (MeshRole::Feet, n_foot(m))))
    {
        if found < MIN_FOOT_POINTS {
            return Err(RepairError::EmptyFoot { which, found, min: MIN_FOOT_POINTS });
        }
    }
    let mut regs = Vec::new();
    let mut src_len = 0;
    for m in &rfgs {
        let src: Vec<Point3<f64>> =
            m.vertices.iter().filter(|p| opt.align == AlignOn::Body || foot.contains(p)).copied().collect();
        src_len = src_len.max(src.len());
        let reg = match opt.align {
            AlignOn::None => {
                let finest = opt.icp_distances.last().copied().unwrap_or(opt.icp.max_correspondence_distance);
                let eval = IcpOptions { max_iterations: 0, ..opt.icp };
                icp_multiscale(&src, &tgt, Some(&tgt_n), &nalgebra::Isometry3::identity(), &[finest], &eval)?
            }
            AlignOn::Foot | AlignOn::Body => icp_multiscale(
                &src,
                &tgt,
                Some(&tgt_n),
                &nalgebra::Isometry3::identity(),
                &opt.icp_distances,
                &opt.icp,
            )?,
        };
        regs.push(reg);
    }
    let isos: Vec<_> = regs.iter().map(IcpResult::isometry).collect();
    let aligned: Vec<Mesh> = rfgs
        .iter()
        .zip(&isos)
        .map(|(m, iso)| Mesh {
            vertices: m.vertices.iter().map(|p| iso * p).collect(),
            triangles: m.triangles.clone(),
            normals: None,
        })
        .collect();
    // 2. Per foot: take the RFG's only where the RFG has a foot there.
    let alp_area = cut.foot_areas(legs);
    let rfg_area: [f64; 2] = std::array::from_fn(|i| of_foot[i].map_or(0.0, |j| cut.foot_areas(&aligned[j])[i]));
    let take: [bool; 2] = std::array::from_fn(|i| {
        of_foot[i].is_some() && rfg_area[i] > 0.0 && rfg_area[i] >= MIN_FOOT_AREA_RATIO * alp_area[i]
    });
    // 3. Cut and join.
    let mut pts = Vec::new();
    let mut nrm = Vec::new();
    // Where each input vertex went in `pts` (u32::MAX: not kept).
    let mut legs_at = vec![u32::MAX; legs.vertices.len()];
    // The ALP loses a replaced foot with a wider margin: its feet may lie a
    // few cm off (a fragment left beside the RFG feet would become a blob).
    for (i, (p, n)) in legs.vertices.iter().zip(&legs_n).enumerate() {
        let f = cut.foot_index(p);
        if !(take[f] && cut.below_foot(f, p, ALP_MARGIN)) && n.norm_squared() > 0.5 {
            legs_at[i] = pts.len() as u32;
            pts.push(*p);
            nrm.push(*n);
        }
    }
    let n_legs = pts.len();
    let mut feet_at: Vec<Vec<u32>> = Vec::new();
    for (j, m) in aligned.iter().enumerate() {
        let mut at = vec![u32::MAX; m.vertices.len()];
        let normals = rfgs[j].vertex_normals();
        for (i, (q, n)) in m.vertices.iter().zip(&normals).enumerate() {
            let f = cut.foot_index(q);
            if take[f] && of_foot[f] == Some(j) && cut.below_foot(f, q, 1.0) && n.norm_squared() > 0.5 {
                at[i] = pts.len() as u32;
                pts.push(*q);
                nrm.push(isos[j].rotation * n);
            }
        }
        feet_at.push(at);
    }
    let n_feet = pts.len() - n_legs;
    if n_legs == 0 {
        return Err(RepairError::EmptyCut { which: MeshRole::Legs, side: CutSide::Above });
    }
    // The kept input surface: the triangles whose vertices were all kept.
    let support: Vec<[u32; 3]> = std::iter::once((legs, &legs_at))
        .chain(aligned.iter().zip(&feet_at))
        .flat_map(|(m, at)| {
            m.triangles.iter().filter_map(move |t| {
                let u = t.map(|i| at.get(i as usize).copied().unwrap_or(u32::MAX));
                u.iter().all(|&i| i != u32::MAX).then_some(u)
            })
        })
        .collect();
    let mesh = if n_feet == 0 {
        // No RFG foot is taken: the ALP stays as it is.
        legs.clone()
    } else {
        let poisson = reconstruct(&pts, &nrm, &opt.poisson)?;
        let (lo, hi) = pts.iter().fold((pts[0], pts[0]), |(lo, hi), p| (lo.inf(p), hi.sup(p)));
        let cell = 1.1 * (hi - lo).max() / 2f64.powi(opt.poisson.depth as i32);
        // The join zone: around each replaced foot, within the ALP's margin
        // and up to one cut height above the cut (Poisson's departures from
        // the kept surface elsewhere, bridges between arms and torso, are
        // not the join).
        let zone = |p: &Point3<f64>| {
            let f = cut.foot_index(p);
            take[f] && cut.near_cut(f, p, ALP_MARGIN)
        };
        if opt.snap_cells > 0.0 { join(&pts, &support, poisson, opt.snap_cells * cell, &zone) } else { poisson }
    };
    // 4. Score.
    let scores = match reference {
        None => None,
        Some(r) => {
            let rf = Reference::new(&r.vertices)
                .map_err(|source| RepairError::Metric { which: MeshRole::Reference, source })?;
            Some(ScoreComparison {
                legs: score_mesh(legs, &rf, &filter_of, MeshRole::Legs)?,
                feet: score_mesh(first, &rf, &filter_of, MeshRole::Feet)?,
                repaired: score_mesh(&mesh, &rf, &filter_of, MeshRole::Repaired)?,
            })
        }
    };
    // 5. Check the feet against the legs' own.
    let (foot_check, warnings) = check_feet(legs, &aligned, &of_foot, take, &cut, reference)?;
    let mut regs = regs.into_iter();
    let report = MergeReport {
        version: 4,
        align: opt.align,
        icp_points: [tgt.len(), src_len],
        icp: regs.next().unwrap_or_else(|| unreachable!("one registration per RFG mesh, at least one")),
        icp_right: regs.next(),
        cut_from: if keypoints.is_some() { CutFrom::Keypoints } else { CutFrom::Extent },
        cut_height_m: cut.height(),
        rfg_feet: take,
        foot_areas_cm2: [0, 1].map(|i| [alp_area[i] * 1e4, rfg_area[i] * 1e4]),
        merged_points: [n_legs, n_feet],
        vertices: mesh.vertices.len(),
        triangles: mesh.triangles.len(),
        scores,
        foot_check,
        warnings,
    };
    Ok((mesh, report))
}

/// Step 6 of [`merge_feet`]: per foot, the RFG's foot against the ALP's own.
fn check_feet(
    legs: &Mesh,
    aligned: &[Mesh],
    of_foot: &[Option<usize>; 2],
    take: [bool; 2],
    cut: &FootCut,
    reference: Option<&Mesh>,
) -> Result<([FootCheck; 2], Vec<String>), RepairError> {
    let samples = |m: &Mesh| {
        let n = (m.area() * SAMPLES_PER_M2).ceil() as usize;
        sample_surface(m, n.clamp(1, 2_000_000), 1)
    };
    let foot_side = |pts: &[Point3<f64>], f: usize| -> Vec<Point3<f64>> {
        pts.iter().filter(|p| cut.foot_index(p) == f && cut.below_foot(f, p, 1.0)).copied().collect()
    };
    let legs_pts = samples(legs);
    let rfg_pts: Vec<Vec<Point3<f64>>> = aligned.iter().map(samples).collect();
    let reference = match reference {
        Some(r) => Some(
            Reference::new(&r.vertices).map_err(|source| RepairError::Metric { which: MeshRole::Reference, source })?,
        ),
        None => None,
    };
    let metric = |which| move |source| RepairError::Metric { which, source };
    let legs_scores = match &reference {
        Some(r) => per_foot_scores(&legs_pts, r, cut).map_err(metric(MeshRole::Legs))?,
        None => [None, None],
    };
    let mut checks =
        [FootCheck { taken: false, disagreement_mm: None, legs_foot_mm: None, feet_foot_mm: None, feet_worse: None };
            2];
    let mut warnings = Vec::new();
    for (f, name) in ["left", "right"].into_iter().enumerate() {
        let Some(j) = of_foot[f] else { continue };
        let alp_foot = foot_side(&legs_pts, f);
        let rfg_foot = foot_side(&rfg_pts[j], f);
        let disagreement_mm = if alp_foot.is_empty() || rfg_foot.is_empty() {
            None
        } else {
            let r = Reference::new(&alp_foot).map_err(metric(MeshRole::Legs))?;
            let d =
                super::metric::c2c_distances(&rfg_foot, &r, &C2cOptions::default()).map_err(metric(MeshRole::Feet))?;
            Some(1000.0 * d.iter().sum::<f64>() / d.len().max(1) as f64)
        };
        let feet_foot_mm = match &reference {
            Some(r) => per_foot_scores(&rfg_pts[j], r, cut).map_err(metric(MeshRole::Feet))?[f],
            None => None,
        };
        let legs_foot_mm = legs_scores[f];
        let feet_worse = match (legs_foot_mm, feet_foot_mm) {
            (Some(l), Some(r)) => Some(r > l),
            _ => None,
        };
        checks[f] = FootCheck { taken: take[f], disagreement_mm, legs_foot_mm, feet_foot_mm, feet_worse };
        if !take[f] {
            continue;
        }
        match (feet_worse, legs_foot_mm, feet_foot_mm) {
            (Some(true), Some(l), Some(r)) => warnings.push(format!(
                "the {name} foot taken from the feet mesh is worse than the legs' own: {r:.1} mm against {l:.1} mm from the reference"
            )),
            (None, ..) if disagreement_mm.is_some_and(|d| d > FOOT_DISAGREEMENT_MM) => warnings.push(format!(
                "the {name} foot taken from the feet mesh lies {:.1} mm (mean) from the legs' own: one of them is off; check with a reference",
                disagreement_mm.unwrap_or_default()
            )),
            _ => {}
        }
    }
    Ok((checks, warnings))
}

/// The repaired mesh: the kept input surface (`points`, `triangles`) as it
/// is, and of the Poisson surface only the triangles with a vertex farther
/// than `max_dist` from it and their centroid in the join `zone` (the
/// join); their vertices within `max_dist` are projected onto the kept
/// surface, so the join meets it.
pub fn join(
    points: &[Point3<f64>],
    triangles: &[[u32; 3]],
    mut poisson: Mesh,
    max_dist: f64,
    zone: &dyn Fn(&Point3<f64>) -> bool,
) -> Mesh {
    let near = snap(&mut poisson, points, triangles, max_dist);
    let mut vertices = points.to_vec();
    let mut tris = triangles.to_vec();
    let mut at = vec![u32::MAX; poisson.vertices.len()];
    for t in &poisson.triangles {
        if t.iter().all(|&i| near.get(i as usize).copied().unwrap_or(true)) {
            continue;
        }
        let [Some(a), Some(b), Some(c)] = t.map(|i| poisson.vertices.get(i as usize)) else {
            continue;
        };
        if !zone(&Point3::from((a.coords + b.coords + c.coords) / 3.0)) {
            continue;
        }
        let mut u = [0u32; 3];
        for (k, &i) in t.iter().enumerate() {
            let i = i as usize;
            if at[i] == u32::MAX {
                at[i] = vertices.len() as u32;
                vertices.push(poisson.vertices[i]);
            }
            u[k] = at[i];
        }
        tris.push(u);
    }
    // Vertices no triangle uses (input vertices of dropped triangles) are
    // left out.
    let mut used = vec![u32::MAX; vertices.len()];
    let mut out_v = Vec::new();
    for t in &mut tris {
        for i in t.iter_mut() {
            let j = *i as usize;
            if used[j] == u32::MAX {
                used[j] = out_v.len() as u32;
                out_v.push(vertices[j]);
            }
            *i = used[j];
        }
    }
    let mut m = Mesh { vertices: out_v, triangles: tris, normals: None };
    m.normals = Some(m.vertex_normals());
    m
}

/// Projects each vertex of `mesh` within `max_dist` of the surface
/// (`points`, `triangles`) onto its closest point there, unless that point
/// lies on the surface's border (an edge of one triangle: the vertex is
/// beyond the surface's edge, in a gap); resets the normals. Returns which
/// vertices were projected.
pub fn snap(mesh: &mut Mesh, points: &[Point3<f64>], triangles: &[[u32; 3]], max_dist: f64) -> Vec<bool> {
    use rayon::prelude::*;
    if triangles.is_empty() || points.is_empty() || max_dist <= 0.0 {
        return vec![false; mesh.vertices.len()];
    }
    let mut incident: Vec<Vec<u32>> = vec![Vec::new(); points.len()];
    for (ti, t) in triangles.iter().enumerate() {
        for &v in t {
            if let Some(l) = incident.get_mut(v as usize) {
                l.push(ti as u32);
            }
        }
    }
    // The border of the surface: edges of one triangle only. A vertex whose
    // closest point lies on it is beyond the surface's edge (in a gap the
    // join must fill), not on the surface: it is not projected.
    let mut edges: std::collections::HashMap<(u32, u32), u32> = std::collections::HashMap::new();
    for t in triangles {
        for k in 0..3 {
            let (a, b) = (t[k], t[(k + 1) % 3]);
            *edges.entry((a.min(b), a.max(b))).or_insert(0) += 1;
        }
    }
    let on_border = |ti: usize, q: &Point3<f64>| {
        let t = triangles[ti];
        (0..3).any(|k| {
            let (a, b) = (t[k], t[(k + 1) % 3]);
            edges.get(&(a.min(b), a.max(b))) == Some(&1) && {
                let (pa, pb) = (points[a as usize], points[b as usize]);
                let ab = pb - pa;
                let u = ((q - pa).dot(&ab) / ab.norm_squared().max(1e-300)).clamp(0.0, 1.0);
                (q - (pa + ab * u)).norm() < 1e-9
            }
        })
    };
    let cloud = super::icp::Cloud::new(points);
    let snapped = mesh
        .vertices
        .par_iter_mut()
        .map(|v| {
            let mut best: Option<(f64, Point3<f64>, usize)> = None;
            for i in cloud.knn(v, 8) {
                for &ti in &incident[i] {
                    let [a, b, c] = triangles[ti as usize].map(|k| points[k as usize]);
                    let q = closest_on_triangle(v, &a, &b, &c);
                    let d = (q - *v).norm();
                    if best.is_none_or(|(bd, _, _)| d < bd) {
                        best = Some((d, q, ti as usize));
                    }
                }
            }
            if let Some((d, q, ti)) = best
                && d <= max_dist
                && !on_border(ti, &q)
            {
                *v = q;
                return true;
            }
            false
        })
        .collect();
    mesh.normals = Some(mesh.vertex_normals());
    snapped
}

/// The closest point to `p` on the triangle `a b c` (Ericson, Real-Time
/// Collision Detection, 5.1.5).
pub fn closest_on_triangle(p: &Point3<f64>, a: &Point3<f64>, b: &Point3<f64>, c: &Point3<f64>) -> Point3<f64> {
    let (ab, ac, ap) = (b - a, c - a, p - a);
    let (d1, d2) = (ab.dot(&ap), ac.dot(&ap));
    if d1 <= 0.0 && d2 <= 0.0 {
        return *a;
    }
    let bp = p - b;
    let (d3, d4) = (ab.dot(&bp), ac.dot(&bp));
    if d3 >= 0.0 && d4 <= d3 {
        return *b;
    }
    let vc = d1 * d4 - d3 * d2;
    if vc <= 0.0 && d1 >= 0.0 && d3 <= 0.0 {
        return a + ab * (d1 / (d1 - d3));
    }
    let cp = p - c;
    let (d5, d6) = (ab.dot(&cp), ac.dot(&cp));
    if d6 >= 0.0 && d5 <= d6 {
        return *c;
    }
    let vb = d5 * d2 - d1 * d6;
    if vb <= 0.0 && d2 >= 0.0 && d6 <= 0.0 {
        return a + ac * (d2 / (d2 - d6));
    }
    let va = d3 * d6 - d5 * d4;
    if va <= 0.0 && (d4 - d3) >= 0.0 && (d5 - d6) >= 0.0 {
        return b + (c - b) * ((d4 - d3) / ((d4 - d3) + (d5 - d6)));
    }
    let denom = va + vb + vc;
    if denom.abs() < 1e-300 {
        return *a;
    }
    a + ab * (vb / denom) + ac * (vc / denom)
}

/// Reads one frame's keypoints from a keypoint CSV (`frame,time_s,name,x,y,z`,
/// as `gaitstage simulate` writes; other columns ignored). `frame` picks the
/// frame; without it the file must hold exactly one. All 11 keypoints must be
/// present and finite.
pub fn read_keypoints(path: &Path, frame: Option<u64>) -> Result<Keypoints, RepairError> {
    let text = std::fs::read_to_string(path)
        .map_err(|source| RepairError::KeypointsIo { source, path: path.to_path_buf() })?;
    parse_keypoints(&text, frame).map_err(|source| RepairError::Keypoints { source, path: path.to_path_buf() })
}

/// [`read_keypoints`] on text, read by the project's one keypoint CSV
/// reader, [`gaitrig_core::csvfile::read_keypoint_rows`].
pub fn parse_keypoints(text: &str, frame: Option<u64>) -> Result<Keypoints, KeypointsError> {
    use gaitrig_core::csvfile::{CsvFileError, RowProblem, read_keypoint_rows};
    let read = read_keypoint_rows(text.as_bytes()).map_err(|e| match e {
        CsvFileError::MissingColumn { column } => KeypointsError::NoColumn(column),
        _ => KeypointsError::Empty,
    })?;
    if read.rows.is_empty() && read.problems.is_empty() {
        return Err(KeypointsError::Empty);
    }
    if let Some(p) = read.problems.first() {
        return Err(match p {
            RowProblem::Frame { line, value } => {
                KeypointsError::BadFrame { line: *line as usize, value: value.clone() }
            }
            RowProblem::Time { line, value, .. } => {
                KeypointsError::BadTime { line: *line as usize, value: value.clone() }
            }
            RowProblem::Csv { line, source } => {
                KeypointsError::Csv { line: *line as usize, source: std::sync::Arc::clone(source) }
            }
        });
    }
    let frames: std::collections::BTreeSet<u64> = read.rows.iter().map(|r| r.frame).collect();
    let mut kp: [Option<Point3<f64>>; 11] = [None; 11];
    for r in read.rows.iter().filter(|r| frame.is_none_or(|want| want == r.frame)) {
        let xyz = r.xyz.ok_or(KeypointsError::BadCoordinate { line: r.line as usize, keypoint: r.keypoint })?;
        kp[r.keypoint.index()] = Some(Point3::new(xyz[0], xyz[1], xyz[2]));
    }
    match frame {
        None if frames.len() > 1 => return Err(KeypointsError::SeveralFrames(frames.len())),
        Some(want) if !frames.contains(&want) => return Err(KeypointsError::NoFrame(want)),
        _ => {}
    }
    let mut out = [Point3::origin(); 11];
    for k in Keypoint::ALL {
        out[k.index()] = kp[k.index()].ok_or(KeypointsError::Missing(k))?;
    }
    Ok(Keypoints(out))
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn registration_regions_and_regions_parse_by_name_and_say_what_they_expect() {
        for (name, a) in [("none", AlignOn::None), ("foot", AlignOn::Foot), ("body", AlignOn::Body)] {
            assert_eq!(name.parse::<AlignOn>(), Ok(a));
        }
        let e = "feet".parse::<AlignOn>().unwrap_err();
        assert_eq!(e.to_string(), "unknown registration region \"feet\" (expected none, foot or body)");
        for r in [Region::Full, Region::Subischial, Region::Foot] {
            assert_eq!(r.name().parse::<Region>(), Ok(r));
        }
        assert!("knee".parse::<Region>().unwrap_err().to_string().contains("full, subischial or foot"));
        let e = RepairError::EmptyCut { which: MeshRole::Legs, side: CutSide::Above };
        assert_eq!(e.to_string(), "the legs mesh has no vertices above the foot cut");
    }

    #[test]
    fn no_feet_mesh_for_either_foot_is_its_own_error() {
        let tri = Mesh::new(
            vec![Point3::new(0.0, 0.0, 0.0), Point3::new(1.0, 0.0, 0.0), Point3::new(0.0, 1.0, 0.0)],
            vec![[0, 1, 2]],
        )
        .unwrap();
        assert!(matches!(
            merge_feet(&tri, [None, None], None, None, &RepairOptions::default()),
            Err(RepairError::NoFeetMesh)
        ));
    }

    #[test]
    fn keypoints_parse_and_errors() {
        let mut csv = String::from("frame,time_s,name,x,y,z\n");
        for f in [1, 2] {
            for k in Keypoint::ALL {
                csv.push_str(&format!("{f},0.0,{},{},0,0.5\n", k.name(), k.index() as f64 * 0.1 + f as f64));
            }
        }
        let kp = parse_keypoints(&csv, Some(2)).unwrap();
        assert!((kp[Keypoint::LKnee.index()].x - (Keypoint::LKnee.index() as f64 * 0.1 + 2.0)).abs() < 1e-12);
        assert!(matches!(parse_keypoints(&csv, None), Err(KeypointsError::SeveralFrames(2))));
        assert!(matches!(parse_keypoints(&csv, Some(3)), Err(KeypointsError::NoFrame(3))));
        let cut: String = csv.lines().filter(|l| !l.contains("r_toe")).collect::<Vec<_>>().join("\n");
        assert!(matches!(parse_keypoints(&cut, Some(1)), Err(KeypointsError::Missing(Keypoint::RToe))));
        assert_eq!(parse_keypoints(&cut, Some(1)).unwrap_err().to_string(), "keypoint r_toe missing");
        // Files written with `#` lines above the header still read.
        assert_eq!(parse_keypoints(&format!("# gaitrig keypoints v1\n{csv}"), Some(2)).unwrap(), kp);
    }

    #[test]
    fn join_keeps_the_kept_surface_and_only_the_far_poisson_triangles() {
        let pts = vec![Point3::new(0.0, 0.0, 0.0), Point3::new(1.0, 0.0, 0.0), Point3::new(0.0, 1.0, 0.0)];
        let kept = vec![[0u32, 1, 2]];
        // Poisson: a triangle just above the kept one, and one far from it sharing a vertex.
        let poisson = Mesh {
            vertices: vec![
                Point3::new(0.1, 0.1, 0.01),
                Point3::new(0.5, 0.1, 0.01),
                Point3::new(0.1, 0.5, 0.01),
                Point3::new(0.1, 0.1, 0.5),
            ],
            triangles: vec![[0, 1, 2], [0, 2, 3]],
            normals: None,
        };
        let m = join(&pts, &kept, poisson.clone(), 0.05, &|_| true);
        // Outside the join zone nothing of Poisson's is added.
        let none = join(&pts, &kept, poisson, 0.05, &|p| p.z < 0.0);
        assert_eq!(none.triangles.len(), 1);
        // A Poisson triangle in the gap beyond the kept triangle's border
        // (within the distance, its closest kept points on the border) is
        // the join: kept, and not flattened onto the border.
        let gap = Mesh {
            vertices: vec![Point3::new(0.52, 0.52, 0.0), Point3::new(0.55, 0.5, 0.0), Point3::new(0.5, 0.55, 0.0)],
            triangles: vec![[0, 1, 2]],
            normals: None,
        };
        let g = join(&pts, &kept, gap.clone(), 0.05, &|_| true);
        assert_eq!(g.triangles.len(), 2);
        assert!(gap.vertices.iter().all(|v| g.vertices.contains(v)), "{:?}", g.vertices);
        assert_eq!(m.triangles.len(), 2, "{m:?}");
        assert_eq!(m.vertices.len(), 3 + 3);
        // The kept triangle is there as it was; the join's near vertices lie on it.
        assert!(m.vertices[..3] == pts[..]);
        assert!(m.vertices[3..].iter().filter(|v| v.z.abs() < 1e-12).count() == 2, "{:?}", m.vertices);
        assert!(m.vertices.iter().any(|v| (v.z - 0.5).abs() < 1e-12));
    }
}
