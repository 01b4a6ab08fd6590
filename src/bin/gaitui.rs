//! `gaitui`: the operator's screen. Everything it does is `gaitrig_ui`;
//! this binary parses the command line.

use anyhow::{Context, Result};
use clap::{Parser, Subcommand};
use gaitrig_core::clock::SystemClock;
use gaitrig_core::config;
use gaitrig_ui::auth::{Token, create_token_file};
use gaitrig_ui::server::{Server, UiConfig};
use gaitrig_ui::settings::{DEFAULT_SETTINGS_PATH, Settings};
use std::net::SocketAddr;
use std::path::PathBuf;
use std::sync::Arc;

/// The operator's screen: a web page with the rig's live previews, health
/// and start/stop/record, talking to gaitd like gaitctl does.
#[derive(Debug, Parser)]
#[command(version)]
struct Args {
    /// The screen's settings.
    #[arg(long, global = true, default_value = DEFAULT_SETTINGS_PATH)]
    settings: PathBuf,
    /// The rig configuration (its `control.socket` is gaitd's).
    #[arg(long, global = true, default_value = config::DEFAULT_CONFIG_PATH)]
    config: PathBuf,
    /// gaitd's control socket (overrides the rig file's).
    #[arg(long, global = true)]
    socket: Option<PathBuf>,
    /// Calibration file (default: calibration.toml next to the rig file gaitd runs).
    #[arg(long)]
    calibration: Option<PathBuf>,
    /// Listen address (overrides `listen`).
    #[arg(long)]
    listen: Option<SocketAddr>,
    /// Token file (overrides `token_file`).
    #[arg(long, global = true)]
    token_file: Option<PathBuf>,
    /// Preview refresh, frames per second (overrides `preview_fps`).
    #[arg(long)]
    preview_fps: Option<f64>,
    /// Where recordings started from the screen go (overrides `recordings_dir`).
    #[arg(long)]
    recordings_dir: Option<PathBuf>,
    /// Overlay socket (overrides `overlay_socket`; "" for none).
    #[arg(long)]
    overlay_socket: Option<PathBuf>,
    #[command(subcommand)]
    command: Option<Cmd>,
}

#[derive(Debug, Subcommand)]
enum Cmd {
    /// Serve the screen (the default).
    Serve,
    /// Create the token file (mode 0640, group gaitrig) unless it exists.
    CreateToken {
        /// Group that may read it.
        #[arg(long, default_value = "gaitrig")]
        group: String,
    },
    /// Print a login link for this PC (it carries the token: keep it to yourself).
    Url,
}

fn settings(a: &Args) -> Result<Settings> {
    let mut s = Settings::load(&a.settings)?;
    if let Some(l) = a.listen {
        s.listen = l;
    }
    if let Some(t) = &a.token_file {
        s.token_file = t.clone();
    }
    if let Some(f) = a.preview_fps {
        s.preview_fps = f;
    }
    if let Some(d) = &a.recordings_dir {
        s.recordings_dir = d.clone();
    }
    if let Some(o) = &a.overlay_socket {
        s.overlay_socket = o.clone();
    }
    s.check(&a.settings)?;
    Ok(s)
}

fn run(a: Args) -> Result<()> {
    let s = settings(&a)?;
    match a.command.as_ref().unwrap_or(&Cmd::Serve) {
        Cmd::CreateToken { group } => {
            let gid = nix::unistd::Group::from_name(group)
                .with_context(|| format!("cannot look up group {group}"))?
                .map(|g| g.gid.as_raw());
            if gid.is_none() {
                eprintln!("gaitui: no group {group}; the token file stays readable by its owner only");
            }
            create_token_file(&s.token_file, gid)?;
            println!("token file: {}", s.token_file.display());
            Ok(())
        }
        Cmd::Url => {
            let t = Token::load(&s.token_file)?;
            let host = if s.listen.ip().is_unspecified() { "127.0.0.1".to_string() } else { s.listen.ip().to_string() };
            println!("http://{host}:{}/#token={}", s.listen.port(), t.secret());
            Ok(())
        }
        Cmd::Serve => {
            let socket = a.socket.clone().unwrap_or_else(|| match config::load(&a.config) {
                Ok(c) => c.control.socket,
                Err(_) => config::ControlSection::default().socket,
            });
            let cfg =
                UiConfig { settings: s, socket, rig_config: a.config.clone(), calibration: a.calibration.clone() };
            let server = Server::start(cfg, Arc::new(SystemClock))?;
            server.run_until_signal()?;
            Ok(())
        }
    }
}

fn main() -> std::process::ExitCode {
    gaitrig_capture::daemon::logging::init();
    gaitrig_capture::publish::quiet_iceoryx2();
    match run(Args::parse()) {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("gaitui: {e:#}");
            std::process::ExitCode::FAILURE
        }
    }
}
