//! Real-time scheduling and locked memory, where the system allows them.
//!
//! Capture threads ask for `SCHED_FIFO` ([`promote_current_thread`]) so that
//! a busy lab PC (a browser, the offline stage) cannot delay a `DQBUF`; the
//! process locks its memory ([`lock_memory`]) so that a frame never waits on
//! a page fault. Neither is required: an unprivileged developer run simply
//! stays at normal priority, with one WARN that says why and how to allow it.
//!
//! What allows them: under `gaitd.service`, `LimitRTPRIO=` (the
//! `RLIMIT_RTPRIO` soft limit; enough on its own) and `AmbientCapabilities=
//! CAP_SYS_NICE`; `LimitMEMLOCK=infinity` for memory. When the limit is below
//! the priority asked for, the limit is used ([`priority_attempts`]).
//!
//! ```
//! use gaitrig_capture::daemon::rt::{priority_attempts, mlock_plan, MlockPlan};
//! assert_eq!(priority_attempts(40, 99), vec![40]);
//! assert_eq!(priority_attempts(40, 10), vec![40, 10]);
//! assert_eq!(mlock_plan(u64::MAX, u64::MAX), MlockPlan::CurrentAndFuture);
//! assert_eq!(mlock_plan(8 << 20, u64::MAX), MlockPlan::CurrentOnly);
//! ```

use nix::sys::mman::{MlockAllFlags, mlockall};
use nix::sys::resource::{RLIM_INFINITY, Resource, getrlimit};
use std::sync::atomic::{AtomicBool, Ordering};
use thread_priority::{RealtimeThreadSchedulePolicy, ThreadPriority, ThreadSchedulePolicy};

/// The `SCHED_FIFO` priority of capture threads. Below the kernel's threaded
/// interrupt handlers (50), so USB completions still preempt capture; the
/// unit's `LimitRTPRIO=` matches it.
pub const CAPTURE_RT_PRIORITY: u8 = 40;

/// What happened to a thread's scheduling.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum RtOutcome {
    /// The thread now runs `SCHED_FIFO` at this priority.
    Realtime {
        /// The priority in effect.
        priority: u8,
    },
    /// The thread stays at normal priority, for this reason.
    Normal {
        /// Why (the OS error and the limit).
        reason: String,
    },
}

/// What [`lock_memory`] did.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum MlockOutcome {
    /// Memory mapped now is locked; with `future`, later mappings too.
    Locked {
        /// Whether `MCL_FUTURE` was used.
        future: bool,
    },
    /// Nothing was locked, for this reason.
    NotLocked {
        /// Why.
        reason: String,
    },
}

/// How much to lock.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum MlockPlan {
    /// `MCL_CURRENT | MCL_FUTURE`: the limit is unlimited.
    CurrentAndFuture,
    /// `MCL_CURRENT` only: with a finite limit, `MCL_FUTURE` would make later
    /// `mmap`s (iceoryx2's shared memory) fail once the limit is reached.
    CurrentOnly,
}

/// The priorities to try, in order, given the `RLIMIT_RTPRIO` soft limit:
/// the one wanted, then the limit if it is lower but still real-time.
/// (`CAP_SYS_NICE` ignores the limit, so the wanted one is always tried.)
pub fn priority_attempts(wanted: u8, rtprio_soft_limit: u64) -> Vec<u8> {
    let wanted = wanted.clamp(1, 99);
    let mut out = vec![wanted];
    if rtprio_soft_limit >= 1 && rtprio_soft_limit < u64::from(wanted) {
        out.push(rtprio_soft_limit as u8);
    }
    out
}

/// How much to lock for a `RLIMIT_MEMLOCK` soft limit (`u64::MAX` = unlimited),
/// and the value the system uses for unlimited.
pub fn mlock_plan(memlock_soft_limit: u64, infinity: u64) -> MlockPlan {
    if memlock_soft_limit == infinity { MlockPlan::CurrentAndFuture } else { MlockPlan::CurrentOnly }
}

static WARNED_RT: AtomicBool = AtomicBool::new(false);
static CAPTURE_RT: AtomicBool = AtomicBool::new(false);

/// Turns on real-time capture for this process (`gaitd --realtime`, which
/// `gaitd.service` passes): from now on [`promote_capture_thread`] asks for
/// `SCHED_FIFO`. Off by default, so that test and developer daemons stay
/// ordinary processes even when run as root.
pub fn enable_capture_realtime() {
    CAPTURE_RT.store(true, Ordering::Relaxed);
}

/// Called by every capture thread as it starts: `SCHED_FIFO` at
/// [`CAPTURE_RT_PRIORITY`] if real-time capture is enabled (and allowed),
/// nothing otherwise.
pub fn promote_capture_thread(thread: &str) -> Option<RtOutcome> {
    CAPTURE_RT.load(Ordering::Relaxed).then(|| promote_current_thread(CAPTURE_RT_PRIORITY, thread))
}

/// Puts the calling thread on `SCHED_FIFO` at `priority` if allowed; else
/// leaves it alone and warns (once per process at WARN, then at DEBUG).
/// `thread` names the thread in the message.
pub fn promote_current_thread(priority: u8, thread: &str) -> RtOutcome {
    let limit = getrlimit(Resource::RLIMIT_RTPRIO).map(|(soft, _)| soft).unwrap_or(0);
    let mut last_err = String::new();
    for p in priority_attempts(priority, limit) {
        let value: thread_priority::ThreadPriorityValue = match p.try_into() {
            Ok(v) => v,
            Err(e) => {
                last_err = e.to_string();
                continue;
            }
        };
        match thread_priority::set_thread_priority_and_policy(
            thread_priority::thread_native_id(),
            ThreadPriority::Crossplatform(value),
            ThreadSchedulePolicy::Realtime(RealtimeThreadSchedulePolicy::Fifo),
        ) {
            Ok(()) => {
                tracing::debug!(thread, priority = p, "SCHED_FIFO");
                return RtOutcome::Realtime { priority: p };
            }
            Err(thread_priority::Error::OS(code)) => {
                last_err = nix::errno::Errno::from_raw(code).desc().to_owned();
            }
            Err(e) => last_err = e.to_string(),
        }
    }
    let limit_text = if limit == RLIM_INFINITY { "unlimited".to_owned() } else { limit.to_string() };
    let reason = format!(
        "cannot use SCHED_FIFO priority {priority} for {thread} ({last_err}; RLIMIT_RTPRIO is {limit_text}): \
         running at normal priority; allow it with LimitRTPRIO={priority} or CAP_SYS_NICE (gaitd.service does)"
    );
    if WARNED_RT.swap(true, Ordering::Relaxed) {
        tracing::debug!("{reason}");
    } else {
        tracing::warn!("{reason}");
    }
    RtOutcome::Normal { reason }
}

/// Locks the process's memory per [`mlock_plan`], or warns why it cannot.
pub fn lock_memory() -> MlockOutcome {
    let limit = getrlimit(Resource::RLIMIT_MEMLOCK).map(|(soft, _)| soft).unwrap_or(0);
    let plan = mlock_plan(limit, RLIM_INFINITY);
    let flags = match plan {
        MlockPlan::CurrentAndFuture => MlockAllFlags::MCL_CURRENT | MlockAllFlags::MCL_FUTURE,
        MlockPlan::CurrentOnly => MlockAllFlags::MCL_CURRENT,
    };
    match mlockall(flags) {
        Ok(()) => {
            let future = plan == MlockPlan::CurrentAndFuture;
            if future {
                tracing::info!("memory locked (current and future mappings)");
            } else {
                tracing::info!(
                    "memory mapped so far is locked; later mappings are not (RLIMIT_MEMLOCK is {limit} bytes; \
                     LimitMEMLOCK=infinity locks them too)"
                );
            }
            MlockOutcome::Locked { future }
        }
        Err(e) => {
            let reason = format!(
                "cannot lock memory ({}; RLIMIT_MEMLOCK is {} bytes): page faults may delay frames; \
                 allow it with LimitMEMLOCK=infinity (gaitd.service does)",
                e.desc(),
                limit
            );
            tracing::warn!("{reason}");
            MlockOutcome::NotLocked { reason }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn promotion_follows_the_rules_of_this_process() {
        // Run in a fresh thread so the test runner's threads are untouched.
        let outcome = std::thread::spawn(|| promote_current_thread(CAPTURE_RT_PRIORITY, "rt-test")).join().unwrap();
        let limit = getrlimit(Resource::RLIMIT_RTPRIO).unwrap().0;
        match outcome {
            RtOutcome::Realtime { priority } => {
                assert!((1..=CAPTURE_RT_PRIORITY).contains(&priority));
            }
            RtOutcome::Normal { reason } => {
                // Only acceptable when neither the limit nor a capability allows it.
                assert!(limit == 0 || nix::unistd::geteuid().is_root(), "{reason}");
                assert!(reason.contains("rt-test") && reason.contains("LimitRTPRIO"), "{reason}");
            }
        }
    }

    #[test]
    fn capture_promotion_is_opt_in() {
        // Not enabled in this test process: capture threads are left alone.
        let out = std::thread::spawn(|| promote_capture_thread("cap-test")).join().unwrap();
        assert_eq!(out, None);
    }

    #[test]
    fn lock_memory_reports_what_it_did() {
        match lock_memory() {
            MlockOutcome::Locked { future } => {
                assert_eq!(future, getrlimit(Resource::RLIMIT_MEMLOCK).unwrap().0 == RLIM_INFINITY)
            }
            MlockOutcome::NotLocked { reason } => {
                assert!(reason.contains("LimitMEMLOCK"), "{reason}")
            }
        }
        // Leave the test process as it was.
        let _ = nix::sys::mman::munlockall();
    }

    proptest! {
        #[test]
        fn attempts_are_real_time_and_descending(wanted in 0u8..=255, limit in 0u64..200) {
            let a = priority_attempts(wanted, limit);
            prop_assert!(!a.is_empty() && a.len() <= 2);
            prop_assert!(a.iter().all(|p| (1..=99).contains(p)));
            prop_assert!(a.windows(2).all(|w| w[0] > w[1]));
            prop_assert_eq!(a[0], wanted.clamp(1, 99));
        }
    }
}
