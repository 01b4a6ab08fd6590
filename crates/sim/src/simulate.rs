//! `gaitstage simulate`: ground-truth meshes and keypoints per keyframe, the
//! SYNTHETIC score matrix (`scores.csv`) and the ground-truth event keyframes
//! (`events.csv`).
//!
//! Scores: the subischial C2C HF mean (mm) of each synthetic reconstruction
//! (every `stride`-th vertex) against the ground-truth mesh.
//!
//! Per-leg scores (`scores_far_leg.csv`, `scores_near_leg.csv`): the leg
//! region comes from the actor's vertex labels (thigh, shank and foot of
//! one side): the reconstructed vertices of that leg against the
//! ground-truth surface of the same leg, so a leg reconstructed where the
//! other leg is counts as misplaced. The far leg of a camera at a keyframe
//! is the leg whose knee-ankle midpoint is farther from the camera
//! ([`super::recon::far_leg`]); the near leg is the other one.
//!
//! Every CSV is a header line and rows; each score matrix's provenance
//! (model, seed, units, what the score is) is in its sidecar
//! `<name>.csv.json` ([`scores_provenance`], [`gaitrig_core::csvfile`]).

use super::actor::BodyPart;
use super::actor::{Actor, ActorError, ActorParams, KEYFRAMES};
use super::grid::{Candidate, candidate_grid};
use super::recon::{SYNTHETIC_LABEL, far_leg, reconstruct, reconstruct_from};
use gaitrig_core::body::Side;
use gaitrig_core::body::{GaitEvent, Keypoint};
use gaitrig_core::csvfile::Provenance;
use gaitrig_mesh::io::{MeshIoError, write_ply_with_comments};
use gaitrig_mesh::metric::{C2cOptions, MetricError, Reference, Region, RegionFilter, c2c_region};
use gaitrig_select::{EventFrame, ScoreMatrix, SelectionError, events_to_csv};
use rayon::prelude::*;
use std::path::Path;

/// Errors of the simulation.
#[derive(Debug, thiserror::Error)]
pub enum SimError {
    /// The actor.
    #[error(transparent)]
    Actor(#[from] ActorError),
    /// The metric.
    #[error("scoring camera {camera} keyframe {frame}: {source}")]
    Metric {
        /// Camera name.
        camera: String,
        /// 1-based keyframe.
        frame: usize,
        /// Cause.
        source: MetricError,
    },
    /// Writing a mesh.
    #[error(transparent)]
    Mesh(#[from] MeshIoError),
    /// Writing a table.
    #[error(transparent)]
    Selection(#[from] SelectionError),
    /// Writing a file.
    #[error("cannot write: {source}: {path}")]
    Io {
        /// Cause.
        source: std::io::Error,
        /// The file.
        path: String,
    },
}

/// Options of a simulation run.
#[derive(Debug, Clone)]
pub struct SimOptions {
    /// Seed of the synthetic reconstruction model.
    pub seed: u64,
    /// Actor parameters.
    pub params: ActorParams,
    /// Use every `stride`-th reconstructed vertex for the score.
    pub stride: usize,
    /// Only these cameras (by index into the grid); all when empty.
    pub cameras: Vec<usize>,
    /// Write the reconstructed meshes of these camera names.
    pub mesh_cameras: Vec<String>,
}

impl Default for SimOptions {
    fn default() -> Self {
        SimOptions { seed: 1, params: ActorParams::default(), stride: 4, cameras: Vec::new(), mesh_cameras: Vec::new() }
    }
}

/// Event keyframes (0-based) of the actor's ground-truth events: the
/// keyframe nearest to each event time.
pub fn event_keyframes(actor: &Actor) -> Vec<EventFrame> {
    let cyc = actor.cycle_s();
    actor
        .events()
        .iter()
        .map(|e| EventFrame {
            event: e.event,
            foot: e.side,
            keyframe: ((e.t / cyc * KEYFRAMES as f64).round() as usize) % KEYFRAMES,
        })
        .collect()
}

/// The synthetic score matrices of one run.
#[derive(Debug, Clone, PartialEq)]
pub struct SimScores {
    /// Subischial region (`scores.csv`).
    pub subischial: ScoreMatrix,
    /// The far leg of each camera at each keyframe (`scores_far_leg.csv`).
    pub far_leg: ScoreMatrix,
    /// The near leg (`scores_near_leg.csv`).
    pub near_leg: ScoreMatrix,
}

/// Computes the synthetic (subischial) score matrix.
pub fn score_matrix(actor: &Actor, grid: &[Candidate], opt: &SimOptions) -> Result<ScoreMatrix, SimError> {
    Ok(scores(actor, grid, opt, false)?.0)
}

/// Computes the subischial, far-leg and near-leg score matrices (one
/// reconstruction per camera and keyframe serves all three).
pub fn score_matrices(actor: &Actor, grid: &[Candidate], opt: &SimOptions) -> Result<SimScores, SimError> {
    let (subischial, legs) = scores(actor, grid, opt, true)?;
    let Some((far_leg, near_leg)) = legs else { unreachable!("leg scores were asked for") };
    Ok(SimScores { subischial, far_leg, near_leg })
}

type LegMatrices = Option<(ScoreMatrix, ScoreMatrix)>;

fn is_leg(p: BodyPart, s: Side) -> bool {
    matches!(p, BodyPart::Thigh(x) | BodyPart::Shank(x) | BodyPart::Foot(x) if x == s)
}

fn scores(
    actor: &Actor,
    grid: &[Candidate],
    opt: &SimOptions,
    legs: bool,
) -> Result<(ScoreMatrix, LegMatrices), SimError> {
    let times = actor.keyframe_times();
    let cams: Vec<usize> = if opt.cameras.is_empty() { (0..grid.len()).collect() } else { opt.cameras.clone() };
    let copt = C2cOptions::default();
    struct Frame {
        gt: super::actor::ActorMesh,
        kp: gaitrig_core::body::Keypoints,
        reference: Reference,
        filter: RegionFilter,
        /// The ground-truth surface of each leg (left, right), when asked for.
        legs: Option<[Reference; 2]>,
    }
    let frames: Vec<Frame> = times
        .par_iter()
        .enumerate()
        .map(|(f, &t)| {
            let gt = actor.mesh_at(t);
            let kp = actor.keypoints_at(t);
            let err = |source| SimError::Metric { camera: "(ground truth)".into(), frame: f + 1, source };
            let reference = Reference::new(&gt.mesh.vertices).map_err(err)?;
            let leg_refs = if legs {
                let leg = |s: Side| {
                    let v: Vec<_> = gt
                        .mesh
                        .vertices
                        .iter()
                        .zip(&gt.parts)
                        .filter(|(_, p)| is_leg(**p, s))
                        .map(|(v, _)| *v)
                        .collect();
                    Reference::new(&v).map_err(err)
                };
                Some([leg(Side::Left)?, leg(Side::Right)?])
            } else {
                None
            };
            Ok(Frame {
                filter: RegionFilter::from_keypoints(Region::Subischial, &kp),
                gt,
                kp,
                reference,
                legs: leg_refs,
            })
        })
        .collect::<Result<_, SimError>>()?;
    let pairs: Vec<(usize, usize)> = cams.iter().flat_map(|&c| (0..times.len()).map(move |f| (c, f))).collect();
    let full = RegionFilter::from_keypoints(Region::Full, &frames[0].kp);
    let vals: Vec<[f64; 3]> = pairs
        .par_iter()
        .map(|&(ci, f)| {
            let fr = &frames[f];
            let err = |source| SimError::Metric { camera: grid[ci].name.clone(), frame: f + 1, source };
            let rec = reconstruct_from(&fr.gt, &fr.kp, &grid[ci].camera, opt.seed, ci, f);
            let step = opt.stride.max(1);
            let pts: Vec<_> = rec.mesh.vertices.iter().step_by(step).copied().collect();
            let sub = c2c_region(&pts, &fr.reference, &fr.filter, &copt).map_err(err)?.mean_mm;
            let Some(leg_refs) = &fr.legs else {
                return Ok([sub, 0.0, 0.0]);
            };
            let far = far_leg(&fr.kp, &grid[ci].camera.pose.center());
            let leg = |s: Side| -> Result<f64, SimError> {
                let v: Vec<_> = rec
                    .mesh
                    .vertices
                    .iter()
                    .zip(&rec.parts)
                    .step_by(step)
                    .filter(|(_, p)| is_leg(**p, s))
                    .map(|(v, _)| *v)
                    .collect();
                let r = &leg_refs[usize::from(s == Side::Right)];
                Ok(c2c_region(&v, r, &full, &copt).map_err(err)?.mean_mm)
            };
            let near = if far == Side::Left { Side::Right } else { Side::Left };
            Ok([sub, leg(far)?, leg(near)?])
        })
        .collect::<Result<_, SimError>>()?;
    let matrix = |j: usize| -> Result<ScoreMatrix, SimError> {
        Ok(ScoreMatrix::new(
            cams.iter().map(|&c| grid[c].name.clone()).collect(),
            cams.iter().map(|&c| grid[c].height_m).collect(),
            cams.iter().map(|&c| grid[c].angle_deg).collect(),
            vals.chunks(times.len()).map(|row| row.iter().map(|v| v[j]).collect()).collect(),
        )?)
    };
    let legs = if legs { Some((matrix(1)?, matrix(2)?)) } else { None };
    Ok((matrix(0)?, legs))
}

/// Provenance comment lines of simulated outputs.
pub fn provenance(opt: &SimOptions) -> Vec<String> {
    vec![
        "gaitrig scores v1".to_string(),
        format!("{SYNTHETIC_LABEL}; seed {}", opt.seed),
        format!(
            "score: subischial C2C HF mean (k=12, closest point), mm, lower is better; actor height {} m, cadence {} steps/min, belt {} m/s",
            opt.params.height_m, opt.params.cadence_steps_per_min, opt.params.speed_m_s
        ),
    ]
}

/// The sidecar of a score matrix written by [`run`]: version 1 of the
/// scores CSV, the model and seed, millimetres, and what the score is
/// (`leg`: the per-leg matrices' leg, else the subischial region).
pub fn scores_provenance(opt: &SimOptions, leg: Option<&str>) -> Provenance {
    let mut what = provenance(opt).pop().unwrap_or_default();
    if let Some(leg) = leg {
        what = what.replace("score: subischial", &format!("score: {leg}, vertex labels,"));
    }
    Provenance::new("scores", 1).model(SYNTHETIC_LABEL).seed(opt.seed).units("mm").note(what)
}

fn write_csv(path: &Path, text: &str, prov: &Provenance) -> Result<(), SimError> {
    gaitrig_core::csvfile::write_with_provenance(path, text, prov).map_err(|e| match e {
        gaitrig_core::csvfile::CsvFileError::Io { source, path, .. } => {
            SimError::Io { source, path: path.display().to_string() }
        }
        other => SimError::Io { source: std::io::Error::other(other), path: path.display().to_string() },
    })
}

fn write(path: &Path, text: &str) -> Result<(), SimError> {
    std::fs::write(path, text).map_err(|source| SimError::Io { source, path: path.display().to_string() })
}

/// Runs the whole simulation into `out`.
pub fn run(out: &Path, opt: &SimOptions) -> Result<ScoreMatrix, SimError> {
    std::fs::create_dir_all(out).map_err(|source| SimError::Io { source, path: out.display().to_string() })?;
    let actor = Actor::new(opt.params)?;
    let grid = candidate_grid();
    let gt_dir = out.join("ground_truth");
    std::fs::create_dir_all(&gt_dir).map_err(|source| SimError::Io { source, path: gt_dir.display().to_string() })?;
    let mut kp_csv = format!("{}\n", gaitrig_core::csvfile::KEYPOINT_HEADER);
    for (f, &t) in actor.keyframe_times().iter().enumerate() {
        let m = actor.mesh_at(t);
        write_ply_with_comments(
            &gt_dir.join(format!("f{:02}.ply", f + 1)),
            &m.mesh,
            &["gaitrig digital actor ground truth".into()],
        )?;
        let kp = actor.keypoints_at(t);
        for k in Keypoint::ALL {
            let p = kp[k.index()];
            kp_csv.push_str(&gaitrig_core::csvfile::keypoint_row(f as u64 + 1, t, k, &p));
        }
    }
    write(&gt_dir.join("keypoints.csv"), &kp_csv)?;
    let events = event_keyframes(&actor);
    write(&out.join("events.csv"), &events_to_csv(&events))?;
    let all = score_matrices(&actor, &grid, opt)?;
    write_csv(&out.join("scores.csv"), &all.subischial.to_csv(), &scores_provenance(opt, None))?;
    for (file, m, what) in [
        ("scores_far_leg.csv", &all.far_leg, "far leg (the leg farther from the camera)"),
        ("scores_near_leg.csv", &all.near_leg, "near leg (the leg nearer to the camera)"),
    ] {
        write_csv(&out.join(file), &m.to_csv(), &scores_provenance(opt, Some(what)))?;
    }
    let m = all.subischial;
    if !opt.mesh_cameras.is_empty() {
        let rd = out.join("reconstructed");
        std::fs::create_dir_all(&rd).map_err(|source| SimError::Io { source, path: rd.display().to_string() })?;
        for name in &opt.mesh_cameras {
            let Some(ci) = grid.iter().position(|c| &c.name == name) else {
                continue;
            };
            for (f, &t) in actor.keyframe_times().iter().enumerate() {
                let r = reconstruct(&actor, t, &grid[ci].camera, opt.seed, ci, f);
                write_ply_with_comments(
                    &rd.join(format!("{name}_f{:02}.ply", f + 1)),
                    &r.mesh,
                    &[SYNTHETIC_LABEL.into()],
                )?;
            }
        }
    }
    let _ = GaitEvent::ALL;
    Ok(m)
}
