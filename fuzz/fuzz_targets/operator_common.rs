//! Shared by `operator_http` and `operator_ws`: raw request bytes split the way tiny_http 0.12
#![allow(dead_code)] // each target uses a part
//! splits them before the operator's handler sees the request, a backend that answers at
//! once, a built UI folder with a secret next to it, and the checks every answer must pass.
//!
//! Splitting: lines end at CRLF and must be ASCII (tiny_http answers 400 otherwise, before
//! any handler); the request line is `METHOD TARGET VERSION` split at single spaces, the
//! method through tiny_http's own `Method::from_str`; every header line goes through
//! tiny_http's own `Header::from_str` (an invalid one is a 400 of tiny_http); an empty line
//! ends the head; the rest is the body, cut at `Content-Length` when there is one.

use std::io::Read;
use std::path::{Path, PathBuf};
use std::sync::{Arc, OnceLock};

use operator::api::{self, CommandReply, CommandRequest, ErrorReply};
use operator::config::ServerSection;
use operator::procedure::Phase;
use operator::server::{self, Answer, Backend, Handoff};
use tiny_http::{Header, Method};

/// One request as tiny_http hands it to the operator's handler.
pub struct RawRequest<'a> {
    pub method: Method,
    pub url: String,
    pub headers: Vec<Header>,
    pub body: &'a [u8],
}

impl RawRequest<'_> {
    pub fn header(&self, name: &str) -> Option<&str> {
        self.headers
            .iter()
            .find(|h| h.field.as_str().as_str().eq_ignore_ascii_case(name))
            .map(|h| h.value.as_str())
    }

    pub fn path(&self) -> &str {
        self.url
            .split_once('?')
            .map_or(self.url.as_str(), |(p, _)| p)
    }
}

/// Splits raw request bytes (see the module comment); `None` where tiny_http itself would
/// refuse the request.
pub fn parse_request(data: &[u8]) -> Option<RawRequest<'_>> {
    let mut rest = data;
    let mut line = || -> Option<&str> {
        let end = rest.windows(2).position(|w| w == b"\r\n")?;
        let l = std::str::from_utf8(&rest[..end])
            .ok()
            .filter(|l| l.is_ascii())?;
        rest = &rest[end + 2..];
        Some(l)
    };
    let request_line = line()?;
    let mut parts = request_line.split(' ');
    let method: Method = parts.next()?.parse().ok()?;
    let url = parts.next()?.to_string();
    parts.next()?.strip_prefix("HTTP/")?;
    let mut headers = Vec::new();
    loop {
        let l = line()?;
        if l.is_empty() {
            break;
        }
        headers.push(l.parse::<Header>().ok()?);
    }
    let mut req = RawRequest {
        method,
        url,
        headers,
        body: rest,
    };
    if let Some(n) = req
        .header("Content-Length")
        .and_then(|v| v.parse::<usize>().ok())
    {
        req.body = &req.body[..n.min(req.body.len())];
    }
    Some(req)
}

/// Answers every command and mesh request at once; which outcome depends on the request, so
/// that each reply branch of the server is reached.
pub struct FuzzBackend {
    status: Arc<String>,
}

pub const STATUS_JSON: &str = r#"{"procedure":{"phase":"idle"},"segments":[]}"#;

impl FuzzBackend {
    pub fn new() -> Self {
        Self {
            status: Arc::new(STATUS_JSON.to_string()),
        }
    }
}

impl Backend for FuzzBackend {
    fn status(&self) -> Arc<String> {
        self.status.clone()
    }

    fn command(&self, request: CommandRequest) -> Handoff<CommandReply> {
        match request {
            CommandRequest::Execute { rank } if rank % 3 == 1 => Handoff::NotRunning,
            CommandRequest::Execute { rank } if rank % 3 == 2 => Handoff::Late,
            _ => Handoff::Answered(CommandReply {
                accepted: !matches!(request, CommandRequest::Select { segment } if segment % 2 == 1),
                command_id: 7,
                phase: Phase::Idle,
                message: format!("{request:?}"),
            }),
        }
    }

    fn mesh(&self, segment: u32) -> Handoff<Result<Vec<u8>, String>> {
        match segment % 4 {
            0 => Handoff::Answered(Ok(api::encode_mesh(&[], 0, u64::from(segment)))),
            1 => Handoff::Answered(Err("fusion: no map yet".into())),
            2 => Handoff::NotRunning,
            _ => Handoff::Late,
        }
    }
}

/// Content of the file outside the UI folder that no request may read.
pub const SECRET: &[u8] = b"SECRET-OUTSIDE-THE-UI-FOLDER";
pub const INDEX: &[u8] = b"<!doctype html><script src=app.js></script>";
pub const APP_JS: &[u8] = b"console.log('operator ui')";
pub const APP_MAP: &[u8] = b"{\"version\":3}";

/// The built UI folder (`index.html`, `app.js`, `app.js.map`, `assets/style.css`); next to it
/// `secret.txt`, `ui-private/key` and `ui.bak/index.html` with [`SECRET`] (a sibling that
/// shares the folder's name as a prefix).
pub fn ui_dir() -> &'static Path {
    static DIR: OnceLock<PathBuf> = OnceLock::new();
    DIR.get_or_init(|| {
        let base = rescue_grasp_fuzz::fresh_dir("operator_ui");
        let ui = base.join("ui");
        for (rel, bytes) in [
            ("ui/index.html", INDEX),
            ("ui/app.js", APP_JS),
            ("ui/app.js.map", APP_MAP),
            ("ui/assets/style.css", b"body{}".as_slice()),
            ("secret.txt", SECRET),
            ("ui-private/key", SECRET),
            ("ui.bak/index.html", SECRET),
        ] {
            let p = base.join(rel);
            std::fs::create_dir_all(p.parent().unwrap()).unwrap();
            std::fs::write(&p, bytes).unwrap();
        }
        ui
    })
}

/// The server config of a run: the UI folder above, `token` (empty: none).
pub fn config(token: &str) -> ServerSection {
    ServerSection {
        access_token: token.to_string(),
        ui_dir: ui_dir().to_path_buf(),
        ..ServerSection::default()
    }
}

/// Runs the operator's handler on `req`.
pub fn run(cfg: &ServerSection, req: &RawRequest<'_>) -> Answer {
    let mut body: &[u8] = req.body;
    server::answer(
        cfg,
        &req.method,
        &req.url,
        &req.headers,
        &mut body as &mut dyn Read,
        &FuzzBackend::new(),
        None,
    )
}

/// An answer's status code, content type and body.
pub struct Reply {
    pub status: u16,
    pub content_type: String,
    pub body: Vec<u8>,
}

pub fn reply(answer: Answer) -> Option<Reply> {
    match answer {
        Answer::Respond(r) => {
            let status = r.status_code().0;
            let content_type = r
                .headers()
                .iter()
                .find(|h| h.field.equiv("Content-Type"))
                .map(|h| h.value.as_str().to_string())
                .unwrap_or_default();
            let mut body = Vec::new();
            r.into_reader().read_to_end(&mut body).unwrap();
            Some(Reply {
                status,
                content_type,
                body,
            })
        }
        Answer::Upgrade { .. } => None,
    }
}

/// What must hold for every answer of the handler to `req` under `cfg` (`raw`: the bytes the
/// request came from).
pub fn check(cfg: &ServerSection, raw: &[u8], req: &RawRequest<'_>, answer: Answer) {
    let path = req.path();
    if let Answer::Upgrade { accept } = &answer {
        assert!(
            req.method == Method::Get && path == "/api/ws",
            "upgrade of {path}"
        );
        assert!(
            req.header("Upgrade")
                .is_some_and(|u| u.eq_ignore_ascii_case("websocket"))
                && req.header("Sec-WebSocket-Key").is_some(),
            "upgrade without the upgrade headers"
        );
        assert!(
            accept.len() == 28
                && accept.ends_with('=')
                && accept
                    .bytes()
                    .all(|b| b.is_ascii_alphanumeric() || b"+/=".contains(&b)),
            "accept key {accept:?}"
        );
    }
    // A token the request does not contain, as it is or percent-encoded, cannot have been
    // accepted for the API (the UI's static files are served without it).
    let token = cfg.access_token.as_bytes();
    let denied = !token.is_empty()
        && !raw.windows(token.len()).any(|w| w == token)
        && !raw.contains(&b'%')
        && path.starts_with("/api/");
    let Some(r) = reply(answer) else {
        assert!(!denied, "upgrade without the token");
        return;
    };
    if denied {
        // Refused for the token, or earlier as a cross-site request.
        assert!(
            [401, 403, 415].contains(&r.status),
            "answered {} without the token",
            r.status
        );
    }
    assert!(
        [200, 400, 401, 403, 404, 405, 409, 415, 502, 503, 504].contains(&r.status),
        "status {}",
        r.status
    );
    let has_secret = |b: &[u8]| b.windows(SECRET.len()).any(|w| w == SECRET);
    assert!(
        has_secret(raw) || !has_secret(&r.body),
        "{path:?} read a file outside the UI folder"
    );
    if let Some(file) = server::static_path(&cfg.ui_dir, path) {
        assert!(
            file.starts_with(&cfg.ui_dir)
                && file
                    .components()
                    .all(|c| !matches!(c, std::path::Component::ParentDir)),
            "{path:?} maps to {}",
            file.display()
        );
    }
    match r.status {
        200 if path == "/api/status" => assert_eq!(r.body, STATUS_JSON.as_bytes()),
        200 if path == "/api/mesh" => assert_eq!(r.body.len(), 16),
        200 | 409 if path == "/api/command" => {
            let request = api::parse_command(req.body).expect("a refused body was accepted");
            let reply: CommandReply = serde_json::from_slice(&r.body).expect("a command reply");
            assert_eq!(reply.message, format!("{request:?}"));
        }
        200 => assert!(
            [INDEX, APP_JS, APP_MAP, b"body{}".as_slice()].contains(&r.body.as_slice()),
            "{path:?} served something that is not a UI file"
        ),
        _ => {
            assert_eq!(r.content_type, "application/json", "{}", r.status);
            let e: ErrorReply = serde_json::from_slice(&r.body).expect("an error reply");
            assert!(!e.error.is_empty());
        }
    }
}

/// JavaScript's `encodeURIComponent`: everything but `A-Z a-z 0-9 - _ . ! ~ * ' ( )` as
/// `%XX` of its UTF-8 bytes (what the UI does to the token it puts in a URL).
pub fn encode_uri_component(s: &str) -> String {
    let mut out = String::with_capacity(s.len() * 3);
    for b in s.bytes() {
        if b.is_ascii_alphanumeric() || b"-_.!~*'()".contains(&b) {
            out.push(b as char);
        } else {
            out.push_str(&format!("%{b:02X}"));
        }
    }
    out
}
