//! Which keyframe meshes the 3D exports carry, and for how long each is shown.
//!
//! A run reconstructs a mesh per keyframe, often one per frame; every mesh
//! would make the exports hundreds of megabytes. The exports take at most as
//! many meshes as fit a byte budget (positions and normals as f32, the
//! triangles once; the first mesh's size stands for all), spread evenly over
//! the keyframes that have one. Each is shown from its keyframe's time until
//! the next chosen one's (the last to the end), so one mesh is visible at a time.
//!
//! ```
//! use gaitrig_viz::meshes::spread;
//! assert_eq!(spread(10, 3), vec![0, 3, 6]);
//! assert_eq!(spread(2, 5), vec![0, 1]);
//! assert_eq!(spread(0, 5), Vec::<usize>::new());
//! ```

use std::path::{Path, PathBuf};

use gaitrig_gait::input::WorldTransform;
use gaitrig_mesh::Mesh;
use nalgebra::Rotation3;

use crate::VizError;
use crate::stage::StageOutput;

/// Default byte budget of the meshes in each export.
pub const DEFAULT_MESH_BUDGET_BYTES: u64 = 24 << 20;

/// A keyframe mesh and when it is shown.
#[derive(Debug, Clone)]
pub struct KeyframeMesh {
    /// Trial frame number.
    pub frame: u64,
    /// Its time, s (trial time).
    pub t_s: f64,
    /// Shown until this time (the next chosen mesh's), `None` for the last.
    pub until_s: Option<f64>,
    /// The file.
    pub path: PathBuf,
    /// The mesh, floor frame.
    pub mesh: Mesh,
}

/// What the choice was.
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize)]
pub struct MeshChoice {
    /// Keyframes with a mesh.
    pub available: usize,
    /// Meshes taken.
    pub chosen: usize,
    /// Estimated bytes per mesh.
    pub bytes_per_mesh: u64,
    /// The budget.
    pub budget_bytes: u64,
}

/// `n` indices spread evenly over `0..len` (all of them when `n >= len`).
pub fn spread(len: usize, n: usize) -> Vec<usize> {
    if n >= len {
        return (0..len).collect();
    }
    (0..n).map(|k| k * len / n).collect()
}

/// Loads a mesh file in the floor frame (no axis change).
pub fn load(path: &Path, frame: u64) -> Result<Mesh, VizError> {
    let identity = WorldTransform { rotation: Rotation3::identity(), scale: 1.0 };
    gaitrig_gait::meshes::load_mesh(path, frame, &identity).map_err(VizError::Gait)
}

/// Bytes a mesh takes in the exports (estimate).
pub fn mesh_bytes(m: &Mesh) -> u64 {
    m.vertices.len() as u64 * 24 + m.triangles.len() as u64 * 12
}

/// Chooses and loads the meshes (see the module docs).
pub fn choose(stage: &StageOutput, budget_bytes: u64) -> Result<(Vec<KeyframeMesh>, MeshChoice), VizError> {
    let Some(dir) = &stage.meshes else {
        return Ok((Vec::new(), MeshChoice { budget_bytes, ..MeshChoice::default() }));
    };
    let with_mesh: Vec<(u64, f64, &PathBuf)> =
        stage.trial.frames.iter().filter_map(|f| dir.files.get(&f.frame).map(|p| (f.frame, f.t, p))).collect();
    let mut choice = MeshChoice { available: with_mesh.len(), budget_bytes, ..MeshChoice::default() };
    let Some(&(f0, _, p0)) = with_mesh.first() else { return Ok((Vec::new(), choice)) };
    let first = load(p0, f0)?;
    choice.bytes_per_mesh = mesh_bytes(&first).max(1);
    let n = ((budget_bytes / choice.bytes_per_mesh) as usize).max(1);
    let picks = spread(with_mesh.len(), n);
    let mut out = Vec::with_capacity(picks.len());
    let mut first = Some(first);
    for (k, &i) in picks.iter().enumerate() {
        let (frame, t_s, path) = with_mesh[i];
        let mesh = match (i, first.take()) {
            (0, Some(m)) => m,
            _ => load(path, frame)?,
        };
        let until_s = picks.get(k + 1).map(|&j| with_mesh[j].1);
        out.push(KeyframeMesh { frame, t_s, until_s, path: path.clone(), mesh });
    }
    choice.chosen = out.len();
    Ok((out, choice))
}
