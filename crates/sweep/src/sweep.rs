//! The sweep as [`gaitrig_exec`] jobs: job `i` is one view (candidate
//! camera `i / keyframes`, keyframe `i % keyframes`): render, reconstruct,
//! score, and write `results/<i>.json` atomically. A job whose result is
//! there is done, so a rerun, a requeued Slurm task or a resumed sweep
//! redoes nothing that finished.
//!
//! The sweep directory holds `views.json` ([`Manifest`], format
//! [`MANIFEST_VERSION`]), the results ([`ViewResult`], format
//! [`RESULT_VERSION`]) and, for an external command, each view's image and
//! the command's output directory. `gaitstage task --sweep DIR --task N`
//! reopens it on a compute node ([`run_task_in`]).
//!
//! A failed view (BlazePose finds nobody, the landmarks are unusable, the
//! external command fails twice or leaves a mesh that cannot be scored) is
//! a finished job: its result says why and scores the null reconstruction,
//! so the matrix keeps it and the selection avoids it. A job *error* (the
//! worker pool cannot start or dies, a file cannot be written) leaves the
//! job not done, for the executor to report and a rerun to redo.
//!
//! ```no_run
//! use gaitrig_exec::{execute, ExecutorConfig, Progress, TaskCommand};
//! use gaitrig_sweep::sweep::{Manifest, Reconstructor, ViewSweep};
//! use std::sync::atomic::AtomicBool;
//! let dir = std::path::Path::new("/tmp/sweep");
//! let m = Manifest::new(Reconstructor::Blazepose { workers: 2 }, vec![0, 6, 12], vec![0, 10, 20]);
//! let s = ViewSweep::create(dir, m).unwrap();
//! let r = execute(&ExecutorConfig::local(3), &s, s.dir(), &TaskCommand(vec![]), &Progress::hidden(), &AtomicBool::new(false)).unwrap();
//! let summary = s.collect().unwrap();
//! summary.write(dir).unwrap();
//! ```

use crate::mesh_score::{MeshTruth, read_keypoints, score_mesh};
use crate::score::{LandmarkScores, Truth, ViewScores, null_landmark_scores, score_landmarks};
use crate::view::{ViewRenderer, camera_of};
use gaitrig_core::body::{Keypoint, Keypoints, Side};
use gaitrig_core::camera::Distortion;
use gaitrig_core::clock::{Clock, SystemClock};
use gaitrig_exec::{BoxError, Jobs, SweepDir, write_atomic};
use gaitrig_gait::ara::{AraAdapter, AraConfig, AraError, AraJob, run_job};
use gaitrig_pose::blazepose::{BlazePose, BlazeposeConfig, Image, Mode, PoseOptions, PoseRequest};
use gaitrig_select::{EventFrame, ScoreMatrix, events_to_csv};
use gaitrig_sim::actor::{Actor, ActorMesh, ActorParams, KEYFRAMES};
use gaitrig_sim::grid::{Candidate, candidate_grid};
use gaitrig_sim::recon::far_leg;
use gaitrig_sim::simulate::event_keyframes;
use gaitrig_sim::synthetic::DEFAULT_DISTORTION;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex, PoisonError};

/// Format version of `views.json`.
pub const MANIFEST_VERSION: u32 = 1;
/// Format version of a view's result file.
pub const RESULT_VERSION: u32 = 1;
/// The BlazePose stream every view is sent on.
pub const POSE_STREAM: &str = "view-sweep";
/// The manifest's file name in the sweep directory.
pub const MANIFEST_FILE: &str = "views.json";
/// The network's label in the outputs.
pub const BLAZEPOSE_LABEL: &str =
    "BlazePose GHUM 3D world landmarks (mediapipe 0.10.14, pose_landmark_full, static image mode), one view";

/// The single-view reconstructor.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum Reconstructor {
    /// BlazePose's world landmarks, from a pool of `workers` worker processes
    /// (per process that runs jobs).
    Blazepose {
        /// Worker processes.
        workers: usize,
    },
    /// An external reconstructor (the `[ara]` recipe), scored by C2C.
    Command {
        /// The adapter.
        ara: AraConfig,
    },
}

/// What a sweep is made of.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Manifest {
    /// [`MANIFEST_VERSION`].
    pub format_version: u32,
    /// The reconstructor.
    pub reconstructor: Reconstructor,
    /// The digital actor.
    pub actor: ActorParams,
    /// Candidate cameras, as indices into [`candidate_grid`].
    pub cameras: Vec<usize>,
    /// Keyframes, 0-based (of [`KEYFRAMES`]).
    pub keyframes: Vec<usize>,
    /// The lens every view is drawn through.
    pub lens: Distortion,
    /// JPEG quality of the views.
    pub jpeg_quality: u8,
}

impl Manifest {
    /// A sweep of `cameras` x `keyframes` with the default actor, the
    /// synthetic rig's lens and JPEG quality 90.
    pub fn new(reconstructor: Reconstructor, cameras: Vec<usize>, keyframes: Vec<usize>) -> Manifest {
        Manifest {
            format_version: MANIFEST_VERSION,
            reconstructor,
            actor: ActorParams::default(),
            cameras,
            keyframes,
            lens: DEFAULT_DISTORTION,
            jpeg_quality: 90,
        }
    }

    /// The whole grid (168 cameras) at every keyframe (30).
    pub fn full(reconstructor: Reconstructor) -> Manifest {
        Manifest::new(reconstructor, (0..candidate_grid().len()).collect(), (0..KEYFRAMES).collect())
    }

    /// Job `i`'s (grid camera index, 0-based keyframe).
    pub fn view(&self, i: usize) -> (usize, usize) {
        let n = self.keyframes.len().max(1);
        (self.cameras[i / n], self.keyframes[i % n])
    }

    /// Jobs in all.
    pub fn views(&self) -> usize {
        self.cameras.len() * self.keyframes.len()
    }
}

/// How a view ended.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "status", rename_all = "snake_case")]
pub enum Outcome {
    /// Reconstructed and scored.
    Ok,
    /// The network found nobody in the image.
    Nobody,
    /// The reconstruction failed or could not be scored.
    Failed {
        /// Why.
        message: String,
    },
}

impl Outcome {
    /// A short name (`ok`, `nobody`, `failed`).
    pub fn name(&self) -> &'static str {
        match self {
            Outcome::Ok => "ok",
            Outcome::Nobody => "nobody",
            Outcome::Failed { .. } => "failed",
        }
    }
}

/// Seconds each step of a view took (wall, this job's thread).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct Timing {
    /// Rendering and encoding the view (and drawing the camera's lab background when it was new).
    pub render_s: f64,
    /// The reconstructor (BlazePose round trip, or the external command).
    pub reconstruct_s: f64,
    /// Scoring.
    pub score_s: f64,
}

/// One view's result (`results/<job>.json`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ViewResult {
    /// [`RESULT_VERSION`].
    pub format_version: u32,
    /// Candidate camera name.
    pub camera: String,
    /// Keyframe, 1-based.
    pub keyframe: usize,
    /// How it ended.
    pub outcome: Outcome,
    /// The scores (the null reconstruction's when it did not end `Ok`).
    pub scores: ViewScores,
    /// The far leg of this camera at this keyframe.
    pub far_leg: Side,
    /// Keypoint diagnostics (BlazePose views that were scored).
    pub landmarks: Option<LandmarkScores>,
    /// Step times.
    pub timing: Timing,
}

/// Errors of a sweep.
#[derive(Debug, thiserror::Error)]
pub enum SweepError {
    /// The manifest could not be written or read, or is of another version.
    #[error(transparent)]
    Manifest(#[from] gaitrig_exec::ManifestError),
    /// The directory holds another sweep.
    #[error("the directory holds a different sweep (other cameras, keyframes or reconstructor); use another directory or remove it: {}", path.display())]
    Different {
        /// The manifest file.
        path: PathBuf,
    },
    /// A setting is wrong.
    #[error("sweep: {0}")]
    Config(String),
    /// The actor.
    #[error(transparent)]
    Actor(#[from] gaitrig_sim::actor::ActorError),
    /// The reconstructor could not be made.
    #[error(transparent)]
    Ara(#[from] AraError),
    /// The executor or the sweep directory.
    #[error(transparent)]
    Exec(#[from] gaitrig_exec::ExecError),
    /// Views without a result.
    #[error("{missing} of {views} views have no result yet (first: camera {first_camera} keyframe {first_keyframe}); run the sweep again to finish it: {}", dir.display())]
    Unfinished {
        /// How many.
        missing: usize,
        /// Views in all.
        views: usize,
        /// The first missing view's camera.
        first_camera: String,
        /// Its 1-based keyframe.
        first_keyframe: usize,
        /// The sweep directory.
        dir: PathBuf,
    },
    /// A table.
    #[error(transparent)]
    Selection(#[from] gaitrig_select::SelectionError),
    /// Writing an output.
    #[error("cannot write: {source}: {}", path.display())]
    Io {
        /// Why.
        source: std::io::Error,
        /// The file.
        path: PathBuf,
    },
}

/// The truth of one keyframe.
struct Frame {
    t: f64,
    mesh: ActorMesh,
    kp: Keypoints,
    /// For C2C (external reconstructors only).
    mesh_truth: Option<MeshTruth>,
}

/// A sweep of views with its reconstructor.
pub struct ViewSweep {
    manifest: Manifest,
    dir: SweepDir,
    actor: Actor,
    grid: Vec<Candidate>,
    adapter: Option<Box<dyn AraAdapter>>,
    frames: Mutex<Vec<Option<Arc<Frame>>>>,
    renderers: Mutex<Vec<(usize, Arc<Mutex<ViewRenderer>>)>>,
    pose: Mutex<Option<Arc<BlazePose>>>,
    clock: SystemClock,
}

impl std::fmt::Debug for ViewSweep {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ViewSweep").field("views", &self.manifest.views()).field("dir", &self.dir).finish()
    }
}

/// Renderers (with their lab backgrounds) kept at once: the cameras the
/// job threads are on.
const RENDERERS_KEPT: usize = 4;

fn check(m: &Manifest) -> Result<(), SweepError> {
    let grid = candidate_grid().len();
    if m.cameras.is_empty() || m.keyframes.is_empty() {
        return Err(SweepError::Config("no cameras or no keyframes".into()));
    }
    if let Some(c) = m.cameras.iter().find(|&&c| c >= grid) {
        return Err(SweepError::Config(format!("camera index {c} is not in the {grid}-camera grid")));
    }
    if let Some(k) = m.keyframes.iter().find(|&&k| k >= KEYFRAMES) {
        return Err(SweepError::Config(format!("keyframe {k} is not one of the {KEYFRAMES} (0-based)")));
    }
    if let Reconstructor::Blazepose { workers: 0 } = m.reconstructor {
        return Err(SweepError::Config("blazepose workers must be at least 1".into()));
    }
    Ok(())
}

impl ViewSweep {
    /// Writes the manifest into `dir` (creating it); a directory that holds
    /// the same sweep is resumed, one that holds another is an error.
    pub fn create(dir: &Path, manifest: Manifest) -> Result<ViewSweep, SweepError> {
        check(&manifest)?;
        let p = dir.join(MANIFEST_FILE);
        if p.exists() {
            let mut s = ViewSweep::open(dir)?;
            // The pool size is this process's, not the sweep's.
            let pool = |m: &Manifest| match m.reconstructor {
                Reconstructor::Blazepose { .. } => {
                    Manifest { reconstructor: Reconstructor::Blazepose { workers: 1 }, ..m.clone() }
                }
                _ => m.clone(),
            };
            if pool(&s.manifest) != pool(&manifest) {
                return Err(SweepError::Different { path: p });
            }
            s.manifest.reconstructor = manifest.reconstructor;
            return Ok(s);
        }
        let sd = SweepDir::create(dir)?;
        gaitrig_exec::write_manifest(&p, &manifest)?;
        ViewSweep::new(sd, manifest)
    }

    /// Reopens a sweep (what an array task does).
    pub fn open(dir: &Path) -> Result<ViewSweep, SweepError> {
        let sd = SweepDir::open(dir)?;
        let p = sd.root().join(MANIFEST_FILE);
        let manifest: Manifest = gaitrig_exec::read_manifest(&p, MANIFEST_VERSION)?;
        check(&manifest)?;
        ViewSweep::new(sd, manifest)
    }

    fn new(dir: SweepDir, manifest: Manifest) -> Result<ViewSweep, SweepError> {
        let actor = Actor::new(manifest.actor)?;
        let adapter = match &manifest.reconstructor {
            Reconstructor::Blazepose { .. } => None,
            Reconstructor::Command { ara } => Some(ara.adapter(|| Actor::new(manifest.actor).map_err(AraError::from))?),
        };
        Ok(ViewSweep {
            frames: Mutex::new(vec![None; KEYFRAMES]),
            renderers: Mutex::new(Vec::new()),
            pose: Mutex::new(None),
            grid: candidate_grid(),
            clock: SystemClock,
            manifest,
            dir,
            actor,
            adapter,
        })
    }

    /// The manifest.
    pub fn manifest(&self) -> &Manifest {
        &self.manifest
    }

    /// The sweep directory.
    pub fn dir(&self) -> &SweepDir {
        &self.dir
    }

    /// The process ids of the BlazePose workers (empty before the first view).
    pub fn pose_worker_pids(&self) -> Vec<u32> {
        self.pose.lock().unwrap_or_else(PoisonError::into_inner).as_ref().map_or_else(Vec::new, |p| p.worker_pids())
    }

    /// Job `i`'s result file.
    pub fn result_path(&self, i: usize) -> PathBuf {
        self.dir.results().join(format!("{i:06}.json"))
    }

    /// Job `i`'s result, if it is there and readable.
    pub fn result(&self, i: usize) -> Option<ViewResult> {
        let r: ViewResult = serde_json::from_slice(&std::fs::read(self.result_path(i)).ok()?).ok()?;
        (r.format_version == RESULT_VERSION).then_some(r)
    }

    fn frame(&self, k: usize) -> Result<Arc<Frame>, BoxError> {
        if let Some(f) = &self.frames.lock().unwrap_or_else(PoisonError::into_inner)[k] {
            return Ok(Arc::clone(f));
        }
        let t = self.actor.keyframe_times()[k];
        let mesh = self.actor.mesh_at(t);
        let kp = self.actor.keypoints_at(t);
        let mesh_truth = match self.manifest.reconstructor {
            Reconstructor::Command { .. } => Some(MeshTruth::new(mesh.clone(), kp)?),
            Reconstructor::Blazepose { .. } => None,
        };
        let f = Arc::new(Frame { t, mesh, kp, mesh_truth });
        self.frames.lock().unwrap_or_else(PoisonError::into_inner)[k] = Some(Arc::clone(&f));
        Ok(f)
    }

    fn renderer(&self, camera: usize) -> Arc<Mutex<ViewRenderer>> {
        let mut rs = self.renderers.lock().unwrap_or_else(PoisonError::into_inner);
        if let Some((_, r)) = rs.iter().find(|(c, _)| *c == camera) {
            return Arc::clone(r);
        }
        let r = Arc::new(Mutex::new(ViewRenderer::new(self.manifest.jpeg_quality)));
        rs.push((camera, Arc::clone(&r)));
        if rs.len() > RENDERERS_KEPT {
            rs.remove(0);
        }
        r
    }

    fn pool(&self, workers: usize) -> Result<Arc<BlazePose>, BoxError> {
        let mut p = self.pose.lock().unwrap_or_else(PoisonError::into_inner);
        if let Some(pool) = &*p {
            return Ok(Arc::clone(pool));
        }
        let cfg = BlazeposeConfig {
            workers,
            options: PoseOptions { mode: Mode::Static, ..PoseOptions::default() },
            ..BlazeposeConfig::default()
        };
        let pool = Arc::new(BlazePose::start(cfg, Arc::new(SystemClock))?);
        *p = Some(Arc::clone(&pool));
        Ok(pool)
    }

    fn seconds_since(&self, t0: gaitrig_core::clock::MonoNs) -> f64 {
        self.clock.now().since(t0) as f64 * 1e-9
    }

    /// Runs view `i` and returns its result (without writing it).
    pub fn run_view(&self, i: usize) -> Result<ViewResult, BoxError> {
        let (ci, k) = self.manifest.view(i);
        let cand = &self.grid[ci];
        let cam = camera_of(cand, self.manifest.lens);
        let fr = self.frame(k)?;
        let far = far_leg(&fr.kp, &cam.pose.center());
        let t0 = self.clock.now();
        let jpeg = {
            let r = self.renderer(ci);
            let mut r = r.lock().unwrap_or_else(PoisonError::into_inner);
            r.jpeg(&cam, &fr.mesh, i as u64)?
        };
        let mut timing = Timing { render_s: self.seconds_since(t0), ..Timing::default() };
        let t1 = self.clock.now();
        let (outcome, scores, landmarks) = match &self.manifest.reconstructor {
            Reconstructor::Blazepose { workers } => {
                // One stream for every view: in static mode a stream keeps no
                // state, and a worker holds a graph per stream (at most 64).
                let res = self.pool(*workers)?.detect(PoseRequest {
                    camera: POSE_STREAM.into(),
                    frame: i as u64,
                    timestamp_us: None,
                    image: Image::Jpeg(jpeg),
                })?;
                timing.reconstruct_s = self.seconds_since(t1);
                let t2 = self.clock.now();
                let mut kc = fr.kp;
                for k in Keypoint::ALL {
                    kc[k] = cam.pose.to_camera(&fr.kp[k]);
                }
                let truth = Truth::new(kc, far);
                let out = if res.world_landmarks.is_empty() {
                    (Outcome::Nobody, null_landmark_scores(&truth), None)
                } else {
                    let w: Vec<[f64; 3]> = res.world_landmarks.iter().map(|l| [l.x, l.y, l.z]).collect();
                    match score_landmarks(&w, &truth) {
                        Ok(s) => (Outcome::Ok, s.scores.clone(), Some(s)),
                        Err(e) => (Outcome::Failed { message: e.to_string() }, null_landmark_scores(&truth), None),
                    }
                };
                timing.score_s = self.seconds_since(t2);
                out
            }
            Reconstructor::Command { .. } => {
                let Some(adapter) = &self.adapter else { unreachable!("a command sweep has its adapter") };
                let Some(truth) = &fr.mesh_truth else { unreachable!("a command sweep's frames have C2C truth") };
                let name = format!("{}_f{:02}", cand.name, k + 1);
                let views = self.dir.root().join("views");
                std::fs::create_dir_all(&views).map_err(|source| SweepError::Io { source, path: views.clone() })?;
                let image = views.join(format!("{name}.jpg"));
                write_atomic(&image, &jpeg).map_err(|source| SweepError::Io { source, path: image.clone() })?;
                let out = self.dir.root().join("ara").join(&name);
                if out.exists() {
                    std::fs::remove_dir_all(&out).map_err(|source| SweepError::Io { source, path: out.clone() })?;
                }
                let job = AraJob { frame: (k + 1) as u64, t: fr.t, images: vec![image], out };
                let ran = run_job(adapter.as_ref(), &job);
                timing.reconstruct_s = self.seconds_since(t1);
                let t2 = self.clock.now();
                let scored = ran.map_err(BoxError::from).and_then(|o| {
                    let mesh = gaitrig_mesh::io::read_mesh(&o.mesh)?;
                    let kp = read_keypoints(&o.keypoints)?;
                    Ok(score_mesh(&mesh, &kp, truth, far)?)
                });
                timing.score_s = self.seconds_since(t2);
                match scored {
                    Ok(s) => (Outcome::Ok, s, None),
                    Err(e) => (
                        Outcome::Failed { message: gaitrig_exec::error_chain(e.as_ref()) },
                        truth.null_scores(far),
                        None,
                    ),
                }
            }
        };
        Ok(ViewResult {
            format_version: RESULT_VERSION,
            camera: cand.name.clone(),
            keyframe: k + 1,
            outcome,
            scores,
            far_leg: far,
            landmarks,
            timing,
        })
    }

    /// Every view's result, with the matrices: an error while any view has none.
    pub fn collect(&self) -> Result<Summary, SweepError> {
        let n = self.manifest.views();
        let results: Vec<Option<ViewResult>> = (0..n).map(|i| self.result(i)).collect();
        let missing: Vec<usize> = (0..n).filter(|&i| results[i].is_none()).collect();
        if let Some(&first) = missing.first() {
            let (c, k) = self.manifest.view(first);
            return Err(SweepError::Unfinished {
                missing: missing.len(),
                views: n,
                first_camera: self.grid[c].name.clone(),
                first_keyframe: k + 1,
                dir: self.dir.root().to_path_buf(),
            });
        }
        let results: Vec<ViewResult> = results.into_iter().flatten().collect();
        let nk = self.manifest.keyframes.len();
        let cams = &self.manifest.cameras;
        let matrix = |f: &dyn Fn(&ViewScores) -> f64| -> Result<ScoreMatrix, SweepError> {
            Ok(ScoreMatrix::new(
                cams.iter().map(|&c| self.grid[c].name.clone()).collect(),
                cams.iter().map(|&c| self.grid[c].height_m).collect(),
                cams.iter().map(|&c| self.grid[c].angle_deg).collect(),
                results.chunks(nk).map(|row| row.iter().map(|r| f(&r.scores)).collect()).collect(),
            )?)
        };
        Ok(Summary {
            subischial: matrix(&|s| s.subischial_mm)?,
            far_leg: matrix(&|s| s.far_leg_mm)?,
            near_leg: matrix(&|s| s.near_leg_mm)?,
            events: self.events(),
            provenance: self.provenance(&results),
            results,
        })
    }

    /// The actor's event keyframes, each at the position of the nearest
    /// keyframe of the sweep (the keyframe itself on the full set).
    pub fn events(&self) -> Vec<EventFrame> {
        let ks = &self.manifest.keyframes;
        event_keyframes(&self.actor)
            .into_iter()
            .map(|e| {
                let circ = |a: usize, b: usize| {
                    let d = a.abs_diff(b);
                    d.min(KEYFRAMES - d)
                };
                let pos = (0..ks.len()).min_by_key(|&j| circ(ks[j], e.keyframe)).unwrap_or(0);
                EventFrame { keyframe: pos, ..e }
            })
            .collect()
    }

    fn provenance(&self, results: &[ViewResult]) -> Vec<String> {
        let failed = results.iter().filter(|r| r.outcome != Outcome::Ok).count();
        let p = self.manifest.actor;
        let (what, score) = match &self.manifest.reconstructor {
            Reconstructor::Blazepose { .. } => (
                BLAZEPOSE_LABEL.to_string(),
                "score: subischial mean 3D keypoint error (knees, ankles, heels, toes), hip-centred in the camera frame (translation only), mm, lower is better",
            ),
            Reconstructor::Command { ara } => (
                format!(
                    "external reconstructor ({} adapter{}), one view",
                    match ara.kind {
                        gaitrig_gait::ara::AraKind::Command => "command",
                        gaitrig_gait::ara::AraKind::Synthetic => "synthetic",
                    },
                    if ara.command.is_empty() { String::new() } else { format!(": {}", ara.command.join(" ")) }
                ),
                "score: subischial C2C HF mean (k=12, closest point), pelvis-aligned (translation only), mm, lower is better",
            ),
        };
        vec![
            "gaitrig scores v1".to_string(),
            format!("{what}; views rendered by the synthetic renderer through the rig lens"),
            format!(
                "{score}; actor height {} m, cadence {} steps/min, belt {} m/s",
                p.height_m, p.cadence_steps_per_min, p.speed_m_s
            ),
            format!(
                "failed views: {failed} of {} (nobody found or reconstruction failed), scored as the null reconstruction (everything at the pelvis)",
                results.len()
            ),
        ]
    }
}

/// A finished sweep: the three matrices, the events, every view.
#[derive(Debug, Clone)]
pub struct Summary {
    /// Subischial score (`scores.csv`).
    pub subischial: ScoreMatrix,
    /// Far leg (`scores_far_leg.csv`).
    pub far_leg: ScoreMatrix,
    /// Near leg (`scores_near_leg.csv`).
    pub near_leg: ScoreMatrix,
    /// Event keyframes (`events.csv`).
    pub events: Vec<EventFrame>,
    /// The scores' comment lines.
    pub provenance: Vec<String>,
    /// Every view, in job order.
    pub results: Vec<ViewResult>,
}

impl Summary {
    /// The views that did not end `Ok`.
    pub fn failed(&self) -> Vec<&ViewResult> {
        self.results.iter().filter(|r| r.outcome != Outcome::Ok).collect()
    }

    /// Writes `scores.csv`, `scores_far_leg.csv`, `scores_near_leg.csv`,
    /// `events.csv`, `views.csv` (every view), `failed_views.csv` and the
    /// heatmaps (`heatmaps/<matrix>/heatmap.{svg,png}`) into `out`.
    pub fn write(&self, out: &Path) -> Result<(), SweepError> {
        let w = |name: &str, text: &str| -> Result<(), SweepError> {
            let p = out.join(name);
            std::fs::write(&p, text).map_err(|source| SweepError::Io { source, path: p })
        };
        std::fs::create_dir_all(out).map_err(|source| SweepError::Io { source, path: out.into() })?;
        let wp = |name: &str, text: &str, lines: &[String]| -> Result<(), SweepError> {
            let p = out.join(name);
            let prov = lines
                .iter()
                .skip(1)
                .fold(gaitrig_core::csvfile::Provenance::new("scores", 1), |p, l| p.note(l.clone()));
            gaitrig_core::csvfile::write_with_provenance(&p, text, &prov)
                .map_err(|e| SweepError::Io { source: std::io::Error::other(e), path: p })
        };
        wp("scores.csv", &self.subischial.to_csv(), &self.provenance)?;
        for (file, m, what) in [
            ("scores_far_leg.csv", &self.far_leg, "far leg (the leg farther from the camera)"),
            ("scores_near_leg.csv", &self.near_leg, "near leg (the leg nearer to the camera)"),
        ] {
            let prov: Vec<String> = self
                .provenance
                .iter()
                .map(|l| l.replacen("score: subischial", &format!("score: {what},"), 1))
                .collect();
            wp(file, &m.to_csv(), &prov)?;
        }
        w("events.csv", &events_to_csv(&self.events))?;
        let mut views = String::from(
            "camera,keyframe,status,far_leg,subischial_mm,far_leg_mm,near_leg_mm,procrustes_subischial_mm,swapped_subischial_mm,render_s,reconstruct_s,score_s\n",
        );
        let mut failed = String::from("camera,keyframe,status,message\n");
        for r in &self.results {
            let (pro, sw) = r.landmarks.as_ref().map_or((String::new(), String::new()), |l| {
                (format!("{:.1}", l.procrustes_subischial_mm), format!("{:.1}", l.swapped_subischial_mm))
            });
            views.push_str(&format!(
                "{},{},{},{},{:.1},{:.1},{:.1},{pro},{sw},{:.4},{:.4},{:.4}\n",
                r.camera,
                r.keyframe,
                r.outcome.name(),
                r.far_leg.name(),
                r.scores.subischial_mm,
                r.scores.far_leg_mm,
                r.scores.near_leg_mm,
                r.timing.render_s,
                r.timing.reconstruct_s,
                r.timing.score_s
            ));
            if r.outcome != Outcome::Ok {
                let msg = match &r.outcome {
                    Outcome::Failed { message } => message.replace(['\n', ','], " "),
                    _ => String::new(),
                };
                failed.push_str(&format!("{},{},{},{msg}\n", r.camera, r.keyframe, r.outcome.name()));
            }
        }
        w("views.csv", &views)?;
        w("failed_views.csv", &failed)?;
        let label = match self.provenance.get(1) {
            Some(l) if l.starts_with("BlazePose") => "BlazePose scores",
            _ => "measured scores",
        };
        for (name, m) in [("scores", &self.subischial), ("far_leg", &self.far_leg), ("near_leg", &self.near_leg)] {
            let d = out.join("heatmaps").join(name);
            std::fs::create_dir_all(&d).map_err(|source| SweepError::Io { source, path: d.clone() })?;
            gaitrig_select::report::write_heatmap(&d, m, &self.events, &format!("{label}: {name}"))?;
        }
        Ok(())
    }
}

/// What `gaitstage task --sweep DIR --task N` does for a view sweep.
pub fn run_task_in(dir: &Path, task: usize) -> Result<Vec<(usize, BoxError)>, SweepError> {
    let sweep = ViewSweep::open(dir)?;
    let per_task = gaitrig_exec::slurm::per_task_of(sweep.dir())?;
    Ok(gaitrig_exec::run_task(&sweep, task, per_task))
}

/// Whether `dir` holds a view sweep (rather than another kind of sweep).
pub fn is_view_sweep(dir: &Path) -> bool {
    dir.join(MANIFEST_FILE).is_file()
}

impl Jobs for ViewSweep {
    fn count(&self) -> usize {
        self.manifest.views()
    }

    fn done(&self, i: usize) -> bool {
        self.result(i).is_some()
    }

    fn run(&self, i: usize) -> Result<(), BoxError> {
        let r = self.run_view(i)?;
        let p = self.result_path(i);
        let bytes = serde_json::to_vec(&r)?;
        write_atomic(&p, &bytes).map_err(|source| SweepError::Io { source, path: p })?;
        Ok(())
    }
}
