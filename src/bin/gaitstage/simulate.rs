//! `gaitstage simulate --out DIR [--seed S] [--meshes]`.

use gaitrig::sim::simulate::{SimOptions, run as sim_run};
use std::path::PathBuf;

/// Arguments.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// Output directory.
    #[arg(long)]
    out: PathBuf,
    /// Seed of the synthetic reconstruction model.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Also write the synthetic reconstructed meshes (of --mesh-cameras).
    #[arg(long)]
    meshes: bool,
    /// Cameras whose reconstructed meshes --meshes writes.
    #[arg(long, value_delimiter = ',', default_value = "a000_h0.4,a090_h0.4,a180_h0.4,a270_h0.4")]
    mesh_cameras: Vec<String>,
}

pub fn run(a: Args) -> anyhow::Result<()> {
    let opt = SimOptions {
        seed: a.seed,
        mesh_cameras: if a.meshes { a.mesh_cameras } else { Vec::new() },
        ..SimOptions::default()
    };
    let t0 = std::time::Instant::now();
    let m = sim_run(&a.out, &opt)?;
    println!(
        "SYNTHETIC simulation: {} cameras x {} keyframes scored in {:.1} s; wrote {}",
        m.cameras.len(),
        m.frames(),
        t0.elapsed().as_secs_f64(),
        a.out.display()
    );
    Ok(())
}
