//! Diagnostic of the merge: region scores split per leg and by zone (foot
//! side of the cut, the ALP margin ring, above), for the ALP, the RFG, the
//! cut-only surface (kept triangles, no join), Poisson before snapping, and
//! the merged mesh, on the keyframes of tests/repair.rs.
//!
//! `cargo run --release --example diag_repair -- 21 [9 ...]`
#![allow(clippy::unwrap_used, clippy::print_stdout)]

use gaitrig::body::{Keypoint, Keypoints};
use gaitrig::mesh::Mesh;
use gaitrig::mesh::metric::{C2cOptions, Reference, Region, RegionFilter, c2c_distances, sample_surface};
use gaitrig::mesh::poisson::{boundary_edges, reconstruct};
use gaitrig::mesh::repair::{ALP_MARGIN, FootCut, MeshRole, RepairOptions, SAMPLES_PER_M2, join, merge, score_regions};
use gaitrig::sim::actor::{Actor, ActorParams};
use gaitrig::sim::grid::candidate_grid;
use gaitrig::sim::recon::reconstruct_from;
use nalgebra::Point3;

fn seg_dist(p: &Point3<f64>, a: &Point3<f64>, b: &Point3<f64>) -> f64 {
    let ab = b - a;
    let u = ((p - a).dot(&ab) / ab.norm_squared().max(1e-12)).clamp(0.0, 1.0);
    (p - (a + ab * u)).norm()
}

fn leg_dist(p: &Point3<f64>, kp: &Keypoints, left: bool) -> f64 {
    let g = |k: Keypoint| kp[k.index()];
    let ch = if left {
        [Keypoint::LHip, Keypoint::LKnee, Keypoint::LAnkle, Keypoint::LHeel, Keypoint::LToe]
    } else {
        [Keypoint::RHip, Keypoint::RKnee, Keypoint::RAnkle, Keypoint::RHeel, Keypoint::RToe]
    };
    let mut d = f64::INFINITY;
    for w in ch.windows(2) {
        d = d.min(seg_dist(p, &g(w[0]), &g(w[1])));
    }
    d.min(seg_dist(p, &g(ch[2]), &g(ch[4])))
}

fn report(name: &str, mesh: &Mesh, rf: &Reference, kp: &Keypoints, cut: &FootCut) {
    let sub = RegionFilter::from_keypoints(Region::Subischial, kp);
    let n = (mesh.area() * SAMPLES_PER_M2).ceil() as usize;
    let pts: Vec<_> = sample_surface(mesh, n, 1).into_iter().filter(|p| sub.contains(p)).collect();
    let d = c2c_distances(&pts, rf, &C2cOptions::default()).unwrap();
    let per_leg = |left: bool| -> FootCut {
        match *cut {
            FootCut::Keypoints { feet, height, radius } => {
                let f = if left { feet[0] } else { feet[1] };
                FootCut::Keypoints { feet: [f, f], height, radius }
            }
            c => c,
        }
    };
    let (cl, cr) = (per_leg(true), per_leg(false));
    // bins: leg (L,R) x zone (foot, ring, above)
    let mut sum = [[0.0; 3]; 2];
    let mut cnt = [[0usize; 3]; 2];
    for (p, &di) in pts.iter().zip(&d) {
        let left = leg_dist(p, kp, true) < leg_dist(p, kp, false);
        let c = if left { &cl } else { &cr };
        let z = if c.below(p) {
            0
        } else if c.below_within(p, ALP_MARGIN) {
            1
        } else {
            2
        };
        let l = usize::from(!left);
        sum[l][z] += di * 1e3;
        cnt[l][z] += 1;
    }
    let tot: f64 = d.iter().sum::<f64>() * 1e3;
    let nt = d.len() as f64;
    let foot = RegionFilter::from_keypoints(Region::Foot, kp);
    let fd: Vec<f64> = pts.iter().zip(&d).filter(|(p, _)| foot.contains(p)).map(|(_, d)| *d).collect();
    let mut line = format!(
        "{name:10} foot {:5.2} sub {:6.2} (n {:6})",
        fd.iter().sum::<f64>() * 1e3 / fd.len().max(1) as f64,
        tot / nt,
        d.len()
    );
    for (l, ln) in ["L", "R"].iter().enumerate() {
        for (z, zn) in ["foot", "ring", "up"].iter().enumerate() {
            let m = if cnt[l][z] > 0 { sum[l][z] / cnt[l][z] as f64 } else { 0.0 };
            line += &format!(" | {ln}{zn} {:5.2}x{:5} c{:5.2}", m, cnt[l][z], sum[l][z] / nt);
        }
    }
    println!("{line}");
}

fn main() {
    let frames: Vec<String> = std::env::args().skip(1).collect();
    let a = Actor::new(ActorParams::default()).unwrap();
    let grid = candidate_grid();
    let cams: Vec<usize> = (0..grid.len())
        .filter(|&c| {
            (grid[c].angle_deg as i64 / 15) % 3 == 0
                && [0.2, 0.6, 1.0].iter().any(|h| (grid[c].height_m - h).abs() < 1e-6)
        })
        .collect();
    let opt = RepairOptions::default();
    for arg in frames {
        let mut it = arg.split(':');
        let f: usize = it.next().unwrap().parse().unwrap();
        let names: Vec<String> = it.map(str::to_string).collect();
        let k = f - 1;
        let t = a.keyframe_times()[k];
        let gt = a.mesh_at(t);
        let kp = a.keypoints_at(t);
        let rf = Reference::new(&gt.mesh.vertices).unwrap();
        let filter_of = |r: Region| RegionFilter::from_keypoints(r, &kp);
        let recs: Vec<_> = cams.iter().map(|&c| reconstruct_from(&gt, &kp, &grid[c].camera, 1, c, k)).collect();
        let sc: Vec<_> = recs
            .iter()
            .map(|r| score_regions(&r.mesh.vertices, &rf, &filter_of, 4, MeshRole::Reconstruction).unwrap())
            .collect();
        let alp = (0..cams.len()).min_by(|&i, &j| sc[i].subischial.total_cmp(&sc[j].subischial)).unwrap();
        let rfg = (0..cams.len()).min_by(|&i, &j| sc[i].foot.total_cmp(&sc[j].foot)).unwrap();
        let (legs, feet) = if names.len() == 2 {
            let ci = |n: &str| grid.iter().position(|g| g.name == n).unwrap();
            let (a2, r2) = (ci(&names[0]), ci(&names[1]));
            println!("== f{f:02} ALP {} RFG {}", names[0], names[1]);
            (
                reconstruct_from(&gt, &kp, &grid[a2].camera, 1, a2, k).mesh,
                reconstruct_from(&gt, &kp, &grid[r2].camera, 1, r2, k).mesh,
            )
        } else {
            println!("== f{f:02} ALP {} RFG {}", grid[cams[alp]].name, grid[cams[rfg]].name);
            (recs[alp].mesh.clone(), recs[rfg].mesh.clone())
        };
        let (legs, feet) = (&legs, &feet);
        let cut = FootCut::from_keypoints(&kp);
        report("ALP", legs, &rf, &kp, &cut);
        report("RFG", feet, &rf, &kp, &cut);
        // cut-only
        let (ln, fnm) = (legs.vertex_normals(), feet.vertex_normals());
        let mut pts = Vec::new();
        let mut nrm = Vec::new();
        let mut la = vec![u32::MAX; legs.vertices.len()];
        let mut fa = vec![u32::MAX; feet.vertices.len()];
        for (i, (p, n)) in legs.vertices.iter().zip(&ln).enumerate() {
            if !cut.below_within(p, ALP_MARGIN) {
                la[i] = pts.len() as u32;
                pts.push(*p);
                nrm.push(*n);
            }
        }
        for (i, (p, n)) in feet.vertices.iter().zip(&fnm).enumerate() {
            if cut.below(p) {
                fa[i] = pts.len() as u32;
                pts.push(*p);
                nrm.push(*n);
            }
        }
        let support: Vec<[u32; 3]> = [(legs, &la), (feet, &fa)]
            .into_iter()
            .flat_map(|(m, at)| {
                m.triangles.iter().filter_map(move |t| {
                    let u = t.map(|i| at[i as usize]);
                    u.iter().all(|&i| i != u32::MAX).then_some(u)
                })
            })
            .collect();
        let cut_mesh = Mesh::new(pts.clone(), support).unwrap();
        report("cut-only", &cut_mesh, &rf, &kp, &cut);
        let pm = reconstruct(&pts, &nrm, &opt.poisson).unwrap();
        report("poisson", &pm, &rf, &kp, &cut);
        let n_kept = cut_mesh.triangles.len();
        for cells in [1.5, 3.0] {
            let (lo, hi) = pts.iter().fold((pts[0], pts[0]), |(lo, hi), p| (lo.inf(p), hi.sup(p)));
            let cell = 1.1 * (hi - lo).max() / 2f64.powi(opt.poisson.depth as i32);
            let j = join(&pts, &cut_mesh.triangles, pm.clone(), cells * cell, &|p| {
                let f = cut.foot_index(p);
                cut.near_cut(f, p, ALP_MARGIN)
            });
            let fill = Mesh { vertices: j.vertices.clone(), triangles: j.triangles[n_kept..].to_vec(), normals: None };
            println!(
                "join {cells} cells: {} fill triangles, {:.1} cm2, boundary edges {} (kept surface alone {})",
                fill.triangles.len(),
                fill.area() * 1e4,
                boundary_edges(&j),
                boundary_edges(&cut_mesh)
            );
            if !fill.triangles.is_empty() {
                report(&format!("fill{cells}"), &fill, &rf, &kp, &cut);
            }
            report(&format!("join{cells}"), &j, &rf, &kp, &cut);
        }
        let (m, _) = merge(legs, feet, Some(&kp), None, &opt).unwrap();
        report("merged", &m, &rf, &kp, &cut);
        let (s, _) = merge(legs, legs, Some(&kp), None, &opt).unwrap();
        report("self", &s, &rf, &kp, &cut);
    }
}
