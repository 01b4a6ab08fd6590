//! The `--executor` options shared by the subcommands that fan out jobs.

use gaitrig_exec::{ExecutorConfig, Overrides};
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::AtomicBool;

/// Where the jobs run; each option overrides the configuration's `[executor]`.
#[derive(Debug, Clone, clap::Args)]
pub struct ExecutorArgs {
    /// `local` (this machine) or `slurm` (a job array).
    #[arg(long)]
    executor: Option<gaitrig_exec::ExecutorKind>,
    /// Local: parallel jobs (default: one per core).
    #[arg(long)]
    workers: Option<usize>,
    /// Slurm: a directory every compute node mounts at the same path.
    #[arg(long)]
    shared_dir: Option<PathBuf>,
    /// Slurm: partition.
    #[arg(long)]
    partition: Option<String>,
    /// Slurm: account.
    #[arg(long)]
    account: Option<String>,
    /// Slurm: time limit per array task (e.g. 01:00:00).
    #[arg(long)]
    time: Option<String>,
    /// Slurm: memory per task (e.g. 8G).
    #[arg(long)]
    mem: Option<String>,
    /// Slurm: CPUs per task.
    #[arg(long)]
    cpus_per_task: Option<u32>,
    /// Slurm: generic resources per task (e.g. gpu:1).
    #[arg(long)]
    gres: Option<String>,
    /// Slurm: at most this many array tasks at once.
    #[arg(long)]
    throttle: Option<u32>,
    /// Slurm: jobs per array task.
    #[arg(long)]
    jobs_per_task: Option<usize>,
    /// Slurm: seconds between two `squeue` polls (at least 0.5).
    #[arg(long)]
    poll_interval_s: Option<f64>,
}

impl ExecutorArgs {
    /// The executor: the configuration file's `[executor]` (if any) with these overrides.
    pub fn resolve(&self, config: Option<(&str, &Path)>) -> anyhow::Result<ExecutorConfig> {
        let (file, what) = match config {
            Some((text, path)) => (gaitrig::stage::sweep::executor_from_toml(text, path)?, path.display().to_string()),
            None => (None, "the command line".to_string()),
        };
        let o = Overrides {
            kind: self.executor,
            workers: self.workers,
            shared_dir: self.shared_dir.clone(),
            partition: self.partition.clone(),
            account: self.account.clone(),
            time: self.time.clone(),
            mem: self.mem.clone(),
            cpus_per_task: self.cpus_per_task,
            gres: self.gres.clone(),
            throttle: self.throttle,
            jobs_per_task: self.jobs_per_task,
            poll_interval_s: self.poll_interval_s,
        };
        Ok(file.unwrap_or_default().with(&o, &what)?)
    }
}

/// A flag that SIGINT and SIGTERM set, so that an executor cancels its jobs.
pub fn cancel_on_signals() -> anyhow::Result<Arc<AtomicBool>> {
    let flag = Arc::new(AtomicBool::new(false));
    for sig in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        signal_hook::flag::register(sig, Arc::clone(&flag))?;
    }
    Ok(flag)
}
