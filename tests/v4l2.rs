//! The real V4L2 source against `gait-fakecam`'s emulated UVC cameras (FUSE),
//! and `v4l2-ctl` (Debian's v4l-utils) against the emulator.
//!
//! Tests that need FUSE skip, with a message, only where /dev/fuse is missing.
#![allow(clippy::unwrap_used)]

use gaitrig::clock::{SharedClock, SystemClock};
use gaitrig::config::{CameraConfig, ControlValue, Mode, SyntheticCamera};
use gaitrig::daemon::stats::CameraState;
use gaitrig::fakecam::device::{self, NodeSpec, SentFrame};
use gaitrig::fakecam::feed::{FrameFeed, PatternFeed};
use gaitrig::fakecam::{Fakecam, fuse_available};
use gaitrig::publish::header::flags;
use gaitrig::source::v4l2::{V4l2Options, V4l2Source, list, sys};
use gaitrig::source::{FrameSource, SourceError};
use std::collections::BTreeMap;
use std::path::Path;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

const W: u32 = 320;
const H: u32 = 240;

struct Rig {
    cam: Fakecam,
    _dir: tempfile::TempDir,
}

/// Mounts `n` emulated cameras at 320x240@`fps`, `per_controller` per USB controller.
fn rig(n: usize, per_controller: usize, fps: u32) -> Option<Rig> {
    if let Err(why) = fuse_available() {
        eprintln!("SKIPPED: this test needs FUSE for the emulated cameras: {why}");
        return None;
    }
    let dir = tempfile::tempdir().expect("tempdir");
    let specs: Vec<NodeSpec> = (0..n)
        .map(|i| {
            let controller = format!("0000:{:02x}:00.0", 1 + i / per_controller);
            let mut s = NodeSpec::kiyo_like(&format!("FC{:04}", i + 1), &controller, (i % per_controller) as u32 + 1);
            s.default_mode = (W, H, fps);
            s
        })
        .collect();
    let clock: SharedClock = Arc::new(SystemClock);
    let cam = Fakecam::mount(
        &dir.path().join("dev"),
        specs,
        |i| Box::new(PatternFeed::with_tint(i as u8 * 40)) as Box<dyn FrameFeed>,
        clock,
    )
    .expect("mount fakecam");
    Some(Rig { cam, _dir: dir })
}

fn camera(id: &str, selector: &str, fps: u32, controls: &[(&str, ControlValue)]) -> CameraConfig {
    CameraConfig {
        id: id.to_string(),
        selector: selector.to_string(),
        mode: Mode { width: W, height: H, format: "MJPG".into(), fps },
        angle_deg: 0.0,
        height_m: 1.0,
        radius_m: 2.5,
        controls: controls.iter().map(|(k, v)| (k.to_string(), *v)).collect::<BTreeMap<_, _>>(),
        synthetic: SyntheticCamera::default(),
    }
}

fn source(rig: &Rig, i: usize, fps: u32) -> V4l2Source {
    let sel = rig.cam.by_id_path(i).to_string_lossy().into_owned();
    let opts = V4l2Options { buffers: 8, ..V4l2Options::default() };
    V4l2Source::new(camera(&format!("cam{i}"), &sel, fps, &[]), Arc::new(SystemClock), opts)
}

/// What a consumer saw: (sequence, capture ns, bytes).
type Seen = Vec<(u64, u64, usize)>;

/// Camera `i` of the rig, opened and streaming.
fn streaming(rig: &Rig, i: usize, fps: u32) -> V4l2Source {
    let mut src = source(rig, i, fps);
    src.open().expect("open");
    src.start().expect("start");
    src
}

fn drain_for(src: &mut V4l2Source, dur: Duration) -> Result<Seen, SourceError> {
    let mut seen = Vec::new();
    let end = Instant::now() + dur;
    let mut dec = turbojpeg::Decompressor::new().expect("decompressor");
    while Instant::now() < end {
        let f = match src.next(Duration::from_millis(1000)) {
            Ok(f) => f,
            Err(SourceError::Corrupt { .. }) => continue, // counted by the source, skipped
            Err(e) => return Err(e),
        };
        // Every frame we get is a whole JPEG of the negotiated size.
        let h = dec.read_header(f.data).expect("jpeg header");
        assert_eq!((h.width as u32, h.height as u32), (f.meta.width, f.meta.height));
        assert_ne!(f.meta.flags & flags::TS_SOE, 0, "UVC frames carry SOE timestamps");
        assert_ne!(f.meta.flags & flags::EMULATED, 0);
        seen.push((f.meta.sequence, f.meta.capture.0, f.data.len()));
    }
    Ok(seen)
}

/// Asserts `seen` is exactly what the emulator delivered (up to the last frame seen).
fn assert_matches_sent(seen: &Seen, sent: &[SentFrame], camera: &str) {
    let last = seen.last().map(|s| s.0).unwrap_or(0);
    let delivered: Vec<(u64, u64, usize)> = sent
        .iter()
        .filter(|f| f.delivered && !f.corrupt && !f.error && (f.sequence as u64) <= last)
        .map(|f| (f.sequence as u64, f.ts_ns, f.bytes as usize))
        .collect();
    assert!(!delivered.is_empty(), "{camera}: the emulator delivered nothing");
    assert_eq!(seen.len(), delivered.len(), "{camera}: frame count differs from what the emulator sent");
    assert_eq!(seen, &delivered, "{camera}: sequences/timestamps/sizes differ from what the emulator sent");
}

#[test]
fn every_frame_arrives_with_the_emulators_sequence_and_timestamp() {
    let Some(rig) = rig(2, 1, 60) else { return };
    let controls = [
        ("auto_exposure", ControlValue::Int(1)),
        ("exposure_time_absolute", ControlValue::Int(80)),
        ("focus_absolute", ControlValue::Int(12)),
        ("focus_automatic_continuous", ControlValue::Bool(false)),
        ("white_balance_automatic", ControlValue::Bool(false)),
        ("white_balance_temperature", ControlValue::Int(4600)),
        ("power_line_frequency", ControlValue::Int(1)),
    ];
    let sel = rig.cam.by_id_path(0).to_string_lossy().into_owned();
    let mut src = V4l2Source::new(
        camera("cam0", &sel, 60, &controls),
        Arc::new(SystemClock),
        V4l2Options { buffers: 8, ..Default::default() },
    );
    let info = src.open().expect("open");
    assert_eq!((info.width, info.height, info.frame_period_ns), (W, H, 1_000_000_000 / 60));
    assert_ne!(info.flags & flags::EMULATED, 0);
    // Focus 12 is not on the 5-step grid: the driver keeps 10, and says so.
    assert_eq!(src.adjustments().len(), 1, "{:?}", src.adjustments());
    assert!(src.adjustments()[0].contains("focus_absolute: asked 12, the driver kept 10"));
    // Controls reached the camera, auto switches first, >= 50 ms apart.
    assert_eq!(rig.cam.control(0, device::CID_EXPOSURE_AUTO), Some(1));
    assert_eq!(rig.cam.control(0, device::CID_EXPOSURE_ABSOLUTE), Some(80));
    assert_eq!(rig.cam.control(0, device::CID_WHITE_BALANCE_TEMPERATURE), Some(4600));
    assert_eq!(rig.cam.control(0, device::CID_POWER_LINE_FREQUENCY), Some(1));
    let writes = rig.cam.stats(0).control_writes;
    assert_eq!(writes.len(), controls.len());
    for w in writes.windows(2) {
        assert!(w[1].2 - w[0].2 >= 50_000_000, "control writes {:?} closer than 50 ms", w);
    }
    src.start().expect("start");
    let seen = drain_for(&mut src, Duration::from_secs(3)).expect("frames");
    assert!(seen.len() >= 100, "only {} frames in 3 s at 60 fps", seen.len());
    for w in seen.windows(2) {
        assert_eq!(w[1].0, w[0].0 + 1, "sequence gap");
        assert!(w[1].1 > w[0].1, "timestamps not increasing");
    }
    assert_matches_sent(&seen, &rig.cam.sent(0), "cam0");
    let st = src.counters().snapshot();
    assert_eq!((st.lost, st.driver_errors, st.bad_jpeg), (0, 0, 0));
    src.stop().expect("stop");
    // Streaming again works, sequences restart like a real driver's.
    src.start().expect("restart");
    let f = src.next(Duration::from_secs(1)).expect("frame after restart");
    assert_eq!(f.meta.sequence, 0);
    drop(src);
}

#[test]
fn serial_and_by_path_selectors_find_the_camera() {
    let Some(rig) = rig(2, 2, 30) else { return };
    let opts = V4l2Options { dev_root: rig.cam.dir().to_path_buf(), ..Default::default() };
    let mut by_serial = V4l2Source::new(camera("a", "serial:FC0002", 30, &[]), Arc::new(SystemClock), opts.clone());
    by_serial.open().expect("serial selector");
    assert_eq!(by_serial.device_path(), Some(std::fs::canonicalize(rig.cam.video_path(1)).unwrap().as_path()));
    let bp = rig.cam.by_path_path(0).to_string_lossy().into_owned();
    let mut by_path = V4l2Source::new(camera("b", &bp, 30, &[]), Arc::new(SystemClock), opts.clone());
    by_path.open().expect("by-path selector");
    assert_eq!(by_path.caps().map(|c| c.bus_info.as_str()), Some("usb-0000:01:00.0-1"));
    // A /dev/... selector is looked up under the dev root.
    let dev_style = format!("/dev/v4l/by-id/{}", rig.cam.by_id_path(0).file_name().unwrap().to_string_lossy());
    let mut remapped = V4l2Source::new(camera("c", &dev_style, 30, &[]), Arc::new(SystemClock), opts.clone());
    remapped.open().expect("dev-root remap");
    let mut missing = V4l2Source::new(camera("d", "serial:NOPE", 30, &[]), Arc::new(SystemClock), opts);
    let e = missing.open().unwrap_err().to_string();
    assert!(
        e.contains("camera d") && e.contains("NOPE") && e.contains("usb-Gaitrig_Fakecam_FC0001-video-index0"),
        "{e}"
    );
}

/// Runs a capture thread like the daemon's: on Disconnected, mark lost and
/// retry open + start until the camera is back.
fn capture_thread(
    mut src: V4l2Source,
    stop: Arc<AtomicBool>,
) -> std::thread::JoinHandle<(Vec<Seen>, Vec<String>, V4l2Source)> {
    std::thread::Builder::new()
        .name(format!("cap-{}", src.camera_id()))
        .spawn(move || {
            let mut streams: Vec<Seen> = vec![Vec::new()];
            let mut events = Vec::new();
            src.open().expect("open");
            src.start().expect("start");
            while !stop.load(Ordering::SeqCst) {
                match src.next(Duration::from_millis(500)) {
                    Ok(f) => {
                        let s = (f.meta.sequence, f.meta.capture.0, f.data.len());
                        if let Some(last) = streams.last_mut() {
                            last.push(s);
                        }
                    }
                    Err(e @ SourceError::Disconnected { .. }) => {
                        events.push(format!("lost: {e}"));
                        let _ = src.stop();
                        loop {
                            if stop.load(Ordering::SeqCst) {
                                return (streams, events, src);
                            }
                            std::thread::sleep(Duration::from_millis(50));
                            if src.open().is_ok() && src.start().is_ok() {
                                events.push("back".into());
                                streams.push(Vec::new());
                                break;
                            }
                        }
                    }
                    Err(e) => events.push(format!("error: {e}")),
                }
            }
            (streams, events, src)
        })
        .expect("spawn")
}

#[test]
fn unplugged_camera_is_lost_and_reopened_while_the_others_lose_nothing() {
    let Some(rig) = rig(3, 1, 30) else { return };
    let stop = Arc::new(AtomicBool::new(false));
    let threads: Vec<_> = (0..3).map(|i| capture_thread(source(&rig, i, 30), stop.clone())).collect();
    std::thread::sleep(Duration::from_millis(1000));
    let old_video = rig.cam.video_path(1);
    rig.cam.command("1 unplug").expect("unplug");
    assert!(!old_video.exists(), "the node disappears when unplugged");
    std::thread::sleep(Duration::from_millis(800));
    rig.cam.command("FC0002 replug").expect("replug");
    let new_video = rig.cam.video_path(1);
    assert_ne!(old_video, new_video, "a replugged camera gets a new /dev/videoN");
    std::thread::sleep(Duration::from_millis(1500));
    stop.store(true, Ordering::SeqCst);
    let results: Vec<_> = threads.into_iter().map(|t| t.join().expect("join")).collect();
    for (i, (streams, events, src)) in results.iter().enumerate() {
        if i == 1 {
            assert_eq!(streams.len(), 2, "cam1 streamed before and after the replug: {events:?}");
            assert!(events[0].starts_with("lost:") && events[0].contains("ENODEV"), "{events:?}");
            assert_eq!(events[1], "back");
            assert!(streams[1].len() >= 20, "cam1 delivers again after replug ({} frames)", streams[1].len());
            assert_eq!(src.device_path(), Some(std::fs::canonicalize(&new_video).unwrap().as_path()));
            let st = src.counters().snapshot();
            assert_eq!((st.disconnects, st.opens), (1, 2));
            // The new stream is exactly what the replugged camera sent.
            assert_matches_sent(&streams[1], &rig.cam.sent(1), "cam1 after replug");
        } else {
            assert_eq!(streams.len(), 1, "cam{i} never lost its device: {events:?}");
            assert!(events.is_empty(), "cam{i}: {events:?}");
            assert_matches_sent(&streams[0], &rig.cam.sent(i), &format!("cam{i}"));
            assert_eq!(src.counters().snapshot().lost, 0);
        }
    }
    drop(results);
}

#[test]
fn dropped_frames_are_counted_from_sequence_gaps() {
    let Some(rig) = rig(1, 1, 60) else { return };
    let mut src = streaming(&rig, 0, 60);
    let mut seen = drain_for(&mut src, Duration::from_millis(300)).expect("frames");
    rig.cam.command("0 drop 5").expect("drop");
    seen.extend(drain_for(&mut src, Duration::from_millis(500)).expect("frames"));
    let gaps: u64 = seen.windows(2).map(|w| w[1].0 - w[0].0 - 1).sum();
    assert_eq!(gaps, 5);
    assert_eq!(src.counters().snapshot().lost, 5);
    assert_eq!(rig.cam.stats(0).dropped_injected, 5);
    assert_matches_sent(&seen, &rig.cam.sent(0), "cam0");
}

#[test]
fn corrupt_jpegs_and_error_buffers_are_counted_and_skipped() {
    let Some(rig) = rig(1, 1, 60) else { return };
    let mut src = streaming(&rig, 0, 60);
    let mut seen = drain_for(&mut src, Duration::from_millis(200)).expect("frames");
    rig.cam.command("0 corrupt 2").expect("corrupt");
    // drain_for asserts every frame handed out is a whole JPEG.
    seen.extend(drain_for(&mut src, Duration::from_millis(300)).expect("frames"));
    rig.cam.command("0 error 3").expect("error");
    seen.extend(drain_for(&mut src, Duration::from_millis(300)).expect("frames"));
    let st = src.counters().snapshot();
    assert_eq!((st.bad_jpeg, st.driver_errors), (2, 3));
    let s = rig.cam.stats(0);
    assert_eq!((s.corrupted, s.errored), (2, 3));
    // Skipped frames leave sequence gaps; nothing else is missing.
    assert_matches_sent(&seen, &rig.cam.sent(0), "cam0");
}

#[test]
fn enospc_at_streamon_names_usb_bandwidth_and_the_cameras_sharing_the_controller() {
    let Some(rig) = rig(4, 3, 30) else { return };
    let peers: Vec<(String, String)> =
        (0..4).map(|i| (format!("cam{i}"), rig.cam.by_id_path(i).to_string_lossy().into_owned())).collect();
    rig.cam.command("2 enospc once").expect("enospc");
    let sel = rig.cam.by_id_path(2).to_string_lossy().into_owned();
    let opts = V4l2Options { peers, ..Default::default() };
    let mut src = V4l2Source::new(camera("cam2", &sel, 30, &[]), Arc::new(SystemClock), opts);
    src.open().expect("open");
    let e = src.start().unwrap_err();
    let msg = e.to_string();
    for want in [
        "camera cam2",
        "ENOSPC",
        "USB bandwidth",
        "0000:01:00.0",
        "cam0 (usb-0000:01:00.0-1)",
        "cam1 (usb-0000:01:00.0-2)",
    ] {
        assert!(msg.contains(want), "message lacks {want:?}: {msg}");
    }
    assert!(!msg.contains("cam3"), "cam3 is on another controller: {msg}");
    assert!(msg.contains("Move cameras onto different USB controllers"), "{msg}");
    assert!(msg.ends_with(&sel), "path last: {msg}");
    assert_eq!(rig.cam.stats(2).enospc, 1);
    // Once the bandwidth is there, the same source starts.
    src.start().expect("start after ENOSPC cleared");
    src.next(Duration::from_secs(1)).expect("frame");
}

#[test]
fn jittered_timestamps_pass_through_unchanged() {
    let Some(rig) = rig(1, 1, 60) else { return };
    rig.cam.command("0 jitter 3000").expect("jitter");
    let mut src = streaming(&rig, 0, 60);
    let seen = drain_for(&mut src, Duration::from_millis(800)).expect("frames");
    assert_matches_sent(&seen, &rig.cam.sent(0), "cam0");
    let periods: Vec<i64> = seen.windows(2).map(|w| w[1].1 as i64 - w[0].1 as i64).collect();
    let spread = periods.iter().max().unwrap() - periods.iter().min().unwrap();
    assert!(spread > 1_000_000, "jitter of ±3 ms shows in the stamps (spread {spread} ns)");
}

#[test]
fn driver_adjusted_format_is_reported_plainly() {
    let Some(rig) = rig(1, 1, 60) else { return };
    rig.cam.command("0 adjust 640x480@30").expect("adjust");
    let mut src = source(&rig, 0, 60);
    let info = src.open().expect("open");
    assert_eq!((info.width, info.height), (640, 480));
    assert_eq!(info.frame_period_ns, 1_000_000_000 / 30);
    let a = src.adjustments().join("\n");
    assert!(a.contains("frame size: asked 320x240, the driver set 640x480"), "{a}");
    assert!(a.contains("frame rate: asked 60 fps, the driver set 30.00 fps"), "{a}");
    assert!(info.description.contains("driver adjusted"), "{}", info.description);
    src.start().expect("start");
    let f = src.next(Duration::from_secs(1)).expect("frame");
    assert_eq!((f.meta.width, f.meta.height), (640, 480));
}

#[test]
fn a_silent_camera_is_detected_by_timeout() {
    let Some(rig) = rig(1, 1, 30) else { return };
    let mut src = streaming(&rig, 0, 30);
    src.next(Duration::from_secs(1)).expect("frame");
    rig.cam.command("0 silence on").expect("silence");
    // Drain what was already done, then time out.
    let mut timed_out = None;
    for _ in 0..10 {
        match src.next(Duration::from_millis(200)) {
            Ok(_) => continue,
            Err(e) => {
                timed_out = Some(e);
                break;
            }
        }
    }
    let e = timed_out.expect("a timeout");
    assert!(matches!(e, SourceError::Timeout { waited_ms: 200, .. }), "{e}");
    assert!(e.to_string().contains("camera cam0: no frame within 200 ms"));
    assert_eq!(src.counters().snapshot().timeouts, 1);
    rig.cam.command("0 silence off").expect("resume");
    src.next(Duration::from_secs(1)).expect("frames resume");
}

#[test]
fn out_of_order_calls_get_driver_errnos_through_fuse() {
    let Some(rig) = rig(1, 1, 30) else { return };
    let path = rig.cam.video_path(0);
    let a = sys::Dev::open(&path).expect("open a");
    let b = sys::Dev::open(&path).expect("open b");
    let errno = |r: std::io::Result<()>| r.err().and_then(|e| e.raw_os_error());
    assert_eq!(errno(a.streamon()), Some(libc::EINVAL), "STREAMON without buffers");
    assert_eq!(a.reqbufs(4).expect("reqbufs"), 4);
    assert_eq!(b.reqbufs(4).err().and_then(|e| e.raw_os_error()), Some(libc::EBUSY), "queue owned by a");
    assert_eq!(errno(a.qbuf(7)), Some(libc::EINVAL), "index out of range");
    assert_eq!(a.dqbuf().err().and_then(|e| e.raw_os_error()), Some(libc::EINVAL), "DQBUF before STREAMON");
    assert_eq!(a.s_fmt(640, 480, u32::from_le_bytes(*b"MJPG")).err().and_then(|e| e.raw_os_error()), Some(libc::EBUSY));
    a.qbuf(0).expect("qbuf");
    assert_eq!(errno(a.qbuf(0)), Some(libc::EINVAL), "already queued");
    a.streamon().expect("streamon");
    assert_eq!(a.dqbuf().err().and_then(|e| e.raw_os_error()), Some(libc::EAGAIN), "non-blocking, nothing ready");
    assert_eq!(a.s_parm(1, 60).err().and_then(|e| e.raw_os_error()), Some(libc::EBUSY), "S_PARM while streaming");
    assert_ne!(a.poll(1000).expect("poll") & libc::POLLIN, 0, "poll wakes when a frame is done");
    let d = a.dqbuf().expect("dqbuf");
    assert_eq!((d.index, d.sequence), (0, 0));
    // Exposure is inactive while auto exposure is on.
    let exp = device::CID_EXPOSURE_ABSOLUTE;
    assert_eq!(a.set_control(exp, 80).err().and_then(|e| e.raw_os_error()), Some(libc::EACCES));
    rig.cam.command("0 unplug").expect("unplug");
    assert_eq!(a.querycap().err().and_then(|e| e.raw_os_error()), Some(libc::ENODEV));
    let rev = a.poll(0).expect("poll");
    assert_ne!(rev & libc::POLLERR, 0, "an unplugged device polls POLLERR");
}

#[test]
fn cameras_listing_groups_by_controller_and_warns_on_bandwidth() {
    let Some(rig) = rig(4, 3, 30) else { return };
    let cams = list::list_cameras(rig.cam.dir(), Path::new("/nonexistent-sys"));
    assert_eq!(cams.len(), 4);
    let c0 = &cams[0];
    assert_eq!(c0.card, "Gaitrig Fakecam Kiyo Pro");
    assert_eq!(c0.serial.as_deref(), Some("FC0001"));
    assert_eq!(c0.by_id.len(), 1);
    assert_eq!(c0.by_path.len(), 1);
    assert_eq!(c0.formats[0].fourcc, "MJPG");
    assert!(c0.formats[0].sizes.iter().any(|s| (s.width, s.height) == (1920, 1080) && s.fps.contains(&60.0)));
    let groups = list::group_by_controller(cams);
    assert_eq!(groups.len(), 2);
    assert_eq!(groups[0].controller, "0000:01:00.0");
    assert_eq!(groups[0].cameras.len(), 3);
    assert!(groups[0].warning.as_deref().is_some_and(|w| w.contains("ENOSPC")), "{:?}", groups[0].warning);
    assert!(groups[1].warning.is_none());
    let text = list::render(&groups);
    assert!(
        text.contains("USB controller 0000:01:00.0")
            && text.contains("WARNING")
            && text.contains("1920x1080 @ 60/30 fps")
    );
}

fn v4l2_ctl(args: &[&str]) -> std::process::Output {
    // v4l2-ctl learns the device type from /sys/dev/char/<major>:<minor>/uevent;
    // a FUSE file is a regular file (rdev 0:0), so give it that entry in a private
    // mount namespace. Everything else v4l2-ctl does goes through the V4L2 ioctls.
    let script = r#"mount -t tmpfs none /sys/dev/char && mkdir -p /sys/dev/char/0:0 && echo DEVNAME=video0 > /sys/dev/char/0:0/uevent && exec "$@""#;
    let out =
        std::process::Command::new("unshare").args(["-m", "sh", "-c", script, "sh", "v4l2-ctl"]).args(args).output();
    match out {
        Ok(o) => o,
        Err(e) => {
            panic!("running v4l2-ctl failed ({e}); install v4l-utils (apt-get install v4l-utils)")
        }
    }
}

#[test]
fn v4l2_ctl_reads_and_streams_the_emulated_camera() {
    let Some(rig) = rig(1, 1, 60) else { return };
    assert!(
        std::process::Command::new("v4l2-ctl").arg("--version").output().is_ok(),
        "v4l2-ctl is missing: apt-get install v4l-utils"
    );
    let dev = rig.cam.video_path(0).to_string_lossy().into_owned();
    let all = v4l2_ctl(&["-d", &dev, "--all"]);
    let text = String::from_utf8_lossy(&all.stdout);
    assert!(all.status.success(), "v4l2-ctl --all failed: {text}{}", String::from_utf8_lossy(&all.stderr));
    for want in [
        "Driver name      : uvcvideo",
        "Bus info         : usb-0000:01:00.0-1",
        "'MJPG'",
        "Frames per second: 60.000",
        "exposure_time_absolute",
        "value=250",
    ] {
        assert!(text.contains(want), "--all lacks {want:?}:\n{text}");
    }
    let fmts = v4l2_ctl(&["-d", &dev, "--list-formats-ext"]);
    let text = String::from_utf8_lossy(&fmts.stdout);
    assert!(
        text.contains("Size: Discrete 1920x1080") && text.contains("Interval: Discrete 0.017s (60.000 fps)"),
        "{text}"
    );
    let tmp = tempfile::tempdir().expect("tempdir");
    let out = tmp.path().join("stream.mjpg");
    let st = v4l2_ctl(&["-d", &dev, "--stream-mmap", "--stream-count=60", &format!("--stream-to={}", out.display())]);
    assert!(st.status.success(), "streaming failed: {}", String::from_utf8_lossy(&st.stderr));
    let data = std::fs::read(&out).expect("stream file");
    let jpegs = data.windows(3).filter(|w| *w == [0xFF, 0xD8, 0xFF]).count();
    assert_eq!(jpegs, 60, "60 JPEG frames streamed");
    let sent = rig.cam.sent(0);
    let expected: usize = sent.iter().filter(|f| f.delivered).take(60).map(|f| f.bytes as usize).sum();
    assert_eq!(data.len(), expected, "v4l2-ctl wrote exactly bytesused of each of the first 60 frames");
}

#[test]
fn gait_fakecam_binary_mounts_and_takes_commands_from_its_control_file() {
    if let Err(why) = fuse_available() {
        eprintln!("SKIPPED: needs FUSE: {why}");
        return;
    }
    use std::io::{BufRead, Write};
    let dir = tempfile::tempdir().expect("tempdir");
    let mnt = dir.path().join("dev");
    let mut child = std::process::Command::new(env!("CARGO_BIN_EXE_gait-fakecam"))
        .args(["--mount", &mnt.to_string_lossy(), "--cameras", "2", "--per-controller", "2", "--mode", "320x240@30"])
        .stdout(std::process::Stdio::piped())
        .spawn()
        .expect("spawn gait-fakecam");
    let mut line = String::new();
    std::io::BufReader::new(child.stdout.take().expect("stdout")).read_line(&mut line).expect("ready line");
    let ready: gaitrig::fakecam::Ready = serde_json::from_str(&line).expect("ready json");
    assert!(ready.ready);
    let by_id = ready.cameras[1].by_id.to_str().expect("by_id").to_string();
    let mut src = V4l2Source::new(camera("cam1", &by_id, 30, &[]), Arc::new(SystemClock), V4l2Options::default());
    src.open().expect("open through the binary's mount");
    src.start().expect("start");
    src.next(Duration::from_secs(1)).expect("frame");
    std::fs::OpenOptions::new()
        .write(true)
        .open(mnt.join("control"))
        .and_then(|mut f| f.write_all(b"1 unplug\n"))
        .expect("write control");
    let e = loop {
        match src.next(Duration::from_secs(1)) {
            Ok(_) => continue,
            Err(e) => break e,
        }
    };
    assert!(matches!(e, SourceError::Disconnected { .. }), "{e}");
    let status: gaitrig::fakecam::FakecamStatus =
        serde_json::from_slice(&std::fs::read(mnt.join("control")).expect("read status")).expect("status json");
    assert!(!status.cameras[1].present);
    assert!(status.cameras[0].present);
    // The way people write to such files: the shell opens it with O_TRUNC.
    let sh = std::process::Command::new("sh")
        .arg("-c")
        .arg(format!("echo 0 unplug > '{}'", mnt.join("control").display()))
        .output()
        .expect("sh");
    assert!(sh.status.success(), "echo 0 unplug > control: {}", String::from_utf8_lossy(&sh.stderr));
    let status: gaitrig::fakecam::FakecamStatus =
        serde_json::from_slice(&std::fs::read(mnt.join("control")).expect("read status")).expect("status json");
    assert!(!status.cameras[0].present, "{status:?}");
    let bad =
        std::fs::OpenOptions::new().write(true).open(mnt.join("control")).and_then(|mut f| f.write_all(b"1 explode\n"));
    assert!(bad.is_err(), "an unknown fault is refused");
    drop(src);
    nix::sys::signal::kill(nix::unistd::Pid::from_raw(child.id() as i32), nix::sys::signal::Signal::SIGTERM)
        .expect("SIGTERM");
    let st = child.wait().expect("wait");
    assert!(st.success(), "gait-fakecam exits cleanly on SIGTERM: {st}");
    assert!(!mnt.join("control").exists(), "unmounted");
}

mod common;

/// The shipped V4L2 rig file, pointed at an emulator's mount, with small modes.
fn v4l2_rig(dir: &Path, dev_root: &Path, cameras: usize, width: i64, height: i64) -> std::path::PathBuf {
    let text = std::fs::read_to_string(common::repo("firmware-config/rig.toml")).expect("rig.toml");
    let mut t: toml::Table = toml::from_str(&text).expect("rig.toml parses");
    let mut v = toml::Table::new();
    v.insert("dev_root".into(), toml::Value::String(dev_root.display().to_string()));
    t.insert("v4l2".into(), toml::Value::Table(v));
    let mut s = toml::Table::new();
    s.insert("cache_dir".into(), toml::Value::String(common::cache_dir().display().to_string()));
    t.insert("synthetic".into(), toml::Value::Table(s));
    common::small_mode(&mut t, width, height, cameras);
    let path = dir.join("rig.toml");
    std::fs::write(&path, toml::to_string(&t).expect("toml")).expect("write rig");
    path
}

/// Emulated cameras for a rig file, serving the synthetic rig's frames.
fn fakecam_for(cfg: &gaitrig::config::RigConfig, per_controller: usize) -> Fakecam {
    let specs = gaitrig::fakecam::specs_for_rig(cfg, per_controller);
    let mut feeds: Vec<Option<Box<dyn FrameFeed>>> = gaitrig::fakecam::feed::SyntheticFeed::for_rig(cfg)
        .expect("synthetic frames")
        .into_iter()
        .map(|f| Some(Box::new(f) as Box<dyn FrameFeed>))
        .collect();
    Fakecam::mount(
        &cfg.v4l2.dev_root,
        specs,
        |i| feeds[i].take().unwrap_or_else(|| Box::new(PatternFeed::default())),
        Arc::new(SystemClock),
    )
    .expect("mount")
}

/// A gaitd on `cameras` emulated 320x240 cameras, `per_controller` to a USB
/// controller, with its own tempdir, rig file and service prefix; `None`
/// (the test is skipped) without FUSE.
struct DaemonRig {
    dir: tempfile::TempDir,
    cfg: gaitrig::config::RigConfig,
    cam: Fakecam,
    prefix: String,
    config: std::path::PathBuf,
}

impl DaemonRig {
    fn new(cameras: usize, per_controller: usize, name: &str) -> Option<DaemonRig> {
        if let Err(why) = fuse_available() {
            eprintln!("SKIPPED: needs FUSE: {why}");
            return None;
        }
        let dir = tempfile::tempdir().expect("tempdir");
        let dev = dir.path().join("dev");
        let config = v4l2_rig(dir.path(), &dev, cameras, 320, 240);
        let cfg = gaitrig::config::load(&config).expect("config");
        let cam = fakecam_for(&cfg, per_controller);
        Some(DaemonRig { dir, cfg, cam, prefix: common::prefix(name), config })
    }

    fn spawn(&self) -> common::Gaitd {
        common::Gaitd::spawn(self.dir.path(), &self.config, &self.prefix)
    }

    /// A separate subscriber checking every frame of `ids`, keeping timestamps.
    fn monitor(&self, ids: &[String]) -> gaitrig::publish::monitor::Monitor {
        let opts = gaitrig::publish::monitor::MonitorOptions {
            keep_latencies: Some(100),
            keep_timestamps: true,
            buffer: self.cfg.publish.subscriber_buffer,
            wait: Default::default(),
        };
        gaitrig::publish::monitor::Monitor::start(&self.prefix, ids, opts, Arc::new(SystemClock)).expect("monitor")
    }
}

fn status(d: &common::Gaitd) -> gaitrig::daemon::Status {
    d.status_json()
}

#[test]
fn gaitd_on_seven_emulated_cameras_gets_every_frame_through_v4l2() {
    let Some(rig) = DaemonRig::new(7, 2, "v4l2-seven") else { return };
    let (cfg, cam) = (&rig.cfg, &rig.cam);
    let d = rig.spawn();
    let ids: Vec<String> = cfg.cameras.iter().map(|c| c.id.clone()).collect();
    assert_eq!(ids.len(), 7);
    let monitor = rig.monitor(&ids);
    let o = d.ctl(&["start"]);
    assert!(o.status.success() && common::text(&o).contains("capturing from 7 cameras"), "{}", common::text(&o));
    std::thread::sleep(Duration::from_millis(10_500));
    let st = status(&d);
    assert!(d.ctl(&["stop"]).status.success());
    std::thread::sleep(Duration::from_millis(300));
    let reports = monitor.finish().expect("reports");
    for (i, (r, c)) in reports.iter().zip(&st.cameras).enumerate() {
        assert_eq!(c.state, CameraState::Streaming, "{}: {c:?}", r.camera);
        assert_eq!(c.lost, 0, "{}: {c:?}", r.camera);
        assert_eq!(c.corrupt, 0, "{}: {c:?}", r.camera);
        assert!(r.frames >= 600, "{}: only {} frames in 10 s at 60 fps", r.camera, r.frames);
        assert_eq!(r.first_sequence, Some(0), "{}", r.camera);
        assert_eq!((r.sequence_gaps, r.reported_lost, r.bad_headers, r.bad_payloads), (0, 0, 0, 0), "{}", r.camera);
        // Header sequences 0..n and timestamps are exactly what the emulator sent.
        let sent: Vec<u64> = cam.sent(i).iter().filter(|f| f.delivered).map(|f| f.ts_ns).collect();
        assert!(sent.len() >= r.capture_ns.len(), "{}", r.camera);
        assert_eq!(r.capture_ns[..], sent[..r.capture_ns.len()], "{}: timestamps differ from the emulator's", r.camera);
        assert!(
            cam.sent(i).iter().take(r.capture_ns.len()).all(|f| f.delivered),
            "{}: emulator dropped frames",
            r.camera
        );
        // The rig file's UVC controls reached the camera.
        assert_eq!(cam.control(i, device::CID_EXPOSURE_AUTO), Some(1), "{}", r.camera);
        assert_eq!(cam.control(i, device::CID_EXPOSURE_ABSOLUTE), Some(80), "{}", r.camera);
        assert_eq!(cam.control(i, device::CID_FOCUS_AUTO), Some(0), "{}", r.camera);
        assert_eq!(cam.control(i, device::CID_POWER_LINE_FREQUENCY), Some(1), "{}", r.camera);
        let jpeg = r.sample_payload.as_ref().expect("payload");
        let h = turbojpeg::read_header(jpeg).expect("jpeg");
        assert_eq!((h.width, h.height), (320, 240));
    }
    assert_eq!(d.shutdown().code(), Some(0));
}

#[test]
fn gaitd_marks_an_unplugged_camera_lost_and_reopens_it_while_the_others_lose_nothing() {
    let Some(rig) = DaemonRig::new(3, 1, "v4l2-unplug") else { return };
    let cam = &rig.cam;
    let d = rig.spawn();
    let ids: Vec<String> = vec!["cam0".into(), "cam2".into()];
    let monitor = rig.monitor(&ids);
    assert!(d.ctl(&["start"]).status.success());
    std::thread::sleep(Duration::from_millis(1000));
    cam.command("1 unplug").expect("unplug");
    std::thread::sleep(Duration::from_millis(1500));
    let during = status(&d);
    let c1 = &during.cameras[1];
    assert_eq!(c1.state, CameraState::Lost, "{c1:?}");
    assert!(c1.error.as_deref().is_some_and(|e| e.contains("ENODEV")), "{c1:?}");
    assert_eq!(during.cameras[0].state, CameraState::Streaming);
    cam.command("1 replug").expect("replug");
    std::thread::sleep(Duration::from_millis(2500));
    let after = status(&d);
    let c1 = &after.cameras[1];
    assert_eq!(c1.state, CameraState::Streaming, "cam1 is back: {c1:?}");
    assert_eq!(c1.reopened, 1, "{c1:?}");
    assert!(c1.error.is_none(), "{c1:?}");
    assert!(d.ctl(&["stop"]).status.success());
    std::thread::sleep(Duration::from_millis(300));
    for (k, r) in monitor.finish().expect("reports").iter().enumerate() {
        let i = [0, 2][k];
        assert_eq!(after.cameras[i].lost, 0, "{}", r.camera);
        assert_eq!((r.sequence_gaps, r.reported_lost, r.bad_payloads), (0, 0, 0), "{}: lost nothing", r.camera);
        let sent: Vec<u64> = cam.sent(i).iter().filter(|f| f.delivered).map(|f| f.ts_ns).collect();
        assert_eq!(r.capture_ns[..], sent[..r.capture_ns.len()], "{}", r.camera);
        assert!(r.frames >= 250, "{}: {} frames", r.camera, r.frames);
    }
    assert_eq!(d.shutdown().code(), Some(0));
}

#[test]
fn gaitd_reports_enospc_in_plain_words_and_starts_the_other_cameras() {
    let Some(rig) = DaemonRig::new(3, 3, "v4l2-enospc") else { return };
    rig.cam.command("2 enospc on").expect("enospc");
    let d = rig.spawn();
    let o = d.ctl(&["start"]);
    let text = common::text(&o);
    assert!(text.contains("capturing from 2 of 3 cameras"), "{text}");
    for want in ["cam2", "USB bandwidth", "0000:01:00.0", "cam0 (usb-0000:01:00.0-1)", "cam1 (usb-0000:01:00.0-2)"] {
        assert!(text.contains(want), "start answer lacks {want:?}: {text}");
    }
    let st = status(&d);
    assert_eq!(st.cameras[0].state, CameraState::Streaming);
    assert_eq!(st.cameras[2].state, CameraState::Failed);
    assert!(st.cameras[2].error.as_deref().is_some_and(|e| e.contains("ENOSPC")));
    assert!(d.ctl(&["stop"]).status.success());
    assert_eq!(d.shutdown().code(), Some(0));
}

#[test]
fn gaitctl_cameras_lists_the_emulated_cameras_by_controller() {
    let Some(rig) = rig(3, 3, 30) else { return };
    let o = common::gaitctl(&["cameras", "--dev-root", &rig.cam.dir().to_string_lossy(), "--sys-root", "/nonexistent"]);
    let text = common::text(&o);
    assert!(o.status.success(), "{text}");
    for want in [
        "USB controller 0000:01:00.0",
        "3 camera(s)",
        "WARNING",
        "ENOSPC",
        "Gaitrig Fakecam Kiyo Pro",
        "serial: FC0002",
        "v4l/by-id/usb-Gaitrig_Fakecam_FC0003-video-index0",
        "320x240 @ 60/30 fps",
        "bus usb-0000:01:00.0-2",
    ] {
        assert!(text.contains(want), "gaitctl cameras lacks {want:?}:\n{text}");
    }
    let o = common::gaitctl(&["cameras", "--dev-root", &rig.cam.dir().to_string_lossy(), "--json"]);
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).expect("json");
    assert_eq!(v[0]["cameras"].as_array().map(Vec::len), Some(3));
}

#[test]
fn the_emulated_v4l2_source_passes_the_frame_source_conformance_suite() {
    use gaitrig::source::conformance::{Expect, check};
    let Some(rig) = rig(2, 1, 60) else { return };
    let mut a = source(&rig, 0, 60);
    check(&mut a, &Expect { frames: 60, max_gaps: 0, period_tolerance: 0.01 }).expect("conforms");
    // With frames dropped in the "driver", the gaps are reported as such.
    rig.cam.command("1 drop 3").expect("drop");
    let mut b = source(&rig, 1, 60);
    check(&mut b, &Expect { frames: 60, max_gaps: 3, period_tolerance: 0.1 }).expect("conforms with drops");
}
