//! USB topology: which controller each camera hangs off, how much isochronous
//! bandwidth that controller has, and what to say when STREAMON hits ENOSPC.
//!
//! The controller comes from sysfs (`/sys/class/video4linux/<videoN>/device`
//! resolves to `.../<pci address>/usbB/B-P/B-P:1.0`: the component before
//! `usbB` is the controller) or, where there is no sysfs entry (emulated
//! cameras), from the bus info uvcvideo reports (`usb-<pci address>-<port>`).
//!
//! Bandwidth model (approximate; the kernel's ENOSPC is the ground truth): a
//! Kiyo-Pro-class camera reserves its largest isochronous alternate setting in
//! MJPEG at any resolution: 3 x 1024 B per 125 µs microframe on a high-speed
//! (USB 2) link, 196.6 Mbit/s, and 24 KiB per microframe on SuperSpeed,
//! 1572.9 Mbit/s. Periodic transfers may use 80 % of a high-speed bus
//! (384 Mbit/s) and about 90 % of SuperSpeed's 4 Gbit/s payload rate
//! (3600 Mbit/s). So one such camera fits on a USB 2 controller and two on a
//! USB 3 one. Unknown speeds count as SuperSpeed.
//!
//! ```
//! use gaitrig_capture::v4l2::topology::{controller_of_bus_info, over_budget};
//! assert_eq!(controller_of_bus_info("usb-0000:00:14.0-3.2").as_deref(), Some("0000:00:14.0"));
//! assert!(!over_budget(2, Some(5000)));
//! assert!(over_budget(3, Some(5000)));
//! assert!(over_budget(2, Some(480)));
//! ```

use std::path::Path;

/// The controller in a uvcvideo bus info string `usb-<controller>-<port path>`.
pub fn controller_of_bus_info(bus_info: &str) -> Option<String> {
    let rest = bus_info.strip_prefix("usb-")?;
    let cut = rest.rfind('-')?;
    let c = &rest[..cut];
    (!c.is_empty()).then(|| c.to_string())
}

/// The controller and link speed (Mbit/s) of a video node from sysfs, if it has an entry.
pub fn controller_from_sysfs(video_name: &str, sys_root: &Path) -> Option<(String, Option<u32>)> {
    let dev = std::fs::canonicalize(sys_root.join("class/video4linux").join(video_name).join("device")).ok()?;
    let comps: Vec<String> = dev.components().map(|c| c.as_os_str().to_string_lossy().into_owned()).collect();
    let usb = comps.iter().position(|c| c.starts_with("usb") && c[3..].chars().all(|d| d.is_ascii_digit()))?;
    let controller = comps.get(usb.checked_sub(1)?)?.clone();
    // The interface's parent directory is the USB device, which has `speed`.
    let speed = dev
        .parent()
        .and_then(|p| std::fs::read_to_string(p.join("speed")).ok())
        .and_then(|s| s.trim().parse::<f64>().ok())
        .map(|s| s as u32);
    Some((controller, speed))
}

/// Isochronous bandwidth one Kiyo-Pro-class camera reserves, Mbit/s.
pub fn reservation_mbps(speed_mbps: Option<u32>) -> f64 {
    match speed_mbps {
        Some(s) if s <= 480 => 3.0 * 1024.0 * 8.0 * 8000.0 / 1e6,
        _ => 24.0 * 1024.0 * 8.0 * 8000.0 / 1e6,
    }
}

/// Periodic (isochronous) bandwidth a controller has, Mbit/s.
pub fn budget_mbps(speed_mbps: Option<u32>) -> f64 {
    match speed_mbps {
        Some(s) if s <= 12 => 0.9 * 12.0,
        Some(s) if s <= 480 => 0.8 * 480.0,
        _ => 0.9 * 4000.0,
    }
}

/// Whether `cameras` Kiyo-class cameras overload a controller of this speed.
pub fn over_budget(cameras: usize, speed_mbps: Option<u32>) -> bool {
    cameras as f64 * reservation_mbps(speed_mbps) > budget_mbps(speed_mbps)
}

/// The plain-words message for ENOSPC at STREAMON. `sharing` lists the
/// other cameras on the same controller (label, bus info).
pub fn enospc_message(
    camera: &str,
    controller: Option<&str>,
    mode: &str,
    sharing: &[(String, String)],
    path: &Path,
) -> String {
    let ctl = controller.unwrap_or("(unknown: no sysfs entry and no USB bus info)");
    let others = if sharing.is_empty() {
        "no other camera of this rig is known to share it, so check other USB devices on it".to_string()
    } else {
        format!(
            "it is shared with {}",
            sharing.iter().map(|(l, b)| format!("{l} ({b})")).collect::<Vec<_>>().join(", ")
        )
    };
    format!(
        "camera {camera}: STREAMON failed with ENOSPC (No space left on device): not enough USB bandwidth. \
         USB controller {ctl} cannot reserve isochronous bandwidth for this camera's {mode} stream; {others}. \
         Kiyo-Pro-class cameras reserve their largest isochronous setting in MJPEG at any resolution, so only one \
         or two fit on one controller. Move cameras onto different USB controllers (other root ports, or a PCIe \
         USB 3 card); `gaitctl cameras` shows which cameras share which controller: {}",
        path.display()
    )
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn bus_info_parsing() {
        assert_eq!(controller_of_bus_info("usb-0000:03:00.0-1").as_deref(), Some("0000:03:00.0"));
        assert_eq!(controller_of_bus_info("usb-xhci-hcd.0.auto-1.1").as_deref(), Some("xhci-hcd.0.auto"));
        assert_eq!(controller_of_bus_info("platform:vivid-000"), None);
        assert_eq!(controller_of_bus_info("usb--1"), None);
    }

    #[test]
    fn sysfs_walk_finds_controller_and_speed() {
        let d = tempfile::tempdir().unwrap();
        let sys = d.path();
        let intf = sys.join("devices/pci0000:00/0000:00:14.0/usb2/2-1/2-1:1.0");
        std::fs::create_dir_all(intf.join("video4linux/video0")).unwrap();
        std::fs::write(sys.join("devices/pci0000:00/0000:00:14.0/usb2/2-1/speed"), "5000\n").unwrap();
        std::fs::create_dir_all(sys.join("class/video4linux/video0")).unwrap();
        std::os::unix::fs::symlink(&intf, sys.join("class/video4linux/video0/device")).unwrap();
        assert_eq!(controller_from_sysfs("video0", sys), Some(("0000:00:14.0".to_string(), Some(5000))));
        assert_eq!(controller_from_sysfs("video9", sys), None);
    }

    #[test]
    fn enospc_message_says_what_and_what_to_do() {
        let m = enospc_message(
            "cam3",
            Some("0000:00:14.0"),
            "1920x1080 MJPG @ 60 fps",
            &[("cam0".into(), "usb-0000:00:14.0-1".into())],
            Path::new("/dev/v4l/by-id/x"),
        );
        assert!(m.contains("USB bandwidth") && m.contains("cam0 (usb-0000:00:14.0-1)") && m.contains("0000:00:14.0"));
        assert!(m.ends_with("/dev/v4l/by-id/x"));
    }
}
