//! `gaitstage`: the offline mesh-and-gait stage. One file per subcommand.

mod detector;
mod evaluate;
mod executor;
mod gait;
mod hull;
mod markerless;
mod merge;
mod run;
mod select;
mod simulate;
mod task;
mod viz;

use clap::{Parser, Subcommand};

#[derive(Debug, Parser)]
#[command(
    name = "gaitstage",
    version,
    about = "gaitrig offline stage: simulation, mesh scoring, camera selection, gait analysis"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Simulate the digital actor and the SYNTHETIC score matrix, or (--ara
    /// blazepose, --ara-config) score rendered views with a real reconstructor.
    Simulate(simulate::Args),
    /// C2C evaluation score of a mesh against a reference.
    Evaluate(evaluate::Args),
    /// The camera-selection framework on a score matrix.
    Select(select::Args),
    /// Gait analysis of a mesh sequence and/or keypoints: events, phases,
    /// joint angles, spatio-temporal parameters, plots, C3D and OpenSim files.
    Gait(gait::GaitArgs),
    /// The stage as a process: framesets from a recording (--recording), the
    /// running rig (--live) or videos (--videos), or 2D keypoints made
    /// elsewhere (--pose-json); markerless 3D keypoints (or, with --synthetic
    /// or --ara-config, an avatar reconstruction per keyframe), and the gait
    /// report.
    Run(Box<run::RunArgs>),
    /// Mesh repair: the legs of one mesh joined with the feet of another (ICP + Poisson).
    Merge(merge::Args),
    /// Mesh repair pass over a simulation directory: writes repaired.csv for select --reverse-scores.
    Repair(merge::RepairArgs),
    /// One array task of a sweep on a cluster (run by the sweep's Slurm batch script).
    Task(task::Args),
}

fn main() -> std::process::ExitCode {
    tracing_subscriber::fmt()
        .with_env_filter(tracing_subscriber::EnvFilter::try_from_default_env().unwrap_or_else(|_| "info".into()))
        .with_writer(std::io::stderr)
        .init();
    gaitrig::publish::quiet_iceoryx2();
    let r = match Cli::parse().command {
        Command::Task(a) => return task::run(a),
        Command::Simulate(a) => simulate::run(a),
        Command::Evaluate(a) => evaluate::run(a),
        Command::Select(a) => select::run(a),
        Command::Gait(a) => gait::run(a),
        Command::Run(a) => run::run(*a),
        Command::Merge(a) => merge::run(a),
        Command::Repair(a) => merge::run_repair(a),
    };
    match r {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("Error: {e:#}");
            std::process::ExitCode::FAILURE
        }
    }
}
