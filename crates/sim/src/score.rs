//! Scoring a reconstructed body mesh against the digital actor's true mesh
//! at the same instant, with the project's C2C metric
//! ([`gaitrig_mesh::metric`]), per region: the whole body, subischial and the
//! feet (regions from the actor's true keypoints).
//!
//! The compared cloud is the mesh's vertices; the reference surface is the
//! actor's vertices plus 100 000 points sampled uniformly on its triangles,
//! so that the local quadric model sees the true surface densely.
//!
//! ```no_run
//! use gaitrig_sim::actor::Actor;
//! use gaitrig_sim::score::score_mesh;
//! let actor = Actor::new(Default::default()).unwrap();
//! let truth = actor.mesh_at(0.2).mesh;
//! let s = score_mesh(&actor, 0.2, &truth).unwrap();
//! assert!(s.full.unwrap().mean_mm < 0.5);
//! ```

use gaitrig_mesh::Mesh;
use gaitrig_mesh::metric::{
    C2cOptions, C2cStats, MetricError, Reference, Region, RegionFilter, c2c_distances, sample_surface, stats,
};

use crate::actor::Actor;

/// C2C statistics per region (`None`: no compared point in the region).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct RegionScores {
    /// The whole body.
    pub full: Option<C2cStats>,
    /// Below the ischium.
    pub subischial: Option<C2cStats>,
    /// The feet.
    pub foot: Option<C2cStats>,
}

impl RegionScores {
    /// The region's statistics.
    pub fn get(&self, r: Region) -> Option<C2cStats> {
        match r {
            Region::Full => self.full,
            Region::Subischial => self.subischial,
            Region::Foot => self.foot,
        }
    }
}

/// Scores `mesh` against the actor at `t_s` (see the module docs).
pub fn score_mesh(actor: &Actor, t_s: f64, mesh: &Mesh) -> Result<RegionScores, MetricError> {
    let truth = actor.mesh_at(t_s).mesh;
    let kp = actor.keypoints_at(t_s);
    let mut refpts = truth.vertices.clone();
    refpts.extend(sample_surface(&truth, 100_000, 17));
    let reference = Reference::new(&refpts)?;
    let d = c2c_distances(&mesh.vertices, &reference, &C2cOptions::default())?;
    let region = |r: Region| {
        let f = RegionFilter::from_keypoints(r, &kp);
        let v: Vec<f64> = mesh.vertices.iter().zip(&d).filter(|(p, _)| f.contains(p)).map(|(_, d)| *d).collect();
        (!v.is_empty()).then(|| stats(&v))
    };
    Ok(RegionScores { full: region(Region::Full), subischial: region(Region::Subischial), foot: region(Region::Foot) })
}
