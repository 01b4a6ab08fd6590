//! `gaitd`: the capture daemon. Everything it does is
//! `gaitrig_appliance::gaitd`; this binary parses the command line.

use clap::Parser;
use gaitrig_appliance::gaitd::{GaitdOptions, run};
use gaitrig_capture::control::auth;
use gaitrig_core::clock::SystemClock;
use gaitrig_core::config;
use std::path::PathBuf;
use std::sync::Arc;
use tracing::error;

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
    gaitrig_capture::daemon::logging::init();
    gaitrig_capture::publish::quiet_iceoryx2();
    let a = Args::parse();
    let opts = GaitdOptions {
        config: a.config,
        socket: a.socket,
        service_prefix: a.service_prefix,
        shm_path: a.shm_path,
        calibration: a.calibration,
        start: a.start,
        control_group: a.control_group,
        realtime: a.realtime,
    };
    match run(&opts, Arc::new(SystemClock)) {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            error!("{}", gaitrig_core::error::chain(&e));
            std::process::ExitCode::FAILURE
        }
    }
}
