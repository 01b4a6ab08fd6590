//! The rig configuration (`firmware-config/rig.toml`, installed as
//! `/etc/gaitrig/rig.toml`): cameras, modes, controls, poses, the source, the
//! control socket and the shared-memory services.
//!
//! Format version 1. Unknown keys are errors (a typo must not be ignored).
//! [`load`] validates everything and reports the first problem with the file,
//! line and field, e.g. `camera[2].mode.fps: must be 1..=240, got 0 (line 41)
//! in firmware-config/rig.toml`.
//!
//! ```
//! let text = r#"
//! version = 1
//! [rig]
//! name = "doc"
//! source = "synthetic"
//! [[camera]]
//! id = "cam0"
//! selector = "synthetic:0"
//! angle_deg = 90.0
//! height_m = 0.2
//! radius_m = 2.5
//! mode = { width = 640, height = 360, format = "MJPG", fps = 30 }
//! "#;
//! let cfg = gaitrig_core::config::parse(text, std::path::Path::new("doc.toml")).unwrap();
//! assert_eq!(cfg.cameras[0].mode.fps, 30);
//! let bad = text.replace("fps = 30", "fps = 0");
//! let err = gaitrig_core::config::parse(&bad, std::path::Path::new("doc.toml")).unwrap_err();
//! assert!(err.to_string().contains("camera[0].mode.fps"), "{err}");
//! assert!(err.to_string().contains("line 12"), "{err}");
//! ```

pub mod selector;
pub mod trigger;
pub mod undistort;
pub mod v4l2;

use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// The configuration format version this build reads.
pub const CONFIG_VERSION: u32 = 1;
/// Where an installed rig keeps its configuration.
pub const DEFAULT_CONFIG_PATH: &str = "/etc/gaitrig/rig.toml";

/// Errors of configuration loading.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    /// The file could not be read.
    #[error("cannot read configuration: {source}: {path}")]
    Read {
        /// The I/O error.
        source: std::io::Error,
        /// The file.
        path: PathBuf,
    },
    /// TOML syntax or type error: the parser's message and its line.
    #[error("{}{} in {path}", error.message().trim(), line.map(|l| format!(" (line {l})")).unwrap_or_default())]
    Syntax {
        /// The parser's error (its message is this error's; its multi-line
        /// rendering with the source snippet is `error.to_string()`).
        error: Box<toml::de::Error>,
        /// 1-based line, where known.
        line: Option<usize>,
        /// The file.
        path: PathBuf,
    },
    /// A value that parses but is not valid.
    #[error("{field}: {message}{} in {path}", line.map(|l| format!(" (line {l})")).unwrap_or_default())]
    Invalid {
        /// Dotted field path, e.g. `camera[2].mode.fps`.
        field: String,
        /// What is wrong.
        message: String,
        /// 1-based line, where known.
        line: Option<usize>,
        /// The file.
        path: PathBuf,
    },
}

/// Where frames come from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum SourceKind {
    /// Real (or emulated) UVC cameras through V4L2.
    V4l2,
    /// The rendered synthetic rig.
    Synthetic,
    /// A recording.
    Replay,
}

/// The whole configuration.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RigConfig {
    /// Format version, [`CONFIG_VERSION`].
    pub version: u32,
    /// Rig-wide settings.
    pub rig: RigSection,
    /// The control socket.
    #[serde(default)]
    pub control: ControlSection,
    /// Shared-memory publishing.
    #[serde(default)]
    pub publish: PublishSection,
    /// The synthetic rig (used when `rig.source = "synthetic"`).
    #[serde(default)]
    pub synthetic: SyntheticSection,
    /// Replay (used when `rig.source = "replay"`).
    #[serde(default)]
    pub replay: ReplaySection,
    /// Frameset assembly and timestamp offsets (see [`trigger::SyncSection`]).
    #[serde(default)]
    pub sync: trigger::SyncSection,
    /// V4L2 cameras (used when `rig.source = "v4l2"`).
    #[serde(default)]
    pub v4l2: v4l2::V4l2Section,
    /// Undistorted images (see [`undistort::UndistortSection`]).
    #[serde(default)]
    pub undistort: undistort::UndistortSection,
    /// The cameras.
    #[serde(rename = "camera")]
    pub cameras: Vec<CameraConfig>,
}

/// `[rig]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RigSection {
    /// A name for logs and recordings.
    pub name: String,
    /// Where frames come from.
    pub source: SourceKind,
    /// Height on the subject's axis the cameras aim at, m.
    #[serde(default = "default_aim_height")]
    pub aim_height_m: f64,
    /// Belt speed of the treadmill, m/s (gait parameters use it).
    #[serde(default = "default_belt_speed")]
    pub belt_speed_m_s: f64,
    /// How long a capture thread waits for a frame before it reports a stalled camera, ms.
    #[serde(default = "default_frame_timeout")]
    pub frame_timeout_ms: u64,
}

fn default_aim_height() -> f64 {
    0.9
}
fn default_belt_speed() -> f64 {
    1.2
}
fn default_frame_timeout() -> u64 {
    1000
}

/// `[control]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ControlSection {
    /// Path of the Unix control socket.
    #[serde(default = "default_socket")]
    pub socket: PathBuf,
}

impl Default for ControlSection {
    fn default() -> Self {
        ControlSection { socket: default_socket() }
    }
}

fn default_socket() -> PathBuf {
    PathBuf::from("/run/gaitrig/gaitd.sock")
}

/// `[publish]`: sizes of the iceoryx2 services, fixed up front.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PublishSection {
    /// Service name prefix, `gaitrig` gives `gaitrig/cam/<id>/mjpeg`.
    #[serde(default = "default_prefix")]
    pub service_prefix: String,
    /// Largest frame payload a sample can hold, bytes.
    #[serde(default = "default_max_payload")]
    pub max_payload_bytes: usize,
    /// Most subscribers per camera service.
    #[serde(default = "default_max_subscribers")]
    pub max_subscribers: usize,
    /// Samples buffered per subscriber before the oldest is overwritten.
    #[serde(default = "default_subscriber_buffer")]
    pub subscriber_buffer: usize,
    /// Samples one subscriber may hold at once.
    #[serde(default = "default_borrowed")]
    pub subscriber_max_borrowed: usize,
}

impl Default for PublishSection {
    fn default() -> Self {
        PublishSection {
            service_prefix: default_prefix(),
            max_payload_bytes: default_max_payload(),
            max_subscribers: default_max_subscribers(),
            subscriber_buffer: default_subscriber_buffer(),
            subscriber_max_borrowed: default_borrowed(),
        }
    }
}

fn default_prefix() -> String {
    "gaitrig".into()
}
fn default_max_payload() -> usize {
    1 << 20
}
fn default_max_subscribers() -> usize {
    4
}
fn default_subscriber_buffer() -> usize {
    8
}
fn default_borrowed() -> usize {
    2
}

/// `[synthetic]`: the rendered rig.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SyntheticSection {
    /// Where rendered gait cycles are cached (keyed by the configuration).
    #[serde(default = "default_cache_dir")]
    pub cache_dir: PathBuf,
    /// Seed of timestamp jitter and sensor noise.
    #[serde(default = "default_seed")]
    pub seed: u64,
    /// JPEG quality 1..=100.
    #[serde(default = "default_quality")]
    pub jpeg_quality: u8,
    /// Subject height, m.
    #[serde(default = "default_subject_height")]
    pub subject_height_m: f64,
    /// Cadence, steps/min (rounded so one cycle is a whole number of frames).
    #[serde(default = "default_cadence")]
    pub cadence_steps_per_min: f64,
    /// Horizontal field of view of the simulated lenses, degrees.
    #[serde(default = "default_hfov")]
    pub hfov_deg: f64,
    /// Run a simulated trigger box on a pseudo-terminal (its LED seen by the
    /// synthetic cameras) in place of `[sync] trigger`'s device.
    #[serde(default)]
    pub simulate_trigger: bool,
    /// The simulated box toggles its input 0 this often, ms (0: never).
    #[serde(default)]
    pub trigger_edge_ms: u64,
}

impl Default for SyntheticSection {
    fn default() -> Self {
        SyntheticSection {
            cache_dir: default_cache_dir(),
            seed: default_seed(),
            jpeg_quality: default_quality(),
            subject_height_m: default_subject_height(),
            cadence_steps_per_min: default_cadence(),
            hfov_deg: default_hfov(),
            simulate_trigger: false,
            trigger_edge_ms: 0,
        }
    }
}

fn default_cache_dir() -> PathBuf {
    PathBuf::from("/var/cache/gaitrig/synthetic")
}
fn default_seed() -> u64 {
    1
}
fn default_quality() -> u8 {
    90
}
fn default_subject_height() -> f64 {
    1.75
}
fn default_cadence() -> f64 {
    110.0
}
fn default_hfov() -> f64 {
    78.0
}

/// `[replay]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
#[serde(deny_unknown_fields)]
pub struct ReplaySection {
    /// The recording to replay.
    #[serde(default)]
    pub file: Option<PathBuf>,
    /// Speed factor (1 = as recorded).
    #[serde(default)]
    pub speed: Option<f64>,
}

/// A camera's capture mode.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Mode {
    /// Width, px.
    pub width: u32,
    /// Height, px.
    pub height: u32,
    /// V4L2 fourcc as four characters, e.g. `MJPG`.
    pub format: String,
    /// Frames per second.
    pub fps: u32,
}

impl Mode {
    /// The fourcc as a V4L2 u32.
    pub fn fourcc(&self) -> u32 {
        let b = self.format.as_bytes();
        let mut f = [b' '; 4];
        for (i, c) in b.iter().take(4).enumerate() {
            f[i] = *c;
        }
        u32::from_le_bytes(f)
    }
    /// The nominal frame period, ns.
    pub fn period_ns(&self) -> u64 {
        1_000_000_000 / self.fps.max(1) as u64
    }
}

/// A value of a UVC control: an integer, or a boolean for on/off controls.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(untagged)]
pub enum ControlValue {
    /// An integer control value.
    Int(i64),
    /// A boolean control value.
    Bool(bool),
}

/// Per-camera settings of the synthetic rig.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
#[serde(deny_unknown_fields)]
pub struct SyntheticCamera {
    /// Constant latency added to reported timestamps, ms (like UVC's USB latency).
    #[serde(default)]
    pub offset_ms: f64,
    /// Standard deviation of timestamp jitter, ms.
    #[serde(default)]
    pub jitter_ms: f64,
    /// Exposure phase of the first stream start relative to the rig tick
    /// grid, ms; every later start (a restart) picks a new phase, as a
    /// free-running UVC camera does, reproducibly from the rig's seed.
    #[serde(default)]
    pub phase_ms: f64,
    /// Clock drift of the camera, parts per million (positive: slower frames).
    #[serde(default)]
    pub drift_ppm: f64,
    /// Lens distortion `[k1, k2, p1, p2, k3]`.
    #[serde(default)]
    pub distortion: Option<[f64; 5]>,
    /// Draw the first start's exposure phase too (from the seed, like the
    /// restarts' phases); `phase_ms` is then ignored.
    #[serde(default)]
    pub random_phase: bool,
}

/// `[[camera]]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CameraConfig {
    /// Unique id, `[A-Za-z0-9_-]`, at most 24 bytes.
    pub id: String,
    /// Device selector: a `/dev/v4l/by-id/...` or `/dev/v4l/by-path/...` path,
    /// `serial:<USB serial>`, or `synthetic:<n>` on the synthetic rig.
    pub selector: String,
    /// Capture mode.
    pub mode: Mode,
    /// Angle around the subject, degrees (0 = front, 90 = the subject's left).
    pub angle_deg: f64,
    /// Height above the floor, m.
    pub height_m: f64,
    /// Distance from the subject's axis, m.
    pub radius_m: f64,
    /// UVC controls by V4L2 name, written at open, at least 50 ms apart.
    #[serde(default)]
    pub controls: BTreeMap<String, ControlValue>,
    /// Synthetic-rig settings for this camera.
    #[serde(default)]
    pub synthetic: SyntheticCamera,
}

/// The UVC controls the V4L2 source knows how to set.
pub const KNOWN_CONTROLS: &[&str] = &[
    "auto_exposure",
    "exposure_time_absolute",
    "exposure_dynamic_framerate",
    "white_balance_automatic",
    "white_balance_temperature",
    "focus_automatic_continuous",
    "focus_absolute",
    "power_line_frequency",
    "gain",
    "brightness",
    "contrast",
    "saturation",
    "sharpness",
    "backlight_compensation",
    "zoom_absolute",
];

/// Reads and validates a configuration file.
pub fn load(path: &Path) -> Result<RigConfig, ConfigError> {
    let text =
        std::fs::read_to_string(path).map_err(|source| ConfigError::Read { source, path: path.to_path_buf() })?;
    parse(&text, path)
}

/// Parses and validates configuration text; `path` is only used in errors.
pub fn parse(text: &str, path: &Path) -> Result<RigConfig, ConfigError> {
    let cfg: RigConfig = toml::from_str(text).map_err(|e| syntax_error(e, text, path))?;
    validate(&cfg, text, path)?;
    Ok(cfg)
}

/// A TOML error of `text` (read from `path`) with its line.
pub(crate) fn syntax_error(error: toml::de::Error, text: &str, path: &Path) -> ConfigError {
    let line = error.span().map(|span| text[..span.start.min(text.len())].matches('\n').count() + 1);
    ConfigError::Syntax { error: Box::new(error), line, path: path.to_path_buf() }
}

/// One step of a field path.
#[derive(Debug, Clone, Copy)]
enum Seg<'a> {
    Key(&'a str),
    Index(usize),
}

/// Finds the 1-based line of a field in the source text.
fn locate(text: &str, path: &[Seg<'_>]) -> Option<usize> {
    let doc: toml_edit::Document<&str> = toml_edit::Document::parse(text).ok()?;
    let mut item: &toml_edit::Item = doc.as_item();
    let mut span = None;
    for seg in path {
        item = match *seg {
            Seg::Key(k) => {
                let next = item.get(k)?;
                span = next.span().or(span);
                if let Some(t) = item.as_table_like()
                    && let Some((key, _)) = t.get_key_value(k)
                {
                    span = key.span().or(span);
                }
                next
            }
            Seg::Index(i) => {
                let next = item.get(i)?;
                span = next.span().or(span);
                next
            }
        };
    }
    span.map(|s| text[..s.start.min(text.len())].matches('\n').count() + 1)
}

fn field_name(path: &[Seg<'_>]) -> String {
    let mut s = String::new();
    for seg in path {
        match seg {
            Seg::Key(k) => {
                if !s.is_empty() {
                    s.push('.');
                }
                s.push_str(k);
            }
            Seg::Index(i) => s.push_str(&format!("[{i}]")),
        }
    }
    s
}

struct Validator<'a> {
    text: &'a str,
    path: &'a Path,
}

impl Validator<'_> {
    fn fail(&self, field: &[Seg<'_>], message: String) -> ConfigError {
        ConfigError::Invalid {
            field: field_name(field),
            message,
            line: locate(self.text, field),
            path: self.path.to_path_buf(),
        }
    }

    fn range(&self, field: &[Seg<'_>], v: f64, lo: f64, hi: f64, unit: &str) -> Result<(), ConfigError> {
        if v.is_finite() && v >= lo && v <= hi {
            Ok(())
        } else {
            Err(self.fail(field, format!("must be between {lo} and {hi} {unit}, got {v}")))
        }
    }
}

fn validate(cfg: &RigConfig, text: &str, path: &Path) -> Result<(), ConfigError> {
    use Seg::{Index, Key};
    let v = Validator { text, path };
    if cfg.version != CONFIG_VERSION {
        return Err(v.fail(
            &[Key("version")],
            format!("this gaitd reads configuration version {CONFIG_VERSION}, the file is version {}", cfg.version),
        ));
    }
    if cfg.rig.name.trim().is_empty() {
        return Err(v.fail(&[Key("rig"), Key("name")], "must not be empty".into()));
    }
    v.range(&[Key("rig"), Key("aim_height_m")], cfg.rig.aim_height_m, 0.0, 3.0, "m")?;
    v.range(&[Key("rig"), Key("belt_speed_m_s")], cfg.rig.belt_speed_m_s, 0.0, 10.0, "m/s")?;
    if !(10..=60_000).contains(&cfg.rig.frame_timeout_ms) {
        return Err(v.fail(
            &[Key("rig"), Key("frame_timeout_ms")],
            format!("must be between 10 and 60000 ms, got {}", cfg.rig.frame_timeout_ms),
        ));
    }
    let p = &cfg.publish;
    let prefix_ok = !p.service_prefix.is_empty()
        && p.service_prefix.chars().all(|c| c.is_ascii_alphanumeric() || "_-/.".contains(c));
    if !prefix_ok {
        return Err(v.fail(
            &[Key("publish"), Key("service_prefix")],
            format!("must be non-empty ASCII letters, digits, '_', '-', '.', '/', got {:?}", p.service_prefix),
        ));
    }
    if !(4096..=64 << 20).contains(&p.max_payload_bytes) {
        return Err(v.fail(
            &[Key("publish"), Key("max_payload_bytes")],
            format!("must be between 4096 and 67108864 bytes, got {}", p.max_payload_bytes),
        ));
    }
    for (name, val, hi) in [
        ("max_subscribers", p.max_subscribers, 64),
        ("subscriber_buffer", p.subscriber_buffer, 1024),
        ("subscriber_max_borrowed", p.subscriber_max_borrowed, 64),
    ] {
        if !(1..=hi).contains(&val) {
            return Err(v.fail(&[Key("publish"), Key(name)], format!("must be between 1 and {hi}, got {val}")));
        }
    }
    let s = &cfg.synthetic;
    if !(1..=100).contains(&s.jpeg_quality) {
        return Err(
            v.fail(&[Key("synthetic"), Key("jpeg_quality")], format!("must be 1..=100, got {}", s.jpeg_quality))
        );
    }
    v.range(&[Key("synthetic"), Key("subject_height_m")], s.subject_height_m, 1.0, 2.3, "m")?;
    v.range(&[Key("synthetic"), Key("cadence_steps_per_min")], s.cadence_steps_per_min, 40.0, 200.0, "steps/min")?;
    v.range(&[Key("synthetic"), Key("hfov_deg")], s.hfov_deg, 20.0, 150.0, "degrees")?;
    if cfg.rig.source == SourceKind::Replay && cfg.replay.file.is_none() {
        return Err(v.fail(&[Key("replay"), Key("file")], "is required when rig.source = \"replay\"".into()));
    }
    if let Some(speed) = cfg.replay.speed {
        v.range(&[Key("replay"), Key("speed")], speed, 0.01, 1000.0, "x")?;
    }
    v4l2::validate(&v, &cfg.v4l2)?;
    if cfg.cameras.is_empty() {
        return Err(v.fail(&[Key("camera")], "at least one [[camera]] is required".into()));
    }
    let mut ids: BTreeMap<&str, usize> = BTreeMap::new();
    let mut selectors: BTreeMap<&str, usize> = BTreeMap::new();
    for (i, c) in cfg.cameras.iter().enumerate() {
        let f = |k: &'static str| [Key("camera"), Index(i), Key(k)];
        let id_ok = !c.id.is_empty()
            && c.id.len() <= crate::frame::CAMERA_ID_LEN
            && c.id.chars().all(|ch| ch.is_ascii_alphanumeric() || ch == '_' || ch == '-');
        if !id_ok {
            return Err(v.fail(&f("id"), format!("must be 1-24 ASCII letters, digits, '_' or '-', got {:?}", c.id)));
        }
        if let Some(j) = ids.insert(&c.id, i) {
            return Err(v.fail(&f("id"), format!("{:?} is already used by camera[{j}]", c.id)));
        }
        validate_selector(&v, i, &c.selector, cfg.rig.source)?;
        if let Some(j) = selectors.insert(&c.selector, i) {
            return Err(v.fail(&f("selector"), format!("{:?} is already used by camera[{j}]", c.selector)));
        }
        let m = &c.mode;
        let mf = |k: &'static str| [Key("camera"), Index(i), Key("mode"), Key(k)];
        if !(16..=7680).contains(&m.width) || m.width % 2 != 0 {
            return Err(v.fail(&mf("width"), format!("must be an even number of pixels 16..=7680, got {}", m.width)));
        }
        if !(16..=4320).contains(&m.height) || m.height % 2 != 0 {
            return Err(v.fail(&mf("height"), format!("must be an even number of pixels 16..=4320, got {}", m.height)));
        }
        if !(1..=240).contains(&m.fps) {
            return Err(v.fail(&mf("fps"), format!("must be 1..=240, got {}", m.fps)));
        }
        if m.format != "MJPG" {
            return Err(v.fail(&mf("format"), format!("only \"MJPG\" is supported, got {:?}", m.format)));
        }
        v.range(&f("angle_deg"), c.angle_deg, -360.0, 360.0, "degrees")?;
        v.range(&f("height_m"), c.height_m, 0.0, 3.0, "m")?;
        v.range(&f("radius_m"), c.radius_m, 0.3, 10.0, "m")?;
        for name in c.controls.keys() {
            if !KNOWN_CONTROLS.contains(&name.as_str()) {
                return Err(v.fail(
                    &[Key("camera"), Index(i), Key("controls"), Key(name)],
                    format!("unknown UVC control; known: {}", KNOWN_CONTROLS.join(", ")),
                ));
            }
        }
        let sc = &c.synthetic;
        let sf = |k: &'static str| [Key("camera"), Index(i), Key("synthetic"), Key(k)];
        let period_ms = 1000.0 / m.fps as f64;
        v.range(&sf("offset_ms"), sc.offset_ms, -period_ms * 4.0, period_ms * 4.0, "ms")?;
        v.range(&sf("jitter_ms"), sc.jitter_ms, 0.0, period_ms / 8.0, "ms")?;
        v.range(&sf("phase_ms"), sc.phase_ms, 0.0, period_ms, "ms")?;
        v.range(&sf("drift_ppm"), sc.drift_ppm, -1000.0, 1000.0, "ppm")?;
        if let Some(d) = sc.distortion
            && d.iter().any(|x| !x.is_finite() || x.abs() > 2.0)
        {
            return Err(v.fail(&sf("distortion"), format!("coefficients must be finite and within ±2, got {d:?}")));
        }
    }
    let max_payload = cfg.publish.max_payload_bytes;
    if let Some((i, c)) = cfg
        .cameras
        .iter()
        .enumerate()
        .find(|(_, c)| (c.mode.width as usize * c.mode.height as usize) / 2 > max_payload * 4)
    {
        return Err(v.fail(
            &[Key("publish"), Key("max_payload_bytes")],
            format!(
                "{max_payload} bytes is too small for camera[{i}] ({}x{} MJPEG frames); raise it",
                c.mode.width, c.mode.height
            ),
        ));
    }
    trigger::validate_sync(cfg, text, path)
}

fn validate_selector(v: &Validator<'_>, i: usize, sel: &str, source: SourceKind) -> Result<(), ConfigError> {
    use Seg::{Index, Key};
    let field = [Key("camera"), Index(i), Key("selector")];
    let ok = match source {
        SourceKind::Synthetic => sel.strip_prefix("synthetic:").is_some_and(|n| n.parse::<u32>().is_ok()),
        SourceKind::Replay => !sel.is_empty(),
        SourceKind::V4l2 => {
            sel.starts_with("/dev/v4l/by-id/")
                || sel.starts_with("/dev/v4l/by-path/")
                || sel.strip_prefix("serial:").is_some_and(|s| !s.is_empty())
                || sel.starts_with("/dev/video")
                || (sel.starts_with('/') && !sel.ends_with('/'))
        }
    };
    if ok {
        Ok(())
    } else {
        let want = match source {
            SourceKind::Synthetic => "synthetic:<n>",
            SourceKind::Replay => "the camera id in the recording",
            SourceKind::V4l2 => "a /dev/v4l/by-id/... or /dev/v4l/by-path/... path, or serial:<USB serial>",
        };
        Err(v.fail(&field, format!("must be {want}, got {sel:?}")))
    }
}

impl RigConfig {
    /// The camera with an id.
    pub fn camera(&self, id: &str) -> Option<&CameraConfig> {
        self.cameras.iter().find(|c| c.id == id)
    }
}
