//! The supervisor's control socket: `status` and `stop` for the command line.
//!
//! A Unix stream socket (path in `[pipeline].control_socket`); one JSON request line, one
//! JSON response line per connection.

use std::io::{BufRead, BufReader, Write};
use std::os::unix::net::{UnixListener, UnixStream};
use std::path::{Path, PathBuf};
use std::sync::mpsc::{Sender, channel};
use std::time::Duration;

use serde::{Deserialize, Serialize};

/// A request to the running supervisor.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq, Eq)]
#[serde(tag = "command", rename_all = "snake_case")]
pub enum Request {
    /// The process table.
    Status,
    /// Orderly shutdown of the pipeline.
    Stop,
}

/// One row of `supervisor status`.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct ProcessStatus {
    /// Name in the pipeline config.
    pub name: String,
    /// OS pid while a process instance exists.
    pub pid: Option<i32>,
    /// `starting`, `running`, `backing-off`, `stopping`, `failed` or `stopped`.
    pub state: String,
    /// Restarts so far.
    pub restarts: u32,
    /// How the last instance ended (`exit code N` or `signal NAME`), if one has.
    pub last_exit: Option<String>,
    /// Seconds since the current instance was spawned.
    pub uptime_s: Option<f64>,
    /// Milliseconds since its last heartbeat.
    pub heartbeat_age_ms: Option<f64>,
    /// The state the process reports about itself (`running`, `degraded`, ...).
    pub health: Option<String>,
    /// Detail: the process's own health detail, or why the supervisor put it in this state.
    pub detail: String,
    /// Whether its failure stops the pipeline.
    pub critical: bool,
}

/// The supervisor's answer.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Response {
    /// Whether the request was carried out.
    pub ok: bool,
    /// Pipeline name.
    pub pipeline: String,
    /// The process table (for `status`; also returned by `stop`).
    pub processes: Vec<ProcessStatus>,
    /// Error or remark.
    pub message: String,
}

/// A request received on the socket, with the way back to its client.
#[derive(Debug)]
pub struct Incoming {
    /// The request.
    pub request: Request,
    /// Where the answer goes.
    pub reply: Sender<Response>,
}

/// A bound control socket; the file is removed on drop.
#[derive(Debug)]
pub struct ControlServer {
    path: PathBuf,
}

impl Drop for ControlServer {
    fn drop(&mut self) {
        let _ = std::fs::remove_file(&self.path);
    }
}

/// Errors of the control socket.
#[derive(Debug, thiserror::Error)]
pub enum ControlError {
    /// Another supervisor answers on the socket.
    #[error("{0}: another supervisor is already running on this control socket")]
    InUse(PathBuf),
    /// The socket could not be created or bound.
    #[error("{path}: cannot bind the control socket: {source}")]
    Bind {
        /// Socket path.
        path: PathBuf,
        /// OS error.
        source: std::io::Error,
    },
    /// No supervisor answers.
    #[error("{path}: no supervisor is running there ({source}); start one with `supervisor run`")]
    NotRunning {
        /// Socket path.
        path: PathBuf,
        /// OS error.
        source: std::io::Error,
    },
    /// The conversation failed.
    #[error("{path}: {message}")]
    Protocol {
        /// Socket path.
        path: PathBuf,
        /// What went wrong.
        message: String,
    },
}

/// Binds `path` and forwards each request to `events` (wrapped by `wrap`).
pub fn serve<E: Send + 'static>(
    path: &Path,
    events: Sender<E>,
    wrap: impl Fn(Incoming) -> E + Send + 'static,
) -> Result<ControlServer, ControlError> {
    if path.exists() {
        if UnixStream::connect(path).is_ok() {
            return Err(ControlError::InUse(path.to_path_buf()));
        }
        // A stale socket of a supervisor that died.
        let _ = std::fs::remove_file(path);
    }
    if let Some(dir) = path.parent() {
        std::fs::create_dir_all(dir).map_err(|source| ControlError::Bind {
            path: path.to_path_buf(),
            source,
        })?;
    }
    let listener = UnixListener::bind(path).map_err(|source| ControlError::Bind {
        path: path.to_path_buf(),
        source,
    })?;
    std::thread::Builder::new()
        .name("control".into())
        .spawn(move || {
            for stream in listener.incoming() {
                let Ok(stream) = stream else { continue };
                if !handle(stream, &events, &wrap) {
                    return;
                }
            }
        })
        .expect("spawn control thread");
    Ok(ControlServer {
        path: path.to_path_buf(),
    })
}

/// Answers one connection; false when the supervisor loop is gone.
fn handle<E>(stream: UnixStream, events: &Sender<E>, wrap: &impl Fn(Incoming) -> E) -> bool {
    let _ = stream.set_read_timeout(Some(Duration::from_secs(2)));
    let mut line = String::new();
    let mut reader = BufReader::new(&stream);
    if reader.read_line(&mut line).is_err() {
        return true;
    }
    let mut writer = &stream;
    let request: Request = match serde_json::from_str(line.trim()) {
        Ok(r) => r,
        Err(e) => {
            let msg = serde_json::json!({"ok": false, "message": format!("bad request: {e}")});
            let _ = writeln!(writer, "{msg}");
            return true;
        }
    };
    let (tx, rx) = channel();
    if events.send(wrap(Incoming { request, reply: tx })).is_err() {
        return false;
    }
    if let Ok(response) = rx.recv_timeout(Duration::from_secs(10)) {
        let _ = writeln!(
            writer,
            "{}",
            serde_json::to_string(&response).unwrap_or_default()
        );
    }
    true
}

/// Sends `request` to the supervisor at `path` and returns its answer.
pub fn call(path: &Path, request: &Request) -> Result<Response, ControlError> {
    let stream = UnixStream::connect(path).map_err(|source| ControlError::NotRunning {
        path: path.to_path_buf(),
        source,
    })?;
    let protocol = |message: String| ControlError::Protocol {
        path: path.to_path_buf(),
        message,
    };
    stream
        .set_read_timeout(Some(Duration::from_secs(15)))
        .map_err(|e| protocol(e.to_string()))?;
    let mut w = &stream;
    writeln!(
        w,
        "{}",
        serde_json::to_string(request).expect("serialisable")
    )
    .map_err(|e| protocol(format!("cannot send the request: {e}")))?;
    let mut line = String::new();
    BufReader::new(&stream)
        .read_line(&mut line)
        .map_err(|e| protocol(format!("no answer: {e}")))?;
    serde_json::from_str(line.trim()).map_err(|e| protocol(format!("bad answer {line:?}: {e}")))
}
