//! The trial in 3D: a stage run as glTF (`report/trial.glb`), the report
//! page with an offline 3D viewer (`report/index.html`), and Foxglove
//! overlays (`analysis.mcap`).
//!
//! This crate owns the 3D exports of a stage output directory: reading it back
//! ([`stage`]), the cameras as shown ([`cameras`]), the recording's time base
//! ([`clock`]), the choice of keyframe meshes ([`meshes`]), footprint contact
//! patches ([`footprints`]), 2D keypoints per camera ([`overlay`]), the glTF
//! writer ([`glb`], frames in [`frame`]), the MCAP writer ([`analysis_mcap`])
//! and the page ([`report`]). [`export`] does them all. The GAMA 3D Blender
//! add-on (`tools/blender/gama3d/`) imports what [`export`] writes.
//!
//! Layer: it may import `gaitrig-core`, `gaitrig-mesh`, `gaitrig-gait`,
//! `gaitrig-record` and `gaitrig-pose`; not the capture layer, the
//! simulation, the calibration (OpenCV), the appliance or the stage, which
//! calls it.
//!
//! Invariants: every export is in the floor frame of the calibration (z up,
//! metres) converted once, by [`frame`]; animation time 0 and the page's
//! timeline start at the trial's first frame; the MCAP's times are the
//! recording's when there is one.
//!
//! ```no_run
//! # fn main() -> Result<(), gaitrig_viz::VizError> {
//! use gaitrig_viz::{clock::TrialClock, export, ExportInputs, ExportOptions, overlay::Keypoints2dSource};
//! let clock = TrialClock::from_trial(Vec::new());
//! let inputs = ExportInputs {
//!     stage_dir: "out/demo/stage".as_ref(),
//!     cameras: &[],
//!     clock: &clock,
//!     keypoints2d: Keypoints2dSource::Projected,
//! };
//! let done = export(&inputs, &ExportOptions::default())?;
//! println!("{}", done.glb.display());
//! # Ok(()) }
//! ```

pub mod analysis_mcap;
pub mod cameras;
pub mod clock;
pub mod footprints;
pub mod frame;
pub mod glb;
pub mod meshes;
pub mod overlay;
pub mod report;
pub mod stage;

use std::path::{Path, PathBuf};

/// Errors of the 3D exports; each names the file it concerns, last.
#[derive(Debug, thiserror::Error)]
pub enum VizError {
    /// A file could not be read or written.
    #[error("cannot {action}: {source}: {}", path.display())]
    Io {
        /// What was being done.
        action: &'static str,
        /// The error.
        source: std::io::Error,
        /// The file.
        path: PathBuf,
    },
    /// A JSON file does not parse.
    #[error("{source}: {}", path.display())]
    Json {
        /// serde_json's error.
        source: serde_json::Error,
        /// The file.
        path: PathBuf,
    },
    /// A file of another format or version.
    #[error("{detail}: {}", path.display())]
    Format {
        /// What is wrong.
        detail: String,
        /// The file.
        path: PathBuf,
    },
    /// A CSV row is bad.
    #[error("line {line}: {message}: {}", path.display())]
    Csv {
        /// 1-based line.
        line: u64,
        /// What is wrong.
        message: String,
        /// The file.
        path: PathBuf,
    },
    /// Reading keypoints or meshes failed.
    #[error(transparent)]
    Gait(gaitrig_gait::GaitError),
    /// Encoding JSON failed.
    #[error("cannot encode JSON: {0}")]
    Encode(serde_json::Error),
    /// Writing the GLB container failed.
    #[error("cannot write the GLB container: {0}")]
    Gltf(gltf::Error),
    /// Writing MCAP failed.
    #[error("{source}: {}", path.display())]
    Mcap {
        /// The mcap crate's error.
        source: mcap::McapError,
        /// The file.
        path: PathBuf,
    },
    /// Encoding a protobuf message failed.
    #[error("{source}: {}", path.display())]
    Protobuf {
        /// prost's error.
        source: prost::EncodeError,
        /// The file.
        path: PathBuf,
    },
}

/// Options of [`export`].
#[derive(Debug, Clone, PartialEq)]
pub struct ExportOptions {
    /// Byte budget of the keyframe meshes in each export ([`meshes`]).
    pub mesh_budget_bytes: u64,
}

impl Default for ExportOptions {
    fn default() -> Self {
        ExportOptions { mesh_budget_bytes: meshes::DEFAULT_MESH_BUDGET_BYTES }
    }
}

/// What [`export`] works from.
#[derive(Debug, Clone, Copy)]
pub struct ExportInputs<'a> {
    /// The stage output directory (with `report/` and `staged/`).
    pub stage_dir: &'a Path,
    /// The cameras to show.
    pub cameras: &'a [cameras::ViewCamera],
    /// The time base.
    pub clock: &'a clock::TrialClock,
    /// Where the overlays' 2D keypoints come from.
    pub keypoints2d: overlay::Keypoints2dSource<'a>,
}

/// What [`export`] wrote.
#[derive(Debug, Clone, serde::Serialize)]
pub struct ExportSummary {
    /// `report/trial.glb`.
    pub glb: PathBuf,
    /// Its size.
    pub glb_bytes: u64,
    /// `report/index.html`.
    pub page: PathBuf,
    /// `analysis.mcap`.
    pub mcap: PathBuf,
    /// Its size.
    pub mcap_bytes: u64,
    /// Its messages.
    pub mcap_messages: analysis_mcap::McapSummary,
    /// The keyframe meshes taken.
    pub meshes: meshes::MeshChoice,
    /// Stance footprints.
    pub footprints: usize,
    /// Cameras shown, with their lens and pose sources.
    pub cameras: Vec<serde_json::Value>,
}

fn size(p: &Path) -> u64 {
    std::fs::metadata(p).map_or(0, |m| m.len())
}

/// Writes `report/trial.glb`, `analysis.mcap` and `report/index.html` (with
/// `trial.glb.js` and `viewer.js`) for a stage output directory.
pub fn export(inputs: &ExportInputs<'_>, opts: &ExportOptions) -> Result<ExportSummary, VizError> {
    let stage = stage::StageOutput::read(inputs.stage_dir)?;
    let (kf_meshes, choice) = meshes::choose(&stage, opts.mesh_budget_bytes)?;
    let files = stage.meshes.as_ref().map(|m| m.files.clone()).unwrap_or_default();
    let fps = footprints::stance_footprints(&stage, |frame| match files.get(&frame) {
        Some(p) => meshes::load(p, frame).map(Some),
        None => Ok(None),
    })?;
    let glb_bytes = glb::trial_glb(&glb::TrialScene {
        stage: &stage,
        cameras: inputs.cameras,
        meshes: &kf_meshes,
        footprints: &fps,
    })?;
    let report_dir = inputs.stage_dir.join("report");
    let mcap = inputs.stage_dir.join("analysis.mcap");
    let mcap_messages = analysis_mcap::write_analysis_mcap(
        &mcap,
        &analysis_mcap::AnalysisScene {
            stage: &stage,
            cameras: inputs.cameras,
            meshes: &kf_meshes,
            footprints: &fps,
            clock: inputs.clock,
            keypoints2d: inputs.keypoints2d,
        },
    )?;
    let written = report::write_report_page(&report_dir, &stage, &glb_bytes)?;
    let glb = report_dir.join("trial.glb");
    Ok(ExportSummary {
        glb_bytes: glb_bytes.len() as u64,
        glb,
        page: written.last().cloned().unwrap_or_else(|| report_dir.join("index.html")),
        mcap_bytes: size(&mcap),
        mcap,
        mcap_messages,
        meshes: choice,
        footprints: fps.len(),
        cameras: inputs
            .cameras
            .iter()
            .map(|c| serde_json::json!({ "id": c.id, "lens": c.lens, "pose": c.pose }))
            .collect(),
    })
}
