//! The carving, extraction and smoothing on analytic scenes: spheres seen
//! through distorted lenses, with exact masks.

#![allow(clippy::unwrap_used)]

use std::collections::HashMap;

use gaitrig_core::camera::{CameraModel, CameraPose, Distortion, Intrinsics};
use gaitrig_hull::carve::{CarveConfig, HullCamera, carve, dense_field, sphere_mask};
use gaitrig_hull::image::Mask;
use gaitrig_hull::smooth::{Taubin, laplacian, taubin};
use gaitrig_hull::surface::{extract_dense, extract_with_stats};
use gaitrig_hull::{CameraInput, HullConfig, ProblemKind, reconstruct};
use gaitrig_mesh::Mesh;
use nalgebra::Point3;

fn rig(n: usize, w: u32, h: u32) -> Vec<CameraModel> {
    (0..n)
        .map(|i| CameraModel {
            intrinsics: Intrinsics::from_hfov(w, h, 70.0),
            distortion: Distortion { k1: -0.12, k2: 0.03, p1: 0.0005, p2: -0.0003, k3: 0.0 },
            pose: CameraPose::on_rig(i as f64 * 360.0 / n as f64 + 7.0, 0.3 + 0.25 * (i % 3) as f64, 2.5, 0.6),
        })
        .collect()
}

fn cameras(models: &[CameraModel], masks: &[Mask]) -> Vec<HullCamera> {
    models.iter().zip(masks).enumerate().map(|(i, (m, k))| HullCamera::new(format!("cam{i}"), *m, k)).collect()
}

fn cfg(voxel: f64) -> CarveConfig {
    CarveConfig {
        voxel_m: voxel,
        tolerance: 0,
        min_views: 2,
        min: Point3::new(-0.5, -0.5, 0.0),
        max: Point3::new(0.5, 0.5, 1.2),
        floor_z: None,
        ..CarveConfig::default()
    }
}

/// Edges used by other than exactly two triangles.
fn open_edges(m: &Mesh) -> usize {
    let mut count: HashMap<(u32, u32), usize> = HashMap::new();
    for t in &m.triangles {
        for (a, b) in [(t[0], t[1]), (t[1], t[2]), (t[2], t[0])] {
            *count.entry((a.min(b), a.max(b))).or_default() += 1;
        }
    }
    count.values().filter(|&&c| c != 2).count()
}

fn volume(m: &Mesh) -> f64 {
    m.triangles
        .iter()
        .map(|t| {
            let [a, b, c] = t.map(|i| m.vertices[i as usize].coords);
            a.dot(&b.cross(&c)) / 6.0
        })
        .sum()
}

fn sorted_points(m: &Mesh) -> Vec<[i64; 3]> {
    let mut v: Vec<[i64; 3]> = m
        .vertices
        .iter()
        .map(|p| [(p.x * 1e5).round() as i64, (p.y * 1e5).round() as i64, (p.z * 1e5).round() as i64])
        .collect();
    v.sort_unstable();
    v
}

/// Coarse to fine gives the dense grid's mesh: the same vertices (to 10 µm;
/// the dense path runs in f32 grid units) and the same number of triangles,
/// closed, outward, with no missing quad.
#[test]
fn coarse_to_fine_equals_the_dense_grid() {
    let models = rig(6, 320, 240);
    let centre = Point3::new(0.05, -0.03, 0.6);
    let masks: Vec<Mask> = models.iter().map(|m| sphere_mask(m, &centre, 0.22)).collect();
    let cams = cameras(&models, &masks);
    for voxel in [0.02, 0.01] {
        let c = cfg(voxel);
        let field = carve(&cams, &c);
        let (sparse, stats) = extract_with_stats(&field);
        let (grid, values) = dense_field(&cams, &c);
        let dense = extract_dense(&grid, &values);
        assert_eq!(stats.missing_quads, 0);
        assert_eq!(sparse.triangles.len(), dense.triangles.len(), "voxel {voxel}");
        let (a, b) = (sorted_points(&sparse), sorted_points(&dense));
        assert_eq!(a.len(), b.len(), "voxel {voxel}");
        let far = a.iter().zip(&b).filter(|(p, q)| (0..3).any(|i| (p[i] - q[i]).abs() > 1)).count();
        assert_eq!(far, 0, "voxel {voxel}: {far} of {} vertices differ by more than 10 µm", a.len());
        assert_eq!(open_edges(&sparse), 0);
        assert!(volume(&sparse) > 0.0);
        // Far fewer field evaluations than grid points.
        let [px, py, pz] = grid.points();
        let ratio = (px * py * pz) as f64 / field.stats.field_evaluations as f64;
        eprintln!("voxel {voxel}: {} evaluations, {ratio:.1}x fewer than grid points", field.stats.field_evaluations);
        assert!(ratio > 10.0, "{ratio}");
    }
}

/// The hull of a sphere seen by 8 cameras lies outside it but for the
/// masks' pixel steps (a visual hull is never smaller than the object), and
/// is at most the 8 tangent cones' gaps larger (r (1 / cos 22.5° - 1) = 16 mm
/// around the ring, more at the poles no camera looks at).
#[test]
fn a_sphere_hull_is_close_and_not_inside() {
    let models = rig(8, 640, 480);
    let px = 2.5 / models[0].intrinsics.fx;
    let centre = Point3::new(0.0, 0.0, 0.6);
    let r = 0.2;
    let masks: Vec<Mask> = models.iter().map(|m| sphere_mask(m, &centre, r)).collect();
    let cams = cameras(&models, &masks);
    let c = cfg(0.005);
    let mut mesh = gaitrig_hull::surface::extract(&carve(&cams, &c));
    taubin(&mut mesh, &Taubin::default());
    let d: Vec<f64> = mesh.vertices.iter().map(|p| (p - centre).norm() - r).collect();
    let mean = d.iter().sum::<f64>() / d.len() as f64;
    let min = d.iter().copied().fold(f64::INFINITY, f64::min);
    let max = d.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    eprintln!("sphere hull: mean {:.2} mm, min {:.2} mm, max {:.2} mm", mean * 1e3, min * 1e3, max * 1e3);
    assert!(mean > 0.0 && mean < 0.004, "mean {mean}");
    assert!(min > -0.5 * px, "min {min} (a pixel is {px} m)");
    assert!(max < 0.02, "max {max}");
}

/// One camera's mask missing a large part: with tolerance 1 the hull keeps
/// it, with tolerance 0 it is carved away.
#[test]
fn one_bad_mask_is_tolerated() {
    let models = rig(6, 320, 240);
    let centre = Point3::new(0.0, 0.0, 0.6);
    let mut masks: Vec<Mask> = models.iter().map(|m| sphere_mask(m, &centre, 0.22)).collect();
    // Cut the left half of camera 2's silhouette.
    let bad = &mut masks[2];
    let (x0, _, x1, _) = bad.bbox().unwrap();
    for y in 0..bad.height {
        for x in x0..(x0 + x1) / 2 {
            bad.set(x, y, false);
        }
    }
    let cams = cameras(&models, &masks);
    let vol = |k: usize| {
        let c = CarveConfig { tolerance: k, min_views: 3, ..cfg(0.01) };
        volume(&gaitrig_hull::surface::extract(&carve(&cams, &c)))
    };
    let truth = 4.0 / 3.0 * std::f64::consts::PI * 0.22f64.powi(3);
    let (v0, v1) = (vol(0), vol(1));
    eprintln!("volume k=0 {:.4}, k=1 {:.4}, sphere {:.4} m³", v0, v1, truth);
    assert!(v0 < 0.8 * truth, "{v0}");
    assert!(v1 > 0.98 * truth && v1 < 1.2 * truth, "{v1}");
}

/// Taubin smoothing does not shrink a noisy sphere; Laplacian smoothing does.
#[test]
fn taubin_keeps_the_size_laplacian_shrinks() {
    let models = rig(8, 320, 240);
    let centre = Point3::new(0.0, 0.0, 0.6);
    let masks: Vec<Mask> = models.iter().map(|m| sphere_mask(m, &centre, 0.2)).collect();
    let mesh = gaitrig_hull::surface::extract(&carve(&cameras(&models, &masks), &cfg(0.01)));
    let mean_r = |m: &Mesh| m.vertices.iter().map(|p| (p - centre).norm()).sum::<f64>() / m.vertices.len() as f64;
    let r0 = mean_r(&mesh);
    let mut t = mesh.clone();
    taubin(&mut t, &Taubin { iterations: 20, ..Taubin::default() });
    let mut l = mesh.clone();
    laplacian(&mut l, 0.5, 40);
    eprintln!("mean radius: raw {r0:.5}, Taubin {:.5}, Laplacian {:.5}", mean_r(&t), mean_r(&l));
    assert!((mean_r(&t) - r0).abs() < 0.0015);
    assert!(r0 - mean_r(&l) > 0.003);
}

/// A sphere resting on the floor: the hull stops at z = 0 and has a flat
/// bottom there; smoothing keeps every vertex above the floor.
#[test]
fn the_floor_closes_the_hull() {
    let models = rig(6, 320, 240);
    let centre = Point3::new(0.0, 0.0, 0.15);
    let masks: Vec<Mask> = models.iter().map(|m| sphere_mask(m, &centre, 0.2)).collect();
    let inputs: Vec<CameraInput> =
        models.iter().zip(&masks).map(|(m, k)| CameraInput { id: "c", model: Some(*m), mask: Some(k) }).collect();
    let c = HullConfig {
        carve: CarveConfig { voxel_m: 0.01, tolerance: 0, floor_z: Some(0.0), ..cfg(0.01) },
        ..HullConfig::default()
    };
    let hull = reconstruct(0, &inputs, &c).unwrap();
    let zmin = hull.mesh.vertices.iter().map(|p| p.z).fold(f64::INFINITY, f64::min);
    assert!((0.0..0.002).contains(&zmin), "{zmin}");
    assert_eq!(open_edges(&hull.mesh), 0);
    // The floor disc: radius sqrt(0.2² - 0.15²) = 0.132 m; the hull's is a little larger.
    let disc: Vec<&Point3<f64>> = hull.mesh.vertices.iter().filter(|p| p.z < 0.001).collect();
    let rmax = disc.iter().map(|p| (p.x.powi(2) + p.y.powi(2)).sqrt()).fold(0.0, f64::max);
    assert!(rmax > 0.12 && rmax < 0.17, "{rmax}");
}

/// Bad input: a camera without extrinsics, one without an image, one with an
/// empty mask, one whose image is cut off; each is named with the frameset,
/// and the hull comes from the rest. Too few left is an error naming them.
#[test]
fn bad_cameras_are_named_and_left_out() {
    let models = rig(7, 320, 240);
    let centre = Point3::new(0.0, 0.0, 0.6);
    let masks: Vec<Mask> = models.iter().map(|m| sphere_mask(m, &centre, 0.22)).collect();
    let empty = Mask::new(320, 240);
    // Camera 4 with its principal point moved: the sphere's lower part is below the image.
    let mut low = models[4];
    low.intrinsics.cy += 110.0;
    let cut = sphere_mask(&low, &centre, 0.22);
    let ids = ["c0", "c1", "c2", "c3", "c4", "c5", "c6"];
    let mut inputs: Vec<CameraInput> =
        (0..7).map(|i| CameraInput { id: ids[i], model: Some(models[i]), mask: Some(&masks[i]) }).collect();
    inputs[1].model = None;
    inputs[2].mask = None;
    inputs[3].mask = Some(&empty);
    let c = HullConfig { carve: CarveConfig { voxel_m: 0.01, ..cfg(0.01) }, ..HullConfig::default() };
    let hull = reconstruct(42, &inputs, &c).unwrap();
    assert_eq!(hull.cameras, vec!["c0", "c4", "c5", "c6"]);
    let text: Vec<String> = hull.problems.iter().map(|p| p.to_string()).collect();
    assert_eq!(text.len(), 3, "{text:?}");
    assert!(text[0].starts_with("frameset 42, camera c1: no extrinsics"), "{text:?}");
    assert!(text[1].starts_with("frameset 42, camera c2: no image"), "{text:?}");
    assert!(text[2].starts_with("frameset 42, camera c3: empty silhouette"), "{text:?}");
    assert!(!hull.mesh.triangles.is_empty());
    // Partly out of view.
    inputs[4].mask = Some(&cut);
    inputs[4].model = Some(low);
    let hull = reconstruct(43, &inputs, &c).unwrap();
    let p = hull.problems.iter().find(|p| p.camera == "c4").unwrap();
    assert!(matches!(p.kind, ProblemKind::CutOff { edges } if edges[3] > 0), "{p}");
    assert!(p.to_string().contains("bottom"), "{p}");
    assert_eq!(hull.cameras.len(), 4);
    // Too few.
    for i in [0, 4, 5] {
        inputs[i].mask = None;
    }
    let e = reconstruct(44, &inputs, &c).unwrap_err().to_string();
    assert!(e.starts_with("frameset 44: 1 usable cameras (c6), at least 2 are needed"), "{e}");
    assert!(e.contains("camera c1: no extrinsics"), "{e}");
}
