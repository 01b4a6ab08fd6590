//! Footprints: the part of each foot's surface within a small height of the
//! floor, and its area.
//!
//! For each triangle of a frame's mesh that faces the floor (outward normal
//! pointing down; winding taken from the sign of the mesh's volume), the part
//! below `contact_height_m` is clipped out and its area projected on the floor
//! is summed. This is the virtual footprint of the paper's GAMA 3D add-on (a
//! Boolean of the feet with a floor slab). Each clipped piece goes to the foot
//! whose heel-toe segment is nearest its centroid, if within `foot_radius_m`;
//! so the feet are told apart on any mesh by the keypoints, however it is
//! triangulated. A foot with no vertex within `presence_radius_m` of its
//! heel-toe segment is *absent* from the mesh (`None`), unlike a foot in
//! swing (area 0).
//!
//! ```
//! use gaitrig_gait::footprint::{foot_areas, FootprintConfig};
//! use gaitrig_mesh::Mesh;
//! use gaitrig_core::body::Keypoint;
//! use nalgebra::Point3;
//! // A 0.25 x 0.1 m box (a left "foot") standing on the floor.
//! let m = gaitrig_gait::footprint::test_box(Point3::new(-0.05, 0.05, 0.0), Point3::new(0.2, 0.15, 0.06));
//! let mut kp = [None; 11];
//! kp[Keypoint::LHeel.index()] = Some(Point3::new(-0.05, 0.1, 0.0));
//! kp[Keypoint::LToe.index()] = Some(Point3::new(0.2, 0.1, 0.0));
//! kp[Keypoint::RHeel.index()] = Some(Point3::new(-0.05, -0.1, 0.3));
//! kp[Keypoint::RToe.index()] = Some(Point3::new(0.2, -0.1, 0.3));
//! let [l, r] = foot_areas(&m, &kp, &FootprintConfig::default());
//! assert!((l.unwrap() - 0.025).abs() < 1e-12);
//! assert_eq!(r, None); // no right foot in this mesh
//! ```

use nalgebra::{Point2, Point3};

use crate::Keypoints;
use gaitrig_core::body::{self, Side};
use gaitrig_mesh::Mesh;

/// Footprint parameters.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FootprintConfig {
    /// Surface within this height of the floor counts as contact (m).
    pub contact_height_m: f64,
    /// A surface piece belongs to a foot within this distance of its heel-toe segment (m).
    pub foot_radius_m: f64,
    /// The mesh has the foot when some vertex lies within this distance of the
    /// heel-toe segment (m); small, so that the shank above the ankle does not count.
    pub presence_radius_m: f64,
}

impl Default for FootprintConfig {
    fn default() -> Self {
        FootprintConfig { contact_height_m: 0.005, foot_radius_m: 0.08, presence_radius_m: 0.035 }
    }
}

/// Distance from `p` to the segment `a`-`b`.
pub fn segment_distance(p: &Point3<f64>, a: &Point3<f64>, b: &Point3<f64>) -> f64 {
    let ab = b - a;
    let l2 = ab.norm_squared();
    let w = if l2 > 0.0 { ((p - a).dot(&ab) / l2).clamp(0.0, 1.0) } else { 0.0 };
    (p - (a + ab * w)).norm()
}

/// Clips a triangle to `z <= h`; returns the polygon (0, 3 or 4 vertices).
fn clip_below(tri: [Point3<f64>; 3], h: f64) -> Vec<Point3<f64>> {
    let mut out = Vec::with_capacity(4);
    for i in 0..3 {
        let (a, b) = (tri[i], tri[(i + 1) % 3]);
        let (ia, ib) = (a.z <= h, b.z <= h);
        if ia {
            out.push(a);
        }
        if ia != ib {
            let w = (h - a.z) / (b.z - a.z);
            out.push(a + (b - a) * w);
        }
    }
    out
}

fn shoelace(poly: &[Point2<f64>]) -> f64 {
    let n = poly.len();
    let mut s = 0.0;
    for i in 0..n {
        let (a, b) = (poly[i], poly[(i + 1) % n]);
        s += a.x * b.y - b.x * a.y;
    }
    0.5 * s.abs()
}

/// One foot's footprint in one frame.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct FootContact {
    /// Contact area projected on the floor (m²).
    pub area_m2: f64,
    /// Extent of the footprint along the foot, as fractions `u` of the
    /// heel-to-toe keypoint distance (0 = heel, 1 = toe; beyond for the
    /// rounded ends); `None` without contact.
    pub u_range: Option<(f64, f64)>,
}

/// Contact areas (m²) of the left and right foot in one mesh; `None` for a
/// foot whose keypoints are missing or that the mesh does not contain.
pub fn foot_areas(mesh: &Mesh, kp: &Keypoints, cfg: &FootprintConfig) -> [Option<f64>; 2] {
    foot_contacts(mesh, kp, cfg).map(|c| c.map(|c| c.area_m2))
}

/// Footprints of the left and right foot in one mesh (see [`foot_areas`]).
pub fn foot_contacts(mesh: &Mesh, kp: &Keypoints, cfg: &FootprintConfig) -> [Option<FootContact>; 2] {
    let seg = |side: Side| Some((kp[body::heel(side).index()]?, kp[body::toe(side).index()]?));
    let segs = [seg(Side::Left), seg(Side::Right)];
    // Which feet does the mesh contain at all? (vertices, then triangle centroids
    // for coarse meshes)
    let mut present = [false; 2];
    let centroids = mesh.triangles.iter().map(|t| {
        let [a, b, c] = t.map(|i| mesh.vertices[i as usize].coords);
        Point3::from((a + b + c) / 3.0)
    });
    for v in mesh.vertices.iter().copied().chain(centroids) {
        for s in 0..2 {
            if !present[s]
                && let Some((a, b)) = segs[s]
                && segment_distance(&v, &a, &b) <= cfg.presence_radius_m
            {
                present[s] = true;
            }
        }
        if present[0] && present[1] {
            break;
        }
    }
    let mut area = [0.0; 2];
    let mut urange: [Option<(f64, f64)>; 2] = [None, None];
    for_each_contact(mesh, kp, cfg.contact_height_m, cfg.foot_radius_m, |s, poly| {
        let p2: Vec<Point2<f64>> = poly.iter().map(|p| Point2::new(p.x, p.y)).collect();
        let a = shoelace(&p2);
        if a <= 0.0 {
            return;
        }
        area[s] += a;
        if let Some((h0, t0)) = segs[s] {
            let ax = t0 - h0;
            let l2 = ax.norm_squared().max(1e-12);
            for p in poly {
                let u = (p - h0).dot(&ax) / l2;
                urange[s] = Some(match urange[s] {
                    Some((lo, hi)) => (lo.min(u), hi.max(u)),
                    None => (u, u),
                });
            }
        }
    });
    [0, 1].map(|s| (segs[s].is_some() && present[s]).then_some(FootContact { area_m2: area[s], u_range: urange[s] }))
}

/// The contact of one mesh with the floor, piece by piece: each downward
/// (outward-normal) triangle clipped to `z <= contact_height_m`, given to
/// `f` with the foot it belongs to (0 left, 1 right: the nearer heel-toe
/// segment, within `foot_radius_m` of its centroid). Triangles with a
/// non-finite vertex are skipped. This is the one contact rule: the areas of
/// [`foot_contacts`] and the drawn footprints of the 3D views add up these
/// pieces.
pub fn for_each_contact(
    mesh: &Mesh,
    kp: &Keypoints,
    contact_height_m: f64,
    foot_radius_m: f64,
    mut f: impl FnMut(usize, &[Point3<f64>]),
) {
    let seg = |side: Side| Some((kp[body::heel(side).index()]?, kp[body::toe(side).index()]?));
    let segs = [seg(Side::Left), seg(Side::Right)];
    // Orientation of the winding: outward normals when the signed volume is positive.
    let vol: f64 = mesh
        .triangles
        .iter()
        .map(|t| {
            let [a, b, c] = t.map(|i| mesh.vertices[i as usize].coords);
            a.dot(&b.cross(&c))
        })
        .filter(|v| v.is_finite())
        .sum();
    let sign = if vol < 0.0 { -1.0 } else { 1.0 };
    let h = contact_height_m;
    for t in &mesh.triangles {
        let tri = t.map(|i| mesh.vertices[i as usize]);
        // Far from the floor, or a broken (non-finite) triangle.
        if tri.iter().all(|p| p.z > h) || !tri.iter().all(|p| p.coords.iter().all(|c| c.is_finite())) {
            continue;
        }
        let nz = (tri[1] - tri[0]).cross(&(tri[2] - tri[0])).z * sign;
        if nz >= 0.0 {
            continue;
        }
        let poly = clip_below(tri, h);
        if poly.len() < 3 {
            continue;
        }
        let c = poly.iter().fold(Point3::origin(), |acc, p| acc + p.coords) / poly.len() as f64;
        let d = segs.map(|s| s.map(|(a, b)| segment_distance(&c, &a, &b)));
        let pick = match d {
            [Some(l), Some(r)] => Some(if l <= r { (0, l) } else { (1, r) }),
            [Some(l), None] => Some((0, l)),
            [None, Some(r)] => Some((1, r)),
            [None, None] => None,
        };
        if let Some((s, dist)) = pick
            && dist <= foot_radius_m
        {
            f(s, &poly);
        }
    }
}

/// A foot's full contact area: the maximum of its median-of-3 filtered curve
/// (a one-frame spike does not set it). Zero when there is no contact.
pub fn full_contact(area: &[Option<f64>]) -> f64 {
    let v: Vec<f64> = area.iter().flatten().copied().collect();
    if v.len() < 3 {
        return v.iter().copied().fold(0.0, f64::max);
    }
    v.windows(3)
        .map(|w| {
            let mut s = [w[0], w[1], w[2]];
            s.sort_by(f64::total_cmp);
            s[1]
        })
        .fold(0.0, f64::max)
}

/// An axis-aligned closed box mesh (outward winding), for examples and tests.
pub fn test_box(lo: Point3<f64>, hi: Point3<f64>) -> Mesh {
    let v: Vec<Point3<f64>> = (0..8)
        .map(|i| {
            Point3::new(
                if i & 1 == 0 { lo.x } else { hi.x },
                if i & 2 == 0 { lo.y } else { hi.y },
                if i & 4 == 0 { lo.z } else { hi.z },
            )
        })
        .collect();
    let t = vec![
        [0, 2, 1],
        [1, 2, 3], // bottom (z = lo), facing down
        [4, 5, 6],
        [5, 7, 6], // top
        [0, 1, 4],
        [1, 5, 4], // y = lo
        [2, 6, 3],
        [3, 6, 7], // y = hi
        [0, 4, 2],
        [2, 4, 6], // x = lo
        [1, 3, 5],
        [3, 7, 5], // x = hi
    ];
    Mesh { vertices: v, triangles: t, normals: None }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use gaitrig_core::body::Keypoint;
    use proptest::prelude::*;

    fn kp_for(lx: f64, ly: f64, rz: f64) -> Keypoints {
        let mut kp: Keypoints = [None; 11];
        kp[Keypoint::LHeel.index()] = Some(Point3::new(lx, ly, 0.0));
        kp[Keypoint::LToe.index()] = Some(Point3::new(lx + 0.25, ly, 0.0));
        kp[Keypoint::RHeel.index()] = Some(Point3::new(0.0, -0.1, rz));
        kp[Keypoint::RToe.index()] = Some(Point3::new(0.25, -0.1, rz));
        kp
    }

    proptest! {
        #[test]
        fn box_area_is_exact_and_winding_free(lift in 0.0f64..0.004, flip in proptest::bool::ANY) {
            let mut m = test_box(Point3::new(0.0, 0.05, lift), Point3::new(0.25, 0.15, 0.06));
            if flip {
                for t in &mut m.triangles { t.swap(1, 2); }
            }
            let kp = kp_for(0.0, 0.1, 0.0);
            let [l, r] = foot_areas(&m, &kp, &FootprintConfig::default());
            prop_assert!((l.unwrap() - 0.025).abs() < 1e-12);
            // the right foot's segment is far from the box: absent
            prop_assert_eq!(r, None);
        }

        #[test]
        fn tilted_sole_area_matches_geometry(angle_deg in 1.0f64..30.0) {
            // A thin plate 0.25 m long, rotated about its heel edge (heel rise).
            let a = angle_deg.to_radians();
            let mut m = test_box(Point3::new(0.0, 0.05, 0.0), Point3::new(0.25, 0.15, 0.01));
            for v in &mut m.vertices {
                let (x, z) = (v.x, v.z);
                v.x = x * a.cos() - z * a.sin();
                v.z = x * a.sin() + z * a.cos();
            }
            let kp = kp_for(0.0, 0.1, 0.5);
            let h = 0.005;
            let [l, _] = foot_areas(&m, &kp, &FootprintConfig { contact_height_m: h, foot_radius_m: 0.12, presence_radius_m: 0.035 });
            // sole points with x' sin a <= h: x' <= h / sin a, projected length x' cos a.
            let len = (h / a.sin()).min(0.25) * a.cos();
            // plus the heel face (x = 0), which now faces down and back.
            let heel_face = (h / a.cos()).min(0.01) * a.sin();
            let want = (len + heel_face) * 0.1;
            prop_assert!((l.unwrap() - want).abs() < 1e-9, "{} vs {}", l.unwrap(), want);
        }
    }

    #[test]
    fn foot_in_swing_is_zero_not_absent() {
        let m = test_box(Point3::new(0.0, 0.05, 0.1), Point3::new(0.25, 0.15, 0.16));
        let mut kp = kp_for(0.0, 0.1, 0.0);
        kp[Keypoint::LHeel.index()] = Some(Point3::new(0.0, 0.1, 0.1));
        kp[Keypoint::LToe.index()] = Some(Point3::new(0.25, 0.1, 0.1));
        let [l, _] = foot_areas(&m, &kp, &FootprintConfig::default());
        assert_eq!(l, Some(0.0));
    }

    #[test]
    fn non_finite_vertices_do_not_poison_the_area() {
        let mut m = test_box(Point3::new(0.0, 0.05, 0.0), Point3::new(0.25, 0.15, 0.06));
        m.vertices.push(Point3::new(f64::NAN, 0.1, 0.0));
        m.triangles.push([0, 1, 8]);
        let [l, _] = foot_areas(&m, &kp_for(0.0, 0.1, 0.0), &FootprintConfig::default());
        assert!((l.unwrap() - 0.025).abs() < 1e-12);
    }

    #[test]
    fn full_contact_ignores_a_spike() {
        let a = [Some(0.0), Some(1.0), Some(1.0), Some(5.0), Some(1.0), Some(0.0)];
        assert_eq!(full_contact(&a), 1.0);
    }
}
