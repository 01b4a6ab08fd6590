//! Benchmark: latency from "frame ready in the capture thread" to "sample
//! received in another process", with seven synthetic cameras at 60 fps,
//! against a baseline measured in the same run: bare iceoryx2 (a slice
//! publisher plus an event notifier, no daemon) carrying payloads of the same
//! size at the same total rate between two processes.
//!
//! Run by `tools/bench` (both without and with `--realtime`); alone:
//! `cargo run --release --example bench_latency -- --seconds 30 [--realtime]`.

use gaitrig::clock::{Clock, MonoNs, SharedClock, SystemClock};
use gaitrig::publish::monitor::{Monitor, MonitorOptions, Wait};
use iceoryx2::prelude::*;
use std::process::Command;
use std::sync::Arc;
use std::time::{Duration, Instant};

mod common;
use common::{BenchDaemon, arg};

fn percentile(sorted: &[u64], p: f64) -> u64 {
    if sorted.is_empty() {
        return 0;
    }
    sorted[((sorted.len() - 1) as f64 * p).round() as usize]
}

fn summary(name: &str, mut v: Vec<u64>) -> (u64, u64, u64) {
    v.sort_unstable();
    let (p50, p99, max) = (percentile(&v, 0.5), percentile(&v, 0.99), v.last().copied().unwrap_or(0));
    println!("{name:<44} {:>7} {:>9.1} {:>9.1} {:>9.1}", v.len(), p50 as f64 / 1e3, p99 as f64 / 1e3, max as f64 / 1e3);
    (p50, p99, max)
}

/// Child process of the baseline: publishes `payload` bytes at `rate` Hz.
fn raw_publisher(service: &str, payload: usize, rate: f64, seconds: f64) -> Result<(), Box<dyn std::error::Error>> {
    gaitrig::publish::quiet_iceoryx2();
    let clock = SystemClock;
    let node = NodeBuilder::new().create::<ipc::Service>()?;
    let name = ServiceName::new(service)?;
    let svc = node
        .service_builder(&name)
        .publish_subscribe::<[u8]>()
        .user_header::<u64>()
        .subscriber_max_buffer_size(8)
        .enable_safe_overflow(true)
        .open_or_create()?;
    let publisher = svc.publisher_builder().initial_max_slice_len(payload).create()?;
    let notifier = node.service_builder(&name).event().open_or_create()?.notifier_builder().create()?;
    let data = vec![0x5Au8; payload];
    let period = (1e9 / rate) as u64;
    // Give the subscriber time to connect.
    std::thread::sleep(Duration::from_millis(500));
    let mut next = clock.now();
    let end = clock.now().add_ns((seconds * 1e9) as u64);
    while clock.now() < end {
        clock.sleep_until(next);
        let ready = clock.now();
        let mut s = publisher.loan_slice_uninit(payload)?;
        *s.user_header_mut() = ready.0;
        let s = s.write_from_slice(&data);
        s.send()?;
        notifier.notify()?;
        next = next.add_ns(period);
    }
    Ok(())
}

fn baseline(payload: usize, rate: f64, seconds: f64, wait: Wait) -> Result<Vec<u64>, Box<dyn std::error::Error>> {
    let service = format!("gaitrig-bench-raw-{}", std::process::id());
    let mut child = Command::new(std::env::current_exe()?)
        .args(["--raw-publisher", &service, "--payload", &payload.to_string(), "--rate", &rate.to_string()])
        .args(["--seconds", &seconds.to_string()])
        .spawn()?;
    let node = NodeBuilder::new().create::<ipc::Service>()?;
    let name = ServiceName::new(&service)?;
    let clock = SystemClock;
    let t0 = Instant::now();
    let svc = loop {
        match node.service_builder(&name).publish_subscribe::<[u8]>().user_header::<u64>().open() {
            Ok(s) => break s,
            Err(_) if t0.elapsed() < Duration::from_secs(10) => std::thread::sleep(Duration::from_millis(20)),
            Err(e) => return Err(format!("baseline publisher did not appear: {e:?}").into()),
        }
    };
    let sub = svc.subscriber_builder().create()?;
    let listener = node.service_builder(&name).event().open_or_create()?.listener_builder().create()?;
    let mut lat = Vec::with_capacity((rate * seconds) as usize + 16);
    while child.try_wait()?.is_none() {
        if wait == Wait::Event {
            listener.timed_wait(|_| {}, Duration::from_millis(50))?;
        }
        let mut got = false;
        while let Some(s) = sub.receive()? {
            let now = clock.now().0;
            lat.push(now.saturating_sub(*s.user_header()));
            got = true;
        }
        if !got && wait == Wait::Spin {
            std::thread::yield_now();
        }
    }
    Ok(lat)
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    gaitrig::publish::quiet_iceoryx2();
    if let Some(service) = arg("--raw-publisher") {
        let payload: usize = arg("--payload").and_then(|v| v.parse().ok()).unwrap_or(300_000);
        let rate: f64 = arg("--rate").and_then(|v| v.parse().ok()).unwrap_or(420.0);
        let seconds: f64 = arg("--seconds").and_then(|v| v.parse().ok()).unwrap_or(10.0);
        return raw_publisher(&service, payload, rate, seconds);
    }
    let seconds: u64 = arg("--seconds").and_then(|v| v.parse().ok()).unwrap_or(30);
    // `--realtime`: gaitd's capture threads at SCHED_FIFO (as the systemd unit
    // allows), and this process's subscriber threads too, as a real-time
    // client on the lab PC would run.
    let realtime = std::env::args().any(|a| a == "--realtime");
    if realtime {
        gaitrig::daemon::rt::enable_capture_realtime();
    }
    let config_src = common::config_arg();
    let cfg = gaitrig::config::load(&config_src)?;
    let ids: Vec<String> = cfg.cameras.iter().map(|c| c.id.clone()).collect();

    println!("latency, frame ready in the capture thread -> sample received in another process");
    println!("{:<44} {:>7} {:>9} {:>9} {:>9}", "path", "frames", "p50 us", "p99 us", "max us");

    // Start gaitd first (it may render the synthetic rig on its first run).
    let dir = BenchDaemon::scratch("latency")?;
    let daemon =
        BenchDaemon::start("latency", &dir, &config_src, if realtime { &["--realtime"][..] } else { &[][..] })?;
    let prefix = daemon.prefix.clone();

    // Each wait mode in turn: the subscriber asleep on the publisher's event
    // (a wake-up per frame), then one thread polling all seven subscribers.
    let clock: SharedClock = Arc::new(SystemClock);
    let per_cam = (seconds as usize) * 61;
    let mut runs = Vec::new();
    for wait in [Wait::Event, Wait::Spin] {
        let monitor = Monitor::start(
            &prefix,
            &ids,
            MonitorOptions {
                keep_latencies: Some(per_cam),
                keep_timestamps: false,
                buffer: cfg.publish.subscriber_buffer,
                wait,
            },
            clock.clone(),
        )?;
        daemon.request(&gaitrig::control::Request::Start { record: None }, Duration::from_secs(30))?;
        let started = clock.now();
        clock.sleep_until(MonoNs(started.0 + seconds * 1_000_000_000));
        daemon.request(&gaitrig::control::Request::Stop, Duration::from_secs(30))?;
        std::thread::sleep(Duration::from_millis(200));
        runs.push((wait, monitor.finish()?));
    }
    daemon.shutdown();

    let mut met = true;
    for (wait, reports) in runs {
        // The mean payload of the synthetic cycle sets the baseline's payload size.
        let payload = reports.iter().filter_map(|r| r.sample_payload.as_ref().map(|p| p.len())).sum::<usize>()
            / reports.len().max(1);
        let all: Vec<u64> = reports.iter().flat_map(|r| r.latencies_ns.iter().copied()).collect();
        let gaps: u64 = reports.iter().map(|r| r.sequence_gaps).sum();
        let rate = 60.0 * ids.len() as f64;
        let base = baseline(payload, rate, (seconds as f64 / 2.0).max(5.0), wait)?;
        let mode = match wait {
            Wait::Event => "event wake-up",
            Wait::Spin => "polling subscriber",
        };
        println!("-- {mode}");
        let (b50, b99, _) = summary(&format!("baseline: bare iceoryx2, {} KB at {rate:.0} Hz", payload / 1000), base);
        let (g50, g99, gmax) = summary(&format!("gaitd: {} synthetic cameras x 60 fps", ids.len()), all);
        println!(
            "ratio gaitd/baseline: p50 {:.2}, p99 {:.2}",
            g50 as f64 / b50.max(1) as f64,
            g99 as f64 / b99.max(1) as f64
        );
        println!("goal: gaitd p99 < 100 us -> {}", if g99 < 100_000 { "met" } else { "NOT met" });
        println!("sequence gaps seen by the subscriber: {gaps}; max latency {:.1} us", gmax as f64 / 1e3);
        met &= g99 < 100_000 && gaps == 0;
    }
    if !met {
        println!("(the p99 goal or zero gaps was not met in at least one mode)");
    }
    Ok(())
}
