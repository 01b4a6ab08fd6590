//! 2D keypoints from elsewhere: OpenPose-style JSON, the layout OpenPose,
//! RTMLib, MMPose and Pose2Sim write, one file per camera and frame:
//!
//! ```json
//! {"version": 1.3, "people": [{"person_id": [-1], "pose_keypoints_2d": [x0, y0, c0, x1, y1, c1, ...]}]}
//! ```
//!
//! `pose_keypoints_2d` holds `x, y, confidence` per landmark of the named
//! [`Skeleton`], in its order (BODY_25: 75 numbers); pixels of the image as
//! the camera delivered it, OpenCV's convention. A landmark with confidence
//! 0 (OpenPose writes `0, 0, 0`) was not detected. Other keys (`face_...`,
//! `hand_...`) are ignored.
//!
//! A camera's files sit in one directory (Pose2Sim: `pose/<camera>_json/`)
//! and are named `<anything>_<frame>_keypoints.json` (OpenPose numbers
//! frames with 12 digits); the frame number is the last group of digits of
//! the name. [`read_dir`] reads them all, and a bad file is a problem naming
//! the file (and person), the other files still read. [`to_json`] writes
//! the same layout, so our own detections can go to other tools.
//!
//! ```
//! use gaitrig_pose::openpose::{frame_number, parse, to_json};
//! use gaitrig_pose::skeleton::{Landmark, Skeleton};
//! let mut kp = vec![0.0; 17 * 3];
//! kp[13 * 3..13 * 3 + 3].copy_from_slice(&[812.5, 640.0, 0.9]); // left knee
//! let text = serde_json::json!({"version": 1.3, "people": [{"pose_keypoints_2d": kp}]}).to_string();
//! let d = parse(&text, Skeleton::Coco17, "cam1", 7, "f.json".as_ref()).unwrap();
//! assert_eq!(d.people[0].landmark(Landmark::LKnee).map(|p| p.y), Some(640.0));
//! assert!(d.people[0].landmark(Landmark::RKnee).is_none());
//! assert_eq!(parse(&to_json(&d), Skeleton::Coco17, "cam1", 7, "f.json".as_ref()).unwrap(), d);
//! assert_eq!(frame_number("trial_cam1_000000000042_keypoints.json"), Some(42));
//! ```

use std::path::{Path, PathBuf};

use crate::skeleton::Skeleton;
use crate::{Detections, Person2d, Point2};

/// Errors of OpenPose-style JSON.
#[derive(Debug, thiserror::Error)]
pub enum OpenPoseError {
    /// A file or directory cannot be read.
    #[error("cannot read {what}: {source}: {}", path.display())]
    Io {
        /// File or directory.
        what: &'static str,
        /// Why.
        source: std::io::Error,
        /// The path.
        path: PathBuf,
    },
    /// Not JSON of this layout.
    #[error("not OpenPose JSON ({source}): {}", path.display())]
    Json {
        /// The parser's error.
        source: serde_json::Error,
        /// The file.
        path: PathBuf,
    },
    /// A person's keypoints do not fit the skeleton.
    #[error("person {person}: pose_keypoints_2d has {got} numbers, {skeleton} needs {want} (x, y, confidence per landmark): {}", path.display())]
    Length {
        /// Index in `people`.
        person: usize,
        /// Numbers found.
        got: usize,
        /// Numbers needed.
        want: usize,
        /// The skeleton named.
        skeleton: Skeleton,
        /// The file.
        path: PathBuf,
    },
    /// A number is not finite, or a confidence outside 0..1.
    #[error("person {person} landmark {landmark} ({name}): {what}: {}", path.display())]
    Value {
        /// Index in `people`.
        person: usize,
        /// Landmark index.
        landmark: usize,
        /// Its name.
        name: &'static str,
        /// What is wrong.
        what: &'static str,
        /// The file.
        path: PathBuf,
    },
    /// A file name without a frame number.
    #[error("no frame number in the file name (expected <name>_<frame>_keypoints.json): {}", path.display())]
    FrameNumber {
        /// The file.
        path: PathBuf,
    },
    /// Two files for the same frame.
    #[error("frame {frame} appears twice, the first file is kept: {}", path.display())]
    Duplicate {
        /// Frame number.
        frame: u64,
        /// The second file.
        path: PathBuf,
    },
    /// No keypoint files at all.
    #[error("no *_keypoints.json files: {}", path.display())]
    Empty {
        /// The directory.
        path: PathBuf,
    },
}

#[derive(serde::Deserialize)]
struct File {
    #[serde(default)]
    people: Vec<Person>,
}

#[derive(serde::Deserialize)]
struct Person {
    #[serde(default)]
    pose_keypoints_2d: Vec<f64>,
}

/// Parses one frame's file of camera `camera`; `path` names it in errors.
pub fn parse(
    text: &str,
    skeleton: Skeleton,
    camera: &str,
    frame: u64,
    path: &Path,
) -> Result<Detections, OpenPoseError> {
    let f: File = serde_json::from_str(text).map_err(|source| OpenPoseError::Json { source, path: path.into() })?;
    let want = 3 * skeleton.len();
    let mut people = Vec::with_capacity(f.people.len());
    for (pi, p) in f.people.iter().enumerate() {
        let k = &p.pose_keypoints_2d;
        if k.is_empty() {
            continue;
        }
        if k.len() != want {
            return Err(OpenPoseError::Length { person: pi, got: k.len(), want, skeleton, path: path.into() });
        }
        let mut person = Person2d::empty(skeleton);
        for (i, c) in k.chunks_exact(3).enumerate() {
            let bad = |what| OpenPoseError::Value {
                person: pi,
                landmark: i,
                name: skeleton.names()[i],
                what,
                path: path.into(),
            };
            if c.iter().any(|v| !v.is_finite()) {
                return Err(bad("not a finite number"));
            }
            if !(0.0..=1.0 + 1e-9).contains(&c[2]) {
                return Err(bad("confidence outside 0..1"));
            }
            person.points[i] =
                if c[2] > 0.0 { Point2 { x: c[0], y: c[1], score: c[2].min(1.0) } } else { Point2::MISSING };
        }
        people.push(person);
    }
    Ok(Detections { camera: camera.to_string(), frame, people })
}

/// One frame's detections as OpenPose JSON (`version` 1.3, `person_id` -1,
/// missing landmarks as `0, 0, 0`).
pub fn to_json(d: &Detections) -> String {
    let people: Vec<serde_json::Value> = d
        .people
        .iter()
        .map(|p| {
            let kp: Vec<f64> = p
                .points
                .iter()
                .flat_map(|q| if q.score > 0.0 { [q.x, q.y, q.score] } else { [0.0, 0.0, 0.0] })
                .collect();
            serde_json::json!({ "person_id": [-1], "pose_keypoints_2d": kp })
        })
        .collect();
    serde_json::json!({ "version": 1.3, "people": people }).to_string()
}

/// The frame number of an OpenPose file name: the last group of digits.
pub fn frame_number(name: &str) -> Option<u64> {
    let stem = name.strip_suffix(".json").unwrap_or(name);
    let stem = stem.strip_suffix("_keypoints").unwrap_or(stem);
    let end = stem.rfind(|c: char| c.is_ascii_digit())? + 1;
    let start = stem[..end].rfind(|c: char| !c.is_ascii_digit()).map_or(0, |i| i + 1);
    stem[start..end].parse().ok()
}

/// What [`read_dir`] found.
#[derive(Debug)]
pub struct CameraDir {
    /// Per frame, sorted by frame number.
    pub frames: Vec<Detections>,
    /// Files that could not be used, each naming the file.
    pub problems: Vec<OpenPoseError>,
}

/// Reads every `*.json` file of one camera's directory.
pub fn read_dir(dir: &Path, skeleton: Skeleton, camera: &str) -> Result<CameraDir, OpenPoseError> {
    let entries =
        std::fs::read_dir(dir).map_err(|source| OpenPoseError::Io { what: "directory", source, path: dir.into() })?;
    let mut files: Vec<PathBuf> = entries
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|e| e.eq_ignore_ascii_case("json")))
        .collect();
    files.sort();
    if files.is_empty() {
        return Err(OpenPoseError::Empty { path: dir.into() });
    }
    let mut frames: std::collections::BTreeMap<u64, Detections> = std::collections::BTreeMap::new();
    let mut problems = Vec::new();
    for path in files {
        let name = path.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
        let Some(frame) = frame_number(&name) else {
            problems.push(OpenPoseError::FrameNumber { path });
            continue;
        };
        if frames.contains_key(&frame) {
            problems.push(OpenPoseError::Duplicate { frame, path });
            continue;
        }
        let text = match std::fs::read_to_string(&path) {
            Ok(t) => t,
            Err(source) => {
                problems.push(OpenPoseError::Io { what: "file", source, path });
                continue;
            }
        };
        match parse(&text, skeleton, camera, frame, &path) {
            Ok(d) => {
                frames.insert(frame, d);
            }
            Err(e) => problems.push(e),
        }
    }
    Ok(CameraDir { frames: frames.into_values().collect(), problems })
}

/// Writes one camera's detections as `<camera>_<frame:012>_keypoints.json`
/// files into `dir` (Pose2Sim's `pose/<camera>_json/` layout).
pub fn write_dir(dir: &Path, detections: &[Detections]) -> Result<(), OpenPoseError> {
    std::fs::create_dir_all(dir).map_err(|source| OpenPoseError::Io { what: "directory", source, path: dir.into() })?;
    for d in detections {
        let p = dir.join(format!("{}_{:012}_keypoints.json", d.camera, d.frame));
        std::fs::write(&p, to_json(d)).map_err(|source| OpenPoseError::Io { what: "file", source, path: p })?;
    }
    Ok(())
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use crate::skeleton::Landmark;

    fn person(s: Skeleton, seed: f64) -> Person2d {
        let mut p = Person2d::empty(s);
        for (i, q) in p.points.iter_mut().enumerate() {
            if i % 5 != 3 {
                *q = Point2 { x: 100.0 + i as f64 * seed, y: 50.5 * seed, score: 0.25 + (i % 4) as f64 * 0.2 };
            }
        }
        p
    }

    #[test]
    fn every_skeleton_round_trips_through_a_directory() {
        let dir = tempfile::tempdir().unwrap();
        for s in Skeleton::ALL {
            let d: Vec<Detections> = (0..3)
                .map(|f| Detections {
                    camera: "cam2".into(),
                    frame: 10 + f,
                    people: (0..f as usize).map(|k| person(s, 1.0 + k as f64)).collect(),
                })
                .collect();
            let sub = dir.path().join(s.name());
            write_dir(&sub, &d).unwrap();
            let back = read_dir(&sub, s, "cam2").unwrap();
            assert!(back.problems.is_empty(), "{:?}", back.problems);
            assert_eq!(back.frames, d, "{s}");
        }
    }

    #[test]
    fn bad_files_are_problems_naming_the_file_and_the_rest_is_read() {
        let dir = tempfile::tempdir().unwrap();
        let good = Detections { camera: "c".into(), frame: 1, people: vec![person(Skeleton::Body25, 1.0)] };
        write_dir(dir.path(), std::slice::from_ref(&good)).unwrap();
        std::fs::write(dir.path().join("c_000000000002_keypoints.json"), "{not json").unwrap();
        let short = serde_json::json!({"people": [{"pose_keypoints_2d": vec![1.0; 26 * 3]}]}).to_string();
        std::fs::write(dir.path().join("c_000000000003_keypoints.json"), short).unwrap();
        let mut nan = vec![0.0; 75];
        nan[10 * 3 + 2] = 2.0;
        std::fs::write(
            dir.path().join("c_000000000004_keypoints.json"),
            serde_json::json!({"people": [{"pose_keypoints_2d": nan}]}).to_string(),
        )
        .unwrap();
        std::fs::write(dir.path().join("notes.json"), "{}").unwrap();
        let r = read_dir(dir.path(), Skeleton::Body25, "c").unwrap();
        assert_eq!(r.frames, vec![good]);
        let msgs: Vec<String> = r.problems.iter().map(|e| e.to_string()).collect();
        assert_eq!(msgs.len(), 4, "{msgs:?}");
        assert!(msgs.iter().any(|m| m.contains("not OpenPose JSON") && m.ends_with("c_000000000002_keypoints.json")));
        assert!(msgs.iter().any(|m| m.contains("78 numbers") && m.contains("BODY_25 needs 75")));
        assert!(msgs.iter().any(|m| m.contains("landmark 10 (RKnee)") && m.contains("confidence")));
        assert!(msgs.iter().any(|m| m.contains("no frame number") && m.ends_with("notes.json")));
        assert!(matches!(read_dir(&dir.path().join("none"), Skeleton::Body25, "c"), Err(OpenPoseError::Io { .. })));
    }

    #[test]
    fn body25_landmarks_land_where_the_format_puts_them() {
        let mut kp = vec![0.0; 75];
        kp[22 * 3..22 * 3 + 3].copy_from_slice(&[10.0, 20.0, 0.5]); // RBigToe
        kp[21 * 3..21 * 3 + 3].copy_from_slice(&[30.0, 40.0, 0.6]); // LHeel
        let d = parse(
            &serde_json::json!({"people": [{"pose_keypoints_2d": kp}, {}]}).to_string(),
            Skeleton::Body25,
            "c",
            0,
            "x".as_ref(),
        )
        .unwrap();
        assert_eq!(d.people.len(), 1, "a person without keypoints is dropped");
        assert_eq!(d.people[0].landmark(Landmark::RToe).map(|p| (p.x, p.y)), Some((10.0, 20.0)));
        assert_eq!(d.people[0].landmark(Landmark::LHeel).map(|p| p.score), Some(0.6));
        assert_eq!(frame_number("000123.json"), Some(123));
        assert_eq!(frame_number("keypoints.json"), None);
    }
}
