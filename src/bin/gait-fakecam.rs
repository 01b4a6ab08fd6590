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
use gaitrig::fakecam::device::{ModeSpec, NodeSpec};
use gaitrig::fakecam::feed::{FrameFeed, PatternFeed};
use gaitrig::fakecam::{Fakecam, faults};
use nix::sys::signal::{SigSet, Signal};
use std::path::PathBuf;
use std::sync::Arc;

#[derive(Parser, Debug)]
#[command(
    about = "Emulated UVC cameras on FUSE, for running gaitrig's real V4L2 path without hardware"
)]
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
}

fn specs(args: &Args) -> Result<Vec<NodeSpec>> {
    let per = args.per_controller.max(1);
    let mk = |i: usize, serial: String| {
        let controller = format!("0000:{:02x}:00.0", 1 + i / per);
        NodeSpec::kiyo_like(&serial, &controller, (i % per) as u32 + 1)
    };
    let mode = match &args.mode {
        Some(m) => {
            Some(faults::parse_mode(m).with_context(|| format!("--mode {m:?} is not WxH@FPS"))?)
        }
        None => None,
    };
    let mut out = Vec::new();
    if let Some(path) = &args.config {
        let cfg = gaitrig::config::load(path)?;
        for (i, c) in cfg.cameras.iter().enumerate() {
            let base = c.selector.rsplit('/').next().unwrap_or("").to_string();
            let serial = c
                .selector
                .strip_prefix("serial:")
                .map(str::to_string)
                .or_else(|| {
                    gaitrig::source::v4l2::selector::serial_of_by_id(&base).map(str::to_string)
                })
                .unwrap_or_else(|| format!("FC{i:04}"));
            let mut s = mk(i, serial);
            if c.selector.contains("/by-id/") {
                s.by_id = base;
            } else if c.selector.contains("/by-path/") {
                s.by_path = base;
            }
            let m = &c.mode;
            if !s
                .modes
                .iter()
                .any(|x| x.width == m.width && x.height == m.height)
            {
                s.modes.insert(
                    0,
                    ModeSpec {
                        width: m.width,
                        height: m.height,
                        fps: vec![m.fps],
                    },
                );
            } else if let Some(x) = s
                .modes
                .iter_mut()
                .find(|x| x.width == m.width && x.height == m.height)
                && !x.fps.contains(&m.fps)
            {
                x.fps.insert(0, m.fps);
            }
            s.default_mode = mode.unwrap_or((m.width, m.height, m.fps));
            out.push(s);
        }
    } else {
        for i in 0..args.cameras {
            let mut s = mk(i, format!("FC{:04}", i + 1));
            s.default_mode = mode.unwrap_or((640, 480, 30));
            out.push(s);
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
    let specs = specs(&args)?;
    // Block the stop signals in every thread, then wait for them here.
    let mut sigs = SigSet::empty();
    sigs.add(Signal::SIGINT);
    sigs.add(Signal::SIGTERM);
    sigs.thread_block().context("blocking SIGINT/SIGTERM")?;
    let clock: SharedClock = Arc::new(SystemClock);
    let cam = Fakecam::mount(
        &args.mount,
        specs,
        |i| Box::new(PatternFeed::with_tint((i * 37) as u8)) as Box<dyn FrameFeed>,
        clock,
    )?;
    let cams: Vec<serde_json::Value> = (0..cam.len())
        .map(|i| {
            serde_json::json!({
                "index": i,
                "video": cam.video_path(i),
                "by_id": cam.by_id_path(i),
                "by_path": cam.by_path_path(i),
            })
        })
        .collect();
    println!(
        "{}",
        serde_json::json!({"ready": true, "mount": cam.dir(), "control": cam.dir().join("control"), "cameras": cams})
    );
    let sig = sigs.wait().context("waiting for SIGINT/SIGTERM")?;
    tracing::info!("{sig:?}: unmounting {}", cam.dir().display());
    drop(cam);
    Ok(())
}
