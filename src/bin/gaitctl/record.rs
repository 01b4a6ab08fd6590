//! `gaitctl inspect`, `gaitctl recover` and `gaitctl replay`: working with recordings.

use anyhow::{Context, Result, bail};
use clap::Args;
use gaitrig::clock::{SharedClock, SystemClock};
use gaitrig::config;
use gaitrig::publish::ServiceSizing;
use gaitrig::record::{inspect, publish, recover};
use gaitrig::source::replay::{Pace, ReplayFile, ReplayOptions};
use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::AtomicBool;

/// `gaitctl inspect FILE [--json]`.
#[derive(Debug, Args)]
pub struct InspectArgs {
    /// The recording.
    pub file: PathBuf,
    /// Print JSON.
    #[arg(long)]
    pub json: bool,
}

/// `gaitctl recover FILE [--output OUT]`.
#[derive(Debug, Args)]
pub struct RecoverArgs {
    /// The damaged or truncated recording.
    pub file: PathBuf,
    /// Write the recovered file here instead of replacing FILE.
    #[arg(long, short)]
    pub output: Option<PathBuf>,
}

/// `gaitctl replay FILE [--speed X | --max-speed] [--loop]`.
#[derive(Debug, Args)]
pub struct ReplayArgs {
    /// The recording.
    pub file: PathBuf,
    /// Speed factor (1 = as recorded).
    #[arg(long, conflicts_with = "max_speed")]
    pub speed: Option<f64>,
    /// As fast as possible.
    #[arg(long)]
    pub max_speed: bool,
    /// Start again at the end (until interrupted).
    #[arg(long = "loop")]
    pub looping: bool,
    /// Do not check chunk CRCs before publishing (faster; flipped bytes go unnoticed).
    #[arg(long)]
    pub no_verify: bool,
    /// iceoryx2 service prefix (default: the config's `publish.service_prefix`).
    #[arg(long)]
    pub service_prefix: Option<String>,
    /// Print the report as JSON.
    #[arg(long)]
    pub json: bool,
}

/// Runs `inspect`.
pub fn inspect(a: InspectArgs) -> Result<()> {
    let i = inspect::inspect(&a.file)?;
    if a.json {
        println!("{}", serde_json::to_string_pretty(&i)?);
    } else {
        print!("{}", i.to_text());
    }
    Ok(())
}

/// Runs `recover`.
pub fn recover(a: RecoverArgs) -> Result<()> {
    let r = recover::recover(&a.file, a.output.as_deref())?;
    let how = match &r.input_end {
        gaitrig::record::reader::End::Complete => "the input was complete".to_string(),
        gaitrig::record::reader::End::Truncated { good_len, reason } => {
            format!("the input was truncated ({reason}; {good_len} good bytes)")
        }
    };
    println!(
        "recovered {} messages ({} from a half-written chunk) into a complete, indexed file of {} bytes; {how}: {}",
        r.messages,
        r.salvaged,
        r.output_bytes,
        r.output.display()
    );
    Ok(())
}

/// Runs `replay`.
pub fn replay(a: ReplayArgs, config_path: &std::path::Path) -> Result<()> {
    let pace = match (a.max_speed, a.speed) {
        (true, _) => Pace::Max,
        (false, Some(s)) if !(s.is_finite() && s > 0.0) => {
            bail!("--speed must be a positive number, not {s}")
        }
        (false, Some(s)) => Pace::Speed(s),
        (false, None) => Pace::Speed(1.0),
    };
    let (prefix, sizing) = match config::load(config_path) {
        Ok(c) => (c.publish.service_prefix.clone(), ServiceSizing::from_config(&c.publish)),
        Err(_) => {
            let p = config::PublishSection::default();
            (p.service_prefix.clone(), ServiceSizing::from_config(&p))
        }
    };
    let prefix = a.service_prefix.unwrap_or(prefix);
    let clock: SharedClock = Arc::new(SystemClock);
    let file = ReplayFile::open(&a.file, ReplayOptions { pace, looping: a.looping, verify: !a.no_verify }, clock)?;
    let cams = file.camera_ids();
    if cams.is_empty() {
        bail!("the recording has no camera frames: {}", a.file.display());
    }
    eprintln!("replaying {} cameras ({}) on {prefix}/cam/<id>/mjpeg", cams.len(), cams.join(", "));
    let report = publish::publish_recording(&file, &prefix, sizing, &AtomicBool::new(false))
        .with_context(|| format!("replay of {}", a.file.display()))?;
    if a.json {
        println!("{}", serde_json::to_string_pretty(&report)?);
    } else {
        println!(
            "replayed {} frames ({:.1} MB, {} not published) in {:.3} s: {:.1} frames/s, {:.1} MB/s",
            report.frames,
            report.bytes as f64 / 1e6,
            report.dropped,
            report.elapsed_ns as f64 / 1e9,
            report.fps(),
            report.mb_per_s()
        );
    }
    Ok(())
}
