//! `gaitctl`: what the operator types to run the rig.

mod calibrate;
mod cameras;
mod demo;
mod fakecam;
mod record;
mod sync;

use anyhow::Result;
use clap::{Parser, Subcommand};
use gaitrig::config;
use gaitrig::control::{Request, client};
use gaitrig::daemon::Status;
use std::path::PathBuf;
use std::time::Duration;

/// Control the gaitrig capture daemon.
#[derive(Debug, Parser)]
#[command(version)]
struct Args {
    /// Control socket of the daemon.
    #[arg(long, global = true)]
    socket: Option<PathBuf>,
    /// Configuration whose `control.socket` to use when `--socket` is not given.
    #[arg(long, global = true, default_value = config::DEFAULT_CONFIG_PATH)]
    config: PathBuf,
    #[command(subcommand)]
    command: Cmd,
}

#[derive(Debug, Subcommand)]
enum Cmd {
    /// Start capture on all cameras.
    Start {
        /// Record the run to this MCAP file.
        #[arg(long)]
        record: Option<PathBuf>,
    },
    /// Start recording the running capture to FILE without restarting the
    /// streams (the cameras keep their exposure phases); without FILE, stop recording.
    Record {
        /// The MCAP file.
        file: Option<PathBuf>,
    },
    /// Stop capture.
    Stop,
    /// Show per-camera state and counters.
    Status {
        /// Print the status as JSON.
        #[arg(long)]
        json: bool,
    },
    /// Stop capture and make the daemon exit.
    Shutdown,
    /// Run the main job on the built-in synthetic rig and write a summary.
    Demo(demo::DemoArgs),
    /// Summarise a recording: cameras, frames, lost frames, completeness.
    Inspect(record::InspectArgs),
    /// Turn a truncated recording into a complete, indexed one.
    Recover(record::RecoverArgs),
    /// Publish a recording on the live services, as captured.
    Replay(record::ReplayArgs),
    /// List the V4L2 cameras present, grouped by USB controller.
    Cameras(cameras::CamerasArgs),
    /// Calibrate cameras (intrinsics, extrinsics) and write calibration.toml.
    Calibrate(calibrate::CalibrateArgs),
    /// Camera timing: measure latency offsets with the sync flash, or align exposure phases (`--align-phase`).
    Sync(sync::SyncArgs),
}

fn main() -> std::process::ExitCode {
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_env("GAITRIG_LOG")
                .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("warn")),
        )
        .with_writer(std::io::stderr)
        .init();
    gaitrig::publish::quiet_iceoryx2();
    match run(Args::parse()) {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("gaitctl: {e:#}");
            std::process::ExitCode::FAILURE
        }
    }
}

fn socket_path(args: &Args) -> PathBuf {
    if let Some(s) = &args.socket {
        return s.clone();
    }
    match config::load(&args.config) {
        Ok(c) => c.control.socket,
        Err(_) => config::ControlSection::default().socket,
    }
}

const TIMEOUT: Duration = Duration::from_secs(30);

fn run(args: Args) -> Result<()> {
    let socket = socket_path(&args);
    match args.command {
        Cmd::Start { record } => simple(&socket, Request::Start { record }),
        Cmd::Record { file } => simple(&socket, Request::Record { record: file }),
        Cmd::Stop => simple(&socket, Request::Stop),
        Cmd::Shutdown => simple(&socket, Request::Shutdown),
        Cmd::Status { json } => {
            let status = fetch_status(&socket)?;
            if json {
                println!("{}", serde_json::to_string_pretty(&status)?);
            } else {
                print!("{}", status.to_text());
            }
            Ok(())
        }
        Cmd::Demo(d) => demo::run(d),
        Cmd::Inspect(a) => record::inspect(a),
        Cmd::Recover(a) => record::recover(a),
        Cmd::Replay(a) => record::replay(a, &args.config),
        Cmd::Cameras(c) => cameras::run(c),
        Cmd::Calibrate(c) => calibrate::run(c, &args.config),
        Cmd::Sync(a) => sync::run(&socket, a),
    }
}

fn simple(socket: &std::path::Path, req: Request) -> Result<()> {
    println!("{}", simple_quiet(socket, req)?);
    Ok(())
}

/// Sends a request and returns the answer's message.
pub fn simple_quiet(socket: &std::path::Path, req: Request) -> Result<String> {
    Ok(client::done(socket, &req, TIMEOUT)?.message)
}

/// Fetches the daemon's status.
pub fn fetch_status(socket: &std::path::Path) -> Result<Status> {
    Ok(client::status(socket, TIMEOUT)?)
}
