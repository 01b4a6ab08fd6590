//! `gaitctl demo --fakecam`: the demo through the real V4L2 path, against
//! seven cameras emulated by `gait-fakecam` (FUSE) serving the synthetic
//! rig's frames.

use anyhow::{Context, Result, bail};
use std::io::BufRead;
use std::path::Path;
use std::process::{Child, Command, Stdio};

/// The shipped V4L2 rig.
const V4L2_RIG: &str = include_str!("../../../firmware-config/rig.toml");

/// The V4L2 rig file with its devices under `<out>/dev` (an empty
/// `[synthetic]` table is added for the demo's render cache setting).
pub fn v4l2_rig(out: &Path) -> Result<toml::Table> {
    let mut rig: toml::Table = toml::from_str(V4L2_RIG)?;
    let mut v = toml::Table::new();
    v.insert("dev_root".into(), toml::Value::String(out.join("dev").display().to_string()));
    rig.insert("v4l2".into(), toml::Value::Table(v));
    rig.entry("synthetic").or_insert_with(|| toml::Value::Table(toml::Table::new()));
    Ok(rig)
}

/// A running `gait-fakecam`, stopped (and its mount removed) on drop.
pub struct FakecamGuard {
    child: Child,
}

impl Drop for FakecamGuard {
    fn drop(&mut self) {
        if let Ok(None) = self.child.try_wait() {
            let pid = nix::unistd::Pid::from_raw(self.child.id() as i32);
            let _ = nix::sys::signal::kill(pid, nix::sys::signal::Signal::SIGTERM);
            let _ = self.child.wait();
        }
    }
}

/// Starts `gait-fakecam` (next to this gaitctl) for `config`, mounted at
/// `<out>/dev`, and waits until its cameras are up.
pub fn spawn(config: &Path, out: &Path) -> Result<FakecamGuard> {
    if let Err(why) = gaitrig::fakecam::fuse_available() {
        bail!("--fakecam needs FUSE: {why}");
    }
    let exe = std::env::current_exe().context("cannot find this program's path")?.with_file_name("gait-fakecam");
    let log_path = out.join("gait-fakecam.log");
    let log = std::fs::File::create(&log_path)?;
    println!(
        "starting gait-fakecam: seven emulated UVC cameras at {}; log: {}",
        out.join("dev").display(),
        log_path.display()
    );
    let mut child = Command::new(&exe)
        .arg("--config")
        .arg(config)
        .arg("--mount")
        .arg(out.join("dev"))
        .stdout(Stdio::piped())
        .stderr(log)
        .spawn()
        .with_context(|| format!("cannot start {}", exe.display()))?;
    let mut line = String::new();
    let stdout = child.stdout.take().context("no stdout from gait-fakecam")?;
    let mut guard = FakecamGuard { child };
    std::io::BufReader::new(stdout).read_line(&mut line)?;
    if !serde_json::from_str::<gaitrig::fakecam::Ready>(&line).is_ok_and(|r| r.ready) {
        let status = guard.child.wait()?;
        bail!("gait-fakecam did not start ({status}); see {}", log_path.display());
    }
    Ok(guard)
}
