//! `gaitd`: the capture daemon.

use anyhow::{Context, Result};
use clap::Parser;
use gaitrig::clock::{SharedClock, SystemClock};
use gaitrig::config;
use gaitrig::control::server::ControlServer;
use gaitrig::control::{Request, Response};
use gaitrig::daemon::{Daemon, DaemonOptions, make_sources};
use std::path::PathBuf;
use std::sync::Arc;
use std::time::Duration;
use tracing::{error, info};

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
    /// Start capturing at once, without waiting for `gaitctl start`.
    #[arg(long)]
    start: bool,
}

fn main() -> std::process::ExitCode {
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_env("GAITRIG_LOG")
                .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info")),
        )
        .with_writer(std::io::stderr)
        .init();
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
    let cfg = config::load(&args.config)?;
    let socket = args.socket.clone().unwrap_or_else(|| cfg.control.socket.clone());
    let prefix = args.service_prefix.clone().unwrap_or_else(|| cfg.publish.service_prefix.clone());
    let clock: SharedClock = Arc::new(SystemClock);
    // Bind first: a second daemon on the same socket must fail before it renders or opens anything.
    let server = ControlServer::bind(&socket)?;
    info!(config = %args.config.display(), socket = %socket.display(), prefix = %prefix, "gaitd starting");
    let options =
        DaemonOptions { config_path: args.config.clone(), service_prefix: prefix, shm_path: args.shm_path.clone() };
    gaitrig::daemon::preflight(&cfg, &options)?;
    let sources = make_sources(&cfg, &clock)?;
    let mut daemon = Daemon::new(cfg, options.clone(), clock.clone(), sources).context("cannot start the daemon")?;
    let _trigger = gaitrig::sync::wiring::open_trigger(daemon.config(), &options.config_path, &options.service_prefix, clock.clone())
        .unwrap_or_else(|e| {
            tracing::warn!("capturing without the trigger box: {e}");
            None
        });
    daemon.add_tap_factory(gaitrig::sync::wiring::frameset_tap_factory(options.service_prefix, options.config_path, clock));
    info!("ready: {} cameras", daemon.config().cameras.len());
    if args.start {
        let o = daemon.start(Default::default())?;
        info!("{}", o.message);
    }
    let mut shutdown = false;
    while !shutdown {
        server.serve_one(Duration::from_millis(200), &mut |_| true, &mut |req| match req {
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
            Request::Shutdown => {
                shutdown = true;
                Response::done(true, "shutting down")
            }
        });
    }
    info!("shutting down");
    daemon.shutdown();
    Ok(())
}
