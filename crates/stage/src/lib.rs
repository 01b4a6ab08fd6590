//! The offline stage as a process (`gaitstage run`): framesets in, gait
//! report out.
//!
//! 1. **Framesets** come from a recording ([`input::from_recording`]: the
//!    live assembler of [`gaitrig_capture::sync::assemble`], re-run on the recorded
//!    capture times with the recorded rig's offsets), or live from iceoryx2
//!    ([`input::live`]: `<prefix>/frameset` and each camera's MJPEG service).
//! 2. **Keyframes**: every `stride`-th frameset ([`KeyframeWriter`]). Its
//!    camera is the selection framework's assignment for the keyframe's gait
//!    phase ([`Selection::camera_for`]) when a selection is given, else the
//!    rig's first present camera. Its images, the chosen camera's first, are
//!    written as `frame_<n>/<camera>.jpg`: undistorted with the calibration
//!    when one is given ([`undistort`]), else exactly the bytes the camera
//!    sent (raw MJPEG is a JPEG file).
//! 3. **Reconstruction**: the ARA runs once per keyframe through an adapter
//!    ([`gaitrig_gait::ara`]), retried once, with a timeout.
//! 4. **Analysis**: meshes and keypoints are gathered ([`gaitrig_gait::ara::stage`])
//!    and analysed as `gaitstage gait` does.
//!
//! Frame numbers of the keyframes count framesets from the first one of the
//! trial; `t_s` is the frameset's tick time since the first tick.
//!
//! ```
//! use gaitrig_stage::Selection;
//! // Two keyframes per cycle of 1 s: the first half goes to cam0, the second to cam3.
//! let sel = Selection { keyframe_cameras: vec!["cam0".into(), "cam3".into()], cycle_s: 1.0 };
//! assert_eq!(sel.camera_for(0.25, &["cam0", "cam3"]), Some(0));
//! assert_eq!(sel.camera_for(1.75, &["cam0", "cam3"]), Some(1));
//! // An assigned camera missing from the frameset falls back to the first present.
//! assert_eq!(sel.camera_for(0.75, &["cam0"]), Some(0));
//! ```

pub mod input;
pub mod sweep;
pub mod undistort;

use std::path::{Path, PathBuf};

use gaitrig_gait::ara::AraJob;

/// Errors of the stage pipeline.
#[derive(Debug, thiserror::Error)]
pub enum StageError {
    /// The recording cannot be read.
    #[error(transparent)]
    Record(#[from] gaitrig_record::RecordError),
    /// The recording has no camera frames.
    #[error("no camera frames in the recording: {path}")]
    NoFrames {
        /// The recording.
        path: PathBuf,
    },
    /// The recorded rig configuration is unusable.
    #[error("the recording's rig configuration: {detail}: {path}")]
    RigConfig {
        /// What is wrong.
        detail: String,
        /// The recording.
        path: PathBuf,
    },
    /// Frameset assembly failed.
    #[error(transparent)]
    Sync(#[from] gaitrig_capture::sync::SyncError),
    /// Shared memory.
    #[error(transparent)]
    Publish(#[from] gaitrig_capture::publish::PublishError),
    /// A selection file is unusable.
    #[error("selection {field}: {detail}: {path}")]
    Selection {
        /// The JSON field.
        field: &'static str,
        /// What is wrong.
        detail: String,
        /// The file.
        path: PathBuf,
    },
    /// Undistorting a keyframe image failed.
    #[error("cannot undistort the image of camera {camera}: {detail}")]
    Undistort {
        /// The camera.
        camera: String,
        /// OpenCV's message.
        detail: String,
    },
    /// Writing an image failed.
    #[error("cannot write keyframe image: {source}: {path}")]
    Io {
        /// Why.
        source: std::io::Error,
        /// The file.
        path: PathBuf,
    },
}

/// The selection framework's keyframe-to-camera assignment over one gait
/// cycle (`gaitstage select --json`, key `assignment`).
#[derive(Debug, Clone, PartialEq)]
pub struct Selection {
    /// Camera name per keyframe, keyframes evenly spread over the cycle.
    pub keyframe_cameras: Vec<String>,
    /// Gait cycle duration, s.
    pub cycle_s: f64,
}

impl Selection {
    /// Reads the `assignment` of a `gaitstage select --json` output.
    pub fn read(path: &Path, cycle_s: f64) -> Result<Selection, StageError> {
        let err = |field, detail: String| StageError::Selection { field, detail, path: path.to_path_buf() };
        let text = std::fs::read_to_string(path).map_err(|e| err("(file)", e.to_string()))?;
        let v: serde_json::Value = serde_json::from_str(&text).map_err(|e| err("(file)", e.to_string()))?;
        let list = v.get("assignment").and_then(|a| a.as_array()).ok_or_else(|| err("assignment", "missing".into()))?;
        let keyframe_cameras = list
            .iter()
            .enumerate()
            .map(|(i, c)| {
                c.as_str().map(str::to_string).ok_or_else(|| err("assignment", format!("entry {i} is not a name")))
            })
            .collect::<Result<Vec<_>, _>>()?;
        if keyframe_cameras.is_empty() {
            return Err(err("assignment", "empty".into()));
        }
        if !(cycle_s.is_finite() && cycle_s > 0.0) {
            return Err(err("(cycle)", format!("the gait cycle must be a positive duration, got {cycle_s} s")));
        }
        Ok(Selection { keyframe_cameras, cycle_s })
    }

    /// The index in `present` of the camera assigned to time `t_s`: the
    /// keyframe whose slot of the cycle holds `t_s`; the first present camera
    /// when that one is missing. `None` only when nothing is present.
    pub fn camera_for(&self, t_s: f64, present: &[&str]) -> Option<usize> {
        let n = self.keyframe_cameras.len();
        let phase = (t_s / self.cycle_s).rem_euclid(1.0);
        let k = ((phase * n as f64).floor() as usize).min(n.saturating_sub(1));
        let want = self.keyframe_cameras.get(k)?;
        present.iter().position(|c| c == want).or(if present.is_empty() { None } else { Some(0) })
    }
}

/// What a [`KeyframeWriter`] did.
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize)]
pub struct KeyframeStats {
    /// Framesets seen.
    pub framesets: u64,
    /// Keyframes written.
    pub keyframes: u64,
    /// Framesets with no camera present (skipped).
    pub empty: u64,
    /// Camera images missing from kept framesets.
    pub missing_images: u64,
    /// Framesets after the limit (not used).
    pub beyond_limit: u64,
}

/// Turns framesets into ARA jobs: keeps every `stride`-th, writes its images.
#[derive(Debug)]
pub struct KeyframeWriter {
    dir: PathBuf,
    stride: u64,
    selection: Option<Selection>,
    first_tick: Option<u64>,
    limit: Option<u64>,
    undistort: Option<undistort::ImageUndistorter>,
    jobs: Vec<AraJob>,
    stats: KeyframeStats,
}

impl KeyframeWriter {
    /// Writes under `dir` (`frame_<n>/`, and each job's `out/`).
    pub fn new(dir: &Path, stride: u64, selection: Option<Selection>) -> KeyframeWriter {
        KeyframeWriter {
            dir: dir.to_path_buf(),
            stride: stride.max(1),
            selection,
            first_tick: None,
            limit: None,
            undistort: None,
            jobs: Vec::new(),
            stats: KeyframeStats::default(),
        }
    }

    /// Takes only the first `n` framesets of the trial (the rest are counted, not used).
    pub fn limit(mut self, n: Option<u64>) -> KeyframeWriter {
        self.limit = n;
        self
    }

    /// Undistorts the images with these tables before writing them.
    pub fn undistort(mut self, u: Option<undistort::ImageUndistorter>) -> KeyframeWriter {
        self.undistort = u;
        self
    }

    /// Cameras whose images were written raw although undistortion was asked for.
    pub fn raw_cameras(&self) -> Vec<String> {
        self.undistort.as_ref().map(|u| u.raw_cameras()).unwrap_or_default()
    }

    /// Handles one frameset: its tick time (CLOCK_MONOTONIC ns) and the
    /// present cameras' JPEGs, in rig order (`None`: the camera is missing or
    /// its image did not arrive).
    pub fn frameset(&mut self, tick_mono_ns: u64, images: &[(&str, Option<&[u8]>)]) -> Result<(), StageError> {
        let index = self.stats.framesets;
        self.stats.framesets += 1;
        let first = *self.first_tick.get_or_insert(tick_mono_ns);
        if self.limit.is_some_and(|n| index >= n) {
            self.stats.beyond_limit += 1;
            return Ok(());
        }
        if !index.is_multiple_of(self.stride) {
            return Ok(());
        }
        let t_s = tick_mono_ns.saturating_sub(first) as f64 * 1e-9;
        self.stats.missing_images += images.iter().filter(|(_, j)| j.is_none()).count() as u64;
        let present: Vec<(&str, &[u8])> = images.iter().filter_map(|(c, j)| j.map(|j| (*c, j))).collect();
        let names: Vec<&str> = present.iter().map(|(c, _)| *c).collect();
        let chosen = match &self.selection {
            Some(s) => s.camera_for(t_s, &names),
            None if present.is_empty() => None,
            None => Some(0),
        };
        let Some(chosen) = chosen else {
            self.stats.empty += 1;
            return Ok(());
        };
        let frame_dir = self.dir.join(format!("frame_{index:06}"));
        std::fs::create_dir_all(&frame_dir).map_err(|source| StageError::Io { source, path: frame_dir.clone() })?;
        let mut order: Vec<usize> = (0..present.len()).collect();
        order.swap(0, chosen);
        order[1..].sort_unstable();
        let mut paths = Vec::with_capacity(present.len());
        for i in order {
            let (camera, jpeg) = present[i];
            let p = frame_dir.join(format!("{camera}.jpg"));
            let fixed = match &mut self.undistort {
                Some(u) => u.apply(camera, jpeg)?,
                None => None,
            };
            let bytes = fixed.as_deref().unwrap_or(jpeg);
            gaitrig_exec::write_atomic(&p, bytes).map_err(|source| StageError::Io { source, path: p.clone() })?;
            paths.push(p);
        }
        self.jobs.push(AraJob { frame: index, t: t_s, images: paths, out: frame_dir.join("out") });
        self.stats.keyframes += 1;
        Ok(())
    }

    /// The jobs and counters.
    pub fn finish(self) -> (Vec<AraJob>, KeyframeStats) {
        (self.jobs, self.stats)
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn keyframes_follow_the_stride_and_put_the_chosen_camera_first() {
        let dir = tempfile::tempdir().unwrap();
        let sel = Selection { keyframe_cameras: vec!["b".into(), "a".into()], cycle_s: 4.0 / 60.0 };
        let mut w = KeyframeWriter::new(dir.path(), 2, Some(sel));
        for k in 0..8u64 {
            let t = 1_000_000_000 + k * 16_666_667;
            w.frameset(t, &[("a", Some(b"A".as_slice())), ("b", Some(b"B".as_slice())), ("c", None)]).unwrap();
        }
        let (jobs, stats) = w.finish();
        assert_eq!(stats.framesets, 8);
        assert_eq!(stats.keyframes, 4);
        assert_eq!(stats.missing_images, 4);
        assert_eq!(jobs.iter().map(|j| j.frame).collect::<Vec<_>>(), vec![0, 2, 4, 6]);
        // Frames 0 and 4 are in the first half of the 4-frame cycle (camera b), 2 and 6 in the second (a).
        let first: Vec<String> =
            jobs.iter().map(|j| j.images[0].file_name().unwrap().to_string_lossy().into_owned()).collect();
        assert_eq!(first, vec!["b.jpg", "a.jpg", "b.jpg", "a.jpg"]);
        assert_eq!(std::fs::read(&jobs[0].images[0]).unwrap(), b"B");
        assert!((jobs[1].t - 2.0 * 16_666_667e-9).abs() < 1e-12);
    }

    #[test]
    fn an_empty_frameset_is_counted_not_a_job() {
        let dir = tempfile::tempdir().unwrap();
        let mut w = KeyframeWriter::new(dir.path(), 1, None);
        w.frameset(5, &[("a", None)]).unwrap();
        let (jobs, stats) = w.finish();
        assert!(jobs.is_empty());
        assert_eq!(stats.empty, 1);
    }

    #[test]
    fn a_selection_without_assignment_names_the_field_and_file() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("sel.json");
        std::fs::write(&p, r#"{"min_set": []}"#).unwrap();
        let e = Selection::read(&p, 1.0).unwrap_err().to_string();
        assert!(e.contains("assignment") && e.ends_with("sel.json"), "{e}");
    }

    proptest! {
        #[test]
        fn the_chosen_camera_is_present_and_the_assigned_one_when_it_can_be(
            t in -10.0f64..10.0, n in 1usize..31, mask in 1u8..=255u8,
        ) {
            let names = ["c0", "c1", "c2", "c3", "c4", "c5", "c6", "c7"];
            let sel = Selection {
                keyframe_cameras: (0..n).map(|k| names[k % 8].to_string()).collect(),
                cycle_s: 1.1,
            };
            let present: Vec<&str> = names.iter().enumerate().filter(|(i, _)| mask & (1 << i) != 0).map(|(_, c)| *c).collect();
            let i = sel.camera_for(t, &present).unwrap();
            prop_assert!(i < present.len());
            let k = (((t / 1.1).rem_euclid(1.0)) * n as f64).floor() as usize;
            let want = &sel.keyframe_cameras[k.min(n - 1)];
            if present.contains(&want.as_str()) {
                prop_assert_eq!(present[i], want.as_str());
            }
        }
    }
}
