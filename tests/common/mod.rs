//! Helpers shared by the integration tests: temporary rigs and daemons.
#![allow(dead_code, clippy::unwrap_used)]

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};
use std::time::{Duration, Instant};

/// The repository root.
pub fn repo(p: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join(p)
}

/// A render cache shared by all tests of this build.
pub fn cache_dir() -> PathBuf {
    Path::new(env!("CARGO_TARGET_TMPDIR")).join("synthetic-cache")
}

/// The synthetic rig config, with edits, written into `dir`.
pub fn write_rig(dir: &Path, edit: impl FnOnce(&mut toml::Table)) -> PathBuf {
    let text = std::fs::read_to_string(repo("firmware-config/synthetic.toml")).unwrap();
    let mut t: toml::Table = toml::from_str(&text).unwrap();
    if let Some(toml::Value::Table(s)) = t.get_mut("synthetic") {
        s.insert("cache_dir".into(), toml::Value::String(cache_dir().display().to_string()));
    }
    edit(&mut t);
    let path = dir.join("rig.toml");
    std::fs::write(&path, toml::to_string(&t).unwrap()).unwrap();
    path
}

/// Shrinks every camera's mode (fast to render, for control-path tests).
pub fn small_mode(t: &mut toml::Table, width: i64, height: i64, cameras: usize) {
    if let Some(toml::Value::Array(cams)) = t.get_mut("camera") {
        cams.truncate(cameras);
        for c in cams {
            if let Some(toml::Value::Table(m)) = c.get_mut("mode") {
                m.insert("width".into(), toml::Value::Integer(width));
                m.insert("height".into(), toml::Value::Integer(height));
            }
        }
    }
}

/// A unique iceoryx2 prefix for a test.
pub fn prefix(name: &str) -> String {
    format!("gaitrig-test-{name}-{}", std::process::id())
}

/// A running gaitd, killed on drop.
pub struct Gaitd {
    pub child: Child,
    pub socket: PathBuf,
    pub prefix: String,
    pub log: PathBuf,
}

impl Gaitd {
    /// Starts gaitd on `config` and waits until it answers.
    pub fn spawn(dir: &Path, config: &Path, prefix: &str) -> Gaitd {
        let socket = dir.join("gaitd.sock");
        let log = dir.join("gaitd.log");
        let child = Command::new(env!("CARGO_BIN_EXE_gaitd"))
            .arg("--config")
            .arg(config)
            .arg("--socket")
            .arg(&socket)
            .arg("--service-prefix")
            .arg(prefix)
            .stdout(Stdio::null())
            .stderr(std::fs::File::create(&log).unwrap())
            .spawn()
            .unwrap();
        let mut d = Gaitd { child, socket, prefix: prefix.to_string(), log };
        d.wait_ready();
        d
    }

    fn wait_ready(&mut self) {
        let t0 = Instant::now();
        loop {
            if let Some(st) = self.child.try_wait().unwrap() {
                panic!("gaitd exited early ({st}): {}", std::fs::read_to_string(&self.log).unwrap_or_default());
            }
            if self.socket.exists() && gaitctl(&["--socket", self.socket.to_str().unwrap(), "status"]).status.success()
            {
                return;
            }
            assert!(t0.elapsed() < Duration::from_secs(900), "gaitd not ready after 15 minutes");
            std::thread::sleep(Duration::from_millis(100));
        }
    }

    /// Runs gaitctl against this daemon.
    pub fn ctl(&self, args: &[&str]) -> Output {
        let mut a = vec!["--socket", self.socket.to_str().unwrap()];
        a.extend_from_slice(args);
        gaitctl(&a)
    }

    /// `gaitctl status --json` against this daemon, read as the typed status.
    pub fn status_json(&self) -> gaitrig::daemon::Status {
        let o = self.ctl(&["status", "--json"]);
        assert!(o.status.success(), "{}", text(&o));
        serde_json::from_slice(&o.stdout).unwrap_or_else(|e| panic!("gaitctl status --json: {e}: {}", text(&o)))
    }

    /// Asks the daemon to exit and waits for it.
    pub fn shutdown(mut self) -> std::process::ExitStatus {
        let _ = self.ctl(&["shutdown"]);
        let t0 = Instant::now();
        loop {
            if let Some(st) = self.child.try_wait().unwrap() {
                return st;
            }
            assert!(t0.elapsed() < Duration::from_secs(30), "gaitd did not exit");
            std::thread::sleep(Duration::from_millis(50));
        }
    }
}

impl Drop for Gaitd {
    fn drop(&mut self) {
        if let Ok(None) = self.child.try_wait() {
            let _ = self.child.kill();
            let _ = self.child.wait();
        }
    }
}

/// Runs gaitctl.
pub fn gaitctl(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_gaitctl")).args(args).output().unwrap()
}

/// Stdout and stderr as text.
pub fn text(o: &Output) -> String {
    format!("{}{}", String::from_utf8_lossy(&o.stdout), String::from_utf8_lossy(&o.stderr))
}

/// Every `.csv` file under `dir` (recursively), sorted.
pub fn csv_files(dir: &Path) -> Vec<PathBuf> {
    let mut out = Vec::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).unwrap().flatten() {
            let p = e.path();
            if p.is_dir() {
                stack.push(p);
            } else if p.extension().is_some_and(|x| x == "csv") {
                out.push(p);
            }
        }
    }
    out.sort();
    out
}

/// What `pandas.read_csv(path)` (default arguments) makes of each file:
/// its column names and row count. `None` (with a note) when
/// `GAITRIG_SKIP_PYTHON` is set.
pub fn pandas_read(files: &[PathBuf]) -> Option<Vec<(Vec<String>, usize)>> {
    if std::env::var_os("GAITRIG_SKIP_PYTHON").is_some() {
        eprintln!("SKIPPED: the pandas check (GAITRIG_SKIP_PYTHON is set)");
        return None;
    }
    let script = "import json, sys\nimport pandas as pd\nout = []\nfor p in sys.argv[1:]:\n    df = pd.read_csv(p)\n    out.append([[str(c) for c in df.columns], int(len(df))])\nprint(json.dumps(out))\n";
    let o = Command::new("python3")
        .arg("-c")
        .arg(script)
        .args(files)
        .output()
        .expect("python3 (with pandas: tools/lib/deps.sh installs it)");
    assert!(o.status.success(), "pandas could not read the CSVs: {}", String::from_utf8_lossy(&o.stderr));
    let v: Vec<(Vec<String>, usize)> = serde_json::from_slice(&o.stdout).unwrap();
    Some(v)
}

/// Checks every CSV under `dir` with pandas: the header is the first line
/// (no `#` column), each file's columns are `expect(name)` where that knows
/// the file, and its row count is its line count less the header.
pub fn check_csvs_with_pandas(dir: &Path, expect: &dyn Fn(&str) -> Option<Vec<String>>) -> usize {
    let files = csv_files(dir);
    assert!(!files.is_empty(), "no CSV under {}", dir.display());
    let Some(read) = pandas_read(&files) else { return 0 };
    for (f, (cols, rows)) in files.iter().zip(&read) {
        let text = std::fs::read_to_string(f).unwrap();
        let header: Vec<String> = text.lines().next().unwrap_or("").split(',').map(|s| s.trim().to_string()).collect();
        assert!(!text.starts_with('#'), "{} opens with a # line", f.display());
        assert_eq!(cols, &header, "pandas' columns of {}", f.display());
        let name = f.file_name().unwrap().to_string_lossy().to_string();
        if let Some(want) = expect(&name) {
            assert_eq!(cols, &want, "columns of {}", f.display());
        }
        assert_eq!(*rows, text.lines().count() - 1, "pandas' rows of {}", f.display());
        eprintln!("pandas reads {}: {} columns, {rows} rows", f.display(), cols.len());
    }
    files.len()
}
