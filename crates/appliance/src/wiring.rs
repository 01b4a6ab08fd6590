//! How gaitd runs frameset assembly: the settings from the rig
//! configuration, and the tap factory that starts a
//! [`FramesetAssembler`] publishing on `<prefix>/frameset` for every run.
//!
//! [`run_tap_factory`] is what gaitd registers: per run, the recorder (when
//! recording), frameset assembly (its framesets also recorded, on
//! `/frameset`), the trigger box's edges and flashes recorded on `/trigger`,
//! and the [`FlashCollector`] of `gaitctl sync`. [`simulated_trigger`] and
//! [`open_trigger_on`] set up the trigger box, simulated on a pty for a
//! synthetic rig with `[synthetic] simulate_trigger = true`.

use gaitrig_capture::sync::flashsync::FlashCollector;
use gaitrig_capture::sync::publish::{RecordPublisher, RecordSizing, frameset_service};
use gaitrig_capture::sync::simbox::{SimBoxParams, SimulatedTriggerBox};
use gaitrig_capture::sync::tap::{FramesetAssembler, sync_settings};
use gaitrig_capture::sync::trigger::{FlashReport, TriggerBox, TriggerEvent, TriggerObserver};
use gaitrig_core::clock::SharedClock;
use gaitrig_core::config::RigConfig;
use gaitrig_core::config::trigger::FlashSection;
use gaitrig_core::flash::FlashLed;
use gaitrig_core::frameset::Frameset;
use gaitrig_core::tap::FramesetSink;
use gaitrig_core::tap::status::TriggerBoxStatus;
use gaitrig_core::tap::{FrameTap, TapStatus};
use gaitrig_core::tap::{TapError, TapFactory};
use gaitrig_record::recorder::{Recorder, RecordingFramesetSink};
use gaitrig_record::schema::{SIDE_VERSION, TriggerRecord};
use std::path::{Path, PathBuf};
use std::sync::{Arc, Weak};

/// The tap factory gaitd registers: each run gets a frameset assembler.
/// The offsets are re-read from the rig file at every start, so that the
/// offsets `gaitctl sync` wrote apply from the next run on (when the file no
/// longer loads or its cameras changed, the daemon's configuration is used).
pub fn frameset_tap_factory(prefix: String, config_path: PathBuf, clock: SharedClock) -> TapFactory {
    let f = frameset_tap_factory_with(prefix, config_path, clock);
    Box::new(move |_opts, running: &RigConfig| f(running, None))
}

/// The trigger box's configuration file named by `[sync] trigger`
/// (relative to the rig file), if any.
pub fn trigger_config_path(cfg: &RigConfig, config_path: &Path) -> Option<PathBuf> {
    let rel = cfg.sync.trigger.as_ref()?;
    Some(config_path.parent().map_or_else(|| rel.clone(), |d| d.join(rel)))
}

fn load_trigger_config(
    cfg: &RigConfig,
    config_path: &Path,
) -> Result<Option<gaitrig_core::config::trigger::TriggerConfig>, gaitrig_capture::sync::SyncError> {
    let Some(path) = trigger_config_path(cfg, config_path) else { return Ok(None) };
    Ok(Some(gaitrig_core::config::trigger::load(&path)?))
}

/// The `[flash]` section of the rig's trigger box (its defaults without one).
pub fn flash_section(cfg: &RigConfig, config_path: &Path) -> Result<FlashSection, gaitrig_capture::sync::SyncError> {
    Ok(load_trigger_config(cfg, config_path)?.map(|t| t.flash).unwrap_or_default())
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
) -> Result<Option<gaitrig_capture::sync::trigger::TriggerBox>, gaitrig_capture::sync::SyncError> {
    open_trigger_on(cfg, config_path, prefix, clock, None)
}

/// [`open_trigger`], on `device` when given (the simulated box's pty) in
/// place of the configured tty; with a device, a box opens even when the
/// rig names no trigger configuration (defaults then).
pub fn open_trigger_on(
    cfg: &RigConfig,
    config_path: &std::path::Path,
    prefix: &str,
    clock: SharedClock,
    device: Option<&Path>,
) -> Result<Option<gaitrig_capture::sync::trigger::TriggerBox>, gaitrig_capture::sync::SyncError> {
    let tcfg = load_trigger_config(cfg, config_path)?;
    let settings = match (&tcfg, device) {
        (_, Some(d)) => {
            let mut s =
                tcfg.as_ref().map_or_else(|| gaitrig_capture::sync::trigger::TriggerSettings::new(d), |t| t.settings());
            s.device = d.to_path_buf();
            s
        }
        (Some(t), None) => t.settings(),
        (None, None) => return Ok(None),
    };
    let service = gaitrig_capture::sync::publish::trigger_service(prefix);
    let sizing = RecordSizing { max_subscribers: cfg.publish.max_subscribers.max(2), subscriber_buffer: 256 };
    let sink: gaitrig_capture::sync::trigger::TriggerSinkFactory = Box::new(move || {
        RecordPublisher::<gaitrig_capture::sync::trigger::TriggerEvent>::new("gaitd-trigger", &service, sizing)
            .map(|p| Box::new(p) as Box<dyn gaitrig_capture::sync::trigger::TriggerSink>)
    });
    let mapping = clock.realtime_mapping();
    let device = settings.device.clone();
    let tb = gaitrig_capture::sync::trigger::TriggerBox::open(settings, clock, mapping, sink)?;
    tracing::info!(device = %device.display(), name = %tb.name, "trigger box ready");
    Ok(Some(tb))
}

/// The simulated trigger box of a synthetic rig and the LED its cameras see.
#[derive(Debug)]
pub struct SyntheticTrigger {
    /// The device on its pty.
    pub device: SimulatedTriggerBox,
    /// Its LED.
    pub led: Arc<FlashLed>,
    /// The flash and sensor settings the cameras render with.
    pub flash: FlashSection,
}

/// Starts the simulated trigger box when the rig is synthetic and sets
/// `[synthetic] simulate_trigger`; `Ok(None)` otherwise.
pub fn simulated_trigger(
    cfg: &RigConfig,
    config_path: &Path,
    clock: SharedClock,
) -> Result<Option<SyntheticTrigger>, gaitrig_capture::sync::SyncError> {
    if cfg.rig.source != gaitrig_core::config::SourceKind::Synthetic || !cfg.synthetic.simulate_trigger {
        return Ok(None);
    }
    let flash = flash_section(cfg, config_path)?;
    let led = Arc::new(FlashLed::default());
    let params =
        SimBoxParams { edge_every_ms: cfg.synthetic.trigger_edge_ms, seed: cfg.synthetic.seed, ..Default::default() };
    let device = SimulatedTriggerBox::start(clock, led.clone(), params)?;
    Ok(Some(SyntheticTrigger { device, led, flash }))
}

/// Records the trigger box's edges and flashes on `/trigger` of a run's
/// recording (a weak handle: it ends with the run's recorder).
#[derive(Debug)]
pub struct RecordingTriggerObserver {
    recorder: Weak<Recorder>,
    names: Vec<String>,
}

impl RecordingTriggerObserver {
    /// Records into `recorder`; `names` are the input names by index (`input<n>` beyond).
    pub fn new(recorder: &Arc<Recorder>, names: Vec<String>) -> RecordingTriggerObserver {
        RecordingTriggerObserver { recorder: Arc::downgrade(recorder), names }
    }
}

impl TriggerObserver for RecordingTriggerObserver {
    fn edge(&self, ev: &TriggerEvent) {
        if let Some(r) = self.recorder.upgrade() {
            let source = self.names.get(ev.input as usize).cloned().unwrap_or_else(|| format!("input{}", ev.input));
            r.record_trigger(&TriggerRecord {
                version: SIDE_VERSION,
                t_ns: ev.rig_mono_ns,
                source,
                kind: if ev.rising != 0 { "rising" } else { "falling" }.into(),
                value: None,
            });
        }
    }

    fn flash(&self, f: &FlashReport, duration_us: u32) {
        if let Some(r) = self.recorder.upgrade() {
            r.record_trigger(&TriggerRecord {
                version: SIDE_VERSION,
                t_ns: f.rig.0,
                source: "sync_flash".into(),
                kind: "flash".into(),
                value: Some(duration_us as f64 / 1e3),
            });
        }
    }
}

/// The input names of a rig's trigger box, by index.
pub fn input_names(cfg: &RigConfig, config_path: &Path) -> Vec<String> {
    let t = load_trigger_config(cfg, config_path).ok().flatten();
    (0..gaitrig_capture::sync::trigger::MAX_INPUTS)
        .map(|i| t.as_ref().map_or_else(|| format!("input{i}"), |t| t.input_name(i)))
        .collect()
}

/// Shows the trigger box in `gaitctl status` (as the `trigger` entry of
/// the taps); it takes no frames.
#[derive(Debug)]
struct TriggerStatus(Arc<TriggerBox>);

impl FrameTap for TriggerStatus {
    fn name(&self) -> &str {
        "trigger"
    }

    fn frame(&self, _header: &gaitrig_core::frame::FrameHeader, _payload: &[u8]) {}

    fn status(&self) -> Option<TapStatus> {
        let (drift, residual) = self.0.clock_fit();
        Some(TapStatus::TriggerBox(TriggerBoxStatus {
            name: self.0.name.clone(),
            device: self.0.device().to_path_buf(),
            clock_drift_ppm: drift,
            clock_residual_us: residual.map(|r| r / 1e3),
            edges: self.0.events_total(),
            protocol_errors: self.0.protocol_errors(),
            unmapped_edges: self.0.unmapped_edges(),
        }))
    }
}

/// What gaitd's per-run taps need.
#[derive(Debug, Clone)]
pub struct RunTaps {
    /// iceoryx2 service prefix.
    pub prefix: String,
    /// The rig file (offsets are re-read from it at every start).
    pub config_path: PathBuf,
    /// The clock.
    pub clock: SharedClock,
    /// The trigger box, if open.
    pub trigger: Option<Arc<TriggerBox>>,
    /// Its input names.
    pub input_names: Vec<String>,
    /// The flash sync collector (the same for every run).
    pub collector: Arc<FlashCollector>,
    /// The camera calibration file; when it exists, a recording starts with
    /// each calibrated camera's `foxglove.CameraCalibration`.
    pub calibration: Option<PathBuf>,
}

/// Records each camera of the calibration file (when it exists) that belongs
/// to the running rig; returns how many. A calibration that cannot be read is
/// the undistortion's to report; the recording goes on without it.
fn record_calibration(rec: &Recorder, path: &std::path::Path, running: &RigConfig, clock: &SharedClock) -> usize {
    let Ok(cal) = gaitrig_core::calibration::load(path) else {
        return 0;
    };
    let now = clock.now();
    let realtime = clock.realtime_mapping();
    let mut n = 0;
    for c in cal.cameras.iter().filter(|c| running.cameras.iter().any(|r| r.id == c.id)) {
        let k = [c.fx, 0.0, c.cx, 0.0, c.fy, c.cy, 0.0, 0.0, 1.0];
        let d = [c.k1, c.k2, c.p1, c.p2, c.k3];
        let time_ns = (now.0 as i64).saturating_add(realtime.offset_ns);
        let msg = gaitrig_record::proto::camera_calibration(&k, &d, c.image_width, c.image_height, &c.id, time_ns);
        n += usize::from(rec.record_calibration(now, &msg));
    }
    n
}

/// The tap factory gaitd registers: per run, the recorder (with `record`),
/// frameset assembly (framesets published, and recorded when recording),
/// trigger events recorded, and the flash collector.
pub fn run_tap_factory(run: RunTaps) -> TapFactory {
    let frameset_factory = frameset_tap_factory_with(run.prefix.clone(), run.config_path.clone(), run.clock.clone());
    Box::new(move |opts, running: &RigConfig| {
        let rec = gaitrig_record::recorder::start_for_run(opts, running, &run.clock)?;
        let mut taps: Vec<Arc<dyn FrameTap>> = Vec::new();
        if let Some(r) = &rec {
            if let Some(path) = &run.calibration {
                let n = record_calibration(r, path, running, &run.clock);
                tracing::info!(cameras = n, path = %path.display(), "calibration recorded");
            }
            taps.push(r.clone() as Arc<dyn FrameTap>);
        }
        taps.extend(frameset_factory(running, rec.clone())?);
        if let Some(tb) = &run.trigger {
            tb.set_observer(rec.as_ref().map(|r| {
                Arc::new(RecordingTriggerObserver::new(r, run.input_names.clone())) as Arc<dyn TriggerObserver>
            }));
        }
        taps.push(run.collector.clone() as Arc<dyn FrameTap>);
        if let Some(tb) = &run.trigger {
            taps.push(Arc::new(TriggerStatus(tb.clone())) as Arc<dyn FrameTap>);
        }
        Ok(taps)
    })
}

type FramesetFactory =
    Box<dyn Fn(&RigConfig, Option<Arc<Recorder>>) -> Result<Vec<Arc<dyn FrameTap>>, TapError> + Send>;

fn frameset_tap_factory_with(prefix: String, config_path: PathBuf, clock: SharedClock) -> FramesetFactory {
    Box::new(move |running: &RigConfig, rec: Option<Arc<Recorder>>| {
        let cfg = match gaitrig_core::config::load(&config_path) {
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
        let ids: Vec<String> = cfg.cameras.iter().map(|c| c.id.clone()).collect();
        let sink = Box::new(move || -> Result<Box<dyn FramesetSink>, gaitrig_capture::sync::SyncError> {
            let publisher = RecordPublisher::<Frameset>::new("gaitd-sync", &service, sizing)
                .map(|p| Box::new(p) as Box<dyn FramesetSink>)?;
            Ok(match rec {
                Some(r) => Box::new(RecordingFramesetSink::new(r, ids, Some(publisher))) as Box<dyn FramesetSink>,
                None => publisher,
            })
        });
        let tap = FramesetAssembler::start(settings, clock.clone(), sink)
            .map_err(|e| TapError::new("frameset assembly", e))?;
        Ok(vec![Arc::new(tap) as Arc<dyn FrameTap>])
    })
}
