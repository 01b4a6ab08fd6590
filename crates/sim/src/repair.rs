//! The mesh-repair pass of the simulation (paper, II-F), on the SYNTHETIC
//! reconstructions: `gaitstage repair --sim-dir DIR`.
//!
//! Inputs: `DIR/scores.csv` and `DIR/events.csv` as `gaitstage simulate`
//! wrote them (the seed is read from the scores' provenance line). Steps:
//! 1. the forward pass of camera selection on `scores.csv` (AII step
//!    `aii_step`) gives the camera set and, per keyframe, the assigned
//!    camera: the ALP;
//! 2. the foot-region score of every candidate at every keyframe
//!    (`foot_scores.csv`, same format; [`NO_FEET_MM`] where a reconstruction
//!    has no vertex in the foot region) gives, per keyframe, the RFG: the
//!    best camera by foot score; and the score of each foot alone
//!    ([`gaitrig_mesh::repair::per_foot_scores`]) gives each foot's RFG;
//! 3. each repaired cell `(camera, keyframe)` is the merge
//!    ([`gaitrig_mesh::repair::merge_feet`]) of that camera's reconstruction
//!    (legs) with each foot's RFG (that camera keeps a foot it is the best
//!    camera for; a cell whose camera is best for both feet stays as it is).
//!    One RFG for both feet often has one foot worse than the ALP's, or none
//!    in place (see [`gaitrig_mesh::repair`]). Its subischial and foot scores
//!    are those of scores.csv and foot_scores.csv times the ratio repaired /
//!    unrepaired,
//!    both measured by the C2C HF mean (mm) of uniform surface samples
//!    ([`gaitrig_mesh::repair::score_mesh`]; the Poisson mesh's vertices are
//!    laid out unlike the reconstruction's, and scoring one mesh by vertices
//!    or by surface samples differs by more than a repair changes);
//! 4. `repaired.csv` is `scores.csv` with the repaired cells replaced. Which
//!    cells: [`RepairCells::Forward`] repairs every camera of the forward set
//!    at every keyframe (the reverse pass only ever looks at those, and each
//!    removal reassigns keyframes among them, so all its cells must be
//!    repaired for the ADI to compare like with like);
//!    [`RepairCells::Assigned`] only the assigned camera of each keyframe.
//!    `repair.csv` lists, per keyframe, the ALP and RFG cameras with their
//!    subischial and foot scores before and after, and the ICP fitness and
//!    inlier RMSE of the foot registration (empty where nothing was merged).
//!
//! Each CSV is a header line and rows; its provenance (version, model,
//! seed, units) is in its sidecar `<name>.csv.json` ([`gaitrig_core::csvfile`]);
//! the seed is read from `scores.csv`'s ([`seed_of_scores`]).
//!
//! `gaitstage select --scores scores.csv --reverse-scores repaired.csv` then
//! runs its reverse pass on the repaired scores.
//!
//! The figures of a full simulation's repair pass are in `docs/mesh-repair.md`.

use super::actor::{Actor, ActorMesh, ActorParams};
use super::grid::{Candidate, candidate_grid};
use super::recon::{SYNTHETIC_LABEL, reconstruct_from};
use gaitrig_core::body::Keypoints;
use gaitrig_core::csvfile::Provenance;
use gaitrig_mesh::metric::{C2cOptions, MetricError, Reference, Region, RegionFilter, c2c_region};
use gaitrig_mesh::repair::{FootCut, RepairError, RepairOptions, merge_feet, per_foot_scores, score_mesh};
use gaitrig_select::{ScoreMatrix, SelectionError, assignment, forward_pass, max_set, min_set, read_events_csv};
use rayon::prelude::*;
use serde::Serialize;
use std::path::Path;

/// The foot score (mm) of a reconstruction with no vertex in the foot
/// region (its feet were moved out of it): worse than any real score, and
/// finite, as score matrices must be.
pub const NO_FEET_MM: f64 = 1000.0;

/// Errors of the repair pass.
#[derive(Debug, thiserror::Error)]
pub enum SimRepairError {
    /// Reading the score matrix or events, or a mismatch with the grid.
    #[error(transparent)]
    Selection(#[from] SelectionError),
    /// The actor.
    #[error(transparent)]
    Actor(#[from] super::actor::ActorError),
    /// A camera of the matrix is not in the candidate grid.
    #[error("camera {camera} of the score matrix is not a candidate of the grid: {path}")]
    UnknownCamera {
        /// Camera.
        camera: String,
        /// The scores file.
        path: String,
    },
    /// The matrix has another number of keyframes than the actor.
    #[error("{found} keyframes in the score matrix, the actor has {expected}: {path}")]
    Frames {
        /// In the file.
        found: usize,
        /// The actor's.
        expected: usize,
        /// The scores file.
        path: String,
    },
    /// Scoring.
    #[error("foot score of camera {camera} keyframe {frame}: {source}")]
    Metric {
        /// Camera.
        camera: String,
        /// 1-based keyframe.
        frame: usize,
        /// Cause.
        source: MetricError,
    },
    /// A merge failed.
    #[error("repairing camera {camera} keyframe {frame} with feet of {feet}: {source}")]
    Repair {
        /// ALP camera.
        camera: String,
        /// RFG camera.
        feet: String,
        /// 1-based keyframe.
        frame: usize,
        /// Cause.
        source: RepairError,
    },
    /// Writing.
    #[error("cannot write: {source}: {path}")]
    Io {
        /// Cause.
        source: std::io::Error,
        /// The file.
        path: String,
    },
}

/// Which cells of the score matrix are repaired.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RepairCells {
    /// Every camera of the forward-pass set at every keyframe.
    Forward,
    /// The assigned camera of each keyframe.
    Assigned,
}

/// Options of the repair pass.
#[derive(Debug, Clone)]
pub struct SimRepairOptions {
    /// Seed of the synthetic model (None: from the scores' provenance, else 1).
    pub seed: Option<u64>,
    /// Actor parameters (as the simulation's).
    pub params: ActorParams,
    /// Score every `stride`-th vertex of the reconstructions (as the simulation).
    pub stride: usize,
    /// Forward-pass AII step.
    pub aii_step: f64,
    /// Which cells.
    pub cells: RepairCells,
    /// Merge options.
    pub repair: RepairOptions,
}

impl Default for SimRepairOptions {
    fn default() -> Self {
        SimRepairOptions {
            seed: None,
            params: ActorParams::default(),
            stride: 4,
            aii_step: 0.05,
            cells: RepairCells::Forward,
            repair: RepairOptions::default(),
        }
    }
}

/// One keyframe's repair of its assigned camera.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct KeyframeRepair {
    /// 1-based keyframe.
    pub frame: usize,
    /// The ALP camera (assigned by the forward pass).
    pub alp: String,
    /// The best camera by foot score (both feet).
    pub rfg: String,
    /// The RFG of the left foot (best left-foot score): its foot is taken.
    pub rfg_left: String,
    /// The RFG of the right foot.
    pub rfg_right: String,
    /// ALP subischial score before, mm (as in scores.csv).
    pub alp_subischial: f64,
    /// ALP foot score, mm.
    pub alp_foot: f64,
    /// Foot score of `rfg`, mm.
    pub rfg_foot: f64,
    /// Repaired subischial score, mm, on the scale of scores.csv (see the module docs).
    pub repaired_subischial: f64,
    /// Repaired foot score, mm, on the scale of foot_scores.csv.
    pub repaired_foot: f64,
    /// ICP fitness of the foot alignment; `None` when nothing was merged
    /// (this camera is the best for both feet).
    pub icp_fitness: Option<f64>,
    /// ICP inlier RMSE, m; `None` when nothing was merged.
    pub icp_rmse: Option<f64>,
}

/// The outcome of the pass.
#[derive(Debug, Clone)]
pub struct RepairOutcome {
    /// Foot-region scores.
    pub foot: ScoreMatrix,
    /// The repaired matrix (subischial).
    pub repaired: ScoreMatrix,
    /// Per keyframe.
    pub keyframes: Vec<KeyframeRepair>,
    /// Cells repaired.
    pub cells: usize,
}

struct Frame {
    gt: ActorMesh,
    kp: Keypoints,
    reference: Reference,
}

fn frames(actor: &Actor) -> Result<Vec<Frame>, SimRepairError> {
    actor
        .keyframe_times()
        .par_iter()
        .enumerate()
        .map(|(f, &t)| {
            let gt = actor.mesh_at(t);
            let reference = Reference::new(&gt.mesh.vertices).map_err(|source| SimRepairError::Metric {
                camera: "(ground truth)".into(),
                frame: f + 1,
                source,
            })?;
            Ok(Frame { kp: actor.keypoints_at(t), gt, reference })
        })
        .collect()
}

/// Per-foot scores: `[camera][frame]`, left and right.
type PerFoot = [Vec<Vec<f64>>; 2];

/// The foot scores of the reconstructions of `cams` at every frame, and per
/// foot ([`gaitrig_mesh::repair::per_foot_scores`]; [`NO_FEET_MM`] where a
/// reconstruction has nothing on a foot's side of the cut).
fn foot_scores(
    fr: &[Frame],
    grid: &[Candidate],
    cams: &[usize],
    seed: u64,
    stride: usize,
) -> Result<(ScoreMatrix, PerFoot), SimRepairError> {
    let pairs: Vec<(usize, usize)> = cams.iter().flat_map(|&c| (0..fr.len()).map(move |f| (c, f))).collect();
    let vals: Vec<[f64; 3]> = pairs
        .par_iter()
        .map(|&(ci, f)| {
            let x = &fr[f];
            let rec = reconstruct_from(&x.gt, &x.kp, &grid[ci].camera, seed, ci, f);
            let pts: Vec<_> = rec.mesh.vertices.iter().step_by(stride.max(1)).copied().collect();
            let err = |source| SimRepairError::Metric { camera: grid[ci].name.clone(), frame: f + 1, source };
            let both = match c2c_region(
                &pts,
                &x.reference,
                &RegionFilter::from_keypoints(Region::Foot, &x.kp),
                &C2cOptions::default(),
            ) {
                Ok(s) => s.mean_mm,
                // A reconstruction with no vertex in the foot region cannot be the RFG.
                Err(MetricError::Empty { which: "compared", .. }) => NO_FEET_MM,
                Err(source) => return Err(err(source)),
            };
            let per = per_foot_scores(&pts, &x.reference, &FootCut::from_keypoints(&x.kp)).map_err(err)?;
            Ok([both, per[0].unwrap_or(NO_FEET_MM), per[1].unwrap_or(NO_FEET_MM)])
        })
        .collect::<Result<_, _>>()?;
    let mat = |k: usize| -> Vec<Vec<f64>> { vals.chunks(fr.len()).map(|c| c.iter().map(|v| v[k]).collect()).collect() };
    let m = ScoreMatrix::new(
        cams.iter().map(|&c| grid[c].name.clone()).collect(),
        cams.iter().map(|&c| grid[c].height_m).collect(),
        cams.iter().map(|&c| grid[c].angle_deg).collect(),
        mat(0),
    )?;
    Ok((m, [mat(1), mat(2)]))
}

/// The seed in a scores file's provenance: its sidecar's, or (a file
/// written before sidecars) a `seed N` in its `#` lines.
pub fn seed_of_scores(csv: &Path) -> Option<u64> {
    gaitrig_core::csvfile::read_provenance(csv).ok().flatten()?.seed
}

/// Repairs the cells of `m` (the subischial scores of the synthetic model
/// with `seed`); `events` as read from events.csv.
pub fn repair_matrix(
    actor: &Actor,
    m: &ScoreMatrix,
    events: &[gaitrig_select::EventFrame],
    seed: u64,
    opt: &SimRepairOptions,
    path: &str,
) -> Result<RepairOutcome, SimRepairError> {
    let grid = candidate_grid();
    let cams: Vec<usize> = m
        .cameras
        .iter()
        .map(|c| {
            grid.iter()
                .position(|g| &g.name == c)
                .ok_or_else(|| SimRepairError::UnknownCamera { camera: c.clone(), path: path.to_string() })
        })
        .collect::<Result<_, _>>()?;
    let fr = frames(actor)?;
    if m.frames() != fr.len() {
        return Err(SimRepairError::Frames { found: m.frames(), expected: fr.len(), path: path.to_string() });
    }
    let (foot, per_foot) = foot_scores(&fr, &grid, &cams, seed, opt.stride)?;
    let min = min_set(m, events);
    let max = max_set(m);
    let (fw, stop) = forward_pass(m, &min, &max, opt.aii_step);
    let set = fw[stop].cameras.clone();
    let assigned = assignment(m, &set);
    // The best camera by a `[camera][frame]` score: by both feet (the RFG
    // reported), and per foot (the RFG each foot is taken from).
    let best = |s: &Vec<Vec<f64>>, f: usize| (0..cams.len()).min_by(|&a, &b| s[a][f].total_cmp(&s[b][f])).unwrap_or(0);
    let rfg: Vec<usize> = (0..fr.len()).map(|f| best(&foot.scores, f)).collect();
    let rfg_foot: Vec<[usize; 2]> = (0..fr.len()).map(|f| [best(&per_foot[0], f), best(&per_foot[1], f)]).collect();
    let cells: Vec<(usize, usize)> = match opt.cells {
        RepairCells::Forward => set.iter().flat_map(|&c| (0..fr.len()).map(move |f| (c, f))).collect(),
        RepairCells::Assigned => assigned.iter().enumerate().map(|(f, &c)| (c, f)).collect(),
    };
    tracing::info!(cells = cells.len(), cameras = set.len(), "repairing");
    // Merges run one at a time; each one is parallel inside.
    let mut repaired = m.clone();
    let mut detail = vec![None; fr.len()];
    for &(c, f) in &cells {
        let x = &fr[f];
        let ci = cams[c];
        let legs = reconstruct_from(&x.gt, &x.kp, &grid[ci].camera, seed, ci, f);
        let err = |source| SimRepairError::Repair {
            camera: m.cameras[c].clone(),
            feet: format!("{} (left) / {} (right)", m.cameras[rfg_foot[f][0]], m.cameras[rfg_foot[f][1]]),
            frame: f + 1,
            source,
        };
        // Each foot from its best camera; where that is this camera, its own.
        let rec_of =
            |r: usize| (r != c).then(|| reconstruct_from(&x.gt, &x.kp, &grid[cams[r]].camera, seed, cams[r], f));
        let [rl, rr] = rfg_foot[f];
        let left = rec_of(rl);
        let right = if rr == rl { None } else { rec_of(rr) };
        let right_mesh = if rr == rl { left.as_ref() } else { right.as_ref() };
        let feet = [left.as_ref().map(|r| &r.mesh), right_mesh.map(|r| &r.mesh)];
        let (mesh, icp) = if feet.iter().all(Option::is_none) {
            // This camera's feet are the best ones: nothing to repair.
            (legs.mesh.clone(), None)
        } else {
            let (mesh, rep) = merge_feet(&legs.mesh, feet, Some(&x.kp), None, &opt.repair).map_err(&err)?;
            (mesh, Some(rep.icp))
        };
        let filter_of = |r: Region| RegionFilter::from_keypoints(r, &x.kp);
        // The repaired and the unrepaired mesh are both scored on uniform
        // surface samples, and their ratio scales the cell of scores.csv
        // (which scores reconstruction vertices): so every cell of
        // repaired.csv is on the scale of scores.csv. The two samplings of
        // one mesh differ by more than a repair changes (12.3 against 13.9 mm
        // measured), so mixing them would bias the reverse pass.
        let after = score_mesh(&mesh, &x.reference, &filter_of, "repaired").map_err(&err)?;
        let before = score_mesh(&legs.mesh, &x.reference, &filter_of, "legs").map_err(&err)?;
        let scale = |v: f64, a: f64, b: f64| if b > 0.0 && a.is_finite() { v * a / b } else { v };
        let subischial = scale(m.scores[c][f], after.subischial, before.subischial);
        repaired.scores[c][f] = subischial;
        tracing::debug!(camera = %m.cameras[c], frame = f + 1, before = m.scores[c][f], after = subischial, "repaired");
        if assigned[f] == c {
            detail[f] = Some(KeyframeRepair {
                frame: f + 1,
                alp: m.cameras[c].clone(),
                rfg: m.cameras[rfg[f]].clone(),
                rfg_left: m.cameras[rfg_foot[f][0]].clone(),
                rfg_right: m.cameras[rfg_foot[f][1]].clone(),
                alp_subischial: m.scores[c][f],
                alp_foot: foot.scores[c][f],
                rfg_foot: foot.scores[rfg[f]][f],
                repaired_subischial: subischial,
                repaired_foot: scale(foot.scores[c][f], after.foot, before.foot),
                icp_fitness: icp.as_ref().map(|r| r.fitness),
                icp_rmse: icp.as_ref().map(|r| r.inlier_rmse),
            });
        }
    }
    Ok(RepairOutcome { foot, repaired, keyframes: detail.into_iter().flatten().collect(), cells: cells.len() })
}

fn write_csv(path: &Path, text: &str, prov: &Provenance) -> Result<(), SimRepairError> {
    gaitrig_core::csvfile::write_with_provenance(path, text, prov).map_err(|e| match e {
        gaitrig_core::csvfile::CsvFileError::Io { source, path, .. } => {
            SimRepairError::Io { source, path: path.display().to_string() }
        }
        other => SimRepairError::Io { source: std::io::Error::other(other), path: path.display().to_string() },
    })
}

/// Runs the pass on a simulation directory; writes `foot_scores.csv`,
/// `repaired.csv` and `repair.csv` there.
pub fn run(dir: &Path, opt: &SimRepairOptions) -> Result<RepairOutcome, SimRepairError> {
    let sp = dir.join("scores.csv");
    let text =
        std::fs::read_to_string(&sp).map_err(|source| SelectionError::Io { source, path: sp.display().to_string() })?;
    let m = ScoreMatrix::parse_csv(&text, &sp.display().to_string())?;
    let events = read_events_csv(&dir.join("events.csv"), m.frames())?;
    let seed = opt.seed.or_else(|| seed_of_scores(&sp)).unwrap_or(1);
    let actor = Actor::new(opt.params)?;
    let out = repair_matrix(&actor, &m, &events, seed, opt, &sp.display().to_string())?;
    let prov = |what: &str| Provenance::new("scores", 1).model(SYNTHETIC_LABEL).seed(seed).units("mm").note(what);
    write_csv(
        &dir.join("foot_scores.csv"),
        &out.foot.to_csv(),
        &prov("score: foot-region C2C HF mean (k=12, closest point), mm, lower is better"),
    )?;
    write_csv(
        &dir.join("repaired.csv"),
        &out.repaired.to_csv(),
        &prov(&format!(
            "score: subischial C2C HF mean, mm, after mesh repair (ICP + Poisson, feet of the best foot-score camera) of {} cells ({}); other cells as in scores.csv",
            out.cells,
            match opt.cells {
                RepairCells::Forward => "every forward-set camera at every keyframe",
                RepairCells::Assigned => "the assigned camera of every keyframe",
            }
        )),
    )?;
    let mut csv = String::from(
        "frame,alp,rfg,rfg_left,rfg_right,alp_subischial_mm,alp_foot_mm,rfg_foot_mm,repaired_subischial_mm,repaired_foot_mm,icp_fitness,icp_rmse_mm\n",
    );
    for k in &out.keyframes {
        csv.push_str(&format!(
            "{},{},{},{},{},{:.3},{:.3},{:.3},{:.3},{:.3},{},{}\n",
            k.frame,
            k.alp,
            k.rfg,
            k.rfg_left,
            k.rfg_right,
            k.alp_subischial,
            k.alp_foot,
            k.rfg_foot,
            k.repaired_subischial,
            k.repaired_foot,
            // Empty where nothing was merged.
            k.icp_fitness.map_or(String::new(), |v| format!("{v:.4}")),
            k.icp_rmse.map_or(String::new(), |v| format!("{:.3}", v * 1000.0))
        ));
    }
    let repair_prov = Provenance::new("repair", 3)
        .model(SYNTHETIC_LABEL)
        .seed(seed)
        .units("mm; icp_fitness a fraction")
        .note("3: an RFG per foot; 2: repaired scores on the scale of scores.csv")
        .note("icp_fitness and icp_rmse_mm are empty where nothing was merged");
    write_csv(&dir.join("repair.csv"), &csv, &repair_prov)?;
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn seed_is_read_from_the_sidecar_or_an_old_files_comments() {
        let d = tempfile::tempdir().unwrap();
        let old = d.path().join("old.csv");
        std::fs::write(&old, "# gaitrig scores v1\n# SYNTHETIC reconstruction model (x); seed 42\ncamera,height_m\n")
            .unwrap();
        assert_eq!(seed_of_scores(&old), Some(42));
        let new = d.path().join("scores.csv");
        gaitrig_core::csvfile::write_with_provenance(&new, "camera,height_m\n", &Provenance::new("scores", 1).seed(5))
            .unwrap();
        assert_eq!(seed_of_scores(&new), Some(5));
        let bare = d.path().join("bare.csv");
        std::fs::write(&bare, "camera,x\n").unwrap();
        assert_eq!(seed_of_scores(&bare), None);
    }
}
