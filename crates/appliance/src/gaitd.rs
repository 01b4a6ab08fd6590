//! gaitd's supervisor: bind the control socket, build the daemon from the rig
//! file (the same start-up at launch and on every SIGHUP reload), tell
//! systemd, and serve control requests until told to stop.
//!
//! [`Appliance::build`] is the one start-up: preflight of shared memory, the
//! cameras ([`crate::sources`]), the daemon, and every run's taps
//! (undistortion for calibrated cameras; recorder, frameset assembly,
//! trigger-event recording and the flash collector). [`run`] owns the loop;
//! it reads no clock itself (the clock is passed in) and never blocks capture:
//! each request is served between 200 ms socket polls.
//!
//! ```no_run
//! use gaitrig_appliance::gaitd::{run, GaitdOptions};
//! use gaitrig_core::clock::SystemClock;
//! use std::sync::Arc;
//! let opts = GaitdOptions::for_config("firmware-config/synthetic.toml".into());
//! run(&opts, Arc::new(SystemClock))?;
//! # Ok::<(), gaitrig_appliance::gaitd::GaitdError>(())
//! ```

use crate::sources::{SourcesError, make_sources_with_flash};
use crate::wiring::{self, RunTaps, SyntheticTrigger};
use gaitrig_capture::control::auth::{self, AccessPolicy, AuthError};
use gaitrig_capture::control::server::ControlServer;
use gaitrig_capture::control::{ControlError, Request, Response};
use gaitrig_capture::daemon::notify::{self, NotifyError};
use gaitrig_capture::daemon::signals::{self, SignalError};
use gaitrig_capture::daemon::{Daemon, DaemonError, DaemonOptions, rt};
use gaitrig_capture::sync::SyncError;
use gaitrig_capture::sync::flashsync::{self, FlashCollector, FlashPlan};
use gaitrig_capture::sync::trigger::TriggerBox;
use gaitrig_capture::undistort::daemon::{self as undistort, UndistortSettings, WiringError};
use gaitrig_core::clock::SharedClock;
use gaitrig_core::config::{self, ConfigError, RigConfig};
use gaitrig_core::tap::StartOptions;
use std::path::PathBuf;
use std::sync::{Arc, Mutex, PoisonError};
use std::time::Duration;
use tracing::{error, info, warn};

/// How gaitd was started (its command line).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct GaitdOptions {
    /// The rig configuration.
    pub config: PathBuf,
    /// Control socket path (overrides `control.socket`).
    pub socket: Option<PathBuf>,
    /// iceoryx2 service prefix (overrides `publish.service_prefix`).
    pub service_prefix: Option<String>,
    /// The shared-memory filesystem whose free space is checked at start.
    pub shm_path: PathBuf,
    /// Camera calibration (default: `calibration.toml` next to the config).
    pub calibration: Option<PathBuf>,
    /// Start capturing at once.
    pub start: bool,
    /// The group whose members may use the control socket.
    pub control_group: String,
    /// Real-time capture threads and locked memory, where allowed.
    pub realtime: bool,
}

impl GaitdOptions {
    /// The defaults for a rig file: its own socket and prefix, `/dev/shm`,
    /// the calibration next to it, group `gaitrig`, not started, not real-time.
    pub fn for_config(config: PathBuf) -> GaitdOptions {
        GaitdOptions {
            config,
            socket: None,
            service_prefix: None,
            shm_path: PathBuf::from("/dev/shm"),
            calibration: None,
            start: false,
            control_group: auth::CONTROL_GROUP.to_string(),
            realtime: false,
        }
    }
}

/// Why gaitd could not start or keep running.
#[derive(Debug, thiserror::Error)]
pub enum GaitdError {
    /// The rig file.
    #[error(transparent)]
    Config(#[from] ConfigError),
    /// The control socket.
    #[error(transparent)]
    Control(#[from] ControlError),
    /// The control socket's permissions.
    #[error(transparent)]
    Auth(#[from] AuthError),
    /// systemd notification.
    #[error(transparent)]
    Notify(#[from] NotifyError),
    /// Signal handling.
    #[error(transparent)]
    Signals(#[from] SignalError),
    /// The daemon (shared memory, capture threads).
    #[error(transparent)]
    Daemon(#[from] DaemonError),
    /// The cameras.
    #[error(transparent)]
    Sources(#[from] SourcesError),
    /// The calibration for undistortion.
    #[error(transparent)]
    Undistort(#[from] WiringError),
    /// The simulated trigger box.
    #[error(transparent)]
    Sync(#[from] SyncError),
}

/// A running daemon with the taps of every run registered.
#[derive(Debug)]
pub struct Appliance {
    /// The daemon.
    pub daemon: Daemon,
    /// The flash sync collector its runs feed.
    pub collector: Arc<FlashCollector>,
}

/// What stays the same across reloads: the clock, the daemon options, the
/// undistortion settings, the simulated trigger box and the real one.
#[derive(Debug)]
pub struct Context {
    /// The only clock.
    pub clock: SharedClock,
    /// Daemon-wide settings.
    pub options: DaemonOptions,
    /// Undistortion: calibration file and service prefix.
    pub undistort: UndistortSettings,
    /// The synthetic rig's simulated trigger box, whose LED its cameras see.
    pub sim_trigger: Option<SyntheticTrigger>,
    /// The trigger box, or why it did not open.
    pub trigger: Result<Option<Arc<TriggerBox>>, SyncError>,
}

impl Appliance {
    /// The one start-up, at launch and on reload: preflight, cameras, daemon, taps.
    pub fn build(cfg: RigConfig, ctx: &Context) -> Result<Appliance, GaitdError> {
        gaitrig_capture::daemon::preflight(&cfg, &ctx.options)?;
        let led = ctx.sim_trigger.as_ref().map(|s| (&s.led, &s.flash));
        let sources = make_sources_with_flash(&cfg, &ctx.clock, led)?;
        let mut daemon = Daemon::new(cfg, ctx.options.clone(), ctx.clock.clone(), sources)?;
        if let Some(f) = undistort::tap_factory(&ctx.undistort, daemon.config(), ctx.clock.clone())? {
            daemon.add_tap_factory(f);
        }
        let collector = Arc::new(FlashCollector::new(daemon.config().cameras.len()));
        daemon.add_tap_factory(wiring::run_tap_factory(RunTaps {
            prefix: ctx.options.service_prefix.clone(),
            config_path: ctx.options.config_path.clone(),
            clock: ctx.clock.clone(),
            trigger: ctx.trigger.as_ref().ok().cloned().flatten(),
            input_names: wiring::input_names(daemon.config(), &ctx.options.config_path),
            collector: collector.clone(),
            calibration: Some(ctx.undistort.calibration.clone()),
        }));
        Ok(Appliance { daemon, collector })
    }

    /// Answers one control request (`shutdown` is the caller's to act on).
    pub fn handle(&mut self, req: Request, ctx: &Context) -> Response {
        let d = &mut self.daemon;
        let done = |r: Result<gaitrig_capture::daemon::Outcome, DaemonError>| match r {
            Ok(o) => Response::done(o.changed, o.message),
            Err(e) => Response::error(error_chain(&e)),
        };
        match req {
            Request::Start { record } => done(d.start(StartOptions { record })),
            Request::Stop => done(d.stop()),
            Request::Status => Response::status(d.status()),
            Request::RestartCamera { camera } => done(d.restart_camera(&camera)),
            Request::Record { record } => done(d.retap(StartOptions { record })),
            Request::SyncFlash { count, dry_run } => {
                flash_sync(d, ctx.trigger.as_ref().map(Option::as_deref), &self.collector, &ctx.clock, count, dry_run)
            }
            Request::Shutdown => Response::done(true, "shutting down"),
        }
    }
}

use gaitrig_core::error::chain as error_chain;

/// Runs gaitd until a termination signal or a `shutdown` request.
pub fn run(args: &GaitdOptions, clock: SharedClock) -> Result<(), GaitdError> {
    let notifier = Arc::new(notify::Notifier::from_env()?);
    let (_signals, sig) = signals::spawn_flags()?;
    if args.realtime {
        rt::enable_capture_realtime();
    }
    let cfg = config::load(&args.config)?;
    let socket = args.socket.clone().unwrap_or_else(|| cfg.control.socket.clone());
    let prefix = args.service_prefix.clone().unwrap_or_else(|| cfg.publish.service_prefix.clone());
    // Bind first: a second daemon on the same socket must fail before it renders or opens anything.
    let server = ControlServer::bind(&socket)?;
    let policy = AccessPolicy::for_group(&args.control_group);
    auth::secure_socket(server.path(), &policy)?;
    info!(config = %args.config.display(), socket = %socket.display(), prefix = %prefix, "gaitd starting");
    let options =
        DaemonOptions { config_path: args.config.clone(), service_prefix: prefix, shm_path: args.shm_path.clone() };
    gaitrig_capture::daemon::preflight(&cfg, &options)?;
    let sim_trigger = wiring::simulated_trigger(&cfg, &options.config_path, clock.clone())?;
    let calibration = args.calibration.clone().unwrap_or_else(|| undistort::default_calibration_path(&args.config));
    let mut und = UndistortSettings::new(calibration, &options.service_prefix);
    und.shm_path = args.shm_path.clone();
    let trigger = wiring::open_trigger_on(
        &cfg,
        &options.config_path,
        &options.service_prefix,
        clock.clone(),
        sim_trigger.as_ref().map(|s| s.device.path.as_path()),
    )
    .map(|t| t.map(Arc::new));
    if let Err(e) = &trigger {
        warn!("capturing without the trigger box: {}", error_chain(e));
    }
    let ctx = Context { clock: clock.clone(), options, undistort: und, sim_trigger, trigger };
    let mut app = Appliance::build(cfg, &ctx)?;
    if args.realtime {
        rt::lock_memory();
    }
    info!("ready: {} cameras", app.daemon.config().cameras.len());
    if args.start {
        let o = app.daemon.start(StartOptions::default())?;
        info!("{}", o.message);
    }
    // READY=1 now: every camera is open and (with --start) streaming, or reported missing.
    let mut last_status = notify::summarize(&app.daemon.status());
    if let Err(e) = notifier.ready(&last_status) {
        warn!("{e}");
    }
    let watched = Arc::new(Mutex::new(app.daemon.camera_stats()));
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
            match signals::reload_allowed(app.daemon.is_capturing(), &args.config) {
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
                        app.daemon.shutdown();
                        app = Appliance::build(new_cfg, &ctx)?;
                        *watched.lock().unwrap_or_else(PoisonError::into_inner) = app.daemon.camera_stats();
                        last_status = notify::summarize(&app.daemon.status());
                        let _ = notifier.ready(&last_status);
                        info!("configuration reloaded: {} cameras", app.daemon.config().cameras.len());
                    }
                },
            }
        }
        server.serve_one(Duration::from_millis(200), &mut |s| auth::admit(&policy, s), &mut |req| {
            shutdown |= matches!(req, Request::Shutdown);
            app.handle(req, &ctx)
        });
        let line = notify::summarize(&app.daemon.status());
        if line != last_status {
            let _ = notifier.status(&line);
            last_status = line;
        }
    }
    info!("shutting down");
    let _ = notifier.stopping("stopping: finishing the recording");
    watched.lock().unwrap_or_else(PoisonError::into_inner).clear();
    app.daemon.shutdown();
    Ok(())
}

/// `gaitctl sync` (flash mode): fires the flashes, measures every camera's
/// offset, writes the measured ones into `[sync.offsets_ms]` of the rig file
/// (keeping its comments) and applies them to the running frameset assembly.
pub fn flash_sync(
    daemon: &mut Daemon,
    trigger: Result<Option<&TriggerBox>, &SyncError>,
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
        Err(e) => {
            return Response::error(format!("the trigger box did not open when gaitd started: {}", error_chain(e)));
        }
    };
    if !daemon.is_capturing() {
        return Response::error("the daemon is not capturing; run `gaitctl start` first");
    }
    let cfg = daemon.config().clone();
    let flash = match wiring::flash_section(&cfg, daemon.config_path()) {
        Ok(f) => f,
        Err(e) => return Response::error(error_chain(&e)),
    };
    let plan = FlashPlan::for_rig(&cfg, &flash, count);
    let previous: Vec<f64> =
        cfg.cameras.iter().map(|c| cfg.sync.offsets_ms.get(&c.id).copied().unwrap_or(0.0)).collect();
    info!(flashes = plan.count, "sync flash: measuring camera offsets");
    let mut report = match flashsync::run(tb, collector, &plan, &previous, clock) {
        Ok(r) => r,
        Err(e) => return Response::error(format!("sync flash failed: {}", error_chain(&e))),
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
                let why = error_chain(&e);
                error!("{why}");
                report.write_error = Some(why);
            }
        }
        daemon.apply_offsets(&offsets);
        report.applied = true;
    }
    Response::flash_sync(report)
}
