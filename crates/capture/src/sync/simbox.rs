//! The synthetic rig's trigger box: a simulated device on a pseudo-terminal,
//! and the sync flash LED it drives.
//!
//! gaitd talks to it exactly as to a real box: it opens the pty's slave side
//! with [`TriggerBox::open`](super::trigger::TriggerBox::open), speaks line
//! protocol version 1, fits the box's clock from pings, and maps its
//! timestamps to the rig clock. The simulated device runs on the master side
//! on its own thread, `sim-trigger`:
//!
//! - its clock counts microseconds from an arbitrary origin and runs
//!   [`SimBoxParams::drift_ppm`] fast (50 ppm by default);
//! - every command waits a random serial latency before it is handled
//!   (the timestamp is taken then) and again before the answer goes out;
//! - `FLASH n d` switches the [`FlashLed`] on at the handling instant, for
//!   `d` µs, and answers with that instant on the box clock;
//! - with [`SimBoxParams::edge_every_ms`] set, input 0 toggles that often
//!   (a treadmill belt marker) and the edge is reported after a latency.
//!
//! The synthetic cameras look at the [`FlashLed`]: every frame whose rows
//! expose while it is on is brightened row by row through the rolling-shutter
//! model ([`gaitrig_core::flash::overlay_flash`]), so `gaitctl sync` measures real
//! rendered frames against the box's reports.
//!
//! ```
//! use gaitrig_core::clock::MonoNs;
//! use gaitrig_core::flash::FlashWindow;
//! use gaitrig_core::flash::FlashLed;
//! let led = FlashLed::default();
//! led.switch_on(FlashWindow { on: MonoNs(1_000), duration_ns: 500 });
//! let mut out = Vec::new();
//! led.windows_between(MonoNs(1_200), MonoNs(2_000), &mut out);
//! assert_eq!(out.len(), 1);
//! led.windows_between(MonoNs(1_600), MonoNs(2_000), &mut out);
//! assert!(out.is_empty());
//! ```

use super::SyncError;
use super::trigger::configure_tty;
use gaitrig_core::clock::SharedClock;
use gaitrig_core::flash::FlashWindow;
use rand::{Rng, SeedableRng};
use std::io::{Read, Write};
use std::os::fd::{AsFd, OwnedFd};
use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

use gaitrig_core::flash::FlashLed;

/// How the simulated box behaves.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SimBoxParams {
    /// The box crystal's error, ppm (positive: its clock runs fast).
    pub drift_ppm: f64,
    /// Serial latency each way, ns: uniform in this range.
    pub latency_ns: (u64, u64),
    /// Toggle input 0 this often, ms (0: never).
    pub edge_every_ms: u64,
    /// Seed of the latencies.
    pub seed: u64,
}

impl Default for SimBoxParams {
    fn default() -> Self {
        SimBoxParams { drift_ppm: 50.0, latency_ns: (50_000, 400_000), edge_every_ms: 0, seed: 7 }
    }
}

/// The box clock of a simulated device: µs, `origin` before rig time 0, `ppm` fast.
pub fn device_us(rig_ns: u64, ppm: f64) -> u64 {
    ((rig_ns as f64 + 3.3e12) * (1.0 + ppm * 1e-6) / 1e3) as u64
}

/// A simulated trigger box on a pty; dropping it stops the device thread.
#[derive(Debug)]
pub struct SimulatedTriggerBox {
    /// The tty to open as the trigger box.
    pub path: PathBuf,
    _slave: OwnedFd,
    stop: Arc<AtomicBool>,
    thread: Option<std::thread::JoinHandle<()>>,
}

impl SimulatedTriggerBox {
    /// Opens a pty and starts the device on its master side.
    pub fn start(
        clock: SharedClock,
        led: Arc<FlashLed>,
        params: SimBoxParams,
    ) -> Result<SimulatedTriggerBox, SyncError> {
        let err = |what: &'static str| {
            move |e: nix::Error| SyncError::SerialIo { what, source: Box::new(e), path: PathBuf::from("/dev/ptmx") }
        };
        let p = nix::pty::openpty(None, None).map_err(err("cannot open a pseudo-terminal"))?;
        let path = nix::unistd::ttyname(&p.slave).map_err(err("pty without a name"))?;
        configure_tty(&p.slave, 115_200, &path)?;
        let stop = Arc::new(AtomicBool::new(false));
        let s = stop.clone();
        let master = p.master;
        let thread = std::thread::Builder::new()
            .name("sim-trigger".into())
            .spawn(move || device(master, clock, led, params, &s))
            .map_err(|source| SyncError::Spawn { what: "the simulated trigger box", source })?;
        tracing::info!(tty = %path.display(), drift_ppm = params.drift_ppm, "simulated trigger box running");
        Ok(SimulatedTriggerBox { path, _slave: p.slave, stop, thread: Some(thread) })
    }
}

impl Drop for SimulatedTriggerBox {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take()
            && t.join().is_err()
        {
            tracing::error!("the simulated trigger box thread panicked");
        }
    }
}

fn device(master: OwnedFd, clock: SharedClock, led: Arc<FlashLed>, p: SimBoxParams, stop: &AtomicBool) {
    let mut port = std::fs::File::from(master);
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(p.seed);
    let (lo, hi) = (p.latency_ns.0, p.latency_ns.1.max(p.latency_ns.0 + 1));
    let mut latency = move || rng.random_range(lo..hi);
    let mut line = Vec::with_capacity(128);
    let edge_ns = p.edge_every_ms * 1_000_000;
    let mut next_edge = (edge_ns > 0).then(|| clock.now().add_ns(edge_ns));
    let mut rising = true;
    let mut buf = [0u8; 256];
    while !stop.load(Ordering::Relaxed) {
        let now = clock.now();
        if let Some(t) = next_edge
            && now >= t
        {
            let stamp = device_us(t.0, p.drift_ppm);
            clock.sleep_until(clock.now().add_ns(latency()));
            let _ = port.write_all(format!("EDGE 0 {} {stamp}\n", if rising { "R" } else { "F" }).as_bytes());
            rising = !rising;
            next_edge = Some(t.add_ns(edge_ns));
            continue;
        }
        let wait_ms = next_edge.map_or(50, |t| (t.since(now) / 1_000_000).clamp(1, 50)) as u16;
        let mut fds = [nix::poll::PollFd::new(port.as_fd(), nix::poll::PollFlags::POLLIN)];
        match nix::poll::poll(&mut fds, nix::poll::PollTimeout::from(wait_ms)) {
            Ok(0) | Err(nix::Error::EINTR) => continue,
            Ok(_) => {}
            Err(e) => {
                tracing::error!("simulated trigger box: poll failed: {e}");
                return;
            }
        }
        let n = match port.read(&mut buf) {
            Ok(n) => n,
            Err(e) if e.kind() == std::io::ErrorKind::Interrupted => continue,
            // EIO: nobody has the slave open right now.
            Err(_) => {
                clock.sleep_until(clock.now().add_ns(10_000_000));
                continue;
            }
        };
        for &b in &buf[..n] {
            if b != b'\n' {
                if line.len() < 256 {
                    line.push(b);
                }
                continue;
            }
            let cmd = String::from_utf8_lossy(&line).trim().to_string();
            line.clear();
            clock.sleep_until(clock.now().add_ns(latency()));
            let handled = clock.now();
            let stamp = device_us(handled.0, p.drift_ppm);
            let parts: Vec<&str> = cmd.split_ascii_whitespace().collect();
            let reply = match parts.as_slice() {
                ["HELLO"] => "HELLO gaittrig 1 simulated trigger box\n".to_string(),
                ["PING", n] => format!("PONG {n} {stamp}\n"),
                ["FLASH", n, d] => match d.parse::<u64>() {
                    Ok(d) if (1..=1_000_000).contains(&d) => {
                        led.switch_on(FlashWindow { on: handled, duration_ns: d * 1000 });
                        format!("FLASH {n} {stamp}\n")
                    }
                    _ => format!("ERR bad flash duration {d}\n"),
                },
                _ => format!("ERR unknown command {}\n", cmd.chars().take(80).collect::<String>()),
            };
            clock.sleep_until(clock.now().add_ns(latency()));
            let _ = port.write_all(reply.as_bytes());
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sync::trigger::{TriggerBox, TriggerEvent, TriggerSettings, trigger_sink_of};
    use gaitrig_core::clock::SystemClock;
    use std::time::Duration;

    /// The real host side against the simulated device: `HELLO`, the clock
    /// fit of a 50 ppm fast box, flashes that switch the LED on when the box
    /// says (within 1 ms on the rig clock), and input edges.
    #[test]
    fn trigger_box_drives_the_simulated_device_and_its_led() {
        let clock: SharedClock = Arc::new(SystemClock);
        let led = Arc::new(FlashLed::default());
        let params = SimBoxParams { edge_every_ms: 40, ..SimBoxParams::default() };
        let sim = SimulatedTriggerBox::start(clock.clone(), led.clone(), params).expect("pty");
        let (tx, rx) = crossbeam_channel::bounded::<TriggerEvent>(256);
        let mut settings = TriggerSettings::new(&sim.path);
        settings.ping_interval = Duration::from_millis(50);
        let mut tb =
            TriggerBox::open(settings, clock.clone(), clock.realtime_mapping(), trigger_sink_of(tx)).expect("open");
        assert_eq!(tb.name, "simulated trigger box");
        clock.sleep_until(clock.now().add_ns(300_000_000));
        let mut worst = 0i64;
        let mut windows = Vec::new();
        for _ in 0..3 {
            let f = tb.flash(20_000).expect("flash");
            led.windows_between(f.rig.offset(-5_000_000), f.rig.add_ns(5_000_000), &mut windows);
            let w = windows.last().copied().expect("the LED went on");
            assert_eq!(w.duration_ns, 20_000_000);
            worst = worst.max(w.on.diff(f.rig).abs());
            clock.sleep_until(clock.now().add_ns(60_000_000));
        }
        assert!(worst < 1_000_000, "flash mapped {worst} ns off the LED");
        tb.close();
        let edges: Vec<TriggerEvent> = rx.try_iter().collect();
        assert!(edges.len() >= 5, "{} edges", edges.len());
        assert!(edges.iter().all(|e| e.input == 0));
        assert_eq!(tb.protocol_errors(), 0);
    }
}
