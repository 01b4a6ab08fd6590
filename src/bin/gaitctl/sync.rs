//! `gaitctl sync`: camera timing.
//!
//! Without options, flash sync: gaitd fires the trigger box's LED a few
//! times, finds each flash's onset in every camera's frames (a brightness
//! step, refined to the rolling-shutter row where it begins), estimates each
//! camera's timestamp latency offset, writes the offsets into
//! `[sync.offsets_ms]` of the rig file and applies them at once.
//! `--align-phase` restarts the streams of cameras whose exposure phase is
//! off the rig tick until each is within `sync.phase_tolerance_ms` of it
//! (bounded tries), and reports the restarts.

use anyhow::{Result, bail};
use gaitrig::clock::{SharedClock, SystemClock};
use gaitrig::control::client;
use gaitrig::sync::align::align_phases_on;
use std::path::Path;
use std::sync::Arc;
use std::time::Duration;

/// `gaitctl sync` arguments.
#[derive(Debug, clap::Args)]
pub struct SyncArgs {
    /// Restart streams whose exposure phase is off the rig tick until every camera is within the tolerance.
    #[arg(long)]
    pub align_phase: bool,
    /// Phase tolerance, ms (default: the rig's `sync.phase_tolerance_ms`).
    #[arg(long)]
    pub tolerance_ms: Option<f64>,
    /// Most restarts per camera.
    #[arg(long, default_value_t = 60)]
    pub max_restarts: u32,
    /// Give up after this many seconds.
    #[arg(long, default_value_t = 120.0)]
    pub timeout_s: f64,
    /// Print the result as JSON.
    #[arg(long)]
    pub json: bool,
    /// Flash sync: flashes to fire (default: the trigger box's `flash.count`).
    #[arg(long)]
    pub count: Option<u32>,
    /// Flash sync: measure and print the offsets, but write and apply nothing.
    #[arg(long)]
    pub dry_run: bool,
}

/// Runs `gaitctl sync`.
pub fn run(socket: &Path, args: SyncArgs) -> Result<()> {
    if !args.align_phase {
        let report = client::sync_flash(socket, args.count, args.dry_run, Duration::from_secs(600))?;
        if args.json {
            println!("{}", serde_json::to_string_pretty(&report)?);
        } else {
            print!("{}", report.to_text(args.dry_run));
        }
        return Ok(report.shortfall()?);
    }
    let clock: SharedClock = Arc::new(SystemClock);
    let timeout = Duration::from_secs_f64(args.timeout_s.max(1.0));
    let report = align_phases_on(socket, args.tolerance_ms, args.max_restarts, timeout, &clock)?;
    if args.json {
        println!("{}", serde_json::to_string_pretty(&report)?);
    } else {
        print!("{}", report.to_text());
    }
    if !report.aligned {
        bail!(
            "could not align {} within {} ms (tries or time exhausted)",
            report.gave_up.join(", "),
            report.tolerance_ms
        );
    }
    Ok(())
}
