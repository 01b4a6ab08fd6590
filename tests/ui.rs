//! The operator's screen (`gaitui`) against a real gaitd, in a real headless
//! browser (Debian's chromium driven through chromedriver's W3C WebDriver):
//! the page loads, the seven previews change, start/record/stop from the page
//! reach gaitd, an unplugged emulated camera turns red, the page recovers
//! after gaitd dies and comes back; and the security rules over raw HTTP and
//! from another site's page in the browser.
//!
//! chromium and chromium-driver come from tools/lib/deps.sh.
#![allow(clippy::unwrap_used)]

mod common;

use common::*;
use fantoccini::{Client, ClientBuilder, Locator};
use gaitrig::ui::overlay::{self, Overlay, Shape};
use serde_json::Value;
use std::io::{Read, Write};
use std::net::{SocketAddr, TcpStream};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

// ---------------------------------------------------------------- gaitui --

/// A running gaitui with its own settings, token and overlay socket.
struct Ui {
    child: Child,
    addr: SocketAddr,
    log: PathBuf,
    token: String,
    overlay: PathBuf,
    recordings: PathBuf,
}

impl Ui {
    fn spawn(dir: &Path, socket: &Path, rig: &Path, listen: &str) -> Ui {
        let token_file = dir.join("ui.token");
        let token = gaitrig::ui::auth::create_token_file(&token_file, None).unwrap().secret().to_string();
        let recordings = dir.join("recordings");
        std::fs::create_dir_all(&recordings).unwrap();
        let overlay = dir.join("overlay.sock");
        let settings = dir.join("ui.toml");
        std::fs::write(
            &settings,
            format!(
                "version = 1\nlisten = \"{listen}\"\ntoken_file = \"{}\"\nrecordings_dir = \"{}\"\noverlay_socket = \"{}\"\n",
                token_file.display(),
                recordings.display(),
                overlay.display()
            ),
        )
        .unwrap();
        let log = dir.join("gaitui.log");
        let child = Command::new(env!("CARGO_BIN_EXE_gaitui"))
            .arg("--settings")
            .arg(&settings)
            .arg("--config")
            .arg(rig)
            .arg("--socket")
            .arg(socket)
            .env("GAITRIG_LOG", "info")
            .env("NO_COLOR", "1")
            .env_remove("JOURNAL_STREAM")
            .stdout(Stdio::null())
            .stderr(std::fs::File::create(&log).unwrap())
            .spawn()
            .unwrap();
        let mut ui = Ui { child, addr: "127.0.0.1:0".parse().unwrap(), log, token, overlay, recordings };
        let t0 = Instant::now();
        loop {
            let text = ui.log_text();
            if let Some(rest) = text.split("screen is at http://").nth(1) {
                let a: SocketAddr = rest.split('/').next().unwrap().parse().unwrap();
                ui.addr = SocketAddr::from(([127, 0, 0, 1], a.port()));
                return ui;
            }
            if let Some(st) = ui.child.try_wait().unwrap() {
                panic!("gaitui exited ({st}): {text}");
            }
            assert!(t0.elapsed() < Duration::from_secs(30), "gaitui did not start: {text}");
            std::thread::sleep(Duration::from_millis(50));
        }
    }

    fn log_text(&self) -> String {
        std::fs::read_to_string(&self.log).unwrap_or_default()
    }

    fn url(&self) -> String {
        format!("http://127.0.0.1:{}/", self.addr.port())
    }

    fn login_url(&self) -> String {
        format!("{}#token={}", self.url(), self.token)
    }
}

impl Drop for Ui {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

fn status(d: &Gaitd) -> Value {
    let o = d.ctl(&["status", "--json"]);
    assert!(o.status.success(), "{}", text(&o));
    serde_json::from_slice(&o.stdout).unwrap()
}

fn wait_status(d: &Gaitd, what: &str, within: Duration, ok: impl Fn(&Value) -> bool) -> Value {
    let t0 = Instant::now();
    loop {
        let s = status(d);
        if ok(&s) {
            return s;
        }
        assert!(t0.elapsed() < within, "gaitd never showed {what}: {s}");
        std::thread::sleep(Duration::from_millis(100));
    }
}

// ---------------------------------------------------------------- browser --

/// Headless chromium under chromedriver, with a fresh profile.
struct Browser {
    rt: tokio::runtime::Runtime,
    client: Option<Client>,
    driver: Child,
    _profile: tempfile::TempDir,
}

fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port()
}

impl Browser {
    fn open() -> Browser {
        for exe in ["/usr/bin/chromium", "/usr/bin/chromedriver"] {
            assert!(
                Path::new(exe).exists(),
                "{exe} is missing: install Debian's chromium and chromium-driver (tools/lib/deps.sh does)"
            );
        }
        let port = free_port();
        let driver = Command::new("/usr/bin/chromedriver")
            .arg(format!("--port={port}"))
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .unwrap();
        let profile = tempfile::tempdir().unwrap();
        let rt = tokio::runtime::Builder::new_current_thread().enable_all().build().unwrap();
        let caps: serde_json::Map<String, Value> = serde_json::from_value(serde_json::json!({
            "browserName": "chrome",
            "goog:chromeOptions": {
                "binary": "/usr/bin/chromium",
                "args": [
                    "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                    "--disable-background-networking", "--disable-component-update", "--disable-sync",
                    "--disable-dev-shm-usage", "--window-size=1600,1000",
                    format!("--user-data-dir={}", profile.path().display()),
                ]
            }
        }))
        .unwrap();
        let url = format!("http://127.0.0.1:{port}");
        let t0 = Instant::now();
        let client = loop {
            let connector = hyper_util::client::legacy::connect::HttpConnector::new();
            match rt.block_on(ClientBuilder::new(connector).capabilities(caps.clone()).connect(&url)) {
                Ok(c) => break c,
                Err(e) => {
                    assert!(t0.elapsed() < Duration::from_secs(60), "chromedriver did not start a session: {e}");
                    std::thread::sleep(Duration::from_millis(200));
                }
            }
        };
        Browser { rt, client: Some(client), driver, _profile: profile }
    }

    fn c(&self) -> &Client {
        self.client.as_ref().unwrap()
    }

    fn goto(&self, url: &str) {
        self.rt.block_on(self.c().goto(url)).unwrap();
    }

    fn js(&self, script: &str) -> Value {
        self.rt.block_on(self.c().execute(script, vec![])).unwrap()
    }

    /// Evaluates `expr` until it is truthy; returns its value.
    fn wait(&self, expr: &str, within: Duration, what: &str) -> Value {
        let t0 = Instant::now();
        loop {
            let v = self.js(&format!("try {{ return ({expr}); }} catch (e) {{ return null; }}"));
            let truthy = match &v {
                Value::Null => false,
                Value::Bool(b) => *b,
                Value::Number(n) => n.as_f64() != Some(0.0),
                Value::String(s) => !s.is_empty(),
                _ => true,
            };
            if truthy {
                return v;
            }
            if t0.elapsed() > within {
                let dump = self.js("return document.body ? document.body.innerText : ''");
                panic!("the page never showed {what} ({expr} = {v}); page:\n{dump}");
            }
            std::thread::sleep(Duration::from_millis(100));
        }
    }

    fn click(&self, css: &str) {
        let e = self.rt.block_on(self.c().find(Locator::Css(css))).unwrap();
        self.rt.block_on(e.click()).unwrap();
    }

    fn type_into(&self, css: &str, text: &str) {
        let e = self.rt.block_on(self.c().find(Locator::Css(css))).unwrap();
        self.rt.block_on(e.clear()).unwrap();
        self.rt.block_on(e.send_keys(text)).unwrap();
    }

    fn screenshot(&self) -> Vec<u8> {
        self.rt.block_on(self.c().screenshot()).unwrap()
    }
}

impl Drop for Browser {
    fn drop(&mut self) {
        if let Some(c) = self.client.take() {
            let _ = self.rt.block_on(c.close());
        }
        let _ = self.driver.kill();
        let _ = self.driver.wait();
    }
}

/// Every tile's preview pixels (at their natural size), kept in the page as
/// `window.__snap[name]`; returns the natural sizes.
const SNAPSHOT: &str = r#"
window.__snap = window.__snap || {};
const out = [];
for (const t of document.querySelectorAll('.tile')) {
  const img = t.querySelector('img');
  if (!img.complete || !img.naturalWidth) { out.push(null); continue; }
  const c = document.createElement('canvas');
  c.width = img.naturalWidth; c.height = img.naturalHeight;
  const x = c.getContext('2d');
  x.drawImage(img, 0, 0);
  out.push(x.getImageData(0, 0, c.width, c.height).data);
}
window.__snap[arguments_name] = out;
return out.map((d) => d ? d.length : 0);
"#;

fn snapshot(b: &Browser, name: &str) -> Vec<u64> {
    let v = b.js(&SNAPSHOT.replace("arguments_name", &format!("{name:?}")));
    v.as_array().unwrap().iter().map(|x| x.as_u64().unwrap_or(0)).collect()
}

/// [`snapshot`] again until every tile had a decoded image (a tile may be
/// between two frames), at most 10 s.
fn snapshot_all(b: &Browser, name: &str) -> Vec<u64> {
    let t0 = Instant::now();
    loop {
        let sizes = snapshot(b, name);
        if sizes.iter().all(|&n| n > 0) || t0.elapsed() > Duration::from_secs(10) {
            return sizes;
        }
        std::thread::sleep(Duration::from_millis(100));
    }
}

/// Mean absolute difference per channel between two snapshots' tiles `i`
/// and `j` (grey levels, 0..255).
fn snapshot_diff(b: &Browser, a: &str, i: usize, z: &str, j: usize) -> f64 {
    let v = b.js(&format!(
        r#"const p = window.__snap[{a:?}][{i}], q = window.__snap[{z:?}][{j}];
           if (!p || !q || p.length !== q.length) return -1;
           let s = 0, n = 0;
           for (let k = 0; k < p.length; k++) {{ if (k % 4 === 3) continue; s += Math.abs(p[k] - q[k]); n++; }}
           return s / n;"#
    ));
    v.as_f64().unwrap()
}

fn seven_camera_rig(dir: &Path) -> PathBuf {
    write_rig(dir, |t| small_mode(t, 320, 180, 7))
}

// ------------------------------------------------------------------ tests --

#[test]
fn the_page_shows_seven_live_previews_and_starts_records_and_stops_the_rig() {
    let dir = tempfile::tempdir().unwrap();
    let rig = seven_camera_rig(dir.path());
    let d = Gaitd::spawn(dir.path(), &rig, &prefix("ui-page"));
    let ui = Ui::spawn(dir.path(), &d.socket, &rig, "127.0.0.1:0");
    let b = Browser::open();
    b.goto(&ui.login_url());
    b.wait("document.querySelectorAll('.tile').length === 7", Duration::from_secs(20), "seven tiles");
    b.wait("document.getElementById('daemon').dataset.state === 'up'", Duration::from_secs(20), "gaitd up");
    b.wait("!document.getElementById('start').disabled", Duration::from_secs(20), "an enabled Start (logged in)");
    let names: Vec<String> = (0..7).map(|i| format!("cam{i}")).collect();
    let shown = b.js("return [...document.querySelectorAll('.tile .name')].map((e) => e.textContent)");
    assert_eq!(shown, serde_json::json!(names));
    assert_eq!(status(&d)["capturing"], false);

    // Start from the page.
    b.click("#start");
    wait_status(&d, "capturing", Duration::from_secs(30), |s| s["capturing"] == true);
    b.wait(
        "[...document.querySelectorAll('.tile')].every((t) => +t.dataset.frames >= 3)",
        Duration::from_secs(30),
        "previews on every tile",
    );
    // The previews change over time, and each camera shows its own view.
    let sizes = snapshot_all(&b, "a");
    let bad = b.js("return [...document.querySelectorAll('.tile')].map((t) => +(t.dataset.bad || 0))");
    assert!(sizes.iter().all(|&n| n == 320 * 180 * 4), "natural preview sizes: {sizes:?}, undecodable frames: {bad}");
    let seq_a = b.js("return [...document.querySelectorAll('.tile')].map((t) => t.dataset.seq)");
    b.wait(
        &format!("(() => {{ const a = {seq_a}; return [...document.querySelectorAll('.tile')].every((t, i) => t.dataset.seq !== a[i]); }})()"),
        Duration::from_secs(10),
        "a newer frame on every tile",
    );
    snapshot_all(&b, "b");
    let seq_b = b.js("return [...document.querySelectorAll('.tile')].map((t) => t.dataset.seq)");
    for i in 0..7 {
        let moved = snapshot_diff(&b, "a", i, "b", i);
        assert!(moved > 0.05, "cam{i}: a newer frame shows the same picture (mean diff {moved})");
        assert_ne!(seq_a[i], seq_b[i], "cam{i}: same frame sequence");
    }
    for i in 0..7 {
        for j in (i + 1)..7 {
            let d = snapshot_diff(&b, "b", i, "b", j);
            assert!(d > 1.0, "cam{i} and cam{j} show the same picture (mean diff {d})");
        }
    }
    // Health, rates and the rest of each tile.
    b.wait(
        "[...document.querySelectorAll('.tile')].every((t) => t.dataset.state === 'streaming' && ['green', 'amber'].includes(t.dataset.health))",
        Duration::from_secs(20),
        "every camera streaming, green or amber (an unaligned phase is amber)",
    );
    let fps = b.js("return [...document.querySelectorAll('.tile .fps')].map((e) => e.textContent)");
    for f in fps.as_array().unwrap() {
        assert!(f.as_str().unwrap().ends_with("/ 60"), "fps shows measured / target: {f}");
    }
    let tiles = b.js("return [...document.querySelectorAll('.tile')].map((t) => [t.dataset.health, t.querySelector('.reason').textContent])");
    for t in tiles.as_array().unwrap() {
        let (colour, reason) = (t[0].as_str().unwrap(), t[1].as_str().unwrap());
        match colour {
            "green" => assert!(reason.starts_with("streaming at"), "{t}"),
            _ => assert!(
                reason.contains("off the rig tick") || reason.contains("below its target") || reason.contains("lost"),
                "amber says why: {t}"
            ),
        }
    }
    let cal = b.js("return document.querySelector('.tile .calibration').textContent");
    assert!(cal.as_str().unwrap().contains("not calibrated"), "{cal}");

    // An overlay from another process is drawn when switched on.
    let board = Overlay {
        version: overlay::OVERLAY_VERSION,
        camera: "cam0".into(),
        source: "calibration".into(),
        width: 320,
        height: 180,
        sequence: None,
        shape: Shape::Board {
            found: true,
            cols: 3,
            rows: 2,
            corners: vec![[100.0, 60.0], [140.0, 60.0], [180.0, 60.0], [100.0, 100.0], [140.0, 100.0], [180.0, 100.0]],
        },
    };
    b.click("#overlays");
    let t0 = Instant::now();
    loop {
        overlay::send(&ui.overlay, &board).unwrap();
        let kind = b.js("return document.querySelector('.tile').dataset.overlay");
        if kind == "board" {
            break;
        }
        assert!(t0.elapsed() < Duration::from_secs(10), "the overlay was never drawn (data-overlay {kind})");
        std::thread::sleep(Duration::from_millis(200));
    }
    let drawn = b.js(
        "const c = document.querySelector('.tile canvas'); const d = c.getContext('2d').getImageData(0, 0, c.width, c.height).data;
         let n = 0; for (let k = 3; k < d.length; k += 4) if (d[k] > 0) n++; return n;",
    );
    assert!(drawn.as_u64().unwrap() > 50, "overlay pixels drawn: {drawn}");

    // Record from the page: gaitd restarts the run with a recording.
    b.type_into("#record-name", "trial-ui");
    b.click("#record");
    let s = wait_status(&d, "a recording", Duration::from_secs(30), |s| s["recording"].is_string());
    let file = PathBuf::from(s["recording"].as_str().unwrap());
    assert_eq!(file, ui.recordings.join("trial-ui.mcap"));
    b.wait("!document.getElementById('recording').hidden", Duration::from_secs(10), "the recording panel");
    b.wait(
        "+document.getElementById('rec-frames').textContent.split(' ')[0] > 100",
        Duration::from_secs(20),
        "frames written",
    );
    let size = b.wait("document.getElementById('rec-size').textContent", Duration::from_secs(5), "size");
    assert!(size.as_str().unwrap().contains("B"), "{size}");
    b.wait("document.getElementById('rec-free').textContent.endsWith('B')", Duration::from_secs(5), "free disk");
    b.wait("/\\d:\\d\\d/.test(document.getElementById('rec-left').textContent)", Duration::from_secs(10), "time left");
    assert_eq!(b.js("return document.getElementById('rec-name').textContent"), "trial-ui.mcap");
    // Overlays are off while recording.
    b.wait("document.getElementById('overlays').disabled", Duration::from_secs(5), "overlays disabled");
    overlay::send(&ui.overlay, &board).unwrap();
    std::thread::sleep(Duration::from_millis(800));
    assert_eq!(b.js("return document.querySelector('.tile').dataset.overlay"), "none");
    if let Some(p) = std::env::var_os("GAITRIG_UI_SCREENSHOT") {
        std::fs::write(p, b.screenshot()).unwrap();
    }
    let png = b.screenshot();
    assert_eq!(&png[..8], b"\x89PNG\r\n\x1a\n");

    // Stop from the page.
    b.click("#stop");
    wait_status(&d, "stopped", Duration::from_secs(30), |s| s["capturing"] == false);
    b.wait("document.getElementById('capture').dataset.state === 'stopped'", Duration::from_secs(10), "stopped");
    b.wait("document.getElementById('recording').hidden", Duration::from_secs(10), "no recording panel");
    let o = d.ctl(&["inspect", "--json", file.to_str().unwrap()]);
    assert!(o.status.success(), "{}", text(&o));
    let inspect: Value = serde_json::from_slice(&o.stdout).unwrap();
    assert!(inspect.to_string().contains("cam6"), "{inspect}");
    // Every request was logged with its peer.
    let log = ui.log_text();
    assert!(log.contains("peer=127.0.0.1:") && log.contains("path=/api/start"), "{log}");
    assert_eq!(d.shutdown().code(), Some(0));
}

/// The shipped V4L2 rig file pointed at an emulator's mount (as tests/v4l2.rs).
fn v4l2_rig(dir: &Path, dev_root: &Path, cameras: usize) -> PathBuf {
    let text = std::fs::read_to_string(repo("firmware-config/rig.toml")).unwrap();
    let mut t: toml::Table = toml::from_str(&text).unwrap();
    let mut v = toml::Table::new();
    v.insert("dev_root".into(), toml::Value::String(dev_root.display().to_string()));
    t.insert("v4l2".into(), toml::Value::Table(v));
    let mut s = toml::Table::new();
    s.insert("cache_dir".into(), toml::Value::String(cache_dir().display().to_string()));
    t.insert("synthetic".into(), toml::Value::Table(s));
    small_mode(&mut t, 320, 240, cameras);
    let path = dir.join("rig.toml");
    std::fs::write(&path, toml::to_string(&t).unwrap()).unwrap();
    path
}

#[test]
fn a_camera_unplugged_in_the_emulator_turns_red_on_the_page_and_green_again_when_back() {
    use gaitrig::fakecam::feed::{FrameFeed, PatternFeed, SyntheticFeed};
    use gaitrig::fakecam::{Fakecam, fuse_available};
    if let Err(why) = fuse_available() {
        eprintln!("SKIPPED: needs FUSE for the emulated cameras: {why}");
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let rig = v4l2_rig(dir.path(), &dir.path().join("dev"), 3);
    let cfg = gaitrig::config::load(&rig).unwrap();
    let mut feeds: Vec<Option<Box<dyn FrameFeed>>> =
        SyntheticFeed::for_rig(&cfg).unwrap().into_iter().map(|f| Some(Box::new(f) as Box<dyn FrameFeed>)).collect();
    let cam = Fakecam::mount(
        &cfg.v4l2.dev_root,
        gaitrig::fakecam::specs_for_rig(&cfg, 1),
        |i| feeds[i].take().unwrap_or_else(|| Box::new(PatternFeed::default())),
        std::sync::Arc::new(gaitrig::clock::SystemClock),
    )
    .unwrap();
    let d = Gaitd::spawn(dir.path(), &rig, &prefix("ui-unplug"));
    let ui = Ui::spawn(dir.path(), &d.socket, &rig, "127.0.0.1:0");
    let b = Browser::open();
    b.goto(&ui.url());
    b.wait("document.querySelectorAll('.tile').length === 3", Duration::from_secs(20), "three tiles");
    assert!(d.ctl(&["start"]).status.success());
    let all_streaming = "[...document.querySelectorAll('.tile')].every((t) => t.dataset.state === 'streaming' && !t.querySelector('.reason').textContent.includes('camera gone'))";
    b.wait(all_streaming, Duration::from_secs(20), "every camera streaming");
    // The exposure as the rig file sets it (manual, 8 ms).
    let exposure = b.js("return document.querySelector('.tile .exposure').textContent");
    assert_eq!(exposure, "8.0 ms (manual)");
    cam.command("1 unplug").unwrap();
    b.wait("document.querySelectorAll('.tile')[1].dataset.health === 'red'", Duration::from_secs(10), "cam1 red");
    let reason = b.js("return document.querySelectorAll('.tile')[1].querySelector('.reason').textContent");
    let reason = reason.as_str().unwrap();
    assert!(reason.contains("camera gone") && reason.contains("ENODEV"), "{reason}");
    assert_eq!(b.js("return document.querySelectorAll('.tile')[1].dataset.state"), "lost");
    for i in [0, 2] {
        let s = b.js(&format!("return document.querySelectorAll('.tile')[{i}].dataset.state"));
        assert_eq!(s, "streaming", "cam{i} keeps streaming");
    }
    cam.command("1 replug").unwrap();
    b.wait(
        "document.querySelectorAll('.tile')[1].dataset.state === 'streaming' && document.querySelectorAll('.tile')[1].dataset.health !== 'grey' && !document.querySelectorAll('.tile')[1].querySelector('.reason').textContent.includes('camera gone')",
        Duration::from_secs(20),
        "cam1 streaming again",
    );
    assert!(d.ctl(&["stop"]).status.success());
    assert_eq!(d.shutdown().code(), Some(0));
}

#[test]
fn the_page_recovers_by_itself_after_gaitd_dies_and_comes_back() {
    let dir = tempfile::tempdir().unwrap();
    let rig = write_rig(dir.path(), |t| small_mode(t, 320, 180, 3));
    let pfx = prefix("ui-restart");
    let mut d = Gaitd::spawn(dir.path(), &rig, &pfx);
    let ui = Ui::spawn(dir.path(), &d.socket, &rig, "127.0.0.1:0");
    let b = Browser::open();
    b.goto(&ui.url());
    assert!(d.ctl(&["start"]).status.success());
    b.wait(
        "[...document.querySelectorAll('.tile')].every((t) => +t.dataset.frames >= 3)",
        Duration::from_secs(30),
        "previews",
    );
    // gaitd dies (as a crash would: no clean shutdown).
    d.child.kill().unwrap();
    d.child.wait().unwrap();
    let state = b.wait(
        "['restarting', 'not_running'].includes(document.getElementById('daemon').dataset.state) && document.getElementById('daemon').dataset.state",
        Duration::from_secs(10),
        "gaitd gone",
    );
    assert_eq!(state, "restarting", "a daemon that just went is waited for");
    b.wait(
        "[...document.querySelectorAll('.tile')].every((t) => t.dataset.health === 'grey')",
        Duration::from_secs(5),
        "grey tiles while gaitd is away",
    );
    let before = b.js("return [...document.querySelectorAll('.tile')].map((t) => +t.dataset.frames)");
    // It comes back (as systemd would restart it), and captures again.
    let d2 = Gaitd::spawn(dir.path(), &rig, &pfx);
    b.wait("document.getElementById('daemon').dataset.state === 'up'", Duration::from_secs(20), "gaitd up again");
    assert!(d2.ctl(&["start"]).status.success());
    let before: Vec<u64> = before.as_array().unwrap().iter().map(|v| v.as_u64().unwrap()).collect();
    b.wait(
        &format!(
            "[...document.querySelectorAll('.tile')].every((t, i) => +t.dataset.frames >= {before:?}[i] + 5 && ['green', 'amber'].includes(t.dataset.health))"
        ),
        Duration::from_secs(30),
        "fresh previews and green tiles from the new gaitd",
    );
    // The feed itself never had to be reopened by hand, and the page logged nothing odd.
    assert_eq!(b.js("return document.getElementById('feed').dataset.state"), "open");
    assert!(ui.log_text().contains("gaitd went away"), "{}", ui.log_text());
    assert_eq!(d2.shutdown().code(), Some(0));
}

// --------------------------------------------------------------- security --

/// One raw HTTP/1.1 exchange: (status, head, body).
fn http(addr: SocketAddr, raw: &[u8]) -> (u16, String, String) {
    let mut s = TcpStream::connect(addr).unwrap();
    s.set_read_timeout(Some(Duration::from_secs(10))).unwrap();
    s.write_all(raw).unwrap();
    let mut out = Vec::new();
    let _ = s.read_to_end(&mut out);
    let text = String::from_utf8_lossy(&out).into_owned();
    let (head, body) = text.split_once("\r\n\r\n").unwrap_or((&text, ""));
    let code = head.split_whitespace().nth(1).and_then(|c| c.parse().ok()).unwrap_or(0);
    (code, head.to_string(), body.to_string())
}

fn request(addr: SocketAddr, method: &str, path: &str, headers: &[&str], body: &str) -> (u16, String, String) {
    let mut r = format!("{method} {path} HTTP/1.1\r\nHost: 127.0.0.1:{}\r\nConnection: close\r\n", addr.port());
    for h in headers {
        r.push_str(h);
        r.push_str("\r\n");
    }
    if !body.is_empty() || method == "POST" {
        r.push_str(&format!("Content-Length: {}\r\n", body.len()));
    }
    r.push_str("\r\n");
    r.push_str(body);
    http(addr, r.as_bytes())
}

/// Logs in as the page does; returns (cookie header, csrf token).
fn login(ui: &Ui) -> (String, String) {
    let origin = format!("Origin: http://127.0.0.1:{}", ui.addr.port());
    let (code, head, body) = request(
        ui.addr,
        "POST",
        "/api/login",
        &[&origin, "Content-Type: application/json"],
        &serde_json::json!({ "token": ui.token }).to_string(),
    );
    assert_eq!(code, 200, "{head}{body}");
    let cookie = head
        .lines()
        .find_map(|l| l.strip_prefix("set-cookie: "))
        .and_then(|c| c.split(';').next())
        .unwrap()
        .to_string();
    assert!(head.contains("HttpOnly") && head.contains("SameSite=Strict"), "{head}");
    let csrf = serde_json::from_str::<Value>(&body).unwrap()["csrf"].as_str().unwrap().to_string();
    (format!("Cookie: {cookie}"), csrf)
}

#[test]
fn without_the_token_the_network_gets_nothing_and_bad_requests_change_nothing() {
    let dir = tempfile::tempdir().unwrap();
    let rig = write_rig(dir.path(), |t| small_mode(t, 320, 180, 2));
    let d = Gaitd::spawn(dir.path(), &rig, &prefix("ui-security"));

    // On the lab network (listening on every address), nothing without the token.
    let net_dir = dir.path().join("net");
    std::fs::create_dir_all(&net_dir).unwrap();
    let net = Ui::spawn(&net_dir, &d.socket, &rig, "0.0.0.0:0");
    let json = "Content-Type: application/json";
    let own = format!("Origin: http://127.0.0.1:{}", net.addr.port());
    for (method, path, body) in [
        ("GET", "/api/status", ""),
        ("GET", "/api/preview/cam0", ""),
        ("POST", "/api/start", r#"{"record":false}"#),
        ("POST", "/api/stop", "{}"),
    ] {
        let (code, head, _) = request(net.addr, method, path, &[json, &own], body);
        assert_eq!(code, 401, "{method} {path} without the token: {head}");
    }
    let wrong = "Authorization: Bearer 0000000000000000000000000000000000000000000000000000000000000000";
    let (code, _, _) = request(net.addr, "POST", "/api/start", &[json, wrong], r#"{"record":false}"#);
    assert_eq!(code, 401, "a wrong token");
    let (code, _, body) = request(net.addr, "GET", "/", &[], "");
    assert!(code == 200 && body.contains("<main id=\"grid\""), "the login page itself is public");
    let bearer = format!("Authorization: Bearer {}", net.token);
    let (code, _, body) = request(net.addr, "GET", "/api/status", &[&bearer], "");
    assert_eq!(code, 200, "{body}");
    assert_eq!(status(&d)["capturing"], false, "nothing started");
    drop(net);

    // On this PC.
    let ui = Ui::spawn(dir.path(), &d.socket, &rig, "127.0.0.1:0");
    let a = ui.addr;
    let own = format!("Origin: http://127.0.0.1:{}", a.port());
    let (cookie, csrf) = login(&ui);
    let csrf_h = format!("X-Gaitui-Csrf: {csrf}");
    let start = r#"{"record":false}"#;
    let cases: Vec<(&str, Vec<String>, String, u16)> = vec![
        ("no token, no session", vec![own.clone(), json.into()], start.into(), 401),
        (
            "cross-origin with a session",
            vec!["Origin: http://evil.example".into(), json.into(), cookie.clone(), csrf_h.clone()],
            start.into(),
            403,
        ),
        (
            "cross-origin with the token",
            vec!["Origin: http://evil.example".into(), json.into(), bearer_of(&ui)],
            start.into(),
            403,
        ),
        (
            "another port of this PC",
            vec![format!("Origin: http://127.0.0.1:{}", a.port() + 1), json.into(), cookie.clone(), csrf_h.clone()],
            start.into(),
            403,
        ),
        (
            "cross-site fetch metadata",
            vec!["Sec-Fetch-Site: cross-site".into(), json.into(), cookie.clone(), csrf_h.clone()],
            start.into(),
            403,
        ),
        ("a session without its CSRF token", vec![own.clone(), json.into(), cookie.clone()], start.into(), 403),
        ("a session without an Origin", vec![json.into(), cookie.clone(), csrf_h.clone()], start.into(), 403),
        (
            "a form post",
            vec![own.clone(), "Content-Type: application/x-www-form-urlencoded".into(), cookie.clone(), csrf_h.clone()],
            "record=false".into(),
            415,
        ),
        ("malformed JSON", vec![own.clone(), json.into(), cookie.clone(), csrf_h.clone()], "{\"record\":".into(), 400),
        (
            "an unknown field",
            vec![own.clone(), json.into(), cookie.clone(), csrf_h.clone()],
            r#"{"record":false,"path":"/etc/x"}"#.into(),
            422,
        ),
        (
            "a path for a name",
            vec![own.clone(), json.into(), cookie.clone(), csrf_h.clone()],
            r#"{"record":true,"name":"../../etc/x"}"#.into(),
            400,
        ),
        (
            "an oversize body",
            vec![own.clone(), json.into(), cookie.clone(), csrf_h.clone()],
            format!("{{\"record\":false,\"name\":\"{}\"}}", "x".repeat(10_000)),
            413,
        ),
    ];
    for (what, headers, body, want) in &cases {
        let h: Vec<&str> = headers.iter().map(String::as_str).collect();
        let (code, head, resp) = request(a, "POST", "/api/start", &h, body);
        assert_eq!(code, *want, "{what}: {head}\r\n{resp}");
        assert!(resp.contains("\"error\""), "{what}: one JSON error line: {resp}");
    }
    // A Host that is not ours (DNS rebinding).
    let (code, _, _) = http(a, b"GET /api/status HTTP/1.1\r\nHost: evil.example:8470\r\nConnection: close\r\n\r\n");
    assert_eq!(code, 421);
    // An oversize head.
    let big = format!(
        "GET / HTTP/1.1\r\nHost: 127.0.0.1:{}\r\nX-Big: {}\r\nConnection: close\r\n\r\n",
        a.port(),
        "y".repeat(40_000)
    );
    let (code, _, _) = http(a, big.as_bytes());
    assert_eq!(code, 431);
    // Garbage instead of HTTP.
    let (code, _, _) = http(a, b"\x16\x03\x01\x02\x00\x01\x00\x01\xfc\x03\x03 hello\r\n\r\n");
    assert_eq!(code, 400);
    // A WebSocket from another site's page.
    let ws = |origin: &str| {
        let raw = format!(
            "GET /api/live HTTP/1.1\r\nHost: 127.0.0.1:{}\r\n{origin}\r\nUpgrade: websocket\r\nConnection: Upgrade\r\n\
             Sec-WebSocket-Version: 13\r\nSec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\n\r\n",
            a.port()
        );
        let mut s = TcpStream::connect(a).unwrap();
        s.set_read_timeout(Some(Duration::from_secs(10))).unwrap();
        s.write_all(raw.as_bytes()).unwrap();
        let mut head = Vec::new();
        let mut byte = [0u8; 1];
        while !head.ends_with(b"\r\n\r\n") && s.read(&mut byte).unwrap_or(0) == 1 {
            head.push(byte[0]);
        }
        let head = String::from_utf8_lossy(&head).into_owned();
        head.split_whitespace().nth(1).and_then(|c| c.parse::<u16>().ok()).unwrap_or(0)
    };
    assert_eq!(ws("Origin: http://evil.example"), 403);
    assert_eq!(ws(&own), 101);
    // After all of it, gaitd never started, and the one good request works.
    let s = status(&d);
    assert_eq!((s["capturing"].clone(), s["runs"].clone()), (Value::Bool(false), Value::from(0)), "{s}");
    let (code, _, body) = request(a, "POST", "/api/start", &[&own, json, &cookie, &csrf_h], start);
    assert_eq!(code, 200, "{body}");
    wait_status(&d, "capturing", Duration::from_secs(20), |s| s["capturing"] == true);
    let (code, _, body) = request(a, "POST", "/api/stop", &[&bearer_of(&ui), json], "{}");
    assert_eq!(code, 200, "{body}");
    let log = ui.log_text();
    assert!(log.contains("request refused") && log.contains("status=403") && log.contains("peer=127.0.0.1:"), "{log}");
    assert_eq!(d.shutdown().code(), Some(0));
}

fn bearer_of(ui: &Ui) -> String {
    format!("Authorization: Bearer {}", ui.token)
}

/// Serves one page (any request) on a port of its own: another site.
fn evil_site(page: String) -> (u16, std::thread::JoinHandle<()>) {
    let l = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    let port = l.local_addr().unwrap().port();
    l.set_nonblocking(false).unwrap();
    let h = std::thread::spawn(move || {
        for _ in 0..4 {
            let Ok((mut s, _)) = l.accept() else { return };
            let mut buf = [0u8; 4096];
            let _ = s.read(&mut buf);
            let resp = format!(
                "HTTP/1.1 200 OK\r\nContent-Type: text/html\r\nContent-Length: {}\r\nConnection: close\r\n\r\n{page}",
                page.len()
            );
            let _ = s.write_all(resp.as_bytes());
        }
    });
    (port, h)
}

#[test]
fn another_sites_page_in_the_same_logged_in_browser_cannot_start_the_rig() {
    let dir = tempfile::tempdir().unwrap();
    let rig = write_rig(dir.path(), |t| small_mode(t, 320, 180, 2));
    let d = Gaitd::spawn(dir.path(), &rig, &prefix("ui-csrf"));
    let ui = Ui::spawn(dir.path(), &d.socket, &rig, "127.0.0.1:0");
    let b = Browser::open();
    b.goto(&ui.login_url());
    b.wait("!document.getElementById('start').disabled", Duration::from_secs(20), "logged in");
    // The attacker's page tries a simple (no-preflight) cross-origin POST,
    // a JSON one, and a WebSocket, with the browser's cookies.
    let target = format!("http://127.0.0.1:{}", ui.addr.port());
    let page = format!(
        r#"<!doctype html><script>
        window.results = {{}};
        fetch('{target}/api/start', {{method: 'POST', mode: 'no-cors', credentials: 'include', headers: {{'Content-Type': 'text/plain'}}, body: '{{"record":false}}'}})
          .then(() => window.results.simple = 'sent').catch((e) => window.results.simple = 'error');
        fetch('{target}/api/start', {{method: 'POST', credentials: 'include', headers: {{'Content-Type': 'application/json'}}, body: '{{"record":false}}'}})
          .then((r) => window.results.json = 'status ' + r.status).catch((e) => window.results.json = 'blocked');
        const ws = new WebSocket('ws://127.0.0.1:{}/api/live');
        ws.onopen = () => window.results.ws = 'open';
        ws.onerror = () => window.results.ws = 'refused';
        </script>"#,
        ui.addr.port()
    );
    let (port, _site) = evil_site(page);
    b.goto(&format!("http://localhost:{port}/"));
    b.wait(
        "window.results && window.results.simple && window.results.json && window.results.ws",
        Duration::from_secs(15),
        "the attacker's requests to finish",
    );
    let r = b.js("return window.results");
    assert_eq!(r["ws"], "refused", "{r}");
    assert_eq!(r["json"], "blocked", "the JSON post needs a preflight we never answer: {r}");
    std::thread::sleep(Duration::from_millis(500));
    let s = status(&d);
    assert_eq!((s["capturing"].clone(), s["runs"].clone()), (Value::Bool(false), Value::from(0)), "{s}");
    let log = ui.log_text();
    assert!(log.contains("status=415") || log.contains("status=403"), "the simple POST was refused: {log}");
    assert_eq!(d.shutdown().code(), Some(0));
}
