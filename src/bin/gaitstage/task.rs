//! `gaitstage task --sweep DIR --task N`: one Slurm array task of a sweep
//! (what the sweep's batch script runs on a compute node).

use gaitrig::stage::sweep::{SweepError, run_task_in};
use gaitrig_exec::slurm::{NOT_SHARED_EXIT, NOT_SHARED_MARKER};
use std::path::PathBuf;

/// Arguments.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// The sweep directory (on the cluster's shared filesystem).
    #[arg(long)]
    sweep: PathBuf,
    /// The array task index (`$SLURM_ARRAY_TASK_ID`).
    #[arg(long)]
    task: usize,
}

/// Runs the task; the exit status tells Slurm whether it failed.
pub fn run(a: Args) -> std::process::ExitCode {
    match run_task_in(&a.sweep, a.task) {
        Ok(failed) if failed.is_empty() => std::process::ExitCode::SUCCESS,
        Ok(failed) => {
            for (job, e) in &failed {
                eprintln!("gaitstage task {}: job {job} failed: {}", a.task, gaitrig_exec::error_chain(e.as_ref()));
            }
            std::process::ExitCode::FAILURE
        }
        Err(SweepError::Exec(gaitrig_exec::ExecError::NotShared { path })) => {
            let host = std::fs::read_to_string("/proc/sys/kernel/hostname").unwrap_or_default();
            eprintln!("{NOT_SHARED_MARKER} ({}): {}", host.trim(), path.display());
            std::process::ExitCode::from(NOT_SHARED_EXIT as u8)
        }
        Err(e) => {
            eprintln!("gaitstage task {}: {}", a.task, gaitrig_exec::error_chain(&e));
            std::process::ExitCode::FAILURE
        }
    }
}
