//! The stage's reconstruction jobs as a sweep that an executor runs
//! ([`gaitrig_exec`]): on this machine, or as a Slurm job array whose tasks
//! are `gaitstage task --sweep DIR --task N`.
//!
//! A sweep directory holds `sweep.json` (this module's manifest, format
//! [`MANIFEST_VERSION`]: the jobs and everything needed to rebuild the
//! adapter), the keyframe images and job outputs the jobs read and write,
//! and the executor's own files (results, logs, Slurm state). For the local
//! executor the sweep directory is the run's output directory; for Slurm it
//! is a directory under `[executor] shared_dir` named after the output
//! directory (so a restarted stage finds it again), and the staged meshes and
//! keypoints come back into the output directory afterwards.
//!
//! Each job is [`gaitrig_gait::ara::run_job`] (the same code path as ever:
//! the adapter, retried once, its files checked), and its success is
//! `results/<index>.json`, written atomically.
//!
//! ```
//! use gaitrig_exec::ExecutorConfig;
//! use gaitrig_stage::sweep::work_dir;
//! let out = std::path::Path::new("/data/trial7");
//! assert_eq!(work_dir(&ExecutorConfig::default(), out).unwrap(), out);
//! ```

use gaitrig_exec::{BoxError, ExecutorConfig, Jobs, SweepDir, write_atomic};
use gaitrig_gait::ara::{self, AraAdapter, AraConfig, AraError, AraFailure, AraJob, AraOutput};
use gaitrig_sim::actor::{Actor, ActorParams};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// Format version of `sweep.json`.
pub const MANIFEST_VERSION: u32 = 1;

/// What a stage sweep is made of.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Manifest {
    /// [`MANIFEST_VERSION`].
    pub format_version: u32,
    /// The reconstructor.
    pub ara: AraConfig,
    /// The digital actor of the synthetic adapter.
    pub actor: Option<ActorParams>,
    /// The jobs, in order.
    pub jobs: Vec<AraJob>,
}

/// Errors of a sweep.
#[derive(Debug, thiserror::Error)]
pub enum SweepError {
    /// The manifest could not be written or read, or is of another version.
    #[error(transparent)]
    Manifest(#[from] gaitrig_exec::ManifestError),
    /// A job's result could not be written.
    #[error("sweep result: {source}: {}", path.display())]
    Result {
        /// Why.
        source: std::io::Error,
        /// The file.
        path: PathBuf,
    },
    /// The reconstructor could not be made.
    #[error(transparent)]
    Ara(#[from] AraError),
    /// The executor.
    #[error(transparent)]
    Exec(#[from] gaitrig_exec::ExecError),
}

/// The directory the jobs work in: the output directory itself locally; for
/// Slurm, `<shared_dir>/<output dir name>-<hash of its absolute path>`.
pub fn work_dir(exec: &ExecutorConfig, out: &Path) -> std::io::Result<PathBuf> {
    match exec {
        ExecutorConfig::Local { .. } => Ok(out.to_path_buf()),
        ExecutorConfig::Slurm(s) => {
            let abs = std::path::absolute(out)?;
            let name = abs.file_name().and_then(|n| n.to_str()).unwrap_or("run");
            // FNV-1a of the path: stable across runs and machines.
            let h = abs
                .to_string_lossy()
                .bytes()
                .fold(0xcbf2_9ce4_8422_2325u64, |h, b| (h ^ u64::from(b)).wrapping_mul(0x0000_0100_0000_01b3));
            Ok(s.shared_dir.join(format!("{name}-{h:016x}")))
        }
    }
}

/// A sweep of reconstruction jobs, with its adapter.
pub struct AraSweep {
    manifest: Manifest,
    adapter: Box<dyn AraAdapter>,
    dir: SweepDir,
}

impl std::fmt::Debug for AraSweep {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("AraSweep").field("jobs", &self.manifest.jobs.len()).field("dir", &self.dir).finish()
    }
}

fn make_adapter(m: &Manifest) -> Result<Box<dyn AraAdapter>, AraError> {
    m.ara.adapter(|| Ok(Actor::new(m.actor.unwrap_or_default())?))
}

impl AraSweep {
    /// Writes the manifest into the sweep directory (creating it).
    pub fn create(dir: &Path, manifest: Manifest) -> Result<AraSweep, SweepError> {
        let dir = SweepDir::create(dir)?;
        let p = dir.root().join("sweep.json");
        gaitrig_exec::write_manifest(&p, &manifest)?;
        let adapter = make_adapter(&manifest)?;
        Ok(AraSweep { manifest, adapter, dir })
    }

    /// Reopens a sweep (what an array task does).
    pub fn open(dir: &Path) -> Result<AraSweep, SweepError> {
        let dir = SweepDir::open(dir)?;
        let p = dir.root().join("sweep.json");
        let manifest: Manifest = gaitrig_exec::read_manifest(&p, MANIFEST_VERSION)?;
        let adapter = make_adapter(&manifest)?;
        Ok(AraSweep { manifest, adapter, dir })
    }

    /// The sweep directory.
    pub fn dir(&self) -> &SweepDir {
        &self.dir
    }

    /// The adapter's name.
    pub fn adapter_name(&self) -> &str {
        self.adapter.name()
    }

    fn result_path(&self, i: usize) -> PathBuf {
        self.dir.results().join(format!("{i:06}.json"))
    }

    /// The outputs of the jobs that succeeded and the failures of the others,
    /// in job order; `failed_messages` gives, by job index, what the executor
    /// knows of a failure (the error, or a Slurm task's state and log).
    pub fn collect(&self, failed_messages: &[(usize, String)]) -> (Vec<AraOutput>, Vec<AraFailure>) {
        let mut ok = Vec::new();
        let mut failed = Vec::new();
        for (i, job) in self.manifest.jobs.iter().enumerate() {
            let read =
                std::fs::read(self.result_path(i)).ok().and_then(|b| serde_json::from_slice::<AraOutput>(&b).ok());
            match read {
                Some(o) => ok.push(o),
                None => {
                    let message = failed_messages
                        .iter()
                        .find(|(j, _)| *j == i)
                        .map_or_else(|| "no result".to_string(), |(_, m)| m.clone());
                    failed.push(AraFailure { job: job.clone(), error: AraError::Config { message } })
                }
            }
        }
        (ok, failed)
    }
}

/// The `[executor]` table of a stage configuration (`None` without one).
pub fn executor_from_toml(text: &str, path: &Path) -> Result<Option<ExecutorConfig>, gaitrig_exec::ExecError> {
    #[derive(Deserialize)]
    struct Doc {
        executor: Option<ExecutorConfig>,
    }
    toml::from_str::<Doc>(text).map(|d| d.executor).map_err(|e| gaitrig_exec::ExecError::Config {
        field: "executor",
        reason: e.message().to_string(),
        what: path.display().to_string(),
    })
}

/// What `gaitstage task --sweep DIR --task N` does: reopens the sweep and runs
/// array task `N`'s jobs that are not done yet; returns the jobs that failed.
pub fn run_task_in(dir: &Path, task: usize) -> Result<Vec<(usize, BoxError)>, SweepError> {
    let sweep = AraSweep::open(dir)?;
    let per_task = gaitrig_exec::slurm::per_task_of(sweep.dir())?;
    Ok(gaitrig_exec::run_task(&sweep, task, per_task))
}

impl Jobs for AraSweep {
    fn count(&self) -> usize {
        self.manifest.jobs.len()
    }

    /// The result is there and so are its files (a finished run's staging
    /// moves them away, and a later run then redoes the job).
    fn done(&self, i: usize) -> bool {
        std::fs::read(self.result_path(i))
            .ok()
            .and_then(|b| serde_json::from_slice::<AraOutput>(&b).ok())
            .is_some_and(|o| o.mesh.is_file() && o.keypoints.is_file())
    }

    fn run(&self, i: usize) -> Result<(), BoxError> {
        let job = &self.manifest.jobs[i];
        let out = ara::run_job(self.adapter.as_ref(), job)?;
        let p = self.result_path(i);
        let bytes = serde_json::to_vec(&out)?;
        write_atomic(&p, &bytes).map_err(|source| SweepError::Result { source, path: p })?;
        Ok(())
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use gaitrig_exec::{Progress, TaskCommand, execute, run_task};
    use std::sync::atomic::AtomicBool;

    fn manifest(dir: &Path, n: u64) -> Manifest {
        let jobs = (0..n)
            .map(|f| AraJob {
                frame: f,
                t: f as f64 / 60.0,
                images: Vec::new(),
                out: dir.join(format!("frame_{f}/out")),
            })
            .collect();
        Manifest {
            format_version: MANIFEST_VERSION,
            ara: AraConfig::from_toml("[ara]\nkind = \"synthetic\"\n", "a.toml".as_ref()).unwrap(),
            actor: Some(ActorParams::default()),
            jobs,
        }
    }

    #[test]
    fn a_task_and_the_local_executor_run_the_same_jobs_and_a_rerun_redoes_nothing() {
        let d = tempfile::tempdir().unwrap();
        let s = AraSweep::create(d.path(), manifest(d.path(), 4)).unwrap();
        // Array task 1 of 2 jobs each: jobs 2 and 3.
        assert!(run_task(&s, 1, 2).is_empty());
        assert!(!s.done(0) && s.done(2) && s.done(3));
        let before = std::fs::metadata(s.result_path(2)).unwrap().modified().unwrap();
        // Reopened from disk, as a task on another node would.
        let again = AraSweep::open(d.path()).unwrap();
        let r = execute(
            &ExecutorConfig::local(2),
            &again,
            again.dir(),
            &TaskCommand(vec![]),
            &Progress::hidden(),
            &AtomicBool::new(false),
        )
        .unwrap();
        assert_eq!((r.done, r.resumed), (4, 2));
        assert_eq!(std::fs::metadata(s.result_path(2)).unwrap().modified().unwrap(), before, "not redone");
        let (ok, failed) = again.collect(&[]);
        assert_eq!((ok.len(), failed.len()), (4, 0));
        assert!(ok.iter().all(|o| o.mesh.is_file() && o.keypoints.is_file()));
    }

    #[test]
    fn a_task_that_cannot_see_the_sweep_says_so() {
        let d = tempfile::tempdir().unwrap();
        let e = AraSweep::open(&d.path().join("not-there")).unwrap_err().to_string();
        assert!(e.contains("cannot see the sweep directory") && e.ends_with("not-there"), "{e}");
    }
}
