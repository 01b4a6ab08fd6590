//! Executors for the stage's job-based steps: a list of independent jobs
//! (reconstruct keyframe `i`, score view `i` of the selection sweep, ...) run
//! either on this machine's cores ([`ExecutorConfig::Local`]) or on a Slurm
//! cluster as one job array ([`ExecutorConfig::Slurm`]).
//!
//! Both run every job through the caller's own [`Jobs::run`]: on a cluster
//! the array tasks are `gaitstage task --sweep DIR --task N`, which rebuilds
//! the same [`Jobs`] from the sweep directory and runs task `N`'s chunk with
//! [`run_task`]. A job writes its result atomically and [`Jobs::done`] says
//! whether it is there, so a task that is requeued, run twice or restarted
//! redoes nothing that finished, and corrupts nothing.
//!
//! The sweep directory ([`SweepDir`]) holds what the tasks read and write:
//! the caller's manifest, the job results, the batch script, the Slurm logs
//! and `slurm/state.json` (the submitted arrays), so a stage that is
//! restarted finds its array instead of submitting twice.
//!
//! ```
//! use gaitrig_exec::{execute, ExecutorConfig, Jobs, Progress, SweepDir, TaskCommand};
//! use std::sync::atomic::AtomicBool;
//! # fn main() -> Result<(), Box<dyn std::error::Error>> {
//! struct Squares(std::path::PathBuf);
//! impl Jobs for Squares {
//!     fn count(&self) -> usize { 5 }
//!     fn done(&self, i: usize) -> bool { self.0.join(format!("{i}")).exists() }
//!     fn run(&self, i: usize) -> Result<(), gaitrig_exec::BoxError> {
//!         gaitrig_exec::write_atomic(&self.0.join(format!("{i}")), format!("{}", i * i).as_bytes())?;
//!         Ok(())
//!     }
//! }
//! let tmp = tempfile::tempdir()?;
//! let dir = SweepDir::create(tmp.path())?;
//! let jobs = Squares(dir.results());
//! let task = TaskCommand(vec!["unused-locally".into()]);
//! let report = execute(&ExecutorConfig::local(2), &jobs, &dir, &task, &Progress::hidden(), &AtomicBool::new(false))?;
//! assert_eq!(report.done, 5);
//! assert!(report.failed.is_empty());
//! # Ok(()) }
//! ```
//!
//! Layer: it imports no other gaitrig crate and knows nothing of what a job does. It
//! may not import the capture layer, the simulation, the gait analysis or the
//! stage.

pub mod local;
pub mod slurm;

use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};
use std::sync::atomic::AtomicBool;

pub use slurm::SlurmConfig;

/// Any error, boxed (a job's own error type is the caller's).
pub type BoxError = Box<dyn std::error::Error + Send + Sync + 'static>;

/// Format version of `slurm/state.json` and of the sweep directory layout.
pub const SWEEP_FORMAT_VERSION: u32 = 1;

/// A list of independent jobs, numbered `0..count()`.
pub trait Jobs: Sync {
    /// How many jobs.
    fn count(&self) -> usize;
    /// Whether job `i`'s result is already there (written atomically).
    fn done(&self, i: usize) -> bool;
    /// Runs job `i` and writes its result atomically.
    fn run(&self, i: usize) -> Result<(), BoxError>;
}

/// `[executor]` of the stage configuration.
///
/// ```toml
/// [executor]
/// kind = "slurm"                 # or "local" (default), with `workers = N`
/// partition = "gpu"
/// account = "gaitlab"
/// time = "02:00:00"
/// mem = "16G"
/// cpus_per_task = 4
/// gres = "gpu:1"
/// throttle = 8                   # at most 8 array tasks at once (sbatch --array=...%8)
/// jobs_per_task = 10
/// shared_dir = "/cluster/shared/gaitrig"
/// ```
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum ExecutorConfig {
    /// This machine: `workers` threads (default: one per core).
    Local {
        /// Parallel jobs.
        #[serde(default)]
        workers: Option<usize>,
    },
    /// A Slurm job array.
    Slurm(SlurmConfig),
}

impl Default for ExecutorConfig {
    fn default() -> ExecutorConfig {
        ExecutorConfig::Local { workers: None }
    }
}

impl ExecutorConfig {
    /// The local executor with `workers` parallel jobs.
    pub fn local(workers: usize) -> ExecutorConfig {
        ExecutorConfig::Local { workers: Some(workers) }
    }

    /// A short name for logs and reports (`local`, `slurm`).
    pub fn name(&self) -> &'static str {
        match self {
            ExecutorConfig::Local { .. } => "local",
            ExecutorConfig::Slurm(_) => "slurm",
        }
    }

    /// Checks the settings; `what` names them in the message (a file, `--executor`).
    pub fn validate(&self, what: &str) -> Result<(), ExecError> {
        let bad = |field: &'static str, reason: String| ExecError::Config { field, reason, what: what.to_string() };
        match self {
            ExecutorConfig::Local { workers: Some(0) } => Err(bad("executor.workers", "must be at least 1".into())),
            ExecutorConfig::Local { .. } => Ok(()),
            ExecutorConfig::Slurm(s) => s.validate().map_err(|(f, r)| bad(f, r)),
        }
    }
}

/// The command line of one array task, without `--task N` (which the batch
/// script appends): e.g. `gaitstage task --sweep DIR`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct TaskCommand(pub Vec<String>);

/// Why an executor stopped.
#[derive(Debug, thiserror::Error)]
pub enum ExecError {
    /// A setting is wrong.
    #[error("{field}: {reason} ({what})")]
    Config {
        /// The setting.
        field: &'static str,
        /// What is wrong.
        reason: String,
        /// Where it was set.
        what: String,
    },
    /// The sweep directory could not be read or written.
    #[error("sweep directory: {source}: {}", path.display())]
    Io {
        /// The OS error.
        source: std::io::Error,
        /// The file.
        path: PathBuf,
    },
    /// A Slurm command is not installed.
    #[error(
        "{program} not found: install Slurm's client tools (Debian: slurm-client) or use [executor] kind = \"local\""
    )]
    SlurmMissing {
        /// The program.
        program: &'static str,
    },
    /// A Slurm command failed to run.
    #[error("cannot run {program}")]
    SlurmSpawn {
        /// The program.
        program: &'static str,
        /// The OS error.
        source: std::io::Error,
    },
    /// The partition does not exist.
    #[error("Slurm has no partition {partition:?} (sbatch: {stderr})")]
    NoPartition {
        /// The configured partition.
        partition: String,
        /// What sbatch said.
        stderr: String,
    },
    /// Slurm refused the submission.
    #[error("sbatch refused the job array: {stderr}")]
    Refused {
        /// What sbatch said.
        stderr: String,
    },
    /// A Slurm query gave output this version cannot read.
    #[error("cannot read {program} output {line:?}")]
    Parse {
        /// The program.
        program: &'static str,
        /// The line.
        line: String,
    },
    /// The tasks cannot see the sweep directory.
    #[error(
        "the array tasks cannot see the sweep directory (is [executor] shared_dir on a filesystem the compute nodes mount?): {}",
        path.display()
    )]
    NotShared {
        /// The sweep directory.
        path: PathBuf,
    },
    /// Ctrl-C or SIGTERM: the array was cancelled.
    #[error("cancelled; Slurm jobs {job_ids:?} were cancelled")]
    Cancelled {
        /// The cancelled array job ids (empty for the local executor).
        job_ids: Vec<u64>,
    },
}

/// A job that failed for good.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Failure {
    /// The job.
    pub job: usize,
    /// Its Slurm job id (the array task's own), when it ran on Slurm.
    pub slurm_job_id: Option<u64>,
    /// The Slurm task state (`FAILED`, `TIMEOUT`, ...), or `error` locally.
    pub state: String,
    /// Exit code (Slurm's `ExitCode`, `code:signal`), when known.
    pub exit_code: Option<String>,
    /// The error, or the tail of the task's log.
    pub message: String,
}

/// What an executor did.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct Report {
    /// Which executor (`local`, `slurm`).
    pub executor: String,
    /// Jobs in all.
    pub jobs: usize,
    /// Jobs whose result is there at the end (including those done before).
    pub done: usize,
    /// Jobs already done when this run started (resumed).
    pub resumed: usize,
    /// Jobs that failed for good.
    pub failed: Vec<Failure>,
    /// Slurm arrays submitted by this run (job ids).
    pub submitted: Vec<u64>,
    /// Array tasks submitted again after failing.
    pub resubmitted_tasks: usize,
    /// Wall time, s.
    pub seconds: f64,
}

/// The sweep directory's layout.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct SweepDir {
    root: PathBuf,
}

impl SweepDir {
    /// Creates (or reopens) a sweep directory and its subdirectories.
    pub fn create(root: &Path) -> Result<SweepDir, ExecError> {
        let d = SweepDir { root: root.to_path_buf() };
        for p in [d.results(), d.logs(), d.slurm_dir()] {
            std::fs::create_dir_all(&p).map_err(|source| ExecError::Io { source, path: p.clone() })?;
        }
        Ok(d)
    }

    /// Opens an existing sweep directory (what an array task does): an error
    /// naming the directory when it is not there.
    pub fn open(root: &Path) -> Result<SweepDir, ExecError> {
        if !root.join("results").is_dir() {
            return Err(ExecError::NotShared { path: root.to_path_buf() });
        }
        Ok(SweepDir { root: root.to_path_buf() })
    }

    /// The directory.
    pub fn root(&self) -> &Path {
        &self.root
    }
    /// Where jobs write their results.
    pub fn results(&self) -> PathBuf {
        self.root.join("results")
    }
    /// Slurm's per-task logs.
    pub fn logs(&self) -> PathBuf {
        self.root.join("logs")
    }
    /// The batch script and the submission state.
    pub fn slurm_dir(&self) -> PathBuf {
        self.root.join("slurm")
    }
}

/// A sweep's manifest file could not be written or read.
#[derive(Debug, thiserror::Error)]
pub enum ManifestError {
    /// Reading or writing the file.
    #[error("sweep manifest: {source}: {}", path.display())]
    Io {
        /// Why.
        source: std::io::Error,
        /// The file.
        path: PathBuf,
    },
    /// Not JSON of the manifest's shape.
    #[error("sweep manifest: {source}: {}", path.display())]
    Json {
        /// Why.
        source: serde_json::Error,
        /// The file.
        path: PathBuf,
    },
    /// Written by another format version (checked before the rest is read).
    #[error("sweep manifest version {found} (this gaitstage reads {expected}): {}", path.display())]
    Version {
        /// The file's `format_version` (0 without one).
        found: u32,
        /// The version this build reads.
        expected: u32,
        /// The file.
        path: PathBuf,
    },
}

/// Writes a manifest as pretty JSON, atomically ([`write_atomic`]).
pub fn write_manifest<T: serde::Serialize>(path: &Path, manifest: &T) -> Result<(), ManifestError> {
    let bytes =
        serde_json::to_vec_pretty(manifest).map_err(|source| ManifestError::Json { source, path: path.into() })?;
    write_atomic(path, &bytes).map_err(|source| ManifestError::Io { source, path: path.into() })
}

/// Reads a manifest whose top-level `format_version` must be `expected`; the
/// version is checked first, so a file of another version is named as such
/// rather than as malformed.
pub fn read_manifest<T: serde::de::DeserializeOwned>(path: &Path, expected: u32) -> Result<T, ManifestError> {
    #[derive(serde::Deserialize)]
    struct Version {
        #[serde(default)]
        format_version: u32,
    }
    let text = std::fs::read(path).map_err(|source| ManifestError::Io { source, path: path.into() })?;
    let json = |source| ManifestError::Json { source, path: path.into() };
    let v: Version = serde_json::from_slice(&text).map_err(json)?;
    if v.format_version != expected {
        return Err(ManifestError::Version { found: v.format_version, expected, path: path.into() });
    }
    serde_json::from_slice(&text).map_err(json)
}

/// Writes a file atomically: to a temporary file in the same directory, then
/// renamed over the target, so a reader (or a requeued task) sees either the
/// old file or the whole new one.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> std::io::Result<()> {
    use std::io::Write;
    let dir = path.parent().unwrap_or(Path::new("."));
    let mut tmp = tempfile::NamedTempFile::new_in(dir)?;
    tmp.write_all(bytes)?;
    tmp.as_file().sync_all()?;
    tmp.persist(path).map_err(|e| e.error)?;
    Ok(())
}

/// Progress of a run: a terminal bar, or nothing.
#[derive(Debug)]
pub struct Progress {
    bar: Option<indicatif::ProgressBar>,
}

impl Progress {
    /// A progress bar on stderr for `what`.
    pub fn bar(what: &str) -> Progress {
        let bar = indicatif::ProgressBar::new(0);
        if let Ok(style) = indicatif::ProgressStyle::with_template("{prefix} [{bar:30}] {pos}/{len} {msg}") {
            bar.set_style(style.progress_chars("=> "));
        }
        bar.set_prefix(what.to_string());
        Progress { bar: Some(bar) }
    }

    /// No output.
    pub fn hidden() -> Progress {
        Progress { bar: None }
    }

    fn set(&self, done: usize, total: usize, msg: String) {
        if let Some(b) = &self.bar {
            b.set_length(total as u64);
            b.set_position(done as u64);
            b.set_message(msg);
        }
    }

    fn finish(&self) {
        if let Some(b) = &self.bar {
            b.finish();
        }
    }
}

/// The jobs of array task `task`: `[task * per_task, (task + 1) * per_task)`, cut at `count`.
pub fn task_jobs(task: usize, per_task: usize, count: usize) -> std::ops::Range<usize> {
    let per = per_task.max(1);
    (task * per).min(count)..((task + 1) * per).min(count)
}

/// Number of array tasks for `count` jobs of `per_task` each.
pub fn task_count(count: usize, per_task: usize) -> usize {
    count.div_ceil(per_task.max(1))
}

/// Runs the jobs: on this machine or as a Slurm array, per `config`; jobs
/// already done are skipped. `cancel` set (by a signal handler) stops it:
/// locally after the running jobs, on Slurm by cancelling the array.
pub fn execute(
    config: &ExecutorConfig,
    jobs: &dyn Jobs,
    dir: &SweepDir,
    task: &TaskCommand,
    progress: &Progress,
    cancel: &AtomicBool,
) -> Result<Report, ExecError> {
    let t0 = std::time::Instant::now();
    let mut r = match config {
        ExecutorConfig::Local { workers } => local::run(jobs, workers.unwrap_or_else(num_cpus), progress, cancel)?,
        ExecutorConfig::Slurm(s) => slurm::run(s, jobs, dir, task, progress, cancel)?,
    };
    progress.finish();
    r.executor = config.name().to_string();
    r.seconds = t0.elapsed().as_secs_f64();
    Ok(r)
}

fn num_cpus() -> usize {
    std::thread::available_parallelism().map_or(1, |n| n.get())
}

/// What an array task does: runs the jobs of its chunk that are not done yet
/// (so a requeued or repeated task redoes nothing), each through
/// [`Jobs::run`]; returns the failures (the task then exits non-zero so
/// Slurm counts it failed and the stage resubmits it).
pub fn run_task(jobs: &dyn Jobs, task: usize, per_task: usize) -> Vec<(usize, BoxError)> {
    let mut failed = Vec::new();
    for i in task_jobs(task, per_task, jobs.count()) {
        if jobs.done(i) {
            continue;
        }
        if let Err(e) = jobs.run(i) {
            failed.push((i, e));
        }
    }
    failed
}

/// Which executor runs the jobs, as the command line names it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ExecutorKind {
    /// This machine's threads.
    Local,
    /// A Slurm job array.
    Slurm,
}

impl std::str::FromStr for ExecutorKind {
    type Err = ExecError;

    fn from_str(s: &str) -> Result<Self, ExecError> {
        match s {
            "local" => Ok(ExecutorKind::Local),
            "slurm" => Ok(ExecutorKind::Slurm),
            _ => Err(ExecError::Config {
                field: "executor.kind",
                reason: format!("{s:?} is neither \"local\" nor \"slurm\""),
                what: "the command line".into(),
            }),
        }
    }
}

/// Command-line overrides of `[executor]` (each `None` keeps the file's).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Overrides {
    /// `local` or `slurm`.
    pub kind: Option<ExecutorKind>,
    /// Local: parallel jobs.
    pub workers: Option<usize>,
    /// Slurm: the shared directory.
    pub shared_dir: Option<PathBuf>,
    /// Slurm: `--partition`.
    pub partition: Option<String>,
    /// Slurm: `--account`.
    pub account: Option<String>,
    /// Slurm: `--time`.
    pub time: Option<String>,
    /// Slurm: `--mem`.
    pub mem: Option<String>,
    /// Slurm: `--cpus-per-task`.
    pub cpus_per_task: Option<u32>,
    /// Slurm: `--gres`.
    pub gres: Option<String>,
    /// Slurm: the `%N` throttle.
    pub throttle: Option<u32>,
    /// Slurm: jobs per array task.
    pub jobs_per_task: Option<usize>,
    /// Slurm: seconds between two `squeue` polls.
    pub poll_interval_s: Option<f64>,
}

impl ExecutorConfig {
    /// The configuration with the command line's overrides applied and
    /// checked; `what` names the configuration file for messages.
    pub fn with(self, o: &Overrides, what: &str) -> Result<ExecutorConfig, ExecError> {
        let bad = |field: &'static str, reason: String| ExecError::Config { field, reason, what: what.to_string() };
        let mut c = match (o.kind, self) {
            (None, c) => c,
            (Some(ExecutorKind::Local), c @ ExecutorConfig::Local { .. }) => c,
            (Some(ExecutorKind::Local), ExecutorConfig::Slurm(_)) => ExecutorConfig::default(),
            (Some(ExecutorKind::Slurm), c @ ExecutorConfig::Slurm(_)) => c,
            (Some(ExecutorKind::Slurm), ExecutorConfig::Local { .. }) => match &o.shared_dir {
                Some(d) => ExecutorConfig::Slurm(SlurmConfig::new(d.clone())),
                None => {
                    return Err(bad(
                        "executor.shared_dir",
                        "the Slurm executor needs a shared directory (--shared-dir or [executor] shared_dir)".into(),
                    ));
                }
            },
        };
        match &mut c {
            ExecutorConfig::Local { workers } => {
                if o.workers.is_some() {
                    *workers = o.workers;
                }
            }
            ExecutorConfig::Slurm(s) => {
                let set = |dst: &mut Option<String>, v: &Option<String>| {
                    if v.is_some() {
                        dst.clone_from(v);
                    }
                };
                if let Some(d) = &o.shared_dir {
                    s.shared_dir = d.clone();
                }
                set(&mut s.partition, &o.partition);
                set(&mut s.account, &o.account);
                set(&mut s.time, &o.time);
                set(&mut s.mem, &o.mem);
                set(&mut s.gres, &o.gres);
                s.cpus_per_task = o.cpus_per_task.or(s.cpus_per_task);
                s.throttle = o.throttle.or(s.throttle);
                if let Some(j) = o.jobs_per_task {
                    s.jobs_per_task = j;
                }
                if let Some(p) = o.poll_interval_s {
                    s.poll_interval_s = p;
                }
            }
        }
        c.validate(what)?;
        Ok(c)
    }
}

/// An error and its sources, `: `-separated.
pub fn error_chain(e: &(dyn std::error::Error + 'static)) -> String {
    let mut s = e.to_string();
    let mut cur = e.source();
    while let Some(c) = cur {
        let t = c.to_string();
        if !s.ends_with(&t) {
            s.push_str(": ");
            s.push_str(&t);
        }
        cur = c.source();
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    proptest! {
        #[test]
        fn tasks_cover_every_job_once(count in 0usize..500, per in 1usize..40) {
            let mut seen = vec![0u8; count];
            for t in 0..task_count(count, per) {
                for i in task_jobs(t, per, count) {
                    seen[i] += 1;
                }
            }
            prop_assert!(seen.iter().all(|&n| n == 1));
            prop_assert!(task_jobs(task_count(count, per), per, count).is_empty());
        }
    }

    #[test]
    fn executor_config_from_toml() {
        #[derive(Deserialize)]
        struct F {
            executor: ExecutorConfig,
        }
        let f: F = toml::from_str("[executor]\nkind = \"local\"\nworkers = 3\n").unwrap();
        assert_eq!(f.executor, ExecutorConfig::local(3));
        let f: F = toml::from_str(
            "[executor]\nkind = \"slurm\"\npartition = \"gpu\"\ngres = \"gpu:1\"\nthrottle = 4\nshared_dir = \"/shared/x\"\n",
        )
        .unwrap();
        let ExecutorConfig::Slurm(s) = &f.executor else { panic!("slurm") };
        assert_eq!(s.partition.as_deref(), Some("gpu"));
        assert_eq!(s.throttle, Some(4));
        assert!(toml::from_str::<F>("[executor]\nkind = \"pbs\"\n").is_err());
        assert!(toml::from_str::<F>("[executor]\nkind = \"local\"\nworkerz = 3\n").is_err());
        let e = ExecutorConfig::local(0).validate("stage.toml").unwrap_err().to_string();
        assert!(e.starts_with("executor.workers:") && e.ends_with("(stage.toml)"), "{e}");
    }

    #[test]
    fn atomic_write_replaces_whole_files() {
        let d = tempfile::tempdir().unwrap();
        let p = d.path().join("r.json");
        write_atomic(&p, b"first").unwrap();
        write_atomic(&p, b"second, longer").unwrap();
        assert_eq!(std::fs::read(&p).unwrap(), b"second, longer");
        assert_eq!(std::fs::read_dir(d.path()).unwrap().count(), 1, "no temporary file left");
    }

    #[test]
    fn a_task_skips_done_jobs_and_reports_failures() {
        struct J(std::sync::Mutex<Vec<usize>>);
        impl Jobs for J {
            fn count(&self) -> usize {
                10
            }
            fn done(&self, i: usize) -> bool {
                i == 4
            }
            fn run(&self, i: usize) -> Result<(), BoxError> {
                self.0.lock().unwrap().push(i);
                if i == 5 { Err("job 5 broke".into()) } else { Ok(()) }
            }
        }
        let j = J(Default::default());
        let failed = run_task(&j, 1, 3);
        assert_eq!(*j.0.lock().unwrap(), vec![3, 5]);
        assert_eq!(failed.len(), 1);
        assert_eq!(failed[0].0, 5);
    }
}
