//! The generic FrameSource conformance suite, run against every source.

#![allow(clippy::unwrap_used)]

mod common;

use gaitrig::clock::{MockClock, MonoNs, SharedClock, SystemClock};
use gaitrig::source::conformance::{Expect, check};
use gaitrig::source::synthetic::SyntheticRig;
use std::sync::Arc;

fn small_rig(dir: &std::path::Path) -> gaitrig::config::RigConfig {
    let path = common::write_rig(dir, |t| common::small_mode(t, 320, 180, 2));
    gaitrig::config::load(&path).unwrap()
}

#[test]
fn synthetic_cameras_conform_on_a_mock_clock() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = small_rig(dir.path());
    let clock: SharedClock = Arc::new(MockClock::new(MonoNs(5_000_000_000), 1_700_000_000_000_000_000));
    let rig = SyntheticRig::prepare(&cfg, clock).unwrap();
    for mut cam in rig.into_sources() {
        check(&mut *cam, &Expect { frames: 150, max_gaps: 0, period_tolerance: 0.01 }).unwrap();
    }
}

#[test]
fn synthetic_cameras_conform_in_real_time() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = small_rig(dir.path());
    let clock: SharedClock = Arc::new(SystemClock);
    let rig = SyntheticRig::prepare(&cfg, clock).unwrap();
    let mut cams = rig.into_sources();
    check(&mut *cams[0], &Expect { frames: 30, max_gaps: 0, period_tolerance: 0.01 }).unwrap();
}
