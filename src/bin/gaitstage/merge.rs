//! `gaitstage merge --legs ALP.ply --feet RFG.ply [--feet-right RFG2.ply] [--reference GT.ply] [--keypoints FILE [--frame N]] [--align none|foot|body] [--join-cells C] --out merged.ply [--json]`,
//! and `gaitstage repair --sim-dir DIR`: mesh repair (paper, II-F).

use anyhow::Context;
use gaitrig::mesh::io::{read_mesh, write_ply_with_comments};
use gaitrig::mesh::poisson::PoissonOptions;
use gaitrig::mesh::repair::{AlignOn, RepairError, RepairOptions, merge_feet, read_keypoints};
use gaitrig::sim::repair::{RepairCells, SimRepairOptions, run as repair_run};
use std::path::PathBuf;

/// Arguments of `merge`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// The mesh with accurate leg positioning (ALP): its legs are kept.
    #[arg(long)]
    legs: PathBuf,
    /// The mesh with robust foot geometry (RFG): its feet are kept.
    #[arg(long)]
    feet: PathBuf,
    /// The RFG of the right foot, when it is another mesh than --feet (which
    /// then gives the left foot).
    #[arg(long)]
    feet_right: Option<PathBuf>,
    /// Ground-truth mesh: report each region's score before and after.
    #[arg(long)]
    reference: Option<PathBuf>,
    /// Keypoint CSV (frame,time_s,name,x,y,z) placing the foot region and the cut
    /// (without it: from the legs mesh's extent).
    #[arg(long)]
    keypoints: Option<PathBuf>,
    /// The frame of --keypoints (needed when the file holds several).
    #[arg(long)]
    frame: Option<u64>,
    /// Output mesh (PLY).
    #[arg(long)]
    out: PathBuf,
    /// Poisson depth (2^depth cells along the longest side).
    #[arg(long, default_value_t = 8)]
    depth: usize,
    /// The join's distance in Poisson cells: the kept ALP and RFG triangles are
    /// output as they are and Poisson fills only the join beyond this distance
    /// from them; 0 outputs the Poisson surface alone (one surface, no
    /// overlap at the seams, but Poisson's smoothing everywhere).
    #[arg(long, default_value_t = RepairOptions::default().snap_cells)]
    join_cells: f64,
    /// Registration of the feet mesh to the legs mesh: none (the meshes share
    /// a frame), foot (ICP on the foot region) or body (ICP on all vertices).
    #[arg(long, default_value = "none")]
    align: String,
    /// Print the JSON report.
    #[arg(long)]
    json: bool,
}

pub fn run(a: Args) -> anyhow::Result<()> {
    let legs = read_mesh(&a.legs)?;
    let feet = read_mesh(&a.feet)?;
    let feet_right = a.feet_right.as_ref().map(|p| read_mesh(p)).transpose()?;
    let reference = a.reference.as_ref().map(|p| read_mesh(p)).transpose()?;
    let kp = a.keypoints.as_ref().map(|p| read_keypoints(p, a.frame)).transpose()?;
    let align = match a.align.as_str() {
        "none" => AlignOn::None,
        "foot" => AlignOn::Foot,
        "body" => AlignOn::Body,
        other => anyhow::bail!("--align must be none, foot or body, not {other:?}"),
    };
    if !(a.join_cells.is_finite() && a.join_cells >= 0.0) {
        anyhow::bail!("--join-cells must be a number of cells >= 0, not {}", a.join_cells);
    }
    let opt = RepairOptions {
        align,
        poisson: PoissonOptions { depth: a.depth, ..PoissonOptions::default() },
        snap_cells: a.join_cells,
        ..RepairOptions::default()
    };
    let right = feet_right.as_ref().unwrap_or(&feet);
    let (mesh, report) =
        merge_feet(&legs, [Some(&feet), Some(right)], kp.as_ref(), reference.as_ref(), &opt).map_err(|e| {
            // Name the file the error is about, last.
            let file = match &e {
                RepairError::NoFaces { which }
                | RepairError::EmptyFoot { which, .. }
                | RepairError::EmptyCut { which, .. } => Some(*which),
                RepairError::Metric { which, .. } => Some(*which),
                _ => None,
            }
            .and_then(|w| match w {
                "legs" => Some(a.legs.display().to_string()),
                "feet" => Some(match &a.feet_right {
                    Some(r) => format!("{} or {}", a.feet.display(), r.display()),
                    None => a.feet.display().to_string(),
                }),
                "reference" => a.reference.as_ref().map(|p| p.display().to_string()),
                _ => None,
            });
            match file {
                Some(f) => anyhow::anyhow!("{e}: {f}"),
                None => anyhow::anyhow!("merging {} with the feet of {}: {e}", a.legs.display(), a.feet.display()),
            }
        })?;
    write_ply_with_comments(
        &a.out,
        &mesh,
        &[
            "gaitrig repaired mesh v1".into(),
            format!("legs {}", a.legs.display()),
            format!("feet {}", a.feet.display()),
            format!("right foot {}", a.feet_right.as_ref().unwrap_or(&a.feet).display()),
        ],
    )?;
    if a.json {
        println!("{}", serde_json::to_string_pretty(&report)?);
    } else {
        println!(
            "ICP on the foot region ({} legs / {} feet points): fitness {:.4}, inlier RMSE {:.3} mm, {} iterations",
            report.icp_points[0],
            report.icp_points[1],
            report.icp.fitness,
            report.icp.inlier_rmse * 1000.0,
            report.icp.iterations
        );
        println!(
            "cut ({}) at {:.3} m; merged {} legs + {} feet points -> {} vertices, {} triangles: {}",
            report.cut_from,
            report.cut_height_m,
            report.merged_points[0],
            report.merged_points[1],
            report.vertices,
            report.triangles,
            a.out.display()
        );
        for (i, foot) in ["left", "right"].iter().enumerate() {
            let [alp, rfg] = report.foot_areas_cm2[i];
            println!(
                "{foot} foot: {} (RFG area {rfg:.1} cm2, ALP {alp:.1} cm2)",
                if report.rfg_feet[i] { "the RFG's" } else { "the ALP's kept" }
            );
        }
        if let Some(s) = &report.scores {
            for (name, r) in [("legs (ALP)", s.legs), ("feet (RFG)", s.feet), ("repaired", s.repaired)] {
                println!(
                    "{name:11} full {:7.2} mm  subischial {:7.2} mm  foot {:7.2} mm",
                    r.full, r.subischial, r.foot
                );
            }
        }
        for (foot, c) in ["left", "right"].iter().zip(&report.foot_check) {
            let mm = |v: Option<f64>| v.map_or("-".to_string(), |v| format!("{v:.1} mm"));
            println!(
                "{foot} foot check: feet vs legs' own surface {}; foot score legs {} feet {}",
                mm(c.disagreement_mm),
                mm(c.legs_foot_mm),
                mm(c.feet_foot_mm)
            );
        }
        for w in &report.warnings {
            println!("note: {w}");
        }
    }
    if a.reference.is_some() {
        for w in &report.warnings {
            eprintln!("warning: {w}");
        }
    }
    Ok(())
}

/// Arguments of `repair`.
#[derive(Debug, clap::Args)]
pub struct RepairArgs {
    /// A `gaitstage simulate` output directory (scores.csv, events.csv).
    #[arg(long)]
    sim_dir: PathBuf,
    /// Seed of the synthetic model (default: from scores.csv's provenance).
    #[arg(long)]
    seed: Option<u64>,
    /// Repair every forward-set camera at every keyframe (forward) or only the
    /// assigned camera of each keyframe (assigned).
    #[arg(long, default_value = "forward")]
    cells: String,
    /// Poisson depth.
    #[arg(long, default_value_t = 8)]
    depth: usize,
    /// Forward-pass AII step (as select's --aii-step).
    #[arg(long, default_value_t = 0.05)]
    aii_step: f64,
}

pub fn run_repair(a: RepairArgs) -> anyhow::Result<()> {
    let cells = match a.cells.as_str() {
        "forward" => RepairCells::Forward,
        "assigned" => RepairCells::Assigned,
        other => anyhow::bail!("--cells must be forward or assigned, not {other:?}"),
    };
    let opt = SimRepairOptions {
        seed: a.seed,
        aii_step: a.aii_step,
        cells,
        repair: RepairOptions {
            poisson: PoissonOptions { depth: a.depth, ..PoissonOptions::default() },
            ..RepairOptions::default()
        },
        ..SimRepairOptions::default()
    };
    let t0 = std::time::Instant::now();
    let out = repair_run(&a.sim_dir, &opt).with_context(|| format!("repair pass in {}", a.sim_dir.display()))?;
    println!("(SYNTHETIC scores)");
    println!(
        "frame  ALP          RFG (both feet)  left foot from  right foot from  subischial mm before -> after   foot mm ALP / RFG -> after"
    );
    for k in &out.keyframes {
        println!(
            "f{:02}    {:12} {:16} {:15} {:15} {:8.2} -> {:8.2}            {:7.2} / {:7.2} -> {:7.2}",
            k.frame,
            k.alp,
            k.rfg,
            k.rfg_left,
            k.rfg_right,
            k.alp_subischial,
            k.repaired_subischial,
            k.alp_foot,
            k.rfg_foot,
            k.repaired_foot
        );
    }
    println!(
        "repaired {} cells in {:.1} s; wrote foot_scores.csv, repaired.csv, repair.csv in {}",
        out.cells,
        t0.elapsed().as_secs_f64(),
        a.sim_dir.display()
    );
    Ok(())
}
