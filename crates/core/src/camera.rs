//! The camera model: OpenCV's pinhole with Brown-Conrady distortion
//! (K, k1 k2 p1 p2 k3), and camera poses on the rig.
//!
//! Conventions. World frame: z up, floor z = 0, x the walking direction, metres;
//! the subject walks at the origin. Camera frame as in OpenCV: x right, y down,
//! z forward. A [`CameraPose`] holds the world-to-camera rotation and
//! translation (`X_cam = R X_world + t`). Rig positions are given as an angle
//! around the subject (0 deg = in front, on +x; 90 deg = the subject's left,
//! on +y), a height and a radius; the camera looks at the subject's axis at an
//! aim height.
//!
//! ```
//! use gaitrig_core::camera::{CameraModel, CameraPose, Distortion, Intrinsics};
//! use nalgebra::Point3;
//! let k = Intrinsics { width: 1920, height: 1080, fx: 1100.0, fy: 1100.0, cx: 959.5, cy: 539.5 };
//! let pose = CameraPose::on_rig(90.0, 1.0, 2.5, 1.0);
//! let cam = CameraModel { intrinsics: k, distortion: Distortion::default(), pose };
//! // The aim point projects onto the principal point.
//! let (u, v) = cam.project(&Point3::new(0.0, 0.0, 1.0)).unwrap();
//! assert!((u - 959.5).abs() < 1e-9 && (v - 539.5).abs() < 1e-9);
//! ```

use nalgebra::{Matrix3, Point3, Rotation3, Vector3};
use serde::{Deserialize, Serialize};

/// Pinhole intrinsics for one image size, in pixels.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Intrinsics {
    /// Image width the intrinsics belong to.
    pub width: u32,
    /// Image height the intrinsics belong to.
    pub height: u32,
    /// Focal length in x, pixels.
    pub fx: f64,
    /// Focal length in y, pixels.
    pub fy: f64,
    /// Principal point x, pixels (OpenCV convention: pixel centres at integers).
    pub cx: f64,
    /// Principal point y, pixels.
    pub cy: f64,
}

impl Intrinsics {
    /// The 3x3 camera matrix K.
    pub fn matrix(&self) -> Matrix3<f64> {
        Matrix3::new(self.fx, 0.0, self.cx, 0.0, self.fy, self.cy, 0.0, 0.0, 1.0)
    }

    /// Intrinsics for a sensor with a given horizontal field of view, centred.
    pub fn from_hfov(width: u32, height: u32, hfov_deg: f64) -> Intrinsics {
        let fx = (width as f64 / 2.0) / (hfov_deg.to_radians() / 2.0).tan();
        Intrinsics { width, height, fx, fy: fx, cx: (width as f64 - 1.0) / 2.0, cy: (height as f64 - 1.0) / 2.0 }
    }
}

/// Brown-Conrady distortion coefficients in OpenCV's order.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct Distortion {
    /// Radial r^2 coefficient.
    pub k1: f64,
    /// Radial r^4 coefficient.
    pub k2: f64,
    /// Tangential coefficient p1.
    pub p1: f64,
    /// Tangential coefficient p2.
    pub p2: f64,
    /// Radial r^6 coefficient.
    pub k3: f64,
}

impl Distortion {
    /// Applies the distortion to normalised image coordinates.
    #[inline]
    pub fn distort(&self, x: f64, y: f64) -> (f64, f64) {
        let r2 = x * x + y * y;
        let radial = 1.0 + r2 * (self.k1 + r2 * (self.k2 + r2 * self.k3));
        let xd = x * radial + 2.0 * self.p1 * x * y + self.p2 * (r2 + 2.0 * x * x);
        let yd = y * radial + self.p1 * (r2 + 2.0 * y * y) + 2.0 * self.p2 * x * y;
        (xd, yd)
    }

    /// Inverts [`Distortion::distort`] by fixed-point iteration, as OpenCV's
    /// `undistortPoints` does; accurate to well below 1e-9 within the image of
    /// an ordinary webcam lens.
    pub fn undistort(&self, xd: f64, yd: f64) -> (f64, f64) {
        let (mut x, mut y) = (xd, yd);
        for _ in 0..40 {
            let r2 = x * x + y * y;
            let radial = 1.0 + r2 * (self.k1 + r2 * (self.k2 + r2 * self.k3));
            let dx = 2.0 * self.p1 * x * y + self.p2 * (r2 + 2.0 * x * x);
            let dy = self.p1 * (r2 + 2.0 * y * y) + 2.0 * self.p2 * x * y;
            let nx = (xd - dx) / radial;
            let ny = (yd - dy) / radial;
            let done = (nx - x).abs() < 1e-14 && (ny - y).abs() < 1e-14;
            x = nx;
            y = ny;
            if done {
                break;
            }
        }
        (x, y)
    }

    /// Coefficients as OpenCV orders them.
    pub fn as_array(&self) -> [f64; 5] {
        [self.k1, self.k2, self.p1, self.p2, self.k3]
    }
}

/// A camera's pose: world-to-camera rotation and translation.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CameraPose {
    /// Rotation world -> camera.
    pub rotation: Rotation3<f64>,
    /// Translation world -> camera.
    pub translation: Vector3<f64>,
}

impl CameraPose {
    /// A camera at `position` looking at `target`, with world z up.
    pub fn look_at(position: Point3<f64>, target: Point3<f64>) -> CameraPose {
        let forward = (target - position).normalize();
        let mut right = forward.cross(&Vector3::z());
        if right.norm() < 1e-9 {
            right = Vector3::x();
        }
        let right = right.normalize();
        let down = forward.cross(&right);
        let r = Matrix3::from_rows(&[right.transpose(), down.transpose(), forward.transpose()]);
        let rotation = Rotation3::from_matrix_unchecked(r);
        let translation = -(rotation * position.coords);
        CameraPose { rotation, translation }
    }

    /// A camera on the rig circle: `angle_deg` around the subject (0 = front,
    /// 90 = the subject's left), `height_m` above the floor, `radius_m` from the
    /// subject's axis, aimed at the axis at `aim_height_m`.
    pub fn on_rig(angle_deg: f64, height_m: f64, radius_m: f64, aim_height_m: f64) -> CameraPose {
        let a = angle_deg.to_radians();
        let position = Point3::new(radius_m * a.cos(), radius_m * a.sin(), height_m);
        CameraPose::look_at(position, Point3::new(0.0, 0.0, aim_height_m))
    }

    /// The camera centre in world coordinates.
    pub fn center(&self) -> Point3<f64> {
        Point3::from(-(self.rotation.inverse() * self.translation))
    }

    /// The viewing direction (camera +z) in world coordinates.
    pub fn forward(&self) -> Vector3<f64> {
        self.rotation.inverse() * Vector3::z()
    }

    /// Transforms a world point into the camera frame.
    #[inline]
    pub fn to_camera(&self, p: &Point3<f64>) -> Point3<f64> {
        Point3::from(self.rotation * p.coords + self.translation)
    }
}

/// A calibrated camera: intrinsics, distortion and pose.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CameraModel {
    /// Pinhole intrinsics.
    pub intrinsics: Intrinsics,
    /// Lens distortion.
    pub distortion: Distortion,
    /// World-to-camera pose.
    pub pose: CameraPose,
}

impl CameraModel {
    /// Projects a world point to distorted pixel coordinates; `None` behind
    /// the camera (closer than 1 mm to its plane).
    #[inline]
    pub fn project(&self, p: &Point3<f64>) -> Option<(f64, f64)> {
        let c = self.pose.to_camera(p);
        self.project_camera(&c)
    }

    /// Projects a point given in the camera frame.
    #[inline]
    pub fn project_camera(&self, c: &Point3<f64>) -> Option<(f64, f64)> {
        if c.z < 1e-3 {
            return None;
        }
        let (xd, yd) = self.distortion.distort(c.x / c.z, c.y / c.z);
        let k = &self.intrinsics;
        Some((k.fx * xd + k.cx, k.fy * yd + k.cy))
    }

    /// The undistorted normalised ray coordinates of a distorted pixel.
    pub fn pixel_to_normalized(&self, u: f64, v: f64) -> (f64, f64) {
        let k = &self.intrinsics;
        self.distortion.undistort((u - k.cx) / k.fx, (v - k.cy) / k.fy)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    const D: Distortion = Distortion { k1: -0.12, k2: 0.03, p1: 0.0005, p2: -0.0003, k3: 0.0 };

    proptest! {
        #[test]
        fn undistort_inverts_distort(x in -0.9f64..0.9, y in -0.5f64..0.5) {
            let (xd, yd) = D.distort(x, y);
            let (ux, uy) = D.undistort(xd, yd);
            prop_assert!((ux - x).abs() < 1e-9 && (uy - y).abs() < 1e-9);
        }
    }

    #[test]
    fn rig_pose_faces_the_axis() {
        let p = CameraPose::on_rig(90.0, 0.2, 2.5, 0.9);
        let c = p.center();
        assert!((c - Point3::new(0.0, 2.5, 0.2)).norm() < 1e-12);
        let f = p.forward();
        assert!(f.y < -0.9 && f.z > 0.0, "looks toward the axis and up: {f:?}");
        // Facing -y, the image right is world -x: the subject walks to the image left.
        let right = p.rotation.inverse() * Vector3::x();
        assert!((right - Vector3::new(-1.0, 0.0, 0.0)).norm() < 1e-12);
        assert!((p.rotation.matrix().determinant() - 1.0).abs() < 1e-12);
    }
}
