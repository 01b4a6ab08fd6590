//! `gaitstage`: the offline mesh-and-gait stage.

mod gait;

use clap::{Parser, Subcommand};

#[derive(Debug, Parser)]
#[command(
    name = "gaitstage",
    version,
    about = "gaitrig offline stage: meshes, camera selection, gait analysis"
)]
struct Cli {
    #[command(subcommand)]
    cmd: Cmd,
}

#[derive(Debug, Subcommand)]
enum Cmd {
    /// Gait analysis of a mesh sequence and/or keypoints: events, phases,
    /// joint angles, spatio-temporal parameters, plots, C3D and OpenSim files.
    Gait(gait::GaitArgs),
}

fn main() -> anyhow::Result<()> {
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env().unwrap_or_else(|_| "info".into()),
        )
        .with_writer(std::io::stderr)
        .init();
    let cli = Cli::parse();
    match cli.cmd {
        Cmd::Gait(a) => gait::run(a),
    }
}
