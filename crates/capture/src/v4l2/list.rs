//! What `gaitctl cameras` shows: the V4L2 capture devices present, with card,
//! bus info, stable paths, serial, formats and frame rates, grouped by USB
//! controller, with a warning where a controller carries more isochronous
//! bandwidth than it has ([`super::topology`] has the model).
//!
//! ```no_run
//! use gaitrig_capture::v4l2::list::{list_cameras, group_by_controller, render};
//! let cams = list_cameras(std::path::Path::new("/dev"), std::path::Path::new("/sys"));
//! print!("{}", render(&group_by_controller(cams)));
//! ```

use super::{sys, topology};
use gaitrig_core::config::selector;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// A frame size with its frame rates.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct SizeListing {
    /// Width, px.
    pub width: u32,
    /// Height, px.
    pub height: u32,
    /// Frame rates, fps.
    pub fps: Vec<f64>,
}

/// A pixel format with its sizes.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct FormatListing {
    /// Fourcc, e.g. `MJPG`.
    pub fourcc: String,
    /// Driver description.
    pub description: String,
    /// Sizes.
    pub sizes: Vec<SizeListing>,
}

/// One V4L2 capture device.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct CameraListing {
    /// The node, e.g. `/dev/video0`.
    pub path: PathBuf,
    /// Driver.
    pub driver: String,
    /// Card.
    pub card: String,
    /// Bus info.
    pub bus_info: String,
    /// USB controller.
    pub controller: Option<String>,
    /// Link speed, Mbit/s, where sysfs tells.
    pub speed_mbps: Option<u32>,
    /// by-id links to it.
    pub by_id: Vec<PathBuf>,
    /// by-path links to it.
    pub by_path: Vec<PathBuf>,
    /// USB serial.
    pub serial: Option<String>,
    /// Formats.
    pub formats: Vec<FormatListing>,
}

/// Cameras on one controller.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct ControllerGroup {
    /// The controller (PCI address) or `unknown`.
    pub controller: String,
    /// Link speed assumed for the budget, Mbit/s (None: unknown, counted as SuperSpeed).
    pub speed_mbps: Option<u32>,
    /// Isochronous bandwidth the cameras reserve, Mbit/s.
    pub reserved_mbps: f64,
    /// What the controller has, Mbit/s.
    pub budget_mbps: f64,
    /// A warning when over budget.
    pub warning: Option<String>,
    /// The cameras.
    pub cameras: Vec<CameraListing>,
}

fn links_in(dir: &Path) -> Vec<(PathBuf, PathBuf)> {
    let Ok(rd) = std::fs::read_dir(dir) else {
        return Vec::new();
    };
    let mut v: Vec<(PathBuf, PathBuf)> = rd
        .filter_map(|e| e.ok())
        .filter_map(|e| {
            let p = e.path();
            std::fs::canonicalize(&p).ok().map(|t| (p, t))
        })
        .collect();
    v.sort();
    v
}

fn fourcc_str(f: u32) -> String {
    f.to_le_bytes().iter().map(|&b| if b.is_ascii_graphic() { b as char } else { '?' }).collect()
}

/// Lists the capture devices under `dev_root` (`video*` nodes and `v4l/by-*` links).
pub fn list_cameras(dev_root: &Path, sys_root: &Path) -> Vec<CameraListing> {
    let by_id = links_in(&dev_root.join("v4l/by-id"));
    let by_path = links_in(&dev_root.join("v4l/by-path"));
    let mut nodes: Vec<PathBuf> = std::fs::read_dir(dev_root)
        .map(|rd| {
            rd.filter_map(|e| e.ok())
                .map(|e| e.path())
                .filter(|p| p.file_name().is_some_and(|n| n.to_string_lossy().starts_with("video")))
                .collect()
        })
        .unwrap_or_default();
    nodes.sort_by_key(|p| {
        let n = p.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
        n.trim_start_matches("video").parse::<u32>().unwrap_or(u32::MAX)
    });
    let mut out = Vec::new();
    for node in nodes {
        let Ok(canon) = std::fs::canonicalize(&node) else {
            continue;
        };
        let Ok(dev) = sys::Dev::open(&node) else {
            continue;
        };
        let Ok(caps) = dev.querycap() else { continue };
        if caps.device_caps & v4l::v4l_sys::V4L2_CAP_VIDEO_CAPTURE == 0 {
            continue; // uvcvideo's metadata node
        }
        let name = node.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
        let (controller, speed) = match topology::controller_from_sysfs(&name, sys_root) {
            Some((c, s)) => (Some(c), s),
            None => (topology::controller_of_bus_info(&caps.bus_info), None),
        };
        let ids: Vec<PathBuf> = by_id.iter().filter(|(_, t)| *t == canon).map(|(l, _)| l.clone()).collect();
        let paths: Vec<PathBuf> = by_path.iter().filter(|(_, t)| *t == canon).map(|(l, _)| l.clone()).collect();
        let serial = std::fs::read_to_string(sys_root.join("class/video4linux").join(&name).join("device/../serial"))
            .ok()
            .map(|s| s.trim().to_string())
            .or_else(|| {
                ids.iter().find_map(|l| {
                    l.file_name().and_then(|n| selector::serial_of_by_id(&n.to_string_lossy()).map(str::to_string))
                })
            });
        let mut formats = Vec::new();
        for (f, desc) in dev.enum_formats().unwrap_or_default() {
            let mut sizes = Vec::new();
            for (w, h) in dev.enum_sizes(f).unwrap_or_default() {
                let fps = dev
                    .enum_intervals(f, w, h)
                    .unwrap_or_default()
                    .into_iter()
                    .filter(|(n, _)| *n > 0)
                    .map(|(n, d)| d as f64 / n as f64)
                    .collect();
                sizes.push(SizeListing { width: w, height: h, fps });
            }
            formats.push(FormatListing { fourcc: fourcc_str(f), description: desc, sizes });
        }
        out.push(CameraListing {
            path: node,
            driver: caps.driver,
            card: caps.card,
            bus_info: caps.bus_info,
            controller,
            speed_mbps: speed,
            by_id: ids,
            by_path: paths,
            serial,
            formats,
        });
    }
    out
}

/// Groups cameras by controller and checks each controller's bandwidth.
pub fn group_by_controller(cams: Vec<CameraListing>) -> Vec<ControllerGroup> {
    let mut map: BTreeMap<String, Vec<CameraListing>> = BTreeMap::new();
    for c in cams {
        map.entry(c.controller.clone().unwrap_or_else(|| "unknown".into())).or_default().push(c);
    }
    map.into_iter()
        .map(|(controller, cameras)| {
            let speed = cameras.iter().filter_map(|c| c.speed_mbps).min();
            let reserved = cameras.len() as f64 * topology::reservation_mbps(speed);
            let budget = topology::budget_mbps(speed);
            let warning = topology::over_budget(cameras.len(), speed).then(|| {
                format!(
                    "WARNING: controller {controller} carries {} cameras reserving about {reserved:.0} Mbit/s of \
                     isochronous bandwidth but has about {budget:.0} Mbit/s; STREAMON will fail with ENOSPC \
                     (No space left on device). Move cameras onto other USB controllers.",
                    cameras.len()
                )
            });
            ControllerGroup {
                controller,
                speed_mbps: speed,
                reserved_mbps: reserved,
                budget_mbps: budget,
                warning,
                cameras,
            }
        })
        .collect()
}

/// Human-readable listing.
pub fn render(groups: &[ControllerGroup]) -> String {
    use std::fmt::Write;
    let mut s = String::new();
    if groups.is_empty() {
        s.push_str("no V4L2 capture devices found\n");
    }
    for g in groups {
        let speed = g.speed_mbps.map(|v| format!("{v} Mbit/s")).unwrap_or_else(|| "speed unknown".into());
        let _ = writeln!(
            s,
            "USB controller {} ({speed}): {} camera(s), ~{:.0} of ~{:.0} Mbit/s isochronous",
            g.controller,
            g.cameras.len(),
            g.reserved_mbps,
            g.budget_mbps
        );
        if let Some(w) = &g.warning {
            let _ = writeln!(s, "  {w}");
        }
        for c in &g.cameras {
            let _ = writeln!(s, "  {}  {} [{}]  bus {}", c.path.display(), c.card, c.driver, c.bus_info);
            let _ = writeln!(s, "    serial: {}", c.serial.as_deref().unwrap_or("-"));
            for l in c.by_id.iter().chain(&c.by_path) {
                let _ = writeln!(s, "    {}", l.display());
            }
            for f in &c.formats {
                let _ = writeln!(s, "    {} ({})", f.fourcc, f.description);
                for z in &f.sizes {
                    let fps: Vec<String> = z.fps.iter().map(|f| format!("{f:.0}")).collect();
                    let _ = writeln!(s, "      {}x{} @ {} fps", z.width, z.height, fps.join("/"));
                }
            }
        }
    }
    s
}
