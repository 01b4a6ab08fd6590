//! The systemd appliance: units, hardening score, sd_notify and the
//! progress watchdog against a real gaitd, signals, control-socket
//! permissions with real users, and tools/install.
//!
//! Tests that need root (creating users, installing into a root tree) or
//! systemd-analyze say SKIP and return when those are missing.

#![allow(clippy::unwrap_used)]

mod common;

use common::*;
use std::ffi::OsStr;
use std::os::unix::fs::PermissionsExt;
use std::os::unix::net::UnixDatagram;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

fn have(tool: &str) -> bool {
    Command::new("sh")
        .arg("-c")
        .arg(format!("command -v {tool}"))
        .stdout(Stdio::null())
        .status()
        .map(|s| s.success())
        .unwrap_or(false)
}

fn is_root() -> bool {
    nix::unistd::geteuid().is_root()
}

fn bin_dir() -> PathBuf {
    Path::new(env!("CARGO_BIN_EXE_gaitd")).parent().unwrap().to_path_buf()
}

/// The repository's units, with `/usr/local/bin/` pointing at this build's
/// binaries (what tools/install does for another prefix).
fn units_for_this_build(dir: &Path) -> Vec<PathBuf> {
    let mut out = Vec::new();
    for unit in ["gaitd.service", "gaitstage.service", "gaitui.service"] {
        let text = std::fs::read_to_string(repo(&format!("systemd/{unit}"))).unwrap();
        let exe = text
            .lines()
            .find_map(|l| l.strip_prefix("ExecStart=/usr/local/bin/"))
            .and_then(|rest| rest.split_whitespace().next())
            .unwrap()
            .to_string();
        if !bin_dir().join(&exe).exists() {
            eprintln!("SKIP {unit}: binary {exe} is not built in this package");
            continue;
        }
        let text = text.replace("/usr/local/bin/", &format!("{}/", bin_dir().display()));
        let path = dir.join(unit);
        std::fs::write(&path, text).unwrap();
        out.push(path);
    }
    out
}

#[test]
fn every_unit_passes_systemd_analyze_verify() {
    if !have("systemd-analyze") {
        eprintln!("SKIP: systemd-analyze is not installed (apt-get install systemd)");
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let units = units_for_this_build(dir.path());
    assert!(units.iter().any(|u| u.ends_with("gaitd.service")));
    let o = Command::new("systemd-analyze").arg("verify").args(&units).output().unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    let ours: Vec<&str> =
        err.lines().filter(|l| l.contains("gaitd") || l.contains("gaitstage") || l.contains("gaitui")).collect();
    assert!(o.status.success() && ours.is_empty(), "systemd-analyze verify: {}", text(&o));
}

#[test]
fn gaitd_service_exposure_is_at_most_2_5() {
    if !have("systemd-analyze") {
        eprintln!("SKIP: systemd-analyze is not installed (apt-get install systemd)");
        return;
    }
    for (unit, limit) in [("gaitd.service", 2.5), ("gaitstage.service", 2.5), ("gaitui.service", 2.5)] {
        let o = Command::new("systemd-analyze")
            .args(["security", "--offline=yes", "--no-pager"])
            .arg(repo(&format!("systemd/{unit}")))
            .output()
            .unwrap();
        let all = text(&o);
        let line = all
            .lines()
            .find(|l| l.contains("Overall exposure level"))
            .unwrap_or_else(|| panic!("no exposure figure for {unit}: {all}"));
        let figure: f64 = line
            .split(':')
            .nth(1)
            .and_then(|v| v.split_whitespace().next())
            .and_then(|v| v.parse().ok())
            .unwrap_or_else(|| panic!("unreadable: {line}"));
        eprintln!("{unit}: exposure {figure}");
        assert!(figure <= limit, "{unit} exposure {figure} > {limit}: {all}");
    }
}

/// A small synthetic rig (the same one the spine tests render and cache).
fn small_rig(dir: &Path, cameras: usize) -> PathBuf {
    write_rig(dir, |t| small_mode(t, 320, 180, cameras))
}

struct Daemon {
    child: Child,
    socket: PathBuf,
    log: PathBuf,
}

impl Daemon {
    fn spawn(dir: &Path, config: &Path, prefix: &str, extra: &[&str], env: &[(&str, &OsStr)]) -> Daemon {
        let socket = dir.join("gaitd.sock");
        let log = dir.join("gaitd.log");
        let mut cmd = Command::new(env!("CARGO_BIN_EXE_gaitd"));
        cmd.arg("--config")
            .arg(config)
            .arg("--socket")
            .arg(&socket)
            .arg("--service-prefix")
            .arg(prefix)
            .args(extra)
            .env_remove("NOTIFY_SOCKET")
            .env_remove("WATCHDOG_USEC")
            .env_remove("WATCHDOG_PID")
            .env_remove("JOURNAL_STREAM")
            .stdout(Stdio::null())
            .stderr(std::fs::File::create(&log).unwrap());
        for (k, v) in env {
            cmd.env(k, v);
        }
        Daemon { child: cmd.spawn().unwrap(), socket, log }
    }

    fn log(&self) -> String {
        std::fs::read_to_string(&self.log).unwrap_or_default()
    }

    fn wait_answering(&mut self) {
        let t0 = Instant::now();
        loop {
            if let Some(st) = self.child.try_wait().unwrap() {
                panic!("gaitd exited early ({st}): {}", self.log());
            }
            if self.socket.exists() && self.ctl(&["status"]).status.success() {
                return;
            }
            assert!(t0.elapsed() < Duration::from_secs(900), "gaitd not answering: {}", self.log());
            std::thread::sleep(Duration::from_millis(100));
        }
    }

    fn ctl(&self, args: &[&str]) -> std::process::Output {
        let mut a = vec!["--socket", self.socket.to_str().unwrap()];
        a.extend_from_slice(args);
        gaitctl(&a)
    }

    fn signal(&self, sig: nix::sys::signal::Signal) {
        nix::sys::signal::kill(nix::unistd::Pid::from_raw(self.child.id() as i32), sig).unwrap();
    }

    fn wait_exit(&mut self, within: Duration) -> std::process::ExitStatus {
        let t0 = Instant::now();
        loop {
            if let Some(st) = self.child.try_wait().unwrap() {
                return st;
            }
            assert!(t0.elapsed() < within, "gaitd did not exit: {}", self.log());
            std::thread::sleep(Duration::from_millis(50));
        }
    }
}

impl Drop for Daemon {
    fn drop(&mut self) {
        if let Ok(None) = self.child.try_wait() {
            let _ = self.child.kill();
            let _ = self.child.wait();
        }
    }
}

/// Datagrams received on the notify socket, with their arrival times.
fn drain(sock: &UnixDatagram, until: Instant, out: &mut Vec<(Instant, String)>) {
    let mut buf = vec![0u8; 4096];
    loop {
        let now = Instant::now();
        if now >= until {
            return;
        }
        sock.set_read_timeout(Some((until - now).max(Duration::from_millis(1)))).unwrap();
        match sock.recv(&mut buf) {
            Ok(n) => out.push((Instant::now(), String::from_utf8_lossy(&buf[..n]).into_owned())),
            Err(_) => return,
        }
    }
}

#[test]
fn notify_socket_sees_ready_status_and_pings_that_stop_when_a_capture_thread_stalls() {
    let dir = tempfile::tempdir().unwrap();
    let config = small_rig(dir.path(), 3);
    let notify_path = dir.path().join("notify.sock");
    let sock = UnixDatagram::bind(&notify_path).unwrap();
    let stall_dir = dir.path().join("stall");
    std::fs::create_dir(&stall_dir).unwrap();
    let period = Duration::from_secs(1);
    let usec = period.as_micros().to_string();
    let env: [(&str, &OsStr); 3] = [
        ("NOTIFY_SOCKET", notify_path.as_os_str()),
        ("WATCHDOG_USEC", OsStr::new(&usec)),
        ("GAITD_DEBUG_STALL_DIR", stall_dir.as_os_str()),
    ];
    let mut d = Daemon::spawn(dir.path(), &config, &prefix("notify"), &["--start"], &env);

    // READY=1 with a status line, once every camera streams.
    let mut got = Vec::new();
    let t0 = Instant::now();
    while !got.iter().any(|(_, m): &(Instant, String)| m.contains("READY=1")) {
        assert!(t0.elapsed() < Duration::from_secs(900), "no READY=1: {got:?}\n{}", d.log());
        if let Some(st) = d.child.try_wait().unwrap() {
            panic!("gaitd exited ({st}): {}", d.log());
        }
        drain(&sock, Instant::now() + Duration::from_millis(500), &mut got);
    }
    let ready = got.iter().find(|(_, m)| m.contains("READY=1")).unwrap().1.clone();
    assert!(ready.contains("STATUS=capturing 3/3 cameras"), "{ready:?}");

    // Pings while every capture thread makes progress (every half period).
    let mut healthy = Vec::new();
    drain(&sock, Instant::now() + Duration::from_millis(2600), &mut healthy);
    let pings = healthy.iter().filter(|(_, m)| m.contains("WATCHDOG=1")).count();
    assert!(pings >= 3, "{pings} pings in 2.6 s with a 1 s watchdog: {healthy:?}");

    // Stall cam1's capture thread: the pings stop within one watchdog period.
    let stall_file = stall_dir.join("cam1");
    std::fs::write(&stall_file, b"").unwrap();
    let stalled_at = Instant::now();
    let mut stalled = Vec::new();
    drain(&sock, stalled_at + 3 * period, &mut stalled);
    let late: Vec<f64> = stalled
        .iter()
        .filter(|(t, m)| m.contains("WATCHDOG=1") && *t > stalled_at + period)
        .map(|(t, _)| (*t - stalled_at).as_secs_f64())
        .collect();
    assert!(late.is_empty(), "pings {late:?} s after the stall, beyond one period: {stalled:?}");
    assert!(
        stalled.iter().any(|(_, m)| m.contains("STATUS=watchdog: no progress in cap-cam1")),
        "no stall status: {stalled:?}"
    );
    // The daemon itself still answers; only the watchdog knows.
    assert!(d.ctl(&["status"]).status.success());

    // The thread comes back: pings resume.
    std::fs::remove_file(&stall_file).unwrap();
    let mut back = Vec::new();
    drain(&sock, Instant::now() + 2 * period, &mut back);
    assert!(back.iter().any(|(_, m)| m.contains("WATCHDOG=1")), "pings did not resume: {back:?}");

    // SIGTERM: STOPPING=1 and exit 0.
    d.signal(nix::sys::signal::Signal::SIGTERM);
    let st = d.wait_exit(Duration::from_secs(30));
    assert_eq!(st.code(), Some(0), "{}", d.log());
    let mut last = Vec::new();
    drain(&sock, Instant::now() + Duration::from_millis(200), &mut last);
    assert!(last.iter().any(|(_, m)| m.contains("STOPPING=1")), "{last:?}");
}

#[test]
fn sighup_reloads_when_stopped_and_refuses_plainly_while_capturing() {
    let dir = tempfile::tempdir().unwrap();
    let config = small_rig(dir.path(), 3);
    let mut d = Daemon::spawn(dir.path(), &config, &prefix("sighup"), &[], &[]);
    d.wait_answering();
    let cameras = |d: &Daemon| -> usize {
        let o = d.ctl(&["status", "--json"]);
        let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap_or_else(|_| panic!("{}", text(&o)));
        v["cameras"].as_array().unwrap().len()
    };
    assert_eq!(cameras(&d), 3);
    assert!(d.ctl(&["start"]).status.success());
    // A reload while capturing: refused, capture untouched.
    let fewer = small_rig(dir.path(), 2);
    assert_eq!(fewer, config);
    d.signal(nix::sys::signal::Signal::SIGHUP);
    let t0 = Instant::now();
    while !d.log().contains("reload refused") && !d.log().contains("capture is running") {
        assert!(t0.elapsed() < Duration::from_secs(10), "no refusal logged: {}", d.log());
        std::thread::sleep(Duration::from_millis(50));
    }
    assert!(d.log().contains("stop it (gaitctl stop)"), "{}", d.log());
    let o = d.ctl(&["status", "--json"]);
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(v["capturing"], true);
    assert_eq!(v["cameras"].as_array().unwrap().len(), 3);
    // Stopped: the reload happens.
    assert!(d.ctl(&["stop"]).status.success());
    d.signal(nix::sys::signal::Signal::SIGHUP);
    let t0 = Instant::now();
    loop {
        if d.ctl(&["status"]).status.success() && cameras(&d) == 2 {
            break;
        }
        assert!(t0.elapsed() < Duration::from_secs(300), "not reloaded: {}", d.log());
        std::thread::sleep(Duration::from_millis(200));
    }
    assert!(d.log().contains("configuration reloaded: 2 cameras"), "{}", d.log());
    d.signal(nix::sys::signal::Signal::SIGTERM);
    assert_eq!(d.wait_exit(Duration::from_secs(30)).code(), Some(0), "{}", d.log());
}

/// Test users and a group, removed on drop.
struct Accounts {
    group: String,
    users: Vec<String>,
}

impl Accounts {
    fn create(tag: &str) -> Accounts {
        let id = std::process::id() % 100_000;
        let group = format!("gtg{tag}{id}");
        let mut a = Accounts { group: group.clone(), users: Vec::new() };
        let ok = Command::new("groupadd").arg("--system").arg(&group).status().unwrap();
        assert!(ok.success(), "groupadd {group}");
        for (who, groups) in [("in", Some(group.as_str())), ("out", None)] {
            let user = format!("gt{who}{tag}{id}");
            let mut c = Command::new("useradd");
            c.args(["--system", "--no-create-home", "--shell", "/usr/sbin/nologin"]);
            if let Some(g) = groups {
                c.args(["--groups", g]);
            }
            assert!(c.arg(&user).status().unwrap().success(), "useradd {user}");
            a.users.push(user);
        }
        a
    }
}

impl Drop for Accounts {
    fn drop(&mut self) {
        for u in &self.users {
            let _ = Command::new("userdel").arg(u).status();
        }
        let _ = Command::new("groupdel").arg(&self.group).status();
    }
}

fn gaitctl_as(user: &str, socket: &Path) -> std::process::Output {
    Command::new("runuser")
        .args(["-u", user, "--"])
        .arg(env!("CARGO_BIN_EXE_gaitctl"))
        .arg("--socket")
        .arg(socket)
        .arg("status")
        .output()
        .unwrap()
}

#[test]
fn control_socket_refuses_a_user_outside_the_group_and_accepts_a_member() {
    if !is_root() || !have("useradd") || !have("runuser") {
        eprintln!("SKIP: needs root, useradd and runuser to create and act as test users");
        return;
    }
    let accounts = Accounts::create("a");
    let (member, outsider) = (&accounts.users[0], &accounts.users[1]);
    let dir = tempfile::tempdir().unwrap();
    // The test users must be able to reach the socket's directory.
    std::fs::set_permissions(dir.path(), std::fs::Permissions::from_mode(0o755)).unwrap();
    let config = small_rig(dir.path(), 3);
    let mut d = Daemon::spawn(dir.path(), &config, &prefix("auth"), &["--control-group", &accounts.group], &[]);
    d.wait_answering();

    // The socket: 0660, the control group.
    let meta = std::fs::metadata(&d.socket).unwrap();
    assert_eq!(meta.permissions().mode() & 0o777, 0o660);
    let gid = nix::unistd::Group::from_name(&accounts.group).unwrap().unwrap().gid.as_raw();
    assert_eq!(std::os::unix::fs::MetadataExt::gid(&meta), gid);

    // A member gets in.
    let o = gaitctl_as(member, &d.socket);
    assert!(o.status.success(), "member refused: {}\n{}", text(&o), d.log());
    assert!(String::from_utf8_lossy(&o.stdout).contains("cam0"), "{}", text(&o));

    // An outsider is stopped by the socket's permissions, with the reason.
    let o = gaitctl_as(outsider, &d.socket);
    assert!(!o.status.success(), "outsider got in: {}", text(&o));
    let msg = text(&o);
    assert!(msg.contains("permission denied") && msg.contains("group"), "{msg}");

    // Even with the file opened up by mistake, the credential check refuses
    // the outsider, names the group to join, and logs the peer.
    std::fs::set_permissions(&d.socket, std::fs::Permissions::from_mode(0o666)).unwrap();
    let o = gaitctl_as(outsider, &d.socket);
    assert!(!o.status.success(), "outsider got in past the credential check: {}", text(&o));
    let msg = text(&o);
    assert!(msg.contains(&format!("is not in group {}", accounts.group)), "{msg}");
    assert!(msg.contains(&format!("usermod -aG {} {outsider}", accounts.group)), "{msg}");
    let log = d.log();
    assert!(log.contains("control connection refused") && log.contains(outsider.as_str()), "{log}");
    assert!(log.contains("control connection allowed") && log.contains(member.as_str()), "{log}");
    d.signal(nix::sys::signal::Signal::SIGTERM);
    assert_eq!(d.wait_exit(Duration::from_secs(30)).code(), Some(0));
}

/// Every path under `root` with its type, mode, owner, link target and
/// content hash (not times).
fn tree(root: &Path) -> Vec<String> {
    let o = Command::new("sh")
        .arg("-c")
        .arg(
            "cd \"$1\" && find . -printf '%p %y %m %U:%G %l\\n' | LC_ALL=C sort && \
             find . -type f -print0 | LC_ALL=C sort -z | xargs -0 sha256sum",
        )
        .arg("sh")
        .arg(root)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", text(&o));
    String::from_utf8_lossy(&o.stdout).lines().map(str::to_owned).collect()
}

fn install(root: &Path, extra: &[&str]) -> String {
    let o = Command::new(repo("tools/install"))
        .arg("--root")
        .arg(root)
        .arg("--from")
        .arg(bin_dir())
        .args(extra)
        .output()
        .unwrap();
    assert!(o.status.success(), "tools/install failed: {}", text(&o));
    text(&o)
}

#[test]
fn install_twice_gives_the_same_tree_and_keeps_an_edited_configuration() {
    if !is_root() || !have("systemd-sysusers") {
        eprintln!("SKIP: needs root and systemd-sysusers to install into a root tree");
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path();
    let prefix_args = ["--prefix", "/opt/gaitrig"];
    install(root, &prefix_args);
    let first = tree(root);
    install(root, &prefix_args);
    assert_eq!(first, tree(root), "a second install changed the tree");

    // What landed where.
    for p in [
        "opt/gaitrig/bin/gaitd",
        "opt/gaitrig/bin/gaitctl",
        "etc/systemd/system/gaitd.service",
        "etc/systemd/system/multi-user.target.wants/gaitd.service",
        "etc/systemd/system/gaitui.service",
        "etc/systemd/system/multi-user.target.wants/gaitui.service",
        "etc/gaitrig/ui.toml",
        "etc/gaitrig/ui.token",
        "etc/sysusers.d/gaitrig.conf",
        "etc/tmpfiles.d/gaitrig.conf",
        "etc/udev/rules.d/70-gaitrig.rules",
        "etc/gaitrig/rig.toml",
        "etc/gaitrig/synthetic.toml",
        "var/lib/gaitrig/recordings",
    ] {
        assert!(root.join(p).exists() || root.join(p).is_symlink(), "missing {p}");
    }
    let unit = std::fs::read_to_string(root.join("etc/systemd/system/gaitd.service")).unwrap();
    assert!(unit.contains("ExecStart=/opt/gaitrig/bin/gaitd "), "prefix not applied");
    // The screen's token: root:gaitrig 0640, a valid token, kept by a second install.
    let token = root.join("etc/gaitrig/ui.token");
    let tmeta = std::fs::metadata(&token).unwrap();
    assert_eq!(tmeta.permissions().mode() & 0o777, 0o640);
    assert_eq!(std::os::unix::fs::MetadataExt::uid(&tmeta), 0);
    let token_text = std::fs::read_to_string(&token).unwrap();
    assert!(gaitrig::ui::auth::Token::load(&token).is_ok(), "{token_text:?}");
    let passwd = std::fs::read_to_string(root.join("etc/passwd")).unwrap();
    assert!(passwd.lines().any(|l| l.starts_with("gaitrig:")), "{passwd}");
    let meta = std::fs::metadata(root.join("var/lib/gaitrig")).unwrap();
    let gaitrig_uid: u32 =
        passwd.lines().find(|l| l.starts_with("gaitrig:")).unwrap().split(':').nth(2).unwrap().parse().unwrap();
    assert_eq!(std::os::unix::fs::MetadataExt::uid(&meta), gaitrig_uid);

    // An edited configuration survives; the new version goes next to it.
    let rig = root.join("etc/gaitrig/rig.toml");
    let edited = format!("{}\n# lab edit: cam3 moved\n", std::fs::read_to_string(&rig).unwrap());
    std::fs::write(&rig, &edited).unwrap();
    let out = install(root, &prefix_args);
    assert!(out.contains("kept your edited"), "{out}");
    assert_eq!(std::fs::read_to_string(&rig).unwrap(), edited);
    assert_eq!(
        std::fs::read(root.join("etc/gaitrig/rig.toml.dist-new")).unwrap(),
        std::fs::read(repo("firmware-config/rig.toml")).unwrap()
    );
    let with_edit = tree(root);
    install(root, &prefix_args);
    assert_eq!(with_edit, tree(root), "a repeated install changed the tree after an edit");

    // A new release: an unedited file is updated in place, the edited one
    // stays and its .dist-new follows the release.
    let release = tempfile::tempdir().unwrap();
    for sub in ["tools", "systemd", "firmware-config"] {
        let o = Command::new("cp").arg("-a").arg(repo(sub)).arg(release.path()).output().unwrap();
        assert!(o.status.success(), "{}", text(&o));
    }
    let new_synthetic =
        format!("{}\n# release 2\n", std::fs::read_to_string(repo("firmware-config/synthetic.toml")).unwrap());
    std::fs::write(release.path().join("firmware-config/synthetic.toml"), &new_synthetic).unwrap();
    let new_rig = format!("{}\n# release 2\n", std::fs::read_to_string(repo("firmware-config/rig.toml")).unwrap());
    std::fs::write(release.path().join("firmware-config/rig.toml"), &new_rig).unwrap();
    let o = Command::new(release.path().join("tools/install"))
        .arg("--root")
        .arg(root)
        .arg("--from")
        .arg(bin_dir())
        .args(prefix_args)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", text(&o));
    let synthetic = root.join("etc/gaitrig/synthetic.toml");
    assert_eq!(std::fs::read_to_string(&synthetic).unwrap(), new_synthetic, "unedited file not updated");
    assert_eq!(std::fs::read_to_string(&rig).unwrap(), edited);
    assert_eq!(std::fs::read_to_string(root.join("etc/gaitrig/rig.toml.dist-new")).unwrap(), new_rig);

    // Uninstall keeps the edited file and the data, removes the rest.
    let o = Command::new(repo("tools/uninstall")).arg("--root").arg(root).args(prefix_args).output().unwrap();
    assert!(o.status.success(), "{}", text(&o));
    assert!(!root.join("opt/gaitrig/bin/gaitd").exists());
    assert!(!root.join("etc/systemd/system/gaitd.service").exists());
    assert!(!root.join("etc/systemd/system/multi-user.target.wants/gaitd.service").is_symlink());
    assert!(!root.join("etc/systemd/system/gaitui.service").exists());
    assert!(!root.join("etc/gaitrig/ui.token").exists(), "the generated token goes");
    assert!(!synthetic.exists(), "the unedited synthetic.toml should go");
    assert_eq!(std::fs::read_to_string(&rig).unwrap(), edited);
    assert!(root.join("var/lib/gaitrig/recordings").is_dir());
}

/// Parses one datagram of journald's native protocol: `KEY=value\n`, or
/// `KEY\n` + 64-bit little-endian length + value + `\n`.
fn journal_fields(mut b: &[u8]) -> Vec<(String, String)> {
    let mut out = Vec::new();
    while !b.is_empty() {
        let Some(end) = b.iter().position(|&c| c == b'=' || c == b'\n') else {
            break;
        };
        let key = String::from_utf8_lossy(&b[..end]).into_owned();
        if b[end] == b'=' {
            let rest = &b[end + 1..];
            let nl = rest.iter().position(|&c| c == b'\n').unwrap_or(rest.len());
            out.push((key, String::from_utf8_lossy(&rest[..nl]).into_owned()));
            b = &rest[(nl + 1).min(rest.len())..];
        } else {
            let rest = &b[end + 1..];
            if rest.len() < 8 {
                break;
            }
            let len = u64::from_le_bytes(rest[..8].try_into().unwrap()) as usize;
            let value = &rest[8..(8 + len).min(rest.len())];
            out.push((key, String::from_utf8_lossy(value).into_owned()));
            b = &rest[(8 + len + 1).min(rest.len())..];
        }
    }
    out
}

#[test]
fn under_systemd_logs_go_to_journald_with_camera_and_sequence_fields() {
    if !is_root() || !have("unshare") {
        eprintln!("SKIP: needs root and unshare to put a journald socket in a private mount namespace");
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let config = small_rig(dir.path(), 3);
    // A journald stand-in: the native protocol's datagram socket, mounted at
    // /run/systemd/journal/socket in gaitd's own mount namespace only.
    let journal = dir.path().join("journal");
    std::fs::create_dir(&journal).unwrap();
    let sock = UnixDatagram::bind(journal.join("socket")).unwrap();
    sock.set_read_timeout(Some(Duration::from_millis(200))).unwrap();
    let log = dir.path().join("stderr.log");
    let stderr = std::fs::File::create(&log).unwrap();
    let meta = stderr.metadata().unwrap();
    let stream =
        format!("{}:{}", std::os::unix::fs::MetadataExt::dev(&meta), std::os::unix::fs::MetadataExt::ino(&meta));
    let script = "mount -t tmpfs gaitrig-test /run/systemd 2>/dev/null || mount -t tmpfs gaitrig-test /run; \
                  mkdir -p /run/systemd/journal && mount --bind \"$1\" /run/systemd/journal && shift && exec \"$@\"";
    let mut child = Command::new("unshare")
        .args(["--mount", "--propagation", "private", "sh", "-c", script, "sh"])
        .arg(&journal)
        .arg(env!("CARGO_BIN_EXE_gaitd"))
        .arg("--config")
        .arg(&config)
        .arg("--socket")
        .arg(dir.path().join("gaitd.sock"))
        .arg("--service-prefix")
        .arg(prefix("journal"))
        .arg("--start")
        .env("JOURNAL_STREAM", &stream)
        .env("GAITRIG_LOG", "info,gaitrig_capture::daemon::capture=trace")
        .env_remove("NOTIFY_SOCKET")
        .stdout(Stdio::null())
        .stderr(stderr)
        .spawn()
        .unwrap();
    let mut buf = vec![0u8; 65536];
    let mut entries: Vec<Vec<(String, String)>> = Vec::new();
    let t0 = Instant::now();
    let has = |e: &[(String, String)], k: &str, v: Option<&str>| {
        e.iter().any(|(ek, ev)| ek == k && v.is_none_or(|v| ev == v))
    };
    let found = |entries: &[Vec<(String, String)>]| {
        entries
            .iter()
            .any(|e| has(e, "CAMERA", Some("cam1")) && has(e, "SEQUENCE", None) && has(e, "MESSAGE", Some("published")))
    };
    while !found(&entries) && t0.elapsed() < Duration::from_secs(300) {
        if let Ok(Some(st)) = child.try_wait() {
            panic!("gaitd exited ({st}): {}", std::fs::read_to_string(&log).unwrap_or_default());
        }
        if let Ok(n) = sock.recv(&mut buf) {
            entries.push(journal_fields(&buf[..n]));
        }
    }
    // Stop listening first: a full socket queue would block the logging threads.
    drop(sock);
    nix::sys::signal::kill(nix::unistd::Pid::from_raw(child.id() as i32), nix::sys::signal::Signal::SIGTERM).unwrap();
    let st = child.wait().unwrap();
    let stderr_text = std::fs::read_to_string(&log).unwrap_or_default();
    assert!(
        found(&entries),
        "no structured frame entry among {} journal entries; stderr: {stderr_text}",
        entries.len()
    );
    assert!(
        entries.iter().any(|e| has(e, "PRIORITY", Some("5")) && has(e, "MESSAGE", Some("gaitd starting"))),
        "{:?}",
        &entries[..entries.len().min(5)]
    );
    // Under journald nothing is printed as text.
    assert!(!stderr_text.contains("gaitd starting"), "{stderr_text}");
    assert_eq!(st.code(), Some(0), "{stderr_text}");
}

#[test]
fn realtime_capture_threads_run_sched_fifo_where_allowed_and_warn_otherwise() {
    let dir = tempfile::tempdir().unwrap();
    let config = small_rig(dir.path(), 3);
    let mut d = Daemon::spawn(dir.path(), &config, &prefix("rt"), &["--start", "--realtime"], &[]);
    d.wait_answering();
    let pid = d.child.id();
    // Field 41 of /proc/<pid>/task/<tid>/stat is the policy, 40 the RT priority.
    let mut capture = Vec::new();
    for task in std::fs::read_dir(format!("/proc/{pid}/task")).unwrap() {
        let task = task.unwrap().path();
        let comm = std::fs::read_to_string(task.join("comm")).unwrap_or_default();
        if !comm.starts_with("cap-") {
            continue;
        }
        let stat = std::fs::read_to_string(task.join("stat")).unwrap();
        let after_comm = &stat[stat.rfind(')').unwrap() + 2..];
        let fields: Vec<&str> = after_comm.split_whitespace().collect();
        // after_comm starts at field 3 (state).
        let rt_priority: u32 = fields[40 - 3].parse().unwrap();
        let policy: u32 = fields[41 - 3].parse().unwrap();
        capture.push((comm.trim().to_string(), policy, rt_priority));
    }
    assert_eq!(capture.len(), 3, "{capture:?}");
    let log = d.log();
    for (name, policy, prio) in &capture {
        if *policy == 1 {
            assert_eq!(*prio, 40, "{name}: SCHED_FIFO at {prio}");
        } else {
            assert_eq!(*policy, 0, "{name}: policy {policy}");
            assert!(
                log.contains("cannot use SCHED_FIFO priority 40"),
                "{name} is not real-time and nobody said why: {log}"
            );
        }
    }
    assert!(
        log.contains("memory locked")
            || log.contains("memory mapped so far is locked")
            || log.contains("cannot lock memory"),
        "{log}"
    );
    // The main thread and the other helpers stay at normal priority.
    let main_stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).unwrap();
    let fields: Vec<&str> = main_stat[main_stat.rfind(')').unwrap() + 2..].split_whitespace().collect();
    assert_eq!(fields[41 - 3], "0", "the control thread must not be real-time");
    eprintln!("capture threads (name, policy, rt priority): {capture:?}");
    d.signal(nix::sys::signal::Signal::SIGTERM);
    assert_eq!(d.wait_exit(Duration::from_secs(30)).code(), Some(0), "{}", d.log());
}
