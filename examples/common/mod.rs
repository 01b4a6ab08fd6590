//! What the benchmarks share: their command line, a gaitd of their own
//! (own socket, service prefix and scratch directory) started from the
//! built binary next to the example, and the raw point files they hand to
//! the Python baselines.

#![allow(dead_code)] // each benchmark uses part of it

use gaitrig::control::{Request, client};
use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

/// The value after `--name` on the command line.
pub fn arg(name: &str) -> Option<String> {
    let mut it = std::env::args();
    while let Some(a) = it.next() {
        if a == name {
            return it.next();
        }
    }
    None
}

/// `--config`, default the synthetic rig.
pub fn config_arg() -> PathBuf {
    arg("--config").map(PathBuf::from).unwrap_or_else(|| PathBuf::from("firmware-config/synthetic.toml"))
}

/// A benchmark's gaitd, shut down (and its scratch directory removed) by
/// [`BenchDaemon::shutdown`].
pub struct BenchDaemon {
    child: Child,
    /// The scratch directory (socket, log, files the benchmark writes).
    pub dir: PathBuf,
    /// Its control socket.
    pub socket: PathBuf,
    /// Its iceoryx2 service prefix.
    pub prefix: String,
}

impl BenchDaemon {
    /// A scratch directory for benchmark `name`, created.
    pub fn scratch(name: &str) -> std::io::Result<PathBuf> {
        let dir = std::env::temp_dir().join(format!("gaitrig-bench-{name}-{}", std::process::id()));
        std::fs::create_dir_all(&dir)?;
        Ok(dir)
    }

    /// Starts gaitd (`--gaitd`, default the one built next to this example)
    /// on `config` with `extra` arguments, and waits until it answers (its
    /// first run may render the synthetic rig).
    pub fn start(
        name: &str,
        dir: &Path,
        config: &Path,
        extra: &[&str],
    ) -> Result<BenchDaemon, Box<dyn std::error::Error>> {
        let exe = std::env::current_exe()?;
        let gaitd = arg("--gaitd")
            .map(PathBuf::from)
            .unwrap_or_else(|| exe.parent().and_then(|p| p.parent()).map(|p| p.join("gaitd")).unwrap_or_default());
        let socket = dir.join("gaitd.sock");
        let prefix = format!("gaitrig-bench-{name}-{}", std::process::id());
        let log_path = dir.join("gaitd.log");
        let log = std::fs::File::create(&log_path)?;
        let mut child = Command::new(&gaitd)
            .args(["--config", config.to_str().unwrap_or_default(), "--socket", socket.to_str().unwrap_or_default()])
            .args(["--service-prefix", &prefix])
            .args(extra)
            .stdout(Stdio::null())
            .stderr(log)
            .spawn()
            .map_err(|e| format!("cannot start {}: {e}", gaitd.display()))?;
        let t0 = Instant::now();
        while client::request(&socket, &Request::Status, Duration::from_secs(2)).is_err() {
            if child.try_wait()?.is_some() || t0.elapsed() > Duration::from_secs(1800) {
                let _ = child.kill();
                return Err(format!("gaitd did not start; see {}", log_path.display()).into());
            }
            std::thread::sleep(Duration::from_millis(200));
        }
        Ok(BenchDaemon { child, dir: dir.to_path_buf(), socket, prefix })
    }

    /// Sends one control request.
    pub fn request(
        &self,
        req: &Request,
        timeout: Duration,
    ) -> Result<gaitrig::control::Response, Box<dyn std::error::Error>> {
        Ok(client::request(&self.socket, req, timeout)?)
    }

    /// Shuts gaitd down, waits for it, and removes the scratch directory.
    pub fn shutdown(mut self) {
        let _ = client::request(&self.socket, &Request::Shutdown, Duration::from_secs(10));
        let _ = self.child.wait();
        let _ = std::fs::remove_dir_all(&self.dir);
    }
}

/// Writes points as raw little-endian f64 triples (`numpy.fromfile(path).reshape(-1, 3)`),
/// for the Open3D baselines.
pub fn write_f64(path: &Path, v: impl Iterator<Item = [f64; 3]>) -> std::io::Result<()> {
    let mut w = std::io::BufWriter::new(std::fs::File::create(path)?);
    for p in v {
        for c in p {
            w.write_all(&c.to_le_bytes())?;
        }
    }
    w.flush()
}
