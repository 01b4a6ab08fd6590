//! Meshes from the images (`gaitstage run --meshes hull`): per keyframe,
//! each camera's silhouette against its background frames, the visual hull
//! of the frameset ([`gaitrig_hull`]) and its PLY, in place of an ARA.
//!
//! Background frames (format version [`BACKGROUND_VERSION`]): a directory
//! with `background.json` (`{"version": 1, "source": ..., "cameras":
//! [{"id", "frames", "width", "height"}]}`, written last) and one
//! subdirectory per camera of JPEGs `bg_NNN.jpg`, frames of the empty scene
//! (`gaitctl background` writes it). Each camera's model is learnt once.
//!
//! Keyframes are every `stride`-th frameset, numbered and timed as
//! [`crate::KeyframeWriter`] numbers them; a keyframe's mesh is
//! `frame_<n>.ply` in the floor frame, metres. A frameset whose hull fails
//! (too few cameras, no common volume) is recorded with its message and the
//! others go on; problems with single cameras are recorded per keyframe.
//!
//! ```no_run
//! use gaitrig_stage::hull::{HullOptions, HullStage, learn_backgrounds};
//! let (models, problems) = learn_backgrounds("background".as_ref(), &Default::default()).unwrap();
//! let mut stage = HullStage::new("meshes".as_ref(), HullOptions::default(), vec![("cam0".into(), None)], models);
//! stage.frameset(0, &[("cam0", None)]).unwrap();
//! let (keyframes, stats) = stage.finish();
//! assert_eq!(stats.keyframes, 1);
//! ```

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use gaitrig_core::camera::CameraModel;
use gaitrig_hull::image::{Mask, RgbImage};
use gaitrig_hull::silhouette::{BackgroundModel, SilhouetteConfig};
use gaitrig_hull::{CameraInput, HullConfig, Problem, ProblemKind};

use super::StageError;

/// Version of the background directory format.
pub const BACKGROUND_VERSION: u32 = 1;

/// Decodes a JPEG into RGB.
pub fn decode_rgb(jpeg: &[u8]) -> Result<RgbImage, turbojpeg::Error> {
    let img = turbojpeg::decompress(jpeg, turbojpeg::PixelFormat::RGB)?;
    Ok(RgbImage { width: img.width, height: img.height, data: img.pixels })
}

fn io(path: &Path) -> impl Fn(std::io::Error) -> StageError + '_ {
    move |source| StageError::Io { source, path: path.to_path_buf() }
}

/// Writes background frames: per camera its JPEGs, then the manifest.
pub fn write_background(dir: &Path, cameras: &[(String, Vec<Vec<u8>>)], source: &str) -> Result<PathBuf, StageError> {
    let mut list = Vec::new();
    for (id, frames) in cameras {
        let cdir = dir.join(id);
        std::fs::create_dir_all(&cdir).map_err(io(&cdir))?;
        let (mut w, mut h) = (0, 0);
        for (k, jpeg) in frames.iter().enumerate() {
            let p = cdir.join(format!("bg_{k:03}.jpg"));
            std::fs::write(&p, jpeg).map_err(io(&p))?;
            if k == 0 {
                let header = turbojpeg::read_header(jpeg).map_err(|source| StageError::BackgroundJpeg {
                    camera: id.clone(),
                    frame: 0,
                    source,
                    path: p.clone(),
                })?;
                (w, h) = (header.width, header.height);
            }
        }
        list.push(serde_json::json!({"id": id, "frames": frames.len(), "width": w, "height": h}));
    }
    let manifest = serde_json::json!({
        "version": BACKGROUND_VERSION,
        "what": "gaitrig background frames: the empty scene, per camera",
        "source": source,
        "cameras": list,
    });
    let p = dir.join("background.json");
    std::fs::write(&p, serde_json::to_string_pretty(&manifest).unwrap_or_default()).map_err(io(&p))?;
    Ok(p)
}

/// Learns each camera's background model from a background directory; a
/// camera whose frames are unusable is a problem (returned, naming it and
/// the file), the others are learnt.
pub fn learn_backgrounds(
    dir: &Path,
    cfg: &SilhouetteConfig,
) -> Result<(HashMap<String, BackgroundModel>, Vec<StageError>), StageError> {
    let mpath = dir.join("background.json");
    let bad = |detail: String| StageError::Background { camera: String::new(), detail, path: mpath.clone() };
    let text = std::fs::read_to_string(&mpath).map_err(io(&mpath))?;
    let v: serde_json::Value =
        serde_json::from_str(&text).map_err(|source| StageError::BackgroundJson { source, path: mpath.clone() })?;
    let version = v.get("version").and_then(|x| x.as_u64());
    if version != Some(BACKGROUND_VERSION as u64) {
        return Err(bad(format!("version {version:?} is not supported (this build reads {BACKGROUND_VERSION})")));
    }
    let cams = v.get("cameras").and_then(|c| c.as_array()).ok_or_else(|| bad("no cameras list".into()))?;
    let mut models = HashMap::new();
    let mut problems = Vec::new();
    for c in cams {
        let Some(id) = c.get("id").and_then(|i| i.as_str()) else {
            problems.push(bad("a camera entry without an id".into()));
            continue;
        };
        let n = c.get("frames").and_then(|f| f.as_u64()).unwrap_or(0) as usize;
        let mut frames = Vec::with_capacity(n);
        let mut failed = None;
        for k in 0..n {
            let p = dir.join(id).join(format!("bg_{k:03}.jpg"));
            let bytes = match std::fs::read(&p) {
                Ok(b) => b,
                Err(e) => {
                    failed = Some(io(&p)(e));
                    break;
                }
            };
            match decode_rgb(&bytes) {
                Ok(img) => frames.push(img),
                Err(source) => {
                    failed = Some(StageError::BackgroundJpeg { camera: id.to_string(), frame: k, source, path: p });
                    break;
                }
            }
        }
        if let Some(f) = failed {
            problems.push(f);
            continue;
        }
        match BackgroundModel::learn(&frames, cfg) {
            Ok(m) => {
                models.insert(id.to_string(), m);
            }
            Err(source) => {
                problems.push(StageError::BackgroundModel { camera: id.to_string(), source, path: dir.join(id) })
            }
        }
    }
    Ok((models, problems))
}

/// How the hull stage works.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HullOptions {
    /// The hull.
    pub hull: HullConfig,
    /// The silhouettes.
    pub silhouette: SilhouetteConfig,
    /// Every `stride`-th frameset is a keyframe.
    pub stride: u64,
    /// Only the first `limit` framesets.
    pub limit: Option<u64>,
}

impl Default for HullOptions {
    fn default() -> Self {
        HullOptions { hull: HullConfig::default(), silhouette: SilhouetteConfig::default(), stride: 1, limit: None }
    }
}

/// One keyframe's hull.
#[derive(Debug, Clone, serde::Serialize)]
pub struct HullKeyframe {
    /// Frame number (framesets since the first).
    pub frame: u64,
    /// Time since the first frameset's tick, s.
    pub t: f64,
    /// The mesh, when the hull succeeded.
    pub mesh: Option<PathBuf>,
    /// The cameras that carved it.
    pub cameras: Vec<String>,
    /// Problems with single cameras.
    pub problems: Vec<Problem>,
    /// Why there is no mesh.
    pub error: Option<String>,
    /// Mesh vertices.
    pub vertices: usize,
}

/// Counters of a hull run.
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize)]
pub struct HullStats {
    /// Framesets seen.
    pub framesets: u64,
    /// Keyframes attempted.
    pub keyframes: u64,
    /// Keyframes with a mesh.
    pub meshes: u64,
    /// Camera problems over all keyframes.
    pub camera_problems: u64,
    /// Framesets after the limit.
    pub beyond_limit: u64,
}

/// Called with each keyframe's silhouettes (frame, time, per camera).
pub type MaskSink<'a> = Box<dyn FnMut(u64, f64, &[(&str, &Mask)]) + 'a>;

/// Turns framesets into hull meshes (see the module docs).
pub struct HullStage<'a> {
    dir: PathBuf,
    opts: HullOptions,
    cameras: HashMap<String, Option<CameraModel>>,
    backgrounds: HashMap<String, BackgroundModel>,
    first_tick: Option<u64>,
    keyframes: Vec<HullKeyframe>,
    stats: HullStats,
    sink: Option<MaskSink<'a>>,
}

impl std::fmt::Debug for HullStage<'_> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("HullStage").field("dir", &self.dir).field("stats", &self.stats).finish()
    }
}

impl<'a> HullStage<'a> {
    /// Writes meshes into `dir`; `cameras` are the rig's cameras with their
    /// floor-frame models (`None`: no extrinsics).
    pub fn new(
        dir: &Path,
        opts: HullOptions,
        cameras: Vec<(String, Option<CameraModel>)>,
        backgrounds: HashMap<String, BackgroundModel>,
    ) -> HullStage<'a> {
        HullStage {
            dir: dir.to_path_buf(),
            opts,
            cameras: cameras.into_iter().collect(),
            backgrounds,
            first_tick: None,
            keyframes: Vec::new(),
            stats: HullStats::default(),
            sink: None,
        }
    }

    /// Hands every keyframe's silhouettes to `sink` (e.g. to score them).
    pub fn with_mask_sink(mut self, sink: MaskSink<'a>) -> HullStage<'a> {
        self.sink = Some(sink);
        self
    }

    /// Handles one frameset (as [`crate::KeyframeWriter::frameset`] takes it).
    pub fn frameset(&mut self, tick_mono_ns: u64, images: &[(&str, Option<&[u8]>)]) -> Result<(), StageError> {
        let index = self.stats.framesets;
        self.stats.framesets += 1;
        let first = *self.first_tick.get_or_insert(tick_mono_ns);
        if self.opts.limit.is_some_and(|n| index >= n) {
            self.stats.beyond_limit += 1;
            return Ok(());
        }
        if !index.is_multiple_of(self.opts.stride.max(1)) {
            return Ok(());
        }
        std::fs::create_dir_all(&self.dir).map_err(io(&self.dir))?;
        let t = tick_mono_ns.saturating_sub(first) as f64 * 1e-9;
        self.stats.keyframes += 1;
        let mut problems = Vec::new();
        let problem = |camera: &str, kind| Problem { frameset: index, camera: camera.to_string(), kind };
        // Silhouettes, cameras in parallel.
        use rayon::prelude::*;
        let masks: Vec<Result<Option<Mask>, ProblemKind>> = images
            .par_iter()
            .map(|(id, jpeg)| {
                let Some(jpeg) = jpeg else { return Ok(None) };
                let Some(model) = self.backgrounds.get(*id) else { return Err(ProblemKind::NoBackground) };
                let img = decode_rgb(jpeg).map_err(|e| ProblemKind::BadImage { message: e.to_string() })?;
                model
                    .silhouette(&img, None, &self.opts.silhouette)
                    .map(Some)
                    .map_err(|e| ProblemKind::BadImage { message: e.to_string() })
            })
            .collect();
        let mut inputs = Vec::with_capacity(images.len());
        for ((id, _), m) in images.iter().zip(&masks) {
            match m {
                Ok(mask) => inputs.push(CameraInput {
                    id,
                    model: self.cameras.get(*id).copied().flatten(),
                    mask: mask.as_ref(),
                }),
                Err(kind) => problems.push(problem(id, kind.clone())),
            }
        }
        if let Some(sink) = &mut self.sink {
            let list: Vec<(&str, &Mask)> =
                images.iter().zip(&masks).filter_map(|((id, _), m)| Some((*id, m.as_ref().ok()?.as_ref()?))).collect();
            sink(index, t, &list);
        }
        let mut kf = HullKeyframe {
            frame: index,
            t,
            mesh: None,
            cameras: Vec::new(),
            problems: Vec::new(),
            error: None,
            vertices: 0,
        };
        match gaitrig_hull::reconstruct(index, &inputs, &self.opts.hull) {
            Ok(hull) => {
                let p = self.dir.join(format!("frame_{index:06}.ply"));
                gaitrig_hull::write_ply(&p, &hull, &self.opts.hull).map_err(|source| StageError::Hull {
                    frame: index,
                    source,
                    path: p.clone(),
                })?;
                problems.extend(hull.problems);
                kf.mesh = Some(p);
                kf.cameras = hull.cameras;
                kf.vertices = hull.mesh.vertices.len();
                self.stats.meshes += 1;
            }
            Err(e) => {
                if let gaitrig_hull::HullError::TooFewCameras { problems: p, .. } = &e {
                    problems.extend(p.iter().cloned());
                }
                kf.error = Some(e.to_string());
            }
        }
        self.stats.camera_problems += problems.len() as u64;
        kf.problems = problems;
        self.keyframes.push(kf);
        Ok(())
    }

    /// The keyframes and counters.
    pub fn finish(self) -> (Vec<HullKeyframe>, HullStats) {
        (self.keyframes, self.stats)
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    fn jpeg(w: usize, h: usize, f: impl Fn(usize, usize) -> [u8; 3]) -> Vec<u8> {
        let mut px = vec![0u8; w * h * 3];
        for y in 0..h {
            for x in 0..w {
                px[(y * w + x) * 3..][..3].copy_from_slice(&f(x, y));
            }
        }
        let img = turbojpeg::Image {
            pixels: px.as_slice(),
            width: w,
            pitch: w * 3,
            height: h,
            format: turbojpeg::PixelFormat::RGB,
        };
        turbojpeg::compress(img, 92, turbojpeg::Subsamp::Sub2x1).unwrap().to_vec()
    }

    #[test]
    fn backgrounds_round_trip_and_bad_frames_are_named() {
        let dir = tempfile::tempdir().unwrap();
        let bg: Vec<Vec<u8>> =
            (0..3).map(|k| jpeg(32, 24, move |x, y| [100 + (x % 5) as u8, 90 + (y % 3) as u8, 80 + k])).collect();
        write_background(dir.path(), &[("a".into(), bg.clone()), ("b".into(), bg)], "test").unwrap();
        std::fs::write(dir.path().join("b").join("bg_001.jpg"), b"not a jpeg").unwrap();
        let (models, problems) = learn_backgrounds(dir.path(), &SilhouetteConfig::default()).unwrap();
        assert!(models.contains_key("a") && !models.contains_key("b"));
        assert_eq!(problems.len(), 1);
        let p = problems[0].to_string();
        assert!(p.starts_with("background frame 1 of camera b does not decode") && p.ends_with("bg_001.jpg"), "{p}");
        // A manifest of another version is refused, naming the file.
        std::fs::write(dir.path().join("background.json"), r#"{"version": 9, "cameras": []}"#).unwrap();
        let e = learn_backgrounds(dir.path(), &SilhouetteConfig::default()).unwrap_err().to_string();
        assert!(e.contains("version Some(9)") && e.ends_with("background.json"), "{e}");
    }

    #[test]
    fn keyframes_record_camera_problems_and_failures() {
        let dir = tempfile::tempdir().unwrap();
        let bg = jpeg(32, 24, |_, _| [120, 120, 120]);
        write_background(dir.path(), &[("a".into(), vec![bg.clone(); 2])], "test").unwrap();
        let (models, _) = learn_backgrounds(dir.path(), &SilhouetteConfig::default()).unwrap();
        let mut stage = HullStage::new(
            &dir.path().join("meshes"),
            HullOptions { stride: 2, ..HullOptions::default() },
            vec![("a".into(), None), ("b".into(), None)],
            models,
        );
        for k in 0..4u64 {
            stage.frameset(1_000 + k * 16_666_667, &[("a", Some(bg.as_slice())), ("b", Some(bg.as_slice()))]).unwrap();
        }
        let (kfs, stats) = stage.finish();
        assert_eq!(stats.keyframes, 2);
        assert_eq!(stats.meshes, 0);
        assert_eq!(kfs[1].frame, 2);
        let text: Vec<String> = kfs[0].problems.iter().map(|p| p.to_string()).collect();
        assert!(text.iter().any(|t| t.starts_with("frameset 0, camera b: no background frames")), "{text:?}");
        assert!(kfs[0].error.as_deref().unwrap().starts_with("frameset 0: 0 usable cameras"), "{:?}", kfs[0].error);
    }
}
