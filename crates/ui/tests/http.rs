//! The screen's HTTP side over real sockets, with no gaitd running: the
//! built-in page, what the page says about a missing gaitd, the login, and
//! the limits. (The browser tests against a real gaitd are the root crate's
//! `tests/ui.rs`.)
#![allow(clippy::unwrap_used)]

use gaitrig_core::clock::SystemClock;
use gaitrig_ui::server::{Server, UiConfig};
use gaitrig_ui::settings::Settings;
use std::io::{Read, Write};
use std::net::{SocketAddr, TcpStream};
use std::path::Path;
use std::sync::Arc;
use std::time::{Duration, Instant};

struct Screen {
    server: Server,
    token: String,
    _dir: tempfile::TempDir,
}

fn screen(listen: &str) -> Screen {
    let dir = tempfile::tempdir().unwrap();
    let token_file = dir.path().join("ui.token");
    let token = gaitrig_ui::auth::create_token_file(&token_file, None).unwrap().secret().to_string();
    let settings = Settings {
        listen: listen.parse().unwrap(),
        token_file,
        recordings_dir: dir.path().to_path_buf(),
        overlay_socket: dir.path().join("overlay.sock"),
        status_hz: 10.0,
        ..Settings::default()
    };
    let cfg = UiConfig {
        settings,
        socket: dir.path().join("no-gaitd.sock"),
        rig_config: Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/../../firmware-config/synthetic.toml")).into(),
        calibration: Some(dir.path().join("calibration.toml")),
    };
    let server = Server::start(cfg, Arc::new(SystemClock)).unwrap();
    Screen { server, token, _dir: dir }
}

fn addr(s: &Screen) -> SocketAddr {
    SocketAddr::from(([127, 0, 0, 1], s.server.addr().port()))
}

fn http(a: SocketAddr, raw: &[u8]) -> (u16, String, String) {
    let mut s = TcpStream::connect(a).unwrap();
    s.set_read_timeout(Some(Duration::from_secs(10))).unwrap();
    s.write_all(raw).unwrap();
    let mut out = Vec::new();
    let _ = s.read_to_end(&mut out);
    let text = String::from_utf8_lossy(&out).into_owned();
    let (head, body) = text.split_once("\r\n\r\n").unwrap_or((&text, ""));
    (head.split_whitespace().nth(1).and_then(|c| c.parse().ok()).unwrap_or(0), head.to_string(), body.to_string())
}

fn req(a: SocketAddr, method: &str, path: &str, headers: &[&str], body: &str) -> (u16, String, String) {
    let mut r = format!("{method} {path} HTTP/1.1\r\nHost: 127.0.0.1:{}\r\nConnection: close\r\n", a.port());
    for h in headers {
        r.push_str(&format!("{h}\r\n"));
    }
    r.push_str(&format!("Content-Length: {}\r\n\r\n{body}", body.len()));
    http(a, r.as_bytes())
}

#[test]
fn the_page_is_built_in_and_says_that_gaitd_is_not_running() {
    let s = screen("127.0.0.1:0");
    let a = addr(&s);
    let (code, head, body) = req(a, "GET", "/", &[], "");
    assert_eq!(code, 200);
    assert!(body.contains("<script src=\"/app.js\""), "{body}");
    assert!(head.contains("content-security-policy: default-src 'none'; script-src 'self'"), "{head}");
    assert!(head.contains("x-frame-options: DENY"), "{head}");
    for (path, kind) in [("/app.js", "text/javascript"), ("/app.css", "text/css"), ("/favicon.svg", "image/svg+xml")] {
        let (code, head, body) = req(a, "GET", path, &[], "");
        assert!(code == 200 && head.contains(kind) && !body.is_empty(), "{path}: {head}");
    }
    // Nothing on the page comes from elsewhere.
    let (_, _, js) = req(a, "GET", "/app.js", &[], "");
    let (_, _, html) = req(a, "GET", "/", &[], "");
    for t in [&js, &html] {
        assert!(!t.contains("https://") && !t.contains("http://"), "an outside address in an asset");
    }
    let t0 = Instant::now();
    let model = loop {
        let (code, _, body) = req(a, "GET", "/api/status", &[], "");
        assert_eq!(code, 200);
        let v: serde_json::Value = serde_json::from_str(&body).unwrap();
        if v["model"]["daemon"]["state"] == "not_running" {
            break v["model"].clone();
        }
        assert!(t0.elapsed() < Duration::from_secs(10), "{v}");
        std::thread::sleep(Duration::from_millis(100));
    };
    // The rig file's cameras are on the page, grey, saying why.
    assert_eq!(model["cameras"].as_array().unwrap().len(), 7, "{model}");
    assert_eq!(model["cameras"][0]["health"]["colour"], "grey");
    assert!(model["cameras"][0]["health"]["reason"].as_str().unwrap().contains("not running"), "{model}");
    assert!(model["cameras"][0]["calibration"]["text"].as_str().unwrap().contains("not calibrated"), "{model}");
    // A start while gaitd is away answers 503 with the reason, quickly.
    let own = format!("Origin: http://127.0.0.1:{}", a.port());
    let bearer = format!("Authorization: Bearer {}", s.token);
    let t0 = Instant::now();
    let (code, _, body) = req(a, "POST", "/api/start", &["Content-Type: application/json", &bearer, &own], "{}");
    assert_eq!(code, 503, "{body}");
    assert!(body.contains("gaitd is not running"), "{body}");
    assert!(t0.elapsed() < Duration::from_secs(5));
    assert_eq!(req(a, "GET", "/nowhere", &[], "").0, 404);
    assert_eq!(req(a, "DELETE", "/api/start", &[&bearer], "").0, 405);
}

#[test]
fn login_gives_an_http_only_strict_cookie_and_guessing_is_cut_short() {
    let s = screen("127.0.0.1:0");
    let a = addr(&s);
    let own = format!("Origin: http://127.0.0.1:{}", a.port());
    let json = "Content-Type: application/json";
    let (code, _, body) = req(a, "GET", "/api/session", &[], "");
    assert_eq!(code, 200);
    assert!(body.contains("\"authenticated\":false") && body.contains("\"exposure\":\"loopback\""), "{body}");
    // A script without Origin must use the bearer token.
    let (code, _, _) = req(a, "POST", "/api/login", &[json], &format!("{{\"token\":\"{}\"}}", s.token));
    assert_eq!(code, 403);
    let (code, head, body) = req(a, "POST", "/api/login", &[json, &own], &format!("{{\"token\":\"{}\"}}", s.token));
    assert_eq!(code, 200, "{body}");
    let cookie = head.lines().find_map(|l| l.strip_prefix("set-cookie: ")).unwrap().to_string();
    assert!(cookie.contains("HttpOnly") && cookie.contains("SameSite=Strict") && cookie.contains("Path=/"), "{cookie}");
    let cookie_h = format!("Cookie: {}", cookie.split(';').next().unwrap());
    let (_, _, body) = req(a, "GET", "/api/session", &[&cookie_h], "");
    let v: serde_json::Value = serde_json::from_str(&body).unwrap();
    assert_eq!(v["authenticated"], true);
    assert_eq!(v["csrf"].as_str().unwrap().len(), 64);
    // Wrong tokens: 401 ten times, then 429 even for the right one.
    for _ in 0..10 {
        assert_eq!(
            req(a, "POST", "/api/login", &[json, &own], "{\"token\":\"wrong-wrong-wrong-wrong-wrong-wrong\"}").0,
            401
        );
    }
    assert_eq!(req(a, "POST", "/api/login", &[json, &own], &format!("{{\"token\":\"{}\"}}", s.token)).0, 429);
    // Logging out ends the session.
    let csrf = format!("X-Gaitui-Csrf: {}", v["csrf"].as_str().unwrap());
    assert_eq!(req(a, "POST", "/api/logout", &[json, &own, &cookie_h, &csrf], "{}").0, 200);
    let (_, _, body) = req(a, "GET", "/api/session", &[&cookie_h], "");
    assert!(body.contains("\"authenticated\":false"), "{body}");
}

#[test]
fn on_the_network_only_the_login_page_is_public() {
    let s = screen("0.0.0.0:0");
    let a = addr(&s);
    assert_eq!(req(a, "GET", "/", &[], "").0, 200);
    assert_eq!(req(a, "GET", "/app.js", &[], "").0, 200);
    let (_, _, body) = req(a, "GET", "/api/session", &[], "");
    assert!(body.contains("\"exposure\":\"network\""), "{body}");
    for path in ["/api/status", "/api/preview/cam0", "/api/live"] {
        let (code, head, _) = req(a, "GET", path, &[], "");
        assert_eq!(code, 401, "{path}");
        assert!(head.contains("www-authenticate: Bearer"), "{head}");
    }
    let bearer = format!("Authorization: Bearer {}", s.token);
    assert_eq!(req(a, "GET", "/api/status", &[&bearer], "").0, 200);
    // Any host name, but our port only.
    let (code, _, _) = http(a, b"GET /api/status HTTP/1.1\r\nHost: labpc:1\r\nConnection: close\r\n\r\n");
    assert_eq!(code, 421);
}

#[test]
fn oversize_and_malformed_requests_get_4xx() {
    let s = screen("127.0.0.1:0");
    let a = addr(&s);
    let port = a.port();
    let big_head = format!("GET / HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\nX-Pad: {}\r\n\r\n", "p".repeat(20_000));
    assert_eq!(http(a, big_head.as_bytes()).0, 431);
    let long_url = format!("GET /{} HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\n\r\n", "u".repeat(20_000));
    let code = http(a, long_url.as_bytes()).0;
    assert!((400..500).contains(&code), "long url: {code}");
    assert_eq!(http(a, b"NOT HTTP AT ALL\r\n\r\n").0, 400);
    assert_eq!(http(a, b"GET / HTTP/1.1\r\n\r\n").0, 421, "no Host");
    let bearer = format!("Authorization: Bearer {}", s.token);
    let json = "Content-Type: application/json";
    let body = format!("{{\"name\":\"{}\"}}", "n".repeat(5000));
    assert_eq!(req(a, "POST", "/api/start", &[json, &bearer], &body).0, 413);
    assert_eq!(req(a, "POST", "/api/start", &[json, &bearer], "{\"record\":tru").0, 400);
    assert_eq!(req(a, "POST", "/api/start", &[json, &bearer], "{\"record\":\"yes\"}").0, 422);
    assert_eq!(req(a, "POST", "/api/start", &["Content-Type: text/plain", &bearer], "{}").0, 415);
    assert_eq!(req(a, "POST", "/api/start", &[json, &bearer], "{\"record\":true,\"name\":\"a/b\"}").0, 400);
    // A slow client that never finishes its head is cut off.
    let mut slow = TcpStream::connect(a).unwrap();
    slow.write_all(b"GET / HTTP/1.1\r\nHost: 127.0.0.1\r\n").unwrap();
    slow.set_read_timeout(Some(Duration::from_secs(20))).unwrap();
    let t0 = Instant::now();
    let mut buf = Vec::new();
    let _ = slow.read_to_end(&mut buf);
    assert!(t0.elapsed() < Duration::from_secs(15), "the half-sent request was not cut off");
    // And the server still answers.
    assert_eq!(req(a, "GET", "/", &[], "").0, 200);
    assert!(s.server.app().stats.refused.load(std::sync::atomic::Ordering::Relaxed) >= 1);
}
