//! How gaitd runs frameset assembly: the settings from the rig
//! configuration, and the tap factory that starts a
//! [`FramesetAssembler`] publishing on `<prefix>/frameset` for every run.

use super::assemble::AssemblerConfig;
use super::frameset::Frameset;
use super::publish::{RecordPublisher, RecordSizing, frameset_service};
use super::tap::{FramesetAssembler, FramesetSink, SyncSettings};
use crate::clock::SharedClock;
use crate::config::RigConfig;
use crate::daemon::tap::FrameTap;
use crate::daemon::{DaemonError, TapFactory};
use std::path::PathBuf;
use std::sync::Arc;

/// The assembler settings of a rig: ticks at the first camera's rate.
pub fn assembler_config(cfg: &RigConfig) -> AssemblerConfig {
    let period = cfg.cameras.first().map_or(16_666_667, |c| c.mode.period_ns());
    let mut a = AssemblerConfig::for_period(cfg.cameras.len(), period);
    a.tolerance_ns = ((period as f64 * cfg.sync.tolerance_fraction) as u64).max(1);
    a.max_delay_ns = (cfg.sync.max_delay_ms * 1e6) as u64;
    a.phase_warn_ns = (cfg.sync.phase_tolerance_ms * 1e6) as u64;
    a
}

/// Everything the `sync` thread needs from a rig configuration.
pub fn sync_settings(cfg: &RigConfig) -> SyncSettings {
    SyncSettings {
        assembler: assembler_config(cfg),
        offsets: cfg.sync.offsets(cfg),
        dejitter_periods_ns: if cfg.sync.dejitter {
            cfg.cameras.iter().map(|c| c.mode.period_ns()).collect()
        } else {
            Vec::new()
        },
    }
}

/// The tap factory gaitd registers: each run gets a frameset assembler.
/// The offsets are re-read from the rig file at every start, so that the
/// offsets `gaitctl sync` wrote apply from the next run on (when the file no
/// longer loads or its cameras changed, the daemon's configuration is used).
pub fn frameset_tap_factory(prefix: String, config_path: PathBuf, clock: SharedClock) -> TapFactory {
    Box::new(move |_opts, running: &RigConfig| {
        let cfg = match crate::config::load(&config_path) {
            Ok(c) if c.cameras.iter().map(|c| &c.id).eq(running.cameras.iter().map(|c| &c.id)) => c,
            Ok(_) => {
                tracing::warn!(config = %config_path.display(), "the rig file's cameras changed since gaitd started; using the running configuration for sync");
                running.clone()
            }
            Err(e) => {
                tracing::warn!("using the running configuration for sync: {e}");
                running.clone()
            }
        };
        let settings = sync_settings(&cfg);
        let service = frameset_service(&prefix);
        let sizing = RecordSizing { max_subscribers: cfg.publish.max_subscribers.max(2), subscriber_buffer: 256 };
        let sink = Box::new(move || {
            RecordPublisher::<Frameset>::new("gaitd-sync", &service, sizing)
                .map(|p| Box::new(p) as Box<dyn FramesetSink>)
        });
        let tap = FramesetAssembler::start(settings, clock.clone(), sink)
            .map_err(|e| DaemonError::Tap { what: "frameset assembly".into(), message: e.to_string() })?;
        Ok(vec![Arc::new(tap) as Arc<dyn FrameTap>])
    })
}

/// Opens the trigger box named by `[sync] trigger` (relative to the rig
/// file), publishing its input edges on `<prefix>/trigger` and keeping the
/// last ones for recording. `Ok(None)` when none is configured. A box that
/// is configured but absent or silent is an error naming its file and tty;
/// gaitd logs it and captures without it.
pub fn open_trigger(
    cfg: &RigConfig,
    config_path: &std::path::Path,
    prefix: &str,
    clock: SharedClock,
) -> Result<Option<super::trigger::TriggerBox>, super::SyncError> {
    let Some(rel) = &cfg.sync.trigger else { return Ok(None) };
    let path = config_path.parent().map_or_else(|| rel.clone(), |d| d.join(rel));
    let tcfg = crate::config::trigger::load(&path)
        .map_err(|e| super::SyncError::Serial { message: format!("trigger configuration: {e}"), path: path.clone() })?;
    let service = super::publish::trigger_service(prefix);
    let sizing = RecordSizing { max_subscribers: cfg.publish.max_subscribers.max(2), subscriber_buffer: 256 };
    let sink: super::trigger::TriggerSinkFactory = Box::new(move || {
        RecordPublisher::<super::trigger::TriggerEvent>::new("gaitd-trigger", &service, sizing)
            .map(|p| Box::new(p) as Box<dyn super::trigger::TriggerSink>)
    });
    let mapping = clock.realtime_mapping();
    let tb = super::trigger::TriggerBox::open(tcfg.settings(), clock, mapping, sink)?;
    tracing::info!(device = %tcfg.trigger.device.display(), name = %tb.name, "trigger box ready");
    Ok(Some(tb))
}
