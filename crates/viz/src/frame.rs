//! From the floor frame to glTF's frame, and camera poses in both.
//!
//! The floor frame (the world of [`gaitrig_core::camera`]) is z up, floor
//! z = 0, x the walking direction, y the subject's left, metres. glTF is y up,
//! metres, right-handed. [`to_gltf`] maps a point `(x, y, z)` to `(x, z, -y)`:
//! the rotation `C` below, a proper rotation (det +1), so triangle winding and
//! handedness are kept. Blender's and three.js's glTF importers undo it
//! (Blender shows the floor frame again, z up).
//!
//! ```text
//!     | 1 0  0 |
//! C = | 0 0  1 |      p_gltf = C p_floor,   R_gltf = C R_floor Cᵀ (a rotation of both sides)
//!     | 0 -1 0 |
//! ```
//!
//! A glTF camera looks down its node's local -z with +y up; an OpenCV camera
//! looks down +z with +y down. A calibrated pose is world-to-camera
//! (`X_cam = R X_world + t`), so the camera node's rotation is
//! `C Rᵀ diag(1, -1, -1)` (only the world side changes basis; the camera's own
//! axes are fixed by the glTF spec) and its translation `C c` with the camera
//! centre `c = -Rᵀ t` ([`gltf_camera_node`]).
//!
//! ```
//! use gaitrig_core::camera::CameraPose;
//! use gaitrig_viz::frame::{gltf_camera_node, to_gltf};
//! use nalgebra::{Point3, Vector3};
//! assert_eq!(to_gltf(&Point3::new(1.0, 2.0, 3.0)), [1.0, 3.0, -2.0]);
//! // A camera 2.5 m in front of the subject, at 1 m, looking back at it (along -x).
//! let pose = CameraPose::on_rig(0.0, 1.0, 2.5, 1.0);
//! let (t, q) = gltf_camera_node(&pose);
//! assert!((Vector3::from(t) - Vector3::new(2.5, 1.0, 0.0)).norm() < 1e-12);
//! // The glTF camera's view direction (local -z) is -x in both frames.
//! let view = q * -Vector3::z();
//! assert!((view - Vector3::new(-1.0, 0.0, 0.0)).norm() < 1e-12);
//! ```

use gaitrig_core::camera::CameraPose;
use nalgebra::{Matrix3, Point3, Rotation3, UnitQuaternion, Vector3};

/// The basis change from the floor frame (z up) to glTF's (y up).
pub fn basis() -> Rotation3<f64> {
    Rotation3::from_matrix_unchecked(Matrix3::new(1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, -1.0, 0.0))
}

/// A floor-frame point in glTF coordinates.
pub fn to_gltf(p: &Point3<f64>) -> [f64; 3] {
    [p.x, p.z, -p.y]
}

/// A floor-frame direction in glTF coordinates.
pub fn vec_to_gltf(v: &Vector3<f64>) -> [f64; 3] {
    [v.x, v.z, -v.y]
}

/// A glTF point back in the floor frame (the inverse of [`to_gltf`]).
pub fn from_gltf(p: [f64; 3]) -> Point3<f64> {
    Point3::new(p[0], -p[2], p[1])
}

/// The world-from-camera rotation of a calibrated pose, with OpenCV's camera
/// axes (x right, y down, z forward) in the floor frame.
pub fn camera_to_world(pose: &CameraPose) -> Rotation3<f64> {
    pose.rotation.inverse()
}

/// The glTF camera node of a calibrated pose: translation (glTF
/// coordinates) and rotation (see the module docs).
pub fn gltf_camera_node(pose: &CameraPose) -> ([f64; 3], UnitQuaternion<f64>) {
    let flip = Rotation3::from_matrix_unchecked(Matrix3::from_diagonal(&Vector3::new(1.0, -1.0, -1.0)));
    let r = basis() * camera_to_world(pose) * flip;
    (to_gltf(&pose.center()), UnitQuaternion::from_rotation_matrix(&r))
}

/// The rotation taking glTF's +y to the unit direction `d` (glTF
/// coordinates): the pose of a unit cylinder along +y drawn along `d`.
pub fn rotation_y_to(d: &Vector3<f64>) -> UnitQuaternion<f64> {
    let y = Vector3::y();
    match UnitQuaternion::rotation_between(&y, d) {
        Some(q) => q,
        // Antiparallel: half a turn about x.
        None => UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI),
    }
}

/// `q` or `-q`, whichever is nearer `prev`: consecutive animation samples in
/// one hemisphere, so that interpolation takes the short way.
pub fn continuous(prev: Option<&UnitQuaternion<f64>>, q: UnitQuaternion<f64>) -> UnitQuaternion<f64> {
    match prev {
        Some(p) if p.coords.dot(&q.coords) < 0.0 => UnitQuaternion::new_unchecked(-q.into_inner()),
        _ => q,
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn the_basis_is_a_proper_rotation_and_the_inverse_undoes_it() {
        let c = basis();
        assert!((c.matrix().determinant() - 1.0).abs() < 1e-15);
        let p = Point3::new(0.3, -1.2, 0.9);
        let g = to_gltf(&p);
        assert_eq!(from_gltf(g), p);
        let m = c * p;
        assert!((Vector3::from(g) - m.coords).norm() < 1e-15);
    }

    proptest! {
        /// A world point in front of the camera is in front of the glTF
        /// camera (local -z) with the same image-right (local +x) and
        /// image-up (local +y = -OpenCV y).
        #[test]
        fn the_gltf_camera_sees_what_the_calibrated_camera_sees(
            angle in 0.0f64..360.0, height in 0.1f64..2.5, radius in 1.0f64..4.0, aim in 0.2f64..1.5,
            px in -0.5f64..0.5, py in -0.5f64..0.5, pz in 0.0f64..1.8,
        ) {
            let pose = CameraPose::on_rig(angle, height, radius, aim);
            let p = Point3::new(px, py, pz);
            let cv = pose.to_camera(&p);
            let (t, q) = gltf_camera_node(&pose);
            let local = q.inverse() * (Vector3::from(to_gltf(&p)) - Vector3::from(t));
            prop_assert!((local.x - cv.x).abs() < 1e-9);
            prop_assert!((local.y + cv.y).abs() < 1e-9);
            prop_assert!((local.z + cv.z).abs() < 1e-9);
        }

        #[test]
        fn rotation_y_to_points_y_along_the_direction(x in -1.0f64..1.0, y in -1.0f64..1.0, z in -1.0f64..1.0) {
            let d = Vector3::new(x, y, z);
            prop_assume!(d.norm() > 1e-3);
            let d = d.normalize();
            let q = rotation_y_to(&d);
            prop_assert!((q * Vector3::y() - d).norm() < 1e-9);
        }
    }

    #[test]
    fn antiparallel_and_hemisphere() {
        let q = rotation_y_to(&-Vector3::y());
        assert!((q * Vector3::y() + Vector3::y()).norm() < 1e-12);
        let a = UnitQuaternion::from_euler_angles(0.1, 0.2, 0.3);
        let b = UnitQuaternion::new_unchecked(-a.into_inner());
        let c = continuous(Some(&a), b);
        assert!(a.coords.dot(&c.coords) > 0.0);
        assert_eq!(continuous(None, b), b);
    }
}
