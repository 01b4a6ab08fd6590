//! The HTTP side: the routes, the guard every request passes (host, site,
//! token, CSRF, size, time, log line), the live feed, the poller that keeps
//! the page model fresh, and [`Server`], which runs it all on its own tokio
//! runtime next to the preview and overlay threads.
//!
//! Routes (all under the guard, see [`crate::auth`]):
//!
//! | method | path | access | what |
//! |---|---|---|---|
//! | GET | `/`, `/app.js`, `/app.css`, `/favicon.svg` | public | the page, built in |
//! | GET | `/api/session` | public | logged in? the CSRF token |
//! | POST | `/api/login` | public | `{"token": ...}`: a session cookie |
//! | POST | `/api/logout` | write | ends the session |
//! | GET | `/api/status` | read | the page model ([`crate::view::PageModel`]) |
//! | GET | `/api/preview/{camera}` | read | the latest JPEG of a camera |
//! | GET | `/api/live` | read | WebSocket: model (text) and frames (binary, [`crate::preview`]) |
//! | POST | `/api/start` | write | `{"record": bool, "name": "trial-7"}` |
//! | POST | `/api/stop` | write | `{}` |
//! | POST | `/api/align-phase` | write | `{}`: align exposure phases |
//!
//! Limits: request head 16 KiB (431 beyond), body 4 KiB (413), JSON of the
//! exact shape only (415 for another content type, 400/422 for bad JSON or
//! unknown fields), 10 s to send the head, 60 s per request, 64 connections,
//! 16 live feeds, one start/stop at a time (409 while one runs). A refused
//! request changes nothing and is answered with a 4xx and one JSON line.

use crate::auth::{self, Access, Exposure, Facts, HostPolicy, LoginLimiter, Sessions, Token};
use crate::gaitd::{self, GaitdClient};
use crate::overlay::{OverlayFeed, OverlaySource, OverlayStore};
use crate::preview::{PreviewSet, PreviewTarget, Previews};
use crate::settings::Settings;
use crate::view::{self, ActionView, AlignView, CalibrationFile, DaemonState, History, Link, LinkEvent, PageModel};
use axum::body::Body;
use axum::extract::ws::{Message, Utf8Bytes, WebSocket, WebSocketUpgrade};
use axum::extract::{DefaultBodyLimit, Path as UrlPath, Request, State};
use axum::http::{HeaderMap, HeaderValue, Method, StatusCode, header};
use axum::middleware::{self, Next};
use axum::response::{IntoResponse, Response};
use axum::routing::{get, post};
use axum::{Json, Router};
use futures_util::{SinkExt, StreamExt};
use gaitrig_capture::control::Request as CtlRequest;
use gaitrig_core::clock::SharedClock;
use gaitrig_core::config::RigConfig;
use serde::{Deserialize, Serialize};
use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, AtomicU64, AtomicUsize, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, SystemTime};
use tokio::sync::{Notify, watch};
use tracing::{info, warn};

/// Largest request head (request line and headers), bytes.
pub const MAX_HEAD: usize = 16 * 1024;
/// Largest request body, bytes.
pub const MAX_BODY: usize = 4 * 1024;
/// Most open connections.
pub const MAX_CONNECTIONS: usize = 64;
/// Most live feeds at once.
pub const MAX_LIVE: usize = 16;
/// Time to send a request head.
const HEAD_TIMEOUT: Duration = Duration::from_secs(10);
/// Time to answer a request (start and stop wait for gaitd).
const REQUEST_TIMEOUT: Duration = Duration::from_secs(60);
/// A live feed that cannot take a message for this long is closed.
const SEND_TIMEOUT: Duration = Duration::from_secs(10);
/// Session lifetime after the last use, ns.
const SESSION_TTL_NS: u64 = 12 * 3600 * 1_000_000_000;

const INDEX_HTML: &str = include_str!("assets/index.html");
const APP_JS: &str = include_str!("assets/app.js");
const APP_CSS: &str = include_str!("assets/app.css");
const FAVICON_SVG: &str = include_str!("assets/favicon.svg");

/// Errors of starting the screen.
#[derive(Debug, thiserror::Error)]
pub enum UiError {
    /// The listen address.
    #[error("cannot listen on {addr}: {source}")]
    Bind {
        /// The address.
        addr: SocketAddr,
        /// The OS error.
        source: std::io::Error,
    },
    /// The token.
    #[error(transparent)]
    Token(#[from] auth::TokenError),
    /// Listening on the network without a token.
    #[error(
        "listening on the lab network ({addr}) needs the token file; create it with \
         `gaitui create-token {path}` (tools/install does): {path}"
    )]
    NetworkWithoutToken {
        /// The listen address.
        addr: SocketAddr,
        /// The token file.
        path: PathBuf,
    },
    /// Threads and the runtime.
    #[error("cannot start the screen's {what}: {source}")]
    Start {
        /// What.
        what: &'static str,
        /// The OS error.
        source: std::io::Error,
    },
}

/// What the screen runs against.
#[derive(Debug, Clone)]
pub struct UiConfig {
    /// Its settings.
    pub settings: Settings,
    /// gaitd's control socket.
    pub socket: PathBuf,
    /// The rig file (the cameras when gaitd is not running; gaitd's own
    /// file is used once it answers).
    pub rig_config: PathBuf,
    /// The calibration file (default: `calibration.toml` next to the rig file).
    pub calibration: Option<PathBuf>,
}

/// What the live feed and `/api/status` send.
#[derive(Debug, Clone)]
struct Published {
    model: Arc<PageModel>,
    json: Utf8Bytes,
}

/// Counters of the server.
#[derive(Debug, Default)]
pub struct ServerStats {
    /// Requests answered.
    pub requests: AtomicU64,
    /// Requests refused by the guard.
    pub refused: AtomicU64,
    /// Live feeds open.
    pub live: AtomicUsize,
    /// Frame messages sent.
    pub frames_sent: AtomicU64,
}

#[derive(Debug, Default)]
struct Jobs {
    action: Option<ActionView>,
    align: AlignView,
}

/// The shared state of the screen.
#[derive(Debug)]
pub struct App {
    settings: Settings,
    exposure: Exposure,
    hosts: HostPolicy,
    token: Option<Token>,
    sessions: Sessions,
    logins: LoginLimiter,
    clock: SharedClock,
    gaitd: GaitdClient,
    model: watch::Receiver<Published>,
    previews: watch::Receiver<Arc<PreviewSet>>,
    action_busy: tokio::sync::Mutex<()>,
    align_running: AtomicBool,
    jobs: Mutex<Jobs>,
    kick: Notify,
    /// The server's counters.
    pub stats: ServerStats,
}

/// The peer of a connection.
#[derive(Debug, Clone, Copy)]
struct Peer(SocketAddr);

/// What the guard found out about the caller.
#[derive(Debug, Clone, Default)]
struct Caller {
    session: Option<(String, String)>,
    bearer: bool,
}

fn json_error(status: u16, message: &str) -> Response {
    let code = StatusCode::from_u16(status).unwrap_or(StatusCode::BAD_REQUEST);
    let mut r = (code, Json(serde_json::json!({ "error": message }))).into_response();
    if status == 401 {
        r.headers_mut().insert(header::WWW_AUTHENTICATE, HeaderValue::from_static("Bearer realm=\"gaitui\""));
    }
    r
}

/// A JSON body of exactly type `T`; a refused body is answered like every
/// other refusal, with its 4xx and one JSON error line.
struct JsonBody<T>(T);

impl<S: Send + Sync, T: serde::de::DeserializeOwned> axum::extract::FromRequest<S> for JsonBody<T> {
    type Rejection = Response;

    async fn from_request(req: Request, state: &S) -> Result<Self, Response> {
        match Json::<T>::from_request(req, state).await {
            Ok(Json(v)) => Ok(JsonBody(v)),
            Err(e) => Err(json_error(e.status().as_u16(), &e.body_text())),
        }
    }
}

fn access_of(method: &Method, path: &str) -> Access {
    let read = *method == Method::GET || *method == Method::HEAD;
    match path {
        "/" | "/app.js" | "/app.css" | "/favicon.svg" | "/api/session" if read => Access::Public,
        "/api/login" if *method == Method::POST => Access::Public,
        _ if read => Access::Read,
        _ => Access::Write,
    }
}

fn header_str(h: &HeaderMap, name: impl axum::http::header::AsHeaderName) -> Option<&str> {
    h.get(name).and_then(|v| v.to_str().ok())
}

fn security_headers(h: &mut HeaderMap) {
    let set = |h: &mut HeaderMap, k: &'static str, v: &'static str| {
        h.insert(k, HeaderValue::from_static(v));
    };
    set(
        h,
        "content-security-policy",
        "default-src 'none'; script-src 'self'; style-src 'self'; img-src 'self' blob: data:; connect-src 'self'; \
         base-uri 'none'; form-action 'none'; frame-ancestors 'none'",
    );
    set(h, "x-frame-options", "DENY");
    set(h, "x-content-type-options", "nosniff");
    set(h, "referrer-policy", "no-referrer");
    set(h, "cross-origin-opener-policy", "same-origin");
    set(h, "cross-origin-resource-policy", "same-origin");
    if !h.contains_key(header::CACHE_CONTROL) {
        set(h, "cache-control", "no-store");
    }
}

async fn guard(State(app): State<Arc<App>>, mut req: Request, next: Next) -> Response {
    let t0 = tokio::time::Instant::now();
    let peer = req.extensions().get::<Peer>().map(|p| p.0);
    let method = req.method().clone();
    let path: String = req.uri().path().chars().take(200).collect();
    let access = access_of(&method, &path);
    let h = req.headers();
    let host = header_str(h, header::HOST);
    let now = app.clock.now();
    let bearer_ok = app
        .token
        .as_ref()
        .is_some_and(|t| header_str(h, header::AUTHORIZATION).and_then(auth::bearer).is_some_and(|b| t.matches(b)));
    let session = header_str(h, header::COOKIE)
        .and_then(|c| auth::cookie_value(c, auth::SESSION_COOKIE))
        .and_then(|id| app.sessions.check(id, now).map(|csrf| (id.to_string(), csrf)));
    let csrf_ok = session.as_ref().is_some_and(|(_, csrf)| {
        header_str(h, auth::CSRF_HEADER).is_some_and(|given| auth::constant_time_eq(given.as_bytes(), csrf.as_bytes()))
    });
    let websocket = header_str(h, header::UPGRADE).is_some_and(|u| u.eq_ignore_ascii_case("websocket"));
    let facts = Facts {
        exposure: app.exposure,
        host,
        origin: header_str(h, header::ORIGIN),
        fetch_site: header_str(h, "sec-fetch-site"),
        bearer_ok,
        session_ok: session.is_some(),
        csrf_ok,
        websocket,
    };
    let verdict = auth::decide(access, &facts, &app.hosts);
    let json_post = method == Method::POST
        && header_str(h, header::CONTENT_TYPE)
            .is_some_and(|c| c.split(';').next().is_some_and(|m| m.trim().eq_ignore_ascii_case("application/json")));
    let too_long =
        header_str(h, header::CONTENT_LENGTH).and_then(|l| l.parse::<u64>().ok()).is_some_and(|l| l > MAX_BODY as u64);
    let mut resp = match verdict {
        Err(r) => {
            app.stats.refused.fetch_add(1, Ordering::Relaxed);
            json_error(r.status(), &r.to_string())
        }
        Ok(()) if too_long => json_error(413, "request body too large"),
        Ok(()) if method == Method::POST && !json_post => json_error(415, "send JSON (Content-Type: application/json)"),
        Ok(()) => {
            req.extensions_mut().insert(Caller { session, bearer: bearer_ok });
            if websocket {
                next.run(req).await
            } else {
                match tokio::time::timeout(REQUEST_TIMEOUT, next.run(req)).await {
                    Ok(r) => r,
                    Err(_) => json_error(504, "the request took too long"),
                }
            }
        }
    };
    security_headers(resp.headers_mut());
    app.stats.requests.fetch_add(1, Ordering::Relaxed);
    let status = resp.status().as_u16();
    let ms = t0.elapsed().as_secs_f64() * 1e3;
    let peer = peer.map_or_else(|| "?".to_string(), |p| p.to_string());
    if status >= 400 {
        warn!(peer = %peer, method = %method, path = %path, status, ms, "request refused");
    } else {
        info!(peer = %peer, method = %method, path = %path, status, ms, "request");
    }
    resp
}

fn asset(content_type: &'static str, body: &'static str) -> Response {
    let mut r = ([(header::CONTENT_TYPE, content_type)], body).into_response();
    r.headers_mut().insert(header::CACHE_CONTROL, HeaderValue::from_static("no-cache"));
    r
}

#[derive(Debug, Serialize)]
struct SessionInfo {
    authenticated: bool,
    csrf: Option<String>,
    exposure: Exposure,
    token_configured: bool,
}

async fn session(State(app): State<Arc<App>>, req: Request) -> Json<SessionInfo> {
    let caller = req.extensions().get::<Caller>().cloned().unwrap_or_default();
    Json(SessionInfo {
        authenticated: caller.session.is_some() || caller.bearer,
        csrf: caller.session.map(|s| s.1),
        exposure: app.exposure,
        token_configured: app.token.is_some(),
    })
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct LoginBody {
    token: String,
}

fn session_cookie(value: &str, max_age_s: u64) -> HeaderValue {
    HeaderValue::from_str(&format!(
        "{}={value}; Path=/; HttpOnly; SameSite=Strict; Max-Age={max_age_s}",
        auth::SESSION_COOKIE
    ))
    .unwrap_or_else(|_| HeaderValue::from_static("gaitui_session=; Path=/; Max-Age=0"))
}

async fn login(State(app): State<Arc<App>>, headers: HeaderMap, JsonBody(body): JsonBody<LoginBody>) -> Response {
    let now = app.clock.now();
    if headers.get(header::ORIGIN).is_none() && headers.get("sec-fetch-site").is_none() {
        // Browsers mark their requests; a script should send the bearer token instead.
        return json_error(403, "log in from the page, or send Authorization: Bearer <token>");
    }
    let Some(token) = app.token.as_ref() else {
        return json_error(403, "this screen has no token file: it is view-only");
    };
    if !app.logins.allowed(now) {
        return json_error(429, "too many failed logins; wait a minute");
    }
    if !token.matches(&body.token) {
        app.logins.failed(now);
        return json_error(401, "wrong token");
    }
    match app.sessions.create(now) {
        Ok((id, csrf)) => {
            let mut r = Json(serde_json::json!({ "csrf": csrf })).into_response();
            r.headers_mut().insert(header::SET_COOKIE, session_cookie(&id, SESSION_TTL_NS / 1_000_000_000));
            r
        }
        Err(e) => json_error(500, &e.to_string()),
    }
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct Empty {}

async fn logout(State(app): State<Arc<App>>, req: Request) -> Response {
    let caller = req.extensions().get::<Caller>().cloned().unwrap_or_default();
    if let Some((id, _)) = caller.session {
        app.sessions.remove(&id);
    }
    let mut r = Json(serde_json::json!({ "ok": true })).into_response();
    r.headers_mut().insert(header::SET_COOKIE, session_cookie("", 0));
    r
}

async fn status(State(app): State<Arc<App>>) -> Response {
    let p = app.model.borrow().clone();
    ([(header::CONTENT_TYPE, "application/json")], p.json.as_str().to_string()).into_response()
}

async fn preview(State(app): State<Arc<App>>, UrlPath(camera): UrlPath<String>) -> Response {
    let id = camera.strip_suffix(".jpg").unwrap_or(&camera);
    let set = app.previews.borrow().clone();
    let frame = set.cameras.iter().position(|c| c == id).and_then(|i| set.frames.get(i).cloned().flatten());
    match frame {
        Some(f) => {
            let mut r = ([(header::CONTENT_TYPE, "image/jpeg")], Body::from(f.jpeg())).into_response();
            if let Ok(v) = HeaderValue::from_str(&f.sequence.to_string()) {
                r.headers_mut().insert("x-frame-sequence", v);
            }
            r
        }
        None if set.cameras.iter().any(|c| c == id) => json_error(404, "no preview of this camera yet"),
        None => json_error(404, "no such camera"),
    }
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct StartBody {
    #[serde(default)]
    record: bool,
    #[serde(default)]
    name: Option<String>,
}

#[derive(Debug, Serialize)]
struct ActionAnswer {
    ok: bool,
    changed: bool,
    message: String,
}

impl App {
    fn remember(&self, what: &str, r: &Result<(bool, String), gaitd::CallError>) {
        let v = gaitd::action_view(what, r);
        if let Ok(mut j) = self.jobs.lock() {
            j.action = Some(v);
        }
        self.kick.notify_one();
    }

    fn answer(&self, what: &str, r: Result<(bool, String), gaitd::CallError>) -> Response {
        self.remember(what, &r);
        match r {
            Ok((changed, message)) => Json(ActionAnswer { ok: true, changed, message }).into_response(),
            Err(e) => json_error(e.http_status(), &e.to_string()),
        }
    }
}

async fn start(State(app): State<Arc<App>>, JsonBody(body): JsonBody<StartBody>) -> Response {
    let path = if body.record {
        match gaitd::recording_path(&app.settings.recordings_dir, body.name.as_deref(), app.clock.realtime_ns()) {
            Ok(p) if p.exists() => {
                return json_error(409, &format!("a recording of that name exists: {}", p.display()));
            }
            Ok(p) => Some(p),
            Err(e) => return json_error(400, &e.to_string()),
        }
    } else {
        if body.name.is_some() {
            return json_error(400, "a name is for a recording: send \"record\": true");
        }
        None
    };
    let Ok(_busy) = app.action_busy.try_lock() else {
        return json_error(409, "another start or stop is under way");
    };
    let what = if path.is_some() { "record" } else { "start" };
    // gaitd records from the start of a run: recording while capturing
    // means stopping and starting again.
    let mut restarted = false;
    if let Some(p) = &path {
        match app.gaitd.status().await {
            Ok(s) if s.capturing => {
                if let Some(r) = &s.recording {
                    return json_error(409, &format!("already recording to {}", r.display()));
                }
                if let Err(e) = app.gaitd.act(CtlRequest::Stop).await {
                    return app.answer(what, Err(e));
                }
                restarted = true;
                info!(file = %p.display(), "stopped capture to start it again with a recording");
            }
            Ok(_) => {}
            Err(e) => return app.answer(what, Err(e)),
        }
    }
    let r = app.gaitd.act(CtlRequest::Start { record: path.clone() }).await;
    let r = r.map(|(changed, m)| match (&path, restarted) {
        (Some(p), true) => (true, format!("capture restarted to record to {}: {m}", p.display())),
        (Some(p), false) => (changed, format!("recording to {}: {m}", p.display())),
        (None, _) => (changed, m),
    });
    app.answer(what, r)
}

async fn stop(State(app): State<Arc<App>>, JsonBody(_): JsonBody<Empty>) -> Response {
    let Ok(_busy) = app.action_busy.try_lock() else {
        return json_error(409, "another start or stop is under way");
    };
    let r = app.gaitd.act(CtlRequest::Stop).await;
    app.answer("stop", r)
}

async fn align(State(app): State<Arc<App>>, JsonBody(_): JsonBody<Empty>) -> Response {
    let model = app.model.borrow().model.clone();
    if !model.capturing {
        return json_error(409, "the rig is not capturing; start it first");
    }
    if app.align_running.swap(true, Ordering::SeqCst) {
        return json_error(409, "phase alignment is already running");
    }
    let tolerance = model.phase_tolerance_ms.unwrap_or(1.0);
    let a = app.clone();
    tokio::spawn(async move {
        let progress = |v: AlignView| {
            if let Ok(mut j) = a.jobs.lock() {
                j.align = v;
            }
        };
        let done = gaitd::align_phase(&a.gaitd, tolerance, 60, Duration::from_secs(120), &progress).await;
        info!("phase alignment: {done:?}");
        progress(done);
        a.align_running.store(false, Ordering::SeqCst);
        a.kick.notify_one();
    });
    (StatusCode::ACCEPTED, Json(ActionAnswer { ok: true, changed: true, message: "aligning phases".into() }))
        .into_response()
}

async fn live(State(app): State<Arc<App>>, ws: WebSocketUpgrade) -> Response {
    if app.stats.live.load(Ordering::Relaxed) >= MAX_LIVE {
        return json_error(503, "too many open screens");
    }
    ws.max_message_size(4096).max_frame_size(4096).on_upgrade(move |socket| feed(socket, app))
}

/// One browser's live feed: the model whenever it changes, and every
/// camera's newest frame whenever the preview thread took one.
async fn feed(socket: WebSocket, app: Arc<App>) {
    app.stats.live.fetch_add(1, Ordering::Relaxed);
    let (mut tx, mut rx) = socket.split();
    let mut model = app.model.clone();
    let mut previews = app.previews.clone();
    let mut sent: Vec<Option<u64>> = Vec::new();
    let mut frames = 0u64;
    let first = model.borrow_and_update().json.clone();
    let mut ok = tokio::time::timeout(SEND_TIMEOUT, tx.send(Message::Text(first))).await.is_ok_and(|r| r.is_ok());
    previews.mark_changed();
    while ok {
        tokio::select! {
            r = model.changed() => {
                if r.is_err() { break; }
                let json = model.borrow_and_update().json.clone();
                ok = tokio::time::timeout(SEND_TIMEOUT, tx.send(Message::Text(json))).await.is_ok_and(|r| r.is_ok());
            }
            r = previews.changed() => {
                if r.is_err() { break; }
                let set = previews.borrow_and_update().clone();
                sent.resize(set.frames.len(), None);
                for (i, f) in set.frames.iter().enumerate() {
                    let Some(f) = f else { continue };
                    if sent[i] == Some(f.sequence) { continue; }
                    sent[i] = Some(f.sequence);
                    ok = tokio::time::timeout(SEND_TIMEOUT, tx.send(Message::Binary(f.message.clone()))).await.is_ok_and(|r| r.is_ok());
                    if !ok { break; }
                    frames += 1;
                    app.stats.frames_sent.fetch_add(1, Ordering::Relaxed);
                }
            }
            m = rx.next() => match m {
                None | Some(Err(_)) | Some(Ok(Message::Close(_))) => break,
                Some(Ok(_)) => {}
            }
        }
    }
    app.stats.live.fetch_sub(1, Ordering::Relaxed);
    info!(frames, "live feed closed");
}

/// The router with its guard and limits.
pub fn router(app: Arc<App>) -> Router {
    Router::new()
        .route("/", get(|| async { asset("text/html; charset=utf-8", INDEX_HTML) }))
        .route("/app.js", get(|| async { asset("text/javascript; charset=utf-8", APP_JS) }))
        .route("/app.css", get(|| async { asset("text/css; charset=utf-8", APP_CSS) }))
        .route("/favicon.svg", get(|| async { asset("image/svg+xml", FAVICON_SVG) }))
        .route("/api/session", get(session))
        .route("/api/login", post(login))
        .route("/api/logout", post(logout))
        .route("/api/status", get(status))
        .route("/api/preview/{camera}", get(preview))
        .route("/api/live", get(live))
        .route("/api/start", post(start))
        .route("/api/stop", post(stop))
        .route("/api/align-phase", post(align))
        .fallback(|| async { json_error(404, "no such page") })
        .layer(DefaultBodyLimit::max(MAX_BODY))
        .layer(middleware::from_fn_with_state(app.clone(), guard))
        .with_state(app)
}

/// A file read again when it changes on disk.
#[derive(Debug)]
struct Watched<T> {
    path: PathBuf,
    stamp: Option<(SystemTime, u64)>,
    value: Option<Result<T, String>>,
}

impl<T> Watched<T> {
    fn new() -> Watched<T> {
        Watched { path: PathBuf::new(), stamp: None, value: None }
    }

    fn get(&mut self, path: &Path, load: impl FnOnce(&Path) -> Result<T, String>) -> &Result<T, String> {
        let stamp = std::fs::metadata(path).ok().and_then(|m| Some((m.modified().ok()?, m.len())));
        if self.value.is_none() || self.path != path || self.stamp != stamp {
            self.path = path.to_path_buf();
            self.stamp = stamp;
            self.value = Some(load(path));
        }
        self.value.get_or_insert_with(|| Err("not read".into()))
    }
}

fn calibration_file(path: &Path) -> CalibrationFile {
    match gaitrig_core::calibration::load(path) {
        Ok(calibration) => CalibrationFile::Loaded { path: path.to_path_buf(), calibration },
        Err(gaitrig_core::calibration::StoreError::Io { source, .. })
            if source.kind() == std::io::ErrorKind::NotFound =>
        {
            CalibrationFile::Missing { path: path.to_path_buf() }
        }
        Err(e) => CalibrationFile::Unreadable { path: path.to_path_buf(), message: e.to_string() },
    }
}

/// Polls gaitd at the status rate (at once after an action), keeps the page
/// model and the preview target up to date.
async fn poller(
    app: Arc<App>,
    cfg: UiConfig,
    model_tx: watch::Sender<Published>,
    target_tx: watch::Sender<PreviewTarget>,
    overlays: Arc<OverlayStore>,
) {
    let period = Duration::from_secs_f64(1.0 / app.settings.status_hz);
    let mut link = Link::default();
    let mut history = History::default();
    let mut rig: Watched<RigConfig> = Watched::new();
    let mut cal: Watched<CalibrationFile> = Watched::new();
    loop {
        let polled = app.gaitd.status().await;
        let now = app.clock.now();
        let poll = match &polled {
            Ok(s) => view::Poll::Answered { pid: s.pid },
            Err(e) => e.poll(),
        };
        match link.observe(now, &poll) {
            LinkEvent::Came => info!("gaitd answers: {}", link.message),
            LinkEvent::Restarted => {
                warn!("gaitd restarted: {}", link.message);
                history.clear();
            }
            LinkEvent::Went => {
                warn!("gaitd went away: {}", link.message);
                history.clear();
            }
            LinkEvent::Same => {}
        }
        let status = polled.ok();
        let rig_path = status.as_ref().map_or_else(|| cfg.rig_config.clone(), |s| s.config.clone());
        let mut problems = Vec::new();
        let rig_cfg = match rig.get(&rig_path, |p| gaitrig_core::config::load(p).map_err(|e| e.to_string())) {
            Ok(r) => Some(r.clone()),
            Err(e) => {
                problems.push(format!("rig file: {e}"));
                None
            }
        };
        let cal_path = cfg
            .calibration
            .clone()
            .unwrap_or_else(|| gaitrig_capture::undistort::daemon::default_calibration_path(&rig_path));
        let cal_file = cal
            .get(&cal_path, |p| Ok(calibration_file(p)))
            .clone()
            .unwrap_or_else(|e| CalibrationFile::Unreadable { path: cal_path.clone(), message: e });
        if let Some(s) = &status {
            let rec_bytes = view::Taps::of(s).recorder.map(|r| r.bytes);
            history.record(now, s, rec_bytes);
        }
        let disk_dir = status
            .as_ref()
            .and_then(|s| s.recording.as_ref())
            .and_then(|r| r.parent().map(Path::to_path_buf))
            .unwrap_or_else(|| app.settings.recordings_dir.clone());
        let disk = view::disk_space(&disk_dir);
        let (align, action) = match app.jobs.lock() {
            Ok(j) => (j.align.clone(), j.action.clone()),
            Err(_) => (AlignView::Idle, None),
        };
        let lookup = |id: &str| overlays.latest(id, now);
        let model = view::build(view::Inputs {
            realtime_ns: app.clock.realtime_ns(),
            link: &link,
            status: status.as_ref(),
            rig: rig_cfg.as_ref(),
            calibration: &cal_file,
            history: &history,
            disk,
            align: &align,
            action: action.as_ref(),
            overlays: &lookup,
            preview_fps: app.settings.preview_fps,
            problems,
        });
        let target = PreviewTarget {
            prefix: status
                .as_ref()
                .map(|s| s.service_prefix.clone())
                .or(rig_cfg.as_ref().map(|r| r.publish.service_prefix.clone()))
                .unwrap_or_default(),
            cameras: model.cameras.iter().map(|c| c.id.clone()).collect(),
            generation: link.generation,
            up: link.state == DaemonState::Up,
        };
        target_tx.send_if_modified(|t| {
            if *t != target {
                *t = target;
                true
            } else {
                false
            }
        });
        model_tx.send_if_modified(|p| {
            if *p.model == model {
                return false;
            }
            match serde_json::to_string(&serde_json::json!({ "type": "model", "model": &model })) {
                Ok(json) => {
                    *p = Published { model: Arc::new(model), json: json.into() };
                    true
                }
                Err(e) => {
                    warn!("cannot encode the page model: {e}");
                    false
                }
            }
        });
        tokio::select! {
            _ = tokio::time::sleep(period) => {}
            _ = app.kick.notified() => {}
        }
    }
}

async fn accept_loop(listener: tokio::net::TcpListener, router: Router, mut stop: watch::Receiver<bool>) {
    let slots = Arc::new(tokio::sync::Semaphore::new(MAX_CONNECTIONS));
    loop {
        let (stream, peer) = tokio::select! {
            r = listener.accept() => match r {
                Ok(x) => x,
                Err(e) => {
                    warn!("accept: {e}");
                    tokio::time::sleep(Duration::from_millis(100)).await;
                    continue;
                }
            },
            _ = stop.changed() => return,
        };
        let Ok(permit) = slots.clone().try_acquire_owned() else {
            warn!(peer = %peer, "too many connections; closing this one");
            continue;
        };
        let _ = stream.set_nodelay(true);
        let router = router.clone();
        let mut stop = stop.clone();
        tokio::spawn(async move {
            let svc = tower::service_fn(move |mut req: axum::http::Request<hyper::body::Incoming>| {
                req.extensions_mut().insert(Peer(peer));
                let mut r = router.clone();
                async move { tower::Service::call(&mut r, req.map(Body::new)).await }
            });
            let io = hyper_util::rt::TokioIo::new(stream);
            let mut builder = hyper::server::conn::http1::Builder::new();
            builder.max_buf_size(MAX_HEAD).header_read_timeout(HEAD_TIMEOUT).timer(hyper_util::rt::TokioTimer::new());
            let conn = builder.serve_connection(io, hyper_util::service::TowerToHyperService::new(svc)).with_upgrades();
            let mut conn = std::pin::pin!(conn);
            tokio::select! {
                r = conn.as_mut() => {
                    if let Err(e) = r {
                        tracing::debug!(peer = %peer, "connection: {e}");
                    }
                }
                _ = stop.changed() => {
                    conn.as_mut().graceful_shutdown();
                    let _ = tokio::time::timeout(Duration::from_secs(2), conn).await;
                }
            }
            drop(permit);
        });
    }
}

/// A running screen: its runtime, threads and listener. Dropping it (or
/// [`Server::stop`]) ends them.
#[derive(Debug)]
pub struct Server {
    addr: SocketAddr,
    app: Arc<App>,
    stop: watch::Sender<bool>,
    runtime: Option<tokio::runtime::Runtime>,
    previews: Option<Previews>,
    _overlay: Option<OverlayFeed>,
}

impl Server {
    /// Binds the listener and starts everything; returns once it accepts.
    pub fn start(cfg: UiConfig, clock: SharedClock) -> Result<Server, UiError> {
        let s = &cfg.settings;
        let exposure = Exposure::of(&s.listen);
        let token = match Token::load(&s.token_file) {
            Ok(t) => Some(t),
            Err(auth::TokenError::Io { source, .. }) if source.kind() == std::io::ErrorKind::NotFound => {
                if exposure == Exposure::Network {
                    return Err(UiError::NetworkWithoutToken { addr: s.listen, path: s.token_file.clone() });
                }
                warn!(
                    "no token file at {}: the screen is view-only (start, stop and record refused)",
                    s.token_file.display()
                );
                None
            }
            Err(e) => return Err(e.into()),
        };
        let runtime = tokio::runtime::Builder::new_multi_thread()
            .worker_threads(2)
            .max_blocking_threads(8)
            .thread_name("gaitui-rt")
            .enable_all()
            .build()
            .map_err(|source| UiError::Start { what: "runtime", source })?;
        let std_listener =
            std::net::TcpListener::bind(s.listen).map_err(|source| UiError::Bind { addr: s.listen, source })?;
        let addr = std_listener.local_addr().map_err(|source| UiError::Bind { addr: s.listen, source })?;
        std_listener.set_nonblocking(true).map_err(|source| UiError::Bind { addr, source })?;
        let overlays = Arc::new(OverlayStore::default());
        let overlay = if s.overlay_socket.as_os_str().is_empty() {
            None
        } else {
            match OverlayFeed::start(&s.overlay_socket, overlays.clone(), clock.clone()) {
                Ok(f) => Some(f),
                Err(e) => {
                    warn!("no overlays: {e}");
                    None
                }
            }
        };
        let (target_tx, target_rx) = watch::channel(PreviewTarget::default());
        let (preview_tx, preview_rx) = watch::channel(Arc::new(PreviewSet::default()));
        let previews = Previews::start(s.preview_fps, clock.clone(), target_rx, preview_tx)
            .map_err(|source| UiError::Start { what: "preview thread", source })?;
        let (model_tx, model_rx) = watch::channel(Published {
            model: Arc::new(view::build(view::Inputs {
                realtime_ns: clock.realtime_ns(),
                link: &Link::default(),
                status: None,
                rig: None,
                calibration: &CalibrationFile::Missing { path: PathBuf::new() },
                history: &History::default(),
                disk: None,
                align: &AlignView::Idle,
                action: None,
                overlays: &|_| None,
                preview_fps: s.preview_fps,
                problems: Vec::new(),
            })),
            json: Utf8Bytes::from_static("{\"type\":\"model\",\"model\":null}"),
        });
        let app = Arc::new(App {
            settings: s.clone(),
            exposure,
            hosts: HostPolicy::new(exposure, addr.port(), s.allowed_hosts.clone()),
            token,
            sessions: Sessions::new(32, SESSION_TTL_NS),
            logins: LoginLimiter::new(10, 60_000_000_000),
            clock,
            gaitd: GaitdClient {
                socket: cfg.socket.clone(),
                status_timeout: Duration::from_secs_f64(s.status_timeout_s),
                action_timeout: Duration::from_secs_f64(s.action_timeout_s),
            },
            model: model_rx,
            previews: preview_rx,
            action_busy: tokio::sync::Mutex::new(()),
            align_running: AtomicBool::new(false),
            jobs: Mutex::new(Jobs::default()),
            kick: Notify::new(),
            stats: ServerStats::default(),
        });
        let (stop, stop_rx) = watch::channel(false);
        let router = router(app.clone());
        runtime.block_on(async {
            let listener =
                tokio::net::TcpListener::from_std(std_listener).map_err(|source| UiError::Bind { addr, source })?;
            tokio::spawn(accept_loop(listener, router, stop_rx));
            tokio::spawn(poller(app.clone(), cfg.clone(), model_tx, target_tx, overlays));
            Ok::<(), UiError>(())
        })?;
        info!(
            "the operator's screen is at http://{addr}/ ({}; gaitd at {})",
            match exposure {
                Exposure::Loopback => "this PC only",
                Exposure::Network => "the lab network, token needed",
            },
            cfg.socket.display()
        );
        Ok(Server { addr, app, stop, runtime: Some(runtime), previews: Some(previews), _overlay: overlay })
    }

    /// The address it listens on.
    pub fn addr(&self) -> SocketAddr {
        self.addr
    }

    /// Its shared state (counters).
    pub fn app(&self) -> &Arc<App> {
        &self.app
    }

    /// Runs until SIGTERM or SIGINT.
    pub fn run_until_signal(self) -> Result<(), UiError> {
        if let Some(rt) = &self.runtime {
            rt.block_on(async {
                let mut term = tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate())
                    .map_err(|source| UiError::Start { what: "signal handler", source })?;
                tokio::select! {
                    _ = term.recv() => info!("SIGTERM: stopping"),
                    _ = tokio::signal::ctrl_c() => info!("SIGINT: stopping"),
                }
                Ok::<(), UiError>(())
            })?;
        }
        self.stop();
        Ok(())
    }

    /// Stops it.
    pub fn stop(mut self) {
        self.shutdown();
    }

    fn shutdown(&mut self) {
        let _ = self.stop.send(true);
        if let Some(rt) = self.runtime.take() {
            rt.block_on(async { tokio::time::sleep(Duration::from_millis(50)).await });
            rt.shutdown_timeout(Duration::from_secs(3));
        }
        self.previews.take();
    }
}

impl Drop for Server {
    fn drop(&mut self) {
        self.shutdown();
    }
}
