//! Where does a Poisson reconstruction of the actor err? A debugging aid for
//! `bench_repair`'s Poisson line (not a benchmark): reconstructs the same
//! input (the actor's vertices and mesh normals at keyframe 7) with ours and
//! with Open3D, and breaks the C2C HF of each mesh's vertices to the true
//! surface down by body part (the part of the nearest true vertex).
//!
//! `cargo run --release --example debug_poisson -- [--depth 8] [--screening S]
//! [--band B] [--dense D] [--trim-cells T] [--no-trim] [--ply DIR]`
//!
//! Open3D's mesh (trimmed at the 1 % density quantile, as in the bench) is
//! cached in the temporary directory per depth. With `--ply DIR` both meshes
//! are written with their per-vertex error (mm) in the red channel.

#![allow(clippy::unwrap_used, clippy::print_stdout)]

use gaitrig::mesh::Mesh;
use gaitrig::mesh::icp::Cloud;
use gaitrig::mesh::io::read_mesh;
use gaitrig::mesh::metric::{C2cOptions, Reference, c2c_distances, sample_surface, stats};
use gaitrig::mesh::poisson::{PoissonOptions, is_watertight, reconstruct};
use gaitrig::sim::actor::{Actor, ActorParams};
use std::collections::BTreeMap;
use std::io::Write;
use std::path::Path;

mod common;
use common::write_f64;
use std::time::Instant;

const SCRIPT: &str = r#"
import sys, numpy as np, open3d as o3d
d, depth, out = sys.argv[1], int(sys.argv[2]), sys.argv[3]
p = np.fromfile(d + "/p.f64", dtype="<f8").reshape(-1, 3)
n = np.fromfile(d + "/n.f64", dtype="<f8").reshape(-1, 3)
pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(p))
pc.normals = o3d.utility.Vector3dVector(n)
mesh, dens = o3d.geometry.TriangleMesh.create_from_point_cloud_poisson(pc, depth=depth)
dens = np.asarray(dens)
mesh.remove_vertices_by_mask(dens < np.quantile(dens, 0.01))
o3d.io.write_triangle_mesh(out, mesh)
"#;

/// Points, mean and p95 (mm), share of the summed error.
type Row = (usize, f64, f64, f64);

fn write_err_ply(path: &Path, m: &Mesh, err_mm: &[f64]) {
    let mut w = std::io::BufWriter::new(std::fs::File::create(path).unwrap());
    writeln!(
        w,
        "ply\nformat ascii 1.0\nelement vertex {}\nproperty float x\nproperty float y\nproperty float z\nproperty float err_mm\nelement face {}\nproperty list uchar int vertex_indices\nend_header",
        m.vertices.len(),
        m.triangles.len()
    )
    .unwrap();
    for (v, e) in m.vertices.iter().zip(err_mm) {
        writeln!(w, "{} {} {} {}", v.x, v.y, v.z, e).unwrap();
    }
    for t in &m.triangles {
        writeln!(w, "3 {} {} {}", t[0], t[1], t[2]).unwrap();
    }
}

fn main() {
    tracing_subscriber::fmt()
        .with_env_filter(tracing_subscriber::EnvFilter::from_default_env())
        .with_writer(std::io::stderr)
        .init();
    let args: Vec<String> = std::env::args().collect();
    let arg = |k: &str| args.iter().position(|a| a == k).and_then(|i| args.get(i + 1)).cloned();
    let flag = |k: &str| args.iter().any(|a| a == k);
    let depth: usize = arg("--depth").and_then(|s| s.parse().ok()).unwrap_or(8);
    let mut opt = PoissonOptions { depth, ..PoissonOptions::default() };
    if let Some(s) = arg("--screening").and_then(|s| s.parse().ok()) {
        opt.screening = s;
    }
    if let Some(s) = arg("--band").and_then(|s| s.parse().ok()) {
        opt.band_cells = s;
    }
    if let Some(s) = arg("--dense").and_then(|s| s.parse().ok()) {
        opt.dense_depth = s;
    }
    if let Some(s) = arg("--trim-cells").and_then(|s| s.parse().ok()) {
        opt.trim_radius_cells = s;
    }
    if flag("--no-trim") {
        opt.trim = false;
    }
    let a = Actor::new(ActorParams::default()).unwrap();
    let t = a.keyframe_times()[6];
    let am = a.mesh_at(t);
    let gt = &am.mesh;
    let pn = gt.vertex_normals();

    let t0 = Instant::now();
    let ours = reconstruct(&gt.vertices, &pn, &opt).unwrap();
    let secs = t0.elapsed().as_secs_f64();

    let tmp = std::env::temp_dir().join("debug_poisson");
    std::fs::create_dir_all(&tmp).unwrap();
    let o3d_path = tmp.join(format!("o3d_d{depth}.ply"));
    if !o3d_path.exists() {
        write_f64(&tmp.join("p.f64"), gt.vertices.iter().map(|p| [p.x, p.y, p.z])).unwrap();
        write_f64(&tmp.join("n.f64"), pn.iter().map(|p| [p.x, p.y, p.z])).unwrap();
        std::fs::write(tmp.join("o3d.py"), SCRIPT).unwrap();
        let st = std::process::Command::new("python3")
            .arg(tmp.join("o3d.py"))
            .arg(&tmp)
            .arg(depth.to_string())
            .arg(&o3d_path)
            .status();
        println!("open3d: {st:?}");
    }
    let o3d = read_mesh(&o3d_path).ok();

    let truth = sample_surface(gt, 400_000, 3);
    let reference = Reference::new(&truth).unwrap();
    let cloud = Cloud::new(&gt.vertices);
    println!(
        "depth {depth} {opt:?}: ours {secs:.2} s, {} verts, watertight {}; open3d {} verts",
        ours.vertices.len(),
        is_watertight(&ours),
        o3d.as_ref().map_or(0, |m| m.vertices.len())
    );
    let mut table: BTreeMap<String, [Option<Row>; 2]> = BTreeMap::new();
    for (which, m) in [Some(&ours), o3d.as_ref()].into_iter().enumerate() {
        let Some(m) = m else { continue };
        let d = c2c_distances(&m.vertices, &reference, &C2cOptions::default()).unwrap();
        let all = stats(&d);
        let mut by: BTreeMap<String, Vec<f64>> = BTreeMap::new();
        for (v, &e) in m.vertices.iter().zip(&d) {
            let (j, _) = cloud.nearest(v);
            by.entry(am.parts[j].label()).or_default().push(e);
        }
        by.insert("ALL".into(), d.clone());
        let total: f64 = d.iter().sum();
        for (k, v) in by {
            let s = stats(&v);
            let share = v.iter().sum::<f64>() / total;
            table.entry(k).or_insert([None, None])[which] = Some((s.points, s.mean_mm, s.p95_mm, share));
        }
        let surf = sample_surface(m, 300_000, 11);
        let ds = stats(&c2c_distances(&surf, &reference, &C2cOptions::default()).unwrap());
        println!(
            "{}: vertices mean {:.3} p95 {:.2} mm; area-uniform samples mean {:.3} p95 {:.2} mm; area {:.4} m2",
            if which == 0 { "ours" } else { "open3d" },
            all.mean_mm,
            all.p95_mm,
            ds.mean_mm,
            ds.p95_mm,
            m.area()
        );
        if let Some(dir) = arg("--ply") {
            if which == 0 {
                gaitrig::mesh::io::write_ply(&Path::new(&dir).join("gt.ply"), gt).unwrap();
                let labels: Vec<String> = am.parts.iter().map(|p| p.label()).collect();
                std::fs::write(Path::new(&dir).join("gt_parts.txt"), labels.join("\n")).unwrap();
            }
            let mm: Vec<f64> = d.iter().map(|x| x * 1e3).collect();
            let name = if which == 0 { "ours.ply" } else { "o3d.ply" };
            write_err_ply(&Path::new(&dir).join(name), m, &mm);
        }
    }
    println!(
        "{:14} {:>7} {:>7} {:>7} {:>6} | {:>7} {:>7} {:>7} {:>6}",
        "part", "n", "mean", "p95", "share", "n", "mean", "p95", "share"
    );
    for (k, [o, b]) in &table {
        let f = |x: &Option<Row>| {
            x.map_or(format!("{:>31}", "-"), |(n, m, p, s)| format!("{n:7} {m:7.3} {p:7.2} {:5.1}%", s * 100.0))
        };
        println!("{k:14} {} | {}", f(o), f(b));
    }
}
