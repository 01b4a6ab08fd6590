//! `gaitctl`: what the operator types to run the rig.

mod background;
mod calibrate;
mod cameras;
mod demo;
mod fakecam;
mod record;
mod sync;

use anyhow::{Result, bail};
use clap::{Parser, Subcommand};
use gaitrig::config;
use gaitrig::control::{Request, ResponseBody, client};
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
    /// Frames of the empty scene per camera (the background of the hull's silhouettes).
    Background(background::BackgroundArgs),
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
        Cmd::Stop => simple(&socket, Request::Stop),
        Cmd::Shutdown => simple(&socket, Request::Shutdown),
        Cmd::Status { json } => {
            let status = fetch_status(&socket)?;
            if json {
                println!("{}", serde_json::to_string_pretty(&status)?);
            } else {
                print!("{}", render_status(&status));
            }
            Ok(())
        }
        Cmd::Demo(d) => demo::run(d),
        Cmd::Inspect(a) => record::inspect(a),
        Cmd::Recover(a) => record::recover(a),
        Cmd::Replay(a) => record::replay(a, &args.config),
        Cmd::Cameras(c) => cameras::run(c),
        Cmd::Calibrate(c) => calibrate::run(c, &args.config),
        Cmd::Background(a) => background::run(a, &args.config),
        Cmd::Sync(a) => sync::run(&socket, a),
    }
}

fn simple(socket: &std::path::Path, req: Request) -> Result<()> {
    println!("{}", simple_quiet(socket, req)?);
    Ok(())
}

/// Sends a request and returns the answer's message.
pub fn simple_quiet(socket: &std::path::Path, req: Request) -> Result<String> {
    match client::request(socket, &req, TIMEOUT)?.body {
        ResponseBody::Done { message, .. } => Ok(message),
        ResponseBody::Error { message } => bail!("{message}"),
        _ => bail!("unexpected answer to {req:?}"),
    }
}

/// Fetches the daemon's status.
pub fn fetch_status(socket: &std::path::Path) -> Result<Status> {
    match client::request(socket, &Request::Status, TIMEOUT)?.body {
        ResponseBody::Status { status } => Ok(*status),
        ResponseBody::Error { message } => bail!("{message}"),
        _ => bail!("unexpected answer to a status request"),
    }
}

/// The status as a table for people.
pub fn render_status(s: &Status) -> String {
    use std::fmt::Write;
    let mut out = String::new();
    let state = match (s.capturing, s.capturing_for_s) {
        (true, Some(t)) => format!("capturing for {t:.1} s"),
        _ => "stopped".to_string(),
    };
    let _ = writeln!(out, "rig {} ({:?}), gaitd {} pid {}: {state}", s.rig, s.source, s.version, s.pid);
    if let Some(r) = &s.recording {
        let _ = writeln!(out, "recording to {}", r.display());
    }
    let _ = writeln!(
        out,
        "{:<10} {:<10} {:>8} {:>7} {:>6} {:>7} {:>7} {:>8} {:>10} {:>16}",
        "camera", "state", "frames", "fps", "lost", "corrupt", "dropped", "timeouts", "last seq", "last ts (s)"
    );
    for c in &s.cameras {
        let _ = writeln!(
            out,
            "{:<10} {:<10} {:>8} {:>7.2} {:>6} {:>7} {:>7} {:>8} {:>10} {:>16}",
            c.id,
            format!("{:?}", c.state).to_lowercase(),
            c.frames,
            c.fps,
            c.lost,
            c.corrupt,
            c.publish_dropped,
            c.timeouts,
            c.last_sequence.map(|v| v.to_string()).unwrap_or_else(|| "-".into()),
            c.last_capture_ns.map(|v| format!("{:.6}", v as f64 / 1e9)).unwrap_or_else(|| "-".into()),
        );
        if let Some(e) = &c.error {
            let _ = writeln!(out, "           ! {e}");
        }
    }
    for (name, v) in &s.taps {
        if name == "sync" {
            out.push_str(&sync::render_status(v));
        } else if name == "undistort" {
            out.push_str(&gaitrig::calib::undistort::daemon::render_status(v));
        } else {
            let _ = writeln!(out, "{name}: {v}");
        }
    }
    out
}
