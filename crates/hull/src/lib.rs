//! Body meshes from camera images: silhouettes, the multi-view visual hull
//! of each frameset in the calibration's floor frame, and its surface.
//!
//! Owns: silhouette extraction by background subtraction ([`silhouette`],
//! with a hook for a pose network's segmentation mask), the masks' signed
//! distance images ([`sdf`]), coarse-to-fine carving through each camera's
//! lens distortion, tolerant to `k` bad masks ([`carve`]), surface
//! extraction ([`surface`]), Taubin smoothing ([`smooth`]) and the
//! frameset-level [`reconstruct`] with its per-camera problems. Pure
//! algorithms: images and camera models in, a [`gaitrig_mesh::Mesh`] (floor
//! frame, metres) out; no I/O but [`write_ply`].
//!
//! May import `gaitrig-core` and `gaitrig-mesh` only (not `gaitrig-sim`: the
//! synthetic rig's exact masks and true meshes are for scoring, which lives
//! above this crate).
//!
//! Invariant: nothing here reads a scene's truth; a silhouette comes from
//! the image and the background frames alone.
//!
//! ```
//! use gaitrig_hull::{reconstruct, CameraInput, HullConfig};
//! use gaitrig_hull::carve::{sphere_mask, CarveConfig};
//! use gaitrig_core::camera::{CameraModel, CameraPose, Distortion, Intrinsics};
//! use nalgebra::Point3;
//! let centre = Point3::new(0.0, 0.0, 0.5);
//! let models: Vec<CameraModel> = (0..5).map(|i| CameraModel {
//!     intrinsics: Intrinsics::from_hfov(200, 150, 60.0),
//!     distortion: Distortion { k1: -0.1, ..Distortion::default() },
//!     pose: CameraPose::on_rig(i as f64 * 72.0, 0.9, 2.5, 0.5),
//! }).collect();
//! let masks: Vec<_> = models.iter().map(|m| sphere_mask(m, &centre, 0.25)).collect();
//! let ids = ["a", "b", "c", "d", "e"];
//! let inputs: Vec<CameraInput> = (0..5).map(|i| CameraInput { id: ids[i], model: Some(models[i]), mask: Some(&masks[i]) }).collect();
//! let cfg = HullConfig { carve: CarveConfig { voxel_m: 0.02, floor_z: None, ..CarveConfig::default() }, ..HullConfig::default() };
//! let hull = reconstruct(7, &inputs, &cfg).unwrap();
//! assert!(hull.problems.is_empty());
//! assert_eq!(hull.cameras.len(), 5);
//! assert!(!hull.mesh.triangles.is_empty());
//! ```

pub mod carve;
pub mod image;
pub mod sdf;
pub mod silhouette;
pub mod smooth;
pub mod surface;

use std::path::Path;

use gaitrig_core::camera::CameraModel;
use gaitrig_mesh::Mesh;

use crate::carve::{CarveConfig, CarveStats, HullCamera};
use crate::image::Mask;
use crate::smooth::Taubin;
use crate::surface::ExtractStats;

/// Everything a frameset's hull is made with.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HullConfig {
    /// The carving.
    pub carve: CarveConfig,
    /// Smoothing after extraction (`None`: the raw surface).
    pub smooth: Option<Taubin>,
    /// A mask touching the image edge with at least this many pixels is
    /// reported as the person being cut off there.
    pub cut_off_px: usize,
}

impl Default for HullConfig {
    fn default() -> Self {
        HullConfig {
            carve: CarveConfig::default(),
            smooth: Some(Taubin { floor_z: Some(0.0), ..Taubin::default() }),
            cut_off_px: 4,
        }
    }
}

/// One camera of a frameset, as the stage hands it over.
#[derive(Debug, Clone, Copy)]
pub struct CameraInput<'a> {
    /// Camera id.
    pub id: &'a str,
    /// Its calibrated model in the floor frame; `None`: no extrinsics.
    pub model: Option<CameraModel>,
    /// Its silhouette; `None`: the camera's image is missing from the frameset.
    pub mask: Option<&'a Mask>,
}

/// What was wrong with one camera of a frameset.
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum ProblemKind {
    /// No image from this camera in the frameset; carved without it.
    MissingImage,
    /// The calibration has no pose for this camera; carved without it.
    NoExtrinsics,
    /// The silhouette is empty (the person not found); carved without it.
    EmptyMask,
    /// No background model for this camera, so no silhouette; carved without it.
    NoBackground,
    /// The camera's image could not be decoded; carved without it.
    BadImage {
        /// The decoder's message.
        message: String,
    },
    /// The image size differs from the calibration's; carved without it.
    SizeMismatch {
        /// The mask's size.
        image: (usize, usize),
        /// The calibration's.
        calibration: (u32, u32),
    },
    /// The person touches the image edge: cut off there (pixels on the
    /// left, right, top, bottom edge); the camera carves only what it sees.
    CutOff {
        /// Mask pixels on each edge.
        edges: [usize; 4],
    },
}

/// A problem with one camera of one frameset.
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize)]
pub struct Problem {
    /// The frameset.
    pub frameset: u64,
    /// The camera.
    pub camera: String,
    /// What.
    #[serde(flatten)]
    pub kind: ProblemKind,
}

impl std::fmt::Display for Problem {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "frameset {}, camera {}: ", self.frameset, self.camera)?;
        match &self.kind {
            ProblemKind::MissingImage => write!(f, "no image in the frameset; camera left out"),
            ProblemKind::NoExtrinsics => {
                write!(f, "no extrinsics in the calibration (gaitctl calibrate extrinsics); camera left out")
            }
            ProblemKind::EmptyMask => write!(f, "empty silhouette (no person found); camera left out"),
            ProblemKind::NoBackground => {
                write!(f, "no background frames for this camera (gaitctl background); camera left out")
            }
            ProblemKind::BadImage { message } => write!(f, "the image does not decode ({message}); camera left out"),
            ProblemKind::SizeMismatch { image, calibration } => write!(
                f,
                "image is {}x{} but the calibration is for {}x{}; camera left out",
                image.0, image.1, calibration.0, calibration.1
            ),
            ProblemKind::CutOff { edges } => {
                let names = ["left", "right", "top", "bottom"];
                let which: Vec<String> =
                    edges.iter().zip(names).filter(|(n, _)| **n > 0).map(|(n, e)| format!("{e} ({n} px)")).collect();
                write!(
                    f,
                    "the person is partly out of view at the {} edge; this camera carves only what it sees",
                    which.join(", ")
                )
            }
        }
    }
}

/// Errors of a frameset's hull.
#[derive(Debug, thiserror::Error)]
pub enum HullError {
    /// Too few usable cameras.
    #[error(
        "frameset {frameset}: {} usable cameras ({}), at least {needed} are needed{}",
        usable.len(), usable.join(", "), problems_suffix(problems)
    )]
    TooFewCameras {
        /// The frameset.
        frameset: u64,
        /// The cameras that could carve.
        usable: Vec<String>,
        /// How many are needed.
        needed: usize,
        /// Why the others could not.
        problems: Vec<Problem>,
    },
    /// The cameras agree on no volume: the hull is empty.
    #[error("frameset {frameset}: the silhouettes of {} agree on no volume (bad calibration, or no person in the carved volume)", cameras.join(", "))]
    Empty {
        /// The frameset.
        frameset: u64,
        /// The cameras used.
        cameras: Vec<String>,
    },
    /// Writing the mesh failed.
    #[error(transparent)]
    Io(#[from] gaitrig_mesh::io::MeshIoError),
}

fn problems_suffix(p: &[Problem]) -> String {
    if p.is_empty() {
        String::new()
    } else {
        format!("; {}", p.iter().map(|p| p.to_string()).collect::<Vec<_>>().join("; "))
    }
}

/// A frameset's hull.
#[derive(Debug, Clone)]
pub struct Hull {
    /// The frameset.
    pub frameset: u64,
    /// The surface (floor frame, metres, outward winding).
    pub mesh: Mesh,
    /// The cameras that carved it.
    pub cameras: Vec<String>,
    /// The tolerance used (`k`, capped so that `min_views` still see a point inside).
    pub tolerance: usize,
    /// Problems with the other cameras, and cut-off silhouettes.
    pub problems: Vec<Problem>,
    /// Carving counters.
    pub carve: CarveStats,
    /// Extraction counters.
    pub extract: ExtractStats,
}

/// Carves one frameset's hull from the cameras that can carve (see the
/// crate docs); the others are reported as [`Problem`]s.
pub fn reconstruct(frameset: u64, inputs: &[CameraInput<'_>], cfg: &HullConfig) -> Result<Hull, HullError> {
    let mut problems = Vec::new();
    let mut cams = Vec::new();
    let problem = |camera: &str, kind| Problem { frameset, camera: camera.to_string(), kind };
    for c in inputs {
        let Some(mask) = c.mask else {
            problems.push(problem(c.id, ProblemKind::MissingImage));
            continue;
        };
        let Some(model) = c.model else {
            problems.push(problem(c.id, ProblemKind::NoExtrinsics));
            continue;
        };
        let k = &model.intrinsics;
        if (mask.width, mask.height) != (k.width as usize, k.height as usize) {
            problems.push(problem(
                c.id,
                ProblemKind::SizeMismatch { image: (mask.width, mask.height), calibration: (k.width, k.height) },
            ));
            continue;
        }
        if mask.count() == 0 {
            problems.push(problem(c.id, ProblemKind::EmptyMask));
            continue;
        }
        let edges = mask.border_pixels();
        if edges.iter().any(|&n| n >= cfg.cut_off_px.max(1)) {
            problems.push(problem(c.id, ProblemKind::CutOff { edges }));
        }
        cams.push(HullCamera::with_margin(c.id, model, mask, cfg.carve.sdf_margin));
    }
    let names: Vec<String> = cams.iter().map(|c| c.id.clone()).collect();
    let needed = cfg.carve.min_views.max(2);
    if cams.len() < needed {
        return Err(HullError::TooFewCameras { frameset, usable: names, needed, problems });
    }
    let mut carve_cfg = cfg.carve;
    carve_cfg.tolerance = carve_cfg.tolerance.min(cams.len() - needed);
    let field = carve::carve(&cams, &carve_cfg);
    let (mut mesh, extract) = surface::extract_with_stats(&field);
    if mesh.triangles.is_empty() {
        return Err(HullError::Empty { frameset, cameras: names });
    }
    if let Some(t) = &cfg.smooth {
        smooth::taubin(&mut mesh, t);
    }
    Ok(Hull { frameset, mesh, cameras: names, tolerance: carve_cfg.tolerance, problems, carve: field.stats, extract })
}

/// Writes a hull as binary PLY (floor frame, metres) with its provenance in comments.
pub fn write_ply(path: &Path, hull: &Hull, cfg: &HullConfig) -> Result<(), HullError> {
    let comments = vec![
        "gaitrig visual hull v1: floor frame (z up, floor z = 0, x walking direction), metres".to_string(),
        format!("frameset {}", hull.frameset),
        format!("cameras {}", hull.cameras.join(",")),
        format!("voxel_m {} tolerance {} min_views {}", cfg.carve.voxel_m, hull.tolerance, cfg.carve.min_views),
    ];
    gaitrig_mesh::io::write_ply_with_comments(path, &hull.mesh, &comments)?;
    Ok(())
}
