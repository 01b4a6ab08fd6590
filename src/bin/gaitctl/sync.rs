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

use anyhow::{Context, Result, bail};
use gaitrig::control::{Request, ResponseBody, client};
use gaitrig::daemon::Status;
use gaitrig::sync::align::{AlignStep, PhaseAligner};
use gaitrig::sync::stats::SyncStatus;
use std::path::Path;
use std::time::{Duration, Instant};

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

/// `gaitctl sync` in flash mode.
fn flash(socket: &Path, args: &SyncArgs) -> Result<()> {
    let req = Request::SyncFlash { count: args.count, dry_run: args.dry_run };
    let report = match client::request(socket, &req, Duration::from_secs(600))?.body {
        ResponseBody::FlashSync { report } => *report,
        ResponseBody::Error { message } => bail!("{message}"),
        _ => bail!("unexpected answer to the sync request"),
    };
    let failed: Vec<&str> =
        report.cameras.iter().filter(|c| c.offset_ms.is_none()).map(|c| c.camera.as_str()).collect();
    if args.json {
        println!("{}", serde_json::to_string_pretty(&report)?);
    } else {
        println!(
            "{} flashes fired; trigger box clock {}",
            report.flashes.len(),
            report.box_drift_ppm.map_or("not fitted".into(), |d| format!("{d:+.1} ppm off the rig clock"))
        );
        println!(
            "{:<10} {:>12} {:>12} {:>8} {:>10} {:>10}",
            "camera", "offset ms", "before ms", "flashes", "spread ms", "jitter ms"
        );
        for c in &report.cameras {
            let used = c.flash_offsets_ms.iter().flatten().count();
            println!(
                "{:<10} {:>12} {:>12.3} {:>8} {:>10.3} {:>10}",
                c.camera,
                c.offset_ms.map_or("-".into(), |o| format!("{o:.3}")),
                c.previous_ms,
                format!("{used}/{}", c.flash_offsets_ms.len()),
                c.spread_ms,
                c.jitter_ms.map_or("-".into(), |j| format!("{j:.3}"))
            );
            if let Some(e) = &c.error {
                println!("           ! {e}");
            }
        }
        match (&report.written, report.applied) {
            (Some(p), true) => println!("offsets written to {} and applied", p.display()),
            (Some(p), false) => println!("offsets written to {}", p.display()),
            (None, _) if args.dry_run => println!("dry run: nothing written"),
            (None, _) => println!("nothing written"),
        }
    }
    if let Some(e) = &report.write_error {
        bail!("the offsets apply to this capture run only; the rig file is unchanged: {e}");
    }
    if !failed.is_empty() {
        bail!("no offset measured for {} (their offsets are unchanged)", failed.join(", "));
    }
    Ok(())
}

fn status(socket: &Path) -> Result<Status> {
    match client::request(socket, &Request::Status, Duration::from_secs(30))?.body {
        ResponseBody::Status { status } => Ok(*status),
        ResponseBody::Error { message } => bail!("{message}"),
        _ => bail!("unexpected answer to a status request"),
    }
}

fn sync_status(s: &Status) -> Result<SyncStatus> {
    let v = s.taps.get("sync").context("the daemon runs no frameset assembly (is it capturing?)")?;
    serde_json::from_value(v.clone()).context("cannot read the daemon's sync status")
}

/// Runs `gaitctl sync`.
pub fn run(socket: &Path, args: SyncArgs) -> Result<()> {
    if !args.align_phase {
        return flash(socket, &args);
    }
    let st = status(socket)?;
    if !st.capturing {
        bail!("the daemon is not capturing; run `gaitctl start` first");
    }
    let cfg =
        gaitrig::config::load(&st.config).with_context(|| "cannot read the daemon's rig configuration".to_string())?;
    let tol_ms = args.tolerance_ms.unwrap_or(cfg.sync.phase_tolerance_ms);
    if !(tol_ms > 0.0 && tol_ms.is_finite()) {
        bail!("--tolerance-ms must be positive, got {tol_ms}");
    }
    let ids: Vec<String> = st.cameras.iter().map(|c| c.id.clone()).collect();
    let mut aligner = PhaseAligner::new(ids.len(), (tol_ms * 1e6) as u64, args.max_restarts);
    let mut expect_restarts: Vec<u64> = sync_status(&st)?.cameras.iter().map(|c| c.restarts).collect();
    expect_restarts.resize(ids.len(), 0);
    let deadline = Instant::now() + Duration::from_secs_f64(args.timeout_s.max(1.0));
    let outcome = loop {
        if Instant::now() > deadline {
            break AlignStep::GaveUp((0..ids.len()).collect());
        }
        std::thread::sleep(Duration::from_millis(300));
        let s = sync_status(&status(socket)?)?;
        let phases: Vec<Option<i64>> = (0..ids.len())
            .map(|i| {
                s.cameras.get(i).and_then(|c| {
                    let fresh = c.restarts >= expect_restarts[i] && c.phase_samples >= 12;
                    fresh.then(|| c.phase_us.map(|p| (p * 1e3) as i64)).flatten()
                })
            })
            .collect();
        match aligner.step(&phases) {
            AlignStep::Restart(list) => {
                for i in list {
                    let r = client::request(
                        socket,
                        &Request::RestartCamera { camera: ids[i].clone() },
                        Duration::from_secs(30),
                    )?;
                    if let ResponseBody::Error { message } = r.body {
                        bail!("cannot restart camera {}: {message}", ids[i]);
                    }
                    expect_restarts[i] += 1;
                }
            }
            AlignStep::Wait => {}
            done => break done,
        }
    };
    let last = sync_status(&status(socket)?)?;
    let per_camera: Vec<serde_json::Value> = ids
        .iter()
        .enumerate()
        .map(|(i, id)| {
            serde_json::json!({
                "camera": id,
                "restarts": aligner.restarts()[i],
                "phase_us": last.cameras.get(i).and_then(|c| c.phase_us),
            })
        })
        .collect();
    let aligned = outcome == AlignStep::Done;
    if args.json {
        let v = serde_json::json!({
            "aligned": aligned,
            "tolerance_ms": tol_ms,
            "restarts": aligner.total_restarts(),
            "cameras": per_camera,
        });
        println!("{}", serde_json::to_string_pretty(&v)?);
    } else {
        for c in &per_camera {
            println!(
                "{:<10} restarts {:>3}  phase {}",
                c["camera"].as_str().unwrap_or("?"),
                c["restarts"],
                c["phase_us"].as_f64().map_or("-".to_string(), |p| format!("{:+.3} ms", p / 1e3))
            );
        }
        println!(
            "{} after {} restarts (tolerance {tol_ms} ms)",
            if aligned { "every camera is on the rig tick" } else { "NOT aligned" },
            aligner.total_restarts()
        );
    }
    match outcome {
        AlignStep::Done => Ok(()),
        AlignStep::GaveUp(list) => {
            let names: Vec<&str> = list.iter().map(|&i| ids[i].as_str()).collect();
            bail!("could not align {} within {tol_ms} ms (tries or time exhausted)", names.join(", "))
        }
        _ => bail!("phase alignment stopped unexpectedly"),
    }
}

/// The sync tap's status for people.
pub fn render_status(v: &serde_json::Value) -> String {
    use std::fmt::Write;
    let Ok(s) = serde_json::from_value::<SyncStatus>(v.clone()) else {
        return format!("sync: {v}\n");
    };
    let mut out = String::new();
    let _ = writeln!(
        out,
        "framesets {} ({} complete, completeness {:.3}); skew |exposure - tick| p50 {:.3} p99 {:.3} max {:.3} ms; spread p50 {:.3} p99 {:.3} max {:.3} ms",
        s.framesets,
        s.complete,
        s.completeness,
        s.skew.p50_us / 1e3,
        s.skew.p99_us / 1e3,
        s.skew.max_us / 1e3,
        s.spread.p50_us / 1e3,
        s.spread.p99_us / 1e3,
        s.spread.max_us / 1e3
    );
    for (i, c) in s.cameras.iter().enumerate() {
        let _ = writeln!(
            out,
            "  camera {i}: present {} missing {} late {} unmatched {} phase {}",
            c.present,
            c.missing,
            c.late,
            c.unmatched,
            c.phase_us.map_or("-".into(), |p| format!("{:+.3} ms", p / 1e3))
        );
    }
    for w in &s.warnings {
        let _ = writeln!(out, "  ! {w}");
    }
    if s.tap_dropped > 0 {
        let _ = writeln!(out, "  ! {} frame headers dropped by the sync queue", s.tap_dropped);
    }
    out
}
