//! Who may steer gaitd: the control socket's permissions and the check of
//! every peer's credentials.
//!
//! Two gates, both keyed to one group (`gaitrig` by default):
//!
//! 1. The socket file ([`secure_socket`]) lives in `/run/gaitrig/`
//!    (the unit's `RuntimeDirectory=`), mode `0660`, group `gaitrig`. The
//!    kernel refuses `connect()` to anyone else with `EACCES`, which
//!    `gaitctl` turns into a plain message naming the group to join.
//! 2. After `accept()`, the daemon reads the peer's credentials
//!    (`SO_PEERCRED`: pid, uid, gid) and its supplementary groups
//!    (`/proc/<pid>/status`, or the group database when `/proc` hides the
//!    peer, as under `ProtectProc=invisible`), decides with [`decide`], and
//!    logs the decision. Allowed: root, the daemon's own user, and members
//!    of the group. Everyone else gets [`AuthError::Denied`] as a protocol
//!    error line ([`admit`]), whose message says which group to join.
//!
//! Without the group on the system (a developer's run), only root and the
//! daemon's own user are allowed and the socket is made `0600`.
//!
//! ```
//! use gaitrig_capture::control::auth::{decide, Access};
//! // uid 1001 with supplementary group 980 (gaitrig), daemon runs as uid 990.
//! assert!(matches!(decide(1001, &[1001, 980], 990, Some(980)), Access::Allowed(_)));
//! assert_eq!(decide(1002, &[1002, 27], 990, Some(980)), Access::Denied);
//! assert!(matches!(decide(0, &[0], 990, Some(980)), Access::Allowed(_)));
//! ```

use nix::sys::socket::{getsockopt, sockopt::PeerCredentials};
use nix::unistd::{Gid, Group, Uid, User};
use std::ffi::CString;
use std::io;
use std::io::{BufRead, Write};
use std::os::unix::fs::PermissionsExt;
use std::os::unix::net::UnixStream;
use std::path::{Path, PathBuf};

/// The group whose members may use the control socket.
pub const CONTROL_GROUP: &str = "gaitrig";
/// The control socket's mode when the group exists.
pub const SOCKET_MODE: u32 = 0o660;
/// The control socket's mode without the group (owner only).
pub const SOCKET_MODE_OWNER_ONLY: u32 = 0o600;

/// Errors of control-socket access.
#[derive(Debug, thiserror::Error)]
pub enum AuthError {
    /// The peer is not allowed.
    #[error(
        "permission denied: user {user} (uid {uid}) is not in group {group}; an administrator can add it with \
         `usermod -aG {group} {user}` (then log in again)"
    )]
    Denied {
        /// The peer's user name (or uid when unknown).
        user: String,
        /// The peer's uid.
        uid: u32,
        /// The group to join.
        group: String,
    },
    /// `SO_PEERCRED` failed.
    #[error("cannot read the peer's credentials on the control socket: {source}")]
    PeerCred {
        /// The OS error.
        source: nix::Error,
    },
    /// File-system work on the socket or its directory failed.
    #[error("cannot {action} the control socket: {source}: {path}")]
    Io {
        /// What was being done (`create the directory of`, `bind`, ...).
        action: &'static str,
        /// The OS error.
        source: io::Error,
        /// The path.
        path: PathBuf,
    },
}

/// The credentials of a connected peer.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct PeerCred {
    /// Process id at connect time.
    pub pid: i32,
    /// Effective uid.
    pub uid: u32,
    /// Effective gid.
    pub gid: u32,
}

/// Reads `SO_PEERCRED` of a connected stream.
pub fn peer_credentials(stream: &UnixStream) -> Result<PeerCred, AuthError> {
    let c = getsockopt(stream, PeerCredentials).map_err(|source| AuthError::PeerCred { source })?;
    Ok(PeerCred { pid: c.pid(), uid: c.uid(), gid: c.gid() })
}

/// Why a peer was let in.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum AllowReason {
    /// uid 0.
    Root,
    /// The daemon's own user.
    SameUser,
    /// A member of the control group.
    GroupMember,
}

/// The decision on a peer.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Access {
    /// Let in.
    Allowed(AllowReason),
    /// Refused.
    Denied,
}

/// The pure rule: root, the daemon's own uid, or any of `peer_groups`
/// (primary and supplementary) equal to the control group's gid.
pub fn decide(peer_uid: u32, peer_groups: &[u32], daemon_uid: u32, group_gid: Option<u32>) -> Access {
    if peer_uid == 0 {
        Access::Allowed(AllowReason::Root)
    } else if peer_uid == daemon_uid {
        Access::Allowed(AllowReason::SameUser)
    } else if group_gid.is_some_and(|g| peer_groups.contains(&g)) {
        Access::Allowed(AllowReason::GroupMember)
    } else {
        Access::Denied
    }
}

/// The `Groups:` line of `/proc/<pid>/status` (supplementary gids).
pub fn parse_proc_groups(status: &str) -> Option<Vec<u32>> {
    let line = status.lines().find_map(|l| l.strip_prefix("Groups:"))?;
    line.split_whitespace().map(|g| g.parse().ok()).collect()
}

/// Where a peer's group list came from (for the log).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum GroupSource {
    /// The peer process's own credentials.
    Proc,
    /// The group database (`/proc` hid the process).
    Database,
    /// Only the primary gid from `SO_PEERCRED` was available.
    PrimaryOnly,
}

/// The access policy of one daemon.
#[derive(Debug, Clone)]
pub struct AccessPolicy {
    group: String,
    gid: Option<u32>,
    daemon_uid: u32,
}

impl AccessPolicy {
    /// The policy for `group`, looked up now; without the group only root and
    /// this process's user are allowed (logged at WARN).
    pub fn for_group(group: &str) -> AccessPolicy {
        let gid = match Group::from_name(group) {
            Ok(Some(g)) => Some(g.gid.as_raw()),
            Ok(None) => {
                tracing::warn!(
                    group,
                    "group {group} does not exist: the control socket is open to root and this user only"
                );
                None
            }
            Err(e) => {
                tracing::warn!(
                    group,
                    "cannot look up group {group} ({e}): the control socket is open to root and this user only"
                );
                None
            }
        };
        AccessPolicy { group: group.to_owned(), gid, daemon_uid: Uid::effective().as_raw() }
    }

    /// The group's name.
    pub fn group(&self) -> &str {
        &self.group
    }

    /// The group's gid, if it exists.
    pub fn gid(&self) -> Option<u32> {
        self.gid
    }

    /// Reads the peer's credentials, decides and logs the decision. Returns
    /// the credentials when allowed, [`AuthError::Denied`] otherwise.
    pub fn check(&self, stream: &UnixStream) -> Result<PeerCred, AuthError> {
        let peer = peer_credentials(stream)?;
        let user = user_name(peer.uid);
        let (groups, source) = peer_groups(&peer, &user);
        match decide(peer.uid, &groups, self.daemon_uid, self.gid) {
            Access::Allowed(why) => {
                tracing::info!(
                    peer_pid = peer.pid,
                    peer_uid = peer.uid,
                    peer_user = %user,
                    reason = ?why,
                    groups_from = ?source,
                    "control connection allowed"
                );
                Ok(peer)
            }
            Access::Denied => {
                tracing::warn!(
                    peer_pid = peer.pid,
                    peer_uid = peer.uid,
                    peer_user = %user,
                    groups_from = ?source,
                    group = %self.group,
                    "control connection refused: not in group {}",
                    self.group
                );
                Err(AuthError::Denied { user, uid: peer.uid, group: self.group.clone() })
            }
        }
    }
}

fn io_err<'a>(action: &'static str, path: &'a Path) -> impl FnOnce(io::Error) -> AuthError + 'a {
    move |source| AuthError::Io { action, source, path: path.to_path_buf() }
}

fn user_name(uid: u32) -> String {
    match User::from_uid(Uid::from_raw(uid)) {
        Ok(Some(u)) => u.name,
        _ => uid.to_string(),
    }
}

fn peer_groups(peer: &PeerCred, user: &str) -> (Vec<u32>, GroupSource) {
    let from_proc =
        std::fs::read_to_string(format!("/proc/{}/status", peer.pid)).ok().and_then(|s| parse_proc_groups(&s));
    if let Some(mut g) = from_proc {
        g.push(peer.gid);
        return (g, GroupSource::Proc);
    }
    if let Ok(name) = CString::new(user)
        && let Ok(list) = nix::unistd::getgrouplist(&name, Gid::from_raw(peer.gid))
    {
        return (list.into_iter().map(|g| g.as_raw()).collect(), GroupSource::Database);
    }
    (vec![peer.gid], GroupSource::PrimaryOnly)
}

/// Gives the bound control socket at `path` its group and mode: `0660`
/// group `gaitrig` (`0600` without the group). Until this runs the socket
/// has the umask's mode, which never lets others write (connect) to it.
/// The group is changed only when it differs (under the unit the socket is
/// already created with group gaitrig, and `chown` is not in its syscall set).
pub fn secure_socket(path: &Path, policy: &AccessPolicy) -> Result<(), AuthError> {
    let mode = if policy.gid.is_some() { SOCKET_MODE } else { SOCKET_MODE_OWNER_ONLY };
    if let Some(gid) = policy.gid {
        let meta = std::fs::symlink_metadata(path).map_err(io_err("inspect", path))?;
        if std::os::unix::fs::MetadataExt::gid(&meta) != gid {
            nix::unistd::chown(path, None, Some(Gid::from_raw(gid))).map_err(|e| AuthError::Io {
                action: "set the group of",
                source: e.into(),
                path: path.to_path_buf(),
            })?;
        }
    }
    std::fs::set_permissions(path, std::fs::Permissions::from_mode(mode)).map_err(io_err("set the mode of", path))?;
    tracing::info!(path = %path.display(), mode = format!("{mode:o}"), group = policy.group(), "control socket secured");
    Ok(())
}

/// The daemon's gate for one accepted connection: checks and logs the peer
/// ([`AccessPolicy::check`]); a refused peer gets one protocol error line
/// with the reason (naming the group to join) before the connection closes.
pub fn admit(policy: &AccessPolicy, stream: &UnixStream) -> bool {
    match policy.check(stream) {
        Ok(_) => true,
        Err(e) => {
            // Take the request first, so the client's write never meets a closed
            // socket, then answer with the reason.
            let _ = stream.set_nonblocking(false);
            let _ = stream.set_read_timeout(Some(std::time::Duration::from_secs(1)));
            let _ = stream.set_write_timeout(Some(std::time::Duration::from_secs(1)));
            let mut request = Vec::new();
            let _ = std::io::BufReader::new(std::io::Read::take(stream, 64 * 1024)).read_until(b'\n', &mut request);
            if let Ok(mut line) = serde_json::to_string(&super::Response::error(gaitrig_core::error::chain(&e))) {
                line.push('\n');
                let _ = (&*stream).write_all(line.as_bytes());
            }
            false
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn proc_groups_parse() {
        let status = "Name:\tbash\nUid:\t1000\t1000\t1000\t1000\nGroups:\t24 27 980 1000 \nNgid:\t0\n";
        assert_eq!(parse_proc_groups(status), Some(vec![24, 27, 980, 1000]));
        assert_eq!(parse_proc_groups("Groups:\t\n"), Some(vec![]));
        assert_eq!(parse_proc_groups("Groups:\tx\n"), None);
        assert_eq!(parse_proc_groups("Name:\tx\n"), None);
    }

    #[test]
    fn self_connection_is_allowed_and_logged() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("gaitd.sock");
        let policy = AccessPolicy::for_group("gaitrig-no-such-group-for-tests");
        let listener = std::os::unix::net::UnixListener::bind(&path).unwrap();
        secure_socket(&path, &policy).unwrap();
        let mode = std::fs::metadata(&path).unwrap().permissions().mode() & 0o777;
        assert_eq!(mode, SOCKET_MODE_OWNER_ONLY);
        let _client = UnixStream::connect(&path).unwrap();
        let (server, _) = listener.accept().unwrap();
        let peer = policy.check(&server).unwrap();
        assert_eq!(peer.uid, Uid::effective().as_raw());
        assert_eq!(peer.pid as u32, std::process::id());
        assert!(admit(&policy, &server));
    }

    #[test]
    fn socket_gets_the_group_and_0660() {
        // The calling user's primary group exists for sure.
        let gid = Gid::effective();
        let Ok(Some(group)) = Group::from_gid(gid) else {
            return;
        };
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("gaitd.sock");
        let policy = AccessPolicy::for_group(&group.name);
        let _l = std::os::unix::net::UnixListener::bind(&path).unwrap();
        secure_socket(&path, &policy).unwrap();
        let meta = std::fs::metadata(&path).unwrap();
        assert_eq!(meta.permissions().mode() & 0o777, SOCKET_MODE);
        assert_eq!(std::os::unix::fs::MetadataExt::gid(&meta), gid.as_raw());
        let e = secure_socket(&dir.path().join("missing.sock"), &policy).unwrap_err();
        assert!(e.to_string().ends_with("missing.sock"), "{e}");
    }

    proptest! {
        #[test]
        fn only_root_self_or_members_get_in(
            uid in 0u32..5, groups in proptest::collection::vec(0u32..6, 0..4),
            daemon in 1u32..5, gid in proptest::option::of(0u32..6),
        ) {
            let a = decide(uid, &groups, daemon, gid);
            let member = gid.is_some_and(|g| groups.contains(&g));
            prop_assert_eq!(a == Access::Denied, uid != 0 && uid != daemon && !member);
        }
    }
}
