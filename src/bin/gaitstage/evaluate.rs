//! `gaitstage evaluate --mesh A --reference B [--region R] [--k N] [--json]`.

use anyhow::Context;
use gaitrig::mesh::io::read_mesh;
use gaitrig::mesh::metric::{C2cOptions, Reference, Region, RegionFilter, c2c_region};
use std::path::PathBuf;

/// Arguments.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// The compared mesh (PLY or OBJ).
    #[arg(long)]
    mesh: PathBuf,
    /// The reference mesh (PLY or OBJ).
    #[arg(long)]
    reference: PathBuf,
    /// Region: full, subischial or foot (from the reference's extent).
    #[arg(long, default_value = "full")]
    region: Region,
    /// Neighbours of the local model.
    #[arg(long, default_value_t = 12)]
    k: usize,
    /// Print JSON.
    #[arg(long)]
    json: bool,
}

pub fn run(a: Args) -> anyhow::Result<()> {
    let region = a.region;
    let comp = read_mesh(&a.mesh)?;
    let refm = read_mesh(&a.reference)?;
    let filter = RegionFilter::from_extent(region, &refm.vertices);
    let r = Reference::new(&refm.vertices).with_context(|| format!("reference {}", a.reference.display()))?;
    let t0 = std::time::Instant::now();
    let s = c2c_region(&comp.vertices, &r, &filter, &C2cOptions { k: a.k, ..C2cOptions::default() })
        .with_context(|| format!("comparing {}", a.mesh.display()))?;
    let secs = t0.elapsed().as_secs_f64();
    if a.json {
        let mut v = serde_json::to_value(s)?;
        v["region"] = region.name().into();
        v["k"] = a.k.into();
        v["seconds"] = secs.into();
        println!("{}", serde_json::to_string_pretty(&v)?);
    } else {
        println!(
            "C2C HF ({} region, k = {}), {} points: mean {:.3} mm, RMS {:.3} mm, max {:.3} mm, p50 {:.3} mm, p95 {:.3} mm, p99 {:.3} mm ({:.3} s)",
            region.name(),
            a.k,
            s.points,
            s.mean_mm,
            s.rms_mm,
            s.max_mm,
            s.p50_mm,
            s.p95_mm,
            s.p99_mm,
            secs
        );
    }
    Ok(())
}
