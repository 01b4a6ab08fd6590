//! One worker process: spawn, the handshake (with a time limit), and the
//! tail of its stderr for error messages.

use super::protocol::{self, EXIT_NOT_INSTALLED, Handshake};
use super::{BlazeposeConfig, INSTALL_HINT, PoseError, WORKER_SOURCE, WorkerScript};
use std::collections::VecDeque;
use std::io::{BufRead, BufReader};
use std::process::{Child, ChildStdin, ChildStdout, Command, Stdio};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;

/// Lines of a worker's stderr kept for error messages.
const STDERR_LINES: usize = 30;

/// The last lines a worker wrote to stderr.
#[derive(Debug, Clone, Default)]
pub(crate) struct StderrTail(Arc<Mutex<VecDeque<String>>>);

impl StderrTail {
    fn push(&self, line: String) {
        let mut q = self.0.lock().unwrap_or_else(|p| p.into_inner());
        if q.len() == STDERR_LINES {
            q.pop_front();
        }
        q.push_back(line);
    }
    /// The kept lines, the last `n` joined by " | ".
    pub(crate) fn last(&self, n: usize) -> String {
        let q = self.0.lock().unwrap_or_else(|p| p.into_inner());
        let skip = q.len().saturating_sub(n);
        q.iter().skip(skip).map(String::as_str).collect::<Vec<_>>().join(" | ")
    }
}

/// A started worker, after its handshake.
#[derive(Debug)]
pub(crate) struct Process {
    pub child: Child,
    pub stdin: ChildStdin,
    pub stdout: BufReader<ChildStdout>,
    pub stderr: StderrTail,
    pub stderr_thread: Option<JoinHandle<()>>,
    #[allow(dead_code)]
    pub handshake: Handshake,
}

impl Process {
    /// Waits for the process to end (after it was killed or closed its
    /// output) and describes how it ended.
    pub(crate) fn reap(mut self) -> String {
        drop(self.stdin);
        let status = match self.child.wait() {
            Ok(s) => s.to_string(),
            Err(e) => format!("wait failed: {e}"),
        };
        if let Some(t) = self.stderr_thread.take() {
            let _ = t.join();
        }
        let tail = self.stderr.last(3);
        if tail.is_empty() { status } else { format!("{status}; stderr: {tail}") }
    }
}

fn command(cfg: &BlazeposeConfig) -> Command {
    let mut c = Command::new(&cfg.python);
    // -I: ignore PYTHON* variables and the user's site-packages.
    c.arg("-I");
    match &cfg.script {
        WorkerScript::Embedded => c.arg("-c").arg(WORKER_SOURCE),
        WorkerScript::File(p) => c.arg(p),
    };
    c.arg("--threads").arg(cfg.threads_per_worker.max(1).to_string());
    c.stdin(Stdio::piped()).stdout(Stdio::piped()).stderr(Stdio::piped());
    c
}

fn spawn_stderr(index: usize, stderr: std::process::ChildStderr, tail: StderrTail) -> std::io::Result<JoinHandle<()>> {
    std::thread::Builder::new().name(format!("pose-w{index}-err")).spawn(move || {
        let mut r = BufReader::new(stderr);
        let mut line = String::new();
        loop {
            line.clear();
            match r.read_line(&mut line) {
                Ok(0) | Err(_) => break,
                Ok(_) => {
                    let l = line.trim_end().to_string();
                    if !l.is_empty() {
                        tracing::debug!(worker = index, "{l}");
                        tail.push(l);
                    }
                }
            }
        }
    })
}

/// Starts worker `index` and waits for its handshake.
pub(crate) fn start(cfg: &BlazeposeConfig, index: usize) -> Result<Process, PoseError> {
    if !cfg.python.exists() {
        return Err(PoseError::NotInstalled { python: cfg.python.clone() });
    }
    if let WorkerScript::File(p) = &cfg.script
        && !p.is_file()
    {
        return Err(PoseError::Spawn {
            python: p.clone(),
            source: std::io::Error::new(std::io::ErrorKind::NotFound, "no such worker script"),
        });
    }
    let mut child = command(cfg).spawn().map_err(|source| match source.kind() {
        std::io::ErrorKind::NotFound => PoseError::NotInstalled { python: cfg.python.clone() },
        _ => PoseError::Spawn { python: cfg.python.clone(), source },
    })?;
    let io_missing = |what: &str| PoseError::Spawn {
        python: cfg.python.clone(),
        source: std::io::Error::other(format!("no {what} pipe")),
    };
    let (Some(stdin), Some(stdout), Some(stderr)) = (child.stdin.take(), child.stdout.take(), child.stderr.take())
    else {
        let _ = child.kill();
        let _ = child.wait();
        return Err(io_missing("stdio"));
    };
    let tail = StderrTail::default();
    let stderr_thread = spawn_stderr(index, stderr, tail.clone())
        .map_err(|source| PoseError::Spawn { python: cfg.python.clone(), source })?;
    // The handshake line, read on a helper thread so that it has a time limit.
    let (tx, rx) = crossbeam_channel::bounded(1);
    let reader = std::thread::Builder::new()
        .name(format!("pose-w{index}-hs"))
        .spawn(move || {
            let mut r = BufReader::with_capacity(1 << 16, stdout);
            let mut line = String::new();
            let got = r.read_line(&mut line);
            let _ = tx.send((got, line, r));
        })
        .map_err(|source| PoseError::Spawn { python: cfg.python.clone(), source })?;
    let fail = |mut child: Child, thread: JoinHandle<()>, reader: JoinHandle<()>| {
        use wait_timeout::ChildExt;
        // A worker that closed its output is exiting: give it a moment.
        if !matches!(child.wait_timeout(std::time::Duration::from_secs(5)), Ok(Some(_))) {
            let _ = child.kill();
        }
        let (status, code) = match child.wait() {
            Ok(s) => (s.to_string(), s.code()),
            Err(e) => (format!("wait failed: {e}"), None),
        };
        let _ = reader.join();
        let _ = thread.join();
        (status, code)
    };
    match rx.recv_timeout(cfg.startup_timeout) {
        Ok((Ok(n), line, stdout)) if n > 0 => {
            let _ = reader.join();
            match protocol::parse_handshake(&line) {
                Ok(handshake) => {
                    tracing::debug!(worker = index, pid = handshake.pid, mediapipe = %handshake.mediapipe, "BlazePose worker ready");
                    Ok(Process { child, stdin, stdout, stderr: tail, stderr_thread: Some(stderr_thread), handshake })
                }
                Err(source) => {
                    let _ = child.kill();
                    let _ = fail(child, stderr_thread, std::thread::spawn(|| {}));
                    Err(PoseError::Protocol { worker: index, source })
                }
            }
        }
        Ok(_) => {
            // The worker closed its output without a handshake: it exited.
            drop(stdin);
            let (status, code) = fail(child, stderr_thread, reader);
            let stderr = tail.last(4);
            let said = stderr.contains("tools/install-pose");
            let hint = if !said && (code == Some(EXIT_NOT_INSTALLED) || stderr.contains("No module named")) {
                format!("; {INSTALL_HINT}")
            } else {
                String::new()
            };
            Err(PoseError::Startup { worker: index, status, stderr, hint })
        }
        Err(_) => {
            drop(stdin);
            let _ = child.kill();
            let _ = fail(child, stderr_thread, reader);
            Err(PoseError::HandshakeTimeout { worker: index, seconds: cfg.startup_timeout.as_secs_f64() })
        }
    }
}
