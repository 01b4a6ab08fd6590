//! Benchmark of mesh repair's ICP and Poisson against Open3D, on the same
//! inputs in the same run.
//!
//! `cargo run --release --example bench_repair [-- --python /usr/bin/python3 --points 50000 --depth 8]`
//!
//! - ICP: two different 50k-point samplings of the actor's surface (target
//!   with PCA normals), the source moved by 10 degrees and 3 cm; ours
//!   (point-to-point and point-to-plane) and Open3D's `registration_icp`
//!   with the same maximum correspondence distance, criteria and start.
//!   Time, fitness, final inlier RMSE and the error of the recovered motion.
//! - Poisson: the actor's vertices with their mesh normals; ours and Open3D's
//!   `create_from_point_cloud_poisson` at the same depth. Time, size,
//!   watertightness, and C2C HF (mean, p95, mm) of each mesh's vertices to a
//!   dense sampling of the true surface, scored by the same metric here.
//!
//! Inputs are written to a temporary directory as raw little-endian f64
//! arrays; a small Python script (Open3D from PyPI) reads them and writes its
//! results and mesh back. Without Open3D the Rust side still runs and the
//! baseline columns say so.

#![allow(clippy::unwrap_used, clippy::print_stdout)]

use gaitrig::mesh::Mesh;
use gaitrig::mesh::icp::{IcpMethod, IcpOptions, estimate_normals, icp};
use gaitrig::mesh::io::read_mesh;
use gaitrig::mesh::metric::{C2cOptions, c2c_hf, sample_surface};
use gaitrig::mesh::poisson::{PoissonOptions, interior_samples, is_watertight, reconstruct};
use gaitrig::sim::actor::{Actor, ActorParams};
use nalgebra::{Isometry3, Point3, Translation3, Unit, UnitQuaternion, Vector3};

mod common;
use common::write_f64;
use std::time::Instant;

const SCRIPT: &str = r#"
import json, sys, time
import numpy as np
d = sys.argv[1]
out = {}
try:
    import open3d as o3d
except Exception as e:
    json.dump({"error": "open3d not importable: %s" % e}, open(d + "/o3d.json", "w"))
    sys.exit(0)
out["version"] = o3d.__version__
cfg = json.load(open(d + "/cfg.json"))
def load(name):
    return np.fromfile(d + "/" + name, dtype="<f8").reshape(-1, 3)
src = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(load("icp_src.f64")))
tgt = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(load("icp_tgt.f64")))
tgt.normals = o3d.utility.Vector3dVector(load("icp_tgt_n.f64"))
crit = o3d.pipelines.registration.ICPConvergenceCriteria(relative_fitness=1e-6, relative_rmse=1e-6, max_iteration=cfg["iters"])
for name, est in [("point_to_point", o3d.pipelines.registration.TransformationEstimationPointToPoint()),
                  ("point_to_plane", o3d.pipelines.registration.TransformationEstimationPointToPlane())]:
    best = None
    for _ in range(cfg["repeats"]):
        t0 = time.perf_counter()
        r = o3d.pipelines.registration.registration_icp(src, tgt, cfg["max_dist"], np.eye(4), est, crit)
        s = time.perf_counter() - t0
        best = s if best is None else min(best, s)
    out[name] = {"seconds": best, "fitness": r.fitness, "rmse": r.inlier_rmse, "transform": np.asarray(r.transformation).tolist()}
for key, suffix in [("poisson", ""), ("poisson_kept", "_kept")]:
    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(load("poi_p%s.f64" % suffix)))
    pc.normals = o3d.utility.Vector3dVector(load("poi_n%s.f64" % suffix))
    t0 = time.perf_counter()
    mesh, dens = o3d.geometry.TriangleMesh.create_from_point_cloud_poisson(pc, depth=cfg["depth"])
    dens = np.asarray(dens)
    mesh.remove_vertices_by_mask(dens < np.quantile(dens, 0.01))
    s = time.perf_counter() - t0
    o3d.io.write_triangle_mesh(d + "/o3d_%s.ply" % key, mesh)
    out[key] = {"seconds": s, "vertices": len(mesh.vertices), "triangles": len(mesh.triangles),
                "watertight": bool(mesh.is_watertight())}
json.dump(out, open(d + "/o3d.json", "w"))
"#;

/// About `n` points spread by area over the mesh's triangles (centroids,
/// systematic in cumulative area) that lie on the outer surface: outside
/// every other closed part of the mesh, by the generalised winding number
/// of the whole mesh at the point moved 0.5 mm along its triangle's normal
/// (below 0.5: outside).
fn outer_surface_samples(m: &Mesh, n: usize) -> Vec<Point3<f64>> {
    use rayon::prelude::*;
    let tri = |t: &[u32; 3]| t.map(|i| m.vertices[i as usize]);
    let total = m.area();
    let step = total / n as f64;
    let mut acc = 0.0;
    let mut next = 0.5 * step;
    let mut cand = Vec::new();
    for t in &m.triangles {
        let [a, b, c] = tri(t);
        let cr = (b - a).cross(&(c - a));
        acc += 0.5 * cr.norm();
        while acc > next && cr.norm() > 0.0 {
            cand.push((Point3::from((a.coords + b.coords + c.coords) / 3.0), cr.normalize()));
            next += step;
        }
    }
    cand.par_iter()
        .filter(|(p, nrm)| {
            let q = p + nrm * 5e-4;
            let w: f64 = m
                .triangles
                .iter()
                .map(|t| {
                    let [a, b, c] = tri(t).map(|v| v - q);
                    let (la, lb, lc) = (a.norm(), b.norm(), c.norm());
                    let det = a.dot(&b.cross(&c));
                    let den = la * lb * lc + a.dot(&b) * lc + b.dot(&c) * la + c.dot(&a) * lb;
                    2.0 * det.atan2(den)
                })
                .sum::<f64>()
                / (4.0 * std::f64::consts::PI);
            w < 0.5
        })
        .map(|(p, _)| *p)
        .collect()
}

fn ratio(a: f64, b: Option<f64>) -> String {
    b.map_or("-".into(), |b| if a > 0.0 { format!("{:.2}x", b / a) } else { "-".into() })
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let arg = |k: &str| args.iter().position(|a| a == k).and_then(|i| args.get(i + 1)).cloned();
    let python = arg("--python").unwrap_or_else(|| "python3".into());
    let n: usize = arg("--points").and_then(|s| s.parse().ok()).unwrap_or(50_000);
    let depth: usize = arg("--depth").and_then(|s| s.parse().ok()).unwrap_or(8);
    let repeats = 3;
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();

    let a = Actor::new(ActorParams::default()).unwrap();
    let t = a.keyframe_times()[6];
    let gt: Mesh = a.mesh_at(t).mesh;

    // ICP inputs.
    let tgt = sample_surface(&gt, n, 1);
    let tgt_n = estimate_normals(&tgt, 20);
    let motion = Isometry3::from_parts(
        Translation3::new(0.02, -0.015, 0.015),
        UnitQuaternion::from_axis_angle(&Unit::new_normalize(Vector3::new(0.2, 0.3, 1.0)), 10f64.to_radians()),
    );
    let src: Vec<Point3<f64>> = sample_surface(&gt, n, 2).iter().map(|p| motion * p).collect();
    let truth = motion.inverse();
    let max_dist = 0.1;
    let iters = 100;
    write_f64(&d.join("icp_src.f64"), src.iter().map(|p| [p.x, p.y, p.z])).unwrap();
    write_f64(&d.join("icp_tgt.f64"), tgt.iter().map(|p| [p.x, p.y, p.z])).unwrap();
    write_f64(&d.join("icp_tgt_n.f64"), tgt_n.iter().map(|p| [p.x, p.y, p.z])).unwrap();
    // Poisson inputs: the actor's vertices and normals.
    let pn = gt.vertex_normals();
    write_f64(&d.join("poi_p.f64"), gt.vertices.iter().map(|p| [p.x, p.y, p.z])).unwrap();
    write_f64(&d.join("poi_n.f64"), pn.iter().map(|p| [p.x, p.y, p.z])).unwrap();
    // The same minus the samples our reconstruction drops as interior, so
    // that Open3D can be compared on the same kept samples too.
    let inner = interior_samples(&gt.vertices, &pn, &PoissonOptions { depth, ..PoissonOptions::default() }).unwrap();
    let kept = |v: &[[f64; 3]]| v.iter().zip(&inner).filter(|(_, i)| !**i).map(|(p, _)| *p).collect::<Vec<_>>();
    let gp: Vec<[f64; 3]> = gt.vertices.iter().map(|p| [p.x, p.y, p.z]).collect();
    let gn: Vec<[f64; 3]> = pn.iter().map(|p| [p.x, p.y, p.z]).collect();
    write_f64(&d.join("poi_p_kept.f64"), kept(&gp).into_iter()).unwrap();
    write_f64(&d.join("poi_n_kept.f64"), kept(&gn).into_iter()).unwrap();
    std::fs::write(
        d.join("cfg.json"),
        format!("{{\"max_dist\": {max_dist}, \"iters\": {iters}, \"depth\": {depth}, \"repeats\": {repeats}}}"),
    )
    .unwrap();
    std::fs::write(d.join("bench.py"), SCRIPT).unwrap();

    // Ours.
    let motion_err = |m: &Isometry3<f64>| {
        let dmax = tgt.iter().map(|p| (m * (truth.inverse() * p) - p).norm()).fold(0.0, f64::max);
        (dmax * 1e3, (m.rotation.inverse() * truth.rotation).angle().to_degrees())
    };
    let mut ours = Vec::new();
    for method in [IcpMethod::PointToPoint, IcpMethod::PointToPlane] {
        let opt = IcpOptions {
            method,
            max_correspondence_distance: max_dist,
            max_iterations: iters,
            ..IcpOptions::default()
        };
        let mut best = f64::INFINITY;
        let mut res = None;
        for _ in 0..repeats {
            let t0 = Instant::now();
            let r = icp(&src, &tgt, Some(&tgt_n), &Isometry3::identity(), &opt).unwrap();
            best = best.min(t0.elapsed().as_secs_f64());
            res = Some(r);
        }
        ours.push((method, best, res.unwrap()));
    }
    let t0 = Instant::now();
    let popt = PoissonOptions { depth, ..PoissonOptions::default() };
    let pm = reconstruct(&gt.vertices, &pn, &popt).unwrap();
    let p_secs = t0.elapsed().as_secs_f64();
    // The previous configuration, in the same run: every sample kept
    // (interior ones too), dense grids up to depth 6.
    let t0 = Instant::now();
    let prev_opt = PoissonOptions { interior_cut: 0.0, dense_depth: 6, ..popt };
    let pm_prev = reconstruct(&gt.vertices, &pn, &prev_opt).unwrap();
    let prev_secs = t0.elapsed().as_secs_f64();
    // A stronger interior cut (better on the actor, worse on the merges).
    let t0 = Instant::now();
    let pm_half = reconstruct(&gt.vertices, &pn, &PoissonOptions { interior_cut: 0.5, ..popt }).unwrap();
    let half_secs = t0.elapsed().as_secs_f64();

    // Open3D, same inputs.
    let st = std::process::Command::new(&python).arg(d.join("bench.py")).arg(d).status();
    let o3d: serde_json::Value = std::fs::read_to_string(d.join("o3d.json"))
        .ok()
        .and_then(|s| serde_json::from_str(&s).ok())
        .unwrap_or_else(|| serde_json::json!({"error": format!("{python} failed: {st:?}")}));
    if let Some(e) = o3d.get("error") {
        println!("baseline unavailable: {e}");
    }
    let truth_pts = sample_surface(&gt, 400_000, 3);
    let c2c = |m: &Mesh| c2c_hf(&m.vertices, &truth_pts, &C2cOptions::default()).unwrap();

    println!(
        "bench_repair: actor keyframe 7 ({} vertices); ICP {n} vs {n} points, motion 10 deg + 3 cm, max distance {max_dist} m, \
         {iters} iterations cap, best of {repeats}; Poisson depth {depth}; Open3D {}",
        gt.vertices.len(),
        o3d.get("version").and_then(|v| v.as_str()).unwrap_or("-")
    );
    println!(
        "{:32} {:>9} {:>9} {:>8} {:>11} {:>12} {:>10}",
        "ICP", "ours s", "O3D s", "speedup", "ours RMSE", "O3D RMSE", "fitness"
    );
    for (method, secs, r) in &ours {
        let key = match method {
            IcpMethod::PointToPoint => "point_to_point",
            IcpMethod::PointToPlane => "point_to_plane",
        };
        let b = o3d.get(key);
        let bs = b.and_then(|v| v["seconds"].as_f64());
        let br = b.and_then(|v| v["rmse"].as_f64());
        let bf = b.and_then(|v| v["fitness"].as_f64());
        let (e_mm, e_deg) = motion_err(&r.isometry());
        println!(
            "{:32} {:9.3} {:>9} {:>8} {:>8.3} mm {:>9} mm {:.4}/{}",
            format!("{key} ({} it)", r.iterations),
            secs,
            bs.map_or("-".into(), |v| format!("{v:.3}")),
            ratio(*secs, bs),
            r.inlier_rmse * 1e3,
            br.map_or("-".into(), |v| format!("{:.3}", v * 1e3)),
            r.fitness,
            bf.map_or("-".into(), |v| format!("{v:.4}")),
        );
        let bt = b.and_then(|v| v["transform"].as_array()).map(|rows| {
            let mut m = nalgebra::Matrix4::zeros();
            for (i, row) in rows.iter().enumerate() {
                for (j, x) in row.as_array().into_iter().flatten().enumerate() {
                    m[(i, j)] = x.as_f64().unwrap_or(f64::NAN);
                }
            }
            let rot = nalgebra::Rotation3::from_matrix_unchecked(m.fixed_view::<3, 3>(0, 0).into_owned());
            Isometry3::from_parts(
                Translation3::new(m[(0, 3)], m[(1, 3)], m[(2, 3)]),
                UnitQuaternion::from_rotation_matrix(&rot),
            )
        });
        println!(
            "{:32} ours {:.4} mm / {:.5} deg; O3D {}",
            "  motion error (max disp / rot)",
            e_mm,
            e_deg,
            bt.map_or("-".into(), |m| {
                let (a, b) = motion_err(&m);
                format!("{a:.4} mm / {b:.5} deg")
            })
        );
    }
    let ours_c = c2c(&pm);
    let o3d_mesh = read_mesh(&d.join("o3d_poisson.ply")).ok();
    let o3d_c = o3d_mesh.as_ref().map(c2c);
    let bp = o3d.get("poisson");
    let bs = bp.and_then(|v| v["seconds"].as_f64());
    println!(
        "{:32} {:>9} {:>9} {:>8} {:>11} {:>12} {:>10}",
        "Poisson on the actor", "ours s", "O3D s", "speedup", "ours C2C", "O3D C2C", "watertight"
    );
    println!(
        "{:32} {:9.3} {:>9} {:>8} {:>8.3} mm {:>9} mm {}/{}",
        format!(
            "depth {depth} ({} / {} verts)",
            pm.vertices.len(),
            bp.and_then(|v| v["vertices"].as_u64()).unwrap_or(0)
        ),
        p_secs,
        bs.map_or("-".into(), |v| format!("{v:.3}")),
        ratio(p_secs, bs),
        ours_c.mean_mm,
        o3d_c.map_or("-".into(), |s| format!("{:.3}", s.mean_mm)),
        is_watertight(&pm),
        bp.and_then(|v| v["watertight"].as_bool()).map_or("-".into(), |w| w.to_string()),
    );
    println!(
        "{:32} ours p95 {:.3} mm; O3D p95 {}",
        "  C2C HF to the true surface",
        ours_c.p95_mm,
        o3d_c.map_or("-".into(), |s| format!("{:.3} mm", s.p95_mm))
    );
    let prev_c = c2c(&pm_prev);
    println!(
        "{:32} {:9.3} s, C2C {:.3} mm (p95 {:.3}), watertight {}",
        "  ours before (no interior cut)",
        prev_secs,
        prev_c.mean_mm,
        prev_c.p95_mm,
        is_watertight(&pm_prev),
    );
    let half_c = c2c(&pm_half);
    println!(
        "{:32} {:9.3} s, C2C {:.3} mm (p95 {:.3}), watertight {}",
        "  ours, interior cut 0.5",
        half_secs,
        half_c.mean_mm,
        half_c.p95_mm,
        is_watertight(&pm_half),
    );
    // Like with like, independent of where each mesher puts its vertices:
    // accuracy over area-uniform samples of each surface, and completeness:
    // the distance from the true OUTER surface (samples not inside another
    // of the actor's overlapping parts, by the winding number) to each mesh.
    let outer = outer_surface_samples(&gt, 4000);
    println!(
        "{:32} {} samples of the true outer surface ({:.3} m2 of the parts' {:.3} m2)",
        "  area-uniform comparison",
        outer.len(),
        gt.area() * outer.len() as f64 / 4000.0,
        gt.area()
    );
    let o3d_kept = read_mesh(&d.join("o3d_poisson_kept.ply")).ok();
    if let Some(m) = &o3d_kept {
        let c = c2c(m);
        println!(
            "{:32} {:>9} s, C2C {:.3} mm (p95 {:.3}), {} verts ({} of {} samples, the ones ours keeps)",
            "  Open3D on ours' kept samples",
            o3d.get("poisson_kept").and_then(|v| v["seconds"].as_f64()).map_or("-".into(), |v| format!("{v:.3}")),
            c.mean_mm,
            c.p95_mm,
            m.vertices.len(),
            inner.iter().filter(|i| !**i).count(),
            inner.len()
        );
    }
    let mut rows = vec![
        ("ours", Some(&pm)),
        ("ours, interior cut 0.5", Some(&pm_half)),
        ("ours before", Some(&pm_prev)),
        ("Open3D", o3d_mesh.as_ref()),
        ("Open3D, kept samples", o3d_kept.as_ref()),
    ];
    rows.retain(|r| r.1.is_some());
    for (name, m) in rows {
        let m = m.unwrap();
        let surf = sample_surface(m, 300_000, 4);
        let acc = c2c_hf(&surf, &truth_pts, &C2cOptions::default()).unwrap();
        let comp = c2c_hf(&outer, &surf, &C2cOptions::default()).unwrap();
        println!(
            "{:32} accuracy mean {:.3} mm p95 {:.3} mm; completeness mean {:.3} mm p95 {:.3} mm; area {:.3} m2",
            format!("    {name}"),
            acc.mean_mm,
            acc.p95_mm,
            comp.mean_mm,
            comp.p95_mm,
            m.area()
        );
    }
    println!(
        "trimming: ours drops vertices farther than {} cells + the sample spacing from every sample; Open3D's vertices \
         below the 1 % density quantile are removed (remove_vertices_by_mask)",
        popt.trim_radius_cells
    );
    println!(
        "speedup = Open3D time / ours (above 1: ours is faster); C2C: mean over each mesh's vertices, lower is better"
    );
}
