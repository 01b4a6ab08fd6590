//! A mesh sequence on disk: one PLY or OBJ file per frame in a directory.
//!
//! The frame number of a file is the last run of digits in its name
//! (`frame_000123.ply` is frame 123); files without digits, or with another
//! extension, are ignored. Each trial frame is matched with the mesh of the same
//! frame number. Frames with no mesh and meshes with no keypoint frame are
//! reported (the gait analysis goes on without them).
//!
//! ```
//! use gaitrig_gait::meshes::frame_number;
//! assert_eq!(frame_number("frame_000123.ply".as_ref()), Some(123));
//! assert_eq!(frame_number("take2_f0042.OBJ".as_ref()), Some(42));
//! assert_eq!(frame_number("notes.txt".as_ref()), None);
//! ```

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use crate::input::WorldTransform;
use crate::{GaitError, Trial};
use gaitrig_mesh::Mesh;

/// The frame number of a mesh file name (`None` if not a `.ply`/`.obj` with digits).
pub fn frame_number(path: &Path) -> Option<u64> {
    let ext = path.extension()?.to_str()?.to_ascii_lowercase();
    if ext != "ply" && ext != "obj" {
        return None;
    }
    let stem = path.file_stem()?.to_str()?;
    let end = stem.rfind(|c: char| c.is_ascii_digit())? + 1;
    let start = stem[..end].rfind(|c: char| !c.is_ascii_digit()).map_or(0, |i| i + 1);
    stem[start..end].parse().ok()
}

/// The mesh files of a directory by frame number.
#[derive(Debug, Clone)]
pub struct MeshDir {
    /// The directory.
    pub dir: PathBuf,
    /// Frame number -> file.
    pub files: BTreeMap<u64, PathBuf>,
}

impl MeshDir {
    /// Lists a directory; two files of one frame number are a problem (the first
    /// in name order is used).
    pub fn open(dir: &Path) -> Result<(MeshDir, Vec<GaitError>), GaitError> {
        let rd = std::fs::read_dir(dir).map_err(|source| GaitError::Io { action: "list", source, path: dir.into() })?;
        let mut paths: Vec<PathBuf> = rd.filter_map(|e| e.ok().map(|e| e.path())).collect();
        paths.sort();
        let mut files = BTreeMap::new();
        let mut problems = Vec::new();
        for p in paths {
            let Some(f) = frame_number(&p) else { continue };
            if files.contains_key(&f) {
                problems.push(GaitError::DuplicateFrame { frame: f, path: p });
                continue;
            }
            files.insert(f, p);
        }
        if files.is_empty() {
            return Err(GaitError::Unusable {
                message: "no .ply or .obj files with a frame number".into(),
                path: dir.into(),
            });
        }
        Ok((MeshDir { dir: dir.into(), files }, problems))
    }

    /// Trial frame index -> mesh file, and the problems of the matching.
    pub fn match_trial(&self, trial: &Trial) -> (Vec<Option<PathBuf>>, Vec<GaitError>) {
        let mut problems = Vec::new();
        let out: Vec<Option<PathBuf>> = trial.frames.iter().map(|f| self.files.get(&f.frame).cloned()).collect();
        // Trial frames without a mesh, as runs.
        let mut k = 0;
        while k < out.len() {
            if out[k].is_some() {
                k += 1;
                continue;
            }
            let s = k;
            while k < out.len() && out[k].is_none() {
                k += 1;
            }
            let (first, last) = (trial.frames[s].frame, trial.frames[k - 1].frame);
            problems.push(GaitError::MissingFrames { first, last, count: (k - s) as u64, path: self.dir.clone() });
        }
        let known: std::collections::HashSet<u64> = trial.frames.iter().map(|f| f.frame).collect();
        for (f, p) in &self.files {
            if !known.contains(f) {
                problems.push(GaitError::UnmatchedMesh { frame: *f, path: p.clone() });
            }
        }
        (out, problems)
    }
}

/// Reads one mesh file (PLY or OBJ, by [`gaitrig_mesh::io::read_mesh`]) and puts
/// it in the world frame; `frame` names the frame in errors.
pub fn load_mesh(path: &Path, frame: u64, to_world: &WorldTransform) -> Result<Mesh, GaitError> {
    let mut m = gaitrig_mesh::io::read_mesh(path).map_err(|source| GaitError::BadMesh { frame, source })?;
    for v in &mut m.vertices {
        *v = to_world.apply(v);
    }
    m.normals = None;
    Ok(m)
}
