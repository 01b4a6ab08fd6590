//! Mesh repair (issue 8): ICP on the actor's foot region, Poisson
//! watertightness and accuracy, the merge on the SYNTHETIC model, and errors.
#![allow(clippy::unwrap_used)]

mod common;

use gaitrig::body::Keypoint;
use gaitrig::mesh::Mesh;
use gaitrig::mesh::icp::{IcpMethod, IcpOptions, icp_multiscale};
use gaitrig::mesh::io::write_ply;
use gaitrig::mesh::metric::{Reference, Region, RegionFilter, fibonacci_sphere, sample_surface};
use gaitrig::mesh::poisson::{PoissonOptions, boundary_edges, is_watertight, nonmanifold_edges, reconstruct};
use gaitrig::mesh::repair::{
    FootCut, RepairError, RepairOptions, merge, merge_feet, per_foot_scores, score_mesh, score_regions,
};
use gaitrig::sim::actor::{Actor, ActorParams};
use gaitrig::sim::grid::candidate_grid;
use gaitrig::sim::recon::reconstruct_from;
use nalgebra::{Isometry3, Point3, Translation3, Unit, UnitQuaternion, Vector3};
use rand::{Rng, SeedableRng};

fn actor() -> Actor {
    Actor::new(ActorParams::default()).unwrap()
}

type FootClouds = (Vec<Point3<f64>>, Vec<Vector3<f64>>, Vec<Point3<f64>>);

/// The actor's foot region at keyframe `k`: target vertices with normals, and
/// a different sampling of the same surface (the source before the motion).
fn foot_clouds(a: &Actor, k: usize, n_samples: usize) -> FootClouds {
    let t = a.keyframe_times()[k];
    let m = a.mesh_at(t).mesh;
    let foot = RegionFilter::from_keypoints(Region::Foot, &a.keypoints_at(t));
    let n = m.vertex_normals();
    let (tgt, tn): (Vec<_>, Vec<_>) =
        m.vertices.iter().zip(&n).filter(|(p, _)| foot.contains(p)).map(|(p, n)| (*p, *n)).unzip();
    let src: Vec<_> = sample_surface(&m, n_samples, 77 + k as u64).into_iter().filter(|p| foot.contains(p)).collect();
    (tgt, tn, src)
}

/// Moves `src` by `motion` about its centroid and adds `outlier_frac`
/// uniform outliers in the grown bounding box; returns the moved cloud and the
/// true source-to-target transform.
fn perturb(
    src: &[Point3<f64>],
    motion: &Isometry3<f64>,
    outlier_frac: f64,
    seed: u64,
) -> (Vec<Point3<f64>>, Isometry3<f64>) {
    let c = src.iter().map(|p| p.coords).sum::<Vector3<f64>>() / src.len() as f64;
    let about = Isometry3::translation(c.x, c.y, c.z) * motion * Isometry3::translation(-c.x, -c.y, -c.z);
    let mut moved: Vec<_> = src.iter().map(|p| about * p).collect();
    let (mut lo, mut hi) = (moved[0], moved[0]);
    for p in &moved {
        lo = lo.inf(p);
        hi = hi.sup(p);
    }
    let grow = Vector3::repeat(0.05);
    let (lo, hi) = (lo - grow, hi + grow);
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    let n_out = (outlier_frac / (1.0 - outlier_frac) * moved.len() as f64).round() as usize;
    for _ in 0..n_out {
        moved.push(Point3::new(
            rng.random_range(lo.x..hi.x),
            rng.random_range(lo.y..hi.y),
            rng.random_range(lo.z..hi.z),
        ));
    }
    (moved, about.inverse())
}

/// Largest displacement between two transforms over the points, and the
/// angle between their rotations (degrees).
fn errors(est: &Isometry3<f64>, truth: &Isometry3<f64>, pts: &[Point3<f64>]) -> (f64, f64) {
    let d = pts.iter().map(|p| (est * p - truth * p).norm()).fold(0.0, f64::max);
    (d, (est.rotation.inverse() * truth.rotation).angle().to_degrees())
}

const SCHEDULE: [f64; 4] = [0.12, 0.04, 0.015, 0.006];

fn check_recovery(method: IcpMethod, motion: Isometry3<f64>, k: usize, seed: u64) {
    let a = actor();
    let (tgt, tn, resampled) = foot_clouds(&a, k, 60_000);
    // Point-to-plane registers a different sampling of the surface;
    // point-to-point (which pairs points, not surfaces) the same vertices.
    let src = if method == IcpMethod::PointToPlane { resampled } else { tgt.clone() };
    assert!(tgt.len() > 200 && src.len() > 200, "{} / {}", tgt.len(), src.len());
    let (moved, truth) = perturb(&src, &motion, 0.3, seed);
    let opt = IcpOptions { method, max_iterations: 100, ..IcpOptions::default() };
    let r = icp_multiscale(&moved, &tgt, Some(&tn), &Isometry3::identity(), &SCHEDULE, &opt).unwrap();
    let clean: Vec<_> = moved[..src.len()].to_vec();
    let (d, ang) = errors(&r.isometry(), &truth, &clean);
    assert!(
        d < 0.0005 && ang < 0.1,
        "{method:?} k={k}: max displacement error {:.3} mm, rotation error {ang:.4} deg, {r:?}",
        d * 1e3
    );
    // 30 % outliers: the fitness cannot exceed the inlier share by much.
    assert!(r.fitness < 0.8, "{r:?}");
}

#[test]
fn icp_recovers_the_largest_foot_motions() {
    // 20 degrees about a tilted axis and 5 cm, both metrics, two gait phases.
    let axis = Unit::new_normalize(Vector3::new(0.3, -0.5, 1.0));
    let motion = Isometry3::from_parts(
        Translation3::new(0.03, -0.03, 0.0285),
        UnitQuaternion::from_axis_angle(&axis, 20f64.to_radians()),
    );
    for method in [IcpMethod::PointToPlane, IcpMethod::PointToPoint] {
        for k in [0, 17] {
            check_recovery(method, motion, k, 5 + k as u64);
        }
    }
}

#[test]
fn icp_handles_partial_overlap() {
    // The source only covers the front 60 % of the feet (a cropped scan).
    let a = actor();
    let (tgt, tn, src) = foot_clouds(&a, 8, 60_000);
    let xmin = src.iter().map(|p| p.x).fold(f64::INFINITY, f64::min);
    let xmax = src.iter().map(|p| p.x).fold(f64::NEG_INFINITY, f64::max);
    let part: Vec<_> = src.into_iter().filter(|p| p.x > xmin + 0.4 * (xmax - xmin)).collect();
    let motion =
        Isometry3::from_parts(Translation3::new(-0.02, 0.01, 0.02), UnitQuaternion::from_euler_angles(0.1, -0.15, 0.2));
    let (moved, truth) = perturb(&part, &motion, 0.3, 9);
    let r = icp_multiscale(&moved, &tgt, Some(&tn), &Isometry3::identity(), &SCHEDULE, &IcpOptions::default()).unwrap();
    let (d, ang) = errors(&r.isometry(), &truth, &moved[..part.len()]);
    assert!(d < 0.0005 && ang < 0.1, "{:.3} mm {ang:.4} deg", d * 1e3);
}

proptest::proptest! {
    #![proptest_config(proptest::test_runner::Config { cases: 6, ..Default::default() })]
    #[test]
    fn icp_recovers_random_foot_motions(
        ax in -1.0f64..1.0, ay in -1.0f64..1.0, az in 0.2f64..1.0,
        deg in 0.0f64..20.0,
        tx in -1.0f64..1.0, ty in -1.0f64..1.0, tz in -1.0f64..1.0, tlen in 0.0f64..0.05,
        k in 0usize..30,
        seed in 0u64..1000,
    ) {
        let axis = Unit::new_normalize(Vector3::new(ax, ay, az));
        let dir = Vector3::new(tx, ty, tz);
        let t = if dir.norm() > 1e-6 { dir.normalize() * tlen } else { Vector3::zeros() };
        let motion = Isometry3::from_parts(Translation3::from(t), UnitQuaternion::from_axis_angle(&axis, deg.to_radians()));
        check_recovery(IcpMethod::PointToPlane, motion, k, seed);
    }
}

#[test]
fn poisson_sphere_is_watertight_and_within_a_millimetre() {
    let pts = fibonacci_sphere(30_000, 1.0, 0.0);
    let nrm: Vec<_> = pts.iter().map(|p| p.coords.normalize()).collect();
    let m = reconstruct(&pts, &nrm, &PoissonOptions { depth: 7, ..PoissonOptions::default() }).unwrap();
    assert!(is_watertight(&m), "boundary {} nonmanifold {}", boundary_edges(&m), nonmanifold_edges(&m));
    // Distance of the surface to the true sphere: its vertices and its triangle centroids.
    let mean_v = m.vertices.iter().map(|v| (v.coords.norm() - 1.0).abs()).sum::<f64>() / m.vertices.len() as f64;
    let mean_c = m
        .triangles
        .iter()
        .map(|t| {
            let c = (m.vertices[t[0] as usize].coords
                + m.vertices[t[1] as usize].coords
                + m.vertices[t[2] as usize].coords)
                / 3.0;
            (c.norm() - 1.0).abs()
        })
        .sum::<f64>()
        / m.triangles.len() as f64;
    assert!(
        mean_v < 0.001 && mean_c < 0.001,
        "mean C2C {:.3} mm (vertices), {:.3} mm (centroids)",
        mean_v * 1e3,
        mean_c * 1e3
    );
}

#[test]
fn poisson_actor_is_watertight() {
    let a = actor();
    let m = a.mesh_at(a.keyframe_times()[4]).mesh;
    let n = m.vertex_normals();
    let opt = PoissonOptions { depth: 7, trim: false, ..PoissonOptions::default() };
    let r = reconstruct(&m.vertices, &n, &opt).unwrap();
    assert!(is_watertight(&r), "boundary {} nonmanifold {}", boundary_edges(&r), nonmanifold_edges(&r));
    // Trimming takes off only the few low-density bridges (armpits, crotch):
    // measured 1.2 % of the triangles at screening 256.
    let t = reconstruct(&m.vertices, &n, &PoissonOptions { trim: true, ..opt }).unwrap();
    assert!(
        t.triangles.len() as f64 > 0.98 * r.triangles.len() as f64,
        "{} of {}",
        t.triangles.len(),
        r.triangles.len()
    );
    assert!(gaitrig::mesh::poisson::signed_volume(&r) > 0.03, "{}", gaitrig::mesh::poisson::signed_volume(&r));
}

/// On the SYNTHETIC model: at every other keyframe, the ALP is the best
/// subischial camera over a subset of the grid (every third angle at three
/// heights, 24 cameras), the RFG the best foot camera, and each foot's RFG
/// the best camera for that foot (all by vertex scores, as scores.csv and
/// the repair pass). Each keyframe where a foot's RFG is not the ALP is
/// merged ([`merge_feet`], the ALP keeping the feet it is best at) with the
/// default options and scored on surface samples.
///
/// Every merge must improve the foot score where the ALP feet are worse
/// than the RFG's (issue 8), and keep the subischial score within 5 %.
#[test]
fn merging_repairs_feet_and_keeps_legs_on_the_synthetic_model() {
    let a = actor();
    let grid = candidate_grid();
    let cams: Vec<usize> = (0..grid.len())
        .filter(|&c| {
            (grid[c].angle_deg as i64 / 15) % 3 == 0
                && [0.2, 0.6, 1.0].iter().any(|h| (grid[c].height_m - h).abs() < 1e-6)
        })
        .collect();
    assert_eq!(cams.len(), 24);
    let opt = RepairOptions::default();
    let (mut worse_feet, mut merged, mut per_foot_differs) = (0, 0, 0);
    let mut failures = Vec::new();
    for k in (0..a.keyframe_times().len()).step_by(2) {
        let t = a.keyframe_times()[k];
        let gt = a.mesh_at(t);
        let kp = a.keypoints_at(t);
        let reference = Reference::new(&gt.mesh.vertices).unwrap();
        let filter_of = |r: Region| RegionFilter::from_keypoints(r, &kp);
        let cut = FootCut::from_keypoints(&kp);
        let recs: Vec<_> = cams.iter().map(|&c| reconstruct_from(&gt, &kp, &grid[c].camera, 1, c, k)).collect();
        let sc: Vec<_> =
            recs.iter().map(|r| score_regions(&r.mesh.vertices, &reference, &filter_of, 4, "rec").unwrap()).collect();
        let per: Vec<[f64; 2]> = recs
            .iter()
            .map(|r| {
                let pts: Vec<_> = r.mesh.vertices.iter().step_by(4).copied().collect();
                per_foot_scores(&pts, &reference, &cut).unwrap().map(|s| s.unwrap_or(f64::INFINITY))
            })
            .collect();
        let alp = (0..cams.len()).min_by(|&i, &j| sc[i].subischial.total_cmp(&sc[j].subischial)).unwrap();
        let rfg = (0..cams.len()).min_by(|&i, &j| sc[i].foot.total_cmp(&sc[j].foot)).unwrap();
        let rfg_foot: [usize; 2] =
            std::array::from_fn(|f| (0..cams.len()).min_by(|&i, &j| per[i][f].total_cmp(&per[j][f])).unwrap());
        per_foot_differs += usize::from(rfg_foot != [rfg, rfg]);
        let name = |i: usize| grid[cams[i]].name.as_str();
        if rfg_foot == [alp, alp] {
            eprintln!("f{:02} ALP = RFG of both feet = {}: nothing to merge", k + 1, name(alp));
            continue;
        }
        let feet = rfg_foot.map(|i| (i != alp).then(|| &recs[i].mesh));
        let (mesh, rep) = merge_feet(&recs[alp].mesh, feet, Some(&kp), Some(&gt.mesh), &opt).unwrap();
        merged += 1;
        let s = rep.scores.unwrap();
        assert!(!mesh.triangles.is_empty());
        let rfg_scores = score_mesh(&recs[rfg].mesh, &reference, &filter_of, "rfg").unwrap();
        let (before, after) = (s.legs, s.repaired);
        eprintln!(
            "f{:02} ALP {} RFG {} (left {}, right {}, taken {:?}, RFG/ALP foot area {:.2} {:.2}): foot {:.2} (RFG {:.2}) -> {:.2} mm, subischial {:.2} -> {:.2} mm ({:+.1} %)",
            k + 1,
            name(alp),
            name(rfg),
            name(rfg_foot[0]),
            name(rfg_foot[1]),
            rep.rfg_feet,
            rep.foot_areas_cm2[0][1] / rep.foot_areas_cm2[0][0],
            rep.foot_areas_cm2[1][1] / rep.foot_areas_cm2[1][0],
            before.foot,
            rfg_scores.foot,
            after.foot,
            before.subischial,
            after.subischial,
            100.0 * (after.subischial / before.subischial - 1.0),
        );
        if rfg != alp && before.foot > rfg_scores.foot {
            worse_feet += 1;
            if after.foot >= before.foot {
                failures.push(format!("keyframe {}: foot {:.2} -> {:.2} mm", k + 1, before.foot, after.foot));
            }
        }
        if after.subischial > 1.05 * before.subischial {
            failures.push(format!(
                "keyframe {}: subischial {:.2} -> {:.2} mm",
                k + 1,
                before.subischial,
                after.subischial
            ));
        }
    }
    assert!(failures.is_empty(), "{failures:#?}");
    assert!(worse_feet >= 3, "{worse_feet} of {merged} merged keyframes had ALP feet worse than RFG feet");
    assert!(per_foot_differs >= 1, "no keyframe where a foot's best camera is not the best for both feet");
}

fn gaitstage(args: &[&str]) -> std::process::Output {
    std::process::Command::new(env!("CARGO_BIN_EXE_gaitstage")).args(args).output().unwrap()
}

/// Writes one frame of keypoints as `gaitstage merge --keypoints` reads them.
fn write_keypoints(path: &std::path::Path, k: &[Point3<f64>]) {
    let mut csv = String::from("frame,time_s,name,x,y,z\n");
    for key in Keypoint::ALL {
        let p = k[key.index()];
        csv.push_str(&format!("1,0,{},{},{},{}\n", key.name(), p.x, p.y, p.z));
    }
    std::fs::write(path, csv).unwrap();
}

/// `gaitstage merge` keeps the input triangles and lets Poisson fill the
/// join by default; with `--join-cells 0` the output is the Poisson surface
/// alone: no input vertex in it, and every edge shared by at most two
/// triangles.
#[test]
fn merge_join_cells_zero_outputs_the_poisson_surface_alone() {
    let dir = tempfile::tempdir().unwrap();
    let a = actor();
    let t = a.keyframe_times()[3];
    let m = a.mesh_at(t).mesh;
    let mesh = dir.path().join("alp.ply");
    write_ply(&mesh, &m).unwrap();
    let kp = dir.path().join("kp.csv");
    write_keypoints(&kp, &a.keypoints_at(t).0);
    let input: std::collections::HashSet<[u64; 3]> =
        m.vertices.iter().map(|p| [p.x as f32, p.y as f32, p.z as f32].map(|c| c.to_bits() as u64)).collect();
    let shared_with_input = |out: &Mesh| {
        out.vertices
            .iter()
            .filter(|p| input.contains(&[p.x as f32, p.y as f32, p.z as f32].map(|c| c.to_bits() as u64)))
            .count()
    };
    let mut outs = Vec::new();
    for cells in ["3", "0"] {
        let out = dir.path().join(format!("merged_{cells}.ply"));
        let args = ["merge", "--legs", mesh.to_str().unwrap(), "--feet", mesh.to_str().unwrap()];
        let o = gaitstage(
            &[
                &args[..],
                &[
                    "--keypoints",
                    kp.to_str().unwrap(),
                    "--depth",
                    "6",
                    "--join-cells",
                    cells,
                    "--out",
                    out.to_str().unwrap(),
                ],
            ]
            .concat(),
        );
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        outs.push(gaitrig::mesh::io::read_mesh(&out).unwrap());
    }
    assert!(shared_with_input(&outs[0]) > m.vertices.len() / 2, "the default join keeps the input surface");
    assert_eq!(shared_with_input(&outs[1]), 0, "the Poisson surface alone has no input vertex");
    assert!(nonmanifold_edges(&outs[1]) == 0, "the Poisson surface is edge-manifold");
}

#[test]
fn malformed_mesh_and_empty_foot_region_name_the_file() {
    let dir = tempfile::tempdir().unwrap();
    let a = actor();
    let t = a.keyframe_times()[0];
    let m = a.mesh_at(t).mesh;
    let good = dir.path().join("alp.ply");
    write_ply(&good, &m).unwrap();
    // A truncated PLY.
    let bad = dir.path().join("broken_feet.ply");
    std::fs::write(&bad, b"ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nend_header\n0\n").unwrap();
    let out = dir.path().join("out.ply");
    let o = gaitstage(&[
        "merge",
        "--legs",
        good.to_str().unwrap(),
        "--feet",
        bad.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success() && err.contains("broken_feet.ply"), "{err}");
    // A feet mesh without feet: only the upper body.
    let keep: Vec<bool> = m.vertices.iter().map(|p| p.z > 0.9).collect();
    let mut map = vec![u32::MAX; m.vertices.len()];
    let mut verts = Vec::new();
    for (i, p) in m.vertices.iter().enumerate() {
        if keep[i] {
            map[i] = verts.len() as u32;
            verts.push(*p);
        }
    }
    let tris: Vec<[u32; 3]> = m
        .triangles
        .iter()
        .filter(|t| t.iter().all(|&i| keep[i as usize]))
        .map(|t| t.map(|i| map[i as usize]))
        .collect();
    let upper = Mesh::new(verts, tris).unwrap();
    let footless = dir.path().join("footless.ply");
    write_ply(&footless, &upper).unwrap();
    let kp = dir.path().join("kp.csv");
    let k = a.keypoints_at(t);
    write_keypoints(&kp, &k.0);
    let o = gaitstage(&[
        "merge",
        "--legs",
        good.to_str().unwrap(),
        "--feet",
        footless.to_str().unwrap(),
        "--keypoints",
        kp.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ]);
    let err = String::from_utf8_lossy(&o.stderr);
    let line = err.lines().find(|l| l.contains("foot region")).unwrap_or_default();
    assert!(!o.status.success() && line.trim_end().ends_with("footless.ply"), "{err}");
    assert!(matches!(
        merge(&m, &upper, Some(&k), None, &RepairOptions::default()),
        Err(RepairError::EmptyFoot { which: "feet", .. })
    ));
    // A point cloud (no faces) has no oriented normals.
    let cloud = Mesh { vertices: m.vertices.clone(), triangles: vec![], normals: None };
    assert!(matches!(
        merge(&m, &cloud, Some(&k), None, &RepairOptions::default()),
        Err(RepairError::NoFaces { which: "feet" })
    ));
}

/// The simulate -> repair -> select chain at a small scale (4 cameras, the
/// actor's 30 keyframes, Poisson depth 5): the repaired matrix has the
/// scores' shape and format, differs from them exactly at the assigned cells
/// that were merged, and `select --reverse-scores` runs its reverse pass on it.
#[test]
fn simulate_repair_select_chain() {
    use gaitrig::selection::{ScoreMatrix, assignment, forward_pass, max_set, min_set, mse, read_events_csv};
    use gaitrig::sim::repair::{RepairCells, SimRepairOptions, run as repair_run};
    use gaitrig::sim::simulate::{SimOptions, run as sim_run};
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let grid = candidate_grid();
    let names = ["a000_h0.2", "a090_h0.2", "a180_h0.2", "a270_h0.2"];
    let cameras: Vec<usize> = names.iter().map(|n| grid.iter().position(|c| c.name == *n).unwrap()).collect();
    sim_run(d, &SimOptions { cameras, stride: 8, ..SimOptions::default() }).unwrap();
    let opt = SimRepairOptions {
        cells: RepairCells::Assigned,
        stride: 8,
        repair: RepairOptions {
            poisson: PoissonOptions { depth: 5, ..PoissonOptions::default() },
            ..Default::default()
        },
        ..SimRepairOptions::default()
    };
    let out = repair_run(d, &opt).unwrap();
    let scores = ScoreMatrix::read_csv(&d.join("scores.csv")).unwrap();
    let text = std::fs::read_to_string(d.join("repaired.csv")).unwrap();
    assert!(text.starts_with("camera,height_m,angle_deg,f1,"), "{text}");
    let prov = gaitrig::csvfile::read_provenance(&d.join("repaired.csv")).unwrap().unwrap();
    assert_eq!((prov.kind.as_str(), prov.kind_version, prov.seed), ("scores", 1, Some(1)));
    assert!(prov.notes.iter().any(|n| n.contains("after mesh repair")), "{prov:?}");
    let repaired = ScoreMatrix::parse_csv(&text, "repaired.csv").unwrap();
    assert_eq!((&repaired.cameras, repaired.frames()), (&scores.cameras, scores.frames()));
    assert_eq!(scores.cameras.len(), 4);
    assert_eq!(out.cells, scores.frames());
    // The ALP of each keyframe is the forward pass's assigned camera.
    let events = read_events_csv(&d.join("events.csv"), scores.frames()).unwrap();
    let (fw, stop) = forward_pass(&scores, &min_set(&scores, &events), &max_set(&scores), opt.aii_step);
    let assigned = assignment(&scores, &fw[stop].cameras);
    let rep = std::fs::read_to_string(d.join("repair.csv")).unwrap();
    let mut lines = rep.lines();
    assert!(lines.next().unwrap().starts_with("frame,alp,rfg,rfg_left,rfg_right,"));
    let rp = gaitrig::csvfile::read_provenance(&d.join("repair.csv")).unwrap().unwrap();
    assert_eq!((rp.kind.as_str(), rp.kind_version), ("repair", 3));
    let rows: Vec<Vec<&str>> = lines.map(|l| l.split(',').collect()).collect();
    assert_eq!(rows.len(), scores.frames());
    let mut merged = vec![false; scores.frames()];
    for (f, r) in rows.iter().enumerate() {
        assert_eq!(r[0], (f + 1).to_string());
        assert_eq!(r[1], scores.cameras[assigned[f]], "keyframe {}", f + 1);
        merged[f] = r[3] != r[1] || r[4] != r[1];
    }
    assert!(merged.iter().any(|&m| m), "no keyframe merged");
    for c in 0..scores.cameras.len() {
        for f in 0..scores.frames() {
            let changed = repaired.scores[c][f] != scores.scores[c][f];
            let expect = merged[f] && assigned[f] == c;
            assert_eq!(changed, expect, "{} keyframe {}", scores.cameras[c], f + 1);
        }
    }
    // select: the reverse pass starts from the forward set scored on the repaired matrix.
    let select = |reverse: bool| -> serde_json::Value {
        let s = d.join("scores.csv");
        let e = d.join("events.csv");
        let r = d.join("repaired.csv");
        let mut args = vec!["select", "--scores", s.to_str().unwrap(), "--events", e.to_str().unwrap(), "--json"];
        if reverse {
            args.extend(["--reverse-scores", r.to_str().unwrap()]);
        }
        let o = gaitstage(&args);
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        serde_json::from_slice(&o.stdout).unwrap()
    };
    let (with, without) = (select(true), select(false));
    let set: Vec<usize> = with["forward_stop"]["cameras"]
        .as_array()
        .unwrap()
        .iter()
        .map(|n| scores.cameras.iter().position(|c| c == n.as_str().unwrap()).unwrap())
        .collect();
    assert_eq!(set, fw[stop].cameras);
    let first = |v: &serde_json::Value| v["reverse"][0]["mse"].as_f64().unwrap();
    let close = |a: f64, b: f64| (a - b).abs() <= 1e-9 * b.abs().max(1.0);
    assert!(close(first(&with), mse(&repaired, &set)), "{} vs {}", first(&with), mse(&repaired, &set));
    assert!(close(first(&without), mse(&scores, &set)));
    assert!(!close(first(&with), first(&without)));
    // Every CSV the simulation and the repair pass wrote, as pandas reads it.
    let frames = scores.frames();
    let score_cols: Vec<String> = ["camera", "height_m", "angle_deg"]
        .map(String::from)
        .into_iter()
        .chain((1..=frames).map(|f| format!("f{f}")))
        .collect();
    let cols = |c: &str| c.split(',').map(String::from).collect::<Vec<_>>();
    let n = common::check_csvs_with_pandas(d, &|name| match name {
        "scores.csv" | "scores_far_leg.csv" | "scores_near_leg.csv" | "foot_scores.csv" | "repaired.csv" => {
            Some(score_cols.clone())
        }
        "events.csv" => Some(cols("event,foot,keyframe")),
        "keypoints.csv" => Some(cols("frame,time_s,name,x,y,z")),
        "repair.csv" => Some(cols(
            "frame,alp,rfg,rfg_left,rfg_right,alp_subischial_mm,alp_foot_mm,rfg_foot_mm,repaired_subischial_mm,repaired_foot_mm,icp_fitness,icp_rmse_mm",
        )),
        other => panic!("a CSV this test does not know: {other}"),
    });
    assert!(n == 0 || n == 8, "{n} CSV files");
    if n > 0 {
        let rows =
            common::pandas_read(&[d.join("scores.csv"), d.join("repair.csv"), d.join("ground_truth/keypoints.csv")])
                .unwrap();
        assert_eq!(rows[0].1, 4, "one row per camera");
        assert_eq!(rows[1].1, frames, "one row per keyframe");
        assert_eq!(rows[2].1, frames * 11, "eleven keypoints per keyframe");
    }
    // Provenance sidecars of the simulation.
    let sp = gaitrig::csvfile::read_provenance(&d.join("scores.csv")).unwrap().unwrap();
    assert!(
        sp.model.as_deref().is_some_and(|m| m.contains("SYNTHETIC")) && sp.units.as_deref() == Some("mm"),
        "{sp:?}"
    );
}

/// Feet worse than the legs' own (issue 24): legs from a side view, feet
/// from frontal views. The merge reports each foot's check, and names in
/// its warnings exactly the taken feet whose score (from the reference) is
/// worse than the legs' own; `gaitstage merge --reference` prints them as
/// warnings, and without a reference the report still carries the
/// reference-free disagreement.
#[test]
fn merge_says_when_the_feet_taken_are_worse_than_the_legs_own() {
    let dir = tempfile::tempdir().unwrap();
    let a = actor();
    let k = 3;
    let t = a.keyframe_times()[k];
    let gt = a.mesh_at(t);
    let kp = a.keypoints_at(t);
    let grid = candidate_grid();
    let by_name = |n: &str| grid.iter().position(|c| c.name == n).unwrap();
    let alp_i = by_name("a090_h0.6");
    let alp = reconstruct_from(&gt, &kp, &grid[alp_i].camera, 1, alp_i, k).mesh;
    let reference = Reference::new(&gt.mesh.vertices).unwrap();
    let cut = FootCut::from_keypoints(&kp);
    let foot_scores = |m: &Mesh| {
        let pts = sample_surface(m, (m.area() * 20_000.0).ceil() as usize, 1);
        per_foot_scores(&pts, &reference, &cut).unwrap()
    };
    let alp_feet = foot_scores(&alp);
    // The frontal view whose feet are worst against the side view's.
    let (rfg_name, rfg, rfg_feet) = ["a000_h0.2", "a000_h0.6", "a000_h1.0", "a345_h1.0", "a015_h1.0"]
        .iter()
        .map(|n| {
            let i = by_name(n);
            let m = reconstruct_from(&gt, &kp, &grid[i].camera, 1, i, k).mesh;
            let s = foot_scores(&m);
            (n.to_string(), m, s)
        })
        .max_by(|x, y| {
            let worse = |s: &[Option<f64>; 2]| {
                (0..2).map(|f| s[f].unwrap_or(0.0) - alp_feet[f].unwrap_or(0.0)).fold(f64::MIN, f64::max)
            };
            worse(&x.2).total_cmp(&worse(&y.2))
        })
        .unwrap();
    let (_, rep) = merge(&alp, &rfg, Some(&kp), Some(&gt.mesh), &RepairOptions::default()).unwrap();
    eprintln!(
        "legs a090_h0.6 feet {rfg_name}: foot scores legs {alp_feet:?} feet {rfg_feet:?}; check {:?}; warnings {:?}",
        rep.foot_check, rep.warnings
    );
    assert_eq!(rep.version, 4);
    let mut warned = 0;
    for (f, name) in ["left", "right"].iter().enumerate() {
        let c = &rep.foot_check[f];
        let (l, r) = (c.legs_foot_mm.unwrap(), c.feet_foot_mm.unwrap());
        assert!((l - alp_feet[f].unwrap()).abs() < 0.5, "{name}: legs {l} vs {:?}", alp_feet[f]);
        assert!(c.disagreement_mm.is_some_and(|d| d > 0.0), "{c:?}");
        assert_eq!(c.feet_worse, Some(r > l));
        let says = rep.warnings.iter().any(|w| w.contains(&format!("the {name} foot")) && w.contains("worse"));
        assert_eq!(says, c.taken && r > l, "{name}: {c:?} {:?}", rep.warnings);
        warned += usize::from(says);
    }
    assert!(warned >= 1, "a frontal view's feet are worse than the side view's on some foot: {:?}", rep.foot_check);
    // The command line: a warning on stderr with --reference.
    let [legs_p, feet_p, ref_p, kp_p] = ["legs.ply", "feet.ply", "gt.ply", "kp.csv"].map(|n| dir.path().join(n));
    write_ply(&legs_p, &alp).unwrap();
    write_ply(&feet_p, &rfg).unwrap();
    write_ply(&ref_p, &gt.mesh).unwrap();
    write_keypoints(&kp_p, &kp.0);
    let out = dir.path().join("merged.ply");
    let base = [
        "merge",
        "--legs",
        legs_p.to_str().unwrap(),
        "--feet",
        feet_p.to_str().unwrap(),
        "--keypoints",
        kp_p.to_str().unwrap(),
        "--depth",
        "6",
        "--out",
        out.to_str().unwrap(),
    ];
    let o = gaitstage(&[&base[..], &["--reference", ref_p.to_str().unwrap()]].concat());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(o.status.success(), "{err}");
    assert!(err.contains("warning: the") && err.contains("worse than the legs' own"), "{err}");
    let o = gaitstage(&[&base[..], &["--json"]].concat());
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(v["version"], 4);
    assert!(v["foot_check"][0]["disagreement_mm"].as_f64().is_some(), "{}", v["foot_check"]);
    assert!(v["foot_check"][0]["feet_worse"].is_null(), "no reference, no verdict");
}
