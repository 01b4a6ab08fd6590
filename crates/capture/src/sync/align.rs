//! Phase alignment without a hardware trigger: a UVC camera picks its
//! exposure phase at random when its stream starts, so `gaitctl sync
//! --align-phase` restarts the streams of cameras whose phase is off the rig
//! tick until each is within the tolerance, with a bounded number of tries.
//!
//! [`PhaseAligner`] is the pure decision: fed each camera's measured phase
//! (exposure minus tick, wrapped to half a period; `None` while a restarted
//! camera has not delivered enough frames), it says which cameras to restart,
//! when all are aligned, or which ones it gave up on.
//!
//! ```
//! use gaitrig_capture::sync::align::{AlignStep, PhaseAligner};
//! let mut a = PhaseAligner::new(3, 1_000_000, 10);
//! assert_eq!(a.step(&[Some(200_000), Some(-4_000_000), Some(900_000)]), AlignStep::Restart(vec![1]));
//! assert_eq!(a.step(&[Some(150_000), None, Some(800_000)]), AlignStep::Wait);
//! assert_eq!(a.step(&[Some(150_000), Some(-300_000), Some(800_000)]), AlignStep::Done);
//! assert_eq!(a.restarts(), &[0, 1, 0]);
//! ```
//!
//! [`align_phases`] is the loop around it: it reads the phases from the
//! running frameset assembly through a [`PhaseControl`] (the daemon's control
//! socket: [`SocketPhaseControl`]), takes a camera's phase only once the
//! camera has restarted as often as asked and delivered 12 frames since, and
//! restarts cameras until the aligner is done, gives up, or time runs out.

use crate::control::{ControlError, Request, client};
use gaitrig_core::clock::SharedClock;
use gaitrig_core::config::ConfigError;
use gaitrig_core::tap::status::SyncStatus;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};
use std::time::Duration;

/// What to do next.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum AlignStep {
    /// Restart these cameras (rig indices), then measure again.
    Restart(Vec<usize>),
    /// Some phases are not measured yet: measure again.
    Wait,
    /// Every camera is within the tolerance.
    Done,
    /// These cameras are still off after their last allowed restart.
    GaveUp(Vec<usize>),
}

/// The alignment state machine; see the module docs.
#[derive(Debug, Clone)]
pub struct PhaseAligner {
    tolerance_ns: u64,
    max_restarts: u32,
    restarts: Vec<u32>,
}

impl PhaseAligner {
    /// `cameras` cameras, aligned within `tolerance_ns`, at most
    /// `max_restarts` restarts per camera.
    pub fn new(cameras: usize, tolerance_ns: u64, max_restarts: u32) -> PhaseAligner {
        PhaseAligner { tolerance_ns, max_restarts, restarts: vec![0; cameras] }
    }

    /// Restarts so far, per camera.
    pub fn restarts(&self) -> &[u32] {
        &self.restarts
    }

    /// Total restarts so far.
    pub fn total_restarts(&self) -> u32 {
        self.restarts.iter().sum()
    }

    /// Decides the next step from the measured phases (ns, by rig index).
    pub fn step(&mut self, phases: &[Option<i64>]) -> AlignStep {
        if phases.iter().take(self.restarts.len()).any(Option::is_none) {
            return AlignStep::Wait;
        }
        let off: Vec<usize> = phases
            .iter()
            .take(self.restarts.len())
            .enumerate()
            .filter(|(_, p)| p.is_some_and(|p| p.unsigned_abs() > self.tolerance_ns))
            .map(|(i, _)| i)
            .collect();
        if off.is_empty() {
            return AlignStep::Done;
        }
        let (retry, exhausted): (Vec<usize>, Vec<usize>) =
            off.into_iter().partition(|&i| self.restarts[i] < self.max_restarts);
        if retry.is_empty() {
            return AlignStep::GaveUp(exhausted);
        }
        for &i in &retry {
            self.restarts[i] += 1;
        }
        AlignStep::Restart(retry)
    }
}

/// Why phase alignment could not run.
#[derive(Debug, thiserror::Error)]
pub enum AlignError {
    /// The control socket.
    #[error(transparent)]
    Control(#[from] ControlError),
    /// The daemon is not capturing.
    #[error("the daemon is not capturing; run `gaitctl start` first")]
    NotCapturing,
    /// The daemon runs no frameset assembly.
    #[error("the daemon runs no frameset assembly (is it capturing?)")]
    NoFramesets,
    /// The daemon's rig file.
    #[error("cannot read the daemon's rig configuration")]
    Config(#[source] ConfigError),
    /// A bad tolerance.
    #[error("the phase tolerance must be positive, got {tolerance_ms} ms")]
    Tolerance {
        /// What was asked.
        tolerance_ms: f64,
    },
}

/// What [`align_phases`] needs of the running rig.
pub trait PhaseControl {
    /// Frameset assembly's counters now.
    fn sync_status(&mut self) -> Result<SyncStatus, AlignError>;
    /// Restarts one camera's stream.
    fn restart(&mut self, camera: &str) -> Result<(), AlignError>;
}

/// [`PhaseControl`] through gaitd's control socket.
#[derive(Debug, Clone)]
pub struct SocketPhaseControl {
    /// The socket.
    pub socket: PathBuf,
    /// Timeout of each request.
    pub timeout: Duration,
}

impl PhaseControl for SocketPhaseControl {
    fn sync_status(&mut self) -> Result<SyncStatus, AlignError> {
        client::status(&self.socket, self.timeout)?.framesets().cloned().ok_or(AlignError::NoFramesets)
    }
    fn restart(&mut self, camera: &str) -> Result<(), AlignError> {
        client::done(&self.socket, &Request::RestartCamera { camera: camera.to_string() }, self.timeout)?;
        Ok(())
    }
}

/// Limits of one alignment.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AlignOptions {
    /// Phase tolerance, ns.
    pub tolerance_ns: u64,
    /// Most restarts per camera.
    pub max_restarts: u32,
    /// Give up after this long, ns.
    pub timeout_ns: u64,
    /// Time between two readings of the phases, ns.
    pub poll_ns: u64,
}

/// One camera's result.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CameraAlignment {
    /// Camera id.
    pub camera: String,
    /// Its restarts.
    pub restarts: u32,
    /// Its phase at the end, µs.
    pub phase_us: Option<f64>,
}

/// The result of [`align_phases`] (`gaitctl sync --align-phase --json`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct AlignReport {
    /// Every camera within the tolerance.
    pub aligned: bool,
    /// The tolerance, ms.
    pub tolerance_ms: f64,
    /// Restarts, all cameras.
    pub restarts: u32,
    /// Per camera, by rig index.
    pub cameras: Vec<CameraAlignment>,
    /// The cameras still off when it gave up (tries or time exhausted).
    pub gave_up: Vec<String>,
}

impl AlignReport {
    /// For people.
    pub fn to_text(&self) -> String {
        use std::fmt::Write;
        let mut out = String::new();
        for c in &self.cameras {
            let _ = writeln!(
                out,
                "{:<10} restarts {:>3}  phase {}",
                c.camera,
                c.restarts,
                c.phase_us.map_or("-".to_string(), |p| format!("{:+.3} ms", p / 1e3))
            );
        }
        let _ = writeln!(
            out,
            "{} after {} restarts (tolerance {} ms)",
            if self.aligned { "every camera is on the rig tick" } else { "NOT aligned" },
            self.restarts,
            self.tolerance_ms
        );
        out
    }
}

/// The phase of camera `i` when it is fresh: measured on at least 12 frames
/// since its last asked-for restart.
fn fresh_phases(s: &SyncStatus, expect_restarts: &[u64]) -> Vec<Option<i64>> {
    (0..expect_restarts.len())
        .map(|i| {
            s.cameras.get(i).and_then(|c| {
                let fresh = c.restarts >= expect_restarts[i] && c.phase_samples >= 12;
                fresh.then(|| c.phase_us.map(|p| (p * 1e3) as i64)).flatten()
            })
        })
        .collect()
}

/// Aligns the phases of cameras `ids` (by rig index); see the module docs.
pub fn align_phases(
    ctl: &mut dyn PhaseControl,
    ids: &[String],
    opts: AlignOptions,
    clock: &SharedClock,
) -> Result<AlignReport, AlignError> {
    let mut aligner = PhaseAligner::new(ids.len(), opts.tolerance_ns, opts.max_restarts);
    let mut expect_restarts: Vec<u64> = ctl.sync_status()?.cameras.iter().map(|c| c.restarts).collect();
    expect_restarts.resize(ids.len(), 0);
    let deadline = clock.now().add_ns(opts.timeout_ns);
    let outcome = loop {
        if clock.now() > deadline {
            break AlignStep::GaveUp((0..ids.len()).collect());
        }
        clock.sleep_until(clock.now().add_ns(opts.poll_ns));
        let s = ctl.sync_status()?;
        match aligner.step(&fresh_phases(&s, &expect_restarts)) {
            AlignStep::Restart(list) => {
                for i in list {
                    ctl.restart(&ids[i])?;
                    expect_restarts[i] += 1;
                }
            }
            AlignStep::Wait => {}
            done => break done,
        }
    };
    let last = ctl.sync_status()?;
    let cameras = ids
        .iter()
        .enumerate()
        .map(|(i, id)| CameraAlignment {
            camera: id.clone(),
            restarts: aligner.restarts()[i],
            phase_us: last.cameras.get(i).and_then(|c| c.phase_us),
        })
        .collect();
    let gave_up = match &outcome {
        AlignStep::GaveUp(list) => list.iter().map(|&i| ids[i].clone()).collect(),
        _ => Vec::new(),
    };
    Ok(AlignReport {
        aligned: outcome == AlignStep::Done,
        tolerance_ms: opts.tolerance_ns as f64 / 1e6,
        restarts: aligner.total_restarts(),
        cameras,
        gave_up,
    })
}

/// `gaitctl sync --align-phase` against the daemon on `socket`: the cameras
/// and the tolerance (`tolerance_ms`, or the rig's `sync.phase_tolerance_ms`)
/// from the running daemon, then [`align_phases`].
pub fn align_phases_on(
    socket: &Path,
    tolerance_ms: Option<f64>,
    max_restarts: u32,
    timeout: Duration,
    clock: &SharedClock,
) -> Result<AlignReport, AlignError> {
    let request_timeout = Duration::from_secs(30);
    let st = client::status(socket, request_timeout)?;
    if !st.capturing {
        return Err(AlignError::NotCapturing);
    }
    let cfg = gaitrig_core::config::load(&st.config).map_err(AlignError::Config)?;
    let tol_ms = tolerance_ms.unwrap_or(cfg.sync.phase_tolerance_ms);
    if !(tol_ms > 0.0 && tol_ms.is_finite()) {
        return Err(AlignError::Tolerance { tolerance_ms: tol_ms });
    }
    let ids: Vec<String> = st.cameras.iter().map(|c| c.id.clone()).collect();
    let opts = AlignOptions {
        tolerance_ns: (tol_ms * 1e6) as u64,
        max_restarts,
        timeout_ns: timeout.max(Duration::from_secs(1)).as_nanos() as u64,
        poll_ns: 300_000_000,
    };
    let mut ctl = SocketPhaseControl { socket: socket.to_path_buf(), timeout: request_timeout };
    align_phases(&mut ctl, &ids, opts, clock)
}

#[cfg(test)]
mod tests {
    use super::*;
    use gaitrig_core::clock::{MockClock, MonoNs};
    use gaitrig_core::tap::status::CameraSyncStats;
    use proptest::prelude::*;
    use rand::{Rng, SeedableRng};
    use std::sync::Arc;

    /// A rig whose cameras take a random exposure phase at every restart and
    /// need 12 frames before their phase is measured again.
    struct RandomPhases {
        rng: rand_chacha::ChaCha8Rng,
        cams: Vec<CameraSyncStats>,
        period_us: f64,
    }

    impl PhaseControl for RandomPhases {
        fn sync_status(&mut self) -> Result<SyncStatus, AlignError> {
            let s = SyncStatus { cameras: self.cams.clone(), ..Default::default() };
            // Frames keep coming between two readings.
            for c in &mut self.cams {
                c.phase_samples = (c.phase_samples + 8).min(16);
            }
            Ok(s)
        }
        fn restart(&mut self, camera: &str) -> Result<(), AlignError> {
            let i: usize = camera.trim_start_matches("cam").parse().map_err(|_| AlignError::NoFramesets)?;
            let c = &mut self.cams[i];
            c.restarts += 1;
            c.phase_samples = 0;
            c.phase_us = Some(self.rng.random_range(-self.period_us / 2.0..self.period_us / 2.0));
            Ok(())
        }
    }

    #[test]
    fn the_loop_aligns_every_camera_and_reads_only_fresh_phases() {
        let mut rig = RandomPhases {
            rng: rand_chacha::ChaCha8Rng::seed_from_u64(7),
            cams: (0..5)
                .map(|i| CameraSyncStats {
                    phase_us: Some(if i % 2 == 0 { 4000.0 } else { 100.0 }),
                    phase_samples: 16,
                    ..Default::default()
                })
                .collect(),
            period_us: 16_666.7,
        };
        let ids: Vec<String> = (0..5).map(|i| format!("cam{i}")).collect();
        let clock: SharedClock = Arc::new(MockClock::new(MonoNs(0), 0));
        let opts = AlignOptions {
            tolerance_ns: 1_000_000,
            max_restarts: 60,
            timeout_ns: 3_600_000_000_000,
            poll_ns: 300_000_000,
        };
        let r = align_phases(&mut rig, &ids, opts, &clock).unwrap();
        assert!(r.aligned, "{r:?}");
        assert!(r.gave_up.is_empty());
        assert_eq!(r.cameras[1].restarts, 0, "an aligned camera is never restarted");
        assert!(r.cameras[0].restarts >= 1);
        assert_eq!(r.restarts, r.cameras.iter().map(|c| c.restarts).sum::<u32>());
        for (c, s) in r.cameras.iter().zip(&rig.cams) {
            assert!(c.phase_us.unwrap().abs() <= 1000.0, "{c:?}");
            assert_eq!(u64::from(c.restarts), s.restarts);
        }
        assert!(r.to_text().contains("every camera is on the rig tick after"), "{}", r.to_text());
    }

    #[test]
    fn the_loop_gives_up_when_time_runs_out() {
        let mut rig = RandomPhases {
            rng: rand_chacha::ChaCha8Rng::seed_from_u64(1),
            cams: vec![CameraSyncStats { phase_us: Some(5000.0), phase_samples: 16, ..Default::default() }],
            period_us: 16_666.7,
        };
        let clock: SharedClock = Arc::new(MockClock::new(MonoNs(0), 0));
        // A tolerance no phase meets and one restart allowed.
        let opts = AlignOptions { tolerance_ns: 0, max_restarts: 1, timeout_ns: 10_000_000_000, poll_ns: 300_000_000 };
        let r = align_phases(&mut rig, &["cam0".to_string()], opts, &clock).unwrap();
        assert!(!r.aligned);
        assert_eq!(r.gave_up, vec!["cam0".to_string()]);
        assert_eq!(r.cameras[0].restarts, 1);
    }

    proptest! {
        /// Cameras that get a uniformly random phase at every restart are
        /// all aligned within a few dozen restarts, never restarted once
        /// aligned, and never beyond the budget.
        #[test]
        fn random_restarts_converge_within_budget(seed in any::<u64>(), cams in 1usize..=8) {
            let period = 16_666_667i64;
            let tol = 1_000_000u64;
            let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
            let mut phases: Vec<i64> = (0..cams).map(|_| rng.random_range(-period / 2..period / 2)).collect();
            let mut a = PhaseAligner::new(cams, tol, 60);
            let mut rounds = 0;
            loop {
                rounds += 1;
                prop_assert!(rounds < 200);
                let measured: Vec<Option<i64>> = phases.iter().map(|&p| Some(p)).collect();
                match a.step(&measured) {
                    AlignStep::Restart(list) => {
                        for i in list {
                            prop_assert!(phases[i].unsigned_abs() > tol, "restarted an aligned camera");
                            phases[i] = rng.random_range(-period / 2..period / 2);
                        }
                    }
                    AlignStep::Done => break,
                    AlignStep::Wait => prop_assert!(false, "all measured"),
                    AlignStep::GaveUp(l) => {
                        prop_assert!(l.iter().all(|&i| a.restarts()[i] == 60));
                        break;
                    }
                }
            }
            prop_assert!(a.restarts().iter().all(|&r| r <= 60));
        }
    }
}
