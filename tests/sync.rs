//! Sync end-to-end tests: the trigger box over a pseudo-terminal.

use gaitrig::clock::{SharedClock, SystemClock};
use gaitrig::sync::trigger::{TriggerBox, TriggerEvent, TriggerSettings, configure_tty};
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
    fn start(
        master: OwnedFd,
        clock: SharedClock,
        ppm: f64,
        version: u32,
        edge_every_ms: u64,
    ) -> SimBox {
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
                        let _ = port.write_all(
                            format!("EDGE 1 {} {d}\n", if rising { "R" } else { "F" }).as_bytes(),
                        );
                        rising = !rising;
                        next_edge = next_edge
                            .add_ns(edge_every_ms * 1_000_000 + rng.random_range(0..10_000_000));
                        continue;
                    }
                    let ms = (next_edge.since(now) / 1_000_000).clamp(1, 50) as u16;
                    let mut fds = [nix::poll::PollFd::new(
                        port.as_fd(),
                        nix::poll::PollFlags::POLLIN,
                    )];
                    if nix::poll::poll(&mut fds, nix::poll::PollTimeout::from(ms)).unwrap_or(0) == 0
                    {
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
        SimBox {
            stop,
            thread: Some(thread),
            truth,
        }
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
    let mut tb = TriggerBox::open(
        settings,
        clock.clone(),
        clock.realtime_mapping(),
        Box::new(tx),
    )
    .expect("open trigger box");
    assert_eq!(tb.name, "simulated box");
    let flash = tb.flash(20_000).expect("flash");
    // The LED went on after we asked and before the report came back.
    let since_flash = clock.now().diff(flash.rig);
    assert!(
        (0..50_000_000).contains(&since_flash),
        "flash mapped {since_flash} ns before now"
    );
    clock.sleep_until(clock.now().add_ns(2_500_000_000));
    tb.close();
    let events: Vec<TriggerEvent> = rx.try_iter().collect();
    let truth = sim.truth.lock().expect("truth").clone();
    assert!(events.len() >= 20, "{} edges", events.len());
    let mut worst = 0i64;
    for (i, ev) in events.iter().enumerate() {
        let &(_, true_ns) = truth
            .iter()
            .find(|(d, _)| *d == ev.device_us)
            .expect("edge the box reported");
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

#[test]
fn trigger_box_with_another_protocol_version_is_refused_by_path() {
    let clock: SharedClock = Arc::new(SystemClock);
    let (master, _slave, path) = pty();
    let _sim = SimBox::start(master, clock.clone(), 0.0, 2, 1000);
    let (tx, _rx) = crossbeam_channel::bounded::<TriggerEvent>(4);
    let err = TriggerBox::open(
        TriggerSettings::new(&path),
        clock.clone(),
        clock.realtime_mapping(),
        Box::new(tx),
    )
    .expect_err("version 2 must be refused");
    let msg = err.to_string();
    assert!(
        msg.contains("protocol version 2") && msg.ends_with(&path.display().to_string()),
        "{msg}"
    );
}

#[test]
fn missing_trigger_box_names_the_device() {
    let clock: SharedClock = Arc::new(SystemClock);
    let (tx, _rx) = crossbeam_channel::bounded::<TriggerEvent>(4);
    let path = std::path::Path::new("/dev/does-not-exist-trigger");
    let err = TriggerBox::open(
        TriggerSettings::new(path),
        clock.clone(),
        clock.realtime_mapping(),
        Box::new(tx),
    )
    .expect_err("no device");
    assert!(
        err.to_string().contains("/dev/does-not-exist-trigger"),
        "{err}"
    );
}
