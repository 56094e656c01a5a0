//! The HTTP/1.1 + WebSocket server of the browser UI (tiny_http, tungstenite).
//!
//! The server knows nothing of iceoryx2: it answers from a [`Shared`] state the process
//! updates (status JSON, latest encoded depth image) and forwards commands and mesh requests
//! over channels ([`BackendRequest`], [`MapRequest`]) to whoever owns the pipeline ports. See
//! [`crate::api`] for the routes. When `access_token` is set, every request needs it, as
//! `Authorization: Bearer <token>` or `?token=<token>` (the browser's WebSocket cannot set
//! headers; percent-encoded or not); the config refuses a non-loopback bind address without
//! one. Everything the server does with a request's method, URL, headers and body is
//! [`answer`], a function without sockets (tests and the fuzz targets call it directly).

use std::io::Read;
use std::net::SocketAddr;
use std::path::{Component, Path, PathBuf};
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::mpsc::{self, Sender};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use tiny_http::{Header, Method, Request, Response, StatusCode};

use crate::api::{self, CommandReply, CommandRequest, ErrorReply};
use crate::config::ServerSection;

/// A command for the procedure, with the channel for its answer.
#[derive(Debug)]
pub struct BackendRequest {
    /// The command.
    pub request: CommandRequest,
    /// Where the answer goes.
    pub reply: Sender<CommandReply>,
}

/// A mesh request for fusion's mesh service, with the channel for its answer (the
/// [`api::encode_mesh`] bytes, or why not).
#[derive(Debug)]
pub struct MapRequest {
    /// Segment (0: the area of interest).
    pub segment: u32,
    /// Where the answer goes.
    pub reply: Sender<Result<Vec<u8>, String>>,
}

/// What the server serves from, updated by the process.
#[derive(Debug, Default)]
pub struct Shared {
    status: Mutex<(u64, Arc<String>)>,
    depth: Mutex<(u64, Option<Arc<Vec<u8>>>)>,
    clients: AtomicUsize,
    stop: AtomicBool,
}

impl Shared {
    /// Replaces the status document (JSON of [`api::StatusReport`]).
    pub fn set_status(&self, json: String) {
        let mut s = self.status.lock().expect("status lock");
        *s = (s.0 + 1, Arc::new(json));
    }

    /// The status document and its version.
    pub fn status(&self) -> (u64, Arc<String>) {
        self.status.lock().expect("status lock").clone()
    }

    /// Replaces the latest depth image ([`api::encode_depth`] bytes).
    pub fn set_depth(&self, bytes: Vec<u8>) {
        let mut d = self.depth.lock().expect("depth lock");
        *d = (d.0 + 1, Some(Arc::new(bytes)));
    }

    fn depth(&self) -> (u64, Option<Arc<Vec<u8>>>) {
        self.depth.lock().expect("depth lock").clone()
    }

    /// WebSocket clients connected now.
    pub fn clients(&self) -> usize {
        self.clients.load(Ordering::Relaxed)
    }
}

/// The server could not start.
#[derive(Debug, thiserror::Error)]
#[error("cannot listen on {addr}: {message}")]
pub struct ServerError {
    /// The address.
    pub addr: SocketAddr,
    /// Why.
    pub message: String,
}

/// A running server.
pub struct ServerHandle {
    /// The address it listens on (the actual port when the config said 0).
    pub addr: SocketAddr,
    server: Arc<tiny_http::Server>,
    shared: Arc<Shared>,
    threads: Vec<JoinHandle<()>>,
}

impl core::fmt::Debug for ServerHandle {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("ServerHandle")
            .field("addr", &self.addr)
            .finish_non_exhaustive()
    }
}

impl ServerHandle {
    /// Stops accepting, ends the WebSocket pushes and joins the worker threads.
    pub fn shutdown(self) {
        self.shared.stop.store(true, Ordering::SeqCst);
        self.server.unblock();
        for t in self.threads {
            let _ = t.join();
        }
    }
}

struct Ctx {
    cfg: ServerSection,
    shared: Arc<Shared>,
    commands: Mutex<Sender<BackendRequest>>,
    maps: Mutex<Sender<MapRequest>>,
}

/// Starts listening on `cfg.addr()` with `workers` request threads.
pub fn start(
    cfg: &ServerSection,
    shared: Arc<Shared>,
    commands: Sender<BackendRequest>,
    maps: Sender<MapRequest>,
) -> Result<ServerHandle, ServerError> {
    let addr = cfg.addr();
    let server = tiny_http::Server::http(addr).map_err(|e| ServerError {
        addr,
        message: e.to_string(),
    })?;
    let addr = server.server_addr().to_ip().unwrap_or(addr);
    let server = Arc::new(server);
    let ctx = Arc::new(Ctx {
        cfg: cfg.clone(),
        shared: shared.clone(),
        commands: Mutex::new(commands),
        maps: Mutex::new(maps),
    });
    let threads = (0..3)
        .map(|i| {
            let server = server.clone();
            let ctx = ctx.clone();
            std::thread::Builder::new()
                .name(format!("http-{i}"))
                .spawn(move || {
                    while !ctx.shared.stop.load(Ordering::SeqCst) {
                        match server.recv_timeout(Duration::from_millis(200)) {
                            Ok(Some(req)) => handle(&ctx, req),
                            Ok(None) => {}
                            Err(e) => {
                                tracing::warn!(%e, "accepting a request failed");
                                std::thread::sleep(Duration::from_millis(50));
                            }
                        }
                    }
                })
                .expect("spawn an HTTP thread")
        })
        .collect();
    Ok(ServerHandle {
        addr,
        server,
        shared,
        threads,
    })
}

/// Compares in time independent of where the strings differ.
fn same_token(a: &str, b: &str) -> bool {
    let (a, b) = (a.as_bytes(), b.as_bytes());
    if a.len() != b.len() {
        return false;
    }
    a.iter().zip(b).fold(0u8, |acc, (x, y)| acc | (x ^ y)) == 0
}

/// The value of `key` in a URL query string.
pub fn query_param<'a>(query: &'a str, key: &str) -> Option<&'a str> {
    query.split('&').find_map(|kv| {
        let (k, v) = kv.split_once('=').unwrap_or((kv, ""));
        (k == key).then_some(v)
    })
}

/// Whether a request with these headers and query carries `expected` (always true when no
/// token is configured).
pub fn authorized(expected: &str, authorization: Option<&str>, query: &str) -> bool {
    if expected.is_empty() {
        return true;
    }
    if let Some(t) = authorization.and_then(|h| h.strip_prefix("Bearer "))
        && same_token(t.trim(), expected)
    {
        return true;
    }
    // The browser's WebSocket can only send the token in the URL, and the UI puts it there
    // with `encodeURIComponent` (a token may have `+`, `/`, `=`, `%`, ...): compare it as it
    // came and percent-decoded.
    query_param(query, "token").is_some_and(|t| {
        same_token(t, expected) || percent_decode(t).is_some_and(|d| same_token(&d, expected))
    })
}

/// A URL component with its `%XX` escapes decoded (`+` stays `+`); `None` when a `%` is not
/// followed by two hex digits or the result is not UTF-8.
pub fn percent_decode(s: &str) -> Option<String> {
    let b = s.as_bytes();
    let mut out = Vec::with_capacity(b.len());
    let mut i = 0;
    while i < b.len() {
        if b[i] == b'%' {
            let hex = |k: usize| b.get(i + k).and_then(|c| (*c as char).to_digit(16));
            out.push((hex(1)? * 16 + hex(2)?) as u8);
            i += 3;
        } else {
            out.push(b[i]);
            i += 1;
        }
    }
    String::from_utf8(out).ok()
}

/// The file under `root` for URL path `path` (`/` → `index.html`), refusing anything that
/// leaves `root`.
pub fn static_path(root: &Path, path: &str) -> Option<PathBuf> {
    let rel = path.trim_start_matches('/');
    let rel = if rel.is_empty() { "index.html" } else { rel };
    let rel = Path::new(rel);
    if !rel.components().all(|c| matches!(c, Component::Normal(_))) {
        return None;
    }
    Some(root.join(rel))
}

/// Content type by file extension.
pub fn content_type(path: &Path) -> &'static str {
    match path.extension().and_then(|e| e.to_str()).unwrap_or("") {
        "html" => "text/html; charset=utf-8",
        "js" | "mjs" => "text/javascript; charset=utf-8",
        "css" => "text/css; charset=utf-8",
        "json" | "map" => "application/json",
        "png" => "image/png",
        "svg" => "image/svg+xml",
        "ico" => "image/x-icon",
        "wasm" => "application/wasm",
        _ => "application/octet-stream",
    }
}

fn header(name: &str, value: &str) -> Header {
    Header::from_bytes(name.as_bytes(), value.as_bytes()).expect("valid header")
}

fn json_response(code: u16, body: &impl serde::Serialize) -> Response<std::io::Cursor<Vec<u8>>> {
    let bytes = serde_json::to_vec(body).unwrap_or_else(|_| b"{}".to_vec());
    Response::from_data(bytes)
        .with_status_code(StatusCode(code))
        .with_header(header("Content-Type", "application/json"))
        .with_header(header("Cache-Control", "no-store"))
}

fn error(code: u16, message: impl Into<String>) -> Response<std::io::Cursor<Vec<u8>>> {
    json_response(
        code,
        &ErrorReply {
            error: message.into(),
        },
    )
}

fn header_value<'a>(headers: &'a [Header], name: &'static str) -> Option<&'a str> {
    headers
        .iter()
        .find(|h| h.field.equiv(name))
        .map(|h| h.value.as_str())
}

const NOT_BUILT: &str = "<!doctype html><meta charset=utf-8><title>rescue-grasp operator</title>\
<h1>The operator UI is not built</h1><p>Run <code>processes/operator/ui/build.sh</code> \
(npm ci + esbuild), then reload. The JSON API works without it: <a href=/api/status>/api/status</a>.</p>";

/// What became of a request handed to the pipeline side ([`Backend`]).
#[derive(Debug, Clone, PartialEq)]
pub enum Handoff<T> {
    /// Its answer.
    Answered(T),
    /// Nobody takes such requests (the receiving end is gone).
    NotRunning,
    /// Taken, but not answered in time.
    Late,
}

/// The side of the server that [`answer`] talks to: the status document, the procedure (for
/// commands) and the map client (for meshes). The server's own implementation forwards over
/// the channels given to [`start`]; tests and the fuzz targets answer directly.
pub trait Backend {
    /// The current status document (JSON of [`api::StatusReport`]).
    fn status(&self) -> Arc<String>;
    /// Hands a parsed command to the procedure and waits for its reply.
    fn command(&self, request: CommandRequest) -> Handoff<CommandReply>;
    /// Asks for segment `segment`'s mesh ([`api::encode_mesh`] bytes, or why not).
    fn mesh(&self, segment: u32) -> Handoff<Result<Vec<u8>, String>>;
}

/// What [`answer`] decided for one request.
pub enum Answer {
    /// Send this response.
    Respond(Response<std::io::Cursor<Vec<u8>>>),
    /// A well-formed, authorized WebSocket upgrade of `/api/ws`: switch protocols (when a
    /// client slot is free) with this `Sec-WebSocket-Accept` value.
    Upgrade {
        /// The `Sec-WebSocket-Accept` value for the request's key.
        accept: String,
    },
}

/// Everything the server does with one request, as tiny_http parsed it (method, request
/// target, headers; `body` is read only for a command, and only up to one byte more than
/// [`api::MAX_COMMAND_BYTES`]): the token check, routing, method checks, query parameters,
/// command bodies, static files under `cfg.ui_dir`, and the checks of a WebSocket upgrade.
/// `remote` only goes into the log. No sockets: the server calls it for every request, and so
/// do the unit tests and the fuzz targets (`fuzz/fuzz_targets/operator_http.rs`,
/// `operator_ws.rs`).
pub fn answer(
    cfg: &ServerSection,
    method: &Method,
    url: &str,
    headers: &[Header],
    body: &mut dyn Read,
    backend: &dyn Backend,
    remote: Option<&SocketAddr>,
) -> Answer {
    let (path, query) = url.split_once('?').unwrap_or((url, ""));
    if let Some(refused) = foreign(cfg, method, path, headers) {
        tracing::warn!(remote = ?remote, path, "request refused: {}", refused.1);
        return Answer::Respond(error(refused.0, refused.1));
    }
    // The API needs the token; the UI's static files (code, no data) do not, so that a
    // browser can load the page, which takes the token from its own URL (`?token=`).
    if path.starts_with("/api/")
        && !authorized(
            &cfg.access_token,
            header_value(headers, "Authorization"),
            query,
        )
    {
        tracing::warn!(remote = ?remote, path, "request without a valid token");
        return Answer::Respond(error(401, "missing or wrong access token"));
    }
    let response = match (method, path) {
        (Method::Get, "/api/status") => {
            let json = backend.status();
            Response::from_data(json.as_bytes().to_vec())
                .with_header(header("Content-Type", "application/json"))
                .with_header(header("Cache-Control", "no-store"))
        }
        (Method::Post, "/api/command") => command(body, backend),
        (Method::Get, "/api/mesh") => mesh(query, backend),
        (Method::Get, "/api/ws") => return upgrade(headers),
        (_, "/api/status" | "/api/command" | "/api/mesh" | "/api/ws") => {
            error(405, format!("method {method} not allowed on {path}"))
        }
        (Method::Get, _) if path.starts_with("/api/") => error(404, format!("no route {path}")),
        (Method::Get, _) => static_file(&cfg.ui_dir, path),
        (m, _) => error(405, format!("method {m} not allowed on {path}")),
    };
    Answer::Respond(response)
}

impl core::fmt::Debug for Answer {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self {
            Answer::Respond(r) => f
                .debug_struct("Respond")
                .field("status", &r.status_code().0)
                .finish_non_exhaustive(),
            Answer::Upgrade { accept } => {
                f.debug_struct("Upgrade").field("accept", accept).finish()
            }
        }
    }
}

fn handle(ctx: &Ctx, mut req: Request) {
    let url = req.url().to_string();
    let method = req.method().clone();
    let headers = req.headers().to_vec();
    let remote = req.remote_addr().copied();
    match answer(
        &ctx.cfg,
        &method,
        &url,
        &headers,
        req.as_reader(),
        ctx,
        remote.as_ref(),
    ) {
        Answer::Respond(response) => {
            let _ = req.respond(response);
        }
        Answer::Upgrade { accept } => websocket(ctx, req, &accept),
    }
}

fn static_file(root: &Path, path: &str) -> Response<std::io::Cursor<Vec<u8>>> {
    if !root.join("index.html").is_file() {
        return Response::from_data(NOT_BUILT.as_bytes().to_vec())
            .with_status_code(StatusCode(503))
            .with_header(header("Content-Type", "text/html; charset=utf-8"));
    }
    let Some(file) = static_path(root, path) else {
        return error(404, format!("no file {path}"));
    };
    match std::fs::read(&file) {
        Ok(bytes) => {
            Response::from_data(bytes).with_header(header("Content-Type", content_type(&file)))
        }
        Err(_) => error(404, format!("no file {path}")),
    }
}

fn command(body: &mut dyn Read, backend: &dyn Backend) -> Response<std::io::Cursor<Vec<u8>>> {
    let mut bytes = Vec::new();
    let limit = api::MAX_COMMAND_BYTES as u64 + 1;
    if let Err(e) = body.take(limit).read_to_end(&mut bytes) {
        return error(400, format!("reading the body: {e}"));
    }
    let request = match api::parse_command(&bytes) {
        Ok(r) => r,
        Err(e) => return error(400, e.to_string()),
    };
    match backend.command(request) {
        Handoff::Answered(reply) => json_response(if reply.accepted { 200 } else { 409 }, &reply),
        Handoff::NotRunning => error(503, "the procedure is not running"),
        Handoff::Late => error(503, "the procedure did not answer in time"),
    }
}

fn mesh(query: &str, backend: &dyn Backend) -> Response<std::io::Cursor<Vec<u8>>> {
    let segment = match query_param(query, "segment").map(str::parse::<u32>) {
        None => 0,
        Some(Ok(s)) => s,
        Some(Err(_)) => return error(400, "segment must be a non-negative integer"),
    };
    match backend.mesh(segment) {
        Handoff::Answered(Ok(bytes)) => Response::from_data(bytes)
            .with_header(header("Content-Type", "application/octet-stream"))
            .with_header(header("Cache-Control", "no-store")),
        Handoff::Answered(Err(e)) => error(502, e),
        Handoff::NotRunning => error(503, "the map client is not running"),
        Handoff::Late => error(504, "no mesh in time"),
    }
}

/// The checks of a WebSocket upgrade request (after the token): an `Upgrade: websocket`
/// header and a `Sec-WebSocket-Key`.
/// What a web page of another site could make the operator's browser send, refused with
/// the status and why: a `Host` that is not this computer while the server is on loopback
/// (DNS rebinding), an `Origin` that is not this server (cross-site requests and WebSocket
/// reads), a command without `Content-Type: application/json` (the one kind of POST a page
/// can send cross-site without asking first). The CLI and the UI pass every check.
pub fn foreign(
    cfg: &ServerSection,
    method: &Method,
    path: &str,
    headers: &[Header],
) -> Option<(u16, String)> {
    let host = header_value(headers, "Host");
    if cfg.bind.is_loopback()
        && let Some(h) = host
        && !loopback_host(h)
    {
        return Some((
            403,
            format!("Host `{h}` is not this computer (the server listens on loopback)"),
        ));
    }
    if let Some(origin) = header_value(headers, "Origin") {
        let site = origin
            .strip_prefix("http://")
            .or_else(|| origin.strip_prefix("https://"));
        if !site.is_some_and(|o| host.is_some_and(|h| o.eq_ignore_ascii_case(h))) {
            return Some((403, format!("cross-site request from `{origin}` refused")));
        }
    }
    if *method == Method::Post && path == "/api/command" {
        let json = header_value(headers, "Content-Type").is_some_and(|c| {
            c.split(';')
                .next()
                .is_some_and(|t| t.trim().eq_ignore_ascii_case("application/json"))
        });
        if !json {
            return Some((
                415,
                "POST /api/command needs Content-Type: application/json".into(),
            ));
        }
    }
    None
}

/// Whether a `Host` header names this computer: `localhost` or a loopback address, with or
/// without a port.
fn loopback_host(h: &str) -> bool {
    let name = match h.strip_prefix('[') {
        Some(v6) => v6.split(']').next().unwrap_or(""),
        None => h.rsplit_once(':').map_or(h, |(n, port)| {
            if port.bytes().all(|b| b.is_ascii_digit()) {
                n
            } else {
                h
            }
        }),
    };
    name.eq_ignore_ascii_case("localhost")
        || name
            .parse::<std::net::IpAddr>()
            .is_ok_and(|ip| ip.is_loopback())
}

fn upgrade(headers: &[Header]) -> Answer {
    let key = header_value(headers, "Sec-WebSocket-Key");
    let upgrade =
        header_value(headers, "Upgrade").is_some_and(|u| u.eq_ignore_ascii_case("websocket"));
    match key.filter(|_| upgrade) {
        Some(key) => Answer::Upgrade {
            accept: tungstenite::handshake::derive_accept_key(key.as_bytes()),
        },
        None => Answer::Respond(error(400, "expected a WebSocket upgrade request")),
    }
}

impl Backend for Ctx {
    fn status(&self) -> Arc<String> {
        self.shared.status().1
    }

    fn command(&self, request: CommandRequest) -> Handoff<CommandReply> {
        let (tx, rx) = mpsc::channel();
        let sent = self
            .commands
            .lock()
            .expect("commands lock")
            .send(BackendRequest { request, reply: tx });
        if sent.is_err() {
            return Handoff::NotRunning;
        }
        match rx.recv_timeout(Duration::from_millis(self.cfg.command_timeout_ms)) {
            Ok(reply) => Handoff::Answered(reply),
            Err(_) => Handoff::Late,
        }
    }

    fn mesh(&self, segment: u32) -> Handoff<Result<Vec<u8>, String>> {
        let (tx, rx) = mpsc::channel();
        if self
            .maps
            .lock()
            .expect("maps lock")
            .send(MapRequest { segment, reply: tx })
            .is_err()
        {
            return Handoff::NotRunning;
        }
        match rx.recv_timeout(Duration::from_secs(30)) {
            Ok(reply) => Handoff::Answered(reply),
            Err(_) => Handoff::Late,
        }
    }
}

fn websocket(ctx: &Ctx, req: Request, accept: &str) {
    if ctx.shared.clients.fetch_add(1, Ordering::SeqCst) >= ctx.cfg.max_clients {
        ctx.shared.clients.fetch_sub(1, Ordering::SeqCst);
        let _ = req.respond(error(503, "too many UI clients"));
        return;
    }
    let response =
        Response::empty(StatusCode(101)).with_header(header("Sec-WebSocket-Accept", accept));
    let stream = req.upgrade("websocket", response);
    let shared = ctx.shared.clone();
    let state_period = Duration::from_secs_f64(1.0 / ctx.cfg.state_hz);
    let depth_period = Duration::from_secs_f64(1.0 / ctx.cfg.depth_hz);
    let spawned = std::thread::Builder::new()
        .name("ws".into())
        .spawn(move || {
            let mut ws = tungstenite::WebSocket::from_raw_socket(
                stream,
                tungstenite::protocol::Role::Server,
                None,
            );
            let (mut sent_status, mut sent_depth) = (0u64, 0u64);
            let (mut next_status, mut next_depth) = (Instant::now(), Instant::now());
            let mut keepalive = Instant::now() + Duration::from_secs(1);
            let result: Result<(), tungstenite::Error> = (|| {
                while !shared.stop.load(Ordering::SeqCst) {
                    let now = Instant::now();
                    if now >= next_status {
                        next_status = now + state_period;
                        let (v, json) = shared.status();
                        if v != sent_status || now >= keepalive {
                            sent_status = v;
                            keepalive = now + Duration::from_secs(1);
                            ws.send(tungstenite::Message::text(json.as_str()))?;
                        }
                    }
                    if now >= next_depth {
                        next_depth = now + depth_period;
                        if let (v, Some(bytes)) = shared.depth()
                            && v != sent_depth
                        {
                            sent_depth = v;
                            ws.send(tungstenite::Message::binary(bytes.as_slice().to_vec()))?;
                        }
                    }
                    std::thread::sleep(Duration::from_millis(10));
                }
                let _ = ws.close(None);
                let _ = ws.flush();
                Ok(())
            })();
            if let Err(e) = result {
                tracing::debug!(%e, "UI client left");
            }
            shared.clients.fetch_sub(1, Ordering::SeqCst);
        });
    if spawned.is_err() {
        ctx.shared.clients.fetch_sub(1, Ordering::SeqCst);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn token_rules() {
        assert!(authorized("", None, ""));
        let t = "0123456789abcdef";
        assert!(!authorized(t, None, ""));
        assert!(authorized(t, Some("Bearer 0123456789abcdef"), ""));
        assert!(!authorized(t, Some("Bearer 0123456789abcdeX"), ""));
        assert!(!authorized(t, Some("Basic 0123456789abcdef"), ""));
        assert!(authorized(t, None, "segment=3&token=0123456789abcdef"));
        assert!(!authorized(t, None, "token=0123456789abcde"));
        assert!(!authorized(t, None, "token="));
    }

    #[test]
    fn static_paths_stay_inside_the_root() {
        let root = Path::new("/srv/ui");
        assert_eq!(static_path(root, "/").unwrap(), root.join("index.html"));
        assert_eq!(
            static_path(root, "/assets/app.js").unwrap(),
            root.join("assets/app.js")
        );
        assert!(static_path(root, "/../etc/passwd").is_none());
        assert!(static_path(root, "/a/../../x").is_none());
        assert!(
            static_path(root, "//etc/passwd").is_none()
                || static_path(root, "//etc/passwd").unwrap().starts_with(root)
        );
        assert_eq!(
            content_type(Path::new("a.js")),
            "text/javascript; charset=utf-8"
        );
        assert_eq!(content_type(Path::new("a.bin")), "application/octet-stream");
    }

    /// Answers at once; the outcome depends on the request (see each arm).
    struct TestBackend;

    impl Backend for TestBackend {
        fn status(&self) -> Arc<String> {
            Arc::new(r#"{"status":1}"#.into())
        }

        fn command(&self, request: CommandRequest) -> Handoff<CommandReply> {
            match request {
                CommandRequest::Execute { rank: 1 } => Handoff::NotRunning,
                CommandRequest::Execute { rank: 2 } => Handoff::Late,
                r => Handoff::Answered(CommandReply {
                    accepted: r != CommandRequest::Select { segment: 1 },
                    command_id: 3,
                    phase: crate::procedure::Phase::Idle,
                    message: "ok".into(),
                }),
            }
        }

        fn mesh(&self, segment: u32) -> Handoff<Result<Vec<u8>, String>> {
            match segment {
                0 => Handoff::Answered(Ok(vec![1, 2, 3])),
                1 => Handoff::Answered(Err("no map".into())),
                2 => Handoff::NotRunning,
                _ => Handoff::Late,
            }
        }
    }

    /// Status (0: upgrade), content type and body of the answer to one request.
    fn ask(
        cfg: &ServerSection,
        method: &str,
        url: &str,
        headers: &[(&str, &str)],
        body: &[u8],
    ) -> (u16, String, Vec<u8>) {
        let method: Method = method.parse().unwrap();
        let headers: Vec<Header> = headers.iter().map(|(k, v)| header(k, v)).collect();
        let mut body = body;
        match answer(cfg, &method, url, &headers, &mut body, &TestBackend, None) {
            Answer::Upgrade { accept } => (0, String::new(), accept.into_bytes()),
            Answer::Respond(r) => {
                let status = r.status_code().0;
                let ct = r
                    .headers()
                    .iter()
                    .find(|h| h.field.equiv("Content-Type"))
                    .map(|h| h.value.to_string())
                    .unwrap_or_default();
                let mut out = Vec::new();
                r.into_reader().read_to_end(&mut out).unwrap();
                (status, ct, out)
            }
        }
    }

    fn error_text(body: &[u8]) -> String {
        serde_json::from_slice::<ErrorReply>(body).unwrap().error
    }

    #[test]
    fn answer_routes_methods_queries_and_bodies() {
        let cfg = ServerSection::default();
        let (code, ct, body) = ask(&cfg, "GET", "/api/status", &[], b"");
        assert_eq!(
            (code, ct.as_str(), body.as_slice()),
            (200, "application/json", &br#"{"status":1}"#[..])
        );
        let json = [("Content-Type", "application/json")];
        let cmd = |body: &[u8]| ask(&cfg, "POST", "/api/command", &json, body);
        let (code, _, body) = cmd(br#"{"command":"abort"}"#);
        assert_eq!(code, 200);
        let reply: CommandReply = serde_json::from_slice(&body).unwrap();
        assert!(reply.accepted && reply.command_id == 3);
        assert_eq!(cmd(br#"{"command":"select","segment":1}"#).0, 409);
        let (code, _, body) = cmd(br#"{"command":"fly"}"#);
        assert!(code == 400 && error_text(&body).contains("unknown variant"));
        assert_eq!(cmd(&[b' '; api::MAX_COMMAND_BYTES + 100]).0, 400);
        let (code, _, body) = cmd(br#"{"command":"execute","rank":1}"#);
        assert!(code == 503 && error_text(&body).contains("not running"));
        let (code, _, body) = cmd(br#"{"command":"execute","rank":2}"#);
        assert!(code == 503 && error_text(&body).contains("in time"));
        let mesh = |q: &str| ask(&cfg, "GET", &format!("/api/mesh{q}"), &[], b"").0;
        assert_eq!(
            [
                mesh(""),
                mesh("?segment=1"),
                mesh("?segment=2"),
                mesh("?segment=3"),
                mesh("?segment=-1")
            ],
            [200, 502, 503, 504, 400]
        );
        assert_eq!(ask(&cfg, "DELETE", "/api/status", &[], b"").0, 405);
        assert_eq!(ask(&cfg, "GET", "/api/command", &[], b"").0, 405);
        assert_eq!(ask(&cfg, "POST", "/api/ws", &[], b"").0, 405);
        assert_eq!(ask(&cfg, "GET", "/api/nothing", &[], b"").0, 404);
        assert_eq!(ask(&cfg, "PUT", "/index.html", &[], b"").0, 405);
    }

    #[test]
    fn requests_another_site_could_send_are_refused() {
        let cfg = ServerSection::default();
        let abort = br#"{"command":"abort"}"#;
        let post = |headers: &[(&str, &str)]| ask(&cfg, "POST", "/api/command", headers, abort);
        let json = ("Content-Type", "application/json; charset=utf-8");
        // The CLI (no Origin) and the UI (its own origin) pass.
        assert_eq!(post(&[("Host", "127.0.0.1:8088"), json]).0, 200);
        let ui = [
            ("Host", "localhost:8088"),
            ("Origin", "http://localhost:8088"),
            json,
        ];
        assert_eq!(post(&ui).0, 200);
        assert_eq!(post(&[("Host", "[::1]:8088"), json]).0, 200);
        // A page's form or no-preflight fetch: text/plain.
        let (code, _, body) = post(&[("Host", "127.0.0.1:8088"), ("Content-Type", "text/plain")]);
        assert!(code == 415 && error_text(&body).contains("application/json"));
        assert_eq!(post(&[("Host", "127.0.0.1:8088")]).0, 415);
        // Another origin, also for reading the status or the WebSocket.
        let evil = [
            ("Host", "127.0.0.1:8088"),
            ("Origin", "http://evil.example"),
            json,
        ];
        let (code, _, body) = post(&evil);
        assert!(code == 403 && error_text(&body).contains("evil.example"));
        assert_eq!(ask(&cfg, "GET", "/api/status", &evil, b"").0, 403);
        let ws = [
            ("Host", "127.0.0.1:8088"),
            ("Origin", "null"),
            ("Upgrade", "websocket"),
            ("Sec-WebSocket-Key", "dGhlIHNhbXBsZSBub25jZQ=="),
        ];
        assert_eq!(ask(&cfg, "GET", "/api/ws", &ws, b"").0, 403);
        // DNS rebinding: a name that resolves to 127.0.0.1, page and Host alike.
        let rebound = [
            ("Host", "evil.example:8088"),
            ("Origin", "http://evil.example:8088"),
            json,
        ];
        assert_eq!(post(&rebound).0, 403);
        assert_eq!(ask(&cfg, "GET", "/", &rebound, b"").0, 403);
        // Bound to another address (a token is then required), any Host is fine.
        let lan = ServerSection {
            bind: "0.0.0.0".parse().unwrap(),
            ..ServerSection::default()
        };
        let host = [("Host", "robot.local:8088")];
        assert!(
            foreign(
                &lan,
                &Method::Get,
                "/api/status",
                &host.map(|(k, v)| header(k, v))
            )
            .is_none()
        );
        assert!(
            loopback_host("LOCALHOST") && loopback_host("127.0.0.2:1") && loopback_host("[::1]")
        );
        assert!(!loopback_host("127.0.0.1.evil.example") && !loopback_host("10.0.0.1:80"));
    }

    #[test]
    fn answer_serves_ui_files_and_refuses_paths_out_of_the_folder() {
        let base = std::env::temp_dir().join(format!("operator-static-{}", std::process::id()));
        let ui = base.join("ui");
        std::fs::create_dir_all(ui.join("assets")).unwrap();
        std::fs::write(ui.join("index.html"), "INDEX").unwrap();
        std::fs::write(ui.join("app.js"), "APP").unwrap();
        std::fs::write(base.join("secret.txt"), "SECRET").unwrap();
        let cfg = ServerSection {
            ui_dir: ui.clone(),
            ..ServerSection::default()
        };
        let get = |url: &str| ask(&cfg, "GET", url, &[], b"");
        assert_eq!(get("/").2, b"INDEX");
        let (code, ct, body) = get("/app.js?v=2");
        assert_eq!(
            (code, ct.as_str(), body.as_slice()),
            (200, "text/javascript; charset=utf-8", &b"APP"[..])
        );
        for url in [
            "/../secret.txt",
            "/assets/../../secret.txt",
            "/%2e%2e/secret.txt",
            "/assets",
            "/nope.js",
        ] {
            let (code, _, body) = get(url);
            assert_eq!(code, 404, "{url}");
            assert!(error_text(&body).contains("no file"), "{url}");
        }
        std::fs::remove_file(ui.join("index.html")).unwrap();
        let (code, ct, _) = get("/");
        assert_eq!((code, ct.as_str()), (503, "text/html; charset=utf-8"));
        std::fs::remove_dir_all(&base).unwrap();
    }

    #[test]
    fn answer_checks_the_token_and_the_upgrade() {
        let cfg = ServerSection {
            access_token: "0123456789abcdef".into(),
            ..ServerSection::default()
        };
        let ws = [
            ("Upgrade", "WebSocket"),
            ("Sec-WebSocket-Key", "dGhlIHNhbXBsZSBub25jZQ=="),
        ];
        assert_eq!(ask(&cfg, "GET", "/api/status", &[], b"").0, 401);
        // The page and its script load without the token (the page takes it from its URL).
        assert_ne!(ask(&cfg, "GET", "/index.html", &[], b"").0, 401);
        assert_eq!(ask(&cfg, "GET", "/api/ws", &ws, b"").0, 401);
        let bearer = [("Authorization", "Bearer 0123456789abcdef")];
        assert_eq!(ask(&cfg, "GET", "/api/status", &bearer, b"").0, 200);
        // RFC 6455's example key and accept value.
        let (code, _, accept) = ask(&cfg, "GET", "/api/ws?token=0123456789abcdef", &ws, b"");
        assert_eq!(
            (code, accept.as_slice()),
            (0, &b"s3pPLMBiTxaQ9kYGzzhZRbK+xOo="[..])
        );
        let (code, _, body) = ask(&cfg, "GET", "/api/ws?token=0123456789abcdef", &ws[1..], b"");
        assert!(code == 400 && error_text(&body).contains("WebSocket upgrade"));
        assert_eq!(
            ask(&cfg, "GET", "/api/ws?token=0123456789abcdef", &ws[..1], b"").0,
            400
        );
    }

    /// Fuzz finding F7 (`operator_ws`, its first seed: the UI's WebSocket request;
    /// `fuzz/regressions/operator_ws/ui-websocket-base64-token-percent-encoded`): the UI puts
    /// the token into the WebSocket URL with `encodeURIComponent`, the server compared the
    /// encoded text, so a token with `+`, `/`, `=` (base64) or any other character the
    /// function escapes never got the UI a WebSocket (401).
    #[test]
    fn fuzz_browser_encoded_query_token_is_accepted() {
        let cfg = ServerSection {
            access_token: "rg+fuzz/token=0123456789".into(),
            ..ServerSection::default()
        };
        let ws = [
            ("Upgrade", "websocket"),
            ("Sec-WebSocket-Key", "dGhlIHNhbXBsZSBub25jZQ=="),
        ];
        let url = "/api/ws?token=rg%2Bfuzz%2Ftoken%3D0123456789";
        assert_eq!(ask(&cfg, "GET", url, &ws, b"").0, 0);
        let t = "rg+fuzz/token=0123456789";
        assert!(authorized(t, None, "token=rg%2Bfuzz%2Ftoken%3D0123456789"));
        assert!(authorized(t, None, "token=rg%2bfuzz%2ftoken%3d0123456789"));
        assert!(authorized(t, None, "token=rg+fuzz/token=0123456789"));
        assert!(!authorized(t, None, "token=rg%2Bfuzz%2Ftoken%3D012345678"));
        assert!(!authorized(t, None, "token=rg%2Bfuzz%2Ftoken%3D012345678%"));
        assert_eq!(percent_decode("a%41%7e+"), Some("aA~+".into()));
        assert_eq!(percent_decode("%4"), None);
        assert_eq!(percent_decode("%+1"), None);
        assert_eq!(percent_decode("%FF"), None);
    }

    #[test]
    fn query_params() {
        assert_eq!(query_param("a=1&segment=7", "segment"), Some("7"));
        assert_eq!(query_param("segment", "segment"), Some(""));
        assert_eq!(query_param("", "segment"), None);
    }
}
