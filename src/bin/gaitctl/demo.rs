//! `gaitctl demo`: the main job on the built-in synthetic rig. Starts `gaitd`
//! on the embedded synthetic configuration, watches every camera from this
//! separate process, shows live status, stops, and writes a summary.

use anyhow::{Context, Result, bail};
use clap::Args;
use gaitrig::clock::{SharedClock, SystemClock};
use gaitrig::control::{Request, client};
use gaitrig::publish::monitor::{Monitor, MonitorOptions};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::Arc;
use std::time::{Duration, Instant};

/// The embedded synthetic rig.
const SYNTHETIC_RIG: &str = include_str!("../../../firmware-config/synthetic.toml");

/// Options of the demo.
#[derive(Debug, Args)]
pub struct DemoArgs {
    /// Where to write the configuration, logs and summary.
    #[arg(long, default_value = "gaitrig-demo")]
    out: PathBuf,
    /// How long to capture.
    #[arg(long, default_value_t = 10)]
    seconds: u64,
    /// Where the rendered synthetic cycles are cached between runs.
    #[arg(long)]
    cache_dir: Option<PathBuf>,
    /// The gaitd binary (default: next to this gaitctl).
    #[arg(long)]
    gaitd: Option<PathBuf>,
    /// Run through the real V4L2 path, against seven cameras emulated by gait-fakecam (FUSE).
    #[arg(long)]
    fakecam: bool,
}

struct DaemonGuard(Child);
impl Drop for DaemonGuard {
    fn drop(&mut self) {
        if let Ok(None) = self.0.try_wait() {
            let _ = self.0.kill();
            let _ = self.0.wait();
        }
    }
}

fn gaitd_path(explicit: &Option<PathBuf>) -> Result<PathBuf> {
    if let Some(p) = explicit {
        return Ok(p.clone());
    }
    let exe = std::env::current_exe().context("cannot find this program's path")?;
    Ok(exe.with_file_name("gaitd"))
}

/// Runs the demo.
pub fn run(args: DemoArgs) -> Result<()> {
    std::fs::create_dir_all(&args.out).with_context(|| format!("cannot create {}", args.out.display()))?;
    let out = args.out.canonicalize()?;
    let socket = out.join("gaitd.sock");
    let prefix = format!("gaitrig-demo-{}", std::process::id());
    let cache = args.cache_dir.clone().unwrap_or_else(|| PathBuf::from("/var/tmp/gaitrig/synthetic-cache"));
    let mut rig: toml::Table =
        if args.fakecam { crate::fakecam::v4l2_rig(&out)? } else { toml::from_str(SYNTHETIC_RIG)? };
    if let Some(toml::Value::Table(s)) = rig.get_mut("synthetic") {
        s.insert("cache_dir".into(), toml::Value::String(cache.display().to_string()));
    }
    let config_path = out.join("rig.toml");
    std::fs::write(&config_path, toml::to_string(&rig)?)?;
    let cfg = gaitrig::config::load(&config_path)?;
    let _fakecam = if args.fakecam { Some(crate::fakecam::spawn(&config_path, &out)?) } else { None };
    let cameras: Vec<String> = cfg.cameras.iter().map(|c| c.id.clone()).collect();

    let log_path = out.join("gaitd.log");
    let log = std::fs::File::create(&log_path)?;
    println!("starting gaitd on the synthetic rig ({} cameras); log: {}", cameras.len(), log_path.display());
    let child = Command::new(gaitd_path(&args.gaitd)?)
        .arg("--config")
        .arg(&config_path)
        .arg("--socket")
        .arg(&socket)
        .arg("--service-prefix")
        .arg(&prefix)
        .stdout(Stdio::null())
        .stderr(log)
        .spawn()
        .context("cannot start gaitd")?;
    let mut daemon = DaemonGuard(child);
    wait_ready(&socket, &mut daemon, &log_path)?;

    let clock: SharedClock = Arc::new(SystemClock);
    let monitor = Monitor::start(
        &prefix,
        &cameras,
        MonitorOptions { buffer: cfg.publish.subscriber_buffer, ..Default::default() },
        clock,
    )?;
    let started = crate::simple_quiet(&socket, Request::Start { record: None })?;
    println!("{started}");
    let t0 = Instant::now();
    while t0.elapsed() < Duration::from_secs(args.seconds) {
        std::thread::sleep(Duration::from_secs(1));
        let s = crate::fetch_status(&socket)?;
        let frames: u64 = s.cameras.iter().map(|c| c.frames).sum();
        let lost: u64 = s.cameras.iter().map(|c| c.lost + c.publish_dropped).sum();
        let fps: Vec<String> = s.cameras.iter().map(|c| format!("{:.1}", c.fps)).collect();
        println!("{:>4.0} s  frames {frames:>6}  lost {lost}  fps [{}]", t0.elapsed().as_secs_f64(), fps.join(" "));
    }
    let status = crate::fetch_status(&socket)?;
    println!("{}", crate::simple_quiet(&socket, Request::Stop)?);
    std::thread::sleep(Duration::from_millis(200));
    let reports = monitor.finish()?;
    let _ = client::request(&socket, &Request::Shutdown, Duration::from_secs(10));
    let _ = daemon.0.wait();

    print!("{}", crate::render_status(&status));
    let mut ok = true;
    println!("\nseen by a separate subscriber process:");
    for r in &reports {
        let clean =
            r.sequence_gaps == 0 && r.bad_headers == 0 && r.bad_payloads == 0 && r.non_increasing_timestamps == 0;
        ok &= clean && r.frames > 0;
        println!(
            "  {:<8} {:>6} frames, seq {}..{}, gaps {}, bad headers {}, bad payloads {}, non-increasing timestamps {}",
            r.camera,
            r.frames,
            r.first_sequence.unwrap_or(0),
            r.last_sequence.unwrap_or(0),
            r.sequence_gaps,
            r.bad_headers,
            r.bad_payloads,
            r.non_increasing_timestamps
        );
    }
    let summary = serde_json::json!({
        "what": "gaitctl demo on the synthetic rig (rendered digital actor, simulated cameras)",
        "seconds": args.seconds,
        "daemon_status": status,
        "subscriber": reports,
        "clean": ok,
    });
    let summary_path = out.join("summary.json");
    std::fs::write(&summary_path, serde_json::to_string_pretty(&summary)?)?;
    println!("\nsummary: {}", summary_path.display());
    if !ok {
        bail!("the subscriber saw gaps or bad frames; see {}", summary_path.display());
    }
    Ok(())
}

fn wait_ready(socket: &Path, daemon: &mut DaemonGuard, log: &Path) -> Result<()> {
    let t0 = Instant::now();
    let mut said = false;
    loop {
        if let Some(status) = daemon.0.try_wait()? {
            let tail = std::fs::read_to_string(log).unwrap_or_default();
            let tail: Vec<&str> = tail.lines().rev().take(5).collect();
            bail!(
                "gaitd exited ({status}) before it was ready:\n{}",
                tail.into_iter().rev().collect::<Vec<_>>().join("\n")
            );
        }
        if socket.exists()
            && let Ok(s) = crate::fetch_status(socket)
            && !s.cameras.is_empty()
        {
            return Ok(());
        }
        if !said && t0.elapsed() > Duration::from_secs(3) {
            println!("rendering one gait cycle per camera (first run only; cached afterwards)...");
            said = true;
        }
        if t0.elapsed() > Duration::from_secs(1800) {
            bail!("gaitd did not become ready within 30 minutes; see {}", log.display());
        }
        std::thread::sleep(Duration::from_millis(200));
    }
}
