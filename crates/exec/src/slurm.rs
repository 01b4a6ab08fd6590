//! The Slurm executor: one batch script per sweep, submitted as a job array
//! (`sbatch --array=...%N`) whose task `N` runs `gaitstage task --sweep DIR
//! --task N`, i.e. jobs `[N * per_task, (N + 1) * per_task)`.
//!
//! The stage then polls `squeue` every `poll_interval_s` (default 5 s) for
//! the tasks' states, shows pending / running / done / failed, and when no
//! task is left pending or running, looks at the results: array tasks with
//! a job that has no result are submitted again (a new array with just those
//! task indices), up to `max_resubmits` times; those still failing are
//! reported with their Slurm job id, state, exit code and the tail of their
//! log. A cancel (Ctrl-C, SIGTERM) runs `scancel` on every submitted array.
//!
//! `slurm/state.json` in the sweep directory records every submission
//! before the stage waits on it, so a restarted stage attaches to the array
//! that is still running instead of submitting it again.
//!
//! Slurm's default `MaxArraySize` allows task indices up to 1000, so a
//! sweep of more jobs puts several in each task (`jobs_per_task` is raised
//! to fit, and the report says so).
//!
//! The pure parts (script, array specification, `squeue` and `sbatch`
//! parsing, the resubmission rule) are plain functions:
//!
//! ```
//! use gaitrig_exec::slurm::{array_spec, parse_squeue_line, TaskState};
//! assert_eq!(array_spec(&[0, 1, 2, 3, 7, 9, 10], Some(4)), "0-3,7,9-10%4");
//! let t = parse_squeue_line("41|41|40|1|FAILED|NonZeroExitCode").unwrap();
//! assert_eq!((t.array_job_id, t.task, t.state), (40, 1, TaskState::Failed));
//! ```

use crate::{
    ExecError, Failure, Jobs, Progress, Report, SWEEP_FORMAT_VERSION, SweepDir, TaskCommand, task_count, task_jobs,
};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

/// The highest array task index Slurm accepts by default (`MaxArraySize=1001`).
pub const MAX_ARRAY_INDEX: usize = 1000;

/// What an array task prints (and its exit status) when it cannot see the
/// sweep directory.
pub const NOT_SHARED_MARKER: &str = "gaitrig-exec: the sweep directory is not visible on this node";
/// Exit status of an array task that cannot see the sweep directory.
pub const NOT_SHARED_EXIT: i32 = 3;

fn one() -> usize {
    1
}
fn two() -> u32 {
    2
}
fn five() -> f64 {
    5.0
}

/// The Slurm settings of `[executor]` (with `kind = "slurm"`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SlurmConfig {
    /// A directory on a filesystem every compute node mounts at the same
    /// path; each sweep gets a directory inside it.
    pub shared_dir: PathBuf,
    /// `--partition`.
    #[serde(default)]
    pub partition: Option<String>,
    /// `--account`.
    #[serde(default)]
    pub account: Option<String>,
    /// `--time` (Slurm's format: `MM`, `HH:MM:SS`, `D-HH:MM:SS`).
    #[serde(default)]
    pub time: Option<String>,
    /// `--mem` (e.g. `8G`).
    #[serde(default)]
    pub mem: Option<String>,
    /// `--cpus-per-task`.
    #[serde(default)]
    pub cpus_per_task: Option<u32>,
    /// `--gres` (e.g. `gpu:1` for an external GPU reconstructor).
    #[serde(default)]
    pub gres: Option<String>,
    /// At most this many array tasks at once (`--array=...%N`).
    #[serde(default)]
    pub throttle: Option<u32>,
    /// Jobs per array task.
    #[serde(default = "one")]
    pub jobs_per_task: usize,
    /// How often an array task that failed is submitted again.
    #[serde(default = "two")]
    pub max_resubmits: u32,
    /// Seconds between two `squeue` polls (at least 0.5).
    #[serde(default = "five")]
    pub poll_interval_s: f64,
    /// Further `sbatch` options, verbatim.
    #[serde(default)]
    pub extra_args: Vec<String>,
}

impl SlurmConfig {
    /// Settings for a shared directory, everything else Slurm's defaults.
    pub fn new(shared_dir: PathBuf) -> SlurmConfig {
        SlurmConfig {
            shared_dir,
            partition: None,
            account: None,
            time: None,
            mem: None,
            cpus_per_task: None,
            gres: None,
            throttle: None,
            jobs_per_task: 1,
            max_resubmits: 2,
            poll_interval_s: 5.0,
            extra_args: Vec::new(),
        }
    }

    pub(crate) fn validate(&self) -> Result<(), (&'static str, String)> {
        if !self.shared_dir.is_absolute() {
            return Err((
                "executor.shared_dir",
                format!("must be an absolute path, got {}", self.shared_dir.display()),
            ));
        }
        if self.jobs_per_task == 0 {
            return Err(("executor.jobs_per_task", "must be at least 1".into()));
        }
        if self.throttle == Some(0) {
            return Err(("executor.throttle", "must be at least 1".into()));
        }
        if !(self.poll_interval_s >= 0.5 && self.poll_interval_s.is_finite()) {
            return Err(("executor.poll_interval_s", format!("must be at least 0.5 s, got {}", self.poll_interval_s)));
        }
        for (field, v) in [("executor.partition", &self.partition), ("executor.account", &self.account)] {
            if v.as_deref().is_some_and(|s| s.is_empty() || s.contains(char::is_whitespace)) {
                return Err((field, format!("{v:?} is not a Slurm name")));
            }
        }
        Ok(())
    }

    /// Jobs per task for `count` jobs, raised so that task indices stay within [`MAX_ARRAY_INDEX`].
    pub fn per_task(&self, count: usize) -> usize {
        self.jobs_per_task.max(count.div_ceil(MAX_ARRAY_INDEX + 1))
    }
}

/// A Slurm job state, as far as the executor cares.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum TaskState {
    /// Waiting to run (or requeued).
    Pending,
    /// Running (or completing).
    Running,
    /// Exited 0.
    Completed,
    /// Exited non-zero, could not launch, node failure, out of memory.
    Failed,
    /// Hit its time limit.
    Timeout,
    /// Cancelled.
    Cancelled,
}

impl TaskState {
    /// Slurm's state name to ours (`None` for a name this version does not know).
    pub fn from_slurm(s: &str) -> Option<TaskState> {
        let base = s.split_whitespace().next().unwrap_or("");
        Some(match base {
            "PENDING" | "REQUEUED" | "REQUEUE_HOLD" | "REQUEUE_FED" | "RESV_DEL_HOLD" | "SUSPENDED" | "STOPPED" => {
                TaskState::Pending
            }
            "RUNNING" | "CONFIGURING" | "COMPLETING" | "RESIZING" | "SIGNALING" | "STAGE_OUT" => TaskState::Running,
            "COMPLETED" => TaskState::Completed,
            "FAILED" | "NODE_FAIL" | "BOOT_FAIL" | "OUT_OF_MEMORY" | "PREEMPTED" | "DEADLINE" | "SPECIAL_EXIT" => {
                TaskState::Failed
            }
            "TIMEOUT" => TaskState::Timeout,
            "CANCELLED" => TaskState::Cancelled,
            _ => return None,
        })
    }

    /// Pending or running.
    pub fn active(self) -> bool {
        matches!(self, TaskState::Pending | TaskState::Running)
    }
}

/// One array task as `squeue` reports it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct TaskRecord {
    /// The task's own job id.
    pub job_id: u64,
    /// The array's job id.
    pub array_job_id: u64,
    /// The task index.
    pub task: usize,
    /// Its state.
    pub state: TaskState,
    /// Slurm's reason (why pending, or why it failed).
    pub reason: String,
}

/// The `squeue` output format [`parse_squeue_line`] reads:
/// `%i|%A|%F|%K|%T|%r` (id, job id, array job id, task index, state, reason).
pub const SQUEUE_FORMAT: &str = "%i|%A|%F|%K|%T|%r";

/// Parses one line of `squeue -h -r -t all -o '%i|%A|%F|%K|%T|%r'`; `None`
/// for a line that is not an array task of a known state.
pub fn parse_squeue_line(line: &str) -> Option<TaskRecord> {
    let f: Vec<&str> = line.trim().split('|').collect();
    if f.len() < 6 {
        return None;
    }
    Some(TaskRecord {
        job_id: f[1].trim().parse().ok()?,
        array_job_id: f[2].trim().parse().ok()?,
        task: f[3].trim().parse().ok()?,
        state: TaskState::from_slurm(f[4].trim())?,
        reason: f[5].trim().to_string(),
    })
}

/// `sbatch --array` for these task indices (sorted, deduplicated), with the
/// `%N` throttle: runs of consecutive indices as ranges.
pub fn array_spec(tasks: &[usize], throttle: Option<u32>) -> String {
    let mut t = tasks.to_vec();
    t.sort_unstable();
    t.dedup();
    let mut parts = Vec::new();
    let mut i = 0;
    while i < t.len() {
        let mut j = i;
        while j + 1 < t.len() && t[j + 1] == t[j] + 1 {
            j += 1;
        }
        parts.push(if j > i { format!("{}-{}", t[i], t[j]) } else { t[i].to_string() });
        i = j + 1;
    }
    let mut s = parts.join(",");
    if let Some(n) = throttle {
        s.push_str(&format!("%{n}"));
    }
    s
}

/// Quotes a word for bash (single quotes, `'` as `'\''`).
pub fn shell_quote(s: &str) -> String {
    if !s.is_empty() && s.chars().all(|c| c.is_ascii_alphanumeric() || "-_./=:,+@%".contains(c)) {
        return s.to_string();
    }
    format!("'{}'", s.replace('\'', r"'\''"))
}

/// The batch script of a sweep: the `#SBATCH` options from the
/// configuration, and the task command with `--task $SLURM_ARRAY_TASK_ID`.
pub fn batch_script(cfg: &SlurmConfig, dir: &SweepDir, task: &TaskCommand, name: &str, per_task: usize) -> String {
    let mut s = String::from("#!/bin/bash\n");
    s.push_str(&format!("# gaitrig sweep, format {SWEEP_FORMAT_VERSION}: each array task runs {per_task} job(s)\n"));
    let mut opt = |k: &str, v: &str| s.push_str(&format!("#SBATCH --{k}={v}\n"));
    opt("job-name", name);
    opt("output", &dir.logs().join("%A_%a.out").display().to_string());
    opt("chdir", &dir.root().display().to_string());
    opt("open-mode", "append");
    for (k, v) in [
        ("partition", &cfg.partition),
        ("account", &cfg.account),
        ("time", &cfg.time),
        ("mem", &cfg.mem),
        ("gres", &cfg.gres),
    ] {
        if let Some(v) = v {
            opt(k, v);
        }
    }
    if let Some(c) = cfg.cpus_per_task {
        opt("cpus-per-task", &c.to_string());
    }
    s.push_str("set -u\n");
    s.push_str("echo \"gaitrig task $SLURM_ARRAY_TASK_ID (job $SLURM_JOB_ID, restart ${SLURM_RESTART_COUNT:-0}) on $(hostname)\"\n");
    let words: Vec<String> = task.0.iter().map(|w| shell_quote(w)).collect();
    s.push_str(&format!("exec {} --task \"$SLURM_ARRAY_TASK_ID\"\n", words.join(" ")));
    s
}

/// Reads the job id `sbatch --parsable` printed (`ID` or `ID;cluster`).
pub fn parse_sbatch(stdout: &str) -> Option<u64> {
    stdout.lines().rev().find(|l| !l.trim().is_empty())?.trim().split(';').next()?.parse().ok()
}

/// One submitted array.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Submission {
    /// The array's job id.
    pub job_id: u64,
    /// Its task indices.
    pub tasks: Vec<usize>,
}

/// `slurm/state.json`: what this sweep submitted.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SlurmState {
    /// [`SWEEP_FORMAT_VERSION`].
    pub format_version: u32,
    /// Jobs in the sweep.
    pub jobs: usize,
    /// Jobs per array task.
    pub per_task: usize,
    /// Every submission, oldest first.
    pub submissions: Vec<Submission>,
}

impl SlurmState {
    /// How often task `t` was submitted.
    pub fn attempts(&self, t: usize) -> u32 {
        self.submissions.iter().filter(|s| s.tasks.contains(&t)).count() as u32
    }
}

/// Jobs per array task of the sweep in `dir`, as its submissions recorded
/// (what an array task reads to find its chunk).
pub fn per_task_of(dir: &SweepDir) -> Result<usize, ExecError> {
    let p = state_path(dir);
    load_state(dir)?.map(|s| s.per_task).ok_or(ExecError::Io {
        source: std::io::Error::new(std::io::ErrorKind::NotFound, "no Slurm submission recorded"),
        path: p,
    })
}

fn state_path(dir: &SweepDir) -> PathBuf {
    dir.slurm_dir().join("state.json")
}

fn io(path: &Path) -> impl FnOnce(std::io::Error) -> ExecError + '_ {
    move |source| ExecError::Io { source, path: path.to_path_buf() }
}

fn load_state(dir: &SweepDir) -> Result<Option<SlurmState>, ExecError> {
    let p = state_path(dir);
    match std::fs::read(&p) {
        Ok(b) => serde_json::from_slice(&b)
            .map(Some)
            .map_err(|e| ExecError::Io { source: std::io::Error::other(e), path: p }),
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(None),
        Err(e) => Err(io(&p)(e)),
    }
}

fn save_state(dir: &SweepDir, s: &SlurmState) -> Result<(), ExecError> {
    let p = state_path(dir);
    let bytes = serde_json::to_vec_pretty(s)
        .map_err(|e| ExecError::Io { source: std::io::Error::other(e), path: p.clone() })?;
    crate::write_atomic(&p, &bytes).map_err(io(&p))
}

fn run_cmd(program: &'static str, args: &[String]) -> Result<std::process::Output, ExecError> {
    Command::new(program).args(args).output().map_err(|source| {
        if source.kind() == std::io::ErrorKind::NotFound {
            ExecError::SlurmMissing { program }
        } else {
            ExecError::SlurmSpawn { program, source }
        }
    })
}

fn submit(
    cfg: &SlurmConfig,
    dir: &SweepDir,
    script: &Path,
    tasks: &[usize],
    state: &mut SlurmState,
) -> Result<u64, ExecError> {
    let mut args = vec!["--parsable".to_string(), format!("--array={}", array_spec(tasks, cfg.throttle))];
    args.extend(cfg.extra_args.iter().cloned());
    args.push(script.display().to_string());
    let out = run_cmd("sbatch", &args)?;
    let stdout = String::from_utf8_lossy(&out.stdout);
    let stderr = String::from_utf8_lossy(&out.stderr).trim().to_string();
    let id = match (out.status.success(), parse_sbatch(&stdout)) {
        (true, Some(id)) => id,
        _ if stderr.contains("invalid partition") || stderr.contains("Invalid partition") => {
            return Err(ExecError::NoPartition { partition: cfg.partition.clone().unwrap_or_default(), stderr });
        }
        _ => {
            return Err(ExecError::Refused {
                stderr: if stderr.is_empty() { stdout.trim().to_string() } else { stderr },
            });
        }
    };
    state.submissions.push(Submission { job_id: id, tasks: tasks.to_vec() });
    save_state(dir, state)?;
    tracing::info!(job_id = id, tasks = tasks.len(), "submitted the Slurm array");
    Ok(id)
}

/// The states of every task of these arrays that `squeue` still knows.
fn query(ids: &[u64]) -> Result<Vec<TaskRecord>, ExecError> {
    if ids.is_empty() {
        return Ok(Vec::new());
    }
    let list: Vec<String> = ids.iter().map(u64::to_string).collect();
    let args: Vec<String> =
        ["-h", "-r", "-t", "all", "-j", &list.join(","), "-o", SQUEUE_FORMAT].iter().map(|s| s.to_string()).collect();
    let out = run_cmd("squeue", &args)?;
    let stdout = String::from_utf8_lossy(&out.stdout);
    if !out.status.success() {
        let stderr = String::from_utf8_lossy(&out.stderr);
        // A job id Slurm has forgotten (past MinJobAge) is no error: it is gone.
        if stderr.contains("Invalid job id") {
            return Ok(Vec::new());
        }
        return Err(ExecError::Parse { program: "squeue", line: stderr.trim().to_string() });
    }
    Ok(stdout.lines().filter_map(parse_squeue_line).collect())
}

fn scancel(ids: &[u64]) {
    if ids.is_empty() {
        return;
    }
    let args: Vec<String> = ids.iter().map(u64::to_string).collect();
    match run_cmd("scancel", &args) {
        Ok(o) if o.status.success() => tracing::info!(?ids, "cancelled the Slurm arrays"),
        Ok(o) => tracing::warn!("scancel: {}", String::from_utf8_lossy(&o.stderr).trim()),
        Err(e) => tracing::warn!("{e}"),
    }
}

/// `ExitCode=` of `scontrol show job -o ID` (`code:signal`).
fn exit_code(job_id: u64) -> Option<String> {
    let out = run_cmd("scontrol", &["show".into(), "job".into(), "-o".into(), job_id.to_string()]).ok()?;
    String::from_utf8_lossy(&out.stdout)
        .split_whitespace()
        .find_map(|w| w.strip_prefix("ExitCode=").map(str::to_string))
}

/// The last `n` lines of a file.
fn tail(path: &Path, n: usize) -> Option<String> {
    let text = std::fs::read_to_string(path).ok()?;
    let lines: Vec<&str> = text.lines().collect();
    Some(lines[lines.len().saturating_sub(n)..].join("\n"))
}

fn log_path(dir: &SweepDir, array_job_id: u64, task: usize) -> PathBuf {
    dir.logs().join(format!("{array_job_id}_{task}.out"))
}

/// Sleeps `d` in short steps, returning early when cancelled.
fn nap(d: Duration, cancel: &AtomicBool) {
    let t0 = std::time::Instant::now();
    while t0.elapsed() < d && !cancel.load(Ordering::Relaxed) {
        std::thread::sleep(Duration::from_millis(100).min(d));
    }
}

/// Runs the sweep as Slurm job arrays; see the module docs.
pub fn run(
    cfg: &SlurmConfig,
    jobs: &dyn Jobs,
    dir: &SweepDir,
    task: &TaskCommand,
    progress: &Progress,
    cancel: &AtomicBool,
) -> Result<Report, ExecError> {
    let n = jobs.count();
    let per_task = cfg.per_task(n);
    let ntasks = task_count(n, per_task);
    let resumed = (0..n).filter(|&i| jobs.done(i)).count();
    let mut state = match load_state(dir)? {
        Some(s) if s.jobs == n && s.per_task == per_task => s,
        Some(s) => {
            return Err(ExecError::Config {
                field: "executor.shared_dir",
                reason: format!(
                    "the sweep directory holds another sweep ({} jobs, {} per task; this one has {n}, {per_task})",
                    s.jobs, s.per_task
                ),
                what: state_path(dir).display().to_string(),
            });
        }
        None => SlurmState { format_version: SWEEP_FORMAT_VERSION, jobs: n, per_task, submissions: Vec::new() },
    };
    let name = format!("gaitrig-{}", dir.root().file_name().and_then(|s| s.to_str()).unwrap_or("sweep"));
    let script = dir.slurm_dir().join("task.sbatch");
    let text = batch_script(cfg, dir, task, &name, per_task);
    crate::write_atomic(&script, text.as_bytes()).map_err(io(&script))?;
    let needed = |jobs: &dyn Jobs| -> Vec<usize> {
        (0..ntasks).filter(|&t| task_jobs(t, per_task, n).any(|i| !jobs.done(i))).collect()
    };
    let mut report = Report { jobs: n, resumed, ..Report::default() };
    let all_ids = |s: &SlurmState| s.submissions.iter().map(|x| x.job_id).collect::<Vec<_>>();
    let active_now = query(&all_ids(&state))?.into_iter().any(|r| r.state.active());
    if active_now {
        tracing::info!(arrays = ?all_ids(&state), "attaching to the Slurm arrays this sweep submitted before");
    } else {
        let todo = needed(jobs);
        if !todo.is_empty() {
            let id = submit(cfg, dir, &script, &todo, &mut state)?;
            report.submitted.push(id);
        }
    }
    let poll = Duration::from_secs_f64(cfg.poll_interval_s.max(0.5));
    loop {
        if cancel.load(Ordering::Relaxed) {
            let ids = all_ids(&state);
            scancel(&ids);
            return Err(ExecError::Cancelled { job_ids: ids });
        }
        let records = query(&all_ids(&state))?;
        // The latest record of each task (a resubmitted task appears in two arrays).
        let latest = |t: usize| -> Option<&TaskRecord> {
            state
                .submissions
                .iter()
                .rev()
                .find(|s| s.tasks.contains(&t))
                .and_then(|s| records.iter().find(|r| r.array_job_id == s.job_id && r.task == t))
        };
        let mut counts = [0usize; 4]; // pending, running, completed, failed
        for t in 0..ntasks {
            match latest(t).map(|r| r.state) {
                Some(TaskState::Pending) => counts[0] += 1,
                Some(TaskState::Running) => counts[1] += 1,
                Some(TaskState::Completed) => counts[2] += 1,
                Some(_) => counts[3] += 1,
                None => {}
            }
        }
        let done = (0..n).filter(|&i| jobs.done(i)).count();
        progress.set(
            done,
            n,
            format!("tasks: {} pending, {} running, {} done, {} failed", counts[0], counts[1], counts[2], counts[3]),
        );
        if counts[0] + counts[1] > 0 {
            nap(poll, cancel);
            continue;
        }
        let todo = needed(jobs);
        if todo.is_empty() {
            report.done = done;
            return Ok(report);
        }
        // A task that cannot see the sweep directory fails the same way every time.
        let not_shared = todo.iter().any(|&t| {
            latest(t).is_some_and(|r| {
                let log = log_path(dir, r.array_job_id, t);
                tail(&log, 50).is_some_and(|s| s.contains(NOT_SHARED_MARKER))
                    || (!log.exists() && r.reason.contains("JobLaunchFailure"))
            })
        });
        if not_shared {
            return Err(ExecError::NotShared { path: dir.root().to_path_buf() });
        }
        let (again, final_fail): (Vec<usize>, Vec<usize>) =
            todo.iter().partition(|&&t| state.attempts(t) <= cfg.max_resubmits);
        if !again.is_empty() {
            tracing::warn!(tasks = ?again, "array tasks failed; submitting them again");
            report.resubmitted_tasks += again.len();
            let id = submit(cfg, dir, &script, &again, &mut state)?;
            report.submitted.push(id);
            nap(poll, cancel);
            continue;
        }
        for t in final_fail {
            let rec = latest(t);
            let last_array = state.submissions.iter().rev().find(|s| s.tasks.contains(&t)).map(|s| s.job_id);
            let log = last_array.map(|a| log_path(dir, a, t));
            let message = log
                .as_deref()
                .and_then(|p| tail(p, 20).map(|s| format!("{}:\n{s}", p.display())))
                .unwrap_or_else(|| "no log".into());
            for i in task_jobs(t, per_task, n).filter(|&i| !jobs.done(i)) {
                report.failed.push(Failure {
                    job: i,
                    slurm_job_id: rec.map(|r| r.job_id),
                    state: rec.map_or("UNKNOWN".into(), |r| format!("{:?}", r.state).to_uppercase()),
                    exit_code: rec.and_then(|r| exit_code(r.job_id)),
                    message: message.clone(),
                });
            }
        }
        report.done = done;
        return Ok(report);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn squeue_lines_of_every_state() {
        let lines = [
            ("9_1|10|9|1|PENDING|JobArrayTaskLimit", TaskState::Pending),
            ("9_0|9|9|0|RUNNING|None", TaskState::Running),
            ("3_0|8|3|0|COMPLETED|None", TaskState::Completed),
            ("4_0|4|4|0|FAILED|NonZeroExitCode", TaskState::Failed),
            ("5_2|7|5|2|TIMEOUT|TimeLimit", TaskState::Timeout),
            ("6_1|12|6|1|CANCELLED|None", TaskState::Cancelled),
            ("6_3|13|6|3|COMPLETING|None", TaskState::Running),
        ];
        for (l, s) in lines {
            assert_eq!(parse_squeue_line(l).map(|r| r.state), Some(s), "{l}");
        }
        assert_eq!(parse_squeue_line("12|12|12|N/A|RUNNING|None"), None, "not an array task");
        assert_eq!(parse_squeue_line("garbage"), None);
        assert_eq!(parse_sbatch("1234\n"), Some(1234));
        assert_eq!(parse_sbatch("77;lab\n"), Some(77));
        assert_eq!(parse_sbatch(""), None);
    }

    #[test]
    fn the_script_carries_every_setting_and_quotes_the_command() {
        let d = tempfile::tempdir().unwrap();
        let dir = SweepDir::create(d.path()).unwrap();
        let mut cfg = SlurmConfig::new("/shared".into());
        cfg.partition = Some("gpu".into());
        cfg.account = Some("lab".into());
        cfg.time = Some("01:00:00".into());
        cfg.mem = Some("8G".into());
        cfg.cpus_per_task = Some(4);
        cfg.gres = Some("gpu:1".into());
        let s =
            batch_script(&cfg, &dir, &TaskCommand(vec!["/opt/g s/gaitstage".into(), "task".into()]), "gaitrig-x", 3);
        for want in [
            "#SBATCH --partition=gpu",
            "#SBATCH --account=lab",
            "#SBATCH --time=01:00:00",
            "#SBATCH --mem=8G",
            "#SBATCH --cpus-per-task=4",
            "#SBATCH --gres=gpu:1",
            "%A_%a.out",
            "exec '/opt/g s/gaitstage' task --task \"$SLURM_ARRAY_TASK_ID\"",
        ] {
            assert!(s.contains(want), "{want} missing from\n{s}");
        }
        assert_eq!(shell_quote("it's"), r"'it'\''s'");
    }

    #[test]
    fn big_sweeps_fit_slurms_array_size() {
        let c = SlurmConfig::new("/s".into());
        assert_eq!(c.per_task(5040), 6);
        assert!(task_count(5040, c.per_task(5040)) <= MAX_ARRAY_INDEX + 1);
        assert_eq!(c.per_task(40), 1);
    }

    proptest! {
        #[test]
        fn array_spec_lists_exactly_the_tasks(mut t in proptest::collection::vec(0usize..200, 1..60), th in proptest::option::of(1u32..9)) {
            let s = array_spec(&t, th);
            let body = s.split('%').next().unwrap();
            let mut got = Vec::new();
            for part in body.split(',') {
                match part.split_once('-') {
                    Some((a, b)) => got.extend(a.parse::<usize>().unwrap()..=b.parse::<usize>().unwrap()),
                    None => got.push(part.parse::<usize>().unwrap()),
                }
            }
            t.sort_unstable();
            t.dedup();
            prop_assert_eq!(got, t);
            prop_assert_eq!(s.contains('%'), th.is_some());
        }
    }
}
