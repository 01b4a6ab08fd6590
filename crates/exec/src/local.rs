//! The local executor: `workers` named threads take the jobs that are not
//! done yet from a shared counter, in order, and run them through
//! [`Jobs::run`]. A set cancel flag stops them taking new jobs.
//!
//! ```
//! use gaitrig_exec::{local, BoxError, Jobs, Progress};
//! use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
//! struct Marks { done: Vec<AtomicBool>, runs: AtomicUsize }
//! impl Jobs for Marks {
//!     fn count(&self) -> usize { self.done.len() }
//!     fn done(&self, i: usize) -> bool { self.done[i].load(Ordering::Relaxed) }
//!     fn run(&self, i: usize) -> Result<(), BoxError> {
//!         self.runs.fetch_add(1, Ordering::Relaxed);
//!         self.done[i].store(true, Ordering::Relaxed);
//!         Ok(())
//!     }
//! }
//! let m = Marks { done: (0..8).map(|i| AtomicBool::new(i < 2)).collect(), runs: AtomicUsize::new(0) };
//! let r = local::run(&m, 3, &Progress::hidden(), &AtomicBool::new(false)).unwrap();
//! assert_eq!((r.done, r.resumed, m.runs.load(Ordering::Relaxed)), (8, 2, 6));
//! ```

use crate::{ExecError, Failure, Jobs, Progress, Report, error_chain};
use std::sync::Mutex;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};

/// Runs every job not done yet on `workers` threads.
pub fn run(jobs: &dyn Jobs, workers: usize, progress: &Progress, cancel: &AtomicBool) -> Result<Report, ExecError> {
    let n = jobs.count();
    let todo: Vec<usize> = (0..n).filter(|&i| !jobs.done(i)).collect();
    let resumed = n - todo.len();
    let next = AtomicUsize::new(0);
    let finished = AtomicUsize::new(resumed);
    let failed = Mutex::new(Vec::new());
    progress.set(resumed, n, format!("{} to run locally", todo.len()));
    std::thread::scope(|s| {
        for w in 0..workers.max(1).min(todo.len().max(1)) {
            let (todo, next, finished, failed) = (&todo, &next, &finished, &failed);
            let spawned = std::thread::Builder::new().name(format!("job-{w}")).spawn_scoped(s, move || {
                while !cancel.load(Ordering::Relaxed) {
                    let k = next.fetch_add(1, Ordering::Relaxed);
                    let Some(&i) = todo.get(k) else { break };
                    if let Err(e) = jobs.run(i) {
                        let message = error_chain(e.as_ref());
                        tracing::warn!(job = i, "job failed: {message}");
                        failed.lock().unwrap_or_else(std::sync::PoisonError::into_inner).push(Failure {
                            job: i,
                            slurm_job_id: None,
                            state: "error".into(),
                            exit_code: None,
                            message,
                        });
                    }
                    let d = finished.fetch_add(1, Ordering::Relaxed) + 1;
                    progress.set(d, n, String::new());
                }
            });
            if let Err(e) = spawned {
                tracing::warn!("cannot start job thread {w}: {e}");
            }
        }
    });
    if cancel.load(Ordering::Relaxed) {
        return Err(ExecError::Cancelled { job_ids: Vec::new() });
    }
    let mut failed = failed.into_inner().unwrap_or_else(std::sync::PoisonError::into_inner);
    failed.sort_by_key(|f| f.job);
    let done = (0..n).filter(|&i| jobs.done(i)).count();
    Ok(Report { jobs: n, done, resumed, failed, ..Report::default() })
}
