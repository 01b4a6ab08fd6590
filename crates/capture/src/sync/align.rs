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

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;
    use rand::{Rng, SeedableRng};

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
