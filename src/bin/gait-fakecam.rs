//! `gait-fakecam`: emulated UVC cameras on FUSE (see `gaitrig::fakecam`).
//!
//! ```text
//! gait-fakecam --mount /tmp/fakecam --cameras 7
//! gait-fakecam --mount /tmp/fakecam --config firmware-config/rig.toml
//! echo "3 unplug" > /tmp/fakecam/control
//! ```
//! Prints one JSON line when the cameras are up, runs until SIGINT/SIGTERM,
//! then unmounts.

use anyhow::{Context, Result};
use clap::Parser;
use gaitrig::clock::{SharedClock, SystemClock};
use gaitrig::fakecam::device::NodeSpec;
use gaitrig::fakecam::feed::{FrameFeed, PatternFeed, SyntheticFeed};
use gaitrig::fakecam::{Fakecam, faults};
use nix::sys::signal::{SigSet, Signal};
use std::path::PathBuf;
use std::sync::Arc;

#[derive(Parser, Debug)]
#[command(about = "Emulated UVC cameras on FUSE, for running gaitrig's real V4L2 path without hardware")]
struct Args {
    /// Where to mount (it looks like /dev: video*, v4l/by-id, v4l/by-path, control).
    #[arg(long)]
    mount: PathBuf,
    /// Number of cameras (ignored with --config).
    #[arg(long, default_value_t = 7)]
    cameras: usize,
    /// Emulate the cameras of this rig file (by-id names, modes from its selectors).
    #[arg(long)]
    config: Option<PathBuf>,
    /// Cameras per USB controller (bus info usb-0000:0N:00.0-P).
    #[arg(long, default_value_t = 1)]
    per_controller: usize,
    /// Power-up mode WxH@FPS (default: from --config, else 640x480@30).
    #[arg(long)]
    mode: Option<String>,
    /// Serve a test pattern instead of the synthetic rig's rendering (always without --config).
    #[arg(long)]
    pattern: bool,
}

fn specs(args: &Args, cfg: Option<&gaitrig::config::RigConfig>) -> Result<Vec<NodeSpec>> {
    let mode = match &args.mode {
        Some(m) => Some(faults::parse_mode(m).with_context(|| format!("--mode {m:?} is not WxH@FPS"))?),
        None => None,
    };
    let mut out = match cfg {
        Some(cfg) => gaitrig::fakecam::specs_for_rig(cfg, args.per_controller),
        None => {
            let per = args.per_controller.max(1);
            (0..args.cameras)
                .map(|i| {
                    let controller = format!("0000:{:02x}:00.0", 1 + i / per);
                    let mut s = NodeSpec::kiyo_like(&format!("FC{:04}", i + 1), &controller, (i % per) as u32 + 1);
                    s.default_mode = (640, 480, 30);
                    s
                })
                .collect()
        }
    };
    if let Some(m) = mode {
        for s in &mut out {
            s.default_mode = m;
        }
    }
    Ok(out)
}

fn main() -> Result<()> {
    tracing_subscriber::fmt()
        .with_env_filter(tracing_subscriber::EnvFilter::from_default_env())
        .with_writer(std::io::stderr)
        .init();
    let args = Args::parse();
    let cfg = match &args.config {
        Some(p) => Some(gaitrig::config::load(p)?),
        None => None,
    };
    let specs = specs(&args, cfg.as_ref())?;
    // Frames: the synthetic rig's rendering of each configured camera, or a test pattern.
    let mut feeds: Vec<Option<Box<dyn FrameFeed>>> = match (&cfg, args.pattern) {
        (Some(cfg), false) => {
            SyntheticFeed::for_rig(cfg)?.into_iter().map(|f| Some(Box::new(f) as Box<dyn FrameFeed>)).collect()
        }
        _ => Vec::new(),
    };
    // Block the stop signals in every thread, then wait for them here.
    let mut sigs = SigSet::empty();
    sigs.add(Signal::SIGINT);
    sigs.add(Signal::SIGTERM);
    sigs.thread_block().context("blocking SIGINT/SIGTERM")?;
    let clock: SharedClock = Arc::new(SystemClock);
    let cam = Fakecam::mount(
        &args.mount,
        specs,
        |i| {
            feeds
                .get_mut(i)
                .and_then(Option::take)
                .unwrap_or_else(|| Box::new(PatternFeed::with_tint((i * 37) as u8)) as Box<dyn FrameFeed>)
        },
        clock,
    )?;
    println!("{}", serde_json::to_string(&cam.ready())?);
    let sig = sigs.wait().context("waiting for SIGINT/SIGTERM")?;
    tracing::info!("{sig:?}: unmounting {}", cam.dir().display());
    drop(cam);
    Ok(())
}
