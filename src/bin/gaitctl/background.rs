//! `gaitctl background`: frames of the empty scene per camera, for the
//! silhouettes of `gaitstage run --meshes hull` (format:
//! [`gaitrig::stage::hull`]). Live from the running daemon (the operator
//! keeps the treadmill running and the subject out of view), or, for the
//! synthetic rig, rendered without the actor.

use std::path::PathBuf;
use std::time::Duration;

use gaitrig::clock::{Clock, SystemClock};

use anyhow::{Context, Result, bail};
use clap::Args;
use gaitrig::config::{self, SourceKind};

/// Arguments of `gaitctl background`.
#[derive(Debug, Args)]
pub struct BackgroundArgs {
    /// Output directory (background.json and one subdirectory per camera).
    #[arg(long)]
    out: PathBuf,
    /// Frames per camera.
    #[arg(long, default_value_t = 20)]
    frames: usize,
    /// Time between kept frames (s), so that the running belt shows its whole loop.
    #[arg(long, default_value_t = 0.1)]
    spacing_s: f64,
    /// Render the synthetic rig's empty lab instead of capturing (the default for a synthetic configuration).
    #[arg(long)]
    render: bool,
}

/// Runs `gaitctl background`.
pub fn run(a: BackgroundArgs, config_path: &std::path::Path) -> Result<()> {
    let rig = config::load(config_path)?;
    if a.frames == 0 {
        bail!("--frames must be at least 1");
    }
    let render = a.render || rig.rig.source == SourceKind::Synthetic;
    let cameras: Vec<(String, Vec<Vec<u8>>)> = if render {
        if rig.rig.source != SourceKind::Synthetic {
            bail!("--render needs the synthetic rig's configuration, not {}", config_path.display());
        }
        println!("rendering {} frames of the synthetic lab without the actor per camera", a.frames);
        rig.cameras
            .iter()
            .map(|c| {
                let frames = gaitrig::source::synthetic::lab::render_background(&rig, c, a.frames, a.spacing_s)
                    .with_context(|| format!("camera {}", c.id))?;
                Ok((c.id.clone(), frames))
            })
            .collect::<Result<_>>()?
    } else {
        capture(&rig, a.frames, a.spacing_s)?
    };
    let manifest = gaitrig::stage::hull::write_background(
        &a.out,
        &cameras,
        if render { "synthetic rig, rendered without the actor" } else { "live capture" },
    )?;
    for (id, f) in &cameras {
        println!("  {id}: {} frames", f.len());
    }
    println!("wrote {}", manifest.display());
    Ok(())
}

/// Every camera's frames from the running daemon, `spacing_s` apart.
fn capture(rig: &config::RigConfig, frames: usize, spacing_s: f64) -> Result<Vec<(String, Vec<Vec<u8>>)>> {
    let node = gaitrig::publish::node("gaitctl-background")?;
    let subs: Vec<_> = rig
        .cameras
        .iter()
        .map(|c| gaitrig::publish::CameraSubscriber::open(&node, &rig.publish.service_prefix, &c.id, 2))
        .collect::<Result<_, _>>()
        .context("is gaitd capturing? (gaitctl start)")?;
    println!("capturing {frames} frames per camera, {spacing_s} s apart: keep the scene empty (the treadmill may run)");
    let mut out: Vec<(String, Vec<Vec<u8>>)> = rig.cameras.iter().map(|c| (c.id.clone(), Vec::new())).collect();
    // Frames are spaced by their own capture times.
    let spacing_ns = (spacing_s.max(0.0) * 1e9) as u64;
    let mut next = vec![0u64; subs.len()];
    let clock = SystemClock;
    let deadline = clock.now().add_ns(((frames as f64 * spacing_s.max(0.0) + 10.0) * 1e9) as u64);
    while out.iter().any(|(_, f)| f.len() < frames) {
        if clock.now() > deadline {
            let short: Vec<String> = out
                .iter()
                .filter(|(_, f)| f.len() < frames)
                .map(|(id, f)| format!("{id} ({} frames)", f.len()))
                .collect();
            bail!("no frames in time from cameras {}", short.join(", "));
        }
        for (i, sub) in subs.iter().enumerate() {
            let _ = sub.wait(Duration::from_millis(5));
            while let Some(s) = sub.receive()? {
                let captured = s.user_header().capture_mono_ns;
                if out[i].1.len() < frames && captured >= next[i] {
                    out[i].1.push(s.payload().to_vec());
                    next[i] = captured + spacing_ns;
                }
            }
        }
    }
    Ok(out)
}
