//! Benchmark: a run of the synthetic rig (seven 1080p60 MJPEG cameras) in a
//! real `gaitd` with undistortion on, for `--seconds` (default 60).
//!
//! It subscribes in this process to every camera's raw MJPEG stream
//! (`<prefix>/cam/<id>/frames`, sequence check by the publish monitor) and to
//! every undistorted image stream (`<prefix>/cam/<id>/image`), and at the end
//! prints, per camera: raw frames received and raw sequence gaps (must be 0),
//! the pool's counters from `gaitctl status` (received, published, dropped),
//! the images received here, their sequence gaps and the drops the daemon
//! reported in the images' `dropped_before` (the two must agree: every
//! undistorted frame that is missing is counted). On a 2-core machine the
//! workers cannot keep up with 420 frames/s, so the image streams drop while
//! the raw streams lose nothing. The calibration is the synthetic rig's true
//! lens ([`gaitrig::source::synthetic::camera_model`]), written to a
//! temporary file.
//!
//! `cargo run --release --example bench_undistort_rig -- [--seconds 60] [--config firmware-config/synthetic.toml]`

use gaitrig::calib::store::{Calibration, CameraCalibration};
use gaitrig::calib::undistort::shm::ImageSubscriber;
use gaitrig::clock::{MonoNs, SharedClock, SystemClock};
use gaitrig::control::{Request, ResponseBody, client};
use gaitrig::publish::monitor::{Monitor, MonitorOptions};
use iceoryx2::prelude::*;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

mod common;
use common::{BenchDaemon, arg};

/// What the image subscriber of one camera saw.
#[derive(Debug, Default, Clone)]
struct ImageStreamReport {
    images: u64,
    first: Option<u64>,
    last: Option<u64>,
    /// Missing sequence numbers between consecutive images.
    gaps: u64,
    /// Sum of `dropped_before` over the images after the first.
    reported_dropped: u64,
    bad_headers: u64,
    /// Pixel formats of the images (fourcc text; `YU12` or `422P` by `[undistort] chroma`).
    formats: std::collections::BTreeSet<String>,
    /// Capture times of the images, monotonic ns.
    captures: Vec<u64>,
}

/// Ticks of period `period_ns` (phase: the median capture phase of all
/// images, taken circularly about the first image's) on which every one of
/// `streams` has an image, and on which at least one has: how many framesets
/// of undistorted images a live consumer (a triangulating pose estimator)
/// can form.
fn frameset_ticks(streams: &[&[u64]], period_ns: u64) -> (usize, usize) {
    use gaitrig::calib::undistort::stride::tick;
    let Some(&t0) = streams.iter().find_map(|s| s.first()) else {
        return (0, 0);
    };
    // Phases relative to the first image's, in [-P/2, P/2): the residuals
    // of the ticks about it.
    let mut rel: Vec<i64> = streams.iter().flat_map(|s| s.iter()).map(|&t| tick(t, t0 as i64, period_ns).1).collect();
    rel.sort_unstable();
    let phase = t0 as i64 + rel.get(rel.len() / 2).copied().unwrap_or(0);
    let mut ticks: std::collections::HashMap<i64, usize> = std::collections::HashMap::new();
    for s in streams {
        let mut mine: Vec<i64> = s.iter().map(|&t| tick(t, phase, period_ns).0).collect();
        mine.dedup();
        for k in mine {
            *ticks.entry(k).or_default() += 1;
        }
    }
    (ticks.values().filter(|&&n| n == streams.len()).count(), ticks.len())
}

fn image_subscriber(
    prefix: String,
    camera: String,
    stop: Arc<AtomicBool>,
) -> Result<ImageStreamReport, Box<dyn std::error::Error + Send + Sync>> {
    let node = NodeBuilder::new().create::<ipc::Service>()?;
    let t0 = Instant::now();
    let sub = loop {
        match ImageSubscriber::open(&node, &prefix, &camera) {
            Ok(s) => break s,
            Err(e) if t0.elapsed() > Duration::from_secs(30) => return Err(e.into()),
            Err(_) => std::thread::sleep(Duration::from_millis(20)),
        }
    };
    let mut r = ImageStreamReport::default();
    while !stop.load(Ordering::Relaxed) {
        let mut got = false;
        while let Some(s) = sub.receive()? {
            got = true;
            let h = *s.user_header();
            if h.validate().is_err() {
                r.bad_headers += 1;
                continue;
            }
            r.formats.insert(String::from_utf8_lossy(&h.pixel_format.to_le_bytes()).into_owned());
            if let Some(last) = r.last {
                r.gaps += h.sequence.saturating_sub(last + 1);
                r.reported_dropped += h.dropped_before as u64;
            } else {
                r.first = Some(h.sequence);
            }
            r.last = Some(h.sequence);
            r.images += 1;
            r.captures.push(h.capture_mono_ns);
        }
        if !got {
            std::thread::sleep(Duration::from_micros(500));
        }
    }
    Ok(r)
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    gaitrig::publish::quiet_iceoryx2();
    let seconds: u64 = arg("--seconds").and_then(|v| v.parse().ok()).unwrap_or(60);
    let config_src = common::config_arg();
    let dir = BenchDaemon::scratch("undistort-rig")?;
    let cfg = gaitrig::config::load(&config_src)?;
    let ids: Vec<String> = cfg.cameras.iter().map(|c| c.id.clone()).collect();

    // The synthetic rig's true lenses as the calibration.
    let mut cal = Calibration { board: "truth".into(), created: "synthetic".into(), ..Default::default() };
    for cam in &cfg.cameras {
        let m = gaitrig::source::synthetic::camera_model(&cfg, cam);
        cal.upsert(CameraCalibration::new(&cam.id, &m.intrinsics, &m.distortion, 0.0, 0, "synthetic"));
    }
    let cal_path = dir.join("calibration.toml");
    gaitrig::calib::store::save(&cal, &cal_path)?;

    let daemon = BenchDaemon::start(
        "undistort-rig",
        &dir,
        &config_src,
        &["--calibration", cal_path.to_str().unwrap_or_default()],
    )?;
    let (socket, prefix) = (daemon.socket.clone(), daemon.prefix.clone());

    let clock: SharedClock = Arc::new(SystemClock);
    let monitor = Monitor::start(
        &prefix,
        &ids,
        MonitorOptions {
            keep_latencies: None,
            keep_timestamps: false,
            buffer: cfg.publish.subscriber_buffer,
            ..Default::default()
        },
        clock.clone(),
    )?;
    client::request(&socket, &Request::Start { record: None }, Duration::from_secs(30))?;
    // The image services exist once the run has started.
    let stop = Arc::new(AtomicBool::new(false));
    let subs: Vec<_> = ids
        .iter()
        .map(|id| {
            let (p, c, s) = (prefix.clone(), id.clone(), stop.clone());
            std::thread::Builder::new()
                .name(format!("img-{id}"))
                .spawn(move || image_subscriber(p, c, s).map_err(|e| e.to_string()))
        })
        .collect::<Result<_, _>>()?;
    let started = clock.now();
    clock.sleep_until(MonoNs(started.0 + seconds * 1_000_000_000));
    let status = client::request(&socket, &Request::Status, Duration::from_secs(10))?;
    client::request(&socket, &Request::Stop, Duration::from_secs(30))?;
    std::thread::sleep(Duration::from_millis(300));
    stop.store(true, Ordering::Relaxed);
    let raw = monitor.finish()?;
    let images: Vec<Result<ImageStreamReport, String>> =
        subs.into_iter().map(|h| h.join().unwrap_or_else(|_| Err("subscriber panicked".into()))).collect();
    daemon.shutdown();

    let pool = match status.body {
        ResponseBody::Status { status } => status.undistort().cloned().unwrap_or_default(),
        _ => Default::default(),
    };
    let pool_cam = |id: &str| -> (u64, u64, u64) {
        let Some(c) = pool.cameras.iter().find(|c| c.id == id) else { return (0, 0, 0) };
        let dropped = c.dropped_queue + c.dropped_oversize + c.decode_errors + c.sink_errors + c.dropped_stride;
        (c.received, c.processed, dropped)
    };

    println!(
        "synthetic rig, {} cameras x {}x{} MJPEG at {} fps, undistortion on, {seconds} s (counters at {seconds} s)",
        ids.len(),
        cfg.cameras.first().map(|c| c.mode.width).unwrap_or(0),
        cfg.cameras.first().map(|c| c.mode.height).unwrap_or(0),
        cfg.cameras.first().map(|c| c.mode.fps).unwrap_or(0),
    );
    println!(
        "| {:<8} | {:>9} | {:>8} | {:>9} | {:>9} | {:>8} | {:>9} | {:>9} | {:>9} |",
        "camera", "raw recv", "raw gaps", "pool recv", "published", "dropped", "img recv", "img gaps", "img reprt"
    );
    let (mut raw_gaps, mut raw_frames, mut all_dropped, mut mismatch) = (0u64, 0u64, 0u64, 0u64);
    let mut formats = std::collections::BTreeSet::new();
    for (id, img) in ids.iter().zip(&images) {
        let r = raw.iter().find(|r| &r.camera == id);
        let (rf, rg) = r.map(|r| (r.frames, r.sequence_gaps + r.bad_headers + r.bad_payloads)).unwrap_or((0, 0));
        raw_gaps += rg;
        raw_frames += rf;
        let (pr, pp, pd) = pool_cam(id);
        all_dropped += pd;
        match img {
            Ok(i) => {
                formats.extend(i.formats.iter().cloned());
                if i.gaps != i.reported_dropped || i.bad_headers > 0 {
                    mismatch += 1;
                }
                println!(
                    "| {id:<8} | {rf:>9} | {rg:>8} | {pr:>9} | {pp:>9} | {pd:>8} | {:>9} | {:>9} | {:>9} |",
                    i.images, i.gaps, i.reported_dropped
                );
            }
            Err(e) => {
                mismatch += 1;
                println!("| {id:<8} | {rf:>9} | {rg:>8} | {pr:>9} | {pp:>9} | {pd:>8} | image subscriber failed: {e}");
            }
        }
    }
    let busy: Vec<f64> = pool.worker_busy_s.clone();
    let per_busy = pool.frames_per_busy_s;
    println!(
        "undistortion: {} images published, {all_dropped} dropped and counted ({} of them on the rig ticks the stride leaves out; stride {} at the end, `[undistort] stride = {}`); {per_busy:.1} images per busy worker-second; worker busy s {busy:?}",
        pool.images, pool.dropped_stride, pool.stride, cfg.undistort.stride,
    );
    println!(
        "undistorted image pixel formats: {formats:?} (rig file `[undistort] chroma = \"{}\"`)",
        cfg.undistort.chroma
    );
    println!(
        "raw MJPEG streams: {raw_frames} frames received, {raw_gaps} sequence gaps -> {}",
        if raw_gaps == 0 && raw_frames > 0 { "nothing lost" } else { "FRAMES LOST" }
    );
    println!(
        "undistorted streams: gaps seen by the subscribers {} the drops the daemon reported -> {}",
        if mismatch == 0 { "equal" } else { "differ from" },
        if mismatch == 0 { "every missing image is counted" } else { "MISMATCH (see table)" }
    );
    let fps = cfg.cameras.first().map(|c| c.mode.fps).unwrap_or(60).max(1) as u64;
    let streams: Vec<&[u64]> = images.iter().filter_map(|i| i.as_ref().ok()).map(|i| i.captures.as_slice()).collect();
    let (complete, any) = frameset_ticks(&streams, 1_000_000_000 / fps);
    println!(
        "undistorted framesets: {complete} rig ticks with an image from all {} cameras ({:.1} a second), {any} ticks with any",
        streams.len(),
        complete as f64 / seconds.max(1) as f64
    );
    if raw_gaps > 0 || raw_frames == 0 || mismatch > 0 {
        return Err("the run lost raw frames or left undistorted drops uncounted".into());
    }
    Ok(())
}
