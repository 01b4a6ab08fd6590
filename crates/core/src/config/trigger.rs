//! The trigger box configuration (`firmware-config/trigger.toml`): serial
//! settings, the sync flash, and the names of the trigger inputs. Format
//! version 1; unknown keys are errors. The line protocol itself is
//! documented in that file and in the capture layer's trigger module.
//!
//! ```
//! let text = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/../../firmware-config/trigger.toml")).unwrap();
//! let cfg = gaitrig_core::config::trigger::parse(&text, std::path::Path::new("trigger.toml")).unwrap();
//! assert_eq!(cfg.trigger.baud, 115200);
//! let bad = text.replace("baud = 115200", "baud = 1234");
//! let err = gaitrig_core::config::trigger::parse(&bad, std::path::Path::new("trigger.toml")).unwrap_err();
//! assert!(err.to_string().starts_with("trigger.baud:"), "{err}");
//! assert!(err.to_string().contains("(line "), "{err}");
//! ```

use super::ConfigError;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};
use std::time::Duration;

/// The protocol version this build speaks.
pub const PROTOCOL_VERSION: u32 = 1;
/// Longest line either side sends, bytes (without the newline).
pub const MAX_LINE: usize = 120;
/// Baud rates the serial setup supports.
pub const SUPPORTED_BAUDS: [u32; 8] = [9600, 19200, 38400, 57600, 115_200, 230_400, 460_800, 921_600];
/// Inputs the box has.
pub const MAX_INPUTS: u16 = 16;

/// Serial settings of the box.
#[derive(Debug, Clone, PartialEq)]
pub struct TriggerSettings {
    /// The tty.
    pub device: PathBuf,
    /// Baud rate.
    pub baud: u32,
    /// Ping interval.
    pub ping_interval: Duration,
    /// Pings kept for the clock fit.
    pub pings_kept: usize,
    /// How long to wait for an answer.
    pub reply_timeout: Duration,
}

impl TriggerSettings {
    /// Defaults for a box on `device`.
    pub fn new(device: &Path) -> TriggerSettings {
        TriggerSettings {
            device: device.to_path_buf(),
            baud: 115_200,
            ping_interval: Duration::from_millis(200),
            pings_kept: 512,
            reply_timeout: Duration::from_millis(500),
        }
    }
}

/// The trigger configuration format version this build reads.
pub const TRIGGER_CONFIG_VERSION: u32 = 1;

/// The whole file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TriggerConfig {
    /// Format version.
    pub version: u32,
    /// The line protocol the box must speak.
    pub protocol: ProtocolSection,
    /// Serial settings.
    pub trigger: TriggerSection,
    /// The sync flash.
    #[serde(default)]
    pub flash: FlashSection,
    /// Named inputs.
    #[serde(default, rename = "input")]
    pub inputs: Vec<InputConfig>,
}

/// `[protocol]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ProtocolSection {
    /// Protocol version.
    pub version: u32,
    /// Longest line, bytes.
    #[serde(default = "default_max_line")]
    pub max_line_bytes: usize,
}

fn default_max_line() -> usize {
    MAX_LINE
}

/// `[trigger]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TriggerSection {
    /// The tty.
    pub device: PathBuf,
    /// Baud rate.
    #[serde(default = "default_baud")]
    pub baud: u32,
    /// Ping interval, ms.
    #[serde(default = "default_ping")]
    pub ping_interval_ms: u64,
    /// Reply timeout, ms.
    #[serde(default = "default_reply")]
    pub reply_timeout_ms: u64,
}

fn default_baud() -> u32 {
    115_200
}
fn default_ping() -> u64 {
    200
}
fn default_reply() -> u64 {
    500
}

/// `[flash]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FlashSection {
    /// LED on time, ms.
    #[serde(default = "default_duration")]
    pub duration_ms: f64,
    /// Flashes per sync.
    #[serde(default = "default_count")]
    pub count: u32,
    /// Time between flashes, ms.
    #[serde(default = "default_interval")]
    pub interval_ms: f64,
    /// Exposure time of cameras that do not set one, ms.
    #[serde(default = "default_exposure")]
    pub exposure_ms: f64,
    /// Rolling-shutter readout as a fraction of the frame period.
    #[serde(default = "default_readout")]
    pub readout_fraction: f64,
    /// Image region `[x0, y0, x1, y1]` (fractions) where the LED shows.
    #[serde(default = "default_region")]
    pub region: [f64; 4],
}

fn default_duration() -> f64 {
    60.0
}
fn default_count() -> u32 {
    6
}
fn default_interval() -> f64 {
    737.0
}
fn default_exposure() -> f64 {
    8.0
}
fn default_readout() -> f64 {
    0.9
}
fn default_region() -> [f64; 4] {
    [0.0, 0.0, 1.0, 1.0]
}

impl Default for FlashSection {
    fn default() -> Self {
        FlashSection {
            duration_ms: default_duration(),
            count: default_count(),
            interval_ms: default_interval(),
            exposure_ms: default_exposure(),
            readout_fraction: default_readout(),
            region: default_region(),
        }
    }
}

/// `[[input]]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct InputConfig {
    /// Input number on the box.
    pub index: u16,
    /// What is connected.
    pub name: String,
}

/// Reads and validates a trigger configuration file.
pub fn load(path: &Path) -> Result<TriggerConfig, ConfigError> {
    let text =
        std::fs::read_to_string(path).map_err(|source| ConfigError::Read { source, path: path.to_path_buf() })?;
    parse(&text, path)
}

/// The 1-based line of a dotted key (`flash.count`, `input[1].name`).
fn line_of(text: &str, field: &str) -> Option<usize> {
    let doc: toml_edit::Document<&str> = toml_edit::Document::parse(text).ok()?;
    let mut item = doc.as_item();
    let mut span = None;
    for part in field.split('.') {
        let (key, index) = match part.split_once('[') {
            Some((k, rest)) => (k, rest.trim_end_matches(']').parse::<usize>().ok()),
            None => (part, None),
        };
        if let Some((k, _)) = item.as_table_like().and_then(|t| t.get_key_value(key)) {
            span = k.span().or(span);
        }
        item = item.get(key)?;
        span = item.span().or(span);
        if let Some(i) = index {
            item = item.get(i)?;
            span = item.span().or(span);
        }
    }
    span.map(|s| text[..s.start.min(text.len())].matches('\n').count() + 1)
}

/// Parses and validates trigger configuration text; `path` is only used in errors.
pub fn parse(text: &str, path: &Path) -> Result<TriggerConfig, ConfigError> {
    let cfg: TriggerConfig = toml::from_str(text).map_err(|e| super::syntax_error(e, text, path))?;
    let fail = |field: String, message: String| ConfigError::Invalid {
        line: line_of(text, &field),
        field,
        message,
        path: path.to_path_buf(),
    };
    if cfg.version != TRIGGER_CONFIG_VERSION {
        return Err(fail(
            "version".into(),
            format!("this build reads version {TRIGGER_CONFIG_VERSION}, the file is version {}", cfg.version),
        ));
    }
    if cfg.protocol.version != PROTOCOL_VERSION {
        return Err(fail(
            "protocol.version".into(),
            format!("this build speaks trigger protocol {}, got {}", PROTOCOL_VERSION, cfg.protocol.version),
        ));
    }
    if cfg.protocol.max_line_bytes != MAX_LINE {
        return Err(fail("protocol.max_line_bytes".into(), format!("protocol 1 lines are at most {} bytes", MAX_LINE)));
    }
    let t = &cfg.trigger;
    if t.device.as_os_str().is_empty() || !t.device.is_absolute() {
        return Err(fail("trigger.device".into(), format!("must be an absolute tty path, got {:?}", t.device)));
    }
    if !SUPPORTED_BAUDS.contains(&t.baud) {
        return Err(fail("trigger.baud".into(), format!("must be one of {:?}, got {}", SUPPORTED_BAUDS, t.baud)));
    }
    if !(10..=10_000).contains(&t.ping_interval_ms) {
        return Err(fail(
            "trigger.ping_interval_ms".into(),
            format!("must be 10..=10000 ms, got {}", t.ping_interval_ms),
        ));
    }
    if !(10..=10_000).contains(&t.reply_timeout_ms) {
        return Err(fail(
            "trigger.reply_timeout_ms".into(),
            format!("must be 10..=10000 ms, got {}", t.reply_timeout_ms),
        ));
    }
    let f = &cfg.flash;
    let range = |field: &str, v: f64, lo: f64, hi: f64| {
        if v.is_finite() && (lo..=hi).contains(&v) {
            Ok(())
        } else {
            Err(fail(field.into(), format!("must be between {lo} and {hi}, got {v}")))
        }
    };
    range("flash.duration_ms", f.duration_ms, 1.0, 1000.0)?;
    range("flash.interval_ms", f.interval_ms, f.duration_ms * 2.0, 10_000.0)?;
    range("flash.exposure_ms", f.exposure_ms, 0.01, 1000.0)?;
    range("flash.readout_fraction", f.readout_fraction, 0.05, 1.0)?;
    if !(1..=100).contains(&f.count) {
        return Err(fail("flash.count".into(), format!("must be 1..=100, got {}", f.count)));
    }
    let [x0, y0, x1, y1] = f.region;
    if !(f.region.iter().all(|v| (0.0..=1.0).contains(v)) && x1 > x0 && y1 > y0) {
        return Err(fail(
            "flash.region".into(),
            format!("must be [x0, y0, x1, y1] fractions with x0 < x1, y0 < y1, got {:?}", f.region),
        ));
    }
    let mut seen = std::collections::BTreeSet::new();
    for (i, inp) in cfg.inputs.iter().enumerate() {
        if inp.index >= MAX_INPUTS {
            return Err(fail(format!("input[{i}].index"), format!("must be 0..{}, got {}", MAX_INPUTS, inp.index)));
        }
        if !seen.insert(inp.index) {
            return Err(fail(format!("input[{i}].index"), format!("input {} is named twice", inp.index)));
        }
        if inp.name.trim().is_empty() {
            return Err(fail(format!("input[{i}].name"), "must not be empty".into()));
        }
    }
    Ok(cfg)
}

impl TriggerConfig {
    /// Serial settings for [`TriggerSettings`].
    pub fn settings(&self) -> TriggerSettings {
        let mut s = TriggerSettings::new(&self.trigger.device);
        s.baud = self.trigger.baud;
        s.ping_interval = std::time::Duration::from_millis(self.trigger.ping_interval_ms);
        s.reply_timeout = std::time::Duration::from_millis(self.trigger.reply_timeout_ms);
        s
    }

    /// The name of an input, or `input<n>`.
    pub fn input_name(&self, index: u16) -> String {
        self.inputs.iter().find(|i| i.index == index).map_or_else(|| format!("input{index}"), |i| i.name.clone())
    }
}

/// `[sync]` of the rig configuration: frameset assembly and the offsets
/// `gaitctl sync` measured.
///
/// ```toml
/// [sync]
/// trigger = "trigger.toml"   # the trigger box, relative to the rig file; optional
/// tolerance_fraction = 0.3333
/// max_delay_ms = 50.0
/// dejitter = true
/// phase_tolerance_ms = 1.0
/// [sync.offsets_ms]          # written by `gaitctl sync`
/// cam0 = 0.42
/// ```
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SyncSection {
    /// The trigger box configuration, relative to the rig file.
    #[serde(default)]
    pub trigger: Option<PathBuf>,
    /// Frameset tolerance as a fraction of the tick period (0 < f < 0.45).
    #[serde(default = "default_tol_frac")]
    pub tolerance_fraction: f64,
    /// How long a tick waits for late frames after its tolerance window, ms.
    #[serde(default = "default_max_delay")]
    pub max_delay_ms: f64,
    /// De-jitter timestamps with each camera's fitted frame clock.
    #[serde(default = "default_true")]
    pub dejitter: bool,
    /// `gaitctl sync --align-phase` target and the status drift warning, ms.
    #[serde(default = "default_phase_tol")]
    pub phase_tolerance_ms: f64,
    /// Per-camera timestamp latency offsets, ms, by camera id.
    #[serde(default)]
    pub offsets_ms: std::collections::BTreeMap<String, f64>,
}

fn default_tol_frac() -> f64 {
    1.0 / 3.0
}
fn default_max_delay() -> f64 {
    50.0
}
fn default_true() -> bool {
    true
}
fn default_phase_tol() -> f64 {
    1.0
}

impl Default for SyncSection {
    fn default() -> Self {
        SyncSection {
            trigger: None,
            tolerance_fraction: default_tol_frac(),
            max_delay_ms: default_max_delay(),
            dejitter: true,
            phase_tolerance_ms: default_phase_tol(),
            offsets_ms: Default::default(),
        }
    }
}

/// Validates `[sync]` against the cameras (called from the rig validation).
pub fn validate_sync(cfg: &super::RigConfig, text: &str, path: &Path) -> Result<(), ConfigError> {
    let s = &cfg.sync;
    let fail = |field: String, message: String| ConfigError::Invalid {
        line: line_of(text, &field),
        field,
        message,
        path: path.to_path_buf(),
    };
    if !(s.tolerance_fraction > 0.0 && s.tolerance_fraction < 0.45) {
        return Err(fail(
            "sync.tolerance_fraction".into(),
            format!("must be > 0 and < 0.45, got {}", s.tolerance_fraction),
        ));
    }
    if !(s.max_delay_ms.is_finite() && (0.0..=10_000.0).contains(&s.max_delay_ms)) {
        return Err(fail("sync.max_delay_ms".into(), format!("must be 0..=10000 ms, got {}", s.max_delay_ms)));
    }
    if !(s.phase_tolerance_ms.is_finite() && s.phase_tolerance_ms > 0.0 && s.phase_tolerance_ms <= 100.0) {
        return Err(fail(
            "sync.phase_tolerance_ms".into(),
            format!("must be > 0 and <= 100 ms, got {}", s.phase_tolerance_ms),
        ));
    }
    for (id, &v) in &s.offsets_ms {
        if cfg.camera(id).is_none() {
            return Err(fail(format!("sync.offsets_ms.{id}"), format!("no camera {id:?} in this rig")));
        }
        if !(v.is_finite() && v.abs() <= 100.0) {
            return Err(fail(format!("sync.offsets_ms.{id}"), format!("must be within ±100 ms, got {v}")));
        }
    }
    Ok(())
}

impl SyncSection {
    /// The offsets by rig camera index, ns.
    pub fn offsets(&self, cfg: &super::RigConfig) -> crate::clock::CameraOffsets {
        let ms: Vec<f64> = cfg.cameras.iter().map(|c| self.offsets_ms.get(&c.id).copied().unwrap_or(0.0)).collect();
        crate::clock::CameraOffsets::from_ms(&ms)
    }
}

/// Errors of writing offsets back to the rig file.
#[derive(Debug, thiserror::Error)]
pub enum OffsetWriteError {
    /// Reading or writing failed.
    #[error("cannot update the rig configuration: {source}: {path}")]
    Io {
        /// The I/O error.
        source: std::io::Error,
        /// The file.
        path: PathBuf,
    },
    /// The file is not TOML any more.
    #[error("cannot update the rig configuration: {source}: {path}")]
    Parse {
        /// What the parser said.
        source: toml_edit::TomlError,
        /// The file.
        path: PathBuf,
    },
    /// The result would not validate (nothing was written).
    #[error("not writing offsets: {0}")]
    Invalid(#[from] ConfigError),
}

/// Writes per-camera offsets (ms) into `[sync.offsets_ms]` of the rig file,
/// keeping its comments and layout; validates the result first and replaces
/// the file atomically (nothing is lost on error).
pub fn write_offsets(
    path: &Path,
    offsets_ms: &std::collections::BTreeMap<String, f64>,
) -> Result<(), OffsetWriteError> {
    let io = |source| OffsetWriteError::Io { source, path: path.to_path_buf() };
    let text = std::fs::read_to_string(path).map_err(io)?;
    let mut doc: toml_edit::DocumentMut =
        text.parse().map_err(|source| OffsetWriteError::Parse { source, path: path.to_path_buf() })?;
    if !doc.contains_table("sync") {
        doc["sync"] = toml_edit::table();
    }
    let sync = &mut doc["sync"];
    if sync.get("offsets_ms").is_none() {
        sync["offsets_ms"] = toml_edit::table();
    }
    for (id, v) in offsets_ms {
        sync["offsets_ms"][id.as_str()] = toml_edit::value((v * 1000.0).round() / 1000.0);
    }
    let out = doc.to_string();
    super::parse(&out, path)?;
    let tmp = path.with_extension("toml.tmp");
    std::fs::write(&tmp, &out).map_err(|source| OffsetWriteError::Io { source, path: tmp.clone() })?;
    std::fs::rename(&tmp, path).map_err(io)?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn shipped() -> String {
        std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/../../firmware-config/trigger.toml"))
            .expect("shipped file")
    }

    #[test]
    fn offsets_are_written_into_the_rig_file_keeping_comments() {
        let dir = tempfile::tempdir().expect("tmp");
        let path = dir.path().join("rig.toml");
        let src = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/../../firmware-config/synthetic.toml"))
            .expect("rig");
        std::fs::write(&path, &src).expect("write");
        let mut m = std::collections::BTreeMap::new();
        m.insert("cam1".to_string(), 1.2345);
        write_offsets(&path, &m).expect("written");
        let cfg = super::super::load(&path).expect("still valid");
        assert_eq!(cfg.sync.offsets_ms.get("cam1"), Some(&1.235));
        assert_eq!(cfg.sync.offsets(&cfg).get(1), 1_235_000);
        let text = std::fs::read_to_string(&path).expect("read");
        assert!(text.starts_with(src.lines().next().expect("line")), "comments kept");
        m.insert("nope".to_string(), 1.0);
        let e = write_offsets(&path, &m).expect_err("unknown camera");
        assert!(e.to_string().contains("sync.offsets_ms.nope"), "{e}");
        assert!(super::super::load(&path).is_ok(), "the file was not damaged");
    }

    #[test]
    fn shipped_file_loads() {
        let c = parse(&shipped(), Path::new("trigger.toml")).expect("valid");
        assert_eq!(c.input_name(0), "treadmill");
        assert_eq!(c.input_name(7), "input7");
        assert_eq!(c.settings().ping_interval.as_millis(), 200);
    }

    #[test]
    fn errors_name_field_line_and_file() {
        let p = Path::new("/etc/gaitrig/trigger.toml");
        let e = parse(&shipped().replace("index = 1", "index = 0"), p).expect_err("duplicate");
        let s = e.to_string();
        assert!(s.starts_with("input[1].index:") && s.ends_with("/etc/gaitrig/trigger.toml"), "{s}");
        assert!(s.contains("(line "), "{s}");
        let e = parse(&shipped().replace("count = 6 ", "count = 0 "), p).expect_err("count");
        assert!(e.to_string().starts_with("flash.count:"), "{e}");
        let e = parse(&shipped().replace("[flash]", "[flash]\nbogus = 1"), p).expect_err("unknown key");
        assert!(e.to_string().contains("bogus"), "{e}");
        let e =
            parse(&shipped().replace("version = 1                       #", "version = 2 #"), p).expect_err("protocol");
        assert!(e.to_string().starts_with("protocol.version:"), "{e}");
    }
}
