//! `gaitd`: the capture daemon.

use anyhow::{Context, Result};
use clap::Parser;
use gaitrig::calib::undistort;
use gaitrig::clock::{SharedClock, SystemClock};
use gaitrig::config;
use gaitrig::control::auth::{self, AccessPolicy};
use gaitrig::control::server::ControlServer;
use gaitrig::control::{Request, Response};
use gaitrig::daemon::{Daemon, DaemonOptions, make_sources_with_flash, notify, rt, signals};
use gaitrig::sync::flashsync::{FlashCollector, FlashPlan};
use gaitrig::sync::trigger::TriggerBox;
use std::path::PathBuf;
use std::sync::{Arc, Mutex, PoisonError};
use std::time::Duration;
use tracing::{error, info, warn};

/// The gaitrig capture daemon: grabs the rig's cameras, timestamps their
/// frames and publishes them over iceoryx2 shared memory.
#[derive(Debug, Parser)]
#[command(version)]
struct Args {
    /// The rig configuration.
    #[arg(long, default_value = config::DEFAULT_CONFIG_PATH)]
    config: PathBuf,
    /// Control socket path (overrides `control.socket`).
    #[arg(long)]
    socket: Option<PathBuf>,
    /// iceoryx2 service prefix (overrides `publish.service_prefix`).
    #[arg(long)]
    service_prefix: Option<String>,
    /// The shared-memory filesystem whose free space is checked at start.
    #[arg(long, default_value = "/dev/shm")]
    shm_path: PathBuf,
    /// Camera calibration (default: calibration.toml next to --config); frames
    /// of calibrated cameras are undistorted onto `<prefix>/cam/<id>/image`.
    #[arg(long)]
    calibration: Option<PathBuf>,
    /// Start capturing at once, without waiting for `gaitctl start`.
    #[arg(long)]
    start: bool,
    /// The group whose members may use the control socket.
    #[arg(long, default_value = auth::CONTROL_GROUP)]
    control_group: String,
    /// Real-time capture threads (SCHED_FIFO) and locked memory, where the
    /// system allows them (gaitd.service passes it).
    #[arg(long)]
    realtime: bool,
}

fn main() -> std::process::ExitCode {
    gaitrig::daemon::logging::init();
    gaitrig::publish::quiet_iceoryx2();
    match run(Args::parse()) {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            error!("{e:#}");
            std::process::ExitCode::FAILURE
        }
    }
}

fn run(args: Args) -> Result<()> {
    let notifier = Arc::new(notify::Notifier::from_env()?);
    let (_signals, sig) = signals::spawn_flags()?;
    if args.realtime {
        rt::enable_capture_realtime();
    }
    let cfg = config::load(&args.config)?;
    let socket = args.socket.clone().unwrap_or_else(|| cfg.control.socket.clone());
    let prefix = args.service_prefix.clone().unwrap_or_else(|| cfg.publish.service_prefix.clone());
    let clock: SharedClock = Arc::new(SystemClock);
    // Bind first: a second daemon on the same socket must fail before it renders or opens anything.
    let server = ControlServer::bind(&socket)?;
    let policy = AccessPolicy::for_group(&args.control_group);
    auth::secure_socket(server.path(), &policy)?;
    info!(config = %args.config.display(), socket = %socket.display(), prefix = %prefix, "gaitd starting");
    let options =
        DaemonOptions { config_path: args.config.clone(), service_prefix: prefix, shm_path: args.shm_path.clone() };
    gaitrig::daemon::preflight(&cfg, &options)?;
    // The synthetic rig's simulated trigger box, whose LED its cameras see.
    let sim_trigger = gaitrig::sync::wiring::simulated_trigger(&cfg, &options.config_path, clock.clone())?;
    let led = sim_trigger.as_ref().map(|s| (&s.led, &s.flash));
    let sources = make_sources_with_flash(&cfg, &clock, led)?;
    let mut daemon = Daemon::new(cfg, options.clone(), clock.clone(), sources).context("cannot start the daemon")?;
    let calibration =
        args.calibration.clone().unwrap_or_else(|| undistort::daemon::default_calibration_path(&args.config));
    let mut und = undistort::daemon::UndistortSettings::new(calibration, &options.service_prefix);
    und.shm_path = args.shm_path.clone();
    let trigger: Result<Option<Arc<TriggerBox>>, String> = gaitrig::sync::wiring::open_trigger_on(
        daemon.config(),
        &options.config_path,
        &options.service_prefix,
        clock.clone(),
        sim_trigger.as_ref().map(|s| s.device.path.as_path()),
    )
    .map(|t| t.map(Arc::new))
    .map_err(|e| {
        warn!("capturing without the trigger box: {e}");
        e.to_string()
    });
    let mut collector = add_taps(&mut daemon, &options, &clock, &und, trigger.as_ref().ok().cloned().flatten())?;
    if args.realtime {
        rt::lock_memory();
    }
    info!("ready: {} cameras", daemon.config().cameras.len());
    if args.start {
        let o = daemon.start(Default::default())?;
        info!("{}", o.message);
    }
    // READY=1 now: every camera is open and (with --start) streaming, or reported missing.
    let mut last_status = notify::summarize(&daemon.status());
    if let Err(e) = notifier.ready(&last_status) {
        warn!("{e}");
    }
    let watched = Arc::new(Mutex::new(daemon.camera_stats()));
    let _watchdog = match notify::watchdog_period_from_env()? {
        Some(period) => {
            let w = Arc::clone(&watched);
            let probe = move || notify::capture_progress(&w.lock().unwrap_or_else(PoisonError::into_inner));
            info!(
                period_ms = period.as_millis() as u64,
                "watchdog on: pinging while every capture thread makes progress"
            );
            Some(notify::spawn_watchdog(Arc::clone(&notifier), period, probe, clock.clone())?)
        }
        None => None,
    };
    let mut shutdown = false;
    while !shutdown {
        if sig.terminate_requested() {
            info!("termination signal: finishing the recording and stopping");
            break;
        }
        if sig.take_reload() {
            match signals::reload_allowed(daemon.is_capturing(), &args.config) {
                Err(e) => {
                    warn!("SIGHUP: {e}");
                    let _ = notifier.status(&format!("{last_status}; reload refused: capture is running"));
                }
                Ok(()) => match config::load(&args.config) {
                    Err(e) => error!("SIGHUP: configuration not reloaded, keeping the running one: {e}"),
                    Ok(new_cfg) => {
                        let _ = notifier.notify(&[notify::NotifyState::Reloading]);
                        info!(config = %args.config.display(), "SIGHUP: reloading the configuration");
                        watched.lock().unwrap_or_else(PoisonError::into_inner).clear();
                        daemon.shutdown();
                        gaitrig::daemon::preflight(&new_cfg, &options)?;
                        let led = sim_trigger.as_ref().map(|s| (&s.led, &s.flash));
                        let sources = make_sources_with_flash(&new_cfg, &clock, led)?;
                        daemon = Daemon::new(new_cfg, options.clone(), clock.clone(), sources)
                            .context("cannot restart the daemon on the reloaded configuration")?;
                        collector =
                            add_taps(&mut daemon, &options, &clock, &und, trigger.as_ref().ok().cloned().flatten())?;
                        *watched.lock().unwrap_or_else(PoisonError::into_inner) = daemon.camera_stats();
                        last_status = notify::summarize(&daemon.status());
                        let _ = notifier.ready(&last_status);
                        info!("configuration reloaded: {} cameras", daemon.config().cameras.len());
                    }
                },
            }
        }
        server.serve_one(Duration::from_millis(200), &mut |s| auth::admit(&policy, s), &mut |req| match req {
            Request::Start { record } => match daemon.start(gaitrig::daemon::StartOptions { record }) {
                Ok(o) => Response::done(o.changed, o.message),
                Err(e) => Response::error(e.to_string()),
            },
            Request::Stop => match daemon.stop() {
                Ok(o) => Response::done(o.changed, o.message),
                Err(e) => Response::error(e.to_string()),
            },
            Request::Status => Response::status(daemon.status()),
            Request::RestartCamera { camera } => match daemon.restart_camera(&camera) {
                Ok(o) => Response::done(o.changed, o.message),
                Err(e) => Response::error(e.to_string()),
            },
            Request::SyncFlash { count, dry_run } => {
                flash_sync(&mut daemon, trigger.as_ref().map(Option::as_deref), &collector, &clock, count, dry_run)
            }
            Request::Shutdown => {
                shutdown = true;
                Response::done(true, "shutting down")
            }
        });
        let line = notify::summarize(&daemon.status());
        if line != last_status {
            let _ = notifier.status(&line);
            last_status = line;
        }
    }
    info!("shutting down");
    let _ = notifier.stopping("stopping: finishing the recording");
    watched.lock().unwrap_or_else(PoisonError::into_inner).clear();
    daemon.shutdown();
    Ok(())
}

/// Registers the in-process consumers of every run: undistortion (for
/// calibrated cameras), and the recorder, frameset assembly, trigger-event
/// recording and the flash sync collector (one factory, so that framesets
/// and trigger events go into the run's recording). Returns the collector.
fn add_taps(
    daemon: &mut Daemon,
    options: &DaemonOptions,
    clock: &SharedClock,
    und: &undistort::daemon::UndistortSettings,
    trigger: Option<Arc<TriggerBox>>,
) -> Result<Arc<FlashCollector>> {
    if let Some(f) = undistort::daemon::tap_factory(und, daemon.config(), clock.clone())? {
        daemon.add_tap_factory(f);
    }
    let collector = Arc::new(FlashCollector::new(daemon.config().cameras.len()));
    daemon.add_tap_factory(gaitrig::sync::wiring::run_tap_factory(gaitrig::sync::wiring::RunTaps {
        prefix: options.service_prefix.clone(),
        config_path: options.config_path.clone(),
        clock: clock.clone(),
        trigger,
        input_names: gaitrig::sync::wiring::input_names(daemon.config(), &options.config_path),
        collector: collector.clone(),
        calibration: Some(und.calibration.clone()),
    }));
    Ok(collector)
}

/// `gaitctl sync` (flash mode): fires the flashes, measures every camera's
/// offset, writes the measured ones into `[sync.offsets_ms]` of the rig file
/// (keeping its comments) and applies them to the running frameset assembly.
fn flash_sync(
    daemon: &mut Daemon,
    trigger: Result<Option<&TriggerBox>, &String>,
    collector: &FlashCollector,
    clock: &SharedClock,
    count: Option<u32>,
    dry_run: bool,
) -> Response {
    let tb = match trigger {
        Ok(Some(tb)) => tb,
        Ok(None) => {
            return Response::error(format!(
                "no trigger box: set [sync] trigger in the rig file (or [synthetic] simulate_trigger): {}",
                daemon.config_path().display()
            ));
        }
        Err(e) => return Response::error(format!("the trigger box did not open when gaitd started: {e}")),
    };
    if !daemon.is_capturing() {
        return Response::error("the daemon is not capturing; run `gaitctl start` first");
    }
    let cfg = daemon.config().clone();
    let flash = match gaitrig::sync::wiring::flash_section(&cfg, daemon.config_path()) {
        Ok(f) => f,
        Err(e) => return Response::error(e.to_string()),
    };
    let plan = FlashPlan::for_rig(&cfg, &flash, count);
    let previous: Vec<f64> =
        cfg.cameras.iter().map(|c| cfg.sync.offsets_ms.get(&c.id).copied().unwrap_or(0.0)).collect();
    info!(flashes = plan.count, "sync flash: measuring camera offsets");
    let mut report = match gaitrig::sync::flashsync::run(tb, collector, &plan, &previous, clock) {
        Ok(r) => r,
        Err(e) => return Response::error(format!("sync flash failed: {e}")),
    };
    for c in &report.cameras {
        match (c.offset_ms, &c.error) {
            (Some(o), _) => info!(camera = %c.camera, offset_ms = o, spread_ms = c.spread_ms, "sync flash offset"),
            (None, Some(e)) => warn!(camera = %c.camera, "{e}"),
            (None, None) => {}
        }
    }
    let offsets = report.offsets_ms();
    if !dry_run && !offsets.is_empty() {
        let path = daemon.config_path().to_path_buf();
        match config::trigger::write_offsets(&path, &offsets) {
            Ok(()) => report.written = Some(path),
            Err(e) => {
                // Keep the measurement: apply it, and say the file is unchanged.
                error!("{e}");
                report.write_error = Some(e.to_string());
            }
        }
        daemon.apply_offsets(&offsets);
        report.applied = true;
    }
    Response::flash_sync(report)
}
