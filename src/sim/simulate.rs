//! `gaitstage simulate`: ground-truth meshes and keypoints per keyframe, the
//! SYNTHETIC score matrix (`scores.csv`) and the ground-truth event keyframes
//! (`events.csv`).
//!
//! Scores: the subischial C2C HF mean (mm) of each synthetic reconstruction
//! (every `stride`-th vertex) against the ground-truth mesh.

use super::actor::{Actor, ActorError, ActorParams, KEYFRAMES};
use super::grid::{Candidate, candidate_grid};
use super::recon::{SYNTHETIC_LABEL, reconstruct, reconstruct_from};
use crate::body::{GaitEvent, Keypoint};
use crate::mesh::io::{MeshIoError, write_ply_with_comments};
use crate::mesh::metric::{C2cOptions, MetricError, Reference, Region, RegionFilter, c2c_region};
use crate::selection::{EventFrame, ScoreMatrix, SelectionError, events_to_csv};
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

/// Computes the synthetic score matrix.
pub fn score_matrix(actor: &Actor, grid: &[Candidate], opt: &SimOptions) -> Result<ScoreMatrix, SimError> {
    let times = actor.keyframe_times();
    let cams: Vec<usize> = if opt.cameras.is_empty() { (0..grid.len()).collect() } else { opt.cameras.clone() };
    let copt = C2cOptions::default();
    struct Frame {
        gt: super::actor::ActorMesh,
        kp: [nalgebra::Point3<f64>; 11],
        reference: Reference,
        filter: RegionFilter,
    }
    let frames: Vec<Frame> = times
        .par_iter()
        .enumerate()
        .map(|(f, &t)| {
            let gt = actor.mesh_at(t);
            let kp = actor.keypoints_at(t);
            let reference = Reference::new(&gt.mesh.vertices).map_err(|source| SimError::Metric {
                camera: "(ground truth)".into(),
                frame: f + 1,
                source,
            })?;
            Ok(Frame { filter: RegionFilter::from_keypoints(Region::Subischial, &kp), gt, kp, reference })
        })
        .collect::<Result<_, SimError>>()?;
    let pairs: Vec<(usize, usize)> = cams.iter().flat_map(|&c| (0..times.len()).map(move |f| (c, f))).collect();
    let vals: Vec<f64> =
        pairs
            .par_iter()
            .map(|&(ci, f)| {
                let fr = &frames[f];
                let rec = reconstruct_from(&fr.gt, &fr.kp, &grid[ci].camera, opt.seed, ci, f);
                let pts: Vec<_> = rec.mesh.vertices.iter().step_by(opt.stride.max(1)).copied().collect();
                c2c_region(&pts, &fr.reference, &fr.filter, &copt)
                    .map(|s| s.mean_mm)
                    .map_err(|source| SimError::Metric { camera: grid[ci].name.clone(), frame: f + 1, source })
            })
            .collect::<Result<_, SimError>>()?;
    let scores: Vec<Vec<f64>> = vals.chunks(times.len()).map(<[f64]>::to_vec).collect();
    Ok(ScoreMatrix::new(
        cams.iter().map(|&c| grid[c].name.clone()).collect(),
        cams.iter().map(|&c| grid[c].height_m).collect(),
        cams.iter().map(|&c| grid[c].angle_deg).collect(),
        scores,
    )?)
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
    let mut kp_csv = String::from("frame,time_s,name,x,y,z\n");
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
            kp_csv.push_str(&format!("{},{t:.6},{},{:.6},{:.6},{:.6}\n", f + 1, k.name(), p.x, p.y, p.z));
        }
    }
    write(&gt_dir.join("keypoints.csv"), &kp_csv)?;
    let events = event_keyframes(&actor);
    write(&out.join("events.csv"), &events_to_csv(&events))?;
    let m = score_matrix(&actor, &grid, opt)?;
    write(&out.join("scores.csv"), &m.to_csv(&provenance(opt)))?;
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
