//! Overlays drawn over a camera's preview: the calibration board's detected
//! corners while calibrating, the subject's 2D keypoints once a pose
//! detector runs. The screen draws them and hides them while recording
//! (they cost the operator's attention, not the capture).
//!
//! The hook is typed: a producer builds an [`Overlay`] (format version
//! [`OVERLAY_VERSION`]; coordinates in pixels of the camera's image as
//! delivered, the top-left pixel's centre at (0, 0)) and either hands it to
//! an [`OverlayStore`] in-process or sends it as one JSON datagram to the
//! screen's overlay socket ([`send`], read by [`OverlayFeed`]), so that a
//! process without a web stack (`gaitctl calibrate --live`, the markerless
//! stage) can show what it sees. Anything that does not validate is dropped
//! and counted; an overlay older than [`OVERLAY_TTL_NS`] is not shown.
//!
//! ```
//! use gaitrig_ui::overlay::{Overlay, OverlaySource, OverlayStore, Shape, OVERLAY_VERSION};
//! use gaitrig_core::clock::MonoNs;
//! let o = Overlay {
//!     version: OVERLAY_VERSION,
//!     camera: "cam0".into(),
//!     source: "calibration".into(),
//!     width: 1920,
//!     height: 1080,
//!     sequence: Some(42),
//!     shape: Shape::Board { found: true, cols: 2, rows: 1, corners: vec![[100.0, 200.0], [150.0, 200.0]] },
//! };
//! o.validate().unwrap();
//! let store = OverlayStore::default();
//! store.push(o.clone(), MonoNs(0));
//! assert_eq!(store.latest("cam0", MonoNs(1_000)), Some(o));
//! assert_eq!(store.latest("cam0", MonoNs(10_000_000_000)), None); // too old
//! ```

use gaitrig_core::clock::{MonoNs, SharedClock};
use serde::{Deserialize, Serialize};
use std::collections::HashMap;
use std::os::unix::fs::PermissionsExt;
use std::os::unix::net::UnixDatagram;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::Duration;

/// The overlay format version.
pub const OVERLAY_VERSION: u32 = 1;
/// Most points (corners or keypoints) in one overlay.
pub const MAX_POINTS: usize = 1024;
/// Most bones in one keypoint overlay.
pub const MAX_BONES: usize = 256;
/// Largest datagram read, bytes.
pub const MAX_DATAGRAM: usize = 64 * 1024;
/// How long an overlay is shown after it arrived, ns.
pub const OVERLAY_TTL_NS: u64 = 2_000_000_000;
/// Most cameras the store keeps overlays for.
pub const MAX_CAMERAS: usize = 64;
/// Where an installed screen reads overlays.
pub const DEFAULT_OVERLAY_SOCKET: &str = "/run/gaitui/overlay.sock";

/// What is drawn.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum Shape {
    /// A calibration board: its inner corners, row by row.
    Board {
        /// Whether the whole board was found (else the corners are partial).
        found: bool,
        /// Corners per row.
        cols: u16,
        /// Rows.
        rows: u16,
        /// Corner positions, px.
        corners: Vec<[f32; 2]>,
    },
    /// A person's 2D keypoints and the bones between them.
    Keypoints {
        /// The skeleton's name (e.g. `BLAZEPOSE`, `COCO_17`).
        skeleton: String,
        /// Keypoints; a score of 0 means not detected.
        points: Vec<Keypoint>,
        /// Pairs of indices into `points`.
        bones: Vec<[u16; 2]>,
    },
}

/// One 2D keypoint.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Keypoint {
    /// Column, px.
    pub x: f32,
    /// Row, px.
    pub y: f32,
    /// Confidence, 0..=1.
    pub score: f32,
}

/// One overlay for one camera's image.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Overlay {
    /// [`OVERLAY_VERSION`].
    pub version: u32,
    /// Camera id.
    pub camera: String,
    /// Who drew it (`calibration`, `pose`, ...), shown on the page.
    pub source: String,
    /// Width of the image the coordinates refer to, px.
    pub width: u32,
    /// Height of that image, px.
    pub height: u32,
    /// The frame it was computed on.
    #[serde(default)]
    pub sequence: Option<u64>,
    /// What to draw.
    pub shape: Shape,
}

/// Why an overlay was not taken.
#[derive(Debug, thiserror::Error)]
pub enum OverlayError {
    /// Not JSON of the format.
    #[error("overlay is not valid JSON of format version {OVERLAY_VERSION}: {0}")]
    Json(#[from] serde_json::Error),
    /// Another format version.
    #[error("overlay format version {0} is not supported (this screen reads {OVERLAY_VERSION})")]
    Version(u32),
    /// A field out of bounds.
    #[error("overlay for camera {camera:?}: {field}: {reason}")]
    Invalid {
        /// Camera id as given.
        camera: String,
        /// The field.
        field: &'static str,
        /// What is wrong.
        reason: String,
    },
    /// The socket.
    #[error("overlay socket: {source}: {path}")]
    Socket {
        /// The OS error.
        source: std::io::Error,
        /// The socket path.
        path: PathBuf,
    },
}

impl Overlay {
    /// Checks bounds: version, camera id (1..=24 of `[A-Za-z0-9_-]`), image
    /// size, point counts, finite coordinates within twice the image, bone
    /// indices within the points.
    pub fn validate(&self) -> Result<(), OverlayError> {
        if self.version != OVERLAY_VERSION {
            return Err(OverlayError::Version(self.version));
        }
        let bad = |field, reason: String| OverlayError::Invalid { camera: self.camera.clone(), field, reason };
        if self.camera.is_empty()
            || self.camera.len() > 24
            || !self.camera.bytes().all(|b| b.is_ascii_alphanumeric() || b == b'_' || b == b'-')
        {
            return Err(bad("camera", "must be 1 to 24 of A-Z a-z 0-9 _ -".into()));
        }
        if self.source.len() > 32 || !self.source.bytes().all(|b| b.is_ascii_graphic() || b == b' ') {
            return Err(bad("source", "at most 32 printable characters".into()));
        }
        if !(1..=16_384).contains(&self.width) || !(1..=16_384).contains(&self.height) {
            return Err(bad("width", format!("image size {}x{} out of 1..=16384", self.width, self.height)));
        }
        let (w, h) = (self.width as f32, self.height as f32);
        let inside = |x: f32, y: f32| x.is_finite() && y.is_finite() && x.abs() <= 2.0 * w && y.abs() <= 2.0 * h;
        match &self.shape {
            Shape::Board { cols, rows, corners, .. } => {
                if corners.len() > MAX_POINTS || corners.len() > usize::from(*cols) * usize::from(*rows) {
                    return Err(bad("corners", format!("{} corners for a {cols}x{rows} board", corners.len())));
                }
                if let Some(i) = corners.iter().position(|c| !inside(c[0], c[1])) {
                    return Err(bad("corners", format!("corner {i} is outside the image")));
                }
            }
            Shape::Keypoints { skeleton, points, bones } => {
                if skeleton.len() > 32 {
                    return Err(bad("skeleton", "at most 32 characters".into()));
                }
                if points.len() > MAX_POINTS || bones.len() > MAX_BONES {
                    return Err(bad("points", format!("{} points, {} bones: too many", points.len(), bones.len())));
                }
                if let Some(i) = points.iter().position(|p| !inside(p.x, p.y) || !(0.0..=1.0).contains(&p.score)) {
                    return Err(bad("points", format!("keypoint {i} is outside the image or its score outside 0..1")));
                }
                if let Some(b) = bones.iter().find(|b| usize::from(b[0].max(b[1])) >= points.len()) {
                    return Err(bad("bones", format!("bone {b:?} names a keypoint that is not there")));
                }
            }
        }
        Ok(())
    }

    /// Parses and validates one datagram.
    pub fn from_json(bytes: &[u8]) -> Result<Overlay, OverlayError> {
        let o: Overlay = serde_json::from_slice(bytes)?;
        o.validate()?;
        Ok(o)
    }
}

/// Where overlays come from.
pub trait OverlaySource: Send + Sync + std::fmt::Debug {
    /// The overlay to show on `camera` now, if any.
    fn latest(&self, camera: &str, now: MonoNs) -> Option<Overlay>;
}

/// The latest overlay per camera, bounded to [`MAX_CAMERAS`] cameras.
#[derive(Debug, Default)]
pub struct OverlayStore {
    latest: Mutex<HashMap<String, (MonoNs, Overlay)>>,
}

impl OverlayStore {
    /// Keeps `o` as its camera's latest.
    pub fn push(&self, o: Overlay, now: MonoNs) {
        let mut m = self.latest.lock().unwrap_or_else(std::sync::PoisonError::into_inner);
        m.retain(|_, (t, _)| now.since(*t) < OVERLAY_TTL_NS);
        if m.len() >= MAX_CAMERAS && !m.contains_key(&o.camera) {
            return;
        }
        m.insert(o.camera.clone(), (now, o));
    }
}

impl OverlaySource for OverlayStore {
    fn latest(&self, camera: &str, now: MonoNs) -> Option<Overlay> {
        let m = self.latest.lock().unwrap_or_else(std::sync::PoisonError::into_inner);
        m.get(camera).filter(|(t, _)| now.since(*t) < OVERLAY_TTL_NS).map(|(_, o)| o.clone())
    }
}

/// Sends one overlay to a screen's overlay socket without waiting (a
/// screen that is not there or is busy loses it).
pub fn send(socket: &Path, o: &Overlay) -> Result<(), OverlayError> {
    let err = |source| OverlayError::Socket { source, path: socket.to_path_buf() };
    let s = UnixDatagram::unbound().map_err(err)?;
    s.set_nonblocking(true).map_err(err)?;
    let body = serde_json::to_vec(o)?;
    s.send_to(&body, socket).map_err(err)?;
    Ok(())
}

/// The thread (`overlay`) reading the overlay socket into a store.
#[derive(Debug)]
pub struct OverlayFeed {
    stop: Arc<AtomicBool>,
    /// Datagrams refused.
    pub refused: Arc<AtomicU64>,
    thread: Option<JoinHandle<()>>,
    path: PathBuf,
}

impl OverlayFeed {
    /// Binds `path` (replacing a stale socket file; mode 0660 so that the
    /// group may send) and starts the reader.
    pub fn start(path: &Path, store: Arc<OverlayStore>, clock: SharedClock) -> Result<OverlayFeed, OverlayError> {
        let err = |source| OverlayError::Socket { source, path: path.to_path_buf() };
        if path.exists() {
            std::fs::remove_file(path).map_err(err)?;
        }
        let sock = UnixDatagram::bind(path).map_err(err)?;
        std::fs::set_permissions(path, std::fs::Permissions::from_mode(0o660)).map_err(err)?;
        sock.set_read_timeout(Some(Duration::from_millis(250))).map_err(err)?;
        let stop = Arc::new(AtomicBool::new(false));
        let refused = Arc::new(AtomicU64::new(0));
        let (st, rf) = (stop.clone(), refused.clone());
        let thread = std::thread::Builder::new()
            .name("overlay".into())
            .spawn(move || {
                let mut buf = vec![0u8; MAX_DATAGRAM];
                let mut last_warn: Option<MonoNs> = None;
                while !st.load(Ordering::Relaxed) {
                    let n = match sock.recv(&mut buf) {
                        Ok(n) => n,
                        Err(e) if matches!(e.kind(), std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut) => {
                            continue;
                        }
                        Err(e) => {
                            tracing::warn!("overlay socket: {e}");
                            std::thread::sleep(Duration::from_millis(250));
                            continue;
                        }
                    };
                    let now = clock.now();
                    match Overlay::from_json(&buf[..n]) {
                        Ok(o) => store.push(o, now),
                        Err(e) => {
                            let count = rf.fetch_add(1, Ordering::Relaxed) + 1;
                            if last_warn.is_none_or(|t| now.since(t) >= 10_000_000_000) {
                                last_warn = Some(now);
                                tracing::warn!(refused = count, "overlay refused: {e}");
                            }
                        }
                    }
                }
            })
            .map_err(err)?;
        Ok(OverlayFeed { stop, refused, thread: Some(thread), path: path.to_path_buf() })
    }
}

impl Drop for OverlayFeed {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
        let _ = std::fs::remove_file(&self.path);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use gaitrig_core::clock::SystemClock;

    fn keypoints() -> Overlay {
        Overlay {
            version: OVERLAY_VERSION,
            camera: "cam3".into(),
            source: "pose".into(),
            width: 640,
            height: 480,
            sequence: None,
            shape: Shape::Keypoints {
                skeleton: "COCO_17".into(),
                points: vec![Keypoint { x: 10.0, y: 20.0, score: 0.9 }, Keypoint { x: 30.0, y: 40.0, score: 0.5 }],
                bones: vec![[0, 1]],
            },
        }
    }

    #[test]
    fn bounds_are_checked() {
        keypoints().validate().unwrap();
        let mut o = keypoints();
        o.camera = "../etc".into();
        assert!(o.validate().unwrap_err().to_string().contains("camera"));
        let mut o = keypoints();
        if let Shape::Keypoints { bones, .. } = &mut o.shape {
            bones.push([1, 2]);
        }
        assert!(o.validate().unwrap_err().to_string().contains("bone [1, 2]"));
        let mut o = keypoints();
        if let Shape::Keypoints { points, .. } = &mut o.shape {
            points[0].x = f32::NAN;
        }
        assert!(o.validate().is_err());
        let mut o = keypoints();
        o.version = 2;
        assert!(matches!(o.validate(), Err(OverlayError::Version(2))));
        assert!(Overlay::from_json(br#"{"version":1}"#).is_err());
        let with_extra = serde_json::to_string(&keypoints()).unwrap().replacen('{', r#"{"evil":1,"#, 1);
        assert!(Overlay::from_json(with_extra.as_bytes()).is_err(), "unknown fields are refused");
    }

    #[test]
    fn datagrams_reach_the_store_and_garbage_is_counted() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("overlay.sock");
        let store = Arc::new(OverlayStore::default());
        let clock: SharedClock = Arc::new(SystemClock);
        let feed = OverlayFeed::start(&path, store.clone(), clock.clone()).unwrap();
        send(&path, &keypoints()).unwrap();
        let raw = UnixDatagram::unbound().unwrap();
        raw.send_to(b"not json", &path).unwrap();
        let t0 = std::time::Instant::now();
        while store.latest("cam3", clock.now()).is_none() || feed.refused.load(Ordering::Relaxed) == 0 {
            assert!(t0.elapsed() < Duration::from_secs(5), "the overlay did not arrive");
            std::thread::sleep(Duration::from_millis(10));
        }
        assert_eq!(store.latest("cam3", clock.now()), Some(keypoints()));
        assert_eq!(feed.refused.load(Ordering::Relaxed), 1);
        drop(feed);
        assert!(!path.exists());
    }
}
