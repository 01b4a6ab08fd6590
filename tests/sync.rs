//! Sync end-to-end tests: the trigger box over a pseudo-terminal, the sync
//! flash on rendered frames, and phase alignment against a running gaitd.

mod common;

use gaitrig::clock::{SharedClock, SystemClock};
use gaitrig::sync::trigger::{TriggerBox, TriggerEvent, TriggerSettings, configure_tty, trigger_sink_of};
use rand::{Rng, SeedableRng};
use std::io::{Read, Write};
use std::os::fd::{AsFd, OwnedFd};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;

/// A simulated trigger box on the master side of a pty: its own clock (µs,
/// 50 ppm fast, arbitrary origin), serial latency, input edges at known
/// true times.
struct SimBox {
    stop: Arc<AtomicBool>,
    thread: Option<std::thread::JoinHandle<()>>,
    /// Device µs -> true rig ns of every edge it reported.
    truth: Arc<Mutex<Vec<(u64, u64)>>>,
}

fn dev_us(rig_ns: u64, ppm: f64) -> u64 {
    ((rig_ns as f64 + 3.3e12) * (1.0 + ppm * 1e-6) / 1e3) as u64
}

impl SimBox {
    fn start(master: OwnedFd, clock: SharedClock, ppm: f64, version: u32, edge_every_ms: u64) -> SimBox {
        let stop = Arc::new(AtomicBool::new(false));
        let truth = Arc::new(Mutex::new(Vec::new()));
        let (s, t) = (stop.clone(), truth.clone());
        let thread = std::thread::Builder::new()
            .name("sim-trigger".into())
            .spawn(move || {
                let mut port = std::fs::File::from(master);
                let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(9);
                let mut line = Vec::new();
                let mut next_edge = clock.now().add_ns(edge_every_ms * 1_000_000);
                let mut rising = true;
                let mut buf = [0u8; 256];
                while !s.load(Ordering::Relaxed) {
                    let now = clock.now();
                    if now >= next_edge {
                        // The edge happened at `next_edge`; the report leaves 0.3-3 ms later.
                        let truth_ns = next_edge.0;
                        let d = dev_us(truth_ns, ppm);
                        t.lock().expect("truth").push((d, truth_ns));
                        clock.sleep_until(now.add_ns(rng.random_range(300_000..3_000_000)));
                        let _ = port.write_all(format!("EDGE 1 {} {d}\n", if rising { "R" } else { "F" }).as_bytes());
                        rising = !rising;
                        next_edge = next_edge.add_ns(edge_every_ms * 1_000_000 + rng.random_range(0..10_000_000));
                        continue;
                    }
                    let ms = (next_edge.since(now) / 1_000_000).clamp(1, 50) as u16;
                    let mut fds = [nix::poll::PollFd::new(port.as_fd(), nix::poll::PollFlags::POLLIN)];
                    if nix::poll::poll(&mut fds, nix::poll::PollTimeout::from(ms)).unwrap_or(0) == 0 {
                        continue;
                    }
                    let n = match port.read(&mut buf) {
                        Ok(n) => n,
                        Err(_) => break,
                    };
                    for &b in &buf[..n] {
                        if b != b'\n' {
                            line.push(b);
                            continue;
                        }
                        let cmd = String::from_utf8_lossy(&line).to_string();
                        line.clear();
                        let parts: Vec<&str> = cmd.split_whitespace().collect();
                        // Serial latency before the box handles it and after it answers.
                        clock.sleep_until(clock.now().add_ns(rng.random_range(100_000..1_000_000)));
                        let stamp = dev_us(clock.now().0, ppm);
                        clock.sleep_until(clock.now().add_ns(rng.random_range(100_000..1_000_000)));
                        let reply = match parts.as_slice() {
                            ["HELLO"] => format!("HELLO gaittrig {version} simulated box\n"),
                            ["PING", n] => format!("PONG {n} {stamp}\n"),
                            ["FLASH", n, _dur] => format!("FLASH {n} {stamp}\n"),
                            _ => format!("ERR unknown command {cmd}\n"),
                        };
                        let _ = port.write_all(reply.as_bytes());
                    }
                }
            })
            .expect("spawn sim");
        SimBox { stop, thread: Some(thread), truth }
    }
}

impl Drop for SimBox {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

fn pty() -> (OwnedFd, OwnedFd, std::path::PathBuf) {
    let p = nix::pty::openpty(None, None).expect("openpty");
    let path = nix::unistd::ttyname(&p.slave).expect("ttyname");
    configure_tty(&p.slave, 115_200, &path).expect("raw pty");
    (p.master, p.slave, path)
}

#[test]
fn trigger_edges_land_on_the_rig_clock_within_1ms_with_50ppm_drift() {
    let clock: SharedClock = Arc::new(SystemClock);
    let (master, _slave, path) = pty();
    let sim = SimBox::start(master, clock.clone(), 50.0, 1, 40);
    let (tx, rx) = crossbeam_channel::bounded::<TriggerEvent>(1024);
    let mut settings = TriggerSettings::new(&path);
    settings.ping_interval = Duration::from_millis(50);
    let mut tb = TriggerBox::open(settings, clock.clone(), clock.realtime_mapping(), trigger_sink_of(tx))
        .expect("open trigger box");
    assert_eq!(tb.name, "simulated box");
    let flash = tb.flash(20_000).expect("flash");
    // The LED went on after we asked and before the report came back.
    let since_flash = clock.now().diff(flash.rig);
    assert!((0..50_000_000).contains(&since_flash), "flash mapped {since_flash} ns before now");
    clock.sleep_until(clock.now().add_ns(2_500_000_000));
    tb.close();
    let events: Vec<TriggerEvent> = rx.try_iter().collect();
    let truth = sim.truth.lock().expect("truth").clone();
    assert!(events.len() >= 20, "{} edges", events.len());
    let mut worst = 0i64;
    for (i, ev) in events.iter().enumerate() {
        let &(_, true_ns) = truth.iter().find(|(d, _)| *d == ev.device_us).expect("edge the box reported");
        let err = ev.rig_mono_ns as i64 - true_ns as i64;
        worst = worst.max(err.abs());
        assert_eq!(ev.sequence, i as u64);
        assert_eq!(ev.rising, (i % 2 == 0) as u32);
    }
    let (drift, resid) = tb.clock_fit();
    println!(
        "trigger over pty: {} edges, worst error {:.3} ms, fitted drift {:?} ppm, residual {:?} ns",
        events.len(),
        worst as f64 / 1e6,
        drift.map(|d| d.round()),
        resid.map(|r| r.round())
    );
    assert!(worst < 1_000_000, "worst edge error {worst} ns");
    assert_eq!(tb.protocol_errors(), 0);
    assert_eq!(tb.events().len(), events.len());
}

/// gaitd's wiring: `[sync] trigger` opens the box and its edges are
/// published on `<prefix>/trigger` for any subscriber.
#[test]
fn configured_trigger_box_publishes_edges_on_iceoryx2() {
    gaitrig::publish::quiet_iceoryx2();
    let clock: SharedClock = Arc::new(SystemClock);
    let (master, _slave, tty) = pty();
    let _sim = SimBox::start(master, clock.clone(), 50.0, 1, 30);
    let dir = tempfile::tempdir().expect("tmp");
    let trig = std::fs::read_to_string(common::repo("firmware-config/trigger.toml")).expect("trigger.toml");
    let trig = trig.replace("/dev/serial/by-id/usb-gaitrig_trigger_box-if00", &tty.display().to_string());
    std::fs::write(dir.path().join("trigger.toml"), trig).expect("write");
    let rig = common::write_rig(dir.path(), |t| {
        let mut sync = toml::Table::new();
        sync.insert("trigger".into(), toml::Value::String("trigger.toml".into()));
        t.insert("sync".into(), toml::Value::Table(sync));
    });
    let cfg = gaitrig::config::load(&rig).expect("rig");
    let prefix = common::prefix("trigger-wiring");
    let tb =
        gaitrig::sync::wiring::open_trigger(&cfg, &rig, &prefix, clock.clone()).expect("open").expect("configured");
    let sub = gaitrig::sync::publish::RecordSubscriber::<TriggerEvent>::open(
        "test-trigger-sub",
        &gaitrig::sync::publish::trigger_service(&prefix),
        64,
    )
    .expect("subscribe");
    let mut got = None;
    for _ in 0..50 {
        if let Some(ev) = sub.next(Duration::from_millis(100)).expect("receive") {
            got = Some(ev);
            break;
        }
    }
    let ev = got.expect("an edge over shared memory");
    assert_eq!(ev.input, 1);
    assert!(ev.rig_mono_ns > 0 && ev.rig_realtime_ns > 1_600_000_000_000_000_000);
    assert!(!tb.events().is_empty());
    let no = gaitrig::config::RigConfig { sync: Default::default(), ..cfg };
    assert!(gaitrig::sync::wiring::open_trigger(&no, &rig, &prefix, clock).expect("none").is_none());
}

#[test]
fn trigger_box_with_another_protocol_version_is_refused_by_path() {
    let clock: SharedClock = Arc::new(SystemClock);
    let (master, _slave, path) = pty();
    let _sim = SimBox::start(master, clock.clone(), 0.0, 2, 1000);
    let (tx, _rx) = crossbeam_channel::bounded::<TriggerEvent>(4);
    let err =
        TriggerBox::open(TriggerSettings::new(&path), clock.clone(), clock.realtime_mapping(), trigger_sink_of(tx))
            .expect_err("version 2 must be refused");
    let msg = err.to_string();
    assert!(msg.contains("protocol version 2") && msg.ends_with(&path.display().to_string()), "{msg}");
}

#[test]
fn missing_trigger_box_names_the_device() {
    let clock: SharedClock = Arc::new(SystemClock);
    let (tx, _rx) = crossbeam_channel::bounded::<TriggerEvent>(4);
    let path = std::path::Path::new("/dev/does-not-exist-trigger");
    let err =
        TriggerBox::open(TriggerSettings::new(path), clock.clone(), clock.realtime_mapping(), trigger_sink_of(tx))
            .expect_err("no device");
    assert!(err.to_string().contains("/dev/does-not-exist-trigger"), "{err}");
}

mod flash_sync {
    use gaitrig::clock::{CameraOffsets, Dejitter, MonoNs};
    use gaitrig::sync::assemble::{Assembler, AssemblerConfig};
    use gaitrig::sync::flash::{
        CameraTiming, FlashWindow, RowTiming, frames_around, measure_offset, median_offset, overlay_flash,
    };
    use gaitrig::sync::stats::{SkewHistogram, SkewSummary};
    use rand::{Rng, SeedableRng};
    use rand_distr::{Distribution, Normal};

    fn base_frame(w: usize, h: usize, seed: u64) -> Vec<u8> {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        let mut rgb = vec![0u8; w * h * 3];
        for (i, px) in rgb.chunks_mut(3).enumerate() {
            let (x, y) = (i % w, i / w);
            let v = (40 + x * 60 / w + y * 40 / h) as i32 + rng.random_range(-12..12);
            px.copy_from_slice(&[v.clamp(0, 255) as u8, (v + 4).clamp(0, 255) as u8, (v - 4).clamp(0, 255) as u8]);
        }
        let img = turbojpeg::Image {
            pixels: rgb.as_slice(),
            width: w,
            pitch: w * 3,
            height: h,
            format: turbojpeg::PixelFormat::RGB,
        };
        turbojpeg::compress(img, 85, turbojpeg::Subsamp::Sub2x1).expect("encode").to_vec()
    }

    /// Frameset skew of the rig's timestamps with the given offsets:
    /// (|exposure - tick| distribution, per-frameset spread, completeness).
    fn skew(
        reported: &[Vec<MonoNs>],
        offsets: &CameraOffsets,
        period: u64,
        dejitter: bool,
    ) -> (SkewSummary, SkewSummary, f64) {
        let mut dj: Vec<Dejitter> = reported.iter().map(|_| Dejitter::new(period, 256, 16, 3_000_000)).collect();
        let mut asm = Assembler::new(AssemblerConfig::for_period(reported.len(), period)).expect("config");
        let mut events: Vec<(MonoNs, usize, u64)> = reported
            .iter()
            .enumerate()
            .flat_map(|(c, ts)| ts.iter().enumerate().map(move |(k, &t)| (t, c, k as u64)))
            .collect();
        events.sort();
        let mut abs = SkewHistogram::new();
        let mut spread = SkewHistogram::new();
        let mut sink = |f: &gaitrig::sync::frameset::Frameset| {
            for c in 0..f.camera_count as usize {
                if f.is_present(c) {
                    abs.record(f.cameras[c].skew_ns.unsigned_abs() as u64);
                }
            }
            if f.present >= 2 {
                spread.record(f.spread_ns as u64);
            }
        };
        for &(t, c, k) in &events {
            asm.poll(t, &mut sink);
            let e = if dejitter { dj[c].correct(k, t) } else { t };
            asm.push(c, k, t, offsets.correct(c, e), t);
        }
        asm.flush(&mut sink);
        (abs.summary(), spread.summary(), asm.status().completeness)
    }

    fn show(label: &str, s: &SkewSummary) -> String {
        format!(
            "{label}: p50 {:.3} ms, p99 {:.3} ms, max {:.3} ms (n = {})",
            s.p50_us / 1e3,
            s.p99_us / 1e3,
            s.max_us / 1e3,
            s.count
        )
    }

    /// Seven cameras exposing in phase (as a triggered rig would) whose
    /// timestamps carry latency offsets spread over 0-8 ms and 1 ms of
    /// jitter (normal, sigma 0.33 ms: +-1 ms at 3 sigma). Six flashes are
    /// rendered into real MJPEG frames through the rolling-shutter model;
    /// the onsets recover every offset within 1 ms, and the frameset skew
    /// drops from several ms to under 1.5 ms at p99.
    #[test]
    fn flash_recovers_latency_offsets_and_frameset_skew_drops() {
        let (w, h) = (320usize, 240u32);
        let period = 16_666_667u64;
        let line_ns = period as f64 * 0.9 / h as f64;
        let exposure_ns = 4_000_000.0;
        let truth_ms = [0.4, 1.7, 2.9, 4.2, 5.3, 6.6, 7.9];
        let jitter = Normal::new(0.0, 330_000.0).expect("normal");
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(44);
        let s0 = 20_000_000_000u64;
        let frames = 300usize; // 5 s at 60 fps
        let flashes: Vec<FlashWindow> = (0..6)
            .map(|i| FlashWindow {
                on: MonoNs(s0 + 250_000_000 + i * 737_000_000 + rng.random_range(0..3_000_000)),
                duration_ns: 60_000_000,
            })
            .collect();
        let timing = CameraTiming {
            period_ns: period as f64,
            line_ns,
            exposure_ns,
            region: [0.0, 0.0, 1.0, 1.0],
            min_step: 20.0,
        };
        let mut reported_all = Vec::new();
        let mut estimated = CameraOffsets::zero(truth_ms.len());
        let mut report = Vec::new();
        for (c, off_ms) in truth_ms.iter().enumerate() {
            let base = base_frame(w, h as usize, c as u64);
            let exposure_start: Vec<u64> = (0..frames as u64).map(|k| s0 + k * period).collect();
            let mut last = 0;
            let reported: Vec<MonoNs> = exposure_start
                .iter()
                .map(|&s| {
                    let t = (s as f64 + off_ms * 1e6 + jitter.sample(&mut rng)).round() as u64;
                    last = t.max(last + 1);
                    MonoNs(last)
                })
                .collect();
            // The camera's own clock is regular: measure against de-jittered timestamps.
            let mut dj = Dejitter::new(period, 512, 1, 3_000_000);
            for (k, &t) in reported.iter().enumerate() {
                dj.correct(k as u64, t);
            }
            // Every frame's time from the fit over all of them.
            let fit = *dj.estimate().expect("fit");
            let fitted: Vec<MonoNs> = (0..frames as u64).map(|k| fit.predict(k)).collect();
            let mut per_flash = Vec::new();
            for f in &flashes {
                let range = frames_around(&reported, f.on, period as f64);
                let rendered: Vec<(MonoNs, Vec<u8>)> = range
                    .map(|k| {
                        let t = RowTiming { row0_start: MonoNs(exposure_start[k]), line_ns, exposure_ns, height: h };
                        let jpg = overlay_flash(
                            &format!("cam{c}"),
                            &base,
                            &t,
                            std::slice::from_ref(f),
                            timing.region,
                            90.0,
                            85,
                        )
                        .expect("overlay")
                        .unwrap_or_else(|| base.clone());
                        (fitted[k], jpg)
                    })
                    .collect();
                let view: Vec<(MonoNs, &[u8])> = rendered.iter().map(|(t, j)| (*t, j.as_slice())).collect();
                if let Some(o) = measure_offset(&format!("cam{c}"), &view, f.on, &timing).expect("measure") {
                    per_flash.push(o);
                }
            }
            let est = median_offset(&per_flash).expect("at least one usable flash");
            estimated.set(c, est);
            let err_ms = est as f64 / 1e6 - off_ms;
            report.push(format!(
                "cam{c}: true {off_ms:.2} ms, estimated {:.3} ms (error {err_ms:+.3} ms, {} of 6 flashes)",
                est as f64 / 1e6,
                per_flash.len()
            ));
            assert!(err_ms.abs() < 1.0, "cam{c}: offset {est} ns vs {off_ms} ms");
            reported_all.push(reported);
        }
        let (before, before_spread, before_c) =
            skew(&reported_all, &CameraOffsets::zero(truth_ms.len()), period, false);
        let (raw, raw_spread, raw_c) = skew(&reported_all, &estimated, period, false);
        let (after, after_spread, after_c) = skew(&reported_all, &estimated, period, true);
        println!("sync flash offsets:\n  {}", report.join("\n  "));
        println!(
            "frameset skew before sync: {} ; spread {} ; completeness {:.3}",
            show("|skew|", &before),
            show("", &before_spread),
            before_c
        );
        println!(
            "frameset skew after sync, raw timestamps: {} ; spread {} ; completeness {:.3}",
            show("|skew|", &raw),
            show("", &raw_spread),
            raw_c
        );
        println!(
            "frameset skew after sync, de-jittered:    {} ; spread {} ; completeness {:.3}",
            show("|skew|", &after),
            show("", &after_spread),
            after_c
        );
        assert!(raw.p99_us < 1_500.0, "after, raw: {raw:?}");
        assert!(before.p99_us > 3_000.0, "before: {before:?}");
        assert!(after.p99_us < 1_500.0 && after_spread.p99_us < 1_500.0, "after: {after:?} {after_spread:?}");
        assert!(after_c > 0.99, "completeness after {after_c}");
    }
}

mod align_phase {
    use super::common::*;
    use gaitrig::sync::frameset::Frameset;
    use gaitrig::sync::publish::{RecordSubscriber, frameset_service};
    use std::time::Duration;

    /// Free-running synthetic cameras pick a random exposure phase at every
    /// stream start; `gaitctl sync --align-phase` restarts streams until
    /// every camera is within 1 ms of the rig tick. Then the published
    /// framesets are complete, with every |skew| within 1 ms (+ jitter).
    #[test]
    fn align_phase_brings_free_running_cameras_onto_the_tick() {
        let dir = tempfile::tempdir().expect("tmp");
        let config = write_rig(dir.path(), |t| {
            small_mode(t, 160, 120, 7);
            let mut offsets = toml::Table::new();
            if let Some(toml::Value::Array(cams)) = t.get_mut("camera") {
                for c in cams {
                    let id = c.get("id").and_then(|v| v.as_str()).unwrap_or_default().to_string();
                    if let Some(toml::Value::Table(s)) = c.get_mut("synthetic") {
                        s.insert("random_phase".into(), toml::Value::Boolean(true));
                        // The offsets are known (as if measured by the sync flash).
                        offsets.insert(id, s.get("offset_ms").cloned().unwrap_or(toml::Value::Float(0.0)));
                    }
                }
            }
            let mut sync = toml::Table::new();
            sync.insert("offsets_ms".into(), toml::Value::Table(offsets));
            t.insert("sync".into(), toml::Value::Table(sync));
        });
        let prefix = prefix("align-phase");
        let d = Gaitd::spawn(dir.path(), &config, &prefix);
        let o = d.ctl(&["start"]);
        assert!(o.status.success(), "{}", text(&o));
        std::thread::sleep(Duration::from_millis(800));
        let o = d.ctl(&["sync", "--align-phase", "--json"]);
        assert!(o.status.success(), "{}\n{}", text(&o), std::fs::read_to_string(&d.log).unwrap_or_default());
        let v: gaitrig::sync::align::AlignReport = serde_json::from_slice(&o.stdout).expect("json");
        println!("gaitctl sync --align-phase: {} restarts in total; per camera: {:?}", v.restarts, v.cameras);
        assert!(v.aligned);
        // Independently: the published framesets.
        gaitrig::publish::quiet_iceoryx2();
        let sub =
            RecordSubscriber::<Frameset>::open("test-align-sub", &frameset_service(&prefix), 256).expect("subscribe");
        std::thread::sleep(Duration::from_millis(200));
        let mut got = Vec::new();
        let t0 = std::time::Instant::now();
        while got.len() < 120 && t0.elapsed() < Duration::from_secs(10) {
            if let Some(f) = sub.next(Duration::from_millis(200)).expect("receive") {
                got.push(f);
            }
        }
        assert!(got.len() >= 100, "{} framesets", got.len());
        let complete = got.iter().filter(|f| f.is_complete()).count();
        let worst = got
            .iter()
            .flat_map(|f| {
                (0..f.camera_count as usize).filter(|&c| f.is_present(c)).map(|c| f.cameras[c].skew_ns.unsigned_abs())
            })
            .max()
            .unwrap_or(0);
        println!(
            "after alignment: {complete} of {} framesets complete, worst |skew| {:.3} ms",
            got.len(),
            worst as f64 / 1e6
        );
        assert!(complete * 100 >= got.len() * 98, "{complete} of {} complete", got.len());
        assert!(worst < 1_500_000, "worst skew {worst} ns");
        let st = d.ctl(&["status"]);
        assert!(text(&st).contains("framesets"), "{}", text(&st));
        d.shutdown();
    }
}

mod align_shipped_rig {
    use super::common::*;
    use gaitrig::sync::frameset::Frameset;
    use gaitrig::sync::publish::{RecordSubscriber, frameset_service};
    use std::time::Duration;

    fn p99_skew_ms(got: &[Frameset]) -> f64 {
        let mut s: Vec<u32> = got
            .iter()
            .flat_map(|f| {
                (0..f.camera_count as usize).filter(|&c| f.is_present(c)).map(|c| f.cameras[c].skew_ns.unsigned_abs())
            })
            .collect();
        s.sort_unstable();
        s.get((s.len() * 99 / 100).min(s.len().saturating_sub(1))).copied().unwrap_or(u32::MAX) as f64 / 1e6
    }

    fn framesets(prefix: &str, n: usize) -> Vec<Frameset> {
        gaitrig::publish::quiet_iceoryx2();
        let sub = RecordSubscriber::<Frameset>::open("test-align-shipped", &frameset_service(prefix), 256)
            .expect("subscribe");
        std::thread::sleep(Duration::from_millis(200));
        let mut got = Vec::new();
        let t0 = std::time::Instant::now();
        while got.len() < n && t0.elapsed() < Duration::from_secs(20) {
            if let Some(f) = sub.next(Duration::from_millis(200)).expect("receive") {
                got.push(f);
            }
        }
        got
    }

    /// `gaitctl sync --align-phase` on the shipped rig file itself
    /// (`firmware-config/synthetic.toml`; only its render cache is moved):
    /// its cameras report timestamps 0-6.6 ms late (offsets no flash sync
    /// has measured), so their phases are off the tick; every restart lands
    /// at a new phase, so alignment succeeds and the framesets' skew drops
    /// from several ms to p99 under 1.5 ms.
    #[test]
    fn align_phase_works_on_the_shipped_rig_file() {
        let dir = tempfile::tempdir().expect("tmp");
        let config = write_rig(dir.path(), |_| {});
        let prefix = prefix("align-shipped");
        let d = Gaitd::spawn(dir.path(), &config, &prefix);
        let o = d.ctl(&["start"]);
        assert!(o.status.success(), "{}", text(&o));
        std::thread::sleep(Duration::from_millis(800));
        let before = p99_skew_ms(&framesets(&prefix, 120));
        let o = d.ctl(&["sync", "--align-phase", "--json"]);
        assert!(o.status.success(), "{}\n{}", text(&o), std::fs::read_to_string(&d.log).unwrap_or_default());
        let v: serde_json::Value = serde_json::from_slice(&o.stdout).expect("json");
        assert_eq!(v["aligned"], true);
        let after_sets = framesets(&prefix, 300);
        let after = p99_skew_ms(&after_sets);
        let complete = after_sets.iter().filter(|f| f.is_complete()).count();
        println!(
            "shipped rig: frameset |skew| p99 {before:.3} ms before, {after:.3} ms after {} restarts ({} framesets, {complete} complete); per camera: {}",
            v["restarts"],
            after_sets.len(),
            v["cameras"]
        );
        assert!(before > 2.0, "the shipped rig starts off the tick: p99 {before} ms");
        assert!(after_sets.len() >= 250, "{} framesets", after_sets.len());
        assert!(after < 1.5, "p99 skew after alignment {after} ms");
        assert!(complete * 100 >= after_sets.len() * 98, "{complete} of {} complete", after_sets.len());
        let st = d.ctl(&["status"]);
        assert!(!text(&st).contains("--align-phase"), "advice still printed after alignment:\n{}", text(&st));
        d.shutdown();
    }
}

mod flash_e2e {
    use super::common::*;
    use gaitrig::sync::stats::{SkewSummary, SyncStatus};
    use std::time::Duration;

    /// True latency offsets of the rig's cameras, ms (spread over 0-8 ms).
    const TRUTH_MS: [f64; 7] = [0.4, 1.7, 2.9, 4.2, 5.3, 6.6, 7.9];
    /// Timestamp jitter, ms (standard deviation of the synthetic cameras' normal jitter).
    const JITTER_MS: f64 = 1.0;

    /// A synthetic rig whose cameras expose in phase (as a triggered rig
    /// would) but report timestamps `TRUTH_MS` late, plus jitter, with the
    /// simulated trigger box on a pty (`[synthetic] simulate_trigger`).
    fn flash_rig(dir: &std::path::Path, cameras: usize, edge_ms: u64) -> std::path::PathBuf {
        let trig = std::fs::read_to_string(repo("firmware-config/trigger.toml")).expect("trigger.toml");
        std::fs::write(dir.join("trigger.toml"), trig).expect("write");
        write_rig(dir, |t| {
            small_mode(t, 160, 120, cameras);
            if let Some(toml::Value::Array(cams)) = t.get_mut("camera") {
                for (i, c) in cams.iter_mut().enumerate() {
                    if let Some(toml::Value::Table(s)) = c.get_mut("synthetic") {
                        s.insert("offset_ms".into(), toml::Value::Float(TRUTH_MS[i]));
                        s.insert("jitter_ms".into(), toml::Value::Float(JITTER_MS));
                        s.insert("phase_ms".into(), toml::Value::Float(0.0));
                    }
                }
            }
            if let Some(toml::Value::Table(s)) = t.get_mut("synthetic") {
                s.insert("simulate_trigger".into(), toml::Value::Boolean(true));
                s.insert("trigger_edge_ms".into(), toml::Value::Integer(edge_ms as i64));
            }
            let mut sync = toml::Table::new();
            sync.insert("trigger".into(), toml::Value::String("trigger.toml".into()));
            t.insert("sync".into(), toml::Value::Table(sync));
        })
    }

    fn skew_of(d: &Gaitd) -> SyncStatus {
        d.status_json().framesets().cloned().expect("frameset assembly runs")
    }

    fn show(label: &str, s: &SkewSummary) -> String {
        format!(
            "{label}: p50 {:.3} ms, p99 {:.3} ms, max {:.3} ms, mean {:.3} ms (n = {})",
            s.p50_us / 1e3,
            s.p99_us / 1e3,
            s.max_us / 1e3,
            s.mean_us / 1e3,
            s.count
        )
    }

    /// `gaitctl sync` end to end: gaitd fires the (simulated) trigger box's
    /// flash over the real serial code path, the synthetic cameras render
    /// it through the rolling-shutter model, gaitd finds the onsets,
    /// recovers every camera's latency offset within 1 ms, writes them to
    /// the rig file (keeping the rest of it) and applies them: the frameset
    /// skew drops from several ms to under 1.5 ms at p99.
    #[test]
    fn gaitctl_sync_recovers_latency_offsets_and_brings_skew_down() {
        let dir = tempfile::tempdir().expect("tmp");
        let config = flash_rig(dir.path(), TRUTH_MS.len(), 0);
        let before_text = std::fs::read_to_string(&config).expect("rig");
        let prefix = prefix("flash-sync");
        let d = Gaitd::spawn(dir.path(), &config, &prefix);
        let o = d.ctl(&["start"]);
        assert!(o.status.success(), "{}", text(&o));
        std::thread::sleep(Duration::from_millis(3000));
        let before = skew_of(&d);
        let o = d.ctl(&["sync", "--json"]);
        let log = || std::fs::read_to_string(&d.log).unwrap_or_default();
        assert!(o.status.success(), "{}\n{}", text(&o), log());
        let report: gaitrig::sync::flashsync::FlashSyncReport = serde_json::from_slice(&o.stdout).expect("json");
        let flashes = report.flashes.len();
        assert_eq!(flashes, 6, "{report:?}");
        assert!(report.applied);
        let cams = &report.cameras;
        assert_eq!(cams.len(), TRUTH_MS.len());
        let mut lines = Vec::new();
        for (c, truth) in cams.iter().zip(TRUTH_MS) {
            let est = c.offset_ms.unwrap_or_else(|| panic!("no offset: {c:?}"));
            let used = c.flash_offsets_ms.iter().flatten().count();
            println!("{}: per flash {:?}", c.camera, c.flash_offsets_ms);
            lines.push(format!(
                "{}: true {truth:.2} ms, measured {est:.3} ms (error {:+.3} ms, {used} of {flashes} flashes, spread {:.3} ms)",
                c.camera,
                est - truth,
                c.spread_ms
            ));
            assert!((est - truth).abs() < 1.0, "{c:?}");
        }
        println!("gaitctl sync (box drift {:?} ppm):\n  {}", report.box_drift_ppm, lines.join("\n  "));
        // The rig file holds the offsets, and everything else it had.
        let cfg = gaitrig::config::load(&config).expect("rig file still valid");
        for (i, truth) in TRUTH_MS.iter().enumerate() {
            let v = cfg.sync.offsets_ms.get(&format!("cam{i}")).copied().expect("offset written");
            assert!((v - truth).abs() < 1.0, "cam{i}: {v}");
        }
        let after_text = std::fs::read_to_string(&config).expect("rig");
        for line in before_text.lines().filter(|l| !l.trim().is_empty()) {
            assert!(after_text.contains(line), "lost line {line:?}");
        }
        std::thread::sleep(Duration::from_millis(3000));
        let after = skew_of(&d);
        println!("frameset |exposure - tick| before sync: {}", show("skew", &before.skew));
        println!("frameset spread before sync:            {}", show("spread", &before.spread));
        println!("frameset |exposure - tick| after sync:  {}", show("skew", &after.skew));
        println!("frameset spread after sync:             {}", show("spread", &after.spread));
        println!("completeness before {} after {}", before.completeness, after.completeness);
        assert!(before.skew.p99_us > 3_000.0, "before: {before:?}");
        assert!(after.skew.p99_us < 1_500.0, "after: {after:?}");
        assert!(after.spread.p99_us < 3_000.0, "after: {after:?}");
        assert!(after.skew.count > 500, "{after:?}");
        // Offsets applied wrongly would leave cameras out of their tick's
        // window altogether; a few slots missed while the 2-core CI machine
        // runs other tests beside this one (a clean-clone run saw 5 of 148
        // per camera, every camera at once, with no undistortion in this
        // rig) are load, not sync.
        assert!(after.completeness > 0.95, "{after:?}");
        d.shutdown();
    }

    /// Without a trigger box, `gaitctl sync` says so and names the rig file.
    #[test]
    fn gaitctl_sync_without_a_trigger_box_is_a_clear_error() {
        let dir = tempfile::tempdir().expect("tmp");
        let config = write_rig(dir.path(), |t| small_mode(t, 160, 120, 2));
        let d = Gaitd::spawn(dir.path(), &config, &prefix("flash-none"));
        assert!(d.ctl(&["start"]).status.success());
        let o = d.ctl(&["sync"]);
        assert!(!o.status.success());
        let msg = text(&o);
        assert!(msg.contains("no trigger box") && msg.contains(&config.display().to_string()), "{msg}");
        d.shutdown();
    }

    /// A recording holds the framesets and the trigger box's edges and
    /// flashes, and `gaitctl inspect` counts them.
    #[test]
    fn recording_holds_framesets_and_trigger_events() {
        let dir = tempfile::tempdir().expect("tmp");
        let config = flash_rig(dir.path(), 2, 100);
        let d = Gaitd::spawn(dir.path(), &config, &prefix("record-sync"));
        let file = dir.path().join("trial.mcap");
        let o = d.ctl(&["start", "--record", file.to_str().expect("utf-8")]);
        assert!(o.status.success(), "{}", text(&o));
        std::thread::sleep(Duration::from_millis(1500));
        // The flashes are what this test records. Whether every camera shows
        // both (one may fall in a frame's vertical blanking, and then the
        // camera gets no offset and gaitctl exits 1) is the flash-sync test's
        // business, not this one's.
        let o = d.ctl(&["sync", "--dry-run", "--count", "2"]);
        assert!(text(&o).contains("2 flashes fired") && text(&o).contains("dry run"), "{}", text(&o));
        let st = d.status_json();
        let tb = st.trigger_box().unwrap_or_else(|| panic!("no trigger box in {st:?}"));
        assert_eq!(tb.name, "simulated trigger box", "{st:?}");
        assert!(tb.edges >= 5, "{tb:?}");
        assert!(tb.clock_drift_ppm.is_some() && tb.protocol_errors == 0, "{tb:?}");
        let o = d.ctl(&["stop"]);
        assert!(o.status.success(), "{}", text(&o));
        d.shutdown();
        let o = gaitctl(&["inspect", "--json", file.to_str().expect("utf-8")]);
        assert!(o.status.success(), "{}", text(&o));
        let v: serde_json::Value = serde_json::from_slice(&o.stdout).expect("json");
        let framesets = v["framesets"].as_u64().unwrap_or(0);
        let triggers = v["trigger_events"].as_u64().unwrap_or(0);
        println!("recording: {framesets} framesets, {triggers} trigger events");
        // About 2.6 s at 60 fps, and input edges every 100 ms plus 2 flashes.
        assert!(framesets >= 100, "{v}");
        assert!(triggers >= 12, "{v}");
        // The events themselves: flashes and edges on the rig clock, in the run.
        let rec = gaitrig::record::reader::Recording::open(&file).expect("open");
        let ix = rec.index().expect("index");
        let mut kinds = std::collections::BTreeMap::new();
        for m in ix.messages_on(gaitrig::record::TOPIC_TRIGGER) {
            let bytes = rec.message_bytes(m);
            let t = gaitrig::record::schema::TriggerRecord::parse(bytes).expect("trigger record");
            *kinds.entry(format!("{}/{}", t.source, t.kind)).or_insert(0u32) += 1;
        }
        println!("trigger events by kind: {kinds:?}");
        assert_eq!(kinds.get("sync_flash/flash"), Some(&2), "{kinds:?}");
        assert!(kinds.get("treadmill/rising").copied().unwrap_or(0) >= 5, "{kinds:?}");
        let recorded = ix.messages_on(gaitrig::record::TOPIC_FRAMESET).count() as u64;
        assert_eq!(recorded, framesets);
    }
}
