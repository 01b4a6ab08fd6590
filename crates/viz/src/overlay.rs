//! 2D keypoints per camera image, for the overlays on each camera's frames.
//!
//! Two sources ([`Keypoints2dSource`]):
//! - [`Keypoints2dSource::Projected`]: the stage's 3D keypoints projected
//!   into each calibrated camera ([`CameraModel::project`], with the lens
//!   distortion, so they sit on the recorded, distorted image). This is what
//!   a run without a 2D detector has; the overlays say so in their topic and
//!   labels.
//! - [`Keypoints2dSource::Detected`]: a 2D detector's own results, as
//!   [`gaitrig_pose::Detections`] per camera and frame (the markerless
//!   layer's output), drawn as found.
//!
//! Pixel coordinates here are OpenCV's (the centre of the top-left pixel is
//! (0, 0)); Foxglove's are half a pixel further ([`foxglove_pixel`]).
//!
//! ```
//! use gaitrig_viz::overlay::foxglove_pixel;
//! assert_eq!(foxglove_pixel(0.0, 0.0), (0.5, 0.5));
//! ```

use gaitrig_core::camera::CameraModel;
use gaitrig_gait::Trial;
use gaitrig_pose::Detections;
use gaitrig_pose::skeleton::Landmark;

use crate::cameras::ViewCamera;
use crate::glb::BONES;

/// Where the 2D keypoints of the overlays come from.
#[derive(Debug, Clone, Copy)]
pub enum Keypoints2dSource<'a> {
    /// The 3D keypoints projected into each camera.
    Projected,
    /// A detector's results.
    Detected(&'a [Detections]),
}

impl Keypoints2dSource<'_> {
    /// The name used in topics and labels: `projected` or `detected`.
    pub fn name(&self) -> &'static str {
        match self {
            Keypoints2dSource::Projected => "projected",
            Keypoints2dSource::Detected(_) => "detected",
        }
    }

    /// A sentence for people.
    pub fn describe(&self) -> &'static str {
        match self {
            Keypoints2dSource::Projected => {
                "the stage's 3D keypoints projected into the calibrated camera (not a 2D detection)"
            }
            Keypoints2dSource::Detected(_) => "the 2D detector's keypoints",
        }
    }
}

/// One person's 2D keypoints in one camera image.
#[derive(Debug, Clone, PartialEq)]
pub struct ImageKeypoints {
    /// Camera id.
    pub camera: String,
    /// Trial frame number.
    pub frame: u64,
    /// Trial time, s.
    pub t_s: f64,
    /// Named points (OpenCV pixels) and the side they belong to (`None`: the midline).
    pub points: Vec<(&'static str, Option<gaitrig_core::body::Side>, [f64; 2])>,
    /// Segments between points, as indices into `points`.
    pub segments: Vec<[usize; 2]>,
}

/// Half a pixel: OpenCV pixel coordinates to Foxglove's.
pub fn foxglove_pixel(x: f64, y: f64) -> (f64, f64) {
    (x + 0.5, y + 0.5)
}

fn inside(m: &CameraModel, (u, v): (f64, f64)) -> bool {
    let k = &m.intrinsics;
    u >= -0.5 && v >= -0.5 && u <= k.width as f64 - 0.5 && v <= k.height as f64 - 0.5
}

/// The 3D keypoints of every trial frame projected into every camera;
/// points behind a camera or outside its image are left out.
pub fn projected(trial: &Trial, cameras: &[ViewCamera]) -> Vec<ImageKeypoints> {
    let mut out = Vec::new();
    for c in cameras {
        for f in &trial.frames {
            let mut pts = Vec::new();
            let mut at = [usize::MAX; 11];
            for k in gaitrig_core::body::Keypoint::ALL {
                let Some(p) = f.kp(k) else { continue };
                let Some(uv) = c.model.project(&p).filter(|&uv| inside(&c.model, uv)) else { continue };
                at[k.index()] = pts.len();
                pts.push((k.name(), k.side(), [uv.0, uv.1]));
            }
            let segments = BONES
                .iter()
                .filter_map(|(a, b)| {
                    let (i, j) = (at[a.index()], at[b.index()]);
                    (i != usize::MAX && j != usize::MAX).then_some([i, j])
                })
                .collect();
            out.push(ImageKeypoints { camera: c.id.clone(), frame: f.frame, t_s: f.t, points: pts, segments });
        }
    }
    out
}

/// Segments a detector's landmarks are drawn with.
pub const LANDMARK_SEGMENTS: [(Landmark, Landmark); 16] = [
    (Landmark::LShoulder, Landmark::RShoulder),
    (Landmark::LShoulder, Landmark::LElbow),
    (Landmark::LElbow, Landmark::LWrist),
    (Landmark::RShoulder, Landmark::RElbow),
    (Landmark::RElbow, Landmark::RWrist),
    (Landmark::LShoulder, Landmark::LHip),
    (Landmark::RShoulder, Landmark::RHip),
    (Landmark::LHip, Landmark::RHip),
    (Landmark::LHip, Landmark::LKnee),
    (Landmark::LKnee, Landmark::LAnkle),
    (Landmark::RHip, Landmark::RKnee),
    (Landmark::RKnee, Landmark::RAnkle),
    (Landmark::LAnkle, Landmark::LHeel),
    (Landmark::LHeel, Landmark::LToe),
    (Landmark::RAnkle, Landmark::RHeel),
    (Landmark::RHeel, Landmark::RToe),
];

fn landmark_side(l: Landmark) -> Option<gaitrig_core::body::Side> {
    use gaitrig_core::body::Side;
    let n = l.name();
    if n.starts_with("l_") {
        Some(Side::Left)
    } else if n.starts_with("r_") {
        Some(Side::Right)
    } else {
        None
    }
}

/// A detector's results as overlays: per detection of a trial frame, each
/// person's detected landmarks (score > 0) and the segments between them.
pub fn detected(trial: &Trial, detections: &[Detections]) -> Vec<ImageKeypoints> {
    let mut out = Vec::new();
    for d in detections {
        let Some(f) = trial.frames.iter().find(|f| f.frame == d.frame) else { continue };
        for person in &d.people {
            let mut pts = Vec::new();
            let mut at = std::collections::BTreeMap::new();
            for l in Landmark::ALL {
                if let Some(p) = person.landmark(l) {
                    at.insert(l, pts.len());
                    pts.push((l.name(), landmark_side(l), [p.x, p.y]));
                }
            }
            let segments = LANDMARK_SEGMENTS.iter().filter_map(|(a, b)| Some([*at.get(a)?, *at.get(b)?])).collect();
            out.push(ImageKeypoints { camera: d.camera.clone(), frame: d.frame, t_s: f.t, points: pts, segments });
        }
    }
    out
}

/// The overlays of a source.
pub fn overlays(source: Keypoints2dSource<'_>, trial: &Trial, cameras: &[ViewCamera]) -> Vec<ImageKeypoints> {
    match source {
        Keypoints2dSource::Projected => projected(trial, cameras),
        Keypoints2dSource::Detected(d) => detected(trial, d),
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use crate::cameras::{LensSource, PoseSource};
    use gaitrig_core::body::Keypoint;
    use gaitrig_core::camera::{CameraPose, Distortion, Intrinsics};
    use gaitrig_gait::TrialFrame;
    use gaitrig_pose::skeleton::Skeleton;
    use gaitrig_pose::{Person2d, Point2};
    use nalgebra::Point3;

    fn trial() -> Trial {
        let mut kp = [None; 11];
        kp[Keypoint::Pelvis.index()] = Some(Point3::new(0.0, 0.0, 1.0));
        kp[Keypoint::LHip.index()] = Some(Point3::new(0.0, 0.1, 0.95));
        kp[Keypoint::LKnee.index()] = Some(Point3::new(0.0, 0.1, 0.5));
        // Far outside any image.
        kp[Keypoint::RToe.index()] = Some(Point3::new(40.0, 0.0, 0.0));
        Trial::new(60.0, vec![TrialFrame { frame: 7, t: 0.1, keypoints: kp }])
    }

    #[test]
    fn projection_keeps_what_the_camera_sees_and_its_segments() {
        let model = CameraModel {
            intrinsics: Intrinsics::from_hfov(640, 480, 60.0),
            distortion: Distortion { k1: -0.1, ..Distortion::default() },
            pose: CameraPose::on_rig(90.0, 1.0, 3.0, 1.0),
        };
        let cams = [ViewCamera { id: "c".into(), model, lens: LensSource::Synthetic, pose: PoseSource::RigNominal }];
        let o = projected(&trial(), &cams);
        assert_eq!(o.len(), 1);
        let names: Vec<&str> = o[0].points.iter().map(|p| p.0).collect();
        assert_eq!(names, ["pelvis", "l_hip", "l_knee"]);
        // pelvis-l_hip and l_hip-l_knee.
        assert_eq!(o[0].segments, vec![[0, 1], [1, 2]]);
        // The aim point is the principal point.
        let (u, v) = model.project(&Point3::new(0.0, 0.0, 1.0)).unwrap();
        assert_eq!(o[0].points[0].2, [u, v]);
        assert_eq!(o[0].frame, 7);
    }

    #[test]
    fn detections_become_overlays_on_their_frame() {
        let mut p = Person2d::empty(Skeleton::Coco17);
        for (l, x) in [(Landmark::LHip, 100.0), (Landmark::LKnee, 110.0), (Landmark::Nose, 90.0)] {
            p.points[Skeleton::Coco17.index_of(l).unwrap()] = Point2 { x, y: 50.0, score: 0.8 };
        }
        let d = [
            Detections { camera: "c".into(), frame: 7, people: vec![p] },
            Detections { camera: "c".into(), frame: 99, people: vec![] },
        ];
        let o = detected(&trial(), &d);
        assert_eq!(o.len(), 1);
        assert_eq!(o[0].points.len(), 3);
        assert_eq!(o[0].segments, vec![[1, 2]]);
        assert!((o[0].t_s - 0.1).abs() < 1e-12);
    }
}
