//! 2D human pose in camera images: the skeletons detectors speak
//! ([`skeleton`]), and the people a detector found in one image
//! ([`Detections`]).
//!
//! Coordinates are pixels of the image as the camera delivered it (distorted,
//! not undistorted), in OpenCV's convention: the centre of the top-left pixel
//! is (0, 0). Undistortion and triangulation are the markerless layer's job.
//!
//! Layer: above `gaitrig-core` only. It may not import the capture layer, the
//! recording, meshes, the simulation, the gait analysis or the stage.
//!
//! ```
//! use gaitrig_pose::skeleton::{Landmark, Skeleton};
//! use gaitrig_pose::{Person2d, Point2};
//! let mut p = Person2d::empty(Skeleton::Coco17);
//! let i = Skeleton::Coco17.index_of(Landmark::LKnee).unwrap();
//! p.points[i] = Point2 { x: 812.5, y: 640.0, score: 0.9 };
//! assert_eq!(p.landmark(Landmark::LKnee).map(|q| q.x), Some(812.5));
//! assert!(p.landmark(Landmark::LHeel).is_none()); // COCO-17 has no heels
//! ```

pub mod blazepose;
pub mod mask;
pub mod skeleton;

use skeleton::{Landmark, Skeleton};

/// One 2D keypoint: pixel position and the detector's confidence (0..1; 0
/// means "not detected", whatever the position says).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Point2 {
    /// Column, px.
    pub x: f64,
    /// Row, px.
    pub y: f64,
    /// Confidence, 0..1.
    pub score: f64,
}

impl Point2 {
    /// A point that was not detected.
    pub const MISSING: Point2 = Point2 { x: 0.0, y: 0.0, score: 0.0 };
}

/// One person found in one image.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Person2d {
    /// The skeleton `points` follow.
    pub skeleton: Skeleton,
    /// One point per landmark of the skeleton, in its order.
    pub points: Vec<Point2>,
    /// The detector's own metric 3D landmarks, when it gives them
    /// (BlazePose's world landmarks: metres, hip-centred, y down), one per point.
    pub world: Option<Vec<[f64; 3]>>,
}

impl Person2d {
    /// A person of `skeleton` with every point missing.
    pub fn empty(skeleton: Skeleton) -> Person2d {
        Person2d { skeleton, points: vec![Point2::MISSING; skeleton.len()], world: None }
    }

    /// The point of a landmark, if the skeleton has it and it was detected.
    pub fn landmark(&self, l: Landmark) -> Option<Point2> {
        self.skeleton.index_of(l).and_then(|i| self.points.get(i)).copied().filter(|p| p.score > 0.0)
    }
}

/// What a detector found in one camera's image of one frameset.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Detections {
    /// Camera id.
    pub camera: String,
    /// Frame (frameset) number.
    pub frame: u64,
    /// The people found (empty: nobody seen).
    pub people: Vec<Person2d>,
}
