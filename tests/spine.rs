//! The capture spine end to end: gaitd on the synthetic rig, a subscriber in
//! this (separate) process, and gaitctl against the running daemon.

#![allow(clippy::unwrap_used)]

mod common;

use common::*;
use gaitrig::clock::{SharedClock, SystemClock};
use gaitrig::daemon::stats::CameraState;
use gaitrig::publish::monitor::{Monitor, MonitorOptions, Wait};
use std::sync::Arc;
use std::time::Duration;

#[test]
fn a_separate_subscriber_gets_every_frame_of_seven_cameras_for_ten_seconds() {
    let dir = tempfile::tempdir().unwrap();
    // A one-second subscriber buffer: the test machine is shared with other
    // tests, and a starved subscriber must not lose frames to overflow.
    let config = write_rig(dir.path(), |t| {
        if let Some(toml::Value::Table(p)) = t.get_mut("publish") {
            p.insert("max_subscribers".into(), toml::Value::Integer(2));
            p.insert("subscriber_buffer".into(), toml::Value::Integer(60));
        }
    });
    let cfg = gaitrig::config::load(&config).unwrap();
    let prefix = prefix("ten-seconds");
    let d = Gaitd::spawn(dir.path(), &config, &prefix);
    let ids: Vec<String> = cfg.cameras.iter().map(|c| c.id.clone()).collect();
    assert_eq!(ids.len(), 7);
    let clock: SharedClock = Arc::new(SystemClock);
    let opts = MonitorOptions {
        keep_latencies: Some(800),
        keep_timestamps: true,
        buffer: cfg.publish.subscriber_buffer,
        wait: Wait::Spin,
    };
    let monitor = Monitor::start(&prefix, &ids, opts, clock).unwrap();
    let o = d.ctl(&["start"]);
    assert!(o.status.success(), "{}", text(&o));
    std::thread::sleep(Duration::from_millis(10_500));
    let status = d.status_json();
    assert!(d.ctl(&["stop"]).status.success());
    std::thread::sleep(Duration::from_millis(300));
    let reports = monitor.finish().unwrap();
    for (r, cam) in reports.iter().zip(&status.cameras) {
        let published = cam.frames;
        assert!(r.frames >= 600, "{}: only {} frames in 10 s", r.camera, r.frames);
        assert_eq!(
            r.first_sequence,
            Some(0),
            "{}: the subscriber connected before start, so it sees frame 0",
            r.camera
        );
        assert_eq!(r.sequence_gaps, 0, "{}: gaps in the sequence", r.camera);
        assert_eq!(r.reported_lost, 0, "{}", r.camera);
        assert_eq!(r.bad_headers, 0, "{}", r.camera);
        assert_eq!(r.bad_payloads, 0, "{}: payloads must be complete JPEGs of the header's size", r.camera);
        assert_eq!(r.non_increasing_timestamps, 0, "{}", r.camera);
        assert!(r.capture_ns.windows(2).all(|w| w[1] > w[0]), "{}: timestamps strictly increase", r.camera);
        // Received every frame published up to the status snapshot, and no more than were published in total.
        assert!(r.frames >= published, "{}: received {} < published {published}", r.camera, r.frames);
        let period = r.capture_ns.windows(2).map(|w| w[1] - w[0]).sum::<u64>() as f64 / (r.capture_ns.len() - 1) as f64;
        assert!((period - 1e9 / 60.0).abs() < 50_000.0, "{}: mean period {period} ns, not 60 fps", r.camera);
        // The payload decodes to the configured size.
        let jpeg = r.sample_payload.as_ref().unwrap();
        let header = turbojpeg::read_header(jpeg).unwrap();
        assert_eq!((header.width, header.height), (1920, 1080), "{}", r.camera);
        let img: turbojpeg::Image<Vec<u8>> = turbojpeg::decompress(jpeg, turbojpeg::PixelFormat::RGB).unwrap();
        assert_eq!(img.pixels.len(), 1920 * 1080 * 3);
    }
    assert_eq!(d.shutdown().code(), Some(0));
}

#[test]
fn gaitctl_start_stop_status_and_their_error_cases() {
    let dir = tempfile::tempdir().unwrap();
    let config = write_rig(dir.path(), |t| small_mode(t, 320, 180, 3));
    // No daemon yet: gaitctl says so and fails.
    let nowhere = dir.path().join("nobody.sock");
    let o = gaitctl(&["--socket", nowhere.to_str().unwrap(), "status"]);
    assert!(!o.status.success());
    assert!(text(&o).contains("gaitd is not running"), "{}", text(&o));
    assert!(text(&o).contains("nobody.sock"), "names the socket: {}", text(&o));

    let d = Gaitd::spawn(dir.path(), &config, &prefix("control"));
    let o = d.ctl(&["status"]);
    assert!(o.status.success(), "{}", text(&o));
    assert!(text(&o).contains("stopped"), "{}", text(&o));
    // Stop when stopped: a plain answer, not an error.
    let o = d.ctl(&["stop"]);
    assert!(o.status.success());
    assert!(text(&o).contains("not capturing"), "{}", text(&o));
    let o = d.ctl(&["start"]);
    assert!(o.status.success(), "{}", text(&o));
    assert!(text(&o).contains("capturing from 3 cameras"), "{}", text(&o));
    // A second start answers plainly and changes nothing.
    let o = d.ctl(&["start"]);
    assert!(o.status.success());
    assert!(text(&o).contains("already capturing"), "{}", text(&o));
    std::thread::sleep(Duration::from_millis(1500));
    let s = d.status_json();
    assert!(s.capturing);
    for c in &s.cameras {
        assert_eq!(c.state, CameraState::Streaming);
        assert!(c.frames >= 60, "{c:?}");
        assert!((c.fps - 60.0).abs() < 1.0, "{c:?}");
        assert_eq!(c.lost, 0);
        assert_eq!(c.corrupt, 0);
        assert!(c.last_sequence.is_some() && c.last_capture_ns.is_some());
    }
    let human = text(&d.ctl(&["status"]));
    for col in ["camera", "state", "frames", "fps", "lost", "corrupt", "last ts"] {
        assert!(human.contains(col), "{human}");
    }
    // A second daemon on the same socket refuses to start and says why.
    let second = std::process::Command::new(env!("CARGO_BIN_EXE_gaitd"))
        .args(["--config", config.to_str().unwrap(), "--socket", d.socket.to_str().unwrap()])
        .output()
        .unwrap();
    assert!(!second.status.success());
    assert!(text(&second).contains("another gaitd already listens"), "{}", text(&second));
    // ... and the first one is unharmed.
    assert!(d.ctl(&["status"]).status.success());
    let o = d.ctl(&["stop"]);
    assert!(text(&o).contains("stopped;"), "{}", text(&o));
    assert_eq!(d.shutdown().code(), Some(0));
}

#[test]
fn gaitd_refuses_a_broken_config_and_names_the_field() {
    let dir = tempfile::tempdir().unwrap();
    let config = write_rig(dir.path(), |t| {
        if let Some(toml::Value::Array(cams)) = t.get_mut("camera")
            && let Some(toml::Value::Table(m)) = cams[1].get_mut("mode")
        {
            m.insert("fps".into(), toml::Value::Integer(0));
        }
    });
    let o = std::process::Command::new(env!("CARGO_BIN_EXE_gaitd"))
        .args(["--config", config.to_str().unwrap(), "--socket", dir.path().join("s").to_str().unwrap()])
        .output()
        .unwrap();
    assert!(!o.status.success());
    let t = text(&o);
    assert!(t.contains("camera[1].mode.fps") && t.contains("rig.toml"), "{t}");
}

#[test]
fn shared_memory_too_small_is_a_clear_error_not_a_sigbus() {
    let dir = tempfile::tempdir().unwrap();
    let config = write_rig(dir.path(), |t| {
        small_mode(t, 320, 180, 2);
        if let Some(toml::Value::Table(p)) = t.get_mut("publish") {
            p.insert("max_payload_bytes".into(), toml::Value::Integer(64 << 20));
            p.insert("subscriber_buffer".into(), toml::Value::Integer(1024));
        }
    });
    let o = std::process::Command::new(env!("CARGO_BIN_EXE_gaitd"))
        .args(["--config", config.to_str().unwrap(), "--socket", dir.path().join("s").to_str().unwrap()])
        .args(["--service-prefix", &prefix("shm")])
        .output()
        .unwrap();
    assert!(!o.status.success());
    let t = text(&o);
    assert!(t.contains("shared memory too small") && t.contains("/dev/shm"), "{t}");
}
