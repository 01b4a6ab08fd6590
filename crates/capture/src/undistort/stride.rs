//! Frameset-coherent decimation: which rig ticks get undistorted images.
//!
//! When the workers cannot undistort every frame, dropping each camera's
//! frames on its own leaves almost no instant at which every camera has an
//! undistorted image: on the 2-core synthetic rig (7 cameras at 60 fps, about
//! 60% of the frames undistorted) 8 of 1800 rig ticks in 30 s had all seven
//! (`bench_undistort_rig`). A live consumer that triangulates needs the same
//! instant from every camera. So the pool undistorts the frames of every
//! `m`-th rig tick only, the same ticks for every camera, and `m` (the
//! stride) is chosen so that the workers keep up.
//!
//! # Ticks
//! The rig tick of a frame captured at `t` is `k = floor((t - phase + P/2)
//! / P)` for the tick period `P` (the camera mode's frame interval) and the
//! cameras' common capture phase; a frame is admitted when `k mod m == 0`.
//! The phase starts at the first frame's capture time and follows the
//! cameras: each frame moves it by 1/16 of its residual (its distance from
//! its tick), so it settles at the cameras' mean phase and follows their
//! common drift. Cameras whose phases lie within `P/2` of that mean (a
//! synchronized rig; the frameset assembler's tolerance is under that) put
//! the frames of one instant on one tick, so with a steady stride every
//! admitted tick is admitted for every camera.
//!
//! # Stride
//! `[undistort] stride` in the rig file: `"auto"` (the default) or a whole
//! number of ticks from 1 to [`MAX_STRIDE`] (1: every frame is offered, and
//! a worker that falls behind drops frames camera by camera). With `"auto"`
//! the workers report their load, the utilisation the busiest worker would
//! have at stride 1 (its cameras times the frame rate times its mean time per
//! image), and [`auto_stride`] picks the smallest stride that keeps it at
//! most [`TARGET_UTILISATION`]; it steps down one at a time, only once the
//! lower stride would stay at most [`LOWER_UTILISATION`], so it does not
//! hunt.
//!
//! ```
//! use gaitrig_capture::undistort::stride::{auto_stride, tick, Stride};
//! // 60 fps: a frame 0.4 ms after the phase is on tick 3, 0.4 ms late.
//! let p = 16_666_667;
//! assert_eq!(tick(1_000 + 3 * p + 400_000, 1_000, p), (3, 400_000));
//! // 4 cameras at 60 fps and 7.5 ms an image: utilisation 1.8 at stride 1.
//! assert_eq!(auto_stride(1, 1.8), 3);
//! assert_eq!("auto".parse::<Stride>().unwrap(), Stride::Auto);
//! ```

use std::sync::atomic::{AtomicI64, AtomicU32, Ordering};

/// Utilisation of the busiest worker the automatic stride keeps under.
pub const TARGET_UTILISATION: f64 = 0.85;
/// Utilisation the next lower stride must stay under before it is taken.
pub const LOWER_UTILISATION: f64 = 0.75;
/// The phase moves by the residual divided by this (as a shift: 1/16).
const PHASE_GAIN_SHIFT: u32 = 4;

pub use gaitrig_core::config::undistort::{MAX_STRIDE, Stride, StrideParseError, StrideRepr};

/// The tick of a frame captured at `t` (ns) and its residual `t - (phase + k
/// period)` in `[-period/2, period/2)`, for a phase and a period in ns.
pub fn tick(t: u64, phase: i64, period: u64) -> (i64, i64) {
    let p = period.max(1) as i128;
    let d = t as i128 - phase as i128;
    let k = (d + p / 2).div_euclid(p);
    (k as i64, (d - k * p) as i64)
}

/// The stride for a busiest-worker utilisation `load` at stride 1, given the
/// `current` stride; see the module docs.
pub fn auto_stride(current: u32, load: f64) -> u32 {
    if !load.is_finite() || load <= 0.0 {
        return current.clamp(1, MAX_STRIDE);
    }
    let needed = (load / TARGET_UTILISATION).ceil().clamp(1.0, MAX_STRIDE as f64) as u32;
    if needed > current {
        needed
    } else if current > 1 && load / (current - 1) as f64 <= LOWER_UTILISATION {
        current - 1
    } else {
        current.clamp(1, MAX_STRIDE)
    }
}

/// The shared admission state of a pool: the phase, the period and the
/// stride, read and moved by every capture thread's tap.
#[derive(Debug)]
pub struct TickGate {
    mode: Stride,
    period: u64,
    /// The common capture phase, ns ([`UNSET`] before the first frame).
    phase: AtomicI64,
    stride: AtomicU32,
}

/// The phase before the first frame.
const UNSET: i64 = i64::MIN;

impl TickGate {
    /// A gate for ticks `period_ns` apart (0: every frame is admitted).
    pub fn new(mode: Stride, period_ns: u64) -> TickGate {
        let start = match mode {
            Stride::Auto => 1,
            Stride::Every(n) => n.clamp(1, MAX_STRIDE),
        };
        TickGate { mode, period: period_ns, phase: AtomicI64::new(UNSET), stride: AtomicU32::new(start) }
    }

    /// Whether the frame captured at `t` (ns) is on an admitted tick; moves
    /// the phase toward it.
    pub fn admit(&self, t: u64) -> bool {
        if self.period == 0 {
            return true;
        }
        let mut phase = self.phase.load(Ordering::Acquire);
        if phase == UNSET {
            // The first frame sets it (or another capture thread's, just before).
            phase = match self.phase.compare_exchange(UNSET, t as i64, Ordering::AcqRel, Ordering::Acquire) {
                Ok(_) => t as i64,
                Err(now) => now,
            };
        }
        let (k, residual) = tick(t, phase, self.period);
        self.phase.fetch_add(residual >> PHASE_GAIN_SHIFT, Ordering::AcqRel);
        k.rem_euclid(self.stride() as i64) == 0
    }

    /// The stride in force (1 without ticks: every frame is admitted).
    pub fn stride(&self) -> u32 {
        if self.period == 0 { 1 } else { self.stride.load(Ordering::Relaxed).max(1) }
    }

    /// The tick period, ns (0: no ticks).
    pub fn period(&self) -> u64 {
        self.period
    }

    /// With `"auto"`, sets the stride for the busiest worker's utilisation
    /// `load` at stride 1; returns the stride in force.
    pub fn update(&self, load: f64) -> u32 {
        if self.mode == Stride::Auto {
            let m = auto_stride(self.stride(), load);
            self.stride.store(m, Ordering::Relaxed);
        }
        self.stride()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn stride_parses_auto_and_tick_counts_and_names_bad_values() {
        assert_eq!("auto".parse::<Stride>(), Ok(Stride::Auto));
        assert_eq!("3".parse::<Stride>(), Ok(Stride::Every(3)));
        for bad in ["0", "61", "-2", "fast", "2.5"] {
            let e = bad.parse::<Stride>().expect_err(bad).to_string();
            assert!(e.contains("undistort.stride") && e.contains(bad.trim_matches('"')), "{e}");
        }
        assert_eq!(Stride::try_from(StrideRepr::Ticks(60)), Ok(Stride::Every(60)));
        assert_eq!(StrideRepr::from(Stride::Every(2)), StrideRepr::Ticks(2));
        assert_eq!(StrideRepr::from(Stride::Auto), StrideRepr::Text("auto".into()));
    }

    #[test]
    fn auto_stride_keeps_the_busiest_worker_under_target_and_steps_down_slowly() {
        // 4 cameras, 60 fps, 7.5 ms an image: 1.8 at stride 1.
        assert_eq!(auto_stride(1, 1.8), 3); // 1.8 / 2 = 0.9 > 0.85
        assert_eq!(auto_stride(3, 1.8), 3); // 1.8 / 2 = 0.9 > 0.75: stays
        assert_eq!(auto_stride(3, 1.4), 2); // 1.4 / 2 = 0.7 <= 0.75: one down
        assert_eq!(auto_stride(2, 1.4), 2); // 1.4 > 0.75: stays
        assert_eq!(auto_stride(2, 0.5), 1);
        assert_eq!(auto_stride(1, 0.5), 1);
        assert_eq!(auto_stride(5, f64::NAN), 5);
        assert_eq!(auto_stride(1, 1e9), MAX_STRIDE);
    }

    #[test]
    fn fixed_stride_ignores_load_and_period_zero_admits_all() {
        let g = TickGate::new(Stride::Every(2), 1000);
        assert_eq!(g.update(100.0), 2);
        let all = TickGate::new(Stride::Every(3), 0);
        assert!((0..10).all(|i| all.admit(i * 7)));
        assert_eq!(all.stride(), 1);
    }

    proptest! {
        /// Cameras on a common phase (each off it by up to a fifth of a period,
        /// with up to 1% of a period of jitter, the clock drifting by up to
        /// 0.1%): with a fixed stride every camera is admitted on exactly the
        /// same ticks, one in `m`, whatever order the capture threads' frames
        /// reach the gate in.
        #[test]
        fn admitted_ticks_are_the_same_for_every_camera(
            m in 1u32..6,
            cams in 2usize..8,
            offsets in proptest::collection::vec(-0.2f64..0.2, 8),
            jitter_seed in 0u64..1000,
            drift in -0.001f64..0.001,
            start in 0u64..1_000_000_000_000,
        ) {
            let period = 16_666_667u64;
            let g = TickGate::new(Stride::Every(m), period);
            let ticks = 600usize;
            let mut admitted = vec![Vec::new(); cams];
            let mut rng = jitter_seed;
            for k in 0..ticks {
                // Cameras deliver tick k in a rotating order.
                for j in 0..cams {
                    let c = (j + k) % cams;
                    rng = rng.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
                    let jit = ((rng >> 33) as f64 / (1u64 << 31) as f64 - 0.5) * 0.02;
                    let t = start as f64 + (k as f64 * (1.0 + drift) + offsets[c] + jit) * period as f64;
                    if g.admit(t as u64) {
                        admitted[c].push(k);
                    }
                }
            }
            for c in 1..cams {
                prop_assert_eq!(&admitted[c], &admitted[0], "camera {} vs camera 0", c);
            }
            let n = admitted[0].len() as i64;
            let want = (ticks as f64 / m as f64).round() as i64;
            prop_assert!((n - want).abs() <= 1, "{} admitted of {} at stride {}", n, ticks, m);
            prop_assert!(admitted[0].windows(2).all(|w| w[1] - w[0] == m as usize));
        }

        /// The tick and residual reconstruct the time, and the residual lies
        /// in [-period/2, period/2).
        #[test]
        fn tick_and_residual_reconstruct_the_time(t in 0u64..u64::MAX / 4, phase in -1i64 << 50..1i64 << 50, period in 1u64..1_000_000_000) {
            let (k, r) = tick(t, phase, period);
            let p = period as i128;
            prop_assert_eq!(phase as i128 + k as i128 * p + r as i128, t as i128);
            prop_assert!(-(p / 2) - 1 <= r as i128 && (r as i128) < p - p / 2);
        }
    }
}
