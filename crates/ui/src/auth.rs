//! Who may use the operator's screen, and how a browser proves it.
//!
//! Two exposures ([`Exposure`]), decided by the listen address:
//!
//! - **Loopback** (the default, `127.0.0.1`): anyone on the PC may *look*
//!   (the page, the status, the previews); every *state-changing* request
//!   (start, stop, record, align) needs the token.
//! - **Network** (any other address): every request but the login page and
//!   its assets needs the token, from whatever peer (a proxy on the PC would
//!   otherwise make the network look local).
//!
//! The token is a secret in a file readable by group `gaitrig` only
//! ([`Token::load`] refuses a file that others may read), created at install
//! ([`create_token_file`]), so whoever can read it may already use `gaitctl`.
//! A browser logs in once with it (`POST /api/login`) and gets a session
//! cookie (`HttpOnly`, `SameSite=Strict`) and a CSRF token; scripts send
//! `Authorization: Bearer <token>` instead.
//!
//! [`decide`] is the whole rule, a pure function of the request's facts:
//!
//! 1. The `Host` header must name this server ([`HostPolicy`]): on loopback
//!    only `127.0.0.1`, `localhost` or `[::1]` with our port, which stops DNS
//!    rebinding.
//! 2. A request that says it comes from another site (an `Origin` other than
//!    our own, `Sec-Fetch-Site: cross-site` or `same-site`) is refused.
//! 3. Reads need a session or the bearer token on the network.
//! 4. Writes need the bearer token, or a session *and* its CSRF token in the
//!    `X-Gaitui-Csrf` header *and* our own `Origin` (which browsers always
//!    send on a POST, and which no other site can forge).
//!
//! ```
//! use gaitrig_ui::auth::{decide, Access, Exposure, Facts, HostPolicy, Refusal};
//! let hosts = HostPolicy::new(Exposure::Loopback, 8470, vec![]);
//! let page = Facts { host: Some("127.0.0.1:8470"), ..Facts::default() };
//! assert_eq!(decide(Access::Read, &page, &hosts), Ok(()));
//! // A write without the token, even from our own page, is refused.
//! let write = Facts { origin: Some("http://127.0.0.1:8470"), ..page };
//! assert_eq!(decide(Access::Write, &write, &hosts), Err(Refusal::NeedToken));
//! // Another site's page posting to us is refused before anything else.
//! let evil = Facts { origin: Some("http://evil.example"), session_ok: true, csrf_ok: true, ..page };
//! assert_eq!(decide(Access::Write, &evil, &hosts), Err(Refusal::CrossSite));
//! // A rebinding attack arrives with the attacker's host name.
//! let rebound = Facts { host: Some("evil.example:8470"), ..page };
//! assert_eq!(decide(Access::Read, &rebound, &hosts), Err(Refusal::BadHost));
//! ```

use gaitrig_core::clock::MonoNs;
use sha2::{Digest, Sha256};
use std::net::SocketAddr;
use std::os::unix::fs::{OpenOptionsExt, PermissionsExt};
use std::path::{Path, PathBuf};
use std::sync::Mutex;

/// Where an installed rig keeps the token.
pub const DEFAULT_TOKEN_PATH: &str = "/etc/gaitrig/ui.token";
/// The session cookie's name.
pub const SESSION_COOKIE: &str = "gaitui_session";
/// The header that carries the session's CSRF token.
pub const CSRF_HEADER: &str = "x-gaitui-csrf";
/// Shortest token accepted, characters.
pub const MIN_TOKEN_LEN: usize = 32;
/// Longest token accepted, characters.
pub const MAX_TOKEN_LEN: usize = 256;

/// Who can reach the server.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Exposure {
    /// Listening on a loopback address: only this PC.
    Loopback,
    /// Listening on another address: the lab network.
    Network,
}

impl Exposure {
    /// The exposure of a listen address.
    pub fn of(addr: &SocketAddr) -> Exposure {
        if addr.ip().is_loopback() { Exposure::Loopback } else { Exposure::Network }
    }
}

/// Errors of the token file.
#[derive(Debug, thiserror::Error)]
pub enum TokenError {
    /// The file could not be read or written.
    #[error("cannot {action} the token file: {source}: {path}")]
    Io {
        /// What was being done.
        action: &'static str,
        /// The OS error.
        source: std::io::Error,
        /// The file.
        path: PathBuf,
    },
    /// Others may read it.
    #[error(
        "the token file may be read by any user (mode {mode:04o}); make it readable by group gaitrig only \
         (chown root:gaitrig, chmod 0640): {path}"
    )]
    TooOpen {
        /// Its permission bits.
        mode: u32,
        /// The file.
        path: PathBuf,
    },
    /// Too short, too long or not printable.
    #[error(
        "the token must be {MIN_TOKEN_LEN} to {MAX_TOKEN_LEN} printable ASCII characters without spaces, \
         got {len} characters: {path}"
    )]
    Malformed {
        /// Its length.
        len: usize,
        /// The file (or `<given>`).
        path: PathBuf,
    },
    /// No randomness.
    #[error("cannot draw random bytes for a token or session: {0}")]
    Random(getrandom::Error),
}

/// The shared secret. Its `Debug` shows no part of it.
#[derive(Clone)]
pub struct Token {
    secret: String,
    digest: [u8; 32],
}

impl std::fmt::Debug for Token {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("Token(<secret>)")
    }
}

/// `n` random bytes as lower-case hex.
pub fn random_hex(n: usize) -> Result<String, TokenError> {
    let mut b = vec![0u8; n];
    getrandom::fill(&mut b).map_err(TokenError::Random)?;
    Ok(hex::encode(b))
}

fn digest(s: &str) -> [u8; 32] {
    Sha256::digest(s.as_bytes()).into()
}

/// Equality that takes the same time wherever the inputs differ.
pub fn constant_time_eq(a: &[u8], b: &[u8]) -> bool {
    if a.len() != b.len() {
        return false;
    }
    a.iter().zip(b).fold(0u8, |acc, (x, y)| acc | (x ^ y)) == 0
}

impl Token {
    /// A token from its text (trimmed); `path` names it in errors.
    pub fn parse(text: &str, path: &Path) -> Result<Token, TokenError> {
        let secret = text.trim();
        let len = secret.chars().count();
        if !(MIN_TOKEN_LEN..=MAX_TOKEN_LEN).contains(&len) || !secret.bytes().all(|b| b.is_ascii_graphic()) {
            return Err(TokenError::Malformed { len, path: path.to_path_buf() });
        }
        Ok(Token { secret: secret.to_string(), digest: digest(secret) })
    }

    /// Reads the token file, refusing one that users outside its group may read.
    pub fn load(path: &Path) -> Result<Token, TokenError> {
        let io = |action| move |source| TokenError::Io { action, source, path: path.to_path_buf() };
        let meta = std::fs::metadata(path).map_err(io("read"))?;
        let mode = meta.permissions().mode() & 0o7777;
        if mode & 0o007 != 0 {
            return Err(TokenError::TooOpen { mode, path: path.to_path_buf() });
        }
        let text = std::fs::read_to_string(path).map_err(io("read"))?;
        Token::parse(&text, path)
    }

    /// A fresh random token (32 bytes, 64 hex characters).
    pub fn generate() -> Result<Token, TokenError> {
        let s = random_hex(32)?;
        Token::parse(&s, Path::new("<generated>"))
    }

    /// Whether `candidate` is the token (compared in constant time).
    pub fn matches(&self, candidate: &str) -> bool {
        constant_time_eq(&digest(candidate.trim()), &self.digest)
    }

    /// The secret, for the file and the login link.
    pub fn secret(&self) -> &str {
        &self.secret
    }
}

/// Creates the token file (mode 0640, group `gid` when given) unless it
/// exists, and returns the token it holds. Run at install.
pub fn create_token_file(path: &Path, gid: Option<u32>) -> Result<Token, TokenError> {
    let io = |action| move |source| TokenError::Io { action, source, path: path.to_path_buf() };
    if path.exists() {
        return Token::load(path);
    }
    let token = Token::generate()?;
    let tmp = path.with_extension("token.tmp");
    let _ = std::fs::remove_file(&tmp);
    {
        use std::io::Write;
        let mut f =
            std::fs::OpenOptions::new().write(true).create_new(true).mode(0o600).open(&tmp).map_err(io("create"))?;
        f.write_all(format!("{}\n", token.secret()).as_bytes()).map_err(io("write"))?;
        f.sync_all().map_err(io("write"))?;
    }
    if let Some(g) = gid {
        nix::unistd::chown(&tmp, None, Some(nix::unistd::Gid::from_raw(g))).map_err(|e| TokenError::Io {
            action: "chown",
            source: e.into(),
            path: path.to_path_buf(),
        })?;
    }
    std::fs::set_permissions(&tmp, std::fs::Permissions::from_mode(0o640)).map_err(io("chmod"))?;
    std::fs::rename(&tmp, path).map_err(io("rename"))?;
    Ok(token)
}

/// The `Host` names this server answers to.
#[derive(Debug, Clone)]
pub struct HostPolicy {
    exposure: Exposure,
    port: u16,
    extra: Vec<String>,
}

impl HostPolicy {
    /// On loopback: `127.0.0.1`, `localhost` and `[::1]` with `port`, and
    /// `extra`. On the network: any host when `extra` is empty, else only
    /// the loopback names and `extra` (`name` or `name:port`).
    pub fn new(exposure: Exposure, port: u16, extra: Vec<String>) -> HostPolicy {
        HostPolicy { exposure, port, extra: extra.into_iter().map(|h| h.to_ascii_lowercase()).collect() }
    }

    /// Whether a `Host` header names us.
    pub fn allows(&self, host: &str) -> bool {
        let host = host.trim().to_ascii_lowercase();
        let Some((name, port)) = split_host(&host) else { return false };
        let port_ok = port.unwrap_or(80) == self.port;
        if port_ok && matches!(name, "127.0.0.1" | "localhost" | "[::1]") {
            return true;
        }
        if self.extra.iter().any(|e| *e == host || (port_ok && *e == name)) {
            return true;
        }
        self.exposure == Exposure::Network && self.extra.is_empty() && port_ok
    }
}

/// `name[:port]` of a Host header; `None` when malformed.
fn split_host(host: &str) -> Option<(&str, Option<u16>)> {
    if host.is_empty() || host.len() > 255 || !host.bytes().all(|b| b.is_ascii_graphic()) || host.contains('/') {
        return None;
    }
    if host.starts_with('[') {
        let end = host.find(']')?;
        let (name, rest) = host.split_at(end + 1);
        return match rest.strip_prefix(':') {
            Some(p) => Some((name, Some(p.parse().ok()?))),
            None if rest.is_empty() => Some((name, None)),
            None => None,
        };
    }
    match host.rsplit_once(':') {
        Some((name, p)) if !name.is_empty() && !name.contains(':') => Some((name, Some(p.parse().ok()?))),
        Some(_) => None,
        None => Some((host, None)),
    }
}

/// Whether an `Origin` header is this server's own (`http://` or `https://`
/// followed by exactly the `Host`).
pub fn same_origin(origin: &str, host: &str) -> bool {
    let o = origin.trim().to_ascii_lowercase();
    let h = host.trim().to_ascii_lowercase();
    o.strip_prefix("http://").or_else(|| o.strip_prefix("https://")).is_some_and(|rest| rest == h)
}

/// What a request does.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Access {
    /// The login page, its assets, the login itself.
    Public,
    /// Looking: status, previews, the live feed.
    Read,
    /// Changing the rig's state.
    Write,
}

/// What [`decide`] needs to know about a request.
#[derive(Debug, Clone, Copy)]
pub struct Facts<'a> {
    /// Who can reach the server.
    pub exposure: Exposure,
    /// The `Host` header.
    pub host: Option<&'a str>,
    /// The `Origin` header.
    pub origin: Option<&'a str>,
    /// The `Sec-Fetch-Site` header.
    pub fetch_site: Option<&'a str>,
    /// `Authorization: Bearer` carried the token.
    pub bearer_ok: bool,
    /// The session cookie names a live session.
    pub session_ok: bool,
    /// The CSRF header matches that session.
    pub csrf_ok: bool,
    /// A WebSocket upgrade (always from a browser's script).
    pub websocket: bool,
}

impl Default for Facts<'_> {
    fn default() -> Self {
        Facts {
            exposure: Exposure::Loopback,
            host: None,
            origin: None,
            fetch_site: None,
            bearer_ok: false,
            session_ok: false,
            csrf_ok: false,
            websocket: false,
        }
    }
}

/// Why a request is refused.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum Refusal {
    /// The `Host` header does not name this server.
    #[error("this server does not answer to that host name")]
    BadHost,
    /// The request comes from another site's page.
    #[error("cross-site request refused")]
    CrossSite,
    /// No token and no session.
    #[error("log in with the token first")]
    NeedToken,
    /// A session without its CSRF token.
    #[error("missing or wrong CSRF token; reload the page")]
    BadCsrf,
}

impl Refusal {
    /// The HTTP status of the refusal.
    pub fn status(self) -> u16 {
        match self {
            Refusal::BadHost => 421,
            Refusal::CrossSite | Refusal::BadCsrf => 403,
            Refusal::NeedToken => 401,
        }
    }
}

/// The rule; see the module docs.
pub fn decide(access: Access, f: &Facts<'_>, hosts: &HostPolicy) -> Result<(), Refusal> {
    let host = f.host.ok_or(Refusal::BadHost)?;
    if !hosts.allows(host) {
        return Err(Refusal::BadHost);
    }
    if f.origin.is_some_and(|o| !same_origin(o, host)) {
        return Err(Refusal::CrossSite);
    }
    if f.fetch_site.is_some_and(|s| s.eq_ignore_ascii_case("cross-site") || s.eq_ignore_ascii_case("same-site")) {
        return Err(Refusal::CrossSite);
    }
    let authed = f.bearer_ok || f.session_ok;
    match access {
        Access::Public => Ok(()),
        Access::Read => {
            if f.exposure == Exposure::Network && !authed {
                return Err(Refusal::NeedToken);
            }
            if f.websocket && f.origin.is_none() && !f.bearer_ok {
                return Err(Refusal::CrossSite);
            }
            Ok(())
        }
        Access::Write => {
            if f.bearer_ok {
                return Ok(());
            }
            if !f.session_ok {
                return Err(Refusal::NeedToken);
            }
            if f.origin.is_none() {
                return Err(Refusal::CrossSite);
            }
            if !f.csrf_ok {
                return Err(Refusal::BadCsrf);
            }
            Ok(())
        }
    }
}

/// Logged-in browsers: a bounded table of sessions (the oldest goes when
/// full), each expiring `ttl_ns` after its last use.
#[derive(Debug)]
pub struct Sessions {
    inner: Mutex<Vec<Session>>,
    max: usize,
    ttl_ns: u64,
}

#[derive(Debug)]
struct Session {
    id_digest: [u8; 32],
    csrf: String,
    last_used: MonoNs,
}

impl Sessions {
    /// At most `max` sessions, each valid `ttl_ns` after its last use.
    pub fn new(max: usize, ttl_ns: u64) -> Sessions {
        Sessions { inner: Mutex::new(Vec::new()), max: max.max(1), ttl_ns }
    }

    fn lock(&self) -> std::sync::MutexGuard<'_, Vec<Session>> {
        self.inner.lock().unwrap_or_else(std::sync::PoisonError::into_inner)
    }

    /// A new session: (cookie value, CSRF token).
    pub fn create(&self, now: MonoNs) -> Result<(String, String), TokenError> {
        let id = random_hex(32)?;
        let csrf = random_hex(32)?;
        let mut s = self.lock();
        s.retain(|x| now.since(x.last_used) < self.ttl_ns);
        if s.len() >= self.max
            && let Some(oldest) = s.iter().enumerate().min_by_key(|(_, x)| x.last_used).map(|(i, _)| i)
        {
            s.swap_remove(oldest);
        }
        s.push(Session { id_digest: digest(&id), csrf: csrf.clone(), last_used: now });
        Ok((id, csrf))
    }

    /// The CSRF token of the live session named by a cookie value (and
    /// marks it used).
    pub fn check(&self, cookie: &str, now: MonoNs) -> Option<String> {
        let d = digest(cookie);
        let mut s = self.lock();
        s.retain(|x| now.since(x.last_used) < self.ttl_ns);
        let found = s.iter_mut().find(|x| constant_time_eq(&x.id_digest, &d))?;
        found.last_used = now;
        Some(found.csrf.clone())
    }

    /// Ends a session.
    pub fn remove(&self, cookie: &str) {
        let d = digest(cookie);
        self.lock().retain(|x| !constant_time_eq(&x.id_digest, &d));
    }

    /// Live sessions.
    pub fn len(&self) -> usize {
        self.lock().len()
    }

    /// Whether none is live.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
}

/// Failed logins allowed per window before every login is refused for the
/// rest of it (guessing a 64-hex token is hopeless anyway; this keeps the
/// log readable and the CPU idle).
#[derive(Debug)]
pub struct LoginLimiter {
    failures: Mutex<std::collections::VecDeque<MonoNs>>,
    max: usize,
    window_ns: u64,
}

impl LoginLimiter {
    /// `max` failures per `window_ns`.
    pub fn new(max: usize, window_ns: u64) -> LoginLimiter {
        LoginLimiter { failures: Mutex::new(Default::default()), max, window_ns }
    }

    fn prune(&self, now: MonoNs) -> std::sync::MutexGuard<'_, std::collections::VecDeque<MonoNs>> {
        let mut f = self.failures.lock().unwrap_or_else(std::sync::PoisonError::into_inner);
        while f.front().is_some_and(|t| now.since(*t) >= self.window_ns) {
            f.pop_front();
        }
        f
    }

    /// Whether a login may be tried now.
    pub fn allowed(&self, now: MonoNs) -> bool {
        self.prune(now).len() < self.max
    }

    /// Counts a failed login.
    pub fn failed(&self, now: MonoNs) {
        let mut f = self.prune(now);
        if f.len() < self.max {
            f.push_back(now);
        }
    }
}

/// The value of a cookie in a `Cookie` header.
pub fn cookie_value<'a>(header: &'a str, name: &str) -> Option<&'a str> {
    header.split(';').filter_map(|kv| kv.trim().split_once('=')).find(|(k, _)| *k == name).map(|(_, v)| v.trim())
}

/// The token of an `Authorization: Bearer` header.
pub fn bearer(header: &str) -> Option<&str> {
    let (scheme, rest) = header.trim().split_once(' ')?;
    scheme.eq_ignore_ascii_case("bearer").then_some(rest.trim())
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn loopback() -> HostPolicy {
        HostPolicy::new(Exposure::Loopback, 8470, vec![])
    }

    #[test]
    fn host_names() {
        let h = loopback();
        for ok in ["127.0.0.1:8470", "localhost:8470", "[::1]:8470", "LOCALHOST:8470"] {
            assert!(h.allows(ok), "{ok}");
        }
        for bad in
            ["127.0.0.1:8471", "127.0.0.1", "evil.example:8470", "", "a:b:c", "[::1", "x/y:8470", "10.0.0.5:8470"]
        {
            assert!(!h.allows(bad), "{bad}");
        }
        let net = HostPolicy::new(Exposure::Network, 8470, vec![]);
        assert!(net.allows("labpc:8470") && net.allows("192.0.2.10:8470") && !net.allows("labpc:9999"));
        let named = HostPolicy::new(Exposure::Network, 8470, vec!["labpc.local".into()]);
        assert!(named.allows("labpc.local:8470") && !named.allows("other:8470") && named.allows("127.0.0.1:8470"));
        assert!(HostPolicy::new(Exposure::Network, 80, vec![]).allows("labpc"));
    }

    #[test]
    fn origins() {
        assert!(same_origin("http://127.0.0.1:8470", "127.0.0.1:8470"));
        assert!(same_origin("HTTP://LocalHost:8470", "localhost:8470"));
        assert!(!same_origin("http://127.0.0.1:8471", "127.0.0.1:8470"));
        assert!(!same_origin("null", "127.0.0.1:8470"));
        assert!(!same_origin("http://127.0.0.1:8470.evil", "127.0.0.1:8470"));
    }

    #[test]
    fn the_rule_table() {
        let h = loopback();
        let base = Facts { host: Some("127.0.0.1:8470"), ..Facts::default() };
        let own = Some("http://127.0.0.1:8470");
        // Public is public, but still only for our host and our site.
        assert_eq!(decide(Access::Public, &base, &h), Ok(()));
        assert_eq!(decide(Access::Public, &Facts { host: None, ..base }, &h), Err(Refusal::BadHost));
        assert_eq!(
            decide(Access::Public, &Facts { fetch_site: Some("cross-site"), ..base }, &h),
            Err(Refusal::CrossSite)
        );
        // Loopback reads are open; network reads need a login.
        let net = HostPolicy::new(Exposure::Network, 8470, vec![]);
        let nbase = Facts { exposure: Exposure::Network, ..base };
        assert_eq!(decide(Access::Read, &nbase, &net), Err(Refusal::NeedToken));
        assert_eq!(decide(Access::Read, &Facts { session_ok: true, ..nbase }, &net), Ok(()));
        assert_eq!(decide(Access::Read, &Facts { bearer_ok: true, ..nbase }, &net), Ok(()));
        // A WebSocket without an Origin is not from our page.
        assert_eq!(decide(Access::Read, &Facts { websocket: true, ..base }, &h), Err(Refusal::CrossSite));
        assert_eq!(decide(Access::Read, &Facts { websocket: true, origin: own, ..base }, &h), Ok(()));
        // Writes.
        let w = Facts { origin: own, session_ok: true, csrf_ok: true, ..base };
        assert_eq!(decide(Access::Write, &w, &h), Ok(()));
        assert_eq!(decide(Access::Write, &Facts { csrf_ok: false, ..w }, &h), Err(Refusal::BadCsrf));
        assert_eq!(decide(Access::Write, &Facts { origin: None, ..w }, &h), Err(Refusal::CrossSite));
        assert_eq!(decide(Access::Write, &Facts { session_ok: false, ..w }, &h), Err(Refusal::NeedToken));
        assert_eq!(decide(Access::Write, &Facts { bearer_ok: true, ..base }, &h), Ok(()));
        assert_eq!(
            decide(Access::Write, &Facts { bearer_ok: true, origin: Some("http://evil"), ..base }, &h),
            Err(Refusal::CrossSite)
        );
    }

    proptest! {
        /// Without the token (no bearer, no session) no write passes,
        /// whatever the other headers say.
        #[test]
        fn no_write_without_the_token(
            host in proptest::option::of("[a-z0-9.:\\[\\]]{0,20}"),
            origin in proptest::option::of("(https?://)?[a-z0-9.:]{0,20}"),
            fetch in proptest::option::of(prop_oneof![Just("same-origin"), Just("cross-site"), Just("none"), Just("same-site")]),
            csrf in any::<bool>(), ws in any::<bool>(), net in any::<bool>(),
        ) {
            let exposure = if net { Exposure::Network } else { Exposure::Loopback };
            let h = HostPolicy::new(exposure, 8470, vec![]);
            let f = Facts { exposure, host: host.as_deref(), origin: origin.as_deref(), fetch_site: fetch, bearer_ok: false, session_ok: false, csrf_ok: csrf, websocket: ws };
            prop_assert!(decide(Access::Write, &f, &h).is_err());
            if net {
                prop_assert!(decide(Access::Read, &f, &h).is_err());
            }
        }

        /// A foreign Origin never passes, token or not.
        #[test]
        fn no_foreign_origin(site in "[a-z]{1,10}\\.[a-z]{2,3}", bearer in any::<bool>(), session in any::<bool>()) {
            let h = loopback();
            let origin = format!("http://{site}");
            let f = Facts { host: Some("127.0.0.1:8470"), origin: Some(&origin), bearer_ok: bearer, session_ok: session, csrf_ok: true, ..Facts::default() };
            for a in [Access::Public, Access::Read, Access::Write] {
                prop_assert_eq!(decide(a, &f, &h), Err(Refusal::CrossSite));
            }
        }
    }

    #[test]
    fn tokens() {
        let t = Token::generate().unwrap();
        assert_eq!(t.secret().len(), 64);
        assert!(t.matches(t.secret()));
        assert!(t.matches(&format!(" {}\n", t.secret())));
        assert!(!t.matches(&t.secret()[1..]));
        assert!(!format!("{t:?}").contains(&t.secret()[..8]));
        assert!(matches!(Token::parse("short", Path::new("x")), Err(TokenError::Malformed { len: 5, .. })));
        assert!(Token::parse(&"a b".repeat(20), Path::new("x")).is_err());
    }

    #[test]
    fn token_file_is_created_group_readable_and_an_open_one_is_refused() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("ui.token");
        let t = create_token_file(&p, None).unwrap();
        assert_eq!(std::fs::metadata(&p).unwrap().permissions().mode() & 0o777, 0o640);
        // A second call keeps the file.
        assert!(create_token_file(&p, None).unwrap().matches(t.secret()));
        assert!(Token::load(&p).unwrap().matches(t.secret()));
        std::fs::set_permissions(&p, std::fs::Permissions::from_mode(0o644)).unwrap();
        let e = Token::load(&p).unwrap_err();
        assert!(matches!(e, TokenError::TooOpen { mode: 0o644, .. }), "{e}");
        assert!(e.to_string().ends_with(&p.display().to_string()), "{e}");
    }

    #[test]
    fn sessions_expire_and_are_bounded() {
        let s = Sessions::new(2, 1_000);
        let (a, csrf_a) = s.create(MonoNs(0)).unwrap();
        assert_eq!(s.check(&a, MonoNs(500)).as_deref(), Some(csrf_a.as_str()));
        // Used at 500: alive until 1500.
        assert!(s.check(&a, MonoNs(1_400)).is_some());
        assert!(s.check(&a, MonoNs(2_500)).is_none());
        let (b, _) = s.create(MonoNs(3_000)).unwrap();
        let (c, _) = s.create(MonoNs(3_001)).unwrap();
        let (d, _) = s.create(MonoNs(3_002)).unwrap();
        assert_eq!(s.len(), 2);
        assert!(s.check(&b, MonoNs(3_003)).is_none(), "the oldest went");
        assert!(s.check(&c, MonoNs(3_003)).is_some() && s.check(&d, MonoNs(3_003)).is_some());
        s.remove(&c);
        assert!(s.check(&c, MonoNs(3_004)).is_none());
        assert!(s.check("not-a-session", MonoNs(3_004)).is_none());
    }

    #[test]
    fn login_limiter() {
        let l = LoginLimiter::new(3, 100);
        for t in 0..3 {
            assert!(l.allowed(MonoNs(t)));
            l.failed(MonoNs(t));
        }
        assert!(!l.allowed(MonoNs(50)));
        assert!(l.allowed(MonoNs(100)));
    }

    #[test]
    fn headers() {
        assert_eq!(cookie_value("a=1; gaitui_session=xyz; b=2", SESSION_COOKIE), Some("xyz"));
        assert_eq!(cookie_value("a=1", SESSION_COOKIE), None);
        assert_eq!(bearer("Bearer abc"), Some("abc"));
        assert_eq!(bearer("bearer  abc "), Some("abc"));
        assert_eq!(bearer("Basic abc"), None);
    }
}
